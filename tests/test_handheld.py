"""Hand-held calibration: simulated random poses with free rotations between them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from strapcal.errors import FitError
from strapcal.fit.handheld import fit_handheld, integrate_motions
from strapcal.models import acc_inverse, gyr_inverse

P_ACC = np.r_[1e-3, -2e-3, 5e-4, 0.05, -0.03, 0.08, 0.01, -0.005, 0.003, 0, 0, 0]
Q_GYR = np.r_[2e-3, -1e-3, 3e-3, -2e-3, 1e-3, 4e-3, 0.5, -0.3, 0.2, 0.02, -0.01, 0.015]
SNL = {"S_nl_x": 0.0, "S_nl_y": 0.0, "S_nl_z": 0.0}


def _exp(phi):
    a = np.linalg.norm(phi)
    if a < 1e-12:
        return np.eye(3)
    k = phi / a
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K


def _log(R):
    c = max(-1.0, min(1.0, (np.trace(R) - 1) / 2))
    a = math.acos(c)
    if a < 1e-12:
        return np.zeros(3)
    return (
        a / (2 * math.sin(a)) * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    )


def simulate_handheld(
    *,
    seed,
    n_poses=37,
    fs=100.0,
    t_static=6.0,
    t_move=7.5,
    p_acc,
    q_gyr,
    sd_acc=0.02,
    sd_gyr=0.05,
    g=9.81,
):
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    # random orientations (world from body), each motion in two constant-rate legs
    Rs = [np.eye(3)]
    for _ in range(n_poses - 1):
        v = rng.normal(size=3)
        v *= rng.uniform(0.6, 2.2) / np.linalg.norm(v)
        Rs.append(Rs[-1] @ _exp(v))
    ns, nm = int(t_static * fs), int(t_move * fs)
    w_true, f_true, static = [], [], []
    i = 0
    for k in range(n_poses):
        up = Rs[k].T @ np.array([0, 0, g])
        w_true.append(np.zeros((ns, 3)))
        f_true.append(np.tile(up, (ns, 1)))
        static.append((i, i + ns))
        i += ns
        if k == n_poses - 1:
            break
        rel = Rs[k].T @ Rs[k + 1]
        mid = _exp(rng.normal(size=3) * 0.4)
        legs = [mid, mid.T @ rel]
        R = Rs[k].copy()
        for leg in legs:
            n = nm // 2
            w = _log(leg) * fs / n  # body rate rad/s, constant over the leg
            w_true.append(np.tile(np.degrees(w), (n, 1)))
            Rl = [R @ _exp(w / fs * j) for j in range(n)]
            f_true.append(np.array([Rj.T @ np.array([0, 0, g]) for Rj in Rl]))
            R = R @ leg
            i += n
    w_true = np.vstack(w_true)
    f_true = np.vstack(f_true)
    n = w_true.shape[0]
    t = np.arange(n) / fs
    w_o = gyr_inverse(q_gyr, w_true) + rng.normal(scale=sd_gyr, size=(n, 3))
    f_o = acc_inverse(p_acc, f_true) + rng.normal(scale=sd_acc, size=(n, 3))
    return t, f_o, w_o, np.array(static)


def test_integration_matches_closed_form() -> None:
    w = np.array([0.3, -0.2, 0.5])  # rad/s, constant
    rates = np.tile(w, (1, 64, 1))
    dt = np.full((1, 64), 0.01)
    total, suffix = integrate_motions(rates, dt)
    np.testing.assert_allclose(total[0], _exp(w * 0.64), atol=1e-12)
    assert suffix.shape == (1, 64, 4) and suffix[0, -1, 0] == 1.0


def test_handheld_recovers_truth_within_stated_uncertainty() -> None:
    t, f, w, st = simulate_handheld(
        seed=3, n_poses=16, t_static=3.0, t_move=4.0, p_acc=P_ACC, q_gyr=Q_GYR
    )
    fit = fit_handheld(t=t, f_o=f, w_o=w, static=st, g_local=9.81, acc_fixed=SNL)
    assert fit.converged and fit.rank == 9
    se = np.array([fit.gyr_se[n] for n in fit.gyr_params])
    z = np.abs(fit.gyr_vector - Q_GYR) / se
    assert np.all(z < 4.5), z
    acc = np.array([fit.acc.params[n] or 0.0 for n in fit.acc.names])
    assert np.max(np.abs(acc[:9] - P_ACC[:9])) < 5e-3
    assert fit.residual_rms_deg < 0.2


def test_saturated_motion_is_dropped_and_too_few_poses_refused() -> None:
    t, f, w, st = simulate_handheld(
        seed=4, n_poses=14, t_static=2.0, t_move=3.0, p_acc=P_ACC, q_gyr=Q_GYR
    )
    sat = np.zeros(len(t), dtype=bool)
    sat[st[2, 1] + 5] = True
    fit = fit_handheld(t=t, f_o=f, w_o=w, static=st, g_local=9.81, saturated=sat, acc_fixed=SNL)
    assert fit.dropped == ((2, "saturated gyro samples"),)
    assert fit.n_motions == 12
    with pytest.raises(FitError, match="at least 9"):
        fit_handheld(t=t, f_o=f, w_o=w, static=st[:8], g_local=9.81)


def test_stage_on_simulated_session_matches_simulator_truth() -> None:
    import polars as pl

    from strapcal.sim import draw_unit, get_preset, truth_coefficients
    from strapcal.stages.gyro_static import EXAMPLES, handheld

    ctx, params = EXAMPLES["fit.handheld"]()
    out = handheld(ctx, params)["coefficients"]
    unit = draw_unit(get_preset("consumer_mems"), unit="imu-1", seed=5)
    truth = truth_coefficients(unit, unit="imu-1", session="s1", relative_to="nominal")
    j = out.join(
        truth.select("sensor", "parameter", pl.col("value").alias("truth")),
        on=["sensor", "parameter"],
    )
    gyr = j.filter((pl.col("sensor") == "gyr") & pl.col("observable"))
    assert gyr.height == 12
    z = ((gyr["value"] - gyr["truth"]).abs() / gyr["se"]).to_numpy()
    assert np.all(z < 5), dict(zip(gyr["parameter"], z, strict=True))


def _pose_means(seed: int, n_poses: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Static means and their standard errors of a short simulated hand-held session."""
    t, f, _, st = simulate_handheld(
        seed=seed, n_poses=n_poses, t_static=2.0, t_move=1.0, p_acc=P_ACC, q_gyr=Q_GYR
    )
    means = np.array([f[a:b].mean(axis=0) for a, b in st])
    se = np.array([f[a:b].std(axis=0, ddof=1) / math.sqrt(b - a) for a, b in st])
    return means, se


def test_stated_uncertainty_matches_the_scatter_over_noise_draws() -> None:
    """Over repeated simulations (random poses and noise), the errors of every estimated parameter
    (both triads) have the spread the fit states: mean z^2 near 1, no parameter far off."""
    z2 = []
    for s in range(16):
        t, f, w, st = simulate_handheld(
            seed=(5, s), n_poses=14, t_static=1.5, t_move=2.0, p_acc=P_ACC, q_gyr=Q_GYR
        )
        fit = fit_handheld(t=t, f_o=f, w_o=w, static=st, g_local=9.81, acc_fixed=SNL)
        assert fit.converged and fit.rank == 9
        est = np.r_[[fit.acc.params[n] for n in fit.acc.names[:9]], fit.gyr_vector]
        se = np.r_[[fit.acc.se[n] for n in fit.acc.names[:9]], list(fit.gyr_se.values())]
        z2.append(((est - np.r_[P_ACC[:9], Q_GYR]) / se.astype(float)) ** 2)
    z2 = np.array(z2)
    assert 0.7 < z2.mean() < 1.35, z2.mean()
    assert np.all(z2.mean(axis=0) < 2.5), z2.mean(axis=0)
