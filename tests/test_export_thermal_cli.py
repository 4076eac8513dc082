"""``strapcal export-thermal`` on a project run and on calibration files.

A simulated project (the fleet template at a low sample rate: three chamber temperatures, triad
fits, the thermal stage) whose sessions pass through a small plugin stage that stamps each unit's
``device_id`` the way an imported PX4 log does: one unit with a real id, one with 0, one with
none. The thermal stage reads those sessions, so ``export-thermal`` must find the id there. The
written files are read back with QGroundControl's rules and pymavlink's loader
(:mod:`test_autopilot`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest
import yaml
from typer.testing import CliRunner

from strapcal import api
from strapcal.calfile import Calibration, SensorCalibration, dumps_calibration
from strapcal.cli import app
from strapcal.thermal import models_from_frame
from test_autopilot import ardupilot_correction, mavproxy_load, px4_offset, qgc_load

TEMPLATE = Path(__file__).resolve().parents[1] / "benchmarks" / "fleet" / "pipeline.yaml"
DEVICE_ID = 2490378  # 0x26000a, a PX4 SPI IMU id
UNITS = {"dev-id": DEVICE_ID, "dev-zero": 0, "dev-none": None}

PLUGIN = '''
import dataclasses

import polars as pl

from strapcal.pipeline.registry import StageContext, Table, stage
from strapcal.schemas import SESSIONS


@dataclasses.dataclass(frozen=True)
class TagParams:
    """device_id per unit; units not named get none."""

    device_ids: dict[str, int] = dataclasses.field(default_factory=dict)


@stage(
    "test.device_id",
    params=TagParams,
    inputs=("sessions",),
    outputs={"sessions": Table({**SESSIONS, "device_id": pl.Int64()})},
)
def tag(ctx: StageContext, params: TagParams) -> dict[str, pl.DataFrame]:
    """The sessions with the device_id an imported PX4 log carries."""
    value = params.device_ids.get(str(ctx.unit))
    sessions = ctx.table("sessions")
    return {"sessions": sessions.with_columns(pl.lit(value, dtype=pl.Int64()).alias("device_id"))}
'''

runner = CliRunner()


@pytest.fixture(scope="module")
def project(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("export_thermal") / "proj"
    root.mkdir()
    doc = yaml.safe_load(TEMPLATE.read_text())
    doc["units"] = list(UNITS)
    doc["params"]["sample_rate_hz"] = 25.0
    doc["plugins"] = ["tag.py"]
    stages = doc["stages"]
    for name in ("report", "registry", "audit", "fleet_report"):
        stages.pop(name)
    stages["tag"] = {
        "uses": "test.device_id",
        "foreach": "units",
        "deps": {"sessions": "simulate.sessions"},
        "params": {"device_ids": {u: i for u, i in UNITS.items() if i is not None}},
    }
    stages["thermal"]["deps"]["sessions"] = "tag.sessions"
    (root / "tag.py").write_text(PLUGIN)
    (root / "pipeline.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    report = api.run(project=root, jobs=2, quiet=True)
    assert report.ok, report.failed
    return root


def _cli(*args: str) -> Any:
    return runner.invoke(app, list(args))


def _model_frame(project: Path, unit: str) -> pl.DataFrame:
    return pl.read_parquet(
        api.show(project=project, instance=f"thermal@{unit}", output="thermal").path
    )


def _offset(frame: pl.DataFrame, sensor: str, axis: str, t: float) -> float:
    """The autopilot offset of the stage's own model: minus the bias, in m/s^2 or rad/s."""
    (r,) = frame.filter(
        (pl.col("sensor") == sensor)
        & (pl.col("parameter") == f"b_{axis}")
        & (pl.col("direction") == "all")
    ).iter_rows(named=True)
    value = float(np.polynomial.polynomial.polyval(t - r["t_ref_c"], r["coef"]))
    return -value * (math.pi / 180.0 if sensor == "gyr" else 1.0)


def test_px4_ids_are_the_device_id_of_the_units_sessions(project: Path, tmp_path: Path) -> None:
    out = tmp_path / "dev-id.params"
    res = _cli("export-thermal", "dev-id", "--format", "px4", "-o", str(out), "-C", str(project))
    assert res.exit_code == 0, res.output
    params = qgc_load(out.read_text())
    assert params["TC_A0_ID"] == DEVICE_ID and params["TC_G0_ID"] == DEVICE_ID
    frame = _model_frame(project, "dev-id")
    for letter, sensor in (("A", "acc"), ("G", "gyr")):
        t_min, t_max = params[f"TC_{letter}0_TMIN"], params[f"TC_{letter}0_TMAX"]
        assert t_min == pytest.approx(5.0, abs=0.5) and t_max == pytest.approx(45.0, abs=0.5)
        for j, axis in enumerate("xyz"):
            for t in (t_min + 0.5, 20.0, t_max - 0.5):
                got = px4_offset(params, f"TC_{letter}0", j, t)
                assert got == pytest.approx(_offset(frame, sensor, axis, t), rel=1e-6, abs=1e-9)


