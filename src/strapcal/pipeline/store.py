"""The content-addressed object store, run records and the stat cache.

Layout (relative to the project root)::

    stages/<stage>/<hash[:2]>/<hash>.parquet     table outputs (hash = sha256 of the bytes)
    stages/<stage>/<hash[:2]>/<hash><suffix>     blob outputs
    .strapcal/runs/<key>.json                    run record: instance key -> output hashes, sizes
    .strapcal/statcache.json                     (size, mtime, inode, ctime) -> sha256, per file

Every write is atomic (temp file in the same directory, fsync, ``os.replace``, fsync of the
directory), so a killed run leaves either the old file, the new file, or an ignored ``.tmp-*``.
Parquet is written with fixed options and no varying metadata, so the same frame gives the same
bytes. Only the driver writes run records and the stat cache; workers write objects only.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl

__all__ = [
    "PARQUET_OPTIONS",
    "RECORD_SCHEMA",
    "ObjectRef",
    "StatCache",
    "atomic_write_bytes",
    "discard_temp",
    "install_temp",
    "canonical_json",
    "check_schema",
    "object_relpath",
    "parquet_bytes",
    "read_record",
    "sha256_bytes",
    "sha256_file",
    "stat_signature",
    "write_record",
    "write_temp",
]

RECORD_SCHEMA = 1
STATE_DIR = ".strapcal"
TMP_PREFIX = ".tmp-"


#: Fixed Parquet writer options (pyarrow): same frame -> same bytes.
PARQUET_OPTIONS: dict[str, Any] = {
    "compression": "zstd",
    "compression_level": 3,
    "use_dictionary": True,
    "write_statistics": True,
    "row_group_size": 131072,
    "data_page_size": 1 << 20,
    "version": "2.6",
    "data_page_version": "1.0",
    "store_schema": True,
}


def canonical_json(value: Any) -> str:
    """Sorted keys, no whitespace, floats by ``repr`` (json's default); tuples as lists."""
    return json.dumps(
        value, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=True
    )


def sha256_bytes(data: bytes) -> str:
    """Hex sha256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path) -> str:
    """Hex sha256 of the file at ``path`` (streamed)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def parquet_bytes(frame: pl.DataFrame) -> bytes:
    """Serialise ``frame`` to Parquet with :data:`PARQUET_OPTIONS` (deterministic bytes)."""
    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(frame.to_arrow(), buf, **PARQUET_OPTIONS)
    return buf.getvalue()


def read_parquet_bytes(data: bytes) -> pl.DataFrame:
    """Parse Parquet bytes written by :func:`parquet_bytes`."""
    return pl.read_parquet(io.BytesIO(data))


def check_schema(
    frame: pl.DataFrame, schema: Mapping[str, pl.DataType] | None, *, where: str
) -> None:
    """Raise ``ValueError`` naming ``where`` and the column when ``frame`` misses the schema."""
    if not schema:
        return
    for col, dtype in schema.items():
        if col not in frame.columns:
            raise ValueError(f"{where}: output is missing required column {col!r} ({dtype})")
        if frame.schema[col] != dtype:
            raise ValueError(
                f"{where}: column {col!r} has dtype {frame.schema[col]}, the schema requires {dtype}"
            )


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _file_mode() -> int:
    # mkstemp creates files readable by the owner only; published reports and cached objects
    # get the mode an ordinary open() would give them (0666 less the process umask).
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


_FILE_MODE = _file_mode()


def write_temp(path: Path, data: bytes, *, sync: bool = True) -> str:
    """Write ``data`` to a new temp file beside ``path`` (fsync'd when ``sync``) and return its
    name; :func:`install_temp` moves it into place. Nothing is left behind on failure, and a
    write error (a full disk) names ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX + path.name + ".", dir=path.parent)
    try:
        os.fchmod(fd, _FILE_MODE)  # mkstemp creates 0600; give the usual permissions
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            if sync:
                fh.flush()
                os.fsync(fh.fileno())
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None:
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None
        raise
    return tmp


def install_temp(tmp: str, path: Path, *, sync: bool = True) -> None:
    """Move the temp file ``tmp`` (from :func:`write_temp`) onto ``path`` (an atomic rename)."""
    os.replace(tmp, path)
    if sync:
        _fsync_dir(path.parent)


def discard_temp(tmp: str) -> None:
    """Remove a temp file that will not be installed."""
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)


def atomic_write_bytes(path: Path, data: bytes, *, sync: bool = True) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same dir, fsync, rename)."""
    tmp = write_temp(path, data, sync=sync)
    try:
        install_temp(tmp, path, sync=sync)
    except BaseException:
        discard_temp(tmp)
        raise


def stale_temp_files(
    root: Path, folders: Iterable[str], *, shallow: Iterable[str] = ()
) -> list[str]:
    """The ``.tmp-*`` files a killed run left: under ``folders`` (relative to ``root``, walked
    down) and directly in ``shallow`` (not walked: the project root holds the user's data)."""
    found: list[str] = []
    for folder in folders:
        for dirpath, _dirnames, filenames in os.walk(os.path.join(root, folder)):
            found.extend(os.path.join(dirpath, f) for f in filenames if f.startswith(TMP_PREFIX))
    for folder in shallow:
        try:
            entries = list(os.scandir(os.path.join(root, folder)))
        except FileNotFoundError:
            continue
        found.extend(e.path for e in entries if e.name.startswith(TMP_PREFIX) and e.is_file())
    return found


def remove_stale_temp_files(
    root: Path, folders: Iterable[str], *, shallow: Iterable[str] = ()
) -> int:
    """Delete the :func:`stale_temp_files`; the number removed.

    Only safe while holding the project lock, when no other run can be writing.
    """
    removed = 0
    for path in stale_temp_files(root, folders, shallow=shallow):
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
            removed += 1
    return removed


def object_relpath(stage: str, digest: str, suffix: str) -> str:
    """``stages/<stage>/<hash[:2]>/<hash><suffix>`` (posix, relative to the project)."""
    return f"stages/{stage}/{digest[:2]}/{digest}{suffix}"


@dataclass(frozen=True)
class ObjectRef:
    """One stored output: content hash, project-relative path and size in bytes."""

    hash: str
    path: str
    size: int

    def to_json(self) -> dict[str, Any]:
        return {"hash": self.hash, "path": self.path, "size": self.size}


def record_path(root: Path, key: str) -> Path:
    """Where the run record of instance ``key`` lives."""
    return root / STATE_DIR / "runs" / f"{key}.json"


def read_record(root: Path, key: str) -> dict[str, Any] | None:
    """The run record of ``key`` or ``None`` (a malformed record counts as absent)."""
    # string paths: a no-op run reads thousands of records and pathlib's joins showed up
    try:
        with open(os.path.join(root, STATE_DIR, "runs", key + ".json"), "rb") as fh:
            rec = json.loads(fh.read())
    except (FileNotFoundError, ValueError):
        return None
    if not isinstance(rec, dict) or rec.get("schema") != RECORD_SCHEMA or rec.get("key") != key:
        return None
    return rec


def write_record(
    root: Path,
    key: str,
    *,
    instance: str,
    outputs: Mapping[str, ObjectRef],
    metrics: Mapping[str, float],
) -> None:
    """Write the run record of ``key`` (driver only)."""
    rec = {
        "schema": RECORD_SCHEMA,
        "key": key,
        "instance": instance,
        "outputs": {name: ref.to_json() for name, ref in sorted(outputs.items())},
        "metrics": dict(sorted(metrics.items())),
    }
    # Not fsync'd: a record lost or torn by a power cut reads as absent (a recompute), and the
    # objects it names are verified by hash before they are trusted.
    atomic_write_bytes(record_path(root, key), canonical_json(rec).encode(), sync=False)


#: Schema of ``statcache.json``; 2 added ``ctime_ns`` to each file's signature.
STAT_SCHEMA = 2


def stat_signature(st: os.stat_result) -> list[int]:
    """What the stat cache compares: ``(size, mtime_ns, inode, ctime_ns)``.

    The kernel sets ctime on every write, rename or chmod, and no user-level call can set it
    back: restoring a rewritten file's mtime (``touch -r``, ``os.utime``) leaves its ctime new.
    So a file whose signature is unchanged has not been written through the file system since
    strapcal hashed it. A change below the file system (a failing disk) keeps the signature;
    ``strapcal verify`` reads every byte to find that.
    """
    return [st.st_size, st.st_mtime_ns, st.st_ino, st.st_ctime_ns]


class StatCache:
    """``(size, mtime_ns, inode, ctime_ns) -> sha256`` for project files, so no-op runs skip
    hashing.

    A file whose :func:`stat_signature` matches its entry is trusted to still hold the recorded
    bytes; anything else is re-hashed. Worker-side reads of inputs always verify the full hash.
    See docs/engine.md, "When a file is trusted without hashing".
    """

    FILE = "statcache.json"

    def __init__(self, root: Path) -> None:
        self.root = root
        self._root_s = str(root)
        self.entries: dict[str, list[Any]] = {}
        self.dirty = False
        try:
            data = json.loads((root / STATE_DIR / self.FILE).read_bytes())
            if isinstance(data, dict) and data.get("schema") == STAT_SCHEMA:
                self.entries = data.get("files", {})
                self.extra: dict[str, Any] = data.get("extra", {})
            else:
                self.extra = {}
        except (FileNotFoundError, ValueError):
            self.extra = {}

    def hash(
        self, relpath: str, *, st: os.stat_result | None = None, verify: bool = False
    ) -> str | None:
        """Hash of the file ``relpath`` (cached by stat), or ``None`` when it does not exist.

        ``verify`` hashes the bytes even when the stat matches (a flipped bit keeps size, mtime
        and inode), for what the user named explicitly.
        """
        try:
            st = st or os.stat(os.path.join(self._root_s, relpath))
        except FileNotFoundError:
            return None
        sig = stat_signature(st)
        entry = self.entries.get(relpath)
        if entry is not None and entry[:4] == sig and not verify:
            return str(entry[4])
        digest = sha256_file(self.root / relpath)
        if entry != [*sig, digest]:
            self.entries[relpath] = [*sig, digest]
            self.dirty = True
        return digest

    def remember(self, relpath: str, digest: str) -> None:
        """Record that ``relpath`` (just written) holds ``digest``."""
        try:
            st = os.stat(self.root / relpath)
        except FileNotFoundError:
            return
        self.entries[relpath] = [*stat_signature(st), digest]
        self.dirty = True

    def forget(self, relpath: str) -> None:
        """Drop the entry of ``relpath``."""
        if self.entries.pop(relpath, None) is not None:
            self.dirty = True

    def save(self) -> None:
        """Write the cache if it changed (atomic, no fsync: it is only an accelerator)."""
        if not self.dirty:
            return
        data = {"schema": STAT_SCHEMA, "files": self.entries, "extra": self.extra}
        atomic_write_bytes(
            self.root / STATE_DIR / self.FILE,
            json.dumps(data, separators=(",", ":")).encode(),
            sync=False,
        )
        self.dirty = False
