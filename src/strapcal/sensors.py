"""Nominal raw-to-physical conversions of known sensor models.

A session declares its ``sensor_model`` and raw units; before any calibration exists, segment
detection, pose matching and fit starting points use the nominal conversion of that model
(datasheet values). The conversion is affine per axis::

    physical = (raw - offset) / scale

with ``scale`` in raw units per g (accelerometer) or per deg/s (gyro).

Shipped models
--------------
``adxl202_adxrs150``
    The reference paper's unit: ADXL202 duty cycle (0.5 at 0 g, 0.125 per g) and ADXRS150 voltage
    (2.5 V at rest, 12.5 mV per deg/s).
``mpu6050``
    An MPU-class consumer unit in counts: 16384 LSB/g (+-2 g), 131 LSB/(deg/s) (+-250 deg/s).
``si``
    Data already in m/s^2 and deg/s (e.g. a device's own nominal conversion).
``si_rad``
    Data in m/s^2 and rad/s (PX4 ULog convention).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass

from strapcal.errors import ConfigError
from strapcal.models import G0

__all__ = ["SENSOR_MODELS", "NominalConversion", "SensorModel", "get_sensor_model"]


@dataclass(frozen=True)
class NominalConversion:
    """Affine nominal conversion of one channel group: ``physical = (raw - offset) / scale``.

    ``scale`` is raw units per g for accelerometers, raw units per deg/s for gyros.
    ``rail_low``/``rail_high`` are the output rails (raw units) where the sensor clips.
    """

    raw_unit: str
    offset: float
    scale: float
    rail_low: float
    rail_high: float

    def to_physical(self, raw: float) -> float:
        """Raw to g (accelerometer) or deg/s (gyro)."""
        return (raw - self.offset) / self.scale


@dataclass(frozen=True)
class SensorModel:
    """A known sensor combination: nominal conversions of accelerometer and gyro.

    ``acc_range_g`` and ``gyr_range_dps`` are the rated full scale (for nonlinearity in % FS).
    ``temp_range_c`` is the rated operating temperature range.
    """

    name: str
    description: str
    acc: NominalConversion
    gyr: NominalConversion
    acc_range_g: float
    gyr_range_dps: float
    temp_range_c: tuple[float, float]

    def acc_to_si(self, raw: float) -> float:
        """Nominal accelerometer conversion to m/s^2."""
        return self.acc.to_physical(raw) * G0


SENSOR_MODELS: dict[str, SensorModel] = {
    "adxl202_adxrs150": SensorModel(
        name="adxl202_adxrs150",
        description="ADXL202 (duty cycle) + ADXRS150 (volts), the reference paper's unit",
        acc=NominalConversion("duty_cycle", 0.5, 0.125, 0.0, 1.0),
        gyr=NominalConversion("V", 2.5, 0.0125, 0.25, 4.75),
        acc_range_g=2.0,
        gyr_range_dps=150.0,
        temp_range_c=(-40.0, 85.0),
    ),
    "mpu6050": SensorModel(
        name="mpu6050",
        description="MPU-6050-class consumer IMU in counts (+-2 g, +-250 deg/s)",
        acc=NominalConversion("counts", 0.0, 16384.0, -32768.0, 32767.0),
        gyr=NominalConversion("counts", 0.0, 131.0, -32768.0, 32767.0),
        acc_range_g=2.0,
        gyr_range_dps=250.0,
        temp_range_c=(-40.0, 85.0),
    ),
    "si": SensorModel(
        name="si",
        description="already in m/s^2 and deg/s",
        acc=NominalConversion("m/s^2", 0.0, G0, -math.inf, math.inf),
        gyr=NominalConversion("deg/s", 0.0, 1.0, -math.inf, math.inf),
        acc_range_g=16.0,
        gyr_range_dps=2000.0,
        temp_range_c=(-40.0, 85.0),
    ),
    "si_rad": SensorModel(
        name="si_rad",
        description="already in m/s^2 and rad/s",
        acc=NominalConversion("m/s^2", 0.0, G0, -math.inf, math.inf),
        gyr=NominalConversion("rad/s", 0.0, math.pi / 180.0, -math.inf, math.inf),
        acc_range_g=16.0,
        gyr_range_dps=2000.0,
        temp_range_c=(-40.0, 85.0),
    ),
}


def get_sensor_model(name: str) -> SensorModel:
    """The shipped sensor model ``name``; the error suggests close names."""
    try:
        return SENSOR_MODELS[name]
    except KeyError:
        close = difflib.get_close_matches(name, list(SENSOR_MODELS), n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ConfigError(
            f"unknown sensor model {name!r}{hint}; known: {', '.join(SENSOR_MODELS)}"
        ) from None
