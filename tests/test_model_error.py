"""Model error in the uncertainty of the closed forms (Ferraris, per-axis lines) and the misfit
rule they share with the iterated fits: against imucal on the real Ferraris session, against
simulated truth with wrong poses and turns, and the protocol's declared tolerances."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import polars as pl
import pytest

from bench_modules import load_benchmark
from strapcal import protocols
from strapcal.errors import ConfigError
from strapcal.fit.axis import fit_axes
from strapcal.fit.ferraris import FERRARIS_POSES, FERRARIS_ROTATIONS, fit_ferraris
from strapcal.fit.uncertainty import residual_misfit
from strapcal.models import acc_inverse, gyr_inverse

_bench = load_benchmark("model_error")
FS = _bench.REAL_FS
P_ACC = np.r_[2e-3, -1e-3, 1.5e-3, 0.15, -0.1, 0.2, 0.02, -0.01, 0.015, 0, 0, 0]
Q_GYR = np.r_[3e-3, -2e-3, 1e-3, 2e-3, -1e-3, 4e-3, 0.8, -0.5, 0.3, 0.03, -0.02, 0.01]
POSE_DIRS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)


# --------------------------------------------------------------------------- real session


def _real() -> tuple[np.ndarray, np.ndarray, dict[str, tuple[int, int]]]:
    data = _bench.real_session()
    if data is None:
        pytest.skip(
            "imucal Ferraris session not found: ../shared/data/imucal_ferraris_session is only "
            "present beside a development checkout"
        )
    return data


def test_real_session_intervals_contain_imucal_and_chi2_is_reported() -> None:
    acc, gyr, sections = _real()
    tol = protocols.get("ferraris").tolerances
    fit = fit_ferraris(
        acc=acc, gyr=gyr, sections=sections, sample_rate_hz=FS, g_local=9.81,
        pose_tol_deg=tol.pose_deg, turn_tol_deg=tol.turn_deg,
    )  # fmt: skip
    est = np.concatenate([fit.acc_params, fit.gyr_params])
    se = np.concatenate([fit.acc_se, fit.gyr_se])
    pytest.importorskip("imucal")
    ref = _bench.imucal_params(acc, gyr, sections, fit.rotation)
    ok = np.isfinite(se)
    assert ok.sum() == 9 + 12  # S_nl not observable
    z = np.abs(est - ref)[ok] / se[ok]
    assert np.all(z <= 1.96), z
    # the biases really differ (all poses vs one pair per axis) by 70x the noise-only se
    db = np.abs(est[3:6] - ref[3:6])
    assert db.max() > 0.01 and np.any(db > 1.96 * fit.se_noise[3:6] * 10)
    assert math.isfinite(fit.acc_misfit.chi2_reduced) and fit.acc_misfit.dof == 3
    assert math.isfinite(fit.gyr_misfit.chi2_reduced) and fit.gyr_misfit.dof == 15
    # the declared pose tolerance explains the norm residual: no inflation needed
    assert not fit.acc_misfit.inflated and fit.acc_misfit.chi2_reduced < 2.0


def test_real_session_without_tolerances_the_misfit_rule_inflates_and_says_which_residual() -> None:
    acc, gyr, sections = _real()
    fit = fit_ferraris(acc=acc, gyr=gyr, sections=sections, sample_rate_hz=FS, g_local=9.81)
    # norm residual 0.011 m/s^2 rms against a noise budget of a few 1e-4: far beyond it
    assert fit.acc_misfit.inflated and fit.acc_misfit.chi2_reduced > 100
    assert np.all(fit.acc_se[3:6] > 10 * fit.se_noise[3:6])
    note = fit.acc_misfit.note()
    assert "acc norm residual" in note and "inflated" in note and "\n" not in note


# --------------------------------------------------------------------------- simulated truth


def _tilt(rng: np.random.Generator, v: np.ndarray, pose_deg: float) -> np.ndarray:
    """``v`` rotated by a random rotation vector of ``pose_deg`` rms total angle."""
    from scipy.spatial.transform import Rotation

    rv = rng.standard_normal(3) * math.radians(pose_deg) / math.sqrt(3.0)
    return np.asarray(Rotation.from_rotvec(rv).apply(v))


def _session(seed: int, pose_deg: float, turn_deg: float):  # type: ignore[no-untyped-def]
    """A Ferraris session with wrong poses, wrong turn axes and wrong turn angles."""
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    fs, g = 100.0, 9.81
    fa, fg, sections, i = [], [], {}, 0
    n_s, n_r = 300, 400
    for k, label in enumerate(FERRARIS_POSES):
        fa.append(np.tile(g * _tilt(rng, POSE_DIRS[k], pose_deg), (n_s, 1)))
        fg.append(np.zeros((n_s, 3)))
        sections[label] = (i, i + n_s)
        i += n_s
    for k, label in enumerate(FERRARIS_ROTATIONS):
        axis = _tilt(rng, np.eye(3)[k], pose_deg)
        angle = -360.0 + rng.standard_normal() * turn_deg
        fg.append(np.tile(axis * angle / (n_r / fs), (n_r, 1)))
        fa.append(np.tile(axis * g, (n_r, 1)))
        sections[label] = (i, i + n_r)
        i += n_r
    f_p, w_p = np.vstack(fa), np.vstack(fg)
    acc = acc_inverse(P_ACC, f_p) + rng.normal(scale=0.02, size=f_p.shape)
    gyr = gyr_inverse(Q_GYR, w_p) + rng.normal(scale=0.1, size=w_p.shape)
    return acc, gyr, sections, fs


def _coverage(pose: float, turn: float, *, seeds: int = 120, sim_pose: float = 0.5,
              sim_turn: float = 2.0) -> dict[str, np.ndarray]:  # fmt: skip
    hits: dict[str, list[np.ndarray]] = {"declared": [], "noise": []}
    truth = np.concatenate([P_ACC, Q_GYR])
    for s in range(seeds):
        acc, gyr, sections, fs = _session(500 + s, sim_pose, sim_turn)
        fit = fit_ferraris(
            acc=acc, gyr=gyr, sections=sections, sample_rate_hz=fs, g_local=9.81,
            pose_tol_deg=pose, turn_tol_deg=turn,
        )  # fmt: skip
        err = np.abs(np.concatenate([fit.acc_params, fit.gyr_params]) - truth)
        se = np.concatenate([fit.acc_se, fit.gyr_se])
        hits["declared"].append(err <= 1.96 * se)
        hits["noise"].append(err <= 1.96 * fit.se_noise)
    return {k: np.mean(v, axis=0) for k, v in hits.items()}


OBS = np.r_[np.arange(9), np.arange(12, 24)]  # the 21 observable Ferraris parameters
GYR_DS = np.arange(21, 24)


def test_declared_tolerances_give_95_percent_coverage_under_pose_and_turn_errors() -> None:
    cov = _coverage(0.5, 2.0)
    c = cov["declared"][OBS]
    # 120 seeds: a 95 % coverage lies within about 0.90-0.99
    assert np.all(c >= 0.88) and np.all(c <= 1.0), dict(zip(OBS.tolist(), c.round(3), strict=True))
    assert 0.92 <= c.mean() <= 0.98
    # noise alone: the gyro scales (from turns that are off by 2 deg) are not covered at all
    assert np.all(cov["noise"][GYR_DS] < 0.2)


def test_without_the_turn_tolerance_the_gyro_scales_are_not_covered() -> None:
    """The gyro map has zero degrees of freedom: no residual can reveal a wrong turn, only the
    declared tolerance covers it (the misfit rule cannot)."""
    cov = _coverage(0.5, 0.0, seeds=40)
    assert np.all(cov["declared"][GYR_DS] < 0.3)


def test_misfit_rule_inflates_when_pose_errors_are_not_declared() -> None:
    """Undeclared pose errors leave a norm residual far beyond the noise budget: the misfit rule
    inflates the accelerometer se and most of the coverage comes back (not all: a scale
    estimated from 3 degrees of freedom is itself uncertain, which is why the tolerance is
    declared)."""
    cov = _coverage(0.0, 2.0, seeds=40)
    acc_b = np.arange(3, 6)
    assert np.all(cov["declared"][acc_b] >= 0.7) and cov["declared"][acc_b].mean() >= 0.8
    assert np.all(cov["noise"][acc_b] < 0.3)


def test_no_inflation_when_the_geometry_is_exact() -> None:
    inflated = 0
    for s in range(30):
        acc, gyr, sections, fs = _session(900 + s, 0.0, 0.0)
        fit = fit_ferraris(
            acc=acc, gyr=gyr, sections=sections, sample_rate_hz=fs, g_local=9.81,
            pose_tol_deg=0.5, turn_tol_deg=2.0,
        )  # fmt: skip
        inflated += fit.acc_misfit.inflated
        assert np.all(fit.se_model[GYR_DS] > 0) and np.all(fit.acc_se[3:6] >= fit.se_noise[3:6])
    assert inflated <= 2


def test_residual_misfit_is_the_chi2_rule_on_the_whitened_residual() -> None:
    # residual covariance diag(4, 1, 1e-20): dof 2 keeps the two directions of largest budget
    c = np.diag([4.0, 1.0, 1e-20])
    m = residual_misfit([4.0, 1.0, 5.0], c, dof=2, name="r")
    assert m.dof == 2 and m.chi2_reduced == pytest.approx((4.0 + 1.0) / 2)
    assert not m.inflated and m.factor == 1.0  # 2.5 < 1 + 3 sqrt(2/2) = 4
    big = residual_misfit([12.0, 3.0, 0.0], c, dof=2, name="r")
    assert big.inflated and big.factor == pytest.approx((6.0**2 + 3.0**2) / 2)
    assert (
        residual_misfit([1.0], np.eye(1), dof=0, name="map")
        .note()
        .endswith("only the declared tolerance applies")
    )


# --------------------------------------------------------------------------- per-axis lines


def _tilt_rows(seed: int, pose_deg: float, *, n_eff: float = 400.0) -> pl.DataFrame:
    """Segment rows of an aligned accelerometer's tilt sweeps (one per axis) with wrong poses."""
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    ang = np.radians(np.arange(-90, 91, 15))
    s_, c_, z_ = np.sin(ang), np.cos(ang), np.zeros_like(ang)
    cmd = np.vstack([np.column_stack(v) for v in ((s_, z_, c_), (z_, s_, c_), (c_, z_, s_))])
    labels = [f"{a} tilt" for a in "xyz" for _ in ang]
    true = np.array([_tilt(rng, v, pose_deg) for v in cmd])
    std = 0.004
    y = 0.5 + 0.125 * true + rng.standard_normal(true.shape) * std / math.sqrt(n_eff)
    m = cmd.shape[0]
    return pl.DataFrame(
        {
            "unit": ["u"] * m, "session": ["s"] * m, "segment_id": list(range(m)),
            "kind": ["static"] * m, "step": list(range(m)), "rejected": [None] * m,
            "label": labels, "temp_c": [25.0] * m, "n_eff_acc": [n_eff] * m,
            **{f"cmd_g{a}": cmd[:, j] for j, a in enumerate("xyz")},
            **{f"mean_acc_{a}": y[:, j] for j, a in enumerate("xyz")},
            **{f"std_acc_{a}": [std] * m for a in "xyz"},
        }
    )  # fmt: skip


