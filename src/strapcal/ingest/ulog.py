"""PX4 ULog reader (via :mod:`pyulog`).

Two sources of IMU samples, chosen with ``topic`` (``--topic``):

- ``sensor_accel`` (with ``sensor_gyro``): the raw topics of one sensor instance (``--instance``),
  with its temperature and ``device_id``. Both are indexed by ``timestamp_sample`` [us]; the gyro
  is taken as is where its ``timestamp_sample`` equals the accelerometer's, else linearly
  interpolated at the accelerometer times.
- ``sensor_combined``: the selected IMU at the estimator's rate, indexed by ``timestamp`` (the gyro
  time); the accelerometer is interpolated at those times where
  ``accelerometer_timestamp_relative`` is not zero. Its ``device_id`` is the one
  ``sensor_selection`` names, and its temperature is that sensor's ``sensor_accel.temperature``,
  interpolated (the raw topic is often logged at 1 Hz only).

With no ``topic`` the one with more samples is read (PX4 often logs the raw topics sparsely, and
``sensor_combined`` at 100-250 Hz); an ``instance`` given reads the raw pair. The start
time is the UTC of the first sample from the GPS (``vehicle_gps_position``/``sensor_gps``
``time_utc_usec``) when the log has a fix, else unknown.

Units are PX4's: m/s^2 and rad/s (sensor model ``si_rad``), degrees C.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from strapcal.errors import InputError
from strapcal.ingest.logs import LogResult, finish_log, interp_temperature, utc_iso
from strapcal.ingest.readers import align_to

__all__ = ["ULOG_TOPICS", "parse_ulog", "read_ulog"]

#: The topics samples are read from (``--topic``; ``sensor_gyro`` names the same pair as
#: ``sensor_accel``).
ULOG_TOPICS = ("sensor_accel", "sensor_gyro", "sensor_combined")
_META_TOPICS = ("sensor_selection", "vehicle_gps_position", "sensor_gps")

Topics = dict[tuple[str, int], dict[str, np.ndarray]]


def _load(data: bytes, *, source: str, names: list[str] | None) -> Any:
    from pyulog import ULog

    if not data:
        raise InputError(f"{source}: the file is empty")
    try:
        return ULog(io.BytesIO(data), names)
    except Exception as exc:  # pyulog raises bare Exceptions on corrupt headers
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise InputError(f"{source}: not a readable ULog file: {first}") from None


def _topics(data: bytes, *, source: str) -> Topics:
    log = _load(data, source=source, names=[*ULOG_TOPICS, *_META_TOPICS])
    return {(d.name, int(d.multi_id)): dict(d.data) for d in log.data_list}


def _all_topics(data: bytes, *, source: str) -> str:
    log = _load(data, source=source, names=None)
    names = sorted({d.name for d in log.data_list})
    return ", ".join(names) if names else "none"


def _count(topics: Topics, name: str, inst: int) -> int:
    d = topics.get((name, inst))
    return 0 if d is None else int(d["timestamp"].size)


def _imu_topics(topics: Topics, pairs: list[int]) -> str:
    have = []
    if ("sensor_combined", 0) in topics:
        have.append(f"sensor_combined ({_count(topics, 'sensor_combined', 0)} messages)")
    for i in pairs:
        n = min(_count(topics, "sensor_accel", i), _count(topics, "sensor_gyro", i))
        have.append(f"sensor_accel/sensor_gyro instance {i} ({n} messages)")
    return "; ".join(have)


def _first(d: dict[str, np.ndarray] | None, key: str) -> int | None:
    if d is None or key not in d or d[key].size == 0:
        return None
    value = int(d[key][0])
    return value if value != 0 else None


def _utc_offset(topics: Topics) -> float | None:
    """UTC minus the log's boot clock [s], from the first GPS message with a time."""
    for name in ("vehicle_gps_position", "sensor_gps"):
        d = topics.get((name, 0))
        if d is None or "time_utc_usec" not in d:
            continue
        utc = d["time_utc_usec"].astype(np.float64)
        good = np.flatnonzero(utc > 0)
        if good.size:
            i = int(good[0])
            return (utc[i] - float(d["timestamp"][i])) * 1e-6
    return None


