"""End-to-end renders at tiny sizes: files, truth against the image, sun position, atomicity."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage

from allsky_core.io import read_exr, read_image, read_json
from synth.render import render_scene
from synth.scene import load_scene, read_scene_dict

SIZE = 96


def pair_dict(**render):
    d, _ = read_scene_dict("test_pair")
    d = copy.deepcopy(d)
    d["render"].update(render)
    return d


@pytest.fixture(scope="module")
def pair_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("r") / "test_pair"
    return render_scene("test_pair", out, size=SIZE, progress=False)


def test_directory_layout(pair_dir):
    assert (pair_dir / "scene.toml").exists()
    load_scene(pair_dir / "scene.toml")  # the resolved scene is itself a valid scene
    for st in ("A", "B"):
        for f in ("observation.json", "frame_000.png", "frame_000.exr", "truth/truth.json", "truth/frame_000.npz"):
            assert (pair_dir / st / f).exists(), f
        img = read_image(pair_dir / st / "frame_000.png")
        assert img.shape == (SIZE, SIZE, 3) and img.dtype == np.uint8
        t = np.load(pair_dir / st / "truth" / "frame_000.npz")
        assert t["cloud_id"].dtype == np.int16 and t["cloud_id"].shape == (SIZE, SIZE)
        assert t["position_enu_m"].dtype == np.float32 and t["position_enu_m"].shape == (SIZE, SIZE, 3)
        assert t["altitude_m"].shape == (SIZE, SIZE)
        cid = t["cloud_id"]
        assert set(np.unique(cid)) >= {-2, -1, 0, 1}
        # Sky has no position; cloud hits lie between the base and top of their cloud.
        assert np.all(np.isnan(t["altitude_m"][cid == 0]))
        truth = read_json(pair_dir / st / "truth" / "truth.json")
        for c in truth["frames"][0]["clouds"]:
            alt = t["altitude_m"][cid == c["id"]]
            if alt.size:
                assert alt.min() >= c["base_altitude_m"] - 0.5 and alt.max() <= c["top_altitude_m"] + 0.5
        gz = t["altitude_m"][cid == -1]
        assert np.allclose(gz, 20.0, atol=0.01)  # ground at the site altitude


def test_observation_holds_no_truth(pair_dir):
    obs = json.loads((pair_dir / "A" / "observation.json").read_text())
    assert set(obs) == {"format", "scene", "station", "position", "lens", "wind", "frames", "mount"}
    assert obs["format"] == "allsky-observation/1"
    assert set(obs["lens"]) == {"projection", "fov_deg", "width", "height"}
    assert set(obs["position"]) == {"latitude_deg", "longitude_deg", "altitude_m"}
    assert set(obs["frames"][0]) == {"utc", "image", "radiance"}
    # The mount is the field team's nominal one (the scene's nominal_mount: north-up +- 1 deg,
    # level +- 1 deg by default), never the true camera's.
    assert obs["mount"] == {"heading_deg": 0.0, "heading_sigma_deg": 1.0, "tilt_deg": 0.0,
                            "tilt_azimuth_deg": 0.0, "tilt_sigma_deg": 1.0}
    obs = {k: v for k, v in obs.items() if k != "mount"}
    text = json.dumps(obs)
    for word in ("f_px", "cx", "heading", "tilt", "cloud", "sun", "truth", "base_altitude"):
        assert word not in text
    assert obs["position"]["altitude_m"] == pytest.approx(22.0, abs=1e-6)
    assert obs["wind"] == {"speed_mps": 8.0, "direction_deg": 250.0}


def test_truth_record(pair_dir):
    t = read_json(pair_dir / "B" / "truth" / "truth.json")
    assert t["format"] == "allsky-truth/1"
    assert t["position_enu_m"] == [500.0, 0.0, 2.0]
    f = t["frames"][0]
    cf = f["cloud_fraction"]
    assert cf["zenith_mask_deg"] == 70.0
    for k in ("pixel_count", "area", "solid_angle"):
        assert 0.0 < cf[k] < 1.0
    cid = np.load(pair_dir / "B" / "truth" / "frame_000.npz")["cloud_id"]
    assert sum(c["visible_pixels"] for c in f["clouds"]) == np.count_nonzero(cid > 0)
    assert [c["id"] for c in f["clouds"]] == [1, 2, 3]
    assert f["clouds"][0]["centre_enu_m"] == [250.0, 300.0, 1180.0]
    for c in f["clouds"]:  # the plan-view centroid lies inside the cloud's extent, at its base
        assert abs(c["centroid_enu_m"][0] - c["centre_enu_m"][0]) < c["width_m"] / 4
        assert abs(c["centroid_enu_m"][1] - c["centre_enu_m"][1]) < c["width_m"] / 4
        assert c["centroid_enu_m"][2] == c["centre_enu_m"][2]
        assert -90.0 < c["centroid_latitude_deg"] < 90.0 and -180.0 < c["centroid_longitude_deg"] < 180.0


@pytest.mark.parametrize("representation, min_agree", [("surface", 0.99), ("volume", 0.98)])
def test_truth_mask_matches_rendered_clouds(tmp_path, representation, min_agree):
    """Cloud pixels found by differencing a cloudy and a clear render agree with truth cloud_id.

    Volume clouds have soft sides (the density ramps up inside the mesh), so a
    few thin edge pixels barely change the radiance: the bound is lower.
    """
    d = pair_dict(spp=8, representation=representation, max_depth=16)
    for st in d["stations"]:
        st["sensor"]["noise"] = False
    clear = copy.deepcopy(d)
    clear["clouds"] = []
    a = render_scene(d, tmp_path / "cloudy", size=SIZE, stations=["A"], progress=False)
    b = render_scene(clear, tmp_path / "clear", size=SIZE, stations=["A"], progress=False)
    la = read_exr(a / "A" / "frame_000.exr").mean(-1)
    lb = read_exr(b / "A" / "frame_000.exr").mean(-1)
    cid = np.load(a / "A" / "truth" / "frame_000.npz")["cloud_id"]
    look = (cid >= 0)  # sky or cloud (the ground changes with cloud shadows)
    seen = np.abs(la - lb) > 0.05 * lb
    truth = cid > 0
    edge = ndimage.binary_dilation(truth, iterations=1) & ~ndimage.binary_erosion(truth, iterations=1)
    m = look & ~edge
    agree = np.mean(seen[m] == truth[m])
    assert truth[m].sum() > 100
    assert agree >= min_agree, agree


def _sun_scene(zen, az, heading=0.0, tilt=0.0, tilt_az=0.0, size=128):
    d = pair_dict(spp=32)
    d["clouds"] = []
    # A sun disc of 2.5 deg covers a few pixels, so its centroid is well defined at 128 px.
    d["sky"]["sun_aperture_deg"] = 2.5
    d["time"] = {"utc": "2026-06-21T11:00:00Z", "sun": {"zenith_deg": zen, "azimuth_deg": az}}
    d["stations"] = [d["stations"][0]]
    d["stations"][0]["camera"].update(size=size, heading_deg=heading, tilt_deg=tilt, tilt_azimuth_deg=tilt_az)
    return d


def _brightest_blob(radiance):
    lum = radiance.mean(-1)
    thr = lum.max() * 0.2
    lab, n = ndimage.label(lum > thr)
    k = lab[np.unravel_index(np.argmax(lum), lum.shape)]
    v, u = np.nonzero(lab == k)
    w = lum[v, u]
    return np.array([np.sum(u * w) / w.sum(), np.sum(v * w) / w.sum()])


@pytest.mark.parametrize(
    "zen, az, heading, tilt, tilt_az",
    [(40.0, 120.0, 0.0, 0.0, 0.0), (65.0, 250.0, 30.0, 0.0, 0.0), (20.0, 10.0, -50.0, 8.0, 90.0)],
)
def test_sun_lands_at_predicted_pixel(tmp_path, zen, az, heading, tilt, tilt_az):
    out = render_scene(_sun_scene(zen, az, heading, tilt, tilt_az), tmp_path / "s", progress=False)
    rad = read_exr(out / "A" / "frame_000.exr")
    pred = read_json(out / "A" / "truth" / "truth.json")["frames"][0]["sun"]["pixel"]
    blob = _brightest_blob(rad)
    assert np.hypot(*(blob - pred)) < 0.75, (blob, pred)


def test_sun_in_the_east_is_left_of_centre(tmp_path):
    """Independent of Camera: heading 0 puts north up and east left (docs/conventions.md)."""
    out = render_scene(_sun_scene(45.0, 90.0), tmp_path / "s", progress=False)
    u, v = _brightest_blob(read_exr(out / "A" / "frame_000.exr"))
    c = (128 - 1) / 2
    f = 64 / math.radians(95.0)  # equidistant, 190 deg filling the 128 px circle
    assert u == pytest.approx(c - f * math.radians(45.0), abs=0.75)
    assert v == pytest.approx(c, abs=0.75)


def test_sequence_clouds_move_with_the_wind(tmp_path):
    d = pair_dict(spp=2)
    d["time"] = {"times": ["2026-06-21T11:00:00Z", "2026-06-21T11:01:00Z"]}
    d["wind"] = {"speed_mps": 10.0, "direction_deg": 270.0}  # from the west: clouds go east
    d["clouds"] = d["clouds"][:1]
    out = render_scene(d, tmp_path / "seq", size=64, stations=["A"], progress=False)
    t = read_json(out / "A" / "truth" / "truth.json")
    assert len(t["frames"]) == 2
    assert t["frames"][0]["clouds"][0]["displacement_m"] == [0.0, 0.0, 0.0]
    assert t["frames"][1]["clouds"][0]["displacement_m"] == pytest.approx([600.0, 0.0, 0.0], abs=1e-6)
    assert t["frames"][1]["clouds"][0]["centre_enu_m"][0] == pytest.approx(850.0)
    c0, c1 = (t["frames"][k]["clouds"][0]["centroid_enu_m"] for k in (0, 1))
    assert np.subtract(c1, c0) == pytest.approx([600.0, 0.0, 0.0], abs=1e-6)
    obs = read_json(out / "A" / "observation.json")
    assert [f["image"] for f in obs["frames"]] == ["frame_000.png", "frame_001.png"]
    c0 = ndimage.center_of_mass(np.load(out / "A" / "truth" / "frame_000.npz")["cloud_id"] == 1)
    c1 = ndimage.center_of_mass(np.load(out / "A" / "truth" / "frame_001.npz")["cloud_id"] == 1)
    assert c1[1] < c0[1] - 3  # moved east = left in the image


def test_same_seed_bit_identical(tmp_path):
    d = pair_dict(spp=3)
    for st in d["stations"]:
        st["sensor"]["noise"] = True
    a = render_scene(d, tmp_path / "a", size=48, progress=False)
    b = render_scene(d, tmp_path / "b", size=48, progress=False)
    c = render_scene(d, tmp_path / "c", size=48, seed=99, progress=False)
    for st in ("A", "B"):
        assert (a / st / "frame_000.png").read_bytes() == (b / st / "frame_000.png").read_bytes()
        assert (a / st / "truth" / "frame_000.npz").read_bytes() == (b / st / "truth" / "frame_000.npz").read_bytes()
    assert (a / "A" / "frame_000.png").read_bytes() != (c / "A" / "frame_000.png").read_bytes()


def test_failing_render_leaves_nothing(tmp_path, monkeypatch):
    import synth.render as r

    calls = {"n": 0}
    real = r.cast_truth

    def failing(*args, **kw):
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("disk on fire")
        return real(*args, **kw)

    monkeypatch.setattr(r, "cast_truth", failing)
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="disk on fire"):
        render_scene("test_pair", out, size=32, progress=False)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # no temporary sibling left either
    # An existing render directory survives a failed re-render untouched.
    out.mkdir()
    (out / "keep.txt").write_text("old")
    from allsky_core.io import write_output_marker

    write_output_marker(out, "render")  # a previous render, which a new render may replace
    calls["n"] = 0
    with pytest.raises(RuntimeError):
        render_scene("test_pair", out, size=32, progress=False)
    assert (out / "keep.txt").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_calibration_grid_markers(tmp_path):
    out = render_scene("calib_grid", tmp_path / "g", size=192, progress=False)
    t = read_json(out / "A" / "truth" / "truth.json")
    markers = t["frames"][0]["markers"]
    assert len(markers) == 31 * 31
    mid = markers[(31 * 31) // 2]
    # drawn (and listed) 1 mm below the plate at 0.30 m above the camera at 1.0 m
    assert mid["position_enu_m"] == pytest.approx([0.0, 0.0, 1.299])
    spacing = np.diff([m["position_enu_m"][0] for m in markers[:31]])
    assert spacing == pytest.approx(np.full(30, 0.04))
    rad = read_exr(out / "A" / "frame_000.exr").mean(-1)
    # Every marker within 45 deg of the zenith shows as a bright spot centred on its true pixel.
    cam = t["camera"]["lens"]
    errs, radial = [], []
    for m in markers:
        if m["zenith_deg"] > 45.0:
            continue
        u, v = m["pixel"]
        u0, v0 = int(round(u)), int(round(v))
        win = rad[v0 - 2 : v0 + 3, u0 - 2 : u0 + 3]
        vv, uu = np.mgrid[v0 - 2 : v0 + 3, u0 - 2 : u0 + 3]
        w = np.where(win > 0.5 * win.max(), win, 0.0)
        du, dv = (uu * w).sum() / w.sum() - u, (vv * w).sum() / w.sum() - v
        errs.append(np.hypot(du, dv))
        r = np.array([u - cam["cx"], v - cam["cy"]])
        if np.hypot(*r) > 5.0:
            radial.append((du * r[0] + dv * r[1]) / np.hypot(*r))
    assert len(errs) > 100
    # Measured at 192 px: median 0.12 px, max 0.46 px (the 5x5 half-maximum centroid of a disk about
    # a pixel across); truth 1 mm above the drawn disks gave a median radial bias of +0.084 px here
    # (0.2 px at 512 px). The radial bound is three standard errors of the median (~0.01 px).
    assert np.median(errs) < 0.2 and np.max(errs) < 0.6
    assert abs(np.median(radial)) < 0.03


def test_markers_at_free_enu_points(tmp_path):
    # Markers anywhere in ENU (here at the horizon and overhead), each turned to face the station.
    pts = [[3.0, 0.0, 1.0], [0.0, -3.0, 1.5], [-2.0, 2.0, 3.0], [0.5, 0.5, 4.0]]
    scene = load_scene("calib_grid", size=96, spp=16)
    d = scene.model_dump(mode="json")
    d["calibration_grid"] = {"station": "A", "points_enu_m": pts, "marker_radius_m": 0.08, "radiance": 5.0}
    out = render_scene(d, tmp_path / "p", progress=False)
    t = read_json(out / "A" / "truth" / "truth.json")
    markers = t["frames"][0]["markers"]
    assert np.allclose([m["position_enu_m"] for m in markers], pts)
    rad = read_exr(out / "A" / "frame_000.exr").mean(-1)
    ids = np.load(out / "A" / "truth" / "frame_000.npz")["marker_id"]
    for m in markers:
        assert m["visible_pixels"] > 0
        u, v = m["pixel"]
        vv, uu = np.nonzero(ids == m["id"])
        assert math.hypot(uu.mean() - u, vv.mean() - v) < 0.5  # truth pixels sit on the drawn disk
        assert rad[int(round(v)), int(round(u))] > 1.0  # and the disk is bright there


def test_cli_exit_codes(tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "synth.cli", *args], capture_output=True, text=True)

    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[site]\nlatitude_deg = 1\nlongitude_deg = 2\nbogus = 3\n')
    r = run("render", str(bad), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "site.bogus: unknown key" in r.stderr
    r = run("render", "test_pair", "--size", "0", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "render.size" in r.stderr
    r = run("render", "test_pair", "--stations", "Z", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "no station named 'Z'" in r.stderr
    assert not (tmp_path / "o").exists()
    r = run("render", "test_pair", "--size", "32", "--spp", "1", "--stations", "A", "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "o" / "A" / "frame_000.png").exists() and not (tmp_path / "o" / "B").exists()


def test_cloud_optics_similarity_keeps_transport_coefficient():
    from synth.render import cloud_optics

    d = pair_dict()
    d["render"].update(cloud_extinction_per_m=0.04, cloud_albedo=0.99, cloud_g=0.85, similarity_g=0.5)
    st, alb, g = cloud_optics(load_scene(d))
    assert g == 0.5
    assert st * alb * (1 - g) == pytest.approx(0.04 * 0.99 * (1 - 0.85))  # sigma_s (1 - g)
    assert st * (1 - alb) == pytest.approx(0.04 * 0.01)  # absorption unchanged
    d["render"]["similarity_g"] = 0.85  # >= cloud_g: the physical phase function as it is
    s = load_scene(d)
    assert cloud_optics(s) == (0.04, 0.99, 0.85)


def test_sun_occlusion_and_below_horizon(tmp_path):
    d = _sun_scene(30.0, 180.0, size=48)
    # A cloud straight towards the sun: base 1200 m above the site, so its centre is
    # 1180 m tan(30 deg) south of station A (2 m above the site).
    h = 1200.0 - 20.0 - 2.0
    d["clouds"] = [{"type": "cumulus", "centre_enu_m": [0.0, -h * math.tan(math.radians(30.0))],
                    "base_altitude_m": 1200.0, "top_altitude_m": 1700.0, "width_m": 600.0, "seed": 1}]
    out = render_scene(d, tmp_path / "o", progress=False)
    sun = read_json(out / "A" / "truth" / "truth.json")["frames"][0]["sun"]
    assert sun["occluded_by"] == 1 and sun["pixel"] is not None
    d = _sun_scene(92.0, 180.0, size=48)  # inside the 190 deg field, but under the ground plane
    out = render_scene(d, tmp_path / "p", progress=False)
    sun = read_json(out / "A" / "truth" / "truth.json")["frames"][0]["sun"]
    assert sun["pixel"] is None and sun["occluded_by"] == -1


def test_random_field_and_non_square_camera(tmp_path):
    d = pair_dict(spp=2)
    d["clouds"] = [{"type": "field", "count": 5, "extent_m": 5000.0, "width_m": [400.0, 700.0],
                    "base_altitude_m": [1000.0, 1500.0], "thickness_m": [300.0, 600.0], "seed": 4}]
    d["stations"] = [d["stations"][0]]
    d["stations"][0]["camera"] = {"projection": "equisolid", "fov_deg": 180.0, "width": 80, "height": 60}
    out = render_scene(d, tmp_path / "f", progress=False)
    resolved = load_scene(out / "scene.toml")
    assert [c.type for c in resolved.clouds] == ["cumulus"] * 5  # the field, expanded as rendered
    t = read_json(out / "A" / "truth" / "truth.json")
    assert [c["id"] for c in t["frames"][0]["clouds"]] == [1, 2, 3, 4, 5]
    assert t["camera"]["lens"]["width"] == 80 and t["camera"]["lens"]["height"] == 60
    assert read_image(out / "A" / "frame_000.png").shape == (60, 80, 3)
    cid = np.load(out / "A" / "truth" / "frame_000.npz")["cloud_id"]
    assert cid.shape == (60, 80)
    # A 180 deg circle filling the 60 px height: the corners are outside it.
    assert cid[0, 0] == -2 and cid[30, 40] != -2


def _sun_flux(out, out_nosun):
    """(radiance with sun - without sun) x pixel solid angle, summed within 3 px of the sun [W m^-2]."""
    from synth.truth import pixel_solid_angles

    s = load_scene(out / "scene.toml")
    rad = read_exr(out / "A" / "frame_000.exr").mean(-1) - read_exr(out_nosun / "A" / "frame_000.exr").mean(-1)
    u, v = read_json(out / "A" / "truth" / "truth.json")["frames"][0]["sun"]["pixel"]
    vv, uu = np.mgrid[0 : rad.shape[0], 0 : rad.shape[1]]
    near = np.hypot(uu - u, vv - v) <= 3.0
    return float(np.sum(rad[near] * pixel_solid_angles(s.camera(s.stations[0]))[near]))


def test_sun_flux_independent_of_resolution_and_spp(tmp_path):
    """The sun's disc (about a pixel) is integrated like a sensor pixel does, even at 1-2 spp."""
    fluxes = []
    for size, spp in ((64, 2), (160, 1), (160, 8)):
        d = _sun_scene(35.0, 150.0, size=size)
        d["sky"]["sun_aperture_deg"] = 0.5358
        d["render"]["spp"] = spp
        out = render_scene(d, tmp_path / f"s{size}_{spp}", progress=False)
        d["sky"]["sun_scale"] = 0.0
        nosun = render_scene(d, tmp_path / f"n{size}_{spp}", progress=False)
        fluxes.append(_sun_flux(out, nosun))
    assert fluxes[0] > 0
    assert np.ptp(fluxes) / np.mean(fluxes) < 0.03, fluxes


