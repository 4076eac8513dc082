"""Engine benchmark: cold run, no-op rerun, scheduling overhead per instance, peak RSS.

Usage::

    python benchmarks/engine.py            # 1000 units
    python benchmarks/engine.py --quick    # 50 units
    python benchmarks/engine.py --units 200 --stages toy -j 2

``--stages default`` runs the example project (``strapcal init --example``, the repository's own
pipeline: simulation, segments, per-axis, triad and convex fits, temperature model, certificates,
registry, audit, fleet report) over N explicit units; ``--stages toy`` runs four stages of
realistic data size
written into the project as a plugin: a source stage parsing a 160 kB raw file per unit into a
10 000-row table, a per-segment aggregation, a small least-squares fit with a metrics table, and a
fleet collect stage. Prints a table and writes ``benchmarks/results/engine.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PLUGIN = """
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import polars as pl

from strapcal.pipeline.registry import StageContext, Table, stage


@dataclass(frozen=True)
class P:
    n_segments: int = 20


@stage("bench.source", params=P, outputs={"samples": Table()}, sources=True)
def source(ctx: StageContext, params: P) -> dict[str, pl.DataFrame]:
    raw = np.frombuffer(ctx.sources["s1/raw.bin"], dtype="<f8").reshape(-1, 2)
    t = np.arange(raw.shape[0], dtype=np.float64) / 100.0
    return {"samples": pl.DataFrame({"unit": [ctx.unit] * raw.shape[0], "t": t, "x": raw[:, 0], "y": raw[:, 1]})}


