"""Ingest throughput: strapcal's CSV/Parquet readers (mapping + all checks) against polars' plain read.

For each format a recording of ``--rows`` samples (a resting unit with noise, timestamps in ms, a
column mapping) is written to a temporary folder, then read ``--repeats`` times with
``pl.read_csv``/``pl.read_parquet`` and with :func:`strapcal.ingest.read_csv` /
:func:`~strapcal.ingest.read_parquet`. Prints a table of median rows/s and the ratio
(strapcal / polars; 1.0 means the checks cost nothing) and writes ``benchmarks/results/ingest.json``.

Usage::

    python benchmarks/ingest.py            # 1e6 rows, 11 repeats
    python benchmarks/ingest.py --quick    # 1e5 rows, 3 repeats (smoke run)
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import polars as pl

from strapcal.ingest import read_csv, read_parquet

MAPPING = {
    "t": "time_ms",
    "acc_x": "ax",
    "acc_y": "ay",
    "acc_z": "az",
    "gyr_x": "gx",
    "gyr_y": "gy",
    "gyr_z": "gz",
    "temp_c": "temperature",
}


def make_frame(n: int, *, rate: float = 200.0, seed: int = 0) -> pl.DataFrame:
    """A resting recording in the file's own column names (timestamps in ms)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    acc = rng.normal(0.0, 0.02, (n, 3))
    acc[:, 2] += 9.80665
    gyr = rng.normal(0.0, 0.1, (n, 3))
    return pl.DataFrame(
        {
            "time_ms": np.arange(n) * (1000.0 / rate),
            "ax": acc[:, 0],
            "ay": acc[:, 1],
            "az": acc[:, 2],
            "gx": gyr[:, 0],
            "gy": gyr[:, 1],
            "gz": gyr[:, 2],
            "temperature": 25.0 + rng.normal(0.0, 0.05, n),
        }
    )


def _median_times(
    a: Callable[[], object], b: Callable[[], object], repeats: int
) -> tuple[float, float]:
    """Median wall times of ``a`` and ``b``, run alternately (so load drift hits both alike)."""
    ta: list[float] = []
    tb: list[float] = []
    for _ in range(repeats):
        for fn, out in ((a, ta), (b, tb)):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
    return statistics.median(ta), statistics.median(tb)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=11)
    ap.add_argument("--quick", action="store_true", help="1e5 rows, 3 repeats")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "ingest.json")
    args = ap.parse_args()
    rows, repeats = (100_000, 3) if args.quick else (args.rows, args.repeats)
    frame = make_frame(rows)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        csv, pq = Path(tmp) / "rec.csv", Path(tmp) / "rec.parquet"
        frame.write_csv(csv)
        frame.write_parquet(pq)
        opts = {"mapping": MAPPING, "time_unit": "ms", "sample_rate_hz": 200.0}
        cases: list[tuple[str, Path, Callable[[], object], Callable[[], object]]] = [
            ("csv", csv, lambda: pl.read_csv(csv), lambda: read_csv(csv, **opts)),
            ("parquet", pq, lambda: pl.read_parquet(pq), lambda: read_parquet(pq, **opts)),
        ]
        for name, path, plain, ours in cases:
            ours()  # warm up (imports, page cache)
            plain()
            t_plain, t_ours = _median_times(plain, ours, repeats)
            results.append(
                {
                    "format": name,
                    "rows": rows,
                    "file_mb": path.stat().st_size / 1e6,
                    "polars_rows_per_s": rows / t_plain,
                    "strapcal_rows_per_s": rows / t_ours,
                    "polars_s": t_plain,
                    "strapcal_s": t_ours,
                    "ratio": t_plain / t_ours,
                }
            )
    print(
        f"{'format':<8} {'rows':>9} {'MB':>7} {'polars rows/s':>14} {'strapcal rows/s':>16} {'ratio':>6}"
    )
    for r in results:
        print(
            f"{r['format']:<8} {r['rows']:>9} {r['file_mb']:>7.1f} {r['polars_rows_per_s']:>14.3g} "
            f"{r['strapcal_rows_per_s']:>16.3g} {r['ratio']:>6.2f}"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"repeats": repeats, "results": results}, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
