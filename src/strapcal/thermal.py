"""Temperature models of calibration coefficients.

Each coefficient ``c`` (a bias, a scale factor, a misalignment where the data resolves it) is
modelled as a polynomial in the temperature offset from a reference::

    c(T) = sum_k a_k (T - T_ref)^k,   k = 0 .. order

The data are calibrations made at several temperatures (chamber plateaus: one coefficient value
with its standard error per session) or windows of a continuous ramp (:func:`ramp_points`). The
order is chosen by the Bayesian information criterion among the orders the data support: an order
``k`` needs at least ``k + 2`` points at ``k + 1`` distinct temperatures (at least one degree of
freedom left), and never exceeds ``max_order``. With known standard errors the criterion is
``chi^2 + (k + 1) * max(ln n, 6.63)``; without them, ``n ln(RSS / n) + (k + 1) * max(ln n, 6.63)``.

The floor of 6.63 on the per-coefficient penalty (the 99 % point of chi-square with one degree of
freedom) departs from plain BIC on purpose: calibrations come at a handful of chamber
temperatures, where ``ln n`` is about 2 and plain BIC adds a spurious order in about one trial in
six; with the floor, an extra order is kept only when it lowers chi-square significantly at the
1 % level. For ramp data (hundreds of windows) ``ln n`` exceeds the floor and this is plain BIC.

Heating and cooling are fitted separately when both directions are present; the hysteresis is
the largest difference between the two fits over the temperature range both cover.

The model states the temperature range it covers; :meth:`ThermalModel.evaluate` returns a flag
for temperatures outside it (extrapolation) instead of silently extrapolating.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import polars as pl

from strapcal.errors import FitError

__all__ = [
    "THERMAL",
    "PolyFit",
    "ThermalModel",
    "fit_polynomial",
    "fit_thermal_model",
    "models_from_frame",
    "ramp_points",
    "ramp_segment_points",
]

Direction = Literal["all", "heating", "cooling"]

#: 99 % point of chi-square with one degree of freedom: the least penalty per coefficient.
_PENALTY_FLOOR = 6.635

#: Long-format thermal model table: one row per (unit, sensor, method, parameter, direction).
THERMAL: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "sensor": pl.String(),
    "method": pl.String(),
    "parameter": pl.String(),
    "direction": pl.String(),
    "order": pl.Int32(),
    "t_ref_c": pl.Float64(),
    "t_min_c": pl.Float64(),
    "t_max_c": pl.Float64(),
    "n_points": pl.Int32(),
    "coef": pl.List(pl.Float64()),
    "coef_se": pl.List(pl.Float64()),
    "coef_cov": pl.List(pl.Float64()),  # row-major (order+1)^2 covariance of coef
    "residual_rms": pl.Float64(),
    "raw_rms": pl.Float64(),
    "hysteresis": pl.Float64(),  # nullable: only on the "all" row when both directions exist
    "uom": pl.String(),
}


@dataclass(frozen=True)
class PolyFit:
    """A weighted polynomial fit in ``(T - t_ref)`` with its chosen order.

    Attributes
    ----------
    coef, coef_se
        ``a_0 .. a_order`` and their standard errors.
    residual_rms
        RMS of the residuals after compensation; ``raw_rms`` is the RMS about the mean (before).
    bic
        Criterion value per candidate order (index = order), ``inf`` where not supported.
    """

    order: int
    t_ref: float
    coef: tuple[float, ...]
    coef_se: tuple[float, ...]
    cov: tuple[tuple[float, ...], ...]
    t_min: float
    t_max: float
    n_points: int
    residual_rms: float
    raw_rms: float
    bic: tuple[float, ...] = field(default=(), compare=False)

    def evaluate(self, temp_c: float | Sequence[float] | np.ndarray) -> np.ndarray:
        """The fitted value at ``temp_c`` (no range check; see :meth:`ThermalModel.evaluate`)."""
        dt = np.asarray(temp_c, dtype=np.float64) - self.t_ref
        return np.polynomial.polynomial.polyval(dt, np.asarray(self.coef))

    def evaluate_se(self, temp_c: float | Sequence[float] | np.ndarray) -> np.ndarray:
        """Standard error of the fitted value at ``temp_c`` (from the coefficient covariance)."""
        dt = np.atleast_1d(np.asarray(temp_c, dtype=np.float64)) - self.t_ref
        v = np.vander(dt, self.order + 1, increasing=True)
        cov = np.asarray(self.cov)
        return np.sqrt(np.einsum("ij,jk,ik->i", v, cov, v))


def fit_polynomial(
    temp_c: np.ndarray,
    value: np.ndarray,
    *,
    se: np.ndarray | None = None,
    t_ref: float = 25.0,
    max_order: int = 3,
    order: int | None = None,
) -> PolyFit:
    """Fit ``value(T)`` with the order chosen by BIC (or a fixed ``order``).

    Parameters
    ----------
    temp_c, value
        Temperatures [C] and coefficient values.
    se
        Standard errors of ``value``; ``None`` (or all non-finite) means unknown: the residual
        scatter is used instead.
    t_ref
        Reference temperature of the polynomial.
    max_order
        Highest order considered.
    order
        Force this order (still refused when the data cannot support it).

    Examples
    --------
    >>> import numpy as np
    >>> t = np.array([0.0, 10.0, 20.0, 30.0, 40.0])
    >>> fit = fit_polynomial(t, 1.0 + 0.01 * (t - 25.0), se=np.full(5, 1e-3))
    >>> fit.order, round(fit.coef[1], 6)
    (1, 0.01)
    """
    t = np.asarray(temp_c, dtype=np.float64)
    y = np.asarray(value, dtype=np.float64)
    ok = np.isfinite(t) & np.isfinite(y)
    known_se = (
        se is not None
        and np.all(np.isfinite(np.asarray(se)[ok]))
        and np.all(np.asarray(se)[ok] > 0)
    )
    s = np.asarray(se, dtype=np.float64)[ok] if known_se and se is not None else None
    t, y = t[ok], y[ok]
    n = t.size
    n_distinct = np.unique(np.round(t, 6)).size
    if n == 0:
        raise FitError("temperature model: no finite (temperature, value) points")
    supported = [k for k in range(max_order + 1) if n >= k + 2 and n_distinct >= k + 1]
    if order is not None:
        if order not in supported:
            raise FitError(
                f"temperature model: order {order} needs at least {order + 2} points at "
                f"{order + 1} distinct temperatures; have {n} points at {n_distinct}"
            )
        candidates = [order]
    else:
        candidates = supported
    if not candidates:
        raise FitError(
            f"temperature model: {n} point(s) at {n_distinct} distinct temperature(s) support no "
            "fit with a degree of freedom left; record at two or more temperatures"
        )
    w = 1.0 / s if s is not None else np.ones(n)
    dt = t - t_ref
    bic = [math.inf] * (max_order + 1)
    fits: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}
    for k in candidates:
        v = np.vander(dt, k + 1, increasing=True)
        a, *_ = np.linalg.lstsq(v * w[:, None], y * w, rcond=None)
        r = y - v @ a
        chi2 = float(np.sum((r * w) ** 2))
        dof = n - (k + 1)
        penalty = (k + 1) * max(math.log(n), _PENALTY_FLOOR)
        if s is not None:
            bic[k] = chi2 + penalty
            # covariance from the stated errors, inflated when the scatter exceeds them
            scale = max(1.0, chi2 / dof) if dof > 0 else 1.0
        else:
            rss = max(chi2, 1e-300)
            bic[k] = n * math.log(rss / n) + penalty
            scale = chi2 / dof if dof > 0 else math.inf
        vw = v * w[:, None]
        cov = np.linalg.pinv(vw.T @ vw) * scale
        fits[k] = (a, cov, float(np.sqrt(np.mean(r**2))))
    best = min(candidates, key=lambda k: bic[k])
    a, cov, rms = fits[best]
    return PolyFit(
        order=best,
        t_ref=t_ref,
        coef=tuple(float(x) for x in a),
        coef_se=tuple(float(x) for x in np.sqrt(np.diag(cov))),
        cov=tuple(tuple(float(x) for x in row) for row in cov),
        t_min=float(t.min()),
        t_max=float(t.max()),
        n_points=n,
        residual_rms=rms,
        raw_rms=float(np.sqrt(np.mean((y - y.mean()) ** 2))),
        bic=tuple(bic),
    )


@dataclass(frozen=True)
class ThermalModel:
    """Per-coefficient temperature fits of one unit.

    ``fits`` maps ``(sensor, method, parameter, direction)`` to a :class:`PolyFit`;
    ``hysteresis`` maps ``(sensor, method, parameter)`` to the largest heating-cooling difference.
    ``skipped`` lists ``(sensor, method, parameter, reason)`` for coefficients with no model.
    """

    unit: str
    fits: dict[tuple[str, str, str, str], PolyFit]
    hysteresis: dict[tuple[str, str, str], float] = field(default_factory=dict)
    uom: dict[tuple[str, str, str], str] = field(default_factory=dict)
    skipped: tuple[tuple[str, str, str, str], ...] = ()

    def evaluate(
        self,
        *,
        sensor: str,
        method: str,
        parameter: str,
        temp_c: float,
        direction: Direction = "all",
    ) -> tuple[float, float, bool]:
        """``(value, se, inside_range)`` of a coefficient at ``temp_c``.

        ``inside_range`` is false when ``temp_c`` is outside the temperatures the model was fitted
        on: the value is then an extrapolation and callers must warn.
        """
        fit = self.fits[(sensor, method, parameter, direction)]
        value = float(fit.evaluate(temp_c))
        se = float(fit.evaluate_se(temp_c)[0])
        return value, se, fit.t_min - 1e-9 <= temp_c <= fit.t_max + 1e-9

    def to_frame(self) -> pl.DataFrame:
        """The model in the :data:`THERMAL` long format (sorted, deterministic)."""
        rows = []
        for (sensor, method, parameter, direction), fit in sorted(self.fits.items()):
            rows.append(
                {
                    "unit": self.unit,
                    "sensor": sensor,
                    "method": method,
                    "parameter": parameter,
                    "direction": direction,
                    "order": fit.order,
                    "t_ref_c": fit.t_ref,
                    "t_min_c": fit.t_min,
                    "t_max_c": fit.t_max,
                    "n_points": fit.n_points,
                    "coef": list(fit.coef),
                    "coef_se": list(fit.coef_se),
                    "coef_cov": [x for row in fit.cov for x in row],
                    "residual_rms": fit.residual_rms,
                    "raw_rms": fit.raw_rms,
                    "hysteresis": (
                        self.hysteresis.get((sensor, method, parameter))
                        if direction == "all"
                        else None
                    ),
                    "uom": self.uom.get((sensor, method, parameter), ""),
                }
            )
        return pl.DataFrame(rows, schema=THERMAL)


def _hysteresis(heat: PolyFit, cool: PolyFit) -> float | None:
    lo, hi = max(heat.t_min, cool.t_min), min(heat.t_max, cool.t_max)
    if not hi > lo:
        return None
    grid = np.linspace(lo, hi, 101)
    return float(np.max(np.abs(heat.evaluate(grid) - cool.evaluate(grid))))


def fit_thermal_model(
    points: pl.DataFrame,
    *,
    unit: str,
    t_ref: float = 25.0,
    max_order: int = 3,
    parameters: Sequence[str] | None = None,
) -> ThermalModel:
    """Fit every coefficient of ``points`` against temperature.

    Parameters
    ----------
    points
        Long format with columns ``sensor, method, parameter, value, se, temp_c`` and optional
        ``direction`` (``heating``/``cooling``; absent or null = unknown) and ``uom``: e.g. the
        COEFFICIENTS rows of calibrations at several temperatures, or :func:`ramp_points`.
        Rows with null value (unobservable) or null temperature are ignored.
    unit
        The unit the points belong to.
    parameters
        Restrict to these parameter names (default: all).

    Raises
    ------
    FitError
        When no coefficient has data at two or more temperatures (a single temperature gives
        no model: say so, the calibration itself stays valid).
    """
    df = points.filter(pl.col("value").is_not_null() & pl.col("temp_c").is_not_null())
    if parameters is not None:
        df = df.filter(pl.col("parameter").is_in(list(parameters)))
    if "direction" not in df.columns:
        df = df.with_columns(pl.lit(None, dtype=pl.String).alias("direction"))
    if "uom" not in df.columns:
        df = df.with_columns(pl.lit("", dtype=pl.String).alias("uom"))
    n_temps = df["temp_c"].round(1).n_unique() if df.height else 0
    if n_temps < 2:
        raise FitError(
            f"temperature model for unit {unit!r}: data at {n_temps} temperature(s) only; "
            "a model needs calibrations at two or more temperatures (the calibration stays valid)"
        )
    fits: dict[tuple[str, str, str, str], PolyFit] = {}
    hyst: dict[tuple[str, str, str], float] = {}
    uoms: dict[tuple[str, str, str], str] = {}
    skipped: list[tuple[str, str, str, str]] = []
    keys = (
        df.select("sensor", "method", "parameter").unique().sort(["sensor", "method", "parameter"])
    )
    for sensor, method, parameter in keys.iter_rows():
        g = df.filter(
            (pl.col("sensor") == sensor)
            & (pl.col("method") == method)
            & (pl.col("parameter") == parameter)
        ).sort("temp_c")
        uoms[(sensor, method, parameter)] = g["uom"][0] or ""
        se_col = g["se"].to_numpy() if g["se"].null_count() == 0 else None
        try:
            fits[(sensor, method, parameter, "all")] = fit_polynomial(
                g["temp_c"].to_numpy(),
                g["value"].to_numpy(),
                se=se_col,
                t_ref=t_ref,
                max_order=max_order,
            )
        except FitError as exc:
            skipped.append((sensor, method, parameter, str(exc)))
            continue
        by_dir: dict[str, PolyFit] = {}
        for direction in ("heating", "cooling"):
            d = g.filter(pl.col("direction") == direction)
            if d.height == 0:
                continue
            d_se = d["se"].to_numpy() if d["se"].null_count() == 0 else None
            try:
                by_dir[direction] = fit_polynomial(
                    d["temp_c"].to_numpy(),
                    d["value"].to_numpy(),
                    se=d_se,
                    t_ref=t_ref,
                    max_order=max_order,
                )
            except FitError:
                continue
            fits[(sensor, method, parameter, direction)] = by_dir[direction]
        if len(by_dir) == 2:
            h = _hysteresis(by_dir["heating"], by_dir["cooling"])
            if h is not None:
                hyst[(sensor, method, parameter)] = h
    if not fits:
        raise FitError(
            f"temperature model for unit {unit!r}: no coefficient has enough points; "
            + "; ".join(f"{s}/{p}: {r}" for s, _m, p, r in skipped[:3])
        )
    return ThermalModel(unit=unit, fits=fits, hysteresis=hyst, uom=uoms, skipped=tuple(skipped))


def ramp_points(
    samples: pl.DataFrame,
    *,
    window_s: float = 10.0,
    channels: Sequence[str] = ("acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z"),
    min_slope_c_per_s: float = 1e-4,
) -> pl.DataFrame:
    """Windowed means of a static recording during a temperature ramp.

    The unit stays in one pose while the temperature changes, so each channel's mean drifts with
    its bias (and, on axes that see gravity, its scale); as in autopilot thermal calibrations, the
    raw output drift per axis is what is modelled (the constant gravity component goes into the
    polynomial's constant term). The direction of each window (``heating``/``cooling``) comes from
    the sign of the temperature slope; windows with ``|dT/dt| < min_slope_c_per_s`` are ``None``.

    Returns a long frame ``sensor, method ("ramp"), parameter (channel), value, se, temp_c,
    direction`` with one row per (window, channel); ``se`` is the window's standard error of the
    mean assuming independent samples within a window (use windows longer than the noise
    correlation time).
    """
    if samples.height == 0 or "temp_c" not in samples.columns:
        raise FitError("temperature ramp: no samples with a temp_c column")
    if samples["temp_c"].null_count() == samples.height:
        raise FitError("temperature ramp: the recording has no temperature values")
    frame = samples.with_columns((pl.col("t") // window_s).cast(pl.Int64).alias("_w"))
    agg = (
        frame.group_by("_w")
        .agg(
            [
                pl.col("temp_c").mean().alias("temp_c"),
                pl.col("t").mean().alias("t"),
                pl.len().alias("n"),
            ]
            + [pl.col(c).mean().alias(f"m_{c}") for c in channels]
            + [pl.col(c).std().alias(f"s_{c}") for c in channels]
        )
        .sort("_w")
    )
    temp = agg["temp_c"].to_numpy()
    tt = agg["t"].to_numpy()
    slope = np.gradient(temp, tt) if temp.size > 1 else np.zeros_like(temp)
    direction = np.where(
        slope > min_slope_c_per_s, "heating", np.where(slope < -min_slope_c_per_s, "cooling", "")
    )
    n = agg["n"].to_numpy().astype(np.float64)
    rows: list[pl.DataFrame] = []
    for c in channels:
        rows.append(
            pl.DataFrame(
                {
                    "sensor": [c[:3]] * agg.height,
                    "method": ["ramp"] * agg.height,
                    "parameter": [c] * agg.height,
                    "value": agg[f"m_{c}"].to_numpy(),
                    "se": agg[f"s_{c}"].to_numpy() / np.sqrt(n),
                    "temp_c": temp,
                    "direction": [d or None for d in direction.tolist()],
                },
                schema={
                    "sensor": pl.String,
                    "method": pl.String,
                    "parameter": pl.String,
                    "value": pl.Float64,
                    "se": pl.Float64,
                    "temp_c": pl.Float64,
                    "direction": pl.String,
                },
            )
        )
    return pl.concat(rows)


def models_from_frame(frame: pl.DataFrame) -> dict[str, ThermalModel]:
    """Rebuild per-unit :class:`ThermalModel` objects from a :data:`THERMAL` table."""
    models: dict[str, ThermalModel] = {}
    for (unit,), g in frame.sort("unit").group_by("unit", maintain_order=True):
        fits: dict[tuple[str, str, str, str], PolyFit] = {}
        hyst: dict[tuple[str, str, str], float] = {}
        uom: dict[tuple[str, str, str], str] = {}
        for r in g.iter_rows(named=True):
            n = int(r["order"]) + 1
            flat = list(r["coef_cov"])
            key3 = (str(r["sensor"]), str(r["method"]), str(r["parameter"]))
            fits[(*key3, str(r["direction"]))] = PolyFit(
                order=n - 1,
                t_ref=float(r["t_ref_c"]),
                coef=tuple(r["coef"]),
                coef_se=tuple(r["coef_se"]),
                cov=tuple(tuple(flat[i * n : (i + 1) * n]) for i in range(n)),
                t_min=float(r["t_min_c"]),
                t_max=float(r["t_max_c"]),
                n_points=int(r["n_points"]),
                residual_rms=float(r["residual_rms"]),
                raw_rms=float(r["raw_rms"]),
                bic=(),
            )
            if r["hysteresis"] is not None:
                hyst[key3] = float(r["hysteresis"])
            uom[key3] = str(r["uom"])
        models[str(unit)] = ThermalModel(unit=str(unit), fits=fits, hysteresis=hyst, uom=uom)
    return models


def ramp_segment_points(segments: pl.DataFrame, *, min_slope_c_per_s: float = 1e-4) -> pl.DataFrame:
    """Per-axis raw conversion points from the static poses of a temperature-ramp session.

    While the chamber ramps, the unit is turned through the six up/down poses again and again
    (protocol ``thermal_ramp``). Each accelerometer axis pointing up then down at nearly the
    same temperature gives, from the two raw segment means ``u`` and ``d`` (Eq. 9 with
    ``g sin(theta) = +-1 g``), its per-axis bias ``b_raw = (u + d) / 2`` and scale
    ``S_f = (u - d) / 2`` (raw units per g) at the pair's mean temperature; every still pose gives
    each gyro's raw output at rest, its per-axis bias ``b_raw``. Pairs are consecutive poses of
    one axis in time order; the direction (``heating``/``cooling``) is the sign of the
    temperature change across the session at that point.

    Parameters
    ----------
    segments
        SEGMENTS rows of one ramp session (accepted static rows with ``cmd_g*`` are used).

    Returns
    -------
    A frame ``sensor, method ("ramp"), parameter, value, se, temp_c, direction, uom`` for
    :func:`fit_thermal_model`.
    """
    seg = segments.filter(
        pl.col("rejected").is_null() & (pl.col("kind") == "static") & pl.col("temp_c").is_not_null()
    ).sort("t_start")
    out_schema = {
        "sensor": pl.String,
        "method": pl.String,
        "parameter": pl.String,
        "value": pl.Float64,
        "se": pl.Float64,
        "temp_c": pl.Float64,
        "direction": pl.String,
        "uom": pl.String,
    }
    if seg.height == 0:
        return pl.DataFrame(schema=out_schema)
    t_mid = ((seg["t_start"] + seg["t_end"]) / 2).to_numpy()
    temp = seg["temp_c"].to_numpy()
    slope = np.gradient(temp, t_mid) if temp.size > 1 else np.zeros_like(temp)

    def direction(k: float) -> str | None:
        return (
            "heating" if k > min_slope_c_per_s else ("cooling" if k < -min_slope_c_per_s else None)
        )

    rows: list[dict[str, object]] = []
    for a in "xyz":
        n_eff = seg["n_eff_gyr"].to_numpy() if "n_eff_gyr" in seg.columns else None
        g_mean = seg[f"mean_gyr_{a}"].to_numpy()
        g_se = seg[f"std_gyr_{a}"].to_numpy() / np.sqrt(
            n_eff if n_eff is not None else seg["n"].to_numpy()
        )
        for j in range(seg.height):
            rows.append(
                {"sensor": "gyr", "method": "ramp", "parameter": f"b_raw_{a}", "value": float(g_mean[j]),
                 "se": float(g_se[j]), "temp_c": float(temp[j]), "direction": direction(slope[j]), "uom": ""}
            )  # fmt: skip
        cmd = (
            seg[f"cmd_g{a}"].to_numpy()
            if f"cmd_g{a}" in seg.columns
            else np.full(seg.height, np.nan)
        )
        on_axis = np.flatnonzero(np.abs(np.nan_to_num(cmd)) > 0.9)
        mean = seg[f"mean_acc_{a}"].to_numpy()
        n_eff_a = seg["n_eff_acc"].to_numpy() if "n_eff_acc" in seg.columns else seg["n"].to_numpy()
        se = seg[f"std_acc_{a}"].to_numpy() / np.sqrt(n_eff_a)
        k = 0
        while k + 1 < on_axis.size:
            p, q = on_axis[k], on_axis[k + 1]
            if np.sign(cmd[p]) == np.sign(cmd[q]):
                k += 1
                continue
            up, down = (p, q) if cmd[p] > 0 else (q, p)
            t_pair = 0.5 * (temp[p] + temp[q])
            pair_se = 0.5 * float(np.hypot(se[p], se[q]))
            d = direction(0.5 * (slope[p] + slope[q]))
            for name, value in (
                (f"b_raw_{a}", 0.5 * (mean[up] + mean[down])),  # Eq. (9) at +-1 g
                (f"S_f_{a}", 0.5 * (mean[up] - mean[down])),
            ):
                rows.append(
                    {"sensor": "acc", "method": "ramp", "parameter": name, "value": float(value),
                     "se": pair_se, "temp_c": float(t_pair), "direction": d, "uom": ""}
                )  # fmt: skip
            k += 2
    return pl.DataFrame(rows, schema=out_schema)
