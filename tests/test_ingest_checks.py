"""Bad input: every check refuses (or warns) with the numbers in a one-line message."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from strapcal.errors import InputError
from strapcal.ingest import parse_table, read_csv, read_parquet
from strapcal.ingest.checks import check_rotation_rate, rest_acc_norm
from strapcal.ingest.readers import model_options
from strapcal.models import G0
from strapcal.sensors import get_sensor_model
from test_ingest_readers import known_frame


def _csv(frame: pl.DataFrame, tmp_path: Path, name: str = "rec.csv") -> Path:
    path = tmp_path / name
    frame.write_csv(path)
    return path


def _one_line(err: pytest.ExceptionInfo[InputError]) -> str:
    msg = str(err.value)
    assert "\n" not in msg
    return msg


def test_missing_column_named_with_available(tmp_path: Path) -> None:
    path = _csv(known_frame().drop("gyr_y"), tmp_path)
    with pytest.raises(InputError) as err:
        read_csv(path, sample_rate_hz=100.0)
    msg = _one_line(err)
    assert msg.startswith(f"{path}: missing column(s) 'gyr_y'")
    assert "'gyr_x'" in msg and "'temp_c'" in msg and "--mapping" in msg


def test_missing_mapped_column(tmp_path: Path) -> None:
    path = _csv(known_frame(), tmp_path)
    with pytest.raises(InputError, match="missing column\\(s\\) 'time_ms'"):
        read_csv(path, mapping={"t": "time_ms"}, sample_rate_hz=100.0)


def test_extra_column_refused_or_reported(tmp_path: Path) -> None:
    path = _csv(known_frame().with_columns(pl.lit(1.0).alias("mag_x")), tmp_path)
    with pytest.raises(InputError) as err:
        read_csv(path, sample_rate_hz=100.0)
    assert "extra column(s) 'mag_x'" in _one_line(err)
    res = read_csv(path, sample_rate_hz=100.0, allow_extra=True)
    assert res.warnings == (f"{path}: ignored extra column(s) mag_x",)
    assert "mag_x" not in res.samples.columns


def test_unknown_mapping_target(tmp_path: Path) -> None:
    path = _csv(known_frame(), tmp_path)
    with pytest.raises(InputError, match="mapping target 'accx' is not a samples column"):
        read_csv(path, mapping={"accx": "acc_x"}, sample_rate_hz=100.0)


def test_acc_in_g_declared_as_si(tmp_path: Path) -> None:
    path = _csv(known_frame(acc_scale=1.0), tmp_path)
    with pytest.raises(InputError) as err:
        read_csv(path, sample_rate_hz=100.0, acc_unit="m/s^2")
    msg = _one_line(err)
    assert "median |acc| at rest is 1" in msg
    assert "looks like g, not m/s^2" in msg
    assert read_csv(path, sample_rate_hz=100.0, acc_unit="g").raw_units["acc"] == "g"


def test_si_declared_as_g_and_counts(tmp_path: Path) -> None:
    path = _csv(known_frame(acc_scale=G0), tmp_path)
    with pytest.raises(InputError, match="looks like m/s\\^2, not g"):
        read_csv(path, sample_rate_hz=100.0, acc_unit="g")
    path = _csv(known_frame(acc_scale=4096.0), tmp_path, "c.csv")
    with pytest.raises(InputError, match="looks like counts at 4096 LSB/g, not m/s\\^2"):
        read_csv(path, sample_rate_hz=100.0)


def test_rest_norm_uses_quiet_stretch() -> None:
    rng = np.random.default_rng(np.random.SeedSequence(3))
    acc = np.tile([0.0, 0.0, 1.0], (4000, 1)) + rng.normal(0, 0.001, (4000, 3))
    acc[:3000] += rng.normal(0, 2.0, (3000, 3))  # shaking for 3/4 of the recording
    assert rest_acc_norm(acc, window=25) == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize(("kind", "where"), [("duplicated", 700), ("decreasing", 1200)])
def test_non_monotonic_time(tmp_path: Path, kind: str, where: int) -> None:
    frame = known_frame()
    t = frame["t"].to_numpy().copy()
    t[where] = t[where - 1] if kind == "duplicated" else t[where - 1] - 0.5
    path = _csv(frame.with_columns(pl.Series("t", t)), tmp_path)
    with pytest.raises(InputError) as err:
        read_csv(path, sample_rate_hz=100.0)
    msg = _one_line(err)
    assert f"{kind} at row {where}" in msg
    assert f"t={t[where]:.9g} s after t={t[where - 1]:.9g} s at row {where - 1}" in msg


def test_declared_rate_off(tmp_path: Path) -> None:
    path = _csv(known_frame(rate=102.4), tmp_path)
    with pytest.raises(InputError) as err:
        read_csv(path, sample_rate_hz=204.8)
    assert (
        "declared 204.8 Hz but timestamps give 102.4 Hz (median dt 9.766 ms); "
        "fix sample_rate_hz in session.yaml"
    ) in _one_line(err)
    # within 1 %: accepted; beyond: refused
    assert read_csv(path, sample_rate_hz=102.4 * 1.009).sample_rate_hz == pytest.approx(103.3216)
    with pytest.raises(InputError, match="declared 103.5"):
        read_csv(path, sample_rate_hz=103.5)
    assert read_csv(path, sample_rate_hz=204.8, check_rate=False).sample_rate_hz == 204.8


def test_nan_rows(tmp_path: Path) -> None:
    frame = known_frame()
    acc_y = frame["acc_y"].to_numpy().copy()
    gyr_z = frame["gyr_z"].to_numpy().copy()
    acc_y[[17, 40]] = np.nan
    gyr_z[900] = np.inf
    path = tmp_path / "r.parquet"
    frame.with_columns(pl.Series("acc_y", acc_y), pl.Series("gyr_z", gyr_z)).write_parquet(path)
    with pytest.raises(InputError) as err:
        read_parquet(path, sample_rate_hz=100.0)
    msg = _one_line(err)
    assert "3 row(s) with NaN, inf or missing values, first at row 17 (acc_y=nan)" in msg


def test_missing_cell_in_csv(tmp_path: Path) -> None:
    path = _csv(known_frame(n=300), tmp_path)
    lines = path.read_text().splitlines()
    cells = lines[5].split(",")
    cells[2] = ""
    lines[5] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(
        InputError, match="1 row\\(s\\) with NaN, inf or missing values, first at row 4"
    ):
        read_csv(path, sample_rate_hz=100.0)


def test_empty_files(tmp_path: Path) -> None:
    empty = tmp_path / "empty.csv"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty.csv: the file is empty"):
        read_csv(empty)
    header = tmp_path / "header.csv"
    known_frame(n=0 + 10).head(0).write_csv(header)
    with pytest.raises(InputError, match="header.csv: no samples"):
        read_csv(header)
    with pytest.raises(InputError, match="x.parquet: the file is empty"):
        parse_table(b"", fmt="parquet", source="x.parquet")


def test_truncated_parquet(tmp_path: Path) -> None:
    buf = io.BytesIO()
    known_frame().write_parquet(buf)
    data = buf.getvalue()
    path = tmp_path / "cut.parquet"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as err:
        read_parquet(path, sample_rate_hz=100.0)
    msg = _one_line(err)
    assert msg.startswith(f"{path}: not a readable Parquet (truncated or corrupt?) file")


def test_rails_warning_only_against_declared_rails(tmp_path: Path) -> None:
    frame = known_frame(acc_scale=16384.0)
    acc_x = frame["acc_x"].to_numpy().round()
    acc_x[100:112] = 32767.0
    frame = frame.with_columns(pl.Series("acc_x", acc_x))
    path = _csv(frame, tmp_path)
    opts = model_options(get_sensor_model("mpu6050"))
    assert opts == {"rails": {"acc": (-32768.0, 32767.0), "gyr": (-32768.0, 32767.0)},
                    "unit_check": ((0.0, 0.0, 0.0), 16384.0)}  # fmt: skip
    res = read_csv(path, sample_rate_hz=100.0, acc_unit="counts", gyr_unit="counts", **opts)
    assert res.warnings == (f"{path}: samples at the rails (saturated) per channel: acc_x: 12",)
    # counts with no model declared: no rails are guessed, so nothing is "saturated"
    res = read_csv(path, sample_rate_hz=100.0, acc_unit="counts", gyr_unit="counts")
    assert res.warnings == ()
    # a declared converter width gives the rails of the counts groups
    opts = model_options(None, raw_units={"acc": "counts", "gyr": "counts"}, bits=16, signed=True)
    res = read_csv(path, sample_rate_hz=100.0, acc_unit="counts", gyr_unit="counts", **opts)
    assert res.warnings == (f"{path}: samples at the rails (saturated) per channel: acc_x: 12",)


def test_rotation_check_numbers() -> None:
    rate = 100.0
    gyr = np.zeros((1000, 3))
    gyr[100:460, 1] = -100.0  # 360 samples * 100 deg/s / 100 Hz = 360 deg
    secs = [("y_rot", 100, 460)]
    assert check_rotation_rate(
        gyr, sections=secs, declared_hz=rate, gyr_unit="deg/s", source="s"
    ) == pytest.approx(360.0)
    with pytest.raises(InputError, match="integrate to 180.0 deg .* imply 100 Hz"):
        check_rotation_rate(gyr, sections=secs, declared_hz=200.0, gyr_unit="deg/s", source="s")
    assert (
        check_rotation_rate(gyr, sections=secs, declared_hz=rate, gyr_unit="counts", source="s")
        is None
    )
