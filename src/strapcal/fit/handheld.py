"""Hand-held calibration without a rate table (after Tedaldi, Pretto, Menegatti, ICRA 2014).

1. Accelerometer start: the norm fit of Eq. (14) on the N static poses
   (:func:`strapcal.fit.triad.fit_acc_triad`, method ``triad_lm``).
2. Gyro bias start: ``b_g = -mean(w_o)`` over all static samples (Eq. 15 reads zero at rest; the
   earth rate, 0.004 deg/s, is below the noise of these sensors and ignored).
3. Gyro misalignment and scale: with ``T = M_g diag(1/(1+dS_g))`` (9 unknowns, Eq. 15) the
   calibrated rate ``w^p = T (w_o + b_g)`` is integrated over each motion between consecutive
   static poses, ``R_k = prod_i exp([w^p_i dt_i]x)`` (body-frame increments), and the gravity
   direction of pose ``k`` rotated into pose ``k+1`` is compared with the one the calibrated
   accelerometer sees there::

       r_k = u_{k+1} - R_k^T u_k,        u_k = F^p_k / |F^p_k|

   The products are evaluated for all motions at once with a log-step (Hillis-Steele) suffix scan
   of quaternions in numpy, which also gives every partial product ``C_i = prod_{j>i} exp(.)``
   needed by the semi-analytic Jacobian::

       dphi_k = sum_i dt_i C_i^T dT w_i,        dr_k = -[R_k^T u_k]x dphi_k

   The residuals are taken in the tangent plane of ``u_{k+1}`` (2 rows per motion; the radial
   part is second order).
   Start: ``T = s I`` with the scalar scale ``s`` found from the data, so that ``w_o`` may be in
   any linear unit -- deg/s of a nominal conversion that is off by any factor, rad/s, or raw
   counts minus a rest offset (:func:`_scale_start`): each motion's gravity turn
   ``angle(u_k, u_{k+1})`` is a lower bound of its rotation angle, and the integrated magnitude
   of its rates gives an upper bound in the rates' unit, so their ratio bounds ``s`` from below;
   the direction residual of ``T = s I`` is then minimised over a log grid of ``s`` above that
   bound. Gauss-Newton from ``T = I`` alone fails once the unit is off by a factor of about 1.3
   to 2 (it did on a real recording converted with 0.75 and 1.7 times the true scale); from the
   search it reaches the same optimum from any unit.
4. Joint refinement: Gauss-Newton (Levenberg-damped) over all the unknowns at once -- the free
   accelerometer parameters, ``T`` and ``b_g`` -- on all the residuals: the pose norms
   ``|F^p_k| - g``, the static gyro mean ``b_g + mean(w_o)`` and the directions ``r_k``, weighted
   by their full first-order covariance: the noise of the pose means (sample variances; a mean
   enters its norm and the directions of both motions that share the pose), of the static gyro
   mean, and of each motion's gyro samples integrated through ``dr_k/dw_i = -[v]x C_i^T T dt_i``.
   The directions also carry information on the accelerometer and, through the integrated bias,
   on ``b_g``: estimating the three steps separately loses it (RMSE about 1.2 times the
   Cramer-Rao bound on ``b_g`` and on several accelerometer parameters in the benchmark), the
   joint fit attains the bound. Its covariance (scaled up by the reduced chi-square when the
   misfit rule of :mod:`strapcal.fit.uncertainty` applies) is the stated uncertainty of both
   triads. The gyro misalignment is expressed in the platform frame of the accelerometer
   (Eq. 6), so all 6 angles of Eq. (7) are observable from the vector information of gravity,
   given rotations about enough different axes.

Motions that contain saturated gyro samples are dropped and reported. Observability of ``T`` is
the rank and conditioning of the whitened direction Jacobian; undetermined parameters are null.

Failure is loud: a gyro that the recording cannot determine (too few unsaturated motions, motions
that turn gravity too little to fix the scale), a joint fit that does not converge, and one whose
residuals are far outside the noise model (:data:`MISFIT_RMS_RATIO`) raise
:class:`~strapcal.errors.FitError` with the reason. Only a gyro the recording cannot determine
may instead, with ``require_gyro=False``, leave the accelerometer norm fit with every gyro
parameter null and the reason in :attr:`HandheldFit.gyr_reason` (see :func:`fit_handheld`); a
fit that failed never does.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import polars as pl
from numpy.typing import ArrayLike, NDArray

from strapcal.errors import ConfigError, FitError
from strapcal.fit import residuals as res
from strapcal.fit.ferraris import affine_to_gyr_params
from strapcal.fit.triad import TriadFit, fit_acc_triad
from strapcal.fit.uncertainty import chi2_scale, norm_sigma
from strapcal.models import GYR_PARAMS, GYR_UOM, acc_forward, acc_matrix
from strapcal.schemas import COEFFICIENTS

__all__ = [
    "HandheldFit",
    "fit_handheld",
    "integrate_motions",
    "quat_mul",
]

Array = NDArray[np.float64]
_D2R = math.pi / 180.0


def quat_mul(p: Array, q: Array) -> Array:
    """Hamilton product of quaternion arrays ``(..., 4)`` (``w, x, y, z``)."""
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def _quat_exp(phi: Array) -> Array:
    """Quaternion of the rotation vector ``phi`` (..., 3) [rad]."""
    ang = np.linalg.norm(phi, axis=-1)
    half = 0.5 * ang
    # sin(a/2)/a with its series near zero
    k = np.where(ang > 1e-8, np.sin(half) / np.where(ang > 1e-8, ang, 1.0), 0.5 - ang**2 / 48.0)
    return np.concatenate([np.cos(half)[..., None], phi * k[..., None]], axis=-1)


def _quat_to_mat(q: Array) -> Array:
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def integrate_motions(rates_rad: Array, dt: Array) -> tuple[Array, Array]:
    """Rotation of each motion and the suffix products, for padded motions.

    Parameters
    ----------
    rates_rad : (K, L, 3)
        Body rates [rad/s], zero-padded after each motion's end.
    dt : (K, L)
        Sample intervals [s], zero in the padding.

    Returns
    -------
    total : (K, 3, 3)
        ``R_k = prod_i exp([w_i dt_i]x)`` (first sample on the left).
    suffix : (K, L, 4)
        Quaternions of ``C_i = prod_{j > i} exp([w_j dt_j]x)`` (identity after the end).
    """
    q = _quat_exp(rates_rad * dt[..., None])
    s = q.copy()
    off = 1
    length = q.shape[1]
    while off < length:  # Hillis-Steele inclusive suffix scan: log2(L) vectorised steps
        s[:, :-off] = quat_mul(s[:, :-off], s[:, off:])
        off *= 2
    total = _quat_to_mat(s[:, 0])
    ident = np.zeros((q.shape[0], 1, 4))
    ident[..., 0] = 1.0
    suffix = np.concatenate([s[:, 1:], ident], axis=1)
    return total, suffix


def _correlation_times(fa: Array, wg: Array, iv: NDArray[np.int64]) -> tuple[Array, Array]:
    """Integrated autocorrelation times (per axis, at least 1) of the accelerometer and gyro
    noise in the static poses: each pose's samples about its own mean, joined into one series
    (:func:`strapcal.segment.stats.effective_sample_sizes`, the estimator of the segment
    table's ``n_eff``)."""
    from strapcal.segment.stats import effective_sample_sizes

    parts_a = [fa[a:b] - fa[a:b].mean(axis=0) for a, b in iv]
    parts_g = [wg[a:b] - wg[a:b].mean(axis=0) for a, b in iv]
    out = []
    for parts in (parts_a, parts_g):
        x = np.vstack(parts)
        n_eff = effective_sample_sizes(x)
        out.append(np.maximum(x.shape[0] / n_eff, 1.0))
    return out[0], out[1]


def _lower_inv(low: Array) -> Array:
    """Inverse of a lower-triangular matrix by forward substitution.

    Small dense products here are kept out of BLAS/LAPACK on purpose: with its default thread pool
    in a busy process, OpenBLAS spends tens of ms per ~100 x 100 call waiting for its threads
    (measured: ``np.linalg.inv`` of the 112 x 112 factor 74 ms instead of 0.3 ms at load 5 on 2
    cores, the whole fit 0.47 s instead of 0.10 s).
    """
    n = low.shape[0]
    inv = np.zeros_like(low)
    for i in range(n):  # rows of the factor (residuals), not samples
        inv[i, :i] = -np.einsum("j,jk->k", low[i, :i], inv[:i, :i]) / low[i, i]
        inv[i, i] = 1.0 / low[i, i]
    return inv


def _mat(a: Array, b: Array) -> Array:
    """``a @ b`` without BLAS (see :func:`_lower_inv`)."""
    return np.asarray(np.einsum("ij,j...->i...", a, b), dtype=np.float64)


def _skew(v: Array) -> Array:
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )


