"""Per-axis linear fits (Eq. 9, 16; Tables 1, 3) against known truth."""

from __future__ import annotations

import math

import numpy as np
import polars as pl
import pytest

from strapcal.errors import ConfigError, FitError
from strapcal.fit import fit_axes
from strapcal.fit.axis import POINTS
from strapcal.models import G0
from strapcal.pipeline.registry import StageContext, get_stage
from strapcal.protocols.loader import get
from strapcal.schemas import COEFFICIENTS, check_frame
from strapcal.segment import SEGMENT_COLUMNS, SegmentParams, detect_segments
from strapcal.sensors import get_sensor_model
from strapcal.stages.axis import AxisFitParams
from test_segment_signals import build, samples_frame, sessions_frame

S_F = (0.12482, 0.12185, 0.12858)  # the paper's Table 1
B = (0.47500, 0.47670, 0.50729)


def segment_rows(
    inputs: np.ndarray,
    means: np.ndarray,
    *,
    sensor: str = "acc",
    std: np.ndarray | float = 0.0,
    n_eff: float = 100.0,
    session: str = "tilt",
) -> pl.DataFrame:
    """SEGMENTS rows with commanded inputs (m, 3) and raw means (m, 3)."""
    m = inputs.shape[0]
    cmd = "cmd_g" if sensor == "acc" else "cmd_w"
    std_arr = np.broadcast_to(np.asarray(std, dtype=float), (m, 3))
    data: dict[str, object] = {c: [None] * m for c in SEGMENT_COLUMNS}
    data.update(
        unit=["u1"] * m,
        session=[session] * m,
        segment_id=list(range(m)),
        step=list(range(m)),
        kind=["static" if sensor == "acc" else "rate"] * m,
        n=[1000] * m,
        saturated=[False] * m,
        temp_c=[25.0] * m,
        **{"n_eff_acc": [n_eff] * m, "n_eff_gyr": [n_eff] * m},
    )
    for j, a in enumerate("xyz"):
        data[f"{cmd}{a}"] = inputs[:, j].tolist()
        data[f"mean_{sensor}_{a}"] = means[:, j].tolist()
        data[f"std_{sensor}_{a}"] = std_arr[:, j].tolist()
    return pl.DataFrame(data, schema=SEGMENT_COLUMNS)


def tilt_inputs(step_deg: float = 15.0) -> np.ndarray:
    """Gravity directions of three per-axis sweeps -90..90 deg (the paper's tilt sweep)."""
    a = np.radians(np.arange(-90.0, 90.0 + 1e-9, step_deg))
    rows = []
    for axis, ref in ((0, 2), (1, 2), (2, 0)):
        g = np.zeros((a.size, 3))
        g[:, axis] = np.sin(a)
        g[:, ref] = np.cos(a)
        rows.append(g)
    return np.vstack(rows)


def test_noise_free_fit_recovers_scale_and_bias() -> None:
    x = tilt_inputs()
    y = np.asarray(B) + np.asarray(S_F) * x
    res = fit_axes(segment_rows(x, y), sensor="acc", raw_unit="duty_cycle", full_scale=2.0)
    for fit, s, b in zip(res.axes, S_F, B, strict=True):
        assert abs(fit.S_f - s) < 1e-9 and abs(fit.b - b) < 1e-9
        assert fit.nonlinearity_pct_fs < 1e-9
        assert fit.r2 == pytest.approx(1.0, abs=1e-12)
        assert fit.se_method == "residual"  # no noise stated: covariance from the residuals
    check_frame(res.coefficients, COEFFICIENTS, name="coefficients")
    check_frame(res.points, POINTS, name="points")
    names = res.coefficients["parameter"].to_list()
    assert names[:6] == ["S_f_x", "S_f_y", "S_f_z", "b_raw_x", "b_raw_y", "b_raw_z"]
    assert {"R2_x", "nonlinearity_pct_fs_z"} <= set(names)
    uom = dict(zip(names, res.coefficients["uom"].to_list(), strict=True))
    assert uom["S_f_x"] == "duty_cycle/g" and uom["b_raw_y"] == "duty_cycle"
    assert uom["nonlinearity_pct_fs_x"] == "%FS" and uom["R2_x"] == "1"
    assert set(res.coefficients["method"].to_list()) == {"axis_linear"}
    assert res.points.height == 3 * x.shape[0]


def test_g_local_scales_the_input() -> None:
    x = tilt_inputs()
    g_local = 9.79
    y = np.asarray(B) + np.asarray(S_F) * x * g_local / G0  # S_f per standard g
    res = fit_axes(
        segment_rows(x, y), sensor="acc", g_local=g_local, raw_unit="duty_cycle", full_scale=2.0
    )
    assert res.axes[0].S_f == pytest.approx(S_F[0], abs=1e-9)


