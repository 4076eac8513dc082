"""``strapcal registry``, ``strapcal audit`` and ``strapcal export-thermal`` on a real project run.

A two-unit simulated fleet (``benchmarks/fleet/pipeline.yaml`` at a low sample rate, with a
fourth chamber temperature) is run once through the engine; the commands are invoked through the
real Typer app and their output is checked against the stage outputs in the store and against
the temperature model itself.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest
import yaml
from typer.testing import CliRunner

from strapcal import api
from strapcal.cli import app

TEMPLATE = Path(__file__).resolve().parents[1] / "benchmarks" / "fleet" / "pipeline.yaml"
UNITS = ["cli-0001", "cli-0002"]
#: Chamber temperatures of every unit. The simulator dates every session alike, so the latest
#: calibration is the last session id, ``...-T8``: at 8 C, inside the 5..45 C of the earlier ones,
#: which the audit's thermal check can therefore test against.
TEMPS_C = [5.0, 25.0, 45.0, 8.0]

runner = CliRunner()


def _write_project(root: Path, units: list[str], *, edit: Any = None) -> Path:
    doc = yaml.safe_load(TEMPLATE.read_text())
    doc["units"] = units
    doc["params"]["sample_rate_hz"] = 25.0
    doc["stages"]["simulate"]["params"]["temperatures_c"] = list(TEMPS_C)
    if edit is not None:
        edit(doc)
    root.mkdir(parents=True, exist_ok=True)
    (root / "pipeline.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    return root


LIMIT_B_Z = 5.0  # the audit stage's absolute limit on |b_z| (m/s^2 for acc, deg/s for gyr)


def _limits(doc: dict[str, Any]) -> None:
    doc["stages"]["audit"]["params"] = {"abs_limits": {"b_z": LIMIT_B_Z}}


@pytest.fixture(scope="module")
def project(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = _write_project(tmp_path_factory.mktemp("fleet_cli") / "proj", UNITS, edit=_limits)
    report = api.run(project=root, jobs=2, quiet=True)
    assert report.ok, report.failed
    return root


def _stage_table(root: Path, instance: str, output: str) -> pl.DataFrame:
    return pl.read_parquet(api.show(project=root, instance=instance, output=output).path)


def _cli(*args: str) -> Any:
    res = runner.invoke(app, list(args))
    return res


def _json(res: Any) -> list[dict[str, Any]]:
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def test_registry_json_is_the_stage_table_and_filters(project: Path) -> None:
    stored = _stage_table(project, "registry", "registry")
    rows = _json(_cli("registry", "--json", "--project", str(project)))
    assert len(rows) == stored.height > 0
    assert {r["unit"] for r in rows} == set(UNITS)
    # every unit: 12 acc + 12 gyr triad parameters at each of four temperatures
    for unit in UNITS:
        mine = [r for r in rows if r["unit"] == unit]
        assert len(mine) == 2 * 12 * len(TEMPS_C)
        assert {r["method"] for r in mine} == {"triad_lm"}
        assert all(len(r["source_hash"]) == 64 for r in mine)
    one = _json(_cli("registry", "--unit", "cli-0002", "--json", "--project", str(project)))
    assert {r["unit"] for r in one} == {"cli-0002"} and len(one) == 2 * 12 * len(TEMPS_C)
    b_x = _json(
        _cli(
            "registry", "--unit", "cli-0002", "--param", "b_x", "--json", "--project", str(project)
        )
    )
    assert len(b_x) == 2 * len(TEMPS_C) and {r["sensor"] for r in b_x} == {"acc", "gyr"}
    expect = stored.filter((pl.col("unit") == "cli-0002") & (pl.col("parameter") == "b_x"))
    assert sorted(r["value"] for r in b_x) == sorted(expect["value"].to_list())
    # the simulator dates every session 2000-01-01: --since is inclusive
    dates = {r["date"] for r in rows}
    assert dates == {"2000-01-01"}
    assert len(
        _json(_cli("registry", "--since", "2000-01-01", "--json", "--project", str(project)))
    ) == len(rows)
    assert (
        _json(_cli("registry", "--since", "2000-01-02", "--json", "--project", str(project))) == []
    )


def test_registry_table_output_names_the_columns(project: Path) -> None:
    res = _cli("registry", "--unit", "cli-0001", "--param", "dS_z", "--project", str(project))
    assert res.exit_code == 0, res.output
    for word in ("unit", "session", "parameter", "cli-0001", "dS_z", "eighteen_position-T45"):
        assert word in res.stdout


def test_audit_json_matches_the_audit_stage(project: Path) -> None:
    stored = _stage_table(project, "audit", "audit")
    rows = _json(_cli("audit", "--json", "--project", str(project)))
    assert len(rows) == stored.height > 0
    key = ("unit", "sensor", "parameter", "check")
    got = {tuple(r[k] for k in key): r for r in rows}
    for r in stored.iter_rows(named=True):
        g = got[tuple(r[k] for k in key)]
        assert g["flagged"] == r["flagged"]
        assert (g["z"] is None and r["z"] is None) or math.isclose(g["z"], r["z"], rel_tol=1e-12)
    # each unit's latest calibration is checked against the temperature model of its earlier
    # sessions (not the stored model, which was fitted on the latest one too)
    thermal = [r for r in rows if r["check"] == "thermal"]
    assert {r["unit"] for r in thermal} == set(UNITS)
    assert {r["session"] for r in thermal} == {"eighteen_position-T8", "eighteen_rate-T8"}
    tested = [r for r in thermal if r["family"] is not None]
    assert tested and all(r["z"] is not None for r in tested)
    where = "of the unit's 3 earlier sessions at 3 temperatures, 5.0..45.0 C, at 8.0 C"
    assert all(where in r["reason"] for r in tested)
    # sessions at four different temperatures (8 C is 3 C from 5 C) are no history of each other
    assert not [r for r in rows if r["check"] == "history"]
    one = _json(_cli("audit", "--unit", "cli-0002", "--json", "--project", str(project)))
    assert one and {r["unit"] for r in one} == {"cli-0002"}
    flagged = _json(_cli("audit", "--flagged", "--json", "--project", str(project)))
    assert all(r["flagged"] for r in flagged)
    assert len(flagged) == sum(r["flagged"] for r in rows)


def test_audit_takes_the_projects_limits(project: Path) -> None:
    rows = _json(_cli("audit", "--json", "--project", str(project)))
    limit = [r for r in rows if r["check"] == "limit"]
    # one limit row per unit and sensor, on b_z only
    assert {(r["unit"], r["sensor"], r["parameter"]) for r in limit} == {
        (u, s, "b_z") for u in UNITS for s in ("acc", "gyr")
    }
    for r in limit:
        assert r["reference"] == LIMIT_B_Z
        assert r["flagged"] == (abs(r["value"]) > LIMIT_B_Z)
    # --alpha overrides the project's per-unit false-alarm probability; the limits stay
    loose = _json(_cli("audit", "--alpha", "0.5", "--json", "--project", str(project)))
    assert {r["alpha"] for r in loose} == {0.5}
    keys = ("unit", "sensor", "parameter", "value", "reference", "flagged", "reason")

    def lim(rs: list[dict[str, Any]]) -> list[tuple[Any, ...]]:
        return [tuple(r[k] for k in keys) for r in rs if r["check"] == "limit"]

    assert lim(loose) == lim(limit)


def test_audit_json_shows_each_units_verdict(project: Path) -> None:
    rows = _json(_cli("audit", "--json", "--project", str(project)))
    for unit in UNITS:
        mine = [r for r in rows if r["unit"] == unit]
        # one verdict per unit, repeated on each of its rows
        assert len({(r["unit_drift"], r["unit_p"], r["n_families"]) for r in mine}) == 1
        thermal = [r for r in mine if r["check"] == "thermal" and r["family"] is not None]
        # thermal check only (no history at one temperature): 4 acc + 3 gyr families
        assert mine[0]["n_families"] == len({(r["sensor"], r["family"]) for r in thermal}) == 7
        assert mine[0]["alpha"] == 0.01
        assert mine[0]["unit_drift"] == any(r["flagged"] for r in thermal)
    verdicts = _json(_cli("audit", "--units", "--json", "--project", str(project)))
    assert [v["unit"] for v in verdicts] == UNITS
    for v in verdicts:
        row = next(r for r in rows if r["unit"] == v["unit"])
        assert v["drift"] == row["unit_drift"] and v["unit_p"] == row["unit_p"]
    # today's temperature far from the latest calibration's (8 C): the earlier sessions' model
    # at 45 C is far from the latest biases, and every unit is flagged with its bias families
    hot = _json(
        _cli("audit", "--units", "--temperature", "45", "--json", "--project", str(project))
    )
    assert all(v["drift"] for v in hot)
    assert all("triad_lm biases (thermal" in v["families"] for v in hot)
    table = _cli("audit", "--temperature", "45", "--project", str(project))
    assert table.exit_code == 0 and "drifted: unit p" in table.stdout
    # beyond the earlier sessions' temperatures the model is not extrapolated: nothing tested
    cold = _json(_cli("audit", "--temperature", "-20", "--json", "--project", str(project)))
    cold_thermal = [r for r in cold if r["check"] == "thermal"]
    assert cold_thermal and all(r["z"] is None and r["family"] is None for r in cold_thermal)
    assert all(
        r["reason"].startswith("not tested: -20.0 C is outside the temperatures of the unit's 3")
        for r in cold_thermal
    )
    assert {r["n_families"] for r in cold} == {0} and not any(r["unit_drift"] for r in cold)


def test_audit_alpha_is_validated(project: Path) -> None:
    for bad in ("0", "1", "-0.2"):
        res = _cli("audit", "--alpha", bad, "--project", str(project))
        assert res.exit_code == 2
        assert "--alpha" in res.output and "strictly between 0 and 1" in res.output
    res = _cli("audit", "--k", "3", "--project", str(project))
    assert res.exit_code == 2 and "No such option" in res.output


def _model_rows(project: Path, unit: str) -> dict[tuple[str, str], dict[str, Any]]:
    thermal = _stage_table(project, f"thermal@{unit}", "thermal")
    return {
        (r["sensor"], r["parameter"]): r
        for r in thermal.filter(pl.col("direction") == "all").iter_rows(named=True)
    }


def _bias(model: dict[tuple[str, str], dict[str, Any]], sensor: str, axis: str, t: float) -> float:
    r = model[(sensor, f"b_{axis}")]
    value = float(np.polynomial.polynomial.polyval(t - r["t_ref_c"], r["coef"]))
    return value * (math.pi / 180.0 if sensor == "gyr" else 1.0)  # PX4/ArduPilot: rad/s


def test_export_thermal_px4_is_minus_the_bias_model(project: Path, tmp_path: Path) -> None:
    out = tmp_path / "cli-0001.params"
    res = _cli(
        "export-thermal", "cli-0001", "--format", "px4", "--device-id", "2490378",
        "-o", str(out), "--project", str(project),
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    params: dict[str, float] = {}
    for line in out.read_text().splitlines():
        if line.startswith("#"):
            continue
        _vid, _cid, name, value, _kind = line.split("\t")
        params[name] = float(value)
    model = _model_rows(project, "cli-0001")
    assert params["TC_A_ENABLE"] == 1 and params["TC_G_ENABLE"] == 1
    assert params["TC_A0_ID"] == 2490378 and params["TC_G0_ID"] == 2490378
    for letter, sensor in (("A", "acc"), ("G", "gyr")):
        assert params[f"TC_{letter}0_TREF"] == pytest.approx(25.0)
        assert params[f"TC_{letter}0_TMIN"] == pytest.approx(5.0, abs=0.1)
        assert params[f"TC_{letter}0_TMAX"] == pytest.approx(45.0, abs=0.1)
        for j, axis in enumerate("xyz"):
            for t in (5.0, 17.0, 33.0, 45.0):
                dt = t - 25.0
                offset = sum(params[f"TC_{letter}0_X{k}_{j}"] * dt**k for k in range(4))
                assert offset == pytest.approx(-_bias(model, sensor, axis, t), rel=1e-6, abs=1e-9)


def test_export_thermal_ardupilot_is_the_bias_change_from_35_c(project: Path) -> None:
    res = _cli("export-thermal", "cli-0002", "--format", "ardupilot", "--project", str(project))
    assert res.exit_code == 0, res.output
    params = dict(
        line.split(",", 1) for line in res.stdout.splitlines() if line and not line.startswith("#")
    )
    model = _model_rows(project, "cli-0002")
    assert params["INS_TCAL1_ENABLE"] == "1"
    assert float(params["INS_TCAL1_TMIN"]) == pytest.approx(5.0, abs=0.1)
    for tag, sensor in (("ACC", "acc"), ("GYR", "gyr")):
        for axis in "xyz":
            c = [float(params[f"INS_TCAL1_{tag}{k}_{axis.upper()}"]) for k in (1, 2, 3)]
            for t in (5.0, 20.0, 45.0):
                dt = t - 35.0
                corr = sum(ck * dt ** (k + 1) for k, ck in enumerate(c)) * 1e-6
                want = -(_bias(model, sensor, axis, t) - _bias(model, sensor, axis, 35.0))
                assert corr == pytest.approx(want, rel=1e-4, abs=2e-6)


def test_export_thermal_errors_are_one_line(project: Path) -> None:
    res = _cli("export-thermal", "cli-0001", "--format", "betaflight", "--project", str(project))
    assert res.exit_code != 0 and "use px4 or ardupilot" in res.output
    res = _cli("export-thermal", "nope", "--format", "px4", "--project", str(project))
    assert res.exit_code != 0
    assert "'nope' has no temperature model" in res.output and "cli-0001" in res.output


def test_commands_before_a_run_say_what_to_run(tmp_path: Path) -> None:
    root = _write_project(tmp_path / "fresh", ["cli-0009"])
    res = _cli("registry", "--project", str(root))
    assert res.exit_code != 0 and "strapcal run registry" in res.output
    assert not (root / "stages").exists()


def test_contradicting_registry_rows_are_refused_naming_both_sources(
    project: Path, tmp_path: Path
) -> None:
    def bind_twice(doc: dict[str, Any]) -> None:
        doc["stages"]["registry"]["deps"]["axis_coefficients"] = "acc_triad.coefficients"

    root = tmp_path / "twice"
    shutil.copytree(project, root)
    _write_project(root, UNITS, edit=lambda doc: (_limits(doc), bind_twice(doc)))
    report = api.run(project=root, jobs=1, quiet=True, keep_going=True)
    assert set(report.failed) == {"registry"}
    msg = report.failed["registry"]
    assert "acc_coefficients and axis_coefficients" in msg
    assert "cli-0001" in msg and "each calibration may come from one source only" in msg
    assert "audit" in report.skipped  # it reads the registry
    # with --keep-going the fleet report still runs, without the registry and the audit
    assert "fleet_report" in report.executed
    # the per-unit stages were reused from the cache, nothing of them recomputed
    assert not [i for i in report.executed if "@" in i]


def test_audit_with_nothing_to_compare_says_so(tmp_path: Path) -> None:
    """One unit calibrated once (the example project): no history, no limits, no fleet."""
    root = tmp_path / "example"
    api.init_project(path=root, example=True)
    assert api.run(project=root, jobs=1, quiet=True).ok
    res = _cli("audit", "--project", str(root))
    assert res.exit_code == 0, res.output
    assert res.stdout.startswith("nothing to audit: no coefficient has earlier sessions")
    assert "1 unit(s), at most 1 calibration(s) of any coefficient" in res.stdout
    res = _cli("audit", "--flagged", "--project", str(root))
    assert res.exit_code == 0 and res.stdout.strip() == "no unit flagged"
    res = _cli("audit", "--json", "--project", str(root))
    assert res.exit_code == 0 and json.loads(res.stdout) == []
