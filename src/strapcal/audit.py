"""The fleet registry and the drift audit.

Registry
    One long table of every calibration of every unit: ``unit, session, date, temp_c, sensor,
    method, parameter, value, se, uom, source_hash, source`` (:data:`REGISTRY`). Built from the
    coefficient tables of the fit stages and the session metadata. Two rows for the same
    ``(unit, session, sensor, method, parameter)`` contradict each other and are refused, naming
    both sources.

Audit
    Per unit and coefficient (sensor, method, parameter), the latest calibration (by date, then
    session id) is compared with

    - its own history at the same temperature: the ``m`` earlier sessions whose calibration
      temperature is within ``history_temp_tol_c`` of the latest one (temperature dependence is
      the temperature model's business, not drift),
      ``z = (latest - mean(history)) / sqrt(se_latest^2 + s_hist^2 / m)``, where ``s_hist`` is the
      larger of the history's scatter and its stated errors;
    - its own temperature model at the latest session's temperature, when a model exists:
      ``z = (latest - model(T)) / sqrt(se_latest^2 + se_model(T)^2)``;

    flagged beyond ``k`` sigma or beyond an absolute limit per parameter. Per fleet, each
    parameter's latest values get robust z-scores ``0.6745 (x - median) / MAD``; units beyond
    ``robust_k`` are outliers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import polars as pl

from strapcal.errors import InputError
from strapcal.thermal import ThermalModel

__all__ = [
    "AUDIT",
    "REGISTRY",
    "AuditParams",
    "audit_fleet",
    "build_registry",
    "flagged_units",
    "query_registry",
]

REGISTRY: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "date": pl.String(),
    "temp_c": pl.Float64(),
    "sensor": pl.String(),
    "method": pl.String(),
    "parameter": pl.String(),
    "value": pl.Float64(),
    "se": pl.Float64(),
    "uom": pl.String(),
    "source_hash": pl.String(),
    "source": pl.String(),
}

AUDIT: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "sensor": pl.String(),
    "method": pl.String(),
    "parameter": pl.String(),
    "check": pl.String(),  # "history" | "thermal" | "limit" | "fleet"
    "value": pl.Float64(),
    "reference": pl.Float64(),
    "z": pl.Float64(),
    "flagged": pl.Boolean(),
    "reason": pl.String(),
}


def build_registry(
    coefficients: Mapping[str, pl.DataFrame], sessions: pl.DataFrame
) -> pl.DataFrame:
    """Stack coefficient tables (by source name) with session date, temperature and hash.

    Parameters
    ----------
    coefficients
        Source name (e.g. ``"fit.acc_triad"``) to a COEFFICIENTS frame.
    sessions
        SESSIONS frame(s) of the units (date, source_hash).

    Raises
    ------
    InputError
        When two rows describe the same (unit, session, sensor, method, parameter).
    """
    parts = []
    for source, frame in sorted(coefficients.items()):
        if frame.height == 0:
            continue
        parts.append(
            frame.select(
                "unit", "session", "sensor", "method", "parameter", "value", "se", "uom", "temp_c"
            ).with_columns(pl.lit(source).alias("source"))
        )
    if not parts:
        return pl.DataFrame(schema=REGISTRY)
    rows = pl.concat(parts)
    dup = (
        rows.group_by("unit", "session", "sensor", "method", "parameter")
        .agg(pl.col("source").sort().alias("sources"), pl.len().alias("n"))
        .filter(pl.col("n") > 1)
        .sort("unit", "session", "sensor", "method", "parameter")
    )
    if dup.height:
        d = dup.row(0, named=True)
        raise InputError(
            f"registry: unit {d['unit']!r} session {d['session']!r} {d['sensor']} {d['method']} "
            f"{d['parameter']} appears {d['n']} times, from {' and '.join(d['sources'])}; "
            "each calibration may come from one source only"
        )
    meta = sessions.select("unit", "session", "date", "source_hash").unique(["unit", "session"])
    out = rows.join(meta, on=["unit", "session"], how="left")
    return (
        out.select(list(REGISTRY))
        .cast(pl.Schema(REGISTRY))
        .sort("unit", "date", "session", "sensor", "method", "parameter")
    )


def query_registry(
    registry: pl.DataFrame,
    *,
    unit: str | None = None,
    parameter: str | None = None,
    since: str | None = None,
    method: str | None = None,
) -> pl.DataFrame:
    """Rows of ``registry`` matching every given filter (``since``: ISO date, inclusive)."""
    expr = pl.lit(True)
    if unit is not None:
        expr &= pl.col("unit") == unit
    if parameter is not None:
        expr &= pl.col("parameter") == parameter
    if method is not None:
        expr &= pl.col("method") == method
    if since is not None:
        expr &= pl.col("date") >= since
    return registry.filter(expr)


@dataclass(frozen=True)
class AuditParams:
    """Thresholds of the drift audit.

    ``k``: sigma threshold of the history and thermal checks (default 2.576: a 1 % two-sided
    false-alarm rate per check on a unit that has not drifted); ``robust_k``: robust z threshold
    of the fleet check; ``abs_limits``: parameter name to the largest allowed ``|value|``;
    ``methods``: which coefficient methods to audit; ``history_temp_tol_c``: earlier sessions
    count as history only when calibrated within this many degrees of the latest one.
    """

    k: float = 2.576
    robust_k: float = 3.5
    abs_limits: Mapping[str, float] = field(default_factory=dict)
    methods: tuple[str, ...] = ("triad_lm", "axis_linear")
    history_temp_tol_c: float = 2.0

    def __post_init__(self) -> None:
        if not self.k > 0 or not self.robust_k > 0:
            raise ValueError("audit thresholds k and robust_k must be positive")
        if not self.history_temp_tol_c >= 0:
            raise ValueError("history_temp_tol_c must be non-negative")


def _row(
    latest: Mapping[str, object],
    check: str,
    reference: float | None,
    z: float | None,
    flagged: bool,
    reason: str,
) -> dict[str, object]:
    return {
        "unit": latest["unit"],
        "session": latest["session"],
        "sensor": latest["sensor"],
        "method": latest["method"],
        "parameter": latest["parameter"],
        "check": check,
        "value": latest["value"],
        "reference": reference,
        "z": z,
        "flagged": flagged,
        "reason": reason,
    }


def audit_fleet(
    registry: pl.DataFrame,
    *,
    params: AuditParams | None = None,
    thermal: Mapping[str, ThermalModel] | None = None,
    temp_c: float | None = None,
) -> pl.DataFrame:
    """Audit every unit's latest calibration (see module docstring); rows in :data:`AUDIT`.

    ``temp_c``: the temperature at which each unit's own temperature model is evaluated (e.g.
    today's operating temperature); by default the temperature of the latest calibration.
    """
    p = params or AuditParams()
    reg = registry.filter(pl.col("method").is_in(list(p.methods)) & pl.col("value").is_not_null())
    if reg.height == 0:
        return pl.DataFrame(schema=AUDIT)
    by = ["unit", "sensor", "method", "parameter"]
    ranked = reg.sort(*by, "date", "session").with_columns(
        (pl.int_range(pl.len()).over(by) == pl.len().over(by) - 1).alias("_latest")
    )
    latest = ranked.filter(pl.col("_latest")).drop("_latest")
    history = (
        ranked.filter(~pl.col("_latest"))
        .drop("_latest")
        .join(latest.select(*by, pl.col("temp_c").alias("_t_latest")), on=by, how="left")
        .filter(
            (pl.col("temp_c").is_null() & pl.col("_t_latest").is_null())
            | ((pl.col("temp_c") - pl.col("_t_latest")).abs() <= p.history_temp_tol_c)
        )
    )
    hist_stats = history.group_by("unit", "sensor", "method", "parameter").agg(
        pl.col("value").mean().alias("h_mean"),
        pl.col("value").std().alias("h_std"),
        pl.col("se").mean().alias("h_se"),
        pl.len().alias("h_n"),
    )
    latest = latest.join(hist_stats, on=["unit", "sensor", "method", "parameter"], how="left")
    out: list[dict[str, object]] = []
    for r in latest.sort("unit", "sensor", "method", "parameter").iter_rows(named=True):
        value = float(r["value"])
        se = float(r["se"]) if r["se"] is not None and math.isfinite(r["se"]) else 0.0
        if r["h_n"]:
            m = int(r["h_n"])
            spread = max(
                float(r["h_std"]) if r["h_std"] is not None else 0.0,
                float(r["h_se"]) if r["h_se"] is not None else 0.0,
            )
            denom = math.sqrt(se**2 + spread**2 / m)
            z = (
                (value - float(r["h_mean"])) / denom
                if denom > 0
                else math.inf * np.sign(value - r["h_mean"])
            )
            flagged = abs(z) > p.k
            reason = f"{z:+.1f} sigma from the unit's {m} earlier session(s)" if flagged else ""
            out.append(_row(r, "history", float(r["h_mean"]), float(z), bool(flagged), reason))
        model = (thermal or {}).get(str(r["unit"]))
        key = (str(r["sensor"]), str(r["method"]), str(r["parameter"]), "all")
        at = temp_c if temp_c is not None else r["temp_c"]
        if model is not None and key in model.fits and at is not None:
            ref, ref_se, inside = model.evaluate(
                sensor=key[0], method=key[1], parameter=key[2], temp_c=float(at)
            )
            denom = math.sqrt(se**2 + ref_se**2)
            z = (value - ref) / denom if denom > 0 else 0.0
            flagged = abs(z) > p.k
            reason = ""
            if flagged:
                reason = f"{z:+.1f} sigma from the unit's temperature model at {float(at):.1f} C"
            if not inside:
                reason = (reason + "; " if reason else "") + "temperature outside the model's range"
            out.append(_row(r, "thermal", ref, z, bool(flagged), reason))
        limit = p.abs_limits.get(str(r["parameter"]))
        if limit is not None:
            flagged = abs(value) > limit
            reason = (
                f"|{r['parameter']}| = {abs(value):.4g} exceeds the limit {limit:.4g}"
                if flagged
                else ""
            )
            out.append(_row(r, "limit", limit, None, bool(flagged), reason))
    fleet = latest.group_by("sensor", "method", "parameter").agg(
        pl.col("value").median().alias("f_med"),
        (pl.col("value") - pl.col("value").median()).abs().median().alias("f_mad"),
        pl.col("unit").n_unique().alias("f_n"),
    )
    latest = latest.join(fleet, on=["sensor", "method", "parameter"], how="left")
    for r in latest.sort("unit", "sensor", "method", "parameter").iter_rows(named=True):
        if r["f_n"] < 5 or not r["f_mad"]:
            continue
        z = 0.6745 * (float(r["value"]) - float(r["f_med"])) / float(r["f_mad"])
        flagged = abs(z) > p.robust_k
        reason = f"robust z {z:+.1f} against the fleet's {r['f_n']} units" if flagged else ""
        out.append(_row(r, "fleet", float(r["f_med"]), z, bool(flagged), reason))
    return pl.DataFrame(out, schema=AUDIT) if out else pl.DataFrame(schema=AUDIT)


def flagged_units(
    audit: pl.DataFrame, *, checks: Sequence[str] = ("history", "thermal", "limit")
) -> list[str]:
    """Units with at least one flagged row among ``checks`` (sorted)."""
    return sorted(
        audit.filter(pl.col("flagged") & pl.col("check").is_in(list(checks)))["unit"]
        .unique()
        .to_list()
    )