def _joint_acc(
    acc: TriadFit,
    m: dict[str, Array],
    ia: list[int],
    cov: Array,
    means: Array,
    sig_n: Array,
    g_local: float,
) -> TriadFit:
    """The norm fit ``acc`` updated to the joint solution: values, covariance and norm residuals
    (its observability analysis and start are the norm fit's)."""
    vec = m["vec"]
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    params = dict(acc.params)
    ses = dict(acc.se)
    for j, i in enumerate(ia):
        params[acc.names[i]] = float(vec[i])
        ses[acc.names[i]] = float(se[j])
    r_after = res.acc_norm_residual(vec, means, g_local)
    chi2_r, _, _ = chi2_scale(r_after / sig_n, len(ia))
    return replace(
        acc,
        params=params,
        se=ses,
        cov=cov,
        vector=vec,
        residuals_after=np.asarray(r_after, dtype=np.float64),
        residual_rms_after=float(np.sqrt(np.mean(r_after**2))),
        chi2_reduced=chi2_r,
        notes=(
            *acc.notes,
            "estimated jointly with the gyro: the norms and the gravity directions of the "
            "motions between poses",
        ),
    )


#: A motion enters the scale search when it turns the gravity direction by at least this [deg].
SCALE_TURN_DEG = 10.0
#: The gyro scale is determinable when at least this many motions turn gravity by
#: :data:`SCALE_TURN_DEG` or more, and by :data:`MIN_TOTAL_TURN_DEG` in total.
MIN_SCALE_MOTIONS = 3
MIN_TOTAL_TURN_DEG = 90.0
#: Fewest usable (unsaturated) motions between poses for the gyro fit.
MIN_MOTIONS = 5
#: Misfit bound: the fit fails when the RMS of its whitened residuals exceeds this many times the
#: noise model's (reduced chi-square above its square). See :func:`fit_handheld`.
MISFIT_RMS_RATIO = 100.0
#: Relative step of the scale search grid (in log scale) and its span around the lower bound.
_GRID_STEP = 0.08
_SPAN_BELOW, _SPAN_ABOVE = 1.5, 8.0
_SEARCH_BLOCKS = 32  # rotation increments per motion in the search (block sums of the rates)


