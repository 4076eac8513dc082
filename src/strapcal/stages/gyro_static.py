"""Stages ``fit.ferraris`` and ``fit.handheld``: gyro calibration without a rate table.

``fit.ferraris`` takes the six static poses and three rotations of a Ferraris session (matched to
the protocol's ``x_p .. z_rot`` step labels by ``segment.detect``) and runs
:func:`strapcal.fit.ferraris.fit_ferraris`; ``fit.handheld`` takes every accepted static segment
of a hand-held session and runs :func:`strapcal.fit.handheld.fit_handheld`, both through
:mod:`strapcal.calibration.core` (the functions ``strapcal calibrate`` calls too). Raw samples are
converted with the session's conversion, so the Eq. (14)/(15) parameters are perturbations of it.

Outputs
-------
``coefficients``
    COEFFICIENTS rows, methods ``ferraris`` / ``handheld`` (accelerometer and gyro).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import polars as pl

from strapcal.calibration import core
from strapcal.calibration.conversion import Conversion
from strapcal.calibration.result import CONVERSIONS, SensorResult
from strapcal.calibration.site import Site
from strapcal.errors import ConfigError
from strapcal.pipeline.registry import StageContext, Table, stage
from strapcal.schemas import COEFFICIENTS
from strapcal.sensors import declared_rails
from strapcal.stages._common import (
    concat_or_empty,
    select_sessions,
    session_conversion_of,
    session_model,
    session_protocol,
)
from strapcal.stages._modules import COMMON_MODULES

#: The modules both stages compute with (their source enters the cache keys).
_MODULES = (*COMMON_MODULES, "strapcal.protocols", "strapcal.protocols.loader")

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
    g_local: float | None = None
    angle_tol: float = 0.1

    def site(self) -> Site:
        """The calibration site (standard gravity unless ``g_local`` is given)."""
        return Site.declared(gravity=self.g_local, where="fit.ferraris: params")

    def __post_init__(self) -> None:
        object.__setattr__(self, "sessions", tuple(self.sessions))
        self.site()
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
    nonlinearity
        The accelerometer's ``S_nl``: ``auto`` (estimated on every axis the poses drive beyond
        0.7 g both ways, held at 0 on the others), ``fit`` or ``fix`` (held at 0).
    require_gyro
        A session whose rotations cannot determine the gyro fails the stage (default); with
        ``false`` its accelerometer rows are written and the gyro rows are null.
    """

    sessions: tuple[str, ...] = ("handheld",)
    g_local: float | None = None
    nonlinearity: Literal["auto", "fit", "fix"] = "auto"
    require_gyro: bool = True

    def site(self) -> Site:
        """The calibration site (standard gravity unless ``g_local`` is given)."""
        return Site.declared(gravity=self.g_local, where="fit.handheld: params")

    def __post_init__(self) -> None:
        object.__setattr__(self, "sessions", tuple(self.sessions))
        self.site()
        if not isinstance(self.require_gyro, bool):
            raise ConfigError(
                f"fit.handheld: params.require_gyro must be true or false, got "
                f"{self.require_gyro!r}"
            )
        if self.nonlinearity not in ("auto", "fit", "fix"):
            raise ConfigError(
                f"fit.handheld: params.nonlinearity must be auto, fit or fix, got "
                f"{self.nonlinearity!r}"
            )


def _session(
    ctx: StageContext, row: dict[str, Any], *, from_data: bool
) -> tuple[pl.DataFrame, pl.DataFrame, Conversion | None, Conversion | None]:
    """The session's samples in time order (segment indices refer to them), its segments and
    its conversions (``None`` with ``from_data`` where the session declares none)."""
    samples = ctx.table("samples").filter(pl.col("session") == row["session"]).sort("t")
    segments = ctx.table("segments").filter(pl.col("session") == row["session"])
    acc = session_conversion_of("acc", row, None, from_data=from_data)
    gyr = session_conversion_of("gyr", row, None, from_data=from_data)
    return samples, segments, acc, gyr


