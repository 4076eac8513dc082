"""Stages fit.acc_triad / fit.gyr_triad on segment tables with known coefficients."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from strapcal.errors import ConfigError, FitError
from strapcal.models import ACC_PARAMS, G0, GYR_PARAMS
from strapcal.pipeline.registry import StageContext, get_stage
from strapcal.schemas import COEFFICIENTS, check_frame
from strapcal.sensors import get_sensor_model
from strapcal.stages._common import (
    converted_means,
    example_sessions,
    example_tables,
    select_sessions,
    session_conversion,
    session_means,
    usable_segments,
)
from strapcal.stages.triad import (
    EXAMPLES,
    RESIDUALS,
    AccTriadParams,
    GyrTriadParams,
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
    segs, sessions = example_tables("rate")
    ctx2 = StageContext(
        unit="imu-1",
        inputs={"segments": segs, "sessions": sessions, "acc_triad": acc_coeffs},
    )
    out2 = gyr_triad(ctx2, GyrTriadParams(methods=("triad_lm",)))
    assert out2["residuals"]["residual_kind"].unique().to_list() == ["vector"]
    for i, p in enumerate(GYR_PARAMS):
        assert _value(out2["coefficients"], "triad_lm", p) == pytest.approx(Q[i], abs=1e-8)


def test_axis_coefficients_convert_raw_duty_cycle():
    segs, sessions = example_tables("static")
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


def _axis_rows(session: str, s_f: list[float], b_raw: list[float]) -> pl.DataFrame:
    return pl.DataFrame(
        {
            "unit": "imu-1",
            "session": session,
            "sensor": "acc",
            "method": "axis_linear",
            "parameter": [f"S_f_{a}" for a in "xyz"] + [f"b_raw_{a}" for a in "xyz"],
            "value": s_f + b_raw,
            "se": 0.0,
            "uom": "duty_cycle",
            "observable": True,
            "temp_c": 25.0,
        },
        schema=COEFFICIENTS,
    )


def test_conversion_prefers_own_axis_rows_then_the_first_axis_session_then_nominal():
    row = {"session": "s1", "sensor_model": "adxl202_adxrs150"}
    tilt_b = _axis_rows("tilt_b", [0.2, 0.2, 0.2], [0.4, 0.4, 0.4])
    tilt_a = _axis_rows("tilt_a", [0.1, 0.1, 0.1], [0.3, 0.3, 0.3])
    own = _axis_rows("s1", [0.124, 0.126, 0.125], [0.49, 0.51, 0.5])
    offset, scale, source = session_conversion("acc", row, pl.concat([tilt_b, own, tilt_a]))
    assert source == "fit.axis (s1)"
    np.testing.assert_array_equal(scale, [0.124, 0.126, 0.125])
    np.testing.assert_array_equal(offset, [0.49, 0.51, 0.5])
    offset, scale, source = session_conversion("acc", row, pl.concat([tilt_b, tilt_a]))
    assert source == "fit.axis (tilt_a)"
    np.testing.assert_array_equal(scale, [0.1, 0.1, 0.1])
    # a zero scale or no acc rows at all: the session's nominal sensor conversion
    zero = _axis_rows("s1", [0.0, 0.1, 0.1], [0.3, 0.3, 0.3])
    nominal = get_sensor_model("adxl202_adxrs150")
    for axis in (zero, None, tilt_a.with_columns(sensor=pl.lit("gyr"))):
        offset, scale, source = session_conversion("acc", row, axis)
        assert source == f"nominal {nominal.name}"
        np.testing.assert_array_equal(scale, np.full(3, nominal.acc.scale))
        np.testing.assert_array_equal(offset, np.full(3, nominal.acc.offset))


def test_converted_means_and_their_standard_errors():
    segs, sessions = example_tables("static")
    row = sessions.to_dicts()[0]
    acc = converted_means(
        segs, sensor="acc", session_row=row, axis=_axis_rows("s1", [2.0] * 3, [1.0] * 3)
    )
    expected = segs.select([f"mean_acc_{a}" for a in "xyz"]).to_numpy()
    np.testing.assert_allclose(acc.value, G0 * (expected - 1.0) / 2.0)  # Eq. (10)
    # std 0.01 over n_eff 40, scaled by g0 / S_f
    np.testing.assert_allclose(acc.sigma, G0 * 0.01 / np.sqrt(40.0) / 2.0)
    gyr = converted_means(segs, sensor="gyr", session_row=row, axis=None)
    assert gyr.conversion.source == "nominal si"
    np.testing.assert_allclose(gyr.sigma, 0.05 / np.sqrt(40.0))


def test_sessions_are_selected_by_id_or_protocol_and_unit():
    sessions = example_sessions(
        [
            {"session": "b", "protocol": "eighteen_position"},
            {"session": "a", "protocol": "eighteen_rate"},
            {"unit": "imu-2", "session": "c", "protocol": "eighteen_position"},
        ]
    )
    ids = [r["session"] for r in select_sessions(sessions, ["eighteen_position", "a"])]
    assert ids == ["a", "b", "c"]
    ids = [r["session"] for r in select_sessions(sessions, ["eighteen_position"], unit="imu-1")]
    assert ids == ["b"]
    with pytest.raises(ConfigError, match="fit.acc_triad: params.sessions"):
        AccTriadParams(sessions="eighteen_position")  # type: ignore[arg-type]


def test_usable_segments_drop_rejected_saturated_and_other_kinds():
    segs, _ = example_tables("static")
    segs = segs.with_columns(
        rejected=pl.when(pl.col("segment_id") == 0).then(pl.lit("short")).otherwise(None),
        saturated=pl.when(pl.col("segment_id") == 1).then(True).otherwise(None),
        kind=pl.when(pl.col("segment_id") == 2).then(pl.lit("rate")).otherwise(pl.col("kind")),
    )
    kept = usable_segments(segs.reverse(), "static")
    assert kept["segment_id"].to_list() == list(range(3, 18))


def test_vector_gyro_fit_takes_the_accelerometer_session_nearest_in_temperature() -> None:
    """The gravity reference of a rate session at 44 C comes from the 45 C accelerometer fit."""
    from strapcal.calibration.conversion import si_conversion
    from strapcal.models import ACC_PARAMS
    from strapcal.schemas import COEFFICIENTS
    from strapcal.stages.triad import _acc_reference

    rows = []
    for session, temp, bias in (
        ("eighteen_position-T5", 5.0, 0.1),
        ("eighteen_position-T45", 45.0, 0.3),
    ):
        for name in ACC_PARAMS:
            rows.append(
                {
                    "unit": "u1", "session": session, "sensor": "acc", "method": "triad_lm",
                    "parameter": name, "value": bias if name == "b_x" else 0.0, "se": 1e-3,
                    "uom": "", "observable": True, "temp_c": temp,
                }
            )  # fmt: skip
    acc = pl.DataFrame(rows, schema=COEFFICIENTS)
    b_x = ACC_PARAMS.index("b_x")
    conv = si_conversion("acc", "m/s^2")
    assert conv is not None
    near_hot = _acc_reference(acc, "u1", "eighteen_rate-T45", 44.0, conversion=conv)
    near_cold = _acc_reference(acc, "u1", "eighteen_rate-T5", 6.0, conversion=conv)
    assert near_hot is not None and near_cold is not None
    assert near_hot.vector[b_x] == 0.3 and near_cold.vector[b_x] == 0.1


@pytest.mark.parametrize(
    ("sensor", "stage", "what"),
    [("acc", "fit.acc_triad", "static segment"), ("gyr", "fit.gyr_triad", "rate plateau")],
)
def test_session_means_of_a_session_with_nothing_usable_name_stage_and_session(
    sensor: str, stage: str, what: str
) -> None:
    segs, sessions = example_tables("static" if sensor == "acc" else "rate")
    row = sessions.row(0, named=True)
    seg, means = session_means(stage, segs, row, sensor=sensor, axis=None)
    assert seg.height == means.value.shape[0] > 0
    rejected = segs.with_columns(rejected=pl.lit("short"))
    with pytest.raises(
        FitError, match=rf"^{stage}: session '{row['session']}' has no accepted {what}$"
    ):
        session_means(stage, rejected, row, sensor=sensor, axis=None)
