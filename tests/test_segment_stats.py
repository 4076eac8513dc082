"""Moving statistics and effective sample counts against analytic values."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import butter, lfilter

from strapcal.segment import (
    autocorrelation,
    effective_sample_size,
    effective_sample_sizes,
    moving_mean_var,
    robust_floor,
)
from test_segment_signals import ar1_noise


def ar1_neff_exact(n: int, phi: float) -> float:
    """n_eff = sigma^2 / var(mean) for a stationary AR(1) of length n (finite-n formula)."""
    k = np.arange(1, n)
    s = np.sum((1 - k / n) * phi**k)
    return n / (1 + 2 * s)


@pytest.mark.parametrize("method", ["ips", "ar1"])
def test_neff_of_adxl202_like_noise_is_about_157_per_second(method: str) -> None:
    fs, fc, n = 1000.0, 50.0, 2000  # a 2 s segment of a 50 Hz low-passed output at 1 kHz
    phi = np.exp(-2 * np.pi * fc / fs)
    exact = ar1_neff_exact(n, phi)
    assert exact / 2.0 == pytest.approx(np.pi * fc, rel=0.02)  # ~157 per second
    rng = np.random.default_rng(np.random.SeedSequence(11))
    x = ar1_noise(rng, n, 40, sigma=1.0, fc=fc, fs=fs)
    est = np.array([effective_sample_size(x[:, j], method=method) for j in range(40)])
    assert np.median(est) == pytest.approx(exact, rel=0.15)
    assert np.all(np.abs(est / exact - 1) < 0.4)


def test_neff_of_second_order_filtered_noise_matches_impulse_response_value() -> None:
    fs, fc, n = 1000.0, 40.0, 4000
    b, a = butter(2, fc / (fs / 2))
    h = lfilter(b, a, np.r_[1.0, np.zeros(5000)])
    acov = np.correlate(h, h, mode="full")[h.size - 1 :]
    rho = acov / acov[0]
    k = np.arange(1, n)
    exact = n / (1 + 2 * np.sum((1 - k / n) * rho[1:n]))
    rng = np.random.default_rng(np.random.SeedSequence(12))
    w = rng.standard_normal((n + 2000, 30))
    x = lfilter(b, a, w, axis=0)[2000:]
    est = np.array([effective_sample_size(x[:, j], method="ips") for j in range(30)])
    assert np.median(est) == pytest.approx(exact, rel=0.15)


def test_neff_predicts_the_scatter_of_segment_means() -> None:
    fs, fc, n, trials = 1000.0, 50.0, 1000, 400
    rng = np.random.default_rng(np.random.SeedSequence(13))
    x = ar1_noise(rng, n, trials, sigma=1.0, fc=fc, fs=fs)
    means = x.mean(axis=0)
    stated = np.array(
        [x[:, j].std(ddof=1) / np.sqrt(effective_sample_size(x[:, j])) for j in range(trials)]
    )
    # the naive sigma/sqrt(n) is ~2.5x too small; sigma/sqrt(n_eff) matches the real scatter
    assert np.std(means) == pytest.approx(np.median(stated), rel=0.15)
    assert np.std(means) > 2.0 * np.median(x.std(axis=0)) / np.sqrt(n)


def test_neff_white_and_constant() -> None:
    rng = np.random.default_rng(np.random.SeedSequence(14))
    assert effective_sample_size(rng.standard_normal(5000)) == pytest.approx(5000, rel=0.1)
    assert effective_sample_size(np.full(100, 3.0)) == 100.0
    assert effective_sample_size(np.zeros(0)) == 0.0


def test_autocorrelation_of_ar1() -> None:
    rng = np.random.default_rng(np.random.SeedSequence(15))
    phi = 0.8
    x = ar1_noise(rng, 200_000, 1, sigma=1.0, fc=-np.log(phi) * 1000 / (2 * np.pi), fs=1000)[:, 0]
    rho = autocorrelation(x)
    assert rho[0] == pytest.approx(1.0)
    assert np.allclose(rho[1:4], phi ** np.arange(1, 4), atol=0.01)


def test_moving_mean_var_matches_brute_force() -> None:
    rng = np.random.default_rng(np.random.SeedSequence(16))
    x = rng.standard_normal((300, 2)) + 1e6  # large offset: cancellation must not bite
    m, v = moving_mean_var(x, window=21)
    for j in (0, 5, 10, 150, 289, 299):
        s = min(max(j - 10, 0), 300 - 21)
        assert np.allclose(m[j], x[s : s + 21].mean(axis=0), rtol=0, atol=1e-8)
        assert np.allclose(v[j], x[s : s + 21].var(axis=0), rtol=1e-6)


def test_robust_floor_independent_of_motion_share() -> None:
    rng = np.random.default_rng(np.random.SeedSequence(17))
    still = rng.chisquare(60, 20_000) / 60  # moving variance of rest noise, median ~1
    motion = np.exp(rng.uniform(np.log(5), np.log(1e4), 40_000))
    for share in (0.1, 0.3, 0.7):
        k = int(share * still.size / (1 - share))
        v = np.r_[still, motion[:k]] if k <= motion.size else np.r_[still, motion]
        assert robust_floor(v) == pytest.approx(np.median(still), rel=0.05)


@pytest.mark.parametrize("method", ["ips", "ar1"])
def test_batched_neff_equals_per_column(method: str) -> None:
    rng = np.random.default_rng(np.random.SeedSequence(18))
    x = ar1_noise(rng, 1500, 4, sigma=1.0, fc=30.0, fs=1000.0)
    x[:, 3] = 2.0  # a constant column
    batched = effective_sample_sizes(x, method=method)
    single = [effective_sample_size(x[:, j], method=method) for j in range(4)]
    assert np.allclose(batched, single, rtol=1e-12)
    assert batched[3] == 1500.0
