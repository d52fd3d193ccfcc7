"""Ground-truth computations for a render: pixel solid angles, footprints, cloud fraction.

Everything here is vectorised numpy on the true :class:`allsky_core.Camera`.
Cloud fraction follows the thesis (section 2.2.5.1) inside a zenith-angle mask
(70 deg by default, which leaves out the cloud sides seen near the horizon):

* eq. 2.5, by pixel count: ``n_cloud / (n_cloud + n_sky)``;
* eq. 2.6, by area: every pixel is geo-referenced onto the cloud-base plane
  (its four corners bound a quadrilateral) and the cloud and sky areas are
  summed;
* by solid angle: every pixel weighted by the solid angle it subtends.
"""

from __future__ import annotations

import math

import numpy as np

from allsky_core.camera import Camera
from allsky_core.errors import InputError

#: cloud_id codes of docs/formats.md.
SKY, GROUND, OUTSIDE = 0, -1, -2

#: Zenith-angle limit of the cloud-fraction mask [deg].
ZENITH_MASK_DEG = 70.0


def pixel_corner_directions(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """ENU unit directions of the pixel corners, shape (H+1, W+1, 3), and their validity."""
    lens = camera.lens
    v, u = np.mgrid[0 : lens.height + 1, 0 : lens.width + 1].astype(float)
    corners = np.stack([u - 0.5, v - 0.5], axis=-1)
    return camera.unproject(corners)


def _triangle_solid_angle(a, b, c):
    """Solid angle of spherical triangles of unit vectors (Van Oosterom and Strackee 1983) [sr].

    Van Oosterom, A. and Strackee, J. (1983). The solid angle of a plane
    triangle. IEEE Trans. Biomed. Eng. BME-30(2), 125-126. doi:10.1109/TBME.1983.325207
    """
    num = np.abs(np.einsum("...i,...i->...", a, np.cross(b, c)))
    den = 1.0 + np.einsum("...i,...i->...", a, b) + np.einsum("...i,...i->...", b, c) + np.einsum(
        "...i,...i->...", c, a
    )
    return 2.0 * np.arctan2(num, den)


def pixel_solid_angles(camera: Camera) -> np.ndarray:
    """Solid angle subtended by every pixel, shape (H, W) [sr]; NaN where a corner is outside the circle."""
    d, valid = pixel_corner_directions(camera)
    a, b, c, e = d[:-1, :-1], d[:-1, 1:], d[1:, 1:], d[1:, :-1]
    with np.errstate(invalid="ignore"):
        omega = _triangle_solid_angle(a, b, c) + _triangle_solid_angle(a, c, e)
    ok = valid[:-1, :-1] & valid[:-1, 1:] & valid[1:, 1:] & valid[1:, :-1]
    return np.where(ok, omega, np.nan)


def pixel_plane_areas(camera: Camera, height_m: float) -> np.ndarray:
    """Footprint of every pixel on a horizontal plane ``height_m`` above the camera, shape (H, W) [m^2].

    The four corner rays are intersected with the plane and the quadrilateral's
    area is taken by the shoelace formula (thesis eq. 2.6). NaN where a corner
    does not reach the plane (at or below the horizon) or is outside the circle.
    """
    if not height_m > 0:
        raise InputError(f"height_m: expected a plane above the camera (> 0 m), got {height_m!r}")
    d, valid = pixel_corner_directions(camera)
    with np.errstate(invalid="ignore", divide="ignore"):
        up = d[..., 2]
        ok = valid & (up > 1e-9)
        t = np.where(ok, height_m / np.where(ok, up, 1.0), np.nan)
        x = d[..., 0] * t
        y = d[..., 1] * t
    x0, x1, x2, x3 = x[:-1, :-1], x[:-1, 1:], x[1:, 1:], x[1:, :-1]
    y0, y1, y2, y3 = y[:-1, :-1], y[:-1, 1:], y[1:, 1:], y[1:, :-1]
    area = 0.5 * np.abs((x0 * y1 - x1 * y0) + (x1 * y2 - x2 * y1) + (x2 * y3 - x3 * y2) + (x3 * y0 - x0 * y3))
    okq = ok[:-1, :-1] & ok[:-1, 1:] & ok[1:, 1:] & ok[1:, :-1]
    return np.where(okq, area, np.nan)


def zenith_mask(camera: Camera, max_zenith_deg: float = ZENITH_MASK_DEG) -> np.ndarray:
    """Pixels whose centre ray is within ``max_zenith_deg`` of the zenith, shape (H, W) bool."""
    zen, _ = camera.zenith_azimuth_maps()
    with np.errstate(invalid="ignore"):
        return np.isfinite(zen) & (zen <= math.radians(max_zenith_deg))


def cloud_fraction(
    cloud_id: np.ndarray,
    camera: Camera,
    plane_height_m: float = 1000.0,
    max_zenith_deg: float = ZENITH_MASK_DEG,
) -> dict:
    """True cloud fraction inside a zenith mask by pixel count, area and solid angle.

    Parameters
    ----------
    cloud_id : ndarray of shape (H, W), int
        Per-pixel truth (0 sky, -1 ground/obstacle, -2 outside, k >= 1 cloud k).
    camera : allsky_core.Camera
        The true camera.
    plane_height_m : float
        Height of the cloud-base plane above the camera, for the area weights
        (eq. 2.6); for a plane the fraction does not depend on it [m].
    max_zenith_deg : float
        Zenith-angle mask [deg].

    Returns
    -------
    dict
        ``zenith_mask_deg``, ``pixel_count`` (eq. 2.5), ``area`` (eq. 2.6),
        ``solid_angle`` [-] (None when the mask holds no sky or cloud pixel),
        and ``n_pixels`` in the mask.
    """
    cid = np.asarray(cloud_id)
    lens = camera.lens
    if cid.shape != (lens.height, lens.width):
        raise InputError(f"cloud_id: expected shape {(lens.height, lens.width)}, got {cid.shape}")
    m = zenith_mask(camera, max_zenith_deg) & (cid >= 0)
    cloud = m & (cid > 0)
    out = {"zenith_mask_deg": float(max_zenith_deg), "n_pixels": int(m.sum())}
    if not m.any():
        out.update(pixel_count=None, area=None, solid_angle=None)
        return out
    out["pixel_count"] = float(cloud.sum() / m.sum())
    for key, w in (
        ("area", pixel_plane_areas(camera, plane_height_m)),
        ("solid_angle", pixel_solid_angles(camera)),
    ):
        w = np.where(np.isfinite(w), w, 0.0)
        tot = w[m].sum()
        out[key] = float(w[cloud].sum() / tot) if tot > 0 else None
    return out


def sun_pixel(camera: Camera, sun_direction_enu) -> list[float] | None:
    """Pixel (u, v) of the sun, or None outside the field of view [px]."""
    pix, valid = camera.project(np.asarray(sun_direction_enu, float))
    if not bool(valid):
        return None
    u, v = float(pix[0]), float(pix[1])
    lens = camera.lens
    if not (-0.5 <= u <= lens.width - 0.5 and -0.5 <= v <= lens.height - 0.5):
        return None
    return [u, v]


def pixel_rays(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """ENU unit directions of every pixel centre, shape (H, W, 3), and the validity mask."""
    return camera.unproject(camera.lens.pixel_grid())
