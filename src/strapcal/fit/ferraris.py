"""Ferraris calibration: 6 static poses + 3 known-angle rotations, no rate table.

Accelerometer (vector model over the six poses, gravity ``g_i = +-g e_j`` in the box frame)::

    u_i = A g_i + b        ->   least squares over all poses:  A[:, j] = (u_j+ - u_j-) / (2 g),
                                                               b = mean of all six pose means

``A`` equals imucal's ``K_a R_a``; the bias differs: imucal takes each axis's bias from that
axis's up/down pair only, here every pose contributes (sqrt(3) smaller standard error for
balanced poses). ``T = A^-1 = Q L`` splits into a rotation ``Q`` (box to the platform frame of
Eq. 6) and the lower-triangular ``L``, which gives the Eq. (14) parameters (``S_nl`` is not
observable from six poses and is held at 0).

Gyro: bias from all static samples (earth rate ignored); for rotation ``j`` the integrated,
bias-corrected output ``sum(u - b_g) / f_s`` equals ``C (alpha e_j)`` with ``alpha`` the known
angle, so ``C = W_s / alpha`` and ``W = C^-1`` maps raw output to deg/s in the box frame;
``Q^T W`` is the same map in the platform frame, which gives the Eq. (15) parameters (all 12
observable: the rotations carry vector information).

A rotation whose integrated angle is far from the expected one (wrong sample rate, missing
turn) raises :class:`strapcal.errors.FitError` naming the angle and the sample rate that would
explain it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import polars as pl
from numpy.typing import ArrayLike, NDArray

from strapcal.errors import FitError
from strapcal.fit.ellipsoid import affine_to_acc_params
from strapcal.fit.uncertainty import (
    Misfit,
    linearised_covariance,
    residual_misfit,
    tilt_directions,
)
from strapcal.models import ACC_PARAMS, ACC_UOM, G0, GYR_PARAMS, GYR_UOM
from strapcal.schemas import COEFFICIENTS
from strapcal.segment.stats import effective_sample_sizes

__all__ = [
    "FERRARIS_POSES",
    "FERRARIS_ROTATIONS",
    "FerrarisFit",
    "affine_to_gyr_params",
    "check_rotation_angle",
    "fit_ferraris",
    "rl_decompose",
]

Array = NDArray[np.float64]
FERRARIS_POSES = ("x_p", "x_a", "y_p", "y_a", "z_p", "z_a")
FERRARIS_ROTATIONS = ("x_rot", "y_rot", "z_rot")
_RAD = math.pi / 180.0


def rl_decompose(t: ArrayLike) -> tuple[Array, Array]:
    """``t = Q L`` with ``Q`` a rotation and ``L`` lower triangular, positive diagonal."""
    tm = np.asarray(t, dtype=np.float64)
    j = np.eye(3)[::-1]
    q, u = np.linalg.qr(j @ tm @ j)
    sgn = np.sign(np.diag(u))
    sgn[sgn == 0] = 1.0
    q, u = q * sgn[None, :], u * sgn[:, None]
    return np.asarray(j @ q @ j), np.asarray(j @ u @ j)


def affine_to_gyr_params(
    *, w: ArrayLike, center: ArrayLike, offset: ArrayLike, scale: ArrayLike
) -> Array:
    """Eq. (15) parameters of the affine gyro map ``w^p = W (x - center)``.

    ``offset``/``scale`` are the per-axis conversion ``w_o = (x - offset)/scale`` (Eq. 17).
    """
    wm = np.asarray(w, dtype=np.float64)
    s = np.asarray(scale, dtype=np.float64)
    md = wm @ np.diag(s)  # = M_g diag(1/(1+dS))   Eq. (15)
    dd = np.diag(md).copy()
    m = md / dd[None, :]
    q = np.zeros(12)
    q[0:6] = [m[1, 0], -m[0, 1], m[0, 2], m[2, 0], m[2, 1], -m[1, 2]]  # Eq. (7)
    q[6:9] = (np.asarray(offset, dtype=np.float64) - np.asarray(center, dtype=np.float64)) / s
    q[9:12] = 1.0 / dd - 1.0
    return q


def check_rotation_angle(
    *, label: str, integrated_deg: float, expected_deg: float, sample_rate_hz: float, tol: float
) -> None:
    """Raise :class:`FitError` when a rotation integrates far from its expected angle."""
    ratio = integrated_deg / expected_deg
    if abs(ratio - 1.0) > tol:
        hint = ""
        if ratio > 0:
            implied = sample_rate_hz * ratio
            # a factor-of-two mix-up (decimation, a dropped divider) is the common cause
            cands = [sample_rate_hz * 2.0**k for k in range(-4, 5) if k != 0]
            best = min(cands, key=lambda c: abs(c / implied - 1.0))
            rate = best if abs(best / implied - 1.0) < 0.1 else implied
            hint = f": is the sample rate {rate:.4g} Hz rather than {sample_rate_hz:.4g} Hz?"
        else:
            hint = ": the rotation went the other way; check the expected angle's sign"
        raise FitError(
            f"rotation {label}: integrated {integrated_deg:.1f} deg, expected "
            f"{expected_deg:.0f} ({(ratio - 1) * 100:+.0f} %){hint}"
        )


@dataclass(frozen=True)
class FerrarisFit:
    """Ferraris result (inputs in the units given; parameters relative to their conversion)."""

    acc_params: Array
    acc_se: Array
    acc_observable: NDArray[np.bool_]
    gyr_params: Array
    gyr_se: Array
    acc_box: Array  # A (= imucal K_a R_a), input units per m/s^2
    acc_bias: Array  # b, input units
    gyr_box: Array  # C (= imucal K_g R_g), input units per deg/s
    gyr_bias: Array  # b_g, input units
    g_sensitivity: Array  # K_ga, input units per m/s^2 (zero unless requested)
    rotation: Array  # Q: box frame from platform frame
    angles_deg: dict[str, float]
    acc_offset: Array
    acc_scale: Array
    gyr_offset: Array
    gyr_scale: Array
    #: covariance of the 24 parameters (acc then gyr; noise + model error, misfit-inflated)
    cov: Array
    se_noise: Array  # (24,) noise only, before the misfit rule
    se_model: Array  # (24,) the declared tolerances alone
    acc_misfit: Misfit
    gyr_misfit: Misfit
    pose_tol_deg: float
    turn_tol_deg: float

    def to_coefficients(
        self, *, unit: str, session: str, temp_c: float | None = None
    ) -> pl.DataFrame:
        """Long-format rows, method ``ferraris`` (null where unobservable or unknown)."""
        rows: dict[str, list[Any]] = {c: [] for c in COEFFICIENTS}
        spec = (
            ("acc", ACC_PARAMS, ACC_UOM, self.acc_params, self.acc_se, self.acc_observable),
            ("gyr", GYR_PARAMS, GYR_UOM, self.gyr_params, self.gyr_se, np.ones(12, dtype=bool)),
        )
        for sensor, names, uom, val, se, obs in spec:
            for j, n in enumerate(names):
                ok = bool(obs[j])
                rows["unit"].append(unit)
                rows["session"].append(session)
                rows["sensor"].append(sensor)
                rows["method"].append("ferraris")
                rows["parameter"].append(n)
                rows["value"].append(float(val[j]) if ok else None)
                rows["se"].append(float(se[j]) if ok and math.isfinite(se[j]) else None)
                rows["uom"].append(uom[n])
                rows["observable"].append(ok)
                rows["temp_c"].append(temp_c)
        return pl.DataFrame(rows, schema=COEFFICIENTS)


def fit_ferraris(
    *,
    acc: ArrayLike,
    gyr: ArrayLike,
    sections: Mapping[str, tuple[int, int]],
    sample_rate_hz: float,
    g_local: float = G0,
    expected_angle_deg: float = -360.0,
    angle_tol: float = 0.1,
    g_sensitivity: bool = False,
    acc_offset: ArrayLike = (0.0, 0.0, 0.0),
    acc_scale: ArrayLike = (G0, G0, G0),
    gyr_offset: ArrayLike = (0.0, 0.0, 0.0),
    gyr_scale: ArrayLike = (1.0, 1.0, 1.0),
    pose_tol_deg: float = 0.0,
    turn_tol_deg: float = 0.0,
) -> FerrarisFit:
    """Ferraris calibration from one recording (see the module docstring).

    Parameters
    ----------
    acc, gyr
        Samples (n, 3) in the session's (raw or nominal) units.
    sections
        ``{label: (start, end)}`` sample ranges (end exclusive) for ``x_p, x_a, y_p, y_a, z_p,
        z_a, x_rot, y_rot, z_rot`` (``_p``: that axis up, reading +1 g).
    sample_rate_hz
        Sample rate used to integrate the rotations.
    expected_angle_deg
        The angle of each rotation (imucal's convention: -360, one clockwise turn).
    g_sensitivity
        Also estimate the gyro's sensitivity to acceleration from the up/down pairs (imucal's
        ``K_ga``); off by default (Eq. 15 has no such term).
    acc_offset, acc_scale, gyr_offset, gyr_scale
        The nominal per-axis conversion the Eq. (14)/(15) parameters are expressed against
        (defaults: data already in m/s^2 and deg/s).
    pose_tol_deg, turn_tol_deg
        Declared accuracy of the assumed geometry (:class:`strapcal.protocols.model.Tolerances`):
        rms total angle of each pose's (and each turn axis') orientation error, and the standard
        deviation of each turn's angle, deg. They enter the covariance as model error; the
        misfit rule then judges the residuals against noise + model error (``acc_misfit``,
        ``gyr_misfit``; see :func:`_uncertainty`).
    """
    a = np.asarray(acc, dtype=np.float64)
    w = np.asarray(gyr, dtype=np.float64)
    if a.shape != w.shape or a.ndim != 2 or a.shape[1] != 3:
        raise FitError(f"ferraris: acc and gyr must both be (n, 3), got {a.shape}, {w.shape}")
    if sample_rate_hz <= 0:
        raise FitError(f"ferraris: sample_rate_hz must be positive, got {sample_rate_hz}")
    missing = [k for k in FERRARIS_POSES + FERRARIS_ROTATIONS if k not in sections]
    if missing:
        raise FitError(f"ferraris: section {missing[0]!r} missing (need x_p .. z_rot)")

    def rng(label: str) -> slice:
        s, e = sections[label]
        if not 0 <= s < e <= a.shape[0]:
            raise FitError(
                f"ferraris: section {label} = [{s}, {e}) outside the {a.shape[0]} samples"
            )
        return slice(int(s), int(e))

    pose_a = {k: a[rng(k)].mean(axis=0) for k in FERRARIS_POSES}
    pose_g = {k: w[rng(k)].mean(axis=0) for k in FERRARIS_POSES}

    up = np.column_stack([pose_a[f"{ax}_p"] for ax in "xyz"])
    down = np.column_stack([pose_a[f"{ax}_a"] for ax in "xyz"])
    acc_box = (up - down) / (2.0 * g_local)  # A = K_a R_a, columns per axis
    b = np.mean(np.vstack(list(pose_a.values())), axis=0)  # all six poses
    t_box = np.linalg.inv(acc_box)  # F^box = T (u - b)
    q_rot, low = rl_decompose(t_box)  # T = Q L; platform frame = Q^T box frame
    acc_p = affine_to_acc_params(t=low, center=b, offset=acc_offset, scale=acc_scale)
    acc_obs = np.ones(12, dtype=bool)
    acc_obs[9:12] = False  # S_nl: six poses cannot separate it (held at 0)

    static = np.vstack([w[rng(k)] for k in FERRARIS_POSES])
    b_g = static.mean(axis=0)
    k_ga = np.zeros((3, 3))
    if g_sensitivity:
        gu = np.column_stack([pose_g[f"{ax}_p"] for ax in "xyz"])
        gd = np.column_stack([pose_g[f"{ax}_a"] for ax in "xyz"])
        k_ga = (gu - gd) / (2.0 * g_local)
    w_s = np.zeros((3, 3))
    angles: dict[str, float] = {}
    for j, label in enumerate(FERRARIS_ROTATIONS):
        sl = rng(label)
        a_cal = (a[sl] - b) @ t_box.T
        corr = w[sl] - b_g - a_cal @ k_ga.T
        w_s[:, j] = corr.sum(axis=0) / sample_rate_hz  # integrated rotation, input units * s
        ang = float(np.sign(w_s[j, j]) * np.linalg.norm(w_s[:, j]) / np.asarray(gyr_scale)[j])
        angles[label] = ang
        check_rotation_angle(
            label=label,
            integrated_deg=ang,
            expected_deg=expected_angle_deg,
            sample_rate_hz=sample_rate_hz,
            tol=angle_tol,
        )
    gyr_box = w_s / expected_angle_deg  # C = K_g R_g
    w_plat = q_rot.T @ np.linalg.inv(gyr_box)  # platform frame
    gyr_p = affine_to_gyr_params(w=w_plat, center=b_g, offset=gyr_offset, scale=gyr_scale)
    unc = _uncertainty(
        a=a,
        w=w,
        rng=rng,
        pose_a=pose_a,
        pose_g=pose_g,
        b_g=b_g,
        sample_rate_hz=sample_rate_hz,
        g_local=g_local,
        expected_angle_deg=expected_angle_deg,
        pose_tol_deg=pose_tol_deg,
        turn_tol_deg=turn_tol_deg,
        conv=(acc_offset, acc_scale, gyr_offset, gyr_scale),
    )
    se_all = np.sqrt(np.diag(unc.cov))
    acc_se = np.where(acc_obs, se_all[:12], np.nan)
    gyr_se = se_all[12:]
    return FerrarisFit(
        acc_params=acc_p,
        acc_se=acc_se,
        acc_observable=acc_obs,
        gyr_params=gyr_p,
        gyr_se=gyr_se,
        acc_box=acc_box,
        acc_bias=b,
        gyr_box=gyr_box,
        gyr_bias=b_g,
        g_sensitivity=k_ga,
        rotation=q_rot,
        angles_deg=angles,
        acc_offset=np.asarray(acc_offset, dtype=np.float64),
        acc_scale=np.asarray(acc_scale, dtype=np.float64),
        gyr_offset=np.asarray(gyr_offset, dtype=np.float64),
        gyr_scale=np.asarray(gyr_scale, dtype=np.float64),
        cov=unc.cov,
        se_noise=np.sqrt(np.diag(unc.cov_noise)),
        se_model=np.sqrt(np.diag(unc.cov_model)),
        acc_misfit=unc.acc_misfit,
        gyr_misfit=unc.gyr_misfit,
        pose_tol_deg=float(pose_tol_deg),
        turn_tol_deg=float(turn_tol_deg),
    )


#: Gravity direction of each Ferraris pose in the box frame (``_p``: that axis up).
POSE_DIRECTIONS = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64
)


@dataclass(frozen=True)
class _Uncertainty:
    cov: Array  # (24, 24): acc then gyr parameters; noise + model error, misfit-inflated
    cov_noise: Array
    cov_model: Array
    acc_misfit: Misfit
    gyr_misfit: Misfit


def _uncertainty(
    *,
    a: Array,
    w: Array,
    rng: Any,
    pose_a: dict[str, Array],
    pose_g: dict[str, Array],
    b_g: Array,
    sample_rate_hz: float,
    g_local: float,
    expected_angle_deg: float,
    pose_tol_deg: float,
    turn_tol_deg: float,
    conv: tuple[ArrayLike, ArrayLike, ArrayLike, ArrayLike],
) -> _Uncertainty:
    """Covariance of the 24 Ferraris parameters: noise, model error and the misfit rule.

    The closed form is written for an assumed geometry ``delta`` (21 numbers: two tilts of each
    pose's gravity direction, two tilts of each turn's axis, rad, and each turn's angle error,
    deg); at ``delta = 0`` it is the estimate itself (the balanced six-pose least squares is
    ``A[:, j] = (u_j+ - u_j-) / 2g``, ``b`` the mean). Noise: white-or-correlated sample noise
    through the pose means (``std / sqrt(n_eff)``), the raw turn sums and the gyro bias. Model
    error: the declared tolerances through ``d estimate / d delta``
    (:func:`strapcal.fit.uncertainty.linearised_covariance`). Misfit: the accelerometer's
    norm residual over the six poses and the gyro's rest level per pose against the common bias,
    each whitened by its own noise + model-error budget (:func:`residual_misfit`); an
    accelerometer misfit inflates everything that comes from the poses, a gyro one the bias term.
    """
    acc_offset, acc_scale, gyr_offset, gyr_scale = conv
    n_rot = np.array([rng(k).stop - rng(k).start for k in FERRARIS_ROTATIONS], dtype=np.float64)
    sums = np.column_stack([w[rng(k)].sum(axis=0) for k in FERRARIS_ROTATIONS]) / sample_rate_hz
    n_pose = np.array([rng(k).stop - rng(k).start for k in FERRARIS_POSES], dtype=np.float64)
    neff_a = np.array([effective_sample_sizes(a[rng(k)]) for k in FERRARIS_POSES])
    neff_g = np.array([effective_sample_sizes(w[rng(k)]) for k in FERRARIS_POSES])
    var_pa = np.array([a[rng(k)].var(axis=0, ddof=1) for k in FERRARIS_POSES]) / neff_a
    sd_pg = np.array([w[rng(k)].std(axis=0, ddof=1) for k in FERRARIS_POSES])
    var_pg = sd_pg**2 / neff_g
    # a turn's raw sum: the rest noise over its samples, with the poses' correlation time
    tau_g = np.mean(n_pose[:, None] / neff_g, axis=0)
    var_sum = np.outer(np.mean(sd_pg**2, axis=0) * tau_g, n_rot) / sample_rate_hz**2
    # b_g is the mean of all static samples: the pose means weighted by their lengths
    wts = np.repeat(n_pose[:, None], 3, axis=1)
    var_bg = np.sum(wts**2 * var_pg, axis=0) / np.sum(wts, axis=0) ** 2

    def estimate(xv: Array, delta: Array) -> Array:
        pa = xv[:18].reshape(6, 3)
        dirs = tilt_directions(POSE_DIRECTIONS, delta[:12].reshape(6, 2))
        design = np.column_stack([g_local * dirs, np.ones(6)])
        coef = np.linalg.lstsq(design, pa, rcond=None)[0]  # rows: A^T (3), b (1)
        qq, ll = rl_decompose(np.linalg.inv(coef[:3].T))
        pa_ = affine_to_acc_params(t=ll, center=coef[3], offset=acc_offset, scale=acc_scale)
        ws = xv[18:27].reshape(3, 3) - np.outer(xv[27:30], n_rot) / sample_rate_hz
        axes = tilt_directions(np.eye(3), delta[12:18].reshape(3, 2))
        turns = axes.T * (expected_angle_deg + delta[18:21])[None, :]  # columns alpha_j n_j
        wp = qq.T @ np.linalg.inv(ws @ np.linalg.inv(turns))
        pg_ = affine_to_gyr_params(w=wp, center=xv[27:30], offset=gyr_offset, scale=gyr_scale)
        return np.concatenate([pa_, pg_])

    def norm_residual(xv: Array, delta: Array) -> Array:
        pa = xv[:18].reshape(6, 3)
        dirs = tilt_directions(POSE_DIRECTIONS, delta[:12].reshape(6, 2))
        design = np.column_stack([g_local * dirs, np.ones(6)])
        coef = np.linalg.lstsq(design, pa, rcond=None)[0]
        f = (pa - coef[3]) @ np.linalg.inv(coef[:3].T).T  # calibrated specific force
        return np.asarray(np.linalg.norm(f, axis=1) - g_local)

    x0 = np.concatenate([np.concatenate([pose_a[k] for k in FERRARIS_POSES]), sums.ravel(), b_g])
    var_x = np.concatenate([var_pa.ravel(), var_sum.ravel(), var_bg])
    h_x = 1e-6 * np.maximum(np.abs(x0), 1.0)
    d0 = np.zeros(21)
    tilt_var = (pose_tol_deg * _RAD) ** 2 / 3.0  # rms total angle over three rotation axes
    var_d = np.concatenate([np.full(18, tilt_var), np.full(3, float(turn_tol_deg) ** 2)])
    h_d = np.concatenate([np.full(18, 1e-5), np.full(3, 1e-4)])
    j_x, _ = linearised_covariance(lambda v: estimate(v, d0), x0, var_x, step=h_x)
    j_d, cov_model = linearised_covariance(lambda v: estimate(x0, v), d0, var_d, step=h_d)
    # accelerometer misfit: the norm residual against its noise + model-error budget
    _, rc_x = linearised_covariance(lambda v: norm_residual(v, d0), x0, var_x, step=h_x)
    _, rc_d = linearised_covariance(lambda v: norm_residual(x0, v), d0, var_d, step=h_d)
    # the six norm residuals of three up/down pairs carry three independent numbers to first
    # order (one per pair: the estimate absorbs the rest); the other three directions are second
    # order in the pose errors, below what the linearised budget can speak for
    acc_mis = residual_misfit(
        norm_residual(x0, d0),
        rc_x + rc_d,
        dof=3,
        name="acc norm residual over the six poses, m/s^2",
    )
    # gyro misfit: the rest level of each pose against the common bias (the 3x3 map from three
    # turns has no residual: zero degrees of freedom, only the declared turn tolerance applies)
    pg = np.concatenate([pose_g[k] for k in FERRARIS_POSES])

    def rest_residual(v: Array) -> Array:
        m = v.reshape(6, 3)
        return np.asarray(m - np.sum(wts * m, axis=0) / np.sum(wts, axis=0)).ravel()

    _, rc_g = linearised_covariance(
        rest_residual, pg, var_pg.ravel(), step=1e-6 * np.maximum(np.abs(pg), 1.0)
    )
    gyr_mis = residual_misfit(
        rest_residual(pg),
        rc_g,
        dof=15,
        name="gyro rest level per pose against the common bias, deg/s",
    )
    # noise covariance with each source scaled by the misfit of the residual that sees it
    k_pose = np.full(18, acc_mis.factor)
    k_x = np.concatenate([k_pose, np.ones(9), np.full(3, gyr_mis.factor)])
    cov_noise = (j_x * var_x[None, :]) @ j_x.T
    cov_scaled = (j_x * (var_x * k_x)[None, :]) @ j_x.T
    k_d = np.concatenate([np.full(12, acc_mis.factor), np.ones(9)])
    cov_model_scaled = (j_d * (var_d * k_d)[None, :]) @ j_d.T
    return _Uncertainty(
        cov=cov_scaled + cov_model_scaled,
        cov_noise=cov_noise,
        cov_model=cov_model,
        acc_misfit=acc_mis,
        gyr_misfit=gyr_mis,
    )


def ferraris_sections(
    segments: Any, protocol: Any
) -> tuple[dict[str, tuple[int, int]], float, list[str]]:
    """The Ferraris sections of a session's accepted segments (in time order).

    Each accepted segment matched to a protocol step labelled with a Ferraris pose or rotation
    (``x_p`` ... ``z_rot``) gives that section's sample range (first match wins); the commanded
    rotation angle comes from the rotation steps (default -360 deg). Returns
    ``(sections, angle_deg, missing labels)``.
    """
    sections: dict[str, tuple[int, int]] = {}
    angle = -360.0
    for s in segments.iter_rows(named=True):
        if s["step"] is None or not 0 <= s["step"] < len(protocol.steps):
            continue
        label = protocol.steps[s["step"]].label
        if label in FERRARIS_POSES + FERRARIS_ROTATIONS and label not in sections:
            sections[label] = (int(s["i_start"]), int(s["i_end"]))
            if label.endswith("_rot") and s["cmd_angle_deg"] is not None:
                angle = float(s["cmd_angle_deg"])
    missing = [k for k in FERRARIS_POSES + FERRARIS_ROTATIONS if k not in sections]
    return sections, angle, missing
