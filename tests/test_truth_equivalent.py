"""The simulator's truth re-expressed for the conversion and gauge each fit used.

End to end through the real stages (sim.simulate -> segment.detect -> fit.axis -> fit.acc_triad
-> fit.gyr_triad -> sim.truth_for_fit): the re-expressed truth is what the fits estimate, within
their stated standard errors on noisy data and to 1e-6 on noise-free data.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest

from strapcal import protocols
from strapcal.errors import ConfigError, InputError
from strapcal.fit.triad import GYR_GAUGE, gyr_gauge_equivalent
from strapcal.ingest.session import session_row
from strapcal.models import ACC_PARAMS, G0, GYR_PARAMS, acc_forward, gyr_forward
from strapcal.pipeline.registry import StageContext, get_stage
from strapcal.schemas import SESSIONS
from strapcal.sensors import get_sensor_model
from strapcal.sim import (
    SimOptions,
    draw_unit,
    equivalent_triad,
    get_preset,
    simulate_session,
    truth_coefficients,
)
from strapcal.sim.io import session_files
from strapcal.sim.reexpress import (
    axis_line,
    gyr_in_gauge,
    noise_free_raw,
    reexpress_acc,
    reexpress_gyr,
)
from strapcal.stages._common import session_conversion
from strapcal.stages.truth import TruthForFitParams

UNIT = "sim-0001"
PROTOCOLS = ("paper_tilt_sweep", "paper_rate_table", "eighteen_position", "eighteen_rate")
ROOT = Path(__file__).resolve().parents[1]
#: Relative errors are taken against max(|truth|, FLOOR): parameters that are zero in the fit's
#: basis (e.g. a gyro bias the per-axis fit already absorbed) are compared on the scale of a
#: small parameter (0.01 rad, m/s^2, deg/s) instead of dividing by ~0.
FLOOR = 1e-2


def _run(name: str, inputs: dict[str, Any], **params: Any) -> dict[str, pl.DataFrame]:
    spec = get_stage(name)
    ctx = StageContext(unit=UNIT, inputs=inputs, units=(UNIT,))
    return dict(spec.func(ctx, spec.params(**params)))  # type: ignore[arg-type]


def _noise_free_source(rate: float) -> dict[str, pl.DataFrame]:
    """sim.simulate's samples/sessions/truth for the default unit, (almost) noise-free."""
    drawn = draw_unit(get_preset("paper"), unit=UNIT, seed=7)
    # noise ten million times below the sensor's (the fits need a non-zero std per segment)
    truth = replace(
        drawn,
        acc_noise_density=drawn.acc_noise_density * 1e-7,
        gyr_noise_density=drawn.gyr_noise_density * 1e-7,
    )
    opts = SimOptions(quantise=False, mount_error_deg=0.0)
    samples, sessions, coefs, steps = [], [], [], []
    for name in PROTOCOLS:
        proto = protocols.get(name)
        sim = simulate_session(
            truth, proto, session=name, seed=7, sample_rate_hz=rate, options=opts
        )
        lead = [pl.lit(UNIT).alias("unit"), pl.lit(name).alias("session")]
        samples.append(sim.samples.select(*lead, pl.all()))
        steps.append(sim.segments.select(*lead, pl.all()))
        coefs.append(truth_coefficients(truth, unit=UNIT, session=name))
        sessions.append(
            session_row(sim.meta, protocol_yaml=protocols.dump(proto), files=session_files(sim))
        )
    return {
        "samples": pl.concat(samples).sort("session", "t", maintain_order=True),
        "sessions": pl.DataFrame(sessions, schema=SESSIONS).sort("session"),
        "truth": pl.concat(coefs),
        "truth_segments": pl.concat(steps),
    }


def _chain(
    source: dict[str, pl.DataFrame], *, poses: bool = True, **gyr_params: Any
) -> dict[str, pl.DataFrame]:
    base = {"sessions": source["sessions"]}
    seg = _run("segment.detect", {**base, "samples": source["samples"]})["segments"]
    up = {**base, "segments": seg}
    axis = _run("fit.axis", up)
    acc = _run("fit.acc_triad", {**up, "axis": axis["coefficients"]})["coefficients"]
    gyr = _run(
        "fit.gyr_triad",
        {**up, "axis": axis["coefficients"], "acc_triad": acc},
        **gyr_params,
    )["coefficients"]
    out = _run(
        "sim.truth_for_fit",
        {
            "truth": source["truth"],
            "sessions": source["sessions"],
            "segments": seg,
            "axis": axis["coefficients"],
            "axis_points": axis["points"],
            "acc_triad": acc,
            "gyr_triad": gyr,
            **({"truth_segments": source["truth_segments"]} if poses else {}),
        },
    )
    return {
        "segments": seg,
        "axis": axis["coefficients"],
        "acc": acc,
        "gyr": gyr,
        "truth": out["truth"],
        "basis": out["basis"],
        "raw": source["truth"],
    }


