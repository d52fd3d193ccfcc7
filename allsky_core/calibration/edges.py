"""Image-circle and horizon edge points without clicks, with sub-pixel radial edges.

The thesis clicked five horizon points per image (``ginput``, appendix A lines
9-12). Here edge points are found along radial profiles from a rough centre:

* FOV <= 180 deg: the image circle, the edge between the lit disk and the dark
  frame around it (``theta = fov/2``);
* FOV > 180 deg: the horizon, the sky/ground transition ring at zenith 90 deg.

Each profile is sampled every 0.25 px by bilinear interpolation of the linear
signal (sRGB decoded, IEC 61966-2-1). The strongest fall locates the edge
roughly; the sub-pixel edge is the integral of the normalised profile across a
window, ``r_edge = r_a + int_{r_a}^{r_b} (s - lo) / (hi - lo) dr``, which is
exact for a step blurred by any symmetric kernel (pixel area, lens blur,
reconstruction filter). The points then go to
:func:`allsky_core.calibration.circle.fit_circle_robust`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import ndimage

from allsky_core.calibration.circle import CircleFit, fit_circle_robust
from allsky_core.calibration.sun import check_image
from allsky_core.errors import DegenerateGeometryError, InputError, NoDetectionError, TooFewPointsError


#: Systematic error of an edge-derived circle centre, measured on rendered images (256 px: image-circle
#: and horizon centres off by up to 0.1 px while their fits claim 0.005 px) [px].
EDGE_SYSTEMATIC_PX = 0.05
#: Relative systematic error of a detected horizon radius (renders with a 1 px edge window: -0.04 % at
#: 256 px, -0.15 % at 128 px, level camera; see :func:`detect_horizon`) [-].
HORIZON_RADIUS_SYSTEMATIC = 0.0015


def srgb_to_linear(image_uint8) -> np.ndarray:
    """Decode 8-bit sRGB (IEC 61966-2-1) to linear values in [0, 1], float64, same shape."""
    c = np.asarray(image_uint8, dtype=np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def luminance_linear(image_uint8) -> np.ndarray:
    """Linear Rec. 709 luminance of an sRGB image, shape (H, W) [-]."""
    lin = srgb_to_linear(image_uint8)
    return lin @ np.array([0.2126, 0.7152, 0.0722])


@dataclasses.dataclass(frozen=True)
class EdgePoints:
    """Sub-pixel edge points found along rays.

    Attributes
    ----------
    points_px : ndarray of shape (N, 2)
        Edge points (u, v) [px].
    angles_rad : ndarray of shape (N,)
        Angle of each ray in the image, atan2(dv, du) [rad].
    contrast : ndarray of shape (N,)
        Inside minus outside level of each edge (linear signal) [-].
    n_rays : int
        Rays cast [-].
    """

    points_px: np.ndarray
    angles_rad: np.ndarray
    contrast: np.ndarray
    n_rays: int


def radial_edge_points(signal, centre_px, r_min_px: float, r_max_px: float, *, n_rays: int = 720,
                       step_px: float = 0.25, window_px: float = 3.0, level_px: float = 3.0,
                       min_relative_contrast: float = 0.3, mode: str = "strongest",
                       outermost_fraction: float = 0.1) -> EdgePoints:
    """Falling edges (bright inside, dark outside) along rays from a centre.

    Parameters
    ----------
    signal : ndarray of shape (H, W)
        Linear signal (luminance or one channel) [-].
    centre_px : array_like of shape (2,)
        Rough centre (u, v) [px].
    r_min_px, r_max_px : float
        Radial search band [px].
    n_rays : int
        Number of rays over 360 deg [-].
    step_px : float
        Sampling step along a ray [px].
    window_px : float
        Half-width of the integration window around the rough edge [px].
    level_px : float
        Length over which the inside and outside levels are taken (median),
        just outside the integration window [px].
    min_relative_contrast : float
        Edges weaker than this fraction of the median edge contrast are dropped [-].
    mode : str
        ``"strongest"``: the steepest fall in the band; ``"outermost"``: the
        outermost fall at least ``outermost_fraction`` as steep as the steepest
        (the image circle, beyond a darker ground ring).
    outermost_fraction : float
        See ``mode`` [-].

    The inside level is extrapolated linearly from the samples inside the
    window (sky brightening towards the horizon, vignetting), the outside level
    is the median beyond it.

    Returns
    -------
    EdgePoints
    """
    s = np.asarray(signal, float)
    if s.ndim != 2:
        raise InputError(f"signal: expected shape (H, W), got {s.shape}")
    if not r_max_px > r_min_px > 0:
        raise InputError(f"r_min_px, r_max_px: expected 0 < r_min < r_max, got {r_min_px}, {r_max_px}")
    pad = window_px + level_px + 1.0
    radii = np.arange(r_min_px - pad, r_max_px + pad + step_px / 2, step_px)
    radii = radii[radii > 0]
    ang = np.linspace(0.0, 2 * np.pi, int(n_rays), endpoint=False)
    uu = centre_px[0] + np.cos(ang)[:, None] * radii[None, :]
    vv = centre_px[1] + np.sin(ang)[:, None] * radii[None, :]
    prof = ndimage.map_coordinates(s, [vv.ravel(), uu.ravel()], order=1, mode="constant", cval=np.nan)
    prof = prof.reshape(uu.shape)
    smooth = ndimage.gaussian_filter1d(np.nan_to_num(prof), 1.0 / step_px, axis=1)
    grad = np.gradient(smooth, step_px, axis=1)
    band = (radii >= r_min_px) & (radii <= r_max_px)
    grad[:, ~band] = np.inf
    if mode == "strongest":
        i_edge = np.argmin(grad, axis=1)
    elif mode == "outermost":
        gmin = np.min(grad, axis=1, keepdims=True)
        strong = grad <= outermost_fraction * gmin
        last = len(radii) - 1 - np.argmax(strong[:, ::-1], axis=1)
        nb = int(round(2.0 / step_px))
        i_edge = np.array([max(lst - nb, 0) + int(np.argmin(grad[j, max(lst - nb, 0) : lst + 1]))
                           for j, lst in enumerate(last)])
    else:
        raise InputError(f"mode: expected 'strongest' or 'outermost', got {mode!r}")
    nw = int(round(window_px / step_px))
    nl = int(round(level_px / step_px))
    pts, angs, cons = [], [], []
    for j in range(len(ang)):
        i = i_edge[j]
        a, b = i - nw, i + nw
        if a - nl < 0 or b + nl >= len(radii):
            continue
        seg = prof[j, a - nl : b + nl + 1]
        if not np.all(np.isfinite(seg)):
            continue  # the ray leaves the image
        lo = np.median(prof[j, b : b + nl + 1])
        ri = radii[a - nl : a + 1]
        slope, icpt = np.polyfit(ri, prof[j, a - nl : a + 1], 1)
        hi = icpt + slope * radii[a : b + 1]
        c = float(np.median(prof[j, a - nl : a + 1])) - lo
        if not c > 0 or np.any(hi - lo <= 0.2 * c):
            continue
        p = (prof[j, a : b + 1] - lo) / (hi - lo)
        r_edge = radii[a] + np.trapezoid(p, dx=step_px)
        if not (radii[a] <= r_edge <= radii[b]):
            continue
        pts.append((centre_px[0] + r_edge * math.cos(ang[j]), centre_px[1] + r_edge * math.sin(ang[j])))
        angs.append(ang[j])
        cons.append(c)
    pts, angs, cons = np.array(pts).reshape(-1, 2), np.array(angs), np.array(cons)
    if len(cons):
        keep = cons >= min_relative_contrast * np.median(cons)
        pts, angs, cons = pts[keep], angs[keep], cons[keep]
    return EdgePoints(pts, angs, cons, int(n_rays))


def _dark_level(lum):
    h, w = lum.shape
    k = max(2, min(h, w) // 16)
    corners = np.concatenate([lum[:k, :k].ravel(), lum[:k, -k:].ravel(), lum[-k:, :k].ravel(), lum[-k:, -k:].ravel()])
    med = float(np.median(corners))
    mad = float(np.median(np.abs(corners - med))) * 1.4826
    return med, mad


def _fit(points, what, minimum=12):
    if len(points.points_px) < minimum:
        raise NoDetectionError(
            f"image_uint8: only {len(points.points_px)} {what} edge points found (need {minimum}); no {what} detected"
        )
    try:
        return fit_circle_robust(points.points_px)
    except (DegenerateGeometryError, TooFewPointsError) as exc:
        raise NoDetectionError(f"image_uint8: the {what} edge points do not form a circle ({exc})") from exc


def detect_image_circle(image_uint8, *, n_rays: int = 720, window_px: float = 1.0,
                        outermost_fraction: float = 0.03) -> CircleFit:
    """Image circle of a fisheye image: the edge between the lit disk and the dark frame.

    Parameters
    ----------
    image_uint8 : ndarray of shape (H, W, 3), uint8
        sRGB image whose image circle lies (at least partly) inside the frame.
    n_rays : int
        Radial profiles [-].
    window_px : float
        Half-width of the integration window, and length of the level windows [px].
        Narrow, so that the inside level is the ground's where a sliver of dark
        ground lies just inside the circle (FOV near 180 deg and a tilted camera).
    outermost_fraction : float
        The edge is the outermost fall at least this fraction as steep as the
        steepest along the ray (a dark ground's fall to black is weak) [-].

    Returns
    -------
    CircleFit
        Centre (principal point) and radius of the image circle, with standard errors.

    Raises
    ------
    ImageShapeError
        Not an (H, W, 3) uint8 image.
    NoDetectionError
        The corners are not dark, or too few edge points form a circle.
    """
    img = check_image(image_uint8, "image_uint8")
    lum = luminance_linear(img)
    dark, noise = _dark_level(lum)
    bright = float(np.percentile(lum, 90))
    thr = dark + max(0.02 * (bright - dark), 6 * noise, 2e-3)
    if not bright > dark + 6 * noise + 1e-4:
        raise NoDetectionError("image_uint8: the image is uniform; no image circle detected")
    mask = ndimage.binary_fill_holes(ndimage.binary_opening(lum > thr, iterations=1))
    labels, n = ndimage.label(mask)
    if n == 0:
        raise NoDetectionError("image_uint8: nothing brighter than the dark frame; no image circle detected")
    sizes = ndimage.sum(mask, labels, np.arange(1, n + 1))
    big = labels == (1 + int(np.argmax(sizes)))
    area = float(big.sum())
    h, w = lum.shape
    if area < 0.05 * h * w:
        raise NoDetectionError(f"image_uint8: the lit area is only {area / (h * w):.1%} of the image; no image circle")
    if dark > thr or np.mean(big[[0, 0, -1, -1], [0, -1, 0, -1]]) >= 0.5:
        raise NoDetectionError("image_uint8: the image corners are lit; the image circle is not inside the frame")
    vv, uu = np.nonzero(big)
    centre = np.array([uu.mean(), vv.mean()])
    r0 = math.sqrt(area / math.pi)
    fit = None
    for band in (0.15, 0.04):
        pts = radial_edge_points(lum, centre, r0 * (1 - band), r0 * (1 + band), n_rays=n_rays, mode="outermost",
                                 window_px=window_px, level_px=window_px, outermost_fraction=outermost_fraction)
        fit = _fit(pts, "image-circle")
        centre, r0 = fit.centre, fit.radius_px
    return fit


def detect_horizon(image_uint8, centre_px, radius_guess_px: float, *, outer_limit_px: float | None = None,
                   band: float = 0.08, n_rays: int = 720, channel: str = "blue",
                   window_px: float = 1.0) -> CircleFit:
    """Horizon ring (sky above, ground below) of a fisheye image with FOV > 180 deg.

    Parameters
    ----------
    image_uint8 : ndarray of shape (H, W, 3), uint8
        sRGB image.
    centre_px : array_like of shape (2,)
        Rough centre (u, v), e.g. the image circle's centre [px].
    radius_guess_px : float
        Expected horizon radius, e.g. from the nominal projection [px].
    outer_limit_px : float, optional
        Do not search beyond this radius (e.g. half-way to the image circle) [px].
    band : float
        Relative half-width of the search band around the guess [-].
    channel : str
        ``"blue"`` (linear blue, best sky/ground contrast) or ``"luminance"``.
    window_px : float
        Half-width of the integration window, and length of the level windows [px].
        Narrow (1 px) because rendered skies darken within a pixel or two of the
        horizon (environment-map interpolation); a wider window counts that as
        part of the edge and pulls the ring inwards, more so at low resolution
        (rendered study scenes, FOV 190 deg, level camera, blue channel: mean radius
        error -0.15 % at 1 px, -0.37 % at 1.5 px, -0.44 % at 2 px for 128 px images;
        -0.04 %, -0.11 %, -0.21 % for 256 px).

    Returns
    -------
    CircleFit
        Zenith pixel and horizon radius, with standard errors; trees, masts and
        buildings breaking the horizon are RANSAC outliers (``inliers`` False).

    Raises
    ------
    NoDetectionError
        Too few horizon edge points agree on a circle.
    """
    img = check_image(image_uint8, "image_uint8")
    if channel == "blue":
        sig = srgb_to_linear(img[..., 2])
    elif channel == "luminance":
        sig = luminance_linear(img)
    else:
        raise InputError(f"channel: expected 'blue' or 'luminance', got {channel!r}")
    centre = np.asarray(centre_px, float)
    r_lo = radius_guess_px * (1 - band)
    r_hi = radius_guess_px * (1 + band)
    if outer_limit_px is not None:
        r_hi = min(r_hi, outer_limit_px)
    fit = None
    for _ in range(2):
        pts = radial_edge_points(sig, centre, r_lo, r_hi, n_rays=n_rays, window_px=window_px, level_px=window_px)
        fit = _fit(pts, "horizon")
        centre = fit.centre
        half = max(0.02 * fit.radius_px, 3.0)
        r_lo, r_hi = fit.radius_px - half, fit.radius_px + min(half, 1.5)
        if outer_limit_px is not None:
            r_hi = min(r_hi, outer_limit_px)
    return fit
