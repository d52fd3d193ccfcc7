"""Circle fits: Pratt (thesis appendix F), Taubin, geometric with covariance, RANSAC."""

import numpy as np
import pytest

from allsky_core.calibration import fit_circle_geometric, fit_circle_pratt, fit_circle_robust, fit_circle_taubin
from allsky_core.errors import DegenerateGeometryError, InputError, TooFewPointsError

CENTRE = (130.3, 121.7)
RADIUS = 111.1


def ring(n, sigma, seed, arc=(0.0, 2 * np.pi)):
    rng = np.random.default_rng(seed)
    t = rng.uniform(*arc, n)
    p = np.c_[CENTRE[0] + RADIUS * np.cos(t), CENTRE[1] + RADIUS * np.sin(t)]
    return p + rng.normal(0.0, sigma, p.shape)


@pytest.mark.parametrize("fit", [fit_circle_pratt, fit_circle_taubin, fit_circle_geometric, fit_circle_robust])
def test_exact_points_recover_the_circle(fit):
    c = fit(ring(40, 0.0, 1))
    assert c.cx == pytest.approx(CENTRE[0], abs=1e-8)
    assert c.cy == pytest.approx(CENTRE[1], abs=1e-8)
    assert c.radius_px == pytest.approx(RADIUS, abs=1e-8)


def test_five_clicked_points_as_in_the_thesis():
    # The thesis clicked n = 5 horizon points (appendix A line 9) over part of the circle.
    p = ring(5, 0.0, 2, arc=(0.2, 2.5))
    c = fit_circle_pratt(p)
    assert np.hypot(c.cx - CENTRE[0], c.cy - CENTRE[1]) < 1e-7


def test_algebraic_fits_agree_with_geometric_on_noisy_points():
    p = ring(300, 0.3, 3)
    g = fit_circle_geometric(p)
    for fit in (fit_circle_pratt, fit_circle_taubin):
        c = fit(p)
        assert abs(c.cx - g.cx) < 0.01 and abs(c.radius_px - g.radius_px) < 0.01


def test_geometric_standard_errors_match_the_scatter_over_seeds():
    # 30 noise seeds: z = (estimate - truth) / reported sigma should have unit spread.
    z = []
    for seed in range(30):
        c = fit_circle_geometric(ring(200, 0.2, 100 + seed))
        z.append([(c.cx - CENTRE[0]) / c.sigma_cx, (c.cy - CENTRE[1]) / c.sigma_cy,
                  (c.radius_px - RADIUS) / c.sigma_radius_px])
    std = np.std(np.array(z), axis=0)
    assert np.all((std > 0.7) & (std < 1.4)), std


def test_ransac_ignores_occluders_breaking_the_horizon():
    p = ring(360, 0.1, 4)
    # Trees and a building: 30 % of the points pulled inwards by 3 to 15 px.
    rng = np.random.default_rng(5)
    bad = rng.choice(len(p), 108, replace=False)
    d = p[bad] - CENTRE
    p[bad] -= d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(3, 15, (len(bad), 1))
    plain = fit_circle_geometric(p)
    robust = fit_circle_robust(p)
    assert abs(plain.radius_px - RADIUS) > 1.0  # the occluders do bias an ordinary fit
    assert abs(robust.radius_px - RADIUS) < 0.05
    assert np.hypot(robust.cx - CENTRE[0], robust.cy - CENTRE[1]) < 0.05
    assert not robust.inliers[bad].any()


def test_too_few_points():
    with pytest.raises(TooFewPointsError, match="at least 3 points"):
        fit_circle_pratt([[0, 0], [1, 1]])
    with pytest.raises(TooFewPointsError, match="at least 4"):
        fit_circle_geometric([[0, 0], [1, 1], [2, 0]])


def test_collinear_points():
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        fit_circle_pratt(np.c_[np.arange(10.0), 2 * np.arange(10.0) + 1])
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        fit_circle_robust(np.c_[np.arange(10.0), np.zeros(10)])


def test_bad_shapes_and_values():
    with pytest.raises(InputError, match=r"expected shape \(N, 2\)"):
        fit_circle_taubin(np.zeros((5, 3)))
    with pytest.raises(InputError, match="NaN"):
        fit_circle_pratt([[0, 0], [1, np.nan], [2, 0], [1, 1]])
