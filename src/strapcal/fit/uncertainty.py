"""Honest standard errors of the triad fits.

Segment standard errors
    A segment mean of band-limited noise is not an average of ``n`` independent samples: its
    standard error is ``std / sqrt(n_eff)`` with the autocorrelation-aware ``n_eff`` of the segments
    table (``n_eff_acc``/``n_eff_gyr``), see :func:`segment_standard_errors`.
Norm residual standard errors
    To first order ``sigma_r^2 = sum_i (F_i/|F|)^2 sigma_i^2`` (:func:`norm_sigma`).
Parameter covariance
    ``C = (J_w^T J_w)^-1`` with the whitened Jacobian ``J_w`` at the solution (observable block
    only; :func:`covariance`). The paper's unweighted one-step estimate gets the sandwich
    ``(X^T X)^-1 X^T Sigma X (X^T X)^-1`` (:func:`sandwich_covariance`).
Misfit rule
    With ``dof = m - k > 0`` and reduced chi-square ``chi2_r = sum r_w^2 / dof``: when ``chi2_r``
    exceeds ``1 + 3 sqrt(2/dof)`` (three standard deviations of a chi-square above its mean), the
    model does not explain the scatter and ``C`` is multiplied by ``chi2_r``. ``C`` is never scaled
    down: a fit better than the noise model keeps the noise-model covariance
    (:func:`chi2_scale`).
Model error of the closed forms
    A closed form (Ferraris, the per-axis lines) assumes a geometry: each pose's gravity direction,
    each turn's axis and angle. With the protocol's declared tolerances ``tol`` (standard
    deviations of the assumed-geometry errors ``delta``) the estimate's covariance gains
    ``Sigma_model = J diag(tol^2) J^T``, ``J = d estimate / d delta`` at ``delta = 0`` by central
    differences (:func:`linearised_covariance`, :func:`tilt_directions`). The misfit rule then
    compares the method's residual with its noise + model-error budget: the residual is whitened
    by its own linearised covariance (rank-revealing, so residuals that the estimate has already
    absorbed count as lost degrees of freedom) and :func:`chi2_scale` decides
    (:func:`residual_misfit`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Misfit",
    "chi2_scale",
    "covariance",
    "linearised_covariance",
    "norm_sigma",
    "residual_misfit",
    "sandwich_covariance",
    "segment_standard_errors",
    "tilt_directions",
]

Array = NDArray[np.float64]


def segment_standard_errors(std: ArrayLike, n_eff: ArrayLike) -> Array:
    """Standard errors of segment means, ``std / sqrt(n_eff)`` (broadcast; n_eff clipped to >= 1)."""
    s = np.asarray(std, dtype=np.float64)
    n = np.maximum(np.asarray(n_eff, dtype=np.float64), 1.0)
    if s.ndim == 2 and n.ndim == 1:
        n = n[:, None]
    return np.asarray(s / np.sqrt(n), dtype=np.float64)


def norm_sigma(vec: ArrayLike, sigma: ArrayLike) -> Array:
    """First-order standard error of ``|v|`` per row: ``sqrt(sum_i (v_i/|v|)^2 sigma_i^2)``."""
    v = np.asarray(vec, dtype=np.float64)
    s = np.asarray(sigma, dtype=np.float64)
    nrm = np.linalg.norm(v, axis=1, keepdims=True)
    u = np.divide(v, nrm, out=np.full_like(v, 1.0 / np.sqrt(3.0)), where=nrm > 0)
    return np.asarray(np.sqrt(np.sum((u * s) ** 2, axis=1)), dtype=np.float64)


def covariance(jac_w: ArrayLike) -> Array:
    """``(J_w^T J_w)^-1`` of a full-column-rank whitened Jacobian (pseudo-inverse for safety)."""
    j = np.asarray(jac_w, dtype=np.float64)
    return np.asarray(np.linalg.pinv(j.T @ j, rcond=1e-15, hermitian=True), dtype=np.float64)


def sandwich_covariance(x: ArrayLike, sigma_r: ArrayLike) -> Array:
    """Covariance of the unweighted estimate ``(X^T X)^-1 X^T Y`` when ``cov(Y) = diag(sigma_r^2)``."""
    xx = np.asarray(x, dtype=np.float64)
    s = np.asarray(sigma_r, dtype=np.float64)
    a = np.linalg.pinv(xx.T @ xx, hermitian=True)
    meat = xx.T @ (xx * (s**2)[:, None])
    return np.asarray(a @ meat @ a, dtype=np.float64)


def chi2_scale(r_w: ArrayLike, n_params: int) -> tuple[float, float, bool]:
    """Reduced chi-square, the factor applied to the covariance, and whether it was applied.

    Examples
    --------
    >>> chi2_scale([3.0, -3.0, 3.0, -3.0], 1)
    (12.0, 12.0, True)
    """
    r = np.asarray(r_w, dtype=np.float64)
    dof = r.size - n_params
    if dof <= 0:
        return float("nan"), 1.0, False
    chi2_r = float(np.sum(r**2) / dof)
    if chi2_r > 1.0 + 3.0 * np.sqrt(2.0 / dof):
        return chi2_r, chi2_r, True
    return chi2_r, 1.0, False


def linearised_covariance(
    fn: Callable[[Array], Array], x0: ArrayLike, variance: ArrayLike, *, step: ArrayLike
) -> tuple[Array, Array]:
    """``(J, J diag(variance) J^T)`` of ``fn`` at ``x0``, ``J`` by central differences.

    ``variance`` is that of each independent input (noise of a mean, or the square of a declared
    tolerance of an assumed geometry); ``step`` the difference step per input (scalar or vector).

    Examples
    --------
    >>> j, c = linearised_covariance(lambda v: np.array([2.0 * v[0] + v[1]]), [1.0, 0.0],
    ...                              [1.0, 4.0], step=1e-3)
    >>> round(float(c[0, 0]), 9)
    8.0
    """
    x = np.asarray(x0, dtype=np.float64)
    var = np.broadcast_to(np.asarray(variance, dtype=np.float64), x.shape)
    h = np.broadcast_to(np.asarray(step, dtype=np.float64), x.shape)
    cols = []
    for j in range(x.size):
        e = np.zeros(x.size)
        e[j] = h[j]
        cols.append((np.asarray(fn(x + e)) - np.asarray(fn(x - e))) / (2.0 * h[j]))
    jac = np.column_stack(cols) if cols else np.zeros((0, 0))
    return jac, np.asarray((jac * var[None, :]) @ jac.T, dtype=np.float64)


def tilt_directions(direction: ArrayLike, tilt: ArrayLike) -> Array:
    """Unit vectors ``direction`` (n, 3) tilted by two small angles each (``tilt`` (n, 2), rad)
    about two orthonormal axes perpendicular to it: the assumed pose or turn-axis directions a
    closed form differentiates against."""
    d = np.atleast_2d(np.asarray(direction, dtype=np.float64))
    t = np.atleast_2d(np.asarray(tilt, dtype=np.float64))
    v = d / np.linalg.norm(d, axis=1, keepdims=True)
    helper = np.eye(3)[np.argmin(np.abs(v), axis=1)]
    p1 = np.cross(v, helper)
    p1 /= np.linalg.norm(p1, axis=1, keepdims=True)
    p2 = np.cross(v, p1)
    w = v + t[:, :1] * p1 + t[:, 1:2] * p2
    return np.asarray(w / np.linalg.norm(w, axis=1, keepdims=True), dtype=np.float64)


@dataclass(frozen=True)
class Misfit:
    """Outcome of the misfit rule for one residual: reduced chi-square against the noise +
    model-error budget, its degrees of freedom, the covariance factor and whether it applied."""

    residual: str
    chi2_reduced: float
    dof: int
    factor: float
    inflated: bool

    def note(self) -> str:
        """One line for a result's notes (what a certificate states)."""
        if self.dof <= 0:
            return f"misfit: {self.residual} has no degrees of freedom; only the declared tolerance applies"
        verdict = (
            f"beyond its noise + model-error budget: se inflated x{np.sqrt(self.factor):.3g}"
            if self.inflated
            else "within its noise + model-error budget"
        )
        return (
            f"misfit: {self.residual} chi2_red {self.chi2_reduced:.3g} ({self.dof} dof), {verdict}"
        )


