"""A failed run changes nothing on disk it did not succeed in replacing.

pipeline.lock keeps the entries of instances that did not run successfully, so it always
describes what is in stages/ and reports/; a lock of an unknown schema is refused, not
overwritten; a targeted run (and status) of an instance whose object rotted rehashes it.
All through the CLI, on simulated projects that have already run once.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import pytest
import yaml

import strapcal.api as api
from engine_plugins.projects import cli
from strapcal.errors import ConfigError

BROKEN = "eighteen_position/session.yaml"


def _build(parent: Path, units: int) -> Path:
    root = parent / f"p{units}"
    assert cli(None, "init", str(root)).returncode == 0
    sim = cli(None, "simulate", "--units", str(units), "--seed", "3", str(root / "datasets"))
    assert sim.returncode == 0, sim.stderr
    first = cli(root, "run", "-q", "-j", "2")
    assert first.returncode == 0, first.stderr
    return root


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    parent = tmp_path_factory.mktemp("ran-once")
    return {n: _build(parent, n) for n in (1, 3)}


def _copy(src: Path, dest: Path) -> Path:
    shutil.copytree(src, dest, symlinks=True)
    return dest


def _checksums(root: Path) -> dict[str, str]:
    """sha256 of every project file outside the engine's private state (.strapcal/)."""
    out = {}
    for dirpath, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if d != ".strapcal"]
        for name in files:
            p = Path(dirpath, name)
            out[p.relative_to(root).as_posix()] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _entries(root: Path) -> dict[str, object]:
    doc = yaml.safe_load((root / "pipeline.lock").read_text())
    return dict(doc["instances"])


def test_a_failed_run_leaves_lock_stages_and_reports_as_they_were(
    built: dict[int, Path], tmp_path: Path
) -> None:
    root = _copy(built[3], tmp_path / "p")
    entries = _entries(root)
    assert len(entries) > 20 and any(i.endswith("@sim-0002") for i in entries)
    before = _checksums(root)
    lock = (root / "pipeline.lock").read_bytes()
    with open(root / "datasets" / "sim-0002" / BROKEN, "a") as fh:
        fh.write("colour: blue\n")
    proc = cli(root, "run", "--json", "-q", "-j", "2")
    assert proc.returncode == 1, proc.stderr
    assert "sim-0002" in proc.stderr and "colour" in proc.stderr
    rep = yaml.safe_load(proc.stdout)
    assert list(rep["failed"]) == ["ingest@sim-0002"]
    # every entry is still there; only what ran again (nothing, unless the code changed since
    # the first run) may differ
    now = _entries(root)
    assert set(now) == set(entries)
    assert {i for i in now if now[i] != entries[i]} <= set(rep["executed"])
    if not rep["executed"]:  # the lock is the same file, byte for byte
        assert (root / "pipeline.lock").read_bytes() == lock
        after = _checksums(root)
        changed = {p for p in before.keys() | after.keys() if before.get(p) != after.get(p)}
        assert changed == {f"datasets/sim-0002/{BROKEN}"}


def test_keep_going_rewrites_only_what_succeeded(built: dict[int, Path], tmp_path: Path) -> None:
    """With --keep-going the fleet stages rerun on the other units; the broken unit's entries
    and reports stay the previous run's, which are still on disk."""
    root = _copy(built[3], tmp_path / "p")
    old = _entries(root)
    report = (root / "reports" / "sim-0002.html").read_bytes()
    with open(root / "datasets" / "sim-0002" / BROKEN, "a") as fh:
        fh.write("colour: blue\n")
    proc = cli(root, "run", "-q", "-j", "2", "--keep-going")
    assert proc.returncode == 1, proc.stderr
    new = _entries(root)
    assert set(new) == set(old)
    for iid, entry in old.items():
        if iid.endswith("@sim-0002") and not iid.startswith("report@"):
            assert new[iid] == entry, iid
    if new["report@sim-0002"] == old["report@sim-0002"]:
        assert (root / "reports" / "sim-0002.html").read_bytes() == report
    # whatever the lock names is on disk with those bytes
    for iid, entry in new.items():
        rec = (root / ".strapcal" / "runs" / f"{entry['key']}.json").read_text()
        for digest in entry["outputs"].values():
            assert digest in rec, iid
    assert new["ingest@sim-0001"] == old["ingest@sim-0001"]


def test_a_one_unit_project_keeps_its_lock(built: dict[int, Path], tmp_path: Path) -> None:
    root = _copy(built[1], tmp_path / "p")
    entries = _entries(root)
    assert entries
    with open(root / "datasets" / "sim-0001" / BROKEN, "a") as fh:
        fh.write("colour: blue\n")
    proc = cli(root, "run", "-q")
    assert proc.returncode == 1, proc.stderr
    assert _entries(root) == entries


def test_a_lock_of_an_unknown_schema_is_refused_not_overwritten(
    built: dict[int, Path], tmp_path: Path
) -> None:
    root = _copy(built[1], tmp_path / "p")
    path = root / "pipeline.lock"
    text = path.read_text()
    assert "\nschema: 3\n" in text
    path.write_text(text.replace("\nschema: 3\n", "\nschema: 99\n"))
    lock = path.read_bytes()
    for args in (("run", "-q"), ("run", "-q", "--force"), ("status",)):
        proc = cli(root, *args)
        assert proc.returncode != 0, args
        line = proc.stderr.strip()
        assert "\n" not in line and "pipeline.lock" in line and "schema 99" in line, line
        assert path.read_bytes() == lock, args
    # the API refuses it too (the CLI's own check is not the only guard)
    with pytest.raises(ConfigError, match="schema 99"):
        api.run(project=root, quiet=True, force=True, executor="inline")
    assert path.read_bytes() == lock


def _rot(path: Path) -> None:
    """Flip bytes in the middle of a file and restore its mtime (size, inode unchanged)."""
    st = path.stat()
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    for i in range(mid, mid + 4):
        data[i] ^= 0xFF
    with open(path, "r+b") as fh:  # in place: same inode
        fh.write(data)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_a_targeted_run_recomputes_a_rotted_object(built: dict[int, Path], tmp_path: Path) -> None:
    root = _copy(built[1], tmp_path / "p")
    warm = cli(root, "run", "-q")  # the copy has new inodes: let the stat cache learn them
    assert warm.returncode == 0, warm.stderr
    iid = "acc_triad@sim-0001"
    digest = _entries(root)[iid]["outputs"]["coefficients"]  # type: ignore[index]
    (obj,) = (root / "stages" / "acc_triad").rglob(f"{digest}.*")
    good = obj.read_bytes()
    _rot(obj)
    status = cli(root, "status", "--why", iid)
    assert "corrupt" in status.stdout + status.stderr, status.stdout
    proc = cli(root, "run", "--json", "-q", iid)
    assert proc.returncode == 0, proc.stderr
    assert iid in yaml.safe_load(proc.stdout)["executed"]
    assert obj.read_bytes() == good
    status = cli(root, "status", iid)
    assert "corrupt" not in status.stdout and "stale" not in status.stdout, status.stdout
