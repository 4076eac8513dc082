"""``strapcal calibrate`` on raw counts of a sensor nobody described: no model, no prior.

The recordings are simulated with the ``unsigned16`` preset (unsigned 16-bit counts around 32768,
~414 counts per m/s^2, ~4777 counts per rad/s, a gyro triad rotated from the accelerometer's) and a
free hand-held protocol: a 50 s rest, then 37 poses joined by free rotations.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from strapcal import protocols
from strapcal.cli import app
from strapcal.models import acc_forward, gyr_forward
from strapcal.sim import draw_unit, get_preset, simulate_session

PROTOCOL = """name: handheld37
version: 1
description: hand-held, 50 s rest then 37 poses
sensor: both
options: {free_poses: true, min_static_s: 1}
steps:
  - {kind: static, duration_s: 50, label: initial rest}
  - repeat:
      times: 37
      steps:
        - {kind: rotation, duration_s: 3, label: 'move {i}'}
        - {kind: static, duration_s: 4, label: 'pose {i}'}
"""
COUNTS = ("--raw-units", "acc=counts,gyr=counts")


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, object]:
    root = tmp_path_factory.mktemp("counts")
    proto_path = root / "handheld37.yaml"
    proto_path.write_text(PROTOCOL)
    unit = draw_unit(get_preset("unsigned16"), unit="u16-1", seed=2)
    sim = simulate_session(unit, protocols.parse(PROTOCOL, source="t"), session="s1", seed=2)
    data = root / "session.parquet"
    sim.samples.drop("step").write_parquet(data)
    return data, proto_path, sim


def _run(*args: object) -> object:
    return CliRunner().invoke(app, ["calibrate", *map(str, args)])


def _end_to_end(doc: dict, sensor: str, raw: np.ndarray) -> np.ndarray:
    """Calibrated outputs of raw readings under the document's conversion and coefficients."""
    conv = doc["conversions"][sensor]
    rows = [c for c in doc["coefficients"] if c["sensor"] == sensor]
    vec = np.array([c["value"] or 0.0 for c in rows])
    unit = 9.80665 if sensor == "acc" else 1.0
    phys = (raw - np.array(conv["offset"])) * unit / np.array(conv["scale"])
    return (acc_forward if sensor == "acc" else gyr_forward)(vec, phys)


def test_counts_with_no_prior_reach_the_optimum_of_a_declared_model(recording, tmp_path):
    """From counts with no model the fit ends where it ends from the right datasheet model: the
    same calibrated map raw -> platform (affine equivariance of the joint fit)."""
    data, proto, sim = recording
    res = _run(data, "--protocol", proto, *COUNTS, "--json")
    assert res.exit_code == 0, res.stderr
    free = json.loads(res.stdout)
    assert free["conversions"]["acc"]["source"].startswith("data: ellipsoid")
    assert free["conversions"]["gyr"]["source"].startswith("data: rest level and scale")
    model = tmp_path / "u16.yaml"
    model.write_text(_model_yaml(sim))
    res = _run(data, "--protocol", proto, "--sensor-model", model, "--json")
    assert res.exit_code == 0, res.stderr
    declared = json.loads(res.stdout)
    rng = np.random.default_rng(0)
    raw_a = 32768 + rng.normal(0, 4000, (20, 3))
    raw_g = 32768 + rng.normal(0, 4000, (20, 3))
    for sensor, raw, tol in (("acc", raw_a, 1e-6), ("gyr", raw_g, 1e-5)):
        a, b = _end_to_end(free, sensor, raw), _end_to_end(declared, sensor, raw)
        np.testing.assert_allclose(a, b, rtol=0, atol=tol * np.abs(b).max())


def _model_yaml(sim) -> str:
    from strapcal.sensors import get_sensor_model

    m = get_sensor_model(sim.meta.sensor_model)
    return f"""name: u16-datasheet
description: the unsigned16 unit's datasheet values
acc:
  raw_unit: counts
  offset: {float(np.mean(m.acc.offset))}
  scale: {float(np.mean(m.acc.scale))}
  rails: {{bits: 16, signed: false}}
  range_g: 4
gyr:
  raw_unit: counts
  offset: {float(np.mean(m.gyr.offset))}
  scale: {float(np.mean(m.gyr.scale))}
  rails: {{low: 0, high: 65535}}
  range_dps: 500
temp_range_c: [-40, 85]
"""


