"""Regression cases of real simulated sessions through ``segment.detect`` -> ``fit.acc_triad``.

Drift-fleet unit ``dr-0005-098`` (preset ``paper``, seed 5, ``eighteen_position`` at 25 C, 50 Hz)
reads about 0.3 g off the nominal ADXL202 conversion on x and y. Its last session lost three of
the 18 poses to ``unmatched`` (nominal directions up to 26 deg from the commanded gravity, beyond
``gravity_tol_deg``), and re-simulated with the drift benchmark's 5-sigma bias jump (a few mg on
``b_x, b_y, b_z``) a fourth: the remaining poses left ``theta_xy``, ``theta_zx``, ``b_z`` and
``S_nl_z`` unobservable and ``b_x``'s standard error 30 times too large.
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
#: The benchmark's 5-sigma jump of this unit (m/s^2 on the simulator's b_x, b_y, b_z).
JUMP = {"b_x": 0.016835000905152234, "b_y": 0.016308461588994017, "b_z": 0.021154523242142842}


#: The drift benchmark's own simulation and stage drivers (the case was found there).
ts = load_benchmark("thermal_sim")


def _session(truth: UnitTruth) -> tuple[pl.DataFrame, pl.DataFrame]:
    """SAMPLES and SESSIONS of the unit's last drift-fleet session, as the benchmark builds them."""
    return ts.simulate_unit(truth, sessions=[(SESSION, 25.0)], seed=SEED, dates=[DATE])


def _nominal_truth(truth: UnitTruth) -> np.ndarray:
    return np.asarray(ts.nominal_params(truth, truth.t_ref_c), dtype=np.float64)


@pytest.fixture(scope="module")
def fits() -> dict[str, tuple[UnitTruth, pl.DataFrame, pl.DataFrame]]:
    truth = draw_unit(get_preset("paper"), unit=UNIT, seed=SEED)
    p = np.array(truth.acc_params)
    for name, dv in JUMP.items():
        p[ACC_PARAMS.index(name)] += dv
    jumped = dataclasses.replace(truth, acc_params=tuple(float(v) for v in p))
    out = {}
    for key, tr in (("quiet", truth), ("jump", jumped)):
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
    return out


@pytest.mark.parametrize("key", ["quiet", "jump"])
def test_every_pose_detected_and_matched_to_its_own_step(fits, key: str) -> None:
    _, seg, _ = fits[key]
    st = seg.filter(pl.col("kind") == "static").sort("t_start")
    assert st.height == 18
    assert st["rejected"].null_count() == 18, st["rejected"].to_list()
    # the simulator holds the poses in protocol order
    assert st["step"].to_list() == list(range(18))


def test_bias_jump_changes_no_pose_and_no_observability(fits) -> None:
    steps = {k: fits[k][1].filter(pl.col("kind") == "static")["step"].to_list() for k in fits}
    assert steps["quiet"] == steps["jump"]
    q, j = fits["quiet"][2], fits["jump"][2]
    assert q["observable"].all() and j["observable"].all()
    se_q, se_j = q["se"].to_numpy(), j["se"].to_numpy()
    assert np.all(np.abs(se_j / se_q - 1.0) < 0.1)


def test_fitted_bias_moves_by_the_jump(fits) -> None:
    # the two sessions share their noise, so the fitted biases move by the true (nominal-frame)
    # jump to well within one standard error, and both fits agree with the truth
    (t_q, _, c_q), (t_j, _, c_j) = fits["quiet"], fits["jump"]
    true_q, true_j = _nominal_truth(t_q), _nominal_truth(t_j)
    se = c_q["se"].to_numpy()
    for c, tv in ((c_q, true_q), (c_j, true_j)):
        assert np.all(np.abs(c["value"].to_numpy() - tv) < 4.0 * se)
    moved = c_j["value"].to_numpy() - c_q["value"].to_numpy()
    idx = [ACC_PARAMS.index(n) for n in JUMP]
    assert np.all(np.abs(moved[idx] - (true_j - true_q)[idx]) < se[idx])
    assert np.all(np.abs((true_j - true_q)[idx]) > 5.0 * se[idx])
