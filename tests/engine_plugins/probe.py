"""A stage that reports the thread pool of polars in the worker that runs it."""

from __future__ import annotations

from dataclasses import dataclass

import polars as pl

from strapcal.pipeline.registry import StageContext, Table, stage


@dataclass(frozen=True)
class ProbeParams:
    """No params."""


@stage("probe.threads", params=ProbeParams, outputs={"threads": Table()})
def probe_threads(ctx: StageContext, params: ProbeParams) -> dict[str, pl.DataFrame]:
    """One row: the size of polars' thread pool in this process."""
    return {"threads": pl.DataFrame({"unit": [ctx.unit], "polars": [pl.thread_pool_size()]})}
