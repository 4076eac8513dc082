"""pipeline.yaml (schema 1): loading, plugin import and validation, once, at load time.

Every error is a :class:`~strapcal.errors.ConfigError` whose message is one line
``pipeline.yaml:LINE:COL: message`` naming the bad key or value (and, where it helps, the closest
valid names). Loading changes nothing on disk.

Plugins: loading a pipeline *executes* the files under ``plugins:``, so every command that loads the
project (``run``, and the read-only ``status``, ``dag`` and ``show`` too) runs them. It must: a
plugin's stages declare the params, outputs and code that validation and the cache keys are made
of, and nothing but importing the file yields them. A plugin is therefore project code, like
pipeline.yaml itself, and only a file inside the project may be one: an absolute path, a ``..``
component or a symlink leading out of the project is refused before the file is read.
"""

from __future__ import annotations

import dataclasses
import difflib
import fnmatch
import hashlib
import os
import re
import sys
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from strapcal.datasets import validate_id
from strapcal.errors import ConfigError, StrapcalError
from strapcal.pipeline import registry
from strapcal.pipeline.registry import Blob, StageSpec, UnknownStageError, get_stage
from strapcal.pipeline.yamlio import Mark, YList, YMap, load_yaml, mark_of

__all__ = [
    "PIPELINE_FILE",
    "PIPELINE_SCHEMA",
    "Dep",
    "Pipeline",
    "StageDecl",
    "build_params",
    "load_pipeline",
    "load_plugin",
]

PIPELINE_FILE = "pipeline.yaml"
PIPELINE_SCHEMA = 1

_TOP_KEYS = ("schema", "project", "units", "params", "plugins", "stages")
_STAGE_KEYS = ("uses", "foreach", "collect", "deps", "params", "outs")
_PARAM_REF = re.compile(r"\$\{params\.([A-Za-z_][A-Za-z0-9_]*)\}")
_PUBLISH_FIELD = re.compile(r"\{([^{}]*)\}")


@dataclass(frozen=True)
class Dep:
    """One input binding: ``role`` of this stage reads ``output`` of stage ``stage``."""

    role: str
    stage: str
    output: str


@dataclass(frozen=True)
class StageDecl:
    """A validated stage declaration of pipeline.yaml."""

    name: str
    uses: str
    spec: StageSpec
    fanout: Literal["foreach", "collect"]
    deps: tuple[Dep, ...]
    params: Any
    params_raw: dict[str, Any]
    publish: dict[str, str]

    @property
    def upstream(self) -> tuple[str, ...]:
        """Names of the stages this one reads from (sorted, unique)."""
        return tuple(sorted({d.stage for d in self.deps}))


@dataclass(frozen=True)
class Pipeline:
    """A loaded, validated project."""

    root: Path
    project: str
    units: tuple[str, ...]
    params: dict[str, Any]
    plugins: tuple[Path, ...]
    stages: dict[str, StageDecl]
    order: tuple[str, ...]
    source_text: str = field(repr=False, default="")


def _err(mark: Mark, msg: str) -> ConfigError:
    return ConfigError(f"{PIPELINE_FILE}:{mark[0]}:{mark[1]}: {msg}")


def _hint(name: str, choices: typing.Iterable[str]) -> str:
    close = difflib.get_close_matches(str(name), list(choices), n=3)
    return f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""


def _check_keys(doc: YMap, allowed: tuple[str, ...], where: str) -> None:
    for key in doc:
        if key not in allowed:
            raise _err(
                mark_of(doc, key, value=False),
                f"unknown key {key!r} in {where}{_hint(str(key), allowed)}"
                + ("" if _hint(str(key), allowed) else f" (allowed: {', '.join(allowed)})"),
            )


# --------------------------------------------------------------------------------------- plugins
_PLUGIN_PREFIX = "_strapcal_plugin_"


