"""The noise-model file: format, round trip, one-line errors, sensor-model noise sections,
measured models from real Allan fits, and the Kalibr export from a model."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from strapcal.calfile import Calibration, SensorCalibration, noise_from_allan, to_kalibr_yaml
from strapcal.errors import ConfigError
from strapcal.models import ACC_PARAMS, GYR_PARAMS
from strapcal.noise.model import (
    NoiseModel,
    dump_noise_model,
    load_noise_model,
    noise_model_from_terms,
    parse_noise_model,
)
from strapcal.noise.terms import noise_terms
from strapcal.sensors import (
    SENSOR_MODELS,
    dump_sensor_model,
    parse_sensor_model,
    session_sensor_model,
)

#: The example of the format's documentation, plus per-axis values and standard errors.
DOC = """\
noise_model: 1
description: bench unit 7
acc: {noise_density: 1.2e-3, bias_instability: 2.0e-4, bias_instability_tau_s: 30, random_walk: 3.0e-5}
gyr:
  noise_density: [3.0e-5, 4.0e-5, 5.0e-5]
  bias_instability: 1.0e-5
  bias_instability_tau_s: 50
  random_walk: 2e-6
  se: {noise_density: [1.0e-7, 2.0e-7, 3.0e-7], random_walk: 1.0e-7}
