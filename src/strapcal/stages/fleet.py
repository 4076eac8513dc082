"""Stages of the temperature model, the fleet registry and the drift audit."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import polars as pl

from strapcal.audit import AUDIT, REGISTRY, AuditParams, audit_fleet, build_registry
from strapcal.errors import FitError, InputError
from strapcal.pipeline.registry import StageContext, Table, stage
from strapcal.schemas import COEFFICIENTS, SESSIONS
from strapcal.stages._modules import COMMON_MODULES
from strapcal.thermal import (
    THERMAL,
    ThermalModel,
    fit_thermal_model,
    models_from_frame,
    ramp_segment_points,
)

__all__ = ["AuditStageParams", "RegistryParams", "ThermalParams"]

#: Why a unit has no temperature model (one row per unit when it has none).
THERMAL_STATUS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "status": pl.String(),  # "fitted" | "no_model"
    "reason": pl.String(),
    "n_temperatures": pl.Int32(),
    "t_min_c": pl.Float64(),
    "t_max_c": pl.Float64(),
}

_COEFF_ROLES = ("acc_coefficients", "gyr_coefficients", "axis_coefficients")


@dataclass(frozen=True)
class ThermalParams:
    """Temperature-model options.

    ``methods``: coefficient methods modelled; ``parameters``: restrict to these names (empty:
    all); ``ramp_sessions``: session ids or protocol names of continuous-ramp sessions, whose
    static poses give per-axis conversion points (method ``ramp``, see
    :func:`strapcal.thermal.ramp_segment_points`; needs the ``segments`` input);
    ``rated_range_c``: the sensor's rated operating range — calibrations outside it are
    left out of the model and named in the status reason.
    """

    t_ref_c: float = 25.0
    max_order: int = 3
    methods: tuple[str, ...] = ("triad_lm",)
    ramp_sessions: tuple[str, ...] = ("thermal_ramp",)
    parameters: tuple[str, ...] = ()
    rated_range_c: tuple[float, float] = (-40.0, 85.0)

    def __post_init__(self) -> None:
        if not 0 <= self.max_order <= 5:
            raise ValueError("max_order must be between 0 and 5")
        if not self.rated_range_c[0] < self.rated_range_c[1]:
            raise ValueError("rated_range_c must be (low, high) with low < high")


def _stack_coefficients(ctx: StageContext, roles: tuple[str, ...]) -> pl.DataFrame:
    frames: list[pl.DataFrame] = []
    for role in roles:
        frame = ctx.inputs.get(role)
        if isinstance(frame, pl.DataFrame) and frame.height:
            frames.append(frame.select(list(COEFFICIENTS)))
    return pl.concat(frames) if frames else pl.DataFrame(schema=COEFFICIENTS)


def _check_one_sensor_model(unit: str, coeffs: pl.DataFrame, sessions: pl.DataFrame) -> None:
    """Refuse a temperature model over sessions recorded with different sensor models."""
    used = (
        sessions.filter(pl.col("session").is_in(coeffs["session"].unique().to_list()))
        .select("session", "sensor_model")
        .unique()
        .sort("session")
    )
    models = sorted({str(m) for m in used["sensor_model"].to_list()})
    if len(models) > 1:
        examples = []
        for m in models:
            first = used.filter(pl.col("sensor_model") == m)["session"][0]
            examples.append(f"{m} (session {first})")
        raise InputError(
            f"thermal.fit: unit {unit!r} has sessions from {len(models)} sensor models: "
            f"{', '.join(examples)}; a temperature model needs one sensor model: give the "
            "sessions of a different sensor their own unit id"
        )


def _with_ramp_points(
    ctx: StageContext, params: ThermalParams, coeffs: pl.DataFrame
) -> pl.DataFrame:
    """Append the per-axis points of the unit's temperature-ramp sessions (method ``ramp``)."""
    from strapcal.stages._common import select_sessions

    segments = ctx.inputs.get("segments")
    if not isinstance(segments, pl.DataFrame) or not params.ramp_sessions:
        return coeffs
    parts = [coeffs]
    for row in select_sessions(ctx.table("sessions"), params.ramp_sessions, unit=ctx.unit):
        pts = ramp_segment_points(segments.filter(pl.col("session") == row["session"]))
        if pts.height:
            parts.append(
                pts.with_columns(
                    pl.lit(ctx.unit or "").alias("unit"),
                    pl.lit(row["session"]).alias("session"),
                    pl.lit(True).alias("observable"),
                )
            )
    return pl.concat(parts, how="diagonal_relaxed")


