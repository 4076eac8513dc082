"""ArduPilot DataFlash ``.bin`` log reader (via :mod:`pymavlink`'s ``DFReader``).

The samples are the ``IMU`` messages of one IMU instance (``--instance``, the ``I`` field; older
logs name the instances ``IMU``, ``IMU2``, ``IMU3``): ``GyrX..Z`` [rad/s], ``AccX..Z`` [m/s^2] and
the sensor temperature ``T`` [degC] at ``TimeUS`` -- what ArduPilot's own offline temperature
calibration (``Tools/scripts/tempcal_IMU.py``) reads. ``topic="IMT"`` reads the integrated
``IMT`` messages instead (delta angle / delta velocity over their integration times), with the
temperature of that instance's ``IMU`` messages interpolated; a log with ``IMT`` and no ``IMU``
is read from ``IMT``.

The ``device_id`` is the accelerometer's ``INS_ACC_ID`` (``INS_ACC2_ID``, ``INS_ACC3_ID`` for the
second and third IMU) from the logged parameters; the start time is the UTC of the first sample
from the first ``GPS`` message with a fix (GPS week and milliseconds), else unknown.

Units: m/s^2 and rad/s (sensor model ``si_rad``), degrees C.
"""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path
from typing import Any

import numpy as np

from strapcal.errors import InputError
from strapcal.ingest.logs import LogResult, finish_log, gps_to_unix, interp_temperature, utc_iso

__all__ = ["DATAFLASH_TOPICS", "read_dataflash"]

#: The messages samples are read from (``--topic``).
DATAFLASH_TOPICS = ("IMU", "IMT")
_IMU_NAME = re.compile(r"^IMU([23])?$")
_ID_PARAMS = ("INS_ACC_ID", "INS_ACC2_ID", "INS_ACC3_ID")
_GYR_ID_PARAMS = ("INS_GYR_ID", "INS_GYR2_ID", "INS_GYR3_ID")


def _time(m: Any) -> float:
    us = getattr(m, "TimeUS", None)
    return float(us) * 1e-6 if us is not None else float(m.TimeMS) * 1e-3


def _instance(m: Any, name: str) -> int:
    inst = getattr(m, "I", None)
    if inst is not None:
        return int(inst)
    match = _IMU_NAME.match(name)
    return int(match.group(1)) - 1 if match and match.group(1) else 0


def _scan(
    path: Path,
) -> tuple[
    dict[str, dict[int, list[tuple[float, ...]]]], dict[str, float], float | None, list[str]
]:
    """The IMU/IMT rows per instance, the parameters, the UTC offset and the message types."""
    from pymavlink import DFReader

    rows: dict[str, dict[int, list[tuple[float, ...]]]] = {"IMU": {}, "IMT": {}}
    params: dict[str, float] = {}
    utc_offset: float | None = None
    sink = io.StringIO()  # pymavlink prints its complaints on stdout
    try:
        with contextlib.redirect_stdout(sink):
            log = DFReader.DFReader_binary(str(path))
            counts = log.counts
            present = sorted(
                name
                for name, i in log.name_to_id.items()
                if i < len(counts) and counts[i] > 0 and name != "FMT"
            )
            wanted = ["IMU", "IMU2", "IMU3", "IMT", "PARM", "GPS"]
            while (m := log.recv_match(type=wanted)) is not None:
                name = m.get_type()
                if name == "PARM":
                    params[str(m.Name)] = float(m.Value)
                elif name == "GPS":
                    week = getattr(m, "GWk", 0)
                    if utc_offset is None and week and getattr(m, "Status", 0) >= 3:
                        utc_offset = gps_to_unix(int(week), float(m.GMS)) - _time(m)
                elif name == "IMT":
                    rows["IMT"].setdefault(_instance(m, name), []).append(
                        (
                            _time(m),
                            m.DelAX / m.DelaT if m.DelaT > 0 else np.nan,
                            m.DelAY / m.DelaT if m.DelaT > 0 else np.nan,
                            m.DelAZ / m.DelaT if m.DelaT > 0 else np.nan,
                            m.DelVX / m.DelvT if m.DelvT > 0 else np.nan,
                            m.DelVY / m.DelvT if m.DelvT > 0 else np.nan,
                            m.DelVZ / m.DelvT if m.DelvT > 0 else np.nan,
                        )
                    )
                else:
                    rows["IMU"].setdefault(_instance(m, name), []).append(
                        (
                            _time(m),
                            m.GyrX,
                            m.GyrY,
                            m.GyrZ,
                            m.AccX,
                            m.AccY,
                            m.AccZ,
                            float(getattr(m, "T", np.nan)),
                        )
                    )
            log.close()
    except InputError:
        raise
    except Exception as exc:  # pymavlink raises bare Exceptions on corrupt logs
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise InputError(f"{path}: not a readable DataFlash log: {first}") from None
    return rows, params, utc_offset, present


