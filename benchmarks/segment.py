"""Benchmark: segment detection throughput and per-axis fit time.

A hand-held-like recording (500 s at 100 Hz, 37 still poses with random hand rotations between
them, band-limited noise) is segmented and matched against a 37-pose + 36-rotation schedule;
the per-axis fits run on a paper-like tilt sweep's segment table. Prints a table and writes
``benchmarks/results/segment.json``.

    python benchmarks/segment.py           # full run
    python benchmarks/segment.py --quick   # smoke run
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import polars as pl
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation

from strapcal.fit import fit_axes
from strapcal.models import G0
from strapcal.protocols.model import Protocol, Step
from strapcal.schemas import SAMPLES
from strapcal.segment import SEGMENT_COLUMNS, SegmentParams, detect_segments
from strapcal.sensors import get_sensor_model


def handheld_recording(
    *, duration_s: float, fs: float, poses: int, seed: int
) -> tuple[pl.DataFrame, Protocol]:
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    turn_s = 1.5
    hold_s = (duration_s - (poses - 1) * turn_s) / poses
    att = Rotation.identity()
    acc, gyr = [], []
    steps: list[Step] = []
    for k in range(poses):
        n = int(hold_s * fs)
        acc.append(np.tile(att.inv().apply([0.0, 0.0, 1.0]), (n, 1)))
        gyr.append(np.zeros((n, 3)))
        steps.append(Step(kind="static", duration_s=hold_s, label=f"pose {k + 1}"))
        if k + 1 == poses:
            break
        axis = rng.standard_normal(3)
        axis /= np.linalg.norm(axis)
        angle = np.radians(rng.uniform(60, 150))
        m = int(turn_s * fs)
        u = (np.arange(m) + 0.5) / m
        phi = angle * (0.5 - 0.5 * np.cos(np.pi * u))
        rate = angle * 0.5 * np.pi * np.sin(np.pi * u) / turn_s
        rots = [att * Rotation.from_rotvec(axis * p) for p in phi]
        acc.append(np.stack([r.inv().apply([0.0, 0.0, 1.0]) for r in rots]))
        gyr.append(np.degrees(rate)[:, None] * axis[None, :])
        att = rots[-1]
        steps.append(Step(kind="rotation", duration_s=turn_s, label=f"move {k + 1}"))
    a = np.vstack(acc)
    w = np.vstack(gyr)
    n = a.shape[0]
    phi_n = np.exp(-2 * np.pi * 20.0 / fs)
    noise = lfilter([np.sqrt(1 - phi_n**2)], [1, -phi_n], rng.standard_normal((n, 6)), axis=0)
    a = (a + 0.004 * noise[:, :3]) * G0
    w = w + 0.1 * noise[:, 3:]
    samples = pl.DataFrame(
        {
            "unit": ["bench"] * n,
            "session": ["handheld"] * n,
            "t": np.arange(n) / fs,
            **{f"acc_{c}": a[:, j] for j, c in enumerate("xyz")},
            **{f"gyr_{c}": w[:, j] for j, c in enumerate("xyz")},
            "temp_c": np.full(n, 25.0),
            "step": [None] * n,
        },
        schema=SAMPLES,
    )
    proto = Protocol(name="handheld_bench", version=1, description="", steps=tuple(steps))
    return samples, proto


def tilt_segments(step_deg: float, seed: int) -> pl.DataFrame:
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    a = np.radians(np.arange(-90.0, 90.0 + 1e-9, step_deg))
    g = np.zeros((3 * a.size, 3))
    for j, (ax, ref) in enumerate(((0, 2), (1, 2), (2, 0))):
        g[j * a.size : (j + 1) * a.size, ax] = np.sin(a)
        g[j * a.size : (j + 1) * a.size, ref] = np.cos(a)
    m = g.shape[0]
    y = 0.5 + 0.125 * g + rng.standard_normal((m, 3)) * 2e-4
    data: dict[str, object] = {c: [None] * m for c in SEGMENT_COLUMNS}
    data.update(
        unit=["bench"] * m,
        session=["tilt"] * m,
        segment_id=list(range(m)),
        step=list(range(m)),
        kind=["static"] * m,
        n_eff_acc=[150.0] * m,
        saturated=[False] * m,
    )
    for j, c in enumerate("xyz"):
        data[f"cmd_g{c}"] = g[:, j].tolist()
        data[f"mean_acc_{c}"] = y[:, j].tolist()
        data[f"std_acc_{c}"] = [0.003] * m
    return pl.DataFrame(data, schema=SEGMENT_COLUMNS)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short smoke run")
    args = ap.parse_args()
    duration, repeats = (100.0, 3) if args.quick else (500.0, 15)
    fs, poses = 100.0, (9 if args.quick else 37)
    samples, proto = handheld_recording(duration_s=duration, fs=fs, poses=poses, seed=1)
    model = get_sensor_model("si")
    params = SegmentParams()

    def run_detect() -> pl.DataFrame:
        return detect_segments(
            samples,
            protocol=proto,
            sample_rate_hz=fs,
            sensor_model=model,
            acc_raw_unit="m/s^2",
            gyr_raw_unit="deg/s",
            params=params,
        ).segments

    seg = run_detect()  # warm-up
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        seg = run_detect()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    t_detect = statistics.median(times)
    ok_static = seg.filter((pl.col("kind") == "static") & pl.col("rejected").is_null()).height
    ok_rot = seg.filter((pl.col("kind") == "rotation") & pl.col("rejected").is_null()).height

    tilt = tilt_segments(5.0, seed=2)
    fit_axes(tilt, sensor="acc", raw_unit="duty_cycle", full_scale=2.0)
    ft = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fit_axes(tilt, sensor="acc", raw_unit="duty_cycle", full_scale=2.0)
        ft.append(time.perf_counter() - t0)
    t_fit = statistics.median(ft)

    result = {
        "quick": args.quick,
        "samples": samples.height,
        "duration_s": duration,
        "poses": poses,
        "repeats": repeats,
        "detect_median_s": t_detect,
        "detect_samples_per_s": samples.height / t_detect,
        "detect_cpu_median_s": statistics.median(cpu),  # less sensitive to a loaded machine
        "accepted_static": ok_static,
        "accepted_rotations": ok_rot,
        "fit_axes_points": tilt.height,
        "fit_axes_median_s": t_fit,
    }
    print(f"{'metric':<28}{'value':>16}")
    for key, value in result.items():
        text = f"{value:.4g}" if isinstance(value, float) else str(value)
        print(f"{key:<28}{text:>16}")
    out = Path(__file__).resolve().parent / "results" / "segment.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
