"""Readers: round trips through every format, and the real imucal recordings."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from strapcal.errors import InputError
from strapcal.ingest import (
    FERRARIS_SECTIONS,
    SAMPLE_COLUMNS,
    parse_imu_tk,
    parse_mapping,
    parse_table,
    read_csv,
    read_imu_tk,
    read_imucal,
    read_parquet,
)
from strapcal.models import G0

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "imucal_ferraris_session"
FERRARIS_CSV = DATA / "example_ferraris_session.csv"
FERRARIS_JSON = DATA / "example_ferraris_session_list.json"
ANNOTATED = DATA / "annotated_session.csv"


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(
            f"{path.name} not found: ../shared/data/imucal_ferraris_session/ is only present "
            "beside a development checkout"
        )
    return path


def known_frame(
    n: int = 2000, rate: float = 100.0, *, acc_scale: float = G0, seed: int = 1
) -> pl.DataFrame:
    """A resting unit (z up) with a slow turn about z in the middle; t exactly i / rate."""
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    t = np.arange(n) / rate
    acc = np.column_stack([np.zeros(n), np.zeros(n), np.ones(n)]) * acc_scale
    acc += rng.normal(0.0, 0.002 * acc_scale, size=(n, 3))
    gyr = rng.normal(0.0, 0.05, size=(n, 3))
    gyr[n // 3 : 2 * n // 3, 2] += 30.0
    return pl.DataFrame(
        {
            "t": t,
            **{f"acc_{a}": acc[:, i] for i, a in enumerate("xyz")},
            **{f"gyr_{a}": gyr[:, i] for i, a in enumerate("xyz")},
            "temp_c": 25.0 + 0.001 * np.arange(n),
        }
    )


def expected(frame: pl.DataFrame) -> pl.DataFrame:
    return frame.with_columns(pl.lit(None, pl.Int32).alias("step")).select(list(SAMPLE_COLUMNS))


def test_csv_round_trip_identity_columns(tmp_path: Path) -> None:
    frame = known_frame()
    path = tmp_path / "rec.csv"
    frame.write_csv(path)
    res = read_csv(path, sample_rate_hz=100.0)
    assert res.samples.schema == pl.Schema(SAMPLE_COLUMNS)
    assert res.samples.equals(expected(frame))
    assert res.raw_units == {"acc": "m/s^2", "gyr": "deg/s", "temp": "degC"}
    assert res.sample_rate_hz == 100.0 and res.warnings == ()


def test_parquet_round_trip_with_mapping_and_ms(tmp_path: Path) -> None:
    frame = known_frame()
    names = {
        "t": "time_ms",
        "acc_x": "ax",
        "acc_y": "ay",
        "acc_z": "az",
        "gyr_x": "gx",
        "gyr_y": "gy",
        "gyr_z": "gz",
        "temp_c": "temperature",
    }
    src = frame.with_columns(pl.col("t") * 1000.0 + 5000.0).rename(names)
    path = tmp_path / "rec.parquet"
    src.write_parquet(path)
    res = read_parquet(path, mapping=names, time_unit="ms", sample_rate_hz=100.0)
    got = res.samples
    exp = expected(frame)
    assert got.drop("t").equals(exp.drop("t"))
    np.testing.assert_allclose(got["t"].to_numpy(), exp["t"].to_numpy(), rtol=0, atol=1e-12)
    assert got["t"][0] == 0.0  # shifted to the first sample


def test_csv_sample_index_and_declared_units(tmp_path: Path) -> None:
    frame = known_frame(acc_scale=1.0)  # acc in g
    src = frame.with_columns(pl.int_range(pl.len()).alias("n")).drop("t", "temp_c")
    path = tmp_path / "rec.csv"
    src.write_csv(path)
    res = read_csv(
        path, mapping=parse_mapping("t=n"), time_unit="index", sample_rate_hz=50.0, acc_unit="g"
    )
    np.testing.assert_allclose(
        res.samples["t"].to_numpy(), np.arange(frame.height) / 50.0, rtol=1e-15, atol=0
    )
    assert res.samples["acc_z"].equals(frame["acc_z"])
    assert res.samples["temp_c"].null_count() == frame.height
    assert res.raw_units["acc"] == "g"


def test_parse_table_from_bytes_matches_file_read(tmp_path: Path) -> None:
    frame = known_frame(n=500)
    buf = io.BytesIO()
    frame.write_parquet(buf)
    path = tmp_path / "r.parquet"
    path.write_bytes(buf.getvalue())
    a = parse_table(buf.getvalue(), fmt="parquet", source="r.parquet", sample_rate_hz=100.0)
    b = read_parquet(path, sample_rate_hz=100.0)
    assert a.samples.equals(b.samples)


def test_rate_inferred_when_not_declared(tmp_path: Path) -> None:
    path = tmp_path / "r.csv"
    known_frame(rate=204.8).write_csv(path)
    res = read_csv(path)
    assert res.sample_rate_hz == pytest.approx(204.8, rel=1e-9)
    assert any("no sample rate declared" in w for w in res.warnings)


def _write_xyz(path: Path, t: np.ndarray, v: np.ndarray, sep: str) -> None:
    lines = [sep.join(repr(float(x)) for x in (ti, *vi)) for ti, vi in zip(t, v, strict=True)]
    path.write_text("# t x y z\n" + "\n".join(lines) + "\n")


def test_imu_tk_round_trip_equal_times(tmp_path: Path) -> None:
    frame = known_frame(acc_scale=16384.0).drop("temp_c")
    acc = frame.select("acc_x", "acc_y", "acc_z").to_numpy().round()
    gyr = (frame.select("gyr_x", "gyr_y", "gyr_z").to_numpy() * 131).round()
    t = frame["t"].to_numpy() + 12.5
    _write_xyz(tmp_path / "acc.txt", t, acc, " ")
    _write_xyz(tmp_path / "gyr.txt", t, gyr, ",")
    res = read_imu_tk(tmp_path / "acc.txt", tmp_path / "gyr.txt", sample_rate_hz=100.0)
    np.testing.assert_array_equal(res.samples.select("acc_x", "acc_y", "acc_z").to_numpy(), acc)
    np.testing.assert_array_equal(res.samples.select("gyr_x", "gyr_y", "gyr_z").to_numpy(), gyr)
    np.testing.assert_allclose(res.samples["t"].to_numpy(), t - t[0], atol=1e-12, rtol=0)
    assert res.raw_units["acc"] == "counts" and res.warnings == ()


def test_imu_tk_gyro_interpolated_to_accelerometer_times() -> None:
    rate = 100.0
    ta = np.arange(1000) / rate
    tg = ta[:-5] + 0.003  # shifted gyro clock, ends earlier
    acc = np.tile([0.0, 0.0, 16384.0], (ta.size, 1))
    gyr = np.column_stack([100 * tg, -50 * tg, 7 + 0 * tg])  # linear: interpolation is exact

    def text(t: np.ndarray, v: np.ndarray) -> bytes:
        rows = np.column_stack([t, v])
        return "\n".join(" ".join(repr(float(x)) for x in r) for r in rows).encode()

    # different clocks are refused unless the resampling is asked for
    with pytest.raises(InputError) as err:
        parse_imu_tk(
            text(ta, acc),
            text(tg, gyr),
            acc_source="a.txt",
            gyr_source="g.txt",
            sample_rate_hz=rate,
        )
    msg = str(err.value)
    assert msg.startswith("a.txt and g.txt: the accelerometer and gyro timestamps differ")
    assert "1000 vs 995 samples" in msg and "--interpolate-gyro" in msg and "\n" not in msg
    res = parse_imu_tk(
        text(ta, acc),
        text(tg, gyr),
        acc_source="a.txt",
        gyr_source="g.txt",
        sample_rate_hz=rate,
        interpolate_gyro=True,
    )
    kept = ta[(ta >= tg[0]) & (ta <= tg[-1])]
    assert res.samples.height == kept.size == ta.size - 6
    np.testing.assert_allclose(res.samples["gyr_x"].to_numpy(), 100 * kept, rtol=1e-12)
    np.testing.assert_allclose(res.samples["gyr_y"].to_numpy(), -50 * kept, rtol=1e-12)
    assert any("interpolated" in w for w in res.warnings)
    assert any("6 sample(s) outside" in w for w in res.warnings)


def test_imu_tk_bad_line() -> None:
    good = b"0 1 2 3\n0.01 1 2 3\n"
    with pytest.raises(InputError, match=r"g.txt: data line 2 has 3 values, expected 4"):
        parse_imu_tk(good, b"0 1 2 3\n0.01 1 2\n", acc_source="a.txt", gyr_source="g.txt")


def test_real_imucal_session_sections() -> None:
    res = read_imucal(_need(FERRARIS_CSV), sections=_need(FERRARIS_JSON), sample_rate_hz=102.4)
    s = res.samples
    assert s.height == 10_376
    assert s["t"][1] == pytest.approx(1 / 102.4)
    assert res.raw_units["acc"] == "m/s^2" and res.raw_units["gyr"] == "deg/s"
    sec = res.sections
    assert sec is not None and sec.height == 9
    documented = {
        "x_p": (540, 1271),
        "x_a": (1620, 2361),
        "y_p": (2814, 3298),
        "y_a": (3740, 4152),
        "z_p": (4522, 4975),
        "z_a": (5376, 5983),
        "x_rot": (6770, 7093),
        "y_rot": (8081, 8405),
        "z_rot": (9205, 9512),
    }
    for row in sec.iter_rows(named=True):
        assert documented[row["label"]] == (row["start"], row["end"])
        assert row["step"] == FERRARIS_SECTIONS.index(row["label"])
        a, b = row["start"], row["end"]
        block = s["step"][a:b]
        assert block.null_count() == 0 and (block == row["step"]).all()
    inside = sum(b - a for a, b in documented.values())
    assert s["step"].null_count() == s.height - inside
    # x_p: +x points up -> acc_x about +g
    xp = s[540:1271]
    assert xp["acc_x"].mean() == pytest.approx(G0, rel=0.06)


def test_real_imucal_declared_rate_check() -> None:
    _need(FERRARIS_CSV)
    with pytest.raises(InputError) as err:
        read_imucal(FERRARIS_CSV, sections=FERRARIS_JSON, sample_rate_hz=204.8)
    msg = str(err.value)
    assert "declared 204.8 Hz" in msg and "102.2 Hz" in msg and "sample_rate_hz" in msg
    assert "179.6 deg" in msg


def test_real_annotated_session() -> None:
    res = read_imucal(_need(ANNOTATED), sample_rate_hz=204.8)
    s = res.samples
    assert s.height == 9414
    assert res.raw_units["acc"] == "counts"
    np.testing.assert_allclose(np.diff(s["t"].to_numpy()), 1 / 204.8, rtol=1e-9)
    sec = res.sections
    assert sec is not None and sec["label"].to_list() == list(FERRARIS_SECTIONS)
    raw = pl.read_csv(ANNOTATED)
    for row in sec.iter_rows(named=True):
        assert row["end"] - row["start"] == raw.filter(pl.col("part") == row["label"]).height
    # rows come back ordered by the sample index, values untouched
    first = raw.sort("samples").row(0, named=True)
    assert s.row(0, named=True)["acc_x"] == first["acc_x"]
