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

A polynomial (Kannala-Brandt) lens may carry its coefficients ``k1..kn`` as
further calibration parameters after these six (``include_k=True`` in
:func:`camera_params` and :func:`calibration_covariance`); every function that
takes calibration rows accepts 6 or ``6 + n_k`` columns.

Input vectors:

* stereo (two cameras, :func:`stereo_points`):
  ``[uA, vA, uB, vB, calA(6), calB(6)]`` (16 values); with ``n_k`` the
  calibration blocks grow to ``6 + n_k`` each, and with ``positions=True``
  the station positions ``posA(3), posB(3)`` (ENU, m; GPS error) follow;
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
    "stereo_layout",
    "wind_points",
    "points_at_altitude",
    "width_at_altitude",
    "jacobian_rows",
    "covariance_rows",
    "ellipse_bounds_rows",
    "ChainResult",
    "gps_covariance",
    "SAMPLED_ABOVE_REL_SIGMA",
    "SAMPLED_N",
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
#: Central-difference step for polynomial lens coefficients k [-].
K_STEP = 1e-6
#: Central-difference step for station positions [m].
POSITION_STEP_M = 1e-3
_CAL_STEPS = np.array([PIXEL_STEP_PX] * 3 + [ANGLE_STEP_DEG] * 3)


def _cal_steps(n_k: int = 0) -> np.ndarray:
    return np.concatenate([_CAL_STEPS, [K_STEP] * int(n_k)])


def _n_k(camera) -> int:
    """Number of polynomial coefficients of a camera's lens (0 for the four families)."""
    lens = getattr(camera, "camera", camera).lens
    return len(lens.k) if lens.projection == "polynomial" else 0


# -- calibration parameters ------------------------------------------------------------
def camera_params(camera, include_k: bool = False) -> np.ndarray:
    """The six calibration parameters of a camera (or ``Calibration``), :data:`CALIBRATION_PARAMETERS`.

    Parameters
    ----------
    camera : Camera or Calibration
    include_k : bool
        Append the polynomial coefficients ``k1..kn`` of a ``polynomial`` lens [-]
        (nothing for the other projections).
    """
    cam = getattr(camera, "camera", camera)
    m = cam.mount
    a = math.radians(m.tilt_azimuth_deg)
    out = [cam.lens.cx, cam.lens.cy, cam.lens.f_px, m.heading_deg, m.tilt_deg * math.sin(a), m.tilt_deg * math.cos(a)]
    if include_k and cam.lens.projection == "polynomial":
        out += list(cam.lens.k)
    return np.array(out, dtype=float)


def _lens_with(cam, p):
    """The lens of ``cam`` with (cx, cy, f) = p[:3] and, if present, k = p[6:]."""
    if len(p) > 6:
        return cam.lens.replace(cx=float(p[0]), cy=float(p[1]), f_px=float(p[2]), k=tuple(float(v) for v in p[6:]))
    return cam.lens.replace(cx=float(p[0]), cy=float(p[1]), f_px=float(p[2]))


def _check_cal_columns(cam, q, name="params"):
    n = q.shape[-1]
    if n != 6 and not (n == 6 + _n_k(cam) and n > 6):
        want = "6" if _n_k(cam) == 0 else f"6 or {6 + _n_k(cam)} (with k1..k{_n_k(cam)})"
        raise InputError(f"{name}: expected {want} calibration parameters per row, got {n}")


def camera_with_params(camera, params) -> Camera:
    """A copy of ``camera`` with the six calibration parameters replaced.

    Parameters
    ----------
    camera : Camera or Calibration
        Nominal camera (projection, fov, size and polynomial terms are kept).
    params : array_like of shape (6,) or (6 + n_k,)
        ``cx_px [px], cy_px [px], f_px [px], heading_deg [deg], tilt_east_deg [deg], tilt_north_deg [deg]``,
        then for a polynomial lens optionally its ``k1..kn`` [-].
    """
    cam = getattr(camera, "camera", camera)
    p = np.asarray(params, dtype=float).ravel()
    if (p.size != 6 and p.size != 6 + _n_k(cam)) or p.size < 6 or not np.all(np.isfinite(p)):
        raise InputError(f"params: expected 6 finite calibration parameters {CALIBRATION_PARAMETERS}"
                         f"{' (+ k1..kn)' if _n_k(cam) else ''}, got {p}")
    te, tn = p[4], p[5]
    tilt = math.hypot(te, tn)
    az = math.degrees(math.atan2(te, tn)) if tilt > 0 else 0.0
    lens = _lens_with(cam, p)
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


