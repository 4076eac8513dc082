"""Streaming decoders of the wire protocol: vectorised, incremental, never raising.

:class:`BinaryDecoder` finds sync candidates with vectorised comparisons over the byte buffer,
checks the CRC of all candidates at once (a table-driven CRC over a 2-D view of the candidate
frames), keeps the undecided tail for the next chunk and counts what it had to throw away.
:class:`AsciiDecoder` does the same for CSV lines. Both give the same frames and the same final
statistics whatever the chunking of the input (call :meth:`finish` at the end of the stream).

No method raises on any input bytes.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from numpy.typing import NDArray

from strapcal.serial.wire import (
    ASCII_MAX_LINE,
    CHANNELS,
    FRAME_LEN,
    PAYLOAD_DTYPE,
    VERSION,
    ascii_checksum,
    crc16_rows,
)

__all__ = ["AsciiDecoder", "BinaryDecoder", "DecoderStats", "Frames", "make_decoder"]

_U32: Final = 1 << 32
_S0: Final = np.uint8(0xA5)
_S1: Final = np.uint8(0x5A)
_NCH: Final = len(CHANNELS)


@dataclass(frozen=True)
class Frames:
    """Decoded samples: ``seq`` (uint16 as sent), ``t_us`` (int64, unwrapped device time),
    ``values`` (n, 7) float64 in the channel order of :data:`strapcal.serial.wire.CHANNELS`."""

    seq: NDArray[np.int64]
    t_us: NDArray[np.int64]
    values: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.seq.shape[0])

    @staticmethod
    def empty() -> Frames:
        return Frames(
            seq=np.zeros(0, dtype=np.int64),
            t_us=np.zeros(0, dtype=np.int64),
            values=np.zeros((0, _NCH), dtype=np.float64),
        )

    @staticmethod
    def concat(parts: list[Frames]) -> Frames:
        """All ``parts`` in order, as one :class:`Frames`."""
        if not parts:
            return Frames.empty()
        return Frames(
            seq=np.concatenate([p.seq for p in parts]),
            t_us=np.concatenate([p.t_us for p in parts]),
            values=np.concatenate([p.values for p in parts]),
        )


@dataclass
class DecoderStats:
    """Counters of a decoder since its creation.

    ``frames``: valid frames delivered; ``bytes_in``: bytes fed; ``bytes_skipped``: bytes that
    belonged to no valid frame (garbage, corrupted or truncated frames); ``crc_errors``: framed
    candidates (sync + version, or a complete ASCII line) whose CRC/checksum failed;
    ``malformed``: ASCII lines that do not parse (or are too long); ``seq_gaps``: number of
    discontinuities of the sequence counter; ``frames_lost``: frames missing according to the
    sequence counter; ``duplicates``: frames repeating the previous sequence number.
    """

    frames: int = 0
    bytes_in: int = 0
    bytes_skipped: int = 0
    crc_errors: int = 0
    malformed: int = 0
    seq_gaps: int = 0
    frames_lost: int = 0
    duplicates: int = 0
    extra: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, int]:
        return {
            "frames": self.frames,
            "bytes_in": self.bytes_in,
            "bytes_skipped": self.bytes_skipped,
            "crc_errors": self.crc_errors,
            "malformed": self.malformed,
            "seq_gaps": self.seq_gaps,
            "frames_lost": self.frames_lost,
            "duplicates": self.duplicates,
        }


class _SeqTime:
    """Sequence-gap accounting and time unwrapping, carried across chunks."""

    def __init__(self) -> None:
        self.last_seq: int | None = None
        self.last_t_raw: int | None = None
        self.t_abs: int = 0

    def process(
        self, seq: NDArray[np.int64], t_raw: NDArray[np.int64], stats: DecoderStats
    ) -> NDArray[np.int64]:
        n = seq.shape[0]
        if n == 0:
            return np.zeros(0, dtype=np.int64)
        prev_seq = np.empty(n, dtype=np.int64)
        prev_seq[1:] = seq[:-1]
        prev_seq[0] = seq[0] - 1 if self.last_seq is None else self.last_seq
        d = (seq - prev_seq) % 65536
        gaps = d > 1
        stats.seq_gaps += int(gaps.sum())
        stats.frames_lost += int((d[gaps] - 1).sum())
        stats.duplicates += int((d == 0).sum())
        self.last_seq = int(seq[-1])
        prev_t = np.empty(n, dtype=np.int64)
        prev_t[1:] = t_raw[:-1]
        prev_t[0] = t_raw[0] if self.last_t_raw is None else self.last_t_raw
        dt = (t_raw - prev_t) % _U32
        t_abs = self.t_abs + np.cumsum(dt)
        self.t_abs = int(t_abs[-1])
        self.last_t_raw = int(t_raw[-1])
        return t_abs


class BinaryDecoder:
    """Incremental decoder of binary frames (see :mod:`strapcal.serial.wire`).

    >>> import numpy as np
    >>> from strapcal.serial.wire import encode_binary
    >>> data = encode_binary(seq=np.arange(4), t_us=np.arange(4) * 1000, values=np.zeros((4, 7)))
    >>> dec = BinaryDecoder()
    >>> len(dec.feed(b"junk" + data[:50])) + len(dec.feed(data[50:]))
    4
    >>> dec.stats.bytes_skipped
    4
    """

    mode: Final = "binary"

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self._tail = np.zeros(0, dtype=np.uint8)
        self._seqtime = _SeqTime()

    def feed(self, chunk: bytes | bytearray | memoryview) -> Frames:
        """Decode ``chunk`` (appended to the kept tail); return the frames completed by it."""
        try:
            new = np.frombuffer(bytes(chunk), dtype=np.uint8)
        except (TypeError, ValueError):  # pragma: no cover - bytes() accepts the declared types
            return Frames.empty()
        self.stats.bytes_in += int(new.shape[0])
        buf = np.concatenate([self._tail, new]) if self._tail.shape[0] else new
        return self._decode(buf, final=False)

    def finish(self) -> Frames:
        """End of stream: count the kept tail as skipped bytes."""
        self.stats.bytes_skipped += int(self._tail.shape[0])
        self._tail = np.zeros(0, dtype=np.uint8)
        return Frames.empty()

    def _decode(self, buf: NDArray[np.uint8], *, final: bool) -> Frames:
        n = int(buf.shape[0])
        last_complete = n - FRAME_LEN  # candidates at p <= last_complete are decided now
        if last_complete < 0:
            self._tail = buf.copy()
            return Frames.empty()
        cand = np.flatnonzero((buf[:-1] == _S0) & (buf[1:] == _S1))
        cand = cand[cand <= last_complete]
        if cand.shape[0]:
            cand = cand[buf[cand + 2] == VERSION]
        accepted = np.zeros(0, dtype=np.int64)
        rows = np.zeros((0, FRAME_LEN), dtype=np.uint8)
        if cand.shape[0]:
            rows = np.lib.stride_tricks.sliding_window_view(buf, FRAME_LEN)[cand]
            crc = crc16_rows(rows[:, 2 : FRAME_LEN - 2])
            sent = (rows[:, FRAME_LEN - 2].astype(np.uint16) << np.uint16(8)) | rows[
                :, FRAME_LEN - 1
            ].astype(np.uint16)
            ok = crc == sent
            valid = cand[ok]
            rows = rows[ok]
            if valid.shape[0] > 1 and np.any(np.diff(valid) < FRAME_LEN):
                keep = self._non_overlapping(valid)
                valid, rows = valid[keep], rows[keep]
            accepted = valid
            # failed candidates that do not lie inside an accepted frame are CRC errors
            bad = cand[~ok]
            if bad.shape[0]:
                if accepted.shape[0]:
                    k = np.searchsorted(accepted, bad, side="right") - 1
                    inside = (k >= 0) & (bad - accepted[np.maximum(k, 0)] < FRAME_LEN)
                    bad = bad[~inside]
                self.stats.crc_errors += int(bad.shape[0])
        end = int(accepted[-1]) + FRAME_LEN if accepted.shape[0] else 0
        cut = max(end, last_complete + 1)
        self.stats.bytes_skipped += cut - FRAME_LEN * int(accepted.shape[0])
        self._tail = buf[cut:].copy()
        if not accepted.shape[0]:
            return Frames.empty()
        rec = np.ascontiguousarray(rows).view(PAYLOAD_DTYPE).reshape(-1)
        seq = rec["seq"].astype(np.int64)
        t_abs = self._seqtime.process(seq, rec["t_us"].astype(np.int64), self.stats)
        values = rec["values"].astype(np.float64)
        self.stats.frames += int(seq.shape[0])
        return Frames(seq=seq, t_us=t_abs, values=values)

    @staticmethod
    def _non_overlapping(valid: NDArray[np.int64]) -> NDArray[np.int64]:
        # rare: two CRC-valid candidates overlap; keep the earliest, greedily (a loop over the
        # few valid candidates, not over bytes); returns the indices kept
        keep: list[int] = []
        end = -1
        for k, p in enumerate(valid.tolist()):
            if p >= end:
                keep.append(k)
                end = p + FRAME_LEN
        return np.asarray(keep, dtype=np.int64)


_NUM = r"[-+]?(?:\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?|nan|inf)"
_LINE = re.compile(
    rb"(\d{1,10}),(\d{1,10})"
    + (rb",(" + _NUM.encode() + rb")") * _NCH
    + rb"(?:\*([0-9A-Fa-f]{2}))?\r?",
    re.IGNORECASE,
)


class AsciiDecoder:
    """Incremental decoder of ASCII CSV lines ``seq,t_us,ax,ay,az,gx,gy,gz,temp[*XX]``.

    Empty lines and lines starting with ``#`` are ignored. ``seq`` is taken modulo 2**16 and
    ``t_us`` modulo 2**32 as in binary frames. A line longer than
    :data:`~strapcal.serial.wire.ASCII_MAX_LINE` bytes is malformed.

    >>> dec = AsciiDecoder()
    >>> f = dec.feed(b"0,0,1,2,3,4,5,6,7\\n1,1000,1,2,3,4,5,6,7*FF\\n")
    >>> len(f), dec.stats.crc_errors
    (1, 1)
    """

    mode: Final = "ascii"

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self._tail = b""
        self._discarding = False
        self._seqtime = _SeqTime()

    def feed(self, chunk: bytes | bytearray | memoryview) -> Frames:
        """Decode ``chunk``; return the samples of the lines it completes."""
        data = bytes(chunk)
        self.stats.bytes_in += len(data)
        buf = self._tail + data
        last_nl = buf.rfind(b"\n")
        if last_nl < 0:
            self._tail = buf
            self._limit_tail()
            return Frames.empty()
        block, self._tail = buf[: last_nl + 1], buf[last_nl + 1 :]
        lines = block.split(b"\n")[:-1]
        if self._discarding:
            # the first line continues an over-long line already being discarded
            self.stats.bytes_skipped += len(lines[0]) + 1
            self.stats.malformed += 1
            lines = lines[1:]
            self._discarding = False
        out = self._parse(lines)
        self._limit_tail()
        return out

    def finish(self) -> Frames:
        """End of stream: a last line without newline is discarded and counted."""
        if self._tail or self._discarding:
            self.stats.bytes_skipped += len(self._tail)
            if self._tail.strip() and not self._tail.startswith(b"#") or self._discarding:
                self.stats.malformed += 1
        self._tail = b""
        self._discarding = False
        return Frames.empty()

    def _limit_tail(self) -> None:
        if len(self._tail) > ASCII_MAX_LINE + 1:
            self.stats.bytes_skipped += len(self._tail)
            self._tail = b""
            self._discarding = True

    def _parse(self, lines: list[bytes]) -> Frames:
        seqs: list[int] = []
        ts: list[int] = []
        vals: list[list[float]] = []
        skipped = 0
        for line in lines:
            stripped = line.strip()
            if not stripped or stripped.startswith(b"#"):
                skipped += len(line) + 1
                continue
            m = _LINE.fullmatch(line) if len(line) <= ASCII_MAX_LINE + 1 else None
            if m is None:
                self.stats.malformed += 1
                skipped += len(line) + 1
                continue
            check = m.group(_NCH + 3)
            if check is not None:
                star = line.rfind(b"*")
                if ascii_checksum(line[:star]) != int(check, 16):
                    self.stats.crc_errors += 1
                    skipped += len(line) + 1
                    continue
            seqs.append(int(m.group(1)) % 65536)
            ts.append(int(m.group(2)) % _U32)
            vals.append([float(m.group(3 + i)) for i in range(_NCH)])
        self.stats.bytes_skipped += skipped
        if not seqs:
            return Frames.empty()
        seq = np.asarray(seqs, dtype=np.int64)
        t_abs = self._seqtime.process(seq, np.asarray(ts, dtype=np.int64), self.stats)
        self.stats.frames += len(seqs)
        return Frames(seq=seq, t_us=t_abs, values=np.asarray(vals, dtype=np.float64))


def make_decoder(mode: str) -> BinaryDecoder | AsciiDecoder:
    """A fresh decoder for ``mode`` (``"binary"`` or ``"ascii"``)."""
    if mode == "ascii":
        return AsciiDecoder()
    return BinaryDecoder()
