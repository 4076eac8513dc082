"""Model error in the stated uncertainty of the closed forms: coverage under pose and turn errors.

Simulated sessions (:func:`strapcal.sim.simulate_session`, then ``segment.detect``'s
:func:`~strapcal.segment.detect_segments` and the fit functions the stages call) whose assumed
geometry is wrong: every pose off by a random mount error of ``--pose`` deg rms total angle
(``SimOptions.mount_error_deg``) and every known hand turn off by ``--turn`` deg rms
(``SimOptions.turn_error_deg``). The fits are given the matching declared tolerances
(``options.tolerances`` of the protocol, :class:`strapcal.protocols.model.Tolerances`).

* ``ferraris``: the shipped Ferraris protocol on ``consumer_mems`` units at 25 C (thermal off),
  :func:`strapcal.calibration.core.ferraris` with the sensor model's nominal conversion. Truth:
  :func:`strapcal.sim.truth.equivalent_triad` of the unit in that conversion. The units' ``S_nl``
  is set to 0, the one parameter the six poses cannot see (held at 0 by the fit), so that the
  models coincide.
* ``tilt_sweep``: the shipped ``paper_tilt_sweep`` on ``paper`` units (ADXL202 in duty cycle),
  :func:`strapcal.fit.axis.fit_axes`. The per-axis line is the true model only for an aligned,
  linear triad, so the units' accelerometer misalignment and ``S_nl`` are set to 0; truth: the
  line through the noise-free readings at the commanded poses (what an exact fixture gives).

Each parameter's 95 % coverage ``|estimate - truth| <= 1.96 se`` over the seeds, with its Wilson
interval (target 93-97 %), and ``RMSE / median se``, for three uncertainty models:

* ``declared``: noise + model error from the declared tolerances, then the misfit rule;
* ``no_model``: tolerances 0 (noise and the misfit rule alone);
* ``noise_only`` (Ferraris): the noise propagation alone, before any misfit rule, which is what
  the Ferraris fit stated before model error was part of its uncertainty.

Real session (../shared/data/imucal_ferraris_session, skipped when absent; imucal needed for the
comparison): every Ferraris parameter with imucal's estimate of it in the same parameters
(:func:`imucal_params`; the models coincide except imucal's gyro g-sensitivity, which moves its
gyro scales by a few 1e-5), the noise-only se, the stated se with the shipped tolerances, and
the reduced chi-square of the accelerometer and gyro residuals.

Result (200 seeds each, pose error 0.5 deg rms, turns off by 2 deg rms; about 50 s + 100 s):

* Ferraris, declared tolerances: coverage 93.0-97.5 % for all 21 observable parameters (every
  Wilson interval holds 95 %), RMSE/se 0.88-1.08; median chi2_red 0.77 (acc, 3 dof) and 0.94
  (gyro rest, 15 dof). Without the model-error term the misfit rule alone rescues part of the
  accelerometer (biases 78-82 %, misalignments 63-71 %; chi2 about 200, but a variance from 3
  dof is itself uncertain) and nothing of the gyro map: misalignments 39-52 %, scales 0-1 %
  (RMSE/se about 200: zero degrees of freedom, no residual can show a wrong turn). Noise alone
  (the se the Ferraris fit stated before): 0-8 % for everything the poses' geometry moves.
* Tilt sweep, declared tolerance: coverage 92.0-97.0 % (Wilson intervals hold 95 %), RMSE/se
  0.95-1.10, median chi2_red 0.97-1.02. Without it the misfit rule inflates every line (chi2
  about 370): biases are covered (91-95 %) but the scales over-covered (99.5-100 %, RMSE/se
  0.68-0.79), since a pose error moves the input by ``g cos(tilt)``, not uniformly.
* Real session: the shipped tolerances (0.5 deg, 2 deg) put the accelerometer bias se at
  0.016 m/s^2 (noise alone 3e-4) and every imucal estimate within 0.85 se; the norm residual is
  then within budget (chi2_red 0.46, 3 dof); the gyro rest levels are not (chi2_red 3.15,
  15 dof: gyro bias se inflated x1.77, a sign of the earth rate or drift).

Usage: ``python benchmarks/model_error.py [--seeds N] [--quick] [--pose DEG] [--turn DEG]``;
writes ``benchmarks/results/model_error.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from strapcal import protocols
from strapcal.calibration.conversion import Conversion
from strapcal.calibration.core import ferraris
from strapcal.calibration.site import Site
from strapcal.fit.axis import fit_axes
from strapcal.fit.ellipsoid import affine_to_acc_params
from strapcal.fit.ferraris import affine_to_gyr_params, fit_ferraris, rl_decompose
from strapcal.models import ACC_PARAMS, G0, GYR_PARAMS, acc_inverse
from strapcal.protocols.model import Protocol
from strapcal.segment import SegmentParams, detect_segments
from strapcal.sensors import get_sensor_model
from strapcal.sim import draw_unit, get_preset, simulate_session
from strapcal.sim.session import SimOptions
from strapcal.sim.truth import equivalent_triad

TEMP_C = 25.0
TARGET = (0.93, 0.97)
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "imucal_ferraris_session"
REAL_FS = 102.4


def real_session() -> tuple[np.ndarray, np.ndarray, dict[str, tuple[int, int]]] | None:
    """``(acc m/s^2, gyr deg/s, sections)`` of the real imucal Ferraris session, or ``None``."""
    if not DATA.is_dir():
        return None
    df = pl.read_csv(DATA / "example_ferraris_session.csv")
    sec = json.loads((DATA / "example_ferraris_session_list.json").read_text())
    return (
        df.select(["acc_x", "acc_y", "acc_z"]).to_numpy(),
        df.select(["gyr_x", "gyr_y", "gyr_z"]).to_numpy(),
        {k: (int(v["start"]), int(v["end"])) for k, v in sec.items()},
    )


def imucal_params(acc: Any, gyr: Any, sections: Any, rotation: np.ndarray) -> np.ndarray:
    """imucal's ``FerrarisCalibration`` of the session as our 24 Eq. (14)/(15) parameters, in
    the platform frame of our fit (``rotation``: its box-to-platform ``Q``)."""
    import pandas as pd
    from imucal import FerrarisCalibration, ferraris_regions_from_section_list

    cols = ["gyr_x", "gyr_y", "gyr_z", "acc_x", "acc_y", "acc_z"]
    df = pd.DataFrame(np.hstack([gyr, acc]), columns=cols)
    sl = pd.DataFrame({k: {"start": v[0], "end": v[1]} for k, v in sections.items()}).T
    ref = FerrarisCalibration().compute(
        ferraris_regions_from_section_list(df, sl),
        sampling_rate_hz=REAL_FS,
        from_acc_unit="m/s^2",
        from_gyr_unit="deg/s",
    )
    _, low = rl_decompose(np.linalg.inv(ref.K_a @ ref.R_a))
    acc_p = affine_to_acc_params(
        t=low, center=np.asarray(ref.b_a), offset=np.zeros(3), scale=np.full(3, G0)
    )
    gyr_p = affine_to_gyr_params(
        w=rotation.T @ np.linalg.inv(ref.K_g @ ref.R_g),
        center=np.asarray(ref.b_g),
        offset=np.zeros(3),
        scale=np.ones(3),
    )
    return np.concatenate([acc_p, gyr_p])


def real_comparison() -> dict[str, Any] | str:
    """Our Ferraris fit of the real session against imucal's (see the module docstring)."""
    data = real_session()
    if data is None:
        return f"not found: {DATA}"
    acc, gyr, sections = data
    tol = protocols.get("ferraris").tolerances
    fit = fit_ferraris(
        acc=acc,
        gyr=gyr,
        sections=sections,
        sample_rate_hz=REAL_FS,
        g_local=9.81,
        pose_tol_deg=tol.pose_deg,
        turn_tol_deg=tol.turn_deg,
    )
    bare = fit_ferraris(acc=acc, gyr=gyr, sections=sections, sample_rate_hz=REAL_FS, g_local=9.81)
    try:
        ref = imucal_params(acc, gyr, sections, fit.rotation)
    except ImportError:
        ref = np.full(24, np.nan)
    est = np.concatenate([fit.acc_params, fit.gyr_params])
    se = np.concatenate([fit.acc_se, fit.gyr_se])
    se_bare = np.concatenate([bare.acc_se, bare.gyr_se])
    rows = {}
    for k, n in enumerate((*ACC_PARAMS, *GYR_PARAMS)):
        if not np.isfinite(se[k]):
            continue
        rows[f"{'acc' if k < 12 else 'gyr'}:{n}"] = {
            "estimate": float(est[k]),
            "imucal": float(ref[k]),
            "se_noise_only": float(fit.se_noise[k]),
            "se_no_tolerance": float(se_bare[k]),
            "se_stated": float(se[k]),
            "z_stated": float((est[k] - ref[k]) / se[k]),
        }
    return {
        "tolerances": {"pose_deg": tol.pose_deg, "turn_deg": tol.turn_deg},
        "parameters": rows,
        "acc_chi2_reduced": fit.acc_misfit.chi2_reduced,
        "acc_inflated": fit.acc_misfit.inflated,
        "gyr_chi2_reduced": fit.gyr_misfit.chi2_reduced,
        "gyr_inflated": fit.gyr_misfit.inflated,
        "acc_chi2_reduced_no_tolerance": bare.acc_misfit.chi2_reduced,
        "notes": [fit.acc_misfit.note(), fit.gyr_misfit.note()],
    }


