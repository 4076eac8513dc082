"""Segment detection on the real Ferraris recording of the imucal project (102.4 Hz, SI units)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from strapcal.protocols.loader import get
from strapcal.schemas import SEGMENTS, check_frame
from strapcal.segment import SegmentParams, detect_segments
from strapcal.sensors import get_sensor_model

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "imucal_ferraris_session"
FS = 102.4
POSES = ["x_p", "x_a", "y_p", "y_a", "z_p", "z_a"]
ROTATIONS = ["x_rot", "y_rot", "z_rot"]


@pytest.fixture(scope="module")
def recording() -> tuple[pl.DataFrame, dict[str, dict[str, int]], pl.DataFrame]:
    csv = DATA / "example_ferraris_session.csv"
    if not csv.exists():
        pytest.skip(
            "Ferraris recording not found: ../shared/data/imucal_ferraris_session is only present "
            "beside a development checkout"
        )
    raw = pl.read_csv(csv)
    sections = json.loads((DATA / "example_ferraris_session_list.json").read_text())
    samples = raw.select(
        pl.lit("imucal").alias("unit"),
        pl.lit("ferraris").alias("session"),
        (pl.col("n_samples").cast(pl.Float64) / FS).alias("t"),
        *[pl.col(f"acc_{a}").cast(pl.Float64) for a in "xyz"],
        *[pl.col(f"gyr_{a}").cast(pl.Float64) for a in "xyz"],
        pl.lit(None, dtype=pl.Float64).alias("temp_c"),
    )
    res = detect_segments(
        samples,
        protocol=get("ferraris"),
        sample_rate_hz=FS,
        sensor_model=get_sensor_model("si"),
        acc_raw_unit="m/s^2",
        gyr_raw_unit="deg/s",
        params=SegmentParams(),
    )
    return samples, sections, res.segments


def test_contract(recording) -> None:
    check_frame(recording[2], SEGMENTS, name="segments")


def test_six_static_poses_contain_the_annotations_and_end_at_the_motion(recording) -> None:
    """What is asserted, precisely.

    The annotated sections are conservative: some start more than 1 s after the unit came to
    rest. So, for each pose, (1) the accepted static segment matched to it contains the
    annotated section, and (2) each of its ends lies within 0.5 s of where the unit really
    starts/stops moving, defined independently of the detector as the first sample beyond the
    annotated section at which the gyro magnitude departs from its rest value by more than
    5 deg/s (the rest noise is 0.06 deg/s per axis); and never beyond it (no motion leaks in).
    """
    samples, sections, seg = recording
    gyr = samples.select([f"gyr_{a}" for a in "xyz"]).to_numpy()
    static = seg.filter((pl.col("kind") == "static") & pl.col("rejected").is_null())
    assert sorted(static["label"].to_list()) == sorted(POSES)
    for label in POSES:
        row = static.filter(pl.col("label") == label).row(0, named=True)
        a0, a1 = sections[label]["start"], sections[label]["end"]
        assert row["i_start"] <= a0 and a1 <= row["i_end"], label
        rest = gyr[a0:a1].mean(axis=0)
        moving = np.linalg.norm(gyr - rest, axis=1) > 5.0
        after = a1 + int(np.argmax(moving[a1:]))
        before = a0 - 1 - int(np.argmax(moving[:a0][::-1]))
        assert 0 <= after - row["i_end"] <= 0.5 * FS, (label, after, row["i_end"])
        assert 0 <= row["i_start"] - (before + 1) <= 0.5 * FS, (label, before, row["i_start"])
        mean = np.array([row[f"mean_acc_{a}"] for a in "xyz"])
        g = np.array([row[f"cmd_g{a}"] for a in "xyz"])
        assert np.degrees(np.arccos(mean @ g / np.linalg.norm(mean))) < 10.0
        assert 0.2 * row["n"] < row["n_eff_acc"] <= row["n"]


def test_three_rotations_found_with_their_angle(recording) -> None:
    samples, sections, seg = recording
    gyr = samples.select([f"gyr_{a}" for a in "xyz"]).to_numpy()
    # independent of the detector: the gyro's rest rate (mean over the annotated static poses)
    # taken off, integrated over the annotated section of the turn (which starts and ends at rest)
    rest = np.mean([gyr[sections[p]["start"] : sections[p]["end"]].mean(axis=0) for p in POSES], 0)
    rots = seg.filter((pl.col("kind") == "rotation") & pl.col("rejected").is_null())
    assert rots["label"].to_list() == ROTATIONS
    for row in rots.iter_rows(named=True):
        a0, a1 = sections[row["label"]]["start"], sections[row["label"]]["end"]
        overlap = min(a1, row["i_end"]) - max(a0, row["i_start"])
        assert overlap >= 0.9 * (a1 - a0)
        assert row["rot_axis"] == row["label"][0]
        turned = (gyr[a0:a1] - rest).sum(axis=0) / FS
        got = [row[f"rot_angle_{a}_deg"] for a in "xyz"]
        np.testing.assert_allclose(got, turned, atol=0.5)  # 0.5 deg: 0.14 % of the turn
        assert row["rot_angle_deg"] == got["xyz".index(row["rot_axis"])]
        assert abs(row["rot_angle_deg"] + 360.0) < 15.0  # the nominal gyro is a few % off
        assert row["cmd_angle_deg"] == -360.0
    # the other motions are the turns between poses, and stay unmatched
    others = seg.filter((pl.col("kind") == "rotation") & pl.col("rejected").is_not_null())
    assert set(others["rejected"].to_list()) == {"unmatched"}
