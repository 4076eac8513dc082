"""Acceptance benchmark: hand-held calibration of an unknown IMU from raw counts, with no prior.

Everything goes through ``strapcal.calibration.file.calibrate_file(path, protocol=...,
raw_units={"acc": "counts", "gyr": "counts"})`` -- the in-process code of ``strapcal calibrate
FILE --protocol P --raw-units acc=counts,gyr=counts --json`` -- on a Parquet file: the
accelerometer conversion comes from the ellipsoid through the static poses, the gyro's from its
rest level and the rotations, and the joint hand-held fit is made relative to those data-derived
conversions (:func:`strapcal.calibration.core.handheld`).

The sessions (:func:`protocol_text`, :func:`user_session`)
    Like a user's hand-held recording: simulator preset ``unsigned16`` (unsigned 16-bit counts,
    offset ~32768, ~414 counts per m/s^2, ~4777 counts per rad/s, axis misalignments of 1-3 deg,
    the gyro triad rotated a few degrees from the accelerometer's), 100 Hz, 50 s of rest, then 37
    poses whose durations are drawn uniformly in 3-5 s (the protocol is written out step by step,
    one duration per pose), joined by free 3 s rotations. One unit and one session per seed.

How estimates are compared with the truth
    The stated parameters perturb a conversion that is itself estimated from the data, so the
    simulator's truth (defined on the TRUE per-axis conversion) is re-expressed relative to the
    very conversion the fit used, with :func:`strapcal.sim.reexpress.reexpress_acc` /
    ``reexpress_gyr`` (exact: the same raw-to-calibrated map in the fit's coordinates). The
    error ``estimate - re-expressed truth`` is then the error of the end-to-end calibrated map
    in those coordinates; the coverage of ``estimate +- 1.96 se`` is counted for every parameter
    the fit estimated (observable, with a standard error) among the 9 accelerometer and 12 gyro
    parameters of the bound; ``S_nl`` is estimated where the poses drive an axis to both sides
    (``--nonlinearity auto``, the default) and is a nuisance here, not counted.

1. Coverage (:func:`coverage`), three variants of the preset, the same seeds:

   * ``as_drawn`` -- the preset as shipped: what a user's unit looks like, with a quadratic
     accelerometer nonlinearity ``S_nl`` (drawn with 4e-5 s^2/m spread; estimated by the fit on
     the axes the poses drive to both sides) and noise band-limited at 40 Hz,
     close to the 50 Hz Nyquist frequency (correlated samples; the fit weights with the sample
     variance as if they were white);
   * ``snl0`` -- the same with ``S_nl = 0``;
   * ``snl0_white`` -- also white noise (bandwidth at Nyquist: the simulator leaves it white,
     with the same low-frequency density), i.e. the fit's own noise model.

   Per parameter: coverage with its Wilson 95 % interval (``scipy.stats.binomtest``), RMS of the
   z-scores ``(estimate - truth) / se``, RMSE against the RMS stated se. Pooled: all parameters
   of all seeds (the parameters of one seed are correlated, so the pooled Wilson interval is
   narrower than the truth). With 200 seeds one parameter's coverage has a sampling spread of
   1.5 points, so a point estimate outside 93-97 % is not by itself a failure: each parameter
   is also judged by whether its Wilson interval reaches the band.

2. Efficiency against the independent Cramer-Rao bound (:func:`efficiency`)
   The bound of ``benchmarks/handheld.py`` (:func:`residual_bound`, imported, not copied; exact
   kinematics and its own simulator, independent of the fit's code) on that benchmark's own
   simulation, made like the user's session (:func:`crlb_session`): 38 poses -- the first
   stretched to 50 s of rest, the others to 3-5 s by repeating their noise-free samples --
   joined by 3 s two-leg rotations, white noise at the ``unsigned16`` per-sample levels, then
   converted to integer unsigned counts (offset 32768, 414 counts per m/s^2, 4777 counts per
   rad/s; the rounding is in the bound as uniform noise of variance 1/12 count^2) and calibrated
   from counts with no prior like the user sessions. The bound is evaluated at the static
   intervals the command detected (each is checked to lie inside a true pose) and mapped to the
   fit's coordinates with the Jacobian of the re-expression at the fit's conversions. Reported:
   RMSE / bound per parameter (max and median; sampling error ~ ``1/sqrt(2 runs)``), the
   stated se over the bound, ``e^T F e / 21`` and the coverage on these sessions.

3. Start-scale invariance (:func:`start_scale`)
   One user session is calibrated with its gyro counts converted by a nominal
   :class:`~strapcal.calibration.conversion.Conversion` whose scale is 0.25, 0.5, 2 and 4 times
   the true one -- and, since multiples by powers of two leave every floating-point step of a
   scale-equivariant search exact, also those multiples times per-axis factors (0.9, 1.0, 1.15)
   -- and with no gyro conversion at all (from the data). The end-to-end calibrated gyro map
   (raw counts to deg/s, evaluated on every sample of the recording) and accelerometer map of
   each are compared with the start at the true scale: largest difference over the largest
   calibrated value.

4. Speed (:func:`speed`) on one user session: ``calibrate_file`` in-process (read, detect, fit)
   after one warm-up run, median of >= 7; the JSON document separately; the whole ``strapcal
   calibrate --json`` process from counts (the console script of this interpreter, median of
   >= 5 runs, 1-min load average sampled before each) and, for comparison, the bare
   ``python -c "import strapcal.cli"`` start; a cProfile of one in-process call (top functions by
   own time and the stage cumulative times).

Usage: ``python benchmarks/handheld_counts.py [--quick] [--seeds N] [--crlb-seeds N]``; the full
run writes ``benchmarks/results/handheld_counts.json`` (``--quick``: a few seeds, nothing written
unless ``--out`` is given).
"""

