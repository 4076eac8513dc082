"""What runs in a worker: read inputs from the store, call the stage, check, write outputs.

Only a small :class:`TaskSpec` (names, params as plain data, object paths and hashes) goes to the
worker and only a :class:`TaskResult` (hashes, sizes, metrics, error text) comes back; frames never
cross a process boundary. Workers write objects (atomically, content-addressed) and nothing else.

Worker processes and the forkserver die with the run that started them (:func:`die_with_parent`):
a ``kill -9`` of the driver leaves nothing behind.
"""

from __future__ import annotations

import ctypes
import os
import resource
import signal
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "DRIVER_PID_ENV",
    "SERVER_PID_ENV",
    "TaskResult",
    "TaskSpec",
    "die_with_parent",
    "die_with_server",
    "execute_task",
]

#: Set by the driver, only while it starts the forkserver, to its own pid: the forkserver (which
#: imports this module as a preload) then dies with the driver. Read and removed by the server.
DRIVER_PID_ENV = "STRAPCAL_DRIVER_PID"
#: Set by the forkserver to its own pid; the workers it forks check that they are still its children.
SERVER_PID_ENV = "STRAPCAL_FORKSERVER_PID"
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(parent: int | None = None) -> bool:
    """Have the kernel SIGKILL this process when its parent exits (``prctl(PR_SET_PDEATHSIG)``).

    ``parent``: the pid the parent must still have once the request is in force; if it is already
    gone (the process was re-parented in between), this process exits at once. Linux only: elsewhere,
    or if the call fails, nothing happens and ``False`` is returned. Costs one system call.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        ok = libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False
    if ok and parent is not None and os.getppid() != parent:
        os._exit(1)
    return ok


def die_with_server() -> None:
    """Initializer of the process pool's workers: exit with the forkserver that forked them (which
    itself exits with the driver)."""
    server = os.environ.get(SERVER_PID_ENV, "")
    die_with_parent(int(server) if server.isdigit() else None)


def _guard_forkserver() -> None:
    """In the forkserver the driver started (its parent is the pid in :data:`DRIVER_PID_ENV`): die
    with the driver, and tell the workers forked from here who their parent is. Anywhere else (the
    driver itself, a worker, a plain import): nothing."""
    driver = os.environ.get(DRIVER_PID_ENV, "")
    if not driver.isdigit() or int(driver) != os.getppid():
        return
    del os.environ[DRIVER_PID_ENV]
    if die_with_parent(int(driver)):
        os.environ[SERVER_PID_ENV] = str(os.getpid())


_guard_forkserver()


@dataclass(frozen=True)
class TaskSpec:
    """One stage instance to compute (picklable, small)."""

    instance: str
    stage: str
    uses: str
    unit: str | None
    units: tuple[str, ...]
    project: str
    root: str
    plugins: tuple[str, ...]
    params: dict[str, Any]
    #: role -> (stacked, [(relpath, sha256), ...]); stacked inputs are concatenated per unit.
    inputs: dict[str, tuple[bool, list[tuple[str, str]]]]
    #: source name (``<relpath under datasets/<unit>/>`` or ``protocols/<file>``) -> (relpath, sha256)
    sources: dict[str, tuple[str, str]] = field(default_factory=dict)
    #: the instance's cache key (passed to the stage as provenance)
    key: str = ""


@dataclass(frozen=True)
class TaskResult:
    """What a worker reports back."""

    instance: str
    ok: bool
    error: str = ""
    #: output name -> (sha256, relpath, size)
    outputs: dict[str, tuple[str, str, int]] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    stage_seconds: float = 0.0
    #: store I/O: reading, verifying and parsing inputs; encoding, hashing, fsync'd writing of outputs
    io_seconds: float = 0.0
    total_seconds: float = 0.0
    #: peak resident set size of the worker process so far, in kB
    peak_rss_kb: int = 0
    corrupt: tuple[str, ...] = ()


class CorruptObjectError(Exception):
    """An input object's bytes no longer match its hash."""

    def __init__(self, relpath: str) -> None:
        super().__init__(f"object {relpath} is corrupted (its bytes do not match its hash)")
        self.relpath = relpath


_LOADED_PLUGINS: dict[str, tuple[int, int]] = {}


def _load_plugins(paths: tuple[str, ...]) -> None:
    """Import the project's plugins (again when a file changed: dask workers outlive runs)."""
    from strapcal.pipeline.config import load_plugin

    for p in paths:
        st = os.stat(p)
        sig = (st.st_size, st.st_mtime_ns)
        if _LOADED_PLUGINS.get(p) != sig:
            load_plugin(Path(p))
            _LOADED_PLUGINS[p] = sig


def _read_verified(root: Path, relpath: str, digest: str) -> bytes:
    from strapcal.pipeline.store import sha256_bytes

    with open(root / relpath, "rb") as fh:
        data = fh.read()
    if sha256_bytes(data) != digest:
        raise CorruptObjectError(relpath)
    return data


