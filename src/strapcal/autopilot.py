"""Autopilot exports of the temperature model: PX4 ``TC_*`` and ArduPilot ``INS_TCALn_*``.

Both autopilots compensate only the **bias** (offset) of each axis with a third-order polynomial
in temperature; scale factors and misalignments have no temperature terms there. strapcal's
triad bias ``b`` is *added* to the per-axis output (Eq. 14, 15: ``F_o + b``), whereas both
autopilots *subtract* an offset, so ``offset(T) = -b(T)``. Accelerometer offsets are in m/s^2,
gyro offsets in rad/s (strapcal's gyro biases are deg/s and are converted).

PX4 (``src/modules/temperature_compensation``)
    ``offset = X0 + X1 dT + X2 dT^2 + X3 dT^3`` with ``dT = clamp(T, TMIN, TMAX) - TREF``,
    ``corrected = raw - offset``. Parameters per sensor instance ``i`` (0-3) and axis ``j``:
    ``TC_Ai_ID``, ``TC_Ai_TREF``, ``TC_Ai_TMIN``, ``TC_Ai_TMAX``, ``TC_Ai_Xk_j`` (and ``TC_Gi_*``
    for gyros), plus ``TC_A_ENABLE``/``TC_G_ENABLE``. PX4 applies slot ``i`` only to the sensor
    whose ``device_id`` equals ``TC_Ai_ID`` (compared as unsigned 32-bit), so a slot with ID 0
    applies to no sensor: the ID is required, and 0 is written only when asked for
    (``allow_zero_id``). The ID parameter is an int32, so ids of 2^31 and above are written as
    their two's-complement value. Written as a QGroundControl parameter file: ``#`` comment
    lines, then one line per parameter of five tab-separated fields (vehicle id 1, component id
    1, name, value, MAVLink type: 6 = int32 for the IDs and ENABLE flags, 9 = float otherwise).
ArduPilot (``libraries/AP_InertialSensor/AP_InertialSensor_tempcal.cpp``)
    ``correction(T) = (c1 dT + c2 dT^2 + c3 dT^3) * 1e-6`` with ``dT = clamp(T, TMIN, TMAX) -
    T_0`` and **no constant term**: the constant offset belongs to the ordinary accelerometer/gyro
    calibration, made at ``INS_ACCn_CALTEMP``/``INS_GYRn_CALTEMP``, and ArduPilot subtracts
    ``correction(T) - correction(clamp(CALTEMP, TMIN, TMAX))``. The reference ``T_0`` depends on
    the firmware: current firmware uses a fixed 35 C (``TEMP_REFERENCE``); the first
    implementation used the midpoint ``(TMIN + TMAX) / 2`` of the written range (and skipped the
    correction when that midpoint is not above 0 C). ``tref="35"`` targets the former,
    ``tref="midpoint"`` the latter; the file says which. Parameters per IMU ``n`` (1-3):
    ``INS_TCALn_ENABLE``, ``INS_TCALn_TMIN``, ``INS_TCALn_TMAX``, ``INS_TCALn_ACCk_X/Y/Z`` and
    ``INS_TCALn_GYRk_X/Y/Z`` (``k`` = 1..3, coefficients scaled by 1e6), ``INS_ACCn_CALTEMP`` and
    ``INS_GYRn_CALTEMP``. strapcal re-expands its polynomial about ``T_0`` and drops the constant.
    Written as ``NAME,VALUE`` lines with ``#`` comments (the ``.param`` form Mission Planner
    saves and loads, and MAVProxy's ``param load`` reads), values in positional notation.

The CALTEMP parameters state at which temperature the autopilot's own offsets
(``INS_ACCnOFFS_*``, ``INS_GYRnOFFS_*``) hold; strapcal cannot know it. Given (``cal_temp``) it is
written as is; otherwise the reference ``T_0`` is written and the file says it is not a
measurement. ArduPilot records the true value itself when it calibrates the accelerometers (and
the gyros at every boot), so loading the file before those calibrations is the safe order.

What a firmware cannot store is refused with a one-line error: polynomial orders above 3,
sensor instances beyond the firmware's slots, non-finite coefficients, an empty temperature range,
(PX4) a missing or zero device id, (ArduPilot) a range narrower than the 10 C its calibration
requires or a midpoint reference at or below 0 C.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Literal

import numpy as np

from strapcal.errors import ConfigError
from strapcal.thermal import PolyFit, ThermalModel

__all__ = [
    "ARDUPILOT_TREFS",
    "ARDUPILOT_TREF_C",
    "ardupilot_params",
    "bias_offsets",
    "px4_device_id",
    "px4_params",
]

_AXES = ("x", "y", "z")
_DEG = math.pi / 180.0

#: The fixed reference temperature of current ArduPilot firmware (``TEMP_REFERENCE``), C.
ARDUPILOT_TREF_C = 35.0
#: The reference-temperature conventions :func:`ardupilot_params` can target.
ARDUPILOT_TREFS = ("35", "midpoint")
ArdupilotTref = Literal["35", "midpoint"]

_UINT32_MAX = 2**32 - 1


def _shift_polynomial(coef: tuple[float, ...], shift: float) -> np.ndarray:
    """Coefficients of ``p(dT)`` re-expanded in ``dT' = dT - shift`` (``p`` given in ``dT``)."""
    p = np.polynomial.Polynomial(coef)
    return np.asarray(p(np.polynomial.Polynomial([shift, 1.0])).coef, dtype=np.float64)


