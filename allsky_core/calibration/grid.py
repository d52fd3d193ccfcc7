"""Grid calibration: bright markers at known 3-D positions above the camera.

The thesis photographed a grid of points 4 cm apart, 30 cm above the camera
(section 3.1.2.2, figure 3.5) to measure its distance bias. Here the grid is
a calibration target in the sense of seed 001 (ground control points of known
coordinates): markers are detected as blob centroids, put in correspondence
with the known layout by predicting their pixels from a rough camera and
growing the matched set outwards from the zenith, and the camera is fitted
with :func:`allsky_core.calibration.model.select_projection`.

A square grid looks the same after a 90 deg turn, so the heading from a grid
alone is known only modulo 90 deg; the nearest solution to a prior heading
(compass, default 0 deg = north up) is taken.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from allsky_core.calibration.edges import detect_image_circle, luminance_linear
from allsky_core.calibration.model import DEFAULT_CANDIDATES, fit_camera, project_targets, select_projection
from allsky_core.calibration.result import Calibration, calibration_from_fit
from allsky_core.calibration.sun import check_image
from allsky_core.camera import Camera, Mount
from allsky_core.errors import InputError, NoDetectionError, TooFewPointsError
from allsky_core.lens import Lens


@dataclasses.dataclass(frozen=True)
class GridLayout:
    """A square grid of markers above the camera, rows along east-west.

    Defaults are the thesis's set-up (section 3.1.2.2): 4 cm spacing, 30 cm above
    the camera; ``count`` markers per side, centred over the camera.

    Attributes
    ----------
    height_m : float
        Height of the marker plane above the camera's entrance pupil [m].
    spacing_m : float
        Marker spacing [m].
    count : int
        Markers per row and per column [-].
    marker_radius_m : float
        Radius of each (disk) marker; 0 for point targets [m].
    marker_standoff_m : float
        Markers hang this far below the plate at ``height_m`` (``synth.render``
        builds them 1 mm below the plate; 0 for markers printed on it) [m].
    """

    height_m: float = 0.30
    spacing_m: float = 0.04
    count: int = 31
    marker_radius_m: float = 0.006
    marker_standoff_m: float = 0.001

    def __post_init__(self):
        if not self.height_m > 0:
            raise InputError(f"height_m: expected a positive height above the camera, got {self.height_m!r}")
        if not self.spacing_m > 0:
            raise InputError(f"spacing_m: expected a positive spacing, got {self.spacing_m!r}")
        if not (isinstance(self.count, (int, np.integer)) and self.count >= 2):
            raise InputError(f"count: expected an integer >= 2, got {self.count!r}")

    def positions_enu_m(self) -> np.ndarray:
        """Marker centres relative to the camera, ENU, shape (count**2, 3) [m].

        Row-major, rows from north to south, columns from west to east (the order
        of the scenes' ``calibration_markers``).
        """
        k = (np.arange(self.count) - (self.count - 1) / 2.0) * self.spacing_m
        yy, xx = np.meshgrid(k[::-1], k, indexing="ij")
        z = self.height_m - self.marker_standoff_m
        return np.stack([xx, yy, np.full_like(xx, z)], axis=-1).reshape(-1, 3)

    def outlines_enu_m(self, n_vertices: int = 16) -> np.ndarray | None:
        """Rim points of every marker disk (count**2, n_vertices, 3) [m], or None for point targets."""
        if self.marker_radius_m <= 0:
            return None
        a = 2 * np.pi * np.arange(n_vertices) / n_vertices
        ring = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=-1) * self.marker_radius_m
        return self.positions_enu_m()[:, None, :] + ring[None]

    @classmethod
    def from_dict(cls, d: dict) -> "GridLayout":
        keys = {"height_m", "spacing_m", "count", "marker_radius_m", "marker_standoff_m"}
        return cls(**{k: d[k] for k in keys if k in d})


@dataclasses.dataclass(frozen=True)
class MarkerDetections:
    """Bright blobs: centroids (N, 2) [px], peak contrast (N,) [-], area (N,) [px^2]."""

    pixels_px: np.ndarray
    contrast: np.ndarray
    area_px: np.ndarray


def detect_markers(image_uint8, *, valid_mask=None, max_marker_px: int = 15, k_sigma: float = 8.0,
                   max_area_px: float = 200.0) -> MarkerDetections:
    """Bright compact blobs by a white top-hat, with contrast-weighted centroids.

    Parameters
    ----------
    image_uint8 : ndarray of shape (H, W, 3), uint8
        sRGB image of the grid.
    valid_mask : ndarray of bool, shape (H, W), optional
        Where markers may be.
    max_marker_px : int
        Structuring element of the top-hat, larger than a marker [px].
    k_sigma : float
        Threshold in robust standard deviations of the top-hat [-].
    max_area_px : float
        Larger blobs (the sun, merged markers) are dropped [px^2].
    """
    img = check_image(image_uint8, "image_uint8")
    lum = luminance_linear(img)
    th = lum - ndimage.grey_opening(lum, size=(max_marker_px, max_marker_px))
    if valid_mask is not None:
        th = np.where(valid_mask, th, 0.0)
    med = float(np.median(th))
    mad = float(np.median(np.abs(th - med))) * 1.4826 + 1e-6
    peak = float(np.percentile(th, 99.9))
    thr = max(med + k_sigma * mad, 0.15 * peak)
    labels, n = ndimage.label(th > thr)
    if n == 0:
        return MarkerDetections(np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    idx = np.arange(1, n + 1)
    # Grow each blob by two pixels so the centroid sees its whole anti-aliased rim, and weight by the
    # background-subtracted signal without a threshold (a threshold would cut the rim unevenly where the
    # projection compresses one side of the blob).
    grown = ndimage.grey_dilation(labels, size=(5, 5))
    grown = np.where(labels > 0, labels, grown)
    w = th
    area = ndimage.sum(np.ones_like(lum), labels, idx)
    wsum = ndimage.sum(w, grown, idx)
    vv, uu = np.mgrid[0 : lum.shape[0], 0 : lum.shape[1]]
    cu = ndimage.sum(w * uu, grown, idx) / np.maximum(wsum, 1e-12)
    cv = ndimage.sum(w * vv, grown, idx) / np.maximum(wsum, 1e-12)
    con = ndimage.maximum(th, labels, idx)
    keep = (area <= max_area_px) & (wsum > 0)
    return MarkerDetections(np.stack([cu, cv], axis=1)[keep], np.asarray(con)[keep], np.asarray(area)[keep])


def _mutual_matches(pred, det, tol):
    """Indices (i_pred, i_det) of mutual nearest neighbours closer than tol[i_pred]."""
    if len(det) == 0 or len(pred) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    td, tp = cKDTree(det), cKDTree(pred)
    d1, j = td.query(pred)
    _, i_back = tp.query(det[j])
    ok = (i_back == np.arange(len(pred))) & (d1 < tol)
    return np.nonzero(ok)[0], j[ok]


def _nn_spacing(pix):
    t = cKDTree(pix)
    d, _ = t.query(pix, k=2)
    return d[:, 1]


def match_markers(detections_px, markers_enu_m, camera_guess: Camera, *, heading_search_deg: float = 45.0,
                  min_spacing_px: float = 4.0):
    """Correspondences between detected blobs and known markers.

    The rough camera (nominal projection, image-circle centre and radius) is
    turned over ``heading +- heading_search_deg`` to find the heading that
    explains most blobs near the zenith; then the matched set grows outwards in
    zenith steps of 10 deg, refitting a flexible camera (Kannala-Brandt with 2
    coefficients, heading, tilt) after each step. Markers predicted closer than
    ``min_spacing_px`` to a neighbour (merged blobs) are left out.

    Returns
    -------
    marker_index, detection_index : ndarray of int
        Matched pairs.
    camera : Camera
        The last flexible camera.
    """
    det = np.asarray(detections_px, float).reshape(-1, 2)
    mk = np.asarray(markers_enu_m, float)
    zen = np.degrees(np.arccos(mk[:, 2] / np.linalg.norm(mk, axis=1)))
    w, h = camera_guess.lens.width, camera_guess.lens.height

    def predict(cam):
        pix, ok = cam.project(mk)
        return pix, ok

    best = None
    h0 = camera_guess.mount.heading_deg
    for dh in np.arange(-heading_search_deg, heading_search_deg + 1e-9, 0.5):
        cam = Camera(camera_guess.lens, Mount((h0 + dh) % 360.0, camera_guess.mount.tilt_deg,
                                              camera_guess.mount.tilt_azimuth_deg))
        pix, ok = predict(cam)
        sel = ok & (zen < 35.0)
        if sel.sum() < 3:
            continue
        sp = _nn_spacing(pix[sel])
        ip, _ = _mutual_matches(pix[sel], det, 0.3 * sp)
        if best is None or len(ip) > best[0]:
            best = (len(ip), cam)
    if best is None or best[0] < 6:
        raise NoDetectionError(
            f"image_uint8: found {len(det)} blobs but fewer than 6 match the grid near the zenith; "
            "no calibration grid detected"
        )
    cam = best[1]
    im, idet = np.zeros(0, int), np.zeros(0, int)
    for zlim in (35.0, 45.0, 55.0, 65.0, 75.0, 90.0):
        pix, ok = predict(cam)
        sel = np.nonzero(ok & (zen < zlim))[0]
        if len(sel) < 3:
            continue
        sp = _nn_spacing(pix[sel])
        usable = sp >= min_spacing_px
        sel, sp = sel[usable], sp[usable]
        ip, jd = _mutual_matches(pix[sel], det, 0.3 * sp)
        im, idet = sel[ip], jd
        if len(im) >= 12:
            try:
                fit = fit_camera(mk[im], det[idet], "polynomial", w, h, camera_guess.lens.fov_deg, n_k=2,
                                 initial=cam)
                cam = fit.camera
            except (TooFewPointsError, InputError):
                pass
    return im, idet, cam


#: More detected blobs than this many per grid marker means the image is not of the grid (a sky photo
#: gives tens of thousands of blobs, which the matcher would still pair with markers) [-].
GRID_MAX_BLOBS_PER_MARKER = 3.0
#: Largest reprojection RMSE of a grid fit, per 512 px of image size [px] (renders: 0.05-0.30 px; a sky
#: photo whose blobs were paired with markers: 13-20 px).
GRID_MAX_RMSE_PX = 2.0


def calibrate_grid(image_uint8, lens_spec: dict, layout: GridLayout | None = None, *,
                   markers_enu_m=None, heading_prior_deg: float = 0.0, candidates=DEFAULT_CANDIDATES,
                   criterion: str = "bic", centroid_systematic_px: float | None = None) -> Calibration:
    """Calibrate a camera from one image of the marker grid.

    Parameters
    ----------
    image_uint8 : ndarray of shape (H, W, 3), uint8
        sRGB image of the grid.
    lens_spec : dict
        Nominal lens: ``projection``, ``fov_deg``, ``width``, ``height``.
    layout : GridLayout, optional
        Known grid set-up (default: the thesis's, 4 cm spacing at 30 cm).
    markers_enu_m : array_like of shape (N, 3), optional
        Marker positions relative to the camera (overrides ``layout``) [m].
    heading_prior_deg : float
        Heading the grid solution is taken nearest to (grid symmetry: 90 deg) [deg].
    candidates, criterion
        Passed to :func:`select_projection`.
    centroid_systematic_px : float, optional
        Standard error of the fixed (pixel-phase) part of each marker centroid,
        correlated between neighbouring markers (see :func:`centroid_systematic_covariance`);
        default :func:`grid_centroid_systematic_px` of the image size, 0 to leave it out [px].

    Returns
    -------
    Calibration
        ``method="grid"``; ``diagnostics`` holds the candidates' criterion values,
        the numbers of blobs and matches.

    Raises
    ------
    ImageShapeError, TooFewPointsError, DegenerateGeometryError
    NoDetectionError
        Too few marker blobs, or more than :data:`GRID_MAX_BLOBS_PER_MARKER` per marker (not an
        image of the grid: a sky photo).
    """
    spec = _check_spec(lens_spec)
    img = check_image(image_uint8, "image_uint8", (spec["height"], spec["width"]))
    s_sys = grid_centroid_systematic_px(spec["width"], spec["height"]) if centroid_systematic_px is None \
        else float(centroid_systematic_px)
    if not (np.isfinite(s_sys) and s_sys >= 0):
        raise InputError(f"centroid_systematic_px: expected a standard error >= 0 px, got {centroid_systematic_px!r}")
    layout = layout or GridLayout()
    mk = layout.positions_enu_m() if markers_enu_m is None else np.asarray(markers_enu_m, float)
    outl = layout.outlines_enu_m() if markers_enu_m is None else None
    guess = nominal_camera(img, spec, heading_prior_deg)
    dets = detect_markers(img)
    if len(dets.pixels_px) < 6:
        raise NoDetectionError(f"image_uint8: only {len(dets.pixels_px)} marker blobs found; no calibration grid")
    if len(dets.pixels_px) > GRID_MAX_BLOBS_PER_MARKER * len(mk):
        raise NoDetectionError(
            f"image_uint8: {len(dets.pixels_px)} bright blobs for a grid of {len(mk)} markers "
            f"(more than {GRID_MAX_BLOBS_PER_MARKER:g} per marker): not an image of the calibration grid "
            "(a sky photo?); refusing a grid calibration")
    im, idet, _ = match_markers(dets.pixels_px, mk, guess)
    if len(im) < 8:
        raise TooFewPointsError(f"image_uint8: only {len(im)} grid markers matched (need 8)")
    sel = select_projection(mk[im], dets.pixels_px[idet], spec["width"], spec["height"], spec["fov_deg"],
                            candidates=candidates, criterion=criterion,
                            outlines_enu=None if outl is None else outl[im])
    fit = sel.best
    max_rmse = GRID_MAX_RMSE_PX * max(1.0, min(spec["width"], spec["height"]) / 512.0)
    if not fit.rmse_px <= max_rmse:
        raise NoDetectionError(
            f"image_uint8: the {len(im)} matched blobs fit the grid with a reprojection RMSE of {fit.rmse_px:.1f} px "
            f"(> {max_rmse:.1f} px): not an image of the calibration grid (a sky photo?); refusing a grid calibration")
    if s_sys > 0:
        inl = np.asarray(fit.inliers, bool)
        c_sys = centroid_systematic_covariance(fit.parameters, fit.projection, mk[im][inl],
                                               None if outl is None else outl[im][inl], s_sys)
        fit = dataclasses.replace(fit, covariance=np.asarray(fit.covariance) + c_sys)
    return calibration_from_fit(fit, "grid", {
        "centroid_systematic_px": s_sys,
        "candidate": sel.best_name, "criterion": criterion, "scores": sel.scores, "failed": sel.failed, "n_blobs": int(len(dets.pixels_px)),
        "n_matched": int(len(im)), "marker_index": im.tolist(),
        "rmse_px_by_candidate": {k: f.rmse_px for k, f in sel.fits.items()},
    })


#: Fixed part of a marker centroid's error at 256 px, correlated over neighbouring markers [px]:
#: the markers' pixel phase repeats from render to render, so this part does not average over
#: noise seeds. Measured on ``scenes/calib_grid.toml`` (10 noise seeds, truth read only to
#: measure): 0.025 px rms at 256 px, 0.040 px at 128 px (about the square root of the size).
GRID_CENTROID_SYSTEMATIC_PX_256 = 0.025
#: Correlation length of that error, in marker spacings (Gaussian kernel) [-].
GRID_CENTROID_CORRELATION_SPACINGS = 2.0


def grid_centroid_systematic_px(width: int, height: int) -> float:
    """Fixed centroid error of the grid markers for an image size [px]: 0.025 px x sqrt(256 / min(w, h))."""
    return GRID_CENTROID_SYSTEMATIC_PX_256 * float(np.sqrt(256.0 / min(int(width), int(height))))


def centroid_systematic_covariance(parameters, projection: str, markers_enu_m, outlines_enu_m, sigma_px: float,
                                   correlation_spacings: float = GRID_CENTROID_CORRELATION_SPACINGS) -> np.ndarray:
    """Covariance of the fitted parameters from a correlated fixed centroid error (u, u).

    The adjustment's covariance (``sigma0^2 N^-1``) treats the centroid errors as
    independent. Part of them is fixed by where each marker falls on the pixel
    grid; neighbours share it (the pixel phase changes slowly across the grid),
    and the part along the weakly determined principal-point/tilt combination
    is absorbed by the fit, unseen in the residuals. Rendered 30-seed z-scores
    at 256 px had means of -2.3 (cx) and +2.1 (tilt east) without this term.
    It is propagated as ``sigma^2 G^T K G`` with ``G = N^-1 J^T`` the
    least-squares gain and ``K`` a Gaussian correlation over
    ``correlation_spacings`` marker spacings (in pixels), for u and v apart
    (seed 001: an a-priori covariance of the observations propagated through the
    adjustment).

    Parameters
    ----------
    parameters : array_like of shape (u,)
        Fitted parameters (:class:`~allsky_core.calibration.model.CameraFit`) [mixed].
    projection : str
        Projection of the fit.
    markers_enu_m : array_like of shape (N, 3)
        Matched markers used in the fit [m].
    outlines_enu_m : array_like of shape (N, K, 3) or None
        Their rims [m].
    sigma_px : float
        Standard error of the fixed centroid error [px].
    correlation_spacings : float
        Correlation length in marker spacings [-].
    """
    x = np.asarray(parameters, float)
    mk = np.asarray(markers_enu_m, float)

    def f(xx):
        return project_targets(xx, projection, mk, outlines_enu_m)

    p0 = f(x)
    J = np.zeros((p0.size, len(x)))
    for i in range(len(x)):
        h = 1e-5 * max(1.0, abs(x[i]))
        e = np.zeros(len(x))
        e[i] = h
        J[:, i] = ((f(x + e) - f(x - e)) / (2 * h)).ravel()
    d2 = np.sum((p0[:, None, :] - p0[None, :, :]) ** 2, axis=-1)
    np.fill_diagonal(d2, np.inf)
    spacing = float(np.median(np.sqrt(d2.min(axis=1))))
    np.fill_diagonal(d2, 0.0)
    K = np.exp(-d2 / (2.0 * (correlation_spacings * spacing) ** 2))
    Ju, Jv = J[0::2], J[1::2]
    M = Ju.T @ K @ Ju + Jv.T @ K @ Jv
    q = np.linalg.pinv(J.T @ J)
    return float(sigma_px) ** 2 * (q @ M @ q)


def _check_spec(lens_spec):
    if not isinstance(lens_spec, dict):
        raise InputError(f"lens_spec: expected a dict with projection, fov_deg, width, height; got {lens_spec!r}")
    missing = [k for k in ("projection", "fov_deg", "width", "height") if k not in lens_spec]
    if missing:
        raise InputError(f"lens_spec: missing {missing}; expected projection, fov_deg, width, height")
    return {"projection": str(lens_spec["projection"]), "fov_deg": float(lens_spec["fov_deg"]),
            "width": int(lens_spec["width"]), "height": int(lens_spec["height"])}


def nominal_camera(image_uint8, spec: dict, heading_deg: float = 0.0) -> Camera:
    """Rough camera: image-circle centre and radius (else image centre, inscribed circle) and the nominal lens."""
    w, h = spec["width"], spec["height"]
    try:
        c = detect_image_circle(image_uint8)
        cx, cy, r = c.cx, c.cy, c.radius_px
    except NoDetectionError:
        cx, cy, r = (w - 1) / 2.0, (h - 1) / 2.0, min(w, h) / 2.0
    proj = spec["projection"] if spec["projection"] != "rectilinear" else "equidistant"
    lens = Lens.from_fov(proj, spec["fov_deg"], r, w, h, cx, cy)
    return Camera(lens, Mount(heading_deg=heading_deg % 360.0))
