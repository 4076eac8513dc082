"""Stages ``fit.ferraris`` and ``fit.handheld``: gyro calibration without a rate table.

``fit.ferraris`` takes the six static poses and three rotations of a Ferraris session (matched to
the protocol's ``x_p .. z_rot`` step labels by ``segment.detect``) and runs
:func:`strapcal.fit.ferraris.fit_ferraris`; ``fit.handheld`` takes every accepted static segment
of a hand-held session and runs :func:`strapcal.fit.handheld.fit_handheld`. Both convert raw
samples with the session's nominal sensor conversion, so the Eq. (14)/(15) parameters are
perturbations of it.

Outputs
-------
``coefficients``
    COEFFICIENTS rows, methods ``ferraris`` / ``handheld`` (accelerometer and gyro).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import polars as pl

from strapcal.errors import ConfigError, FitError
from strapcal.models import G0
from strapcal.pipeline.registry import StageContext, Table, stage
from strapcal.schemas import ACC, COEFFICIENTS, GYR
from strapcal.sensors import get_sensor_model
from strapcal.stages._common import concat_or_empty, select_sessions, session_conversion

__all__ = ["EXAMPLES", "FerrarisParams", "HandheldParams", "ferraris", "handheld"]


@dataclass(frozen=True)
class FerrarisParams:
    """Params of ``fit.ferraris``.

    Attributes
    ----------
    sessions
        Session ids or protocol names (default the ``ferraris`` protocol).
    g_local
        Gravity used for the up/down differences [m/s^2].
    angle_tol
        Relative tolerance of each rotation's integrated angle against the commanded one.
    """

    sessions: tuple[str, ...] = ("ferraris",)
    g_local: float = G0
    angle_tol: float = 0.1

    def __post_init__(self) -> None:
        object.__setattr__(self, "sessions", tuple(self.sessions))
        if not 0 < self.angle_tol < 1:
            raise ConfigError(
                f"fit.ferraris: params.angle_tol must be in (0, 1), got {self.angle_tol!r}"
            )


@dataclass(frozen=True)
class HandheldParams:
    """Params of ``fit.handheld``.

    Attributes
    ----------
    sessions
        Session ids or protocol names (default the ``handheld`` protocol).
    g_local
        Local gravity [m/s^2].
    fix_nonlinearity
        Hold the accelerometer ``S_nl`` at 0 (hand-held poses rarely reach +-1 g on every axis).
    """

    sessions: tuple[str, ...] = ("handheld",)
    g_local: float = G0
    fix_nonlinearity: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "sessions", tuple(self.sessions))


def _converted(
    samples: pl.DataFrame, row: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Time, ``F_o``, ``w_o`` (nominal conversion of the session's sensor model) and the samples
    with a gyro reading on a rail."""
    model = get_sensor_model(str(row["sensor_model"]))
    ss = samples.filter(pl.col("session") == row["session"]).sort("t")
    t = ss["t"].to_numpy().astype(np.float64)
    xa = ss.select(ACC).to_numpy().astype(np.float64)
    xg = ss.select(GYR).to_numpy().astype(np.float64)
    a_off, a_scale, _ = session_conversion("acc", row, None)
    g_off, g_scale, _ = session_conversion("gyr", row, None)
    f_o = G0 * (xa - a_off) / a_scale  # Eq. (10)
    w_o = (xg - g_off) / g_scale  # Eq. (17)
    sat = np.any((xg <= model.gyr.rail_low) | (xg >= model.gyr.rail_high), axis=1)
    return t, f_o, w_o, sat


def _accepted(segments: pl.DataFrame, session: str) -> pl.DataFrame:
    return segments.filter((pl.col("session") == session) & pl.col("rejected").is_null()).sort(
        "t_start"
    )


