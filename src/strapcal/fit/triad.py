"""Accelerometer and gyro triad fits (the reference paper's Eq. 14-18, Tables 2 and 4).

Two methods:

``triad_lm`` (default)
    Weighted nonlinear least squares of the norm (or vector) residual of
    :mod:`strapcal.fit.residuals`, iterated to convergence with Levenberg-Marquardt and the
    analytic Jacobian. Residuals are whitened by each segment's standard error. A fit that does not
    converge raises :class:`~strapcal.errors.FitError`; it is never returned.
``paper_one_step``
    Exactly the paper's Eq. (16)-(17): one linearised least-squares step
    ``beta = (X^T X)^-1 X^T Y`` from nominal (all parameters zero), unweighted, for reproduction.
    Far from nominal this single step is biased well beyond the noise floor.

Observability (see :mod:`strapcal.fit.observability`) is analysed before fitting on the idealised
Jacobian; parameters the recording cannot determine are held at nominal (a minimal set is chosen),
and every parameter moved by an unobservable direction is reported with ``value``/``se`` ``None``
and ``observable=False``.

Gyro gauge (Eq. 8): ``M_G^p = R_o^p M_G^o``. A rotation ``R_o^p`` of the whole gyro triad changes
no rate norm, so with the norm residual three angles are fixed by convention: ``M_G^o`` is taken
upper-triangular, i.e. the lower-triangle entries of Eq. (7)'s ``M_g`` -- ``phi_xz`` (row y, col x),
``phi_xy`` (row z, col x) and ``phi_yx`` (row z, col y) -- are held at zero and reported
unobservable. To first order every small-angle ``M_g = I + A`` splits uniquely into a rotation
(skew part) and an upper-triangular remainder, so this gauge loses nothing the norms can see. The
vector residual (commanded rate vectors known in the platform frame, e.g. the spin axis along
gravity as seen by the accelerometer) observes all six angles.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import polars as pl
from numpy.typing import ArrayLike, NDArray

from strapcal.errors import FitError
from strapcal.fit import residuals as res
from strapcal.fit.observability import Observability, analyse_jacobian, choose_fixed
from strapcal.fit.uncertainty import chi2_scale, covariance, norm_sigma, sandwich_covariance
from strapcal.models import ACC_PARAMS, ACC_UOM, GYR_PARAMS, GYR_UOM, acc_forward
from strapcal.schemas import COEFFICIENTS

__all__ = [
    "levenberg_marquardt",
    "MIN_NORM_RATE_DPS",
    "SNAP_COMPONENT",
    "norm_residual_keep",
    "ACC_FIX_PRIORITY",
    "GYR_GAUGE",
    "TriadFit",
    "TriadMethod",
    "fit_acc_triad",
    "fit_gyr_triad",
    "gyr_gauge_equivalent",
    "gravity_from_acc",
]

Array = NDArray[np.float64]
TriadMethod = Literal["triad_lm", "paper_one_step"]

#: Held at zero with the gyro norm residual: the lower triangle of Eq. (7), see module docstring.
GYR_GAUGE = ("phi_xz", "phi_xy", "phi_yx")
#: Order in which unobservable accelerometer parameters are held at nominal.
ACC_FIX_PRIORITY = ACC_PARAMS[0:3] + ACC_PARAMS[9:12] + ACC_PARAMS[6:9] + ACC_PARAMS[3:6]
GYR_FIX_PRIORITY = GYR_GAUGE + ("phi_yz", "phi_zy", "phi_zx") + GYR_PARAMS[9:12] + GYR_PARAMS[6:9]

#: Direction components below this (|angle| < 2.9 deg) are misalignment-sized: snapped to zero
#: for the structural observability analysis of every fit.
SNAP_COMPONENT = 0.05
_DISTINCT_DEG = 5.0  # poses closer than this are the same pose
#: Below this commanded rate (deg/s) a rate plateau carries no scale information for the norm
#: residual of Eq. (15) (the paper's rest plateaus); such plateaus are left out of it.
MIN_NORM_RATE_DPS = 1.0


def norm_residual_keep(w_ref: ArrayLike) -> NDArray[np.bool_]:
    """The plateaus that enter a norm residual: commanded rate at least
    :data:`MIN_NORM_RATE_DPS`."""
    ref = np.asarray(w_ref, dtype=np.float64)
    return np.asarray(np.linalg.norm(ref, axis=1) >= MIN_NORM_RATE_DPS)


@dataclass(frozen=True)
class TriadFit:
    """Result of a triad fit.

    Attributes
    ----------
    sensor, method, residual_kind
        ``"acc"``/``"gyr"``; ``"triad_lm"``/``"paper_one_step"``; ``"norm"``/``"vector"``.
    names
        All 12 parameter names (:data:`~strapcal.models.ACC_PARAMS` or ``GYR_PARAMS``).
    params, se
        Name to value / standard error; ``None`` where the recording cannot determine it.
        A parameter fixed by the caller keeps its given value with ``se`` ``None``.
    observable
        Name to whether the data determine the parameter.
    cov, cov_names
        Covariance of the estimated (observable, not fixed) parameters and their names.
    fixed
        Parameters held at a value: by the caller, by the gauge, or by the observability analysis.
    rank, condition_number
        Of the equilibrated whitened Jacobian at the solution (free parameters).
    residuals_before, residuals_after
        Per segment at nominal and at the solution ((n,) for norm, (n, 3) for vector residuals).
    residual_rms_before, residual_rms_after
        RMS of those.
    chi2_reduced, cov_scaled
        Reduced chi-square of the whitened residuals and whether ``cov`` was scaled by it.
    n_iter, converged
        Iterations (Jacobian evaluations) and convergence; ``converged`` is ``None`` for the
        single linearised step, which is not a minimiser.
    notes
        Observability and method notes, one line each.
    vector
        The full parameter vector used for correcting data (nominal where not determined).
    combinations
        ``(label, value, se)`` of the combinations a confounding leaves determined, e.g.
        ``("b_z + 96.17*S_nl_z", 0.31, 0.002)``.
    """

    sensor: Literal["acc", "gyr"]
    method: str
    residual_kind: Literal["norm", "vector"]
    names: tuple[str, ...]
    params: dict[str, float | None]
    se: dict[str, float | None]
    observable: dict[str, bool]
    cov: Array
    cov_names: tuple[str, ...]
    fixed: dict[str, float]
    rank: int
    condition_number: float
    residuals_before: Array
    residuals_after: Array
    residual_rms_before: float
    residual_rms_after: float
    chi2_reduced: float
    cov_scaled: bool
    n_iter: int
    converged: bool | None
    notes: tuple[str, ...]
    vector: Array
    combinations: tuple[tuple[str, float, float], ...] = field(default=())

    def to_coefficients(
        self,
        *,
        unit: str,
        session: str,
        sensor: str | None = None,
        temp_c: float | None = None,
    ) -> pl.DataFrame:
        """The fit as a COEFFICIENTS frame (one row per parameter, ``uom`` from the models)."""
        uom = ACC_UOM if self.sensor == "acc" else GYR_UOM
        n = len(self.names)
        return pl.DataFrame(
            {
                "unit": [unit] * n,
                "session": [session] * n,
                "sensor": [sensor or self.sensor] * n,
                "method": [self.method] * n,
                "parameter": list(self.names),
                "value": [self.params[p] for p in self.names],
                "se": [self.se[p] for p in self.names],
                "uom": [uom[p] for p in self.names],
                "observable": [self.observable[p] for p in self.names],
                "temp_c": [temp_c] * n,
            },
            schema=COEFFICIENTS,
        )


def gyr_gauge_equivalent(q: ArrayLike) -> Array:
    """The gyro parameters in the norm-residual gauge that give the same rate norms as ``q``.

    Rate norms depend on ``q`` only through the biases and ``K = D M_g^T M_g D`` with
    ``D = diag(1/(1+dS))`` (Eq. 15). Its Cholesky factor ``K = R^T R`` (``R`` upper-triangular,
    positive diagonal) is ``R = U D'`` with ``U`` unit upper-triangular: the gauge of
    :data:`GYR_GAUGE` (``phi_xz = phi_xy = phi_yx = 0``) represents every ``q`` exactly, with
    ``1 + dS' = 1/diag(R)`` and the upper angles read from ``U``. This is the value a norm fit
    estimates.

    Examples
    --------
    >>> import numpy as np
    >>> q = gyr_gauge_equivalent([0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0])
    >>> bool(abs(q[1] + 0.01) < 1e-4 and q[0] == 0.0)
    True
    """
    from strapcal.models import gyr_matrix

    qq = np.asarray(q, dtype=np.float64)
    m = gyr_matrix(*qq[0:6])
    d = np.diag(1.0 / (1.0 + qq[9:12]))
    k = d @ m.T @ m @ d
    r = np.linalg.cholesky(k).T  # upper-triangular, positive diagonal
    diag = np.diag(r)
    u = r / diag[None, :]
    out = qq.copy()
    out[[0, 3, 4]] = 0.0  # phi_xz, phi_xy, phi_yx: the gauge
    out[1] = -u[0, 1]  # M[0,1] = -phi_yz      Eq. (7)
    out[2] = u[0, 2]  # M[0,2] = phi_zy
    out[5] = -u[1, 2]  # M[1,2] = -phi_zx
    out[9:12] = 1.0 / diag - 1.0
    return out


def gravity_from_acc(
    acc_fit: TriadFit, f_o: ArrayLike, sigma: ArrayLike
) -> tuple[Array, Array, Array, Array]:
    """Calibrated gravity during rate plateaus and what :func:`fit_gyr_triad` needs of its errors.

    Parameters
    ----------
    acc_fit
        The accelerometer triad fit defining the platform frame.
    f_o, sigma
        Per-plateau mean per-axis accelerometer outputs [m/s^2] and their standard errors.

    Returns
    -------
    gravity, gravity_sigma, gravity_jac, gravity_param_cov
        Keyword arguments of :func:`fit_gyr_triad` (Jacobian and covariance over the estimated
        accelerometer parameters).
    """
    f = _rows(f_o, "f_o")
    s = _sigma(sigma, f.shape[0], "sigma")
    grav = acc_forward(acc_fit.vector, f)  # Eq. (14)
    idx = [acc_fit.names.index(n) for n in acc_fit.cov_names]
    jac = res.acc_forward_jacobian(acc_fit.vector, f)[:, :, idx]
    return grav, s, jac, np.asarray(acc_fit.cov, dtype=np.float64)


# --------------------------------------------------------------------------- validation


def _rows(x: ArrayLike, name: str) -> Array:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] == 0:
        raise FitError(f"{name} must have shape (n, 3) with n >= 1, got {np.shape(x)}")
    if not np.all(np.isfinite(a)):
        raise FitError(f"{name} contains non-finite values (NaN or inf); drop those segments")
    return a


def _sigma(sigma: ArrayLike, n: int, name: str) -> Array:
    s = np.asarray(sigma, dtype=np.float64)
    s = np.broadcast_to(s, (n, 3)).astype(np.float64) if s.ndim < 2 else s
    if s.shape != (n, 3) or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise FitError(
            f"{name} must be positive finite standard errors of shape ({n}, 3), "
            "e.g. std/sqrt(n_eff) per segment"
        )
    return s


def _distinct(dirs: Array, tol_deg: float = _DISTINCT_DEG) -> int:
    reps: list[Array] = []
    cos_tol = np.cos(np.radians(tol_deg))
    for d in dirs:
        if not any(float(d @ r) > cos_tol for r in reps):
            reps.append(d)
    return len(reps)


def _check_geometry(dirs: Array, *, n_free: int, what: str) -> None:
    n_distinct = _distinct(dirs)
    need = min(6, n_free)
    if n_distinct < need:
        raise FitError(
            f"only {n_distinct} distinct {what} among {len(dirs)} segments (identical poses?); "
            f"the triad fit needs at least {need} (each axis up and down): add poses"
        )
    s = np.linalg.svd(dirs, compute_uv=False)
    if s.size < 3 or s[2] < 0.05 * s[0]:
        raise FitError(
            f"the {what} are coplanar (they span {int(np.sum(s > 0.05 * s[0]))} dimensions); "
            "add poses out of that plane"
        )


def _check_fixed(fixed: Mapping[str, float] | None, names: Sequence[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for k, v in (fixed or {}).items():
        if k not in names:
            raise FitError(f"fixed parameter {k!r} is not one of {', '.join(names)}")
        if not np.isfinite(v):
            raise FitError(f"fixed parameter {k!r} has non-finite value {v!r}")
        out[k] = float(v)
    return out


# --------------------------------------------------------------------------- core


ResidFn = Callable[[Array], Array]
JacFn = Callable[[Array], Array]


def levenberg_marquardt(
    fun: ResidFn, jfun: JacFn, x0: Array, *, what: str, max_iter: int = 500
) -> tuple[Array, int, int]:
    """Minimise ``|fun(x)|^2`` (whitened residuals) from ``x0``: damped Gauss-Newton steps with
    the columns equilibrated (Marquardt's scaling; the parameters' units differ by orders of
    magnitude), solved by least squares on the augmented system, until a step would move no
    parameter by more than 1e-9 of its standard error, or the residual stops falling above
    rounding (the caller checks that the remaining Gauss-Newton step is negligible against the
    uncertainty, and refuses the fit otherwise). Returns ``(x, evaluations, Jacobians)``.

    numpy only: the one-shot command does not pay the import of scipy.optimize (0.3 s).

    Raises
    ------
    FitError
        ``max_iter`` reached.
    """
    x = np.asarray(x0, dtype=np.float64).copy()
    r = fun(x)
    cost = float(r @ r)
    jw = jfun(x)
    nfev, njev = 1, 1
    lam = 1e-4
    for _ in range(max_iter):
        d = np.linalg.norm(jw, axis=0)
        d = np.where(d > 0, d, 1.0)
        js = jw / d
        # the Gauss-Newton step in equilibrated units, where a coordinate's standard error is
        # about 1: converged when it would move nothing by more than 1e-9 of that
        gn = np.linalg.lstsq(js, -r, rcond=None)[0]
        if np.max(np.abs(gn)) < 1e-9:
            return x, nfev, njev
        while True:
            if lam > 0:
                aug = np.vstack([js, np.sqrt(lam) * np.eye(js.shape[1])])
                rhs = np.concatenate([-r, np.zeros(js.shape[1])])
                step = np.linalg.lstsq(aug, rhs, rcond=None)[0]
            else:
                step = gn
            cand = x + step / d
            with np.errstate(over="ignore", invalid="ignore"):  # a trial may overflow: rejected
                r2 = fun(cand)
                c2 = float(r2 @ r2)
            nfev += 1
            if np.isfinite(c2) and c2 <= cost * (1.0 + 1e-12):  # rounding is not an increase
                floor = cost - c2 <= 1e-14 * cost  # no progress left above rounding
                x, r, cost = cand, r2, c2
                jw = jfun(x)
                njev += 1
                if floor:
                    return x, nfev, njev
                lam = lam / 10.0 if lam > 1e-9 else 0.0  # to plain Gauss-Newton near the optimum
                break
            lam = max(lam * 10.0, 1e-9)
            if lam > 1e12:  # no step lowers the residual: a minimum to rounding, or stuck
                return x, nfev, njev
    raise FitError(
        f"{what} did not converge in {max_iter} iterations; check the segment means and the "
        "protocol"
    )


def _solve(
    *,
    sensor: Literal["acc", "gyr"],
    kind: Literal["norm", "vector"],
    names: tuple[str, ...],
    resid: ResidFn,
    jac: JacFn,
    sigma_r: Array,
    ideal_jac: Array,
    priority: Sequence[str],
    gauge: Sequence[str],
    method: TriadMethod,
    p0: ArrayLike | None,
    fixed: dict[str, float],
    unobservable: Literal["fix", "raise"],
    n_rows: int,
    notes: list[str],
    external: tuple[Array, Array] | None = None,
) -> TriadFit:
    """Shared core of the fits. ``external = (dr/de, cov(e))`` adds the effect of uncertain
    external quantities ``e`` (the accelerometer calibration behind vector-residual references)
    to the parameter covariance: ``C += G cov(e) G^T`` with ``G`` the estimator's gain."""
    k = len(names)
    nominal = np.zeros(k)
    held: dict[str, float] = dict(fixed)
    for g in gauge:
        if g not in held:
            held[g] = 0.0
    # structural observability on the idealised Jacobian (module docstring of observability)
    cand = [i for i, n in enumerate(names) if n not in held]
    j_ideal = ideal_jac[:, cand] / sigma_r[:, None]
    cand_names = [names[i] for i in cand]
    obs0: Observability = analyse_jacobian(j_ideal, names=cand_names)
    unobs = set(obs0.unobservable) | {g for g in gauge if g not in fixed}
    if obs0.unobservable and unobservable == "raise":
        raise FitError(
            f"the recording cannot determine {', '.join(obs0.unobservable)} "
            f"({len(cand)} free parameters, rank {obs0.rank} from {n_rows} residuals): "
            "add poses or fix those parameters"
        )
    to_fix = choose_fixed(j_ideal, names=cand_names, priority=priority)
    for n in to_fix:
        held[n] = 0.0
    notes.extend(obs0.notes)
    if to_fix:
        notes.append("held at nominal (not determined): " + ", ".join(to_fix))
    for g in gauge:
        if g not in fixed:
            notes.append(
                f"{g} held at 0: a common rotation of the gyro triad (R_o^p of Eq. 8) "
                "changes no rate norm"
            )
    free = [i for i, n in enumerate(names) if n not in held]
    if not free:
        raise FitError("no free parameter left to fit: every parameter is fixed or unobservable")

    def full(x: Array) -> Array:
        v = nominal.copy()
        for n, val in held.items():
            v[names.index(n)] = val
        v[free] = x
        return v

    x0_full = nominal.copy() if p0 is None else np.asarray(p0, dtype=np.float64).copy()
    if x0_full.shape != (k,) or not np.all(np.isfinite(x0_full)):
        raise FitError(f"p0 must be {k} finite values in the order {', '.join(names)}")
    r_before = resid(full(nominal[free]))

    n_iter: int
    converged: bool | None
    if method == "triad_lm":

        def fun(x: Array) -> Array:
            return resid(full(x)) / sigma_r

        def jfun(x: Array) -> Array:
            return jac(full(x))[:, free] / sigma_r[:, None]

        x, nfev, njev = levenberg_marquardt(fun, jfun, x0_full[free], what=f"{sensor} triad fit")
        # Gauss-Newton step at the solution must be negligible against the uncertainty
        jw = jfun(x)
        step = np.linalg.lstsq(jw, -fun(x), rcond=None)[0]
        se_try = np.sqrt(np.clip(np.diag(covariance(jw)), 0.0, None))
        if not np.all(np.isfinite(x)) or np.any(np.abs(step) > 1e-3 * np.maximum(se_try, 1e-300)):
            raise FitError(
                f"{sensor} triad fit stopped before convergence (remaining Gauss-Newton step "
                f"{float(np.max(np.abs(step) / np.maximum(se_try, 1e-300))):.3g} standard errors); "
                "check the segment means and the protocol"
            )
        n_iter = njev
        converged = True
        cov_free = covariance(jw)
        gain = np.asarray(cov_free @ jw.T / sigma_r[None, :], dtype=np.float64)  # dx/dr
        r_w = fun(x)
        chi2_r, factor, scaled = chi2_scale(r_w, len(free))
        cov_free = cov_free * factor
    else:
        # Eq. (16)-(17): X beta = Y, X the Taylor coefficients of Eq. (14)/(15) at nominal
        xm = jac(full(nominal[free]))[:, free]
        ym = -r_before
        beta = np.linalg.solve(xm.T @ xm, xm.T @ ym)  # Eq. (17)
        x = nominal[free] + beta
        jw = jac(full(x))[:, free] / sigma_r[:, None]
        cov_free = sandwich_covariance(xm, sigma_r)
        gain = np.asarray(np.linalg.solve(xm.T @ xm, xm.T), dtype=np.float64)
        r_w = resid(full(x)) / sigma_r
        chi2_r, _, _ = chi2_scale(r_w, len(free))
        scaled = False
        n_iter = 1
        converged = None
        notes.append("paper_one_step: one linearised step from nominal (Eq. 17), not iterated")
    if external is not None:
        dr_de, cov_e = external
        g_ext = -gain @ dr_de  # dx/de
        cov_free = cov_free + g_ext @ cov_e @ g_ext.T
        notes.append("covariance includes the accelerometer calibration behind the rate directions")
    vec = full(x)
    r_after = resid(vec)
    obs = analyse_jacobian(jw, names=[names[i] for i in free])
    if obs.unobservable:
        unobs |= set(obs.unobservable)
        notes.extend(f"at the solution: {n}" for n in obs.notes)
    se_free = np.sqrt(np.clip(np.diag(cov_free), 0.0, None))
    params: dict[str, float | None] = {}
    se: dict[str, float | None] = {}
    observable: dict[str, bool] = {}
    for i, n in enumerate(names):
        if n in fixed:
            params[n], se[n], observable[n] = fixed[n], None, True
        elif n in unobs:
            params[n], se[n], observable[n] = None, None, False
        else:
            j = free.index(i)
            params[n], se[n], observable[n] = float(x[j]), float(se_free[j]), True
    combos: list[tuple[str, float, float]] = []
    for a, b, c in obs0.confoundings:
        if a in held and b in held:
            continue
        ia, ib = names.index(a), names.index(b)
        if ib in free and ia not in free:
            val = vec[ia] + c * vec[ib]
            s_c = abs(c) * se_free[free.index(ib)]
        elif ia in free and ib not in free:
            val = vec[ia] + c * vec[ib]
            s_c = se_free[free.index(ia)]
        else:
            continue
        label = f"{a} + {c:.6g}*{b}"
        combos.append((label, float(val), float(s_c)))
        notes.append(f"{label} = {val:.6g} +- {s_c:.2g}")
    angle_names = [n for n in names if n.startswith(("theta_", "phi_"))]
    if angle_names and all(n in unobs for n in angle_names):
        notes.append(
            "no misalignment angle is determined: only biases and effective scales are "
            "(e.g. a single-axis rate table, each axis spun about itself, or only up/down poses)"
        )
    keep = [j for j, i in enumerate(free) if names[i] not in unobs]
    shape_after = r_after.reshape(-1, 3) if kind == "vector" else r_after
    shape_before = r_before.reshape(-1, 3) if kind == "vector" else r_before
    return TriadFit(
        sensor=sensor,
        method=method,
        residual_kind=kind,
        names=names,
        params=params,
        se=se,
        observable=observable,
        cov=cov_free[np.ix_(keep, keep)],
        cov_names=tuple(names[free[j]] for j in keep),
        fixed=held,
        rank=obs.rank,
        condition_number=obs.condition_number,
        residuals_before=np.asarray(shape_before, dtype=np.float64),
        residuals_after=np.asarray(shape_after, dtype=np.float64),
        residual_rms_before=float(np.sqrt(np.mean(r_before**2))),
        residual_rms_after=float(np.sqrt(np.mean(r_after**2))),
        chi2_reduced=chi2_r,
        cov_scaled=scaled,
        n_iter=n_iter,
        converged=converged,
        notes=tuple(notes),
        vector=vec,
        combinations=tuple(combos),
    )


