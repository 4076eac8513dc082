"""``strapcal noise``, the ``allan_static`` protocol and the ``noise.allan`` stage, through the
command line on simulated sessions (checked against the simulator's truth) and real recordings."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import polars as pl
import pytest
import yaml
from typer.testing import CliRunner

from strapcal import protocols
from strapcal.cli import app
from strapcal.models import G0
from strapcal.noise.model import load_noise_model

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
FERRARIS = DATA / "imucal_ferraris_session" / "example_ferraris_session.csv"
PX4 = DATA / "px4_ulog"
RAD = math.pi / 180.0


def _cli(*args: object) -> Any:
    return CliRunner().invoke(app, [str(a) for a in args])


def _one_line_error(res: Any) -> str:
    assert res.exit_code != 0, res.stdout
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    return str(lines[0])


def _rows(doc: dict[str, Any], sensor: str, term: str) -> dict[str, dict[str, Any]]:
    return {r["axis"]: r for r in doc["terms"] if r["sensor"] == sensor and r["term"] == term}


def _true_factor(truth: dict[str, Any], sensor: str) -> list[float]:
    """Raw-to-nominal gain of each axis: the sensor's true scale over the model's nominal one
    (SI model: g0 per g, 1 per deg/s), times deg -> rad for the gyro."""
    if sensor == "acc":
        return [s / G0 for s in truth["acc_sf"]]
    return [s * RAD for s in truth["gyr_sf"]]


@pytest.fixture(scope="module")
def allan_session(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """``strapcal simulate -p allan_static --sample-rate 20``: 2 h of a tactical (SI) unit."""
    out = tmp_path_factory.mktemp("allan")
    res = _cli("simulate", out, "-p", "allan_static", "--sample-rate", 20, "--preset", "tactical",
               "--seed", 4, "--json")  # fmt: skip
    assert res.exit_code == 0, res.stderr
    assert json.loads(res.stdout)["samples"] == 7200 * 20
    session = out / "sim-0001" / "allan_static"
    return session / "samples.parquet", json.loads((session / "truth.json").read_text())["unit"]


def test_allan_static_protocol_is_shipped_and_long() -> None:
    res = _cli("protocols", "show", "allan_static")
    assert res.exit_code == 0, res.stderr
    doc = yaml.safe_load(res.stdout)
    (step,) = doc["steps"]
    assert step["kind"] == "static" and step["duration_s"] == 7200
    assert "untouched" in step["prompt"] and "vibration-free" in step["prompt"]
    assert "constant temperature" in step["prompt"]


def test_simulated_allan_static_gives_the_white_noise_within_its_se(
    allan_session: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    samples, truth = allan_session
    out = tmp_path / "noise.yaml"
    res = _cli("noise", samples, "--json", "-o", out)
    assert res.exit_code == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["rest"]["source"] == "whole recording" and doc["rest"]["n"] == 144_000
    model = load_noise_model(out)
    for sensor in ("acc", "gyr"):
        # the simulator's density is one-sided (sigma(tau) = N / sqrt(2 tau)), Kalibr's two-sided
        true_n = truth[f"{sensor}_noise_density"] / math.sqrt(2.0)
        rows = _rows(doc, sensor, "noise_density")
        for k, axis in enumerate("xyz"):
            expected = true_n * _true_factor(truth, sensor)[k]
            got, se = rows[axis]["value"], rows[axis]["se"]
            assert 0 < se < 0.01 * got
            assert abs(got - expected) < 4 * se, (sensor, axis, got, expected, se)
        # no drift in the simulator: B and K unresolved, each with a note saying why
        for term in ("bias_instability", "random_walk"):
            for axis in "xyz":
                row = _rows(doc, sensor, term)[axis]
                assert row["value"] is None and "record" in row["note"], row
        noise = model.sensor(sensor)  # type: ignore[arg-type]
        assert noise.noise_density == pytest.approx(rows["triad"]["value"], rel=1e-5)
        # the curves are in the model's units: on the white line sigma(tau) sqrt(tau) = N
        curve = doc["curves"][f"{sensor}_x"]
        i = curve["taus"].index(min(curve["taus"], key=lambda t: abs(t - 1.0)))
        assert curve["adev"][i] * math.sqrt(curve["taus"][i]) == pytest.approx(
            rows["x"]["value"], rel=0.05
        )
        assert curve["lo"][i] < curve["adev"][i] < curve["hi"][i]
        assert noise.random_walk is None and noise.source("random_walk") == "not given"


def test_drift_of_a_simulated_unit_reaches_kalibr_in_its_units(tmp_path: Path) -> None:
    """A random walk in the simulator (m/s^2/sqrt(s), deg/s/sqrt(s)) comes out of ``strapcal
    noise`` in Kalibr's units (m/s^3/sqrt(Hz), rad/s^2/sqrt(Hz)) and into imu.yaml."""
    from strapcal.sim import draw_unit, get_preset, simulate_session
    from strapcal.sim.io import write_session

    k_acc, k_gyr = 3e-5, 1e-4
    unit = replace(draw_unit(get_preset("tactical"), unit="walk-1", seed=8),
                   acc_random_walk=k_acc, gyr_random_walk=k_gyr)  # fmt: skip
    proto = protocols.get("allan_static")
    proto = replace(proto, steps=(replace(proto.steps[0], duration_s=1800.0),))
    sim = simulate_session(unit, proto, session="allan_static", seed=8, sample_rate_hz=20.0)
    session = write_session(tmp_path / "datasets", sim)
    truth = json.loads((session / "truth.json").read_text())["unit"]
    noise_file = tmp_path / "noise.yaml"
    res = _cli("noise", session / "samples.parquet", "--json", "-o", noise_file)
    assert res.exit_code == 0, res.stderr
    doc = json.loads(res.stdout)
    for sensor, k_true in (("acc", k_acc), ("gyr", k_gyr)):
        rows = _rows(doc, sensor, "random_walk")
        for i, axis in enumerate("xyz"):
            expected = k_true * _true_factor(truth, sensor)[i]
            got, se = rows[axis]["value"], rows[axis]["se"]
            assert got is not None and se is not None, rows[axis]
            assert abs(got - expected) < 4 * se, (sensor, axis, got, expected, se)
        assert _rows(doc, sensor, "bias_instability_tau_s")["x"]["value"] is not None
    # strapcal calibrate -o gives the calibration file; export takes the noise from the model
    cal = tmp_path / "unit.cal.json"
    ok = _cli("export", _calibration(tmp_path, cal), "--format", "kalibr", "--rate", 20, "-o",
              tmp_path / "imu.yaml", "--noise", noise_file)  # fmt: skip
    assert ok.exit_code == 0, ok.stderr
    imu = yaml.safe_load((tmp_path / "imu.yaml").read_text())
    model = load_noise_model(noise_file)
    assert imu["gyroscope_random_walk"] == pytest.approx(model.gyr.random_walk, rel=1e-6)
    assert imu["accelerometer_random_walk"] == pytest.approx(model.acc.random_walk, rel=1e-6)
    assert imu["gyroscope_noise_density"] == pytest.approx(model.gyr.noise_density, rel=1e-6)
    gyr_true = k_gyr * RAD
    assert imu["gyroscope_random_walk"] == pytest.approx(gyr_true, rel=0.2)  # rad, not deg
    assert "ASSUMED" not in (tmp_path / "imu.yaml").read_text()