def _rows(unit: str, session: str, *results: SensorResult) -> tuple[pl.DataFrame, pl.DataFrame]:
    """COEFFICIENTS and CONVERSIONS rows of a session's results."""
    return (
        pl.concat([r.to_coefficients(unit=unit, session=session) for r in results]),
        pl.concat([r.conversion_rows(unit=unit, session=session) for r in results]),
    )


def _finish(rows: list[tuple[pl.DataFrame, pl.DataFrame]]) -> dict[str, pl.DataFrame]:
    return {
        "coefficients": concat_or_empty([c for c, _ in rows], COEFFICIENTS),
        "conversions": concat_or_empty([v for _, v in rows], CONVERSIONS),
    }


@stage(
    "fit.ferraris",
    params=FerrarisParams,
    inputs=("samples", "segments", "sessions"),
    outputs={"coefficients": Table(COEFFICIENTS), "conversions": Table(CONVERSIONS)},
    modules=_MODULES,
)
def ferraris(ctx: StageContext, params: FerrarisParams) -> dict[str, pl.DataFrame]:
    """Ferraris calibration (6 poses + 3 rotations) of each selected session."""
    out: list[tuple[pl.DataFrame, pl.DataFrame]] = []
    for row in select_sessions(ctx.table("sessions"), params.sessions, unit=ctx.unit):
        proto = session_protocol(row)
        samples, segments, acc_c, gyr_c = _session(ctx, row, from_data=False)
        assert acc_c is not None and gyr_c is not None
        acc, gyr = core.ferraris(
            samples,
            segments,
            proto,
            acc_conversion=acc_c,
            gyr_conversion=gyr_c,
            site=params.site(),
            sample_rate_hz=float(row["sample_rate_hz"]),
            angle_tol=params.angle_tol,
            what=f"fit.ferraris: session {row['session']!r}",
        )
        out.append(_rows(ctx.unit or row["unit"], row["session"], acc, gyr))
    return _finish(out)


@stage(
    "fit.handheld",
    params=HandheldParams,
    inputs=("samples", "segments", "sessions"),
    outputs={"coefficients": Table(COEFFICIENTS), "conversions": Table(CONVERSIONS)},
    modules=_MODULES,
)
def handheld(ctx: StageContext, params: HandheldParams) -> dict[str, pl.DataFrame]:
    """Hand-held calibration (static poses + free rotations) of each selected session."""
    out: list[tuple[pl.DataFrame, pl.DataFrame]] = []
    for row in select_sessions(ctx.table("sessions"), params.sessions, unit=ctx.unit):
        samples, segments, acc_c, gyr_c = _session(ctx, row, from_data=True)
        model = session_model(row)
        rails = declared_rails(model).get("gyr")
        acc, gyr = core.handheld(
            samples,
            segments,
            acc_conversion=acc_c,
            gyr_conversion=gyr_c,
            site=params.site(),
            gyr_rails=rails,
            nonlinearity=params.nonlinearity,
            require_gyro=params.require_gyro,
            raw_units=(str(row["acc_raw_unit"]), str(row["gyr_raw_unit"])),
            what=f"fit.handheld: session {row['session']!r}",
        )
        out.append(_rows(ctx.unit or row["unit"], row["session"], acc, gyr))
    return _finish(out)


def _sim_inputs(protocol_name: str) -> dict[str, pl.DataFrame]:
    """One simulated consumer-MEMS session (raw counts) as stage inputs."""
    from strapcal.stages._examples import simulated_inputs

    return simulated_inputs(protocol_name, preset="consumer_mems", sample_rate_hz=100.0)


def _ferraris_example() -> tuple[StageContext, Any]:
    ctx = StageContext(unit="imu-1", inputs=_sim_inputs("ferraris"), units=("imu-1",))
    return ctx, FerrarisParams()


def _handheld_example() -> tuple[StageContext, Any]:
    ctx = StageContext(unit="imu-1", inputs=_sim_inputs("handheld"), units=("imu-1",))
    return ctx, HandheldParams()


EXAMPLES = {"fit.ferraris": _ferraris_example, "fit.handheld": _handheld_example}
