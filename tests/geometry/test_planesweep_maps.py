"""The batched and band-limited remap maps of the plane sweep equal plane_maps element by element."""

import numpy as np

from allsky_core.camera import Camera
from allsky_core.geometry import planesweep as ps
from allsky_core.geometry.cloudbase_two import cloud_plane_grid
from allsky_core.lens import Lens


def _camera():
    lens = Lens.from_dict({"projection": "equisolid", "f_px": 40.0, "cx": 63.2, "cy": 62.7, "width": 128,
                           "height": 128, "fov_deg": 180.0, "k": []})
    return Camera.from_dict({"lens": lens.to_dict(),
                             "mount": {"heading_deg": 196.1, "tilt_deg": 0.13, "tilt_azimuth_deg": 188.6}})


def test_plane_maps_many_equals_one_call_per_height():
    cam = _camera()
    q = np.linspace(-1.5, 0.9, 37)
    qe, qn = np.meshgrid(q, 0.8 * q[::-1])
    hs = np.geomspace(150.0, 8000.0, 11)
    station = (-2.3, 101.4, -8.0)
    many = ps.plane_maps_many(cam, station, hs, qe, qn, max_points=3000)  # several batches
    for j, h in enumerate(hs):
        one = ps.plane_maps(cam, station, h, qe, qn)
        for a, b in zip(many, one):
            np.testing.assert_array_equal(a[j], b)


def test_band_maps_equal_the_full_maps_on_the_band():
    cam = _camera()
    q = np.linspace(-1.2, 1.2, 41)
    qe, qn = np.meshgrid(q, q[::-1])
    band = np.zeros(qe.shape, bool)
    band[5:12, 3:30] = True
    full = ps.plane_maps(cam, (30.0, -80.0, 2.0), 1200.0, qe, qn)
    part = ps._plane_maps_in(cam, (30.0, -80.0, 2.0), 1200.0, qe, qn, band)
    for a, b in zip(part, full):
        np.testing.assert_array_equal(a[band], b[band])
    assert np.all(part[0][~band] == -1e6) and not part[2][~band].any()


def test_plane_grid_at_the_image_edge():
    """Region pixels on the last column and row (neighbours outside the image) still give a grid."""
    cam = _camera()
    region = np.zeros((128, 128), bool)
    region[60:70, 60:128] = True
    region[120:128, 60:70] = True
    grid = cloud_plane_grid(cam, region)
    assert grid is not None and np.isfinite(grid.step) and grid.step > 0
