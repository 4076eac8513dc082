"""Triad norm / vector fits against simulated segment means with known coefficients."""

from __future__ import annotations

import numpy as np
import pytest

from strapcal.errors import FitError
from strapcal.fit.gravity import local_gravity
from strapcal.fit.triad import GYR_GAUGE, fit_acc_triad, fit_gyr_triad, gyr_gauge_equivalent
from strapcal.models import ACC_PARAMS, GYR_PARAMS, acc_forward, acc_inverse, gyr_inverse
from strapcal.schemas import COEFFICIENTS, check_frame

G = 9.80620
R2 = np.sqrt(0.5)
SIX = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)


def _halfway() -> np.ndarray:
    out = []
    for i, j in [(0, 1), (1, 2), (0, 2)]:
        for si in (1, -1):
            for sj in (1, -1):
                v = np.zeros(3)
                v[i], v[j] = si * R2, sj * R2
                out.append(v)
    return np.array(out)


EIGHTEEN = np.vstack([SIX, _halfway()])
P_ACC = np.array([0.01, -0.02, 0.015, 0.04, -0.03, 0.05, 0.01, -0.005, 0.02, 1e-3, -2e-3, 5e-4])
Q_GAUGE = np.array([0.0, 0.02, -0.01, 0.0, 0.0, 0.015, 0.5, -0.8, 1.2, 0.01, -0.02, 0.03])
Q_FULL = np.array([0.01, 0.02, -0.01, -0.02, 0.005, 0.015, 0.5, -0.8, 1.2, 0.01, -0.02, 0.03])


def _acc_segments(p, dirs, sigma, rng=None):
    f_o = acc_inverse(p, G * dirs)
    if rng is not None:
        f_o = f_o + rng.normal(0.0, sigma, f_o.shape)
    return f_o, np.full(f_o.shape, sigma)


def test_ideal_sensor_gives_identity_and_zero_bias():
    f_o, s = _acc_segments(np.zeros(12), EIGHTEEN, 1e-3)
    fit = fit_acc_triad(f_o, sigma=s, g_local=G)
    assert fit.converged is True
    assert all(fit.observable.values())
    np.testing.assert_allclose([fit.params[p] for p in ACC_PARAMS], 0.0, atol=1e-12)
    np.testing.assert_allclose(acc_forward(fit.vector, f_o), G * EIGHTEEN, atol=1e-10)


def test_noise_free_eighteen_positions_recover_truth():
    f_o, s = _acc_segments(P_ACC, EIGHTEEN, 1e-3)
    fit = fit_acc_triad(f_o, sigma=s, g_local=G)
    assert fit.rank == 12
    for i, name in enumerate(ACC_PARAMS):
        assert fit.params[name] == pytest.approx(P_ACC[i], abs=1e-9), name
    assert fit.residual_rms_after < 1e-10 < fit.residual_rms_before
    coeffs = fit.to_coefficients(unit="u1", session="s1", temp_c=25.0)
    check_frame(coeffs, COEFFICIENTS, name="coefficients")
    assert coeffs.height == 12 and coeffs["uom"].to_list()[3] == "m/s^2"


def test_six_poses_report_angles_and_bias_nonlinearity_confounding():
    f_o, s = _acc_segments(P_ACC, SIX, 1e-3, np.random.default_rng(3))
    fit = fit_acc_triad(f_o, sigma=s, g_local=G)
    for name in ("theta_yz", "theta_xy", "theta_zx"):
        assert fit.observable[name] is False and fit.params[name] is None and fit.se[name] is None
    for ax in "xyz":
        assert not fit.observable[f"b_{ax}"] and not fit.observable[f"S_nl_{ax}"]
        assert fit.observable[f"dS_{ax}"]
        assert any(f"b_{ax} and S_nl_{ax} are confounded" in n for n in fit.notes)
    # the determined combination: the two z poses read f_o = +-g (1 + dS_z) - b_z - S_nl_z f_o^2,
    # which fixes b_z + S_nl_z mean(f_o^2); the label's g^2 is that mean to first order only
    # (it differs by 2 dS_z g^2 S_nl_z = 2e-3 here, 3 standard errors)
    combos = {label.split(" + ")[0]: (v, se) for label, v, se in fit.combinations}
    v, se = combos["b_z"]
    f_z = acc_inverse(P_ACC, G * SIX[4:6])[:, 2]  # the noise-free z outputs of the z poses
    assert v == pytest.approx(P_ACC[5] + np.mean(f_z**2) * P_ACC[11], abs=3 * se)
    # without the nonlinearity every combination is the bias itself, exactly
    p_lin = np.r_[P_ACC[:9], 0.0, 0.0, 0.0]
    f_lin, s_lin = _acc_segments(p_lin, SIX, 1e-3)
    lin = fit_acc_triad(f_lin, sigma=s_lin, g_local=G)
    np.testing.assert_allclose([v for _, v, _ in lin.combinations], p_lin[3:6], atol=1e-10)
    with pytest.raises(FitError, match="cannot determine"):
        fit_acc_triad(f_o, sigma=s, g_local=G, unobservable="raise")


