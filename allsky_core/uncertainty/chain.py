"""Estimator chains as functions of one input vector, with their first-order covariance.

Each chain goes calibration -> zenith/azimuth of a pixel -> cloud base ->
position -> width and is written with the real estimator pieces:
:meth:`allsky_core.Camera.unproject` for the zenith-angle map and
:func:`allsky_core.geometry.triangulate.triangulate_rays` for the rays. The
Jacobians are central finite differences of these functions (steps
:data:`PIXEL_STEP_PX`, :data:`ANGLE_STEP_DEG`), checked against analytic
cases and Monte Carlo in ``tests/uncertainty``.

Calibration parameters of one camera, in this order (:data:`CALIBRATION_PARAMETERS`):
``cx_px, cy_px, f_px, heading_deg, tilt_east_deg, tilt_north_deg``. The tilt
is written as its east and north components (``tilt_deg · sin/cos
tilt_azimuth_deg``), which is smooth through zero tilt, unlike
(tilt, tilt azimuth); a tilt σ is per component.

Input vectors:

* stereo (two cameras, :func:`stereo_points`):
  ``[uA, vA, uB, vB, calA(6), calB(6)]`` (16 values);
* one camera with wind (:func:`wind_points`): ``[u1, v1, u2, v2,
  wind_speed_mps, wind_direction_deg, cal(6)]`` (12 values), frames
  ``dt_s`` apart; the cloud moves towards ``wind_direction_deg + 180``;
* position at a known altitude (:func:`points_at_altitude`): ``[u, v,
  height_m, cal(6)]`` (9 values);
* width between two pixels at one altitude (:func:`width_at_altitude`):
  ``[u1, v1, u2, v2, height_m, cal(6)]`` (11 values), thesis eq. 2.4.

Heights are above the first station's ENU origin (add the station's altitude
for altitude above sea level).

References
----------
Thesis (seed 000): section 2.2.1.1 (one camera with wind, eq. 2.1-2.2),
2.2.1.2 (two cameras), 2.2.2 and eq. 1.24 (geo-referencing), 2.2.4, eq. 2.4 (width).
JCGM 100:2008 (GUM), eq. 13.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from allsky_core.camera import Camera, Mount
from allsky_core.errors import BelowHorizonError, DegenerateGeometryError, InputError
from allsky_core.geometry.triangulate import triangulate_rays
from allsky_core.uncertainty.intervals import Z95, check_covariance, check_sigma

__all__ = [
    "CALIBRATION_PARAMETERS",
    "PIXEL_STEP_PX",
    "ANGLE_STEP_DEG",
    "camera_params",
    "camera_with_params",
    "calibration_covariance",
    "mount_covariance",
    "directions_of_pixels",
    "mount_rotations",
    "project_rows",
    "zenith_azimuth_of_pixels",
    "StereoRig",
    "stereo_points",
    "wind_points",
    "points_at_altitude",
    "width_at_altitude",
    "jacobian_rows",
    "covariance_rows",
    "ellipse_bounds_rows",
    "ChainResult",
    "stereo_uncertainty",
    "wind_uncertainty",
    "position_uncertainty",
    "width_uncertainty",
]

CALIBRATION_PARAMETERS = ("cx_px", "cy_px", "f_px", "heading_deg", "tilt_east_deg", "tilt_north_deg")
#: Central-difference step for pixel coordinates, principal point and f [px].
PIXEL_STEP_PX = 1e-3
#: Central-difference step for heading and tilt components [deg].
ANGLE_STEP_DEG = 1e-4
_CAL_STEPS = np.array([PIXEL_STEP_PX] * 3 + [ANGLE_STEP_DEG] * 3)


# -- calibration parameters ------------------------------------------------------------
def camera_params(camera) -> np.ndarray:
    """The six calibration parameters of a camera (or ``Calibration``), :data:`CALIBRATION_PARAMETERS`."""
    cam = getattr(camera, "camera", camera)
    m = cam.mount
    a = math.radians(m.tilt_azimuth_deg)
    return np.array(
        [cam.lens.cx, cam.lens.cy, cam.lens.f_px, m.heading_deg, m.tilt_deg * math.sin(a), m.tilt_deg * math.cos(a)]
    )


def camera_with_params(camera, params) -> Camera:
    """A copy of ``camera`` with the six calibration parameters replaced.

    Parameters
    ----------
    camera : Camera or Calibration
        Nominal camera (projection, fov, size and polynomial terms are kept).
    params : array_like of shape (6,)
        ``cx_px [px], cy_px [px], f_px [px], heading_deg [deg], tilt_east_deg [deg], tilt_north_deg [deg]``.
    """
    cam = getattr(camera, "camera", camera)
    p = np.asarray(params, dtype=float).ravel()
    if p.size != 6 or not np.all(np.isfinite(p)):
        raise InputError(f"params: expected 6 finite calibration parameters {CALIBRATION_PARAMETERS}, got {p}")
    te, tn = p[4], p[5]
    tilt = math.hypot(te, tn)
    az = math.degrees(math.atan2(te, tn)) if tilt > 0 else 0.0
    lens = cam.lens.replace(cx=float(p[0]), cy=float(p[1]), f_px=float(p[2]))
    return Camera(lens, Mount(float(p[3]), tilt, az))


def mount_covariance(heading_sigma_deg: float, tilt_sigma_deg: float) -> np.ndarray:
    """6x6 calibration covariance with only mounting errors (heading, and tilt per component) [deg²].

    Parameters
    ----------
    heading_sigma_deg : float
        Heading accuracy, 1σ, >= 0 [deg].
    tilt_sigma_deg : float
        Tilt accuracy per component (east, north), 1σ, >= 0 [deg].
    """
    h = float(check_sigma("heading_sigma_deg", heading_sigma_deg, allow_zero=True))
    t = float(check_sigma("tilt_sigma_deg", tilt_sigma_deg, allow_zero=True))
    return np.diag([0.0, 0.0, 0.0, h * h, t * t, t * t])


def calibration_covariance(calibration) -> np.ndarray:
    """6x6 covariance of :data:`CALIBRATION_PARAMETERS` from a calibration result.

    Accepts an :class:`allsky_core.calibration.Calibration` (``parameter_names``
    and ``covariance``), a dict ``{"names": [...], "matrix": [[...]]}``, a dict
    of dicts ``{name: {name: value}}`` or a (6, 6) array in
    :data:`CALIBRATION_PARAMETERS` order. Names understood: ``cx``, ``cy``,
    ``f``, ``heading``, ``tilt_east``, ``tilt_north`` with or without a unit
    suffix (``_px``, ``_deg``; ``_rad`` is converted to degrees). Other
    parameters (polynomial ``k1``...) are dropped; NaN entries (parameters the
    calibration held fixed) and unreported parameters get zero variance.
    """
    names = getattr(calibration, "parameter_names", None)
    cov = getattr(calibration, "covariance", calibration)
    if cov is None:
        raise InputError("calibration.covariance: the calibration carries no covariance")
    if names is not None:
        names = list(names)
        mat = np.nan_to_num(np.asarray(cov, dtype=float), nan=0.0)
    elif isinstance(cov, (np.ndarray, list, tuple)):
        return check_covariance("calibration.covariance", cov, 6)
    elif isinstance(cov, dict) and "names" in cov and "matrix" in cov:
        names = list(cov["names"])
        mat = np.nan_to_num(np.asarray(cov["matrix"], dtype=float), nan=0.0)
    elif isinstance(cov, dict):
        names = list(cov)
        mat = np.array([[float(cov[a].get(b, 0.0)) for b in names] for a in names])
    else:
        raise InputError(f"calibration.covariance: expected a dict or a (6, 6) array, got {type(cov).__name__}")
    check_covariance("calibration.covariance", mat, len(names))
    out = np.zeros((6, 6))
    idx, scale = [], []
    for n in names:
        base = n.lower()
        s = math.degrees(1.0) if base.endswith("_rad") else 1.0
        for suffix in ("_px", "_deg", "_rad"):
            if base.endswith(suffix):
                base = base[: -len(suffix)]
        idx.append({"cx": 0, "cy": 1, "f": 2, "heading": 3, "tilt_east": 4, "tilt_north": 5}.get(base))
        scale.append(s)
    for i, (a, sa) in enumerate(zip(idx, scale)):
        for j, (b, sb) in enumerate(zip(idx, scale)):
            if a is not None and b is not None:
                out[a, b] = mat[i, j] * sa * sb
    return out


# -- zenith-angle map ------------------------------------------------------------------
def _groups(cal_rows):
    """Indices of rows that share the same calibration vector."""
    cal_rows = np.asarray(cal_rows, dtype=float)
    uniq, inv = np.unique(cal_rows, axis=0, return_inverse=True)
    return uniq, inv.ravel()


def directions_of_pixels(camera, pixels, params=None) -> np.ndarray:
    """Unit ENU directions of pixels through a camera with (optionally) replaced calibration.

    Parameters
    ----------
    camera : Camera or Calibration
        Nominal camera.
    pixels : array_like of shape (N, 2)
        (u, v) [px].
    params : array_like of shape (6,) or (N, 6), optional
        Calibration parameters per point (defaults to the camera's own).

    Raises
    ------
    BelowHorizonError
        A pixel lies outside the image circle.
    """
    cam = getattr(camera, "camera", camera)
    pix = np.atleast_2d(np.asarray(pixels, dtype=float))
    n = pix.shape[0]
    if params is None:
        params = camera_params(cam)
    params = np.asarray(params, dtype=float)
    if params.ndim == 1:
        d, valid = camera_with_params(cam, params).unproject(pix)
    else:
        if params.shape != (n, 6):
            raise InputError(f"params: expected shape (6,) or ({n}, 6), got {params.shape}")
        # Same as Camera.unproject per row (lens.unproject, then R @ d_cam), grouped by
        # lens parameters so each lens is built once; rotations come from Mount.rotation.
        d = np.empty((n, 3))
        valid = np.empty(n, bool)
        uniq, inv = _groups(params[:, :3])
        rots = mount_rotations(params[:, 3:])
        for g, p in enumerate(uniq):
            sel = inv == g
            lens = cam.lens.replace(cx=float(p[0]), cy=float(p[1]), f_px=float(p[2]))
            dc, valid[sel] = lens.unproject(pix[sel])
            d[sel] = np.einsum("nij,nj->ni", rots[sel], dc)
    if not np.all(valid):
        i = int(np.flatnonzero(~valid)[0])
        raise BelowHorizonError(
            f"pixels: pixel {pix[i].tolist()} lies outside the image circle (field of view {cam.lens.fov_deg:g} deg)"
        )
    return d


def mount_rotations(mount_params) -> np.ndarray:
    """Camera-to-ENU rotations of :class:`Mount` for rows ``[heading_deg, tilt_east_deg, tilt_north_deg]``, (N, 3, 3).

    Vectorised form of :attr:`Mount.rotation` (``R_tilt @ R_heading``; the tilt
    is a rotation by the vector ``(-tilt_north, tilt_east, 0)``); tested equal to it.
    """
    m = np.atleast_2d(np.asarray(mount_params, dtype=float))
    h = np.radians(m[:, 0])
    ch_, sh = np.cos(h), np.sin(h)
    rh = np.zeros((m.shape[0], 3, 3))
    rh[:, 0, 0], rh[:, 0, 1] = -ch_, -sh
    rh[:, 1, 0], rh[:, 1, 1] = sh, -ch_
    rh[:, 2, 2] = 1.0
    w = np.stack([-np.radians(m[:, 2]), np.radians(m[:, 1]), np.zeros(m.shape[0])], axis=-1)
    ang = np.linalg.norm(w, axis=-1)
    axis = w / np.where(ang > 0, ang, 1.0)[:, None]
    k = np.zeros((m.shape[0], 3, 3))
    k[:, 0, 1], k[:, 0, 2] = -axis[:, 2], axis[:, 1]
    k[:, 1, 0], k[:, 1, 2] = axis[:, 2], -axis[:, 0]
    k[:, 2, 0], k[:, 2, 1] = -axis[:, 1], axis[:, 0]
    rt = np.eye(3) + np.sin(ang)[:, None, None] * k + (1 - np.cos(ang))[:, None, None] * (k @ k)
    return rt @ rh


def project_rows(camera, points_rel_enu_m, params) -> tuple:
    """Pixels of points (relative to the camera) through per-row calibration parameters.

    Same as ``camera_with_params(camera, params[i]).project(points[i])`` for every
    row i, grouped by lens parameters.

    Parameters
    ----------
    camera : Camera or Calibration
    points_rel_enu_m : array_like of shape (N, 3)
        Points or directions relative to the camera in ENU [m].
    params : array_like of shape (N, 6)
        Calibration parameters per row.

    Returns
    -------
    pixels : ndarray of shape (N, 2) [px]; valid : ndarray of bool, shape (N,)
    """
    cam = getattr(camera, "camera", camera)
    p = np.atleast_2d(np.asarray(points_rel_enu_m, dtype=float))
    q = np.atleast_2d(np.asarray(params, dtype=float))
    rots = mount_rotations(q[:, 3:])
    dc = np.einsum("nji,nj->ni", rots, p)  # R^T d
    pix = np.empty((p.shape[0], 2))
    valid = np.empty(p.shape[0], bool)
    uniq, inv = _groups(q[:, :3])
    for g, lp in enumerate(uniq):
        sel = inv == g
        lens = cam.lens.replace(cx=float(lp[0]), cy=float(lp[1]), f_px=float(lp[2]))
        pix[sel], valid[sel] = lens.project(dc[sel])
    return pix, valid


def zenith_azimuth_of_pixels(camera, pixels, params=None):
    """Zenith angle and azimuth (clockwise from north) of pixels [rad]; see :func:`directions_of_pixels`."""
    from allsky_core.camera import zenith_azimuth_from_enu

    return zenith_azimuth_from_enu(directions_of_pixels(camera, pixels, params))


# -- estimators as functions of one input vector per row ---------------------------------
@dataclasses.dataclass(frozen=True)
class StereoRig:
    """Two cameras (or calibrations) and their ENU positions.

    Parameters
    ----------
    camera_a, camera_b : Camera or Calibration
        Nominal cameras.
    position_a_enu_m, position_b_enu_m : array_like of shape (3,)
        Station positions [m].
    """

    camera_a: object
    camera_b: object
    position_a_enu_m: tuple = (0.0, 0.0, 0.0)
    position_b_enu_m: tuple = (1000.0, 0.0, 0.0)

    def __post_init__(self):
        for name in ("position_a_enu_m", "position_b_enu_m"):
            p = np.asarray(getattr(self, name), dtype=float)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise InputError(f"{name}: expected 3 finite ENU coordinates [m], got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(v) for v in p))
        if np.allclose(self.position_a_enu_m, self.position_b_enu_m):
            raise DegenerateGeometryError("position_b_enu_m: the two stations coincide (zero baseline)")

    @property
    def baseline_m(self) -> float:
        """Distance between the stations [m]."""
        return float(np.linalg.norm(np.subtract(self.position_b_enu_m, self.position_a_enu_m)))

    def nominal_inputs(self, pix_a, pix_b) -> np.ndarray:
        """Input rows ``[uA, vA, uB, vB, calA, calB]`` with the nominal calibration, shape (N, 16)."""
        pa, pb = np.atleast_2d(pix_a).astype(float), np.atleast_2d(pix_b).astype(float)
        n = pa.shape[0]
        ca = np.broadcast_to(camera_params(self.camera_a), (n, 6))
        cb = np.broadcast_to(camera_params(self.camera_b), (n, 6))
        return np.hstack([pa, pb, ca, cb])

    def project(self, points_enu_m):
        """Pixels of ENU points in both nominal cameras, and a mask of points inside both fields of view."""
        p = np.atleast_2d(np.asarray(points_enu_m, dtype=float))
        ca, cb = getattr(self.camera_a, "camera", self.camera_a), getattr(self.camera_b, "camera", self.camera_b)
        pa, va = ca.project(p - np.asarray(self.position_a_enu_m))
        pb, vb = cb.project(p - np.asarray(self.position_b_enu_m))
        return pa, pb, va & vb


def stereo_points(rig: StereoRig, x) -> np.ndarray:
    """Two-camera cloud point (E, N, U) from input rows (two rays, least squares).

    Parameters
    ----------
    rig : StereoRig
        Cameras and positions.
    x : array_like of shape (N, 16)
        ``[uA, vA, uB, vB, calA(6), calB(6)]`` per point [px, px, px, px, cal units].

    Returns
    -------
    ndarray of shape (N, 3)
        Points in ENU [m].
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    if x.shape[1] != 16:
        raise InputError(f"x: expected stereo input rows of 16 values, got shape {x.shape}")
    da = directions_of_pixels(rig.camera_a, x[:, 0:2], x[:, 4:10])
    db = directions_of_pixels(rig.camera_b, x[:, 2:4], x[:, 10:16])
    pts, _ = triangulate_rays(np.array([rig.position_a_enu_m, rig.position_b_enu_m]), np.stack([da, db]))
    return pts


def wind_points(camera, x, dt_s: float, position_enu_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """One-camera cloud point at the first frame from two frames and the wind (thesis 2.2.1.1).

    Uses the geometry estimator :func:`allsky_core.geometry.cloudbase_one.heights_from_tracks`
    (the thesis's eq. 2.1-2.2 in vector form: ``h (q2 - q1) = W`` with
    ``q = tan θ (sin φ, cos φ)`` and the wind displacement W), then places the
    point on the ray of frame 1 at that height.

    Parameters
    ----------
    camera : Camera or Calibration
        Nominal camera.
    x : array_like of shape (N, 12)
        ``[u1, v1, u2, v2, wind_speed_mps, wind_direction_deg, cal(6)]``.
    dt_s : float
        Time between the frames [s], > 0.
    position_enu_m : array_like of shape (3,)
        Camera position [m].

    Returns
    -------
    ndarray of shape (N, 3)
        Cloud point at time 1 in ENU [m]; NaN rows where the height is not positive.
    """
    from allsky_core.geometry.cloudbase_one import heights_from_tracks

    x = np.atleast_2d(np.asarray(x, dtype=float))
    if x.shape[1] != 12:
        raise InputError(f"x: expected wind input rows of 12 values, got shape {x.shape}")
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise InputError(f"dt_s: expected a positive time between frames [s], got {dt_s!r}")
    o = np.asarray(position_enu_m, dtype=float)
    d1 = directions_of_pixels(camera, x[:, 0:2], x[:, 6:12])
    d2 = directions_of_pixels(camera, x[:, 2:4], x[:, 6:12])
    to = np.radians(x[:, 5] + 180.0)
    disp = (x[:, 4] * dt_s)[:, None] * np.stack([np.sin(to), np.cos(to)], axis=-1)
    h = np.empty(x.shape[0])
    # heights_from_tracks takes one displacement: group rows by their wind.
    uniq, inv = _groups(disp)
    for g, w in enumerate(uniq):
        sel = inv == g
        h[sel] = heights_from_tracks(d1[sel], d2[sel], w, max_angle_deg=180.0)[0]
    return o + (h / d1[:, 2])[:, None] * d1


def points_at_altitude(camera, x, position_enu_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Geo-referencing: ENU point where a pixel's ray meets the plane U = height (thesis eq. 1.24).

    Parameters
    ----------
    camera : Camera or Calibration
        Nominal camera.
    x : array_like of shape (N, 9)
        ``[u, v, height_m, cal(6)]``; height of the plane in the ENU frame [m].
    position_enu_m : array_like of shape (3,)
        Camera position [m].

    Returns
    -------
    ndarray of shape (N, 3)
        [m].

    Raises
    ------
    BelowHorizonError
        A ray does not reach the plane (at or below the horizon, or the plane is below the camera).
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    if x.shape[1] != 9:
        raise InputError(f"x: expected position input rows of 9 values, got shape {x.shape}")
    o = np.asarray(position_enu_m, dtype=float)
    d = directions_of_pixels(camera, x[:, 0:2], x[:, 3:9])
    dh = x[:, 2] - o[2]
    if np.any(dh <= 0):
        raise InputError(f"height_m: expected a cloud plane above the camera, got {x[np.argmin(dh), 2]!r} m")
    if np.any(d[:, 2] <= 1e-9):
        raise BelowHorizonError("pixels: a ray at or below the horizon never reaches the cloud-base plane")
    s = dh / d[:, 2]
    return o + s[:, None] * d


def width_at_altitude(camera, x, position_enu_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Width between two pixels' points at one altitude, w = |P1 - P2| (thesis eq. 2.4).

    Parameters
    ----------
    x : array_like of shape (N, 11)
        ``[u1, v1, u2, v2, height_m, cal(6)]``.

    Returns
    -------
    ndarray of shape (N, 1)
        Width [m].
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    if x.shape[1] != 11:
        raise InputError(f"x: expected width input rows of 11 values, got shape {x.shape}")
    p1 = points_at_altitude(camera, np.hstack([x[:, 0:2], x[:, 4:5], x[:, 5:11]]), position_enu_m)
    p2 = points_at_altitude(camera, np.hstack([x[:, 2:4], x[:, 4:5], x[:, 5:11]]), position_enu_m)
    return np.linalg.norm(p1 - p2, axis=-1)[:, None]


# -- Jacobians, covariance and intervals for row functions --------------------------------
def _steps_for(layout: str) -> np.ndarray:
    if layout == "stereo":
        return np.concatenate([[PIXEL_STEP_PX] * 4, _CAL_STEPS, _CAL_STEPS])
    if layout == "wind":
        return np.concatenate([[PIXEL_STEP_PX] * 4, [1e-4, ANGLE_STEP_DEG], _CAL_STEPS])
    if layout == "position":
        return np.concatenate([[PIXEL_STEP_PX] * 2, [1e-3], _CAL_STEPS])
    if layout == "width":
        return np.concatenate([[PIXEL_STEP_PX] * 4, [1e-3], _CAL_STEPS])
    raise InputError(f"layout: unknown input layout {layout!r}")


def jacobian_rows(func, x, steps) -> np.ndarray:
    """Central-difference Jacobians of a row function ``func(X (N, n)) -> (N, m)``.

    Each input is stepped for all rows at once, so rows that share a
    calibration vector stay in one group and one camera (fast for maps).

    Returns
    -------
    ndarray of shape (N, m, n)
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    h = np.asarray(steps, dtype=float)
    if h.shape != (x.shape[1],) or np.any(~(h > 0)):
        raise InputError(f"steps: expected {x.shape[1]} positive steps, got {h}")
    cols = []
    for j in range(x.shape[1]):
        xp, xm = x.copy(), x.copy()
        xp[:, j] += h[j]
        xm[:, j] -= h[j]
        cols.append((np.asarray(func(xp)) - np.asarray(func(xm))) / (2.0 * h[j]))
    return np.stack(cols, axis=-1)


def covariance_rows(jac, cov_inputs) -> np.ndarray:
    """``J C Jᵀ`` for every row: jac (N, m, n), cov_inputs (n, n) or (N, n, n) -> (N, m, m)."""
    c = np.asarray(cov_inputs, dtype=float)
    if c.ndim == 2:
        check_covariance("cov_inputs", c, jac.shape[-1])
        return np.einsum("kmi,ij,knj->kmn", jac, c, jac)
    return np.einsum("kmi,kij,knj->kmn", jac, c, jac)


def ellipse_bounds_rows(func, x, jac, cov_inputs, level: float = 0.95):
    """Per-row, per-output interval from the input-ellipse bounds (see :func:`intervals.interval_from_ellipse_bounds`).

    Returns
    -------
    lo, hi : ndarray of shape (N, m)
        Bounds; ``+inf`` (``-inf``) where the far end of the ellipse passes a
        singularity of the estimator (rays that no longer converge).
    """
    from scipy.special import ndtri

    x = np.atleast_2d(np.asarray(x, dtype=float))
    c = np.asarray(cov_inputs, dtype=float)
    c = np.broadcast_to(c, (x.shape[0],) + c.shape[-2:])
    z = float(ndtri(0.5 + level / 2.0)) if level != 0.95 else Z95
    n, m = x.shape[0], jac.shape[1]
    lo, hi = np.empty((n, m)), np.empty((n, m))
    v0 = np.asarray(func(x))
    for i in range(m):
        cj = np.einsum("kij,kj->ki", c, jac[:, i, :])  # C J_iᵀ
        var = np.einsum("ki,ki->k", jac[:, i, :], cj)
        step = z * cj / np.sqrt(np.where(var > 0, var, 1.0))[:, None]
        a, b = np.asarray(func(x + step))[:, i], np.asarray(func(x - step))[:, i]
        lo[:, i], hi[:, i] = _bounds_around(a, b, v0[:, i])
    return lo, hi


def _bounds_around(a, b, v):
    """Sort two bound values; if both lie on one side of the estimate v, the function passed a
    singularity between them (e.g. parallel rays: z = b / disparity with the disparity crossing 0),
    so the interval is unbounded on the other side."""
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    below = (a < v) & (b < v)
    above = (a > v) & (b > v)
    lo = np.where(below, hi, np.where(above, -np.inf, lo))
    hi = np.where(below, np.inf, np.where(above, np.minimum(a, b), hi))
    return lo, hi


@dataclasses.dataclass(frozen=True)
class ChainResult:
    """Estimates of one chain with their first-order uncertainty, for N points.

    Attributes
    ----------
    value : ndarray of shape (N, m)
        Estimates [m].
    covariance : ndarray of shape (N, m, m)
        ``J C Jᵀ`` [m²].
    jacobian : ndarray of shape (N, m, n)
        ∂ outputs / ∂ inputs.
    ci95_lo, ci95_hi : ndarray of shape (N, m)
        95 % intervals (input-ellipse bounds through the real estimator, or Gaussian) [m].
    names : tuple of str
        Output names.
    """

    value: np.ndarray
    covariance: np.ndarray
    jacobian: np.ndarray
    ci95_lo: np.ndarray
    ci95_hi: np.ndarray
    names: tuple

    @property
    def sigma(self) -> np.ndarray:
        """1σ of each output, shape (N, m) [m]."""
        return np.sqrt(np.clip(np.diagonal(self.covariance, axis1=1, axis2=2), 0.0, None))

    @property
    def horizontal_sigma(self) -> np.ndarray:
        """sqrt(σE² + σN²) when the first two outputs are E and N, shape (N,) [m]."""
        return np.sqrt(self.covariance[:, 0, 0] + self.covariance[:, 1, 1])


def _finish(func, x, steps, cov, names, skewed: bool):
    val = np.asarray(func(x))
    jac = jacobian_rows(func, x, steps)
    cov_out = covariance_rows(jac, cov)
    if skewed:
        lo, hi = ellipse_bounds_rows(func, x, jac, cov)
    else:
        s = np.sqrt(np.clip(np.diagonal(cov_out, axis1=1, axis2=2), 0, None))
        lo, hi = val - Z95 * s, val + Z95 * s
    return ChainResult(val, cov_out, jac, lo, hi, names)


def _block_cov(pixel_sigma_px, n_pix, cal_covs, extra=()):
    s = float(check_sigma("pixel_sigma_px", pixel_sigma_px, allow_zero=True))
    blocks = [np.eye(n_pix) * s * s] + [np.atleast_2d(e) for e in extra] + [check_covariance("calibration covariance", c, 6) for c in cal_covs]
    n = sum(b.shape[0] for b in blocks)
    out = np.zeros((n, n))
    i = 0
    for b in blocks:
        k = b.shape[0]
        out[i : i + k, i : i + k] = b
        i += k
    return out


def stereo_uncertainty(
    rig: StereoRig, pix_a, pix_b, *, pixel_sigma_px: float, cov_cal_a=None, cov_cal_b=None, intervals: bool = True
) -> ChainResult:
    """Two-camera cloud point (E, N, U) and its covariance from pixel and calibration covariance.

    Parameters
    ----------
    rig : StereoRig
        Cameras (or calibrations) and positions.
    pix_a, pix_b : array_like of shape (N, 2)
        Matched pixels [px].
    pixel_sigma_px : float
        Matching accuracy per coordinate, 1σ, >= 0 [px].
    cov_cal_a, cov_cal_b : array_like of shape (6, 6), optional
        Calibration covariance of each camera (:func:`mount_covariance`,
        :func:`calibration_covariance`); zero when omitted [px², deg²].
    intervals : bool
        Compute the 95 % intervals from the input-ellipse bounds (skewed cloud base).
    """
    z6 = np.zeros((6, 6))
    cov = _block_cov(pixel_sigma_px, 4, [z6 if cov_cal_a is None else cov_cal_a, z6 if cov_cal_b is None else cov_cal_b])
    x = rig.nominal_inputs(pix_a, pix_b)
    f = lambda xx: stereo_points(rig, xx)
    return _finish(f, x, _steps_for("stereo"), cov, ("east_m", "north_m", "up_m"), intervals)


def wind_uncertainty(
    camera, pix_1, pix_2, wind_speed_mps: float, wind_direction_deg: float, dt_s: float, *,
    pixel_sigma_px: float, wind_speed_sigma_mps: float, wind_direction_sigma_deg: float,
    cov_cal=None, position_enu_m=(0.0, 0.0, 0.0), intervals: bool = True,
) -> ChainResult:
    """One-camera cloud point (E, N, U) from two frames and the wind, with its covariance.

    Parameters
    ----------
    camera : Camera or Calibration
    pix_1, pix_2 : array_like of shape (N, 2)
        The same cloud feature in frames 1 and 2 [px].
    wind_speed_mps, wind_direction_deg : float
        Wind at cloud level (direction it blows from) [m/s], [deg].
    dt_s : float
        Time between the frames [s].
    pixel_sigma_px, wind_speed_sigma_mps, wind_direction_sigma_deg : float
        1σ of each input [px], [m/s], [deg].
    cov_cal : array_like of shape (6, 6), optional
        Calibration covariance.
    """
    ws = float(check_sigma("wind_speed_sigma_mps", wind_speed_sigma_mps, allow_zero=True))
    wd = float(check_sigma("wind_direction_sigma_deg", wind_direction_sigma_deg, allow_zero=True))
    cov = _block_cov(pixel_sigma_px, 4, [np.zeros((6, 6)) if cov_cal is None else cov_cal], extra=[np.diag([ws * ws, wd * wd])])
    p1, p2 = np.atleast_2d(pix_1).astype(float), np.atleast_2d(pix_2).astype(float)
    n = p1.shape[0]
    x = np.hstack([p1, p2, np.full((n, 1), wind_speed_mps), np.full((n, 1), wind_direction_deg),
                   np.broadcast_to(camera_params(camera), (n, 6))])
    f = lambda xx: wind_points(camera, xx, dt_s, position_enu_m)
    return _finish(f, x, _steps_for("wind"), cov, ("east_m", "north_m", "up_m"), intervals)


def position_uncertainty(
    camera, pixels, height_m, *, height_sigma_m, pixel_sigma_px: float, cov_cal=None,
    position_enu_m=(0.0, 0.0, 0.0),
) -> ChainResult:
    """Geo-referenced (E, N) of pixels at a cloud base known to ``height_sigma_m``.

    Parameters
    ----------
    camera : Camera or Calibration
    pixels : array_like of shape (N, 2)
        [px].
    height_m : float or array_like of shape (N,)
        Cloud-base height in the ENU frame [m].
    height_sigma_m : float or array_like of shape (N,)
        Its 1σ [m], >= 0.
    pixel_sigma_px : float
        [px].
    cov_cal : array_like of shape (6, 6), optional
        Calibration covariance.
    """
    pix = np.atleast_2d(pixels).astype(float)
    n = pix.shape[0]
    hs = check_sigma("height_sigma_m", np.broadcast_to(height_sigma_m, (n,)), allow_zero=True)
    base = _block_cov(pixel_sigma_px, 2, [np.zeros((6, 6)) if cov_cal is None else cov_cal], extra=[np.zeros((1, 1))])
    cov = np.broadcast_to(base, (n, 9, 9)).copy()
    cov[:, 2, 2] = hs**2
    x = np.hstack([pix, np.broadcast_to(np.asarray(height_m, float), (n,))[:, None],
                   np.broadcast_to(camera_params(camera), (n, 6))])
    f = lambda xx: points_at_altitude(camera, xx, position_enu_m)[:, :2]
    return _finish(f, x, _steps_for("position"), cov, ("east_m", "north_m"), False)


def width_uncertainty(
    camera, pix_1, pix_2, height_m, *, height_sigma_m, pixel_sigma_px: float, cov_cal=None,
    position_enu_m=(0.0, 0.0, 0.0),
) -> ChainResult:
    """Width between two edge pixels at a cloud base, with its uncertainty (thesis eq. 2.4).

    The same base height and calibration enter both edges, so their errors are
    correlated; the full Jacobian keeps that (a base error scales the width).
    """
    p1, p2 = np.atleast_2d(pix_1).astype(float), np.atleast_2d(pix_2).astype(float)
    n = p1.shape[0]
    hs = check_sigma("height_sigma_m", np.broadcast_to(height_sigma_m, (n,)), allow_zero=True)
    base = _block_cov(pixel_sigma_px, 4, [np.zeros((6, 6)) if cov_cal is None else cov_cal], extra=[np.zeros((1, 1))])
    cov = np.broadcast_to(base, (n, 11, 11)).copy()
    cov[:, 4, 4] = hs**2
    x = np.hstack([p1, p2, np.broadcast_to(np.asarray(height_m, float), (n,))[:, None],
                   np.broadcast_to(camera_params(camera), (n, 6))])
    f = lambda xx: width_at_altitude(camera, xx, position_enu_m)
    return _finish(f, x, _steps_for("width"), cov, ("width_m",), False)
