"""Horizon, sun-glare and obstacle masks; the overlay PNG; the one-call analysis."""

import math

import numpy as np
import pytest
from PIL import Image

from allsky_core import Camera, Lens, Mount
from allsky_core.cloudiness import (
    MaskShapeError,
    analyse_cloudiness,
    horizon_mask,
    obstacle_mask,
    overlay_image,
    sky_masks,
    sun_glare_mask,
    sun_pixel,
    sun_position,
    write_overlay_png,
)
from allsky_core.cloudiness.masks import angular_distance_map
from allsky_core.errors import InputError
from cloudiness_synthetic import PARTLY, draw_sky, make_camera

SUN = (40.0, 150.0)


class TestHorizonMask:
    @pytest.mark.parametrize("zmax", [60.0, 70.0, 90.0])
    def test_matches_zenith_map(self, zmax):
        cam = make_camera("equidistant", 96, heading_deg=40.0)
        m = horizon_mask(cam, zmax)
        zen, _ = cam.zenith_azimuth_maps()
        kept = np.degrees(zen[~m])
        assert kept.max() <= zmax + 1e-9
        assert np.all(np.isnan(zen[m]) | (np.degrees(zen[m]) > zmax))

    def test_tilted_camera_cuts_by_true_zenith_angle(self):
        lens = Lens.from_fov("equidistant", 190.0, 45.0, 96, 96)
        cam = Camera(lens, Mount(0.0, 15.0, 90.0))
        m = horizon_mask(cam, 70.0)
        # Leaning 15 deg east puts the zenith west of the axis, i.e. to image right (+u):
        # the kept cap is centred on the zenith's pixel, not on the principal point.
        (uz, vz), _ = cam.project_zenith_azimuth(0.0, 0.0)
        assert uz - lens.cx == pytest.approx(15.0 * math.pi / 180 * lens.f_px, rel=1e-6)
        v, u = np.nonzero(~m)
        assert u.mean() == pytest.approx(uz, abs=0.5) and v.mean() == pytest.approx(vz, abs=0.5)

    def test_bad_zenith_max(self):
        with pytest.raises(InputError, match="zenith_max_deg"):
            horizon_mask(make_camera("equidistant", 16), 0.0)

    def test_calibration_like_object(self):
        cam = make_camera("equisolid", 32)

        class Cal:
            camera = cam

        assert np.array_equal(horizon_mask(Cal()), horizon_mask(cam))


class TestSun:
    def test_spa_reference(self):
        # NREL SPA paper example (Reda and Andreas 2004, table A5.1): 2003-10-17 12:30:30 local (UT-7),
        # lat 39.742476, lon -105.1786, 1830.14 m: topocentric zenith 50.11162, azimuth 194.34024
        # (with refraction at 820 mbar / 11 C; pvlib defaults differ slightly: 0.02 deg).
        z, a = sun_position("2003-10-17T19:30:30Z", 39.742476, -105.1786, 1830.14)
        assert z == pytest.approx(50.11162, abs=0.05)
        assert a == pytest.approx(194.34024, abs=0.01)

    def test_sun_pixel_round_trip(self):
        cam = make_camera("stereographic", 128, heading_deg=33.0)
        u, v = sun_pixel(cam, *SUN)
        ang = angular_distance_map(cam, *SUN)
        iv, iu = np.unravel_index(np.nanargmin(ang), ang.shape)
        assert abs(iu - u) <= 1 and abs(iv - v) <= 1
        assert sun_pixel(cam, 120.0, 10.0) is None

    def test_glare_covers_saturated_core_and_bloom_not_far_cloud(self):
        cam = make_camera("equidistant", 128)
        # A bright saturated cloud far from the sun must not be masked.
        img, truth, _ = draw_sky(cam, ((30.0, 330.0, 8.0, 255.0),), sun=SUN, noise_dn=0.0)
        sm = sun_glare_mask(img, cam, *SUN, grow_deg=2.0)
        ang = np.degrees(angular_distance_map(cam, *SUN))
        assert sm.pixel is not None and sm.n_saturated > 0
        assert np.all(sm.mask[ang <= 4.0])  # the drawn 4-degree saturated core
        assert not np.any(sm.mask & truth)
        assert sm.radius_deg < 12.0

    def test_sun_outside_view_gives_empty_mask(self):
        cam = make_camera("equidistant", 64)
        img, _, _ = draw_sky(cam, (), sun=None)
        sm = sun_glare_mask(img, cam, 100.0, 0.0)
        assert sm.pixel is None and not sm.mask.any()

    def test_sky_masks_needs_image_for_sun(self):
        with pytest.raises(InputError, match="image_uint8"):
            sky_masks(make_camera("equidistant", 32), sun_zenith_deg=30.0, sun_azimuth_deg=0.0)


