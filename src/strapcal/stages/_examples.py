"""Contract examples of the stages that read recordings: one simulated session as stage inputs.

Only the stages' ``EXAMPLES`` import this (inside the example functions), so it is not part of
any stage's code fingerprint.
"""

from __future__ import annotations

from typing import Any

import polars as pl

__all__ = ["simulated_inputs"]


def simulated_inputs(
    protocol: Any,
    *,
    preset: str,
    sample_rate_hz: float,
    segment_params: Any = None,
) -> dict[str, pl.DataFrame]:
    """Samples, segments and sessions of one simulated session of unit ``imu-1``.

    ``protocol`` is a shipped protocol's name or a Protocol; ``segment_params`` defaults to
    :class:`strapcal.segment.SegmentParams` ().
    """
    from strapcal import protocols
    from strapcal.ingest.session import session_row
    from strapcal.schemas import SAMPLES, SESSIONS
    from strapcal.segment.detect import SegmentParams, detect_segments
    from strapcal.sensors import get_sensor_model
    from strapcal.sim import draw_unit, get_preset, simulate_session

    proto = protocols.get(protocol) if isinstance(protocol, str) else protocol
    unit = draw_unit(get_preset(preset), unit="imu-1", seed=5)
    sim = simulate_session(unit, proto, session="s1", seed=5, sample_rate_hz=sample_rate_hz)
    samples = sim.samples.with_columns(
        pl.lit("imu-1").alias("unit"), pl.lit("s1").alias("session")
    ).select(list(SAMPLES))
    samples = samples.cast(dict(SAMPLES))  # type: ignore[arg-type]
    sessions = pl.DataFrame(
        [session_row(sim.meta, protocol_yaml=protocols.dump(proto), files={})], schema=SESSIONS
    )
    seg = detect_segments(
        samples,
        protocol=proto,
        sample_rate_hz=sample_rate_hz,
        sensor_model=get_sensor_model(sim.meta.sensor_model),
        acc_raw_unit=sim.meta.raw_units["acc"],
        gyr_raw_unit=sim.meta.raw_units["gyr"],
        params=segment_params if segment_params is not None else SegmentParams(),
    ).segments
    return {"samples": samples, "segments": seg, "sessions": sessions}
