"""Triad fits against the Cramer-Rao bound, and the coverage of their stated 95 % intervals.

One ``paper``-preset unit (temperature effects off), recorded again and again with fresh noise:

* accelerometer: the 18-position schedule (1 s per pose), norm residual, all 12 parameters;
* gyro: the 18-direction rate schedule (100 deg/s, 2 s plateaus), norm residual, the 9 parameters
  it observes; the target is the unit's gauge-equivalent truth (``gyr_gauge_equivalent``).

``--mode full`` (default) runs the full simulator (:func:`strapcal.sim.simulate_session`) and the
segment detection (:func:`strapcal.segment.detect_segments`), then converts with the nominal
sensor conversion; the truth is the equivalent triad of that conversion. ``--mode segment``
simulates segment means directly (Gaussian, exact filtered-noise variance) for a fast check.

CRLB: the Fisher information ``J^T Sigma^-1 J`` of the norm residual at the truth, with each
segment's exact noise variance of its mean (the simulator's Butterworth-filtered white noise
summed over the segment's samples, plus quantisation) propagated through the norm with the exact
derivative of ``|F^p|`` with respect to the per-axis outputs. Directions are nuisance parameters
(the norm residual does not need them), so this is the bound for orientation-free calibration.

Targets: RMSE <= CRLB / 0.95 for every parameter, 95 % interval coverage in 93-97 %.

Run: ``python benchmarks/triad_crlb.py [--trials 200] [--quick] [--mode full|segment]``; writes
``benchmarks/results/triad_crlb.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from strapcal import protocols
from strapcal.fit.residuals import acc_norm_jacobian, gyr_norm_jacobian
from strapcal.fit.triad import fit_acc_triad, fit_gyr_triad, gravity_from_acc, gyr_gauge_equivalent
from strapcal.models import (
    ACC_PARAMS,
    G0,
    GYR_PARAMS,
    acc_forward,
    acc_inverse,
    acc_matrix,
    gyr_forward,
    gyr_inverse,
    gyr_matrix,
)
from strapcal.segment import SegmentParams, detect_segments
from strapcal.sensors import get_sensor_model
from strapcal.sim import (
    SimOptions,
    UnitTruth,
    draw_unit,
    equivalent_triad,
    get_preset,
    simulate_session,
)
from strapcal.stages._common import segment_means, usable_segments

RESULTS = Path(__file__).resolve().parent / "results"
SEG_PARAMS = SegmentParams(window_s=0.2, margin_s=0.1, min_static_s=0.3)
OPTIONS = SimOptions(thermal=False)


def mean_variance(n: int, *, density: float, bandwidth: float, fs: float, order: int = 1) -> float:
    """Exact variance of the mean of ``n`` samples of the simulator's band-limited noise."""
    from scipy.signal import butter, sosfilt

    sigma2 = density**2 * fs / 2.0
    if bandwidth >= 0.45 * fs:
        return sigma2 / n
    sos = butter(order, bandwidth, btype="low", fs=fs, output="sos")
    imp = np.zeros(max(4 * n, int(40 * fs / bandwidth)))
    imp[0] = 1.0
    h = sosfilt(sos, imp)
    s = np.cumsum(h)  # contribution of one white sample to the sum of the n-sample window
    # the sum over the window of h(t - j): for a white input u_j, sum_k x_k = sum_j u_j c_j
    c_inside = s[:n]  # inputs inside the window
    tail = s[n : len(s)] - s[: len(s) - n]  # inputs before the window
    total = float(np.sum(c_inside**2) + np.sum(tail**2))
    return sigma2 * total / n**2


def nominal_truth(unit: UnitTruth) -> tuple[np.ndarray, np.ndarray, Any]:
    """Triad truth under the sensor model's nominal conversion (what the fits see)."""
    model = get_sensor_model(unit.sensor_model)
    a, g = model.acc, model.gyr
    p, q = equivalent_triad(
        unit,
        acc_sf=(a.scale,) * 3,
        acc_braw=(a.offset,) * 3,
        gyr_sf=(g.scale,) * 3,
        gyr_braw=(g.offset,) * 3,
    )
    return p, q, model


def detect(
    session: Any, protocol: Any, model: Any, unit: UnitTruth, kind: str, params: SegmentParams
) -> pl.DataFrame:
    res = detect_segments(
        session.samples,
        protocol=protocol,
        sample_rate_hz=unit.sample_rate_hz,
        sensor_model=model,
        acc_raw_unit=unit.acc_raw_unit,
        gyr_raw_unit=unit.gyr_raw_unit,
        params=params,
    )
    return usable_segments(res.segments, kind)