from __future__ import annotations

import argparse
import cProfile
import importlib.util
import json
import math
import os
import pstats
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Sequence
from dataclasses import replace
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import polars as pl
from scipy.stats import binomtest

from strapcal import protocols
from strapcal.calibration.conversion import Conversion
from strapcal.calibration.core import calibrate_session
from strapcal.calibration.file import FileCalibration, calibrate_file
from strapcal.calibration.result import SensorResult
from strapcal.calibration.site import Site
from strapcal.errors import FitError
from strapcal.ingest.recording import read_recording
from strapcal.models import ACC_PARAMS, G0, GYR_PARAMS, acc_forward, gyr_forward
from strapcal.segment import SegmentParams, detect_segments
from strapcal.segment.select import usable_segments
from strapcal.sim import Preset, UnitTruth, draw_unit, get_preset, simulate_session
from strapcal.sim.reexpress import reexpress_acc, reexpress_gyr

# --------------------------------------------------------------------------- set-up

FS = 100.0
REST_S = 50.0
N_POSES = 37
MOVE_S = 3.0
POSE_S = (3.0, 5.0)
RAW = {"acc": "counts", "gyr": "counts"}
#: The unsigned16 conversion of the bound's sessions: counts at zero, per m/s^2, per deg/s.
U16_OFFSET = 32768.0
ACC_PER_MS2 = 414.0
GYR_PER_DPS = 4777.0 * math.pi / 180.0
VARIANTS = ("as_drawn", "snl0", "snl0_white")
#: Gyro start scales (times the true one) of the invariance check, and the per-axis factors.
START_FACTORS = (0.25, 0.5, 2.0, 4.0)
AXIS_SPREAD = (0.9, 1.0, 1.15)
TARGETS = {
    "coverage": (0.93, 0.97),
    "rmse_over_crlb_max": 1.0 / 0.9,
    "start_scale_rel": 1e-6,
    "compute_s": 0.25,
    "process_s": 0.9,
}
N_ACC = 9  # theta (3), b (3), dS (3): the accelerometer parameters the hand-held fit estimates
NAMES = tuple(f"acc.{n}" for n in ACC_PARAMS[:N_ACC]) + tuple(f"gyr.{n}" for n in GYR_PARAMS)


def handheld_bench() -> ModuleType:
    """``benchmarks/handheld.py`` (the independent bound and its simulator), imported once."""
    name = "strapcal_bench_handheld"
    if name in sys.modules:
        return sys.modules[name]
    path = Path(__file__).resolve().with_name("handheld.py")
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def protocol_text(seed: int) -> str:
    """A free hand-held protocol: 50 s rest, then 37 poses of 3-5 s (drawn per seed, written
    out one step each) after free 3 s rotations."""
    rng = np.random.default_rng([seed, 1])
    lines = [
        "name: handheld_counts",
        "version: 1",
        f"description: hand-held, {REST_S:g} s rest then {N_POSES} poses of 3-5 s",
        "sensor: both",
        "options: {free_poses: true, min_static_s: 1}",
        "steps:",
        f"  - {{kind: static, duration_s: {REST_S:g}, label: initial rest}}",
    ]
    for i, d in enumerate(rng.uniform(*POSE_S, size=N_POSES), start=1):
        lines.append(f"  - {{kind: rotation, duration_s: {MOVE_S:g}, label: 'move {i}'}}")
        lines.append(f"  - {{kind: static, duration_s: {d:.2f}, label: 'pose {i}'}}")
    return "\n".join(lines) + "\n"


def variant_preset(variant: str) -> Preset:
    """The ``unsigned16`` preset as drawn, without ``S_nl`` (``snl0``), also with white noise
    (``snl0_white``: bandwidth at Nyquist, which the simulator leaves white)."""
    pre = get_preset("unsigned16")
    if variant == "as_drawn":
        return pre
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
    sd = list(pre.acc_triad_sd)
    sd[9:12] = [0.0, 0.0, 0.0]
    mean = list(pre.acc_triad_mean)
    mean[9:12] = [0.0, 0.0, 0.0]
    pre = replace(pre, acc_triad_sd=tuple(sd), acc_triad_mean=tuple(mean))
    if variant == "snl0_white":
        pre = replace(pre, acc_bandwidth_hz=FS / 2, gyr_bandwidth_hz=FS / 2)
    return pre


