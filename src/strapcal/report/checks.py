"""Pass/fail checks of calibration coefficients against configurable limits.

The checks are computed for any number of units at once (one join and a few column
expressions), so the fleet report evaluates a thousand units as fast as the certificate one.

Each check row says what was compared with which limit and why it passed or failed. A parameter
the recording cannot determine is ``not checked`` (with that reason), never compared as a number.
"""

from __future__ import annotations

import polars as pl

from strapcal.report.params import Limits

__all__ = ["CHECKS", "check_coefficients", "check_residuals", "residual_rms"]

#: Columns of a check table.
CHECKS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "sensor": pl.String(),
    "method": pl.String(),
    "parameter": pl.String(),
    "limit_name": pl.String(),
    "value": pl.Float64(),
    "limit": pl.Float64(),
    "uom": pl.String(),
    "status": pl.String(),  # "pass" | "fail" | "not checked"
    "reason": pl.String(),
}

_XYZ = ("x", "y", "z")
_ACC_ANGLES = ("theta_yz", "theta_xy", "theta_zx")
_GYR_ANGLES = ("phi_xz", "phi_yz", "phi_zy", "phi_xy", "phi_yx", "phi_zx")


def _rules(limits: Limits, method: str) -> pl.DataFrame:
    """(sensor, method, parameter) -> (limit name, limit value, kind) for every set limit."""
    rows: list[tuple[str, str, str, str, float, str]] = []

    def add(sensor: str, meth: str, params: tuple[str, ...], name: str, kind: str) -> None:
        value = getattr(limits, name)
        if value is not None:
            rows.extend((sensor, meth, p, name, value, kind) for p in params)

    add("acc", method, tuple(f"b_{a}" for a in _XYZ), "max_abs_bias_acc", "abs_max")
    add("gyr", method, tuple(f"b_{a}" for a in _XYZ), "max_abs_bias_gyr", "abs_max")
    add("acc", method, _ACC_ANGLES, "max_abs_misalignment_rad", "abs_max")
    add("gyr", method, _GYR_ANGLES, "max_abs_misalignment_rad", "abs_max")
    for sensor in ("acc", "gyr"):
        add(sensor, method, tuple(f"dS_{a}" for a in _XYZ), "max_abs_scale_error", "abs_max")
        add(
            sensor,
            "axis_linear",
            tuple(f"nonlinearity_pct_fs_{a}" for a in _XYZ),
            "max_nonlinearity_pct_fs",
            "abs_max",
        )
        add(sensor, "axis_linear", tuple(f"R2_{a}" for a in _XYZ), "min_r2", "min")
    return pl.DataFrame(
        rows,
        schema={
            "sensor": pl.String(),
            "method": pl.String(),
            "parameter": pl.String(),
            "limit_name": pl.String(),
            "limit": pl.Float64(),
            "kind": pl.String(),
        },
        orient="row",
    )


def _num(col: str) -> pl.Expr:
    return pl.col(col).round_sig_figs(6).cast(pl.String)


