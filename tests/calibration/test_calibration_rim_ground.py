"""Image circle of a tilted FOV 180 lens: rim points with ground inside them (analytic skies)."""

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import calib_skysim as S  # noqa: E402

from allsky_core.calibration.edges import circle_above_horizon, detect_image_circle  # noqa: E402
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