@stage("bench.segment", params=P, inputs=("samples",), outputs={"segments": Table()})
def segment(ctx: StageContext, params: P) -> dict[str, pl.DataFrame]:
    df = ctx.table("samples").with_columns(
        (pl.int_range(pl.len()) * params.n_segments // pl.len()).alias("seg")
    )
    agg = df.group_by("unit", "seg").agg(pl.col("x").mean(), pl.col("y").mean(), pl.col("t").mean())
    return {"segments": agg.sort("seg")}


@stage("bench.fit", params=P, inputs=("segments",), outputs={"coef": Table(), "metrics": Table()})
def fit(ctx: StageContext, params: P) -> dict[str, pl.DataFrame]:
    seg = ctx.table("segments")
    a = np.column_stack([seg["x"].to_numpy(), np.ones(seg.height)])
    beta, *_ = np.linalg.lstsq(a, seg["y"].to_numpy(), rcond=None)
    res = float(np.sqrt(np.mean((a @ beta - seg["y"].to_numpy()) ** 2)))
    return {
        "coef": pl.DataFrame({"unit": [ctx.unit] * 2, "parameter": ["slope", "offset"], "value": beta}),
        "metrics": pl.DataFrame({"metric": ["rms"], "value": [res]}),
    }


@stage("bench.fleet", params=P, inputs=("coef",), outputs={"fleet": Table()}, scope="fleet")
def fleet(ctx: StageContext, params: P) -> dict[str, pl.DataFrame]:
    coef = ctx.table("coef")
    return {"fleet": coef.group_by("parameter").agg(pl.col("value").mean(), pl.col("value").std().alias("std")).sort("parameter")}
"""

TOY_PIPELINE = """schema: 1
project: bench
units: {glob: "imu-*"}
plugins: [bench_stages.py]
stages:
  ingest: {uses: bench.source}
  segment: {uses: bench.segment, deps: {samples: ingest.samples}}
  fit: {uses: bench.fit, deps: [segment.segments]}
  fleet: {uses: bench.fleet, collect: units, deps: [fit.coef]}
"""


def make_toy(root: Path, n: int) -> None:
    import numpy as np

    rng = np.random.default_rng(np.random.SeedSequence(2024))
    for i in range(n):
        d = root / "datasets" / f"imu-{i:04d}" / "s1"
        d.mkdir(parents=True)
        data = rng.normal(size=(10_000, 2)).astype("<f8")
        data[:, 1] += 0.5 * data[:, 0]
        (d / "raw.bin").write_bytes(data.tobytes())
    (root / "bench_stages.py").write_text(PLUGIN)
    (root / "pipeline.yaml").write_text(TOY_PIPELINE)


def make_default(root: Path, n: int) -> None:
    import re

    import strapcal.api as api

    api.init_project(path=root, example=True)
    text = (root / "pipeline.yaml").read_text()
    units = "[" + ", ".join(f"imu-{i:04d}" for i in range(n)) + "]"
    (root / "pipeline.yaml").write_text(re.sub(r"(?m)^units:.*$", f"units: {units}", text))


def cli_noop(root: Path, jobs: int) -> float:
    t0 = time.perf_counter()
    subprocess.run(
        [
            sys.executable,
            "-c",
            "from strapcal.cli import main; main()",
            "run",
            "-q",
            "-j",
            str(jobs),
            "--project",
            str(root),
        ],
        check=True,
    )
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=1000)
    ap.add_argument("--quick", action="store_true", help="50 units")
    ap.add_argument("--stages", choices=("auto", "default", "toy"), default="auto")
    ap.add_argument("-j", "--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "engine.json")
    args = ap.parse_args()
    n = 50 if args.quick else args.units

    import strapcal.api as api
    from strapcal.pipeline.registry import all_stages

    t_imp = time.perf_counter()
    all_stages()
    import_s = time.perf_counter() - t_imp
    kind = args.stages
    if kind == "auto":
        from importlib import resources

        template = (resources.files("strapcal") / "templates/example/pipeline.yaml").read_text()
        ready = "sim.simulate" in all_stages() and "sim.simulate" in template
        kind = "default" if ready else "toy"
    with tempfile.TemporaryDirectory(prefix="strapcal-bench-") as tmp:
        root = Path(tmp) / "project"
        root.mkdir()
        (make_default if kind == "default" else make_toy)(root, n)
        cold = api.run(project=root, jobs=args.jobs, quiet=True)
        if not cold.ok:
            raise SystemExit(f"cold run failed: {dict(list(cold.failed.items())[:3])}")
        driver_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        worker_rss = cold.worker_peak_rss_kb / 1024  # reported by each worker about itself
        noop_api = api.run(project=root, jobs=args.jobs, quiet=True)
        assert noop_api.executed == [], "no-op rerun executed stages"
        noop_cli = statistics.median(cli_noop(root, args.jobs) for _ in range(5))
        n_inst = len(cold.executed)
        overhead = sorted(cold.overhead_seconds.values())
        sched = sorted(cold.overhead_seconds[i] - cold.io_seconds[i] for i in cold.executed)
        writes = sorted(cold.io_seconds.values())
        stage_s = sum(cold.stage_seconds.values())
        result = {
            "stages": kind,
            "units": n,
            "instances": n_inst,
            "jobs": args.jobs,
            "cold_seconds": cold.wall_seconds,
            "cold_seconds_per_unit": cold.wall_seconds / n,
            "stage_function_seconds_total": stage_s,
            "noop_engine_seconds": noop_api.wall_seconds,
            "noop_cli_seconds": noop_cli,
            "overhead_ms_median": 1e3 * statistics.median(overhead),
            "overhead_ms_p90": 1e3 * overhead[int(0.9 * (len(overhead) - 1))],
            "scheduling_ms_median": 1e3 * statistics.median(sched),
            "store_io_ms_median": 1e3 * statistics.median(writes),
            "noop_ms_per_instance": 1e3 * noop_api.wall_seconds / n_inst,
            "driver_peak_rss_mb": driver_rss,
            "worker_peak_rss_mb": worker_rss,
        }
    rows = [
        ("stages used", kind, ""),
        ("units / instances", f"{n} / {n_inst}", ""),
        (
            "cold run",
            f"{result['cold_seconds']:.2f} s ({1e3 * result['cold_seconds_per_unit']:.1f} ms/unit)",
            "",
        ),
        ("no-op rerun (engine)", f"{result['noop_engine_seconds']:.3f} s", "<= 2 s"),
        ("no-op rerun (CLI process)", f"{noop_cli:.3f} s (median of 5)", "<= 2 s"),
        (
            "overhead/instance median",
            f"{result['overhead_ms_median']:.2f} ms (p90 {result['overhead_ms_p90']:.2f})",
            "",
        ),
        (
            "  of which store I/O",
            f"{result['store_io_ms_median']:.2f} ms (parquet read/write, hash, fsync)",
            "",
        ),
        ("  scheduling (rest)", f"{result['scheduling_ms_median']:.2f} ms", "<= 2 ms"),
        ("peak RSS driver", f"{driver_rss:.0f} MB", ""),
        ("peak RSS worker", f"{worker_rss:.0f} MB", ""),
        ("driver import of stage modules", f"{import_s:.2f} s (inside the CLI no-op)", ""),
    ]
    w = max(len(r[0]) for r in rows)
    for name, value, target in rows:
        print(f"{name:<{w}}  {value:<34} {target}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    os.environ.setdefault("POLARS_MAX_THREADS", "1")
    main()