def _plugin_path(root: Path, p: str, i: int, mark: Mark) -> Path:
    """The resolved path of ``plugins[i]``: a file inside the project ``root``, or a located error.

    A plugin is project code: an absolute path, a ``..`` component or a symlink that leads out of
    the project is refused before anything is read, since loading the pipeline executes the file.
    """
    fix = "copy the file into the project and name it relative to pipeline.yaml"
    given = Path(p)
    if given.is_absolute():
        raise _err(
            mark, f"plugins[{i}] = {p!r} is an absolute path; plugins are project files: {fix}"
        )
    if ".." in given.parts:
        raise _err(mark, f"plugins[{i}] = {p!r} leaves the project ('..'); {fix}")
    ppath = (root / given).resolve()
    if not ppath.is_relative_to(root):
        raise _err(mark, f"plugins[{i}] = {p!r} is a link to {ppath}, outside the project; {fix}")
    if not ppath.is_file():
        raise _err(mark, f"plugins[{i}]: file {p!r} not found in {root}")
    return ppath


def load_plugin(path: Path) -> types.ModuleType:
    """Import the plugin file ``path`` (registering its stages) and return its module.

    The module name is derived from the file's content hash, so importing identical source twice
    is a no-op, while edited source replaces the stages the previous version registered.
    """
    source = path.read_bytes()
    digest = hashlib.sha256(source).hexdigest()[:16]
    name = f"{_PLUGIN_PREFIX}{re.sub(r'[^A-Za-z0-9_]', '_', path.stem)}_{digest}"
    if name in sys.modules:
        return sys.modules[name]
    same_stem = re.compile(re.escape(name[:-16]) + r"[0-9a-f]{16}")
    stale = [n for n in sys.modules if same_stem.fullmatch(n)]
    # A different version of this plugin was imported before (same process): forget its stages.
    for stage_name, registered in list(registry._REGISTRY.items()):
        if registered.func.__module__ in stale:
            del registry._REGISTRY[stage_name]
    # Compiled here rather than through the import system, so that no __pycache__ is written into
    # the project (loading a pipeline must not change anything on disk).
    module = types.ModuleType(name)
    module.__file__ = str(path)
    sys.modules[name] = module
    try:
        exec(compile(source, str(path), "exec"), module.__dict__)
    except Exception:
        del sys.modules[name]
        raise
    return module


# ---------------------------------------------------------------------------------------- params
def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(value: Any, tp: Any, where: str, mark: Mark) -> Any:
    """Coerce a YAML value to the annotated type ``tp`` or raise a located error."""
    if tp is Any or tp is object:
        return value
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is typing.Union or origin is types.UnionType:
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where, mark)
            except ConfigError as exc:
                errors.append(exc)
        raise _err(mark, f"{where} = {value!r} is not a {_type_name(tp)}")
    if origin is Literal:
        for choice in args:
            if value == choice and type(value) is type(choice):
                return choice
        raise _err(
            mark,
            f"{where} = {value!r} is not one of {', '.join(repr(a) for a in args)}"
            + _hint(str(value), [str(a) for a in args]),
        )
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise _err(mark, f"{where} = {value!r} is not a boolean (true/false)")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise _err(mark, f"{where} = {value!r} is not an integer")
    if tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        raise _err(mark, f"{where} = {value!r} is not a number")
    if tp is str:
        if isinstance(value, str):
            return value
        raise _err(mark, f"{where} = {value!r} is not a string (quote it)")
    if origin in (tuple, list) or tp in (tuple, list):
        if not isinstance(value, list | tuple):
            raise _err(mark, f"{where} = {value!r} is not a list")
        if args and not (len(args) == 2 and args[1] is Ellipsis) and len(args) != len(value):
            raise _err(mark, f"{where} needs {len(args)} items, got {len(value)}")
        items = []
        for i, item in enumerate(value):
            item_tp = (
                (args[0] if len(args) == 2 and args[1] is Ellipsis else args[i]) if args else Any
            )
            items.append(_coerce(item, item_tp, f"{where}[{i}]", mark_of(value, i)))
        return tuple(items) if (origin or tp) is tuple else items
    if origin in (dict, Mapping) or tp is dict or origin is typing.get_origin(Mapping[str, Any]):
        if not isinstance(value, dict):
            raise _err(mark, f"{where} = {value!r} is not a mapping")
        ktp, vtp = args if len(args) == 2 else (Any, Any)
        return {
            _coerce(k, ktp, f"{where} key", mark_of(value, k, value=False)): _coerce(
                v, vtp, f"{where}.{k}", mark_of(value, k)
            )
            for k, v in value.items()
        }
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise _err(mark, f"{where} = {value!r} is not a mapping")
        return _build_dataclass(tp, value, where, mark)
    return value


