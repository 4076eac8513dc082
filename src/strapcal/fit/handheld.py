"""Hand-held calibration without a rate table (after Tedaldi, Pretto, Menegatti, ICRA 2014).

1. Accelerometer: the norm fit of Eq. (14) on the N static poses
   (:func:`strapcal.fit.triad.fit_acc_triad`, method ``triad_lm``).
2. Gyro bias: ``b_g = -mean(w_o)`` over all static samples (Eq. 15 reads zero at rest; the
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
   part is second order) and weighted by their full covariance: the accelerometer noise of the
   static means, including the cross-covariance of consecutive motions that share a pose, and
   the integrated gyro sample noise. Gauss-Newton with Levenberg damping solves for ``T``. The
   stated covariance of ``T`` adds, to first order, the accelerometer calibration's covariance
   and the static bias's (a bias error integrates over every motion). The gyro misalignment is expressed in the platform frame
   of the accelerometer (Eq. 6), so all 6 angles of Eq. (7) are observable from the vector
   information of gravity, given rotations about enough different axes.

Motions that contain saturated gyro samples are dropped and reported. Observability is the
rank and conditioning of the whitened Jacobian; undetermined parameters are null.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import polars as pl
from numpy.typing import ArrayLike, NDArray

from strapcal.errors import FitError
from strapcal.fit.ferraris import affine_to_gyr_params
from strapcal.fit.residuals import acc_forward_jacobian
from strapcal.fit.triad import TriadFit, fit_acc_triad
from strapcal.models import GYR_PARAMS, GYR_UOM, acc_forward
from strapcal.schemas import COEFFICIENTS

__all__ = ["HandheldFit", "fit_handheld", "integrate_motions", "quat_mul"]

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


def _skew(v: Array) -> Array:
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )


@dataclass(frozen=True)
class HandheldFit:
    """Hand-held calibration result.

    ``acc`` is the accelerometer triad fit; the gyro parameters follow
    :data:`strapcal.models.GYR_PARAMS` with ``None`` where unobservable. ``dropped`` lists the
    motions (by index of the pose they start from) excluded, with the reason.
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
            rows["uom"].append(GYR_UOM[n])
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
    max_iter: int = 30,
    rank_tol: float = 1e-6,
) -> HandheldFit:
    """Calibrate both triads from a hand-held recording (see the module docstring).

    Parameters
    ----------
    t : (n,)
        Sample times [s], strictly increasing.
    f_o, w_o : (n, 3)
        Per-axis outputs [m/s^2] and [deg/s] (Eq. 10, 17 nominal conversion applied).
    static : (k, 2)
        Static intervals ``[start, end)`` in sample indices, in time order (k >= 9).
    g_local
        Local gravity magnitude [m/s^2].
    saturated : (n,) bool, optional
        Samples at the gyro's output rails; motions containing any are dropped.
    """
    tt = np.asarray(t, dtype=np.float64)
    fa = np.asarray(f_o, dtype=np.float64)
    wg = np.asarray(w_o, dtype=np.float64)
    iv = np.asarray(static, dtype=np.int64).reshape(-1, 2)
    n = tt.shape[0]
    if fa.shape != (n, 3) or wg.shape != (n, 3):
        raise FitError(f"handheld: f_o and w_o must be ({n}, 3), got {fa.shape}, {wg.shape}")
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
    sig_a = np.sqrt(var / cnt)
    acc = fit_acc_triad(means, sigma=np.maximum(sig_a, 1e-12), g_local=g_local, fixed=acc_fixed)
    f_p = acc_forward(acc.vector, means)
    gnorm = np.linalg.norm(f_p, axis=1)
    u = f_p / gnorm[:, None]
    sig_u = np.sqrt(np.mean(sig_a**2, axis=1)) / gnorm  # tangential std of each direction

    # 2. gyro bias from all static samples
    in_static = np.zeros(n, dtype=bool)
    for a, b in iv:  # k intervals, not samples
        in_static[a:b] = True
    b_g = -wg[in_static].mean(axis=0)
    sd_g = wg[in_static].std(axis=0, ddof=1)
    se_b = sd_g / math.sqrt(max(int(in_static.sum()), 1))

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
    if len(keep) < 5:
        raise FitError(f"handheld: only {len(keep)} usable motions between poses, need >= 5")
    keep_a = np.asarray(keep)
    lens = (stops - starts)[keep_a]
    big_l = int(lens.max())
    idx = starts[keep_a, None] + np.arange(big_l)[None, :]
    valid = np.arange(big_l)[None, :] < lens[:, None]
    idx = np.where(valid, idx, 0)
    # sample i covers [t_i, t_{i+1}); the last one of a motion ends at the next pose's start
    t_next = np.append(tt[1:], tt[-1])
    dt = np.where(valid, t_next[idx] - tt[idx], 0.0)
    omega = np.where(valid[..., None], (wg[idx] + b_g) * _D2R, 0.0)  # w_o + b_g, rad/s
    u0, u1 = u[keep_a], u[keep_a + 1]
    kk = len(keep)
    # tangent basis of u_{k+1}: the residual's radial part is second order and is dropped
    ref_axis = np.eye(3)[np.argmin(np.abs(u1), axis=1)]
    e1 = np.cross(u1, ref_axis)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    tan = np.stack([e1, np.cross(u1, e1)], axis=2)  # (kk, 3, 2)

    # residual covariance (tangent): acc directions of both poses + integrated gyro noise
    var_w = float(np.mean(sd_g**2)) * _D2R**2
    gyro_var = var_w * np.sum(dt**2, axis=1)

    def model(tm: Array) -> tuple[Array, Array, Array]:
        rates = omega @ tm.T
        total, suffix = integrate_motions(rates, dt)
        v = np.einsum("kji,kj->ki", total, u0)  # R_k^T u_k
        r = u1 - v
        cmat = _quat_to_mat(suffix)  # C_i
        g = np.einsum("klca,klb,kl->kacb", cmat, omega, dt).reshape(kk, 3, 9)
        jac = -np.einsum("kab,kbj->kaj", _skew(v), g)  # dr/dvec(T), row-major T[c, b]
        return r, jac, v

    def weights(v: Array, total: Array) -> Array:
        """``W`` with ``W^T W = Sigma^-1`` for all residuals stacked (3 rows per motion).

        ``Sigma``: tangent noise of both poses' directions and the integrated gyro noise per
        motion, plus the cross-covariance of consecutive motions that share a pose
        (``r_k`` has ``+n_{k+1}``, ``r_{k+1}`` has ``-R_{k+1}^T n_{k+1}``).
        """
        eye = np.eye(3)
        p1 = eye - np.einsum("ki,kj->kij", u1, u1)
        p0 = eye - np.einsum("ki,kj->kij", v, v)
        blocks = (
            (sig_u[keep_a + 1] ** 2)[:, None, None] * p1
            + (sig_u[keep_a] ** 2)[:, None, None] * p0
            + gyro_var[:, None, None] * p0
        )
        blocks = np.einsum("kai,kab,kbj->kij", tan, blocks, tan)  # in the tangent plane of u_{k+1}
        sigma = np.zeros((2 * kk, 2 * kk))
        for k in range(kk):  # k motions, not samples
            sigma[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = blocks[k]
            if k + 1 < kk and keep_a[k + 1] == keep_a[k] + 1:
                cross = -(sig_u[keep_a[k] + 1] ** 2) * p1[k] @ total[k + 1]
                cross = tan[k].T @ cross @ tan[k + 1]
                sigma[2 * k : 2 * k + 2, 2 * k + 2 : 2 * k + 4] = cross
                sigma[2 * k + 2 : 2 * k + 4, 2 * k : 2 * k + 2] = cross.T
        chol = np.linalg.cholesky(sigma)
        return np.asarray(np.linalg.inv(chol), dtype=np.float64)  # W = L^-1

    tm = np.eye(3)
    r, jac, v = model(tm)
    wk = weights(v, integrate_motions(omega, dt)[0])
    lam = 1e-6
    converged = False
    it = 0

    def whiten(r: Array, jac: Array, wk: Array) -> tuple[Array, Array]:
        return (
            wk @ np.einsum("kai,ka->ki", tan, r).reshape(-1),
            wk @ np.einsum("kai,kaj->kij", tan, jac).reshape(-1, 9),
        )

    rw, jw = whiten(r, jac, wk)
    cost = float(rw @ rw)
    for it in range(1, max_iter + 1):  # noqa: B007 (it is reported after the loop)
        h = jw.T @ jw
        gr = jw.T @ rw
        step = -np.linalg.solve(h + lam * np.diag(np.diag(h)), gr)
        try:
            se_now = np.sqrt(np.abs(np.diag(np.linalg.inv(h))))
        except np.linalg.LinAlgError:
            se_now = np.full(9, np.inf)
        if np.max(np.abs(step) / np.maximum(se_now, 1e-300)) < 1e-3:
            converged = True  # the next step would move nothing by more than 1e-3 standard errors
            break
        cand = tm + step.reshape(3, 3)
        r2, jac2, v2 = model(cand)
        rw2, jw2 = whiten(r2, jac2, wk)
        c2 = float(rw2 @ rw2)
        if c2 <= cost:
            done = abs(cost - c2) <= 1e-8 * max(cost, 1e-300) or np.max(np.abs(step)) < 1e-12
            tm, r, jac, v, rw, jw, cost = cand, r2, jac2, v2, rw2, jw2, c2
            lam = max(lam / 10.0, 1e-12)
            if done:
                converged = True
                break
        else:
            lam *= 10.0
            if lam > 1e8:
                break
    if not converged:
        notes.append(f"gyro fit not converged after {it} iterations")

    # observability and covariance of vec(T)
    u_svd, sv, vt = np.linalg.svd(jw, full_matrices=False)
    rank = int(np.sum(sv > rank_tol * sv[0]))
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    dof = max(2 * kk - 9, 1)  # each motion's residual has 2 tangent degrees of freedom
    s2 = max(1.0, cost / dof)
    pinv_w = (vt.T[:, :rank] / sv[:rank]) @ u_svd[:, :rank].T  # pseudo-inverse of jw
    cov_t = pinv_w @ pinv_w.T * s2
    # propagate the accelerometer calibration's covariance: the directions u_k depend on it
    # (r_k = u_{k+1} - R_k^T u_k, du = (I - u u^T)/|F^p| dF^p/dp_a), first order
    total, suffix = integrate_motions(omega @ tm.T, dt)
    if acc.cov.size:
        ia = [acc.names.index(c) for c in acc.cov_names]
        jf = acc_forward_jacobian(acc.vector, means)[:, :, ia]  # (n, 3, q)
        proj = (np.eye(3)[None] - np.einsum("ki,kj->kij", u, u)) / gnorm[:, None, None]
        du = np.einsum("kab,kbq->kaq", proj, jf)
        dr = du[keep_a + 1] - np.einsum("kba,kbq->kaq", total, du[keep_a])
        drw = wk @ np.einsum("kai,kaq->kiq", tan, dr).reshape(-1, len(ia))
        sens = -pinv_w @ drw  # d vec(T) / d p_a
        cov_t = cov_t + sens @ acc.cov @ sens.T
    # and of the static gyro bias, whose error integrates over every motion: d vec(T) / d b_g
    g_b = np.einsum("klca,kl->kac", _quat_to_mat(suffix), dt) @ tm * _D2R
    dr_b = -np.einsum("kab,kbj->kaj", _skew(v), g_b)
    sens_b = -pinv_w @ (wk @ np.einsum("kai,kaq->kiq", tan, dr_b).reshape(-1, 3))
    cov_t = cov_t + sens_b @ np.diag(se_b**2) @ sens_b.T
    weak_t = np.zeros(9, dtype=bool)
    if rank < 9:
        weak_t = np.linalg.norm(vt[rank:], axis=0) > 0.1
        notes.append(f"gyro: rank {rank} of 9; rotate about more different axes")

    q = affine_to_gyr_params(w=tm, center=-b_g, offset=np.zeros(3), scale=np.ones(3))
    # delta method for the map vec(T) -> (phi, dS): numerical Jacobian of a closed form
    jm = np.zeros((12, 9))
    for j in range(9):
        e = np.zeros(9)
        e[j] = 1e-7
        qp = affine_to_gyr_params(
            w=tm + e.reshape(3, 3), center=-b_g, offset=np.zeros(3), scale=np.ones(3)
        )
        jm[:, j] = (qp - q) / 1e-7
    cov_q = jm @ cov_t @ jm.T
    se_q = np.sqrt(np.maximum(np.diag(cov_q), 0.0))
    se_q[6:9] = se_b
    obs_q = np.ones(12, dtype=bool)
    for i in (0, 1, 2, 3, 4, 5, 9, 10, 11):
        obs_q[i] = not bool(np.any(weak_t[np.abs(jm[i]) > 1e-9]))
    params = {n: (float(q[i]) if obs_q[i] else None) for i, n in enumerate(GYR_PARAMS)}
    ses = {n: (float(se_q[i]) if obs_q[i] else None) for i, n in enumerate(GYR_PARAMS)}
    ang = np.degrees(np.linalg.norm(r, axis=1))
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
        residual_rms_deg=float(np.sqrt(np.mean(ang**2))),
        dropped=tuple(dropped),
        notes=tuple(notes),
    )