def parse_ulog(
    data: bytes,
    *,
    source: str,
    instance: int | None = None,
    topic: str | None = None,
    sample_rate_hz: float | None = None,
    check_rate: bool = True,
) -> LogResult:
    """Parse a PX4 ULog into samples (see the module docstring for the topics used).

    Parameters
    ----------
    data
        The ``.ulg`` bytes.
    instance
        Sensor instance (``multi_id``) of ``sensor_accel``/``sensor_gyro``; default the lowest
        one present in both.
    topic
        ``sensor_combined`` or ``sensor_accel`` (``sensor_gyro``: the same pair); ``None``
        chooses the one with more samples.
    sample_rate_hz
        Declared rate; ``None`` takes it from the timestamps (PX4 logs declare none).
    """
    topics = _topics(data, source=source)
    accel = {i for (n, i) in topics if n == "sensor_accel"}
    gyro = {i for (n, i) in topics if n == "sensor_gyro"}
    pairs = sorted(accel & gyro)
    combined = ("sensor_combined", 0) in topics
    if not pairs and not combined:
        raise InputError(
            f"{source}: no IMU topic (sensor_combined, or sensor_accel with sensor_gyro); the log "
            f"has: {_all_topics(data, source=source)}"
        )
    if topic is not None:
        if topic not in ULOG_TOPICS:
            raise InputError(
                f"{source}: --topic {topic!r} is not a PX4 IMU topic; use one of "
                f"{', '.join(ULOG_TOPICS)} (the log has: {_imu_topics(topics, pairs)})"
            )
        present = combined if topic == "sensor_combined" else bool(pairs)
        if not present:
            raise InputError(
                f"{source}: --topic {topic}: not in the log; its IMU topics: "
                f"{_imu_topics(topics, pairs)}"
            )
        use_pair = topic != "sensor_combined"
    elif instance is not None or not combined:
        use_pair = bool(pairs)
    else:
        inst0 = pairs[0] if pairs else 0
        n_pair = min(_count(topics, "sensor_accel", inst0), _count(topics, "sensor_gyro", inst0))
        use_pair = n_pair >= _count(topics, "sensor_combined", 0)
    if not use_pair and instance not in (None, 0):
        if not pairs:
            raise InputError(
                f"{source}: has only sensor_combined (instance 0); --instance {instance} is not "
                "there"
            )
        raise InputError(
            f"{source}: sensor_combined has instance 0 only; --instance {instance} reads "
            "sensor_accel/sensor_gyro (--topic sensor_accel)"
        )
    notes: list[str] = []
    if not use_pair and topic is None and pairs:
        n_pair = min(
            _count(topics, "sensor_accel", pairs[0]), _count(topics, "sensor_gyro", pairs[0])
        )
        notes.append(
            f"{source}: read sensor_combined ({_count(topics, 'sensor_combined', 0)} messages), "
            f"not sensor_accel/sensor_gyro ({n_pair}); --topic sensor_accel reads those"
        )
    if use_pair:
        if not pairs:
            raise InputError(
                f"{source}: no sensor_accel + sensor_gyro pair; its IMU topics: "
                f"{_imu_topics(topics, pairs)} (--topic sensor_combined)"
            )
        return _read_pair(topics, pairs, instance, source, sample_rate_hz, check_rate)
    return _read_combined(topics, source, sample_rate_hz, check_rate, notes)


