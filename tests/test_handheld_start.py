"""Hand-held gyro fit: the same optimum from any gyro unit, and loud failure.

The session is simulated (:mod:`strapcal.sim`) for a unit unlike the shipped presets: unsigned
16-bit outputs around 32768, about 414 counts per m/s^2 and 4777 counts per rad/s, axis
misalignments of 1-3 deg and the gyro triad turned a few degrees from the accelerometer's; 100 Hz,
a 50 s rest, then 37 poses of 3-5 s in random orientations joined by free rotations.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from strapcal import protocols
from strapcal.errors import ConfigError, FitError
from strapcal.fit.handheld import fit_handheld
from strapcal.fit.triad import fit_acc_triad
from strapcal.models import G0, GYR_PARAMS
from strapcal.sim import draw_unit, equivalent_triad, get_preset, simulate_session

OFFSET = 32768.0
ACC_PER_MS2 = 414.0  # counts per m/s^2
GYR_PER_RADS = 4777.0  # counts per rad/s
GYR_PER_DPS = GYR_PER_RADS * math.pi / 180.0
SNL = {f"S_nl_{a}": 0.0 for a in "xyz"}


def _unit():
    """An unsigned 16-bit unit: the consumer preset's noise, its own conversion and triads."""
    d = math.radians
    acc = np.zeros(12)
    acc[0:3] = [d(1.5), d(-2.2), d(1.1)]  # misalignment angles
    acc[3:6] = [0.12, -0.08, 0.2]  # m/s^2
    acc[6:9] = [0.01, -0.015, 0.02]
    # gyro: a rotation of (3, -2, 2.5) deg from the accelerometer triad plus 1-3 deg of
    # non-orthogonality; Eq. (7) rows: phi_xz = M10, phi_yz = -M01, phi_zy = M02, phi_xy = M20,
    # phi_yx = M21, phi_zx = -M12 with M = I + [rot]x + non-orthogonality
    rx, ry, rz = d(3.0), d(-2.0), d(2.5)
    skew = (rz, rz, ry, -ry, rx, rx)
    non = (d(1.0), d(-1.8), d(2.4), d(-1.2), d(2.9), d(-1.5))
    gyr = np.zeros(12)
    gyr[0:6] = np.add(skew, non)
    gyr[6:9] = [0.8, -1.1, 0.4]  # deg/s
    gyr[9:12] = [0.012, -0.02, 0.008]
    zero = (0.0,) * 12
    return dataclasses.replace(
        draw_unit(get_preset("consumer_mems"), unit="u16-1", seed=11),
        acc_sf=tuple(ACC_PER_MS2 * G0 * k for k in (1.004, 0.997, 1.002)),  # counts per g
        acc_braw=(OFFSET + 150.0, OFFSET - 220.0, OFFSET + 90.0),
        gyr_sf=tuple(GYR_PER_DPS * k for k in (1.01, 0.992, 1.004)),  # counts per deg/s
        gyr_braw=(OFFSET + 310.0, OFFSET - 180.0, OFFSET + 95.0),
        acc_params=tuple(acc),
        gyr_params=tuple(gyr),
        acc_rails=(0.0, 65535.0),
        gyr_rails=(0.0, 65535.0),
        acc_tc1=zero,
        acc_tc2=zero,
        gyr_tc1=zero,
        gyr_tc2=zero,
        acc_hyst=(0.0, 0.0, 0.0),
        gyr_hyst=(0.0, 0.0, 0.0),
    )


def _protocol(n_poses: int = 37):
    lines = [
        "name: handheld_u16",
        "version: 1",
        "description: a 50 s rest, then poses of 3-5 s joined by free rotations",
        "sensor: both",
        f"options: {{n_poses: {n_poses}, initial_rest_s: 50, min_static_s: 2}}",
        "steps:",
        "  - {kind: static, duration_s: 50, label: initial rest}",
    ]
    for i in range(1, n_poses + 1):
        lines.append(f"  - {{kind: rotation, duration_s: {2 + 0.5 * (i % 3)}, label: move {i}}}")
        lines.append(f"  - {{kind: static, duration_s: {3 + i % 3}, label: pose {i}}}")
    return protocols.parse("\n".join(lines) + "\n", source="handheld_u16")


