"""Tests of synth.response: noise statistics, exposure, full well and bloom, sRGB, 8-bit."""

import numpy as np
import pytest

from allsky_core import Lens
from allsky_core.errors import ImageShapeError, InputError
from synth.response import (
    ResponseSettings,
    ResponseSettingsError,
    apply_response,
    bloom_column,
    bloom_radial,
    clip_and_bloom,
    expected_electrons,
    invert_response,
    noise_rng,
    quantize_8bit,
    srgb_decode,
    srgb_encode,
    vignetting_factor,
)


def _flat(h=64, w=64, level=0.1):
    return np.full((h, w, 3), level, dtype=np.float32)


# ----------------------------------------------------------------------------- settings
class TestSettings:
    def test_defaults_are_auto_exposure(self):
        s = ResponseSettings()
        assert s.auto_exposure_percentile == 99.0 and s.exposure_ev is None
        assert s.gain == pytest.approx(10000.0 / 4095.0)
        assert s.white_dn == pytest.approx(4095.0)

    def test_exposure_ev_alone_selects_fixed(self):
        s = ResponseSettings.from_dict({"exposure_ev": -2.0})
        assert s.exposure_ev == -2.0 and s.auto_exposure_percentile is None

    def test_both_exposures_rejected(self):
        with pytest.raises(ResponseSettingsError, match="exposure_ev.*auto_exposure_percentile"):
            ResponseSettings.from_dict({"exposure_ev": 0.0, "auto_exposure_percentile": 99})

    @pytest.mark.parametrize(
        "table, field",
        [
            ({"full_well_e": -1.0}, "full_well_e"),
            ({"read_noise_e": -0.5}, "read_noise_e"),
            ({"jpeg_quality": 0}, "jpeg_quality"),
            ({"bit_depth": 16}, "bit_depth"),
            ({"bloom": "sideways"}, "bloom"),
            ({"auto_exposure_percentile": 120}, "auto_exposure_percentile"),
            ({"unknown_key": 1}, "unknown_key"),
            ({"vignetting": "polynomial"}, "vignetting_coeffs"),
        ],
    )
    def test_bad_fields_named(self, table, field):
        with pytest.raises(ResponseSettingsError, match=field):
            ResponseSettings.from_dict(table)

    def test_bool_bloom_and_jpg_alias(self):
        assert ResponseSettings(bloom=False).bloom == "none"
        assert ResponseSettings(bloom=True).bloom == "radial"
        assert ResponseSettings(format="jpg").format == "jpeg"

    def test_to_dict_round_trip(self):
        for s in (ResponseSettings(), ResponseSettings(exposure_ev=1.5, bloom="column", srgb=False)):
            assert ResponseSettings.from_dict(s.to_dict()) == s

    def test_frozen(self):
        with pytest.raises(Exception):
            ResponseSettings().full_well_e = 5.0


