"""Hand-held calibration benchmark: accuracy against an independent Cramer-Rao bound, and speed.

Accuracy
    Monte Carlo over random poses (37 poses, 6 s still, two-leg free rotations of 7 s between
    them, exact kinematics, white Gaussian noise of 0.02 m/s^2 and 0.05 deg/s on every sample;
    300 runs by default). RMSE of every estimated parameter -- 9 accelerometer (S_nl known, held
    at 0) and 12 gyro -- against the Cramer-Rao bound, and, as a calibration check of the stated
    uncertainties, against the RMS of the fit's own standard errors.

The bound (:func:`residual_bound`) is computed at the TRUE parameters, poses and noise levels of
the simulation, independently of the fit's code: residuals are built from
:mod:`strapcal.models` (``acc_forward``, ``gyr_forward``) and the simulated orientations, not by
calling the fit's residual functions. The data the method sees reduce to

* the pose means ``m_k`` of the accelerometer (sufficient statistics of the still samples, noise
  ``sd_acc^2 / N_k I``), giving the norm residuals ``|F^p(m_k)| - g`` and the directions
  ``u_k = F^p(m_k) / |F^p(m_k)|``;
* the static gyro mean (noise ``sd_gyr^2 / N_static I``), giving ``mean(w_o) + b_g``;
* each motion's gyro samples (noise ``sd_gyr^2 I`` each), giving the direction residual
  ``r_k = E_k^T (u_{k+1} - R_k^T u_k)`` with ``R_k = prod_i exp([phi_i]x)``,
  ``phi_i = gyr_forward(q, w_o,i) dt`` and ``E_k`` a basis of the tangent plane of the true
  ``u_{k+1}``.

Linearised at the truth, ``r ~ J_theta dtheta + J_n n``; the residual covariance is
``Sigma_r = J_n Sigma_n J_n^T`` (a pose mean enters its norm and the two motions that share the
pose; a gyro sample enters only its own motion through
``dr_k/dphi_i = -E_k^T [v]x C_i^T J_r(phi_i)``, ``v = R_k^T u_k``, ``C_i`` the product after
sample ``i`` taken from the simulated orientations, ``J_r`` the SO(3) right Jacobian) and the
bound is ``(J_theta^T Sigma_r^-1 J_theta)^-1`` over all 21 parameters jointly. The derivatives
over ``theta`` and the means are central differences of the models;
:func:`check_bound_derivatives` compares the rotation derivatives with brute-force central
differences of the integrated residual (explicit products of Rodrigues rotations) and the
simulated kinematics with the gyro model before the Monte Carlo runs. Per-run bounds differ with
the random poses; the RMSE over runs is compared with the RMS of the per-run bound (``E e^2 >=
mean_runs CRLB``).

This is the bound for estimators that use these residuals. To first order it is also the bound of
the full-data likelihood of the samples the method uses, when the trajectory between poses is an
unknown nuisance: the still samples reduce to their means; a motion's gyro samples then inform
the parameters only through the rotation they integrate to, of which gravity sees two
components, the third (heading about gravity) being absorbed by the unknown orientation; the
direction residuals with their cross-covariance are a full set of nuisance-free combinations, so
weighted least squares on them equals the profile likelihood (linear Gaussian model). The
accelerometer samples during motions are not used by the method: in this simulation they are exact
gravity plus noise and would add information, but in a real hand-held session they carry unknown
linear acceleration, and with that as a free nuisance they add none.

The estimator's RMSE/CRLB is expected near 1 (sampling error of each ratio ~ 1/sqrt(2 runs),
0.04 at 300 runs); the target is 1/0.9 = 1.11. ``e^T F e / 21`` (F the Fisher information), mean
over runs, is the pooled efficiency check (1 for an efficient estimator).

Speed
    A recording like a real hand-held session (simulator ``consumer_mems`` preset, raw counts,
    100 Hz, ~500 s, 37 poses): in-process compute of segments + accelerometer + gyro fits, the
    same command's code path in-process (read, segments, fits, JSON document), and the wall time
    of the real one-shot process ``strapcal calibrate FILE --protocol handheld37.yaml
    --sensor-model mpu6050 --json`` (the console script of this interpreter), median of several
    runs, with the load average sampled before each run: once with the inherited environment and
    once with a bytecode cache (``PYTHONPYCACHEPREFIX`` in a temporary folder, as an installed
    package has; without one every module of the package is compiled at each start). The
    command's gyro coefficients are checked against the simulator's truth (largest
    ``|value - truth| / se``).

Usage: ``python benchmarks/handheld.py [--quick] [--runs N]``; writes
``benchmarks/results/handheld.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from strapcal.fit.handheld import fit_handheld
from strapcal.models import (
    ACC_PARAMS,
    GYR_PARAMS,
    acc_forward,
    acc_inverse,
    gyr_forward,
    gyr_inverse,
)

P_ACC = np.r_[1e-3, -2e-3, 5e-4, 0.05, -0.03, 0.08, 0.01, -0.005, 0.003, 0, 0, 0]
Q_GYR = np.r_[2e-3, -1e-3, 3e-3, -2e-3, 1e-3, 4e-3, 0.5, -0.3, 0.2, 0.02, -0.01, 0.015]
SNL = {"S_nl_x": 0.0, "S_nl_y": 0.0, "S_nl_z": 0.0}
NAMES = GYR_PARAMS


def _hat(v: np.ndarray) -> np.ndarray:
    """``[v]x`` of vectors ``(..., 3)``."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )


