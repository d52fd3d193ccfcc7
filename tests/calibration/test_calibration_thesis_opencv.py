"""The thesis's calibration (appendix A lines 6-26, section 3.1.2.2) and the OpenCV cross-check."""

import math

import numpy as np
import pytest

from allsky_core import Camera, Lens, Mount
from allsky_core.calibration import ThesisCalibration, kannala_brandt_opencv, project_points_opencv, thesis_calibration
from allsky_core.errors import BelowHorizonError, InputError


def horizon_points(cam, n=5):
    az = np.linspace(0.3, 2 * np.pi + 0.3, n, endpoint=False)
    p, _ = cam.project(np.stack([np.sin(az), np.cos(az), np.zeros_like(az)], axis=-1))
    return p


def test_reproduces_the_appendix_a_formulas():
    # A circle of radius 120 px centred at MATLAB (128.5, 128.5): l = 120/sqrt(2) = 84.85,
    # imcrop keeps columns round(43.65) = 44 .. round(213.35) = 213, i.e. 170 pixels.
    tc = ThesisCalibration(127.5, 127.5, 120.0, 256, 256)
    assert tc.crop_matlab == (44, 213, 44, 213)
    assert tc.crop_size == (170, 170)
    assert tc.deg_per_px == pytest.approx(180.0 / math.hypot(170, 170))
    # inc_ang = 0 at the crop's pixel round(170 / 2) = 85 (1-based) -> u = 44 - 2 + 85 = 127.
    assert np.allclose(tc.zenith_pixel, [127.0, 127.0])
    inc = tc.inclination_deg(np.array([[127.0 + 50, 127.0]]))
    assert inc[0] == pytest.approx(50 * 180.0 / math.hypot(170, 170))
    # 1.25 correction of the distance (appendix A lines 46-51).
    d = tc.horizontal_distance_m(np.array([[127.0 + 50, 127.0]]), 1000.0)
    assert d[0] == pytest.approx(1.25 * 1000.0 * math.tan(math.radians(inc[0])))


def test_zenith_maps_and_camera_interface():
    tc = ThesisCalibration(127.5, 127.5, 120.0, 256, 256)
    zen, az = tc.zenith_azimuth_maps()
    assert zen.shape == (256, 256)
    assert np.nanmax(np.degrees(zen)) == pytest.approx(90.0, abs=0.6)  # the crop's corners
    assert np.isnan(zen[0, 0])  # outside the crop
    cam = tc.corrected_camera
    p = np.array([[150.0, 100.0]])
    d, ok = cam.unproject(p)
    back, ok2 = cam.project(d)
    assert ok[0] and ok2[0] and np.allclose(back, p, atol=1e-9)
    th, _ = tc.zenith_rad(p, corrected=True)
    zc = math.degrees(math.acos(d[0, 2]))
    assert zc == pytest.approx(math.degrees(th[0]))


@pytest.mark.parametrize("projection", ["equidistant", "equisolid", "orthographic", "stereographic"])
def test_bias_on_each_true_lens(projection):
    """The thesis's zenith angles versus the truth, for horizon points clicked on each lens (FOV 180)."""
    lens = Lens.from_fov(projection, 180.0, 120.0, 256, 256, 127.3, 128.6)
    cam = Camera(lens, Mount())
    tc = thesis_calibration(horizon_points(cam), 256, 256)
    zen_true, _ = cam.zenith_azimuth_maps()
    zen_th, _ = tc.zenith_azimuth_maps()
    ok = np.isfinite(zen_true) & np.isfinite(zen_th)
    bias = np.degrees(zen_th - zen_true)[ok]
    worst = float(np.max(np.abs(bias)))
    # Expected worst bias, analytically: the thesis puts 90 x deg at radius fraction x of the
    # horizon circle, the lens puts g^-1(x g(90 deg)) there.
    x = np.linspace(0.0, 1.0, 2001)
    true_deg = np.degrees(lens.theta(x * lens.radius(math.pi / 2)))
    expected = float(np.max(np.abs(90.0 * x - true_deg)))
    # Plus up to ~1 deg from the crop's integer centre and size (appendix A lines 14-26).
    assert expected - 1.0 <= worst <= expected + 1.0, (worst, expected)


def test_thesis_errors():
    with pytest.raises(InputError, match="circle_radius_px"):
        ThesisCalibration(10.0, 10.0, -1.0, 64, 64)


# -- OpenCV cross-check ------------------------------------------------------------------------------


@pytest.mark.parametrize("k", [(), (0.05,), (-0.03, 0.004), (0.02, -0.01, 0.002, -0.0003)])
def test_polynomial_model_agrees_with_opencv_fisheye_below_90_deg(k):
    lens = Lens.from_fov("polynomial", 190.0, 240.0, 512, 512, 255.2, 257.9, k=k)
    rng = np.random.default_rng(1)
    theta = rng.uniform(0.0, math.radians(89.5), 2000)
    psi = rng.uniform(-math.pi, math.pi, 2000)
    d = np.stack([np.sin(theta) * np.cos(psi), np.sin(theta) * np.sin(psi), np.cos(theta)], axis=-1)
    ours, ok = lens.project(d)
    cv = project_points_opencv(lens, d)
    assert ok.all()
    assert np.max(np.abs(ours - cv)) < 1e-6
    K, D = kannala_brandt_opencv(lens)
    assert K[0, 0] == lens.f_px and np.allclose(D[: len(k)], k)


def test_opencv_rejects_directions_at_or_beyond_90_deg():
    lens = Lens.from_fov("equidistant", 190.0, 240.0, 512, 512)
    with pytest.raises(BelowHorizonError, match="z > 0"):
        project_points_opencv(lens, np.array([[1.0, 0.0, 0.0]]))
    with pytest.raises(InputError, match="Kannala-Brandt"):
        kannala_brandt_opencv(Lens.from_fov("equisolid", 180.0, 240.0, 512, 512))
