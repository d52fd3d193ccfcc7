"""Cloud fraction by pixel count, footprint area and solid angle; okta; against closed forms."""

import math

import numpy as np
import pytest

from allsky_core import Camera, Lens, Mount
from allsky_core.cloudiness import (
    CloudBaseError,
    MaskShapeError,
    cloud_fraction,
    cloud_fractions,
    horizon_mask,
    okta,
    pixel_footprint_areas,
    pixels_in_doubt,
    pixel_solid_angles,
)
from allsky_core.errors import InputError
from cloudiness_synthetic import FOV_DEG, make_camera

PROJ = sorted(FOV_DEG)


def _cap(cam, half_angle_deg):
    zen, _ = cam.zenith_azimuth_maps()
    with np.errstate(invalid="ignore"):
        return zen <= math.radians(half_angle_deg)


class TestPixelSolidAngles:
    @pytest.mark.parametrize("projection", PROJ)
    def test_hemisphere_and_cap_sum_to_closed_form(self, projection):
        cam = make_camera(projection, 160, heading_deg=25.0)
        om = pixel_solid_angles(cam)
        cap = _cap(cam, 70.0)
        # The cap boundary is staircased at pixel centres: agreement to ~1 %.
        assert om[cap].sum() == pytest.approx(2 * math.pi * (1 - math.cos(math.radians(70))), rel=0.01)
        assert np.all(om[cap] > 0)

    def test_central_pixel_matches_jacobian(self):
        lens = Lens.from_fov("equidistant", 180.0, 50.0, 101, 101)
        om = pixel_solid_angles(Camera(lens))
        assert om[50, 50] == pytest.approx(1.0 / lens.f_px**2, rel=1e-4)

    def test_tilt_does_not_change_pixel_solid_angles(self):
        lens = Lens.from_fov("equisolid", 190.0, 40.0, 96, 96)
        a = pixel_solid_angles(Camera(lens))
        b = pixel_solid_angles(Camera(lens, Mount(30.0, 10.0, 200.0)))
        ok = np.isfinite(a)
        np.testing.assert_allclose(a[ok], b[ok], rtol=1e-9)

    def test_equisolid_pixels_have_equal_solid_angle(self):
        # Equal-area projection: dΩ = dA / f² everywhere inside the circle.
        lens = Lens.from_fov("equisolid", 180.0, 60.0, 128, 128)
        om = pixel_solid_angles(Camera(lens))
        inner = _cap(Camera(lens), 80.0)
        np.testing.assert_allclose(om[inner], 1.0 / lens.f_px**2, rtol=2e-3)


class TestFootprintAreas:
    @pytest.mark.parametrize("projection", PROJ)
    def test_disc_on_plane(self, projection):
        cam = make_camera(projection, 160)
        h = 1500.0
        area = pixel_footprint_areas(cam, h)
        cap = _cap(cam, 70.0)
        assert area[cap].sum() == pytest.approx(math.pi * (h * math.tan(math.radians(70))) ** 2, rel=0.02)

    def test_area_scales_with_height_squared(self):
        cam = make_camera("equidistant", 64)
        a1 = pixel_footprint_areas(cam, 1000.0)
        a2 = pixel_footprint_areas(cam, 3000.0)
        ok = np.isfinite(a1)
        np.testing.assert_allclose(a2[ok], 9.0 * a1[ok], rtol=1e-9)

    def test_zenith_pixel_footprint(self):
        lens = Lens.from_fov("equidistant", 180.0, 50.0, 101, 101)
        a = pixel_footprint_areas(Camera(lens), 1000.0)
        assert a[50, 50] == pytest.approx((1000.0 / lens.f_px) ** 2, rel=1e-3)


