"""Image circle, horizon, sun and zero-click calibration on analytic sky images with sensor noise.

Images come from tests/calibration/calib_skysim.py: a supersampled sky through a
known allsky_core.Camera, Poisson-Gaussian noise, sRGB, 8 bit.
"""

import json
import math

import numpy as np
import pytest

import calib_skysim as S
from allsky_core.calibration import (
    Calibration,
    auto_calibrate,
    calibrate_sun_track,
    detect_horizon,
    detect_image_circle,
    detect_sun,
    sun_direction_enu,
    zenith_azimuth_maps,
    zenith_sigma_map,
)
from allsky_core.errors import ImageShapeError, InputError, NoDetectionError, TooFewPointsError
from allsky_core.lens import radius_from_theta

LAT, LON, ALT = 53.28, -9.06, 20.0
UTC = "2026-06-21T15:00:00Z"
TREES = [(30.0, 10.0, 8.0), (200.0, 3.0, 20.0), (100.0, 20.0, 4.0)]  # (azimuth, half-width, elevation) [deg]


def spec(projection, fov, size=256):
    return {"projection": projection, "fov_deg": fov, "width": size, "height": size}


def horizon_truth(cam):
    """Zenith pixel and horizon-ring radius of the true camera (circle through projected horizon)."""
    az = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    p, _ = cam.project(np.stack([np.sin(az), np.cos(az), np.zeros_like(az)], axis=-1))
    A = np.column_stack([p, np.ones(len(p))])
    s, *_ = np.linalg.lstsq(A, (p ** 2).sum(1), rcond=None)
    return np.array([s[0] / 2, s[1] / 2]), math.sqrt(s[2] + (s[0] / 2) ** 2 + (s[1] / 2) ** 2)


@pytest.mark.parametrize("projection", ["equidistant", "equisolid", "orthographic", "stereographic"])
@pytest.mark.parametrize("fov", [160.0, 180.0])
def test_image_circle_goals(projection, fov):
    cam = S.camera(projection, fov)
    c = detect_image_circle(S.render(cam, seed=1, ss=3))
    assert math.hypot(c.cx - cam.lens.cx, c.cy - cam.lens.cy) <= 0.2
    assert abs(c.radius_px / cam.lens.radius_px - 1) <= 0.002


@pytest.mark.parametrize("projection", ["equidistant", "equisolid", "stereographic"])
@pytest.mark.parametrize("fov", [190.0, 200.0])
def test_horizon_goals_with_trees_and_masts(projection, fov):
    cam = S.camera(projection, fov, tilt_deg=0.8, tilt_azimuth_deg=40.0)
    img = S.render(cam, seed=2, ss=3, obstacles=TREES)
    c = detect_image_circle(img)
    ratio = float(radius_from_theta(projection, math.pi / 2, 1) / radius_from_theta(projection, math.radians(fov / 2), 1))
    hz = detect_horizon(img, c.centre, c.radius_px * ratio, outer_limit_px=0.5 * c.radius_px * (1 + ratio))
    zen_px, r90 = horizon_truth(cam)
    assert math.hypot(hz.cx - zen_px[0], hz.cy - zen_px[1]) <= 0.2
    assert abs(hz.radius_px / r90 - 1) <= 0.002
    # No point used by the fit lies where a tree or mast hides the horizon.
    d, ok = cam.unproject(hz.points_px[hz.inliers])
    az = np.degrees(np.arctan2(d[:, 0], d[:, 1])) % 360.0
    for az0, half, _ in TREES:
        assert not np.any(np.abs((az - az0 + 180.0) % 360.0 - 180.0) < half - 1.0)


def test_no_detectable_circle():
    flat = np.full((64, 64, 3), 128, np.uint8)
    with pytest.raises(NoDetectionError, match="uniform"):
        detect_image_circle(flat)
    dark = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(NoDetectionError, match="no image circle"):
        detect_image_circle(dark)


def test_wrong_image_shape_or_dtype():
    with pytest.raises(ImageShapeError, match="uint8"):
        detect_image_circle(np.zeros((64, 64, 3), np.float32))
    with pytest.raises(ImageShapeError, match=r"\(H, W, 3\)"):
        detect_image_circle(np.zeros((64, 64), np.uint8))
    with pytest.raises(ImageShapeError, match="lens spec"):
        auto_calibrate(np.zeros((64, 64, 3), np.uint8), spec("equidistant", 180.0, 128), UTC, LAT, LON, ALT)
    with pytest.raises(InputError, match="lens_spec"):
        auto_calibrate(np.zeros((64, 64, 3), np.uint8), {"projection": "equidistant"}, UTC, LAT, LON, ALT)


def test_sun_centroid():
    cam = S.camera("equisolid", 180.0, heading_deg=30.0)
    sd = sun_direction_enu(UTC, LAT, LON, ALT)
    s = detect_sun(S.render(cam, seed=3, ss=3, sun_dir=sd))
    truth, _ = cam.project(sd)
    assert np.hypot(*(s.pixel - truth)) < 0.5
    with pytest.raises(NoDetectionError, match="no sun|saturated"):
        detect_sun(S.render(cam, seed=3, ss=2))


@pytest.mark.parametrize("projection,fov", [("equidistant", 180.0), ("orthographic", 170.0),
                                            ("equisolid", 190.0), ("stereographic", 200.0)])
