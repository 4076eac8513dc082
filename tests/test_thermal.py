"""Temperature models: order selection, recovery, range, hysteresis, ramps."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from strapcal.errors import FitError
from strapcal.thermal import ThermalModel, fit_polynomial, fit_thermal_model, ramp_points


def test_noise_free_polynomial_is_recovered_exactly() -> None:
    t = np.array([-10.0, 0.0, 10.0, 25.0, 40.0, 55.0])
    true = [0.2, -0.003, 4e-5]
    y = np.polynomial.polynomial.polyval(t - 25.0, true)
    fit = fit_polynomial(t, y, se=np.full(t.size, 1e-4), t_ref=25.0)
    assert fit.order == 2
    np.testing.assert_allclose(fit.coef, true, rtol=0, atol=1e-12)
    assert fit.residual_rms < 1e-12 < fit.raw_rms


@pytest.mark.parametrize("true_order", [0, 1, 2, 3])
def test_order_selection_finds_the_true_order(true_order: int) -> None:
    rng = np.random.default_rng(100 + true_order)
    t = np.linspace(-10.0, 50.0, 7)
    coef = [0.1, 0.002, 3e-5, 2e-6][: true_order + 1]
    hits = 0
    for _ in range(100):
        y = np.polynomial.polynomial.polyval(t - 25.0, coef) + rng.normal(0.0, 5e-4, t.size)
        hits += fit_polynomial(t, y, se=np.full(t.size, 5e-4)).order == true_order
    assert hits >= 90


def test_order_never_exceeds_what_the_data_support() -> None:
    t = np.array([10.0, 25.0, 40.0])
    y = np.array([1.0, 2.0, 5.0])
    fit = fit_polynomial(t, y, se=np.full(3, 0.01), max_order=3)
    assert fit.order <= 1  # three temperatures leave a degree of freedom only up to order 1
    with pytest.raises(FitError, match="order 2 needs at least 4 points"):
        fit_polynomial(t, y, se=np.full(3, 0.01), order=2)


def test_stated_uncertainty_covers_the_truth() -> None:
    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 50.0, 6)
    true = np.array([0.05, 0.001])
    inside = 0
    trials = 400
    for _ in range(trials):
        y = true[0] + true[1] * (t - 25.0) + rng.normal(0.0, 1e-3, t.size)
        fit = fit_polynomial(t, y, se=np.full(t.size, 1e-3), order=1)
        inside += abs(fit.coef[1] - true[1]) < 1.96 * fit.coef_se[1]
    assert 0.92 < inside / trials < 0.98


def _coeff_rows(
    temps: list[float], values: list[float], *, direction: str | None = None
) -> pl.DataFrame:
    return pl.DataFrame(
        {
            "sensor": ["acc"] * len(temps),
            "method": ["triad_lm"] * len(temps),
            "parameter": ["b_x"] * len(temps),
            "value": values,
            "se": [1e-3] * len(temps),
            "temp_c": temps,
            "direction": [direction] * len(temps),
            "uom": ["m/s^2"] * len(temps),
        },
        schema_overrides={"direction": pl.String},
    )


def test_single_temperature_gives_no_model_and_says_so() -> None:
    with pytest.raises(FitError, match="1 temperature"):
        fit_thermal_model(_coeff_rows([25.0, 25.0], [0.1, 0.1]), unit="u1")


def test_model_range_and_extrapolation_flag() -> None:
    temps = [0.0, 20.0, 40.0, 60.0]
    model = fit_thermal_model(
        _coeff_rows(temps, [0.1 + 0.002 * (t - 25) for t in temps]), unit="u1"
    )
    value, se, inside = model.evaluate(
        sensor="acc", method="triad_lm", parameter="b_x", temp_c=30.0
    )
    assert inside and value == pytest.approx(0.11, abs=1e-9) and se > 0
    _, _, inside = model.evaluate(sensor="acc", method="triad_lm", parameter="b_x", temp_c=80.0)
    assert not inside
    frame = model.to_frame()
    assert frame["t_min_c"][0] == 0.0 and frame["t_max_c"][0] == 60.0


def test_heating_and_cooling_fits_give_the_hysteresis() -> None:
    temps = [0.0, 15.0, 30.0, 45.0, 60.0]
    heat = _coeff_rows(temps, [0.1 + 0.001 * t for t in temps], direction="heating")
    cool = _coeff_rows(temps, [0.1 + 0.001 * t + 0.004 for t in temps], direction="cooling")
    model: ThermalModel = fit_thermal_model(pl.concat([heat, cool]), unit="u1")
    key = ("acc", "triad_lm", "b_x")
    assert model.hysteresis[key] == pytest.approx(0.004, abs=1e-9)
    assert (*key, "heating") in model.fits and (*key, "cooling") in model.fits


def test_ramp_points_windows_and_directions() -> None:
    t = np.arange(0.0, 400.0, 0.1)
    temp = np.where(t < 200.0, 10.0 + 0.1 * t, 30.0 - 0.1 * (t - 200.0))
    frame = pl.DataFrame(
        {
            "t": t,
            "temp_c": temp,
            **{c: 0.5 + 1e-3 * (temp - 25.0) for c in ("acc_x", "acc_y", "acc_z")},
            **{c: 2.5 + 0.0 * t for c in ("gyr_x", "gyr_y", "gyr_z")},
        }
    )
    pts = ramp_points(frame, window_s=20.0)
    acc_x = pts.filter(pl.col("parameter") == "acc_x")
    assert acc_x.height == 20
    assert set(acc_x["direction"].drop_nulls().to_list()) == {"heating", "cooling"}
    model = fit_thermal_model(acc_x, unit="u1")
    fit = model.fits[("acc", "ramp", "acc_x", "all")]
    assert fit.order == 1 and fit.coef[1] == pytest.approx(1e-3, rel=1e-6)


def test_model_survives_the_table_round_trip() -> None:
    from strapcal.thermal import models_from_frame

    temps = [0.0, 15.0, 30.0, 45.0, 60.0]
    heat = _coeff_rows(temps, [0.1 + 0.001 * t + 1e-5 * t * t for t in temps], direction="heating")
    cool = _coeff_rows(temps, [0.1 + 0.001 * t + 0.002 for t in temps], direction="cooling")
    model = fit_thermal_model(pl.concat([heat, cool]), unit="u9")
    back = models_from_frame(model.to_frame())["u9"]
    assert back.fits == model.fits
    assert back.hysteresis == model.hysteresis
