"""Hand-held calibration benchmark: accuracy against the Cramer-Rao bound, and speed.

Accuracy: Monte Carlo over random poses (37 poses, two-leg free rotations between them, exact
kinematics); RMSE of every gyro parameter against the bound ``(J^T Sigma^-1 J)^-1`` of the
weighted residual model (the fit's own covariance, evaluated at each estimate; median over runs).

Speed: a recording like a real hand-held session (simulator ``consumer_mems`` preset, raw counts,
100 Hz, ~500 s, 37 poses): in-process compute of segments + accelerometer + gyro fits, the same
command's code path in-process (read, segments, fits, JSON document), and the wall time of the
real one-shot process ``strapcal calibrate FILE --protocol handheld37.yaml --sensor-preset
mpu6050 --json`` (the console script of this interpreter), median of several runs, with the
load average sampled before each run. The command's gyro coefficients are checked against the
simulator's truth (largest ``|value - truth| / se``).

Usage: ``python benchmarks/handheld.py [--quick]``; writes ``benchmarks/results/handheld.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from strapcal.fit.handheld import fit_handheld
from strapcal.models import GYR_PARAMS, acc_inverse, gyr_inverse

P_ACC = np.r_[1e-3, -2e-3, 5e-4, 0.05, -0.03, 0.08, 0.01, -0.005, 0.003, 0, 0, 0]
Q_GYR = np.r_[2e-3, -1e-3, 3e-3, -2e-3, 1e-3, 4e-3, 0.5, -0.3, 0.2, 0.02, -0.01, 0.015]
SNL = {"S_nl_x": 0.0, "S_nl_y": 0.0, "S_nl_z": 0.0}
NAMES = GYR_PARAMS


def _exp(phi: np.ndarray) -> np.ndarray:
    a = float(np.linalg.norm(phi))
    if a < 1e-12:
        return np.eye(3)
    k = phi / a
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * kx + (1 - math.cos(a)) * kx @ kx


def _log(r: np.ndarray) -> np.ndarray:
    a = math.acos(max(-1.0, min(1.0, (np.trace(r) - 1) / 2)))
    if a < 1e-12:
        return np.zeros(3)
    return (
        a / (2 * math.sin(a)) * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    )


def simulate(seed: int, n_poses: int = 37, fs: float = 100.0, t_static: float = 6.0, t_move: float = 7.0,
             sd_acc: float = 0.02, sd_gyr: float = 0.05, g: float = 9.81):  # fmt: skip
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    rs = [np.eye(3)]
    for _ in range(n_poses - 1):
        v = rng.normal(size=3)
        rs.append(rs[-1] @ _exp(v * rng.uniform(0.6, 2.2) / np.linalg.norm(v)))
    ns, nm = int(t_static * fs), int(t_move * fs)
    w_true, f_true, static, i = [], [], [], 0
    up = np.array([0.0, 0.0, g])
    for k in range(n_poses):
        w_true.append(np.zeros((ns, 3)))
        f_true.append(np.tile(rs[k].T @ up, (ns, 1)))
        static.append((i, i + ns))
        i += ns
        if k == n_poses - 1:
            break
        mid = _exp(rng.normal(size=3) * 0.4)
        r = rs[k].copy()
        for leg in (mid, mid.T @ rs[k].T @ rs[k + 1]):
            n = nm // 2
            w = _log(leg) * fs / n
            w_true.append(np.tile(np.degrees(w), (n, 1)))
            f_true.append(np.array([(r @ _exp(w / fs * j)).T @ up for j in range(n)]))
            r = r @ leg
            i += n
    wt, ft = np.vstack(w_true), np.vstack(f_true)
    t = np.arange(len(wt)) / fs
    w_o = gyr_inverse(Q_GYR, wt) + rng.normal(scale=sd_gyr, size=wt.shape)
    f_o = acc_inverse(P_ACC, ft) + rng.normal(scale=sd_acc, size=ft.shape)
    return t, f_o, w_o, np.array(static)


def accuracy(runs: int) -> dict[str, object]:
    est, ses, acc_err, acc_se = [], [], [], []
    for s in range(runs):
        t, f, w, st = simulate(1000 + s)
        fit = fit_handheld(t=t, f_o=f, w_o=w, static=st, g_local=9.81, acc_fixed=SNL)
        est.append(fit.gyr_vector)
        ses.append([fit.gyr_se[n] for n in NAMES])
        acc_err.append(
            [(fit.acc.params[n] or 0.0) - P_ACC[j] for j, n in enumerate(fit.acc.names)][:9]
        )
        acc_se.append([fit.acc.se[n] or np.nan for n in fit.acc.names][:9])
    e = np.array(est) - Q_GYR
    rmse = np.sqrt(np.mean(e**2, axis=0))
    crlb = np.median(np.array(ses, dtype=float), axis=0)
    ratio = rmse / crlb
    arm = np.sqrt(np.mean(np.array(acc_err) ** 2, axis=0))
    acrlb = np.nanmedian(np.array(acc_se, dtype=float), axis=0)
    return {
        "runs": runs,
        "gyr": {
            n: {"rmse": float(rmse[j]), "crlb": float(crlb[j]), "ratio": float(ratio[j])}
            for j, n in enumerate(NAMES)
        },
        "gyr_ratio_max": float(ratio.max()),
        "gyr_ratio_median": float(np.median(ratio)),
        "acc_ratio_max": float(np.max(arm / acrlb)),
    }


def _protocol_yaml(n: int) -> str:
    return f"""name: handheld37