def _build_dataclass(cls: type, raw: Mapping[str, Any], where: str, mark: Mark) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        if key not in fields:
            raise _err(
                mark_of(raw, key, value=False),
                f"unknown param {key!r} in {where}{_hint(str(key), fields)}"
                + ("" if _hint(str(key), fields) else f" (known: {', '.join(sorted(fields))})"),
            )
        kwargs[key] = _coerce(value, hints.get(key, Any), f"{where}.{key}", mark_of(raw, key))
    for name, f in fields.items():
        if (
            name not in kwargs
            and f.default is dataclasses.MISSING
            and f.default_factory is dataclasses.MISSING
        ):
            raise _err(mark, f"{where}.{name} is required (no default)")
    try:
        return cls(**kwargs)
    except (ValueError, TypeError, StrapcalError) as exc:
        msg = re.sub(r"^[\w.]+ params: ", "", " ".join(str(exc).split()))
        raise _err(mark, f"{where}: {msg}") from None


def build_params(cls: type, raw: Mapping[str, Any], *, where: str = "params") -> Any:
    """Construct the params dataclass ``cls`` from plain data (coercing and validating)."""
    mark = getattr(raw, "mark", (1, 1))
    return _build_dataclass(cls, raw, where, mark)


def _substitute(value: Any, shared: Mapping[str, Any], mark: Mark, where: str) -> Any:
    """Replace ``${params.name}`` references (whole value, or inside strings)."""
    if isinstance(value, str):
        whole = _PARAM_REF.fullmatch(value)

        def lookup(name: str) -> Any:
            if name not in shared:
                raise _err(
                    mark,
                    f"undefined ${{params.{name}}} in {where}{_hint(name, shared)}"
                    + ("" if _hint(name, shared) else " (define it under top-level params:)"),
                )
            return shared[name]

        if whole:
            return lookup(whole.group(1))
        return _PARAM_REF.sub(lambda m: str(lookup(m.group(1))), value)
    if isinstance(value, YMap):
        out = YMap()
        out.mark, out.key_marks = value.mark, value.key_marks
        for k, v in value.items():
            vm = value.value_marks.get(k, mark)
            out[k] = _substitute(v, shared, vm, f"{where}.{k}")
            out.value_marks[k] = vm
        return out
    if isinstance(value, YList):
        outl = YList()
        outl.mark = value.mark
        for i, v in enumerate(value):
            im = value.item_marks[i]
            outl.append(_substitute(v, shared, im, f"{where}[{i}]"))
            outl.item_marks.append(im)
        return outl
    return value


