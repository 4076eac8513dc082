"""Stage ``noise.allan``: the noise terms of a unit from its static data (Allan deviation).

For each unit (``foreach: units``) the data are:

1. its ``allan_static`` sessions (protocol named by ``params.protocol``), each the whole
   session when its segments show no motion, else that session's longest rest;
2. without one, the longest still segment over all its other sessions (the initial rest of a
   calibration session), which resolves the white noise and says which terms it cannot.

Samples are converted with the session's conversion (the sensor model's nominal one, or the
exact one of an SI unit; :func:`strapcal.stages._common.session_conversion_of`) to m/s^2 and
rad/s, and every axis is fitted by :func:`strapcal.noise.measure.measure`, the function
``strapcal noise`` calls, so both give the same terms for the same data.

Outputs
-------
``noise``
    :data:`strapcal.noise.measure.NOISE_TERMS` rows: per session used, sensor, axis (``x``,
    ``y``, ``z`` and ``triad``, the noise model's combined value) and term, the value and se
    (null where the record cannot resolve the term, with the ``note`` saying why and how long a
    record would), and ``source``: which data (``whole recording`` of an ``allan_static``
    session, or ``longest rest (...)``, with the session's protocol when it is not the noise
    protocol).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import polars as pl

from strapcal.errors import ConfigError, FitError
from strapcal.noise.measure import (
    NOISE_TERMS,
    RestChoice,
    longest_rest,
    measure,
    motions,
    rest_choice,
    si_channels,
    term_rows,
)
from strapcal.pipeline.registry import StageContext, Table, stage
from strapcal.stages._common import session_conversion_of
from strapcal.stages._modules import COMMON_MODULES

__all__ = ["EXAMPLES", "NoiseParams", "allan"]

_MODULES = (
    *COMMON_MODULES,
    "strapcal.noise.allan",
    "strapcal.noise.measure",
    "strapcal.noise.model",
    "strapcal.noise.terms",
)


@dataclass(frozen=True)
class NoiseParams:
    """Params of ``noise.allan``.

    Attributes
    ----------
    protocol
        The protocol of noise sessions (default ``allan_static``): their whole record is used.
    """

    protocol: str = "allan_static"

    def __post_init__(self) -> None:
        if not isinstance(self.protocol, str) or not self.protocol:
            raise ConfigError(
                f"noise.allan: params.protocol must be a protocol name, got {self.protocol!r}"
            )


def _session_data(ctx: StageContext, session: str) -> tuple[pl.DataFrame, pl.DataFrame]:
    samples = ctx.table("samples").filter(pl.col("session") == session).sort("t")
    segments = ctx.table("segments").filter(pl.col("session") == session)
    return samples, segments


def _rows(
    ctx: StageContext, row: dict[str, Any], rest: RestChoice, samples: pl.DataFrame
) -> pl.DataFrame:
    what = f"noise.allan: session {row['session']!r}"
    conv = {s: session_conversion_of(s, row, None) for s in ("acc", "gyr")}
    channels = si_channels(samples, conv, what=what)
    m = measure(channels, float(row["sample_rate_hz"]), rest, what=what)
    rows = term_rows(m, unit=ctx.unit or str(row["unit"]), session=str(row["session"]))
    return pl.DataFrame(rows, schema=NOISE_TERMS)


@stage(
    "noise.allan",
    params=NoiseParams,
    inputs=("samples", "segments", "sessions"),
    outputs={"noise": Table(NOISE_TERMS)},
    modules=_MODULES,
)
def allan(ctx: StageContext, params: NoiseParams) -> dict[str, pl.DataFrame]:
    """Noise terms per sensor and axis of the unit's noise sessions, else of its longest rest."""
    sessions = ctx.table("sessions")
    if ctx.unit:
        sessions = sessions.filter(pl.col("unit") == ctx.unit)
    rows = sessions.sort("session").to_dicts()
    noise = [r for r in rows if r["protocol"] == params.protocol]
    out: list[pl.DataFrame] = []
    for row in noise:
        samples, segments = _session_data(ctx, str(row["session"]))
        t = samples["t"].to_numpy()
        whole = not motions(segments, t)
        rest = rest_choice(
            t, segments, whole=whole, what=f"noise.allan: session {row['session']!r}"
        )
        if not whole:
            rest = RestChoice(
                rest.i_start,
                rest.i_end,
                rest.t_start,
                rest.t_end,
                f"{rest.source} of a {params.protocol} session that moved",
            )
        out.append(_rows(ctx, row, rest, samples))
    if not noise:
        best: tuple[int, dict[str, Any]] | None = None
        for row in rows:
            _, segments = _session_data(ctx, str(row["session"]))
            r = longest_rest(segments)
            if r.height and (best is None or int(r["n"][0]) > best[0]):
                best = (int(r["n"][0]), row)
        if best is None:
            raise FitError(
                f"noise.allan: unit {ctx.unit!r} has no {params.protocol} session and no static "
                f"segment in its sessions; record one (strapcal protocols show {params.protocol})"
            )
        row = best[1]
        samples, segments = _session_data(ctx, str(row["session"]))
        rest = rest_choice(samples["t"].to_numpy(), segments, whole=False, what="noise.allan")
        rest = RestChoice(
            rest.i_start,
            rest.i_end,
            rest.t_start,
            rest.t_end,
            f"{rest.source} of the {row['protocol']} session (no {params.protocol} session)",
        )
        out.append(_rows(ctx, row, rest, samples))
    return {"noise": pl.concat(out)}


def _example(protocol: str, seconds: float) -> tuple[StageContext, Any]:
    """A simulated unit (SI preset) with one ``protocol`` session cut to ``seconds``."""
    from dataclasses import replace

    from strapcal import protocols
    from strapcal.segment.detect import SegmentParams
    from strapcal.stages._examples import simulated_inputs

    proto = protocols.get(protocol)
    if protocol == "allan_static":
        step = replace(proto.steps[0], duration_s=seconds)
        proto = replace(proto, steps=(step,))
    inputs = simulated_inputs(
        proto,
        preset="tactical",
        sample_rate_hz=20.0,
        segment_params=SegmentParams.for_protocol(proto),
    )
    return StageContext(unit="imu-1", inputs=inputs, units=("imu-1",)), NoiseParams()


def _allan_example() -> tuple[StageContext, Any]:
    return _example("allan_static", 300.0)


EXAMPLES = {"noise.allan": _allan_example}