def check_coefficients(coefficients: pl.DataFrame, *, limits: Limits, method: str) -> pl.DataFrame:
    """Compare every limited coefficient of ``coefficients`` with its limit.

    Parameters
    ----------
    coefficients
        COEFFICIENTS rows (any number of units and sessions).
    limits
        The limits; a ``None`` limit is not checked.
    method
        The certified triad method (limits on biases, angles, scales apply to it; nonlinearity
        and R^2 limits apply to ``axis_linear``).

    Returns
    -------
    polars.DataFrame
        :data:`CHECKS` rows sorted by unit, session, sensor, method, parameter.
    """
    rules = _rules(limits, method)
    if coefficients.height == 0 or rules.height == 0:
        return pl.DataFrame(schema=CHECKS)
    j = coefficients.join(rules, on=["sensor", "method", "parameter"], how="inner")
    unobs = (~pl.col("observable").fill_null(True)) | pl.col("value").is_null()
    bad = (
        pl.when(pl.col("kind") == "min")
        .then(pl.col("value") < pl.col("limit"))
        .otherwise(pl.col("value").abs() > pl.col("limit"))
    )
    status = (
        pl.when(unobs)
        .then(pl.lit("not checked"))
        .when(bad)
        .then(pl.lit("fail"))
        .otherwise(pl.lit("pass"))
    )
    what = pl.concat_str(
        [pl.col("sensor"), pl.lit(" "), pl.col("parameter"), pl.lit(" ("), pl.col("method")],
    )
    j = j.with_columns(status.alias("status"))
    reason = (
        pl.when(pl.col("status") == "not checked")
        .then(pl.concat_str([what, pl.lit("): unobservable from this recording")]))
        .when(pl.col("status") == "fail")
        .then(
            pl.concat_str(
                [
                    what,
                    pl.lit(", session "),
                    pl.col("session"),
                    pl.lit(") = "),
                    _num("value"),
                    pl.lit(" "),
                    pl.col("uom").fill_null(""),
                    pl.when(pl.col("kind") == "min")
                    .then(pl.lit(" is below the limit "))
                    .otherwise(pl.lit(" exceeds the limit |value| <= ")),
                    _num("limit"),
                    pl.lit(" ("),
                    pl.col("limit_name"),
                    pl.lit(")"),
                ]
            )
        )
        .otherwise(pl.concat_str([what, pl.lit(") within the limit "), _num("limit")]))
    )
    out = j.with_columns(reason.alias("reason"))
    return (
        out.select(list(CHECKS))
        .cast(CHECKS)  # type: ignore[arg-type]
        .sort(["unit", "session", "sensor", "method", "parameter"])
    )


def residual_rms(residuals: pl.DataFrame) -> pl.DataFrame:
    """RMS of the triad residuals before and after calibration per (unit, session, sensor,
    method, residual kind), with the number of segments."""
    if "residual_kind" not in residuals.columns:
        residuals = residuals.with_columns(pl.lit(None, dtype=pl.String).alias("residual_kind"))
    keys = ["unit", "session", "sensor", "method", "residual_kind"]
    return (
        residuals.group_by(keys)
        .agg(
            pl.len().alias("n"),
            (pl.col("before").cast(pl.Float64) ** 2).mean().sqrt().alias("rms_before"),
            (pl.col("after").cast(pl.Float64) ** 2).mean().sqrt().alias("rms_after"),
        )
        .sort(keys, nulls_last=True)
    )


def check_residuals(residuals: pl.DataFrame, *, limits: Limits, method: str) -> pl.DataFrame:
    """Compare the RMS residual after calibration of ``method`` with the residual limits."""
    lim = {"acc": limits.max_residual_rms_acc, "gyr": limits.max_residual_rms_gyr}
    uom = {"acc": "m/s^2", "gyr": "deg/s"}
    if residuals.height == 0:
        return pl.DataFrame(schema=CHECKS)
    rms = residual_rms(residuals.filter(pl.col("method") == method))
    rows = []
    for r in rms.iter_rows(named=True):
        limit = lim.get(r["sensor"])
        if limit is None:
            continue
        name = f"max_residual_rms_{r['sensor']}"
        v = r["rms_after"]
        kind = f"{r['residual_kind']} " if r["residual_kind"] else ""
        what = f"{r['sensor']} {kind}residual RMS after calibration ({r['method']}"
        if v is None or v != v:
            status, reason = "not checked", f"{what}): no residuals"
        elif v > limit:
            status = "fail"
            reason = (
                f"{what}, session {r['session']}) = {v:.6g} {uom[r['sensor']]} exceeds the "
                f"limit {limit:.6g} ({name})"
            )
        else:
            status, reason = "pass", f"{what}) within the limit {limit:.6g}"
        rows.append(
            {
                "unit": r["unit"],
                "session": r["session"],
                "sensor": r["sensor"],
                "method": r["method"],
                "parameter": f"rms_after_{r['residual_kind']}" if kind else "rms_after",
                "limit_name": name,
                "value": v,
                "limit": limit,
                "uom": uom.get(r["sensor"], ""),
                "status": status,
                "reason": reason,
            }
        )
    return pl.DataFrame(rows, schema=CHECKS)
