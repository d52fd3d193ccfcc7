"""Cloud detection against a clear sky fitted to the image in colour and brightness (``clear_sky_colour``).

Made for real skies, where a fixed ratio fails: the hazy clear sky of the tropics has a red/blue
ratio of 0.80-0.88 (above the 0.6 of Long et al. 2006), the circumsolar sky is bright and nearly
white but clear, and cloud bases are dark grey. Per image and camera, the method fits the clear
sky's normalised blue-red ratio NBRR = (B - R)/(B + R) (Li et al. 2011) and its log brightness
ln V (V = max(R, G, B)) as smooth functions of the pixel's zenith angle θ and its angle γ from
the sun,

    f(θ, γ) = a0 + a1 cos θ + a2 cos² θ + a3 cos³ θ + b1 cos γ + b2 cos² γ
              + b3 exp(-γ / 0.2 rad) + b4 exp(-γ / 0.05 rad),

by least squares on the pixels judged clear: the start is the bluest ``seed_percentile`` per cent
of every (θ, γ) bin (15° × 10°), so that the circumsolar sky is in the fit from the first round;
then pixels whose NBRR is below the fit by more than ``clip_sigma`` robust standard deviations
(MAD of the fit residuals, the image's own spread) leave the fit, and it is repeated.

The aureole terms may only make the sky whiter (b3, b4 <= 0 in NBRR) and brighter (>= 0 in
ln V) toward the sun, as forward scattering does. Unconstrained, the narrow term fitted on the
sky a few degrees out extrapolated towards the sun to a sky bluer than any pixel there; the
one-sided clip then dropped the circumsolar pixels from the fit ring by ring (b4 rising from
0.5 to 2.7 over the 15 rounds on ``equidistant-1000``), and the 0-8° around the sun became
cloud: 12.1 % of the clear pixels within 20° of the sun on the 32 reference frames
(``clear_sky_fit`` 0.24 %), 1.4 % with the constraint, 0.23 % with the saturated sun left out
(``bench/bench_render_segmentation.py``).
On a real sky the glare mask removes the disc and the residual spread is wider, so the
runaway was milder there; the constraint also raised the labelled accuracy
(``bench/bench_real_segmentation.py``, sky+cloud, wahrsis3 94.7 -> 94.9 %, wahrsis4
89.5 -> 91.2 %).

With the sun's position given, pixels with every channel saturated that are connected to the
sun's disc (the sun and its bloom, as in :func:`allsky_core.cloudiness.sun_glare_mask` but not
grown) neither enter the fit nor are classified: a clipped pixel is white whatever it shows, so
its NBRR says nothing of cloud. Callers that pass the glare mask in ``valid_mask`` (the real-sky
labels' scoring) see no change; the estimate pipeline passes the view cone only, and there the
rendered sun's disc, 18-46 px per 256 px frame, had been cloud.

A pixel is cloud where

* its NBRR is below ``grey_nbrr + blend (NBRR_clear - grey_nbrr)``: nearer a neutral grey
  (clouds scatter without colour) than the clear sky's colour at that place, with the margin
  scaled by the clear sky's own blueness (small in the whitish circumsolar sky, large near the
  zenith); or
* it is darker than the clear sky there by more than the factor ``dark_ratio`` and its NBRR is
  below ``grey_nbrr + dark_blend (NBRR_clear - grey_nbrr)``: a dark grey cloud base.

Where no clear sky is left (the fitted clear NBRR, median over the usable sky, below
``overcast_nbrr``: the "clear" fit has landed on grey cloud) the frame is overcast and is
classified with HYTA's fixed threshold instead (cloud where NBRR < 0.25, i.e. R/B > 0.6, Long
et al. 2006).

Pixels whose NBRR lies within one robust standard deviation of the clear sky's fit residuals
(the image's own scatter of clear NBRR) of the colour line are returned as ``ambiguous``: either
class is plausible for them, and the cloud fraction's sigma counts them as pixels in doubt
(:func:`allsky_core.cloudiness.fraction.cloud_fraction`).

The thresholds were chosen on the hand labels of one real camera (WAHRSIS 3, Singapore) and
checked on the other (WAHRSIS 4) and on the rendered fixtures; see
``bench/bench_real_segmentation.py``.

References
----------
Li, Q., Lu, W. and Yang, J. (2011), doi:10.1175/JTECH-D-11-00009.1 (NBRR).
Ghonima et al. (2012), doi:10.5194/amt-5-2881-2012 (comparison with a clear sky at the same place).
"""

