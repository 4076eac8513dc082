"""Serial ingest: the wire protocol, a streaming decoder, a device emulator on a pseudo-terminal
and guided loss-free recording sessions.

Pure parts: :mod:`~strapcal.serial.wire` (frame encoding, CRC), :mod:`~strapcal.serial.decoder`
(streaming decoding), :mod:`~strapcal.serial.quality` (static detection, take verdicts) and
:mod:`~strapcal.serial.sources` (what an emulated unit senses). I/O: :mod:`~strapcal.serial.emulator`
(pty) and :mod:`~strapcal.serial.recorder` (pyserial, chunk files).
"""

from __future__ import annotations

from strapcal.serial.decoder import AsciiDecoder, BinaryDecoder, DecoderStats, Frames, make_decoder
from strapcal.serial.quality import StaticCriteria, TakeVerdict, assess_take, static_since
from strapcal.serial.wire import (
    CHANNELS,
    FRAME_LEN,
    VERSION,
    crc16_ccitt_false,
    encode_ascii,
    encode_binary,
    max_rate_hz,
)

__all__ = [
    "CHANNELS",
    "FRAME_LEN",
    "VERSION",
    "AsciiDecoder",
    "BinaryDecoder",
    "DecoderStats",
    "Frames",
    "StaticCriteria",
    "TakeVerdict",
    "assess_take",
    "crc16_ccitt_false",
    "encode_ascii",
    "encode_binary",
    "make_decoder",
    "max_rate_hz",
    "static_since",
]
