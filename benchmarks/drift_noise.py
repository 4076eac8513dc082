"""How honest the accelerometer triad fit's stated uncertainty stays under long-correlation noise.

Each level simulates the same ``N`` units of the ``paper`` preset (``draw_unit`` with seeds
``seed + i``) in the ``eighteen_position`` protocol at 25 C and 50 Hz, exactly as
``benchmarks/thermal_sim.py`` does (its ``simulate_unit`` and ``run_stage``: the real stages ``segment.detect`` -> ``fit.acc_triad`` with ``triad_lm`` and the nominal per-axis
conversion, run through the stage registry). ``dataclasses.replace`` on the drawn ``UnitTruth``
sets ``acc_bias_instability`` (the Allan deviation floor ``B``, m/s^2, correlation time
``acc_bias_instability_tau_s`` = 100 s unless ``--tau``) and ``acc_random_walk`` (``K``,
m/s^2/sqrt(s), Allan deviation ``K sqrt(tau / 3)``). The session streams depend only on the seed,
unit and session, so every level sees the same white noise and the same normalised drift path
(common random numbers: levels differ only by the drift's size).

``B`` is swept in multiples of ``s0``, the white-noise standard error of one static segment's
mean (median over the level-0 segments and axes of ``std / sqrt(n_eff)`` in m/s^2: about
1.5e-3 m/s^2 = 150 ug for 0.8 s segments of the ADXL202's 200 ug/sqrt(Hz) at 50 Hz), and at the
realistic consumer levels 20, 50 and 100 ug; ``K`` at 1e-4, 3e-4 and 1e-3 m/s^2/sqrt(s) (the consumer
range) and 3e-3, plus one combined realistic level (100 ug with 1e-3).

Truth, in the fit's frame (nominal conversion): :func:`thermal_sim.nominal_params`, i.e.
:func:`strapcal.sim.equivalent_triad` of the unit at the session temperature. Two truths are
reported for the biases (three columns: the session mean comes equal-weight and
sensitivity-weighted):

* ``long-term``: the unit's constant bias. Bias instability is a stationary zero-mean process, so
  its long-run mean is this value; it is what a calibration is used for afterwards.
* ``session``: the bias actually present while the static poses were held, i.e. the constant bias
  minus the mean of the simulated drift over the samples of the 18 static steps (the simulator
  adds the drift ``d`` to the per-axis output ``F_o``, which to first order moves the bias by
  ``-d``; the map to the nominal frame is applied to the shifted bias). Equal-weight: the mean
  over all static samples. Sensitivity-weighted: each step's mean drift on axis ``j`` weighted by
  ``(g_j/|g|)^2``, since the norm residual of a step with axis ``j`` horizontal does not see an
  offset on ``j``; this is closer to what the fit can estimate. The drift path is recovered
  exactly as the difference of two unquantised simulations of the same session with and without
  the drift (same white-noise streams). A random walk has no long-term value (its start, the
  constant bias, is arbitrary), so the weighted session mean is the truth the verdict uses
  whenever ``K > 0``; for bias instability alone the verdict uses the long-term truth.

Scale factors are not moved by an additive drift: their truth is the constant one.

Reported per level and parameter (``b_x..b_z``, ``dS_x..dS_z``): the RMSE of the fitted value
against the truth, the median stated ``se``, their ratio (1 = honest; the verdict requires
``<= 1.2`` for every parameter), the 95 % coverage ``|error| <= 1.96 se`` (Wilson interval over
units), and the median reduced chi-square of the fit's norm residuals (dof = 18 - 12 = 6; the
fit inflates its covariance only above ``1 + 3 sqrt(2/6) = 2.73``). With ``N = 100`` units a
ratio has a sampling spread of about 7 %.

Result (full run: 100 units per level, T = 100 s, s0 = 1.79e-3 m/s^2 = 182 ug; worst ratio over
the three axes, biases against the long-term truth / the sensitivity-weighted session mean):

* honest (every ratio <= 1.2): white noise only (biases 0.98, scales 1.03), B = 20 ug (1.11 /
  1.04, scales 1.08) and K = 1e-4 m/s^2/sqrt(s) (1.03 / 0.98, scales 1.05);
* at the edge: B = 50 ug (0.27 s0): biases 1.40 / 1.20, dS_x 1.27, coverage of b_z 83 %;
  K = 3e-4: 1.56 / 1.26, scales 1.28;
* broken: B = 100 ug (0.55 s0): biases 2.04 / 1.60, dS_x 1.70, coverage 69-84 %; B = 1 s0: 3.10 /
  2.34; B = 2 and 5 s0 about 2.5 / 1.9 (the covariance is then inflated by the fit's misfit rule
  for 79-100 % of units, which is why the ratio stops growing); K = 1e-3: 3.79 / 2.66, scales
  2.36; B = 100 ug with K = 1e-3: 4.07 / 2.83.

So the stated uncertainty stays honest only at the low end of the consumer ranges (B <~ 30 ug,
K <~ 2e-4) and breaks at typical consumer values. Two effects add up: the session-mean drift is
common to all segments (rms 2.0e-3 m/s^2 per axis at B = 100 ug, as large as the stated bias se
2.3e-3), and the drift varies between segments, which the per-segment ``n_eff`` (computed within
a 0.8 s segment) cannot see; the reduced chi-square with 6 dof hardly moves (median 1.02 at
B = 100 ug, 2 % of fits above the 2.73 inflation threshold), so the misfit rule does not catch it.
The scale factors break too: drift between the up and down poses of an axis looks like a scale
error.

Usage: ``python benchmarks/drift_noise.py [--quick] [--units N] [--seed S] [--tau T]``;
writes ``benchmarks/results/drift_noise.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from strapcal import protocols
from strapcal.models import ACC_PARAMS, G0
from strapcal.pipeline.registry import StageContext
from strapcal.sim import UnitTruth, draw_unit, get_preset, simulate_session
from strapcal.sim.session import SimOptions
from thermal_sim import RATE_HZ, nominal_params, run_stage, simulate_unit, wilson

UG = 9.80665e-6  # 1 micro-g in m/s^2
PROTOCOL = "eighteen_position"
SESSION = "eighteen_position-T25"
TEMP_C = 25.0
PARAMS = ("b_x", "b_y", "b_z", "dS_x", "dS_y", "dS_z")
BIASES = PARAMS[:3]
HONEST = 1.2
#: Levels: (label, B in units of s0, B in ug, K in m/s^2/sqrt(s)); B = b_s0 * s0 + b_ug * 1 ug.
LEVELS: tuple[tuple[str, float, float, float], ...] = (
    ("white only", 0.0, 0.0, 0.0),
    ("B 20 ug", 0.0, 20.0, 0.0),
    ("B 50 ug", 0.0, 50.0, 0.0),
    ("B 100 ug", 0.0, 100.0, 0.0),
    ("B 0.5 s0", 0.5, 0.0, 0.0),
    ("B 1 s0", 1.0, 0.0, 0.0),
    ("B 2 s0", 2.0, 0.0, 0.0),
    ("B 5 s0", 5.0, 0.0, 0.0),
    ("K 1e-4", 0.0, 0.0, 1e-4),
    ("K 3e-4", 0.0, 0.0, 3e-4),
    ("K 1e-3", 0.0, 0.0, 1e-3),
    ("K 3e-3", 0.0, 0.0, 3e-3),
    ("B 100 ug + K 1e-3", 0.0, 100.0, 1e-3),
)


def _session(truth: UnitTruth, seed: int, *, quantise: bool = True) -> Any:
    return simulate_session(
        truth,
        protocols.get(PROTOCOL),
        session=SESSION,
        seed=seed,
        sample_rate_hz=RATE_HZ,
        temperature_c=TEMP_C,
        options=SimOptions(date="2000-01-01", quantise=quantise),
    )


def static_drift_means(truth: UnitTruth, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Session means per axis (m/s^2, added to ``F_o``) of the drift over the static steps.

    Returns the equal-weight mean over the samples of the 18 static steps and the
    sensitivity-weighted mean: each step's mean drift on axis ``j`` weighted by ``(g_j/|g|)^2``,
    the squared first-order sensitivity of that step's norm residual to an offset on axis ``j``
    (a step with the axis horizontal does not see its offset). The drift is the difference of two
    unquantised simulations with and without it (same streams), ``S_f d / g0`` in raw units.
    """
    quiet = dataclasses.replace(truth, acc_bias_instability=0.0, acc_random_walk=0.0)
    with_drift = _session(truth, seed, quantise=False)
    without = _session(quiet, seed, quantise=False)
    cols = ["acc_x", "acc_y", "acc_z"]
    diff = with_drift.samples.select(cols).to_numpy() - without.samples.select(cols).to_numpy()
    drift = diff * G0 / np.asarray(truth.acc_sf)[None, :]
    steps = with_drift.segments.filter(pl.col("kind") == "static")
    bounds = list(zip(steps["i_start"], steps["i_end"], strict=True))
    idx = np.concatenate([np.arange(a, b) for a, b in bounds])
    equal = np.asarray(drift[idx].mean(axis=0), dtype=np.float64)
    step_mean = np.array([drift[a:b].mean(axis=0) for a, b in bounds])
    grav = steps.select("grav_x", "grav_y", "grav_z").to_numpy()
    w = grav**2 / np.sum(grav**2, axis=1, keepdims=True)
    weighted = np.asarray(np.sum(w * step_mean, axis=0) / np.sum(w, axis=0), dtype=np.float64)
    return equal, weighted


