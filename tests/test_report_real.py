"""The certificate's noise section on a real recording (imucal's Ferraris session)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from strapcal.report import ReportParams, allan_deviation, render_unit_report
from strapcal.schemas import SAMPLES, SEGMENTS, SESSIONS

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "imucal_ferraris_session"
RATE = 102.4
STATIC = ("x_p", "x_a", "y_p", "y_a", "z_p", "z_a")


@pytest.fixture(scope="module")
def session() -> tuple[pl.DataFrame, dict[str, dict[str, int]]]:
    csv = DATA / "example_ferraris_session.csv"
    if not csv.exists():
        pytest.skip(
            "real recording not found: ../shared/data/imucal_ferraris_session/ is only present "
            "beside a development checkout"
        )
    sections = json.loads((DATA / "example_ferraris_session_list.json").read_text())
    return pl.read_csv(csv), sections


def _oadev_direct(y: np.ndarray, m: int) -> float:
    """Overlapping Allan deviation of rate samples, straight from its definition."""
    x = np.concatenate([[0.0], np.cumsum(y)])  # integrated rate (phase), in samples
    d = x[2 * m :] - 2 * x[m:-m] + x[: -2 * m]
    return float(np.sqrt(np.mean(d**2) / (2.0 * m**2)))


def test_allan_deviation_of_a_real_static_pose_matches_its_definition(
    session: tuple[pl.DataFrame, dict[str, dict[str, int]]],
) -> None:
    frame, sections = session
    sec = sections["x_a"]
    y = frame["gyr_x"].to_numpy()[sec["start"] : sec["end"]]
    r = allan_deviation(channel="gyr_x", values=y, rate_hz=RATE, gyro=True)
    assert r.taus[0] == pytest.approx(1.0 / RATE)
    for k in range(4):
        m = 2**k
        assert r.adev[k] == pytest.approx(_oadev_direct(y, m), rel=1e-9)
    # the random walk is sigma(tau) sqrt(tau) on the white-noise part, which on this sensor
    # starts at 2 samples (successive samples anticorrelate: at tau0 the curve lies 15-35 %
    # below the line). Against the median of that line over 2..16 samples, from the definition,
    # on every axis of every static pose: each within 6 %, and on average within 2 % (so a
    # scale error of a few percent either way fails)
    ratios = []
    for name, part in sections.items():
        if name.endswith("_rot"):
            continue  # a turn, not white noise
        for ch in ("gyr_x", "gyr_y", "gyr_z"):
            yy = frame[ch].to_numpy()[part["start"] : part["end"]]
            rr = allan_deviation(channel=ch, values=yy, rate_hz=RATE, gyro=True)
            line = [_oadev_direct(yy, m) * np.sqrt(m / RATE) for m in (2, 4, 8, 16)]
            ratios.append(rr.random_walk / 60.0 / float(np.median(line)))
    assert len(ratios) == 18
    assert max(abs(q - 1.0) for q in ratios) < 0.06, ratios
    assert abs(float(np.mean(ratios)) - 1.0) < 0.02, np.mean(ratios)


def test_certificate_of_the_real_recording_without_fits(
    session: tuple[pl.DataFrame, dict[str, dict[str, int]]],
) -> None:
    frame, sections = session
    n = frame.height
    t = np.arange(n) / RATE
    samples = pl.DataFrame(
        {
            "unit": "imucal-example",
            "session": "ferraris",
            "t": t,
            **{c: frame[c].cast(pl.Float64) for c in ("acc_x", "acc_y", "acc_z")},
            **{c: frame[c].cast(pl.Float64) for c in ("gyr_x", "gyr_y", "gyr_z")},
            "temp_c": pl.Series([None] * n, dtype=pl.Float64),
            "step": pl.Series([None] * n, dtype=pl.Int32),
        }
    ).cast(SAMPLES)  # type: ignore[arg-type]
    rows = []
    for j, (name, sec) in enumerate(sorted(sections.items(), key=lambda kv: kv[1]["start"])):
        i0, i1 = sec["start"], sec["end"]
        part = frame.slice(i0, i1 - i0)
        rows.append(
            {
                "unit": "imucal-example",
                "session": "ferraris",
                "segment_id": j,
                "kind": "static" if name in STATIC else "rotation",
                "t_start": float(t[i0]),
                "t_end": float(t[i1 - 1]),
                "i_start": i0,
                "i_end": i1,
                "n": i1 - i0,
                **{f"mean_{c}": float(part[c].mean()) for c in samples.columns[3:9]},  # type: ignore[arg-type]
                **{f"std_{c}": float(part[c].std()) for c in samples.columns[3:9]},  # type: ignore[arg-type]
                "rejected": None,
            }
        )
    segments = (
        pl.DataFrame(rows)
        .with_columns([pl.lit(None).alias(c) for c in SEGMENTS if c not in rows[0]])
        .select(list(SEGMENTS))
        .cast(SEGMENTS)
    )  # type: ignore[arg-type]
    sessions = pl.DataFrame(
        [
            {
                "unit": "imucal-example",
                "session": "ferraris",
                "date": "2020-01-01",
                "sensor_model": "si",
                "acc_raw_unit": "m/s^2",
                "gyr_raw_unit": "deg/s",
                "sample_rate_hz": RATE,
                "protocol": "ferraris",
                "protocol_yaml": "",
                "temperature_setpoint_c": None,
                "operator": None,
                "notes": "imucal example data",
                "source_hash": "0" * 64,
            }
        ],
        schema=SESSIONS,
    )
    doc = render_unit_report(
        unit="imucal-example",
        inputs={"sessions": sessions, "segments": segments, "samples": samples},
        params=ReportParams(),
    )
    text = doc.decode()
    assert 'id="verdict">FAIL<' in text  # no fits were given
    longest = max(STATIC, key=lambda k: sections[k]["end"] - sections[k]["start"])
    sec = sections[longest]
    assert f"{sec['end'] - sec['start']} samples" in text
    for ch in ("gyr_x", "acc_z"):
        y = frame[ch].to_numpy()[sec["start"] : sec["end"]]
        r = allan_deviation(channel=ch, values=y, rate_hz=RATE, gyro=ch.startswith("gyr"))
        assert f'<td class="ax">{ch}</td><td class="num" title="' in text
        assert f"{r.random_walk:.4g} " in text
    assert "nominal si" in text  # the conversion the session declares (its sensor model)
    assert (
        "No temperature model: no temperature model is part of this pipeline (the recording" in text
    )
