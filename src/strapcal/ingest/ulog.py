"""PX4 ULog reader (via :mod:`pyulog`).

Preferred source: the ``sensor_accel`` and ``sensor_gyro`` topics of one instance (``--instance``),
which carry the sensor temperature. Both are indexed by ``timestamp_sample`` [us]; the gyro is taken
as is where its ``timestamp_sample`` equals the accelerometer's, else linearly interpolated at the
accelerometer times. Fallback, when a log has no such pair: ``sensor_combined`` (instance 0 only,
no temperature), indexed by ``timestamp`` (the gyro time); the accelerometer is interpolated at those
times where ``accelerometer_timestamp_relative`` is not zero.

Units are PX4's: m/s^2 and rad/s (sensor model ``si_rad``), degrees C.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from strapcal.errors import InputError
from strapcal.ingest.readers import IngestResult, align_to, finish_samples
from strapcal.schemas import ACC, GYR

__all__ = ["ULOG_TOPICS", "parse_ulog", "read_ulog"]

ULOG_TOPICS = ("sensor_accel", "sensor_gyro", "sensor_combined")


def _topics(data: bytes, *, source: str) -> dict[tuple[str, int], dict[str, np.ndarray]]:
    from pyulog import ULog

    if not data:
        raise InputError(f"{source}: the file is empty")
    try:
        log = ULog(io.BytesIO(data), list(ULOG_TOPICS))
    except Exception as exc:  # pyulog raises bare Exceptions on corrupt headers
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise InputError(f"{source}: not a readable ULog file: {first}") from None
    return {(d.name, int(d.multi_id)): dict(d.data) for d in log.data_list}


def parse_ulog(
    data: bytes,
    *,
    source: str,
    instance: int | None = None,
    sample_rate_hz: float | None = None,
    check_rate: bool = True,
) -> IngestResult:
    """Parse a PX4 ULog into samples (see the module docstring for the topics used).

    Parameters
    ----------
    data
        The ``.ulg`` bytes.
    instance
        Sensor instance (``multi_id``) of ``sensor_accel``/``sensor_gyro``; default the lowest
        one present in both.
    sample_rate_hz
        Declared rate; ``None`` takes it from the timestamps (PX4 logs declare none).
    """
    topics = _topics(data, source=source)
    accel = {i for (n, i) in topics if n == "sensor_accel"}
    gyro = {i for (n, i) in topics if n == "sensor_gyro"}
    pair = sorted(accel & gyro)
    notes: list[str] = []
    if pair:
        inst = pair[0] if instance is None else instance
        if inst not in pair:
            raise InputError(
                f"{source}: instance {inst} has no sensor_accel + sensor_gyro pair; instances: "
                f"{', '.join(map(str, pair))} (--instance)"
            )
        a, g = topics[("sensor_accel", inst)], topics[("sensor_gyro", inst)]
        ta = a["timestamp_sample"].astype(np.float64) * 1e-6
        tg = g["timestamp_sample"].astype(np.float64) * 1e-6
        acc = np.column_stack([a[k] for k in ("x", "y", "z")]).astype(np.float64)
        gyr = np.column_stack([g[k] for k in ("x", "y", "z")]).astype(np.float64)
        temp: np.ndarray | None = (
            a["temperature"].astype(np.float64) if "temperature" in a else None
        )
        topic = f"sensor_accel/sensor_gyro instance {inst}"
    elif ("sensor_combined", 0) in topics:
        if instance not in (None, 0):
            raise InputError(
                f"{source}: has only sensor_combined (instance 0); --instance {instance} is not there"
            )
        c = topics[("sensor_combined", 0)]
        tg = c["timestamp"].astype(np.float64) * 1e-6
        rel = c.get("accelerometer_timestamp_relative")
        ta = tg + (rel.astype(np.float64) * 1e-6 if rel is not None else 0.0)
        gyr = np.column_stack([c[f"gyro_rad[{i}]"] for i in range(3)]).astype(np.float64)
        acc = np.column_stack([c[f"accelerometer_m_s2[{i}]"] for i in range(3)]).astype(np.float64)
        temp = None
        topic = "sensor_combined"
        notes.append(
            f"{source}: no sensor_accel/sensor_gyro pair; read sensor_combined (no temperature)"
        )
        from strapcal.ingest import checks

        checks.check_time(tg, source=f"{source} ({topic})")
        keep, accv, more = align_to(tg, ta, acc, source=source, what="accelerometer")
        notes.extend(more)
        return _finish(
            tg[keep], accv, gyr[keep], None, source, sample_rate_hz, check_rate, notes, topic
        )
    else:
        raise InputError(
            f"{source}: no sensor_accel + sensor_gyro pair and no sensor_combined topic; "
            "nothing to read"
        )
    from strapcal.ingest import checks

    checks.check_time(ta, source=f"{source} ({topic}, accelerometer)")
    checks.check_time(tg, source=f"{source} ({topic}, gyro)")
    keep, gv, more = align_to(ta, tg, gyr, source=source, what="gyro")
    notes.extend(more)
    return _finish(
        ta[keep],
        acc[keep],
        gv,
        temp[keep] if temp is not None else None,
        source,
        sample_rate_hz,
        check_rate,
        notes,
        topic,
    )


def _finish(
    t: np.ndarray,
    acc: np.ndarray,
    gyr: np.ndarray,
    temp: np.ndarray | None,
    source: str,
    sample_rate_hz: float | None,
    check_rate: bool,
    notes: list[str],
    topic: str,
) -> IngestResult:
    cols: dict[str, Any] = {"t": t - t[0] if t.size else t}
    cols.update({c: acc[:, j] for j, c in enumerate(ACC)})
    cols.update({c: gyr[:, j] for j, c in enumerate(GYR)})
    cols["temp_c"] = pl.Series("temp_c", temp if temp is not None else [None] * t.size, pl.Float64)
    return finish_samples(
        pl.DataFrame(cols),
        source=f"{source} ({topic})",
        sample_rate_hz=sample_rate_hz,
        raw_units={"acc": "m/s^2", "gyr": "rad/s"},
        time_from_index=False,
        check_rate=check_rate,
        rails={},
        sensor_model="si_rad",
        warnings=notes,
    )


def read_ulog(path: str | Path, **options: Any) -> IngestResult:
    """Read a ``.ulg`` file from disk; see :func:`parse_ulog`."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    return parse_ulog(data, source=str(path), **options)
