"""Stages ``report.unit`` (the calibration certificate) and ``report.fleet`` (the fleet report).

Both output one HTML blob; the engine writes them to ``reports/<unit>.html`` and the fleet report
beside them (the fleet report links ``<unit>.html`` relatively). Optional inputs may be unbound
or empty: the report then says what is missing (and, from ``failures``, which stage failed and
why) instead of failing itself.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import polars as pl

from strapcal.errors import ConfigError
from strapcal.pipeline.registry import Blob, StageContext, stage
from strapcal.report import FLEET_INPUTS, UNIT_INPUTS, ReportParams
from strapcal.report import render_fleet_report as _render_fleet
from strapcal.report import render_unit_report as _render_unit

__all__ = ["EXAMPLES", "fleet_report", "unit_report"]

_UNIT_REQUIRED = ("sessions", "segments", "samples")
_MODULES = (
    "strapcal.audit",  # the fleet report's per-unit verdicts (unit_verdicts)
    "strapcal.calibration.conversion",
    "strapcal.datasets",
    "strapcal.models",
    "strapcal.report",
    "strapcal.report._common",
    "strapcal.report.checks",
    "strapcal.report.fleet",
    "strapcal.report.noise",
    "strapcal.report.params",
    "strapcal.report.svg",
    "strapcal.report.unit",
    "strapcal.report:templates",  # the jinja2 templates and stylesheet are part of the code
    "strapcal.schemas",
    "strapcal.fit.uncertainty",
    "strapcal.noise.allan",
    "strapcal.noise.model",
    "strapcal.noise.terms",
    "strapcal.sensors",
    "strapcal.yamlsafe",
    "strapcal.thermal",
)


@stage(
    "report.unit",
    params=ReportParams,
    inputs=_UNIT_REQUIRED,
    optional_inputs=tuple(r for r in UNIT_INPUTS if r not in _UNIT_REQUIRED),
    outputs={"html": Blob(".html")},
    scope="unit",
    modules=_MODULES,
)
def unit_report(ctx: StageContext, params: ReportParams) -> Mapping[str, pl.DataFrame | bytes]:
    """Render the unit's calibration certificate (self-contained, reproducible HTML)."""
    if ctx.unit is None:
        raise ConfigError("report.unit runs per unit: declare it with 'foreach: units'")
    params = replace(params, instance=ctx.instance, key=ctx.key)
    return {"html": _render_unit(unit=ctx.unit, inputs=ctx.inputs, params=params)}


@stage(
    "report.fleet",
    params=ReportParams,
    inputs=("sessions",),
    optional_inputs=tuple(r for r in FLEET_INPUTS if r != "sessions"),
    outputs={"html": Blob(".html")},
    scope="fleet",
    modules=_MODULES,
)
def fleet_report(ctx: StageContext, params: ReportParams) -> Mapping[str, pl.DataFrame | bytes]:
    """Render the fleet report: distributions, outliers, drift audit, links to certificates."""
    params = replace(params, instance=ctx.instance, key=ctx.key)
    return {"html": _render_fleet(units=ctx.units, inputs=ctx.inputs, params=params)}


def _unit_example() -> tuple[StageContext, ReportParams]:
    from strapcal.report.demo import demo_unit_inputs

    inputs = demo_unit_inputs(unit="imu-001", seed=3, n_sessions=2, n_segments=30, n_samples=12_000)
    return StageContext(unit="imu-001", inputs=inputs, units=("imu-001",)), ReportParams()


def _fleet_example() -> tuple[StageContext, ReportParams]:
    from strapcal.report.demo import demo_fleet_coefficients

    d = demo_fleet_coefficients(n_units=12, seed=3)
    units = tuple(sorted(set(d["sessions"]["unit"].to_list())))
    ctx = StageContext(
        unit=None,
        inputs={"sessions": d["sessions"], "acc_coefficients": d["coefficients"]},
        units=units,
    )
    return ctx, ReportParams()


#: Contract examples of the stages of this module (see tests/test_stage_contracts.py).
EXAMPLES = {"report.unit": _unit_example, "report.fleet": _fleet_example}
