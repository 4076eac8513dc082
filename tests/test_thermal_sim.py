"""Temperature model and drift audit on simulated units, through the real stages.

The simulation drivers live in ``benchmarks/thermal_sim.py`` (the full Monte Carlo); these tests
run a few seeded units of it. Truth is the simulator's temperature polynomials mapped to the
nominal per-axis conversion the fit uses (see the benchmark's docstring).
"""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from bench_modules import load_benchmark
from strapcal.audit import flagged_units
from strapcal.errors import InputError
from strapcal.models import ACC_PARAMS, GYR_PARAMS

ts = load_benchmark("thermal_sim")


@pytest.fixture(scope="module")
def trials() -> list[dict[str, object]]:
    # one unit of each true order (0, 1, 2) of the biases and scale factors
    return [r for order in (0, 1, 2) for r in ts.thermal_trial(seed=300 + order, order=order)]


def test_truth_polynomials_follow_the_simulator() -> None:
    truth = ts.controlled_truth(unit="th-x", seed=1, order=2)
    polys = ts.nominal_truth_polynomials(truth)
    for temp in (-20.0, 10.0, 70.0):
        direct = ts.nominal_params(truth, temp)
        for i, name in enumerate(ACC_PARAMS):
            value = np.polynomial.polynomial.polyval(temp - truth.t_ref_c, polys[name])
            assert value == pytest.approx(direct[i], rel=1e-9, abs=1e-12)
    assert ts.true_order(polys["b_x"]) == 2
    assert ts.true_order(polys["theta_xy"]) == 0
    flat = ts.controlled_truth(unit="th-x", seed=1, order=1)
    assert ts.true_order(ts.nominal_truth_polynomials(flat)["dS_y"]) == 1
    # the gyro: biases and scale factors move with temperature too, angles do not
    gyro = ts.nominal_truth_polynomials(truth, sensor="gyr")
    for temp in (-20.0, 10.0, 70.0):
        direct = ts.nominal_params(truth, temp, sensor="gyr")
        for i, name in enumerate(GYR_PARAMS):
            value = np.polynomial.polynomial.polyval(temp - truth.t_ref_c, gyro[name])
            assert value == pytest.approx(direct[i], rel=1e-9, abs=1e-12)
    assert [ts.true_order(gyro[n]) for n in GYR_PARAMS] == [0] * 6 + [2] * 6
    assert ts.true_order(ts.nominal_truth_polynomials(flat, sensor="gyr")["b_z"]) == 1


def test_every_accelerometer_parameter_gets_a_model(trials: list[dict[str, object]]) -> None:
    seen = {(r["seed"], r["parameter"]) for r in trials}
    assert seen == {(300 + o, p) for o in (0, 1, 2) for p in ACC_PARAMS}


def test_chosen_order_equals_the_true_order(trials: list[dict[str, object]]) -> None:
    hits = sum(r["order"] == r["true_order"] for r in trials)
    assert hits / len(trials) >= 0.9, [
        (r["seed"], r["parameter"], r["order"], r["true_order"])
        for r in trials
        if r["order"] != r["true_order"]
    ]
    # the true order is really exercised: biases and scales of the order-2 unit are order 2
    order2 = [r for r in trials if r["seed"] == 302 and r["parameter"] in ts.THERMAL_PARAMS]
    assert all(r["true_order"] == 2 for r in order2)


def test_gyro_temperature_models_through_the_rate_table() -> None:
    """Accelerometer and gyro triads at six temperatures: the gyro fit (vector residual against
    the accelerometer fit) gives a temperature model of every gyro parameter."""
    rows = [
        r for order in (1, 2) for r in ts.thermal_trial(seed=310 + order, order=order, gyro=True)
    ]
    gyr = [r for r in rows if r["sensor"] == "gyr"]
    assert {(r["seed"], r["parameter"]) for r in gyr} == {
        (310 + o, p) for o in (1, 2) for p in GYR_PARAMS
    }
    assert {r["true_order"] for r in gyr if r["parameter"] in ts.THERMAL_PARAMS} == {1, 2}
    hits = sum(r["order"] == r["true_order"] for r in gyr)
    assert hits / len(gyr) >= 0.85, [
        (r["seed"], r["parameter"], r["order"], r["true_order"]) for r in gyr
    ]
    zs = np.array([abs(z) for r in gyr if r["order"] >= r["true_order"] for z in r["z"]])
    assert zs.size >= 30 and np.mean(zs <= 1.96) >= 0.8 and zs.max() < 4.5
    summary = ts.thermal_summary(gyr, GYR_PARAMS)
    assert summary["fits"] == 24 and summary["order_correct"] == hits / 24


