"""Sun-track calibration: N frames at known UTC times, sun centroids versus SPA directions.

Each frame where the sun is found (:func:`allsky_core.calibration.sun.detect_sun`)
gives one point of known direction (NREL SPA, apparent zenith); the points go
to :func:`allsky_core.calibration.model.select_projection`, which fits the
principal point, scale, projection, heading and tilt and picks the projection
by an information criterion (after Urquhart et al. 2016,
doi:10.5194/amt-9-4279-2016).
"""

from __future__ import annotations

import numpy as np

from allsky_core.calibration.grid import _check_spec, nominal_camera
from allsky_core.calibration.model import DEFAULT_CANDIDATES, initial_heading_deg, select_projection
from allsky_core.camera import Camera, Mount
from allsky_core.calibration.result import Calibration, calibration_from_fit
from allsky_core.calibration.sun import check_image, detect_sun, sun_direction_enu
from allsky_core.errors import InputError, NoDetectionError, TooFewPointsError


def calibrate_sun_track(images_uint8, utc, lens_spec: dict, latitude_deg: float, longitude_deg: float,
                        altitude_m: float = 0.0, *, candidates=DEFAULT_CANDIDATES, criterion: str = "bic",
                        heading_prior_deg: float = 0.0, use_rings: bool = True) -> Calibration:
    """Calibrate a camera from the sun's positions in a sequence of images.

    Parameters
    ----------
    images_uint8 : sequence of ndarray of shape (H, W, 3), uint8
        sRGB images.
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
        point strongly correlated) [-].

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
    images = list(images_uint8)
    times = [utc] if isinstance(utc, str) else list(utc)
    if len(images) != len(times):
        raise InputError(f"utc: {len(times)} times for {len(images)} images")
    if not images:
        raise TooFewPointsError("images_uint8: no images given")
    dirs = sun_direction_enu(times, latitude_deg, longitude_deg, altitude_m)
    pts, sig, used, skipped = [], [], [], {}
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
        pts.append(det.pixel)
        sig.append(det.sigma_px)
        used.append(i)
    if not used:
        raise NoDetectionError(f"images_uint8: the sun is hidden or absent in every one of the {len(images)} frames")
    pts = np.array(pts)
    sig = np.array(sig)
    guess = nominal_camera(images[used[0]], spec, heading_prior_deg)
    h0 = initial_heading_deg(dirs[used], pts, guess.lens.cx, guess.lens.cy)
    guess = Camera(guess.lens, Mount(heading_deg=h0))
    weights = {"pixel_sigma_px": sig}
    extra = {}
    if use_rings:
        weights.update(_ring_observations(images[used[0]], spec, extra))
    sel = select_projection(dirs[used], pts, spec["width"], spec["height"], spec["fov_deg"],
                            candidates=candidates, criterion=criterion, initial=guess, **weights)
    return calibration_from_fit(sel.best, "sun_track", {
        "candidate": sel.best_name, "criterion": criterion, "scores": sel.scores, "failed": sel.failed, "frames_used": used,
        "frames_skipped": {str(k): v for k, v in skipped.items()},
        "sun_pixels_px": pts.tolist(), "sun_sigma_px": sig.tolist(), **extra, "rmse_px_by_candidate": {k: f.rmse_px for k, f in sel.fits.items()},
    })



def _ring_observations(image, spec, extra):
    from allsky_core.calibration.edges import (
        EDGE_SYSTEMATIC_PX,
        HORIZON_RADIUS_SYSTEMATIC,
        detect_horizon,
        detect_image_circle,
    )
    from allsky_core.lens import radius_from_theta

    out = {}
    try:
        c = detect_image_circle(image)
    except NoDetectionError as exc:
        extra["image_circle"] = f"not used: {exc}"
        return out
    s_c = float(np.hypot(c.sigma_cx, EDGE_SYSTEMATIC_PX))
    out["priors"] = {"cx": (c.cx, s_c), "cy": (c.cy, s_c)}
    extra["image_circle"] = {"cx": c.cx, "cy": c.cy, "radius_px": c.radius_px, "sigma_px": s_c}
    fov = spec["fov_deg"]
    if fov > 180.0 and spec["projection"] != "orthographic":
        proj = spec["projection"] if spec["projection"] != "polynomial" else "equidistant"
        ratio = float(radius_from_theta(proj, np.pi / 2, 1.0) / radius_from_theta(proj, np.radians(fov) / 2, 1.0))
        try:
            hz = detect_horizon(image, c.centre, c.radius_px * ratio,
                                outer_limit_px=0.5 * (c.radius_px * (1 + ratio)))
        except NoDetectionError as exc:
            extra["horizon"] = f"not used: {exc}"
            return out
        s_c = float(np.hypot(hz.sigma_cx, EDGE_SYSTEMATIC_PX))
        s_r = float(np.hypot(hz.sigma_radius_px, HORIZON_RADIUS_SYSTEMATIC * hz.radius_px))
        out["horizon_circle"] = (hz.cx, hz.cy, hz.radius_px, s_c, s_r)
        extra["horizon"] = {"cx": hz.cx, "cy": hz.cy, "radius_px": hz.radius_px, "n_points": int(hz.inliers.sum()),
                            "sigma_centre_px": s_c, "sigma_radius_px": s_r}
    return out
