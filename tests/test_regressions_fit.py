"""Regression cases of real simulated sessions through ``segment.detect`` -> ``fit.acc_triad``.

Drift-fleet unit ``dr-0005-098`` (preset ``paper``, seed 5, ``eighteen_position`` at 25 C, 50 Hz)
reads about 0.3 g off the nominal ADXL202 conversion on x and y. Its last session lost three of
the 18 poses to ``unmatched`` (nominal directions up to 26 deg from the commanded gravity, beyond
``gravity_tol_deg``), and re-simulated with the drift benchmark's 5-sigma bias jump (a few mg on
``b_x, b_y, b_z``) a fourth: the remaining poses left ``theta_xy``, ``theta_zx``, ``b_z`` and
``S_nl_z`` unobservable and ``b_x``'s standard error 30 times too large.

That jump (``JUMP``, the input that exposed the fault) is kept as found. The benchmark's sigma has
moved since (the audit's ``s_hist`` and the pose matching changed), so the case ``bench`` asks the
benchmark's own drivers for today's 5-sigma jump of the unit (its four-session drift history,
``fleet_audit`` and ``jumped_fleet``) and runs the same checks on it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import polars as pl
import pytest

from bench_modules import load_benchmark
from strapcal.models import ACC_PARAMS
from strapcal.pipeline.registry import StageContext
from strapcal.sim import (
    UnitTruth,
    draw_unit,
    get_preset,
)

UNIT, SEED, SESSION, DATE = "dr-0005-098", 5, "eighteen_position-s4", "2026-04-15"
#: The 5-sigma jump of this unit the benchmark drew when the case was found (m/s^2 on the
#: simulator's b_x, b_y, b_z).
JUMP = {"b_x": 0.016835000905152234, "b_y": 0.016308461588994017, "b_z": 0.021154523242142842}


#: The drift benchmark's own simulation and stage drivers (the case was found there).
ts = load_benchmark("thermal_sim")


def _session(truth: UnitTruth) -> tuple[pl.DataFrame, pl.DataFrame]:
    """SAMPLES and SESSIONS of the unit's last drift-fleet session, as the benchmark builds them."""
    return ts.simulate_unit(truth, sessions=[(SESSION, 25.0)], seed=SEED, dates=[DATE])


def _nominal_truth(truth: UnitTruth) -> np.ndarray:
    return np.asarray(ts.nominal_params(truth, truth.t_ref_c), dtype=np.float64)


def _jumped(truth: UnitTruth, jump: dict[str, float]) -> UnitTruth:
    p = np.array(truth.acc_params)
    for name, dv in jump.items():
        p[ACC_PARAMS.index(name)] += dv
    return dataclasses.replace(truth, acc_params=tuple(float(v) for v in p))


def _benchmark_jump(truth: UnitTruth) -> tuple[dict[str, float], pl.DataFrame]:
    """The drift benchmark's 5-sigma jump of the unit on the three biases (as ``drift_fleet``
    draws it: four 25 C sessions, the audit's own sigma, ``jumped_fleet``), and the
    coefficients ``jumped_fleet`` fitted to the jumped last session."""
    sids = [f"eighteen_position-s{i + 1}" for i in range(4)]
    dates = [f"2026-0{i + 1}-15" for i in range(4)]
    assert (sids[-1], dates[-1]) == (SESSION, DATE)
    samples, sessions = ts.simulate_unit(
        truth, sessions=[(s, 25.0) for s in sids], seed=SEED, dates=dates
    )
    coef = ts.acc_calibrations(samples, sessions)
    hist = ts.fleet_audit({UNIT: coef}, {UNIT: sessions}, [UNIT]).filter(
        (pl.col("check") == "history") & pl.col("parameter").is_in(list(ts.BIASES))
    )
    sigma = hist.with_columns(
        ((pl.col("value") - pl.col("reference")) / pl.col("z")).alias("sigma")
    )
    simulated: list[UnitTruth] = []
    real = ts.simulate_unit

    def recording(t: UnitTruth, **kw: object) -> tuple[pl.DataFrame, pl.DataFrame]:
        simulated.append(t)
        return real(t, **kw)  # type: ignore[arg-type]

    with pytest.MonkeyPatch.context() as mp:  # see the truth jumped_fleet simulates
        mp.setattr(ts, "simulate_unit", recording)
        jumped = ts.jumped_fleet(
            {UNIT: truth},
            {UNIT: coef},
            sigma,
            ts.BIASES,
            5.0,
            last=(SESSION, 25.0),
            seed=SEED,
            date=DATE,
        )[UNIT]
    (t_jump,) = simulated
    d = np.subtract(t_jump.acc_params, truth.acc_params)
    assert np.count_nonzero(d) == 3
    jump = {n: float(d[ACC_PARAMS.index(n)]) for n in ts.BIASES}
    return jump, jumped.filter(pl.col("session") == SESSION)