def test_coefficients_recovered_within_stated_uncertainty(
    trials: list[dict[str, object]],
) -> None:
    zs = np.array(
        [abs(z) for r in trials if r["order"] >= r["true_order"] for z in r["z"]]  # type: ignore[attr-defined]
    )
    assert zs.size >= 50
    # 95 % intervals: coverage near 95 % (binomial spread on ~60 coefficients), no gross miss
    assert np.mean(zs <= 1.96) >= 0.85
    assert zs.max() < 4.5
    # the linear and quadratic bias coefficients of the order-2 unit, one by one
    for r in trials:
        if r["seed"] == 302 and str(r["parameter"]).startswith("b_"):
            assert len(r["z"]) == 3 and max(abs(z) for z in r["z"]) < 3.5  # type: ignore[arg-type]


def test_single_temperature_gives_no_model_and_keeps_the_calibration() -> None:
    truth = ts.controlled_truth(unit="th-one", seed=11, order=2)
    samples, sessions = ts.simulate_unit(truth, sessions=[("eighteen_position-T30", 30.0)], seed=11)
    coef = ts.acc_calibrations(samples, sessions)
    thermal, status = ts.thermal_of(coef, sessions)
    assert thermal.height == 0
    row = status.row(0, named=True)
    assert row["status"] == "no_model" and row["n_temperatures"] == 1
    assert "1 temperature" in row["reason"] and "calibration stays valid" in row["reason"]
    # the calibration itself: twelve triad parameters at 30 C, the bias near its truth
    assert coef.filter(pl.col("method") == "triad_lm").height == 12
    b_x = coef.filter(pl.col("parameter") == "b_x").row(0, named=True)
    assert abs(b_x["value"] - ts.nominal_params(truth, 30.0)[3]) < 4 * b_x["se"]


def test_temperatures_outside_the_rated_range_are_left_out_and_named() -> None:
    truth = ts.controlled_truth(unit="th-hot", seed=12, order=1)
    temps = [0.0, 20.0, 40.0, 60.0, 80.0]
    samples, sessions = ts.simulate_unit(
        truth, sessions=[(f"eighteen_position-T{t:g}", t) for t in temps], seed=12
    )
    coef = ts.acc_calibrations(samples, sessions)
    thermal, status = ts.thermal_of(coef, sessions, rated_range_c=(-10.0, 70.0))
    row = status.row(0, named=True)
    assert row["status"] == "fitted" and row["n_temperatures"] == 4
    assert "eighteen_position-T80" in row["reason"] and "-10..70" in row["reason"]
    assert thermal["t_max_c"].max() < 61.0 and (thermal["n_points"] == 4).all()


def test_sessions_of_two_sensor_models_are_refused() -> None:
    truth = ts.controlled_truth(unit="th-mix", seed=13, order=1)
    samples, sessions = ts.simulate_unit(
        truth, sessions=[("eighteen_position-T10", 10.0), ("eighteen_position-T40", 40.0)], seed=13
    )
    coef = ts.acc_calibrations(samples, sessions)
    mixed = sessions.with_columns(
        pl.when(pl.col("session") == "eighteen_position-T40")
        .then(pl.lit("mpu6050"))
        .otherwise(pl.col("sensor_model"))
        .alias("sensor_model")
    )
    with pytest.raises(InputError, match=r"2 sensor models: .*mpu6050 \(session eighteen_posi"):
        ts.thermal_of(coef, mixed)
    ts.thermal_of(coef, sessions)  # the same calibrations with one sensor model are fine


