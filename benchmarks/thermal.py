"""Temperature-model and drift-audit acceptance numbers.

Coefficient-level Monte Carlo: each trial draws a unit's true bias polynomial, "calibrates" it at
chamber plateaus with the stated standard error, and fits the temperature model. Reports

- how often the chosen order equals the true order (target >= 90 %),
- the coverage of the stated 95 % intervals of the temperature coefficients,
- the drift audit on a synthetic fleet of accelerometer triads (12 parameters, 4 families per
  unit, 6 sessions each at 25 C, stated se 2 mm/s^2 and the same true scatter): the per-unit
  false-alarm rate with no drift (target <= 1 % at the default ``alpha = 0.01``) with a 95 %
  Wilson interval, the per-check rates (history rows flagged; per-parameter ``|z| > 2.576``), and
  the per-unit detection rate of a jump of 3 and 5 sigma on ``b_x, b_y, b_z`` and of 3 sigma on
  ``b_x`` alone. Sigma is the audit's own standard deviation of (latest - history mean),
  ``sqrt(se_latest^2 + s_hist^2 / m)``, read back per unit and parameter from the quiet audit.
- the same audit on a fleet calibrated at 5, 25 and 45 C twice and then at 25 C (the latest):
  biases and scale factors move with temperature as ``c1 dT + c2 dT^2`` (``c1 ~ N(0, 3e-4)`` per
  C, ``c2 ~ N(0, 5e-6)`` per C^2: about 3 and 1 se over 20 C, so the quadratic term is not
  always resolved), the thermal check compares the latest calibration with the model of the six
  earlier sessions and the history check with the two earlier 25 C sessions. Reported: per-unit
  false alarms of the combined decision and of each check, the quiet thermal z, and detection of
  3 and 5 sigma on the three biases (sigma: the thermal check's ``sqrt(se^2 + se_pred^2)``).

Usage: ``python benchmarks/thermal.py [--quick]``; writes ``benchmarks/results/thermal.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from strapcal.audit import REGISTRY, audit_fleet, build_registry, flagged_units
from strapcal.schemas import COEFFICIENTS, SESSIONS
from strapcal.thermal import fit_polynomial
from thermal_sim import rate_ci, units_with  # the simulated benchmark's counting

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


BIASES = ("b_x", "b_y", "b_z")
TRIAD = (*BIASES, "dS_x", "dS_y", "dS_z", "theta_yz", "theta_xy", "theta_zx")
TRIAD += ("S_nl_x", "S_nl_y", "S_nl_z")
JUMPS: tuple[tuple[float, tuple[str, ...]], ...] = ((3.0, BIASES), (5.0, BIASES), (3.0, ("b_x",)))


def _fleet(rng: np.random.Generator, n_units: int, n_sessions: int) -> pl.DataFrame:
    """REGISTRY of ``n_units`` triads: per-unit true values, session noise ``SE``, no drift."""
    n_p = len(TRIAD)
    n = n_units * n_sessions * n_p
    unit_i = np.repeat(np.arange(n_units), n_sessions * n_p)
    sess_i = np.tile(np.repeat(np.arange(n_sessions), n_p), n_units)
    par_i = np.tile(np.arange(n_p), n_units * n_sessions)
    base = rng.normal(0.05, 0.01, (n_units, n_p))
    coef = pl.DataFrame(
        {
            "unit": np.array([f"u{u:04d}" for u in range(n_units)])[unit_i],
            "session": np.array([f"s{s}" for s in range(n_sessions)])[sess_i],
            "sensor": "acc",
            "method": "triad_lm",
            "parameter": np.array(TRIAD)[par_i],
            "value": base[unit_i, par_i] + rng.normal(0.0, SE, n),
            "se": SE,
            "uom": "",
            "observable": True,
            "temp_c": 25.0,
        }
    ).cast(pl.Schema(COEFFICIENTS))
    sess = (
        coef.select("unit", "session")
        .unique(maintain_order=True)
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


def audit_trials(rng: np.random.Generator, n_units: int, n_sessions: int) -> dict[str, Any]:
    reg = _fleet(rng, n_units, n_sessions)
    quiet = audit_fleet(reg)
    hist = quiet.filter(pl.col("check") == "history")
    out: dict[str, Any] = {
        "units": n_units,
        "sessions": n_sessions,
        "families_per_unit": sorted(set(hist["n_families"].to_list())),
        "false_alarm_per_unit": rate_ci(len(flagged_units(quiet)), n_units),
        "flagged_rows_per_check": rate_ci(int(hist["flagged"].sum()), hist.height),
        "z_beyond_2576_per_check": rate_ci(int((hist["z"].abs() > 2.576).sum()), hist.height),
    }
    sigma = hist.select(
        "unit", "parameter", ((pl.col("value") - pl.col("reference")) / pl.col("z")).alias("sig")
    )
    last = f"s{n_sessions - 1}"
    for js, moved in JUMPS:
        jumped = (
            reg.join(sigma, on=["unit", "parameter"], how="left")
            .with_columns(
                pl.when((pl.col("session") == last) & pl.col("parameter").is_in(list(moved)))
                .then(pl.col("value") + js * pl.col("sig"))
                .otherwise(pl.col("value"))
                .alias("value")
            )
            .drop("sig")
        )
        res = audit_fleet(jumped)
        rows = res.filter((pl.col("check") == "history") & pl.col("parameter").is_in(list(moved)))
        key = f"jump_{js:g}sigma_" + ("b_xyz" if moved == BIASES else "+".join(moved))
        out[key] = {
            "detection_per_unit": rate_ci(len(flagged_units(res)), n_units),
            "moved_rows_flagged_per_check": rate_ci(int(rows["flagged"].sum()), rows.height),
        }
    return out


THERMAL_TEMPS = (5.0, 25.0, 45.0, 5.0, 25.0, 45.0, 25.0)


def _thermal_fleet(rng: np.random.Generator, n_units: int) -> pl.DataFrame:
    """REGISTRY of triads calibrated at :data:`THERMAL_TEMPS` (the last is the latest)."""
    n_p, n_s = len(TRIAD), len(THERMAL_TEMPS)
    n = n_units * n_s * n_p
    unit_i = np.repeat(np.arange(n_units), n_s * n_p)
    sess_i = np.tile(np.repeat(np.arange(n_s), n_p), n_units)
    par_i = np.tile(np.arange(n_p), n_units * n_s)
    moves = np.zeros(n_p)
    moves[:6] = 1.0  # biases and scale factors depend on temperature
    c0 = rng.normal(0.05, 0.01, (n_units, n_p))
    c1 = rng.normal(0.0, 3e-4, (n_units, n_p)) * moves
    c2 = rng.normal(0.0, 5e-6, (n_units, n_p)) * moves
    temp = np.asarray(THERMAL_TEMPS)[sess_i]
    dt = temp - 25.0
    value = c0[unit_i, par_i] + c1[unit_i, par_i] * dt + c2[unit_i, par_i] * dt**2
    return pl.DataFrame(
        {
            "unit": np.array([f"t{u:04d}" for u in range(n_units)])[unit_i],
            "session": np.array([f"s{s}" for s in range(n_s)])[sess_i],
            "date": np.array([f"2026-{s + 1:02d}-01" for s in range(n_s)])[sess_i],
            "temp_c": temp,
            "sensor": "acc",
            "method": "triad_lm",
            "parameter": np.array(TRIAD)[par_i],
            "value": value + rng.normal(0.0, SE, n),
            "se": SE,
            "uom": "",
            "source_hash": "0" * 64,
            "source": "fit.acc_triad",
        }
    ).cast(pl.Schema(REGISTRY))


def _drifted(audit: pl.DataFrame) -> int:
    return int(audit.group_by("unit").agg(pl.col("unit_drift").first())["unit_drift"].sum())


def audit_thermal_trials(rng: np.random.Generator, n_units: int) -> dict[str, Any]:
    """False alarms and detection of the audit on units calibrated at several temperatures."""
    reg = _thermal_fleet(rng, n_units)
    quiet = audit_fleet(reg)
    therm = quiet.filter((pl.col("check") == "thermal") & pl.col("family").is_not_null())
    z = therm["z"].to_numpy()
    out: dict[str, Any] = {
        "units": n_units,
        "temperatures_c": list(THERMAL_TEMPS),
        "families_per_unit": sorted(set(quiet["n_families"].to_list())),
        "false_alarm_per_unit": rate_ci(_drifted(quiet), n_units),
        "false_alarm_per_unit_thermal": rate_ci(units_with(quiet, "thermal"), n_units),
        "false_alarm_per_unit_history": rate_ci(units_with(quiet, "history"), n_units),
        "thermal_z": {
            "n": int(z.size),
            "mean": float(z.mean()),
            "sd": float(z.std()),
            "median_abs": float(np.median(np.abs(z))),
            "beyond_2576": rate_ci(int(np.sum(np.abs(z) > 2.576)), int(z.size)),
        },
    }
    sigma = therm.select(
        "unit", "parameter", ((pl.col("value") - pl.col("reference")) / pl.col("z")).alias("sig")
    )
    last = f"s{len(THERMAL_TEMPS) - 1}"
    for js in (3.0, 5.0):
        jumped = (
            reg.join(sigma, on=["unit", "parameter"], how="left")
            .with_columns(
                pl.when((pl.col("session") == last) & pl.col("parameter").is_in(list(BIASES)))
                .then(pl.col("value") + js * pl.col("sig"))
                .otherwise(pl.col("value"))
                .alias("value")
            )
            .drop("sig")
        )
        res = audit_fleet(jumped)
        out[f"jump_{js:g}sigma_b_xyz"] = {
            "detection_per_unit": rate_ci(_drifted(res), n_units),
            "detection_per_unit_thermal": rate_ci(units_with(res, "thermal"), n_units),
            "detection_per_unit_history": rate_ci(units_with(res, "history"), n_units),
        }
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
    audit = audit_trials(rng, n_units, 6)
    print(f"{'case':<22}{'metric':<22}{'value':>10}")
    for case, metrics in results.items():
        for name, value in metrics.items():
            print(f"{case:<22}{name:<22}{value:>10.4f}")

    def line(r: dict[str, Any]) -> str:
        lo, hi = r["ci95"]
        return f"{r['k']}/{r['n']} = {r['rate']:.2%} (95 % CI {lo:.2%}..{hi:.2%})"

    print(
        f"drift audit: {n_units} units x 6 sessions, {audit['families_per_unit']} families per "
        "unit, alpha 0.01 per unit"
    )
    print(f"  no drift: units flagged {line(audit['false_alarm_per_unit'])}")
    print(f"            history rows flagged {line(audit['flagged_rows_per_check'])}")
    print(f"            |z| > 2.576 {line(audit['z_beyond_2576_per_check'])}")
    for key, v in audit.items():
        if key.startswith("jump_"):
            print(f"  {key}: units flagged {line(v['detection_per_unit'])}")
    t0 = time.perf_counter()
    warm = audit_thermal_trials(rng, n_units)
    t_warm = time.perf_counter() - t0
    print(
        f"drift audit at several temperatures: {n_units} units, sessions at "
        f"{', '.join(f'{t:g}' for t in THERMAL_TEMPS)} C (latest last), "
        f"{warm['families_per_unit']} families per unit ({t_warm:.1f} s)"
    )
    print(f"  no drift: units flagged {line(warm['false_alarm_per_unit'])}")
    print(f"            by the thermal check {line(warm['false_alarm_per_unit_thermal'])}")
    print(f"            by the history check {line(warm['false_alarm_per_unit_history'])}")
    zq = warm["thermal_z"]
    print(
        f"            thermal z ({zq['n']}): mean {zq['mean']:+.3f}, sd {zq['sd']:.3f}, "
        f"median |z| {zq['median_abs']:.3f}, |z| > 2.576 {line(zq['beyond_2576'])}"
    )
    for key, v in warm.items():
        if key.startswith("jump_"):
            print(
                f"  {key}: units flagged {line(v['detection_per_unit'])}; thermal check "
                f"{line(v['detection_per_unit_thermal'])}; history check "
                f"{line(v['detection_per_unit_history'])}"
            )
    load = Path("/proc/loadavg").read_text().split()[:3]
    print(f"load average: {' '.join(load)}")
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "thermal.json").write_text(
        json.dumps(
            {
                "trials": trials,
                "results": results,
                "audit_6_sessions": audit,
                "audit_thermal": warm,
                "seconds_audit_thermal": t_warm,
                "loadavg": load,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