# --------------------------------------------------------------------------- public fits


def fit_acc_triad(
    f_o: ArrayLike,
    *,
    sigma: ArrayLike,
    g_local: float,
    method: TriadMethod = "triad_lm",
    p0: ArrayLike | None = None,
    fixed: Mapping[str, float] | None = None,
    g_dir: ArrayLike | None = None,
    unobservable: Literal["fix", "raise"] = "fix",
) -> TriadFit:
    """Fit the accelerometer triad (Eq. 14) to static segment means by the norm residual.

    Parameters
    ----------
    f_o : array_like, shape (n, 3)
        Per-segment mean per-axis outputs ``F_o`` [m/s^2] (Eq. 10 conversion applied).
    sigma : array_like, shape (n, 3)
        Standard errors of those means (``std / sqrt(n_eff)``).
    g_local : float
        Local gravity magnitude [m/s^2] (see :func:`strapcal.fit.gravity.local_gravity`).
    method : {"triad_lm", "paper_one_step"}
        Iterated weighted fit (default) or the paper's single linearised step.
    p0 : array_like, shape (12,), optional
        Starting point of ``triad_lm`` (default nominal, all zero).
    fixed : mapping, optional
        Parameters held at given values (e.g. ``{"S_nl_x": 0.0}``).
    g_dir : array_like, shape (n, 3), optional
        Commanded gravity directions (platform frame) for the structural observability analysis;
        by default the measured directions with misalignment-sized components snapped to zero.
    unobservable : {"fix", "raise"}
        Hold undetermined parameters at nominal and report them (default), or raise.

    Returns
    -------
    TriadFit

    Raises
    ------
    FitError
        Too few, identical or coplanar poses; no convergence; bad shapes.

    Examples
    --------
    >>> import numpy as np
    >>> from strapcal.models import acc_inverse
    >>> d = np.array([[1,0,0],[-1,0,0],[0,1,0],[0,-1,0],[0,0,1],[0,0,-1]], float)
    >>> d = np.vstack([d, [[.7071,.7071,0],[0,.7071,.7071],[.7071,0,.7071],[-.7071,.7071,0],
    ...                    [0,-.7071,.7071],[.7071,0,-.7071]]])
    >>> fit = fit_acc_triad(acc_inverse(np.zeros(12), 9.8 * d / np.linalg.norm(d, axis=1)[:, None]),
    ...                     sigma=np.full((12, 3), 1e-3), g_local=9.8)
    >>> abs(fit.params["b_x"]) < 1e-9
    True
    """
    f = _rows(f_o, "f_o")
    n = f.shape[0]
    s = _sigma(sigma, n, "sigma")
    g = float(g_local)
    if not np.isfinite(g) or g <= 0:
        raise FitError(f"g_local={g_local!r} must be a positive gravity magnitude in m/s^2")
    held = _check_fixed(fixed, ACC_PARAMS)
    nrm = np.linalg.norm(f, axis=1)
    if np.any(nrm < 0.2 * g):
        raise FitError(
            "a static segment reads less than 0.2 g: check the raw units and the acc conversion"
        )
    dirs = f / nrm[:, None]
    if g_dir is not None:
        ref = _rows(g_dir, "g_dir")
        ref = ref / np.linalg.norm(ref, axis=1, keepdims=True)
    else:
        ref = np.where(np.abs(dirs) < SNAP_COMPONENT, 0.0, dirs)
        ref = ref / np.linalg.norm(ref, axis=1, keepdims=True)
    _check_geometry(ref, n_free=12 - len(held), what="static pose directions")
    sigma_r = norm_sigma(f, s)  # sigma_r^2 = sum (F_i/|F|)^2 sigma_i^2
    ideal = res.acc_norm_jacobian(np.zeros(12), g * ref, g)
    return _solve(
        sensor="acc",
        kind="norm",
        names=ACC_PARAMS,
        resid=lambda p: res.acc_norm_residual(p, f, g),
        jac=lambda p: res.acc_norm_jacobian(p, f, g),
        sigma_r=sigma_r,
        ideal_jac=ideal,
        priority=ACC_FIX_PRIORITY,
        gauge=(),
        method=method,
        p0=p0,
        fixed=held,
        unobservable=unobservable,
        n_rows=n,
        notes=[],
    )