def _exp_many(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for rotation vectors ``(..., 3)``."""
    a = np.linalg.norm(phi, axis=-1)[..., None, None]
    k = _hat(phi)
    safe = np.where(a > 1e-12, a, 1.0)
    s1 = np.where(a > 1e-12, np.sin(a) / safe, 1.0)
    s2 = np.where(a > 1e-12, (1.0 - np.cos(a)) / safe**2, 0.5)
    return np.eye(3) + s1 * k + s2 * (k @ k)


def _exp(phi: np.ndarray) -> np.ndarray:
    return _exp_many(np.asarray(phi, dtype=np.float64))


def _jr(phi: np.ndarray) -> np.ndarray:
    """Right Jacobian of SO(3): ``exp(phi + d) = exp(phi) exp(J_r(phi) d)`` to first order."""
    a = np.linalg.norm(phi, axis=-1)[..., None, None]
    k = _hat(phi)
    safe = np.where(a > 1e-6, a, 1.0)
    c1 = np.where(a > 1e-6, (1.0 - np.cos(a)) / safe**2, 0.5 - a**2 / 24.0)
    c2 = np.where(a > 1e-6, (a - np.sin(a)) / safe**3, 1.0 / 6.0 - a**2 / 120.0)
    return np.eye(3) - c1 * k + c2 * (k @ k)


def _log(r: np.ndarray) -> np.ndarray:
    a = math.acos(max(-1.0, min(1.0, (np.trace(r) - 1) / 2)))
    if a < 1e-12:
        return np.zeros(3)
    return (
        a / (2 * math.sin(a)) * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    )


@dataclass
class Truth:
    """What the simulation knows: per-sample orientation (world from platform, at the start of
    each sample), the noise-free outputs and the noise levels."""

    rot: np.ndarray  # (n, 3, 3)
    f_o: np.ndarray  # (n, 3) noise-free accelerometer outputs
    w_o: np.ndarray  # (n, 3) noise-free gyro outputs
    sd_acc: float
    sd_gyr: float
    fs: float
    g: float


def simulate(seed: int, n_poses: int = 37, fs: float = 100.0, t_static: float = 6.0, t_move: float = 7.0,
             sd_acc: float = 0.02, sd_gyr: float = 0.05, g: float = 9.81, truth: bool = False):  # fmt: skip
    """Random poses joined by two constant-rate legs (exact kinematics, no linear acceleration);
    white Gaussian noise of ``sd_acc`` / ``sd_gyr`` on every output sample."""
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    rs = [np.eye(3)]
    for _ in range(n_poses - 1):
        v = rng.normal(size=3)
        rs.append(rs[-1] @ _exp(v * rng.uniform(0.6, 2.2) / np.linalg.norm(v)))
    ns, nm = int(t_static * fs), int(t_move * fs)
    w_true, rot, static, i = [], [], [], 0
    up = np.array([0.0, 0.0, g])
    for k in range(n_poses):
        w_true.append(np.zeros((ns, 3)))
        rot.append(np.broadcast_to(rs[k], (ns, 3, 3)))
        static.append((i, i + ns))
        i += ns
        if k == n_poses - 1:
            break
        mid = _exp(rng.normal(size=3) * 0.4)
        r = rs[k].copy()
        for leg in (mid, mid.T @ rs[k].T @ rs[k + 1]):
            n = nm // 2
            w = _log(leg) * fs / n
            w_true.append(np.tile(np.degrees(w), (n, 1)))
            rot.append(r @ _exp_many(np.arange(n)[:, None] * (w / fs)))
            r = r @ leg
            i += n
    wt, rt = np.vstack(w_true), np.concatenate(rot)
    ft = np.einsum("nji,j->ni", rt, up)  # R^T up
    t = np.arange(len(wt)) / fs
    w0, f0 = gyr_inverse(Q_GYR, wt), acc_inverse(P_ACC, ft)
    w_o = w0 + rng.normal(scale=sd_gyr, size=wt.shape)
    f_o = f0 + rng.normal(scale=sd_acc, size=ft.shape)
    if truth:
        return t, f_o, w_o, np.array(static), Truth(rt, f0, w0, sd_acc, sd_gyr, fs, g)
    return t, f_o, w_o, np.array(static)


# --------------------------------------------------------------------------- the bound

N_ACC = 9  # theta (3), b (3), dS (3); S_nl is known (held at 0 by the fit and the bound)
THETA_NAMES = tuple(f"acc.{n}" for n in ACC_PARAMS[:N_ACC]) + tuple(f"gyr.{n}" for n in NAMES)


def _acc_dirs(p9: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Norm residual's |F^p| and the direction F^p/|F^p| of means ``m`` (k, 3)."""
    fp = acc_forward(np.r_[p9, 0.0, 0.0, 0.0], m)
    nrm = np.linalg.norm(fp, axis=1)
    return nrm, fp / nrm[:, None]


def _fd(fun, x: np.ndarray, h: float) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Central differences of ``fun`` (returning (..., )) over the entries of ``x``: (..., len(x))."""
    cols = []
    for j in range(len(x)):
        e = np.zeros(len(x))
        e[j] = h
        cols.append((fun(x + e) - fun(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def residual_bound(truth: Truth, static: np.ndarray) -> dict[str, np.ndarray]:
    """Cramer-Rao bound of the hand-held residual model, from the simulation's truth.

    Independent of the fit's code: residuals built from :mod:`strapcal.models` (acc_forward,
    gyr_forward) and the simulated orientations, derivatives by central differences of the models
    and the SO(3) right Jacobian of each rotation increment. See the module docstring.

    Returns ``cov`` (21, 21) over :data:`THETA_NAMES` and the Fisher information ``fisher``.
    """
    iv = np.asarray(static)
    k = len(iv)
    cnt = (iv[:, 1] - iv[:, 0]).astype(float)
    m = np.array([truth.f_o[a:b].mean(axis=0) for a, b in iv])  # noise-free means (constant)
    p9 = P_ACC[:N_ACC].copy()
    nrm, u = _acc_dirs(p9, m)
    # derivatives of |F^p| and u over p (9) and over each pose's mean (3)
    dn_dp = _fd(lambda x: _acc_dirs(x, m)[0], p9, 1e-7)  # (k, 9)
    du_dp = _fd(lambda x: _acc_dirs(x, m)[1], p9, 1e-7)  # (k, 3, 9)
    dn_dm = np.zeros((k, 3))
    du_dm = np.zeros((k, 3, 3))
    for c in range(3):
        e = np.zeros(3)
        e[c] = 1e-5
        n1, u1 = _acc_dirs(p9, m + e)
        n0, u0 = _acc_dirs(p9, m - e)
        dn_dm[:, c] = (n1 - n0) / 2e-5
        du_dm[:, :, c] = (u1 - u0) / 2e-5
    # gyro: w^p = gyr_forward(q, w_o) [deg/s]; per-sample rotation increments phi = w^p dt
    q = Q_GYR.copy()
    d2r = math.pi / 180.0
    dt = 1.0 / truth.fs
    n_mot = k - 1
    rows_q = np.zeros((n_mot, 2, 12))
    rows_p = np.zeros((n_mot, 2, N_ACC))
    cov_gyr = np.zeros((n_mot, 2, 2))
    tan = np.zeros((n_mot, 3, 2))
    t_mat = gyr_forward(q, np.eye(3)) - gyr_forward(q, np.zeros((3, 3)))  # rows: T e_c
    t_mat = t_mat.T  # dw^p / dw_o
    for j in range(n_mot):
        a, b = int(iv[j, 1]), int(iv[j + 1, 0])
        r_a, r_b = truth.rot[a], truth.rot[b]  # end poses (the static orientation)
        rk = r_a.T @ r_b  # motion rotation, platform frame: R_b = R_a R_k
        v = rk.T @ u[j]  # = u[j + 1] at the truth
        ref = np.eye(3)[np.argmin(np.abs(u[j + 1]))]
        e1 = np.cross(u[j + 1], ref)
        e1 /= np.linalg.norm(e1)
        tan[j] = np.stack([e1, np.cross(u[j + 1], e1)], axis=1)
        w0 = truth.w_o[a:b]
        phi = gyr_forward(q, w0) * d2r * dt
        c_i = np.einsum("nji,jk->nik", truth.rot[a + 1 : b + 1], r_b)  # C_i = R(t_i+1)^T R_b
        # d(r_k)/d(phi_i) = -[v]x C_i^T J_r(phi_i): r_k = u_{k+1} - R_k^T u_k
        g_i = -_hat(v) @ np.transpose(c_i, (0, 2, 1)) @ _jr(phi)  # (L, 3, 3)
        dw_dq = _fd(lambda x, w0=w0: gyr_forward(x, w0), q, 1e-7)  # (L, 3, 12)
        rows_q[j] = tan[j].T @ np.einsum("lab,lbq->aq", g_i, dw_dq) * d2r * dt
        rows_p[j] = tan[j].T @ (du_dp[j + 1] - rk.T @ du_dp[j])
        gn = np.einsum("ab,lbc->lac", tan[j].T, g_i @ t_mat) * d2r * dt  # per-sample noise gain
        cov_gyr[j] = truth.sd_gyr**2 * np.einsum("lac,lbc->ab", gn, gn)
    # stack: norms (k), bias (3), directions (2 per motion); noise: pose means, static gyro
    # mean, motion gyro samples
    n_r = k + 3 + 2 * n_mot
    jac = np.zeros((n_r, N_ACC + 12))
    jac[:k, :N_ACC] = dn_dp
    jac[k : k + 3, N_ACC + 6 : N_ACC + 9] = np.eye(3)  # mean(w_o) + b_g
    jac[k + 3 :, :N_ACC] = rows_p.reshape(-1, N_ACC)
    jac[k + 3 :, N_ACC:] = rows_q.reshape(-1, 12)
    jm = np.zeros((n_r, 3 * k))  # d residual / d pose mean
    for i in range(k):
        jm[i, 3 * i : 3 * i + 3] = dn_dm[i]
    for j in range(n_mot):
        rk = truth.rot[int(iv[j, 1])].T @ truth.rot[int(iv[j + 1, 0])]
        rr = k + 3 + 2 * j
        jm[rr : rr + 2, 3 * (j + 1) : 3 * j + 6] = tan[j].T @ du_dm[j + 1]
        jm[rr : rr + 2, 3 * j : 3 * j + 3] = -tan[j].T @ rk.T @ du_dm[j]
    sig_m = np.repeat(truth.sd_acc**2 / cnt, 3)
    cov_r = (jm * sig_m) @ jm.T
    cov_r[k : k + 3, k : k + 3] += np.eye(3) * truth.sd_gyr**2 / cnt.sum()
    for j in range(n_mot):
        rr = k + 3 + 2 * j
        cov_r[rr : rr + 2, rr : rr + 2] += cov_gyr[j]
    lw = np.linalg.cholesky(cov_r)
    jw = np.linalg.solve(lw, jac)
    fisher = jw.T @ jw
    cov = np.linalg.inv(fisher)
    return {"cov": cov, "fisher": fisher}


def check_bound_derivatives(seed: int = 7) -> float:
    """Largest relative error of the bound's analytic rotation derivatives against brute-force
    central differences of the integrated residual (exact products of Rodrigues rotations) on a
    short simulation; also checks the simulated kinematics against the gyro model."""
    t, f, w, st, tr = simulate(seed, n_poses=4, t_static=0.5, t_move=0.6, truth=True)
    d2r, dt = math.pi / 180.0, 1.0 / tr.fs
    a, b = int(st[1, 1]), int(st[2, 0])
    w0 = tr.w_o[a:b]

    def rot_k(q: np.ndarray, noise: np.ndarray) -> np.ndarray:
        out = np.eye(3)
        for ph in gyr_forward(q, w0 + noise) * d2r * dt:
            out = out @ _exp(ph)
        return out

    r_true = tr.rot[a].T @ tr.rot[b]
    err = [float(np.max(np.abs(rot_k(Q_GYR, np.zeros_like(w0)) - r_true)))]  # kinematics
    u_k = tr.rot[a].T @ np.array([0, 0, 1.0])
    v = r_true.T @ u_k
    phi = gyr_forward(Q_GYR, w0) * d2r * dt
    c_i = np.einsum("nji,jk->nik", tr.rot[a + 1 : b + 1], tr.rot[b])
    g_i = -_hat(v) @ np.transpose(c_i, (0, 2, 1)) @ _jr(phi)
    dw_dq = _fd(lambda x: gyr_forward(x, w0), Q_GYR, 1e-7)
    ana_q = np.einsum("lab,lbq->aq", g_i, dw_dq) * d2r * dt
    num_q = _fd(lambda x: -(rot_k(x, np.zeros_like(w0)).T @ u_k), Q_GYR, 1e-6)
    err.append(float(np.max(np.abs(ana_q - num_q)) / np.max(np.abs(num_q))))
    t_mat = (gyr_forward(Q_GYR, np.eye(3)) - gyr_forward(Q_GYR, np.zeros((3, 3)))).T
    for i in (0, len(w0) // 2, len(w0) - 1):  # one sample's noise, each axis

        def r_of(x: np.ndarray, i: int = i) -> np.ndarray:
            nz = np.zeros_like(w0)
            nz[i] = x
            return -(rot_k(Q_GYR, nz).T @ u_k)

        num_n = _fd(r_of, np.zeros(3), 1e-4)
        ana_n = g_i[i] @ t_mat * d2r * dt
        err.append(float(np.max(np.abs(ana_n - num_n)) / np.max(np.abs(num_n))))
    return max(err)


def accuracy(runs: int) -> dict[str, object]:
    """Monte Carlo: RMSE of every parameter against the independent bound (and the stated se)."""
    deriv_err = check_bound_derivatives()
    if deriv_err > 1e-5:
        raise RuntimeError(f"bound derivatives disagree with finite differences ({deriv_err:.2e})")
    theta_true = np.r_[P_ACC[:N_ACC], Q_GYR]
    err, stated, bounds, mahal, per_run = [], [], [], [], []
    for s in range(runs):
        t, f, w, st, tr = simulate(1000 + s, truth=True)
        fit = fit_handheld(t=t, f_o=f, w_o=w, static=st, g_local=tr.g, acc_fixed=SNL)
        est = np.r_[[fit.acc.params[n] or 0.0 for n in ACC_PARAMS[:N_ACC]], fit.gyr_vector]
        se = [fit.acc.se[n] for n in ACC_PARAMS[:N_ACC]] + [fit.gyr_se[n] for n in NAMES]
        b = residual_bound(tr, st)
        e = est - theta_true
        err.append(e)
        stated.append(np.array([np.nan if x is None else x for x in se], dtype=float))
        bounds.append(np.diag(b["cov"]))
        mahal.append(float(e @ b["fisher"] @ e))
        per_run.append(stated[-1] / np.sqrt(bounds[-1]))
    e = np.array(err)
    rmse = np.sqrt(np.mean(e**2, axis=0))
    crlb = np.sqrt(np.mean(np.array(bounds), axis=0))  # RMS of the per-run bounds
    se_med = np.nanmedian(np.array(stated), axis=0)
    se_rms = np.sqrt(np.nanmean(np.array(stated) ** 2, axis=0))
    ratio = rmse / crlb
    so_b = np.array(per_run)
    z = e / np.array(stated)
    out: dict[str, object] = {
        "runs": runs,
        "bound_derivative_check_rel_err": deriv_err,
        "ratio_sampling_error_1sd": 1.0 / math.sqrt(2 * runs),
        "mahalanobis_mean_over_dof": float(np.mean(mahal) / len(theta_true)),
        "stated_over_bound_median": float(np.nanmedian(so_b)),
        "stated_over_bound_min": float(np.nanmin(so_b)),
        "stated_over_bound_max": float(np.nanmax(so_b)),
    }
    for grp, sl in (("acc", slice(0, N_ACC)), ("gyr", slice(N_ACC, None))):
        names = [n.split(".", 1)[1] for n in THETA_NAMES[sl]]
        out[grp] = {
            n: {
                "rmse": float(rmse[sl][j]),
                "crlb": float(crlb[sl][j]),
                "ratio": float(ratio[sl][j]),
                "stated_se_median": float(se_med[sl][j]),
                "stated_se_rms": float(se_rms[sl][j]),
                "rmse_over_stated": float(rmse[sl][j] / se_rms[sl][j]),
                "z_rms": float(np.sqrt(np.nanmean(z[:, sl][:, j] ** 2))),
            }
            for j, n in enumerate(names)
        }
        out[f"{grp}_ratio_max"] = float(ratio[sl].max())
        out[f"{grp}_ratio_median"] = float(np.median(ratio[sl]))
        out[f"{grp}_rmse_over_stated_max"] = float(np.max(rmse[sl] / se_rms[sl]))
    return out


def _protocol_yaml(n: int) -> str:
    return f"""name: handheld37
