"""``strapcal simulate`` and ``strapcal protocols`` through the real command line."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl
import yaml
from typer.testing import CliRunner

from strapcal import protocols
from strapcal.cli import app
from strapcal.datasets import parse_session_yaml, sha256_file

runner = CliRunner()


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_simulate_writes_the_datasets_layout(tmp_path: Path) -> None:
    out = tmp_path / "datasets"
    args = ["simulate", "--preset", "consumer_mems", "-p", "eighteen_position", "-p", "ferraris"]
    result = runner.invoke(
        app, [*args, "--units", "2", "--seed", "3", "--sample-rate", "50", "--json", str(out)]
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["sessions"] == 4 and summary["units"] == 2
    assert sorted(p.name for p in out.iterdir()) == ["sim-0001", "sim-0002"]
    for unit in ("sim-0001", "sim-0002"):
        for session in ("eighteen_position", "ferraris"):
            folder = out / unit / session
            assert sorted(p.name for p in folder.iterdir()) == [
                "samples.parquet",
                "session.yaml",
                "truth.json",
            ]
            text = (folder / "session.yaml").read_text()
            meta = parse_session_yaml(
                text, source=str(folder), expect_unit=unit, expect_session=session
            )
            assert meta.sensor_model == "mpu6050" and meta.sample_rate_hz == 50.0
            assert meta.protocol == session
            assert meta.content_hashes["samples.parquet"] == sha256_file(folder / "samples.parquet")
            assert meta.content_hashes["truth.json"] == sha256_file(folder / "truth.json")
            assert list(yaml.safe_load(text)) == list(meta.to_dict())
            samples = pl.read_parquet(folder / "samples.parquet")
            assert samples.columns == [
                "t",
                "acc_x",
                "acc_y",
                "acc_z",
                "gyr_x",
                "gyr_y",
                "gyr_z",
                "temp_c",
                "step",
            ]
            assert samples["step"].dtype == pl.Int32
            truth = json.loads((folder / "truth.json").read_text())
            assert truth["unit"]["unit"] == unit
            assert len(truth["segments"]) == len(protocols.get(session).steps)
    # same command, other folder: the same bytes
    again = tmp_path / "again"
    result = runner.invoke(
        app, [*args, "--units", "2", "--seed", "3", "--sample-rate", "50", str(again)]
    )
    assert result.exit_code == 0, result.output
    assert _tree(out) == _tree(again)


def test_simulate_refuses_to_overwrite_unless_forced(tmp_path: Path) -> None:
    out = tmp_path / "d"
    base = ["simulate", "-p", "ferraris", "--units", "1", "--sample-rate", "50"]
    assert runner.invoke(app, [*base, "--seed", "1", str(out)]).exit_code == 0
    before = _tree(out)
    result = runner.invoke(app, [*base, "--seed", "2", str(out)])
    assert result.exit_code != 0
    assert "already exist" in result.output and "--force" in result.output
    assert _tree(out) == before
    result = runner.invoke(app, [*base, "--seed", "2", "--force", str(out)])
    assert result.exit_code == 0, result.output
    after = _tree(out)
    assert after.keys() == before.keys() and after != before


def test_a_simulation_that_fails_part_way_writes_nothing(tmp_path: Path) -> None:
    """The second protocol is too long for the rate: the first one's sessions, already
    simulated, must not be left behind (nor the staging folder), in a new or an existing
    datasets folder, with or without --force."""
    fresh = tmp_path / "fresh"
    bad = ["simulate", "-p", "ferraris", "-p", "thermal_plateaus", "--sample-rate", "2000"]
    result = runner.invoke(app, [*bad, "--units", "2", str(fresh)])
    assert result.exit_code != 0 and "thermal_plateaus" in result.output
    assert not fresh.exists()
    out = tmp_path / "d"
    ok = ["simulate", "-p", "ferraris", "--units", "1", "--sample-rate", "50", str(out)]
    assert runner.invoke(app, ok).exit_code == 0
    before = _tree(out)
    for extra in ([], ["--force"]):
        result = runner.invoke(app, [*bad, "--units", "2", *extra, str(out)])
        assert result.exit_code != 0, extra
        assert _tree(out) == before, extra
        assert sorted(p.name for p in out.iterdir()) == ["sim-0001"], extra


def test_unknown_preset_or_protocol_writes_nothing(tmp_path: Path) -> None:
    out = tmp_path / "none"
    result = runner.invoke(app, ["simulate", "--preset", "papr", str(out)])
    assert result.exit_code != 0 and "did you mean paper" in result.output
    result = runner.invoke(app, ["simulate", "-p", "eighteen_positon", str(out)])
    assert result.exit_code != 0 and "did you mean eighteen_position" in result.output
    result = runner.invoke(app, ["simulate", "--temperatures", "10,hot", str(out)])
    assert result.exit_code != 0 and "'hot'" in result.output
    assert not out.exists()


def test_temperatures_and_repeated_sessions_name_sessions(tmp_path: Path) -> None:
    out = tmp_path / "t"
    result = runner.invoke(
        app,
        [
            "simulate",
            "-p",
            "eighteen_position",
            "--temperatures",
            "10,40",
            "--sessions",
            "2",
            "--sample-rate",
            "20",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    names = sorted(p.name for p in (out / "sim-0001").iterdir())
    assert names == [
        "eighteen_position-T10-s1",
        "eighteen_position-T10-s2",
        "eighteen_position-T40-s1",
        "eighteen_position-T40-s2",
    ]
    meta = yaml.safe_load((out / "sim-0001" / names[2] / "session.yaml").read_text())
    assert meta["temperature_setpoint_c"] == 40.0
    temp = pl.read_parquet(out / "sim-0001" / names[2] / "samples.parquet")["temp_c"]
    assert abs(temp.mean() - 40.0) < 0.5


def test_user_protocol_file_is_simulated(tmp_path: Path) -> None:
    path = tmp_path / "two.yaml"
    path.write_text(
        "name: two\nversion: 1\nsteps:\n  - {kind: static, duration_s: 1, gravity: +z}\n"
        "  - {kind: static, duration_s: 1, gravity: -z}\n"
    )
    result = runner.invoke(
        app, ["simulate", "-p", str(path), "--sample-rate", "20", str(tmp_path / "o")]
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "o" / "sim-0001" / "two" / "samples.parquet").is_file()


def test_protocols_list_and_show() -> None:
    result = runner.invoke(app, ["protocols", "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert [r["name"] for r in rows] == protocols.names()
    assert {r["name"]: r["steps"] for r in rows}["paper_tilt_sweep"] == 111
    listing = runner.invoke(app, ["protocols"])
    assert listing.exit_code == 0 and "eighteen_rate" in listing.stdout
    shown = runner.invoke(app, ["protocols", "show", "ferraris"])
    assert shown.exit_code == 0
    assert protocols.parse(shown.stdout, source="<show>") == protocols.get("ferraris")
    bad = runner.invoke(app, ["protocols", "show", "ferari"])
    assert bad.exit_code != 0 and "did you mean ferraris" in bad.output
