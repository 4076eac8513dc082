"""The ``sim.truth_for_fit`` stage: the simulator's truth in the basis each fit estimates.

``sim.simulate``'s ``truth`` holds the triad parameters on outputs converted with the *true*
per-axis conversion. ``fit.acc_triad`` / ``fit.gyr_triad`` convert with the ``fit.axis``
estimates (or the nominal conversion), and a gyro norm fit estimates the Eq. (8) gauge
representative, so the raw truth is not what those fits should recover. This stage re-expresses
it (:mod:`strapcal.sim.reexpress`) for exactly the conversion and gauge each fit used:

* triad rows (``sensor`` ``acc``/``gyr``, one block of 12 per fitted session): the true
  parameters at the session's temperature, re-expressed for the per-axis conversion the triad
  stage picks (:func:`strapcal.stages._common.session_conversion`: the session's own
  ``axis_linear`` rows, else those of the first axis session, else the nominal sensor
  conversion) and, for the
  gyro, put in the gauge of the fit's residual (``params.gyr_gauge``; ``auto`` reads it from the
  ``gyr_triad`` coefficients: the three Eq. (8) gauge angles reported unobservable means the norm
  residual);
* per-axis rows (``S_f_*``, ``b_raw_*`` of each ``fit.axis`` session): the weighted
  least-squares line, against the fit's own abscissa (the commanded input), through the
  noise-free readings of exactly the points the axis fit used (``axis_points``), with its own
  weights. The readings are taken at the true inputs of each step (``truth_segments``,
  ``sim.simulate``'s output: with its mount errors a commanded x-rate also spins y and z, which
  the misalignment leaks into the x reading), else at the commanded vectors (``segments``);
  without either, the rows are the true conversion.

The triad parameters are evaluated at the session's chamber set-point (``temperature_setpoint_c``)
or, without one, at the truth's reference temperature, with the truth's ``_tc1``/``_tc2`` rows;
hysteresis is not modelled (it is zero at a constant temperature).

Outputs
-------
``truth``
    COEFFICIENTS, method ``truth``: the rows above (``se`` null, ``observable`` true; in the
    norm gauge the three gauge angles are 0 by definition). The raw truth stays
    ``sim.simulate``'s ``truth`` output.
``basis``
    :data:`BASIS`, one row per (session, sensor): the conversion, gauge and temperature used.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import polars as pl

from strapcal.errors import ConfigError, InputError
from strapcal.fit.triad import GYR_GAUGE
from strapcal.models import ACC_PARAMS, ACC_UOM, G0, GYR_PARAMS, GYR_UOM
from strapcal.pipeline.registry import StageContext, Table, stage
from strapcal.schemas import AXES, COEFFICIENTS, SEGMENTS
from strapcal.sim.reexpress import (
    GyrGauge,
    axis_line,
    gyr_in_gauge,
    noise_free_raw,
    reexpress_acc,
    reexpress_gyr,
)
from strapcal.stages._common import (
    example_sessions,
    select_sessions,
    session_conversion,
    session_names,
)
from strapcal.stages._modules import COMMON_MODULES

__all__ = ["BASIS", "EXAMPLES", "TruthForFitParams", "truth_for_fit"]

#: Which basis each re-expressed block is in.
BASIS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "sensor": pl.String(),
    "kind": pl.String(),  # "triad" | "axis"
    # triad: "fit.axis (<session>)" | "nominal <model>"; axis: "line (true poses)" | "line" | "true"
    "conversion": pl.String(),
    "gauge": pl.String(),  # gyro triad: "norm" | "vector"; else null
    "temp_c": pl.Float64(),
}

_SENSOR_PARAMS = {"acc": ACC_PARAMS, "gyr": GYR_PARAMS}
_Row = tuple[str, str, str, str, float, str, float | None]
_SENSOR_UOM = {"acc": ACC_UOM, "gyr": GYR_UOM}
_STAGE = "sim.truth_for_fit"


@dataclass(frozen=True)
class TruthForFitParams:
    """Params of ``sim.truth_for_fit``.

    Attributes
    ----------
    acc_sessions, gyr_sessions
        Sessions (ids or protocol names) of the triad fits, used only when the ``acc_triad`` /
        ``gyr_triad`` input is absent (else the sessions those coefficients hold).
    gyr_gauge
        Residual of the gyro fit: ``auto`` (read from the ``gyr_triad`` coefficients), ``norm``
        (Eq. 8 gauge) or ``vector``.
    g_local
        Gravity magnitude of the simulated sweeps and of the axis fit's input, m/s^2.
    """

    acc_sessions: tuple[str, ...] = ("eighteen_position",)
    gyr_sessions: tuple[str, ...] = ("eighteen_rate",)
    gyr_gauge: Literal["auto", "norm", "vector"] = "auto"
    g_local: float = G0

    def __post_init__(self) -> None:
        object.__setattr__(
            self,
            "acc_sessions",
            session_names(self.acc_sessions, stage=_STAGE, param="acc_sessions"),
        )
        object.__setattr__(
            self,
            "gyr_sessions",
            session_names(self.gyr_sessions, stage=_STAGE, param="gyr_sessions"),
        )
        if self.gyr_gauge not in ("auto", "norm", "vector"):
            raise ConfigError(
                "sim.truth_for_fit: params.gyr_gauge must be auto, norm or vector, "
                f"got {self.gyr_gauge!r}"
            )
        g = self.g_local
        if isinstance(g, bool) or not isinstance(g, int | float) or not math.isfinite(g) or g <= 0:
            raise ConfigError(
                f"sim.truth_for_fit: params.g_local must be a positive number, got {g!r}"
            )
        object.__setattr__(self, "g_local", float(g))


# --------------------------------------------------------------------------- the raw truth


@dataclass(frozen=True)
class _Truth:
    values: dict[str, dict[str, float]]  # sensor -> parameter -> value
    t_ref_c: float | None

    def vec(self, sensor: str, names: tuple[str, ...] | list[str]) -> np.ndarray:
        vals = self.values.get(sensor, {})
        missing = [n for n in names if n not in vals]
        if missing:
            raise InputError(
                f"sim.truth_for_fit: input 'truth' has no {sensor} row for "
                f"{', '.join(missing)}; connect sim.simulate's truth output"
            )
        return np.array([vals[n] for n in names], dtype=np.float64)

    def conversion(self, sensor: str) -> tuple[np.ndarray, np.ndarray]:
        return (
            self.vec(sensor, [f"S_f_{a}" for a in AXES]),
            self.vec(sensor, [f"b_raw_{a}" for a in AXES]),
        )

    def params_at(self, sensor: str, temp_c: float | None) -> np.ndarray:
        names = _SENSOR_PARAMS[sensor]
        p = self.vec(sensor, names)
        if temp_c is None or self.t_ref_c is None:
            return p
        dt = temp_c - self.t_ref_c
        vals = self.values.get(sensor, {})
        tc1 = np.array([vals.get(f"{n}_tc1", 0.0) for n in names])
        tc2 = np.array([vals.get(f"{n}_tc2", 0.0) for n in names])
        return p + tc1 * dt + tc2 * dt * dt


def _truth_for(truth: pl.DataFrame, session: str) -> _Truth:
    rows = truth.filter(pl.col("method") == "truth")
    if rows.height == 0:
        raise InputError(
            "sim.truth_for_fit: input 'truth' has no method 'truth' rows; connect "
            "sim.simulate's truth output"
        )
    same = rows.filter(pl.col("session") == session)
    rows = same if same.height else rows.filter(pl.col("session") == rows["session"].sort()[0])
    values: dict[str, dict[str, float]] = {}
    for r in rows.iter_rows(named=True):
        if r["value"] is not None:
            values.setdefault(r["sensor"], {})[r["parameter"]] = float(r["value"])
    temps = rows["temp_c"].drop_nulls()
    return _Truth(values=values, t_ref_c=float(temps[0]) if temps.len() else None)


# --------------------------------------------------------------------------- fit bases


def gauge_used(gyr: pl.DataFrame | None, session: str, default: str) -> GyrGauge:
    """The gyro fit's gauge: ``norm`` when its coefficients for ``session`` report all three
    Eq. (8) gauge angles unobservable, ``vector`` when they report any of them; ``default``
    (``norm``/``vector``) is returned as is."""
    if default in ("norm", "vector"):
        return default  # type: ignore[return-value]
    if gyr is None:
        raise ConfigError(
            "sim.truth_for_fit: params.gyr_gauge is auto but there is no gyr_triad input; "
            "connect fit.gyr_triad's coefficients or set gyr_gauge to norm or vector"
        )
    rows = gyr.filter(
        (pl.col("session") == session)
        & (pl.col("sensor") == "gyr")
        & pl.col("parameter").is_in(list(GYR_GAUGE))
    )
    if rows.height == 0:
        raise InputError(
            f"sim.truth_for_fit: gyr_triad has no {'/'.join(GYR_GAUGE)} rows for session "
            f"{session!r}; set params.gyr_gauge to norm or vector"
        )
    seen = rows.filter(pl.col("observable") & pl.col("value").is_not_null())
    return "vector" if seen.height else "norm"


def _fit_sessions(
    sessions: pl.DataFrame, fit: pl.DataFrame | None, sensor: str, names: tuple[str, ...]
) -> list[dict[str, Any]]:
    if fit is None:
        return select_sessions(sessions, names)
    ids = fit.filter(pl.col("sensor") == sensor)["session"].unique().to_list()
    return sessions.filter(pl.col("session").is_in(ids)).sort("session").to_dicts()


def _session_temp(row: dict[str, Any], truth: _Truth) -> float | None:
    sp = row.get("temperature_setpoint_c")
    return float(sp) if sp is not None else truth.t_ref_c


# --------------------------------------------------------------------------- rows


def _frame(rows: list[_Row]) -> pl.DataFrame:
    n = len(rows)
    return pl.DataFrame(
        {
            "unit": [r[0] for r in rows],
            "session": [r[1] for r in rows],
            "sensor": [r[2] for r in rows],
            "method": ["truth"] * n,
            "parameter": [r[3] for r in rows],
            "value": [r[4] for r in rows],
            "se": [None] * n,
            "uom": [r[5] for r in rows],
            "observable": [True] * n,
            "temp_c": [r[6] for r in rows],
        },
        schema=COEFFICIENTS,
    )


def _line_truth(
    *,
    sensor: Literal["acc", "gyr"],
    p: np.ndarray,
    sf_true: np.ndarray,
    b_true: np.ndarray,
    points: pl.DataFrame,
    segments: pl.DataFrame | None,
    steps: pl.DataFrame | None,
    g_local: float,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-axis lines through the noise-free readings at the axis fit's own points, or ``None``
    when the points do not all match an input vector.

    The readings are taken at the true platform-frame inputs of each step (``steps``, the
    simulator's truth segments: mount errors included) or else at the commanded ones
    (``segments``); the line's abscissa is the fit's own ``input``.
    """
    if steps is not None and steps.height:
        true = ["grav_x", "grav_y", "grav_z"] if sensor == "acc" else ["rate_x", "rate_y", "rate_z"]
        cmd = ["in_x", "in_y", "in_z"]
        table = steps.select("step", *[pl.col(c).alias(n) for c, n in zip(true, cmd, strict=True)])
        joined = points.join(table, on="step", how="inner")
        scale = 1.0
    elif segments is not None:
        cmd = ["cmd_gx", "cmd_gy", "cmd_gz"] if sensor == "acc" else ["cmd_wx", "cmd_wy", "cmd_wz"]
        joined = points.join(segments.select("segment_id", *cmd), on="segment_id", how="inner")
        scale = g_local if sensor == "acc" else 1.0
    else:
        return None
    if joined.height == 0 or joined.height != points.height:
        return None
    s_f, b = np.empty(3), np.empty(3)
    for k, a in enumerate(AXES):
        one = joined.filter(pl.col("axis") == a)
        if one["input"].unique().len() < 2:
            return None
        vec = one.select(cmd).fill_null(0.0).to_numpy().astype(np.float64)
        inputs = vec * scale
        y = noise_free_raw(sensor, p, sf=sf_true, braw=b_true, inputs=inputs)[:, k]
        se = one["raw_se"].fill_null(float("nan")).to_numpy().astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            w = 1.0 / se**2
        s_f[k], b[k] = axis_line(one["input"].to_numpy(), y, weights=w)  # Eq. (9) / (16)
    return s_f, b


