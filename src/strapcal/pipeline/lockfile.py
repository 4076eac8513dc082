"""``pipeline.lock`` (what the last run produced) and the project lock (one run at a time).

``pipeline.lock`` is sorted YAML, written only by the driver, atomically, at the end of a run::

    schema: 3
    key_scheme: 2
    libraries: {numpy: '2.1', ...}
    strapcal: 0.1.0
    profiles:                        # what every instance of a stage shares, stored once
      <profile id>:
        stage: fit.triad_lm          # registered stage name
        params: {...}                # resolved params (key_extra as its sha256)
        code: {module: fingerprint}
    instances:
      fit@imu-001:
        profile: <profile id>
        key: <sha256>
        inputs: {role: hash | [hashes]}
        sources: {relpath: hash}
        outputs: {name: hash}
        metrics: {metric: value}     # only for stages with a 'metrics' output

A profile id is the first 16 hex digits of the sha256 of the profile's canonical JSON, so equal
profiles are stored once however many units share them, and instances of one stage that ran
with different code or params (a targeted run after an edit) simply name different profiles.
:func:`read_lock` returns the expanded form, each entry carrying its profile's ``stage``,
``params`` and ``code``; schema-2 locks (entries written out in full) read the same way.

The project lock is ``fcntl.flock`` on ``.strapcal/lock``: the kernel releases it when the holder
dies, so a lock left by a killed run is never stale; the pid written into it is informational.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import re
import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import yaml

from strapcal.errors import ConfigError
from strapcal.pipeline.store import (
    STATE_DIR,
    atomic_write_bytes,
    discard_temp,
    install_temp,
    stat_signature,
    write_temp,
)

__all__ = [
    "LOCK_FILE",
    "LOCK_SCHEMA",
    "check_lock",
    "compact",
    "dump_lock",
    "expand",
    "lock_holder",
    "lock_is_current",
    "profile_id",
    "project_lock",
    "read_lock",
    "read_lock_text",
]

LOCK_FILE = "pipeline.lock"
LOCK_SCHEMA = 3  # 2: key_extra recorded as its sha256; 3: per-stage parts stored once (profiles)

#: Lock schemas this version reads (1 and 2 wrote every entry out in full).
KNOWN_SCHEMAS = frozenset(range(1, LOCK_SCHEMA + 1))

#: Entry fields stored in the entry's profile.
PROFILE_FIELDS = ("stage", "params", "code")

try:  # the C implementations are ~10x faster on large locks
    _Loader: Any = yaml.CSafeLoader
    _Dumper: Any = yaml.CSafeDumper
except AttributeError:  # pragma: no cover - libyaml missing
    _Loader, _Dumper = yaml.SafeLoader, yaml.SafeDumper


class _NoAliasDumper(_Dumper):  # type: ignore[misc, valid-type]
    def ignore_aliases(self, data: Any) -> bool:
        return True


def profile_id(profile: Mapping[str, Any]) -> str:
    """The id of a profile (``stage``, ``params``, ``code``): 16 hex digits of its sha256."""
    text = json.dumps(dict(profile), sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def compact(doc: Mapping[str, Any]) -> dict[str, Any]:
    """The stored form of an (expanded) lock document: shared parts moved into ``profiles``.

    An entry's ``profile`` field, when present, must be the id of its stage, params and code
    (the driver computes it once per stage); entries without one get it computed here.
    """
    profiles: dict[str, Any] = {}
    entries: dict[str, Any] = {}
    for iid, entry in doc.get("instances", {}).items():
        pid = entry.get("profile")
        if pid is None or pid not in profiles:
            prof = {f: entry[f] for f in PROFILE_FIELDS if f in entry}
            pid = pid or profile_id(prof)
            profiles.setdefault(pid, prof)
        slim = {k: v for k, v in entry.items() if k not in PROFILE_FIELDS}
        slim["profile"] = pid
        entries[iid] = slim
    out = {k: v for k, v in doc.items() if k not in ("instances", "profiles")}
    out["schema"] = LOCK_SCHEMA
    out["profiles"] = profiles
    out["instances"] = entries
    return out


def expand(doc: dict[str, Any], *, source: str = LOCK_FILE) -> dict[str, Any]:
    """The in-memory form of a stored lock: each entry with its profile's fields (shared dicts).

    An entry naming a profile the document does not hold is a damaged lock (:class:`ConfigError`).
    """
    profiles = doc.pop("profiles", None) or {}
    if not isinstance(profiles, dict):
        raise ConfigError(f"{source}: not a strapcal lock file ('profiles' is not a mapping)")
    for iid, entry in doc["instances"].items():
        if not isinstance(entry, dict):
            raise ConfigError(
                f"{source}: not a strapcal lock file (entry {iid!r} is not a mapping)"
            )
        pid = entry.get("profile")
        if pid is None:
            continue  # schema 2: written out in full
        prof = profiles.get(pid)
        if not isinstance(prof, dict):
            raise ConfigError(
                f"{source}: entry {iid!r} names profile {pid!r}, which the lock does not hold"
            )
        entry.update(prof)
    return doc


def dump_lock(doc: Mapping[str, Any], *, stored: bool = False) -> str:
    """Serialise a lock document (sorted keys, block style, no YAML anchors).

    ``doc`` is the expanded form and is compacted first, unless ``stored`` says it already is.
    """
    text: str = yaml.dump(
        dict(doc) if stored else compact(doc),
        Dumper=_NoAliasDumper,
        sort_keys=True,
        default_flow_style=False,
        width=1000,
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
    schema = doc.get("schema", LOCK_SCHEMA)
    if isinstance(schema, bool) or schema not in KNOWN_SCHEMAS:
        raise ConfigError(
            f"{source}: schema {schema!r} is not a lock schema this strapcal reads "
            f"({min(KNOWN_SCHEMAS)}-{LOCK_SCHEMA}; written by another strapcal version?)"
        )
    doc.setdefault("instances", {})
    return expand(doc, source=source)


_MIRROR = "lock.json"


def _sig(path: Path) -> list[int] | None:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return stat_signature(st)


def read_lock(root: Path) -> dict[str, Any]:
    """The project's pipeline.lock (empty when absent).

    Parsing a large YAML lock is slow, so the driver keeps a JSON mirror of the lock it wrote in
    ``.strapcal/lock.json``, used while pipeline.lock's stat signature is unchanged.
    """
    sig = _sig(root / LOCK_FILE)
    if sig is None:
        return {"schema": LOCK_SCHEMA, "instances": {}}
    try:
        mirror = json.loads((root / STATE_DIR / _MIRROR).read_bytes())
        if mirror.get("stat") == sig and isinstance(mirror.get("doc"), dict):
            doc: dict[str, Any] = expand(mirror["doc"])
            return doc
    except (FileNotFoundError, ValueError, AttributeError):
        pass
    text = (root / LOCK_FILE).read_text(encoding="utf-8")
    return read_lock_text(text)


def lock_is_current(root: Path) -> bool:
    """Whether pipeline.lock is, unchanged, the one the driver last wrote (so it parses).

    Only the head of the JSON mirror is read: its first field is the lock's stat signature
    (:func:`strapcal.pipeline.store.stat_signature`) at writing time.
    """
    sig = _sig(root / LOCK_FILE)
    if sig is None:
        return False
    try:
        with open(root / STATE_DIR / _MIRROR, "rb") as fh:
            head = fh.read(256)
    except OSError:
        return False
    m = re.match(rb'\{"stat":\[(\d+),(\d+),(\d+),(\d+)\],"doc":', head)
    return m is not None and [int(g) for g in m.groups()] == sig


def check_lock(root: Path) -> None:
    """Refuse (:class:`ConfigError`) a pipeline.lock this version cannot read, before a run
    would overwrite it: an unknown schema, or a file that is not a lock.

    The lock the driver last wrote (:func:`lock_is_current`) is known good and is not parsed,
    so a no-op run pays one stat and a 256-byte read for this check.
    """
    if not (root / LOCK_FILE).exists() or lock_is_current(root):
        return
    try:
        text = (root / LOCK_FILE).read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{LOCK_FILE}: not a valid lock file (not UTF-8 text)") from None
    read_lock_text(text)


def stage_lock_text(root: Path, text: str) -> str:
    """Write the new pipeline.lock to a temp file beside it (the step that can fail on a full
    disk); :func:`install_lock` puts it in place."""
    return write_temp(root / LOCK_FILE, text.encode("utf-8"))


def install_lock(root: Path, tmp: str, *, doc: Mapping[str, Any] | None = None) -> None:
    """Rename the staged lock ``tmp`` onto pipeline.lock, and write its JSON mirror when
    ``doc`` (the stored form the text serialises) is given (a mirror that cannot be written
    is dropped: it is only an accelerator)."""
    install_temp(tmp, root / LOCK_FILE)
    if doc is not None:
        mirror = {"stat": _sig(root / LOCK_FILE), "doc": doc}
        try:
            atomic_write_bytes(
                root / STATE_DIR / _MIRROR,
                json.dumps(mirror, separators=(",", ":")).encode(),
                sync=False,
            )
        except OSError:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(root / STATE_DIR / _MIRROR)


def write_lock_text(root: Path, text: str, *, doc: Mapping[str, Any] | None = None) -> None:
    """Atomically replace pipeline.lock (and its JSON mirror when ``doc`` is given)."""
    tmp = stage_lock_text(root, text)
    try:
        install_lock(root, tmp, doc=doc)
    except BaseException:
        discard_temp(tmp)
        raise


def lock_holder(root: Path) -> str | None:
    """The pid another process holding the project lock wrote, or ``None`` when it is free.

    Read-only: the lock is tried with a shared, non-blocking ``flock`` that is released at once,
    and a project without ``.strapcal/lock`` has no holder.
    """
    try:
        fd = os.open(root / STATE_DIR / "lock", os.O_RDONLY)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                return os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            except OSError:
                return "?"
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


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
