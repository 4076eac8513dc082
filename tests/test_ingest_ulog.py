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
    assert res.topic == f"sensor_accel/sensor_gyro instance {instance}"
    assert res.device_id == int(_raw(path, "sensor_accel", instance)["device_id"][0])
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
    # an old log: no sensor_selection, so neither the sensor's id nor its temperature is known
    assert res.device_id is None
    assert any("no sensor_selection in the log" in w for w in res.warnings)
    # and no GPS: the log's clock gives no date
    assert res.start_utc is None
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


def test_small_log_reads_sensor_combined_with_device_id_temperature_and_date() -> None:
    """The small log's raw topics hold 6 messages each, sensor_combined 1298: the data is there."""
    path = _log("sample_log_small.ulg")
    res = read_ulog(path)
    raw = _raw(path, "sensor_combined", 0)
    s = res.samples
    assert res.topic == "sensor_combined"
    assert s.height == raw["timestamp"].size == 1298
    np.testing.assert_array_equal(s["gyr_x"].to_numpy(), raw["gyro_rad[0]"].astype(np.float64))
    assert res.sample_rate_hz > 150.0
    assert any("--topic sensor_accel reads those" in w for w in res.warnings)
    # the sensor behind it is the one sensor_selection names; its device_id and temperature
    selected = int(_raw(path, "sensor_selection", 0)["accel_device_id"][0])
    assert res.device_id == selected == 2424842
    accel = _raw(path, "sensor_accel", 0)
    assert int(accel["device_id"][0]) == selected
    temp = s["temp_c"].to_numpy()
    assert s["temp_c"].null_count() == 0
    t_acc = accel["timestamp_sample"].astype(np.float64) * 1e-6
    t_comb = raw["timestamp"].astype(np.float64) * 1e-6
    # at the sensor_accel sample times the temperature is that topic's own
    for k in range(t_acc.size):
        j = int(np.argmin(np.abs(t_comb - t_acc[k])))
        if abs(t_comb[j] - t_acc[k]) < 1e-3:
            assert temp[j] == pytest.approx(float(accel["temperature"][k]), abs=0.02)
    assert temp.min() >= float(accel["temperature"].min()) - 1e-6
    assert temp.max() <= float(accel["temperature"].max()) + 1e-6
    # the start time from the GPS: UTC of the first GPS fix minus the boot-clock difference
    gps = _raw(path, "vehicle_gps_position", 0)
    utc0 = (float(gps["time_utc_usec"][0]) - float(gps["timestamp"][0]) + t_comb[0] * 1e6) * 1e-6
    import datetime as dt

    want = dt.datetime.fromtimestamp(utc0, tz=dt.UTC).isoformat(timespec="seconds")
    assert res.start_utc == want
    assert want.startswith("2021-04-21T")


def test_topic_chooses_and_missing_topic_is_one_line() -> None:
    path = _log("sample_log_small.ulg")
    assert read_ulog(path, topic="sensor_accel").samples.height == 6
    assert read_ulog(path, topic="sensor_gyro", instance=2).topic.endswith("instance 2")
    assert read_ulog(path, topic="sensor_combined").samples.height == 1298
    with pytest.raises(InputError) as exc:
        read_ulog(path, topic="vehicle_imu")
    msg = str(exc.value)
    assert "\n" not in msg and "--topic 'vehicle_imu' is not a PX4 IMU topic" in msg
    assert "sensor_combined (1298 messages)" in msg
    with pytest.raises(InputError, match="sensor_combined has instance 0 only; --instance 1"):
        read_ulog(path, topic="sensor_combined", instance=1)
    old = _log("sample.ulg")
    with pytest.raises(
        InputError,
        match="--topic sensor_accel: not in the log; its IMU topics: "
        "sensor_combined \\(17070 messages\\)",
    ):
        read_ulog(old, topic="sensor_accel")


def test_log_without_imu_topic_lists_its_topics() -> None:
    """The real small log with its IMU topics renamed (same length, so the file stays valid)."""
    data = _log("sample_log_small.ulg").read_bytes()
    for name, other in ((b"sensor_combined", b"sensor_combinex"), (b"sensor_accel", b"sensor_accex"),
                        (b"sensor_gyro", b"sensor_gyrx")):  # fmt: skip
        data = data.replace(name, other)
    with pytest.raises(InputError) as exc:
        parse_ulog(data, source="noimu.ulg")
    msg = str(exc.value)
    assert msg.startswith("noimu.ulg: no IMU topic")
    assert "sensor_combinex" in msg and "vehicle_attitude" in msg and "\n" not in msg