@pytest.fixture(scope="module")
def session():
    truth = _unit()
    sim = simulate_session(truth, _protocol(), session="s1", seed=3, sample_rate_hz=100.0)
    seg = sim.segments.filter(sim.segments["kind"] == "static")
    static = seg.select(["i_start", "i_end"]).to_numpy()
    s = sim.samples
    return {
        "truth": truth,
        "t": s["t"].to_numpy(),
        "acc": s.select(["acc_x", "acc_y", "acc_z"]).to_numpy().astype(float),
        "gyr": s.select(["gyr_x", "gyr_y", "gyr_z"]).to_numpy().astype(float),
        "static": static,
    }


def _fit(ses, w_o, static=None, **kw):
    return fit_handheld(
        t=ses["t"],
        f_o=(ses["acc"] - OFFSET) / ACC_PER_MS2,  # nominal conversion, m/s^2
        w_o=w_o,
        static=ses["static"] if static is None else static,
        g_local=G0,
        acc_fixed=SNL,
        **kw,
    )


def _truth_gyr(truth, sf: float, braw) -> np.ndarray:
    """Eq. (15) truth for gyro data converted as ``(x - braw) / sf`` (simulator's mapping)."""
    b = tuple(np.broadcast_to(braw, 3).astype(float))
    return equivalent_triad(
        truth, acc_sf=truth.acc_sf, acc_braw=truth.acc_braw, gyr_sf=(sf,) * 3, gyr_braw=b
    )[1]


def _to_reference(truth, q: np.ndarray, sf: float, braw) -> np.ndarray:
    """Parameters ``q`` of data converted as ``(x - braw) / sf`` re-expressed for the reference
    conversion ``(x - 32768) / 4777 counts per rad/s``, with the simulator's mapping."""
    b = tuple(float(v) for v in np.broadcast_to(braw, 3))
    as_truth = dataclasses.replace(truth, gyr_sf=(sf,) * 3, gyr_braw=b, gyr_params=tuple(q))
    return equivalent_triad(
        as_truth,
        acc_sf=truth.acc_sf,
        acc_braw=truth.acc_braw,
        gyr_sf=(GYR_PER_DPS,) * 3,
        gyr_braw=(OFFSET,) * 3,
    )[1]


#: conversions of the gyro counts: a start scale ``c`` times the truth, in deg/s with the stated
#: unit 1; and raw counts minus the rest reading with no unit at all (``None``)
STARTS = (1.0, 0.25, 0.5, 2.0, 4.0, None)


def _conversion(ses, c):
    if c is None:
        rest = ses["gyr"][: ses["static"][0, 1]].mean(axis=0)
        return ses["gyr"] - rest, 1.0, rest, {"w_unit_per_dps": None}
    sf = c * GYR_PER_DPS
    return (ses["gyr"] - OFFSET) / sf, sf, OFFSET, {}


@pytest.fixture(scope="module")
def fits(session):
    out = {}
    for c in STARTS:
        w, sf, braw, kw = _conversion(session, c)
        out[c] = (_fit(session, w, **kw), sf, braw)
    return out


def test_reference_fit_matches_the_simulator_truth(session, fits) -> None:
    fit, sf, braw = fits[1.0]
    assert fit.converged and fit.rank == 9 and fit.n_motions == 37
    se = np.array([fit.gyr_se[n] for n in GYR_PARAMS], dtype=float)
    z = (fit.gyr_vector - _truth_gyr(session["truth"], sf, braw)) / se
    assert np.all(np.abs(z) < 5), dict(zip(GYR_PARAMS, z.round(2), strict=True))
    assert fit.residual_rms_deg < 0.05
    acc_truth = equivalent_triad(
        session["truth"],
        acc_sf=(ACC_PER_MS2 * G0,) * 3,  # the nominal conversion f_o = (x - 32768) / 414
        acc_braw=(OFFSET,) * 3,
        gyr_sf=(sf,) * 3,
        gyr_braw=(OFFSET,) * 3,
    )[0]
    names = fit.acc.names[:9]
    z_a = [(fit.acc.params[n] - acc_truth[i]) / fit.acc.se[n] for i, n in enumerate(names)]
    assert np.all(np.abs(z_a) < 5), dict(zip(names, np.round(z_a, 2), strict=True))


