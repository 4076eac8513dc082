"""The numpy overlapping Allan deviation and the noise terms fitted to it.

Checked against the textbook definition (cluster averages, a direct loop), against allantools,
against simulated records of known N, B and K, and on the real recordings in ../shared/data.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from strapcal.errors import InputError
from strapcal.noise.allan import overlapping_adev
from strapcal.noise.terms import FLICKER_FACTOR, _correlation, noise_terms
from strapcal.sim.session import _band_noise, _drift_noise

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
FS = 50.0


def _adev_textbook(y: np.ndarray, m: int) -> float:
    """Overlapping Allan deviation by its definition on cluster averages, one cluster at a time."""
    n = len(y)
    means = [sum(y[k : k + m]) / m for k in range(n - m + 1)]
    total = 0.0
    count = 0
    for k in range(n - 2 * m + 1):
        total += (means[k + m] - means[k]) ** 2
        count += 1
    return math.sqrt(total / (2.0 * count))


def _flicker(rng: np.random.Generator, n: int, floor: float) -> np.ndarray:
    """Flicker (1/f) noise whose Allan deviation floor is ``floor`` (spectral synthesis)."""
    n2 = 2 * n
    f = np.fft.rfftfreq(n2, 1.0 / FS)
    gain = np.zeros_like(f)
    gain[1:] = np.sqrt(floor**2 / (2.0 * math.log(2.0)) / (2.0 / FS * f[1:]))
    return np.fft.irfft(np.fft.rfft(rng.standard_normal(n2)) * gain, n2)[:n]


def _record(seed: int, n: int, *, white: float, floor: float, walk: float) -> np.ndarray:
    """White (``N`` per sqrt(s)) + flicker (floor ``0.664 B``) + random walk ``K``."""
    rng = np.random.default_rng(seed)
    s1, s2 = np.random.SeedSequence(seed).spawn(2)
    # the simulator's density is one-sided: N (two-sided, sigma(1 s)) = density / sqrt(2)
    x = _band_noise(rng, n, white * math.sqrt(2.0), FS, FS, 1)[:, 0]
    if walk > 0:
        rw = _drift_noise((s1, s2), n, FS, bias_instability=0.0, tau_s=1.0, random_walk=walk)
        assert rw is not None
        x = x + rw[:, 0]
    if floor > 0:
        x = x + _flicker(np.random.default_rng(seed + 10_000), n, floor)
    return x


# ------------------------------------------------------------------------ the deviation itself
@pytest.mark.parametrize("per_octave", [1, 3])
def test_adev_equals_the_textbook_definition(per_octave: int) -> None:
    rng = np.random.default_rng(5)
    y = 3.0 + rng.normal(0.0, 0.2, 300) + np.cumsum(rng.normal(0.0, 0.01, 300))
    c = overlapping_adev(y, 20.0, per_octave=per_octave)
    m = np.round(c.taus * 20.0).astype(int)
    assert m[0] == 1 and m[-1] <= 100  # >= 3 clusters
    assert len(m) == len(set(m.tolist())) >= 6
    expected = [_adev_textbook(y.tolist(), int(k)) for k in m]
    np.testing.assert_allclose(c.adev, expected, rtol=1e-10)


def test_adev_equals_allantools() -> None:
    allantools = pytest.importorskip("allantools")
    rng = np.random.default_rng(9)
    y = 9.81 + rng.normal(0.0, 0.05, 50_000) + np.cumsum(rng.normal(0.0, 1e-4, 50_000))
    c = overlapping_adev(y, 100.0, per_octave=2)
    taus, adev, _, _ = allantools.oadev(y, rate=100.0, data_type="freq", taus=c.taus)
    np.testing.assert_allclose(taus, c.taus)
    np.testing.assert_allclose(c.adev, adev, rtol=1e-9)


def test_explicit_taus_are_whole_samples() -> None:
    c = overlapping_adev(np.random.default_rng(1).normal(size=1000), 10.0, taus=[0.1, 1.04, 5.0])
    np.testing.assert_allclose(c.taus, [0.1, 1.0, 5.0])


def test_one_sigma_interval_covers_the_truth_68_percent_of_the_time() -> None:
    # white noise: sigma(tau) = s / sqrt(m) exactly; the edf interval should hold 68.3 %
    s, n, trials = 1.0, 600, 400
    inside = np.zeros(6)
    for seed in range(trials):
        c = overlapping_adev(np.random.default_rng(seed).normal(0.0, s, n), 1.0)
        truth = s / np.sqrt(c.taus[:6])
        inside += (c.lo[:6] <= truth) & (truth <= c.hi[:6])
    frac = inside / trials
    # binomial scatter of 400 trials is 2.3 %; the simple edf formulas are approximate
    assert np.all(np.abs(frac - 0.683) < 0.07), frac


def test_correlation_of_the_points_matches_simulation() -> None:
    # the fit weights its points with the correlation their shared data gives them
    n = 4000
    draws = np.array(
        [
            overlapping_adev(np.random.default_rng(s).normal(size=n), 1.0).adev ** 2
            for s in range(600)
        ]
    )
    m = np.round(overlapping_adev(np.zeros(n) + np.arange(n) % 2, 1.0).taus).astype(np.int64)
    model = _correlation(m, n, 1.0, np.array([1.0, 0.0, 0.0]))
    empirical = np.corrcoef(draws.T)
    k = 6  # the well-sampled octaves
    np.testing.assert_allclose(model[:k, :k], empirical[:k, :k], atol=0.1)
    assert model[2, 3] > 0.4  # neighbours share half their data: clearly not independent


@pytest.mark.parametrize(
    ("values", "rate", "taus", "message"),
    [
        (np.ones(10), 100.0, None, "at least 16 samples"),
        (np.r_[np.ones(20), np.nan], 100.0, None, "non-finite samples (first at index 20)"),
        (np.ones(100), 0.0, None, "rate_hz must be a positive"),
        (np.ones(100), 10.0, [5.0], "tau 5 s needs at least 150 samples"),
        (np.ones(100), 10.0, [-1.0], "taus must be positive"),
        (np.ones((10, 3)), 10.0, None, "one channel"),
    ],
)
def test_bad_input_is_one_line(
    values: np.ndarray, rate: float, taus: list[float] | None, message: str
) -> None:
    with pytest.raises(InputError, match=None) as err:
        overlapping_adev(values, rate, taus=taus)
    assert message in str(err.value) and "\n" not in str(err.value)


# ------------------------------------------------------------------------------------ the fit
def test_fit_recovers_known_terms_within_their_uncertainty() -> None:
    white, b, k = 1e-3, 1e-3 / FLICKER_FACTOR, 3e-4
    x = _record(3, int(3600 * FS), white=white, floor=FLICKER_FACTOR * b, walk=k)
    t = noise_terms(x, FS)
    for term, truth in ((t.noise_density, white), (t.bias_instability, b), (t.random_walk, k)):
        assert term.value is not None and term.se is not None, term.note
        assert abs(term.value - truth) <= 3.0 * term.se, (term, truth)
        assert term.se < 0.3 * truth  # and the uncertainty is informative
    tau = t.bias_instability_tau_s
    assert tau.value is not None and tau.se is not None
    assert abs(tau.value - math.sqrt(3.0) * white / k) <= 3.0 * tau.se
    np.testing.assert_allclose(t.model_adev(t.curve.taus[:8]), t.curve.adev[:8], rtol=0.05)


def test_short_record_says_how_long_it_would_need_and_that_length_resolves() -> None:
    white, k = 1e-3, 3e-4
    short = noise_terms(_record(4, int(30 * FS), white=white, floor=0.0, walk=k), FS)
    assert short.noise_density.value == pytest.approx(white, rel=0.15)
    kw = short.random_walk
    assert kw.value is None and kw.se is None
    assert kw.note.startswith("record too short") and "+1/2 slope needs at least about" in kw.note
    assert kw.upper is not None and kw.upper >= k  # the bound holds the truth
    assert short.bias_instability.value is None and short.bias_instability_tau_s.value is None
    need = float(kw.note.split("needs at least about ")[1].split(" s")[0])
    # a lower bound: longer than this record, and no longer than the truth itself needs
    # (10 x its turn-up at sqrt(3) N / K)
    assert 2 * 30.0 <= need <= max(60.0, 10.0 * math.sqrt(3.0) * white / k)
    # a record a few times that long sees K
    long = noise_terms(_record(5, int(10 * need * FS), white=white, floor=0.0, walk=k), FS)
    assert long.random_walk.value is not None, long.random_walk.note
    assert abs(long.random_walk.value - k) <= 3.0 * (long.random_walk.se or 0.0)


def test_white_noise_only_resolves_only_n() -> None:
    t = noise_terms(np.random.default_rng(2).normal(0.0, 0.1, 200_000), 100.0)
    assert t.noise_density.value is not None and t.noise_density.se is not None
    assert abs(t.noise_density.value - 0.01) <= 2.0 * t.noise_density.se
    assert t.bias_instability.value is None and t.random_walk.value is None
    assert t.bias_instability.upper is not None and t.bias_instability.upper < 0.01


def test_low_pass_filtered_sensor_skips_the_correlated_taus() -> None:
    # a sensor with a low-pass filter at a fifth of the rate: at tau0 the curve lies below the
    # white line; the density is still that of the pass band
    from scipy.signal import butter, sosfilt

    rng = np.random.default_rng(6)
    sos = butter(2, 0.2 * FS / 2.0, fs=FS, output="sos")
    x = sosfilt(sos, rng.standard_normal(200_000) * 0.01 * math.sqrt(FS))
    t = noise_terms(x, FS)
    assert t.min_tau_s > 1.0 / FS
    assert t.noise_density.value is not None and t.noise_density.se is not None
    assert abs(t.noise_density.value - 0.01) <= 3.0 * t.noise_density.se
    # the sample standard deviation alone would say much less
    assert np.std(x) / math.sqrt(FS) < 0.6 * 0.01


# ----------------------------------------------------------------------------- real recordings
def _real(folder: str) -> Path:
    path = DATA / folder
    if not path.is_dir():
        pytest.skip(
            f"real recordings not found: ../shared/data/{folder}/ is only present beside a "
            "development checkout"
        )
    return path


def _block_density(y: np.ndarray, rate: float, block_s: float = 0.1) -> tuple[float, float]:
    """White density from the means of adjacent blocks of ``block_s``, not from the Allan code.

    Half the mean square difference of successive (non-overlapping) block means is the white
    variance over ``T``, ``N^2 / T``; differencing removes the slow drift, and the blocks are
    far longer than the sensor's filter. Returns ``N`` and its relative standard error
    ``1 / sqrt(2 (pairs - 1))``.
    """
    m = int(round(block_s * rate))
    k = len(y) // m
    means = y[: k * m].reshape(k, m).mean(axis=1)
    d = np.diff(means)
    return float(np.sqrt(np.mean(d * d) / 2.0 * m / rate)), 1.0 / math.sqrt(2.0 * (d.size - 1))


@pytest.mark.parametrize("pose", ["x_p", "x_a", "y_p", "y_a", "z_p", "z_a"])
def test_real_ferraris_rests(pose: str) -> None:
    import polars as pl

    path = _real("imucal_ferraris_session")
    sections = json.loads((path / "example_ferraris_session_list.json").read_text())
    frame = pl.read_csv(path / "example_ferraris_session.csv")
    sec = sections[pose]
    for ch in ("acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z"):
        y = frame[ch].to_numpy()[sec["start"] : sec["end"]]
        t = noise_terms(y, 102.4)
        n = t.noise_density
        assert n.value is not None and n.se is not None, (pose, ch, n.note)
        # the white density from the Allan fit agrees with the differences of 0.1 s means
        # within two of their combined standard errors
        blk, rel = _block_density(y, 102.4)
        assert abs(n.value - blk) <= 2.0 * math.hypot(n.se, rel * blk), (pose, ch, n, blk)
        # 4-7 s of rest cannot show a turn-up; the record says so and how long it would need
        k = t.random_walk
        assert k.value is None and "record too short" in k.note and "needs at least" in k.note
        assert t.bias_instability_tau_s.value is None


def test_real_px4_log_while_it_holds_still() -> None:
    from pyulog import ULog

    path = _real("px4_ulog") / "sample.ulg"
    data = ULog(str(path), ["sensor_combined"]).get_dataset("sensor_combined").data
    t = (data["timestamp"] - data["timestamp"][0]) / 1e6
    still = t > 9.0  # after the handling at 1.2..7.5 s it sits on the ground until the end
    rate = 1.0 / float(np.median(np.diff(t)))
    for ch in ("gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]", "accelerometer_m_s2[2]"):
        y = np.asarray(data[ch], dtype=np.float64)[still]
        assert np.std(y) < (0.002 if ch.startswith("gyro") else 0.05)  # it does hold still
        terms = noise_terms(y, rate)
        n = terms.noise_density
        assert n.value is not None and n.se is not None, n.note
        assert n.se < 0.1 * n.value
        # the fitted curve at 0.1 s agrees with the differences of 0.1 s means (this sensor
        # has some flicker on top of its white noise, so it is the curve, not N alone)
        blk, rel = _block_density(y, rate)
        fitted = float(terms.model_adev([0.1])[0]) * math.sqrt(0.1)
        assert abs(fitted - blk) <= 2.0 * math.hypot(n.se, rel * blk), (ch, n, fitted, blk)
        # one minute on the ground: the turn-up is out of reach and said to be
        k = terms.random_walk
        assert (k.value is None) == ("record too short" in k.note)
