"""One contract suite over every registered stage (built-in stages and the engine's toy stages).

Convention: a stage provides example inputs either as an ``example`` attribute on the registered
function, or in a module-level ``EXAMPLES`` mapping of its module; each is a callable returning
``(StageContext, params)``. A stage without an example fails :func:`test_every_stage_has_an_example`.
For each example the stage must be deterministic (byte-identical Parquet through the store's
writer), do no file or network I/O, and return exactly its declared outputs, matching their schemas.

Two more contracts make the cache honest. A stage's ``modules=`` must name every ``strapcal``
module it computes with (their source enters its cache key), checked against the import graph
walked statically (:func:`required_modules`). And the no-I/O guard refuses not only ``open`` and
sockets but the Rust/C++ readers and writers that never call ``open``: polars ``read_*``,
``scan_*``, ``DataFrame.write_*`` and ``LazyFrame.sink_*``, pyarrow.parquet, and numpy's
load/save family, unless they are given an in-memory buffer (:func:`no_io`).
"""

from __future__ import annotations

import ast
import builtins
import functools
import importlib.util
import inspect
import io
import os
import socket
import sys
import textwrap
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from strapcal.pipeline.config import load_plugin
from strapcal.pipeline.keys import _module_file, stage_code
from strapcal.pipeline.registry import Blob, StageContext, StageSpec, Table, all_stages
from strapcal.pipeline.store import check_schema, parquet_bytes

PLUGINS = Path(__file__).resolve().parent / "engine_plugins"
for _plugin in ("toy_source.py", "toy.py"):
    load_plugin(PLUGINS / _plugin)

STAGES = all_stages()


def example_of(spec: StageSpec) -> Callable[[], tuple[Any, Any]] | None:
    """The stage's example factory, by the convention above (or ``None``)."""
    ex = getattr(spec.func, "example", None)
    if callable(ex):
        return ex  # type: ignore[no-any-return]
    examples = getattr(sys.modules.get(spec.func.__module__), "EXAMPLES", None) or {}
    found = examples.get(spec.name)
    return found if callable(found) else None


def test_every_stage_has_an_example() -> None:
    missing = sorted(name for name, spec in STAGES.items() if example_of(spec) is None)
    assert not missing, (
        f"stages without a contract example (add EXAMPLES[...] or fn.example): {missing}"
    )


class _NoIO(Exception):
    pass


#: The parameter that names where an I/O entry point reads or writes (the first one present).
_TARGETS = ("source", "file", "fname", "where", "path", "root_path", "path_or_paths", "target")
#: polars names under the read_/scan_/write_/sink_ prefixes that touch no file.
_POLARS_IN_MEMORY = frozenset({"scan_arrow_c_stream", "sink_batches"})
#: Writers that return the serialised bytes or text when given no file.
_NONE_IS_MEMORY = frozenset(
    {"write_csv", "write_ipc", "write_ipc_stream", "write_json", "write_ndjson"}
)
#: Readers that take a list of text lines as well as a file name (a list of paths elsewhere).
_TEXT_LINES = frozenset({"numpy.loadtxt", "numpy.genfromtxt"})
_BUFFERS = (
    bytes,
    bytearray,
    memoryview,
    io.BytesIO,
    io.StringIO,
    pa.Buffer,
    pa.BufferReader,
    pa.BufferOutputStream,
    pa.MockOutputStream,
)


def io_functions() -> dict[str, Callable[..., Any]]:
    """The module-level readers and writers the guard wraps, by qualified name: polars'
    ``read_*``/``scan_*`` (all of them, as this polars version has them), pyarrow.parquet's and
    numpy's file readers and writers."""
    found: dict[str, Callable[..., Any]] = {
        f"polars.{n}": getattr(pl, n)
        for n in dir(pl)
        if n.startswith(("read_", "scan_")) and n not in _POLARS_IN_MEMORY
    }
    for n in ("read_table", "read_pandas", "read_metadata", "read_schema"):
        found[f"pyarrow.parquet.{n}"] = getattr(pq, n)
    for n in ("write_table", "write_metadata", "write_to_dataset"):
        found[f"pyarrow.parquet.{n}"] = getattr(pq, n)
    for n in ("load", "save", "savez", "savez_compressed", "loadtxt", "savetxt", "genfromtxt"):
        found[f"numpy.{n}"] = getattr(np, n)
    for n in ("fromfile", "fromregex"):
        found[f"numpy.{n}"] = getattr(np, n)
    return found