def user_session(seed: int, variant: str = "as_drawn") -> tuple[UnitTruth, pl.DataFrame, str]:
    """One simulated unit and its hand-held session: (truth, raw samples, protocol text)."""
    text = protocol_text(seed)
    proto = protocols.parse(text, source="handheld_counts")
    unit = draw_unit(variant_preset(variant), unit=f"hh-{seed:04d}", seed=seed)
    sim = simulate_session(unit, proto, session="hh", seed=seed, sample_rate_hz=FS)
    return unit, sim.samples.drop("step"), text


def write_recording(samples: pl.DataFrame, text: str, workdir: Path) -> tuple[Path, Path]:
    """The recording as a Parquet file and its protocol as YAML, in ``workdir``."""
    rec, proto = workdir / "recording.parquet", workdir / "protocol.yaml"
    samples.write_parquet(rec)
    proto.write_text(text)
    return rec, proto


def calibrate_counts(
    samples: pl.DataFrame, text: str, workdir: Path, *, nonlinearity: str = "auto"
) -> FileCalibration:
    """``strapcal calibrate FILE --protocol P --raw-units acc=counts,gyr=counts`` in-process
    (``--nonlinearity fix`` where the truth has none and the bound assumes it known)."""
    rec, proto = write_recording(samples, text, workdir)
    return calibrate_file(rec, protocol=str(proto), raw_units=dict(RAW), nonlinearity=nonlinearity)


def results_of(fc: FileCalibration) -> tuple[SensorResult, SensorResult]:
    cal = fc.calibration.results
    return cal[("acc", "handheld")], cal[("gyr", "handheld")]


def truth_in_fit_coordinates(
    acc: SensorResult,
    gyr: SensorResult,
    *,
    acc_params: Sequence[float],
    gyr_params: Sequence[float],
    acc_conv: tuple[Sequence[float], Sequence[float]],
    gyr_conv: tuple[Sequence[float], Sequence[float]],
) -> tuple[np.ndarray, np.ndarray]:
    """The true parameters (defined on the true per-axis conversions ``(S_f, b)``)
    re-expressed relative to the conversions ``acc`` and ``gyr`` were fitted on."""
    ta = reexpress_acc(
        acc_params,
        sf_true=acc_conv[0],
        braw_true=acc_conv[1],
        sf=acc.conversion.scale,
        braw=acc.conversion.offset,
    )
    tg = reexpress_gyr(
        gyr_params,
        sf_true=gyr_conv[0],
        braw_true=gyr_conv[1],
        sf=gyr.conversion.scale,
        braw=gyr.conversion.offset,
    )
    return ta, tg


def _estimated(res: SensorResult, truth: np.ndarray) -> dict[str, tuple[float, float, float]]:
    """``{sensor.name: (estimate, se, truth)}`` of the parameters the fit estimated."""
    out = {}
    for i, n in enumerate(res.names):
        v, se = res.params[n], res.se[n]
        if res.observable[n] and v is not None and se is not None:
            out[f"{res.sensor}.{n}"] = (float(v), float(se), float(truth[i]))
    return out


def wilson(k: int, n: int) -> tuple[float, float]:
    """Wilson 95 % interval of a proportion ``k / n``."""
    if n == 0:
        return (math.nan, math.nan)
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return (float(ci.low), float(ci.high))


# --------------------------------------------------------------------------- 1. coverage


def coverage_trial(seed: int, variant: str, workdir: Path) -> dict[str, Any]:
    """One user session calibrated from counts: per estimated parameter (estimate, se, truth);
    ``error`` instead when the command refused the recording."""
    unit, samples, text = user_session(seed, variant)
    try:
        fc = calibrate_counts(samples, text, workdir)
    except FitError as exc:
        return {"seed": seed, "error": str(exc)}
    acc, gyr = results_of(fc)
    ta, tg = truth_in_fit_coordinates(
        acc,
        gyr,
        acc_params=unit.acc_params,
        gyr_params=unit.gyr_params,
        acc_conv=(unit.acc_sf, unit.acc_braw),
        gyr_conv=(unit.gyr_sf, unit.gyr_braw),
    )
    return {
        "seed": seed,
        "params": {**_estimated(acc, ta), **_estimated(gyr, tg)},
        "acc_chi2": acc.residuals.chi2_reduced,
        "se_scaled_up": any("standard errors scaled up" in n for n in gyr.notes),
    }