version: 1
description: hand-held benchmark, {n} poses
sensor: both
options: {{n_poses: {n}, initial_rest_s: 5, min_static_s: 2}}
steps:
  - {{kind: static, duration_s: 8, label: initial rest}}
  - repeat:
      times: {n - 1}
      steps:
        - {{kind: rotation, duration_s: 6, label: 'move {{i}}'}}
        - {{kind: static, duration_s: 7.5, label: 'pose {{i}}'}}
"""


def _command() -> list[str]:
    """The real ``strapcal`` console script of this interpreter (or its exact equivalent)."""
    script = Path(sys.executable).with_name("strapcal")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from strapcal.cli import main; sys.exit(main())"]


def speed(repeats: int) -> dict[str, object]:
    import os
    import resource

    import polars as pl

    from strapcal import protocols
    from strapcal.cli.calibrate import _calibrate
    from strapcal.models import G0
    from strapcal.segment.detect import SegmentParams, detect_segments
    from strapcal.sensors import get_sensor_model
    from strapcal.sim import draw_unit, get_preset, simulate_session, truth_coefficients

    text = _protocol_yaml(37)
    proto = protocols.parse(text, source="handheld37")
    unit = draw_unit(get_preset("consumer_mems"), unit="hh-0001", seed=3)
    sim = simulate_session(unit, proto, session="hh", seed=3, sample_rate_hz=100.0)
    samples = sim.samples
    model = get_sensor_model(sim.meta.sensor_model)
    times, cpu = [], []
    n_poses = 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        c0 = time.process_time()
        seg = detect_segments(samples, protocol=proto, sample_rate_hz=100.0, sensor_model=model,
                              acc_raw_unit="counts", gyr_raw_unit="counts", params=SegmentParams()).segments  # fmt: skip
        st = seg.filter((pl.col("kind") == "static") & pl.col("rejected").is_null()).sort("t_start")
        xa = samples.select(["acc_x", "acc_y", "acc_z"]).to_numpy()
        xg = samples.select(["gyr_x", "gyr_y", "gyr_z"]).to_numpy()
        fit = fit_handheld(t=samples["t"].to_numpy(), f_o=G0 * (xa - model.acc.offset) / model.acc.scale,
                           w_o=(xg - model.gyr.offset) / model.gyr.scale,
                           static=st.select(["i_start", "i_end"]).to_numpy(), g_local=G0,
                           saturated=np.any((xg <= model.gyr.rail_low) | (xg >= model.gyr.rail_high), axis=1),
                           acc_fixed=SNL)  # fmt: skip
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        n_poses = fit.n_poses
    truth = truth_coefficients(unit, unit="hh-0001", session="hh", relative_to="nominal")
    tv = {(r["sensor"], r["parameter"]): r["value"] for r in truth.iter_rows(named=True)}
    with tempfile.TemporaryDirectory() as d:
        sp, pp = Path(d) / "handheld.parquet", Path(d) / "handheld37.yaml"
        samples.drop("step").write_parquet(sp)
        pp.write_text(text)
        # the command's own code path in-process: read, segments, fits, JSON document
        doc_times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            _calibrate(file=sp, gyro_file=None, protocol=str(pp), gyro_protocol="eighteen_rate",
                       sensor_preset=model.name, raw_units=None, sample_rate=None, gravity=None,
                       method=None)  # fmt: skip
            doc_times.append(time.perf_counter() - t0)
        cmd = [*_command(), "calibrate", str(sp), "--protocol", str(pp),
               "--sensor-preset", model.name, "--json"]  # fmt: skip
        walls, child_cpu, loads = [], [], []
        out = None
        for _ in range(max(repeats, 3)):
            loads.append(os.getloadavg()[0])
            t0 = time.perf_counter()
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            out = subprocess.run(cmd, capture_output=True, text=True, check=True)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            walls.append(time.perf_counter() - t0)
            child_cpu.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
        if out is None:
            raise RuntimeError("no process run")
        doc = json.loads(out.stdout)
    gyr = [c for c in doc["coefficients"] if c["sensor"] == "gyr" and c["method"] == "handheld"]
    z = [abs(c["value"] - tv[("gyr", c["parameter"])]) / c["se"] for c in gyr if c["se"]]
    info = doc["residuals"]["gyr"]["handheld"]
    return {
        "samples": samples.height,
        "duration_s": float(samples["t"][-1]),
        "poses_detected": n_poses,
        "compute_s_median": float(np.median(times[1:] if len(times) > 1 else times)),
        "compute_cpu_s_median": float(np.median(cpu[1:] if len(cpu) > 1 else cpu)),
        "command_in_process_s_median": float(
            np.median(doc_times[1:] if len(doc_times) > 1 else doc_times)
        ),
        "process_command": " ".join(Path(c).name for c in cmd),
        "process_runs": len(walls),
        "process_wall_s": walls,
        "process_wall_s_median": float(np.median(walls)),
        "process_cpu_s_median": float(np.median(child_cpu)),
        "load_average_1min_during_runs": loads,
        "load_average": list(os.getloadavg()),
        "cpu_count": os.cpu_count(),
        "result": {
            "gyr_rows": len(gyr),
            "gyr_converged": info["converged"],
            "gyr_rank": info["rank"],
            "gyr_max_abs_z_vs_truth": float(max(z)) if z else None,
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    res = {"accuracy": accuracy(4 if a.quick else 40), "speed": speed(2 if a.quick else 6)}
    acc = res["accuracy"]
    print(f"{'param':8s} {'rmse':>10s} {'crlb':>10s} {'ratio':>6s}")
    for n, v in acc["gyr"].items():  # type: ignore[union-attr]
        print(f"{n:8s} {v['rmse']:10.3e} {v['crlb']:10.3e} {v['ratio']:6.2f}")
    print(
        f"gyro RMSE/CRLB max {acc['gyr_ratio_max']:.2f} (target <= {1 / 0.9:.2f}), acc max {acc['acc_ratio_max']:.2f}"
    )
    sp = res["speed"]
    print(
        f"speed: {sp['samples']} samples, {sp['duration_s']:.0f} s, {sp['poses_detected']} poses: "  # type: ignore[index]
        f"compute {sp['compute_s_median']:.3f} s wall / {sp['compute_cpu_s_median']:.3f} s cpu (target 0.25), "
        f"process {sp['process_wall_s_median']:.2f} s wall / {sp['process_cpu_s_median']:.2f} s cpu "
        f"(target 1.4, median of {sp['process_runs']}), in-process command "
        f"{sp['command_in_process_s_median']:.3f} s, load average {sp['load_average'][0]:.1f} "
        f"on {sp['cpu_count']} cores; gyro max |z| vs truth {sp['result']['gyr_max_abs_z_vs_truth']:.2f}"
    )  # type: ignore[index]
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "handheld.json").write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
