"""Splitting of touching cloud regions in the cloud labelling (``allsky_core.geometry._common``)."""

import numpy as np
import pytest

from allsky_core.errors import InputError, NoDetectionError
from allsky_core.geometry._common import label_clouds, label_clouds_or_raise, split_regions

YY, XX = np.mgrid[:128, :128]


def disc(cx, cy, r):
    return (XX - cx) ** 2 + (YY - cy) ** 2 <= r * r


def lumpy_blob(seed):
    """One irregular cumulus-like blob: a core disc with overlapping lobes."""
    rng = np.random.default_rng(seed)
    b = disc(64, 64, 18)
    for _ in range(12):
        a, d, r = rng.uniform(0, 2 * np.pi), rng.uniform(8, 18), rng.uniform(5, 10)
        b |= disc(64 + d * np.cos(a), 64 + d * np.sin(a), r)
    return b


def test_two_touching_discs_split_into_their_discs():
    m = disc(45, 64, 20) | disc(80, 64, 18)
    assert label_clouds(m, split="none")[1] == 1
    lab, n = label_clouds(m, split="watershed")
    assert n == 2
    # each part holds one disc's centre and the larger disc is label 1
    assert lab[64, 45] == 1 and lab[64, 80] == 2
    # the cut lies near the neck between the two centres (x ~ 63)
    row = lab[64, 30:100]
    cut = 30 + int(np.argmax(row == 2))
    assert 58 <= cut <= 68
    assert np.array_equal(lab > 0, label_clouds(m, split="none")[0] > 0)


def test_large_and_small_disc_split():
    m = disc(40, 64, 20) | disc(72, 64, 12)
    assert label_clouds(m, split="watershed")[1] == 2


@pytest.mark.parametrize("seed", range(5))
def test_one_lumpy_blob_not_split(seed):
    m = lumpy_blob(seed)
    assert label_clouds(m, split="none")[1] == 1
    assert label_clouds(m, split="watershed")[1] == 1


def test_ellipse_and_wide_overlap_not_split():
    e = ((XX - 64) / 40.0) ** 2 + ((YY - 64) / 15.0) ** 2 <= 1
    assert label_clouds(e, split="watershed")[1] == 1
    # two discs overlapping so much that no neck is left: one cloud for the labelling
    assert label_clouds(disc(50, 64, 20) | disc(72, 64, 20), split="watershed")[1] == 1


def test_separate_regions_untouched_and_small_parts_merged_back():
    m = disc(30, 30, 12) | disc(95, 95, 15)
    a, na = label_clouds(m, split="none")
    b, nb = label_clouds(m, split="watershed")
    assert na == nb == 2 and np.array_equal(a, b)
    # a small knob on a disc is below min_pixels: not a cloud of its own
    knob = disc(60, 64, 20) | disc(83, 64, 3)
    assert label_clouds(knob, min_pixels=40, split="watershed")[1] == 1


def test_split_regions_single_region_and_bad_split_name():
    parts, m = split_regions(disc(64, 64, 10))
    assert m == 1 and parts.max() == 1
    with pytest.raises(InputError, match="split"):
        label_clouds(disc(64, 64, 10), split="magic")
    with pytest.raises(NoDetectionError, match="images\\[0\\]"):
        label_clouds_or_raise(np.zeros((32, 32), bool), 20, "images[0]", split="watershed")


def test_locate_clouds_split_option_on_two_plates_joined_by_a_neck():
    """Two flat plates at 1500 m touching along a 50 m strip: one region, two clouds with the split."""
    import geometry_skysim as sky
    from allsky_core.geometry import locate_clouds

    site = (53.33, -9.90, 20.0)
    cam = sky.camera("equidistant", 256)
    plates = [([500, -300, 1480], [1100, 300, 1481]), ([1100, 250, 1480], [1700, 850, 1481])]
    img = sky.render_boxes(cam, [0, 0, 0], plates, ss=2)
    whole = locate_clouds(img, cam, 1500.0, site, centroid="footprint", split="none")
    parts = locate_clouds(img, cam, 1500.0, site, centroid="footprint", split="watershed")
    assert len(whole) == 1 and len(parts) == 2
    truth = [np.array([800.0, 0.0]), np.array([1400.0, 550.0])]
    for t in truth:
        err = min(np.linalg.norm(L.centroid_enu_m[:2] - t) for L in parts)
        assert err < 0.03 * np.linalg.norm(t)
    # the merged record sits between the two plates and is about twice as wide
    assert whole[0].width_feret_m > 1.5 * max(L.width_feret_m for L in parts)
    with pytest.raises(InputError, match="split"):
        locate_clouds(img, cam, 1500.0, site, split="magic")


def test_cloud_top_component_follows_the_split():
    from allsky_core.geometry.cloudtop import _component_at

    m = disc(45, 64, 20) | disc(80, 64, 18)
    whole = _component_at(m, (64, 80))
    part = _component_at(m, (64, 80), "watershed")
    assert np.array_equal(whole, m)
    assert part[64, 80] and not part[64, 45] and part.sum() < 0.6 * m.sum()
    lone = disc(64, 64, 20)
    assert np.array_equal(_component_at(lone, (64, 64), "watershed"), lone)
    with pytest.raises(InputError, match="split: expected one of"):
        _component_at(m, (64, 80), "kmeans")


def test_neck_distance_exact_and_repeatable():
    # The watershed breaks ties on these distances, so they must be exact and the same on every
    # call (OpenCV's float32 precise transform was neither: 1 ulp apart in 1 call in 200 on a
    # region of the real pair, which moved the cut and the clouds' locations from run to run).
    from allsky_core.geometry._common import distance_to_clear

    m = (disc(45, 64, 20) | disc(80, 64, 18) | lumpy_blob(3))[20:110, 15:110]
    d = distance_to_clear(m)
    clear = np.argwhere(np.pad(~m, 1))  # outside the region, and the frame around the array
    inside = np.argwhere(m)
    sq = ((inside[:, None, :] + 1 - clear[None, :, :]) ** 2).sum(axis=2).min(axis=1)
    exact = np.zeros(m.shape)
    exact[m] = np.sqrt(sq.astype(float))
    assert np.array_equal(d, exact)
    assert all(np.array_equal(distance_to_clear(m), d) for _ in range(50))
    first = label_clouds(m, split="watershed")
    from allsky_core.geometry import _common

    for _ in range(20):
        _common._LABELS.clear()
        _common._CLEAN_CACHE.clear()
        lab, n = label_clouds(m, split="watershed")
        assert n == first[1] and np.array_equal(lab, first[0])