def _axis_rows(
    *,
    unit: str,
    row: dict[str, Any],
    sensor: Literal["acc", "gyr"],
    truth: _Truth,
    points: pl.DataFrame | None,
    segments: pl.DataFrame | None,
    steps: pl.DataFrame | None,
    g_local: float,
) -> tuple[list[_Row], str]:
    session = row["session"]
    raw = row.get(f"{sensor}_raw_unit") or "raw"
    per = "g" if sensor == "acc" else "(deg/s)"
    temp = _session_temp(row, truth)
    sf_true, b_true = truth.conversion(sensor)
    s_f, b = sf_true.copy(), b_true.copy()
    source = "true"
    line = (
        _line_truth(
            sensor=sensor,
            p=truth.params_at(sensor, temp),
            sf_true=sf_true,
            b_true=b_true,
            points=points.filter((pl.col("session") == session) & (pl.col("sensor") == sensor)),
            segments=None if segments is None else segments.filter(pl.col("session") == session),
            steps=None if steps is None else steps.filter(pl.col("session") == session),
            g_local=g_local,
        )
        if points is not None
        else None
    )
    if line is not None:
        s_f, b = line
        source = "line (true poses)" if steps is not None and steps.height else "line"
    out: list[_Row] = [
        (unit, session, sensor, f"S_f_{a}", float(s_f[i]), f"{raw}/{per}", temp)
        for i, a in enumerate(AXES)
    ]
    out += [
        (unit, session, sensor, f"b_raw_{a}", float(b[i]), raw, temp) for i, a in enumerate(AXES)
    ]
    return out, source


