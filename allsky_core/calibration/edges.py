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
import types

import numpy as np
from scipy import ndimage

from allsky_core.calibration.circle import CircleFit, fit_circle_geometric, fit_circle_robust
from allsky_core.calibration.sun import check_image
from allsky_core.errors import DegenerateGeometryError, InputError, NoDetectionError, TooFewPointsError


#: Systematic error of an edge-derived circle centre, measured on rendered images (256 px: image-circle
#: and horizon centres off by up to 0.1 px while their fits claim 0.005 px) [px].
EDGE_SYSTEMATIC_PX = 0.05
#: Floor of the standard error of an edge-derived circle centre, added to the sector jackknife of
#: :func:`edge_centre_sigma_px` [px]: a shift shared by every sector of the ring (the pixel-area sampling
#: of the rim and the edge window repeat all round), which neither the residuals nor the jackknife can
#: show. Rendered sun tracks with nothing on the rim (level cameras, FOV 180 and 190, 128 and 256 px,
#: two noise seeds): image-circle centres 0.002-0.023 px off, with the same sign for both seeds, where
#: the jackknife gives 0.007-0.019 px.
EDGE_SYSTEMATIC_FLOOR_PX = 0.015
#: Systematic error of a detected horizon radius at 512 px and below, times :func:`image_scale_px`
#: above (:func:`horizon_radius_systematic_px`) [px]. First measured as a share of the radius on level
#: renders with a 1 px edge window (-0.15 % at 128 px, 0.09 px; -0.04 % at 256 px) and carried as
#: 0.15 % of the radius; on the integrity study's development runs (FOV > 180 lenses, seeds
#: 1931-2410) the radii were off by 0.10-0.15 px rms at both 128 and 256 px, so that 0.15 % held
#: 98-100 % at 256 px (rms z 0.53-0.78). The error is one of pixels, as the edge window is; 0.10 px
#: with the near-rim blend below reaching 3 px (:data:`~allsky_core.calibration.auto.HORIZON_RIM_RADIUS_CLEARANCE_PX`)
#: held 92.7-98.9 % there (rms z 0.79-1.01, none beyond 4 sigma).
HORIZON_RADIUS_SYSTEMATIC_PX = 0.10


def _float_signal(signal) -> np.ndarray:
    """``signal`` as a float32 or float64 array, copied only when it is neither."""
    s = np.asarray(signal)
    return s if s.dtype in (np.float32, np.float64) else s.astype(np.float64)


