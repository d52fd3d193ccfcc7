"""Per-pixel solid angles and footprints on a horizontal plane, vectorised.

A pixel (u, v) covers the square with corners (u ± 0.5, v ± 0.5) (pixel centres
at integer coordinates, ``docs/conventions.md``). Its corner directions come
from :meth:`allsky_core.Camera.unproject`. Where a corner lies outside the
image circle (edge pixels) the pixel's value falls back to the local Jacobian
of the projection at the pixel centre.

References
----------
Van Oosterom, A. and Strackee, J. (1983). The solid angle of a plane triangle.
IEEE Trans. Biomed. Eng. BME-30(2), 125-126. doi:10.1109/TBME.1983.325207
Thesis, section 2.2.5, eq. 2.6 and Appendix A lines 288-313 (footprint
quadrilaterals, shoelace formula).
"""

from __future__ import annotations

import functools

import numpy as np

from allsky_core.camera import Camera


def as_camera(calibration_or_camera) -> Camera:
    """The :class:`~allsky_core.Camera` of a Calibration (``.camera``) or a Camera itself."""
    cam = getattr(calibration_or_camera, "camera", calibration_or_camera)
    if not hasattr(cam, "unproject") or not hasattr(cam, "lens"):
        from allsky_core.errors import InputError

        raise InputError(
            f"camera: expected an allsky_core.Camera or a Calibration with .camera, got {type(cam).__name__}"
        )
    return cam


def corner_directions(camera) -> tuple[np.ndarray, np.ndarray]:
    """Unit ENU directions of the pixel corners, shape (H+1, W+1, 3), and their validity (H+1, W+1).

    The last camera's corners are kept (read-only, 50 MB at the full-size WAHRSIS pair's working
    resolution): the solid angles and the footprint areas of its pixels both start from them.
    """
    cam = as_camera(camera)
    try:
        return _corner_directions_cached(cam)
    except TypeError:  # unhashable camera-like object
        return _corner_directions(cam)


def _corner_directions(cam):
    lens = cam.lens
    v, u = np.mgrid[0 : lens.height + 1, 0 : lens.width + 1].astype(float) - 0.5
    return cam.unproject(np.stack([u, v], axis=-1))


@functools.lru_cache(maxsize=1)
def _corner_directions_cached(cam):
    d, ok = _corner_directions(cam)
    return _readonly(d), _readonly(ok)


def _triangle_solid_angle(a, b, c):
    """Solid angle of spherical triangles with unit-vector vertices a, b, c (..., 3) [sr]."""
    num = np.abs(np.einsum("...i,...i->...", a, np.cross(b, c)))
    den = 1.0 + np.einsum("...i,...i->...", a, b) + np.einsum("...i,...i->...", b, c) + np.einsum(
        "...i,...i->...", c, a
    )
    return 2.0 * np.arctan2(num, den)


def _jacobian_solid_angle(camera):
    """dΩ/dA at each pixel centre times 1 px² [sr]; from sin θ dθ dψ = (sin θ / (r g'(θ))) dA."""
    from allsky_core.lens import dradius_dtheta

    lens = as_camera(camera).lens
    grid = lens.pixel_grid()
    r = np.hypot(grid[..., 0] - lens.cx, grid[..., 1] - lens.cy)
    theta = lens.theta(r)
    g1 = dradius_dtheta(lens.projection, theta, lens.f_px, lens.k)
    with np.errstate(invalid="ignore", divide="ignore"):
        om = np.where(r > 1e-9, np.sin(theta) / (r * g1), 1.0 / g1**2)
    ok = np.isfinite(theta) & (theta <= lens.theta_max_rad + 1e-9)
    return np.where(ok, om, np.nan)


def _cached(fn):
    """Cache a per-camera map (cameras are frozen, hashable dataclasses); results are read-only."""
    cached = functools.lru_cache(maxsize=8)(lambda cam, *a: _readonly(fn(cam, *a)))

    @functools.wraps(fn)
    def wrapper(camera, *args):
        cam = as_camera(camera)
        try:
            return cached(cam, *args)
        except TypeError:  # unhashable camera-like object
            return fn(cam, *args)

    wrapper.cache_clear = cached.cache_clear
    return wrapper


def _readonly(a):
    a.setflags(write=False)
    return a


@_cached
def pixel_solid_angles(camera) -> np.ndarray:
    """Solid angle of every pixel, shape (H, W) [sr]; NaN outside the image circle.

    Each pixel is the spherical quadrilateral of its four corner directions,
    split into two triangles (Van Oosterom and Strackee 1983). Pixels with a
    corner outside the image circle use the projection's Jacobian at their centre.
    Results are cached per camera, and read-only.
    """
    d, ok = corner_directions(camera)
    a, b, c, e = d[:-1, :-1], d[:-1, 1:], d[1:, 1:], d[1:, :-1]
    with np.errstate(invalid="ignore"):
        om = _triangle_solid_angle(a, b, c) + _triangle_solid_angle(a, c, e)
    corners_ok = ok[:-1, :-1] & ok[:-1, 1:] & ok[1:, 1:] & ok[1:, :-1]
    return np.where(corners_ok, om, _jacobian_solid_angle(camera))


@_cached
def pixel_footprint_areas(camera, height_m: float) -> np.ndarray:
    """Area of every pixel's footprint on the horizontal plane ``height_m`` above the camera, (H, W) [m²].

    The four corner rays are intersected with the plane z = ``height_m`` (ENU,
    camera at the origin) and the quadrilateral's area is taken with the
    shoelace formula (thesis eq. 2.6, Appendix A lines 299-307). Pixels with a
    corner outside the image circle use dA = h² / cos³θ dΩ at their centre.
    NaN for pixels whose rays do not reach the plane (θ >= 90°) or outside the image circle.
    Results are cached per camera and height, and read-only.

    Parameters
    ----------
    camera : Camera or Calibration
        Maps pixels to ENU directions.
    height_m : float
        Height of the plane above the camera, > 0 [m].
    """
    cam = as_camera(camera)
    d, ok = corner_directions(cam)
    with np.errstate(invalid="ignore", divide="ignore"):
        up = d[..., 2]
        reach = ok & (up > 1e-9)
        s = np.where(reach, height_m / up, np.nan)
        x = d[..., 0] * s
        y = d[..., 1] * s
        x0, x1, x2, x3 = x[:-1, :-1], x[:-1, 1:], x[1:, 1:], x[1:, :-1]
        y0, y1, y2, y3 = y[:-1, :-1], y[:-1, 1:], y[1:, 1:], y[1:, :-1]
        area = 0.5 * np.abs(
            (x0 * y1 - x1 * y0) + (x1 * y2 - x2 * y1) + (x2 * y3 - x3 * y2) + (x3 * y0 - x0 * y3)
        )
    corners_ok = reach[:-1, :-1] & reach[:-1, 1:] & reach[1:, 1:] & reach[1:, :-1]
    if not corners_ok.all():
        zen, _ = cam.zenith_azimuth_maps()
        with np.errstate(invalid="ignore", divide="ignore"):
            cz = np.cos(zen)
            fallback = np.where(cz > 1e-9, _jacobian_solid_angle(cam) * height_m**2 / cz**3, np.nan)
        area = np.where(corners_ok, area, fallback)
    return area
