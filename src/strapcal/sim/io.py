"""Writing simulated sessions in the datasets layout (the only file I/O of :mod:`strapcal.sim`).

``DIR/<unit>/<session>/`` receives

``samples.parquet``
    The samples (``t, acc_x..z, gyr_x..z, temp_c, step``), written with the engine's fixed
    Parquet options (:func:`strapcal.pipeline.store.parquet_bytes`): same session, same bytes.
``truth.json``
    The session truth (:attr:`SimSession.truth`) plus the truth segment table, sorted keys,
    no timestamps.
``session.yaml``
    :meth:`SessionMeta.to_dict` (``yaml.safe_dump``, ``sort_keys=False``) with the sha256 of
    ``samples.parquet`` and ``truth.json`` in ``content_hashes``.

The session folder is built under a hidden temporary name beside its final place and renamed
into place, so a failed or interrupted write leaves no partial session.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

from strapcal.datasets import SAMPLES_FILE, SESSION_FILE, dump_session_yaml, sha256_bytes
from strapcal.errors import ConfigError
from strapcal.sim.session import SimSession

__all__ = ["TRUTH_FILE", "session_dir", "session_files", "write_session"]

TRUTH_FILE = "truth.json"


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def session_files(session: SimSession) -> dict[str, bytes]:
    """The bytes of every file of the session folder (deterministic)."""
    from strapcal.pipeline.store import parquet_bytes

    samples = parquet_bytes(session.samples)
    doc = dict(session.truth)
    doc["segments"] = session.segments.to_dicts()
    truth = (
        json.dumps(_clean(doc), sort_keys=True, indent=1, allow_nan=False, ensure_ascii=True) + "\n"
    ).encode()
    meta = replace(
        session.meta,
        content_hashes={SAMPLES_FILE: sha256_bytes(samples), TRUTH_FILE: sha256_bytes(truth)},
    )
    return {
        SAMPLES_FILE: samples,
        TRUTH_FILE: truth,
        SESSION_FILE: dump_session_yaml(meta).encode(),
    }


def session_dir(root: str | Path, session: SimSession) -> Path:
    """``root/<unit>/<session>``."""
    return Path(root) / session.meta.unit / session.meta.session


def install_dir(src: Path, final: Path) -> None:
    """Move the folder ``src`` to ``final`` (same file system), replacing a folder already there.

    The old folder is moved aside first, so ``final`` is at every moment either the old folder
    or the new one.
    """
    final.parent.mkdir(parents=True, exist_ok=True)
    if final.exists():
        old = Path(tempfile.mkdtemp(prefix=f".old-{final.name}-", dir=final.parent))
        os.replace(final, old / final.name)
        os.replace(src, final)
        shutil.rmtree(old)
    else:
        os.replace(src, final)


def write_session(root: str | Path, session: SimSession, *, force: bool = False) -> Path:
    """Write ``session`` to ``root/<unit>/<session>/`` and return that folder.

    Parameters
    ----------
    root
        The datasets folder.
    session
        A simulated session.
    force
        Replace an existing session folder (otherwise refuse).

    Raises
    ------
    ConfigError
        The session folder exists and ``force`` is false (nothing is written).
    """
    final = session_dir(root, session)
    if final.exists() and not force:
        raise ConfigError(
            f"{final} already exists; use --force (force=True) to overwrite this session"
        )
    files = session_files(session)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{final.name}-", dir=final.parent))
    try:
        os.chmod(tmp, 0o755)
        for name, data in files.items():
            with open(tmp / name, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        install_dir(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final
