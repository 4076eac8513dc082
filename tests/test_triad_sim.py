"""Triad fits end to end through the simulator and the segment detection."""

from __future__ import annotations

import polars as pl
import pytest

from strapcal import protocols
from strapcal.fit.triad import (
    fit_acc_triad,
    fit_gyr_triad,
    gravity_from_acc,
    gyr_gauge_equivalent,
)
from strapcal.models import ACC_PARAMS, G0, GYR_PARAMS
from strapcal.segment import SegmentParams, detect_segments
from strapcal.sensors import get_sensor_model
from strapcal.sim import SimOptions, draw_unit, equivalent_triad, get_preset, simulate_session
from strapcal.stages._common import converted_means

SHORT = SegmentParams(window_s=0.2, margin_s=0.1, min_static_s=0.3)


@pytest.fixture(scope="module")
def unit():
    return draw_unit(get_preset("paper"), unit="sim-triad", seed=11)


def _segments(unit, name, params):
    proto = protocols.get(name)
    sess = simulate_session(unit, proto, session=name, seed=11, options=SimOptions(thermal=False))
    seg = detect_segments(
        sess.samples,
        protocol=proto,
        sample_rate_hz=unit.sample_rate_hz,
        sensor_model=get_sensor_model(unit.sensor_model),
        acc_raw_unit=unit.acc_raw_unit,
        gyr_raw_unit=unit.gyr_raw_unit,
        params=params,
    ).segments
    return seg.filter(pl.col("rejected").is_null() & ~pl.col("saturated")).sort("t_start")


def test_eighteen_positions_and_rates_recover_the_simulated_unit(unit):
    model = get_sensor_model(unit.sensor_model)
    p_true, q_true = equivalent_triad(
        unit,
        acc_sf=(model.acc.scale,) * 3,
        acc_braw=(model.acc.offset,) * 3,
        gyr_sf=(model.gyr.scale,) * 3,
        gyr_braw=(model.gyr.offset,) * 3,
    )
    seg = _segments(unit, "eighteen_position", SHORT).filter(pl.col("kind") == "static")
    assert seg.height == 18
    # no axis fit: the nominal conversion of the unit's sensor model (Eq. 10 / 17)
    row = {"session": "s", "sensor_model": unit.sensor_model}
    acc = converted_means(seg, sensor="acc", session_row=row, axis=None)
    assert acc.conversion.source == f"nominal {model.name}"
    f_o = acc.value
    fit = fit_acc_triad(f_o, sigma=acc.sigma, g_local=G0)
    z = [(fit.params[p] - p_true[i]) / fit.se[p] for i, p in enumerate(ACC_PARAMS)]
    assert max(abs(v) for v in z) < 4.5, z
    one = fit_acc_triad(f_o, sigma=acc.sigma, g_local=G0, method="paper_one_step")
    assert max(abs(one.params[p] - p_true[i]) / fit.se[p] for i, p in enumerate(ACC_PARAMS)) > 20

    rt = _segments(unit, "eighteen_rate", SegmentParams()).filter(pl.col("kind") == "rate")
    assert rt.height == 18
    gyr = converted_means(rt, sensor="gyr", session_row=row, axis=None)
    w_o, w_sig = gyr.value, gyr.sigma
    w_ref = rt.select(["cmd_wx", "cmd_wy", "cmd_wz"]).to_numpy()
    norm = fit_gyr_triad(w_o, sigma=w_sig, w_ref=w_ref, residual="norm")
    q_gauge = gyr_gauge_equivalent(q_true)
    for i, p in enumerate(GYR_PARAMS):
        if norm.observable[p]:
            assert abs(norm.params[p] - q_gauge[i]) < 4.5 * norm.se[p], p
    plateau = converted_means(rt, sensor="acc", session_row=row, axis=None)
    grav, g_se, g_jac, g_cov = gravity_from_acc(fit, plateau.value, plateau.sigma)
    vec = fit_gyr_triad(
        w_o,
        sigma=w_sig,
        w_ref=w_ref,
        gravity=grav,
        gravity_sigma=g_se,
        gravity_jac=g_jac,
        gravity_param_cov=g_cov,
    )
    assert vec.residual_kind == "vector" and all(vec.observable.values())
    for i, p in enumerate(GYR_PARAMS):
        assert abs(vec.params[p] - q_true[i]) < 4.5 * vec.se[p], p
