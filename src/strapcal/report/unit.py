"""The per-unit calibration certificate: one self-contained, byte-reproducible HTML file.

Sections (in the reference paper's layout where it has one): provenance; pass/fail against the
limits with each failure's reason; Tables 1-4 with standard errors and every other method (and
the simulator's truth) beside them; Figs. 6-11 (per-axis output against input with the fitted
line, and the residuals); triad residuals before and after calibration; observability notes; the
temperature model; noise (Allan deviation); the recording timeline with its segments.

A section whose data is missing says so and why (from the ``failures`` input, or because the
input is absent, empty or invalid); the unit is then marked FAIL when the missing input is
required, and the rest is rendered.

Determinism: every table is sorted before it is read, numbers are formatted with fixed rules,
figures come from :mod:`strapcal.report.svg`, nothing reads the clock (the date is the session's),
and every user string is escaped by the template engine (autoescape) or by the figure code.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import polars as pl
from markupsafe import Markup

from strapcal.models import ACC_PARAMS, ACC_UOM, GYR_PARAMS, GYR_UOM
from strapcal.report._common import (
    COEFFICIENT_ROLES,
    InputState,
    cell,
    fit_of_protocol,
    fmt,
    fmt_se,
    prepare_inputs,
    present,
    render_template,
    versions,
)
from strapcal.report.checks import CHECKS, check_coefficients, check_residuals, residual_rms
from strapcal.report.noise import allan_deviation
from strapcal.report.params import ReportParams
from strapcal.report.svg import PALETTE, Series, Span, xy_plot
from strapcal.schemas import COEFFICIENTS

__all__ = ["UNIT_INPUTS", "certified_gaps", "read_verdict", "render_unit_report"]

#: Every input role the certificate reads.
UNIT_INPUTS = (
    "sessions",
    "segments",
    "samples",
    *COEFFICIENT_ROLES,
    "axis_points",
    "acc_residuals",
    "gyr_residuals",
    "thermal",
    "thermal_status",
    "failures",
)

_XYZ = ("x", "y", "z")
_SENSOR_NAME = {"acc": "Accelerometer", "gyr": "Gyro"}
_FIG_NO = {("acc", "x"): 6, ("acc", "y"): 7, ("acc", "z"): 8}
_FIG_NO.update({("gyr", "x"): 9, ("gyr", "y"): 10, ("gyr", "z"): 11})
_SEG_COLORS = {"static": "#56b4e9", "rate": "#009e73", "rotation": "#e69f00"}
_REJECT_COLOR = "#d62728"
_VARIANT_ROLES = frozenset(COEFFICIENT_ROLES) - {
    "axis_coefficients",
    "acc_coefficients",
    "gyr_coefficients",
    "truth",
}
_STATUS_ORDER = {"fail": 0, "not checked": 1, "pass": 2}

Table = dict[str, Any]


def _rows(frame: pl.DataFrame | None) -> list[dict[str, Any]]:
    return [] if frame is None else frame.to_dicts()


def _coefficients(frames: Mapping[str, pl.DataFrame | None]) -> pl.DataFrame:
    parts = present(frames, COEFFICIENT_ROLES)
    if not parts:
        return pl.DataFrame(schema=COEFFICIENTS)
    out = pl.concat([p.select(list(COEFFICIENTS)) for p in parts], how="vertical").sort(
        ["session", "sensor", "method", "parameter", "value", "se"], nulls_last=True
    )
    return out.unique(
        subset=["unit", "session", "sensor", "method", "parameter"],
        keep="first",
        maintain_order=True,
    ).sort(["session", "sensor", "method", "parameter"])


def _method_order(methods: Sequence[str], primary: str) -> list[str]:
    rest = sorted(m for m in set(methods) if m not in (primary, "paper_one_step", "truth"))
    head = [m for m in (primary, "paper_one_step") if m in methods]
    return head + rest + (["truth"] if "truth" in methods else [])


class _Coef:
    """Lookup of coefficient rows by (session, sensor, method, parameter)."""

    def __init__(self, frame: pl.DataFrame) -> None:
        self.rows: dict[tuple[str, str, str, str], dict[str, Any]] = {}
        for r in frame.iter_rows(named=True):
            self.rows[(r["session"], r["sensor"], r["method"], r["parameter"])] = r

    def get(self, session: str, sensor: str, method: str, parameter: str) -> dict[str, Any] | None:
        return self.rows.get((session, sensor, method, parameter))

    def methods(self, session: str, sensor: str) -> list[str]:
        return sorted({k[2] for k in self.rows if k[0] == session and k[1] == sensor})

    def sessions(self, sensor: str, methods: Sequence[str]) -> list[str]:
        return sorted({k[0] for k in self.rows if k[1] == sensor and k[2] in methods})

    def value(self, session: str, sensor: str, method: str, parameter: str) -> float | None:
        r = self.get(session, sensor, method, parameter)
        if r is None or r["value"] is None or r["observable"] is False:
            return None
        return float(r["value"])


# ---------------------------------------------------------------- tables 1-4


def _axis_table(co: _Coef, *, sensor: str, session: str, raw_unit: str) -> Table:
    """Table 1 (acc) / Table 3 (gyr): per-axis S_f and bias, with R^2 and nonlinearity."""
    per = "g" if sensor == "acc" else "deg/s"
    duty = sensor == "acc" and raw_unit == "duty_cycle"
    header = ["Axis", f"Scaling S_f ({raw_unit} per {per})", f"Bias b ({raw_unit})"]
    if duty:
        header.append("Bias (duty cycle %)")
    header += ["R^2", "Nonlinearity (% FS)"]
    has_truth = any(co.get(session, sensor, "truth", f"S_f_{a}") for a in _XYZ)
    if has_truth:
        header += ["truth S_f", "truth b"]
    rows = []
    for a in _XYZ:
        b = co.get(session, sensor, "axis_linear", f"b_raw_{a}")
        row = [
            {"text": a, "cls": "ax", "title": ""},
            cell(co.get(session, sensor, "axis_linear", f"S_f_{a}")),
            cell(b),
        ]
        if duty:
            if b is not None and b["value"] is not None and b["observable"] is not False:
                se = None if b["se"] is None else 100.0 * b["se"]
                row.append(
                    {"text": fmt_se(100.0 * b["value"], se) + " %", "cls": "num", "title": ""}
                )
            else:
                row.append(cell(b))
        r2 = co.get(session, sensor, "axis_linear", f"R2_{a}")
        row.append(
            {
                "text": fmt(r2["value"], 8) if r2 and r2["value"] is not None else "-",
                "cls": "num",
                "title": "",
            }
        )
        row.append(cell(co.get(session, sensor, "axis_linear", f"nonlinearity_pct_fs_{a}")))
        if has_truth:
            row.append(cell(co.get(session, sensor, "truth", f"S_f_{a}")))
            row.append(cell(co.get(session, sensor, "truth", f"b_raw_{a}")))
        rows.append(row)
    if sensor == "acc":
        cap = (
            f"Table 1: Accelerometers estimated scale factor and biases "
            f"(D_out = S_f g sin(theta) + b), session {session}"
        )
    else:
        cap = f"Table 3: Gyros estimated scale factor and biases (V_out = S_f w + b), session {session}"
    return {"caption": cap, "header": header, "rows": rows, "note": ""}


def _triad_table(co: _Coef, *, sensor: str, session: str, method: str) -> Table:
    """Table 2 (acc) / Table 4 (gyr) in the paper's layout, for ``method``."""

    def c(p: str) -> dict[str, str]:
        return cell(co.get(session, sensor, method, p))

    def name(p: str) -> dict[str, str]:
        return {"text": p, "cls": "ax", "title": ""}

    rows = []
    if sensor == "acc":
        header = [
            "Axis",
            "Scaling dS",
            "Bias (m/s^2)",
            "Nonlinearity S_nl (s^2/m)",
            "Angle",
            "Misalignment (rad)",
        ]
        angles = ("theta_zx", "theta_xy", "theta_yz")  # the paper's row order
        for a, ang in zip(_XYZ, angles, strict=True):
            rows.append([name(a), c(f"dS_{a}"), c(f"b_{a}"), c(f"S_nl_{a}"), name(ang), c(ang)])
        cap = f"Table 2: Accelerometer triad coefficients (Eq. 14), {method}, session {session}"
    else:
        header = [
            "Axis",
            "Scaling dS",
            "Bias (deg/s)",
            "Angle",
            "Misalignment (rad)",
            "Angle",
            "Misalignment (rad)",
        ]
        for a, p1, p2 in zip(
            _XYZ, ("phi_xz", "phi_yz", "phi_zy"), ("phi_xy", "phi_yx", "phi_zx"), strict=True
        ):
            rows.append([name(a), c(f"dS_{a}"), c(f"b_{a}"), name(p1), c(p1), name(p2), c(p2)])
        cap = f"Table 4: Gyro triad coefficients (Eq. 15), {method}, session {session}"
    return {"caption": cap, "header": header, "rows": rows, "note": ""}