def with_tolerances(protocol: Protocol, **tol: float) -> Protocol:
    """``protocol`` with its declared tolerances replaced (none when ``tol`` is empty)."""
    options = {k: v for k, v in protocol.options.items() if k != "tolerances"}
    if tol:
        options["tolerances"] = dict(tol)
    return dataclasses.replace(protocol, options=options)


def _segments(sim: Any, protocol: Protocol) -> tuple[pl.DataFrame, pl.DataFrame]:
    meta = sim.meta
    samples = sim.samples.with_columns(pl.lit("u").alias("unit"), pl.lit("s").alias("session"))
    seg = detect_segments(
        samples,
        protocol=protocol,
        sample_rate_hz=meta.sample_rate_hz,
        sensor_model=get_sensor_model(meta.sensor_model),
        acc_raw_unit=meta.raw_units["acc"],
        gyr_raw_unit=meta.raw_units["gyr"],
        params=SegmentParams(),
    ).segments
    return samples, seg


def ferraris_trial(seed: int, pose: float, turn: float) -> dict[str, dict[str, float]]:
    """One simulated Ferraris session: error and se per parameter for each uncertainty model."""
    unit = draw_unit(get_preset("consumer_mems"), unit="u", seed=seed)
    p = np.array(unit.acc_params)
    p[9:12] = 0.0  # S_nl: not observable from six poses (held at 0 by the fit)
    unit = dataclasses.replace(unit, acc_params=tuple(p.tolist()))
    shipped = protocols.get("ferraris")
    opts = SimOptions(mount_error_deg=pose, turn_error_deg=turn, thermal=False)
    sim = simulate_session(
        unit, shipped, session="s", seed=seed, temperature_c=TEMP_C, options=opts
    )
    samples, seg = _segments(sim, shipped)
    model = get_sensor_model(sim.meta.sensor_model)
    ac = Conversion.of(
        "acc", offset=model.acc.offset, scale=model.acc.scale, raw_unit="counts", source="model"
    )
    gc = Conversion.of(
        "gyr", offset=model.gyr.offset, scale=model.gyr.scale, raw_unit="counts", source="model"
    )
    ta, tg = equivalent_triad(
        unit,
        acc_sf=(model.acc.scale,) * 3,
        acc_braw=(model.acc.offset,) * 3,
        gyr_sf=(model.gyr.scale,) * 3,
        gyr_braw=(model.gyr.offset,) * 3,
    )
    truth = {f"acc:{n}": float(ta[i]) for i, n in enumerate(ACC_PARAMS)}
    truth.update({f"gyr:{n}": float(tg[i]) for i, n in enumerate(GYR_PARAMS)})
    out: dict[str, dict[str, float]] = {}
    fs = float(sim.meta.sample_rate_hz)
    for label, proto in (
        ("declared", with_tolerances(shipped, pose_deg=pose, turn_deg=turn)),
        ("no_model", with_tolerances(shipped)),
    ):
        acc, gyr = ferraris(
            samples,
            seg,
            proto,
            acc_conversion=ac,
            gyr_conversion=gc,
            site=Site(),
            sample_rate_hz=fs,
        )
        for res in (acc, gyr):
            for n in res.names:
                if res.se[n] is not None:
                    key = f"{res.sensor}:{n}"
                    out.setdefault(key, {})[f"err_{label}"] = float(res.params[n]) - truth[key]
                    out[key][f"se_{label}"] = float(res.se[n])
        out.setdefault("_chi2", {})[f"acc_{label}"] = float(acc.residuals.chi2_reduced or np.nan)
        out["_chi2"][f"gyr_{label}"] = float(gyr.residuals.chi2_reduced or np.nan)
    # noise alone: the same closed form's noise propagation, before the misfit rule
    from strapcal.fit.ferraris import ferraris_sections

    acc_seg = seg.filter(pl.col("rejected").is_null()).sort("t_start")
    sections, angle, _ = ferraris_sections(acc_seg, shipped)
    fit = fit_ferraris(
        acc=ac.to_physical(samples.select("acc_x", "acc_y", "acc_z").to_numpy().astype(float)),
        gyr=gc.to_physical(samples.select("gyr_x", "gyr_y", "gyr_z").to_numpy().astype(float)),
        sections=sections,
        sample_rate_hz=fs,
        g_local=Site().gravity,
        expected_angle_deg=angle,
    )
    for k, n in enumerate((*ACC_PARAMS, *GYR_PARAMS)):
        key = f"{'acc' if k < 12 else 'gyr'}:{n}"
        if key in out:
            out[key]["err_noise_only"] = out[key]["err_no_model"]
            out[key]["se_noise_only"] = float(fit.se_noise[k])
    return out


