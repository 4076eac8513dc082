"""Stages ``fit.acc_triad`` and ``fit.gyr_triad``: the triad fits of Tables 2 and 4 per session.

Per-axis conversion of the segment means (architecture section 4): with the ``fit.axis``
coefficients (method ``axis_linear``) ``F_o = g0 (D - b_raw)/S_f`` (Eq. 10) and
``w_o = (V - b_raw)/S_f`` (Eq. 17); without them the session's nominal sensor conversion
(:mod:`strapcal.sensors`). Standard errors of the means are ``std / sqrt(n_eff)`` converted the
same way.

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

from strapcal.errors import ConfigError, FitError
from strapcal.fit.gravity import local_gravity
from strapcal.fit.residuals import acc_forward_jacobian
from strapcal.fit.triad import TriadFit, fit_acc_triad, fit_gyr_triad
from strapcal.fit.uncertainty import norm_sigma
from strapcal.models import ACC_PARAMS, G0, acc_forward
from strapcal.pipeline.registry import StageContext, Table, stage
from strapcal.schemas import COEFFICIENTS
from strapcal.stages._common import (
    concat_or_empty,
    converted_means,
    example_tables,
    mean_temp,
    optional_table,
    select_sessions,
    session_means,
    session_names,
)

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
_MODULES = (
    "strapcal.fit.triad",
    "strapcal.fit.residuals",
    "strapcal.fit.observability",
    "strapcal.fit.uncertainty",
    "strapcal.models",
    "strapcal.sensors",
    "strapcal.segment.select",
    "strapcal.stages._common",
)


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
        if self.g_local is not None and not (9.7 < float(self.g_local) < 9.9):
            raise ConfigError(
                f"fit.acc_triad: params.g_local={self.g_local!r} is not an Earth gravity "
                "(9.7..9.9 m/s^2)"
            )
        if self.latitude_deg is not None:
            local_gravity(latitude_deg=float(self.latitude_deg), height_m=float(self.height_m))

    def gravity(self) -> float:
        """The gravity magnitude the fit uses."""
        if self.g_local is not None:
            return float(self.g_local)
        if self.latitude_deg is not None:
            return local_gravity(
                latitude_deg=float(self.latitude_deg), height_m=float(self.height_m)
            )
        return G0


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
    outputs={"coefficients": Table(COEFFICIENTS), "residuals": Table(RESIDUALS)},
    modules=(*_MODULES, "strapcal.fit.gravity"),
)
def acc_triad(ctx: StageContext, params: AccTriadParams) -> dict[str, pl.DataFrame]:
    """Accelerometer triad fit (Eq. 14, Table 2) of each selected static-pose session."""
    unit = ctx.unit or ""
    segments = ctx.table("segments")
    axis_t = optional_table(ctx, "axis")
    g = params.gravity()
    coeffs: list[pl.DataFrame] = []
    resid: list[pl.DataFrame] = []
    for row in select_sessions(ctx.table("sessions"), params.sessions, unit=unit):
        seg, acc = session_means("fit.acc_triad", segments, row, sensor="acc", axis=axis_t)
        f_o, sigma = acc.value, acc.sigma  # Eq. (10)
        g_dir = seg.select(["cmd_gx", "cmd_gy", "cmd_gz"]).to_numpy().astype(np.float64)
        g_dir_arg = g_dir if np.all(np.isfinite(g_dir)) else None
        temp = mean_temp(seg)
        for method in params.methods:
            fit = fit_acc_triad(f_o, sigma=sigma, g_local=g, method=method, g_dir=g_dir_arg)  # type: ignore[arg-type]
            coeffs.append(fit.to_coefficients(unit=unit, session=row["session"], temp_c=temp))
            resid.append(
                _residual_rows(
                    fit,
                    unit=unit,
                    session=row["session"],
                    seg_ids=seg["segment_id"].to_list(),
                    se=norm_sigma(f_o, sigma),
                )
            )
    return _finish(coeffs, resid)


def _acc_params_for(
    acc: pl.DataFrame | None, unit: str, session: str, temp_c: float | None = None
) -> tuple[np.ndarray, np.ndarray] | None:
    """The ``triad_lm`` accelerometer parameters (nominal where unobservable) and their se.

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
    vals = dict(zip(rows["parameter"].to_list(), rows["value"].to_list(), strict=True))
    ses = dict(zip(rows["parameter"].to_list(), rows["se"].to_list(), strict=True))
    p = np.array([vals.get(n) or 0.0 for n in ACC_PARAMS], dtype=np.float64)
    se = np.array([ses.get(n) or 0.0 for n in ACC_PARAMS], dtype=np.float64)
    return p, se


