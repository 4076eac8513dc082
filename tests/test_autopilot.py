"""PX4 and ArduPilot exports load under their tools' own file rules and reproduce the temperature
model under each firmware's convention.

The files are read the way the tools read them: the PX4 ``.params`` file with QGroundControl's
parameter-file rules (``ParameterManager::readParametersFromStream``: ``#`` lines skipped, five
tab-separated fields, the vehicle and component ids, a MAVLink type that matches the parameter's
declared type, an int32 value written as an integer), the ArduPilot ``.param`` file with
pymavlink's own loader (``MAVParmDict.load``, MAVProxy's ``param load``). The corrections are then
computed as the firmware computes them (PX4 ``calc_thermal_offsets_3D``; ArduPilot
``TCal::correct_sensor`` in its current fixed-35 C form and in its earlier midpoint form) and
compared with the simulated bias polynomials the model was fitted to.
"""

from __future__ import annotations

import contextlib
import io
import math
import re
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from strapcal.autopilot import ardupilot_params, px4_device_id, px4_params
from strapcal.errors import ConfigError
from strapcal.thermal import ThermalModel, fit_thermal_model

mavparm = pytest.importorskip("pymavlink.mavparm", reason="pymavlink is in the test extra")

TEMPS = [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0]
# true bias polynomials in (T - 25), per sensor and axis (acc m/s^2, gyr deg/s)
TRUE = {
    ("acc", "x"): [0.05, 1e-3, 2e-5],
    ("acc", "y"): [-0.02, -5e-4, 0.0],
    ("acc", "z"): [0.10, 2e-3, -1e-5],
    ("gyr", "x"): [0.5, 0.01, 1e-4],
    ("gyr", "y"): [-0.3, 0.02, 0.0],
    ("gyr", "z"): [0.2, -0.01, 3e-5],
}
UNIT = {"acc": 1.0, "gyr": math.pi / 180.0}  # to the autopilots' m/s^2 and rad/s

INT32, FLOAT = 6, 9  # MAVLink MAV_PARAM_TYPE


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


def _offset(sensor: str, axis: str, t: float) -> float:
    """The autopilot's offset (subtracted from the reading): minus strapcal's additive bias."""
    return -float(np.polynomial.polynomial.polyval(t - 25.0, TRUE[(sensor, axis)])) * UNIT[sensor]


def _px4_type(name: str) -> int:
    """PX4's declared type of a thermal-compensation parameter (temp_comp_params_*.yaml)."""
    return INT32 if name.endswith("_ID") or name.endswith("_ENABLE") else FLOAT


def qgc_load(text: str, *, vehicle_id: int = 1) -> dict[str, float]:
    """Read a parameter file with QGroundControl's rules; every data line must be accepted."""
    params: dict[str, float] = {}
    for line in text.split("\n"):
        if line.startswith("#") or line == "":
            continue
        fields = line.split("\t")
        assert len(fields) == 5, f"QGC skips a line without 5 tab-separated fields: {line!r}"
        vid, cid, name, value, kind = fields
        assert int(vid) == vehicle_id, f"QGC refuses a file saved from system {vid}"
        assert int(cid) == 1, f"{name}: component {cid} is not the autopilot"
        assert len(name) <= 16, f"{name}: MAVLink parameter ids have at most 16 characters"
        assert int(kind) == _px4_type(name), f"QGC skips {name}: type mismatch {kind}"
        if int(kind) == INT32:
            assert re.fullmatch(r"[+-]?\d+", value), f"{name}: {value!r} is not an int32"
            assert -(2**31) <= int(value) < 2**31, f"{name}: {value} overflows int32"
            params[name] = int(value)
        else:
            params[name] = float(value)
    return params


def mavproxy_load(text: str, tmp_path: Path) -> dict[str, float]:
    """Read a parameter file with pymavlink's loader; every data line must be accepted."""
    path = tmp_path / "tcal.param"
    path.write_text(text)
    data_lines = [ln for ln in text.splitlines() if ln.split("#")[0].strip()]
    for line in data_lines:  # Mission Planner's NAME,VALUE form, no exponent notation
        assert re.fullmatch(r"[A-Z0-9_]{1,16},-?\d+(\.\d+)?", line), line
    params = mavparm.MAVParmDict()
    said = io.StringIO()
    with contextlib.redirect_stdout(said):
        assert params.load(str(path))
    assert "Invalid line" not in said.getvalue(), said.getvalue()
    assert f"Loaded {len(data_lines)} parameters" in said.getvalue(), said.getvalue()
    return dict(params)


