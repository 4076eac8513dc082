"""Overlapping Allan deviation of a static record, with chi-square confidence intervals.

Definition (IEEE Std 952-1997 annex C, IEEE Std 1554; NIST SP 1065 eq. 11): for a record of
``n`` rate samples ``y_k`` (rate, acceleration: "frequency" data in the time-and-frequency
literature) at interval ``tau0``, the phase (angle, velocity) is ``x_0 = 0``,
``x_{k+1} = x_k + y_k tau0`` (``n + 1`` points) and at ``tau = m tau0``

    sigma^2(tau) = sum_{i=0}^{n-2m} (x_{i+2m} - 2 x_{i+m} + x_i)^2 / (2 tau^2 (n + 1 - 2m)).

Every second difference at one ``tau`` comes from one cumulative sum, so the cost is
``O(n)`` per ``tau`` with no Python loop over samples. The record's mean is removed first
(the deviation does not depend on it, and it keeps the cumulative sum small).

Averaging times: octave spacing ``m = 1, 2, 4, ...`` (``per_octave`` > 1 gives a denser
logarithmic grid), every ``tau`` with at least 3 clusters (``m <= n / 3``).

Equivalent degrees of freedom: the simple approximate formulas for the overlapping Allan
variance of NIST SP 1065 (Riley 2008, table 5, after Howe, Allan and Barnes 1981), chosen per
``tau`` by the dominant noise type read off the curve itself: the local log-log slope of
``sigma`` below -1/4 is white rate noise (alpha = 0, the ``tau^-1/2`` line), above +1/4 rate
random walk (alpha = -2, the ``tau^+1/2`` line), in between flicker (alpha = -1, the floor).
The 68.3 % interval of ``sigma`` is then ``sigma sqrt(edf / chi2_{0.8413}(edf))`` ..
``sigma sqrt(edf / chi2_{0.1587}(edf))`` (NIST SP 1065 section 5.3, chi-square with ``edf``
degrees of freedom).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from strapcal.errors import InputError

__all__ = ["MIN_SAMPLES", "AllanCurve", "edf_overlapping", "overlapping_adev"]

#: Fewest samples for an Allan deviation (one octave of ``tau`` beyond the shortest).
MIN_SAMPLES = 16

#: Local log-log slope of ``sigma`` that separates the noise types of the edf (module docstring).
_SLOPE_SPLIT = 0.25

Array = NDArray[np.float64]


@dataclass(frozen=True)
class AllanCurve:
    """Overlapping Allan deviation of one channel (module docstring).

    Attributes
    ----------
    taus
        Averaging times [s], ascending, at least 3 clusters each.
    adev
        Overlapping Allan deviation, in the unit of the input.
    edf
        Equivalent degrees of freedom of each ``adev`` point.
    lo, hi
        68.3 % (1-sigma) confidence bounds of ``adev`` (chi-square with ``edf`` dof).
    n
        Number of samples of the record.
    rate_hz
        Its sample rate [Hz].
    """

    taus: Array
    adev: Array
    edf: Array
    lo: Array
    hi: Array
    n: int
    rate_hz: float

    @property
    def duration_s(self) -> float:
        """Length of the record [s]."""
        return self.n / self.rate_hz


def edf_overlapping(n_phase: float, m: ArrayLike, alpha: ArrayLike) -> Array:
    """Equivalent degrees of freedom of the overlapping Allan variance (NIST SP 1065 table 5).

    ``n_phase`` is the number of phase points (``n + 1`` for ``n`` rate samples), ``m`` the
    averaging factor and ``alpha`` the exponent of the rate PSD ``S(f) ~ f^alpha``: 0 (white),
    -1 (flicker) or -2 (random walk); broadcast over ``m`` and ``alpha``.

    Examples
    --------
    >>> round(float(edf_overlapping(1001, 1, 0)[0]), 1)  # white: about 3 (N - 1) / (2 m) * 4 / 9
    665.8
    """
    big_n = float(n_phase)
    mm, aa = np.broadcast_arrays(
        np.asarray(m, dtype=np.float64).ravel(), np.asarray(alpha, dtype=np.int64).ravel()
    )
    white = (3.0 * (big_n - 1.0) / (2.0 * mm) - 2.0 * (big_n - 2.0) / big_n) * (
        4.0 * mm**2 / (4.0 * mm**2 + 5.0)
    )
    flicker = np.where(
        mm == 1,
        2.0 * (big_n - 2.0) / (2.3 * big_n - 4.9),
        5.0 * big_n**2 / (4.0 * mm * (big_n + 3.0 * mm)),
    )
    walk = (
        (big_n - 2.0)
        / (mm * (big_n - 3.0) ** 2)
        * ((big_n - 1.0) ** 2 - 3.0 * mm * (big_n - 1.0) + 4.0 * mm**2)
    )
    out = np.select([aa == 0, aa == -1, aa == -2], [white, flicker, walk], np.nan)
    if np.any(np.isnan(out)):
        raise ValueError(f"alpha must be 0, -1 or -2, got {sorted(set(aa.tolist()))}")
    # never more than the number of second differences, never below one
    return np.asarray(np.clip(out, 1.0, big_n - 2.0 * mm), dtype=np.float64)


def _factors(n: int, rate_hz: float, taus: ArrayLike | None, per_octave: int) -> NDArray[np.int64]:
    m_max = n // 3
    if taus is None:
        if not isinstance(per_octave, int) or per_octave < 1:
            raise InputError(f"per_octave must be a whole number >= 1, got {per_octave!r}")
        k_max = int(math.floor(math.log2(m_max) * per_octave + 1e-9))
        m = np.unique(np.round(2.0 ** (np.arange(k_max + 1) / per_octave)).astype(np.int64))
        return m[m <= m_max]
    t = np.atleast_1d(np.asarray(taus, dtype=np.float64))
    if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise InputError(f"taus must be positive finite seconds, got {t.tolist()!r}")
    m = np.unique(np.maximum(np.round(t * rate_hz), 1).astype(np.int64))
    if m[-1] > m_max:
        raise InputError(
            f"tau {m[-1] / rate_hz:g} s needs at least {3 * int(m[-1])} samples "
            f"({3 * m[-1] / rate_hz:g} s, 3 clusters); the record has {n} ({n / rate_hz:g} s)"
        )
    return m


def overlapping_adev(
    values: ArrayLike, rate_hz: float, *, taus: ArrayLike | None = None, per_octave: int = 1
) -> AllanCurve:
    """Overlapping Allan deviation of a static record (module docstring).

    Parameters
    ----------
    values
        The record, one channel, in any unit (the deviation has the same unit).
    rate_hz
        Sample rate [Hz].
    taus
        Averaging times [s], rounded to whole samples; default octave spacing.
    per_octave
        Points per octave of the default grid.

    Raises
    ------
    InputError
        Fewer than :data:`MIN_SAMPLES` samples, non-finite samples or rate, or a ``tau`` the
        record is too short for.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> c = overlapping_adev(rng.normal(0.0, 0.1, 100_000), 100.0, taus=[1.0])
    >>> round(float(c.adev[0]) / (0.1 / 10.0), 1)  # white: sigma / sqrt(m), m = 100
    1.0
    """
    rate = float(rate_hz)
    if not math.isfinite(rate) or rate <= 0:
        raise InputError(f"rate_hz must be a positive finite number of Hz, got {rate_hz!r}")
    y = np.asarray(values, dtype=np.float64)
    if y.ndim != 1:
        raise InputError(f"values must be one channel (1-D), got shape {y.shape}")
    if y.size < MIN_SAMPLES:
        raise InputError(
            f"an Allan deviation needs at least {MIN_SAMPLES} samples "
            f"({MIN_SAMPLES / rate:g} s at {rate:g} Hz), got {y.size}"
        )
    bad = np.flatnonzero(~np.isfinite(y))
    if bad.size:
        raise InputError(
            f"values has {bad.size} non-finite samples (first at index {int(bad[0])}); "
            "drop or interpolate them first"
        )
    n = int(y.size)
    m = _factors(n, rate, taus, per_octave)
    tau0 = 1.0 / rate
    x = np.concatenate(([0.0], np.cumsum((y - y.mean()) * tau0)))
    avar = np.empty(m.size)
    for j, mj in enumerate(m.tolist()):  # a loop over taus only; each is one vector expression
        d = x[2 * mj :] - 2.0 * x[mj:-mj] + x[: -2 * mj]
        avar[j] = float(np.dot(d, d)) / (2.0 * (mj * tau0) ** 2 * d.size)
    t = np.asarray(m * tau0, dtype=np.float64)
    adev = np.sqrt(avar)
    edf = edf_overlapping(n + 1, m, _noise_type(t, adev))
    lo, hi = _interval(adev, edf)
    return AllanCurve(taus=t, adev=adev, edf=edf, lo=lo, hi=hi, n=n, rate_hz=rate)


def _noise_type(taus: Array, adev: Array) -> NDArray[np.int64]:
    """Dominant power-law exponent alpha per tau from the local log-log slope (module docstring)."""
    if taus.size < 2:
        return np.zeros(taus.size, dtype=np.int64)
    positive = np.maximum(adev, np.finfo(float).tiny)
    slope = np.gradient(np.log(positive), np.log(taus))
    return np.where(slope < -_SLOPE_SPLIT, 0, np.where(slope > _SLOPE_SPLIT, -2, -1)).astype(
        np.int64
    )


def _interval(adev: Array, edf: Array) -> tuple[Array, Array]:
    from scipy.stats import chi2

    p = 0.5 * (1.0 + math.erf(1.0 / math.sqrt(2.0)))  # 0.8413: one-sided 1-sigma point
    lo = adev * np.sqrt(edf / chi2.ppf(p, edf))
    hi = adev * np.sqrt(edf / chi2.ppf(1.0 - p, edf))
    return np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
