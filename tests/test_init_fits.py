"""``strapcal init`` writes a pipeline that calibrates the data it finds; ``strapcal run`` says
when a unit ends without coefficients of its certified method.

Every case simulates a good unit of one protocol (or a protocol pair) with ``strapcal simulate``
into ``datasets/``, runs ``strapcal init`` over it and ``strapcal run``: the run must exit 0 and
the certificate must PASS with coefficients of the method it certifies. The real Ferraris
recording of ../shared/data goes through ``strapcal import`` the same way.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import yaml
from typer.testing import CliRunner

import strapcal.api as api
from strapcal.cli import app
from strapcal.report.unit import read_verdict

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "imucal_ferraris_session"

#: case -> (simulator preset, protocols, extra simulate args, certified method, a stage it needs)
CASES: dict[str, tuple[str, tuple[str, ...], tuple[str, ...], str, str]] = {
    "ferraris": ("consumer_mems", ("ferraris",), (), "ferraris", "fit.ferraris"),
    "handheld": ("consumer_mems", ("handheld",), (), "handheld", "fit.handheld"),
    "eighteen_position": ("consumer_mems", ("eighteen_position",), (), "triad_lm", "fit.acc_triad"),
    "rate_table": (
        "consumer_mems",
        ("eighteen_position", "eighteen_rate"),
        (),
        "triad_lm",
        "fit.gyr_triad",
    ),
    "tilt_sweep": ("consumer_mems", ("paper_tilt_sweep",), (), "axis_linear", "fit.axis"),
    "thermal_ramp": ("paper", ("thermal_ramp",), (), "ramp", "thermal.fit"),
    "thermal_temperatures": (
        "consumer_mems",
        ("eighteen_position",),
        ("--temperatures", "0,25,50"),
        "triad_lm",
        "thermal.fit",
    ),
}


def _cli(*args: str) -> object:
    return CliRunner().invoke(app, list(args))


def _simulate(datasets: Path, preset: str, protocols: tuple[str, ...], extra: tuple[str, ...] = ()) -> None:  # fmt: skip
    args = ["simulate", str(datasets), "--preset", preset, "--seed", "3", *extra]
    for p in protocols:
        args += ["--protocol", p]
    res = _cli(*args)
    assert res.exit_code == 0, res.stderr


def _verdict(root: Path, unit: str) -> dict:
    verdict = read_verdict((root / "reports" / f"{unit}.html").read_bytes())
    assert verdict is not None, "the certificate carries no verdict"
    return verdict


def _stage_uses(root: Path) -> dict[str, str]:
    doc = yaml.safe_load((root / "pipeline.yaml").read_text())
    return {name: body["uses"] for name, body in doc["stages"].items()}


def _coefficient_rows(root: Path, stage: str, unit: str, method: str) -> int:
    shown = api.show(project=root, instance=f"{stage}@{unit}", output=None)
    frame = pl.read_parquet(shown.path)
    return frame.filter(pl.col("method") == method).height


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(CASES))
def test_init_over_data_gives_a_project_that_passes(tmp_path: Path, case: str) -> None:
    preset, protocols, extra, method, uses = CASES[case]
    root = tmp_path / "proj"
    _simulate(root / "datasets", preset, protocols, extra)
    res = _cli("init", str(root))
    assert res.exit_code == 0, res.stderr
    stages = _stage_uses(root)
    assert uses in stages.values(), stages
    report = yaml.safe_load((root / "pipeline.yaml").read_text())["stages"]["report"]
    assert report["params"]["method"] == method
    run = _cli("run", "-C", str(root), "--executor", "inline")
    assert run.exit_code == 0, run.stderr
    verdict = _verdict(root, "sim-0001")
    assert verdict["passed"], verdict["reasons"]
    assert verdict["method"] == method and verdict["gaps"] == []
    # the certified method's coefficients really exist (the verdict is not just silent)
    name = next(n for n, u in stages.items() if u == uses)
    if uses != "thermal.fit":
        assert _coefficient_rows(root, name, "sim-0001", FITS_METHOD[uses]) > 0


FITS_METHOD = {
    "fit.ferraris": "ferraris",
    "fit.handheld": "handheld",
    "fit.acc_triad": "triad_lm",
    "fit.gyr_triad": "triad_lm",
    "fit.axis": "axis_linear",
}


def test_generated_pipeline_is_commented_and_names_its_sessions(tmp_path: Path) -> None:
    root = tmp_path / "proj"
    _simulate(root / "datasets", "consumer_mems", ("ferraris",))
    assert _cli("init", str(root)).exit_code == 0
    text = (root / "pipeline.yaml").read_text()
    assert "sim-0001/ferraris" in text  # the session it found, in a comment
    comments = [line for line in text.splitlines() if line.lstrip().startswith("#")]
    assert len(comments) >= 10
    # the generic scaffold's fits that cannot calibrate this data are not written
    assert set(_stage_uses(root).values()).isdisjoint(
        {"fit.acc_triad", "fit.gyr_triad", "fit.axis"}
    )
    api.load_project(project=root)


@pytest.mark.slow
def test_init_with_protocol_and_no_data_writes_the_same_stages(tmp_path: Path) -> None:
    """``init --protocol ferraris`` before recording equals ``init`` over Ferraris data, and
    the project then calibrates data recorded later."""
    before = tmp_path / "before"
    res = _cli("init", "--protocol", "ferraris", str(before))
    assert res.exit_code == 0, res.stderr
    after = tmp_path / "after"
    _simulate(after / "datasets", "consumer_mems", ("ferraris",))
    assert _cli("init", str(after)).exit_code == 0

    def body(root: Path) -> dict:
        doc = yaml.safe_load((root / "pipeline.yaml").read_text())
        doc.pop("project")
        return doc

    assert body(before) == body(after)
    _simulate(before / "datasets", "consumer_mems", ("ferraris",))
    run = _cli("run", "-C", str(before), "--executor", "inline")
    assert run.exit_code == 0, run.stderr
    assert _verdict(before, "sim-0001")["passed"]


def test_init_protocol_errors_are_one_line(tmp_path: Path) -> None:
    res = _cli("init", "--protocol", "ferrari", str(tmp_path / "p"))
    assert res.exit_code != 0
    assert "ferrari" in res.stderr and "did you mean 'ferraris'" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "p" / "pipeline.yaml").exists()


@pytest.mark.slow
def test_run_without_the_fit_of_the_data_exits_non_zero_saying_why(tmp_path: Path) -> None:
    """The issue's case: the generic scaffold over a Ferraris session ran '0 failed' and exit 0
    while the certificate said FAIL."""
    root = tmp_path / "proj"
    assert _cli("init", str(root)).exit_code == 0  # no data yet: the generic scaffold
    _simulate(root / "datasets", "consumer_mems", ("ferraris",))
    run = _cli("run", "-C", str(root), "--executor", "inline")
    assert run.exit_code == 1
    lines = [ln for ln in run.stderr.splitlines() if ln.startswith("not calibrated")]
    assert lines == [
        "not calibrated sim-0001: no triad_lm coefficients: no Ferraris stage (fit.ferraris) "
        "for session ferraris"
    ], run.stderr
    # the calibration file cannot be made, so the failed run publishes nothing ...
    assert "nothing published" in run.stderr and not (root / "reports" / "sim-0001.html").exists()
    # ... a rerun with everything cached still says so, and --keep-going writes the
    # certificate that says why
    again = _cli("run", "-C", str(root), "--executor", "inline", "--keep-going")
    assert again.exit_code == 1 and "no Ferraris stage" in again.stderr
    verdict = _verdict(root, "sim-0001")
    assert not verdict["passed"] and verdict["gaps"]


def _shake(session: Path, seed: int = 0) -> None:
    """Add white noise of 2 g to the accelerometer so that no pose is detected as static."""
    path = session / "samples.parquet"
    frame = pl.read_parquet(path)
    acc = frame.select("acc_x", "acc_y", "acc_z").to_numpy()
    g_raw = float(np.median(np.linalg.norm(acc - np.median(acc, axis=0), axis=1)))
    sigma = 2.0 * g_raw
    rng = np.random.default_rng(seed)
    noisy = frame.with_columns(
        [pl.col(c) + rng.normal(0.0, sigma, frame.height) for c in ("acc_x", "acc_y", "acc_z")]
    )
    noisy.write_parquet(path)
    doc = yaml.safe_load((session / "session.yaml").read_text())
    doc.pop("content_hashes", None)
    (session / "session.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))


@pytest.mark.slow
def test_keep_going_writes_every_certificate_and_names_the_empty_session(tmp_path: Path) -> None:
    root = tmp_path / "proj"
    _simulate(root / "datasets", "consumer_mems", ("ferraris",), ("--units", "2"))
    assert _cli("init", str(root)).exit_code == 0
    _shake(root / "datasets" / "sim-0002" / "ferraris")

    run = _cli("run", "-C", str(root), "--executor", "inline", "--keep-going")
    assert run.exit_code == 1
    assert (
        "not calibrated sim-0002: no ferraris coefficients: 0 accepted static segments in "
        "session ferraris"
    ) in run.stderr, run.stderr
    assert "not calibrated sim-0001" not in run.stderr
    assert _verdict(root, "sim-0001")["passed"]
    assert not _verdict(root, "sim-0002")["passed"]


def test_session_folder_without_session_yaml_is_an_error(tmp_path: Path) -> None:
    root = tmp_path / "proj"
    res = _cli("init", "--protocol", "eighteen_position", str(root))
    assert res.exit_code == 0, res.stderr
    (root / "datasets" / "imu-1" / "stray").mkdir(parents=True)
    (root / "datasets" / "imu-1" / "stray" / "samples.parquet").write_bytes(b"x")
    run = _cli("run", "-C", str(root), "--executor", "inline")
    assert run.exit_code != 0
    assert "datasets/imu-1/stray: session folder without session.yaml" in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1, run.stderr
    other = tmp_path / "other"
    (other / "datasets" / "imu-1" / "stray").mkdir(parents=True)
    init = _cli("init", str(other))
    assert init.exit_code != 0 and "stray: session folder without session.yaml" in init.stderr
    assert not (other / "pipeline.yaml").exists()


@pytest.mark.skipif(not hasattr(os, "symlink"), reason="needs symlinks")
def test_unit_folder_linked_outside_the_project_is_an_error(tmp_path: Path) -> None:
    outside = tmp_path / "elsewhere"
    _simulate(outside, "consumer_mems", ("ferraris",))
    root = tmp_path / "proj"
    assert _cli("init", "--protocol", "ferraris", str(root)).exit_code == 0
    (root / "datasets").mkdir(exist_ok=True)
    link = root / "datasets" / "sim-0001"
    link.symlink_to(outside / "sim-0001", target_is_directory=True)
    run = _cli("run", "-C", str(root), "--executor", "inline")
    assert run.exit_code != 0
    assert "datasets/sim-0001: symlink to" in run.stderr and "outside the project" in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1, run.stderr
    init = _cli("init", str(tmp_path / "proj2"))
    assert init.exit_code == 0  # an empty folder is fine
    (tmp_path / "proj2" / "pipeline.yaml").unlink()
    (tmp_path / "proj2" / "datasets" / "u").symlink_to(outside / "sim-0001")
    again = _cli("init", str(tmp_path / "proj2"))
    assert again.exit_code != 0 and "outside the project" in again.stderr


@pytest.mark.slow
def test_unit_folder_linked_inside_the_project_is_read(tmp_path: Path) -> None:
    root = tmp_path / "proj"
    _simulate(root / "store", "consumer_mems", ("ferraris",))
    assert _cli("init", "--protocol", "ferraris", str(root)).exit_code == 0
    (root / "datasets" / "sim-0001").symlink_to(root / "store" / "sim-0001")
    run = _cli("run", "-C", str(root), "--executor", "inline")
    assert run.exit_code == 0, run.stderr
    assert _verdict(root, "sim-0001")["passed"]


@pytest.mark.slow
def test_real_ferraris_session_init_and_run_pass(tmp_path: Path) -> None:
    if not REAL.is_dir():
        pytest.skip("../shared/data/imucal_ferraris_session is only present beside a checkout")
    root = tmp_path / "proj"
    res = _cli(
        "import",
        str(REAL / "example_ferraris_session.csv"),
        "--format",
        "imucal",
        "--sections",
        str(REAL / "example_ferraris_session_list.json"),
        "--sample-rate",
        "102.4",
        "--unit",
        "imu-1",
        "--session",
        "ferraris-01",
        "--protocol",
        "ferraris",
        "--date",
        "2020-01-01",
        "-C",
        str(root),
    )
    assert res.exit_code == 0, res.stderr
    assert _cli("init", str(root)).exit_code == 0
    assert "fit.ferraris" in _stage_uses(root).values()
    run = _cli("run", "-C", str(root), "--executor", "inline")
    assert run.exit_code == 0, run.stderr
    verdict = _verdict(root, "imu-1")
    assert verdict["passed"], verdict["reasons"]
    assert _coefficient_rows(root, "ferraris", "imu-1", "ferraris") > 0


def test_counts_of_an_unknown_sensor_end_to_end(tmp_path: Path) -> None:
    """The workflow of a user with an IMU nobody described: a hand-held recording in unsigned
    counts imported as a plain imu_tk pair with no sensor model, `init`, `run`: the calibration
    file holds the conversion the fit made from the data, and applying it gives gravity at rest."""
    from strapcal import protocols
    from strapcal.sim import draw_unit, get_preset, simulate_session

    text = (
        "name: handheld37\nversion: 1\ndescription: rest and 37 poses\nsensor: both\n"
        "options: {free_poses: true, min_static_s: 1}\nsteps:\n"
        "  - {kind: static, duration_s: 50, label: initial rest}\n"
        "  - repeat: {times: 37, steps: [{kind: rotation, duration_s: 3, label: 'move {i}'},"
        " {kind: static, duration_s: 4, label: 'pose {i}'}]}\n"
    )
    proto_file = tmp_path / "handheld37.yaml"
    proto_file.write_text(text)
    unit = draw_unit(get_preset("unsigned16"), unit="u16-1", seed=4)
    sim = simulate_session(unit, protocols.parse(text, source="t"), session="s1", seed=4)
    t = sim.samples["t"].to_numpy()
    for name, cols in (("acc.txt", ["acc_x", "acc_y", "acc_z"]), ("gyr.txt", ["gyr_x", "gyr_y", "gyr_z"])):  # fmt: skip
        x = sim.samples.select(cols).to_numpy()
        (tmp_path / name).write_text(
            "".join(f"{a:.6f} {p:.0f} {q:.0f} {r:.0f}\n" for a, (p, q, r) in zip(t, x, strict=True))
        )
    root = tmp_path / "proj"
    res = _cli(
        "import", str(tmp_path / "acc.txt"), "--format", "imu_tk", "--gyro-file",
        str(tmp_path / "gyr.txt"), "--unit", "u16-1", "--session", "s1", "--protocol",
        str(proto_file), "-C", str(root),
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "sensor_model: none" in (root / "datasets/u16-1/s1/session.yaml").read_text()
    assert _cli("init", str(root)).exit_code == 0
    report = api.run(project=root, executor="inline", quiet=True)
    assert not report.failed, report.failed
    cal = json.loads((root / "reports/u16-1.cal.json").read_text())
    assert cal["method"] == "handheld"
    assert cal["acc"]["conversion_source"].startswith("data: ellipsoid")
    assert cal["gyr"]["conversion_source"].startswith("data: rest level and scale")
    out = tmp_path / "calibrated.parquet"
    res = _cli(
        "apply", str(root / "reports/u16-1.cal.json"),
        str(root / "datasets/u16-1/s1/samples.parquet"), "-o", str(out), "--unit", "u16-1",
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    rest = pl.read_parquet(out).filter(pl.col("t") < 45.0)
    norm = np.linalg.norm(rest.select(["acc_x", "acc_y", "acc_z"]).to_numpy(), axis=1)
    assert abs(norm.mean() - 9.80665) < 0.01, norm.mean()
    w = rest.select(["gyr_x", "gyr_y", "gyr_z"]).to_numpy()
    assert np.all(np.abs(w.mean(axis=0)) < 0.05), w.mean(axis=0)  # deg/s: the bias is removed


def test_run_with_no_unit_says_so(tmp_path: Path) -> None:
    """A fresh project with no data, or a units glob that matches nothing, is a one-line error
    (it was an internal ColumnNotFoundError from the registry stage)."""
    root = tmp_path / "empty"
    assert _cli("init", str(root)).exit_code == 0
    res = _cli("run", "-C", str(root))
    assert res.exit_code != 0, res.output
    assert "no unit to run" in res.stderr and "strapcal import" in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "ColumnNotFound" not in res.stderr
    assert not (root / "pipeline.lock").exists()
