"""Truth helpers against closed-form values: pixel solid angles, footprints, cloud fraction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from allsky_core.camera import Camera, Mount
from allsky_core.lens import Lens
from synth.truth import cloud_fraction, pixel_plane_areas, pixel_solid_angles, sun_pixel, zenith_mask


@pytest.fixture(params=["equidistant", "equisolid", "stereographic"])
def camera(request):
    return Camera(Lens.from_fov(request.param, 190.0, 200.0, 400, 400), Mount(heading_deg=20.0))


def test_solid_angles_sum_to_the_cap(camera):
    omega = pixel_solid_angles(camera)
    m = zenith_mask(camera, 70.0)
    # Pixels are whole, the cap's edge is not: compare with the cap 2 pi (1 - cos 70 deg)
    # to within the pixels on its rim (about one ring of pixels).
    cap = 2 * math.pi * (1 - math.cos(math.radians(70.0)))
    ring = 2 * math.pi * camera.lens.radius(math.radians(70.0)) * np.nanmedian(omega[m])
    assert abs(np.nansum(omega[m]) - cap) < ring
    # The whole image circle: 2 pi (1 - cos 95 deg), within its rim pixels.
    full = 2 * math.pi * (1 - math.cos(math.radians(95.0)))
    assert np.nansum(omega) == pytest.approx(full, rel=0.02)


def test_footprints_sum_to_the_disc(camera):
    h = 1000.0
    area = pixel_plane_areas(camera, h)
    m = zenith_mask(camera, 60.0)
    disc = math.pi * (h * math.tan(math.radians(60.0))) ** 2
    assert np.nansum(area[m]) == pytest.approx(disc, rel=0.02)
    # Below the horizon there is no footprint.
    zen, _ = camera.zenith_azimuth_maps()
    assert np.all(np.isnan(area[np.nan_to_num(zen) > math.radians(90.5)]))


def test_cloud_fraction_of_a_zenith_cap(camera):
    """Cloud everywhere within 30 deg of the zenith: closed-form fractions in the 70 deg mask."""
    zen, _ = camera.zenith_azimuth_maps()
    cid = np.where(np.isnan(zen), -2, 0).astype(np.int16)
    cid[np.nan_to_num(zen, nan=9.0) < math.radians(30.0)] = 1
    cf = cloud_fraction(cid, camera, plane_height_m=1500.0)
    omega = (1 - math.cos(math.radians(30.0))) / (1 - math.cos(math.radians(70.0)))
    area = (math.tan(math.radians(30.0)) / math.tan(math.radians(70.0))) ** 2
    assert cf["solid_angle"] == pytest.approx(omega, rel=0.03)
    assert cf["area"] == pytest.approx(area, rel=0.03)
    assert cf["pixel_count"] == pytest.approx(cid[zenith_mask(camera)].astype(bool).mean(), abs=1e-12)
    # Ground and outside pixels never count.
    assert cloud_fraction(np.full_like(cid, -1), camera)["pixel_count"] is None


def test_sun_pixel_outside_field_is_none(camera):
    assert sun_pixel(camera, [0.0, 0.0, 1.0]) == pytest.approx([199.5, 199.5])
    assert sun_pixel(camera, [0.0, 0.0, -1.0]) is None