def _triad_rows(
    *,
    unit: str,
    row: dict[str, Any],
    sensor: Literal["acc", "gyr"],
    truth: _Truth,
    axis: pl.DataFrame | None,
    gauge: GyrGauge | None,
) -> tuple[list[_Row], str]:
    temp = _session_temp(row, truth)
    sf_true, b_true = truth.conversion(sensor)
    offset, scale, source = session_conversion(sensor, row, axis)
    p = truth.params_at(sensor, temp)
    if sensor == "acc":
        q = reexpress_acc(p, sf_true=sf_true, braw_true=b_true, sf=scale, braw=offset)
    else:
        q = reexpress_gyr(p, sf_true=sf_true, braw_true=b_true, sf=scale, braw=offset)
        q = gyr_in_gauge(q, gauge=gauge or "vector")  # Eq. (8)
    names, uom = _SENSOR_PARAMS[sensor], _SENSOR_UOM[sensor]
    out: list[_Row] = [
        (unit, row["session"], sensor, n, float(v), uom[n], temp)
        for n, v in zip(names, q, strict=True)
    ]
    return out, source


@stage(
    "sim.truth_for_fit",
    params=TruthForFitParams,
    inputs=("truth", "sessions"),
    optional_inputs=(
        "axis",
        "axis_points",
        "segments",
        "truth_segments",
        "acc_triad",
        "gyr_triad",
    ),
    outputs={"truth": Table(COEFFICIENTS), "basis": Table(BASIS)},
    modules=(*COMMON_MODULES, "strapcal.sim.reexpress"),
)
def truth_for_fit(ctx: StageContext, params: TruthForFitParams) -> dict[str, pl.DataFrame]:
    """The truth re-expressed for the conversion and gauge of each fit (module docstring)."""

    def opt(role: str) -> pl.DataFrame | None:
        value = ctx.inputs.get(role)
        if not isinstance(value, pl.DataFrame):
            return None
        if ctx.unit is not None and "unit" in value.columns:
            value = value.filter(pl.col("unit") == ctx.unit)
        return value

    truth_t = opt("truth")
    sessions = opt("sessions")
    if truth_t is None or sessions is None:
        raise InputError("sim.truth_for_fit: inputs 'truth' and 'sessions' must be tables")
    unit = ctx.unit or ""
    axis, points, segments = opt("axis"), opt("axis_points"), opt("segments")
    steps = opt("truth_segments")
    acc_fit, gyr_fit = opt("acc_triad"), opt("gyr_triad")
    rows: list[_Row] = []
    basis: list[dict[str, Any]] = []
    by_id = {r["session"]: r for r in sessions.to_dicts()}
    if axis is not None:
        axis_keys = (
            axis.filter(pl.col("method") == "axis_linear")
            .select("session", "sensor")
            .unique()
            .sort("session", "sensor")
        )
        for session, sensor in axis_keys.iter_rows():
            if session not in by_id or sensor not in ("acc", "gyr"):
                continue
            truth = _truth_for(truth_t, session)
            out, source = _axis_rows(
                unit=unit,
                row=by_id[session],
                sensor=sensor,
                truth=truth,
                points=points,
                segments=segments,
                steps=steps,
                g_local=params.g_local,
            )
            rows += out
            basis.append(_basis(unit, session, sensor, "axis", source, None, out[0][6]))
    for sensor, fit, names in (
        ("acc", acc_fit, params.acc_sessions),
        ("gyr", gyr_fit, params.gyr_sessions),
    ):
        for row in _fit_sessions(sessions, fit, sensor, names):
            session = row["session"]
            truth = _truth_for(truth_t, session)
            gauge = gauge_used(gyr_fit, session, params.gyr_gauge) if sensor == "gyr" else None
            out, source = _triad_rows(
                unit=unit,
                row=row,
                sensor=sensor,  # type: ignore[arg-type]
                truth=truth,
                axis=axis,
                gauge=gauge,
            )
            rows += out
            basis.append(_basis(unit, session, sensor, "triad", source, gauge, out[0][6]))
    frame = _frame(rows) if rows else pl.DataFrame(schema=COEFFICIENTS)
    return {
        "truth": frame.sort("session", "sensor", maintain_order=True),
        "basis": pl.DataFrame(basis, schema=BASIS) if basis else pl.DataFrame(schema=BASIS),
    }


