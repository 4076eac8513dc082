"""Stages ``fit.acc_triad`` and ``fit.gyr_triad``: the triad fits of Tables 2 and 4 per session.

Thin adapters over :func:`strapcal.calibration.core.acc_triad` and
:func:`~strapcal.calibration.core.gyr_triad` (the functions ``strapcal calibrate`` calls too):
they pick each selected session's segments and conversion
(:func:`strapcal.stages._common.session_conversion_of`) and write the results as tables.

Outputs
-------
``coefficients``
    COEFFICIENTS, one block of 12 rows per (session, method).
``residuals``
    :data:`RESIDUALS`, one row per (session, method, segment): the residual at nominal and after
    the fit, and its standard error (vector residuals: Euclidean norm of the 3-vector).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import polars as pl

from strapcal.calibration import core
from strapcal.calibration.conversion import Conversion
from strapcal.calibration.result import (
    CONVERSIONS,
    COVARIANCE,
    SensorResult,
    result_from_coefficients,
)
from strapcal.calibration.site import Site
from strapcal.errors import ConfigError
from strapcal.fit.triad import TriadFit, norm_residual_keep
from strapcal.fit.uncertainty import norm_sigma
from strapcal.pipeline.registry import StageContext, Table, stage
from strapcal.schemas import COEFFICIENTS
from strapcal.segment.select import usable_segments
from strapcal.stages._common import (
    concat_or_empty,
    example_tables,
    optional_table,
    select_sessions,
    session_conversion_of,
    session_names,
)
from strapcal.stages._modules import COMMON_MODULES

__all__ = [
    "EXAMPLES",
    "RESIDUALS",
    "AccTriadParams",
    "GyrTriadParams",
    "acc_triad",
    "gyr_triad",
]

#: Per-segment residuals of the triad fits.
RESIDUALS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "sensor": pl.String(),
    "method": pl.String(),
    "residual_kind": pl.String(),  # "norm" | "vector"
    "segment_id": pl.Int32(),
    "before": pl.Float64(),  # m/s^2 or deg/s, at nominal parameters
    "after": pl.Float64(),  # at the fitted parameters
    "se": pl.Float64(),  # standard error of the residual
}

_METHODS = ("triad_lm", "paper_one_step")
#: The modules both triad stages compute with (their source enters the cache keys).
_MODULES = COMMON_MODULES


def _check_methods(methods: Any, name: str) -> tuple[str, ...]:
    if isinstance(methods, str) or not all(m in _METHODS for m in methods) or not methods:
        raise ConfigError(f"{name}: params.methods must be a list from {_METHODS}, got {methods!r}")
    return tuple(methods)


@dataclass(frozen=True)
class AccTriadParams:
    """Params of ``fit.acc_triad``.

    Attributes
    ----------
    sessions
        Session ids or protocol names of the sessions to fit (one fit per session).
    g_local
        Local gravity [m/s^2]; else computed from ``latitude_deg``/``height_m``; else ``g0``.
    latitude_deg, height_m
        Site for :func:`strapcal.fit.gravity.local_gravity`.
    methods
        ``triad_lm`` and/or ``paper_one_step``.
    """

    sessions: tuple[str, ...] = ("eighteen_position",)
    g_local: float | None = None
    latitude_deg: float | None = None
    height_m: float = 0.0
    methods: tuple[str, ...] = _METHODS

    def __post_init__(self) -> None:
        object.__setattr__(self, "sessions", session_names(self.sessions, stage="fit.acc_triad"))
        object.__setattr__(self, "methods", _check_methods(self.methods, "fit.acc_triad"))
        self.site()

    def site(self) -> Site:
        """The calibration site (:class:`strapcal.calibration.Site`)."""
        return Site.declared(
            gravity=self.g_local,
            latitude_deg=self.latitude_deg,
            height_m=self.height_m if self.latitude_deg is not None else None,
            where="fit.acc_triad: params.g_local/latitude_deg",
        )

    def gravity(self) -> float:
        """The gravity magnitude the fit uses."""
        return self.site().gravity


@dataclass(frozen=True)
class GyrTriadParams:
    """Params of ``fit.gyr_triad``.

    Attributes
    ----------
    sessions
        Session ids or protocol names of the rate-table sessions (one fit per session).
    methods
        ``triad_lm`` and/or ``paper_one_step``.
    residual
        ``auto`` (vector residual where the accelerometer, calibrated by the ``acc_triad`` input,
        shows every spin axis vertical; else norm), ``norm`` or ``vector``.
    """

    sessions: tuple[str, ...] = ("eighteen_rate",)
    methods: tuple[str, ...] = _METHODS
    residual: Literal["auto", "norm", "vector"] = "auto"

    def __post_init__(self) -> None:
        object.__setattr__(self, "sessions", session_names(self.sessions, stage="fit.gyr_triad"))
        object.__setattr__(self, "methods", _check_methods(self.methods, "fit.gyr_triad"))
        if self.residual not in ("auto", "norm", "vector"):
            raise ConfigError(
                f"fit.gyr_triad: params.residual must be auto, norm or vector, got {self.residual!r}"
            )


def _residual_rows(
    fit: TriadFit, *, unit: str, session: str, seg_ids: list[int], se: np.ndarray
) -> pl.DataFrame:
    before = np.asarray(fit.residuals_before)
    after = np.asarray(fit.residuals_after)
    if before.ndim == 2:
        before = np.linalg.norm(before, axis=1)
        after = np.linalg.norm(after, axis=1)
    n = len(seg_ids)
    return pl.DataFrame(
        {
            "unit": [unit] * n,
            "session": [session] * n,
            "sensor": [fit.sensor] * n,
            "method": [fit.method] * n,
            "residual_kind": [fit.residual_kind] * n,
            "segment_id": seg_ids,
            "before": before.tolist(),
            "after": after.tolist(),
            "se": se.tolist(),
        },
        schema=RESIDUALS,
    )


def _finish(coeffs: list[pl.DataFrame], resid: list[pl.DataFrame]) -> dict[str, pl.DataFrame]:
    return {
        "coefficients": concat_or_empty(coeffs, COEFFICIENTS),
        "residuals": concat_or_empty(resid, RESIDUALS),
    }


# --------------------------------------------------------------------------- stages


@stage(
    "fit.acc_triad",
    params=AccTriadParams,
    inputs=("segments", "sessions"),
    optional_inputs=("axis",),
    outputs={
        "coefficients": Table(COEFFICIENTS),
        "residuals": Table(RESIDUALS),
        "covariance": Table(COVARIANCE),
        "conversions": Table(CONVERSIONS),
    },
    modules=_MODULES,
)
def acc_triad(ctx: StageContext, params: AccTriadParams) -> dict[str, pl.DataFrame]:
    """Accelerometer triad fit (Eq. 14, Table 2) of each selected static-pose session."""
    unit = ctx.unit or ""
    segments = ctx.table("segments")
    axis_t = optional_table(ctx, "axis")
    site = params.site()
    coeffs: list[pl.DataFrame] = []
    resid: list[pl.DataFrame] = []
    covs: list[pl.DataFrame] = []
    convs: list[pl.DataFrame] = []
    for row in select_sessions(ctx.table("sessions"), params.sessions, unit=unit):
        seg = segments.filter(pl.col("session") == row["session"])
        what = f"fit.acc_triad: session {row['session']!r}"
        conv = session_conversion_of("acc", row, axis_t)
        for o in core.acc_triad(seg, conversion=conv, site=site, methods=params.methods, what=what):
            coeffs.append(o.result.to_coefficients(unit=unit, session=row["session"]))
            covs.append(o.result.covariance_rows(unit=unit, session=row["session"]))
            convs.append(o.result.conversion_rows(unit=unit, session=row["session"]))
            resid.append(
                _residual_rows(
                    o.fit,
                    unit=unit,
                    session=row["session"],
                    seg_ids=o.segments["segment_id"].to_list(),
                    se=norm_sigma(o.means.value, o.means.sigma),
                )
            )
    return {
        **_finish(coeffs, resid),
        "covariance": concat_or_empty(covs, COVARIANCE),
        "conversions": concat_or_empty(convs, CONVERSIONS),
    }


def _declared(conv: Conversion | None) -> Conversion:
    assert conv is not None  # session_conversion_of raises unless from_data
    return conv


def _acc_reference(
    acc: pl.DataFrame | None,
    unit: str,
    session: str,
    temp_c: float | None = None,
    *,
    conversion: Conversion,
    covariance: pl.DataFrame | None = None,
) -> SensorResult | None:
    """The ``triad_lm`` accelerometer fit that is the gyro fit's gravity reference.

    Its covariance comes from the ``acc_covariance`` input (the ``covariance`` output of
    ``fit.acc_triad``); without it, the diagonal of the standard errors (correlations dropped).

    From the same session where it has an accelerometer fit, else from the accelerometer session
    nearest in temperature to ``temp_c`` (the accelerometer's own coefficients move with
    temperature, and it is the gravity reference of the vector residual), else the first.
    """
    if acc is None or acc.height == 0:
        return None
    rows = acc.filter((pl.col("method") == "triad_lm") & (pl.col("sensor") == "acc"))
    if unit:
        rows = rows.filter(pl.col("unit") == unit)
    if rows.height == 0:
        return None
    same = rows.filter(pl.col("session") == session)
    if same.height:
        rows = same
    else:
        per = rows.group_by("session").agg(pl.col("temp_c").mean()).sort("session")
        if temp_c is not None and per["temp_c"].null_count() < per.height:
            per = per.with_columns((pl.col("temp_c") - temp_c).abs().alias("_d")).sort(
                ["_d", "session"], nulls_last=True
            )
        rows = rows.filter(pl.col("session") == per["session"][0])
    return result_from_coefficients(
        rows, sensor="acc", conversion=conversion, covariance=covariance
    )


@stage(
    "fit.gyr_triad",
    params=GyrTriadParams,
    inputs=("segments", "sessions"),
    optional_inputs=("axis", "acc_triad", "acc_covariance"),
    outputs={
        "coefficients": Table(COEFFICIENTS),
        "residuals": Table(RESIDUALS),
        "conversions": Table(CONVERSIONS),
    },
    modules=_MODULES,
)
def gyr_triad(ctx: StageContext, params: GyrTriadParams) -> dict[str, pl.DataFrame]:
    """Gyro triad fit (Eq. 15, Table 4) of each selected rate-table session."""
    unit = ctx.unit or ""
    segments = ctx.table("segments")
    axis_t = optional_table(ctx, "axis")
    acc_t = optional_table(ctx, "acc_triad")
    acc_cov = optional_table(ctx, "acc_covariance")
    coeffs: list[pl.DataFrame] = []
    resid: list[pl.DataFrame] = []
    convs: list[pl.DataFrame] = []
    for row in select_sessions(ctx.table("sessions"), params.sessions, unit=unit):
        seg = segments.filter(pl.col("session") == row["session"])
        what = f"fit.gyr_triad: session {row['session']!r}"
        conv = session_conversion_of("gyr", row, axis_t)
        assert conv is not None
        rate = usable_segments(seg, "rate")
        acc = _acc_reference(
            acc_t, unit, row["session"], core.mean_temp(rate),
            conversion=_declared(session_conversion_of("acc", row, axis_t)), covariance=acc_cov,
        )  # fmt: skip
        for o in core.gyr_triad(
            seg, conversion=conv, acc=acc, methods=params.methods, residual=params.residual,
            what=what,
        ):  # fmt: skip
            coeffs.append(o.result.to_coefficients(unit=unit, session=row["session"]))
            convs.append(o.result.conversion_rows(unit=unit, session=row["session"]))
            w_ref = o.segments.select(["cmd_wx", "cmd_wy", "cmd_wz"]).to_numpy().astype(np.float64)
            w_o, sigma = o.means.value, o.means.sigma
            norm = o.fit.residual_kind == "norm"
            keep = norm_residual_keep(w_ref) if norm else np.ones(len(w_ref), bool)
            se = norm_sigma(w_o[keep], sigma[keep]) if norm else np.sqrt(np.sum(sigma**2, axis=1))
            ids = [i for i, k in zip(o.segments["segment_id"].to_list(), keep, strict=True) if k]
            resid.append(
                _residual_rows(o.fit, unit=unit, session=row["session"], seg_ids=ids, se=se)
            )
    return {**_finish(coeffs, resid), "conversions": concat_or_empty(convs, CONVERSIONS)}


# --------------------------------------------------------------------------- examples


def _example_context(kind: Literal["static", "rate"]) -> StageContext:
    segments, sessions = example_tables(kind)
    return StageContext(
        unit="imu-1", inputs={"segments": segments, "sessions": sessions}, units=("imu-1",)
    )


def _acc_example() -> tuple[StageContext, Any]:
    return _example_context("static"), AccTriadParams()


def _gyr_example() -> tuple[StageContext, Any]:
    return _example_context("rate"), GyrTriadParams()


EXAMPLES: dict[str, Callable[[], tuple[StageContext, Any]]] = {
    "fit.acc_triad": _acc_example,
    "fit.gyr_triad": _gyr_example,
}