def test_bias_jump_of_three_sigma_is_flagged_and_a_quiet_fleet_is_not() -> None:
    res = ts.drift_fleet(n_units=3, seed=21, jumps=((3.0, ts.BIASES), (5.0, ts.BIASES)))
    # no drift: 3 units x 12 parameters history checks in 4 families per unit, no unit flagged
    assert res["history_checks"] == 36 and res["families_per_unit"] == [4]
    assert res["false_alarm_per_unit"]["k"] == 0 and res["false_alarms"] == 0
    units = {f"dr-0021-{u:03d}" for u in range(3)}
    for key in ("3", "5"):
        jump = res["jumps"][key]
        # the injected jump is exactly that many sigma of the audit's statistic on every bias
        np.testing.assert_allclose(jump["z_shift"]["dz"].to_numpy(), float(key), atol=0.25)
        assert jump["z_shift"].height == 9
        audit = jump["audit"]
        flagged = audit.filter(pl.col("flagged") & (pl.col("check") == "history"))
        assert set(flagged["parameter"].to_list()) <= {"b_x", "b_y", "b_z"}
        assert flagged["reason"].str.contains("acc triad_lm biases (history)", literal=True).all()
        assert flagged["reason"].str.contains("sigma from the unit's 3 earlier session").all()
        got = set(flagged_units(audit))
        # power of the bias family test: 0.95 at 3 sigma, 1.00 at 5 sigma (module docstring)
        assert got <= units and len(got) >= (2 if key == "3" else 3)
        assert jump["detection_per_unit"]["k"] == len(got)


def _registry(rows: list[tuple[str, str, str, str, float, float]]) -> pl.DataFrame:
    """REGISTRY rows ``(session, date, sensor, parameter, temp_c, value)`` of unit u1, se 1e-3."""
    from strapcal.audit import REGISTRY

    return pl.DataFrame(
        [
            {
                "unit": "u1",
                "session": s,
                "date": d,
                "temp_c": t,
                "sensor": sensor,
                "method": "triad_lm",
                "parameter": p,
                "value": v,
                "se": 1e-3,
                "uom": "",
                "source_hash": "0" * 64,
                "source": "acc_coefficients",
            }
            for s, d, sensor, p, t, v in rows
        ],
        schema=REGISTRY,
    )


def test_history_is_taken_at_the_latest_calibrations_temperature() -> None:
    from strapcal.audit import AuditParams, audit_fleet

    slope = 0.003  # m/s^2 per C: 60 sigma between 5 C and 25 C
    rows = [
        (f"s{i}", f"2026-0{i + 1}-01", "acc", "b_x", t, 0.1 + slope * (t - 25.0))
        for i, t in enumerate([5.0, 5.5, 6.0, 25.0, 25.3])
    ]
    audit = audit_fleet(_registry(rows))
    hist = audit.filter(pl.col("check") == "history").row(0, named=True)
    assert hist["session"] == "s4" and not hist["flagged"]
    assert hist["reference"] == pytest.approx(0.1)  # the 25 C session only
    # counting every earlier session as history would call the temperature dependence drift
    loose = audit_fleet(_registry(rows), params=AuditParams(history_temp_tol_c=100.0))
    assert loose.filter(pl.col("check") == "history")["flagged"].to_list() == [True]


def test_each_coefficient_is_audited_at_its_own_latest_session() -> None:
    from strapcal.audit import audit_fleet

    rows = [
        ("pos-1", "2026-01-01", "acc", "b_x", 25.0, 0.100),
        ("pos-2", "2026-02-01", "acc", "b_x", 25.0, 0.100 + 0.02),  # 20 sigma jump
        ("rate-1", "2026-01-02", "gyr", "b_x", 25.0, 1.0),
        ("rate-2", "2026-02-02", "gyr", "b_x", 25.0, 1.0),  # the unit's latest session
    ]
    hist = audit_fleet(_registry(rows)).filter(pl.col("check") == "history")
    got = {(r["sensor"], r["session"]): r["flagged"] for r in hist.iter_rows(named=True)}
    assert got == {("acc", "pos-2"): True, ("gyr", "rate-2"): False}