def chi2_reduced(residuals: pl.DataFrame, n_params: int = 12) -> float:
    """Reduced chi-square of the fit's whitened norm residuals (``after / se``)."""
    r = residuals.filter(pl.col("residual_kind").is_not_null())
    z = (r["after"] / r["se"]).to_numpy()
    dof = z.size - n_params
    return float(np.sum(z * z) / dof) if dof > 0 else float("nan")


def unit_trial(truth: UnitTruth, seed: int) -> dict[str, Any]:
    """Simulate and fit one unit; fitted values, se, both truths and the segment white se."""
    samples, sessions = simulate_unit(truth, sessions=[(SESSION, TEMP_C)], seed=seed)
    ctx = {"samples": samples, "sessions": sessions}
    seg = run_stage("segment.detect", StageContext(unit=truth.unit, inputs=ctx))["segments"]
    out = run_stage(
        "fit.acc_triad",
        StageContext(unit=truth.unit, inputs={"segments": seg, "sessions": sessions}),
        sessions=(SESSION,),
        methods=("triad_lm",),
    )
    coef = out["coefficients"]
    temp = float(coef["temp_c"][0])
    const = nominal_params(truth, temp)
    drifting = truth.acc_bias_instability > 0 or truth.acc_random_walk > 0
    dbar, dw = static_drift_means(truth, seed) if drifting else (np.zeros(3), np.zeros(3))

    def shifted(d: np.ndarray) -> np.ndarray:
        p = np.asarray(truth.acc_params, dtype=np.float64).copy()
        p[3:6] -= d  # F_o + b = u: an output offset d is a bias b - d
        return nominal_params(dataclasses.replace(truth, acc_params=tuple(p.tolist())), temp)

    session_truth, weighted_truth = shifted(dbar), shifted(dw)
    static = seg.filter((pl.col("kind") == "static") & pl.col("rejected").is_null())
    sf = np.asarray(truth.acc_sf)
    seg_se = [
        (static[f"std_acc_{ax}"] / static["n_eff_acc"].clip(1.0).sqrt()).to_numpy() * G0 / sf[i]
        for i, ax in enumerate("xyz")
    ]
    values = dict(zip(coef["parameter"], coef["value"], strict=True))
    ses = dict(zip(coef["parameter"], coef["se"], strict=True))
    return {
        "value": {k: float(values[k]) for k in PARAMS},
        "se": {k: float(ses[k]) for k in PARAMS},
        "truth_const": {k: float(const[ACC_PARAMS.index(k)]) for k in PARAMS},
        "truth_session": {k: float(session_truth[ACC_PARAMS.index(k)]) for k in PARAMS},
        "truth_weighted": {k: float(weighted_truth[ACC_PARAMS.index(k)]) for k in PARAMS},
        "drift_mean": [float(v) for v in dbar],
        "segment_se": np.concatenate(seg_se),
        "chi2_reduced": chi2_reduced(out["residuals"]),
    }


