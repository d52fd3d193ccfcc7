"""Sun-track calibration: N frames at known UTC times, sun centroids versus SPA directions.

Each frame where the sun is found (:func:`allsky_core.calibration.sun.detect_sun`)
gives one point of known direction (NREL SPA, apparent zenith); the points go
to :func:`allsky_core.calibration.model.select_projection`, which fits the
principal point, scale, projection, heading and tilt and picks the projection
by an information criterion (after Urquhart et al. 2016,
doi:10.5194/amt-9-4279-2016).

The image circle's centre (and for FOV > 180 deg the horizon ring) enters as a
prior whose standard error is estimated from the edge points of each frame (a
delete-a-sector jackknife, :func:`~allsky_core.calibration.edges.edge_centre_sigma_px`,
with a 0.015 px floor for the shift common to the whole ring). Frames whose sun
centroid is an outlier are dropped one at a time by their normalised residual
(:func:`~allsky_core.calibration.model.normalised_residual_chi2`), judged under
the best projection family when that fits the other frames, so that a polynomial
cannot win the selection by bending to one bad frame near the rim.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from allsky_core.calibration.grid import _check_spec, nominal_camera
from allsky_core.calibration.model import (
    DEFAULT_CANDIDATES,
    initial_heading_deg,
    normalised_residual_chi2,
    select_projection,
)
from allsky_core.camera import Camera, Mount
from allsky_core.calibration.result import Calibration, calibration_from_fit
from allsky_core.calibration.sun import (
    SUN_RADIUS_DEG,
    check_image,
    detect_sun,
    sun_direction_enu,
    sun_quantisation_sigma_px,
)
from allsky_core.errors import InputError, NoDetectionError, TooFewPointsError


def calibrate_sun_track(images_uint8, utc, lens_spec: dict, latitude_deg: float, longitude_deg: float,
                        altitude_m: float = 0.0, *, candidates=DEFAULT_CANDIDATES, criterion: str = "bic",
                        heading_prior_deg: float = 0.0, use_rings: bool = True,
                        sun_sigma: str = "quantisation", variance_factor: str = "at_least_one",
                        rim_margin_px: float = 2.0, rejection_chi2: float = 13.8,
                        ring_frames: int = 9, edge_sigma: str = "jackknife",
                        sun_radius_deg: float = SUN_RADIUS_DEG, rim_above_horizon: bool = True) -> Calibration:
    """Calibrate a camera from the sun's positions in a sequence of images.

    Parameters
    ----------
    images_uint8 : sequence of ndarray of shape (H, W, 3), uint8
        sRGB images (read by index; a sequence that reads each from disk when asked keeps one
        frame in memory at a time).
    utc : sequence of str
        Their times, ISO 8601 UTC.
    lens_spec : dict
        Nominal lens: ``projection``, ``fov_deg``, ``width``, ``height``.
    latitude_deg, longitude_deg, altitude_m : float
        Camera position [deg, deg, m].
    candidates, criterion
        Passed to :func:`select_projection`.
    heading_prior_deg : float
        Unused by the fit (which finds the heading itself); kept for the rough camera [deg].
    use_rings : bool
        Add the image circle's centre as a prior on the principal point and, for
        FOV > 180 deg, the horizon ring's circle as observations (zenith 90 deg)
        (a combined adjustment; a one-day track alone leaves tilt and principal
        point strongly correlated). The circles are the medians over the up to
        ``ring_frames`` frames with the highest sun (glare of a low sun pulls the
        rim: one frame's image-circle centre was 0.17 px off at 128 px, 0.48 px
        at 5 deg elevation) [-].
    ring_frames : int
        Most frames whose image circle and horizon are detected [-].
    edge_sigma : {"jackknife", "fixed"}
        Standard error of the image circle's and horizon's centres: ``"jackknife"``,
        from the edge points of each frame (a delete-a-sector jackknife, which sees
        arcs pulled by ground slivers or glare, with the
        :data:`~allsky_core.calibration.edges.EDGE_SYSTEMATIC_FLOOR_PX` floor in
        quadrature: :func:`~allsky_core.calibration.edges.edge_centre_sigma_px`), or
        ``"fixed"``, the fit's own error with the 0.05 px
        :data:`~allsky_core.calibration.edges.EDGE_SYSTEMATIC_PX` (rendered tracks:
        z rms 0.4-0.7 and coverage 1.00, too conservative: typical centre errors are
        0.005-0.025 px).
    sun_sigma : {"quantisation", "blob"}
        Standard error of each sun centroid: ``"quantisation"``, the expected
        error of a saturated core whose disc touches whole pixels
        (:func:`~allsky_core.calibration.sun.sun_quantisation_sigma_px`, from the
        nominal lens; rendered tracks: z rms 0.8-1.0 per axis), or ``"blob"``,
        the conservative +-0.5 px model of :func:`detect_sun` (about 0.3 px).
    sun_radius_deg : float
        Apparent radius of the disc for the ``"quantisation"`` model (the sun's by
        default; larger for a test lamp or a synthetic disc) [deg].
    variance_factor : {"at_least_one", "estimated"}
        Covariance ``max(s0^2, 1) N^-1`` (the a-priori standard errors hold
        unless the residuals show more scatter; nine frames estimate ``s0`` only
        to about +-20 %, and ``s0 < 1`` also shrank the image-circle prior) or
        the classical ``s0^2 N^-1``.
    rim_margin_px : float
        Frames whose sun lies closer than this to the image circle's rim are
        skipped: the rim clips the bloomed core and its centroid (an
        orthographic FOV 180 lens puts a sun at zenith 84 deg 0.7 px from the
        rim at 256 px) [px].
    rim_above_horizon : bool
        With ``use_rings``, a second pass: the image circle refitted on the rim
        points that see sky under the first fit's camera
        (:func:`~allsky_core.calibration.edges.circle_above_horizon`), and the track
        refitted, when any rim point has ground inside it by more than 0.05 px
        plus the first fit's tilt standard error in pixels (a tilted FOV 180 deg
        lens: a sliver of ground inside the low rim pulls those points in, and
        the centre 0.07 px off at 128 and 256 px for a 1 deg tilt).
    rejection_chi2 : float
        With ``sun_sigma="quantisation"``, a frame whose squared residual over
        its a-priori standard error and its redundancy
        (:func:`~allsky_core.calibration.model.normalised_residual_chi2`) exceeds
        this (chi-square, 2 degrees of freedom, 99.9 %) is dropped and the track
        refitted, worst first, while more than five frames remain (a low sun in
        saturated horizon glow: 2-5 px off on orthographic renders; a sun 3 px
        from the rim of a FOV 180 lens, 1 px off, which a polynomial bent to
        when its plain residual was used, and then won the selection) [-].

    Returns
    -------
    Calibration
        ``method="sun_track"``; ``diagnostics`` lists the frames used and skipped.

    Raises
    ------
    NoDetectionError
        The sun is hidden (or absent) in every frame.
    TooFewPointsError
        Too few frames with a sun for the unknowns.
    """
    spec = _check_spec(lens_spec)
    if sun_sigma not in ("quantisation", "blob"):
        raise InputError(f"sun_sigma: expected 'quantisation' or 'blob', got {sun_sigma!r}")
    if variance_factor not in ("at_least_one", "estimated"):
        raise InputError(f"variance_factor: expected 'at_least_one' or 'estimated', got {variance_factor!r}")
    if edge_sigma not in ("jackknife", "fixed"):
        raise InputError(f"edge_sigma: expected 'jackknife' or 'fixed', got {edge_sigma!r}")
    if int(ring_frames) < 1:
        raise InputError(f"ring_frames: expected at least 1 frame, got {ring_frames!r}")
    # a sequence is read by index (it may read each frame from disk when asked: a day of frames)
    images = images_uint8 if isinstance(images_uint8, Sequence) else list(images_uint8)
    times = [utc] if isinstance(utc, str) else list(utc)
    if len(images) != len(times):
        raise InputError(f"utc: {len(times)} times for {len(images)} images")
    if not images:
        raise TooFewPointsError("images_uint8: no images given")
    dirs = sun_direction_enu(times, latitude_deg, longitude_deg, altitude_m)
    pts, sig, used, skipped = [], [], [], {}
    rim = None
    for i, (img, t) in enumerate(zip(images, times)):
        check_image(img, f"images_uint8[{i}]", (spec["height"], spec["width"]))
        if dirs[i][2] < -0.01:
            skipped[i] = "sun below the horizon"
            continue
        try:
            det = detect_sun(img)
        except NoDetectionError as exc:
            skipped[i] = str(exc)
            continue
        if rim is None:
            rim = nominal_camera(img, spec).lens
        # Distance from the rim: of the blob, and of the SPA zenith angle's ring on the nominal lens.
        theta = float(np.arccos(np.clip(dirs[i][2], -1.0, 1.0)))
        gap = min(rim.radius_px - float(np.hypot(det.pixel[0] - rim.cx, det.pixel[1] - rim.cy)),
                  rim.radius_px - float(rim.radius(theta)) if theta < rim.theta_max_rad else 0.0)
        if gap < rim_margin_px:
            # The image circle's rim cuts the bloomed core (an orthographic lens squeezes a low sun onto it).
            skipped[i] = f"sun {gap:.1f} px from the image circle's rim (< {rim_margin_px:g} px): core clipped"
            continue
        pts.append(det.pixel)
        sig.append(det.sigma_px)
        used.append(i)
    if not used:
        raise NoDetectionError(f"images_uint8: the sun is hidden or absent in every one of the {len(images)} frames")
    pts = np.array(pts)
    guess = nominal_camera(images[used[0]], spec, heading_prior_deg)
    if sun_sigma == "quantisation":
        sig = [sun_quantisation_sigma_px(guess.lens, p, sun_radius_deg=sun_radius_deg) if guess.lens.unproject(p)[1] else s
               for p, s in zip(pts, sig)]
    sig = np.array(sig, float)
    h0 = initial_heading_deg(dirs[used], pts, guess.lens.cx, guess.lens.cy)
    guess = Camera(guess.lens, Mount(heading_deg=h0))
    weights = {"pixel_sigma_px": sig}
    extra = {}
    if use_rings:
        # The frames with the highest sun: a low sun's glare pulls the rim near it (image-circle centre
        # 0.48 px off at 5 deg elevation, 0.13 px at 17 deg, 0.03-0.05 px above 40 deg; 128 px, FOV 190).
        elev = dirs[used][:, 2]
        ring_idx = sorted(used[int(k)] for k in np.argsort(-elev, kind="stable")[: min(len(used), int(ring_frames))])
        ring_images = [images[i] for i in ring_idx]
        detected = _image_circles(ring_images)  # once: the second pass refits these circles
        weights.update(_ring_observations(ring_images, spec, extra, edge_sigma=edge_sigma, circles=detected))
    sel, keep, dropped = _select_rejecting(dirs[used], pts, sig, spec, weights, candidates=candidates,
                                           criterion=criterion, initial=guess, rejection_chi2=rejection_chi2,
                                           reject=sun_sigma == "quantisation")
    if use_rings and rim_above_horizon and "priors" in weights:
        # Second pass: the image circle from the rim points that see sky under the first fit's camera
        # (a tilted FOV 180 lens has a sliver of ground inside its low rim that pulls those points in).
        # A point is dropped only where the ground lies inside the rim by more than 0.05 px plus the
        # first fit's tilt standard error in pixels (a level camera's rim stays whole).
        se = sel.best.standard_errors
        cam1 = sel.best.camera
        tilt_px = (max(se["tilt_east_deg"], se["tilt_north_deg"]) * cam1.lens.radius_px
                   / max(math.degrees(cam1.lens.theta_max_rad), 1e-9))
        extra2 = {}
        w2 = _ring_observations(ring_images, spec, extra2, edge_sigma=edge_sigma, camera=cam1,
                                margin_px=0.05 + float(tilt_px), circles=detected)
        ic = extra2.get("image_circle")
        if isinstance(ic, dict) and ic.get("rim_points_dropped", 0) > 0 and "priors" in w2:
            weights.update(w2)
            extra.update(extra2)
            sel, keep, dropped = _select_rejecting(dirs[used], pts, sig, spec, weights, candidates=candidates,
                                                   criterion=criterion, initial=guess,
                                                   rejection_chi2=rejection_chi2, reject=sun_sigma == "quantisation")
    for k, c2 in dropped.items():
        skipped[used[k]] = (f"sun centroid residual {np.sqrt(c2):.1f} sigma ({sig[k]:.2f} px): "
                            "not the sun's centre")
    used = [u for u, k in zip(used, keep) if k]
    pts, sig = pts[keep], sig[keep]
    fit = sel.best
    s02 = float(fit.sigma0_px) ** 2
    if variance_factor == "at_least_one" and s02 > 0:
        fit = dataclasses.replace(fit, covariance=fit.covariance * (max(s02, 1.0) / s02))
    return calibration_from_fit(fit, "sun_track", {
        "candidate": sel.best_name, "criterion": criterion, "scores": sel.scores, "failed": sel.failed, "frames_used": used,
        "frames_skipped": {str(k): v for k, v in skipped.items()},
        "sun_pixels_px": pts.tolist(), "sun_sigma_px": sig.tolist(), "sun_sigma_model": sun_sigma,
        "variance_factor": variance_factor, "sigma0": float(sel.best.sigma0_px), **extra, "rmse_px_by_candidate": {k: f.rmse_px for k, f in sel.fits.items()},
    })



def _select_rejecting(dirs, pts, sig, spec, weights, *, candidates=DEFAULT_CANDIDATES, criterion="bic",
                      initial=None, rejection_chi2=13.8, reject=True, min_frames=5):
    """Projection selection on sun pixels, dropping the worst frame while it is an outlier.

    Returns the :class:`ProjectionSelection` on the kept frames, the mask of kept frames and
    ``{index: normalised squared residual}`` of the dropped ones.
    """
    keep = np.ones(len(pts), bool)
    dropped = {}
    while True:
        w = dict(weights, pixel_sigma_px=sig[keep])
        sel = select_projection(dirs[keep], pts[keep], spec["width"], spec["height"], spec["fov_deg"],
                                candidates=candidates, criterion=criterion, initial=initial, **w)
        # A sun centroid off by many of its a-priori standard errors (a core in saturated horizon glow,
        # a clipped or cloud-cut core) is not the sun's centre: drop the worst one and refit. The
        # adjustment's own rejection scales by s0, which that one frame inflates.
        chi2 = _rejection_chi2(sel, dirs[keep], sig[keep])
        worst = int(np.argmax(chi2))
        if not reject or chi2[worst] <= rejection_chi2 or keep.sum() <= min_frames:
            return sel, keep, dropped
        k = int(np.flatnonzero(keep)[worst])
        dropped[k] = float(chi2[worst])
        keep[k] = False


def _rejection_chi2(sel, dirs, sig, level=0.999):
    """Normalised squared residual of every frame, under the model that judges outliers [-].

    Each frame's residual is taken over its own standard error and its redundancy
    (:func:`~allsky_core.calibration.model.normalised_residual_chi2`). The judge is the chosen
    candidate, unless that is a polynomial while the best projection family fits the other frames
    (its chi-square without the worst frame below the ``level`` quantile): a polynomial bends to a
    lone sun near the rim of a FOV 180 lens (bloom cut by the rim, 0.6-1.1 px off on 128 px renders;
    normalised residual 25-40 under the family, 5-10 under the polynomial, whose redundancy there is
    0.3) and so hides the outlier it then wins the selection by (29-frame tracks: 7 of 16 polynomial).
    Judged by the family, that frame is dropped and every candidate is compared on the same frames.
    """
    from scipy.stats import chi2 as chi2_dist

    best = sel.best
    w = normalised_residual_chi2(best, dirs, sig)
    families = [n for n in sel.fits if not n.startswith("polynomial")]
    if not sel.best_name.startswith("polynomial") or not families:
        return w
    fam = sel.fits[min(families, key=lambda n: sel.scores[n])]
    w_f = normalised_residual_chi2(fam, dirs, sig)
    dof = fam.n_observations - fam.n_unknowns - 2
    rss_rest = float(fam.sigma0_px) ** 2 * (fam.n_observations - fam.n_unknowns) - float(np.max(w_f))
    if dof > 0 and rss_rest <= chi2_dist.ppf(level, dof):
        return w_f
    return w


def _combine(values, sigmas, systematic):
    """Median of per-frame circle values, its standard error and the systematic edge error [px].

    Frames differ by noise, and by glare of a low sun or clouds at the rim (one frame's image-circle
    centre was 0.17 px off at 128 px, the median of nine 0.07 px); the median rejects those. Its
    standard error is the larger of the frames' spread over sqrt(n) and a single fit's, since the
    frames share the same rim pixels (their noise is independent, the rim quantisation is not); the
    per-frame errors are the sector jackknife's (or the fits' own with ``edge_sigma="fixed"``).
    """
    v = np.asarray(values, float)
    n = len(v)
    spread = 1.2533 * float(np.std(v, ddof=1)) / np.sqrt(n) if n > 1 else 0.0
    return float(np.median(v)), float(np.hypot(max(spread, float(np.median(sigmas))), systematic))


def _centre_sigmas(fits, edge_sigma):
    """Per-frame standard errors of (cx, cy) of circle fits (N, 2), and the systematic to add [px]."""
    from allsky_core.calibration.edges import EDGE_SYSTEMATIC_FLOOR_PX, EDGE_SYSTEMATIC_PX, edge_centre_sigma_px

    if edge_sigma == "fixed":
        return np.array([[c.sigma_cx, c.sigma_cy] for c in fits]), EDGE_SYSTEMATIC_PX
    out = []
    for c in fits:
        try:
            out.append(edge_centre_sigma_px(c))
        except TooFewPointsError:
            # Too little of the ring for a jackknife: the fit's own error and the fixed systematic.
            out.append(np.hypot([c.sigma_cx, c.sigma_cy], EDGE_SYSTEMATIC_PX))
    return np.array(out), EDGE_SYSTEMATIC_FLOOR_PX


def _image_circles(images):
    """Image circles of the frames where one is detected, and the last failure's message."""
    from allsky_core.calibration.edges import detect_image_circle

    circles, why = [], ""
    for img in images:
        try:
            circles.append(detect_image_circle(img))
        except NoDetectionError as exc:
            why = str(exc)
    return circles, why