# ----------------------------------------------------------------------------- noise
class TestNoise:
    def test_flat_field_poisson_gaussian_in_electrons(self):
        """Mean and variance of the collected + read charge follow mu and mu + sigma^2 (EMVA 1288)."""
        s = ResponseSettings(exposure_ev=0.0, full_well_e=1e6, read_noise_e=8.0, bloom="none")
        mu, _ = expected_electrons(_flat(256, 256, 0.002), s)  # 2000 e-
        rng = noise_rng(s, 11)
        from synth.response import add_read_noise, add_shot_noise

        q = add_read_noise(add_shot_noise(mu, rng), s.read_noise_e, rng)
        assert q.mean() == pytest.approx(2000.0, rel=2e-3)
        assert q.var() == pytest.approx(2000.0 + 64.0, rel=0.03)

    def test_flat_field_output_variance_in_dn(self):
        """End to end, linear 8-bit output: var(DN8) = (mu + sigma_r^2) / K8^2 + 1/12."""
        # full well 2550 e- -> 10 e- per output DN; gain 1 e-/DN with a 12-bit ADC.
        s = ResponseSettings(
            exposure_ev=0.0, full_well_e=2550.0, gain_e_per_dn=1.0, read_noise_e=10.0, srgb=False, bloom="none"
        )
        level = 1000.0 / 2550.0  # radiance giving 1000 e-
        img, info = apply_response(_flat(256, 256, level), s, seed=5)
        dn = img[..., 1].astype(float)
        k8 = 10.0  # e- per output DN
        assert dn.mean() == pytest.approx(1000.0 / k8, rel=3e-3)
        expected_var = (1000.0 + 10.0**2) / k8**2 + 1.0 / 12.0
        assert dn.var() == pytest.approx(expected_var, rel=0.04)
        assert info["mean_signal_e"] == pytest.approx(1000.0, rel=3e-3)

    def test_noise_off_is_exact(self):
        # full well 255 e-, 1 e-/DN: output code = round(255 * radiance), no noise
        s = ResponseSettings(
            exposure_ev=0.0, full_well_e=255.0, gain_e_per_dn=1.0, noise=False, srgb=False, bloom="none"
        )
        levels = np.array([0.0, 0.1, 0.2, 0.5, 0.9, 1.0, 3.0])
        rad = np.repeat(levels[None, :, None], 3, axis=2)
        img, _ = apply_response(rad, s)
        assert img[0, :, 0].tolist() == [0, 26, 51, 128, 230, 255, 255]

    def test_same_seed_same_bytes_other_seed_differs(self):
        s = ResponseSettings(exposure_ev=-1.0, noise_seed=7)
        rad = np.random.default_rng(0).uniform(0, 1, (64, 64, 3)).astype(np.float32)
        a, _ = apply_response(rad, s, seed=1)
        b, _ = apply_response(rad, s, seed=1)
        c, _ = apply_response(rad, s, seed=2)
        d, _ = apply_response(rad, ResponseSettings(exposure_ev=-1.0, noise_seed=8), seed=1)
        assert a.tobytes() == b.tobytes()
        assert not np.array_equal(a, c)
        assert not np.array_equal(a, d)

    def test_bad_seed(self):
        with pytest.raises(InputError, match="seed"):
            apply_response(_flat(4, 4), ResponseSettings(), seed=-3)


# ----------------------------------------------------------------------------- exposure
class TestExposure:
    def test_fixed_exposure_scale(self):
        s = ResponseSettings(exposure_ev=2.0, noise=False)
        mu, info = expected_electrons(_flat(4, 4, 0.25), s)
        assert info["exposure_scale_e_per_unit"] == pytest.approx(4.0 * s.full_well_e)
        assert np.allclose(mu, s.full_well_e)

    def test_auto_exposure_hits_percentile_target(self):
        rng = np.random.default_rng(3)
        rad = rng.lognormal(-2.0, 1.0, (128, 128, 3))
        s = ResponseSettings(auto_exposure_percentile=95.0, auto_exposure_target=0.7)
        mu, info = expected_electrons(rad, s)
        assert info["exposure_mode"] == "auto"
        assert np.percentile(mu.max(axis=-1), 95.0) == pytest.approx(0.7 * s.full_well_e, rel=1e-9)
        # about 5 % of pixels are brighter than the target
        assert np.mean(mu.max(axis=-1) > 0.7 * s.full_well_e) == pytest.approx(0.05, abs=1e-3)

    def test_auto_exposure_luminance_and_mask(self):
        rad = _flat(32, 32, 0.2).astype(float)
        mask = np.zeros((32, 32), bool)
        mask[8:24, 8:24] = True
        rad[~mask] = 50.0  # outside the image circle: must not be metered
        s = ResponseSettings(auto_exposure_metric="luminance", auto_exposure_target=0.5)
        mu, info = expected_electrons(rad, s, valid_mask=mask)
        assert info["auto_exposure_value"] == pytest.approx(0.2)
        assert np.allclose(mu[mask], 0.5 * s.full_well_e)
        assert np.all(mu[~mask] == 0)

    def test_black_image_falls_back(self):
        img, info = apply_response(np.zeros((32, 32, 3)), ResponseSettings())
        assert info["exposure_mode"] == "auto_fallback" and info["exposure_ev"] == 0.0
        # read noise only: 3 e- rms is 3e-4 of full well; the sRGB toe (12.92x) makes it ~1 code
        assert img.max() <= 4 and img.mean() < 1.0
        dark, _ = apply_response(np.zeros((32, 32, 3)), ResponseSettings(noise=False))
        assert not dark.any()

    def test_sun_saturates_and_blooms_with_auto_exposure(self):
        lens = Lens.from_fov("equidistant", 180.0, 60.0, 128, 128)
        rad = np.full((128, 128, 3), 0.05) * np.array([0.5, 0.7, 1.0])
        # sun: radiance 1e5 x the sky over a disc of 0.2 px (0.53 deg at 0.67 deg/px)
        rad[40, 70] = 0.2 * 5e3
        s = ResponseSettings(bloom_spill_fraction=0.01, bloom_max_radius_px=24.0)
        img, info = apply_response(rad, s, seed=0, lens=lens)
        assert np.all(img[40, 70] == 255)
        # auto exposure puts the blue sky at 0.8 full well: k = 8000 e- / 0.05 = 1.6e5 e- per unit.
        # 1 % of the sun's 1.6e8 e- excess spills: 1.6e6 e- fill ~800 blue pixels with 2000 e- of
        # room each (a blob of radius ~16 px) and ~270 red ones (radius ~9 px).
        assert info["exposure_scale_e_per_unit"] == pytest.approx(1.6e5, rel=1e-6)
        assert img[35, 70].min() == 255 and img[40, 65].min() == 255
        assert img[40, 84, 2] == 255 and img[40, 84, 0] < 255
        assert img[40, 90].max() < 255 and img[64, 64].max() < 255  # the sky is not saturated
        n_circle = np.pi * 60**2
        assert 700 / n_circle < info["saturated_pixel_fraction"] < 900 / n_circle
        assert info["exposure_mode"] == "auto"


