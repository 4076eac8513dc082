"""Autopilot exports of the temperature model: PX4 ``TC_*`` and ArduPilot ``INS_TCALn_*``.

Both autopilots compensate only the **bias** (offset) of each axis with a third-order polynomial
in temperature; scale factors and misalignments have no temperature terms there. strapcal's
triad bias ``b`` is *added* to the per-axis output (Eq. 14, 15: ``F_o + b``), whereas both
autopilots *subtract* an offset, so ``offset(T) = -b(T)``. Accelerometer offsets are in m/s^2,
gyro offsets in rad/s (strapcal's gyro biases are deg/s and are converted).

PX4 (``src/modules/sensors/temperature_compensation``)
    ``offset = X0 + X1 dT + X2 dT^2 + X3 dT^3`` with ``dT = clamp(T, TMIN, TMAX) - TREF``,
    ``corrected = raw - offset``. Parameters per sensor instance ``i`` (0-3) and axis ``j``:
    ``TC_Ai_ID``, ``TC_Ai_TREF``, ``TC_Ai_TMIN``, ``TC_Ai_TMAX``, ``TC_Ai_Xk_j`` (and ``TC_Gi_*``
    for gyros), plus ``TC_A_ENABLE``/``TC_G_ENABLE``. Written as a QGroundControl parameter
    file (tab-separated: vehicle id, component id, name, value, type; type 9 = float, 6 = int32).
ArduPilot (``AP_InertialSensor_tempcal``)
    ``correction(T) = (c1 dT + c2 dT^2 + c3 dT^3) * 1e-6`` with ``dT = clamp(T, TMIN, TMAX) - 35``
    and **no constant term**: the constant offset belongs to the ordinary accelerometer/gyro
    calibration made at ``cal_temp``, and ArduPilot subtracts ``correction(T) -
    correction(cal_temp)``. Parameters per IMU ``n`` (1-3): ``INS_TCALn_ENABLE``,
    ``INS_TCALn_TMIN``, ``INS_TCALn_TMAX``, ``INS_TCALn_ACCk_X/Y/Z`` and ``INS_TCALn_GYRk_X/Y/Z``
    (``k`` = 1..3, coefficients scaled by 1e6). strapcal re-expands its polynomial about 35 C and
    drops the constant. Written as ``NAME=value`` lines (ArduPilot's persistent-parameter form).

What a firmware cannot store is refused with a one-line error: polynomial orders above 3,
sensor instances beyond the firmware's slots, non-finite coefficients, an empty temperature range
or (ArduPilot) a range narrower than the 10 C its calibration requires.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from strapcal.errors import ConfigError
from strapcal.thermal import PolyFit, ThermalModel

__all__ = ["ardupilot_params", "bias_offsets", "px4_params"]

_AXES = ("x", "y", "z")
_DEG = math.pi / 180.0


def _shift_polynomial(coef: tuple[float, ...], shift: float) -> np.ndarray:
    """Coefficients of ``p(dT)`` re-expanded in ``dT' = dT - shift`` (``p`` given in ``dT``)."""
    p = np.polynomial.Polynomial(coef)
    return np.asarray(p(np.polynomial.Polynomial([shift, 1.0])).coef, dtype=np.float64)


def bias_offsets(
    model: ThermalModel, *, sensor: str, method: str = "triad_lm"
) -> tuple[list[np.ndarray], float, float, float]:
    """Autopilot offset polynomials ``offset_j(T - t_ref)`` (SI) for the three axes of ``sensor``.

    Returns ``(coefs per axis (lowest order first), t_ref, t_min, t_max)``.
    """
    fits: list[PolyFit] = []
    for axis in _AXES:
        key = (sensor, method, f"b_{axis}", "all")
        if key not in model.fits:
            raise ConfigError(
                f"unit {model.unit!r}: no temperature model for {sensor} {method} b_{axis}; "
                "autopilot exports need a bias model for every axis"
            )
        fits.append(model.fits[key])
    factor = -(_DEG if sensor == "gyr" else 1.0)  # offset = -b, gyro deg/s -> rad/s
    t_refs = {f.t_ref for f in fits}
    if len(t_refs) != 1:
        raise ConfigError(
            f"unit {model.unit!r}: the three {sensor} bias models use different T_ref"
        )
    coefs = []
    for axis, fit in zip(_AXES, fits, strict=True):
        if fit.order > 3:
            raise ConfigError(
                f"unit {model.unit!r}: {sensor} b_{axis} has a temperature polynomial of order "
                f"{fit.order}; autopilots store at most order 3 (refit with max_order=3)"
            )
        c = np.zeros(4)
        c[: fit.order + 1] = np.asarray(fit.coef) * factor
        if not np.all(np.isfinite(c)):
            raise ConfigError(f"unit {model.unit!r}: {sensor} b_{axis} has non-finite coefficients")
        coefs.append(c)
    t_min = max(f.t_min for f in fits)
    t_max = min(f.t_max for f in fits)
    if not t_max > t_min:
        raise ConfigError(
            f"unit {model.unit!r}: the {sensor} bias models share no temperature range "
            f"({t_min:.1f}..{t_max:.1f} C)"
        )
    return coefs, t_refs.pop(), t_min, t_max


