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
    assert v["reason"].startswith("not tested: no earlier session at the latest calibration's")


def _thermal_rows(
    unit: str,
    sessions: list[tuple[float, dict[str, float]]],
) -> list[dict[str, object]]:
    """REGISTRY rows of one unit: ``(temp_c, {parameter: value})`` per session, in date order."""
    return [
        {
            "unit": unit,
            "session": f"s{i:02d}",
            "date": f"2026-01-{i + 1:02d}",
            "temp_c": temp,
            "sensor": "acc",
            "method": "triad_lm",
            "parameter": name,
            "value": value,
            "se": SE,
            "uom": "",
            "source_hash": "0" * 64,
            "source": "acc_coefficients",
        }
        for i, (temp, values) in enumerate(sessions)
        for name, value in values.items()
    ]


def _bias_curve(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Per bias ``(c0, c1, c2)`` of ``c0 + c1 dT + c2 dT^2`` (dT = T - 25): tens of sigma of
    temperature dependence over 5..45 C, so the model's order is never in doubt."""
    out = {}
    for name in TRIAD["bias"]:
        c1 = rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 3.0) * SE
        c2 = rng.choice([-1.0, 1.0]) * rng.uniform(0.05, 0.1) * SE
        out[name] = np.array([rng.normal(0.0, 0.05), c1, c2])
    return out


def _at(curve: dict[str, np.ndarray], temp: float) -> dict[str, float]:
    dt = temp - 25.0
    return {k: float(c[0] + c[1] * dt + c[2] * dt * dt) for k, c in curve.items()}


def test_a_jump_absorbed_by_the_in_sample_model_is_flagged_out_of_sample() -> None:
    """Earlier sessions at 5 and 45 C, the latest at 25 C with a 6-sigma jump on the three biases.

    The unit's stored model (all sessions) takes the 25 C point as its third temperature, BIC adds
    the quadratic term and the curve passes through the jumped point: the in-sample z is nil. The
    model of the earlier sessions predicts 25 C from 5 and 45 C and sees the jump."""
    rng = np.random.default_rng(12)
    slope = {"b_x": 2.0 * SE, "b_y": -3.0 * SE, "b_z": 1.5 * SE}
    jump = {"b_x": 6.0 * SE, "b_y": -6.0 * SE, "b_z": 6.0 * SE}

    def values(temp: float, moved: bool = False) -> dict[str, float]:
        return {
            k: 0.1 + s * (temp - 25.0) + rng.normal(0.0, SE) + (jump[k] if moved else 0.0)
            for k, s in slope.items()
        }

    sessions = [(t, values(t)) for t in (5.0, 45.0, 5.0, 45.0)] + [(25.0, values(25.0, True))]
    reg = pl.DataFrame(_thermal_rows("u1", sessions), schema=REGISTRY)

    # what the check compared with before: the stored model, fitted on every session
    points = reg.select("sensor", "method", "parameter", "value", "se", "temp_c")
    stored = fit_thermal_model(points, unit="u1")
    latest = reg.filter(pl.col("session") == "s04")
    z_in = {}
    for r in latest.iter_rows(named=True):
        ref, ref_se, inside = stored.evaluate(
            sensor="acc", method="triad_lm", parameter=r["parameter"], temp_c=25.0
        )
        assert inside and stored.fits[("acc", "triad_lm", r["parameter"], "all")].order == 2
        z_in[r["parameter"]] = (r["value"] - ref) / np.hypot(SE, ref_se)
    assert max(abs(z) for z in z_in.values()) < 0.5

    audit = audit_fleet(reg, thermal={"u1": stored})
    assert audit.filter(pl.col("check") == "history").height == 0  # no earlier 25 C session
    thermal = audit.filter(pl.col("check") == "thermal").sort("parameter")
    assert thermal["parameter"].to_list() == ["b_x", "b_y", "b_z"]
    for r in thermal.iter_rows(named=True):
        assert abs(r["z"]) > 3.0 and np.sign(r["z"]) == np.sign(jump[r["parameter"]])
        # the earlier sessions' straight line at 25 C: its se is that of the mean of four points,
        # inflated when their scatter about the line exceeds the stated errors
        sigma = (r["value"] - r["reference"]) / r["z"]
        assert np.hypot(SE, SE / 2.0) * (1 - 1e-9) <= sigma <= 1.5 * SE
        assert "earlier sessions at 2 temperatures, 5.0..45.0 C, at 25.0 C" in r["reason"]
    assert thermal["flagged"].all() and (thermal["family"] == "bias").all()
    assert thermal["family_chi2"][0] > 40.0  # 3 x 6^2 / 1.25 = 86 expected, plus noise
    assert flagged_units(audit) == ["u1"]
    v = unit_verdicts(audit).row(0, named=True)
    assert v["drift"] and v["families"].startswith("acc triad_lm biases (thermal, p ")
    # the stored (in-sample) model does not enter the decision: the same audit without it
    alone = audit_fleet(reg).filter(pl.col("check") == "thermal").sort("parameter")
    assert alone["z"].to_list() == thermal["z"].to_list()