class TestCloudFraction:
    @pytest.mark.parametrize("projection", PROJ)
    def test_cap_of_cloud_three_definitions(self, projection):
        # Cloud = the cap within 30 deg of the zenith, valid sky = within 70 deg.
        cam = make_camera(projection, 200)
        valid = ~horizon_mask(cam, 70.0)
        cloud = _cap(cam, 30.0)
        h = 2000.0
        fr = cloud_fractions(cloud, valid, camera=cam, cloud_base_altitude_m=h + 20.0, station_altitude_m=20.0)
        sa = (1 - math.cos(math.radians(30))) / (1 - math.cos(math.radians(70)))
        ar = (math.tan(math.radians(30)) / math.tan(math.radians(70))) ** 2
        assert fr["solid_angle"].cloud_fraction == pytest.approx(sa, abs=0.01)
        assert fr["area"].cloud_fraction == pytest.approx(ar, abs=0.005)
        assert fr["area"].cloud_base_height_m == pytest.approx(h)
        n = fr["pixel_count"]
        assert n.cloud_fraction == pytest.approx(cloud[valid].sum() / valid.sum())
        for f in fr.values():
            assert f.thesis_cloudiness == pytest.approx(1.0 - f.cloud_fraction)
            assert f.n_cloud + f.n_clear + f.n_excluded == cloud.size

    def test_thesis_quantity_is_clear_over_whole(self):
        cloud = np.zeros((10, 10), bool)
        cloud[:3] = True
        f = cloud_fraction(cloud)
        assert f.cloud_fraction == pytest.approx(0.3)
        assert f.thesis_cloudiness == pytest.approx(0.7) == f.clear_fraction
        assert f.okta == 2

    def test_clear_and_overcast_okta(self):
        cam = make_camera("equidistant", 64)
        valid = ~horizon_mask(cam)
        clear = cloud_fraction(np.zeros((64, 64), bool), valid, definition="solid_angle", camera=cam)
        over = cloud_fraction(np.ones((64, 64), bool), valid, definition="solid_angle", camera=cam)
        assert (clear.cloud_fraction, clear.okta) == (0.0, 0)
        assert (over.cloud_fraction, over.okta) == (1.0, 8)
        one = np.zeros((64, 64), bool)
        one[32, 32] = True
        f = cloud_fraction(one, valid, definition="solid_angle", camera=cam)
        assert f.okta == 1 and f.cloud_fraction < 1 / 16

    def test_okta_wmo_rounding(self):
        assert [okta(x) for x in (0.0, 1e-6, 0.0624, 0.07, 0.5, 0.93, 0.9999, 1.0)] == [0, 1, 1, 1, 4, 7, 7, 8]
        assert okta(0.0, any_cloud=True) == 1
        assert okta(1.0, fully_covered=False) == 7

    def test_no_per_pixel_loop_needed_for_large_masks(self):
        cam = make_camera("stereographic", 256)
        rng = np.random.default_rng(0)
        cloud = rng.random((256, 256)) < 0.4
        valid = ~horizon_mask(cam)
        f = cloud_fraction(cloud, valid, definition="area", camera=cam, cloud_base_altitude_m=1000.0)
        assert 0.35 < f.cloud_fraction < 0.45


class TestSigmaInDoubt:
    def test_square_cloud_edge_is_both_rings(self):
        cloud = np.zeros((20, 20), bool)
        cloud[5:11, 5:11] = True  # 6 x 6: inner ring 20 px, outer (4-neighbour) ring 24 px
        doubt = pixels_in_doubt(cloud, np.ones_like(cloud))
        assert (doubt & cloud).sum() == 20 and (doubt & ~cloud).sum() == 24
        f = cloud_fraction(cloud)
        assert f.in_doubt == pytest.approx(44 / 400)
        assert f.sigma_in_doubt == pytest.approx(44 / 400 / math.sqrt(12.0))

    def test_invalid_pixels_and_ambiguous_pixels(self):
        cloud = np.zeros((20, 20), bool)
        cloud[5:11, 5:11] = True
        valid = np.ones_like(cloud)
        valid[:, :8] = False  # cuts the square: its left part is not sky
        doubt = pixels_in_doubt(cloud, valid)
        assert not doubt[~valid].any()
        amb = np.zeros_like(cloud)
        amb[15:17, 15:17] = True  # undecided pixels in clear sky
        amb[0, 0] = True  # ... and one outside the valid sky
        f0 = cloud_fraction(cloud, valid)
        f1 = cloud_fraction(cloud, valid, ambiguous_mask=amb)
        assert f1.in_doubt == pytest.approx(f0.in_doubt + 4 / valid.sum())
        with pytest.raises(MaskShapeError, match="ambiguous_mask"):
            cloud_fraction(cloud, valid, ambiguous_mask=np.zeros((20, 19), bool))

    def test_clear_and_overcast_have_no_edge(self):
        for cloud in (np.zeros((16, 16), bool), np.ones((16, 16), bool)):
            assert cloud_fraction(cloud).sigma_in_doubt == 0.0

    def test_weighted_definitions_weight_the_doubt(self):
        cam = make_camera("equidistant", 64)
        valid = ~horizon_mask(cam)
        cloud = _cap(cam, 30.0)
        f = cloud_fraction(cloud, valid, definition="solid_angle", camera=cam)
        w = pixel_solid_angles(cam)
        ok = valid & np.isfinite(w)
        doubt = pixels_in_doubt(cloud, ok)
        assert f.in_doubt == pytest.approx(w[doubt].sum() / w[ok].sum())

    def test_hard_edged_disc_error_within_the_rings(self):
        # A disc with sub-pixel cover c per pixel (16 x 16 samples), classed cloud where c > t, and
        # truth from the pixel-centre ray: for every threshold t the error lies within the rings'
        # bounds (-inner ring, +outer ring), and its spread over t is at most the sigma.
        n, sub = 48, 16
        g = (np.arange(n * sub) + 0.5) / sub - 0.5
        yy, xx = np.meshgrid(g, g, indexing="ij")
        inside = (xx - 23.3) ** 2 + (yy - 24.1) ** 2 <= 9.7**2
        cover = inside.reshape(n, sub, n, sub).mean(axis=(1, 3))
        c = np.arange(n)
        truth = ((c[None, :] - 23.3) ** 2 + (c[:, None] - 24.1) ** 2 <= 9.7**2).mean()
        errs, sigmas = [], []
        for t in np.linspace(0.02, 0.98, 25):
            cloud = cover > t
            f = cloud_fraction(cloud)
            doubt = pixels_in_doubt(cloud, np.ones_like(cloud))
            lo, hi = -(doubt & cloud).sum() / cloud.size, (doubt & ~cloud).sum() / cloud.size
            err = f.cloud_fraction - truth
            assert lo <= err <= hi, (t, err, lo, hi)
            errs.append(err)
            sigmas.append(f.sigma_in_doubt)
        assert np.std(errs) <= np.mean(sigmas)


