"""``pipeline.lock`` (what the last run produced) and the project lock (one run at a time).

``pipeline.lock`` is sorted YAML, written only by the driver, atomically, at the end of a run::

    schema: 1
    key_scheme: 1
    libraries: {numpy: '2.1', ...}
    strapcal: 0.1.0
    instances:
      fit@imu-001:
        key: <sha256>
        stage: fit.triad_lm            # registered stage name
        params: {...}                  # resolved params (key_extra included)
        code: {module: fingerprint}
        inputs: {role: hash | [hashes]}
        sources: {relpath: hash}
        outputs: {name: hash}
        metrics: {metric: value}       # only for stages with a 'metrics' output

The project lock is ``fcntl.flock`` on ``.strapcal/lock``: the kernel releases it when the holder
dies, so a lock left by a killed run is never stale; the pid written into it is informational.
"""

from __future__ import annotations

import fcntl
import json
import os
import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import yaml

from strapcal.errors import ConfigError
from strapcal.pipeline.store import STATE_DIR, atomic_write_bytes

__all__ = ["LOCK_FILE", "LOCK_SCHEMA", "dump_lock", "project_lock", "read_lock", "read_lock_text"]

LOCK_FILE = "pipeline.lock"
LOCK_SCHEMA = 2  # 2: params' key_extra recorded as its sha256 (keys.lock_params)

try:  # the C implementations are ~10x faster on large locks
    _Loader: Any = yaml.CSafeLoader
    _Dumper: Any = yaml.CSafeDumper
except AttributeError:  # pragma: no cover - libyaml missing
    _Loader, _Dumper = yaml.SafeLoader, yaml.SafeDumper


class _NoAliasDumper(_Dumper):  # type: ignore[misc, valid-type]
    def ignore_aliases(self, data: Any) -> bool:
        return True


def dump_lock(doc: Mapping[str, Any]) -> str:
    """Serialise a lock document (sorted keys, block style, no YAML anchors)."""
    text: str = yaml.dump(
        dict(doc), Dumper=_NoAliasDumper, sort_keys=True, default_flow_style=False, width=1000
    )
    return text


def read_lock_text(text: str, *, source: str = LOCK_FILE) -> dict[str, Any]:
    """Parse lock text; an empty document is an empty lock."""
    try:
        doc = yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        raise ConfigError(
            f"{source}: not a valid lock file ({' '.join(str(exc).split())})"
        ) from None
    if doc is None:
        return {"schema": LOCK_SCHEMA, "instances": {}}
    if not isinstance(doc, dict) or not isinstance(doc.get("instances", {}), dict):
        raise ConfigError(f"{source}: not a strapcal lock file (no 'instances' mapping)")
    doc.setdefault("instances", {})
    return doc


_MIRROR = "lock.json"


def _sig(path: Path) -> list[int] | None:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return [st.st_size, st.st_mtime_ns, st.st_ino]


def read_lock(root: Path) -> dict[str, Any]:
    """The project's pipeline.lock (empty when absent).

    Parsing a large YAML lock is slow, so the driver keeps a JSON mirror of the lock it wrote in
    ``.strapcal/lock.json``, used while pipeline.lock's (size, mtime_ns, inode) is unchanged.
    """
    sig = _sig(root / LOCK_FILE)
    if sig is None:
        return {"schema": LOCK_SCHEMA, "instances": {}}
    try:
        mirror = json.loads((root / STATE_DIR / _MIRROR).read_bytes())
        if mirror.get("stat") == sig and isinstance(mirror.get("doc"), dict):
            doc: dict[str, Any] = mirror["doc"]
            return doc
    except (FileNotFoundError, ValueError, AttributeError):
        pass
    text = (root / LOCK_FILE).read_text(encoding="utf-8")
    return read_lock_text(text)


def write_lock_text(root: Path, text: str, *, doc: Mapping[str, Any] | None = None) -> None:
    """Atomically replace pipeline.lock (and its JSON mirror when ``doc`` is given)."""
    atomic_write_bytes(root / LOCK_FILE, text.encode("utf-8"))
    if doc is not None:
        mirror = {"stat": _sig(root / LOCK_FILE), "doc": doc}
        atomic_write_bytes(
            root / STATE_DIR / _MIRROR,
            json.dumps(mirror, separators=(",", ":")).encode(),
            sync=False,
        )


@contextmanager
def project_lock(root: Path, *, quiet: bool = False) -> Iterator[None]:
    """Hold the project lock; print a message on stderr and wait while another run holds it."""
    state = root / STATE_DIR
    state.mkdir(exist_ok=True)
    path = state / "lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            except OSError:
                holder = "?"
            print(
                f"waiting for another strapcal run (pid {holder}) ...", file=sys.stderr, flush=True
            )
            fcntl.flock(fd, fcntl.LOCK_EX)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        try:
            yield
        finally:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
