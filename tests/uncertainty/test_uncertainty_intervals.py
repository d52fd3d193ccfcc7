"""Uncertain / Interval helpers, propagation against finite differences and Monte Carlo on analytic cases."""

import math

import numpy as np
import pytest

from allsky_core.errors import InputError
from allsky_core.uncertainty import (
    Interval,
    Uncertain,
    ci95_from_sigma,
    interval_from_ellipse_bounds,
    interval_from_samples,
    monte_carlo,
    numerical_jacobian,
    propagate,
    propagate_independent,
)


def test_uncertain_defaults_to_gaussian_ci95():
    u = Uncertain(1000.0, 10.0, unit="m")
    assert u.ci95.as_list() == pytest.approx([1000 - 19.59964, 1000 + 19.59964])
    assert u.to_record() == {"estimate": 1000.0, "sigma": 10.0, "ci95": pytest.approx(u.ci95.as_list())}
    assert u.relative_sigma == pytest.approx(0.01)


def test_bad_sigmas_and_intervals():
    with pytest.raises(InputError, match="sigma"):
        Uncertain(1.0, -1.0)
    with pytest.raises(InputError, match="sigma"):
        ci95_from_sigma(1.0, float("nan"))
    with pytest.raises(InputError, match="lo <= hi"):
        Interval(2.0, 1.0)
    with pytest.raises(InputError, match="covariance"):
        propagate(lambda x: x, [1.0, 2.0], [[1.0, 2.0], [2.0, 1.0]])  # not positive semi-definite
    with pytest.raises(InputError, match="sigma"):
        propagate_independent(lambda x: x, [1.0], [0.0 - 1e-3])
    with pytest.raises(InputError, match="samples"):
        interval_from_samples([1.0, 2.0])


def test_numerical_jacobian_matches_analytic():
    f = lambda x: np.array([x[0] * x[1] ** 2, math.sin(x[2]) * x[0]])
    x = np.array([1.3, -0.7, 0.4])
    j = np.array([[x[1] ** 2, 2 * x[0] * x[1], 0], [math.sin(x[2]), 0, x[0] * math.cos(x[2])]])
    np.testing.assert_allclose(numerical_jacobian(f, x), j, rtol=1e-8, atol=1e-10)


def test_linear_propagation_is_exact_and_matches_monte_carlo():
    a = np.array([[1.0, 2.0, 0.0], [0.5, -1.0, 3.0]])
    c = np.array([[1.0, 0.3, 0.0], [0.3, 2.0, -0.4], [0.0, -0.4, 0.5]])
    r = propagate(lambda x: a @ x, [1.0, 2.0, 3.0], c)
    np.testing.assert_allclose(r.covariance, a @ c @ a.T, rtol=1e-8)
    s = monte_carlo(lambda X: X @ a.T, [1.0, 2.0, 3.0], c, 20000, rng=3, vectorised=True)
    np.testing.assert_allclose(np.cov(s.T), r.covariance, rtol=0.05, atol=0.05)


def test_independent_quadrature_drops_correlation():
    """f = x1 + x2 with corr -1: full σ is 0, quadrature gives sqrt(2)."""
    c = np.array([[1.0, -1.0], [-1.0, 1.0]])
    f = lambda x: np.array([x[0] + x[1]])
    assert propagate(f, [0.0, 0.0], c).sigma[0] == pytest.approx(0.0, abs=1e-6)
    assert propagate_independent(f, [0.0, 0.0], [1.0, 1.0]).sigma[0] == pytest.approx(math.sqrt(2))


def test_ellipse_bounds_exact_for_reciprocal():
    """z = b / d with d ~ N(d0, s): the 95 % interval is [b/(d0+1.96 s), b/(d0-1.96 s)], skewed."""
    b, d0, s = 1000.0, 0.5, 0.08
    iv = interval_from_ellipse_bounds(lambda x: b / x[0], [d0], [[s * s]])
    assert iv.lo == pytest.approx(b / (d0 + 1.959964 * s), rel=1e-6)
    assert iv.hi == pytest.approx(b / (d0 - 1.959964 * s), rel=1e-6)
    assert iv.hi - b / d0 > b / d0 - iv.lo  # skewed upwards
    rng = np.random.default_rng(0)
    z = b / rng.normal(d0, s, 20000)
    assert np.mean(iv.contains(z)) == pytest.approx(0.95, abs=0.01)
    # The Gaussian interval of the linearised σ covers less on the long side.
    g = ci95_from_sigma(b / d0, b * s / d0**2)
    assert np.mean(z > g.hi) > 2 * np.mean(z > iv.hi)
    pct = interval_from_samples(z)
    assert pct.lo == pytest.approx(iv.lo, rel=0.02) and pct.hi == pytest.approx(iv.hi, rel=0.02)


def test_ellipse_bounds_two_inputs_linear_combination():
    """g = exp(x1 + 2 x2): monotonic in a linear combination, so the ellipse bound is exact."""
    c = np.array([[0.01, 0.002], [0.002, 0.02]])
    v = 1 * 0.01 + 4 * 0.02 + 2 * 2 * 0.002
    iv = interval_from_ellipse_bounds(lambda x: math.exp(x[0] + 2 * x[1]), [0.0, 0.0], c)
    assert iv.lo == pytest.approx(math.exp(-1.959964 * math.sqrt(v)), rel=1e-5)
    assert iv.hi == pytest.approx(math.exp(1.959964 * math.sqrt(v)), rel=1e-5)


