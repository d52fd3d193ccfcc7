"""Standard error of a saturated sun's centroid, and its use in the sun-track adjustment.

The quantisation model (:func:`sun_quantisation_sigma_px`) is checked against a
Monte Carlo of the touched-pixel set of the disc's projected outline (pure
geometry, no renderer); the sun-track options (sigma model, variance factor,
dropping a frame far off its a-priori error) on small analytic images
(calib_skysim, 128 px). The rendered figures (sun-track z-scores over seeds and
geometries) are in ``bench/bench_calibration.py --suntrack``.
"""

import math

import numpy as np
import pytest

import calib_skysim as S
from allsky_core.calibration import calibrate_sun_track, sun_direction_enu
from allsky_core.calibration.sun import SUN_RADIUS_DEG, sun_quantisation_sigma_px
from allsky_core.camera import enu_from_zenith_azimuth
from allsky_core.errors import InputError, NoDetectionError

LAT, LON, ALT = 53.28, -9.06, 20.0


def _disc_extent_px(cam, zenith_deg, azimuth_deg):
    """Extent along u and v of the projected outline of the solar disc [px]."""
    d = enu_from_zenith_azimuth(math.radians(zenith_deg), math.radians(azimuth_deg))
    a = np.cross(d, [0.0, 0.0, 1.0])
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    t = np.linspace(0, 2 * np.pi, 721)
    r = math.radians(SUN_RADIUS_DEG)
    rim = math.cos(r) * d + math.sin(r) * (np.cos(t)[:, None] * a + np.sin(t)[:, None] * b)
    p, _ = cam.project(rim)
    centre, _ = cam.project(d)
    return centre, p.max(axis=0) - p.min(axis=0)


def _monte_carlo_rms(extent_px, n=20000, seed=0):
    """RMS error of the midpoint of the pixels an interval of ``extent_px`` touches (pixel centres at integers)."""
    c = np.random.default_rng(seed).uniform(0.0, 1.0, n)
    lo = np.floor(c - extent_px / 2 + 0.5)
    hi = np.floor(c + extent_px / 2 + 0.5)
    return float(np.sqrt(np.mean(((lo + hi) / 2 - c) ** 2)))


@pytest.mark.parametrize("projection,size", [("equidistant", 128), ("equidistant", 256), ("stereographic", 256),
                                             ("equisolid", 512)])
@pytest.mark.parametrize("zenith_deg", [20.0, 50.0, 75.0])
def test_quantisation_sigma_matches_a_monte_carlo_of_touched_pixels(projection, size, zenith_deg):
    cam = S.camera(projection, 180.0, size=size)
    centre, ext = _disc_extent_px(cam, zenith_deg, 130.0)
    mc = math.sqrt(0.5 * (_monte_carlo_rms(ext[0]) ** 2 + _monte_carlo_rms(ext[1], seed=1) ** 2))
    model = sun_quantisation_sigma_px(cam.lens, centre)
    assert model == pytest.approx(mc, rel=0.05)
    assert 1 / math.sqrt(48) - 1e-9 <= model <= 1 / math.sqrt(12) + 1e-9


def test_quantisation_sigma_bad_pixel():
    cam = S.camera("equidistant", 180.0, size=128)
    with pytest.raises(NoDetectionError, match="pixel_px.*outside the image circle"):
        sun_quantisation_sigma_px(cam.lens, [0.0, 0.0])


def _track(size=128, fake_frame=None):
    cam = S.camera("equidistant", 190.0, size=size, heading_deg=12.0, tilt_deg=0.7, tilt_azimuth_deg=60.0)
    times = [f"2026-06-21T{h:02d}:30:00Z" for h in range(6, 19, 2)]
    dirs = sun_direction_enu(times, LAT, LON, ALT)
    imgs = []
    for i, d in enumerate(dirs):
        if i == fake_frame:
            # The sun hidden, a saturated round blob 4 px beside it (bright cloud edge in horizon glow).
            img = S.render(cam, seed=10 + i, ss=2)
            p, _ = cam.project(d)
            vv, uu = np.mgrid[0:size, 0:size]
            img[np.hypot(uu - p[0] - 4.0, vv - p[1]) <= 1.6] = 255
        else:
            img = S.render(cam, seed=10 + i, ss=3, sun_dir=d, sun_radius_deg=0.8)
        imgs.append(img)
    spec = {"projection": "equidistant", "fov_deg": 190.0, "width": size, "height": size}
    return cam, imgs, times, spec