def tilt_trial(seed: int, pose: float) -> dict[str, dict[str, float]]:
    """One simulated tilt sweep: error and se of each axis's ``S_f`` and ``b``."""
    unit = draw_unit(get_preset("paper"), unit="u", seed=seed)
    p = np.array(unit.acc_params)
    p[0:3] = 0.0  # misalignment: a per-axis line models an aligned triad
    p[9:12] = 0.0  # S_nl: and a linear one
    unit = dataclasses.replace(unit, acc_params=tuple(p.tolist()))
    shipped = protocols.get("paper_tilt_sweep")
    opts = SimOptions(mount_error_deg=pose, thermal=False)
    sim = simulate_session(
        unit, shipped, session="s", seed=seed, temperature_c=TEMP_C, options=opts
    )
    _, seg = _segments(sim, shipped)
    model = get_sensor_model(sim.meta.sensor_model)
    out: dict[str, dict[str, float]] = {}
    for label, tol in (("declared", pose), ("no_model", 0.0)):
        res = fit_axes(
            seg,
            sensor="acc",
            raw_unit=sim.meta.raw_units["acc"],
            full_scale=model.acc_range_g,
            g_local=opts.gravity_m_s2,
            pose_tol_deg=tol,
        )
        for fit in res.axes:
            i = "xyz".index(fit.axis)
            pts = res.points.filter(pl.col("axis") == fit.axis)
            x = pts["input"].to_numpy()  # commanded g component, g
            cmd = np.zeros((x.size, 3))
            cmd[:, i] = x
            clean = unit.acc_sf[i] * acc_inverse(unit.acc_params, cmd * G0)[:, i] / G0
            s_true, b_true = np.polyfit(x, clean + unit.acc_braw[i], 1)
            for n, est, se, tr in (
                (f"S_f_{fit.axis}", fit.S_f, fit.se_S_f, s_true),
                (f"b_raw_{fit.axis}", fit.b, fit.se_b, b_true),
            ):
                out.setdefault(n, {})[f"err_{label}"] = float(est - tr)
                out[n][f"se_{label}"] = float(se)
            out.setdefault("_chi2", {})[f"{fit.axis}_{label}"] = float(fit.chi2_red)
    return out


