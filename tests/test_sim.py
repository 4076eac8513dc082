"""The simulator against ground truth: model inversion, noise statistics, motion, timing."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import polars as pl
import pytest
from scipy.signal import welch

from strapcal import models, protocols
from strapcal.errors import ConfigError
from strapcal.models import G0
from strapcal.pipeline.store import parquet_bytes
from strapcal.schemas import COEFFICIENTS, check_frame
from strapcal.sensors import get_sensor_model
from strapcal.sim import (
    SimOptions,
    UnitTruth,
    draw_unit,
    equivalent_triad,
    get_preset,
    simulate_session,
    stable_int,
    truth_coefficients,
)

CLEAN = SimOptions(noise=False, quantise=False, mount_error_deg=0.0)


def _unit(preset: str = "paper", unit: str = "sim-0001", seed: int = 7) -> UnitTruth:
    return draw_unit(get_preset(preset), unit=unit, seed=seed)


def _physical(truth: UnitTruth, samples: pl.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis outputs F_o (m/s^2) and w_o (deg/s) with the true conversion (Eq. 10, 17)."""
    acc = samples.select("acc_x", "acc_y", "acc_z").to_numpy()
    gyr = samples.select("gyr_x", "gyr_y", "gyr_z").to_numpy()
    f_o = G0 * (acc - np.array(truth.acc_braw)) / np.array(truth.acc_sf)
    w_o = (gyr - np.array(truth.gyr_braw)) / np.array(truth.gyr_sf)
    return f_o, w_o


def _static_protocol(seconds: float) -> protocols.Protocol:
    return protocols.parse(
        f"name: long_static\nversion: 1\nsteps:\n"
        f"  - {{kind: static, duration_s: {seconds}, gravity: +z}}\n",
        source="<long_static>",
    )


# ------------------------------------------------------------------------------- determinism
def test_stable_int_is_sha256_based() -> None:
    want = int.from_bytes(hashlib.sha256(b"sim-0001").digest()[:8], "little")
    assert stable_int("sim-0001") == want


def test_same_seed_same_bytes_and_units_differ() -> None:
    p = protocols.get("eighteen_position")
    a = simulate_session(_unit(), p, session="s", seed=7)
    b = simulate_session(_unit(), p, session="s", seed=7)
    assert parquet_bytes(a.samples) == parquet_bytes(b.samples)
    assert a.segments.equals(b.segments) and a.truth == b.truth
    other = _unit(unit="sim-0002")
    assert other.acc_params != _unit().acc_params and other.gyr_sf != _unit().gyr_sf
    assert _unit(seed=8).acc_params != _unit().acc_params
    c = simulate_session(_unit(), p, session="s2", seed=7)
    assert not np.array_equal(
        c.samples["acc_x"].to_numpy()[:100], a.samples["acc_x"].to_numpy()[:100]
    )


# --------------------------------------------------------------------------- model inversion
@pytest.mark.parametrize("preset", ["paper", "consumer_mems", "unsigned16", "tactical"])
def test_noise_free_static_data_fits_the_model_to_1e_9(preset: str) -> None:
    truth = _unit(preset)
    p = protocols.get("eighteen_position")
    sim = simulate_session(truth, p, session="s", seed=3, options=CLEAN)
    f_o, w_o = _physical(truth, sim.samples)
    f_p = models.acc_forward(truth.acc_params, f_o)  # Eq. (14)
    w_p = models.gyr_forward(truth.gyr_params, w_o)  # Eq. (15)
    steps = sim.samples["step"].to_numpy(allow_copy=True)
    for row, step in zip(sim.segments.iter_rows(named=True), p.steps, strict=True):
        a, b = row["i_start"], row["i_end"]
        assert b - a >= 0.99 * step.duration_s * sim.meta.sample_rate_hz
        assert np.all(steps[a:b] == row["step"])
        want = np.asarray(step.gravity) * G0
        np.testing.assert_allclose(f_p[a:b], np.broadcast_to(want, (b - a, 3)), atol=1e-9)
        np.testing.assert_allclose(w_p[a:b], 0.0, atol=1e-9)