def _compare_table(co: _Coef, *, sensor: str, session: str, primary: str) -> Table | None:
    """Every triad method (and truth) side by side, with the primary's deviation from truth."""
    names = ACC_PARAMS if sensor == "acc" else GYR_PARAMS
    uom = ACC_UOM if sensor == "acc" else GYR_UOM
    methods = [m for m in _method_order(co.methods(session, sensor), primary) if m != "axis_linear"]
    methods = [m for m in methods if any(co.get(session, sensor, m, p) for p in names)]
    if len(methods) < 2:
        return None
    truth = "truth" in methods
    header = ["Parameter", "Unit", *methods] + ([f"({primary} - truth) / se"] if truth else [])
    rows = []
    for p in names:
        row = [{"text": p, "cls": "ax", "title": ""}, {"text": uom[p], "cls": "", "title": ""}]
        row += [cell(co.get(session, sensor, m, p)) for m in methods]
        if truth:
            r = co.get(session, sensor, primary, p)
            t = co.value(session, sensor, "truth", p)
            v = co.value(session, sensor, primary, p)
            if r is not None and v is not None and t is not None and r["se"]:
                row.append({"text": f"{(v - t) / r['se']:+.2f}", "cls": "num", "title": ""})
            else:
                row.append({"text": "-", "cls": "na", "title": ""})
        rows.append(row)
    kind = "Table 2" if sensor == "acc" else "Table 4"
    return {
        "caption": f"{kind} (all methods): {_SENSOR_NAME[sensor].lower()} triad, session {session}",
        "header": header,
        "rows": rows,
        "note": "value ± standard error; 'unobservable' where the recording cannot determine "
        "the parameter; '-' where the method does not estimate it.",
    }


