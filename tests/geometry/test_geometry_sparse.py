"""Sparse two-camera stereo matched on a common horizontal plane (analytic skies, no Mitsuba).

Scenes: box clouds with flat bases (clusters of boxes of different tops, drawn
by ``geometry_skysim.render_boxes``) and a textured layer
(``geometry_skysim.render_plane``); stations 500 m apart east-west. Expected
values are the geometry the images were drawn with.
"""

import math

import numpy as np
import pymap3d
import pytest

import geometry_skysim as sky
from allsky_core.errors import DegenerateGeometryError, ImageShapeError, InputError, NoDetectionError
from allsky_core.geometry.cloudbase_two import (
    cloud_base_stereo_sparse,
    cloud_plane_grid,
    cloud_shape,
    far_outline_band,
    plane_grid_rays,
    rectified_matches,
)
from allsky_core.geometry.planesweep import plane_maps

SITE = (53.33, -9.90, 20.0)
B_ENU = np.array([500.0, 0.0, 0.0])


def pos(e, n, u=0.0):
    return pymap3d.enu2geodetic(e, n, u, *SITE)


def cluster(centre, base, width, seed, n=5):
    """Boxes of one cloud: a common flat base, different footprints and tops."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        w = rng.uniform(0.3, 0.6, 2) * width
        o = rng.uniform(-0.5, 0.5, 2) * (width - w)
        top = base + rng.uniform(0.3, 0.8) * width
        out.append(([centre[0] + o[0] - w[0] / 2, centre[1] + o[1] - w[1] / 2, base],
                    [centre[0] + o[0] + w[0] / 2, centre[1] + o[1] + w[1] / 2, top]))
    return out


#: (centre east/north, base height above A, width) [m]
CLOUDS = [((-900.0, -800.0), 1500.0, 800.0), ((-1900.0, 1500.0), 3000.0, 1200.0)]


@pytest.fixture(scope="module", params=["equidistant", "orthographic"])
def boxes(request):
    cam = sky.camera(request.param, 256)
    bx = sum((cluster(c, h, w, seed=i) for i, (c, h, w) in enumerate(CLOUDS)), [])
    a = sky.render_boxes(cam, [0, 0, 0], bx, ss=2)
    b = sky.render_boxes(cam, B_ENU, bx, ss=2)
    return cam, a, b


def true_base(cam, pixel):
    """Base height of the drawn cloud nearest (in direction) to a pixel of A [m]."""
    d, _ = cam.unproject(np.asarray(pixel, float))
    dirs = [np.array([c[0], c[1], h]) / np.linalg.norm([c[0], c[1], h]) for c, h, _ in CLOUDS]
    return CLOUDS[int(np.argmax([d @ v for v in dirs]))][1]


def test_plane_grid_rays_invert_plane_maps():
    # The ray of a map pixel projects to the very pixel cv2.remap sampled for it.
    for proj in ("equidistant", "equisolid", "orthographic", "stereographic"):
        cam = sky.camera(proj, 128)
        region = np.zeros((128, 128), bool)
        region[30:50, 70:95] = True
        grid = cloud_plane_grid(cam, region)
        for station, h in ((np.zeros(3), 1.0), (B_ENU, 1200.0), (np.array([300.0, -200.0, 15.0]), 2500.0)):
            mu, mv, val = plane_maps(cam, station, h, grid.qe, grid.qn)
            yy, xx = np.nonzero(val)
            rays = plane_grid_rays(grid, np.stack([xx, yy], -1).astype(float), h, station)
            pix, ok = cam.project(rays)
            assert ok.all()
            np.testing.assert_allclose(pix[:, 0], mu[yy, xx], atol=2e-3)
            np.testing.assert_allclose(pix[:, 1], mv[yy, xx], atol=2e-3)


def test_far_outline_band_faces_away_from_the_stations():
    # A disc north of both stations: its far outline is its northern edge.
    cam = sky.camera("equidistant", 128)
    d, ok = cam.unproject(cam.lens.pixel_grid())
    with np.errstate(invalid="ignore", divide="ignore"):
        t = 1500.0 / d[..., 2]
    in_image = ok & (t > 0) & ((t * d[..., 0] - 250.0) ** 2 + (t * d[..., 1] - 2500.0) ** 2 < 400.0**2)
    grid = cloud_plane_grid(cam, in_image)
    e, n = 1500.0 * grid.qe, 1500.0 * grid.qn
    disc = ((e - 250.0) ** 2 + (n - 2500.0) ** 2 < 400.0**2).astype(np.float32)
    band = far_outline_band(disc, grid, 1500.0, (np.zeros(3), B_ENU))
    assert band.sum() > 10
    assert np.all(n[band] > 2500.0)  # the half facing away from both stations (north)
    assert np.all(np.abs(np.hypot(e[band] - 250.0, n[band] - 2500.0) - 400.0) < 5 * 1500.0 * grid.step)


def _labels_to_truth(cam, result):
    return {int(c.cloud.split(":")[1]): true_base(cam, c.pixel) for c in result.clouds}


@pytest.fixture(scope="module")
def box_results(boxes):
    """Median-statistic results with the searched plane and with planes 30 % below / above each base."""
    cam, a, b = boxes
    out = {None: cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU), base_statistic="median")}
    truth = _labels_to_truth(cam, out[None])
    for f in (0.7, 1.3):
        out[f] = cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU), base_statistic="median",
                                          plane_height_m={k: f * h for k, h in truth.items()})
    return out


@pytest.mark.parametrize("plane_factor", [None, 0.7, 1.3])
def test_box_clouds_base(boxes, box_results, plane_factor):
    # Flat bases drawn exactly: the median of the far-outline heights is the base.
    # Measured (equidistant, orthographic; searched plane and +-30 %): -1.7 .. +1.0 %.
    cam, _, _ = boxes
    r = box_results[plane_factor]
    assert r.diagnostics["cloud_shape_test"] == "3d"  # tops above the base: the near outline is higher
    assert len(r.clouds) == 2
    for c in r.clouds:
        h = true_base(cam, c.pixel)
        assert abs(c.height_m - h) / h < 0.03, (c.cloud, c.height_m, h)
        assert c.n_points >= 5 and c.diagnostics["median_miss_m"] < 0.01 * h
        if plane_factor is not None:
            assert c.diagnostics["plane_height_m"] == pytest.approx(plane_factor * h)
    assert r.n_inliers <= r.n_matches
    assert r.diagnostics["n_plane_check"][1] <= r.diagnostics["n_plane_check"][0]
    assert r.residuals.shape == (r.n_inliers,) and np.all(r.residuals >= 0)


@pytest.mark.parametrize("plane_factor", [0.7, 1.3])
def test_wrong_rectification_plane_does_not_move_the_base(boxes, box_results, plane_factor):
    # The plane only guides the matching; heights come from the rays.
    # Measured: at most 1.8 % of the base between the searched plane and a plane 30 % off.
    cam, _, _ = boxes
    ref = {c.cloud: c.height_m for c in box_results[None].clouds}
    for c in box_results[plane_factor].clouds:
        assert abs(c.height_m - ref[c.cloud]) / true_base(cam, c.pixel) < 0.03


def test_box_clouds_default_statistic(boxes):
    # The default (3-D clouds: 0.2 quantile of far-outline heights, chosen for the
    # rounded base edges of rendered cumulus) sits below a sharp flat base:
    # measured -0.1 .. -5.4 % over the four projections.
    cam, a, b = boxes
    r = cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU))
    assert r.diagnostics["base_statistic"] == "quantile" and len(r.clouds) == 2
    for c in r.clouds:
        h = true_base(cam, c.pixel)
        assert -0.07 < (c.height_m - h) / h < 0.01


@pytest.mark.parametrize("h", [1500.0, 3000.0])
def test_layer_flat_and_auto(h):
    field = sky.plane_field(seed=2)
    cam = sky.camera("equidistant", 256)
    a = sky.render_plane(cam, [0, 0, 0], h, field)
    b = sky.render_plane(cam, B_ENU, h, field)
    for cloud_type in ("flat", "auto"):
        r = cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU), cloud_type=cloud_type)
        # the near and far outline of a layer patch are at one height: measured 0.0-0.5 %
        assert r.diagnostics["cloud_shape_test"] == "flat" and abs(r.diagnostics["near_minus_far"]) < 0.01
        assert r.diagnostics["cloud_shape"] == "flat" and r.diagnostics["base_statistic"] == "median"
        # measured 0.0-0.2 % for the scene
        assert abs(r.altitude_m - SITE[2] - h) / h < 0.01
        assert r.n_inliers >= 50
    # the default (isolated 3-D clouds) uses the far outline's 0.2 quantile: low on a layer
    r = cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU))
    assert r.diagnostics["cloud_shape"] == "3d" and r.diagnostics["base_statistic"] == "quantile"


@pytest.fixture(scope="module")
def rotated_b_layer():
    """A textured layer 3000 m up, camera B mounted 1 deg off in heading: (camera, height [m], image A, image B)."""
    field = sky.plane_field(seed=2)
    cam = sky.camera("equidistant", 256)
    h = 3000.0
    a = sky.render_plane(cam, [0, 0, 0], h, field)
    b = sky.render_plane(sky.camera("equidistant", 256, heading_deg=1.0), B_ENU, h, field)
    return cam, h, a, b


def test_rotation_of_b_with_raw_sift(rotated_b_layer):
    # Camera B mounted 1 deg off in heading: on a textured layer the descriptor
    # matches over the whole image recover it (the outline tracks see only the
    # part of the rotation normal to each outline).
    cam, h, a, b = rotated_b_layer
    plain = cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU), matcher="sift_raw", epipolar_threshold_px=3.0,
                                     base_statistic="lower_mode")
    assert abs(plain.altitude_m - SITE[2] - h) / h > 0.03  # the heading error biases these matches
    r = cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU), matcher="sift_raw", refine_rotation=True,
                                 base_statistic="lower_mode")
    assert abs(abs(r.diagnostics["rotation_b_deg"][2]) - 1.0) < 0.1
    assert abs(r.altitude_m - SITE[2] - h) / h < 0.01


def test_rotation_of_b_for_the_plane_matcher_on_a_layer(rotated_b_layer):
    # Same scene, the default matcher on a flat layer: B's rotation comes from the
    # raw SIFT matches (the outline tracks alone recover 0.8 of the 1 deg).
    # Measured: rotation 1.049 deg, base -0.6 %.
    cam, h, a, b = rotated_b_layer
    r = cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU), refine_rotation=True, cloud_type="flat")
    assert r.diagnostics["rotation_from"].startswith("sift_raw")
    assert abs(abs(r.diagnostics["rotation_b_deg"][2]) - 1.0) < 0.1
    assert abs(r.altitude_m - SITE[2] - h) / h < 0.01


def test_rectified_sift_matcher_runs(boxes):
    cam, a, b = boxes
    from allsky_core.geometry._common import cloud_mask, label_clouds

    labels, n = label_clouds(cloud_mask(a, cam))
    mb = cloud_mask(b, cam)
    rm = rectified_matches(a, b, cam, cam, B_ENU, labels, mb, matcher="sift")
    assert len(rm) > 0 and set(np.unique(rm.cloud)) <= set(range(1, n + 1))
    assert np.all(rm.side == -1)
    np.testing.assert_allclose(np.linalg.norm(rm.rays_a, axis=1), 1.0)


def test_cloud_shape_rule():
    h = np.array([100.0, 101, 99, 100, 120, 121, 119, 122])
    cloud = np.ones(8, int)
    side = np.array([1, 1, 1, 1, 0, 0, 0, 0])
    shape, d, per = cloud_shape(h, cloud, side, 1)
    assert shape == "3d" and d == pytest.approx(0.205) and per[1] == pytest.approx(d)
    shape, d, _ = cloud_shape(np.r_[h[:4], h[:4] + 1], cloud, side, 1)
    assert shape == "flat" and d == pytest.approx(0.01)
    assert cloud_shape(h, cloud, np.ones(8, int), 1)[0] == "3d"  # no near outline: isolated clouds
    assert cloud_shape(h, cloud, None, 1)[0] == "unknown"


def test_bad_input():
    cam = sky.camera("equidistant", 128)
    field = sky.plane_field(seed=2)
    a = sky.render_plane(cam, [0, 0, 0], 1500.0, field)
    b = sky.render_plane(cam, B_ENU, 1500.0, field)
    with pytest.raises(InputError, match="matcher: expected"):
        cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU), matcher="orb")
    with pytest.raises(InputError, match="base_statistic: expected"):
        cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU), base_statistic="mean")
    with pytest.raises(InputError, match="base_quantile: expected"):
        cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU), base_statistic="quantile", base_quantile=1.5)
    with pytest.raises(InputError, match="seeds: expected"):
        cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU), seeds="corners")
    with pytest.raises(InputError, match="cloud_type: expected"):
        cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU), cloud_type="cumulus")
    with pytest.raises(InputError, match="track_image: expected"):
        cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU), track_image="rgb")
    with pytest.raises(InputError, match="plane_height_m: expected a positive height"):
        cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU), plane_height_m=-100.0)
    with pytest.raises(DegenerateGeometryError, match="position_b: baseline"):
        cloud_base_stereo_sparse(a, b, cam, cam, SITE, SITE)
    with pytest.raises(ImageShapeError, match="image_b"):
        cloud_base_stereo_sparse(a, b[:, :100], cam, cam, SITE, pos(*B_ENU))
    blank = np.zeros_like(a) + sky.SKY.astype(np.uint8)
    none = np.zeros(a.shape[:2], bool)
    with pytest.raises(NoDetectionError, match="no cloud region"):
        cloud_base_stereo_sparse(blank, blank, cam, cam, SITE, pos(*B_ENU), mask_a=none, mask_b=none)
    # B's only "cloud" is a speck far from A's clouds: nothing to match
    speck = none.copy()
    speck[60:62, 2:4] = True
    with pytest.raises(NoDetectionError, match="image_a/image_b"):
        cloud_base_stereo_sparse(a, blank, cam, cam, SITE, pos(*B_ENU), mask_b=speck)
    assert math.isfinite(cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(*B_ENU)).altitude_m)