def test_noise_free_rate_plateaus_fit_the_model_to_1e_9() -> None:
    truth = _unit("consumer_mems")
    p = protocols.get("eighteen_rate")
    sim = simulate_session(truth, p, session="s", seed=3, options=CLEAN)
    f_o, w_o = _physical(truth, sim.samples)
    w_p = models.gyr_forward(truth.gyr_params, w_o)
    f_p = models.acc_forward(truth.acc_params, f_o)
    for row, step in zip(sim.segments.iter_rows(named=True), p.steps, strict=True):
        a, b = row["i_start"], row["i_end"]
        want = np.asarray(step.rate_axis) * step.rate_dps
        np.testing.assert_allclose(w_p[a:b], np.broadcast_to(want, (b - a, 3)), atol=1e-9)
        # gravity along the vertical spin axis: the accelerometer reads it constantly
        np.testing.assert_allclose(
            f_p[a:b], np.broadcast_to(np.asarray(step.gravity) * G0, (b - a, 3)), atol=1e-9
        )


def test_equivalent_triad_describes_nominally_converted_data() -> None:
    truth = _unit("paper")
    sim = simulate_session(
        truth, protocols.get("eighteen_position"), session="s", seed=1, options=CLEAN
    )
    model = get_sensor_model(truth.sensor_model)
    acc = sim.samples.select("acc_x", "acc_y", "acc_z").to_numpy()
    gyr = sim.samples.select("gyr_x", "gyr_y", "gyr_z").to_numpy()
    f_nom = G0 * (acc - model.acc.offset) / model.acc.scale
    w_nom = (gyr - model.gyr.offset) / model.gyr.scale
    p_acc, p_gyr = equivalent_triad(
        truth,
        acc_sf=(model.acc.scale,) * 3,
        acc_braw=(model.acc.offset,) * 3,
        gyr_sf=(model.gyr.scale,) * 3,
        gyr_braw=(model.gyr.offset,) * 3,
    )
    f_true, w_true = _physical(truth, sim.samples)
    np.testing.assert_allclose(
        models.acc_forward(p_acc, f_nom), models.acc_forward(truth.acc_params, f_true), atol=1e-9
    )
    np.testing.assert_allclose(
        models.gyr_forward(p_gyr, w_nom), models.gyr_forward(truth.gyr_params, w_true), atol=1e-9
    )
    coefs = truth_coefficients(truth, unit="u", session="s", relative_to="nominal")
    got = dict(coefs.filter(pl.col("sensor") == "acc").select("parameter", "value").iter_rows())
    assert got["b_raw_x"] == model.acc.offset and got["S_f_y"] == model.acc.scale
    assert [got[n] for n in models.ACC_PARAMS] == pytest.approx(list(p_acc), abs=0, rel=1e-15)


def test_truth_coefficients_follow_the_contract() -> None:
    truth = _unit("consumer_mems")
    coefs = truth_coefficients(truth, unit="sim-0001", session="s", g_sensitivity=True)
    check_frame(coefs, COEFFICIENTS, name="truth")
    assert set(coefs["method"]) == {"truth"}
    acc = dict(coefs.filter(pl.col("sensor") == "acc").select("parameter", "value").iter_rows())
    gyr = dict(coefs.filter(pl.col("sensor") == "gyr").select("parameter", "value").iter_rows())
    assert [acc[n] for n in models.ACC_PARAMS] == list(truth.acc_params)
    assert [gyr[n] for n in models.GYR_PARAMS] == list(truth.gyr_params)
    assert [acc[f"S_f_{a}"] for a in "xyz"] == list(truth.acc_sf)
    assert [gyr[f"b_raw_{a}"] for a in "xyz"] == list(truth.gyr_braw)
    assert gyr["G_xy"] == truth.gyr_g_sens[1] and acc["b_z_tc1"] == truth.acc_tc1[5]
    uom = dict(coefs.filter(pl.col("sensor") == "acc").select("parameter", "uom").iter_rows())
    assert uom["S_f_x"] == "counts/g" and uom["S_nl_x"] == "s^2/m"


