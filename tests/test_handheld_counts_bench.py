"""Hand-held calibration from raw counts with no prior, through the acceptance benchmark's drivers.

``benchmarks/handheld_counts.py`` runs 200 seeds per variant; these tests run a few seeded
sessions of the same drivers and assert the same properties loosely: the stated 95 % intervals
cover the re-expressed truth, the stated standard errors equal the independent Cramer-Rao bound
of ``benchmarks/handheld.py``, and the optimum does not depend on the gyro scale the fit starts
from.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bench_modules import load_benchmark
from strapcal import protocols
from strapcal.models import G0, acc_forward, gyr_forward
from strapcal.segment.select import usable_segments

hc = load_benchmark("handheld_counts")


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("handheld_counts")


def test_protocol_is_a_free_schedule_with_poses_of_3_to_5_s() -> None:
    proto = protocols.parse(hc.protocol_text(3), source="test")
    assert proto.free_poses
    static = [s.duration_s for s in proto.steps if s.kind == "static"]
    assert static[0] == hc.REST_S and len(static) == 1 + hc.N_POSES
    assert min(static[1:]) >= 3.0 and max(static[1:]) <= 5.0
    assert max(static[1:]) - min(static[1:]) > 1.0  # varied, not one repeated duration
    assert hc.protocol_text(3) != hc.protocol_text(4)


def test_truth_in_fit_coordinates_is_the_true_calibrated_map(work: Path) -> None:
    """The re-expressed truth on the fit's data-derived conversions gives, sample by sample, the
    same calibrated outputs as the simulator's truth on its true conversions."""
    unit, samples, text = hc.user_session(5)
    fc = hc.calibrate_counts(samples, text, work)
    acc, gyr = hc.results_of(fc)
    assert acc.conversion.source.startswith("data") and gyr.conversion.source.startswith("data")
    ta, tg = hc.truth_in_fit_coordinates(
        acc,
        gyr,
        acc_params=unit.acc_params,
        gyr_params=unit.gyr_params,
        acc_conv=(unit.acc_sf, unit.acc_braw),
        gyr_conv=(unit.gyr_sf, unit.gyr_braw),
    )
    xa = samples.select(["acc_x", "acc_y", "acc_z"]).to_numpy().astype(float)
    xg = samples.select(["gyr_x", "gyr_y", "gyr_z"]).to_numpy().astype(float)
    # the true per-axis conversions, Eq. (10) and (17)
    f_true = acc_forward(np.array(unit.acc_params), G0 * (xa - unit.acc_braw) / unit.acc_sf)
    w_true = gyr_forward(np.array(unit.gyr_params), (xg - unit.gyr_braw) / unit.gyr_sf)
    f_fit = acc_forward(ta, acc.conversion.to_physical(xa))
    w_fit = gyr_forward(tg, gyr.conversion.to_physical(xg))
    assert np.max(np.abs(f_fit - f_true)) < 1e-9 * np.max(np.abs(f_true))
    assert np.max(np.abs(w_fit - w_true)) < 1e-9 * np.max(np.abs(w_true))
    # and the fit is close to that truth: the conversions differ from the true ones by percent
    assert np.max(np.abs(w_fit - gyr_forward(gyr.vector, gyr.conversion.to_physical(xg)))) < 0.5


@pytest.fixture(scope="module")
def coverage(work: Path) -> dict[str, Any]:
    return hc.coverage(range(20), "snl0_white", work)


def test_intervals_cover_the_truth(coverage: dict[str, Any]) -> None:
    """20 sessions of the model the fit assumes (S_nl = 0, white noise): every parameter is
    estimated and the pooled coverage of estimate +- 1.96 se is about 95 %."""
    assert coverage["failed"] == []
    assert coverage["n_params"] == 21
    pooled = coverage["pooled"]
    assert pooled["n"] == 20 * 21
    assert 0.88 <= pooled["coverage"] <= 0.995, pooled
    assert 0.75 <= pooled["z_rms"] <= 1.25, pooled
    worst = min(p["coverage"] for p in coverage["per_parameter"].values())
    assert worst >= 0.7, coverage["per_parameter"]


def test_crlb_session_is_a_user_like_recording_in_counts() -> None:
    samples, truth, static = hc.crlb_session(1001)
    lengths = (static[:, 1] - static[:, 0]) / truth.fs
    assert lengths[0] == pytest.approx(hc.REST_S, abs=0.01)
    assert len(lengths) == 1 + hc.N_POSES
    assert lengths[1:].min() >= 3.0 - 1e-9 and lengths[1:].max() <= 5.0 + 1e-9
    acc = samples.select(["acc_x", "acc_y", "acc_z"]).to_numpy()
    assert np.all(acc == np.round(acc)) and np.all((acc > 0) & (acc < 65536))
    # a pose's mean counts are the declared conversion of its noise-free output
    a, b = static[3]
    want = hc.ACC_PER_MS2 * truth.f_o[a] + hc.U16_OFFSET
    assert np.allclose(acc[a:b].mean(axis=0), want, atol=5 * 12 / np.sqrt(b - a))


@pytest.fixture(scope="module")
def efficiency(work: Path) -> dict[str, Any]:
    return hc.efficiency(range(1000, 1005), work)


def test_stated_se_equals_the_independent_bound(efficiency: dict[str, Any]) -> None:
    """On sessions in counts calibrated with no prior, every stated se equals the bound of
    benchmarks/handheld.py (computed from the simulation's truth, not the fit's code)."""
    assert efficiency["failed"] == []
    assert efficiency["poses_detected"] == [1 + hc.N_POSES]
    assert efficiency["bound_derivative_check_rel_err"] < 1e-5
    lo, hi = efficiency["stated_over_bound_range"]
    assert lo >= 0.99 and hi <= 1.01, efficiency["stated_over_bound_range"]


def test_errors_are_the_size_of_the_bound(efficiency: dict[str, Any]) -> None:
    # 5 runs x 21 parameters: e'Fe/21 has mean 1 and a spread of about 0.14 for an efficient fit
    assert 0.6 <= efficiency["mahalanobis_mean_over_dof"] <= 1.6, efficiency
    assert 0.6 <= efficiency["ratio_median"] <= 1.4, efficiency


def test_start_scale_gives_the_same_optimum(work: Path) -> None:
    res = hc.start_scale(0, work)
    starts = res["starts"]
    assert len(starts) == 1 + 2 * len(hc.START_FACTORS)
    for label, v in starts.items():
        assert "error" not in v, (label, v)
        assert v["gyr_rel"] <= 1e-6 and v["acc_rel"] <= 1e-6, (label, v)
    assert res["max_rel"] <= 1e-6


def test_detected_poses_of_a_user_session(work: Path) -> None:
    """Every pose of a user-like session is found and used (the rest and 37 poses)."""
    _, samples, text = hc.user_session(7)
    fc = hc.calibrate_counts(samples, text, work)
    assert usable_segments(fc.segments, "static").height == 1 + hc.N_POSES
    assert fc.calibration.gyro_reason is None
