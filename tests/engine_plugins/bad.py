"""A stage that breaks its own output schema (the engine must refuse to store it)."""

from __future__ import annotations

from dataclasses import dataclass

import polars as pl

from strapcal.pipeline.registry import StageContext, Table, stage

READINGS = {"unit": pl.String(), "name": pl.String(), "value": pl.Float64()}


@dataclass(frozen=True)
class BadParams:
    """No params."""


@stage(
    "toy.badschema", params=BadParams, inputs=("readings",), outputs={"readings": Table(READINGS)}
)
def toy_badschema(ctx: StageContext, params: BadParams) -> dict[str, pl.DataFrame]:
    """Drops a required column (the engine must refuse to store it)."""
    return {"readings": ctx.table("readings").drop("value")}
