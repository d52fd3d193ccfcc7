"""Exposure-bracket fusion with OpenCV: one 8-bit sRGB image from a bracket.

* ``mertens``: :func:`cv2.createMergeMertens` (exposure fusion, Mertens et al. 2007;
  contrast, saturation and well-exposedness weights 1, 1, 1; no exposure times needed),
  the result in [0, 1] clipped and scaled to 8 bit. OpenCV holds every member's float
  Laplacian pyramid and weights at once (2.4-2.8 GB for a 24-MP bracket of three), so images
  taller than :data:`MERTENS_STRIP_ROWS` + 2 :data:`MERTENS_OVERLAP_ROWS` rows are fused in
  horizontal strips, each with that overlap above and below it, and only the strip's core
  kept: memory then grows with the width, not the area. The pyramid's coarsest levels span
  the whole image, so strips are not bit-identical to one pass: on the WAHRSIS brackets
  (5184 x 3456 and 6000 x 4000) they differ from OpenCV's one pass by at most 10 and 6 DN,
  1.4 DN on average, and the peak RSS of the fusion falls from 2.1 and 2.4 GB to 1.3 and 1.6 GB
  (``bench/bench_field.py fusion``; 768 rows of overlap still gave 6 DN at most, 0.9 on average,
  for 2.0 GB). Images up to 2048 rows are fused in one pass, exactly as before. Images wider than
  :data:`MERTENS_MAX_STRIP_WIDTH` (6000 px, the widest sensor the strips were measured on) are
  fused in tiles: each strip cut into columns of at most :data:`MERTENS_TILE_WIDTH` (4096 px),
  the overlap included on both sides: a 61-MP bracket (9504 x 6336) peaked at 3.0 GB in
  ``allsky calibrate`` with full-width strips, 2.1-2.2 GB with 6000-px tiles and 1.9 GB with
  these; the tiles differ from full-width strips by 1.5 DN on average, 13 at most (as the
  strips from one pass), and cost less CPU (``bench/bench_field.py large``).
* ``debevec``: :func:`cv2.createCalibrateDebevec` recovers the camera response from the
  members and their EXIF exposure times, :func:`cv2.createMergeDebevec` merges them to
  relative radiance, and :func:`tonemap_global` maps it to 8 bit (the 99.5th percentile of
  luminance white, then gamma 2.2).

Both take and return RGB (OpenCV's BGR order is handled here). The fused image is a
display product for the estimators' segmentation and calibration, not a radiometric one.
"""

from __future__ import annotations

import contextlib

import numpy as np

from allsky_core.errors import InputError

__all__ = ["FUSION_METHODS", "fuse_bracket", "fuse_mertens", "fuse_debevec"]

#: Luminance percentile that the Debevec tone map makes white [%].
WHITE_PERCENTILE = 99.5

#: The fusion methods a campaign may name (``fuse``), ``none`` keeping one member.
FUSION_METHODS = ("none", "mertens", "debevec")


def _check(images, exposures_s=None):
    if len(images) < 2:
        raise InputError(f"bracket fusion needs at least 2 images, got {len(images)}")
    shapes = {np.asarray(im).shape for im in images}
    if len(shapes) != 1:
        raise InputError(f"bracket members have different shapes {sorted(shapes)}; fusion needs one size")
    for im in images:
        if np.asarray(im).dtype != np.uint8 or np.asarray(im).ndim != 3 or np.asarray(im).shape[2] != 3:
            raise InputError(f"bracket members must be (H, W, 3) uint8, got {np.asarray(im).shape} "
                             f"{np.asarray(im).dtype}")
    if exposures_s is not None:
        t = np.asarray(exposures_s, dtype=np.float64)
        if t.shape != (len(images),) or not np.all(np.isfinite(t)) or np.any(t <= 0):
            raise InputError(f"exposure times must be {len(images)} positive numbers [s], got {exposures_s!r}")


