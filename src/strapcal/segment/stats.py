"""Moving statistics and effective sample counts of band-limited noise.

Segment means of low-passed sensor noise are not averages of independent samples. For a
stationary series with autocorrelation ``rho_k`` the variance of the mean of ``n`` samples is
``sigma^2 / n_eff`` with::

    n_eff = n / tau,      tau = 1 + 2 * sum_{k>=1} rho_k        (integrated autocorrelation time)

For a first-order low-pass of white noise with corner ``f_c`` sampled at ``f_s`` (an AR(1) process
with ``phi = exp(-2 pi f_c / f_s)``), ``tau = (1 + phi) / (1 - phi)`` and ``n_eff`` per second tends
to ``pi f_c`` (about 157 per second for a 50 Hz ADXL202 output filter), not ``f_s``.

Two estimators of ``tau`` from a segment's own data are offered:

``"ips"``
    Geyer's initial positive sequence: sums of adjacent autocorrelation pairs
    ``Gamma_m = rho_2m + rho_2m+1`` are added while positive (and made non-increasing), which
    adapts to any spectrum without a model.
``"ar1"``
    A fitted AR(1): ``phi = rho_1``, ``tau = (1 + phi) / (1 - phi)``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "NEffMethod",
    "autocorrelation",
    "effective_sample_size",
    "effective_sample_sizes",
    "integrated_autocorrelation_time",
    "moving_mean_var",
]

Array = NDArray[np.float64]
NEffMethod = Literal["ips", "ar1"]


def moving_mean_var(x: ArrayLike, *, window: int) -> tuple[Array, Array]:
    """Centred moving mean and (population) variance over ``window`` samples, per column.

    Cumulative sums make the cost O(n) whatever the window. Near the ends, where a centred
    window does not fit, the nearest full window is used.

    Parameters
    ----------
    x
        Samples, shape ``(n,)`` or ``(n, k)``.
    window
        Window length in samples (``2 <= window``; clipped to ``n``).

    Returns
    -------
    mean, var
        Arrays of the shape of ``x``.

    Examples
    --------
    >>> m, v = moving_mean_var([0.0, 0.0, 1.0, 1.0], window=2)
    >>> v.tolist()
    [0.0, 0.0, 0.25, 0.0]
    """
    a = np.asarray(x, dtype=np.float64)
    one_d = a.ndim == 1
    a2 = a[:, None] if one_d else a
    n = a2.shape[0]
    w = int(max(1, min(window, n)))
    ref = a2.mean(axis=0) if n else np.zeros(a2.shape[1])
    d = a2 - ref  # reduces cancellation in the cumulative sums
    c1 = np.concatenate([np.zeros((1, d.shape[1])), np.cumsum(d, axis=0)])
    c2 = np.concatenate([np.zeros((1, d.shape[1])), np.cumsum(d * d, axis=0)])
    s1 = (c1[w:] - c1[:-w]) / w  # windows starting at 0 .. n - w
    s2 = (c2[w:] - c2[:-w]) / w
    lead = w // 2  # centred: the window of sample j starts at j - w // 2 (clipped at the ends)
    pad = ((lead, n - s1.shape[0] - lead), (0, 0))
    s1 = np.pad(s1, pad, mode="edge")
    s2 = np.pad(s2, pad, mode="edge")
    var = np.maximum(s2 - s1 * s1, 0.0)
    mean = s1 + ref
    if one_d:
        return mean[:, 0], var[:, 0]
    return mean, var


def autocorrelation(x: ArrayLike) -> Array:
    """Sample autocorrelation ``rho_k`` (biased estimator, ``rho_0 = 1``) via FFT.

    ``x`` of shape ``(n,)`` or ``(n, k)`` (one series per column). A constant series (zero
    variance) returns ``[1, 0, 0, ...]``.
    """
    a = np.asarray(x, dtype=np.float64)
    one_d = a.ndim == 1
    a2 = a[:, None] if one_d else a
    n = a2.shape[0]
    if n == 0:
        return np.zeros(a.shape)
    d = a2 - a2.mean(axis=0)
    c0 = np.sum(d * d, axis=0)
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    f = np.fft.rfft(d, nfft, axis=0)
    acov = np.fft.irfft(f * np.conj(f), nfft, axis=0)[:n]
    flat = ~(np.isfinite(c0) & (c0 > 0.0))
    rho = acov / np.where(flat, 1.0, c0)
    rho[:, flat] = 0.0
    rho[0, flat] = 1.0
    return rho[:, 0] if one_d else rho


def integrated_autocorrelation_time(x: ArrayLike, *, method: NEffMethod = "ips") -> float:
    """``tau = 1 + 2 sum_k rho_k`` estimated from the series itself (see module docstring).

    Returns 1 for constant or very short series; never less than ``1 / n``.
    """
    a = np.asarray(x, dtype=np.float64)
    n = a.size
    if n < 4:
        return 1.0
    return _tau_from_rho(autocorrelation(a), method=method)


def _tau_from_rho(rho: Array, *, method: NEffMethod) -> float:
    n = rho.size
    if method == "ar1":
        phi = float(np.clip(rho[1], -0.999, 0.999))
        tau = (1.0 + phi) / (1.0 - phi)
    elif method == "ips":
        m = n // 2
        gamma = rho[0 : 2 * m : 2] + rho[1 : 2 * m : 2]  # Gamma_m = rho_2m + rho_2m+1
        nonpos = np.flatnonzero(gamma <= 0.0)
        stop = int(nonpos[0]) if nonpos.size else gamma.size
        g = np.minimum.accumulate(gamma[:stop]) if stop else gamma[:0]
        tau = -1.0 + 2.0 * float(g.sum())  # tau = -rho_0 + 2 sum_m Gamma_m
    else:
        raise ValueError(f"unknown n_eff method {method!r}; use 'ips' or 'ar1'")
    return float(max(tau, 1.0 / n))


def effective_sample_sizes(x: ArrayLike, *, method: NEffMethod = "ips") -> Array:
    """:func:`effective_sample_size` of each column of ``x`` (n, k), batched (one FFT)."""
    a = np.asarray(x, dtype=np.float64)
    n, k = a.shape
    if n < 4:
        return np.full(k, float(n))
    rho = autocorrelation(a)
    if method == "ar1":
        phi = np.clip(rho[1], -0.999, 0.999)
        tau = (1.0 + phi) / (1.0 - phi)
    elif method == "ips":
        m = n // 2
        gamma = rho[0 : 2 * m : 2] + rho[1 : 2 * m : 2]  # Gamma_m = rho_2m + rho_2m+1
        nonpos = gamma <= 0.0
        stop = np.where(nonpos.any(axis=0), np.argmax(nonpos, axis=0), m)
        g = np.minimum.accumulate(gamma, axis=0)  # initial monotone sequence
        keep = np.arange(m)[:, None] < stop[None, :]
        tau = -1.0 + 2.0 * np.sum(np.where(keep, g, 0.0), axis=0)
    else:
        raise ValueError(f"unknown n_eff method {method!r}; use 'ips' or 'ar1'")
    tau = np.maximum(tau, 1.0 / n)
    return np.clip(n / tau, 1.0, float(n))


def effective_sample_size(x: ArrayLike, *, method: NEffMethod = "ips") -> float:
    """Effective number of independent samples ``n_eff = n / tau`` of a segment mean.

    Capped at ``n`` (no credit is taken for negative correlation) and at least 1.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> 900 < effective_sample_size(rng.standard_normal(1000)) <= 1000
    True
    """
    a = np.asarray(x, dtype=np.float64)
    n = a.size
    if n == 0:
        return 0.0
    tau = integrated_autocorrelation_time(a, method=method)
    return float(min(max(n / tau, 1.0), n))