def io_methods() -> dict[str, tuple[type, str]]:
    """The I/O methods the guard wraps: ``DataFrame.write_*``, ``LazyFrame.sink_*`` and the
    pyarrow.parquet file, writer and dataset constructors."""
    found: dict[str, tuple[type, str]] = {
        f"polars.{cls.__name__}.{n}": (cls, n)
        for cls in (pl.DataFrame, pl.LazyFrame)
        for n in vars(cls)
        if n.startswith(("write_", "sink_")) and n not in _POLARS_IN_MEMORY
    }
    for cls in (pq.ParquetFile, pq.ParquetWriter, pq.ParquetDataset):
        found[f"pyarrow.parquet.{cls.__name__}"] = (cls, "__init__")
    return found


def _in_memory(value: Any, name: str) -> bool:
    if value is None:
        return name.rsplit(".", 1)[-1] in _NONE_IS_MEMORY
    if isinstance(value, list | tuple) and name in _TEXT_LINES:
        return all(isinstance(v, str | bytes) for v in value)
    if isinstance(value, list | tuple):
        return bool(value) and all(_in_memory(v, name) for v in value)
    return isinstance(value, _BUFFERS)


def _refusing(name: str, func: Callable[..., Any]) -> Callable[..., Any]:
    """``func``, refusing any call whose target is not an in-memory buffer (paths, open files,
    URIs, connections; a function with no target parameter is refused outright)."""
    try:
        sig: inspect.Signature | None = inspect.signature(func)
    except (TypeError, ValueError):
        sig = None
    params = list(sig.parameters) if sig is not None else []
    target = next((p for p in params if p in _TARGETS), None)

    @functools.wraps(func)
    def guarded(*args: Any, **kwargs: Any) -> Any:
        if sig is not None and target is not None:
            try:
                value = sig.bind_partial(*args, **kwargs).arguments.get(target)
            except TypeError:
                return func(*args, **kwargs)  # let the real function report the bad call
            if _in_memory(value, name):
                return func(*args, **kwargs)
            raise _NoIO(f"I/O inside a stage function: {name}({target}={value!r})")
        raise _NoIO(f"I/O inside a stage function: {name}")

    guarded.__strapcal_no_io__ = True  # type: ignore[attr-defined]
    return guarded


@contextmanager
def no_io() -> Iterator[None]:
    """Refuse file and network I/O: ``open``, ``os.open``, socket connects, and the entry
    points of :func:`io_functions` and :func:`io_methods` unless given an in-memory buffer.

    Module functions are replaced wherever a module binds them (``pl.read_parquet`` is also
    ``polars.io.parquet.functions.read_parquet``, and a stage module may have imported it by
    name), so the guard sees the call however it is spelt.
    """

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise _NoIO(f"I/O inside a stage function: {args[:1]!r}")

    wrapped = {id(f): (f, _refusing(n, f)) for n, f in io_functions().items()}
    undo: list[Callable[[], None]] = []
    for module in list(sys.modules.values()):
        namespace = getattr(module, "__dict__", None)
        if not isinstance(namespace, dict):
            continue
        for attr, value in list(namespace.items()):
            hit = wrapped.get(id(value))
            if hit is not None and hit[0] is value:
                namespace[attr] = hit[1]
                undo.append(functools.partial(namespace.__setitem__, attr, value))
    for n, (cls, attr) in io_methods().items():
        original = vars(cls)[attr]
        setattr(cls, attr, _refusing(n, original))
        undo.append(functools.partial(setattr, cls, attr, original))

    saved = (builtins.open, io.open, os.open, socket.socket.connect)
    builtins.open = io.open = refuse  # type: ignore[assignment]
    os.open = refuse  # type: ignore[assignment]
    socket.socket.connect = refuse  # type: ignore[method-assign]
    try:
        yield
    finally:
        builtins.open, io.open, os.open, socket.socket.connect = saved  # type: ignore[method-assign]
        for restore in reversed(undo):
            restore()