def calibration_covariance(calibration, include_k: bool = False) -> np.ndarray:
    """6x6 covariance of :data:`CALIBRATION_PARAMETERS` from a calibration result.

    Accepts an :class:`allsky_core.calibration.Calibration` (``parameter_names``
    and ``covariance``), a dict ``{"names": [...], "matrix": [[...]]}``, a dict
    of dicts ``{name: {name: value}}`` or a (6, 6) array in
    :data:`CALIBRATION_PARAMETERS` order. Names understood: ``cx``, ``cy``,
    ``f``, ``heading``, ``tilt_east``, ``tilt_north`` with or without a unit
    suffix (``_px``, ``_deg``; ``_rad`` is converted to degrees). Other
    parameters (polynomial ``k1``...) are dropped unless ``include_k``: then
    the result is ``(6 + n_k, 6 + n_k)`` with ``k1..kn`` after the six, n_k the
    highest ``k`` index reported (or of the calibration's polynomial lens). NaN
    entries (parameters the calibration held fixed) and unreported parameters
    get zero variance.
    """
    cam = getattr(calibration, "camera", None)
    names = getattr(calibration, "parameter_names", None)
    cov = getattr(calibration, "covariance", calibration)
    if cov is None:
        raise InputError("calibration.covariance: the calibration carries no covariance")
    if names is not None:
        names = list(names)
        mat = np.nan_to_num(np.asarray(cov, dtype=float), nan=0.0)
    elif isinstance(cov, (np.ndarray, list, tuple)):
        c = np.asarray(cov, dtype=float)
        if include_k and c.ndim == 2 and c.shape[0] > 6:
            return check_covariance("calibration.covariance", c, c.shape[0])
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
    idx, scale = [], []
    for n in names:
        base = n.lower()
        s = math.degrees(1.0) if base.endswith("_rad") else 1.0
        for suffix in ("_px", "_deg", "_rad"):
            if base.endswith(suffix):
                base = base[: -len(suffix)]
        i = {"cx": 0, "cy": 1, "f": 2, "heading": 3, "tilt_east": 4, "tilt_north": 5}.get(base)
        if i is None and include_k and len(base) == 2 and base[0] == "k" and base[1] in "1234":
            i, s = 5 + int(base[1]), 1.0
        idx.append(i)
        scale.append(s)
    n_k = max([i - 5 for i in idx if i is not None and i > 5] + [_n_k(cam) if include_k and cam is not None else 0])
    out = np.zeros((6 + n_k, 6 + n_k))
    for i, (a, sa) in enumerate(zip(idx, scale)):
        for j, (b, sb) in enumerate(zip(idx, scale)):
            if a is not None and b is not None:
                out[a, b] = mat[i, j] * sa * sb
    return out


# -- zenith-angle map ------------------------------------------------------------------
def _groups(cal_rows):
    """Indices of rows that share the same calibration vector."""
    cal_rows = np.asarray(cal_rows, dtype=float)
    if cal_rows.shape[0] and np.all(cal_rows == cal_rows[0]):
        return cal_rows[:1], np.zeros(cal_rows.shape[0], dtype=int)
    uniq, inv = np.unique(cal_rows, axis=0, return_inverse=True)
    return uniq, inv.ravel()