def test_volume_cloud_bright_top_dark_base(tmp_path):
    """A sunlit cumulus seen from the side: its upper quarter is brighter than its base, and brighter than the sky."""
    d = pair_dict(spp=16, representation="volume", max_depth=64)
    d["stations"] = [d["stations"][0]]
    d["stations"][0]["sensor"]["noise"] = False
    d["stations"][0]["camera"]["size"] = 160
    d["time"] = {"utc": "2026-06-21T11:00:00Z", "sun": {"zenith_deg": 40.0, "azimuth_deg": 180.0}}
    d["clouds"] = [{"type": "cumulus", "centre_enu_m": [0.0, 2500.0], "base_altitude_m": 1000.0,
                    "top_altitude_m": 2000.0, "width_m": 1000.0, "seed": 3}]
    out = render_scene(d, tmp_path / "side", progress=False)
    rad = read_exr(out / "A" / "frame_000.exr").mean(-1)
    t = np.load(out / "A" / "truth" / "frame_000.npz")
    cid, alt = t["cloud_id"], t["altitude_m"]
    m = cid == 1
    a, r = alt[m], rad[m]
    top, base = r[a > np.percentile(a, 75)].mean(), r[a < np.percentile(a, 25)].mean()
    s = load_scene(out / "scene.toml")
    zen, az = s.camera(s.stations[0]).zenith_azimuth_maps()
    zd, ad = np.degrees(zen), np.degrees(az)
    sky = rad[(cid == 0) & (zd > 50) & (zd < 70) & ((ad < 20) | (ad > 340))].mean()  # beside the cloud
    assert top > 1.1 * base, (top, base)
    assert r.mean() > 1.3 * sky, (r.mean(), sky)


