"""Segment detection on hand-held recordings as users make them: free pose counts, short poses
held with hand tremor, raw counts with no sensor model (signed and unsigned), declared rails."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from scipy.signal import butter, sosfiltfilt

from strapcal import protocols
from strapcal.errors import ConfigError
from strapcal.models import G0
from strapcal.segment import SegmentParams, detect_segments
from strapcal.sensors import get_sensor_model
from strapcal.sim import draw_unit, get_preset, simulate_session

FS = 100.0
MPU = get_sensor_model("mpu6050")
LSB_G, LSB_DPS = 16384.0, 131.0  # the consumer preset's nominal counts per g and per deg/s
# a user's unit: unsigned 16-bit counts, ~414 counts per m/s^2 and ~4777 counts per rad/s
USER_ACC, USER_GYR, USER_OFFSET = 414.0, 4777.0, 32768.0
FERRARIS = (
    Path(__file__).resolve().parents[1].parent / "shared" / "data" / "imucal_ferraris_session"
)


def free_yaml(rest_s: float, holds: list[float], moves: list[float], *, free: bool = True) -> str:
    opts = "{free_poses: true, min_static_s: 1}" if free else "{min_static_s: 1}"
    steps = [f"- {{kind: static, duration_s: {rest_s}, label: initial rest}}"]
    for k, (h, m) in enumerate(zip(holds, moves, strict=True)):
        steps.append(f"- {{kind: rotation, duration_s: {m}, label: 'move {k + 1}'}}")
        steps.append(f"- {{kind: static, duration_s: {h}, label: 'pose {k + 1}'}}")
    return f"name: hh\nversion: 1\noptions: {opts}\nsteps:\n" + "\n".join(steps) + "\n"


def _band(rng: np.random.Generator, n: int, lo: float, hi: float, rms: float) -> np.ndarray:
    sos = butter(2, [lo, hi], btype="band", fs=FS, output="sos")
    x = sosfiltfilt(sos, rng.standard_normal((n + 400, 3)), axis=0)[200:-200]
    return x / x.std(axis=0) * rms


def with_tremor(samples: pl.DataFrame, start: int, seed: int) -> pl.DataFrame:
    """The hand holding the unit from sample ``start`` on (after the initial rest on a table).

    Physiological tremor of 0.5 deg/s rms per axis at 6-12 Hz plus a 0.2 deg/s sway at
    0.3-2 Hz, the gravity tilt that this wobble causes, and 0.02 m/s^2 of linear acceleration at
    2-12 Hz, added in the consumer preset's nominal counts (rounded, clipped at the rails).
    """
    rng = np.random.default_rng(seed)
    n = samples.height - start
    w = _band(rng, n, 6.0, 12.0, 0.5) + _band(rng, n, 0.3, 2.0, 0.2)  # deg/s
    tilt = np.cumsum(np.radians(w), axis=0) / FS
    tilt -= tilt.mean(axis=0)
    acc = samples.select("acc_x", "acc_y", "acc_z").to_numpy().astype(float)
    d_acc = -np.cross(tilt, acc[start:]) + _band(rng, n, 2.0, 12.0, 0.02) / G0 * LSB_G
    cols = []
    for j, a in enumerate("xyz"):
        ca = acc[:, j].copy()
        ca[start:] += d_acc[:, j]
        cg = samples[f"gyr_{a}"].to_numpy().astype(float).copy()
        cg[start:] += w[:, j] * LSB_DPS
        cols += [
            pl.Series(f"acc_{a}", np.clip(np.round(ca), -32768, 32767)),
            pl.Series(f"gyr_{a}", np.clip(np.round(cg), -32768, 32767)),
        ]
    return samples.with_columns(cols)


def handheld(holds, moves, *, rest_s=5.0, seed=1, tremor=True, free=True):
    """A simulated consumer-MEMS hand-held session (raw counts, 100 Hz) and its truth."""
    proto = protocols.parse(free_yaml(rest_s, holds, moves, free=free), source="<hh>")
    unit = draw_unit(get_preset("consumer_mems"), unit="hh-1", seed=seed)
    sim = simulate_session(unit, proto, session="hh", seed=seed, sample_rate_hz=FS)
    samples = sim.samples.with_columns(pl.lit("hh-1").alias("unit"), pl.lit("hh").alias("session"))
    if tremor:
        samples = with_tremor(samples, int(sim.segments["i_end"][0]), seed)
    return samples, sim, proto


def detect(samples, protocol, *, model=MPU, units=("counts", "counts"), **kw):
    return detect_segments(
        samples,
        protocol=protocol,
        sample_rate_hz=FS,
        sensor_model=model,
        acc_raw_unit=units[0],
        gyr_raw_unit=units[1],
        params=SegmentParams(**kw),
    )


def accepted(frame: pl.DataFrame, kind: str = "static") -> pl.DataFrame:
    return frame.filter((pl.col("kind") == kind) & pl.col("rejected").is_null()).sort("i_start")


HOLDS = [2.0, 3.0, 4.0, 2.0, 2.5, 3.5, 2.0, 4.0, 3.0]


@pytest.mark.parametrize("model", [MPU, None], ids=["mpu6050", "no_sensor_model"])
def test_nine_short_poses_held_with_tremor_give_all_ten_static_intervals(model) -> None:
    samples, sim, proto = handheld(HOLDS, [2.0] * 9, seed=5)
    res = detect(samples, proto, model=model)
    st = res.segments.filter(pl.col("kind") == "static")
    ok = accepted(res.segments)
    assert ok.height == 10 == st.height  # the rest and nine poses, none split, none rejected
    assert ok["label"].to_list() == ["initial rest"] + [f"pose {k}" for k in range(1, 10)]
    truth = sim.segments.filter(pl.col("kind") == "static").sort("i_start")
    # each interval lies in its pose (at most 0.15 s into a slew's first, slowest tenth of a
    # degree) and keeps most of it
    for row, tr in zip(ok.iter_rows(named=True), truth.iter_rows(named=True), strict=True):
        assert row["i_start"] >= tr["i_start"] - 15 and row["i_end"] <= tr["i_end"] + 15
        assert row["n"] >= 0.6 * tr["n"]
    # and reads the pose's true gravity direction (raw means less the unit's true zero-g reading;
    # within the unit's misalignments and the tremor's tilt)
    mean = ok.select("mean_acc_x", "mean_acc_y", "mean_acc_z").to_numpy()
    mean = (mean - np.asarray(sim.unit_truth.acc_braw)) / np.asarray(sim.unit_truth.acc_sf)
    grav = truth.select("grav_x", "grav_y", "grav_z").to_numpy()
    cos = np.sum(mean * grav, axis=1) / np.linalg.norm(mean, axis=1) / np.linalg.norm(grav, axis=1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 1.5
    assert res.threshold_source == "robust+held"  # the tremor set the gyro's still level
    moves = accepted(res.segments, "rotation")
    assert moves["label"].to_list() == [f"move {k}" for k in range(1, 10)]


def test_free_protocol_takes_every_pose_and_marks_no_duplicate() -> None:
    n = 20
    samples, _, fixed = handheld([3.0] * n, [2.0] * n, seed=2, tremor=False, free=False)
    free = protocols.get("handheld")  # 12 nominal poses
    res = detect(samples, free)
    ok = accepted(res.segments)
    assert ok.height == n + 1
    assert ok["label"].to_list() == ["initial rest"] + [f"pose {k}" for k in range(1, n + 1)]
    pose_steps = [k for k, s in enumerate(free.steps) if s.kind == "static"]
    assert ok["step"].to_list() == pose_steps + [pose_steps[-1]] * (n + 1 - len(pose_steps))
    assert "duplicate" not in res.segments["rejected"].to_list()
    assert accepted(res.segments, "rotation").height == n
    # a fixed 12-pose schedule takes 13 of the 21 stills and rejects the rest as duplicates
    twelve = protocols.parse(free_yaml(5.0, [3.0] * 12, [2.0] * 12, free=False), source="<12>")
    res12 = detect(samples, twelve)
    assert accepted(res12.segments).height == 13
    assert res12.segments["rejected"].to_list().count("duplicate") >= 1
    assert fixed.free_poses is False


def _variant(samples: pl.DataFrame, kind: str) -> pl.DataFrame:
    """The same motion as SI values, signed user counts or unsigned user counts."""
    a = samples.select("acc_x", "acc_y", "acc_z").to_numpy().astype(float) / LSB_G * G0
    w = samples.select("gyr_x", "gyr_y", "gyr_z").to_numpy().astype(float) / LSB_DPS
    if kind == "si":
        acc, gyr = a, w
    else:
        off = USER_OFFSET if kind == "unsigned" else 0.0
        acc, gyr = np.round(off + a * USER_ACC), np.round(off + np.radians(w) * USER_GYR)
    return samples.with_columns(
        *[pl.Series(f"acc_{c}", acc[:, j]) for j, c in enumerate("xyz")],
        *[pl.Series(f"gyr_{c}", gyr[:, j]) for j, c in enumerate("xyz")],
    )


def test_same_static_intervals_as_si_signed_and_unsigned_counts_without_a_sensor_model() -> None:
    rng = np.random.default_rng(3)
    holds = list(rng.uniform(2.0, 5.0, 15).round(1))
    samples, sim, proto = handheld(holds, list(rng.uniform(2.0, 4.0, 15).round(1)), rest_s=20.0)
    out = {}
    for kind, units in (
        ("si", ("m/s^2", "deg/s")),
        ("signed", ("counts", "counts")),
        ("unsigned", ("counts", "counts")),
    ):
        res = detect(_variant(samples, kind), proto, model=None, units=units)
        out[kind] = (res, accepted(res.segments).select("i_start", "i_end").to_numpy())
    si, signed, unsigned = (out[k][1] for k in ("si", "signed", "unsigned"))
    assert si.shape == (16, 2)
    assert signed.shape == unsigned.shape == si.shape
    assert np.abs(signed - si).max() <= 2 and np.abs(unsigned - si).max() <= 2
    res_si, res_u = out["si"][0], out["unsigned"][0]
    assert (res_si.acc_conversion, res_si.gyr_conversion) == ("raw_unit", "raw_unit")
    assert (res_u.acc_conversion, res_u.gyr_conversion) == ("data", "data")
    assert res_u.gyr_scale is None
    # the data-derived centre and radius against the simulated unit's true zero-g reading and
    # scale factor (counts of the consumer preset carried into user counts)
    truth = sim.unit_truth
    per_g = USER_ACC * G0 / LSB_G
    true_off = USER_OFFSET + np.asarray(truth.acc_braw) * per_g
    true_scale = np.asarray(truth.acc_sf) * per_g
    assert np.abs(np.asarray(res_u.acc_offset) - true_off).max() < 0.02 * USER_ACC * G0
    np.testing.assert_allclose(res_u.acc_scale, true_scale, rtol=0.03)
    true_gyr = USER_OFFSET + np.radians(np.asarray(truth.gyr_braw) / LSB_DPS) * USER_GYR
    np.testing.assert_allclose(res_u.gyr_offset, true_gyr, atol=np.radians(1.5) * USER_GYR)


def test_a_rotation_at_the_declared_gyro_rails_is_saturated_and_never_guessed() -> None:
    # 0.4 s free turns of 100-180 deg: the minimum-jerk peak rate passes the +-250 deg/s rails
    samples, sim, proto = handheld([3.0] * 6, [0.4] * 6, seed=4, tremor=False)
    gyr = samples.select("gyr_x", "gyr_y", "gyr_z").to_numpy()
    at_rail = np.any((gyr <= MPU.gyr.rail_low) | (gyr >= MPU.gyr.rail_high), axis=1)
    assert at_rail.any()
    res = detect(samples, proto)
    rot = res.segments.filter(pl.col("kind") == "rotation")
    clipped = [bool(at_rail[r["i_start"] : r["i_end"]].any()) for r in rot.iter_rows(named=True)]
    assert any(clipped)
    assert rot["saturated"].to_list() == clipped
    assert [r == "saturated" for r in rot["rejected"].to_list()] == clipped
    assert accepted(res.segments).height == 7  # the poses around them are fine
    # with no sensor model no rails are declared: nothing is saturated
    free = detect(samples, proto, model=None)
    assert not free.segments["saturated"].any()
    assert "saturated" not in free.segments["rejected"].to_list()


def test_for_protocol_scales_window_margin_and_minimum_to_the_shortest_step() -> None:
    p = SegmentParams.for_protocol(protocols.get("eighteen_position"))  # 1 s poses
    assert (p.window_s, p.margin_s, p.min_static_s) == pytest.approx((0.2, 0.1, 0.3))
    assert SegmentParams.for_protocol(protocols.get("ferraris")) == SegmentParams()
    kept = SegmentParams.for_protocol(protocols.get("eighteen_position"), window_s=0.3)
    assert kept.window_s == 0.3 and kept.margin_s == pytest.approx(0.1)
    with pytest.raises(ConfigError, match="unknown field 'windows'"):
        SegmentParams.for_protocol(protocols.get("handheld"), windows=0.3)
    # poses of 0.6 s: the defaults trim them below their minimum, the scaled settings keep them
    text = "name: quick\nversion: 1\nsteps:\n" + "".join(
        f"- {{kind: static, duration_s: 0.6, gravity: '{g}'}}\n"
        for g in ("+z", "-x", "+y", "-z", "+x", "-y")
    )
    quick = protocols.parse(text, source="<quick>")
    unit = draw_unit(get_preset("paper"), unit="sim-0001", seed=7)
    sim = simulate_session(unit, quick, session="q", seed=7, sample_rate_hz=200.0)
    kw = dict(
        protocol=quick,
        sample_rate_hz=200.0,
        sensor_model=get_sensor_model(sim.meta.sensor_model),
        acc_raw_unit=sim.meta.raw_units["acc"],
        gyr_raw_unit=sim.meta.raw_units["gyr"],
    )
    default = detect_segments(sim.samples, params=SegmentParams(), **kw)
    scaled = detect_segments(sim.samples, params=SegmentParams.for_protocol(quick), **kw)
    assert accepted(default.segments).height < 6
    assert accepted(scaled.segments)["step"].to_list() == list(range(6))


@pytest.fixture(scope="module")
def ferraris_recording() -> tuple[pl.DataFrame, dict[str, dict[str, int]]]:
    csv = FERRARIS / "example_ferraris_session.csv"
    if not csv.exists():
        pytest.skip(
            "Ferraris recording not found: ../shared/data/imucal_ferraris_session is only present "
            "beside a development checkout"
        )
    fs = 102.4
    samples = pl.read_csv(csv).select(
        pl.lit("imucal").alias("unit"),
        pl.lit("ferraris").alias("session"),
        (pl.col("n_samples").cast(pl.Float64) / fs).alias("t"),
        *[pl.col(f"acc_{a}").cast(pl.Float64) for a in "xyz"],
        *[pl.col(f"gyr_{a}").cast(pl.Float64) for a in "xyz"],
        pl.lit(None, dtype=pl.Float64).alias("temp_c"),
    )
    sections = json.loads((FERRARIS / "example_ferraris_session_list.json").read_text())
    return samples, sections


def test_real_recording_gives_the_same_stills_as_unsigned_counts_with_no_sensor_model(
    ferraris_recording,
) -> None:
    samples, sections = ferraris_recording
    counts = _variant(
        samples.with_columns(
            *[pl.col(f"acc_{a}") / G0 * LSB_G for a in "xyz"],
            *[pl.col(f"gyr_{a}") * LSB_DPS for a in "xyz"],
        ),
        "unsigned",
    )
    for name in ("ferraris", "handheld"):
        proto = protocols.get(name)
        kw = dict(protocol=proto, sample_rate_hz=102.4, params=SegmentParams())
        si = detect_segments(
            samples,
            sensor_model=get_sensor_model("si"),
            acc_raw_unit="m/s^2",
            gyr_raw_unit="deg/s",
            **kw,
        )
        raw = detect_segments(
            counts, sensor_model=None, acc_raw_unit="counts", gyr_raw_unit="counts", **kw
        )
        a = accepted(si.segments).select("i_start", "i_end", "label")
        b = accepted(raw.segments).select("i_start", "i_end", "label")
        assert a["label"].to_list() == b["label"].to_list()
        diff = a.select("i_start", "i_end").to_numpy() - b.select("i_start", "i_end").to_numpy()
        assert np.abs(diff).max() <= 2, name
        # the device's own conversion is about 1 g = 9.81 m/s^2 = 4060 counts: found from data
        assert raw.acc_conversion == "data"
        assert raw.acc_scale == pytest.approx((USER_ACC * G0,) * 3, rel=0.02)
    # the free protocol: the six annotated poses inside its poses, nothing a duplicate
    poses = accepted(raw.segments)
    for label in ("x_p", "x_a", "y_p", "y_a", "z_p", "z_a"):
        s0, s1 = sections[label]["start"], sections[label]["end"]
        assert poses.filter((pl.col("i_start") <= s0) & (pl.col("i_end") >= s1)).height == 1
    assert poses["label"][0] == "initial rest"
    assert "duplicate" not in raw.segments["rejected"].to_list()
