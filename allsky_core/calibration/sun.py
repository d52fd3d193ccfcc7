"""The sun as a calibration target: SPA directions, robust centroids, sun-track fits.

The sun's direction at a known UTC time and site comes from the NREL Solar
Position Algorithm (Reda and Andreas 2004) as implemented in pvlib. Its pixel is
the centroid of the saturated core of the (bloomed) sun blob. A sequence of N
such frames is a sun track: N points of known direction for
:func:`allsky_core.calibration.model.select_projection`, which then yields
the projection, principal point, scale, heading and tilt together (cf. Urquhart
et al. 2016). A single frame gives the heading once the lens is known
(:func:`heading_from_sun`), replacing the thesis's digital compass (+-1 deg,
thesis section 1.4 and section 3.1).

References
----------
Reda, I. and Andreas, A. (2004). Solar position algorithm for solar radiation
applications. Solar Energy 76(5), 577-589. doi:10.1016/j.solener.2003.12.003
Urquhart, B., Kurtz, B. and Kleissl, J. (2016). Sky camera geometric calibration
using solar observations. Atmos. Meas. Tech. 9, 4279-4294.
doi:10.5194/amt-9-4279-2016
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import ndimage

from allsky_core.camera import Camera, enu_from_zenith_azimuth, zenith_azimuth_from_enu
from allsky_core.errors import ImageShapeError, InputError, NoDetectionError


def sun_zenith_azimuth(utc, latitude_deg: float, longitude_deg: float, altitude_m: float = 0.0,
                       apparent: bool = True):
    """Sun zenith angle and azimuth from the NREL SPA (pvlib).

    Parameters
    ----------
    utc : str or sequence of str
        Times, ISO 8601 UTC (``2026-06-21T10:30:00Z``).
    latitude_deg, longitude_deg : float
        Site [deg] (WGS-84, east positive).
    altitude_m : float
        Site altitude above sea level [m].
    apparent : bool
        Refraction-corrected (apparent) zenith angle, what a camera sees; otherwise geometric [-].

    Returns
    -------
    zenith_deg, azimuth_deg : ndarray
        Zenith angle and azimuth clockwise from north [deg].
    """
    import pandas as pd
    import pvlib

    single = isinstance(utc, str)
    times = [utc] if single else list(utc)
    try:
        idx = pd.DatetimeIndex([pd.Timestamp(t) for t in times])
    except (ValueError, TypeError) as exc:
        raise InputError(f"utc: expected ISO 8601 UTC times, got {times!r}") from exc
    idx = idx.tz_localize("UTC") if idx.tz is None else idx.tz_convert("UTC")
    sp = pvlib.solarposition.spa_python(idx, latitude_deg, longitude_deg, altitude=altitude_m)
    zen = sp["apparent_zenith" if apparent else "zenith"].to_numpy(float)
    az = sp["azimuth"].to_numpy(float)
    if single:
        return float(zen[0]), float(az[0])
    return zen, az


def sun_direction_enu(utc, latitude_deg: float, longitude_deg: float, altitude_m: float = 0.0,
                      apparent: bool = True) -> np.ndarray:
    """Unit ENU vector(s) towards the sun (see :func:`sun_zenith_azimuth`) [-]."""
    zen, az = sun_zenith_azimuth(utc, latitude_deg, longitude_deg, altitude_m, apparent)
    return enu_from_zenith_azimuth(np.radians(zen), np.radians(az))


@dataclasses.dataclass(frozen=True)
class SunDetection:
    """A detected sun in one image.

    Attributes
    ----------
    pixel : ndarray of shape (2,)
        Centroid (u, v) of the saturated blob, averaged over the R, G, B channels [px].
    sigma_px : float
        Standard error of each centroid coordinate: a sun smaller than a pixel
        saturates whole pixels, so its centroid is quantised; modelled as the
        larger of a uniform +-0.5 px error spread over the sun's width in pixels
        and the outline-quantisation error of the blob [px].
    area_px : int
        Pixels in the saturated core [px^2].
    roundness : float
        Core area over the area of the circle through its farthest pixel, 1 for a disk [-].
    extent_px : float
        The saturated region's rms distance from its centroid along each axis (its radius of
        gyration over sqrt 2): where in a region that is not the sun's own disc the sun lies [px].
    axes_px : tuple of float
        Major and minor axis of the saturated core, ``4 sqrt(lambda)`` of the eigenvalues of its
        second moments (a disc's diameter) [px].
    """

    pixel: np.ndarray
    sigma_px: float
    area_px: int
    roundness: float
    extent_px: float = 0.0
    axes_px: tuple = (0.0, 0.0)


def check_image(image, name: str = "image", shape=None) -> np.ndarray:
    """Validate an 8-bit RGB image of shape (H, W, 3) (and, optionally, its (H, W))."""
    if not isinstance(image, np.ndarray):
        raise ImageShapeError(f"{name}: expected a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ImageShapeError(f"{name}: expected dtype uint8, got {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ImageShapeError(f"{name}: expected shape (H, W, 3), got {image.shape}")
    if shape is not None and tuple(image.shape[:2]) != tuple(shape):
        raise ImageShapeError(f"{name}: expected (H, W) = {tuple(shape)} from the lens spec, got {image.shape[:2]}")
    return image


@dataclasses.dataclass(frozen=True)
class SunCandidate:
    """A saturated blob that may be the sun (see :func:`sun_candidates`).

    Attributes
    ----------
    pixel : ndarray of shape (2,)
        Centroid (u, v) of the blob (channel-averaged, as :class:`SunDetection`) [px].
    sigma_px : float
        Standard error of each centroid coordinate (as :class:`SunDetection`) [px].
    area_px : int
        Pixels in the blob saturated in all three channels [px^2].
    roundness : float
        Area over the area of the circle through its farthest pixel [-].
    rejected : str
        Why it cannot be the sun ("" when it passed the shape checks).
    extent_px : float
        Rms distance of the blob's pixels from its centroid along each axis (as :class:`SunDetection`) [px].
    axes_px : tuple of float
        Major and minor axis of the blob (as :class:`SunDetection`) [px].
    """

    pixel: np.ndarray
    sigma_px: float
    area_px: int
    roundness: float
    rejected: str
    extent_px: float = 0.0
    axes_px: tuple = (0.0, 0.0)


def _deep_centre(region) -> tuple:
    """Centre (row, col) of the deepest part of a binary region: its pixels at least 0.8 times the
    largest distance to the region's edge, averaged [px]."""
    dt = ndimage.distance_transform_edt(np.pad(region, 1))[1:-1, 1:-1]
    rr, cc = np.nonzero(dt >= 0.8 * float(dt.max()))
    return float(rr.mean()), float(cc.mean()), float(dt.max())


#: Largest share of saturated pixels about a sun core, outside it, within its clear ring, as a fraction
#: of the core's own area [-] (:func:`sun_candidates`).
MAX_RING_SATURATED_FRACTION = 0.1


def _ring_saturated(sat, blob, ring_px: float) -> int:
    """Saturated pixels of ``sat`` outside ``blob`` within ``ring_px`` of the blob's edge [px]."""
    dist = ndimage.distance_transform_edt(~blob)
    return int(np.count_nonzero(sat & ~blob & (dist <= ring_px)))


#: Azimuth sectors of the circle on which :func:`ring_asymmetry` reads the brightness about a core [-].
RING_SECTORS = 16
#: Samples per sector [-].
RING_SAMPLES_PER_SECTOR = 5
#: Smallest share of the sectors that must lie inside ``valid_mask`` for :func:`ring_asymmetry` to give a
#: verdict [-]: a core near the rim has black beyond it on one side, which says nothing of the sky.
RING_MIN_VALID_SHARE = 0.75


def ring_asymmetry(image_uint8, pixel_uv, radius_px: float, valid_mask=None) -> float:
    """Lopsidedness of the brightness on a circle about a pixel [-]: (largest - smallest) over the
    mean of the mean RGB level in :data:`RING_SECTORS` azimuth sectors of the circle of radius
    ``radius_px`` (bilinear samples; samples outside ``valid_mask`` are dropped). NaN where fewer
    than :data:`RING_MIN_VALID_SHARE` of the sectors hold a valid sample.

    The sun in clear sky sits at the peak of its circumsolar aureole, which falls off alike in
    every direction; a saturated patch of a sunlit cloud over a hidden sun has cloud on one side
    of it and sky on the other (see :func:`sun_candidates`).
    """
    img = np.asarray(image_uint8)
    h, w = img.shape[:2]
    u0, v0 = float(pixel_uv[0]), float(pixel_uv[1])
    m = int(math.ceil(radius_px)) + 2
    r0, r1 = max(int(math.floor(v0)) - m, 0), min(int(math.floor(v0)) + m + 1, h)
    c0, c1 = max(int(math.floor(u0)) - m, 0), min(int(math.floor(u0)) + m + 1, w)
    if r1 - r0 < 2 or c1 - c0 < 2:
        return float("nan")
    lum = img[r0:r1, c0:c1].astype(np.float32).mean(axis=2)
    n = RING_SECTORS * RING_SAMPLES_PER_SECTOR
    a = 2.0 * math.pi * (np.arange(n) + 0.5) / n
    uu, vv = u0 + radius_px * np.cos(a), v0 + radius_px * np.sin(a)
    inside = (uu >= 0) & (uu <= w - 1) & (vv >= 0) & (vv <= h - 1)
    if valid_mask is not None:
        vm = np.asarray(valid_mask, bool)
        iu = np.clip(np.rint(uu).astype(int), 0, w - 1)
        iv = np.clip(np.rint(vv).astype(int), 0, h - 1)
        inside &= vm[iv, iu]
    vals = ndimage.map_coordinates(lum, [vv - r0, uu - c0], order=1, mode="nearest")
    vals = np.where(inside, vals, np.nan).reshape(RING_SECTORS, RING_SAMPLES_PER_SECTOR)
    ok = inside.reshape(RING_SECTORS, RING_SAMPLES_PER_SECTOR).any(axis=1)
    if ok.sum() < RING_MIN_VALID_SHARE * RING_SECTORS:
        return float("nan")
    sec = np.nanmean(vals[ok], axis=1)
    mean = float(sec.mean())
    return float((sec.max() - sec.min()) / max(mean, 1.0))


def sun_candidates(image_uint8, *, saturation_level: int = 250, valid_mask=None, max_area_fraction: float = 0.01,
                   min_roundness: float = 0.35, min_area_px: int = 1, sun_width_px: float = 1.0,
                   circumsolar_area_px: float | None = None, clear_ring_px: float | None = None,
                   max_ring_fraction: float = MAX_RING_SATURATED_FRACTION,
                   core_min_roundness: float | None = None, disc_axis_ratio=None,
                   max_ring_asymmetry: float | None = None) -> list:
    """Every saturated blob of an image, with its centroid and the shape checks it failed.

    The checks are those of :func:`detect_sun`: a sun core is saturated in all
    three channels, compact (at most ``max_area_fraction`` of the image, at least
    ``min_area_px``: a sun that saturates blooms over several pixels, while a single
    saturated pixel is as likely a bright cloud edge or render noise) and round.
    With ``clear_ring_px``, it also stands alone: a sun seen through clear sky has its
    circumsolar sky about it, while where a cloud hides the sun, the cloud's sunlit edge
    saturates in many specks, one of which can pass the shape checks (on the integrity
    study's seeds 1001-1200 at 128 px, 15 of 163 sun headings came from such a speck, 2-6.5 px
    from the true sun, 3-13 deg of heading off with sigmas of about 1 deg). Saturated pixels
    outside the blob within ``clear_ring_px`` of its edge must be fewer than
    ``max_ring_fraction`` times its area: 0 for every true sun on those seeds (148 of them), at
    least 0.2 for every speck (37) and at least 0.4 for the 15 that the SPA zenith check let
    through; on the WAHRSIS frames (glare specks by the core) 0.002-0.04. The bound, 0.1, lies
    between the real frames' 0.04 and the specks' 0.2.

    Parameters
    ----------
    image_uint8 : ndarray of shape (H, W, 3), uint8
        sRGB image.
    saturation_level : int
        Level in every channel counted as saturated [DN].
    valid_mask : ndarray of bool, shape (H, W), optional
        Pixels that may hold the sun.
    max_area_fraction : float
        Largest blob area, as a fraction of the image [-].
    min_roundness : float
        Smallest accepted roundness [-].
    min_area_px : int
        Smallest accepted blob area [px^2].
    sun_width_px : float
        Quantisation scale of the saturated source region (see :func:`detect_sun`) [px].
    circumsolar_area_px : float, optional
        Blobs larger than this are the sun bloomed into a saturated circumsolar region (see
        :func:`detect_sun`); None: every blob is a core [px^2].
    clear_ring_px : float, optional
        Width of the ring about a blob that must be nearly free of other saturated pixels (see
        above); None: no such check [px].
    max_ring_fraction : float
        Most saturated pixels in that ring, as a fraction of the blob's area [-].
    core_min_roundness : float, optional
        Smallest roundness of a core (a blob not larger than ``circumsolar_area_px``) where the
        lens images a disc as a disc, times ``disc_axis_ratio`` at the blob: a sun core is the
        saturated image of a disc, while a speck of a sunlit cloud edge is as often a ragged line
        (see :data:`allsky_core.calibration.auto.SUN_CORE_MIN_ROUNDNESS`). None: ``min_roundness``
        alone [-].
    disc_axis_ratio : callable, optional
        ``disc_axis_ratio(pixel_uv) -> float``: minor over major axis of the lens's image of a
        small disc at that pixel (1 where the projection is conformal; below 1 towards the rim of
        an equisolid or equidistant lens); None: 1.
    max_ring_asymmetry : float, optional
        With ``clear_ring_px``, the most lopsided the brightness about a blob may be
        (:func:`ring_asymmetry` on the circle of radius: the blob's equivalent radius plus half
        the clear ring): a sun in clear sky sits in its circumsolar aureole, alike all round,
        while a saturated patch of a sunlit cloud over a hidden sun has cloud on one side and sky
        on the other (see :data:`allsky_core.calibration.auto.SUN_RING_MAX_ASYMMETRY`). None: no
        such check [-].

    Returns
    -------
    list of SunCandidate
        Largest blob first.
    """
    img = check_image(image_uint8, "image_uint8")
    sat = np.all(img >= saturation_level, axis=2)
    if valid_mask is not None:
        sat &= np.asarray(valid_mask, bool)
    labels, n = ndimage.label(sat, structure=np.ones((3, 3)))
    if n == 0:
        return []
    areas = np.bincount(labels.ravel(), minlength=n + 1)[1:].astype(float)  # no image-sized temporaries
    objs = ndimage.find_objects(labels)
    h, w = sat.shape
    out = []
    for i in np.argsort(-areas, kind="stable"):
        a = int(areas[i])
        sl = objs[i]
        rr, cols = np.nonzero(labels[sl] == i + 1)
        rr = rr + sl[0].start
        cols = cols + sl[1].start
        rc, cc = rr.mean(), cols.mean()
        rmax = np.max(np.hypot(rr - rc, cols - cc)) + 0.5
        roundness = a / (math.pi * rmax * rmax)
        # second moments: the rms extent per axis, and the major and minor axes (4 sqrt(lambda))
        lam = np.linalg.eigvalsh(np.cov(np.vstack([cols, rr]).astype(float), bias=True)) if a > 1 else np.zeros(2)
        lam = np.maximum(lam, 0.0)
        extent = math.sqrt(float(lam.sum()) / 2.0)
        axes = (4.0 * math.sqrt(float(lam[1])), 4.0 * math.sqrt(float(lam[0])))
        needed = min_roundness
        if core_min_roundness is not None and not (circumsolar_area_px is not None and a > circumsolar_area_px):
            q = 1.0 if disc_axis_ratio is None else float(disc_axis_ratio((float(cc), float(rc))))
            needed = max(min_roundness, core_min_roundness * q)
        why = ""
        if a > max_area_fraction * h * w:
            why = f"blob of {a} px too large"
        elif a < min_area_px:
            why = f"blob of {a} px smaller than {min_area_px} px"
        elif roundness < needed:
            why = f"not round ({roundness:.2f})" if needed == min_roundness else (
                f"not round ({roundness:.2f}; a sun core there is at least {needed:.2f})")
        elif clear_ring_px is not None and clear_ring_px > 0:
            m = int(math.ceil(clear_ring_px)) + 1
            r0, r1 = max(sl[0].start - m, 0), min(sl[0].stop + m, h)
            c0, c1 = max(sl[1].start - m, 0), min(sl[1].stop + m, w)
            n_ring = _ring_saturated(sat[r0:r1, c0:c1], labels[r0:r1, c0:c1] == i + 1, float(clear_ring_px))
            if n_ring > max_ring_fraction * a:
                why = (f"{n_ring} other saturated px within {clear_ring_px:.1f} px of its {a} px (a sunlit "
                       f"cloud edge about a hidden sun, not the sun in clear sky)")
        # Centroid: bloom fills rings of pixels around the saturated source pixels, symmetrically, so the
        # centroid of each channel's saturated blob is the centroid of the pixels the sun touches. The three
        # channels bloom by different amounts; their blob centroids are averaged. Sky pixels get no weight
        # (a background gradient would pull a weighted centroid).
        cents_ch = []
        bloomed = not why and circumsolar_area_px is not None and a > circumsolar_area_px
        asym = 0.0
        if not why:
            # Each channel's saturated blob through this one, in a window about it (the blob's
            # box and as much again on every side): no full-frame label images.
            hh, ww = sl[0].stop - sl[0].start, sl[1].stop - sl[1].start
            r0, r1 = max(sl[0].start - hh, 0), min(sl[0].stop + hh, h)
            c0, c1 = max(sl[1].start - ww, 0), min(sl[1].stop + ww, w)
            win = img[r0:r1, c0:c1]
            if bloomed:
                # The sun bloomed into a saturated circumsolar region: clouds and glare make the
                # region lopsided, and its centroid follows them (80 px on the long WAHRSIS exposure).
                # The sun is the centre of the region's deepest part (pixels at least 0.8 times the
                # largest distance to its edge) of the blob saturated at the top level, 255 DN, in
                # all channels; the region's asymmetry (centroid minus that centre) bounds its error.
                top = np.all(win >= 255, axis=2)
                lab_t = ndimage.label(top, structure=np.ones((3, 3)))[0]
                ids, cnt = np.unique(lab_t[labels[r0:r1, c0:c1] == i + 1], return_counts=True)
                cnt, ids = cnt[ids > 0], ids[ids > 0]
                region = lab_t == ids[np.argmax(cnt)] if len(ids) else labels[r0:r1, c0:c1] == i + 1
                dr, dc, _ = _deep_centre(region)
                vv, uu = np.nonzero(region)
                asym = math.hypot(uu.mean() - dc, vv.mean() - dr)
                cents_ch.append((dc + c0, dr + r0))
            else:
                for ch in range(3):
                    lab_ch = ndimage.label(win[..., ch] >= saturation_level, structure=np.ones((3, 3)))[0]
                    k = lab_ch[rr[0] - r0, cols[0] - c0]
                    if k == 0:
                        continue
                    m = lab_ch == k
                    if m.sum() > max_area_fraction * h * w:
                        continue
                    vv, uu = np.nonzero(m)
                    cents_ch.append((uu.mean() + c0, vv.mean() + r0))
        if cents_ch:
            cc, rc = np.mean(np.array(cents_ch), axis=0)
        if not why and max_ring_asymmetry is not None and clear_ring_px is not None and clear_ring_px > 0:
            asym_ring = ring_asymmetry(img, (cc, rc), math.sqrt(a / math.pi) + 0.5 * float(clear_ring_px), valid_mask)
            if asym_ring > max_ring_asymmetry:
                why = (f"the brightness about it is lopsided ({asym_ring:.2f}, a sun in its circumsolar sky at most "
                       f"{max_ring_asymmetry:.2f}): a sunlit cloud, not the sun in clear sky")
        # Centroid precision of a binary blob of perimeter P: about sqrt(P / 12) / A px per axis; a source
        # region of whole pixels adds up to 1/sqrt(12) px (sun width ~ 1 px), whatever the blob's size.
        perim = max(2 * math.pi * math.sqrt(a / math.pi), 1.0)
        sigma = math.hypot(math.sqrt(perim / 12.0) / a, sun_width_px / math.sqrt(12.0) if sun_width_px else 0.0)
        sigma = max(sigma, 0.5 * asym)
        out.append(SunCandidate(np.array([cc, rc], float), float(max(sigma, 0.02)), a, float(roundness), why,
                                float(extent), axes))
    return out


def detect_sun(image_uint8, *, saturation_level: int = 250, valid_mask=None, near_px=None,
               search_radius_px: float | None = None, max_area_fraction: float = 0.01,
               min_roundness: float = 0.35, sun_width_px: float = 1.0, min_area_px: int = 1,
               accept=None, circumsolar_area_px: float | None = None,
               clear_ring_px: float | None = None, core_min_roundness: float | None = None,
               disc_axis_ratio=None, max_ring_asymmetry: float | None = None) -> SunDetection:
    """Find the sun: the largest compact, round saturated blob, and its centroid.

    Bloom spreads a saturated sun symmetrically, so the centroid of the flat
    saturated core (all three channels >= ``saturation_level``) is a robust
    estimate of the sun's pixel; clouds touching the sun make the core
    lopsided and are rejected by ``min_roundness``.

    Parameters
    ----------
    image_uint8 : ndarray of shape (H, W, 3), uint8
        sRGB image.
    saturation_level : int
        Level in every channel counted as saturated [DN].
    valid_mask : ndarray of bool, shape (H, W), optional
        Pixels that may hold the sun (e.g. inside the image circle).
    near_px : array_like of shape (2,), optional
        Predicted sun pixel; with ``search_radius_px``, only blobs that close count [px].
    max_area_fraction : float
        Largest blob area, as a fraction of the image [-].
    min_roundness : float
        Smallest accepted roundness [-].
    sun_width_px : float
        Quantisation scale of the saturated source region, about max(1, sun
        diameter in pixels) ... set 0 to model only the outline noise [px].
    min_area_px : int
        Smallest accepted blob area [px^2] (see :func:`sun_candidates`).
    accept : callable, optional
        ``accept(pixel_uv) -> str``: a further check of each candidate
        (e.g. that it lies on the ring of the SPA zenith angle); an empty string
        accepts, otherwise the reason for rejecting it.
    circumsolar_area_px : float, optional
        A blob larger than this is the sun bloomed into a saturated circumsolar region (a long
        exposure): its pixel is the centre of the deepest part of its 255 DN core (the pixels at
        least 0.8 times the largest distance from the core's edge), not its centroid, and its
        sigma at least half the core's asymmetry (centroid minus that centre). None: every blob
        is a compact core [px^2].
    clear_ring_px : float, optional
        Ring about a core that must be nearly free of other saturated pixels (see
        :func:`sun_candidates`); None: no such check [px].
    core_min_roundness, disc_axis_ratio : optional
        The roundness a core must reach, scaled by the lens's image of a disc there (see
        :func:`sun_candidates`).
    max_ring_asymmetry : float, optional
        How lopsided the brightness about a core may be (see :func:`sun_candidates`).

    Raises
    ------
    ImageShapeError
        Not an (H, W, 3) uint8 image.
    NoDetectionError
        No saturated compact blob (that passes ``accept``).
    """
    cands = sun_candidates(image_uint8, saturation_level=saturation_level, valid_mask=valid_mask,
                           max_area_fraction=max_area_fraction, min_roundness=min_roundness,
                           min_area_px=min_area_px, sun_width_px=sun_width_px,
                           circumsolar_area_px=circumsolar_area_px, clear_ring_px=clear_ring_px,
                           core_min_roundness=core_min_roundness, disc_axis_ratio=disc_axis_ratio,
                           max_ring_asymmetry=max_ring_asymmetry)
    if not cands:
        raise NoDetectionError(f"image_uint8: no pixel is saturated (>= {saturation_level} in R, G and B); no sun")
    reasons = []
    for c in cands:
        why = c.rejected
        if not why and near_px is not None and search_radius_px is not None:
            if math.hypot(c.pixel[0] - near_px[0], c.pixel[1] - near_px[1]) > search_radius_px:
                why = "far from the predicted position"
        if not why and accept is not None:
            why = accept(c.pixel)
        if not why:
            return SunDetection(c.pixel, c.sigma_px, c.area_px, c.roundness, c.extent_px, c.axes_px)
        reasons.append(f"blob at ({c.pixel[0]:.0f}, {c.pixel[1]:.0f}): {why}")
    raise NoDetectionError(f"image_uint8: no sun found among {len(cands)} saturated blobs ("
                           + "; ".join(reasons[:3]) + ("; ..." if len(reasons) > 3 else "") + ")")


@dataclasses.dataclass(frozen=True)
class SunHeading:
    """Orientation from the sun: heading, its standard error, and the turned mount.

    Attributes
    ----------
    heading_deg : float
        Heading of image-up, in [0, 360) [deg].
    sigma_heading_deg : float
        Its standard error [deg].
    mount : Mount
        The input camera's mount turned about the vertical so that the sun pixel
        points at the SPA sun (tilt vector expressed in ENU).
    """

    heading_deg: float
    sigma_heading_deg: float
    mount: object


def heading_from_sun(camera: Camera, sun_pixel_px, utc: str, latitude_deg: float, longitude_deg: float,
                     altitude_m: float = 0.0, *, pixel_cov_px2=None, centre_cov_px2=None) -> SunHeading:
    """Turn a camera about the vertical so that its sun pixel points at the SPA sun's azimuth.

    A turn about the vertical adds a constant to every azimuth, so the turn is
    the SPA azimuth minus the azimuth of the sun pixel's ray; the camera's tilt
    (relative to its own image axes) is kept. The standard error propagates the
    sun pixel's and the principal point's covariances (numerical Jacobian).

    Parameters
    ----------
    camera : Camera
        Calibrated lens and a mount whose heading may be wrong.
    sun_pixel_px : array_like of shape (2,)
        Detected sun (u, v) [px].
    utc : str
        Time of the image, ISO 8601 UTC.
    latitude_deg, longitude_deg, altitude_m : float
        Site [deg, deg, m].
    pixel_cov_px2, centre_cov_px2 : array_like of shape (2, 2), optional
        Covariances of the sun pixel and of the principal point [px^2].

    Returns
    -------
    SunHeading
    """
    from allsky_core.calibration.model import angles_from_rotation, mount_from_angles, rotate_about_vertical

    zen_sun, az_sun = sun_zenith_azimuth(utc, latitude_deg, longitude_deg, altitude_m)
    if zen_sun > 90.5:
        raise NoDetectionError(f"utc: at {utc} the sun is below the horizon (zenith {zen_sun:.1f} deg)")
    R0 = camera.mount.rotation

    def turn(vec):
        lens = camera.lens.replace(cx=vec[2], cy=vec[3])
        d_cam, valid = lens.unproject(np.array(vec[:2]))
        if not valid:
            raise NoDetectionError(f"sun_pixel_px: {tuple(vec[:2])} lies outside the image circle")
        _, a = zenith_azimuth_from_enu(R0 @ d_cam)
        return ((az_sun - math.degrees(float(a)) + 180.0) % 360.0) - 180.0

    x = np.array([*np.asarray(sun_pixel_px, float), camera.lens.cx, camera.lens.cy])
    dh = turn(x)
    heading, te, tn = angles_from_rotation(rotate_about_vertical(R0, dh))
    cov = np.zeros((4, 4))
    if pixel_cov_px2 is not None:
        cov[:2, :2] = np.asarray(pixel_cov_px2, float)
    if centre_cov_px2 is not None:
        cov[2:, 2:] = np.asarray(centre_cov_px2, float)
    J = np.zeros(4)
    for i in range(4):
        e = np.zeros(4)
        e[i] = 1e-3
        J[i] = (((turn(x + e) - turn(x - e)) + 180.0) % 360.0 - 180.0) / 2e-3
    return SunHeading(float(heading), float(math.sqrt(J @ cov @ J)), mount_from_angles(heading, te, tn))


#: Apparent angular radius of the solar disc (mean; 0.2633 to 0.2717 deg over the year) [deg].
SUN_RADIUS_DEG = 0.2666


def sun_quantisation_sigma_px(lens, pixel_px, *, sun_radius_deg: float = SUN_RADIUS_DEG,
                              min_sigma_px: float = 0.02) -> float:
    """Expected centroid error per image axis of a saturated, bloomed sun core [px].

    The sun is far brighter than full well, so every pixel its disc touches
    saturates, and bloom spills the pooled excess of that pixel set in rings
    around it (``synth/response.py``; an anti-blooming sensor behaves alike):
    the blob is symmetric about the set of touched pixels, whatever the disc's
    sub-pixel position. Along one image axis the disc's image has extent ``D``
    [px]; it touches ``n = floor(D) + 1`` or ``+ 2`` pixels, and its centre is
    then uniform on an interval of width ``1 - |n - 1 - D|`` about the set's
    midpoint. Averaged over sub-pixel positions, the centroid's variance is
    ``((1 - phi)^3 + phi^3) / 12`` with ``phi = D - floor(D)`` (from 1/12 for
    whole-pixel ``D`` down to 1/48 for ``phi = 1/2``). Measured on sun-track
    renders (FOV 180 and 190, 128 and 256 px): centroid error rms 0.15-0.23 px
    per axis, this model 0.16-0.21 px.

    ``D`` along u and v follows from the lens's local scale at the sun pixel:
    radially ``dr/dtheta``, tangentially ``r / sin(theta)`` [px/rad].

    Parameters
    ----------
    lens : Lens
        Nominal or calibrated lens (its principal point and scale) [-].
    pixel_px : array_like of shape (2,)
        Sun pixel (u, v) [px].
    sun_radius_deg : float
        Apparent radius of the disc [deg].
    min_sigma_px : float
        Lower bound [px].

    Returns
    -------
    float
        Root mean square of the u and v standard errors [px].
    """
    p = np.asarray(pixel_px, float).reshape(2)
    d, ok = lens.unproject(p)
    if not bool(np.all(ok)):
        raise NoDetectionError(f"pixel_px: {tuple(p)} lies outside the image circle")
    theta = float(np.arccos(np.clip(np.asarray(d, float).reshape(3)[2], -1.0, 1.0)))
    a = math.radians(sun_radius_deg)
    radial, tangential = lens.local_scales(theta)
    g_rad = abs(float(radial))
    g_tan = float(tangential) if theta > 1e-6 else g_rad
    du, dv = p[0] - lens.cx, p[1] - lens.cy
    rho = math.hypot(du, dv)
    c, s = (du / rho, dv / rho) if rho > 1e-9 else (1.0, 0.0)
    var = []
    for cu, su in ((c, s), (s, c)):  # extent along u: radial share c, tangential share s; along v swapped
        ext = 2.0 * a * math.hypot(g_rad * cu, g_tan * su)
        phi = ext - math.floor(ext)
        var.append(((1.0 - phi) ** 3 + phi ** 3) / 12.0)
    return float(max(math.sqrt(0.5 * (var[0] + var[1])), min_sigma_px))