def _encode(spec: StageSpec, outputs: Any) -> dict[str, bytes]:
    assert isinstance(outputs, dict), f"{spec.name} returned {type(outputs).__name__}"
    assert set(outputs) == set(spec.outputs), (
        f"{spec.name}: {sorted(outputs)} != {sorted(spec.outputs)}"
    )
    out = {}
    for name, decl in spec.outputs.items():
        value = outputs[name]
        if isinstance(decl, Table):
            assert isinstance(value, pl.DataFrame), f"{spec.name}.{name} is not a DataFrame"
            check_schema(value, decl.schema, where=f"{spec.name}.{name}")
            out[name] = parquet_bytes(value)
        else:
            assert isinstance(decl, Blob) and isinstance(value, bytes), (
                f"{spec.name}.{name} is not bytes"
            )
            out[name] = value
    return out


@pytest.mark.parametrize("name", sorted(STAGES))
def test_stage_contract(name: str) -> None:
    spec = STAGES[name]
    factory = example_of(spec)
    if factory is None:
        pytest.fail(f"{name} has no contract example (module {spec.func.__module__})")
    ctx, params = factory()
    first = _encode(spec, spec.func(ctx, params))  # also warms lazy imports outside the I/O ban
    ctx2, params2 = factory()
    with no_io():
        second_raw = spec.func(ctx2, params2)
    assert _encode(spec, second_raw) == first, f"{name} is not deterministic"
    assert set(ctx.inputs) <= set(spec.inputs) | set(spec.optional_inputs)


def test_no_io_guard_catches_file_access() -> None:
    with no_io(), pytest.raises(_NoIO):
        open(__file__)  # noqa: SIM115
    with no_io(), pytest.raises(_NoIO):
        os.open(__file__, os.O_RDONLY)
    with no_io(), pytest.raises(_NoIO):
        socket.socket().connect(("127.0.0.1", 9))


# --- the no-I/O guard against each file reader and writer -------------------------------------

_FRAME = pl.DataFrame({"a": [1.0, 2.0, 3.0], "b": ["x", "y", "z"]})
_ARRAY = np.arange(3.0)


def _write_inputs(d: Path) -> None:
    _FRAME.write_parquet(d / "in.parquet")
    _FRAME.write_csv(d / "in.csv")
    _FRAME.write_ipc(d / "in.arrow")
    _FRAME.write_ipc_stream(d / "in.arrows")
    _FRAME.write_json(d / "in.json")
    _FRAME.write_ndjson(d / "in.ndjson")
    _FRAME.write_avro(d / "in.avro")
    np.save(d / "in.npy", _ARRAY)
    np.savetxt(d / "in.txt", _ARRAY)
    _ARRAY.tofile(d / "in.bin")