def test_axis_line_budget_holds_the_declared_pose_error() -> None:
    """With the pose tolerance declared the line's residuals are within their budget (chi2 ~ 1,
    se stated) and the se covers the truth; undeclared, the same scatter is a misfit that
    inflates the se."""
    hits, chi2, scaled_without, bare_hits = 0, [], 0, 0
    trials = 150
    for s in range(trials):
        rows = _tilt_rows(s, 0.5)
        fit = fit_axes(rows, sensor="acc", raw_unit="duty_cycle", full_scale=2.0,
                       pose_tol_deg=0.5).axes[0]  # fmt: skip
        bare = fit_axes(rows, sensor="acc", raw_unit="duty_cycle", full_scale=2.0).axes[0]
        chi2.append(fit.chi2_red)
        hits += abs(fit.S_f - 0.125) <= 1.96 * fit.se_S_f
        scaled_without += bare.se_method == "scaled"
        bare_hits += abs(bare.b - 0.5) <= 1.96 * bare.se_b
        assert fit.se_S_f > bare.se_S_f or bare.se_method == "scaled"
    assert 0.8 <= float(np.median(chi2)) <= 1.25
    assert 0.9 <= hits / trials <= 0.99
    assert scaled_without / trials > 0.9
    # undeclared, the misfit rule's inflation is what still covers the bias
    assert bare_hits / trials >= 0.85