def px4_params(
    model: ThermalModel,
    *,
    instance: int = 0,
    device_ids: Mapping[str, int] | None = None,
    method: str = "triad_lm",
) -> str:
    """A QGroundControl parameter file with PX4 ``TC_A*``/``TC_G*`` for one accelerometer and gyro.

    Parameters
    ----------
    instance
        PX4 sensor instance 0-3.
    device_ids
        ``{"acc": id, "gyr": id}``: the PX4 device ids the calibration is for (``TC_Ai_ID``).
    """
    if not 0 <= instance <= 3:
        raise ConfigError(f"PX4 stores thermal calibrations for instances 0-3, not {instance}")
    ids = dict(device_ids or {})
    rows: list[tuple[str, float | int, int]] = []
    for sensor, letter in (("acc", "A"), ("gyr", "G")):
        coefs, t_ref, t_min, t_max = bias_offsets(model, sensor=sensor, method=method)
        prefix = f"TC_{letter}{instance}"
        rows.append((f"TC_{letter}_ENABLE", 1, 6))
        rows.append((f"{prefix}_ID", int(ids.get(sensor, 0)), 6))
        rows.append((f"{prefix}_TMAX", t_max, 9))
        rows.append((f"{prefix}_TMIN", t_min, 9))
        rows.append((f"{prefix}_TREF", t_ref, 9))
        for k in range(4):
            for j, c in enumerate(coefs):
                rows.append((f"{prefix}_X{k}_{j}", float(c[k]), 9))
    lines = [
        f"# PX4 thermal compensation for unit {model.unit} (strapcal)",
        "# offset = X0 + X1 dT + X2 dT^2 + X3 dT^3, dT = clamp(T, TMIN, TMAX) - TREF; raw - offset",
        "# Vehicle-Id\tComponent-Id\tName\tValue\tType",
    ]
    for name, value, kind in sorted(rows):
        text = str(value) if kind == 6 else f"{float(value):.9g}"
        lines.append(f"1\t1\t{name}\t{text}\t{kind}")
    return "\n".join(lines) + "\n"


def ardupilot_params(model: ThermalModel, *, imu: int = 1, method: str = "triad_lm") -> str:
    """ArduPilot ``INS_TCALn_*`` parameters (``NAME=value`` lines) for IMU ``imu`` (1-3)."""
    if not 1 <= imu <= 3:
        raise ConfigError(f"ArduPilot stores temperature calibrations for IMUs 1-3, not {imu}")
    out: dict[str, str] = {f"INS_TCAL{imu}_ENABLE": "1"}
    ranges = []
    for sensor, tag in (("acc", "ACC"), ("gyr", "GYR")):
        coefs, t_ref, t_min, t_max = bias_offsets(model, sensor=sensor, method=method)
        ranges.append((t_min, t_max))
        for j, c in enumerate(coefs):
            shifted = np.zeros(4)
            s = _shift_polynomial(tuple(c), 35.0 - t_ref)  # Eq. in dT' = T - 35
            shifted[: min(4, s.size)] = s[:4]
            for k in (1, 2, 3):  # no constant term; scaled by 1e6
                out[f"INS_TCAL{imu}_{tag}{k}_{_AXES[j].upper()}"] = f"{shifted[k] * 1e6:.6f}"
    t_min = max(r[0] for r in ranges)
    t_max = min(r[1] for r in ranges)
    if t_max - t_min < 10.0:
        raise ConfigError(
            f"unit {model.unit!r}: ArduPilot needs a calibration range of at least 10 C, "
            f"the model covers {t_min:.1f}..{t_max:.1f} C"
        )
    out[f"INS_TCAL{imu}_TMIN"] = f"{t_min:.2f}"
    out[f"INS_TCAL{imu}_TMAX"] = f"{t_max:.2f}"
    header = (
        f"# ArduPilot temperature calibration for unit {model.unit} (strapcal)\n"
        "# correction = (c1 dT + c2 dT^2 + c3 dT^3) * 1e-6, dT = clamp(T, TMIN, TMAX) - 35\n"
    )
    return header + "".join(f"{k}={v}\n" for k, v in sorted(out.items()))