def test_a_quiet_units_thermal_z_is_standard_normal() -> None:
    """400 quiet units with curved bias temperature dependences, earlier sessions at 5, 25 and
    45 C twice, the latest at 25 C (also a history check) or 35 C (thermal check only)."""
    rng = np.random.default_rng(2026)
    rows: list[dict[str, object]] = []
    n_units = 400
    for u in range(n_units):
        curve = _bias_curve(rng)
        temps = [5.0, 25.0, 45.0, 5.0, 25.0, 45.0, 25.0 if u % 2 else 35.0]
        noisy = [(t, {k: v + rng.normal(0.0, SE) for k, v in _at(curve, t).items()}) for t in temps]
        rows += _thermal_rows(f"u{u:03d}", noisy)
    audit = audit_fleet(pl.DataFrame(rows, schema=REGISTRY))
    thermal = audit.filter(pl.col("check") == "thermal")
    assert thermal.height == 3 * n_units and thermal["z"].null_count() == 0
    z = thermal["z"].to_numpy()
    # 1200 z: the sd of their mean is 0.03 and of their sd about 0.02; the fit's covariance is
    # inflated when its scatter exceeds the stated errors (never deflated), so the sd is a little
    # below 1 (0.96 here); the in-sample residual of a fit on all seven gives 0.69
    assert abs(z.mean()) < 0.12 and 0.88 < z.std() < 1.1
    assert 0.03 <= np.mean(np.abs(z) > 1.96) <= 0.08
    verdicts = unit_verdicts(audit)
    # units whose latest is at 25 C also have a history family: two families, else one
    fam = dict(zip(verdicts["unit"], verdicts["n_families"], strict=True))
    assert {fam[f"u{u:03d}"] for u in range(1, n_units, 2)} == {2}
    assert {fam[f"u{u:03d}"] for u in range(0, n_units, 2)} == {1}
    # the family-wise rule over both checks: nominal 1 % of quiet units; 3 % is far beyond luck
    assert verdicts["drift"].mean() <= 0.03  # type: ignore[operator]