@stage(
    "thermal.fit",
    params=ThermalParams,
    inputs=("sessions",),
    optional_inputs=(*_COEFF_ROLES, "segments"),
    outputs={"thermal": Table(THERMAL), "status": Table(THERMAL_STATUS)},
    modules=(*COMMON_MODULES, "strapcal.audit", "strapcal.thermal"),
)
def thermal_fit(ctx: StageContext, params: ThermalParams) -> dict[str, pl.DataFrame]:
    """Fit each coefficient of the unit against temperature across its sessions.

    One temperature gives a ``no_model`` status row (the calibrations stay valid); sessions
    outside ``rated_range_c`` are left out and named in the status reason; sessions of two
    sensor models in one unit raise :class:`~strapcal.errors.InputError`.
    """
    unit = ctx.unit or ""
    coeffs = _stack_coefficients(ctx, _COEFF_ROLES).filter(
        pl.col("method").is_in(list(params.methods))
    )
    coeffs = _with_ramp_points(ctx, params, coeffs)
    _check_one_sensor_model(unit, coeffs, ctx.table("sessions"))
    lo, hi = params.rated_range_c
    outside = coeffs.filter((pl.col("temp_c") < lo) | (pl.col("temp_c") > hi))
    coeffs = coeffs.filter(pl.col("temp_c").is_between(lo, hi))
    # calibration temperatures of the acc and gyr sessions at one chamber set-point differ by
    # the temperature channel's noise: count them at 0.1 C resolution
    temps = coeffs["temp_c"].drop_nulls().round(1).unique().sort()
    note = ""
    if outside.height:
        bad = sorted(set(outside["session"].to_list()))
        note = f"; sessions {', '.join(bad)} are outside the rated range {lo:g}..{hi:g} C and were left out"
    try:
        model: ThermalModel = fit_thermal_model(
            coeffs,
            unit=unit,
            t_ref=params.t_ref_c,
            max_order=params.max_order,
            parameters=params.parameters or None,
        )
    except FitError as exc:
        status = pl.DataFrame(
            [
                {
                    "unit": unit,
                    "status": "no_model",
                    "reason": f"{exc}{note}",
                    "n_temperatures": temps.len(),
                    "t_min_c": temps.min() if temps.len() else None,
                    "t_max_c": temps.max() if temps.len() else None,
                }
            ],
            schema=THERMAL_STATUS,
        )
        return {"thermal": pl.DataFrame(schema=THERMAL), "status": status}
    status = pl.DataFrame(
        [
            {
                "unit": unit,
                "status": "fitted",
                "reason": note.lstrip("; "),
                "n_temperatures": temps.len(),
                "t_min_c": temps.min(),
                "t_max_c": temps.max(),
            }
        ],
        schema=THERMAL_STATUS,
    )
    return {"thermal": model.to_frame(), "status": status}


@dataclass(frozen=True)
class RegistryParams:
    """Fleet registry options (no options yet; the table takes every calibration)."""


@stage(
    "fleet.registry",
    params=RegistryParams,
    inputs=("sessions",),
    optional_inputs=_COEFF_ROLES,
    outputs={"registry": Table(REGISTRY)},
    scope="fleet",
    modules=(
        "strapcal.audit",
        "strapcal.schemas",
        "strapcal.thermal",
    ),
)
def fleet_registry(ctx: StageContext, params: RegistryParams) -> dict[str, pl.DataFrame]:
    """Stack every unit's calibrations into one registry table."""
    sources: dict[str, pl.DataFrame] = {}
    for role in _COEFF_ROLES:
        frame = ctx.inputs.get(role)
        if isinstance(frame, pl.DataFrame):
            sources[role] = frame.select(list(COEFFICIENTS))
    return {"registry": build_registry(sources, ctx.table("sessions"))}


