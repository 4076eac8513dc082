"""The driver: pipeline -> instance DAG -> keys -> cache hits or executor tasks -> records, lock.

Instances are resolved as their upstream completes: an instance's key needs its upstream output
hashes, so a rerun upstream that yields identical bytes leaves the downstream key unchanged (early
cutoff) and the downstream instance is a cache hit. Only the driver writes run records, the stat
cache, published copies and pipeline.lock.
"""

from __future__ import annotations

import contextlib
import difflib
import json
import os
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from strapcal import __version__
from strapcal.errors import ConfigError
from strapcal.pipeline.config import Pipeline, StageDecl
from strapcal.pipeline.executors import ExecutorKind, open_executor
from strapcal.pipeline.keys import (
    FINGERPRINT_CACHE_VERSION,
    KEY_SCHEME,
    export_fingerprints,
    import_fingerprints,
    instance_key,
    key_components,
    library_versions,
    lock_params,
    params_json,
    stage_code,
    stage_json,
)
from strapcal.pipeline.lockfile import (
    LOCK_FILE,
    LOCK_SCHEMA,
    check_lock,
    compact,
    dump_lock,
    install_lock,
    lock_holder,
    profile_id,
    project_lock,
    read_lock,
    stage_lock_text,
)
from strapcal.pipeline.store import (
    STATE_DIR,
    ObjectRef,
    StatCache,
    atomic_write_bytes,
    canonical_json,
    discard_temp,
    install_temp,
    object_relpath,
    parquet_bytes,
    read_record,
    remove_stale_temp_files,
    sha256_bytes,
    sha256_file,
    stale_temp_files,
    stat_signature,
    write_record,
    write_temp,
)
from strapcal.pipeline.worker import TaskResult, TaskSpec, execute_task
from strapcal.schemas import CONTRACT_VERSION

__all__ = [
    "Instance",
    "InstanceStatus",
    "RunReport",
    "VerifyReport",
    "build_instances",
    "interrupted_run",
    "pending_writes",
    "published_paths",
    "run_pipeline",
    "select",
    "status_pipeline",
    "verify_pipeline",
]


@dataclass
class Instance:
    """One node of the instance DAG: ``stage@unit`` (foreach) or ``stage`` (collect)."""

    id: str
    decl: StageDecl
    unit: str | None
    #: role -> (stacked, [(upstream instance id, output name), ...])
    inputs: dict[str, tuple[bool, list[tuple[str, str]]]]
    upstream: tuple[str, ...]
    downstream: list[str] = field(default_factory=list)


#: Source stages that read ``datasets/<unit>/<session>/`` as recording sessions (the layout of
#: :mod:`strapcal.datasets`): for them a session folder without session.yaml is an error. Other
#: source stages (plugins) read the unit folder as they please.
SESSION_SOURCE_STAGES = frozenset({"ingest.datasets"})

#: Input role through which the engine tells a stage which upstream instances failed.
FAILURES_ROLE = "failures"

#: Columns of the ``failures`` table (all strings; ``unit`` null for collect instances).
FAILURES_COLUMNS = ("unit", "stage", "instance", "error")


def accepts_failures(decl: StageDecl) -> bool:
    """Stages with an optional ``failures`` input (reports) run even when upstream failed.

    With ``--keep-going``, such an instance runs with the inputs that exist and a ``failures``
    table naming what failed and why, so a unit whose fit failed still gets a certificate that
    says so. Collect stages also run on the units that succeeded when a per-unit upstream
    failed (the failed units are left out of their stacked inputs).
    """
    return FAILURES_ROLE in decl.spec.optional_inputs


def build_instances(pipe: Pipeline) -> dict[str, Instance]:
    """All instances of the pipeline, in a topological order."""
    out: dict[str, Instance] = {}

    def ids_of(name: str, unit: str | None) -> tuple[bool, list[str]]:
        up = pipe.stages[name]
        if up.fanout == "collect":
            return False, [name]
        if unit is not None:
            return False, [f"{name}@{unit}"]
        return True, [f"{name}@{u}" for u in pipe.units]

    for name in pipe.order:
        decl = pipe.stages[name]
        units: Iterable[str | None] = pipe.units if decl.fanout == "foreach" else [None]
        for unit in units:
            iid = f"{name}@{unit}" if unit is not None else name
            inputs: dict[str, tuple[bool, list[tuple[str, str]]]] = {}
            ups: set[str] = set()
            for dep in decl.deps:
                stacked, ids = ids_of(dep.stage, unit)
                inputs[dep.role] = (stacked, [(i, dep.output) for i in ids])
                ups.update(ids)
            out[iid] = Instance(iid, decl, unit, inputs, tuple(sorted(ups)))
    for inst in out.values():
        for up in inst.upstream:
            out[up].downstream.append(inst.id)
    return out


def select(
    pipe: Pipeline, instances: Mapping[str, Instance], targets: Iterable[str]
) -> tuple[list[str], set[str]]:
    """(instances to consider in topological order, the target instances) for ``targets``."""
    targets = list(targets)
    if not targets:
        ids = list(instances)
        return ids, set(ids)
    chosen: set[str] = set()
    for target in targets:
        name, _, unit = target.partition("@")
        if name not in pipe.stages:
            close = difflib.get_close_matches(name, list(pipe.stages), n=3)
            hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
            raise ConfigError(f"target {target!r}: no stage {name!r} in pipeline.yaml{hint}")
        decl = pipe.stages[name]
        if unit:
            if decl.fanout == "collect":
                raise ConfigError(f"target {target!r}: {name!r} is a collect stage; use {name!r}")
            if unit not in pipe.units:
                close = difflib.get_close_matches(unit, list(pipe.units), n=3)
                hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
                raise ConfigError(f"target {target!r}: unknown unit {unit!r}{hint}")
            chosen.add(f"{name}@{unit}")
        else:
            chosen.update(i for i, inst in instances.items() if inst.decl.name == name)
    closure: set[str] = set()
    stack = list(chosen)
    while stack:
        iid = stack.pop()
        if iid in closure:
            continue
        closure.add(iid)
        stack.extend(instances[iid].upstream)
    return [i for i in instances if i in closure], chosen