def residual_misfit(residual: ArrayLike, residual_cov: ArrayLike, *, dof: int, name: str) -> Misfit:
    """The misfit rule (:func:`chi2_scale`) for a residual with a full covariance.

    ``residual_cov`` is the residual's own linearised covariance under the noise + model-error
    budget (after estimation: the directions the estimate absorbed have none). ``dof`` is the
    method's degrees of freedom, the number of independent residual directions to first order
    (e.g. ``m - 2`` for a straight line through ``m`` points); the residual is whitened along the
    ``dof`` directions of largest budget and judged by :func:`chi2_scale` with no further
    parameters. Directions beyond ``dof`` carry only effects of higher order than the
    linearisation, whose tiny budget would turn them into spurious misfit.

    Examples
    --------
    >>> residual_misfit([3.0, -3.0], np.eye(2), dof=2, name="r").inflated
    True
    """
    r = np.asarray(residual, dtype=np.float64).reshape(-1)
    c = np.asarray(residual_cov, dtype=np.float64)
    lam, vec = np.linalg.eigh(0.5 * (c + c.T))
    keep = np.zeros(lam.size, dtype=bool)
    if dof > 0:
        keep[np.argsort(lam)[::-1][: min(dof, lam.size)]] = True
    keep &= lam > 0
    r_w = (vec[:, keep].T @ r) / np.sqrt(lam[keep])
    chi2_r, factor, applied = chi2_scale(r_w, 0)
    return Misfit(
        residual=name, chi2_reduced=chi2_r, dof=int(keep.sum()), factor=factor, inflated=applied
    )
