"""Cloud masks of the estimate pipeline: one segmentation per frame, shared by every estimator.

The camera-aware segmentations (the default ``clear_sky_colour``, and ``clear_sky_fit``)
need the calibrated camera and the sun position, which the geometry estimators'
``segmentation=`` string cannot carry (they call ``segment(image, method, valid_mask)``).
The pipeline therefore segments each frame once here, with the camera and the sun from
pvlib's SPA (:func:`allsky_core.cloudiness.sun_position`), and registers a lookup method
:data:`FRAME_MASK_METHOD` with :func:`allsky_core.cloudiness.register_method`: called with
one of those frames it returns the stored mask restricted to the estimator's own valid
pixels (view cone, circumsolar disc). Frames are recognised by a digest of their pixels, so
concurrent cases in one worker process never see each other's masks.

Methods that need neither camera nor sun (``hyta``, ``rbr``, ``hsv_thesis``) are used by
name, unchanged.
"""

from __future__ import annotations

import hashlib
import threading

import numpy as np

from allsky_core.errors import InputError

#: Name under which the per-frame lookup is registered as a segmentation method.
FRAME_MASK_METHOD = "harness_frame_mask"


#: Zenith angle up to which the frame is segmented (the estimators cut tighter) [deg].
SEGMENT_ZENITH_MAX_DEG = 85.0

_LOCK = threading.Lock()
_MASKS: dict = {}
_REGISTERED = False


def frame_key(image) -> str:
    """Digest of an image's shape, dtype and pixels (identifies a frame across copies)."""
    a = np.ascontiguousarray(image)
    h = hashlib.blake2b(digest_size=16)
    h.update(str((a.shape, a.dtype.str)).encode())
    h.update(a.tobytes())
    return h.hexdigest()


def _lookup(image_uint8, valid_mask=None, **params):
    from allsky_core.cloudiness import SegmentationResult  # noqa: PLC0415

    key = frame_key(image_uint8)
    with _LOCK:
        entry = _MASKS.get(key)
    if entry is None:
        raise InputError(f"segmentation {FRAME_MASK_METHOD!r}: this image was not segmented by the pipeline "
                         "(call FrameMasks.add first)")
    cloud, method = entry
    valid = np.ones(cloud.shape, bool) if valid_mask is None else np.asarray(valid_mask, bool)
    if valid.shape != cloud.shape:
        raise InputError(f"valid_mask: shape {valid.shape} differs from the frame's {cloud.shape}")
    c = cloud & valid
    nc = int(c.sum())
    return SegmentationResult(cloud=c, valid=valid, method=method, threshold=float("nan"), feature="stored",
                              n_cloud=nc, n_clear=int(valid.sum()) - nc, diagnostics={"stored_method": method})


def _register() -> None:
    global _REGISTERED
    if _REGISTERED:
        return
    from allsky_core.cloudiness import register_method  # noqa: PLC0415

    register_method(FRAME_MASK_METHOD, _lookup)
    _REGISTERED = True


def segment_frame(image, camera, method: str, *, utc=None, latitude_deg=None, longitude_deg=None,
                  altitude_m: float = 0.0, zenith_max_deg: float = SEGMENT_ZENITH_MAX_DEG) -> np.ndarray:
    """Cloud mask (True = cloud) of one frame with ``method``, given the camera and the sun from SPA.

    Parameters
    ----------
    image : ndarray of uint8, shape (H, W, 3)
        sRGB frame [DN].
    camera : Camera or Calibration
        The station's calibrated camera.
    method : str
        Segmentation method of :data:`allsky_core.cloudiness.METHODS`.
    utc : str, optional
        Frame time, ISO 8601 UTC (sun position for the camera-aware segmentations).
    latitude_deg, longitude_deg : float, optional
        Station position [deg].
    altitude_m : float
        Station altitude above sea level [m].
    zenith_max_deg : float
        Pixels beyond this zenith angle are not classified [deg].
    """
    from allsky_core.cloudiness import camera_method_params, segment  # noqa: PLC0415

    cam = getattr(camera, "camera", camera)
    zen, _ = cam.zenith_azimuth_maps()
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(zen) & (np.degrees(zen) < zenith_max_deg)
    params = camera_method_params(method, cam, utc, latitude_deg, longitude_deg, altitude_m)
    return np.asarray(segment(image, method=method, valid_mask=valid, **params), bool)


class FrameMasks:
    """The masks of one pipeline run; :meth:`close` forgets them (use as a context manager)."""

    def __init__(self):
        _register()
        self._keys: list = []

    def add(self, image, mask, method: str) -> str:
        """Store ``mask`` for ``image``; returns the segmentation name to pass to the estimators."""
        m = np.asarray(mask, bool)
        if m.shape != np.shape(image)[:2]:
            raise InputError(f"mask: shape {m.shape} differs from the image's {np.shape(image)[:2]}")
        key = frame_key(image)
        with _LOCK:
            _MASKS[key] = (m, method)
        self._keys.append(key)
        return FRAME_MASK_METHOD

    def close(self) -> None:
        with _LOCK:
            for k in self._keys:
                _MASKS.pop(k, None)
        self._keys = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
