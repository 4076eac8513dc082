"""The engine: pipeline.yaml -> DAG of stage instances -> cache keys -> executors -> Parquet objects."""

from __future__ import annotations

from strapcal.pipeline.registry import (
    Blob,
    StageContext,
    StageSpec,
    Table,
    all_stages,
    get_stage,
    stage,
)

__all__ = ["Blob", "StageContext", "StageSpec", "Table", "all_stages", "get_stage", "stage"]