def noise_variances(unit: UnitTruth, sensor: str, counts: np.ndarray, fs: float) -> np.ndarray:
    """Exact noise variance of the mean of each segment of ``counts`` samples (raw domain)."""
    density = unit.acc_noise_density if sensor == "acc" else unit.gyr_noise_density
    bandwidth = unit.acc_bandwidth_hz if sensor == "acc" else unit.gyr_bandwidth_hz
    return np.array(
        [mean_variance(int(n), density=density, bandwidth=bandwidth, fs=fs) for n in counts]
    )


def acc_crlb_cov(p: np.ndarray, f_o: np.ndarray, var: np.ndarray, g: float) -> np.ndarray:
    """Inverse Fisher information of the acc norm residual at ``p`` (per-axis variances ``var``)."""
    m = acc_matrix(*p[0:3])
    f_p = acc_forward(p, f_o)
    u = f_p / np.linalg.norm(f_p, axis=1, keepdims=True)
    dfdo = (1.0 + 2.0 * p[9:12] * f_o) / (1.0 + p[6:9])  # d(F^p)/d(F_o) = M diag(dfdo)
    grad = (u @ m) * dfdo  # d|F^p| / dF_o, per axis
    var_r = np.sum(grad**2 * var, axis=1)
    jw = acc_norm_jacobian(p, f_o, g) / np.sqrt(var_r)[:, None]
    return np.linalg.inv(jw.T @ jw)


def gyr_crlb_cov(q: np.ndarray, w_o: np.ndarray, var: np.ndarray, free: list[int]) -> np.ndarray:
    m = gyr_matrix(*q[0:6])
    w_p = gyr_forward(q, w_o)
    u = w_p / np.linalg.norm(w_p, axis=1, keepdims=True)
    grad = (u @ m) / (1.0 + q[9:12])
    var_r = np.sum(grad**2 * var, axis=1)
    jw = gyr_norm_jacobian(q, w_o, 100.0)[:, free] / np.sqrt(var_r)[:, None]
    return np.linalg.inv(jw.T @ jw)


def _quant_var(step_raw: float, scale: float) -> float:
    return (step_raw / scale) ** 2 / 12.0


