"""Sequential convex triad fits: agreement with triad_lm, bounds, Huber, L1, DPP caching."""

from __future__ import annotations

import numpy as np
import pytest

from bench_modules import load_benchmark
from strapcal.errors import ConfigError
from strapcal.fit.convex import compiled_problem_count, fit_acc_convex
from strapcal.fit.triad import fit_acc_triad
from strapcal.models import acc_inverse

#: The benchmark's 18-position schedule, truth and noisy segment means.
_bc = load_benchmark("convex")
G, SNL, TRUTH = _bc.G0, _bc.SNL, _bc.TRUTH
_eighteen, _data = _bc.eighteen, _bc.data


def test_box_without_active_bounds_equals_triad_lm() -> None:
    f = _data(1)
    ref = fit_acc_triad(f, sigma=np.full((18, 3), 2e-3), g_local=G, fixed=dict.fromkeys(SNL, 0.0))
    fit = fit_acc_convex(
        f_o=f, g_local=G, sigma=2e-3, fixed=SNL, bounds={"b_x": (-1.0, 1.0), "dS_z": (-0.1, 0.1)}
    )
    assert fit.converged and not fit.active
    np.testing.assert_allclose(fit.params, ref.vector, atol=1e-6)
    # one observability analysis and one misfit rule: the same standard errors, for seeds whose
    # scatter is under and over the misfit threshold alike
    for seed in range(1, 9):
        f_s = _data(seed)
        r = fit_acc_triad(
            f_s, sigma=np.full((18, 3), 2e-3), g_local=G, fixed=dict.fromkeys(SNL, 0.0)
        )
        c = fit_acc_convex(f_o=f_s, g_local=G, sigma=2e-3, fixed=SNL, bounds={"b_x": (-1.0, 1.0)})
        se_ref = np.array([r.se[n] or np.nan for n in r.names])
        np.testing.assert_allclose(c.se[:9], se_ref[:9], rtol=1e-4)
    # and the fit recovers the truth within a few standard errors
    z = np.abs(fit.params[:9] - TRUTH[:9]) / fit.se[:9]
    assert np.all(z < 5)


def test_bounds_hold_when_noise_pushes_out() -> None:
    truth = TRUTH.copy()
    truth[3] = 0.0  # b_x right on the lower bound
    hits = 0
    for seed in range(6):
        f = _data(10 + seed, truth, sd=5e-3)
        fit = fit_acc_convex(f_o=f, g_local=G, sigma=5e-3, fixed=SNL, bounds={"b_x": (0.0, 1.0)})
        free = fit_acc_convex(f_o=f, g_local=G, sigma=5e-3, fixed=SNL)
        assert fit.value("b_x") >= -1e-12
        if free.value("b_x") < 0:
            hits += 1
            assert [a.parameter for a in fit.active] == ["b_x"]
            cons = fit.constraints_frame(unit="u", session="s")
            row = cons.filter((cons["parameter"] == "b_x") & (cons["bound"] == "lower"))
            assert row["active"].to_list() == [True]
    assert hits >= 1  # the noise did push the unconstrained estimate out at least once


def test_huber_ignores_one_bumped_pose() -> None:
    f = _data(3)
    clean = fit_acc_convex(f_o=np.delete(f, 7, axis=0), g_local=G, sigma=2e-3, fixed=SNL)
    bumped = f.copy()
    bumped[7] *= 1.03  # a knocked pose: 0.3 m/s^2 off in norm, 150 standard errors
    box = fit_acc_convex(f_o=bumped, g_local=G, sigma=2e-3, fixed=SNL)
    hub = fit_acc_convex(f_o=bumped, g_local=G, sigma=2e-3, fixed=SNL, variant="huber")
    se = clean.se[:9]
    assert np.max(np.abs(box.params[:9] - clean.params[:9]) / se) > 30
    # a gross outlier (beyond reject_sigma) gets zero weight: the fit is the one without the
    # pose, to the solver's tolerance (bounded Huber influence alone would leave about 1 se)
    assert np.max(np.abs(hub.params[:9] - clean.params[:9]) / se) < 1e-6
    np.testing.assert_allclose(hub.se[:9], se, rtol=1e-6)
    assert np.flatnonzero(hub.outliers).tolist() == [7]