# ---------------------------------------------------------------- figures


def _axis_figures(
    points: pl.DataFrame | None, *, sensor: str, raw_unit: str
) -> list[dict[str, Any]]:
    if points is None or points.height == 0:
        return []
    figs = []
    pts = points.filter(pl.col("sensor") == sensor).sort(["session", "axis", "input", "raw_mean"])
    xlabel = (
        "normalised specific force along the axis (g)"
        if sensor == "acc"
        else ("commanded rate about the axis (deg/s)")
    )
    for (session, axis), grp in pts.group_by(["session", "axis"], maintain_order=True):
        x = grp["input"].to_numpy()
        fig_no = _FIG_NO.get((sensor, str(axis)), 0)
        main = xy_plot(
            series=[
                Series(
                    x,
                    grp["raw_mean"].to_numpy(),
                    label="measured",
                    color=PALETTE[0],
                    style="points",
                ),
                Series(x, grp["fitted"].to_numpy(), label="fitted line", color=PALETTE[1]),
            ],
            xlabel=xlabel,
            ylabel=f"output ({raw_unit})",
            title=f"{sensor} {axis}: output vs input",
            width=540,
            height=240,
        )
        res = xy_plot(
            series=[
                Series(
                    x,
                    grp["residual"].to_numpy(),
                    label="residual",
                    color=PALETTE[2],
                    style="points",
                )
            ],
            xlabel=xlabel,
            ylabel=f"residual ({raw_unit})",
            title=f"{sensor} {axis}: residuals of the fit",
            width=540,
            height=170,
            hlines=(0.0,),
        )
        what = (
            "Output duty cycle versus normalised specific force"
            if sensor == "acc"
            else "Output voltage versus commanded rotational rate"
        )
        figs.append(
            {
                "svgs": [main, res],
                "caption": f"Fig. {fig_no}: {what} along the {sensor} {axis}-axis, session {session}"
                f" ({grp.height} points).",
            }
        )
    return figs


def _residual_section(
    frames: Mapping[str, pl.DataFrame | None], *, primary: str
) -> tuple[list[dict[str, Any]], pl.DataFrame]:
    parts = present(frames, ("acc_residuals", "gyr_residuals"))
    if not parts:
        return [], pl.DataFrame()
    res = pl.concat(parts).sort(
        ["session", "sensor", "method", "residual_kind", "segment_id", "before", "after"],
        nulls_last=True,
    )
    figs = []
    for (session, sensor, method, kind), grp in res.group_by(
        ["session", "sensor", "method", "residual_kind"], maintain_order=True
    ):
        if method != primary and method != "paper_one_step":
            continue
        uom = "m/s^2" if sensor == "acc" else "deg/s"
        x = grp["segment_id"].cast(pl.Float64).to_numpy()
        svg = xy_plot(
            series=[
                Series(
                    x, grp["before"].to_numpy(), label="before", color=PALETTE[1], style="points"
                ),
                Series(x, grp["after"].to_numpy(), label="after", color=PALETTE[0], style="points"),
            ],
            xlabel="segment id",
            ylabel=f"{kind or 'triad'} residual ({uom})",
            title=f"{sensor} triad residuals, {method}" + (f" ({kind})" if kind else ""),
            hlines=(0.0,),
        )
        what = (
            "norm residual"
            if kind == "norm"
            else ("vector residual magnitude" if kind == "vector" else "residual")
        )
        figs.append(
            {
                "svgs": [svg],
                "caption": f"{_SENSOR_NAME[str(sensor)]} {what} per segment before and after "
                f"calibration ({method}), session {session}.",
            }
        )
    return figs, residual_rms(res)


# ---------------------------------------------------------------- observability


_EXPLAIN = {
    ("acc", frozenset({"theta_yz", "theta_xy", "theta_zx"})): (
        "the three accelerometer misalignment angles need poses halfway between the axes "
        "(the 18-position schedule's 45-degree poses); up/down poses alone lose them"
    ),
    ("gyr", frozenset({"phi_xz", "phi_yz", "phi_zy", "phi_xy", "phi_yx", "phi_zx"})): (
        "on a single-axis rate table, each axis spun in turn, only biases and effective scales "
        "are observable"
    ),
}


