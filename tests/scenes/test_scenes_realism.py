"""A real camera and site: brackets with EXIF, colour, housing, obstacles, haze, scaled sensors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from allsky_core.campaign.frames import read_exif
from allsky_core.io import read_image, read_json
from allsky_core.validation import Observation
from synth.render import apply_haze, bracket_members, haze_variation_factor, render_scene
from synth.response import ResponseSettings, ResponseSettingsError, apply_response, housing_factor
from synth.scene import SceneError, load_scene, scale_cameras


def _scene(**extra):
    d = {
        "name": "real_cam",
        "site": {"latitude_deg": 1.343, "longitude_deg": 103.68, "altitude_m": 45.0},
        "time": {"utc": "2015-10-29T04:58:01Z"},
        "ground": {"albedo": 0.15},
        "stations": [{
            "name": "cam",
            "enu_m": [0.0, 0.0, 2.0],
            "camera": {"projection": "equisolid", "fov_deg": 180.0, "width": 60, "height": 40, "radius_px": 18.0},
            "sensor": {"noise": False, "format": "jpeg", "jpeg_quality": 90, "bracket_ev": [-2.0, 0.0, 2.0],
                       "exposure_time_s": 0.002, "f_number": 22.0, "iso": 100, "camera_make": "Canon",
                       "camera_model": "Canon EOS 700D", "clock_utc_offset_h": 8.0,
                       "auto_exposure_target": 0.2},
        }],
        "render": {"spp": 2, "max_depth": 2},
    }
    d.update(extra)
    return d


def test_bracket_files_carry_exif_times_and_exposures(tmp_path):
    out = render_scene(_scene(), tmp_path / "r", progress=False)
    obs = read_json(out / "cam" / "observation.json")
    Observation.model_validate(obs)  # the pipeline's own schema
    fr = obs["frames"][0]
    assert [b["label"] for b in fr["brackets"]] == ["low", "med", "high"]
    assert [b["exposure_s"] for b in fr["brackets"]] == pytest.approx([0.0005, 0.002, 0.008])
    means = []
    for b in fr["brackets"]:
        # named and stamped in the camera's local time (UTC+8), like the real campaign's files
        assert b["image"] == f"2015-10-29-12-58-01-cam-{b['label']}.jpg"
        ex = read_exif(out / "cam" / b["image"])
        assert ex["datetime_original"] == "2015:10:29 12:58:01"
        assert ex["exposure_s"] == pytest.approx(b["exposure_s"])
        assert (ex["make"], ex["model"], ex["width"], ex["height"]) == ("Canon", "Canon EOS 700D", 60, 40)
        means.append(read_image(out / "cam" / b["image"]).mean())
    assert means[0] < means[1] < means[2]
    info = read_json(out / "cam" / "truth" / "truth.json")["frames"][0]["response"]
    assert info["exposure_offset_ev"] == 0.0 and info["exposure_time_s"] == pytest.approx(0.002)
    assert [m[0] for m in bracket_members(ResponseSettings(bracket_ev=[1, -1], exposure_time_s=0.01))] == [
        "ev-1.0", "ev+1.0"]


def test_sensor_settings_are_checked():
    with pytest.raises(ResponseSettingsError, match="exposure_time_s"):
        ResponseSettings.from_dict({"bracket_ev": [-1.0, 1.0]})
    with pytest.raises(ResponseSettingsError, match="colour_matrix"):
        ResponseSettings.from_dict({"colour_matrix": [1.0] * 8})
    with pytest.raises(ResponseSettingsError, match="white_balance"):
        ResponseSettings.from_dict({"white_balance": [1.0, 0.0, 1.0]})


def test_white_balance_and_colour_matrix():
    rad = np.full((8, 8, 3), 0.2)
    base = dict(noise=False, exposure_ev=0.0, srgb=False, bloom="none")
    plain, _ = apply_response(rad, base)
    wb, _ = apply_response(rad, {**base, "white_balance": (1.0, 2.0, 4.0)})
    assert plain[0, 0].tolist() == [51, 51, 51]
    assert wb[0, 0].tolist() == [51, 102, 204]
    # relative gains: halving all of them changes nothing, and clipped white stays white
    half, _ = apply_response(rad, {**base, "white_balance": (0.5, 1.0, 2.0)})
    assert np.array_equal(half, wb)
    white, _ = apply_response(np.full((8, 8, 3), 5.0), {**base, "white_balance": (0.9, 1.0, 1.2)})
    assert white[0, 0].tolist() == [255, 255, 255]
    swap = (0, 0, 1, 0, 1, 0, 1, 0, 0)  # output R <- camera B, B <- R
    sw, _ = apply_response(rad * np.array([1.0, 1.0, 2.0]), {**base, "colour_matrix": swap})
    assert sw[0, 0].tolist() == [102, 51, 51]


def test_housing_edge_dims_the_rim():
    s = ResponseSettings(housing_radius=0.9, housing_width=0.02, housing_transmission=0.05)
    shape = (101, 101)
    mask = np.hypot(*np.mgrid[-50:51, -50:51]) <= 50.0
    f = housing_factor(s, shape, valid_mask=mask)
    r = np.hypot(*np.mgrid[-50:51, -50:51]) / math.sqrt(mask.sum() / math.pi)
    assert np.all(f[r < 0.6] > 0.999)
    near = np.abs(r - 0.9) < 0.01
    assert f[near].mean() == pytest.approx(0.525, abs=0.05)  # halfway between 1 and the 5 % left
    assert np.all(f[(r > 1.05) & (r < 1.2)] < 0.06)
    assert np.all(housing_factor(ResponseSettings(), shape) == 1.0)


def test_obstacles_are_drawn_and_in_the_truth(tmp_path):
    d = _scene(obstacles=[
        {"type": "box", "station": "cam", "centre_enu_m": [20.0, 0.0], "bottom_up_m": -2.0, "top_up_m": 20.0,
         "width_m": 20.0, "depth_m": 4.0, "heading_deg": 0.0, "albedo": 0.5},
        {"type": "mast", "centre_enu_m": [0.0, -15.0], "top_up_m": 30.0, "width_m": 3.0},
        {"type": "tree", "centre_enu_m": [-15.0, 0.0], "top_up_m": 12.0, "width_m": 8.0},
    ])
    d["stations"][0]["sensor"] = {"noise": False}
    out = render_scene(d, tmp_path / "o", progress=False)
    arr = np.load(out / "cam" / "truth" / "frame_000.npz")
    obst, cid = arr["obstacle"], arr["cloud_id"]
    assert obst.any() and np.all(cid[obst] == -1)  # ground-coded in cloud_id, flagged apart
    t = read_json(out / "cam" / "truth" / "truth.json")
    assert t["frames"][0]["obstacle_pixels"] == int(obst.sum())
    from allsky_core.camera import Camera

    cam = Camera.from_dict(t["camera"])
    # the box 20 m east rises 45 deg: the direction east at 30 deg elevation hits it
    for direction, name in (([1.0, 0.0, math.tan(math.radians(30))], "box"),
                            ([-1.0, 0.0, 0.45], "tree"), ([0.0, -1.0, 0.5], "mast")):
        pix, ok = cam.project(np.array([direction]) / np.linalg.norm(direction))
        u, v = pix[0]
        assert ok[0] and obst[int(round(v)), int(round(u))], name
    assert not obst[int(round(cam.lens.cy)), int(round(cam.lens.cx))]  # the zenith is open
    with pytest.raises(SceneError, match=r"obstacles\[0\].station"):
        load_scene(_scene(obstacles=[{"station": "nope", "centre_enu_m": [1, 1], "top_up_m": 3, "width_m": 1}]))


def test_scaled_cameras_keep_the_aspect_and_bin_the_sensor():
    s = load_scene("wahrsis_like")
    small = scale_cameras(s, 0.125)
    sizes = [small.camera(st).lens for st in small.stations]
    assert [(L.width, L.height) for L in sizes] == [(648, 432), (750, 500)]
    big = [s.camera(st).lens for st in s.stations]
    for a, b in zip(big, sizes):
        assert b.f_px == pytest.approx(a.f_px * 0.125, rel=1e-3)
        assert b.cx == pytest.approx((a.cx + 0.5) * 0.125 - 0.5, abs=0.05)
    assert small.stations[0].sensor.full_well_e == pytest.approx(64 * s.stations[0].sensor.full_well_e)
    assert small.stations[0].sensor.read_noise_e == pytest.approx(8 * s.stations[0].sensor.read_noise_e)
    with pytest.raises(SceneError, match="scale"):
        scale_cameras(s, 0.0)


def test_haze_dims_what_is_behind_and_brightens_towards_the_sun():
    d = _scene()
    d["sky"] = {"turbidity": 3.0, "haze_optical_depth": 0.5, "haze_angstrom": 1.0, "haze_g": 0.7,
                "haze_albedo": 0.9, "haze_scale_height_m": 1000.0}
    scene = load_scene(d)
    cam = scene.camera(scene.stations[0])
    H, W = cam.lens.height, cam.lens.width
    rad = np.full((H, W, 3), 0.1, np.float32)
    sun = np.array([0.0, 0.0, 1.0])
    e_sun = np.array([1.0, 1.0, 1.0])
    sky = np.full((H, W, 3), np.nan, np.float32)
    out = apply_haze(rad, scene, cam, [0, 0, 0], sky, sun, e_sun)
    d_, valid = cam.unproject(cam.lens.pixel_grid())
    # the zenith pixel: T = exp(-tau) per channel, plus the single-scattered sun
    v, u = int(round(cam.lens.cy)), int(round(cam.lens.cx))
    mu = d_[v, u, 2]
    tau = 0.5 * (np.array([610.0, 550.0, 465.0]) / 550.0) ** -1.0 / mu
    T = np.exp(-tau)
    cos_t = d_[v, u] @ sun
    p = (1 - 0.49) / (1 + 0.49 - 1.4 * cos_t) ** 1.5 / (4 * math.pi)
    assert out[v, u] == pytest.approx(0.1 * T + 0.9 * p * (1 - T), rel=1e-5)
    assert out[v, u, 2] > out[v, u, 0]  # more blue scattered than red (Angstrom 1)
    # a wall 10 m away is hardly hazed; the open sky is
    near = np.where(valid[..., None], np.array([10.0, 0.0, 0.0]), np.nan).astype(np.float32)
    out_near = apply_haze(rad, scene, cam, [0, 0, 0], near, sun, e_sun)
    assert np.nanmax(np.abs(out_near[valid] - 0.1)) < 0.01
    d["sky"]["haze_optical_depth"] = 0.0
    assert apply_haze(rad, load_scene(d), cam, [0, 0, 0], sky, sun, e_sun) is rad


def test_haze_variation_is_a_site_fixed_lognormal_field():
    sky = load_scene(dict(_scene(), sky={"haze_optical_depth": 0.5, "haze_variation": 0.3,
                                         "haze_variation_scale_m": 4000.0, "haze_variation_seed": 2})).sky
    xy = np.random.default_rng(0).uniform(-2e5, 2e5, (40000, 2))
    f = haze_variation_factor(xy, sky)
    assert np.log(f).std() == pytest.approx(0.3, rel=0.05)
    assert f.mean() == pytest.approx(1.0, abs=0.02)  # the layer's mean optical depth is kept
    # Gaussian covariance: correlation exp(-1/2) at one length, none at five
    for lag, rho in ((4000.0, math.exp(-0.5)), (20000.0, 0.0)):
        r = np.corrcoef(np.log(f), np.log(haze_variation_factor(xy + [lag, 0.0], sky)))[0, 1]
        assert r == pytest.approx(rho, abs=0.05)
    np.testing.assert_array_equal(f, haze_variation_factor(xy, sky))  # seeded


def test_haze_variation_sets_the_optical_depth_where_each_ray_leaves_the_layer():
    d = _scene()
    d["sky"] = {"turbidity": 3.0, "haze_optical_depth": 0.5, "haze_angstrom": 1.0, "haze_g": 0.7,
                "haze_albedo": 0.9, "haze_scale_height_m": 1000.0, "haze_variation": 0.5,
                "haze_variation_scale_m": 2000.0, "haze_variation_seed": 5}
    scene = load_scene(d)
    cam = scene.camera(scene.stations[0])
    H, W = cam.lens.height, cam.lens.width
    rad = np.full((H, W, 3), 0.1, np.float32)
    sky = np.full((H, W, 3), np.nan, np.float32)
    sun, e_sun = np.array([0.0, 0.0, 1.0]), np.array([1.0, 1.0, 1.0])
    pos = np.array([300.0, -200.0, 0.0])
    out = apply_haze(rad, scene, cam, pos, sky, sun, e_sun)
    dirs, valid = cam.unproject(cam.lens.pixel_grid())
    # each sky ray's vertical optical depth is the haze's where it leaves the first e-folding height
    mu = np.clip(dirs[..., 2], 0.02, 1.0)
    horiz = np.hypot(dirs[..., 0], dirs[..., 1])
    where = pos[:2] + dirs[..., :2] / np.maximum(horiz, 1e-12)[..., None] * (1000.0 * horiz / mu)[..., None]
    f = haze_variation_factor(where, scene.sky)
    assert f[valid].min() < 0.8 and f[valid].max() > 1.25  # the field varies across this sky
    tau = 0.5 * (np.array([610.0, 550.0, 465.0]) / 550.0) ** -1.0 * f[..., None] / mu[..., None]
    T = np.exp(-tau)
    cos_t = dirs @ sun
    p = (1 - 0.49) / (1 + 0.49 - 1.4 * cos_t) ** 1.5 / (4 * math.pi)
    expected = 0.1 * T + 0.9 * p[..., None] * (1 - T)
    np.testing.assert_allclose(out[valid], expected[valid], rtol=1e-5)
    # no variation: the plain layer, bit for bit
    d["sky"]["haze_variation"] = 0.0
    plain = apply_haze(rad, load_scene(d), cam, pos, sky, sun, e_sun)
    d["sky"].pop("haze_variation")
    np.testing.assert_array_equal(plain, apply_haze(rad, load_scene(d), cam, pos, sky, sun, e_sun))


def test_campaign_like_render_reads_as_the_real_campaign(tmp_path):
    # the campaign-like scene, tiny, through the real pair's own campaign file; rendered with its
    # surface-mesh twin (scenes/wahrsis_like_surface.toml: the same scene but the clouds' optics,
    # tests/scenes/test_scenes_volume_optics.py): with the volume clouds the test takes six times longer
    from allsky_core.campaign.ingest import plan_ingest
    from synth.scene import SCENES_DIR

    out = render_scene("wahrsis_like_surface", tmp_path / "w", scale=0.01, spp=1, progress=False)
    plan = plan_ingest(SCENES_DIR / "campaigns" / "wahrsis.toml", out)
    assert len(plan.sets) == 1 and sorted(plan.sets[0]) == ["wahrsis3", "wahrsis4"]
    for name, frame in plan.sets[0].items():
        assert frame.labels == ("low", "med", "high")
        assert [m.exposure_s for m in frame.members] == pytest.approx(
            {"wahrsis3": [1 / 2000, 1 / 500, 1 / 125], "wahrsis4": [1 / 1250, 1 / 320, 1 / 80]}[name])
        assert frame.members[0].utc.isoformat().startswith("2015-10-29T04:58:01")
    lens = {s: read_json(out / s / "observation.json")["lens"] for s in ("wahrsis3", "wahrsis4")}
    assert (lens["wahrsis3"]["width"], lens["wahrsis3"]["height"]) == (52, 35)  # 5184 x 3456 x 0.01
    assert (lens["wahrsis4"]["width"], lens["wahrsis4"]["height"]) == (60, 40)
    with pytest.raises(SceneError, match="not both"):
        render_scene("wahrsis_like_surface", tmp_path / "x", size=32, scale=0.01, progress=False)
