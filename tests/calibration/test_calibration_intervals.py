"""The calibration's intervals: the zenith pixel's full-covariance sigma and the circle/horizon correlation.

The zenith pixel is the principal point moved by the tilt, so its sigma carries the tilt's; where the tilt
is the horizon ring's offset from the image circle (FOV > 180 deg), a circle-centre error moves the
principal point and the tilt in opposite ways and the zenith pixel keeps the horizon's precision.
Analytic images (calib_skysim, 128 px). The figures on rendered study cases are in
``bench/bench_calibration_intervals.py``.
"""

import math

import numpy as np
import pytest

import calib_skysim as S
from allsky_core.calibration import Calibration, auto_calibrate
from allsky_core.calibration.model import camera_to_parameters
from allsky_core.errors import InputError
from allsky_core.pipeline.calibrate import _zenith_pixel_sigmas

LAT, LON, ALT = 53.28, -9.06, 20.0
UTC = "2026-06-21T15:00:00Z"
NAMES = ("cx", "cy", "f_px", "heading_deg", "tilt_east_deg", "tilt_north_deg")


def _cal(cam, sig):
    return Calibration(cam, "test", NAMES, camera_to_parameters(cam), np.diag(np.square(sig)))


def test_zenith_pixel_covariance_adds_the_tilt():
    # Equidistant: the zenith pixel moves by f * tilt [rad] (first order), whatever the heading.
    cam = S.camera("equidistant", 180.0, size=128, heading_deg=37.0)
    s_c, s_t = 0.05, 1.2
    c = _cal(cam, [s_c, s_c, 0.1, 1.0, s_t, s_t]).zenith_pixel_covariance()
    expected = s_c ** 2 + (cam.lens.f_px * math.radians(s_t)) ** 2
    np.testing.assert_allclose(np.diag(c), [expected, expected], rtol=1e-3)
    # Neither the scale nor the heading moves the zenith pixel of a level camera.
    c0 = _cal(cam, [s_c, s_c, 5.0, 30.0, 0.0, 0.0]).zenith_pixel_covariance()
    np.testing.assert_allclose(np.diag(c0), [s_c ** 2, s_c ** 2], rtol=1e-3)
    assert _zenith_pixel_sigmas(_cal(cam, [s_c, s_c, 0.1, 1.0, s_t, s_t])) == pytest.approx(
        (math.sqrt(expected), math.sqrt(expected)), rel=1e-3)


def test_zenith_pixel_covariance_unknown_parts():
    cam = S.camera("equidistant", 180.0, size=128)
    sig = np.array([0.05, 0.05, 0.1, 1.0, np.nan, np.nan])
    c = Calibration(cam, "test", NAMES, camera_to_parameters(cam), np.diag(sig ** 2)).zenith_pixel_covariance()
    assert np.all(np.isnan(c))
    assert _zenith_pixel_sigmas(Calibration(cam, "test", NAMES, camera_to_parameters(cam),
                                            np.diag(sig ** 2))) == (None, None)
    bad = Calibration(cam, "test", ("a", "b"), [0.0, 1.0], np.eye(2))
    with pytest.raises(InputError, match="parameter_names: .* cannot propagate to the zenith pixel"):
        bad.zenith_pixel_covariance()
    assert _zenith_pixel_sigmas(cam) == (None, None)  # a plain camera: no covariance


def test_horizon_tilt_is_anticorrelated_with_the_circle_centre():
    # FOV 190, tilted, no sun (the heading from a compass): the tilt is the horizon's offset from the
    # image circle's centre, so the zenith pixel's sigma stays near the horizon's, below what the
    # principal point and the tilt give as if independent.
    cam = S.camera("equidistant", 190.0, size=128, heading_deg=0.0, tilt_deg=1.5, tilt_azimuth_deg=60.0)
    cal = auto_calibrate(S.render(cam, seed=4, ss=3), {"projection": "equidistant", "fov_deg": 190.0,
                                                        "width": 128, "height": 128},
                         UTC, LAT, LON, ALT, compass_heading_deg=0.0, compass_sigma_deg=1.0)
    c = np.asarray(cal.covariance)
    assert c[0, 4] != 0.0 or c[0, 5] != 0.0  # principal point and tilt are correlated
    zc = cal.zenith_pixel_covariance()
    indep = np.diag(c)[:2] + (cam.lens.f_px * np.radians(np.sqrt(np.diag(c)[4:]))) ** 2
    assert np.all(np.diag(zc) < 0.5 * indep.max())
    zt, _ = cam.project(np.array([0.0, 0.0, 1.0]))
    err = np.asarray(cal.zenith_pixel).ravel() - zt.ravel()
    assert np.all(np.abs(err) <= 3.0 * np.sqrt(np.diag(zc)) + 1e-9), (err, np.sqrt(np.diag(zc)))