def summarise(
    trials: Sequence[dict[str, dict[str, float]]], labels: Sequence[str]
) -> dict[str, Any]:
    from thermal_sim import wilson  # a sibling script: on the path when this one is run

    keys = [k for k in trials[0] if not k.startswith("_")]
    table: dict[str, Any] = {}
    for key in keys:
        row: dict[str, Any] = {}
        for lab in labels:
            err = np.array([t[key][f"err_{lab}"] for t in trials if f"err_{lab}" in t[key]])
            se = np.array([t[key][f"se_{lab}"] for t in trials if f"se_{lab}" in t[key]])
            if err.size == 0:
                continue
            hit = int(np.sum(np.abs(err) <= 1.96 * se))
            lo, hi = wilson(hit, err.size)
            row[lab] = {
                "coverage": hit / err.size,
                "wilson": [lo, hi],
                "rmse_over_se": float(np.sqrt(np.mean(err**2)) / np.median(se)),
                "rmse": float(np.sqrt(np.mean(err**2))),
                "median_se": float(np.median(se)),
            }
        table[key] = row
    chi2 = {
        k: float(np.nanmedian([t["_chi2"][k] for t in trials])) for k in trials[0].get("_chi2", {})
    }
    return {"n": len(trials), "parameters": table, "median_chi2_reduced": chi2}


