"""Helpers shared by the geometry estimators (private).

Positions, robust statistics, grey conversion, cloud masks and cloud labels.
Frames and units follow ``docs/conventions.md``: ENU in metres at the first
station, altitude above sea level, pixel (u, v) = (column, row).
"""

from __future__ import annotations

import collections
import hashlib
import math
import threading
from typing import Mapping, Sequence

import cv2
import numpy as np
import pymap3d
from scipy import ndimage

from allsky_core.camera import Camera
from allsky_core.errors import DegenerateGeometryError, ImageShapeError, InputError, NoDetectionError

#: MAD -> standard deviation for a normal distribution.
MAD_TO_SIGMA = 1.4826

#: Cloud segmentation of the estimators when neither a mask nor a method is given: ``hyta``, which
#: needs the image only. On rendered skies the camera-aware ``clear_sky_fit`` (the harness's
#: segmentation) does better: on the geometry benchmark's volume clouds (``bench/bench_geometry.py
#: --segmentation``) it finds 120 clouds where ``hyta`` finds 108, and the two-camera position error
#: falls from 2.0 to 1.2 % of the range. It is not the default because it misreads the uniform
#: analytic skies of the geometry tests (box widths 16-19 % too wide).
DEFAULT_SEGMENTATION = "hyta"


def as_camera(calibration_or_camera) -> Camera:
    """The :class:`Camera` of a ``Calibration`` or a plain ``Camera``."""
    cam = getattr(calibration_or_camera, "camera", calibration_or_camera)
    if not isinstance(cam, Camera):
        raise InputError(
            f"calibration: expected an allsky_core Camera or a Calibration with .camera, got {type(cam).__name__}"
        )
    return cam


def as_position(position, name: str = "position") -> tuple[float, float, float]:
    """(latitude_deg, longitude_deg, altitude_m) from a mapping or a 3-sequence.

    Accepts the ``position`` object of observation.json
    (``{"latitude_deg", "longitude_deg", "altitude_m"}``) or a tuple.
    """
    if isinstance(position, Mapping):
        try:
            lat = float(position["latitude_deg"])
            lon = float(position["longitude_deg"])
            alt = float(position.get("altitude_m", 0.0))
        except KeyError as e:
            raise InputError(f"{name}: missing key {e.args[0]!r}; expected latitude_deg, longitude_deg, altitude_m") from None
    else:
        try:
            lat, lon, alt = (float(x) for x in position)
        except (TypeError, ValueError):
            raise InputError(
                f"{name}: expected (latitude_deg, longitude_deg, altitude_m) or a mapping, got {position!r}"
            ) from None
    if not (np.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise InputError(f"{name}.latitude_deg: expected -90 to 90 deg, got {lat!r}")
    if not (np.isfinite(lon) and -360.0 <= lon <= 360.0):
        raise InputError(f"{name}.longitude_deg: expected -360 to 360 deg, got {lon!r}")
    if not np.isfinite(alt):
        raise InputError(f"{name}.altitude_m: expected a finite altitude [m], got {alt!r}")
    return lat, lon, alt


def stations_enu(positions: Sequence, reference=None) -> np.ndarray:
    """ENU coordinates of station positions, in the tangent plane of ``reference``.

    Parameters
    ----------
    positions : sequence of position
        Geodetic positions (see :func:`as_position`) [deg, deg, m].
    reference : position, optional
        Origin of the ENU frame; the first station by default [deg, deg, m].

    Returns
    -------
    ndarray of shape (K, 3)
        East, north, up [m] (pymap3d ``geodetic2enu``, WGS-84).
    """
    pos = [as_position(p, f"positions[{i}]") for i, p in enumerate(positions)]
    ref = pos[0] if reference is None else as_position(reference, "reference")
    out = np.array([pymap3d.geodetic2enu(p[0], p[1], p[2], ref[0], ref[1], ref[2]) for p in pos], dtype=float)
    return out


def baseline_enu(position_a, position_b) -> np.ndarray:
    """Baseline vector from station A to station B in A's ENU frame [m].

    Raises
    ------
    DegenerateGeometryError
        If the two positions coincide (baseline below 1 mm).
    """
    b = stations_enu([position_a, position_b])[1]
    if np.linalg.norm(b) < 1e-3:
        raise DegenerateGeometryError(
            f"position_b: baseline between {as_position(position_a)} and {as_position(position_b)} "
            f"is {np.linalg.norm(b):.3g} m; expected two distinct stations"
        )
    return b


def enu_to_geodetic(enu_m, reference):
    """Latitude, longitude [deg] and altitude [m] of ENU points (pymap3d ``enu2geodetic``)."""
    ref = as_position(reference, "reference")
    e = np.asarray(enu_m, dtype=float)
    lat, lon, alt = pymap3d.enu2geodetic(e[..., 0], e[..., 1], e[..., 2], *ref)
    return np.asarray(lat), np.asarray(lon), np.asarray(alt)


def robust_location(values, weights=None):
    """Median and MAD-based standard deviation of finite values [same unit as values]."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan
    med = float(np.median(v))
    mad = float(np.median(np.abs(v - med))) * MAD_TO_SIGMA
    return med, mad


def bootstrap_sigma(values, statistic, n: int = 200, seed: int = 0) -> float:
    """Bootstrap standard error of ``statistic(values)`` [same unit as the statistic]."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size < 2:
        return math.nan
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, v.size, size=(n, v.size))
    return float(np.std([statistic(v[i]) for i in idx], ddof=1))