def test_nonlinearity_is_max_deviation_from_best_line_over_full_scale_span() -> None:
    x = tilt_inputs(10.0)
    k2 = 0.002  # quadratic term, duty cycle per g^2
    y = np.asarray(B) + np.asarray(S_F) * x + k2 * x**2
    res = fit_axes(segment_rows(x, y), sensor="acc", raw_unit="duty_cycle", full_scale=2.0)
    for j, fit in enumerate(res.axes):
        p = np.polyfit(x[:, j], y[:, j], 1)  # independent unweighted best line
        dev = np.max(np.abs(y[:, j] - np.polyval(p, x[:, j])))
        assert fit.nonlinearity_pct_fs == pytest.approx(dev / (4.0 * p[0]) * 100, rel=1e-9)
        assert fit.r2 < 1.0


@pytest.mark.parametrize("mount_error", [0.0, 0.004])
def test_stated_standard_errors_cover_the_truth(mount_error: float) -> None:
    """200 seeded trials of segment-level data: ~95 % of 1.96-se intervals hold the truth.

    With mount errors (extra scatter beyond the stated noise) the reduced chi-square exceeds 1
    and the scaled covariance keeps the coverage.
    """
    rng = np.random.default_rng(np.random.SeedSequence(21))
    x = tilt_inputs(15.0)
    m = x.shape[0]
    std, n_eff = 0.004, 150.0  # per-segment std and effective samples: se = 3.3e-4
    hits_s = hits_b = 0
    methods = set()
    trials = 200
    for _ in range(trials):
        noise = rng.standard_normal((m, 3)) * std / math.sqrt(n_eff)
        x_true = (
            x + rng.standard_normal((m, 3)) * mount_error
        )  # the pose was not what was commanded
        y = np.asarray(B) + np.asarray(S_F) * x_true + noise
        res = fit_axes(
            segment_rows(x, y, std=std, n_eff=n_eff),
            sensor="acc",
            raw_unit="duty_cycle",
            full_scale=2.0,
        )
        fit = res.axes[0]
        methods.add(fit.se_method)
        hits_s += abs(fit.S_f - S_F[0]) <= 1.96 * fit.se_S_f
        hits_b += abs(fit.b - B[0]) <= 1.96 * fit.se_b
    assert 0.90 <= hits_s / trials <= 0.99
    assert 0.90 <= hits_b / trials <= 0.99
    if mount_error > 0:
        assert "scaled" in methods  # the misfit rule inflates where chi2 is beyond 3 sigma
    else:
        assert "stated" in methods


def test_gyro_fit_uom_and_recovery() -> None:
    rates = np.arange(-150.0, 151.0, 30.0)
    w = np.zeros((3 * rates.size, 3))
    for j in range(3):
        w[j * rates.size : (j + 1) * rates.size, j] = rates
    s_f, b = np.array([0.01269, 0.01245, 0.01263]), np.array([2.256, 2.188, 2.389])  # Table 3
    res = fit_axes(
        segment_rows(w, b + s_f * w, sensor="gyr", std=0.0),
        sensor="gyr",
        raw_unit="V",
        full_scale=150.0,
    )
    assert np.allclose([f.S_f for f in res.axes], s_f, atol=1e-12)
    assert np.allclose([f.b for f in res.axes], b, atol=1e-12)
    uom = dict(zip(res.coefficients["parameter"], res.coefficients["uom"], strict=True))
    assert uom["S_f_z"] == "V/(deg/s)" and uom["b_raw_z"] == "V"


def test_too_few_inputs_one_rate_and_zero_span_raise_fit_error() -> None:
    x = tilt_inputs()[:2]
    with pytest.raises(FitError, match=r"session 'tilt', acc axis x: only 2 distinct inputs"):
        fit_axes(segment_rows(x, x), sensor="acc", raw_unit="duty_cycle", full_scale=2.0)
    w = np.tile([[90.0, 0.0, 0.0]], (4, 1))
    with pytest.raises(FitError, match=r"gyr axis x: one rate only"):
        fit_axes(segment_rows(w, w, sensor="gyr"), sensor="gyr", raw_unit="V", full_scale=150.0)
    empty = segment_rows(tilt_inputs(), tilt_inputs()).with_columns(
        pl.lit("moving").alias("rejected")
    )
    with pytest.raises(FitError, match="no accepted static poses"):
        fit_axes(empty, sensor="acc", raw_unit="duty_cycle", full_scale=2.0)


def _axis_stage(segments: pl.DataFrame, sessions: pl.DataFrame, **kw) -> dict[str, pl.DataFrame]:
    ctx = StageContext(unit="u1", inputs={"segments": segments, "sessions": sessions})
    return dict(get_stage("fit.axis").func(ctx, AxisFitParams(**kw)))