from __future__ import annotations

import math

import numpy as np

from allsky_core.camera import enu_from_zenith_azimuth
from allsky_core.cloudiness.pixelgeometry import as_camera
from allsky_core.cloudiness.segmentation import (
    HYTA_FIXED_THRESHOLD,
    MaskShapeError,
    _prepare,
    _result,
    register_method,
)
from allsky_core.errors import InputError

#: NBRR of a neutral grey cloud [-].
GREY_NBRR = 0.0
#: Fraction of the way from grey to the clear sky's NBRR below which a pixel is cloud [-].
BLEND = 0.6
#: A pixel darker than the clear sky by this factor is a dark cloud base if also less blue ... [-].
DARK_RATIO = 0.7
#: ... than this fraction of the way from grey to the clear sky's NBRR [-].
DARK_BLEND = 0.85
#: A median fitted clear-sky NBRR below this means no clear sky is left (overcast) [-].
OVERCAST_NBRR = 0.03
#: Channel level counted as saturated (as :func:`allsky_core.cloudiness.sun_glare_mask`) [DN].
SATURATION_DN = 250
#: Saturated pixels connected to this disc around the sun, and within SUN_SEARCH_DEG of it, are the sun [deg].
SUN_CORE_DEG = 3.0
SUN_SEARCH_DEG = 25.0
#: Pixels beyond this zenith angle take no part in the fit (haze band, obstacles) [deg].
FIT_ZENITH_MAX_DEG = 75.0


def _design(zen, gamma):
    c = np.cos(zen)
    cols = [np.ones_like(c), c, c**2, c**3]
    if gamma is not None:
        cg = np.cos(gamma)
        cols += [cg, cg**2, np.exp(-gamma / 0.2), np.exp(-gamma / 0.05)]
    return np.stack(cols, axis=-1)


#: Columns of the two circumsolar (aureole) terms in :func:`_design`.
_AUREOLE = (6, 7)


def _fit(x, y, w, sign: int):
    """Least squares of ``y[w]`` on ``x[w]``, the aureole coefficients of sign ``sign`` or zero.

    The circumsolar sky is whiter (lower NBRR: ``sign=-1``) and brighter (higher ln V:
    ``sign=+1``) than the sky farther from the sun: forward scattering by aerosols is nearly
    neutral and strongest near the sun, and the sun's disc is white. Without the constraint
    the narrow aureole term, fitted on the sky a few degrees out, can extrapolate to a sky
    bluer and darker than any pixel near the sun, and the one-sided clip then empties the
    circumsolar sky from the fit ring by ring: on the reference renders it took the 4-8 deg
    around the sun for cloud. The constrained problem is solved exactly: the least-squares
    solution on each face of the constraint set, the best feasible one. Solved through the
    normal equations (8 x 8; the design's condition number is about 5e2).
    """
    # np.compress: the same rows as x[w], a few times faster than boolean indexing of a 2-D array
    xw = np.compress(w, x, axis=0)
    yw = np.compress(w, y)
    g = xw.T @ xw
    b = xw.T @ yw
    coef = np.linalg.solve(g, b)
    aur = list(_AUREOLE)
    if x.shape[1] <= max(_AUREOLE) or (sign * coef[aur] >= 0).all():
        return coef
    # each face's squared residual from the normal equations, |y - X c|^2 = y.y - 2 c.b + c.G c,
    # without a pass over the pixels per face
    yy = float(yw @ yw)
    best = None
    for drop in ((_AUREOLE[0],), (_AUREOLE[1],), _AUREOLE):
        keep = [i for i in range(x.shape[1]) if i not in drop]
        c = np.zeros(x.shape[1])
        c[keep] = np.linalg.solve(g[np.ix_(keep, keep)], b[keep])
        if (sign * c[aur] >= 0).all():
            e = yy - 2.0 * float(c @ b) + float(c @ g @ c)
            if best is None or e < best[0]:
                best = (e, c)
    return best[1]