def _paired(fit: pl.DataFrame, truth: pl.DataFrame, method: str) -> pl.DataFrame:
    keys = ["session", "sensor", "parameter"]
    return (
        fit.filter((pl.col("method") == method) & pl.col("observable") & pl.col("se").is_not_null())
        .join(truth.select(*keys, pl.col("value").alias("truth")), on=keys, how="left")
        .with_columns(z=(pl.col("value") - pl.col("truth")) / pl.col("se"))
    )


@pytest.fixture(scope="module")
def noisy() -> dict[str, pl.DataFrame]:
    sim = _run("sim.simulate", {}, sample_rate_hz=100.0)
    return _chain(sim)


@pytest.fixture(scope="module")
def noise_free() -> dict[str, pl.DataFrame]:
    return _chain(_noise_free_source(50.0))


# --------------------------------------------------------------------------- pure re-expression


def test_reexpression_matches_equivalent_triad_and_preserves_the_model() -> None:
    unit = draw_unit(get_preset("paper"), unit="sim-0042", seed=3)
    model = get_sensor_model(unit.sensor_model)
    conv = {
        "acc_sf": (model.acc.scale,) * 3,
        "acc_braw": (model.acc.offset,) * 3,
        "gyr_sf": (model.gyr.scale,) * 3,
        "gyr_braw": (model.gyr.offset,) * 3,
    }
    p_ref, q_ref = equivalent_triad(unit, **conv)  # type: ignore[arg-type]
    p = reexpress_acc(
        unit.acc_params,
        sf_true=unit.acc_sf,
        braw_true=unit.acc_braw,
        sf=conv["acc_sf"],
        braw=conv["acc_braw"],
    )
    q = reexpress_gyr(
        unit.gyr_params,
        sf_true=unit.gyr_sf,
        braw_true=unit.gyr_braw,
        sf=conv["gyr_sf"],
        braw=conv["gyr_braw"],
    )
    np.testing.assert_allclose(p, p_ref, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(q, q_ref, rtol=1e-13, atol=1e-15)
    # the same raw readings give the same calibrated output through either basis
    rng = np.random.default_rng(5)
    d = rng.standard_normal((20, 3))
    f_p = G0 * d / np.linalg.norm(d, axis=1, keepdims=True)
    raw = noise_free_raw("acc", unit.acc_params, sf=unit.acc_sf, braw=unit.acc_braw, inputs=f_p)
    f_o = G0 * (raw - np.array(conv["acc_braw"])) / np.array(conv["acc_sf"])  # Eq. (10)
    np.testing.assert_allclose(acc_forward(p, f_o), f_p, atol=1e-9)
    w_p = 100.0 * d
    vraw = noise_free_raw("gyr", unit.gyr_params, sf=unit.gyr_sf, braw=unit.gyr_braw, inputs=w_p)
    w_o = (vraw - np.array(conv["gyr_braw"])) / np.array(conv["gyr_sf"])  # Eq. (17)
    np.testing.assert_allclose(gyr_forward(q, w_o), w_p, atol=1e-9)
    # the norm gauge keeps every rate norm
    qn = gyr_in_gauge(q, gauge="norm")
    assert np.all(qn[[0, 3, 4]] == 0.0)
    np.testing.assert_allclose(
        np.linalg.norm(gyr_forward(qn, w_o), axis=1), np.linalg.norm(w_p, axis=1), rtol=1e-12
    )
    np.testing.assert_array_equal(gyr_in_gauge(q, gauge="vector"), q)
    np.testing.assert_array_equal(qn, gyr_gauge_equivalent(q))


def test_axis_line_is_the_weighted_least_squares_line() -> None:
    x = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    y = 0.125 * x + 0.5 + np.array([0.0, 1e-3, 0.0, -1e-3, 2e-3])
    w = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    s_f, b = axis_line(x, y, weights=w)
    a = np.stack([x, np.ones_like(x)], axis=1)
    ref = np.linalg.solve(a.T @ (a * w[:, None]), a.T @ (w * y))
    np.testing.assert_allclose([s_f, b], ref, rtol=1e-12)
    with pytest.raises(InputError, match="distinct"):
        axis_line([1.0, 1.0], [0.0, 1.0])


def test_bad_inputs_and_params_raise_clear_errors() -> None:
    with pytest.raises(InputError, match="S_f is zero"):
        reexpress_gyr(
            [0.0] * 12, sf_true=[0.0] * 3, braw_true=[0.0] * 3, sf=[1.0] * 3, braw=[0] * 3
        )
    with pytest.raises(InputError, match="12 finite"):
        reexpress_acc(
            [0.0] * 11, sf_true=[1.0] * 3, braw_true=[0.0] * 3, sf=[1.0] * 3, braw=[0] * 3
        )
    with pytest.raises(ConfigError, match="gyr_gauge"):
        TruthForFitParams(gyr_gauge="ellipse")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="g_local"):
        TruthForFitParams(g_local=-1.0)
    with pytest.raises(ConfigError, match="acc_sessions"):
        TruthForFitParams(acc_sessions="eighteen_position")  # type: ignore[arg-type]


