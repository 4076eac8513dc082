"""Fault injection: ``kill -9`` of the ``strapcal run`` driver at seeded points, then a rerun.

Every point starts from a fresh copy of a project in its pre-run state and kills the driver (run
in a session of its own, ``-j 2`` on the process pool) at a seeded point; within 5 s no process of
that session may be left. A plain ``strapcal run`` must then complete, and the project (every file
outside ``.strapcal/``: stages/, reports/, pipeline.lock, and no ``.tmp-*`` anywhere) must be
byte-identical to a reference copy that ran to completion without a kill.

Pre-run states alternate between two variants of each project:

* ``fresh``: datasets and pipeline.yaml, never run;
* ``update``: the project ran once, then an input changed, so the killed run is part-way through
  an update (stages/, reports/ and the lock on disk are the previous run's). On the default
  pipeline the site gravity param changes (every fit, report and calibration file reruns); on the
  toy pipeline one unit's session data does.

Kill points are keyed on observable progress, not on wall-clock delays: a delay drawn over a clean
run's duration lands mostly inside long fits and rarely in the short final phase that publishes
the reports and writes pipeline.lock, and it shifts with the machine's load. The test polls the
project and kills when the k-th new file (a new inode, so a temp file counts as soon as it is
created) appears in one of four places, the kind taking turns over the points and k drawn by the
seeded generator over what the reference run wrote there:

* ``records``: run records under .strapcal/runs/ (k = 0: as soon as the run's marker exists);
* ``objects``: stage outputs under stages/ (written by the workers);
* ``publish``: published copies under reports/ (the final phase);
* ``lock``: pipeline.lock replaced (the driver still has the run records' index, the stat
  cache and the run's marker to write); a kill while the lock's temp file is being written is
  a test of its own.

Part of the points use the real default pipeline of ``strapcal init`` on ``strapcal simulate``
data (what users run); the rest a toy plugin pipeline, which is cheaper.

A disk-full run on a small tmpfs checks that a run that cannot write changes nothing and that a
rerun with room completes to the same bytes as a clean run.
"""

from __future__ import annotations

import hashlib
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from engine_plugins.projects import cli, make_project, session_processes

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="the parent-death signal is Linux only"
)

STATE = ".strapcal"
MARKER = "run-in-progress"
KINDS = ("records", "objects", "publish", "lock")
RUN = ("run", "-q", "-j", "2")
#: the update of the default pipeline: every fit calibrates against another gravity
SITE = "params: {site: {gravity: 9.8123}}"

#: a short sleep after scaling spreads the toy run over more than a few milliseconds
SLOW = (
    "  slow:\n    uses: toy.sleep\n    deps: {readings: scaled.readings}\n"
    "    params: {seconds: 0.05}\n"
)


# ---------------------------------------------------------------------------------- projects
def _copy(src: Path, dest: Path) -> Path:
    shutil.copytree(src, dest, symlinks=True)
    return dest


def _run(root: Path, what: str) -> None:
    proc = cli(root, *RUN)
    assert proc.returncode == 0, f"{what}: {proc.stderr}"


def _tree(root: Path) -> dict[str, str]:
    """sha256 of every file of the project outside .strapcal/ (relative posix path -> digest)."""
    out = {}
    for dirpath, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if not (dirpath == str(root) and d == STATE)]
        for name in files:
            p = Path(dirpath, name)
            out[p.relative_to(root).as_posix()] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _records(root: Path) -> set[str]:
    runs = root / STATE / "runs"
    return set(os.listdir(runs)) if runs.is_dir() else set()


@dataclass(frozen=True)
class Variant:
    """A pre-run state and the reference it reaches when run to completion."""

    name: str
    base: Path
    ref: Path
    reference: dict[str, str]  # _tree(ref)
    totals: dict[str, int]  # what the reference run wrote, per kill-point kind


def _variant(name: str, base: Path, ref_parent: Path) -> Variant:
    ref = _copy(base, ref_parent / f"{name}-ref")
    _run(ref, f"reference run of {name}")
    before, after = _tree(base), _tree(ref)
    new = {p for p in after if before.get(p) != after[p]}
    totals = {
        "records": len(_records(ref) - _records(base)),
        "objects": sum(p.startswith("stages/") for p in new),
        "publish": sum(p.startswith("reports/") for p in new),
        "lock": 1,
    }
    assert all(totals.values()), (name, totals)
    assert not any(Path(p).name.startswith(".tmp-") for p in after), name
    return Variant(name, base, ref, after, totals)


