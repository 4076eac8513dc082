"""Ferraris calibration: simulated truth, the real imucal session, wrong-sample-rate message."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from bench_modules import load_benchmark
from strapcal.errors import FitError
from strapcal.fit.ferraris import FERRARIS_POSES, fit_ferraris
from strapcal.models import acc_forward, acc_inverse, gyr_forward

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "imucal_ferraris_session"
#: The idealised Ferraris session of the imucal comparison: six +-g poses (box = platform frame)
#: and three -360 deg turns about x, y, z, with white noise.
_ic = load_benchmark("imucal_compare")
P_ACC, Q_GYR, simulate = _ic.P_ACC, _ic.Q_GYR, _ic.simulate


def test_simulated_ferraris_recovers_truth() -> None:
    acc, gyr, sections, fs = simulate(1)
    fit = fit_ferraris(acc=acc, gyr=gyr, sections=sections, sample_rate_hz=fs, g_local=9.81)
    np.testing.assert_allclose(fit.acc_params[:9], P_ACC[:9], atol=2e-3)
    np.testing.assert_allclose(fit.gyr_params[6:9], Q_GYR[6:9], atol=0.02)
    np.testing.assert_allclose(fit.gyr_params[9:12], Q_GYR[9:12], atol=2e-3)
    np.testing.assert_allclose(fit.gyr_params[0:6], Q_GYR[0:6], atol=2e-3)
    np.testing.assert_allclose(fit.rotation, np.eye(3), atol=5e-3)
    # stated standard errors cover the truth
    assert np.all(np.abs(fit.acc_params[:9] - P_ACC[:9]) / fit.acc_se[:9] < 5)
    assert np.all(np.abs(fit.gyr_params - Q_GYR) / fit.gyr_se < 5)
    coef = fit.to_coefficients(unit="u", session="s")
    assert coef.filter(pl.col("parameter").str.starts_with("S_nl"))["value"].null_count() == 3


def test_bias_uses_all_poses() -> None:
    errs_all, errs_pair = [], []
    for seed in range(30):
        acc, gyr, sections, fs = simulate(100 + seed)
        fit = fit_ferraris(acc=acc, gyr=gyr, sections=sections, sample_rate_hz=fs, g_local=9.81)
        true_raw_bias = acc_inverse(P_ACC, np.zeros((1, 3)))[0]
        errs_all.append(fit.acc_bias - true_raw_bias)
        pair = np.array(
            [(acc[slice(*sections[f"{a}_p"])].mean(0) + acc[slice(*sections[f"{a}_a"])].mean(0))[j] / 2
             for j, a in enumerate("xyz")]
        )  # fmt: skip
        errs_pair.append(pair - true_raw_bias)
    ratio = np.sqrt(np.mean(np.square(errs_pair))) / np.sqrt(np.mean(np.square(errs_all)))
    assert ratio > 1.4  # sqrt(3) expected for balanced poses


def _real():
    if not DATA.is_dir():
        pytest.skip(
            "imucal session not found: ../shared/data/... is only present beside a development checkout"
        )
    df = pl.read_csv(DATA / "example_ferraris_session.csv")
    sec = json.loads((DATA / "example_ferraris_session_list.json").read_text())
    sections = {k: (v["start"], v["end"]) for k, v in sec.items()}
    return (
        df.select(["acc_x", "acc_y", "acc_z"]).to_numpy(),
        df.select(["gyr_x", "gyr_y", "gyr_z"]).to_numpy(),
        sections,
    )


def test_real_session_calibrates_to_gravity_and_full_turns() -> None:
    acc, gyr, sections = _real()
    fit = fit_ferraris(acc=acc, gyr=gyr, sections=sections, sample_rate_hz=102.4, g_local=9.81)
    for label in FERRARIS_POSES:
        f = acc_forward(fit.acc_params, acc[slice(*sections[label])].mean(0, keepdims=True))
        assert abs(np.linalg.norm(f) - 9.81) < 0.02
    for k, label in enumerate(("x_rot", "y_rot", "z_rot")):
        w = gyr_forward(fit.gyr_params, gyr[slice(*sections[label])])
        ang = w.sum(axis=0) / 102.4
        assert abs(ang[k] + 360.0) < 1.0 and np.max(np.abs(np.delete(ang, k))) < 10.0


def test_real_session_matches_imucal_where_models_coincide() -> None:
    pytest.importorskip("imucal")
    import pandas as pd
    from imucal import FerrarisCalibration, ferraris_regions_from_section_list

    acc, gyr, sections = _real()
    df = pd.DataFrame(
        np.hstack([gyr, acc]), columns=["gyr_x", "gyr_y", "gyr_z", "acc_x", "acc_y", "acc_z"]
    )
    sl = pd.DataFrame({k: {"start": v[0], "end": v[1]} for k, v in sections.items()}).T
    ref = FerrarisCalibration().compute(
        ferraris_regions_from_section_list(df, sl), sampling_rate_hz=102.4,
        from_acc_unit="m/s^2", from_gyr_unit="deg/s",
    )  # fmt: skip
    fit = fit_ferraris(
        acc=acc, gyr=gyr, sections=sections, sample_rate_hz=102.4, g_local=9.81, g_sensitivity=True
    )
    np.testing.assert_allclose(fit.acc_box, ref.K_a @ ref.R_a, atol=1e-9)
    np.testing.assert_allclose(fit.gyr_bias, ref.b_g, atol=1e-9)
    np.testing.assert_allclose(fit.g_sensitivity, ref.K_ga, atol=1e-9)
    np.testing.assert_allclose(fit.gyr_box, ref.K_g @ ref.R_g, atol=1e-6)


def test_wrong_sample_rate_is_named() -> None:
    acc, gyr, sections, fs = simulate(2)
    with pytest.raises(
        FitError, match=r"integrated -18\d\.\d deg, expected -360.*100 Hz rather than 200 Hz"
    ):
        fit_ferraris(acc=acc, gyr=gyr, sections=sections, sample_rate_hz=2 * fs, g_local=9.81)
