"""Data contracts shared by every stage (architecture section 2).

Each contract is a mapping of column name to polars dtype. A stage's output must contain at least
the contract's columns with these dtypes (extra columns are allowed and must be documented by the
stage). Contracts are versioned: change one on purpose and bump :data:`CONTRACT_VERSION`, which is
part of every cache key.

Conventions
-----------
- Every table a stage writes carries ``unit`` and, where it is per recording, ``session``.
- Times are seconds (float64) from the start of the session's recording.
- Raw channels are in the sensor's raw units (duty cycle, volts, counts or SI) as declared in the
  session metadata (:class:`SessionMeta`); calibrated quantities are SI: m/s^2 for specific force,
  deg/s for rates (the paper's Table 4 unit), degrees C for temperature, radians for angles.
"""

from __future__ import annotations

import polars as pl

__all__ = [
    "ACC",
    "AXES",
    "COEFFICIENTS",
    "CONTRACT_VERSION",
    "GYR",
    "SAMPLES",
    "SEGMENTS",
    "SEGMENT_KINDS",
    "SESSIONS",
    "ContractError",
    "check_frame",
    "empty_frame",
]

CONTRACT_VERSION = 3  # 2: SESSIONS.sensor_model_yaml; 3: SESSIONS.device_id, null date

AXES = ("x", "y", "z")
ACC = tuple(f"acc_{a}" for a in AXES)
GYR = tuple(f"gyr_{a}" for a in AXES)

#: Raw samples, one row per sample, all sessions of a unit stacked (sorted by session, then t).
SAMPLES: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "t": pl.Float64(),
    **{c: pl.Float64() for c in ACC},
    **{c: pl.Float64() for c in GYR},
    "temp_c": pl.Float64(),  # nullable
    "step": pl.Int32(),  # nullable: protocol step index where the recorder knows it
}

#: One row per (unit, session): the session metadata that travels with the data.
#: ``protocol_yaml`` holds the full protocol document, so stages never look protocols up on disk;
#: ``sensor_model_yaml`` likewise the sensor model's document (null when the session declares no
#: model: conversion from the unit or the data; see :func:`strapcal.sensors.session_sensor_model`).
SESSIONS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "date": pl.String(),  # nullable: ISO 8601 date (or datetime) of the recording; null: unknown
    "sensor_model": pl.String(),  # the model's name, "none", or a free label
    "sensor_model_yaml": pl.String(),  # nullable: strapcal.sensors.dump_sensor_model document
    "acc_raw_unit": pl.String(),  # e.g. "duty_cycle", "V", "counts", "m/s^2", "g"
    "gyr_raw_unit": pl.String(),  # e.g. "V", "counts", "deg/s", "rad/s"
    "sample_rate_hz": pl.Float64(),
    "protocol": pl.String(),
    "protocol_yaml": pl.String(),
    "temperature_setpoint_c": pl.Float64(),  # nullable
    "operator": pl.String(),  # nullable
    "notes": pl.String(),  # nullable
    "source_hash": pl.String(),  # sha256 of the raw source files of this session
    "device_id": pl.Int64(),  # nullable: the sensor's id as the autopilot logs it (PX4, ArduPilot)
}

SEGMENT_KINDS = ("static", "rate", "rotation")

#: One row per detected segment (accepted or rejected).
SEGMENTS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "segment_id": pl.Int32(),
    "kind": pl.String(),  # one of SEGMENT_KINDS
    "t_start": pl.Float64(),
    "t_end": pl.Float64(),
    "i_start": pl.Int64(),  # first sample index (within the session), inclusive
    "i_end": pl.Int64(),  # exclusive
    "n": pl.Int64(),
    **{f"mean_{c}": pl.Float64() for c in ACC + GYR},
    **{f"std_{c}": pl.Float64() for c in ACC + GYR},
    "n_eff_acc": pl.Float64(),  # effective number of independent samples of a segment mean
    "n_eff_gyr": pl.Float64(),
    "temp_c": pl.Float64(),  # nullable: mean temperature
    "step": pl.Int32(),  # nullable: matched protocol step index
    # commanded quantities of the matched step (nullable where not applicable or unknown)
    "cmd_gx": pl.Float64(),  # commanded gravity direction (unit vector, platform frame, "up" = +1 g reading)
    "cmd_gy": pl.Float64(),
    "cmd_gz": pl.Float64(),
    "cmd_wx": pl.Float64(),  # commanded rate vector, deg/s, platform frame
    "cmd_wy": pl.Float64(),
    "cmd_wz": pl.Float64(),
    "cmd_angle_deg": pl.Float64(),  # rotation steps: commanded angle turned
    "saturated": pl.Boolean(),
    "rejected": pl.String(),  # null when accepted, else the reason
}

#: Long-format coefficients: one row per (unit, session, sensor, method, parameter).
#: ``value``/``se`` are null for parameters the data cannot determine (``observable`` false).
COEFFICIENTS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "sensor": pl.String(),  # "acc" | "gyr"
    "method": pl.String(),  # e.g. "axis_linear", "triad_lm", "paper_one_step", "truth"
    "parameter": pl.String(),  # e.g. "S_f_x", "b_raw_x", "theta_yz", "b_x", "dS_x", "S_nl_x"
    "value": pl.Float64(),
    "se": pl.Float64(),
    "uom": pl.String(),  # unit of measure of value and se
    "observable": pl.Boolean(),
    "temp_c": pl.Float64(),  # nullable: mean temperature of the data behind the value
}


class ContractError(ValueError):
    """A frame does not satisfy a data contract."""


def check_frame(frame: pl.DataFrame, contract: dict[str, pl.DataType], *, name: str) -> None:
    """Raise :class:`ContractError` naming the first missing or mistyped column.

    Parameters
    ----------
    frame
        The frame to check.
    contract
        One of the contracts of this module (or a stage's own declared schema).
    name
        What the frame is, for the message (e.g. ``"segment.segments"``).
    """
    for col, dtype in contract.items():
        if col not in frame.columns:
            raise ContractError(
                f"{name}: missing column {col!r} (contract requires {list(contract)})"
            )
        if frame.schema[col] != dtype:
            raise ContractError(
                f"{name}: column {col!r} has dtype {frame.schema[col]}, contract says {dtype}"
            )


def empty_frame(contract: dict[str, pl.DataType]) -> pl.DataFrame:
    """An empty frame with exactly the contract's columns and dtypes."""
    return pl.DataFrame(schema=contract)
