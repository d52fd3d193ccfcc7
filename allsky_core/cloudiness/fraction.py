"""Cloud fraction of a segmented sky image: by pixel count, by area on the cloud-base plane, by solid angle.

All three are ``cloudy / (cloudy + clear)`` over the valid-sky pixels, each
pixel weighted by 1, by its footprint area on the cloud-base plane, or by its
solid angle. The thesis computes the complementary quantity, blue-sky area over
whole-sky area, and calls it *cloudiness* (section 2.2.5, eqs. 2.5 and 2.6;
Appendix A line 315); results keep it as :attr:`CloudFraction.thesis_cloudiness`.

References
----------
Thesis, section 2.2.5, eqs. 2.5 (pixel count) and 2.6 (area), section 3.1.6.
WMO (2017). Manual on Codes, WMO-No. 306, Vol. I.1, code table 2700 (okta:
0 = no cloud, 1 = 1/8 or less but not zero, 7 = 7/8 or more but not 8/8,
8 = fully covered).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from allsky_core.cloudiness.errors import CloudBaseError, MaskShapeError
from allsky_core.cloudiness.pixelgeometry import as_camera, pixel_footprint_areas, pixel_solid_angles
from allsky_core.cloudiness.segmentation import check_mask
from allsky_core.errors import InputError

#: Names of the three definitions.
DEFINITIONS = ("pixel_count", "area", "solid_angle")


def okta(cloud_fraction: float, *, any_cloud: bool | None = None, fully_covered: bool | None = None) -> int:
    """Cloud cover in okta with WMO rounding (code table 2700).

    0 only when there is no cloud at all and 8 only when the sky is fully
    covered; otherwise ``round(8 f)`` limited to 1..7.

    Parameters
    ----------
    cloud_fraction : float
        Cloud fraction, 0 to 1 [-].
    any_cloud, fully_covered : bool, optional
        Whether any pixel is cloudy / every pixel is cloudy; default from ``cloud_fraction``.
    """
    f = float(cloud_fraction)
    if not (np.isfinite(f) and 0.0 <= f <= 1.0):
        raise InputError(f"cloud_fraction: expected a value in [0, 1], got {cloud_fraction!r}")
    any_cloud = f > 0.0 if any_cloud is None else bool(any_cloud)
    fully_covered = f >= 1.0 if fully_covered is None else bool(fully_covered)
    if not any_cloud:
        return 0
    if fully_covered:
        return 8
    return int(min(7, max(1, math.floor(8.0 * f + 0.5))))


@dataclasses.dataclass(frozen=True)
class CloudFraction:
    """Cloud fraction by one definition.

    Attributes
    ----------
    definition : str
        ``"pixel_count"`` (eq. 2.5), ``"area"`` (eq. 2.6) or ``"solid_angle"``.
    cloud_fraction : float
        cloudy / (cloudy + clear) weight [-].
    thesis_cloudiness : float
        The thesis's quantity, blue-sky (clear) weight over whole-sky weight
        (= 1 - ``cloud_fraction``) [-].
    okta : int
        WMO okta of ``cloud_fraction`` (0 only with no cloudy pixel, 8 only with no clear one).
    cloudy, clear : float
        Summed weights: pixels [px], footprint area [m²] or solid angle [sr].
    unit : str
        Unit of ``cloudy`` and ``clear``.
    n_cloud, n_clear, n_excluded : int
        Valid cloudy, valid clear and excluded pixels.
    cloud_base_height_m : float or None
        Height of the cloud-base plane above the camera (``area`` only) [m].
    diagnostics : dict
        Segmentation method, threshold and mask counts when known.
    in_doubt : float
        Share of the valid weight in pixels in doubt (:func:`pixels_in_doubt`) [-].
    sigma_in_doubt : float
        1-sigma of ``cloud_fraction`` from the pixels in doubt, ``in_doubt / sqrt(12)`` [-]
        (see :func:`cloud_fraction`).
    in_doubt_cloudy : float
        The part of ``in_doubt`` the mask calls cloud [-]; the rest it calls clear.
    """

    definition: str
    cloud_fraction: float
    thesis_cloudiness: float
    okta: int
    cloudy: float
    clear: float
    unit: str
    n_cloud: int
    n_clear: int
    n_excluded: int
    cloud_base_height_m: float | None = None
    diagnostics: dict = dataclasses.field(default_factory=dict)
    in_doubt: float = 0.0
    sigma_in_doubt: float = 0.0
    in_doubt_cloudy: float = 0.0

    @property
    def doubt_bounds(self) -> tuple[float, float]:
        """Bounds of the true fraction that the pixels in doubt set: every one called cloud really
        clear, and every one called clear really cloud [-] (see :func:`cloud_fraction`)."""
        return (self.cloud_fraction - self.in_doubt_cloudy,
                self.cloud_fraction + (self.in_doubt - self.in_doubt_cloudy))

    @property
    def clear_fraction(self) -> float:
        """clear / (cloudy + clear) [-] (same value as ``thesis_cloudiness``)."""
        return self.thesis_cloudiness


#: Angular width of a cloud's fringe, where a mask's outline may lie [deg]: the edge ring of
#: :func:`pixels_in_doubt` reaches this far on either side of the outline (at least to the
#: 4-neighbours), :func:`fringe_ring_px`. Set to the one-pixel ring the cloud fraction's interval
#: was validated with at 128 px (1.27 deg per pixel at the zenith, FOV 180 equisolid). A thin
#: fringe is a property of the cloud, not of the pixel: on the integrity study's runs the
#: segmentation's missed-cloud error was the same share of the sky at 128 and 256 px (-1.36 and
#: -1.47 %, 24 frames each, seeds 2001-2012 and 2111-2122) and spread over twice the pixels at
#: 256 px (62 % of it in the first ring at 128 px, 76 % within two at 256 px), so a one-pixel ring
#: covered it at 128 px and half of it at 256 px (the cloud fraction's 95 % interval held 97.6 and
#: 85.6 %).
CLOUD_FRINGE_DEG = 1.25


def fringe_ring_px(camera=None):
    """Reach of the edge ring of :func:`pixels_in_doubt` for ``camera``, per pixel, (H, W) [px]:
    :data:`CLOUD_FRINGE_DEG` over the pixel's pitch (the square root of its solid angle), at least 1
    (1 outside the image circle); 1 without a camera. On a 128 px render it is 1 (the
    4-neighbours) everywhere; on a 256 px one 1.3-2.6 px, larger towards the horizon of a
    stereographic lens, whose pixels span less sky there."""
    if camera is None:
        return 1.0
    with np.errstate(invalid="ignore"):
        return np.fmax(1.0, math.radians(CLOUD_FRINGE_DEG) / np.sqrt(pixel_solid_angles(as_camera(camera))))


def pixels_in_doubt(cloud_mask, valid_mask, ambiguous_mask=None, ring_px=1.0) -> np.ndarray:
    """Valid pixels whose class is in doubt: the cloud mask's edge, both sides, and ``ambiguous_mask``.

    The edge is every valid cloudy pixel within ``ring_px`` 4-neighbour steps (rounded; a number
    or an (H, W) array, :func:`fringe_ring_px`) of a valid clear pixel and every valid clear pixel
    within as many of a cloudy one: the pixels a cloud outline may cross (mixed pixels, and a
    cloud's thin fringe), whose true class the colour of the pixel cannot tell. At 1 px it is the
    pixels with a 4-neighbour of the other class. ``ambiguous_mask`` adds the pixels the
    segmentation itself calls undecided (e.g. ``clear_sky_colour``'s band around its colour line).
    Shape (H, W) bool.
    """
    from scipy import ndimage  # noqa: PLC0415

    valid = np.asarray(valid_mask, bool)
    cloud = np.asarray(cloud_mask, bool) & valid
    clear = valid & ~cloud
    ring = np.asarray(ring_px, float)
    if ring.ndim not in (0, 2) or (ring.ndim == 2 and ring.shape != valid.shape):
        raise InputError(f"ring_px: expected a number or an array of shape {valid.shape}, got shape {ring.shape}")
    if not np.all(np.where(valid, ring, 1.0) >= 1.0):
        raise InputError(f"ring_px: expected a ring of at least 1 px on every valid pixel, got {np.nanmin(ring)!r}")
    reach = np.where(valid, np.round(ring), 0.0)
    far = np.iinfo(np.int32).max
    to_clear = ndimage.distance_transform_cdt(~clear, metric="taxicab") if clear.any() else np.full(valid.shape, far)
    to_cloud = ndimage.distance_transform_cdt(~cloud, metric="taxicab") if cloud.any() else np.full(valid.shape, far)
    doubt = (cloud & (to_clear <= reach)) | (clear & (to_cloud <= reach))
    if ambiguous_mask is not None:
        doubt |= np.asarray(ambiguous_mask, bool) & valid
    return doubt


def _weights(definition, camera, cloud_base_altitude_m, station_altitude_m):
    if definition == "pixel_count":
        return None, "px", None
    cam = as_camera(camera)
    if definition == "solid_angle":
        return pixel_solid_angles(cam), "sr", None
    if definition == "area":
        if cloud_base_altitude_m is None:
            raise CloudBaseError("cloud_base_altitude_m: the area definition needs a cloud-base altitude [m], got None")
        alt = float(cloud_base_altitude_m)
        if not (np.isfinite(alt) and alt > 0.0):
            raise CloudBaseError(f"cloud_base_altitude_m: expected a finite altitude > 0 m, got {cloud_base_altitude_m!r}")
        h = alt - float(station_altitude_m)
        if not h > 0.0:
            raise CloudBaseError(
                f"cloud_base_altitude_m: {alt:g} m is not above the station altitude {station_altitude_m:g} m"
            )
        return pixel_footprint_areas(cam, h), "m2", h
    raise InputError(f"definition: unknown cloud-fraction definition {definition!r}; expected one of {DEFINITIONS}")


def cloud_fraction(
    cloud_mask,
    valid_mask=None,
    *,
    definition: str = "pixel_count",
    camera=None,
    cloud_base_altitude_m: float | None = None,
    station_altitude_m: float = 0.0,
    diagnostics: dict | None = None,
    ambiguous_mask=None,
) -> CloudFraction:
    """Cloud fraction of a cloud mask by one definition, with its 1-sigma from the pixels in doubt.

    The sigma (``sigma_in_doubt``): the true fraction differs from the mask's by how many of
    the pixels in doubt (:func:`pixels_in_doubt`, its edge ring :func:`fringe_ring_px` wide for
    ``camera``, one pixel without) are classed wrong. Of those on the mask's
    edge, the true outline may lie anywhere from the inner ring (every cloudy edge pixel
    really clear: the fraction is too high by their weight) to the outer ring (every clear
    edge pixel really cloud: too low by theirs), depending on how thin the cloud is at its
    edge, which the image does not give; likewise for the segmentation's ambiguous pixels.
    With only these bounds known (:attr:`CloudFraction.doubt_bounds`), the true fraction is taken
    as uniform between them (GUM, JCGM 100:2008, 4.3.7): a width of the pixels' weight share
    ``d``, a 1-sigma of ``d / sqrt(12)``, and a 95 % interval of that distribution's own, the
    central 95 % of the bounds (the pipeline adds its normal floor,
    :func:`allsky_core.uncertainty.interval_rectangular_normal`), which is not centred on the
    mask's fraction where the two sides' shares differ.
    It holds the segmentation's error on its edges and undecided pixels, not a class error
    of whole clear or cloudy regions, nor the truth's own definition of "cloud".
    On 420 rendered frames of volume cumulus (``bench/bench_cloud_fraction_sigma.py``), 89 % of
    the missed-cloud pixels lay in the outer ring and 99 % of the false-cloud ones in the inner
    ring, and the error left the rings' bounds in 6 frames; it is one-sided there (the thin
    fringe the truth counts as cloud is called clear), so the interval over-covers (rms z 0.7).

    Parameters
    ----------
    cloud_mask : ndarray of bool, shape (H, W)
        ``True`` = cloud (e.g. from :func:`allsky_core.cloudiness.segment`).
    valid_mask : ndarray of bool, shape (H, W), optional
        Usable sky (e.g. :attr:`SkyMasks.valid`); all pixels when omitted
        (``pixel_count`` only; the others also drop pixels outside the image circle).
    definition : str
        ``"pixel_count"`` (thesis eq. 2.5), ``"area"`` (eq. 2.6, footprints on
        the cloud-base plane) or ``"solid_angle"`` (hemispheric cover).
    camera : Camera or Calibration, optional
        Needed for ``area`` and ``solid_angle``.
    cloud_base_altitude_m : float, optional
        Cloud-base altitude above sea level, for ``area`` [m].
    station_altitude_m : float
        Camera altitude above sea level [m].
    diagnostics : dict, optional
        Copied into the result (segmentation method, threshold, ...).
    ambiguous_mask : ndarray of bool, shape (H, W), optional
        Pixels the segmentation leaves undecided (:attr:`SegmentationResult.ambiguous`).

    Raises
    ------
    MaskShapeError
        A mask of the wrong shape.
    CloudBaseError
        ``area`` with a cloud-base altitude <= 0 or not above the station.
    """
    cloud = np.asarray(cloud_mask)
    if cloud.ndim != 2:
        raise MaskShapeError(f"cloud_mask: expected a 2-D mask of shape (H, W), got shape {cloud.shape}")
    cloud = check_mask(cloud, cloud.shape, name="cloud_mask")
    valid = np.ones(cloud.shape, bool) if valid_mask is None else check_mask(valid_mask, cloud.shape)
    if definition != "pixel_count" and camera is None:
        raise InputError(f"camera: the {definition!r} definition needs a Camera or Calibration, got None")
    if camera is not None:
        lens = as_camera(camera).lens
        if (lens.height, lens.width) != cloud.shape:
            raise MaskShapeError(
                f"cloud_mask: shape {cloud.shape} differs from the camera's image (H, W) = {(lens.height, lens.width)}"
            )
    w, unit, h = _weights(definition, camera, cloud_base_altitude_m, station_altitude_m)
    if w is not None:
        valid = valid & np.isfinite(w)
    if not valid.any():
        raise InputError("valid_mask: no valid sky pixel left; expected at least one")
    cl = cloud & valid
    clr = ~cloud & valid
    if w is None:
        cloudy, clear = float(cl.sum()), float(clr.sum())
    else:
        cloudy, clear = float(w[cl].sum()), float(w[clr].sum())
    f = cloudy / (cloudy + clear)
    n_cloud, n_clear = int(cl.sum()), int(clr.sum())
    if ambiguous_mask is not None:
        ambiguous_mask = check_mask(ambiguous_mask, cloud.shape, name="ambiguous_mask")
    doubt = pixels_in_doubt(cloud, valid, ambiguous_mask, fringe_ring_px(camera))
    if w is None:
        in_doubt, in_doubt_cloudy = float(doubt.sum() / valid.sum()), float((doubt & cl).sum() / valid.sum())
    else:
        in_doubt = float(w[doubt].sum() / (cloudy + clear))
        in_doubt_cloudy = float(w[doubt & cl].sum() / (cloudy + clear))
    return CloudFraction(
        definition=definition,
        cloud_fraction=f,
        thesis_cloudiness=clear / (cloudy + clear),
        okta=okta(f, any_cloud=n_cloud > 0, fully_covered=n_clear == 0),
        cloudy=cloudy,
        clear=clear,
        unit=unit,
        n_cloud=n_cloud,
        n_clear=n_clear,
        n_excluded=int(cloud.size - valid.sum()),
        cloud_base_height_m=h,
        diagnostics=dict(diagnostics or {}),
        in_doubt=in_doubt,
        sigma_in_doubt=in_doubt / math.sqrt(12.0),
        in_doubt_cloudy=in_doubt_cloudy,
    )


def cloud_fractions(cloud_mask, valid_mask=None, *, camera=None, cloud_base_altitude_m=None,
                    station_altitude_m: float = 0.0, diagnostics=None, ambiguous_mask=None) -> dict:
    """All definitions that the inputs allow: ``{definition: CloudFraction}``.

    ``area`` is included only with a cloud-base altitude, ``area`` and
    ``solid_angle`` only with a camera. Parameters as :func:`cloud_fraction`.
    """
    out = {}
    for d in DEFINITIONS:
        if d != "pixel_count" and camera is None:
            continue
        if d == "area" and cloud_base_altitude_m is None:
            continue
        out[d] = cloud_fraction(
            cloud_mask, valid_mask, definition=d, camera=camera, cloud_base_altitude_m=cloud_base_altitude_m,
            station_altitude_m=station_altitude_m, diagnostics=diagnostics, ambiguous_mask=ambiguous_mask,
        )
    return out
