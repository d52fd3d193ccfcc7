"""Zero-click calibration of one sky image (used by ``allsky estimate``).

1. The image circle (FOV <= 180 deg) or the horizon ring (FOV > 180 deg) is
   found without clicks (:mod:`allsky_core.calibration.edges`) and fitted by a
   robust geometric circle (:mod:`allsky_core.calibration.circle`), which
   replaces the thesis's five clicked points and Pratt fit (section 3.1.1).
2. Principal point and scale follow for the nominal projection and FOV of the
   data sheet: ``f = R / g(theta_R)`` with ``theta_R = fov/2`` at the image
   circle or 90 deg at the horizon. For FOV > 180 deg with both rings visible,
   the principal point is the image circle's centre and the tilt is the
   least-squares rotation that puts the horizon points at zenith 90 deg.
3. The heading puts the SPA sun azimuth at the sun's centroid
   (:func:`allsky_core.calibration.sun.heading_from_sun`), replacing the
   thesis's +-1 deg compass.

Uncertainties are propagated from the circle fits' covariances (plus the
systematic edge error measured on renders, :data:`EDGE_SYSTEMATIC_PX`) and the
sun centroid's standard error. What a single image cannot give (the projection
family, the tilt of a FOV <= 180 deg lens) is taken from the data sheet or
set to zero, and reported so in ``diagnostics``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

from allsky_core.calibration.circle import CircleFit
from allsky_core.calibration.edges import (
    EDGE_SYSTEMATIC_PX,
    HORIZON_RADIUS_SYSTEMATIC,
    detect_horizon,
    detect_image_circle,
)
from allsky_core.calibration.grid import _check_spec
from allsky_core.calibration.model import mount_from_angles, tilt_vector_from_mount
from allsky_core.calibration.result import Calibration
from allsky_core.calibration.sun import check_image, detect_sun, heading_from_sun, sun_zenith_azimuth
from allsky_core.camera import Camera, zenith_azimuth_from_enu
from allsky_core.errors import InputError, NoDetectionError
from allsky_core.lens import Lens, dradius_dtheta, radius_from_theta


def _circle_dict(c: CircleFit) -> dict:
    return {"cx": c.cx, "cy": c.cy, "radius_px": c.radius_px, "sigma_cx": c.sigma_cx, "sigma_cy": c.sigma_cy,
            "sigma_radius_px": c.sigma_radius_px, "sigma0_px": c.sigma0_px, "n_points": int(len(c.inliers)),
            "n_inliers": int(c.inliers.sum()), "method": c.method}


def _radial_residuals(c: CircleFit, points):
    p = np.asarray(points, float)
    d = p - c.centre
    n = d / np.linalg.norm(d, axis=1, keepdims=True)
    return n * c.residuals_px[:, None]


def _tilt_from_horizon(lens: Lens, points_px):
    """Least-squares tilt vector putting horizon points at zenith 90 deg, with its covariance [deg, deg^2]."""
    pts = np.asarray(points_px, float)
    cam_dirs, valid = lens.unproject(pts)
    cam_dirs = cam_dirs[valid]
    gprime = float(dradius_dtheta(lens.projection, math.pi / 2, lens.f_px, lens.k))

    def resid(x):
        from allsky_core.calibration.model import rotation_from_angles

        R = rotation_from_angles(0.0, x[0], x[1])
        enu = cam_dirs @ R.T
        zen, _ = zenith_azimuth_from_enu(enu)
        return (zen - math.pi / 2) * gprime  # [px]

    sol = least_squares(resid, [0.0, 0.0], method="lm")
    J = sol.jac
    v = resid(sol.x)
    s02 = float(v @ v) / max(len(v) - 2, 1)
    cov = s02 * np.linalg.inv(J.T @ J)
    return sol.x, cov


def auto_calibrate(image_uint8, lens_spec: dict, utc: str, latitude_deg: float, longitude_deg: float,
                   altitude_m: float = 0.0, *, compass_heading_deg: float | None = None,
                   compass_sigma_deg: float = 1.0) -> Calibration:
    """Calibrate from one sky image: circle -> principal point and scale; sun -> heading.

    Parameters
    ----------
    image_uint8 : ndarray of shape (H, W, 3), uint8
        sRGB sky image.
    lens_spec : dict
        Nominal lens from the data sheet: ``projection``, ``fov_deg``, ``width``, ``height``
        (``observation.json``'s ``lens``).
    utc : str
        Time of the image, ISO 8601 UTC.
    latitude_deg, longitude_deg, altitude_m : float
        Camera position [deg, deg, m].
    compass_heading_deg : float, optional
        Heading to use when the sun is not visible (e.g. a compass reading) [deg];
        without it a hidden sun raises :class:`NoDetectionError`.
    compass_sigma_deg : float
        Standard error of that heading (thesis: 1 deg) [deg].

    Returns
    -------
    Calibration
        ``method="auto"``, parameters ``cx, cy, f_px, heading_deg, tilt_east_deg,
        tilt_north_deg`` with their covariance (NaN rows for what was assumed).

    Raises
    ------
    ImageShapeError
        Image not (height, width, 3) uint8.
    NoDetectionError
        No image circle / horizon, or no sun (and no compass heading).
    """
    spec = _check_spec(lens_spec)
    img = check_image(image_uint8, "image_uint8", (spec["height"], spec["width"]))
    proj, fov = spec["projection"], spec["fov_deg"]
    if proj not in ("equidistant", "equisolid", "orthographic", "stereographic", "polynomial"):
        raise InputError(f"lens_spec.projection: {proj!r} is not a fisheye projection")
    if proj == "polynomial":
        proj_fit = "equidistant"  # no coefficients on a data sheet: the nearest family
    else:
        proj_fit = proj
    w, h = spec["width"], spec["height"]
    half = math.radians(fov) / 2
    diag = {"projection_source": "lens_spec", "projection": proj_fit}
    names = ["cx", "cy", "f_px", "heading_deg", "tilt_east_deg", "tilt_north_deg"]
    cov = np.full((6, 6), np.nan)
    tilt = (0.0, 0.0)
    residuals = np.zeros((0, 2))

    circle = None
    try:
        circle = detect_image_circle(img)
        diag["image_circle"] = _circle_dict(circle)
    except NoDetectionError as exc:
        if fov <= 180.0:
            raise
        diag["image_circle"] = f"not found: {exc}"

    if fov <= 180.0:
        g = float(radius_from_theta(proj_fit, half, 1.0))
        cx, cy, f = circle.cx, circle.cy, circle.radius_px / g
        c3 = np.array(circle.covariance) + np.diag([EDGE_SYSTEMATIC_PX ** 2] * 3)
        jac = np.diag([1.0, 1.0, 1.0 / g])
        cov[:3, :3] = jac @ c3 @ jac.T
        residuals = _radial_residuals(circle, _points_of(circle))
        diag["tilt_source"] = "assumed level (a FOV <= 180 deg image circle does not show the tilt)"
        diag["zenith_pixel"] = [cx, cy]
        diag["horizon_radius_px"] = float(radius_from_theta(proj_fit, math.pi / 2, f)) if proj_fit != "orthographic" \
            else f
    else:
        g90 = float(radius_from_theta(proj_fit, math.pi / 2, 1.0))
        gmax = float(radius_from_theta(proj_fit, half, 1.0))
        if circle is not None:
            centre0, r90_guess = circle.centre, circle.radius_px * g90 / gmax
            outer = 0.5 * (r90_guess + circle.radius_px)
        else:
            centre0 = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
            r90_guess = min(w, h) / 2.0 * g90 / gmax
            outer = None
        hz = detect_horizon(img, centre0, r90_guess, outer_limit_px=outer)
        diag["horizon"] = _circle_dict(hz)
        diag["zenith_pixel"] = [hz.cx, hz.cy]
        diag["horizon_radius_px"] = hz.radius_px
        f = hz.radius_px / g90
        c3 = np.array(hz.covariance) + np.diag([EDGE_SYSTEMATIC_PX ** 2, EDGE_SYSTEMATIC_PX ** 2,
                                                (HORIZON_RADIUS_SYSTEMATIC * hz.radius_px) ** 2])
        if circle is not None:
            # Principal point from the image circle; f from the horizon; tilt from their offset.
            cx, cy = circle.cx, circle.cy
            f_circle = circle.radius_px / gmax
            diag["f_px_from_image_circle"] = f_circle
            lens0 = Lens(proj_fit, f, cx, cy, w, h, fov)
            pts = _points_of(hz)[hz.inliers]
            tilt, tcov = _tilt_from_horizon(lens0, pts)
            # Both centres carry the edge systematic; their difference is the tilt.
            s_sys = math.degrees(math.sqrt(2.0) * EDGE_SYSTEMATIC_PX
                                 / float(dradius_dtheta(proj_fit, math.pi / 2, f)) if proj_fit != "orthographic"
                                 else math.sqrt(2.0) * EDGE_SYSTEMATIC_PX / f)
            tcov = tcov + np.eye(2) * s_sys ** 2
            cov[:2, :2] = np.array(circle.covariance)[:2, :2] + np.eye(2) * EDGE_SYSTEMATIC_PX ** 2
            cov[2, 2] = c3[2, 2] / g90 ** 2
            cov[4:, 4:] = tcov
            diag["tilt_source"] = "horizon ring versus image circle"
        else:
            cx, cy = hz.cx, hz.cy
            jac = np.diag([1.0, 1.0, 1.0 / g90])
            cov[:3, :3] = jac @ c3 @ jac.T
            diag["tilt_source"] = "assumed level (image circle not visible)"
        residuals = _radial_residuals(hz, _points_of(hz))

    lens = Lens(proj_fit, float(f), float(cx), float(cy), w, h, fov)
    mount0 = mount_from_angles(0.0, tilt[0], tilt[1])
    cam0 = Camera(lens, mount0)
    zen_sun, az_sun = sun_zenith_azimuth(utc, latitude_deg, longitude_deg, altitude_m)
    diag["sun_spa"] = {"zenith_deg": zen_sun, "azimuth_deg": az_sun}
    try:
        if zen_sun > 90.5:
            raise NoDetectionError(f"utc: the sun is below the horizon at {utc} (zenith {zen_sun:.1f} deg)")
        valid = np.isfinite(cam0.lens.unproject(cam0.lens.pixel_grid())[0][..., 0])
        sun = detect_sun(img, valid_mask=valid)
        sh = heading_from_sun(cam0, sun.pixel, utc, latitude_deg, longitude_deg, altitude_m,
                              pixel_cov_px2=np.eye(2) * sun.sigma_px ** 2,
                              centre_cov_px2=cov[:2, :2] if np.all(np.isfinite(cov[:2, :2])) else None)
        heading, s_h, mount = sh.heading_deg, sh.sigma_heading_deg, sh.mount
        diag["heading_source"] = "sun"
        diag["sun_pixel_px"] = sun.pixel.tolist()
        diag["sun_sigma_px"] = sun.sigma_px
    except NoDetectionError as exc:
        if compass_heading_deg is None:
            raise NoDetectionError(f"{exc}; give compass_heading_deg to calibrate without the sun") from exc
        heading, s_h = float(compass_heading_deg) % 360.0, float(compass_sigma_deg)
        from allsky_core.calibration.model import angles_from_rotation, rotate_about_vertical

        mount = mount_from_angles(*angles_from_rotation(rotate_about_vertical(mount0.rotation, heading)))
        diag["heading_source"] = f"compass (sun not used: {exc})"
    cov[3, 3] = s_h ** 2
    for i in range(6):
        for j in range(6):
            if i != j and not (np.isfinite(cov[i, i]) and np.isfinite(cov[j, j])):
                cov[i, j] = np.nan
    cov = np.where(np.isnan(cov) & (np.eye(6) == 0) & np.isfinite(np.diag(cov))[:, None]
                   & np.isfinite(np.diag(cov))[None, :], 0.0, cov)
    # The horizon gave the tilt relative to the image axes (heading 0); the turn keeps it, in ENU.
    camera = Camera(lens, mount)
    te, tn = tilt_vector_from_mount(mount)
    if np.all(np.isfinite(cov[4:, 4:])):
        a = math.radians(heading)
        rot = np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])
        cov[4:, 4:] = rot @ cov[4:, 4:] @ rot.T
    params = [cx, cy, f, heading, te, tn]
    return Calibration(camera, "auto", tuple(names), np.array(params, float), cov, residuals,
                       float("nan"), float(np.sqrt(np.mean(np.sum(residuals ** 2, axis=1)))) if len(residuals)
                       else float("nan"), diag)


def _points_of(c: CircleFit) -> np.ndarray:
    """The edge points of a circle fit (u, v) [px]."""
    return c.points_px
