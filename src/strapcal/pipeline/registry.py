"""The stage registry: how domain code plugs into the engine.

A stage is a pure function ``fn(ctx, params) -> {output_name: DataFrame | bytes}`` plus a frozen
params dataclass, registered with :func:`stage`. The function must not read or write files, print,
use the network, or depend on the clock or global random state; everything it needs comes in
``ctx`` (upstream outputs and, for source stages, the raw bytes of the unit's dataset files) and
``params`` (validated at load time from ``pipeline.yaml``).

Example
-------
>>> from dataclasses import dataclass
>>> import polars as pl
>>> @dataclass(frozen=True)
... class DoubleParams:
...     factor: float = 2.0
>>> @stage("example.double", params=DoubleParams, inputs=("table",),
...        outputs={"table": Table()})
... def double(ctx: StageContext, params: DoubleParams) -> dict[str, pl.DataFrame]:
...     return {"table": ctx.inputs["table"].with_columns(pl.col("v") * params.factor)}
>>> get_stage("example.double").name
'example.double'
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import polars as pl

__all__ = [
    "Blob",
    "StageContext",
    "StageFunc",
    "StageSpec",
    "Table",
    "UnknownStageError",
    "all_stages",
    "get_stage",
    "stage",
]


@dataclass(frozen=True)
class Table:
    """A Parquet output. ``schema``: required columns and dtypes (extra columns allowed)."""

    schema: Mapping[str, pl.DataType] | None = None


@dataclass(frozen=True)
class Blob:
    """A bytes output (e.g. an HTML report) with a file suffix such as ``".html"``."""

    suffix: str


@dataclass(frozen=True)
class StageContext:
    """Everything a stage function may read.

    Attributes
    ----------
    unit
        The unit id for ``foreach: units`` instances; ``None`` for ``collect`` instances.
    inputs
        Upstream outputs by input role. For a ``collect`` instance, table inputs are the
        per-unit tables stacked (every contract table carries a ``unit`` column) and blob
        inputs are not available.
    sources
        Source stages only: the unit's raw dataset files, relative path (posix, relative to
        ``datasets/<unit>/``) to bytes; plus project protocol files under ``protocols/<name>``.
    units
        The unit ids of the project (all of them for ``collect`` instances).
    project
        The project name from pipeline.yaml.
    instance
        The instance id (``stage@unit`` or ``stage``) and ``key`` its cache key, as recorded in
        pipeline.lock: provenance that pins the code, params, inputs and library versions a
        result came from (reports print them). Computing the key does not involve them, so
        they never change it.
    """

    unit: str | None
    inputs: Mapping[str, pl.DataFrame | bytes]
    sources: Mapping[str, bytes] = field(default_factory=dict)
    units: tuple[str, ...] = ()
    project: str = ""
    instance: str = ""
    key: str = ""

    def table(self, role: str) -> pl.DataFrame:
        """The table input bound to ``role`` (raises a clear error when it is absent or a blob)."""
        value = self.inputs.get(role)
        if not isinstance(value, pl.DataFrame):
            raise KeyError(f"stage input {role!r} is not a table (have {sorted(self.inputs)})")
        return value


StageFunc = Callable[[StageContext, Any], Mapping[str, "pl.DataFrame | bytes"]]


@dataclass(frozen=True)
class StageSpec:
    """A registered stage (see :func:`stage`)."""

    name: str
    func: StageFunc
    params: type
    inputs: tuple[str, ...]
    optional_inputs: tuple[str, ...]
    outputs: Mapping[str, Table | Blob]
    sources: bool
    scope: Literal["unit", "fleet"]
    modules: tuple[str, ...]
    description: str


class UnknownStageError(KeyError):
    """``uses:`` names no registered stage."""


_REGISTRY: dict[str, StageSpec] = {}


def stage(
    name: str,
    *,
    params: type,
    outputs: Mapping[str, Table | Blob],
    inputs: tuple[str, ...] = (),
    optional_inputs: tuple[str, ...] = (),
    sources: bool = False,
    scope: Literal["unit", "fleet"] = "unit",
    modules: tuple[str, ...] = (),
) -> Callable[[StageFunc], StageFunc]:
    """Register a stage function under ``name`` (``"domain.verb"``, used by ``uses:``).

    Parameters
    ----------
    params
        A frozen dataclass; every field needs a default or must be given in pipeline.yaml.
    outputs
        Output name to :class:`Table` or :class:`Blob`.
    inputs, optional_inputs
        Input roles; ``deps`` in pipeline.yaml bind ``role: stage.output``.
    sources
        True for stages that read the unit's raw dataset files (ingest, simulation of recorded
        sessions); their raw file hashes enter the cache key.
    scope
        ``"unit"`` for ``foreach: units`` stages, ``"fleet"`` for ``collect`` stages.
    modules
        Extra module names whose source fingerprint enters the cache key (the function's own
        module is always included): list the domain modules the stage computes with.
    """

    def register(func: StageFunc) -> StageFunc:
        if name in _REGISTRY and _REGISTRY[name].func is not func:
            raise ValueError(f"stage {name!r} is registered twice")
        doc = (func.__doc__ or "").strip().splitlines()
        _REGISTRY[name] = StageSpec(
            name=name,
            func=func,
            params=params,
            inputs=tuple(inputs),
            optional_inputs=tuple(optional_inputs),
            outputs=dict(outputs),
            sources=sources,
            scope=scope,
            modules=tuple(modules),
            description=doc[0] if doc else "",
        )
        return func

    return register


def _load_builtin_stages() -> None:
    import strapcal.stages  # noqa: F401  (imports every stage module, which registers itself)


def all_stages() -> dict[str, StageSpec]:
    """Every registered stage, by name (built-in stage modules are imported on first use)."""
    _load_builtin_stages()
    return dict(sorted(_REGISTRY.items()))


def get_stage(name: str) -> StageSpec:
    """The stage registered as ``name``; the error suggests the closest names."""
    stages = all_stages()
    try:
        return stages[name]
    except KeyError:
        close = difflib.get_close_matches(name, list(stages), n=3)
        hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
        raise UnknownStageError(f"unknown stage {name!r}{hint}") from None