def test_paper_preset_replaces_implausible_table_2_values() -> None:
    preset = get_preset("paper")
    assert preset.acc_triad_mean[8] == 0.0  # Table 2 z scale -0.0789 replaced
    snl = np.abs(preset.acc_triad_mean[9:12])
    assert snl.max() == pytest.approx(2 * 0.002 / (2 * G0))  # 0.2 % FS of +-2 g
    assert np.argmax(snl) == 2  # ratios of Table 2 kept
    assert "0.0789" in (__import__("strapcal.sim.presets").sim.presets.__doc__ or "")
    # drawn units do not saturate on the paper's own tilt sweep and rate table
    truth = _unit("paper", unit="sim-0042")
    for name in ("paper_tilt_sweep", "paper_rate_table"):
        sim = simulate_session(truth, protocols.get(name), session=name, seed=1)
        acc = sim.samples.select("acc_x", "acc_y", "acc_z").to_numpy()
        gyr = sim.samples.select("gyr_x", "gyr_y", "gyr_z").to_numpy()
        assert acc.min() > 0.0 and acc.max() < 1.0
        assert gyr.min() > 0.25 and gyr.max() < 4.75


def test_unknown_preset_suggests_names() -> None:
    with pytest.raises(ConfigError, match=r"unknown simulator preset 'papr' \(did you mean paper"):
        get_preset("papr")


# ------------------------------------------------------------------------------------- noise
@pytest.mark.parametrize("preset", ["paper", "consumer_mems", "unsigned16"])
def test_noise_psd_matches_the_density_below_the_bandwidth(preset: str) -> None:
    truth = _unit(preset)
    fs = 200.0
    opts = SimOptions(quantise=False, mount_error_deg=0.0)
    sim = simulate_session(
        truth, _static_protocol(200.0), session="noise", seed=5, sample_rate_hz=fs, options=opts
    )
    f_o, w_o = _physical(truth, sim.samples)
    for data, density, bw in (
        (f_o, truth.acc_noise_density, truth.acc_bandwidth_hz),
        (w_o, truth.gyr_noise_density, truth.gyr_bandwidth_hz),
    ):
        freq, psd = welch(data - data.mean(axis=0), fs=fs, nperseg=2048, axis=0)
        low = (freq > 0.3) & (freq < 0.1 * bw)
        measured = np.sqrt(psd[low].mean(axis=0))
        np.testing.assert_allclose(measured, density, rtol=0.10)
        # band-limited: well above the bandwidth the PSD falls (single pole: 1/(1+(f/B)^2))
        high = freq > 0.45 * fs
        assert np.all(np.sqrt(psd[high].mean(axis=0)) < 0.5 * density)


def test_quantisation_and_rail_clipping() -> None:
    truth = _unit("consumer_mems")
    fast = protocols.parse(
        "name: fast\nversion: 1\nsteps:\n"
        "  - {kind: rate, duration_s: 1, rate_axis: +z, rate_dps: 320, gravity: +z}\n",
        source="<fast>",
    )
    sim = simulate_session(truth, fast, session="fast", seed=1)
    gyr = sim.samples.select("gyr_x", "gyr_y", "gyr_z").to_numpy()
    assert np.array_equal(gyr, np.round(gyr))
    seg = sim.segments.row(0, named=True)
    plateau_z = gyr[seg["i_start"] : seg["i_end"], 2]
    rail = 32767.0 if truth.gyr_sf[2] > 0 else -32768.0
    assert np.all(plateau_z == rail)


# ------------------------------------------------------------------------------------ motion
def test_rotations_integrate_to_their_commanded_angle() -> None:
    truth = _unit("consumer_mems")
    p = protocols.get("ferraris")
    sim = simulate_session(truth, p, session="f", seed=2, options=CLEAN)
    _, w_o = _physical(truth, sim.samples)
    w_p = models.gyr_forward(truth.gyr_params, w_o)
    dt = 1.0 / sim.meta.sample_rate_hz
    for row, step in zip(sim.segments.iter_rows(named=True), p.steps, strict=True):
        if step.kind != "rotation":
            continue
        a, b = row["i_start"], row["i_end"]
        angle = w_p[a:b].sum(axis=0) * dt  # the rate is zero at both ends of the segment
        np.testing.assert_allclose(angle, np.asarray(step.rate_axis) * -360.0, atol=0.01)
        # gravity returns to where it was after a full turn
        g0 = np.array([row["grav_x"], row["grav_y"], row["grav_z"]])
        g1 = np.array([row["grav_end_x"], row["grav_end_y"], row["grav_end_z"]])
        np.testing.assert_allclose(g0, g1, atol=1e-9)


