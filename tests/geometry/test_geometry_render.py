"""Geometry estimators on fresh small renders (Mitsuba): isolated cumulus, 500 m baseline.

Two scenes of ``bench/bench_geometry.py`` (its benchmark clouds and its
validation clouds: bases 500, 1500 and 3000 m), equidistant lens, 192 px,
16 spp, sensor noise on, surface clouds (the fastest to render), with the
undercut lower edge (``base_rounding = 1``) the bands were measured on: they
guard the estimators against change on fixed clouds, not the generator's
default shape (0.5, whose figures ``bench/bench_geometry.py`` gives). The bands
are the measured figures at this size with a margin; at 256 px the benchmark
gives smaller errors (see the bench). Each estimate is matched to its true
cloud through ``truth/frame_000.npz:cloud_id`` at its representative pixel;
the estimators never read the truth.
"""

from __future__ import annotations

import json
import pathlib
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))

pytestmark = pytest.mark.slow

SIZE = 192

#: Lower-edge rounding of the test clouds (see the module notes) [-].
BASE_ROUNDING = 1.0


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    import bench_geometry as bg

    from synth.render import render_scene
    from synth.scene import load_scene

    out = []
    for name, clouds in (("bench", None), ("validation", bg.CLOUDS_VALIDATION)):
        rd = tmp_path_factory.mktemp(f"geo_{name}") / "scene"
        render_scene(load_scene(bg.scene_dict("equidistant", "surface", SIZE, 16, True, clouds,
                                              base_rounding=BASE_ROUNDING)), rd, progress=False)
        out.append(rd)
    return out


def _load(rd, st, frame=0):
    from allsky_core import Camera
    from allsky_core.io import read_image

    obs = json.loads((rd / st / "observation.json").read_text())
    tr = json.loads((rd / st / "truth" / "truth.json").read_text())
    img = read_image(rd / st / obs["frames"][frame]["image"])
    npz = np.load(rd / st / "truth" / f"frame_{frame:03d}.npz")
    return obs, tr, Camera.from_dict(tr["camera"]), img, npz


def _truth(npz, tr, pixel):
    k = int(npz["cloud_id"][int(round(pixel[1])), int(round(pixel[0]))])
    return next((c for c in tr["frames"][0]["clouds"] if c["id"] == k), None)


def _base_errors(rd, result):
    _, tr, _, _, npz = _load(rd, "A")
    out = []
    for c in result.clouds:
        t = _truth(npz, tr, c.pixel)
        if t is not None:
            out.append((c.altitude_m - t["base_altitude_m"]) / t["base_altitude_m"])
    return out


def test_two_camera_base_far_outline(scenes):
    from allsky_core.geometry import cloud_base_plane_sweep

    edge, zncc = [], []
    for rd in scenes:
        oa, _, ca, ia, _ = _load(rd, "A")
        ob, _, cb, ib, _ = _load(rd, "B")
        args = ([ia, ib], [ca, cb], [oa["position"], ob["position"]])
        utc = oa["frames"][0]["utc"]
        edge += _base_errors(rd, cloud_base_plane_sweep(*args, utc=utc))
        zncc += _base_errors(rd, cloud_base_plane_sweep(*args, utc=utc, target="base"))
    edge, zncc = np.abs(edge), np.abs(zncc)
    assert edge.size >= 5
    # measured: median 2.3 %, worst 3.4 % with grey-level outlines (binary outlines and quantile 0.25:
    # 2.6 %, worst 6.4 %; 256 px bench: 1.7 %); the ZNCC sweep (target="base"): 50 % here
    assert np.median(edge) < 0.035
    assert np.max(edge) < 0.06
    assert np.median(zncc) > 2 * np.median(edge)