def test_one_step_is_biased_far_beyond_its_standard_error():
    rng = np.random.default_rng(np.random.SeedSequence(7))
    p = P_ACC.copy()
    p[3:6] = [0.3, -0.4, 0.7]
    p[6:9] = [0.02, -0.03, 0.05]
    f_o, s = _acc_segments(p, EIGHTEEN, 1e-3, rng)
    lm = fit_acc_triad(f_o, sigma=s, g_local=G)
    one = fit_acc_triad(f_o, sigma=s, g_local=G, method="paper_one_step")
    assert one.converged is None and one.n_iter == 1
    err_lm = abs(lm.params["b_z"] - p[5])
    err_one = abs(one.params["b_z"] - p[5])
    assert err_lm < 4 * lm.se["b_z"]
    assert err_one > 10 * lm.se["b_z"]


def test_intervals_cover_truth_in_small_monte_carlo():
    rng = np.random.default_rng(np.random.SeedSequence(11))
    hits, total = 0, 0
    for _ in range(60):
        f_o, s = _acc_segments(P_ACC, EIGHTEEN, 2e-3, rng)
        fit = fit_acc_triad(f_o, sigma=s, g_local=G)
        for i, name in enumerate(ACC_PARAMS):
            hits += abs(fit.params[name] - P_ACC[i]) < 1.96 * fit.se[name]
            total += 1
    assert 0.85 < hits / total < 0.995


def test_gyro_norm_fit_reports_exactly_the_gauge_angles_unobservable():
    w_ref = 100.0 * EIGHTEEN
    w_o = gyr_inverse(Q_GAUGE, w_ref)
    fit = fit_gyr_triad(w_o, sigma=np.full(w_o.shape, 0.01), w_ref=w_ref, residual="norm")
    assert {n for n, ok in fit.observable.items() if not ok} == set(GYR_GAUGE)
    for i, name in enumerate(GYR_PARAMS):
        if name not in GYR_GAUGE:
            assert fit.params[name] == pytest.approx(Q_GAUGE[i], abs=1e-9), name


def test_gyro_norm_fit_of_a_general_unit_estimates_its_gauge_equivalent():
    w_ref = 100.0 * EIGHTEEN
    w_o = gyr_inverse(Q_FULL, w_ref)
    fit = fit_gyr_triad(w_o, sigma=np.full(w_o.shape, 0.01), w_ref=w_ref, residual="norm")
    q_gauge = gyr_gauge_equivalent(Q_FULL)
    assert q_gauge[1] != pytest.approx(Q_FULL[1], abs=1e-4)  # the gauge really moves the angles
    for i, name in enumerate(GYR_PARAMS):
        if name not in GYR_GAUGE:
            assert fit.params[name] == pytest.approx(q_gauge[i], abs=1e-9), name
    # same rate norms for any direction
    dirs = np.random.default_rng(2).normal(size=(20, 3))
    from strapcal.models import gyr_forward

    np.testing.assert_allclose(
        np.linalg.norm(gyr_forward(q_gauge, dirs), axis=1),
        np.linalg.norm(gyr_forward(Q_FULL, dirs), axis=1),
        rtol=1e-12,
    )


def test_gyro_vector_fit_observes_all_six_angles():
    w_ref = 100.0 * EIGHTEEN
    w_o = gyr_inverse(Q_FULL, w_ref)
    fit = fit_gyr_triad(w_o, sigma=np.full(w_o.shape, 0.01), w_ref=w_ref, residual="vector")
    assert all(fit.observable.values()) and fit.rank == 12
    for i, name in enumerate(GYR_PARAMS):
        assert fit.params[name] == pytest.approx(Q_FULL[i], abs=1e-9), name


