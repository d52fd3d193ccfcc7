"""One call from an image and a calibration to masks, segmentation and the three cloud fractions."""

from __future__ import annotations

import dataclasses

import numpy as np

from allsky_core.cloudiness.clearsky_fit import CAMERA_METHODS
from allsky_core.cloudiness.fraction import cloud_fractions
from allsky_core.cloudiness.masks import DEFAULT_ZENITH_MAX_DEG, SkyMasks, sky_masks, sun_position
from allsky_core.cloudiness.overlay import write_overlay_png
from allsky_core.cloudiness.pixelgeometry import as_camera
from allsky_core.cloudiness.segmentation import SegmentationResult, check_image, segment_result
from allsky_core.errors import InputError


@dataclasses.dataclass(frozen=True)
class CloudinessResult:
    """Masks, segmentation and cloud fractions of one frame.

    Attributes
    ----------
    segmentation : SegmentationResult
        Cloud mask with method, threshold and counts.
    masks : SkyMasks
        Horizon, sun and obstacle masks and the valid-sky mask.
    fractions : dict of str to CloudFraction
        ``pixel_count``, ``solid_angle`` and (with a cloud base) ``area``.
    sun_zenith_deg, sun_azimuth_deg : float or None
        Sun position used for the glare mask [deg].
    """

    segmentation: SegmentationResult
    masks: SkyMasks
    fractions: dict
    sun_zenith_deg: float | None = None
    sun_azimuth_deg: float | None = None

    @property
    def cloud_fraction(self) -> float:
        """Hemispheric (solid-angle) cloud fraction [-]."""
        return self.fractions["solid_angle"].cloud_fraction

    @property
    def okta(self) -> int:
        """Hemispheric cloud cover in okta (WMO rounding)."""
        return self.fractions["solid_angle"].okta

    def to_dict(self) -> dict:
        """Plain JSON-able summary (no arrays)."""
        return {
            "method": self.segmentation.method,
            "threshold": self.segmentation.threshold,
            "feature": self.segmentation.feature,
            "segmentation_diagnostics": _jsonable(self.segmentation.diagnostics),
            "mask_counts": self.masks.counts,
            "zenith_max_deg": self.masks.zenith_max_deg,
            "sun": {"zenith_deg": self.sun_zenith_deg, "azimuth_deg": self.sun_azimuth_deg,
                    "pixel": None if self.masks.sun_pixel is None else list(self.masks.sun_pixel)},
            "fractions": {
                k: {"cloud_fraction": v.cloud_fraction, "thesis_cloudiness": v.thesis_cloudiness, "okta": v.okta,
                    "cloudy": v.cloudy, "clear": v.clear, "unit": v.unit, "n_cloud": v.n_cloud,
                    "n_clear": v.n_clear, "cloud_base_height_m": v.cloud_base_height_m,
                    "in_doubt": v.in_doubt, "in_doubt_cloudy": v.in_doubt_cloudy,
                    "sigma_in_doubt": v.sigma_in_doubt}
                for k, v in self.fractions.items()
            },
        }

    def write_overlay(self, path, image_uint8):
        """Write the overlay PNG of this result on ``image_uint8`` (atomically); return the path."""
        return write_overlay_png(
            path, image_uint8, self.segmentation.cloud, horizon=self.masks.horizon, sun=self.masks.sun,
            obstacles=self.masks.obstacles, sun_pixel=self.masks.sun_pixel,
        )


def _jsonable(d):
    out = {}
    for k, v in d.items():
        if isinstance(v, (np.floating, np.integer, np.bool_)):
            v = v.item()
        elif isinstance(v, tuple):
            v = list(v)
        out[k] = v
    return out


