"""Wire format and streaming decoder: CRC check value, round trips, property tests."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from strapcal.serial.decoder import AsciiDecoder, BinaryDecoder, Frames, make_decoder
from strapcal.serial.wire import (
    CRC_CHECK,
    FRAME_LEN,
    crc16_ccitt_false,
    crc16_rows,
    encode_ascii,
    encode_binary,
    max_rate_hz,
)

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _stream(n: int, *, seed: int = 0, start_seq: int = 0, mode: str = "binary") -> bytes:
    rng = np.random.default_rng(seed)
    seq = np.arange(start_seq, start_seq + n)
    t_us = 1000 * seq
    values = rng.normal(size=(n, 7)).astype(np.float32)
    if mode == "ascii":
        return encode_ascii(seq=seq, t_us=t_us, values=values)
    return encode_binary(seq=seq, t_us=t_us, values=values)


def _decode(data: bytes, cuts: list[int], mode: str) -> tuple[Frames, dict[str, int]]:
    dec = make_decoder(mode)
    parts = []
    prev = 0
    for c in sorted({min(max(c, 0), len(data)) for c in cuts}) + [len(data)]:
        parts.append(dec.feed(data[prev:c]))
        prev = c
    parts.append(dec.finish())
    return Frames.concat(parts), dec.stats.as_dict()


def test_crc_is_ccitt_false_check_value() -> None:
    # catalogue check value of CRC-16/CCITT-FALSE (a.k.a. CRC-16/IBM-3740)
    assert crc16_ccitt_false(b"123456789") == CRC_CHECK == 0x29B1
    rows = np.frombuffer(b"123456789" * 3, dtype=np.uint8).reshape(3, 9)
    assert crc16_rows(rows).tolist() == [0x29B1] * 3


def test_binary_round_trip_values_and_wrapping_counters() -> None:
    n = 70000  # wraps the 16-bit sequence counter
    seq = np.arange(n)
    t_us = (1 << 32) - 5000 + 1000 * seq  # wraps the 32-bit time stamp early on
    values = np.random.default_rng(3).normal(size=(n, 7))
    dec = BinaryDecoder()
    frames = dec.feed(encode_binary(seq=seq, t_us=t_us, values=values))
    assert len(frames) == n
    assert dec.stats.seq_gaps == 0 and dec.stats.frames_lost == 0
    np.testing.assert_array_equal(frames.seq, seq % 65536)
    np.testing.assert_array_equal(np.diff(frames.t_us), 1000)  # unwrapped across 2**32
    np.testing.assert_array_equal(frames.values, values.astype(np.float32).astype(np.float64))


def test_ascii_round_trip_and_comments() -> None:
    n = 50
    values = np.random.default_rng(1).normal(size=(n, 7))
    data = b"# hello from the device\n\n" + encode_ascii(
        seq=np.arange(n), t_us=1000 * np.arange(n), values=values
    )
    dec = AsciiDecoder()
    frames = dec.feed(data)
    assert len(frames) == n and dec.stats.malformed == 0 and dec.stats.crc_errors == 0
    np.testing.assert_allclose(frames.values, values, rtol=1e-8)
    bare = encode_ascii(seq=np.arange(3), t_us=np.arange(3), values=values[:3], checksum=False)
    assert len(AsciiDecoder().feed(bare)) == 3


def test_dropped_and_corrupted_frames_are_counted() -> None:
    data = bytearray(_stream(100))
    del data[10 * FRAME_LEN : 13 * FRAME_LEN]  # frames 10, 11, 12 lost
    data[50 * FRAME_LEN + 20] ^= 0x04  # frame 53 now in position 50: payload bit flip
    dec = BinaryDecoder()
    frames = Frames.concat([dec.feed(bytes(data)), dec.finish()])
    assert len(frames) == 96
    assert dec.stats.crc_errors == 1
    assert dec.stats.seq_gaps == 2 and dec.stats.frames_lost == 4
    assert dec.stats.bytes_skipped == FRAME_LEN
    assert 53 not in frames.seq.tolist() and 52 in frames.seq.tolist()


def test_resynchronises_after_garbage_and_truncated_frame() -> None:
    good = _stream(20)
    data = good[: 5 * FRAME_LEN + 17] + bytes(range(256)) + good[6 * FRAME_LEN :]
    dec = BinaryDecoder()
    frames = Frames.concat([dec.feed(data), dec.finish()])
    assert frames.seq.tolist() == [*range(5), *range(6, 20)]
    assert dec.stats.frames_lost == 1
    assert dec.stats.bytes_skipped == 17 + 256


def test_max_rate_follows_baud() -> None:
    assert 2300 < max_rate_hz(baud=921600, mode="binary") < 2400
    assert max_rate_hz(baud=115200, mode="binary") < 1000


@SETTINGS
@given(data=st.binary(max_size=4000), mode=st.sampled_from(["binary", "ascii"]))
def test_never_raises_on_arbitrary_bytes(data: bytes, mode: str) -> None:
    frames, stats = _decode(data, [len(data) // 3], mode)
    assert stats["bytes_in"] == len(data)
    assert stats["frames"] == len(frames)
    per_frame = FRAME_LEN if mode == "binary" else 18
    assert stats["bytes_skipped"] + per_frame * stats["frames"] <= len(data)


@st.composite
def _mutated_stream(
    draw: st.DrawFn, modes: tuple[str, ...] = ("binary", "ascii")
) -> tuple[bytes, str, int]:
    mode = draw(st.sampled_from(modes))
    n = draw(st.integers(min_value=0, max_value=60))
    seed = draw(st.integers(0, 1000))
    data = bytearray(_stream(n, seed=seed, mode=mode))
    for _ in range(draw(st.integers(min_value=0, max_value=8))):
        if not data:
            break
        kind = draw(st.sampled_from(["flip", "drop", "insert", "dup"]))
        pos = draw(st.integers(min_value=0, max_value=len(data) - 1))
        if kind == "flip":
            data[pos] ^= 1 << draw(st.integers(0, 7))
        elif kind == "drop":
            del data[pos : pos + draw(st.integers(1, 50))]
        elif kind == "insert":
            data[pos:pos] = draw(st.binary(min_size=1, max_size=60))
        else:
            data[pos:pos] = data[pos : pos + draw(st.integers(1, 80))]
    return bytes(data), mode, seed


@SETTINGS
@given(case=_mutated_stream(), cuts=st.lists(st.integers(0, 5000), max_size=12))
def test_chunking_invariance_on_mutated_streams(
    case: tuple[bytes, str, int], cuts: list[int]
) -> None:
    data, mode, _ = case
    whole, whole_stats = _decode(data, [], mode)
    chunked, chunked_stats = _decode(data, cuts, mode)
    np.testing.assert_array_equal(whole.seq, chunked.seq)
    np.testing.assert_array_equal(whole.t_us, chunked.t_us)
    np.testing.assert_array_equal(whole.values, chunked.values)
    assert whole_stats == chunked_stats


@SETTINGS
@given(n=st.integers(1, 80), cuts=st.lists(st.integers(0, 4000), max_size=20))
def test_clean_stream_decodes_completely_in_any_chunking(n: int, cuts: list[int]) -> None:
    for mode in ("binary", "ascii"):
        frames, stats = _decode(_stream(n, start_seq=65500, mode=mode), cuts, mode)
        assert len(frames) == n
        assert frames.seq.tolist() == [(65500 + i) % 65536 for i in range(n)]
        assert stats["bytes_skipped"] == 0 and stats["frames_lost"] == 0
        assert stats["crc_errors"] == 0 and stats["malformed"] == 0


@SETTINGS
@given(case=_mutated_stream(modes=("binary",)))
def test_delivered_binary_frames_are_genuine(case: tuple[bytes, str, int]) -> None:
    # bit flips, drops, inserts and duplicates can only remove frames (or repeat sent ones):
    # every delivered binary frame equals the sent frame with the same sequence number
    data, mode, seed = case
    assert mode == "binary"
    frames, stats = _decode(data, [], mode)
    ref, _ = _decode(_stream(60, seed=seed), [], "binary")
    for s, v in zip(frames.seq.tolist(), frames.values, strict=True):
        np.testing.assert_array_equal(v, ref.values[s])
    assert stats["frames"] == len(frames)


@SETTINGS
@given(
    seed=st.integers(0, 1000),
    flips=st.dictionaries(
        st.integers(0, 39), st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.integers(0, 7))
    ),
)
def test_ascii_checksum_rejects_every_single_bit_flip(
    seed: int, flips: dict[int, tuple[float, int]]
) -> None:
    # the XOR checksum sees any one flipped bit of a line (splices of two lines it need not see,
    # so this property is of flips only): every delivered line is a sent one, every line
    # without a flip is delivered
    lines = _stream(40, seed=seed, mode="ascii").splitlines(keepends=True)
    ref, _ = _decode(b"".join(lines), [], "ascii")
    assert len(ref) == 40
    for i, (where, bit) in flips.items():
        line = bytearray(lines[i])
        line[int(where * (len(line) - 1))] ^= 1 << bit  # any byte but the newline
        lines[i] = bytes(line)
    frames, stats = _decode(b"".join(lines), [], "ascii")
    got = frames.seq.tolist()
    assert len(set(got)) == len(got)
    assert set(range(40)) - set(flips) <= set(got)
    np.testing.assert_array_equal(np.diff(frames.t_us), 1000 * np.diff(frames.seq))
    for s, v in zip(got, frames.values, strict=True):
        np.testing.assert_array_equal(v, ref.values[s])
    assert stats["frames"] == len(frames)


@SETTINGS
@given(
    rows=st.lists(st.binary(min_size=0, max_size=40), min_size=1, max_size=20),
    width=st.integers(0, 40),
)
def test_vectorised_crc_equals_bytewise_crc(rows: list[bytes], width: int) -> None:
    padded = [r.ljust(width, b"\0")[:width] for r in rows]
    arr = np.frombuffer(b"".join(padded), dtype=np.uint8).reshape(len(padded), width)
    assert crc16_rows(arr).tolist() == [crc16_ccitt_false(r) for r in padded]
