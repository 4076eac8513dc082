"""One contract suite over every registered stage (built-in stages and the engine's toy stages).

Convention: a stage provides example inputs either as an ``example`` attribute on the registered
function, or in a module-level ``EXAMPLES`` mapping of its module; each is a callable returning
``(StageContext, params)``. A stage without an example fails :func:`test_every_stage_has_an_example`.
For each example the stage must be deterministic (byte-identical Parquet through the store's
writer), do no file or network I/O, and return exactly its declared outputs, matching their schemas.
"""

from __future__ import annotations

import builtins
import io
import os
import socket
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import polars as pl
import pytest

from strapcal.pipeline.config import load_plugin
from strapcal.pipeline.registry import Blob, StageSpec, Table, all_stages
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


@contextmanager
def no_io() -> Iterator[None]:
    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise _NoIO(f"I/O inside a stage function: {args[:1]!r}")

    saved = (builtins.open, io.open, os.open, socket.socket.connect)
    builtins.open = io.open = refuse  # type: ignore[assignment]
    os.open = refuse  # type: ignore[assignment]
    socket.socket.connect = refuse  # type: ignore[method-assign]
    try:
        yield
    finally:
        builtins.open, io.open, os.open, socket.socket.connect = saved  # type: ignore[method-assign]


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