def _read_pair(
    topics: Topics,
    pairs: list[int],
    instance: int | None,
    source: str,
    sample_rate_hz: float | None,
    check_rate: bool,
) -> LogResult:
    from strapcal.ingest import checks

    inst = pairs[0] if instance is None else instance
    if inst not in pairs:
        raise InputError(
            f"{source}: instance {inst} has no sensor_accel + sensor_gyro pair; instances: "
            f"{', '.join(map(str, pairs))} (--instance)"
        )
    a, g = topics[("sensor_accel", inst)], topics[("sensor_gyro", inst)]
    ta = a["timestamp_sample"].astype(np.float64) * 1e-6
    tg = g["timestamp_sample"].astype(np.float64) * 1e-6
    acc = np.column_stack([a[k] for k in ("x", "y", "z")]).astype(np.float64)
    gyr = np.column_stack([g[k] for k in ("x", "y", "z")]).astype(np.float64)
    temp = a["temperature"].astype(np.float64) if "temperature" in a else None
    topic = f"sensor_accel/sensor_gyro instance {inst}"
    notes: list[str] = []
    device_id = _first(a, "device_id")
    gyro_id = _first(g, "device_id")
    if gyro_id is not None and gyro_id != device_id:
        notes.append(
            f"{source}: instance {inst}: the gyro's device_id {gyro_id} differs from the "
            f"accelerometer's {device_id}; device_id keeps the accelerometer's"
        )
    checks.check_time(ta, source=f"{source} ({topic}, accelerometer)")
    checks.check_time(tg, source=f"{source} ({topic}, gyro)")
    keep, gv, more = align_to(ta, tg, gyr, source=source, what="gyro")
    notes.extend(more)
    t = ta[keep]
    offset = _utc_offset(topics)
    return finish_log(
        t,
        acc[keep],
        gv,
        temp[keep] if temp is not None else None,
        source=source,
        topic=topic,
        sample_rate_hz=sample_rate_hz,
        check_rate=check_rate,
        notes=notes,
        device_id=device_id,
        start_utc=utc_iso(t[0] + offset) if offset is not None and t.size else None,
    )


def _read_combined(
    topics: Topics,
    source: str,
    sample_rate_hz: float | None,
    check_rate: bool,
    notes: list[str],
) -> LogResult:
    from strapcal.ingest import checks

    c = topics[("sensor_combined", 0)]
    tg = c["timestamp"].astype(np.float64) * 1e-6
    rel = c.get("accelerometer_timestamp_relative")
    ta = tg + (rel.astype(np.float64) * 1e-6 if rel is not None else 0.0)
    gyr = np.column_stack([c[f"gyro_rad[{i}]"] for i in range(3)]).astype(np.float64)
    acc = np.column_stack([c[f"accelerometer_m_s2[{i}]"] for i in range(3)]).astype(np.float64)
    topic = "sensor_combined"
    checks.check_time(tg, source=f"{source} ({topic})")
    keep, accv, more = align_to(tg, ta, acc, source=source, what="accelerometer")
    notes = [*notes, *more]
    t = tg[keep]
    selection = topics.get(("sensor_selection", 0))
    device_id = _first(selection, "accel_device_id")
    temp: np.ndarray | None = None
    if device_id is None:
        notes.append(
            f"{source}: no sensor_selection in the log: the sensor behind sensor_combined (its "
            "device_id and temperature) is unknown"
        )
    else:
        for (name, inst), d in sorted(topics.items()):
            if (
                name == "sensor_accel"
                and _first(d, "device_id") == device_id
                and "temperature" in d
            ):
                temp = interp_temperature(
                    t,
                    d["timestamp_sample"].astype(np.float64) * 1e-6,
                    d["temperature"].astype(np.float64),
                )
                notes.append(
                    f"{source}: temperature of sensor_combined from sensor_accel instance {inst} "
                    f"(device_id {device_id}), interpolated"
                )
                break
        else:
            notes.append(
                f"{source}: no sensor_accel of device_id {device_id} logged: sensor_combined "
                "has no temperature"
            )
    offset = _utc_offset(topics)
    return finish_log(
        t,
        accv,
        gyr[keep],
        temp,
        source=source,
        topic=topic,
        sample_rate_hz=sample_rate_hz,
        check_rate=check_rate,
        notes=notes,
        device_id=device_id,
        start_utc=utc_iso(t[0] + offset) if offset is not None and t.size else None,
    )


def read_ulog(path: str | Path, **options: Any) -> LogResult:
    """Read a ``.ulg`` file from disk; see :func:`parse_ulog`."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    return parse_ulog(data, source=str(path), **options)
