"""Bad input to the geometry estimators: the shared checks of ``allsky_core.geometry._common``
raise the named error, naming the field, in the order the estimators check their inputs
(calibrations, then images, then image against calibration, then stations, then clouds)."""

import numpy as np
import pymap3d
import pytest

import geometry_skysim as sky
from allsky_core.errors import DegenerateGeometryError, ImageShapeError, InputError, NoDetectionError
from allsky_core.geometry import (
    cloud_base_network,
    cloud_base_one_camera,
    cloud_base_plane_sweep,
    cloud_base_stereo_sparse,
    cloud_top_direct,
    cloud_top_xor,
    locate_clouds,
)

SITE = (53.33, -9.90, 20.0)
POS = [pymap3d.enu2geodetic(*p, *SITE) for p in ([0, 0, 0], [500, 0, 0], [0, 500, 0])]
CAM = sky.camera("equidistant", 64)
OK = np.zeros((64, 64, 3), np.uint8)
SMALL = np.zeros((32, 32, 3), np.uint8)
BAD = np.zeros((64, 64, 5), np.uint8)
CLEAR = np.zeros((64, 64, 3), np.uint8)
CLEAR[..., 0], CLEAR[..., 2] = 40, 200  # blue sky everywhere: no cloud

CASES = [
    # two stations
    (lambda: cloud_base_stereo_sparse(BAD, OK, CAM, "x", POS[0], POS[1]), InputError, "calibration: .* got str"),
    (lambda: cloud_base_stereo_sparse(SMALL, BAD, CAM, CAM, POS[0], POS[1]), ImageShapeError, r"image_b: expected shape"),
    (lambda: cloud_base_stereo_sparse(OK, SMALL, CAM, CAM, POS[0], POS[1]), ImageShapeError,
     r"image_b: image is 32x32 px but its calibration is for 64x64 px"),
    (lambda: cloud_base_stereo_sparse(OK, OK, CAM, CAM, POS[0], POS[0]), DegenerateGeometryError, "position_b: baseline"),
    (lambda: cloud_base_stereo_sparse(CLEAR, CLEAR, CAM, CAM, POS[0], POS[1]), NoDetectionError,
     "image_a/image_b: no cloud region of at least 20 px in one of the images"),
    (lambda: cloud_top_xor(SMALL, BAD, CAM, CAM, POS[0], POS[1], 1500.0, (32, 32)), ImageShapeError, "image_b: expected shape"),
    # networks and plane sweeps
    (lambda: cloud_base_network([OK] * 3, [CAM] * 2, POS), InputError,
     r"images/calibrations/positions: expected equal lengths, got 3, 2, 3"),
    (lambda: cloud_base_network([OK] * 2, [CAM] * 2, POS[:2]), InputError, "a network needs at least 3 stations, got 2"),
    (lambda: cloud_base_network([BAD, OK, OK], [CAM, 3, CAM], POS), InputError, "calibration: .* got int"),
    (lambda: cloud_base_network([OK, SMALL, BAD], [CAM] * 3, POS), ImageShapeError, r"images\[2\]: expected shape"),
    (lambda: cloud_base_network([OK] * 3, [CAM] * 3, [POS[0], POS[1], POS[0]]), DegenerateGeometryError, "baseline"),
    (lambda: cloud_base_network([CLEAR] * 3, [CAM] * 3, POS), NoDetectionError,
     r"images\[0\]: no cloud region of at least 20 px$"),
    (lambda: cloud_base_plane_sweep([OK] * 2, [CAM], POS[:2]), InputError, "expected equal lengths, got 2, 1, 2"),
    (lambda: cloud_base_plane_sweep([OK, SMALL], [CAM] * 2, POS[:2]), ImageShapeError, r"images\[1\]: image is 32x32 px"),
    # the plane sweep converts all positions before checking baselines
    (lambda: cloud_base_plane_sweep([OK] * 3, [CAM] * 3, [POS[0], POS[0], (1,)]), InputError, r"positions\[2\]"),
    (lambda: cloud_base_plane_sweep([CLEAR] * 2, [CAM] * 2, POS[:2]), NoDetectionError,
     r"images\[0\]: no cloud region of at least 20 px$"),
    # one station
    (lambda: cloud_base_one_camera(SMALL, SMALL, CAM, 30.0, 10.0, 250.0), ImageShapeError, "image_1: image is 32x32 px"),
    (lambda: cloud_base_one_camera(CLEAR, CLEAR, CAM, 30.0, 10.0, 250.0), NoDetectionError,
     "image_1: no cloud region of at least 20 px to track"),
    (lambda: locate_clouds(BAD, "c", 1500.0, SITE), InputError, "calibration: .* got str"),
    (lambda: locate_clouds(BAD, CAM, 1500.0, SITE), ImageShapeError, "image: expected shape"),
    (lambda: locate_clouds(CLEAR, CAM, 1500.0, SITE), NoDetectionError,
     "image: no cloud region of at least 20 px inside 75 deg zenith"),
    (lambda: cloud_top_direct(SMALL, CAM, SITE, (32, 32), 100.0), ImageShapeError, "image: image is 32x32 px"),
]


@pytest.mark.parametrize("i", range(len(CASES)))
def test_bad_input_raises_named_error(i):
    call, error, match = CASES[i]
    with pytest.raises(error, match=match):
        call()
