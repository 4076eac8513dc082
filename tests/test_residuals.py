"""Residuals and analytic Jacobians of the triad models against the models and finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from strapcal.fit import residuals as R
from strapcal.models import acc_inverse, gyr_inverse


def _central_difference(fun, x, *args, step=1e-7):
    cols = []
    for k in range(x.size):
        d = np.zeros_like(x)
        d[k] = step
        cols.append((fun(x + d, *args) - fun(x - d, *args)) / (2 * step))
    return np.array(cols).T


@pytest.fixture
def rng():
    return np.random.default_rng(np.random.SeedSequence(20261212))


def _acc_params(rng):
    p = np.concatenate(
        [
            rng.normal(0, 0.01, 3),
            rng.normal(0, 0.05, 3),
            rng.normal(0, 0.01, 3),
            rng.normal(0, 1e-3, 3),
        ]
    )
    return p


def test_acc_norm_jacobian_matches_finite_differences(rng):
    p = _acc_params(rng)
    f_o = rng.normal(0, 6, (15, 3))
    analytic = R.acc_norm_jacobian(p, f_o, 9.81)
    numeric = _central_difference(R.acc_norm_residual, p, f_o, 9.81)
    assert analytic.shape == (15, 12)
    np.testing.assert_allclose(analytic, numeric, atol=1e-6, rtol=1e-6)


def test_gyr_jacobians_match_finite_differences(rng):
    q = np.concatenate([rng.normal(0, 0.01, 6), rng.normal(0, 0.5, 3), rng.normal(0, 0.01, 3)])
    w_o = rng.normal(0, 60, (12, 3))
    w_ref = rng.normal(0, 60, (12, 3))
    np.testing.assert_allclose(
        R.gyr_norm_jacobian(q, w_o, 50.0),
        _central_difference(R.gyr_norm_residual, q, w_o, 50.0, step=1e-6),
        atol=1e-5,
        rtol=1e-6,
    )
    jv = R.gyr_vector_jacobian(q, w_o, w_ref)
    assert jv.shape == (36, 12)
    np.testing.assert_allclose(
        jv,
        _central_difference(R.gyr_vector_residual, q, w_o, w_ref, step=1e-6),
        atol=1e-5,
        rtol=1e-6,
    )


def test_residuals_vanish_at_truth(rng):
    p = _acc_params(rng)
    g = 9.80620
    dirs = rng.normal(size=(10, 3))
    f_p = g * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    f_o = acc_inverse(p, f_p)
    np.testing.assert_allclose(R.acc_norm_residual(p, f_o, g), 0.0, atol=1e-12)
    # sign convention: model minus reference
    assert R.acc_norm_residual(p, f_o, g - 0.1)[0] == pytest.approx(0.1, abs=1e-12)

    q = np.concatenate([rng.normal(0, 0.01, 6), rng.normal(0, 0.5, 3), rng.normal(0, 0.01, 3)])
    w_ref = rng.normal(0, 60, (8, 3))
    w_o = gyr_inverse(q, w_ref)
    np.testing.assert_allclose(R.gyr_vector_residual(q, w_o, w_ref), 0.0, atol=1e-10)
    np.testing.assert_allclose(
        R.gyr_norm_residual(q, w_o, np.linalg.norm(w_ref, axis=1)), 0.0, atol=1e-10
    )


def test_bad_shape_is_rejected():
    with pytest.raises(ValueError, match=r"f_o must have shape \(n, 3\)"):
        R.acc_norm_residual(np.zeros(12), np.zeros((4, 2)), 9.8)