#: One real file read or write per entry point: ``act(folder)``.
IO_CASES: dict[str, Callable[[Path], Any]] = {
    "pl.read_parquet": lambda d: pl.read_parquet(d / "in.parquet"),
    "pl.read_parquet_schema": lambda d: pl.read_parquet_schema(d / "in.parquet"),
    "pl.read_parquet_metadata": lambda d: pl.read_parquet_metadata(d / "in.parquet"),
    "pl.read_csv": lambda d: pl.read_csv(d / "in.csv"),
    "pl.read_csv(str)": lambda d: pl.read_csv(str(d / "in.csv")),
    "pl.read_ipc": lambda d: pl.read_ipc(d / "in.arrow"),
    "pl.read_ipc_schema": lambda d: pl.read_ipc_schema(d / "in.arrow"),
    "pl.read_ipc_stream": lambda d: pl.read_ipc_stream(d / "in.arrows"),
    "pl.read_json": lambda d: pl.read_json(d / "in.json"),
    "pl.read_ndjson": lambda d: pl.read_ndjson(d / "in.ndjson"),
    "pl.read_avro": lambda d: pl.read_avro(d / "in.avro"),
    "pl.read_lines": lambda d: pl.read_lines(d / "in.csv"),
    "pl.scan_parquet": lambda d: pl.scan_parquet(d / "in.parquet").collect(),
    "pl.scan_parquet([paths])": lambda d: pl.scan_parquet([d / "in.parquet"]).collect(),
    "pl.scan_csv": lambda d: pl.scan_csv(d / "in.csv").collect(),
    "pl.scan_ipc": lambda d: pl.scan_ipc(d / "in.arrow").collect(),
    "pl.scan_ndjson": lambda d: pl.scan_ndjson(d / "in.ndjson").collect(),
    "pl.scan_lines": lambda d: pl.scan_lines(d / "in.csv").collect(),
    "DataFrame.write_parquet": lambda d: _FRAME.write_parquet(d / "out.parquet"),
    "DataFrame.write_csv": lambda d: _FRAME.write_csv(d / "out.csv"),
    "DataFrame.write_ipc": lambda d: _FRAME.write_ipc(d / "out.arrow"),
    "DataFrame.write_ipc_stream": lambda d: _FRAME.write_ipc_stream(d / "out.arrows"),
    "DataFrame.write_json": lambda d: _FRAME.write_json(d / "out.json"),
    "DataFrame.write_ndjson": lambda d: _FRAME.write_ndjson(d / "out.ndjson"),
    "DataFrame.write_avro": lambda d: _FRAME.write_avro(d / "out.avro"),
    "LazyFrame.sink_parquet": lambda d: _FRAME.lazy().sink_parquet(d / "out.parquet"),
    "LazyFrame.sink_csv": lambda d: _FRAME.lazy().sink_csv(d / "out.csv"),
    "LazyFrame.sink_ipc": lambda d: _FRAME.lazy().sink_ipc(d / "out.arrow"),
    "LazyFrame.sink_ndjson": lambda d: _FRAME.lazy().sink_ndjson(d / "out.ndjson"),
    "pq.read_table": lambda d: pq.read_table(d / "in.parquet"),
    "pq.read_pandas": lambda d: pq.read_pandas(d / "in.parquet"),
    "pq.read_metadata": lambda d: pq.read_metadata(d / "in.parquet"),
    "pq.read_schema": lambda d: pq.read_schema(d / "in.parquet"),
    "pq.ParquetFile": lambda d: pq.ParquetFile(d / "in.parquet").read(),
    "pq.ParquetDataset": lambda d: pq.ParquetDataset(d / "in.parquet").read(),
    "pq.write_table": lambda d: pq.write_table(_FRAME.to_arrow(), d / "out.parquet"),
    "pq.write_metadata": lambda d: pq.write_metadata(_FRAME.to_arrow().schema, d / "out.meta"),
    "pq.write_to_dataset": lambda d: pq.write_to_dataset(_FRAME.to_arrow(), d / "out_ds"),
    "pq.ParquetWriter": lambda d: pq.ParquetWriter(d / "out.parquet", _FRAME.to_arrow().schema),
    "np.load": lambda d: np.load(d / "in.npy"),
    "np.loadtxt": lambda d: np.loadtxt(d / "in.txt"),
    "np.genfromtxt": lambda d: np.genfromtxt(d / "in.txt"),
    "np.fromfile": lambda d: np.fromfile(d / "in.bin"),
    "np.fromregex": lambda d: np.fromregex(d / "in.txt", r"(\S+)", [("v", float)]),
    "np.save": lambda d: np.save(d / "out.npy", _ARRAY),
    "np.savez": lambda d: np.savez(d / "out.npz", a=_ARRAY),
    "np.savez_compressed": lambda d: np.savez_compressed(d / "out_c.npz", a=_ARRAY),
    "np.savetxt": lambda d: np.savetxt(d / "out.txt", _ARRAY),
    "ndarray.tofile": lambda d: _ARRAY.tofile(d / "out.bin"),
}