# ------------------------------------------------------------------------------------ resolution
@dataclass
class _Resolved:
    key: str
    components: dict[str, Any]
    sources: dict[str, tuple[str, str]]
    inputs: dict[str, tuple[bool, list[tuple[str, str]]]]
    record: dict[str, Any] | None


class _RecordIndex:
    """The run records of the instances in pipeline.lock, in one file read once per run.

    Each run record stays a file of its own (``.strapcal/runs/<key>.json``, the source of
    truth); the index only spares a no-op run thousands of small reads. An indexed record
    equals its file (both are written together and a key's record never changes meaning), and
    whatever a record names is verified against the stat cache before it is trusted, so a
    stale or lost index costs at most a recompute. It is rewritten at the end of a run to hold
    exactly the records of the lock's entries.
    """

    FILE = "records-index.json"

    def __init__(self, root: Path) -> None:
        self.root = root
        self.path = os.path.join(root, STATE_DIR, self.FILE)
        self.records: dict[str, dict[str, Any]] = {}
        try:
            with open(self.path, "rb") as fh:
                data = json.loads(fh.read())
            if isinstance(data, dict) and data.get("schema") == RECORD_INDEX_SCHEMA:
                self.records = data.get("records", {})
        except (FileNotFoundError, ValueError):
            pass
        self.dirty = False

    def get(self, key: str) -> dict[str, Any] | None:
        rec = self.records.get(key)
        if rec is None:
            rec = read_record(self.root, key)
            if rec is not None:
                self.records[key] = rec
                self.dirty = True
        return rec

    def put(self, key: str) -> None:
        """Index the record just written for ``key`` (read back: one format, one writer)."""
        rec = read_record(self.root, key)
        if rec is not None:
            self.records[key] = rec
            self.dirty = True

    def save(self, keep: Iterable[str]) -> None:
        wanted = set(keep)
        if set(self.records) != wanted:
            self.records = {k: v for k, v in self.records.items() if k in wanted}
            self.dirty = True
        if self.dirty:
            data = {"schema": RECORD_INDEX_SCHEMA, "records": self.records}
            atomic_write_bytes(
                Path(self.path), json.dumps(data, separators=(",", ":")).encode(), sync=False
            )
            self.dirty = False


RECORD_INDEX_SCHEMA = 1


class _Resolver:
    """Computes keys and checks the cache, with per-stage caching of code and params."""

    def __init__(self, pipe: Pipeline, instances: Mapping[str, Instance], stat: StatCache) -> None:
        self.pipe = pipe
        self.records = _RecordIndex(pipe.root)
        self.instances = instances
        self.stat = stat
        self._code: dict[str, dict[str, str]] = {}
        self._params: dict[str, Any] = {}
        self._params_text: dict[str, str] = {}
        self._stage_text: dict[str, str] = {}
        self._profile: dict[str, tuple[str, dict[str, Any]]] = {}
        self._protocols: dict[str, tuple[str, str]] | None = None
        self.root_s = str(pipe.root)

    def code(self, decl: StageDecl) -> dict[str, str]:
        if decl.name not in self._code:
            self._code[decl.name] = stage_code(decl.spec)
        return self._code[decl.name]

    def params(self, decl: StageDecl) -> Any:
        if decl.name not in self._params:
            self._params[decl.name] = params_json(decl.params)
        return self._params[decl.name]

    def params_json(self, decl: StageDecl) -> str:
        """Canonical JSON of the stage's params, encoded once per stage (they are per stage)."""
        if decl.name not in self._params_text:
            self._params_text[decl.name] = canonical_json(self.params(decl))
        return self._params_text[decl.name]

    def lock_profile(self, decl: StageDecl, comps: Mapping[str, Any]) -> tuple[str, dict[str, Any]]:
        """The stage's lock profile (stage, params as locked, code) and its id, once per stage."""
        if decl.name not in self._profile:
            prof = {
                "stage": comps["stage"],
                "params": lock_params(comps["params"]),
                "code": comps["code"],
            }
            self._profile[decl.name] = (profile_id(prof), prof)
        return self._profile[decl.name]

    def _hash(self, rel: str, st: os.stat_result | None = None) -> str:
        digest = self.stat.hash(rel, st=st)
        if digest is None:
            raise ConfigError(f"source file {rel} disappeared during the run")
        return digest

    def protocols(self) -> dict[str, tuple[str, str]]:
        if self._protocols is None:
            found: dict[str, tuple[str, str]] = {}
            pdir = self.pipe.root / "protocols"
            if pdir.is_dir():
                for e in sorted(os.scandir(pdir), key=lambda e: e.name):
                    if e.is_file() and e.name.endswith((".yaml", ".yml")):
                        rel = f"protocols/{e.name}"
                        found[rel] = (rel, self._hash(rel, e.stat()))
            self._protocols = found
        return self._protocols

    def sources(self, unit: str, *, sessions: bool = False) -> dict[str, tuple[str, str]]:
        """Every (non-hidden) file under datasets/<unit>/ plus the project's protocols.

        A folder that is a symlink leading outside the project is an error naming the path;
        with ``sessions`` (a stage that reads the datasets layout, see
        :data:`SESSION_SOURCE_STAGES`) so is a session folder (``datasets/<unit>/<session>/``)
        without session.yaml: a skipped folder would silently drop a recording.
        """
        from strapcal.datasets import SESSION_FILE, check_dataset_link, missing_session_file

        found: dict[str, tuple[str, str]] = {}
        prefix = f"datasets/{unit}/"
        top = os.path.join(self.root_s, "datasets", unit)
        check_dataset_link(top, project=self.root_s)
        seen = {os.path.realpath(top)}
        stack = [(top, "")]
        while stack:
            d, sub = stack.pop()
            try:
                entries = list(os.scandir(d))
            except FileNotFoundError:
                continue
            for e in entries:
                if e.name.startswith("."):
                    continue
                name = sub + e.name
                if e.is_dir():
                    if e.is_symlink():
                        check_dataset_link(e.path, project=self.root_s)
                        real = os.path.realpath(e.path)
                        if real in seen:
                            continue  # a link back to a folder already read
                        seen.add(real)
                    if (
                        sessions
                        and not sub
                        and not os.path.isfile(os.path.join(e.path, SESSION_FILE))
                    ):
                        raise missing_session_file(f"{prefix}{e.name}")
                    stack.append((e.path, name + "/"))
                elif e.is_file():
                    rel = prefix + name
                    found[name] = (rel, self._hash(rel, e.stat()))
        found.update(self.protocols())
        return dict(sorted(found.items()))

    def resolve(
        self,
        iid: str,
        outputs: Mapping[str, Mapping[str, ObjectRef]],
        failures: Mapping[str, str] | None = None,
    ) -> _Resolved:
        """Key, components and task inputs of ``iid``.

        ``failures`` (upstream instance -> error) is given for an instance that runs although
        some of its upstream failed (see :func:`accepts_failures`): inputs of dead upstreams are
        left out (stacked inputs keep the units that succeeded) and the failures are passed as
        the ``failures`` table, whose hash enters the key.
        """
        inst = self.instances[iid]
        decl = inst.decl
        in_hashes: dict[str, str | list[str]] = {}
        task_inputs: dict[str, tuple[bool, list[tuple[str, str]]]] = {}
        for role, (stacked, refs) in inst.inputs.items():
            objs = [outputs[up][out] for up, out in refs if up in outputs]
            if not objs and (not stacked or failures):
                continue  # only reachable for an instance that tolerates failed upstream
            task_inputs[role] = (stacked, [(o.path, o.hash) for o in objs])
            in_hashes[role] = [o.hash for o in objs] if stacked else objs[0].hash
        if failures:
            ref = self.failures_object(failures)
            task_inputs[FAILURES_ROLE] = (False, [(ref.path, ref.hash)])
            in_hashes[FAILURES_ROLE] = ref.hash
        sources = (
            self.sources(inst.unit, sessions=decl.spec.name in SESSION_SOURCE_STAGES)
            if decl.spec.sources and inst.unit is not None
            else {}
        )
        comps = key_components(
            spec=decl.spec,
            params=self.params(decl),
            code=self.code(decl),
            unit=inst.unit,
            inputs=in_hashes,
            sources={name: h for name, (_, h) in sources.items()},
        )
        if decl.name not in self._stage_text:
            self._stage_text[decl.name] = stage_json(comps)
        key = instance_key(
            comps, params_json=self.params_json(decl), stage_json=self._stage_text[decl.name]
        )
        return _Resolved(key, comps, sources, task_inputs, self.records.get(key))

    def failures_object(self, failures: Mapping[str, str]) -> ObjectRef:
        """Store the ``failures`` table (unit, stage, instance, error) as an object."""
        import polars as pl

        rows = []
        for up, error in sorted(failures.items()):
            stage, _, unit = up.partition("@")
            rows.append({"unit": unit or None, "stage": stage, "instance": up, "error": error})
        frame = pl.DataFrame(rows, schema={c: pl.String for c in FAILURES_COLUMNS})
        data = parquet_bytes(frame)
        digest = sha256_bytes(data)
        rel = object_relpath("_failures", digest, ".parquet")
        if self.stat.hash(rel) != digest:
            atomic_write_bytes(self.pipe.root / rel, data)
            self.stat.remember(rel, digest)
        return ObjectRef(digest, rel, len(data))

    def valid_outputs(
        self, record: Mapping[str, Any], *, verify: bool = False
    ) -> dict[str, ObjectRef] | None:
        """The record's outputs if every object is present and intact (corrupt ones are removed).

        ``verify`` rehashes every object instead of trusting the stat cache.
        """
        refs = {}
        ok = True
        for name, o in record["outputs"].items():
            ref = ObjectRef(o["hash"], o["path"], int(o["size"]))
            digest = self.stat.hash(ref.path, verify=verify)
            if digest != ref.hash:
                ok = False
                if digest is not None:  # corrupted: never trusted, removed, recomputed
                    with contextlib.suppress(FileNotFoundError):
                        os.unlink(self.pipe.root / ref.path)
                    self.stat.forget(ref.path)
            refs[name] = ref
        return refs if ok else None


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: value}