def _calibration(tmp_path: Path, cal: Path) -> Path:
    """A calibration file of a simulated Ferraris session (what export reads)."""
    out = tmp_path / "fer"
    res = _cli("simulate", out, "-p", "ferraris", "--preset", "tactical", "--seed", 2)
    assert res.exit_code == 0, res.stderr
    res = _cli("calibrate", out / "sim-0001" / "ferraris" / "samples.parquet", "--protocol",
               "ferraris", "--sensor-model", "si", "-o", cal)  # fmt: skip
    assert res.exit_code == 0, res.stderr
    return cal


def test_a_calibration_session_needs_longest_rest_and_matches_the_stage(tmp_path: Path) -> None:
    """A Ferraris session moves: the whole record is refused with the way out; its longest rest
    (the first pose) gives the same terms through the command and the ``noise.allan`` stage."""
    out = tmp_path / "sim"
    res = _cli("simulate", out, "-p", "ferraris", "--preset", "consumer_mems", "--seed", 3)
    assert res.exit_code == 0, res.stderr
    samples = out / "sim-0001" / "ferraris" / "samples.parquet"
    err = _one_line_error(_cli("noise", samples, "--sensor-model", "mpu6050"))
    assert "not one static record" in err and "--longest-rest" in err
    res = _cli("noise", samples, "--sensor-model", "mpu6050", "--longest-rest", "--protocol",
               "ferraris", "--json")  # fmt: skip
    assert res.exit_code == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["rest"]["source"].startswith("longest rest (")
    stage_rows = _stage_rows(out / "sim-0001" / "ferraris")
    assert set(stage_rows["source"]) == {
        f"{doc['rest']['source']} of the ferraris session (no allan_static session)"
    }
    for r in doc["terms"]:
        mine = stage_rows.filter(
            (pl.col("sensor") == r["sensor"]) & (pl.col("axis") == r["axis"])
            & (pl.col("term") == r["term"])
        )  # fmt: skip
        if r["value"] is None:  # same data, same function: the same terms (to rounding)
            assert mine["value"][0] is None and mine["note"][0] == r["note"]
        else:
            assert mine["value"][0] == pytest.approx(r["value"], rel=1e-9)
    n = _rows(doc, "acc", "noise_density")["triad"]
    assert n["value"] is not None  # a few seconds of rest resolve the white noise
    walk = _rows(doc, "gyr", "random_walk")["x"]
    assert walk["value"] is None and "needs at least about" in walk["note"]


