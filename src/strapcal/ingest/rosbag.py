"""ROS bag reader: ROS 1 ``.bag`` and ROS 2 bags (``.db3``/``.mcap`` file or bag folder), via the
pure-Python :mod:`rosbags` library (no ROS install).

The samples are the ``sensor_msgs/Imu`` messages of one topic (``--topic``; a bag with one IMU
topic needs none): ``linear_acceleration`` [m/s^2] and ``angular_velocity`` [rad/s] at their
``header.stamp`` (the sensor's time, not the time the recorder received them). A topic of
``sensor_msgs/Temperature`` messages gives ``temp_c`` (interpolated at the IMU stamps): the one
named ``temperature_topic``, or the only one in the bag.

``sensor_msgs/Imu`` says that element 0 of a covariance of ``-1`` means the field carries no
estimate: such an accelerometer or gyro field, like a zero ``header.stamp``, is an error, not
data. The start time is the UTC of the first stamp (ROS time is Unix time; a bag recorded on
simulated time has no date).

Units: m/s^2 and rad/s (sensor model ``si_rad``), degrees C.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from strapcal.errors import InputError
from strapcal.ingest.logs import LogResult, finish_log, interp_temperature, utc_iso

__all__ = ["IMU_TYPE", "ROSBAG_SUFFIXES", "TEMPERATURE_TYPE", "is_rosbag", "read_rosbag"]

IMU_TYPE = "sensor_msgs/msg/Imu"
TEMPERATURE_TYPE = "sensor_msgs/msg/Temperature"
#: File suffixes of bags (a ROS 2 bag may also be given as its folder).
ROSBAG_SUFFIXES = (".bag", ".db3", ".mcap")


def is_rosbag(path: Path) -> bool:
    """A bag file by its suffix, or a ROS 2 bag folder (one with a ``metadata.yaml``)."""
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.suffix.lower() in ROSBAG_SUFFIXES


def _open(path: Path) -> Any:
    from rosbags.highlevel import AnyReader

    return AnyReader([path])


def _stamp(msg: Any) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def read_rosbag(
    path: str | Path,
    *,
    topic: str | None = None,
    temperature_topic: str | None = None,
    sample_rate_hz: float | None = None,
    check_rate: bool = True,
) -> LogResult:
    """Read the IMU samples of a ROS 1 or ROS 2 bag (see the module docstring).

    Parameters
    ----------
    path
        A ``.bag`` (ROS 1), a ``.db3``/``.mcap`` file or a ROS 2 bag folder.
    topic
        The ``sensor_msgs/Imu`` topic; ``None`` when the bag has exactly one.
    temperature_topic
        A ``sensor_msgs/Temperature`` topic; ``None``: the only one, if any.
    sample_rate_hz
        Declared rate; ``None`` takes it from the stamps.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or bag folder")
    if path.is_file() and path.stat().st_size == 0:
        raise InputError(f"{path}: the file is empty")
    try:
        with _open(path) as reader:
            return _read(reader, path, topic, temperature_topic, sample_rate_hz, check_rate)
    except InputError:
        raise
    except Exception as exc:  # rosbags' reader errors, and corrupt message data
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise InputError(f"{path}: not a readable ROS bag: {first}") from None


def _listing(conns: list[Any]) -> str:
    seen = sorted({(c.topic, c.msgtype) for c in conns})
    return ", ".join(f"{t} ({m})" for t, m in seen) or "no topics"


def _read(
    reader: Any,
    path: Path,
    topic: str | None,
    temperature_topic: str | None,
    sample_rate_hz: float | None,
    check_rate: bool,
) -> LogResult:
    conns = list(reader.connections)
    imu_topics = sorted({c.topic for c in conns if c.msgtype == IMU_TYPE})
    if not imu_topics:
        raise InputError(f"{path}: no sensor_msgs/Imu topic; the bag has: {_listing(conns)}")
    if topic is None:
        if len(imu_topics) > 1:
            raise InputError(
                f"{path}: {len(imu_topics)} sensor_msgs/Imu topics ({', '.join(imu_topics)}); "
                "choose one with --topic"
            )
        topic = imu_topics[0]
    elif topic not in imu_topics:
        raise InputError(
            f"{path}: --topic {topic}: no sensor_msgs/Imu messages on it; IMU topics: "
            f"{', '.join(imu_topics)}"
        )
    temp_topics = sorted({c.topic for c in conns if c.msgtype == TEMPERATURE_TYPE})
    if temperature_topic is not None and temperature_topic not in temp_topics:
        raise InputError(
            f"{path}: --temperature-topic {temperature_topic}: no sensor_msgs/Temperature "
            f"messages on it; temperature topics: {', '.join(temp_topics) or 'none'}"
        )
    if temperature_topic is None and len(temp_topics) == 1:
        temperature_topic = temp_topics[0]

    stamps: list[int] = []
    rows: list[tuple[float, ...]] = []
    no_acc = no_gyr = zero = 0
    imu_conns = [c for c in conns if c.topic == topic and c.msgtype == IMU_TYPE]
    for conn, _t, raw in reader.messages(connections=imu_conns):
        msg = reader.deserialize(raw, conn.msgtype)
        ns = _stamp(msg)
        zero += ns == 0
        no_acc += float(msg.linear_acceleration_covariance[0]) == -1.0
        no_gyr += float(msg.angular_velocity_covariance[0]) == -1.0
        a, w = msg.linear_acceleration, msg.angular_velocity
        stamps.append(ns)
        rows.append((a.x, a.y, a.z, w.x, w.y, w.z))
    where = f"{path} ({topic})"
    n = len(rows)
    if zero:
        raise InputError(
            f"{where}: {zero} of {n} IMU messages have a zero header.stamp; the driver did not "
            "stamp them, so their sample times are unknown"
        )
    for count, field in ((no_acc, "linear_acceleration"), (no_gyr, "angular_velocity")):
        if count:
            raise InputError(
                f"{where}: {count} of {n} IMU messages mark {field} as absent (covariance[0] = "
                f"-1 in sensor_msgs/Imu); the bag has no {field.split('_')[-1]} data to calibrate"
            )
    ns_arr = np.asarray(stamps, dtype=np.int64)
    t = (ns_arr - ns_arr[0]).astype(np.float64) * 1e-9 if n else np.zeros(0)
    data = np.asarray(rows, dtype=np.float64).reshape(n, 6)
    from strapcal.ingest import checks

    checks.check_time(t, source=where)
    notes: list[str] = []
    temp: np.ndarray | None = None
    if temperature_topic is not None:
        t_conns = [c for c in conns if c.topic == temperature_topic]
        tt: list[float] = []
        tv: list[float] = []
        for conn, _t, raw in reader.messages(connections=t_conns):
            msg = reader.deserialize(raw, conn.msgtype)
            tt.append((_stamp(msg) - int(ns_arr[0])) * 1e-9)
            tv.append(float(msg.temperature))
        temp = interp_temperature(t, np.asarray(tt), np.asarray(tv))
        notes.append(f"{path}: temperature from {temperature_topic}, interpolated")
    return finish_log(
        t,
        data[:, 0:3],
        data[:, 3:6],
        temp,
        source=str(path),
        topic=topic,
        sample_rate_hz=sample_rate_hz,
        check_rate=check_rate,
        notes=notes,
        start_utc=utc_iso(float(ns_arr[0]) * 1e-9) if n else None,
    )