def why_changed(
    comps: Mapping[str, Any], entry: Mapping[str, Any] | None, lock: Mapping[str, Any]
) -> list[str]:
    """Human-readable differences between current key components and a lock entry."""
    if entry is None:
        return ["never run (not in pipeline.lock)"]
    reasons: list[str] = []
    old_p, new_p = _flat(entry.get("params", {})), _flat(lock_params(comps["params"]))
    for k in sorted(set(old_p) | set(new_p)):
        if old_p.get(k, "<unset>") != new_p.get(k, "<unset>"):
            reasons.append(f"param {k}: {old_p.get(k, '<unset>')!r} -> {new_p.get(k, '<unset>')!r}")
    old_c, new_c = entry.get("code", {}), comps["code"]
    for k in sorted(set(old_c) | set(new_c)):
        if old_c.get(k) != new_c.get(k):
            reasons.append(f"code changed: module {k}")
    old_i, new_i = entry.get("inputs", {}), comps["inputs"]
    for k in sorted(set(old_i) | set(new_i)):
        if old_i.get(k) != new_i.get(k):
            reasons.append(f"input {k!r} changed")
    old_s, new_s = entry.get("sources", {}), comps["sources"]
    for k in sorted(set(old_s) | set(new_s)):
        if k not in old_s:
            reasons.append(f"source file added: {k}")
        elif k not in new_s:
            reasons.append(f"source file removed: {k}")
        elif old_s[k] != new_s[k]:
            reasons.append(f"source file changed: {k}")
    old_l = lock.get("libraries", {})
    for k, v in comps["libraries"].items():
        if k in old_l and old_l[k] != v:
            reasons.append(f"library {k}: {old_l[k]} -> {v}")
    if lock.get("strapcal") not in (None, comps["strapcal"]):
        reasons.append(f"strapcal: {lock.get('strapcal')} -> {comps['strapcal']}")
    if lock.get("key_scheme") not in (None, comps["key_scheme"]):
        reasons.append(f"key scheme: {lock.get('key_scheme')} -> {comps['key_scheme']}")
    if lock.get("contract") not in (None, comps["contract"]):
        reasons.append(f"contract version: {lock.get('contract')} -> {comps['contract']}")
    if entry.get("stage") not in (None, comps["stage"]):
        reasons.append(f"stage: {entry.get('stage')} -> {comps['stage']}")
    return reasons