version: 1
description: hand-held benchmark, {n} poses
sensor: both
options: {{n_poses: {n}, initial_rest_s: 5, min_static_s: 2}}
steps:
  - {{kind: static, duration_s: 8, label: initial rest}}
  - repeat:
      times: {n - 1}
      steps:
        - {{kind: rotation, duration_s: 6, label: 'move {{i}}'}}
        - {{kind: static, duration_s: 7.5, label: 'pose {{i}}'}}
"""


def _command() -> list[str]:
    """The real ``strapcal`` console script of this interpreter (or its exact equivalent)."""
    script = Path(sys.executable).with_name("strapcal")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from strapcal.cli import main; sys.exit(main())"]


def speed(repeats: int) -> dict[str, object]:
    import os
    import resource

    import polars as pl

    from strapcal import protocols
    from strapcal.calibration.file import calibrate_file
    from strapcal.models import G0
    from strapcal.segment.detect import SegmentParams, detect_segments
    from strapcal.sensors import get_sensor_model
    from strapcal.sim import draw_unit, get_preset, simulate_session, truth_coefficients

    text = _protocol_yaml(37)
    proto = protocols.parse(text, source="handheld37")
    unit = draw_unit(get_preset("consumer_mems"), unit="hh-0001", seed=3)
    sim = simulate_session(unit, proto, session="hh", seed=3, sample_rate_hz=100.0)
    samples = sim.samples
    model = get_sensor_model(sim.meta.sensor_model)
    times, cpu = [], []
    n_poses = 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        c0 = time.process_time()
        seg = detect_segments(samples, protocol=proto, sample_rate_hz=100.0, sensor_model=model,
                              acc_raw_unit="counts", gyr_raw_unit="counts", params=SegmentParams()).segments  # fmt: skip
        st = seg.filter((pl.col("kind") == "static") & pl.col("rejected").is_null()).sort("t_start")
        xa = samples.select(["acc_x", "acc_y", "acc_z"]).to_numpy()
        xg = samples.select(["gyr_x", "gyr_y", "gyr_z"]).to_numpy()
        fit = fit_handheld(t=samples["t"].to_numpy(), f_o=G0 * (xa - model.acc.offset) / model.acc.scale,
                           w_o=(xg - model.gyr.offset) / model.gyr.scale,
                           static=st.select(["i_start", "i_end"]).to_numpy(), g_local=G0,
                           saturated=np.any((xg <= model.gyr.rail_low) | (xg >= model.gyr.rail_high), axis=1),
                           acc_fixed=SNL)  # fmt: skip
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        n_poses = fit.n_poses
    truth = truth_coefficients(unit, unit="hh-0001", session="hh", relative_to="nominal")
    tv = {(r["sensor"], r["parameter"]): r["value"] for r in truth.iter_rows(named=True)}
    with tempfile.TemporaryDirectory() as d:
        sp, pp = Path(d) / "handheld.parquet", Path(d) / "handheld37.yaml"
        samples.drop("step").write_parquet(sp)
        pp.write_text(text)
        # the command's own code path in-process: read, segments, fits, JSON document
        doc_times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            calibrate_file(sp, protocol=str(pp), sensor_model=model).document()
            doc_times.append(time.perf_counter() - t0)
        cmd = [*_command(), "calibrate", str(sp), "--protocol", str(pp),
               "--sensor-model", model.name, "--json"]  # fmt: skip
        env_cached = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env_cached["PYTHONPYCACHEPREFIX"] = str(Path(d) / "pycache")
        runs: dict[str, dict[str, list[float]]] = {}
        out = None
        for label, env in (("inherited_env", None), ("bytecode_cached", env_cached)):
            if env is not None:  # first run writes the bytecode cache; not timed
                subprocess.run(cmd, capture_output=True, text=True, check=True, env=env)
            rec: dict[str, list[float]] = {"wall": [], "cpu": [], "load": []}
            for _ in range(max(repeats, 5)):
                rec["load"].append(os.getloadavg()[0])
                t0 = time.perf_counter()
                r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
                out = subprocess.run(cmd, capture_output=True, text=True, check=True, env=env)
                r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                rec["wall"].append(time.perf_counter() - t0)
                rec["cpu"].append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
            runs[label] = rec
        if out is None:
            raise RuntimeError("no process run")
        doc = json.loads(out.stdout)
    gyr = [c for c in doc["coefficients"] if c["sensor"] == "gyr" and c["method"] == "handheld"]
    z = [abs(c["value"] - tv[("gyr", c["parameter"])]) / c["se"] for c in gyr if c["se"]]
    info = doc["residuals"]["gyr"]["handheld"]
    return {
        "samples": samples.height,
        "duration_s": float(samples["t"][-1]),
        "poses_detected": n_poses,
        "compute_s_median": float(np.median(times[1:] if len(times) > 1 else times)),
        "compute_cpu_s_median": float(np.median(cpu[1:] if len(cpu) > 1 else cpu)),
        "command_in_process_s_median": float(
            np.median(doc_times[1:] if len(doc_times) > 1 else doc_times)
        ),
        "process_command": " ".join(Path(c).name for c in cmd),
        "process_runs": len(runs["inherited_env"]["wall"]),
        "process_wall_s": runs["inherited_env"]["wall"],
        "process_wall_s_median": float(np.median(runs["inherited_env"]["wall"])),
        "process_cpu_s_median": float(np.median(runs["inherited_env"]["cpu"])),
        "load_average_1min_during_runs": runs["inherited_env"]["load"],
        "process_bytecode_cached": {
            "wall_s": runs["bytecode_cached"]["wall"],
            "wall_s_median": float(np.median(runs["bytecode_cached"]["wall"])),
            "cpu_s_median": float(np.median(runs["bytecode_cached"]["cpu"])),
            "load_average_1min_during_runs": runs["bytecode_cached"]["load"],
        },
        "load_average": list(os.getloadavg()),
        "cpu_count": os.cpu_count(),
        "result": {
            "gyr_rows": len(gyr),
            "gyr_converged": info["converged"],
            "gyr_rank": info["rank"],
            "gyr_max_abs_z_vs_truth": float(max(z)) if z else None,
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--runs", type=int, default=None, help="Monte Carlo runs (default 300)")
    a = ap.parse_args()
    runs = a.runs if a.runs is not None else (8 if a.quick else 300)
    res = {"accuracy": accuracy(runs), "speed": speed(2 if a.quick else 7)}
    acc = res["accuracy"]
    print(
        f"{'param':13s} {'rmse':>10s} {'crlb':>10s} {'ratio':>6s} {'se_rms':>10s} {'rmse/se':>7s}"
    )
    for grp in ("acc", "gyr"):
        for n, v in acc[grp].items():  # type: ignore[attr-defined]
            print(
                f"{grp + '.' + n:13s} {v['rmse']:10.3e} {v['crlb']:10.3e} {v['ratio']:6.2f} "
                f"{v['stated_se_rms']:10.3e} {v['rmse_over_stated']:7.2f}"
            )
    print(
        f"{acc['runs']} runs (ratio sampling error ~{acc['ratio_sampling_error_1sd']:.3f} per "
        f"parameter); RMSE/CRLB gyro max {acc['gyr_ratio_max']:.2f} median "
        f"{acc['gyr_ratio_median']:.2f}, acc max {acc['acc_ratio_max']:.2f} median "
        f"{acc['acc_ratio_median']:.2f} (target <= {1 / 0.9:.2f}); mean e^T F e / dof "
        f"{acc['mahalanobis_mean_over_dof']:.3f}; stated se / bound per run "
        f"{acc['stated_over_bound_median']:.3f} [{acc['stated_over_bound_min']:.3f}, "
        f"{acc['stated_over_bound_max']:.3f}]"
    )
    sp: dict[str, Any] = res["speed"]  # type: ignore[assignment]
    bc = sp["process_bytecode_cached"]
    print(
        f"speed: {sp['samples']} samples, {sp['duration_s']:.0f} s, {sp['poses_detected']} poses: "
        f"compute {sp['compute_s_median']:.3f} s wall / {sp['compute_cpu_s_median']:.3f} s cpu "
        f"(target 0.25); process {sp['process_wall_s_median']:.2f} s wall / "
        f"{sp['process_cpu_s_median']:.2f} s cpu (target 1.4, median of {sp['process_runs']}); "
        f"with a bytecode cache {bc['wall_s_median']:.2f} s wall / {bc['cpu_s_median']:.2f} s "
        f"cpu; in-process command {sp['command_in_process_s_median']:.3f} s; load average "
        f"{max(sp['load_average_1min_during_runs']):.1f} (max over the runs), "
        f"{sp['load_average'][0]:.1f} after, on {sp['cpu_count']} cores; gyro max |z| vs truth "
        f"{sp['result']['gyr_max_abs_z_vs_truth']:.2f}"
    )
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "handheld.json").write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
