"""Fleet scale: a simulated fleet through the whole pipeline, with 1 and 2 workers.

The fleet project is ``benchmarks/fleet/pipeline.yaml`` (each unit recorded in the 18-position
and 18-rate protocols at 5, 25 and 45 C; triad fits, temperature model, unit report, registry,
audit, fleet report), copied into a temporary folder with ``N`` units. Each configuration runs in
a fresh child process (so peak memory is its own) through :func:`strapcal.api.run` on a cold
cache. Reported:

- units per second with ``-j 1`` and ``-j 2`` (process executor) and the scaling ratio;
- per-unit time by stage (the stage function's own seconds from the engine's run report, plus
  the store I/O and engine overhead), and the collect stages' totals;
- peak memory: the driver (``RUSAGE_SELF``), the worker processes (``RUSAGE_CHILDREN``) and the
  engine's own worker peak;
- linear growth: ``-j 2`` runs at ``N/4``, ``N/2`` and ``N``, wall time per unit at each size and a
  straight-line fit ``wall = a + b N``.

``--executor dask`` adds a run on a ``distributed.LocalCluster`` with two single-threaded workers.

Usage: ``python benchmarks/fleet.py [--units N] [--quick] [--executor dask]
[--sample-rate HZ] [--no-scaling]``; writes ``benchmarks/results/fleet.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import yaml

HERE = Path(__file__).resolve().parent
TEMPLATE = HERE / "fleet" / "pipeline.yaml"


def make_project(root: Path, *, n_units: int, sample_rate_hz: float | None) -> Path:
    """A fleet project of ``n_units`` units from the template in ``root``."""
    doc = yaml.safe_load(TEMPLATE.read_text())
    doc["units"] = [f"fleet-{i:05d}" for i in range(1, n_units + 1)]
    if sample_rate_hz is not None:
        doc["params"]["sample_rate_hz"] = float(sample_rate_hz)
    root.mkdir(parents=True, exist_ok=True)
    (root / "pipeline.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    return root


def child(project: Path, *, jobs: int, executor: str, address: str | None) -> dict[str, Any]:
    """Run the project once (in this process) and return timings and peak memory."""
    from strapcal import api

    t0 = time.perf_counter()
    report = api.run(
        project=project,
        jobs=jobs,
        executor=executor,  # type: ignore[arg-type]
        address=address,
        quiet=True,
        keep_going=True,
    )
    wall = time.perf_counter() - t0
    self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    by_stage: dict[str, dict[str, float]] = defaultdict(
        lambda: {"n": 0, "stage_s": 0.0, "io_s": 0.0, "overhead_s": 0.0}
    )
    for iid, sec in report.stage_seconds.items():
        name = iid.split("@", 1)[0]
        agg = by_stage[name]
        agg["n"] += 1
        agg["stage_s"] += sec
        agg["io_s"] += report.io_seconds.get(iid, 0.0)
        agg["overhead_s"] += report.overhead_seconds.get(iid, 0.0)
    return {
        "ok": report.ok,
        "failed": report.failed,
        "executed": len(report.executed),
        "wall_s": wall,
        "engine_wall_s": report.wall_seconds,
        "driver_peak_rss_mb": self_kb / 1024.0,
        "children_peak_rss_mb": child_kb / 1024.0,
        "worker_peak_rss_mb": report.worker_peak_rss_kb / 1024.0,
        "stages": dict(by_stage),
    }


def run_config(
    *,
    n_units: int,
    jobs: int,
    executor: str,
    sample_rate_hz: float | None,
    address: str | None = None,
) -> dict[str, Any]:
    """One cold run of an ``n_units`` fleet in a fresh child process."""
    tmp = Path(tempfile.mkdtemp(prefix="strapcal-fleet-"))
    try:
        project = make_project(tmp / "proj", n_units=n_units, sample_rate_hz=sample_rate_hz)
        cmd = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--child",
            str(project),
            "--jobs",
            str(jobs),
            "--executor",
            executor,
        ]
        if address:
            cmd += ["--address", address]
        res = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if res.returncode != 0 or not res.stdout.strip():
            raise SystemExit(f"fleet run failed ({n_units} units, -j {jobs}): {res.stderr[-2000:]}")
        out: dict[str, Any] = json.loads(res.stdout.strip().splitlines()[-1])
        out.update(units=n_units, jobs=jobs, executor=executor)
        out["units_per_s"] = n_units / out["wall_s"]
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _per_unit_table(run: dict[str, Any]) -> list[tuple[str, int, float, float, float]]:
    rows = []
    for name, agg in sorted(run["stages"].items(), key=lambda kv: -kv[1]["stage_s"]):
        n = int(agg["n"])
        rows.append((name, n, agg["stage_s"] / n, agg["io_s"] / n, agg["overhead_s"] / n))
    return rows


def _line(xs: list[float], ys: list[float]) -> tuple[float, float, float]:
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    b = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx
    a = my - b * mx
    ss_tot = sum((y - my) ** 2 for y in ys)
    ss_res = sum((y - a - b * x) ** 2 for x, y in zip(xs, ys, strict=True))
    return a, b, 1.0 - ss_res / ss_tot if ss_tot > 0 else 1.0


def main() -> None:
    """Parse the options, run the configurations, print tables and write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=None, help="fleet size N (default 1000)")
    ap.add_argument("--quick", action="store_true", help="smoke run: 8 units")
    ap.add_argument("--executor", choices=("processes", "dask"), default="processes")
    ap.add_argument("--sample-rate", type=float, default=None, help="override the template's")
    ap.add_argument("--no-scaling", action="store_true", help="skip the N/4, N/2 runs")
    ap.add_argument(
        "--workers", default="1,2", help="worker counts of the full-size runs (default 1,2)"
    )
    ap.add_argument("--child", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--jobs", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--address", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        executor = "dask" if args.address else "processes"
        print(
            json.dumps(child(args.child, jobs=args.jobs, executor=executor, address=args.address))
        )
        return
    n = args.units or (8 if args.quick else 1000)
    rate = args.sample_rate
    t_start = time.perf_counter()
    runs: dict[str, dict[str, Any]] = {}
    worker_counts = sorted({int(w) for w in args.workers.split(",")})
    for jobs in worker_counts:
        runs[f"j{jobs}"] = run_config(
            n_units=n, jobs=jobs, executor="processes", sample_rate_hz=rate
        )
        r = runs[f"j{jobs}"]
        print(
            f"-j {jobs}: {n} units in {r['wall_s']:.1f} s = {r['units_per_s']:.2f} units/s",
            flush=True,
        )
    scaling: list[dict[str, Any]] = []
    if not args.no_scaling and n >= 8:
        for size in (max(n // 4, 2), max(n // 2, 2)):
            scaling.append(
                run_config(n_units=size, jobs=2, executor="processes", sample_rate_hz=rate)
            )
        scaling.append(
            runs["j2"]
            if "j2" in runs
            else run_config(n_units=n, jobs=2, executor="processes", sample_rate_hz=rate)
        )
    if args.executor == "dask":
        from distributed import LocalCluster

        with LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        ) as cluster:
            runs["dask"] = run_config(
                n_units=n,
                jobs=2,
                executor="dask",
                sample_rate_hz=rate,
                address=cluster.scheduler_address,
            )
        print(f"dask: {n} units in {runs['dask']['wall_s']:.1f} s", flush=True)

    first = runs[f"j{worker_counts[0]}"]
    ratio = (
        runs["j2"]["units_per_s"] / runs["j1"]["units_per_s"]
        if "j1" in runs and "j2" in runs
        else None
    )
    template = yaml.safe_load(TEMPLATE.read_text())
    eff_rate = rate or template["params"]["sample_rate_hz"]
    print()
    print(
        f"fleet: {n} units x 6 sessions (3 temperatures x 2 protocols) at {eff_rate:g} Hz, cpus={os.cpu_count()}"
    )
    print(
        f"{'config':10} {'wall s':>8} {'units/s':>8} {'driver MB':>10} {'workers MB':>11} {'ok':>4}"
    )
    for name, r in runs.items():
        print(
            f"{name:10} {r['wall_s']:8.1f} {r['units_per_s']:8.2f} {r['driver_peak_rss_mb']:10.0f} "
            f"{max(r['children_peak_rss_mb'], r['worker_peak_rss_mb']):11.0f} {str(r['ok']):>4}"
        )
    if ratio is not None:
        print(f"scaling -j 2 / -j 1: {ratio:.2f}x")
    failed = {k: r["failed"] for k, r in runs.items() if r["failed"]}
    if failed:
        print(f"failed instances: {failed}")
    print()
    print(
        f"per-unit seconds by stage (-j {worker_counts[0]} run; stage function / store I/O / "
        "engine overhead):"
    )
    print(f"{'stage':14} {'n':>6} {'stage':>8} {'io':>8} {'overhead':>9}")
    total = 0.0
    for name, cnt, st, io, ov in _per_unit_table(first):
        total += (st + io + ov) * cnt
        print(f"{name:14} {cnt:6d} {st:8.3f} {io:8.3f} {ov:9.3f}")
    print(f"sum over instances / units: {total / n:.3f} s per unit")
    lin: dict[str, Any] = {}
    if scaling:
        xs = [float(s["units"]) for s in scaling]
        ys = [float(s["wall_s"]) for s in scaling]
        a, b, r2 = _line(xs, ys)
        lin = {
            "sizes": xs,
            "wall_s": ys,
            "wall_per_unit_s": [y / x for x, y in zip(xs, ys, strict=True)],
            "intercept_s": a,
            "slope_s_per_unit": b,
            "r2": r2,
        }
        print()
        print(
            "growth (-j 2): "
            + ", ".join(
                f"N={int(x)}: {y:.1f} s ({y / x:.3f} s/unit)" for x, y in zip(xs, ys, strict=True)
            )
        )
        print(f"  wall = {a:.1f} s + {b:.3f} s x N  (R^2 = {r2:.4f})")
        if n < 1000:
            print(f"  extrapolated to 1000 units at -j 2: {a + 1000 * b:.0f} s")
    out = {
        "units": n,
        "sample_rate_hz": eff_rate,
        "cpus": os.cpu_count(),
        "runs": runs,
        "scaling_ratio_j2_over_j1": ratio,
        "growth": lin,
        "scaling_runs": [{k: v for k, v in s.items() if k != "stages"} for s in scaling],
        "seconds": time.perf_counter() - t_start,
    }
    path = HERE / "results" / "fleet.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
