"""Calibration on small rendered images (Mitsuba, with the camera response's sensor noise).

The built-in scenes ``calib_grid`` and ``sun_track`` (equidistant, FOV 190 deg) are
rendered once per module at 256 px. Estimators read only observation.json and the
8-bit images; truth/truth.json is read here only to score them.
The long sweeps (both scenes for the four projection families at FOV 180 deg;
30 grid seeds for the z-scores) are in ``bench/bench_calibration.py --sweeps``
(last measured, the sun track's 57 frames: family 4 of 4 from both, RMSE 0.045-0.058 px
(grid) and 0.23-0.30 px (sun track), zenith 0.003-0.042 px, heading within 0.035 deg,
tilt within 0.042 deg; grid z-scores over 30 noise seeds: rms 0.42-1.01, the seeds'
errors sharing the markers' quantisation); sun-track z-scores over geometries and
seeds in ``--suntrack``.
"""

import json
import math
import pathlib

import numpy as np
import pytest

from allsky_core import Camera
from allsky_core.calibration import (
    Calibration,
    GridLayout,
    auto_calibrate,
    calibrate_grid,
    calibrate_sun_track,
    detect_horizon,
    detect_image_circle,
)
from allsky_core.calibration.model import camera_to_parameters

SIZE = 256


def _render(name, out, **dict_overrides):
    from synth.render import render_scene
    from synth.scene import read_scene_dict

    data, _ = read_scene_dict(name)
    for key, value in dict_overrides.items():
        data["stations"][0]["camera"][key] = value
    return render_scene(data, out, size=SIZE, progress=False)


def _load(root):
    from allsky_core.io import read_image

    sdir = pathlib.Path(root) / "A"
    obs = json.loads((sdir / "observation.json").read_text())
    truth = json.loads((sdir / "truth" / "truth.json").read_text())
    images = [read_image(sdir / f["image"]) for f in obs["frames"]]
    return obs, truth, images


@pytest.fixture(scope="module")
def grid_render(tmp_path_factory):
    return _load(_render("calib_grid", tmp_path_factory.mktemp("r") / "calib_grid"))


@pytest.fixture(scope="module")
def sun_render(tmp_path_factory):
    return _load(_render("sun_track", tmp_path_factory.mktemp("r") / "sun_track"))


def _truth_vector(truth, names):
    cam = Camera.from_dict(truth["camera"])
    return dict(zip(names, camera_to_parameters(cam))), cam


def _grid_cal(obs, images):
    return calibrate_grid(images[0], obs["lens"], GridLayout())


def _track_cal(obs, images):
    p = obs["position"]
    return calibrate_sun_track(images, [f["utc"] for f in obs["frames"]], obs["lens"],
                               p["latitude_deg"], p["longitude_deg"], p["altitude_m"])


def _check_goals(cal, truth, heading_tol=0.1, tilt_tol=0.1, zenith_tol=0.2):
    tr, cam = _truth_vector(truth, cal.parameter_names)
    v = cal.values
    assert cal.diagnostics["candidate"] == cam.lens.projection, cal.diagnostics["scores"]
    assert cal.rmse_px <= 0.3
    zen_est = cal.zenith_pixel
    zen_true, _ = cam.project(np.array([0.0, 0.0, 1.0]))
    assert math.hypot(*(zen_est - zen_true)) <= zenith_tol
    assert abs((v["heading_deg"] - tr["heading_deg"] + 180) % 360 - 180) <= heading_tol
    assert math.hypot(v["tilt_east_deg"] - tr["tilt_east_deg"], v["tilt_north_deg"] - tr["tilt_north_deg"]) <= tilt_tol


def test_rendered_grid_meets_the_goals(grid_render):
    obs, truth, images = grid_render
    _check_goals(_grid_cal(obs, images), truth)


def test_rendered_sun_track(sun_render):
    obs, truth, images = sun_render
    cal = _track_cal(obs, images)
    assert cal.diagnostics["frames_used"] == list(range(len(images)))
    # At 256 px the sun (0.53 deg) is 0.7 px wide and saturates whole pixels, so each centroid is
    # quantised (~0.2 px, sun_quantisation_sigma_px); with the image circle and horizon ring (medians
    # over the frames) in the adjustment the goals hold (measured on the scene's 57 frames: heading
    # +0.044 +- 0.023 deg, tilt 0.023 deg, RMSE 0.258 px; on every 7th frame only, heading +0.097 +-
    # 0.060 deg: nine suns are at the heading goal's information limit, see bench_calibration.py).
    _check_goals(cal, truth)
    tr, _ = _truth_vector(truth, cal.parameter_names)
    assert abs(cal.values["heading_deg"] - tr["heading_deg"]) <= 3 * cal.sigma("heading_deg")


