"""Shared pieces of the report builders: input validation, number formatting, templates."""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import jinja2
import polars as pl

from strapcal.schemas import COEFFICIENTS, SAMPLES, SEGMENTS, SESSIONS, ContractError

__all__ = [
    "COEFFICIENT_ROLES",
    "FAILURES",
    "FITS",
    "PROTOCOL_FITS",
    "Fit",
    "POINTS",
    "REGISTRY",
    "RESIDUALS",
    "RESIDUAL_EXTRA",
    "THERMAL_COLUMNS",
    "THERMAL_STATUS",
    "InputState",
    "cell",
    "fit_of_protocol",
    "fmt",
    "fmt_se",
    "prepare_inputs",
    "present",
    "render_template",
    "versions",
]

#: Input roles holding COEFFICIENTS tables (every method they contain is shown).
COEFFICIENT_ROLES = (
    "axis_coefficients",
    "acc_coefficients",
    "gyr_coefficients",
    "variant_coefficients",
    "convex_coefficients",
    "robust_coefficients",
    "ferraris_coefficients",
    "handheld_coefficients",
    "truth",
)


@dataclass(frozen=True)
class Fit:
    """The fit that calibrates the sessions of one kind of protocol, as a pipeline states it.

    ``uses`` is the stage, ``method`` the coefficient method it writes (for ``thermal.fit``: the
    method of its temperature model rows), ``role`` the certificate's input role its output
    binds to, and ``label`` how a person names the recording (``"no Ferraris stage ..."``).
    """

    kind: str
    label: str
    uses: str
    method: str
    role: str
    sensor: str


#: Every fit a generated pipeline can contain, by kind.
FITS: dict[str, Fit] = {
    f.kind: f
    for f in (
        Fit("ferraris", "Ferraris", "fit.ferraris", "ferraris", "ferraris_coefficients", "both"),
        Fit("handheld", "hand-held", "fit.handheld", "handheld", "handheld_coefficients", "both"),
        Fit("acc_triad", "18-position", "fit.acc_triad", "triad_lm", "acc_coefficients", "acc"),
        Fit("gyr_triad", "rate-table", "fit.gyr_triad", "triad_lm", "gyr_coefficients", "gyr"),
        Fit("axis_acc", "tilt-sweep", "fit.axis", "axis_linear", "axis_coefficients", "acc"),
        Fit("axis_gyr", "per-axis rate", "fit.axis", "axis_linear", "axis_coefficients", "gyr"),
        Fit("thermal", "thermal", "thermal.fit", "ramp", "thermal", "both"),
    )
}

#: The fit kind of each shipped protocol (a project protocol with the Ferraris labels or free
#: rotations is classified by its steps, see :func:`fit_of_protocol`).
PROTOCOL_FITS: dict[str, str] = {
    "ferraris": "ferraris",
    "handheld": "handheld",
    "eighteen_position": "acc_triad",
    "eighteen_rate": "gyr_triad",
    "paper_tilt_sweep": "axis_acc",
    "paper_rate_table": "axis_gyr",
    "thermal_plateaus": "thermal",
    "thermal_ramp": "thermal",
}


def fit_of_protocol(name: str, rotation_method: str | None = None) -> Fit | None:
    """The fit of a session recorded with protocol ``name`` (``None``: no fit calibrates it).

    ``rotation_method`` is :func:`strapcal.calibration.core.rotation_method` of the protocol
    document, where the caller has it: it classifies a project's own Ferraris or hand-held
    protocol.
    """
    kind = PROTOCOL_FITS.get(name) or rotation_method
    return FITS.get(kind) if kind else None


#: Per-axis fit points (Figs. 6-11).
POINTS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "sensor": pl.String(),
    "axis": pl.String(),
    "input": pl.Float64(),
    "raw_mean": pl.Float64(),
    "raw_se": pl.Float64(),
    "fitted": pl.Float64(),
    "residual": pl.Float64(),
}

