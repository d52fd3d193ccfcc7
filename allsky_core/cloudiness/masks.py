"""Masks of pixels excluded from cloud-fraction statistics: horizon, sun glare, fixed obstacles.

Every mask is a bool array of shape (H, W) with ``True`` = excluded.

References
----------
Thesis, section 2.2.5 (sun glare; clouds near the horizon are seen from the
side) and Appendix A line 251 (pixels with an inclination angle of 70° or more
are blacked out).
Reda, I. and Andreas, A. (2004). Solar position algorithm for solar radiation
applications. Solar Energy 76(5), 577-589. doi:10.1016/j.solener.2003.12.003
(via :func:`pvlib.solarposition.get_solarposition`, ``method="nrel_numpy"``).
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import math
import threading
from typing import Sequence

import numpy as np
from scipy import ndimage

from allsky_core.camera import enu_from_zenith_azimuth
from allsky_core.cloudiness.errors import MaskShapeError
from allsky_core.cloudiness.pixelgeometry import as_camera
from allsky_core.cloudiness.segmentation import check_image, check_mask
from allsky_core.errors import InputError

#: The thesis's horizon cut: zenith angles above this are excluded [deg].
DEFAULT_ZENITH_MAX_DEG = 70.0


def _shape(camera):
    lens = as_camera(camera).lens
    return (lens.height, lens.width)


def horizon_mask(camera, zenith_max_deg: float = DEFAULT_ZENITH_MAX_DEG) -> np.ndarray:
    """Pixels beyond ``zenith_max_deg`` from the zenith, or outside the image circle, (H, W) bool.

    Parameters
    ----------
    camera : Camera or Calibration
        Gives the zenith-angle map (tilt and heading included).
    zenith_max_deg : float
        Largest zenith angle kept, 0 < value <= 90 [deg]. Thesis: 70.
    """
    if not (np.isfinite(zenith_max_deg) and 0.0 < zenith_max_deg <= 90.0):
        raise InputError(f"zenith_max_deg: expected 0 < value <= 90 deg, got {zenith_max_deg!r}")
    zen, _ = as_camera(camera).zenith_azimuth_maps()
    with np.errstate(invalid="ignore"):
        keep = zen <= math.radians(zenith_max_deg)
    return ~keep


def sun_position(utc, latitude_deg: float, longitude_deg: float, altitude_m: float = 0.0, *, apparent: bool = True):
    """Sun zenith angle and azimuth from NREL's SPA (pvlib) [deg].

    Parameters
    ----------
    utc : str or datetime-like
        Time, ISO 8601 UTC (``"2026-06-21T11:00:00Z"``).
    latitude_deg, longitude_deg : float
        Station position [deg].
    altitude_m : float
        Station altitude above sea level [m].
    apparent : bool
        Return the refracted (apparent) zenith angle, which is what a camera sees.

    Returns
    -------
    (float, float)
        Zenith angle and azimuth clockwise from north [deg].
    """
    import pandas as pd
    import pvlib

    try:
        t = pd.DatetimeIndex([pd.Timestamp(utc)])
    except (ValueError, TypeError) as exc:
        raise InputError(f"utc: expected an ISO 8601 UTC time, got {utc!r}") from exc
    t = t.tz_localize("UTC") if t.tz is None else t.tz_convert("UTC")
    sp = pvlib.solarposition.get_solarposition(t, latitude_deg, longitude_deg, altitude=altitude_m, method="nrel_numpy")
    zen = float(sp["apparent_zenith" if apparent else "zenith"].iloc[0])
    return zen, float(sp["azimuth"].iloc[0])


def sun_pixel(camera, sun_zenith_deg: float, sun_azimuth_deg: float):
    """Pixel (u, v) of the sun, or ``None`` when it is outside the field of view [px]."""
    cam = as_camera(camera)
    pix, ok = cam.project_zenith_azimuth(math.radians(sun_zenith_deg), math.radians(sun_azimuth_deg))
    if not bool(ok):
        return None
    u, v = (float(x) for x in pix)
    lens = cam.lens
    if not (-0.5 <= u < lens.width - 0.5 and -0.5 <= v < lens.height - 0.5):
        return None
    return (u, v)


def angular_distance_map(camera, zenith_deg: float, azimuth_deg: float) -> np.ndarray:
    """Angle between every pixel's direction and a given direction, (H, W) [rad]; NaN outside the image circle."""
    cam = as_camera(camera)
    d, ok = cam.unproject(cam.lens.pixel_grid())
    s = enu_from_zenith_azimuth(math.radians(zenith_deg), math.radians(azimuth_deg))
    with np.errstate(invalid="ignore"):
        ang = np.arccos(np.clip(d @ s, -1.0, 1.0))
    ang[~ok] = np.nan
    return ang


@dataclasses.dataclass(frozen=True)
class SunMask:
    """Sun-glare mask and how it was found.

    Attributes
    ----------
    mask : ndarray of bool, shape (H, W)
        ``True`` = excluded as glare.
    pixel : tuple of float or None
        Sun pixel (u, v) from the ephemeris and the camera [px].
    n_saturated : int
        Saturated pixels connected to the sun before growing.
    radius_deg : float
        Largest angular distance of a masked pixel from the sun [deg].
    """

    mask: np.ndarray
    pixel: tuple | None
    n_saturated: int
    radius_deg: float