@stage(
    "fit.ferraris",
    params=FerrarisParams,
    inputs=("samples", "segments", "sessions"),
    outputs={"coefficients": Table(COEFFICIENTS)},
    modules=(
        "strapcal.fit.ferraris",
        "strapcal.fit.ellipsoid",
        "strapcal.models",
        "strapcal.sensors",
        "strapcal.stages._common",
    ),
)
def ferraris(ctx: StageContext, params: FerrarisParams) -> dict[str, pl.DataFrame]:
    """Ferraris calibration (6 poses + 3 rotations) of each selected session."""
    from strapcal.fit.ferraris import ferraris_sections, fit_ferraris
    from strapcal.protocols import parse

    out: list[pl.DataFrame] = []
    for row in select_sessions(ctx.table("sessions"), params.sessions, unit=ctx.unit):
        proto = parse(str(row["protocol_yaml"]), source=f"sessions[{row['session']}].protocol_yaml")
        seg = _accepted(ctx.table("segments"), row["session"])
        sections, angle, missing = ferraris_sections(seg, proto)
        if missing:
            raise FitError(
                f"fit.ferraris: session {row['session']!r} has no accepted segment for step "
                f"{missing[0]!r}; check the recording or segment.detect params"
            )
        _t, f_o, w_o, _sat = _converted(ctx.table("samples"), row)
        fit = fit_ferraris(
            acc=f_o,
            gyr=w_o,
            sections=sections,
            sample_rate_hz=float(row["sample_rate_hz"]),
            g_local=params.g_local,
            expected_angle_deg=angle,
            angle_tol=params.angle_tol,
        )
        out.append(fit.to_coefficients(unit=ctx.unit or row["unit"], session=row["session"]))
    return {"coefficients": concat_or_empty(out, COEFFICIENTS)}


@stage(
    "fit.handheld",
    params=HandheldParams,
    inputs=("samples", "segments", "sessions"),
    outputs={"coefficients": Table(COEFFICIENTS)},
    modules=(
        "strapcal.fit.handheld",
        "strapcal.fit.ferraris",
        "strapcal.fit.triad",
        "strapcal.models",
        "strapcal.sensors",
        "strapcal.stages._common",
    ),
)
def handheld(ctx: StageContext, params: HandheldParams) -> dict[str, pl.DataFrame]:
    """Hand-held calibration (static poses + free rotations) of each selected session."""
    from strapcal.fit.handheld import fit_handheld

    out: list[pl.DataFrame] = []
    for row in select_sessions(ctx.table("sessions"), params.sessions, unit=ctx.unit):
        seg = _accepted(ctx.table("segments"), row["session"]).filter(pl.col("kind") == "static")
        t, f_o, w_o, sat = _converted(ctx.table("samples"), row)
        static = seg.select(["i_start", "i_end"]).to_numpy().astype(np.int64)
        fixed = {f"S_nl_{a}": 0.0 for a in "xyz"} if params.fix_nonlinearity else None
        fit = fit_handheld(
            t=t, f_o=f_o, w_o=w_o, static=static, g_local=params.g_local, saturated=sat,
            acc_fixed=fixed,
        )  # fmt: skip
        out.append(fit.to_coefficients(unit=ctx.unit or row["unit"], session=row["session"]))
    return {"coefficients": concat_or_empty(out, COEFFICIENTS)}


def _sim_inputs(protocol_name: str) -> dict[str, pl.DataFrame]:
    """Samples, segments and sessions of one simulated consumer-MEMS session (raw counts)."""
    from strapcal import protocols
    from strapcal.ingest.session import session_row
    from strapcal.schemas import SAMPLES, SESSIONS
    from strapcal.segment.detect import SegmentParams, detect_segments
    from strapcal.sim import draw_unit, get_preset, simulate_session

    proto = protocols.get(protocol_name)
    unit = draw_unit(get_preset("consumer_mems"), unit="imu-1", seed=5)
    sim = simulate_session(unit, proto, session="s1", seed=5, sample_rate_hz=100.0)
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
        sample_rate_hz=100.0,
        sensor_model=get_sensor_model(sim.meta.sensor_model),
        acc_raw_unit=sim.meta.raw_units["acc"],
        gyr_raw_unit=sim.meta.raw_units["gyr"],
        params=SegmentParams(),
    ).segments
    return {"samples": samples, "segments": seg, "sessions": sessions}


def _ferraris_example() -> tuple[StageContext, Any]:
    ctx = StageContext(unit="imu-1", inputs=_sim_inputs("ferraris"), units=("imu-1",))
    return ctx, FerrarisParams()


def _handheld_example() -> tuple[StageContext, Any]:
    ctx = StageContext(unit="imu-1", inputs=_sim_inputs("handheld"), units=("imu-1",))
    return ctx, HandheldParams()


EXAMPLES = {"fit.ferraris": _ferraris_example, "fit.handheld": _handheld_example}
