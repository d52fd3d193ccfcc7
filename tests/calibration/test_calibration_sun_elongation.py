"""A sun core that touches something else saturated: its centroid's sigma carries the excess length.

The committed frame is station A of the integrity study's case 2773 (profile ``reporting256l``,
256 px, equidistant 190 deg, tilted 1.7 deg): a saturated cloud edge two pixels above the sun
touches its bloomed core, which is 5 px wide and 8 tall, and the core's centroid lies 1.1 px from
the sun. Truth (the rendered camera and the sun's pixel through it) is read here only, to score.
"""

import json
import math
import pathlib
import shutil

import numpy as np
import pytest

import imageio.v3 as iio

from allsky_core.calibration import auto
from allsky_core.calibration.auto import SUN_CORE_PIXEL_ELONGATION_PX, sun_core_elongation_sigma_px
from allsky_core.calibration.sun import sun_candidates

DATA = pathlib.Path(__file__).resolve().parents[1] / "data" / "sun" / "elongated256"


def _calibrate(tmp_path):
    from synth.commands.calibrate import calibrate_station

    station = tmp_path / "A"
    shutil.copytree(DATA, station)
    return calibrate_station(station)


def _truth():
    return json.loads((DATA / "truth.json").read_text())


def test_a_round_core_or_a_lens_ellipse_adds_nothing():
    assert sun_core_elongation_sigma_px((6.0, 6.0), 1.0) == 0.0
    # the pixels a disc touches: one more along one axis than the other
    assert sun_core_elongation_sigma_px((6.0 + SUN_CORE_PIXEL_ELONGATION_PX, 6.0), 1.0) == 0.0
    # an equisolid lens near its rim images a disc as an ellipse of axis ratio 0.6
    assert sun_core_elongation_sigma_px((10.0, 6.0), 0.6) == 0.0
    # three pixels beyond that: the sun lies within 1.5 px of the centroid along the major axis
    assert sun_core_elongation_sigma_px((10.0, 6.0), 1.0) == pytest.approx(3.0 / (2.0 * math.sqrt(3.0)))


def test_the_axes_of_a_saturated_core_are_its_extent():
    img = np.full((40, 40, 3), 120, np.uint8)
    vv, uu = np.mgrid[0:40, 0:40]
    img[np.hypot(uu - 20.0, vv - 20.0) <= 4.0] = 255
    disc = sun_candidates(img)[0]
    assert disc.axes_px[0] == pytest.approx(disc.axes_px[1], abs=0.01)
    assert disc.axes_px[0] == pytest.approx(8.0, abs=0.6)  # a disc's axes are its diameter
    img[12:17, 19:22] = 255  # a saturated speck touching the disc from above
    merged = sun_candidates(img)[0]
    assert merged.axes_px[0] > merged.axes_px[1] + 2.0


def test_an_elongated_sun_core_is_not_a_confident_heading(tmp_path, monkeypatch):
    truth = _truth()
    img = iio.imread(DATA / "frame_000.png")
    cal = _calibrate(tmp_path)
    d = cal.diagnostics
    assert d["heading_source"] == "sun"
    # the case: the core is longer than a disc's image, and its centroid 1 px or more from the sun
    core = [c for c in sun_candidates(img) if np.allclose(c.pixel, d["sun_pixel_px"])][0]
    assert core.axes_px[0] - core.axes_px[1] > 2.0
    assert math.dist(d["sun_pixel_px"], truth["sun_pixel_px"]) > 1.0
    true_heading = truth["camera"]["mount"]["heading_deg"]
    z = (cal.values["heading_deg"] - true_heading) / cal.sigma("heading_deg")
    assert abs(z) < 3.0, z
    # without the elongation term the same heading read as a 5 sigma error
    monkeypatch.setattr(auto, "sun_core_elongation_sigma_px", lambda axes, q: 0.0)
    bare = _calibrate(tmp_path / "bare")
    assert bare.values["heading_deg"] == pytest.approx(cal.values["heading_deg"], abs=1e-9)
    z_bare = (bare.values["heading_deg"] - true_heading) / bare.sigma("heading_deg")
    assert abs(z_bare) > 5.0, z_bare
