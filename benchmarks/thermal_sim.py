"""Temperature model and drift audit through the simulator and the real stages.

Each trial simulates one unit of the ``paper`` preset in the ``eighteen_position`` protocol at
several chamber temperatures, runs ``segment.detect`` -> ``fit.acc_triad`` (``triad_lm``, nominal
per-axis conversion) -> ``thermal.fit`` and compares the fitted temperature polynomials of the
twelve accelerometer triad parameters with the simulator's truth. Gyro trials also record the
``eighteen_rate`` rate table at each temperature and run ``fit.gyr_triad`` (``triad_lm``, vector
residual: the accelerometer fit of the nearest temperature is the gravity reference, as in the
example pipeline), so the twelve gyro triad parameters get temperature models too.

Truth. The simulator moves each triad parameter as ``p(T) = p + tc1 dT + tc2 dT^2`` (``dT = T -
t_ref``). A trial fixes the true order of the biases and scale factors of both triads (0, 1 or 2
in turn) by setting ``tc1``/``tc2`` to zero or to ``+-U(0.5, 1.5)`` times the preset's spread;
angles and ``S_nl`` have no temperature coefficient in the preset (true order 0). The fit converts
raw data with the nominal sensor conversion, so the truth it estimates is the exactly equivalent
triad (:func:`strapcal.sim.equivalent_triad`) at each temperature; with ``S_nl`` and the per-axis
conversion independent of temperature that map is affine, and the true polynomial in the nominal
frame has the same order (for the gyro the map is ``b' = (b + c)/a``, ``1 + dS' = (1 + dS)/a``).

Reported, separately for the accelerometer and the gyro: the fraction of (trial, parameter) pairs
whose chosen order equals the true order (target >= 90 %), and the coverage of the stated 95 %
intervals ``|a_k - a_k,true| <= 1.96 se`` over every coefficient of every fit whose order is at
least the true order.

Drift audit. A fleet of units with four sessions each at 25 C and no drift gives the false-alarm
rate of the per-unit drift decision (``fleet.audit`` with its default ``alpha = 0.01``; target
<= 1 % of units, with a 95 % Wilson interval), and, for reference, the per-check rates: the
share of history rows flagged by the rule and the share of per-parameter ``|z| > 2.576`` (what a
per-parameter 1 % test would flag). Sigma means the audit's own standard deviation of the
difference between the latest calibration and the history mean,
``sigma = sqrt(se_latest^2 + s_hist^2 / m)`` (``m = 3`` earlier sessions), read back from the
quiet audit per unit and bias. The last session is then simulated again with the same noise and
a bias jump of 3 and 5 sigma on ``b_x, b_y, b_z`` together, and of 3 sigma on ``b_x`` alone;
reported are the detection rates per unit (with Wilson intervals) and per check.

Drift audit, temperature variant (:func:`drift_fleet_thermal`). Each unit (the preset's own
temperature coefficients) is calibrated at 5, 25 and 45 C twice, then at 25 C (the latest). The
audit's thermal check compares the latest calibration with the prediction of a temperature
polynomial fitted to the six earlier sessions (out of sample); the history check compares it with
the two earlier 25 C sessions; the per-unit decision combines both (8 families: 4 per check).
Reported: the per-unit false-alarm rate of the combined decision (target <= 1 %, Wilson
interval), the rates of each check on its own (a unit with a rejected family of that check), the
quiet thermal z (mean, sd, median ``|z|``: standard normal when the out-of-sample model is
right), and the detection rates of a jump of 3 and 5 sigma on ``b_x, b_y, b_z``, where sigma is
the thermal check's own ``sqrt(se_latest^2 + se_pred^2)`` read back from the quiet audit.

Usage: ``python benchmarks/thermal_sim.py [--quick] [--trials N] [--gyro-trials N] [--units N]
[--thermal-units N]`` (``0`` skips a part); writes ``benchmarks/results/thermal_sim.json``.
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
from scipy.stats import binomtest

from strapcal import protocols
from strapcal.audit import flagged_units
from strapcal.ingest.session import session_row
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
BIASES = ("b_x", "b_y", "b_z")
#: Drift jumps: (size in the audit's sigma, parameters moved together).
JUMPS: tuple[tuple[float, tuple[str, ...]], ...] = ((3.0, BIASES), (5.0, BIASES), (3.0, ("b_x",)))


def wilson(k: int, n: int) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion ``k / n``."""
    if n == 0:
        return (0.0, 1.0)
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return (float(ci.low), float(ci.high))


