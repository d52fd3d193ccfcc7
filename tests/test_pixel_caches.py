"""Per-camera pixel caches: shared grid, directions, zenith maps, view and sun masks."""

from __future__ import annotations

import numpy as np
import pytest

from allsky_core.camera import Camera, Mount, clear_pixel_caches
from allsky_core.geometry._common import segmented_view, sun_exclusion, view_mask
from allsky_core.lens import Lens, pixel_grid

SITE = (53.28, -9.06, 20.0)
UTC = "2026-06-21T11:00:00Z"


def _cam(heading=0.0, cx=None, f_scale=1.0):
    lens = Lens.from_fov("equisolid", 180.0, 40.0 * f_scale, 96, 80, cx=cx)
    return Camera(lens, Mount(heading, 2.0, 30.0))


def _fresh_directions(cam):
    v, u = np.mgrid[0 : cam.lens.height, 0 : cam.lens.width].astype(float)
    return cam.unproject(np.stack([u, v], axis=-1))  # a grid of its own: never cached


def test_pixel_grid_is_shared_and_read_only():
    g = Lens.from_fov("equidistant", 180.0, 30.0, 64, 48).pixel_grid()
    assert g is pixel_grid(64, 48) and g.shape == (48, 64, 2)
    assert g[5, 7].tolist() == [7.0, 5.0]
    with pytest.raises(ValueError):
        g[0, 0, 0] = 1.0


def test_directions_cached_per_camera_and_equal_to_uncached():
    clear_pixel_caches()
    cam = _cam()
    d1, ok1 = cam.unproject(cam.lens.pixel_grid())
    d2, _ = cam.unproject(cam.lens.pixel_grid())
    assert d1 is d2 and not d1.flags.writeable
    d0, ok0 = _fresh_directions(cam)
    assert np.array_equal(ok0, ok1) and np.array_equal(np.nan_to_num(d0), np.nan_to_num(d1))


@pytest.mark.parametrize("changed", [_cam(heading=10.0), _cam(cx=50.0), _cam(f_scale=1.1)])
def test_caches_follow_the_camera(changed):
    """A camera that differs in mount or lens gets its own maps and masks, never another's."""
    clear_pixel_caches()
    cam = _cam()
    for c in (cam, changed, cam, changed):  # interleaved: each lookup must hit its own entry
        d, _ = c.unproject(c.lens.pixel_grid())
        d0, _ = _fresh_directions(c)
        assert np.array_equal(np.nan_to_num(d), np.nan_to_num(d0))
        zen, _ = c.zenith_azimuth_maps()
        assert np.array_equal(np.isfinite(zen), np.isfinite(d0[..., 0]))
        assert np.array_equal(view_mask(c, 70.0), np.isfinite(zen) & (np.degrees(zen) < 70.0))
    from allsky_core.cloudiness.masks import angular_distance_map, sun_position

    zs, az = sun_position(UTC, *SITE)
    for c in (cam, changed, cam):
        with np.errstate(invalid="ignore"):
            direct = angular_distance_map(c, zs, az) <= np.radians(20.0)
        assert np.array_equal(sun_exclusion(c, UTC, SITE, 20.0), direct)

def test_cached_masks_are_copies():
    cam = _cam()
    m = view_mask(cam, 60.0)
    ref = m.copy()
    m[:] = False  # a caller's in-place edit
    assert np.array_equal(view_mask(cam, 60.0), ref)
    s = segmented_view(cam, 60.0, UTC, SITE, 20.0)
    assert np.array_equal(view_mask(cam, 60.0), ref)  # segmented_view's &= left the cache alone
    assert np.array_equal(s, ref & ~sun_exclusion(cam, UTC, SITE, 20.0))


def test_label_clouds_cached_by_mask_content():
    from allsky_core.geometry._common import _label_clouds, _check_split, label_clouds

    rng = np.random.default_rng(1)
    m = np.zeros((60, 80), bool)
    for _ in range(6):
        r, c = rng.integers(5, 55), rng.integers(5, 75)
        m[r - 4 : r + 4, c - 5 : c + 5] = True
    a, n = label_clouds(m, 20)
    ref, n_ref = _label_clouds(m, 20, 1, _check_split(None))
    assert n == n_ref and np.array_equal(a, ref)
    a[:] = 0  # a caller's edit does not reach the cache
    b, _ = label_clouds(m.copy(), 20)
    assert np.array_equal(b, ref)
    m2 = m.copy()
    m2[:10] = False  # another mask: its own labels
    c, n2 = label_clouds(m2, 20)
    assert np.array_equal(c, _label_clouds(m2, 20, 1, _check_split(None))[0])
