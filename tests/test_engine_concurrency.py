"""Robustness of the engine: kill -9 mid-run, concurrent runs, the dask executor."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

import strapcal.api as api
from engine_plugins.projects import make_project, run_json, snapshot

SLOW = (
    "  slow:\n    uses: toy.sleep\n    deps: {readings: scaled.readings}\n"
    "    params: {seconds: SECONDS}\n"
)
UNITS = ("u1", "u2", "u3", "u4", "u5", "u6")


def _slow_project(parent: Path, name: str, seconds: float) -> Path:
    return make_project(
        parent, name=name, units=UNITS, extra_stages=SLOW.replace("SECONDS", str(seconds))
    )


def _popen_run(root: Path, *args: str) -> subprocess.Popen[str]:
    cmd = [
        sys.executable,
        "-c",
        "from strapcal.cli import main; main()",
        "run",
        "-q",
        "--json",
        *args,
    ]
    return subprocess.Popen(
        [*cmd, "--project", str(root)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _wait_for(cond, timeout: float = 60.0) -> None:  # type: ignore[no-untyped-def]
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError("timed out waiting")
        time.sleep(0.05)


def _results(root: Path) -> dict[str, bytes]:
    return {
        k: v
        for k, v in snapshot(root).items()
        if k.startswith(("stages/", "reports/")) or k == "pipeline.lock"
    }


def test_kill_9_mid_run_then_rerun_is_consistent(tmp_path: Path) -> None:
    root = _slow_project(tmp_path, "killed", 1.0)
    proc = _popen_run(root, "-j", "2")
    runs = root / ".strapcal" / "runs"
    _wait_for(lambda: runs.is_dir() and len(list(runs.glob("*.json"))) >= 8)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (root / "pipeline.lock").exists()  # the lock is only written at the end
    # leave a half-written object behind, as a crash inside a write would
    junk = root / "stages" / "slow" / "00" / ".tmp-00aa.parquet.x"
    junk.parent.mkdir(parents=True, exist_ok=True)
    junk.write_bytes(b"partial")
    rep = run_json(root, "-j", "2")
    assert rep["cached"], "work finished before the kill must be reused"
    assert {f"slow@{u}" for u in UNITS} <= set(rep["executed"]) | set(rep["cached"])
    lock = yaml.safe_load((root / "pipeline.lock").read_text())
    assert len(lock["instances"]) == 4 * len(UNITS) + 1
    fresh = _slow_project(tmp_path, "fresh", 1.0)
    run_json(fresh, "-j", "2")
    # the killed run's marker made the rerun remove leftover temp files (the workers' and ours)
    assert not junk.exists() and not list((root / "stages").rglob(".tmp-*"))
    assert not (root / ".strapcal" / "run-in-progress").exists()
    assert _results(root) == _results(fresh)


def test_two_concurrent_runs_wait_and_agree(tmp_path: Path) -> None:
    root = _slow_project(tmp_path, "shared", 0.3)
    first = _popen_run(root, "-j", "2")
    lockfile = root / ".strapcal" / "lock"
    _wait_for(lambda: lockfile.is_file() and lockfile.read_text().strip() != "")
    second = _popen_run(root, "-j", "2")
    out1, err1 = first.communicate(timeout=180)
    out2, err2 = second.communicate(timeout=180)
    assert first.returncode == 0 and second.returncode == 0, (err1, err2)
    assert f"waiting for another strapcal run (pid {first.pid}) ..." in err2
    import json

    rep1, rep2 = json.loads(out1), json.loads(out2)
    assert len(rep1["executed"]) == 4 * len(UNITS) + 1
    assert rep2["executed"] == [] and len(rep2["cached"]) == 4 * len(UNITS) + 1
    lock = yaml.safe_load((root / "pipeline.lock").read_text())
    assert len(lock["instances"]) == 4 * len(UNITS) + 1


def test_dask_local_cluster_matches_process_pool(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    a = make_project(tmp_path, name="dask")
    b = make_project(tmp_path, name="procs")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        rep = api.run(project=a, executor="dask", address=cluster.scheduler_address, quiet=True)
        assert rep.ok, rep.failed
        with distributed.Client(cluster) as client:
            # the work really ran on the cluster's worker processes
            pids = set(client.run(os.getpid).values())
            assert os.getpid() not in pids and len(pids) == 2
    rep_b = api.run(project=b, executor="processes", jobs=2, quiet=True)
    assert rep_b.ok and set(rep.executed) == set(rep_b.executed)
    assert _results(a) == _results(b)


def test_process_workers_run_single_threaded_and_leave_the_driver_env_alone(
    tmp_path: Path,
) -> None:
    """Each worker pins the numerical libraries' pools to one thread (no oversubscription with
    -j workers, results independent of thread counts); the driver's environment is untouched."""
    import shutil

    import polars as pl

    from engine_plugins.projects import PLUGIN_DIR

    root = tmp_path / "probe"
    (root / "datasets" / "u1").mkdir(parents=True)
    shutil.copy(PLUGIN_DIR / "probe.py", root / "probe.py")
    (root / "pipeline.yaml").write_text(
        "schema: 1\nproject: probe\nunits: [u1, u2]\nplugins: [probe.py]\n"
        "stages:\n  probe:\n    uses: probe.threads\n    foreach: units\n"
    )
    before = {k: os.environ.get(k) for k in ("POLARS_MAX_THREADS", "OMP_NUM_THREADS")}
    rep = api.run(project=root, jobs=2, executor="processes", quiet=True)
    assert rep.ok, rep.failed
    assert {k: os.environ.get(k) for k in before} == before
    for unit in ("u1", "u2"):
        res = api.show(project=root, instance=f"probe@{unit}", output="threads")
        assert pl.read_parquet(res.path)["polars"].to_list() == [1]