def _plain(value: Any) -> Any:
    """YAML containers to plain dict/list (for the lock and the task specs)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


# ------------------------------------------------------------------------------------------ load
def _load_units(doc: YMap, root: Path) -> tuple[str, ...]:
    if "units" not in doc:
        raise _err(doc.mark, "missing top-level key 'units' (a list of unit ids or {glob: '*'})")
    units = doc["units"]
    um = mark_of(doc, "units")
    if isinstance(units, YMap):
        _check_keys(units, ("glob",), "units")
        pattern = units.get("glob")
        if not isinstance(pattern, str) or not pattern:
            raise _err(um, "units.glob must be a non-empty string such as '*'")
        datasets = root / "datasets"
        if not datasets.is_dir():
            raise _err(
                mark_of(units, "glob"),
                f"units: {{glob: {pattern!r}}} needs a datasets/ folder in {root} "
                "(create it, or list the units explicitly)",
            )
        names = sorted(
            e.name
            for e in os.scandir(datasets)
            if e.is_dir() and not e.name.startswith(".") and fnmatch.fnmatchcase(e.name, pattern)
        )
        ids = []
        for name in names:
            try:
                ids.append(validate_id(name))
            except ValueError as exc:
                raise _err(mark_of(units, "glob"), f"datasets/{name}: {exc}") from None
        return tuple(ids)
    if isinstance(units, YList):
        seen: set[str] = set()
        for i, unit in enumerate(units):
            try:
                validate_id(unit if isinstance(unit, str) else repr(unit))
            except ValueError as exc:
                raise _err(mark_of(units, i), f"units[{i}]: {exc}") from None
            if unit in seen:
                raise _err(mark_of(units, i), f"units[{i}]: duplicate unit id {unit!r}")
            seen.add(unit)
        return tuple(units)
    raise _err(um, "units must be a list of unit ids or a mapping {glob: 'pattern'}")


def _parse_dep(ref: Any, mark: Mark, where: str) -> tuple[str, str]:
    if not isinstance(ref, str) or ref.count(".") != 1 or not all(ref.split(".")):
        raise _err(mark, f"{where} = {ref!r} must be 'stage.output'")
    stage_name, output = ref.split(".")
    return stage_name, output


def _has_field(cls: type, name: str) -> bool:
    return dataclasses.is_dataclass(cls) and any(f.name == name for f in dataclasses.fields(cls))


def _site_gravity(shared: YMap) -> float | None:
    """The gravity of ``params.site`` (``{gravity: ...}`` or ``{latitude_deg, height_m}``),
    validated with a located error; ``None`` when the project declares no site."""
    if "site" not in shared:
        return None
    from strapcal.calibration.site import Site

    value = shared["site"]
    try:
        return Site.from_mapping(value, where="params.site").gravity
    except ConfigError as exc:
        raise _err(mark_of(shared, "site"), str(exc)) from None


def _load_stage(
    name: str,
    body: Any,
    mark: Mark,
    shared: Mapping[str, Any],
    name_mark: Mark,
    site_gravity: float | None = None,
) -> tuple[StageDecl, list[tuple[Dep, Mark]]]:
    where = f"stages.{name}"
    if not isinstance(body, YMap):
        raise _err(mark, f"{where} must be a mapping with at least 'uses:'")
    _check_keys(body, _STAGE_KEYS, where)
    uses = body.get("uses")
    if not isinstance(uses, str):
        raise _err(name_mark, f"{where}: missing 'uses:' (the registered stage name)")
    try:
        spec = get_stage(uses)
    except UnknownStageError as exc:
        raise _err(mark_of(body, "uses"), f"{where}.uses: {exc.args[0]}") from None
    if "foreach" in body and "collect" in body:
        raise _err(
            mark_of(body, "collect", value=False), f"{where}: use foreach or collect, not both"
        )
    fanout: Literal["foreach", "collect"] = "foreach" if spec.scope == "unit" else "collect"
    for key in ("foreach", "collect"):
        if key in body:
            if body[key] != "units":
                raise _err(
                    mark_of(body, key), f"{where}.{key} = {body[key]!r}: only 'units' is supported"
                )
            fanout = "foreach" if key == "foreach" else "collect"
    expected = "foreach" if spec.scope == "unit" else "collect"
    if fanout != expected:
        raise _err(
            mark_of(body, fanout, value=False),
            f"{where}: stage {uses!r} is a {spec.scope} stage; use '{expected}: units'",
        )
    roles = spec.inputs + spec.optional_inputs
    deps: list[tuple[Dep, Mark]] = []
    raw_deps = body.get("deps", YMap())
    if isinstance(raw_deps, YList):
        for i, ref in enumerate(raw_deps):
            st, out = _parse_dep(ref, mark_of(raw_deps, i), f"{where}.deps[{i}]")
            deps.append((Dep(out, st, out), mark_of(raw_deps, i)))
    elif isinstance(raw_deps, YMap):
        for role, ref in raw_deps.items():
            st, out = _parse_dep(ref, mark_of(raw_deps, role), f"{where}.deps.{role}")
            deps.append((Dep(str(role), st, out), mark_of(raw_deps, role, value=False)))
    else:
        raise _err(
            mark_of(body, "deps"), f"{where}.deps must be a mapping role: stage.output or a list"
        )
    bound = set()
    for dep, dmark in deps:
        if dep.role not in roles:
            raise _err(
                dmark,
                f"{where}.deps: stage {uses!r} has no input {dep.role!r}{_hint(dep.role, roles)}"
                + ("" if _hint(dep.role, roles) else f" (inputs: {', '.join(roles) or 'none'})"),
            )
        if dep.role in bound:
            raise _err(dmark, f"{where}.deps: input {dep.role!r} is bound twice")
        bound.add(dep.role)
    missing = [r for r in spec.inputs if r not in bound]
    if missing:
        raise _err(
            mark_of(body, "deps", value=False) if "deps" in body else name_mark,
            f"{where}: required input(s) {', '.join(repr(m) for m in missing)} of {uses!r} not bound "
            f"in deps (e.g. deps: {{{missing[0]}: stage.output}})",
        )
    raw_params = body.get("params", YMap())
    if not isinstance(raw_params, YMap):
        raise _err(mark_of(body, "params"), f"{where}.params must be a mapping")
    resolved = _substitute(raw_params, shared, mark_of(body, "params"), f"{where}.params")
    if not raw_params:
        resolved.mark = body.mark
    if (
        site_gravity is not None
        and "g_local" not in resolved
        and _has_field(spec.params, "g_local")
    ):
        resolved["g_local"] = site_gravity  # the project's site, declared once (params.site)
    params = build_params(spec.params, resolved, where=f"{where}.params")
    publish: dict[str, str] = {}
    outs = body.get("outs")
    if outs is not None:
        items: list[tuple[Any, Any, Mark]]
        if isinstance(outs, YList):
            items = [(o, None, mark_of(outs, i)) for i, o in enumerate(outs)]
        elif isinstance(outs, YMap):
            items = [(o, p, mark_of(outs, o, value=False)) for o, p in outs.items()]
        else:
            raise _err(
                mark_of(body, "outs"), f"{where}.outs must be a list or a mapping output: path"
            )
        for out_name, path, omark in items:
            if out_name not in spec.outputs:
                raise _err(
                    omark,
                    f"{where}.outs: stage {uses!r} has no output {out_name!r}"
                    f"{_hint(str(out_name), spec.outputs)}",
                )
            if path is None:
                continue
            pmark = mark_of(outs, out_name)
            if not isinstance(path, str) or not path:
                raise _err(pmark, f"{where}.outs.{out_name} must be a path template string")
            fields = set(_PUBLISH_FIELD.findall(path))
            allowed = {"unit"} if fanout == "foreach" else set()
            if fields - allowed:
                raise _err(
                    pmark,
                    f"{where}.outs.{out_name} = {path!r}: unknown placeholder(s) "
                    f"{', '.join(sorted(fields - allowed))} (allowed: {', '.join(sorted(allowed)) or 'none'})",
                )
            parts = Path(path).parts
            if (
                Path(path).is_absolute()
                or ".." in parts
                or parts[:1] in (("stages",), (".strapcal",))
            ):
                raise _err(
                    pmark,
                    f"{where}.outs.{out_name} = {path!r} must be a relative path inside the project",
                )
            publish[str(out_name)] = path
    decl = StageDecl(
        name=name,
        uses=uses,
        spec=spec,
        fanout=fanout,
        deps=tuple(d for d, _ in deps),
        params=params,
        params_raw=_plain(resolved),
        publish=publish,
    )
    return decl, deps


def _find_cycle(graph: Mapping[str, tuple[str, ...]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in graph[node]:
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in graph:
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def _topo(graph: Mapping[str, tuple[str, ...]]) -> tuple[str, ...]:
    order: list[str] = []
    done: set[str] = set()

    def visit(node: str) -> None:
        if node in done:
            return
        for nxt in sorted(graph[node]):
            visit(nxt)
        done.add(node)
        order.append(node)

    for node in graph:
        visit(node)
    return tuple(order)


def load_pipeline(root: Path | str) -> Pipeline:
    """Load and validate ``root/pipeline.yaml``, importing (executing) its plugins.

    Plugins must be files inside ``root``; see the module docstring for why status, dag and show
    execute them too.

    Raises
    ------
    ConfigError
        ``pipeline.yaml:LINE:COL: message`` for the first problem found.
    """
    root = Path(root).resolve()
    path = root / PIPELINE_FILE
    if not path.is_file():
        raise ConfigError(
            f"no {PIPELINE_FILE} in {root} (run 'strapcal init DIR' or pass --project)"
        )
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{PIPELINE_FILE}: not UTF-8 text (byte {exc.start}); save it as UTF-8 YAML "
            "(or restore it with 'git checkout pipeline.yaml')"
        ) from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from None
    doc = load_yaml(text, filename=PIPELINE_FILE)
    if not isinstance(doc, YMap):
        raise _err((1, 1), "the document must be a mapping with schema, project, units and stages")
    _check_keys(doc, _TOP_KEYS, "pipeline.yaml")
    if doc.get("schema") != PIPELINE_SCHEMA:
        raise _err(
            mark_of(doc, "schema") if "schema" in doc else doc.mark,
            f"schema = {doc.get('schema')!r}: this strapcal reads pipeline.yaml schema {PIPELINE_SCHEMA} "
            f"(add 'schema: {PIPELINE_SCHEMA}')",
        )
    project = doc.get("project")
    if not isinstance(project, str) or not project:
        raise _err(
            mark_of(doc, "project") if "project" in doc else doc.mark, "project must be a name"
        )
    shared = doc.get("params", YMap())
    if not isinstance(shared, YMap):
        raise _err(mark_of(doc, "params"), "params must be a mapping name: value")
    units = _load_units(doc, root)
    try:
        registry.all_stages()
    except Exception as exc:
        msg = " ".join(f"{type(exc).__name__}: {exc}".split())
        raise StrapcalError(f"cannot import the built-in stages (strapcal.stages): {msg}") from None
    plugins = doc.get("plugins", YList())
    if not isinstance(plugins, YList):
        raise _err(mark_of(doc, "plugins"), "plugins must be a list of Python files")
    plugin_paths = []
    for i, p in enumerate(plugins):
        pm = mark_of(plugins, i)
        if not isinstance(p, str) or not p.endswith(".py"):
            raise _err(pm, f"plugins[{i}] = {p!r} must be a .py file relative to the project")
        ppath = _plugin_path(root, p, i, pm)
        try:
            load_plugin(ppath)
        except ConfigError:
            raise
        except Exception as exc:
            msg = " ".join(f"{type(exc).__name__}: {exc}".split())
            raise _err(pm, f"plugins[{i}] {p!r} failed to import: {msg}") from None
        plugin_paths.append(ppath)
    stages_doc = doc.get("stages")
    if not isinstance(stages_doc, YMap) or not stages_doc:
        raise _err(
            mark_of(doc, "stages") if "stages" in doc else doc.mark,
            "stages must be a non-empty mapping name: {uses: ...}",
        )
    decls: dict[str, StageDecl] = {}
    dep_marks: dict[str, list[tuple[Dep, Mark]]] = {}
    site_gravity = _site_gravity(shared)
    for name, body in stages_doc.items():
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_\-]*", name):
            raise _err(
                mark_of(stages_doc, name, value=False),
                f"stage name {name!r}: use letters, digits, '_' and '-' (no '.' or '@')",
            )
        decls[name], dep_marks[name] = _load_stage(
            name,
            body,
            mark_of(stages_doc, name),
            shared,
            mark_of(stages_doc, name, value=False),
            site_gravity,
        )
    for name, deps in dep_marks.items():
        for dep, dmark in deps:
            if dep.stage not in decls:
                raise _err(
                    dmark,
                    f"stages.{name}.deps.{dep.role}: no stage {dep.stage!r}{_hint(dep.stage, decls)}",
                )
            up = decls[dep.stage]
            if dep.output not in up.spec.outputs:
                raise _err(
                    dmark,
                    f"stages.{name}.deps.{dep.role}: stage {dep.stage!r} ({up.uses}) has no output "
                    f"{dep.output!r}{_hint(dep.output, up.spec.outputs)}"
                    + (
                        ""
                        if _hint(dep.output, up.spec.outputs)
                        else f" (outputs: {', '.join(up.spec.outputs)})"
                    ),
                )
            if (
                decls[name].fanout == "collect"
                and up.fanout == "foreach"
                and isinstance(up.spec.outputs[dep.output], Blob)
            ):
                raise _err(
                    dmark,
                    f"stages.{name}.deps.{dep.role}: {dep.stage}.{dep.output} is a per-unit blob; "
                    "a collect stage can only stack tables",
                )
    graph = {name: decl.upstream for name, decl in decls.items()}
    cycle = _find_cycle(graph)
    if cycle:
        # Report at the dependency that closes the cycle.
        first = cycle[0]
        mark = next(
            (m for d, m in dep_marks[first] if d.stage == cycle[1]),
            mark_of(stages_doc, first, value=False),
        )
        raise _err(mark, f"dependency cycle: {' -> '.join(cycle)}")
    return Pipeline(
        root=root,
        project=project,
        units=units,
        params=_plain(shared),
        plugins=tuple(plugin_paths),
        stages=decls,
        order=_topo(graph),
        source_text=text,
    )