@pytest.fixture(scope="module")
def variants(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Variant]:
    parent = tmp_path_factory.mktemp("fault")
    out = {}
    # the default pipeline on simulated data
    real = parent / "real"
    assert cli(None, "init", str(real)).returncode == 0
    sim = cli(None, "simulate", "--units", "3", "--seed", "3", str(real / "datasets"))
    assert sim.returncode == 0, sim.stderr
    out["real-fresh"] = _variant("real-fresh", real, parent)
    update = _copy(out["real-fresh"].ref, parent / "real-update")
    text = (update / "pipeline.yaml").read_text()
    assert "\nparams: {}\n" in text
    (update / "pipeline.yaml").write_text(text.replace("\nparams: {}\n", f"\n{SITE}\n"))
    out["real-update"] = _variant("real-update", update, parent)
    # a toy plugin pipeline
    toy = make_project(parent, name="toy", extra_stages=SLOW)
    out["toy-fresh"] = _variant("toy-fresh", toy, parent)
    update = _copy(out["toy-fresh"].ref, parent / "toy-update")
    with open(update / "datasets" / "u2" / "s1" / "b.bin", "ab") as fh:
        fh.write(b"one more sample")
    out["toy-update"] = _variant("toy-update", update, parent)
    return out


# -------------------------------------------------------------------------------- kill points
@dataclass(frozen=True)
class Point:
    variant: str
    seed: int
    kind: str
    k: int

    def __str__(self) -> str:
        return f"{self.variant} seed={self.seed} kill at {self.kind} #{self.k}"