def run(trials: int, seed: int, mode: str) -> dict[str, Any]:
    preset = get_preset("paper")
    unit = draw_unit(preset, unit="crlb-unit", seed=seed)
    p_true, q_true, model = nominal_truth(unit)
    q_gauge = gyr_gauge_equivalent(q_true)
    fs = unit.sample_rate_hz
    acc_proto = protocols.get("eighteen_position")
    gyr_proto = protocols.get("eighteen_rate")
    gyr_free = [i for i, n in enumerate(GYR_PARAMS) if n not in ("phi_xz", "phi_xy", "phi_yx")]
    # nominal conversion scale factors: F_o' = (F_o - c)/a per axis (a = S_f_nominal / S_f_true)
    a_acc = model.acc.scale / np.array(unit.acc_sf)
    a_gyr = model.gyr.scale / np.array(unit.gyr_sf)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 2026]))
    rows: dict[str, list[dict[str, Any]]] = {
        "acc_lm": [],
        "acc_one": [],
        "gyr_lm": [],
        "gyr_one": [],
        "gyrvec_lm": [],
    }
    crlb_acc: list[np.ndarray] = []
    crlb_gyr: list[np.ndarray] = []
    t0 = time.perf_counter()
    d18 = np.array([s.gravity for s in acc_proto.steps], dtype=np.float64)
    w18 = np.array([s.rate_axis for s in gyr_proto.steps], dtype=np.float64) * 100.0
    for trial in range(trials):
        if mode == "full":
            s_acc = simulate_session(
                unit, acc_proto, session=f"acc-{trial}", seed=seed, options=OPTIONS
            )
            seg = detect(s_acc, acc_proto, model, unit, "static", SEG_PARAMS)
            raw, raw_se = segment_means(seg, "acc")
            f_o = G0 * (raw - model.acc.offset) / model.acc.scale
            sig = G0 * raw_se / model.acc.scale
            n_acc = seg["n"].to_numpy()
            s_gyr = simulate_session(
                unit, gyr_proto, session=f"gyr-{trial}", seed=seed, options=OPTIONS
            )
            gseg = detect(s_gyr, gyr_proto, model, unit, "rate", SegmentParams())
            graw, graw_se = segment_means(gseg, "gyr")
            w_o = (graw - model.gyr.offset) / model.gyr.scale
            wsig = graw_se / model.gyr.scale
            w_ref = gseg.select(["cmd_wx", "cmd_wy", "cmd_wz"]).to_numpy().astype(np.float64)
            n_gyr = gseg["n"].to_numpy()
            a_raw, a_se = segment_means(gseg, "acc")
            f_plateau = G0 * (a_raw - model.acc.offset) / model.acc.scale
            sig_plateau = G0 * a_se / model.acc.scale
        else:
            n_acc = np.full(18, int(0.6 * fs))
            n_gyr = np.full(18, int(1.6 * fs))
            f_true = acc_inverse(p_true, G0 * d18)
            v_a = noise_variances(unit, "acc", n_acc, fs)
            f_o = f_true + rng.normal(size=f_true.shape) * np.sqrt(v_a)[:, None] / a_acc
            sig = np.sqrt(v_a)[:, None] / a_acc * np.sqrt(rng.chisquare(40, f_o.shape) / 40)
            w_ref = w18
            v_g = noise_variances(unit, "gyr", n_gyr, fs)
            w_o = (
                gyr_inverse(q_true, w18)
                + rng.normal(size=w18.shape) * np.sqrt(v_g)[:, None] / a_gyr
            )
            wsig = np.sqrt(v_g)[:, None] / a_gyr * np.sqrt(rng.chisquare(60, w_o.shape) / 60)
        # exact variance of each segment mean, in the nominal-conversion domain
        var_a = (
            noise_variances(unit, "acc", n_acc, fs)[:, None] / a_acc**2
            + _quant_var(unit.acc_quant, model.acc.scale / G0) / n_acc[:, None]
        )
        var_g = (
            noise_variances(unit, "gyr", n_gyr, fs)[:, None] / a_gyr**2
            + _quant_var(unit.gyr_quant, model.gyr.scale) / n_gyr[:, None]
        )
        # the CRLB at the truth, with the true (noise-free) per-axis outputs of this trial's poses
        f_clean = acc_inverse(
            p_true,
            acc_forward(p_true, f_o)
            / np.linalg.norm(acc_forward(p_true, f_o), axis=1, keepdims=True)
            * G0,
        )
        crlb_acc.append(np.diag(acc_crlb_cov(p_true, f_clean, var_a, G0)))
        w_dir = gyr_forward(q_true, w_o)
        w_clean = gyr_inverse(
            q_true,
            w_dir
            / np.linalg.norm(w_dir, axis=1, keepdims=True)
            * np.linalg.norm(w_ref, axis=1, keepdims=True),
        )
        crlb_gyr.append(np.diag(gyr_crlb_cov(q_gauge, w_clean, var_g, gyr_free)))
        for meth, key in (("triad_lm", "acc_lm"), ("paper_one_step", "acc_one")):
            fit = fit_acc_triad(f_o, sigma=sig, g_local=G0, method=meth)  # type: ignore[arg-type]
            rows[key].append({p: (fit.params[p], fit.se[p]) for p in ACC_PARAMS})
        if mode == "full":
            acc_fit = fit_acc_triad(f_o, sigma=sig, g_local=G0)
            grav, g_se, g_jac, g_cov = gravity_from_acc(acc_fit, f_plateau, sig_plateau)
            vfit = fit_gyr_triad(
                w_o,
                sigma=wsig,
                w_ref=w_ref,
                gravity=grav,
                gravity_sigma=g_se,
                gravity_jac=g_jac,
                gravity_param_cov=g_cov,
                residual="vector",
            )
            rows["gyrvec_lm"].append({p: (vfit.params[p], vfit.se[p]) for p in GYR_PARAMS})
        for meth, key in (("triad_lm", "gyr_lm"), ("paper_one_step", "gyr_one")):
            fit = fit_gyr_triad(w_o, sigma=wsig, w_ref=w_ref, method=meth, residual="norm")  # type: ignore[arg-type]
            rows[key].append({p: (fit.params[p], fit.se[p]) for p in GYR_PARAMS})
    elapsed = time.perf_counter() - t0
    out: dict[str, Any] = {
        "trials": trials,
        "seed": seed,
        "mode": mode,
        "elapsed_s": elapsed,
        "tables": {},
    }
    for sensor, names, truth, crlb in (
        ("acc", ACC_PARAMS, p_true, np.mean(crlb_acc, axis=0)),
        ("gyr", [GYR_PARAMS[i] for i in gyr_free], q_gauge[gyr_free], np.mean(crlb_gyr, axis=0)),
    ):
        table = []
        for k, name in enumerate(names):
            idx = (ACC_PARAMS if sensor == "acc" else GYR_PARAMS).index(name)
            est = np.array([r[name][0] for r in rows[f"{sensor}_lm"]], dtype=np.float64)
            se = np.array([r[name][1] for r in rows[f"{sensor}_lm"]], dtype=np.float64)
            one = np.array([r[name][0] for r in rows[f"{sensor}_one"]], dtype=np.float64)
            err = est - truth[k if sensor == "gyr" else idx]
            rmse = float(np.sqrt(np.mean(err**2)))
            bound = float(math.sqrt(crlb[k]))
            table.append(
                {
                    "parameter": name,
                    "truth": float(truth[k if sensor == "gyr" else idx]),
                    "rmse": rmse,
                    "crlb": bound,
                    "crlb_over_rmse": bound / rmse,
                    "mean_se": float(np.mean(se)),
                    "coverage95": float(np.mean(np.abs(err) < 1.959964 * se)),
                    "bias_lm": float(np.mean(err)),
                    "bias_one_step": float(np.mean(one - truth[k if sensor == "gyr" else idx])),
                }
            )
        out["tables"][sensor] = table
    if rows["gyrvec_lm"]:
        # vector residual with the rate directions from this trial's accelerometer calibration:
        # no CRLB here (the accelerometer's own errors enter), RMSE against the full truth
        table = []
        for i, name in enumerate(GYR_PARAMS):
            est = np.array([r[name][0] for r in rows["gyrvec_lm"]], dtype=np.float64)
            se = np.array([r[name][1] for r in rows["gyrvec_lm"]], dtype=np.float64)
            err = est - q_true[i]
            table.append(
                {
                    "parameter": name,
                    "truth": float(q_true[i]),
                    "rmse": float(np.sqrt(np.mean(err**2))),
                    "mean_se": float(np.mean(se)),
                    "rmse_over_mean_se": float(np.sqrt(np.mean(err**2)) / np.mean(se)),
                    "coverage95": float(np.mean(np.abs(err) < 1.959964 * se)),
                    "bias_lm": float(np.mean(err)),
                }
            )
        out["gyr_vector"] = table
    return out