def _integrate(w_dps: np.ndarray, dt: float) -> np.ndarray:
    """Body attitude change R (platform frame) by composing per-sample rotations."""
    r = np.eye(3)
    for w in w_dps:
        v = np.radians(w) * dt
        th = np.linalg.norm(v)
        if th == 0:
            continue
        k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / th
        r = r @ (np.eye(3) + math.sin(th) * k + (1 - math.cos(th)) * k @ k)
    return r


def test_slews_are_consistent_with_the_gravity_change() -> None:
    truth = _unit("tactical")
    p = protocols.get("handheld")
    sim = simulate_session(truth, p, session="h", seed=4, options=CLEAN)
    _, w_o = _physical(truth, sim.samples)
    w_p = models.gyr_forward(truth.gyr_params, w_o)
    dt = 1.0 / sim.meta.sample_rate_hz
    seg = sim.segments
    statics = seg.filter(pl.col("kind") == "static").to_dicts()
    for before, after in zip(statics[:-1], statics[1:], strict=True):
        a, b = before["i_end"], after["i_start"]
        g_before = np.array([before[f"grav_{c}"] for c in "xyz"])
        g_after = np.array([after[f"grav_{c}"] for c in "xyz"])
        assert np.linalg.norm(g_before - g_after) > 0.1  # the poses differ
        r = _integrate(w_p[a - 1 : b], dt)
        # a platform-fixed vector v seen in the moved frame is R^T v
        np.testing.assert_allclose(r.T @ g_before, g_after, atol=2e-3 * G0)


def test_segments_line_up_with_samples_and_transitions_move() -> None:
    truth = _unit("paper")
    p = protocols.get("paper_rate_table")
    sim = simulate_session(truth, p, session="r", seed=1, options=CLEAN)
    steps = sim.samples["step"].to_numpy(allow_copy=True)
    seg = sim.segments
    assert seg["step"].to_list() == list(range(len(p.steps)))
    covered = np.zeros(len(steps), dtype=bool)
    for row in seg.iter_rows(named=True):
        a, b = row["i_start"], row["i_end"]
        assert row["n"] == b - a > 0
        covered[a:b] = True
        assert np.all(steps[a:b] == row["step"])
        t = sim.samples["t"].to_numpy()
        assert -1e-9 <= t[a] - row["t_start"] <= 1.0 / sim.meta.sample_rate_hz + 1e-9
        assert -1e-9 <= row["t_end"] - t[b - 1] <= 1.0 / sim.meta.sample_rate_hz + 1e-9
    # samples outside the steps are transitions (spin-up/-down ramps): step is null
    assert sim.samples["step"].null_count() == int((~covered).sum()) > 0
    _, w_o = _physical(truth, sim.samples)
    w_p = models.gyr_forward(truth.gyr_params, w_o)
    # on the x mount (first 11 plateaus) the table ramps between rates at spin_accel_dps2
    a, b = seg["i_start"][0], seg["i_end"][10]
    axis = np.array([seg["axis_x"][0], seg["axis_y"][0], seg["axis_z"][0]])
    accel = np.abs(np.diff(w_p[a:b] @ axis)) * sim.meta.sample_rate_hz
    assert accel.max() == pytest.approx(SimOptions().spin_accel_dps2, rel=1e-6)