def test_l1_zeroes_absent_misalignment() -> None:
    truth = TRUTH.copy()
    truth[0:3] = 0.0
    f = _data(4, truth)
    fit = fit_acc_convex(f_o=f, g_local=G, sigma=2e-3, fixed=SNL, variant="l1", l1_weight=3.0)
    assert np.count_nonzero(fit.params[0:3]) <= 1
    big = fit_acc_convex(f_o=_data(4), g_local=G, sigma=2e-3, fixed=SNL, variant="l1")
    assert np.all(np.abs(big.params[0:3]) > 0)  # real angles (>= 4 se) survive


def test_problems_compile_once_and_are_dpp() -> None:
    fit_acc_convex(f_o=_data(5), g_local=G, sigma=2e-3, fixed=SNL, variant="huber")
    n = compiled_problem_count()
    fit_acc_convex(f_o=_data(6), g_local=G, sigma=2e-3, fixed=SNL, variant="huber")
    assert compiled_problem_count() == n
    from strapcal.fit.convex import _CACHE

    assert all(c.problem.is_dpp() for c in _CACHE.values())


@pytest.mark.parametrize(
    ("bounds", "needle"),
    [
        ({"b_x": (0.2, 0.1)}, "lower 0.2 > upper 0.1"),
        ({"dS_y": (0.1, 0.2)}, "excludes the nominal"),
    ],
)
def test_infeasible_bounds_are_named(bounds: dict[str, tuple[float, float]], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        fit_acc_convex(f_o=_data(7), g_local=G, sigma=2e-3, bounds=bounds)


def test_six_poses_report_unobservable_angles() -> None:
    six = _eighteen()[:6]
    f = acc_inverse(TRUTH, six)
    fit = fit_acc_convex(f_o=f, g_local=G, sigma=2e-3)
    coef = fit.to_coefficients(unit="u", session="s")
    angles = coef.filter(coef["parameter"].is_in(["theta_yz", "theta_xy", "theta_zx"]))
    assert angles["observable"].to_list() == [False] * 3
    assert angles["value"].null_count() == 3


def test_gyro_vector_variant_recovers_rate_table_truth() -> None:
    from strapcal.fit.convex import fit_gyr_convex
    from strapcal.models import gyr_inverse

    q = np.r_[3e-3, -2e-3, 1e-3, 2e-3, -1e-3, 4e-3, 0.5, -0.3, 0.2, 0.02, -0.01, 0.015]
    d = _eighteen() / G * 100.0  # 18 rate vectors of 100 deg/s
    rng = np.random.default_rng(np.random.SeedSequence(8))
    w_o = gyr_inverse(q, d) + rng.normal(scale=0.01, size=d.shape)
    fit = fit_gyr_convex(w_o=w_o, w_ref=d, sigma=0.01, mode="vector", bounds={"dS_x": (-0.1, 0.1)})
    assert fit.converged and np.all(fit.observable)
    assert np.all(np.abs(fit.params - q) / fit.se < 5)


def test_gyro_norm_variant_drops_the_slow_plateaus_the_triad_fit_drops() -> None:
    """Rest plateaus carry no scale information for the norm residual: both fit frameworks leave
    them out by the same rule, so adding them changes nothing."""
    from strapcal.fit.convex import fit_gyr_convex
    from strapcal.fit.triad import fit_gyr_triad
    from strapcal.models import gyr_inverse

    q = np.r_[0, 0, 0, 2e-3, -1e-3, 4e-3, 0.5, -0.3, 0.2, 0.02, -0.01, 0.015]
    d = _eighteen() / G * 100.0
    rng = np.random.default_rng(np.random.SeedSequence(9))
    w_o = gyr_inverse(q, d) + rng.normal(scale=0.01, size=d.shape)
    rest = gyr_inverse(q, np.zeros((4, 3))) + rng.normal(scale=0.01, size=(4, 3))
    ref = np.linalg.norm(d, axis=1)
    fast = fit_gyr_convex(w_o=w_o, w_ref=ref, sigma=0.01, mode="norm")
    both = fit_gyr_convex(
        w_o=np.vstack([w_o, rest]), w_ref=np.r_[ref, np.zeros(4)], sigma=0.01, mode="norm"
    )
    np.testing.assert_allclose(both.params, fast.params, rtol=0, atol=1e-12)
    tri = fit_gyr_triad(
        np.vstack([w_o, rest]), sigma=0.01, w_ref=np.vstack([d, np.zeros((4, 3))]), residual="norm"
    )
    assert any("below 1 deg/s dropped" in n for n in tri.notes)
