"""Synthetic, contract-conforming report inputs (for examples, tests and the benchmark).

:func:`demo_unit_inputs` builds every input of the certificate for one unit of the reference
paper's kind (ADXL202 duty cycle + ADXRS150 volts): tilt and 18-position accelerometer sessions,
rate-table gyro sessions, segments with some rejected, per-axis fit points, triad coefficients of
several methods with the truth beside them, residuals before/after, and raw samples. The values
are plausible, not fitted: they exercise the report, not the fits.

Example
-------
>>> inputs = demo_unit_inputs(unit="imu-001", seed=1, n_sessions=2, n_segments=40,
...                           n_samples=20_000)
>>> sorted(inputs)[:3]
['acc_coefficients', 'acc_residuals', 'axis_coefficients']
>>> inputs["samples"].height
20000
"""

from __future__ import annotations

import numpy as np
import polars as pl

from strapcal.models import ACC_PARAMS, ACC_UOM, GYR_PARAMS, GYR_UOM
from strapcal.report._common import POINTS, RESIDUALS
from strapcal.schemas import COEFFICIENTS, SAMPLES, SEGMENTS, SESSIONS

__all__ = ["demo_fleet_coefficients", "demo_unit_inputs"]

_XYZ = ("x", "y", "z")
_GYR_UNOBSERVABLE = ("phi_xy", "phi_yx", "phi_zx")


def _coef_rows(
    unit: str,
    session: str,
    sensor: str,
    method: str,
    values: dict[str, float | None],
    se: dict[str, float],
    uom: dict[str, str],
    temp_c: float | None = 25.0,
) -> list[dict[str, object]]:
    return [
        {
            "unit": unit,
            "session": session,
            "sensor": sensor,
            "method": method,
            "parameter": p,
            "value": v,
            "se": None if v is None else se.get(p),
            "uom": uom.get(p, "1"),
            "observable": v is not None,
            "temp_c": temp_c,
        }
        for p, v in values.items()
    ]


def _truths(rng: np.random.Generator) -> tuple[dict[str, float], dict[str, float]]:
    acc = {
        "theta_yz": rng.normal(0, 0.01),
        "theta_xy": rng.normal(0, 0.01),
        "theta_zx": rng.normal(0, 0.01),
        **{f"b_{a}": rng.normal(0, 0.2) for a in _XYZ},
        **{f"dS_{a}": rng.normal(0, 0.01) for a in _XYZ},
        **{f"S_nl_{a}": rng.normal(0, 2e-4) for a in _XYZ},
    }
    gyr = {
        **{p: rng.normal(0, 0.01) for p in GYR_PARAMS[:6]},
        **{f"b_{a}": rng.normal(0, 1.0) for a in _XYZ},
        **{f"dS_{a}": rng.normal(0, 0.01) for a in _XYZ},
    }
    return acc, gyr


