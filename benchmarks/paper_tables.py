"""The reference paper's procedure on one simulated ``paper``-preset unit: Tables 1-4 against truth.

1. tilt sweep (``paper_tilt_sweep``) -> per-axis accelerometer fit, Table 1 (Eq. 9);
2. rate sweep (``paper_rate_table``) -> per-axis gyro fit, Table 3 (Eq. 16);
3. 18 positions (``eighteen_position``), converted with Table 1 (Eq. 10) -> accelerometer triad,
   Table 2 (Eq. 14), ``triad_lm`` beside ``paper_one_step``;
4. 18 rate directions (``eighteen_rate``), converted with Table 3 (Eq. 17) -> gyro triad, Table 4
   (Eq. 15): the norm residual (target: the gauge-equivalent truth) and the vector residual with
   the rate direction from the calibrated accelerometer (target: the full truth).

Everything goes through the full simulator and segment detection. The truth of Tables 2 and 4 is
the unit's triad expressed in the per-axis conversion actually used (``equivalent_triad``).
``z`` is (estimate - truth) / stated standard error.

Run: ``python benchmarks/paper_tables.py [--seed 7] [--quick]``; writes
``benchmarks/results/paper_tables.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from strapcal import protocols
from strapcal.fit.axis import fit_axes
from strapcal.fit.triad import (
    TriadFit,
    fit_acc_triad,
    fit_gyr_triad,
    gravity_from_acc,
    gyr_gauge_equivalent,
)
from strapcal.models import ACC_PARAMS, G0, GYR_PARAMS
from strapcal.segment import SegmentParams, detect_segments
from strapcal.sensors import get_sensor_model
from strapcal.sim import SimOptions, draw_unit, equivalent_triad, get_preset, simulate_session
from strapcal.stages._common import segment_means, usable_segments

RESULTS = Path(__file__).resolve().parent / "results"
OPTIONS = SimOptions(thermal=False)
#: 1 s poses need a shorter detection window and margins than the defaults
SHORT = SegmentParams(window_s=0.2, margin_s=0.1, min_static_s=0.3)


def _segments(unit: Any, name: str, seed: int, params: SegmentParams) -> pl.DataFrame:
    proto = protocols.get(name)
    sess = simulate_session(unit, proto, session=name.replace("_", "-"), seed=seed, options=OPTIONS)
    res = detect_segments(
        sess.samples.with_columns(unit=pl.lit(unit.unit), session=pl.lit(name)),
        protocol=proto,
        sample_rate_hz=unit.sample_rate_hz,
        sensor_model=get_sensor_model(unit.sensor_model),
        acc_raw_unit=unit.acc_raw_unit,
        gyr_raw_unit=unit.gyr_raw_unit,
        params=params,
    )
    return res.segments


def _axis_table(axes: Any, truth_sf: Any, truth_b: Any) -> list[dict[str, Any]]:
    return [
        {
            "axis": a.axis,
            "S_f": a.S_f,
            "se_S_f": a.se_S_f,
            "truth_S_f": truth_sf[k],
            "b": a.b,
            "se_b": a.se_b,
            "truth_b": truth_b[k],
        }
        for k, a in enumerate(axes)
    ]


def _row(name: str, truth: float, fit: TriadFit, other: TriadFit) -> dict[str, Any]:
    v, se, o = fit.params[name], fit.se[name], other.params[name]
    return {
        "parameter": name,
        "truth": truth,
        "triad_lm": v,
        "se": se,
        "z": None if v is None or not se else (v - truth) / se,
        "paper_one_step": o,
        "z_one_step": None if o is None or not se else (o - truth) / se,
    }


def run(seed: int) -> dict[str, Any]:
    unit = draw_unit(get_preset("paper"), unit="paper-unit", seed=seed)
    out: dict[str, Any] = {"seed": seed, "unit": unit.unit}
    # Table 1: tilt sweep, per-axis accelerometer
    tilt = usable_segments(_segments(unit, "paper_tilt_sweep", seed, SHORT), "static")
    t1 = fit_axes(tilt, sensor="acc", g_local=G0, raw_unit=unit.acc_raw_unit, full_scale=2.0)
    out["table1"] = _axis_table(t1.axes, unit.acc_sf, unit.acc_braw)
    # Table 3: rate sweep, per-axis gyro
    rate = _segments(unit, "paper_rate_table", seed, SegmentParams())
    rate = rate.filter(pl.col("rejected").is_null() & pl.col("cmd_wx").is_not_null())
    t3 = fit_axes(rate, sensor="gyr", g_local=G0, raw_unit=unit.gyr_raw_unit, full_scale=150.0)
    out["table3"] = _axis_table(t3.axes, unit.gyr_sf, unit.gyr_braw)
    a_sf = np.array([a.S_f for a in t1.axes])
    a_b = np.array([a.b for a in t1.axes])
    g_sf = np.array([a.S_f for a in t3.axes])
    g_b = np.array([a.b for a in t3.axes])
    p_true, q_true = equivalent_triad(
        unit, acc_sf=tuple(a_sf), acc_braw=tuple(a_b), gyr_sf=tuple(g_sf), gyr_braw=tuple(g_b)
    )
    # Table 2: 18 positions with the Table 1 conversion (Eq. 10)
    st = usable_segments(
        _segments(unit, "eighteen_position", seed, SHORT),
        "static",
    )
    raw, raw_se = segment_means(st, "acc")
    f_o = G0 * (raw - a_b) / a_sf
    sig = G0 * raw_se / np.abs(a_sf)
    lm = fit_acc_triad(f_o, sigma=sig, g_local=G0)
    one = fit_acc_triad(f_o, sigma=sig, g_local=G0, method="paper_one_step")
    out["table2"] = [_row(p, float(p_true[i]), lm, one) for i, p in enumerate(ACC_PARAMS)]
    out["table2_info"] = {
        "n_segments": st.height,
        "chi2_reduced": lm.chi2_reduced,
        "n_iter": lm.n_iter,
    }
    # Table 4: 18 rate directions with the Table 3 conversion (Eq. 17)
    rt = usable_segments(_segments(unit, "eighteen_rate", seed, SegmentParams()), "rate")
    graw, graw_se = segment_means(rt, "gyr")
    w_o = (graw - g_b) / g_sf
    wsig = graw_se / np.abs(g_sf)
    w_ref = rt.select(["cmd_wx", "cmd_wy", "cmd_wz"]).to_numpy().astype(np.float64)
    a_raw, a_se = segment_means(rt, "acc")
    grav, grav_se, grav_jac, grav_cov = gravity_from_acc(
        lm, G0 * (a_raw - a_b) / a_sf, G0 * a_se / np.abs(a_sf)
    )
    gkw: dict[str, Any] = {
        "gravity": grav,
        "gravity_sigma": grav_se,
        "gravity_jac": grav_jac,
        "gravity_param_cov": grav_cov,
    }
    q_gauge = gyr_gauge_equivalent(q_true)
    n_lm = fit_gyr_triad(w_o, sigma=wsig, w_ref=w_ref, residual="norm")
    n_one = fit_gyr_triad(w_o, sigma=wsig, w_ref=w_ref, residual="norm", method="paper_one_step")
    v_lm = fit_gyr_triad(w_o, sigma=wsig, w_ref=w_ref, residual="vector", **gkw)
    v_one = fit_gyr_triad(
        w_o,
        sigma=wsig,
        w_ref=w_ref,
        residual="vector",
        method="paper_one_step",
        **gkw,
    )
    out["table4_norm"] = [_row(p, float(q_gauge[i]), n_lm, n_one) for i, p in enumerate(GYR_PARAMS)]
    out["table4_vector"] = [
        _row(p, float(q_true[i]), v_lm, v_one) for i, p in enumerate(GYR_PARAMS)
    ]
    out["notes"] = {"table4_norm": list(n_lm.notes), "table4_vector": list(v_lm.notes)}
    return out


def _f(v: float | None, fmt: str = "+.5f") -> str:
    return "  unobs." if v is None else format(v, fmt)


def _print(out: dict[str, Any]) -> None:
    print(f"paper procedure on unit {out['unit']} (seed {out['seed']})")
    for key, title in (
        ("table1", "Table 1 (acc per axis, duty cycle)"),
        ("table3", "Table 3 (gyro per axis, V)"),
    ):
        print(f"\n{title}\n  axis  S_f        se        truth      b          se        truth")
        for r in out[key]:
            print(
                f"  {r['axis']}     {r['S_f']:.6f}  {r['se_S_f']:.1e}  {r['truth_S_f']:.6f}   "
                f"{r['b']:.6f}  {r['se_b']:.1e}  {r['truth_b']:.6f}"
            )
    for key, title in (
        ("table2", "Table 2 (acc triad, 18 positions)"),
        ("table4_norm", "Table 4 (gyro triad, norm residual; truth = gauge equivalent)"),
        ("table4_vector", "Table 4 (gyro triad, vector residual with accelerometer gravity)"),
    ):
        print(
            f"\n{title}\n  parameter   truth       triad_lm    se         z       paper_one_step  z_one_step"
        )
        for r in out[key]:
            z = "    -" if r["z"] is None else f"{r['z']:+6.2f}"
            z1 = "    -" if r["z_one_step"] is None else f"{r['z_one_step']:+8.1f}"
            se = "    -    " if r["se"] is None else f"{r['se']:.2e}"
            print(
                f"  {r['parameter']:10s} {r['truth']:+.5f}   {_f(r['triad_lm'])}   {se}  {z}   "
                f"{_f(r['paper_one_step'])}       {z1}"
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="same run (it is already fast)")
    args = ap.parse_args()
    out = run(args.seed)
    _print(out)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "paper_tables.json").write_text(json.dumps(out, indent=2, default=float))


if __name__ == "__main__":
    main()
