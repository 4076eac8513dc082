"""Toy stages for the engine tests: small, pure, with contract examples."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import polars as pl

from strapcal.errors import FitError
from strapcal.pipeline.registry import Blob, StageContext, Table, stage

__all__ = ["EXAMPLES"]

READINGS = {"unit": pl.String(), "name": pl.String(), "value": pl.Float64()}


@dataclass(frozen=True)
class ScaleParams:
    """Params of ``toy.scale``."""

    factor: float = 2.0
    mode: Literal["mul", "add"] = "mul"
    offset: float | None = None
    tags: tuple[str, ...] = ()
    note: str = ""  # not used by the computation: changing it reruns with identical bytes

    def __post_init__(self) -> None:
        if self.factor < 0:
            raise ValueError(f"factor must be >= 0, got {self.factor}")


@stage(
    "toy.scale",
    params=ScaleParams,
    inputs=("readings",),
    outputs={"readings": Table(READINGS)},
)
def toy_scale(ctx: StageContext, params: ScaleParams) -> dict[str, pl.DataFrame]:
    """Scale (or shift) the values."""
    df = ctx.table("readings")
    col = (
        pl.col("value") * params.factor if params.mode == "mul" else pl.col("value") + params.factor
    )
    if params.offset is not None:
        col = col + params.offset
    return {"readings": df.with_columns(col.alias("value"))}


@dataclass(frozen=True)
class SleepParams:
    """Params of ``toy.sleep``."""

    seconds: float = 0.0
    fail_units: tuple[str, ...] = ()


@stage("toy.sleep", params=SleepParams, inputs=("readings",), outputs={"readings": Table(READINGS)})
def toy_sleep(ctx: StageContext, params: SleepParams) -> dict[str, pl.DataFrame]:
    """Pass the table through after sleeping; fail for the units listed in ``fail_units``."""
    if ctx.unit in params.fail_units:
        raise FitError(f"unit {ctx.unit}: configured to fail")
    time.sleep(params.seconds)
    return {"readings": ctx.table("readings")}


@dataclass(frozen=True)
class SummaryParams:
    """Params of ``toy.summary``."""

    top: int = 3


@stage(
    "toy.summary",
    params=SummaryParams,
    inputs=("readings",),
    outputs={"summary": Table({"unit": pl.String(), "total": pl.Float64()}), "metrics": Table()},
    scope="fleet",
)
def toy_summary(ctx: StageContext, params: SummaryParams) -> dict[str, pl.DataFrame]:
    """Per-unit totals and fleet metrics."""
    df = ctx.table("readings")
    summary = df.group_by("unit").agg(pl.col("value").sum().alias("total")).sort("unit")
    metrics = pl.DataFrame(
        {
            "metric": ["n_units", "grand_total"],
            "value": [float(summary.height), float(summary["total"].sum() or 0.0)],
        }
    )
    return {"summary": summary, "metrics": metrics}


@dataclass(frozen=True)
class ReportParams:
    """Params of ``toy.report``."""

    title: str = "toy"


@stage("toy.report", params=ReportParams, inputs=("readings",), outputs={"html": Blob(".html")})
def toy_report(ctx: StageContext, params: ReportParams) -> dict[str, bytes]:
    """A tiny HTML page per unit."""
    df = ctx.table("readings")
    rows = "".join(
        f"<tr><td>{n}</td><td>{v:.6f}</td></tr>" for n, v in df.select("name", "value").iter_rows()
    )
    return {
        "html": f"<html><h1>{params.title} {ctx.unit}</h1><table>{rows}</table></html>".encode()
    }


@dataclass(frozen=True)
class CertificateParams:
    """Params of ``toy.certificate``."""


@stage(
    "toy.certificate",
    params=CertificateParams,
    optional_inputs=("readings", "failures"),
    outputs={"html": Blob(".html")},
)
def toy_certificate(ctx: StageContext, params: CertificateParams) -> dict[str, bytes]:
    """A page that says what failed upstream, like the unit certificate does."""
    failures = ctx.inputs.get("failures")
    if isinstance(failures, pl.DataFrame) and failures.height:
        lines = [f"{r['instance']}: {r['error']}" for r in failures.iter_rows(named=True)]
        return {"html": ("FAILED " + "; ".join(lines)).encode()}
    n = ctx.table("readings").height
    return {"html": f"PASS {ctx.unit} {n} readings".encode()}


def _readings(unit: str = "u1") -> pl.DataFrame:
    return pl.DataFrame(
        {"unit": [unit, unit], "name": ["a.bin", "b.bin"], "value": [0.25, 0.5]}, schema=READINGS
    )


EXAMPLES = {
    "toy.certificate": lambda: (
        StageContext(unit="u1", inputs={"readings": _readings()}),
        CertificateParams(),
    ),
    "toy.scale": lambda: (
        StageContext(unit="u1", inputs={"readings": _readings()}),
        ScaleParams(offset=1.0),
    ),
    "toy.sleep": lambda: (StageContext(unit="u1", inputs={"readings": _readings()}), SleepParams()),
    "toy.summary": lambda: (
        StageContext(
            unit=None,
            inputs={"readings": pl.concat([_readings("u1"), _readings("u2")])},
            units=("u1", "u2"),
        ),
        SummaryParams(),
    ),
    "toy.report": lambda: (
        StageContext(unit="u1", inputs={"readings": _readings()}),
        ReportParams(),
    ),
}
