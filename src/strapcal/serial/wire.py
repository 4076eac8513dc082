"""The serial wire protocol (version 1): binary frames and ASCII CSV lines.

Pure encoding and the CRC; no I/O. The normative description is ``docs/wire-protocol.md``.

Binary frame (little-endian fields, 39 bytes)::

    offset size  field
    0      2     sync word  0xA5 0x5A
    2      1     version    0x01
    3      2     seq        uint16, +1 per frame, wraps 65535 -> 0
    5      4     t_us       uint32 device time in microseconds, wraps after 2**32 us
    9      28    acc_x, acc_y, acc_z, gyr_x, gyr_y, gyr_z, temp_c   float32 each, raw units
    37     2     crc        CRC-16/CCITT-FALSE over bytes 2..36, transmitted big-endian

ASCII line: ``seq,t_us,ax,ay,az,gx,gy,gz,temp[*XX]\\n`` where ``XX`` (optional) is the XOR of all
bytes before ``*`` as two hex digits; lines starting with ``#`` are device comments.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "ASCII_MAX_LINE",
    "CHANNELS",
    "CRC_CHECK",
    "FRAME_LEN",
    "HEADER_LEN",
    "PAYLOAD_DTYPE",
    "SYNC",
    "VERSION",
    "CRC_TABLE",
    "CRC_TABLE16",
    "ascii_checksum",
    "bits_per_frame",
    "crc16_ccitt_false",
    "crc16_rows",
    "encode_ascii",
    "encode_binary",
    "max_rate_hz",
]

SYNC: Final = b"\xa5\x5a"
VERSION: Final = 1
#: channels carried by every frame, in order
CHANNELS: Final = ("acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z", "temp_c")
HEADER_LEN: Final = 9
FRAME_LEN: Final = HEADER_LEN + 4 * len(CHANNELS) + 2  # 39
#: CRC-16/CCITT-FALSE of b"123456789" (the catalogue check value)
CRC_CHECK: Final = 0x29B1
#: longest ASCII line accepted (bytes, without the newline)
ASCII_MAX_LINE: Final = 200

#: numpy layout of a binary frame (without sync and CRC bytes being interpreted)
PAYLOAD_DTYPE: Final = np.dtype(
    [
        ("sync", "u1", (2,)),
        ("version", "u1"),
        ("seq", "<u2"),
        ("t_us", "<u4"),
        ("values", "<f4", (len(CHANNELS),)),
        ("crc", ">u2"),
    ]
)


def _make_table() -> NDArray[np.uint16]:
    # CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0
    table = np.zeros(256, dtype=np.uint16)
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table[byte] = crc & 0xFFFF
    return table


#: byte-wise lookup table of CRC-16/CCITT-FALSE
CRC_TABLE: Final = _make_table()


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (poly 0x1021, init 0xFFFF, no reflection, xorout 0).

    >>> hex(crc16_ccitt_false(b"123456789"))
    '0x29b1'
    """
    crc = 0xFFFF
    table = CRC_TABLE
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ int(table[((crc >> 8) ^ b) & 0xFF])
    return crc


def _make_table16() -> NDArray[np.uint16]:
    # 16 data bits fill the whole 16-bit register, so two bytes at once are one look-up:
    # crc' = T16[crc ^ (b0 << 8 | b1)], with T16[v] = v shifted through 16 steps of the LFSR
    v = np.arange(1 << 16, dtype=np.uint32)
    for _ in range(16):
        v = (np.where(v & 0x8000, (v << 1) ^ 0x1021, v << 1) & 0xFFFF).astype(np.uint32)
    return v.astype(np.uint16)


#: two-byte lookup table of CRC-16/CCITT-FALSE (128 KiB)
CRC_TABLE16: Final = _make_table16()


def crc16_rows(rows: NDArray[np.uint8]) -> NDArray[np.uint16]:
    """CRC-16/CCITT-FALSE of every row of a 2-D ``uint8`` array, vectorised over rows.

    The loop runs over the columns (the frame length, two bytes per step with a 64 Ki-entry
    table), each step one table look-up for all rows at once.
    """
    rows = np.asarray(rows, dtype=np.uint8)
    crc = np.full(rows.shape[0], 0xFFFF, dtype=np.uint16)
    eight = np.uint16(8)
    start = rows.shape[1] % 2
    if start:
        crc = (crc << eight) ^ CRC_TABLE[(crc >> eight) ^ rows[:, 0]]
    words = np.ascontiguousarray(rows[:, start:]).view(">u2")
    cols = np.ascontiguousarray(words.T).astype(np.uint16)
    table16 = CRC_TABLE16
    for j in range(cols.shape[0]):
        crc = table16[crc ^ cols[j]]
    return crc


def bits_per_frame(*, mode: str, line_len: int = 90) -> int:
    """Line bits per sample at 8N1 (10 bits per byte) for ``mode`` ``binary`` or ``ascii``.

    For ASCII, ``line_len`` is the (typical) number of bytes per line including the newline.
    """
    return 10 * (FRAME_LEN if mode == "binary" else line_len)


def max_rate_hz(*, baud: int, mode: str, line_len: int = 90) -> float:
    """The highest sample rate a serial line of ``baud`` (8N1) can carry in ``mode``."""
    return baud / bits_per_frame(mode=mode, line_len=line_len)


def encode_binary(
    *, seq: NDArray[np.integer], t_us: NDArray[np.integer], values: NDArray[np.floating]
) -> bytes:
    """Encode frames: ``seq`` and ``t_us`` (n,) are taken modulo 2**16 / 2**32, ``values`` (n, 7).

    Returns the concatenated frames (``n * FRAME_LEN`` bytes).
    """
    seq = np.asarray(seq)
    n = seq.shape[0]
    values = np.asarray(values, dtype=np.float64).reshape(n, len(CHANNELS))
    frames = np.zeros(n, dtype=PAYLOAD_DTYPE)
    frames["sync"] = np.frombuffer(SYNC, dtype=np.uint8)
    frames["version"] = VERSION
    frames["seq"] = (seq.astype(np.int64) % 65536).astype(np.uint16)
    frames["t_us"] = (np.asarray(t_us).astype(np.int64) % (1 << 32)).astype(np.uint32)
    frames["values"] = values.astype(np.float32)
    raw = frames.view(np.uint8).reshape(n, FRAME_LEN)
    frames["crc"] = crc16_rows(raw[:, 2 : FRAME_LEN - 2])
    return frames.tobytes()


def ascii_checksum(body: bytes) -> int:
    """XOR of all bytes of ``body`` (the part of a line before ``*``)."""
    return int(np.bitwise_xor.reduce(np.frombuffer(body, dtype=np.uint8))) if body else 0


def encode_ascii(
    *,
    seq: NDArray[np.integer],
    t_us: NDArray[np.integer],
    values: NDArray[np.floating],
    checksum: bool = True,
) -> bytes:
    """Encode samples as ASCII CSV lines (``%.9g`` floats, optional ``*XX`` checksum)."""
    seq = np.asarray(seq).astype(np.int64) % 65536
    t_us = np.asarray(t_us).astype(np.int64) % (1 << 32)
    values = np.asarray(values, dtype=np.float64).reshape(seq.shape[0], len(CHANNELS))
    out = []
    for s, t, v in zip(seq.tolist(), t_us.tolist(), values.tolist(), strict=True):
        body = f"{s},{t}," + ",".join(f"{x:.9g}" for x in v)
        raw = body.encode("ascii")
        if checksum:
            out.append(raw + b"*%02X\n" % ascii_checksum(raw))
        else:
            out.append(raw + b"\n")
    return b"".join(out)