def test_jpeg_output(tmp_path):
    d = pair_dict(spp=1)
    d["stations"] = [d["stations"][0]]
    d["stations"][0]["sensor"].update(format="jpeg", jpeg_quality=80)
    out = render_scene(d, tmp_path / "j", size=32, progress=False)
    obs = read_json(out / "A" / "observation.json")
    assert obs["frames"][0]["image"] == "frame_000.jpg"
    assert (out / "A" / "frame_000.jpg").read_bytes()[:3] == b"\xff\xd8\xff"
    assert read_image(out / "A" / "frame_000.jpg").shape == (32, 32, 3)


def test_cloud_texture_patterns_surface_clouds_only(tmp_path):
    """``render.cloud_texture`` modulates the clouds' reflectance and leaves the sky as it was."""
    d = pair_dict(spp=8)
    for st in d["stations"]:
        st["sensor"]["noise"] = False
    plain = render_scene(d, tmp_path / "plain", size=SIZE, stations=["A"], progress=False)
    d["render"]["cloud_texture"] = 0.6
    tex = render_scene(d, tmp_path / "tex", size=SIZE, stations=["A"], progress=False)
    la = read_exr(plain / "A" / "frame_000.exr").mean(-1)
    lb = read_exr(tex / "A" / "frame_000.exr").mean(-1)
    cid = np.load(plain / "A" / "truth" / "frame_000.npz")["cloud_id"]
    inner = ndimage.binary_erosion(cid > 0, iterations=2)
    ratio = lb[inner] / la[inner]
    assert inner.sum() > 100 and ratio.std() > 0.05 and abs(np.median(ratio) - 1.0) < 0.1
    sky = ~ndimage.binary_dilation(cid > 0, iterations=4) & (cid == 0)
    assert np.median(np.abs(lb[sky] / la[sky] - 1.0)) < 0.01
    # the truth does not change
    assert (np.load(tex / "A" / "truth" / "frame_000.npz")["cloud_id"] == cid).all()