def summarise_coverage(trials: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Coverage per parameter and pooled (see the module docstring)."""
    ok = [t for t in trials if "error" not in t]
    per: dict[str, Any] = {}
    all_hit = all_n = 0
    all_z: list[float] = []
    lo_band, hi_band = TARGETS["coverage"]
    for name in NAMES:
        rows = [t["params"][name] for t in ok if name in t["params"]]
        if not rows:
            continue
        v, se, tv = (np.array(c) for c in zip(*rows, strict=True))
        z = (v - tv) / se
        hit = int(np.sum(np.abs(z) < 1.96))
        lo, hi = wilson(hit, z.size)
        per[name] = {
            "n": int(z.size),
            "coverage": hit / z.size,
            "wilson": [lo, hi],
            "in_band": lo_band <= hit / z.size <= hi_band,
            "consistent_with_band": hi >= lo_band and lo <= hi_band,
            "z_rms": float(np.sqrt(np.mean(z**2))),
            "z_mean": float(np.mean(z)),
            "rmse": float(np.sqrt(np.mean((v - tv) ** 2))),
            "se_rms": float(np.sqrt(np.mean(se**2))),
        }
        all_hit += hit
        all_n += z.size
        all_z.extend(z.tolist())
    lo, hi = wilson(all_hit, all_n)
    chi2 = [t["acc_chi2"] for t in ok if t["acc_chi2"] is not None]
    return {
        "seeds": len(trials),
        "failed": [{"seed": t["seed"], "error": t["error"]} for t in trials if "error" in t],
        "pooled": {
            "n": all_n,
            "coverage": all_hit / all_n if all_n else math.nan,
            "wilson": [lo, hi],
            "z_rms": float(np.sqrt(np.mean(np.square(all_z)))) if all_z else math.nan,
        },
        "params_in_band": sum(p["in_band"] for p in per.values()),
        "params_consistent_with_band": sum(p["consistent_with_band"] for p in per.values()),
        "n_params": len(per),
        "acc_chi2_reduced_median": float(np.median(chi2)) if chi2 else math.nan,
        "gyro_se_scaled_up_fraction": float(np.mean([t["se_scaled_up"] for t in ok])),
        "per_parameter": per,
    }


def coverage(seeds: Iterable[int], variant: str, workdir: Path) -> dict[str, Any]:
    """Coverage of the stated 95 % intervals over ``seeds`` user sessions of ``variant``."""
    return summarise_coverage([coverage_trial(s, variant, workdir) for s in seeds])


# --------------------------------------------------------------------------- 2. efficiency


def crlb_session(seed: int) -> tuple[pl.DataFrame, Any, np.ndarray]:
    """``benchmarks/handheld.py``'s simulation made like a user session, in unsigned counts.

    38 poses (3 s each) joined by 3 s two-leg rotations; each pose then lengthened by repeating
    its noise-free samples (exact: the pose does not move) -- the first to 50 s of rest, the
    others by 0-2 s -- white noise at the ``unsigned16`` per-sample levels drawn afresh, and the
    per-axis outputs converted to integer counts. Returns the samples, the bound's
    :class:`Truth` (noise levels include the rounding) and the true static intervals.
    """
    hb = handheld_bench()
    pre = get_preset("unsigned16")
    sd_acc = pre.acc_noise_density * math.sqrt(FS / 2)  # white, same low-frequency density
    sd_gyr = pre.gyr_noise_density * math.sqrt(FS / 2)
    _, _, _, st, tr = hb.simulate(seed, n_poses=N_POSES + 1, t_static=POSE_S[0], t_move=MOVE_S,
                                  sd_acc=sd_acc, sd_gyr=sd_gyr, g=G0, truth=True)  # fmt: skip
    rng = np.random.default_rng([seed, 2])
    extra = np.r_[REST_S - POSE_S[0], rng.uniform(0.0, POSE_S[1] - POSE_S[0], len(st) - 1)]
    extra_n = np.round(extra * tr.fs).astype(int)
    rot, f0, w0, static = [], [], [], []
    prev = shift = 0
    for k, (a, b) in enumerate(st):
        rot += [tr.rot[prev:b], np.broadcast_to(tr.rot[b - 1], (extra_n[k], 3, 3))]
        f0 += [tr.f_o[prev:b], np.broadcast_to(tr.f_o[b - 1], (extra_n[k], 3))]
        w0 += [tr.w_o[prev:b], np.broadcast_to(tr.w_o[b - 1], (extra_n[k], 3))]
        static.append((a + shift, b + shift + extra_n[k]))
        shift += extra_n[k]
        prev = b
    rot_a = np.concatenate([*rot, tr.rot[prev:]])
    f0_a = np.concatenate([*f0, tr.f_o[prev:]])
    w0_a = np.concatenate([*w0, tr.w_o[prev:]])
    acc_counts = np.round(ACC_PER_MS2 * (f0_a + rng.normal(scale=sd_acc, size=f0_a.shape)))
    gyr_counts = np.round(GYR_PER_DPS * (w0_a + rng.normal(scale=sd_gyr, size=w0_a.shape)))
    truth = hb.Truth(
        rot=rot_a,
        f_o=f0_a,
        w_o=w0_a,
        sd_acc=math.sqrt(sd_acc**2 + (1.0 / ACC_PER_MS2) ** 2 / 12.0),
        sd_gyr=math.sqrt(sd_gyr**2 + (1.0 / GYR_PER_DPS) ** 2 / 12.0),
        fs=tr.fs,
        g=tr.g,
    )
    data = {"t": np.arange(len(f0_a)) / tr.fs}
    for i, ax in enumerate("xyz"):
        data[f"acc_{ax}"] = acc_counts[:, i] + U16_OFFSET
    for i, ax in enumerate("xyz"):
        data[f"gyr_{ax}"] = gyr_counts[:, i] + U16_OFFSET
    return pl.DataFrame(data), truth, np.array(static)


def efficiency_trial(seed: int, workdir: Path) -> dict[str, Any]:
    """One bound session: the errors of the 21 estimates, their bound and stated se."""
    hb = handheld_bench()
    samples, truth, true_static = crlb_session(seed)
    try:
        fc = calibrate_counts(samples, protocol_text(seed), workdir, nonlinearity="fix")
    except FitError as exc:
        return {"seed": seed, "error": str(exc)}
    acc, gyr = results_of(fc)
    det = usable_segments(fc.segments, "static").select(["i_start", "i_end"]).to_numpy()
    inside = all(bool(np.any((true_static[:, 0] <= a) & (b <= true_static[:, 1]))) for a, b in det)
    if not inside:
        return {"seed": seed, "error": "a detected static interval is not inside a true pose"}
    bound = hb.residual_bound(truth, det)
    acc_conv = ([ACC_PER_MS2 * G0] * 3, [U16_OFFSET] * 3)
    gyr_conv = ([GYR_PER_DPS] * 3, [U16_OFFSET] * 3)

    def fit_coords(x: np.ndarray) -> np.ndarray:
        ta, tg = truth_in_fit_coordinates(
            acc,
            gyr,
            acc_params=np.r_[x[:N_ACC], 0.0, 0.0, 0.0],
            gyr_params=x[N_ACC:],
            acc_conv=acc_conv,
            gyr_conv=gyr_conv,
        )
        return np.r_[ta[:N_ACC], tg]

    theta = np.r_[hb.P_ACC[:N_ACC], hb.Q_GYR]
    jac = hb._fd(fit_coords, theta, 1e-7)
    cov = jac @ bound["cov"] @ jac.T
    got = {**_estimated(acc, np.zeros(12)), **_estimated(gyr, np.zeros(12))}
    est = np.array([got[n][0] if n in got else math.nan for n in NAMES])
    se = np.array([got[n][1] if n in got else math.nan for n in NAMES])
    err = est - fit_coords(theta)
    return {
        "seed": seed,
        "poses": len(det),
        "err": err,
        "bound_var": np.diag(cov),
        "se": se,
        "mahalanobis": float(err @ np.linalg.solve(cov, err)),
    }


def efficiency(seeds: Iterable[int], workdir: Path) -> dict[str, Any]:
    """RMSE against the independent Cramer-Rao bound over ``seeds`` bound sessions."""
    hb = handheld_bench()
    deriv = float(hb.check_bound_derivatives())
    trials = [efficiency_trial(s, workdir) for s in seeds]
    ok = [t for t in trials if "error" not in t]
    e = np.array([t["err"] for t in ok])
    bvar = np.array([t["bound_var"] for t in ok])
    se = np.array([t["se"] for t in ok])
    rmse = np.sqrt(np.mean(e**2, axis=0))
    crlb = np.sqrt(np.mean(bvar, axis=0))  # RMS of the per-run bounds
    ratio = rmse / crlb
    se_rms = np.sqrt(np.mean(se**2, axis=0))
    z = np.abs(e / se) < 1.96
    per = {}
    for j, n in enumerate(NAMES):
        hit = int(z[:, j].sum())
        per[n] = {
            "rmse": float(rmse[j]),
            "crlb": float(crlb[j]),
            "ratio": float(ratio[j]),
            "stated_se_rms": float(se_rms[j]),
            "stated_over_bound": float(se_rms[j] / crlb[j]),
            "coverage": hit / len(ok),
            "wilson": list(wilson(hit, len(ok))),
        }
    hits = int(z.sum())
    return {
        "runs": len(trials),
        "failed": [{"seed": t["seed"], "error": t["error"]} for t in trials if "error" in t],
        "poses_detected": sorted({t["poses"] for t in ok}),
        "bound_derivative_check_rel_err": deriv,
        "ratio_sampling_error_1sd": 1.0 / math.sqrt(2 * len(ok)),
        "ratio_max": float(ratio.max()),
        "ratio_median": float(np.median(ratio)),
        "ratio_max_param": NAMES[int(np.argmax(ratio))],
        "stated_over_bound_median": float(np.median(se_rms / crlb)),
        "stated_over_bound_range": [float(np.min(se_rms / crlb)), float(np.max(se_rms / crlb))],
        "mahalanobis_mean_over_dof": float(np.mean([t["mahalanobis"] for t in ok]) / len(NAMES)),
        "pooled_coverage": hits / z.size,
        "pooled_wilson": list(wilson(hits, z.size)),
        "per_parameter": per,
    }


# --------------------------------------------------------------------------- 3. start scale


def start_scale(
    seed: int,
    workdir: Path,
    factors: Sequence[float] = START_FACTORS,
    spread: Sequence[float] = AXIS_SPREAD,
) -> dict[str, Any]:
    """Calibrated maps from gyro conversions ``factor`` (and ``factor * spread`` per axis) times
    the true scale, and from none, against the start at the true scale (module docstring)."""
    unit, samples, text = user_session(seed)
    rec, proto_path = write_recording(samples, text, workdir)
    proto = protocols.read(proto_path)
    got = read_recording(rec, acc_unit="counts", gyr_unit="counts")
    raw, rate = got.samples, float(got.sample_rate_hz)
    seg = detect_segments(raw, protocol=proto, sample_rate_hz=rate, sensor_model=None,
                          acc_raw_unit="counts", gyr_raw_unit="counts",
                          params=SegmentParams.for_protocol(proto)).segments  # fmt: skip
    xa = raw.select(["acc_x", "acc_y", "acc_z"]).to_numpy().astype(np.float64)
    xg = raw.select(["gyr_x", "gyr_y", "gyr_z"]).to_numpy().astype(np.float64)
    true_sf = np.asarray(unit.gyr_sf)

    def maps(scale: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, int]:
        conv = None
        if scale is not None:
            conv = Conversion.of("gyr", offset=unit.gyr_braw, scale=scale * true_sf,
                                 raw_unit="counts", source="start-scale check")  # fmt: skip
        cal = calibrate_session(raw, seg, proto, site=Site(), acc_conversion=None,
                                gyr_conversion=conv, sample_rate_hz=rate,
                                acc_raw_unit="counts", gyr_raw_unit="counts")  # fmt: skip
        a, g = cal.results[("acc", "handheld")], cal.results[("gyr", "handheld")]
        w = gyr_forward(g.vector, g.conversion.to_physical(xg))
        f = acc_forward(a.vector, a.conversion.to_physical(xa))
        return w, f, g.residuals.n_iter

    w_ref, f_ref, _ = maps(np.ones(3))
    out: dict[str, Any] = {"seed": seed, "starts": {}}
    starts: list[tuple[str, np.ndarray | None]] = [("from data (no conversion)", None)]
    starts += [(f"{k:g}x", np.full(3, k)) for k in factors]
    starts += [(f"{k:g}x * {tuple(spread)}", k * np.asarray(spread)) for k in factors]
    for label, scale in starts:
        try:
            w, f, n_iter = maps(scale)
        except FitError as exc:
            out["starts"][label] = {"error": str(exc)}
            continue
        out["starts"][label] = {
            "gyr_rel": float(np.max(np.abs(w - w_ref)) / np.max(np.abs(w_ref))),
            "acc_rel": float(np.max(np.abs(f - f_ref)) / np.max(np.abs(f_ref))),
            "n_iter": n_iter,
        }
    rel = [max(v["gyr_rel"], v["acc_rel"]) for v in out["starts"].values() if "error" not in v]
    out["max_rel"] = max(rel) if len(rel) == len(out["starts"]) else math.inf
    return out


# --------------------------------------------------------------------------- 4. speed


def _command() -> list[str]:
    return list(handheld_bench()._command())


def _profile(rec: Path, proto: Path) -> dict[str, Any]:
    """cProfile of one in-process ``calibrate_file``: top functions by own time, stage totals."""
    prof = cProfile.Profile()
    prof.enable()
    calibrate_file(rec, protocol=str(proto), raw_units=dict(RAW))
    prof.disable()
    st = pstats.Stats(prof)
    total = float(st.total_tt)  # type: ignore[attr-defined]
    rows = []
    for (file, line, func), (_cc, nc, tt, ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
        short = file.split("/site-packages/")[-1].split("/src/")[-1]
        rows.append({"function": f"{short}:{line}({func})", "ncalls": nc, "tottime": tt,
                     "cumtime": ct})  # fmt: skip
    rows.sort(key=lambda r: -r["tottime"])
    stages = {
        "read_recording": "ingest/recording.py",
        "detect_segments": "segment/detect.py",
        "protocol_of": "calibration/file.py",
        "calibrate_session": "calibration/core.py",
        "fit_handheld": "fit/handheld.py",
        "data_acc_conversion": "calibration/core.py",
        "fit_ellipsoid": "fit/ellipsoid.py",
        "_scale_start": "fit/handheld.py",
    }
    cum = {}
    for (file, _line, func), (_cc, nc, _tt, ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
        if func in stages and file.endswith(stages[func]):
            cum[func] = {"cumtime": ct, "ncalls": nc}
    return {"total_s_under_profiler": total, "stages": cum, "top_by_own_time": rows[:15]}


def _import_times(cmd: list[str]) -> dict[str, Any]:
    """``python -X importtime`` of the command: total and the largest top-level imports [s]."""
    err = subprocess.run(cmd, capture_output=True, text=True, check=True).stderr
    top: list[tuple[float, str]] = []
    for line in err.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _, cum, name = line.split("|")
        if not name.startswith("  "):  # a top-level import (its children are indented further)
            top.append((int(cum) / 1e6, name.strip()))
    top.sort(reverse=True)
    return {
        "total_s": sum(c for c, _ in top),
        "largest": [{"module": n, "cumulative_s": c} for c, n in top[:8]],
    }


def speed(repeats: int = 7, proc_repeats: int = 5, seed: int = 0) -> dict[str, Any]:
    """In-process and whole-process time of one user session from counts (module docstring)."""
    _, samples, text = user_session(seed)
    with tempfile.TemporaryDirectory() as d:
        rec, proto = write_recording(samples, text, Path(d))
        t0 = time.perf_counter()
        fc = calibrate_file(rec, protocol=str(proto), raw_units=dict(RAW))
        first = time.perf_counter() - t0
        compute, cpu, doc_t = [], [], []
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            fc = calibrate_file(rec, protocol=str(proto), raw_units=dict(RAW))
            compute.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            t0 = time.perf_counter()
            doc = fc.document()
            doc_t.append(time.perf_counter() - t0)
        prof = _profile(rec, proto)
        cmd = [*_command(), "calibrate", str(rec), "--protocol", str(proto),
               "--raw-units", "acc=counts,gyr=counts", "--json"]  # fmt: skip
        subprocess.run(cmd, capture_output=True, text=True, check=True)  # warm the OS caches
        wall, load = [], []
        out = None
        for _ in range(proc_repeats):
            load.append(os.getloadavg()[0])
            t0 = time.perf_counter()
            out = subprocess.run(cmd, capture_output=True, text=True, check=True)
            wall.append(time.perf_counter() - t0)
        assert out is not None
        proc_doc = json.loads(out.stdout)
        floor = []
        for _ in range(proc_repeats):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", "import strapcal.cli"], check=True)
            floor.append(time.perf_counter() - t0)
        script = cmd[1:] if cmd[0] == sys.executable else cmd  # the console script is Python
        imports = _import_times([sys.executable, "-X", "importtime", *script])
    same = max(
        abs(a["value"] - b["value"])
        for a, b in zip(doc["coefficients"], proc_doc["coefficients"], strict=True)
        if a["value"] is not None
    )
    return {
        "samples": samples.height,
        "duration_s": float(samples["t"][-1]),
        "poses": len(usable_segments(fc.segments, "static")),
        "compute_first_run_s": first,
        "compute_runs_s": compute,
        "compute_s_median": float(np.median(compute)),
        "compute_cpu_s_median": float(np.median(cpu)),
        "document_s_median": float(np.median(doc_t)),
        "process_command": " ".join(Path(c).name for c in cmd),
        "process_wall_s": wall,
        "process_wall_s_median": float(np.median(wall)),
        "load_average_1min_before_runs": load,
        "import_strapcal_cli_s_median": float(np.median(floor)),
        "process_imports": imports,
        "process_vs_in_process_max_abs_diff": same,
        "cpu_count": os.cpu_count(),
        "profile": prof,
    }


# --------------------------------------------------------------------------- driver


def verdicts(res: dict[str, Any]) -> dict[str, Any]:
    """Each acceptance target against what was measured."""
    lo, hi = TARGETS["coverage"]
    out: dict[str, Any] = {}
    for v, c in res.get("coverage", {}).items():
        out[f"coverage_{v}"] = {
            "pooled_in_band": lo <= c["pooled"]["coverage"] <= hi,
            "params_in_band": f"{c['params_in_band']}/{c['n_params']}",
            "params_consistent_with_band": f"{c['params_consistent_with_band']}/{c['n_params']}",
            "failed_seeds": len(c["failed"]),
        }
    if "efficiency" in res:
        e = res["efficiency"]
        out["rmse_over_crlb"] = {
            "max": e["ratio_max"],
            "median": e["ratio_median"],
            "pass": e["ratio_max"] <= TARGETS["rmse_over_crlb_max"],
        }
    if "start_scale" in res:
        m = res["start_scale"]["max_rel"]
        out["start_scale"] = {"max_rel": m, "pass": m <= TARGETS["start_scale_rel"]}
    if "speed" in res:
        s = res["speed"]
        out["compute"] = {
            "median_s": s["compute_s_median"],
            "pass": s["compute_s_median"] <= TARGETS["compute_s"],
        }
        out["process"] = {
            "median_s": s["process_wall_s_median"],
            "pass": s["process_wall_s_median"] <= TARGETS["process_s"],
        }
    return out


def _print(res: dict[str, Any]) -> None:
    for v, c in res["coverage"].items():
        p = c["pooled"]
        print(f"\ncoverage [{v}] {c['seeds']} seeds ({len(c['failed'])} refused): pooled "
              f"{p['coverage']:.3f} [{p['wilson'][0]:.3f}, {p['wilson'][1]:.3f}] z_rms "
              f"{p['z_rms']:.2f}; in band {c['params_in_band']}/{c['n_params']}, consistent "
              f"{c['params_consistent_with_band']}/{c['n_params']}; acc chi2_r median "
              f"{c['acc_chi2_reduced_median']:.2f}")  # fmt: skip
        print(f"  {'param':14s} {'cover':>6s} {'wilson':>15s} {'z_rms':>6s} {'z_mean':>7s}")
        for n, q in c["per_parameter"].items():
            print(f"  {n:14s} {q['coverage']:6.3f} [{q['wilson'][0]:.3f}, {q['wilson'][1]:.3f}] "
                  f"{q['z_rms']:6.2f} {q['z_mean']:7.2f}")  # fmt: skip
    e = res["efficiency"]
    print(f"\nefficiency: {e['runs']} runs ({len(e['failed'])} refused), poses "
          f"{e['poses_detected']}; RMSE/CRLB max {e['ratio_max']:.3f} ({e['ratio_max_param']}) "
          f"median {e['ratio_median']:.3f} (target <= {TARGETS['rmse_over_crlb_max']:.3f}, "
          f"sampling error {e['ratio_sampling_error_1sd']:.3f}); stated se / bound median "
          f"{e['stated_over_bound_median']:.3f}; e'Fe/dof {e['mahalanobis_mean_over_dof']:.3f}; "
          f"coverage {e['pooled_coverage']:.3f}")  # fmt: skip
    print(
        f"  {'param':14s} {'rmse':>10s} {'crlb':>10s} {'ratio':>6s} {'se/crlb':>7s} {'cover':>6s}"
    )
    for n, q in e["per_parameter"].items():
        print(f"  {n:14s} {q['rmse']:10.3e} {q['crlb']:10.3e} {q['ratio']:6.3f} "
              f"{q['stated_over_bound']:7.3f} {q['coverage']:6.3f}")  # fmt: skip
    s = res["start_scale"]
    print(f"\nstart scale (seed {s['seed']}): max relative difference {s['max_rel']:.2e}")
    for label, v in s["starts"].items():
        if "error" in v:
            print(f"  {label:32s} {v['error']}")
        else:
            print(f"  {label:32s} gyr {v['gyr_rel']:.2e} acc {v['acc_rel']:.2e}")
    sp = res["speed"]
    print(f"\nspeed: {sp['samples']} samples ({sp['duration_s']:.0f} s, {sp['poses']} poses): "
          f"in-process {sp['compute_s_median']:.3f} s median (first {sp['compute_first_run_s']:.3f}"
          f" s, cpu {sp['compute_cpu_s_median']:.3f} s; document {sp['document_s_median']:.4f} s);"
          f" process {sp['process_wall_s_median']:.3f} s median of {len(sp['process_wall_s'])} "
          f"(import strapcal.cli alone {sp['import_strapcal_cli_s_median']:.3f} s); load "
          f"{max(sp['load_average_1min_before_runs']):.1f} max on {sp['cpu_count']} cores")  # fmt: skip
    pr = sp["profile"]
    print(
        f"  profile ({pr['total_s_under_profiler']:.3f} s under cProfile): "
        + ", ".join(f"{k} {v['cumtime']:.3f}" for k, v in pr["stages"].items())
    )
    for r in pr["top_by_own_time"][:10]:
        print(f"    {r['tottime']:7.4f} {r['cumtime']:7.4f} {r['ncalls']:6d} {r['function']}")
    print("\nverdicts:", json.dumps(res["verdicts"], indent=1))


def run(seeds: int, crlb_seeds: int, variants: Sequence[str] = VARIANTS) -> dict[str, Any]:
    res: dict[str, Any] = {
        "config": {
            "preset": "unsigned16",
            "sample_rate_hz": FS,
            "rest_s": REST_S,
            "poses": N_POSES,
            "pose_s": list(POSE_S),
            "move_s": MOVE_S,
            "seeds": seeds,
            "crlb_seeds": crlb_seeds,
            "targets": TARGETS,
        },
        "coverage": {},
    }
    timing: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as d:
        work = Path(d)
        for v in variants:
            t0 = time.perf_counter()
            res["coverage"][v] = coverage(range(seeds), v, work)
            timing[f"coverage_{v}"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        res["efficiency"] = efficiency(range(1000, 1000 + crlb_seeds), work)
        timing["efficiency"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        res["start_scale"] = start_scale(0, work)
        timing["start_scale"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    res["speed"] = speed()
    timing["speed"] = time.perf_counter() - t0
    res["benchmark_wall_s"] = timing
    res["verdicts"] = verdicts(res)
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="a few seeds; writes nothing")
    ap.add_argument("--seeds", type=int, default=None, help="user sessions per variant (200)")
    ap.add_argument("--crlb-seeds", type=int, default=None, help="bound sessions (200)")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    seeds = a.seeds if a.seeds is not None else (10 if a.quick else 200)
    crlb = a.crlb_seeds if a.crlb_seeds is not None else (5 if a.quick else 200)
    res = run(seeds, crlb)
    _print(res)
    out = a.out
    if out is None and not a.quick:
        out = Path(__file__).resolve().parent / "results" / "handheld_counts.json"
    if out is not None:
        out.parent.mkdir(exist_ok=True)
        out.write_text(json.dumps(res, indent=2, default=float) + "\n")


if __name__ == "__main__":
    main()