class TestBadInput:
    def test_cloud_base_not_positive(self):
        cam = make_camera("equidistant", 32)
        cloud = np.zeros((32, 32), bool)
        for bad in (0.0, -100.0, float("nan")):
            with pytest.raises(CloudBaseError, match="cloud_base_altitude_m: expected a finite altitude > 0 m"):
                cloud_fraction(cloud, definition="area", camera=cam, cloud_base_altitude_m=bad)

    def test_cloud_base_below_station(self):
        cam = make_camera("equidistant", 32)
        with pytest.raises(CloudBaseError, match="not above the station altitude"):
            cloud_fraction(np.zeros((32, 32), bool), definition="area", camera=cam,
                           cloud_base_altitude_m=500.0, station_altitude_m=800.0)

    def test_cloud_base_missing(self):
        cam = make_camera("equidistant", 32)
        with pytest.raises(CloudBaseError, match="needs a cloud-base altitude"):
            cloud_fraction(np.zeros((32, 32), bool), definition="area", camera=cam)

    def test_mask_shapes(self):
        cam = make_camera("equidistant", 32)
        with pytest.raises(MaskShapeError, match=r"valid_mask: expected a mask of shape \(32, 32\)"):
            cloud_fraction(np.zeros((32, 32), bool), np.ones((32, 31), bool))
        with pytest.raises(MaskShapeError, match="differs from the camera"):
            cloud_fraction(np.zeros((16, 16), bool), definition="solid_angle", camera=cam)
        with pytest.raises(MaskShapeError, match="cloud_mask: expected a 2-D mask"):
            cloud_fraction(np.zeros((32, 32, 3), bool))


def test_the_edge_ring_spans_the_same_angle_at_every_resolution():
    # The fringe a mask may miss is a property of the cloud: its ring reaches CLOUD_FRINGE_DEG, so
    # twice as many pixels on an image of twice the resolution, and the share of the sky in doubt stays.
    from allsky_core.cloudiness import CLOUD_FRINGE_DEG, fringe_ring_px

    def cam(size):
        return Camera(Lens.from_fov("equisolid", 180.0, size / 2.0, size, size, (size - 1) / 2.0, (size - 1) / 2.0),
                      Mount(0.0, 0.0, 0.0))

    assert fringe_ring_px() == 1.0
    c = size = 512
    ring = fringe_ring_px(cam(size))
    centre = ring[size // 2, size // 2]
    assert centre == pytest.approx(CLOUD_FRINGE_DEG / math.degrees(1.0 / cam(size).lens.f_px), rel=0.01)
    assert np.nanmin(fringe_ring_px(cam(128))) == 1.0 and np.nanmax(fringe_ring_px(cam(128))) == 1.0
    shares = []
    for n in (128, 256, 512):
        c = cam(n)
        yy, xx = np.mgrid[0:n, 0:n]
        cloud = np.hypot(xx - n / 2, yy - n / 2) < n / 5
        f = cloud_fraction(cloud, np.ones_like(cloud), camera=c)
        shares.append(f.in_doubt)
        if n == 128:  # one pixel: the pixels with a 4-neighbour of the other class
            assert f.in_doubt == pytest.approx(pixels_in_doubt(cloud, np.ones_like(cloud)).mean())
    assert shares[2] == pytest.approx(shares[1], rel=0.2)
    with pytest.raises(InputError, match="ring_px: expected a ring of at least 1 px"):
        pixels_in_doubt(cloud, np.ones_like(cloud), ring_px=0.5)
    with pytest.raises(InputError, match="ring_px: expected a number or an array of shape"):
        pixels_in_doubt(cloud, np.ones_like(cloud), ring_px=np.ones((3, 3)))