def demo_unit_inputs(
    *,
    unit: str = "imu-001",
    seed: int = 0,
    n_sessions: int = 4,
    n_segments: int = 200,
    n_samples: int = 100_000,
    rate_hz: float = 100.0,
    operator: str = "A. Tester",
    notes: str = "bench session",
) -> dict[str, pl.DataFrame]:
    """Every certificate input for one synthetic unit (see the module docstring).

    Sessions alternate accelerometer (static poses) and gyro (rate table) protocols; the first
    session opens with a 60 s static segment (for the Allan deviation).
    """
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 7])))
    sessions = [f"s{k + 1}" for k in range(n_sessions)]
    acc_true, gyr_true = _truths(rng)
    per_seg = max(2, n_segments // n_sessions)
    per_smp = max(400, n_samples // n_sessions)
    rows_sess, rows_seg, smp_parts = [], [], []
    for k, s in enumerate(sessions):
        acc_session = k % 2 == 0
        rows_sess.append(
            {
                "unit": unit,
                "session": s,
                "date": f"2026-03-{k + 1:02d}",
                "sensor_model": "adxl202_adxrs150",
                "acc_raw_unit": "duty_cycle",
                "gyr_raw_unit": "V",
                "sample_rate_hz": rate_hz,
                "protocol": "paper_18pos" if acc_session else "paper_rate_table",
                "protocol_yaml": "steps: []\n",
                "temperature_setpoint_c": 25.0,
                "operator": operator,
                "notes": notes,
                "source_hash": f"{(seed * 1000003 + k) % (2**61):016x}".rjust(64, "0"),
            }
        )
        t = np.arange(per_smp) / rate_hz
        acc = np.empty((per_smp, 3))
        gyr = np.empty((per_smp, 3))
        # segment boundaries: a long first static segment, then equal segments with gaps
        first = min(int(60 * rate_hz), per_smp // 3) if k == 0 else 0
        bounds = np.linspace(first, per_smp, per_seg + (0 if first else 1)).astype(np.int64)
        starts = ([0] if first else []) + list(bounds[:-1])
        ends = ([first] if first else []) + list(bounds[1:])
        for j, (i0, i1) in enumerate(zip(starts, ends, strict=True)):
            g = rng.normal(size=3)
            g /= np.linalg.norm(g)
            w = np.zeros(3)
            kind = "static"
            if not acc_session and j % 2 == 1:
                kind = "rate"
                w[j % 3] = 30.0 * ((j // 2) % 11 - 5)
            gap = max(1, (i1 - i0) // 10)
            a0, a1 = int(i0) + (0 if j == 0 else gap), int(i1) - gap
            acc[i0:i1] = 0.5 + 0.125 * g + rng.normal(0, 2e-3, (i1 - i0, 3))
            gyr[i0:i1] = 2.5 + 0.0125 * w + rng.normal(0, 5e-3, (i1 - i0, 3))
            mean_a, mean_g = acc[a0:a1].mean(axis=0), gyr[a0:a1].mean(axis=0)
            std_a, std_g = acc[a0:a1].std(axis=0), gyr[a0:a1].std(axis=0)
            rejected = None
            if j % 17 == 5:
                rejected = "moving: std above the static threshold"
            elif j % 23 == 11:
                rejected = "too short" if k == 1 else "saturated channel"
            rows_seg.append(
                {
                    "unit": unit,
                    "session": s,
                    "segment_id": j,
                    "kind": kind,
                    "t_start": float(t[a0]),
                    "t_end": float(t[a1 - 1]),
                    "i_start": a0,
                    "i_end": a1,
                    "n": a1 - a0,
                    **{f"mean_acc_{a}": float(mean_a[i]) for i, a in enumerate(_XYZ)},
                    **{f"mean_gyr_{a}": float(mean_g[i]) for i, a in enumerate(_XYZ)},
                    **{f"std_acc_{a}": float(std_a[i]) for i, a in enumerate(_XYZ)},
                    **{f"std_gyr_{a}": float(std_g[i]) for i, a in enumerate(_XYZ)},
                    "n_eff_acc": 0.157 * (a1 - a0),
                    "n_eff_gyr": 0.157 * (a1 - a0),
                    "temp_c": 25.0 + 0.1 * k,
                    "step": j,
                    "cmd_gx": float(g[0]) if kind == "static" else None,
                    "cmd_gy": float(g[1]) if kind == "static" else None,
                    "cmd_gz": float(g[2]) if kind == "static" else None,
                    "cmd_wx": float(w[0]) if kind == "rate" else None,
                    "cmd_wy": float(w[1]) if kind == "rate" else None,
                    "cmd_wz": float(w[2]) if kind == "rate" else None,
                    "cmd_angle_deg": None,
                    "saturated": rejected == "saturated channel",
                    "rejected": rejected,
                }
            )
        temp = 25.0 + 0.1 * k + 0.5 * np.sin(t / 60.0)
        smp_parts.append(
            pl.DataFrame(
                {
                    "unit": unit,
                    "session": s,
                    "t": t,
                    **{f"acc_{a}": acc[:, i] for i, a in enumerate(_XYZ)},
                    **{f"gyr_{a}": gyr[:, i] for i, a in enumerate(_XYZ)},
                    "temp_c": temp,
                    "step": pl.Series([None] * per_smp, dtype=pl.Int32),
                }
            )
        )
    samples = pl.concat(smp_parts).cast(SAMPLES)  # type: ignore[arg-type]
    segments = pl.DataFrame(rows_seg, schema=SEGMENTS)
    acc_s = sessions[0]
    gyr_s = sessions[1] if n_sessions > 1 else sessions[0]
    # per-axis fits
    axis_rows: list[dict[str, object]] = []
    pts: list[dict[str, object]] = []
    for sensor, s, n_pts, sf0, b0 in (
        ("acc", acc_s, 38, 0.125, 0.5),
        ("gyr", gyr_s, 11, 0.0125, 2.5),
    ):
        vals: dict[str, float | None] = {}
        se: dict[str, float] = {}
        for a in _XYZ:
            sf, b = sf0 * (1 + rng.normal(0, 0.02)), b0 + rng.normal(0, 0.01 * b0)
            vals |= {
                f"S_f_{a}": sf,
                f"b_raw_{a}": b,
                f"R2_{a}": 1 - abs(rng.normal(0, 1e-5)),
                f"nonlinearity_pct_fs_{a}": abs(rng.normal(0, 0.1)),
            }
            se |= {f"S_f_{a}": sf * 1e-4, f"b_raw_{a}": b * 1e-4, f"nonlinearity_pct_fs_{a}": 0.01}
            xin = (
                np.sin(np.radians(np.linspace(-90, 90, n_pts)))
                if sensor == "acc"
                else (np.linspace(-150, 150, n_pts))
            )
            fitted = sf * xin + b
            raw = fitted + rng.normal(0, 1e-4 * b0, n_pts)
            pts.extend(
                {
                    "unit": unit,
                    "session": s,
                    "sensor": sensor,
                    "axis": a,
                    "input": float(xi),
                    "raw_mean": float(r),
                    "raw_se": 1e-5 * b0,
                    "fitted": float(f),
                    "residual": float(r - f),
                }
                for xi, r, f in zip(xin, raw, fitted, strict=True)
            )
        raw_unit = "duty_cycle" if sensor == "acc" else "V"
        uom = {p: ("1" if p.startswith(("R2", "nonlin")) else raw_unit) for p in vals}
        uom |= {f"nonlinearity_pct_fs_{a}": "%FS" for a in _XYZ}
        axis_rows += _coef_rows(unit, s, sensor, "axis_linear", vals, se, uom)
    axis = pl.DataFrame(axis_rows, schema=COEFFICIENTS)
    points = pl.DataFrame(pts, schema=POINTS)
    # triad fits: truth, the iterated fit, the paper's one step, a constrained variant
    tri: dict[str, list[dict[str, object]]] = {"acc": [], "gyr": [], "truth": []}
    for sensor, s, true, uom in (
        ("acc", acc_s, acc_true, ACC_UOM),
        ("gyr", gyr_s, gyr_true, GYR_UOM),
    ):
        scale = {
            p: (
                2e-4
                if p.startswith(("theta", "phi", "dS"))
                else 2e-3
                if p.startswith("b")
                else 2e-6
            )
            for p in true
        }
        tri["truth"] += _coef_rows(unit, s, sensor, "truth", dict(true), {}, uom)
        for method, bias in (("triad_lm", 1.0), ("paper_one_step", 20.0), ("box", 1.5)):
            est: dict[str, float | None] = {
                p: v + bias * rng.normal(0, scale[p]) for p, v in true.items()
            }
            if sensor == "gyr":
                for p in _GYR_UNOBSERVABLE:
                    est[p] = None
            tri[sensor] += _coef_rows(unit, s, sensor, method, est, scale, uom)
    acc_co = pl.DataFrame(tri["acc"], schema=COEFFICIENTS)
    gyr_co = pl.DataFrame(tri["gyr"], schema=COEFFICIENTS)
    truth = pl.DataFrame(tri["truth"], schema=COEFFICIENTS)
    res = {}
    for sensor, s, amp in (("acc", acc_s, 0.05), ("gyr", gyr_s, 0.5)):
        ids = segments.filter((pl.col("session") == s) & pl.col("rejected").is_null())["segment_id"]
        rr = []
        for method, shrink in (("triad_lm", 0.05), ("paper_one_step", 0.3)):
            before = rng.normal(0, amp, ids.len())
            rr.append(
                pl.DataFrame(
                    {
                        "unit": unit,
                        "session": s,
                        "sensor": sensor,
                        "method": method,
                        "segment_id": ids.cast(pl.Int64),
                        "before": before,
                        "after": before * shrink + rng.normal(0, amp * 0.02, ids.len()),
                    }
                )
            )
        res[sensor] = pl.concat(rr).cast(RESIDUALS)  # type: ignore[arg-type]
    return {
        "sessions": pl.DataFrame(rows_sess, schema=SESSIONS),
        "segments": segments,
        "samples": samples,
        "axis_coefficients": axis,
        "axis_points": points,
        "acc_coefficients": acc_co,
        "gyr_coefficients": gyr_co,
        "truth": truth,
        "acc_residuals": res["acc"],
        "gyr_residuals": res["gyr"],
    }


def demo_fleet_coefficients(*, n_units: int, seed: int = 0) -> dict[str, pl.DataFrame]:
    """Sessions and coefficients of ``n_units`` synthetic units (fleet report inputs)."""
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 11])))
    units = [f"imu-{i:04d}" for i in range(n_units)]
    sess, rows = [], []
    for i, u in enumerate(units):
        sess.append(
            {
                "unit": u,
                "session": "s1",
                "date": f"2026-04-{1 + i % 28:02d}",
                "sensor_model": "adxl202_adxrs150",
                "acc_raw_unit": "duty_cycle",
                "gyr_raw_unit": "V",
                "sample_rate_hz": 100.0,
                "protocol": "paper_18pos",
                "protocol_yaml": "",
                "temperature_setpoint_c": 25.0,
                "operator": None,
                "notes": None,
                "source_hash": f"{i:064x}",
            }
        )
    n = n_units
    blocks = []
    for sensor, names, uom, spread in (
        ("acc", ACC_PARAMS, ACC_UOM, {"theta": 0.01, "b": 0.2, "dS": 0.01, "S_nl": 2e-4}),
        ("gyr", GYR_PARAMS, GYR_UOM, {"phi": 0.01, "b": 1.0, "dS": 0.01}),
    ):
        for p in names:
            key = p.split("_")[0] if not p.startswith("S_nl") else "S_nl"
            v = rng.normal(0, spread[key], n)
            obs = np.ones(n, dtype=bool)
            if sensor == "gyr" and p in _GYR_UNOBSERVABLE:
                obs[:] = False
            blocks.append(
                pl.DataFrame(
                    {
                        "unit": units,
                        "session": "s1",
                        "sensor": sensor,
                        "method": "triad_lm",
                        "parameter": p,
                        "value": np.where(obs, v, np.nan),
                        "se": spread[key] * 0.01,
                        "uom": uom[p],
                        "observable": obs,
                        "temp_c": 25.0,
                    }
                ).with_columns(pl.col("value").fill_nan(None), pl.col("se").cast(pl.Float64))
            )
        for a in _XYZ:
            sf0 = 0.125 if sensor == "acc" else 0.0125
            for p, v, u in (
                (f"S_f_{a}", sf0 * (1 + rng.normal(0, 0.02, n)), "raw"),
                (f"b_raw_{a}", (0.5 if sensor == "acc" else 2.5) + rng.normal(0, 0.005, n), "raw"),
            ):
                blocks.append(
                    pl.DataFrame(
                        {
                            "unit": units,
                            "session": "s1",
                            "sensor": sensor,
                            "method": "axis_linear",
                            "parameter": p,
                            "value": v,
                            "se": 1e-5,
                            "uom": u,
                            "observable": True,
                            "temp_c": 25.0,
                        }
                    )
                )
    for b in blocks:
        rows.append(b.cast(COEFFICIENTS))  # type: ignore[arg-type]
    co = pl.concat(rows)
    return {"sessions": pl.DataFrame(sess, schema=SESSIONS), "coefficients": co}
