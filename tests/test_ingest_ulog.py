"""PX4 ULog reader on the real pyulog test logs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from strapcal.errors import InputError
from strapcal.ingest import parse_ulog, read_ulog

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "px4_ulog"


def _log(name: str) -> Path:
    path = DATA / name
    if not path.exists():
        pytest.skip(
            f"{name} not found: ../shared/data/px4_ulog/ is only present beside a development "
            "checkout"
        )
    return path


def _raw(path: Path, topic: str, instance: int) -> dict[str, np.ndarray]:
    from pyulog import ULog

    log = ULog(str(path), [topic])
    return dict(log.get_dataset(topic, instance).data)


@pytest.mark.parametrize("instance", [0, 1, 2])
def test_small_log_instances_with_temperature(instance: int) -> None:
    path = _log("sample_log_small.ulg")
    res = read_ulog(path, instance=instance)
    acc = _raw(path, "sensor_accel", instance)
    gyr = _raw(path, "sensor_gyro", instance)
    s = res.samples
    assert s.height == acc["x"].size == 6
    ts = acc["timestamp_sample"].astype(np.float64) * 1e-6
    np.testing.assert_allclose(s["t"].to_numpy(), ts - ts[0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(s["acc_x"].to_numpy(), acc["x"].astype(np.float64))
    np.testing.assert_array_equal(s["temp_c"].to_numpy(), acc["temperature"].astype(np.float64))
    # accel and gyro of one instance share timestamp_sample in this log: taken as is
    np.testing.assert_array_equal(gyr["timestamp_sample"], acc["timestamp_sample"])
    np.testing.assert_array_equal(s["gyr_z"].to_numpy(), gyr["z"].astype(np.float64))
    assert res.raw_units == {"acc": "m/s^2", "gyr": "rad/s", "temp": "degC"}
    assert res.sensor_model == "si_rad"
    assert 20.0 < float(s["temp_c"].mean()) < 50.0  # type: ignore[arg-type]
    norm = np.linalg.norm(s.select("acc_x", "acc_y", "acc_z").to_numpy(), axis=1)
    assert np.all(np.abs(norm - 9.81) < 0.5)


def test_instances_differ_and_unknown_instance_refused() -> None:
    path = _log("sample_log_small.ulg")
    t0 = read_ulog(path, instance=0).samples["temp_c"][0]
    t1 = read_ulog(path, instance=1).samples["temp_c"][0]
    assert t0 != t1
    with pytest.raises(
        InputError, match="instance 5 has no sensor_accel \\+ sensor_gyro pair; instances: 0, 1, 2"
    ):
        read_ulog(path, instance=5)


def test_sensor_combined_fallback() -> None:
    path = _log("sample.ulg")
    res = read_ulog(path)
    raw = _raw(path, "sensor_combined", 0)
    s = res.samples
    assert s.height == 17_070
    assert s["temp_c"].null_count() == s.height
    np.testing.assert_array_equal(s["gyr_y"].to_numpy(), raw["gyro_rad[1]"].astype(np.float64))
    np.testing.assert_array_equal(
        s["acc_z"].to_numpy(), raw["accelerometer_m_s2[2]"].astype(np.float64)
    )
    assert res.raw_units["gyr"] == "rad/s"
    assert res.sample_rate_hz == pytest.approx(250.0, rel=1e-6)
    assert any("read sensor_combined (no temperature)" in w for w in res.warnings)
    with pytest.raises(InputError, match="has only sensor_combined"):
        read_ulog(path, instance=1)


def test_declared_rate_checked_against_log() -> None:
    path = _log("sample.ulg")
    with pytest.raises(
        InputError, match="declared 500 Hz but timestamps give 250 Hz \\(median dt 4 ms\\)"
    ):
        read_ulog(path, sample_rate_hz=500.0)


def test_not_a_ulog() -> None:
    with pytest.raises(InputError, match="x.ulg: not a readable ULog file"):
        parse_ulog(b"this is not a log file at all" * 10, source="x.ulg")
    with pytest.raises(InputError, match="x.ulg: the file is empty"):
        parse_ulog(b"", source="x.ulg")
