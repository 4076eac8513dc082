"""Apply a calibration to raw samples.

For each sample (Eq. 10, 14, 17, 15)::

    F_o = g0 (x_acc - offset_a) / S_f,a                 per-axis conversion, m/s^2
    F^p = R  M_a diag(1/(1+dS_a)) (F_o + b_a + S_nl F_o^2)
    w_o = (x_gyr - offset_g) / S_f,g - G F^p            per-axis conversion, deg/s
    w^p = M_g diag(1/(1+dS_g)) (w_o + b_g)

``R`` is the accelerometer frame rotation (identity for strapcal fits, set by imports) and ``G``
the gyro g-sensitivity (zero unless imported). Temperature compensation enters through
:func:`temperature_correction`, the one seam where a thermal model will adjust the parameters
per sample; until a calibration carries ``temperature_model`` it returns them unchanged, and a
calibration that does carry one is refused rather than silently applied without it.
"""

from __future__ import annotations

import numpy as np
import polars as pl
from numpy.typing import NDArray

from strapcal.calfile import Calibration, SensorCalibration
from strapcal.calibration.conversion import Conversion
from strapcal.errors import InputError
from strapcal.models import acc_forward, gyr_forward
from strapcal.schemas import ACC, GYR

__all__ = ["apply_calibration", "temperature_correction"]

Array = NDArray[np.float64]


def temperature_correction(
    cal: Calibration, *, temp_c: Array | None
) -> tuple[SensorCalibration, SensorCalibration | None]:
    """The triad calibrations to use at the samples' temperatures (seam for thermal models).

    Raises :class:`InputError` when ``cal`` carries a temperature model, which this version
    cannot evaluate yet.
    """
    del temp_c
    if cal.temperature_model is not None:
        raise InputError(
            f"calibration {cal.unit}/{cal.session} has a temperature model, which this strapcal "
            "cannot apply yet; upgrade strapcal"
        )
    return cal.acc, cal.gyr


def _raw(samples: pl.DataFrame, cols: tuple[str, ...]) -> Array:
    missing = [c for c in cols if c not in samples.columns]
    if missing:
        raise InputError(f"samples: missing column {missing[0]!r} (need {', '.join(cols)})")
    x = samples.select(cols).to_numpy().astype(np.float64)
    return x


def _conversion(s: SensorCalibration) -> Conversion:
    return Conversion.of(
        s.sensor, offset=s.offset, scale=s.scale, raw_unit=s.raw_unit, source="calibration file"
    )


def apply_calibration(
    cal: Calibration,
    samples: pl.DataFrame,
    *,
    acc_raw_unit: str,
    gyr_raw_unit: str,
    sensor_model: str | None = None,
) -> pl.DataFrame:
    """Calibrated samples: ``acc_x..z`` [m/s^2] and ``gyr_x..z`` [deg/s] in the platform frame.

    Parameters
    ----------
    cal
        The calibration (:func:`strapcal.calfile.read_calibration`).
    samples
        Raw samples with the SAMPLES columns (at least ``acc_*``; ``gyr_*`` when ``cal`` has a
        gyro part). Other columns (``unit``, ``session``, ``t``, ``temp_c``, ``step``) are kept.
    acc_raw_unit, gyr_raw_unit
        The raw units of the samples (from their session metadata); they must match the units
        the calibration was made for.
    sensor_model
        The samples' sensor model; when given it must match the calibration's.

    Examples
    --------
    >>> import polars as pl
    >>> from strapcal.calfile import Calibration, SensorCalibration
    >>> acc = SensorCalibration(sensor="acc", raw_unit="counts", offset=(0, 0, 0),
    ...                         scale=(16384, 16384, 16384), values={})
    >>> cal = Calibration(unit="u1", session="s1", date="", method="box",
    ...                   sensor_model="mpu6050", acc=acc, gyr=None)
    >>> df = pl.DataFrame({"acc_x": [0.0], "acc_y": [0.0], "acc_z": [16384.0]})
    >>> apply_calibration(cal, df, acc_raw_unit="counts", gyr_raw_unit="counts")["acc_z"][0]
    9.80665
    """
    if sensor_model is not None and cal.sensor_model and sensor_model != cal.sensor_model:
        raise InputError(
            f"calibration {cal.unit}/{cal.session} is for sensor model {cal.sensor_model!r}, "
            f"the samples are {sensor_model!r}"
        )
    if acc_raw_unit != cal.acc.raw_unit:
        raise InputError(
            f"samples: accelerometer raw unit {acc_raw_unit!r} does not match the calibration's "
            f"{cal.acc.raw_unit!r}"
        )
    if cal.gyr is not None and gyr_raw_unit != cal.gyr.raw_unit:
        raise InputError(
            f"samples: gyro raw unit {gyr_raw_unit!r} does not match the calibration's "
            f"{cal.gyr.raw_unit!r}"
        )
    temp = samples["temp_c"].to_numpy().astype(np.float64) if "temp_c" in samples.columns else None
    acc, gyr = temperature_correction(cal, temp_c=temp)
    xa = _raw(samples, ACC)
    f_o = _conversion(acc).to_physical(xa)  # Eq. (10)
    f_p = acc_forward(acc.vector(), f_o) @ acc.matrix_or_default().T  # Eq. (14)
    out = {c: f_p[:, i] for i, c in enumerate(ACC)}
    if gyr is not None:
        xg = _raw(samples, GYR)
        w_o = _conversion(gyr).to_physical(xg)  # Eq. (17)
        w_o = w_o - f_p @ gyr.matrix_or_default().T  # g-sensitivity
        w_p = gyr_forward(gyr.vector(), w_o)  # Eq. (15)
        out.update({c: w_p[:, i] for i, c in enumerate(GYR)})
    else:  # no gyro calibration: raw gyro values must not pass for calibrated ones
        out.update({c: np.full(len(samples), np.nan) for c in GYR if c in samples.columns})
    return samples.with_columns([pl.Series(c, v, dtype=pl.Float64) for c, v in out.items()])
