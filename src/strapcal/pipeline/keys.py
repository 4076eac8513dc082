"""Cache keys of stage instances (key scheme 1).

The key of an instance is the sha256 of the canonical JSON (:func:`store.canonical_json`) of its
:func:`key_components`: key-scheme version, contract version, registered stage name, strapcal
version, source fingerprints of the stage's modules, resolved params (plus ``params.key_extra()``),
unit id, upstream output hashes by role, raw source file hashes, and the major.minor versions of
the numerical libraries. Python's ``hash()`` is never used: it is salted per process.
"""

from __future__ import annotations

import ast
import dataclasses
import hashlib
import importlib.metadata
import importlib.util
import os
import sys
from collections.abc import Mapping
from functools import lru_cache
from typing import Any

from strapcal import __version__
from strapcal.pipeline.registry import StageSpec
from strapcal.pipeline.store import canonical_json
from strapcal.schemas import CONTRACT_VERSION

__all__ = [
    "KEY_SCHEME",
    "LIBRARIES",
    "instance_key",
    "key_components",
    "library_versions",
    "lock_params",
    "data_fingerprint",
    "export_fingerprints",
    "import_fingerprints",
    "module_fingerprint",
    "params_json",
    "source_fingerprint",
    "stage_json",
    "stage_code",
]

#: Bump on purpose whenever the content or the encoding of the key components changes.
#: 2: the stage-wide components, the params and the per-instance rest are encoded separately
#: and hashed together (the first two once per stage: a simulator's params carry whole
#: protocol documents, and encoding them per instance dominated a no-op run).
KEY_SCHEME = 2

#: Libraries whose major.minor version enters every key (they can change numerical results).
LIBRARIES = ("numpy", "scipy", "cvxpy", "polars", "clarabel")


class _StripDocstrings(ast.NodeTransformer):
    def _strip(self, node: Any) -> Any:
        self.generic_visit(node)
        body = node.body
        if (
            body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
        return node

    visit_Module = _strip
    visit_FunctionDef = _strip
    visit_AsyncFunctionDef = _strip
    visit_ClassDef = _strip


def source_fingerprint(source: str | bytes) -> str:
    """sha256 of ``ast.dump`` of the docstring-stripped tree: comments and docstrings do not count."""
    tree = _StripDocstrings().visit(ast.parse(source))
    return hashlib.sha256(ast.dump(tree, include_attributes=False).encode()).hexdigest()


_FP_CACHE: dict[str, tuple[tuple[int, int], str]] = {}


def _module_file(name: str) -> str | None:
    mod = sys.modules.get(name)
    path = getattr(mod, "__file__", None) if mod is not None else None
    if path is None:
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):
            spec = None
        path = spec.origin if spec is not None else None
    return path if path and path.endswith(".py") else None


def module_fingerprint(name: str) -> str:
    """Source fingerprint of module ``name`` (cached by the file's size and mtime)."""
    path = _module_file(name)
    if path is None:
        return "unknown-module:" + name
    st = os.stat(path)
    sig = (st.st_size, st.st_mtime_ns)
    hit = _FP_CACHE.get(path)
    if hit is not None and hit[0] == sig:
        return hit[1]
    with open(path, "rb") as fh:
        fp = source_fingerprint(fh.read())
    _FP_CACHE[path] = (sig, fp)
    return fp


def data_fingerprint(name: str) -> str:
    """sha256 over the files of a package-data folder named ``"package:folder"``.

    Templates and other data a stage reads through ``importlib.resources`` change its results
    as much as code does; stages list such folders in ``modules`` (e.g.
    ``"strapcal.report:templates"``). File names and bytes count, in sorted order.
    """
    package, _, folder = name.partition(":")
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        spec = None
    locations = list(spec.submodule_search_locations or []) if spec is not None else []
    if not locations:
        return "unknown-data:" + name
    root = os.path.join(locations[0], folder)
    h = hashlib.sha256()
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        for fname in sorted(filenames):
            path = os.path.join(dirpath, fname)
            rel = os.path.relpath(path, root).replace(os.sep, "/")
            with open(path, "rb") as fh:
                h.update(rel.encode() + b"\0" + fh.read() + b"\0")
    return h.hexdigest()


#: Version of the persisted fingerprint cache (bump with :func:`source_fingerprint`'s scheme).
FINGERPRINT_CACHE_VERSION = 1


def export_fingerprints() -> dict[str, list[Any]]:
    """The in-memory fingerprint cache as ``path -> [size, mtime_ns, fingerprint]``.

    Fingerprinting a module parses its source (about 15 ms each); the driver persists this
    cache beside its stat cache so that a new process does not re-parse unchanged modules.
    """
    return {p: [sig[0], sig[1], fp] for p, (sig, fp) in sorted(_FP_CACHE.items())}