#: Triad norm residuals per segment, before and after calibration.
RESIDUALS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "sensor": pl.String(),
    "method": pl.String(),
    "segment_id": pl.Int64(),
    "before": pl.Float64(),
    "after": pl.Float64(),
}

#: Optional columns of the residual tables (the triad stages write them): ``residual_kind`` is
#: ``norm`` or ``vector``; a table without it is read as unknown kind (null).
RESIDUAL_EXTRA: dict[str, pl.DataType] = {"residual_kind": pl.String()}

#: Status of the temperature model fit (``thermal.fit``'s ``status`` output).
THERMAL_STATUS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "status": pl.String(),  # "fitted" | "no_model"
    "reason": pl.String(),
}

#: The fleet registry (``fleet.registry``): coefficients of every unit, one row per session.
REGISTRY: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "sensor": pl.String(),
    "method": pl.String(),
    "parameter": pl.String(),
    "value": pl.Float64(),
    "se": pl.Float64(),
    "uom": pl.String(),
    "temp_c": pl.Float64(),
}

#: Failures of upstream stages, filled by the engine.
FAILURES: dict[str, pl.DataType] = {"unit": pl.String(), "stage": pl.String(), "error": pl.String()}

#: Columns of the temperature model table this report reads (strapcal.thermal's long format).
THERMAL_COLUMNS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "sensor": pl.String(),
    "method": pl.String(),
    "parameter": pl.String(),
    "direction": pl.String(),
    "order": pl.Int64(),
    "t_ref_c": pl.Float64(),
    "t_min_c": pl.Float64(),
    "t_max_c": pl.Float64(),
    "coef": pl.List(pl.Float64()),
    "coef_se": pl.List(pl.Float64()),
    "residual_rms": pl.Float64(),
    "raw_rms": pl.Float64(),
    "hysteresis": pl.Float64(),
    "uom": pl.String(),
}

#: Fleet drift audit rows.
AUDIT: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "parameter": pl.String(),
    "value": pl.Float64(),
    "z": pl.Float64(),
    "flagged": pl.Boolean(),
    "reason": pl.String(),
}

_CONTRACTS: dict[str, dict[str, pl.DataType]] = {
    "sessions": SESSIONS,
    "segments": SEGMENTS,
    "samples": SAMPLES,
    "axis_points": POINTS,
    "acc_residuals": RESIDUALS,
    "gyr_residuals": RESIDUALS,
    "residuals": RESIDUALS,
    "failures": FAILURES,
    "thermal": THERMAL_COLUMNS,
    "thermal_status": THERMAL_STATUS,
    "registry": REGISTRY,
    "audit": AUDIT,
    **{r: COEFFICIENTS for r in COEFFICIENT_ROLES},
}


@dataclass(frozen=True)
class InputState:
    """What became of one input role: ``status`` is ``ok``, ``absent``, ``empty`` or ``invalid``."""

    role: str
    status: str
    reason: str
    rows: int