def check_image(image, name: str = "image") -> np.ndarray:
    """An (H, W) or (H, W, 3) uint8 or float image as a numpy array."""
    img = np.asarray(image)
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (1, 3)):
        raise ImageShapeError(f"{name}: expected shape (H, W) or (H, W, 3), got {img.shape}")
    if img.dtype != np.uint8 and not np.issubdtype(img.dtype, np.floating):
        raise ImageShapeError(f"{name}: expected uint8 or float dtype, got {img.dtype}")
    return img


def check_image_camera(image, camera, name: str) -> None:
    """Raise if an image does not have its camera's size."""
    h, w = image.shape[:2]
    if (w, h) != (camera.lens.width, camera.lens.height):
        raise ImageShapeError(
            f"{name}: image is {w}x{h} px but its calibration is for "
            f"{camera.lens.width}x{camera.lens.height} px"
        )


def to_gray_u8(image) -> np.ndarray:
    """8-bit grey image for feature detection (luma of sRGB, or scaled float)."""
    img = check_image(image)
    if img.dtype != np.uint8:
        img = np.clip(np.round(np.asarray(img, float) * 255.0), 0, 255).astype(np.uint8)
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return img.reshape(img.shape[:2])


#: Masks :func:`view_mask` and :func:`sun_exclusion` keep (one byte per pixel each) [-].
MASK_CACHE_SIZE = 16
_MASKS: "collections.OrderedDict" = collections.OrderedDict()
_MASK_LOCK = threading.Lock()


def _cached_mask(key, make) -> np.ndarray:
    """A copy of the mask cached under ``key`` (a camera by value plus parameters), made by ``make()``."""
    try:
        hash(key)
    except TypeError:  # a camera type that is not a value: nothing to share
        return make()
    with _MASK_LOCK:
        m = _MASKS.get(key)
        if m is not None:
            _MASKS.move_to_end(key)
            return m.copy()
    m = make()
    with _MASK_LOCK:
        _MASKS[key] = m
        while len(_MASKS) > MASK_CACHE_SIZE:
            _MASKS.popitem(last=False)
    return m.copy()


def _camera_key(camera):
    return getattr(camera, "camera", camera)


def view_mask(camera: Camera, max_zenith_deg: float | None = None) -> np.ndarray:
    """Pixels inside the image circle and above the horizon (or ``max_zenith_deg``).

    Kept per camera and limit (the result is a fresh copy each call)."""
    cam = _camera_key(camera)
    lim = 89.5 if max_zenith_deg is None else float(max_zenith_deg)

    def make():
        zen, _ = cam.zenith_azimuth_maps()
        with np.errstate(invalid="ignore"):
            return np.isfinite(zen) & (np.degrees(zen) < lim)

    return _cached_mask(("view", cam, lim), make)