def test_auto_calibrate(projection, fov, tmp_path):
    cam = S.camera(projection, fov, heading_deg=23.0)
    sd = sun_direction_enu(UTC, LAT, LON, ALT)
    cal = auto_calibrate(S.render(cam, seed=4, ss=3, sun_dir=sd), spec(projection, fov), UTC, LAT, LON, ALT)
    v = cal.values
    assert cal.method == "auto" and cal.camera.lens.projection == projection
    assert math.hypot(cal.camera.lens.cx - cam.lens.cx, cal.camera.lens.cy - cam.lens.cy) <= 0.2
    dz = math.hypot(*(cal.zenith_pixel - cam.project(np.array([0.0, 0.0, 1.0]))[0]))
    tilt = math.hypot(v["tilt_east_deg"], v["tilt_north_deg"])  # true tilt 0
    s_tilt = math.sqrt(cal.covariance_of(["tilt_east_deg"])[0, 0] + cal.covariance_of(["tilt_north_deg"])[0, 0])
    if fov > 180.0:
        # The horizon ring inside the image gives the tilt, hence the zenith pixel.
        assert dz <= 0.2 and s_tilt < 0.3
    else:
        # The image circle does not show the tilt: a 1 deg mounting prior, refined towards the sun by
        # the sun's zenith angle; the zenith pixel is off by f * tilt, within the reported error.
        assert 0.5 < s_tilt < 1.5 and "prior" in cal.diagnostics["tilt_source"]
        assert tilt <= 3 * s_tilt / math.sqrt(2)
        assert dz <= cam.lens.f_px * math.radians(3 * s_tilt)
    assert abs(v["f_px"] / cam.lens.f_px - 1) <= 0.002
    # One sub-pixel sun at 256 px: heading to a few tenths of a degree, within its reported error.
    dh = (v["heading_deg"] - 23.0 + 180) % 360 - 180
    assert abs(dh) <= 3 * cal.sigma("heading_deg")
    assert cal.diagnostics["heading_source"] == "sun"
    # JSON round trip keeps everything.
    path = cal.to_json(tmp_path / "cal.json")
    back = Calibration.from_json(path)
    assert back.camera == cal.camera and back.method == cal.method
    assert np.allclose(back.parameters, cal.parameters)
    assert np.allclose(np.nan_to_num(back.covariance, nan=-1), np.nan_to_num(cal.covariance, nan=-1))
    assert back.diagnostics == cal.diagnostics
    zen, az = zenith_azimuth_maps(back)
    assert zen.shape == (256, 256) and np.nanmax(zen) <= math.radians(fov / 2 + 0.5)


def test_auto_calibrate_without_sun_needs_a_compass():
    cam = S.camera("equidistant", 180.0)
    img = S.render(cam, seed=5, ss=2)
    with pytest.raises(NoDetectionError, match="compass_heading_deg"):
        auto_calibrate(img, spec("equidistant", 180.0), UTC, LAT, LON, ALT)
    cal = auto_calibrate(img, spec("equidistant", 180.0), UTC, LAT, LON, ALT, compass_heading_deg=2.0)
    assert cal.values["heading_deg"] == pytest.approx(2.0) and cal.sigma("heading_deg") == pytest.approx(1.0)


def test_sun_track_from_images():
    cam = S.camera("equidistant", 190.0, heading_deg=12.0, tilt_deg=0.7, tilt_azimuth_deg=60.0)
    times = [f"2026-06-21T{h:02d}:30:00Z" for h in range(5, 20, 2)]
    dirs = sun_direction_enu(times, LAT, LON, ALT)
    imgs = [S.render(cam, seed=10 + i, ss=3, sun_dir=d) for i, d in enumerate(dirs)]
    cal = calibrate_sun_track(imgs, times, spec("equidistant", 190.0), LAT, LON, ALT)
    assert cal.diagnostics["candidate"] == "equidistant", cal.diagnostics["scores"]
    assert cal.rmse_px <= 0.3
    te, tn = 0.7 * math.sin(math.radians(60)), 0.7 * math.cos(math.radians(60))
    v = cal.values
    assert abs(v["heading_deg"] - 12.0) <= 3 * cal.sigma("heading_deg")
    assert math.hypot(v["tilt_east_deg"] - te, v["tilt_north_deg"] - tn) <= 0.1
    sig = zenith_sigma_map(cal, step_px=16)
    assert np.nanmax(np.degrees(sig)) < 0.5


def test_sun_hidden_in_every_frame():
    cam = S.camera("equidistant", 180.0, size=96)
    imgs = [S.render(cam, seed=i, ss=1) for i in range(3)]
    times = ["2026-06-21T09:00:00Z", "2026-06-21T12:00:00Z", "2026-06-21T15:00:00Z"]
    with pytest.raises(NoDetectionError, match="every one of the 3 frames"):
        calibrate_sun_track(imgs, times, spec("equidistant", 180.0, 96), LAT, LON, ALT)
    with pytest.raises(TooFewPointsError, match="no images"):
        calibrate_sun_track([], [], spec("equidistant", 180.0, 96), LAT, LON, ALT)


def test_calibration_json_rejects_other_formats(tmp_path):
    p = tmp_path / "x.json"
    p.write_text(json.dumps({"format": "something-else/1"}))
    with pytest.raises(InputError, match="allsky-calibration/1"):
        Calibration.from_json(p)
    p.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        Calibration.from_json(p)