def _ring_observations(images, spec, extra, edge_sigma="jackknife", camera=None, margin_px=0.05, circles=None):
    """Image-circle prior and horizon-ring observations from the frames ``images``.

    ``circles`` is ``_image_circles(images)`` when the caller has it already. With ``camera``, the
    circles are refitted on their rim points above the horizon; when no point is dropped, nothing is
    returned (the first pass stands).
    """
    from allsky_core.calibration.edges import circle_above_horizon, detect_horizon, horizon_radius_systematic_px
    from allsky_core.lens import radius_from_theta

    if isinstance(images, np.ndarray):
        images = [images]
    out = {}
    circles, why = _image_circles(images) if circles is None else circles
    if not circles:
        extra["image_circle"] = f"not used: {why}"
        return out
    n_dropped = 0
    if camera is not None:
        refits = [circle_above_horizon(c, camera, margin_px=margin_px) for c in circles]
        n_dropped = int(sum(int(c.inliers.sum()) - int(r.inliers.sum()) for c, r in zip(circles, refits)))
        if n_dropped == 0:
            return out
        circles = refits
    sc, sys_c = _centre_sigmas(circles, edge_sigma)
    cx, s_cx = _combine([c.cx for c in circles], sc[:, 0], sys_c)
    cy, s_cy = _combine([c.cy for c in circles], sc[:, 1], sys_c)
    radius = float(np.median([c.radius_px for c in circles]))
    s_c = max(s_cx, s_cy)
    out["priors"] = {"cx": (cx, s_c), "cy": (cy, s_c)}
    extra["image_circle"] = {"cx": cx, "cy": cy, "radius_px": radius, "sigma_px": s_c, "n_frames": len(circles),
                             "edge_sigma": edge_sigma, "rim_points_dropped": n_dropped}
    fov = spec["fov_deg"]
    if fov > 180.0 and spec["projection"] != "orthographic":
        proj = spec["projection"] if spec["projection"] != "polynomial" else "equidistant"
        ratio = float(radius_from_theta(proj, np.pi / 2, 1.0) / radius_from_theta(proj, np.radians(fov) / 2, 1.0))
        hzs = []
        for img in images:
            try:
                hzs.append(detect_horizon(img, np.array([cx, cy]), radius * ratio,
                                          outer_limit_px=0.5 * (radius * (1 + ratio))))
            except NoDetectionError as exc:
                why = str(exc)
        if not hzs:
            extra["horizon"] = f"not used: {why}"
            return out
        sh, sys_h = _centre_sigmas(hzs, edge_sigma)
        hx, s_hx = _combine([h.cx for h in hzs], sh[:, 0], sys_h)
        hy, s_hy = _combine([h.cy for h in hzs], sh[:, 1], sys_h)
        hr = float(np.median([h.radius_px for h in hzs]))
        _, s_hr = _combine([h.radius_px for h in hzs], [h.sigma_radius_px for h in hzs],
                           horizon_radius_systematic_px(images[0].shape))
        s_h = max(s_hx, s_hy)
        out["horizon_circle"] = (hx, hy, hr, s_h, s_hr)
        extra["horizon"] = {"cx": hx, "cy": hy, "radius_px": hr, "n_points": int(sum(h.inliers.sum() for h in hzs)),
                            "sigma_centre_px": s_h, "sigma_radius_px": s_hr, "n_frames": len(hzs)}
    return out
