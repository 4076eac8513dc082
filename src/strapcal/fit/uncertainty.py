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
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "chi2_scale",
    "covariance",
    "norm_sigma",
    "sandwich_covariance",
    "segment_standard_errors",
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
