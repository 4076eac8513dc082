"""The ``fit.axis`` stage: per-axis linear fits (Tables 1 and 3) of the sweep sessions.

A session is fitted for the accelerometer when its id or its protocol name is listed in
``acc_sessions`` (tilt sweeps, Eq. 9) and for the gyro when listed in ``gyr_sessions`` (rate
sweeps, Eq. 16). Listed sessions that the unit does not have are skipped, so the outputs may be
empty (with the contract's columns). The full scale for nonlinearity comes from the session's
sensor model (``acc_range_g``, ``gyr_range_dps``); a session with a model that is not shipped uses
the largest commanded input instead.

Outputs: ``coefficients`` (COEFFICIENTS plus ``se_method``, method ``axis_linear``) and
``points`` (:data:`strapcal.fit.axis.POINTS`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import polars as pl

from strapcal.calibration.site import Site
from strapcal.errors import ConfigError
from strapcal.fit.axis import COEFFICIENT_COLUMNS, POINTS, fit_axes
from strapcal.pipeline.registry import StageContext, Table, stage
from strapcal.schemas import COEFFICIENTS
from strapcal.sensors import session_sensor_model
from strapcal.stages._common import concat_or_empty, example_sessions, session_protocol
from strapcal.stages._modules import COMMON_MODULES

__all__ = ["EXAMPLES", "AxisFitParams", "fit_axis"]


@dataclass(frozen=True)
class AxisFitParams:
    """Params of ``fit.axis``.

    Attributes
    ----------
    acc_sessions
        Session ids or protocol names whose static segments give accelerometer fits.
    gyr_sessions
        Session ids or protocol names whose rate plateaus give gyro fits.
    g_local
        Local gravity, m/s^2 (default ``g0``; :class:`strapcal.calibration.Site`).
    """

    acc_sessions: tuple[str, ...] = ("paper_tilt_sweep",)
    gyr_sessions: tuple[str, ...] = ("paper_rate_table",)
    g_local: float | None = None

    def site(self) -> Site:
        """The calibration site (:class:`strapcal.calibration.Site`; ``g0`` unless given)."""
        return Site.declared(gravity=self.g_local, where="fit.axis: params.g_local")

    def __post_init__(self) -> None:
        for name in ("acc_sessions", "gyr_sessions"):
            value = getattr(self, name)
            if isinstance(value, str) or not all(isinstance(s, str) for s in value):
                raise ConfigError(
                    f"fit.axis: params.{name} must be a list of session ids, got {value!r}"
                )
            object.__setattr__(self, name, tuple(value))
        self.site()


@stage(
    "fit.axis",
    params=AxisFitParams,
    inputs=("segments", "sessions"),
    outputs={"coefficients": Table(COEFFICIENTS), "points": Table(POINTS)},
    modules=(*COMMON_MODULES, "strapcal.fit.axis"),
)
def fit_axis(ctx: StageContext, params: AxisFitParams) -> dict[str, pl.DataFrame]:
    """Per-axis straight-line fits raw = S_f * input + b of the tilt and rate sweep sessions."""
    segments = ctx.table("segments")
    sessions = ctx.table("sessions")
    if ctx.unit is not None:
        segments = segments.filter(pl.col("unit") == ctx.unit)
        sessions = sessions.filter(pl.col("unit") == ctx.unit)
    coefs: list[pl.DataFrame] = []
    points: list[pl.DataFrame] = []
    for row in sessions.sort("unit", "session").iter_rows(named=True):
        unit, session = row["unit"], row["session"]
        ids = {session, row["protocol"]}
        seg = segments.filter((pl.col("unit") == unit) & (pl.col("session") == session))
        model = session_sensor_model(row)
        for sensor, wanted in (("acc", params.acc_sessions), ("gyr", params.gyr_sessions)):
            if not ids.intersection(wanted):
                continue
            if model is not None:
                full_scale = model.acc_range_g if sensor == "acc" else model.gyr_range_dps
            else:
                cols = [f"cmd_{'g' if sensor == 'acc' else 'w'}{a}" for a in "xyz"]
                top = seg.select(pl.max_horizontal(pl.col(c).abs() for c in cols).max()).item()
                full_scale = float(top) if top else 1.0
            tol = session_protocol(row).tolerances
            res = fit_axes(
                seg,
                sensor=sensor,  # type: ignore[arg-type]
                g_local=params.site().gravity,
                raw_unit=row[f"{sensor}_raw_unit"],
                full_scale=full_scale,
                pose_tol_deg=tol.pose_deg,
                rate_fraction=tol.rate_fraction,
            )
            coefs.append(res.coefficients)
            points.append(res.points)
    return {
        "coefficients": concat_or_empty(coefs, COEFFICIENT_COLUMNS),
        "points": concat_or_empty(points, POINTS),
    }


def _example() -> tuple[StageContext, Any]:
    from strapcal.segment import SEGMENT_COLUMNS

    tilts = [-1.0, -0.5, 0.0, 0.5, 1.0]
    rows: list[dict[str, Any]] = []
    for k, g in enumerate(tilts):
        row: dict[str, Any] = {c: None for c in SEGMENT_COLUMNS}
        c = math.sqrt(max(0.0, 1.0 - g * g))
        cmd = (g, g, c)
        row.update(
            unit="imu-1",
            session="tilt",
            segment_id=k,
            kind="static",
            t_start=float(k),
            t_end=float(k) + 1.0,
            i_start=100 * k,
            i_end=100 * k + 100,
            n=100,
            n_eff_acc=60.0,
            n_eff_gyr=80.0,
            temp_c=25.0,
            step=k,
            saturated=False,
            cmd_gx=cmd[0],
            cmd_gy=cmd[1],
            cmd_gz=cmd[2],
        )
        for j, a in enumerate("xyz"):
            row[f"mean_acc_{a}"] = 0.5 + 0.125 * cmd[j] + 1e-4 * ((k * (j + 2)) % 3 - 1)
            row[f"std_acc_{a}"] = 0.002
            row[f"mean_gyr_{a}"] = 2.5
            row[f"std_gyr_{a}"] = 0.001
        rows.append(row)
    segments = pl.DataFrame(rows, schema=SEGMENT_COLUMNS)
    sessions = example_sessions(
        [
            {
                "session": "tilt",
                "sensor_model": "adxl202_adxrs150",
                "acc_raw_unit": "duty_cycle",
                "gyr_raw_unit": "V",
                "protocol": "paper_tilt_sweep",
            }
        ]
    )
    ctx = StageContext(
        unit="imu-1",
        inputs={"segments": segments, "sessions": sessions},
        units=("imu-1",),
        project="example",
    )
    return ctx, AxisFitParams()


EXAMPLES: dict[str, Callable[[], tuple[StageContext, Any]]] = {"fit.axis": _example}
