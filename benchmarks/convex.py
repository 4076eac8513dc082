"""Convex triad-fit benchmark: agreement, bounds, robustness, re-solve time, raw counts, apply.

Usage: ``python benchmarks/convex.py [--quick]``; writes ``benchmarks/results/convex.json``.

1. ``box``/``huber``/``l1`` vs ``triad_lm`` with no active constraint (18-position schedule).
2. Bounds: truth on a bound, noise pushes the unconstrained estimate out; the fit stays inside.
3. Robust: one grossly bumped pose (norm +3 %); deviation from the fit without it, in SE.
4. Re-solve time after the first compile (DPP + Clarabel), accelerometer and gyro (vector and
   norm references), each variant: per convex solve, per unit fit (the whole public call on a
   fresh unit's data), convex solves per unit; with the bounds of the stage (all parameters) and
   the acceptance case (one bound, nonlinearity fixed); plus a case with an active bound, one
   with a bound far inside the truth (many rows beyond the Huber threshold) and a bumped pose.
   Target: per unit <= 5 ms (TARGET_MS).
5. Raw counts (simulator ``consumer_mems`` unit, no nominal scale used): ellipsoid start vs a
   good start, same answer.
6. Apply round trip: simulate -> calibrate (ellipsoid + box) -> apply to fresh poses: the error
   of the calibrated gravity norm against its stated uncertainty.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from strapcal.fit import convex as cv
from strapcal.fit.convex import (
    DEFAULT_ACC_BOUNDS,
    DEFAULT_GYR_BOUNDS,
    fit_acc_convex,
    fit_gyr_convex,
)
from strapcal.fit.ellipsoid import fit_ellipsoid
from strapcal.fit.triad import fit_acc_triad
from strapcal.models import G0, acc_forward, acc_inverse, gyr_inverse

SNL = ("S_nl_x", "S_nl_y", "S_nl_z")
TRUTH = np.r_[1.5e-3, -2e-3, 8e-4, 0.08, -0.05, 0.12, 0.01, -0.02, 0.005, 0, 0, 0]
GYR_TRUTH = np.r_[3e-3, -2e-3, 1e-3, 2e-3, -1e-3, 4e-3, 0.5, -0.3, 0.2, 0.02, -0.01, 0.015]
#: rate magnitudes cannot resolve these angles: the norm fit holds them at zero
GYR_NORM_TRUTH = np.r_[np.zeros(6), GYR_TRUTH[6:]]
#: acceptance criterion: re-solve time per unit after the first compile
TARGET_MS = 5.0
VARIANTS = ("box", "huber", "l1")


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


def gyr_data(
    seed: int, truth: np.ndarray = GYR_TRUTH, sd: float = 0.01
) -> tuple[np.ndarray, np.ndarray]:
    """18 rate vectors of 100 deg/s (commanded, platform frame) and the gyro outputs."""
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    d = eighteen() / G0 * 100.0
    return gyr_inverse(truth, d) + rng.normal(scale=sd, size=d.shape), d


def _bumped(seed: int) -> np.ndarray:
    f = data(seed)
    f[7] *= 1.03  # a knocked pose, 150 standard errors off in norm
    return f


def scenarios() -> dict[str, Callable[[int, str], Any]]:
    """Timing cases: name -> fit(seed, variant), each call one fresh unit."""
    # truth 0.01, about 7 standard errors beyond the upper bound: active in every unit
    acc_active = {**DEFAULT_ACC_BOUNDS, "dS_x": (-0.15, 0.0095)}
    # truth far beyond the bound: the x poses are held 10-35 standard errors off
    acc_far = {**DEFAULT_ACC_BOUNDS, "dS_x": (-0.15, 0.005)}

    def gyr(mode: str) -> Callable[[int, str], Any]:
        def fit(seed: int, variant: str) -> Any:
            w_o, d = gyr_data(seed, truth=GYR_TRUTH if mode == "vector" else GYR_NORM_TRUTH)
            ref = d if mode == "vector" else np.linalg.norm(d, axis=1)
            return fit_gyr_convex(
                w_o=w_o,
                w_ref=ref,
                sigma=0.01,
                mode=mode,  # type: ignore[arg-type]
                variant=variant,  # type: ignore[arg-type]
                bounds=DEFAULT_GYR_BOUNDS,
            )

        return fit

    return {
        "acc b_x bound, S_nl fixed": lambda seed, v: fit_acc_convex(
            f_o=data(seed), g_local=G0, sigma=2e-3, fixed=SNL, bounds={"b_x": (-1, 1)}, variant=v
        ),
        "acc default bounds": lambda seed, v: fit_acc_convex(
            f_o=data(seed), g_local=G0, sigma=2e-3, bounds=DEFAULT_ACC_BOUNDS, variant=v
        ),
        "acc dS_x bound active": lambda seed, v: fit_acc_convex(
            f_o=data(seed), g_local=G0, sigma=2e-3, bounds=acc_active, variant=v
        ),
        "acc dS_x bound far inside": lambda seed, v: fit_acc_convex(
            f_o=data(seed), g_local=G0, sigma=2e-3, fixed=SNL, bounds=acc_far, variant=v
        ),
        "acc bumped pose": lambda seed, v: fit_acc_convex(
            f_o=_bumped(seed),
            g_local=G0,
            sigma=2e-3,
            fixed=SNL,
            bounds=DEFAULT_ACC_BOUNDS,
            variant=v,
        ),
        "gyr vector, default bounds": gyr("vector"),
        "gyr norm, default bounds": gyr("norm"),
    }


def _counted(fn: Callable[[], Any]) -> tuple[Any, list[Any]]:
    """Run ``fn`` recording the compiled problems of its convex solves (untimed pass)."""
    used: list[Any] = []
    solve = cv._solve

    def spy(c: Any) -> Any:
        used.append(c)
        return solve(c)

    cv._solve = spy  # type: ignore[assignment]
    try:
        return fn(), used
    finally:
        cv._solve = solve  # type: ignore[assignment]


def timing(units: int, rounds: int = 3) -> dict[str, Any]:
    """Per-solve and per-unit medians after the first compile, per scenario and variant.

    The timed calls run in ``rounds`` interleaved over the cases, so that a burst of load from
    other work on the machine falls on all of them alike; every call is a new unit (seed).
    """
    out: dict[str, Any] = {"target_per_unit_ms": TARGET_MS, "units": units}
    cases = [(name, fit, v) for name, fit in scenarios().items() for v in VARIANTS]
    for _name, fit, variant in cases:
        fit(10_000, variant)  # first compile of this structure (not timed)
    seeds = [20_000 + s for s in range(units)]
    unit_t: dict[int, list[float]] = {i: [] for i in range(len(cases))}
    cpu_t: dict[int, list[float]] = {i: [] for i in range(len(cases))}
    for r in range(rounds):
        for i, (_name, fit, variant) in enumerate(cases):
            for seed in seeds[r::rounds]:
                c0, t0 = time.thread_time(), time.perf_counter()
                fit(seed, variant)  # the whole public call on a fresh unit's data
                unit_t[i].append(time.perf_counter() - t0)
                cpu_t[i].append(time.thread_time() - c0)
    rows: list[dict[str, Any]] = []
    for i, (name, fit, variant) in enumerate(cases):
        # untimed pass: convex solves per unit, then one solve timed as the fit makes it, on
        # the compiled problem holding that unit's last step
        solve_t, counts, iters = [], [], []
        for seed in seeds:
            res, used = _counted(partial(fit, seed, variant))
            counts.append(len(used))
            iters.append(res.n_iter)
            t0 = time.perf_counter()
            cv._solve(used[-1])
            solve_t.append(time.perf_counter() - t0)
        rows.append(
            {
                "scenario": name,
                "variant": variant,
                "per_solve_median": 1e3 * float(np.median(solve_t)),
                "per_unit_median": 1e3 * float(np.median(unit_t[i])),
                "per_unit_p90": 1e3 * float(np.percentile(unit_t[i], 90)),
                "per_unit_cpu_median": 1e3 * float(np.median(cpu_t[i])),
                "solves_median": float(np.median(counts)),
                "solves_max": int(np.max(counts)),
                "iterations_median": float(np.median(iters)),
            }
        )
    out["rows"] = rows
    out["loadavg"] = (
        " ".join(Path("/proc/loadavg").read_text().split()[:3])
        if os.path.exists("/proc/loadavg")
        else None
    )
    print(f"re-solve time after the first compile, {units} units per case, target per unit")
    print(
        f"<= {TARGET_MS:g} ms (medians; p90 of the unit time; this thread's CPU time per unit;"
        " convex solves per unit, max)"
    )
    cols = (
        "scenario",
        "variant",
        "solve ms",
        "unit ms",
        "unit p90",
        "cpu ms",
        "solves",
        "max",
        "ok",
    )
    widths = (28, 8, 9, 9, 9, 8, 7, 5, 4)
    print(
        "".join(
            f"{c:<{w}}" if i < 2 else f"{c:>{w}}"
            for i, (c, w) in enumerate(zip(cols, widths, strict=True))
        )
    )
    for row in rows:
        cells = (
            row["scenario"],
            row["variant"],
            f"{row['per_solve_median']:.2f}",
            f"{row['per_unit_median']:.2f}",
            f"{row['per_unit_p90']:.2f}",
            f"{row['per_unit_cpu_median']:.2f}",
            f"{row['solves_median']:.0f}",
            str(row["solves_max"]),
            "yes" if row["per_unit_median"] <= TARGET_MS else "NO",
        )
        print(
            "".join(
                f"{c:<{w}}" if i < 2 else f"{c:>{w}}"
                for i, (c, w) in enumerate(zip(cells, widths, strict=True))
            )
        )
    print(f"load average {out['loadavg']}")
    return out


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

    # 4. timing (after compile): a fresh unit's data per call, the whole public function timed
    res["timing_ms"] = timing(units=15 if a.quick else 60)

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

    summary = {k: v for k, v in res.items() if k != "timing_ms"}
    print(json.dumps(summary, indent=2))
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "convex.json").write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