# ----------------------------------------------------------------------------- full well and bloom
class TestBloom:
    FW = 100.0

    def _spot(self, peak=5000.0, shape=(101, 41)):
        q = np.full(shape + (3,), 20.0)
        q[50, 20] = peak
        return q

    def test_overexposed_flat_field_saturates_everywhere(self):
        s = ResponseSettings(exposure_ev=3.0, bloom="column")  # 8 x full well
        img, info = apply_response(_flat(16, 16, 1.0), s, seed=2)
        assert np.all(img == 255)
        assert info["saturated_fraction"] == 1.0 and info["clipped_fraction"] == 1.0
        # nowhere to spill: the excess runs off the column ends (no drain in column mode at spill 1)
        assert info["lost_edge_e"] + info["drained_e"] == pytest.approx(info["excess_e"], rel=1e-12)

    def test_full_well_level_maps_to_white(self):
        """Charge at full well reads 1.0 (255); 3 DN of 4095 below it reads 254.8 -> 255, 1/2 -> 128."""
        s = ResponseSettings(
            exposure_ev=0.0, noise=False, bloom="none", full_well_e=4095.0, gain_e_per_dn=1.0, srgb=False
        )
        img, _ = apply_response(np.array([[[1.0, 1.0 - 3.0 / 4095, 0.25]]]), s)
        assert img[0, 0].tolist() == [255, 255, 64]  # 0.25 x 255 = 63.75 -> 64
        img, _ = apply_response(np.array([[[1.0 - 6.0 / 4095, 1.0 - 9.0 / 4095, 0.0]]]), s)
        assert img[0, 0].tolist() == [255, 254, 0]  # 254.63 -> 255, 254.44 -> 254

    def test_clip_at_full_well_without_bloom(self):
        s = ResponseSettings(full_well_e=self.FW, bloom="none")
        q, info = clip_and_bloom(self._spot(), s)
        assert q.max() == self.FW
        assert info["drained_e"] == pytest.approx(4900.0 * 3)
        assert np.all(q[49, 20] == 20.0)

    @pytest.mark.parametrize("mode", ["column", "radial"])
    def test_bloom_conserves_charge(self, mode):
        s = ResponseSettings(full_well_e=self.FW, bloom=mode, bloom_spill_fraction=1.0, bloom_max_radius_px=None)
        q0 = self._spot()
        q, info = clip_and_bloom(q0, s)
        assert q.max() <= self.FW
        assert info["drained_e"] == pytest.approx(0.0, abs=1e-6)
        assert info["lost_edge_e"] == pytest.approx(0.0, abs=1e-6)
        assert q.sum() == pytest.approx(q0.sum(), rel=1e-12)

    def test_partial_spill_accounts_for_drain(self):
        s = ResponseSettings(full_well_e=self.FW, bloom="radial", bloom_spill_fraction=0.25, bloom_max_radius_px=None)
        q0 = self._spot()
        q, info = clip_and_bloom(q0, s)
        assert info["drained_e"] == pytest.approx(0.75 * 4900.0 * 3)
        assert q.sum() + info["drained_e"] + info["lost_edge_e"] == pytest.approx(q0.sum(), rel=1e-12)

    def test_column_bloom_stays_in_column_and_is_symmetric(self):
        q0 = self._spot()[..., 0]  # spot at row 50 of 101
        excess = np.maximum(q0 - self.FW, 0)
        q, lost = bloom_column(excess, np.minimum(q0, self.FW), self.FW)
        changed = np.argwhere(q != np.minimum(q0, self.FW))
        assert set(changed[:, 1]) == {20}
        # 4900 e- over rooms of 80 e-: 61.25 pixels, half above and half below
        assert np.array_equal(q[:, 20], q[::-1, 20])
        assert np.sum(q[:, 20] == self.FW) == 1 + 2 * 30
        assert q[50 - 31, 20] == pytest.approx(20.0 + 0.625 * 80.0)
        assert q[50 - 32, 20] == 20.0
        assert lost == 0.0

    def test_column_bloom_runs_off_edges(self):
        q0 = self._spot(peak=1e6)[..., 0]
        q, lost = bloom_column(np.maximum(q0 - self.FW, 0), np.minimum(q0, self.FW), self.FW)
        assert np.all(q[:, 20] == self.FW)
        assert q.sum() + lost == pytest.approx(q0.sum(), rel=1e-12)

    def test_radial_bloom_spreads_only_from_saturated_pixels(self):
        q0 = np.full((41, 41), 20.0)
        q0[20, 20] = 5000.0
        q0[5, 5] = 99.0  # bright but below full well: must not spread
        q, unplaced = bloom_radial(np.maximum(q0 - self.FW, 0), np.minimum(q0, self.FW), self.FW)
        assert unplaced == pytest.approx(0.0, abs=1e-9)
        changed = q != q0
        changed[20, 20] = False
        yy, xx = np.nonzero(changed)
        dist = np.hypot(yy - 20, xx - 20)
        assert dist.max() < 6.0  # 4900 e- / 80 e- room = 61 px: a disc of radius ~4.4
        assert q[5, 5] == 99.0
        # ring symmetry: the blob is invariant under 90-degree rotation and transposition
        w = q[10:31, 10:31]
        assert np.allclose(w, np.rot90(w)) and np.allclose(w, w.T)

    def test_radial_bloom_two_regions_share_and_conserve(self):
        """A big spill next to a small one outgrows its own Voronoi cell and continues past it."""
        q0 = np.full((101, 101), 20.0)
        q0[50, 50] = 100.0 + 50000.0  # needs 625 px of 80 e- room: radius ~14 px
        q0[50, 54] = 100.0 + 800.0  # needs 10 px
        q, unplaced = bloom_radial(np.maximum(q0 - self.FW, 0), np.minimum(q0, self.FW), self.FW)
        assert unplaced == pytest.approx(0.0, abs=1e-6)
        assert q.sum() == pytest.approx(q0.sum(), rel=1e-12)
        assert q.max() <= self.FW
        full = np.argwhere(q == self.FW)
        assert full[:, 1].max() >= 64  # beyond the small spot, on the far side of the big one's cell
        assert np.hypot(full[:, 0] - 50, full[:, 1] - 51).max() < 17

    def test_radial_bloom_many_regions_conserve(self):
        rng = np.random.default_rng(5)
        q0 = rng.uniform(0, 90, (64, 64))
        spots = rng.integers(0, 64, (40, 2))
        q0[spots[:, 0], spots[:, 1]] = rng.uniform(100, 3000, 40)
        q, unplaced = bloom_radial(np.maximum(q0 - self.FW, 0), np.minimum(q0, self.FW), self.FW, max_radius_px=None)
        assert unplaced == 0.0 or unplaced == pytest.approx(0.0, abs=1e-6)
        assert q.sum() == pytest.approx(q0.sum(), rel=1e-12)
        assert q.max() <= self.FW and np.all(q >= np.minimum(q0, self.FW))

    def test_radial_bloom_respects_max_radius(self):
        q0 = np.full((41, 41), 20.0)
        q0[20, 20] = 1e6
        q, unplaced = bloom_radial(np.maximum(q0 - self.FW, 0), np.minimum(q0, self.FW), self.FW, max_radius_px=3.0)
        yy, xx = np.nonzero(q > 20.0)
        assert np.hypot(yy - 20, xx - 20).max() <= 3.0
        assert q.sum() + unplaced == pytest.approx(q0.sum(), rel=1e-12)

    def test_no_saturation_is_identity(self):
        q0 = np.random.default_rng(0).uniform(0, 99, (16, 16, 3))
        for mode in ("none", "column", "radial"):
            q, info = clip_and_bloom(q0, ResponseSettings(full_well_e=self.FW, bloom=mode))
            assert np.array_equal(q, q0) and info["excess_e"] == 0.0