def test_a_horizon_near_the_rim_carries_the_blend_in_its_radius():
    # FOV 185 at 128 px: a pixel or so of ground between the horizon and the rim, whose blend moves the
    # whole ring (HORIZON_NEAR_RIM_RADIUS_SYSTEMATIC_PX in the scale); FOV 190 keeps 3 px clear of it.
    from allsky_core.calibration.auto import HORIZON_NEAR_RIM_RADIUS_SYSTEMATIC_PX, HORIZON_RIM_CLEARANCE_PX

    sig = {}
    for fov in (185.0, 190.0):
        cam = S.camera("equidistant", fov, size=128, heading_deg=0.0, tilt_deg=0.0, tilt_azimuth_deg=0.0)
        cal = auto_calibrate(S.render(cam, seed=4, ss=3), {"projection": "equidistant", "fov_deg": fov,
                                                            "width": 128, "height": 128},
                             UTC, LAT, LON, ALT, compass_heading_deg=0.0, compass_sigma_deg=1.0)
        g90 = cal.camera.lens.radius(math.pi / 2) / cal.camera.lens.f_px
        sig[fov] = cal.sigma("f_px") * g90
        near = cal.diagnostics["horizon_margin_px"] < HORIZON_RIM_CLEARANCE_PX
        assert near == (fov == 185.0), cal.diagnostics["horizon_margin_px"]
        assert ("the horizon's radius +-" in cal.diagnostics["tilt_source"]) == near
    assert sig[185.0] >= HORIZON_NEAR_RIM_RADIUS_SYSTEMATIC_PX
    assert sig[190.0] < HORIZON_NEAR_RIM_RADIUS_SYSTEMATIC_PX
    assert HORIZON_NEAR_RIM_RADIUS_SYSTEMATIC_PX == pytest.approx(0.5 / math.sqrt(12.0))


def test_a_horizon_within_the_clearance_all_round_carries_the_blend_in_both_centres():
    # Stereographic 185 at 128 px, level: the horizon 2.5 px inside the rim, every rim point within the
    # 3 px clearance, so none can be left out. The image circle's centre reads the blend as it does
    # within 2 px (HORIZON_NEAR_RIM_SYSTEMATIC_PX), and the horizon's own centre (the zenith pixel) its
    # near-rim term (HORIZON_NEAR_RIM_RADIUS_SYSTEMATIC_PX a component). Before, neither: a FOV 185
    # equisolid camera 2.7 px from its rim at 256 px had its tilt 0.38 deg off at a 0.07 deg sigma.
    from allsky_core.calibration.auto import (CIRCLE_HORIZON_CLEARANCE_PX, HORIZON_NEAR_RIM_RADIUS_SYSTEMATIC_PX,
                                              HORIZON_RIM_CLEARANCE_PX)

    cam = S.camera("stereographic", 185.0, size=128, heading_deg=0.0, tilt_deg=0.0, tilt_azimuth_deg=0.0)
    cal = auto_calibrate(S.render(cam, seed=4, ss=3), {"projection": "stereographic", "fov_deg": 185.0,
                                                        "width": 128, "height": 128},
                         UTC, LAT, LON, ALT, compass_heading_deg=0.0, compass_sigma_deg=1.0)
    d = cal.diagnostics
    assert HORIZON_RIM_CLEARANCE_PX <= d["horizon_margin_px"] < CIRCLE_HORIZON_CLEARANCE_PX
    assert d["image_circle_near_horizon_share"] == 1.0
    assert "the image circle's centre +-" in d["tilt_source"] and "the horizon's centre +-" in d["tilt_source"]
    s_zen = np.sqrt(np.diag(cal.zenith_pixel_covariance()))
    assert np.all(s_zen >= HORIZON_NEAR_RIM_RADIUS_SYSTEMATIC_PX)
    zt, _ = cam.project(np.array([0.0, 0.0, 1.0]))
    assert np.all(np.abs(np.asarray(cal.zenith_pixel).ravel() - zt.ravel()) <= 1.96 * s_zen)


def test_the_image_circle_is_refitted_clear_of_a_horizon_near_the_rim():
    # FOV 190 tilted 2 deg: on one side the horizon comes within 2 px of the rim, whose edge window
    # then holds the horizon's edge; the circle's centre is refitted on the points clear of it, on the
    # radius the lens model gives the rim from the horizon's
    from allsky_core.calibration.auto import CIRCLE_HORIZON_CLEARANCE_PX
    from allsky_core.pipeline.calibrate import _tilt_interval

    cam = S.camera("equidistant", 190.0, size=128, heading_deg=0.0, tilt_deg=2.0, tilt_azimuth_deg=60.0)
    cal = auto_calibrate(S.render(cam, seed=4, ss=3), {"projection": "equidistant", "fov_deg": 190.0,
                                                        "width": 128, "height": 128},
                         UTC, LAT, LON, ALT, compass_heading_deg=0.0, compass_sigma_deg=1.0)
    d = cal.diagnostics
    assert "refitted clear of the horizon" in d["tilt_source"] and d["image_circle"]["method"].endswith(
        "+clear-of-horizon")
    assert 0.05 < d["image_circle_near_horizon_share"] < 0.5 and d["horizon_margin_px"] < CIRCLE_HORIZON_CLEARANCE_PX
    # the centre on the rim's radius from the horizon's, within its sigma (before: 0.9 px off on renders)
    for k in ("cx", "cy"):
        err = cal.values[k] - getattr(cam.lens, k)
        assert abs(err) <= 2.0 * cal.sigma(k) and abs(err) < 0.3, (k, err, cal.sigma(k))
    assert d["image_circle"]["radius_px"] == pytest.approx(
        d["horizon"]["radius_px"] * 95.0 / 90.0)  # equidistant: the rim's radius over the horizon's
    # The tilt's interval: the horizon's own centre carries the near-rim blend (0.14 px a component,
    # 0.2 deg at this focal length), which alone makes it 0.8 deg wide; 1.2 deg before that term.
    lo, hi = _tilt_interval(cal)
    assert lo <= 2.0 <= hi and hi - lo < 1.6