def _lock_entry(
    profile: tuple[str, Mapping[str, Any]],
    comps: Mapping[str, Any],
    key: str,
    outs: Mapping[str, ObjectRef],
    metrics: Mapping[str, float],
) -> dict[str, Any]:
    pid, prof = profile
    entry: dict[str, Any] = {
        "key": key,
        "profile": pid,
        **prof,
        "inputs": comps["inputs"],
        "sources": comps["sources"],
        "outputs": {n: r.hash for n, r in outs.items()},
    }
    if metrics:
        entry["metrics"] = dict(metrics)
    return entry


# ------------------------------------------------------------------------------------------- run
@dataclass
class RunReport:
    """What a run did (also the engine's own record of which stage functions executed)."""

    executed: list[str] = field(default_factory=list)
    cached: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)
    #: unit -> why its certificate has no coefficients of the certified method (see
    #: :func:`strapcal.report.unit.certified_gaps`); the run then did not calibrate the unit
    incomplete: dict[str, str] = field(default_factory=dict)
    would_run: dict[str, str] = field(default_factory=dict)
    #: (dry run) cached instance -> what the run would still write for it (lock entry,
    #: published copies), e.g. after a run that was killed before it finished
    would_publish: dict[str, str] = field(default_factory=dict)
    #: (dry run) what an interrupted run left behind, see :func:`interrupted_run`
    interrupted: str | None = None
    published: list[str] = field(default_factory=list)
    #: instances that succeeded in a run that failed (without --keep-going): cached, but not
    #: published nor recorded in pipeline.lock, which the failed run leaves as it was
    held_back: list[str] = field(default_factory=list)
    lock_written: bool = False
    dry_run: bool = False
    wall_seconds: float = 0.0
    #: per executed instance: engine time outside the stage function (driver + worker side)
    overhead_seconds: dict[str, float] = field(default_factory=dict)
    stage_seconds: dict[str, float] = field(default_factory=dict)
    #: per executed instance: store I/O (read+parse inputs, encode+hash+fsync'd write of outputs)
    io_seconds: dict[str, float] = field(default_factory=dict)
    worker_peak_rss_kb: int = 0

    @property
    def ok(self) -> bool:
        """True when nothing failed."""
        return not self.failed

    def to_json(self) -> dict[str, Any]:
        """Plain-data form (``--json``)."""
        return {
            "ok": self.ok,
            "dry_run": self.dry_run,
            "executed": sorted(self.executed),
            "cached": sorted(self.cached),
            "failed": dict(sorted(self.failed.items())),
            "skipped": sorted(self.skipped),
            "incomplete": dict(sorted(self.incomplete.items())),
            "would_run": dict(sorted(self.would_run.items())),
            "would_publish": dict(sorted(self.would_publish.items())),
            "interrupted": self.interrupted,
            "published": sorted(self.published),
            "held_back": sorted(self.held_back),
            "lock_written": self.lock_written,
            "wall_seconds": self.wall_seconds,
        }