@dataclass(frozen=True)
class AuditStageParams:
    """Drift audit thresholds (see :class:`strapcal.audit.AuditParams`).

    ``alpha``: the per-unit false-alarm probability of the drift decision (default 0.01);
    ``robust_k``: robust z threshold of the separate fleet-outlier check;
    ``thermal_max_order``: highest order of the thermal check's model of each unit's earlier
    sessions (keep it equal to the ``thermal.fit`` stage's ``max_order``).
    """

    alpha: float = 0.01
    robust_k: float = 3.5
    abs_limits: Mapping[str, float] = field(default_factory=dict)
    methods: tuple[str, ...] = ("triad_lm", "axis_linear")
    history_temp_tol_c: float = 2.0
    thermal_max_order: int = 3

    def __post_init__(self) -> None:
        self.audit_params()

    def audit_params(self) -> AuditParams:
        """The validated :class:`~strapcal.audit.AuditParams` of these stage params."""
        return AuditParams(
            alpha=self.alpha,
            robust_k=self.robust_k,
            abs_limits=dict(self.abs_limits),
            methods=tuple(self.methods),
            history_temp_tol_c=self.history_temp_tol_c,
            thermal_max_order=self.thermal_max_order,
        )


@stage(
    "fleet.audit",
    params=AuditStageParams,
    inputs=("registry",),
    optional_inputs=("thermal",),
    outputs={"audit": Table(AUDIT)},
    scope="fleet",
    modules=(
        "strapcal.audit",
        "strapcal.schemas",
        "strapcal.thermal",
    ),
)
def fleet_audit(ctx: StageContext, params: AuditStageParams) -> dict[str, pl.DataFrame]:
    """Decide per unit whether its latest calibration drifted from its history or from the
    temperature model of its earlier sessions (family-wise false-alarm probability ``alpha``);
    also the limit and fleet checks. The ``thermal`` input (models of all sessions) is not used
    for the decision (see :mod:`strapcal.audit`)."""
    thermal = ctx.inputs.get("thermal")
    models = (
        models_from_frame(thermal) if isinstance(thermal, pl.DataFrame) and thermal.height else {}
    )
    audit = audit_fleet(
        ctx.table("registry"),
        params=params.audit_params(),
        thermal=models,
    )
    return {"audit": audit}


def _example_inputs() -> tuple[pl.DataFrame, pl.DataFrame]:
    coef_rows, sess_rows = [], []
    for s, temp in enumerate((5.0, 25.0, 45.0)):
        for p, v in (("b_x", 0.1 + 0.002 * (temp - 25)), ("b_y", -0.05)):
            coef_rows.append(
                {
                    "unit": "u1",
                    "session": f"s{s}",
                    "sensor": "acc",
                    "method": "triad_lm",
                    "parameter": p,
                    "value": v,
                    "se": 1e-3,
                    "uom": "m/s^2",
                    "observable": True,
                    "temp_c": temp,
                }
            )
        sess_rows.append(
            {
                "unit": "u1",
                "session": f"s{s}",
                "date": f"2026-01-0{s + 1}",
                "sensor_model": "adxl202_adxrs150",
                "acc_raw_unit": "duty_cycle",
                "gyr_raw_unit": "V",
                "sample_rate_hz": 200.0,
                "protocol": "eighteen_position",
                "protocol_yaml": "",
                "temperature_setpoint_c": temp,
                "operator": None,
                "notes": None,
                "source_hash": "0" * 64,
            }
        )
    return pl.DataFrame(coef_rows, schema=COEFFICIENTS), pl.DataFrame(sess_rows, schema=SESSIONS)


def _example_thermal() -> tuple[StageContext, ThermalParams]:
    coef, sess = _example_inputs()
    return StageContext(
        unit="u1", inputs={"sessions": sess, "acc_coefficients": coef}
    ), ThermalParams()


def _example_registry() -> tuple[StageContext, RegistryParams]:
    coef, sess = _example_inputs()
    ctx = StageContext(
        unit=None, inputs={"sessions": sess, "acc_coefficients": coef}, units=("u1",)
    )
    return ctx, RegistryParams()


def _example_audit() -> tuple[StageContext, AuditStageParams]:
    coef, sess = _example_inputs()
    reg = build_registry({"acc_coefficients": coef}, sess)
    return StageContext(unit=None, inputs={"registry": reg}, units=("u1",)), AuditStageParams()


EXAMPLES: dict[str, Callable[[], tuple[StageContext, object]]] = {
    "thermal.fit": _example_thermal,
    "fleet.registry": _example_registry,
    "fleet.audit": _example_audit,
}