def _to_uint8(x: np.ndarray) -> np.ndarray:
    """[0, 1] float to uint8 by rounding, NaN to 0 (the fusion's one conversion to 8 bit)."""
    x = np.nan_to_num(x, nan=0.0, posinf=1.0, neginf=0.0)
    np.clip(x, 0.0, 1.0, out=x)
    x *= 255.0
    x += 0.5
    return x.astype(np.uint8)


#: Rows of a Mertens strip's core, and of its overlap above and below [px] (module notes).
MERTENS_STRIP_ROWS = 1024
MERTENS_OVERLAP_ROWS = 512
#: Widest image fused in full-width strips; wider ones are fused in tiles (module notes) [px].
MERTENS_MAX_STRIP_WIDTH = 6000
#: Widest tile of such an image, overlap included [px]: its members are larger too, and a
#: 2048 x 4096 tile keeps a 61-MP bracket's fusion about as small as a 24-MP one's strips.
MERTENS_TILE_WIDTH = 4096


@contextlib.contextmanager
def _one_opencv_thread():
    """Run OpenCV on one thread inside the block: its exposure fusion, on several, differs by 1 DN
    from call to call on the same bracket (the downscaled WAHRSIS copies, two threads), and an ingest
    must give the same observation every time. On two cores under load, one thread fused a 1728 x
    2592 bracket in 1.08-1.14 s against 1.00-1.10 s on two."""
    import cv2  # noqa: PLC0415

    n = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(n)


def fuse_mertens(images: list, *, strip_rows: int | None = MERTENS_STRIP_ROWS,
                 overlap_rows: int = MERTENS_OVERLAP_ROWS, max_strip_width: int = MERTENS_MAX_STRIP_WIDTH,
                 tile_width: int = MERTENS_TILE_WIDTH) -> np.ndarray:
    """Mertens exposure fusion of a bracket.

    Parameters
    ----------
    images : list of ndarray of shape (H, W, 3), uint8
        The members, RGB [DN].
    strip_rows, overlap_rows : int
        Images taller than ``strip_rows + 2 overlap_rows`` are fused in strips of ``strip_rows``
        rows, each fused with ``overlap_rows`` more above and below (see the module notes);
        ``strip_rows=None``: one pass whatever the size [px].
    max_strip_width, tile_width : int
        Images wider than ``max_strip_width`` are fused in tiles: each strip in columns of at most
        ``tile_width``, ``overlap_rows`` of them on each side of a tile's core [px].

    Returns
    -------
    ndarray of shape (H, W, 3), uint8
        Fused RGB image [DN].
    """
    import cv2  # noqa: PLC0415

    _check(images)
    with _one_opencv_thread():
        return _fuse_mertens(cv2.createMergeMertens(), images, strip_rows, overlap_rows, max_strip_width, tile_width)


def _fuse_mertens(merge, images, strip_rows, overlap_rows, max_strip_width, tile_width) -> np.ndarray:
    h, w = np.asarray(images[0]).shape[:2]
    wide = strip_rows is not None and w > int(max_strip_width)
    if strip_rows is None or (h <= int(strip_rows) + 2 * int(overlap_rows) and not wide):
        fused = merge.process([np.ascontiguousarray(im[..., ::-1]) for im in images])
        return np.ascontiguousarray(_to_uint8(fused)[..., ::-1])
    ov = int(overlap_rows)
    if int(strip_rows) < 1 or ov < 0:
        raise InputError(f"strip_rows, overlap_rows: expected >= 1 and >= 0 rows, got {strip_rows!r}, {overlap_rows!r}")
    core_w = int(tile_width) - 2 * ov if wide else w
    if core_w < 1:
        raise InputError(f"tile_width: expected more than 2 overlap_rows ({2 * ov} px), got {tile_width!r}")
    out = np.empty(np.asarray(images[0]).shape, np.uint8)
    for r0 in range(0, h, int(strip_rows)):
        r1 = min(h, r0 + int(strip_rows))
        p0, p1 = max(0, r0 - ov), min(h, r1 + ov)
        for c0 in range(0, w, core_w):
            c1 = min(w, c0 + core_w)
            q0, q1 = (max(0, c0 - ov), min(w, c1 + ov)) if wide else (0, w)
            fused = merge.process([np.ascontiguousarray(im[p0:p1, q0:q1, ::-1]) for im in images])
            out[r0:r1, c0:c1] = _to_uint8(fused[r0 - p0: r1 - p0, c0 - q0: c1 - q0])[..., ::-1]
            del fused
    return out


