"""Cloud-top height (allsky_core.geometry.cloudtop): the dome geometry of the XOR exclusion on analytic skies.

Paraboloid and half-ellipsoid domes and a box are ray-cast exactly (no
Mitsuba) through small fisheye images; the estimators get the true base.
Truth is the dome's apex; relative errors are of the top's height above the
stations (the scorer's reference, ``synth/harness/score.py``).
"""

from __future__ import annotations

import numpy as np
import pymap3d
import pytest

import geometry_skysim as sky
from allsky_core.errors import InputError, NoDetectionError
from allsky_core.geometry import cloud_top_xor

SITE0 = (53.33, -9.90, 0.0)
B_POS = pymap3d.enu2geodetic(500.0, 0.0, 0.0, *SITE0)


def render_dome(cam, station_enu, centre, base_m, height_m, radius_m, shape="paraboloid", ss=2):
    """uint8 RGB image of one dome cloud: flat base disc (grey 150), curved top (white 235).

    ``shape`` is ``"paraboloid"`` (z = H (1 - rho^2 / R^2)) or ``"ellipsoid"``
    (z = H sqrt(1 - rho^2 / R^2)), above the base plane.
    """
    h, w = cam.lens.height, cam.lens.width
    off = (np.arange(ss) + 0.5) / ss - 0.5
    acc = np.zeros((h, w, 3))
    grid = cam.lens.pixel_grid()
    o = np.asarray(station_enu, float) - [centre[0], centre[1], base_m]
    for du in off:
        for dv in off:
            d, valid = cam.unproject(grid + [du, dv])
            col = np.where(valid[..., None], sky.SKY, 0.0)
            dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                tb = -o[2] / dz
                xb, yb = o[0] + tb * dx, o[1] + tb * dy
                base_hit = valid & (tb > 0) & (xb**2 + yb**2 <= radius_m**2)
                if shape == "paraboloid":
                    k = height_m / radius_m**2
                    a = k * (dx**2 + dy**2)
                    b = 2 * k * (o[0] * dx + o[1] * dy) + dz
                    c = k * (o[0] ** 2 + o[1] ** 2) + o[2] - height_m
                else:  # ellipsoid: (x^2 + y^2) / R^2 + z^2 / H^2 = 1
                    a = (dx**2 + dy**2) / radius_m**2 + dz**2 / height_m**2
                    b = 2 * ((o[0] * dx + o[1] * dy) / radius_m**2 + o[2] * dz / height_m**2)
                    c = (o[0] ** 2 + o[1] ** 2) / radius_m**2 + o[2] ** 2 / height_m**2 - 1
                disc = b * b - 4 * a * c
                t = (-b - np.sqrt(disc)) / (2 * a)
                z = o[2] + t * dz
                top_hit = valid & (disc >= 0) & (t > 0) & (z >= 0)
            col = np.where(top_hit[..., None], 235.0, col)
            col = np.where(base_hit[..., None], 150.0, col)
            acc += col
    return np.clip(np.round(acc / ss**2), 0, 255).astype(np.uint8)


def _pixel(cam, p):
    pix, _ = cam.project(np.asarray(p, float) / np.linalg.norm(p))
    return pix


def _run(shape, centre, base=1500.0, height=700.0, radius=350.0, size=192, proj="equidistant", **kw):
    cam = sky.camera(proj, size)
    ia = render_dome(cam, [0, 0, 0], centre, base, height, radius, shape)
    ib = render_dome(cam, [500, 0, 0], centre, base, height, radius, shape)
    pix = _pixel(cam, [centre[0], centre[1], base])
    return cloud_top_xor(ia, ib, cam, cam, SITE0, B_POS, base, pix, geometry="dome", **kw)


@pytest.mark.parametrize("proj", ["equidistant", "orthographic"])
def test_dome_paraboloid_beside_both_cameras(proj):
    # the cloud is NOT between the cameras (fig. 2.6's case): both see the same side
    top = 1500.0 + 700.0
    r = _run("paraboloid", (-900.0, -700.0), proj=proj)
    assert r.method == "xor_exclusion"
    assert abs(r.top_altitude_m - top) / top < 0.06
    assert r.interval_m[0] <= top <= r.interval_m[1]
    assert r.diagnostics["side_seen_by"] == "A+B"
    # the interval runs from a box-shaped to a cone-shaped top
    assert r.interval_m[0] < r.diagnostics["vertical_side_altitude_m"] <= r.diagnostics["dome_altitude_m"] < r.interval_m[1]


def test_dome_ellipsoid_between_cameras_within_goal():
    # a rounder top than the model's paraboloid: the estimate is high, the interval still holds the truth
    top = 1500.0 + 700.0
    r = _run("ellipsoid", (250.0, 1200.0))
    assert r.diagnostics["between_cameras"]
    assert abs(r.top_altitude_m - top) / top < 0.15
    assert r.interval_m[0] <= top <= r.interval_m[1]


