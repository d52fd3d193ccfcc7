"""Cloud detection against a clear-sky red/blue ratio fitted to the image itself (``clear_sky_fit``).

The clear-sky-library method of Ghonima et al. (2012) compares each pixel's
red/blue ratio with that of a clear image of the same site and sun position.
Without such a library, this method (ours) fits the clear sky's R/B as a smooth
function of the pixel's zenith angle θ and its angle γ from the sun,

    RBR_clear = a0 + a1 cos θ + a2 cos² θ + a3 cos³ θ + b1 cos γ + b2 cos² γ + b3 exp(-γ / 0.2 rad),

by least squares on the pixels judged clear, starting from the bluest
``seed_percentile`` per cent and iterating: pixels whose R/B exceeds the fit by
more than ``clip_sigma`` robust standard deviations (MAD) are dropped as cloud
and the fit is repeated. A pixel is cloud where its R/B exceeds the fitted
clear sky by more than ``threshold`` (the ΔRBR of :func:`segment_csl`).

When the fitted "clear" sky is itself too red (median above
``overcast_rbr``, far above a clear sky's R/B, Long et al. 2006) there is no
clear sky to fit: the frame is treated as overcast and classified with the
fixed R/B threshold of Long et al. (2006) instead.

References
----------
Ghonima et al. (2012), doi:10.5194/amt-5-2881-2012 (ΔRBR against a clear sky).
Long et al. (2006), doi:10.1175/JTECH1875.1 (R/B of clear sky and cloud, 0.6).
"""

from __future__ import annotations

import math

import numpy as np

from allsky_core.camera import enu_from_zenith_azimuth
from allsky_core.cloudiness.pixelgeometry import as_camera
from allsky_core.cloudiness.segmentation import (
    CSL_THRESHOLD,
    MaskShapeError,
    _prepare,
    _result,
    red_blue_ratio,
    register_method,
)
from allsky_core.errors import InputError

#: A fitted clear-sky R/B above this (median over the valid sky) means no clear sky is left [-].
OVERCAST_RBR = 0.8
#: Fixed R/B threshold used for overcast frames (Long et al. 2006) [-].
OVERCAST_THRESHOLD = 0.6
#: Angular scale of the aureole term [rad].
AUREOLE_RAD = 0.2


def _design(zen, gamma):
    c = np.cos(zen)
    cols = [np.ones_like(c), c, c**2, c**3]
    if gamma is not None:
        cg = np.cos(gamma)
        cols += [cg, cg**2, np.exp(-gamma / AUREOLE_RAD)]
    return np.stack(cols, axis=-1)


