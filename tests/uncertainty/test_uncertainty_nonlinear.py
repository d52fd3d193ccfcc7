"""Sampled propagation and the unscented transform against closed forms (linear, quadratic, 1/x) and Monte Carlo.

Tolerances are a few standard errors of the sample statistic at the sample sizes used
(σ of a sample σ ≈ σ / sqrt(2M); of a coverage ≈ sqrt(0.95 · 0.05 / trials)).
"""

import math

import numpy as np
import pytest

from allsky_core.errors import InputError
from allsky_core.uncertainty import nonlinear as nl
from allsky_core.uncertainty.intervals import Z95


def _linear(a):
    a = np.asarray(a, float)
    return lambda x: x @ a.T


def test_linear_function_matches_first_order():
    a = np.array([[2.0, -1.0, 0.5], [0.0, 3.0, 1.0]])
    c = np.array([[1.0, 0.3, 0.0], [0.3, 2.0, -0.4], [0.0, -0.4, 0.5]])
    x = np.array([[1.0, 2.0, 3.0], [-4.0, 0.0, 10.0]])
    r = nl.sample_rows(_linear(a), x, c, n_samples=4000, rng=3)
    want = a @ c @ a.T
    sig = np.sqrt(np.diag(want))
    np.testing.assert_allclose(r.value, x @ a.T)
    np.testing.assert_allclose(r.mean, x @ a.T, atol=1e-9)  # antithetic pairs: the mean is exact
    np.testing.assert_allclose(r.sigma, np.broadcast_to(sig, (2, 2)), rtol=0.06)
    np.testing.assert_allclose(r.robust_sigma, np.broadcast_to(sig, (2, 2)), rtol=0.08)
    np.testing.assert_allclose(r.covariance[0], want, rtol=0.1, atol=0.1 * sig.max() ** 2)
    np.testing.assert_allclose(r.ci95_hi - r.value, Z95 * np.broadcast_to(sig, (2, 2)), rtol=0.08)
    np.testing.assert_allclose(r.value - r.ci95_lo, Z95 * np.broadcast_to(sig, (2, 2)), rtol=0.08)
    assert np.all(r.valid_fraction == 1.0)
    m, cu = nl.unscented_rows(_linear(a), x, c)
    np.testing.assert_allclose(m, x @ a.T, atol=1e-9)
    np.testing.assert_allclose(cu[1], want, rtol=1e-9, atol=1e-9)


def test_unscented_quadratic_is_exact():
    """y = x²: E = μ² + σ², Var = 4μ²σ² + 2σ⁴ (exact with α = 1, β = 2, κ = 0)."""
    mu, s = 2.0, 0.5
    m, c = nl.unscented_rows(lambda x: x**2, [[mu]], [[s * s]])
    assert m[0, 0] == pytest.approx(mu * mu + s * s, rel=1e-12)
    assert c[0, 0, 0] == pytest.approx(4 * mu * mu * s * s + 2 * s**4, rel=1e-12)


def test_reciprocal_percentiles_and_robust_sigma():
    """h = B / p with p ~ N(p0, s²): percentiles are B / (p0 ± z s), the robust σ is (B/(p0-s) - B/(p0+s)) / 2."""
    b, p0, s = 1000.0, 0.3, 0.09  # 30 % relative σ of the parallax, as the far corner of the lens study

    def f(x):
        return np.where(x[:, :1] > 0, b / x[:, :1], np.nan)  # the estimator rejects diverging rays

    r = nl.sample_rows(f, [[p0]], [[s * s]], n_samples=20000, rng=5)
    assert r.ci95_lo[0, 0] == pytest.approx(b / (p0 + Z95 * s), rel=0.02)
    assert r.ci95_hi[0, 0] == pytest.approx(b / (p0 - Z95 * s), rel=0.04)
    assert r.robust_sigma[0, 0] == pytest.approx((b / (p0 - s) - b / (p0 + s)) / 2, rel=0.03)
    assert r.median[0, 0] == pytest.approx(b / p0, rel=0.02)
    rejected = 0.5 * math.erfc(p0 / s / math.sqrt(2.0))
    assert 1 - r.valid_fraction[0] == pytest.approx(rejected, abs=0.002)
    # First order is symmetric: it misses the long upper tail (here 2.4 times its half-width).
    fo = b / p0**2 * s
    assert r.ci95_hi[0, 0] - b / p0 > 2.0 * Z95 * fo


def test_percentile_interval_at_the_estimate_covers_the_truth():
    """Intervals sampled around each estimate of h = B/p cover the true h in ~95 % (inversion of p̂ ± 1.96 s)."""
    rng = np.random.default_rng(8)
    b, p0, s, n = 1000.0, 0.3, 0.09, 400
    p_hat = p0 + rng.normal(0, s, n)
    p_hat = p_hat[p_hat > 0]

    def f(x):
        return np.where(x[:, :1] > 0, b / x[:, :1], np.nan)

    r = nl.sample_rows(f, p_hat[:, None], [[s * s]], n_samples=400, rng=9, common=False)
    truth = b / p0
    cover = np.mean((r.ci95_lo[:, 0] <= truth) & (truth <= r.ci95_hi[:, 0]))
    assert 0.92 <= cover <= 0.98
    gauss = np.mean(np.abs(b / p_hat - truth) <= Z95 * b / p_hat**2 * s)
    assert gauss < cover  # the symmetric first-order interval under-covers here


def test_nan_quantiles_equal_numpy():
    x = np.random.default_rng(0).normal(size=(6, 50, 3))
    x[2, :10, 1] = np.nan
    x[3, :, 0] = np.nan
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
        want = np.nanquantile(x, [0.025, 0.5, 0.975], axis=1)
    np.testing.assert_allclose(nl.nan_quantiles(x, [0.025, 0.5, 0.975], axis=1), want, equal_nan=True)


def test_rows_with_too_few_valid_samples_are_nan():
    r = nl.sample_rows(lambda x: np.where(x > 5, x, np.nan), [[0.0], [10.0]], [[1.0]], n_samples=100, rng=1)
    assert np.isnan(r.robust_sigma[0, 0]) and np.isfinite(r.robust_sigma[1, 0])
    assert r.valid_fraction[0] == 0.0


def test_bad_input():
    f = _linear([[1.0, 1.0]])
    with pytest.raises(InputError, match="n_samples"):
        nl.sample_rows(f, [[0.0, 0.0]], np.eye(2), n_samples=10)
    with pytest.raises(InputError, match="level"):
        nl.sample_rows(f, [[0.0, 0.0]], np.eye(2), level=1.5)
    with pytest.raises(InputError, match="positive semi-definite"):
        nl.sample_rows(f, [[0.0, 0.0]], [[1.0, 0.0], [0.0, -1.0]])
    with pytest.raises(InputError, match="shape"):
        nl.sample_rows(f, [[0.0, 0.0]], np.eye(3))
    with pytest.raises(InputError, match="alpha"):
        nl.unscented_rows(f, [[0.0, 0.0]], np.eye(2), alpha=0.0)