def test_thermal_checks_that_cannot_be_made_are_named_not_tested() -> None:
    base = {"b_x": 0.1, "b_y": 0.2, "b_z": 0.3}
    one_temp = [(25.0, base), (25.0, base), (25.0, base), (45.0, base)]
    two_temps = [(5.0, base), (25.0, base), (5.0, base), (25.0, base)]
    rows = (
        _thermal_rows("one-temperature", one_temp)
        + _thermal_rows("outside", [*two_temps, (45.0, base)])
        + _thermal_rows("just-outside", [*two_temps, (26.5, base)])
        + _thermal_rows("all-at-25", [(25.0, base)] * 4)
    )
    audit = audit_fleet(pl.DataFrame(rows, schema=REGISTRY))

    def thermal(unit: str) -> pl.DataFrame:
        return audit.filter((pl.col("unit") == unit) & (pl.col("check") == "thermal"))

    one = thermal("one-temperature")
    assert one.height == 3 and one["z"].null_count() == 3 and one["reference"].null_count() == 3
    assert one["family"].null_count() == 3 and not one["flagged"].any()
    assert (
        one["reason"]
        .str.starts_with(
            "not tested: the unit's 3 earlier session(s) are at one temperature (25.0 C)"
        )
        .all()
    )
    out = thermal("outside")
    assert out["z"].null_count() == 3 and out["family"].null_count() == 3
    assert (
        out["reason"]
        .str.starts_with(
            "not tested: 45.0 C is outside the temperatures of the unit's 4 earlier sessions, "
            "5.0..25.0 C (by more than 2 C); the audit does not extrapolate"
        )
        .all()
    )
    # neither unit has anything to test: no history at 45 C either
    for unit in ("one-temperature", "outside"):
        v = unit_verdicts(audit).filter(pl.col("unit") == unit).row(0, named=True)
        assert v["n_families"] == 0 and not v["drift"]
        assert v["reason"].startswith("not tested: no earlier session at the latest")
    # 1.5 C beyond the range is within the history tolerance: tested, extrapolation said
    near = thermal("just-outside")
    assert near["z"].null_count() == 0 and (near["family"] == "bias").all()
    assert near["reason"].str.contains("1.5 C beyond their range, extrapolated").all()
    assert not near["flagged"].any()
    # a unit calibrated at one temperature only has no temperature model: no thermal rows
    assert thermal("all-at-25").height == 0
    # an explicit temperature outside the earlier range is not tested either
    hot = audit_fleet(pl.DataFrame(rows, schema=REGISTRY), temp_c=60.0)
    hot_rows = hot.filter((pl.col("unit") == "just-outside") & (pl.col("check") == "thermal"))
    assert hot_rows["reason"].str.starts_with("not tested: 60.0 C is outside").all()


def test_temp_c_compares_the_latest_calibration_with_the_earlier_model_there() -> None:
    """``temp_c``: the latest calibration's value (made at 30 C) against the earlier sessions'
    model at today's temperature; the stored model is only quoted in the reason."""
    line = {"b_x": lambda t: 0.1 + 0.001 * (t - 25.0)}  # 0.5 sigma per C
    sessions = [(t, {"b_x": line["b_x"](t)}) for t in (0.0, 20.0, 40.0, 60.0, 30.0)]
    reg = pl.DataFrame(_thermal_rows("u000", sessions), schema=REGISTRY)
    now = audit_fleet(reg).filter(pl.col("check") == "thermal").row(0, named=True)
    assert now["z"] == pytest.approx(0.0, abs=1e-6) and not now["flagged"]
    assert now["reference"] == pytest.approx(0.105, abs=1e-9)
    # a stored model that disagrees (fitted on other values) changes nothing but the reason
    other = reg.with_columns(pl.col("value") + 0.05).select(
        "sensor", "method", "parameter", "value", "se", "temp_c"
    )
    stored = fit_thermal_model(other, unit="u000")
    audit = audit_fleet(reg, thermal={"u000": stored}, temp_c=50.0)
    row = audit.filter(pl.col("check") == "thermal").row(0, named=True)
    assert row["reference"] == pytest.approx(0.125, abs=1e-9)  # the earlier line at 50 C
    assert row["z"] < -5 and row["flagged"] and row["family"] == "bias"
    assert (
        "of the unit's 4 earlier sessions at 4 temperatures, 0.0..60.0 C, at 50.0 C"
        in row["reason"]
    )
    assert (
        "stored model of all sessions (in-sample, not tested) gives 0.175 at 50.0 C"
        in row["reason"]
    )
    assert flagged_units(audit) == ["u000"]


def test_thermal_max_order_is_validated_in_one_line() -> None:
    for bad in (-1, 6, 1.5, True):
        with pytest.raises(ValueError, match=r"^thermal_max_order = .*: must be an integer") as e:
            AuditParams(thermal_max_order=bad)  # type: ignore[arg-type]
        assert "\n" not in str(e.value)
    from strapcal.pipeline.config import build_params
    from strapcal.stages.fleet import AuditStageParams

    got = build_params(AuditStageParams, {"thermal_max_order": 1}).audit_params()
    assert got.thermal_max_order == 1
