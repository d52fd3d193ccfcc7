"""Stereo chain: station GPS error, polynomial k covariance, and the sampled (non-linear) propagation.

Analytic cases (baseline error at the zenith of the midpoint, θ(k) of a
Kannala-Brandt lens), finite differences of the real estimator, and Monte
Carlo with honest tolerances (σ of a sample σ ≈ σ / sqrt(2 n)).
"""

import math

import numpy as np
import pytest

from allsky_core import Camera, Lens
from allsky_core.errors import InputError
from allsky_core.uncertainty import chain as ch
from allsky_core.uncertainty import montecarlo as mc
from allsky_core.uncertainty.nonlinear import robust_sigma


@pytest.fixture(scope="module")
def rig():
    cam = Camera(Lens.from_fov("equidistant", 180.0, 127.0, 256, 256))
    return ch.StereoRig(cam, cam, (0.0, 0.0, 0.0), (500.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def poly():
    return Camera(Lens.from_fov("polynomial", 180.0, 127.0, 256, 256, k=(-0.05, 0.004)))


# -- station position (GPS) error ------------------------------------------------------
def test_baseline_error_at_the_midpoint_zenith(rig):
    """h = B / (tan θA - tan θB): an error σ of B along the baseline gives σh = h / B σ; the point's E moves by σ/2."""
    h, s = 2000.0, 3.0
    pa, pb, _ = rig.project(np.array([[250.0, 0.0, h]]))
    r = ch.stereo_uncertainty(rig, pa, pb, pixel_sigma_px=0.0, cov_position_b=ch.gps_covariance(s, 0.0))
    assert r.sigma[0, 2] == pytest.approx(h / 500.0 * s, rel=1e-5)
    assert r.sigma[0, 0] == pytest.approx(0.5 * s, rel=1e-5)
    assert r.jacobian.shape == (1, 3, 22)


def test_position_jacobian_equals_moving_the_station(rig):
    pts = np.array([[700.0, 900.0, 1500.0]])
    pa, pb, _ = rig.project(pts)
    r = ch.stereo_uncertainty(rig, pa, pb, pixel_sigma_px=0.5, cov_position_a=np.eye(3), cov_position_b=np.eye(3))
    x0 = ch.stereo_points(rig, rig.nominal_inputs(pa, pb))[0]
    for j, (which, axis) in enumerate([(w, a) for w in "ab" for a in range(3)]):
        d = np.zeros(3)
        d[axis] = 0.01
        pos = {"a": np.array(rig.position_a_enu_m), "b": np.array(rig.position_b_enu_m)}
        pos[which] = pos[which] + d
        moved = ch.StereoRig(rig.camera_a, rig.camera_b, tuple(pos["a"]), tuple(pos["b"]))
        x1 = ch.stereo_points(moved, moved.nominal_inputs(pa, pb))[0]
        np.testing.assert_allclose(r.jacobian[0, :, 16 + j], (x1 - x0) / 0.01, rtol=1e-3, atol=1e-6)


def test_gps_error_monte_carlo(rig):
    """Simulated true stations (2 m horizontal, 4 m vertical) vs the propagated σ."""
    pts = np.array([[250.0, 0.0, 1500.0], [1116.0, 1500.0, 1500.0]])
    v = mc.validate_stereo(rig, pts, pixel_sigma_px=0.05, heading_sigma_deg=0.0, tilt_sigma_deg=0.0,
                           gps_sigma_m=(2.0, 4.0), n_trials=800, rng=4)
    assert np.all((v.sigma_ratio > 0.88) & (v.sigma_ratio < 1.12)), v.sigma_ratio
    assert np.all((v.coverage_ellipse >= 0.92) & (v.coverage_ellipse <= 0.98)), v.coverage_ellipse
    # Without the GPS term the base σ would be far too small.
    pa, pb, _ = rig.project(pts)
    no = ch.stereo_uncertainty(rig, pa, pb, pixel_sigma_px=0.05, intervals=False).sigma
    assert np.all(no[:, 2] < 0.6 * v.empirical_sigma_m[:, 2])


def test_gps_bad_input():
    with pytest.raises(InputError, match="horizontal_sigma_m"):
        ch.gps_covariance(-1.0, 2.0)
    with pytest.raises(InputError, match="gps_sigma_m"):
        mc.simulate_stereo_observations(ch.StereoRig(Camera(Lens.from_fov("equidistant", 180.0, 127.0, 256, 256)),
                                                     Camera(Lens.from_fov("equidistant", 180.0, 127.0, 256, 256))),
                                        [0, 0, 1000.0], 10, pixel_sigma_px=1, heading_sigma_deg=0, tilt_sigma_deg=0,
                                        rng=1, gps_sigma_m=(1.0, -2.0))


# -- polynomial lens coefficients -------------------------------------------------------
def test_zenith_derivative_in_k_matches_kannala_brandt(poly):
    """r = f (θ + k1 θ³ + k2 θ⁵) at a fixed pixel: ∂θ/∂k_i = -θ^(2i+1) / (1 + 3 k1 θ² + 5 k2 θ⁴)."""
    k1, k2 = poly.lens.k
    pix = np.array([[127.5 + 70.0, 127.5]])
    q = ch.camera_params(poly, include_k=True)
    assert q.size == 8

    def zen(x):
        return ch.zenith_azimuth_of_pixels(poly, x[:, :2], x[:, 2:])[0][:, None]

    x = np.hstack([pix, q[None]])
    j = ch.jacobian_rows(zen, x, np.r_[1e-3, 1e-3, ch._cal_steps(2)])[0, 0]
    t = zen(x)[0, 0]
    den = 1 + 3 * k1 * t * t + 5 * k2 * t**4
    assert j[2 + 6] == pytest.approx(-t**3 / den, rel=1e-5)
    assert j[2 + 7] == pytest.approx(-t**5 / den, rel=1e-5)


def test_calibration_covariance_with_k():
    names = ["cx", "cy", "f_px", "k1", "k2", "heading_deg", "tilt_east_deg", "tilt_north_deg"]
    var = np.arange(1.0, 9.0)
    c = {"names": names, "matrix": np.diag(var).tolist()}
    six = ch.calibration_covariance(c)
    assert six.shape == (6, 6)
    np.testing.assert_allclose(np.diag(six), [1, 2, 3, 6, 7, 8])
    full = ch.calibration_covariance(c, include_k=True)
    assert full.shape == (8, 8)
    np.testing.assert_allclose(np.diag(full), [1, 2, 3, 6, 7, 8, 4, 5])


def test_polynomial_k_covariance_monte_carlo(poly):
    """True lenses with k drawn from their covariance; estimates with the nominal lens; σ with and without k."""
    rig = ch.StereoRig(poly, poly, (0.0, 0.0, 0.0), (500.0, 0.0, 0.0))
    ck = np.zeros((8, 8))
    ck[6:, 6:] = [[4e-6, -3e-7], [-3e-7, 4e-8]]  # σk1 0.002, σk2 0.0002, correlated
    p = np.array([[1116.0, 1500.0, 1500.0]])
    rng = np.random.default_rng(2)
    n = 600
    q0 = ch.camera_params(poly, include_k=True)
    pix = []
    for pos in (rig.position_a_enu_m, rig.position_b_enu_m):
        q = q0 + rng.multivariate_normal(np.zeros(8), ck, n)
        pix.append(ch.project_rows(poly, np.tile(p - np.asarray(pos), (n, 1)), q)[0])
    est = ch.stereo_points(rig, rig.nominal_inputs(pix[0], pix[1]))
    pa, pb, _ = rig.project(p)
    r = ch.stereo_uncertainty(rig, pa, pb, pixel_sigma_px=0.0, cov_cal_a=ck, cov_cal_b=ck)
    ratio = r.sigma[0] / est.std(axis=0, ddof=1)
    assert np.all((ratio > 0.88) & (ratio < 1.12)), ratio
    with pytest.raises(InputError, match="calibration covariance of shape"):
        ch.stereo_uncertainty(rig, pa, pb, pixel_sigma_px=0.5, cov_cal_a=np.eye(7))


# -- sampled propagation through the stereo chain ---------------------------------------
def test_sampled_propagation_where_first_order_fails(rig):
    """3000 m base at 60° zenith, baseline 500 m (relative σ ~30 %): skewed, heavy-tailed base."""
    h = 3000.0
    p = np.array([250.0 + h * math.tan(math.radians(60)) * 0.5, h * math.tan(math.radians(60)) * math.sqrt(0.75), h])
    pa0, pb0, _ = rig.project(p[None])
    cm = ch.mount_covariance(1.0, 0.5)
    kw = dict(pixel_sigma_px=0.5, cov_cal_a=cm, cov_cal_b=cm)
    r = ch.stereo_uncertainty(rig, pa0, pb0, propagation="sampled", n_samples=4000, rng=1, **kw)
    assert r.method[0] == "sampled"
    assert r.ci95_hi[0, 2] - h > 1.5 * (h - r.ci95_lo[0, 2])  # the long upper tail
    np.testing.assert_allclose(r.first_order_sigma, ch.stereo_uncertainty(rig, pa0, pb0, **kw).sigma)
    np.testing.assert_allclose(r.sigma, r.robust_sigma)
    pa, pb = mc.simulate_stereo_observations(rig, p, 3000, pixel_sigma_px=0.5, heading_sigma_deg=1.0,
                                             tilt_sigma_deg=0.5, rng=7)
    est = ch.stereo_points(rig, rig.nominal_inputs(pa, pb), front_only=True)
    est = est[np.all(np.isfinite(est), axis=1)]
    ratio = r.robust_sigma[0] / robust_sigma(est, axis=0)
    assert np.all((ratio > 0.9) & (ratio < 1.1)), ratio


def test_auto_samples_only_rows_above_the_threshold(rig):
    pts = np.array([[250.0, 0.0, 500.0], [250.0 + 2598.0, 4500.0, 3000.0]])
    pa, pb, _ = rig.project(pts)
    cm = ch.mount_covariance(1.0, 0.5)
    r = ch.stereo_uncertainty(rig, pa, pb, pixel_sigma_px=0.5, cov_cal_a=cm, cov_cal_b=cm, propagation="auto",
                              n_samples=200, rng=2)
    assert list(r.method) == ["first_order", "sampled"]
    np.testing.assert_allclose(r.covariance[0], r.first_order_covariance[0])
    assert np.isnan(r.sample_sigma[0]).all() and np.isfinite(r.sample_sigma[1]).all()
    with pytest.raises(InputError, match="propagation"):
        ch.stereo_uncertainty(rig, pa, pb, pixel_sigma_px=0.5, propagation="second_order")


def test_sampled_coverage_in_the_far_corner(rig):
    h = 3000.0
    p = np.array([[250.0 + h * math.tan(math.radians(60)) * 0.5, h * math.tan(math.radians(60)) * math.sqrt(0.75), h]])
    v = mc.validate_stereo(rig, p, pixel_sigma_px=0.5, heading_sigma_deg=1.0, tilt_sigma_deg=0.5, n_trials=400,
                           rng=3, propagation="sampled", n_samples_truth=2000, n_samples_trial=200,
                           ellipse_intervals=False)
    assert np.all((v.coverage_propagation >= 0.90) & (v.coverage_propagation <= 0.98)), v.coverage_propagation
    assert np.all((v.propagation_robust_ratio > 0.85) & (v.propagation_robust_ratio < 1.15))
    assert v.coverage_gaussian[0, 2] < v.coverage_propagation[0, 2]


def test_front_only_rejects_diverging_rays(rig):
    # Pixels of two rays that diverge (B's ray leans away from A): no estimate, no error.
    pa, pb, _ = rig.project(np.array([[250.0, 0.0, 2000.0]]))
    x = rig.nominal_inputs(pa, pb)
    x[0, 0] += 60.0  # A's ray turned west (image right = west), away from B
    x[0, 2] -= 60.0  # and B's east
    assert np.all(np.isnan(ch.stereo_points(rig, x, front_only=True)))
    outside = rig.nominal_inputs(pa, pb)
    outside[0, 0] = 1000.0
    assert np.all(np.isnan(ch.stereo_points(rig, outside, front_only=True)))


def test_bad_calibration_rows(rig, poly):
    with pytest.raises(InputError, match="expected 6 calibration parameters"):
        ch.directions_of_pixels(rig.camera_a, [[128.0, 128.0]], np.zeros((1, 8)))
    with pytest.raises(InputError, match="6 or 8"):
        ch.directions_of_pixels(poly, [[128.0, 128.0]], np.zeros((1, 7)))
    with pytest.raises(InputError, match="params"):
        ch.camera_with_params(poly, np.r_[ch.camera_params(poly), 0.1])
    with pytest.raises(InputError, match="outside"):
        ch.directions_of_pixels(poly, [[128.0, 128.0]], outside="clip")
    with pytest.raises(InputError, match="n_k"):
        ch.stereo_layout((-1, 0))
    with pytest.raises(InputError, match="22 values"):
        ch.stereo_points(rig, np.zeros((1, 16)), positions=True)


def test_calibration_covariance_with_k_from_a_polynomial_fit(poly):
    """fit_camera (n_k = 2) -> Calibration -> calibration_covariance(include_k=True): the k block is the fit's."""
    from allsky_core.calibration.model import fit_camera
    from allsky_core.calibration.result import Calibration
    from allsky_core.camera import enu_from_zenith_azimuth

    rng = np.random.default_rng(3)
    d = enu_from_zenith_azimuth(np.radians(rng.uniform(3, 88, 30)), np.radians(rng.uniform(0, 360, 30)))
    pix = poly.project(d)[0] + rng.normal(0, 0.5, (30, 2))
    f = fit_camera(d, pix, "polynomial", 256, 256, 180.0, n_k=2, reject_outliers=False)
    cal = Calibration(f.camera, "fit", f.parameter_names, f.parameters, f.covariance)
    c = ch.calibration_covariance(cal, include_k=True)
    names = list(f.parameter_names)
    ik = [names.index("k1"), names.index("k2")]
    np.testing.assert_allclose(c[6:, 6:], np.asarray(f.covariance)[np.ix_(ik, ik)])
    np.testing.assert_allclose(c[2, 6:], np.asarray(f.covariance)[names.index("f_px"), ik])
    assert ch.camera_params(cal, include_k=True).size == 8