# --------------------------------------------------------------------------- declaration


def test_shipped_protocols_declare_their_tolerances() -> None:
    assert protocols.get("ferraris").tolerances.pose_deg == pytest.approx(0.5)
    assert protocols.get("ferraris").tolerances.turn_deg == pytest.approx(2.0)
    assert protocols.get("paper_tilt_sweep").tolerances.pose_deg > 0
    assert protocols.get("paper_rate_table").tolerances.rate_fraction > 0
    assert protocols.get("eighteen_position").tolerances.pose_deg == 0.0  # none declared


HEAD = "name: t\nversion: 1\nsteps:\n  - {kind: static, duration_s: 1, gravity: +z}\n"


@pytest.mark.parametrize(
    ("options", "expect"),
    [
        ("{tolerances: {pose: 0.5}}", "options.tolerances: unknown key 'pose' (did you mean 'pose_deg'?)"),
        ("{tolerances: {pose_deg: -1}}", "options.tolerances: pose_deg -1 is outside 0 to 10 deg"),
        ("{tolerances: {turn_deg: 90}}", "turn_deg 90 is outside 0 to 30 deg"),
        ("{tolerances: {rate_fraction: .nan}}", "rate_fraction must be finite"),
        ("{tolerances: {pose_deg: fine}}", "pose_deg must be a number, got 'fine'"),
        ("{tolerances: 0.5}", "options.tolerances: must be a mapping"),
    ],
)  # fmt: skip
def test_bad_tolerances_are_one_line_errors(options: str, expect: str) -> None:
    with pytest.raises(ConfigError) as info:
        protocols.parse(f"options: {options}\n" + HEAD, source="p.yaml")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("p.yaml: ") and expect in msg


