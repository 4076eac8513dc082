"""The fleet report: every coefficient's distribution across units, outliers, drift audit, links.

Each unit contributes its latest session's value (by session date, then session id) of each
(sensor, method, parameter). Outliers are flagged by the robust z-score (Iglewicz & Hoaglin)::

    z_i = 0.6745 (x_i - median(x)) / MAD,    MAD = median |x_i - median(x)|

with ``|z| > 3.5`` (``ReportParams.outlier_z``) flagged; where MAD is 0 the mean absolute
deviation scaled by 1.2533 replaces ``MAD / 0.6745``. When an ``audit`` table (the drift audit)
is given, its flagged rows are the outliers and its rows are listed; otherwise the report says the
audit is absent and computes the outliers itself. An audit table with the per-unit decision
(``unit_drift``, see :mod:`strapcal.audit`) also gives each unit's drift verdict: a column of the
units table and a verdict table in the audit section.

The unit certificates are linked by relative ``<unit>.html`` hrefs (both reports live in
``reports/``). Everything is computed column-wise over all units at once.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any
from urllib.parse import quote

import numpy as np
import polars as pl
from numpy.typing import ArrayLike, NDArray

from strapcal.models import ACC_PARAMS, GYR_PARAMS
from strapcal.report._common import (
    COEFFICIENT_ROLES,
    fmt,
    prepare_inputs,
    present,
    render_template,
    versions,
)
from strapcal.report.checks import check_coefficients, check_residuals
from strapcal.report.params import ReportParams
from strapcal.report.svg import strip_histogram
from strapcal.schemas import COEFFICIENTS

__all__ = ["FLEET_INPUTS", "render_fleet_report", "robust_z"]

#: Every input role the fleet report reads.
FLEET_INPUTS = (
    "sessions",
    *[r for r in COEFFICIENT_ROLES if r != "truth"],
    "registry",
    "acc_residuals",
    "gyr_residuals",
    "audit",
    "failures",
)

_MAD_TO_Z = 0.6745
_MEANAD_TO_Z = 1.253314


def robust_z(values: ArrayLike) -> NDArray[np.float64]:
    """Robust z-scores via median and MAD (mean absolute deviation where MAD is 0).

    >>> robust_z([1.0, 2.0, 3.0, 4.0, 100.0]).round(2).tolist()
    [-1.35, -0.67, 0.0, 0.67, 65.43]
    """
    x = np.asarray(values, dtype=np.float64)
    med = np.median(x)
    dev = x - med
    mad = np.median(np.abs(dev))
    if mad > 0:
        return _MAD_TO_Z * dev / mad
    mean_ad = np.mean(np.abs(dev))
    if mean_ad > 0:
        return dev / (_MEANAD_TO_Z * mean_ad)
    return np.zeros_like(x)


def _robust_z_expr(col: str, over: list[str]) -> pl.Expr:
    dev = pl.col(col) - pl.col(col).median().over(over)
    mad = dev.abs().median().over(over)
    mean_ad = dev.abs().mean().over(over)
    return (
        pl.when(mad > 0)
        .then(_MAD_TO_Z * dev / mad)
        .when(mean_ad > 0)
        .then(dev / (_MEANAD_TO_Z * mean_ad))
        .otherwise(0.0)
    )


def _param_rank(sensor: str, parameter: str) -> int:
    names = ACC_PARAMS if sensor == "acc" else GYR_PARAMS
    if parameter in names:
        return names.index(parameter)
    return 100


def _latest(coefs: pl.DataFrame, sessions: pl.DataFrame | None) -> pl.DataFrame:
    if sessions is not None and sessions.height:
        dates = sessions.select(["unit", "session", pl.col("date").cast(pl.String)])
        coefs = coefs.join(dates, on=["unit", "session"], how="left")
    else:
        coefs = coefs.with_columns(pl.lit(None, dtype=pl.String).alias("date"))
    return (
        coefs.sort(["unit", "sensor", "method", "parameter", "date", "session"], nulls_last=False)
        .group_by(["unit", "sensor", "method", "parameter"], maintain_order=True)
        .last()
    )


def render_fleet_report(
    *,
    units: Sequence[str],
    inputs: Mapping[str, pl.DataFrame | bytes | None],
    params: ReportParams,
) -> bytes:
    """Render the fleet report as self-contained HTML (UTF-8 bytes).

    Parameters
    ----------
    units
        The project's unit ids (every one is listed and linked, with or without data).
    inputs
        Stacked per-unit tables by role (see :data:`FLEET_INPUTS`); any may be absent.
    params
        Limits (for each unit's verdict), title, certified method, outlier threshold, provenance.
    """
    frames, states = prepare_inputs(inputs, roles=FLEET_INPUTS, unit=None)
    parts = [
        p.select(list(COEFFICIENTS))
        for p in present(
            frames, tuple(r for r in FLEET_INPUTS if r.endswith("_coefficients") or r == "registry")
        )
    ]
    coefs = (
        pl.concat(parts).filter(pl.col("method") != "truth")
        if parts
        else pl.DataFrame(schema=COEFFICIENTS)
    )
    coefs = (
        coefs.sort(
            ["unit", "session", "sensor", "method", "parameter", "value", "se"], nulls_last=True
        )
        .unique(
            subset=["unit", "session", "sensor", "method", "parameter"],
            keep="first",
            maintain_order=True,
        )
        .sort(["unit", "session", "sensor", "method", "parameter"])
    )
    sessions = frames.get("sessions")
    all_units = sorted(
        set(units)
        | set(coefs["unit"].to_list())
        | (set(sessions["unit"].to_list()) if sessions is not None else set())
    )
    latest = _latest(coefs, sessions)
    obs = latest.filter(pl.col("value").is_not_null() & pl.col("observable").fill_null(True))
    obs = obs.filter(pl.col("value").is_finite())
    key = ["sensor", "method", "parameter"]
    obs = obs.with_columns(_robust_z_expr("value", key).alias("z"))
    obs = obs.with_columns((pl.col("z").abs() > params.outlier_z).alias("flagged"))
    stats = obs.group_by(key).agg(
        pl.len().alias("n"),
        pl.col("value").median().alias("median"),
        (pl.col("value") - pl.col("value").median()).abs().median().alias("mad"),
        pl.col("value").mean().alias("mean"),
        pl.col("value").std().alias("std"),
        pl.col("value").min().alias("min"),
        pl.col("value").max().alias("max"),
        pl.col("flagged").sum().alias("n_flagged"),
        pl.col("uom").first().alias("uom"),
    )
    n_unobs = (
        latest.filter(pl.col("value").is_null() | ~pl.col("observable").fill_null(True))
        .group_by(key)
        .agg(pl.len().alias("n_unobs"))
    )
    stats = stats.join(n_unobs, on=key, how="left").with_columns(pl.col("n_unobs").fill_null(0))
    stat_rows = sorted(
        stats.to_dicts(),
        key=lambda r: (
            r["sensor"],
            r["method"],
            _param_rank(r["sensor"], r["parameter"]),
            r["parameter"],
        ),
    )
    # distributions
    dists = []
    by_key = obs.sort(["sensor", "method", "parameter", "unit"]).partition_by(
        key, as_dict=True, maintain_order=True
    )
    for s in stat_rows:
        grp = by_key[(s["sensor"], s["method"], s["parameter"])]
        svg = strip_histogram(
            values=grp["value"].to_numpy(),
            flagged=grp["flagged"].to_numpy(),
            labels=[f"{u}: z = {z:+.1f}" for u, z in zip(grp["unit"], grp["z"], strict=True)]
            if s["n_flagged"]
            else (),
            xlabel=f"{s['parameter']} ({s['uom'] or ''})",
            title=f"{s['sensor']} {s['method']} {s['parameter']}",
            width=540,
        )
        dists.append({"stats": s, "svg": svg})
    # outliers: the audit's flags, or robust z computed here
    audit = frames.get("audit")
    audit_rows: list[dict[str, Any]] = []
    if audit is not None and audit.height:
        audit_sorted = audit.sort(
            ["flagged", "unit", "parameter", "value", "z", "reason"],
            descending=[True, False, False, False, False, False],
            nulls_last=True,
        )
        audit_rows = audit_sorted.to_dicts()
        for r in audit_rows:
            r["what"] = " ".join(
                str(r[c]) for c in ("sensor", "method", "parameter", "check") if r.get(c)
            )
        outliers = [
            {
                "unit": r["unit"],
                "what": r["what"],
                "value": r["value"],
                "z": r["z"],
                "reason": r["reason"] or "flagged by the drift audit",
            }
            for r in audit_rows
            if r["flagged"]
        ]
        outlier_source = "the drift audit (its flagged rows)"
    else:
        flagged = obs.filter(pl.col("flagged")).sort(["sensor", "method", "parameter", "unit"])
        med = stats.select([*key, "median", "mad"])
        flagged = flagged.join(med, on=key, how="left")
        outliers = [
            {
                "unit": r["unit"],
                "what": f"{r['sensor']} {r['method']} {r['parameter']}",
                "value": r["value"],
                "z": r["z"],
                "reason": f"robust z = {r['z']:+.2f} (median {fmt(r['median'])}, MAD "
                f"{fmt(r['mad'], 3)}), |z| > {fmt(params.outlier_z)}",
            }
            for r in flagged.iter_rows(named=True)
        ]
        outlier_source = (
            f"robust z-scores computed here (median/MAD, |z| > {fmt(params.outlier_z)}), "
            "over each unit's latest session"
        )
    drift_rows: list[dict[str, Any]] = []
    drift_of: dict[str, str] = {}
    if audit is not None and audit.height and "unit_drift" in audit.columns:
        from strapcal.audit import unit_verdicts

        for v in unit_verdicts(audit).iter_rows(named=True):
            v["href"] = quote(str(v["unit"]), safe="") + ".html"
            drift_rows.append(v)
            drift_of[v["unit"]] = (
                "drift" if v["drift"] else ("no drift" if v["n_families"] else "not tested")
            )
    drift_alpha = drift_rows[0]["alpha"] if drift_rows else None
    audit_state = states["audit"]
    audit_reason = (
        ""
        if audit_rows
        else (
            "No drift audit: the audit input is absent (no audit stage in this pipeline)."
            if audit_state.status == "absent"
            else f"No drift audit: the audit input {audit_state.reason}."
        )
    )
    # per-unit verdicts
    checks = check_coefficients(coefs, limits=params.limits, method=params.method)
    res_parts = present(frames, ("acc_residuals", "gyr_residuals"))
    if res_parts:
        checks = pl.concat(
            [
                checks,
                check_residuals(pl.concat(res_parts), limits=params.limits, method=params.method),
            ]
        )
    n_fail = dict(
        checks.filter(pl.col("status") == "fail").group_by("unit").agg(pl.len()).iter_rows()
    )
    failures = frames.get("failures")
    fail_rows = failures.sort(["unit", "stage", "error"]).to_dicts() if failures is not None else []
    failed_units: dict[str, list[str]] = {}
    fleet_failures: list[dict[str, str]] = []  # collect stages (registry, audit, ...): no unit
    for f in fail_rows:
        if f["unit"]:
            failed_units.setdefault(f["unit"], []).append(f"{f['stage']}: {f['error']}")
        else:
            fleet_failures.append({"stage": str(f["stage"]), "error": str(f["error"])})
    have_coefs = set(coefs["unit"].to_list())
    n_sessions: dict[str, int] = {}
    last_date: dict[str, str] = {}
    if sessions is not None:
        for r in sessions.sort(["unit", "date", "session"]).iter_rows(named=True):
            n_sessions[r["unit"]] = n_sessions.get(r["unit"], 0) + 1
            last_date[r["unit"]] = str(r["date"])
    n_out: dict[str, int] = {}
    for o in outliers:
        o["href"] = quote(str(o["unit"]), safe="") + ".html"
        n_out[o["unit"]] = n_out.get(o["unit"], 0) + 1
    unit_rows = []
    for u in all_units:
        why = []
        if u not in have_coefs:
            why.append("no coefficients")
        if n_fail.get(u):
            why.append(f"{n_fail[u]} limit check(s) failed")
        why += [f"stage {w}" for w in failed_units.get(u, [])]
        unit_rows.append(
            {
                "unit": u,
                "href": quote(u, safe="") + ".html",
                "sessions": n_sessions.get(u, 0),
                "date": last_date.get(u, "-"),
                "passed": not why,
                "why": "; ".join(why),
                "outliers": n_out.get(u, 0),
                "drift": drift_of.get(u, "-"),
            }
        )
    context = {
        "title": params.title,
        "n_units": len(all_units),
        "n_pass": sum(1 for r in unit_rows if r["passed"]),
        "units": unit_rows,
        "distributions": dists,
        "outliers": outliers,
        "outlier_source": outlier_source,
        "audit_rows": audit_rows,
        "audit_reason": audit_reason,
        "fleet_failures": fleet_failures,
        "drift_rows": drift_rows,
        "drift_alpha": drift_alpha,
        "n_drift": sum(1 for v in drift_rows if v["drift"]),
        "lock_hash": params.lock_hash,
        "lock_entry": params.instance,
        "lock_key": params.key,
        "versions": versions(params.versions),
        "method": params.method,
        "inputs": [states[r] for r in FLEET_INPUTS if states[r].status != "absent"],
    }
    return render_template("fleet.html.j2", context)