def _print(out: dict[str, Any]) -> None:
    print(
        f"triad CRLB benchmark: {out['trials']} trials, mode {out['mode']}, {out['elapsed_s']:.1f} s"
    )
    for sensor, table in out["tables"].items():
        print(
            f"\n{sensor}  parameter   truth        rmse        crlb    crlb/rmse  mean_se  cover95  bias_lm    bias_1step"
        )
        for r in table:
            print(
                f"     {r['parameter']:10s} {r['truth']:+.5e} {r['rmse']:.3e} {r['crlb']:.3e}   {r['crlb_over_rmse']:.3f}"
                f"   {r['mean_se']:.2e}  {r['coverage95']:.3f}  {r['bias_lm']:+.2e}  {r['bias_one_step']:+.2e}"
            )
        ratios = [r["crlb_over_rmse"] for r in table]
        cover = [r["coverage95"] for r in table]
        print(
            f"  median crlb/rmse {np.median(ratios):.3f} (min {min(ratios):.3f}), "
            f"median coverage {np.median(cover):.3f} (min {min(cover):.3f}, max {max(cover):.3f})"
        )


def _print_vector(out: dict[str, Any]) -> None:
    if "gyr_vector" not in out:
        return
    print("\ngyr vector residual (rate directions from the accelerometer fit), truth = full unit")
    print("     parameter   truth        rmse       mean_se   rmse/se  cover95  bias_lm")
    for r in out["gyr_vector"]:
        print(
            f"     {r['parameter']:10s} {r['truth']:+.5e} {r['rmse']:.3e} {r['mean_se']:.3e}  "
            f"{r['rmse_over_mean_se']:.3f}   {r['coverage95']:.3f}  {r['bias_lm']:+.2e}"
        )
    cover = [r["coverage95"] for r in out["gyr_vector"]]
    print(f"  median coverage {np.median(cover):.3f} (min {min(cover):.3f}, max {max(cover):.3f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=400)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--mode", choices=("full", "segment"), default="full")
    ap.add_argument("--quick", action="store_true", help="20 trials, smoke run")
    args = ap.parse_args()
    trials = 20 if args.quick else args.trials
    out = run(trials, args.seed, args.mode)
    _print(out)
    _print_vector(out)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "triad_crlb.json").write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
