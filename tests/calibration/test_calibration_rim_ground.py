"""Image circle of a tilted FOV 180 lens: rim points with ground inside them (analytic skies)."""

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import calib_skysim as S  # noqa: E402

from scipy.special import ndtr  # noqa: E402

from allsky_core.calibration.edges import circle_above_horizon, detect_image_circle  # noqa: E402
from allsky_core.camera import zenith_azimuth_from_enu  # noqa: E402
from allsky_core.errors import InputError  # noqa: E402


def _err(c, cam):
    return math.hypot(c.cx - cam.lens.cx, c.cy - cam.lens.cy)


def test_ground_sliver_bias_removed_by_rim_points_above_horizon():
    # Tilted 1 deg: a sliver of ground up to 0.7 px wide inside the low half of the rim (128 px).
    before, after = [], []
    for seed in (1, 2, 3):
        cam = S.camera("equidistant", 180.0, size=128, tilt_deg=1.0, tilt_azimuth_deg=30.0)
        c = detect_image_circle(S.render(cam, seed=seed, ss=4))
        r = circle_above_horizon(c, cam)
        assert 0.3 < r.inliers.mean() < 1.0  # the low rim is dropped, the rest kept
        assert r.method.endswith("+above-horizon")
        before.append(_err(c, cam))
        after.append(_err(r, cam))
    assert min(before) > 0.1  # the bias the refit removes (0.13-0.14 px)
    assert max(after) < 0.08
    assert np.mean(after) < 0.6 * np.mean(before)


def _hazy_sky(cam, ss=4, blur_deg=1.0, sky=0.3, ground=0.016, seed=0):
    """Grey 8-bit image: a uniform sky fading into dark ground over a hazy horizon (normal CDF in
    zenith angle, ``blur_deg``), as on the study's renders, black outside the image circle."""
    lens = cam.lens
    off = (np.arange(ss) + 0.5) / ss - 0.5
    acc = np.zeros((lens.height, lens.width))
    vv, uu = np.mgrid[0 : lens.height, 0 : lens.width].astype(float)
    for oy in off:
        for ox in off:
            d, valid = cam.unproject(np.stack([uu + ox, vv + oy], -1).reshape(-1, 2))
            v = np.zeros(len(d))
            zd = np.degrees(zenith_azimuth_from_enu(d[valid])[0])
            v[valid] = ground + (sky - ground) * ndtr((90.0 - zd) / blur_deg)
            acc += v.reshape(acc.shape)
    lin = acc / ss**2
    lin = np.clip(lin + np.random.default_rng(seed).normal(0.0, 0.001, lin.shape) * (lin > 0), 0.0, 1.0)
    grey = np.floor(255.0 * S.srgb_encode(lin) + 0.5).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


@pytest.mark.parametrize("tilt_deg", [2.4, 3.0])
def test_a_ground_sliver_a_few_pixels_wide_is_not_taken_for_the_rim(tilt_deg):
    # 256 px, FOV 180, tilted 2.4-3 deg: 2.7-3.4 px of dark ground inside the low side of the rim,
    # behind a hazy horizon. The scaled stages' smoothing merged the horizon's fall with the rim's
    # and read the rim on the horizon there (centre 1.25-1.57 px off); the render-size detection
    # reads the true rim and is kept where the lit ground lies beyond the scaled stages' circle.
    cam = S.camera("equisolid", 180.0, size=256, fill=1.0, cx_off=0.0, cy_off=0.0, tilt_deg=tilt_deg,
                   tilt_azimuth_deg=120.0)
    c = detect_image_circle(_hazy_sky(cam))
    assert _err(c, cam) < 0.35
    assert abs(c.radius_px - cam.lens.f_px * 2.0 * math.sin(math.pi / 4.0)) < 0.35


def test_level_and_all_ground_rims_unchanged():
    cam = S.camera("equidistant", 180.0, size=96)
    c = detect_image_circle(S.render(cam, seed=1, ss=3))
    assert circle_above_horizon(c, cam) is c  # sky inside the whole rim
    cam = S.camera("equidistant", 190.0, size=96, tilt_deg=1.0)
    c = detect_image_circle(S.render(cam, seed=1, ss=3))
    assert circle_above_horizon(c, cam) is c  # ground all round: symmetric, kept


def test_circle_above_horizon_errors():
    cam = S.camera("equidistant", 180.0, size=64)
    c = detect_image_circle(S.render(cam, seed=1, ss=2))
    with pytest.raises(InputError, match="margin_px: expected a non-negative distance, got -0.1"):
        circle_above_horizon(c, cam, margin_px=-0.1)
    with pytest.raises(InputError, match="fit: the circle fit carries no edge points"):
        circle_above_horizon(dataclasses.replace(c, points_px=None), cam)
