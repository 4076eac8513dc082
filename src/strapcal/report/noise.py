"""Noise of a static recording for the certificate: Allan deviation and the coefficients on it.

A thin adapter over :mod:`strapcal.noise` (IEEE Std 952-1997 annex C, as used for MEMS gyros and
accelerometers):

- The overlapping Allan deviation ``sigma(tau)`` of each calibrated channel (rate in deg/s,
  specific force in m/s^2) at octave-spaced ``tau`` from the longest accepted static segment
  (:func:`strapcal.noise.allan.overlapping_adev`).
- White noise ``N`` (angle / velocity random walk) and bias instability ``B`` from the weighted
  fit of :func:`strapcal.noise.terms.fit_noise_terms`: ``sigma(tau) = N / sqrt(tau)`` on the
  white line, ``B = sigma_min / 0.664`` on the flicker floor. When the record does not resolve
  the floor, ``B`` is the fit's 95 % upper bound (or, without one, the curve's minimum over
  0.664) and is marked as a bound.

Units here: ``N`` in deg/sqrt(h) (gyro) or m/s/sqrt(h) (accelerometer); ``B`` in deg/h or m/s^2.
The full fit (with ``K`` and every uncertainty, in the input unit) is kept as ``terms``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from strapcal.noise.allan import MIN_SAMPLES, overlapping_adev
from strapcal.noise.terms import FLICKER_FACTOR, NoiseTerms, fit_noise_terms

__all__ = ["FLICKER_FACTOR", "AllanResult", "allan_deviation"]


@dataclass(frozen=True)
class AllanResult:
    """Allan deviation of one channel and the noise coefficients read off it.

    Attributes
    ----------
    channel
        Channel name (``acc_x`` .. ``gyr_z``).
    taus, adev
        Averaging times [s] and overlapping Allan deviation [deg/s or m/s^2].
    random_walk
        ``N``: angle random walk [deg/sqrt(h)] or velocity random walk [m/s/sqrt(h)].
    random_walk_method
        How ``N`` was obtained.
    bias_instability
        ``B`` [deg/h for gyros, m/s^2 for accelerometers].
    bias_instability_tau
        ``tau`` of the minimum [s].
    bias_instability_bound
        True when the record does not resolve the floor (``B`` is an upper bound).
    terms
        The fitted terms in the input unit (deg/s or m/s^2), with uncertainties and notes.
    """

    channel: str
    taus: NDArray[np.float64]
    adev: NDArray[np.float64]
    random_walk: float
    random_walk_method: str
    bias_instability: float
    bias_instability_tau: float
    bias_instability_bound: bool
    terms: NoiseTerms | None = None


def allan_deviation(*, channel: str, values: ArrayLike, rate_hz: float, gyro: bool) -> AllanResult:
    """Overlapping Allan deviation of a static record and its N and B (see module docstring).

    Parameters
    ----------
    channel
        Name of the channel (for the result).
    values
        The calibrated static record: deg/s for a gyro, m/s^2 for an accelerometer.
    rate_hz
        Sample rate [Hz].
    gyro
        True for a gyro channel (``B`` in deg/h), False for an accelerometer.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> r = allan_deviation(channel="gyr_x", values=rng.normal(0, 0.1, 20000), rate_hz=100.0,
    ...                     gyro=True)
    >>> round(r.random_walk / 60 / (0.1 / 10), 1)  # N = sigma / sqrt(rate), in deg/sqrt(s)
    1.0
    """
    y = np.asarray(values, dtype=np.float64)
    if y.ndim != 1 or y.size < MIN_SAMPLES or not np.all(np.isfinite(y)):
        raise ValueError(
            f"{channel}: need at least {MIN_SAMPLES} finite samples for an Allan deviation"
        )
    curve = overlapping_adev(y, rate_hz)
    terms = fit_noise_terms(curve)
    n = terms.noise_density
    if n.value is not None:
        n_rw = n.value
        how = (
            f"weighted fit of the Allan variance from tau = {terms.min_tau_s:.3g} s "
            f"(N = {n.value:.4g} +- {n.se:.2g} per sqrt(s))"
        )
    else:
        n_rw = float(curve.adev[0] * np.sqrt(curve.taus[0]))
        how = "sigma*sqrt(tau) at the shortest tau (no white-noise line resolved)"
    i_min = int(np.argmin(curve.adev))
    b = terms.bias_instability
    if b.value is not None:
        b_val, bound = b.value, False
    else:
        b_val = b.upper if b.upper is not None else float(curve.adev[i_min]) / FLICKER_FACTOR
        bound = True
    tau = terms.bias_instability_tau_s.value
    scale_b = 3600.0 if gyro else 1.0
    return AllanResult(
        channel=channel,
        taus=curve.taus,
        adev=curve.adev,
        random_walk=n_rw * 60.0,  # per sqrt(s) -> per sqrt(h)
        random_walk_method=how,
        bias_instability=b_val * scale_b,
        bias_instability_tau=float(curve.taus[i_min]) if tau is None else tau,
        bias_instability_bound=bound,
        terms=terms,
    )