def _print(name: str, summary: dict[str, Any], labels: Sequence[str]) -> None:
    print(f"\n{name}: {summary['n']} seeds  (95 % coverage [Wilson], RMSE/se)")
    print(f"{'parameter':14s}" + "".join(f"{lab:>30s}" for lab in labels))
    for key, row in summary["parameters"].items():
        cells = []
        for lab in labels:
            c = row.get(lab)
            if c is None:
                cells.append(f"{'-':>30s}")
                continue
            cells.append(
                f"{c['coverage'] * 100:6.1f} [{c['wilson'][0] * 100:4.1f},{c['wilson'][1] * 100:5.1f}]"
                f" {c['rmse_over_se']:5.2f}".rjust(30)
            )
        print(f"{key:14s}" + "".join(cells))
    print(
        "median chi2_reduced:", {k: round(v, 3) for k, v in summary["median_chi2_reduced"].items()}
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=200)
    ap.add_argument("--quick", action="store_true", help="20 seeds")
    ap.add_argument("--pose", type=float, default=0.5, help="pose error, deg rms total angle")
    ap.add_argument("--turn", type=float, default=2.0, help="turn angle error, deg rms")
    a = ap.parse_args()
    n = 20 if a.quick else a.seeds
    res: dict[str, Any] = {"seeds": n, "pose_error_deg": a.pose, "turn_error_deg": a.turn}
    res["real"] = real_comparison()
    if isinstance(res["real"], dict):
        print("real Ferraris session against imucal (shipped tolerances):")
        print(
            f"{'parameter':14s}{'estimate':>12s}{'imucal':>12s}{'se noise':>10s}{'se':>10s}{'z':>7s}"
        )
        for key, r in res["real"]["parameters"].items():
            print(
                f"{key:14s}{r['estimate']:12.6f}{r['imucal']:12.6f}{r['se_noise_only']:10.2e}"
                f"{r['se_stated']:10.2e}{r['z_stated']:7.2f}"
            )
        print(*res["real"]["notes"], sep="\n")
    t0 = time.time()
    fer = [ferraris_trial(10_000 + s, a.pose, a.turn) for s in range(n)]
    res["ferraris"] = summarise(fer, ("declared", "no_model", "noise_only"))
    res["ferraris"]["runtime_s"] = time.time() - t0
    t1 = time.time()
    tilt = [tilt_trial(20_000 + s, a.pose) for s in range(n)]
    res["tilt_sweep"] = summarise(tilt, ("declared", "no_model"))
    res["tilt_sweep"]["runtime_s"] = time.time() - t1
    _print("ferraris", res["ferraris"], ("declared", "no_model", "noise_only"))
    _print("tilt_sweep", res["tilt_sweep"], ("declared", "no_model"))
    worst = [
        c["declared"]["coverage"]
        for s in ("ferraris", "tilt_sweep")
        for c in res[s]["parameters"].values()
    ]
    res["declared_coverage_range"] = [min(worst), max(worst)]
    print(
        f"\ndeclared: coverage {min(worst) * 100:.1f}-{max(worst) * 100:.1f} % "
        f"(target {TARGET[0] * 100:.0f}-{TARGET[1] * 100:.0f} %); runtime "
        f"{res['ferraris']['runtime_s']:.0f} s + {res['tilt_sweep']['runtime_s']:.0f} s"
    )
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "model_error.json").write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