def _stage_rows(session: Path) -> pl.DataFrame:
    """The ``noise.allan`` stage on one datasets session (ingested as the pipeline does)."""
    from strapcal.ingest.session import load_session
    from strapcal.pipeline.registry import StageContext
    from strapcal.schemas import SESSIONS
    from strapcal.segment.detect import SegmentParams, detect_segments
    from strapcal.sensors import session_sensor_model
    from strapcal.stages.noise import NoiseParams, allan

    files = {p.name: p.read_bytes() for p in session.iterdir()}
    samples, row = load_session(files, unit=session.parent.name, session=session.name)
    sessions = pl.DataFrame([row], schema=SESSIONS)
    proto = protocols.parse(row["protocol_yaml"], source="protocol")
    seg = detect_segments(
        samples.sort("t"),
        protocol=proto,
        sample_rate_hz=row["sample_rate_hz"],
        sensor_model=session_sensor_model(row),
        acc_raw_unit=row["acc_raw_unit"],
        gyr_raw_unit=row["gyr_raw_unit"],
        params=SegmentParams.for_protocol(proto),
    ).segments
    ctx = StageContext(
        unit=row["unit"],
        inputs={"samples": samples, "segments": seg, "sessions": sessions},
        units=(row["unit"],),
    )
    return allan(ctx, NoiseParams())["noise"]


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (("--raw-units", "acc=counts,gyr=counts"), "needs the counts' scale; give --sensor-model"),
        (("--sensor-model", "mpu6050x"), "did you mean mpu6050"),
        (("--sample-rate", "-5"), "--sample-rate must be a positive number"),
        (("-o", "{tmp}/missing/noise.yaml"), "missing"),
        (("--protocol", "allan_statc"), "allan_static"),
    ],
)
def test_bad_options_are_one_line_errors(
    tmp_path: Path, args: tuple[str, ...], expected: str
) -> None:
    csv = tmp_path / "rest.csv"
    _static_csv(csv, n=2000)
    res = _cli("noise", csv, *(a.format(tmp=tmp_path) for a in args))
    assert expected in _one_line_error(res)
    assert not (tmp_path / "missing").exists()