def _number(value: float) -> str:
    """``value`` in positional notation with 9 significant digits (no exponent: Mission Planner
    and QGroundControl show and re-read parameter files as typed)."""
    return np.format_float_positional(
        float(value), precision=9, unique=False, fractional=False, trim="-"
    )


def _bias_method(model: ThermalModel, sensor: str) -> str:
    """The method whose ``b_x``/``b_y``/``b_z`` models of ``sensor`` to export: ``triad_lm``
    where present, else the only method that has all three."""
    methods = sorted(
        {
            m
            for (s, m, _p, d) in model.fits
            if s == sensor
            and d == "all"
            and all((s, m, f"b_{a}", "all") in model.fits for a in _AXES)
        }
    )
    if "triad_lm" in methods or not methods:
        return "triad_lm"
    if len(methods) > 1:
        raise ConfigError(
            f"unit {model.unit!r}: {sensor} bias temperature models of several methods "
            f"({', '.join(methods)}); name the method to export"
        )
    return methods[0]


def bias_offsets(
    model: ThermalModel, *, sensor: str, method: str | None = None
) -> tuple[list[np.ndarray], float, float, float]:
    """Autopilot offset polynomials ``offset_j(T - t_ref)`` (SI) for the three axes of ``sensor``.

    ``method`` defaults to ``triad_lm``, or the only method with a bias model of every axis.
    Returns ``(coefs per axis (lowest order first), t_ref, t_min, t_max)``.
    """
    if method is None:
        method = _bias_method(model, sensor)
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


def px4_device_id(device_id: int) -> int:
    """The ``TC_*_ID`` value (int32) of a PX4 ``device_id`` (uint32, 0 .. 2^32 - 1).

    PX4 compares ``device_id == (uint32_t)TC_Ai_ID``, so ids of 2^31 and above are stored as
    their two's-complement negative value.
    """
    if isinstance(device_id, bool) or not isinstance(device_id, int):
        raise ConfigError(f"device id {device_id!r}: expected an integer")
    if not 0 <= device_id <= _UINT32_MAX:
        raise ConfigError(
            f"device id {device_id}: PX4 device ids are unsigned 32-bit (0 .. {_UINT32_MAX})"
        )
    return device_id - 2**32 if device_id >= 2**31 else device_id