def _observability(co: _Coef, segments: pl.DataFrame | None) -> list[str]:
    notes: list[str] = []
    groups: dict[tuple[str, str, str], list[str]] = {}
    for (session, sensor, method, p), r in sorted(co.rows.items()):
        if method == "truth":
            continue
        if r["observable"] is False or r["value"] is None:
            groups.setdefault((session, sensor, method), []).append(p)
    for (session, sensor, method), params in sorted(groups.items()):
        text = (
            f"{sensor} {method}, session {session}: the recording cannot determine "
            f"{', '.join(params)} (shown as 'unobservable')."
        )
        ps = set(params)
        for (s, names), why in _EXPLAIN.items():
            if s == sensor and names <= ps:
                text += f" Reason: {why}."
        if sensor == "gyr":
            phis = {p for p in ps if p.startswith("phi_")}
            if len(phis) == 3:
                text += (
                    " Three gyro angles form a common rotation of the gyro triad against the "
                    "accelerometer frame (Eq. 8's R_o^p), which the norm residual cannot see; "
                    "it needs vector information (e.g. a rate axis along gravity)."
                )
        if (
            sensor == "acc"
            and any(p.startswith("b_") for p in ps)
            and any(p.startswith("S_nl_") for p in ps)
        ):
            text += " With only up/down poses each axis's bias and nonlinearity are confounded."
        notes.append(text)
    if not groups and co.rows:
        notes.append("Every estimated parameter is observable from these recordings.")
    if segments is not None and segments.height:
        for (session,), grp in segments.sort(["session", "segment_id"]).group_by(
            ["session"], maintain_order=True
        ):
            ok = grp.filter(pl.col("rejected").is_null())
            st = ok.filter(pl.col("kind") == "static")
            dirs = st.select(["cmd_gx", "cmd_gy", "cmd_gz"]).drop_nulls()
            n_dirs = dirs.with_columns(pl.all().round(2)).unique().height if dirs.height else 0
            rate = ok.filter(pl.col("kind") == "rate")
            rdirs = rate.select(["cmd_wx", "cmd_wy", "cmd_wz"]).drop_nulls()
            n_axes = (
                rdirs.with_columns(pl.all().abs().gt(1e-9)).unique().height if rdirs.height else 0
            )
            ratio = ""
            if ok.height:
                ne = (ok["n_eff_acc"] / ok["n"].cast(pl.Float64)).drop_nulls().drop_nans()
                if ne.len():
                    ratio = (
                        f"; a segment mean is worth n_eff/n = {fmt(ne.median(), 3)} "
                        "independent samples per sample (standard errors use n_eff)"
                    )
            notes.append(
                f"Session {session}: {st.height} accepted static segments at {n_dirs} distinct "
                f"commanded orientations, {rate.height} rate segments about {n_axes} distinct "
                f"axis sets, {grp.height - ok.height} rejected{ratio}."
            )
    return notes


# ---------------------------------------------------------------- temperature


def _thermal(
    frames: Mapping[str, pl.DataFrame | None],
    states: Mapping[str, InputState],
    coefs: pl.DataFrame,
    segments: pl.DataFrame | None,
    failures: list[dict[str, Any]],
) -> dict[str, Any]:
    th = frames.get("thermal")
    st = states["thermal"]
    temps = "no temperature data in the segments"
    if segments is not None and segments.height:
        t = segments["temp_c"].drop_nulls().drop_nans()
        if t.len():
            temps = f"segment temperatures span {fmt(t.min(), 4)} to {fmt(t.max(), 4)} degC"
        else:
            temps = "the recording has no temperature channel"
    status = frames.get("thermal_status")
    notes = (
        sorted(
            (str(r["status"]), str(r["reason"]))
            for r in status.iter_rows(named=True)
            if r["reason"]
        )
        if status is not None
        else []
    )
    if th is None or th.height == 0:
        failed = [f for f in failures if "thermal" in str(f.get("stage", ""))]
        if failed:
            why = f"stage {failed[0]['stage']} failed: {failed[0]['error']}"
        elif notes:
            why = "; ".join(reason for _, reason in notes)
        elif st.status == "absent":
            why = "no temperature model is part of this pipeline"
        else:
            why = f"the thermal input {st.reason}"
        return {"reason": f"No temperature model: {why} ({temps}).", "rows": [], "figures": []}
    th = th.sort(["sensor", "method", "parameter", "direction"])
    rows = []
    figs = []
    for r in th.iter_rows(named=True):
        coef = r["coef"] or []
        cse = r["coef_se"] or []
        terms = ", ".join(
            f"a{k} = {fmt_se(c, cse[k] if k < len(cse) else None)}" for k, c in enumerate(coef)
        )
        hyst = r["hysteresis"]
        if r["direction"] != "all":
            hyst_text = "-"
        elif hyst is None:
            hyst_text = "not measured (needs both heating and cooling data)"
        else:
            hyst_text = f"{fmt(hyst, 4)} {r['uom'] or ''}"
        rows.append(
            [
                {"text": f"{r['sensor']} {r['method']} {r['parameter']}", "cls": "ax", "title": ""},
                {"text": str(r["direction"]), "cls": "", "title": ""},
                {"text": str(r["order"]), "cls": "num", "title": ""},
                {"text": terms, "cls": "num", "title": ""},
                {
                    "text": f"{fmt(r['t_min_c'], 4)} to {fmt(r['t_max_c'], 4)} degC (T_ref "
                    f"{fmt(r['t_ref_c'], 4)})",
                    "cls": "num",
                    "title": "",
                },
                {
                    "text": f"{fmt(r['raw_rms'], 3)} -> {fmt(r['residual_rms'], 3)}",
                    "cls": "num",
                    "title": "",
                },
                {"text": hyst_text, "cls": "num", "title": ""},
            ]
        )
    for (sensor, method, parameter), grp in th.group_by(
        ["sensor", "method", "parameter"], maintain_order=True
    ):
        series = []
        data = coefs.filter(
            (pl.col("sensor") == sensor)
            & (pl.col("method") == method)
            & (pl.col("parameter") == parameter)
            & pl.col("temp_c").is_not_null()
            & pl.col("value").is_not_null()
        ).sort(["temp_c", "session"])
        if data.height:
            series.append(
                Series(
                    data["temp_c"].to_numpy(),
                    data["value"].to_numpy(),
                    label="calibrations",
                    color=PALETTE[0],
                    style="points",
                )
            )
        for i, r in enumerate(grp.iter_rows(named=True)):
            lo, hi = r["t_min_c"], r["t_max_c"]
            if lo is None or hi is None or not r["coef"]:
                continue
            tg = np.linspace(lo, hi, 60)
            yv = np.polynomial.polynomial.polyval(tg - (r["t_ref_c"] or 0.0), np.array(r["coef"]))
            series.append(
                Series(
                    tg,
                    yv,
                    label=f"fit ({r['direction']})",
                    color=PALETTE[1 + i % (len(PALETTE) - 1)],
                )
            )
        if series:
            uom = grp["uom"][0] or ""
            figs.append(
                {
                    "svgs": [
                        xy_plot(
                            series=series,
                            xlabel="temperature (degC)",
                            ylabel=f"{parameter} ({uom})",
                            title=f"{sensor} {method} {parameter} vs temperature",
                            width=540,
                            height=220,
                        )
                    ],
                    "caption": f"Temperature model of {sensor} {parameter} ({method}): data and "
                    "fitted curves over the covered range.",
                }
            )
    return {
        "reason": "",
        "notes": [reason for _, reason in notes],
        "rows": rows,
        "figures": figs,
        "header": [
            "Coefficient",
            "Direction",
            "Order",
            "Polynomial in (T - T_ref)",
            "Covered range",
            "RMS before -> after",
            "Hysteresis",
        ],
    }