@stage(
    "fit.gyr_triad",
    params=GyrTriadParams,
    inputs=("segments", "sessions"),
    optional_inputs=("axis", "acc_triad"),
    outputs={"coefficients": Table(COEFFICIENTS), "residuals": Table(RESIDUALS)},
    modules=_MODULES,
)
def gyr_triad(ctx: StageContext, params: GyrTriadParams) -> dict[str, pl.DataFrame]:
    """Gyro triad fit (Eq. 15, Table 4) of each selected rate-table session."""
    unit = ctx.unit or ""
    segments = ctx.table("segments")
    axis_t = optional_table(ctx, "axis")
    acc_t = optional_table(ctx, "acc_triad")
    coeffs: list[pl.DataFrame] = []
    resid: list[pl.DataFrame] = []
    for row in select_sessions(ctx.table("sessions"), params.sessions, unit=unit):
        seg, gyr = session_means("fit.gyr_triad", segments, row, sensor="gyr", axis=axis_t)
        w_o, sigma = gyr.value, gyr.sigma  # Eq. (17)
        w_ref = seg.select(["cmd_wx", "cmd_wy", "cmd_wz"]).to_numpy().astype(np.float64)
        if not np.all(np.isfinite(w_ref)):
            raise FitError(
                f"fit.gyr_triad: session {row['session']!r} has rate plateaus without a commanded "
                "rate vector (cmd_w*): use a rate-table protocol"
            )
        gkw: dict[str, Any] = {}
        acc_p = _acc_params_for(acc_t, unit, row["session"], mean_temp(seg))
        if acc_p is not None:
            p_acc, se_acc = acc_p
            acc = converted_means(seg, sensor="acc", session_row=row, axis=axis_t)
            f_acc = acc.value  # Eq. (10)
            # the coefficients table holds standard errors only: correlations are dropped
            est = np.flatnonzero(se_acc > 0)
            gkw = {
                "gravity": acc_forward(p_acc, f_acc),  # Eq. (14)
                "gravity_sigma": np.maximum(acc.sigma, 1e-12),
                "gravity_jac": acc_forward_jacobian(p_acc, f_acc)[:, :, est],
                "gravity_param_cov": np.diag(se_acc[est] ** 2),
            }
        temp = mean_temp(seg)
        for method in params.methods:
            fit = fit_gyr_triad(
                w_o,
                sigma=sigma,
                w_ref=w_ref,
                method=method,  # type: ignore[arg-type]
                residual=params.residual,
                **gkw,
            )
            coeffs.append(fit.to_coefficients(unit=unit, session=row["session"], temp_c=temp))
            keep = (
                np.linalg.norm(w_ref, axis=1) >= 1.0
                if fit.residual_kind == "norm"
                else np.ones(len(w_ref), bool)
            )
            se = (
                norm_sigma(w_o[keep], sigma[keep])
                if fit.residual_kind == "norm"
                else np.sqrt(np.sum(sigma**2, axis=1))
            )
            ids = [i for i, k in zip(seg["segment_id"].to_list(), keep, strict=True) if k]
            resid.append(_residual_rows(fit, unit=unit, session=row["session"], seg_ids=ids, se=se))
    return _finish(coeffs, resid)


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