def test_px4_without_a_device_id_is_refused_unless_zero_is_asked_for(project: Path) -> None:
    for unit, why in (("dev-none", "is not known"), ("dev-zero", "is 0")):
        res = _cli("export-thermal", unit, "--format", "px4", "-C", str(project))
        assert res.exit_code != 0 and res.stdout == ""
        (line,) = res.stderr.strip().splitlines()
        assert f"unit {unit!r}: the PX4 device_id of its sessions {why}" in line
        assert "--device-id N" in line and "--device-id 0" in line
    res = _cli(
        "export-thermal", "dev-none", "--format", "px4", "--device-id", "0", "-C", str(project)
    )
    assert res.exit_code == 0, res.output
    assert qgc_load(res.stdout)["TC_A0_ID"] == 0
    res = _cli(
        "export-thermal", "dev-zero", "--format", "px4", "--device-id", "0x26000b",
        "--instance", "2", "-C", str(project),
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    params = qgc_load(res.stdout)
    assert params["TC_A2_ID"] == 0x26000B and params["TC_G2_ID"] == 0x26000B


@pytest.mark.parametrize("bad", ["abc", "12.5", "-3", "0x1ffffffff", ""])
def test_a_device_id_that_is_not_a_uint32_is_one_line(project: Path, bad: str) -> None:
    res = _cli(
        "export-thermal", "dev-id", "--format", "px4", "--device-id", bad, "-C", str(project)
    )
    assert res.exit_code != 0 and res.stdout == ""
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith(f"error: --device-id {bad!r}: ")


def test_ardupilot_convention_and_calibration_temperature(project: Path, tmp_path: Path) -> None:
    frame = _model_frame(project, "dev-none")
    for tref in ("35", "midpoint"):
        res = _cli(
            "export-thermal", "dev-none", "--format", "ardupilot", "--ardupilot-tref", tref,
            "--cal-temp", "21.5", "--instance", "3", "-C", str(project),
        )  # fmt: skip
        assert res.exit_code == 0, res.output
        said = "current firmware: fixed reference" if tref == "35" else "older firmware: reference"
        assert res.stdout.splitlines()[1].startswith(f"# Targets {said}")
        params = mavproxy_load(res.stdout, tmp_path)
        assert params["INS_ACC3_CALTEMP"] == 21.5 and params["INS_GYR3_CALTEMP"] == 21.5
        for tag, sensor in (("ACC", "acc"), ("GYR", "gyr")):
            for axis in "xyz":
                for t in (6.0, 30.0, 44.0):
                    want = _offset(frame, sensor, axis, t) - _offset(frame, sensor, axis, 21.5)
                    got = ardupilot_correction(params, 3, tag, axis, t, firmware=tref)
                    assert got == pytest.approx(want, rel=1e-5, abs=1e-9)


def test_options_of_the_other_firmware_and_bad_outputs_are_refused(
    project: Path, tmp_path: Path
) -> None:
    cases = [
        (["dev-id", "--format", "ardupilot", "--device-id", "5"], "--device-id applies to"),
        (["dev-id", "--format", "px4", "--cal-temp", "20"], "apply to --format ardupilot"),
        (["dev-id", "--format", "ardupilot", "--ardupilot-tref", "mid"], "use 35 (current"),
        (["dev-id", "--format", "px4", "-o", str(tmp_path / "no" / "x.params")], "does not exist"),
        (["nope", "--format", "px4"], "'nope' has no temperature model"),
    ]
    for args, said in cases:
        res = _cli("export-thermal", *args, "-C", str(project))
        assert res.exit_code != 0, args
        (line,) = res.stderr.strip().splitlines()
        assert said in line, line
    assert not (tmp_path / "no").exists()


def _calibration_file(path: Path, project: Path | None) -> Path:
    acc = SensorCalibration("acc", "m/s^2", (0.0, 0.0, 0.0), (9.80665,) * 3, {"b_x": 0.1})
    gyr = SensorCalibration("gyr", "deg/s", (0.0, 0.0, 0.0), (1.0,) * 3, {"b_x": 0.2})
    model = None
    if project is not None:
        rows = _model_frame(project, "dev-id").filter(pl.col("direction") == "all")
        model = {"method": "triad_lm", "rows": rows.to_dicts()}
    cal = Calibration(
        unit="dev-id", session="s1", date="2026-01-02", method="triad_lm", sensor_model="none",
        acc=acc, gyr=gyr, temperature_model=model,
    )  # fmt: skip
    path.write_text(dumps_calibration(cal))
    return path


def test_a_calibration_file_without_a_temperature_model_is_refused_saying_why(
    tmp_path: Path,
) -> None:
    path = _calibration_file(tmp_path / "unit.cal.json", None)
    for fmt in ("px4", "ardupilot"):
        extra = ["--device-id", "7"] if fmt == "px4" else []
        res = _cli("export-thermal", str(path), "--format", fmt, *extra)
        assert res.exit_code != 0 and res.stdout == ""
        (line,) = res.stderr.strip().splitlines()
        assert f"{path}: the calibration of unit 'dev-id'" in line
        assert "has no temperature model" in line and "several temperatures" in line
    res = _cli("export-thermal", str(tmp_path / "missing.cal.json"), "--format", "px4")
    assert res.exit_code != 0 and "missing.cal.json" in res.stderr


def test_a_calibration_file_with_a_temperature_model_exports_it(
    project: Path, tmp_path: Path
) -> None:
    path = _calibration_file(tmp_path / "unit.cal.json", project)
    res = _cli("export-thermal", str(path), "--format", "px4")
    assert res.exit_code != 0 and "holds no PX4 device_id" in res.stderr
    res = _cli("export-thermal", str(path), "--format", "px4", "--device-id", str(DEVICE_ID))
    assert res.exit_code == 0, res.output
    from_file = qgc_load(res.stdout)
    res = _cli("export-thermal", "dev-id", "--format", "px4", "-C", str(project))
    assert res.exit_code == 0, res.output
    assert from_file == qgc_load(res.stdout)
    (model,) = models_from_frame(_model_frame(project, "dev-id")).values()
    assert model.unit == "dev-id"
