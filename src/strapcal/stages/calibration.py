"""Stage ``calibration.file``: the unit's calibration file, of the method its certificate certifies.

One JSON document per unit in the strapcal calibration format (:mod:`strapcal.calfile`), made
by :func:`strapcal.calfile.calibration_from_results` -- the function ``strapcal calibrate -o``
uses -- from the fit stages' COEFFICIENTS rows of the certified method (``params.method``, the
same value as ``report.unit``'s ``params.method``; default the report's). Publish it with
``outs: {calibration: reports/{unit}.cal.json}``; ``strapcal apply``, ``strapcal export UNIT`` and
``strapcal export FILE`` read it.

Per sensor the file takes the session with that method's coefficients (the most recent by date,
then session id, when there are several), the conversion the fit perturbed (the one the fit
stage published in its ``conversions`` output, bound as ``acc_conversions``/``gyr_conversions``;
without them the session's declared per-axis fit, sensor model or SI unit), the site's gravity, the
session date and source hashes, and, where ``thermal`` has a model of the method, that
temperature model.

A unit without accelerometer coefficients of the certified method fails the stage with one
line naming the unit, the method and the methods it has.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import polars as pl

from strapcal.calfile import calibration_from_results, dumps_calibration, temperature_model_of
from strapcal.calibration.conversion import Conversion
from strapcal.calibration.core import ROTATION_METHODS
from strapcal.calibration.result import (
    CONVERSIONS,
    SensorResult,
    conversion_from_row,
    result_from_coefficients,
)
from strapcal.calibration.site import Site
from strapcal.errors import ConfigError, FitError
from strapcal.pipeline.registry import Blob, StageContext, stage
from strapcal.report.params import ReportParams
from strapcal.schemas import COEFFICIENTS
from strapcal.stages._common import optional_table, session_conversion_of
from strapcal.stages._modules import COMMON_MODULES

__all__ = ["EXAMPLES", "CalibrationFileParams", "calibration_file", "result_from_coefficients"]

#: The fit outputs the stage reads (the report's roles of the same tables); ``axis_coefficients``
#: gives the per-axis conversions the triad fits perturb.
FIT_ROLES = (
    "acc_coefficients",
    "gyr_coefficients",
    "ferraris_coefficients",
    "handheld_coefficients",
    "convex_coefficients",
    "variant_coefficients",
    "robust_coefficients",
)

#: The fit stages' ``conversions`` outputs: the conversion each fit's parameters perturb (the
#: one source of it where the fit made it from the data).
CONVERSION_ROLES = ("acc_conversions", "gyr_conversions")

_MODULES = (*COMMON_MODULES, "strapcal.calfile", "strapcal.report.params", "strapcal.thermal")


@dataclass(frozen=True)
class CalibrationFileParams:
    """Params of ``calibration.file``.

    Attributes
    ----------
    method
        The certified method whose coefficients the file holds; give the same value as the
        ``report`` stage's ``params.method`` (default: the report's default).
    g_local
        The site's gravity [m/s^2] the fits used (set from ``params.site``; default g0).
    """

    method: str = ReportParams.method
    g_local: float | None = None

    def site(self) -> Site:
        """The calibration site (standard gravity unless ``g_local`` is given)."""
        return Site.declared(gravity=self.g_local, where="calibration.file: params")

    def __post_init__(self) -> None:
        if not isinstance(self.method, str) or not self.method:
            raise ConfigError(f"calibration.file: params.method {self.method!r} is not a method")
        self.site()


def _coefficients(ctx: StageContext, unit: str) -> pl.DataFrame:
    parts = [t for r in FIT_ROLES if (t := optional_table(ctx, r)) is not None and t.height]
    if not parts:
        return pl.DataFrame(schema=COEFFICIENTS)
    stacked = pl.concat([p.select(list(COEFFICIENTS)) for p in parts], how="vertical")
    return stacked.filter(pl.col("unit") == unit).unique(
        subset=["session", "sensor", "method", "parameter"], keep="first", maintain_order=True
    )


def _published(ctx: StageContext) -> pl.DataFrame | None:
    parts = [t for r in CONVERSION_ROLES if (t := optional_table(ctx, r)) is not None and t.height]
    return pl.concat([p.select(list(CONVERSIONS)) for p in parts]) if parts else None


def _conversion(
    published: pl.DataFrame | None,
    unit: str,
    session: str,
    sensor: str,
    method: str,
    row: dict[str, Any],
    axis: pl.DataFrame | None,
) -> Conversion:
    """The conversion the fit of (session, sensor, method) perturbed: the one it published, else
    (pipelines that bind no ``*_conversions``) the session's declared one."""
    if published is not None:
        hit = published.filter(
            (pl.col("unit") == unit)
            & (pl.col("session") == session)
            & (pl.col("sensor") == sensor)
            & (pl.col("method") == method)
        )
        if hit.height:
            return conversion_from_row(hit.row(0, named=True))
    try:
        conv = session_conversion_of(sensor, row, axis)  # type: ignore[arg-type]
    except FitError as exc:
        raise FitError(
            f"calibration.file: unit {unit!r}: {exc}; the {method} fit derived its conversion "
            f"from the data: bind its conversions output ({sensor}_conversions)"
        ) from None
    assert conv is not None
    return conv


