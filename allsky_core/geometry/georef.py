"""Geo-referencing onto the cloud-base plane (``fe2recti``), cloud location and width.

Thesis section 2.2.2, 3.1.4 and appendix D map each fisheye pixel forward to
the plane (leaving holes, and with the empirical 1.25 factor). Here the map is
built backwards: every map pixel is a point of the horizontal plane at the
cloud base; its direction from the camera is projected with the calibrated
:class:`Camera` and the image is sampled there with ``cv2.remap``, so the map
has no holes. The map is north-up (row 0 = north edge, column 0 = west edge)
with an affine transform to ENU, and pymap3d turns ENU into latitude and
longitude.

Cloud location (section 2.2.4): the centroid of the cloud's footprint on the
plane, with distance and bearing from the station (by default the far-edge
centre, see :func:`locate_clouds`); with a second station,
:func:`locate_clouds_pair` triangulates the two views' silhouette-centroid
rays (or combines the far edge with both cameras' tangent-plane bisectors). Width: eq. 2.4,
``w = sqrt((x1 - x2)^2 + (y1 - y2)^2)`` between the two points spanning the
cloud across the line of sight (the edges a person would click), and the
maximum Feret diameter of the footprint.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import threading

import cv2
import numpy as np
from scipy import ndimage

from allsky_core.errors import BelowHorizonError, ImageShapeError, InputError, NoOverlapError
from allsky_core.geometry._common import (
    DEFAULT_SEGMENTATION,
    as_camera,
    as_position,
    check_baselines,
    check_image_camera,
    check_views,
    enu_to_geodetic,
    horizontal_plane_hit,
    label_clouds_or_raise,
    mask_or_segment,
    representative_pixel,
    segmented_view,
    stations_enu,
    view_mask,
)
from allsky_core.cloudiness.pixelgeometry import pixel_solid_angles
from allsky_core.geometry.triangulate import triangulate_rays

__all__ = [
    "GeoMap",
    "georeference",
    "pixels_to_plane",
    "distance_bearing",
    "width_eq24",
    "max_feret",
    "CloudLocation",
    "locate_clouds",
    "locate_clouds_pair",
    "NoPartnerCloudError",
]


@dataclasses.dataclass(frozen=True)
class GeoMap:
    """An image resampled onto a horizontal plane, north up.

    Attributes
    ----------
    image : ndarray, shape (M, N) or (M, N, 3)
        Map; pixels outside the camera's view are 0.
    valid : ndarray of bool, shape (M, N)
        Map pixels inside the view.
    transform : ndarray of shape (2, 3)
        Affine map pixel -> ENU: ``[east, north] = T @ [col, row, 1]`` [m].
    height_m : float
        ENU up of the plane [m].
    altitude_m : float
        Altitude of the plane above sea level [m].
    m_per_px : float
        Map resolution [m/px].
    station_enu_m : ndarray of shape (3,)
        The camera's position in the ENU frame [m].
    reference : tuple of float
        Origin of the ENU frame (latitude_deg, longitude_deg, altitude_m).
    """

    image: np.ndarray
    valid: np.ndarray
    transform: np.ndarray
    height_m: float
    altitude_m: float
    m_per_px: float
    station_enu_m: np.ndarray
    reference: tuple

    @property
    def shape(self):
        return self.valid.shape

    def enu(self, cols, rows) -> np.ndarray:
        """ENU points (east, north, up) of map pixels [m]."""
        c = np.asarray(cols, float)
        r = np.asarray(rows, float)
        e = self.transform[0, 0] * c + self.transform[0, 1] * r + self.transform[0, 2]
        n = self.transform[1, 0] * c + self.transform[1, 1] * r + self.transform[1, 2]
        return np.stack([e, n, np.full_like(e, self.height_m)], axis=-1)

    def pixel(self, east_m, north_m):
        """Map pixel (col, row) of ENU east, north [px]."""
        a = self.transform[:, :2]
        t = self.transform[:, 2]
        en = np.stack([np.asarray(east_m, float), np.asarray(north_m, float)], axis=-1) - t
        cr = en @ np.linalg.inv(a).T
        return cr[..., 0], cr[..., 1]

    def latlon(self, cols, rows):
        """Latitude and longitude of map pixels [deg] (pymap3d ``enu2geodetic``)."""
        lat, lon, _ = enu_to_geodetic(self.enu(cols, rows), self.reference)
        return lat, lon

    def latlon_transform(self) -> np.ndarray:
        """Affine map pixel -> (latitude, longitude), linearised at the map centre, shape (2, 3) [deg]."""
        h, w = self.shape
        c0, r0 = (w - 1) / 2, (h - 1) / 2
        la0, lo0 = self.latlon(c0, r0)
        la1, lo1 = self.latlon(c0 + 1, r0)
        la2, lo2 = self.latlon(c0, r0 + 1)
        a = np.array([[la1 - la0, la2 - la0], [lo1 - lo0, lo2 - lo0]], float)
        t = np.array([la0, lo0], float) - a @ np.array([c0, r0])
        return np.column_stack([a, t])

    def distance_bearing(self, cols, rows):
        """Horizontal distance [m], bearing [deg, clockwise from north] and slant range [m] from the station."""
        return distance_bearing(self.enu(cols, rows), self.station_enu_m)


def distance_bearing(points_enu_m, station_enu_m=(0.0, 0.0, 0.0)):
    """Horizontal distance [m], bearing from north [deg] and slant range [m] of ENU points from a station."""
    d = np.asarray(points_enu_m, float) - np.asarray(station_enu_m, float)
    dist = np.hypot(d[..., 0], d[..., 1])
    bearing = np.mod(np.degrees(np.arctan2(d[..., 0], d[..., 1])), 360.0)
    return dist, bearing, np.linalg.norm(d, axis=-1)


def _frame(position, reference):
    """ENU origin (the camera's position unless ``reference`` is given) and the camera's ENU position [deg, deg, m; m]."""
    ref = as_position(position if reference is None else reference, "reference")
    return ref, stations_enu([position], reference=ref)[0]


def _plane_height(cloud_base_altitude_m, reference, station_enu_m):
    h = float(cloud_base_altitude_m) - as_position(reference)[2]
    if not np.isfinite(h):
        raise InputError(f"cloud_base_altitude_m: expected a finite altitude [m], got {cloud_base_altitude_m!r}")
    if h <= station_enu_m[2]:
        raise BelowHorizonError(
            f"cloud_base_altitude_m: {cloud_base_altitude_m:g} m is not above the camera "
            f"({as_position(reference)[2] + station_enu_m[2]:g} m); the plane is beyond the horizon"
        )
    return h


def pixels_to_plane(pixels, calibration, cloud_base_altitude_m: float, position, reference=None):
    """ENU points where pixels' rays meet the cloud-base plane.

    Parameters
    ----------
    pixels : array_like of shape (..., 2)
        (u, v) [px].
    calibration : Calibration or Camera
    cloud_base_altitude_m : float
        Altitude of the plane above sea level [m].
    position : position
        The camera's GPS position [deg, deg, m].
    reference : position, optional
        ENU origin; the camera's position by default.

    Raises
    ------
    BelowHorizonError
        A pixel outside the image circle or whose ray does not rise to the plane.
    """
    cam = as_camera(calibration)
    ref = position if reference is None else reference
    st = stations_enu([position], reference=ref)[0]
    h = _plane_height(cloud_base_altitude_m, ref, st)
    d, valid = cam.unproject(pixels)
    p = horizontal_plane_hit(st, d, h)
    bad = ~valid | ~np.isfinite(p[..., 0])
    if np.any(bad):
        first = np.asarray(pixels, float).reshape(-1, 2)[np.flatnonzero(bad.ravel())[0]]
        raise BelowHorizonError(
            f"pixels: {int(bad.sum())} pixel(s) (first {first.tolist()}) do not see the plane at "
            f"{cloud_base_altitude_m:g} m (outside the image circle or at or below the horizon)"
        )
    return p


def georeference(
    image,
    calibration,
    cloud_base_altitude_m: float,
    position,
    *,
    m_per_px: float | None = None,
    extent_m=None,
    max_zenith_deg: float = 75.0,
    reference=None,
    interpolation: str | None = None,
) -> GeoMap:
    """Resample an all-sky image onto the horizontal plane at the cloud base (``fe2recti``, no holes).

    Parameters
    ----------
    image : ndarray, shape (H, W), (H, W, 3) or bool mask
        The camera's image (or a mask / label image) [DN].
    calibration : Calibration or Camera
    cloud_base_altitude_m : float
        Altitude of the plane above sea level [m].
    position : position
        The camera's GPS position [deg, deg, m].
    m_per_px : float, optional
        Map resolution [m/px]; by default the camera's resolution at the
        zenith (one image pixel's footprint straight up).
    extent_m : float or (e_min, e_max, n_min, n_max), optional
        Half-width of a square map centred on the station, or explicit
        bounds in ENU [m]; by default out to ``max_zenith_deg``.
    max_zenith_deg : float
        Default extent [deg].
    reference : position, optional
        ENU origin of the map (e.g. the first station of a network); the camera's position by default.
    interpolation : str, optional
        ``"linear"`` (default for images) or ``"nearest"`` (default for bool and integer label images).

    Returns
    -------
    GeoMap

    Raises
    ------
    BelowHorizonError
        The plane is not above the camera.
    InputError
        Bad resolution or extent, or a map larger than 16 Mpx.
    """
    cam = as_camera(calibration)
    img = np.asarray(image)
    if img.ndim not in (2, 3):
        raise InputError(f"image: expected shape (H, W) or (H, W, 3), got {img.shape}")
    check_image_camera(img, cam, "image")
    ref, st = _frame(position, reference)
    h = _plane_height(cloud_base_altitude_m, ref, st)
    dh = h - st[2]
    if m_per_px is None:
        m_per_px = dh / float(cam.lens.radius(1e-3) / 1e-3)
    if not (np.isfinite(m_per_px) and m_per_px > 0):
        raise InputError(f"m_per_px: expected a positive resolution [m/px], got {m_per_px!r}")
    if extent_m is None:
        half = dh * math.tan(math.radians(max_zenith_deg))
        bounds = (st[0] - half, st[0] + half, st[1] - half, st[1] + half)
    elif np.isscalar(extent_m):
        if not extent_m > 0:
            raise InputError(f"extent_m: expected a positive half-width [m], got {extent_m!r}")
        bounds = (st[0] - extent_m, st[0] + extent_m, st[1] - extent_m, st[1] + extent_m)
    else:
        bounds = tuple(float(x) for x in extent_m)
        if len(bounds) != 4 or not (bounds[1] > bounds[0] and bounds[3] > bounds[2]):
            raise InputError(f"extent_m: expected (e_min, e_max, n_min, n_max) with max > min, got {extent_m!r}")
    e0, e1, n0, n1 = bounds
    ncol = int(math.ceil((e1 - e0) / m_per_px))
    nrow = int(math.ceil((n1 - n0) / m_per_px))
    if ncol * nrow > 16_000_000:
        raise InputError(f"m_per_px: a {ncol}x{nrow} map is too large; choose a coarser resolution or smaller extent")
    # pixel centres: column c at east e0 + (c + 0.5) m_per_px; row r at north n1 - (r + 0.5) m_per_px
    transform = np.array([[m_per_px, 0.0, e0 + 0.5 * m_per_px], [0.0, -m_per_px, n1 - 0.5 * m_per_px]])
    cols, rows = np.meshgrid(np.arange(ncol, dtype=float), np.arange(nrow, dtype=float))
    e = transform[0, 0] * cols + transform[0, 2]
    n = transform[1, 1] * rows + transform[1, 2]
    pts = np.stack([e - st[0], n - st[1], np.full_like(e, dh)], axis=-1)
    pix, valid = cam.project(pts)
    mu = np.where(valid, pix[..., 0], -1e6).astype(np.float32)
    mv = np.where(valid, pix[..., 1], -1e6).astype(np.float32)
    if interpolation is None:
        interpolation = "nearest" if (img.dtype == bool or np.issubdtype(img.dtype, np.integer) and img.dtype != np.uint8) else "linear"
    flag = {"linear": cv2.INTER_LINEAR, "nearest": cv2.INTER_NEAREST}.get(interpolation)
    if flag is None:
        raise InputError(f"interpolation: expected 'linear' or 'nearest', got {interpolation!r}")
    src = img
    if img.dtype == bool:
        src = img.astype(np.uint8)
    elif img.dtype not in (np.uint8, np.float32) :
        src = img.astype(np.float32)
    out = cv2.remap(src, mu, mv, flag, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if img.dtype == bool:
        out = out.astype(bool)
    elif out.dtype != img.dtype and np.issubdtype(img.dtype, np.integer):
        out = np.round(out).astype(img.dtype)
    out[~valid] = 0
    return GeoMap(out, valid, transform, float(h), float(h + ref[2]), float(m_per_px), st, ref)


# -- width -------------------------------------------------------------------------------------


def width_eq24(point_1, point_2) -> float:
    """Thesis eq. 2.4: ``w = sqrt((x1 - x2)^2 + (y1 - y2)^2)`` between two points spanning the cloud [m]."""
    (x1, y1), (x2, y2) = np.asarray(point_1, float)[:2], np.asarray(point_2, float)[:2]
    return float(math.hypot(x1 - x2, y1 - y2))


def max_feret(points_en_m):
    """Maximum Feret diameter of 2-D points (largest distance between two hull points).

    Returns
    -------
    diameter_m : float
    endpoints : ndarray of shape (2, 2)
    """
    p = np.asarray(points_en_m, float)
    if p.shape[0] < 2:
        return 0.0, np.repeat(p[:1], 2, axis=0) if p.size else np.zeros((2, 2))
    hull = cv2.convexHull(p.astype(np.float32)).reshape(-1, 2).astype(float)
    d = np.linalg.norm(hull[:, None] - hull[None], axis=-1)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    return float(d[i, j]), np.array([hull[i], hull[j]])


# Shape terms of the location's uncertainty. The far-edge centre assumes a footprint as long as
# it is wide and a lateral outline centred on the cloud; real cumulus are neither, and the widths
# see the bulges above the base. Chosen so that 95 % intervals cover the truth in 95 % of the 48
# clouds of ``bench/bench_geometry.py`` (4 projections x surface/volume x benchmark/validation
# clouds, plane-sweep base and far-outline altitude, sub-pixel outline): the errors there were,
# per metre of cross-track width, 0.065 rms along the line of sight (base error included),
# 0.036 rms across it, and the widths -9 % +- 7 % (eq. 2.4); the footprint centroid, pulled toward
# the station by the sides, -0.20 mean and 0.21 rms along the line of sight. Coverage there with
# these values: distance, east, north 46/48 each, eq. 2.4 width 45/48 (its sigma is relative to
# the estimate, which is low, hence 0.12), Feret width 48/48.
#: Position, 1 sigma along the line of sight, per metre of cross-track width (``centroid="far_edge"``) [-].
SHAPE_SIGMA_ALONG = 0.05
#: The same for ``centroid="footprint"`` [-].
SHAPE_SIGMA_ALONG_FOOTPRINT = 0.15
#: Position, 1 sigma across the line of sight, per metre of cross-track width [-].
SHAPE_SIGMA_ACROSS = 0.03
#: Widths, 1 sigma relative to the width [-].
SHAPE_SIGMA_WIDTH_REL = 0.12


@dataclasses.dataclass(frozen=True)
class CloudLocation:
    """Location and width of one cloud on the cloud-base plane (thesis section 2.2.4).

    Attributes
    ----------
    cloud : str
        Label ``"<station>:<k>"`` (k-th largest region of the image).
    pixel : tuple of float
        Representative pixel (u, v) in the image [px].
    centroid_enu_m : ndarray (3,)
        Footprint centroid on the plane, ENU of the reference [m].
    latitude_deg, longitude_deg : float
        Centroid [deg].
    distance_m, bearing_deg, slant_range_m : float
        From the station: horizontal distance [m], bearing [deg], slant range [m].
    zenith_deg : float
        Zenith angle of the centroid from the station [deg].
    area_m2 : float
        Footprint area on the plane [m^2].
    width_eq24_m : float
        Eq. 2.4 between the extreme footprint points across the line of sight [m].
    width_feret_m : float
        Maximum Feret diameter of the footprint [m].
    eq24_points_enu_m, feret_points_enu_m : ndarray (2, 2)
        The two points (east, north) of each width [m].
    sigma_position_m : float
        Horizontal position uncertainty from ``cloud_base_sigma_m`` (the
        plane height error scales the range) [m].
    sigma_shape_along_m, sigma_shape_across_m : float
        Shape term of the centre's uncertainty, 1 sigma along and across
        the line of sight (``SHAPE_SIGMA_ALONG`` / ``SHAPE_SIGMA_ACROSS`` x
        the cross-track width; module notes) [m]; to be combined with
        ``sigma_position_m`` and any calibration term in quadrature.
    sigma_shape_width_rel : float
        Shape term of the widths, 1 sigma relative to the width [-].
    diagnostics : dict
        ``n_map_px``, ``m_per_px``, ``cloud_base_altitude_m``.
    """

    cloud: str
    pixel: tuple
    centroid_enu_m: np.ndarray
    latitude_deg: float
    longitude_deg: float
    distance_m: float
    bearing_deg: float
    slant_range_m: float
    zenith_deg: float
    area_m2: float
    width_eq24_m: float
    width_feret_m: float
    eq24_points_enu_m: np.ndarray
    feret_points_enu_m: np.ndarray
    sigma_position_m: float
    diagnostics: dict = dataclasses.field(default_factory=dict)
    sigma_shape_along_m: float = 0.0
    sigma_shape_across_m: float = 0.0
    sigma_shape_width_rel: float = 0.0

    def records(self, station: str) -> list[dict]:
        """Records for ``estimates.json``: location (distance, bearing, lat/lon) and widths."""
        base = {"estimator": "cloud_location", "station": station, "cloud": self.cloud,
                "pixel": [float(self.pixel[0]), float(self.pixel[1])]}
        diag = {k: v for k, v in self.diagnostics.items()}
        rel = math.hypot(self.sigma_position_m / max(self.distance_m, 1e-9), self.sigma_shape_width_rel)
        radial = math.hypot(self.sigma_position_m, self.sigma_shape_along_m)
        cross = self.sigma_shape_across_m
        b = math.radians(self.bearing_deg)
        se, sn = math.hypot(radial * math.sin(b), cross * math.cos(b)), math.hypot(radial * math.cos(b), cross * math.sin(b))
        out = [
            {**base, "method": "georef_centroid", "quantity": "cloud_east_m", "estimate": float(self.centroid_enu_m[0]),
             "sigma": se, "diagnostics": diag},
            {**base, "method": "georef_centroid", "quantity": "cloud_north_m", "estimate": float(self.centroid_enu_m[1]),
             "sigma": sn, "diagnostics": diag},
            {**base, "method": "georef_centroid", "quantity": "cloud_distance_m", "estimate": self.distance_m,
             "sigma": radial, "diagnostics": diag},
            {**base, "method": "georef_centroid", "quantity": "cloud_latitude_deg", "estimate": self.latitude_deg,
             "sigma": None, "diagnostics": diag},
            {**base, "method": "georef_centroid", "quantity": "cloud_longitude_deg", "estimate": self.longitude_deg,
             "sigma": None, "diagnostics": diag},
            {**base, "estimator": "cloud_width", "method": "eq24_cross_track", "quantity": "cloud_width_m",
             "estimate": self.width_eq24_m, "sigma": self.width_eq24_m * rel, "diagnostics": diag},
            {**base, "estimator": "cloud_width", "method": "max_feret", "quantity": "cloud_width_m",
             "estimate": self.width_feret_m, "sigma": self.width_feret_m * rel, "diagnostics": diag},
        ]
        return out


def locate_clouds(
    image,
    calibration,
    cloud_base_altitude_m,
    position,
    *,
    station: str = "A",
    mask=None,
    segmentation: str = DEFAULT_SEGMENTATION,
    cloud_base_sigma_m: float = 0.0,
    reference=None,
    max_zenith_deg: float = 75.0,
    min_pixels: int = 20,
    split: str | None = None,
    map_px: int = 200,
    utc=None,
    sun_exclusion_deg: float = 20.0,
    centroid: str = "far_edge",
    outline_altitude_m=None,
) -> tuple:
    """Locate every cloud of an image on the cloud-base plane, with its widths.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3)
        sRGB image [DN].
    calibration : Calibration or Camera
    cloud_base_altitude_m : float or mapping
        Cloud-base altitude above sea level [m]: one for all clouds, or a
        mapping label -> altitude (labels ``"<station>:<k>"``; missing labels use ``"scene"``).
    position : position
        The camera's GPS position [deg, deg, m].
    station : str
        Station name for labels.
    mask : ndarray of bool, optional
        Cloud pixels; by default :func:`allsky_core.cloudiness.segment`.
    cloud_base_sigma_m : float
        Uncertainty of the cloud base, propagated to positions [m].
    reference : position, optional
        ENU origin; the camera's position by default.
    max_zenith_deg : float
        Cloud pixels beyond this zenith angle are ignored [deg].
    min_pixels : int
        Smallest cloud region [px].
    split : {{'none', 'watershed'}}, optional
        Splitting of touching cloud regions (:func:`allsky_core.geometry._common.label_clouds`);
        ``None`` uses ``DEFAULT_SPLIT`` of that module [-].
    map_px : int
        Each cloud is resampled on a map about ``map_px`` pixels across [px].
    utc : str, optional
        Time of the (first) image, ISO 8601 UTC; when given, the circumsolar
        disc of ``sun_exclusion_deg`` is removed from the cloud masks (glare
        segments as cloud but has no parallax).
    sun_exclusion_deg : float
        Radius of that disc [deg].
    centroid : str
        ``"far_edge"`` (default): the cloud's centre from its far outline and
        its width across the line of sight, ``c = far - w/2`` along the line
        of sight and the middle of the lateral extremes across it. Seen from
        below, the sides and tops of a cumulus project onto the base plane
        between the cloud and the station, so the footprint's centroid is
        pulled toward the station (10 % of the range on the rendered
        benchmark at the true base); the far outline is the base's far edge
        and the lateral outline its widest extent. Assumes a footprint as long
        as it is wide. ``"footprint"``: the centroid of the whole footprint
        (thesis section 2.2.4).
    outline_altitude_m : float or mapping, optional
        Altitude of the cloud's far outline above sea level [m] (one value or
        label -> altitude, like ``cloud_base_altitude_m``), e.g. the median
        far-outline height of the plane sweep
        (``CloudBaseEstimate.diagnostics["median_height_m"]`` + station
        altitude): the outline of a cumulus lies a few per cent above its
        flat base, and a far edge put on the base plane falls short of the
        cloud by that fraction. With ``"far_edge"`` the centre and the widths
        are placed on the plane at this altitude (the lateral outline, too,
        is the cloud's widest extent above the base); by default at the base.

    Returns
    -------
    tuple of CloudLocation
        In label order (largest region first).

    Raises
    ------
    NoDetectionError
        No cloud region.
    BelowHorizonError
        The plane is not above the camera.

    Notes
    -----
    Every location carries a shape term of its uncertainty
    (``sigma_shape_along_m``, ``sigma_shape_across_m``,
    ``sigma_shape_width_rel``; module constants ``SHAPE_SIGMA_*``): the
    far-edge model's errors on rendered cumulus, proportional to the
    cloud's cross-track width, which the cloud-base sigma does not carry.
    :meth:`CloudLocation.records` combines them with ``sigma_position_m`` in
    quadrature.
    """
    mode = centroid
    if mode not in ("far_edge", "footprint"):
        raise InputError(f"centroid: expected 'far_edge' or 'footprint', got {mode!r}")
    (cam,), (img,) = check_views((image,), (calibration,), ("image",))
    labels, n = _cloud_labels(mask, img, cam, position, "image", segmentation=segmentation,
                              max_zenith_deg=max_zenith_deg, utc=utc, sun_exclusion_deg=sun_exclusion_deg,
                              min_pixels=min_pixels, split=split)
    return _locate_labelled(labels, n, cam, cloud_base_altitude_m, position, reference, station=station,
                            cloud_base_sigma_m=cloud_base_sigma_m, map_px=map_px, mode=mode,
                            outline_altitude_m=outline_altitude_m)


def _cloud_labels(mask, img, cam, position, name, *, segmentation, max_zenith_deg, utc, sun_exclusion_deg,
                  min_pixels, split, mask_name=None):
    """Cloud regions of one view inside ``max_zenith_deg`` (:func:`locate_clouds`); ``(labels, n)``.

    With ``mask_name``, a mask whose shape differs from the image's raises :class:`ImageShapeError`.
    """
    m = mask_or_segment(mask, img, cam, segmentation, max_zenith_deg, utc, position, sun_exclusion_deg)
    if mask_name is not None and m.shape != img.shape[:2]:
        raise ImageShapeError(f"{mask_name}: expected shape {img.shape[:2]}, got {m.shape}")
    m = m & view_mask(cam, max_zenith_deg)
    return label_clouds_or_raise(m, min_pixels, name, f" inside {max_zenith_deg:g} deg zenith", split=split)


def _label_image(labels) -> np.ndarray:
    """A label image as float32 (exact below 2**24 labels), for nearest-neighbour maps of its regions.

    ``georeference(_label_image(labels), ..., interpolation="nearest").image == k`` is the map of
    ``labels == k`` without a full-frame mask per region (nearest-neighbour sampling picks the
    same image pixel for both).
    """
    lab = np.asarray(labels)
    if lab.size and int(lab.max()) >= 2 ** 24:
        raise InputError(f"labels: at most {2 ** 24 - 1} regions, got {int(lab.max())}")
    return lab.astype(np.float32)


#: Per-cloud locations :func:`_locate_labelled` keeps: the pipeline locates the same regions on
#: the same planes several times (the scene base and the clouds' own bases, split and whole
#: regions, one and two views), and a location is a function of the region's pixels, the camera,
#: the planes and the options only [-].
LOCATION_CACHE_SIZE = 512
_LOCATIONS: "collections.OrderedDict" = collections.OrderedDict()
_LOCATION_LOCK = threading.Lock()
_NO_LOCATION = object()  # the region's map is empty


def _mask_key(mask) -> tuple:
    import hashlib  # noqa: PLC0415

    m = np.ascontiguousarray(mask, bool)
    return m.shape, hashlib.blake2b(np.packbits(m).tobytes(), digest_size=16).digest()


def _cached_location(key):
    with _LOCATION_LOCK:
        hit = _LOCATIONS.get(key)
        if hit is not None:
            _LOCATIONS.move_to_end(key)
        return hit


def _keep_location(key, loc) -> None:
    with _LOCATION_LOCK:
        _LOCATIONS[key] = loc
        while len(_LOCATIONS) > LOCATION_CACHE_SIZE:
            _LOCATIONS.popitem(last=False)


def _copy_location(loc, **changes):
    """A copy of a kept location (its arrays and diagnostics too), with ``changes``."""
    arrays = {f.name: np.array(getattr(loc, f.name)) for f in dataclasses.fields(loc)
              if isinstance(getattr(loc, f.name), np.ndarray)}
    return dataclasses.replace(loc, **arrays, diagnostics=dict(loc.diagnostics), **changes)


def _locate_labelled(labels, n, cam, cloud_base_altitude_m, position, reference, *, station, cloud_base_sigma_m,
                     map_px, mode, outline_altitude_m):
    """:func:`locate_clouds` of the regions ``1..n`` of ``labels`` (``mode``: its ``centroid``)."""
    ref, st = _frame(position, reference)
    grid = cam.lens.pixel_grid()
    dirs, valid = cam.unproject(grid)
    boxes = ndimage.find_objects(labels, max_label=n)
    lab_f = _label_image(labels)
    out = []
    for k in range(1, n + 1):
        label = f"{station}:{k}"
        if isinstance(cloud_base_altitude_m, dict):
            alt = cloud_base_altitude_m.get(label, cloud_base_altitude_m.get("scene"))
            if alt is None:
                continue
        else:
            alt = cloud_base_altitude_m
        h = _plane_height(alt, ref, st)
        box = boxes[k - 1]
        sub = labels[box] == k
        oa = (outline_altitude_m.get(label, outline_altitude_m.get("scene"))
              if isinstance(outline_altitude_m, dict) else outline_altitude_m)
        key = (cam, as_position(position), ref, float(alt), None if oa is None else float(oa), int(map_px), mode,
               float(cloud_base_sigma_m), tuple((b.start, b.stop) for b in box), _mask_key(sub))
        hit = _cached_location(key)
        if hit is not None:
            if hit is not _NO_LOCATION:
                out.append(_copy_location(hit, cloud=label))
            continue
        g = horizontal_plane_hit(st, dirs[box][sub & valid[box]], h)
        g = g[np.isfinite(g[:, 0])]
        pad = 2.0
        e0, e1 = g[:, 0].min(), g[:, 0].max()
        n0, n1 = g[:, 1].min(), g[:, 1].max()
        span = max(e1 - e0, n1 - n0, 1.0)
        res = span / map_px
        gm = georeference(lab_f, cam, alt, position, m_per_px=res, reference=ref, interpolation="nearest",
                          extent_m=(e0 - pad * res * 4, e1 + pad * res * 4, n0 - pad * res * 4, n1 + pad * res * 4))
        rr, cc = np.nonzero(gm.image == k)
        if rr.size == 0:
            _keep_location(key, _NO_LOCATION)
            continue
        en = gm.enu(cc, rr)[:, :2]
        c = en.mean(axis=0)
        scale_o = 1.0  # outline plane / base plane (ranges from the station scale with the height)
        if mode == "far_edge" and np.linalg.norm(c - st[:2]) > span:
            los = (c - st[:2]) / np.linalg.norm(c - st[:2])
            acr = np.array([-los[1], los[0]])
            s_los = (en - st[:2]) @ los
            s_acr = (en - c) @ acr
            lo, hi = s_acr.min() - res / 2, s_acr.max() + res / 2
            far = s_los.max() + res / 2
            c = st[:2] + los * (far - (hi - lo) / 2) + acr * ((hi + lo) / 2)
            if outline_altitude_m is not None:
                oa_ = oa
                if oa_ is not None:
                    ho = _plane_height(float(oa_), ref, st)
                    if not ho > st[2]:
                        raise BelowHorizonError(f"outline_altitude_m: {oa_} m is not above the camera")
                    scale_o = (ho - st[2]) / (h - st[2])
                    c = st[:2] + (c - st[:2]) * scale_o
        centroid = np.array([c[0], c[1], h])
        dist, bearing, slant = distance_bearing(centroid, st)
        zen = math.degrees(math.atan2(dist, h - st[2]))
        # eq. 2.4: extremes across the line of sight
        los = (c - st[:2]) / max(np.linalg.norm(c - st[:2]), 1e-9)
        across = np.array([-los[1], los[0]]) if np.linalg.norm(c - st[:2]) > 1e-6 else np.array([1.0, 0.0])
        # widths on the outline's plane: the lateral outline, like the far one, is the cloud's
        # widest extent, above the flat base
        en_w = st[:2] + (en - st[:2]) * scale_o
        s = (en_w - c) @ across
        p1, p2 = en_w[np.argmin(s)], en_w[np.argmax(s)]
        feret, fp = max_feret(en_w)
        w_eq24 = width_eq24(p1, p2) + res * scale_o
        lat, lon, _ = enu_to_geodetic(centroid, ref)
        sig = float(cloud_base_sigma_m) * dist / max(h - st[2], 1e-9)
        k_along, k_across = SHAPE_SIGMA_ALONG if mode == "far_edge" else SHAPE_SIGMA_ALONG_FOOTPRINT, SHAPE_SIGMA_ACROSS
        out.append(CloudLocation(
            cloud=label,
            pixel=tuple(representative_pixel(labels, k, box)),
            centroid_enu_m=centroid,
            latitude_deg=float(lat),
            longitude_deg=float(lon),
            distance_m=float(dist),
            bearing_deg=float(bearing),
            slant_range_m=float(slant),
            zenith_deg=zen,
            area_m2=float(rr.size * res * res),
            width_eq24_m=w_eq24,
            width_feret_m=feret + res * scale_o,
            eq24_points_enu_m=np.array([p1, p2]),
            feret_points_enu_m=fp,
            sigma_position_m=sig,
            diagnostics={"n_map_px": int(rr.size), "m_per_px": float(res), "cloud_base_altitude_m": float(alt),
                         "centroid": mode, "outline_scale": float(scale_o)},
            sigma_shape_along_m=float(k_along * w_eq24),
            sigma_shape_across_m=float(k_across * w_eq24),
            sigma_shape_width_rel=float(SHAPE_SIGMA_WIDTH_REL),
        ))
        _keep_location(key, _copy_location(out[-1]))
    return tuple(out)


# -- two cameras -------------------------------------------------------------------------------


class NoPartnerCloudError(NoOverlapError):
    """No cloud of the first camera is seen by the second camera (their cloud masks never overlap on the base plane)."""


def _region_footprint(region, cam, rays, position, ref, st, h, map_px):
    """Map points (east, north) of an image region on the plane ``up = h`` and the map resolution [m], [m/px].

    ``region``: a :class:`_Region`; ``rays``: ``cam.unproject(cam.lens.pixel_grid())`` (directions
    and validity).
    """
    dirs, valid = rays
    box = region.box
    g = horizontal_plane_hit(st, dirs[box][region.mask & valid[box]], h)
    g = g[np.isfinite(g[:, 0])]
    if g.shape[0] == 0:
        return np.zeros((0, 2)), 1.0
    e0, e1 = g[:, 0].min(), g[:, 0].max()
    n0, n1 = g[:, 1].min(), g[:, 1].max()
    res = max(e1 - e0, n1 - n0, 1.0) / map_px
    gm = georeference(region.labels_f, cam, h + ref[2], position, m_per_px=res, reference=ref,
                      interpolation="nearest", extent_m=(e0 - 8 * res, e1 + 8 * res, n0 - 8 * res, n1 + 8 * res))
    rr, cc = np.nonzero(gm.image == region.k)
    return gm.enu(cc, rr)[:, :2], float(res)


@dataclasses.dataclass(frozen=True)
class _Region:
    """Region ``k`` of a label image: its bounding box, the region's mask inside the box, and the
    whole label image as float32 (:func:`_label_image`, for maps of the region)."""

    k: int
    box: tuple
    mask: np.ndarray
    labels_f: np.ndarray

    @classmethod
    def of(cls, labels, k: int, boxes, labels_f) -> "_Region":
        box = boxes[k - 1]
        return cls(int(k), box, labels[box] == k, labels_f)


def _tangent_bisector(points_en_m, station_en_m, res_m):
    """Bisector of the two vertical tangent planes through a station around a footprint.

    The azimuths of the extreme rays (each map cell padded by half a cell) bound the cloud
    whatever the height of the points that make them: a ray's azimuth does not change along
    the ray. Returns the unit direction of the bisector (east, north) [-].
    """
    d = np.asarray(points_en_m, float) - station_en_m
    c0 = d.mean(axis=0)
    u = c0 / max(np.linalg.norm(c0), 1e-9)
    ang = np.arctan2(u[0] * d[:, 1] - u[1] * d[:, 0], d @ u)
    pad = 0.5 * res_m / np.maximum(np.linalg.norm(d, axis=1), 1e-9)
    lo, hi = float((ang - pad).min()), float((ang + pad).max())
    am = 0.5 * (lo + hi)
    ub = np.array([u[0] * math.cos(am) - u[1] * math.sin(am), u[0] * math.sin(am) + u[1] * math.cos(am)])
    return ub


#: Pairing of a cloud in the two views (:func:`locate_clouds_pair`): the second view's region must
#: hold at least this share of the first view's footprint (projected on its base plane) [-] ...
PAIR_MIN_SHARE = 0.5
#: ... and the two footprints' areas on that plane may differ by at most this factor [-]; otherwise
#: the cloud is merged with others (or split) in one view and keeps its one-camera location.
PAIR_MAX_AREA_RATIO = 2.0

# Shape terms of the ray-triangulated centre (``centre="rays"``). The two views' silhouette
# centroids are not quite the same point of the cloud: their rays miss each other by ``2 miss``
# across the epipolar plane, and by an unseen amount within it, which moves the closest point
# along the rays by that amount over the sine of the angle between them. Chosen, with the miss,
# so that 95 % intervals cover the truth in 95 % of 132 clouds of ``bench/bench_geometry.py``
# (bench, validation and random1-4 sets; 4 projections x surface/volume, true cameras): 0.955
# along and 0.985 across there; on the 77 clouds of random5-8, held out, 0.857 and 0.922 (scored
# against the middle of the cloud's extent, with ``hyta``). With the trimmed-fraction term, against
# the plan-view centroid, intervals along and across together hold the truth for 112 of 113 surface
# and 93 of 96 volume clouds (``hyta``), and for all 114 and 115 with ``clear_sky_fit``, whose
# smaller errors these terms overstate (not re-chosen).
#: Centre along the line of sight, 1 sigma x sin(ray angle), per metre of cross-track width,
#: in quadrature with twice the rays' miss distance [-].
RAY_SIGMA_ALONG = 0.006
#: Centre across the line of sight, 1 sigma per metre of cross-track width, in quadrature with
#: the rays' miss distance [-].
RAY_SIGMA_ACROSS = 0.028
#: Views whose centroid rays are closer to parallel than this keep the tangent-plane centre [deg].
RAY_MIN_ANGLE_DEG = 2.0


def _centroid_ray(mask, box, rays, camera) -> np.ndarray:
    """Unit direction of a region's centroid on the sphere: the solid-angle-weighted mean of its rays [-].

    ``mask``: the region's pixels inside its bounding box ``box`` (a pair of slices of the image).
    """
    d, ok = rays
    sel = mask & ok[box]
    m = (d[box][sel] * pixel_solid_angles(camera)[box][sel, None]).sum(axis=0)
    return m / max(np.linalg.norm(m), 1e-12)


def _seen_by_other(mask, box, rays, station, height_m, other_camera, other_station, other_valid) -> np.ndarray:
    """The pixels of a region whose point on the plane ``up = height_m`` the other camera segments.

    ``mask``: the region's pixels in its bounding box ``box`` (a pair of slices of the image); the
    result is a mask of that box.

    A cloud cut by the other view's circumsolar disc or zenith limit is cut at different places in
    the two views; their silhouette centroids are then not the same part of the cloud.
    """
    d, ok = rays
    vi, ui = np.nonzero(mask & ok[box])
    pts = horizontal_plane_hit(station, d[box][vi, ui], height_m) - other_station
    good = np.isfinite(pts).all(axis=1)
    pix, inside = other_camera.project(np.where(good[:, None], pts, 0.0))
    h, w = other_valid.shape
    u, v = np.round(pix[:, 0]), np.round(pix[:, 1])
    inside &= good & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    keep = np.zeros(inside.shape, bool)
    keep[inside] = other_valid[v[inside].astype(int), u[inside].astype(int)]
    out = np.zeros_like(mask)
    out[vi[keep], ui[keep]] = True
    return out


def locate_clouds_pair(
    images,
    calibrations,
    cloud_base_altitude_m,
    positions,
    *,
    stations=("A", "B"),
    masks=None,
    segmentation: str = DEFAULT_SEGMENTATION,
    cloud_base_sigma_m: float = 0.0,
    reference=None,
    max_zenith_deg: float = 75.0,
    min_pixels: int = 20,
    split: str | None = None,
    map_px: int = 200,
    utc=None,
    sun_exclusion_deg: float = 20.0,
    outline_altitude_m=None,
    centre: str = "rays",
) -> tuple:
    """Locate the first camera's clouds with the help of a second camera.

    Each cloud of the first image is located by :func:`locate_clouds`
    (``centroid="far_edge"``, on ``outline_altitude_m``). The same cloud
    is found in the second image by projecting its footprint on its base
    plane into the second camera: the region holding most of it, if it
    holds at least ``PAIR_MIN_SHARE`` of it and the two footprints' areas
    on that plane agree within ``PAIR_MAX_AREA_RATIO`` (else the cloud is
    merged with others, or split, in one view, and keeps its one-camera
    location). Each
    camera then gives the two vertical planes through the station that
    touch the cloud (the azimuths of its extreme pixels: exact whatever
    the height of the points that make them, unlike the lateral extremes
    of a footprint on a plane); their bisector is a line through the
    cloud. The centre is the weighted least-squares point of three lines:
    the first camera's far-edge position along its bisector (1 sigma
    ``SHAPE_SIGMA_ALONG`` x width) and the two bisectors (1 sigma
    ``SHAPE_SIGMA_ACROSS`` x width each). With a wide angle between the
    two views (a near cloud, or one off the baseline's axis) the
    bisectors triangulate the centre; with a narrow one (distant clouds)
    the far-edge range remains and the bisectors fix the cross-track
    position. This is two-view silhouette (visual-hull) geometry reduced
    to its tangent planes (Laurentini 1994, doi:10.1109/34.273735); the
    thesis (section 2.2.4) locates clouds from one camera only.

    With ``centre="rays"`` (the default) the centre is instead the
    closest point of the two views' centroid rays (each the
    solid-angle-weighted mean direction of the cloud's pixels;
    :func:`~allsky_core.geometry.triangulate.triangulate_rays`). It needs
    neither the base height nor a model of the footprint: the far-edge
    centre errs along the line of sight with the height of the far
    outline, which lies on the cloud's bulge and not on the base plane
    (``bench/bench_geometry.py``: its along-track error is 3.2 % of the
    range on the median volume cloud, and hardly follows the base error).
    Two views' silhouette centroids are the projections of nearly the same
    point of a compact cloud (exactly so for an ellipsoid seen from far).
    On the geometry benchmark (10 cloud sets, 256 px, true cameras,
    ``clear_sky_fit`` segmentation, median |error| from the centroid of the
    cloud's plan view / range): volume clouds 3.4 % (tangent planes) ->
    1.2 % (rays), surface clouds 3.0 -> 1.3 %; on a half-ellipsoid dome the
    tangent planes are closer (0.8 against 2.0 %). The centre stays on the base plane
    (its height is the base's); the triangulated point's own height is in
    the diagnostics. Where the two rays are within ``RAY_MIN_ANGLE_DEG``
    of parallel the tangent-plane centre is kept. Where one view's
    circumsolar disc or zenith limit cuts the cloud, the two silhouettes
    are not the same part of it: both regions then keep only the pixels
    whose points on the base plane and on the plane of the triangulated
    point the other view segments too, and the rays are triangulated again.

    Parameters
    ----------
    images : sequence of two ndarray, shape (H, W, 3)
        sRGB images of the two stations at the same time [DN].
    calibrations : sequence of two Calibration or Camera
    cloud_base_altitude_m : float or mapping
        Cloud-base altitude above sea level [m], as for :func:`locate_clouds`
        (labels of the first station).
    positions : sequence of two position
        The cameras' GPS positions [deg, deg, m].
    stations : (str, str)
        Station names for labels [-].
    masks : (ndarray of bool, ndarray of bool), optional
        Cloud pixels of each image; by default segmented.
    cloud_base_sigma_m : float
        Uncertainty of the cloud base, propagated to positions [m].
    reference : position, optional
        ENU origin; the first camera's position by default.
    max_zenith_deg, min_pixels, split, map_px, utc, sun_exclusion_deg, outline_altitude_m
        As for :func:`locate_clouds` [deg, px, -, px, -, deg, m].
    centre : {'rays', 'tangent'}
        The centre from the triangulated centroid rays (default) or from the
        far-edge range and the tangent-plane bisectors [-].

    Returns
    -------
    tuple of CloudLocation
        The first station's clouds, in its label order; ``diagnostics``
        adds ``centroid`` (``"pair_rays"`` or ``"pair_tangent"``; a cloud
        without a partner keeps its one-camera location and its
        ``"far_edge"``), ``partner_cloud`` (the second station's label, None
        where the cloud has no partner),
        ``partner_area_ratio`` and ``partner_share`` (the pairing tests),
        ``view_angle_deg`` (between the two bisectors), ``one_camera_enu_m``
        and ``tangent_enu_m`` (the tangent-plane centre); with the rays also
        ``ray_angle_deg``, ``ray_miss_m``, ``ray_point_up_m`` (the
        height of the triangulated point, within the cloud) and
        ``ray_trimmed_px`` (the pixels each region gave up to the other
        view's cut).
        ``sigma_shape_along_m`` / ``sigma_shape_across_m`` are the standard
        errors of the centre along and across the line of sight: for the
        rays ``RAY_SIGMA_*`` with the miss distance (``sigma_position_m``
        is 0: the base does not enter); for the tangent planes those of the
        least-squares centre, with the two bisectors' errors correlated as
        the cosine of the angle between the views (nearly parallel views
        see the same side of the cloud, so the second one then adds little).

    Raises
    ------
    InputError
        Not two images, calibrations and positions.
    ImageShapeError
        An image that does not match its calibration.
    DegenerateGeometryError
        The two stations coincide (zero baseline).
    NoPartnerCloudError
        No cloud of the first image overlaps a cloud of the second on its base plane.
    NoDetectionError, BelowHorizonError
        As for :func:`locate_clouds`.
    """
    if len(images) != 2 or len(calibrations) != 2 or len(positions) != 2:
        raise InputError(f"images/calibrations/positions: expected two of each, got {len(images)}, "
                         f"{len(calibrations)}, {len(positions)}")
    names = tuple(stations)
    if len(names) != 2:
        raise InputError(f"stations: expected two names, got {stations!r}")
    if centre not in ("rays", "tangent"):
        raise InputError(f"centre: expected 'rays' or 'tangent', got {centre!r}")
    cams, imgs = check_views(images, calibrations, (f"images[0] ({names[0]})", f"images[1] ({names[1]})"))
    check_baselines(positions)
    ref = as_position(positions[0] if reference is None else reference, "reference")
    st = stations_enu(positions, reference=ref)
    msk = (None, None) if masks is None else masks
    if len(msk) != 2:
        raise InputError(f"masks: expected two masks or None, got {len(msk)}")
    kw = dict(segmentation=segmentation, max_zenith_deg=max_zenith_deg, utc=utc, sun_exclusion_deg=sun_exclusion_deg,
              min_pixels=min_pixels, split=split)
    lab0, n0 = _cloud_labels(msk[0], imgs[0], cams[0], positions[0], "image", mask_name="masks[0]", **kw)
    locs = _locate_labelled(lab0, n0, cams[0], cloud_base_altitude_m, positions[0], ref, station=names[0],
                            cloud_base_sigma_m=cloud_base_sigma_m, map_px=map_px, mode="far_edge",
                            outline_altitude_m=outline_altitude_m)
    lab1, _ = _cloud_labels(msk[1], imgs[1], cams[1], positions[1], f"images[1] ({names[1]})",
                            mask_name="masks[1]", **kw)
    labels = [lab0, lab1]
    boxes = [ndimage.find_objects(lab) for lab in labels]
    labels_f = [_label_image(lab) for lab in labels]
    rays = [c.unproject(c.lens.pixel_grid()) for c in cams]
    # what each view segments: a given mask is taken as it is, inside the zenith limit
    valid = [view_mask(c, max_zenith_deg) if m is not None
             else segmented_view(c, max_zenith_deg, utc, p, sun_exclusion_deg) for c, p, m in zip(cams, positions, msk)]
    out, n_pair = [], 0
    for loc in locs:
        k = int(loc.cloud.rsplit(":", 1)[1])
        h = float(loc.centroid_enu_m[2])
        region_a = _Region.of(labels[0], k, boxes[0], labels_f[0])
        ena, res_a = _region_footprint(region_a, cams[0], rays[0], positions[0], ref, st[0], h, map_px)
        partner, share = None, math.nan
        if ena.shape[0]:
            pts = np.column_stack([ena, np.full(ena.shape[0], h)]) - st[1]
            pix, ok = cams[1].project(pts)
            lb = labels[1]
            ui = np.clip(np.round(pix[ok, 0]).astype(int), 0, lb.shape[1] - 1)
            vi = np.clip(np.round(pix[ok, 1]).astype(int), 0, lb.shape[0] - 1)
            ov = np.bincount(lb[vi, ui], minlength=int(lb.max()) + 1)
            ov[0] = 0
            if ov.size > 1 and ov.max() > 0:
                partner = int(ov.argmax())
                share = float(ov[partner]) / ena.shape[0]
        region_b = None if partner is None else _Region.of(labels[1], partner, boxes[1], labels_f[1])
        enb, res_b = (None, None) if partner is None else _region_footprint(
            region_b, cams[1], rays[1], positions[1], ref, st[1], h, map_px)
        area_ratio = math.nan if partner is None else (enb.shape[0] * res_b ** 2) / (ena.shape[0] * res_a ** 2)
        if partner is not None and not (share >= PAIR_MIN_SHARE and 1 / PAIR_MAX_AREA_RATIO <= area_ratio
                                        <= PAIR_MAX_AREA_RATIO):
            partner = None  # another cloud, or this one merged with others (or split) in the second view
        if partner is None:
            out.append(dataclasses.replace(loc, diagnostics={**loc.diagnostics, "partner_cloud": None,
                                                             "partner_area_ratio": float(area_ratio),
                                                             "partner_share": float(share)}))
            continue
        ua = _tangent_bisector(ena, st[0, :2], res_a)
        ub = _tangent_bisector(enb, st[1, :2], res_b)
        va, vb = np.array([-ua[1], ua[0]]), np.array([-ub[1], ub[0]])
        c1 = np.asarray(loc.centroid_enu_m[:2], float)
        w = max(loc.width_eq24_m, 1e-6)
        s_al, s_ac = SHAPE_SIGMA_ALONG * w, SHAPE_SIGMA_ACROSS * w
        mat = np.array([ua, va, vb])
        y = np.array([ua @ c1, va @ st[0, :2], vb @ st[1, :2]])
        wt = np.array([1 / s_al ** 2, 1 / s_ac ** 2, 1 / s_ac ** 2])
        normal_inv = np.linalg.inv(mat.T @ (wt[:, None] * mat))
        c = normal_inv @ (mat.T @ (wt * y))
        # Covariance (sandwich): the two bisectors' shape errors are not independent; two
        # cameras that see the cloud from nearly the same direction see the same side of it,
        # so their errors are taken to correlate as the cosine of the angle between the views.
        rho = float(np.clip(ua @ ub, 0.0, 1.0))
        err_cov = np.diag([s_al ** 2, s_ac ** 2, s_ac ** 2])
        err_cov[1, 2] = err_cov[2, 1] = rho * s_ac ** 2
        gain = normal_inv @ (mat.T * wt)
        cov = gain @ err_cov @ gain.T
        c_tan = c
        mode, ray_diag = "pair_tangent", {}
        if centre == "rays":
            dirs = np.array([_centroid_ray(region_a.mask, region_a.box, rays[0], cams[0]),
                             _centroid_ray(region_b.mask, region_b.box, rays[1], cams[1])])
            gamma = math.acos(float(np.clip(dirs[0] @ dirs[1], -1.0, 1.0)))
            if math.degrees(gamma) >= RAY_MIN_ANGLE_DEG:
                x, miss = triangulate_rays(st, dirs[:, None, :])
                # Where a view's circumsolar disc or zenith limit cuts the cloud, both views keep
                # only the part that both segment: a pixel stays if its points on the base plane
                # and on the plane of the triangulated point both lie in the other view's segmented
                # zone (the cut may fall at the cloud's bottom or higher up).
                keep = [region_a.mask, region_b.mask]
                for height in (h, x[0, 2]):
                    keep = [keep[0] & _seen_by_other(region_a.mask, region_a.box, rays[0], st[0], height, cams[1],
                                                     st[1], valid[1]),
                            keep[1] & _seen_by_other(region_b.mask, region_b.box, rays[1], st[1], height, cams[0],
                                                     st[0], valid[0])]
                sizes = [int(region_a.mask.sum()), int(region_b.mask.sum())]
                trimmed = [n - int(k.sum()) for n, k in zip(sizes, keep)]
                if any(trimmed) and min(int(k.sum()) for k in keep) >= min_pixels:
                    dirs = np.array([_centroid_ray(keep[0], region_a.box, rays[0], cams[0]),
                                     _centroid_ray(keep[1], region_b.box, rays[1], cams[1])])
                    gamma = math.acos(float(np.clip(dirs[0] @ dirs[1], -1.0, 1.0)))
                    x, miss = triangulate_rays(st, dirs[:, None, :])
                c = x[0, :2]
                mode = "pair_rays"
                trim_frac = max(t / n for t, n in zip(trimmed, sizes))
                ray_diag = {"ray_angle_deg": math.degrees(gamma), "ray_miss_m": float(miss[0]),
                            "ray_point_up_m": float(x[0, 2]), "ray_trimmed_px": trimmed}
        centroid = np.array([c[0], c[1], h])
        dist, bearing, slant = distance_bearing(centroid, st[0])
        zen = math.degrees(math.atan2(dist, h - st[0, 2]))
        r_hat = (c - st[0, :2]) / max(np.linalg.norm(c - st[0, :2]), 1e-9)
        x_hat = np.array([-r_hat[1], r_hat[0]])
        lat, lon, _ = enu_to_geodetic(centroid, ref)
        n_pair += 1
        if mode == "pair_rays":
            m2 = 2.0 * ray_diag["ray_miss_m"]
            sig_base = 0.0
            # a trimmed centre is that of the part both views keep: the fraction f given up moves it
            # from the whole cloud's by about f / (1 - f) x half the width, in any direction
            f = min(trim_frac, 0.5)
            sig_trim = f / (1.0 - f) * 0.5 * w
            sig_al = math.hypot(math.hypot(m2, RAY_SIGMA_ALONG * w) / math.sin(gamma), sig_trim)
            sig_ac = math.hypot(0.5 * m2, RAY_SIGMA_ACROSS * w, sig_trim)
        else:
            sig_base = float(cloud_base_sigma_m) * float(dist) / max(h - st[0, 2], 1e-9)
            sig_al, sig_ac = float(math.sqrt(r_hat @ cov @ r_hat)), float(math.sqrt(x_hat @ cov @ x_hat))
        out.append(dataclasses.replace(
            loc, centroid_enu_m=centroid, latitude_deg=float(lat), longitude_deg=float(lon), distance_m=float(dist),
            bearing_deg=float(bearing), slant_range_m=float(slant), zenith_deg=zen,
            sigma_position_m=sig_base, sigma_shape_along_m=float(sig_al), sigma_shape_across_m=float(sig_ac),
            diagnostics={**loc.diagnostics, "centroid": mode, "partner_cloud": f"{names[1]}:{partner}",
                         "view_angle_deg": float(math.degrees(math.acos(float(np.clip(ua @ ub, -1.0, 1.0))))),
                         "partner_area_ratio": float(area_ratio), "partner_share": share,
                         "one_camera_enu_m": [float(c1[0]), float(c1[1])],
                         "tangent_enu_m": [float(c_tan[0]), float(c_tan[1])], **ray_diag}))
    if n_pair == 0:
        raise NoPartnerCloudError(
            f"images[1] ({names[1]}): none of the {len(locs)} cloud(s) of {names[0]} overlaps a cloud of "
            f"{names[1]} of similar area on its base plane; expected two views of the same sky")
    return tuple(out)