# ----------------------------------------------------------------------------- vignetting
class TestVignetting:
    def test_cos4_with_lens(self):
        lens = Lens.from_fov("equidistant", 180.0, 30.0, 64, 64)
        v = vignetting_factor(ResponseSettings(vignetting="cos4"), (64, 64), lens=lens)
        theta = lens.theta(np.hypot(np.arange(64) - lens.cx, 32 - lens.cy))
        assert np.allclose(v[32], np.clip(np.cos(np.nan_to_num(theta, nan=np.pi / 2)), 0, 1) ** 4)
        assert v.max() <= 1.0

    def test_cos4_needs_geometry(self):
        with pytest.raises(InputError, match="cos4"):
            vignetting_factor(ResponseSettings(vignetting="cos4"), (8, 8))

    def test_polynomial_radius(self):
        s = ResponseSettings(vignetting="polynomial", vignetting_coeffs=(-0.3,))
        mask = np.hypot(*np.mgrid[-32:32, -32:32] + 0.5) < 30
        v = vignetting_factor(s, (64, 64), valid_mask=mask)
        assert v[31:33, 31:33].min() > 0.999
        assert v[32, 2] == pytest.approx(1 - 0.3 * (29.5 / np.sqrt(mask.sum() / np.pi)) ** 2, rel=1e-3)

    def test_vignetting_darkens_edge_in_image(self):
        s = ResponseSettings(exposure_ev=1.0, noise=False, vignetting="polynomial", vignetting_coeffs=(-0.5,))
        img, _ = apply_response(_flat(64, 64, 0.3), s)
        assert img[32, 32, 0] > img[32, 1, 0]


