"""Serial decoder benchmark: throughput (frames/s, one core) and a fuzz run that must not raise.

Usage: ``python benchmarks/serial_decoder.py [--quick] [--fuzz N]``; writes
``benchmarks/results/serial_decoder.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from strapcal.serial.decoder import make_decoder
from strapcal.serial.wire import encode_ascii, encode_binary


def _stream(n: int, mode: str, rng: np.random.Generator) -> bytes:
    seq = np.arange(n)
    values = rng.normal(size=(n, 7))
    if mode == "ascii":
        return encode_ascii(seq=seq, t_us=1000 * seq, values=values)
    return encode_binary(seq=seq, t_us=1000 * seq, values=values)


def throughput(mode: str, *, n: int, chunk: int, repeats: int) -> dict[str, float]:
    rng = np.random.default_rng(0)
    data = _stream(n, mode, rng)
    rates = []
    for _ in range(repeats):
        dec = make_decoder(mode)
        t0 = time.perf_counter()
        got = 0
        for i in range(0, len(data), chunk):
            got += len(dec.feed(data[i : i + chunk]))
        dec.finish()
        el = time.perf_counter() - t0
        if got != n:
            raise SystemExit(f"{mode}: decoded {got} of {n} frames")
        rates.append(n / el)
    return {"frames": n, "chunk_bytes": chunk, "median_frames_per_s": statistics.median(rates)}


def _mutate(data: bytearray, rng: np.random.Generator) -> bytearray:
    for _ in range(int(rng.integers(1, 6))):
        if not data:
            break
        pos = int(rng.integers(0, len(data)))
        kind = int(rng.integers(0, 4))
        if kind == 0:
            data[pos] ^= 1 << int(rng.integers(0, 8))
        elif kind == 1:
            del data[pos : pos + int(rng.integers(1, 40))]
        elif kind == 2:
            data[pos:pos] = rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
        else:
            data[pos:pos] = data[pos : pos + int(rng.integers(1, 80))]
    return data


def fuzz(n_inputs: int, *, seed: int = 1) -> dict[str, int]:
    rng = np.random.default_rng(seed)
    base = {m: _stream(8, m, rng) for m in ("binary", "ascii")}
    counts = {"inputs": 0, "random": 0, "mutated": 0, "frames": 0, "exceptions": 0}
    for i in range(n_inputs):
        mode = "binary" if i % 2 == 0 else "ascii"
        if i % 4 < 2:
            data = rng.integers(0, 256, int(rng.integers(0, 200)), dtype=np.uint8).tobytes()
            counts["random"] += 1
        else:
            data = bytes(_mutate(bytearray(base[mode]), rng))
            counts["mutated"] += 1
        dec = make_decoder(mode)
        try:
            cut = int(rng.integers(0, len(data) + 1))
            counts["frames"] += len(dec.feed(data[:cut])) + len(dec.feed(data[cut:]))
            dec.finish()
        except Exception:  # noqa: BLE001 - the point of the fuzz run is to count these
            counts["exceptions"] += 1
        counts["inputs"] += 1
    return counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="smoke run")
    ap.add_argument("--fuzz", type=int, default=None, help="number of fuzz inputs (1e6)")
    args = ap.parse_args()
    n = 200_000 if args.quick else 2_000_000
    n_fuzz = args.fuzz if args.fuzz is not None else (10_000 if args.quick else 1_000_000)
    rows = {
        "binary_64KiB": throughput("binary", n=n, chunk=1 << 16, repeats=3),
        "binary_1MiB": throughput("binary", n=n, chunk=1 << 20, repeats=3),
        "ascii_64KiB": throughput("ascii", n=n // 10, chunk=1 << 16, repeats=3),
    }
    print(f"{'case':<14} {'frames':>10} {'chunk':>9} {'frames/s':>14}")
    for name, r in rows.items():
        print(
            f"{name:<14} {r['frames']:>10} {r['chunk_bytes']:>9} {r['median_frames_per_s']:>14,.0f}"
        )
    t0 = time.perf_counter()
    fz = fuzz(n_fuzz)
    fz_s = time.perf_counter() - t0
    print(
        f"fuzz: {fz['inputs']} inputs ({fz['random']} random, {fz['mutated']} mutated), "
        f"{fz['frames']} frames decoded, {fz['exceptions']} exceptions, {fz_s:.1f} s"
    )
    out = Path(__file__).parent / "results" / "serial_decoder.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"throughput": rows, "fuzz": fz, "fuzz_s": fz_s}, indent=1))
    if fz["exceptions"]:
        raise SystemExit("decoder raised during the fuzz run")


if __name__ == "__main__":
    main()