def px4_offset(params: dict[str, float], prefix: str, axis: int, temp: float) -> float:
    """PX4 ``calc_thermal_offsets_3D``: the temperature clipped to TMIN..TMAX, about TREF."""
    t = min(max(temp, params[f"{prefix}_TMIN"]), params[f"{prefix}_TMAX"])
    dt = t - params[f"{prefix}_TREF"]
    return sum(params[f"{prefix}_X{k}_{axis}"] * dt**k for k in range(4))


def ardupilot_correction(
    params: dict[str, float], imu: int, tag: str, axis: str, temp: float, *, firmware: str
) -> float:
    """What ``TCal::correct_sensor`` subtracts from a reading at ``temp`` (0 when it skips)."""
    t_min, t_max = params[f"INS_TCAL{imu}_TMIN"], params[f"INS_TCAL{imu}_TMAX"]
    if firmware == "35":
        t_0 = 35.0
    else:  # the first implementation: the midpoint, and no correction unless it is above 0 C
        t_0 = 0.5 * (t_min + t_max)
        if t_0 <= 0:
            return 0.0
    c = [params[f"INS_TCAL{imu}_{tag}{k}_{axis.upper()}"] for k in (1, 2, 3)]

    def poly(dt: float) -> float:
        return (c[0] + (c[1] + c[2] * dt) * dt) * dt * 1e-6

    cal_temp = params[f"INS_{tag}{imu}_CALTEMP"]
    clamp = lambda v: min(max(v, t_min), t_max)  # noqa: E731
    return poly(clamp(temp) - t_0) - poly(clamp(cal_temp) - t_0)


def test_px4_file_loads_in_qgc_and_gives_minus_the_bias() -> None:
    text = px4_params(_model(), instance=1, device_ids={"acc": 123, "gyr": 456})
    params = qgc_load(text)
    assert params["TC_A1_ID"] == 123 and params["TC_G1_ID"] == 456
    assert params["TC_A_ENABLE"] == 1 and params["TC_G_ENABLE"] == 1
    assert params["TC_A1_TMIN"] == 0.0 and params["TC_A1_TMAX"] == 60.0
    for letter, sensor in (("A", "acc"), ("G", "gyr")):
        for j, axis in enumerate("xyz"):
            for t in (5.0, 33.0, 58.0):
                got = px4_offset(params, f"TC_{letter}1", j, t)
                assert got == pytest.approx(_offset(sensor, axis, t), rel=1e-6, abs=1e-9)
            # beyond the calibrated range PX4 holds the offset at the range's end
            got = px4_offset(params, f"TC_{letter}1", j, 75.0)
            assert got == pytest.approx(_offset(sensor, axis, 60.0), rel=1e-6, abs=1e-9)


def test_px4_device_ids_of_2_31_and_above_are_stored_as_int32() -> None:
    device_id = 0x80000A01
    params = qgc_load(px4_params(_model(), device_ids={"acc": device_id, "gyr": 7}))
    assert params["TC_A0_ID"] < 0  # the int32 parameter holds the two's complement
    assert int(params["TC_A0_ID"]) & 0xFFFFFFFF == device_id  # what PX4 compares
    assert px4_device_id(2**32 - 1) == -1 and px4_device_id(2**31 - 1) == 2**31 - 1
    with pytest.raises(ConfigError, match="unsigned 32-bit"):
        px4_device_id(2**32)
    with pytest.raises(ConfigError, match="unsigned 32-bit"):
        px4_device_id(-1)


def test_px4_refuses_a_missing_or_zero_device_id_unless_asked() -> None:
    with pytest.raises(ConfigError, match=r"TC_A0_ID: .*device_id is not known.*ignored"):
        px4_params(_model())
    with pytest.raises(ConfigError, match=r"TC_G2_ID: the gyro's PX4 device_id is 0"):
        px4_params(_model(), instance=2, device_ids={"acc": 5, "gyr": 0})
    text = px4_params(_model(), device_ids={"acc": 0, "gyr": 0}, allow_zero_id=True)
    params = qgc_load(text)
    assert params["TC_A0_ID"] == 0 and params["TC_G0_ID"] == 0
    assert "zero on purpose" in text


