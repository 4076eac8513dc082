"""The ``segment.detect`` stage: each session's samples to SEGMENTS rows.

Runs :func:`strapcal.segment.detect_segments` per session of the unit with the session's own
protocol (``sessions.protocol_yaml``), sensor model and raw units. A session without a protocol
(``protocol_yaml`` null, e.g. a flight log) is segmented against an empty schedule: its segments
are all ``unmatched``. Window, margins and minimum length left at their defaults are scaled to
each session's protocol (:meth:`strapcal.segment.SegmentParams.for_protocol`, the rule
``strapcal calibrate`` uses too); values declared in pipeline.yaml hold as given. A session
whose sensor model is not a shipped one is converted with
data-derived scales (see :mod:`strapcal.segment.detect`). Sessions with no usable segment give
rows whose ``rejected`` column says why (or no rows); the fits downstream raise
:class:`~strapcal.errors.FitError` naming what is missing.

Output ``segments``: SEGMENTS plus the extra columns of
:data:`strapcal.segment.SEGMENT_COLUMNS`, sorted by session and start.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields
from typing import Any

import numpy as np
import polars as pl

from strapcal.errors import InputError
from strapcal.pipeline.registry import StageContext, Table, stage
from strapcal.schemas import SAMPLES, SEGMENTS
from strapcal.segment import SEGMENT_COLUMNS, SegmentParams, detect_segments
from strapcal.stages._common import example_sessions, session_model, session_protocol
from strapcal.stages._modules import COMMON_MODULES

__all__ = ["EXAMPLES", "segment_detect"]


@stage(
    "segment.detect",
    params=SegmentParams,
    inputs=("samples", "sessions"),
    outputs={"segments": Table(SEGMENTS)},
    modules=(
        *COMMON_MODULES,
        "strapcal.protocols.loader",
        "strapcal.segment",
        "strapcal.segment.detect",
        "strapcal.segment.match",
    ),
)
def segment_detect(ctx: StageContext, params: SegmentParams) -> dict[str, pl.DataFrame]:
    """Detect static poses, rate plateaus and rotations per session and match them to the protocol."""
    samples = ctx.table("samples")
    sessions = ctx.table("sessions")
    if ctx.unit is not None:
        samples = samples.filter(pl.col("unit") == ctx.unit)
        sessions = sessions.filter(pl.col("unit") == ctx.unit)
    known = set(zip(sessions["unit"].to_list(), sessions["session"].to_list(), strict=True))
    present = samples.select("unit", "session").unique().sort("unit", "session")
    for unit, session in present.iter_rows():
        if (unit, session) not in known:
            raise InputError(
                f"samples of {unit}/{session} have no row in sessions; ingest the session's "
                "session.yaml with its samples"
            )
    # the settings declared in pipeline.yaml (those off their defaults) hold as given; the others
    # scale to each session's protocol, by the rule `strapcal calibrate` uses too
    declared = {
        f.name: getattr(params, f.name)
        for f in fields(SegmentParams)
        if getattr(params, f.name) != f.default
    }
    frames: list[pl.DataFrame] = []
    for row in sessions.sort("unit", "session").iter_rows(named=True):
        unit, session = row["unit"], row["session"]
        sess_samples = samples.filter(
            (pl.col("unit") == unit) & (pl.col("session") == session)
        ).sort("t")
        if sess_samples.height == 0:
            continue
        protocol = session_protocol(row)
        model = session_model(row)
        try:
            result = detect_segments(
                sess_samples,
                protocol=protocol,
                sample_rate_hz=float(row["sample_rate_hz"]),
                sensor_model=model,
                acc_raw_unit=row["acc_raw_unit"],
                gyr_raw_unit=row["gyr_raw_unit"],
                params=SegmentParams.for_protocol(protocol, **declared),
            )
        except InputError as exc:
            raise InputError(f"{unit}/{session}: {exc}") from None
        frames.append(result.segments)
    if not frames:
        return {"segments": pl.DataFrame(schema=SEGMENT_COLUMNS)}
    return {"segments": pl.concat(frames)}


def _example_inputs(*, seed: int = 7, rate: float = 100.0) -> tuple[pl.DataFrame, pl.DataFrame]:
    """Three still poses of the ``two_pose``-like schedule below with a slew between them."""
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    poses = [(0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0)]
    hold, slew = int(3 * rate), int(1 * rate)
    acc, gyr = [], []
    for k, g in enumerate(poses):
        acc.append(np.tile(g, (hold, 1)))
        gyr.append(np.zeros((hold, 3)))
        if k + 1 < len(poses):
            s = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, slew))[:, None]
            acc.append((1 - s) * np.asarray(g) + s * np.asarray(poses[k + 1]))
            gyr.append(np.tile([0.0, 90.0, 0.0], (slew, 1)) * np.sin(np.pi * s))
    a = np.vstack(acc) * 9.80665 + 0.01 * rng.standard_normal((sum(map(len, acc)), 3))
    w = np.vstack(gyr) + 0.05 * rng.standard_normal(a.shape)
    n = a.shape[0]
    samples = pl.DataFrame(
        {
            "unit": ["imu-1"] * n,
            "session": ["s1"] * n,
            "t": np.arange(n) / rate,
            **{f"acc_{c}": a[:, j] for j, c in enumerate("xyz")},
            **{f"gyr_{c}": w[:, j] for j, c in enumerate("xyz")},
            "temp_c": np.full(n, 25.0),
            "step": [None] * n,
        },
        schema=SAMPLES,
    )
    yaml_text = (
        "name: three_pose\nversion: 1\nsteps:\n"
        "- {kind: static, duration_s: 3, gravity: +z}\n"
        "- {kind: static, duration_s: 3, gravity: +x}\n"
        "- {kind: static, duration_s: 3, gravity: -z}\n"
    )
    sessions = example_sessions(
        [{"sample_rate_hz": rate, "protocol": "three_pose", "protocol_yaml": yaml_text}]
    )
    return samples, sessions


def _example() -> tuple[StageContext, Any]:
    samples, sessions = _example_inputs()
    ctx = StageContext(
        unit="imu-1",
        inputs={"samples": samples, "sessions": sessions},
        units=("imu-1",),
        project="example",
    )
    return ctx, SegmentParams()


EXAMPLES: dict[str, Callable[[], tuple[StageContext, Any]]] = {"segment.detect": _example}
