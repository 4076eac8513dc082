"""Constrained and robust triad fits as sequential convex programs (cvxpy + Clarabel).

The model is the one of the unconstrained fit: :mod:`strapcal.models` (Eq. 14, 15) with the
residuals and analytic Jacobians of :mod:`strapcal.fit.residuals`. Each Gauss-Newton step is a
convex problem in the step ``d`` on the linearised, whitened residual::

    minimise    loss(W (r + J d)) + sum_j lambda_j |p_j + d_j|        (L1 on the angles, optional)
    subject to  lo <= p + d <= hi                                      (box bounds, optional)
                |d_j| <= Delta_j                                       (trust region)

with ``loss`` the sum of squares (``box``, ``l1``) or the Huber function (``huber``). Steps are
accepted when the true (nonlinear) cost falls, and the trust region grows or shrinks with the
ratio of actual to predicted decrease. Without active constraints the iterates are exactly
Gauss-Newton steps, so the fit converges to the unconstrained (``triad_lm``) answer; a final
active-set polish solves the last step in closed form so that the two agree to solver precision.

Each pass starts from the minimiser of the same cost found in closed form (Gauss-Newton steps
whose linearised problem is solved exactly: least squares, Newton on the piecewise-quadratic
Huber loss, an active set on the signs of the L1 terms; bounds by an active set on the
parameters). That start is the answer when no bound is active and in the usual bound-active
cases, so one convex step verifies it; otherwise the convex steps go on from there. A step that
lands within the step tolerance, well inside the trust region, ends the pass even when the cost
differs by rounding only. With the Huber loss, once a Gauss-Newton step proves poor the steps
add the curvature the Gauss-Newton model leaves out (the residuals' second derivatives weighted
by the Huber derivative, positive semidefinite part): where many rows are beyond the threshold
(e.g. a bound far inside the truth) that model is flat in some directions and would crawl.
Rows beyond ``reject_sigma`` are dropped only if they are beyond it without the bounds too.

The problems are DPP-parametrised (``J``, ``r``, bounds, trust radius and L1 weights are
``cp.Parameter``), compiled once per process and structure key ``(n_rows, n_free, variant,
bound pattern)``, and re-solved per unit with Clarabel. cvxpy is imported on first use only.

Parameters are column-scaled (each Jacobian column to unit norm) before they enter the convex
problem; the Huber threshold and the L1 weight are in whitened units (standard deviations).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import polars as pl
from numpy.typing import ArrayLike, NDArray

from strapcal.errors import ConfigError, FitError
from strapcal.fit.observability import RTOL, analyse_jacobian
from strapcal.fit.residuals import (
    acc_norm_jacobian,
    acc_norm_residual,
    gyr_norm_jacobian,
    gyr_norm_residual,
    gyr_vector_jacobian,
    gyr_vector_residual,
)
from strapcal.fit.triad import MIN_NORM_RATE_DPS, SNAP_COMPONENT
from strapcal.fit.uncertainty import chi2_scale
from strapcal.models import ACC_PARAMS, ACC_UOM, GYR_PARAMS, GYR_UOM
from strapcal.schemas import COEFFICIENTS

__all__ = [
    "CONSTRAINTS",
    "DEFAULT_ACC_BOUNDS",
    "DEFAULT_GYR_BOUNDS",
    "ActiveConstraint",
    "Bounds",
    "ConvexFit",
    "Variant",
    "check_bounds",
    "compiled_problem_count",
    "fit_acc_convex",
    "fit_gyr_convex",
    "solve_scp",
]

Array = NDArray[np.float64]
Variant = Literal["box", "huber", "l1"]
#: Bounds by parameter name: ``(lower, upper)``; ``-inf``/``inf`` for one-sided bounds.
Bounds = Mapping[str, tuple[float, float]]

#: Physical limits of low-cost MEMS triads (documented defaults; sensor presets may narrow them):
#: misalignment within 3 degrees, bias within 2 m/s^2, scale within 15 %, nonlinearity within
#: 1 %/g (about 1e-3 s^2/m).
DEFAULT_ACC_BOUNDS: dict[str, tuple[float, float]] = {
    **{p: (-0.05, 0.05) for p in ACC_PARAMS[0:3]},
    **{p: (-2.0, 2.0) for p in ACC_PARAMS[3:6]},
    **{p: (-0.15, 0.15) for p in ACC_PARAMS[6:9]},
    **{p: (-1e-3, 1e-3) for p in ACC_PARAMS[9:12]},
}
#: Gyro: misalignment within 3 degrees, bias within 10 deg/s, scale within 15 %.
DEFAULT_GYR_BOUNDS: dict[str, tuple[float, float]] = {
    **{p: (-0.05, 0.05) for p in GYR_PARAMS[0:6]},
    **{p: (-10.0, 10.0) for p in GYR_PARAMS[6:9]},
    **{p: (-0.15, 0.15) for p in GYR_PARAMS[9:12]},
}

#: Schema of the ``constraints`` table: one row per bounded parameter of a fit.
CONSTRAINTS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "sensor": pl.String(),
    "method": pl.String(),
    "parameter": pl.String(),
    "bound": pl.String(),  # "lower" | "upper"
    "limit": pl.Float64(),
    "value": pl.Float64(),  # nullable: fitted value (null when unobservable)
    "active": pl.Boolean(),
}


@dataclass(frozen=True)
class ActiveConstraint:
    """A bound the solution sits on."""

    parameter: str
    bound: Literal["lower", "upper"]
    limit: float


@dataclass(frozen=True)
class ConvexFit:
    """Result of a sequential convex fit.

    ``params``/``se`` follow ``names``; ``se`` is NaN for unobservable parameters and for
    parameters held on a bound (their uncertainty is not Gaussian). ``observable`` false means
    the data cannot determine the parameter: it is held at its start value and reported null.
    ``outliers`` marks residual rows beyond the Huber threshold (always false for other losses).
    """

    sensor: Literal["acc", "gyr"]
    method: str
    names: tuple[str, ...]
    params: Array
    se: Array
    observable: NDArray[np.bool_]
    converged: bool
    n_iter: int
    rms: float
    cost: float
    active: tuple[ActiveConstraint, ...]
    bounds: dict[str, tuple[float, float]]
    outliers: NDArray[np.bool_]
    rank: int
    condition: float
    messages: tuple[str, ...] = field(default=())

    def value(self, name: str) -> float:
        """Fitted value of parameter ``name``."""
        return float(self.params[self.names.index(name)])

    def to_coefficients(
        self, *, unit: str, session: str, temp_c: float | None = None
    ) -> pl.DataFrame:
        """Long-format rows (:data:`strapcal.schemas.COEFFICIENTS`); null where unobservable."""
        uom = ACC_UOM if self.sensor == "acc" else GYR_UOM
        rows: dict[str, list[Any]] = {c: [] for c in COEFFICIENTS}
        for j, name in enumerate(self.names):
            obs = bool(self.observable[j])
            rows["unit"].append(unit)
            rows["session"].append(session)
            rows["sensor"].append(self.sensor)
            rows["method"].append(self.method)
            rows["parameter"].append(name)
            rows["value"].append(float(self.params[j]) if obs else None)
            se = float(self.se[j])
            rows["se"].append(se if obs and math.isfinite(se) else None)
            rows["uom"].append(uom[name])
            rows["observable"].append(obs)
            rows["temp_c"].append(temp_c)
        return pl.DataFrame(rows, schema=COEFFICIENTS)

    def constraints_frame(self, *, unit: str, session: str) -> pl.DataFrame:
        """One row per finite bound (:data:`CONSTRAINTS`), ``active`` where the fit sits on it."""
        act = {(a.parameter, a.bound) for a in self.active}
        rows: dict[str, list[Any]] = {c: [] for c in CONSTRAINTS}
        for name, (lo, hi) in sorted(self.bounds.items()):
            j = self.names.index(name)
            for kind, lim in (("lower", lo), ("upper", hi)):
                if not math.isfinite(lim):
                    continue
                rows["unit"].append(unit)
                rows["session"].append(session)
                rows["sensor"].append(self.sensor)
                rows["method"].append(self.method)
                rows["parameter"].append(name)
                rows["bound"].append(kind)
                rows["limit"].append(float(lim))
                rows["value"].append(float(self.params[j]) if self.observable[j] else None)
                rows["active"].append((name, kind) in act)
        return pl.DataFrame(rows, schema=CONSTRAINTS)


def check_bounds(
    bounds: Bounds, *, names: tuple[str, ...], nominal: ArrayLike | None = None
) -> dict[str, tuple[float, float]]:
    """Validate bounds; raise :class:`ConfigError` naming the first infeasible one.

    Infeasible means an unknown parameter name, ``lower > upper``, or a box that excludes the
    nominal value (``nominal``, zero perturbations by default), around which the solution of a
    calibration of a working sensor lies.
    """
    nom = np.zeros(len(names)) if nominal is None else np.asarray(nominal, dtype=np.float64)
    out: dict[str, tuple[float, float]] = {}
    for name, pair in bounds.items():
        if name not in names:
            raise ConfigError(f"bounds: unknown parameter {name!r}; known: {', '.join(names)}")
        try:
            lo, hi = float(pair[0]), float(pair[1])
        except (TypeError, ValueError, IndexError):
            raise ConfigError(
                f"bounds.{name}: expected [lower, upper] numbers, got {pair!r}"
            ) from None
        if math.isnan(lo) or math.isnan(hi):
            raise ConfigError(f"bounds.{name}: NaN bound {pair!r}; use -inf/inf for no bound")
        if lo > hi:
            raise ConfigError(
                f"bounds.{name}: infeasible, lower {lo:g} > upper {hi:g}; swap or widen them"
            )
        v = float(nom[names.index(name)])
        if not lo <= v <= hi:
            raise ConfigError(
                f"bounds.{name}: [{lo:g}, {hi:g}] excludes the nominal value {v:g}, so no "
                "physically plausible solution is feasible; widen the bounds to include it"
            )
        out[name] = (lo, hi)
    return out


# --------------------------------------------------------------------------------------------
# compiled DPP problems, one per structure key
# --------------------------------------------------------------------------------------------


@dataclass
class _Compiled:
    problem: Any
    d: Any
    J: Any
    r: Any
    tr: Any
    lo: Any | None
    hi: Any | None
    pa: Any | None
    lam: Any | None
    curv: Any | None = None  # factor L of the curvature term |L d|^2 (second-order model)


_CACHE: dict[tuple[Any, ...], _Compiled] = {}


def compiled_problem_count() -> int:
    """How many distinct convex problems this process has compiled (for tests and benchmarks)."""
    return len(_CACHE)


def _compiled(
    n: int,
    k: int,
    loss: Literal["l2", "huber"],
    delta: float,
    lo_idx: tuple[int, ...],
    hi_idx: tuple[int, ...],
    l1_idx: tuple[int, ...],
    curvature: bool = False,
) -> _Compiled:
    key = (n, k, loss, float(delta), lo_idx, hi_idx, l1_idx, curvature)
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    import cvxpy as cp

    d = cp.Variable(k)
    jac = cp.Parameter((n, k))
    res = cp.Parameter(n)
    tr = cp.Parameter(k, nonneg=True)
    e = res + jac @ d  # linearised whitened residual r + J d
    obj = cp.sum_squares(e) if loss == "l2" else cp.sum(cp.huber(e, delta))  # type: ignore[arg-type]
    cons = [d <= tr, -d <= tr]
    lo = hi = pa = lam = None
    if lo_idx:
        lo = cp.Parameter(len(lo_idx))
        cons.append(d[list(lo_idx)] >= lo)
    if hi_idx:
        hi = cp.Parameter(len(hi_idx))
        cons.append(d[list(hi_idx)] <= hi)
    if l1_idx:
        pa = cp.Parameter(len(l1_idx))
        lam = cp.Parameter(len(l1_idx), nonneg=True)
        t = cp.Variable(len(l1_idx))
        cons += [t >= pa + d[list(l1_idx)], t >= -(pa + d[list(l1_idx)])]
        obj = obj + lam @ t
    curv = None
    if curvature:
        curv = cp.Parameter((k, k))
        obj = obj + cp.sum_squares(curv @ d)
    problem = cp.Problem(cp.Minimize(obj), cons)
    if not problem.is_dpp():  # pragma: no cover - guards the formulation itself
        raise RuntimeError("convex step problem is not DPP")
    # The first solve after compiling takes a slightly different numerical path (last-bit
    # differences) than later ones; solve once with placeholder values here, so that identical
    # inputs give bit-identical results whether or not the problem was compiled before.
    for prm in problem.parameters():
        prm.value = np.ones(prm.shape)
    if lo is not None:
        lo.value = -np.ones(lo.shape)
    out = _Compiled(problem, d, jac, res, tr, lo, hi, pa, lam, curv)
    _solve(out)
    _CACHE[key] = out
    return out


def _solve(c: _Compiled) -> Array | None:
    import cvxpy as cp

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "optimal_inaccurate" is checked below
            c.problem.solve(
                solver=cp.CLARABEL,
                tol_gap_abs=1e-10,
                tol_gap_rel=1e-10,
                tol_feas=1e-10,
            )
    except cp.error.SolverError:
        return None
    if c.problem.status not in ("optimal", "optimal_inaccurate") or c.d.value is None:
        return None
    return np.asarray(c.d.value, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# the sequential convex programme
# --------------------------------------------------------------------------------------------


def _huber(x: Array, delta: float) -> Array:
    a = np.abs(x)
    return np.where(a <= delta, x * x, 2.0 * delta * a - delta * delta)


# --------------------------------------------------------------------------------------------
# the start of each pass: (Gauss-)Newton on the same cost in closed form, bounds by active set
# --------------------------------------------------------------------------------------------


def _huber_step(a: Array, e: Array, delta: float, live: NDArray[np.bool_]) -> Array:
    """Minimiser of ``sum huber(e + a d)`` (no bounds); ``live`` marks rows of nonzero weight.

    Newton on the piecewise quadratic: the normal equations of the rows inside the threshold,
    the rows beyond it entering linearly; exact once the classification of the rows repeats.
    Where that step is unavailable (too few rows inside) or does not descend, a
    majorise-minimise step (least squares weighted ``min(1, delta/|z|)``) is taken instead,
    which always descends.
    """
    k = a.shape[1]
    d = np.zeros(k)
    z = e
    m = float(np.sum(_huber(z, delta)))
    for _ in range(60):
        quad = np.abs(z) <= delta
        if np.count_nonzero(quad & live) >= k:
            aq = a[quad]
            g = aq.T @ z[quad] + delta * (a[~quad].T @ np.sign(z[~quad]))
            try:
                step = -np.linalg.solve(aq.T @ aq, g)
            except np.linalg.LinAlgError:
                step = None
            if step is not None:
                zt = z + a @ step
                mt = float(np.sum(_huber(zt, delta)))
                if mt <= m:
                    d, z, m = d + step, zt, mt
                    if np.array_equal(np.abs(z) <= delta, quad):
                        break
                    continue
        sw = np.sqrt(np.minimum(1.0, delta / np.maximum(np.abs(z), 1e-300)))
        step = np.linalg.lstsq(a * sw[:, None], -sw * z, rcond=None)[0]
        zt = z + a @ step
        mt = float(np.sum(_huber(zt, delta)))
        if not mt < m:
            break
        d, z, m = d + step, zt, mt
    return d


def _lasso_step(
    a: Array, e: Array, pen: NDArray[np.int_], lam: Array, x0: Array
) -> tuple[Array, NDArray[np.bool_]] | None:
    """Exact minimiser of ``|e + a d|^2 + sum_j lam_j |x0_j + d_pen_j|`` (no bounds), by an
    active set on the signs of the penalised entries; also returns the entries set to zero.
    None when the sign pattern does not settle (the convex steps then do the work)."""
    k = a.shape[1]
    is_pen = np.zeros(k, dtype=bool)
    is_pen[pen] = True
    lam_f = np.zeros(k)
    lam_f[pen] = lam
    x0_f = np.zeros(k)
    x0_f[pen] = x0
    gram = a.T @ a
    ae = a.T @ e
    try:
        d_ls = np.linalg.solve(gram, -ae)
    except np.linalg.LinAlgError:
        return None
    z = x0_f + d_ls
    # soft threshold of the unpenalised solution (exact for an orthonormal design)
    s = np.where(is_pen, np.where(np.abs(z) > 0.5 * lam_f, np.sign(z), 0.0), 0.0)
    for _ in range(3 * len(pen) + 3):
        zero = is_pen & (s == 0)
        free = ~zero
        d = np.zeros(k)
        d[zero] = -x0_f[zero]
        rhs = -(ae[free] + gram[np.ix_(free, zero)] @ d[zero] + 0.5 * lam_f[free] * s[free])
        try:
            d[free] = np.linalg.solve(gram[np.ix_(free, free)], rhs)
        except np.linalg.LinAlgError:
            return None
        g = 2.0 * (ae + gram @ d)  # gradient of the squares
        flip = is_pen & (s != 0) & (np.sign(x0_f + d) != s)
        enter = zero & (np.abs(g) > lam_f * (1.0 + 1e-9))
        if not flip.any() and not enter.any():
            return d, zero
        s[flip] = 0.0
        s[enter] = -np.sign(g[enter])
    return None


def _newton_start(
    p: Array,
    *,
    residual: Callable[[Array], Array],
    jacobian: Callable[[Array], Array],
    cols: NDArray[np.int_],
    w: Array,
    lo: Array,
    hi: Array,
    loss: Literal["l2", "huber"],
    delta: float,
    l1_sel: NDArray[np.int_],
    lam_phys: Array,
    max_iter: int = 30,
) -> Array:
    """Start for the convex steps: the minimiser of the fit's own cost from ``p`` (inside the
    bounds ``lo``/``hi``) by Gauss-Newton, each step the exact minimiser of the linearised cost,
    with step halving on the true cost.

    Bounds enter each step by a simple active set: parameters on a bound that the gradient
    pushes outwards stay there, and parameters whose step would cross a bound are put on it and
    the rest re-solved. Exact when no bound is active, and in the usual bound-active cases, so
    that a single convex step then only verifies it; when the active set guessed here is not
    the right one, the convex steps correct it from there.
    """
    if loss == "huber" and l1_sel.size:
        return p  # no closed-form step for this combination: the convex steps start at p
    l1_cols = cols[l1_sel]
    k = len(cols)
    live = w > 0
    is_pen = np.zeros(k, dtype=bool)
    is_pen[l1_sel] = True

    def evaluate(q: Array) -> tuple[Array, float]:
        e = residual(q) * w
        c = float(e @ e) if loss == "l2" else float(np.sum(_huber(e, delta)))
        return e, (c + float(np.sum(lam_phys * np.abs(q[l1_cols]))) if l1_cols.size else c)

    def free_step(
        a: Array, e: Array, sub: NDArray[np.bool_], lam: Array, x0: Array
    ) -> tuple[Array, NDArray[np.bool_]] | None:
        """Unbounded minimiser of the linearised cost over the columns ``sub``."""
        if loss == "huber":
            return _huber_step(a, e, delta, live), np.zeros(a.shape[1], dtype=bool)
        pen = np.flatnonzero(is_pen[sub])
        if pen.size:
            return _lasso_step(a, e, pen, lam[sub[is_pen]], x0[sub[is_pen]])
        d = np.asarray(np.linalg.lstsq(a, -e, rcond=None)[0], dtype=np.float64)
        return d, np.zeros(a.shape[1], dtype=bool)

    q = p.copy()
    e, cost = evaluate(q)
    prev = math.inf
    for _ in range(max_iter):
        a = jacobian(q)[:, cols] * w[:, None]
        scale = np.linalg.norm(a, axis=0)
        scale[scale == 0] = 1.0
        a = a / scale
        lam = lam_phys / scale[l1_sel]
        x0 = q[l1_cols] * scale[l1_sel]
        # step limits in scaled units, and the parameters already on a bound
        lo_s = (lo[cols] - q[cols]) * scale
        hi_s = (hi[cols] - q[cols]) * scale
        psi = 2.0 * (e if loss == "l2" else np.clip(e, -delta, delta))
        g = a.T @ psi
        g[l1_sel] += lam * np.sign(x0)
        at_lo = (lo_s == 0) & (g > 0)
        at_hi = (hi_s == 0) & (g < 0)
        ds = np.zeros(k)
        zero = np.zeros(k, dtype=bool)
        ok = True
        for _fix in range(k + 1):
            sub = ~(at_lo | at_hi)
            ds = np.where(at_lo, lo_s, np.where(at_hi, hi_s, 0.0))
            zero = np.zeros(k, dtype=bool)
            if not sub.any():
                break
            out = free_step(a[:, sub], e + a[:, ~sub] @ ds[~sub], sub, lam, x0)
            if out is None or not np.all(np.isfinite(out[0])):
                ok = False
                break
            ds[sub], zero[sub] = out
            over_lo = sub & (ds < lo_s)
            over_hi = sub & (ds > hi_s)
            if not over_lo.any() and not over_hi.any():
                break
            at_lo |= over_lo
            at_hi |= over_hi
        if not ok:
            break
        size = float(np.max(np.abs(ds)))
        if size < 1e-9:
            break  # converged: q is within a billionth of a standard error of the minimiser
        t = 1.0
        while True:
            trial = q.copy()
            trial[cols] += t * ds / scale
            if t == 1.0:  # exactly on the bound or zero, not there up to rounding
                trial[cols[at_lo]] = lo[cols[at_lo]]
                trial[cols[at_hi]] = hi[cols[at_hi]]
                trial[cols[zero]] = 0.0
            trial = np.clip(trial, lo, hi)
            e_t, c_t = evaluate(trial)
            # a step this small (in standard errors) changes the cost by rounding only
            if c_t <= cost or size < 1e-6:
                break
            t *= 0.5
            if t < 1e-4:
                return q
        crawl = cost - c_t <= 1e-7 * cost and size > 1e-3
        q, e, cost = trial, e_t, c_t
        if size < 1e-6 and size > 0.5 * prev:
            break  # stalled at the rounding level of the residual
        if crawl:
            # a step of a thousandth of a standard error or more that leaves the cost flat:
            # the linearisation misses the curvature here (e.g. rows held off by a bound);
            # the convex steps, which add it, take over from this point
            break
        prev = size
    return q


def _curvature_factor(
    jacobian: Callable[[Array], Array],
    p: Array,
    e: Array,
    *,
    w: Array,
    cols: NDArray[np.int_],
    scale: Array,
    delta: float,
    step: float = 1e-6,
) -> Array:
    """Factor ``L`` with ``|L d|^2 = d' H d / 2``, ``H`` the part of the Hessian of the Huber
    cost that its Gauss-Newton model leaves out, ``sum_i psi(e_i) d^2 e_i/dp^2`` (``psi`` the
    Huber derivative at the whitened residual ``e``), in the scaled parameters and clipped to
    its positive semidefinite part so that the step problem stays convex.

    ``H`` is the derivative of ``J(p)' psi`` with ``psi`` held, by forward differences of the
    analytic Jacobian (``step`` in scaled units, about standard errors). Its gradient at
    ``d = 0`` is zero, so the model keeps the cost's first-order conditions.
    """
    psi = 2.0 * np.clip(e, -delta, delta)
    k = len(cols)

    def grad(q: Array) -> Array:
        return np.asarray((jacobian(q)[:, cols] * w[:, None]).T @ psi / scale, dtype=np.float64)

    g0 = grad(p)
    h = np.empty((k, k))
    for i, j in enumerate(cols):
        q = p.copy()
        q[j] += step / scale[i]
        h[:, i] = (grad(q) - g0) / step
    lam, vec = np.linalg.eigh(0.5 * (h + h.T))
    return np.asarray(np.sqrt(0.5 * np.maximum(lam, 0.0))[:, None] * vec.T, dtype=np.float64)


def _huber_step_is_null(
    a: Array, e: Array, delta: float, *, lo: Array, hi: Array, tol: float
) -> bool:
    """Whether the minimiser of the convex step problem ``sum huber(e + a d)`` subject to
    ``lo <= d <= hi`` (scaled units, ``lo <= 0 <= hi``; the trust region is larger) lies
    within ``tol`` of ``d = 0``. Exact, not a heuristic: true only when a point ``s`` with
    ``|s| < tol`` satisfies the problem's optimality (KKT) conditions, which for a convex
    problem make it the minimiser.

    ``s`` is the Newton step of the quadratic piece of the model that holds at ``d = 0`` (rows
    inside the threshold squared, rows beyond it linear), with the parameters on a bound that
    the gradient pushes outwards held there. It satisfies the conditions when that piece still
    holds at ``s`` (no row crosses the threshold: the model is that quadratic on a closed
    region around the segment from 0 to ``s``, and the Huber function is continuously
    differentiable across it), ``s`` is inside the bounds and the held parameters' gradients
    at ``s`` still push outwards (nonnegative multipliers).
    """
    k = a.shape[1]
    psi = 2.0 * np.clip(e, -delta, delta)
    g = a.T @ psi
    held = ((lo == 0) & (g > 0)) | ((hi == 0) & (g < 0))
    free = ~held
    quad = np.abs(e) <= delta
    af = a[:, free]
    try:
        chol = np.linalg.cholesky(2.0 * af[quad].T @ af[quad])
    except np.linalg.LinAlgError:
        return False  # the quadratic piece is not strictly convex in the free parameters
    s = np.zeros(k)
    s[free] = -np.linalg.solve(chol.T, np.linalg.solve(chol, g[free]))
    if not float(np.max(np.abs(s), initial=0.0)) < tol:
        return False
    z = e + a @ s
    same_piece = np.where(quad, np.abs(z) <= delta, (np.abs(z) >= delta) & (z * e > 0))
    if not np.all(same_piece) or np.any(s < lo) or np.any(s > hi):
        return False
    g_s = a.T @ (2.0 * np.clip(z, -delta, delta))
    return bool(np.all(np.where(lo == 0, g_s, -g_s)[held] >= 0.0))


def _on_bound(p: Array, cols: NDArray[np.int_], lo: Array, hi: Array) -> NDArray[np.int_]:
    """Per parameter: -1 on its lower bound, +1 on its upper bound, 0 otherwise (or not in
    ``cols``); on means within a ten-millionth of the box width (1e-7 without a finite width).
    """
    side = np.zeros(len(p), dtype=int)
    for jj in cols:
        j = int(jj)
        span = max(hi[j] - lo[j], 1e-300) if math.isfinite(hi[j] - lo[j]) else 1.0
        eps = 1e-7 * span
        if math.isfinite(lo[j]) and p[j] <= lo[j] + eps:
            side[j] = -1
        elif math.isfinite(hi[j]) and p[j] >= hi[j] - eps:
            side[j] = 1
    return side


def _last_value(fn: Callable[[Array], Array]) -> Callable[[Array], Array]:
    """``fn`` remembering its last argument and result: the fit evaluates the residual and the
    Jacobian repeatedly at an unchanged point (start, convex step, polish, standard errors)."""
    last: list[Array] = []

    def cached(q: Array) -> Array:
        if last and np.array_equal(last[0], q):
            return last[1]
        out = fn(q)
        last[:] = [np.array(q, dtype=np.float64), out]
        return out

    return cached


def solve_scp(
    *,
    residual: Callable[[Array], Array],
    jacobian: Callable[[Array], Array],
    p0: ArrayLike,
    names: tuple[str, ...],
    sigma: ArrayLike,
    loss: Literal["l2", "huber"] = "l2",
    huber_delta: float = 2.0,
    reject_sigma: float = 8.0,
    bounds: Bounds | None = None,
    l1_names: tuple[str, ...] = (),
    l1_weight: float = 2.0,
    fixed: tuple[str, ...] = (),
    max_iter: int = 60,
    tol: float = 1e-10,
    rank_tol: float = RTOL,
    ideal_jacobian: Array | None = None,
) -> dict[str, Any]:
    """Generic sequential convex fit of ``residual(p)`` (see module docstring).

    Each pass starts from the minimiser of the same cost without bounds (Gauss-Newton steps in
    closed form, clipped into the box): when no bound is active this is the answer and a single
    convex step verifies it; otherwise the convex steps enforce the bounds from there.

    Parameters
    ----------
    residual, jacobian
        Model-minus-reference residual (n,) and its Jacobian (n, k) at a full parameter vector.
    sigma
        Standard deviation of each residual row (whitening ``W = diag(1/sigma)``).
    l1_weight
        Soft-threshold level of the L1 penalty, in standard errors: an angle whose unconstrained
        estimate is within ``l1_weight`` standard errors of zero is set to zero.
    reject_sigma
        Huber only: rows whose whitened residual exceeds this after convergence are gross
        outliers (a knocked pose); they get zero weight and the fit is resumed, so they do not
        drag it at all (``inf`` keeps plain Huber, whose influence is bounded but not zero).
    fixed
        Parameters held at ``p0`` (e.g. nonlinearity terms the design cannot separate).
    ideal_jacobian
        Jacobian of the idealised design (commanded directions) used for the structural
        observability analysis; by default the Jacobian at ``p0``.

    Returns
    -------
    dict
        ``params, se, observable, converged, n_iter, cost, active, outliers, rank, condition,
        messages`` (assembled into :class:`ConvexFit` by the public wrappers).
    """
    raw_jacobian = jacobian
    residual, jacobian = _last_value(residual), _last_value(jacobian)
    p = np.array(p0, dtype=np.float64)
    k_all = len(names)
    r_start = residual(p)
    n = len(r_start)
    sig = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (n,))
    w = 1.0 / sig
    bnd = dict(bounds or {})
    lo_full = np.full(k_all, -np.inf)
    hi_full = np.full(k_all, np.inf)
    for name, (lo, hi) in bnd.items():
        j = names.index(name)
        lo_full[j], hi_full[j] = lo, hi
    clipped = np.clip(p, lo_full, hi_full)
    jac_p = jacobian(clipped)
    if not np.array_equal(clipped, p):
        r_start = residual(clipped)
    p = clipped
    messages: list[str] = []

    # observability at the start: rank of the column-scaled whitened Jacobian     (arch. 4)
    free = np.array([n not in fixed for n in names])
    j0 = (jac_p if ideal_jacobian is None else np.asarray(ideal_jacobian)) * w[:, None]
    if not np.all(np.isfinite(j0)):
        raise FitError("convex fit: non-finite Jacobian at the start point; check the inputs")
    # the one observability rule of every fit (strapcal.fit.observability)
    cols = np.flatnonzero(free)
    obs = analyse_jacobian(j0[:, cols], names=[names[j] for j in cols], rtol=rank_tol)
    rank, condition = obs.rank, obs.condition_number
    observable = free.copy()
    weak = [j for j in cols if names[j] in obs.unobservable]
    observable[weak] = False
    if weak:
        messages.append(
            "unobservable: " + ", ".join(names[j] for j in weak) + " (held at start value)"
        )
    cols = np.flatnonzero(observable)
    k = len(cols)
    if k == 0:
        raise FitError("convex fit: no parameter is observable from these data")

    l1_sel = np.array([i for i, j in enumerate(cols) if names[j] in l1_names], dtype=int)
    l1_cols = cols[l1_sel]
    lam_phys = np.zeros(0)
    if l1_sel.size:
        # lambda_j = 2 k / se_j: soft threshold at k standard errors (orthogonal-design lasso)
        jf = (jac_p * w[:, None])[:, cols]
        cov = np.linalg.pinv(jf.T @ jf)
        se0 = np.sqrt(np.maximum(np.diag(cov)[l1_sel], 1e-300))
        lam_phys = 2.0 * l1_weight / se0

    def evaluate(q: Array, r: Array | None = None) -> tuple[Array, float]:
        """Whitened residual and true cost (loss plus L1 penalty) at ``q`` (residual ``r``)."""
        e = (residual(q) if r is None else r) * w
        base = float(e @ e) if loss == "l2" else float(np.sum(_huber(e, huber_delta)))
        if l1_sel.size:
            base += float(np.sum(lam_phys * np.abs(q[l1_cols])))
        return e, base

    lo_sel = [i for i, j in enumerate(cols) if math.isfinite(lo_full[j])]
    hi_sel = [i for i, j in enumerate(cols) if math.isfinite(hi_full[j])]
    lo_cols, hi_cols = cols[lo_sel], cols[hi_sel]
    comp = _compiled(n, k, loss, huber_delta, tuple(lo_sel), tuple(hi_sel), tuple(map(int, l1_sel)))

    rejected = np.zeros(n, dtype=bool)
    gross_at: list[tuple[Array, NDArray[np.bool_]]] = []

    def gross_rows(q: Array, e: Array) -> NDArray[np.bool_]:
        """Huber: rows not yet rejected whose whitened residual ``e`` at ``q`` is beyond
        ``reject_sigma``; with a bound active at ``q``, beyond it at the fit without bounds
        as well."""
        if gross_at and np.array_equal(gross_at[0][0], q):
            return gross_at[0][1]
        gross = (np.abs(e) > reject_sigma) & ~rejected
        if gross.any() and _on_bound(q, cols, lo_full, hi_full).any():
            # a bound that holds a parameter away from what the data say leaves whole groups
            # of rows far off; they are not gross outliers (a knocked pose is off whatever the
            # parameters), and dropping them could leave the bounded parameters unobservable
            free_fit = _newton_start(
                q,
                residual=residual,
                jacobian=jacobian,
                cols=cols,
                w=w,
                lo=np.full(k_all, -np.inf),
                hi=np.full(k_all, np.inf),
                loss=loss,
                delta=huber_delta,
                l1_sel=l1_sel,
                lam_phys=lam_phys,
            )
            gross &= np.abs(residual(free_fit) * w) > reject_sigma
        gross_at[:] = [(q.copy(), gross)]
        return gross

    converged = False
    it = 0
    # squared loss without penalty ends with closed-form Gauss-Newton steps on the final active
    # set (below), so the convex iterations may stop once the active set has settled
    step_tol = 1e-3 if (loss == "l2" and not l1_sel.size) else tol * 1e4
    for _pass in range(4):  # Huber: gross outliers (|e| > reject_sigma) get zero weight
        e_p, cost = evaluate(p)
        start = np.clip(
            _newton_start(
                p,
                residual=residual,
                jacobian=jacobian,
                cols=cols,
                w=w,
                lo=lo_full,
                hi=hi_full,
                loss=loss,
                delta=huber_delta,
                l1_sel=l1_sel,
                lam_phys=lam_phys,
            ),
            lo_full,
            hi_full,
        )
        e_s, cost_s = evaluate(start)
        if cost_s <= cost:
            p, e_p, cost = start, e_s, cost_s
        tr = np.full(k, 1e4)
        step_comp = comp  # Gauss-Newton model; the second-order one once that proves poor
        n_steps = max_iter
        if loss == "huber" and math.isfinite(reject_sigma) and gross_rows(p, e_p).any():
            # This pass only decides which rows are gross outliers: the pass after dropping
            # them gives the answer (and is verified by its own convex step). When the start
            # is provably the minimiser of the convex step problem within the step tolerance,
            # that step would end the pass where it starts, so it is not taken.
            jw = jacobian(p)[:, cols] * w[:, None]
            scale = np.linalg.norm(jw, axis=0)
            scale[scale == 0] = 1.0
            if _huber_step_is_null(
                jw / scale,
                e_p,
                huber_delta,
                lo=(lo_full[cols] - p[cols]) * scale,
                hi=(hi_full[cols] - p[cols]) * scale,
                tol=step_tol,
            ):
                n_steps, it, converged = 0, 0, True
        for it in range(1, n_steps + 1):  # noqa: B007 (it is reported after the loop)
            jw = jacobian(p)[:, cols] * w[:, None]
            scale = np.linalg.norm(jw, axis=0)
            scale[scale == 0] = 1.0
            if step_comp.curv is not None:
                step_comp.curv.value = _curvature_factor(
                    raw_jacobian, p, e_p, w=w, cols=cols, scale=scale, delta=huber_delta
                )
            comp = step_comp
            comp.J.value = jw / scale
            comp.r.value = e_p
            comp.tr.value = tr
            if comp.lo is not None:
                comp.lo.value = (lo_full[lo_cols] - p[lo_cols]) * scale[lo_sel]
            if comp.hi is not None:
                comp.hi.value = (hi_full[hi_cols] - p[hi_cols]) * scale[hi_sel]
            if comp.pa is not None and comp.lam is not None:
                comp.pa.value = p[l1_cols] * scale[l1_sel]
                comp.lam.value = lam_phys / scale[l1_sel]
            ds = _solve(comp)
            if ds is None:
                tr *= 0.25
                if np.max(tr) < 1e-12:
                    messages.append("convex step failed repeatedly")
                    break
                continue
            pred = float(comp.problem.value)
            step = np.zeros(k_all)
            step[cols] = ds / scale
            trial = np.clip(p + step, lo_full, hi_full)
            e_t, new_cost = evaluate(trial)
            actual = cost - new_cost
            predicted = cost - pred
            size = float(np.max(np.abs(ds)))
            if (
                new_cost > cost
                and size < step_tol
                and np.all(np.abs(ds) < 0.5 * tr)
                and actual >= -1e-9 * max(cost, 1.0)
            ):
                # the model's optimum, well inside the trust region, is within the step
                # tolerance of p: p is the answer and the cost difference is rounding
                converged = True
                break
            if new_cost <= cost or actual >= -1e-14 * max(cost, 1.0):
                p, e_p = trial, e_t
                small = size < step_tol or abs(actual) <= tol * max(cost, 1e-30)
                cost = new_cost
                rho = actual / predicted if predicted > 0 else 1.0
                if rho > 0.75:
                    tr = np.minimum(tr * 2.0, 1e8)
                elif rho < 0.25:
                    tr *= 0.5
                if small:
                    converged = True
                    break
                poor = rho < 0.25
            else:
                tr = np.minimum(tr, np.abs(ds) + 1e-12) * 0.25
                if np.max(tr) < 1e-10:
                    converged = bool(abs(actual) <= 1e-9 * max(cost, 1.0))
                    break
                poor = True
            if (
                poor
                and loss == "huber"
                and step_comp.curv is None
                and predicted > 1e-9 * max(cost, 1.0)  # a real step, not rounding
            ):
                # The Huber model is piecewise linear in the rows beyond the threshold: where
                # those rows alone determine a direction (a bound forcing many rows out), it
                # is flat there, its steps run to the trust region and the true cost, curved
                # only by the residuals' own second derivatives, barely falls. Add that
                # curvature (a sequential quadratic step) for the rest of the pass, with the
                # trust region the poor model shrank set back.
                tr = np.full(k, 1e4)
                step_comp = _compiled(
                    n,
                    k,
                    loss,
                    huber_delta,
                    tuple(lo_sel),
                    tuple(hi_sel),
                    tuple(map(int, l1_sel)),
                    curvature=True,
                )

        if loss != "huber" or not math.isfinite(reject_sigma):
            break
        gross = gross_rows(p, e_p)
        if not gross.any():
            break
        rejected |= gross
        gross_at.clear()
        w[gross] = 0.0
        converged = False
    # active bounds
    active: list[ActiveConstraint] = []
    side = _on_bound(p, cols, lo_full, hi_full)
    on_bound = side != 0
    for jj in np.flatnonzero(on_bound):
        j = int(jj)
        kind: Literal["lower", "upper"] = "lower" if side[j] < 0 else "upper"
        active.append(
            ActiveConstraint(names[j], kind, float((lo_full if side[j] < 0 else hi_full)[j]))
        )

    # zeroed L1 angles are held as well
    zero_l1 = np.zeros(k_all, dtype=bool)
    if l1_sel.size:
        for j in l1_cols:
            if abs(p[j]) < 1e-9:
                zero_l1[j] = True
                p[j] = 0.0

    inner = np.array([j for j in cols if not on_bound[j] and not zero_l1[j]], dtype=int)

    # active-set polish: squared loss, nothing penalised -> finish with closed-form GN steps
    if loss == "l2" and not l1_sel.size and inner.size:
        for _ in range(3):
            jw = jacobian(p)[:, inner] * w[:, None]
            dp = np.linalg.lstsq(jw, -residual(p) * w, rcond=None)[0]
            if np.max(np.abs(dp * np.linalg.norm(jw, axis=0))) < 1e-9:
                break  # within a billionth of a standard error: the rest is rounding
            p[inner] += dp
    r_fin = residual(p)
    e_fin, cost = evaluate(p, r_fin)
    e = r_fin / sig
    outliers = (
        ((np.abs(e) > huber_delta) | rejected) if loss == "huber" else np.zeros(n, dtype=bool)
    )

    # standard errors from the inliers, inflated by the reduced chi-square where the misfit rule
    # of strapcal.fit.uncertainty applies
    se = np.full(k_all, np.nan)
    if inner.size:
        keep = ~outliers
        jw = (jacobian(p) * w[:, None])[keep][:, inner]
        ew = e_fin[keep]
        _, s2, _ = chi2_scale(ew, inner.size)  # the misfit rule of every fit
        try:
            cov = np.linalg.inv(jw.T @ jw) * s2
            se[inner] = np.sqrt(np.maximum(np.diag(cov), 0.0))
        except np.linalg.LinAlgError:
            messages.append("singular information matrix at the solution")
    if not converged:
        messages.append(f"not converged after {it} iterations")
    return {
        "params": p,
        "se": se,
        "observable": observable,
        "converged": converged,
        "n_iter": it,
        "cost": cost,
        "active": tuple(active),
        "outliers": outliers,
        "rank": rank,
        "condition": condition,
        "messages": tuple(messages),
        "rms": float(np.sqrt(np.mean(r_fin**2))),
    }


def _variant_options(
    variant: Variant, angle_names: tuple[str, ...]
) -> tuple[Literal["l2", "huber"], tuple[str, ...]]:
    if variant == "box":
        return "l2", ()
    if variant == "huber":
        return "huber", ()
    if variant == "l1":
        return "l2", angle_names
    raise ConfigError(f"convex fit: unknown variant {variant!r}; use box, huber or l1")


def fit_acc_convex(
    *,
    f_o: ArrayLike,
    g_local: float,
    sigma: ArrayLike | float,
    variant: Variant = "box",
    p0: ArrayLike | None = None,
    bounds: Bounds | None = None,
    huber_delta: float = 2.0,
    reject_sigma: float = 8.0,
    l1_weight: float = 2.0,
    fixed: tuple[str, ...] = (),
    max_iter: int = 60,
) -> ConvexFit:
    """Accelerometer triad (Eq. 14) from static segment means, as a sequential convex fit.

    Parameters
    ----------
    f_o : array_like, shape (n, 3)
        Per-axis outputs ``F_o`` [m/s^2] of the static segments (nominal or fitted per-axis
        conversion applied).
    g_local
        Local gravity magnitude [m/s^2].
    sigma
        Standard error of each segment's norm [m/s^2] (scalar or (n,)).
    variant
        ``"box"`` (bounds, squared loss), ``"huber"`` (bounds, Huber loss) or ``"l1"`` (bounds,
        squared loss, L1 penalty on the angles).
    bounds
        ``{parameter: (lower, upper)}``; none by default (see :data:`DEFAULT_ACC_BOUNDS`).
    huber_delta, reject_sigma
        Huber threshold and gross-outlier rejection level, in standard errors (``huber``).
    l1_weight
        Soft threshold of the angle penalty in standard errors (``l1``).
    fixed
        Parameters held at their start value.

    Examples
    --------
    >>> import numpy as np
    >>> from strapcal.models import acc_inverse
    >>> rng = np.random.default_rng(0)
    >>> g = rng.normal(size=(18, 3)); g *= 9.81 / np.linalg.norm(g, axis=1, keepdims=True)
    >>> truth = np.r_[1e-3, -2e-3, 5e-4, 0.1, -0.05, 0.2, 0.01, -0.02, 0.005, 0, 0, 0]
    >>> fit = fit_acc_convex(f_o=acc_inverse(truth, g), g_local=9.81, sigma=1e-3,
    ...                      fixed=("S_nl_x", "S_nl_y", "S_nl_z"))
    >>> bool(np.allclose(fit.params, truth, atol=1e-8))
    True
    """
    f = np.asarray(f_o, dtype=np.float64)
    if f.ndim != 2 or f.shape[1] != 3:
        raise FitError(f"convex acc fit: f_o must have shape (n, 3), got {f.shape}")
    n = f.shape[0]
    sig = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (n,)).copy()
    if np.any(~np.isfinite(sig)) or np.any(sig <= 0):
        raise FitError("convex acc fit: sigma must be positive and finite")
    # structural observability on snapped directions: misalignment-sized components -> 0
    u = f / np.linalg.norm(f, axis=1, keepdims=True)
    ideal = np.where(np.abs(u) < SNAP_COMPONENT, 0.0, u) * float(g_local)
    return _fit_variant(
        sensor="acc",
        names=ACC_PARAMS,
        angles=ACC_PARAMS[0:3],
        variant=variant,
        p0=p0,
        bounds=bounds,
        residual=lambda p: acc_norm_residual(p, f, g_local),  # Eq. (14)
        jacobian=lambda p: acc_norm_jacobian(p, f, g_local),
        ideal_jacobian=lambda start: acc_norm_jacobian(start, ideal, g_local),
        sigma=sig,
        huber_delta=huber_delta,
        reject_sigma=reject_sigma,
        l1_weight=l1_weight,
        fixed=fixed,
        max_iter=max_iter,
    )


def fit_gyr_convex(
    *,
    w_o: ArrayLike,
    w_ref: ArrayLike,
    sigma: ArrayLike | float,
    mode: Literal["norm", "vector"] = "norm",
    variant: Variant = "box",
    q0: ArrayLike | None = None,
    bounds: Bounds | None = None,
    huber_delta: float = 2.0,
    reject_sigma: float = 8.0,
    l1_weight: float = 2.0,
    fixed: tuple[str, ...] = (),
    max_iter: int = 60,
) -> ConvexFit:
    """Gyro triad (Eq. 15) from rate plateaus, as a sequential convex fit.

    ``mode="norm"``: ``w_ref`` holds the reference rate magnitudes (n,) and only 3 of the 6
    angles are observable (the others are reported unobservable); ``mode="vector"``: ``w_ref``
    is the reference rate vector (n, 3) in the platform frame.
    """
    w = np.asarray(w_o, dtype=np.float64)
    ref = np.asarray(w_ref, dtype=np.float64)
    n_rows = w.shape[0] if mode == "norm" else 3 * w.shape[0]
    sig = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (n_rows,)).copy()
    if mode == "norm":
        # the triad fits' cut: plateaus too slow to carry scale information leave the norm
        keep = ref >= MIN_NORM_RATE_DPS
        w, ref, sig = w[keep], ref[keep], sig[keep]
        res = lambda q: gyr_norm_residual(q, w, ref)  # noqa: E731  Eq. (15)
        jac = lambda q: gyr_norm_jacobian(q, w, ref)  # noqa: E731
    else:
        res = lambda q: gyr_vector_residual(q, w, ref)  # noqa: E731
        jac = lambda q: gyr_vector_jacobian(q, w, ref)  # noqa: E731
    return _fit_variant(
        sensor="gyr",
        names=GYR_PARAMS,
        angles=GYR_PARAMS[0:6],
        variant=variant,
        p0=q0,
        bounds=bounds,
        residual=res,
        jacobian=jac,
        ideal_jacobian=None,
        sigma=sig,
        huber_delta=huber_delta,
        reject_sigma=reject_sigma,
        l1_weight=l1_weight,
        fixed=fixed,
        max_iter=max_iter,
    )


def _fit_variant(
    *,
    sensor: Literal["acc", "gyr"],
    names: tuple[str, ...],
    angles: tuple[str, ...],
    variant: Variant,
    p0: ArrayLike | None,
    bounds: Bounds | None,
    residual: Callable[[Array], Array],
    jacobian: Callable[[Array], Array],
    ideal_jacobian: Callable[[Array], Array] | None,
    sigma: Array,
    huber_delta: float,
    reject_sigma: float,
    l1_weight: float,
    fixed: tuple[str, ...],
    max_iter: int,
) -> ConvexFit:
    """Shared core of :func:`fit_acc_convex` and :func:`fit_gyr_convex`: the variant's loss and
    penalty (L1 on ``angles``), the start (zeros without ``p0``), checked bounds and
    :func:`solve_scp`. ``ideal_jacobian(start)`` gives the structural-observability Jacobian."""
    loss, l1 = _variant_options(variant, angles)
    start = np.zeros(12) if p0 is None else np.asarray(p0, dtype=np.float64)
    bnd = check_bounds(bounds or {}, names=names)
    out = solve_scp(
        ideal_jacobian=None if ideal_jacobian is None else ideal_jacobian(start),
        residual=residual,
        jacobian=jacobian,
        p0=start,
        names=names,
        sigma=sigma,
        loss=loss,
        huber_delta=huber_delta,
        reject_sigma=reject_sigma,
        bounds=bnd,
        l1_names=l1,
        l1_weight=l1_weight,
        fixed=fixed,
        max_iter=max_iter,
    )
    return ConvexFit(sensor=sensor, method=variant, names=names, bounds=bnd, **out)