class _Progress:
    def __init__(self, enabled: bool, counts: Mapping[str, int]) -> None:
        self.bar: Any = None
        self.tasks: dict[str, Any] = {}
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
        )

        self.bar = Progress(
            TextColumn("{task.description:<24}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=Console(stderr=True),
            transient=False,
        )
        for stage_name, n in counts.items():
            self.tasks[stage_name] = self.bar.add_task(stage_name, total=n)
        self.bar.start()

    def advance(self, stage_name: str) -> None:
        if self.bar is not None:
            self.bar.advance(self.tasks[stage_name])

    def stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def published_paths(inst: Instance) -> dict[str, str]:
    """Output name -> the project-relative path its published copy lives at."""
    return {
        out_name: template.format(unit=inst.unit) if inst.unit is not None else template
        for out_name, template in inst.decl.publish.items()
    }


def pending_writes(
    stat: StatCache,
    inst: Instance,
    key: str,
    refs: Mapping[str, ObjectRef],
    entry: Mapping[str, Any] | None,
    *,
    verify: bool = False,
) -> list[str]:
    """What a run would still write for an instance whose outputs are cached: its entry in
    pipeline.lock and its published copies, when those on disk are not this result.

    A run killed after computing an instance but before publishing and writing the lock leaves
    exactly this behind; so does a result that is cached from before while the lock records
    another one (a param changed and changed back).
    """
    out = []
    if entry is None:
        out.append("pipeline.lock has no entry for it")
    elif entry.get("key") != key:
        out.append(f"pipeline.lock records another result (key {str(entry.get('key'))[:12]})")
    for out_name, rel in published_paths(inst).items():
        digest = stat.hash(rel, verify=verify)
        if digest != refs[out_name].hash:
            what = "missing" if digest is None else "another result"
            out.append(f"{rel} is not this output ({what})")
    return out


def _stage_copies(
    root: Path,
    stat: StatCache,
    inst: Instance,
    outs: Mapping[str, ObjectRef],
    *,
    verify: bool = False,
) -> list[tuple[str, str, str]]:
    """Write the published copies of ``inst`` that differ from its outputs to temp files:
    ``(temp file, path, hash)`` each, for :func:`_install_copies`. A corrupted object is a
    :class:`ConfigError`; a full disk an ``OSError``; either way no temp file is left."""
    staged: list[tuple[str, str, str]] = []
    try:
        for out_name, rel in published_paths(inst).items():
            ref = outs[out_name]
            if stat.hash(rel, verify=verify) == ref.hash:
                continue
            data = (root / ref.path).read_bytes()
            if sha256_bytes(data) != ref.hash:
                raise ConfigError(
                    f"cannot publish {rel}: object {ref.path} is corrupted; run again"
                )
            staged.append((write_temp(root / rel, data), rel, ref.hash))
    except BaseException:
        for tmp, _, _ in staged:
            discard_temp(tmp)
        raise
    return staged


def _install_copies(
    root: Path, stat: StatCache, staged: Iterable[tuple[str, str, str]]
) -> list[str]:
    done = []
    for tmp, rel, digest in staged:
        install_temp(tmp, root / rel)
        stat.remember(rel, digest)
        done.append(rel)
    return done


def _lock_digest(doc: Mapping[str, Any]) -> str:
    """A digest that changes whenever the lock's text would.

    An entry's params, code, inputs and sources all enter its key, so the key, outputs and
    metrics of every entry (plus the header) determine the whole document; encoding just those
    keeps a no-op run of thousands of instances fast (a simulator's params alone are kilobytes).
    """
    head = {k: v for k, v in doc.items() if k != "instances"}
    body = [
        (iid, e["key"], e["outputs"], e.get("metrics", {}))
        for iid, e in sorted(doc["instances"].items())
    ]
    return sha256_bytes(canonical_json([head, body]).encode())


def _stage_lock(
    root: Path, stat: StatCache, doc: dict[str, Any]
) -> tuple[str, dict[str, Any], str] | None:
    """Write the lock ``doc`` to a temp file: ``(temp file, stored form, digest)``, or ``None``
    when pipeline.lock already holds it (or nothing succeeded and there is no lock yet)."""
    digest = _lock_digest(doc)
    try:
        st = os.stat(root / LOCK_FILE)
        sig = stat_signature(st)
    except FileNotFoundError:
        sig = None
    if sig is None and not doc["instances"]:
        return None  # nothing succeeded yet: no lock to write
    if (
        stat.extra.get("lock_digest") == digest
        and sig is not None
        and stat.extra.get("lock_stat") == sig
    ):
        return None
    stored = compact(doc)
    return stage_lock_text(root, dump_lock(stored, stored=True)), stored, digest


def _install_lock(root: Path, stat: StatCache, staged: tuple[str, dict[str, Any], str]) -> None:
    tmp, stored, digest = staged
    install_lock(root, tmp, doc=stored)
    st = os.stat(root / LOCK_FILE)
    stat.extra["lock_digest"] = digest
    stat.extra["lock_stat"] = stat_signature(st)
    stat.dirty = True


class _Abort(Exception):
    """Publishing stopped: every temp file is discarded and nothing is installed."""


def _os_line(exc: OSError) -> str:
    where = f"{exc.filename}: " if exc.filename else ""
    return f"{where}{exc.strerror or exc}"


def _lock_doc(
    lock_old: Callable[[], Mapping[str, Any]],
    instances: Mapping[str, Instance],
    new_entries: Mapping[str, Any],
    *,
    complete: bool,
) -> dict[str, Any]:
    """The lock after a run: the new entry of every instance that succeeded (ran or cached),
    the previous entry of every other one.

    An instance that failed, was skipped or was not selected produced nothing on disk, so its
    previous entry still describes its objects in stages/ and its published copies: the lock is
    only ever rewritten for what succeeded. Entries of instances no longer in the pipeline are
    removed only by a run that did not fail (``complete``), so a failed run changes no entry it
    did not replace.
    """
    missing = not complete or any(iid not in new_entries for iid in instances)
    old_doc = lock_old() if missing else {}
    old = old_doc.get("instances", {}) or {}
    entries = {}
    for iid in instances:
        if iid in new_entries:
            entries[iid] = new_entries[iid]
        elif iid in old:
            entries[iid] = old[iid]
    if not complete:
        for iid, entry in old.items():
            entries.setdefault(iid, entry)
        if old_doc and _same_entries(entries, old):
            # nothing succeeded that the lock did not already hold: not even its header
            # (library versions of this interpreter) changes
            return dict(old_doc)
    return {
        "schema": LOCK_SCHEMA,
        "key_scheme": KEY_SCHEME,
        "contract": CONTRACT_VERSION,
        "strapcal": __version__,
        "libraries": library_versions(),
        "instances": entries,
    }


def _same_entries(new: Mapping[str, Any], old: Mapping[str, Any]) -> bool:
    """Whether two lock entry maps hold the same results (keys and outputs per instance)."""
    if set(new) != set(old):
        return False
    return all(
        new[i].get("key") == old[i].get("key") and new[i].get("outputs") == old[i].get("outputs")
        for i in new
    )


def run_pipeline(
    pipe: Pipeline,
    *,
    targets: Iterable[str] = (),
    executor: ExecutorKind = "processes",
    jobs: int | None = None,
    address: str | None = None,
    force: bool = False,
    dry_run: bool = False,
    keep_going: bool = False,
    quiet: bool = False,
    verify: bool = False,
) -> RunReport:
    """Bring the selected instances up to date; see :func:`strapcal.api.run`."""
    t_start = time.perf_counter()
    targets = list(targets)
    instances = build_instances(pipe)
    order, chosen = select(pipe, instances, targets)
    forced = chosen if force else set()
    # what the user named, or with --verify everything, is rehashed instead of trusted by stat
    verified = set(order) if verify else chosen if targets else set()
    report = RunReport(dry_run=dry_run)
    root = pipe.root
    if dry_run:
        report.interrupted = interrupted_run(pipe)
        stat = StatCache(root)
        fp_key = f"fingerprints_v{FINGERPRINT_CACHE_VERSION}"
        import_fingerprints(stat.extra.get(fp_key, {}))
        lock = read_lock(root)
        resolver = _Resolver(pipe, instances, stat)
        outputs: dict[str, dict[str, ObjectRef]] = {}
        will_run: set[str] = set()
        for iid in order:
            inst = instances[iid]
            ups = [u for u in inst.upstream if u in will_run]
            if ups:
                will_run.add(iid)
                report.would_run[iid] = f"upstream {ups[0]} will run"
                continue
            res = resolver.resolve(iid, outputs)
            # read-only check: a dry run never removes a corrupted object
            refs = (
                _readonly_valid(resolver, res.record, verify=iid in verified)
                if res.record and iid not in forced
                else None
            )
            if refs is not None:
                outputs[iid] = refs
                report.cached.append(iid)
                pending = pending_writes(
                    stat,
                    inst,
                    res.key,
                    refs,
                    lock["instances"].get(iid),
                    verify=iid in verified,
                )
                if pending:
                    report.would_publish[iid] = "; ".join(pending)
                continue
            will_run.add(iid)
            if iid in forced:
                reason = "forced"
            else:
                reasons = why_changed(res.components, lock["instances"].get(iid), lock)
                reason = "; ".join(reasons) if reasons else "outputs missing from the cache"
            report.would_run[iid] = reason
        report.wall_seconds = time.perf_counter() - t_start
        return report

    with project_lock(root):
        check_lock(root)  # a lock this version cannot read is refused, never overwritten
        # A run that was killed leaves its marker behind, and maybe half-written temp files
        # (never trusted: objects are named by their hash). Clean those up before starting.
        marker = root / STATE_DIR / RUN_MARKER
        if marker.exists():
            remove_stale_temp_files(root, _written_folders(pipe), shallow=_STATE_FOLDERS)
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text(f"{os.getpid()}\n")
        stat = StatCache(root)
        fp_key = f"fingerprints_v{FINGERPRINT_CACHE_VERSION}"
        import_fingerprints(stat.extra.get(fp_key, {}))
        resolver = _Resolver(pipe, instances, stat)
        outputs = {}
        metrics_of: dict[str, dict[str, float]] = {}
        new_entries: dict[str, Any] = {}
        considered = set(order)
        waiting = {iid: {u for u in instances[iid].upstream if u in considered} for iid in order}
        ready = deque(iid for iid in order if not waiting[iid])
        running: dict[Future[TaskResult], tuple[str, _Resolved, float]] = {}
        stop = False
        retried: set[str] = set()
        counts: dict[str, int] = {}
        for iid in order:
            counts[instances[iid].decl.name] = counts.get(instances[iid].decl.name, 0) + 1
        progress = _Progress(sys.stderr.isatty() and not quiet, counts)
        jobs_n = max(1, jobs or os.cpu_count() or 1)
        capacity = 2 * jobs_n

        def finish(iid: str) -> None:
            progress.advance(instances[iid].decl.name)
            for down in instances[iid].downstream:
                if down in waiting and iid in waiting[down]:
                    waiting[down].discard(iid)
                    if not waiting[down]:
                        ready.append(down)

        #: instances that run despite failed upstream: instance -> {failed instance: error}
        failed_up: dict[str, dict[str, str]] = {}
        started: set[str] = set()

        def tolerates(down: str, via: str) -> bool:
            if not keep_going:
                return False
            decl = instances[down].decl
            if accepts_failures(decl):
                return True
            # a collect stage carries on with the units that succeeded
            return decl.fanout == "collect" and instances[via].unit is not None

        def skip_downstream(iid: str, error: str) -> None:
            stack = [(d, iid) for d in instances[iid].downstream]
            while stack:
                d, via = stack.pop()
                if d not in waiting or d in report.skipped:
                    continue
                if tolerates(d, via):
                    if accepts_failures(instances[d].decl):
                        failed_up.setdefault(d, {})[iid] = error
                    waiting[d].discard(via)
                    if not waiting[d] and d not in started:
                        ready.append(d)
                    continue
                report.skipped.append(d)
                waiting.pop(d)
                progress.advance(instances[d].decl.name)
                stack.extend((dd, d) for dd in instances[d].downstream)

        finished = False
        try:
            with contextlib.ExitStack() as stack:
                pool: Any = None
                while ready or running:
                    while ready and not stop and len(running) < capacity:
                        iid = ready.popleft()
                        if iid not in waiting or iid in started:
                            continue
                        started.add(iid)
                        t0 = time.perf_counter()
                        inst = instances[iid]
                        res = resolver.resolve(iid, outputs, failed_up.get(iid))
                        refs = None
                        if res.record is not None and iid not in forced:
                            # a target the user named is verified byte for byte
                            refs = resolver.valid_outputs(res.record, verify=iid in verified)
                        if refs is not None and res.record is not None:
                            outputs[iid] = refs
                            metrics_of[iid] = dict(res.record.get("metrics", {}))
                            new_entries[iid] = _lock_entry(
                                resolver.lock_profile(inst.decl, res.components),
                                res.components,
                                res.key,
                                refs,
                                metrics_of[iid],
                            )
                            report.cached.append(iid)
                            waiting.pop(iid)
                            finish(iid)
                            continue
                        task = TaskSpec(
                            instance=iid,
                            stage=inst.decl.name,
                            uses=inst.decl.uses,
                            unit=inst.unit,
                            units=pipe.units,
                            project=pipe.project,
                            root=str(root),
                            plugins=tuple(str(p) for p in pipe.plugins),
                            params=inst.decl.params_raw,
                            inputs=res.inputs,
                            sources=res.sources,
                            key=res.key,
                        )
                        if pool is None:  # started only when something has to run
                            pool = stack.enter_context(
                                open_executor(executor, jobs=jobs_n, address=address)
                            )
                        fut = pool.submit(execute_task, task)
                        running[fut] = (iid, res, time.perf_counter() - t0)
                    if not running:
                        break
                    done, _ = wait(list(running), return_when=FIRST_COMPLETED)
                    for fut in done:
                        iid, res, driver_s = running.pop(fut)
                        t1 = time.perf_counter()
                        try:
                            result = fut.result()
                        except BaseException as exc:  # worker died, cancelled, ...
                            result = TaskResult(
                                iid,
                                ok=False,
                                error=" ".join(f"{type(exc).__name__}: {exc}".split()),
                            )
                        if result.ok:
                            refs = {
                                n: ObjectRef(h, p, s) for n, (h, p, s) in result.outputs.items()
                            }
                            for ref in refs.values():
                                resolver.stat.remember(ref.path, ref.hash)
                            write_record(
                                root, res.key, instance=iid, outputs=refs, metrics=result.metrics
                            )
                            resolver.records.put(res.key)
                            outputs[iid] = refs
                            metrics_of[iid] = result.metrics
                            new_entries[iid] = _lock_entry(
                                resolver.lock_profile(instances[iid].decl, res.components),
                                res.components,
                                res.key,
                                refs,
                                result.metrics,
                            )
                            report.executed.append(iid)
                            report.stage_seconds[iid] = result.stage_seconds
                            report.io_seconds[iid] = result.io_seconds
                            report.worker_peak_rss_kb = max(
                                report.worker_peak_rss_kb, result.peak_rss_kb
                            )
                            report.overhead_seconds[iid] = (
                                driver_s
                                + (time.perf_counter() - t1)
                                + result.total_seconds
                                - result.stage_seconds
                            )
                            waiting.pop(iid)
                            finish(iid)
                        elif result.corrupt and iid not in retried:
                            # An input object was corrupted after the driver checked it: drop it
                            # and recompute its producer, then this instance.
                            retried.add(iid)
                            started.discard(iid)
                            for rel in result.corrupt:
                                with contextlib.suppress(FileNotFoundError):
                                    os.unlink(root / rel)
                                resolver.stat.forget(rel)
                                for up in instances[iid].upstream:
                                    if any(r.path == rel for r in outputs.get(up, {}).values()):
                                        outputs.pop(up, None)
                                        new_entries.pop(up, None)
                                        report.cached = [c for c in report.cached if c != up]
                                        waiting[up] = set()
                                        waiting[iid].add(up)
                                        started.discard(up)
                                        ready.append(up)
                        else:
                            report.failed[iid] = result.error
                            waiting.pop(iid, None)
                            progress.advance(instances[iid].decl.name)
                            skip_downstream(iid, result.error)
                            if not keep_going:
                                stop = True
                                for f in list(running):
                                    if f.cancel():
                                        cid = running.pop(f)[0]
                                        waiting.pop(cid, None)
                    if stop and not running:
                        break
            finished = True
        finally:
            progress.stop()
            # never started because a failure stopped the run
            report.skipped.extend(i for i in order if i in waiting and i not in report.skipped)
            # A run that failed (without --keep-going) or was interrupted publishes nothing and
            # leaves pipeline.lock as it was: what it finished stays cached for the next run.
            # Otherwise every published copy and the lock are first written to temp files (a
            # full disk fails here, changing nothing), then renamed into place.
            record = finished and (keep_going or not report.failed)
            copies: list[tuple[str, str, str]] = []
            staged_lock = None
            if record:
                try:
                    for iid in order:
                        if iid not in outputs or iid not in new_entries:
                            continue
                        try:
                            copies += _stage_copies(
                                root,
                                resolver.stat,
                                instances[iid],
                                outputs[iid],
                                verify=iid in verified,
                            )
                        except ConfigError as exc:  # a corrupted object: this instance fails
                            report.failed.setdefault(iid, f"publish failed: {exc}")
                            new_entries.pop(iid, None)  # its published copies are not its outputs
                            if not keep_going:
                                raise _Abort from None
                        except OSError as exc:
                            report.failed.setdefault(iid, f"publish failed: {_os_line(exc)}")
                            raise _Abort from None
                    lock_doc = _lock_doc(
                        lambda: read_lock(root), instances, new_entries, complete=not report.failed
                    )
                    try:
                        staged_lock = _stage_lock(root, resolver.stat, lock_doc)
                    except OSError as exc:
                        report.failed.setdefault(LOCK_FILE, _os_line(exc))
                        raise _Abort from None
                except _Abort:
                    for tmp, _, _ in copies:
                        discard_temp(tmp)
                    copies, record = [], False
            if finished:
                report.incomplete = _certificate_gaps(root, instances, outputs)
            if record:
                report.published = _install_copies(root, resolver.stat, copies)
                if staged_lock is not None:
                    _install_lock(root, resolver.stat, staged_lock)
                    report.lock_written = True
                keep = [e["key"] for e in lock_doc["instances"].values()]
            else:
                old_entries = read_lock(root)["instances"]
                report.held_back = sorted(
                    iid
                    for iid, e in new_entries.items()
                    if old_entries.get(iid, {}).get("key") != e["key"]
                )
                keep = [e["key"] for e in old_entries.values()]
                keep += [e["key"] for e in new_entries.values()]
            # engine state: an accelerator; a full disk here costs the next run some hashing
            with contextlib.suppress(OSError):
                resolver.records.save(keep)
                fps = export_fingerprints()
                if resolver.stat.extra.get(fp_key) != fps:
                    resolver.stat.extra[fp_key] = fps
                    resolver.stat.dirty = True
                resolver.stat.save()
        marker.unlink(missing_ok=True)  # reached only when the run finished writing
    report.wall_seconds = time.perf_counter() - t_start
    return report


def _certificate_gaps(
    root: Path, instances: Mapping[str, Instance], outputs: Mapping[str, Mapping[str, ObjectRef]]
) -> dict[str, str]:
    """Unit -> why it has no coefficients of its certified method, from the certificates
    (the per-unit HTML outputs carrying a verdict) this run wrote or reused."""
    from strapcal.report.unit import read_verdict

    gaps: dict[str, str] = {}
    for iid, refs in outputs.items():
        inst = instances[iid]
        if inst.unit is None:
            continue
        for ref in refs.values():
            if not ref.path.endswith(".html"):
                continue
            try:
                verdict = read_verdict((root / ref.path).read_bytes())
            except OSError:
                continue
            if verdict and verdict.get("gaps"):
                method = verdict.get("method", "")
                gaps[inst.unit] = f"no {method} coefficients: " + "; ".join(
                    str(g) for g in verdict["gaps"]
                )
    return dict(sorted(gaps.items()))


#: Marker file of a run in progress (under ``.strapcal/``).
RUN_MARKER = "run-in-progress"


def interrupted_run(pipe: Pipeline) -> str | None:
    """One line on a run that did not finish, or ``None``.

    A run leaves :data:`RUN_MARKER` behind only when it was killed (it removes the marker even
    when a stage failed). Its finished instances are cached, but it published nothing and did
    not write pipeline.lock, so reports/ and the lock may still be those of the run before; the
    next run completes it. A run that holds the project lock right now is reported as running.
    """
    root = pipe.root
    try:
        pid = (root / STATE_DIR / RUN_MARKER).read_text().strip() or "?"
    except (FileNotFoundError, UnicodeDecodeError):
        return None
    holder = lock_holder(root)
    if holder is not None:
        return f"a run (pid {holder}) is in progress; what it has not finished shows as stale"
    temps = len(stale_temp_files(root, _written_folders(pipe), shallow=_STATE_FOLDERS))
    left = (
        f"; it left {temps} unfinished temporary file{'s' if temps != 1 else ''}" if temps else ""
    )
    return (
        f"the last run (pid {pid}) was interrupted (killed, or it could not write its results): "
        f"what it computed is cached, but reports/ and pipeline.lock may not show it{left}; "
        "'strapcal run' completes it"
    )


#: Folders the driver writes single files into (pipeline.lock, the stat cache, run records):
#: a killed run's temp files there are removed without walking the project.
_STATE_FOLDERS = (".", STATE_DIR, f"{STATE_DIR}/runs")


def _written_folders(pipe: Pipeline) -> list[str]:
    """The folders a run writes into: ``stages/`` and the publish folders."""
    folders = {"stages"}
    for decl in pipe.stages.values():
        for template in decl.publish.values():
            parent = os.path.dirname(template.replace("{unit}", "x"))
            if parent and ".." not in parent.split("/"):
                folders.add(parent)
    return sorted(folders)


# ---------------------------------------------------------------------------------------- status
@dataclass(frozen=True)
class InstanceStatus:
    """Status of one instance against the cache and pipeline.lock."""

    instance: str
    #: "up to date"; "stale" (a run computes it); "unpublished" (cached, but pipeline.lock or
    #: its published copies on disk are not this result: a run only writes them)
    state: str
    reasons: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        return {"instance": self.instance, "state": self.state, "reasons": list(self.reasons)}


def status_pipeline(pipe: Pipeline, *, targets: Iterable[str] = ()) -> list[InstanceStatus]:
    """Per instance: up to date (cached outputs for the current key) or stale, and why.

    The objects of the targets, when some are named, are rehashed: one whose bytes no longer
    match is reported stale as corrupt.
    """
    targets = list(targets)
    instances = build_instances(pipe)
    order, chosen = select(pipe, instances, targets)
    verified = chosen if targets else set()
    stat = StatCache(pipe.root)
    lock = read_lock(pipe.root)
    resolver = _Resolver(pipe, instances, stat)
    outputs: dict[str, dict[str, ObjectRef]] = {}
    out: list[InstanceStatus] = []
    stale: set[str] = set()
    for iid in order:
        inst = instances[iid]
        entry = lock["instances"].get(iid)
        ups = [u for u in inst.upstream if u in stale]
        if ups:
            stale.add(iid)
            reasons = [f"upstream {u} is stale" for u in ups[:3]] + (
                [f"... and {len(ups) - 3} more"] if len(ups) > 3 else []
            )
            if entry is not None:
                own = {
                    "params": params_json(inst.decl.params),
                    "code": stage_code(inst.decl.spec),
                }
                fake = {
                    **entry,
                    **{"inputs": entry.get("inputs", {}), "sources": entry.get("sources", {})},
                }
                comps = {
                    **own,
                    "inputs": fake["inputs"],
                    "sources": fake["sources"],
                    "libraries": library_versions(),
                    "strapcal": __version__,
                    "key_scheme": KEY_SCHEME,
                    "contract": CONTRACT_VERSION,
                    "stage": inst.decl.uses,
                }
                reasons = why_changed(comps, entry, lock) + reasons
            out.append(InstanceStatus(iid, "stale", tuple(reasons)))
            continue
        res = resolver.resolve(iid, outputs)
        refs = None
        corrupt: list[str] = []
        if res.record is not None:
            refs = _readonly_valid(resolver, res.record, verify=iid in verified, corrupt=corrupt)
        if refs is not None:
            outputs[iid] = refs
            pending = pending_writes(stat, inst, res.key, refs, entry, verify=iid in verified)
            if pending:
                out.append(InstanceStatus(iid, "unpublished", tuple(pending)))
            else:
                out.append(InstanceStatus(iid, "up to date"))
            continue
        stale.add(iid)
        reasons = [
            f"output {rel} is corrupt (its bytes no longer match its hash)" for rel in corrupt
        ]
        reasons += why_changed(res.components, entry, lock)
        if not reasons:
            reasons = ["outputs missing from the cache (or corrupted)"]
        out.append(InstanceStatus(iid, "stale", tuple(reasons)))
    return out


def _readonly_valid(
    resolver: _Resolver,
    record: Mapping[str, Any],
    *,
    verify: bool = False,
    corrupt: list[str] | None = None,
) -> dict[str, ObjectRef] | None:
    """The record's outputs if all are intact (nothing removed); ``verify`` rehashes them, and
    the paths of objects present with other bytes are appended to ``corrupt``."""
    refs = {}
    for name, o in record["outputs"].items():
        ref = ObjectRef(o["hash"], o["path"], int(o["size"]))
        digest = resolver.stat.hash(ref.path, verify=verify)
        if digest != ref.hash:
            if digest is not None and corrupt is not None:
                corrupt.append(ref.path)
            return None
        refs[name] = ref
    return refs


# ---------------------------------------------------------------------------------------- verify
@dataclass
class VerifyReport:
    """What :func:`verify_pipeline` rehashed and what did not match."""

    objects: int = 0
    bytes: int = 0
    published: int = 0
    #: one line per problem, each naming the file and the instance
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_json(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "objects": self.objects,
            "bytes": self.bytes,
            "published": self.published,
            "problems": list(self.problems),
        }


def verify_pipeline(pipe: Pipeline) -> VerifyReport:
    """Rehash every object pipeline.lock names, and every published copy, ignoring the stat
    cache; change nothing.

    An object whose bytes no longer match its hash is corrupt; ``strapcal run --verify``
    recomputes it (and republishes a copy that differs). An entry whose run record is gone
    cannot be checked and is a problem too: the next run recomputes it.
    """
    root = pipe.root
    lock = read_lock(root)
    instances = build_instances(pipe)
    report = VerifyReport()
    for iid, entry in sorted(lock["instances"].items()):
        rec = read_record(root, str(entry.get("key", "")))
        if rec is None:
            report.problems.append(
                f"{iid}: its run record (.strapcal/runs/{str(entry.get('key', '?'))[:12]}...) "
                "is missing, so its objects cannot be checked"
            )
            continue
        for name, o in sorted(rec["outputs"].items()):
            path = str(o["path"])
            try:
                digest = sha256_file(root / path)
            except FileNotFoundError:
                report.problems.append(f"{path}: missing (output {name!r} of {iid})")
                continue
            report.objects += 1
            report.bytes += int(o["size"])
            if digest != o["hash"]:
                report.problems.append(
                    f"{path}: corrupt, its bytes no longer match its hash (output {name!r} of {iid})"
                )
        inst = instances.get(iid)
        if inst is None:
            continue
        for out_name, rel in published_paths(inst).items():
            want = entry.get("outputs", {}).get(out_name)
            try:
                digest = sha256_file(root / rel)
            except FileNotFoundError:
                report.problems.append(f"{rel}: missing (published output {out_name!r} of {iid})")
                continue
            report.published += 1
            if digest != want:
                report.problems.append(
                    f"{rel}: differs from output {out_name!r} of {iid} that pipeline.lock records"
                )
    return report
