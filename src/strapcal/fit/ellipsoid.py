"""Global convex initialiser: an ellipsoid through the static segment means.

A perfectly calibrated accelerometer triad at rest reads a vector of length ``|g|``; the raw
segment means ``x_i`` therefore lie on an ellipsoid ``(x - c)^T A (x - c) = 1``. In the algebraic
form ``x^T Q x + q^T x + r = 0`` the unknowns ``(Q, q, r)`` enter linearly, so

    minimise  sum_i (x_i^T Q x_i + q^T x_i + r)^2   subject to  Q >> 0 (PSD),  trace(Q) = 1

is a convex semidefinite programme that needs no starting point (solved with cvxpy/Clarabel on
centred, scaled points for conditioning). With fewer than 9 poses the axis-aligned form
(diagonal ``Q``) is used.

From ``Q`` the affine calibration ``F^p = T (x - c)`` follows, with ``T^T T = g^2 A`` and ``T``
lower triangular with a positive diagonal: this is the platform-frame gauge of Eq. (6)
(``x^p = x^a``, ``y^p`` in the ``x^a``-``y^a`` plane), obtained by a reversed Cholesky
factorisation. ``T`` and ``c`` are 9 numbers (6 + 3), which map onto the paper's parameters as

* with a nominal per-axis conversion ``F_o = g0 (x - o)/S_nom`` (Eq. 10):
  ``b_a = g0 (o - c)/S_nom``, ``1/(1 + dS_j) = T_jj S_nom,j / g0``, ``M_a = T diag(1/T_jj)``
  (so ``theta_yz = M[1,0]``, ``theta_xy = -M[2,0]``, ``theta_zx = M[2,1]``), ``S_nl = 0``;
* with raw counts and no nominal scale: a per-axis conversion is fitted as well,
  ``b_raw = c`` and ``S_f,j = g0 / T_jj`` (raw units per g), with ``dS = b_a = S_nl = 0`` and the
  same angles: the scale and offset live in the per-axis step (Eq. 9-10), the triad starts at
  zero perturbation.

Either start is then refined by the iterated fit (``triad_lm`` or :mod:`strapcal.fit.convex`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from strapcal.errors import FitError
from strapcal.models import G0

__all__ = ["EllipsoidFit", "StartPoint", "affine_to_acc_params", "fit_ellipsoid"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class StartPoint:
    """Per-axis conversion and triad start parameters derived from an ellipsoid.

    ``offset``/``scale`` are the per-axis conversion ``F_o = g0 (x - offset)/scale`` (raw units
    and raw units per g); ``p0`` the accelerometer triad vector (:data:`strapcal.models.ACC_PARAMS`).
    """

    offset: Array
    scale: Array
    p0: Array


@dataclass(frozen=True)
class EllipsoidFit:
    """An ellipsoid ``(x - center)^T A (x - center) = 1`` and its lower-triangular map ``T``.

    ``T`` maps raw points to the calibrated vector: ``F^p = T (x - center)``, ``|F^p| = radius``.
    ``rms`` is the RMS of ``|F^p| - radius`` over the fitted points (physical units).
    """

    center: Array
    A: Array
    T: Array
    radius: float
    shape: Literal["full", "diagonal"]
    rms: float

    def start(
        self, *, offset: ArrayLike | None = None, scale: ArrayLike | None = None
    ) -> StartPoint:
        """Start point of the iterated fit (see the module docstring for the mapping).

        Parameters
        ----------
        offset, scale
            The nominal per-axis conversion (raw units, raw units per g). When omitted, the
            per-axis conversion is taken from the ellipsoid itself (raw counts, no nominal scale).
        """
        if offset is None or scale is None:
            d = np.diag(self.T)
            p0 = affine_to_acc_params(
                t=self.T, center=self.center, offset=self.center, scale=G0 / d
            )
            return StartPoint(offset=self.center.copy(), scale=G0 / d, p0=p0)
        o = np.asarray(offset, dtype=np.float64)
        s = np.asarray(scale, dtype=np.float64)
        p0 = affine_to_acc_params(t=self.T, center=self.center, offset=o, scale=s)
        return StartPoint(offset=o.copy(), scale=s.copy(), p0=p0)


def affine_to_acc_params(
    *, t: ArrayLike, center: ArrayLike, offset: ArrayLike, scale: ArrayLike
) -> Array:
    """Eq. (14) parameters of the affine map ``F^p = T (x - center)`` (``T`` lower triangular).

    ``offset``/``scale`` are the per-axis conversion ``F_o = g0 (x - offset)/scale`` (Eq. 10)
    relative to which ``b_a`` and ``dS`` are expressed; ``S_nl = 0``.
    """
    tm = np.asarray(t, dtype=np.float64)
    c = np.asarray(center, dtype=np.float64)
    o = np.asarray(offset, dtype=np.float64)
    s = np.asarray(scale, dtype=np.float64)
    d = np.diag(tm).copy()
    m = tm / d[None, :]  # M_a = T diag(1/T_jj): unit diagonal, lower triangular   Eq. (6)
    p = np.zeros(12)
    p[0], p[1], p[2] = m[1, 0], -m[2, 0], m[2, 1]
    p[3:6] = G0 * (o - c) / s  # b_a
    p[6:9] = G0 / (d * s) - 1.0  # 1/(1 + dS_j) = T_jj S_f,j / g0
    return p


def _reverse_cholesky(b: Array) -> Array:
    """Lower-triangular ``T`` with positive diagonal and ``T^T T = b``."""
    j = np.eye(3)[::-1]
    low = np.linalg.cholesky(j @ b @ j)  # (J b J) = L L^T
    return np.asarray(j @ low.T @ j, dtype=np.float64)  # T = J L^T J is lower triangular


def fit_ellipsoid(
    *,
    x: ArrayLike,
    radius: float = G0,
    shape: Literal["auto", "full", "diagonal"] = "auto",
) -> EllipsoidFit:
    """Fit an ellipsoid to static raw means ``x`` (n, 3); see the module docstring.

    Parameters
    ----------
    x
        Raw (or nominally converted) static segment means, any units.
    radius
        The length the calibrated vectors must have (local gravity, m/s^2).
    shape
        ``"full"`` (9 unknowns, needs >= 9 well-spread poses), ``"diagonal"`` (axis-aligned,
        >= 6 poses) or ``"auto"`` (full from 9 poses on).

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(1)
    >>> g = rng.normal(size=(20, 3)); g /= np.linalg.norm(g, axis=1, keepdims=True)
    >>> raw = g * [16000.0, 16500.0, 16200.0] + [120.0, -80.0, 300.0]
    >>> fit = fit_ellipsoid(x=raw, radius=1.0)
    >>> bool(np.allclose(fit.center, [120.0, -80.0, 300.0]))
    True
    """
    pts = np.asarray(x, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise FitError(f"ellipsoid fit: x must be finite with shape (n, 3), got {pts.shape}")
    n = pts.shape[0]
    kind: Literal["full", "diagonal"]
    kind = ("full" if n >= 9 else "diagonal") if shape == "auto" else shape  # type: ignore[assignment]
    need = 9 if kind == "full" else 6
    if n < need:
        raise FitError(
            f"ellipsoid fit: {n} static poses, the {kind} ellipsoid needs at least {need}"
        )
    mu = pts.mean(axis=0)
    s = float(np.sqrt(np.mean(np.sum((pts - mu) ** 2, axis=1))))
    if s == 0:
        raise FitError("ellipsoid fit: all static poses coincide; turn the unit between poses")
    z = (pts - mu) / s
    spread = np.linalg.eigvalsh(z.T @ z / n)
    if spread[0] < 1e-6 * spread[-1]:
        raise FitError(
            "ellipsoid fit: the static poses lie in a plane; record poses with each axis up and "
            "down"
        )
    solved = _algebraic_lstsq(z, kind)
    qn, qv, rv = solved if solved is not None else _algebraic_sdp(z, kind)
    ev = np.linalg.eigvalsh(qn)
    if ev[0] <= 1e-9 * ev[-1]:
        raise FitError(
            "ellipsoid fit: the poses do not span all directions (degenerate quadratic form); "
            "record poses with each axis up and down"
        )
    cz = -0.5 * np.linalg.solve(qn, qv)  # centre in scaled coordinates
    k = float(cz @ qn @ cz) - rv
    if k <= 0:
        raise FitError("ellipsoid fit: no real ellipsoid fits these poses")
    a = qn / k / s**2  # (x - c)^T A (x - c) = 1 in raw units
    c = mu + s * cz
    t = _reverse_cholesky(radius**2 * a)  # T^T T = g^2 A, platform gauge of Eq. (6)
    norms = np.linalg.norm((pts - c) @ t.T, axis=1)
    return EllipsoidFit(
        center=c,
        A=a,
        T=t,
        radius=float(radius),
        shape=kind,
        rms=float(np.sqrt(np.mean((norms - radius) ** 2))),
    )


def _algebraic_lstsq(
    z: Array, kind: Literal["full", "diagonal"]
) -> tuple[Array, Array, float] | None:
    """The algebraic fit without the PSD constraint (``trace(Q) = 1`` eliminated), by linear
    least squares; ``None`` when its ``Q`` is not positive definite, so the
    constrained programme is needed. Where it is, it is the constrained optimum too (the PSD
    constraint is inactive), so the solution is the same and cvxpy need not load."""
    n = z.shape[0]
    if kind == "full":
        # Q = [[a, d, e], [d, b, f], [e, f, 1 - a - b]] -> quad = a(x2 - z2) + b(y2 - z2) + z2 + ...
        x, y, w = z[:, 0], z[:, 1], z[:, 2]
        design = np.stack(
            [x * x - w * w, y * y - w * w, 2 * x * y, 2 * x * w, 2 * y * w, x, y, w, np.ones(n)],
            axis=1,
        )
        sol, *_ = np.linalg.lstsq(design, -(w * w), rcond=None)
        a_, b_, d_, e_, f_ = sol[:5]
        qn = np.array([[a_, d_, e_], [d_, b_, f_], [e_, f_, 1.0 - a_ - b_]])
    else:
        x2, y2, w2 = (z * z).T
        design = np.stack([x2 - w2, y2 - w2, z[:, 0], z[:, 1], z[:, 2], np.ones(n)], axis=1)
        sol, *_ = np.linalg.lstsq(design, -w2, rcond=None)
        qn = np.diag([sol[0], sol[1], 1.0 - sol[0] - sol[1]])
        sol = np.concatenate([sol[:2], [0.0, 0.0, 0.0], sol[2:]])
    ev = np.linalg.eigvalsh(qn)
    if not np.all(np.isfinite(sol)) or ev[0] <= 1e-6 * ev[-1]:
        return None
    return qn, np.asarray(sol[5:8], dtype=np.float64), float(sol[8])


def _algebraic_sdp(z: Array, kind: Literal["full", "diagonal"]) -> tuple[Array, Array, float]:
    """The algebraic fit with ``Q`` positive semidefinite, a convex programme (cvxpy/Clarabel)."""
    import cvxpy as cp

    n = z.shape[0]
    q = cp.Variable(3)
    r = cp.Variable()
    if kind == "full":
        qm = cp.Variable((3, 3), symmetric=True)
        zz = np.einsum("ni,nj->nij", z, z).reshape(n, 9)
        quad = zz @ cp.vec(qm, order="F")
        cons = [qm >> 0, cp.trace(qm) == 1]
    else:
        qd = cp.Variable(3)
        quad = (z * z) @ qd
        cons = [qd >= 0, cp.sum(qd) == 1]
    e = quad + z @ q + r  # algebraic residual x^T Q x + q^T x + r
    prob = cp.Problem(cp.Minimize(cp.sum_squares(e)), cons)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        prob.solve(solver=cp.CLARABEL)
    if prob.status not in ("optimal", "optimal_inaccurate"):
        raise FitError(f"ellipsoid fit: solver status {prob.status}")
    qn = (
        np.asarray(qm.value, dtype=np.float64)
        if kind == "full"
        else np.diag(np.asarray(qd.value, dtype=np.float64))
    )
    qn = 0.5 * (qn + qn.T)
    return qn, np.asarray(q.value, dtype=np.float64), float(np.asarray(r.value))
