"""Fleet registry and drift audit."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from strapcal.audit import (
    REGISTRY,
    AuditParams,
    audit_fleet,
    build_registry,
    flagged_units,
    query_registry,
    unit_verdicts,
)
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
    assert flagged_units(audit) == ["u007"]
    row = audit.filter((pl.col("unit") == "u007") & (pl.col("check") == "history"))
    assert row["flagged"].to_list() == [True]
    assert "acc triad_lm biases (history): chi2" in row["reason"][0]
    assert "earlier session" in row["reason"][0]


TRIAD = {
    "bias": ("b_x", "b_y", "b_z"),
    "scale": ("dS_x", "dS_y", "dS_z"),
    "misalignment": ("theta_yz", "theta_xy", "theta_zx"),
    "nonlinearity": ("S_nl_x", "S_nl_y", "S_nl_z"),
}


def _triad_registry(
    rng: np.random.Generator,
    *,
    n_units: int,
    n_sessions: int,
    jumps: dict[str, dict[str, float]] | None = None,
) -> pl.DataFrame:
    """REGISTRY of ``n_units`` accelerometer triads (12 parameters, se ``SE``) at 25 C.

    ``jumps``: unit -> parameter -> jump of its latest session, in units of ``SE``.
    """
    params = [p for fam in TRIAD.values() for p in fam]
    n = n_units * n_sessions * len(params)
    unit_i = np.repeat(np.arange(n_units), n_sessions * len(params))
    sess_i = np.tile(np.repeat(np.arange(n_sessions), len(params)), n_units)
    par = np.tile(np.array(params), n_units * n_sessions)
    base = rng.normal(0.0, 0.05, (n_units, len(params)))
    value = base[unit_i, np.tile(np.arange(len(params)), n_units * n_sessions)] + rng.normal(
        0.0, SE, n
    )
    units = np.array([f"u{u:04d}" for u in range(n_units)])[unit_i]
    for unit, moved in (jumps or {}).items():
        for name, size in moved.items():
            hit = (units == unit) & (par == name) & (sess_i == n_sessions - 1)
            value[hit] += size * SE
    return pl.DataFrame(
        {
            "unit": units,
            "session": [f"s{s}" for s in sess_i],
            "date": [f"2026-0{s + 1}-01" for s in sess_i],
            "temp_c": 25.0,
            "sensor": "acc",
            "method": "triad_lm",
            "parameter": par,
            "value": value,
            "se": SE,
            "uom": "",
            "source_hash": "0" * 64,
            "source": "acc_coefficients",
        }
    ).cast(pl.Schema(REGISTRY))


def test_per_unit_false_alarm_rate_on_a_fleet_without_drift() -> None:
    """12 parameters per unit: the per-unit rule keeps the share of flagged quiet units near alpha
    (a per-parameter 1 % test would flag about 11 % of them)."""
    audit = audit_fleet(_triad_registry(np.random.default_rng(11), n_units=600, n_sessions=4))
    hist = audit.filter(pl.col("check") == "history")
    assert hist.height == 600 * 12
    verdicts = unit_verdicts(audit)
    assert verdicts.height == 600 and (verdicts["n_families"] == 4).all()
    rate = len(flagged_units(audit)) / 600
    assert rate == verdicts["drift"].mean()
    # nominal <= 1 %; binomial sd at 1 % of 600 units is 0.4 %: 3 % is far out of reach of luck
    assert rate <= 0.03
    # the per-parameter z are standard: most of them within 1.96 (the rule is not just strict)
    assert 0.9 <= (hist["z"].abs() <= 1.96).mean() <= 0.99  # type: ignore[operator]


def test_a_bias_jump_on_three_axes_is_flagged_with_its_family_named() -> None:
    jumps = {"u0003": {"b_x": 6.0, "b_y": -6.0, "b_z": 6.0}, "u0005": {"dS_y": 12.0}}
    reg = _triad_registry(np.random.default_rng(4), n_units=40, n_sessions=4, jumps=jumps)
    audit = audit_fleet(reg)
    assert flagged_units(audit) == ["u0003", "u0005"]
    rows = audit.filter((pl.col("unit") == "u0003") & (pl.col("check") == "history"))
    flagged = rows.filter(pl.col("flagged"))
    assert set(flagged["parameter"]) == {"b_x", "b_y", "b_z"}
    assert set(flagged["family"]) == {"bias"} and (flagged["family_dof"] == 3).all()
    assert flagged["reason"].str.contains("acc triad_lm biases (history)", literal=True).all()
    assert (rows["unit_drift"]).all() and (rows["n_families"] == 4).all()
    # the quiet families of the drifted unit stay unflagged
    assert not rows.filter(pl.col("family") != "bias")["flagged"].any()
    v = unit_verdicts(audit).filter(pl.col("unit") == "u0003").row(0, named=True)
    assert v["drift"] and v["families"].startswith("acc triad_lm biases (history, p ")
    assert "scale" not in v["families"] and v["unit_p"] <= 0.01
    v5 = unit_verdicts(audit).filter(pl.col("unit") == "u0005").row(0, named=True)
    assert v5["drift"] and "scale factors" in v5["families"]
    # the other units: no drift, and their history rows name no family rejection
    quiet = audit.filter(~pl.col("unit").is_in(["u0003", "u0005"]) & (pl.col("check") == "history"))
    assert not quiet["flagged"].any() and not quiet["unit_drift"].any()


def test_family_chi_square_and_holm_arithmetic_by_hand() -> None:
    """One unit, one earlier session: sigma = sqrt(se^2 + se^2) (one session has no scatter, so
    the history's spread is its stated se), so every z is set exactly."""
    from scipy.stats import chi2

    sig = SE * np.sqrt(2.0)
    z = {"b_x": 3.0, "b_y": 1.0, "b_z": 0.0, "dS_x": 2.0}
    rows = []
    for session, date in (("s0", "2026-01-01"), ("s1", "2026-02-01")):
        for name, zi in z.items():
            rows.append(
                {
                    "unit": "u1",
                    "session": session,
                    "date": date,
                    "temp_c": 25.0,
                    "sensor": "acc",
                    "method": "triad_lm",
                    "parameter": name,
                    "value": 0.1 + (zi * sig if session == "s1" else 0.0),
                    "se": SE,
                    "uom": "",
                    "source_hash": "0" * 64,
                    "source": "acc_coefficients",
                }
            )
    reg = pl.DataFrame(rows, schema=REGISTRY)
    p_bias = chi2.sf(3.0**2 + 1.0**2, 3)  # 0.0186
    p_scale = chi2.sf(2.0**2, 1)  # 0.0455
    for alpha, bias_rejected, scale_rejected in (
        (0.05, True, True),  # Holm: 2 p_bias = 0.037 <= 0.05, then p_scale = 0.0455 <= 0.05
        (0.04, True, False),
        (0.03, False, False),  # 2 p_bias = 0.037 > 0.03
    ):
        audit = audit_fleet(reg, params=AuditParams(alpha=alpha))
        got = {r["parameter"]: r for r in audit.iter_rows(named=True)}
        assert got["b_x"]["z"] == pytest.approx(3.0) and got["dS_x"]["z"] == pytest.approx(2.0)
        assert got["b_x"]["family_chi2"] == pytest.approx(10.0)
        assert got["b_x"]["family_p"] == pytest.approx(p_bias, rel=1e-9)
        assert got["dS_x"]["family_p"] == pytest.approx(p_scale, rel=1e-9)
        assert got["b_x"]["family_p_holm"] == pytest.approx(2 * p_bias, rel=1e-9)
        assert got["dS_x"]["family_p_holm"] == pytest.approx(max(2 * p_bias, p_scale), rel=1e-9)
        assert got["b_x"]["unit_p"] == pytest.approx(2 * p_bias, rel=1e-9)
        assert got["b_x"]["n_families"] == 2
        # b_x (|z| = 3) is the bias family's contributor, b_y (1) and b_z (0) are not
        assert got["b_x"]["flagged"] is bias_rejected
        assert got["b_y"]["flagged"] is False and got["b_z"]["flagged"] is False
        assert got["dS_x"]["flagged"] is scale_rejected
        assert flagged_units(audit) == (["u1"] if bias_rejected else [])
        if bias_rejected:
            assert "b_y moved less than 1.96 sigma" in got["b_y"]["reason"]
            assert f"p {p_bias:.2g}, Holm-adjusted {2 * p_bias:.2g}" in got["b_x"]["reason"]


@pytest.mark.parametrize("alpha", [0.0, 1.0, 1.5, -0.01, float("nan")])
def test_bad_alpha_is_refused_in_one_line(alpha: float) -> None:
    with pytest.raises(ValueError, match=r"^alpha = .*: must be a probability strictly between"):
        AuditParams(alpha=alpha)
    try:
        AuditParams(alpha=alpha)
    except ValueError as exc:
        assert "\n" not in str(exc)


def test_stage_params_validate_alpha_and_name_it_for_an_old_k() -> None:
    from strapcal.errors import ConfigError
    from strapcal.pipeline.config import build_params
    from strapcal.stages.fleet import AuditStageParams

    assert build_params(AuditStageParams, {"alpha": 0.001}).audit_params().alpha == 0.001
    with pytest.raises(ConfigError, match=r"alpha = 2.0: must be a probability") as bad:
        build_params(AuditStageParams, {"alpha": 2}, where="stages.audit.params")
    assert "stages.audit.params" in str(bad.value) and "\n" not in str(bad.value)
    with pytest.raises(ConfigError, match=r"unknown param 'k' .*alpha"):
        build_params(AuditStageParams, {"k": 3.0}, where="stages.audit.params")


def test_coefficients_without_a_stated_error_are_listed_but_not_tested() -> None:
    reg = _triad_registry(np.random.default_rng(8), n_units=1, n_sessions=3)
    diag = reg.filter(pl.col("parameter") == "b_x").with_columns(
        pl.lit("R2_x").alias("parameter"),
        pl.lit(None, dtype=pl.Float64).alias("se"),
        pl.Series([0.9999, 0.9999, 0.5]).alias("value"),
    )
    audit = audit_fleet(pl.concat([reg, diag]))
    row = audit.filter(pl.col("parameter") == "R2_x").row(0, named=True)
    assert row["family"] is None and not row["flagged"]
    assert row["reason"] == "not tested: the calibration states no standard error"
    assert row["n_families"] == 4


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
    # separate checks: one session per unit gives no history, so no drift decision
    assert flagged_units(audit) == []
    v = unit_verdicts(audit).filter(pl.col("unit") == "u004").row(0, named=True)
    assert not v["drift"] and v["limit_flags"] == 1 and v["fleet_flags"] == 1
    assert v["reason"] == "no history or temperature model to test against"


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
    assert "temperature model at 30.0 C" in row["reason"][0] and row["family"][0] == "bias"
    assert flagged_units(audit) == ["u000"]
    assert row["reference"][0] == pytest.approx(0.105, abs=1e-9)
