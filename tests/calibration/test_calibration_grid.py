"""Grid calibration on analytic images: blob centroids, correspondence, projection choice."""

import math

import numpy as np
import pytest

import calib_skysim as S
from allsky_core.calibration import GridLayout, calibrate_grid, detect_markers
from allsky_core.calibration.model import camera_to_parameters
from allsky_core.errors import ImageShapeError, InputError, NoDetectionError

# Analytic markers are disks exactly at the plate (no stand-off).
LAYOUT = GridLayout(height_m=0.30, spacing_m=0.04, count=31, marker_radius_m=0.006, marker_standoff_m=0.0)
GRID = (0.30, 0.04, 31, 0.006, 0.62)


@pytest.mark.parametrize("projection,fov", [("equidistant", 180.0), ("orthographic", 180.0),
                                            ("equisolid", 190.0), ("stereographic", 200.0)])
def test_grid_image_identifies_family_and_meets_goals(projection, fov):
    cam = S.camera(projection, fov, heading_deg=12.0, tilt_deg=0.5, tilt_azimuth_deg=70.0)
    img = S.render(cam, seed=3, ss=3, grid=GRID)
    cal = calibrate_grid(img, {"projection": projection, "fov_deg": fov, "width": 256, "height": 256}, LAYOUT)
    assert cal.diagnostics["candidate"] == projection, cal.diagnostics["scores"]
    assert cal.diagnostics["n_matched"] >= 150
    assert cal.rmse_px <= 0.3
    v = cal.values
    tr = dict(zip(cal.parameter_names, camera_to_parameters(cam)))
    assert math.hypot(v["cx"] - tr["cx"], v["cy"] - tr["cy"]) <= 0.2
    assert abs(v["f_px"] / tr["f_px"] - 1) <= 0.002
    assert abs(v["heading_deg"] - tr["heading_deg"]) <= 0.1
    assert math.hypot(v["tilt_east_deg"] - tr["tilt_east_deg"], v["tilt_north_deg"] - tr["tilt_north_deg"]) <= 0.1


def test_layout_positions_follow_the_scene_order():
    p = LAYOUT.positions_enu_m()
    assert p.shape == (961, 3)
    assert np.allclose(p[0], [-0.6, 0.6, 0.3])  # first row is the northern one, first column the western
    assert np.allclose(p[1] - p[0], [0.04, 0.0, 0.0])
    assert np.allclose(GridLayout().positions_enu_m()[:, 2], 0.299)  # rendered markers hang 1 mm below the plate


def test_no_grid_in_a_sky_image():
    cam = S.camera("equidistant", 180.0)
    img = S.render(cam, seed=1, ss=2)
    # Noise blobs may be found, but they do not form the grid.
    assert len(detect_markers(img).pixels_px) < 200
    with pytest.raises(NoDetectionError, match="no calibration grid"):
        calibrate_grid(img, {"projection": "equidistant", "fov_deg": 180.0, "width": 256, "height": 256})


def test_grid_wrong_image():
    with pytest.raises(ImageShapeError, match="uint8"):
        calibrate_grid(np.zeros((256, 256, 3), np.uint16),
                       {"projection": "equidistant", "fov_deg": 180.0, "width": 256, "height": 256})


def test_grid_covariance_holds_the_correlated_centroid_systematic():
    cam = S.camera("equidistant", 180.0, heading_deg=12.0, tilt_deg=0.5, tilt_azimuth_deg=70.0)
    img = S.render(cam, seed=3, ss=3, grid=GRID)
    sp = {"projection": "equidistant", "fov_deg": 180.0, "width": 256, "height": 256}
    bare = calibrate_grid(img, sp, LAYOUT, centroid_systematic_px=0.0)
    cal = calibrate_grid(img, sp, LAYOUT)
    assert cal.diagnostics["centroid_systematic_px"] == pytest.approx(0.025)
    assert np.allclose(cal.parameters, bare.parameters)
    c, b = np.diag(cal.covariance), np.diag(bare.covariance)
    assert np.all(c >= b) and c[0] > 1.5 * b[0]  # the principal point / tilt combination widens most
    np.linalg.cholesky(cal.covariance)  # still positive definite
    tr = camera_to_parameters(cam)
    assert np.all(np.abs(cal.parameters - tr) <= 3.5 * np.sqrt(c))


def test_grid_centroid_systematic_must_be_non_negative():
    with pytest.raises(InputError, match="centroid_systematic_px"):
        calibrate_grid(np.zeros((256, 256, 3), np.uint8),
                       {"projection": "equidistant", "fov_deg": 180.0, "width": 256, "height": 256},
                       centroid_systematic_px=-1.0)
