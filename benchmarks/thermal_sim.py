"""Temperature model and drift audit through the simulator and the real stages.

Each trial simulates one unit of the ``paper`` preset in the ``eighteen_position`` protocol at
several chamber temperatures, runs ``segment.detect`` -> ``fit.acc_triad`` (``triad_lm``, nominal
per-axis conversion) -> ``thermal.fit`` and compares the fitted temperature polynomials of the
twelve accelerometer triad parameters with the simulator's truth.

Truth. The simulator moves each triad parameter as ``p(T) = p + tc1 dT + tc2 dT^2`` (``dT = T -
t_ref``). A trial fixes the true order of the biases and scale factors (0, 1 or 2 in turn) by
setting ``tc1``/``tc2`` to zero or to ``+-U(0.5, 1.5)`` times the preset's spread; angles and
``S_nl`` have no temperature coefficient in the preset (true order 0). The fit converts raw data
with the nominal sensor conversion, so the truth it estimates is the exactly equivalent triad
(:func:`strapcal.sim.equivalent_triad`) at each temperature; with ``S_nl`` independent of
temperature that map is affine, and the true polynomial in the nominal frame has the same order.

Reported: the fraction of (trial, parameter) pairs whose chosen order equals the true order
(target >= 90 %), and the coverage of the stated 95 % intervals ``|a_k - a_k,true| <= 1.96 se``
over every coefficient of every fit whose order is at least the true order.

Drift audit. A fleet of units with four sessions each at 25 C and no drift gives the false-alarm
rate of the ``history`` check (per check and per unit). Sigma there means the audit's own
standard deviation of the difference between the latest calibration and the history mean,
``sigma = sqrt(se_latest^2 + s_hist^2 / m)`` (``m = 3`` earlier sessions). The last session is
then simulated again with the same noise and a bias jump of ``3 sigma`` (and ``5 sigma``) on
``b_x, b_y, b_z``; reported are the detection rates per check and per unit.

Usage: ``python benchmarks/thermal_sim.py [--quick] [--trials N] [--units N]``; writes
``benchmarks/results/thermal_sim.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from strapcal import protocols
from strapcal.audit import flagged_units
from strapcal.datasets import source_hash
from strapcal.models import ACC_PARAMS, GYR_PARAMS
from strapcal.pipeline.registry import StageContext, get_stage
from strapcal.schemas import SESSIONS
from strapcal.sensors import get_sensor_model
from strapcal.sim import UnitTruth, draw_unit, equivalent_triad, get_preset, simulate_session
from strapcal.sim.io import session_files
from strapcal.sim.session import SimOptions

TEMPS = (-10.0, 5.0, 20.0, 35.0, 50.0, 65.0)
RATE_HZ = 50.0
THERMAL_PARAMS = ("b_x", "b_y", "b_z", "dS_x", "dS_y", "dS_z")


def run_stage(name: str, ctx: StageContext, **params: Any) -> Mapping[str, Any]:
    """Run the registered stage ``name`` as the engine would (params validated by the class)."""
    spec = get_stage(name)
    return spec.func(ctx, spec.params(**params))


def controlled_truth(*, unit: str, seed: int, order: int) -> UnitTruth:
    """A ``paper`` unit whose bias and scale temperature polynomials have exactly ``order``."""
    preset = get_preset("paper")
    base = draw_unit(preset, unit=unit, seed=seed)
    rng = np.random.default_rng(np.random.SeedSequence([seed, order, 99]))
    tc1 = np.zeros(12)
    tc2 = np.zeros(12)
    for i in range(3, 9):  # b_x..b_z, dS_x..dS_z
        sign = rng.choice([-1.0, 1.0], size=2)
        mag = rng.uniform(0.5, 1.5, size=2)
        if order >= 1:
            tc1[i] = sign[0] * mag[0] * preset.acc_tc1_sd[i]
        if order >= 2:
            tc2[i] = sign[1] * mag[1] * preset.acc_tc2_sd[i]
    return dataclasses.replace(
        base,
        acc_tc1=tuple(float(v) for v in tc1),
        acc_tc2=tuple(float(v) for v in tc2),
        acc_hyst=(0.0, 0.0, 0.0),
        gyr_hyst=(0.0, 0.0, 0.0),
    )


def nominal_params(truth: UnitTruth, temp_c: float, *, sensor: str = "acc") -> np.ndarray:
    """The triad parameters of ``sensor`` a nominally converted fit sees at ``temp_c``."""
    dt = temp_c - truth.t_ref_c
    p = np.asarray(truth.acc_params) + np.asarray(truth.acc_tc1) * dt
    p = p + np.asarray(truth.acc_tc2) * dt * dt
    q = np.asarray(truth.gyr_params) + np.asarray(truth.gyr_tc1) * dt
    q = q + np.asarray(truth.gyr_tc2) * dt * dt
    at_t = dataclasses.replace(
        truth, acc_params=tuple(float(v) for v in p), gyr_params=tuple(float(v) for v in q)
    )
    model = get_sensor_model(truth.sensor_model)
    acc, gyr = equivalent_triad(
        at_t,
        acc_sf=(model.acc.scale,) * 3,
        acc_braw=(model.acc.offset,) * 3,
        gyr_sf=(model.gyr.scale,) * 3,
        gyr_braw=(model.gyr.offset,) * 3,
    )
    return acc if sensor == "acc" else gyr


def nominal_truth_polynomials(truth: UnitTruth, *, sensor: str = "acc") -> dict[str, np.ndarray]:
    """True ``a_0..a_2`` in ``(T - t_ref)`` per triad parameter of ``sensor``, nominal frame."""
    temps = np.array([-30.0, 0.0, 25.0, 50.0, 80.0])
    values = np.array([nominal_params(truth, float(t), sensor=sensor) for t in temps])
    coef = np.polynomial.polynomial.polyfit(temps - truth.t_ref_c, values, 2)
    names = ACC_PARAMS if sensor == "acc" else GYR_PARAMS
    return {name: coef[:, i] for i, name in enumerate(names)}


def true_order(poly: np.ndarray) -> int:
    """Order of a noise-free polynomial (coefficients below round-off count as zero)."""
    scale = max(abs(float(poly[0])), 1e-12)
    nz = [k for k in range(len(poly)) if abs(float(poly[k])) > 1e-12 * scale * 100**k]
    return max(nz) if nz else 0


def simulate_unit(
    truth: UnitTruth,
    *,
    sessions: Sequence[tuple[str, float]],
    seed: int,
    protocol: str = "eighteen_position",
    dates: Sequence[str] | None = None,
    sensor_model: str | None = None,
) -> tuple[pl.DataFrame, pl.DataFrame]:
    """SAMPLES and SESSIONS frames of ``truth`` in ``protocol``, one session per (id, temp)."""
    proto = protocols.get(protocol)
    samples: list[pl.DataFrame] = []
    rows: list[dict[str, Any]] = []
    for i, (sid, temp) in enumerate(sessions):
        date = dates[i] if dates is not None else "2000-01-01"
        sim = simulate_session(
            truth,
            proto,
            session=sid,
            seed=seed,
            sample_rate_hz=RATE_HZ,
            temperature_c=temp,
            options=SimOptions(date=date),
        )
        lead = [pl.lit(truth.unit).alias("unit"), pl.lit(sid).alias("session")]
        samples.append(sim.samples.select(*lead, pl.all()))
        meta = sim.meta
        rows.append(
            {
                "unit": truth.unit,
                "session": sid,
                "date": meta.date,
                "sensor_model": sensor_model or meta.sensor_model,
                "acc_raw_unit": meta.raw_units["acc"],
                "gyr_raw_unit": meta.raw_units["gyr"],
                "sample_rate_hz": meta.sample_rate_hz,
                "protocol": meta.protocol,
                "protocol_yaml": protocols.dump(proto),
                "temperature_setpoint_c": meta.temperature_setpoint_c,
                "operator": meta.operator,
                "notes": meta.notes,
                "source_hash": source_hash(session_files(sim)),
            }
        )
    return (
        pl.concat(samples).sort("session", "t", maintain_order=True),
        pl.DataFrame(rows, schema=SESSIONS).sort("session"),
    )


def acc_calibrations(samples: pl.DataFrame, sessions: pl.DataFrame) -> pl.DataFrame:
    """``segment.detect`` then ``fit.acc_triad`` (``triad_lm``) of every session."""
    unit = str(sessions["unit"][0])
    seg = run_stage(
        "segment.detect", StageContext(unit=unit, inputs={"samples": samples, "sessions": sessions})
    )
    acc = run_stage(
        "fit.acc_triad",
        StageContext(unit=unit, inputs={"segments": seg["segments"], "sessions": sessions}),
        sessions=tuple(sessions["session"].to_list()),
        methods=("triad_lm",),
    )
    return acc["coefficients"]


def thermal_of(
    coefficients: pl.DataFrame, sessions: pl.DataFrame, **params: Any
) -> tuple[pl.DataFrame, pl.DataFrame]:
    """``thermal.fit`` of one unit: its (thermal, status) tables."""
    unit = str(sessions["unit"][0])
    out = run_stage(
        "thermal.fit",
        StageContext(unit=unit, inputs={"sessions": sessions, "acc_coefficients": coefficients}),
        **params,
    )
    return out["thermal"], out["status"]


def thermal_trial(*, seed: int, order: int, temps: Sequence[float] = TEMPS) -> list[dict[str, Any]]:
    """One unit: per accelerometer parameter, the chosen and true order and the z of each coef."""
    unit = f"th-{seed:04d}"
    truth = controlled_truth(unit=unit, seed=seed, order=order)
    samples, sessions = simulate_unit(
        truth, sessions=[(f"eighteen_position-T{t:g}", t) for t in temps], seed=seed
    )
    thermal, _ = thermal_of(acc_calibrations(samples, sessions), sessions)
    polys = nominal_truth_polynomials(truth)
    out = []
    for r in thermal.filter(pl.col("direction") == "all").iter_rows(named=True):
        poly = polys[r["parameter"]]
        k_true = true_order(poly)
        z = [
            (float(c) - float(poly[k] if k < len(poly) else 0.0)) / float(s)
            for k, (c, s) in enumerate(zip(r["coef"], r["coef_se"], strict=True))
        ]
        out.append(
            {
                "seed": seed,
                "parameter": r["parameter"],
                "true_order": k_true,
                "order": int(r["order"]),
                "z": z,
            }
        )
    return out


def drift_fleet(
    *, n_units: int, seed: int, n_sessions: int = 4, jump_sigma: Sequence[float] = (3.0, 5.0)
) -> dict[str, Any]:
    """No-drift fleet (false alarms) and the same fleet with a bias jump in the last session."""
    reg_stage = "fleet.registry"
    units = [f"dr-{seed:04d}-{u:03d}" for u in range(n_units)]
    sids = [f"eighteen_position-s{i + 1}" for i in range(n_sessions)]
    dates = [f"2026-0{i + 1}-15" for i in range(n_sessions)]
    truths = {u: draw_unit(get_preset("paper"), unit=u, seed=seed) for u in units}
    coef: dict[str, pl.DataFrame] = {}
    sess: dict[str, pl.DataFrame] = {}
    for u in units:
        samples, sessions = simulate_unit(
            truths[u], sessions=[(s, 25.0) for s in sids], seed=seed, dates=dates
        )
        coef[u], sess[u] = acc_calibrations(samples, sessions), sessions

    def audit(coefs: Mapping[str, pl.DataFrame]) -> pl.DataFrame:
        ctx = StageContext(
            unit=None,
            inputs={
                "sessions": pl.concat(list(sess.values())),
                "acc_coefficients": pl.concat(list(coefs.values())),
            },
            units=tuple(units),
        )
        reg = run_stage(reg_stage, ctx)["registry"]
        ctx = StageContext(unit=None, inputs={"registry": reg}, units=tuple(units))
        return run_stage("fleet.audit", ctx)["audit"]

    quiet = audit(coef)
    hist = quiet.filter(pl.col("check") == "history")
    result: dict[str, Any] = {
        "units": n_units,
        "history_checks": hist.height,
        "false_alarms": int(hist["flagged"].sum()),
        "false_alarm_rate_per_check": float(hist["flagged"].mean() or 0.0),
        "false_alarm_rate_per_unit": len(flagged_units(quiet, checks=("history",))) / n_units,
        "quiet_audit": quiet,
        "jumps": {},
    }
    # sigma of each bias: the audit's own standard deviation of (latest - history mean)
    sig = hist.filter(pl.col("parameter").is_in(["b_x", "b_y", "b_z"])).with_columns(
        ((pl.col("value") - pl.col("reference")) / pl.col("z")).alias("sigma")
    )
    for js in jump_sigma:
        jumped = dict(coef)
        for u in units:
            s_u = sig.filter(pl.col("unit") == u)
            sigma = dict(zip(s_u["parameter"].to_list(), s_u["sigma"].to_list(), strict=True))
            truth = truths[u]
            base = nominal_params(truth, truth.t_ref_c)
            p = np.array(truth.acc_params)
            for i, name in ((3, "b_x"), (4, "b_y"), (5, "b_z")):
                bumped = p.copy()
                bumped[i] += 1.0
                gain = (
                    nominal_params(
                        dataclasses.replace(truth, acc_params=tuple(bumped)), truth.t_ref_c
                    )[i]
                    - base[i]
                )
                p[i] += js * float(sigma[name]) / gain
            t_jump = dataclasses.replace(truth, acc_params=tuple(float(v) for v in p))
            samples, last = simulate_unit(
                t_jump, sessions=[(sids[-1], 25.0)], seed=seed, dates=dates[-1:]
            )
            new_last = acc_calibrations(samples, last)
            jumped[u] = pl.concat([coef[u].filter(pl.col("session") != sids[-1]), new_last]).sort(
                "session"
            )
        res = audit(jumped)
        bias = res.filter(
            (pl.col("check") == "history") & pl.col("parameter").is_in(["b_x", "b_y", "b_z"])
        )
        shift = bias.join(
            hist.select("unit", "parameter", pl.col("z").alias("z0")), on=["unit", "parameter"]
        ).with_columns((pl.col("z") - pl.col("z0")).alias("dz"))
        result["jumps"][f"{js:g}"] = {
            "detection_rate_per_check": float(bias["flagged"].mean() or 0.0),
            "detection_rate_per_unit": len(flagged_units(res, checks=("history",))) / n_units,
            "z_shift_median": float(np.median(shift["dz"].to_numpy())),
            "z_shift": shift,
            "audit": res,
        }
    return result


def main() -> None:
    """Run the trials, print a table, write ``benchmarks/results/thermal_sim.json``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="few trials (smoke run)")
    ap.add_argument("--trials", type=int, default=None, help="thermal trials (units)")
    ap.add_argument("--units", type=int, default=None, help="units of the drift fleet")
    args = ap.parse_args()
    trials = args.trials or (3 if args.quick else 45)
    n_units = args.units or (4 if args.quick else 60)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    for i in range(trials):
        rows.append({"order_of_trial": i % 3, "rows": thermal_trial(seed=1000 + i, order=i % 3)})
    flat = [r for t in rows for r in t["rows"]]
    hits = sum(r["order"] == r["true_order"] for r in flat)
    cov_n = cov_in = 0
    per_param: dict[str, dict[str, float]] = {}
    for name in ACC_PARAMS:
        sel = [r for r in flat if r["parameter"] == name]
        ok = sum(r["order"] == r["true_order"] for r in sel)
        zs = [abs(z) for r in sel if r["order"] >= r["true_order"] for z in r["z"]]
        per_param[name] = {
            "order_correct": ok / max(len(sel), 1),
            "coverage_95": sum(z <= 1.96 for z in zs) / max(len(zs), 1),
        }
        cov_n += len(zs)
        cov_in += sum(z <= 1.96 for z in zs)
    t_thermal = time.perf_counter() - t0
    drift = drift_fleet(n_units=n_units, seed=5)
    t_total = time.perf_counter() - t0
    print(f"thermal: {trials} simulated units at {len(TEMPS)} temperatures ({t_thermal:.0f} s)")
    print(f"{'parameter':10} {'order ok':>9} {'cover95':>8}")
    for name, v in per_param.items():
        print(f"{name:10} {v['order_correct']:9.1%} {v['coverage_95']:8.1%}")
    print(f"{'all':10} {hits / len(flat):9.1%} {cov_in / max(cov_n, 1):8.1%}")
    print(
        f"drift audit: {n_units} units x 4 sessions; false alarms (history check) "
        f"{drift['false_alarms']}/{drift['history_checks']} = "
        f"{drift['false_alarm_rate_per_check']:.2%} per check, "
        f"{drift['false_alarm_rate_per_unit']:.1%} of units"
    )
    for js, v in drift["jumps"].items():
        print(
            f"  bias jump {js} sigma: detected {v['detection_rate_per_check']:.1%} per check, "
            f"{v['detection_rate_per_unit']:.1%} of units; median z shift "
            f"{v['z_shift_median']:.2f}"
        )
    out = {
        "trials": trials,
        "temperatures_c": list(TEMPS),
        "sample_rate_hz": RATE_HZ,
        "order_correct": hits / len(flat),
        "coverage_95": cov_in / max(cov_n, 1),
        "per_parameter": per_param,
        "drift": {
            "units": n_units,
            "sigma": "sqrt(se_latest^2 + s_hist^2/m), the audit's own sd of latest - history",
            "false_alarm_rate_per_check": drift["false_alarm_rate_per_check"],
            "false_alarm_rate_per_unit": drift["false_alarm_rate_per_unit"],
            "history_checks": drift["history_checks"],
            "jumps": {
                k: {kk: vv for kk, vv in v.items() if not isinstance(vv, pl.DataFrame)}
                for k, v in drift["jumps"].items()
            },
        },
        "seconds": t_total,
    }
    path = Path(__file__).resolve().parent / "results" / "thermal_sim.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