def import_fingerprints(entries: Mapping[str, Any]) -> None:
    """Seed the cache from :func:`export_fingerprints` output; entries are still checked
    against each file's current size and mtime before use."""
    for path, entry in entries.items():
        if isinstance(entry, list) and len(entry) == 3 and path not in _FP_CACHE:
            _FP_CACHE[path] = ((int(entry[0]), int(entry[1])), str(entry[2]))


def stage_code(spec: StageSpec) -> dict[str, str]:
    """Fingerprints of the stage function's module and of ``spec.modules``, by module name.

    An entry ``"package:folder"`` names a package-data folder (:func:`data_fingerprint`).
    """
    names = [spec.func.__module__, *spec.modules]
    out = {}
    for name in names:
        if ":" in name:
            out[name] = data_fingerprint(name)
            continue
        # Plugin modules carry a content digest in their name; key them by a stable label.
        label = name.rsplit("_", 1)[0] if name.startswith("_strapcal_plugin_") else name
        out[label] = module_fingerprint(name)
    return out


@lru_cache(maxsize=1)
def library_versions() -> dict[str, str]:
    """major.minor of :data:`LIBRARIES` (read from package metadata, nothing is imported)."""
    out = {}
    for lib in LIBRARIES:
        try:
            version = importlib.metadata.version(lib)
        except importlib.metadata.PackageNotFoundError:
            version = "absent"
        out[lib] = ".".join(version.split(".")[:2])
    return out


def _jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _jsonable(dataclasses.asdict(value))
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, bytes):
        return {"sha256": hashlib.sha256(value).hexdigest()}
    return value


def params_json(params: Any) -> dict[str, Any]:
    """Resolved params as JSON-able data: ``dataclasses.asdict`` plus ``key_extra()`` if defined."""
    out: dict[str, Any] = _jsonable(params)
    extra = getattr(params, "key_extra", None)
    if callable(extra):
        out = {"fields": out, "key_extra": _jsonable(extra())}
    return out


def lock_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """The params as recorded in pipeline.lock: :func:`params_json` with ``key_extra`` (whole
    protocol and preset documents, kilobytes per instance) replaced by its sha256.

    The key still covers the full content; the lock records what a reader compares, and a
    changed digest still names the change (``param key_extra_sha256: ... -> ...``).
    """
    if "key_extra" not in params:
        return dict(params)
    out = {k: v for k, v in params.items() if k != "key_extra"}
    out["key_extra_sha256"] = hashlib.sha256(
        canonical_json(params["key_extra"]).encode()
    ).hexdigest()
    return out


def key_components(
    *,
    spec: StageSpec,
    params: Mapping[str, Any],
    code: Mapping[str, str],
    unit: str | None,
    inputs: Mapping[str, str | list[str]],
    sources: Mapping[str, str],
) -> dict[str, Any]:
    """Everything that determines an instance's outputs, as canonical-JSON-able data."""
    return {
        "key_scheme": KEY_SCHEME,
        "contract": CONTRACT_VERSION,
        "stage": spec.name,
        "strapcal": __version__,
        "code": dict(code),
        "params": params,
        "unit": unit,
        "inputs": dict(inputs),
        "sources": dict(sources),
        "libraries": library_versions(),
    }


#: Components that are the same for every instance of a stage (encoded once per stage).
_STAGE_PARTS = ("key_scheme", "contract", "stage", "strapcal", "code", "libraries")


def instance_key(
    components: Mapping[str, Any],
    *,
    params_json: str | None = None,
    stage_json: str | None = None,
) -> str:
    """sha256 over three canonical JSON texts joined by newlines: the stage-wide components
    (:data:`_STAGE_PARTS`), the params, and the per-instance rest (unit, inputs, sources).

    Callers that key many instances of one stage pass the first two, encoded once.
    """
    if stage_json is None:
        stage_json = canonical_json({k: components[k] for k in _STAGE_PARTS})
    if params_json is None:
        params_json = canonical_json(components["params"])
    rest = canonical_json(
        {k: v for k, v in components.items() if k not in _STAGE_PARTS and k != "params"}
    )
    return hashlib.sha256("\n".join((stage_json, params_json, rest)).encode()).hexdigest()


def stage_json(components: Mapping[str, Any]) -> str:
    """Canonical JSON of the stage-wide part of ``components`` (see :func:`instance_key`)."""
    return canonical_json({k: components[k] for k in _STAGE_PARTS})