def sun_glare_mask(
    image_uint8,
    camera,
    sun_zenith_deg: float,
    sun_azimuth_deg: float,
    *,
    saturation_dn: int = 250,
    core_radius_deg: float = 3.0,
    search_radius_deg: float = 25.0,
    grow_deg: float = 2.0,
) -> SunMask:
    """The saturated region around the sun, grown to cover the bloom.

    The sun's direction (ephemeris) and the camera give its pixel. Pixels with
    every channel at or above ``saturation_dn`` that are connected (8-neighbour)
    to the disc of ``core_radius_deg`` around the sun, and lie within
    ``search_radius_deg`` of it, form the glare region; it is united with that
    disc and grown by ``grow_deg`` (converted to pixels with the lens's local
    scale at the sun). Thesis section 2.2.5 names the problem; this rule is ours.

    Parameters
    ----------
    image_uint8 : ndarray of uint8, shape (H, W, 3)
        sRGB image [DN].
    camera : Camera or Calibration
        Maps the sun direction to a pixel.
    sun_zenith_deg, sun_azimuth_deg : float
        Sun position, e.g. from :func:`sun_position` [deg].
    saturation_dn : int
        Channel level counted as saturated [DN].
    core_radius_deg : float
        Disc around the sun that is always masked when the sun is in view [deg].
    search_radius_deg : float
        Saturated pixels farther than this from the sun are not glare (bright cloud edges) [deg].
    grow_deg : float
        Margin added around the glare region for the bloom [deg].
    """
    cam = as_camera(camera)
    img = check_image(image_uint8, colour=False)
    shape = _shape(cam)
    if img.shape[:2] != shape:
        raise MaskShapeError(f"image: expected shape {shape} (the camera's H, W), got {img.shape[:2]}")
    # Each cloudiness method of a frame asks for the same mask: the last few are kept, by camera,
    # the image's pixels (a digest), the sun and the parameters; every call gets its own copy.
    args = (float(sun_zenith_deg), float(sun_azimuth_deg), int(saturation_dn), float(core_radius_deg),
            float(search_radius_deg), float(grow_deg))
    try:
        key = (cam, _digest(img), args)
        hash(key)
    except TypeError:  # unhashable camera-like object
        key = None
    if key is not None:
        with _GLARE_LOCK:
            hit = _GLARE_CACHE.get(key)
            if hit is not None:
                _GLARE_CACHE.move_to_end(key)
                return dataclasses.replace(hit, mask=hit.mask.copy())
    sm = _sun_glare_mask(img, cam, sun_zenith_deg, sun_azimuth_deg, saturation_dn, core_radius_deg,
                         search_radius_deg, grow_deg, shape)
    if key is not None:
        with _GLARE_LOCK:
            _GLARE_CACHE[key] = dataclasses.replace(sm, mask=sm.mask.copy())
            while len(_GLARE_CACHE) > _GLARE_CACHE_SIZE:
                _GLARE_CACHE.popitem(last=False)
    return sm


#: Sun-glare masks kept (a pipeline run's stations, each asked once per cloudiness method).
_GLARE_CACHE_SIZE = 4
_GLARE_CACHE: collections.OrderedDict = collections.OrderedDict()
_GLARE_LOCK = threading.Lock()


def _digest(img) -> str:
    """Digest of an image's shape, dtype and pixels."""
    a = np.ascontiguousarray(img)
    h = hashlib.blake2b(digest_size=16)
    h.update(str((a.shape, a.dtype.str)).encode())
    h.update(a.data)
    return h.hexdigest()


def _sun_glare_mask(img, cam, sun_zenith_deg, sun_azimuth_deg, saturation_dn, core_radius_deg, search_radius_deg,
                    grow_deg, shape) -> SunMask:
    pix = sun_pixel(cam, sun_zenith_deg, sun_azimuth_deg)
    if pix is None:
        return SunMask(np.zeros(shape, bool), None, 0, 0.0)
    ang = angular_distance_map(cam, sun_zenith_deg, sun_azimuth_deg)
    with np.errstate(invalid="ignore"):
        core = ang <= math.radians(core_radius_deg)
        near = ang <= math.radians(search_radius_deg)
    sat = (img.min(axis=2) >= saturation_dn) & near
    labels, _ = ndimage.label(sat, structure=np.ones((3, 3), bool))
    touching = np.unique(labels[core & sat])
    glare = np.isin(labels, touching[touching > 0])
    n_sat = int(glare.sum())
    region = glare | core
    lens = cam.lens
    d_cam = enu_from_zenith_azimuth(math.radians(sun_zenith_deg), math.radians(sun_azimuth_deg)) @ cam.mount.rotation
    theta_cam = math.acos(max(-1.0, min(1.0, float(d_cam[2]))))
    px_per_rad = max(float(s) for s in lens.local_scales(theta_cam))
    grow_px = grow_deg * math.pi / 180.0 * px_per_rad
    if grow_px > 0:
        dist = ndimage.distance_transform_edt(~region)
        region = region | (dist <= grow_px)
    region &= np.isfinite(ang)
    radius = float(np.degrees(np.nanmax(np.where(region, ang, np.nan)))) if region.any() else 0.0
    return SunMask(region, pix, n_sat, radius)