def _basis(
    unit: str,
    session: str,
    sensor: str,
    kind: str,
    conversion: str,
    gauge: str | None,
    temp_c: float | None,
) -> dict[str, Any]:
    return {
        "unit": unit,
        "session": session,
        "sensor": sensor,
        "kind": kind,
        "conversion": conversion,
        "gauge": gauge,
        "temp_c": temp_c,
    }


# --------------------------------------------------------------------------- example


def _example() -> tuple[StageContext, Any]:
    from strapcal.sim import draw_unit, get_preset, truth_coefficients

    unit = draw_unit(get_preset("paper"), unit="sim-0001", seed=7)
    sessions = example_sessions(
        [
            {
                "unit": "sim-0001",
                "session": name,
                "date": "2000-01-01",
                "sensor_model": unit.sensor_model,
                "acc_raw_unit": unit.acc_raw_unit,
                "gyr_raw_unit": unit.gyr_raw_unit,
                "protocol": name,
            }
            for name in ("eighteen_position", "eighteen_rate")
        ]
    )
    truth = pl.concat(
        [truth_coefficients(unit, unit="sim-0001", session=s) for s in sessions["session"]]
    )
    ctx = StageContext(
        unit="sim-0001",
        inputs={"truth": truth, "sessions": sessions, "segments": pl.DataFrame(schema=SEGMENTS)},
        units=("sim-0001",),
    )
    return ctx, TruthForFitParams(gyr_gauge="norm")


EXAMPLES: dict[str, Callable[[], tuple[StageContext, Any]]] = {"sim.truth_for_fit": _example}
