"""The sensor models of the reference paper, in one place.

Every fit (nonlinear, one-step, convex) and the simulator use these definitions, so that a
simulated unit is exactly what the fits assume and parameters mean the same everywhere.

Per axis (Eq. 9-10, 16-17)::

    D_out = S_f * F_o / g0 + b          accelerometer, raw (duty cycle), S_f per g
    V_out = S_f * w_o + b               gyro, raw (V), S_f per deg/s

Triads (Eq. 14, 15, with Eq. 6 and 7)::

    F^p = M_a diag(1/(1+dS_a)) (F_o + b_a + S_nl * F_o**2)     F in m/s^2, S_nl in 1/(m/s^2)
    w^p = M_g diag(1/(1+dS_g)) (w_o + b_g)                      w in deg/s

    M_a = [[1, 0, 0], [theta_yz, 1, 0], [-theta_xy, theta_zx, 1]]                 Eq. (6)
    M_g = [[1, -phi_yz, phi_zy], [phi_xz, 1, -phi_zx], [phi_xy, phi_yx, 1]]        Eq. (7)

``F_o``/``w_o`` are the per-axis (nominally converted) outputs, ``F^p``/``w^p`` the calibrated
vector in the platform frame. Parameter vectors follow :data:`ACC_PARAMS` and :data:`GYR_PARAMS`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "ACC_PARAMS",
    "ACC_UOM",
    "G0",
    "GYR_PARAMS",
    "GYR_UOM",
    "acc_forward",
    "acc_inverse",
    "acc_matrix",
    "gyr_forward",
    "gyr_inverse",
    "gyr_matrix",
]

#: Standard gravity, m/s^2 (the nominal conversion of duty cycle per g to m/s^2).
G0 = 9.80665

ACC_PARAMS = (
    "theta_yz",
    "theta_xy",
    "theta_zx",
    "b_x",
    "b_y",
    "b_z",
    "dS_x",
    "dS_y",
    "dS_z",
    "S_nl_x",
    "S_nl_y",
    "S_nl_z",
)
ACC_UOM = {
    "theta_yz": "rad",
    "theta_xy": "rad",
    "theta_zx": "rad",
    "b_x": "m/s^2",
    "b_y": "m/s^2",
    "b_z": "m/s^2",
    "dS_x": "1",
    "dS_y": "1",
    "dS_z": "1",
    "S_nl_x": "s^2/m",
    "S_nl_y": "s^2/m",
    "S_nl_z": "s^2/m",
}

GYR_PARAMS = (
    "phi_xz",
    "phi_yz",
    "phi_zy",
    "phi_xy",
    "phi_yx",
    "phi_zx",
    "b_x",
    "b_y",
    "b_z",
    "dS_x",
    "dS_y",
    "dS_z",
)
GYR_UOM = {
    **{p: "rad" for p in GYR_PARAMS[:6]},
    "b_x": "deg/s",
    "b_y": "deg/s",
    "b_z": "deg/s",
    "dS_x": "1",
    "dS_y": "1",
    "dS_z": "1",
}

Array = NDArray[np.float64]


def acc_matrix(theta_yz: float, theta_xy: float, theta_zx: float) -> Array:
    """Eq. (6): the small-angle transformation from accelerometer to platform axes."""
    return np.array(
        [[1.0, 0.0, 0.0], [theta_yz, 1.0, 0.0], [-theta_xy, theta_zx, 1.0]], dtype=np.float64
    )


def gyr_matrix(
    phi_xz: float, phi_yz: float, phi_zy: float, phi_xy: float, phi_yx: float, phi_zx: float
) -> Array:
    """Eq. (7): the small-angle transformation from gyro to platform axes."""
    return np.array(
        [[1.0, -phi_yz, phi_zy], [phi_xz, 1.0, -phi_zx], [phi_xy, phi_yx, 1.0]], dtype=np.float64
    )


def _split_acc(p: ArrayLike) -> tuple[Array, Array, Array, Array]:
    q = np.asarray(p, dtype=np.float64)
    if q.shape != (12,):
        raise ValueError(f"accelerometer parameter vector must have 12 entries {ACC_PARAMS}")
    return acc_matrix(*q[0:3]), q[3:6], q[6:9], q[9:12]


def _split_gyr(p: ArrayLike) -> tuple[Array, Array, Array]:
    q = np.asarray(p, dtype=np.float64)
    if q.shape != (12,):
        raise ValueError(f"gyro parameter vector must have 12 entries {GYR_PARAMS}")
    return gyr_matrix(*q[0:6]), q[6:9], q[9:12]


def acc_forward(p: ArrayLike, f_o: ArrayLike) -> Array:
    """Eq. (14): calibrated specific force ``F^p`` (n, 3) from per-axis outputs ``F_o`` (n, 3)."""
    m, b, ds, snl = _split_acc(p)
    f = np.asarray(f_o, dtype=np.float64)
    return ((f + b + snl * f * f) / (1.0 + ds)) @ m.T  # Eq. (14)


def acc_inverse(p: ArrayLike, f_p: ArrayLike) -> Array:
    """Invert Eq. (14): per-axis outputs ``F_o`` (n, 3) that produce ``F^p`` (n, 3).

    Solves ``S_nl F_o^2 + F_o + b = u`` per axis with ``u = diag(1+dS) M^-1 F^p``, taking the root
    that tends to ``u - b`` as ``S_nl -> 0`` (numerically stable form).
    """
    m, b, ds, snl = _split_acc(p)
    u = np.linalg.solve(m, np.asarray(f_p, dtype=np.float64).T).T * (1.0 + ds)
    c = u - b
    disc = 1.0 + 4.0 * snl * c
    if np.any(disc < 0):
        raise ValueError("specific force outside the range where the nonlinearity is invertible")
    return 2.0 * c / (1.0 + np.sqrt(disc))


def gyr_forward(p: ArrayLike, w_o: ArrayLike) -> Array:
    """Eq. (15): calibrated rate ``w^p`` (n, 3) [deg/s] from per-axis outputs ``w_o`` (n, 3)."""
    m, b, ds = _split_gyr(p)
    w = np.asarray(w_o, dtype=np.float64)
    return ((w + b) / (1.0 + ds)) @ m.T  # Eq. (15)


def gyr_inverse(p: ArrayLike, w_p: ArrayLike) -> Array:
    """Invert Eq. (15): per-axis outputs ``w_o`` (n, 3) that produce ``w^p`` (n, 3)."""
    m, b, ds = _split_gyr(p)
    u = np.linalg.solve(m, np.asarray(w_p, dtype=np.float64).T).T * (1.0 + ds)
    return u - b