# ----------------------------------------------------------------------------- sRGB and 8-bit
class TestEncoding:
    def test_srgb_round_trip(self):
        x = np.linspace(0, 1, 10001)
        assert np.allclose(srgb_decode(srgb_encode(x)), x, atol=1e-12)

    def test_srgb_reference_values(self):
        # IEC 61966-2-1: linear 0.5 -> 0.7354, linear 0.18 -> 0.4614; the toe is 12.92 x
        assert srgb_encode(np.array(0.5)) == pytest.approx(0.735357, abs=1e-6)
        assert srgb_encode(np.array(0.18)) == pytest.approx(0.461356, abs=1e-6)
        assert srgb_encode(np.array(0.001)) == pytest.approx(0.01292)

    def test_8bit_code_round_trip(self):
        codes = np.arange(256)
        assert np.array_equal(quantize_8bit(srgb_encode(srgb_decode(codes / 255.0))), codes)

    def test_8bit_rounding_not_truncation(self):
        v = np.array([0.0, 0.4 / 255, 0.5 / 255, 0.999 / 255, 254.6 / 255, 1.0, 1.5, -0.2, np.nan])
        assert quantize_8bit(v).tolist() == [0, 0, 1, 1, 255, 255, 255, 0, 0]
        assert quantize_8bit(v).dtype == np.uint8

    def test_invert_response(self):
        s = ResponseSettings(exposure_ev=0.0, noise=False, bloom="none")
        rad = np.random.default_rng(2).uniform(0.05, 0.9, (32, 32, 3))
        img, info = apply_response(rad, s)
        back = invert_response(img, info)
        # error bound: half an 8-bit sRGB step (1.7 % at L = 0.05) plus half a 12-bit ADC step
        v = srgb_encode(rad)
        half = 0.5 / 255
        bound = np.maximum(srgb_decode(v + half) - rad, rad - srgb_decode(v - half)) + 0.5 / 4095
        assert np.all(np.abs(back - rad) <= bound)


