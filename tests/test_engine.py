"""Engine behaviour on toy projects: determinism, invalidation, early cutoff, failures, verbs."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
from pathlib import Path

import polars as pl
import pytest
import yaml

import strapcal.api as api
from engine_plugins.projects import cli, make_project, run_json, snapshot, write_pipeline
from strapcal.errors import ConfigError
from strapcal.pipeline.lockfile import LOCK_SCHEMA, compact, read_lock, read_lock_text

ALL = {f"{s}@{u}" for s in ("src", "scaled", "report") for u in ("u1", "u2", "u3")} | {"summary"}


def _objects(root: Path) -> dict[str, bytes]:
    return {
        k: v for k, v in snapshot(root).items() if k.startswith("stages/") or k == "pipeline.lock"
    }


def test_two_fresh_processes_give_identical_bytes(tmp_path: Path) -> None:
    a = make_project(tmp_path, name="a")
    b = make_project(tmp_path, name="b")
    ra = run_json(a, "-j", "2")
    rb = run_json(b, "--executor", "inline")
    assert set(ra["executed"]) == ALL == set(rb["executed"])
    oa, ob = _objects(a), _objects(b)
    assert len(oa) == 3 * 3 + 1 + 1 + 1  # 9 per-unit objects, summary+metrics, the lock
    assert oa == ob
    # content addressing: every object's name is the sha256 of its bytes
    for rel, data in oa.items():
        if rel.startswith("stages/"):
            assert Path(rel).name.split(".")[0] == hashlib.sha256(data).hexdigest()


def test_lock_records_instances_and_metrics(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    run_json(root, "--executor", "inline")
    stored = yaml.safe_load((root / "pipeline.lock").read_text())
    # what every instance of a stage shares is stored once, as a profile the entries name
    assert stored["schema"] == LOCK_SCHEMA
    assert len(stored["profiles"]) == 4  # src, scaled, report, summary
    assert {e["profile"] for e in stored["instances"].values()} == set(stored["profiles"])
    assert all("params" not in e and "code" not in e for e in stored["instances"].values())
    lock = read_lock(root)  # the expanded form: each entry with its stage, params and code
    assert set(lock["instances"]) == ALL
    summary = lock["instances"]["summary"]
    assert summary["metrics"]["n_units"] == 3.0
    scaled = lock["instances"]["scaled@u1"]
    assert scaled["params"]["factor"] == 3.0 and scaled["params"]["tags"] == ["a", "b"]
    assert scaled["stage"] == "toy.scale" and scaled["code"]
    assert scaled["inputs"]["readings"] == lock["instances"]["src@u1"]["outputs"]["readings"]
    assert set(lock["instances"]["src@u2"]["sources"]) == {"s1/a.bin", "s1/b.bin"}
    # metrics agree with the summary table actually stored
    table = pl.read_parquet(
        next((root / "stages" / "summary").rglob(summary["outputs"]["summary"] + "*"))
    )
    assert summary["metrics"]["grand_total"] == pytest.approx(table["total"].sum())
    # the published report is a copy of the stored object
    html = (root / "reports" / "u2.html").read_bytes()
    assert hashlib.sha256(html).hexdigest() == lock["instances"]["report@u2"]["outputs"]["html"]
    assert b"Unit 3 u2" in html


def test_lock_profiles_split_when_a_targeted_run_changes_one_unit(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    run_json(root, "--executor", "inline")
    toy = root / "toy.py"
    toy.write_text(toy.read_text().replace('.alias("value")', '.alias("value") + 0.5'))
    rep = run_json(root, "--executor", "inline", "scaled@u2")
    assert "scaled@u2" in rep["executed"] and "scaled@u1" not in rep["executed"]
    stored = yaml.safe_load((root / "pipeline.lock").read_text())
    inst = stored["instances"]
    # scaled@u2 ran with the new code, scaled@u1 still records the old: two profiles
    assert inst["scaled@u1"]["profile"] != inst["scaled@u2"]["profile"]
    assert inst["scaled@u1"]["profile"] == inst["scaled@u3"]["profile"]
    lock = read_lock(root)
    old, new = lock["instances"]["scaled@u1"], lock["instances"]["scaled@u2"]
    assert old["stage"] == new["stage"] == "toy.scale" and old["code"] != new["code"]
    reasons = json.loads(cli(root, "status", "--why", "--json").stdout)
    stale = {s["instance"]: s for s in reasons if s["state"] != "up to date"}
    assert "scaled@u1" in stale and "scaled@u2" not in stale


def test_schema_2_lock_with_full_entries_still_reads(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    run_json(root, "--executor", "inline")
    lock = read_lock(root)
    full = {k: v for k, v in lock.items()}
    full["schema"] = 2
    full["instances"] = {
        iid: {k: v for k, v in e.items() if k != "profile"} for iid, e in lock["instances"].items()
    }
    text = yaml.safe_dump(full, sort_keys=True)
    old = read_lock_text(text)
    assert old["instances"]["scaled@u1"]["params"] == lock["instances"]["scaled@u1"]["params"]
    # re-stored, it gets the profiles of the current schema with the same ids
    assert compact(old)["profiles"].keys() == compact(lock)["profiles"].keys()
    # a lock entry naming a profile the document does not hold is refused
    stored = yaml.safe_load((root / "pipeline.lock").read_text())
    stored["profiles"].pop(stored["instances"]["src@u1"]["profile"])
    with pytest.raises(ConfigError, match=r"names profile .* which the lock does not hold"):
        read_lock_text(yaml.safe_dump(stored))


def test_record_index_is_only_an_accelerator(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    run_json(root, "--executor", "inline")
    index = root / ".strapcal" / "records-index.json"
    data = json.loads(index.read_bytes())
    lock = read_lock(root)
    # it holds exactly the records of the lock's entries, equal to their files
    assert set(data["records"]) == {e["key"] for e in lock["instances"].values()}
    key = lock["instances"]["scaled@u1"]["key"]
    on_disk = json.loads((root / ".strapcal" / "runs" / f"{key}.json").read_bytes())
    assert data["records"][key] == on_disk
    # lost or garbage: the records are read from their files, nothing reruns
    index.unlink()
    assert run_json(root, "--executor", "inline")["executed"] == []
    assert index.is_file()
    index.write_bytes(b"{not json")
    assert run_json(root, "--executor", "inline")["executed"] == []
    # an index naming an object that is gone: verified, recomputed, not trusted
    data = json.loads(index.read_bytes())
    data["records"][key]["outputs"]["readings"]["path"] = "stages/scaled/00/missing.parquet"
    index.write_text(json.dumps(data))
    assert run_json(root, "--executor", "inline")["executed"] == ["scaled@u1"]


def test_param_change_reruns_exactly_downstream_and_switch_back_is_a_hit(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    first = api.run(project=root, executor="inline", quiet=True)
    assert set(first.executed) == ALL
    lock1 = (root / "pipeline.lock").read_bytes()
    write_pipeline(root, factor=5)
    second = api.run(project=root, executor="inline", quiet=True)
    # src does not read the param; scaled, report (title uses it) and summary do
    assert set(second.executed) == ALL - {"src@u1", "src@u2", "src@u3"}
    assert set(second.cached) == {"src@u1", "src@u2", "src@u3"}
    write_pipeline(root, factor=3)
    third = api.run(project=root, executor="inline", quiet=True)
    assert third.executed == [] and set(third.cached) == ALL
    assert (root / "pipeline.lock").read_bytes() == lock1


def test_early_cutoff_identical_upstream_bytes(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    api.run(project=root, executor="inline", quiet=True)
    write_pipeline(root, note="changed note")  # key of scaled changes, its bytes do not
    rep = api.run(project=root, executor="inline", quiet=True)
    assert set(rep.executed) == {"scaled@u1", "scaled@u2", "scaled@u3"}
    assert {"summary", "report@u1", "report@u2", "report@u3"} <= set(rep.cached)


def test_code_edit_reruns_stage_and_dependents_comment_edit_nothing(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    run_json(root, "-j", "2")
    toy = root / "toy.py"
    src = toy.read_text()
    # comments and docstrings do not count
    toy.write_text(
        src.replace('"""Scale (or shift) the values."""', '"""Scale the values (reworded)."""')
        + "\n# a trailing comment\n"
    )
    assert run_json(root, "-j", "2")["executed"] == []
    # a real code change to toy.scale reruns everything defined in toy.py and reading from it
    toy.write_text(src.replace('.alias("value")', '.alias("value") + 0.5'))
    rep = run_json(root, "-j", "2")
    assert set(rep["executed"]) == ALL - {"src@u1", "src@u2", "src@u3"}
    status = json.loads(cli(root, "status", "--json").stdout)
    assert all(s["state"] == "up to date" for s in status)


def test_status_why_names_param_code_and_source(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    api.run(project=root, executor="inline", quiet=True)
    write_pipeline(root, factor=7)
    (root / "datasets" / "u2" / "s1" / "a.bin").write_bytes(b"new bytes")
    rows = {r.instance: r for r in api.status(project=root)}
    assert rows["src@u1"].state == "up to date"
    assert rows["src@u2"].state == "stale"
    assert "source file changed: s1/a.bin" in rows["src@u2"].reasons
    assert "param factor: 3.0 -> 7.0" in rows["scaled@u1"].reasons
    assert any("upstream src@u2 is stale" in r for r in rows["scaled@u2"].reasons)
    out = cli(root, "status", "--why")
    assert out.returncode == 0 and "scaled@u3: stale (param factor: 3.0 -> 7.0)" in out.stdout


def test_dry_run_changes_nothing_and_explains(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    api.run(project=root, executor="inline", quiet=True)
    write_pipeline(root, factor=4)
    before = snapshot(root)
    rep = api.run(project=root, dry_run=True)
    assert snapshot(root) == before
    assert rep.would_run["scaled@u1"] == "param factor: 3.0 -> 4.0"
    assert rep.would_run["summary"].startswith("upstream scaled@")
    assert set(rep.cached) == {"src@u1", "src@u2", "src@u3"}


def test_targets_force_and_unknown_target(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    rep = api.run(project=root, targets=["scaled@u2"], executor="inline", quiet=True)
    assert set(rep.executed) == {"src@u2", "scaled@u2"}
    rep = api.run(project=root, targets=["scaled@u2"], executor="inline", quiet=True, force=True)
    assert rep.executed == ["scaled@u2"] and rep.cached == ["src@u2"]
    lock = yaml.safe_load((root / "pipeline.lock").read_text())
    assert set(lock["instances"]) == {"src@u2", "scaled@u2"}
    with pytest.raises(ConfigError, match="did you mean 'scaled'"):
        api.run(project=root, targets=["scaledd"], executor="inline")
    with pytest.raises(ConfigError, match="unknown unit 'u9'"):
        api.run(project=root, targets=["scaled@u9"], executor="inline")


def test_keep_going_caches_other_units_and_reports_failure(tmp_path: Path) -> None:
    extra = (
        "  slow:\n    uses: toy.sleep\n    deps: {readings: scaled.readings}\n"
        "    params: {fail_units: [u2]}\n"
    )
    root = make_project(tmp_path, extra_stages=extra)
    rep = run_json(root, "--keep-going", "-j", "2", ok=False)
    assert rep["_returncode"] == 1
    assert list(rep["failed"]) == ["slow@u2"]
    assert "failed slow@u2: unit u2: configured to fail" in rep["_stderr"]
    assert {"slow@u1", "slow@u3"} <= set(rep["executed"])
    lock = yaml.safe_load((root / "pipeline.lock").read_text())
    assert "slow@u1" in lock["instances"] and "slow@u2" not in lock["instances"]
    again = run_json(root, "--keep-going", ok=False)
    assert again["executed"] == [] and list(again["failed"]) == ["slow@u2"]
    assert "slow@u1" in again["cached"]
    # without --keep-going: non-zero exit, the failure named
    plain = cli(root, "run", "-q", "--executor", "inline")
    assert plain.returncode != 0 and "slow@u2" in plain.stderr


def test_keep_going_still_certifies_a_failed_unit_and_the_fleet(tmp_path: Path) -> None:
    """A stage with a ``failures`` input runs anyway and says what failed; collect stages carry
    on with the units that succeeded."""
    extra = (
        "  slow:\n    uses: toy.sleep\n    deps: {readings: scaled.readings}\n"
        "    params: {fail_units: [u2]}\n"
        "  cert:\n    uses: toy.certificate\n    deps: {readings: slow.readings}\n"
        "    outs: {html: 'reports/cert-{unit}.html'}\n"
        "  fleet:\n    uses: toy.summary\n    collect: units\n    deps: [slow.readings]\n"
    )
    root = make_project(tmp_path, extra_stages=extra)
    rep = run_json(root, "--keep-going", "-j", "2", ok=False)
    assert rep["_returncode"] == 1 and list(rep["failed"]) == ["slow@u2"]
    assert {"cert@u1", "cert@u2", "cert@u3", "fleet"} <= set(rep["executed"])
    assert (root / "reports" / "cert-u1.html").read_text() == "PASS u1 2 readings"
    failed_page = (root / "reports" / "cert-u2.html").read_text()
    assert failed_page.startswith("FAILED slow@u2: unit u2: configured to fail")
    lock = yaml.safe_load((root / "pipeline.lock").read_text())
    fleet = api.show(project=root, instance="fleet", output="summary")
    assert pl.read_parquet(fleet.path)["unit"].to_list() == ["u1", "u3"]
    assert "cert@u2" in lock["instances"]
    # a rerun is all cache hits, failure included
    again = run_json(root, "--keep-going", ok=False)
    assert again["executed"] == [] and "cert@u2" in again["cached"]
    # without --keep-going nothing downstream of the failure runs
    root2 = make_project(tmp_path, name="strict", extra_stages=extra)
    strict = run_json(root2, "-j", "1", ok=False)
    assert "cert@u2" not in strict["executed"] and not (root2 / "reports" / "cert-u2.html").exists()


def test_schema_violation_names_stage_and_column(tmp_path: Path) -> None:
    extra = "  broken:\n    uses: toy.badschema\n    deps: {readings: src.readings}\n"
    root = make_project(tmp_path, extra_stages=extra, extra_plugins=", bad.py")
    proc = cli(root, "run", "-q", "--executor", "inline", "broken@u1")
    assert proc.returncode == 1
    assert (
        "broken@u1 (toy.badschema) output 'readings': output is missing required column 'value'"
        in proc.stderr
    )
    assert not (root / "stages" / "broken").exists()


def test_corrupted_object_is_detected_and_recomputed(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    api.run(project=root, executor="inline", quiet=True)
    lock = yaml.safe_load((root / "pipeline.lock").read_text())
    digest = lock["instances"]["scaled@u1"]["outputs"]["readings"]
    obj = next((root / "stages" / "scaled").rglob(f"{digest}.parquet"))
    good = obj.read_bytes()
    obj.write_bytes(good[:-10] + b"0123456789")
    rep = api.run(project=root, executor="inline", quiet=True)
    assert rep.executed == ["scaled@u1"]
    assert obj.read_bytes() == good


def test_corruption_behind_an_unchanged_stat_is_caught_by_the_worker(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    api.run(project=root, executor="inline", quiet=True)
    lock = yaml.safe_load((root / "pipeline.lock").read_text())
    digest = lock["instances"]["src@u1"]["outputs"]["readings"]
    obj = next((root / "stages" / "src").rglob(f"{digest}.parquet"))
    good = obj.read_bytes()
    st = obj.stat()
    with open(obj, "r+b") as fh:  # same inode, same size, mtime restored: the stat cache is fooled
        fh.seek(len(good) // 2)
        fh.write(bytes(b ^ 0xFF for b in good[len(good) // 2 : len(good) // 2 + 8]))
    os.utime(obj, ns=(st.st_atime_ns, st.st_mtime_ns))
    rep = api.run(project=root, targets=["scaled@u1"], force=True, executor="inline", quiet=True)
    assert rep.ok, rep.failed
    assert set(rep.executed) == {"src@u1", "scaled@u1"}
    assert obj.read_bytes() == good


def test_show_dag_gc(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    api.run(project=root, executor="inline", quiet=True)
    res = api.show(project=root, instance="scaled@u1")
    assert res.kind == "table" and res.rows == 2 and res.schema["value"] == "Float64"
    assert res.path.is_file() and res.path.is_relative_to(root / "stages" / "scaled")
    shown = json.loads(cli(root, "show", "summary", "metrics", "--json").stdout)
    assert shown["schema"] == {"metric": "String", "value": "Float64"}
    with pytest.raises(ConfigError, match="did you mean"):
        api.show(project=root, instance="scaled@u7")
    text = api.dag(project=root)
    assert "summary  [toy.summary, collect units]  <- readings=scaled.readings" in text
    assert "scaled -->|readings| summary" in api.dag(project=root, mermaid=True)
    orphan = root / "stages" / "scaled" / "ab" / ("ab" + "0" * 62 + ".parquet")
    orphan.parent.mkdir(parents=True, exist_ok=True)
    orphan.write_bytes(b"x" * 123)
    tmp = root / "stages" / "scaled" / "ab" / ".tmp-left-over"
    tmp.write_bytes(b"y" * 7)
    before = {k for k in snapshot(root) if k.startswith("stages/")}
    dry = api.gc(project=root, dry_run=True)
    assert dry.bytes_freed == 130 and orphan.exists()
    res_gc = api.gc(project=root)
    assert set(res_gc.removed) == {
        orphan.relative_to(root).as_posix(),
        tmp.relative_to(root).as_posix(),
    }
    assert res_gc.bytes_freed == 130
    after = {k for k in snapshot(root) if k.startswith("stages/")}
    assert after == before - set(res_gc.removed)
    assert api.run(project=root, executor="inline", quiet=True).executed == []


def test_params_and_metrics_diff_against_git(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    api.run(project=root, executor="inline", quiet=True)
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@example.org"]
    subprocess.run([*git, "init", "-q"], cwd=root, check=True)
    subprocess.run([*git, "add", "pipeline.lock"], cwd=root, check=True)
    subprocess.run([*git, "commit", "-q", "-m", "lock"], cwd=root, check=True)
    write_pipeline(root, factor=6)
    api.run(project=root, executor="inline", quiet=True)
    rows = api.params_diff(project=root)
    assert ("scaled@u1", "factor", 3.0, 6.0) in [(r.instance, r.name, r.old, r.new) for r in rows]
    mrows = api.metrics_diff(project=root)
    gt = [r for r in mrows if r.name == "grand_total"]
    assert len(gt) == 1 and gt[0].new == pytest.approx(2 * gt[0].old)
    out = cli(root, "params", "diff", "--json")
    assert out.returncode == 0 and {
        "instance": "scaled@u2",
        "name": "factor",
        "old": 3.0,
        "new": 6.0,
    } in json.loads(out.stdout)
    bad = cli(root, "metrics", "diff", "nosuchrev")
    assert (
        bad.returncode != 0
        and "nosuchrev" in bad.stderr
        and len(bad.stderr.strip().splitlines()) == 1
    )


def test_init_scaffold(tmp_path: Path) -> None:
    dest = tmp_path / "new"
    proc = cli(None, "init", str(dest))
    assert proc.returncode == 0, proc.stderr
    for rel in (
        "pipeline.yaml",
        ".gitignore",
        "datasets/README.md",
        "stages/README.md",
        "reports/README.md",
    ):
        assert (dest / rel).is_file(), rel
    doc = yaml.safe_load((dest / "pipeline.yaml").read_text())
    assert doc["schema"] == 1
    api.load_project(project=dest)  # the scaffold is a valid project as created
    again = cli(None, "init", str(dest))
    assert again.returncode != 0 and "already exists" in again.stderr


def test_default_project_end_to_end(tmp_path: Path) -> None:
    """The repository's own project (== ``init --example``) runs, then reruns as a no-op."""
    from strapcal.pipeline.runner import build_instances

    root_pipeline = Path(__file__).resolve().parents[1] / "pipeline.yaml"
    dest = tmp_path / "default"
    api.init_project(path=dest, example=True)
    assert (dest / "pipeline.yaml").read_bytes() == root_pipeline.read_bytes()
    pipe = api.load_project(project=dest)
    rep = api.run(project=dest, jobs=2, quiet=True)
    assert rep.ok, rep.failed
    assert len(rep.executed) == len(build_instances(pipe))
    html = (dest / "reports" / "sim-0001.html").read_text()
    assert "Table 1" in html and "Table 4" in html
    # provenance: the certificate names its own pipeline.lock entry and cache key
    key = yaml.safe_load((dest / "pipeline.lock").read_text())["instances"]["report@sim-0001"][
        "key"
    ]
    assert f"report@sim-0001 (cache key {key})" in html
    # the lock records the simulator's protocol documents by digest, not in full
    sim_params = read_lock(dest)["instances"]["simulate@sim-0001"]["params"]
    assert "key_extra" not in sim_params and len(sim_params["key_extra_sha256"]) == 64
    assert (dest / "reports" / "fleet.html").is_file()
    lock = (dest / "pipeline.lock").read_bytes()
    again = api.run(project=dest, jobs=2, quiet=True)
    assert again.executed == [] and (dest / "pipeline.lock").read_bytes() == lock
    assert all(s.state == "up to date" for s in api.status(project=dest))