@pytest.fixture(scope="module")
def fits() -> dict[str, tuple[UnitTruth, pl.DataFrame, pl.DataFrame]]:
    truth = draw_unit(get_preset("paper"), unit=UNIT, seed=SEED)
    bench_jump, bench_coef = _benchmark_jump(truth)
    out = {}
    for key, tr in (
        ("quiet", truth),
        ("jump", _jumped(truth, JUMP)),
        ("bench", _jumped(truth, bench_jump)),
    ):
        samples, sessions = _session(tr)
        seg = ts.run_stage(
            "segment.detect",
            StageContext(unit=UNIT, inputs={"samples": samples, "sessions": sessions}),
        )["segments"]
        coef = ts.run_stage(
            "fit.acc_triad",
            StageContext(unit=UNIT, inputs={"segments": seg, "sessions": sessions}),
            sessions=(SESSION,),
            methods=("triad_lm",),
        )["coefficients"]
        out[key] = (tr, seg, coef)
    # the benchmark fitted the very same session
    np.testing.assert_array_equal(
        bench_coef.sort("parameter")["value"].to_numpy(),
        out["bench"][2].sort("parameter")["value"].to_numpy(),
    )
    return out


@pytest.mark.parametrize("key", ["quiet", "jump", "bench"])
def test_every_pose_detected_and_matched_to_its_own_step(fits, key: str) -> None:
    _, seg, _ = fits[key]
    st = seg.filter(pl.col("kind") == "static").sort("t_start")
    assert st.height == 18
    assert st["rejected"].null_count() == 18, st["rejected"].to_list()
    # the simulator holds the poses in protocol order
    assert st["step"].to_list() == list(range(18))


@pytest.mark.parametrize("key", ["jump", "bench"])
def test_bias_jump_changes_no_pose_and_no_observability(fits, key: str) -> None:
    steps = {k: fits[k][1].filter(pl.col("kind") == "static")["step"].to_list() for k in fits}
    assert steps["quiet"] == steps[key]
    q, j = fits["quiet"][2], fits[key][2]
    assert q["observable"].all() and j["observable"].all()
    se_q, se_j = q["se"].to_numpy(), j["se"].to_numpy()
    assert np.all(np.abs(se_j / se_q - 1.0) < 0.1)


@pytest.mark.parametrize("key", ["jump", "bench"])
def test_fitted_bias_moves_by_the_jump(fits, key: str) -> None:
    # the two sessions share their noise, so the fitted biases move by the true (nominal-frame)
    # jump to well within one standard error, and both fits agree with the truth
    (t_q, _, c_q), (t_j, _, c_j) = fits["quiet"], fits[key]
    true_q, true_j = _nominal_truth(t_q), _nominal_truth(t_j)
    se = c_q["se"].to_numpy()
    for c, tv in ((c_q, true_q), (c_j, true_j)):
        assert np.all(np.abs(c["value"].to_numpy() - tv) < 4.0 * se)
    moved = c_j["value"].to_numpy() - c_q["value"].to_numpy()
    idx = [ACC_PARAMS.index(n) for n in JUMP]
    assert np.all(np.abs(moved[idx] - (true_j - true_q)[idx]) < se[idx])
    assert np.all(np.abs((true_j - true_q)[idx]) > 5.0 * se[idx])