def _have(rows: dict[str, dict[int, list[tuple[float, ...]]]]) -> str:
    parts = [
        f"{topic} instance {i} ({len(r)} messages)"
        for topic in DATAFLASH_TOPICS
        for i, r in sorted(rows[topic].items())
    ]
    return "; ".join(parts)


def read_dataflash(
    path: str | Path,
    *,
    instance: int | None = None,
    topic: str | None = None,
    sample_rate_hz: float | None = None,
    check_rate: bool = True,
) -> LogResult:
    """Read an ArduPilot DataFlash ``.bin`` log (see the module docstring).

    Parameters
    ----------
    instance
        IMU instance (``I``, 0-based); default the lowest one logged.
    topic
        ``IMU`` or ``IMT``; default ``IMU`` where the log has it.
    sample_rate_hz
        Declared rate; ``None`` takes it from the timestamps.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: the file is empty")
    rows, params, utc_offset, present = _scan(path)
    if not rows["IMU"] and not rows["IMT"]:
        raise InputError(
            f"{path}: no IMU or IMT messages; the log has: {', '.join(present) or 'no messages'}"
        )
    if topic is not None and topic not in DATAFLASH_TOPICS:
        raise InputError(
            f"{path}: --topic {topic!r} is not a DataFlash IMU message; use IMU or IMT (the log "
            f"has: {_have(rows)})"
        )
    topic = topic or ("IMU" if rows["IMU"] else "IMT")
    if not rows[topic]:
        raise InputError(f"{path}: --topic {topic}: not in the log; it has: {_have(rows)}")
    insts = sorted(rows[topic])
    inst = insts[0] if instance is None else instance
    if inst not in rows[topic]:
        raise InputError(
            f"{path}: no {topic} messages of instance {inst}; instances: "
            f"{', '.join(map(str, insts))} (--instance)"
        )
    data = np.asarray(rows[topic][inst], dtype=np.float64)
    order = np.argsort(data[:, 0], kind="stable")
    data = data[order]
    t = data[:, 0]
    notes: list[str] = []
    if topic == "IMU":
        gyr, acc, temp = data[:, 1:4], data[:, 4:7], data[:, 7]
    else:
        acc, gyr = data[:, 4:7], data[:, 1:4]
        imu = rows["IMU"].get(inst)
        if imu:
            ref = np.asarray(imu, dtype=np.float64)
            temp = interp_temperature(t, ref[:, 0], ref[:, 7])
            notes.append(f"{path}: IMT temperature from the IMU messages of instance {inst}")
        else:
            temp = np.full(t.size, np.nan)
            notes.append(f"{path}: no IMU messages of instance {inst}: IMT has no temperature")
    bad = ~np.isfinite(acc).all(axis=1) | ~np.isfinite(gyr).all(axis=1)
    if bad.any():
        raise InputError(
            f"{path} ({topic} instance {inst}): {int(bad.sum())} message(s) with a zero "
            "integration time or a non-finite reading"
        )
    from strapcal.ingest import checks

    checks.check_time(t, source=f"{path} ({topic} instance {inst})")
    device_id = _param_id(params, _ID_PARAMS, inst)
    gyro_id = _param_id(params, _GYR_ID_PARAMS, inst)
    if device_id is None:
        notes.append(
            f"{path}: no {_ID_PARAMS[inst] if inst < 3 else 'INS_ACC_ID'} parameter logged: "
            "device_id unknown"
        )
    elif gyro_id is not None and gyro_id != device_id:
        notes.append(
            f"{path}: instance {inst}: the gyro's id {gyro_id} differs from the accelerometer's "
            f"{device_id}; device_id keeps the accelerometer's"
        )
    return finish_log(
        t,
        acc,
        gyr,
        temp,
        source=str(path),
        topic=f"{topic} instance {inst}",
        sample_rate_hz=sample_rate_hz,
        check_rate=check_rate,
        notes=notes,
        device_id=device_id,
        start_utc=utc_iso(t[0] + utc_offset) if utc_offset is not None else None,
    )


def _param_id(params: dict[str, float], names: tuple[str, ...], inst: int) -> int | None:
    if inst >= len(names) or names[inst] not in params:
        return None
    value = int(params[names[inst]])
    return value if value != 0 else None
