"""Stages fit.acc_triad / fit.gyr_triad on segment tables with known coefficients."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from strapcal.errors import ConfigError
from strapcal.models import ACC_PARAMS, G0, GYR_PARAMS
from strapcal.pipeline.registry import StageContext, get_stage
from strapcal.schemas import COEFFICIENTS, check_frame
from strapcal.stages.triad import (
    EXAMPLES,
    RESIDUALS,
    AccTriadParams,
    GyrTriadParams,
    _example_tables,
    acc_triad,
    gyr_triad,
)

P = np.array([0.01, -0.02, 0.015, 0.04, -0.03, 0.05, 0.01, -0.005, 0.02, 1e-3, -2e-3, 5e-4])
Q = np.array([0.01, 0.02, -0.01, -0.02, 0.005, 0.015, 0.5, -0.8, 1.2, 0.01, -0.02, 0.03])


def _value(frame: pl.DataFrame, method: str, parameter: str) -> float | None:
    row = frame.filter((pl.col("method") == method) & (pl.col("parameter") == parameter))
    return row["value"][0]


def test_registered_with_contracts():
    for name in ("fit.acc_triad", "fit.gyr_triad"):
        spec = get_stage(name)
        assert "coefficients" in spec.outputs and "residuals" in spec.outputs
        assert "strapcal.fit.triad" in spec.modules


def test_acc_stage_recovers_example_truth():
    ctx, params = EXAMPLES["fit.acc_triad"]()
    out = acc_triad(ctx, params)
    check_frame(out["coefficients"], COEFFICIENTS, name="coefficients")
    check_frame(out["residuals"], RESIDUALS, name="residuals")
    assert set(out["coefficients"]["method"]) == {"triad_lm", "paper_one_step"}
    for i, p in enumerate(ACC_PARAMS):
        assert _value(out["coefficients"], "triad_lm", p) == pytest.approx(P[i], abs=1e-9)
    lm = out["residuals"].filter(pl.col("method") == "triad_lm")
    assert lm.height == 18 and lm["after"].abs().max() < 1e-9 < lm["before"].abs().max()


def test_gyr_stage_norm_and_vector_with_acc_triad():
    ctx, params = EXAMPLES["fit.gyr_triad"]()
    out = gyr_triad(ctx, params)
    coeffs = out["coefficients"].filter(pl.col("method") == "triad_lm")
    unobs = set(coeffs.filter(~pl.col("observable"))["parameter"])
    assert unobs == {"phi_xz", "phi_xy", "phi_yx"}  # no accelerometer calibration: norm residual
    # with the accelerometer triad (the example's rate plateaus see gravity along the spin axis)
    acc_ctx, acc_params = EXAMPLES["fit.acc_triad"]()
    acc_coeffs = acc_triad(acc_ctx, acc_params)["coefficients"]
    segs, sessions = _example_tables("rate")
    ctx2 = StageContext(
        unit="imu-1",
        inputs={"segments": segs, "sessions": sessions, "acc_triad": acc_coeffs},
    )
    out2 = gyr_triad(ctx2, GyrTriadParams(methods=("triad_lm",)))
    assert out2["residuals"]["residual_kind"].unique().to_list() == ["vector"]
    for i, p in enumerate(GYR_PARAMS):
        assert _value(out2["coefficients"], "triad_lm", p) == pytest.approx(Q[i], abs=1e-8)


def test_axis_coefficients_convert_raw_duty_cycle():
    segs, sessions = _example_tables("static")
    s_f, b_raw = np.array([0.124, 0.126, 0.125]), np.array([0.49, 0.51, 0.50])
    raw = {}
    for k, a in enumerate("xyz"):
        raw[f"mean_acc_{a}"] = segs[f"mean_acc_{a}"] / G0 * s_f[k] + b_raw[k]  # Eq. (9)
        raw[f"std_acc_{a}"] = segs[f"std_acc_{a}"] / G0 * s_f[k]
    segs = segs.with_columns(**{k: pl.Series(v) for k, v in raw.items()})
    sessions = sessions.with_columns(
        sensor_model=pl.lit("adxl202_adxrs150"), acc_raw_unit=pl.lit("duty_cycle")
    )
    axis = pl.DataFrame(
        {
            "unit": "imu-1",
            "session": "tilt",
            "sensor": "acc",
            "method": "axis_linear",
            "parameter": [f"S_f_{a}" for a in "xyz"] + [f"b_raw_{a}" for a in "xyz"],
            "value": list(s_f) + list(b_raw),
            "se": 0.0,
            "uom": "duty_cycle",
            "observable": True,
            "temp_c": 25.0,
        },
        schema=COEFFICIENTS,
    )
    ctx = StageContext(unit="imu-1", inputs={"segments": segs, "sessions": sessions, "axis": axis})
    out = acc_triad(ctx, AccTriadParams(methods=("triad_lm",)))
    for i, p in enumerate(ACC_PARAMS):
        assert _value(out["coefficients"], "triad_lm", p) == pytest.approx(P[i], abs=1e-8)


def test_absent_sessions_give_empty_outputs():
    ctx, _ = EXAMPLES["fit.acc_triad"]()
    out = acc_triad(ctx, AccTriadParams(sessions=("nope",)))
    assert out["coefficients"].height == 0 and out["residuals"].height == 0
    check_frame(out["coefficients"], COEFFICIENTS, name="coefficients")
    check_frame(out["residuals"], RESIDUALS, name="residuals")


def test_params_are_validated():
    with pytest.raises(ConfigError, match="methods"):
        AccTriadParams(methods=("gauss",))
    with pytest.raises(ConfigError, match="g_local"):
        AccTriadParams(g_local=1.0)
    with pytest.raises(ConfigError, match="latitude"):
        AccTriadParams(latitude_deg=120.0)
    assert AccTriadParams(latitude_deg=45.0).gravity() == pytest.approx(9.80620, abs=1e-5)
    with pytest.raises(ConfigError, match="residual"):
        GyrTriadParams(residual="both")  # type: ignore[arg-type]