def sun_exclusion(camera: Camera, utc, position, radius_deg: float) -> np.ndarray:
    """Pixels within ``radius_deg`` of the sun (pvlib SPA through
    :func:`allsky_core.cloudiness.masks.sun_position`): circumsolar glare is
    bright and white and segments as cloud, but has no parallax."""
    from allsky_core.cloudiness.masks import angular_distance_map, sun_position

    lat, lon, alt = as_position(position)
    cam = _camera_key(camera)

    def make():
        zen, az = sun_position(utc, lat, lon, alt)
        ang = angular_distance_map(cam, zen, az)
        with np.errstate(invalid="ignore"):
            return ang <= math.radians(radius_deg)

    return _cached_mask(("sun", cam, str(utc), float(lat), float(lon), float(alt), float(radius_deg)), make)


def cloud_mask(image, camera: Camera, method: str = DEFAULT_SEGMENTATION, max_zenith_deg: float | None = None,
               utc=None, position=None, sun_exclusion_deg: float = 20.0) -> np.ndarray:
    """Cloud pixels of an sRGB image: :func:`allsky_core.cloudiness.segment` inside the view.

    With ``utc`` and ``position`` the circumsolar disc of ``sun_exclusion_deg``
    is left out (see :func:`sun_exclusion`). A method of
    :data:`allsky_core.cloudiness.CAMERA_METHODS` (``clear_sky_fit``) is given
    the camera, and with ``utc`` and ``position`` the sun's position.
    """
    from allsky_core.cloudiness import camera_method_params, segment

    img = check_image(image)
    if img.dtype != np.uint8 or img.ndim != 3:
        raise ImageShapeError(f"image: cloud segmentation needs an (H, W, 3) uint8 sRGB image, got {img.shape} {img.dtype}")
    lat, lon, alt = as_position(position) if position is not None else (None, None, 0.0)
    params = camera_method_params(method, camera, utc, lat, lon, alt)
    valid = segmented_view(camera, max_zenith_deg, utc, position, sun_exclusion_deg)
    return segment(img, method=method, valid_mask=valid, **params)


def segmented_view(camera: Camera, max_zenith_deg: float | None = None, utc=None, position=None,
                   sun_exclusion_deg: float = 20.0) -> np.ndarray:
    """The pixels :func:`cloud_mask` segments: :func:`view_mask`, less the circumsolar disc of
    ``sun_exclusion_deg`` when ``utc`` and ``position`` are given (:func:`sun_exclusion`)."""
    valid = view_mask(camera, max_zenith_deg)
    if utc is not None and position is not None and sun_exclusion_deg > 0:
        valid &= ~sun_exclusion(camera, utc, position, sun_exclusion_deg)
    return valid


#: Cleaned masks kept by :func:`clean_mask` (the per-cloud top and location estimators clean the
#: same frame's mask once per cloud) [-].
CLEAN_MASK_CACHE_SIZE = 8
_CLEAN_CACHE: dict = {}
_CLEAN_LOCK = threading.Lock()


def clean_mask(mask, radius_px: int = 1, max_hole_px: int = 64) -> np.ndarray:
    """Remove speckle from a cloud mask: opening then closing with a disc, small holes filled.

    Only holes up to ``max_hole_px`` are filled: a ring of haze near the
    horizon must not turn the whole sky inside it into cloud. Results are kept by a digest
    of the mask (the last :data:`CLEAN_MASK_CACHE_SIZE`) and handed out as copies.
    """
    m = np.asarray(mask, bool)
    if radius_px <= 0:
        return m
    key = (m.shape, int(radius_px), int(max_hole_px),
           hashlib.blake2b(np.packbits(m).tobytes(), digest_size=16).digest())
    with _CLEAN_LOCK:
        hit = _CLEAN_CACHE.get(key)
    if hit is not None:
        return hit.copy()
    u = _clean_mask(m, radius_px, max_hole_px)
    with _CLEAN_LOCK:
        _CLEAN_CACHE[key] = u.copy()
        while len(_CLEAN_CACHE) > CLEAN_MASK_CACHE_SIZE:
            _CLEAN_CACHE.pop(next(iter(_CLEAN_CACHE)))
    return u


