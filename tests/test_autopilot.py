"""PX4 and ArduPilot exports reproduce the temperature model under each firmware's convention."""

from __future__ import annotations

import math

import numpy as np
import polars as pl
import pytest

from strapcal.autopilot import ardupilot_params, px4_params
from strapcal.errors import ConfigError
from strapcal.thermal import ThermalModel, fit_thermal_model

TEMPS = [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0]
# true bias polynomials in (T - 25), per sensor and axis
TRUE = {
    ("acc", "x"): [0.05, 1e-3, 2e-5],
    ("acc", "y"): [-0.02, -5e-4, 0.0],
    ("acc", "z"): [0.10, 2e-3, -1e-5],
    ("gyr", "x"): [0.5, 0.01, 1e-4],
    ("gyr", "y"): [-0.3, 0.02, 0.0],
    ("gyr", "z"): [0.2, -0.01, 3e-5],
}


def _model(temps: list[float] = TEMPS) -> ThermalModel:
    rows = []
    for (sensor, axis), coef in TRUE.items():
        for t in temps:
            rows.append(
                {
                    "sensor": sensor,
                    "method": "triad_lm",
                    "parameter": f"b_{axis}",
                    "value": float(np.polynomial.polynomial.polyval(t - 25.0, coef)),
                    "se": 1e-6,
                    "temp_c": t,
                }
            )
    return fit_thermal_model(pl.DataFrame(rows), unit="imu-1", t_ref=25.0)


def _true_bias(sensor: str, axis: str, t: float) -> float:
    return float(np.polynomial.polynomial.polyval(t - 25.0, TRUE[(sensor, axis)]))


def test_px4_offsets_are_minus_the_bias_in_si() -> None:
    text = px4_params(_model(), instance=1, device_ids={"acc": 123, "gyr": 456})
    params = {}
    for line in text.splitlines():
        if line.startswith("#"):
            continue
        _, _, name, value, _ = line.split("\t")
        params[name] = float(value)
    assert params["TC_A1_ID"] == 123 and params["TC_G1_ID"] == 456
    assert params["TC_A1_TMIN"] == 0.0 and params["TC_A1_TMAX"] == 60.0
    for letter, sensor, factor in (("A", "acc", 1.0), ("G", "gyr", math.pi / 180.0)):
        for j, axis in enumerate("xyz"):
            for t in (5.0, 33.0, 58.0):
                dt = t - params[f"TC_{letter}1_TREF"]
                offset = sum(params[f"TC_{letter}1_X{k}_{j}"] * dt**k for k in range(4))
                assert offset == pytest.approx(
                    -_true_bias(sensor, axis, t) * factor, rel=1e-6, abs=1e-9
                )


def test_ardupilot_correction_matches_the_model_relative_to_cal_temp() -> None:
    text = ardupilot_params(_model(), imu=2)
    params = dict(line.split("=") for line in text.splitlines() if not line.startswith("#"))
    assert params["INS_TCAL2_ENABLE"] == "1"

    def correction(tag: str, axis: str, t: float) -> float:
        dt = t - 35.0
        c = [float(params[f"INS_TCAL2_{tag}{k}_{axis.upper()}"]) for k in (1, 2, 3)]
        return (c[0] * dt + c[1] * dt**2 + c[2] * dt**3) * 1e-6

    cal_temp = 25.0
    for tag, sensor, factor in (("ACC", "acc", 1.0), ("GYR", "gyr", math.pi / 180.0)):
        for axis in "xyz":
            for t in (5.0, 40.0, 55.0):
                # ArduPilot subtracts correction(T) - correction(cal_temp)
                want = -(_true_bias(sensor, axis, t) - _true_bias(sensor, axis, cal_temp)) * factor
                got = correction(tag, axis, t) - correction(tag, axis, cal_temp)
                assert got == pytest.approx(want, rel=1e-4, abs=1e-9)


def test_what_the_firmware_cannot_store_is_refused() -> None:
    with pytest.raises(ConfigError, match="instances 0-3"):
        px4_params(_model(), instance=4)
    with pytest.raises(ConfigError, match="IMUs 1-3"):
        ardupilot_params(_model(), imu=0)
    with pytest.raises(ConfigError, match="at least 10 C"):
        ardupilot_params(_model([20.0, 22.0, 24.0, 26.0]))
    model = _model()
    fit = model.fits[("acc", "triad_lm", "b_x", "all")]
    fits = dict(model.fits)
    fits[("acc", "triad_lm", "b_x", "all")] = type(fit)(
        **{**fit.__dict__, "order": 4, "coef": (*fit.coef, 0.0, 0.0)}
    )
    with pytest.raises(ConfigError, match="order 4"):
        px4_params(ThermalModel(unit="imu-1", fits=fits))