def test_stage_skips_absent_sessions_with_contract_outputs() -> None:
    segs = segment_rows(tilt_inputs(), tilt_inputs(), session="other")
    out = _axis_stage(segs, sessions_frame(protocol_yaml=None, session="other"))
    assert out["coefficients"].height == 0 and out["points"].height == 0
    check_frame(out["coefficients"], COEFFICIENTS, name="coefficients")
    check_frame(out["points"], POINTS, name="points")


def test_stage_params_validated() -> None:
    with pytest.raises(ConfigError, match="acc_sessions"):
        AxisFitParams(acc_sessions="tilt")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="g_local"):
        AxisFitParams(g_local=-1.0)


def test_stage_examples_run() -> None:
    from strapcal.stages import axis

    for name, make in axis.EXAMPLES.items():
        ctx, params = make()
        out = get_stage(name).func(ctx, params)
        check_frame(out["coefficients"], COEFFICIENTS, name=name)
        assert out["coefficients"].height == 15


def test_end_to_end_tilt_sweep_in_duty_cycle_recovers_table_1() -> None:
    """Samples of the shipped paper_tilt_sweep (coarsened to 30 deg steps) -> segments -> fit."""
    fs = 200.0
    proto = get("paper_tilt_sweep")
    gravity = [np.asarray(s.gravity) for s in proto.steps]
    keep = [k for k in range(len(gravity)) if k % 6 == 0 or k % 37 == 36]
    items: list[tuple] = []
    g_prev = None
    for k in keep:
        g = gravity[k]
        if g_prev is not None:
            items.append(("slew_to", g, 1.0))
        items.append(("hold", 1.0))  # the protocol's (and the paper's) 1 s per pose
        g_prev = g
    rec = _tilt_recording(items, g0=gravity[keep[0]], fs=fs)
    samp = samples_frame(
        rec, fs=fs, acc_scale=1.0, acc_offset=0.0, gyr_scale=0.0125, gyr_offset=2.5
    )
    # raw duty cycle with the paper's per-axis scale and bias
    samp = samp.with_columns(
        [(B[j] + S_F[j] * pl.col(f"acc_{a}")).alias(f"acc_{a}") for j, a in enumerate("xyz")]
    )
    from strapcal.protocols.model import Protocol

    sub = Protocol(name="sub", version=1, description="", steps=tuple(proto.steps[k] for k in keep))
    segs = detect_segments(
        samp,
        protocol=sub,
        sample_rate_hz=fs,
        sensor_model=get_sensor_model("adxl202_adxrs150"),
        acc_raw_unit="duty_cycle",
        gyr_raw_unit="V",
        params=SegmentParams(),
    ).segments
    ok = segs.filter((pl.col("kind") == "static") & pl.col("rejected").is_null())
    assert ok["step"].to_list() == list(range(len(keep)))
    res = fit_axes(segs, sensor="acc", raw_unit="duty_cycle", full_scale=2.0)
    for fit, s, b in zip(res.axes, S_F, B, strict=True):
        assert abs(fit.S_f - s) < 4 * fit.se_S_f + 1e-6
        assert abs(fit.b - b) < 4 * fit.se_b + 1e-6
        assert fit.se_S_f < 5e-4


def _tilt_recording(items, *, g0, fs):
    """Holds and great-circle slews between gravity directions (g units, raw = physical)."""
    g = np.asarray(g0, dtype=float)
    acc, gyr, holds = [], [], []
    i = 0
    for item in items:
        if item[0] == "hold":
            n = int(item[1] * fs)
            acc.append(np.tile(g, (n, 1)))
            holds.append((i, i + n))
        else:
            _, g1, dur = item
            n = int(dur * fs)
            u = 0.5 - 0.5 * np.cos(np.pi * (np.arange(n) + 0.5) / n)
            ang = np.arccos(np.clip(g @ g1, -1, 1))
            if ang < 1e-9:
                path = np.tile(g, (n, 1))
            else:
                path = (
                    np.sin((1 - u) * ang)[:, None] * g + np.sin(u * ang)[:, None] * g1
                ) / np.sin(ang)
            acc.append(path)
            g = np.asarray(g1, dtype=float)
            gyr.append(60.0 * np.sin(np.pi * u)[:, None] * np.ones((1, 3)))  # the slew turns
        if item[0] == "hold":
            gyr.append(np.zeros((n, 3)))
        i += n
    rec = build([("hold", 0.005)], fs=fs)
    rec.acc_g = np.vstack(acc)
    rec.gyr_dps = np.vstack(gyr)
    rec.t = np.arange(i) / fs
    rec.holds = holds
    return rec


