"""No orphans: a ``kill -9`` of the ``strapcal run`` driver leaves no process of that run alive.

The driver runs in a session of its own, so every process it started (workers, the forkserver, the
resource tracker, dask's worker processes) keeps that session id even once re-parented to PID 1:
the test asks the kernel for every process of the session, not only for the children it saw.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import psutil
import pytest

from engine_plugins.projects import make_project, session_processes

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="the parent-death signal is Linux only"
)

UNITS = ("u1", "u2", "u3", "u4")

#: A stage that says when a worker is inside it (a file named after the unit in params.marks),
#: then sleeps long enough that the driver is killed while both workers are busy.
HOLD_PLUGIN = """\
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import polars as pl

from strapcal.pipeline.registry import StageContext, Table, stage

READINGS = {"unit": pl.String(), "name": pl.String(), "value": pl.Float64()}


@dataclass(frozen=True)
class HoldParams:
    marks: str = ""


@stage("hold.wait", params=HoldParams, inputs=("readings",), outputs={"readings": Table(READINGS)})
def wait(ctx: StageContext, params: HoldParams) -> dict[str, pl.DataFrame]:
    (Path(params.marks) / str(ctx.unit)).touch()
    time.sleep(120)
    return {"readings": ctx.table("readings")}
"""


def _cmdlines(procs: list[psutil.Process]) -> list[str]:
    lines = []
    for p in procs:
        try:
            lines.append(f"{p.pid} (parent {p.ppid()}): {' '.join(p.cmdline())[:120]}")
        except psutil.NoSuchProcess:
            continue
    return lines


def _kill_driver_and_wait(
    tmp_path: Path, executor: str, started: Callable[[psutil.Process], bool]
) -> list[str]:
    """Start ``strapcal run -j 2 --executor EXECUTOR``, wait until ``started(driver)`` and two workers are
    inside a task, kill -9 the driver; return the processes of its session still alive 5 s later (killing them afterwards)."""
    marks = tmp_path / "marks"
    marks.mkdir()
    hold = (
        "  hold:\n    uses: hold.wait\n    deps: {readings: scaled.readings}\n"
        f"    params: {{marks: '{marks}'}}\n"
    )
    root = make_project(tmp_path, units=UNITS, extra_stages=hold, extra_plugins=", hold.py")
    (root / "hold.py").write_text(HOLD_PLUGIN)
    cmd = [sys.executable, "-c", "from strapcal.cli import main; main()", "run", "-q"]
    proc = subprocess.Popen(
        [*cmd, "-j", "2", "--executor", executor, "--project", str(root)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    driver = psutil.Process(proc.pid)
    try:
        deadline = time.monotonic() + 120
        while not (started(driver) and len(list(marks.iterdir())) >= 2):
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert time.monotonic() < deadline, "the run's workers never started"
            time.sleep(0.1)
        assert len(session_processes(proc.pid)) >= 3  # the driver and at least its two workers
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 5.0
        while session_processes(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        return _cmdlines(session_processes(proc.pid))
    finally:
        for p in session_processes(proc.pid):
            p.kill()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stderr:
            proc.stderr.close()


def _descendants(driver: psutil.Process) -> list[psutil.Process]:
    try:
        return driver.children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def test_kill_9_of_the_driver_ends_the_process_pool(tmp_path: Path) -> None:
    def busy(driver: psutil.Process) -> bool:
        # two workers forked by the forkserver (grandchildren of the driver), plus the server and
        # the resource tracker
        kids = _descendants(driver)
        workers = [p for p in kids if p.ppid() != driver.pid]
        tracker = [p for p in kids if "resource_tracker" in " ".join(p.cmdline())]
        return len(workers) >= 2 and len(tracker) == 1

    left = _kill_driver_and_wait(tmp_path, "processes", busy)
    assert left == [], "left alive 5 s after kill -9 of the driver:\n" + "\n".join(left)


def test_kill_9_of_the_driver_ends_the_dask_local_cluster(tmp_path: Path) -> None:
    pytest.importorskip("distributed")

    def busy(driver: psutil.Process) -> bool:
        kids = _descendants(driver)
        return len([p for p in kids if "spawn_main" in " ".join(p.cmdline())]) >= 2

    left = _kill_driver_and_wait(tmp_path, "dask", busy)
    assert left == [], "left alive 5 s after kill -9 of the driver:\n" + "\n".join(left)


PDEATHSIG = """\
import ctypes, os, sys
from strapcal.pipeline.worker import die_with_parent
parent = {parent}
if parent is not None:
    die_with_parent(parent)
sig = ctypes.c_int(-1)
ctypes.CDLL(None).prctl(2, ctypes.byref(sig), 0, 0, 0)  # PR_GET_PDEATHSIG
print(sig.value, os.environ.get("STRAPCAL_DRIVER_PID"))
"""


def _pdeathsig(parent: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    code = PDEATHSIG.format(parent=parent)
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {})},
    )


def test_parent_death_signal_is_set_and_a_lost_parent_means_exit() -> None:
    here = _pdeathsig("os.getppid()")
    assert (here.returncode, here.stdout.split()[0]) == (0, str(int(signal.SIGKILL))), here.stderr
    # the parent the process should have is not its parent any more: it must not run on
    gone = _pdeathsig("os.getppid() + 100000")
    assert (gone.returncode, gone.stdout) == (1, ""), gone.stderr


def test_only_the_process_started_by_the_named_driver_ties_itself_to_it() -> None:
    # what the forkserver does on import: its parent is the driver named in the environment
    me = str(os.getpid())
    server = _pdeathsig("None", env={"STRAPCAL_DRIVER_PID": me})
    assert server.returncode == 0 and server.stdout.split() == ["9", "None"], server.stderr
    # anywhere else (a driver importing the module, whose parent is not the named pid): nothing
    other = str(os.getpid() + 1)
    res = _pdeathsig("None", env={"STRAPCAL_DRIVER_PID": other})
    assert res.returncode == 0 and res.stdout.split() == ["0", other], res.stderr