def _clean_mask(m, radius_px: int, max_hole_px: int) -> np.ndarray:
    st = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    u = m.astype(np.uint8)
    u = cv2.morphologyEx(u, cv2.MORPH_OPEN, st)
    u = cv2.morphologyEx(u, cv2.MORPH_CLOSE, st).astype(bool)
    holes = ndimage.binary_fill_holes(u) & ~u
    lab, n = ndimage.label(holes)
    if n:
        sizes = np.bincount(lab.ravel())
        small = sizes <= max_hole_px
        small[0] = False
        u |= small[lab]
    return u


def smooth(gray, sigma_px: float):
    """Gaussian smoothing of a grey image (suppresses pixel noise before matching) [px]."""
    g = np.asarray(gray, np.float32)
    if sigma_px <= 0:
        return g
    return cv2.GaussianBlur(g, (0, 0), sigma_px)


#: Splitting of connected cloud regions made of several clouds (see :func:`split_regions`):
#: ``"none"`` keeps each connected region as one cloud.
SPLIT_METHODS = ("none", "watershed")
DEFAULT_SPLIT = "none"
#: Neck criterion and marker height of the ``"watershed"`` split (:func:`split_regions`) [-], [px].
SPLIT_NECK_RATIO = 0.7
SPLIT_H_PX = 1.0


def _pair_saddles(parts, dist):
    """Highest distance-transform value on the border of each pair of touching parts.

    Returns a dict ``{(a, b): saddle}`` with ``a < b`` [px]: the larger of the
    two distances at the best-connected pair of 4-neighbour pixels, one in each
    part (the half-width of the neck between them).
    """
    sad = {}
    for sl_a, sl_b in (((slice(None), slice(None, -1)), (slice(None), slice(1, None))),
                       ((slice(None, -1), slice(None)), (slice(1, None), slice(None)))):
        la, lb = parts[sl_a], parts[sl_b]
        sel = (la != lb) & (la > 0) & (lb > 0)
        if not sel.any():
            continue
        a, b = la[sel], lb[sel]
        v = np.minimum(dist[sl_a][sel], dist[sl_b][sel])
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        for x, y, s in zip(lo.tolist(), hi.tolist(), v.tolist()):
            if s > sad.get((x, y), -1.0):
                sad[(x, y)] = s
    return sad


def distance_to_clear(region) -> np.ndarray:
    """Euclidean distance of each pixel of ``region`` to the nearest pixel outside it (or outside the
    array), 0 outside [px]: :func:`scipy.ndimage.distance_transform_edt`, exact (the square root of
    an integer squared distance, float64) and the same on every call.

    OpenCV's ``distanceTransform(DIST_L2, DIST_MASK_PRECISE)`` was used here before: float32, and
    not repeatable: on a 70 x 79 px region of the WAHRSIS pair 1 call in 200 returned 9 pixels 1 ulp
    (5e-7 px) apart from the others, in one thread or several, and the watershed below breaks its
    ties on those values, so the cut of a cloud and every location and width made from it changed
    from run to run.
    """
    pad = np.pad(np.asarray(region, bool), 1)
    return ndimage.distance_transform_edt(pad)[1:-1, 1:-1]


