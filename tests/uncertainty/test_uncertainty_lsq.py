"""Least-squares precision (seed 001): variance factor, parameter covariance, bundle with control directions."""


import numpy as np
import pytest

from allsky_core import Camera, Lens
from allsky_core.errors import DegenerateGeometryError, InputError, TooFewPointsError
from allsky_core.uncertainty import chain as ch
from allsky_core.uncertainty import lsq, studies


@pytest.fixture(scope="module")
def cam():
    return Camera(Lens.from_fov("equidistant", 190.0, 250.0, 512, 512))


def test_adjust_linear_regression_matches_closed_form():
    """Straight line y = a + b t: Gauss-Newton gives the OLS solution, σ̂0² = RSS/(n-2), C = σ̂0² (AᵀPA)⁻¹."""
    rng = np.random.default_rng(0)
    t = np.linspace(0, 10, 40)
    y = 2.0 + 0.5 * t + rng.normal(0, 0.3, t.size)
    r = lsq.adjust(lambda x: x[0] + x[1] * t, y, [0.0, 0.0], sigma_obs=0.3, names=("a", "b"))
    A = np.stack([np.ones_like(t), t], axis=1)
    x, rss = np.linalg.lstsq(A, y, rcond=None)[:2]
    np.testing.assert_allclose(r.params, x, rtol=1e-8)
    s0 = float(rss[0]) / 0.3**2 / (t.size - 2)
    assert r.sigma0_sq == pytest.approx(s0, rel=1e-6)
    np.testing.assert_allclose(r.covariance, s0 * 0.3**2 * np.linalg.inv(A.T @ A), rtol=1e-6)
    np.testing.assert_allclose(r.covariance_apriori, 0.3**2 * np.linalg.inv(A.T @ A), rtol=1e-6)
    assert r.dof == 38 and r.converged


def test_triangulation_variance_factor_and_covariance_monte_carlo(cam):
    """Three stations: mean σ̂0² ≈ 1 and the a-priori covariance matches the scatter of the estimates."""
    pos = np.array([[0.0, 0, 0], [1000.0, 0, 0], [0.0, 1000.0, 0]])
    p = np.array([500.0, 300.0, 2000.0])
    pix = np.stack([cam.project((p - o)[None])[0][0] for o in pos])
    rng = np.random.default_rng(1)
    s0, est = [], []
    for _ in range(150):
        r = lsq.triangulate_lsq([cam] * 3, pos, pix + rng.normal(0, 0.5, pix.shape), sigma_px=0.5)
        s0.append(r.sigma0_sq)
        est.append(r.params)
    assert r.dof == 3
    assert np.mean(s0) == pytest.approx(1.0, abs=0.2)  # E[σ̂0²] = 1; σ of the mean of 150 χ²₃/3 ≈ 0.07
    np.testing.assert_allclose(np.std(est, axis=0, ddof=1), r.sigma_apriori, rtol=0.15)


def test_triangulation_lsq_agrees_with_chain_first_order(cam):
    """Two views: the LSQ a-priori σ equals the pixel-only first-order σ of the ray-intersection chain."""
    rig = ch.StereoRig(cam, cam, (0, 0, 0), (1000.0, 0, 0))
    p = np.array([[200.0, 600.0, 1500.0]])
    pa, pb, _ = rig.project(p)
    r = lsq.triangulate_lsq([cam, cam], np.array([rig.position_a_enu_m, rig.position_b_enu_m]),
                            np.vstack([pa, pb]), sigma_px=0.5)
    c = ch.stereo_uncertainty(rig, pa, pb, pixel_sigma_px=0.5, intervals=False)
    np.testing.assert_allclose(r.sigma_apriori, c.sigma[0], rtol=0.05)


def test_bundle_uncalibrated_never_more_precise(cam):
    rows = studies.calibration_study(size_px=256, n_control=16)
    by = {(r["layout"], r["camera"], r["point"]): r for r in rows}
    for layout in ("spread", "concentrated"):
        for point in ("zenith", "across_30", "across_60", "along_60"):
            c, u = by[(layout, "calibrated", point)], by[(layout, "uncalibrated", point)]
            # adding unknowns can only increase the a-priori variances
            assert u["sigma_up_m"] >= c["sigma_up_m"] * (1 - 1e-9)
    # concentrated control near the zenith cannot separate tilt from the principal point
    assert by[("concentrated", "uncalibrated", "zenith")]["sigma_cam0"]["tilt_east_deg"] > \
        3 * by[("spread", "uncalibrated", "zenith")]["sigma_cam0"]["tilt_east_deg"]


def test_systematic_errors_raise_the_variance_factor():
    """Pixel σ 0.2 px; unmodelled distortion of ~2 px at 80° and a 1° / 0.5° mounting offset."""
    rows = studies.error_type_study(size_px=256, sigma_px=0.2, n_repeats=2, n_control=12)
    by = {(r["errors"], r["scheme"]): r for r in rows}
    assert by[("none", "calibrated")]["rms_error_up_m"] < 1e-6
    for scheme in ("calibrated", "uncalibrated"):
        assert by[("random", scheme)]["mean_sigma0_sq"] == pytest.approx(1.0, abs=0.35)
    # unmodelled distortion shows in the residuals of the self-calibrating adjustment (σ̂0² ≫ 1) ...
    assert by[("random+systematic", "uncalibrated")]["mean_sigma0_sq"] > 2.0
    # ... but not for a calibrated lens, where the adjusted mount absorbs the mounting offset
    assert by[("random+systematic", "calibrated")]["mean_sigma0_sq"] == pytest.approx(1.0, abs=0.35)
    assert by[("systematic", "calibrated")]["rms_error_up_m"] < 1e-3
    # without any adjustment the mounting offset biases the cloud base far beyond its a-priori σ
    assert by[("systematic", "nominal")]["rms_error_up_m"] > 4 * by[("systematic", "calibrated")]["sigma_up_apriori_m"]
    assert by[("systematic", "uncalibrated")]["rms_error_up_m"] < by[("systematic", "nominal")]["rms_error_up_m"] / 3


def test_lsq_errors(cam):
    with pytest.raises(TooFewPointsError, match="observations"):
        lsq.adjust(lambda x: x, [1.0], [0.0, 0.0], sigma_obs=1.0)
    with pytest.raises(InputError, match="sigma_obs"):
        lsq.adjust(lambda x: x, [1.0, 2.0], [0.0, 0.0], sigma_obs=0.0)
    with pytest.raises(DegenerateGeometryError, match="singular"):
        lsq.adjust(lambda x: np.array([x[0] + x[1], x[0] + x[1], x[0] + x[1]]), [1.0, 1.0, 1.0], [0.0, 0.0], sigma_obs=1.0)
    with pytest.raises(TooFewPointsError, match="2 views"):
        lsq.triangulate_lsq([cam], np.zeros((1, 3)), np.zeros((1, 2)), sigma_px=0.5)
    with pytest.raises(InputError, match="sigma_px"):
        lsq.triangulate_lsq([cam, cam], np.array([[0, 0, 0], [100.0, 0, 0]]), np.full((2, 2), 255.0), sigma_px=-1)
