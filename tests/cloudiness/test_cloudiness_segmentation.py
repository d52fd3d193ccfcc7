"""Segmentation methods on drawn skies (known mask) through the four fisheye projections, and bad input."""

import colorsys

import numpy as np
import pytest

from allsky_core.cloudiness import (
    METHODS,
    BlackFrameError,
    ClearSkyLibrary,
    ColourRequiredError,
    MaskShapeError,
    minimum_cross_entropy_threshold,
    normalized_blue_red_ratio,
    rgb_to_hsv_matlab,
    segment,
    segment_result,
    sky_masks,
)
from allsky_core.errors import ImageShapeError, InputError
from cloudiness_synthetic import FOV_DEG, PARTLY, draw_sky, make_camera

SUN = (40.0, 150.0)


@pytest.fixture(scope="module", params=sorted(FOV_DEG))
def partly(request):
    cam = make_camera(request.param, 128)
    img, truth, ok = draw_sky(cam, PARTLY, sun=SUN)
    masks = sky_masks(cam, image_uint8=img, sun_zenith_deg=SUN[0], sun_azimuth_deg=SUN[1])
    return cam, img, truth, masks


class TestSegmentOnDrawnSkies:
    @pytest.mark.parametrize("method", ["rbr", "hyta"])
    def test_ratio_methods_recover_the_drawn_mask(self, partly, method):
        _, img, truth, masks = partly
        cloud = segment(img, method, masks.valid)
        acc = (cloud == truth)[masks.valid].mean()
        assert acc >= 0.99, (method, acc)
        assert not cloud[~masks.valid].any()

    def test_hsv_thesis_scored(self, partly):
        # The thesis's hand-picked rule: pale sky near the horizon (saturation <= 0.35)
        # is called cloud. Scored, not tuned; it over-counts cloud here.
        _, img, truth, masks = partly
        r = segment_result(img, "hsv_thesis", masks.valid)
        acc = (r.cloud == truth)[masks.valid].mean()
        assert 0.5 < acc < 1.0
        assert r.n_cloud > truth[masks.valid].sum()

    def test_result_counts_and_diagnostics(self, partly):
        _, img, _, masks = partly
        r = segment_result(img, "hyta", masks.valid)
        assert r.n_cloud + r.n_clear == masks.valid.sum()
        assert r.n_cloud == r.cloud.sum()
        assert r.feature == "NBRR" and r.method == "hyta"
        assert r.diagnostics["bimodal"] is True
        assert r.diagnostics["nbrr_std"] > 0.03
        # The MCE threshold lies between the cloud and sky NBRR modes.
        nb = normalized_blue_red_ratio(img)
        cl = np.median(nb[masks.valid & r.cloud])
        sk = np.median(nb[masks.valid & ~r.cloud])
        assert cl < r.threshold < sk

    def test_registry_lists_every_method(self):
        assert {"hsv_thesis", "rbr", "hyta", "csl", "clear_sky_fit"} <= set(METHODS)


class TestHyta:
    def test_unimodal_clear_sky_uses_fixed_threshold(self):
        # A sky with a weak zenith-horizon gradient: NBRR std <= 0.03.
        cam = make_camera("equidistant", 96)
        img, truth, _ = draw_sky(cam, (), sun=None, horizon_rgb=(80.0, 140.0, 215.0))
        masks = sky_masks(cam)
        r = segment_result(img, "hyta", masks.valid)
        assert r.diagnostics["bimodal"] is False
        assert r.threshold == pytest.approx(0.25)
        assert r.n_cloud == 0

    def test_strong_gradient_clear_sky_is_split(self):
        # A known weakness, shown rather than hidden: a clear sky whose NBRR falls
        # from 0.63 (zenith) to 0.42 (70 deg) has std > 0.03, counts as bimodal,
        # and the MCE threshold calls the pale low sky cloud.
        cam = make_camera("equidistant", 96)
        img, _, _ = draw_sky(cam, (), sun=None)
        r = segment_result(img, "hyta", sky_masks(cam).valid)
        assert r.diagnostics["bimodal"] is True
        assert r.n_cloud > 0

    def test_unimodal_overcast_is_all_cloud(self):
        cam = make_camera("equisolid", 96)
        img, truth, _ = draw_sky(cam, ((0.0, 0.0, 100.0, 190.0),), sun=None)
        masks = sky_masks(cam)
        r = segment_result(img, "hyta", masks.valid)
        assert r.diagnostics["bimodal"] is False
        assert r.n_clear == 0

    def test_mce_threshold_minimises_the_cross_entropy_criterion(self):
        rng = np.random.default_rng(3)
        x = np.concatenate([rng.normal(0.02, 0.03, 3000), rng.normal(0.35, 0.05, 7000)])
        t = minimum_cross_entropy_threshold(x)
        # Brute force of Li and Lee's criterion on the shifted samples (x + 1, i.e. [-1, 1] -> [0, 2]).
        y = np.sort(x) + 1.0 + 2.0 / 256
        cands = np.linspace(0.0, 0.3, 301)
        def eta(c):
            a, b = y[y < c + 1.0 + 2.0 / 256], y[y >= c + 1.0 + 2.0 / 256]
            return -a.sum() * np.log(a.mean()) - b.sum() * np.log(b.mean())
        best = cands[np.argmin([eta(c) for c in cands])]
        assert t == pytest.approx(best, abs=2.0 / 256 + 0.002)
        assert 0.02 < t < 0.35