# ---------------------------------------------------------------- noise


def _conversions(
    meta: Mapping[str, Any], session: str, axis: pl.DataFrame | None
) -> dict[str, Any]:
    """The conversions of ``session`` (:func:`strapcal.calibration.core.session_conversions`:
    its per-axis fit, else the sensor model, else the SI unit; ``None`` where none is declared)."""
    from strapcal.calibration.conversion import session_conversions
    from strapcal.sensors import session_sensor_model

    acc, gyr = session_conversions(
        model=session_sensor_model(meta),
        acc_raw_unit=str(meta.get("acc_raw_unit") or ""),
        gyr_raw_unit=str(meta.get("gyr_raw_unit") or ""),
        session=session,
        axis=axis,
    )
    return {"acc": acc, "gyr": gyr}


def _noise(
    frames: Mapping[str, pl.DataFrame | None],
    states: Mapping[str, InputState],
    co: _Coef,
    sessions: dict[str, dict[str, Any]],
    params: ReportParams,
) -> dict[str, Any]:
    seg, smp = frames.get("segments"), frames.get("samples")
    if smp is None or smp.height == 0:
        return {
            "reason": f"Allan deviation not computed: the samples input {states['samples'].reason}."
        }
    if seg is None or seg.height == 0:
        return {"reason": "Allan deviation not computed: no segments, so no static data is known."}
    st = seg.filter((pl.col("kind") == "static") & pl.col("rejected").is_null())
    if st.height == 0:
        return {
            "reason": "Allan deviation not computed: the recording has no accepted static segment."
        }
    best = st.sort(["n", "session", "segment_id"], descending=[True, False, False]).row(
        0, named=True
    )
    session = best["session"]
    meta = sessions.get(session, {})
    rate = meta.get("sample_rate_hz")
    n = int(best["i_end"] - best["i_start"])
    dur = best["t_end"] - best["t_start"]
    where = (
        f"longest accepted static segment: session {session}, segment {best['segment_id']}, "
        f"{n} samples ({fmt(dur, 4)} s)"
    )
    if n < params.allan_min_samples:
        return {
            "reason": f"Allan deviation not computed: too little static data ({where}); at "
            f"least {params.allan_min_samples} samples are needed (record a longer static "
            "segment)."
        }
    if not rate or rate <= 0:
        return {"reason": f"Allan deviation not computed: session {session} has no sample rate."}
    data = smp.filter(pl.col("session") == session).sort("t")
    part = data.slice(int(best["i_start"]), n)
    results = []
    series: dict[str, list[Series]] = {"acc": [], "gyr": []}
    notes = []
    convs = _conversions(meta, session, frames.get("axis_coefficients"))
    for k, ch in enumerate((*[f"acc_{a}" for a in _XYZ], *[f"gyr_{a}" for a in _XYZ])):
        sensor, axis = ch.split("_")
        conv = convs[sensor]
        factor = None if conv is None else float(conv.factor[_XYZ.index(axis)])
        how = (
            f"no conversion for raw unit {meta.get(f'{sensor}_raw_unit')}"
            if conv is None
            else conv.source
        )
        y = part[ch].to_numpy()
        if factor is None or not np.all(np.isfinite(y)) or y.size < 16:
            notes.append(f"{ch}: not computed ({how if factor is None else 'non-finite samples'})")
            continue
        r = allan_deviation(
            channel=ch, values=y * factor, rate_hz=float(rate), gyro=sensor == "gyr"
        )
        gyro = sensor == "gyr"
        results.append(
            [
                {"text": ch, "cls": "ax", "title": ""},
                {
                    "text": fmt(r.random_walk, 4) + (" deg/sqrt(h)" if gyro else " m/s/sqrt(h)"),
                    "cls": "num",
                    "title": r.random_walk_method,
                },
                {
                    "text": ("<= " if r.bias_instability_bound else "")
                    + fmt(r.bias_instability, 4)
                    + (" deg/h" if gyro else " m/s^2"),
                    "cls": "num",
                    "title": "",
                },
                {"text": fmt(r.bias_instability_tau, 4), "cls": "num", "title": ""},
                {"text": r.random_walk_method, "cls": "", "title": ""},
                {"text": how, "cls": "", "title": ""},
            ]
        )
        series[sensor].append(Series(r.taus, r.adev, label=ch, color=PALETTE[k % 3], style="line"))
    figs = []
    for sensor, ss in series.items():
        if ss:
            uom = "m/s^2" if sensor == "acc" else "deg/s"
            figs.append(
                {
                    "svgs": [
                        xy_plot(
                            series=ss,
                            xlog=True,
                            ylog=True,
                            xlabel="tau (s)",
                            ylabel=f"Allan deviation ({uom})",
                            title=f"{_SENSOR_NAME[sensor]} Allan deviation",
                            width=540,
                        )
                    ],
                    "caption": f"Overlapping Allan deviation of the {sensor} channels, {where}.",
                }
            )
    return {
        "reason": "",
        "where": where,
        "rows": results,
        "figures": figs,
        "notes": notes,
        "header": [
            "Channel",
            "Random walk N (at tau = 1 s)",
            "Bias instability B",
            "tau of minimum (s)",
            "N read as",
            "Conversion",
        ],
    }


