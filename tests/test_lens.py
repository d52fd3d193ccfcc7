"""Lens models: round trips, the optical axis, at and beyond 90 deg, image circle, errors."""

import math

import numpy as np
import pytest

from allsky_core import BelowHorizonError, Camera, InputError, Lens, Mount  # noqa: F401
from allsky_core.camera import enu_from_zenith_azimuth, zenith_azimuth_from_enu
from allsky_core.lens import FISHEYE_PROJECTIONS, radius_from_theta

CASES = [
    ("equidistant", 190.0, ()),
    ("equisolid", 190.0, ()),
    ("orthographic", 180.0, ()),
    ("stereographic", 190.0, ()),
    ("rectilinear", 120.0, ()),
    ("polynomial", 200.0, (0.02, -0.003, 0.0002)),
]


def _hemisphere(n, theta_max, seed=0):
    rng = np.random.default_rng(seed)
    theta = np.arccos(rng.uniform(math.cos(theta_max), 1.0, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)


@pytest.mark.parametrize("projection,fov,k", CASES)
class TestLens:
    def test_round_trip_directions(self, projection, fov, k):
        lens = Lens.from_fov(projection, fov, 240.0, 512, 512, k=k)
        d = _hemisphere(2000, lens.theta_max_rad)
        px, valid = lens.project(d)
        assert valid.all()
        back, v2 = lens.unproject(px)
        assert v2.all()
        np.testing.assert_allclose(back, d, atol=1e-9)

    def test_round_trip_pixels(self, projection, fov, k):
        lens = Lens.from_fov(projection, fov, 240.0, 512, 512, k=k)
        grid = lens.pixel_grid().reshape(-1, 2)
        d, valid = lens.unproject(grid)
        px, v2 = lens.project(d[valid])
        assert v2.all()
        np.testing.assert_allclose(px, grid[valid], atol=1e-7)

    def test_optical_axis_maps_to_principal_point(self, projection, fov, k):
        lens = Lens.from_fov(projection, fov, 200.0, 400, 300, cx=210.5, cy=140.25, k=k)
        px, valid = lens.project([0.0, 0.0, 1.0])
        assert valid
        np.testing.assert_allclose(px, [210.5, 140.25])

    def test_image_circle_radius(self, projection, fov, k):
        lens = Lens.from_fov(projection, fov, 240.0, 512, 512, k=k)
        assert lens.radius_px == pytest.approx(240.0)
        edge = np.array([math.sin(lens.theta_max_rad), 0.0, math.cos(lens.theta_max_rad)])
        px, valid = lens.project(edge)
        assert valid and px[0] - lens.cx == pytest.approx(240.0)

    def test_outside_field_of_view_is_flagged(self, projection, fov, k):
        lens = Lens.from_fov(projection, fov, 240.0, 512, 512, k=k)
        t = lens.theta_max_rad + math.radians(2.0)
        px, valid = lens.project([math.sin(t), 0.0, math.cos(t)])
        assert not valid and np.isnan(px).all()
        corner, valid = lens.unproject([0.0, 0.0])
        assert not valid and np.isnan(corner).all()


def test_formulas_match_textbook_values():
    # r/f at theta = 60 deg, from the closed forms (Kannala & Brandt 2006, table 1).
    t = math.radians(60.0)
    assert radius_from_theta("equidistant", t, 1.0) == pytest.approx(math.pi / 3)
    assert radius_from_theta("equisolid", t, 1.0) == pytest.approx(1.0)
    assert radius_from_theta("orthographic", t, 1.0) == pytest.approx(math.sqrt(3) / 2)
    assert radius_from_theta("stereographic", t, 1.0) == pytest.approx(2 / math.sqrt(3))
    assert radius_from_theta("rectilinear", t, 1.0) == pytest.approx(math.sqrt(3))


@pytest.mark.parametrize("projection", FISHEYE_PROJECTIONS)
def test_beyond_90_degrees(projection):
    if projection == "orthographic":
        with pytest.raises(InputError, match="fov_deg"):
            Lens.from_fov(projection, 190.0, 240.0, 512, 512)
        return
    lens = Lens.from_fov(projection, 200.0, 240.0, 512, 512)
    t = math.radians(95.0)
    d = np.array([0.0, math.sin(t), math.cos(t)])
    px, valid = lens.project(d)
    assert valid
    back, _ = lens.unproject(px)
    np.testing.assert_allclose(back, d, atol=1e-12)


def test_default_orientation_north_top_east_left():
    cam = Camera(Lens.from_fov("equidistant", 180.0, 250.0, 512, 512))
    (east, north, south), _ = cam.project(enu_from_zenith_azimuth(np.radians([60, 60, 60]), np.radians([90, 0, 180])))
    c = 255.5
    assert east[0] < c and east[1] == pytest.approx(c)
    assert north[1] < c and north[0] == pytest.approx(c)
    assert south[1] > c


def test_heading_puts_its_azimuth_at_image_top():
    cam = Camera(Lens.from_fov("equidistant", 180.0, 250.0, 512, 512), Mount(heading_deg=90.0))
    px, _ = cam.project(enu_from_zenith_azimuth(math.radians(45), math.radians(90)))
    assert px[1] < 255.5 and px[0] == pytest.approx(255.5)


def test_tilt_moves_zenith_away_from_principal_point():
    lens = Lens.from_fov("equidistant", 180.0, 250.0, 512, 512)
    cam = Camera(lens, Mount(tilt_deg=3.0, tilt_azimuth_deg=0.0))
    # The axis leans north, so the zenith appears 3 deg south of the centre (image down).
    px, _ = cam.project([0.0, 0.0, 1.0])
    assert px[0] == pytest.approx(lens.cx)
    assert px[1] - lens.cy == pytest.approx(lens.f_px * math.radians(3.0))


def test_zenith_azimuth_round_trip():
    zen = np.radians([0.0, 10, 45, 89, 120])
    az = np.radians([0.0, 90, 200, 359, 45])
    z2, a2 = zenith_azimuth_from_enu(enu_from_zenith_azimuth(zen, az))
    np.testing.assert_allclose(z2, zen, atol=1e-12)
    np.testing.assert_allclose(a2[1:], az[1:], atol=1e-12)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(projection="fisheye", fov_deg=180.0), "projection"),
        (dict(projection="equidistant", fov_deg=100.0), "fov_deg"),
        (dict(projection="equidistant", fov_deg=230.0), "fov_deg"),
        (dict(projection="orthographic", fov_deg=190.0), "fov_deg"),
        (dict(projection="equidistant", fov_deg=180.0, radius_px=-1.0), "radius_px"),
    ],
)
def test_bad_lens_parameters(kwargs, match):
    args = dict(radius_px=200.0, width=512, height=512) | kwargs
    with pytest.raises(InputError, match=match):
        Lens.from_fov(**args)


def test_non_monotonic_polynomial_rejected():
    with pytest.raises(InputError, match="monotonic"):
        Lens.from_fov("polynomial", 200.0, 240.0, 512, 512, k=(-0.5,))


def test_bad_mount():
    with pytest.raises(InputError, match="tilt_deg"):
        Mount(tilt_deg=-1.0)


def test_local_scales_radial_and_tangential():
    lens = Lens(projection="equisolid", width=512, height=512, cx=256.0, cy=256.0, f_px=150.0, fov_deg=180.0)
    th = np.radians([0.0, 30.0, 85.0])
    radial, tangential = lens.local_scales(th)
    assert radial == pytest.approx(150.0 * np.cos(th / 2))
    assert tangential[1:] == pytest.approx(2 * 150.0 * np.sin(th[1:] / 2) / np.sin(th[1:]))
    assert tangential[0] == radial[0]  # on the axis
    r, t = lens.local_scales(math.radians(40.0))
    assert np.ndim(r) == 0 and float(t) > float(r)