def test_mount_errors_have_the_requested_rms() -> None:
    truth = _unit("tactical")
    p = protocols.get("paper_tilt_sweep")
    sim = simulate_session(truth, p, session="t", seed=9, options=SimOptions(noise=False))
    g = sim.segments.select("grav_x", "grav_y", "grav_z").to_numpy() / G0
    cmd = np.array([s.gravity for s in p.steps])
    ang = np.degrees(np.arccos(np.clip(np.sum(g * cmd, axis=1), -1, 1)))
    # 0.5 deg rms total rotation; only the two tilt components move gravity: sqrt(2/3)
    assert np.sqrt(np.mean(ang**2)) == pytest.approx(0.5 * math.sqrt(2 / 3), rel=0.2)
    assert sim.segments["mount"].n_unique() == len(p.steps)


def test_g_sensitivity_adds_the_drawn_matrix() -> None:
    truth = _unit("paper")
    opts = SimOptions(noise=False, quantise=False, mount_error_deg=0.0, g_sensitivity=True)
    sim = simulate_session(
        truth, protocols.get("eighteen_position"), session="g", seed=1, options=opts
    )
    f_o, w_o = _physical(truth, sim.samples)
    w_p = models.gyr_forward(truth.gyr_params, w_o)
    f_p = models.acc_forward(truth.acc_params, f_o)
    g_mat = np.array(truth.gyr_g_sens).reshape(3, 3)
    steps = sim.samples["step"].to_numpy(allow_copy=True)
    still = steps >= 0
    np.testing.assert_allclose(w_p[still], (f_p[still] / G0) @ g_mat.T, atol=1e-9)


# ------------------------------------------------------------------------------- temperature
def test_thermal_lag_and_temperature_polynomials() -> None:
    truth = _unit("consumer_mems")
    proto = protocols.parse(
        "name: heat\nversion: 1\nsteps:\n"
        "  - {kind: static, duration_s: 20, gravity: +z, temperature_c: 5}\n"
        "  - {kind: static, duration_s: 400, gravity: +z, temperature_c: 45}\n",
        source="<heat>",
    )
    sim = simulate_session(truth, proto, session="heat", seed=1, sample_rate_hz=50.0, options=CLEAN)
    t = sim.samples["t"].to_numpy()
    temp = sim.samples["temp_c"].to_numpy()
    assert temp[0] == pytest.approx(5.0)
    seg = sim.segments.row(1, named=True)
    t1 = seg["t_start"]
    k = np.searchsorted(t, t1 + truth.thermal_tau_s)
    # first-order lag: 1 - 1/e of the step after one time constant
    assert temp[k] == pytest.approx(45.0 - 40.0 * math.exp(-1.0), abs=0.05)
    # the bias polynomial (heating only: hysteresis state = (T - T0) / span, saturated at 1)
    f_o, _ = _physical(truth, sim.samples)
    dtc = temp - truth.t_ref_c
    p = np.array(truth.acc_params)[None, :] + np.array(truth.acc_tc1) * dtc[:, None]
    p = p + np.array(truth.acc_tc2) * (dtc * dtc)[:, None]
    state = np.clip((temp - 5.0) / truth.hysteresis_span_c, -1.0, 1.0)
    p[:, 3:6] += np.array(truth.acc_hyst) * state[:, None]
    rows = np.arange(0, len(t), 97)
    f_p = np.array([models.acc_forward(p[i], f_o[i : i + 1])[0] for i in rows])
    np.testing.assert_allclose(f_p, np.broadcast_to([0.0, 0.0, G0], f_p.shape), atol=2e-5)
    # and the temperature effect is real: the T_ref parameters do not fit the hot plateau
    hot = models.acc_forward(truth.acc_params, f_o[-10:])
    assert np.abs(hot - [0.0, 0.0, G0]).max() > 1e-3