def fit_gyr_triad(
    w_o: ArrayLike,
    *,
    sigma: ArrayLike,
    w_ref: ArrayLike,
    gravity: ArrayLike | None = None,
    gravity_sigma: ArrayLike | None = None,
    gravity_jac: ArrayLike | None = None,
    gravity_param_cov: ArrayLike | None = None,
    method: TriadMethod = "triad_lm",
    residual: Literal["norm", "vector", "auto"] = "auto",
    p0: ArrayLike | None = None,
    fixed: Mapping[str, float] | None = None,
    unobservable: Literal["fix", "raise"] = "fix",
) -> TriadFit:
    """Fit the gyro triad (Eq. 15) to rate-plateau means.

    Parameters
    ----------
    w_o : array_like, shape (n, 3)
        Per-plateau mean per-axis outputs ``w_o`` [deg/s] (Eq. 17 conversion applied).
    sigma : array_like, shape (n, 3)
        Standard errors of those means.
    w_ref : array_like, shape (n, 3)
        Commanded rate vectors in the platform frame [deg/s].
    gravity : array_like, shape (n, 3), optional
        Calibrated accelerometer reading (platform frame) during each plateau. Where every spin
        axis is vertical (commanded axis within 10 deg of gravity), the rate directions are taken
        from it and the vector residual is used (``residual="auto"``).
    gravity_sigma : array_like, shape (n, 3), optional
        Standard errors of ``gravity`` (segment means): their effect on the rate directions,
        ``|w| (I - g g^T) sigma_g / |g|`` per component, is added to the vector residual's
        variance.
    gravity_jac, gravity_param_cov : array_like, optional
        ``d gravity / d p_acc`` (n, 3, k) and the covariance (k, k) of the accelerometer
        calibration that produced ``gravity``: its error, common to all plateaus, moves the rate
        directions and is added to the parameter covariance (vector residual).
    residual : {"auto", "norm", "vector"}
        ``"norm"``: ``|w^p| - |w_ref|`` (3 gauge angles unobservable, see module docstring);
        ``"vector"``: ``w^p - w_ref`` (all 6 angles); ``"auto"``: vector when ``gravity`` shows the
        spin axes vertical, else norm.
    method, p0, fixed, unobservable
        As for :func:`fit_acc_triad`.

    Returns
    -------
    TriadFit
    """
    w = _rows(w_o, "w_o")
    n = w.shape[0]
    s = _sigma(sigma, n, "sigma")
    ref = _rows(w_ref, "w_ref")
    if ref.shape[0] != n:
        raise FitError(f"w_ref has {ref.shape[0]} rows but w_o has {n}")
    held = _check_fixed(fixed, GYR_PARAMS)
    notes: list[str] = []
    ref_norm = np.linalg.norm(ref, axis=1)
    vertical = False
    dir_var = np.zeros((n, 3))
    if gravity is not None:
        gv = _rows(gravity, "gravity")
        if gv.shape[0] != n:
            raise FitError(f"gravity has {gv.shape[0]} rows but w_o has {n}")
        gh = gv / np.linalg.norm(gv, axis=1, keepdims=True)
        moving = ref_norm > 0
        cosang = np.abs(np.sum(gh[moving] * ref[moving], axis=1)) / ref_norm[moving]
        vertical = bool(moving.any() and np.all(cosang > np.cos(np.radians(10.0))))
        if vertical:
            sign = np.sign(np.sum(gh * ref, axis=1))
            ref = gh * (sign * ref_norm)[:, None]
            notes.append("rate directions taken from the accelerometer's gravity direction")
            if gravity_sigma is not None:
                gs = _sigma(gravity_sigma, n, "gravity_sigma")
                proj = np.eye(3)[None, :, :] - gh[:, :, None] * gh[:, None, :]
                scale = (ref_norm / np.linalg.norm(gv, axis=1))[:, None]
                dir_var = scale**2 * np.einsum("nij,nj->ni", proj**2, gs**2)
    kind: Literal["norm", "vector"]
    if residual == "auto":
        kind = "vector" if vertical else "norm"
    elif residual in ("norm", "vector"):
        kind = residual
    else:
        raise FitError(f"residual={residual!r} must be 'norm', 'vector' or 'auto'")
    if _distinct_vectors(ref) < 2:
        raise FitError(
            "the rate plateaus all command the same rate vector (a rate table with one rate); "
            "add plateaus at other rates or axes"
        )
    if kind == "norm":
        keep = norm_residual_keep(ref)
        if not np.all(keep):
            notes.append(
                f"{int(np.sum(~keep))} plateaus below {MIN_NORM_RATE_DPS:g} deg/s dropped "
                "(norm residual)"
            )
            w, s, ref, ref_norm = w[keep], s[keep], ref[keep], ref_norm[keep]
    moving = np.linalg.norm(ref, axis=1) > 0
    dirs = ref[moving] / np.linalg.norm(ref[moving], axis=1, keepdims=True)
    gauge = GYR_GAUGE if kind == "norm" else ()
    n_free = 12 - len(held) - len([g for g in gauge if g not in held])
    if dirs.shape[0] == 0:
        raise FitError("every rate plateau commands zero rate; add plateaus with rotation")
    _check_geometry(dirs, n_free=n_free, what="rate axes")
    solve = functools.partial(
        _solve,
        sensor="gyr",
        names=GYR_PARAMS,
        priority=GYR_FIX_PRIORITY,
        method=method,
        p0=p0,
        fixed=held,
        unobservable=unobservable,
        notes=notes,
    )
    if kind == "norm":
        sigma_r = norm_sigma(w, s)
        ideal = res.gyr_norm_jacobian(np.zeros(12), ref, ref_norm)
        return solve(
            kind="norm",
            resid=lambda q: res.gyr_norm_residual(q, w, ref_norm),
            jac=lambda q: res.gyr_norm_jacobian(q, w, ref_norm),
            sigma_r=sigma_r,
            ideal_jac=ideal,
            gauge=gauge,
            n_rows=w.shape[0],
        )
    sigma_v = np.sqrt(s**2 + dir_var).reshape(-1)
    ideal = res.gyr_vector_jacobian(np.zeros(12), ref, ref)
    external = None
    if vertical and gravity_jac is not None and gravity_param_cov is not None:
        gj = np.asarray(gravity_jac, dtype=np.float64)
        ce = np.asarray(gravity_param_cov, dtype=np.float64)
        if gj.ndim != 3 or gj.shape[:2] != (n, 3) or ce.shape != (gj.shape[2], gj.shape[2]):
            raise FitError(
                f"gravity_jac must be (n, 3, k) and gravity_param_cov (k, k), got {gj.shape} "
                f"and {ce.shape}"
            )
        gv_n = np.linalg.norm(gv, axis=1)
        proj = np.eye(3)[None, :, :] - gh[:, :, None] * gh[:, None, :]
        # ref = s |w| g/|g|  ->  d ref = s |w| (I - g g^T) d g / |g|; residual w^p - ref
        sgn = np.sign(np.sum(gh * ref, axis=1)) * ref_norm / gv_n
        d_ref = sgn[:, None, None] * np.einsum("nij,njk->nik", proj, gj)
        external = (-d_ref.reshape(3 * n, -1), ce)
    return solve(
        kind="vector",
        resid=lambda q: res.gyr_vector_residual(q, w, ref),
        jac=lambda q: res.gyr_vector_jacobian(q, w, ref),
        sigma_r=sigma_v,
        ideal_jac=ideal,
        gauge=(),
        n_rows=sigma_v.size,
        external=external,
    )


def _distinct_vectors(v: Array) -> int:
    reps: list[Array] = []
    for x in v:
        scale = max(float(np.linalg.norm(x)), 1.0)
        if not any(float(np.linalg.norm(x - r)) < 0.01 * scale for r in reps):
            reps.append(x)
    return len(reps)
