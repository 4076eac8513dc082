"""Per-axis linear fits of the reference paper (Eq. 9 and 16; Tables 1 and 3; Figs. 6-11).

For each axis ``i`` the accepted segments of a tilt sweep (accelerometer) or rate sweep (gyro)
give pairs ``(input_i, mean raw_i)``::

    D_out = S_f * (g sin theta) + b        Eq. (9):  input = commanded gravity component, in g
    V_out = S_f * w + b                    Eq. (16): input = commanded rate, deg/s

fitted by weighted least squares with weights ``1 / se^2``, ``se = std / sqrt(n_eff)`` (the
segment mean's standard error for band-limited noise, :mod:`strapcal.segment.stats`).

Honest standard errors
----------------------
The noise covariance ``(X^T W X)^-1`` only reflects the noise of the means. A protocol's declared
pose tolerance (and a rate table's rate accuracy) adds the model error of the assumed inputs,
``J diag(var_x) J^T`` (:func:`fit_line`, :mod:`strapcal.fit.uncertainty`). Misalignment,
nonlinearity and undeclared mount errors add scatter beyond that budget: the calibration core's
one misfit rule compares the residuals with noise + model error (reduced chi-square over
``m - 2`` dof) and, beyond ``1 + 3 sqrt(2 / dof)``, scales the covariance by it (``se_method =
"scaled"``); otherwise the stated one is kept (``"stated"``). When the segments carry no usable
noise (zero or missing std, e.g. noise-free data) the fit is unweighted and its covariance comes
from the residuals alone (``"residual"``).

Nonlinearity is the datasheet definition: the largest deviation from the best straight line as a
percentage of the full-scale output span, ``max |r| / (2 * FS * |S_f|) * 100`` with ``FS`` the
rated range (+-2 g, +-150 deg/s from the sensor model).

The input is expressed in units of standard gravity ``G0`` (``cmd_g_i * g_local / G0``), so that
the nominal conversion ``F_o = G0 (D_out - b) / S_f`` (Eq. 10) returns m/s^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import polars as pl

from strapcal.errors import FitError, InputError
from strapcal.fit.uncertainty import linearised_covariance, residual_misfit, tilt_directions
from strapcal.models import G0
from strapcal.schemas import AXES, COEFFICIENTS

__all__ = ["POINTS", "AxisFit", "AxisFitResult", "fit_axes", "fit_line"]

#: The points table of the per-axis fits (one row per segment used), for Figs. 6-11.
POINTS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "sensor": pl.String(),
    "axis": pl.String(),
    "segment_id": pl.Int32(),
    "step": pl.Int32(),
    "input": pl.Float64(),  # g (acc) or deg/s (gyr)
    "raw_mean": pl.Float64(),
    "raw_se": pl.Float64(),
    "fitted": pl.Float64(),
    "residual": pl.Float64(),
}

#: Extra column of the coefficient rows: which covariance the se comes from.
COEFFICIENT_COLUMNS: dict[str, pl.DataType] = {**COEFFICIENTS, "se_method": pl.String()}

SeMethod = Literal["stated", "scaled", "residual"]


@dataclass(frozen=True)
class AxisFit:
    """The straight-line fit of one axis (see module docstring)."""

    axis: str
    S_f: float
    b: float
    se_S_f: float
    se_b: float
    cov: tuple[tuple[float, float], tuple[float, float]]
    r2: float
    nonlinearity_pct_fs: float
    chi2_red: float
    se_method: SeMethod
    n_points: int
    residuals: tuple[float, ...]


@dataclass(frozen=True)
class AxisFitResult:
    """All three axes of one sensor of one session.

    ``coefficients`` follows COEFFICIENTS plus ``se_method``; ``points`` follows :data:`POINTS`.
    """

    unit: str
    session: str
    sensor: str
    axes: tuple[AxisFit, ...]
    coefficients: pl.DataFrame
    points: pl.DataFrame


def _weighted_line(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[float, float, np.ndarray]:
    """``(S_f, b, (X^T W X)^-1 in (S_f, b))`` of the weighted straight line (x centred)."""
    xc = float(np.sum(w * x) / np.sum(w))
    a = np.stack([x - xc, np.ones(x.size)], axis=1)
    sw = np.sqrt(w)
    coef, *_ = np.linalg.lstsq(a * sw[:, None], y * sw, rcond=None)
    s_f, c = float(coef[0]), float(coef[1])
    cov_c = np.linalg.inv(a.T @ (a * w[:, None]))  # in the centred basis
    jac = np.array([[1.0, 0.0], [-xc, 1.0]])  # back to (S_f, b): b = c - S_f xc
    return s_f, c - s_f * xc, jac @ cov_c @ jac.T


def fit_line(
    x: np.ndarray,
    y: np.ndarray,
    se: np.ndarray | None,
    *,
    input_var: np.ndarray | None = None,
) -> tuple[float, float, np.ndarray, float, SeMethod, np.ndarray]:
    """Weighted straight line ``y = S_f x + b``, with model error and the misfit rule.

    Returns ``(S_f, b, cov (2x2), chi2_red, se_method, residuals)``; ``se`` ``None`` or with any
    non-positive/non-finite entry means an unweighted fit with residual-based covariance.

    ``input_var`` is the model-error variance of each assumed input ``x`` (from the protocol's
    declared tolerances, :func:`_input_variance`): the line's covariance then gains
    ``J diag(input_var) J^T``, ``J = d(S_f, b) / dx`` (:mod:`strapcal.fit.uncertainty`), and the
    reduced chi-square compares the residuals with their noise + model-error budget
    (``m - 2`` dof; :func:`~strapcal.fit.uncertainty.residual_misfit`). Beyond the budget the
    covariance is inflated by it (``se_method = "scaled"``), else kept (``"stated"``).
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    m = x.size
    weighted = se is not None and bool(np.all(np.isfinite(se)) and np.all(np.asarray(se) > 0))
    w = 1.0 / np.asarray(se, dtype=np.float64) ** 2 if weighted and se is not None else np.ones(m)
    s_f, b, cov = _weighted_line(x, y, w)
    r = y - (s_f * x + b)
    dof = m - 2
    if not weighted:
        chi2_raw = float(np.sum(r * r) / dof) if dof > 0 else math.nan
        return s_f, b, cov * (chi2_raw if dof > 0 else math.nan), chi2_raw, "residual", r

    def line(xv: np.ndarray, yv: np.ndarray) -> np.ndarray:
        sf_, b_, _ = _weighted_line(xv, yv, w)
        return np.array([sf_, b_])

    def residual(xv: np.ndarray, yv: np.ndarray) -> np.ndarray:
        sf_, b_ = line(xv, yv)
        return yv - (sf_ * xv + b_)

    var_y = np.asarray(se, dtype=np.float64) ** 2
    h_y = 1e-6 * max(float(np.max(np.abs(y))), 1e-12)
    _, r_cov = linearised_covariance(lambda v: residual(x, v), y, var_y, step=h_y)
    if input_var is not None and np.any(np.asarray(input_var) > 0):
        var_x = np.asarray(input_var, dtype=np.float64)
        h_x = 1e-6 * max(float(np.max(np.abs(x))), 1e-12)
        _, cov_model = linearised_covariance(lambda v: line(v, y), x, var_x, step=h_x)
        _, r_model = linearised_covariance(lambda v: residual(v, y), x, var_x, step=h_x)
        cov = cov + cov_model
        r_cov = r_cov + r_model
    mis = residual_misfit(r, r_cov, dof=dof, name="per-axis line residual")
    method: SeMethod = "scaled" if mis.inflated else "stated"
    return s_f, b, cov * mis.factor, mis.chi2_reduced, method, r


