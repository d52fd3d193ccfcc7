"""The keypoint relative heading on a fresh render (Mitsuba): a textured cumulus field over two
stations 101 m apart north-south (the WAHRSIS baseline), 192 px, 8 spp, sensor noise on, B mounted
at 20 deg and started 3 deg off. ``bench/bench_partner_heading.py --field`` measures the same over
30 renders at 256 px.
"""

from __future__ import annotations

import copy
import json

import pytest

pytestmark = pytest.mark.slow

HEADING_B = 20.0


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    from synth.render import render_scene
    from synth.scene import load_scene, read_scene_dict

    d, _ = read_scene_dict("test_pair")
    d = copy.deepcopy(d)
    d["render"].update({"spp": 8, "cloud_texture": 0.3})
    d["clouds"] = [{"type": "field", "cloud_fraction": 0.35, "base_altitude_m": [700.0, 2000.0],
                    "thickness_m": [400.0, 1400.0], "width_m": [300.0, 1500.0], "extent_m": 6000.0,
                    "centre_enu_m": [0.0, 50.0], "seed": 7}]
    a = d["stations"][0]["enu_m"]
    d["stations"][1]["enu_m"] = [a[0] - 2.3, a[1] + 101.4, a[2]]
    for i, st in enumerate(d["stations"]):
        st["camera"].update({"size": 192, "projection": "equisolid", "fov_deg": 190.0})
        st["sensor"] = {"noise": True, "noise_seed": 31 + i}
    d["stations"][1]["camera"]["heading_deg"] = HEADING_B
    out = tmp_path_factory.mktemp("keypoints") / "pair"
    render_scene(load_scene(d), out, progress=False)
    return out


def _station(rd, name):
    from allsky_core import Camera
    from allsky_core.io import read_image

    obs = json.loads((rd / name / "observation.json").read_text())
    tr = json.loads((rd / name / "truth" / "truth.json").read_text())
    return obs, Camera.from_dict(tr["camera"]), read_image(rd / name / obs["frames"][0]["image"])


def test_rendered_relative_heading_from_keypoints(pair):
    from allsky_core.calibration.relative import _turned_camera
    from allsky_core.calibration.relative_keypoints import heading_from_keypoints

    oa, cam_a, img_a = _station(pair, "A")
    ob, cam_b, img_b = _station(pair, "B")
    assert cam_b.mount.heading_deg == pytest.approx(HEADING_B)
    r = heading_from_keypoints(img_b, _turned_camera(cam_b, -3.0), img_a, cam_a, ob["position"], oa["position"],
                               segmentation="clear_sky_fit", utc=oa["frames"][0]["utc"], partner_name="A")
    err = (r.heading_deg - HEADING_B + 180.0) % 360.0 - 180.0
    # tolerances set before the run: a third of a pixel (a pixel spans about 1 deg here), 3 sigma
    assert abs(err) < 0.3, r.diagnostics
    assert abs(err) < 3.0 * r.sigma_turn_deg
    assert r.diagnostics["n_blocks"] >= 3