def test_declared_tolerances_reach_the_ferraris_result_notes_and_chi2() -> None:
    from strapcal.calibration.conversion import Conversion
    from strapcal.calibration.core import ferraris
    from strapcal.calibration.site import Site
    from strapcal.segment import SegmentParams, detect_segments
    from strapcal.sensors import get_sensor_model
    from strapcal.sim import draw_unit, get_preset, simulate_session
    from strapcal.sim.session import SimOptions

    proto = protocols.get("ferraris")
    unit = draw_unit(get_preset("consumer_mems"), unit="u", seed=4)
    sim = simulate_session(unit, proto, session="s", seed=4, options=SimOptions(turn_error_deg=2.0))
    truth_angles = sim.segments.filter(pl.col("kind") == "rotation")["angle_deg"].to_numpy()
    assert np.all(np.abs(truth_angles + 360.0) > 1e-6)  # the turns really are off
    m = get_sensor_model(sim.meta.sensor_model)
    samples = sim.samples.with_columns(pl.lit("u").alias("unit"), pl.lit("s").alias("session"))
    seg = detect_segments(
        samples, protocol=proto, sample_rate_hz=sim.meta.sample_rate_hz, sensor_model=m,
        acc_raw_unit="counts", gyr_raw_unit="counts", params=SegmentParams(),
    ).segments  # fmt: skip
    ac = Conversion.of("acc", offset=m.acc.offset, scale=m.acc.scale, raw_unit="counts", source="m")
    gc = Conversion.of("gyr", offset=m.gyr.offset, scale=m.gyr.scale, raw_unit="counts", source="m")
    kw = {"acc_conversion": ac, "gyr_conversion": gc, "site": Site(),
          "sample_rate_hz": sim.meta.sample_rate_hz}  # fmt: skip
    acc, gyr = ferraris(samples, seg, proto, **kw)
    assert acc.residuals.chi2_reduced is not None and gyr.residuals.chi2_reduced is not None
    assert any("acc norm residual" in n for n in acc.notes)
    assert any("zero degrees of freedom" in n and "2 deg" in n for n in gyr.notes)
    assert acc.cov.shape == (9, 9) and gyr.cov.shape == (12, 12)
    bare = dataclasses.replace(proto, options={"labels": proto.options["labels"]})
    acc0, gyr0 = ferraris(samples, seg, bare, **kw)
    for n in ("dS_x", "dS_y", "dS_z"):  # the turn tolerance is what the gyro scale se holds
        assert gyr.se[n] > 20 * gyr0.se[n]  # type: ignore[operator]