def _one_line(exc: BaseException) -> str:
    msg = " ".join(str(exc).split())
    if not msg:
        return type(exc).__name__
    from strapcal.errors import StrapcalError

    return msg if isinstance(exc, StrapcalError) else f"{type(exc).__name__}: {msg}"


def execute_task(task: TaskSpec) -> TaskResult:
    """Compute one instance; never raises (errors come back as one line of text)."""
    t0 = time.perf_counter()
    stage_seconds = 0.0
    try:
        import polars as pl

        from strapcal.pipeline.config import build_params
        from strapcal.pipeline.registry import Blob, StageContext, Table, get_stage
        from strapcal.pipeline.store import (
            atomic_write_bytes,
            check_schema,
            object_relpath,
            parquet_bytes,
            read_parquet_bytes,
            sha256_bytes,
            sha256_file,
        )

        _load_plugins(task.plugins)
        spec = get_stage(task.uses)
        params = build_params(spec.params, task.params, where=f"stages.{task.stage}.params")
        root = Path(task.root)
        tr = time.perf_counter()
        inputs: dict[str, pl.DataFrame | bytes] = {}
        for role, (stacked, refs) in task.inputs.items():
            datas = [_read_verified(root, rel, digest) for rel, digest in refs]
            is_table = all(rel.endswith(".parquet") for rel, _ in refs)
            if stacked:
                frames = [read_parquet_bytes(d) for d in datas]
                inputs[role] = (
                    pl.concat(frames, how="diagonal_relaxed") if frames else pl.DataFrame()
                )
            else:
                inputs[role] = read_parquet_bytes(datas[0]) if is_table else datas[0]
        sources = {
            name: _read_verified(root, rel, digest) for name, (rel, digest) in task.sources.items()
        }
        read_seconds = time.perf_counter() - tr
        ctx = StageContext(
            unit=task.unit,
            inputs=inputs,
            sources=sources,
            units=task.units,
            project=task.project,
            instance=task.instance,
            key=task.key,
        )
        ts = time.perf_counter()
        produced = spec.func(ctx, params)
        stage_seconds = time.perf_counter() - ts
        where = f"{task.instance} ({task.uses})"
        if not isinstance(produced, dict):
            raise TypeError(f"{where}: stage returned {type(produced).__name__}, expected a dict")
        missing = sorted(set(spec.outputs) - set(produced))
        extra = sorted(set(produced) - set(spec.outputs))
        if missing or extra:
            raise ValueError(
                f"{where}: outputs {sorted(produced)} do not match the declared {sorted(spec.outputs)}"
            )
        tw = time.perf_counter()
        blobs: dict[str, tuple[bytes, str]] = {}
        metrics: dict[str, float] = {}
        for name, decl in spec.outputs.items():
            value = produced[name]
            if isinstance(decl, Table):
                if not isinstance(value, pl.DataFrame):
                    raise TypeError(f"{where}: output {name!r} must be a polars DataFrame")
                check_schema(value, decl.schema, where=f"{where} output {name!r}")
                if name == "metrics":
                    check_schema(
                        value,
                        {"metric": pl.String(), "value": pl.Float64()},
                        where=f"{where} output 'metrics'",
                    )
                    metrics = {
                        str(m): float(v)
                        for m, v in zip(value["metric"], value["value"], strict=True)
                    }
                blobs[name] = (parquet_bytes(value), ".parquet")
            elif isinstance(decl, Blob):
                if not isinstance(value, bytes):
                    raise TypeError(f"{where}: output {name!r} must be bytes")
                blobs[name] = (value, decl.suffix)
        outputs = {}
        for name, (data, suffix) in blobs.items():
            digest = sha256_bytes(data)
            rel = object_relpath(task.stage, digest, suffix)
            path = root / rel
            if not (
                path.exists() and os.path.getsize(path) == len(data) and sha256_file(path) == digest
            ):
                atomic_write_bytes(path, data)
            outputs[name] = (digest, rel, len(data))
        io_seconds = read_seconds + time.perf_counter() - tw
        return TaskResult(
            instance=task.instance,
            ok=True,
            outputs=outputs,
            metrics=metrics,
            stage_seconds=stage_seconds,
            io_seconds=io_seconds,
            total_seconds=time.perf_counter() - t0,
            peak_rss_kb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
        )
    except CorruptObjectError as exc:
        return TaskResult(
            instance=task.instance,
            ok=False,
            error=str(exc),
            corrupt=(exc.relpath,),
            total_seconds=time.perf_counter() - t0,
        )
    except Exception as exc:
        tb = traceback.extract_tb(exc.__traceback__)
        loc = f" [{Path(tb[-1].filename).name}:{tb[-1].lineno}]" if tb else ""
        return TaskResult(
            instance=task.instance,
            ok=False,
            error=_one_line(exc) + loc,
            stage_seconds=stage_seconds,
            total_seconds=time.perf_counter() - t0,
        )
