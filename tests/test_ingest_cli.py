"""`strapcal import` and `strapcal units` through the real CLI."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl
import pytest
from typer.testing import CliRunner

from strapcal import protocols
from strapcal.cli import app
from strapcal.datasets import parse_session_yaml, sha256_file
from strapcal.pipeline.registry import StageContext, get_stage
from strapcal.stages.ingest import IngestParams
from test_ingest_readers import ANNOTATED, FERRARIS_CSV, FERRARIS_JSON, _need, known_frame

ULOG = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "px4_ulog" / "sample.ulg"

runner = CliRunner()


def _invoke(*args: object) -> tuple[int, str, str]:
    res = runner.invoke(app, [str(a) for a in args])
    return res.exit_code, res.stdout, res.stderr


def _tree(root: Path) -> list[str]:
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))


def _sources(project: Path, unit: str) -> dict[str, bytes]:
    base = project / "datasets" / unit
    return {
        p.relative_to(base).as_posix(): p.read_bytes()
        for p in sorted(base.rglob("*"))
        if p.is_file() and not any(part.startswith(".") for part in p.relative_to(base).parts)
    }


def test_import_imucal_writes_layout_and_stage_reads_it(tmp_path: Path) -> None:
    code, _, err = _invoke(
        "import",
        _need(FERRARIS_CSV),
        "--format",
        "imucal",
        "--unit",
        "imu-1",
        "--session",
        "ferraris-01",
        "--sample-rate",
        "102.4",
        "--sections",
        FERRARIS_JSON,
        "--operator",
        "ana",
        "--date",
        "2021-03-04",
        "--project",
        tmp_path,
    )
    assert code == 0, err
    assert "imported 10376 samples" in err
    folder = tmp_path / "datasets" / "imu-1" / "ferraris-01"
    assert _tree(tmp_path) == [
        "datasets",
        "datasets/imu-1",
        "datasets/imu-1/ferraris-01",
        "datasets/imu-1/ferraris-01/samples.parquet",
        "datasets/imu-1/ferraris-01/sections.json",
        "datasets/imu-1/ferraris-01/session.yaml",
    ]
    meta = parse_session_yaml((folder / "session.yaml").read_text(), source="session.yaml")
    assert meta.protocol == "ferraris" and meta.sample_rate_hz == 102.4
    assert meta.sensor_model == "si" and meta.operator == "ana" and meta.date == "2021-03-04"
    assert meta.content_hashes["samples.parquet"] == sha256_file(folder / "samples.parquet")
    raw = pl.read_csv(FERRARIS_CSV)
    samples = pl.read_parquet(folder / "samples.parquet")
    assert samples["acc_x"].equals(raw["acc_x"]) and samples["gyr_z"].equals(raw["gyr_z"])
    sections = json.loads((folder / "sections.json").read_text())
    assert [s["label"] for s in sections][:2] == ["x_p", "x_a"] and sections[0]["start"] == 540

    ctx = StageContext(unit="imu-1", inputs={}, sources=_sources(tmp_path, "imu-1"))
    out = get_stage("ingest.datasets").func(ctx, IngestParams())
    assert out["samples"].height == 10_376  # type: ignore[union-attr]
    assert out["sessions"]["protocol_yaml"][0] == protocols.dump(protocols.get("ferraris"))  # type: ignore[index]


def test_import_refuses_existing_and_force_replaces(tmp_path: Path) -> None:
    path = tmp_path / "rec.csv"
    known_frame().write_csv(path)
    base = [
        "import",
        path,
        "--format",
        "csv",
        "--unit",
        "u",
        "--session",
        "s",
        "--sample-rate",
        "100",
        "--project",
        tmp_path,
    ]
    assert _invoke(*base)[0] == 0
    target = tmp_path / "datasets" / "u" / "s" / "samples.parquet"
    before = target.read_bytes()
    code, _, err = _invoke(*base)
    assert code != 0 and "session already exists; use --force" in err
    assert target.read_bytes() == before
    known_frame(n=500).write_csv(path)
    assert _invoke(*base, "--force")[0] == 0
    assert pl.read_parquet(target).height == 500
    assert _tree(tmp_path / "datasets" / "u") == ["s", "s/samples.parquet", "s/session.yaml"]


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--sample-rate", "204.8"], "declared 204.8 Hz but timestamps give 100 Hz"),
        (["--sample-rate", "100", "--acc-unit", "g"], "looks like m/s^2, not g"),
        (["--sample-rate", "100", "--mapping", "t=time"], "missing column(s) 'time'"),
        (["--sample-rate", "100", "--protocol", "nope"], "unknown protocol 'nope'"),
        (["--sample-rate", "100", "--time-unit", "min"], "unknown time unit 'min'"),
        (["--sample-rate", "100", "--sensor-model", "mpu6050"], "median |acc| at rest"),
        (["--sample-rate", "100", "--instance", "1"], "--instance does not apply to --format csv"),
    ],
)
def test_import_errors_leave_nothing(tmp_path: Path, args: list[str], fragment: str) -> None:
    path = tmp_path / "rec.csv"
    known_frame().write_csv(path)
    (tmp_path / "proj").mkdir()
    code, out, err = _invoke(
        "import",
        path,
        "--format",
        "csv",
        "--unit",
        "u",
        "--session",
        "s",
        "--project",
        tmp_path / "proj",
        *args,
    )
    assert code == 2
    assert err.startswith("error: ") and fragment in err and err.count("\n") == 1
    assert _tree(tmp_path / "proj") == []


def test_import_bad_ids_and_missing_file(tmp_path: Path) -> None:
    code, _, err = _invoke(
        "import",
        tmp_path / "x.csv",
        "--format",
        "csv",
        "--unit",
        "../u",
        "--session",
        "s",
        "--project",
        tmp_path,
    )
    assert code == 2 and "invalid unit id '../u'" in err
    code, _, err = _invoke(
        "import",
        tmp_path / "x.csv",
        "--format",
        "csv",
        "--unit",
        "u",
        "--session",
        "s",
        "--project",
        tmp_path,
    )
    assert code == 2 and "x.csv: no such file" in err
    assert _tree(tmp_path) == []


def test_import_imu_tk_and_units_listing(tmp_path: Path) -> None:
    frame = known_frame(acc_scale=16384.0)
    for name, cols in (
        ("acc.txt", ["acc_x", "acc_y", "acc_z"]),
        ("gyr.txt", ["gyr_x", "gyr_y", "gyr_z"]),
    ):
        frame.select(pl.col("t"), *(pl.col(c).round() for c in cols)).write_csv(
            tmp_path / name, separator=" ", include_header=False
        )
    code, _, err = _invoke(
        "import",
        tmp_path / "acc.txt",
        "--format",
        "imu_tk",
        "--gyro-file",
        tmp_path / "gyr.txt",
        "--unit",
        "board-3",
        "--session",
        "six-pos",
        "--sensor-model",
        "mpu6050",
        "--sample-rate",
        "100",
        "--project",
        tmp_path / "p",
    )
    assert code == 0, err
    code, out, err = _invoke("units", "--json", "--project", tmp_path / "p")
    assert code == 0, err
    listing = json.loads(out)
    assert listing == [
        {
            "unit": "board-3",
            "sessions": [
                {
                    "session": "six-pos",
                    "protocol": "none",
                    "date": listing[0]["sessions"][0]["date"],
                    "sensor_model": "mpu6050",
                    "sample_rate_hz": 100.0,
                    "samples": 2000,
                    "duration_s": pytest.approx(19.99),
                }
            ],
        }
    ]
    code, out, _ = _invoke("units", "--project", tmp_path / "p")
    assert code == 0 and "board-3" in out and "six-pos" in out and "2000" in out


def test_import_annotated_and_ulog_then_units(tmp_path: Path) -> None:
    args = ["--project", tmp_path]
    assert (
        _invoke(
            "import",
            _need(ANNOTATED),
            "--format",
            "imucal",
            "--unit",
            "imu-2",
            "--session",
            "annotated",
            "--sample-rate",
            "204.8",
            *args,
        )[0]
        == 0
    )
    if not ULOG.exists():
        pytest.skip(
            "sample.ulg not found: ../shared/data/px4_ulog/ is only present beside a development checkout"
        )
    code, _, err = _invoke(
        "import", ULOG, "--format", "ulog", "--unit", "px4", "--session", "flight", *args
    )
    assert code == 0, err
    assert "warning: " in err and "sensor_combined" in err
    meta = parse_session_yaml(
        (tmp_path / "datasets/px4/flight/session.yaml").read_text(), source="s"
    )
    assert meta.sensor_model == "si_rad" and meta.raw_units["gyr"] == "rad/s"
    listing = json.loads(_invoke("units", "--json", *args)[1])
    assert [(u["unit"], [s["session"] for s in u["sessions"]]) for u in listing] == [
        ("imu-2", ["annotated"]),
        ("px4", ["flight"]),
    ]
    assert listing[0]["sessions"][0]["samples"] == 9414
    assert listing[1]["sessions"][0]["protocol"] == "none"


def test_units_empty_project(tmp_path: Path) -> None:
    code, out, err = _invoke("units", "--json", "--project", tmp_path)
    assert code == 0 and json.loads(out) == []


def test_import_parquet_with_mapping(tmp_path: Path) -> None:
    frame = known_frame()
    names = {
        "t": "time_us",
        "acc_x": "ax",
        "acc_y": "ay",
        "acc_z": "az",
        "gyr_x": "gx",
        "gyr_y": "gy",
        "gyr_z": "gz",
        "temp_c": "tc",
    }
    src = frame.with_columns(pl.col("t") * 1e6).rename(names)
    path = tmp_path / "rec.parquet"
    src.write_parquet(path)
    mapping = ",".join(f"{k}={v}" for k, v in names.items())
    code, _, err = _invoke(
        "import",
        path,
        "--format",
        "parquet",
        "--unit",
        "u",
        "--session",
        "p",
        "--mapping",
        mapping,
        "--time-unit",
        "us",
        "--sample-rate",
        "100",
        "--temperature-setpoint",
        "25",
        "--notes",
        "bench",
        "--project",
        tmp_path / "proj",
    )
    assert code == 0, err
    folder = tmp_path / "proj" / "datasets" / "u" / "p"
    got = pl.read_parquet(folder / "samples.parquet")
    assert got.drop("t", "step").equals(frame.drop("t"))
    meta = parse_session_yaml((folder / "session.yaml").read_text(), source="s")
    assert meta.temperature_setpoint_c == 25.0 and meta.notes == "bench"
    assert meta.protocol == "none"
