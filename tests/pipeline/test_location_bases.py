"""Which per-cloud base a located cloud stands on when several lie on one region of the mask."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from allsky_core.camera import Camera, Mount
from allsky_core.lens import Lens
from allsky_core.pipeline.location import _match_own_bases


def _ctx(mask, cam, ref_alt):
    return SimpleNamespace(cloud_masks={("A", 0): mask}, calibrations={"A": cam},
                           positions_enu_m={"A": np.zeros(3)},
                           obs=SimpleNamespace(reference=SimpleNamespace(altitude_m=ref_alt)))


def test_several_bases_on_one_region_the_smallest_relative_sigma():
    """Two bases measured on one merged region: 220 m +- 150 m and 1000 m +- 200 m above a station
    20 m up. The absolute sigma favours the low one only because a sigma grows with the height;
    relative to their heights (0.75 and 0.21) the high one is the better measured."""
    size = 64
    cam = Camera(Lens.from_fov("equisolid", 180.0, size / 2 - 1, size, size), Mount())
    mask = np.zeros((size, size), bool)
    mask[20:44, 16:48] = True  # one region, near the zenith
    ref_alt = 20.0
    per_cloud = {
        "A:1": {"station": "A+B", "cloud": "A:1", "pixel": [20.0, 30.0], "estimate": ref_alt + 220.0, "sigma": 150.0},
        "A:2": {"station": "A+B", "cloud": "A:2", "pixel": [40.0, 34.0], "estimate": ref_alt + 1000.0, "sigma": 200.0},
    }
    locs = [SimpleNamespace(cloud="A:7", pixel=(24.0, 26.0)), SimpleNamespace(cloud="A:8", pixel=(44.0, 40.0))]
    own, region = _match_own_bases(_ctx(mask, cam, ref_alt), SimpleNamespace(name="A"), locs, per_cloud)
    assert set(own) == {"A:7", "A:8"}
    assert all(r["cloud"] == "A:2" for r in own.values())
    # and every base on the region is named, for the integrity stage's association check
    assert region == {k: [[ref_alt + 220.0, 150.0], [ref_alt + 1000.0, 200.0]] for k in ("A:7", "A:8")}


def test_bases_on_separate_regions_stay_their_own():
    size = 64
    cam = Camera(Lens.from_fov("equisolid", 180.0, size / 2 - 1, size, size), Mount())
    mask = np.zeros((size, size), bool)
    mask[20:30, 16:28] = True
    mask[36:46, 36:48] = True
    per_cloud = {
        "A:1": {"station": "A+B", "cloud": "A:1", "pixel": [20.0, 24.0], "estimate": 240.0, "sigma": 150.0},
        "A:2": {"station": "A+B", "cloud": "A:2", "pixel": [42.0, 40.0], "estimate": 1020.0, "sigma": 200.0},
    }
    locs = [SimpleNamespace(cloud="A:7", pixel=(22.0, 25.0)), SimpleNamespace(cloud="A:8", pixel=(40.0, 41.0))]
    own, region = _match_own_bases(_ctx(mask, cam, 20.0), SimpleNamespace(name="A"), locs, per_cloud)
    assert own["A:7"]["cloud"] == "A:1" and own["A:8"]["cloud"] == "A:2"
    assert region == {}