def test_datasets_scaffold_calibrates_simulated_recordings(tmp_path: Path) -> None:
    """``init`` + ``simulate`` into datasets/ + ``run``: the ingest path end to end."""
    dest = tmp_path / "proj"
    assert cli(None, "init", str(dest)).returncode == 0
    sim = cli(None, "simulate", "--units", "2", "--seed", "3", str(dest / "datasets"))
    assert sim.returncode == 0, sim.stderr
    rep = api.run(project=dest, jobs=2, quiet=True)
    assert rep.ok, rep.failed
    for unit in ("sim-0001", "sim-0002"):
        assert (dest / "reports" / f"{unit}.html").is_file()


def test_why_changed_names_library_and_version_changes() -> None:
    from strapcal.pipeline.runner import why_changed

    comps = {
        "params": {"factor": 2.0},
        "code": {"m": "new"},
        "inputs": {"readings": "h2"},
        "sources": {"s1/a.bin": "x", "s1/c.bin": "z"},
        "libraries": {"numpy": "2.1", "scipy": "1.14"},
        "strapcal": "0.2.0",
        "key_scheme": 1,
        "contract": 1,
        "stage": "toy.scale",
    }
    entry = {
        "params": {"factor": 1.0},
        "code": {"m": "old"},
        "inputs": {"readings": "h1"},
        "sources": {"s1/a.bin": "y", "s1/b.bin": "w"},
        "stage": "toy.scale",
    }
    lock = {"libraries": {"numpy": "2.0", "scipy": "1.14"}, "strapcal": "0.1.0", "key_scheme": 1}
    assert why_changed(comps, entry, lock) == [
        "param factor: 1.0 -> 2.0",
        "code changed: module m",
        "input 'readings' changed",
        "source file changed: s1/a.bin",
        "source file removed: s1/b.bin",
        "source file added: s1/c.bin",
        "library numpy: 2.0 -> 2.1",
        "strapcal: 0.1.0 -> 0.2.0",
    ]
    assert why_changed(comps, None, lock) == ["never run (not in pipeline.lock)"]