def analyse_cloudiness(
    image_uint8,
    camera,
    *,
    method: str = "hyta",
    zenith_max_deg: float = DEFAULT_ZENITH_MAX_DEG,
    sun_zenith_deg: float | None = None,
    sun_azimuth_deg: float | None = None,
    utc: str | None = None,
    latitude_deg: float | None = None,
    longitude_deg: float | None = None,
    station_altitude_m: float = 0.0,
    cloud_base_altitude_m: float | None = None,
    obstacles=None,
    sun_kwargs: dict | None = None,
    clear_library=None,
    **method_params,
) -> CloudinessResult:
    """Masks, segmentation and cloud fractions of one frame.

    The sun position is taken from ``sun_zenith_deg``/``sun_azimuth_deg`` or,
    when those are omitted, computed with NREL's SPA from ``utc`` and the
    station position; with neither there is no sun mask.

    Parameters
    ----------
    image_uint8 : ndarray of uint8, shape (H, W, 3)
        sRGB image [DN].
    camera : Camera or Calibration
        The calibrated camera.
    method : str
        Segmentation method (see :data:`allsky_core.cloudiness.METHODS`).
    zenith_max_deg : float
        Horizon cut [deg].
    sun_zenith_deg, sun_azimuth_deg : float, optional
        Sun position [deg].
    utc : str, optional
        Frame time, ISO 8601 UTC.
    latitude_deg, longitude_deg : float, optional
        Station position [deg].
    station_altitude_m : float
        Station altitude above sea level [m].
    cloud_base_altitude_m : float, optional
        Cloud-base altitude above sea level for the ``area`` fraction [m].
    obstacles : ndarray of bool, shape (H, W), optional
        Fixed-obstacle mask.
    sun_kwargs : dict, optional
        Passed to :func:`~allsky_core.cloudiness.masks.sun_glare_mask`.
    clear_library : ClearSkyLibrary, optional
        For ``method="csl"`` without ``clear_reference``: the entry nearest to
        the sun position is used (Ghonima et al. 2012).
    **method_params
        Passed to the segmentation method.
    """
    cam = as_camera(camera)
    img = check_image(image_uint8)
    if img.shape[:2] != (cam.lens.height, cam.lens.width):
        from allsky_core.errors import ImageShapeError

        raise ImageShapeError(
            f"image: shape {img.shape[:2]} differs from the camera's (H, W) = {(cam.lens.height, cam.lens.width)}"
        )
    if sun_zenith_deg is None and utc is not None:
        if latitude_deg is None or longitude_deg is None:
            raise InputError("latitude_deg, longitude_deg: the sun position from utc needs the station position")
        sun_zenith_deg, sun_azimuth_deg = sun_position(utc, latitude_deg, longitude_deg, station_altitude_m)
    masks = sky_masks(
        cam, image_uint8=img, zenith_max_deg=zenith_max_deg, sun_zenith_deg=sun_zenith_deg,
        sun_azimuth_deg=sun_azimuth_deg, obstacles=obstacles, sun_kwargs=sun_kwargs,
    )
    if method == "csl" and "clear_reference" not in method_params:
        if clear_library is None:
            raise InputError("clear_reference: method 'csl' needs a clear_reference image or a clear_library")
        if sun_zenith_deg is None:
            raise InputError("sun_zenith_deg: choosing a clear_library entry needs the sun position (or utc)")
        method_params = {**method_params, "clear_reference": clear_library.reference(sun_zenith_deg, sun_azimuth_deg)}
    if method in CAMERA_METHODS:
        method_params = {"camera": cam, "sun_zenith_deg": sun_zenith_deg, "sun_azimuth_deg": sun_azimuth_deg,
                         **method_params}
    seg = segment_result(img, method, masks.valid, **method_params)
    diag = {"method": seg.method, "threshold": seg.threshold, **masks.counts}
    fr = cloud_fractions(
        seg.cloud, masks.valid, camera=cam, cloud_base_altitude_m=cloud_base_altitude_m,
        station_altitude_m=station_altitude_m, diagnostics=diag, ambiguous_mask=seg.ambiguous,
    )
    return CloudinessResult(seg, masks, fr, sun_zenith_deg, sun_azimuth_deg)