class TestObstacles:
    def test_polygon_and_mask_image(self, tmp_path):
        poly = [(0, 0), (9.0, 0), (9.0, 4.0), (0, 4.0)]
        m = obstacle_mask((20, 30), polygons=[poly])
        assert m[0:5, 0:10].all() and m.sum() == 50
        user = np.zeros((20, 30), np.uint8)
        user[15:, 20:] = 255
        path = tmp_path / "mask.png"
        Image.fromarray(user).save(path)
        m2 = obstacle_mask((20, 30), mask_image=path, polygons=[poly])
        assert m2.sum() == 50 + 5 * 10

    def test_wrong_shape_and_bad_polygon(self):
        with pytest.raises(MaskShapeError, match=r"mask_image: expected shape \(20, 30\)"):
            obstacle_mask((20, 30), mask_image=np.ones((10, 30)))
        with pytest.raises(InputError, match=r"polygons\[0\]"):
            obstacle_mask((20, 30), polygons=[[(0, 0), (1, 1)]])

    def test_obstacles_are_excluded(self):
        cam = make_camera("equidistant", 64)
        obs = obstacle_mask((64, 64), polygons=[[(30, 30), (40, 30), (40, 40)]])
        m = sky_masks(cam, obstacles=obs)
        assert not (m.valid & obs).any()
        with pytest.raises(MaskShapeError, match="obstacles"):
            sky_masks(cam, obstacles=np.ones((10, 10), bool))


class TestOverlayAndAnalysis:
    def test_analysis_and_overlay_png(self, tmp_path):
        cam = make_camera("equisolid", 128)
        img, truth, _ = draw_sky(cam, PARTLY, sun=SUN)
        res = analyse_cloudiness(img, cam, method="hyta", sun_zenith_deg=SUN[0], sun_azimuth_deg=SUN[1],
                                 cloud_base_altitude_m=1500.0)
        assert set(res.fractions) == {"pixel_count", "area", "solid_angle"}
        v = res.masks.valid
        assert res.fractions["pixel_count"].cloud_fraction == pytest.approx(truth[v].mean(), abs=0.01)
        d = res.to_dict()
        assert d["method"] == "hyta" and d["fractions"]["area"]["unit"] == "m2"
        import json

        json.dumps(d)
        fit = analyse_cloudiness(img, cam, method="clear_sky_fit", sun_zenith_deg=SUN[0], sun_azimuth_deg=SUN[1])
        assert json.loads(json.dumps(fit.to_dict()))["segmentation_diagnostics"]["uses_sun"] is True
        path = res.write_overlay(tmp_path / "overlay.png", img)
        back = np.asarray(Image.open(path).convert("RGB"))
        assert back.shape == img.shape
        assert not list(tmp_path.glob(".*tmp"))
        # Cloud pixels are tinted red; the horizon region is darkened.
        cl = res.segmentation.cloud & v
        assert back[cl][:, 0].mean() > img[cl][:, 0].mean()
        hz = res.masks.horizon
        assert back[hz].mean() < img[hz].mean() + 1.0

    def test_sun_from_time_and_place(self):
        cam = make_camera("equidistant", 96)
        z, a = sun_position("2026-06-21T11:00:00Z", 53.33, -9.90, 20.0)
        img, _, _ = draw_sky(cam, (), sun=(z, a))
        res = analyse_cloudiness(img, cam, method="rbr", utc="2026-06-21T11:00:00Z", latitude_deg=53.33,
                                 longitude_deg=-9.90, station_altitude_m=20.0)
        assert res.sun_zenith_deg == pytest.approx(z)
        assert res.masks.sun.any()

    def test_csl_with_a_library(self):
        from allsky_core.cloudiness import ClearSkyLibrary

        cam = make_camera("equidistant", 96)
        img, truth, _ = draw_sky(cam, PARTLY, sun=SUN, seed=2)
        lib = ClearSkyLibrary.from_images([(SUN[0] + 3.0, SUN[1] - 4.0, draw_sky(cam, (), sun=SUN, seed=3)[0]),
                                           (70.0, 250.0, draw_sky(cam, (), sun=(70.0, 250.0), seed=4)[0])])
        res = analyse_cloudiness(img, cam, method="csl", clear_library=lib, sun_zenith_deg=SUN[0],
                                 sun_azimuth_deg=SUN[1])
        v = res.masks.valid
        assert (res.segmentation.cloud == truth)[v].mean() > 0.98
        with pytest.raises(InputError, match="needs a clear_reference image or a clear_library"):
            analyse_cloudiness(img, cam, method="csl")

    def test_overlay_bad_input(self, tmp_path):
        img = np.full((16, 16, 3), 100, np.uint8)
        with pytest.raises(MaskShapeError, match="cloud_mask"):
            overlay_image(img, np.zeros((8, 8), bool))
        with pytest.raises(InputError, match=r"\.png"):
            write_overlay_png(tmp_path / "x.jpg", img, np.zeros((16, 16), bool))

    def test_image_camera_shape_mismatch(self):
        cam = make_camera("equidistant", 64)
        img, _, _ = draw_sky(make_camera("equidistant", 32), ())
        with pytest.raises(InputError, match="differs from the camera"):
            analyse_cloudiness(img, cam)