def test_one_camera_base_far_outline(scenes):
    from allsky_core.geometry import cloud_base_one_camera

    errs = []
    for rd in scenes:
        oa, _, ca, ia, _ = _load(rd, "A")
        ia1 = _load(rd, "A", 1)[3]
        w = oa["wind"]
        r = cloud_base_one_camera(ia, ia1, ca, 60.0, w["speed_mps"], w["direction_deg"],
                                  station_altitude_m=oa["position"]["altitude_m"], utc=oa["frames"][0]["utc"],
                                  position=oa["position"])
        assert r.diagnostics["approach"] == "edge"
        errs += _base_errors(rd, r)
    errs = np.abs(errs)
    assert errs.size >= 5
    # measured: median 1.6 %, worst 5.1 % (the goal: 5 %)
    assert np.median(errs) < 0.04
    assert np.max(errs) < 0.10


def test_position_far_edge_beats_footprint(scenes):
    from allsky_core.geometry import cloud_base_plane_sweep, locate_clouds

    far, foot, outline, covered, width_covered = [], [], [], [], []
    for rd in scenes:
        oa, ta, ca, ia, npz = _load(rd, "A")
        ob, _, cb, ib, _ = _load(rd, "B")
        utc = oa["frames"][0]["utc"]
        sw = cloud_base_plane_sweep([ia, ib], [ca, cb], [oa["position"], ob["position"]], utc=utc)
        alts = {c.cloud: c.altitude_m for c in sw.clouds}
        alts["scene"] = sw.altitude_m
        outl = {c.cloud: c.diagnostics["median_altitude_m"] for c in sw.clouds}
        for cb_ in sw.clouds:  # each cloud on its own base, with that base's sigma
            for L in locate_clouds(ia, ca, {cb_.cloud: cb_.altitude_m}, oa["position"], utc=utc,
                                   outline_altitude_m=outl, cloud_base_sigma_m=cb_.sigma_m):
                t = _truth(npz, ta, L.pixel) if L.cloud == cb_.cloud else None
                if t is None:
                    continue
                c = np.array(t["centroid_enu_m"][:2]) - np.array(ta["position_enu_m"][:2])
                outline.append(np.linalg.norm(L.centroid_enu_m[:2] - c) / np.linalg.norm(c))
                rec = {(r["method"], r["quantity"]): r for r in L.records("A")}
                for q, truth in (("cloud_distance_m", np.linalg.norm(c)), ("cloud_east_m", c[0]), ("cloud_north_m", c[1])):
                    r = rec[("georef_centroid", q)]
                    covered.append(abs(r["estimate"] - truth) <= 1.96 * r["sigma"])
                w = rec[("eq24_cross_track", "cloud_width_m")]
                width_covered.append(abs(w["estimate"] - t["width_m"]) <= 1.96 * w["sigma"])
        for mode, acc in (("far_edge", far), ("footprint", foot)):
            for L in locate_clouds(ia, ca, alts, oa["position"], utc=utc, centroid=mode):
                t = _truth(npz, ta, L.pixel)
                if t is None:
                    continue
                c = np.array(t["centroid_enu_m"][:2]) - np.array(ta["position_enu_m"][:2])
                acc.append(np.linalg.norm(L.centroid_enu_m[:2] - c) / np.linalg.norm(c))
    assert len(far) >= 5
    # measured against the plan-view centroid (the scorer's truth): far edge median 3.2 % (worst 5.0 %), on
    # the far outline's plane 1.6 % (worst 13.8 %), footprint 8.5 % (against the middle of the extent, before:
    # 2.8, 2.4 and 9.6 %); one camera does not meet the 2 % goal on the far edge
    assert np.median(far) < 0.04
    assert np.median(outline) < 0.04
    assert np.median(far) < 0.7 * np.median(foot)
    # 95 % intervals with the shape term (the base sigma alone covered 73 % on the 256 px bench): measured 18 of 18
    # position intervals (distance, east, north of 6 clouds; 16 of 18 against the middle of the extent) and 6 of 6 widths
    assert len(covered) >= 15 and np.mean(covered) >= 0.8
    assert np.mean(width_covered) >= 0.8
