"""Benchmark: report generation time per unit and for a fleet.

Per unit: realistic certificate inputs (4 sessions, ~200 segments, 100k samples, Figs. 6-11,
residuals, Allan deviation, timeline); the target is <= 0.3 s per unit including figures.
Fleet: the fleet report over 1000 units (distributions of every coefficient, robust z, links).

Prints a table and writes ``benchmarks/results/report.json``.

Usage::

    python benchmarks/report.py            # full run
    python benchmarks/report.py --quick    # smoke run (smaller fleet, fewer repeats)
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import polars as pl

from strapcal.report import ReportParams, render_fleet_report, render_unit_report
from strapcal.report.demo import demo_fleet_coefficients, demo_unit_inputs

RESULTS = Path(__file__).resolve().parent / "results"


def _time(fn: Any, repeats: int) -> tuple[float, list[float], list[float], bytes]:
    """First-call wall time, then wall and process CPU times of ``repeats`` further calls."""
    t0 = time.perf_counter()
    out = fn()
    cold = time.perf_counter() - t0
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        again = fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        if again != out:
            raise SystemExit("report output is not deterministic")
    return cold, times, cpu, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke run")
    args = ap.parse_args()
    repeats = 3 if args.quick else 15
    n_units = 100 if args.quick else 1000
    params = ReportParams()
    rows = []

    units = ["imu-001", "imu-002", "imu-003"]
    unit_times: list[float] = []
    unit_cpu: list[float] = []
    colds = []
    size = 0
    for i, u in enumerate(units[: 1 if args.quick else 3]):
        inputs = demo_unit_inputs(unit=u, seed=i, n_sessions=4, n_segments=200, n_samples=100_000)
        cold, times, cpu, out = _time(
            lambda u=u, inputs=inputs: render_unit_report(unit=u, inputs=inputs, params=params),
            repeats,
        )
        colds.append(cold)
        unit_times += times
        unit_cpu += cpu
        size = len(out)
    n_seg = inputs["segments"].height
    n_smp = inputs["samples"].height
    rows.append(
        {
            "case": f"unit certificate (4 sessions, {n_seg} segments, {n_smp} samples)",
            "median_s": statistics.median(unit_times),
            "median_cpu_s": statistics.median(unit_cpu),
            "max_s": max(unit_times),
            "first_call_s": colds[0],
            "runs": len(unit_times),
            "html_bytes": size,
        }
    )

    d = demo_fleet_coefficients(n_units=n_units, seed=1)
    co = d["coefficients"].with_columns(
        pl.when((pl.col("unit") == "imu-0007") & (pl.col("parameter") == "b_y"))
        .then(5.0)
        .otherwise(pl.col("value"))
        .alias("value")
    )
    fleet_inputs = {"sessions": d["sessions"], "acc_coefficients": co}
    cold, times, cpu, out = _time(
        lambda: render_fleet_report(units=(), inputs=fleet_inputs, params=params),
        max(3, repeats // 3),
    )
    rows.append(
        {
            "case": f"fleet report ({n_units} units, {co.height} coefficient rows)",
            "median_s": statistics.median(times),
            "median_cpu_s": statistics.median(cpu),
            "max_s": max(times),
            "first_call_s": cold,
            "runs": len(times),
            "html_bytes": len(out),
        }
    )

    print(
        f"{'case':<62} {'median s':>9} {'cpu s':>7} {'max s':>7} {'first s':>8} {'runs':>5} "
        f"{'KiB':>5}"
    )
    for r in rows:
        print(
            f"{r['case']:<62} {r['median_s']:>9.4f} {r['median_cpu_s']:>7.4f} {r['max_s']:>7.3f} "
            f"{r['first_call_s']:>8.3f} {r['runs']:>5d} {r['html_bytes'] / 1024:>5.0f}"
        )
    print("median s: wall time; cpu s: process CPU time (all threads); the machine may be shared")
    RESULTS.mkdir(parents=True, exist_ok=True)
    out_path = RESULTS / "report.json"
    out_path.write_text(json.dumps({"quick": args.quick, "results": rows}, indent=2) + "\n")
    print(f"wrote {out_path}")


if __name__ == "__main__":
    main()
