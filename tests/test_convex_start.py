"""The closed-form start of the convex fits: exact without active bounds, bounded when active.

A fit whose bound is active must equal the fit with that parameter held on the bound (the
constrained optimum of a smooth problem), whichever variant; without active bounds a single
convex step verifies the start.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench_modules import load_benchmark
from strapcal.fit.convex import DEFAULT_ACC_BOUNDS, fit_acc_convex, solve_scp
from strapcal.fit.residuals import acc_norm_jacobian, acc_norm_residual
from strapcal.fit.triad import fit_acc_triad
from strapcal.models import ACC_PARAMS

#: The benchmark's 18-position schedule, truth and noisy segment means.
_bc = load_benchmark("convex")
G, SNL, TRUTH, _data = _bc.G0, _bc.SNL, _bc.TRUTH, _bc.data

DS_X = 6  # index of dS_x; truth 0.01, bound 0.0095 is about 7 standard errors inside it


def test_no_active_bound_is_verified_by_one_convex_step() -> None:
    f = _data(31)
    fit = fit_acc_convex(f_o=f, g_local=G, sigma=2e-3, bounds=DEFAULT_ACC_BOUNDS, fixed=SNL)
    ref = fit_acc_triad(f, sigma=np.full((18, 3), 2e-3), g_local=G, fixed=dict.fromkeys(SNL, 0.0))
    assert fit.converged and not fit.active and fit.n_iter == 1
    np.testing.assert_allclose(fit.params, ref.vector, atol=1e-9)


def test_active_bound_equals_triad_lm_held_on_the_bound() -> None:
    f = _data(32)
    bounds = {**DEFAULT_ACC_BOUNDS, "dS_x": (-0.15, 0.0095)}
    fit = fit_acc_convex(f_o=f, g_local=G, sigma=2e-3, bounds=bounds, fixed=SNL)
    held = {**dict.fromkeys(SNL, 0.0), "dS_x": 0.0095}
    ref = fit_acc_triad(f, sigma=np.full((18, 3), 2e-3), g_local=G, fixed=held)
    assert fit.converged
    assert [(a.parameter, a.bound) for a in fit.active] == [("dS_x", "upper")]
    assert fit.value("dS_x") == 0.0095
    np.testing.assert_allclose(fit.params, ref.vector, atol=1e-8)
    assert np.isnan(fit.se[DS_X])  # held on a bound: no Gaussian uncertainty


def test_huber_active_bound_equals_huber_held_on_the_bound() -> None:
    f = _data(33)
    f[7] *= 1.03  # a knocked pose: rejected
    bounds = {**DEFAULT_ACC_BOUNDS, "dS_x": (-0.15, 0.0095)}
    fit = fit_acc_convex(f_o=f, g_local=G, sigma=2e-3, bounds=bounds, fixed=SNL, variant="huber")
    start = np.zeros(12)
    start[DS_X] = 0.0095
    held = fit_acc_convex(
        f_o=f,
        g_local=G,
        sigma=2e-3,
        p0=start,
        bounds={k: v for k, v in bounds.items() if k != "dS_x"},
        fixed=(*SNL, "dS_x"),
        variant="huber",
    )
    assert fit.converged and held.converged and not held.active
    assert [(a.parameter, a.bound) for a in fit.active] == [("dS_x", "upper")]
    np.testing.assert_allclose(fit.params, held.params, atol=1e-8)
    np.testing.assert_array_equal(fit.outliers, held.outliers)
    assert fit.outliers[7]


def test_l1_active_bound_satisfies_the_optimality_conditions() -> None:
    """Sub-gradient (KKT) conditions of the L1 fit with an active bound, from its definition:
    squares plus ``lambda_j |theta_j|`` with ``lambda_j = 2 l1_weight / se_j`` at the start."""
    f = _data(34)
    bounds = {**DEFAULT_ACC_BOUNDS, "dS_x": (-0.15, 0.0095)}
    weight = 5.0  # theta_zx (truth 8e-4, about 4 standard errors) is set to zero
    fit = fit_acc_convex(
        f_o=f, g_local=G, sigma=2e-3, bounds=bounds, fixed=SNL, variant="l1", l1_weight=weight
    )
    assert fit.converged
    assert [(a.parameter, a.bound) for a in fit.active] == [("dS_x", "upper")]
    free = np.arange(9)
    jw0 = acc_norm_jacobian(np.zeros(12), f, G)[:, free] / 2e-3
    se0 = np.sqrt(np.diag(np.linalg.inv(jw0.T @ jw0)))[:3]
    lam = 2.0 * weight / se0
    jw = acc_norm_jacobian(fit.params, f, G)[:, free] / 2e-3
    grad = 2.0 * jw.T @ (acc_norm_residual(fit.params, f, G) / 2e-3)  # of the squares
    unit = np.linalg.norm(jw, axis=0)  # gradients per standard-error-sized step
    theta = fit.params[:3]
    zero = theta == 0.0
    assert zero.tolist() == [False, False, True]
    np.testing.assert_allclose(
        (grad[:3] + lam * np.sign(theta))[~zero] / unit[:3][~zero], 0.0, atol=1e-6
    )
    assert np.all(np.abs(grad[:3][zero]) <= lam[zero] * (1 + 1e-6))
    np.testing.assert_allclose(
        np.delete(grad[3:9], DS_X - 3) / np.delete(unit[3:9], 3), 0, atol=1e-6
    )
    assert grad[DS_X] < 0  # the cost falls towards larger dS_x: the upper bound holds it


def test_coupled_bounds_release_the_one_not_needed() -> None:
    """Both parameters leave the box unconstrained, but only one bound binds: the start puts
    both on their bounds, and the fit must release the second."""
    h = np.array([[1.0, -0.9], [-0.9, 1.0]])
    a = np.vstack([np.linalg.cholesky(h).T, np.zeros((1, 2))])  # a.T a = h
    p_star = np.array([3.0, 1.5])
    b = a @ p_star
    fit = solve_scp(
        residual=lambda p: a @ p - b,
        jacobian=lambda p: a,
        p0=np.zeros(2),
        names=("u", "v"),
        sigma=1.0,
        bounds={"u": (-1.0, 1.0), "v": (-1.0, 1.0)},
    )
    # u on its upper bound; v = v* - (h_vu / h_vv) (u - u*) = 1.5 - 0.9 * 2 = -0.3, inside
    np.testing.assert_allclose(fit["params"], [1.0, -0.3], atol=1e-9)
    assert [(c.parameter, c.bound) for c in fit["active"]] == [("u", "upper")]
    assert fit["converged"]


def _huber_cost(x: np.ndarray, f: np.ndarray, free: np.ndarray) -> tuple[float, np.ndarray]:
    """Exact nonlinear Huber cost (delta 2, whitened by 2e-3) and its gradient."""
    p = np.zeros(12)
    p[free] = x
    e = acc_norm_residual(p, f, G) / 2e-3
    a = np.abs(e)
    cost = float(np.sum(np.where(a <= 2.0, e * e, 4.0 * a - 4.0)))
    jw = acc_norm_jacobian(p, f, G)[:, free] / 2e-3
    return cost, jw.T @ (2.0 * np.clip(e, -2.0, 2.0))


def test_huber_bound_far_inside_the_truth_converges_to_the_constrained_optimum() -> None:
    """Truth dS_x = 0.01, bound 0.005: the bound leaves the x poses 10-35 standard errors off,
    beyond the Huber threshold, and the cost is curved in those directions only by the
    residuals' second derivatives. The fit must still reach the bounded minimiser in a few
    steps, not drop the x poses as gross outliers, and match a general-purpose minimiser."""
    from scipy.optimize import minimize

    f = _data(4)
    bounds = {**DEFAULT_ACC_BOUNDS, "dS_x": (-0.15, 0.005)}
    fit = fit_acc_convex(f_o=f, g_local=G, sigma=2e-3, bounds=bounds, fixed=SNL, variant="huber")
    assert fit.converged and fit.n_iter <= 10
    assert [(a.parameter, a.bound) for a in fit.active] == [("dS_x", "upper")]
    free = np.arange(9)
    lo = np.array([bounds[n][0] for n in ACC_PARAMS[:9]])
    hi = np.array([bounds[n][1] for n in ACC_PARAMS[:9]])
    cost, grad = _huber_cost(fit.params[free], f, free)
    # first-order conditions: no gradient in the free parameters (per standard-error step),
    # the cost falls beyond the upper bound of dS_x
    unit = np.linalg.norm(acc_norm_jacobian(fit.params, f, G)[:, free] / 2e-3, axis=0)
    np.testing.assert_allclose(np.delete(grad / unit, DS_X), 0.0, atol=1e-6)
    assert grad[DS_X] < 0
    ref = minimize(
        lambda x: _huber_cost(x, f, free),
        np.zeros(9),
        jac=True,
        method="L-BFGS-B",
        bounds=list(zip(lo, hi, strict=True)),
        options={"maxiter": 20000, "ftol": 1e-16, "gtol": 1e-12},
    )
    assert cost <= ref.fun * (1 + 1e-12)
    np.testing.assert_allclose(fit.params[free] * unit, ref.x * unit, atol=1e-3)
    # the rows the bound holds off are down-weighted, not rejected: all 18 rows still count
    assert cost == pytest.approx(fit.cost, rel=1e-12)


def test_null_step_certificate_agrees_with_the_convex_solve() -> None:
    """The closed-form test that the convex step would not move (used to skip the step of a
    pass that only finds the gross rows) is exact: it holds at the solved minimiser of random
    bounded Huber step problems, fails a hundredth of a standard error away, and wherever it
    holds the solved step is within the tolerance of zero."""
    import cvxpy as cp

    from strapcal.fit.convex import _huber_step_is_null

    def solve(a: np.ndarray, e: np.ndarray, lo: np.ndarray) -> np.ndarray:
        d = cp.Variable(a.shape[1])
        on = np.isfinite(lo)
        cons = [d[np.flatnonzero(on)] >= lo[on]] if on.any() else []
        prob = cp.Problem(cp.Minimize(cp.sum(cp.huber(e + a @ d, 2.0))), cons)
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        out = np.asarray(d.value, dtype=float)
        snap = on & (np.abs(out - lo) < 1e-8)
        out[snap] = lo[snap]  # exactly on the bound, as the fit clips it
        return out

    rng = np.random.default_rng(5)
    held = 0
    for trial in range(30):
        a = rng.normal(size=(18, 5))
        a /= np.linalg.norm(a, axis=0)
        e = rng.normal(size=18) * 1.5
        e[trial % 18] += 30.0  # a gross row
        lo = np.where(rng.random(5) < 0.4, -0.05, -np.inf)
        hi = np.full(5, np.inf)
        d0 = solve(a, e, lo)
        held += int(np.any(d0 == lo))
        z, lo_z = e + a @ d0, lo - d0  # the problem seen from its minimiser
        assert _huber_step_is_null(a, z, 2.0, lo=lo_z, hi=hi, tol=1e-6)
        assert np.max(np.abs(solve(a, z, lo_z))) < 1e-6
        v = 0.01 * rng.normal(size=5)
        v[lo_z == 0] = -np.abs(v[lo_z == 0])  # a feasible point, v off the minimiser
        moved = z - a @ v
        assert not _huber_step_is_null(a, moved, 2.0, lo=lo_z + v, hi=hi, tol=1e-6)
        assert not _huber_step_is_null(a, e, 2.0, lo=lo, hi=hi, tol=1e-6)
    assert held >= 3  # some minimisers sit on a bound (multipliers checked)