def srgb_to_linear(image_uint8) -> np.ndarray:
    """Decode 8-bit sRGB (IEC 61966-2-1) to linear values in [0, 1], float64, same shape."""
    c = np.asarray(image_uint8, dtype=np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


#: Rec. 709 luminance weights of linear R, G, B [-].
REC709 = (0.2126, 0.7152, 0.0722)


def luminance_linear(image_uint8, dtype=np.float64) -> np.ndarray:
    """Linear Rec. 709 luminance of an 8-bit sRGB image, shape (H, W) [-].

    Each channel is decoded through a 256-entry table (no (H, W, 3) float copy of the image), so a
    24-megapixel frame costs one (H, W) array of ``dtype`` and its temporaries.
    """
    img = np.asarray(image_uint8)
    lut = srgb_to_linear(np.arange(256, dtype=np.uint8))
    out = np.empty(img.shape[:2], dtype)
    np.take((REC709[0] * lut).astype(dtype), img[..., 0], out=out)
    out += np.take((REC709[1] * lut).astype(dtype), img[..., 1])
    out += np.take((REC709[2] * lut).astype(dtype), img[..., 2])
    return out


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
                       outermost_fraction: float = 0.1, smooth_px: float = 1.0) -> EdgePoints:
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
    smooth_px : float
        Standard deviation of the Gaussian smoothing along the ray before the rough edge is
        located (1 px on renders; larger on big, noisy images) [px].

    The inside level is extrapolated linearly from the samples inside the
    window (sky brightening towards the horizon, vignetting), the outside level
    is the median beyond it.

    Returns
    -------
    EdgePoints
    """
    s = _float_signal(signal)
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
    smooth = ndimage.gaussian_filter1d(np.nan_to_num(prof), float(smooth_px) / step_px, axis=1)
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
    # Every ray at once: the window a..b around the rough edge, the inside levels a-nl..a, the outside b..b+nl.
    i_edge = np.asarray(i_edge, int)
    a_idx, b_idx = i_edge - nw, i_edge + nw
    ok = (a_idx - nl >= 0) & (b_idx + nl < len(radii))
    rows = np.flatnonzero(ok)
    a_r, b_r = a_idx[rows], b_idx[rows]
    seg = prof[rows[:, None], a_r[:, None] + np.arange(-nl, 2 * nw + nl + 1)[None, :]]
    ok = np.all(np.isfinite(seg), axis=1)  # else the ray leaves the image
    rows, a_r, b_r, seg = rows[ok], a_r[ok], b_r[ok], seg[ok]
    inside = seg[:, : nl + 1]                      # prof[j, a - nl : a + 1]
    window = seg[:, nl : nl + 2 * nw + 1]          # prof[j, a : b + 1]
    outside = seg[:, nl + 2 * nw :]                # prof[j, b : b + nl + 1]
    lo = np.median(outside, axis=1)
    ri = radii[a_r[:, None] + np.arange(-nl, 1)[None, :]]
    rw = radii[a_r[:, None] + np.arange(0, 2 * nw + 1)[None, :]]
    # Linear least squares of the inside samples against radius (the inside level, extrapolated).
    rm, sm = ri.mean(axis=1, keepdims=True), inside.mean(axis=1, keepdims=True)
    slope = np.sum((ri - rm) * (inside - sm), axis=1) / np.sum((ri - rm) ** 2, axis=1)
    hi = sm + slope[:, None] * (rw - rm)
    c = np.median(inside, axis=1) - lo
    with np.errstate(divide="ignore", invalid="ignore"):
        good = (c > 0) & np.all(hi - lo[:, None] > 0.2 * c[:, None], axis=1)
        prof_n = (window - lo[:, None]) / (hi - lo[:, None])
        r_edge = radii[a_r] + np.trapezoid(prof_n, dx=step_px, axis=1)
    good &= (radii[a_r] <= r_edge) & (r_edge <= radii[b_r])
    rows, r_edge, c = rows[good], r_edge[good], c[good]
    pts = np.stack([centre_px[0] + r_edge * np.cos(ang[rows]), centre_px[1] + r_edge * np.sin(ang[rows])], axis=1)
    angs, cons = ang[rows], c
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


#: One 8-bit sRGB step above black in linear units (1/255/12.92): the quantisation floor of the
#: dark frame's noise, where an 8-bit image (JPEG) has its corners at exactly 0 DN [-].
DN_LINEAR = 1.0 / 255.0 / 12.92


def horizon_radius_systematic_px(shape) -> float:
    """Systematic error of a detected horizon radius on an image of this shape [px]
    (:data:`HORIZON_RADIUS_SYSTEMATIC_PX` times :func:`image_scale_px`)."""
    return HORIZON_RADIUS_SYSTEMATIC_PX * image_scale_px(shape)


def image_scale_px(shape) -> float:
    """Length scale of edge work on an image of this shape: ``max(1, min(H, W) / 512)`` [px].

    Smoothing, edge windows and the rim search scale with it, so that an image 13 times the size
    of a 256 px render (a 5184 x 3456 camera, whose rim is blurred over 10-20 px) is treated like
    the render, while renders up to 512 px keep the 1 px windows they were tuned with.
    """
    h, w = int(shape[0]), int(shape[1])
    return max(1.0, min(h, w) / 512.0)


def dark_frame_noise(signal) -> tuple:
    """Level and noise of the dark frame around an image circle, from the four corners [-].

    The noise is the larger of the corners' robust spread (1.4826 MAD), their standard deviation
    (an 8-bit JPEG's corners are mostly exactly 0 DN, with a sparse tail that the MAD misses) and
    one 8-bit step :data:`DN_LINEAR` (quantisation).

    Parameters
    ----------
    signal : ndarray of shape (H, W)
        Linear signal [-].

    Returns
    -------
    (float, float)
        Dark level and noise, linear [-].
    """
    lum = _float_signal(signal)
    h, w = lum.shape
    k = max(2, min(h, w) // 16)
    corners = np.concatenate([lum[:k, :k].ravel(), lum[:k, -k:].ravel(), lum[-k:, :k].ravel(),
                              lum[-k:, -k:].ravel()]).astype(np.float64)
    med = float(np.median(corners))
    mad = float(np.median(np.abs(corners - med))) * 1.4826
    sd = float(np.std(np.clip(corners, None, np.percentile(corners, 99.9))))
    return med, max(mad, sd, DN_LINEAR)


def _lit_disk(lum, thr: float, dark: float):
    """The largest lit region of ``lum`` above ``thr`` (opened, holes filled) and its area [px].

    Raises NoDetectionError where nothing is lit, the region is under 5 % of the image, or the
    image corners are lit (the circle is not inside the frame).
    """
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
    return big, area


def _rough_disk(lum):
    """Rough image circle (centre (u, v), radius) from the lit area of a block-averaged image [px]."""
    h, w = lum.shape
    k = max(1, int(min(h, w) // 512))
    hh, ww = h // k * k, w // k * k
    small = lum[:hh, :ww].reshape(hh // k, k, ww // k, k).mean(axis=(1, 3)) if k > 1 else lum
    dark, noise = dark_frame_noise(small)
    bright = float(np.percentile(small, 90))
    if not bright > dark + 6 * noise:
        raise NoDetectionError("image_uint8: the image is uniform; no image circle detected")
    thr = dark + max(8.0 * noise, 0.02 * (bright - dark) if k == 1 else 0.0, 2e-3 if k == 1 else 0.0)
    big, area = _lit_disk(small, thr, dark)
    vv, uu = np.nonzero(big)
    centre = np.array([uu.mean(), vv.mean()]) * k + (k - 1) / 2.0
    return centre, math.sqrt(area / math.pi) * k


def _ray_profiles(signal, centre_px, r_lo, r_hi, n_rays, smooth_px):
    """Profiles along rays, averaged over +-``smooth_px`` across the ray and smoothed along it."""
    step = max(0.25, smooth_px / 4.0)
    radii = np.arange(max(r_lo, 1.0), r_hi, step)
    ang = np.linspace(0.0, 2 * np.pi, int(n_rays), endpoint=False)
    acc = np.zeros((len(ang), len(radii)))
    offs = np.linspace(-1.0, 1.0, 5) * smooth_px
    for o in offs:
        t = ang[:, None] + o / radii[None, :]
        uu = centre_px[0] + np.cos(t) * radii[None, :]
        vv = centre_px[1] + np.sin(t) * radii[None, :]
        acc += ndimage.map_coordinates(signal, [vv.ravel(), uu.ravel()], order=1, mode="constant",
                                       cval=np.nan).reshape(uu.shape)
    prof = acc / len(offs)
    # A ray that leaves the frame keeps its part inside, padded with its last sample (no edge there):
    # where the frame clips the circle the rim is not seen on that ray, and its other rays still count.
    ok = np.isfinite(prof)
    n_in = np.where(ok.all(axis=1), prof.shape[1], np.argmin(ok, axis=1))
    finite = n_in >= max(2, prof.shape[1] // 2)
    for j in np.flatnonzero(finite & (n_in < prof.shape[1])):
        prof[j, n_in[j]:] = prof[j, n_in[j] - 1]
    prof[~finite] = 0.0
    prof = ndimage.gaussian_filter1d(prof, smooth_px / step, axis=1, mode="nearest")
    return radii, ang, prof, finite, step


#: Where a rim's fall ends on either side: the log slope eased to this fraction of its steepest [-].
FOOT_FRACTION = 0.1


def rim_crossings(signal, centre_px, r_min_px: float, r_max_px: float, *, n_rays: int = 720,
                  smooth_px: float = 1.0, floor: float = 1e-3, fraction: float = 0.5) -> EdgePoints:
    """Image-circle rim along rays: the outermost steep fall of the log signal, at its half level.

    A dim rim (1-2 DN above black at a short exposure), a lens housing glowing beyond the rim at a
    long one, vignetting and clouds inside the disk all scale the signal; the rim is where it falls
    the steepest *relative* to its level. Along each ray (averaged over +-``smooth_px`` across it and
    smoothed by ``smooth_px`` along it) the log signal ``ln(s + floor)`` is differentiated; the
    edge is the outermost run of falls at least ``fraction`` as steep as the steepest in the band
    (the glow beyond a rim, and the dark frame's noise, whose level ``floor`` damps, fall gently),
    located at the crossing of the half level between the maximum within ``6 smooth_px`` inside the
    steepest point and the minimum within ``6 smooth_px`` outside it (the visible rim of a
    blurred step).

    Parameters
    ----------
    signal : ndarray of shape (H, W)
        Linear signal [-].
    centre_px : array_like of shape (2,)
        Rough centre (u, v) [px].
    r_min_px, r_max_px : float
        Radial search band [px].
    n_rays : int
        Rays over 360 deg [-].
    smooth_px : float
        Smoothing scale, e.g. :func:`image_scale_px` [px].
    floor : float
        Level added before the logarithm, a few times the dark frame's noise [-].
    fraction : float
        See above [-].

    Returns
    -------
    EdgePoints
        One point per ray that found a rim (``contrast``: its half-level step, linear).
    """
    s = _float_signal(signal)
    if s.ndim != 2:
        raise InputError(f"signal: expected shape (H, W), got {s.shape}")
    if not r_max_px > r_min_px > 0:
        raise InputError(f"r_min_px, r_max_px: expected 0 < r_min < r_max, got {r_min_px}, {r_max_px}")
    c = np.asarray(centre_px, float)
    radii, ang, p, finite, step = _ray_profiles(s, c, r_min_px, r_max_px, n_rays, float(smooth_px))
    g = np.gradient(np.log(np.maximum(p, 0.0) + float(floor)), step, axis=1)
    nw = max(2, int(round(3.0 * smooth_px / step)))
    pts, angs, cons = [], [], []
    for j in np.flatnonzero(finite):
        gj, pj = g[j], p[j]
        gm = float(np.min(gj))
        if not gm < 0:
            continue
        cand = gj <= fraction * gm
        last = int(np.flatnonzero(cand)[-1])
        first = last
        while first > 0 and cand[first - 1]:
            first -= 1
        e = first + int(np.argmin(gj[first : last + 1]))
        a, b = max(e - 2 * nw, 0), min(e + 2 * nw, len(pj) - 1)
        # The levels on either side are the fall's own feet: where the log slope has eased to
        # ``FOOT_FRACTION`` of its steepest, within the window. A wider level window would reach past
        # a narrow dim band just inside the rim (the ground ring of a FOV > 180 deg lens) into the
        # sky, and put the half level on the horizon instead of the rim.
        # At render scale (1 px smoothing) a foot is also where the slope, easing away from the
        # steepest point, steepens again: the plateau between the rim and a second fall (a ground ring
        # only a few pixels wide). On large images smoothed over several pixels the JPEG noise on a
        # blurred rim's shoulders makes such stops early, and only the eased slope counts (measured
        # on the WAHRSIS images).
        lim = FOOT_FRACTION * gj[e]
        plateau = smooth_px <= 1.0
        i = e
        while i > a and gj[i - 1] < lim and (not plateau or gj[i - 1] >= gj[i]):
            i -= 1
        a = i
        i = e
        while i < b and gj[i + 1] < lim and (not plateau or gj[i + 1] >= gj[i]):
            i += 1
        b = i
        hi, lo = float(np.max(pj[a : e + 1])), float(np.min(pj[e : b + 1]))
        level = 0.5 * (hi + lo)
        sg = pj[a : b + 1] > level
        ch = np.flatnonzero(sg[:-1] & ~sg[1:]) + a
        if len(ch) == 0 or not hi > lo:
            continue
        i = int(ch[np.argmin(np.abs(ch - e))])
        r = radii[i] + (pj[i] - level) / (pj[i] - pj[i + 1]) * step
        pts.append((c[0] + r * math.cos(ang[j]), c[1] + r * math.sin(ang[j])))
        angs.append(ang[j])
        cons.append(hi - lo)
    return EdgePoints(np.array(pts, float).reshape(-1, 2), np.array(angs, float), np.array(cons, float), int(n_rays))


def ray_noise_px(points_px, centre_px) -> float:
    """Scatter of edge points from ray to ray: ``1.4826 MAD(diff r) / sqrt 2`` of neighbouring rays [px].

    Differences of neighbouring rays' radii cancel the rim's shape and a wrong centre, leaving the
    edge noise, so a consensus band can be set from the image itself (its size, blur and noise)
    rather than in fixed pixels.
    """
    p = np.asarray(points_px, float)
    if len(p) < 4:
        return float("nan")
    d = p - np.asarray(centre_px, float)[None, :]
    order = np.argsort(np.arctan2(d[:, 1], d[:, 0]))
    r = np.hypot(d[order, 0], d[order, 1])
    dr = np.diff(r)
    return float(1.4826 * np.median(np.abs(dr - np.median(dr))) / math.sqrt(2.0))


def _fit(points, what, minimum=12, threshold_px=1.5):
    if len(points.points_px) < minimum:
        raise NoDetectionError(
            f"image_uint8: only {len(points.points_px)} {what} edge points found (need {minimum}); no {what} detected"
        )
    try:
        return fit_circle_robust(points.points_px, threshold_px=threshold_px)
    except (DegenerateGeometryError, TooFewPointsError) as exc:
        raise NoDetectionError(f"image_uint8: the {what} edge points do not form a circle ({exc})") from exc


#: Consensus band of the rim points, in units of their ray-to-ray scatter (:func:`ray_noise_px`) [-].
RIM_BAND_SIGMAS = 3.0


def _lit_threshold(lum):
    """(dark level, noise, bright level, lit threshold) of the render-size detection [-]: lit is 2 % of
    the bright level (90th percentile), at least 6 noise standard deviations and 2e-3, above the dark."""
    dark, noise = _dark_level(lum)
    bright = float(np.percentile(lum, 90))
    return dark, noise, bright, dark + max(0.02 * (bright - dark), 6 * noise, 2e-3)


def ray_circle_exit_px(origin, directions, circle: CircleFit) -> np.ndarray:
    """Distance from ``origin`` along unit ``directions`` (N, 2) to where each ray leaves ``circle``
    (the far intersection; the tangent point where the ray misses it) [px]."""
    u = np.asarray(directions, float)
    w = np.asarray(circle.centre, float) - np.asarray(origin, float)
    b = u @ w
    return b + np.sqrt(np.maximum(b * b - float(w @ w) + circle.radius_px ** 2, 0.0))


def _detect_image_circle_small(lum, n_rays, window_px, outermost_fraction):
    """The image circle of a render-sized image (up to 512 px), as tuned on renders."""
    dark, noise, bright, thr = _lit_threshold(lum)
    if not bright > dark + 6 * noise + 1e-4:
        raise NoDetectionError("image_uint8: the image is uniform; no image circle detected")
    big, area = _lit_disk(lum, thr, dark)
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


def detect_image_circle(image_uint8, *, n_rays: int = 720, window_px: float | None = None,
                        outermost_fraction: float = 0.03) -> CircleFit:
    """Image circle of a fisheye image: the edge between the lit disk and the dark frame.

    Up to 512 px (renders) the detection the render systematics were measured with: the lit area
    above a threshold, then the integral edge of :func:`radial_edge_points` within 15 % and 4 % of
    it, RANSAC-fitted with a 1.5 px band. Larger images, and small ones where that finds no circle,
    go through three stages, every length scaled by :func:`image_scale_px` and every level by the
    dark frame's measured noise (:func:`dark_frame_noise`):

    1. the lit area of a block-averaged copy (blocks of ``min(H, W) // 512`` px), thresholded at
       8 noise standard deviations above the dark level: a rough centre and radius;
    2. the rim along ``n_rays`` rays within +-15 % and then +-3 % of it (:func:`rim_crossings`:
       the outermost steep fall of the log signal, so that a rim 1-2 DN above black, a glowing
       lens housing beyond it and vignetting inside it are told apart), fitted by RANSAC with a
       band of :data:`RIM_BAND_SIGMAS` times the points' ray-to-ray scatter (:func:`ray_noise_px`),
       at least 1.5 px;
    3. the sub-pixel integral edge of :func:`radial_edge_points` in a band of
       ``min(4 %, max(5 px, 3 scale, 4 scatter))`` about that circle, refitted the same way. This
       stage is the one tuned on renders (the systematic errors of
       :data:`EDGE_SYSTEMATIC_PX` and the image circle's radius were measured with it); where it
       fails, the stage-2 circle is returned;
    4. on large images (above 1024 px), the visible rim: the circle refitted on the half-level
       crossings of the last fall to the dark frame read from :data:`RIM_SECTORS` sector medians
       (:func:`_refine_on_sector_rims`), which is the same rim on every exposure where the edge
       stages take a housing's edge on one and the glow beyond the rim on another. Only the rim
       band's full-size pixels are sampled, from a float32 luminance.

    Parameters
    ----------
    image_uint8 : ndarray of shape (H, W, 3), uint8
        sRGB image whose image circle lies (at least partly) inside the frame; any size, square
        or not.
    n_rays : int
        Radial profiles [-].
    window_px : float, optional
        Half-width of the integration window of stage 3, and length of its level windows [px].
        Default :func:`image_scale_px` (1 px up to 512 px images): narrow, so that the inside
        level is the ground's where a sliver of dark ground lies just inside the circle (FOV near
        180 deg and a tilted camera).
    outermost_fraction : float
        Stage 3: the edge is the outermost fall at least this fraction as steep as the steepest
        along the ray (a dark ground's fall to black is weak) [-].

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
    scale = image_scale_px(img.shape)
    lum = luminance_linear(img, np.float32 if scale > 1.0 else np.float64)
    window = scale if window_px is None else float(window_px)
    small = None
    if scale <= 1.0:
        # Up to 512 px: the edge detection the render systematics were measured with, kept where
        # the scaled stages find the same rim (a housing's glow or an inner edge can take it).
        try:
            small = _detect_image_circle_small(lum, n_rays, window, outermost_fraction)
        except NoDetectionError:
            small = None
    try:
        fit = _detect_image_circle_scaled(lum, n_rays, window, outermost_fraction, scale)
    except NoDetectionError:
        if small is not None:
            return small
        raise
    if scale > 1.0:
        return _refine_on_sector_rims(lum, fit)
    if small is not None:
        s_ray = ray_noise_px(fit.points_px[fit.inliers], fit.centre)
        tol = max(1.0, 3.0 * s_ray if np.isfinite(s_ray) else 0.0)
        if np.hypot(small.cx - fit.cx, small.cy - fit.cy) <= tol and abs(small.radius_px - fit.radius_px) <= tol:
            return small
        # They disagree: the tuned detection's outermost integral edge took something other than the
        # rim (a housing's glow beyond it, an inner edge), which the scaled stages tell apart; or the
        # scaled stages took the horizon for the rim where a sliver of ground a few pixels wide lies
        # inside it (a tilted FOV 180 deg lens): their smoothing merges the two falls, and the lit
        # ground is left beyond the circle they read.
        # The tuned circle is taken where the scaled stages' points lie on it over a third of the
        # circle or more (the same rim there) and inside it, with lit signal between, elsewhere.
        p = fit.points_px[fit.inliers]
        on = np.abs(np.hypot(p[:, 0] - small.cx, p[:, 1] - small.cy) - small.radius_px) <= RIM_AGREEMENT_PX
        if np.mean(on) >= RIM_AGREEMENT_MIN_SHARE:
            thr = _lit_threshold(lum)[3]
            if _lit_gap_share(lum, thr, inner=fit, outer=small) > \
                    _lit_gap_share(lum, thr, inner=small, outer=fit) + LIT_GAP_MARGIN:
                return small
    return fit


#: Gap between two rim circles, in units of :func:`image_scale_px`, below which a ray does not tell
#: them apart (:func:`_lit_gap_share`) [-].
LIT_GAP_MIN = 0.75
#: Distance from the tuned circle within which a point of the scaled stages reads the same rim [px] ...
RIM_AGREEMENT_PX = 0.5
#: ... and the share of those points that must: the ground sliver of a tilted FOV 180 deg lens, where the
#: scaled stages take the horizon, is wider than a pixel on less than half of the circle; a housing
#: band or glow that the tuned detection takes for the rim (the WAHRSIS cameras' downscaled copies)
#: moves it off the scaled stages' points over most of it (18 % agreed on wahrsis3's medium exposure) [-].
RIM_AGREEMENT_MIN_SHARE = 1.0 / 3.0
#: Share of rays by which one circle must lie inside the lit disk more often than the other before
#: the other is taken as the rim (:func:`detect_image_circle`, up to 512 px): 18 deg of arc, a fifth
#: of the arc the ground sliver of a FOV 180 deg lens tilted by 1.5 deg spans [-].
LIT_GAP_MARGIN = 0.05


def _lit_gap_share(lum, threshold: float, inner: CircleFit, outer: CircleFit, n_rays: int = 360) -> float:
    """Share of rays on which ``outer`` lies beyond ``inner`` with lit signal between them.

    Along rays from ``outer``'s centre, where ``outer`` is more than :data:`LIT_GAP_MIN` beyond
    ``inner``, the median of the signal at a quarter, half and three quarters of the gap is compared
    with ``threshold``, the lit-disk threshold of the render-size detection (:func:`_lit_threshold`). A rim has the dark frame beyond it (a
    glow beyond a rim is a few DN, well below that): a circle with lit signal beyond it on a ray
    lies inside the lit disk there. Rays that leave the frame do not count.
    """
    ang = np.linspace(0.0, 2 * np.pi, int(n_rays), endpoint=False)
    u = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    r_in = ray_circle_exit_px(outer.centre, u, inner)
    gap = outer.radius_px - r_in
    rays = gap > LIT_GAP_MIN * image_scale_px(lum.shape)
    if not rays.any():
        return 0.0
    radii = r_in[rays, None] + gap[rays, None] * np.array([0.25, 0.5, 0.75])[None, :]
    uu = outer.cx + u[rays, :1] * radii
    vv = outer.cy + u[rays, 1:] * radii
    prof = ndimage.map_coordinates(np.asarray(lum, np.float64), [vv.ravel(), uu.ravel()], order=1,
                                   mode="constant", cval=np.nan).reshape(uu.shape)
    lit = np.all(np.isfinite(prof), axis=1) & (np.median(prof, axis=1) > float(threshold))
    return float(lit.sum()) / len(ang)


def _detect_image_circle_scaled(lum, n_rays, window, outermost_fraction, scale):
    """Stages 1-3 of :func:`detect_image_circle` (any image size)."""
    centre, r0 = _rough_disk(lum)
    _, noise = dark_frame_noise(lum)
    # The smoothing averages about (2 scale)^2 pixels: the floor is a few of its noise levels.
    floor = 3.0 * noise / scale + 1e-6
    fit2 = None
    for band in (0.15, 0.03):
        pts = rim_crossings(lum, centre, r0 * (1 - band), r0 * (1 + band), n_rays=n_rays, smooth_px=scale,
                            floor=floor)
        s_ray = ray_noise_px(pts.points_px, centre) if len(pts.points_px) >= 4 else float("nan")
        thr = max(1.5, RIM_BAND_SIGMAS * s_ray) if np.isfinite(s_ray) else 1.5 * scale
        fit2 = _fit(pts, "image-circle", threshold_px=thr)
        centre, r0 = fit2.centre, fit2.radius_px
    s_ray = ray_noise_px(fit2.points_px[fit2.inliers], fit2.centre)
    half = min(0.04 * r0, max(5.0, 3.0 * scale, 4.0 * s_ray if np.isfinite(s_ray) else 0.0))
    try:
        pts = radial_edge_points(lum, centre, r0 - half, r0 + half, n_rays=n_rays, mode="outermost",
                                 window_px=window, level_px=window, outermost_fraction=outermost_fraction,
                                 smooth_px=scale)
        s3 = ray_noise_px(pts.points_px, centre) if len(pts.points_px) >= 4 else float("nan")
        fit3 = _fit(pts, "image-circle", threshold_px=max(1.5, RIM_BAND_SIGMAS * s3) if np.isfinite(s3) else 1.5)
    except NoDetectionError:
        return fit2
    # Stage 3 must find the same rim (within the stage-2 scatter), not a glow or an inner edge.
    tol = max(1.0, 2.0 * (s_ray if np.isfinite(s_ray) else 0.0))
    if np.hypot(fit3.cx - fit2.cx, fit3.cy - fit2.cy) > tol or abs(fit3.radius_px - fit2.radius_px) > tol:
        return fit2
    return fit3


#: Sectors of the visible-rim stage of :func:`detect_image_circle` (large images) [-].
RIM_SECTORS = 144
#: The visible-rim stage stops when the circle moves less than this [px] ...
RIM_REFINE_TOLERANCE_PX = 0.1
#: ... and its result is kept only within this fraction of the radius of the edge stages' circle [-].
RIM_REFINE_MAX_SHIFT = 0.02


def _refine_on_sector_rims(lum, fit: CircleFit, iterations: int = 5) -> CircleFit:
    """Stage 4 of :func:`detect_image_circle` on large images: the circle through the sectors' visible rim.

    A real lens's rim is not one step: on the WAHRSIS cameras the sky ends 30-110 px inside it
    against the dome housing and the buildings (not a circle: its radius varies by sector), a
    band of lens field dimly lit by the housing follows, and only then the fall to the dark
    frame, with a glow of 1-3 DN beyond it at long exposures. The edge stages take the steepest
    log-fall, which is the housing's edge on one exposure and the glow's on another (wahrsis3:
    radius 1482 px on the short exposure, 1468.5 on the others). The visible rim is the last fall
    to the dark frame, read from sector medians exactly as :func:`rim_profiles` reads it (the
    half level between the profile 0.5-1.5 % of the radius inside it and 2-3 % outside it):
    that level scales with the exposure, so the rim's radius does not. The circle is refitted
    (RANSAC, a band of :data:`RIM_BAND_SIGMAS` times the sector rims' scatter, at least 1.5 px)
    on the :data:`RIM_SECTORS` sector rims about the current circle until it moves less than
    :data:`RIM_REFINE_TOLERANCE_PX`. Only the full-size pixels of the rim band are sampled.
    The edge stages' circle is returned where the refit fails or moves further than
    :data:`RIM_REFINE_MAX_SHIFT` of the radius.
    """
    cur = fit
    for _ in range(int(iterations)):
        rp = _rim_profiles_lum(lum, cur.cx, cur.cy, cur.radius_px, n_sectors=RIM_SECTORS)
        ok = np.isfinite(rp.rim_px)
        if ok.sum() < 12:
            return fit
        a = np.radians(rp.angles_deg[ok])
        pts = np.stack([cur.cx + rp.rim_px[ok] * np.cos(a), cur.cy + rp.rim_px[ok] * np.sin(a)], axis=1)
        s_ray = ray_noise_px(pts, cur.centre)
        try:
            new = _fit(EdgePoints(pts, a, np.ones(len(a)), RIM_SECTORS), "image-circle",
                       threshold_px=max(1.5, RIM_BAND_SIGMAS * s_ray) if np.isfinite(s_ray) else 1.5)
        except NoDetectionError:
            return fit
        moved = max(math.hypot(new.cx - cur.cx, new.cy - cur.cy), abs(new.radius_px - cur.radius_px))
        cur = new
        if moved < RIM_REFINE_TOLERANCE_PX:
            break
    if max(math.hypot(cur.cx - fit.cx, cur.cy - fit.cy), abs(cur.radius_px - fit.radius_px)) \
            > RIM_REFINE_MAX_SHIFT * fit.radius_px:
        return fit
    return dataclasses.replace(cur, method=cur.method + "+sector-rim")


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


def circle_above_horizon(fit: CircleFit, camera, *, margin_px: float = 0.05,
                         min_fraction: float = 0.3) -> CircleFit:
    """Image circle refitted on the rim points that have sky, not ground, just inside them.

    A tilted lens of FOV near 180 deg sees a sliver of ground inside the rim on its low side, up to
    ``tilt * R / (fov / 2)`` px wide. Too narrow to be resolved at 128-256 px, it is counted as part of
    the edge: the integral edge of :func:`radial_edge_points` then locates the flux-equivalent step,
    about ``w (1 - G / S)`` px inside the rim (sliver width w, ground level G, sky level S), a bias
    smooth around the ring that moves the centre (rendered sun tracks, equidistant FOV 180 tilted
    1 deg, rim points against the true circle: -0.05 px where the horizon lies 0.15-0.3 px inside the
    rim, -0.10 px at 0.3-0.45 px, -0.18 px at 0.6-0.7 px at 128 px, -0.16 and -0.30 px at 256 px;
    +-0.04 px where it lies outside). With a camera estimate, each point is kept only if the camera's
    rim at the point's position angle, ``margin_px`` inside, sees above the horizon. A ring with ground all round (FOV > 180
    deg) is symmetric and returned unchanged, as is one where fewer than ``min_fraction`` of the
    points (or fewer than 12) would remain.

    Parameters
    ----------
    fit : CircleFit
        Image circle with its points (:func:`detect_image_circle`).
    camera : Camera
        Camera estimate (lens and mount), e.g. a first sun-track fit.
    margin_px : float
        Distance inside the rim that must see the sky [px].
    min_fraction : float
        Least fraction of the inliers to keep for a refit [-].

    Returns
    -------
    CircleFit
        The refitted circle (``points_px`` the original inliers, ``inliers`` those kept), or ``fit``.

    Raises
    ------
    InputError
        A fit without points, or a negative margin.
    """
    if fit.points_px is None:
        raise InputError("fit: the circle fit carries no edge points (points_px is None)")
    if not margin_px >= 0:
        raise InputError(f"margin_px: expected a non-negative distance, got {margin_px!r}")
    p = np.asarray(fit.points_px, float)[np.asarray(fit.inliers, bool)]
    # The direction on the camera's own rim (radius_px - margin about its principal point) at each
    # point's position angle: always inside the lens's field, whatever the detected radius.
    lens = camera.lens
    c0 = np.array([lens.cx, lens.cy])
    d = p - c0[None, :]
    r = np.linalg.norm(d, axis=1)
    q = c0[None, :] + d * ((float(lens.radius_px) - float(margin_px)) / r)[:, None]
    dirs, ok = camera.unproject(q)
    up = np.asarray(ok, bool) & (np.asarray(dirs)[:, 2] > 0)
    if up.all() or up.sum() < max(12, min_fraction * len(p)):
        return fit
    refit = fit_circle_geometric(p, initial=fit, inliers=up)
    return dataclasses.replace(refit, method=fit.method + "+above-horizon")


def edge_centre_sigma_px(fit: CircleFit, sectors: int = 8, floor_px: float = 0.0) -> np.ndarray:
    """Standard errors of a circle's centre from a delete-a-sector jackknife of its edge points [px].

    The edge points' errors are correlated around the ring (a sliver of dark ground inside the image
    circle of a tilted camera, glare of a low sun, trees on the horizon pull whole arcs), so the
    least-squares covariance of :func:`~allsky_core.calibration.circle.fit_circle_geometric`, which
    treats the points as independent, claims 0.01 px where rendered centres are off by up to 0.07 px.
    The ring is cut into ``sectors`` equal sectors (image axes as origin) and refitted without each in
    turn; the grouped jackknife variance ``(G - 1) / G sum_g (c_(g) - c_bar)^2`` (Quenouille 1956,
    Tukey 1958; grouped: Efron and Stein 1981, doi:10.1214/aos/1176345462) is consistent for errors
    that are correlated within a sector and independent between sectors. An error common to all
    sectors is not seen: ``floor_px`` is added in quadrature (see :data:`EDGE_SYSTEMATIC_FLOOR_PX`).

    Parameters
    ----------
    fit : CircleFit
        A fit with its points (:func:`detect_image_circle`, :func:`detect_horizon`).
    sectors : int
        Number of sectors G, at least 4 [-].
    floor_px : float
        Standard error added in quadrature [px].

    Returns
    -------
    ndarray of shape (2,)
        Standard errors of (cx, cy) [px]; never below the fit's own.

    Raises
    ------
    InputError
        ``sectors`` below 4, a negative floor, or a fit without points.
    TooFewPointsError
        Fewer than 4 sectors hold inliers.
    """
    if int(sectors) < 4:
        raise InputError(f"sectors: expected at least 4 sectors, got {sectors!r}")
    if not floor_px >= 0:
        raise InputError(f"floor_px: expected a non-negative standard error, got {floor_px!r}")
    if fit.points_px is None:
        raise InputError("fit: the circle fit carries no edge points (points_px is None)")
    p = np.asarray(fit.points_px, float)[np.asarray(fit.inliers, bool)]
    g = int(sectors)
    phi = np.arctan2(p[:, 1] - fit.cy, p[:, 0] - fit.cx)
    lab = np.floor((phi + math.pi) / (2 * math.pi) * g).astype(int) % g
    filled = [k for k in range(g) if np.any(lab == k)]
    if len(filled) < 4:
        raise TooFewPointsError(f"fit: the edge points fill only {len(filled)} of {g} sectors (need 4)")
    est = []
    for k in filled:
        keep = lab != k
        if keep.sum() < 4:
            continue
        f = fit_circle_geometric(p[keep], initial=fit)
        est.append((f.cx, f.cy))
    est = np.array(est)
    n = len(est)
    jk = np.sqrt((n - 1) / n * np.sum((est - est.mean(axis=0)) ** 2, axis=0))
    own = np.array([fit.sigma_cx, fit.sigma_cy])
    return np.hypot(np.maximum(jk, own), float(floor_px))


@dataclasses.dataclass(frozen=True)
class RimProfiles:
    """Radial brightness profiles across an image circle's rim, one per azimuth sector.

    Attributes
    ----------
    angles_deg : ndarray of shape (S,)
        Middle of each sector, atan2(dv, du) of the image [deg].
    radii_px : ndarray of shape (K,)
        Distances from the circle's centre at which the profiles are sampled [px].
    profiles : ndarray of shape (S, K)
        Median linear luminance over the rays of each sector [-].
    rim_px : ndarray of shape (S,)
        Visible rim of each sector (NaN where none): the outermost crossing, within
        ``-1.5 %..+2 %`` of the radius about itself, of the half level between the profile's median
        ``0.5-1.5 %`` of the radius inside it (the last level before the fall to the dark frame) and
        its median ``2-3 %`` outside it (the dark frame, or a glowing housing), found by fixed-point
        iteration from the circle's radius [px].
    residuals_px : ndarray of shape (S,)
        ``rim_px`` minus the circle's radius [px].
    """

    angles_deg: np.ndarray
    radii_px: np.ndarray
    profiles: np.ndarray
    rim_px: np.ndarray
    residuals_px: np.ndarray


def rim_profiles(image_uint8, circle: CircleFit, *, n_sectors: int = 72, rays_per_sector: int = 9,
                 band: float = 0.04) -> RimProfiles:
    """Rim of an image circle read from sector profiles, to check a fitted circle against.

    Independent of the detectors' edge models: no smoothing or gradient, only the median of the
    linear luminance over ``rays_per_sector`` rays of each of ``n_sectors`` sectors, sampled every
    0.5 px (1 px above 2048 px images) within ``band`` of the circle's radius, and the half-level
    crossing of the last fall to the dark frame (see :class:`RimProfiles`). A sector whose rim is hidden
    (a mast, a housing) shows there as a large residual.

    Parameters
    ----------
    image_uint8 : ndarray of shape (H, W, 3), uint8
        sRGB image.
    circle : CircleFit
        Circle to check (centre and radius) [px].
    n_sectors, rays_per_sector : int
        Sectors over 360 deg and rays averaged in each [-].
    band : float
        Relative half-width of the radial range [-].

    Returns
    -------
    RimProfiles
    """
    img = check_image(image_uint8, "image_uint8")
    return _rim_profiles_lum(luminance_linear(img, np.float32), circle.cx, circle.cy, float(circle.radius_px),
                             n_sectors, rays_per_sector, band)


def rim_circle(rim: RimProfiles, circle: CircleFit, band_px: float = 3.0) -> CircleFit:
    """The circle that best fits a visible rim: what the best possible circle would be.

    The sector rims of :func:`rim_profiles` (read about ``circle``) become points, to which a
    RANSAC circle with a ``band_px`` consensus band is fitted (:func:`fit_circle_robust`), so a
    housing or mast that hides part of the rim drops out. A fitted image circle is as good as the
    rim allows where it lies close to this one; the share of sectors within ``band_px`` of this
    circle is the most any circle reaches on that rim.

    Parameters
    ----------
    rim : RimProfiles
        Sector rims read about ``circle``.
    circle : CircleFit
        The circle the rims were read about (its centre places them) [px].
    band_px : float
        Consensus band [px].

    Returns
    -------
    CircleFit
    """
    ok = np.isfinite(rim.rim_px)
    if ok.sum() < 4:
        raise TooFewPointsError(f"rim: only {int(ok.sum())} sectors show a rim (need 4)")
    th = np.radians(rim.angles_deg[ok])
    pts = np.c_[circle.cx + rim.rim_px[ok] * np.cos(th), circle.cy + rim.rim_px[ok] * np.sin(th)]
    return fit_circle_robust(pts, threshold_px=float(band_px))


def _rim_profiles_lum(lum, cx: float, cy: float, r0: float, n_sectors: int = 72, rays_per_sector: int = 9,
                      band: float = 0.04) -> RimProfiles:
    """:func:`rim_profiles` on a linear luminance image."""
    circle = types.SimpleNamespace(cx=float(cx), cy=float(cy))
    step = 0.5 if min(lum.shape) <= 2048 else 1.0
    radii = np.arange(r0 * (1 - band), r0 * (1 + band), step)
    n_s, n_r = int(n_sectors), int(rays_per_sector)
    width = 2 * np.pi / n_s
    mids = np.arange(n_s) * width
    offs = (np.arange(n_r) - (n_r - 1) / 2.0) / n_r * width
    ang = (mids[:, None] + offs[None, :]).ravel()
    uu = circle.cx + np.cos(ang)[:, None] * radii[None, :]
    vv = circle.cy + np.sin(ang)[:, None] * radii[None, :]
    prof = ndimage.map_coordinates(lum, [vv.ravel(), uu.ravel()], order=1, mode="constant", cval=np.nan,
                                   output=np.float64)
    prof = np.median(prof.reshape(n_s, n_r, len(radii)), axis=1)
    rim = np.full(n_s, np.nan)
    for j in range(n_s):
        p = prof[j]
        if not np.all(np.isfinite(p)):
            continue
        rc = r0
        for _ in range(6):
            inner = p[(radii >= rc - 0.015 * r0) & (radii <= rc - 0.005 * r0)]
            outer = p[(radii >= rc + 0.02 * r0) & (radii <= rc + 0.03 * r0)]
            if len(inner) == 0 or len(outer) == 0:
                rc = np.nan
                break
            hi, lo = float(np.median(inner)), float(np.median(outer))
            if not hi > lo:
                rc = np.nan
                break
            level = 0.5 * (hi + lo)
            near = (radii >= rc - 0.015 * r0) & (radii <= rc + 0.02 * r0)
            idx = np.flatnonzero(near[:-1] & (p[:-1] >= level) & (p[1:] < level))
            if len(idx) == 0:
                rc = np.nan
                break
            i = int(idx[-1])
            new = radii[i] + (p[i] - level) / (p[i] - p[i + 1]) * step
            if abs(new - rc) < 0.05:
                rc = new
                break
            rc = new
        rim[j] = rc
    return RimProfiles(np.degrees(mids), radii, prof, rim, rim - r0)
