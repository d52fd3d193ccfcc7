"""Least-squares fit of a fisheye camera to known directions (generalised collinearity).

Seed 001 (De Lama Blasco 2017, sections 2.1.2 and 2.1.5) writes the
collinearity equations ``l = F(x)`` of a pinhole camera, linearises them and
solves ``A dx = L + v`` by least squares; the precision of the unknowns is the
inverse normal matrix scaled by the a-posteriori variance factor. Here ``F`` is
a fisheye camera (``docs/conventions.md``): the pixel of an ENU direction ``d``
is ``c + g(theta) (cos psi, sin psi)`` with ``(theta, psi)`` the polar angles of
``R^T d``, ``g`` one of the projection families or the Kannala-Brandt
polynomial, and ``R = R_tilt R_heading`` the mount rotation.

Unknowns: principal point ``cx, cy`` [px], scale ``f_px`` [px], polynomial
coefficients ``k1..kn`` [-] (``polynomial`` only), ``heading_deg`` and the tilt
vector ``tilt_east_deg, tilt_north_deg`` (the optical axis leans by
``hypot(te, tn)`` towards azimuth ``atan2(te, tn)``; this parameterisation is
smooth through zero tilt).

The covariance of the unknowns is ``sigma0^2 N^-1`` with ``N = J^T J`` and
``sigma0^2 = v^T v / (n - u)`` (n observations = 2 per point, u unknowns).
Projections are chosen among candidates by the Bayesian (or Akaike)
information criterion of the Gaussian likelihood, ``n ln(v^T v / n) + u ln n``
(noise level unknown) or ``v^T P v + u ln n`` (known standard errors).

References
----------
Kannala, J. and Brandt, S. S. (2006). IEEE TPAMI 28(8), 1335-1340.
doi:10.1109/TPAMI.2006.153
Schwarz, G. (1978). Estimating the dimension of a model. Ann. Stat. 6(2),
461-464. doi:10.1214/aos/1176344136
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from allsky_core.camera import Camera, Mount, enu_from_zenith_azimuth, zenith_azimuth_from_enu
from allsky_core.errors import DegenerateGeometryError, InputError, TooFewPointsError
from allsky_core.lens import FISHEYE_PROJECTIONS, Lens, dradius_dtheta, radius_from_theta

#: Candidate projections for :func:`select_projection`: the four families and
#: Kannala-Brandt polynomials with 1 to 4 coefficients.
DEFAULT_CANDIDATES = tuple((p, 0) for p in FISHEYE_PROJECTIONS) + tuple(("polynomial", n) for n in (1, 2, 3, 4))


def parameter_names(projection: str, n_k: int = 0) -> list:
    """Names of the unknowns, in the order of the parameter vector."""
    ks = [f"k{i + 1}" for i in range(n_k)] if projection == "polynomial" else []
    return ["cx", "cy", "f_px", *ks, "heading_deg", "tilt_east_deg", "tilt_north_deg"]


def rotation_from_angles(heading_deg: float, tilt_east_deg: float, tilt_north_deg: float) -> np.ndarray:
    """Camera-to-ENU rotation ``R_tilt @ R_heading`` of :class:`~allsky_core.camera.Mount` (3, 3)."""
    r_heading = Mount(heading_deg=float(np.mod(heading_deg, 360.0))).rotation
    rotvec = np.radians([-tilt_north_deg, tilt_east_deg, 0.0])
    return Rotation.from_rotvec(rotvec).as_matrix() @ r_heading


def mount_from_angles(heading_deg: float, tilt_east_deg: float, tilt_north_deg: float) -> Mount:
    """The :class:`Mount` of a heading and a tilt vector [deg]."""
    tilt = math.hypot(tilt_east_deg, tilt_north_deg)
    az = math.degrees(math.atan2(tilt_east_deg, tilt_north_deg)) % 360.0 if tilt > 0 else 0.0
    return Mount(heading_deg=float(np.mod(heading_deg, 360.0)), tilt_deg=float(tilt), tilt_azimuth_deg=float(az))


def angles_from_rotation(R) -> tuple:
    """(heading_deg, tilt_east_deg, tilt_north_deg) of a camera-to-ENU rotation ``R_tilt @ R_heading``."""
    R = np.asarray(R, float)
    axis = R[:, 2]
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, axis[2]))))
    az = math.atan2(axis[0], axis[1])
    te, tn = tilt * math.sin(az), tilt * math.cos(az)
    r_tilt = Rotation.from_rotvec(np.radians([-tn, te, 0.0])).as_matrix()
    r_head = r_tilt.T @ R
    y_cam = r_head[:, 1]  # image-down = (-sin h, -cos h, 0)
    heading = math.degrees(math.atan2(-y_cam[0], -y_cam[1])) % 360.0
    return heading, te, tn


def rotate_about_vertical(R, angle_deg: float) -> np.ndarray:
    """``Rz @ R``: the rotation turned clockwise seen from above (azimuths grow by ``angle_deg``)."""
    a = math.radians(angle_deg)
    rz = np.array([[math.cos(a), math.sin(a), 0.0], [-math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return rz @ np.asarray(R, float)


def rotate_tilt_covariance(cov_en, angle_deg: float) -> np.ndarray:
    """Covariance of a tilt vector (east, north) turned about the vertical by ``angle_deg`` with its camera."""
    r = rotate_about_vertical(np.eye(3), angle_deg)[:2, :2]
    return r @ np.asarray(cov_en, float) @ r.T


def tilt_vector_from_mount(mount: Mount) -> tuple:
    """(tilt_east_deg, tilt_north_deg) of a mount [deg]."""
    a = math.radians(mount.tilt_azimuth_deg)
    return mount.tilt_deg * math.sin(a), mount.tilt_deg * math.cos(a)


def camera_to_parameters(camera: Camera, n_k: int | None = None) -> np.ndarray:
    """Parameter vector of a camera (see :func:`parameter_names`)."""
    lens = camera.lens
    te, tn = tilt_vector_from_mount(camera.mount)
    ks = []
    if lens.projection == "polynomial":
        n_k = len(lens.k) if n_k is None else n_k
        ks = list(lens.k[:n_k]) + [0.0] * max(0, n_k - len(lens.k))
    return np.array([lens.cx, lens.cy, lens.f_px, *ks, camera.mount.heading_deg, te, tn], float)


def project_parameters(x, projection: str, directions_enu) -> np.ndarray:
    """Pixels (u, v) of ENU directions for a parameter vector, without field-of-view clipping.

    Parameters
    ----------
    x : array_like
        Parameter vector (see :func:`parameter_names`).
    projection : str
        Projection family or ``polynomial``.
    directions_enu : array_like of shape (N, 3)
        Directions in ENU [-].

    Returns
    -------
    ndarray of shape (N, 2)
        (u, v) [px].
    """
    x = np.asarray(x, float)
    cx, cy, f = x[0], x[1], x[2]
    k = x[3:-3] if projection == "polynomial" else ()
    R = rotation_from_angles(x[-3], x[-2], x[-1])
    d = np.asarray(directions_enu, float) @ R
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    theta = np.arccos(np.clip(d[:, 2], -1.0, 1.0))
    psi = np.arctan2(d[:, 1], d[:, 0])
    r = radius_from_theta(projection, theta, f, k)
    return np.stack([cx + r * np.cos(psi), cy + r * np.sin(psi)], axis=1)


def _polygon_centroid(poly):
    """Area centroids (N, 2) of polygons (N, K, 2) (shoelace formula)."""
    x, y = poly[..., 0], poly[..., 1]
    x1, y1 = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    cr = x * y1 - x1 * y
    a = cr.sum(axis=1) / 2.0
    cx = ((x + x1) * cr).sum(axis=1) / (6.0 * a)
    cy = ((y + y1) * cr).sum(axis=1) / (6.0 * a)
    return np.stack([cx, cy], axis=1)


def project_targets(x, projection: str, directions_enu, outlines_enu=None) -> np.ndarray:
    """Model pixels of targets: the projected direction, or the area centroid of the projected outline.

    A finite target (a marker disk) images as a blob whose brightness centroid is
    the area centroid of its projected outline, not the projection of its centre
    (about 0.02 px apart for 6 mm markers at 30 cm); ``outlines_enu`` (N, K, 3)
    gives K directions around each target's rim.
    """
    if outlines_enu is None:
        return project_parameters(x, projection, directions_enu)
    o = np.asarray(outlines_enu, float)
    n, k, _ = o.shape
    pix = project_parameters(x, projection, o.reshape(-1, 3)).reshape(n, k, 2)
    return _polygon_centroid(pix)


@dataclasses.dataclass(frozen=True)
class CameraFit:
    """Result of one least-squares camera fit.

    Attributes
    ----------
    camera : Camera
        The fitted camera (lens with principal point, scale, projection, fov; mount).
    projection : str
        Projection fitted.
    parameter_names : tuple of str
        Names of the unknowns.
    parameters : ndarray of shape (u,)
        Estimated unknowns (units in the names: px, -, deg).
    covariance : ndarray of shape (u, u)
        ``sigma0^2 N^-1`` in the units of the parameters.
    sigma0_px : float
        A-posteriori standard deviation of unit weight: [px] of one coordinate for
        unweighted fits, unitless when ``pixel_sigma_px`` was given.
    residuals_px : ndarray of shape (N, 2)
        Observed minus computed pixel of every point (NaN-free; outliers included) [px].
    inliers : ndarray of bool, shape (N,)
        Points kept by the adjustment.
    rmse_px : float
        Root-mean-square of the inliers' 2-D residual lengths [px].
    n_observations, n_unknowns : int
        2 x inliers, and u.
    aic, bic : float
        Information criteria of the Gaussian likelihood [-].
    """

    camera: Camera
    projection: str
    parameter_names: tuple
    parameters: np.ndarray
    covariance: np.ndarray
    sigma0_px: float
    residuals_px: np.ndarray
    inliers: np.ndarray
    rmse_px: float
    n_observations: int
    n_unknowns: int
    aic: float
    bic: float

    @property
    def standard_errors(self) -> dict:
        """Standard error of every unknown, by name."""
        return {n: float(np.sqrt(self.covariance[i, i])) for i, n in enumerate(self.parameter_names)}

    @property
    def values(self) -> dict:
        """Estimated unknowns, by name."""
        return {n: float(self.parameters[i]) for i, n in enumerate(self.parameter_names)}

    def covariance_dict(self) -> dict:
        """Covariance as ``{"names": [...], "matrix": [[...]]}``."""
        return {"names": list(self.parameter_names), "matrix": self.covariance.tolist()}


def _jacobian(fun, x, steps):
    cols = []
    for i, h in enumerate(steps):
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        cols.append((fun(xp) - fun(xm)) / (2 * h))
    return np.stack(cols, axis=1)


def initial_heading_deg(directions_enu, pixels_px, cx: float, cy: float) -> float:
    """Rough heading: circular mean of true azimuth minus the heading-0 pixel azimuth [deg]."""
    _, az = zenith_azimuth_from_enu(np.asarray(directions_enu, float))
    p = np.asarray(pixels_px, float)
    du, dv = p[:, 0] - cx, p[:, 1] - cy
    a0 = np.arctan2(-du, -dv)
    r = np.hypot(du, dv)
    far = r > 0.2 * np.max(r)
    return math.degrees(np.angle(np.mean(np.exp(1j * (az - a0)[far])))) % 360.0


def _initial_parameters(dirs, pix, projection, n_k, width, height, fov_deg, initial):
    ks = [0.0] * n_k if projection == "polynomial" else []
    zen, az = zenith_azimuth_from_enu(dirs)
    if initial is not None:
        x_init = camera_to_parameters(initial, n_k if initial.lens.projection == "polynomial" else None)
        cx0, cy0 = x_init[0], x_init[1]
        if initial.lens.projection == projection:
            return x_init if projection != "polynomial" or len(x_init) == len(ks) + 6 else \
                np.array([*x_init[:3], *ks, *x_init[-3:]])
        # Same image-circle radius, another projection.
        half = math.radians(min(fov_deg, 180.0) if projection == "orthographic" else fov_deg) / 2
        r_circ = float(radius_from_theta(initial.lens.projection, half, initial.lens.f_px, initial.lens.k))
        f0 = r_circ / float(radius_from_theta(projection, half, 1.0))
        return np.array([cx0, cy0, f0, *ks, *x_init[-3:]])
    cx0, cy0 = (width - 1) / 2.0, (height - 1) / 2.0
    du, dv = pix[:, 0] - cx0, pix[:, 1] - cy0
    g1 = radius_from_theta("equidistant" if projection == "polynomial" else projection, zen, 1.0)
    r = np.hypot(du, dv)
    f0 = float(np.sum(r * g1) / np.sum(g1 * g1))
    # Heading: azimuth of each pixel for heading 0 (north up, east left) versus its true azimuth.
    a0 = np.arctan2(-du, -dv)
    far = r > 0.05 * max(width, height)
    h = np.angle(np.mean(np.exp(1j * (az - a0)[far if far.sum() >= 2 else slice(None)])))
    return np.array([cx0, cy0, f0, *ks, math.degrees(h) % 360.0, 0.0, 0.0])


def fit_camera(directions_enu, pixels_px, projection: str, width: int, height: int, fov_deg: float,
               *, n_k: int = 4, initial: Camera | None = None, fit_tilt: bool = True,
               reject_outliers: bool = True, rejection_chi2: float = 13.8, use=None,
               outlines_enu=None, offsets_px=None, pixel_sigma_px=None, horizon_circle=None,
               priors=None) -> CameraFit:
    """Fit a fisheye camera to points of known direction (generalised collinearity, seed 001 eq. 2-3).

    Parameters
    ----------
    directions_enu : array_like of shape (N, 3)
        Known directions from the camera to each point, in ENU [-].
    pixels_px : array_like of shape (N, 2)
        Measured pixels (u, v) of the points [px].
    projection : str
        ``equidistant``, ``equisolid``, ``orthographic``, ``stereographic`` or ``polynomial``.
    width, height : int
        Image size [px].
    fov_deg : float
        Nominal full field of view of the lens (sets the image circle of the result) [deg].
    n_k : int
        Number of Kannala-Brandt coefficients for ``polynomial`` (1 to 4) [-].
    initial : Camera, optional
        Starting camera; by default the image centre, a radial-scale estimate and
        the mean azimuth offset.
    fit_tilt : bool
        Estimate the tilt vector (otherwise held at the initial value) [-].
    reject_outliers : bool
        Drop points whose squared standardised residual exceeds ``rejection_chi2``
        (chi-square, 2 degrees of freedom, 99.9 % by default) and refit [-].
    use : array_like of bool, shape (N,), optional
        Points allowed in the adjustment (default all); the others only get residuals.
    outlines_enu : array_like of shape (N, K, 3), optional
        Rim directions of finite targets; their model pixel is the projected
        outline's area centroid (see :func:`project_targets`).
    offsets_px : array_like of shape (N, 2), optional
        Fixed offsets added to the projected directions (a precomputed
        outline-centroid correction; cheaper than ``outlines_enu``) [px].
    pixel_sigma_px : float or array_like of shape (N,), optional
        A-priori standard error of each point's coordinates; residuals are
        weighted by its inverse (then ``sigma0`` is unitless, ~1 if it is right) [px].
    horizon_circle : tuple, optional
        ``(cx, cy, radius_px, sigma_centre_px, sigma_radius_px)`` of a detected
        horizon ring (zenith 90 deg): three more observations, compared with the
        circle through the model's projection of the horizon (a combined
        adjustment with the horizon, which pins tilt and scale). The ring enters
        as its circle rather than as hundreds of edge points, whose errors are
        correlated around the ring [px].
    priors : dict, optional
        ``name -> (value, sigma)``: prior observations of unknowns (e.g. the
        principal point from the image circle) [units of the unknown].

    Returns
    -------
    CameraFit

    Raises
    ------
    TooFewPointsError
        Fewer points than needed for the unknowns plus redundancy.
    DegenerateGeometryError
        Collinear points or a singular normal matrix.
    """
    dirs = np.asarray(directions_enu, float)
    pix = np.asarray(pixels_px, float)
    if dirs.ndim != 2 or dirs.shape[1] != 3:
        raise InputError(f"directions_enu: expected shape (N, 3), got {dirs.shape}")
    if pix.shape != (len(dirs), 2):
        raise InputError(f"pixels_px: expected shape ({len(dirs)}, 2) to match directions_enu, got {pix.shape}")
    if not (np.all(np.isfinite(dirs)) and np.all(np.isfinite(pix))):
        raise InputError("directions_enu/pixels_px: contain NaN or infinite values")
    if projection not in FISHEYE_PROJECTIONS + ("polynomial",):
        raise InputError(f"projection: {projection!r} is not a fisheye family or 'polynomial'")
    if projection == "orthographic" and fov_deg > 180.0:
        raise InputError(f"fov_deg: orthographic lenses cannot see {fov_deg:g} deg (at most 180)")
    n_k = int(n_k) if projection == "polynomial" else 0
    if projection == "polynomial" and not 1 <= n_k <= 4:
        raise InputError(f"n_k: expected 1 to 4 polynomial coefficients, got {n_k}")
    names = parameter_names(projection, n_k)
    u = len(names) - (0 if fit_tilt else 2)
    n_pts = len(dirs)
    if 2 * n_pts < u + 2:
        raise TooFewPointsError(
            f"pixels_px: {n_pts} points give {2 * n_pts} observations; {projection} with {u} unknowns "
            f"needs at least {(u + 3) // 2} points"
        )
    centred = pix - pix.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] == 0 or sv[1] / sv[0] < 1e-3:
        raise DegenerateGeometryError(
            f"pixels_px: the {n_pts} points are collinear in the image (singular values {sv[0]:.3g}, {sv[1]:.3g})"
        )

    x0 = _initial_parameters(dirs, pix, projection, n_k, width, height, fov_deg, initial)
    outl = None if outlines_enu is None else np.asarray(outlines_enu, float)
    if outl is not None and (outl.ndim != 3 or outl.shape[0] != n_pts or outl.shape[2] != 3):
        raise InputError(f"outlines_enu: expected shape ({n_pts}, K, 3), got {outl.shape}")
    offs = np.zeros_like(pix) if offsets_px is None else np.asarray(offsets_px, float).reshape(pix.shape)
    sig_p = np.ones(n_pts) if pixel_sigma_px is None else np.broadcast_to(np.asarray(pixel_sigma_px, float),
                                                                          (n_pts,)).copy()
    if np.any(~(sig_p > 0)):
        raise InputError("pixel_sigma_px: expected positive standard errors")
    hz = None if horizon_circle is None else tuple(float(v) for v in horizon_circle)
    if hz is not None and (len(hz) != 5 or not (hz[3] > 0 and hz[4] > 0)):
        raise InputError(f"horizon_circle: expected (cx, cy, radius, sigma_centre > 0, sigma_radius > 0), got {hz}")
    ring = enu_from_zenith_azimuth(np.full(90, math.pi / 2), np.linspace(0, 2 * math.pi, 90, endpoint=False))
    pri = []
    for name, (val, sg) in (priors or {}).items():
        if name not in names:
            raise InputError(f"priors: {name!r} is not an unknown of {projection}; expected one of {names}")
        if not sg > 0:
            raise InputError(f"priors: standard error of {name!r} must be positive, got {sg!r}")
        pri.append((names.index(name), float(val), float(sg)))

    def proj_sel(x, sel):
        return project_targets(x, projection, dirs[sel], None if outl is None else outl[sel]) + offs[sel]

    def horizon_resid(x):
        # The model's horizon ring, as a circle (Kasa's linear fit to 90 projected points) [px].
        p = project_parameters(x, projection, ring)
        A = np.column_stack([p[:, 0], p[:, 1], np.ones(len(p))])
        sol, *_ = np.linalg.lstsq(A, (p ** 2).sum(axis=1), rcond=None)
        cxm, cym = sol[0] / 2, sol[1] / 2
        rm = math.sqrt(max(sol[2] + cxm ** 2 + cym ** 2, 0.0))
        return np.array([(cxm - hz[0]) / hz[3], (cym - hz[1]) / hz[3], (rm - hz[2]) / hz[4]])

    def weighted(x, sel):
        parts = [((pix[sel] - proj_sel(x, sel)) / sig_p[sel, None]).ravel()]
        if hz is not None:
            parts.append(horizon_resid(x))
        if pri:
            parts.append(np.array([(x[i] - v) / sg for i, v, sg in pri]))
        return np.concatenate(parts)

    free = np.ones(len(names), bool)
    if not fit_tilt:
        free[-2:] = False

    inl = np.ones(n_pts, bool) if use is None else np.asarray(use, bool).copy()
    allowed = inl.copy()
    for _round in range(6):
        sel_in = inl.copy()

        def resid(xf, sel_in=sel_in):
            x = x0.copy()
            x[free] = xf
            return weighted(x, sel_in)

        sol = least_squares(resid, x0[free], method="lm", x_scale="jac", xtol=1e-13, ftol=1e-13, gtol=1e-13,
                            max_nfev=4000)
        x0 = x0.copy()
        x0[free] = sol.x
        w_all = (pix - proj_sel(x0, slice(None))) / sig_p[:, None]
        n_res = len(resid(sol.x))
        dof = n_res - u
        s02 = float(np.sum(resid(sol.x) ** 2)) / max(dof, 1)
        if not reject_outliers or 2 * int(inl.sum()) - u < 10:
            break
        new = (np.sum(w_all ** 2, axis=1) / s02 <= rejection_chi2) & allowed
        if np.array_equal(new, inl) or new.sum() < (u + 3) // 2 + 3:
            break
        inl = new
    if not np.all(np.isfinite(x0)):
        raise DegenerateGeometryError(f"{projection}: the adjustment diverged")

    steps = np.array([1e-4, 1e-4, 1e-4 * max(abs(x0[2]), 1.0), *([1e-6] * n_k), 1e-5, 1e-5, 1e-5])[free]

    def model(xf):
        x = x0.copy()
        x[free] = xf
        return weighted(x, inl)

    J = _jacobian(model, x0[free], steps)
    Nm = J.T @ J
    scale = np.sqrt(np.diag(Nm))
    if np.any(scale == 0):
        raise DegenerateGeometryError(
            f"{projection}: some unknowns do not affect the pixels: {np.array(names)[free][scale == 0]}")
    Ns = Nm / np.outer(scale, scale)
    cond = np.linalg.cond(Ns)
    if not np.isfinite(cond) or cond > 1e12:
        raise DegenerateGeometryError(
            f"{projection}: the normal matrix is singular (condition {cond:.3g}); the points do not determine "
            f"all of {[n for n, f_ in zip(names, free) if f_]}"
        )
    q = np.linalg.inv(Ns) / np.outer(scale, scale)
    v = pix - proj_sel(x0, slice(None))
    wres = weighted(x0, inl)
    n_obs = len(wres)
    rss = float(wres @ wres)
    dof = n_obs - u
    s02 = rss / max(dof, 1)
    cov = np.zeros((len(names), len(names)))
    cov[np.ix_(free, free)] = s02 * q
    if pixel_sigma_px is None:
        # Unknown noise level: -2 ln L of the Gaussian with its variance estimated.
        ll = n_obs * math.log(max(rss, 1e-300) / n_obs)
    else:
        # Known standard errors: -2 ln L is the chi-square of the weighted residuals (small samples,
        # such as a nine-frame sun track, are not served well by the estimated-variance form).
        ll = rss
    aic = ll + 2 * u
    bic = ll + u * math.log(n_obs)

    camera = _camera_from_parameters(x0, projection, width, height, fov_deg)
    return CameraFit(camera, projection, tuple(names), x0, cov, math.sqrt(s02), v, inl,
                     float(np.sqrt(np.mean(np.sum(v[inl] ** 2, axis=1)))), n_obs, u, aic, bic)


def normalised_residual_chi2(fit: CameraFit, directions_enu, pixel_sigma_px=None) -> np.ndarray:
    """Squared residual of every point over its own standard error, with its redundancy (2 dof) [-].

    ``w_i^2 = v_i^T (Q_vv)_ii^-1 v_i`` with ``Q_vv = P^-1 - A N^-1 A^T`` the cofactor matrix of the
    residuals: a point that alone fixes some unknowns (a sun near the image circle's rim, the only one
    beyond 80 deg, with a polynomial free to bend there) has redundancy ``1 - h_ii`` near 0, so its
    plain residual is small whatever its error; dividing by the redundancy shows it (Baarda's
    normalised residual, Baarda 1968, Netherlands Geodetic Commission, Publ. Geodesy 2(5); the
    studentised residual of regression, Cook and Weisberg 1982, ISBN 0-412-24280-X).

    Parameters
    ----------
    fit : CameraFit
        A fit of ``directions_enu`` (all unknowns free, no target outlines or offsets).
    directions_enu : array_like of shape (N, 3)
        The directions fitted [-].
    pixel_sigma_px : float or array_like of shape (N,), optional
        The a-priori standard errors the fit used (default 1) [px].

    Returns
    -------
    ndarray of shape (N,)
        ``w_i^2`` in units of the a-priori variance (not divided by ``sigma0^2``) [-]; 0 for
        points the fit did not use.
    """
    dirs = np.asarray(directions_enu, float)
    x = np.asarray(fit.parameters, float)
    n = len(dirs)
    sig = np.ones(n) if pixel_sigma_px is None else np.broadcast_to(np.asarray(pixel_sigma_px, float), (n,))
    n_k = len(x) - 6
    steps = np.array([1e-4, 1e-4, 1e-4 * max(abs(x[2]), 1.0), *([1e-6] * n_k), 1e-5, 1e-5, 1e-5])
    J = np.zeros((n, 2, len(x)))
    for i, h in enumerate(steps):
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        J[:, :, i] = (project_parameters(xp, fit.projection, dirs) - project_parameters(xm, fit.projection, dirs)) / (2 * h)
    J /= sig[:, None, None]
    s02 = float(fit.sigma0_px) ** 2
    q = np.asarray(fit.covariance, float) / (s02 if s02 > 0 else 1.0)
    H = np.einsum("nak,kl,nbl->nab", J, q, J)
    v = np.asarray(fit.residuals_px, float) / sig[:, None]
    R = np.eye(2)[None] - H
    out = np.zeros(n)
    for i in range(n):
        if fit.inliers[i]:
            out[i] = float(v[i] @ np.linalg.solve(R[i], v[i])) if np.linalg.det(R[i]) > 1e-9 else np.inf
    return out


def _camera_from_parameters(x, projection, width, height, fov_deg):
    k = tuple(x[3:-3]) if projection == "polynomial" else ()
    fov = float(fov_deg)
    if projection == "polynomial":
        # Keep the nominal field of view unless the fitted polynomial turns over before it.
        t = np.linspace(0.0, math.radians(fov) / 2, 2048)
        bad = np.nonzero(dradius_dtheta("polynomial", t, 1.0, k) <= 0)[0]
        if len(bad):
            fov = 2 * math.degrees(t[max(bad[0] - 1, 1)])
    lens = Lens(projection, float(x[2]), float(x[0]), float(x[1]), int(width), int(height), fov, k)
    return Camera(lens, mount_from_angles(x[-3], x[-2], x[-1]))


@dataclasses.dataclass(frozen=True)
class ProjectionSelection:
    """Candidate fits ranked by an information criterion.

    Attributes
    ----------
    best : CameraFit
        The chosen fit: fewest unknowns within ``margin`` of the lowest criterion.
    fits : dict
        ``"equidistant"``, ..., ``"polynomial-2"`` -> :class:`CameraFit`.
    scores : dict
        Candidate name -> criterion value [-].
    criterion : str
        ``"bic"`` or ``"aic"``.
    failed : dict
        Candidate name -> reason, for candidates that could not be fitted.
    best_name : str
        Name of the chosen candidate.
    """

    best: CameraFit
    fits: dict
    scores: dict
    criterion: str
    failed: dict
    best_name: str


def candidate_name(projection: str, n_k: int = 0) -> str:
    """``"equisolid"`` or ``"polynomial-3"``."""
    return f"polynomial-{n_k}" if projection == "polynomial" else projection


def select_projection(directions_enu, pixels_px, width: int, height: int, fov_deg: float,
                      *, candidates=DEFAULT_CANDIDATES, criterion: str = "bic", initial: Camera | None = None,
                      fit_tilt: bool = True, reject_outliers: bool = True, outlines_enu=None,
                      margin: float = 2.0, **weights) -> ProjectionSelection:
    """Fit every candidate projection and keep the one with the lowest information criterion.

    Parameters
    ----------
    directions_enu, pixels_px, width, height, fov_deg
        As :func:`fit_camera`.
    candidates : sequence of (projection, n_k)
        Candidates; orthographic is skipped when ``fov_deg > 180`` [-].
    criterion : str
        ``"bic"`` (Schwarz 1978) or ``"aic"``.
    outlines_enu : array_like of shape (N, K, 3), optional
        Rim directions of finite targets (see :func:`fit_camera`).
    margin : float
        Candidates within this criterion difference of the lowest count as equally
        supported and the one with fewest unknowns is chosen (a difference below 2
        is "not worth more than a bare mention", Kass and Raftery 1995,
        doi:10.1080/01621459.1995.10476572) [-].
    **weights
        ``pixel_sigma_px``, ``horizon_circle``, ``priors`` of :func:`fit_camera`.

    Raises
    ------
    TooFewPointsError, DegenerateGeometryError
        When no candidate can be fitted; the first candidate's error is raised.
    """
    if criterion not in ("bic", "aic"):
        raise InputError(f"criterion: expected 'bic' or 'aic', got {criterion!r}")
    fits, scores, failed = {}, {}, {}
    first_error = None
    use = None
    offsets = None
    proj_f, nk_f = max(candidates, key=lambda c: c[1] if c[0] == "polynomial" else -1)
    if outlines_enu is not None:
        # Finite targets: the outline-centroid offsets, from a flexible fit, are held fixed for all candidates.
        rough = fit_camera(directions_enu, pixels_px, proj_f, width, height, fov_deg, n_k=max(nk_f, 1),
                           initial=initial, fit_tilt=fit_tilt, reject_outliers=reject_outliers, **weights)
        offsets = (project_targets(rough.parameters, rough.projection, directions_enu, outlines_enu)
                   - project_parameters(rough.parameters, rough.projection, directions_enu))
    if reject_outliers:
        # Outliers are found once, by the most flexible candidate (which fits every family), so that
        # all candidates are compared on the same points.
        flexible = fit_camera(directions_enu, pixels_px, proj_f, width, height, fov_deg, n_k=max(nk_f, 1),
                              initial=initial, fit_tilt=fit_tilt, reject_outliers=True, offsets_px=offsets,
                              **weights)
        use = flexible.inliers
    for proj, n_k in candidates:
        name = candidate_name(proj, n_k)
        if proj == "orthographic" and fov_deg > 180.0:
            failed[name] = f"orthographic cannot cover fov {fov_deg:g} deg"
            continue
        try:
            fit = fit_camera(directions_enu, pixels_px, proj, width, height, fov_deg, n_k=max(n_k, 1),
                             initial=initial, fit_tilt=fit_tilt, reject_outliers=False, use=use,
                             offsets_px=offsets, **weights)
        except (TooFewPointsError, DegenerateGeometryError, InputError) as exc:
            failed[name] = str(exc)
            first_error = first_error or exc
            continue
        fits[name] = fit
        scores[name] = fit.bic if criterion == "bic" else fit.aic
    if not fits:
        raise first_error
    best = _parsimonious(scores, fits, margin)
    return ProjectionSelection(fits[best], fits, scores, criterion, failed, best)


def _parsimonious(scores, fits, margin):
    """Fewest unknowns among candidates within ``margin`` of the lowest criterion (then the lowest)."""
    lowest = min(scores.values())
    close = [n for n in scores if scores[n] <= lowest + margin]
    return min(close, key=lambda n: (fits[n].n_unknowns, scores[n]))
