"""What a real camera adds to the calibration targets, drawn analytically (no renders): a sun bloomed
into a saturated circumsolar region with a bright cloud attached, and an image-circle rim behind a
dome housing with a dim band inside it and a glow beyond it at long exposures."""

import dataclasses
import math

import numpy as np
import pytest

from allsky_core.calibration import detect_image_circle, detect_sun, rim_profiles


def _bloomed_sun(size=600, sun=(300.4, 299.6)):
    yy, xx = np.mgrid[:size, :size]
    img = np.full((size, size, 3), 120, np.uint8)
    d = np.hypot(xx - sun[0], yy - sun[1])
    img[d < 90] = 230  # bright circumsolar sky, not saturated
    img[d < 60] = 255  # saturated circumsolar region about the sun
    # a bright cloud edge saturated next to it, attached: the region becomes lopsided
    cloud = (np.abs(xx - sun[0] - 20) < 45) & (yy > sun[1] - 130) & (yy < sun[1] - 30)
    img[cloud] = 255
    return img, np.array(sun)


def test_a_bloomed_sun_is_the_centre_of_its_saturated_core_not_its_centroid():
    img, sun = _bloomed_sun()
    plain = detect_sun(img, max_area_fraction=0.2, min_roundness=0.2)
    deep = detect_sun(img, max_area_fraction=0.2, min_roundness=0.2, circumsolar_area_px=math.pi * 30 ** 2)
    off_plain = float(np.hypot(*(plain.pixel - sun)))
    off_deep = float(np.hypot(*(deep.pixel - sun)))
    assert off_plain > 15.0  # the centroid follows the cloud
    assert off_deep < 0.5 * off_plain
    assert off_deep < 2.0 * math.sqrt(2.0) * deep.sigma_px  # its sigma covers its error
    # a compact core (smaller than the circumsolar area) keeps the centroid
    small = detect_sun(img, max_area_fraction=0.2, min_roundness=0.2, circumsolar_area_px=1e6)
    np.testing.assert_allclose(small.pixel, plain.pixel)


def _housed_rim(gain, size=1200, centre=(601.3, 598.7), rim=540.0):
    """A lens's rim as on the WAHRSIS cameras: the sky ends 30-90 px inside it against a housing (not a
    circle), a dim band of lit lens field follows, then the fall to black, blurred; at long
    exposures (``gain`` 4) a faint glow beyond it."""
    yy, xx = np.mgrid[:size, :size].astype(float)
    r = np.hypot(xx - centre[0], yy - centre[1])
    phi = np.arctan2(yy - centre[1], xx - centre[0])
    sky_end = rim - 60.0 - 30.0 * np.sin(3 * phi)
    lin = np.where(r < sky_end, 0.3, 0.012)
    lin = lin * 0.5 * (1 - np.tanh((r - rim) / 2.0))  # the rim, blurred over a few px
    lin = lin + 0.0015 * np.exp(-np.maximum(r - rim, 0) / 12.0) * (r > rim - 5)  # the glow
    lin = np.clip(gain * lin, 0, 1)
    srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    return np.repeat((np.round(255 * srgb)).astype(np.uint8)[..., None], 3, axis=2), np.array(centre), rim


@pytest.mark.parametrize("gain", [1.0, 4.0])
def test_the_image_circle_is_the_visible_rim_behind_a_housing(gain):
    img, centre, rim = _housed_rim(gain)
    c = detect_image_circle(img)
    assert np.hypot(c.cx - centre[0], c.cy - centre[1]) < 1.0
    assert abs(c.radius_px - rim) < 1.5
    r = rim_profiles(img, c).residuals_px
    assert np.nanmedian(np.abs(r)) < 1.0


def test_the_best_circle_through_a_rim_leaves_out_a_hidden_sector():
    # The rim of _housed_rim with a dark wedge over 40 deg of it (a housing or mast 20 px inside) and
    # the rim read about a circle 4 px off: the best circle through the visible rim is the true one.
    from allsky_core.calibration import rim_circle

    img, centre, rim = _housed_rim(1.0)
    yy, xx = np.mgrid[: img.shape[0], : img.shape[1]].astype(float)
    r = np.hypot(xx - centre[0], yy - centre[1])
    phi = np.degrees(np.arctan2(yy - centre[1], xx - centre[0])) % 360
    img[(phi > 280) & (phi < 320) & (r > rim - 20)] = 0
    off = detect_image_circle(img)
    off = dataclasses.replace(off, cx=off.cx + 4.0)
    prof = rim_profiles(img, off)
    hidden = (prof.angles_deg > 285) & (prof.angles_deg < 315)
    assert not np.any(np.abs(prof.residuals_px[hidden]) < 10)  # the wedge reads no rim, or one far inside
    best = rim_circle(prof, off, band_px=3.0)
    assert np.hypot(best.cx - centre[0], best.cy - centre[1]) < 1.0
    assert abs(best.radius_px - rim) < 1.0
