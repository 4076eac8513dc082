"""``strapcal import`` and ``strapcal calibrate`` on the logs users have: PX4 ULog (the real shared
logs), ArduPilot DataFlash and ROS bags (written by their libraries' own writers); the session's
device_id, sensor temperature and the recording's own date."""

from __future__ import annotations

import datetime as dt
import json
import os
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from strapcal.cli import app
from strapcal.datasets import SESSION_FILE, parse_session_yaml
from strapcal.ingest.session import load_session
from test_calibrate_cli import _dirs, _recording
from test_ingest_dataflash import _write as write_dataflash
from test_ingest_rosbag import T0_NS
from test_ingest_rosbag import _write as write_bag
from test_ingest_ulog import _log

runner = CliRunner()


def _invoke(*args: object) -> tuple[int, str, str]:
    res = runner.invoke(app, [str(a) for a in args])
    return res.exit_code, res.stdout, res.stderr


def _session(project: Path, unit: str, session: str) -> tuple[dict, dict]:
    folder = project / "datasets" / unit / session
    doc = yaml.safe_load((folder / SESSION_FILE).read_text())
    files = {p.name: p.read_bytes() for p in folder.iterdir()}
    _samples, row = load_session(files, unit=unit, session=session)
    return doc, row


def test_import_small_ulog_keeps_device_id_temperature_and_date(tmp_path: Path) -> None:
    log = _log("sample_log_small.ulg")
    code, _, err = _invoke("import", log, "--unit", "px4", "--session", "s", "-C", tmp_path)
    assert code == 0, err
    assert "imported 1298 samples" in err
    doc, row = _session(tmp_path, "px4", "s")
    assert doc["device_id"] == row["device_id"] == 2424842
    assert doc["date"] == row["date"] == "2021-04-21T06:30:58+00:00"
    assert doc["date_source"] == "recording"
    assert 40.0 < doc["sensor_temperature_c"] < 40.5  # sensor_accel instance 0: 40.03..40.36 C
    # --topic/--instance read one raw sensor, with its own id
    code, _, err = _invoke(
        "import", log, "--unit", "px4", "--session", "raw1", "--topic", "sensor_accel",
        "--instance", "1", "-C", tmp_path,
    )  # fmt: skip
    assert code == 0, err
    doc, _ = _session(tmp_path, "px4", "raw1")
    assert doc["device_id"] == 3670050 and 28.0 < doc["sensor_temperature_c"] < 28.5


def test_log_without_a_date_says_unknown(tmp_path: Path) -> None:
    code, _, err = _invoke(
        "import", _log("sample.ulg"), "--unit", "px4", "--session", "old", "-C", tmp_path
    )
    assert code == 0, err
    assert "the date is recorded as unknown" in err
    doc, row = _session(tmp_path, "px4", "old")
    assert doc["date"] == "unknown" and doc["date_source"] == "unknown"
    assert row["date"] is None and row["device_id"] is None
    assert "sensor_temperature_c" not in doc
    today = dt.datetime.now(dt.UTC).date().isoformat()
    assert today not in (tmp_path / "datasets/px4/old" / SESSION_FILE).read_text()


def test_csv_date_is_the_files_and_said(tmp_path: Path) -> None:
    csv = tmp_path / "rec.csv"
    _recording(_dirs("eighteen_position")[:2], seed=4).write_csv(csv)
    when = dt.datetime(2020, 3, 4, 12, 0, tzinfo=dt.UTC).timestamp()
    os.utime(csv, (when, when))
    code, _, err = _invoke("import", csv, "--unit", "u", "--session", "s", "-C", tmp_path / "p")
    assert code == 0, err
    assert "date 2020-03-04 is the file's modification date" in err
    doc, _ = _session(tmp_path / "p", "u", "s")
    assert doc["date"] == "2020-03-04" and doc["date_source"] == "file_mtime"
    assert doc["sensor_temperature_c"] == 25.0
    code, _, err = _invoke(
        "import", csv, "--unit", "u", "--session", "d", "--date", "2019-01-02", "-C", tmp_path / "p"
    )
    assert code == 0, err
    doc, _ = _session(tmp_path / "p", "u", "d")
    assert (doc["date"], doc["date_source"]) == ("2019-01-02", "given")


def test_device_id_option(tmp_path: Path) -> None:
    log = _log("sample.ulg")
    for bad in ("abc", "-3", "1.5"):
        code, out, err = _invoke(
            "import", log, "--unit", "u", "--session", "s", "--device-id", bad, "-C", tmp_path
        )
        assert code != 0
        lines = err.strip().splitlines()
        assert len(lines) == 1 and f"--device-id {bad!r} is not a non-negative integer" in lines[0]
        assert not (tmp_path / "datasets").exists()
    code, _, err = _invoke(
        "import", log, "--unit", "u", "--session", "s", "--device-id", "0x25000a", "-C", tmp_path
    )
    assert code == 0, err
    doc, row = _session(tmp_path, "u", "s")
    assert doc["device_id"] == row["device_id"] == 0x25000A == 2424842


