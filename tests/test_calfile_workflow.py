"""Calibration files from every calibration: ``calibrate -o``, the ``calibration.file`` stage,
``apply`` and ``export`` on them, on the real Ferraris session and a simulated project."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from strapcal.apply import apply_calibration
from strapcal.calfile import (
    Calibration,
    SensorCalibration,
    dumps_calibration,
    loads_calibration,
    read_calibration,
)
from strapcal.cli import app
from strapcal.errors import InputError
from strapcal.models import ACC_PARAMS, G0, acc_forward, gyr_forward
from strapcal.thermal import THERMAL

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "imucal_ferraris_session"
if not DATA.is_dir():
    DATA = Path("/work/shared/data/imucal_ferraris_session")
SESSION = DATA / "example_ferraris_session.csv"
real = pytest.mark.skipif(
    not SESSION.is_file(), reason=f"real Ferraris session not found at {SESSION}"
)
CALIBRATE = ["--protocol", "ferraris", "--sample-rate", "102.4"]
runner = CliRunner()


def _xyz(df: pl.DataFrame, s: str) -> np.ndarray:
    return df.select([f"{s}_{c}" for c in "xyz"]).to_numpy()


def _calibrate(tmp_path: Path, *extra: str) -> Path:
    out = tmp_path / "imu-a.cal.json"
    res = runner.invoke(
        app, ["calibrate", str(SESSION), *CALIBRATE, "--unit", "imu-a", "-o", str(out), *extra]
    )
    assert res.exit_code == 0, res.output
    return out


def _apply(tmp_path: Path, cal: Path, out: Path, *extra: str):  # type: ignore[no-untyped-def]
    return runner.invoke(
        app,
        ["apply", str(cal), str(SESSION), "-o", str(out), "--acc-unit", "m/s^2",
         "--gyr-unit", "deg/s", *extra],
    )  # fmt: skip


@real
def test_real_session_file_then_apply_equals_the_fit_applied_directly(tmp_path: Path) -> None:
    from strapcal.calibration.file import calibrate_file

    cal_path = _calibrate(tmp_path)
    doc = json.loads(cal_path.read_text())
    assert doc["format"] == "strapcal-calibration" and doc["method"] == "ferraris"
    assert doc["unit"] == "imu-a" and doc["site"]["gravity"] == G0
    assert doc["input_hashes"]["example_ferraris_session.csv"] == (
        __import__("hashlib").sha256(SESSION.read_bytes()).hexdigest()
    )
    assert doc["acc"]["raw_unit"] == "m/s^2" and doc["gyr"]["unit"] == "deg/s"
    assert doc["acc"]["parameters"]["b_x"]["se"] > 0
    res = _apply(tmp_path, cal_path, tmp_path / "out.parquet", "--unit", "imu-a")
    assert res.exit_code == 0, res.output
    via_file = pl.read_parquet(tmp_path / "out.parquet")

    # the same fit, applied without a file: conversion then Eq. (14)/(15)
    fc = calibrate_file(SESSION, protocol="ferraris", sample_rate_hz=102.4).calibration
    raw = pl.read_csv(SESSION)
    acc, gyr = fc.results[("acc", "ferraris")], fc.results[("gyr", "ferraris")]
    f_p = acc_forward(acc.vector, acc.conversion.to_physical(_xyz(raw, "acc")))
    w_p = gyr_forward(gyr.vector, gyr.conversion.to_physical(_xyz(raw, "gyr")))
    np.testing.assert_allclose(_xyz(via_file, "acc"), f_p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(_xyz(via_file, "gyr"), w_p, rtol=0, atol=1e-12)
    # and the calibration does something: the six poses read gravity, which raw data do not
    sections = json.loads((DATA / "example_ferraris_session_list.json").read_text())
    err_cal, err_raw = [], []
    for pose in ("x_p", "x_a", "y_p", "y_a", "z_p", "z_a"):
        a, b = sections[pose]["start"], sections[pose]["end"]
        err_cal.append(np.linalg.norm(_xyz(via_file, "acc")[a:b].mean(axis=0)) - G0)
        err_raw.append(np.linalg.norm(_xyz(raw, "acc")[a:b].mean(axis=0)) - G0)
    assert max(map(abs, err_cal)) < 0.02 and max(map(abs, err_raw)) > 0.5


@real
def test_real_session_imucal_reloads_our_export(tmp_path: Path) -> None:
    imucal = pytest.importorskip("imucal")
    cal_path = _calibrate(tmp_path)
    out = tmp_path / "imucal.json"
    res = runner.invoke(app, ["export", str(cal_path), "--format", "imucal", "-o", str(out)])
    assert res.exit_code == 0, res.output
    info = imucal.FerrarisCalibrationInfo.from_json_file(out)
    raw = pl.read_csv(SESSION)
    acc, gyr = info.calibrate(
        _xyz(raw, "acc"), _xyz(raw, "gyr"), acc_unit="m/s^2", gyr_unit="deg/s"
    )
    ours = apply_calibration(
        read_calibration(cal_path), raw, acc_raw_unit="m/s^2", gyr_raw_unit="deg/s"
    )
    np.testing.assert_allclose(acc, _xyz(ours, "acc"), rtol=0, atol=1e-9)
    np.testing.assert_allclose(gyr, _xyz(ours, "gyr"), rtol=0, atol=1e-9)


@real
def test_real_session_bad_inputs_write_nothing(tmp_path: Path) -> None:
    res = runner.invoke(
        app, ["calibrate", str(SESSION), *CALIBRATE, "-o", str(tmp_path / "no" / "c.json")]
    )
    assert res.exit_code != 0 and "folder" in res.output and "does not exist" in res.output
    assert len(res.output.strip().splitlines()) == 1 and not (tmp_path / "no").exists()

    cal_path = _calibrate(tmp_path)
    out = tmp_path / "out.parquet"
    cases = [
        (("--unit", "imu-b"), "calibration is for unit 'imu-a', the samples are of unit 'imu-b'"),
        ((), "the unit that recorded it is unknown; pass --unit"),
    ]
    for extra, message in cases:
        res = _apply(tmp_path, cal_path, out, *extra)
        assert res.exit_code != 0 and message in res.output, (extra, res.output)
        assert len(res.output.strip().splitlines()) == 1 and not out.exists()
    other_model = tmp_path / "mpu.cal.json"
    other_model.write_text(
        cal_path.read_text().replace('"sensor_model": ""', '"sensor_model": "mpu6050"')
    )
    cases = [(("--unit", "imu-a", "--sensor-model", "si"), "is for sensor model 'mpu6050'")]
    for extra, message in cases:
        res = _apply(tmp_path, other_model, out, *extra)
        assert res.exit_code != 0 and message in res.output, (extra, res.output)
        assert len(res.output.strip().splitlines()) == 1 and not out.exists()
    res = runner.invoke(app, ["apply", str(cal_path), str(SESSION), "-o", str(out), "--unit", "imu-a",
                              "--acc-unit", "g", "--gyr-unit", "deg/s"])  # fmt: skip
    assert res.exit_code != 0 and "raw unit 'g' does not match" in res.output and not out.exists()
    res = _apply(tmp_path, cal_path, tmp_path / "missing" / "o.parquet", "--unit", "imu-a")
    assert res.exit_code != 0 and "does not exist" in res.output

    doc = json.loads(cal_path.read_text())
    doc["format_version"] = 7
    future = tmp_path / "future.cal.json"
    future.write_text(json.dumps(doc))
    res = _apply(tmp_path, future, out, "--unit", "imu-a")
    assert res.exit_code != 0 and "format_version 7 is not supported" in res.output
    res = runner.invoke(
        app, ["export", str(future), "--format", "yaml", "-o", str(tmp_path / "x.yaml")]
    )
    assert res.exit_code != 0 and "format_version 7" in res.output
    assert not out.exists() and not (tmp_path / "x.yaml").exists()


@real
def test_real_session_kalibr_needs_measured_noise(tmp_path: Path) -> None:
    cal_path = _calibrate(tmp_path)
    out = tmp_path / "imu.yaml"
    args = ["export", str(cal_path), "--format", "kalibr", "--rate", "102.4", "-o", str(out)]
    res = runner.invoke(app, args)
    assert res.exit_code != 0 and "no measured noise model" in res.output and not out.exists()
    res = runner.invoke(app, [*args, "--assume-noise"])
    assert res.exit_code == 0, res.output
    text = out.read_text()
    import yaml

    doc = yaml.safe_load(text)
    assert doc["update_rate"] == pytest.approx(102.4)
    assert text.count("# assumed, not measured") == 4 and "# measured" not in text


@real
def test_yaml_output_and_export_round_trip(tmp_path: Path) -> None:
    out = tmp_path / "imu-a.cal.yaml"
    res = runner.invoke(
        app, ["calibrate", str(SESSION), *CALIBRATE, "--unit", "imu-a", "-o", str(out)]
    )
    assert res.exit_code == 0, res.output
    back = read_calibration(out)
    exported = tmp_path / "again.json"
    res = runner.invoke(app, ["export", str(out), "--format", "strapcal", "-o", str(exported)])
    assert res.exit_code == 0, res.output
    assert loads_calibration(exported.read_text()) == back


# ------------------------------------------------------------------ temperature model


def _thermal_cal(slope: float) -> Calibration:
    acc = SensorCalibration(
        sensor="acc", raw_unit="m/s^2", offset=(0.0, 0.0, 0.0), scale=(G0, G0, G0),
        values=dict.fromkeys(ACC_PARAMS, 0.0),
    )  # fmt: skip
    row = {
        "unit": "u1", "sensor": "acc", "method": "triad_lm", "parameter": "b_x",
        "direction": "all", "order": 1, "t_ref_c": 25.0, "t_min_c": 10.0, "t_max_c": 40.0,
        "n_points": 4, "coef": [0.1, slope], "coef_se": [1e-3, 1e-4],
        "coef_cov": [1e-6, 0.0, 0.0, 1e-8], "residual_rms": 0.0, "raw_rms": 0.0,
        "hysteresis": None, "uom": "m/s^2",
    }  # fmt: skip
    assert set(row) == set(THERMAL)
    return Calibration(
        unit="u1", session="s1", date="", method="triad_lm", sensor_model="si", acc=acc,
        gyr=None, temperature_model={"method": "triad_lm", "rows": [row]},
    )  # fmt: skip


def test_temperature_model_takes_each_samples_temperature() -> None:
    cal = loads_calibration(dumps_calibration(_thermal_cal(0.02)))  # through the file format
    samples = pl.DataFrame(
        {
            "acc_x": [1.0, 1.0, 1.0],
            "acc_y": [0.0] * 3,
            "acc_z": [9.8] * 3,
            "temp_c": [25.0, 35.0, 15.0],
        }
    )
    out = apply_calibration(cal, samples, acc_raw_unit="m/s^2", gyr_raw_unit="deg/s")
    # b_x(T) = 0.1 + 0.02 (T - 25): 0.1, 0.3, -0.1 added to acc_x
    np.testing.assert_allclose(out["acc_x"].to_numpy(), [1.1, 1.3, 0.9], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out["acc_z"].to_numpy(), [9.8] * 3, rtol=0, atol=1e-12)
    # within the margin (1.5 C = 5 % of 30 C) a sample is taken at its own temperature
    edge = samples.with_columns(pl.Series("temp_c", [41.4, 8.6, 25.0]))
    out = apply_calibration(cal, edge, acc_raw_unit="m/s^2", gyr_raw_unit="deg/s")
    np.testing.assert_allclose(out["acc_x"].to_numpy(), [1.428, 0.772, 1.1], rtol=0, atol=1e-12)
    with pytest.raises(InputError, match=r"fitted on 10\.\.40 C; the samples reach 15\.\.41\.6 C"):
        apply_calibration(
            cal, samples.with_columns(pl.Series("temp_c", [25.0, 41.6, 15.0])),
            acc_raw_unit="m/s^2", gyr_raw_unit="deg/s",
        )  # fmt: skip
    with pytest.raises(InputError, match="every sample needs a temp_c"):
        apply_calibration(cal, samples.drop("temp_c"), acc_raw_unit="m/s^2", gyr_raw_unit="deg/s")


def test_samples_unit_column_of_another_unit_is_refused() -> None:
    cal = _thermal_cal(0.0)
    samples = pl.DataFrame({"unit": ["u2"], "acc_x": [0.0], "acc_y": [0.0], "acc_z": [9.8],
                            "temp_c": [25.0]})  # fmt: skip
    with pytest.raises(
        InputError, match="calibration is for unit 'u1', the samples are of unit 'u2'"
    ):
        apply_calibration(cal, samples, acc_raw_unit="m/s^2", gyr_raw_unit="deg/s")


# ------------------------------------------------------------------ the pipeline's file


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from strapcal import api

    root = tmp_path_factory.mktemp("demo") / "demo"
    res = runner.invoke(app, ["init", "--example", str(root)])
    assert res.exit_code == 0, res.output
    res = api.run(project=root, executor="inline", quiet=True)
    assert not res.failed, res.failed
    return root


def test_pipeline_writes_the_certified_methods_file(demo: Path) -> None:
    from strapcal import api

    path = demo / "reports" / "sim-0001.cal.json"
    cal = read_calibration(path)
    assert cal.method == "triad_lm" and cal.unit == "sim-0001" and cal.gyr is not None
    assert cal.acc.session == "eighteen_position" and cal.gyr.session == "eighteen_rate"
    assert cal.date and len(cal.input_hashes["eighteen_position"]) == 64
    assert cal.acc.conversion_source.startswith("fit.axis")
    # against the simulator's known coefficients, in the fit's basis (sim.truth_for_fit)
    truth = pl.read_parquet(api.show(project=demo, instance="truth@sim-0001", output="truth").path)
    for sensor, part in (("acc", cal.acc), ("gyr", cal.gyr)):
        t = truth.filter((pl.col("sensor") == sensor) & (pl.col("session") == part.session))
        assert t.height
        for r in t.iter_rows(named=True):
            v, se = part.values.get(r["parameter"]), part.se.get(r["parameter"])
            if v is None or r["value"] is None or not se:
                continue
            assert abs(v - r["value"]) < 5 * se + 1e-9, (sensor, r["parameter"], v, r["value"], se)


def test_export_unit_reads_the_pipelines_file(demo: Path, tmp_path: Path) -> None:
    out = tmp_path / "sim.yaml"
    res = runner.invoke(
        app, ["export", "sim-0001", "-C", str(demo), "--format", "yaml", "-o", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert read_calibration(out) == read_calibration(demo / "reports" / "sim-0001.cal.json")
    res = runner.invoke(
        app, ["export", "sim-9", "-C", str(demo), "--format", "yaml", "-o", str(out)]
    )
    assert res.exit_code != 0 and "neither a calibration file nor a unit" in res.output


def test_pipeline_file_calibrates_the_units_own_recording(demo: Path, tmp_path: Path) -> None:
    from strapcal import api

    samples = pl.read_parquet(
        api.show(project=demo, instance="simulate@sim-0001", output="samples").path
    )
    sessions = pl.read_parquet(
        api.show(project=demo, instance="simulate@sim-0001", output="sessions").path
    )
    row = sessions.filter(pl.col("session") == "eighteen_position").row(0, named=True)
    cal = read_calibration(demo / "reports" / "sim-0001.cal.json")
    seg = pl.read_parquet(
        api.show(project=demo, instance="segment@sim-0001", output="segments").path
    )
    static = seg.filter((pl.col("session") == "eighteen_position") & (pl.col("kind") == "static"))
    part = samples.filter(pl.col("session") == "eighteen_position").sort("t")
    out = apply_calibration(cal, part, acc_raw_unit=row["acc_raw_unit"], gyr_raw_unit=row["gyr_raw_unit"],
                            sensor_model=row["sensor_model"])  # fmt: skip
    acc = _xyz(out, "acc")
    norms = [
        np.linalg.norm(acc[a:b].mean(axis=0))
        for a, b in static.select(["i_start", "i_end"]).iter_rows()
    ]
    assert np.sqrt(np.mean((np.array(norms) - G0) ** 2)) < 0.01
    other = part.with_columns(pl.lit("sim-0002").alias("unit"))
    with pytest.raises(InputError, match="for unit 'sim-0001', the samples are of unit 'sim-0002'"):
        apply_calibration(
            cal, other, acc_raw_unit=row["acc_raw_unit"], gyr_raw_unit=row["gyr_raw_unit"]
        )


def test_stage_without_the_certified_method_fails_with_one_line(demo: Path, tmp_path: Path) -> None:
    from strapcal import api

    root = tmp_path / "p"
    shutil.copytree(demo, root)
    text = (root / "pipeline.yaml").read_text()
    text = text.replace(
        "    uses: calibration.file\n",
        "    uses: calibration.file\n    params: {method: ferraris}\n",
    )
    (root / "pipeline.yaml").write_text(text)
    res = api.run(project=root, keep_going=True, executor="inline", quiet=True)
    error = res.failed["calibration@sim-0001"]
    assert "no accelerometer coefficients of the certified method 'ferraris'" in error
    assert "(it has: " in error and "triad_lm" in error and "\n" not in error.strip()


def test_pipeline_file_carries_the_thermal_model_and_apply_uses_it(tmp_path: Path) -> None:
    """A unit calibrated at 5, 25, 45 and 8 C: its file (base: the latest session, 8 C) with the
    temperature model calibrates the 25 C recording to gravity; without the model it does not."""
    from dataclasses import replace

    import yaml

    from strapcal import api

    doc = yaml.safe_load(
        (Path(__file__).resolve().parents[1] / "benchmarks" / "fleet" / "pipeline.yaml").read_text()
    )
    doc["units"] = ["t-1"]
    doc["params"]["sample_rate_hz"] = 25.0
    doc["stages"]["simulate"]["params"]["temperatures_c"] = [5.0, 25.0, 45.0, 8.0]
    doc["stages"]["calibration"] = {
        "uses": "calibration.file", "foreach": "units",
        "deps": {"sessions": "simulate.sessions", "acc_coefficients": "acc_triad.coefficients",
                 "gyr_coefficients": "gyr_triad.coefficients", "thermal": "thermal.thermal"},
        "outs": {"calibration": "reports/{unit}.cal.json"},
    }  # fmt: skip
    (tmp_path / "pipeline.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    res = api.run(project=tmp_path, executor="inline", quiet=True)
    assert not res.failed, res.failed
    cal = read_calibration(tmp_path / "reports" / "t-1.cal.json")
    assert cal.temperature_model is not None and cal.acc.session.endswith("T8")

    def table(stage: str, output: str) -> pl.DataFrame:
        return pl.read_parquet(
            api.show(project=tmp_path, instance=f"{stage}@t-1", output=output).path
        )

    s = next(
        x for x in table("simulate", "sessions")["session"] if x.startswith("eighteen_position-T25")
    )
    row = table("simulate", "sessions").filter(pl.col("session") == s).row(0, named=True)
    part = table("simulate", "samples").filter(pl.col("session") == s).sort("t")
    seg = table("segment", "segments").filter(
        (pl.col("session") == s) & (pl.col("kind") == "static") & pl.col("rejected").is_null()
    )
    rms = []
    for c in (cal, replace(cal, temperature_model=None)):
        out = apply_calibration(
            c, part, acc_raw_unit=row["acc_raw_unit"], gyr_raw_unit=row["gyr_raw_unit"]
        )
        acc = _xyz(out, "acc")
        n = [
            np.linalg.norm(acc[a:b].mean(axis=0))
            for a, b in seg.select(["i_start", "i_end"]).iter_rows()
        ]
        rms.append(float(np.sqrt(np.mean((np.array(n) - G0) ** 2))))
    assert rms[0] < 0.005 and rms[1] > 5 * rms[0], rms


def test_apply_checks_the_recordings_session_yaml_and_force_unit_overrides(
    demo: Path, tmp_path: Path
) -> None:
    """A recording of another unit (its session.yaml says so) is refused, naming both units,
    and nothing is written; --force-unit applies it on purpose and says so."""
    ds = tmp_path / "ds"
    res = runner.invoke(app, ["simulate", "-p", "eighteen_position", "--units", "2", str(ds)])
    assert res.exit_code == 0, res.output
    raw = ds / "sim-0002" / "eighteen_position" / "samples.parquet"
    cal = demo / "reports" / "sim-0001.cal.json"
    out = tmp_path / "out.parquet"
    res = runner.invoke(app, ["apply", str(cal), str(raw), "-o", str(out)])
    assert res.exit_code != 0
    assert "is for unit 'sim-0001'" in res.output and "'sim-0002'" in res.output, res.output
    assert not out.exists()
    res = runner.invoke(app, ["apply", str(cal), str(raw), "-o", str(out), "--force-unit"])
    assert res.exit_code == 0, res.output
    assert "--force-unit" in res.output and out.exists()
    got = pl.read_parquet(out)
    assert got.height == pl.read_parquet(raw).height
    rest = got.head(50).select(["acc_x", "acc_y", "acc_z"]).to_numpy()  # the lead-in rest
    # a sibling of this preset differs by a few %: applied, but not its own calibration
    assert 0.01 < abs(float(np.linalg.norm(rest, axis=1).mean()) - 9.80665) < 1.0
    # the sensor model must still match: --force-unit overrides the unit only
    res = runner.invoke(app, ["apply", str(cal), str(raw), "-o", str(tmp_path / "o2.parquet"),
                              "--force-unit", "--sensor-model", "mpu6050"])  # fmt: skip
    assert res.exit_code != 0 and "sensor model" in res.output