"""


def test_documented_example_parses_with_units_and_sources() -> None:
    m = parse_noise_model(DOC, source="n.yaml")
    assert m.acc.noise_density == 1.2e-3 and m.acc.bias_instability_tau_s == 30.0
    assert m.gyr.random_walk == 2e-6  # "2e-6" (no decimal point) is a number, not text
    # a per-axis term keeps its axes; the triad value is their quadratic mean
    assert m.gyr.axes("noise_density") == (3e-5, 4e-5, 5e-5)
    assert m.gyr.noise_density == pytest.approx(math.sqrt((9 + 16 + 25) / 3) * 1e-5)
    assert m.acc.axes("noise_density") is None
    assert m.gyr.se("random_walk") == pytest.approx(1e-7)
    assert m.acc.source("random_walk") == "file"
    assert m.acc.se("noise_density") is None
    partial = parse_noise_model("noise_model: 1\ngyr: {noise_density: 1.0e-4}\n", source="p")
    assert partial.gyr.source("random_walk") == "not given" and partial.gyr.random_walk is None
    assert partial.acc.given == () and not partial.empty


def test_file_round_trips_and_states_its_units(tmp_path: Path) -> None:
    m = parse_noise_model(DOC, source="n.yaml")
    text = dump_noise_model(m)
    path = tmp_path / "noise.yaml"
    path.write_text(text)
    again = load_noise_model(path)
    assert again == m
    assert dump_noise_model(again) == text
    assert again.description == "bench unit 7"
    for unit in ("m/s^2/sqrt(Hz)", "rad/s/sqrt(Hz)", "m/s^3/sqrt(Hz)", "rad/s^2/sqrt(Hz)"):
        assert unit in text  # the units are written in the file, as comments
    assert yaml.safe_load(text)["gyr"]["noise_density"] == [3e-5, 4e-5, 5e-5]


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ("noise_model: 1\nacc: {noise_densty: 1.0e-3}\n", "'acc.noise_densty' (did you mean 'noise_density'?)"),
        ("noise_model: 1\nnoise_density: 1.0e-3\n", "'noise_density' (a noise term: it belongs under acc: or gyr:)"),
        ("noise_model: 1\nacc: {gyr: {noise_density: 1.0e-4}}\n", "'acc.gyr' (a sensor section"),
        ("noise_model: 1\ngyroscope_noise_density: 1.0e-4\n", "a Kalibr key: write it as gyr: {noise_density: ...}"),
        ("noise_model: 1\nacc: {noise_density: -1.0e-3}\n", "'acc.noise_density' must not be negative"),
        ("noise_model: 1\ngyr: {random_walk: .nan}\n", "'gyr.random_walk' must be finite"),
        ("noise_model: 1\ngyr: {noise_density: 0.3}\n", "'gyr.noise_density' is 0.3, beyond 0.05 rad/s/sqrt(Hz)"),
        ("noise_model: 1\nacc: {noise_density: 400}\n", "write it in m/s^2/sqrt(Hz)"),
        ("noise_model: 1\nacc: {noise_density: [1.0e-3, 2.0e-3]}\n", "list of three [x, y, z], got 2 values"),
        ("noise_model: 1\nacc: {noise_density: fast}\n", "'acc.noise_density' must be a number"),
        ("noise_model: 1\nacc: {bias_instability_tau_s: 30}\n", "without acc.bias_instability"),
        ("noise_model: 1\nacc: {bias_instability: 1.0e-4, bias_instability_tau_s: 0}\n", "positive number of seconds"),
        ("noise_model: 1\nacc: {noise_density: 1.0e-3, se: {random_walk: 1.0e-5}}\n", "which is not given"),
        ("noise_model: 2\n", "'noise_model' is 2; this strapcal reads noise_model: 1"),
        ("acc: {noise_density: 1.0e-3}\n", "not a noise-model file"),
        ("accelerometer_noise_density: 1.0e-3\n", "looks like a Kalibr imu.yaml"),
        ("- 1\n- 2\n", "not a noise-model file (a list"),
        ("noise_model: 1\nacc: [1, 2\n", "invalid YAML"),
    ],
)  # fmt: skip
def test_bad_noise_file_is_one_line_naming_file_and_field(
    tmp_path: Path, body: str, expected: str
) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(body)
    with pytest.raises(ConfigError) as err:
        load_noise_model(path)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{path}:"), msg
    assert expected in msg, msg


def test_missing_or_folder_noise_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such noise-model file"):
        load_noise_model(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="is a folder"):
        load_noise_model(tmp_path)


# ----------------------------------------------------------------------- sensor-model section

_SENSOR = """\
name: acme-imu
acc: {raw_unit: counts, offset: 0, scale: 16384, range_g: 2}
gyr: {raw_unit: counts, offset: 0, scale: 131, range_dps: 250}
temp_range_c: [-40, 85]
"""


def test_sensor_model_noise_section_is_the_same_format() -> None:
    text = _SENSOR + "noise:\n  acc: {noise_density: 3.9e-3}\n  gyr: {noise_density: [8.7e-5, 9e-5, 9.3e-5], random_walk: 2e-6}\n"  # fmt: skip
    model = parse_sensor_model(text, source="acme.yaml")
    assert model.noise is not None
    assert model.noise.acc.noise_density == pytest.approx(3.9e-3)
    assert model.noise.gyr.axes("noise_density") == (8.7e-5, 9e-5, 9.3e-5)
    assert model.noise.gyr.source("random_walk") == "sensor model"
    assert model.noise.acc.source("random_walk") == "not given"
    # the session's copy of the model (SESSIONS.sensor_model_yaml) carries the noise too
    doc = dump_sensor_model(model)
    back = session_sensor_model({"sensor_model_yaml": doc, "unit": "u", "session": "s"})
    assert back == model and back is not None and back.noise == model.noise
    assert back.noise is not None and back.noise.gyr.source("noise_density") == "sensor model"
    # no noise section: none, and the document of a model without one is unchanged
    assert parse_sensor_model(_SENSOR, source="a.yaml").noise is None
    assert all("noise" not in yaml.safe_load(dump_sensor_model(m)) for m in SENSOR_MODELS.values())


@pytest.mark.parametrize(
    ("section", "expected"),
    [
        ("noise:\n  acc: {noise_densty: 1.0e-3}\n", "'noise.acc.noise_densty' (did you mean 'noise_density'?)"),
        ("noise:\n  gyro: {noise_density: 1.0e-4}\n", "'noise.gyro' (did you mean 'gyr'?)"),
        ("noise:\n  gyr: {noise_density: 0.5}\n", "'noise.gyr.noise_density' is 0.5, beyond"),
        ("noise: 3\n", "field 'noise' must be a mapping"),
    ],
)  # fmt: skip
def test_bad_sensor_model_noise_section(section: str, expected: str) -> None:
    text = _SENSOR + section
    with pytest.raises(ConfigError) as err:
        parse_sensor_model(text, source="acme.yaml")
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("acme.yaml:"), msg
    assert expected in msg, msg


# ---------------------------------------------------------------- measured model (real fits)


def test_measured_model_from_real_allan_fits() -> None:
    # White noise on every axis (density 1e-3 per sqrt(Hz) at 10 Hz: per-sample sd 1e-3 sqrt(10))
    # and a random walk on x only: x resolves K, y and z cannot, so the triad has no K.
    rate, n, dens, walk = 10.0, 36_000, 1e-3, 1e-4
    rng = np.random.default_rng(np.random.SeedSequence(15))
    white = rng.normal(scale=dens * math.sqrt(rate), size=(n, 3))
    white[:, 0] += np.cumsum(rng.normal(scale=walk / math.sqrt(rate), size=n))
    terms = [noise_terms(white[:, k], rate) for k in range(3)]
    assert terms[0].random_walk.value is not None and terms[1].random_walk.value is None
    m = noise_model_from_terms(terms, terms, description="test")
    for s in (m.acc, m.gyr):
        assert s.random_walk is None and s.source("random_walk") == "not given"
        assert s.noise_density is not None and s.source("noise_density") == "measured"
        assert abs(s.noise_density - dens) < 4 * (s.se("noise_density") or 0.0)
        assert s.axes("noise_density") == tuple(t.noise_density.value for t in terms)
    # the file keeps the axes and their se, and states the terms it does not give
    text = dump_noise_model(m)
    assert "acc: not given: bias_instability, bias_instability_tau_s, random_walk" in text
    again = parse_noise_model(text, source="m.yaml")
    assert again.gyr.noise_density == pytest.approx(m.gyr.noise_density, rel=1e-5)
    assert again.gyr.se("noise_density") == pytest.approx(m.gyr.se("noise_density"), rel=1e-5)


# ------------------------------------------------------------------------------------- Kalibr


def _cal() -> Calibration:
    acc = SensorCalibration(sensor="acc", raw_unit="m/s^2", offset=(0.0, 0.0, 0.0),
                            scale=(9.80665,) * 3, values=dict.fromkeys(ACC_PARAMS, 0.0))  # fmt: skip
    gyr = SensorCalibration(sensor="gyr", raw_unit="deg/s", offset=(0.0, 0.0, 0.0),
                            scale=(1.0,) * 3, values=dict.fromkeys(GYR_PARAMS, 0.0))  # fmt: skip
    return Calibration(unit="u1", session="s1", date="", method="ferraris", sensor_model="si",
                       acc=acc, gyr=gyr, tool_version="0.1.0")  # fmt: skip


def test_kalibr_takes_densities_and_random_walks_from_a_noise_model() -> None:
    m = parse_noise_model(DOC, source="n.yaml")
    assert noise_from_allan(m) == m.kalibr()
    text = to_kalibr_yaml(_cal(), rate_hz=200.0, noise_model=m, noise_source="n.yaml")
    doc = yaml.safe_load(text)
    assert doc["accelerometer_noise_density"] == pytest.approx(1.2e-3)
    assert doc["accelerometer_random_walk"] == pytest.approx(3e-5)
    assert doc["gyroscope_noise_density"] == pytest.approx(m.gyr.noise_density, rel=1e-6)
    assert doc["gyroscope_random_walk"] == pytest.approx(2e-6)
    assert "ASSUMED" not in text
    assert text.count("# noise model n.yaml (file)") == 4
    # the model wins over the calibration's own values
    cal = replace(_cal(), noise={"gyroscope_random_walk": 9e-3})
    again = yaml.safe_load(to_kalibr_yaml(cal, rate_hz=200.0, noise_model=m))
    assert again["gyroscope_random_walk"] == pytest.approx(2e-6)


def test_kalibr_from_a_partial_noise_model_is_refused_unless_assumed() -> None:
    m = parse_noise_model("noise_model: 1\nacc: {noise_density: 1.0e-3}\ngyr: {noise_density: 1.0e-4, random_walk: 1.0e-6}\n", source="p.yaml")  # fmt: skip
    with pytest.raises(ConfigError, match="no accelerometer_random_walk in the noise model p.yaml"):
        to_kalibr_yaml(_cal(), rate_hz=100.0, noise_model=m, noise_source="p.yaml")
    text = to_kalibr_yaml(_cal(), rate_hz=100.0, noise_model=m, assume_noise=True)
    lines = {ln.split(":")[0]: ln for ln in text.splitlines() if not ln.startswith("#")}
    assert lines["accelerometer_random_walk"].endswith("# assumed, not measured")
    assert lines["gyroscope_random_walk"].endswith("(file)")
    assert NoiseModel().kalibr() == {}
