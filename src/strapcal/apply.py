"""Apply a calibration to raw samples.

For each sample (Eq. 10, 14, 17, 15)::

    F_o = g0 (x_acc - offset_a) / S_f,a                 per-axis conversion, m/s^2
    F^p = R  M_a diag(1/(1+dS_a)) (F_o + b_a + S_nl F_o^2)
    w_o = (x_gyr - offset_g) / S_f,g - G F^p            per-axis conversion, deg/s
    w^p = M_g diag(1/(1+dS_g)) (w_o + b_g)

``R`` is the accelerometer frame rotation (identity for strapcal fits, set by imports) and ``G``
the gyro g-sensitivity (zero unless imported). A calibration with a temperature model
(``temperature_model``, :mod:`strapcal.thermal` polynomials of the calibration's method) takes
each modelled parameter at the sample's own temperature (:func:`temperature_correction`); the
samples then need ``temp_c`` within the temperatures the model was fitted on (give or take
:data:`MARGIN_C` / :data:`MARGIN_FRACTION`: no extrapolation).

A calibration is refused (:class:`InputError`, nothing computed) for samples of another unit,
another sensor model or other raw units than it was made for.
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

__all__ = ["MARGIN_C", "MARGIN_FRACTION", "apply_calibration", "temperature_correction"]

#: How far beyond a temperature model's range samples may go: the larger of ``MARGIN_C`` and
#: ``MARGIN_FRACTION`` of the range. The range is that of the calibration temperatures (session
#: means), and the samples of a session at its edge scatter around it by the sensor's noise.
MARGIN_C = 1.0
MARGIN_FRACTION = 0.05

Array = NDArray[np.float64]


def temperature_correction(
    cal: Calibration, *, n_samples: int, temp_c: Array | None
) -> list[tuple[NDArray[np.intp], Array, Array | None]]:
    """Groups of samples with the triad parameter vectors that apply to them.

    ``[(index, acc_vector, gyr_vector)]``: one group of every sample without a temperature
    model; with one, a group per distinct temperature, the modelled parameters evaluated there
    (:meth:`strapcal.thermal.PolyFit.evaluate`).

    Raises
    ------
    InputError
        The calibration has a temperature model and the samples have no ``temp_c``, a null one,
        or one outside the model's temperature range (no silent extrapolation).
    """
    acc_v = cal.acc.vector()
    gyr_v = None if cal.gyr is None else cal.gyr.vector()
    model = cal.temperature_model
    if model is None:
        return [(np.arange(n_samples), acc_v, gyr_v)]
    from strapcal.thermal import THERMAL, models_from_frame

    what = f"calibration {cal.unit}/{cal.session} has a temperature model"
    if temp_c is None or not np.all(np.isfinite(temp_c)):
        raise InputError(f"{what}: every sample needs a temp_c value (the samples have none)")
    rows = pl.DataFrame(model["rows"], schema=THERMAL)
    (thermal,) = models_from_frame(rows).values()
    lo = max(f.t_min for f in thermal.fits.values())
    hi = min(f.t_max for f in thermal.fits.values())
    t_lo, t_hi = float(np.min(temp_c)), float(np.max(temp_c))
    margin = max(MARGIN_C, MARGIN_FRACTION * (hi - lo))
    if t_lo < lo - margin or t_hi > hi + margin:
        raise InputError(
            f"{what} fitted on {lo:g}..{hi:g} C; the samples reach {t_lo:g}..{t_hi:g} C "
            f"(beyond {margin:g} C outside it is extrapolation): calibrate over the samples' "
            "temperatures"
        )
    temps, inverse = np.unique(temp_c, return_inverse=True)
    out: list[tuple[NDArray[np.intp], Array, Array | None]] = []
    for k, t in enumerate(temps):
        a, g = acc_v.copy(), None if gyr_v is None else gyr_v.copy()
        for (sensor, _method, parameter, _dir), fit in thermal.fits.items():
            vec, s = (a, cal.acc) if sensor == "acc" else (g, cal.gyr)
            if vec is None or s is None or parameter not in s.names:
                continue
            vec[s.names.index(parameter)] = float(fit.evaluate(float(t)))
        out.append((np.flatnonzero(inverse == k), a, g))
    return out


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
    unit: str | None = None,
    force_unit: bool = False,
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
    unit
        The unit that recorded the samples; when given (or when the samples have a ``unit``
        column) it must be the calibration's.
    force_unit
        Apply the calibration although the samples are of another unit (on purpose: a sibling
        unit, a fleet's mean calibration). The sensor model and raw units must still match.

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
    if force_unit:
        pass  # the user applies another unit's calibration on purpose (a sibling, a fleet mean)
    elif unit is not None and unit != cal.unit:
        raise InputError(
            f"calibration is for unit {cal.unit!r}, the samples are of unit {unit!r}; use that "
            "unit's calibration file"
        )
    if "unit" in samples.columns and not force_unit:
        others = sorted({str(u) for u in samples["unit"].drop_nulls().unique()} - {cal.unit})
        if others:
            raise InputError(
                f"calibration is for unit {cal.unit!r}, the samples are of unit {others[0]!r}; "
                "use that unit's calibration file"
            )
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
    xa = _raw(samples, ACC)
    xg = _raw(samples, GYR) if cal.gyr is not None else None
    f_o = _conversion(cal.acc).to_physical(xa)  # Eq. (10)
    w_o = (
        None if cal.gyr is None or xg is None else _conversion(cal.gyr).to_physical(xg)
    )  # Eq. (17)
    groups = temperature_correction(cal, n_samples=len(xa), temp_c=temp)
    f_p = np.empty_like(f_o)
    w_p = None if w_o is None else np.empty_like(w_o)
    for idx, pa, pg in groups:
        f_p[idx] = acc_forward(pa, f_o[idx]) @ cal.acc.matrix_or_default().T  # Eq. (14)
        if w_p is not None and w_o is not None and cal.gyr is not None and pg is not None:
            w = w_o[idx] - f_p[idx] @ cal.gyr.matrix_or_default().T  # g-sensitivity
            w_p[idx] = gyr_forward(pg, w)  # Eq. (15)
    out = {c: f_p[:, i] for i, c in enumerate(ACC)}
    if w_p is not None:
        out.update({c: w_p[:, i] for i, c in enumerate(GYR)})
    else:  # no gyro calibration: raw gyro values must not pass for calibrated ones
        out.update({c: np.full(len(samples), np.nan) for c in GYR if c in samples.columns})
    return samples.with_columns([pl.Series(c, v, dtype=pl.Float64) for c, v in out.items()])