def _own_sweep(sel: pl.DataFrame, axis: str) -> pl.DataFrame:
    """The rows of the sweep that exercises ``axis``, where the protocol labels them.

    The paper fits each axis on its own sweep ("-90 to +90 deg along each sensitivity axis",
    section 3); poses of the other axes' sweeps add points whose reading depends on the
    misalignment rather than on the axis's scale and bias. Shipped protocols label their steps
    ``"x tilt ..."`` / ``"+x 30 deg/s"``; without such labels every row is used.
    """
    if "label" not in sel.columns or sel.height == 0:
        return sel
    own = sel.filter(pl.col("label").fill_null("").str.contains(rf"^[+-]?{axis}\b"))
    return own if own.height >= 3 else sel


def fit_axes(
    segments: pl.DataFrame,
    *,
    sensor: Literal["acc", "gyr"],
    g_local: float = G0,
    raw_unit: str,
    full_scale: float,
    pose_tol_deg: float = 0.0,
    rate_fraction: float = 0.0,
) -> AxisFitResult:
    """Per-axis linear fits of one session's accepted segments (Eq. 9 or 16).

    Parameters
    ----------
    segments
        SEGMENTS rows of one (unit, session). Accelerometer: accepted ``static`` rows with
        ``cmd_g*``; gyro: accepted rows with ``cmd_w*`` (rate plateaus, and still rows matched
        to zero-rate steps).
    sensor
        ``"acc"`` or ``"gyr"``.
    g_local
        Local gravity magnitude, m/s^2 (the input is ``cmd_g_i * g_local / G0`` in g).
    raw_unit
        Raw unit of the sensor's channels (for the coefficients' ``uom``).
    full_scale
        Rated range (g or deg/s) for nonlinearity in % of full scale.
    pose_tol_deg, rate_fraction
        The protocol's declared tolerances (:class:`strapcal.protocols.model.Tolerances`): rms
        total angle of each pose's (or spin axis') orientation error, and the relative error of
        each commanded rate (gyro only). They enter each line's covariance as model error and
        its misfit budget (:func:`fit_line`); each segment's errors are taken as independent.

    Returns
    -------
    AxisFitResult

    Raises
    ------
    FitError
        Fewer than 3 distinct inputs on an axis (one rate only, zero input span, no accepted
        segment), naming session, sensor and axis and what is needed.
    InputError
        More than one session in ``segments`` or a non-positive ``full_scale``/``g_local``.

    Examples
    --------
    >>> import polars as pl
    >>> g = [-1.0, -0.5, 0.0, 0.5, 1.0]
    >>> seg = pl.DataFrame({"unit": ["u"] * 5, "session": ["s"] * 5, "segment_id": list(range(5)),
    ...     "kind": ["static"] * 5, "step": list(range(5)), "rejected": [None] * 5,
    ...     "cmd_gx": g, "cmd_gy": g, "cmd_gz": g, "n_eff_acc": [100.0] * 5, "temp_c": [25.0] * 5,
    ...     **{f"mean_acc_{a}": [0.5 + 0.125 * v for v in g] for a in "xyz"},
    ...     **{f"std_acc_{a}": [0.0] * 5 for a in "xyz"}})
    >>> res = fit_axes(seg, sensor="acc", raw_unit="duty_cycle", full_scale=2.0)
    >>> round(res.axes[0].S_f, 9), round(res.axes[0].b, 9)
    (0.125, 0.5)
    """
    if sensor not in ("acc", "gyr"):
        raise InputError(f"fit_axes: sensor must be 'acc' or 'gyr', got {sensor!r}")
    if not math.isfinite(full_scale) or full_scale <= 0:
        raise InputError(f"fit_axes: full_scale must be positive, got {full_scale!r}")
    if not math.isfinite(g_local) or g_local <= 0:
        raise InputError(f"fit_axes: g_local must be positive, got {g_local!r}")
    keys = segments.select("unit", "session").unique() if segments.height else None
    if keys is not None and keys.height > 1:
        raise InputError(
            f"fit_axes: segments hold {keys.height} sessions; pass the rows of one session"
        )
    unit = str(keys["unit"][0]) if keys is not None else ""
    session = str(keys["session"][0]) if keys is not None else ""
    cmd = "cmd_g" if sensor == "acc" else "cmd_w"
    what = "static poses with a commanded gravity" if sensor == "acc" else "rate plateaus"
    sel = segments.filter(pl.col("rejected").is_null() & pl.col(f"{cmd}x").is_not_null())
    if sensor == "acc":
        sel = sel.filter(pl.col("kind") == "static")
    n_eff_col = f"n_eff_{sensor}"
    in_scale = g_local / G0 if sensor == "acc" else 1.0
    in_unit = "g" if sensor == "acc" else "deg/s"
    uom_s = f"{raw_unit}/g" if sensor == "acc" else f"{raw_unit}/(deg/s)"
    temps = (
        sel["temp_c"].drop_nulls() if "temp_c" in sel.columns else pl.Series([], dtype=pl.Float64)
    )
    temp = float(temps.mean()) if temps.len() else None  # type: ignore[arg-type]
    fits: list[AxisFit] = []
    point_rows: list[pl.DataFrame] = []
    coef_rows: list[dict[str, object]] = []
    n_rej = segments.filter(pl.col("rejected").is_not_null()).height if segments.height else 0
    for a in AXES:
        own = _own_sweep(sel, a)
        x = own[f"{cmd}{a}"].to_numpy().astype(np.float64) * in_scale
        y = own[f"mean_{sensor}_{a}"].to_numpy().astype(np.float64)
        distinct = np.unique(np.round(x, 9))
        if distinct.size < 3:
            if own.height == 0:
                detail = f"no accepted {what} ({n_rej} segments rejected)"
            elif distinct.size == 1:
                detail = (
                    f"one {'rate' if sensor == 'gyr' else 'input'} only "
                    f"({distinct[0]:g} {in_unit}): zero input span"
                )
            else:
                detail = f"only {distinct.size} distinct inputs"
            raise FitError(
                f"session {session!r}, {sensor} axis {a}: {detail}; a per-axis fit needs at least 3 "
                f"distinct commanded inputs (a tilt or rate sweep through the axis's range)"
            )
        std = own[f"std_{sensor}_{a}"].to_numpy().astype(np.float64)
        neff = (
            own[n_eff_col].fill_null(float("nan")).to_numpy().astype(np.float64)
            if n_eff_col in own.columns
            else np.full(x.size, np.nan)
        )
        se = std / np.sqrt(neff)
        input_var = _input_variance(
            own, cmd=cmd, axis=a, scale=in_scale, pose_tol_deg=pose_tol_deg,
            rate_fraction=rate_fraction if sensor == "gyr" else 0.0,
        )  # fmt: skip
        s_f, b, cov, chi2_red, method, r = fit_line(x, y, se, input_var=input_var)  # Eq. (9)/(16)
        fitted = s_f * x + b
        ss_tot = float(np.sum((y - y.mean()) ** 2))
        r2 = 1.0 - float(np.sum(r * r)) / ss_tot if ss_tot > 0 else math.nan
        span = 2.0 * full_scale * abs(s_f)  # full-scale output span
        nl = float(np.max(np.abs(r)) / span * 100.0) if span > 0 else math.nan
        se_s, se_b = float(math.sqrt(cov[0, 0])), float(math.sqrt(cov[1, 1]))
        fits.append(
            AxisFit(
                axis=a,
                S_f=s_f,
                b=b,
                se_S_f=se_s,
                se_b=se_b,
                cov=((float(cov[0, 0]), float(cov[0, 1])), (float(cov[1, 0]), float(cov[1, 1]))),
                r2=r2,
                nonlinearity_pct_fs=nl,
                chi2_red=chi2_red,
                se_method=method,
                n_points=int(x.size),
                residuals=tuple(float(v) for v in r),
            )
        )
        point_rows.append(
            pl.DataFrame(
                {
                    "unit": [unit] * x.size,
                    "session": [session] * x.size,
                    "sensor": [sensor] * x.size,
                    "axis": [a] * x.size,
                    "segment_id": own["segment_id"].cast(pl.Int32),
                    "step": own["step"].cast(pl.Int32),
                    "input": x,
                    "raw_mean": y,
                    "raw_se": np.where(np.isfinite(se), se, np.nan),
                    "fitted": fitted,
                    "residual": r,
                },
                schema=POINTS,
            ).with_columns(pl.col("raw_se").fill_nan(None))
        )
        for name, value, err, uom, sem in (
            (f"S_f_{a}", s_f, se_s, uom_s, method),
            (f"b_raw_{a}", b, se_b, raw_unit, method),
            (f"R2_{a}", r2, None, "1", None),
            (f"nonlinearity_pct_fs_{a}", nl, None, "%FS", None),
            (f"chi2_red_{a}", chi2_red, None, "1", None),
        ):
            coef_rows.append(
                {
                    "unit": unit,
                    "session": session,
                    "sensor": sensor,
                    "method": "axis_linear",
                    "parameter": name,
                    "value": None if value is None or not math.isfinite(value) else value,
                    "se": err,
                    "uom": uom,
                    "observable": True,
                    "temp_c": temp,
                    "se_method": sem,
                }
            )
    coefficients = pl.DataFrame(coef_rows, schema=COEFFICIENT_COLUMNS)
    rank = {name: i for i, name in enumerate(_ORDER)}
    coefficients = coefficients.sort(
        pl.col("parameter").replace_strict(rank, default=len(rank), return_dtype=pl.Int64)
    )
    return AxisFitResult(
        unit=unit,
        session=session,
        sensor=sensor,
        axes=tuple(fits),
        coefficients=coefficients,
        points=pl.concat(point_rows),
    )