def _sun_saturated(img, gamma):
    """Pixels with every channel saturated that are connected to the sun's disc."""
    from scipy import ndimage  # noqa: PLC0415

    with np.errstate(invalid="ignore"):
        sat = (img.min(axis=2) >= SATURATION_DN) & (gamma <= math.radians(SUN_SEARCH_DEG))
        core = gamma <= math.radians(SUN_CORE_DEG)
    if not (sat & core).any():
        return np.zeros(sat.shape, bool)
    labels, _ = ndimage.label(sat, structure=np.ones((3, 3), bool))
    touching = np.unique(labels[core & sat])
    return np.isin(labels, touching[touching > 0])


def _seed(y, zen, gamma, percentile):
    """The bluest ``percentile`` % of every (15 deg zenith x 10 deg sun-angle) bin."""
    key = np.digitize(zen, np.radians(np.arange(15.0, 90.0, 15.0)))
    if gamma is not None:
        key = key + 10 * np.digitize(gamma, np.radians(np.arange(10.0, 180.0, 10.0)))
    w = np.zeros(y.size, bool)
    order = np.argsort(key, kind="stable")
    cuts = np.flatnonzero(np.diff(key[order])) + 1
    for idx in np.split(order, cuts):
        if idx.size >= 10:
            yb = y[idx]
            w[idx] = yb >= np.percentile(yb, 100.0 - percentile)
    if w.sum() < 10:
        w = y >= np.percentile(y, 100.0 - percentile)
    return w