def _points(names: tuple[str, str], seeds: range, totals: dict[str, dict[str, int]]) -> list[Point]:
    """Seeded kill points: variants and kinds take turns, k is drawn over what the run writes."""
    out = []
    for i, seed in enumerate(seeds):
        variant = names[i % 2]
        kind = KINDS[(i // 2) % len(KINDS)]
        low = 0 if kind == "records" else 1
        k = random.Random(seed).randint(low, totals[variant][kind])
        out.append(Point(variant, seed, kind, k))
    return out


class Watch:
    """New files (by inode) in the places a run writes, counted since the watch started."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.new: dict[str, set[int]] = {kind: set() for kind in (*KINDS, "lock-temp")}
        self.old = {kind: self._inodes(kind) for kind in self.new}

    def _inodes(self, kind: str) -> set[int]:
        if kind in ("lock", "lock-temp"):
            name = "pipeline.lock" if kind == "lock" else ".tmp-pipeline.lock"
            return {e.inode() for e in os.scandir(self.root) if e.name.startswith(name)}
        top = {"records": self.root / STATE / "runs", "objects": self.root / "stages"}
        out: set[int] = set()
        stack = [str(top.get(kind, self.root / "reports"))]
        while stack:
            try:
                entries = list(os.scandir(stack.pop()))
            except FileNotFoundError:
                continue
            for e in entries:
                if e.is_dir(follow_symlinks=False):
                    stack.append(e.path)
                else:
                    out.add(e.inode())
        return out

    def reached(self, kind: str, k: int) -> bool:
        if kind == "records" and k == 0:
            return (self.root / STATE / MARKER).exists()
        self.new[kind] |= self._inodes(kind) - self.old[kind]
        return len(self.new[kind]) >= k


def _left(sid: int) -> list[str]:
    """The processes of session ``sid`` still alive after up to 5 s (then killed)."""
    deadline = time.monotonic() + 5.0
    while session_processes(sid) and time.monotonic() < deadline:
        time.sleep(0.05)
    lines = []
    for p in session_processes(sid):
        try:
            lines.append(f"{p.pid}: {' '.join(p.cmdline())[:120]}")
            p.kill()
        except Exception:  # gone meanwhile
            continue
    return lines


def _kill_at(root: Path, kind: str, k: int, poll: float = 0.001) -> tuple[bool, list[str]]:
    """Start ``strapcal run`` on ``root`` in a new session and kill -9 the driver when ``k`` new
    files of ``kind`` appeared. Returns whether the kill landed (the driver was still running)
    and the processes of the session left 5 s later."""
    watch = Watch(root)
    cmd = [sys.executable, "-c", "from strapcal.cli import main; main()", *RUN]
    proc = subprocess.Popen(
        [*cmd, "--project", str(root)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            if watch.reached(kind, k):
                proc.send_signal(signal.SIGKILL)
                break
            time.sleep(poll)
        proc.wait(timeout=30)
        return proc.returncode == -signal.SIGKILL, _left(proc.pid)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _diff(got: dict[str, str], want: dict[str, str]) -> str:
    extra = sorted(got.keys() - want.keys())
    missing = sorted(want.keys() - got.keys())
    changed = sorted(p for p in got.keys() & want.keys() if got[p] != want[p])
    parts = [
        f"{label}: {paths[:8]}"
        for label, paths in (("extra", extra), ("missing", missing), ("different bytes", changed))
        if paths
    ]
    return "; ".join(parts)


def _check_points(variants: dict[str, Variant], points: list[Point], tmp_path: Path) -> None:
    killed = 0
    for n, point in enumerate(points):
        v = variants[point.variant]
        root = _copy(v.base, tmp_path / f"{n}-{point.variant}")
        landed, left = _kill_at(root, point.kind, point.k)
        killed += landed
        assert left == [], f"{point}: alive 5 s after kill -9 of the driver: {left}"
        rerun = cli(root, *RUN)
        assert rerun.returncode == 0, f"{point}: the rerun failed: {rerun.stderr}"
        got = _tree(root)
        assert got == v.reference, f"{point}: after the rerun, unlike a clean run: " + _diff(
            got, v.reference
        )
        shutil.rmtree(root)
    # a point whose file appeared only as the driver exited could not be killed; nearly all must
    assert killed >= len(points) - 1, f"only {killed} of {len(points)} kills landed"


def test_kill_9_at_seeded_points_of_the_default_pipeline(
    variants: dict[str, Variant], tmp_path: Path
) -> None:
    totals = {name: v.totals for name, v in variants.items()}
    points = _points(("real-fresh", "real-update"), range(6), totals)
    _check_points(variants, points, tmp_path)


def test_kill_9_at_seeded_points_of_a_plugin_pipeline(
    variants: dict[str, Variant], tmp_path: Path
) -> None:
    totals = {name: v.totals for name, v in variants.items()}
    points = _points(("toy-fresh", "toy-update"), range(100, 114), totals)
    _check_points(variants, points, tmp_path)


def test_a_kill_while_the_lock_is_written_leaves_no_temp_file(
    variants: dict[str, Variant], tmp_path: Path
) -> None:
    """The lock's temp file is in the project root, outside the folders a run writes objects and
    published copies into: the rerun must remove it too."""
    v = variants["toy-update"]
    for attempt in range(5):
        root = _copy(v.base, tmp_path / f"try{attempt}")
        landed, left = _kill_at(root, "lock-temp", 1, poll=0.0001)
        assert left == [], f"attempt {attempt}: alive 5 s after kill -9 of the driver: {left}"
        if landed and any(p.name.startswith(".tmp-pipeline.lock") for p in root.iterdir()):
            break
    else:
        pytest.skip("no kill landed while pipeline.lock was being written (5 tries)")
    rerun = cli(root, *RUN)
    assert rerun.returncode == 0, rerun.stderr
    got = _tree(root)
    assert got == v.reference, "after the rerun, unlike a clean run: " + _diff(got, v.reference)


# ------------------------------------------------------------------- status after a kill
def _states(stdout: str) -> set[str]:
    """The states of the ``INSTANCE: STATE`` lines of ``strapcal status``."""
    return {m[1] for m in re.finditer(r"(?m)^[\w.@-]+: (.+)$", stdout) if m[0][:5] != "note:"}


def test_status_after_a_kill_names_the_interrupted_run(
    variants: dict[str, Variant], tmp_path: Path
) -> None:
    """Killed once every stage of an update has run but before it published or wrote the lock:
    reports/ and pipeline.lock on disk are the previous run's, while every instance is cached.
    ``status`` and ``run --dry-run`` must say so, not "everything up to date"."""
    v = variants["real-update"]
    for attempt in range(3):
        root = _copy(v.base, tmp_path / f"try{attempt}")
        # the first published copy's temp file: every record is written, no copy replaced yet
        landed, left = _kill_at(root, "publish", 1)
        assert left == [], f"alive 5 s after kill -9 of the driver: {left}"
        now = _tree(root)
        stale = sorted(
            p for p in v.reference if p.startswith("reports/") and now.get(p) != v.reference[p]
        )
        lock_old = now["pipeline.lock"] != v.reference["pipeline.lock"]
        if landed and stale and lock_old and _records(root) >= _records(v.ref):
            break
    else:
        pytest.fail("no kill landed between the last stage and the publish phase (3 tries)")
    assert all(now[p] == _tree(v.base)[p] for p in stale)  # the previous run's copies
    status = cli(root, "status")
    dry = cli(root, "run", "--dry-run")
    for name, proc in (("status", status), ("run --dry-run", dry)):
        text = proc.stdout + proc.stderr
        assert "interrupted" in text.lower(), f"{name} does not name the interrupted run:\n{text}"
        # the published copies and the lock are named as out of date (each file, or the folder)
        assert "reports/" in text, f"{name} does not say reports/ is out of date:\n{text}"
        assert "pipeline.lock" in text, f"{name} does not say pipeline.lock is out of date:\n{text}"
    assert _states(status.stdout) - {"up to date"}, status.stdout
    rerun = cli(root, *RUN)
    assert rerun.returncode == 0, rerun.stderr
    assert _tree(root) == v.reference
    after = cli(root, "status")
    text = after.stdout + after.stderr
    assert "interrupted" not in text.lower(), text
    assert _states(after.stdout) == {"up to date"}, after.stdout


# ---------------------------------------------------------------------------------- disk full
@pytest.fixture
def small_tmpfs(tmp_path: Path) -> Iterator[Path]:
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    proc = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip() or proc.returncode}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _resize(mnt: Path, kib: int) -> None:
    proc = subprocess.run(
        ["mount", "-o", f"remount,size={kib}k", str(mnt)], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr


def _kib_used(root: Path) -> int:
    """What ``root``'s files take on a tmpfs: their sizes in whole 4 KiB pages."""
    pages = 0
    for dirpath, _dirs, files in os.walk(root):
        for name in files:
            pages += -(-os.path.getsize(os.path.join(dirpath, name)) // 4096)
    return 4 * pages


@pytest.mark.parametrize(
    "slack_kib",
    [
        pytest.param(16, id="full-while-stages-write"),
        pytest.param(300, id="full-while-publishing"),
        pytest.param(900, id="full-while-reports-write"),
    ],
)
def test_a_run_on_a_full_disk_changes_nothing_and_a_rerun_completes(
    variants: dict[str, Variant], small_tmpfs: Path, slack_kib: int
) -> None:
    """An update on a tmpfs just big enough for the project plus ``slack_kib``: the run fails
    with one line and leaves lock, reports and stages as they were; with room, a rerun gives
    the bytes of a clean run."""
    v = variants["real-update"]
    need = _kib_used(v.base) + 64  # the copy's files, and room for the directories
    _resize(small_tmpfs, need)
    root = _copy(v.base, small_tmpfs / "p")
    _resize(small_tmpfs, _kib_used(root) + slack_kib)
    before = _tree(root)
    proc = cli(root, *RUN)
    assert proc.returncode != 0, "the run succeeded on a full disk"
    assert "Traceback" not in proc.stderr, proc.stderr
    # one line for the failure (instances failing with the same error share it), naming the
    # file that could not be written; at most one more saying nothing was published
    errors = [ln for ln in proc.stderr.splitlines() if not ln.startswith("nothing published")]
    assert len(errors) == 1, proc.stderr
    line = errors[0]
    assert "no space left" in line.lower(), line
    assert re.search(r"/p/(stages|reports)/|pipeline\.lock", line), line
    after = _tree(root)
    kept = ("pipeline.lock", "reports/", "stages/")
    changed = sorted(  # new objects may stay in stages/: they are named by their hash
        p
        for p in before.keys() | after.keys()
        if p.startswith(kept)
        and before.get(p) != after.get(p)
        and not (p.startswith("stages/") and p not in before)
    )
    assert changed == [], f"a failed run changed {changed}"
    temps = sorted(p for p in after if Path(p).name.startswith(".tmp-"))
    assert temps == [], f"left temp files {temps}"
    _resize(small_tmpfs, need + 16 * 1024)
    rerun = cli(root, *RUN)
    assert rerun.returncode == 0, rerun.stderr
    got = _tree(root)
    assert got == v.reference, "after the rerun, unlike a clean run: " + _diff(got, v.reference)
