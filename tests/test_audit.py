"""Fleet registry and drift audit."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from strapcal.audit import AuditParams, audit_fleet, build_registry, flagged_units, query_registry
from strapcal.errors import InputError
from strapcal.schemas import COEFFICIENTS, SESSIONS
from strapcal.thermal import fit_thermal_model

SE = 0.002


def _fleet(
    rng: np.random.Generator,
    *,
    n_units: int,
    n_sessions: int,
    jump_unit: str | None = None,
    jump: float = 0.0,
) -> tuple[pl.DataFrame, pl.DataFrame]:
    coef_rows, sess_rows = [], []
    for u in range(n_units):
        unit = f"u{u:03d}"
        base = rng.normal(0.05, 0.01)
        for s in range(n_sessions):
            session = f"s{s}"
            value = base + rng.normal(0.0, SE)
            if unit == jump_unit and s == n_sessions - 1:
                value += jump
            coef_rows.append(
                {
                    "unit": unit,
                    "session": session,
                    "sensor": "acc",
                    "method": "triad_lm",
                    "parameter": "b_x",
                    "value": value,
                    "se": SE,
                    "uom": "m/s^2",
                    "observable": True,
                    "temp_c": 25.0,
                }
            )
            sess_rows.append(
                {
                    "unit": unit,
                    "session": session,
                    "date": f"2026-0{s + 1}-01",
                    "sensor_model": "adxl202_adxrs150",
                    "acc_raw_unit": "duty_cycle",
                    "gyr_raw_unit": "V",
                    "sample_rate_hz": 200.0,
                    "protocol": "eighteen_position",
                    "protocol_yaml": "",
                    "temperature_setpoint_c": 25.0,
                    "operator": None,
                    "notes": None,
                    "source_hash": f"h{u}{s}",
                }
            )
    return pl.DataFrame(coef_rows, schema=COEFFICIENTS), pl.DataFrame(sess_rows, schema=SESSIONS)


def test_registry_joins_dates_and_hashes_and_queries() -> None:
    coef, sess = _fleet(np.random.default_rng(1), n_units=3, n_sessions=2)
    reg = build_registry({"fit.acc_triad": coef}, sess)
    assert reg.height == 6
    assert reg.filter(pl.col("unit") == "u001")["date"].to_list() == ["2026-01-01", "2026-02-01"]
    assert set(reg["source"].unique()) == {"fit.acc_triad"}
    assert query_registry(reg, unit="u002", since="2026-02-01").height == 1


def test_registry_refuses_contradicting_rows_naming_both_sources() -> None:
    coef, sess = _fleet(np.random.default_rng(1), n_units=1, n_sessions=1)
    with pytest.raises(InputError, match="from fit.a and fit.b"):
        build_registry({"fit.a": coef, "fit.b": coef}, sess)


def test_a_bias_jump_is_flagged_and_a_quiet_fleet_is_not() -> None:
    rng = np.random.default_rng(3)
    coef, sess = _fleet(rng, n_units=60, n_sessions=6, jump_unit="u007", jump=5 * SE)
    audit = audit_fleet(build_registry({"fit.acc_triad": coef}, sess))
    assert flagged_units(audit, checks=("history",)) == ["u007"]
    row = audit.filter((pl.col("unit") == "u007") & (pl.col("check") == "history"))
    assert "earlier session" in row["reason"][0]


def test_false_alarm_rate_on_a_fleet_without_drift() -> None:
    rng = np.random.default_rng(11)
    coef, sess = _fleet(rng, n_units=1000, n_sessions=5)
    audit = audit_fleet(build_registry({"fit.acc_triad": coef}, sess))
    hist = audit.filter(pl.col("check") == "history")
    assert hist.height == 1000
    rate = hist["flagged"].mean()
    assert rate is not None and rate <= 0.02  # nominal 1 %; the benchmark measures it precisely


def test_absolute_limits_and_fleet_outliers() -> None:
    rng = np.random.default_rng(5)
    coef, sess = _fleet(rng, n_units=30, n_sessions=1)
    coef = coef.with_columns(
        pl.when(pl.col("unit") == "u004")
        .then(pl.lit(0.5))
        .otherwise(pl.col("value"))
        .alias("value")
    )
    audit = audit_fleet(
        build_registry({"fit.acc_triad": coef}, sess), params=AuditParams(abs_limits={"b_x": 0.2})
    )
    assert flagged_units(audit, checks=("limit",)) == ["u004"]
    assert flagged_units(audit, checks=("fleet",)) == ["u004"]


def test_check_against_the_units_own_temperature_model() -> None:
    temps = [0.0, 20.0, 40.0, 60.0]
    hist = pl.DataFrame(
        {
            "sensor": ["acc"] * 4,
            "method": ["triad_lm"] * 4,
            "parameter": ["b_x"] * 4,
            "value": [0.1 + 0.001 * (t - 25.0) for t in temps],
            "se": [SE] * 4,
            "temp_c": temps,
        }
    )
    model = fit_thermal_model(hist, unit="u000")
    coef, sess = _fleet(np.random.default_rng(2), n_units=1, n_sessions=1)
    coef = coef.with_columns(
        pl.lit(0.1 + 0.001 * 5.0 + 10 * SE).alias("value"), pl.lit(30.0).alias("temp_c")
    )
    audit = audit_fleet(build_registry({"fit.acc_triad": coef}, sess), thermal={"u000": model})
    row = audit.filter(pl.col("check") == "thermal")
    assert row.height == 1 and row["flagged"][0]
    assert row["reference"][0] == pytest.approx(0.105, abs=1e-9)