def segment_clear_sky_colour(
    image_uint8,
    valid_mask=None,
    *,
    camera,
    sun_zenith_deg: float | None = None,
    sun_azimuth_deg: float | None = None,
    blend: float = BLEND,
    grey_nbrr: float = GREY_NBRR,
    dark_ratio: float = DARK_RATIO,
    dark_blend: float = DARK_BLEND,
    overcast_nbrr: float = OVERCAST_NBRR,
    fit_zenith_max_deg: float = FIT_ZENITH_MAX_DEG,
    clip_sigma: float = 2.0,
    seed_percentile: float = 15.0,
    iterations: int = 15,
):
    """Cloud where a pixel is nearer grey than the fitted clear sky's colour, or a dark grey base.

    See the module docstring for the model and the rule.

    Parameters
    ----------
    image_uint8 : ndarray of uint8, shape (H, W, 3)
        sRGB image [DN].
    valid_mask : ndarray of bool, shape (H, W), optional
        Pixels to classify and fit (exclude the sun's glare and obstacles here).
    camera : Camera or Calibration
        Gives every pixel's zenith angle and angle from the sun.
    sun_zenith_deg, sun_azimuth_deg : float, optional
        Sun position [deg]; without it the fit depends on the zenith angle only.
    blend : float
        Cloud where NBRR < grey_nbrr + blend (NBRR_clear - grey_nbrr), 0 < blend < 1 [-].
    grey_nbrr : float
        NBRR of a neutral cloud [-].
    dark_ratio : float
        Brightness ratio to the clear sky below which a pixel may be a dark cloud base [-].
    dark_blend : float
        ... if its NBRR is also below grey_nbrr + dark_blend (NBRR_clear - grey_nbrr) [-].
    overcast_nbrr : float
        Median fitted clear NBRR below which the frame is overcast [-].
    fit_zenith_max_deg : float
        Largest zenith angle of a fitted pixel [deg].
    clip_sigma : float
        Pixels below the fit by more than this many robust standard deviations leave it [-].
    seed_percentile : float
        The fit starts from the bluest pixels of each (zenith, sun angle) bin up to this share [%].
    iterations : int
        Fit-and-clip rounds.

    Raises
    ------
    MaskShapeError
        The image's shape differs from the camera's.
    InputError
        Parameters out of range, or too few usable pixels to fit.
    """
    img, valid = _prepare(image_uint8, valid_mask)
    cam = as_camera(camera)
    if (cam.lens.height, cam.lens.width) != img.shape[:2]:
        raise MaskShapeError(
            f"camera: image shape {img.shape[:2]} differs from the camera's (H, W) = {(cam.lens.height, cam.lens.width)}"
        )
    if not (0.0 < seed_percentile <= 100.0):
        raise InputError(f"seed_percentile: expected 0 < value <= 100 %, got {seed_percentile!r}")
    for name, v in (("blend", blend), ("dark_blend", dark_blend), ("dark_ratio", dark_ratio)):
        if not (np.isfinite(v) and 0.0 < v <= 1.0):
            raise InputError(f"{name}: expected 0 < value <= 1, got {v!r}")
    red, blue = img[..., 0].astype(np.float64), img[..., 2].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        nbrr = (blue - red) / (blue + red)  # normalized_blue_red_ratio, without a float copy of the image
    del red, blue
    with np.errstate(divide="ignore"):
        logv = np.log(np.maximum(img.max(axis=2), 1).astype(np.float64) / 255.0)
    d, _ = cam.unproject(cam.lens.pixel_grid())
    zen = cam.zenith_azimuth_maps()[0]  # kept per camera (read-only), NaN outside the image circle
    gamma = None
    if sun_zenith_deg is not None and sun_azimuth_deg is not None:
        s = enu_from_zenith_azimuth(math.radians(sun_zenith_deg), math.radians(sun_azimuth_deg))
        with np.errstate(invalid="ignore"):
            gamma = np.arccos(np.clip(d @ s, -1.0, 1.0))
    ok = valid & np.isfinite(nbrr) & np.isfinite(zen)
    n_sun_saturated = 0
    if gamma is not None:
        ok &= np.isfinite(gamma)
        sun_sat = _sun_saturated(img, gamma)
        n_sun_saturated = int((sun_sat & ok).sum())
        ok &= ~sun_sat
    with np.errstate(invalid="ignore"):
        fit_ok = ok & (zen <= math.radians(fit_zenith_max_deg))
    # the design only where a pixel is classified (the fit's pixels are among them)
    a = _design(zen[ok], None if gamma is None else gamma[ok])
    n_par = a.shape[-1]
    if fit_ok.sum() < 4 * n_par:
        raise InputError(
            f"valid_mask: the clear-sky fit needs at least {4 * n_par} usable pixels within "
            f"{fit_zenith_max_deg:g} deg of the zenith, got {int(fit_ok.sum())}"
        )
    y = nbrr[fit_ok]
    x = a[fit_ok[ok]]
    w = _seed(y, zen[fit_ok], None if gamma is None else gamma[fit_ok], seed_percentile)
    sigma = float("nan")
    coef = _fit(x, y, w, -1)
    for _ in range(int(iterations)):
        res = y - x @ coef
        rw = np.compress(w, res)
        med = float(np.median(rw))
        sigma = 1.4826 * float(np.median(np.abs(rw - med)))
        w_new = res > -clip_sigma * max(sigma, 1e-3)
        if np.array_equal(w_new, w) or w_new.sum() < 2 * n_par:
            break
        w = w_new
        coef = _fit(x, y, w, -1)
    coef_v = _fit(x, logv[fit_ok], w, 1)
    model = np.full(nbrr.shape, np.nan)
    model_logv = np.full(nbrr.shape, np.nan)
    model[ok] = a @ coef
    model_logv[ok] = a @ coef_v
    level = float(np.median(model[fit_ok]))
    overcast = level < overcast_nbrr
    band = max(sigma, 1e-3) if np.isfinite(sigma) else 1e-3
    with np.errstate(invalid="ignore"):
        if overcast:
            cloud = nbrr < HYTA_FIXED_THRESHOLD
            thr = HYTA_FIXED_THRESHOLD
            ambiguous = np.abs(nbrr - HYTA_FIXED_THRESHOLD) < band
        else:
            span = model - grey_nbrr
            line = grey_nbrr + blend * span
            colour = nbrr < line
            dark = (logv - model_logv < math.log(dark_ratio)) & (nbrr < grey_nbrr + dark_blend * span)
            cloud = colour | dark
            thr = blend
            # within the clear sky's own scatter (1 robust sigma of the fit residuals) of the colour line
            ambiguous = np.abs(nbrr - line) < band
    cloud &= ok
    ambiguous &= ok
    return _result(
        "clear_sky_colour", cloud, valid, thr, "NBRR" if overcast else "NBRR/clear", ambiguous=ambiguous,
        clear_nbrr_median=level, overcast=bool(overcast), n_fit=int(w.sum()), residual_sigma=sigma,
        coefficients=[float(v) for v in coef], brightness_coefficients=[float(v) for v in coef_v],
        uses_sun=gamma is not None, n_sun_saturated=n_sun_saturated, n_dark=int(0 if overcast else (dark & ok & ~colour).sum()),
    )


register_method("clear_sky_colour", segment_clear_sky_colour)
