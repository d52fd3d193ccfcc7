"""Monte Carlo validation of the predicted σ and the 95 % intervals, through Camera, for the four fisheye lenses.

Criteria from the project's issue: predicted σ within ±25 % of the empirical σ
for cloud base and position; 95 % intervals cover the truth in 90-98 % of trials.
Trials are few (fast test); bench/uncertainty_montecarlo.py runs more.
"""

import numpy as np
import pytest

from allsky_core import Camera, Lens
from allsky_core.errors import InputError
from allsky_core.uncertainty import chain as ch
from allsky_core.uncertainty import montecarlo as mc

LENSES = [("equidistant", 190.0), ("equisolid", 190.0), ("orthographic", 180.0), ("stereographic", 190.0)]


@pytest.mark.parametrize("projection, fov", LENSES)
def test_predicted_sigma_and_coverage(projection, fov):
    cam = Camera(Lens.from_fov(projection, fov, 127.0, 256, 256))
    rig = ch.StereoRig(cam, cam, (0.0, 0.0, 0.0), (800.0, 0.0, 0.0))
    pts = np.array([[400.0, 900.0, 1500.0], [-900.0, -600.0, 2000.0]])
    v = mc.validate_stereo(rig, pts, pixel_sigma_px=0.7, heading_sigma_deg=1.0, tilt_sigma_deg=0.5,
                           n_trials=500, rng=11)
    ratio = v.sigma_ratio
    assert np.all((ratio > 0.75) & (ratio < 1.25)), ratio
    for cov in (v.coverage_gaussian, v.coverage_ellipse):
        assert np.all((cov >= 0.90) & (cov <= 0.98)), cov


def test_skewed_case_ellipse_interval_is_asymmetric():
    """Short baseline, distant point: z ∝ 1/disparity is skewed; the ellipse interval is longer upwards."""
    cam = Camera(Lens.from_fov("equidistant", 190.0, 127.0, 256, 256))
    rig = ch.StereoRig(cam, cam, (0.0, 0.0, 0.0), (150.0, 0.0, 0.0))
    pa, pb, _ = rig.project(np.array([[2500.0, 0.0, 2500.0]]))
    r = ch.stereo_uncertainty(rig, pa, pb, pixel_sigma_px=0.5)
    z = r.value[0, 2]
    assert (r.ci95_hi[0, 2] - z) > 1.2 * (z - r.ci95_lo[0, 2])


def test_validation_errors():
    cam = Camera(Lens.from_fov("equidistant", 190.0, 127.0, 256, 256))
    rig = ch.StereoRig(cam, cam, (0.0, 0.0, 0.0), (800.0, 0.0, 0.0))
    with pytest.raises(InputError, match="at least one must be > 0"):
        mc.validate_stereo(rig, [[0, 0, 1000.0]], pixel_sigma_px=0, heading_sigma_deg=0, tilt_sigma_deg=0)
    with pytest.raises(InputError, match="tilt_sigma_deg"):
        mc.validate_stereo(rig, [[0, 0, 1000.0]], pixel_sigma_px=1, heading_sigma_deg=0, tilt_sigma_deg=-1)
    with pytest.raises(InputError, match="field of view"):
        mc.validate_stereo(rig, [[0, 0, -1000.0]], pixel_sigma_px=1, heading_sigma_deg=0, tilt_sigma_deg=0)
