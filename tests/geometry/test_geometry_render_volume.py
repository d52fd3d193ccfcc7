"""Cloud bases on fresh noisy volume-cloud renders of the generator's default cumulus (Mitsuba).

The issue's set-up: volume clouds with bulk optics (``bench_geometry``'s ``volume_bulk``: the figures
below were measured on them), each of the four fisheye projections, 500 m baseline, bases 500-3000 m
(``bench/bench_geometry.py``'s benchmark and validation clouds, three each), 256 px, 16 spp, sensor noise on, the true cameras, the harness's ``clear_sky_fit`` segmentation, the
generator's default lower edge (``synth.clouds.DEFAULT_BASE_ROUNDING``). The two-camera cloud base
must be within 2 % (median relative error of the height above the station), the one-camera base
within 5 %. At 192 px the same clouds read 2.4 % (plane sweep) and 2.3 % (sparse stereo): the
goal needs 256 px. On the undercut edge (``base_rounding = 1``) no outline method reaches it
(``bench/bench_base_shape.py``).
"""

from __future__ import annotations

import pathlib
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

pytestmark = pytest.mark.slow

PROJECTIONS = ("equidistant", "equisolid", "orthographic", "stereographic")


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    import bench_geometry as bg

    from synth.render import render_scene
    from synth.scene import load_scene

    out = []
    for name, clouds in (("bench", None), ("validation", bg.CLOUDS_VALIDATION)):
        for proj in PROJECTIONS:
            rd = tmp_path_factory.mktemp(f"vol_{name}_{proj}") / "scene"
            render_scene(load_scene(bg.scene_dict(proj, "volume_bulk", 256, 16, True, clouds)), rd, progress=False)
            out.append(rd)
    return out


def test_cloud_bases_on_the_default_cumulus(scenes):
    from test_geometry_render import _base_errors, _load

    from allsky_core.geometry import cloud_base_one_camera, cloud_base_plane_sweep, cloud_base_stereo_sparse

    sweep, sparse, one = [], [], []
    for rd in scenes:
        oa, _, ca, ia, _ = _load(rd, "A")
        ob, _, cb, ib, _ = _load(rd, "B")
        ia1 = _load(rd, "A", 1)[3]
        utc, pa, pb = oa["frames"][0]["utc"], oa["position"], ob["position"]
        kw = {"utc": utc, "segmentation": "clear_sky_fit"}
        sweep += _base_errors(rd, cloud_base_plane_sweep([ia, ib], [ca, cb], [pa, pb], **kw))
        sparse += _base_errors(rd, cloud_base_stereo_sparse(ia, ib, ca, cb, pa, pb, **kw))
        w = oa["wind"]
        one += _base_errors(rd, cloud_base_one_camera(ia, ia1, ca, 60.0, w["speed_mps"], w["direction_deg"],
                                                      station_altitude_m=pa["altitude_m"], position=pa, **kw))
    sweep, sparse, one = (np.abs(np.asarray(e)) for e in (sweep, sparse, one))
    # measured: plane sweep 1.75 % (24 clouds, largest 10 %), sparse stereo 2.05 % (22, 6.2 %),
    # one camera 1.7 % (24, 20 %: the validation set's 500 m cloud reads low through every lens)
    assert sweep.size == 24 and sparse.size >= 20 and one.size >= 22
    assert np.median(sweep) <= 0.02  # the goal
    assert np.median(sparse) < 0.03
    assert np.median(one) <= 0.05  # the goal
    assert np.mean(sweep < 0.05) >= 0.8
