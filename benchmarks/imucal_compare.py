"""imucal against strapcal's Ferraris calibration.

Real session (../shared/data/imucal_ferraris_session, 102.4 Hz): imucal's
``FerrarisCalibration`` and :func:`strapcal.fit.ferraris.fit_ferraris` side by side; where the
models coincide (accelerometer matrix ``K_a R_a``, gyro bias, ``K_ga``, gyro matrix ``K_g R_g``)
they must agree; the accelerometer bias differs by design (all poses vs one pair per axis).

Simulated Ferraris sessions (known truth): RMS accelerometer bias error of both. Each pose holds
``N`` samples with white noise ``sd_a`` per axis. strapcal's bias is the mean of the six pose means
(the least-squares and minimum-variance unbiased estimate for this design, error ``sd_a /
sqrt(6 N)`` per axis); imucal's uses one up/down pair per axis (``sd_a / sqrt(2 N)``). The expected
ratio is therefore exactly sqrt(3), and no estimator can beat ``sd_a / sqrt(6 N)`` with these
poses alone, so the run reports each RMSE against its prediction as well as the ratio with a
bootstrap interval.

Usage: ``python benchmarks/imucal_compare.py [--quick]``; writes
``benchmarks/results/imucal_compare.json``. Needs ``pip install imucal``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from strapcal.fit.ferraris import FERRARIS_POSES, fit_ferraris
from strapcal.models import acc_inverse, gyr_inverse

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "imucal_ferraris_session"
P_ACC = np.r_[2e-3, -1e-3, 1.5e-3, 0.15, -0.1, 0.2, 0.02, -0.01, 0.015, 0, 0, 0]
Q_GYR = np.r_[3e-3, -2e-3, 1e-3, 2e-3, -1e-3, 4e-3, 0.8, -0.5, 0.3, 0.03, -0.02, 0.01]
COLS = ["gyr_x", "gyr_y", "gyr_z", "acc_x", "acc_y", "acc_z"]


SD_A = 0.02  # accelerometer white noise per axis [m/s^2]


def simulate(seed: int, fs: float = 100.0, sd_a: float = SD_A, sd_g: float = 0.1):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    g = 9.81
    fa, fg, sections, i = [], [], {}, 0
    n_s = int(3 * fs)
    for k, label in enumerate(FERRARIS_POSES):
        up = np.zeros(3)
        up[k // 2] = g if label.endswith("_p") else -g
        fa.append(np.tile(up, (n_s, 1)))
        fg.append(np.zeros((n_s, 3)))
        sections[label] = (i, i + n_s)
        i += n_s
    n_r = int(4 * fs)
    for k, label in enumerate(("x_rot", "y_rot", "z_rot")):
        w = np.zeros(3)
        w[k] = -360.0 / (n_r / fs)
        fg.append(np.tile(w, (n_r, 1)))
        fa.append(np.tile(np.eye(3)[k] * g, (n_r, 1)))
        sections[label] = (i, i + n_r)
        i += n_r
    f_p, w_p = np.vstack(fa), np.vstack(fg)
    acc = acc_inverse(P_ACC, f_p) + rng.normal(scale=sd_a, size=f_p.shape)
    gyr = gyr_inverse(Q_GYR, w_p) + rng.normal(scale=sd_g, size=w_p.shape)
    return acc, gyr, sections, fs


def _imucal(acc, gyr, sections, fs):  # type: ignore[no-untyped-def]
    import pandas as pd
    from imucal import FerrarisCalibration, ferraris_regions_from_section_list

    df = pd.DataFrame(np.hstack([gyr, acc]), columns=COLS)
    sl = pd.DataFrame({k: {"start": v[0], "end": v[1]} for k, v in sections.items()}).T
    return FerrarisCalibration().compute(
        ferraris_regions_from_section_list(df, sl), sampling_rate_hz=fs,
        from_acc_unit="m/s^2", from_gyr_unit="deg/s",
    )  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--runs", type=int, default=1000, help="simulated sessions (default 1000)")
    a = ap.parse_args()
    try:
        import imucal
    except ImportError:
        print("imucal is not installed (pip install imucal); nothing to compare")
        return
    res: dict[str, object] = {"imucal_version": getattr(imucal, "__version__", "?")}
    if DATA.is_dir():
        import polars as pl

        df = pl.read_csv(DATA / "example_ferraris_session.csv")
        sec = json.loads((DATA / "example_ferraris_session_list.json").read_text())
        sections = {k: (v["start"], v["end"]) for k, v in sec.items()}
        acc = df.select(COLS[3:]).to_numpy()
        gyr = df.select(COLS[:3]).to_numpy()
        ref = _imucal(acc, gyr, sections, 102.4)
        fit = fit_ferraris(acc=acc, gyr=gyr, sections=sections, sample_rate_hz=102.4, g_local=9.81,
                           g_sensitivity=True)  # fmt: skip
        res["real"] = {
            "acc_matrix_max_abs_diff": float(np.max(np.abs(fit.acc_box - ref.K_a @ ref.R_a))),
            "gyr_matrix_max_abs_diff": float(np.max(np.abs(fit.gyr_box - ref.K_g @ ref.R_g))),
            "gyr_bias_max_abs_diff": float(np.max(np.abs(fit.gyr_bias - ref.b_g))),
            "k_ga_max_abs_diff": float(np.max(np.abs(fit.g_sensitivity - ref.K_ga))),
            "acc_bias_ours": fit.acc_bias.tolist(),
            "acc_bias_imucal": np.asarray(ref.b_a).tolist(),
            "integrated_angles_deg": fit.angles_deg,
        }
    else:
        res["real"] = "not found: ../shared/data/imucal_ferraris_session"
    runs = 20 if a.quick else a.runs
    e_ours, e_imu = [], []
    true_b = acc_inverse(P_ACC, np.zeros((1, 3)))[0]
    for s in range(runs):
        acc, gyr, sections, fs = simulate(10_000 + s)
        fit = fit_ferraris(acc=acc, gyr=gyr, sections=sections, sample_rate_hz=fs, g_local=9.81)
        ref = _imucal(acc, gyr, sections, fs)
        e_ours.append(fit.acc_bias - true_b)
        e_imu.append(np.asarray(ref.b_a) - true_b)
    eo, ei = np.square(e_ours), np.square(e_imu)
    r_ours = float(np.sqrt(np.mean(eo)))
    r_imu = float(np.sqrt(np.mean(ei)))
    boot = np.random.default_rng(np.random.SeedSequence(1))
    idx = boot.integers(0, runs, size=(2000, runs))
    ratios = np.sqrt(ei[idx].mean(axis=(1, 2)) / eo[idx].mean(axis=(1, 2)))
    n_pose = sections["x_p"][1] - sections["x_p"][0]
    pred_ours, pred_imu = SD_A / np.sqrt(6 * n_pose), SD_A / np.sqrt(2 * n_pose)
    res["simulated"] = {"runs": runs, "acc_bias_rmse_ours": r_ours, "acc_bias_rmse_imucal": r_imu,
                        "predicted_rmse_ours": pred_ours, "predicted_rmse_imucal": pred_imu,
                        "ours_over_predicted": r_ours / pred_ours,
                        "imucal_over_predicted": r_imu / pred_imu,
                        "ratio": r_imu / r_ours, "ratio_95ci": np.percentile(ratios, [2.5, 97.5]).tolist(),
                        "target_ratio": float(np.sqrt(3))}  # fmt: skip
    print(json.dumps(res, indent=2))
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "imucal_compare.json").write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