def test_gyro_not_determinable_leaves_the_accelerometer_and_says_why(recording, tmp_path):
    """Every rotation touches the declared rails: the gyro cannot be integrated. The accelerometer
    still stands (exit 0, reason on stderr); --require gyr makes it an error."""
    data, proto, sim = recording
    frame = pl.read_parquet(data)
    g = frame.select(["gyr_x", "gyr_y", "gyr_z"]).to_numpy()
    moving = np.abs(g - np.median(g, axis=0)).max(axis=1) > 1500  # > ~18 deg/s on some axis
    spiked = frame.with_columns(
        pl.when(pl.Series(moving)).then(pl.lit(65535.0)).otherwise(pl.col("gyr_y")).alias("gyr_y")
    )
    path = tmp_path / "railed.parquet"
    spiked.write_parquet(path)
    model = tmp_path / "u16.yaml"
    model.write_text(_model_yaml(sim))
    res = _run(path, "--protocol", proto, "--sensor-model", model, "--json")
    assert res.exit_code == 0, res.stderr
    assert "gyro not calibrated" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    doc = json.loads(res.stdout)
    assert doc["gyro"]["calibrated"] is False and doc["gyro"]["reason"]
    assert {c["sensor"] for c in doc["coefficients"]} == {"acc"}
    res = _run(path, "--protocol", proto, "--sensor-model", model, "--require", "gyr")
    assert res.exit_code != 0, res.output
    assert "saturated" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    # a declared converter width gives the same rails with no model at all
    res = _run(path, "--protocol", proto, *COUNTS, "--bits", 16, "--unsigned", "--require", "gyr")
    assert res.exit_code != 0 and "saturated" in res.stderr, res.output
    # and without any declared rails nothing is called saturated
    res = _run(path, "--protocol", proto, *COUNTS, "--json")
    assert "saturated" not in res.stderr


def test_data_beyond_the_declared_rails_is_refused(recording):
    data, proto, _ = recording
    res = _run(data, "--protocol", proto, *COUNTS, "--bits", 15, "--unsigned")
    assert res.exit_code != 0 and len(res.stderr.strip().splitlines()) == 1, res.output
    assert "outside the declared rails [0, 32767]" in res.stderr, res.stderr


def test_counts_declared_for_si_data_and_too_few_poses_are_one_line_errors(recording, tmp_path):
    data, proto, _ = recording
    si = tmp_path / "si.parquet"
    frame = pl.read_parquet(data)
    frame.with_columns([((pl.col(f"acc_{a}") - 32768.0) / 414.0) for a in "xyz"]).write_parquet(si)
    res = _run(si, "--protocol", proto, *COUNTS)
    assert res.exit_code != 0 and len(res.stderr.strip().splitlines()) == 1
    assert "acc declared in counts" in res.stderr and "not counts" in res.stderr, res.stderr
    short = tmp_path / "short.parquet"
    frame.filter(pl.col("t") < 80.0).write_parquet(short)
    res = _run(short, "--protocol", proto, *COUNTS)
    assert res.exit_code != 0 and len(res.stderr.strip().splitlines()) == 1
    assert "at least 9" in res.stderr, res.stderr


def _xyz_text(t: np.ndarray, xyz: np.ndarray) -> str:
    return "".join(
        f"{a:.6f} {x:.0f} {y:.0f} {z:.0f}\n" for a, (x, y, z) in zip(t, xyz, strict=True)
    )


def test_imu_tk_pair_reads_through_the_import_reader(recording, tmp_path):
    """The two plain-text files of an imu_tk recording (acc and gyro, same timestamps) give the
    calibration of the same samples in one table; mismatched timestamps are refused."""
    data, proto, _ = recording
    frame = pl.read_parquet(data)
    t = frame["t"].to_numpy()
    acc, gyr = tmp_path / "acc.txt", tmp_path / "gyr.txt"
    acc.write_text(_xyz_text(t, frame.select(["acc_x", "acc_y", "acc_z"]).to_numpy()))
    gyr.write_text(_xyz_text(t, frame.select(["gyr_x", "gyr_y", "gyr_z"]).to_numpy()))
    res = _run(acc, "--gyro-file", gyr, "--protocol", proto, *COUNTS, "--json")
    assert res.exit_code == 0, res.stderr
    pair = json.loads(res.stdout)
    single = json.loads(_run(data, "--protocol", proto, *COUNTS, "--json").stdout)
    for a, b in zip(pair["coefficients"], single["coefficients"], strict=True):
        assert (a["sensor"], a["parameter"]) == (b["sensor"], b["parameter"])
        assert a["value"] == pytest.approx(b["value"], rel=1e-6, abs=1e-9)
    shifted = tmp_path / "gyr_shifted.txt"
    shifted.write_text(_xyz_text(t + 0.003, frame.select(["gyr_x", "gyr_y", "gyr_z"]).to_numpy()))
    res = _run(acc, "--gyro-file", shifted, "--protocol", proto, *COUNTS)
    assert res.exit_code != 0 and len(res.stderr.strip().splitlines()) == 1, res.output
    assert "gyr_shifted.txt" in res.stderr and "acc.txt" in res.stderr, res.stderr


REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "imucal_ferraris_session"


def test_real_ferraris_counts_with_no_prior_match_imucal():
    """The real annotated Ferraris session in raw counts (imucal's example data), calibrated with
    no sensor model at all, gives imucal's accelerometer map on the same counts: our ``A`` is
    imucal's ``K_a R_a`` (module docstring of strapcal.fit.ferraris), so the calibrated length of
    any raw difference vector must agree (biases differ by design, the frames by a rotation), to
    the noise of the pose means. The
    three turns integrate to the protocol's -360 deg."""
    pytest.importorskip("imucal")
    csv = REAL / "annotated_session.csv"
    if not csv.exists():
        pytest.skip("../shared/data/imucal_ferraris_session is only present beside a checkout")
    import pandas as pd
    from imucal import FerrarisCalibration, ferraris_regions_from_df

    res = _run(
        csv,
        "--format",
        "imucal",
        "--protocol",
        "ferraris",
        "--sample-rate",
        204.8,
        *COUNTS,
        "--gravity",
        9.81,
        "--json",
    )  # fmt: skip  (imucal's g is 9.81)
    assert res.exit_code == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["conversions"]["acc"]["source"].startswith("data:")
    assert doc["conversions"]["gyr"]["source"].startswith("data:")
    angles = " ".join(doc["residuals"]["gyr"]["ferraris"]["notes"])
    for k in ("x_rot", "y_rot", "z_rot"):
        ang = float(angles.split(f"{k} ")[1].split(",")[0].split(" ")[0])
        assert abs(ang + 360.0) < 0.1, angles

    df = pd.read_csv(csv, header=0, index_col=[0, 1])
    ref = FerrarisCalibration().compute(
        ferraris_regions_from_df(df), sampling_rate_hz=204.8,
        from_acc_unit="a.u.", from_gyr_unit="a.u.",
    )  # fmt: skip
    ka_ra = np.asarray(ref.K_a) @ np.asarray(ref.R_a)
    d = np.random.default_rng(1).normal(0.0, 2000.0, (20, 3))
    ours = _end_to_end(doc, "acc", 32768 + d) - _end_to_end(doc, "acc", np.full((20, 3), 32768.0))
    theirs = np.linalg.solve(ka_ra, d.T).T
    # not 1e-9: imucal averages the whole annotated sections, we the detected (trimmed) stills;
    # the pose means differ by their noise (~5e-5 relative). A wrong gravity (9.80665 against
    # imucal's 9.81) would be 3.4e-4.
    np.testing.assert_allclose(
        np.linalg.norm(ours, axis=1), np.linalg.norm(theirs, axis=1), rtol=1e-4
    )


def test_python_api_is_the_command(recording):
    import strapcal.api as api

    data, proto, _ = recording
    doc = api.calibrate_file(
        data, protocol=str(proto), raw_units={"acc": "counts", "gyr": "counts"}
    ).document()
    cli = json.loads(_run(data, "--protocol", proto, *COUNTS, "--json").stdout)
    assert json.loads(json.dumps(doc)) == cli


def test_real_session_whose_gyro_fit_misfits_fails_loudly():
    """The real Ferraris recording read as a free hand-held session: its 13 motions do not fit
    the gyro model (14 deg RMS, ~1000x the noise); that is an error with non-zero exit, not an
    accelerometer-only result with exit 0 (--require gyr is for gyros the data cannot fix)."""
    csv = REAL / "example_ferraris_session.csv"
    if not csv.exists():
        pytest.skip("../shared/data/imucal_ferraris_session is only present beside a checkout")
    res = _run(csv, "--protocol", "handheld", "--sample-rate", 102.4, "--json")
    assert res.exit_code != 0 and res.stdout == "", res.output
    assert len(res.stderr.strip().splitlines()) == 1
    assert "times the noise model's" in res.stderr, res.stderr