def segment_clear_sky_fit(
    image_uint8,
    valid_mask=None,
    *,
    camera,
    sun_zenith_deg: float | None = None,
    sun_azimuth_deg: float | None = None,
    threshold: float = CSL_THRESHOLD,
    overcast_rbr: float = OVERCAST_RBR,
    overcast_threshold: float = OVERCAST_THRESHOLD,
    clip_sigma: float = 2.5,
    seed_percentile: float = 30.0,
    iterations: int = 10,
):
    """Cloud where R/B exceeds a clear-sky R/B fitted to the image by more than ``threshold``.

    Parameters
    ----------
    image_uint8 : ndarray of uint8, shape (H, W, 3)
        sRGB image [DN].
    valid_mask : ndarray of bool, shape (H, W), optional
        Pixels to classify and fit.
    camera : Camera or Calibration
        Gives every pixel's zenith angle (and angle from the sun).
    sun_zenith_deg, sun_azimuth_deg : float, optional
        Sun position [deg]; without it the fit depends on the zenith angle only.
    threshold : float
        ΔRBR above the fitted clear sky that makes a pixel cloud [-].
    overcast_rbr : float
        Median fitted clear-sky R/B above which the frame is overcast [-].
    overcast_threshold : float
        Fixed R/B threshold for overcast frames [-].
    clip_sigma : float
        Pixels above the fit by more than this many robust standard deviations leave the fit [-].
    seed_percentile : float
        The fit starts from the pixels with the lowest R/B up to this percentile [%].
    iterations : int
        Fit-and-clip rounds.
    """
    img, valid = _prepare(image_uint8, valid_mask)
    cam = as_camera(camera)
    if (cam.lens.height, cam.lens.width) != img.shape[:2]:
        raise MaskShapeError(
            f"camera: image shape {img.shape[:2]} differs from the camera's (H, W) = {(cam.lens.height, cam.lens.width)}"
        )
    if not (0.0 < seed_percentile <= 100.0):
        raise InputError(f"seed_percentile: expected 0 < value <= 100 %, got {seed_percentile!r}")
    rbr = red_blue_ratio(img)
    zen, _ = cam.zenith_azimuth_maps()
    gamma = None
    if sun_zenith_deg is not None and sun_azimuth_deg is not None:
        d, ok_d = cam.unproject(cam.lens.pixel_grid())
        s = enu_from_zenith_azimuth(math.radians(sun_zenith_deg), math.radians(sun_azimuth_deg))
        with np.errstate(invalid="ignore"):
            gamma = np.arccos(np.clip(d @ s, -1.0, 1.0))
    ok = valid & np.isfinite(rbr) & np.isfinite(zen)
    if gamma is not None:
        ok &= np.isfinite(gamma)
    n_par = 4 if gamma is None else 7
    if ok.sum() < 4 * n_par:
        raise InputError(f"valid_mask: the clear-sky fit needs at least {4 * n_par} usable pixels, got {int(ok.sum())}")
    r = rbr[ok]
    x = _design(zen[ok], None if gamma is None else gamma[ok])  # the fitted pixels only
    w = r <= np.percentile(r, seed_percentile)
    sigma = float("nan")
    for _ in range(int(iterations)):
        if w.sum() < 2 * n_par:
            break
        # np.compress: the rows of x[w], without boolean indexing's slower gather
        coef, *_ = np.linalg.lstsq(np.compress(w, x, axis=0), np.compress(w, r), rcond=None)
        res = r - x @ coef
        rw = np.compress(w, res)
        med = np.median(rw)
        sigma = 1.4826 * float(np.median(np.abs(rw - med)))
        w_new = res < max(clip_sigma * sigma, 0.02)
        if np.array_equal(w_new, w):
            break
        w = w_new
    model = np.full(rbr.shape, np.nan)
    model[ok] = x @ coef
    level = float(np.median(model[ok]))
    overcast = level > overcast_rbr
    with np.errstate(invalid="ignore"):
        if overcast:
            cloud = rbr > overcast_threshold
            thr = overcast_threshold
        else:
            cloud = (rbr - model) > threshold
            thr = threshold
    cloud &= ok
    return _result(
        "clear_sky_fit", cloud, valid, thr, "R/B" if overcast else "dRBR",
        clear_rbr_median=level, overcast=bool(overcast), n_fit=int(w.sum()), residual_sigma=sigma,
        coefficients=[float(v) for v in coef], uses_sun=gamma is not None,
    )


register_method("clear_sky_fit", segment_clear_sky_fit)

#: Segmentation methods that need the camera (``camera=``) and take the sun position
#: (``sun_zenith_deg``, ``sun_azimuth_deg``).
CAMERA_METHODS = ("clear_sky_fit", "clear_sky_colour")


def camera_method_params(method: str, camera, utc=None, latitude_deg=None, longitude_deg=None,
                         altitude_m: float = 0.0) -> dict:
    """Keyword arguments ``method`` needs beside the image: for :data:`CAMERA_METHODS` the camera
    and, given ``utc`` and the station's position, the sun's position (SPA); none for the others."""
    if method not in CAMERA_METHODS:
        return {}
    params = {"camera": camera}
    if utc is not None and latitude_deg is not None and longitude_deg is not None:
        from allsky_core.cloudiness.masks import sun_position  # noqa: PLC0415

        params["sun_zenith_deg"], params["sun_azimuth_deg"] = sun_position(utc, latitude_deg, longitude_deg,
                                                                             altitude_m)
    return params
