"""Calibration files: strapcal JSON/YAML, imucal import/export, Kalibr imu.yaml."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import polars as pl
import pytest

from strapcal.apply import apply_calibration
from strapcal.calfile import (
    Calibration,
    SensorCalibration,
    dumps_calibration,
    from_imucal_json,
    loads_calibration,
    to_imucal_json,
    to_kalibr_yaml,
)
from strapcal.errors import ConfigError
from strapcal.models import ACC_PARAMS, GYR_PARAMS


def _cal(snl: float = 0.0) -> Calibration:
    pa = dict(
        zip(
            ACC_PARAMS,
            [2e-3, -1e-3, 1.5e-3, 0.1, -0.2, 0.05, 0.01, -0.02, 0.03, snl, 0, 0],
            strict=True,
        )
    )
    pg = dict(
        zip(
            GYR_PARAMS,
            [3e-3, -2e-3, 1e-3, 2e-3, -1e-3, 4e-3, 0.8, -0.5, 0.3, 0.03, -0.02, 0.01],
            strict=True,
        )
    )
    pa["theta_zx"] = None  # unobservable: stored as null, applied as 0
    acc = SensorCalibration(sensor="acc", raw_unit="counts", offset=(12.0, -30.0, 55.0),
                            scale=(16384.0, 16300.0, 16450.0), values=pa,
                            se=dict.fromkeys(ACC_PARAMS, 1e-4))  # fmt: skip
    gyr = SensorCalibration(sensor="gyr", raw_unit="counts", offset=(-20.0, 8.0, 3.0),
                            scale=(131.0, 130.0, 132.0), values=pg)  # fmt: skip
    return Calibration(unit="u1", session="s1", date="2026-12-12", method="ferraris",
                       sensor_model="mpu6050", acc=acc, gyr=gyr, tool_version="0.1.0",
                       input_hashes={"samples.parquet": "ab" * 32})  # fmt: skip


def _raw(n: int = 50) -> pl.DataFrame:
    rng = np.random.default_rng(np.random.SeedSequence(7))
    a = rng.normal(scale=9000.0, size=(n, 3))
    g = rng.normal(scale=3000.0, size=(n, 3))
    return pl.DataFrame({**{f"acc_{c}": a[:, i] for i, c in enumerate("xyz")},
                         **{f"gyr_{c}": g[:, i] for i, c in enumerate("xyz")}})  # fmt: skip


def _xyz(df: pl.DataFrame, s: str) -> np.ndarray:
    return df.select([f"{s}_{c}" for c in "xyz"]).to_numpy()


@pytest.mark.parametrize("fmt", ["json", "yaml"])
def test_round_trip(fmt: str) -> None:
    cal = _cal()
    back = loads_calibration(dumps_calibration(cal, fmt=fmt))  # type: ignore[arg-type]
    assert back.acc.values == cal.acc.values and back.acc.se == cal.acc.se
    assert back.acc.observable["theta_zx"] is False and back.acc.observable["b_x"] is True
    assert back.gyr is not None and cal.gyr is not None
    assert back.gyr.values == cal.gyr.values and back.gyr.scale == cal.gyr.scale
    assert (back.acc.offset, back.acc.scale) == (cal.acc.offset, cal.acc.scale)
    assert back.input_hashes == cal.input_hashes and back.format_version == 1


def test_refuses_unknown_version_and_other_sensor() -> None:
    doc = json.loads(dumps_calibration(_cal()))
    doc["format_version"] = 99
    with pytest.raises(ConfigError, match="format_version 99 is not supported"):
        loads_calibration(json.dumps(doc), source="cal.json")
    with pytest.raises(ConfigError, match="for sensor model 'mpu6050', the data are 'si'"):
        loads_calibration(dumps_calibration(_cal()), sensor_model="si")
    with pytest.raises(ConfigError, match="imucal file"):
        loads_calibration(to_imucal_json(_cal()))


def test_imucal_export_import_preserves_the_calibration() -> None:
    cal = _cal()
    back = from_imucal_json(to_imucal_json(cal), unit="u1", session="s1", sensor_model="mpu6050")
    raw = _raw()
    a = apply_calibration(cal, raw, acc_raw_unit="counts", gyr_raw_unit="counts")
    b = apply_calibration(back, raw, acc_raw_unit="counts", gyr_raw_unit="counts")
    np.testing.assert_allclose(_xyz(b, "acc"), _xyz(a, "acc"), rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(_xyz(b, "gyr"), _xyz(a, "gyr"), rtol=1e-10, atol=1e-9)


def test_imucal_itself_reads_our_export() -> None:
    imucal = pytest.importorskip("imucal")
    cal = _cal()
    info = imucal.FerrarisCalibrationInfo.from_json(to_imucal_json(cal))
    raw = _raw()
    ours = apply_calibration(cal, raw, acc_raw_unit="counts", gyr_raw_unit="counts")
    acc, gyr = info.calibrate(
        _xyz(raw, "acc"), _xyz(raw, "gyr"), acc_unit="counts", gyr_unit="counts"
    )
    np.testing.assert_allclose(acc, _xyz(ours, "acc"), rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(gyr, _xyz(ours, "gyr"), rtol=1e-10, atol=1e-9)


def test_imucal_export_refuses_nonlinearity() -> None:
    with pytest.raises(ConfigError, match="S_nl"):
        to_imucal_json(_cal(snl=1e-4))


_MEASURED = {"accelerometer_noise_density": 2e-3, "accelerometer_random_walk": 1e-4,
             "gyroscope_noise_density": 1e-4, "gyroscope_random_walk": 1e-5}  # fmt: skip


def test_kalibr_refuses_unmeasured_noise_unless_assumed() -> None:
    with pytest.raises(ConfigError, match="no measured noise model.*--assume-noise"):
        to_kalibr_yaml(_cal(), rate_hz=200.0)
    half = replace(_cal(), noise={"gyroscope_noise_density": 1e-4})
    with pytest.raises(ConfigError, match="no measured accelerometer_noise_density"):
        to_kalibr_yaml(half, rate_hz=200.0)
    text = to_kalibr_yaml(half, rate_hz=200.0, assume_noise=True)
    import yaml

    doc = yaml.safe_load(text)
    assert doc["gyroscope_noise_density"] == pytest.approx(1e-4)  # the measured one is kept
    assert "ASSUMED, NOT MEASURED" in text
    for line in text.splitlines():
        if line.startswith("accelerometer_noise_density"):
            assert line.endswith("# assumed, not measured")
        if line.startswith("gyroscope_noise_density"):
            assert line.endswith("# measured")


def test_kalibr_measured_noise_is_written_as_measured() -> None:
    text = to_kalibr_yaml(replace(_cal(), noise=_MEASURED), rate_hz=200.0)
    assert "ASSUMED" not in text and "accelerometer_noise_density: 2.000000e-03" in text
    assert "update_rate: 200" in text
    import yaml

    assert yaml.safe_load(text)["gyroscope_random_walk"] == pytest.approx(1e-5)


def test_kalibr_noise_density_from_allan_of_white_noise() -> None:
    from strapcal.calfile import noise_from_allan
    from strapcal.report.noise import allan_deviation

    rng = np.random.default_rng(np.random.SeedSequence(9))
    rate = 100.0
    # white noise of density 0.01 deg/s/sqrt(Hz): per-sample sd = density * sqrt(rate)
    res = [allan_deviation(channel=f"gyr_{c}", values=rng.normal(scale=0.1, size=20000), rate_hz=rate, gyro=True)
           for c in "xyz"]  # fmt: skip
    noise = noise_from_allan(res)
    assert noise["gyroscope_noise_density"] == pytest.approx(0.01 * np.pi / 180.0, rel=0.1)
    with pytest.raises(ConfigError, match="no measured accelerometer_noise_density"):
        to_kalibr_yaml(replace(_cal(), noise=noise), rate_hz=rate)  # gyro channels only
    text = to_kalibr_yaml(replace(_cal(), noise=noise), rate_hz=rate, assume_noise=True)
    assert "gyroscope_noise_density: " in text
    assert "ASSUMED, NOT MEASURED" in text and "gyroscope_random_walk" in text
