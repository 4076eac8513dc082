"""The per-axis raw-to-physical conversion (Eq. 9/10 and 16/17), in one place.

Every path that turns raw readings into the per-axis outputs the triad fits take (segment means in
the stages and the one-shot command, raw samples in the hand-held and Ferraris fits, ``apply``, the
certificate's noise table) goes through a :class:`Conversion`::

    F_o = g0 (D_out - offset) / scale      (Eq. 10; scale in raw units per g, output m/s^2)
    w_o = (V_out - offset) / scale         (Eq. 17; scale in raw units per deg/s, output deg/s)

and its inverse (Eq. 9/16). ``g0`` here is the unit factor of standard gravity (raw per g to
m/s^2), not the site's gravity (:class:`strapcal.calibration.Site`).

A conversion records where it came from (``source``): a shipped sensor model or a sensor-model file
(its nominal, datasheet values), the per-axis fits (``fit.axis``, Tables 1 and 3), a declared SI
unit, or the data itself (an ellipsoid through the static poses, a gyro scale from the rotations).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import polars as pl
from numpy.typing import ArrayLike, NDArray

from strapcal.errors import ConfigError
from strapcal.models import G0
from strapcal.schemas import AXES
from strapcal.sensors import SensorModel, nominal_conversion

__all__ = [
    "ACC_SI",
    "GYR_SI",
    "Conversion",
    "Sensor",
    "axis_conversion",
    "session_conversions",
    "si_conversion",
]

Array = NDArray[np.float64]
Sensor = Literal["acc", "gyr"]

#: Raw units per g of the accelerometer SI-like units.
ACC_SI: dict[str, float] = {"m/s^2": G0, "g": 1.0}
#: Raw units per deg/s of the gyro SI-like units.
GYR_SI: dict[str, float] = {"deg/s": 1.0, "rad/s": math.pi / 180.0}


def _vec3(value: ArrayLike, what: str) -> Array:
    v = np.broadcast_to(np.asarray(value, dtype=np.float64), (3,)).copy()
    if not np.all(np.isfinite(v)):
        raise ConfigError(f"conversion {what} must be finite, got {v.tolist()}")
    return v


@dataclass(frozen=True)
class Conversion:
    """Per-axis affine conversion of one triad (see the module docstring).

    Attributes
    ----------
    sensor
        ``acc`` or ``gyr``.
    offset
        Raw reading at zero input, per axis (raw units).
    scale
        Raw units per g (accelerometer) or per deg/s (gyro), per axis; non-zero.
    raw_unit
        Unit of the raw readings (``counts``, ``V``, ``m/s^2``, ...).
    source
        Where the numbers came from, e.g. ``nominal mpu6050``, ``fit.axis (tilt)``,
        ``data: ellipsoid through 37 poses``.
    """

    sensor: Sensor
    offset: tuple[float, float, float]
    scale: tuple[float, float, float]
    raw_unit: str
    source: str

    def __post_init__(self) -> None:
        off = _vec3(self.offset, "offset")
        sc = _vec3(self.scale, "scale")
        if np.any(sc == 0):
            raise ConfigError(f"conversion scale must be non-zero, got {sc.tolist()}")
        object.__setattr__(self, "offset", tuple(float(x) for x in off))
        object.__setattr__(self, "scale", tuple(float(x) for x in sc))

    @classmethod
    def of(
        cls, sensor: Sensor, *, offset: ArrayLike, scale: ArrayLike, raw_unit: str, source: str
    ) -> Conversion:
        """A conversion from scalars or per-axis values."""
        off, sc = _vec3(offset, "offset"), _vec3(scale, "scale")
        return cls(
            sensor=sensor,
            offset=(float(off[0]), float(off[1]), float(off[2])),
            scale=(float(sc[0]), float(sc[1]), float(sc[2])),
            raw_unit=raw_unit,
            source=source,
        )

    @property
    def offset_array(self) -> Array:
        return np.asarray(self.offset, dtype=np.float64)

    @property
    def scale_array(self) -> Array:
        return np.asarray(self.scale, dtype=np.float64)

    @property
    def factor(self) -> Array:
        """Physical units (m/s^2 or deg/s) per raw unit, per axis."""
        unit = G0 if self.sensor == "acc" else 1.0
        return unit / self.scale_array

    def to_physical(self, raw: ArrayLike) -> Array:
        """Raw readings ``(..., 3)`` to ``F_o`` [m/s^2] or ``w_o`` [deg/s] (Eq. 10 / 17)."""
        return (np.asarray(raw, dtype=np.float64) - self.offset_array) * self.factor

    def sigma_to_physical(self, raw_se: ArrayLike) -> Array:
        """Standard errors of raw readings to the physical unit."""
        return np.asarray(raw_se, dtype=np.float64) * np.abs(self.factor)

    def to_raw(self, physical: ArrayLike) -> Array:
        """``F_o``/``w_o`` back to raw readings (Eq. 9 / 16)."""
        return np.asarray(physical, dtype=np.float64) / self.factor + self.offset_array


def si_conversion(sensor: Sensor, raw_unit: str) -> Conversion | None:
    """The exact conversion of an SI-like raw unit (``m/s^2``, ``g``, ``deg/s``, ``rad/s``), or
    ``None`` for any other unit."""
    table = ACC_SI if sensor == "acc" else GYR_SI
    if raw_unit not in table:
        return None
    return Conversion.of(
        sensor, offset=0.0, scale=table[raw_unit], raw_unit=raw_unit, source=f"raw unit {raw_unit}"
    )


def axis_conversion(
    sensor: Sensor, axis: pl.DataFrame | None, session: str, raw_unit: str
) -> Conversion | None:
    """The ``fit.axis`` (``axis_linear``) conversion of ``session``, else of the first axis
    session, else ``None``."""
    if axis is None or axis.height == 0:
        return None
    rows = axis.filter((pl.col("sensor") == sensor) & (pl.col("method") == "axis_linear"))
    same = rows.filter(pl.col("session") == session)
    rows = same if same.height else rows
    if rows.height == 0:
        return None
    first = rows["session"].sort()[0]
    rows = rows.filter(pl.col("session") == first)
    vals = dict(zip(rows["parameter"].to_list(), rows["value"].to_list(), strict=True))
    try:
        scale = np.array([vals[f"S_f_{a}"] for a in AXES], dtype=np.float64)
        offset = np.array([vals[f"b_raw_{a}"] for a in AXES], dtype=np.float64)
    except (KeyError, TypeError):
        return None
    if scale.size != 3 or not np.all(np.isfinite(scale)) or np.any(scale == 0):
        return None
    return Conversion.of(
        sensor, offset=offset, scale=scale, raw_unit=raw_unit, source=f"fit.axis ({first})"
    )


def session_conversions(
    *,
    model: SensorModel | None,
    acc_raw_unit: str,
    gyr_raw_unit: str,
    session: str = "",
    axis: pl.DataFrame | None = None,
) -> tuple[Conversion | None, Conversion | None]:
    """The conversions of a session's accelerometer and gyro: its own (or the first) per-axis
    fit, else the sensor model's nominal one, else the exact one of an SI unit; ``None`` where
    none is declared (raw counts of an unknown sensor: the conversion comes from the data)."""
    out: list[Conversion | None] = []
    for sensor, unit in (("acc", acc_raw_unit), ("gyr", gyr_raw_unit)):
        s: Sensor = "acc" if sensor == "acc" else "gyr"
        conv = axis_conversion(s, axis, session, unit)
        if conv is None and model is not None:
            conv = nominal_conversion(model, s)
        if conv is None:
            conv = si_conversion(s, unit)
        out.append(conv)
    return out[0], out[1]
