"""Selections on the segments table that every consumer of detected segments shares."""

from __future__ import annotations

import polars as pl

__all__ = ["usable_segments"]


def usable_segments(seg: pl.DataFrame, kind: str) -> pl.DataFrame:
    """Accepted, unsaturated segments of ``kind`` (``"static"``, ``"rate"``, ...), in time order."""
    return seg.filter(
        (pl.col("kind") == kind)
        & pl.col("rejected").is_null()
        & ~pl.col("saturated").fill_null(False)
    ).sort("t_start")