def px4_params(
    model: ThermalModel,
    *,
    instance: int = 0,
    device_ids: Mapping[str, int | None] | None = None,
    allow_zero_id: bool = False,
    method: str | None = None,
) -> str:
    """A QGroundControl parameter file with PX4 ``TC_A*``/``TC_G*`` for one accelerometer and gyro.

    Parameters
    ----------
    instance
        PX4 thermal-calibration slot 0-3.
    device_ids
        ``{"acc": id, "gyr": id}``: the PX4 ``device_id`` of the sensors the calibration is for
        (``TC_Ai_ID``/``TC_Gi_ID``). Required: PX4 ignores a slot whose ID matches no sensor.
    allow_zero_id
        Write an ID of 0 (or a missing one as 0) instead of refusing it: the slot then applies
        to no sensor until the ID is set on the vehicle.
    """
    if not 0 <= instance <= 3:
        raise ConfigError(f"PX4 stores thermal calibrations for instances 0-3, not {instance}")
    ids = dict(device_ids or {})
    rows: list[tuple[str, float | int, int]] = []
    header = [
        f"# PX4 thermal compensation for unit {model.unit} (strapcal)",
        "# offset = X0 + X1 dT + X2 dT^2 + X3 dT^3, dT = clamp(T, TMIN, TMAX) - TREF; raw - offset",
    ]
    for sensor, letter, name in (("acc", "A", "accelerometer"), ("gyr", "G", "gyro")):
        prefix = f"TC_{letter}{instance}"
        raw_id = ids.get(sensor)
        if not raw_id and not allow_zero_id:
            state = "is 0" if raw_id == 0 else "is not known"
            raise ConfigError(
                f"{prefix}_ID: the {name}'s PX4 device_id {state}; PX4 applies {prefix}_* only "
                "to the sensor whose device_id equals it, so the file would be ignored"
            )
        device_id = px4_device_id(int(raw_id or 0))
        coefs, t_ref, t_min, t_max = bias_offsets(model, sensor=sensor, method=method)
        rows.append((f"TC_{letter}_ENABLE", 1, 6))
        rows.append((f"{prefix}_ID", device_id, 6))
        rows.append((f"{prefix}_TMAX", t_max, 9))
        rows.append((f"{prefix}_TMIN", t_min, 9))
        rows.append((f"{prefix}_TREF", t_ref, 9))
        for k in range(4):
            for j, c in enumerate(coefs):
                rows.append((f"{prefix}_X{k}_{j}", float(c[k]), 9))
        note = "" if device_id else " (zero on purpose: applies to no sensor until set)"
        header.append(f"# {prefix}_ID = {device_id} ({device_id & _UINT32_MAX:#x}){note}")
    lines = [*header, "# Vehicle-Id\tComponent-Id\tName\tValue\tType"]
    for pname, value, kind in sorted(rows):
        text = str(int(value)) if kind == 6 else _number(value)
        lines.append(f"1\t1\t{pname}\t{text}\t{kind}")
    return "\n".join(lines) + "\n"


