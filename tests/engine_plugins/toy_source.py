"""The toy source stage: one reading per raw file of the unit (kept in its own module, so editing
the other toy stages leaves its cache key unchanged)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import polars as pl

from strapcal.pipeline.registry import StageContext, Table, stage

__all__ = ["EXAMPLES"]

READINGS = {"unit": pl.String(), "name": pl.String(), "value": pl.Float64()}


@dataclass(frozen=True)
class SourceParams:
    """Params of ``toy.source``."""

    scale: float = 1.0


@stage("toy.source", params=SourceParams, outputs={"readings": Table(READINGS)}, sources=True)
def toy_source(ctx: StageContext, params: SourceParams) -> dict[str, pl.DataFrame]:
    """One row per source file: a number derived from the file's bytes."""
    names = sorted(ctx.sources)
    values = [
        int(hashlib.sha256(ctx.sources[n]).hexdigest()[:8], 16) / 2**32 * params.scale
        for n in names
    ]
    return {
        "readings": pl.DataFrame(
            {"unit": [ctx.unit or ""] * len(names), "name": names, "value": values},
            schema=READINGS,
        )
    }


EXAMPLES = {
    "toy.source": lambda: (
        StageContext(unit="u1", inputs={}, sources={"s1/a.bin": b"abc", "s1/b.bin": b"xyz"}),
        SourceParams(scale=3.0),
    ),
}