def test_package_data_named_in_modules_enters_the_stage_fingerprint(tmp_path: Path) -> None:
    """Editing a stage's templates changes its key like a code edit would."""
    import importlib
    import sys as _sys

    from strapcal.pipeline.keys import data_fingerprint

    pkg = tmp_path / "fpdata_pkg"
    (pkg / "templates").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "templates" / "page.html").write_text("<p>{{ x }}</p>")
    _sys.path.insert(0, str(tmp_path))
    try:
        importlib.invalidate_caches()
        before = data_fingerprint("fpdata_pkg:templates")
        assert before == data_fingerprint("fpdata_pkg:templates")
        (pkg / "templates" / "page.html").write_text("<p>{{ y }}</p>")
        assert data_fingerprint("fpdata_pkg:templates") != before
    finally:
        _sys.path.remove(str(tmp_path))
    report_code = __import__("strapcal.pipeline.keys", fromlist=["stage_code"]).stage_code(
        __import__("strapcal.pipeline.registry", fromlist=["get_stage"]).get_stage("report.unit")
    )
    assert not report_code["strapcal.report:templates"].startswith("unknown")


def test_stages_command_lists_every_registered_stage_with_its_params() -> None:
    from strapcal.pipeline.registry import all_stages

    listing = json.loads(cli(None, "stages", "--json").stdout)
    builtin = [n for n, s in all_stages().items() if s.func.__module__.startswith("strapcal.")]
    assert [d["name"] for d in listing] == builtin
    one = json.loads(cli(None, "stages", "fit.acc_triad", "--json").stdout)
    params = {p["name"]: p["default"] for p in one["params"]}
    assert params["sessions"] == ["eighteen_position"] and one["outputs"] == [
        "coefficients",
        "residuals",
        "covariance",
        "conversions",
    ]
    bad = cli(None, "stages", "fit.acc_trad")
    assert bad.returncode == 2 and bad.stderr.strip().splitlines() == [
        "error: unknown stage 'fit.acc_trad'; did you mean 'fit.acc_triad', 'fit.gyr_triad', "
        "'fit.acc_convex'?"
    ]