def ardupilot_params(
    model: ThermalModel,
    *,
    imu: int = 1,
    tref: ArdupilotTref = "35",
    cal_temp: float | None = None,
    method: str | None = None,
) -> str:
    """ArduPilot ``INS_TCALn_*`` and ``INS_ACCn/GYRn_CALTEMP`` (``NAME,VALUE`` lines) for IMU
    ``imu`` (1-3).

    ``tref`` chooses the firmware convention of the reference temperature (``"35"``: current
    firmware; ``"midpoint"``: the first implementation, ``(TMIN + TMAX) / 2``). ``cal_temp`` is
    the temperature at which the autopilot's own offsets were calibrated (default: the
    reference, marked in the file as not measured).
    """
    if not 1 <= imu <= 3:
        raise ConfigError(f"ArduPilot stores temperature calibrations for IMUs 1-3, not {imu}")
    if tref not in ARDUPILOT_TREFS:
        raise ConfigError(
            f"ArduPilot reference temperature {tref!r}: use 35 (current firmware) or midpoint "
            "(older firmware)"
        )
    if cal_temp is not None and not math.isfinite(cal_temp):
        raise ConfigError(f"calibration temperature {cal_temp!r}: expected a finite number (C)")
    parts = {
        tag: bias_offsets(model, sensor=sensor, method=method)
        for sensor, tag in (("acc", "ACC"), ("gyr", "GYR"))
    }
    t_lo = max(p[2] for p in parts.values())
    t_hi = min(p[3] for p in parts.values())
    if t_hi - t_lo < 10.0:
        raise ConfigError(
            f"unit {model.unit!r}: ArduPilot needs a calibration range of at least 10 C, "
            f"the model covers {t_lo:.1f}..{t_hi:.1f} C"
        )
    # the range as written (2 decimals, inside the model's), from which the firmware takes T_0
    t_min = math.ceil(t_lo * 100.0) / 100.0
    t_max = math.floor(t_hi * 100.0) / 100.0
    if tref == "35":
        t_0 = ARDUPILOT_TREF_C
        convention = (
            f"current firmware: fixed reference temperature T0 = {_number(t_0)} C "
            "(for older firmware that referenced the midpoint of TMIN and TMAX, export with "
            "the midpoint convention)"
        )
    else:
        t_0 = 0.5 * (t_min + t_max)
        if t_0 <= 0.0:
            raise ConfigError(
                f"unit {model.unit!r}: the midpoint of {t_min:.2f}..{t_max:.2f} C is not above "
                "0 C, and firmware with the midpoint convention then applies no correction"
            )
        convention = (
            f"older firmware: reference T0 = midpoint of TMIN and TMAX = {_number(t_0)} C "
            "(current firmware uses a fixed 35 C: export with the 35 convention for it)"
        )
    out: dict[str, str] = {f"INS_TCAL{imu}_ENABLE": "1"}
    for tag, (coefs, t_ref, _lo, _hi) in parts.items():
        for j, c in enumerate(coefs):
            shifted = np.zeros(4)
            s = _shift_polynomial(tuple(c), t_0 - t_ref)  # in dT' = T - T0
            shifted[: min(4, s.size)] = s[:4]
            for k in (1, 2, 3):  # no constant term; scaled by 1e6
                out[f"INS_TCAL{imu}_{tag}{k}_{_AXES[j].upper()}"] = _number(shifted[k] * 1e6)
    out[f"INS_TCAL{imu}_TMIN"] = _number(t_min)
    out[f"INS_TCAL{imu}_TMAX"] = _number(t_max)
    if cal_temp is None:
        cal = min(max(t_0, t_min), t_max)
        cal_note = (
            f"not measured: set to {_number(cal)} C (the reference, within TMIN..TMAX); give the "
            "temperature of the autopilot's own offset calibration, or calibrate the "
            "accelerometers after loading this file (ArduPilot then records it, and the gyro "
            "one at every boot)"
        )
    else:
        cal = float(cal_temp)
        cal_note = f"{_number(cal)} C, as given"
    out[f"INS_ACC{imu}_CALTEMP"] = _number(cal)
    out[f"INS_GYR{imu}_CALTEMP"] = _number(cal)
    header = [
        f"# ArduPilot IMU temperature calibration for unit {model.unit} (strapcal)",
        f"# Targets {convention}.",
        "# correction = (c1 dT + c2 dT^2 + c3 dT^3) * 1e-6, dT = clamp(T, TMIN, TMAX) - T0; "
        "ArduPilot subtracts correction(T) - correction(clamp(CALTEMP, TMIN, TMAX))",
        f"# INS_ACC{imu}_CALTEMP, INS_GYR{imu}_CALTEMP: temperature at which the autopilot's "
        f"offsets hold; {cal_note}",
    ]
    return "\n".join(header) + "\n" + "".join(f"{k},{v}\n" for k, v in sorted(out.items()))