class TestClearSkyFit:
    def test_recovers_drawn_clouds_where_hyta_splits_the_gradient(self, partly):
        cam, img, truth, masks = partly
        r = segment_result(img, "clear_sky_fit", masks.valid, camera=cam, sun_zenith_deg=SUN[0],
                           sun_azimuth_deg=SUN[1])
        assert (r.cloud == truth)[masks.valid].mean() >= 0.99
        assert r.diagnostics["overcast"] is False and r.diagnostics["uses_sun"] is True

    def test_clear_gradient_sky_is_clear(self):
        cam = make_camera("equidistant", 96)
        img, _, _ = draw_sky(cam, (), sun=SUN)
        valid = sky_masks(cam, image_uint8=img, sun_zenith_deg=SUN[0], sun_azimuth_deg=SUN[1]).valid
        r = segment_result(img, "clear_sky_fit", valid, camera=cam, sun_zenith_deg=SUN[0], sun_azimuth_deg=SUN[1])
        assert r.n_cloud / (r.n_cloud + r.n_clear) < 0.01
        assert segment_result(img, "hyta", valid).n_cloud > 10 * max(r.n_cloud, 1)

    def test_overcast_falls_back_to_fixed_ratio(self):
        cam = make_camera("orthographic", 96)
        img, _, _ = draw_sky(cam, ((0.0, 0.0, 100.0, 190.0),), sun=None)
        valid = sky_masks(cam).valid
        r = segment_result(img, "clear_sky_fit", valid, camera=cam)
        assert r.diagnostics["overcast"] is True and r.diagnostics["uses_sun"] is False
        assert r.threshold == pytest.approx(0.6) and r.n_clear == 0

    def test_camera_must_match_image(self):
        cam = make_camera("equidistant", 64)
        img, _, _ = draw_sky(make_camera("equidistant", 32), PARTLY)
        with pytest.raises(MaskShapeError, match="differs from the camera"):
            segment(img, "clear_sky_fit", camera=cam)


class TestHsvThesis:
    def test_matlab_hue_scale_matches_colorsys(self):
        rng = np.random.default_rng(0)
        img = rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)
        h, s, v = rgb_to_hsv_matlab(img)
        for (i, j) in [(0, 0), (3, 5), (7, 7)]:
            ref = colorsys.rgb_to_hsv(*(img[i, j] / 255.0))
            assert (h[i, j], s[i, j], v[i, j]) == pytest.approx(ref)

    def test_rule_boundaries(self):
        # hue 0.55 (198 deg) saturated -> blue sky; grey -> cloud; hue 0.6 exactly -> cloud (open interval).
        sky = np.array(colorsys.hsv_to_rgb(0.55, 0.6, 0.9)) * 255
        edge = np.array(colorsys.hsv_to_rgb(0.6, 0.6, 0.9)) * 255
        pale = np.array(colorsys.hsv_to_rgb(0.55, 0.3, 0.9)) * 255
        img = np.array([[sky, edge], [pale, [200, 200, 200]]]).round().astype(np.uint8)
        cloud = segment(img, "hsv_thesis")
        assert cloud.tolist() == [[False, True], [True, True]]


class TestClearSkyLibrary:
    def test_csl_removes_the_sun_glow(self):
        cam = make_camera("equidistant", 128)
        clear, _, _ = draw_sky(cam, (), sun=SUN, seed=5)
        img, truth, _ = draw_sky(cam, PARTLY, sun=SUN, seed=6)
        lib = ClearSkyLibrary.from_images([(SUN[0], SUN[1], clear), (70.0, 300.0, clear[::-1])])
        ref = lib.reference(41.0, 148.0)
        masks = sky_masks(cam, image_uint8=img, sun_zenith_deg=SUN[0], sun_azimuth_deg=SUN[1])
        r = segment_result(img, "csl", masks.valid, clear_reference=ref)
        assert (r.cloud == truth)[masks.valid].mean() >= 0.99
        r2 = segment_result(img, "csl", masks.valid, clear_reference=clear)
        assert np.array_equal(r.cloud, r2.cloud)

    def test_csl_reference_shape(self):
        img = np.full((8, 8, 3), (60, 120, 220), np.uint8)
        with pytest.raises(MaskShapeError, match="clear_reference"):
            segment(img, "csl", clear_reference=np.ones((4, 4)))


class TestBadInput:
    @pytest.fixture
    def img(self):
        return np.full((16, 16, 3), (60, 120, 220), np.uint8)

    def test_grey_image(self, img):
        grey = np.repeat(img[..., :1], 3, axis=2)
        with pytest.raises(ColourRequiredError, match="grey image"):
            segment(grey, "rbr")

    def test_single_channel_image(self, img):
        with pytest.raises(ColourRequiredError, match="single-channel"):
            segment(img[..., 0], "hyta")

    def test_all_black_frame(self):
        with pytest.raises(BlackFrameError, match="all-black"):
            segment(np.zeros((16, 16, 3), np.uint8), "hyta")

    def test_black_valid_region(self, img):
        img = img.copy()
        img[:8] = 0
        valid = np.zeros((16, 16), bool)
        valid[:8] = True
        with pytest.raises(BlackFrameError, match="all-black"):
            segment(img, "rbr", valid)

    def test_mask_of_wrong_shape(self, img):
        with pytest.raises(MaskShapeError, match=r"valid_mask: expected a mask of shape \(16, 16\)"):
            segment(img, "hyta", np.ones((8, 16), bool))

    def test_float_image(self, img):
        with pytest.raises(ImageShapeError, match="uint8"):
            segment(img / 255.0, "rbr")

    def test_unknown_method(self, img):
        with pytest.raises(InputError, match="unknown segmentation method 'otsu'"):
            segment(img, "otsu")