# --------------------------------------------------------------------------- end to end


def test_noisy_triad_fits_are_within_four_standard_errors_of_the_reexpressed_truth(
    noisy: dict[str, pl.DataFrame],
) -> None:
    for sensor, fit, names in (
        ("acc", noisy["acc"], ACC_PARAMS),
        ("gyr", noisy["gyr"], GYR_PARAMS),
    ):
        pairs = _paired(fit, noisy["truth"], "triad_lm")
        assert pairs.height >= 9, (sensor, pairs)
        assert set(pairs["parameter"]) <= set(names)
        assert pairs["truth"].null_count() == 0
        worst = pairs.sort(pl.col("z").abs(), descending=True).row(0, named=True)
        assert abs(worst["z"]) < 4.0, worst
    # against the raw truth the same fits are far off: the comparison needed the re-expression
    raw = _paired(noisy["acc"], noisy["raw"], "triad_lm")
    assert raw["z"].abs().max() > 20.0  # type: ignore[operator]


def test_noise_free_fits_recover_the_reexpressed_truth_to_1e_6(
    noise_free: dict[str, pl.DataFrame],
) -> None:
    for fit in (noise_free["acc"], noise_free["gyr"]):
        pairs = _paired(fit, noise_free["truth"], "triad_lm")
        assert pairs.height >= 9
        rel = (pl.col("value") - pl.col("truth")).abs() / pl.max_horizontal(
            pl.col("truth").abs(), pl.lit(FLOOR)
        )
        bad = pairs.with_columns(rel=rel).filter(pl.col("rel") > 1e-6)
        assert bad.height == 0, bad.select("sensor", "parameter", "value", "truth", "rel")


def _axis_pairs(out: dict[str, pl.DataFrame]) -> pl.DataFrame:
    axis = out["axis"].filter(pl.col("method") == "axis_linear")
    keys = ["session", "sensor", "parameter"]
    return axis.join(
        out["truth"].select(*keys, pl.col("value").alias("truth")), on=keys, how="inner"
    ).with_columns(z=(pl.col("value") - pl.col("truth")) / pl.col("se"))


def test_noise_free_axis_fits_recover_the_line_truth(
    noise_free: dict[str, pl.DataFrame],
) -> None:
    pairs = _axis_pairs(noise_free)
    assert pairs.height == 12  # S_f and b_raw of x, y, z for acc and gyr
    np.testing.assert_allclose(pairs["value"].to_numpy(), pairs["truth"].to_numpy(), rtol=1e-6)
    basis = noise_free["basis"].filter(pl.col("kind") == "axis")
    assert set(basis["conversion"]) == {"line (true poses)"}
    # without mount errors the commanded inputs are the true ones: same line
    commanded = _chain(_noise_free_source(50.0), poses=False)
    assert set(commanded["basis"].filter(pl.col("kind") == "axis")["conversion"]) == {"line"}
    again = _axis_pairs(commanded)
    np.testing.assert_allclose(again["value"].to_numpy(), again["truth"].to_numpy(), rtol=1e-6)


def test_noisy_axis_fits_are_within_four_standard_errors_of_the_line_truth(
    noisy: dict[str, pl.DataFrame],
) -> None:
    pairs = _axis_pairs(noisy)
    assert pairs.height == 12
    worst = pairs.sort(pl.col("z").abs(), descending=True).row(0, named=True)
    assert abs(worst["z"]) < 4.0, worst


