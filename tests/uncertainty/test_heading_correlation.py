"""Two headings fitted together reach the base by their difference's sigma, not by their own.

A textured layer at 1000 m (analytic render, no Mitsuba) over two stations 101 m apart. B's
heading is A's plus the turn: a common turn of both stations moves the cloud points, not their
height, so after :func:`allsky_core.pipeline.calibrate.joint_pair_headings` (two sun headings of
+-3.8 deg, a relative heading of +-0.2 deg) the base's calibration sigma must follow the 0.2 deg.
"""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))

import geometry_skysim as sky

from allsky_core.calibration.relative import _turned_camera
from allsky_core.calibration.result import Calibration
from allsky_core.errors import InputError
from allsky_core.geometry.cloudbase_two import triangulate_matches
from allsky_core.pipeline import uncertainty as hu
from allsky_core.pipeline.calibrate import _with_heading_covariance, joint_pair_headings
from allsky_core.uncertainty.estimates import (
    heading_cross_covariance,
    stereo_cloud_uncertain_from_points,
)

B_ENU = np.array([-2.3, 101.4, 0.0])
LAYER_M = 1000.0
SUN_SIGMA = 3.8
REL_SIGMA = 0.2


def cal(cam, heading_sigma):
    names = ("cx", "cy", "f_px", "heading_deg", "tilt_east_deg", "tilt_north_deg")
    lens = cam.lens
    cov = np.diag([0.0, 0.0, 0.0, heading_sigma**2, 0.0, 0.0])
    return Calibration(cam, "auto", names, np.array([lens.cx, lens.cy, lens.f_px, cam.mount.heading_deg, 0.0, 0.0]),
                       cov)


@pytest.fixture(scope="module")
def rendered():
    field = sky.plane_field(cover=0.6, seed=3, blob_m=300.0)
    cam_a = sky.camera("equisolid", 256)
    cam_b = sky.camera("equisolid", 256, heading_deg=20.0)
    img_a = sky.render_plane(cam_a, [0.0, 0.0, 0.0], LAYER_M, field)
    d, ok = cam_a.unproject(cam_a.lens.pixel_grid())
    cloud = (img_a[..., 0] > 100) & ok & (d[..., 2] > math.cos(math.radians(60.0)))
    vv, uu = np.nonzero(cloud)
    pix = np.column_stack([uu, vv]).astype(float)[::40]
    return cam_a, cam_b, pix


def test_a_common_turn_moves_points_not_heights(rendered):
    cam_a, cam_b, pix_a = rendered
    d, _ = cam_a.unproject(pix_a)
    pts = d * (LAYER_M / d[:, 2:3])
    pix_b, ok = cam_b.project(pts - B_ENU)
    p0, _, _ = triangulate_matches(pix_a[ok], pix_b[ok], cam_a, cam_b, np.zeros(3), B_ENU)
    both, _, _ = triangulate_matches(pix_a[ok], pix_b[ok], _turned_camera(cam_a, 3.0), _turned_camera(cam_b, 3.0),
                                     np.zeros(3), B_ENU)
    one, _, _ = triangulate_matches(pix_a[ok], pix_b[ok], cam_a, _turned_camera(cam_b, 3.0), np.zeros(3), B_ENU)
    np.testing.assert_allclose(p0[:, 2], LAYER_M, rtol=1e-6)
    # Turning both by 3 deg moves the points by about 3 deg of their range; the heights change only
    # because the (GPS) baseline does not turn with them (measured: median 1.3 %).
    dh_both = np.median(np.abs(both[:, 2] - LAYER_M))
    dh_one = np.median(np.abs(one[:, 2] - LAYER_M))
    assert np.median(np.hypot(*(both[:, :2] - p0[:, :2]).T)) > 20.0
    assert dh_both < 0.02 * LAYER_M
    # turning B alone by the same angle: the heights go
    assert dh_one > 10.0 * dh_both


def test_base_sigma_follows_the_relative_heading(rendered):
    cam_a, cam_b, pix_a = rendered
    x, y, cov = joint_pair_headings(0.0, SUN_SIGMA, 20.0, SUN_SIGMA, 20.0, REL_SIGMA)
    sx, sy = math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1])
    assert sx > 2.5 and sy > 2.5  # each heading stays as uncertain as the suns' mean
    cal_a = _with_heading_covariance(cal(cam_a, sx), "B", cov[0, 1])
    cal_b = _with_heading_covariance(cal(cam_b, sy), "A", cov[0, 1])
    c_ab = hu.heading_cross_covariance_deg2(cal_a, "B")
    assert c_ab == pytest.approx(cov[0, 1]) and hu.heading_cross_covariance_deg2(cal_a, "C") == 0.0

    def sigma(ca, cb, c):
        u = hu.stereo_common_uncertainty(ca, cb, (0.0, 0.0, 0.0), tuple(B_ENU), pix_a, LAYER_M, 0.5,
                                         propagation="first_order", heading_cov_ab_deg2=c)
        return u["sigma_m"]

    correlated = sigma(cal_a, cal_b, c_ab)
    independent = sigma(cal_a, cal_b, 0.0)
    # the same relative heading sigma on B alone (A exact): what the base must show
    relative_only = sigma(cal(cam_a, 0.0), cal(cam_b, math.sqrt(cov[0, 0] + cov[1, 1] - 2 * cov[0, 1])), 0.0)
    assert correlated == pytest.approx(relative_only, rel=0.02)
    assert independent > 10.0 * correlated
    assert correlated < 0.05 * LAYER_M


def test_sampled_propagation_carries_the_correlation(rendered):
    cam_a, cam_b, pix_a = rendered
    _, _, cov = joint_pair_headings(0.0, SUN_SIGMA, 20.0, SUN_SIGMA, 20.0, REL_SIGMA)
    d, _ = cam_a.unproject(pix_a[:30])
    pts = d * (LAYER_M / d[:, 2:3])
    ca, cb = cal(cam_a, math.sqrt(cov[0, 0])), cal(cam_b, math.sqrt(cov[1, 1]))
    kw = dict(pixel_sigma_px=0.5, propagation="sampled", n_samples=300, rng=1)
    with_c = stereo_cloud_uncertain_from_points(pts, ca, cb, (0, 0, 0), tuple(B_ENU),
                                                cov_cal_ab=heading_cross_covariance(cov[0, 1]), **kw)
    without = stereo_cloud_uncertain_from_points(pts, ca, cb, (0, 0, 0), tuple(B_ENU), **kw)
    assert with_c["cloud_base_altitude_m"].sigma < 0.2 * without["cloud_base_altitude_m"].sigma


def test_an_impossible_cross_covariance_is_refused(rendered):
    cam_a, cam_b, pix_a = rendered
    d, _ = cam_a.unproject(pix_a[:10])
    pts = d * (LAYER_M / d[:, 2:3])
    with pytest.raises(InputError, match="cov_cal_ab"):
        stereo_cloud_uncertain_from_points(pts, cal(cam_a, 1.0), cal(cam_b, 1.0), (0, 0, 0), tuple(B_ENU),
                                           pixel_sigma_px=0.5, cov_cal_ab=heading_cross_covariance(2.0))
