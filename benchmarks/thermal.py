"""Temperature-model and drift-audit acceptance numbers.

Coefficient-level Monte Carlo: each trial draws a unit's true bias polynomial, "calibrates" it at
chamber plateaus with the stated standard error, and fits the temperature model. Reports

- how often the chosen order equals the true order (target >= 90 %),
- the coverage of the stated 95 % intervals of the temperature coefficients,
- the audit's detection rate for a bias jump of 3 and 5 sigma and its false-alarm rate on a
  fleet with no drift (target <= 1 % per check).

Usage: ``python benchmarks/thermal.py [--quick]``; writes ``benchmarks/results/thermal.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import polars as pl

from strapcal.audit import audit_fleet, build_registry
from strapcal.schemas import COEFFICIENTS, SESSIONS
from strapcal.thermal import fit_polynomial

SE = 2e-3  # stated standard error of one plateau calibration (m/s^2)


def order_trials(rng: np.random.Generator, trials: int, temps: np.ndarray) -> dict[str, float]:
    hits = 0
    covered = 0
    total = 0
    for i in range(trials):
        true_order = i % 4
        coef = np.array([rng.normal(0.05, 0.02), 0.0, 0.0, 0.0])
        scale = [0.0, 2e-3, 4e-5, 2e-6]
        for k in range(1, true_order + 1):
            coef[k] = scale[k] * rng.choice([-1.0, 1.0]) * rng.uniform(0.8, 1.5)
        y = np.polynomial.polynomial.polyval(temps - 25.0, coef) + rng.normal(0.0, SE, temps.size)
        fit = fit_polynomial(temps, y, se=np.full(temps.size, SE), t_ref=25.0, max_order=3)
        hits += fit.order == true_order
        if fit.order == true_order:
            for k in range(true_order + 1):
                total += 1
                covered += abs(fit.coef[k] - coef[k]) <= 1.96 * fit.coef_se[k]
    return {"order_correct": hits / trials, "coverage_95": covered / max(total, 1)}


def _fleet(
    rng: np.random.Generator, n_units: int, n_sessions: int, jump_sigma: float
) -> pl.DataFrame:
    rows = []
    for u in range(n_units):
        base = rng.normal(0.05, 0.01)
        for s in range(n_sessions):
            v = base + rng.normal(0.0, SE)
            if jump_sigma and s == n_sessions - 1:
                v += jump_sigma * SE
            rows.append((f"u{u:04d}", f"s{s}", v))
    coef = pl.DataFrame(
        {
            "unit": [r[0] for r in rows],
            "session": [r[1] for r in rows],
            "sensor": "acc",
            "method": "triad_lm",
            "parameter": "b_x",
            "value": [r[2] for r in rows],
            "se": SE,
            "uom": "m/s^2",
            "observable": True,
            "temp_c": 25.0,
        }
    ).cast(pl.Schema(COEFFICIENTS))
    sess = (
        coef.select("unit", "session")
        .with_columns(
            (
                pl.lit("2026-0")
                + (pl.col("session").str.slice(1).cast(pl.Int32) + 1).cast(pl.String)
                + "-01"
            ).alias("date")
        )
        .with_columns(
            [
                pl.lit(None, dtype=SESSIONS[c]).alias(c)
                for c in SESSIONS
                if c not in ("unit", "session", "date")
            ]
        )
        .select(list(SESSIONS))
    )
    return build_registry({"fit.acc_triad": coef}, sess)


def audit_trials(rng: np.random.Generator, n_units: int, n_sessions: int) -> dict[str, float]:
    out: dict[str, float] = {}
    for jump in (0.0, 3.0, 5.0):
        audit = audit_fleet(_fleet(rng, n_units, n_sessions, jump))
        rate = audit.filter(pl.col("check") == "history")["flagged"].mean()
        key = "false_alarm_rate" if jump == 0 else f"detect_{jump:g}sigma"
        out[key] = float(rate) if rate is not None else float("nan")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a smoke run with few trials")
    args = parser.parse_args()
    rng = np.random.default_rng(20261212)
    trials = 200 if args.quick else 4000
    n_units = 200 if args.quick else 2000
    results: dict[str, dict[str, float]] = {}
    for n_temps in (5, 7, 9):
        temps = np.linspace(-10.0, 60.0, n_temps)
        results[f"plateaus_{n_temps}"] = order_trials(rng, trials, temps)
    results["audit_6_sessions"] = audit_trials(rng, n_units, 6)
    print(f"{'case':<22}{'metric':<22}{'value':>10}")
    for case, metrics in results.items():
        for name, value in metrics.items():
            print(f"{case:<22}{name:<22}{value:>10.4f}")
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "thermal.json").write_text(json.dumps({"trials": trials, "results": results}, indent=2))


if __name__ == "__main__":
    main()