def split_regions(region, min_pixels: int = 20, neck_ratio: float = 0.7, h_px: float = 1.0):
    """Split one connected cloud region at its necks (distance-transform watershed).

    Touching cumuli in an all-sky image form one connected region of the cloud
    mask joined by a narrow neck. The Euclidean distance to the clear sky has
    one maximum per cloud body; markers are its h-maxima (Soille 2003,
    *Morphological Image Analysis*, section 6.3.4: maxima standing at least
    ``h_px`` above their surroundings), the region is cut along the watershed
    of the negated distance (Beucher & Meyer 1993, the classical
    marker-controlled watershed for touching blobs), and pairs of parts are
    merged back, best-connected first, while the neck between them is wider
    than ``neck_ratio`` times the smaller part's inscribed radius or a part is
    smaller than ``min_pixels``. The neck criterion keeps one lumpy cumulus
    whole: its lobes are joined by necks nearly as wide as the lobes.

    Parameters
    ----------
    region : ndarray of bool, shape (H, W)
        One connected region [-].
    min_pixels : int
        Smallest part kept on its own [px].
    neck_ratio : float
        Largest neck half-width, as a fraction of the smaller part's largest
        inscribed radius, at which two parts stay apart [-].
    h_px : float
        Height of a distance maximum above its saddle to make a marker [px].

    Returns
    -------
    parts : ndarray of int32, shape (H, W)
        0 outside the region, 1..m for the parts.
    m : int
        Number of parts (1 when the region is not split).
    """
    from skimage.morphology import h_maxima
    from skimage.segmentation import watershed

    r = np.asarray(region, bool)
    one = r.astype(np.int32)
    if r.sum() < 2 * min_pixels:
        return one, 1
    dist = distance_to_clear(r)
    # h-maxima on a fixed-point copy of the distance (skimage works on integers exactly)
    scale = 16.0
    q = np.round(dist * scale).astype(np.int32)
    peaks = h_maxima(q, max(1, int(round(h_px * scale)))).astype(bool) & r
    markers, nm = ndimage.label(peaks, structure=np.ones((3, 3)))
    if nm < 2:
        return one, 1
    parts = watershed(-dist, markers, mask=r, connectivity=2).astype(np.int32)
    peak = ndimage.maximum(dist, parts, index=np.arange(nm + 1))
    size = np.bincount(parts.ravel(), minlength=nm + 1).astype(float)
    peak = np.asarray(peak, float)
    alive = set(range(1, nm + 1))
    while len(alive) > 1:
        sad = _pair_saddles(parts, dist)
        best, best_key = -np.inf, None
        for (a, b), s in sad.items():
            small = min(peak[a], peak[b])
            tiny = min(size[a], size[b]) < min_pixels
            score = np.inf if tiny else s / max(small, 1e-6)
            if score > best:
                best, best_key = score, (a, b)
        if best_key is None or best < neck_ratio:
            break
        a, b = best_key
        parts[parts == b] = a
        peak[a] = max(peak[a], peak[b])
        size[a] += size[b]
        alive.discard(b)
    if len(alive) == 1:
        return one, 1
    ids = sorted(alive)
    remap = np.zeros(nm + 1, np.int32)
    remap[ids] = np.arange(1, len(ids) + 1)
    return remap[parts], len(ids)


def _check_split(split) -> str:
    s = DEFAULT_SPLIT if split is None else split
    if s not in SPLIT_METHODS:
        raise InputError(f"split: expected one of {', '.join(SPLIT_METHODS)}, got {split!r}")
    return s


def _split_all(lab, n, min_pixels):
    """:func:`split_regions` applied to every region of a label image (in its bounding box)."""
    out = np.zeros_like(lab, dtype=np.int32)
    nxt = 0
    for k, sl in enumerate(ndimage.find_objects(lab), start=1):
        if sl is None:
            continue
        reg = lab[sl] == k
        parts, m = split_regions(reg, min_pixels, SPLIT_NECK_RATIO, SPLIT_H_PX)
        view = out[sl]
        view[parts > 0] = parts[parts > 0] + nxt
        nxt += m
    return out, nxt


def label_clouds(mask, min_pixels: int = 20, clean_radius_px: int = 1, split: str | None = None):
    """Connected cloud regions (8-connectivity) of at least ``min_pixels`` pixels.

    The mask is first cleaned by :func:`clean_mask` (``clean_radius_px``).
    With ``split="watershed"`` each region is cut at its necks into the
    clouds it is made of (:func:`split_regions`); ``split=None`` uses
    :data:`DEFAULT_SPLIT`.

    Returns
    -------
    labels : ndarray of int32, shape (H, W)
        0 outside clouds, 1..n for the regions, ordered by decreasing size.
    n : int
        Number of regions.
    """
    method = _check_split(split)
    m = np.asarray(mask, bool)
    key = ("labels", m.shape, _mask_digest(m), int(min_pixels), int(clean_radius_px), method)
    with _MASK_LOCK:
        hit = _LABELS.get(key)
        if hit is not None:
            _LABELS.move_to_end(key)
            return hit[0].copy(), hit[1]
    lab, n = _label_clouds(m, min_pixels, clean_radius_px, method)
    with _MASK_LOCK:
        _LABELS[key] = (lab.copy(), n)
        while len(_LABELS) > LABEL_CACHE_SIZE:
            _LABELS.popitem(last=False)
    return lab, n


