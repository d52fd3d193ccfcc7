"""Static obstacle mask of a station (masts, housings, buildings, ground) from its images, saved as PNG.

Field software keeps one such mask per station and reuses it (DLR's asi_core does). Here it is
found from one or more images of the station (a bracket, or frames of a day): a pixel is an
obstacle candidate in an image where it does not look like sky or cloud: warmer than neutral
(NBRR = (B - R)/(B + R) below ``warm_nbrr``: lit walls, ground) or very dark (V = max(R, G, B)
below ``dark_fraction`` of the median V of the sky within 45° of the zenith: masts, shadows,
housings); candidates are opened by one pixel (noise), kept only where they are candidates in
every image (clouds move, obstacles do not) and only as regions reaching below
``horizon_zenith_deg`` from the zenith (obstacles stand on the ground; dark cloud bases near the
zenith are not obstacles), and grown by ``grow_px``. Pixels outside the image circle are never obstacles (the horizon
mask covers them). :meth:`ObstacleMask.save` / :meth:`ObstacleMask.load` keep it as a PNG; pass
``ObstacleMask.mask`` as ``obstacles=`` to :func:`~allsky_core.cloudiness.analyse_cloudiness` or
:func:`~allsky_core.cloudiness.sky_masks` to leave those pixels out of every cloud fraction.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import tempfile

import numpy as np
from scipy import ndimage

from allsky_core.cloudiness.errors import MaskShapeError
from allsky_core.cloudiness.pixelgeometry import as_camera
from allsky_core.cloudiness.segmentation import check_image, normalized_blue_red_ratio
from allsky_core.errors import InputError


@dataclasses.dataclass(frozen=True)
class ObstacleMask:
    """A station's static obstacle mask.

    Attributes
    ----------
    mask : ndarray of bool, shape (H, W)
        ``True`` = obstacle (never sky).
    n_images : int
        Images it was made from (0 when loaded from a file).
    """

    mask: np.ndarray
    n_images: int = 0

    @property
    def shape(self):
        """(H, W) [px]."""
        return self.mask.shape

    def save(self, path) -> pathlib.Path:
        """Write the mask as an 8-bit PNG (255 = obstacle, 0 = sky), atomically; return the path."""
        from PIL import Image

        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".png", dir=path.parent)
        os.close(fd)
        try:
            Image.fromarray(np.where(self.mask, 255, 0).astype(np.uint8)).save(tmp, format="PNG")
            os.replace(tmp, path)
        except BaseException:
            pathlib.Path(tmp).unlink(missing_ok=True)
            raise
        return path

    @classmethod
    def load(cls, path, shape=None) -> "ObstacleMask":
        """Read a mask PNG (non-zero = obstacle); check it against ``shape`` (H, W) when given.

        Raises
        ------
        InputError
            The file cannot be read as an image.
        MaskShapeError
            Its shape differs from ``shape``.
        """
        from PIL import Image

        try:
            with Image.open(path) as im:
                arr = np.asarray(im.convert("L")) > 0
        except (OSError, ValueError) as exc:
            raise InputError(f"path: cannot read obstacle mask {path!s}: {exc}") from exc
        if shape is not None and arr.shape != tuple(shape):
            raise MaskShapeError(f"path: obstacle mask {path!s} has shape {arr.shape}, expected {tuple(shape)} (H, W)")
        return cls(arr, 0)


def obstacle_mask_from_images(
    images,
    camera,
    *,
    warm_nbrr: float = -0.03,
    dark_fraction: float = 0.35,
    horizon_zenith_deg: float = 75.0,
    grow_px: int = 1,
) -> ObstacleMask:
    """Static obstacles of a station from one or more of its images (see the module docstring).

    Parameters
    ----------
    images : sequence of ndarray of uint8, shape (H, W, 3)
        sRGB images of the same camera [DN]: a bracket, or frames of a day (more frames: fewer
        false obstacles, as clouds move).
    camera : Camera or Calibration
        Zenith-angle map and image circle.
    warm_nbrr : float
        NBRR below which a pixel is warmer than any cloud (walls, ground) [-].
    dark_fraction : float
        V below this fraction of the median V of the sky within 45 deg of the zenith is too dark
        for the daytime sky [-].
    horizon_zenith_deg : float
        A candidate region is kept only if it reaches beyond this zenith angle [deg].
    grow_px : int
        Dilation of the result [px].

    Raises
    ------
    InputError
        No image.
    MaskShapeError
        An image's shape differs from the camera's.
    """
    cam = as_camera(camera)
    shape = (cam.lens.height, cam.lens.width)
    images = list(images)
    if not images:
        raise InputError("images: expected at least one sky image of the station, got none")
    zen, _ = cam.zenith_azimuth_maps()
    inside = np.isfinite(zen)
    with np.errstate(invalid="ignore"):
        central = inside & (zen <= math.radians(45.0))
        low = inside & (zen >= math.radians(horizon_zenith_deg))
    always = inside.copy()
    st = np.ones((3, 3), bool)
    for i, im in enumerate(images):
        img = check_image(im, name=f"images[{i}]")
        if img.shape[:2] != shape:
            raise MaskShapeError(f"images[{i}]: shape {img.shape[:2]} differs from the camera's (H, W) = {shape}")
        nbrr = normalized_blue_red_ratio(img)
        v = img.max(axis=2).astype(np.float64)
        ref = float(np.median(v[central])) if central.any() else float(np.median(v[inside]))
        with np.errstate(invalid="ignore"):
            cand = (nbrr < warm_nbrr) | (v < dark_fraction * ref)
        cand = ndimage.binary_opening(cand & inside, structure=st)
        always &= cand
    lab, n = ndimage.label(always, structure=st)
    keep = np.unique(lab[low & always])
    mask = np.isin(lab, keep[keep > 0])
    if grow_px > 0:
        mask = ndimage.binary_dilation(mask, structure=st, iterations=int(grow_px))
    return ObstacleMask(mask & inside, len(images))