def test_the_conversion_and_gauge_are_the_ones_the_fits_used(
    noisy: dict[str, pl.DataFrame],
) -> None:
    sessions = _run("sim.simulate", {}, sample_rate_hz=20.0, protocols=["eighteen_position"])
    row = sessions["sessions"].to_dicts()[0]
    model = get_sensor_model(str(row["sensor_model"]))
    for sensor in ("acc", "gyr"):
        # no axis rows of its own: the first axis session's axis_linear line
        lines = noisy["axis"].filter(
            (pl.col("sensor") == sensor) & (pl.col("method") == "axis_linear")
        )
        first = sorted(lines["session"].unique().to_list())[0]
        vals = dict(lines.filter(pl.col("session") == first).select("parameter", "value").rows())
        offset, scale, source = session_conversion(sensor, row, noisy["axis"])  # type: ignore[arg-type]
        np.testing.assert_array_equal(scale, [vals[f"S_f_{a}"] for a in "xyz"])
        np.testing.assert_array_equal(offset, [vals[f"b_raw_{a}"] for a in "xyz"])
        assert source == f"fit.axis ({first})"
        # without axis rows: the nominal conversion of the session's sensor model
        conv = model.acc if sensor == "acc" else model.gyr
        offset, scale, source = session_conversion(sensor, row, None)  # type: ignore[arg-type]
        np.testing.assert_array_equal(offset, conv.offsets)
        np.testing.assert_array_equal(scale, conv.scales)
        assert source == f"nominal {model.name}"
    triad = noisy["basis"].filter(pl.col("kind") == "triad").sort("sensor")
    assert triad["conversion"].to_list() == [
        "fit.axis (paper_tilt_sweep)",
        "fit.axis (paper_rate_table)",
    ]
    gyr = noisy["gyr"].filter(pl.col("parameter").is_in(list(GYR_GAUGE)))
    expected = "vector" if gyr["observable"].all() else "norm"
    assert triad["gauge"].to_list() == [None, expected]


def test_norm_gauge_fit_matches_the_gauge_equivalent_truth() -> None:
    source = _noise_free_source(50.0)
    out = _chain(source, residual="norm")
    gyr = out["gyr"].filter(pl.col("method") == "triad_lm")
    gauge = gyr.filter(pl.col("parameter").is_in(list(GYR_GAUGE)))
    assert not gauge["observable"].any()
    assert out["basis"].filter(pl.col("sensor") == "gyr", pl.col("kind") == "triad")[
        "gauge"
    ].to_list() == ["norm"]
    pairs = _paired(out["gyr"], out["truth"], "triad_lm")
    assert pairs.height == 9
    err = (pairs["value"] - pairs["truth"]).abs() / np.maximum(pairs["truth"].abs(), FLOOR)
    assert err.max() < 1e-6, pairs  # type: ignore[operator]
    # the raw (Eq. 7) angles differ from the gauge representative well beyond that
    raw = _paired(out["gyr"], out["raw"], "triad_lm").filter(
        pl.col("parameter").str.starts_with("phi")
    )
    assert (raw["value"] - raw["truth"]).abs().max() > 1e-4  # type: ignore[operator]


def test_auto_gauge_without_a_gyro_fit_is_a_config_error(noisy: dict[str, pl.DataFrame]) -> None:
    source = _run("sim.simulate", {}, sample_rate_hz=20.0, protocols=["eighteen_rate"])
    with pytest.raises(ConfigError, match="gyr_gauge is auto"):
        _run("sim.truth_for_fit", {"truth": source["truth"], "sessions": source["sessions"]})
    out = _run(
        "sim.truth_for_fit",
        {"truth": source["truth"], "sessions": source["sessions"]},
        gyr_gauge="vector",
    )
    # without axis coefficients the fits convert nominally: equivalent_triad's nominal form
    unit = draw_unit(get_preset("paper"), unit=UNIT, seed=7)
    nominal = truth_coefficients(unit, unit=UNIT, session="eighteen_rate", relative_to="nominal")
    keys = ["sensor", "parameter"]
    pairs = out["truth"].join(nominal.select(*keys, pl.col("value").alias("n")), on=keys)
    assert pairs.height == 12
    np.testing.assert_allclose(pairs["value"].to_numpy(), pairs["n"].to_numpy(), rtol=1e-12)


def test_both_pipeline_files_feed_the_report_the_reexpressed_truth() -> None:
    import yaml

    text = (ROOT / "pipeline.yaml").read_bytes()
    assert text == (ROOT / "src/strapcal/templates/example/pipeline.yaml").read_bytes()
    stages = yaml.safe_load(text)["stages"]
    name = next(k for k, v in stages.items() if v["uses"] == "sim.truth_for_fit")
    assert stages["report"]["deps"]["truth"] == f"{name}.truth"
    assert stages[name]["deps"]["truth"] == "simulate.truth"
