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
from strapcal.models import ACC_PARAMS, ACC_UOM, G0, GYR_PARAMS, GYR_UOM
from strapcal.schemas import COEFFICIENTS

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
    pose_sd = np.array(
        [a[rng(k)].std(axis=0, ddof=1) / math.sqrt(a[rng(k)].shape[0]) for k in FERRARIS_POSES]
    )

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
    # standard errors: first-order propagation of white sample noise through the closed forms
    # (pose means, raw rotation sums, gyro bias); band-limited noise makes them optimistic
    lens = {k: sections[k][1] - sections[k][0] for k in FERRARIS_POSES + FERRARIS_ROTATIONS}
    sums = np.column_stack([w[rng(k)].sum(axis=0) for k in FERRARIS_ROTATIONS]) / sample_rate_hz
    n_rot = np.array([lens[k] for k in FERRARIS_ROTATIONS], dtype=np.float64)
    x0 = np.concatenate(
        [np.concatenate([pose_a[k] for k in FERRARIS_POSES]), sums.reshape(-1), b_g]
    )

    def closed_form(xv: Array) -> Array:
        pa = xv[:18].reshape(6, 3)
        a_box = (pa[0::2].T - pa[1::2].T) / (2.0 * g_local)
        qq, ll = rl_decompose(np.linalg.inv(a_box))
        pa_ = affine_to_acc_params(t=ll, center=pa.mean(axis=0), offset=acc_offset, scale=acc_scale)
        ws = xv[18:27].reshape(3, 3) - np.outer(xv[27:30], n_rot) / sample_rate_hz
        wp = qq.T @ np.linalg.inv(ws / expected_angle_deg)
        pg_ = affine_to_gyr_params(w=wp, center=xv[27:30], offset=gyr_offset, scale=gyr_scale)
        return np.concatenate([pa_, pg_])

    sd_w = static.std(axis=0, ddof=1)
    var_x = np.concatenate(
        [
            np.concatenate([pose_sd[i] ** 2 for i in range(6)]),
            (np.outer(sd_w**2, n_rot) / sample_rate_hz**2).reshape(-1),
            sd_w**2 / static.shape[0],
        ]
    )
    base = closed_form(x0)
    jac = np.zeros((24, x0.size))
    for j in range(x0.size):
        h = 1e-6 * max(abs(x0[j]), 1.0)
        e = np.zeros(x0.size)
        e[j] = h
        jac[:, j] = (closed_form(x0 + e) - base) / h
    se_all = np.sqrt((jac**2) @ var_x)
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