def _latest(sessions: list[str], rows: Mapping[str, dict[str, Any]]) -> str:
    return max(sessions, key=lambda s: (str(rows[s].get("date") or ""), s))


@stage(
    "calibration.file",
    params=CalibrationFileParams,
    inputs=("sessions",),
    optional_inputs=(*FIT_ROLES, *CONVERSION_ROLES, "axis_coefficients", "thermal"),
    outputs={"calibration": Blob(".json")},
    scope="unit",
    modules=_MODULES,
)
def calibration_file(
    ctx: StageContext, params: CalibrationFileParams
) -> Mapping[str, pl.DataFrame | bytes]:
    """Write the unit's calibration file of the certified method (strapcal JSON)."""
    unit = ctx.unit
    if unit is None:
        raise ConfigError("calibration.file runs per unit: declare it with 'foreach: units'")
    method = params.method
    coefs = _coefficients(ctx, unit)
    session_rows = {
        r["session"]: r for r in ctx.table("sessions").filter(pl.col("unit") == unit).to_dicts()
    }
    # The rotation fits convert with the session's declared conversion alone; the triad fits
    # with the per-axis fits where they exist (fit.ferraris/fit.handheld vs fit.*_triad).
    axis = None if method in ROTATION_METHODS else optional_table(ctx, "axis_coefficients")
    published = _published(ctx)
    results: list[SensorResult] = []
    chosen: dict[str, str] = {}
    convs: dict[str, set[Conversion]] = {}
    for sensor in ("acc", "gyr"):
        rows = coefs.filter((pl.col("sensor") == sensor) & (pl.col("method") == method))
        have = sorted(s for s in set(rows["session"].to_list()) if s in session_rows)
        if not have:
            if sensor == "gyr":
                continue
            present = sorted(set(coefs["method"].to_list()) - {"axis_linear", "truth"})
            raise FitError(
                f"calibration.file: unit {unit!r} has no accelerometer coefficients of the "
                f"certified method {method!r} (it has: {', '.join(present) or 'none'}); bind the "
                "fit stage of that method or set params.method"
            )
        for s in have:
            convs.setdefault(sensor, set()).add(
                _conversion(published, unit, s, sensor, method, session_rows[s], axis)
            )
        chosen[sensor] = _latest(have, session_rows)
        conv = _conversion(
            published, unit, chosen[sensor], sensor, method, session_rows[chosen[sensor]], axis
        )
        results.append(
            result_from_coefficients(
                rows.filter(pl.col("session") == chosen[sensor]), sensor=sensor, conversion=conv
            )
        )
    thermal = temperature_model_of(optional_table(ctx, "thermal"), unit=unit, method=method)
    if thermal is not None:
        modelled = {str(r["sensor"]) for r in thermal["rows"]}
        mixed = sorted(s for s in modelled if len(convs.get(s, set())) > 1)
        if mixed:
            raise FitError(
                f"calibration.file: unit {unit!r}: the {mixed[0]} temperature model spans "
                "sessions converted differently (per-session per-axis fits), so no single "
                "conversion carries it; give the sessions one conversion (their sensor model)"
            )
    acc_row = session_rows[chosen["acc"]]
    used = [session_rows[s] for s in dict.fromkeys(chosen.values())]
    cal = calibration_from_results(
        results,
        unit=unit,
        sensor_model=str(acc_row.get("sensor_model") or ""),
        site=params.site(),
        sessions=chosen,
        date=max(str(r.get("date") or "") for r in used),
        input_hashes={str(r["session"]): str(r["source_hash"]) for r in used},
        temperature_model=thermal,
    )
    return {"calibration": dumps_calibration(cal).encode("utf-8")}


def _example() -> tuple[StageContext, CalibrationFileParams]:
    from strapcal.calibration import core
    from strapcal.calibration.conversion import si_conversion
    from strapcal.stages._common import example_tables

    segments, sessions = example_tables("static")
    conv = si_conversion("acc", "m/s^2")
    (fit, *_) = core.acc_triad(segments, conversion=conv, site=Site(), methods=("triad_lm",))
    coefs = fit.result.to_coefficients(unit="imu-1", session="s1")
    inputs: dict[str, Any] = {"sessions": sessions, "acc_coefficients": coefs}
    return StageContext(unit="imu-1", inputs=inputs, units=("imu-1",)), CalibrationFileParams()


#: Contract examples of this module's stage (see tests/test_stage_contracts.py).
EXAMPLES = {"calibration.file": _example}
