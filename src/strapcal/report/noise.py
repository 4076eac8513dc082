"""Noise of a static recording: overlapping Allan deviation and the coefficients read off it.

Method (IEEE Std 952-1997, annex C, as used for MEMS gyros and accelerometers):

- The overlapping Allan deviation ``sigma(tau)`` of each calibrated channel (rate in deg/s,
  specific force in m/s^2) is computed with :func:`allantools.oadev` at octave-spaced ``tau``,
  from the longest accepted static segment.
- Angle / velocity random walk ``N``: white rate (or acceleration) noise gives a ``tau^-1/2``
  line, ``sigma(tau) = N / sqrt(tau)``, so ``N = sigma(tau) sqrt(tau)`` read at ``tau = 1 s`` of
  that line. It is taken as the median of ``sigma sqrt(tau)`` over the points where the local
  log-log slope is within ``-0.5 +- 0.25`` (before the curve's minimum); when no point qualifies
  the shortest ``tau`` is used and the method says so.
- Bias instability ``B``: the flat flicker floor, ``B = min sigma / 0.664``. When the curve is
  still falling at the longest ``tau`` the floor was not reached and ``B`` is an upper bound.

Units: ``N`` in deg/sqrt(h) (gyro) or m/s/sqrt(h) (accelerometer); ``B`` in deg/h or m/s^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["AllanResult", "allan_deviation"]

#: sigma_min / B for flicker (bias instability) noise, IEEE Std 952 annex C.
FLICKER_FACTOR = 0.664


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
        How ``N`` was read (slope fit or shortest tau).
    bias_instability
        ``B`` [deg/h for gyros, m/s^2 for accelerometers].
    bias_instability_tau
        ``tau`` of the minimum [s].
    bias_instability_bound
        True when the curve is still falling at the longest tau (``B`` is an upper bound).
    """

    channel: str
    taus: NDArray[np.float64]
    adev: NDArray[np.float64]
    random_walk: float
    random_walk_method: str
    bias_instability: float
    bias_instability_tau: float
    bias_instability_bound: bool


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
    if y.ndim != 1 or y.size < 16 or not np.all(np.isfinite(y)):
        raise ValueError(f"{channel}: need at least 16 finite samples for an Allan deviation")
    n = y.size
    tau0 = 1.0 / rate_hz
    m = 2 ** np.arange(0, int(math.floor(math.log2(n / 3))) + 1)  # octave spacing, >= 3 clusters
    taus_in = m * tau0
    import allantools  # imported here: it pulls in scipy.stats and costs about 1 s

    taus, adev, _, _ = allantools.oadev(y, rate=rate_hz, data_type="freq", taus=taus_in)
    taus = np.asarray(taus, dtype=np.float64)
    adev = np.asarray(adev, dtype=np.float64)
    i_min = int(np.argmin(adev))
    # random walk: points on the -1/2 slope before the minimum
    lt, la = np.log10(taus), np.log10(adev)
    slope = np.gradient(la, lt) if taus.size >= 2 else np.array([-0.5])
    on_line = (np.abs(slope + 0.5) <= 0.25) & (np.arange(taus.size) <= max(i_min, 0))
    if np.any(on_line):
        n_rw = float(np.median(adev[on_line] * np.sqrt(taus[on_line])))
        how = f"median of sigma*sqrt(tau) on the -1/2 slope ({int(on_line.sum())} taus)"
    else:
        n_rw = float(adev[0] * math.sqrt(taus[0]))
        how = "sigma*sqrt(tau) at the shortest tau (no -1/2 slope region)"
    scale_b = 3600.0 if gyro else 1.0
    return AllanResult(
        channel=channel,
        taus=taus,
        adev=adev,
        random_walk=n_rw * 60.0,  # per sqrt(s) -> per sqrt(h)
        random_walk_method=how,
        bias_instability=float(adev[i_min]) / FLICKER_FACTOR * scale_b,
        bias_instability_tau=float(taus[i_min]),
        bias_instability_bound=i_min == taus.size - 1,
    )