def _scale_start(rates: Array, dt: Array, u0: Array, u1: Array) -> tuple[float, str | None]:
    """Scalar gyro scale ``s`` (deg/s per unit of the rates) to start the joint fit at ``T = s I``.

    Each motion turns the gravity direction by ``theta_k = angle(u_k, u_{k+1})``, a lower bound of
    its rotation angle, while the integrated magnitude of its bias-corrected rates,
    ``A_k = sum_i |w_i| dt_i``, bounds the same angle from above in the rates' own unit: so
    ``s >= theta_k / A_k`` for every motion. The second largest ratio over the motions that turn
    gravity by :data:`SCALE_TURN_DEG` or more (one bad motion cannot lift it) is the lower bound
    ``s_lo``; the direction residual of ``T = s I``, ``sum_k |u_{k+1} - R_k(s)^T u_k|^2`` (bounded:
    at most 4 per motion, so a wrapped or wild motion cannot dominate it), is then evaluated on a
    log grid (steps of 8 %) from ``s_lo / 1.5`` (per-axis scales differ) to ``8 s_lo`` (the
    paths of the best motions may be up to 8 times their gravity turns), and its minimum refined
    by a parabola in ``log s``. The grid integrates block sums of the rates
    (:data:`_SEARCH_BLOCKS` per motion), close enough for a start; the joint Gauss-Newton takes
    over from there. The search costs about 5 ms for 37 motions.

    Returns ``(s, None)``, or ``(nan, reason)`` when the motions cannot fix the scale.
    """
    theta = np.degrees(np.arccos(np.clip(np.einsum("ki,ki->k", u0, u1), -1.0, 1.0)))
    path = np.sum(np.linalg.norm(rates, axis=2) * dt, axis=1)
    big = (theta >= SCALE_TURN_DEG) & (path > 0)
    total = float(theta.sum())
    if int(big.sum()) < MIN_SCALE_MOTIONS or float(theta[big].sum()) < MIN_TOTAL_TURN_DEG:
        return math.nan, (
            f"the motions between poses turn gravity by only {total:.0f} deg in total "
            f"({int(big.sum())} of {theta.size} by {SCALE_TURN_DEG:.0f} deg or more); turn the "
            f"unit through at least {MIN_TOTAL_TURN_DEG:.0f} deg in total, at least "
            f"{MIN_SCALE_MOTIONS} times by {SCALE_TURN_DEG:.0f} deg or more, between poses in "
            "varied orientations"
        )
    ratio = np.sort(theta[big] / path[big])
    s_lo = float(ratio[-2])
    lo, hi = math.log(s_lo / _SPAN_BELOW), math.log(s_lo * _SPAN_ABOVE)
    grid = np.exp(np.linspace(lo, hi, int(math.ceil((hi - lo) / _GRID_STEP)) + 1))
    # block sums of w dt: the rotation vectors at scale s are s * pi/180 * blocks
    kk, big_l = dt.shape
    m = max(1, -(-big_l // _SEARCH_BLOCKS))
    pad = -big_l % m
    wdt = np.pad(rates * dt[..., None], ((0, 0), (0, pad), (0, 0)))
    blocks = wdt.reshape(kk, -1, m, 3).sum(axis=2)
    q = _quat_exp(grid[:, None, None, None] * _D2R * blocks[None])  # (grid, K, B, 4)
    while q.shape[2] > 1:  # product of each motion's increments, first on the left, pairwise
        if q.shape[2] % 2:
            q = np.concatenate([q, np.broadcast_to([1.0, 0.0, 0.0, 0.0], (*q.shape[:2], 1, 4))], 2)
        q = quat_mul(q[:, :, 0::2], q[:, :, 1::2])
    v = np.einsum("skji,kj->ski", _quat_to_mat(q[:, :, 0]), u0)
    cost = np.sum((u1[None] - v) ** 2, axis=(1, 2))
    j = int(np.argmin(cost))
    x = np.log(grid)
    if 0 < j < grid.size - 1:
        c0, c1, c2 = cost[j - 1 : j + 2]
        den = c0 - 2.0 * c1 + c2
        if den > 0:
            return float(np.exp(x[j] + 0.5 * (x[j + 1] - x[j]) * (c0 - c2) / den)), None
    return float(grid[j]), None


@dataclass(frozen=True)
class HandheldFit:
    """Hand-held calibration result.

    ``acc`` is the accelerometer triad fit (the norm fit's observability analysis, with the values
    and covariance of the joint fit); the gyro parameters follow
    :data:`strapcal.models.GYR_PARAMS` with ``None`` where unobservable and describe
    ``w^p = M_g diag(1/(1+dS)) (w_o / w_unit_per_dps + b)`` [deg/s] (Eq. 15). ``gyr_unit`` is the
    unit of ``b``: ``"deg/s"`` when the fit was given ``w_unit_per_dps``; ``"w_o"`` (the unit of
    the ``w_o`` passed in) when it was ``None``, and then ``1 + dS`` is that unit per deg/s.
    ``gyr_scale_start`` is the scalar scale the search found (deg/s per unit of
    ``w_o / w_unit_per_dps``) and the joint fit started from; ``chi2_reduced`` the joint fit's
    reduced chi-square (all residuals, whitened by the noise model). ``dropped`` lists the
    motions (by index of the pose they start from) excluded, with the reason.

    When the gyro was not determinable and the fit was called with ``require_gyro=False``,
    ``gyr_reason`` says why; every gyro parameter is then ``None`` and unobservable,
    ``gyr_vector`` NaN, ``rank`` 0, ``residual_rms_deg`` NaN, and ``acc`` is the norm fit alone.
    ``converged`` is true in every returned result (a fit that does not converge is never
    returned); it is kept for callers.
    """

    acc: TriadFit
    gyr_params: dict[str, float | None]
    gyr_se: dict[str, float | None]
    gyr_observable: dict[str, bool]
    gyr_vector: Array
    n_poses: int
    n_motions: int
    rank: int
    condition: float
    n_iter: int
    converged: bool
    residual_rms_deg: float
    dropped: tuple[tuple[int, str], ...] = field(default=())
    notes: tuple[str, ...] = field(default=())
    gyr_reason: str | None = None
    gyr_unit: str = "deg/s"
    gyr_scale_start: float = math.nan
    chi2_reduced: float = math.nan

    def to_coefficients(
        self, *, unit: str, session: str, temp_c: float | None = None
    ) -> pl.DataFrame:
        """Both triads as COEFFICIENTS rows, method ``handheld``."""
        acc = self.acc.to_coefficients(unit=unit, session=session, temp_c=temp_c).with_columns(
            pl.lit("handheld").alias("method")
        )
        rows: dict[str, list[Any]] = {c: [] for c in COEFFICIENTS}
        for n in GYR_PARAMS:
            rows["unit"].append(unit)
            rows["session"].append(session)
            rows["sensor"].append("gyr")
            rows["method"].append("handheld")
            rows["parameter"].append(n)
            rows["value"].append(self.gyr_params[n])
            rows["se"].append(self.gyr_se[n])
            uom = GYR_UOM[n]
            rows["uom"].append(self.gyr_unit if uom == "deg/s" else uom)
            rows["observable"].append(self.gyr_observable[n])
            rows["temp_c"].append(temp_c)
        return pl.concat([acc, pl.DataFrame(rows, schema=COEFFICIENTS)])


def fit_handheld(
    *,
    t: ArrayLike,
    f_o: ArrayLike,
    w_o: ArrayLike,
    static: Sequence[tuple[int, int]] | ArrayLike,
    g_local: float,
    saturated: ArrayLike | None = None,
    acc_fixed: dict[str, float] | None = None,
    w_unit_per_dps: float | None = 1.0,
    require_gyro: bool = True,
    max_iter: int = 30,
    rank_tol: float = 1e-6,
) -> HandheldFit:
    """Calibrate both triads from a hand-held recording (see the module docstring).

    Parameters
    ----------
    t : (n,)
        Sample times [s], strictly increasing.
    f_o : (n, 3)
        Per-axis accelerometer outputs [m/s^2] (Eq. 10 nominal conversion applied).
    w_o : (n, 3)
        Per-axis gyro outputs in any linear unit that reads about zero at rest: deg/s of a nominal
        conversion (Eq. 17), rad/s, or raw counts minus a rest offset.
    static : (k, 2)
        Static intervals ``[start, end)`` in sample indices, in time order (k >= 9).
    g_local
        Local gravity magnitude [m/s^2].
    saturated : (n,) bool, optional
        Samples at the gyro's output rails; motions containing any are dropped.
    w_unit_per_dps
        Units of ``w_o`` per deg/s as far as the caller knows (default 1: ``w_o`` in deg/s), or
        ``None`` when unknown. It does not steer the fit: the scale is always found from the data
        (:func:`_scale_start`), because a nominal conversion can be off by any factor (a wrong
        full-scale range setting). It sets the unit of the result -- the parameters describe
        ``w_o / w_unit_per_dps``, so ``b`` is in deg/s and ``dS`` is relative to the stated unit
        -- and a found scale more than 1.25 times away from the stated one is reported in
        ``notes``. With ``None`` the parameters describe ``w_o`` itself (``b`` in its unit,
        ``1 + dS`` its units per deg/s; ``gyr_unit`` ``"w_o"``).
    require_gyro
        With ``True`` (default) a gyro that the recording cannot determine raises
        :class:`FitError`; with ``False`` the accelerometer norm fit is returned with every gyro
        parameter ``None`` and the reason in ``gyr_reason``.

    Raises
    ------
    FitError
        Fewer than 9 poses or invalid intervals; with ``require_gyro``, a gyro that is not
        determinable (fewer than :data:`MIN_MOTIONS` unsaturated motions; motions that turn
        gravity too little to fix the scale, see :data:`MIN_TOTAL_TURN_DEG`); and always (a
        failed fit is not a gyro the data cannot determine) a joint fit that does not converge, or one whose residuals are more than :data:`MISFIT_RMS_RATIO` (100)
        times what the noise model predicts (RMS of the whitened residuals, i.e. a reduced
        chi-square above 10^4). Under the noise model the reduced chi-square is 1 with a spread
        of ``sqrt(2/dof)``; a moderate excess -- coloured noise, small unmodelled effects --
        inflates the standard errors instead (:func:`strapcal.fit.uncertainty.chi2_scale`). The
        largest such effect of a consumer MEMS gyro, its g-sensitivity (0.05 deg/s/g simulated),
        gives 4-8 times the noise; a fit stuck far from the optimum gives over 1000 times (65-85
        deg of residual where 0.02 deg is predicted), one motion of 37 with half its samples
        missing 140-970 times. Beyond 100 times the residual is not noise the model describes:
        a wrong optimum, a pose that was not still, or samples missing from a motion; the
        linearised covariance would mean nothing.
    """
    tt = np.asarray(t, dtype=np.float64)
    fa = np.asarray(f_o, dtype=np.float64)
    wg = np.asarray(w_o, dtype=np.float64)
    iv = np.asarray(static, dtype=np.int64).reshape(-1, 2)
    n = tt.shape[0]
    if fa.shape != (n, 3) or wg.shape != (n, 3):
        raise FitError(f"handheld: f_o and w_o must be ({n}, 3), got {fa.shape}, {wg.shape}")
    if w_unit_per_dps is not None and not (
        isinstance(w_unit_per_dps, int | float)
        and math.isfinite(w_unit_per_dps)
        and w_unit_per_dps > 0
    ):
        raise ConfigError(
            f"handheld: w_unit_per_dps must be a positive number of w_o units per deg/s, or None "
            f"when unknown; got {w_unit_per_dps!r}"
        )
    if iv.shape[0] < 9:
        raise FitError(
            f"handheld: {iv.shape[0]} static poses, need at least 9 (better 20-40) in varied "
            "orientations"
        )
    if (
        np.any(iv[:, 0] >= iv[:, 1])
        or np.any(iv[1:, 0] < iv[:-1, 1])
        or iv.min() < 0
        or iv.max() > n
    ):
        raise FitError(
            "handheld: static intervals must be ordered, non-empty and within the samples"
        )
    if w_unit_per_dps is not None:
        wg = wg / float(w_unit_per_dps)
    sat = np.zeros(n, dtype=bool) if saturated is None else np.asarray(saturated, dtype=bool)
    notes: list[str] = []

    # 1. accelerometer from the static means, Eq. (14)
    csum = np.vstack([np.zeros((1, 3)), np.cumsum(fa, axis=0)])
    csq = np.vstack([np.zeros((1, 3)), np.cumsum(fa * fa, axis=0)])
    cnt = (iv[:, 1] - iv[:, 0]).astype(np.float64)[:, None]
    means = (csum[iv[:, 1]] - csum[iv[:, 0]]) / cnt
    var = (
        np.maximum((csq[iv[:, 1]] - csq[iv[:, 0]]) / cnt - means**2, 0.0)
        * cnt
        / np.maximum(cnt - 1, 1)
    )
    # correlated noise (band-limited sensors, hand tremor): a mean of n samples has the variance
    # of n / tau independent ones; tau per axis from the poses pooled (one estimate, not 2 per pose)
    tau_a, tau_g = _correlation_times(fa, wg, iv)
    sig_a = np.sqrt(var / cnt * tau_a)
    acc = fit_acc_triad(means, sigma=np.maximum(sig_a, 1e-12), g_local=g_local, fixed=acc_fixed)
    f_p = acc_forward(acc.vector, means)
    u = f_p / np.linalg.norm(f_p, axis=1)[:, None]
    n_pose = iv.shape[0]

    # 2. gyro bias from all static samples
    in_static = np.zeros(n, dtype=bool)
    for a, b in iv:  # k intervals, not samples
        in_static[a:b] = True
    b_g = -wg[in_static].mean(axis=0)
    sd_g = wg[in_static].std(axis=0, ddof=1)
    se_b = sd_g * np.sqrt(tau_g / max(int(in_static.sum()), 1))

    # 3. motions between consecutive poses, padded into (K, L, 3)
    starts, stops = iv[:-1, 1], iv[1:, 0]
    dropped: list[tuple[int, str]] = []
    csat = np.concatenate([[0], np.cumsum(sat)])
    keep = []
    for k in range(len(starts)):
        if stops[k] - starts[k] < 1:
            dropped.append((k, "no motion samples between the poses"))
        elif csat[stops[k]] - csat[starts[k]] > 0:
            dropped.append((k, "saturated gyro samples"))
        else:
            keep.append(k)

    def acc_only(reason: str) -> HandheldFit:
        """The norm fit alone, the gyro not determinable (or FitError when it is required)."""
        if require_gyro:
            raise FitError(f"handheld: gyro not determinable: {reason}")
        none: dict[str, float | None] = dict.fromkeys(GYR_PARAMS)
        return HandheldFit(
            acc=acc,
            gyr_params=none,
            gyr_se=dict(none),
            gyr_observable=dict.fromkeys(GYR_PARAMS, False),
            gyr_vector=np.full(12, math.nan),
            n_poses=n_pose,
            n_motions=len(keep),
            rank=0,
            condition=math.inf,
            n_iter=0,
            converged=True,
            residual_rms_deg=math.nan,
            dropped=tuple(dropped),
            notes=(*notes, f"gyro not determinable: {reason}"),
            gyr_reason=reason,
            gyr_unit="deg/s" if w_unit_per_dps is not None else "w_o",
        )

    n_sat = sum(why == "saturated gyro samples" for _, why in dropped)
    hint = (
        f"; {n_sat} motions had saturated gyro samples: turn more slowly or set a larger gyro range"
        if n_sat
        else ""
    )
    if len(keep) < MIN_MOTIONS:
        return acc_only(
            f"only {len(keep)} usable motions between the {n_pose} poses, need at least "
            f"{MIN_MOTIONS}{hint}"
        )
    keep_a = np.asarray(keep)
    lens = (stops - starts)[keep_a]
    big_l = int(lens.max())
    idx = starts[keep_a, None] + np.arange(big_l)[None, :]
    valid = np.arange(big_l)[None, :] < lens[:, None]
    idx = np.where(valid, idx, 0)
    # sample i covers [t_i, t_{i+1}); the last one of a motion ends at the next pose's start
    t_next = np.append(tt[1:], tt[-1])
    dt = np.where(valid, t_next[idx] - tt[idx], 0.0)
    u1 = u[keep_a + 1]
    kk = len(keep)
    wo_motion = np.where(valid[..., None], wg[idx], 0.0)
    s0, why_not = _scale_start(
        np.where(valid[..., None], wo_motion + b_g, 0.0),
        dt,
        u[keep_a],
        u1,
    )
    if why_not is not None:
        return acc_only(why_not + hint)
    # tangent basis of u_{k+1}: the residual's radial part is second order and is dropped
    ref_axis = np.eye(3)[np.argmin(np.abs(u1), axis=1)]
    e1 = np.cross(u1, ref_axis)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    tan = np.stack([e1, np.cross(u1, e1)], axis=2)  # (kk, 3, 2)

    # 4. joint Gauss-Newton over theta = (free accelerometer parameters, vec(T), b_g) on all the
    # residuals: pose norms, the static gyro mean and the gravity directions
    ia = [acc.names.index(c) for c in acc.cov_names]
    na = len(ia)
    nt = na + 12
    cols_t = slice(na, na + 9)
    cols_b = slice(na + 9, na + 12)
    rows_d = slice(n_pose + 3, n_pose + 3 + 2 * kk)
    sig_n = norm_sigma(means, np.maximum(sig_a, 1e-12))
    var_m = np.maximum(sig_a, 1e-12) ** 2  # (k, 3) variances of the pose means
    # per-axis gyro sample variance, (rad/s)^2 per unit^2, times the correlation time: the
    # variance of a sum of correlated samples over a motion
    var_g = sd_g**2 * tau_g * _D2R**2

    def model(pa: Array, tm: Array, bg: Array) -> dict[str, Array]:
        """Residuals and Jacobian at ``theta``; ``r`` (3 per motion) before projection."""
        vec = acc.vector.copy()
        vec[ia] = pa
        fp = acc_forward(vec, means)
        nrm = np.linalg.norm(fp, axis=1)
        uu = fp / nrm[:, None]
        omega = np.where(valid[..., None], (wo_motion + bg) * _D2R, 0.0)  # rad/s
        total, suffix = integrate_motions(omega @ tm.T, dt)
        v = np.einsum("kji,kj->ki", total, uu[keep_a])  # R_k^T u_k
        r = uu[keep_a + 1] - v
        cmat = _quat_to_mat(suffix)  # C_i
        sk = _skew(v)
        c_flat = cmat.reshape(kk, -1, 9).transpose(0, 2, 1)  # (k, 9 = [c, a], L)
        # dphi_k/dT[c, b] = sum_i dt_i C_i^T[:, c] w_i[b]  (as batched products, not einsum)
        g_t = (c_flat @ (omega * dt[..., None])).reshape(kk, 3, 3, 3).transpose(0, 2, 1, 3)
        j_t = -sk @ g_t.reshape(kk, 3, 9)
        ct_dt = (c_flat @ dt[..., None]).reshape(kk, 3, 3).transpose(0, 2, 1)  # sum dt_i C_i^T
        j_b = -(sk @ (ct_dt @ tm)) * _D2R
        jf = res.acc_forward_jacobian(vec, means)[:, :, ia]  # dF^p/dp_a (k, 3, na)
        proj = (np.eye(3)[None] - np.einsum("ki,kj->kij", uu, uu)) / nrm[:, None, None]
        du = np.einsum("kab,kbq->kaq", proj, jf)
        j_a = du[keep_a + 1] - np.einsum("kba,kbq->kaq", total, du[keep_a])
        res_all = np.concatenate(
            [nrm - g_local, bg - b_g, np.einsum("kai,ka->ki", tan, r).reshape(-1)]
        )
        jac = np.zeros((res_all.size, nt))
        jac[:n_pose, :na] = np.einsum("ka,kaq->kq", uu, jf)
        jac[n_pose : n_pose + 3, cols_b] = np.eye(3)
        jac[rows_d, :na] = np.einsum("kai,kaq->kiq", tan, j_a).reshape(-1, na)
        jac[rows_d, cols_t] = np.einsum("kai,kaj->kij", tan, j_t).reshape(-1, 9)
        jac[rows_d, cols_b] = np.einsum("kai,kaj->kij", tan, j_b).reshape(-1, 3)
        return {
            "res": res_all, "jac": jac, "r": r, "v": v, "uu": uu, "nrm": nrm,
            "total": total, "cmat": cmat, "tm": tm, "vec": vec,
        }  # fmt: skip

    def weights(m: dict[str, Array]) -> Array:
        """``W = L^-1`` with ``L L^T = Sigma``, the covariance of all residuals to first order.

        Noise: the pose means (their sample variances; they enter the norms and the directions of
        both motions that share a pose), the static gyro mean, and each motion's gyro samples
        integrated through ``dr_k/dw_i = -[v]x C_i^T T dt_i``.
        """
        uu, nrm, tm = m["uu"], m["nrm"], m["tm"]
        vec = m["vec"]
        # dF^p/dm = M_a diag((1 + 2 S_nl m) / (1 + dS)), Eq. (14)
        dfdm_k = (
            acc_matrix(*vec[0:3])[None]
            * ((1.0 + 2.0 * vec[9:12] * means) / (1.0 + vec[6:9]))[:, None, :]
        )
        proj = (np.eye(3)[None] - np.einsum("ki,kj->kij", uu, uu)) / nrm[:, None, None]
        du_dm = proj @ dfdm_k
        nres = n_pose + 3 + 2 * kk
        jm = np.zeros((nres, n_pose, 3))
        jm[np.arange(n_pose), np.arange(n_pose)] = np.einsum("ka,kab->kb", uu, dfdm_k)
        rd = n_pose + 3 + 2 * np.arange(kk)
        up1 = np.einsum("kai,kab->kib", tan, du_dm[keep_a + 1])
        up0 = -np.einsum("kai,kba,kbc->kic", tan, m["total"], du_dm[keep_a])
        for c in range(2):
            jm[rd + c, keep_a + 1] = up1[:, c]
            jm[rd + c, keep_a] += up0[:, c]
        jm2 = jm.reshape(nres, 3 * n_pose)
        sigma = np.einsum("ij,j,kj->ik", jm2, var_m.reshape(-1), jm2)
        sigma[n_pose : n_pose + 3, n_pose : n_pose + 3] += np.diag(se_b**2)
        # tan^T [v]x (sum_i dt_i^2 C_i^T T D T^T C_i) [v]x^T tan, D the gyro sample variances
        s_mat = (tm * var_g) @ tm.T
        cm = m["cmat"]
        acc_c = np.einsum("kl,klab->kab", dt**2, np.transpose(cm, (0, 1, 3, 2)) @ s_mat @ cm)
        pk = np.transpose(tan, (0, 2, 1)) @ _skew(m["v"])  # (k, 2, 3)
        blocks = pk @ acc_c @ np.transpose(pk, (0, 2, 1))
        for k in range(kk):  # k motions, not samples
            sigma[rd[k] : rd[k] + 2, rd[k] : rd[k] + 2] += blocks[k]
        return _lower_inv(np.linalg.cholesky(sigma))

    def solve_step(jw: Array, rw: Array, lam: float) -> tuple[Array, Array, Array, Array]:
        """Damped step, with the columns equilibrated (units differ); and the SVD parts."""
        scale = np.linalg.norm(jw, axis=0)
        scale[scale == 0] = 1.0
        u_s, sv, vt = np.linalg.svd(jw / scale, full_matrices=False)
        keep_sv = sv > rank_tol * sv[0]
        f = np.where(keep_sv, sv / (sv**2 + lam * sv[0] ** 2), 0.0)
        step = -(vt.T * f) @ (u_s.T @ rw) / scale
        return step, sv, vt, scale

    pa = acc.vector[ia].copy()
    tm = s0 * np.eye(3)
    bg = b_g.copy()
    cur = model(pa, tm, bg)
    converged = False
    it = 0
    # two passes: weights at the start (T = s0 I), then at the first pass's solution (the
    # integrated gyro noise scales with T, the directions' noise with the accelerometer
    # calibration); in the second pass the step that meets the stop rule is taken too, so that
    # fits from different starts end on the same point to far below its 1e-3 standard errors
    for _pass in range(2):
        wk = weights(cur)
        rw = _mat(wk, cur["res"])
        jw = _mat(wk, cur["jac"])
        cost = float(rw @ rw)
        lam = 1e-9
        converged = False
        for _ in range(max_iter):
            it += 1
            step, sv, vt, scale = solve_step(jw, rw, lam)
            k_ok = sv > rank_tol * sv[0]
            cov_now = (vt[k_ok].T / sv[k_ok] ** 2) @ vt[k_ok] / np.outer(scale, scale)
            se_now = np.sqrt(np.abs(np.diag(cov_now)))
            # the step would move nothing by more than 1e-3 s.e.
            small = bool(np.max(np.abs(step) / np.maximum(se_now, 1e-300)) < 1e-3)
            if small and _pass == 0:
                converged = True
                break
            cand = model(pa + step[:na], tm + step[cols_t].reshape(3, 3), bg + step[cols_b])
            rw2 = _mat(wk, cand["res"])
            c2 = float(rw2 @ rw2)
            if c2 <= cost * (1.0 + 1e-12):
                pa, tm, bg = pa + step[:na], cand["tm"], bg + step[cols_b]
                cur, rw, jw, cost = cand, rw2, _mat(wk, cand["jac"]), c2
                lam = max(lam / 10.0, 1e-15)
            elif not small:
                lam = max(lam * 10.0, 1e-9)
                if lam > 1e8:
                    break
            if small:
                converged = True
                break
        if not converged:
            break
    r = cur["r"]
    ang = np.degrees(np.linalg.norm(r, axis=1))
    rms_deg = float(np.sqrt(np.mean(ang**2)))
    # a fit that failed is an error whatever require_gyro says: that only lets a gyro the
    # recording cannot determine leave the accelerometer result standing
    if not converged:
        raise FitError(
            f"handheld: gyro fit did not converge in {it} iterations (gravity direction residual "
            f"RMS {rms_deg:.3g} deg); check that the static intervals are still poses and that no "
            "samples are missing from the motions"
        )

    # observability of vec(T) (whitened direction columns) and the joint covariance
    jt = jw[:, cols_t]
    _, sv_t, vt_t = np.linalg.svd(jt, full_matrices=False)
    rank = int(np.sum(sv_t > rank_tol * sv_t[0]))
    cond = float(sv_t[0] / sv_t[-1]) if sv_t[-1] > 0 else math.inf
    _, sv, vt, scale = solve_step(jw, rw, 0.0)
    k_ok = sv > rank_tol * sv[0]
    n_res = rw.size
    chi2_r, factor, _ = chi2_scale(rw, int(k_ok.sum()))
    if chi2_r > MISFIT_RMS_RATIO**2:
        raise FitError(
            f"handheld: gyro fit residuals {math.sqrt(chi2_r):.3g} times the noise model's "
            f"(gravity direction residual RMS {rms_deg:.3g} deg over {kk} motions; bound "
            f"{MISFIT_RMS_RATIO:g} times): a pose that was not still, samples missing from a "
            "motion, or a gyro that is not linear"
        )
    cov = (vt[k_ok].T / sv[k_ok] ** 2) @ vt[k_ok] / np.outer(scale, scale) * factor
    if factor > 1.0:
        notes.append(
            f"residual scatter {chi2_r:.3g} times the noise model's ({n_res} residuals): "
            "standard errors scaled up by its square root"
        )
    s_fit = float(np.mean(np.diag(tm)))
    if w_unit_per_dps is not None and max(s_fit, 1.0 / s_fit) > 1.25:
        notes.append(
            f"gyro scale {s_fit:.4g} times the stated unit's (w_unit_per_dps="
            f"{w_unit_per_dps:g}): check the nominal conversion (sensitivity, full-scale range)"
        )
    weak_t = np.zeros(9, dtype=bool)
    if rank < 9:
        weak_t = np.linalg.norm(vt_t[rank:], axis=0) > 0.1
        notes.append(f"gyro: rank {rank} of 9; rotate about more different axes")
    acc = _joint_acc(acc, cur, ia, cov[:na, :na], means, sig_n, g_local)
    cov_t = cov[na:, na:]  # vec(T), b_g

    q = affine_to_gyr_params(w=tm, center=-bg, offset=np.zeros(3), scale=np.ones(3))
    # delta method for the map (vec(T), b_g) -> Eq. (15) parameters: numerical Jacobian
    jm = np.zeros((12, 12))
    for j in range(12):
        e = np.zeros(12)
        e[j] = 1e-7
        qp = affine_to_gyr_params(
            w=tm + e[:9].reshape(3, 3), center=-(bg + e[9:]), offset=np.zeros(3), scale=np.ones(3)
        )
        jm[:, j] = (qp - q) / 1e-7
    cov_q = jm @ cov_t @ jm.T
    se_q = np.sqrt(np.maximum(np.diag(cov_q), 0.0))
    obs_q = np.ones(12, dtype=bool)
    for i in (0, 1, 2, 3, 4, 5, 9, 10, 11):
        obs_q[i] = not bool(np.any(weak_t[np.abs(jm[i, :9]) > 1e-9]))
    params = {n: (float(q[i]) if obs_q[i] else None) for i, n in enumerate(GYR_PARAMS)}
    ses = {n: (float(se_q[i]) if obs_q[i] else None) for i, n in enumerate(GYR_PARAMS)}
    return HandheldFit(
        acc=acc,
        gyr_params=params,
        gyr_se=ses,
        gyr_observable={n: bool(obs_q[i]) for i, n in enumerate(GYR_PARAMS)},
        gyr_vector=q,
        n_poses=int(iv.shape[0]),
        n_motions=kk,
        rank=rank,
        condition=cond,
        n_iter=it,
        converged=converged,
        residual_rms_deg=rms_deg,
        dropped=tuple(dropped),
        notes=tuple(notes),
        gyr_unit="deg/s" if w_unit_per_dps is not None else "w_o",
        gyr_scale_start=s0,
        chi2_reduced=chi2_r,
    )


def _gyro_failed(
    reason: str, require_gyro: bool, acc_only: Callable[[str], HandheldFit]
) -> HandheldFit:
    """FitError naming ``reason`` when the gyro is required, else the accelerometer-only fit."""
    if require_gyro:
        raise FitError(f"handheld: {reason}")
    return acc_only(reason)