def test_gyro_auto_uses_vector_residual_when_spin_axis_is_vertical():
    w_ref = 100.0 * EIGHTEEN
    w_o = gyr_inverse(Q_FULL, w_ref)
    gravity = 9.8 * EIGHTEEN  # spin axis vertical: the accelerometer sees gravity along it
    fit = fit_gyr_triad(w_o, sigma=np.full(w_o.shape, 0.01), w_ref=w_ref, gravity=gravity)
    assert fit.residual_kind == "vector" and all(fit.observable.values())
    tilted = np.roll(gravity, 1, axis=1)
    fit2 = fit_gyr_triad(w_o, sigma=np.full(w_o.shape, 0.01), w_ref=w_ref, gravity=tilted)
    assert fit2.residual_kind == "norm"


def test_single_axis_rate_table_observes_only_biases_and_scales():
    rates = np.array([-150, -120, -90, -60, -30, 30, 60, 90, 120, 150], float)
    w_ref = np.vstack([np.outer(rates, e) for e in np.eye(3)])
    rng = np.random.default_rng(5)
    w_o = gyr_inverse(Q_GAUGE, w_ref) + rng.normal(0, 0.01, w_ref.shape)
    fit = fit_gyr_triad(w_o, sigma=np.full(w_o.shape, 0.01), w_ref=w_ref, residual="norm")
    observed = {n for n, ok in fit.observable.items() if ok}
    assert observed == {"b_x", "b_y", "b_z", "dS_x", "dS_y", "dS_z"}
    assert any("only biases and effective scales" in n for n in fit.notes)
    for name in ("b_x", "b_y", "b_z"):
        i = GYR_PARAMS.index(name)
        assert fit.params[name] == pytest.approx(Q_GAUGE[i], abs=5 * fit.se[name])


@pytest.mark.parametrize(
    ("dirs", "match"),
    [
        (SIX[:4], "distinct"),  # fewer poses than the bias and scale of 3 axes need
        (np.tile([[0.0, 0.0, 1.0]], (12, 1)), "distinct"),  # identical poses
        (
            np.array([[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0, 2 * np.pi, 12, False)]),
            "coplanar",
        ),
    ],
)
def test_bad_acc_geometry_raises(dirs, match):
    f_o, s = _acc_segments(np.zeros(12), dirs, 1e-3)
    with pytest.raises(FitError, match=match):
        fit_acc_triad(f_o, sigma=s, g_local=G)


def test_one_rate_raises():
    w_ref = np.tile([[0.0, 0.0, 90.0]], (6, 1))
    with pytest.raises(FitError, match="one rate"):
        fit_gyr_triad(w_ref.copy(), sigma=np.full((6, 3), 0.01), w_ref=w_ref)


def test_non_convergence_raises():
    f_o, s = _acc_segments(P_ACC, EIGHTEEN, 1e-3)
    # data at 3 g from an absurd start: no convergence within the evaluation budget
    with pytest.raises(FitError, match="converge"):
        fit_acc_triad(f_o * 3.0, sigma=s, g_local=G, p0=np.full(12, 0.5))


def test_local_gravity_known_values():
    assert local_gravity(latitude_deg=45.0, height_m=0.0) == pytest.approx(9.80620, abs=5e-6)
    assert local_gravity(latitude_deg=0.0) == pytest.approx(9.7803253359, abs=1e-9)
    # free-air gradient about -3.086e-6 s^-2 per metre
    d = local_gravity(latitude_deg=45.0, height_m=100.0) - local_gravity(latitude_deg=45.0)
    assert d == pytest.approx(-3.086e-4, rel=2e-3)


def test_levenberg_marquardt_reaches_scipys_optimum_from_a_far_start() -> None:
    """The triad fits' numpy minimiser against an independent one (scipy's MINPACK LM) on a
    badly scaled nonlinear problem: the same optimum, to far below the standard errors."""
    from scipy.optimize import least_squares

    from strapcal.fit.triad import levenberg_marquardt

    rng = np.random.default_rng(4)
    t = np.linspace(0.0, 4.0, 60)
    y = 3e3 * np.exp(-0.7 * t) + 2e-3 * t + rng.normal(0.0, 5.0, t.size)

    def fun(x: np.ndarray) -> np.ndarray:
        return (x[0] * np.exp(x[1] * t) + x[2] * t - y) / 5.0

    def jac(x: np.ndarray) -> np.ndarray:
        e = np.exp(x[1] * t)
        return np.stack([e, x[0] * t * e, t], axis=1) / 5.0

    x0 = np.array([1.0, 0.1, 0.0])
    x, _, _ = levenberg_marquardt(fun, jac, x0, what="test")
    ref = least_squares(fun, x0, jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    se = np.sqrt(np.diag(np.linalg.inv(jac(ref).T @ jac(ref))))
    assert np.all(np.abs(x - ref) < 1e-6 * se), (x, ref, se)