@pytest.mark.parametrize(
    ("protocol", "sensor"), [("paper_rate_table", "gyr"), ("paper_tilt_sweep", "acc")]
)
def test_simulated_sweep_fit_covers_the_true_conversion(protocol: str, sensor: str) -> None:
    """Simulator -> segment.detect -> fit.axis; the stated (scaled) se covers the truth."""
    from strapcal.sim import draw_unit, get_preset, simulate_session

    unit = draw_unit(get_preset("tactical"), unit="sim-0001", seed=7)
    proto = get(protocol)
    sim = simulate_session(unit, proto, session=protocol, seed=7)
    meta = sim.meta
    samples = sim.samples.with_columns(
        pl.lit("sim-0001").alias("unit"), pl.lit(protocol).alias("session")
    )
    segs = detect_segments(
        samples,
        protocol=proto,
        sample_rate_hz=meta.sample_rate_hz,
        sensor_model=get_sensor_model(meta.sensor_model),
        acc_raw_unit=meta.raw_units["acc"],
        gyr_raw_unit=meta.raw_units["gyr"],
        params=SegmentParams(),
    ).segments
    model = get_sensor_model(meta.sensor_model)
    full_scale = model.acc_range_g if sensor == "acc" else model.gyr_range_dps
    res = fit_axes(segs, sensor=sensor, raw_unit=meta.raw_units[sensor], full_scale=full_scale)
    # Ground truth of a per-axis fit: the best straight line, against the commanded input,
    # through the noise-free readings of the unit at the true (mount-error included) inputs of
    # the same steps. Misalignment, the triad scale perturbations and a mount error shared by a
    # sweep make it differ from the raw S_f, b of the truth (a 0.35 deg mount error alone
    # scales the rate input by cos(0.35 deg), 2e-5, five times the noise-level se here).
    from strapcal.models import G0, acc_inverse, gyr_inverse

    pts = res.points
    true_steps = sim.segments.select(
        "step", "grav_x", "grav_y", "grav_z", "rate_x", "rate_y", "rate_z"
    )
    for fit in res.axes:
        p = pts.filter(pl.col("axis") == fit.axis).join(true_steps, on="step")
        i = "xyz".index(fit.axis)
        if sensor == "acc":
            f_p = p.select("grav_x", "grav_y", "grav_z").to_numpy()  # m/s^2
            clean = unit.acc_sf[i] * acc_inverse(unit.acc_params, f_p)[:, i] / G0 + unit.acc_braw[i]
        else:
            w_p = p.select("rate_x", "rate_y", "rate_z").to_numpy()
            clean = unit.gyr_sf[i] * gyr_inverse(unit.gyr_params, w_p)[:, i] + unit.gyr_braw[i]
        s_true, b_true = np.polyfit(p["input"].to_numpy(), clean, 1)
        assert abs(fit.S_f - s_true) < 3 * fit.se_S_f
        assert abs(fit.b - b_true) < 3 * fit.se_b
        if sensor == "acc":  # per-pose mount errors make residuals exceed the stated noise
            assert fit.se_method == "scaled"
        assert fit.nonlinearity_pct_fs < 0.5


def test_stage_fits_with_the_sessions_declared_tolerances() -> None:
    """The fit.axis stage takes the pose tolerance its session's protocol declares: its se equal
    fit_axes with that tolerance, and exceed the noise-only ones."""
    x = tilt_inputs()
    rng = np.random.default_rng(3)
    raw = B + S_F * x + rng.normal(0.0, 2e-4, x.shape)
    segs = segment_rows(x, raw, std=2e-3, n_eff=100.0)
    proto = (
        "name: tilt\nversion: 1\noptions: {tolerances: {pose_deg: 0.5}}\n"
        "steps:\n- {kind: static, duration_s: 1, gravity: +z}\n"
    )
    sessions = sessions_frame(protocol_yaml=proto, protocol="tilt", session="tilt",
                              acc_raw_unit="duty_cycle")  # fmt: skip
    out = _axis_stage(segs, sessions, acc_sessions=("tilt",), gyr_sessions=())["coefficients"]
    se = dict(zip(out["parameter"], out["se"], strict=True))
    with_tol = fit_axes(segs, sensor="acc", raw_unit="duty_cycle", full_scale=2.0,
                        pose_tol_deg=0.5)  # fmt: skip
    bare = fit_axes(segs, sensor="acc", raw_unit="duty_cycle", full_scale=2.0)
    for j, fit in enumerate(with_tol.axes):
        a = "xyz"[j]
        assert se[f"S_f_{a}"] == pytest.approx(fit.se_S_f, rel=1e-12)
        assert fit.se_S_f > 1.5 * bare.axes[j].se_S_f, a