def fuse_debevec(images: list, exposures_s) -> np.ndarray:
    """Debevec radiance merge of a bracket, tone-mapped to 8 bit by :func:`tonemap_global`.

    Parameters
    ----------
    images : list of ndarray of shape (H, W, 3), uint8
        The members, RGB [DN].
    exposures_s : sequence of float
        Their exposure times (EXIF ``ExposureTime``) [s].

    Returns
    -------
    ndarray of shape (H, W, 3), uint8
        Tone-mapped RGB image [DN].
    """
    import cv2  # noqa: PLC0415

    _check(images, exposures_s)
    bgr = [np.ascontiguousarray(im[..., ::-1]) for im in images]
    times = np.asarray(exposures_s, dtype=np.float32)
    with _one_opencv_thread():
        cv2.setRNGSeed(0)  # the response calibration samples pixels at random
        response = cv2.createCalibrateDebevec().process(bgr, times)
        hdr = cv2.createMergeDebevec().process(bgr, times, response)
    del bgr
    return np.ascontiguousarray(tonemap_global(hdr[..., ::-1]))


def tonemap_global(hdr: np.ndarray, white_percentile: float = WHITE_PERCENTILE, gamma: float = 2.2) -> np.ndarray:
    """Global tone map of relative radiance to 8 bit: a white point, then a gamma.

    Parameters
    ----------
    hdr : ndarray of shape (H, W, 3), float
        Relative radiance, any scale [-].
    white_percentile : float
        Percentile of the luminance (Rec. 709 weights) that becomes white [%].
    gamma : float
        Display gamma: ``out = (hdr / white) ** (1 / gamma)`` [-].

    Returns
    -------
    ndarray of shape (H, W, 3), uint8
    """
    x = np.nan_to_num(np.asarray(hdr, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    np.maximum(x, 0.0, out=x)
    lum = x[..., 0] * 0.2126 + x[..., 1] * 0.7152 + x[..., 2] * 0.0722
    step = max(1, int(np.sqrt(lum.size / 1e6)))  # the percentile from about 10^6 pixels
    white = float(np.percentile(lum[::step, ::step], white_percentile))
    del lum
    if not white > 0.0:
        return np.zeros(x.shape, np.uint8)
    x *= 1.0 / white
    np.clip(x, 0.0, 1.0, out=x)
    np.power(x, 1.0 / gamma, out=x)
    return _to_uint8(x)


def fuse_bracket(method: str, images: list, exposures_s=None, *,
                 strip_rows: int | None = MERTENS_STRIP_ROWS) -> np.ndarray:
    """Fuse a bracket by ``method`` (``"mertens"`` or ``"debevec"``); see the module docstring.

    Parameters
    ----------
    method : {"mertens", "debevec"}
    images : list of ndarray of shape (H, W, 3), uint8
        RGB members [DN].
    exposures_s : sequence of float, optional
        Exposure times [s]; required for ``debevec``.
    strip_rows : int or None
        ``mertens``: strip rows for tall images (:func:`fuse_mertens`); None or 0: one pass [px].

    Returns
    -------
    ndarray of shape (H, W, 3), uint8
    """
    if method == "mertens":
        return fuse_mertens(images, strip_rows=strip_rows or None)
    if method == "debevec":
        if exposures_s is None:
            raise InputError("debevec fusion needs the members' exposure times [s]")
        return fuse_debevec(images, exposures_s)
    raise InputError(f"fuse: unknown method {method!r}; expected 'mertens' or 'debevec'")