def _stats(err: np.ndarray, se: np.ndarray) -> dict[str, Any]:
    rmse = float(np.sqrt(np.mean(err * err)))
    med = float(np.median(se))
    k = int(np.sum(np.abs(err) <= 1.96 * se))
    return {
        "rmse": rmse,
        "mean_error": float(np.mean(err)),
        "median_se": med,
        "ratio": rmse / med,
        "rms_z": float(np.sqrt(np.mean((err / se) ** 2))),
        "coverage_95": k / err.size,
        "coverage_95_ci95": wilson(k, int(err.size)),
    }


def summarise(trials: Sequence[Mapping[str, Any]], k_walk: float) -> dict[str, Any]:
    """Per-parameter statistics against both truths, and the verdict of the level."""
    per: dict[str, Any] = {}
    for name in PARAMS:
        v = np.array([t["value"][name] for t in trials])
        se = np.array([t["se"][name] for t in trials])
        c = np.array([t["truth_const"][name] for t in trials])
        s = np.array([t["truth_session"][name] for t in trials])
        w = np.array([t["truth_weighted"][name] for t in trials])
        per[name] = {
            "long_term": _stats(v - c, se),
            "session": _stats(v - s, se),
            "session_weighted": _stats(v - w, se),
        }
    primary = "session_weighted" if k_walk > 0 else "long_term"
    worst_b = max(per[n][primary]["ratio"] for n in BIASES)
    worst_s = max(per[n]["long_term"]["ratio"] for n in PARAMS[3:])
    worst_b_long = max(per[n]["long_term"]["ratio"] for n in BIASES)
    worst_b_sess = max(per[n]["session"]["ratio"] for n in BIASES)
    worst_b_w = max(per[n]["session_weighted"]["ratio"] for n in BIASES)
    dm = np.array([t["drift_mean"] for t in trials])
    chi = np.array([t["chi2_reduced"] for t in trials])
    return {
        "parameters": per,
        "bias_truth": primary,
        "worst_bias_ratio": worst_b,
        "worst_bias_ratio_long_term": worst_b_long,
        "worst_bias_ratio_session": worst_b_sess,
        "worst_bias_ratio_session_weighted": worst_b_w,
        "worst_scale_ratio": worst_s,
        "honest": bool(worst_b <= HONEST and worst_s <= HONEST),
        "drift_mean_rms": float(np.sqrt(np.mean(dm * dm))),
        "chi2_reduced_median": float(np.median(chi)),
        "chi2_inflated_share": float(np.mean(chi > 1.0 + 3.0 * np.sqrt(2.0 / 6.0))),
    }