def _input_variance(
    own: pl.DataFrame,
    *,
    cmd: str,
    axis: str,
    scale: float,
    pose_tol_deg: float,
    rate_fraction: float,
) -> np.ndarray | None:
    """Model-error variance of each assumed input of one axis's line.

    Each segment's input is ``scale |v| (1 + e) d_axis`` with ``d`` its commanded direction
    (gravity or spin axis) tilted by two small angles and ``e`` the rate's relative error; the
    tilts have variance ``(pose_tol rad)^2 / 3`` each (rms total angle over three rotation axes,
    as the simulator's mount error), ``e`` has ``rate_fraction^2``; each segment's errors are
    independent. The derivatives are central differences of the tilted direction
    (:func:`~strapcal.fit.uncertainty.tilt_directions`). ``None`` when nothing is declared.
    """
    if pose_tol_deg <= 0 and rate_fraction <= 0:
        return None
    vec = own.select([f"{cmd}{c}" for c in AXES]).to_numpy().astype(np.float64)
    mag = np.linalg.norm(vec, axis=1)
    unit = np.divide(vec, mag[:, None], out=np.tile([0.0, 0.0, 1.0], (vec.shape[0], 1)),
                     where=mag[:, None] > 0)  # fmt: skip
    j = AXES.index(axis)
    tilt_var = (pose_tol_deg * math.pi / 180.0) ** 2 / 3.0
    h = 1e-5
    var = (scale * mag * unit[:, j] * rate_fraction) ** 2
    for k in range(2):
        e = np.zeros((vec.shape[0], 2))
        e[:, k] = h
        dd = (tilt_directions(unit, e)[:, j] - tilt_directions(unit, -e)[:, j]) / (2.0 * h)
        var = var + (scale * mag * dd) ** 2 * tilt_var
    return np.asarray(var, dtype=np.float64)


_ORDER = [
    f"{p}_{a}" for p in ("S_f", "b_raw", "R2", "nonlinearity_pct_fs", "chi2_red") for a in AXES
]