def _tree(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("case", sorted(IO_CASES))
def test_no_io_guard_fails_a_stage_that_does_file_io(case: str, tmp_path: Path) -> None:
    act = IO_CASES[case]

    def io_stage(ctx: StageContext, params: Any) -> dict[str, pl.DataFrame]:
        act(tmp_path)
        return {}

    ctx = StageContext(unit="u1", inputs={})
    _write_inputs(tmp_path)
    before = _tree(tmp_path)
    with no_io(), pytest.raises(_NoIO, match="I/O inside a stage function"):
        io_stage(ctx, None)
    assert _tree(tmp_path) == before, f"{case} wrote a file through the guard"
    io_stage(ctx, None)  # the same call without the guard is real, working I/O


def test_no_io_guard_sees_readers_imported_by_name(tmp_path: Path) -> None:
    # a stage module that did `from polars import read_parquet` holds the original function
    module = type(sys)("_strapcal_contract_io_probe")
    module.read_parquet = pl.read_parquet  # type: ignore[attr-defined]
    module.load = np.load  # type: ignore[attr-defined]
    _write_inputs(tmp_path)
    sys.modules[module.__name__] = module
    try:
        with no_io(), pytest.raises(_NoIO):
            module.read_parquet(tmp_path / "in.parquet")
        with no_io(), pytest.raises(_NoIO):
            module.load(tmp_path / "in.npy")
        assert module.read_parquet is pl.read_parquet  # restored on exit
    finally:
        del sys.modules[module.__name__]


def test_no_io_guard_wraps_every_entry_point() -> None:
    # Entry points without a case above (excel, database, delta, iceberg, clipboard, ...) are
    # still wrapped, and every read_/scan_/write_/sink_ of this polars version is listed.
    polars_names = {f"polars.{n}" for n in dir(pl) if n.startswith(("read_", "scan_"))}
    assert polars_names - set(io_functions()) == {f"polars.{n}" for n in _POLARS_IN_MEMORY} & (
        polars_names
    )
    with no_io():
        unwrapped = [
            n
            for n in io_functions()
            if not getattr(
                getattr(sys.modules[n.rsplit(".", 1)[0]], n.rsplit(".", 1)[1]),
                "__strapcal_no_io__",
                False,
            )
        ]
        unwrapped += [
            n
            for n, (cls, attr) in io_methods().items()
            if not getattr(getattr(cls, attr), "__strapcal_no_io__", False)
        ]
        with pytest.raises(_NoIO):
            pl.read_database("select 1", connection=None)
        with pytest.raises(_NoIO):
            _FRAME.write_excel()  # no workbook: writes dataframe.xlsx in the working folder
        with pytest.raises(_NoIO):
            _FRAME.write_clipboard()
    assert not unwrapped, f"not wrapped by the guard: {unwrapped}"
    assert not getattr(pl.read_parquet, "__strapcal_no_io__", False)  # restored
    assert not getattr(pl.DataFrame.write_parquet, "__strapcal_no_io__", False)


def test_no_io_guard_allows_in_memory_buffers() -> None:
    # stages parse the raw bytes they are given and encode blobs in memory: that is not I/O
    with no_io():
        buf = io.BytesIO()
        _FRAME.write_parquet(buf)
        assert pl.read_parquet(io.BytesIO(buf.getvalue())).equals(_FRAME)
        assert pl.scan_parquet(io.BytesIO(buf.getvalue())).collect().equals(_FRAME)
        assert pl.read_csv(_FRAME.write_csv().encode()).equals(_FRAME)
        assert pl.read_ipc(_FRAME.write_ipc(None).getvalue()).equals(_FRAME)
        assert pl.read_ndjson(io.StringIO(_FRAME.write_ndjson())).equals(_FRAME)
        sink = io.BytesIO()
        _FRAME.lazy().sink_parquet(sink)
        assert pl.read_parquet(sink.getvalue()).equals(_FRAME)
        out = pa.BufferOutputStream()
        pq.write_table(_FRAME.to_arrow(), out)
        assert pq.read_table(pa.BufferReader(out.getvalue())).equals(_FRAME.to_arrow())
        npy = io.BytesIO()
        np.save(npy, _ARRAY)
        npy.seek(0)
        assert np.array_equal(np.load(npy), _ARRAY)
        assert np.array_equal(np.loadtxt(["0", "1", "2"]), _ARRAY)
        assert pl.read_parquet(parquet_bytes(_FRAME)).equals(_FRAME)


# --- declared modules against the import graph -------------------------------------------------

#: The only modules a stage need not declare (nor are their imports followed), and why editing
#: them cannot change a stored result unnoticed:
#: - ``strapcal``: the package root holds ``__version__`` only, which is itself a key component.
#: - ``strapcal.errors``: exception classes; they decide what a failing stage raises, never what a
#:   successful one returns (a failed instance stores nothing).
#: - ``strapcal.pipeline`` and ``strapcal.pipeline.registry``: the declaration API (``stage``,
#:   ``StageContext``, ``Table``, ``Blob``), which computes nothing on the data. Like the runner
#:   that fills the context, the engine is versioned by ``KEY_SCHEME``, not fingerprinted.
#: - ``strapcal.stages._modules``: the names of the modules the calibrating stages declare, data
#:   only; every module it names is itself declared and fingerprinted.
#: Not excluded: ``strapcal.schemas`` (stages build and cast their outputs with its column lists
#: and dtypes; ``CONTRACT_VERSION`` is bumped by hand, a fingerprint cannot be forgotten) and the
#: rest of ``strapcal.pipeline`` (``sim.simulate`` hashes files encoded by ``store.parquet_bytes``).
ENGINE_MODULES = frozenset(
    {
        "strapcal",
        "strapcal.errors",
        "strapcal.pipeline",
        "strapcal.pipeline.registry",
        "strapcal.stages._modules",
    }
)

_DEFS = (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)


def _is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def _type_checking_only(node: ast.AST) -> bool:
    test = getattr(node, "test", None)
    return isinstance(node, ast.If) and (
        (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
        or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")
    )


def _imports(nodes: Iterable[ast.AST], module: str, is_package: bool) -> set[str]:
    """The ``strapcal`` modules imported anywhere inside ``nodes`` (function bodies included;
    ``if TYPE_CHECKING:`` blocks excluded, they never run). ``from a import b`` names module
    ``a.b`` when that is a module, else ``a``."""
    found: set[str] = set()
    todo = list(nodes)
    while todo:
        node = todo.pop()
        if _type_checking_only(node):
            todo.extend(node.orelse)  # type: ignore[attr-defined]
            continue
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = module.split(".") if is_package else module.split(".")[:-1]
                parts = parts[: len(parts) - node.level + 1]
                base = ".".join([*parts, *([node.module] if node.module else [])])
            else:
                base = node.module or ""
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if base.startswith("strapcal") and _is_module(sub) else base)
        todo.extend(ast.iter_child_nodes(node))
    return {m for m in found if m == "strapcal" or m.startswith("strapcal.")}


@functools.cache
def _parse(module: str) -> tuple[ast.Module, bool]:
    path = _module_file(module)
    assert path is not None, module
    return ast.parse(Path(path).read_text(encoding="utf-8")), path.endswith("__init__.py")


def _stage_module_imports(spec: StageSpec) -> set[str]:
    """Imports of the stage's own module that run when the stage runs: module-level imports,
    plus the imports inside the module-level functions and classes reachable by name from the
    stage function, its params class, and calls made by module-level code. Contract examples
    and their helpers (simulators, demo data) are not reached, so their imports do not count."""
    module = spec.func.__module__
    tree, is_package = _parse(module)
    defs = {node.name: node for node in tree.body if isinstance(node, _DEFS)}
    found = _imports([n for n in tree.body if not isinstance(n, _DEFS)], module, is_package)
    roots = {spec.func.__name__, getattr(spec.params, "__name__", "")}
    for node in tree.body:  # module-level code runs at import: what it calls runs too
        executed = (
            [*node.decorator_list, *getattr(node, "bases", ())]
            if isinstance(node, _DEFS)
            else [node]
        )
        for sub in (s for e in executed for s in ast.walk(e)):
            if isinstance(sub, ast.Call) and isinstance(sub.func, ast.Name):
                roots.add(sub.func.id)
    todo, seen = [r for r in roots if r in defs], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        found |= _imports([defs[name]], module, is_package)
        todo.extend(
            n.id
            for n in ast.walk(defs[name])
            if isinstance(n, ast.Name) and n.id in defs and n.id not in seen
        )
    return found


def required_modules(spec: StageSpec) -> dict[str, str]:
    """Every ``strapcal`` module the stage computes with, each mapped to the module that imports
    it: the transitive imports of its own module (:func:`_stage_module_imports`) and of the
    modules it declares, minus :data:`ENGINE_MODULES` (not followed further) and the stage's
    module itself."""
    own = spec.func.__module__
    todo = [(m, own) for m in sorted(_stage_module_imports(spec))]
    todo += [(m, "(declared)") for m in spec.modules if ":" not in m]  # "pkg:folder" is data
    out: dict[str, str] = {}
    while todo:
        module, importer = todo.pop(0)
        if module in out or module in ENGINE_MODULES or module == own:
            continue
        if _module_file(module) is None:  # no code: a namespace package, or a typo that
            continue  # test_declared_modules_exist reports
        out[module] = importer
        tree, is_package = _parse(module)
        todo.extend((m, module) for m in sorted(_imports([tree], module, is_package)))
    return out


def _chain(module: str, importers: dict[str, str]) -> str:
    path = [module]
    while path[-1] in importers and len(path) < 20:
        path.append(importers[path[-1]])
    return " <- ".join(path)


@pytest.mark.parametrize("name", sorted(STAGES))
def test_declared_modules_cover_imports(name: str) -> None:
    spec = STAGES[name]
    importers = required_modules(spec)
    missing = sorted(set(importers) - set(spec.modules))
    assert not missing, (
        f"stage {name!r} ({spec.func.__module__}): add {missing} to its @stage(modules=...) so "
        "that editing them invalidates its cache; imported as "
        + "; ".join(_chain(m, importers) for m in missing)
    )


@pytest.mark.parametrize("name", sorted(STAGES))
def test_declared_modules_exist(name: str) -> None:
    # A misspelt entry would silently fingerprint as "unknown-module:..." and never change.
    unknown = sorted(m for m, fp in stage_code(STAGES[name]).items() if fp.startswith("unknown-"))
    assert not unknown, f"stage {name!r} declares modules that do not exist: {unknown}"


_PROBE_SOURCE = """
from __future__ import annotations
from typing import TYPE_CHECKING
from strapcal.fit.gravity import local_gravity
if TYPE_CHECKING:
    from strapcal.audit import AUDIT

class Params:
    def check(self) -> None:
        from strapcal.fit.uncertainty import norm_sigma

def _helper():
    from strapcal.thermal import fit_thermal_model
    return _deeper()

def _deeper():
    import strapcal.fit.ellipsoid

def probe(ctx, params):
    return _helper()

def _example():
    from strapcal.sim import draw_unit
"""


def test_required_modules_follow_lazy_and_transitive_imports(tmp_path: Path) -> None:
    path = tmp_path / "probe_stage.py"
    path.write_text(textwrap.dedent(_PROBE_SOURCE), encoding="utf-8")
    name = "_strapcal_contract_probe"
    mod_spec = importlib.util.spec_from_file_location(name, path)
    assert mod_spec is not None and mod_spec.loader is not None
    module = importlib.util.module_from_spec(mod_spec)
    sys.modules[name] = module
    try:
        mod_spec.loader.exec_module(module)
        spec = StageSpec(
            name="probe.stage",
            func=module.probe,
            params=module.Params,
            inputs=(),
            optional_inputs=(),
            outputs={},
            sources=False,
            scope="unit",
            modules=("strapcal.sensors",),
            description="",
        )
        required = set(required_modules(spec))
    finally:
        del sys.modules[name]
        _parse.cache_clear()
    # module level, params class method, helper and the helper's helper
    assert {
        "strapcal.fit.gravity",
        "strapcal.fit.uncertainty",
        "strapcal.thermal",
        "strapcal.fit.ellipsoid",
    } <= required
    assert "strapcal.models" in required  # strapcal.sensors (declared) imports it
    assert "strapcal.audit" not in required  # TYPE_CHECKING only
    assert "strapcal.sim" not in required  # the example's import never runs in the pipeline
    assert not required & ENGINE_MODULES
