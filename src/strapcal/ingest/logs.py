"""What the readers of autopilot and robot logs (ULog, DataFlash, ROS bags) share.

A log knows more than its samples: which topic or message the samples came from, the sensor's
``device_id`` where the autopilot logs one (PX4 ``sensor_accel.device_id``, ArduPilot
``INS_ACC_ID``), and the wall-clock time of its first sample where its clock tells (GPS time, ROS
time). :class:`LogResult` carries them beside the samples; ``strapcal import`` keeps them in
session.yaml.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import polars as pl

from strapcal.errors import InputError
from strapcal.ingest.readers import IngestResult, finish_samples
from strapcal.schemas import ACC, GYR

__all__ = [
    "LogResult",
    "finish_log",
    "gps_to_unix",
    "interp_temperature",
    "utc_iso",
]

#: GPS time runs ahead of UTC by the leap seconds since 1980 (18 since 2017-01-01).
GPS_LEAP_SECONDS = 18
_GPS_EPOCH = _dt.datetime(1980, 1, 6, tzinfo=_dt.UTC)
#: Wall-clock times before this are a clock that was never set (sim time, seconds since boot).
_EARLIEST = _dt.datetime(2000, 1, 1, tzinfo=_dt.UTC).timestamp()


@dataclass(frozen=True)
class LogResult(IngestResult):
    """An :class:`~strapcal.ingest.readers.IngestResult` of a log, with what the log tells.

    Attributes
    ----------
    topic
        The topic (ROS, PX4) or message (DataFlash) the samples were read from.
    device_id
        The sensor's device id as the autopilot logs it, else ``None``.
    start_utc
        ISO 8601 UTC datetime of the first sample when the log's clock gives one, else ``None``.
    """

    topic: str | None = None
    device_id: int | None = None
    start_utc: str | None = None


def utc_iso(unix_seconds: float | None) -> str | None:
    """``unix_seconds`` as an ISO 8601 UTC datetime; ``None`` for a clock that was never set."""
    if unix_seconds is None or not np.isfinite(unix_seconds) or unix_seconds < _EARLIEST:
        return None
    moment = _dt.datetime.fromtimestamp(float(unix_seconds), tz=_dt.UTC)
    return moment.isoformat(timespec="seconds")


def gps_to_unix(week: int, ms: float) -> float:
    """Unix seconds of a GPS week and time of week [ms] (leap seconds of :data:`GPS_LEAP_SECONDS`)."""
    gps = _GPS_EPOCH + _dt.timedelta(weeks=int(week), milliseconds=float(ms))
    return gps.timestamp() - GPS_LEAP_SECONDS


def interp_temperature(t: np.ndarray, t_temp: np.ndarray, temp: np.ndarray) -> np.ndarray:
    """Temperature at the sample times ``t`` from a slower series (e.g. 1 Hz).

    Linear between the series' samples; before its first and after its last sample the end
    value is held for at most one of the series' own (median) steps, and beyond that the result
    is NaN: a temperature is never extrapolated far from where it was measured.
    """
    out = np.full(t.shape, np.nan)
    ok = np.isfinite(temp) & np.isfinite(t_temp)
    if not ok.any():
        return out
    tt, vv = t_temp[ok], temp[ok]
    order = np.argsort(tt, kind="stable")
    tt, vv = tt[order], vv[order]
    reach = float(np.median(np.diff(tt))) if tt.size > 1 else 0.0
    inside = (t >= tt[0] - reach) & (t <= tt[-1] + reach)
    out[inside] = np.interp(t[inside], tt, vv)
    return out


def finish_log(
    t: np.ndarray,
    acc: np.ndarray,
    gyr: np.ndarray,
    temp: np.ndarray | None,
    *,
    source: str,
    topic: str,
    sample_rate_hz: float | None,
    check_rate: bool,
    notes: list[str],
    device_id: int | None = None,
    start_utc: str | None = None,
    sensor_model: str = "si_rad",
    raw_units: dict[str, str] | None = None,
) -> LogResult:
    """Pack aligned samples (times in seconds on the log's clock) into a :class:`LogResult`.

    ``t`` is shifted to start at 0; ``temp`` NaN (or ``None``) becomes null. The usual checks of
    :func:`~strapcal.ingest.readers.finish_samples` run (the source named with the topic).
    """
    if t.size == 0:
        raise InputError(f"{source} ({topic}): no samples")
    cols: dict[str, Any] = {"t": t - t[0]}
    cols.update({c: acc[:, j] for j, c in enumerate(ACC)})
    cols.update({c: gyr[:, j] for j, c in enumerate(GYR)})
    if temp is None:
        cols["temp_c"] = pl.Series("temp_c", [None] * t.size, pl.Float64)
    else:
        cols["temp_c"] = pl.Series("temp_c", temp, pl.Float64, nan_to_null=True)
    base = finish_samples(
        pl.DataFrame(cols),
        source=f"{source} ({topic})",
        sample_rate_hz=sample_rate_hz,
        raw_units=raw_units or {"acc": "m/s^2", "gyr": "rad/s"},
        time_from_index=False,
        check_rate=check_rate,
        rails={},
        sensor_model=sensor_model,
        warnings=notes,
    )
    same = {f.name: getattr(base, f.name) for f in fields(IngestResult)}
    return LogResult(**same, topic=topic, device_id=device_id, start_utc=start_utc)