#: Labelled masks :func:`label_clouds` keeps: the stages of a pipeline run label the same masks
#: again (location, width, top) [-].
LABEL_CACHE_SIZE = 8
_LABELS: "collections.OrderedDict" = collections.OrderedDict()


def _mask_digest(m: np.ndarray) -> str:
    import hashlib  # noqa: PLC0415

    return hashlib.blake2b(np.packbits(m, axis=None).tobytes(), digest_size=16).hexdigest()


def _label_clouds(mask, min_pixels, clean_radius_px, method):
    lab, n = ndimage.label(clean_mask(mask, clean_radius_px), structure=np.ones((3, 3)))
    if n and method == "watershed":
        lab, n = _split_all(lab, n, min_pixels)
    if n == 0:
        return lab.astype(np.int32), 0
    sizes = np.bincount(lab.ravel())[1:]
    order = np.argsort(-sizes)
    keep = order[sizes[order] >= min_pixels]
    remap = np.zeros(n + 1, np.int32)
    remap[keep + 1] = np.arange(1, keep.size + 1)
    return remap[lab], int(keep.size)


def representative_pixel(labels, k: int, box=None):
    """A pixel (u, v) inside region ``k`` near its centroid [px].

    ``box``: the region's bounding box (``ndimage.find_objects(labels)[k - 1]``), which spares a
    pass over the whole image; the result is the same.
    """
    if box is None:
        vv, uu = np.nonzero(labels == k)
    else:
        vv, uu = np.nonzero(labels[box] == k)
        vv += box[0].start
        uu += box[1].start
    cu, cv = uu.mean(), vv.mean()
    i = int(np.argmin((uu - cu) ** 2 + (vv - cv) ** 2))
    return [float(uu[i]), float(vv[i])]