# ----------------------------------------------------------------------------- image circle and inputs
class TestMaskAndInputs:
    def test_outside_mask_is_zero(self):
        mask = np.zeros((32, 32), bool)
        mask[4:28, 4:28] = True
        img, info = apply_response(_flat(32, 32, 0.3), ResponseSettings(), seed=1, valid_mask=mask)
        assert np.all(img[~mask] == 0) and img[mask].min() > 0
        assert info["valid_fraction"] == pytest.approx(mask.mean())

    def test_lens_gives_default_mask_and_nan_outside_allowed(self):
        lens = Lens.from_fov("equidistant", 180.0, 20.0, 48, 48)
        rad = _flat(48, 48, 0.3)
        rad[0, 0] = np.nan
        img, _ = apply_response(rad, ResponseSettings(), lens=lens)
        assert img[0, 0].tolist() == [0, 0, 0] and img[24, 24].min() > 0

    def test_nan_inside_rejected(self):
        rad = _flat(8, 8)
        rad[3, 5, 1] = np.nan
        with pytest.raises(InputError, match="row 3, column 5"):
            apply_response(rad, ResponseSettings())

    @pytest.mark.parametrize("bad", [np.zeros((8, 8)), np.zeros((8, 8, 4)), np.zeros((8, 8, 3), np.uint8)])
    def test_bad_radiance(self, bad):
        with pytest.raises(ImageShapeError, match="radiance"):
            apply_response(bad, ResponseSettings())

    def test_bad_mask_shape(self):
        with pytest.raises(ImageShapeError, match="valid_mask"):
            apply_response(_flat(8, 8), ResponseSettings(), valid_mask=np.ones((4, 4), bool))

    def test_dict_settings_validated(self):
        img, info = apply_response(_flat(8, 8), {"exposure_ev": 0.0, "noise": False})
        assert info["exposure_mode"] == "fixed"
        with pytest.raises(ResponseSettingsError, match="full_well_e"):
            apply_response(_flat(8, 8), {"full_well_e": 0})


# ----------------------------------------------------------------------------- serialisation and processes
class TestSerialisation:
    def test_unlimited_radius_survives_toml_and_json(self):
        import json

        import tomli_w
        import tomllib

        s = ResponseSettings(bloom_max_radius_px=None, exposure_ev=-1.0)
        assert s.bloom_max_radius_px == ResponseSettings(bloom_max_radius_px=float("inf")).bloom_max_radius_px
        dumped = {k: v for k, v in s.model_dump(mode="json").items() if v is not None}  # what a scene writes
        assert ResponseSettings.from_dict(tomllib.loads(tomli_w.dumps(dumped))) == s
        assert ResponseSettings.from_dict(json.loads(json.dumps(s.to_dict()))) == s

    def test_bit_identical_in_a_fresh_process(self):
        """The noise stream depends only on (noise_seed, seed): a new interpreter gives the same bytes."""
        import subprocess
        import sys

        code = (
            "import numpy as np, sys;"
            "from synth.response import ResponseSettings, apply_response;"
            "rad = np.linspace(0, 1, 32 * 32 * 3).reshape(32, 32, 3);"
            "img, _ = apply_response(rad, ResponseSettings(noise_seed=9), seed=4);"
            "sys.stdout.write(img.tobytes().hex())"
        )
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
        rad = np.linspace(0, 1, 32 * 32 * 3).reshape(32, 32, 3)
        img, _ = apply_response(rad, ResponseSettings(noise_seed=9), seed=4)
        assert out == img.tobytes().hex()