def test_thesis_geometry_is_kept_and_low_beside_the_cameras():
    top = 2200.0
    cam = sky.camera("equidistant", 192)
    centre = (-900.0, -700.0)
    ia = render_dome(cam, [0, 0, 0], centre, 1500.0, 700.0, 350.0)
    ib = render_dome(cam, [500, 0, 0], centre, 1500.0, 700.0, 350.0)
    pix = _pixel(cam, [centre[0], centre[1], 1500.0])
    old = cloud_top_xor(ia, ib, cam, cam, SITE0, B_POS, 1500.0, pix)  # default: the thesis's reading
    new = cloud_top_xor(ia, ib, cam, cam, SITE0, B_POS, 1500.0, pix, geometry="dome")
    assert old.method == "xor_exclusion_thesis"
    assert old.top_altitude_m < top  # the P2-P3 middle is low for a dome beside both cameras
    assert abs(new.top_altitude_m - top) < abs(old.top_altitude_m - top)


def test_box_lies_at_the_low_end():
    # a flat-topped box: the dome model overestimates it, the interval's low end is the box
    cam = sky.camera("equidistant", 192)
    box = ([1200, -300, 1500], [1800, 300, 2200])
    ia = sky.render_boxes(cam, [0, 0, 0], [box], ss=2)
    ib = sky.render_boxes(cam, [500, 0, 0], [box], ss=2)
    pix = _pixel(cam, [1500.0, 0.0, 1500.0])
    r = cloud_top_xor(ia, ib, cam, cam, SITE0, B_POS, 1500.0, pix, geometry="dome")
    assert r.interval_m[0] <= 2200 <= r.interval_m[1]
    assert r.top_altitude_m > 2200
    assert abs(r.diagnostics["vertical_side_altitude_m"] - 2200) / 2200 < 0.05


def test_base_sigma_and_outline_widen_and_shift():
    plain = _run("paraboloid", (-900.0, -700.0), size=128)
    wide = _run("paraboloid", (-900.0, -700.0), size=128, cloud_base_sigma_m=50.0)
    assert wide.interval_m[0] < plain.interval_m[0] and wide.interval_m[1] > plain.interval_m[1]
    # the base sigma only re-weights the two cameras' estimates
    assert wide.top_altitude_m == pytest.approx(plain.top_altitude_m, rel=0.02)
    # an outline above the base moves the centre, and with it the top, outwards
    up = _run("paraboloid", (-900.0, -700.0), size=128, outline_altitude_m=1600.0)
    assert up.top_altitude_m > plain.top_altitude_m
    assert up.diagnostics["a_outline_scale"] == pytest.approx(1600.0 / 1500.0)


def test_overhead_sheet_has_no_side():
    cam = sky.camera("equidistant", 128)
    flat = ([-300, -300, 1500], [800, 300, 1501])
    ia = sky.render_boxes(cam, [0, 0, 0], [flat], ss=1)
    ib = sky.render_boxes(cam, [500, 0, 0], [flat], ss=1)
    pix = _pixel(cam, [250.0, 0.0, 1500.0])
    with pytest.raises(NoDetectionError, match="no cloud side.*A: under the cloud"):
        cloud_top_xor(ia, ib, cam, cam, SITE0, B_POS, 1500.0, pix, geometry="dome")


@pytest.mark.parametrize("kw, match", [
    ({"geometry": "cone"}, "geometry: expected 'dome' or 'thesis'"),
    ({"cloud_base_sigma_m": -1.0}, "cloud_base_sigma_m: expected a non-negative"),
    ({"outline_altitude_m": 1000.0}, "outline_altitude_m: expected an altitude at or above"),
    ({"outline_rise": 2.0}, "outline_rise: expected a fraction"),
])
def test_bad_options_are_named(kw, match):
    cam = sky.camera("equidistant", 64)
    img = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(InputError, match=match):
        cloud_top_xor(img, img, cam, cam, SITE0, B_POS, 1500.0, (32, 32), **kw)


def test_direct_elevation_with_dome_geometry():
    from allsky_core.geometry import cloud_top_direct

    cam = sky.camera("equidistant", 192)
    centre, base, height, radius = (-900.0, -700.0), 1500.0, 700.0, 350.0
    ia = render_dome(cam, [0, 0, 0], centre, base, height, radius)
    pix = _pixel(cam, [centre[0], centre[1], base])
    dist = float(np.hypot(*centre))
    plain = cloud_top_direct(ia, cam, SITE0, pix, dist)
    dome = cloud_top_direct(ia, cam, SITE0, pix, dist, cloud_base_altitude_m=base, half_width_m=radius)
    top = base + height
    # plain: the ray over the top at the centre's distance, above the apex of a dome
    assert plain.top_altitude_m > top
    assert abs(dome.top_altitude_m - top) / top < 0.06
    assert base <= dome.interval_m[0] <= top <= dome.interval_m[1]
    assert dome.diagnostics["box_altitude_m"] < top < dome.diagnostics["cone_altitude_m"] + 50.0
    with pytest.raises(InputError, match="give both"):
        cloud_top_direct(ia, cam, SITE0, pix, dist, half_width_m=radius)


def test_view_near_the_zenith_is_left_out():
    # B is nearly under the cloud (its ray over the top within 10 deg of the zenith); A sees it obliquely
    top = 1500.0 + 700.0
    r = _run("paraboloid", (500.0, 550.0), radius=300.0)
    assert r.diagnostics["steep_camera_dropped"] == "B"
    assert r.diagnostics["side_seen_by"] == "A"
    assert abs(r.top_altitude_m - top) / top < 0.15  # one oblique view: about +9 % here
    assert r.interval_m[0] <= top <= r.interval_m[1]
