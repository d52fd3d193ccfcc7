"""A station's heading from its partner's view on a fresh render (Mitsuba).

The ``test_pair`` scene (three surface cumulus, stations 500 m apart) at 192 px, 16 spp, sensor
noise on, station B mounted turned by 2.5 deg. B starts from the compass's 0 deg; A's camera is
the truth's. ``bench/bench_partner_heading.py`` measures the same over 160 renders.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.slow

TURN_DEG = 2.5


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    import copy

    from synth.render import render_scene
    from synth.scene import load_scene, read_scene_dict

    d, _ = read_scene_dict("test_pair")
    d = copy.deepcopy(d)
    d["render"]["spp"] = 16
    for i, st in enumerate(d["stations"]):
        st["camera"]["size"] = 192
        st["sensor"] = {"noise": True, "noise_seed": 21 + i}
    d["stations"][1]["camera"]["heading_deg"] = TURN_DEG
    out = tmp_path_factory.mktemp("partner") / "pair"
    render_scene(load_scene(d), out, progress=False)
    return out


def _station(rd, name):
    from allsky_core import Camera
    from allsky_core.io import read_image

    obs = json.loads((rd / name / "observation.json").read_text())
    tr = json.loads((rd / name / "truth" / "truth.json").read_text())
    return obs, Camera.from_dict(tr["camera"]), read_image(rd / name / obs["frames"][0]["image"])


def test_rendered_heading_from_partner(pair):
    from allsky_core.calibration.relative import _turned_camera, heading_from_partner

    oa, cam_a, img_a = _station(pair, "A")
    ob, cam_b, img_b = _station(pair, "B")
    assert cam_b.mount.heading_deg == pytest.approx(TURN_DEG)
    start = _turned_camera(cam_b, -TURN_DEG)  # the compass reading of a north-up mount
    assert start.mount.heading_deg == pytest.approx(0.0, abs=1e-9)
    r = heading_from_partner(img_b, start, img_a, cam_a, ob["position"], oa["position"],
                             segmentation="clear_sky_fit", utc=oa["frames"][0]["utc"], partner_name="A")
    err = r.heading_deg - TURN_DEG
    # measured: -0.46 deg (about half a pixel here), sigma 0.53 deg, 91 inliers on 2 clouds whose
    # own turns differ by 1.1 deg (-0.83, +0.32); the Birge-scaled sigma covers it. At 256 px the
    # same scene reads -0.20 deg, sigma 0.40.
    assert abs(err) < 0.6
    assert abs(err) < 1.96 * r.sigma_deg
    assert r.sigma_deg > 0.3  # two clouds that disagree: the sigma says so
    assert r.diagnostics["n_inliers"] >= 50
    assert len(r.diagnostics["per_cloud_turn_deg"]) >= 2
    np.testing.assert_allclose(r.calibration.lens.f_px, cam_b.lens.f_px)