# ---------------------------------------------------------------- timeline


def _envelope(t: np.ndarray, y: np.ndarray, bins: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = t.size
    if n <= 2 * bins:
        return t, y, y
    edges = np.linspace(0, n, bins + 1).astype(np.int64)[:-1]
    return t[edges], np.minimum.reduceat(y, edges), np.maximum.reduceat(y, edges)


def _timeline(
    frames: Mapping[str, pl.DataFrame | None],
    states: Mapping[str, InputState],
    sessions: dict[str, dict[str, Any]],
    params: ReportParams,
) -> dict[str, Any]:
    smp, seg = frames.get("samples"), frames.get("segments")
    out: dict[str, Any] = {
        "figures": [],
        "rejected": [],
        "reasons": [],
        "summary": [],
        "reason": "",
    }
    if seg is not None and seg.height:
        seg = seg.sort(["session", "segment_id"])
        summ = (
            seg.group_by(["session", "kind"])
            .agg(pl.len().alias("n"), pl.col("rejected").is_not_null().sum().alias("rej"))
            .sort(["session", "kind"])
        )
        out["summary"] = summ.to_dicts()
        out["reasons"] = (
            seg.filter(pl.col("rejected").is_not_null())
            .group_by(["kind", "rejected"])
            .agg(pl.len().alias("n"))
            .sort(["n", "kind", "rejected"], descending=[True, False, False])
            .to_dicts()
        )
        out["rejected"] = (
            seg.filter(pl.col("rejected").is_not_null())
            .select(["session", "segment_id", "kind", "t_start", "t_end", "n", "rejected"])
            .to_dicts()
        )
    if smp is None or smp.height == 0:
        out["reason"] = f"No timeline: the samples input {states['samples'].reason}."
        return out
    by_session = smp.sort(["session", "t"]).partition_by(
        "session", as_dict=True, maintain_order=True
    )
    for (session,), data in sorted(by_session.items()):
        t = data["t"].to_numpy()
        spans = []
        if seg is not None:
            for r in seg.filter(pl.col("session") == session).iter_rows(named=True):
                rej = r["rejected"]
                spans.append(
                    Span(
                        r["t_start"],
                        r["t_end"],
                        _REJECT_COLOR if rej else _SEG_COLORS.get(r["kind"], "#999"),
                        label=f"R{r['segment_id']}" if rej else "",
                        title=f"segment {r['segment_id']} ({r['kind']})"
                        + (f": rejected, {rej}" if rej else ""),
                        opacity=0.35 if rej else 0.22,
                    )
                )
        meta = sessions.get(str(session), {})
        svgs = []
        for sensor in ("acc", "gyr"):
            ss = []
            for k, a in enumerate(_XYZ):
                tt, lo, hi = _envelope(t, data[f"{sensor}_{a}"].to_numpy(), params.timeline_points)
                ss.append(
                    Series(tt, lo, y2=hi, label=f"{sensor}_{a}", color=PALETTE[k], style="band")
                )
            svgs.append(
                xy_plot(
                    series=ss,
                    spans=spans,
                    xlabel="time (s)",
                    ylabel=f"{sensor} ({meta.get(f'{sensor}_raw_unit') or 'raw'})",
                    title=f"session {session}: {sensor} (raw)",
                    width=1100,
                    height=210,
                )
            )
        temp = data["temp_c"].to_numpy()
        if np.any(np.isfinite(temp)):
            tt, lo, hi = _envelope(t, temp, params.timeline_points)
            svgs.append(
                xy_plot(
                    series=[Series(tt, lo, y2=hi, label="temp_c", color=PALETTE[4], style="band")],
                    spans=spans,
                    xlabel="time (s)",
                    ylabel="temperature (degC)",
                    title=f"session {session}: temperature",
                    width=1100,
                    height=150,
                )
            )
        out["figures"].append(
            {
                "svgs": svgs,
                "caption": f"Recording of session {session} ({data.height} samples, min/max envelope "
                f"in {params.timeline_points} bins); shaded: accepted static (blue), rate (green), "
                "rotation (orange) segments; red: rejected, labelled R<id> where the span is wide "
                "enough (every span names its segment on hover; reasons below).",
            }
        )
    return out


# ---------------------------------------------------------------- assembly


def _verdict(
    *,
    unit: str,
    states: Mapping[str, InputState],
    failures: list[dict[str, Any]],
    checks: pl.DataFrame,
    params: ReportParams,
) -> tuple[bool, list[str]]:
    reasons: list[str] = []
    for f in failures:
        reasons.append(f"stage {f['stage']} failed: {f['error']}")
    for role in ("sessions", *params.required_inputs):
        st = states.get(role)
        if st is not None and st.status != "ok":
            reasons.append(f"required input {role} {st.reason}")
    for r in checks.filter(pl.col("status") == "fail").iter_rows(named=True):
        reasons.append(str(r["reason"]))
    return not reasons, reasons


def _accepted(segments: pl.DataFrame | None, session: str, kind: str) -> int:
    if segments is None:
        return 0
    seg = segments.filter(
        (pl.col("session") == session) & (pl.col("kind") == kind) & pl.col("rejected").is_null()
    )
    return seg.height


def certified_gaps(
    *,
    frames: Mapping[str, pl.DataFrame | None],
    states: Mapping[str, InputState],
    failures: Sequence[Mapping[str, Any]],
    params: ReportParams,
) -> list[str]:
    """Why a unit ends without coefficients of its certified method (empty: it has them).

    The unit lacks them when a required input is missing or empty, or when no row of any
    coefficient input (or of the temperature model) carries the certified method. Each of the
    unit's sessions whose protocol a fit calibrates, and that has no rows of that fit's method,
    is then named with the cause: ``0 accepted static segments in session Y``, ``no Ferraris
    stage (fit.ferraris) for session X``, the failed stages, or a stage whose ``sessions``
    param leaves it out.
    """
    method = params.method
    rows = present(frames, (*COEFFICIENT_ROLES, "thermal"))
    has_method = any(
        f.filter(pl.col("method") == method).height for f in rows if "method" in f.columns
    )
    required = [
        (r, states[r]) for r in params.required_inputs if r in states and states[r].status != "ok"
    ]
    if has_method and not required:
        return []
    sessions = frames.get("sessions")
    segments = frames.get("segments")
    failed = sorted({str(f["stage"]) for f in failures})
    out: list[str] = []
    for row in _rows(sessions.sort("session") if sessions is not None else None):
        session, protocol = str(row["session"]), str(row["protocol"])
        fit = fit_of_protocol(protocol)
        if fit is None:
            continue
        frame = frames.get(fit.role)
        if frame is not None and frame.height:
            if fit.role == "thermal":
                continue  # the temperature model is the unit's, not a session's
            mine = frame.filter((pl.col("session") == session) & (pl.col("method") == fit.method))
            if mine.height:
                continue
        # the rate-table fits read rate plateaus, every other fit static poses
        kind = "rate" if fit.kind in ("gyr_triad", "axis_gyr") else "static"
        if _accepted(segments, session, kind) == 0:
            out.append(f"0 accepted {kind} segments in session {session}")
        elif failed:
            out.append(f"session {session} not calibrated: stage {', '.join(failed)} failed")
        elif states[fit.role].status == "absent":
            out.append(f"no {fit.label} stage ({fit.uses}) for session {session}")
        else:
            out.append(
                f"{fit.uses} wrote no {fit.method} rows for session {session}: add it to "
                "that stage's sessions param"
            )
    if not out:
        out = [f"required input {r} {st.reason}" for r, st in required]
    if not out:
        out = [f"no input holds {method} rows (the certified method, report params.method)"]
    return out


_VERDICT_OPEN = b'<meta name="strapcal-verdict" content="'


def _verdict_json(doc: Mapping[str, Any]) -> str:
    """The verdict as JSON for the certificate's ``strapcal-verdict`` meta element (the
    template escapes it as an attribute value)."""
    import json

    return json.dumps(doc, sort_keys=True, ensure_ascii=True)


def read_verdict(html: bytes) -> dict[str, Any] | None:
    """The machine-readable verdict a certificate carries (``None``: not a certificate).

    Keys: ``unit``, ``passed``, ``method`` (certified), ``reasons`` (why it fails) and ``gaps``
    (:func:`certified_gaps`: why the unit has no coefficients of the certified method; empty
    when it has them).
    """
    import html as _html
    import json

    start = html.find(_VERDICT_OPEN, 0, 4096)
    if start < 0:
        return None
    start += len(_VERDICT_OPEN)
    end = html.find(b'"', start)
    try:
        doc = json.loads(_html.unescape(html[start:end].decode("utf-8")))
    except (ValueError, UnicodeDecodeError):
        return None
    return doc if isinstance(doc, dict) else None


def render_unit_report(
    *,
    unit: str,
    inputs: Mapping[str, pl.DataFrame | bytes | None],
    params: ReportParams,
) -> bytes:
    """Render the calibration certificate of ``unit`` as self-contained HTML (UTF-8 bytes).

    Parameters
    ----------
    unit
        The unit id (printed escaped).
    inputs
        Input frames by role (see :data:`UNIT_INPUTS`); a role may be absent or ``None``, and a
        frame may be empty: the certificate then says what is missing and why.
    params
        Limits, title, certified method and provenance.

    Returns
    -------
    bytes
        The HTML document; the same inputs give the same bytes.
    """
    frames, states = prepare_inputs(inputs, roles=UNIT_INPUTS, unit=unit)
    sessions_df = frames.get("sessions")
    sessions = {
        r["session"]: r
        for r in (_rows(sessions_df.sort("session")) if sessions_df is not None else [])
    }
    failures = sorted(
        _rows(frames.get("failures")), key=lambda f: (str(f["stage"]), str(f["error"]))
    )
    coefs = _coefficients(frames)
    co = _Coef(coefs)
    checks = check_coefficients(coefs, limits=params.limits, method=params.method)
    res_parts = present(frames, ("acc_residuals", "gyr_residuals"))
    if res_parts:
        checks = pl.concat(
            [
                checks,
                check_residuals(pl.concat(res_parts), limits=params.limits, method=params.method),
            ]
        )
    checks = (
        checks.with_columns(pl.col("status").replace_strict(_STATUS_ORDER, default=3).alias("_o"))
        .sort(["_o", "sensor", "session", "method", "parameter"])
        .drop("_o")
        if checks.height
        else pl.DataFrame(schema=CHECKS)
    )
    passed, reasons = _verdict(
        unit=unit, states=states, failures=failures, checks=checks, params=params
    )
    gaps = certified_gaps(frames=frames, states=states, failures=failures, params=params)
    if gaps:
        passed = False
        reasons = [f"no {params.method} coefficients: {g}" for g in gaps] + reasons

    sensors = []
    for sensor in ("acc", "gyr"):
        role = f"{sensor}_coefficients"
        raw_units = {s: (m.get(f"{sensor}_raw_unit") or "raw") for s, m in sessions.items()}
        axis_tables = [
            _axis_table(co, sensor=sensor, session=s, raw_unit=raw_units.get(s, "raw"))
            for s in co.sessions(sensor, ["axis_linear"])
        ]
        triad_methods = sorted({k[2] for k in co.rows if k[1] == sensor and k[2] != "axis_linear"})
        triad_tables = []
        compare = []
        for s in co.sessions(sensor, [m for m in triad_methods if m != "truth"]):
            ms = [
                m
                for m in _method_order(co.methods(s, sensor), params.method)
                if m not in ("axis_linear", "truth")
            ]
            method = params.method if params.method in ms else ms[0]
            t = _triad_table(co, sensor=sensor, session=s, method=method)
            if method != params.method:
                t["note"] = f"the certified method {params.method} is absent; showing {method}."
            triad_tables.append(t)
            c = _compare_table(co, sensor=sensor, session=s, primary=method)
            if c is not None:
                compare.append(c)
        raw_unit = next(iter(sorted(set(raw_units.values()))), "raw") if raw_units else "raw"
        missing = []
        for r, what in (
            ("axis_coefficients", "per-axis fit"),
            (role, "triad fit"),
            ("axis_points", "fit points"),
        ):
            st = states[r]
            if st.status != "ok":
                missing.append(f"{what}: input {r} {st.reason}")
        for f in failures:
            if sensor in str(f["stage"]) or "axis" in str(f["stage"]):
                missing.append(f"stage {f['stage']} failed: {f['error']}")
        sensors.append(
            {
                "key": sensor,
                "name": _SENSOR_NAME[sensor],
                "axis_tables": axis_tables,
                "axis_figures": _axis_figures(
                    frames.get("axis_points"), sensor=sensor, raw_unit=raw_unit
                ),
                "triad_tables": triad_tables,
                "compare_tables": compare,
                "missing": missing,
            }
        )
    res_figs, rms = _residual_section(frames, primary=params.method)
    res_state = [
        f"input {r} {states[r].reason}"
        for r in ("acc_residuals", "gyr_residuals")
        if states[r].status != "ok"
    ]
    dates = sorted({str(m["date"]) for m in sessions.values() if m.get("date")})
    context = {
        "title": params.title,
        "unit": unit,
        "passed": passed,
        "reasons": reasons,
        "verdict_json": _verdict_json(
            {
                "unit": unit,
                "passed": passed,
                "method": params.method,
                "reasons": reasons,
                "gaps": gaps,
            }
        ),
        "date": dates[-1] if dates else "unknown (no session metadata)",
        "sessions": list(sessions.values()),
        "lock_hash": params.lock_hash,
        "lock_entry": params.instance,
        "lock_key": params.key,
        "versions": versions(params.versions),
        "method": params.method,
        "limits": [(k, v) for k, v in sorted(vars(params.limits).items())],
        "checks": checks.to_dicts(),
        "n_not_checked": int((checks["status"] == "not checked").sum()) if checks.height else 0,
        "failures": failures,
        "inputs": [
            states[r]
            for r in UNIT_INPUTS
            if states[r].status != "absent" or r not in _VARIANT_ROLES
        ],
        "sensors": sensors,
        "residual_figures": res_figs,
        "residual_rms": rms.to_dicts() if rms.height else [],
        "residual_missing": res_state,
        "observability": _observability(co, frames.get("segments")),
        "thermal": _thermal(frames, states, coefs, frames.get("segments"), failures),
        "noise": _noise(frames, states, co, sessions, params),
        "timeline": _timeline(frames, states, sessions, params),
        "Markup": Markup,
    }
    return render_template("unit.html.j2", context)