def test_rendered_horizon_and_image_circle(sun_render):
    obs, truth, images = sun_render
    cam = Camera.from_dict(truth["camera"])
    az = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    hp, _ = cam.project(np.stack([np.sin(az), np.cos(az), np.zeros_like(az)], axis=-1))
    A = np.column_stack([hp, np.ones(len(hp))])
    s, *_ = np.linalg.lstsq(A, (hp ** 2).sum(1), rcond=None)
    zen_px, r90 = np.array([s[0] / 2, s[1] / 2]), math.sqrt(s[2] + s[0] ** 2 / 4 + s[1] ** 2 / 4)
    ratio = 90.0 / 95.0
    n = len(images)
    for img in (images[n // 6], images[n // 2], images[5 * n // 6]):  # morning, noon and evening sun
        c = detect_image_circle(img)
        assert math.hypot(c.cx - cam.lens.cx, c.cy - cam.lens.cy) <= 0.2
        assert abs(c.radius_px / cam.lens.radius_px - 1) <= 0.002
        hz = detect_horizon(img, c.centre, c.radius_px * ratio, outer_limit_px=0.5 * c.radius_px * (1 + ratio))
        assert math.hypot(hz.cx - zen_px[0], hz.cy - zen_px[1]) <= 0.2
        assert abs(hz.radius_px / r90 - 1) <= 0.002


def test_rendered_auto_calibration(sun_render):
    obs, truth, images = sun_render
    p = obs["position"]
    cam = Camera.from_dict(truth["camera"])
    for utc in ("2026-06-21T10:30:00Z", "2026-06-21T15:00:00Z"):
        i = [f["utc"] for f in obs["frames"]].index(utc)
        cal = auto_calibrate(images[i], obs["lens"], obs["frames"][i]["utc"], p["latitude_deg"],
                             p["longitude_deg"], p["altitude_m"])
        zen_true, _ = cam.project(np.array([0.0, 0.0, 1.0]))
        assert math.hypot(*(cal.zenith_pixel - zen_true)) <= 0.2
        assert abs(cal.values["f_px"] / cam.lens.f_px - 1) <= 0.002
        dh = (cal.values["heading_deg"] - cam.mount.heading_deg + 180) % 360 - 180
        assert abs(dh) <= 3 * cal.sigma("heading_deg")
        tr, _ = _truth_vector(truth, cal.parameter_names)
        assert math.hypot(cal.values["tilt_east_deg"] - tr["tilt_east_deg"],
                          cal.values["tilt_north_deg"] - tr["tilt_north_deg"]) <= 0.1


def _station_folder(d, obs, images):
    """A minimal station folder of a render: observation.json and the images only (no truth)."""
    from allsky_core.io import atomic_write_png

    d.mkdir(parents=True)
    (d / "observation.json").write_text(json.dumps(obs))
    for f, img in zip(obs["frames"], images):
        atomic_write_png(d / f["image"], img)
    return d


def test_cli_calibrate(grid_render, sun_render, tmp_path, capsys):
    from synth.cli import main

    obs, truth, images = sun_render
    _station_folder(tmp_path / "track" / "A", obs, images)
    out = tmp_path / "cal.json"
    assert main(["calibrate", str(tmp_path / "track"), "--out", str(out)]) == 0
    cal = Calibration.from_json(out)
    assert cal.method == "sun_track" and cal.camera.lens.projection == "equidistant"
    assert "sun_track" in capsys.readouterr().out
    assert main(["calibrate", str(tmp_path / "nothing-here")]) == 2
    (tmp_path / "empty").mkdir()
    assert main(["calibrate", str(tmp_path / "empty")]) == 2


def test_calibrate_reads_a_stations_frames_one_at_a_time(sun_render, tmp_path, monkeypatch):
    # a day of full-size frames does not fit in memory: `allsky calibrate` reads them as the
    # calibration asks, and gives the calibration the in-memory frames give
    import synth.commands.calibrate as C
    from allsky_core.errors import InputError
    from allsky_core.io import atomic_write_png

    obs, truth, images = sun_render
    d = _station_folder(tmp_path / "track" / "A", obs, images)
    reads = []
    real = C.full_size_image
    monkeypatch.setattr(C, "full_size_image", lambda sd, f, w: (reads.append(f["image"]), real(sd, f, w))[1])
    frames = C.FullSizeFrames(d, obs["frames"], d / "observation.json")
    assert len(frames) == len(images) and reads == [obs["frames"][0]["image"]]
    assert np.array_equal(frames[-1], images[-1]) and np.array_equal(frames[-1], images[-1])
    assert reads.count(obs["frames"][-1]["image"]) == 2  # read on each access, never kept
    assert C.calibrate_station(d).values == _track_cal(obs, images).values
    # a frame of another size is named
    atomic_write_png(d / obs["frames"][2]["image"], images[2][:-2])
    with pytest.raises(InputError, match=r"frames\[2\].*expected the first frame's"):
        C.calibrate_station(d)
