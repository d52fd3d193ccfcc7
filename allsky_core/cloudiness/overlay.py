"""Overlay picture: the cloud mask drawn on the image, with the horizon, sun and obstacle masks shown.

Colours: cloud tinted red, excluded horizon darkened, sun-glare region yellow
with its outline, obstacles magenta, the sun pixel marked by a cross.
"""

from __future__ import annotations

import os
import pathlib
import tempfile

import numpy as np

from allsky_core.cloudiness.segmentation import check_image, check_mask
from allsky_core.errors import InputError

CLOUD_RGB = (255, 40, 40)
SUN_RGB = (255, 230, 0)
OBSTACLE_RGB = (255, 0, 255)


def _blend(out, mask, rgb, alpha):
    if mask.any():
        out[mask] = (1.0 - alpha) * out[mask] + alpha * np.asarray(rgb, float)


def overlay_image(image_uint8, cloud_mask, *, horizon=None, sun=None, obstacles=None, sun_pixel=None,
                  alpha: float = 0.45) -> np.ndarray:
    """The overlay as an RGB uint8 array of shape (H, W, 3).

    Parameters
    ----------
    image_uint8 : ndarray of uint8, shape (H, W, 3)
        sRGB image [DN].
    cloud_mask : ndarray of bool, shape (H, W)
        ``True`` = cloud.
    horizon, sun, obstacles : ndarray of bool, shape (H, W), optional
        Exclusion masks (``True`` = excluded).
    sun_pixel : (float, float), optional
        Sun (u, v) [px].
    alpha : float
        Opacity of the cloud tint, 0 to 1 [-].
    """
    import cv2

    img = check_image(image_uint8, colour=False)
    shape = img.shape[:2]
    cloud = check_mask(cloud_mask, shape, name="cloud_mask")
    hz = np.zeros(shape, bool) if horizon is None else check_mask(horizon, shape, name="horizon")
    sn = np.zeros(shape, bool) if sun is None else check_mask(sun, shape, name="sun")
    ob = np.zeros(shape, bool) if obstacles is None else check_mask(obstacles, shape, name="obstacles")
    out = img.astype(np.float64)
    _blend(out, cloud & ~hz & ~sn & ~ob, CLOUD_RGB, alpha)
    out[hz] *= 0.3
    _blend(out, sn & ~hz, SUN_RGB, 0.5)
    _blend(out, ob & ~hz, OBSTACLE_RGB, 0.6)
    res = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    res = np.ascontiguousarray(res)
    for m, rgb in ((hz, (255, 255, 255)), (sn, SUN_RGB)):
        if m.any() and not m.all():
            contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(res, contours, -1, rgb, 1)
    if sun_pixel is not None:
        u, v = (int(round(x)) for x in sun_pixel)
        size = max(3, min(shape) // 40)
        cv2.drawMarker(res, (u, v), (255, 128, 0), cv2.MARKER_CROSS, size, 1)
    return res


def write_overlay_png(path, image_uint8, cloud_mask, **kwargs) -> pathlib.Path:
    """Write :func:`overlay_image` as a PNG atomically (temporary file, then rename); return the path.

    Keyword arguments are those of :func:`overlay_image`.
    """
    import cv2

    path = pathlib.Path(path)
    if path.suffix.lower() != ".png":
        raise InputError(f"path: expected a .png file name, got {str(path)!r}")
    rgb = overlay_image(image_uint8, cloud_mask, **kwargs)
    ok, buf = cv2.imencode(".png", rgb[..., ::-1])
    if not ok:
        raise InputError(f"path: PNG encoding failed for {str(path)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(buf.tobytes())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
