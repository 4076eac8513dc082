"""Long-correlation noise of the simulator (bias instability, random walk) against the Allan
deviation, its random streams and the truth serialisation of its fields."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from strapcal import protocols
from strapcal.errors import ConfigError
from strapcal.models import G0
from strapcal.sim import SimOptions, UnitTruth, draw_unit, get_preset, simulate_session, stable_int
from strapcal.sim.io import TRUTH_FILE, session_files
from strapcal.sim.presets import DRIFT_FIELDS, PRESETS
from strapcal.sim.session import DRIFT_STREAMS, _band_noise, _drift_noise

FS = 50.0
N_LONG = int(3 * 3600 * FS)  # a 3 h static record


def _adev(x: np.ndarray, taus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping Allan deviation, the Allan variance averaged over the columns of ``x``."""
    import allantools

    var = []
    for k in range(x.shape[1]):
        t, a, _, _ = allantools.oadev(x[:, k], rate=FS, data_type="freq", taus=taus)
        var.append(np.asarray(a) ** 2)
    return np.asarray(t), np.sqrt(np.mean(var, axis=0))


def _streams(seed: int) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
    a, b = np.random.SeedSequence(seed).spawn(2)
    return a, b


# ---------------------------------------------------------------------------- Allan deviation
def test_white_noise_gives_the_density_at_one_second() -> None:
    # the simulator's density N is one-sided (variance N^2 fs / 2 up to Nyquist), so the white
    # part has sigma(tau) = N / sqrt(2 tau); datasheet ARW conventions that read N at 1 s assume
    # a two-sided density
    density = 0.01
    x = _band_noise(np.random.default_rng(3), N_LONG, density, 20.0, FS, 1)
    taus, adev = _adev(x, np.array([1.0]))
    assert taus[0] == pytest.approx(1.0)
    assert adev[0] == pytest.approx(density / math.sqrt(2.0), rel=0.10)


def test_random_walk_follows_the_half_slope() -> None:
    k, density = 1e-2, 0.01
    x = _drift_noise(_streams(11), N_LONG, FS, bias_instability=0.0, tau_s=1.0, random_walk=k)
    assert x is not None
    x = x + _band_noise(np.random.default_rng(12), N_LONG, density, 20.0, FS, 1)
    # white and random walk cross near 1.2 s; the record end (10800 s) leaves >= 80 clusters
    taus, adev = _adev(x, np.array([16.0, 32.0, 64.0, 128.0]))
    np.testing.assert_allclose(adev, k * np.sqrt(taus / 3.0), rtol=0.20)
    slope = np.polyfit(np.log(taus), np.log(adev), 1)[0]
    assert slope == pytest.approx(0.5, abs=0.1)


def test_bias_instability_floor_over_the_documented_range() -> None:
    b, tau_c = 0.01, 4.0
    x = _drift_noise(_streams(21), N_LONG, FS, bias_instability=b, tau_s=tau_c, random_walk=0.0)
    assert x is not None
    # documented: within 10 % of B for 0.1 T <= tau <= 35 T (analytically); 25 % with the
    # estimation scatter of a 3 h record
    taus, adev = _adev(x, np.geomspace(0.1 * tau_c, 35.0 * tau_c, 9))
    np.testing.assert_allclose(adev, b, rtol=0.25)
    # below the range the floor ends (the fastest term rises as sqrt(tau))
    _, short = _adev(x, np.array([0.02 * tau_c]))
    assert short[0] < 0.75 * b


def test_drift_terms_are_separate_and_zero_is_none() -> None:
    for tau_s in (1.0, 100.0):
        got = _drift_noise(_streams(1), 10, FS, bias_instability=0.0, tau_s=tau_s, random_walk=0.0)
        assert got is None
    # each term has its own stream: both on is the sum of each alone
    both = _drift_noise(_streams(2), 500, FS, bias_instability=1.0, tau_s=2.0, random_walk=0.5)
    bi = _drift_noise(_streams(2), 500, FS, bias_instability=1.0, tau_s=2.0, random_walk=0.0)
    rw = _drift_noise(_streams(2), 500, FS, bias_instability=0.0, tau_s=2.0, random_walk=0.5)
    assert both is not None and bi is not None and rw is not None
    np.testing.assert_allclose(both, bi + rw, rtol=0, atol=1e-12)
    s_bi, s_rw = _streams(2)
    other = np.random.SeedSequence(99)
    rw_alone = _drift_noise(
        (other, s_rw), 500, FS, bias_instability=0.0, tau_s=2.0, random_walk=0.5
    )
    bi_alone = _drift_noise(
        (s_bi, other), 500, FS, bias_instability=1.0, tau_s=2.0, random_walk=0.0
    )
    assert np.array_equal(rw_alone, rw) and np.array_equal(bi_alone, bi)
    assert not np.array_equal(
        rw_alone,
        _drift_noise((s_rw, other), 500, FS, bias_instability=0.0, tau_s=2.0, random_walk=0.5),
    )


# ------------------------------------------------------------------------------ random streams
def _session(truth: UnitTruth, opts: SimOptions | None = None) -> np.ndarray:
    sim = simulate_session(
        truth,
        protocols.get("eighteen_position"),
        session="s1",
        seed=4,
        sample_rate_hz=25.0,
        options=opts,
    )
    cols = ("t", "acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z", "temp_c")
    return sim.samples.select(cols).to_numpy()