def test_import_dataflash_and_bags(tmp_path: Path) -> None:
    df = write_dataflash(tmp_path / "00000007.BIN")
    code, _, err = _invoke(
        "import", df, "--unit", "ap", "--session", "imu1", "--instance", "1", "-C", tmp_path / "p"
    )
    assert code == 0, err
    doc, row = _session(tmp_path / "p", "ap", "imu1")
    assert doc["device_id"] == row["device_id"] == 3015682
    assert doc["date"].startswith("2024-02-05T") and doc["sensor_model"] == "si_rad"
    assert 35.0 < doc["sensor_temperature_c"] < 37.0  # instance 1: 35 -> 37 C
    for kind, name in (("ros1", "a.bag"), ("db3", "b"), ("mcap", "c")):
        bag = write_bag(tmp_path / name, kind, topics=("/imu0", "/imu1"))
        sid = name.replace(".", "-")
        code, _, err = _invoke(
            "import", bag, "--unit", "cam", "--session", sid, "-C", tmp_path / "p"
        )
        assert code != 0 and "choose one with --topic" in err and len(err.strip().splitlines()) == 1
        code, _, err = _invoke(
            "import", bag, "--unit", "cam", "--session", sid, "--topic", "/imu1",
            "-C", tmp_path / "p",
        )  # fmt: skip
        assert code == 0, err
        doc, _ = _session(tmp_path / "p", "cam", sid)
        start = dt.datetime.fromtimestamp(T0_NS // 10**9, tz=dt.UTC).isoformat()
        assert doc["date"] == start and "device_id" not in doc
    meta = parse_session_yaml(
        (tmp_path / "p/datasets/cam/b" / SESSION_FILE).read_bytes(), source="session.yaml"
    )
    assert meta.date_source == "recording"
    code, _, err = _invoke(
        "import", df, "--unit", "ap", "--session", "x", "--topic", "/imu", "-C", tmp_path / "p"
    )
    assert code != 0 and "--topic '/imu' is not a DataFlash IMU message" in err


def test_calibrate_reads_a_bag_as_the_same_recording_in_csv(tmp_path: Path) -> None:
    """One recording, as CSV (deg/s) and as a ROS 2 bag (rad/s, ROS time): same calibration."""
    frame = _recording(_dirs("eighteen_position"), seed=1)
    csv = tmp_path / "eighteen.csv"
    frame.write_csv(csv)
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = ts.types
    bag = tmp_path / "eighteen_bag"
    t = frame["t"].to_numpy()
    stamps = T0_NS + np.round(t * 1e9).astype(np.int64)
    acc = frame.select("acc_x", "acc_y", "acc_z").to_numpy()
    gyr = np.radians(frame.select("gyr_x", "gyr_y", "gyr_z").to_numpy())
    vec, zeros = types["geometry_msgs/msg/Vector3"], np.zeros(9)
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ts)
        for i, ns in enumerate(stamps):
            stamp = types["builtin_interfaces/msg/Time"](
                sec=int(ns) // 10**9, nanosec=int(ns) % 10**9
            )
            msg = types["sensor_msgs/msg/Imu"](
                header=types["std_msgs/msg/Header"](stamp=stamp, frame_id="imu"),
                orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=zeros,
                angular_velocity=vec(x=gyr[i, 0], y=gyr[i, 1], z=gyr[i, 2]),
                angular_velocity_covariance=zeros,
                linear_acceleration=vec(x=acc[i, 0], y=acc[i, 1], z=acc[i, 2]),
                linear_acceleration_covariance=zeros,
            )
            w.write(conn, int(ns), ts.serialize_cdr(msg, "sensor_msgs/msg/Imu"))

    def calibrate(path: Path, *extra: str) -> dict:
        code, out, err = _invoke(
            "calibrate", path, "--protocol", "eighteen_position", "--json", *extra
        )
        assert code == 0, err
        return {
            (c["sensor"], c["method"], c["parameter"]): c["value"]
            for c in json.loads(out)["coefficients"]
        }

    want = calibrate(csv)
    got = calibrate(bag, "--raw-units", "acc=m/s^2,gyr=rad/s")
    acc_keys = [k for k in want if k[0] == "acc"]
    assert acc_keys and set(got) == set(want)
    for k in acc_keys:
        # stamps rounded to the nanosecond, so segment edges may move by a sample at most
        assert got[k] == pytest.approx(want[k], rel=1e-6, abs=1e-9), k
    # a log's units are its own: with none declared they are taken from it, and a declared
    # unit the log does not hold is refused, in one line
    assert calibrate(bag) == got
    code, _, err = _invoke(
        "calibrate", bag, "--protocol", "eighteen_position", "--raw-units", "acc=m/s^2,gyr=deg/s"
    )
    assert code != 0 and "holds gyr in rad/s, not deg/s" in err
    assert len(err.strip().splitlines()) == 1


BASE = (
    "unit: u\nsession: s\nsensor_model: si_rad\nraw_units: {acc: m/s^2, gyr: rad/s}\n"
    "sample_rate_hz: 100\nprotocol: none\n"
)


def test_session_yaml_device_id_and_date_fields() -> None:
    from strapcal.errors import ConfigError

    meta = parse_session_yaml(
        BASE + "date: unknown\ndate_source: unknown\ndevice_id: 2424842\n", source="s.yaml"
    )
    assert (meta.date, meta.device_id) == ("unknown", 2424842)
    for bad, match in (
        ("date: unknown\ndevice_id: '12'\n", "field 'device_id' must be a non-negative integer"),
        ("date: unknown\ndevice_id: -1\n", "field 'device_id' must be a non-negative integer"),
        ("date: unknown\ndevice_id: true\n", "field 'device_id' must be a non-negative integer"),
        ("date: sometime\n", "field 'date' 'sometime' is not an ISO 8601 date"),
        ("date: '2020-01-01'\ndate_source: mtime\n", "field 'date_source' 'mtime' is not known"),
    ):
        with pytest.raises(ConfigError, match=match):
            parse_session_yaml(BASE + bad, source="s.yaml")