def directions_of_pixels(camera, pixels, params=None, *, outside: str = "raise") -> np.ndarray:
    """Unit ENU directions of pixels through a camera with (optionally) replaced calibration.

    Parameters
    ----------
    camera : Camera or Calibration
        Nominal camera.
    pixels : array_like of shape (N, 2)
        (u, v) [px].
    params : array_like of shape (6,) or (N, 6), optional
        Calibration parameters per point (defaults to the camera's own); 6 + n_k
        columns with a polynomial lens's coefficients.
    outside : {"raise", "nan"}
        What a pixel outside the image circle gives: an error, or a NaN row
        (used by sampled propagation, where a few samples may leave the image).

    Raises
    ------
    BelowHorizonError
        A pixel lies outside the image circle (``outside="raise"``).
    """
    if outside not in ("raise", "nan"):
        raise InputError(f"outside: expected 'raise' or 'nan', got {outside!r}")
    cam = getattr(camera, "camera", camera)
    pix = np.atleast_2d(np.asarray(pixels, dtype=float))
    n = pix.shape[0]
    if params is None:
        params = camera_params(cam)
    params = np.asarray(params, dtype=float)
    if params.ndim == 1:
        d, valid = camera_with_params(cam, params).unproject(pix)
    else:
        if params.ndim != 2 or params.shape[0] != n:
            raise InputError(f"params: expected shape (6,) or ({n}, 6), got {params.shape}")
        _check_cal_columns(cam, params)
        # Same as Camera.unproject per row (lens.unproject, then R @ d_cam), grouped by
        # lens parameters so each lens is built once; rotations come from Mount.rotation.
        d = np.empty((n, 3))
        valid = np.empty(n, bool)
        lp = np.hstack([params[:, :3], params[:, 6:]])
        uniq, inv = _groups(lp)
        rots = mount_rotations(params[:, 3:6])
        for g, p in enumerate(uniq):
            sel = inv == g
            lens = _lens_with(cam, np.concatenate([p[:3], [0.0, 0.0, 0.0], p[3:]]))
            dc, valid[sel] = lens.unproject(pix[sel])
            d[sel] = np.einsum("nij,nj->ni", rots[sel], dc)
    if outside == "nan":
        d = np.where(valid[:, None], d, np.nan)
        return d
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
    params : array_like of shape (N, 6) or (N, 6 + n_k)
        Calibration parameters per row (with a polynomial lens's k).

    Returns
    -------
    pixels : ndarray of shape (N, 2) [px]; valid : ndarray of bool, shape (N,)
    """
    cam = getattr(camera, "camera", camera)
    p = np.atleast_2d(np.asarray(points_rel_enu_m, dtype=float))
    q = np.atleast_2d(np.asarray(params, dtype=float))
    _check_cal_columns(cam, q)
    rots = mount_rotations(q[:, 3:6])
    dc = np.einsum("nji,nj->ni", rots, p)  # R^T d
    pix = np.empty((p.shape[0], 2))
    valid = np.empty(p.shape[0], bool)
    uniq, inv = _groups(np.hstack([q[:, :3], q[:, 6:]]))
    for g, lp in enumerate(uniq):
        sel = inv == g
        lens = _lens_with(cam, np.concatenate([lp[:3], [0.0, 0.0, 0.0], lp[3:]]))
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

    def nominal_inputs(self, pix_a, pix_b, *, include_k: bool = False, positions: bool = False) -> np.ndarray:
        """Input rows ``[uA, vA, uB, vB, calA, calB]`` with the nominal calibration, shape (N, 16).

        ``include_k`` appends each polynomial lens's ``k1..kn`` to its calibration block;
        ``positions`` appends ``posA(3), posB(3)`` (see :func:`stereo_layout`).
        """
        pa, pb = np.atleast_2d(pix_a).astype(float), np.atleast_2d(pix_b).astype(float)
        n = pa.shape[0]
        qa, qb = camera_params(self.camera_a, include_k), camera_params(self.camera_b, include_k)
        parts = [pa, pb, np.broadcast_to(qa, (n, qa.size)), np.broadcast_to(qb, (n, qb.size))]
        if positions:
            parts.append(np.broadcast_to(np.concatenate([self.position_a_enu_m, self.position_b_enu_m]), (n, 6)))
        return np.hstack(parts)

    def project(self, points_enu_m):
        """Pixels of ENU points in both nominal cameras, and a mask of points inside both fields of view."""
        p = np.atleast_2d(np.asarray(points_enu_m, dtype=float))
        ca, cb = getattr(self.camera_a, "camera", self.camera_a), getattr(self.camera_b, "camera", self.camera_b)
        pa, va = ca.project(p - np.asarray(self.position_a_enu_m))
        pb, vb = cb.project(p - np.asarray(self.position_b_enu_m))
        return pa, pb, va & vb


def stereo_layout(n_k=(0, 0), positions: bool = False) -> dict:
    """Column slices of a stereo input row: ``pix_a, pix_b, cal_a, cal_b`` and, with positions, ``pos_a, pos_b``.

    Parameters
    ----------
    n_k : pair of int
        Polynomial coefficients carried in each calibration block (0: k held at its nominal value).
    positions : bool
        Whether the station positions (ENU [m]) are inputs.
    """
    na, nb = (int(v) for v in n_k)
    if na < 0 or nb < 0:
        raise InputError(f"n_k: expected non-negative counts of polynomial coefficients, got {n_k!r}")
    a0, b0 = 4, 10 + na
    out = {"pix_a": slice(0, 2), "pix_b": slice(2, 4), "cal_a": slice(a0, a0 + 6 + na), "cal_b": slice(b0, b0 + 6 + nb)}
    end = b0 + 6 + nb
    if positions:
        out["pos_a"], out["pos_b"] = slice(end, end + 3), slice(end + 3, end + 6)
        end += 6
    out["n"] = end
    return out


def stereo_points(rig: StereoRig, x, *, n_k=(0, 0), positions: bool = False, front_only: bool = False) -> np.ndarray:
    """Two-camera cloud point (E, N, U) from input rows (two rays, least squares).

    Parameters
    ----------
    rig : StereoRig
        Cameras and positions.
    x : array_like of shape (N, 16)
        ``[uA, vA, uB, vB, calA(6), calB(6)]`` per point [px, px, px, px, cal units];
        wider with ``n_k`` / ``positions`` (:func:`stereo_layout`).
    n_k : pair of int
        Polynomial coefficients in each calibration block.
    positions : bool
        The rows end with the station positions ``posA(3), posB(3)`` [m] (GPS error).
    front_only : bool
        Estimator rules of :func:`allsky_core.geometry.cloudbase_two` (rays meet in
        front of both cameras, above the lower station): other rows, and pixels
        outside an image circle, give NaN instead of an error.

    Returns
    -------
    ndarray of shape (N, 3)
        Points in ENU [m].
    """
    lay = stereo_layout(n_k, positions)
    x = np.atleast_2d(np.asarray(x, dtype=float))
    if x.shape[1] != lay["n"]:
        raise InputError(f"x: expected stereo input rows of {lay['n']} values, got shape {x.shape}")
    how = "nan" if front_only else "raise"
    da = directions_of_pixels(rig.camera_a, x[:, lay["pix_a"]], x[:, lay["cal_a"]], outside=how)
    db = directions_of_pixels(rig.camera_b, x[:, lay["pix_b"]], x[:, lay["cal_b"]], outside=how)
    n = x.shape[0]
    if positions:
        oa, ob = x[:, lay["pos_a"]], x[:, lay["pos_b"]]
    else:
        oa = np.broadcast_to(np.asarray(rig.position_a_enu_m), (n, 3))
        ob = np.broadcast_to(np.asarray(rig.position_b_enu_m), (n, 3))
    if not front_only:
        origins = np.stack([oa, ob]) if positions else np.array([rig.position_a_enu_m, rig.position_b_enu_m])
        pts, _ = triangulate_rays(origins, np.stack([da, db]))
        return pts
    pts = np.full((n, 3), np.nan)
    ok = np.all(np.isfinite(da), axis=1) & np.all(np.isfinite(db), axis=1)
    if ok.any():
        # Rays closer to parallel than 1e-9 rad would raise: their point is at infinity (rejected).
        cross = np.linalg.norm(np.cross(da, db), axis=1)
        ok &= cross > 1e-8
    if ok.any():
        p, _ = triangulate_rays(np.stack([oa[ok], ob[ok]]), np.stack([da[ok], db[ok]]))
        ta = np.einsum("ni,ni->n", p - oa[ok], da[ok])
        tb = np.einsum("ni,ni->n", p - ob[ok], db[ok])
        good = (ta > 0) & (tb > 0) & (p[:, 2] > np.minimum(oa[ok, 2], ob[ok, 2]))
        p[~good] = np.nan
        pts[ok] = p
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
    method : ndarray of str, shape (N,), optional
        How each row's σ and interval were obtained: ``"first_order"`` or ``"sampled"``
        (:func:`allsky_core.uncertainty.nonlinear.sample_rows`).
    first_order_covariance : ndarray of shape (N, m, m), optional
        ``J C Jᵀ`` for every row (equal to ``covariance`` on first-order rows) [m²].
    robust_sigma : ndarray of shape (N, m), optional
        Half width of the central 68.27 % interval (sampled rows), or the first-order σ [m].
    sample_sigma : ndarray of shape (N, m), optional
        Sample standard deviation of the sampled propagation (NaN on first-order rows) [m];
        unstable where the estimate is heavy-tailed.
    valid_fraction : ndarray of shape (N,), optional
        Share of the samples the estimator accepted (1 on first-order rows) [-].

    On sampled rows ``covariance`` is ``D R D`` with ``D`` the robust σ and ``R``
    the first-order correlation, so :attr:`sigma` is the robust σ, and the
    interval is the percentile interval (asymmetric).
    """

    value: np.ndarray
    covariance: np.ndarray
    jacobian: np.ndarray
    ci95_lo: np.ndarray
    ci95_hi: np.ndarray
    names: tuple
    method: np.ndarray | None = None
    first_order_covariance: np.ndarray | None = None
    robust_sigma: np.ndarray | None = None
    sample_sigma: np.ndarray | None = None
    valid_fraction: np.ndarray | None = None

    @property
    def first_order_sigma(self) -> np.ndarray:
        """First-order 1σ of each output, shape (N, m) [m]."""
        c = self.covariance if self.first_order_covariance is None else self.first_order_covariance
        return np.sqrt(np.clip(np.diagonal(c, axis1=1, axis2=2), 0.0, None))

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


#: First-order relative σ of the cloud base (σ_U / height above the stations) above which
#: ``propagation="auto"`` samples: where h ∝ 1 / parallax stops being near-linear [-].
SAMPLED_ABOVE_REL_SIGMA = 0.10
#: Samples per point of the sampled propagation [-].
SAMPLED_N = 400


def gps_covariance(horizontal_sigma_m: float, vertical_sigma_m: float) -> np.ndarray:
    """3x3 ENU covariance of a station position from its GPS accuracy [m²].

    Parameters
    ----------
    horizontal_sigma_m : float
        1σ per horizontal component (east, north), >= 0 [m].
    vertical_sigma_m : float
        1σ of the height, >= 0 [m].
    """
    h = float(check_sigma("horizontal_sigma_m", horizontal_sigma_m, allow_zero=True))
    v = float(check_sigma("vertical_sigma_m", vertical_sigma_m, allow_zero=True))
    return np.diag([h * h, h * h, v * v])


def _cal_cov(name, cov, camera):
    """A calibration covariance (6x6, or 6+n_k with a polynomial lens's k) and its n_k."""
    if cov is None:
        return np.zeros((6, 6)), 0
    c = np.asarray(cov, dtype=float)
    nk = _n_k(camera)
    if c.ndim != 2 or c.shape[0] not in ((6, 6 + nk) if nk else (6,)):
        want = "(6, 6)" + (f" or ({6 + nk}, {6 + nk}) with k1..k{nk}" if nk else "")
        raise InputError(f"{name}: expected a calibration covariance of shape {want}, got {c.shape}")
    return check_covariance(name, c, c.shape[0]), c.shape[0] - 6


def _with_propagation(first, func_valid, x, cov, propagation, n_samples, rng, threshold, up_ref_m, common=True):
    """Replace the σ and interval of rows where first order fails by sampled propagation."""
    from allsky_core.uncertainty.nonlinear import sample_rows

    if propagation not in ("first_order", "sampled", "auto"):
        raise InputError(f"propagation: expected 'first_order', 'sampled' or 'auto', got {propagation!r}")
    thr = float(check_sigma("sampled_above_rel_sigma", threshold, allow_zero=True))
    n = first.value.shape[0]
    sig = first.sigma
    rel = sig[:, 2] / np.maximum(np.abs(first.value[:, 2] - up_ref_m), 1e-9)
    method = np.full(n, "first_order", dtype=object)
    if propagation == "sampled":
        pick = np.ones(n, bool)
    elif propagation == "auto":
        pick = rel > thr
    else:
        pick = np.zeros(n, bool)
    cov_out = first.covariance.copy()
    lo, hi = first.ci95_lo.copy(), first.ci95_hi.copy()
    rob = sig.copy()
    samp = np.full_like(sig, np.nan)
    frac = np.ones(n)
    if pick.any():
        c = np.asarray(cov, dtype=float)
        cs = c[pick] if c.ndim == 3 else c
        sp = sample_rows(func_valid, x[pick], cs, n_samples=n_samples, rng=rng, common=common)
        ok = np.all(np.isfinite(sp.robust_sigma), axis=1)
        idx = np.flatnonzero(pick)[ok]
        with np.errstate(invalid="ignore", divide="ignore"):
            r = first.covariance[idx] / np.einsum("ki,kj->kij", sig[idx], sig[idx])
        r = np.nan_to_num(r, nan=0.0)
        d = sp.robust_sigma[ok]
        cov_out[idx] = np.einsum("ki,kij,kj->kij", d, r, d)
        lo[idx], hi[idx] = sp.ci95_lo[ok], sp.ci95_hi[ok]
        rob[idx], samp[idx] = d, sp.sigma[ok]
        frac[np.flatnonzero(pick)] = sp.valid_fraction
        method[idx] = "sampled"
    return ChainResult(first.value, cov_out, first.jacobian, lo, hi, first.names, method, first.covariance, rob, samp,
                       frac)


def stereo_uncertainty(
    rig: StereoRig, pix_a, pix_b, *, pixel_sigma_px: float, cov_cal_a=None, cov_cal_b=None, intervals: bool = True,
    cov_position_a=None, cov_position_b=None, propagation: str = "first_order", n_samples: int = SAMPLED_N,
    rng=None, sampled_above_rel_sigma: float = SAMPLED_ABOVE_REL_SIGMA, sample_common: bool = True,
) -> ChainResult:
    """Two-camera cloud point (E, N, U) and its covariance from pixel, calibration and station-position covariance.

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
        :func:`calibration_covariance`); zero when omitted [px², deg²]. With a
        polynomial lens it may be ``(6 + n_k, 6 + n_k)``, its k1..kn last
        (``calibration_covariance(cal, include_k=True)``) [.., -²].
    intervals : bool
        Compute the 95 % intervals from the input-ellipse bounds (skewed cloud base).
    cov_position_a, cov_position_b : array_like of shape (3, 3), optional
        ENU covariance of each station's position (GPS error, :func:`gps_covariance`) [m²];
        its baseline part moves the base, its common part shifts the point.
    propagation : {"first_order", "sampled", "auto"}
        ``"first_order"``: ``J C Jᵀ`` with ellipse-bound (or Gaussian) intervals.
        ``"sampled"``: every row by :func:`allsky_core.uncertainty.nonlinear.sample_rows`
        through the estimator's rules (rays must meet in front of both cameras):
        σ = robust σ (half the central 68.27 % interval), percentile interval.
        ``"auto"``: sampled only where the first-order relative σ of the base exceeds
        ``sampled_above_rel_sigma``. The first-order result stays in ``first_order_covariance``.
    n_samples : int
        Samples per row for the sampled propagation.
    rng : numpy.random.Generator or int, optional
        Random generator or seed of the sampled propagation.
    sampled_above_rel_sigma : float
        Threshold of ``"auto"`` (default :data:`SAMPLED_ABOVE_REL_SIGMA`) [-].
    sample_common : bool
        One set of draws for all rows (``common`` of :func:`~allsky_core.uncertainty.nonlinear.sample_rows`).
    """
    ca, na = _cal_cov("cov_cal_a", cov_cal_a, rig.camera_a)
    cb, nb = _cal_cov("cov_cal_b", cov_cal_b, rig.camera_b)
    positions = cov_position_a is not None or cov_position_b is not None
    extra = []
    if positions:
        extra = [check_covariance("cov_position_a", np.zeros((3, 3)) if cov_position_a is None else cov_position_a, 3),
                 check_covariance("cov_position_b", np.zeros((3, 3)) if cov_position_b is None else cov_position_b, 3)]
    s = float(check_sigma("pixel_sigma_px", pixel_sigma_px, allow_zero=True))
    blocks = [np.eye(4) * s * s, ca, cb, *extra]
    cov = np.zeros((sum(b.shape[0] for b in blocks),) * 2)
    i = 0
    for b in blocks:
        cov[i : i + b.shape[0], i : i + b.shape[0]] = b
        i += b.shape[0]
    pa, pb = np.atleast_2d(pix_a).astype(float), np.atleast_2d(pix_b).astype(float)
    nrow = pa.shape[0]
    qa = camera_params(rig.camera_a, include_k=na > 0)
    qb = camera_params(rig.camera_b, include_k=nb > 0)
    parts = [pa, pb, np.broadcast_to(qa, (nrow, qa.size)), np.broadcast_to(qb, (nrow, qb.size))]
    if positions:
        parts.append(np.broadcast_to(np.concatenate([rig.position_a_enu_m, rig.position_b_enu_m]), (nrow, 6)))
    x = np.hstack(parts)
    steps = np.concatenate([[PIXEL_STEP_PX] * 4, _cal_steps(na), _cal_steps(nb), [POSITION_STEP_M] * (6 if positions else 0)])
    f = lambda xx: stereo_points(rig, xx, n_k=(na, nb), positions=positions)
    first = _finish(f, x, steps, cov, ("east_m", "north_m", "up_m"), intervals and propagation != "sampled")
    if propagation == "first_order":
        return first
    fv = lambda xx: stereo_points(rig, xx, n_k=(na, nb), positions=positions, front_only=True)
    up_ref = 0.5 * (rig.position_a_enu_m[2] + rig.position_b_enu_m[2])
    return _with_propagation(first, fv, x, cov, propagation, n_samples, rng, sampled_above_rel_sigma, up_ref,
                             sample_common)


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
