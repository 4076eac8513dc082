"""Applying calibrations: simulate -> calibrate -> apply round trip, unit refusal, the CLI."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from strapcal.apply import apply_calibration
from strapcal.calfile import calibration_from_results, dumps_calibration, read_calibration
from strapcal.calibration.conversion import Conversion
from strapcal.calibration.site import Site
from strapcal.cli import app
from strapcal.errors import InputError
from strapcal.fit.ferraris import fit_ferraris
from strapcal.models import G0, acc_inverse, gyr_inverse

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_ferraris import P_ACC, Q_GYR, simulate  # noqa: E402

SCALE_A, SCALE_G = 16384.0, 131.0


def _counts_session(seed: int) -> tuple[pl.DataFrame, dict[str, tuple[int, int]], float]:
    acc, gyr, sections, fs = simulate(seed)
    df = pl.DataFrame(
        {
            "t": np.arange(len(acc)) / fs,
            **{f"acc_{c}": acc[:, i] / G0 * SCALE_A for i, c in enumerate("xyz")},
            **{f"gyr_{c}": gyr[:, i] * SCALE_G for i, c in enumerate("xyz")},
        }
    )
    return df, sections, fs


def _calibrate(df: pl.DataFrame, sections: dict[str, tuple[int, int]], fs: float):  # type: ignore[no-untyped-def]
    a = df.select(["acc_x", "acc_y", "acc_z"]).to_numpy()  # raw counts
    g = df.select(["gyr_x", "gyr_y", "gyr_z"]).to_numpy()
    fit = fit_ferraris(acc=a, gyr=g, sections=sections, sample_rate_hz=fs, g_local=9.81,
                       acc_scale=(SCALE_A,) * 3, gyr_scale=(SCALE_G,) * 3)  # fmt: skip
    from strapcal.stages.calibration import result_from_coefficients

    coef = fit.to_coefficients(unit="u1", session="s1")
    results = [
        result_from_coefficients(
            coef.filter(pl.col("sensor") == s), sensor=s,
            conversion=Conversion.of(s, offset=0.0, scale=sc, raw_unit="counts", source="test"),
        )
        for s, sc in (("acc", SCALE_A), ("gyr", SCALE_G))
    ]  # fmt: skip
    return calibration_from_results(
        results, unit="u1", sensor_model="mpu6050", site=Site(9.81, "test"),
        sessions={"acc": "s1", "gyr": "s1"},
    )  # fmt: skip


def test_round_trip_within_uncertainty() -> None:
    df, sections, fs = _counts_session(11)
    cal = _calibrate(df, sections, fs)
    # fresh noise-free test points through the true sensor model
    rng = np.random.default_rng(np.random.SeedSequence(12))
    f_true = rng.normal(size=(200, 3))
    f_true *= 9.81 / np.linalg.norm(f_true, axis=1, keepdims=True)
    w_true = rng.normal(scale=100.0, size=(200, 3))
    raw = pl.DataFrame(
        {
            **{
                f"acc_{c}": acc_inverse(P_ACC, f_true)[:, i] / G0 * SCALE_A
                for i, c in enumerate("xyz")
            },
            **{f"gyr_{c}": gyr_inverse(Q_GYR, w_true)[:, i] * SCALE_G for i, c in enumerate("xyz")},
        }
    )
    out = apply_calibration(
        cal, raw, acc_raw_unit="counts", gyr_raw_unit="counts", sensor_model="mpu6050"
    )
    err_a = out.select(["acc_x", "acc_y", "acc_z"]).to_numpy() - f_true
    err_g = out.select(["gyr_x", "gyr_y", "gyr_z"]).to_numpy() - w_true
    # bias se (0.02 m/s^2 noise, 300 samples per pose, six poses) is ~5e-4; scale/angle errors add
    se_b = np.array([cal.acc.se[f"b_{c}"] for c in "xyz"])
    assert np.all(np.abs(err_a.mean(axis=0)) < 4 * se_b + 2e-3)
    assert np.sqrt(np.mean(err_a**2)) < 0.01
    assert np.sqrt(np.mean(err_g**2)) < 0.3  # < 0.3 % of 100 deg/s


def test_refuses_mismatched_units_and_sensor() -> None:
    df, sections, fs = _counts_session(13)
    cal = _calibrate(df, sections, fs)
    with pytest.raises(
        InputError, match="raw unit 'm/s\\^2' does not match the calibration's 'counts'"
    ):
        apply_calibration(cal, df, acc_raw_unit="m/s^2", gyr_raw_unit="counts")
    with pytest.raises(InputError, match="sensor model 'mpu6050', the samples are 'si'"):
        apply_calibration(cal, df, acc_raw_unit="counts", gyr_raw_unit="counts", sensor_model="si")


def test_cli_apply_export_import(tmp_path: Path) -> None:
    df, sections, fs = _counts_session(14)
    cal = _calibrate(df, sections, fs)
    (tmp_path / "cal.json").write_text(dumps_calibration(cal))
    df.write_parquet(tmp_path / "raw.parquet")
    runner = CliRunner()
    res = runner.invoke(app, ["apply", str(tmp_path / "cal.json"), str(tmp_path / "raw.parquet"),
                              "-o", str(tmp_path / "out.parquet"), "--acc-unit", "counts",
                              "--gyr-unit", "counts", "--unit", "u1"])  # fmt: skip
    assert res.exit_code == 0, res.output
    out = pl.read_parquet(tmp_path / "out.parquet")
    x0, x1 = sections["z_p"]
    assert abs(out["acc_z"][x0:x1].mean() - 9.81) < 0.01  # type: ignore[operator]
    res = runner.invoke(app, ["apply", str(tmp_path / "cal.json"), str(tmp_path / "raw.parquet"),
                              "-o", str(tmp_path / "bad.parquet"), "--acc-unit", "V", "--gyr-unit", "counts",
                              "--unit", "u1"])  # fmt: skip
    assert res.exit_code != 0 and not (tmp_path / "bad.parquet").exists()
    res = runner.invoke(
        app,
        [
            "export",
            str(tmp_path / "cal.json"),
            "--format",
            "imucal",
            "-o",
            str(tmp_path / "imu.json"),
        ],
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["import-cal", str(tmp_path / "imu.json"), "--unit", "u1", "--session", "s1",
                              "--sensor-model", "mpu6050", "-o", str(tmp_path / "back.yaml")])  # fmt: skip
    assert res.exit_code == 0, res.output
    back = read_calibration(tmp_path / "back.yaml")
    a = apply_calibration(back, df, acc_raw_unit="counts", gyr_raw_unit="counts")
    np.testing.assert_allclose(a["acc_z"].to_numpy(), out["acc_z"].to_numpy(), atol=1e-9)
    res = runner.invoke(
        app,
        [
            "export",
            str(tmp_path / "cal.json"),
            "--format",
            "kalibr",
            "-o",
            str(tmp_path / "imu.yaml"),
        ],
    )
    assert res.exit_code != 0  # --rate is required


def test_api_apply_reads_a_calibration_file(tmp_path: Path) -> None:
    from strapcal import api

    df, sections, fs = _counts_session(17)
    cal = _calibrate(df, sections, fs)
    path = tmp_path / "cal.json"
    path.write_text(dumps_calibration(cal, fmt="json"))
    direct = apply_calibration(cal, df, acc_raw_unit="counts", gyr_raw_unit="counts")
    via_api = api.apply(
        path, df, acc_raw_unit="counts", gyr_raw_unit="counts", sensor_model="mpu6050"
    )
    assert via_api.equals(direct)
