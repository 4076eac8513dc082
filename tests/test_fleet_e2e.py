"""A simulated fleet through the whole pipeline, on the process executor and on a real dask cluster.

Six units of the ``paper`` preset, each recorded in the 18-position and 18-rate protocols at three
chamber temperatures (``benchmarks/fleet/pipeline.yaml`` at 25 Hz): simulate -> segment -> triad
fits -> temperature model -> unit reports -> registry -> audit -> fleet report.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import polars as pl
import pytest
import yaml

from bench_modules import load_benchmark
from strapcal import api
from strapcal.models import ACC_PARAMS, GYR_PARAMS
from strapcal.sim import draw_unit, get_preset

REPO = Path(__file__).resolve().parents[1]
TEMPLATE = REPO / "benchmarks" / "fleet" / "pipeline.yaml"
UNITS = [f"fleet-{i:04d}" for i in range(1, 7)]
BAD = "fleet-0004"
SEED = 11  # params.seed of the template

FAULT_PLUGIN = '''\
"""Fault injection: non-finite accelerometer samples for the listed units."""

from __future__ import annotations

from dataclasses import dataclass

import polars as pl

from strapcal.pipeline.registry import StageContext, Table, stage
from strapcal.schemas import SAMPLES


@dataclass(frozen=True)
class CorruptParams:
    """``units``: the units whose acc_x channel becomes NaN."""

    units: tuple[str, ...] = ()


@stage("fault.corrupt", params=CorruptParams, inputs=("samples",), outputs={"samples": Table(SAMPLES)})
def corrupt(ctx: StageContext, params: CorruptParams) -> dict[str, pl.DataFrame]:
    """The samples unchanged, or with acc_x NaN for the listed units."""
    samples = ctx.table("samples")
    if ctx.unit in params.units:
        samples = samples.with_columns(pl.lit(float("nan")).alias("acc_x"))
    return {"samples": samples}
'''


def _write_project(root: Path, *, edit: Any = None) -> Path:
    doc = yaml.safe_load(TEMPLATE.read_text())
    doc["units"] = list(UNITS)
    doc["params"]["sample_rate_hz"] = 25.0
    if edit is not None:
        edit(doc)
    root.mkdir(parents=True, exist_ok=True)
    (root / "pipeline.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    return root


def _strapcal(*args: str) -> dict[str, Any]:
    res = subprocess.run(
        [sys.executable, "-c", "from strapcal.cli import main; main()", *args, "--json", "-q"],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert res.stdout.strip(), res.stderr
    out: dict[str, Any] = json.loads(res.stdout)
    out["_rc"] = res.returncode
    out["_stderr"] = res.stderr
    return out


def _files(root: Path) -> dict[str, bytes]:
    """Every output byte of a project: the store, the published reports and the lock."""
    out = {"pipeline.lock": (root / "pipeline.lock").read_bytes()}
    for sub in ("stages", "reports"):
        for f in sorted((root / sub).rglob("*")):
            if f.is_file():
                out[f.relative_to(root).as_posix()] = f.read_bytes()
    return out


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    root = _write_project(tmp_path_factory.mktemp("fleet") / "processes")
    report = _strapcal("run", "-C", str(root), "-j", "2", "--executor", "processes")
    assert report["_rc"] == 0 and report["ok"], report
    return root, report


def _table(root: Path, instance: str, output: str) -> pl.DataFrame:
    return pl.read_parquet(api.show(project=root, instance=instance, output=output).path)


def test_every_stage_of_every_unit_runs_and_publishes(fleet: tuple[Path, dict[str, Any]]) -> None:
    root, report = fleet
    per_unit = ("simulate", "segment", "acc_triad", "gyr_triad", "thermal", "report")
    expected = {f"{s}@{u}" for s in per_unit for u in UNITS} | {"registry", "audit", "fleet_report"}
    assert set(report["executed"]) == expected and not report["failed"]
    assert set(report["published"]) == {f"reports/{u}.html" for u in UNITS} | {"reports/fleet.html"}
    fleet_html = (root / "reports" / "fleet.html").read_text()
    for u in UNITS:
        assert u in fleet_html
        assert "Temperature model" in (root / "reports" / f"{u}.html").read_text()


def test_each_unit_gets_a_temperature_model_over_its_three_temperatures(
    fleet: tuple[Path, dict[str, Any]],
) -> None:
    root, _ = fleet
    for u in UNITS:
        status = _table(root, f"thermal@{u}", "status").row(0, named=True)
        assert status["status"] == "fitted" and status["n_temperatures"] == 3, status
        thermal = _table(root, f"thermal@{u}", "thermal")
        # every triad parameter: the vector-residual gyro fit (gravity from the accelerometer
        # fit nearest in temperature) resolves all six gyro angles
        acc = set(thermal.filter(pl.col("sensor") == "acc")["parameter"])
        gyr = set(thermal.filter(pl.col("sensor") == "gyr")["parameter"])
        assert acc == set(ACC_PARAMS)
        assert gyr == set(GYR_PARAMS)
        assert thermal.height == 24


def test_fleet_thermal_slopes_match_the_simulated_units(
    fleet: tuple[Path, dict[str, Any]],
) -> None:
    # At 5, 25 and 45 C (dT = -20, 0, 20 about t_ref = 25 C) a least-squares line through a
    # quadratic truth p0 + p1 dT + p2 dT^2 has slope exactly p1 and intercept p0 + p2 mean(dT^2)
    # (a constant: that intercept too); the stated se covers the quadratic's residual (the
    # covariance is inflated by chi2/dof).
    root, _ = fleet
    ts = load_benchmark("thermal_sim")
    mean_dt2 = (20.0**2 + 0.0 + 20.0**2) / 3.0
    z: dict[str, list[float]] = {"acc": [], "gyr": []}
    for u in UNITS:
        truth = draw_unit(get_preset("paper"), unit=u, seed=SEED)
        thermal = _table(root, f"thermal@{u}", "thermal").filter(
            (pl.col("direction") == "all") & pl.col("parameter").is_in(["b_x", "b_y", "b_z"])
        )
        assert thermal.height == 6
        for r in thermal.iter_rows(named=True):
            p0, p1, p2 = ts.nominal_truth_polynomials(truth, sensor=r["sensor"])[r["parameter"]]
            assert r["order"] in (0, 1)  # three temperatures: at most a line with a dof left
            if r["sensor"] == "acc":
                assert r["order"] == 1  # accelerometer bias drifts are tens of sigma
            z[r["sensor"]].append((r["coef"][0] - (p0 + p2 * mean_dt2)) / r["coef_se"][0])
            if r["order"] == 1:
                z[r["sensor"]].append((r["coef"][1] - p1) / r["coef_se"][1])
    for sensor, zs in z.items():
        assert len(zs) >= 18
        assert max(abs(v) for v in zs) < 4.0, (sensor, zs)
        assert sum(abs(v) <= 1.96 for v in zs) >= 0.8 * len(zs), (sensor, zs)


def test_registry_and_audit_cover_the_fleet(fleet: tuple[Path, dict[str, Any]]) -> None:
    root, _ = fleet
    reg = _table(root, "registry", "registry")
    assert reg.height == len(UNITS) * 2 * 12 * 3
    assert reg.select("unit", "session", "sensor", "method", "parameter").is_unique().all()
    audit = _table(root, "audit", "audit")
    thermal_checks = audit.filter(pl.col("check") == "thermal")
    assert set(thermal_checks["unit"]) == set(UNITS)
    fleet_checks = audit.filter(pl.col("check") == "fleet")
    # six units: a robust z per resolved parameter (12 acc + 9 gyr) and unit
    assert fleet_checks.group_by("unit").len()["len"].to_list() == [24] * len(UNITS)


def test_dask_local_cluster_gives_byte_identical_outputs_and_lock(
    fleet: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    distributed = pytest.importorskip("distributed")
    root, _ = fleet
    other = _write_project(tmp_path / "dask")
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        report = _strapcal("run", "-C", str(other), "--executor", "dask", "--address", address)
        with distributed.Client(cluster) as client:
            workers = client.scheduler_info()["workers"]
    assert report["_rc"] == 0 and report["ok"], report
    assert len(workers) == 2
    assert len(report["executed"]) == len(UNITS) * 6 + 3
    a, b = _files(root), _files(other)
    assert sorted(a) == sorted(b)
    differ = [k for k in a if a[k] != b[k]]
    assert not differ, differ


def _with_fault(doc: dict[str, Any]) -> None:
    doc["plugins"] = ["fault.py"]
    stages = doc["stages"]
    stages["corrupt"] = {
        "uses": "fault.corrupt",
        "foreach": "units",
        "deps": {"samples": "simulate.samples"},
        "params": {"units": [BAD]},
    }
    stages["segment"]["deps"]["samples"] = "corrupt.samples"


@pytest.fixture(scope="module")
def failing(fleet: tuple[Path, dict[str, Any]], tmp_path_factory: pytest.TempPathFactory) -> Any:
    root, _ = fleet
    dst = tmp_path_factory.mktemp("failing") / "proj"
    dst.mkdir()
    # the cache of the clean run, without its lock and published reports
    shutil.copytree(root / "stages", dst / "stages")
    shutil.copytree(root / ".strapcal", dst / ".strapcal")
    _write_project(dst, edit=_with_fault)
    (dst / "fault.py").write_text(FAULT_PLUGIN)
    return dst, _strapcal("run", "-C", str(dst), "-j", "2", "--keep-going")


def test_keep_going_reports_the_other_units_and_the_failure(failing: Any) -> None:
    dst, report = failing
    assert report["_rc"] != 0 and not report["ok"]
    assert set(report["failed"]) == {f"segment@{BAD}"}
    error = report["failed"][f"segment@{BAD}"]
    assert "acc_x has null or non-finite values" in error
    for u in UNITS:
        assert (dst / "reports" / f"{u}.html").is_file()
    for s in ("acc_triad", "gyr_triad", "thermal"):
        assert f"{s}@{BAD}" in report["skipped"]
    # the healthy units' segments come from the clean run's cache (same samples, same key)
    assert not [i for i in report["executed"] if i.startswith("segment@")]
    # the failing unit's report and the fleet report name the failed stage and its error
    bad_html = (dst / "reports" / f"{BAD}.html").read_text()
    assert "segment" in bad_html and "acc_x has null or non-finite values" in bad_html
    fleet_html = (dst / "reports" / "fleet.html").read_text()
    assert f"{BAD}/eighteen_position-T25: samples.acc_x has null" in fleet_html
    for u in UNITS:
        assert u in fleet_html
    # the collect stages ran over the five healthy units
    reg = _table(dst, "registry", "registry")
    assert set(reg["unit"]) == set(UNITS) - {BAD}
