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


def _object_of(root: Path, iid: str, output: str) -> Path:
    digest = _entries(root)[iid]["outputs"][output]  # type: ignore[index]
    (obj,) = (root / "stages" / iid.partition("@")[0]).rglob(f"{digest}.*")
    return obj


def test_a_warm_no_op_run_recomputes_a_rotted_result(
    built: dict[int, Path], tmp_path: Path
) -> None:
    """Bytes rewritten in place with the mtime restored keep size, mtime and inode, but not the
    ctime the kernel sets on every write: an untargeted no-op run rehashes and recomputes them
    (it used to reuse them), small results and large recordings alike."""
    root = _copy(built[1], tmp_path / "p")
    assert cli(root, "run", "-q").returncode == 0  # the copy has new inodes: relearn them
    coefficients = _object_of(root, "acc_triad@sim-0001", "coefficients")
    samples = _object_of(root, "ingest@sim-0001", "samples")
    good = {p: p.read_bytes() for p in (coefficients, samples)}
    for path in good:
        _rot(path)
    proc = cli(root, "run", "--json", "-q")
    assert proc.returncode == 0, proc.stderr
    # recomputed to equal bytes, so nothing downstream of them runs (early cutoff)
    assert sorted(yaml.safe_load(proc.stdout)["executed"]) == [
        "acc_triad@sim-0001",
        "ingest@sim-0001",
    ]
    for path, data in good.items():
        assert path.read_bytes() == data


def test_verify_reads_every_byte_and_run_verify_mends_what_it_finds(
    built: dict[int, Path], tmp_path: Path
) -> None:
    """verify rehashes every object and published copy (what a failing disk changes below the
    file system keeps every stat field, so only reading finds it), names each bad file with its
    instance, and changes nothing; run --verify recomputes and republishes."""
    root = _copy(built[1], tmp_path / "p")
    assert cli(root, "run", "-q").returncode == 0
    samples = _object_of(root, "ingest@sim-0001", "samples")
    report = root / "reports" / "sim-0001.html"
    good = {samples: samples.read_bytes(), report: report.read_bytes()}
    ok = cli(root, "verify")
    assert ok.returncode == 0 and "all intact" in ok.stderr, ok.stderr
    for path in good:
        _rot(path)

    def state() -> dict[str, str]:
        return _checksums(root) | {
            p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in (root / ".strapcal").rglob("*")
            if p.is_file()
        }

    before = state()
    bad = cli(root, "verify")
    assert bad.returncode == 1
    lines = [ln for ln in bad.stderr.splitlines() if ln.startswith("bad ")]
    assert len(lines) == 2, bad.stderr
    rel = samples.relative_to(root).as_posix()
    assert any(rel in ln and "ingest@sim-0001" in ln and "corrupt" in ln for ln in lines), lines
    assert any("reports/sim-0001.html" in ln and "report@sim-0001" in ln for ln in lines), lines
    assert "strapcal run --verify" in bad.stderr
    assert state() == before  # verify changes nothing, not even the engine's state
    mend = cli(root, "run", "--verify", "--json", "-q")
    assert mend.returncode == 0, mend.stderr
    rep = yaml.safe_load(mend.stdout)
    assert "ingest@sim-0001" in rep["executed"] and "reports/sim-0001.html" in rep["published"]
    for path, data in good.items():
        assert path.read_bytes() == data, path
    assert cli(root, "verify").returncode == 0


def test_status_and_dry_run_name_results_the_lock_and_reports_do_not_show(
    built: dict[int, Path], tmp_path: Path
) -> None:
    """A result that is cached while pipeline.lock and reports/ hold another one (here: a
    param changed, run, changed back) is not 'up to date': a run has to write them."""
    root = _copy(built[1], tmp_path / "p")
    assert cli(root, "run", "-q").returncode == 0
    report = (root / "reports" / "sim-0001.html").read_bytes()
    lock = (root / "pipeline.lock").read_bytes()
    text = (root / "pipeline.yaml").read_text()
    assert "\nparams: {}\n" in text
    (root / "pipeline.yaml").write_text(
        text.replace("\nparams: {}\n", "\nparams: {site: {gravity: 9.81}}\n")
    )
    assert cli(root, "run", "-q").returncode == 0
    (root / "pipeline.yaml").write_text(text)
    status = cli(root, "status", "--why")
    assert status.returncode == 0, status.stderr
    rows = dict(ln.split(": ", 1) for ln in status.stdout.splitlines())
    assert rows["ingest@sim-0001"] == "up to date"
    assert rows["acc_triad@sim-0001"].startswith("unpublished (pipeline.lock records another")
    assert "reports/sim-0001.html is not this output" in rows["report@sim-0001"]
    assert not any(r.startswith("stale") for r in rows.values()), rows
    dry = cli(root, "run", "--dry-run")
    assert dry.returncode == 0
    assert "would publish report@sim-0001: " in dry.stdout and "would run" not in dry.stdout
    assert " to publish, " in dry.stderr
    done = cli(root, "run", "--json", "-q")
    assert yaml.safe_load(done.stdout)["executed"] == []
    assert (root / "reports" / "sim-0001.html").read_bytes() == report
    assert (root / "pipeline.lock").read_bytes() == lock
    assert all(ln.endswith(": up to date") for ln in cli(root, "status").stdout.splitlines()), (
        "after the run"
    )


def test_a_failed_run_keeps_the_lock_header_too(built: dict[int, Path], tmp_path: Path) -> None:
    """The header records the libraries the entries were computed with: a failed run that
    replaced no entry must not stamp this interpreter's versions on them."""
    root = _copy(built[3], tmp_path / "p")
    path = root / "pipeline.lock"
    doc = yaml.safe_load(path.read_text())
    assert "numpy" in doc["libraries"]
    path.write_text(
        path.read_text().replace(f"numpy: '{doc['libraries']['numpy']}'", "numpy: '0.1'")
    )
    assert yaml.safe_load(path.read_text())["libraries"]["numpy"] == "0.1"
    lock = path.read_bytes()
    with open(root / "datasets" / "sim-0002" / BROKEN, "a") as fh:
        fh.write("colour: blue\n")
    proc = cli(root, "run", "--json", "-q", "-j", "2")
    assert proc.returncode == 1
    assert yaml.safe_load(proc.stdout)["executed"] == []  # keys use the running versions
    assert path.read_bytes() == lock