def test_drift_uses_only_its_own_streams() -> None:
    base_truth = draw_unit(get_preset("tactical"), unit="imu-7", seed=4)  # SI units, no quant
    assert not base_truth.drift
    opts = SimOptions(quantise=False, clip=False)
    base = _session(base_truth, opts)
    gyr_only = dataclasses.replace(base_truth, gyr_random_walk=1e-3, gyr_bias_instability=2e-3)
    both = dataclasses.replace(
        gyr_only, acc_bias_instability=5e-4, acc_bias_instability_tau_s=20.0, acc_random_walk=1e-4
    )
    g = _session(gyr_only, opts)
    a = _session(both, opts)
    # the gyro terms leave time, accelerometer and temperature bytes unchanged, and vice versa
    assert np.array_equal(g[:, [0, 1, 2, 3, 7]], base[:, [0, 1, 2, 3, 7]])
    assert np.array_equal(a[:, [0, 4, 5, 6, 7]], g[:, [0, 4, 5, 6, 7]])
    # the differences are exactly the processes of children 6-9 of the session seed
    seq = np.random.SeedSequence([4, stable_int("imu-7"), stable_int("s1")])
    kids = seq.spawn(10)
    assert DRIFT_STREAMS == {"acc": (6, 7), "gyr": (8, 9)}  # children 0-5 predate these terms
    n = base.shape[0]
    gyr = _drift_noise(
        (kids[8], kids[9]), n, 25.0, bias_instability=2e-3, tau_s=100.0, random_walk=1e-3
    )
    acc = _drift_noise(
        (kids[6], kids[7]), n, 25.0, bias_instability=5e-4, tau_s=20.0, random_walk=1e-4
    )
    assert gyr is not None and acc is not None
    sf_g = np.asarray(base_truth.gyr_sf)
    sf_a = np.asarray(base_truth.acc_sf) / G0
    np.testing.assert_allclose(g[:, 4:7] - base[:, 4:7], gyr * sf_g, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a[:, 1:4] - g[:, 1:4], acc * sf_a, rtol=0, atol=1e-12)
    # the noise switch turns the long-correlation terms off too
    quiet = SimOptions(noise=False, quantise=False, clip=False)
    assert np.array_equal(_session(both, quiet), _session(base_truth, quiet))


def test_shipped_presets_have_no_drift() -> None:
    for preset in PRESETS.values():
        for name, (default, _, _) in DRIFT_FIELDS.items():
            assert getattr(preset, name) == default
        assert not draw_unit(preset, unit="u1", seed=1).drift


# ------------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("acc_bias_instability", -1e-3),
        ("gyr_random_walk", math.nan),
        ("acc_random_walk", math.inf),
        ("gyr_bias_instability_tau_s", 0.0),
        ("acc_bias_instability_tau_s", -5.0),
    ],
)
def test_invalid_drift_fields_name_the_field(name: str, value: float) -> None:
    with pytest.raises(ConfigError, match=f"preset 'paper': {name} must be a finite number"):
        dataclasses.replace(get_preset("paper"), **{name: value})
    truth = draw_unit(get_preset("paper"), unit="u1", seed=1)
    with pytest.raises(ConfigError, match=f"unit truth 'u1': {name} must be") as info:
        dataclasses.replace(truth, **{name: value})
    assert "\n" not in str(info.value)


# ---------------------------------------------------------------------------- serialisation
def test_truth_without_drift_serialises_as_before() -> None:
    truth = draw_unit(get_preset("consumer_mems"), unit="u2", seed=9)
    doc = truth.to_dict()
    assert not set(DRIFT_FIELDS) & set(doc)
    assert UnitTruth.from_dict(doc) == truth
    # a truth.json as written by simulate_session loads back (rails of infinite range too)
    si = draw_unit(get_preset("tactical"), unit="u3", seed=9)
    sim = simulate_session(si, protocols.get("ferraris"), session="s1", seed=9, sample_rate_hz=20)
    stored = json.loads(session_files(sim)[TRUTH_FILE])
    assert UnitTruth.from_dict(stored["unit"]) == si


def test_truth_with_drift_round_trips_and_old_files_load() -> None:
    truth = dataclasses.replace(
        draw_unit(get_preset("paper"), unit="u4", seed=2),
        acc_bias_instability=1e-3,
        gyr_bias_instability_tau_s=30.0,
        gyr_random_walk=2e-3,
    )
    doc = json.loads(json.dumps(truth.to_dict()))
    assert doc["gyr_bias_instability_tau_s"] == 30.0
    assert UnitTruth.from_dict(doc) == truth
    old = {k: v for k, v in doc.items() if k not in DRIFT_FIELDS}
    loaded = UnitTruth.from_dict(old)
    assert not loaded.drift
    assert loaded == dataclasses.replace(
        truth, acc_bias_instability=0.0, gyr_bias_instability_tau_s=100.0, gyr_random_walk=0.0
    )


def test_truth_from_dict_errors() -> None:
    doc = draw_unit(get_preset("paper"), unit="u5", seed=2).to_dict()
    with pytest.raises(ConfigError, match="t.json: unknown field.s. bogus"):
        UnitTruth.from_dict({**doc, "bogus": 1}, where="t.json")
    with pytest.raises(ConfigError, match="unit truth: missing field.s. acc_sf"):
        UnitTruth.from_dict({k: v for k, v in doc.items() if k != "acc_sf"})
    with pytest.raises(ConfigError, match="field seed has an invalid value 'x'"):
        UnitTruth.from_dict({**doc, "seed": "x"})
    with pytest.raises(ConfigError, match="acc_random_walk must be a finite number >= 0"):
        UnitTruth.from_dict({**doc, "acc_random_walk": -1.0})