def jump_key(sigma: float, params: Sequence[str]) -> str:
    """``"3"`` for a jump on the three biases, ``"3:b_x"`` for one on ``b_x`` alone."""
    return f"{sigma:g}" if tuple(params) == BIASES else f"{sigma:g}:{'+'.join(params)}"


def run_stage(name: str, ctx: StageContext, **params: Any) -> Mapping[str, Any]:
    """Run the registered stage ``name`` as the engine would (params validated by the class)."""
    spec = get_stage(name)
    return spec.func(ctx, spec.params(**params))


def controlled_truth(*, unit: str, seed: int, order: int) -> UnitTruth:
    """A ``paper`` unit whose accelerometer and gyro bias and scale temperature polynomials have
    exactly ``order``."""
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
    rng_g = np.random.default_rng(np.random.SeedSequence([seed, order, 98]))
    gtc1 = np.zeros(12)
    gtc2 = np.zeros(12)
    for i in range(6, 12):  # b_x..b_z, dS_x..dS_z of the gyro
        sign = rng_g.choice([-1.0, 1.0], size=2)
        mag = rng_g.uniform(0.5, 1.5, size=2)
        if order >= 1:
            gtc1[i] = sign[0] * mag[0] * preset.gyr_tc1_sd[i]
        if order >= 2:
            gtc2[i] = sign[1] * mag[1] * preset.gyr_tc2_sd[i]
    return dataclasses.replace(
        base,
        acc_tc1=tuple(float(v) for v in tc1),
        acc_tc2=tuple(float(v) for v in tc2),
        gyr_tc1=tuple(float(v) for v in gtc1),
        gyr_tc2=tuple(float(v) for v in gtc2),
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
        row = session_row(sim.meta, protocol_yaml=protocols.dump(proto), files=session_files(sim))
        if sensor_model:
            row["sensor_model"] = sensor_model
        rows.append(row)
    return (
        pl.concat(samples).sort("session", "t", maintain_order=True),
        pl.DataFrame(rows, schema=SESSIONS).sort("session"),
    )


def _segments(samples: pl.DataFrame, sessions: pl.DataFrame) -> pl.DataFrame:
    unit = str(sessions["unit"][0])
    ctx = StageContext(unit=unit, inputs={"samples": samples, "sessions": sessions})
    return run_stage("segment.detect", ctx)["segments"]


def acc_calibrations(
    samples: pl.DataFrame, sessions: pl.DataFrame, *, segments: pl.DataFrame | None = None
) -> pl.DataFrame:
    """``segment.detect`` then ``fit.acc_triad`` (``triad_lm``) of every static-pose session."""
    unit = str(sessions["unit"][0])
    seg = _segments(samples, sessions) if segments is None else segments
    static = sessions.filter(pl.col("protocol") != "eighteen_rate")
    acc = run_stage(
        "fit.acc_triad",
        StageContext(unit=unit, inputs={"segments": seg, "sessions": sessions}),
        sessions=tuple(static["session"].to_list()),
        methods=("triad_lm",),
    )
    return acc["coefficients"]


def gyr_calibrations(
    segments: pl.DataFrame, sessions: pl.DataFrame, acc: pl.DataFrame
) -> pl.DataFrame:
    """``fit.gyr_triad`` (``triad_lm``, vector residual against ``acc``) of every rate session."""
    unit = str(sessions["unit"][0])
    rate = sessions.filter(pl.col("protocol") == "eighteen_rate")
    gyr = run_stage(
        "fit.gyr_triad",
        StageContext(
            unit=unit, inputs={"segments": segments, "sessions": sessions, "acc_triad": acc}
        ),
        sessions=tuple(rate["session"].to_list()),
        methods=("triad_lm",),
    )
    return gyr["coefficients"]


def thermal_of(
    coefficients: pl.DataFrame,
    sessions: pl.DataFrame,
    gyr_coefficients: pl.DataFrame | None = None,
    **params: Any,
) -> tuple[pl.DataFrame, pl.DataFrame]:
    """``thermal.fit`` of one unit: its (thermal, status) tables."""
    unit = str(sessions["unit"][0])
    inputs = {"sessions": sessions, "acc_coefficients": coefficients}
    if gyr_coefficients is not None:
        inputs["gyr_coefficients"] = gyr_coefficients
    out = run_stage("thermal.fit", StageContext(unit=unit, inputs=inputs), **params)
    return out["thermal"], out["status"]


def thermal_trial(
    *, seed: int, order: int, temps: Sequence[float] = TEMPS, gyro: bool = False
) -> list[dict[str, Any]]:
    """One unit: per triad parameter (accelerometer; with ``gyro`` also the gyro), the chosen
    and true order and the z of each coefficient."""
    unit = f"th-{seed:04d}"
    truth = controlled_truth(unit=unit, seed=seed, order=order)
    samples, sessions = simulate_unit(
        truth, sessions=[(f"eighteen_position-T{t:g}", t) for t in temps], seed=seed
    )
    if gyro:
        r_samples, r_sessions = simulate_unit(
            truth,
            sessions=[(f"eighteen_rate-T{t:g}", t) for t in temps],
            seed=seed,
            protocol="eighteen_rate",
        )
        samples = pl.concat([samples, r_samples]).sort("session", "t", maintain_order=True)
        sessions = pl.concat([sessions, r_sessions]).sort("session")
    seg = _segments(samples, sessions)
    acc = acc_calibrations(samples, sessions, segments=seg)
    gyr = gyr_calibrations(seg, sessions, acc) if gyro else None
    thermal, _ = thermal_of(acc, sessions, gyr)
    polys = {s: nominal_truth_polynomials(truth, sensor=s) for s in ("acc", "gyr")}
    out = []
    for r in thermal.filter(pl.col("direction") == "all").iter_rows(named=True):
        poly = polys[r["sensor"]][r["parameter"]]
        k_true = true_order(poly)
        z = [
            (float(c) - float(poly[k] if k < len(poly) else 0.0)) / float(s)
            for k, (c, s) in enumerate(zip(r["coef"], r["coef_se"], strict=True))
        ]
        out.append(
            {
                "seed": seed,
                "sensor": r["sensor"],
                "parameter": r["parameter"],
                "true_order": k_true,
                "order": int(r["order"]),
                "z": z,
            }
        )
    return out


def thermal_summary(rows: Sequence[Mapping[str, Any]], names: Sequence[str]) -> dict[str, Any]:
    """Order-correct fraction and 95 % coverage, overall and per parameter."""
    per_param: dict[str, dict[str, float]] = {}
    hits = cov_n = cov_in = 0
    for name in names:
        sel = [r for r in rows if r["parameter"] == name]
        ok = sum(r["order"] == r["true_order"] for r in sel)
        zs = [abs(z) for r in sel if r["order"] >= r["true_order"] for z in r["z"]]
        per_param[name] = {
            "fits": len(sel),
            "order_correct": ok / max(len(sel), 1),
            "coverage_95": sum(z <= 1.96 for z in zs) / max(len(zs), 1),
        }
        hits += ok
        cov_n += len(zs)
        cov_in += sum(z <= 1.96 for z in zs)
    n = len(rows)
    return {
        "fits": n,
        "order_correct": hits / max(n, 1),
        "order_correct_ci95": wilson(hits, n),
        "coefficients": cov_n,
        "coverage_95": cov_in / max(cov_n, 1),
        "coverage_95_ci95": wilson(cov_in, cov_n),
        "per_parameter": per_param,
    }


def rate_ci(k: int, n: int) -> dict[str, Any]:
    """``k`` of ``n`` as a rate with its 95 % Wilson interval."""
    return {"k": k, "n": n, "rate": k / n if n else float("nan"), "ci95": wilson(k, n)}


def jumped_fleet(
    truths: Mapping[str, UnitTruth],
    coef: Mapping[str, pl.DataFrame],
    sigma: pl.DataFrame,
    moved: Sequence[str],
    size: float,
    *,
    last: tuple[str, float],
    seed: int,
    date: str,
) -> dict[str, pl.DataFrame]:
    """Every unit's coefficients with its last session simulated again (same noise) after a jump
    of ``size`` times ``sigma`` (rows ``unit, parameter, sigma``) on the biases ``moved``."""
    sid, temp = last
    jumped = dict(coef)
    for u, truth in truths.items():
        s_u = sigma.filter(pl.col("unit") == u)
        sig_u = dict(zip(s_u["parameter"].to_list(), s_u["sigma"].to_list(), strict=True))
        base = nominal_params(truth, temp)
        p = np.array(truth.acc_params)
        for name in moved:
            i = ACC_PARAMS.index(name)
            bumped = p.copy()
            bumped[i] += 1.0
            gain = (
                nominal_params(dataclasses.replace(truth, acc_params=tuple(bumped)), temp)[i]
                - base[i]
            )
            p[i] += size * float(sig_u[name]) / gain
        t_jump = dataclasses.replace(truth, acc_params=tuple(float(v) for v in p))
        samples, last_sess = simulate_unit(t_jump, sessions=[(sid, temp)], seed=seed, dates=[date])
        new_last = acc_calibrations(samples, last_sess)
        jumped[u] = pl.concat([coef[u].filter(pl.col("session") != sid), new_last]).sort("session")
    return jumped


def fleet_audit(
    coefs: Mapping[str, pl.DataFrame], sessions: Mapping[str, pl.DataFrame], units: Sequence[str]
) -> pl.DataFrame:
    """``fleet.registry`` then ``fleet.audit`` (default params) of the units' accelerometer fits."""
    ctx = StageContext(
        unit=None,
        inputs={
            "sessions": pl.concat(list(sessions.values())),
            "acc_coefficients": pl.concat(list(coefs.values())),
        },
        units=tuple(units),
    )
    reg = run_stage("fleet.registry", ctx)["registry"]
    ctx = StageContext(unit=None, inputs={"registry": reg}, units=tuple(units))
    return run_stage("fleet.audit", ctx)["audit"]


def drift_fleet(
    *,
    n_units: int,
    seed: int,
    n_sessions: int = 4,
    jumps: Sequence[tuple[float, Sequence[str]]] = JUMPS,
) -> dict[str, Any]:
    """No-drift fleet (false alarms) and the same fleet with a bias jump in the last session."""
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
        return fleet_audit(coefs, sess, units)

    quiet = audit(coef)
    hist = quiet.filter(pl.col("check") == "history")
    n_fam = hist.select("unit", "n_families").unique()["n_families"]
    result: dict[str, Any] = {
        "units": n_units,
        "history_checks": hist.height,
        "families_per_unit": sorted({int(v) for v in n_fam.to_list()}),
        "false_alarms": int(hist["flagged"].sum()),
        "false_alarm_per_unit": rate_ci(len(flagged_units(quiet)), n_units),
        "flagged_rows_per_check": rate_ci(int(hist["flagged"].sum()), hist.height),
        "z_beyond_2576_per_check": rate_ci(int((hist["z"].abs() > 2.576).sum()), hist.height),
        "quiet_audit": quiet,
        "jumps": {},
    }
    # sigma of each bias: the audit's own standard deviation of (latest - history mean)
    sig = hist.filter(pl.col("parameter").is_in(list(BIASES))).with_columns(
        ((pl.col("value") - pl.col("reference")) / pl.col("z")).alias("sigma")
    )
    for js, moved in jumps:
        jumped = jumped_fleet(
            truths, coef, sig, moved, js, last=(sids[-1], 25.0), seed=seed, date=dates[-1]
        )
        res = audit(jumped)
        rows = res.filter((pl.col("check") == "history") & pl.col("parameter").is_in(list(moved)))
        shift = rows.join(
            hist.select("unit", "parameter", pl.col("z").alias("z0")), on=["unit", "parameter"]
        ).with_columns((pl.col("z") - pl.col("z0")).alias("dz"))
        result["jumps"][jump_key(js, moved)] = {
            "sigma": js,
            "parameters": list(moved),
            "detection_per_unit": rate_ci(len(flagged_units(res)), n_units),
            "bias_family_rejected_per_unit": rate_ci(
                int(rows.filter(pl.col("family_p_holm") <= pl.col("alpha"))["unit"].n_unique()),
                n_units,
            ),
            "moved_rows_flagged_per_check": rate_ci(int(rows["flagged"].sum()), rows.height),
            "z_shift_median": float(np.median(shift["dz"].to_numpy())),
            "z_shift": shift,
            "audit": res,
        }
    return result


#: Sessions of the temperature variant of the drift fleet: 5, 25 and 45 C twice, then 25 C.
THERMAL_FLEET_TEMPS = (5.0, 25.0, 45.0, 5.0, 25.0, 45.0, 25.0)


def units_with(audit: pl.DataFrame, check: str) -> int:
    """Units with a rejected family of ``check`` (Holm-adjusted p <= alpha)."""
    rej = audit.filter(
        (pl.col("check") == check)
        & pl.col("family").is_not_null()
        & (pl.col("family_p_holm") <= pl.col("alpha"))
    )
    return int(rej["unit"].n_unique())


def drift_fleet_thermal(
    *,
    n_units: int,
    seed: int,
    temps: Sequence[float] = THERMAL_FLEET_TEMPS,
    jumps: Sequence[tuple[float, Sequence[str]]] = ((3.0, BIASES), (5.0, BIASES)),
) -> dict[str, Any]:
    """Drift fleet whose units were calibrated at several temperatures before the latest session.

    Each unit (``paper`` preset, the preset's own temperature coefficients) is calibrated at
    ``temps`` in date order; the latest session is the last entry. The audit's thermal check
    compares it with the temperature model of the earlier sessions; at 25 C the history check
    also compares it with the earlier 25 C sessions. Sigma is the thermal check's own standard
    deviation ``sqrt(se_latest^2 + se_pred^2)``, read back per unit and bias from the quiet audit.
    Reported: per-unit false alarms and detections of the combined decision (``unit_drift``), of
    the thermal check (a rejected thermal family) and of the history check, and the quiet
    thermal z (which should be standard normal).
    """
    units = [f"dt-{seed:04d}-{u:03d}" for u in range(n_units)]
    sids = [f"eighteen_position-s{i + 1}" for i in range(len(temps))]
    dates = [f"2026-{i + 1:02d}-15" for i in range(len(temps))]
    truths = {u: draw_unit(get_preset("paper"), unit=u, seed=seed) for u in units}
    coef: dict[str, pl.DataFrame] = {}
    sess: dict[str, pl.DataFrame] = {}
    for u in units:
        samples, sessions = simulate_unit(
            truths[u], sessions=list(zip(sids, temps, strict=True)), seed=seed, dates=dates
        )
        coef[u], sess[u] = acc_calibrations(samples, sessions), sessions
    quiet = fleet_audit(coef, sess, units)
    therm = quiet.filter(pl.col("check") == "thermal")
    tested = therm.filter(pl.col("family").is_not_null())
    z = tested["z"].to_numpy()
    verdict_fam = quiet.select("unit", "n_families").unique()["n_families"]
    result: dict[str, Any] = {
        "units": n_units,
        "temperatures_c": list(temps),
        "thermal_checks": therm.height,
        "thermal_tested": tested.height,
        "families_per_unit": sorted({int(v) for v in verdict_fam.to_list()}),
        "false_alarm_per_unit": rate_ci(
            int(quiet.group_by("unit").agg(pl.col("unit_drift").first())["unit_drift"].sum()),
            n_units,
        ),
        "false_alarm_per_unit_thermal": rate_ci(units_with(quiet, "thermal"), n_units),
        "false_alarm_per_unit_history": rate_ci(units_with(quiet, "history"), n_units),
        "thermal_z": {
            "n": int(z.size),
            "mean": float(np.mean(z)) if z.size else float("nan"),
            "sd": float(np.std(z)) if z.size else float("nan"),
            "median_abs": float(np.median(np.abs(z))) if z.size else float("nan"),
            "beyond_2576": rate_ci(int(np.sum(np.abs(z) > 2.576)), int(z.size)),
        },
        "quiet_audit": quiet,
        "jumps": {},
    }
    sig = therm.filter(pl.col("parameter").is_in(list(BIASES)) & pl.col("z").is_not_null())
    sig = sig.with_columns(
        ((pl.col("value") - pl.col("reference")) / pl.col("z")).alias("sigma")
    ).select("unit", "parameter", "sigma")
    hist_sig = quiet.filter(
        (pl.col("check") == "history") & pl.col("parameter").is_in(list(BIASES))
    ).select(
        "unit", "parameter", ((pl.col("value") - pl.col("reference")) / pl.col("z")).alias("h")
    )
    ratio = sig.join(hist_sig, on=["unit", "parameter"]).select(pl.col("sigma") / pl.col("h"))
    result["sigma_thermal_over_history_median"] = (
        float(ratio.to_series().median()) if ratio.height else None  # type: ignore[arg-type]
    )
    for js, moved in jumps:
        jumped = jumped_fleet(
            truths, coef, sig, moved, js, last=(sids[-1], temps[-1]), seed=seed, date=dates[-1]
        )
        res = fleet_audit(jumped, sess, units)
        rows = res.filter((pl.col("check") == "thermal") & pl.col("parameter").is_in(list(moved)))
        shift = rows.join(
            therm.select("unit", "parameter", pl.col("z").alias("z0")), on=["unit", "parameter"]
        ).with_columns((pl.col("z") - pl.col("z0")).alias("dz"))
        drifted = res.group_by("unit").agg(pl.col("unit_drift").first())["unit_drift"].sum()
        result["jumps"][jump_key(js, moved)] = {
            "sigma": js,
            "parameters": list(moved),
            "detection_per_unit": rate_ci(int(drifted), n_units),
            "detection_per_unit_thermal": rate_ci(units_with(res, "thermal"), n_units),
            "detection_per_unit_history": rate_ci(units_with(res, "history"), n_units),
            "z_shift_median": float(np.median(shift["dz"].to_numpy())) if shift.height else None,
            "z_shift": shift,
            "audit": res,
        }
    return result


def _fmt_rate(r: Mapping[str, Any], digits: int = 1) -> str:
    lo, hi = r["ci95"]
    return f"{r['k']}/{r['n']} = {r['rate']:.{digits}%} (95 % CI {lo:.{digits}%}..{hi:.{digits}%})"


def main() -> None:
    """Run the trials, print a table, write ``benchmarks/results/thermal_sim.json``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="few trials (smoke run)")
    ap.add_argument("--trials", type=int, default=None, help="accelerometer-only thermal trials")
    ap.add_argument(
        "--gyro-trials", type=int, default=None, help="thermal trials with the gyro rate table"
    )
    ap.add_argument(
        "--units", type=int, default=None, help="units of the 25 C drift fleet (0: skip)"
    )
    ap.add_argument(
        "--thermal-units",
        type=int,
        default=None,
        help="units of the drift fleet calibrated at 5, 25 and 45 C (0: skip)",
    )
    args = ap.parse_args()
    trials = args.trials if args.trials is not None else (3 if args.quick else 45)
    g_trials = args.gyro_trials if args.gyro_trials is not None else (3 if args.quick else 45)
    n_units = args.units if args.units is not None else (20 if args.quick else 300)
    n_t_units = (
        args.thermal_units if args.thermal_units is not None else (20 if args.quick else 300)
    )
    t0 = time.perf_counter()
    acc_rows: list[dict[str, Any]] = []
    gyr_rows: list[dict[str, Any]] = []
    for i in range(trials):
        acc_rows += thermal_trial(seed=1000 + i, order=i % 3)
    t_acc = time.perf_counter() - t0
    for i in range(g_trials):
        rows = thermal_trial(seed=2000 + i, order=i % 3, gyro=True)
        acc_rows += [r for r in rows if r["sensor"] == "acc"]
        gyr_rows += [r for r in rows if r["sensor"] == "gyr"]
    t_gyr = time.perf_counter() - t0 - t_acc
    summary = {
        "acc": thermal_summary(acc_rows, ACC_PARAMS),
        "gyr": thermal_summary(gyr_rows, GYR_PARAMS),
    }
    t1 = time.perf_counter()
    drift = drift_fleet(n_units=n_units, seed=5) if n_units else None
    t_drift = time.perf_counter() - t1
    drift_t = drift_fleet_thermal(n_units=n_t_units, seed=7) if n_t_units else None
    t_drift_t = time.perf_counter() - t1 - t_drift
    print(
        f"thermal: {trials} accelerometer-only + {g_trials} accelerometer-and-gyro simulated "
        f"units at {len(TEMPS)} temperatures ({t_acc:.0f} s + {t_gyr:.0f} s)"
    )
    for sensor, names in (("acc", ACC_PARAMS), ("gyr", GYR_PARAMS)):
        v = summary[sensor]
        if not v["fits"]:
            continue
        print(f"{sensor + ' param':12} {'fits':>5} {'order ok':>9} {'cover95':>8}")
        for name in names:
            q = v["per_parameter"][name]
            print(f"{name:12} {q['fits']:5d} {q['order_correct']:9.1%} {q['coverage_95']:8.1%}")
        lo, hi = v["order_correct_ci95"]
        clo, chi = v["coverage_95_ci95"]
        print(
            f"{sensor + ' all':12} {v['fits']:5d} {v['order_correct']:9.1%} "
            f"{v['coverage_95']:8.1%}   (order CI {lo:.1%}..{hi:.1%}; coverage over "
            f"{v['coefficients']} coefficients, CI {clo:.1%}..{chi:.1%})"
        )
    if drift is not None:
        print(
            f"drift audit: {n_units} units x 4 sessions, accelerometer triad_lm, "
            f"{drift['families_per_unit']} families per unit, alpha 0.01 per unit ({t_drift:.0f} s)"
        )
        print(f"  no drift: units flagged {_fmt_rate(drift['false_alarm_per_unit'])}")
        print(
            f"            history rows flagged {_fmt_rate(drift['flagged_rows_per_check'], 2)}; "
            f"|z| > 2.576 {_fmt_rate(drift['z_beyond_2576_per_check'], 2)}"
        )
        for v in drift["jumps"].values():
            what = ", ".join(v["parameters"])
            print(
                f"  {v['sigma']:g} sigma on {what}: units flagged "
                f"{_fmt_rate(v['detection_per_unit'])}; moved rows flagged {v['moved_rows_flagged_per_check']['rate']:.1%}; "
                f"median z shift {v['z_shift_median']:.2f}"
            )
    if drift_t is not None:
        v = drift_t
        temps = ", ".join(f"{t:g}" for t in v["temperatures_c"])
        zq = v["thermal_z"]
        print(
            f"drift audit, thermal variant: {n_t_units} units, sessions at {temps} C (latest "
            f"last), {v['families_per_unit']} families per unit, alpha 0.01 ({t_drift_t:.0f} s)"
        )
        print(f"  no drift: units flagged {_fmt_rate(v['false_alarm_per_unit'])}")
        print(
            f"            by the thermal check {_fmt_rate(v['false_alarm_per_unit_thermal'])}; "
            f"by the history check {_fmt_rate(v['false_alarm_per_unit_history'])}"
        )
        print(
            f"            thermal z ({zq['n']} tested of {v['thermal_checks']}): mean "
            f"{zq['mean']:+.3f}, sd {zq['sd']:.3f}, median |z| {zq['median_abs']:.3f}, "
            f"|z| > 2.576 {_fmt_rate(zq['beyond_2576'], 2)}"
        )
        for j in v["jumps"].values():
            what = ", ".join(j["parameters"])
            print(
                f"  {j['sigma']:g} sigma (thermal) on {what}: units flagged "
                f"{_fmt_rate(j['detection_per_unit'])}; by the thermal check "
                f"{_fmt_rate(j['detection_per_unit_thermal'])}; by the history check "
                f"{_fmt_rate(j['detection_per_unit_history'])}; median z shift "
                f"{j['z_shift_median']:.2f}"
            )
    load = Path("/proc/loadavg").read_text().split()[:3]
    print(f"load average: {' '.join(load)}")

    def plain(d: Mapping[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in d.items() if not isinstance(v, pl.DataFrame)}

    out = {
        "trials": trials,
        "gyro_trials": g_trials,
        "temperatures_c": list(TEMPS),
        "sample_rate_hz": RATE_HZ,
        "thermal": summary,
        "drift": None
        if drift is None
        else {
            **plain(drift),
            "sigma": "sqrt(se_latest^2 + s_hist^2/m), the audit's own sd of latest - history",
            "alpha": 0.01,
            "jumps": {k: plain(v) for k, v in drift["jumps"].items()},
        },
        "drift_thermal": None
        if drift_t is None
        else {
            **plain(drift_t),
            "sigma": "sqrt(se_latest^2 + se_pred^2), the thermal check's own sd",
            "alpha": 0.01,
            "jumps": {k: plain(v) for k, v in drift_t["jumps"].items()},
        },
        "seconds": {
            "thermal_acc": t_acc,
            "thermal_gyro": t_gyr,
            "drift": t_drift,
            "drift_thermal": t_drift_t,
        },
        "loadavg": load,
    }
    path = Path(__file__).resolve().parent / "results" / "thermal_sim.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