def horizontal_plane_hit(origins_enu_m, directions, height_enu_m):
    """Intersection of rays with the horizontal plane ``up = height_enu_m`` [m].

    Rays that do not go up towards the plane give NaN.
    """
    o = np.asarray(origins_enu_m, float)
    d = np.asarray(directions, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (height_enu_m - o[..., 2]) / d[..., 2]
        p = o + t[..., None] * d
    bad = ~(t > 0) | ~np.isfinite(t)
    p[bad] = np.nan
    return p


# -- input checks shared by the estimators ---------------------------------------------------------


def check_views(images, calibrations, names):
    """Cameras and checked images of one or more stations.

    All calibrations are converted first (:func:`as_camera`), then all images
    checked (:func:`check_image`), then each image against its camera
    (:func:`check_image_camera`); ``names`` label the images in the errors.

    Returns
    -------
    cameras : list of Camera
    images : list of ndarray
    """
    cams = [as_camera(c) for c in calibrations]
    imgs = [check_image(im, name) for im, name in zip(images, names)]
    for im, cam, name in zip(imgs, cams, names):
        check_image_camera(im, cam, name)
    return cams, imgs


def check_station_lists(images, calibrations, positions) -> int:
    """Number of stations; raises if images, calibrations and positions differ in length."""
    n = len(images)
    if not (n == len(calibrations) == len(positions)):
        raise InputError(
            f"images/calibrations/positions: expected equal lengths, got {n}, {len(calibrations)}, {len(positions)}"
        )
    return n


def station_names(stations, n: int) -> list:
    """The given station names, or ``A, B, C, ...`` for ``n`` stations."""
    return list(stations) if stations is not None else [chr(ord("A") + i) for i in range(n)]


def check_baselines(positions) -> None:
    """Raise :class:`DegenerateGeometryError` if a station coincides with the first (see :func:`baseline_enu`)."""
    for i in range(1, len(positions)):
        baseline_enu(positions[0], positions[i])


def mask_or_segment(mask, image, camera: Camera, segmentation: str, max_zenith_deg, utc, position,
                    sun_exclusion_deg: float) -> np.ndarray:
    """The given cloud mask as bool, or :func:`cloud_mask` of the image when ``mask`` is None."""
    if mask is None:
        return cloud_mask(image, camera, segmentation, max_zenith_deg, utc, position, sun_exclusion_deg)
    return np.asarray(mask, bool)


def label_clouds_or_raise(mask, min_pixels: int, name: str, detail: str = "", split: str | None = None):
    """:func:`label_clouds`, raising :class:`NoDetectionError` when no region is large enough.

    The message is ``"{name}: no cloud region of at least {min_pixels} px{detail}"``.
    ``split`` as in :func:`label_clouds`.
    """
    labels, n = label_clouds(mask, min_pixels, split=split)
    if n == 0:
        raise NoDetectionError(f"{name}: no cloud region of at least {min_pixels} px{detail}")
    return labels, n


def labels_at(labels, pixels, camera: Camera) -> np.ndarray:
    """Region label at each pixel (u, v), rounded to the nearest pixel and clipped to the camera's image [px]."""
    p = np.asarray(pixels)
    ui = np.clip(np.round(p[:, 0]).astype(int), 0, camera.lens.width - 1)
    vi = np.clip(np.round(p[:, 1]).astype(int), 0, camera.lens.height - 1)
    return labels[vi, ui]


def soft_cloud_mask(image, mask, band_px: int = 2) -> np.ndarray:
    """Grey-level (sub-pixel) version of a binary cloud mask, in [0, 1] [-].

    Inside a band of ``band_px`` pixels around the mask's outline the value
    is a linear ramp of the normalised blue-red ratio NBRR = (B - R)/(B + R)
    (Li et al. 2011, doi:10.1175/JTECH-D-11-00009.1) between its median on
    the cloud side of the outline (1) and on the clear side (0): a pixel
    partly covered by cloud has an NBRR in between (not linear in the
    cover, but monotonic, and the same in every view), so the soft mask
    moves continuously with the outline, where the binary mask moves in
    whole pixels. (The blue-red difference B - R, linear in the cover,
    did worse on the rendered benchmark: NBRR is insensitive to the
    brightness of the shaded base.) Away from the outline the
    binary mask is kept. When the two sides do not differ in NBRR (no
    contrast) the binary mask is returned as float.

    Parameters
    ----------
    image : ndarray of uint8, shape (H, W, 3)
        sRGB image [DN].
    mask : ndarray of bool, shape (H, W)
        Binary cloud mask of that image.
    band_px : int
        Half-width of the band around the outline [px].
    """
    m = np.asarray(mask, bool)
    out = m.astype(np.float32)
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] < 3 or img.shape[:2] != m.shape or not m.any():
        return out
    f = img.astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        nbrr = (f[..., 2] - f[..., 0]) / (f[..., 2] + f[..., 0])
    k = np.ones((3, 3), np.uint8)
    u8 = m.astype(np.uint8)
    e1, d1 = cv2.erode(u8, k), cv2.dilate(u8, k)
    inner = e1.astype(bool) & ~cv2.erode(e1, k).astype(bool)   # cloud pixels one pixel inside the outline
    outer = ~d1.astype(bool) & cv2.dilate(d1, k).astype(bool)  # clear pixels one pixel outside it
    a, b = nbrr[inner & np.isfinite(nbrr)], nbrr[outer & np.isfinite(nbrr)]
    if a.size < 4 or b.size < 4:
        return out
    lo, hi = float(np.median(a)), float(np.median(b))  # cloud: low NBRR; clear: high
    if not hi - lo > 1e-3:
        return out
    kb = np.ones((2 * band_px + 1, 2 * band_px + 1), np.uint8)
    band = cv2.dilate(u8, kb).astype(bool) & ~cv2.erode(u8, kb).astype(bool)
    ramp = np.clip((hi - nbrr) / (hi - lo), 0.0, 1.0)
    ok = band & np.isfinite(ramp)
    out[ok] = ramp[ok]
    return out
