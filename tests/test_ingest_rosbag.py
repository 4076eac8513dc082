"""ROS bag reader on ROS 1 and ROS 2 bags written with the ``rosbags`` library's own writers."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import pytest

from strapcal.errors import InputError
from strapcal.ingest import read_rosbag
from strapcal.ingest.recording import guess_format, read_recording

RATE = 200.0
N = 600
T0_NS = 1_717_000_000_123_000_000  # 2024-05-29T16:26:40 UTC


def _truth(n: int = N) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    stamps = T0_NS + np.round(np.arange(n) * 1e9 / RATE).astype(np.int64)
    acc = np.array([0.2, -0.1, 9.81]) + rng.normal(0, 0.02, (n, 3))
    gyr = np.array([0.001, -0.002, 0.0005]) + rng.normal(0, 0.001, (n, 3))
    return stamps, acc, gyr


def _write(
    path: Path,
    kind: str,
    *,
    topics: tuple[str, ...] = ("/imu/data",),
    zero_stamp_at: int | None = None,
    no_gyro: bool = False,
    temperature: bool = False,
) -> Path:
    """A bag of ``kind`` ``ros1``, ``db3`` or ``mcap``, with sensor_msgs/Imu on ``topics``."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = kind == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    t = ts.types
    imu_t, hdr_t, time_t = (
        t["sensor_msgs/msg/Imu"],
        t["std_msgs/msg/Header"],
        t["builtin_interfaces/msg/Time"],
    )
    vec_t, quat_t, temp_t = (
        t["geometry_msgs/msg/Vector3"],
        t["geometry_msgs/msg/Quaternion"],
        t["sensor_msgs/msg/Temperature"],
    )
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr

    def header(i: int, ns: int) -> object:
        extra = {"seq": i} if ros1 else {}
        return hdr_t(**extra, stamp=time_t(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="imu")

    stamps, acc, gyr = _truth()
    cov = np.zeros(9)
    gyr_cov = np.array([-1.0] + [0.0] * 8) if no_gyro else cov
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        writer: object = Writer1(path)
    else:
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        plugin = StoragePlugin.SQLITE3 if kind == "db3" else StoragePlugin.MCAP
        writer = Writer2(path, version=9, storage_plugin=plugin)
    with writer as w:  # type: ignore[attr-defined]
        conns = [w.add_connection(tp, "sensor_msgs/msg/Imu", typestore=ts) for tp in topics]
        tconn = (
            w.add_connection("/imu/temperature", "sensor_msgs/msg/Temperature", typestore=ts)
            if temperature
            else None
        )
        for i in range(N):
            ns = 0 if i == zero_stamp_at else int(stamps[i])
            msg = imu_t(
                header=header(i, ns),
                orientation=quat_t(x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=np.array([-1.0] + [0.0] * 8),  # no orientation: fine
                angular_velocity=vec_t(x=gyr[i, 0], y=gyr[i, 1], z=gyr[i, 2]),
                angular_velocity_covariance=gyr_cov,
                linear_acceleration=vec_t(x=acc[i, 0], y=acc[i, 1], z=acc[i, 2]),
                linear_acceleration_covariance=cov,
            )
            received = int(stamps[i]) + 1000 + (i % 7) * 200_000  # the recorder's jittery clock
            for c in conns:
                w.write(c, received, ser(msg, "sensor_msgs/msg/Imu"))
            if tconn is not None and i % 100 == 0:
                tmsg = temp_t(
                    header=header(i, int(stamps[i])), temperature=30.0 + i / 100, variance=0.0
                )
                w.write(tconn, int(stamps[i]) + 1000, ser(tmsg, "sensor_msgs/msg/Temperature"))
    return path


@pytest.mark.parametrize(("kind", "name"), [("ros1", "x.bag"), ("db3", "x2"), ("mcap", "x3")])
def test_imu_topic_of_each_bag_kind(tmp_path: Path, kind: str, name: str) -> None:
    bag = _write(tmp_path / name, kind)
    stamps, acc, gyr = _truth()
    paths = [bag]
    if kind != "ros1":  # a ROS 2 bag is its folder, or the storage file inside it
        paths.append(next(bag.glob(f"*.{kind}")))
    for path in paths:
        assert guess_format(path) == "rosbag"
        res = read_recording(path)
        s = res.samples
        assert res.topic == "/imu/data"
        assert s.height == N
        # header.stamp, not the recorder's receive time
        np.testing.assert_allclose(s["t"].to_numpy(), (stamps - stamps[0]) * 1e-9, atol=1e-12)
        np.testing.assert_array_equal(s.select("acc_x", "acc_y", "acc_z").to_numpy(), acc)
        np.testing.assert_array_equal(s.select("gyr_x", "gyr_y", "gyr_z").to_numpy(), gyr)
        assert s["temp_c"].null_count() == N
        assert res.sample_rate_hz == pytest.approx(RATE, rel=1e-9)
        assert res.raw_units == {"acc": "m/s^2", "gyr": "rad/s", "temp": "degC"}
        start = dt.datetime.fromtimestamp(T0_NS // 10**9, tz=dt.UTC)
        assert res.start_utc == start.isoformat(timespec="seconds") == "2024-05-29T16:26:40+00:00"


def test_temperature_topic_interpolated(tmp_path: Path) -> None:
    res = read_rosbag(_write(tmp_path / "t.bag", "ros1", temperature=True))
    temp = res.samples["temp_c"].to_numpy()
    # 30 + i/100 at every 100th message, linear in between: exact on the line
    np.testing.assert_allclose(temp[:501], 30.0 + np.arange(501) / 100, atol=1e-9)
    assert np.isfinite(temp).all()  # held one step past the last temperature message


def test_topic_choice(tmp_path: Path) -> None:
    bag = _write(tmp_path / "two.bag", "ros1", topics=("/imu0", "/imu1"))
    with pytest.raises(InputError, match="2 sensor_msgs/Imu topics \\(/imu0, /imu1\\); choose"):
        read_rosbag(bag)
    assert read_rosbag(bag, topic="/imu1").topic == "/imu1"
    with pytest.raises(InputError, match="--topic /cam: no sensor_msgs/Imu messages on it; IMU "
                       "topics: /imu0, /imu1"):  # fmt: skip
        read_rosbag(bag, topic="/cam")


def test_bad_bags_are_one_line_errors(tmp_path: Path) -> None:
    zero = _write(tmp_path / "zero.bag", "ros1", zero_stamp_at=10)
    with pytest.raises(InputError, match="1 of 600 IMU messages have a zero header.stamp"):
        read_rosbag(zero)
    nogyr = _write(tmp_path / "nogyr", "mcap", no_gyro=True)
    with pytest.raises(InputError, match="600 of 600 IMU messages mark angular_velocity as absent"):
        read_rosbag(nogyr)
    # a bag with no IMU topic names what it has
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    other = tmp_path / "other.bag"
    with Writer(other) as w:
        c = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        msg = ts.types["std_msgs/msg/String"](data="hi")
        w.write(c, T0_NS, ts.serialize_ros1(msg, "std_msgs/msg/String"))
    with pytest.raises(InputError) as exc:
        read_rosbag(other)
    assert "no sensor_msgs/Imu topic; the bag has: /chatter (std_msgs/msg/String)" in str(exc.value)
    assert "\n" not in str(exc.value)
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 40)
    with pytest.raises(InputError, match="junk.bag: not a readable ROS bag"):
        read_rosbag(junk)
