"""Segment detection and protocol matching on synthetic recordings with known truth."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from strapcal.errors import ConfigError, FitError, InputError
from strapcal.fit.axis import fit_axes
from strapcal.models import G0
from strapcal.pipeline.registry import StageContext, get_stage
from strapcal.protocols.loader import get, parse
from strapcal.schemas import SEGMENTS, check_frame
from strapcal.segment import SegmentParams, detect_segments
from strapcal.sensors import get_sensor_model
from test_segment_signals import (
    AXIS,
    SIX_POSE,
    SIX_POSE_GRAVITY,
    build,
    samples_frame,
    sessions_frame,
)

FS = 200.0
SI = get_sensor_model("si")
PAPER = get_sensor_model("adxl202_adxrs150")


def static_yaml(gravity: list[str], *, name: str = "poses", options: str = "") -> str:
    steps = "".join(f"- {{kind: static, duration_s: 3, gravity: '{g}'}}\n" for g in gravity)
    return f"name: {name}\nversion: 1\n{options}steps:\n{steps}"


def detect(samples, protocol, *, model=SI, acc_unit="m/s^2", gyr_unit="deg/s", **kw):
    return detect_segments(
        samples,
        protocol=protocol,
        sample_rate_hz=FS,
        sensor_model=model,
        acc_raw_unit=acc_unit,
        gyr_raw_unit=gyr_unit,
        params=SegmentParams(**kw),
    )


SIX = parse(static_yaml(SIX_POSE_GRAVITY), source="<test>")


def accepted(frame: pl.DataFrame, kind: str = "static") -> pl.DataFrame:
    return frame.filter((pl.col("kind") == kind) & pl.col("rejected").is_null()).sort("i_start")


def test_static_segments_line_up_with_truth_and_match_steps() -> None:
    rec = build(SIX_POSE, fs=FS)
    res = detect(samples_frame(rec), SIX)
    check_frame(res.segments, SEGMENTS, name="segments")
    st = accepted(res.segments)
    assert st.height == 6
    params = SegmentParams()
    margin, win = params.margin_s * FS, params.window_s * FS
    for k, ((h0, h1), row) in enumerate(zip(rec.holds, st.iter_rows(named=True), strict=True)):
        assert row["step"] == k
        # nothing of the slews leaks in: the segment lies inside the still interval, trimmed
        assert row["i_start"] >= h0 + margin - 1 and row["i_end"] <= h1 - margin + 1
        # and it covers the still interval up to about half a window beyond the margin
        assert row["i_start"] <= h0 + margin + win and row["i_end"] >= h1 - margin - win
        g = np.array([row["cmd_gx"], row["cmd_gy"], row["cmd_gz"]])
        assert np.allclose(g, rec.holds_g[k], atol=1e-12)
        mean = np.array([row[f"mean_acc_{a}"] for a in "xyz"]) / G0
        assert np.linalg.norm(mean - rec.holds_g[k]) < 0.01


def test_rotations_found_with_integrated_angle() -> None:
    rec = build(SIX_POSE, fs=FS)
    res = detect(samples_frame(rec, gyr_sigma_dps=0.2), SIX)
    rots = res.segments.filter(pl.col("kind") == "rotation").sort("i_start")
    assert rots.height == len(rec.turns)
    for (i0, i1, ax, ang), row in zip(rec.turns, rots.iter_rows(named=True), strict=True):
        assert row["rot_axis"] == ax
        assert abs(row["rot_angle_deg"] - ang) < 1.0
        assert row["i_start"] <= i0 + 1 and row["i_end"] >= i1 - 1  # spans the whole motion
        assert row["rejected"] == "unmatched"  # the schedule has no rotation steps


def test_rotation_steps_matched_by_commanded_angle() -> None:
    items = [
        ("hold", 3.0),
        ("turn", "z", -360.0, 3.0),
        ("hold", 3.0),
        ("turn", "y", 90.0, 1.5),
        ("hold", 3.0),
        ("turn", "x", -360.0, 3.0),
        ("hold", 3.0),
    ]
    text = (
        "name: rots\nversion: 1\nsteps:\n"
        "- {kind: static, duration_s: 3, gravity: +z}\n"
        "- {kind: rotation, duration_s: 3, rate_axis: +z, angle_deg: -360}\n"
        "- {kind: rotation, duration_s: 3, rate_axis: +x, angle_deg: -360}\n"
    )
    res = detect(samples_frame(build(items, fs=FS)), parse(text, source="<t>"))
    rots = res.segments.filter(pl.col("kind") == "rotation").sort("i_start")
    assert rots["step"].to_list() == [1, None, 2]
    assert rots["rejected"].to_list() == [None, "unmatched", None]
    assert rots["cmd_angle_deg"].to_list() == [-360.0, None, -360.0]


def test_rate_plateaus_found_and_matched() -> None:
    rates = [-150.0, -120.0, -60.0, -30.0, 0.0, 30.0, 90.0, 150.0]
    items = [("hold", 2.0)] + [("spin", "x", r, 2.0) for r in rates] + [("spin", "x", 0.0, 2.0)]
    rec = build(items, fs=FS, g0=(1.0, 0.0, 0.0))
    text = "name: rt\nversion: 1\nsteps:\n" + "".join(
        f"- {{kind: rate, duration_s: 2, rate_axis: +x, rate_dps: {r}, gravity: +x}}\n"
        for r in rates
    )
    proto = parse(text, source="<t>")
    # the paper's unit: volts with a -0.24 V (about -19 deg/s) bias against the nominal 2.5 V
    samp = samples_frame(
        rec,
        acc_scale=0.125,
        acc_offset=0.5,
        gyr_scale=0.0125,
        gyr_offset=2.26,
        gyr_sigma_dps=0.2,
    )
    res = detect(samp, proto, model=PAPER, acc_unit="duty_cycle", gyr_unit="V")
    seg = res.segments
    got = seg.filter(pl.col("cmd_wx").is_not_null() & pl.col("rejected").is_null()).sort("i_start")
    assert got["cmd_wx"].to_list() == rates
    # non-zero rates are rate plateaus; the zero-rate step is a still segment
    assert got.filter(pl.col("cmd_wx") != 0)["kind"].unique().to_list() == ["rate"]
    assert got.filter(pl.col("cmd_wx") == 0)["kind"].to_list() == ["static"]
    truth = [s for s in rec.spins if s[2][0] != 0]
    rate_rows = got.filter(pl.col("kind") == "rate")
    for (i0, i1, _), row in zip(truth, rate_rows.iter_rows(named=True), strict=True):
        assert i0 <= row["i_start"] and row["i_end"] <= i1
    # the plateau means give the volts per deg/s back
    volts = rate_rows["mean_gyr_x"].to_numpy()
    slope = np.polyfit(rate_rows["cmd_wx"].to_numpy(), volts, 1)[0]
    assert slope == pytest.approx(0.0125, rel=2e-3)


@pytest.mark.parametrize("how", ["repeat", "longer_holds"])
def test_threshold_stable_when_recording_is_4x_longer(how: str) -> None:
    base = build(SIX_POSE, fs=FS)
    if how == "repeat":
        long_items = SIX_POSE + [("turn", "y", 90.0, 1.5)] + SIX_POSE * 3
    else:
        long_items = [(i[0], i[1] * 4) if i[0] == "hold" else i for i in SIX_POSE]
    long_rec = build(long_items, fs=FS)
    r1 = detect(samples_frame(base, seed=3), SIX)
    r4 = detect(samples_frame(long_rec, seed=4), SIX)
    assert r4.acc_threshold_g == pytest.approx(r1.acc_threshold_g, rel=0.1)
    assert r4.gyr_threshold_dps == pytest.approx(r1.gyr_threshold_dps, rel=0.1)
    # and it sits a few noise standard deviations above the triad's rest noise
    sigma_rss = 0.003 * np.sqrt(3)
    assert sigma_rss < r1.acc_threshold_g < 4 * sigma_rss


def test_thresholds_mean_the_same_in_duty_cycle_and_si() -> None:
    rec = build(SIX_POSE, fs=FS)
    si = detect(samples_frame(rec, seed=5), SIX)
    duty = detect(
        samples_frame(
            rec, seed=5, acc_scale=0.125, acc_offset=0.5, gyr_scale=0.0125, gyr_offset=2.5
        ),
        SIX,
        model=PAPER,
        acc_unit="duty_cycle",
        gyr_unit="V",
    )
    assert duty.acc_threshold_g == pytest.approx(si.acc_threshold_g, rel=1e-6)
    cols = ["kind", "i_start", "i_end", "step", "rejected"]
    assert duty.segments.select(cols).equals(si.segments.select(cols))


def test_unknown_sensor_model_derives_scale_from_data() -> None:
    rec = build(SIX_POSE, fs=FS)
    counts = samples_frame(rec, acc_scale=4096.0, gyr_scale=16.4)
    res = detect(counts, SIX, model=None, acc_unit="counts", gyr_unit="counts")
    assert res.acc_scale == pytest.approx((4096.0,) * 3, rel=0.01)
    assert res.acc_conversion == "data" and res.gyr_conversion == "data"
    assert accepted(res.segments)["step"].to_list() == list(range(6))


def test_missing_and_extra_segments_are_tolerated() -> None:
    # recording: +z, -x, (extra +z), +x ... but the schedule also expects -y, +y, -z, +x2
    items = [
        ("hold", 3.0),
        ("turn", "y", 90.0, 1.5),  # -x
        ("hold", 3.0),
        ("turn", "y", -90.0, 1.5),  # back to +z: not in the schedule
        ("hold", 3.0),
        ("turn", "y", -90.0, 1.5),  # +x
        ("hold", 3.0),
        ("turn", "x", -90.0, 1.5),  # +x stays, turn about x keeps gravity
        ("turn", "z", 180.0, 2.0),  # -x
        ("hold", 3.0),
    ]
    proto = parse(static_yaml(["+z", "-x", "+x", "-y", "-x"]), source="<t>")
    res = detect(samples_frame(build(items, fs=FS)), proto)
    st = res.segments.filter(pl.col("kind") == "static").sort("i_start")
    assert st["step"].to_list() == [0, 1, None, 2, 4]  # step 3 (-y) missing
    assert st["rejected"].to_list() == [None, None, "unmatched", None, None]


def test_duplicate_pose_is_rejected_as_duplicate() -> None:
    items = [
        ("hold", 3.0),
        ("turn", "z", 30.0, 1.0),  # a twist about the vertical keeps gravity: same pose again
        ("hold", 2.0),
        ("turn", "y", 90.0, 1.5),
        ("hold", 3.0),
    ]
    proto = parse(static_yaml(["+z", "-x"]), source="<t>")
    res = detect(samples_frame(build(items, fs=FS)), proto)
    st = res.segments.filter(pl.col("kind") == "static").sort("i_start")
    assert st["rejected"].to_list() == [None, "duplicate", None]
    assert st["step"].to_list() == [0, None, 1]  # the longer still wins the step


def test_too_short_saturated_and_moving_reasons() -> None:
    items = [
        ("hold", 3.0),  # -z
        ("turn", "y", -90.0, 1.5),
        ("hold", 0.9),  # -x: too short after trimming
        ("turn", "y", 180.0, 2.0),
        ("hold", 3.0),  # +x: saturates (see the rail below)
        ("turn", "y", -90.0, 1.5),
        ("hold", 3.0),  # -z with a slow creep
    ]
    rec = build(items, fs=FS, g0=(0.0, 0.0, -1.0))
    assert np.allclose(rec.holds_g[2], [1.0, 0.0, 0.0]) and np.allclose(rec.holds_g[3], [0, 0, -1])
    # slow creep in the last hold: a 10 deg tilt over 3 s, too slow for the 0.4 s window
    i0, i1 = rec.holds[-1]
    creep = np.radians(10.0) * np.linspace(0, 1, i1 - i0)
    rec.acc_g[i0:i1] = np.stack([np.sin(creep), np.zeros_like(creep), -np.cos(creep)], axis=1)
    samp = samples_frame(
        rec,
        acc_scale=0.125,
        acc_offset=0.5,
        gyr_scale=0.0125,
        gyr_offset=2.5,
        acc_clip=(0.0, 0.62),  # +1 g on x reads 0.625: clipped at the rail
    )
    model = get_sensor_model("adxl202_adxrs150")
    rail_model = type(model)(
        **{**model.__dict__, "acc": type(model.acc)("duty_cycle", 0.5, 0.125, 0.0, 0.62)}
    )
    proto = parse(static_yaml(["-z", "-x", "+x", "-z"]), source="<t>")
    res = detect(samp, proto, model=rail_model, acc_unit="duty_cycle", gyr_unit="V")
    st = res.segments.filter(pl.col("kind") == "static").sort("i_start")
    assert st["rejected"].to_list() == [None, "too_short", "saturated", "moving"]
    assert st["saturated"].to_list() == [False, False, True, False]


def test_recording_without_static_segment_gives_no_accepted_rows_and_fit_fails() -> None:
    rng = np.random.default_rng(2)
    n = int(20 * FS)
    t = np.arange(n) / FS
    rec = build([("hold", 20.0)], fs=FS)
    ang = np.cumsum(rng.standard_normal(n)) * 0.01 + 2.0 * np.sin(2 * np.pi * 0.7 * t)
    rec.acc_g = np.stack([np.sin(ang), np.zeros(n), np.cos(ang)], axis=1)
    rec.gyr_dps = np.stack([np.zeros(n), np.degrees(np.gradient(ang, t)), np.zeros(n)], axis=1)
    res = detect(samples_frame(rec), SIX)
    assert accepted(res.segments).height == 0
    with pytest.raises(FitError, match="no accepted static"):
        fit_axes(res.segments, sensor="acc", raw_unit="m/s^2", full_scale=16.0)


def test_saturated_only_rows_all_rejected_with_reason() -> None:
    rec = build(SIX_POSE, fs=FS)
    samp = samples_frame(rec, acc_scale=0.125, acc_offset=0.5, gyr_scale=0.0125, gyr_offset=2.5)
    samp = samp.with_columns(pl.lit(1.0).alias("acc_y"))  # y stuck at the upper rail
    res = detect(samp, SIX, model=PAPER, acc_unit="duty_cycle", gyr_unit="V")
    st = res.segments.filter(pl.col("kind") == "static")
    assert st.height >= 6
    assert set(st["rejected"].to_list()) == {"saturated"}
    with pytest.raises(FitError, match=rf"\b{st.height} segments rejected"):
        fit_axes(
            res.segments.filter(pl.col("kind") == "static"),
            sensor="acc",
            raw_unit="duty_cycle",
            full_scale=2.0,
        )


def test_bad_input_raises_input_error() -> None:
    samp = samples_frame(build(SIX_POSE, fs=FS))
    with pytest.raises(InputError, match="missing columns"):
        detect(samp.drop("gyr_y"), SIX)
    with pytest.raises(InputError, match="strictly increasing"):
        detect(samp.with_columns(pl.lit(0.0).alias("t")), SIX)
    with pytest.raises(InputError, match="non-finite"):
        detect(samp.with_columns(pl.lit(float("nan")).alias("acc_x")), SIX)
    with pytest.raises(InputError, match="fewer than two detection windows"):
        detect(samp.head(50), SIX)
    with pytest.raises(InputError, match="sensor model 'si' outputs 'm/s\\^2'"):
        detect(samp, SIX, acc_unit="counts")


def test_params_validated() -> None:
    with pytest.raises(ConfigError, match="window_s"):
        SegmentParams(window_s=0)
    with pytest.raises(ConfigError, match="acc_threshold_g"):
        SegmentParams(threshold="fixed")
    with pytest.raises(ConfigError, match="threshold must be"):
        SegmentParams(threshold="magic")  # type: ignore[arg-type]


def test_initial_rest_threshold_from_the_protocol() -> None:
    items = [("hold", 5.0), ("turn", "y", 90.0, 1.5), ("hold", 3.0)]
    text = static_yaml(["+z", "-x"], options="options: {initial_rest_s: 5}\n")
    proto = parse(text, source="<t>")
    res = detect(samples_frame(build(items, fs=FS)), proto)
    assert res.threshold_source == "initial_rest"
    robust = detect(samples_frame(build(items, fs=FS)), proto, threshold="robust")
    assert res.acc_threshold_g == pytest.approx(robust.acc_threshold_g, rel=0.15)
    assert accepted(res.segments)["step"].to_list() == [0, 1]


def test_stage_runs_per_session_and_matches_contract() -> None:
    rec = build(SIX_POSE, fs=FS)
    s1 = samples_frame(rec, session="a")
    s2 = samples_frame(rec, seed=9, session="b")
    sessions = pl.concat(
        [
            sessions_frame(protocol_yaml=static_yaml(SIX_POSE_GRAVITY), session="a"),
            sessions_frame(protocol_yaml=None, protocol="none", session="b"),
        ]
    )
    spec = get_stage("segment.detect")
    ctx = StageContext(unit="u1", inputs={"samples": pl.concat([s1, s2]), "sessions": sessions})
    out = spec.func(ctx, SegmentParams())["segments"]
    check_frame(out, SEGMENTS, name="segment.detect.segments")
    a = out.filter(pl.col("session") == "a")
    b = out.filter(pl.col("session") == "b")
    assert accepted(a)["step"].to_list() == list(range(6))
    assert b.height > 0 and set(b["rejected"].to_list()) == {"unmatched"}


def test_stage_rejects_samples_without_session_metadata() -> None:
    samp = samples_frame(build(SIX_POSE, fs=FS), session="orphan")
    sessions = sessions_frame(protocol_yaml=None)
    ctx = StageContext(unit="u1", inputs={"samples": samp, "sessions": sessions})
    with pytest.raises(InputError, match="orphan"):
        get_stage("segment.detect").func(ctx, SegmentParams())


def test_stage_examples_run() -> None:
    from strapcal.stages import segment

    for name, make in segment.EXAMPLES.items():
        ctx, params = make()
        out = get_stage(name).func(ctx, params)
        check_frame(out["segments"], SEGMENTS, name=name)
        assert accepted(out["segments"])["step"].to_list() == [0, 1, 2]


def test_shipped_ferraris_protocol_on_synthetic_recording() -> None:
    # +x up first, as the Ferraris schedule: x_p, x_a, y_p, y_a, z_p, z_a, then three -360 turns
    items = [
        ("hold", 3.0),
        ("turn", "y", 180.0, 2.0),  # -x
        ("hold", 3.0),
        ("turn", "z", 90.0, 1.5),  # +y
        ("hold", 3.0),
        ("turn", "x", 180.0, 2.0),  # -y
        ("hold", 3.0),
        ("turn", "x", 90.0, 1.5),  # +z
        ("hold", 3.0),
        ("turn", "x", 180.0, 2.0),  # -z
        ("hold", 3.0),
        ("turn", "y", 90.0, 1.5),  # +x
        ("hold", 2.0),
        ("turn", "x", -360.0, 3.0),
        ("hold", 2.0),
        ("turn", "z", -90.0, 1.5),  # +y
        ("hold", 2.0),
        ("turn", "y", -360.0, 3.0),
        ("hold", 2.0),
        ("turn", "x", -90.0, 1.5),  # +z
        ("hold", 2.0),
        ("turn", "z", -360.0, 3.0),
        ("hold", 2.0),
    ]
    rec = build(items, fs=FS, g0=(1.0, 0.0, 0.0))
    g = np.array(rec.holds_g)
    assert np.allclose(g[:6], [AXIS["x"], -AXIS["x"], AXIS["y"], -AXIS["y"], AXIS["z"], -AXIS["z"]])
    res = detect(samples_frame(rec), get("ferraris"))
    ok = res.segments.filter(pl.col("rejected").is_null()).sort("i_start")
    assert ok["label"].to_list() == [
        "x_p",
        "x_a",
        "y_p",
        "y_a",
        "z_p",
        "z_a",
        "x_rot",
        "y_rot",
        "z_rot",
    ]
    rot = ok.filter(pl.col("kind") == "rotation")
    assert np.allclose(rot["rot_angle_deg"].to_numpy(), -360.0, atol=1.5)


@pytest.mark.parametrize(
    ("preset", "protocol"),
    [
        ("paper", "ferraris"),
        ("paper", "handheld"),
        ("paper", "eighteen_position"),
        ("paper", "paper_rate_table"),
        ("consumer_mems", "ferraris"),
    ],
)
def test_simulated_sessions_every_step_found_inside_its_true_interval(
    preset: str, protocol: str
) -> None:
    from strapcal.sim import draw_unit, get_preset, simulate_session

    unit = draw_unit(get_preset(preset), unit="sim-0001", seed=7)
    proto = get(protocol)
    sim = simulate_session(unit, proto, session="s", seed=7)
    meta = sim.meta
    res = detect_segments(
        sim.samples.with_columns(pl.lit("sim-0001").alias("unit"), pl.lit("s").alias("session")),
        protocol=proto,
        sample_rate_hz=meta.sample_rate_hz,
        sensor_model=get_sensor_model(meta.sensor_model),
        acc_raw_unit=meta.raw_units["acc"],
        gyr_raw_unit=meta.raw_units["gyr"],
        params=SegmentParams(),
    )
    seg = res.segments
    matched = seg.filter(pl.col("step").is_not_null())
    assert sorted(matched["step"].to_list()) == list(range(len(proto.steps)))
    # a matched step is only ever rejected because the fast hand turn hit the gyro's rails
    assert set(matched["rejected"].drop_nulls().to_list()) <= {"saturated"}
    assert (matched.filter(pl.col("rejected").is_not_null())["kind"] == "rotation").all()
    truth = sim.segments.select("step", "i_start", "i_end", "angle_deg")
    j = matched.join(truth, on="step", suffix="_true")
    still = j.filter(pl.col("kind") != "rotation")
    assert (still["i_start"] >= still["i_start_true"]).all()
    assert (still["i_end"] <= still["i_end_true"]).all()
    rot = j.filter(pl.col("kind") == "rotation")
    if rot.height:
        # the integrated angle (a single-axis turn: the norm of the angle vector) agrees with the
        # simulated turn up to the nominal conversion's scale error (a few % for the paper unit)
        vec = rot.select("rot_angle_x_deg", "rot_angle_y_deg", "rot_angle_z_deg").to_numpy()
        ang = np.abs(rot["angle_deg"].to_numpy())
        err = np.abs(np.linalg.norm(vec, axis=1) - ang)
        assert np.all(err < 0.08 * ang + 3.0)


def _gravity_label(g: np.ndarray) -> str:
    return "".join(f"{'+' if g[j] > 0 else '-'}{a}" for j, a in enumerate("xyz") if abs(g[j]) > 0.3)


def _circles_off_nominal():
    """15 poses 45 deg apart around the xz and yz circles, read 0.35 g off nominal on x and y."""
    items: list = [("hold", 2.0)]
    for ax in ("y", "x"):
        for _ in range(7):
            items += [("turn", ax, 45.0, 1.0), ("hold", 2.0)]
        items.append(("turn", ax, 45.0, 1.0))  # back to +z
    rec = build(items[:-1], fs=FS)
    samples = samples_frame(rec, seed=4).with_columns(
        pl.col("acc_x") - 0.35 * G0, pl.col("acc_y") - 0.35 * G0, pl.col("acc_z") + 0.05 * G0
    )
    return rec, samples, [_gravity_label(g) for g in rec.holds_g]


def test_poses_matched_when_the_nominal_offset_is_a_third_of_a_g_off() -> None:
    # as the reference paper's ADXL202 against the nominal 0.5 duty cycle, several nominal
    # directions lie beyond gravity_tol_deg from the commanded gravity while a neighbouring pose
    # (45 deg away) is nearly as close: the per-axis correction from the matched poses must still
    # give every pose its own step
    rec, samples, labels = _circles_off_nominal()
    assert len(labels) == 15 and len(set(labels)) == 14  # -z is held twice
    nominal = samples.select("acc_x", "acc_y", "acc_z").to_numpy() / G0
    worst = max(
        float(np.degrees(np.arccos(np.clip(g @ (m / np.linalg.norm(m)), -1, 1))))
        for (h0, h1), g in zip(rec.holds, rec.holds_g, strict=True)
        for m in [nominal[h0:h1].mean(axis=0)]
    )
    assert worst > SegmentParams().gravity_tol_deg + 3.0  # the case is one the nominal misses
    res = detect(samples, parse(static_yaml(labels), source="<t>"))
    st = res.segments.filter(pl.col("kind") == "static").sort("i_start")
    assert st["rejected"].to_list() == [None] * 15
    assert st["step"].to_list() == list(range(15))


def test_correction_leaves_a_pose_held_wrongly_unmatched() -> None:
    # the correction is fitted from the poses that match; it cannot make a pose held in the wrong
    # orientation fit its step: hold 2 (-x) where the schedule asks -y
    _, samples, labels = _circles_off_nominal()
    assert labels[2] == "-x"
    wrong = [*labels[:2], "-y", *labels[3:]]
    res = detect(samples, parse(static_yaml(wrong), source="<t>"))
    st = res.segments.filter(pl.col("kind") == "static").sort("i_start")
    assert st["step"].to_list() == [0, 1, None, *range(3, 15)]
    assert st["rejected"].to_list() == [None, None, "unmatched", *[None] * 12]