@pytest.mark.parametrize("c", STARTS[1:])
def test_same_optimum_from_any_gyro_unit(session, fits, c) -> None:
    """A conversion 4 times off either way, or raw counts with no scale, reach the optimum of the
    true conversion: every parameter of both triads equal to 1e-6 relative, once re-expressed."""
    ref, _, _ = fits[1.0]
    fit, sf, braw = fits[c]
    assert fit.converged and fit.rank == 9
    q = _to_reference(session["truth"], fit.gyr_vector, sf, braw)
    np.testing.assert_allclose(q, ref.gyr_vector, rtol=1e-6, atol=0)
    np.testing.assert_allclose(fit.acc.vector, ref.acc.vector, rtol=1e-6, atol=1e-12)
    # the search, not Gauss-Newton's luck: the scalar start is within 2 % of the final scale
    scale = float(np.mean(1.0 / (1.0 + fit.gyr_vector[9:12])))
    assert abs(fit.gyr_scale_start / scale - 1.0) < 0.02
    # and the stated uncertainty travels with the unit: z-scores against the truth agree
    se = np.array([fit.gyr_se[n] for n in GYR_PARAMS], dtype=float)
    z = (fit.gyr_vector - _truth_gyr(session["truth"], sf, braw)) / se
    se_r = np.array([ref.gyr_se[n] for n in GYR_PARAMS], dtype=float)
    z_r = (ref.gyr_vector - _truth_gyr(session["truth"], GYR_PER_DPS, OFFSET)) / se_r
    np.testing.assert_allclose(z, z_r, atol=1e-4)


def test_unit_of_the_result_and_a_wrong_stated_unit_is_reported(fits) -> None:
    raw, _, _ = fits[None]
    assert raw.gyr_unit == "w_o"
    rows = raw.to_coefficients(unit="u", session="s").filter(sensor="gyr")
    assert set(rows.filter(rows["parameter"].str.starts_with("b_"))["uom"]) == {"w_o"}
    # 1 + dS is then counts per deg/s
    np.testing.assert_allclose(1 + raw.gyr_vector[9:12], GYR_PER_DPS, rtol=0.03)
    assert not any("stated unit" in n for n in raw.notes)
    four, _, _ = fits[4.0]
    assert four.gyr_unit == "deg/s"
    assert any(n.startswith("gyro scale 3.99") and "stated unit" in n for n in four.notes)
    assert not any("stated unit" in n for n in fits[1.0][0].notes)


def test_rad_per_s_input_stated_as_deg_per_s_still_converges(session, fits) -> None:
    fit = _fit(session, (session["gyr"] - OFFSET) / GYR_PER_RADS)
    q = _to_reference(session["truth"], fit.gyr_vector, GYR_PER_RADS, OFFSET)
    np.testing.assert_allclose(q, fits[1.0][0].gyr_vector, rtol=1e-6)


def test_stated_unit_sets_the_unit_of_the_result(session, fits) -> None:
    """Counts minus the offset with their unit stated give the parameters of the deg/s data."""
    fit = _fit(session, session["gyr"] - OFFSET, w_unit_per_dps=GYR_PER_DPS)
    assert fit.gyr_unit == "deg/s"
    np.testing.assert_allclose(fit.gyr_vector, fits[1.0][0].gyr_vector, rtol=1e-6)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_invalid_stated_unit_is_refused(session, bad) -> None:
    with pytest.raises(ConfigError, match="w_unit_per_dps must be a positive number"):
        _fit(session, session["gyr"] - OFFSET, w_unit_per_dps=bad)


