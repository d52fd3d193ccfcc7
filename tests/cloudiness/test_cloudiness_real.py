"""Segmentation and the obstacle mask on the real WAHRSIS 3/4 pair, scored on its hand labels.

Labels: ``tests/data/wahrsis/labels/`` (made by hand from the images before any method ran on
them). ``clear_sky_colour``'s thresholds were chosen on wahrsis3; wahrsis4 is the held-out check.
The bound: the recommended method for real skies must get at least 85 % of the labelled sky and
cloud pixels right (mean of the two class accuracies) on each camera, and be the best of every
registered method that needs no clear-sky library; the obstacle mask must find at least 60 % of
the labelled obstacle pixels and mark at most 2 % of the labelled sky and cloud as obstacle.

How the 85 % was chosen: it was first set after measuring (94.7 % on wahrsis3, 89.5 % on
wahrsis4 at the time; 94.9 / 91.2 % now), as a floor some 5 points below the held-out camera; with
a sky+cloud accuracy A, the cloud-fraction error of a half-covered sky is at most 1 - A when all
errors fall one way. The labels cover easy pixels only (no cloud edges, nothing within about
7 deg of the sun), so the figure is an upper bound of the accuracy on the whole sky, and the bound
says nothing of edges.

The cloud fraction's sigma (``CloudFraction.sigma_in_doubt``: the pixels in doubt, with the edge
ring :func:`~allsky_core.cloudiness.fringe_ring_px` wide for the camera, uniform between the bounds
they set) is checked on the labels too: over the labelled sky and cloud pixels, the
labels' fraction lies within the 95 % interval that the same rule gives on those pixels (the
central 95 % of the bounds that the pixels in doubt set), without the pipeline's one-point floor.
"""

import numpy as np
import pytest

import real_labels as R
from allsky_core.cloudiness import METHODS, ObstacleMask, fringe_ring_px, obstacle_mask_from_images, pixels_in_doubt
from allsky_core.errors import InputError
from allsky_core.uncertainty.intervals import interval_rectangular_normal

#: The method recommended for real skies.
REAL_DEFAULT = "clear_sky_colour"
BOUND = 0.85


def test_labels_are_sane():
    for st in R.STATIONS:
        codes, circ = R.label_map(st)
        n = {c: int((codes == c).sum()) for c in (R.SKY, R.CLOUD, R.OBSTACLE)}
        assert min(n.values()) >= 300, (st, n)
        assert circ.sum() >= 300 and (codes[circ] == R.SKY).all()
        zen, _ = R.camera(st).zenith_azimuth_maps()
        # sky and cloud lie inside the lens's 90 deg circle; obstacles (housing, walls) may reach the rim
        assert np.isfinite(zen[(codes == R.SKY) | (codes == R.CLOUD)]).all(), "sky and cloud labels inside the circle"


def test_every_real_method_is_registered():
    assert set(R.REAL_METHODS) <= set(METHODS)


@pytest.mark.parametrize("station", R.STATIONS)
def test_recommended_method_is_best_on_the_labels(station):
    scores = {m: R.score(station, m) for m in R.REAL_METHODS}
    best = scores[REAL_DEFAULT]
    assert best["sky_cloud"] >= BOUND, best
    for m, r in scores.items():
        assert best["sky_cloud"] >= r["sky_cloud"], (m, r, best)
    # circumsolar clear sky is clear and dark bases are cloud
    assert best["circumsolar"] >= 0.8 and best["cloud"] >= 0.8, best
    assert 0.3 < best["cf_solid_angle_70"] < 0.7


@pytest.mark.parametrize("station", R.STATIONS)
def test_obstacle_mask_on_the_labels(station, tmp_path):
    om = R.obstacles(station)
    codes, _ = R.label_map(station)
    assert om.mask[codes == R.OBSTACLE].mean() >= 0.6
    assert om.mask[(codes == R.SKY) | (codes == R.CLOUD)].mean() <= 0.02
    p = om.save(tmp_path / "obstacles.png")
    back = ObstacleMask.load(p, om.shape)
    assert np.array_equal(back.mask, om.mask)
    # masked pixels leave the cloud fraction
    _, res = R.classify(station, REAL_DEFAULT)
    assert not (res.segmentation.cloud & om.mask).any()
    assert res.fractions["pixel_count"].n_excluded >= int(om.mask.sum())


def test_obstacle_mask_errors(tmp_path):
    cam = R.camera("wahrsis3")
    with pytest.raises(InputError):
        obstacle_mask_from_images([], cam)
    with pytest.raises(Exception) as e:
        obstacle_mask_from_images([R.load_image("wahrsis4")], cam)
    assert "shape" in str(e.value)
    with pytest.raises(InputError):
        ObstacleMask.load(tmp_path / "missing.png")


@pytest.mark.parametrize("station", R.STATIONS)
def test_cloud_fraction_sigma_holds_on_the_labels(station):
    codes, _ = R.label_map(station)
    _, res = R.classify(station, REAL_DEFAULT)
    valid, cloud = res.masks.valid, res.segmentation.cloud
    lab = valid & ((codes == R.SKY) | (codes == R.CLOUD))
    truth = float((codes[lab] == R.CLOUD).mean())
    est = float(cloud[lab].mean())
    doubt = pixels_in_doubt(cloud, valid, res.segmentation.ambiguous, fringe_ring_px(R.camera(station))) & lab
    share = float(doubt.sum() / lab.sum())
    assert res.segmentation.ambiguous is not None and 0.0 < share / np.sqrt(12.0) < 0.1, share
    bounds = (est - float((doubt & cloud).sum() / lab.sum()), est + float((doubt & ~cloud).sum() / lab.sum()))
    ci = interval_rectangular_normal(*bounds, 0.0)
    assert ci.lo <= truth <= ci.hi, (station, est, truth, bounds, ci)
