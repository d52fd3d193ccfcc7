"""The relative heading of a pair from textured keypoints on a common sky plane (analytic layer, no Mitsuba).

A textured cloud layer at 1000 m over two stations 101 m apart north-south (the WAHRSIS pair's
baseline), B mounted at 20 deg and started 3 deg off, as from a sun heading.
"""

import sys
from pathlib import Path

import numpy as np
import pymap3d
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))

import geometry_skysim as sky

from allsky_core.calibration.relative import _turned_camera
from allsky_core.calibration.relative_keypoints import (
    fit_rotation,
    heading_from_keypoints,
)
from allsky_core.errors import InputError, NoDetectionError

SITE = (1.34, 103.68, 20.0)
B_ENU = np.array([-2.3, 101.4, 0.0])
HEADING_B = 20.0
LAYER_M = 1000.0


def pos(e, n, u=0.0):
    return tuple(float(v) for v in pymap3d.enu2geodetic(e, n, u, *SITE))


@pytest.fixture(scope="module")
def layer():
    field = sky.plane_field(cover=0.6, seed=3, blob_m=300.0)
    cam_a = sky.camera("equisolid", 256)
    cam_b = sky.camera("equisolid", 256, heading_deg=HEADING_B)
    img_a = sky.render_plane(cam_a, [0.0, 0.0, 0.0], LAYER_M, field)
    img_b = sky.render_plane(cam_b, B_ENU, LAYER_M, field)
    mask_a = img_a[..., 0] > 100
    mask_b = img_b[..., 0] > 100
    return cam_a, cam_b, img_a, img_b, mask_a, mask_b


def _fit(layer, offset_deg, **kw):
    cam_a, cam_b, img_a, img_b, mask_a, mask_b = layer
    start = _turned_camera(cam_b, -offset_deg)
    return heading_from_keypoints(img_b, start, img_a, cam_a, pos(*B_ENU), SITE, mask=mask_b, partner_mask=mask_a,
                                  partner_name="A", **kw)


@pytest.mark.parametrize("offset", [3.0, -4.0])
def test_keypoints_recover_the_turn(layer, offset):
    r = _fit(layer, offset)
    err = (r.heading_deg - HEADING_B + 180.0) % 360.0 - 180.0
    # tolerance set before the run: a tenth of a degree (a pixel spans 0.7 deg here)
    assert abs(err) < 0.1, r.diagnostics
    assert abs(err) < 2.0 * r.sigma_turn_deg
    assert r.turn_deg == pytest.approx(offset, abs=0.1)
    assert r.diagnostics["n_inliers"] >= 100 and r.diagnostics["n_blocks"] >= 5
    assert 0.0 < r.sigma_turn_deg < 0.3


def test_keypoints_do_not_depend_on_the_start(layer):
    a, b = _fit(layer, 3.0), _fit(layer, -4.0)
    assert a.heading_deg == pytest.approx(b.heading_deg, abs=0.05)


def test_three_dof_fit_reads_no_relative_tilt(layer):
    r = _fit(layer, 3.0, dof=3)
    assert abs(r.heading_deg - HEADING_B) < 0.1
    assert np.all(np.abs(r.diagnostics["relative_tilt_deg"]) < 0.2)


def test_fit_rotation_recovers_a_small_rotation():
    rng = np.random.default_rng(1)
    b = np.array([0.0, 100.0, 0.0])
    pts = np.column_stack([rng.uniform(-2000, 2000, 200), rng.uniform(-2000, 2000, 200), rng.uniform(800, 2000, 200)])
    ra = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    rb = (pts - b) / np.linalg.norm(pts - b, axis=1, keepdims=True)
    from allsky_core.geometry.cloudbase_two import _rodrigues

    w_true = np.radians([0.3, -0.2, 1.5])
    rb_wrong = rb @ _rodrigues(-w_true).T  # B's rays as a camera rotated by -w would report them
    w, cov, rms = fit_rotation(ra, rb_wrong, b)
    np.testing.assert_allclose(w, w_true, atol=1e-6)
    assert rms < 1e-9


def test_clustered_matches_are_refused(layer):
    cam_a, cam_b, img_a, img_b, mask_a, mask_b = layer
    vv, uu = np.mgrid[0:256, 0:256]
    small = np.hypot(uu - 127.5, vv - 127.5) < 38.0  # the zenith cap inside 25 deg: one block of the sky
    with pytest.raises(NoDetectionError, match="block"):
        heading_from_keypoints(img_b, cam_b, img_a, cam_a, pos(*B_ENU), SITE, mask=mask_b, partner_mask=small & mask_a,
                               min_inliers=10)


def test_bad_input(layer):
    cam_a, cam_b, img_a, img_b, mask_a, mask_b = layer
    with pytest.raises(InputError, match="dof"):
        heading_from_keypoints(img_b, cam_b, img_a, cam_a, pos(*B_ENU), SITE, dof=2)
    with pytest.raises(InputError):
        heading_from_keypoints(img_b[:100], cam_b, img_a, cam_a, pos(*B_ENU), SITE)
    with pytest.raises(InputError, match="rounds"):
        heading_from_keypoints(img_b, cam_b, img_a, cam_a, pos(*B_ENU), SITE, rounds=0)