def _motion_gap(ses, k: int) -> np.ndarray:
    """Counts with the middle half of motion ``k`` reading the rest offset (samples lost)."""
    g = ses["gyr"].copy()
    a, b = ses["static"][k, 1], ses["static"][k + 1, 0]
    g[a + (b - a) // 4 : b - (b - a) // 4] = OFFSET
    return (g - OFFSET) / GYR_PER_DPS


def test_fit_far_from_its_noise_model_raises(session) -> None:
    w = _motion_gap(session, 5)
    with pytest.raises(FitError, match=r"times the noise model's .* bound 100 times") as exc:
        _fit(session, w)
    assert "\n" not in str(exc.value)
    # a failed fit is not a gyro the data cannot determine: an error even when it is optional
    with pytest.raises(FitError, match=r"times the noise model's"):
        _fit(session, w, require_gyro=False)


def test_fit_that_does_not_converge_raises(session) -> None:
    with pytest.raises(FitError, match="did not converge in 2 iterations"):
        _fit(session, (session["gyr"] - OFFSET) / GYR_PER_DPS, max_iter=2)
    with pytest.raises(FitError, match="did not converge in 2 iterations"):
        _fit(session, (session["gyr"] - OFFSET) / GYR_PER_DPS, max_iter=2, require_gyro=False)


def test_saturated_motions_leave_the_accelerometer_result(session) -> None:
    """With all but 3 motions saturated the gyro is not determinable: FitError by default; with
    require_gyro=False the accelerometer norm fit of the same poses, and the reason."""
    st = session["static"]
    sat = np.zeros(len(session["t"]), dtype=bool)
    for k in range(3, len(st) - 1):
        sat[(st[k, 1] + st[k + 1, 0]) // 2] = True
    w = (session["gyr"] - OFFSET) / GYR_PER_DPS
    with pytest.raises(FitError, match="gyro not determinable: only 3 usable motions .* saturated"):
        _fit(session, w, saturated=sat)
    fit = _fit(session, w, saturated=sat, require_gyro=False)
    assert fit.gyr_reason is not None and "larger gyro range" in fit.gyr_reason
    assert fit.converged and fit.rank == 0 and math.isnan(fit.residual_rms_deg)
    assert not any(fit.gyr_observable.values())
    assert np.all(np.isnan(fit.gyr_vector))
    assert len(fit.dropped) == len(st) - 4
    f = (session["acc"] - OFFSET) / ACC_PER_MS2
    means = np.array([f[a:b].mean(axis=0) for a, b in st])
    # the pose-mean noise with the correlation time the fit takes from the same poses
    from strapcal.fit.handheld import _correlation_times

    tau_a, _ = _correlation_times(f, w, np.asarray(st))
    sig = np.array([f[a:b].std(axis=0, ddof=1) / math.sqrt(b - a) for a, b in st])
    norm_fit = fit_acc_triad(means, sigma=sig * np.sqrt(tau_a), g_local=G0, fixed=SNL)
    np.testing.assert_allclose(fit.acc.vector, norm_fit.vector, rtol=1e-8, atol=1e-12)
    rows = fit.to_coefficients(unit="u", session="s").filter(sensor="gyr")
    assert rows.height == 12 and rows["value"].null_count() == 12
    assert not rows["observable"].any()


def test_motions_too_small_for_the_scale_leave_the_accelerometer_result(session) -> None:
    """Every pose split in two by a one-sample gap (no turn) and all but two real motions
    saturated: the usable motions cannot fix the gyro scale, and the reason says so."""
    st = session["static"]
    mid = (st[:, 0] + st[:, 1]) // 2
    split = np.column_stack([st[:, 0], mid, mid + 1, st[:, 1]]).reshape(-1, 2)
    sat = np.zeros(len(session["t"]), dtype=bool)
    for k in range(2, len(st) - 1):
        sat[(st[k, 1] + st[k + 1, 0]) // 2] = True
    w = (session["gyr"] - OFFSET) / GYR_PER_DPS
    pattern = (
        r"gyro not determinable: the motions between poses turn gravity by only \d+ deg in total "
        r"\(2 of 40 by 10 deg or more\); turn the unit through at least 90 deg .*; 35 motions "
        "had saturated gyro samples"
    )
    with pytest.raises(FitError, match=pattern):
        _fit(session, w, static=split, saturated=sat)
    fit = _fit(session, w, static=split, saturated=sat, require_gyro=False)
    assert fit.gyr_reason is not None and fit.gyr_reason.startswith("the motions between poses")
    assert fit.n_poses == 2 * len(st) and fit.n_motions == 40
    assert all(v is None for v in fit.gyr_params.values())