def test_ellipse_bounds_unbounded_when_disparity_can_vanish():
    """z = b / d with d0 = 1.5 σ: the far end of the 95 % range has d < 0, so the interval is [b/(d0+1.96σ), inf)."""
    b, d0, s = 1000.0, 0.15, 0.1
    iv = interval_from_ellipse_bounds(lambda x: b / x[0], [d0], [[s * s]])
    assert iv.hi == math.inf
    assert iv.lo == pytest.approx(b / (d0 + 1.959964 * s), rel=1e-6)
    # Coverage of the true z = b / d0 by intervals computed at each estimate b / d̂, for d̂ > 0 (a
    # negative disparity is no estimate). The interval contains z iff |d̂ - d0| <= 1.96 σ, so the
    # conditional coverage is (0.95 - P(-0.46 σ < d̂ - d0 ... d̂ <= 0)) / P(d̂ > 0):
    # (0.95 - (Φ(-1.5) - Φ(-1.96))) / (1 - Φ(-1.5)) = 0.9732.
    from scipy.special import ndtr

    expect = (0.95 - (ndtr(-1.5) - ndtr(-1.959964))) / (1 - ndtr(-1.5))
    rng = np.random.default_rng(1)
    d_hat = rng.normal(d0, s, 3000)
    d_hat = d_hat[d_hat > 0]
    hit = [interval_from_ellipse_bounds(lambda x: b / x[0], [d], [[s * s]]).contains(b / d0) for d in d_hat]
    assert np.mean(hit) == pytest.approx(expect, abs=0.01)
    with pytest.raises(InputError, match="lo <= hi"):
        Interval(math.inf, math.inf)


def test_rectangular_normal_interval_limits_and_monte_carlo():
    from allsky_core.uncertainty.intervals import interval_rectangular_normal

    # limits: normal alone is 1.96 sigma; rectangular alone 0.95 of its half-width (1.65 of its sigma)
    assert interval_rectangular_normal(2.0, 2.0, 1.0).hi == pytest.approx(2.0 + 1.959964, abs=1e-6)
    assert interval_rectangular_normal(-1.0, 1.0, 0.0).hi == pytest.approx(0.95)
    assert interval_rectangular_normal(-1.0, 1.0, 1e-9).hi == pytest.approx(0.95, abs=1e-6)
    assert interval_rectangular_normal(0.0, 0.0, 0.0).hi == 0.0
    # an off-centre rectangular part: the interval is centred on its middle
    iv = interval_rectangular_normal(0.4, 0.6, 0.01, level=0.9)
    assert iv.method == "rectangular+normal" and iv.level == 0.9 and iv.hi - 0.5 == pytest.approx(0.5 - iv.lo)
    # the interval's coverage on samples of the sum itself
    rng = np.random.default_rng(7)
    for lo, hi, s in [(-0.06, 0.06, 0.01), (-1.0, 1.0, 1.0), (0.0, 0.4, 1.0), (-0.3, 1.7, 0.1)]:
        x = rng.uniform(lo, hi, 400_000) + rng.normal(0.0, s, 400_000)
        iv = interval_rectangular_normal(lo, hi, s)
        assert ((x >= iv.lo) & (x <= iv.hi)).mean() == pytest.approx(0.95, abs=0.002), (lo, hi, s)
        # narrower than 1.96 of the combined sigma wherever the rectangular part counts
        assert iv.hi - iv.lo < 2 * 1.959964 * math.hypot((hi - lo) / math.sqrt(12.0), s)
    with pytest.raises(InputError):
        interval_rectangular_normal(1.0, 0.0, 1.0)
    with pytest.raises(InputError):
        interval_rectangular_normal(0.0, 1.0, -1.0)
    with pytest.raises(InputError):
        interval_rectangular_normal(0.0, 1.0, 1.0, level=1.0)


def test_the_interval_of_a_vectors_length_is_that_of_its_rice_distribution():
    from scipy.stats import rayleigh, rice

    from allsky_core.uncertainty.intervals import interval_vector_magnitude

    # a level prior alone (zero, 1.2 deg a component): from zero up to the Rayleigh quantile, not 0 +- 1.96 sigma
    s = 1.224744871391589
    iv = interval_vector_magnitude([0.0, 0.0], np.eye(2) * s**2)
    assert iv.lo == 0.0 and iv.hi == pytest.approx(rayleigh.ppf(0.95, scale=s), rel=1e-8)
    assert iv.hi == pytest.approx(3.0, abs=0.005) and iv.method == "vector magnitude"
    # a well-measured tilt: the central interval of the Rice distribution
    m = np.array([1.8, -2.0])
    iv = interval_vector_magnitude(m, np.eye(2) * 0.3**2)
    b = np.linalg.norm(m) / 0.3
    assert iv.lo == pytest.approx(rice.ppf(0.025, b, scale=0.3), rel=1e-7)
    assert iv.hi == pytest.approx(rice.ppf(0.975, b, scale=0.3), rel=1e-7)
    # an anisotropic covariance: coverage on samples of the vector itself
    rng = np.random.default_rng(3)
    for m, c in (([0.1, 0.05], [[0.01, 0.0], [0.0, 0.04]]), ([0.6, 0.2], [[0.09, 0.03], [0.03, 0.04]])):
        x = np.linalg.norm(rng.multivariate_normal(m, c, 200_000), axis=1)
        iv = interval_vector_magnitude(m, c)
        assert ((x >= iv.lo) & (x <= iv.hi)).mean() == pytest.approx(0.95, abs=0.002), (m, c)
    for bad in (dict(mean=[1.0], cov=np.eye(2)), dict(mean=[0.0, 0.0], cov=np.zeros((2, 2))),
                dict(mean=[0.0, 0.0], cov=np.eye(2), level=1.0), dict(mean=[np.nan, 0.0], cov=np.eye(2))):
        with pytest.raises(InputError):
            interval_vector_magnitude(**bad)