def main() -> None:
    """Run every level, print the tables, write ``benchmarks/results/drift_noise.json``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 units per level (smoke run)")
    ap.add_argument("--units", type=int, default=None, help="units per level (default 100)")
    ap.add_argument("--seed", type=int, default=3000, help="seed of the first unit")
    ap.add_argument(
        "--tau", type=float, default=100.0, help="bias-instability correlation time T, s"
    )
    args = ap.parse_args()
    n_units = args.units if args.units is not None else (10 if args.quick else 100)
    if n_units < 2:
        ap.error(f"--units must be >= 2, got {n_units}")
    preset = get_preset("paper")
    base = [draw_unit(preset, unit=f"dn-{i:03d}", seed=args.seed + i) for i in range(n_units)]
    t0 = time.perf_counter()
    s0 = float("nan")
    results: list[dict[str, Any]] = []
    for label, b_s0, b_ug, k_walk in LEVELS:
        t_level = time.perf_counter()
        b_level = (b_s0 * s0 if b_s0 else 0.0) + b_ug * UG
        trials = []
        for i, unit in enumerate(base):
            truth = dataclasses.replace(
                unit,
                acc_bias_instability=b_level,
                acc_bias_instability_tau_s=args.tau,
                acc_random_walk=k_walk,
            )
            trials.append(unit_trial(truth, args.seed + i))
        if not results:  # the white-only level defines s0
            s0 = float(np.median(np.concatenate([t["segment_se"] for t in trials])))
        summary = summarise(trials, k_walk)
        results.append(
            {
                "label": label,
                "B_m_s2": b_level,
                "B_ug": b_level / UG,
                "B_over_s0": b_level / s0,
                "tau_s": args.tau,
                "K_m_s2_sqrt_s": k_walk,
                "seconds": time.perf_counter() - t_level,
                **summary,
            }
        )
        print(f"  {label}: {time.perf_counter() - t_level:.0f} s", flush=True)
    elapsed = time.perf_counter() - t0
    load = Path("/proc/loadavg").read_text().split()[:3]

    print(
        f"\ndrift noise: paper preset, {PROTOCOL} at {TEMP_C:g} C, {RATE_HZ:g} Hz, "
        f"{n_units} units per level, bias-instability T = {args.tau:g} s ({elapsed:.0f} s)"
    )
    print(f"s0 (white se of one static segment mean, median) = {s0:.3e} m/s^2 = {s0 / UG:.0f} ug")
    print(
        "\nper parameter; biases against the long-term truth | the equal-weight session mean "
        "| the sensitivity-weighted session mean"
    )
    head = (
        f"{'level':20} {'param':5} {'RMSE':>9} {'med se':>9} {'ratio':>6} {'cover95':>7} "
        f"| {'ratio':>6} {'cover95':>7} | {'RMSE':>9} {'ratio':>6} {'cover95':>7}"
    )
    print(head)
    for r in results:
        for name in PARAMS:
            lt = r["parameters"][name]["long_term"]
            line = (
                f"{r['label']:20} {name:5} {lt['rmse']:9.2e} {lt['median_se']:9.2e} "
                f"{lt['ratio']:6.2f} {lt['coverage_95']:7.1%}"
            )
            if name in BIASES:
                ss = r["parameters"][name]["session"]
                sw = r["parameters"][name]["session_weighted"]
                line += f" | {ss['ratio']:6.2f} {ss['coverage_95']:7.1%}"
                line += f" | {sw['rmse']:9.2e} {sw['ratio']:6.2f} {sw['coverage_95']:7.1%}"
            print(line)
    print(
        "\nsummary: worst ratio over the axes; verdict: every ratio <= 1.2 against the bias truth "
        "(long-term; weighted session mean when K > 0)"
    )
    print(
        f"{'level':20} {'B ug':>6} {'B/s0':>5} {'K':>7} {'b long':>6} {'b ses':>6} {'b ses-w':>7} "
        f"{'dS':>6} {'drift rms':>9} {'chi2r':>6} {'infl':>5}  verdict"
    )
    for r in results:
        print(
            f"{r['label']:20} {r['B_ug']:6.0f} {r['B_over_s0']:5.2f} {r['K_m_s2_sqrt_s']:7.0e} "
            f"{r['worst_bias_ratio_long_term']:6.2f} {r['worst_bias_ratio_session']:6.2f} "
            f"{r['worst_bias_ratio_session_weighted']:7.2f} {r['worst_scale_ratio']:6.2f} "
            f"{r['drift_mean_rms']:9.2e} {r['chi2_reduced_median']:6.2f} "
            f"{r['chi2_inflated_share']:5.0%}  {'honest' if r['honest'] else 'BREAKS'}"
        )
    print(f"load average: {' '.join(load)}")
    out = {
        "preset": "paper",
        "protocol": PROTOCOL,
        "temperature_c": TEMP_C,
        "sample_rate_hz": RATE_HZ,
        "units": n_units,
        "seed": args.seed,
        "s0_m_s2": s0,
        "honest_ratio": HONEST,
        "truths": {
            "long_term": "constant bias of the unit in the nominal frame (equivalent_triad)",
            "session": "constant bias minus the mean drift over the static steps' samples",
            "session_weighted": "constant bias minus the (g_j/|g|)^2-weighted mean of the "
            "static steps' mean drift on axis j",
        },
        "levels": results,
        "seconds": elapsed,
        "loadavg": load,
    }
    path = Path(__file__).resolve().parent / "results" / "drift_noise.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
