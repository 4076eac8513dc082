"""Global convex initialiser: ellipsoid fit from raw counts, no starting point."""

from __future__ import annotations

import numpy as np
import pytest

from strapcal.errors import FitError
from strapcal.fit.convex import fit_acc_convex
from strapcal.fit.ellipsoid import fit_ellipsoid
from strapcal.models import G0, acc_forward, acc_inverse

TRUTH = np.r_[2e-3, -1.5e-3, 1e-3, 0.2, -0.1, 0.3, 0.03, -0.04, 0.02, 0, 0, 0]
SNL = ("S_nl_x", "S_nl_y", "S_nl_z")


def _poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    g = rng.normal(size=(n, 3))
    return 9.81 * g / np.linalg.norm(g, axis=1, keepdims=True)


def test_noise_free_ellipsoid_recovers_the_affine_map() -> None:
    raw = _poses(15, 1) / 9.81 * [16000.0, 16500.0, 15800.0] + [250.0, -120.0, 40.0]
    fit = fit_ellipsoid(x=raw, radius=9.81)
    np.testing.assert_allclose(fit.center, [250.0, -120.0, 40.0], atol=1e-3)
    assert fit.T[0, 1] == 0 and fit.T[0, 2] == 0 and fit.T[1, 2] == 0  # Eq. (6) gauge
    assert fit.rms < 1e-6


def test_raw_counts_from_ellipsoid_equal_good_start() -> None:
    rng = np.random.default_rng(np.random.SeedSequence(2))
    g = _poses(24, 3)
    scale = np.array([16384.0, 16384.0, 16384.0])
    raw = acc_inverse(TRUTH, g) / G0 * scale + rng.normal(scale=3.0, size=(24, 3))
    # no nominal scale: the per-axis conversion comes from the ellipsoid itself
    start = fit_ellipsoid(x=raw, radius=9.81).start()
    f_o = G0 * (raw - start.offset) / start.scale
    from_ell = fit_acc_convex(f_o=f_o, g_local=9.81, sigma=2e-3, p0=start.p0, fixed=SNL)
    # reference: the nominal conversion started at the truth
    f_nom = G0 * raw / scale
    good = fit_acc_convex(f_o=f_nom, g_local=9.81, sigma=2e-3, p0=TRUTH, fixed=SNL)
    # both describe the same raw -> F^p map
    np.testing.assert_allclose(
        acc_forward(from_ell.params, f_o), acc_forward(good.params, f_nom), atol=1e-6
    )
    np.testing.assert_allclose(from_ell.params[0:3], good.params[0:3], atol=1e-7)
    # nominal-relative start is already close to the truth
    nom = fit_ellipsoid(x=raw, radius=9.81).start(offset=np.zeros(3), scale=scale)
    assert np.max(np.abs(nom.p0[:9] - TRUTH[:9])) < 0.02


def test_too_few_or_degenerate_poses() -> None:
    with pytest.raises(FitError, match="at least 6"):
        fit_ellipsoid(x=_poses(5, 4))
    flat = _poses(12, 5)
    flat[:, 2] = 0.0
    with pytest.raises(FitError):
        fit_ellipsoid(x=flat)


def test_least_squares_path_equals_the_semidefinite_programme() -> None:
    """Where the unconstrained algebraic fit is already positive definite, the numpy path (no
    cvxpy) must give the constrained programme's optimum."""
    from strapcal.fit import ellipsoid as e

    rng = np.random.default_rng(3)
    g = rng.normal(size=(30, 3))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    t = np.array([[16000.0, 50.0, -30.0], [0.0, 16500.0, 80.0], [0.0, 0.0, 16200.0]])
    raw = g @ t.T + [120.0, -80.0, 300.0] + rng.normal(0.0, 5.0, (30, 3))
    z = (raw - raw.mean(axis=0)) / 16000.0
    for kind in ("full", "diagonal"):
        solved = e._algebraic_lstsq(z, kind)
        assert solved is not None
        q_ls, v_ls, r_ls = solved
        q_sdp, v_sdp, r_sdp = e._algebraic_sdp(z, kind)
        np.testing.assert_allclose(q_ls, q_sdp, atol=1e-8)
        np.testing.assert_allclose(v_ls, v_sdp, atol=1e-8)
        assert r_ls == pytest.approx(r_sdp, abs=1e-8)