def _static_csv(path: Path, *, n: int, rate: float = 100.0) -> None:
    import numpy as np

    rng = np.random.default_rng(np.random.SeedSequence(n))
    t = np.arange(n) / rate
    acc = rng.normal(scale=0.01, size=(n, 3)) + [0.0, 0.0, G0]
    gyr = rng.normal(scale=0.05, size=(n, 3))
    pl.DataFrame({"t": t, **{f"acc_{a}": acc[:, i] for i, a in enumerate("xyz")},
                  **{f"gyr_{a}": gyr[:, i] for i, a in enumerate("xyz")}}).write_csv(path)  # fmt: skip


def test_raw_counts_without_a_model_and_a_too_short_record(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    assert _cli("simulate", out, "-p", "allan_static", "--sample-rate", 1, "--preset",
                "consumer_mems").exit_code == 0  # fmt: skip
    counts = out / "sim-0001" / "allan_static" / "samples.parquet"
    err = _one_line_error(_cli("noise", counts))
    assert "look like raw counts" in err and "--sensor-model" in err, err
    short = tmp_path / "short.csv"
    _static_csv(short, n=12, rate=10.0)
    err = _one_line_error(_cli("noise", short))
    assert "short.csv: 12 static samples" in err and "at least 16" in err, err


def test_help_has_examples_and_conventional_metavars() -> None:
    res = _cli("noise", "--help")
    assert res.exit_code == 0
    text = " ".join(res.stdout.split())
    assert "$ strapcal noise rest.parquet --sensor-model mpu6050 -o noise.yaml" in res.stdout
    for meta in ("FILE", "HZ", "MODEL", "PROTOCOL"):
        assert meta in text
    assert "--longest-rest" in text


# --------------------------------------------------------------------------------- real data


@pytest.mark.skipif(not FERRARIS.is_file(), reason=f"real Ferraris session not at {FERRARIS}")
def test_real_ferraris_session_rest() -> None:
    err = _one_line_error(_cli("noise", FERRARIS, "--sample-rate", 102.4))
    assert "not one static record" in err and "longest rest is 9.463 s from t = 3.887 s" in err
    res = _cli("noise", FERRARIS, "--sample-rate", 102.4, "--longest-rest", "--protocol",
               "ferraris", "--json")  # fmt: skip
    assert res.exit_code == 0, res.stderr
    doc = json.loads(res.stdout)
    rest = doc["rest"]
    assert rest["n"] == 970 and rest["t_start"] == pytest.approx(3.887, abs=0.01)
    for sensor, lo, hi in (("acc", 3e-4, 1e-2), ("gyr", 1e-5, 1e-3)):
        for axis in "xyz":
            row = _rows(doc, sensor, "noise_density")[axis]
            assert lo < row["value"] < hi and row["se"] < row["value"], row
    # ten seconds cannot show a random walk; the note says how long a record would
    assert all("needs at least" in r["note"] for r in _rows(doc, "gyr", "random_walk").values()
               if r["axis"] != "triad")  # fmt: skip


@pytest.mark.skipif(not PX4.is_dir(), reason=f"real PX4 logs not at {PX4}")
def test_real_px4_logs() -> None:
    small = _cli("noise", PX4 / "sample_log_small.ulg", "--json")
    assert small.exit_code == 0, small.stderr
    assert json.loads(small.stdout)["rest"]["source"] == "whole recording"
    err = _one_line_error(_cli("noise", PX4 / "sample.ulg"))
    assert "not one static record" in err
    res = _cli("noise", PX4 / "sample.ulg", "--longest-rest", "--json")
    assert res.exit_code == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["rest"]["t_end"] - doc["rest"]["t_start"] > 60
    gyr = _rows(doc, "gyr", "noise_density")
    assert all(1e-5 < gyr[a]["value"] < 1e-3 for a in "xyz"), gyr


def test_a_datasheet_density_the_recording_contradicts_is_a_warning(tmp_path: Path) -> None:
    # 100 Hz, per-sample sd 0.01 m/s^2 and 0.05 deg/s: N = 1e-3 m/s^2/sqrt(Hz) and
    # 0.005 deg/s/sqrt(Hz) = 8.7e-5 rad/s/sqrt(Hz); the datasheet's accelerometer is 10x off
    csv = tmp_path / "rest.csv"
    _static_csv(csv, n=6000)
    model = tmp_path / "bench.yaml"
    model.write_text(
        "name: bench-si\n"
        "acc: {raw_unit: m/s^2, offset: 0, scale: 1, scale_per: m/s^2, range_g: 16}\n"
        "gyr: {raw_unit: deg/s, offset: 0, scale: 1, range_dps: 2000}\n"
        "temp_range_c: [-40, 85]\n"
        "noise: {acc: {noise_density: 0.01}, gyr: {noise_density: 8.7e-5}}\n"
    )
    res = _cli("noise", csv, "--sensor-model", model, "--json")
    assert res.exit_code == 0, res.stderr
    warnings = [ln for ln in res.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1, res.stderr
    (line,) = warnings
    measured = _rows(json.loads(res.stdout), "acc", "noise_density")["triad"]["value"]
    assert measured == pytest.approx(1e-3, rel=0.1)
    assert "accelerometer" in line and f"{measured:.3g}" in line and "0.01" in line


def test_noise_stage_in_a_pipeline_uses_the_allan_static_session(tmp_path: Path) -> None:
    """A project whose unit has an allan_static session and a Ferraris one: the stage measures
    the whole allan_static session, not the Ferraris rest."""
    import strapcal.api as api

    datasets = tmp_path / "datasets"
    for proto, rate in (("allan_static", 2), ("ferraris", 100)):
        res = _cli("simulate", datasets, "-p", proto, "--sample-rate", rate, "--preset",
                   "tactical", "--seed", 6)  # fmt: skip
        assert res.exit_code == 0, res.stderr
    (tmp_path / "pipeline.yaml").write_text(
        """schema: 1
project: noise
units: [sim-0001]
stages:
  ingest:
    uses: ingest.datasets
    foreach: units
  segment:
    uses: segment.detect
    foreach: units
    deps: {samples: ingest.samples, sessions: ingest.sessions}
  noise:
    uses: noise.allan
    foreach: units
    deps: {samples: ingest.samples, segments: segment.segments, sessions: ingest.sessions}
"""
    )
    report = api.run(project=tmp_path, executor="inline", quiet=True)
    assert not report.failed, report.failed
    shown = api.show(project=tmp_path, instance="noise@sim-0001", output="noise")
    rows = pl.read_parquet(shown.path)
    assert rows.height == 2 * 4 * 4  # sensors x terms x (x, y, z, triad)
    assert set(rows["session"]) == {"allan_static"}
    assert set(rows["source"]) == {"whole recording"}
    assert set(rows["n"]) == {7200 * 2}
    truth = json.loads((datasets / "sim-0001" / "allan_static" / "truth.json").read_text())
    n = rows.filter((pl.col("term") == "noise_density") & (pl.col("axis") == "triad"))
    # one-sided density in m/s^2 and deg/s; the model's is two-sided, the gyro in rad/s
    expected = {"acc": truth["unit"]["acc_noise_density"] / math.sqrt(2),
                "gyr": truth["unit"]["gyr_noise_density"] / math.sqrt(2) * RAD}  # fmt: skip
    for r in n.iter_rows(named=True):
        assert r["value"] == pytest.approx(expected[r["sensor"]], rel=0.05), r
