"""The engine: pipeline.yaml -> DAG of stage instances -> cache keys -> executors -> Parquet objects.

The registry names (:func:`stage`, :class:`StageContext`, :class:`Table`, :class:`Blob`, ...) are
imported eagerly, since every stage module needs them; the engine names (:func:`load_pipeline`,
:func:`run_pipeline`, ...) load on first use, so importing a stage module stays cheap.
"""

from __future__ import annotations

from typing import Any

from strapcal.pipeline.registry import (
    Blob,
    StageContext,
    StageSpec,
    Table,
    all_stages,
    get_stage,
    stage,
)

__all__ = [
    "Blob",
    "Pipeline",
    "RunReport",
    "StageContext",
    "StageSpec",
    "Table",
    "all_stages",
    "get_stage",
    "load_pipeline",
    "run_pipeline",
    "stage",
    "status_pipeline",
]

_LAZY = {
    "Pipeline": "strapcal.pipeline.config",
    "load_pipeline": "strapcal.pipeline.config",
    "RunReport": "strapcal.pipeline.runner",
    "run_pipeline": "strapcal.pipeline.runner",
    "status_pipeline": "strapcal.pipeline.runner",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'strapcal.pipeline' has no attribute {name!r}")