@pytest.mark.parametrize("tref", ["35", "midpoint"])
def test_ardupilot_file_loads_in_pymavlink_and_corrects_like_its_firmware(
    tref: str, tmp_path: Path
) -> None:
    text = ardupilot_params(_model(), imu=2, tref=tref, cal_temp=22.0)  # type: ignore[arg-type]
    params = mavproxy_load(text, tmp_path)
    assert params["INS_TCAL2_ENABLE"] == 1
    assert params["INS_TCAL2_TMIN"] == 0.0 and params["INS_TCAL2_TMAX"] == 60.0
    assert params["INS_ACC2_CALTEMP"] == 22.0 and params["INS_GYR2_CALTEMP"] == 22.0
    said = (
        "current firmware: fixed reference temperature T0 = 35 C"
        if tref == "35"
        else "older firmware: reference T0 = midpoint of TMIN and TMAX = 30 C"
    )
    assert text.splitlines()[1].startswith(f"# Targets {said}")
    for tag, sensor in (("ACC", "acc"), ("GYR", "gyr")):
        for axis in "xyz":
            for t in (5.0, 40.0, 55.0, 70.0):
                # the firmware removes the change of the offset since the offsets' calibration
                want = _offset(sensor, axis, min(t, 60.0)) - _offset(sensor, axis, 22.0)
                got = ardupilot_correction(params, 2, tag, axis, t, firmware=tref)
                assert got == pytest.approx(want, rel=1e-6, abs=1e-9)


def test_ardupilot_conventions_differ_so_the_file_must_match_the_firmware(tmp_path: Path) -> None:
    params = mavproxy_load(ardupilot_params(_model(), tref="35", cal_temp=22.0), tmp_path)
    t = 55.0
    want = _offset("gyr", "x", t) - _offset("gyr", "x", 22.0)
    right = ardupilot_correction(params, 1, "GYR", "x", t, firmware="35")
    wrong = ardupilot_correction(params, 1, "GYR", "x", t, firmware="midpoint")
    assert right == pytest.approx(want, rel=1e-6)
    assert abs(wrong - want) > 0.05 * abs(want)  # midpoint 30 C, not 35 C


def test_ardupilot_calibration_temperature_defaults_to_the_reference_and_says_so(
    tmp_path: Path,
) -> None:
    text = ardupilot_params(_model(), tref="35")
    params = mavproxy_load(text, tmp_path)
    assert params["INS_ACC1_CALTEMP"] == 35.0 and params["INS_GYR1_CALTEMP"] == 35.0
    assert "not measured" in text
    text = ardupilot_params(_model([40.0, 45.0, 50.0, 55.0, 60.0]), tref="35")
    params = mavproxy_load(text, tmp_path)
    assert params["INS_ACC1_CALTEMP"] == 40.0  # the reference, within TMIN..TMAX
    text = ardupilot_params(_model(), tref="midpoint")
    assert mavproxy_load(text, tmp_path)["INS_GYR1_CALTEMP"] == 30.0


def test_what_the_firmware_cannot_store_is_refused() -> None:
    ids = {"acc": 1, "gyr": 2}
    with pytest.raises(ConfigError, match="instances 0-3"):
        px4_params(_model(), instance=4, device_ids=ids)
    with pytest.raises(ConfigError, match="IMUs 1-3"):
        ardupilot_params(_model(), imu=0)
    with pytest.raises(ConfigError, match="at least 10 C"):
        ardupilot_params(_model([20.0, 22.0, 24.0, 26.0]))
    with pytest.raises(ConfigError, match="not above 0 C"):
        ardupilot_params(_model([-30.0, -20.0, -10.0, 0.0, 10.0]), tref="midpoint")
    with pytest.raises(ConfigError, match="use 35 .* or midpoint"):
        ardupilot_params(_model(), tref="45")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="finite"):
        ardupilot_params(_model(), cal_temp=math.nan)
    model = _model()
    fit = model.fits[("acc", "triad_lm", "b_x", "all")]
    fits = dict(model.fits)
    fits[("acc", "triad_lm", "b_x", "all")] = type(fit)(
        **{**fit.__dict__, "order": 4, "coef": (*fit.coef, 0.0, 0.0)}
    )
    with pytest.raises(ConfigError, match="order 4"):
        px4_params(ThermalModel(unit="imu-1", fits=fits), device_ids=ids)
