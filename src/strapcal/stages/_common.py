"""Shared pieces of the stage adapters: session selection, segment means and their conversion.

The conversion of segment means is :class:`strapcal.calibration.conversion.Conversion`, chosen by
:func:`strapcal.calibration.core.session_conversions` (per-axis fits, else the sensor model, else
the SI unit); these helpers only pick a session's row and pass it on.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import polars as pl

from strapcal.calibration.conversion import Conversion
from strapcal.calibration.core import ConvertedMeans, mean_temp, segment_means, session_conversions
from strapcal.calibration.core import converted_means as core_converted_means
from strapcal.errors import ConfigError, FitError
from strapcal.models import G0
from strapcal.pipeline.registry import StageContext
from strapcal.schemas import ACC, GYR, SEGMENTS, SESSIONS
from strapcal.segment.select import usable_segments
from strapcal.sensors import SensorModel, session_sensor_model

__all__ = [
    "session_protocol",
    "ConvertedMeans",
    "concat_or_empty",
    "converted_means",
    "example_sessions",
    "example_tables",
    "mean_temp",
    "optional_table",
    "segment_means",
    "select_sessions",
    "session_conversion",
    "session_conversion_of",
    "session_model",
    "session_means",
    "session_names",
    "usable_segments",
]


def session_names(values: Any, *, stage: str, param: str = "sessions") -> tuple[str, ...]:
    """``values`` as a tuple of session ids or protocol names.

    Raises
    ------
    ConfigError
        When ``values`` is a single string or holds anything but strings.
    """
    if isinstance(values, str) or not all(isinstance(v, str) for v in values):
        raise ConfigError(
            f"{stage}: params.{param} must be a list of session ids or protocol names, "
            f"got {values!r}"
        )
    return tuple(values)


def select_sessions(
    sessions: pl.DataFrame, names: Sequence[str], *, unit: str | None = None
) -> list[dict[str, Any]]:
    """The rows of ``sessions`` whose id or protocol name is in ``names``, sorted by session id
    (only those of ``unit`` when it is given and not empty)."""
    rows = sessions.filter(
        pl.col("session").is_in(list(names)) | pl.col("protocol").is_in(list(names))
    )
    if unit:
        rows = rows.filter(pl.col("unit") == unit)
    return rows.sort("session").to_dicts()


def optional_table(ctx: StageContext, role: str) -> pl.DataFrame | None:
    """The input ``role`` when it is a table, else ``None``."""
    value = ctx.inputs.get(role)
    return value if isinstance(value, pl.DataFrame) else None


def session_model(session_row: dict[str, Any]) -> SensorModel | None:
    """The sensor model a SESSIONS row declares (:func:`strapcal.sensors.session_sensor_model`;
    ``None``: an SI unit's exact conversion, else the conversion from the data)."""
    return session_sensor_model(session_row)


def session_conversion_of(
    sensor: Literal["acc", "gyr"],
    session_row: dict[str, Any],
    axis: pl.DataFrame | None,
    *,
    from_data: bool = False,
) -> Conversion | None:
    """The conversion a fit of ``session_row`` perturbs
    (:func:`strapcal.calibration.core.session_conversions`: the session's own ``axis_linear``
    rows of ``axis``, else those of the first axis session, else the sensor model's nominal one,
    else the SI unit's).

    ``None`` with ``from_data`` when the session declares none (raw counts of an unknown
    sensor: the fit derives it from the data).

    Raises
    ------
    FitError
        When the session declares none and ``from_data`` is false.
    """
    model = session_model(session_row)
    units = {
        s: session_row.get(f"{s}_raw_unit")
        or (getattr(model, s).raw_unit if model is not None else "counts")
        for s in ("acc", "gyr")
    }
    acc, gyr = session_conversions(
        model=model,
        acc_raw_unit=str(units["acc"]),
        gyr_raw_unit=str(units["gyr"]),
        session=str(session_row["session"]),
        axis=axis,
    )
    conv = acc if sensor == "acc" else gyr
    if conv is None and not from_data:
        unit = units[sensor]
        raise FitError(
            f"session {session_row['session']!r}: {sensor} raw unit {unit!r} has no declared "
            "conversion; declare the session's sensor_model or run a fit that derives it"
        )
    return conv


def session_conversion(
    sensor: Literal["acc", "gyr"], session_row: dict[str, Any], axis: pl.DataFrame | None
) -> tuple[np.ndarray, np.ndarray, str]:
    """``(offset, scale, source)`` of :func:`session_conversion_of`."""
    conv = session_conversion_of(sensor, session_row, axis)
    assert conv is not None
    return conv.offset_array, conv.scale_array, conv.source


def converted_means(
    seg: pl.DataFrame,
    *,
    sensor: Literal["acc", "gyr"],
    session_row: dict[str, Any],
    axis: pl.DataFrame | None,
) -> ConvertedMeans:
    """The segment means of ``sensor`` converted with :func:`session_conversion_of`."""
    conv = session_conversion_of(sensor, session_row, axis)
    assert conv is not None
    return core_converted_means(seg, conv)


def session_means(
    stage: str,
    segments: pl.DataFrame,
    session_row: dict[str, Any],
    *,
    sensor: Literal["acc", "gyr"],
    axis: pl.DataFrame | None,
) -> tuple[pl.DataFrame, ConvertedMeans]:
    """The usable segments of one session (static poses for ``acc``, rate plateaus for
    ``gyr``) and their converted means; :class:`FitError` naming ``stage`` when there is none."""
    kind = "static" if sensor == "acc" else "rate"
    seg = usable_segments(segments.filter(pl.col("session") == session_row["session"]), kind)
    if seg.height == 0:
        what = "static segment" if kind == "static" else "rate plateau"
        raise FitError(f"{stage}: session {session_row['session']!r} has no accepted {what}")
    return seg, converted_means(seg, sensor=sensor, session_row=session_row, axis=axis)


def concat_or_empty(frames: list[pl.DataFrame], schema: dict[str, pl.DataType]) -> pl.DataFrame:
    """``frames`` concatenated, or an empty frame of ``schema`` when there are none."""
    return pl.concat(frames) if frames else pl.DataFrame(schema=schema)


# --------------------------------------------------------------------------- examples


def example_sessions(rows: Sequence[dict[str, Any]]) -> pl.DataFrame:
    """A SESSIONS table of the given rows; missing columns take example defaults (unit ``imu-1``,
    session ``s1``, sensor model ``si`` in SI raw units at 100 Hz, no protocol text)."""
    defaults: dict[str, Any] = {
        "unit": "imu-1",
        "session": "s1",
        "date": "2026-12-12",
        "sensor_model": "si",
        "sensor_model_yaml": None,
        "acc_raw_unit": "m/s^2",
        "gyr_raw_unit": "deg/s",
        "sample_rate_hz": 100.0,
        "protocol": None,
        "protocol_yaml": None,
        "temperature_setpoint_c": None,
        "operator": None,
        "notes": None,
        "source_hash": "0" * 64,
    }
    return pl.DataFrame([defaults | dict(r) for r in rows], schema=SESSIONS)


def example_tables(kind: Literal["static", "rate"]) -> tuple[pl.DataFrame, pl.DataFrame]:
    """A small noise-free unit in SI units: eighteen poses / eighteen rate directions.

    Returns the SEGMENTS and SESSIONS tables of session ``s1`` of unit ``imu-1``.
    """
    from strapcal.models import acc_inverse, gyr_inverse

    r = float(np.sqrt(0.5))
    dirs = [list(v) for v in np.eye(3)] + [list(-v) for v in np.eye(3)]
    for i, j in ((0, 1), (1, 2), (0, 2)):
        for si in (1.0, -1.0):
            for sj in (1.0, -1.0):
                v = [0.0, 0.0, 0.0]
                v[i], v[j] = si * r, sj * r
                dirs.append(v)
    d = np.array(dirs)
    p = np.array([0.01, -0.02, 0.015, 0.04, -0.03, 0.05, 0.01, -0.005, 0.02, 1e-3, -2e-3, 5e-4])
    q = np.array([0.01, 0.02, -0.01, -0.02, 0.005, 0.015, 0.5, -0.8, 1.2, 0.01, -0.02, 0.03])
    acc = acc_inverse(p, G0 * d)  # Eq. (14) inverted
    gyr = gyr_inverse(q, 100.0 * d) if kind == "rate" else np.zeros_like(d)  # Eq. (15) inverted
    n = len(d)
    protocol = "eighteen_position" if kind == "static" else "eighteen_rate"
    cols: dict[str, Any] = {
        "unit": ["imu-1"] * n,
        "session": ["s1"] * n,
        "segment_id": list(range(n)),
        "kind": [kind] * n,
        "t_start": [3.0 * i for i in range(n)],
        "t_end": [3.0 * i + 1.5 for i in range(n)],
        "i_start": [300 * i for i in range(n)],
        "i_end": [300 * i + 150 for i in range(n)],
        "n": [150] * n,
    }
    for k, c in enumerate(ACC):
        cols[f"mean_{c}"] = acc[:, k].tolist()
    for k, c in enumerate(GYR):
        cols[f"mean_{c}"] = gyr[:, k].tolist()
    for c in ACC:
        cols[f"std_{c}"] = [0.01] * n
    for c in GYR:
        cols[f"std_{c}"] = [0.05] * n
    cols |= {
        "n_eff_acc": [40.0] * n,
        "n_eff_gyr": [40.0] * n,
        "temp_c": [25.0] * n,
        "step": list(range(n)),
        "cmd_gx": d[:, 0].tolist(),
        "cmd_gy": d[:, 1].tolist(),
        "cmd_gz": d[:, 2].tolist(),
        "cmd_wx": (100.0 * d[:, 0]).tolist() if kind == "rate" else [None] * n,
        "cmd_wy": (100.0 * d[:, 1]).tolist() if kind == "rate" else [None] * n,
        "cmd_wz": (100.0 * d[:, 2]).tolist() if kind == "rate" else [None] * n,
        "cmd_angle_deg": [None] * n,
        "saturated": [False] * n,
        "rejected": [None] * n,
    }
    segments = pl.DataFrame(cols, schema=SEGMENTS)
    sessions = example_sessions([{"protocol": protocol, "protocol_yaml": ""}])
    return segments, sessions


def session_protocol(row: dict[str, Any]) -> Any:
    """The protocol of a SESSIONS row (its ``protocol_yaml``); a session without one (a flight
    log) gets an empty schedule named ``none``."""
    from strapcal.protocols.loader import parse
    from strapcal.protocols.model import Protocol

    text = row.get("protocol_yaml")
    if text is None or not str(text).strip():
        return Protocol(name="none", version=0, description="no protocol", steps=())
    return parse(
        str(text), source=f"sessions[{row.get('unit')}/{row.get('session')}].protocol_yaml"
    )