def _coerce(frame: pl.DataFrame, contract: Mapping[str, pl.DataType], role: str) -> pl.DataFrame:
    """Check the contract's columns are present and cast them to its dtypes (e.g. Int64 ->
    Int32): a report renders what it can read rather than refusing a near-miss."""
    missing = [c for c in contract if c not in frame.columns]
    if missing:
        raise ContractError(f"input {role!r}: missing column {missing[0]!r}")
    try:
        return frame.with_columns(
            [pl.col(c).cast(t) for c, t in contract.items() if frame.schema[c] != t]
        )
    except (pl.exceptions.PolarsError, TypeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ContractError(f"input {role!r}: cannot read columns ({first})") from None


def prepare_inputs(
    inputs: Mapping[str, pl.DataFrame | bytes | None],
    *,
    roles: tuple[str, ...],
    unit: str | None,
) -> tuple[dict[str, pl.DataFrame | None], dict[str, InputState]]:
    """Validate each input role against its contract and keep this unit's rows.

    An input that violates its contract is not used (``None``) and its state says why, so a
    report is still rendered.
    """
    frames: dict[str, pl.DataFrame | None] = {}
    states: dict[str, InputState] = {}
    for role in roles:
        value = inputs.get(role)
        if value is None:
            frames[role] = None
            states[role] = InputState(role, "absent", "not given to the report", 0)
            continue
        if not isinstance(value, pl.DataFrame):
            frames[role] = None
            states[role] = InputState(role, "invalid", "not a table", 0)
            continue
        contract = _CONTRACTS.get(role)
        frame = value
        try:
            if contract is not None:
                frame = _coerce(frame, contract, role)
            if contract is RESIDUALS:
                if "residual_kind" not in frame.columns:
                    frame = frame.with_columns(pl.lit(None, dtype=pl.String).alias("residual_kind"))
                frame = _coerce(frame, RESIDUAL_EXTRA, role).select([*RESIDUALS, *RESIDUAL_EXTRA])
            if contract is REGISTRY:  # as coefficients: a registry value is null when unobservable
                frame = (
                    frame.select(list(REGISTRY))
                    .with_columns(pl.col("value").is_not_null().alias("observable"))
                    .select(list(COEFFICIENTS))
                )
        except ContractError as exc:
            frames[role] = None
            states[role] = InputState(role, "invalid", str(exc), value.height)
            continue
        if unit is not None and "unit" in frame.columns:
            frame = frame.filter(pl.col("unit") == unit)
        frames[role] = frame
        if frame.height == 0:
            states[role] = InputState(role, "empty", "has no rows for this unit", 0)
        else:
            states[role] = InputState(role, "ok", "", frame.height)
    return frames, states


def present(
    frames: Mapping[str, pl.DataFrame | None], roles: tuple[str, ...]
) -> list[pl.DataFrame]:
    """The non-empty frames of ``roles``, in that order."""
    out: list[pl.DataFrame] = []
    for r in roles:
        f = frames.get(r)
        if f is not None and f.height:
            out.append(f)
    return out


def fmt(v: Any, digits: int = 6) -> str:
    """A number with ``digits`` significant digits; ``-`` for missing.

    >>> fmt(0.124820001), fmt(None), fmt(-3.5e-7)
    ('0.12482', '-', '-3.5e-07')
    """
    if v is None:
        return "-"
    x = float(v)
    if math.isnan(x):
        return "nan"
    if x == 0:
        return "0"
    return f"{x:.{digits}g}"


def fmt_se(v: Any, se: Any) -> str:
    """``value ± se`` (se with two significant digits).

    >>> fmt_se(0.4767, 0.000213)
    '0.4767 ± 0.00021'
    """
    if se is None or (isinstance(se, float) and math.isnan(se)):
        return fmt(v)
    return f"{fmt(v)} ± {fmt(se, 2)}"


def cell(row: Mapping[str, Any] | None) -> dict[str, str]:
    """A table cell for one coefficient row: value ± se, ``unobservable`` or ``-``."""
    if row is None:
        return {"text": "-", "cls": "na", "title": "not estimated"}
    if row.get("observable") is False or row.get("value") is None:
        return {"text": "unobservable", "cls": "unobs", "title": "the data cannot determine it"}
    return {"text": fmt_se(row["value"], row.get("se")), "cls": "num", "title": ""}


@functools.lru_cache(maxsize=1)
def _env() -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("strapcal.report", "templates"),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        auto_reload=False,  # templates are package data: load once, never stat them again
    )
    env.filters["fmt"] = fmt
    return env


def render_template(name: str, context: Mapping[str, Any]) -> bytes:
    """Render a packaged template (autoescaped) to UTF-8 bytes."""
    return _env().get_template(name).render(**context).encode("utf-8")


def versions(extra: tuple[tuple[str, str], ...] = ()) -> list[tuple[str, str]]:
    """strapcal and numerical library versions (from the imported modules), plus ``extra``."""
    import numpy
    import scipy

    import strapcal

    found = {
        "strapcal": strapcal.__version__,
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "polars": pl.__version__,
        "jinja2": jinja2.__version__,
    }
    found.update(dict(extra))
    return sorted(found.items())
