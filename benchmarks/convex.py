"""Convex triad-fit benchmark: agreement, bounds, robustness, re-solve time, raw counts, apply.

Usage: ``python benchmarks/convex.py [--quick]``; writes ``benchmarks/results/convex.json``.

1. ``box``/``huber``/``l1`` vs ``triad_lm`` with no active constraint (18-position schedule).
2. Bounds: truth on a bound, noise pushes the unconstrained estimate out; the fit stays inside.
3. Robust: one grossly bumped pose (norm +3 %); deviation from the fit without it, in SE.
4. Re-solve time after the first compile (DPP + Clarabel): per convex solve and per unit fit.
5. Raw counts (simulator ``consumer_mems`` unit, no nominal scale used): ellipsoid start vs a
   good start, same answer.
6. Apply round trip: simulate -> calibrate (ellipsoid + box) -> apply to fresh poses: the error
   of the calibrated gravity norm against its stated uncertainty.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from strapcal.fit.convex import fit_acc_convex
from strapcal.fit.ellipsoid import fit_ellipsoid
from strapcal.fit.triad import fit_acc_triad
from strapcal.models import G0, acc_forward, acc_inverse

SNL = ("S_nl_x", "S_nl_y", "S_nl_z")
TRUTH = np.r_[1.5e-3, -2e-3, 8e-4, 0.08, -0.05, 0.12, 0.01, -0.02, 0.005, 0, 0, 0]


def eighteen() -> np.ndarray:
    d = [np.eye(3)[i] * s for i in range(3) for s in (1, -1)]
    for i, j in ((0, 1), (1, 2), (0, 2)):
        for si in (1, -1):
            for sj in (1, -1):
                v = np.zeros(3)
                v[i], v[j] = si, sj
                d.append(v / np.sqrt(2))
    return np.array(d) * G0


def data(seed: int, truth: np.ndarray = TRUTH, sd: float = 2e-3) -> np.ndarray:
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    return acc_inverse(truth, eighteen()) + rng.normal(scale=sd, size=(18, 3))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    runs = 5 if a.quick else 50
    res: dict[str, object] = {}

    # 1. agreement with triad_lm
    diffs = {"box": [], "huber": [], "l1_zero_weight": []}  # type: dict[str, list[float]]
    for s in range(runs):
        f = data(s)
        ref = fit_acc_triad(
            f, sigma=np.full((18, 3), 2e-3), g_local=G0, fixed=dict.fromkeys(SNL, 0.0)
        ).vector
        for name, kw in (("box", {"bounds": {"b_x": (-1.0, 1.0)}}), ("huber", {"variant": "huber", "huber_delta": 50.0}),
                         ("l1_zero_weight", {"variant": "l1", "l1_weight": 0.0})):  # fmt: skip
            fit = fit_acc_convex(f_o=f, g_local=G0, sigma=2e-3, fixed=SNL, **kw)  # type: ignore[arg-type]
            diffs[name].append(float(np.max(np.abs(fit.params - ref))))
    res["agreement_max_abs"] = {k: float(np.max(v)) for k, v in diffs.items()}

    # 2. bounds
    truth = TRUTH.copy()
    truth[3] = 0.0
    out_free, inside, active = 0, 0, 0
    for s in range(runs):
        f = data(500 + s, truth, sd=5e-3)
        free = fit_acc_convex(f_o=f, g_local=G0, sigma=5e-3, fixed=SNL).value("b_x")
        fit = fit_acc_convex(f_o=f, g_local=G0, sigma=5e-3, fixed=SNL, bounds={"b_x": (0.0, 1.0)})
        out_free += free < 0
        inside += fit.value("b_x") >= -1e-12
        active += any(c.parameter == "b_x" for c in fit.active)
    res["bounds"] = {
        "runs": runs,
        "unconstrained_outside": out_free,
        "bounded_inside": inside,
        "active_flagged": active,
    }

    # 3. robust
    dev_box, dev_hub = [], []
    for s in range(runs):
        f = data(900 + s)
        clean = fit_acc_convex(f_o=np.delete(f, 7, axis=0), g_local=G0, sigma=2e-3, fixed=SNL)
        b = f.copy()
        b[7] *= 1.03
        box = fit_acc_convex(f_o=b, g_local=G0, sigma=2e-3, fixed=SNL)
        hub = fit_acc_convex(f_o=b, g_local=G0, sigma=2e-3, fixed=SNL, variant="huber")
        dev_box.append(float(np.max(np.abs(box.params[:9] - clean.params[:9]) / clean.se[:9])))
        dev_hub.append(float(np.max(np.abs(hub.params[:9] - clean.params[:9]) / clean.se[:9])))
    res["robust_max_dev_in_se"] = {"box_median": float(np.median(dev_box)), "huber_median": float(np.median(dev_hub)),
                                   "huber_max": float(np.max(dev_hub))}  # fmt: skip

    # 4. timing (after compile)
    import cvxpy as cp

    from strapcal.fit import convex as cv

    f0 = data(1)
    fit_acc_convex(f_o=f0, g_local=G0, sigma=2e-3, fixed=SNL, bounds={"b_x": (-1, 1)})
    solve_t, unit_t, iters = [], [], []
    comp = next(iter(cv._CACHE.values()))
    for s in range(runs):
        t0 = time.perf_counter()
        fit = fit_acc_convex(
            f_o=data(2000 + s), g_local=G0, sigma=2e-3, fixed=SNL, bounds={"b_x": (-1, 1)}
        )
        unit_t.append(time.perf_counter() - t0)
        iters.append(fit.n_iter)
        t0 = time.perf_counter()
        comp.problem.solve(solver=cp.CLARABEL, warm_start=True)
        solve_t.append(time.perf_counter() - t0)
    res["timing_ms"] = {"per_solve_median": 1e3 * float(np.median(solve_t)), "per_unit_median": 1e3 * float(np.median(unit_t)),
                        "iterations_median": float(np.median(iters))}  # fmt: skip

    # 5. raw counts from the convex initialiser (simulator unit, consumer_mems)
    from strapcal.sim import draw_unit, get_preset

    errs = []
    for s in range(max(3, runs // 5)):
        unit = draw_unit(get_preset("consumer_mems"), unit=f"u{s}", seed=s)
        rng = np.random.default_rng(np.random.SeedSequence(s))
        p_true = np.array(unit.acc_params, dtype=float)
        sf = np.array(unit.acc_sf, dtype=float)
        br = np.array(unit.acc_braw, dtype=float)
        g = eighteen()
        raw = acc_inverse(p_true, g) / G0 * sf + br + rng.normal(scale=4.0, size=(18, 3))
        start = fit_ellipsoid(x=raw, radius=G0).start()
        fo = G0 * (raw - start.offset) / start.scale
        from_ell = fit_acc_convex(f_o=fo, g_local=G0, sigma=2.5e-3, p0=start.p0)
        fo_good = G0 * (raw - br) / sf
        good = fit_acc_convex(f_o=fo_good, g_local=G0, sigma=2.5e-3, p0=p_true)
        probe = g[::2]
        raw_probe = acc_inverse(p_true, probe) / G0 * sf + br
        a1 = acc_forward(from_ell.params, G0 * (raw_probe - start.offset) / start.scale)
        a2 = acc_forward(good.params, G0 * (raw_probe - br) / sf)
        errs.append(float(np.max(np.abs(a1 - a2))))
    res["raw_counts_same_answer_max_abs_m_s2"] = float(np.max(errs))

    # 6. apply round trip
    z = []
    for s in range(runs):
        f = data(3000 + s)
        fit = fit_acc_convex(f_o=f, g_local=G0, sigma=2e-3, fixed=SNL, bounds={"dS_x": (-0.1, 0.1)})
        probe = eighteen()
        err = np.linalg.norm(acc_forward(fit.params, acc_inverse(TRUTH, probe)), axis=1) - G0
        # stated uncertainty of the calibrated norm from the parameter covariance (diagonal part)
        from strapcal.fit.residuals import acc_norm_jacobian

        jac = acc_norm_jacobian(fit.params, acc_inverse(TRUTH, probe), G0)[:, :9]
        sd = np.sqrt((jac**2) @ (fit.se[:9] ** 2))
        z.append(float(np.sqrt(np.mean((err / sd) ** 2))))
    res["apply_round_trip_rms_z"] = float(np.median(z))

    print(json.dumps(res, indent=2))
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "convex.json").write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
