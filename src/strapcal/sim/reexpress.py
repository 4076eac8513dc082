"""The simulator's truth re-expressed in the basis a fit estimates.

A unit's truth (:class:`strapcal.sim.UnitTruth`) defines the triad parameters of Eq. (14) and
(15) on per-axis outputs converted with the *true* per-axis conversion (Eq. 10, 17). A triad fit
converts raw data with another one (its ``fit.axis`` estimates or the nominal datasheet values),
and a gyro norm fit estimates the gauge-equivalent parameters (Eq. 8, ``phi_xz = phi_xy =
phi_yx = 0``). This module gives the values each fit should recover, exactly:

:func:`reexpress_acc`, :func:`reexpress_gyr`
    The triad parameters for another per-axis conversion (see
    :func:`strapcal.sim.equivalent_triad`, which applies them to a :class:`UnitTruth`).
:func:`gyr_in_gauge`
    The gyro parameters in the gauge of the fit's residual (``"norm"`` or ``"vector"``).
:func:`axis_line`
    The per-axis straight line ``raw = S_f x + b`` (Eq. 9, 16) a sweep fit converges to: the
    weighted least-squares line through the noise-free readings at the commanded inputs.

All functions are pure (numpy in, numpy out) and evaluate the truth at one temperature.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from strapcal.errors import InputError
from strapcal.fit.triad import gyr_gauge_equivalent
from strapcal.models import G0, acc_inverse, gyr_inverse

__all__ = [
    "GyrGauge",
    "axis_line",
    "gyr_in_gauge",
    "noise_free_raw",
    "reexpress_acc",
    "reexpress_gyr",
]

Array = NDArray[np.float64]
#: The gauge of a gyro fit: ``norm`` (Eq. 8 gauge angles held at zero) or ``vector`` (none).
GyrGauge = Literal["norm", "vector"]


def _vec3(x: ArrayLike, name: str) -> Array:
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.size != 3 or not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be 3 finite numbers (x, y, z), got {x!r}")
    return a


def _params12(p: ArrayLike, name: str) -> Array:
    a = np.asarray(p, dtype=np.float64).reshape(-1)
    if a.size != 12 or not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be 12 finite triad parameters, got {p!r}")
    return a


def _conversions(
    sf_true: ArrayLike, braw_true: ArrayLike, sf: ArrayLike, braw: ArrayLike
) -> tuple[Array, Array, Array, Array]:
    """The true and the used per-axis conversions as 3-vectors, checked for a zero scale."""
    s0, b0 = _vec3(sf_true, "sf_true"), _vec3(braw_true, "braw_true")
    s1, b1 = _vec3(sf, "sf"), _vec3(braw, "braw")
    if np.any(s0 == 0) or np.any(s1 == 0):
        raise InputError(f"a per-axis scale S_f is zero (true {s0.tolist()}, used {s1.tolist()})")
    return s0, b0, s1, b1


def reexpress_acc(
    p: ArrayLike,
    *,
    sf_true: ArrayLike,
    braw_true: ArrayLike,
    sf: ArrayLike,
    braw: ArrayLike,
) -> Array:
    """Accelerometer triad parameters (Eq. 14) for outputs converted with ``(sf, braw)``.

    Parameters
    ----------
    p
        The 12 parameters (:data:`strapcal.models.ACC_PARAMS`) on outputs converted with the
        true conversion ``(sf_true, braw_true)`` (``S_f`` per g, ``b`` in raw units).
    sf_true, braw_true, sf, braw
        True and used per-axis conversions, ``F_o = g0 (D - b) / S_f`` (Eq. 10).

    Returns
    -------
    numpy.ndarray
        The 12 parameters that give the same ``F^p`` from the other conversion. With
        ``F_o = a F_o' + c`` (``a = S_f'/S_f``, ``c = g0 (b' - b)/S_f``)::

            1 + dS' = (1 + dS) / (a (1 + 2 S_nl c))
            b'      = (S_nl c^2 + c + b_a) / (a (1 + 2 S_nl c))
            S_nl'   = S_nl a^2 / (a (1 + 2 S_nl c))

        and the angles are unchanged.

    Examples
    --------
    >>> p = [0.0] * 3 + [0.1, 0.0, 0.0] + [0.0] * 6
    >>> q = reexpress_acc(p, sf_true=[0.125] * 3, braw_true=[0.5] * 3, sf=[0.125] * 3,
    ...                   braw=[0.5 + 0.125 / 9.80665, 0.5, 0.5])
    >>> round(float(q[3]), 12)
    1.1
    """
    pp = _params12(p, "acc params")
    s0, b0, s1, b1 = _conversions(sf_true, braw_true, sf, braw)
    a = s1 / s0
    c = G0 * (b1 - b0) / s0  # Eq. (10) of both conversions
    b_a, ds, snl = pp[3:6], pp[6:9], pp[9:12]
    denom = a * (1.0 + 2.0 * snl * c)
    out = pp.copy()
    out[3:6] = (snl * c * c + c + b_a) / denom  # Eq. (14) re-expressed
    out[6:9] = (1.0 + ds) / denom - 1.0
    out[9:12] = snl * a * a / denom
    return out


def reexpress_gyr(
    q: ArrayLike,
    *,
    sf_true: ArrayLike,
    braw_true: ArrayLike,
    sf: ArrayLike,
    braw: ArrayLike,
) -> Array:
    """Gyro triad parameters (Eq. 15) for outputs converted with ``(sf, braw)``.

    With ``w_o = a w_o' + c`` (``a = S_f'/S_f``, ``c = (b' - b)/S_f``, Eq. 17):
    ``1 + dS' = (1 + dS)/a`` and ``b' = (b_g + c)/a``; the angles are unchanged.

    Examples
    --------
    >>> q = reexpress_gyr([0.0] * 12, sf_true=[0.0125] * 3, braw_true=[2.5] * 3,
    ...                   sf=[0.0125] * 3, braw=[2.5125, 2.5, 2.5])
    >>> round(float(q[6]), 12)
    1.0
    """
    qq = _params12(q, "gyr params")
    s0, b0, s1, b1 = _conversions(sf_true, braw_true, sf, braw)
    a = s1 / s0
    c = (b1 - b0) / s0  # Eq. (17) of both conversions
    out = qq.copy()
    out[6:9] = (qq[6:9] + c) / a  # Eq. (15) re-expressed
    out[9:12] = (1.0 + qq[9:12]) / a - 1.0
    return out


def gyr_in_gauge(q: ArrayLike, *, gauge: GyrGauge) -> Array:
    """The gyro parameters as a fit with residual ``gauge`` estimates them.

    ``"vector"`` sees all six angles (the platform frame is fixed by the commanded rate vectors),
    so ``q`` is returned unchanged; ``"norm"`` sees rate norms only, and the Eq. (8) gauge
    representative is :func:`strapcal.fit.triad.gyr_gauge_equivalent`.
    """
    qq = _params12(q, "gyr params")
    if gauge == "vector":
        return qq
    if gauge == "norm":
        return gyr_gauge_equivalent(qq)
    raise InputError(f"gyro gauge must be 'norm' or 'vector', got {gauge!r}")


def noise_free_raw(
    sensor: Literal["acc", "gyr"],
    params: ArrayLike,
    *,
    sf: ArrayLike,
    braw: ArrayLike,
    inputs: ArrayLike,
) -> Array:
    """Noise-free raw readings (n, 3) at platform-frame inputs (n, 3).

    ``inputs`` is the specific force [m/s^2] (acc) or the rate [deg/s] (gyr); the triad model is
    inverted (Eq. 14 / 15) and the true per-axis conversion applied (Eq. 9 / 16).
    """
    x = np.asarray(inputs, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise InputError(f"inputs must have shape (n, 3), got {x.shape}")
    s, b = _vec3(sf, "sf"), _vec3(braw, "braw")
    if sensor == "acc":
        f_o = acc_inverse(_params12(params, "acc params"), x)  # Eq. (14) inverted
        return s[None, :] * f_o / G0 + b[None, :]  # Eq. (9)
    if sensor == "gyr":
        w_o = gyr_inverse(_params12(params, "gyr params"), x)  # Eq. (15) inverted
        return s[None, :] * w_o + b[None, :]  # Eq. (16)
    raise InputError(f"sensor must be 'acc' or 'gyr', got {sensor!r}")


def axis_line(
    x: ArrayLike, y: ArrayLike, *, weights: ArrayLike | None = None
) -> tuple[float, float]:
    """Weighted least-squares line ``y = S_f x + b`` (Eq. 9 / 16): ``(S_f, b)``.

    With the noise-free readings as ``y`` and the weights a sweep fit uses, this is the value
    that fit converges to (its estimator is linear in ``y``).

    Examples
    --------
    >>> axis_line([-1.0, 0.0, 1.0], [0.375, 0.5, 0.625])
    (0.125, 0.5)
    """
    xx = np.asarray(x, dtype=np.float64).reshape(-1)
    yy = np.asarray(y, dtype=np.float64).reshape(-1)
    if xx.size != yy.size or np.unique(xx).size < 2:
        raise InputError(
            f"a line needs matching x and y with at least 2 distinct inputs, got {xx.size} "
            f"inputs ({np.unique(xx).size} distinct) and {yy.size} readings"
        )
    w = np.ones_like(xx) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.size != xx.size or not np.all(np.isfinite(w)) or np.any(w <= 0):
        w = np.ones_like(xx)
    xc = float(np.sum(w * xx) / np.sum(w))
    yc = float(np.sum(w * yy) / np.sum(w))
    s_f = float(np.sum(w * (xx - xc) * (yy - yc)) / np.sum(w * (xx - xc) ** 2))
    return s_f, yc - s_f * xc