@pytest.fixture(scope="module")
def track():
    return _track()


def test_sun_track_drops_a_frame_far_off_its_standard_error():
    cam, imgs, times, spec = _track(fake_frame=3)
    cal = calibrate_sun_track(imgs, times, spec, LAT, LON, ALT)
    assert 3 not in cal.diagnostics["frames_used"]
    assert "not the sun's centre" in cal.diagnostics["frames_skipped"]["3"]
    assert abs(cal.values["heading_deg"] - 12.0) <= 0.1
    # The conservative blob model keeps the frame (its 0.3 px errors make 4 px look less extreme, and
    # the adjustment's own rejection divides by the s0 that frame inflates).
    old = calibrate_sun_track(imgs, times, spec, LAT, LON, ALT, sun_sigma="blob")
    assert 3 in old.diagnostics["frames_used"]


def test_sun_track_variance_factor(track):
    cam, imgs, times, spec = track
    a = calibrate_sun_track(imgs, times, spec, LAT, LON, ALT)
    e = calibrate_sun_track(imgs, times, spec, LAT, LON, ALT, variance_factor="estimated")
    s02 = a.diagnostics["sigma0"] ** 2
    assert a.diagnostics["sun_sigma_model"] == "quantisation"
    assert 1 / math.sqrt(48) - 1e-9 <= min(a.diagnostics["sun_sigma_px"])
    np.testing.assert_allclose(a.covariance, e.covariance * max(s02, 1.0) / s02, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(a.parameters, e.parameters)


def test_sun_track_option_errors(track):
    cam, imgs, times, spec = track
    with pytest.raises(InputError, match="sun_sigma: expected 'quantisation' or 'blob', got 'exact'"):
        calibrate_sun_track(imgs, times, spec, LAT, LON, ALT, sun_sigma="exact")
    with pytest.raises(InputError, match="variance_factor: expected 'at_least_one' or 'estimated', got 'one'"):
        calibrate_sun_track(imgs, times, spec, LAT, LON, ALT, variance_factor="one")
    with pytest.raises(InputError, match="ring_frames: expected at least 1 frame, got 0"):
        calibrate_sun_track(imgs, times, spec, LAT, LON, ALT, ring_frames=0)


def test_sun_track_rings_are_medians_over_frames(track):
    cam, imgs, times, spec = track
    cal = calibrate_sun_track(imgs, times, spec, LAT, LON, ALT, ring_frames=3)
    assert cal.diagnostics["image_circle"]["n_frames"] == 3 and cal.diagnostics["horizon"]["n_frames"] == 3
    one = calibrate_sun_track(imgs, times, spec, LAT, LON, ALT, ring_frames=1)
    assert one.diagnostics["image_circle"]["n_frames"] == 1
    # The principal point prior: the frames' jackknife error and the common-shift floor, never below it;
    # with edge_sigma="fixed" the fit's own error and the 0.05 px systematic.
    from allsky_core.calibration.edges import EDGE_SYSTEMATIC_FLOOR_PX, EDGE_SYSTEMATIC_PX

    assert cal.diagnostics["image_circle"]["sigma_px"] >= EDGE_SYSTEMATIC_FLOOR_PX
    fixed = calibrate_sun_track(imgs, times, spec, LAT, LON, ALT, ring_frames=3, edge_sigma="fixed")
    assert fixed.diagnostics["image_circle"]["sigma_px"] >= EDGE_SYSTEMATIC_PX
