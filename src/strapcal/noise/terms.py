"""Noise terms of a static record fitted to its Allan deviation, each with an uncertainty.

Model (IEEE Std 952-1997 annex C; IEEE Std 1554), in Allan *variance*:

    sigma^2(tau) = N^2 / tau + (0.664 B)^2 + K^2 tau / 3

- ``N`` white noise density (angle / velocity random walk), in input-unit * sqrt(s), which is
  input-unit / sqrt(Hz) of the two-sided convention: ``sigma(tau) = N / sqrt(tau)``, so ``N`` is
  ``sigma`` at ``tau = 1 s`` on that line and the standard deviation of the samples of full-band
  white noise is ``N sqrt(rate)`` (the Kalibr ``noise_density`` convention).
- ``B`` bias instability: the flicker floor in its asymptotic (flat) form,
  ``sigma_min = sqrt(2 ln 2 / pi) B = 0.664 B``, in the input unit. The annex C form with a cutoff
  frequency is not used: below the cutoff the floor hides under the white term in every record
  it would matter for, and its extra nonlinear parameter is not identifiable from octave points.
- ``K`` random walk (rate random walk of a gyro, acceleration random walk of an accelerometer),
  in input-unit / sqrt(s): the ``+1/2`` line ``sigma(tau) = K sqrt(tau / 3)``.
- ``tau`` of the floor: where the fitted curve has its minimum, ``sqrt(3) N / K`` (the floor term
  is flat, so it does not move it); it exists only when both ``N`` and ``K`` are resolved.

The model is linear in ``(N^2, (0.664 B)^2, K^2)``. It is fitted by generalised least squares
on the Allan variance points. Their variances are the chi-square ones,
``var(sigma^2) = 2 sigma^4 / edf`` at the model's own ``sigma^2`` (iterated: weighting by the
noisy points themselves would pull the fit low). Their correlations are computed from the
model: the points share data (neighbouring octaves correlate by about 0.5 for white noise and
0.8 on a random walk), and ignoring that understated every se by 1.3-1.8x in the benchmark.
Each Allan variance is a quadratic form of Gaussian data, so the covariance of two of them is
twice the sum of the squared covariances of their second differences, which follow from the
model's phase structure function (:func:`_structure`, :func:`_correlation`). Each point also carries a
model error of 0.5 % of its variance (independent, in quadrature): the power-law model is an
idealisation (sampled flicker noise lies a few tenths of a percent above its flat floor at the
first taus, a filter or quantisation leaves similar traces), while an hour-long record measures
its shortest taus to 0.3 %; without it, N's se was 1.7x too small in the benchmark's
``short_floor`` configuration. The misfit rule of
the triad fits (:func:`strapcal.fit.uncertainty.chi2_scale`) inflates the covariance when the
points scatter more than that allows. ``benchmarks/allan_fit.py`` checks the stated se against
200 seeded records.

A term is *resolved* when its squared coefficient exceeds twice its standard error, or when
dropping it would make the misfit rule fire on the remaining fit while the fuller fit has every
term positive (the curve needs it; it is then reported with its large se). An
unresolved term is dropped from the fit (value ``None``), its note gives the 95 % upper bound
and about how long a record would be needed to see it: ten times the ``tau`` where a term at
its bound would start to dominate the curve (a random walk can only be smaller, so it turns up
later), and at least twice the record that did not resolve it. ``se`` of a resolved coefficient is
first order: ``se(sqrt(a)) = se(a) / (2 sqrt(a))``.

Short averaging times: the fit carries a fourth, signed nuisance term ``Q2 / tau^2`` (not
reported). Positive, it is the quantisation noise of IEEE Std 952 (``3 Q^2 / tau^2``); negative,
it is the sensor's low-pass filter, whose correlated samples put the first few points below the
``tau^-1/2`` line (their deficit falls as ``1 / tau^2``). It is dropped when not significant
like the others. Points before that regime are skipped: while the curve falls by less than
``tau^-0.45`` to the next point (``sigma sqrt(tau)`` still rising by more than 3.5 % an octave),
for ``m < 8`` samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from strapcal.fit.uncertainty import chi2_scale
from strapcal.noise.allan import AllanCurve, overlapping_adev

__all__ = ["FLICKER_FACTOR", "NoiseTerm", "NoiseTerms", "fit_noise_terms", "noise_terms"]

#: ``sigma_min / B`` of flicker noise, ``sqrt(2 ln 2 / pi)`` (IEEE Std 952 annex C).
FLICKER_FACTOR = math.sqrt(2.0 * math.log(2.0) / math.pi)

#: A squared coefficient is resolved when it exceeds this many standard errors.
_RESOLVED_SE = 2.0
#: Leading taus (fewer samples than this) may be skipped as filtered (module docstring).
_FILTER_M = 8
#: Slope above which a leading point counts as filtered.
_FILTER_SLOPE = -0.45
#: A term needs a record this many times the tau where it starts to dominate.
_RECORD_FACTOR = 10.0
#: Relative model error of each Allan variance point (module docstring).
_MODEL_REL = 0.005
#: Weight iterations of the fit.
_ITERATIONS = 6

Array = NDArray[np.float64]


@dataclass(frozen=True)
class NoiseTerm:
    """One fitted coefficient (module docstring).

    Attributes
    ----------
    value
        The coefficient in SI / input units; ``None`` when the record cannot resolve it.
    se
        Its standard uncertainty (``None`` with ``value``).
    note
        ``''``, or why the term is unresolved with its upper bound and the record it needs.
    upper
        For an unresolved term, its 95 % upper bound when the fit gives one (else ``None``).
    """

    value: float | None
    se: float | None
    note: str
    upper: float | None = None


@dataclass(frozen=True)
class NoiseTerms:
    """White noise density, bias instability (with its tau) and random walk of one channel.

    Attributes
    ----------
    noise_density
        ``N``, input-unit * sqrt(s) (== input-unit / sqrt(Hz)).
    bias_instability
        ``B`` (``sigma_min / 0.664``), input unit.
    bias_instability_tau_s
        ``tau`` of the curve's minimum [s].
    random_walk
        ``K``, input-unit / sqrt(s).
    curve
        The Allan deviation the terms were fitted to.
    chi2_reduced
        Reduced chi-square of the fit (``nan`` with no degrees of freedom).
    inflated
        Whether the misfit rule inflated the uncertainties by ``sqrt(chi2_reduced)``.
    min_tau_s
        Shortest ``tau`` used by the fit (the shorter ones were filtered, module docstring).
    """

    noise_density: NoiseTerm
    bias_instability: NoiseTerm
    bias_instability_tau_s: NoiseTerm
    random_walk: NoiseTerm
    curve: AllanCurve
    chi2_reduced: float = float("nan")
    inflated: bool = False
    min_tau_s: float = float("nan")

    def model_adev(self, taus: ArrayLike) -> Array:
        """The fitted ``sigma(tau)`` (unresolved terms as zero), for plots and checks."""
        t = np.asarray(taus, dtype=np.float64)
        n = self.noise_density.value or 0.0
        b = (self.bias_instability.value or 0.0) * FLICKER_FACTOR
        k = self.random_walk.value or 0.0
        return np.asarray(np.sqrt(n * n / t + b * b + k * k * t / 3.0), dtype=np.float64)


def _first_used(curve: AllanCurve) -> int:
    m = np.round(curve.taus * curve.rate_hz)
    start = 0
    while start + 1 < curve.taus.size and m[start] < _FILTER_M:
        slope = math.log(curve.adev[start + 1] / curve.adev[start]) / math.log(
            curve.taus[start + 1] / curve.taus[start]
        )
        if slope <= _FILTER_SLOPE:
            break
        start += 1
    return start


def _structure(u: Array, a: Array) -> Array:
    """Phase structure function ``E[(x(t+u) - x(t))^2]`` of the model, up to terms in ``u^2``.

    White: ``N^2 |u|``; flicker: ``-(0.664 B)^2 u^2 ln|u| / (2 ln 2)``; random walk:
    ``-K^2 |u|^3 / 6`` (each gives its Allan variance through ``(4 D(tau) - D(2 tau)) /
    (2 tau^2)``; the ``u^2`` terms that are left out cancel in every second difference).
    """
    au = np.abs(u)
    log = np.log(np.where(au > 0, au, 1.0))
    return np.asarray(
        a[0] * au - a[1] / (2.0 * math.log(2.0)) * au * au * log - a[2] / 6.0 * au**3,
        dtype=np.float64,
    )


def _pair_sum(m: int, k: int, length: int, step: float, a: Array) -> float:
    """``sum_l w(l) cov(d_m(i), d_k(i - l))^2 / (L_m L_k)`` for second differences ``d``.

    ``d_m(i) = x_{i+2m} - 2 x_{i+m} + x_i`` on a phase grid of ``length`` points ``step`` s
    apart; ``w(l)`` counts the index pairs at lag ``l``. White and random walk terms are
    exactly zero once the two windows do not overlap; flicker decays, so the lags run four
    window lengths further.
    """
    reach = 2 * (m + k) + 4 * max(m, k)
    lag = np.arange(-reach, reach + 1, dtype=np.float64)
    offsets = np.array([p - q for p in (0, m, 2 * m) for q in (0, k, 2 * k)], dtype=np.float64)
    weights = np.array([cp * cq for cp in (1.0, -2.0, 1.0) for cq in (1.0, -2.0, 1.0)])
    cov = -0.5 * (_structure((lag[:, None] + offsets[None, :]) * step, a) @ weights)
    n_m, n_k = length - 2 * m, length - 2 * k
    w = np.clip(np.minimum(n_m, n_k + lag) - np.maximum(0.0, lag), 0.0, None)
    return float(np.sum(w * cov * cov)) / (n_m * n_k)


#: Most phase points per window when the correlation of two long windows is evaluated.
_WINDOW_POINTS = 64


def _correlation(m: NDArray[np.int64], n: int, tau0: float, a: Array) -> Array:
    """Correlation of the overlapping Allan variance points under the model ``a``.

    Each variance is a quadratic form of Gaussian data, so ``cov(s2_m, s2_k)`` is twice the
    sum of the squared covariances of their second differences. Pairs of long windows are
    evaluated on a coarser phase grid (at most :data:`_WINDOW_POINTS` points per window): the
    same taus, read at fewer instants, which leaves the correlation of smooth power-law noise
    nearly unchanged (checked against simulation in the tests).
    """
    size = m.size
    r = np.eye(size)
    if not np.any(a > 0):
        return r
    sums: dict[tuple[int, int, int], float] = {}

    def pair(x: int, y: int, c: int) -> float:
        key = (x, y, c)
        if key not in sums:
            sums[key] = _pair_sum(x, y, (n + 1) // c, tau0 * c, a)
        return sums[key]

    for i in range(size):
        for j in range(i + 1, size):
            c = max(1, int(max(m[i], m[j])) // _WINDOW_POINTS)
            mi, mj = max(1, round(m[i] / c)), max(1, round(m[j] / c))
            if (n + 1) // c - 2 * max(mi, mj) < 1:
                continue
            sii, sjj = pair(mi, mi, c), pair(mj, mj, c)
            if sii > 0 and sjj > 0:
                r[i, j] = r[j, i] = pair(mi, mj, c) / math.sqrt(sii * sjj)
    return r


def _wls(curve: AllanCurve, start: int, cols: list[int]) -> tuple[Array, Array, float, bool]:
    """Iterated generalised least squares of the model columns ``cols`` on the Allan variance.

    Variances ``2 s2^2 / edf`` at the model's ``s2``, correlations from :func:`_correlation`;
    returns the coefficients, their covariance (misfit rule applied), chi2_r and whether the
    rule inflated it.
    """
    t = curve.taus[start:]
    avar = curve.adev[start:] ** 2
    edf = curve.edf[start:]
    m = np.round(curve.taus[start:] * curve.rate_hz).astype(np.int64)
    design = np.column_stack([1.0 / t, np.ones_like(t), t / 3.0, 1.0 / t**2])[:, cols]
    model = avar.copy()
    full = np.zeros(4)
    a = np.zeros(len(cols))
    chol: Array = np.eye(t.size)
    for _ in range(_ITERATIONS):
        level = np.maximum(model, 1e-6 * avar.max())
        sd = np.sqrt(2.0 / edf) * level
        corr = _correlation(m, curve.n, 1.0 / curve.rate_hz, full)
        cov_y = corr * np.outer(sd, sd) + np.diag((_MODEL_REL * level) ** 2)
        chol = np.asarray(
            np.linalg.cholesky(cov_y + np.diag(1e-9 * np.diag(cov_y))), dtype=np.float64
        )
        jw = np.linalg.solve(chol, design)
        yw = np.linalg.solve(chol, avar)
        a, *_ = np.linalg.lstsq(jw, yw, rcond=None)
        full[:] = 0.0
        full[cols] = np.maximum(a, 0.0)
        full[3] = 0.0  # the short-tau term is a nuisance; it does not change the correlations
        fitted = design @ a
        model = np.where(fitted > 0, fitted, avar)
    jw = np.linalg.solve(chol, design)
    cov = np.linalg.pinv(jw.T @ jw, hermitian=True)
    chi2_r, scale, inflated = chi2_scale(np.linalg.solve(chol, avar - design @ a), len(cols))
    return a, cov * scale, chi2_r, inflated


def fit_noise_terms(curve: AllanCurve) -> NoiseTerms:
    """Fit ``N``, ``B`` (with its ``tau``) and ``K`` to an Allan deviation (module docstring).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> t = fit_noise_terms(overlapping_adev(rng.normal(0.0, 0.1, 100_000), 100.0))
    >>> round(t.noise_density.value / (0.1 / 10.0), 2)  # N = sigma / sqrt(rate)
    1.0
    >>> t.random_walk.value is None
    True
    """
    start = _first_used(curve)
    t = curve.taus[start:]
    plain = _select(curve, start, [0, 1, 2])
    with_q = _select(curve, start, [0, 1, 2, 3])
    # the short-tau term only where it is significant and costs no physical term
    kept = set(plain[1]) <= set(with_q[1]) and 3 in with_q[1]
    a, cols, cov, bounds, chi2_r, inflated = with_q if kept else plain
    return _terms(
        curve, t, dict(zip(cols, a.tolist(), strict=True)), cols, cov, bounds, chi2_r, inflated
    )


_Selected = tuple[Array, list[int], Array, dict[int, float], float, bool]


def _select(curve: AllanCurve, start: int, cols: list[int]) -> _Selected:
    """Fit ``cols``, dropping the least significant term until all are resolved."""
    size = curve.taus.size - start
    cols = cols[: max(size - 1, 1)]  # fewer points than terms: the later columns go first
    bounds: dict[int, float] = {c: math.inf for c in (0, 1, 2) if c not in cols}
    a = np.zeros(0)
    cov = np.zeros((0, 0))
    chi2_r, inflated = float("nan"), False
    previous: _Selected | None = None
    while cols:
        a, cov, chi2_r, inflated = _wls(curve, start, cols)
        # dropping the last term made the points misfit: the curve needs it after all (when
        # that fuller fit is physical: every term it reports positive)
        if (
            inflated
            and previous is not None
            and not previous[5]
            and all(v > 0 for c, v in zip(previous[1], previous[0], strict=True) if c != 3)
        ):
            return previous
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
        z = a / np.where(se > 0, se, np.inf)
        if 3 in cols:  # the signed short-tau term: significant either way
            z[cols.index(3)] = abs(z[cols.index(3)])
        worst = int(np.argmin(z))
        if z[worst] > _RESOLVED_SE:
            break
        # not resolved: keep its 95 % upper bound, drop it and refit the others
        previous = (a, list(cols), cov, dict(bounds), chi2_r, inflated)
        if cols[worst] != 3:
            bounds[cols[worst]] = max(float(a[worst]), 0.0) + 2.0 * float(se[worst])
        cols = cols[:worst] + cols[worst + 1 :]
    if not cols:
        a, cov = np.zeros(0), np.zeros((0, 0))
    return a, cols, cov, bounds, chi2_r, inflated


def _terms(
    curve: AllanCurve,
    t: Array,
    fitted: dict[int, float],
    cols: list[int],
    cov: Array,
    bounds: dict[int, float],
    chi2_r: float,
    inflated: bool,
) -> NoiseTerms:
    cols = [c for c in cols if c != 3]  # the short-tau term is not reported
    var = {c: float(cov[i, i]) for i, c in enumerate(cols)}
    for c in [c for c in cols if fitted[c] <= 0.0]:  # kept for the misfit, but not positive
        bounds[c] = 2.0 * math.sqrt(max(var[c], 0.0))
        del fitted[c]
    a0 = fitted.get(0, 0.0)
    a1 = fitted.get(1, 0.0)
    a2 = fitted.get(2, 0.0)
    span = f"{t[0]:.3g}..{t[-1]:.3g} s" if t.size else "no tau"
    record = f"the {curve.duration_s:.4g} s record (tau {span})"
    why = " (inflated by the misfit rule)" if inflated else ""

    def coef(c: int, factor: float) -> tuple[float, float]:
        v = math.sqrt(fitted[c])
        return v / factor, math.sqrt(var[c]) / (2.0 * v) / factor

    # white noise density
    if 0 in fitted:
        v, s = coef(0, 1.0)
        n_term = NoiseTerm(v, s, why.strip(" ()"))
    else:
        n_term = NoiseTerm(
            None,
            None,
            f"white noise not resolved in {record}: the shortest tau is already past the "
            "tau^-1/2 line; record at a higher rate (or with a wider sensor bandwidth)",
        )
    # bias instability
    if 1 in fitted:
        v, s = coef(1, FLICKER_FACTOR)
        b_term = NoiseTerm(v, s, why.strip(" ()"))
    else:
        ub = math.sqrt(bounds[1]) / FLICKER_FACTOR if math.isfinite(bounds[1]) else math.inf
        need = ""
        if a0 > 0 and math.isfinite(ub) and ub > 0:
            tau_w = a0 / (FLICKER_FACTOR * ub) ** 2  # where a floor at the bound meets white
            need = (
                f"; a floor at that level would show from tau about {tau_w:.3g} s, so the "
                f"record needs at least about {_needed(tau_w, curve):.3g} s"
            )
        b_term = NoiseTerm(
            None,
            None,
            f"record too short: no flicker floor resolved in {record}; B <= {ub:.3g} (95 %)" + need,
            ub if math.isfinite(ub) else None,
        )
    # random walk
    if 2 in fitted:
        v, s = coef(2, 1.0)
        k_term = NoiseTerm(v, s, why.strip(" ()"))
    else:
        ub2 = bounds[2]
        need = ""
        if math.isfinite(ub2) and ub2 > 0:
            # where K at its bound reaches the rest of the curve: ub2 tau^2 / 3 = a1 tau + a0
            q = ub2 / 3.0
            tau_k = (a1 + math.sqrt(a1 * a1 + 4.0 * q * a0)) / (2.0 * q)
            need = (
                f"; seeing the +1/2 slope needs at least about {_needed(tau_k, curve):.3g} s "
                f"(at the bound the curve would turn up near tau {tau_k:.3g} s)"
            )
        k_term = NoiseTerm(
            None,
            None,
            f"record too short: the curve does not turn up in {record}; "
            f"K <= {math.sqrt(ub2) if math.isfinite(ub2) else math.inf:.3g} (95 %)" + need,
            math.sqrt(ub2) if math.isfinite(ub2) else None,
        )
    # tau of the minimum, sqrt(3 a0 / a2)
    if 0 in fitted and 2 in fitted:
        i0, i2 = cols.index(0), cols.index(2)  # positions in cov
        g = np.zeros(cov.shape[0])
        g[i0], g[i2] = 0.5 / a0, -0.5 / a2  # d log tau / d a
        tau = math.sqrt(3.0 * a0 / a2)
        tau_term = NoiseTerm(tau, tau * math.sqrt(max(float(g @ cov @ g), 0.0)), why.strip(" ()"))
    else:
        what = "white noise" if 0 not in fitted else "the turn up (K)"
        tau_term = NoiseTerm(
            None,
            None,
            f"minimum not reached: {what} not resolved in {record}; the floor's tau is "
            + ("beyond the longest tau" if 0 in fitted else "undetermined"),
        )
    return NoiseTerms(
        noise_density=n_term,
        bias_instability=b_term,
        bias_instability_tau_s=tau_term,
        random_walk=k_term,
        curve=curve,
        chi2_reduced=chi2_r,
        inflated=inflated,
        min_tau_s=float(t[0]) if t.size else float("nan"),
    )


def _needed(tau: float, curve: AllanCurve) -> float:
    """Record length a term that starts to dominate at ``tau`` needs: :data:`_RECORD_FACTOR` taus,
    and in any case twice the record that did not resolve it (a lower bound either way)."""
    return max(_RECORD_FACTOR * tau, 2.0 * curve.duration_s)


def noise_terms(values: ArrayLike, rate_hz: float) -> NoiseTerms:
    """:func:`overlapping_adev` then :func:`fit_noise_terms` of one static channel."""
    return fit_noise_terms(overlapping_adev(values, rate_hz))
