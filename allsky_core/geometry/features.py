"""Automatic correspondences between sky images: SIFT with Lowe's ratio test, and optical flow.

The thesis (section 2.2.1.4) had a person click corresponding points and names
automatic matching as the next step; these replace the clicks.

References
----------
Lowe, D. G. (2004). Distinctive image features from scale-invariant keypoints.
IJCV 60(2), 91-110. doi:10.1023/B:VISI.0000029664.99615.94
Bouguet, J.-Y. (2001). Pyramidal implementation of the affine Lucas Kanade
feature tracker. Intel Corporation.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from allsky_core.errors import NoDetectionError
from allsky_core.geometry._common import to_gray_u8


@dataclasses.dataclass(frozen=True)
class Matches:
    """Corresponding pixels in two images.

    Attributes
    ----------
    pixels_a, pixels_b : ndarray of shape (M, 2)
        (u, v) in image A and image B [px].
    score : ndarray of shape (M,)
        Ratio of best to second-best descriptor distance (SIFT), or the
        forward-backward error (optical flow) [-] or [px].
    method : str
        ``"sift"`` or ``"lk"``.
    n_keypoints : tuple of int
        Keypoints found in A and B (SIFT) or corners seeded in A (LK).
    seeded_in : ndarray of int, shape (M,), optional
        0 where the match was seeded in A, 1 where in B
        (:func:`track_lk_both_ways`); None otherwise.
    """

    pixels_a: np.ndarray
    pixels_b: np.ndarray
    score: np.ndarray
    method: str
    n_keypoints: tuple
    seeded_in: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.pixels_a.shape[0])

    def subset(self, keep) -> "Matches":
        keep = np.asarray(keep)
        return dataclasses.replace(
            self, pixels_a=self.pixels_a[keep], pixels_b=self.pixels_b[keep], score=self.score[keep],
            seeded_in=None if self.seeded_in is None else self.seeded_in[keep],
        )


def _enhance(gray: np.ndarray, smooth_px: float = 0.0) -> np.ndarray:
    # Pixel noise (shot noise, render noise) is not shared between images:
    # smooth it away, then bring out the faint cloud texture with CLAHE.
    if smooth_px > 0:
        gray = cv2.GaussianBlur(gray, (0, 0), smooth_px)
    clahe = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(4, 4))
    return clahe.apply(gray)


def _mask_u8(mask, shape, dilate_px: int):
    if mask is None:
        return None
    m = np.asarray(mask, bool).astype(np.uint8) * 255
    if m.shape != shape:
        raise ValueError(f"mask shape {m.shape} does not match image {shape}")
    if dilate_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate_px + 1, 2 * dilate_px + 1))
        m = cv2.dilate(m, k)
    return m


def sift_matches(
    image_a,
    image_b,
    mask_a=None,
    mask_b=None,
    *,
    ratio: float = 0.8,
    n_features: int = 4000,
    contrast_threshold: float = 0.01,
    upscale: float = 2.0,
    mutual: bool = True,
    smooth_px: float = 1.0,
) -> Matches:
    """SIFT keypoints on cloud pixels, matched with Lowe's ratio test.

    Parameters
    ----------
    image_a, image_b : ndarray, shape (H, W) or (H, W, 3)
        Sky images (uint8 or float in [0, 1]) [DN].
    mask_a, mask_b : ndarray of bool, optional
        Where keypoints may lie (cloud pixels), dilated by 2 px so that
        cloud edges count.
    ratio : float
        Lowe's ratio: keep a match whose best descriptor distance is below
        ``ratio`` times the second best [-].
    n_features : int
        Most keypoints per image [-].
    contrast_threshold : float
        SIFT contrast threshold (lower than OpenCV's 0.04: cloud texture is faint) [-].
    upscale : float
        Images are enlarged by this factor before detection (small renders
        have few keypoints otherwise); pixels are reported in the original scale [-].
    mutual : bool
        Keep only matches that are also the best match from B to A.
    smooth_px : float
        Gaussian smoothing before detection [px].

    Returns
    -------
    Matches

    Raises
    ------
    NoDetectionError
        If either image has fewer than 2 keypoints or no match survives.
    """
    ga, gb = _enhance(to_gray_u8(image_a), smooth_px), _enhance(to_gray_u8(image_b), smooth_px)
    ma = _mask_u8(mask_a, ga.shape, 2)
    mb = _mask_u8(mask_b, gb.shape, 2)
    if upscale != 1.0:
        def up(x, interp):
            return None if x is None else cv2.resize(x, None, fx=upscale, fy=upscale, interpolation=interp)
        ga, gb = up(ga, cv2.INTER_CUBIC), up(gb, cv2.INTER_CUBIC)
        ma, mb = up(ma, cv2.INTER_NEAREST), up(mb, cv2.INTER_NEAREST)
    sift = cv2.SIFT_create(nfeatures=n_features, contrastThreshold=contrast_threshold)
    ka, da = sift.detectAndCompute(ga, ma)
    kb, db = sift.detectAndCompute(gb, mb)
    na, nb = len(ka), len(kb)
    if na < 2 or nb < 2 or da is None or db is None:
        raise NoDetectionError(
            f"image_a/image_b: found {na} and {nb} SIFT keypoints on cloud pixels; expected at least 2 in each"
        )
    bf = cv2.BFMatcher(cv2.NORM_L2)
    knn = bf.knnMatch(da, db, k=2)
    best_ba = None
    if mutual:
        best_ba = np.array([m[0].trainIdx for m in bf.knnMatch(db, da, k=1)])
    ia, ib, sc = [], [], []
    for pair in knn:
        if len(pair) < 2:
            continue
        m, n = pair
        if m.distance < ratio * n.distance and (best_ba is None or best_ba[m.trainIdx] == m.queryIdx):
            ia.append(m.queryIdx)
            ib.append(m.trainIdx)
            sc.append(m.distance / max(n.distance, 1e-12))
    if not ia:
        raise NoDetectionError(
            f"image_a/image_b: no SIFT match passed the ratio test {ratio:g} ({na} and {nb} keypoints)"
        )
    # Keypoint coordinates are in pixel-centre convention in the scaled image:
    # u_orig = (u_scaled + 0.5) / s - 0.5.
    pa = np.array([ka[i].pt for i in ia], float)
    pb = np.array([kb[i].pt for i in ib], float)
    pa = (pa + 0.5) / upscale - 0.5
    pb = (pb + 0.5) / upscale - 0.5
    return Matches(pa, pb, np.array(sc), "sift", (na, nb))


def refine_matches_lk(image_a, image_b, matches: Matches, *, window_px: int = 9) -> Matches:
    """Sub-pixel refinement of matched positions in B by pyramidal Lucas-Kanade.

    Starting at the SIFT position, LK moves B's point to the best local
    alignment of a ``window_px`` patch; matches whose refinement fails or moves
    by more than 2 px keep their SIFT position.
    """
    ga, gb = to_gray_u8(image_a), to_gray_u8(image_b)
    p0 = matches.pixels_a.astype(np.float32).reshape(-1, 1, 2)
    p1 = matches.pixels_b.astype(np.float32).reshape(-1, 1, 2).copy()
    p1r, st, _ = cv2.calcOpticalFlowPyrLK(
        ga, gb, p0, p1, winSize=(window_px, window_px), maxLevel=1,
        flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
        criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
    )
    p1r = p1r.reshape(-1, 2).astype(float)
    ok = (st.ravel() == 1) & (np.linalg.norm(p1r - matches.pixels_b, axis=1) < 2.0)
    pb = matches.pixels_b.copy()
    pb[ok] = p1r[ok]
    return dataclasses.replace(matches, pixels_b=pb)


def _lk_forward_backward(g1, g2, p0, window_px, levels, max_fb_error_px):
    """Pyramidal LK from g1 to g2 and back: tracked points, forward-backward errors [px], kept flags."""
    lk = dict(winSize=(window_px, window_px), maxLevel=levels,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.01))
    p1, st, _ = cv2.calcOpticalFlowPyrLK(g1, g2, p0, None, **lk)
    p0b, stb, _ = cv2.calcOpticalFlowPyrLK(g2, g1, p1, None, **lk)
    fb = np.linalg.norm((p0 - p0b).reshape(-1, 2), axis=1)
    return p1, fb, (st.ravel() == 1) & (stb.ravel() == 1) & (fb < max_fb_error_px)


def track_lk(
    image_1,
    image_2,
    mask_1=None,
    *,
    max_corners: int = 800,
    quality: float = 0.005,
    min_distance_px: float = 3.0,
    window_px: int = 15,
    levels: int = 3,
    max_fb_error_px: float = 1.0,
    smooth_px: float = 1.0,
) -> Matches:
    """Track corners of image 1 into image 2 with pyramidal Lucas-Kanade optical flow.

    Corners (Shi-Tomasi) are seeded on ``mask_1`` (cloud pixels); tracks are
    kept when the forward-backward error is below ``max_fb_error_px``.

    Parameters
    ----------
    image_1, image_2 : ndarray
        Consecutive frames of one camera [DN].
    mask_1 : ndarray of bool, optional
        Where to seed corners (cloud pixels).
    max_corners, quality, min_distance_px
        ``cv2.goodFeaturesToTrack`` settings [-, -, px].
    window_px, levels
        LK window [px] and pyramid levels [-].
    max_fb_error_px : float
        Forward-backward consistency limit [px].
    smooth_px : float
        Gaussian smoothing of both frames before tracking [px].

    Raises
    ------
    NoDetectionError
        If no corner is found or no track survives.
    """
    g1, g2 = _enhance(to_gray_u8(image_1), smooth_px), _enhance(to_gray_u8(image_2), smooth_px)
    m = _mask_u8(mask_1, g1.shape, 0)
    p0 = cv2.goodFeaturesToTrack(g1, max_corners, quality, min_distance_px, mask=m, blockSize=5)
    if p0 is None or len(p0) == 0:
        raise NoDetectionError("image_1: no corners found on cloud pixels to track")
    p1, fb, ok = _lk_forward_backward(g1, g2, p0, window_px, levels, max_fb_error_px)
    if not np.any(ok):
        raise NoDetectionError(
            f"image_1/image_2: none of {len(p0)} corners tracked with forward-backward error < {max_fb_error_px:g} px"
        )
    return Matches(p0.reshape(-1, 2)[ok].astype(float), p1.reshape(-1, 2)[ok].astype(float), fb[ok], "lk", (len(p0),))


def track_lk_both_ways(
    image_a,
    image_b,
    seeds_a=None,
    seeds_b=None,
    **track_kw,
) -> Matches:
    """Corners seeded in A tracked into B, and corners seeded in B tracked into A (:func:`track_lk`).

    Both sets are returned as pairs (pixel in A, pixel in B). Used on images
    reprojected onto a common plane (sparse stereo), where a corner of either
    view's cloud outline is a candidate correspondence.

    Parameters
    ----------
    image_a, image_b : ndarray
        The two images [DN].
    seeds_a, seeds_b : ndarray of bool, optional
        Where to seed corners in A and in B; ``seeds_b=None`` tracks one way only.
    **track_kw
        Settings of :func:`track_lk` (window, levels, forward-backward limit, smoothing).

    Returns
    -------
    Matches
        ``method="lk"``; ``score`` is the forward-backward error [px];
        ``n_keypoints`` = (corners seeded in A, corners seeded in B);
        ``seeded_in`` says which.

    Raises
    ------
    NoDetectionError
        If neither direction gives a track.
    """
    parts, n_kp, errors = [], [0, 0], []
    for i, (src, dst, seeds) in enumerate(((image_a, image_b, seeds_a), (image_b, image_a, seeds_b))):
        if i == 1 and seeds_b is None:
            break
        try:
            m = track_lk(src, dst, seeds, **track_kw)
        except NoDetectionError as e:
            errors.append(str(e))
            continue
        n_kp[i] = m.n_keypoints[0]
        parts.append((m.pixels_a, m.pixels_b, m.score, np.full(len(m), i)) if i == 0
                     else (m.pixels_b, m.pixels_a, m.score, np.full(len(m), i)))
    if not parts:
        raise NoDetectionError("image_a/image_b: no corner tracked in either direction (" + "; ".join(errors) + ")")
    return Matches(
        np.concatenate([q[0] for q in parts]),
        np.concatenate([q[1] for q in parts]),
        np.concatenate([q[2] for q in parts]),
        "lk",
        tuple(n_kp),
        np.concatenate([q[3] for q in parts]),
    )


def lk_track_points(image_1, image_2, points_1, *, window_px: int = 15, levels: int = 3,
                    smooth_px: float = 1.0, max_fb_error_px: float = 1.0):
    """Track given points of image 1 into image 2 (pyramidal Lucas-Kanade, no initial flow).

    The frames are prepared as in :func:`track_lk` (smoothing, CLAHE); a
    track counts when LK converges both ways and the forward-backward error
    is below ``max_fb_error_px``.

    Parameters
    ----------
    image_1, image_2 : ndarray
        Images [DN].
    points_1 : array_like of shape (N, 2)
        (x, y) in image 1 [px].
    window_px, levels, smooth_px, max_fb_error_px
        As in :func:`track_lk` [px, -, px, px].

    Returns
    -------
    points_2 : ndarray of shape (N, 2)
        Tracked positions in image 2 [px].
    ok : ndarray of bool, shape (N,)
    """
    p0 = np.asarray(points_1, np.float32).reshape(-1, 1, 2)
    if p0.shape[0] == 0:
        return np.zeros((0, 2)), np.zeros(0, bool)
    g1, g2 = _enhance(to_gray_u8(image_1), smooth_px), _enhance(to_gray_u8(image_2), smooth_px)
    p1, _, ok = _lk_forward_backward(g1, g2, p0, window_px, levels, max_fb_error_px)
    return p1.reshape(-1, 2).astype(float), ok
