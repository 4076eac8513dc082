"""Segment detection (static poses, rate plateaus, rotations), protocol matching and statistics.

Pure computation: polars/numpy in, frames and dataclasses out. See
:mod:`strapcal.segment.detect` for the method and :mod:`strapcal.segment.stats` for effective
sample counts of band-limited noise.
"""

from __future__ import annotations

from strapcal.segment.detect import (
    SEGMENT_COLUMNS,
    SegmentParams,
    SegmentResult,
    detect_segments,
    robust_floor,
)
from strapcal.segment.match import align
from strapcal.segment.stats import (
    autocorrelation,
    effective_sample_size,
    effective_sample_sizes,
    integrated_autocorrelation_time,
    moving_mean_var,
)

__all__ = [
    "SEGMENT_COLUMNS",
    "SegmentParams",
    "SegmentResult",
    "align",
    "autocorrelation",
    "detect_segments",
    "effective_sample_size",
    "effective_sample_sizes",
    "integrated_autocorrelation_time",
    "moving_mean_var",
    "robust_floor",
]
