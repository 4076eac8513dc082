"""The Python API of strapcal; the CLI is a thin layer over these calls.

Engine part: :func:`init_project`, :func:`load_project`, :func:`run`, :func:`status`, :func:`dag`,
:func:`show`, :func:`gc`, :func:`params_diff`, :func:`metrics_diff`.

Example
-------
>>> import strapcal.api as api                       # doctest: +SKIP
>>> project = api.load_project(project="my-imus")   # doctest: +SKIP
>>> report = api.run(project=project, jobs=2)       # doctest: +SKIP
>>> report.executed                                  # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
import subprocess
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from strapcal.errors import ConfigError, StrapcalError
from strapcal.pipeline.config import PIPELINE_FILE, Pipeline, load_pipeline
from strapcal.pipeline.executors import EXECUTORS, ExecutorKind
from strapcal.pipeline.lockfile import LOCK_FILE, read_lock, read_lock_text
from strapcal.pipeline.runner import (
    InstanceStatus,
    RunReport,
    VerifyReport,
    build_instances,
    interrupted_run,
    run_pipeline,
    status_pipeline,
    verify_pipeline,
)
from strapcal.pipeline.store import STATE_DIR, TMP_PREFIX, read_parquet_bytes, sha256_bytes

__all__ = [
    "DiffRow",
    "apply",
    "calibrate_file",
    "GcReport",
    "InstanceStatus",
    "Pipeline",
    "RunReport",
    "ShowResult",
    "dag",
    "gc",
    "init_project",
    "load_project",
    "metrics_diff",
    "params_diff",
    "run",
    "show",
    "status",
    "verify",
    "VerifyReport",
    "interrupted",
]


def _as_pipeline(project: Pipeline | str | os.PathLike[str] | None) -> Pipeline:
    if isinstance(project, Pipeline):
        return project
    return load_pipeline(Path(project) if project is not None else Path.cwd())


def init_project(
    *,
    path: str | os.PathLike[str],
    example: bool = False,
    protocols: tuple[str, ...] | list[str] = (),
) -> Path:
    """Create a project in ``path``: ``strapcal/templates/project/`` and a pipeline that fits
    the data.

    The pipeline's stages calibrate the sessions already under ``path/datasets/`` (by their
    protocols and temperatures: Ferraris, hand-held, 18-position, rate table, tilt sweep,
    thermal; see :mod:`strapcal.pipeline.scaffold`) and those of the ``protocols`` named, and
    its certificate certifies the method they compute. With neither, the scaffold's generic
    pipeline is written (every fit of the reference paper's procedure). With ``example=True``
    the pipeline is the self-contained example instead (``templates/example/pipeline.yaml``,
    the same as this repository's own): a simulated unit that runs with no data.

    Scaffold files that already exist (README files, .gitignore) are kept as they are.

    Raises
    ------
    ConfigError
        If ``path`` already holds a pipeline.yaml or is a non-directory, if a folder under
        ``datasets/`` is no session (no session.yaml) or a symlink leading outside the project,
        if a protocol is unknown, or if ``example`` is combined with data or ``protocols``.
    """
    from strapcal.pipeline.scaffold import pipeline_yaml, protocol_sessions, survey

    dest = Path(path)
    if dest.exists() and not dest.is_dir():
        raise ConfigError(f"{dest} exists and is not a directory")
    if (dest / PIPELINE_FILE).exists():
        raise ConfigError(f"{dest / PIPELINE_FILE} already exists: refusing to overwrite a project")
    found = survey(dest) if dest.is_dir() else []
    found += protocol_sessions(tuple(protocols), project=dest)
    if example and found:
        what = "--protocol" if protocols else f"the sessions in {dest / 'datasets'}"
        raise ConfigError(
            f"--example writes the simulated example project, which does not use {what}; "
            "drop --example (or init another folder)"
        )
    template = resources.files("strapcal") / "templates" / "project"
    files: list[tuple[str, bytes]] = []

    def walk(node: Any, rel: str) -> None:
        for child in sorted(node.iterdir(), key=lambda c: c.name):
            if child.name == "__pycache__":
                continue
            crel = f"{rel}{child.name}"
            if child.is_dir():
                walk(child, crel + "/")
            else:
                files.append((crel, child.read_bytes()))

    walk(template, "")
    pipeline: bytes | None = None
    if example:
        pipeline = (
            resources.files("strapcal") / "templates" / "example" / PIPELINE_FILE
        ).read_bytes()
    elif any(s.fit is not None for s in found):
        pipeline = pipeline_yaml(found, project=dest.resolve().name).encode()
    if pipeline is not None:
        files = [(rel, pipeline if rel == PIPELINE_FILE else data) for rel, data in files]
    for rel, data in files:
        target = dest / rel
        if rel != PIPELINE_FILE and target.exists():
            continue  # a README or .gitignore the folder already has
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    return dest


def load_project(*, project: str | os.PathLike[str] | None = None) -> Pipeline:
    """Load and validate ``<project>/pipeline.yaml`` (default: the current directory)."""
    return _as_pipeline(project)


def run(
    *,
    project: Pipeline | str | os.PathLike[str] | None = None,
    targets: tuple[str, ...] | list[str] = (),
    jobs: int | None = None,
    executor: ExecutorKind = "processes",
    address: str | None = None,
    force: bool = False,
    dry_run: bool = False,
    keep_going: bool = False,
    quiet: bool = False,
    verify: bool = False,
) -> RunReport:
    """Bring ``targets`` (``stage`` or ``stage@UNIT``; default: everything) up to date.

    Parameters
    ----------
    jobs
        Worker count for ``processes`` and a local dask cluster (default: CPU count).
    executor
        ``"inline"`` (in this process), ``"processes"`` (default) or ``"dask"``.
    address
        dask scheduler address; without it a ``LocalCluster`` is started.
    force
        Recompute the targets even when cached (their upstream is reused).
    dry_run
        Report what would run and why; change nothing.
    keep_going
        Continue with the other instances after a failure.
    verify
        Rehash every object and published copy instead of trusting the stat cache; a corrupt
        object is recomputed and a published copy that differs is rewritten.

    Returns
    -------
    RunReport
        ``executed``, ``cached``, ``failed`` (instance -> one-line error), ``skipped``.
    """
    if executor not in EXECUTORS:
        raise ConfigError(f"unknown executor {executor!r} (choose from {', '.join(EXECUTORS)})")
    if jobs is not None and jobs < 1:
        raise ConfigError(f"-j {jobs}: the number of jobs must be at least 1")
    pipe = _as_pipeline(project)
    if not pipe.units:
        raise ConfigError(
            f"{PIPELINE_FILE}: units: no unit to run (no folder of datasets/ matches the units "
            "of pipeline.yaml); import recordings with 'strapcal import' or fix 'units:'"
        )
    return run_pipeline(
        pipe,
        targets=targets,
        executor=executor,
        jobs=jobs,
        address=address,
        force=force,
        dry_run=dry_run,
        keep_going=keep_going,
        quiet=quiet,
        verify=verify,
    )


def status(
    *, project: Pipeline | str | os.PathLike[str] | None = None, targets: tuple[str, ...] = ()
) -> list[InstanceStatus]:
    """Per instance: ``"up to date"``, ``"stale"`` (a run recomputes it) or ``"unpublished"``
    (cached, but pipeline.lock or its copy in reports/ is not that result), with reasons."""
    return status_pipeline(_as_pipeline(project), targets=targets)


def interrupted(*, project: Pipeline | str | os.PathLike[str] | None = None) -> str | None:
    """One line on a run that was killed before it finished (or is running now), else ``None``."""
    return interrupted_run(_as_pipeline(project))


def verify(*, project: Pipeline | str | os.PathLike[str] | None = None) -> VerifyReport:
    """Rehash every object pipeline.lock names and every published copy; change nothing."""
    return verify_pipeline(_as_pipeline(project))


def dag(*, project: Pipeline | str | os.PathLike[str] | None = None, mermaid: bool = False) -> str:
    """The stage graph as text (``upstream -> stage``) or as a Mermaid flowchart."""
    pipe = _as_pipeline(project)
    if mermaid:
        lines = ["graph TD"]
        for name in pipe.order:
            decl = pipe.stages[name]
            shape = f'{name}["{name}<br/>{decl.uses} ({decl.fanout})"]'
            lines.append(f"    {shape}")
        for name in pipe.order:
            for dep in pipe.stages[name].deps:
                lines.append(f"    {dep.stage} -->|{dep.output}| {name}")
        return "\n".join(lines) + "\n"
    lines = []
    for name in pipe.order:
        decl = pipe.stages[name]
        fan = "foreach units" if decl.fanout == "foreach" else "collect units"
        deps = ", ".join(f"{d.role}={d.stage}.{d.output}" for d in decl.deps) or "-"
        lines.append(f"{name}  [{decl.uses}, {fan}]  <- {deps}")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class ShowResult:
    """One cached output of an instance, as recorded in pipeline.lock."""

    instance: str
    output: str
    path: Path
    hash: str
    kind: str  # "table" | "blob"
    schema: dict[str, str]
    rows: int | None
    head: str

    def to_json(self) -> dict[str, Any]:
        return {
            "instance": self.instance,
            "output": self.output,
            "path": str(self.path),
            "hash": self.hash,
            "kind": self.kind,
            "schema": self.schema,
            "rows": self.rows,
        }


def show(
    *,
    project: Pipeline | str | os.PathLike[str] | None = None,
    instance: str,
    output: str | None = None,
    n: int = 5,
) -> ShowResult:
    """Schema, head and object path of ``output`` (default: the first) of ``instance``."""
    pipe = _as_pipeline(project)
    instances = build_instances(pipe)
    if instance not in instances:
        import difflib

        close = difflib.get_close_matches(instance, list(instances), n=3)
        hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
        raise ConfigError(
            f"no instance {instance!r} (use STAGE@UNIT, or STAGE for collect stages){hint}"
        )
    entry = read_lock(pipe.root)["instances"].get(instance)
    if entry is None:
        raise ConfigError(
            f"{instance} has not been run yet (no entry in {LOCK_FILE}): run 'strapcal run {instance}'"
        )
    outs: dict[str, str] = entry.get("outputs", {})
    name = output or next(iter(instances[instance].decl.spec.outputs))
    if name not in outs:
        raise ConfigError(f"{instance} has no output {name!r} (outputs: {', '.join(sorted(outs))})")
    digest = outs[name]
    stage_dir = pipe.root / "stages" / instances[instance].decl.name / digest[:2]
    matches = sorted(stage_dir.glob(f"{digest}.*")) if stage_dir.is_dir() else []
    if not matches:
        raise ConfigError(
            f"{instance} output {name!r}: object {digest[:12]} is missing; run 'strapcal run {instance}'"
        )
    path = matches[0]
    data = path.read_bytes()
    if sha256_bytes(data) != digest:
        raise ConfigError(
            f"{path}: object is corrupted; run 'strapcal run {instance}' to recompute"
        )
    if path.suffix == ".parquet":
        frame = read_parquet_bytes(data)
        return ShowResult(
            instance,
            name,
            path,
            digest,
            "table",
            {c: str(t) for c, t in frame.schema.items()},
            frame.height,
            str(frame.head(n)),
        )
    head = data[:400].decode("utf-8", errors="replace")
    return ShowResult(instance, name, path, digest, "blob", {}, None, head)


@dataclass(frozen=True)
class GcReport:
    """Objects removed (or that would be) and the bytes freed."""

    removed: tuple[str, ...]
    bytes_freed: int
    kept: int
    dry_run: bool


def gc(
    *, project: Pipeline | str | os.PathLike[str] | None = None, dry_run: bool = False
) -> GcReport:
    """Remove objects under stages/ referenced neither by pipeline.lock nor by any run record."""
    from strapcal.pipeline.lockfile import project_lock

    pipe = _as_pipeline(project)
    root = pipe.root

    def collect() -> GcReport:
        keep: set[str] = set()
        for entry in read_lock(root)["instances"].values():
            keep.update(entry.get("outputs", {}).values())
        runs = root / STATE_DIR / "runs"
        if runs.is_dir():
            for rec_path in runs.glob("*.json"):
                try:
                    rec = json.loads(rec_path.read_bytes())
                    keep.update(o["hash"] for o in rec.get("outputs", {}).values())
                except (ValueError, KeyError, AttributeError):
                    continue
        removed: list[str] = []
        freed = 0
        kept = 0
        stages = root / "stages"
        if stages.is_dir():
            for dirpath, _dirs, files in os.walk(stages):
                for fname in sorted(files):
                    p = Path(dirpath) / fname
                    rel = p.relative_to(root).as_posix()
                    if p.parent == stages:
                        continue  # stages/README.md and the like
                    digest = fname.split(".", 1)[0]
                    if not fname.startswith(TMP_PREFIX) and digest in keep:
                        kept += 1
                        continue
                    freed += p.stat().st_size
                    removed.append(rel)
                    if not dry_run:
                        p.unlink()
        return GcReport(tuple(sorted(removed)), freed, kept, dry_run)

    if dry_run:
        return collect()
    with project_lock(root):
        return collect()


@dataclass(frozen=True)
class DiffRow:
    """One changed value between two pipeline.lock versions."""

    instance: str
    name: str
    old: Any
    new: Any

    def to_json(self) -> dict[str, Any]:
        return {"instance": self.instance, "name": self.name, "old": self.old, "new": self.new}


def _lock_at(root: Path, rev: str) -> dict[str, Any]:
    try:
        proc = subprocess.run(
            ["git", "show", f"{rev}:./{LOCK_FILE}"],
            cwd=root,
            capture_output=True,
            text=True,
            check=False,
        )
    except FileNotFoundError:
        raise StrapcalError(
            "git is not installed: params/metrics diff read pipeline.lock from git"
        ) from None
    if proc.returncode != 0:
        msg = " ".join(proc.stderr.split()) or "git show failed"
        raise ConfigError(f"cannot read {LOCK_FILE} at revision {rev!r}: {msg}")
    return read_lock_text(proc.stdout, source=f"{rev}:{LOCK_FILE}")


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: value}


def _diff(root: Path, rev: str, field_name: str) -> list[DiffRow]:
    old = _lock_at(root, rev)["instances"]
    new = read_lock(root)["instances"]
    rows = []
    for inst in sorted(set(old) | set(new)):
        a = _flat(old.get(inst, {}).get(field_name, {}))
        b = _flat(new.get(inst, {}).get(field_name, {}))
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                rows.append(DiffRow(inst, k, a.get(k), b.get(k)))
    return rows


def params_diff(
    *, project: str | os.PathLike[str] | None = None, rev: str = "HEAD"
) -> list[DiffRow]:
    """Params that differ between ``git show REV:pipeline.lock`` and the working pipeline.lock."""
    root = Path(project or Path.cwd()).resolve()
    return _diff(root, rev, "params")


def metrics_diff(
    *, project: str | os.PathLike[str] | None = None, rev: str = "HEAD"
) -> list[DiffRow]:
    """Metrics that differ between ``git show REV:pipeline.lock`` and the working pipeline.lock."""
    root = Path(project or Path.cwd()).resolve()
    return _diff(root, rev, "metrics")


def apply(
    cal: Any,
    samples: Any,
    *,
    acc_raw_unit: str,
    gyr_raw_unit: str,
    sensor_model: str | None = None,
) -> Any:
    """Apply a calibration to raw samples (see :func:`strapcal.apply.apply_calibration`).

    ``cal`` is a :class:`strapcal.calfile.Calibration` (or a path to a calibration file);
    ``samples`` a frame with the SAMPLES columns in the declared raw units. Returns calibrated
    ``acc_x..z`` [m/s^2] and ``gyr_x..z`` [deg/s] in the platform frame.
    """
    from strapcal.apply import apply_calibration
    from strapcal.calfile import read_calibration

    if isinstance(cal, str | os.PathLike):
        cal = read_calibration(Path(cal), sensor_model=sensor_model)
    return apply_calibration(
        cal,
        samples,
        acc_raw_unit=acc_raw_unit,
        gyr_raw_unit=gyr_raw_unit,
        sensor_model=sensor_model,
    )


def calibrate_file(file: str | os.PathLike[str], *, protocol: str, **options: Any) -> Any:
    """Calibrate one recording file, no project needed: what ``strapcal calibrate`` runs.

    The same readers as ``strapcal import``, the segment rule of the ``segment.detect`` stage and
    the fits of the fit stages (:mod:`strapcal.calibration.core`), so a project and this call
    give the same coefficients for the same recording. ``options`` are those of
    :func:`strapcal.calibration.file.calibrate_file` (``fmt``, ``gyro_file``, ``sections``,
    ``rate_file``, ``sensor_model``, ``raw_units``, ``sample_rate_hz``, ``site``, ``method``,
    ``require_gyro``, ...).

    Returns
    -------
    strapcal.calibration.file.FileCalibration
        ``.calibration`` (the SensorResult of every fit), ``.segments`` and ``.document()``
        (the JSON of ``strapcal calibrate --json``).

    Raises
    ------
    StrapcalError
        A one-line reason; a failed or non-converged fit is never returned.
    """
    from strapcal.calibration.file import calibrate_file as _calibrate_file

    return _calibrate_file(Path(file), protocol=protocol, **options)
