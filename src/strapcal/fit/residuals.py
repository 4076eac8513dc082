"""Residuals and analytic Jacobians of the triad models (Eq. 14, 15 of the reference paper).

Sign convention, used by every fit: the residual is *model minus reference*,

* accelerometer norm residual ``r_i = |F^p(p; F_o,i)| - |g_local|``       (Eq. 14)
* gyro norm residual          ``r_i = |w^p(q; w_o,i)| - |w_ref,i|``        (Eq. 15)
* gyro vector residual        ``r_i = w^p(q; w_o,i) - w_ref,i``  (3 rows per plateau, row-major)

Parameter vectors follow :data:`strapcal.models.ACC_PARAMS` and :data:`strapcal.models.GYR_PARAMS`;
the forward models are :func:`strapcal.models.acc_forward` and :func:`strapcal.models.gyr_forward`.
Jacobians are exact derivatives of these residuals (checked against finite differences in the tests).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from strapcal.models import acc_forward, acc_matrix, gyr_forward, gyr_matrix

__all__ = [
    "acc_forward_jacobian",
    "acc_norm_jacobian",
    "acc_norm_residual",
    "gyr_forward_jacobian",
    "gyr_norm_jacobian",
    "gyr_norm_residual",
    "gyr_vector_jacobian",
    "gyr_vector_residual",
]

Array = NDArray[np.float64]


def _rows3(x: ArrayLike, name: str) -> Array:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {a.shape}")
    return a


def acc_forward_jacobian(p: ArrayLike, f_o: ArrayLike) -> Array:
    """Jacobian ``dF^p/dp`` of Eq. (14), shape (n, 3, 12).

    Parameters
    ----------
    p : array_like, shape (12,)
        Accelerometer parameters in :data:`strapcal.models.ACC_PARAMS` order.
    f_o : array_like, shape (n, 3)
        Per-axis outputs ``F_o`` [m/s^2].
    """
    q = np.asarray(p, dtype=np.float64)
    f = _rows3(f_o, "f_o")
    m = acc_matrix(*q[0:3])
    b, ds, snl = q[3:6], q[6:9], q[9:12]
    u = f + b + snl * f * f  # Eq. (14), inner bracket
    v = u / (1.0 + ds)
    n = f.shape[0]
    jac = np.zeros((n, 3, 12))
    # angles: M_a = [[1,0,0],[t_yz,1,0],[-t_xy,t_zx,1]]   Eq. (6)
    jac[:, 1, 0] = v[:, 0]
    jac[:, 2, 1] = -v[:, 0]
    jac[:, 2, 2] = v[:, 1]
    for j in range(3):
        col = m[:, j]
        jac[:, :, 3 + j] = col[None, :] / (1.0 + ds[j])
        jac[:, :, 6 + j] = col[None, :] * (-u[:, j] / (1.0 + ds[j]) ** 2)[:, None]
        jac[:, :, 9 + j] = col[None, :] * (f[:, j] ** 2 / (1.0 + ds[j]))[:, None]
    return jac


def acc_norm_residual(p: ArrayLike, f_o: ArrayLike, g_local: float) -> Array:
    """Norm residual ``|F^p(p)| - |g_local|`` per static segment, shape (n,).

    Examples
    --------
    >>> import numpy as np
    >>> acc_norm_residual(np.zeros(12), [[0.0, 0.0, 9.8]], 9.8)
    array([0.])
    """
    f_p = acc_forward(p, _rows3(f_o, "f_o"))  # Eq. (14)
    return np.asarray(np.linalg.norm(f_p, axis=1) - abs(float(g_local)), dtype=np.float64)


def acc_norm_jacobian(p: ArrayLike, f_o: ArrayLike, g_local: float) -> Array:
    """Analytic Jacobian of :func:`acc_norm_residual`, shape (n, 12).

    ``g_local`` does not enter the derivative; it is accepted for a uniform call signature.
    """
    del g_local
    f = _rows3(f_o, "f_o")
    f_p = acc_forward(p, f)
    unit = f_p / np.linalg.norm(f_p, axis=1, keepdims=True)
    return np.asarray(np.einsum("nk,nkj->nj", unit, acc_forward_jacobian(p, f)), dtype=np.float64)


def gyr_forward_jacobian(q: ArrayLike, w_o: ArrayLike) -> Array:
    """Jacobian ``dw^p/dq`` of Eq. (15), shape (n, 3, 12).

    Parameters
    ----------
    q : array_like, shape (12,)
        Gyro parameters in :data:`strapcal.models.GYR_PARAMS` order.
    w_o : array_like, shape (n, 3)
        Per-axis outputs ``w_o`` [deg/s].
    """
    qq = np.asarray(q, dtype=np.float64)
    w = _rows3(w_o, "w_o")
    m = gyr_matrix(*qq[0:6])
    b, ds = qq[6:9], qq[9:12]
    u = w + b  # Eq. (15), inner bracket
    v = u / (1.0 + ds)
    n = w.shape[0]
    jac = np.zeros((n, 3, 12))
    # M_g = [[1,-phi_yz,phi_zy],[phi_xz,1,-phi_zx],[phi_xy,phi_yx,1]]   Eq. (7)
    jac[:, 1, 0] = v[:, 0]  # phi_xz
    jac[:, 0, 1] = -v[:, 1]  # phi_yz
    jac[:, 0, 2] = v[:, 2]  # phi_zy
    jac[:, 2, 3] = v[:, 0]  # phi_xy
    jac[:, 2, 4] = v[:, 1]  # phi_yx
    jac[:, 1, 5] = -v[:, 2]  # phi_zx
    for j in range(3):
        col = m[:, j]
        jac[:, :, 6 + j] = col[None, :] / (1.0 + ds[j])
        jac[:, :, 9 + j] = col[None, :] * (-u[:, j] / (1.0 + ds[j]) ** 2)[:, None]
    return jac


def gyr_norm_residual(q: ArrayLike, w_o: ArrayLike, w_ref_norm: ArrayLike) -> Array:
    """Norm residual ``|w^p(q)| - |w_ref|`` per rate plateau, shape (n,).

    ``w_ref_norm`` is a scalar or an (n,) array of commanded rate magnitudes [deg/s].
    """
    w_p = gyr_forward(q, _rows3(w_o, "w_o"))  # Eq. (15)
    ref = np.abs(np.broadcast_to(np.asarray(w_ref_norm, dtype=np.float64), (w_p.shape[0],)))
    return np.asarray(np.linalg.norm(w_p, axis=1) - ref, dtype=np.float64)


def gyr_norm_jacobian(q: ArrayLike, w_o: ArrayLike, w_ref_norm: ArrayLike) -> Array:
    """Analytic Jacobian of :func:`gyr_norm_residual`, shape (n, 12)."""
    del w_ref_norm
    w = _rows3(w_o, "w_o")
    w_p = gyr_forward(q, w)
    nrm = np.linalg.norm(w_p, axis=1, keepdims=True)
    unit = np.divide(w_p, nrm, out=np.zeros_like(w_p), where=nrm > 0)
    return np.asarray(np.einsum("nk,nkj->nj", unit, gyr_forward_jacobian(q, w)), dtype=np.float64)


def gyr_vector_residual(q: ArrayLike, w_o: ArrayLike, w_ref: ArrayLike) -> Array:
    """Vector residual ``w^p(q) - w_ref`` flattened row-major, shape (3n,).

    Row ``3 i + k`` is axis ``k`` of plateau ``i``; ``w_ref`` (n, 3) is the commanded rate vector
    in the platform frame [deg/s].
    """
    w_p = gyr_forward(q, _rows3(w_o, "w_o"))  # Eq. (15)
    return np.asarray((w_p - _rows3(w_ref, "w_ref")).reshape(-1), dtype=np.float64)


def gyr_vector_jacobian(q: ArrayLike, w_o: ArrayLike, w_ref: ArrayLike) -> Array:
    """Analytic Jacobian of :func:`gyr_vector_residual`, shape (3n, 12)."""
    del w_ref
    jac = gyr_forward_jacobian(q, w_o)
    return np.asarray(jac.reshape(-1, 12), dtype=np.float64)