def test_thermal_ramp_is_heating_then_cooling() -> None:
    truth = _unit("paper")
    proto = protocols.parse(
        "name: ramp\nversion: 1\noptions: {temperature_ramp_c: [0, 40, 0]}\nsteps:\n"
        "  - {kind: static, duration_s: 1200, gravity: +z}\n",
        source="<ramp>",
    )
    sim = simulate_session(truth, proto, session="ramp", seed=1, sample_rate_hz=10.0, options=CLEAN)
    temp = sim.samples["temp_c"].to_numpy()
    k = int(np.argmax(temp))
    assert 0.45 < k / len(temp) < 0.6  # the lag shifts the peak past the mid-point knot
    assert 30.0 < temp[k] < 40.0
    assert np.all(np.diff(temp[:k]) >= 0) and np.all(np.diff(temp[k + 1 :]) <= 0)
    # heating vs cooling hysteresis: same temperature, different bias on the way down
    f_o, _ = _physical(truth, sim.samples)
    up = int(np.argmin(np.abs(temp[:k] - 20.0)))
    down = k + int(np.argmin(np.abs(temp[k:] - 20.0)))
    diff = models.acc_forward(truth.acc_params, f_o[[up]]) - models.acc_forward(
        truth.acc_params, f_o[[down]]
    )
    assert np.abs(diff).max() > 0.5 * np.abs(truth.acc_hyst).max()


# ------------------------------------------------------------------------------------ timing
def test_jitter_and_dropped_samples_keep_segments_consistent() -> None:
    truth = _unit("consumer_mems")
    opts = SimOptions(jitter_s=0.001, drop_fraction=0.05)
    p = protocols.get("eighteen_position")
    sim = simulate_session(truth, p, session="j", seed=1, sample_rate_hz=100.0, options=opts)
    t = sim.samples["t"].to_numpy()
    assert np.all(np.diff(t) > 0)
    n_full = sim.truth["duration_s"] * 100.0
    assert 1 - sim.samples.height / n_full == pytest.approx(0.05, abs=0.015)
    jitter = t - np.round(t * 100.0) / 100.0
    assert 0.0005 < jitter.std() < 0.0015
    steps = sim.samples["step"].to_numpy(allow_copy=True)
    for row in sim.segments.iter_rows(named=True):
        assert np.all(steps[row["i_start"] : row["i_end"]] == row["step"])
        assert row["n"] == pytest.approx(100.0 * 0.95, abs=15)


def test_bad_options_and_ids_are_refused() -> None:
    with pytest.raises(ConfigError, match="SimOptions.mount_error_deg"):
        SimOptions(mount_error_deg=-1.0)
    with pytest.raises(ConfigError, match="session id"):
        simulate_session(_unit(), protocols.get("ferraris"), session="../x", seed=1)
    with pytest.raises(ConfigError, match="sample_rate_hz"):
        simulate_session(
            _unit(), protocols.get("ferraris"), session="x", seed=1, sample_rate_hz=0.0
        )


def test_drawn_units_follow_the_preset_distribution() -> None:
    preset = get_preset("paper")
    units = [draw_unit(preset, unit=f"sim-{k:04d}", seed=11) for k in range(400)]
    sf = np.array([u.acc_sf for u in units])
    gyr_b = np.array([u.gyr_params[6:9] for u in units])
    se_sf = np.array(preset.acc_sf_sd) / math.sqrt(len(units))
    assert np.all(np.abs(sf.mean(axis=0) - preset.acc_sf_mean) < 4 * se_sf)
    np.testing.assert_allclose(sf.std(axis=0), preset.acc_sf_sd, rtol=0.15)
    # Table 4 gyro biases (deg/s) are the means of the triad biases
    se_b = np.array(preset.gyr_triad_sd[6:9]) / math.sqrt(len(units))
    assert np.all(np.abs(gyr_b.mean(axis=0) - preset.gyr_triad_mean[6:9]) < 4 * se_b)


def test_lead_in_rest_precedes_the_first_step() -> None:
    truth = _unit("tactical")
    opts = SimOptions(noise=False, quantise=False, lead_in_s=2.0)
    sim = simulate_session(truth, protocols.get("ferraris"), session="l", seed=1, options=opts)
    first = sim.segments.row(0, named=True)
    assert first["t_start"] == pytest.approx(2.0)
    head = sim.samples.head(int(2.0 * sim.meta.sample_rate_hz))
    assert head["step"].null_count() == head.height
    _, w_o = _physical(truth, head)
    np.testing.assert_allclose(models.gyr_forward(truth.gyr_params, w_o), 0.0, atol=1e-9)
