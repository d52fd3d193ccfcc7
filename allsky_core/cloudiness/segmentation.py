"""Sky/cloud segmentation of 8-bit all-sky images.

Every method maps an ``uint8`` image of shape (H, W, 3) (sRGB, channels R, G, B)
to a boolean mask of shape (H, W), ``True`` = cloud. Methods are registered in
:data:`METHODS` under their names and compared through :func:`segment` (bare
mask) or :func:`segment_result` (mask plus diagnostics).

Pixels outside ``valid_mask`` are never cloud (``False``) and are excluded from
any statistic a method computes (automatic thresholds, bimodality).

References
----------
Thesis, section 2.2.5 and 3.1.6, Appendix A lines 257-279 (HSV rule).
Long, C. N., Sabburg, J. M., Calbó, J. and Pagès, D. (2006). Retrieving cloud
characteristics from ground-based daytime color all-sky images. J. Atmos.
Oceanic Technol. 23, 633-652. doi:10.1175/JTECH1875.1
Li, Q., Lu, W. and Yang, J. (2011). A hybrid thresholding algorithm for cloud
detection on ground-based color images. J. Atmos. Oceanic Technol. 28,
1286-1296. doi:10.1175/JTECH-D-11-00009.1
Li, C. H. and Lee, C. K. (1993). Minimum cross entropy thresholding. Pattern
Recognition 26(4), 617-625. doi:10.1016/0031-3203(93)90115-D
Ghonima, M. S., Urquhart, B., Chow, C. W., Shields, J. E., Cazorla, A. and
Kleissl, J. (2012). A method for cloud detection and opacity classification
based on ground based sky imagery. Atmos. Meas. Tech. 5, 2881-2892.
doi:10.5194/amt-5-2881-2012
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from allsky_core.cloudiness.errors import BlackFrameError, ColourRequiredError, MaskShapeError
from allsky_core.errors import ImageShapeError, InputError

#: A frame whose every usable pixel has all channels at or below this level is black [DN].
BLACK_LEVEL_DN = 2


@dataclasses.dataclass(frozen=True)
class SegmentationResult:
    """A cloud mask and how it was obtained.

    Attributes
    ----------
    cloud : ndarray of bool, shape (H, W)
        ``True`` = cloud; always ``False`` outside ``valid``.
    valid : ndarray of bool, shape (H, W)
        Pixels that were classified.
    method : str
        Registered name of the method.
    threshold : float
        Threshold that was applied, in the method's feature (see ``feature``) [-].
    feature : str
        The quantity thresholded (``"R/B"``, ``"NBRR"``, ``"HSV"``, ``"dRBR"``).
    n_cloud, n_clear : int
        Counts of cloudy and clear valid pixels.
    diagnostics : dict
        Method-specific values (e.g. HYTA's NBRR standard deviation and mode).
    ambiguous : ndarray of bool, shape (H, W), or None
        Valid pixels whose feature lies within the image's own clear-sky scatter of the
        threshold (either class is plausible); None where the method gives no such band.
        :func:`allsky_core.cloudiness.fraction.cloud_fraction` counts them as pixels in doubt.
    """

    cloud: np.ndarray
    valid: np.ndarray
    method: str
    threshold: float
    feature: str
    n_cloud: int
    n_clear: int
    diagnostics: dict = dataclasses.field(default_factory=dict)
    ambiguous: np.ndarray | None = None

    @property
    def cloud_fraction_pixels(self) -> float:
        """Cloudy / (cloudy + clear) valid pixels [-]; NaN when nothing is valid."""
        n = self.n_cloud + self.n_clear
        return self.n_cloud / n if n else float("nan")


# -- input checks ---------------------------------------------------------------------
def check_image(image_uint8, *, colour: bool = True, name: str = "image") -> np.ndarray:
    """Validate an 8-bit colour image and return it as an ndarray.

    Parameters
    ----------
    image_uint8 : array_like of uint8, shape (H, W, 3)
        sRGB image [DN].
    colour : bool
        Require a colour image (not single-channel, not R = G = B everywhere).
    name : str
        Name used in error messages.

    Raises
    ------
    ImageShapeError
        Not a uint8 array of shape (H, W, 3).
    ColourRequiredError
        Single-channel or grey (R = G = B in every pixel) where colour is needed.
    BlackFrameError
        Every pixel is black (checked where colour is needed).
    """
    img = np.asarray(image_uint8)
    if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
        raise ColourRequiredError(
            f"{name}: colour segmentation needs an RGB image of shape (H, W, 3), got a "
            f"single-channel image of shape {img.shape}"
        )
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ImageShapeError(f"{name}: expected an RGB image of shape (H, W, 3), got shape {img.shape}")
    if img.dtype != np.uint8:
        raise ImageShapeError(f"{name}: expected dtype uint8 (8-bit sRGB), got {img.dtype}")
    img = img[..., :3]
    if colour and np.array_equal(img[..., 0], img[..., 1]) and np.array_equal(img[..., 1], img[..., 2]):
        if img.max() <= BLACK_LEVEL_DN:
            raise BlackFrameError(
                f"{name}: all-black frame (every pixel <= {BLACK_LEVEL_DN} DN); expected a daylight sky image"
            )
        raise ColourRequiredError(
            f"{name}: colour segmentation needs an RGB image, got a grey image (R = G = B in every pixel)"
        )
    return img


def check_mask(mask, shape, *, name: str = "valid_mask") -> np.ndarray:
    """Validate a boolean mask against an image shape (H, W); return it as bool.

    Raises
    ------
    MaskShapeError
        Shape differs from ``shape`` or values are not boolean (0/1).
    """
    m = np.asarray(mask)
    if m.shape != tuple(shape):
        raise MaskShapeError(f"{name}: expected a mask of shape {tuple(shape)} (H, W), got {m.shape}")
    if m.dtype != bool:
        if not np.isin(m, (0, 1)).all():
            raise MaskShapeError(f"{name}: expected a boolean (or 0/1) mask, got values of dtype {m.dtype}")
        m = m.astype(bool)
    return m


def _prepare(image_uint8, valid_mask):
    img = check_image(image_uint8)
    h, w = img.shape[:2]
    valid = np.ones((h, w), bool) if valid_mask is None else check_mask(valid_mask, (h, w))
    if not valid.any():
        raise InputError("valid_mask: no pixel is valid; expected at least one True pixel")
    if img[valid].max() <= BLACK_LEVEL_DN:
        raise BlackFrameError(
            f"image: all-black frame (every valid pixel <= {BLACK_LEVEL_DN} DN); expected a daylight sky image"
        )
    return img, valid


def _rgb_float(img):
    f = img.astype(np.float64)  # integer DN values, exact: no rescaling involved
    return f[..., 0], f[..., 1], f[..., 2]


def _result(name, cloud, valid, threshold, feature, ambiguous=None, **diag):
    cloud = np.asarray(cloud, bool) & valid
    nc = int(cloud.sum())
    return SegmentationResult(
        cloud=cloud,
        valid=valid,
        method=name,
        threshold=float(threshold),
        feature=feature,
        n_cloud=nc,
        n_clear=int(valid.sum()) - nc,
        diagnostics=diag,
        ambiguous=None if ambiguous is None else np.asarray(ambiguous, bool) & valid,
    )


# -- feature maps -----------------------------------------------------------------------
def red_blue_ratio(image_uint8) -> np.ndarray:
    """Red/blue ratio R/B of every pixel, shape (H, W) [-]; NaN where R = B = 0, inf where only B = 0."""
    r, _, b = _rgb_float(check_image(image_uint8, colour=False))
    with np.errstate(divide="ignore", invalid="ignore"):
        return r / b


def normalized_blue_red_ratio(image_uint8) -> np.ndarray:
    """Normalised blue-red ratio (B - R) / (B + R) of every pixel, shape (H, W) [-], in [-1, 1]; NaN where R = B = 0.

    Li et al. (2011), eq. 1, doi:10.1175/JTECH-D-11-00009.1.
    """
    r, _, b = _rgb_float(check_image(image_uint8, colour=False))
    with np.errstate(divide="ignore", invalid="ignore"):
        return (b - r) / (b + r)


def rgb_to_hsv_matlab(image_uint8):
    """Hue, saturation, value as Matlab's ``rgb2hsv`` returns them, each in [0, 1] [-].

    Hue is on Matlab's 0-1 scale (hue in degrees / 360); a grey pixel has hue 0
    and saturation 0; a black pixel has saturation 0.
    """
    img = check_image(image_uint8, colour=False)
    r, g, b = (c / 255.0 for c in _rgb_float(img))
    mx = np.maximum(np.maximum(r, g), b)
    mn = np.minimum(np.minimum(r, g), b)
    delta = mx - mn
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(mx > 0, delta / mx, 0.0)
        rc = (g - b) / delta
        gc = 2.0 + (b - r) / delta
        bc = 4.0 + (r - g) / delta
    h = np.where(mx == r, rc, np.where(mx == g, gc, bc))
    h = np.where(delta > 0, np.mod(h / 6.0, 1.0), 0.0)
    return h, s, mx


# -- methods --------------------------------------------------------------------------------
def segment_hsv_thesis(image_uint8, valid_mask=None, *, hue_range=(0.5, 0.6), saturation_min=0.35):
    """The thesis's HSV rule: blue sky is 0.5 < hue < 0.6 and saturation > 0.35; everything else is cloud.

    Thesis section 3.1.6 and Appendix A, lines 257-279 (thresholds chosen by hand
    there; hue on Matlab's 0-1 scale). Not tuned here.

    Parameters
    ----------
    image_uint8 : ndarray of uint8, shape (H, W, 3)
        sRGB image [DN].
    valid_mask : ndarray of bool, shape (H, W), optional
        Pixels to classify.
    hue_range : (float, float)
        Open interval of blue-sky hue, Matlab scale [-].
    saturation_min : float
        Blue sky needs a saturation above this [-].
    """
    img, valid = _prepare(image_uint8, valid_mask)
    h, s, _ = rgb_to_hsv_matlab(img)
    blue = (h > hue_range[0]) & (h < hue_range[1]) & (s > saturation_min)
    return _result(
        "hsv_thesis", ~blue, valid, saturation_min, "HSV",
        hue_range=tuple(hue_range), saturation_min=saturation_min,
    )


def segment_rbr(image_uint8, valid_mask=None, *, threshold=0.6):
    """Fixed red/blue ratio threshold: cloud where R/B > ``threshold``.

    Long et al. (2006), doi:10.1175/JTECH1875.1: clear sky has R/B < 0.6 (their
    fixed threshold, away from the sun).

    Parameters
    ----------
    image_uint8 : ndarray of uint8, shape (H, W, 3)
        sRGB image [DN].
    valid_mask : ndarray of bool, shape (H, W), optional
        Pixels to classify.
    threshold : float
        Red/blue ratio above which a pixel is cloud [-].
    """
    img, valid = _prepare(image_uint8, valid_mask)
    rb = red_blue_ratio(img)
    with np.errstate(invalid="ignore"):
        cloud = rb > threshold
    return _result("rbr", cloud, valid, threshold, "R/B")


#: HYTA's fixed NBRR threshold for unimodal images (R/B = 0.6) [-].
HYTA_FIXED_THRESHOLD = 0.250
#: HYTA: an image whose NBRR standard deviation exceeds this is bimodal [-].
HYTA_STD_THRESHOLD = 0.03


def minimum_cross_entropy_threshold(values, n_bins: int = 256, value_range=(-1.0, 1.0)) -> float:
    """Minimum cross-entropy threshold of a sample (Li and Lee 1993, doi:10.1016/0031-3203(93)90115-D).

    Exhaustive search over the histogram bin edges of the criterion
    η(t) = -m1a log μa - m1b log μb (sums of the values below/above t times the
    log of their means), evaluated on values shifted to be positive.

    Parameters
    ----------
    values : array_like
        Sample (finite values only are used) [-].
    n_bins : int
        Histogram bins.
    value_range : (float, float)
        Histogram range [-].

    Returns
    -------
    float
        The threshold (a bin edge) [-].
    """
    x = np.asarray(values, float)
    x = x[np.isfinite(x)]
    if x.size < 2:
        raise InputError(f"values: minimum cross-entropy thresholding needs >= 2 finite values, got {x.size}")
    lo, hi = value_range
    counts, edges = np.histogram(x, bins=n_bins, range=(lo, hi))
    # Shift so that the lower end of value_range maps to one bin width (the criterion needs
    # positive values and is not shift-invariant: NBRR in [-1, 1] becomes [0, 2]).
    centres = 0.5 * (edges[:-1] + edges[1:]) - lo + (edges[1] - edges[0])
    m0 = np.cumsum(counts).astype(float)
    m1 = np.cumsum(counts * centres)
    m0a, m1a = m0[:-1], m1[:-1]  # classes: bins [0, k] and (k, end]
    m0b, m1b = m0[-1] - m0a, m1[-1] - m1a
    with np.errstate(divide="ignore", invalid="ignore"):
        eta = -m1a * np.log(m1a / m0a) - m1b * np.log(m1b / m0b)
    eta[(m0a == 0) | (m0b == 0)] = np.inf
    if not np.isfinite(eta).any():
        return float(np.median(x))
    k = int(np.argmin(eta))
    return float(edges[k + 1])


def segment_hyta(
    image_uint8,
    valid_mask=None,
    *,
    fixed_threshold=HYTA_FIXED_THRESHOLD,
    std_threshold=HYTA_STD_THRESHOLD,
):
    """Hybrid thresholding (HYTA): cloud where NBRR < threshold.

    Li et al. (2011), doi:10.1175/JTECH-D-11-00009.1: the normalised blue-red
    ratio NBRR = (B - R)/(B + R); an image whose NBRR standard deviation is at
    most ``std_threshold`` is unimodal (clear or overcast) and gets the fixed
    threshold; otherwise it is bimodal and gets the minimum cross-entropy
    threshold (Li and Lee 1993) of its NBRR histogram.

    Parameters
    ----------
    image_uint8 : ndarray of uint8, shape (H, W, 3)
        sRGB image [DN].
    valid_mask : ndarray of bool, shape (H, W), optional
        Pixels to classify (and the only ones in the histogram).
    fixed_threshold : float
        NBRR threshold for unimodal images [-].
    std_threshold : float
        Bimodality criterion on the NBRR standard deviation [-].
    """
    img, valid = _prepare(image_uint8, valid_mask)
    nbrr = normalized_blue_red_ratio(img)
    sample = nbrr[valid & np.isfinite(nbrr)]
    sd = float(np.std(sample)) if sample.size else float("nan")
    bimodal = bool(sd > std_threshold)
    thr = minimum_cross_entropy_threshold(sample) if bimodal else float(fixed_threshold)
    with np.errstate(invalid="ignore"):
        cloud = nbrr < thr
    return _result(
        "hyta", cloud, valid, thr, "NBRR",
        nbrr_std=sd, bimodal=bimodal, std_threshold=std_threshold, fixed_threshold=fixed_threshold,
    )


#: Default ΔRBR above which a pixel is cloud in :func:`segment_csl` (our choice, see its docstring) [-].
CSL_THRESHOLD = 0.10


def segment_csl(image_uint8, valid_mask=None, *, clear_reference, threshold=CSL_THRESHOLD):
    """Clear-sky-library difference: cloud where R/B exceeds the clear sky's R/B by more than ``threshold``.

    Ghonima et al. (2012), doi:10.5194/amt-5-2881-2012: the red/blue ratio of
    each pixel is compared with that of a clear-sky image of the same site,
    camera and sun position (their clear-sky library), which removes the
    brightening towards the sun and the horizon that defeats a fixed ratio.
    The paper also separates thin from thick cloud with a second threshold;
    here only cloud / clear is returned and ``threshold`` is a free parameter.

    Parameters
    ----------
    image_uint8 : ndarray of uint8, shape (H, W, 3)
        sRGB image [DN].
    valid_mask : ndarray of bool, shape (H, W), optional
        Pixels to classify.
    clear_reference : ndarray of uint8, shape (H, W, 3), or ndarray of float, shape (H, W)
        A clear-sky image (or its R/B map), e.g. from :meth:`ClearSkyLibrary.reference`.
    threshold : float
        ΔRBR above which a pixel is cloud [-].
    """
    img, valid = _prepare(image_uint8, valid_mask)
    ref = np.asarray(clear_reference)
    if ref.ndim == 3:
        ref_rbr = red_blue_ratio(check_image(ref, name="clear_reference"))
    elif ref.ndim == 2 and np.issubdtype(ref.dtype, np.floating):
        ref_rbr = ref
    else:
        raise ColourRequiredError(
            f"clear_reference: expected a clear-sky RGB image (H, W, 3) uint8 or an R/B map (H, W) float, "
            f"got shape {ref.shape} dtype {ref.dtype}"
        )
    if ref_rbr.shape != img.shape[:2]:
        raise MaskShapeError(f"clear_reference: expected shape {img.shape[:2]} (H, W), got {ref_rbr.shape}")
    with np.errstate(invalid="ignore"):
        d = red_blue_ratio(img) - ref_rbr
        cloud = d > threshold
    return _result("csl", cloud, valid, threshold, "dRBR")


@dataclasses.dataclass(frozen=True)
class ClearSkyLibrary:
    """Clear-sky R/B maps of one camera indexed by sun position (Ghonima et al. 2012).

    Build it with :meth:`from_images` from clear images (e.g. clear renders of
    the same site); :meth:`reference` returns the map whose sun direction is
    nearest to the requested one.

    Attributes
    ----------
    sun_zenith_deg, sun_azimuth_deg : tuple of float
        Sun position of each entry [deg].
    rbr_maps : tuple of ndarray, shape (H, W)
        Clear-sky red/blue ratio of each entry [-].
    """

    sun_zenith_deg: tuple
    sun_azimuth_deg: tuple
    rbr_maps: tuple

    @classmethod
    def from_images(cls, entries) -> "ClearSkyLibrary":
        """Library from ``[(sun_zenith_deg, sun_azimuth_deg, clear_image_uint8), ...]``."""
        entries = list(entries)
        if not entries:
            raise InputError("entries: expected at least one (sun_zenith_deg, sun_azimuth_deg, image) entry")
        zs, azs, maps = [], [], []
        for i, (z, a, im) in enumerate(entries):
            maps.append(red_blue_ratio(check_image(im, name=f"entries[{i}] image")))
            zs.append(float(z))
            azs.append(float(a))
        if len({m.shape for m in maps}) != 1:
            raise MaskShapeError(f"entries: clear images differ in shape: {sorted({m.shape for m in maps})}")
        return cls(tuple(zs), tuple(azs), tuple(maps))

    def reference(self, sun_zenith_deg: float, sun_azimuth_deg: float) -> np.ndarray:
        """R/B map of the entry whose sun direction is nearest, shape (H, W) [-]."""
        z = np.radians(np.asarray(self.sun_zenith_deg))
        a = np.radians(np.asarray(self.sun_azimuth_deg))
        z0, a0 = np.radians(sun_zenith_deg), np.radians(sun_azimuth_deg)
        cosd = np.cos(z) * np.cos(z0) + np.sin(z) * np.sin(z0) * np.cos(a - a0)
        return self.rbr_maps[int(np.argmax(cosd))]


#: Registered methods: name -> function(image_uint8, valid_mask=None, **params) -> SegmentationResult.
METHODS: dict[str, Callable[..., SegmentationResult]] = {
    "hsv_thesis": segment_hsv_thesis,
    "rbr": segment_rbr,
    "hyta": segment_hyta,
    "csl": segment_csl,
}


def register_method(name: str, function: Callable[..., SegmentationResult]) -> None:
    """Register a segmentation method under ``name`` (overwrites an existing one)."""
    METHODS[name] = function


def segment_result(image_uint8, method: str = "hyta", valid_mask=None, **params) -> SegmentationResult:
    """Segment with a registered method and return the mask with its diagnostics.

    Parameters
    ----------
    image_uint8 : ndarray of uint8, shape (H, W, 3)
        sRGB image [DN].
    method : str
        A key of :data:`METHODS`.
    valid_mask : ndarray of bool, shape (H, W), optional
        Pixels to classify; the others are returned as not cloud.
    **params
        Passed to the method (thresholds, reference image, ...).
    """
    try:
        fn = METHODS[method]
    except KeyError:
        raise InputError(f"method: unknown segmentation method {method!r}; expected one of {sorted(METHODS)}") from None
    return fn(image_uint8, valid_mask, **params)


def segment(image_uint8, method: str = "hyta", valid_mask=None, **params) -> np.ndarray:
    """Cloud mask of an 8-bit sky image: bool array of shape (H, W), ``True`` = cloud.

    See :func:`segment_result` for the parameters; pixels outside ``valid_mask``
    are ``False``.
    """
    return segment_result(image_uint8, method, valid_mask, **params).cloud