def test_a_continuous_ramp_gives_per_axis_models_with_heating_and_cooling() -> None:
    """thermal_ramp: the up/down poses cycled during the ramp give per-axis b_raw and S_f
    against temperature, fitted separately for heating and cooling, through the real stages."""
    from strapcal import protocols
    from strapcal.pipeline.registry import StageContext, get_stage
    from strapcal.segment import detect_segments
    from strapcal.sensors import get_sensor_model
    from strapcal.sim import draw_unit, get_preset, simulate_session
    from strapcal.stages.fleet import ThermalParams
    from strapcal.stages.segment import SegmentParams

    proto = protocols.get("thermal_ramp")
    unit = draw_unit(get_preset("paper"), unit="ramp-1", seed=5)
    sim = simulate_session(unit, proto, session="thermal_ramp", seed=5, sample_rate_hz=25.0)
    samples = sim.samples.with_columns(
        pl.lit("ramp-1").alias("unit"), pl.lit("thermal_ramp").alias("session")
    )
    meta = sim.meta
    segs = detect_segments(
        samples,
        protocol=proto,
        sample_rate_hz=meta.sample_rate_hz,
        sensor_model=get_sensor_model(meta.sensor_model),
        acc_raw_unit=meta.raw_units["acc"],
        gyr_raw_unit=meta.raw_units["gyr"],
        params=SegmentParams(),
    ).segments
    sessions = pl.DataFrame(
        {
            "unit": ["ramp-1"], "session": ["thermal_ramp"], "protocol": ["thermal_ramp"],
            "sensor_model": [meta.sensor_model],
        }
    )  # fmt: skip
    out = get_stage("thermal.fit").func(
        StageContext(unit="ramp-1", inputs={"sessions": sessions, "segments": segs}),
        ThermalParams(),
    )
    status = out["status"].row(0, named=True)
    assert status["status"] == "fitted", status
    thermal = out["thermal"].filter(pl.col("method") == "ramp")
    params = set(thermal["parameter"])
    assert {"b_raw_x", "b_raw_y", "b_raw_z", "S_f_x", "S_f_y", "S_f_z"} <= params
    assert set(thermal["direction"]) == {"all", "heating", "cooling"}
    assert thermal["t_min_c"].min() < 0.0 and thermal["t_max_c"].max() > 50.0
    # the per-axis scale is the paper's ~0.125 duty cycle per g, and compensation removes most
    # of the bias drift over -10..60 C
    s_f = thermal.filter((pl.col("parameter") == "S_f_z") & (pl.col("direction") == "all"))
    assert abs(s_f["coef"][0][0] - 0.125) < 0.01
    b = thermal.filter((pl.col("parameter") == "b_raw_x") & (pl.col("direction") == "all")).row(
        0, named=True
    )
    assert b["residual_rms"] < b["raw_rms"]


def test_thermal_check_tests_the_latest_against_the_earlier_sessions_model() -> None:
    """Units calibrated at 5/25/45 C twice, then at 25 C: every coefficient's thermal row is
    tested against the earlier sessions' model, and a 5-sigma jump on the three biases (in the
    thermal check's own sigma) shifts their z by 5 and flags every unit."""
    res = ts.drift_fleet_thermal(n_units=3, seed=21, jumps=((5.0, ts.BIASES),))
    assert res["families_per_unit"] == [8]
    assert res["thermal_tested"] == res["thermal_checks"] == 36
    assert res["false_alarm_per_unit"]["k"] == 0
    jump = res["jumps"][ts.jump_key(5.0, ts.BIASES)]
    assert jump["z_shift_median"] == pytest.approx(5.0, abs=0.5)
    assert jump["detection_per_unit"]["k"] == 3
    assert jump["detection_per_unit_thermal"]["k"] == 3