def obstacle_mask(shape, *, mask_image=None, polygons: Sequence | None = None) -> np.ndarray:
    """Fixed obstacles (masts, buildings, the camera housing), (H, W) bool, ``True`` = obstacle.

    Parameters
    ----------
    shape : (int, int)
        Image shape (H, W) [px].
    mask_image : path or array_like, optional
        A user mask image of shape (H, W) (or (H, W, C)); non-zero pixels are obstacles.
    polygons : sequence of array_like of shape (N, 2), optional
        Obstacle outlines, vertices (u, v) [px], filled.
    """
    import cv2

    h, w = (int(x) for x in shape)
    out = np.zeros((h, w), bool)
    if mask_image is not None:
        if isinstance(mask_image, (str, bytes)) or hasattr(mask_image, "__fspath__"):
            from PIL import Image

            try:
                with Image.open(mask_image) as im:
                    arr = np.asarray(im.convert("L"))
            except (OSError, ValueError) as exc:
                raise InputError(f"mask_image: cannot read mask image {mask_image!s}: {exc}") from exc
        else:
            arr = np.asarray(mask_image)
        if arr.ndim == 3:
            arr = arr.any(axis=2)
        if arr.shape != (h, w):
            raise MaskShapeError(f"mask_image: expected shape {(h, w)} (H, W), got {arr.shape}")
        out |= arr.astype(bool)
    for i, poly in enumerate(polygons or ()):
        p = np.asarray(poly, float)
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3:
            raise InputError(f"polygons[{i}]: expected an array of shape (N >= 3, 2) of (u, v) vertices, got {p.shape}")
        canvas = np.zeros((h, w), np.uint8)
        shift = 4  # sub-pixel vertex precision
        pts = np.round(p * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(canvas, [pts], 1, lineType=cv2.LINE_8, shift=shift)
        out |= canvas.astype(bool)
    return out


@dataclasses.dataclass(frozen=True)
class SkyMasks:
    """The exclusion masks of one frame and the resulting valid-sky mask, each (H, W) bool.

    Attributes
    ----------
    horizon, sun, obstacles : ndarray of bool
        ``True`` = excluded for that reason.
    valid : ndarray of bool
        ``True`` = usable sky: none of the above.
    zenith_max_deg : float
        Horizon cut [deg].
    sun_pixel : tuple of float or None
        Sun pixel (u, v) [px].
    """

    horizon: np.ndarray
    sun: np.ndarray
    obstacles: np.ndarray
    valid: np.ndarray
    zenith_max_deg: float
    sun_pixel: tuple | None = None

    @property
    def counts(self) -> dict:
        """Pixels excluded per reason and kept [px]."""
        return {
            "horizon": int(self.horizon.sum()),
            "sun": int((self.sun & ~self.horizon).sum()),
            "obstacles": int((self.obstacles & ~self.horizon & ~self.sun).sum()),
            "valid": int(self.valid.sum()),
        }


def sky_masks(
    camera,
    *,
    image_uint8=None,
    zenith_max_deg: float = DEFAULT_ZENITH_MAX_DEG,
    sun_zenith_deg: float | None = None,
    sun_azimuth_deg: float | None = None,
    obstacles=None,
    sun_kwargs: dict | None = None,
) -> SkyMasks:
    """Horizon, sun-glare and obstacle masks combined into a valid-sky mask.

    Parameters
    ----------
    camera : Camera or Calibration
        Zenith-angle map and sun pixel.
    image_uint8 : ndarray of uint8, shape (H, W, 3), optional
        Needed for the sun-glare mask (saturation).
    zenith_max_deg : float
        Horizon cut [deg].
    sun_zenith_deg, sun_azimuth_deg : float, optional
        Sun position [deg]; no sun mask when omitted.
    obstacles : ndarray of bool, shape (H, W), optional
        Obstacle mask (see :func:`obstacle_mask`).
    sun_kwargs : dict, optional
        Passed to :func:`sun_glare_mask`.
    """
    cam = as_camera(camera)
    shape = _shape(cam)
    hz = horizon_mask(cam, zenith_max_deg)
    sun = np.zeros(shape, bool)
    spix = None
    if sun_zenith_deg is not None and sun_azimuth_deg is not None:
        if image_uint8 is None:
            raise InputError("image_uint8: the sun-glare mask needs the image (saturation); got None")
        sm = sun_glare_mask(image_uint8, cam, sun_zenith_deg, sun_azimuth_deg, **(sun_kwargs or {}))
        sun, spix = sm.mask, sm.pixel
    obs = np.zeros(shape, bool) if obstacles is None else check_mask(obstacles, shape, name="obstacles")
    return SkyMasks(hz, sun, obs, ~(hz | sun | obs), float(zenith_max_deg), spix)
