"""Least-squares adjustment with its precision: a-posteriori variance factor and parameter covariance.

Gauss-Newton on the linearised observation equations ``A δx = L + v``
(seed 001, section 2.1.5), with weights ``P = σ_prior² C_ll⁻¹``. After
convergence

* the a-posteriori variance factor is ``σ̂0² = vᵀ P v / (n - u)`` (n
  observations, u unknowns, redundancy r = n - u);
* the a-priori parameter covariance is ``C_xx = σ_prior² (Aᵀ P A)⁻¹``, the
  a-posteriori one ``Ĉ_xx = σ̂0² (Aᵀ P A)⁻¹``.

``σ̂0² ≈ 1`` (with ``σ_prior`` the pixel σ) says the pixel noise explains the
residuals; ``σ̂0² ≫ 1`` flags unmodelled systematic errors (lens distortion,
mounting), the diagnostic the precision study uses.

Two adjustments are provided:

* :func:`triangulate_lsq`: one cloud point from its pixels in K >= 2 cameras
  (reprojection error in pixels, through :meth:`Camera.project`);
* :func:`bundle_adjust`: the combined adjustment of seed 001: control
  directions (stars, sun, surveyed marks: known ENU directions, the analogue
  of its ground control points) and unknown cloud points seen by two cameras;
  unknowns are each camera's mount (heading, tilt east, tilt north) and, for an
  *uncalibrated* camera, also its interior orientation (cx, cy, f), plus the
  cloud points.

References
----------
De Lama Blasco, V. (2017). Precision analysis of photogrammetric data
collection using UAV. Master thesis, KTH Royal Institute of Technology
(seed 001), sections 2.1.5 (least-squares adjustment) and 2.2.4 (calibrated
vs uncalibrated camera).
Förstner, W. and Wrobel, B. P. (2016). Photogrammetric Computer Vision,
section 4.2 (Gauss-Markov model, variance factor). doi:10.1007/978-3-319-11550-4
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import numpy as np

from allsky_core.errors import DegenerateGeometryError, InputError, TooFewPointsError
from allsky_core.geometry.triangulate import triangulate_rays
from allsky_core.uncertainty import chain as ch
from allsky_core.uncertainty.intervals import check_sigma
from allsky_core.uncertainty.propagation import numerical_jacobian

__all__ = ["LSQResult", "adjust", "triangulate_lsq", "bundle_adjust", "BundleResult"]


@dataclasses.dataclass(frozen=True)
class LSQResult:
    """Result of a least-squares adjustment.

    Attributes
    ----------
    params : ndarray of shape (u,)
        Adjusted unknowns [their units].
    names : tuple of str
        Names of the unknowns.
    covariance : ndarray of shape (u, u)
        A-posteriori covariance ``σ̂0² (Aᵀ P A)⁻¹`` [units²].
    covariance_apriori : ndarray of shape (u, u)
        ``σ_prior² (Aᵀ P A)⁻¹`` [units²].
    sigma0_sq : float
        A-posteriori variance factor ``vᵀ P v / r`` (NaN when r = 0) [-].
    dof : int
        Redundancy r = n - u.
    residuals : ndarray of shape (n,)
        ``v = F(x̂) - l`` [observation units].
    iterations : int
    converged : bool
    """

    params: np.ndarray
    names: tuple
    covariance: np.ndarray
    covariance_apriori: np.ndarray
    sigma0_sq: float
    dof: int
    residuals: np.ndarray
    iterations: int
    converged: bool

    @property
    def sigma(self) -> np.ndarray:
        """A-posteriori 1σ of each unknown [units]."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0, None))

    @property
    def sigma_apriori(self) -> np.ndarray:
        """A-priori 1σ of each unknown [units]."""
        return np.sqrt(np.clip(np.diag(self.covariance_apriori), 0, None))

    def block(self, names: Sequence[str], apriori: bool = False) -> np.ndarray:
        """Sub-covariance of the named unknowns."""
        idx = [self.names.index(n) for n in names]
        c = self.covariance_apriori if apriori else self.covariance
        return c[np.ix_(idx, idx)]


def adjust(
    model: Callable[[np.ndarray], np.ndarray],
    observations,
    x0,
    *,
    sigma_obs,
    sigma_prior: float = 1.0,
    names: Sequence[str] | None = None,
    steps=None,
    max_iter: int = 30,
    tol: float = 1e-10,
) -> LSQResult:
    """Gauss-Newton least-squares adjustment ``l + v = F(x)`` with weights ``P = σ_prior² / σ_obs²``.

    Parameters
    ----------
    model : callable
        ``F(x (u,)) -> (n,)``, the observation equations [observation units].
    observations : array_like of shape (n,)
        Observed values l [observation units].
    x0 : array_like of shape (u,)
        Initial values [units].
    sigma_obs : float or array_like of shape (n,)
        A-priori 1σ of each observation, > 0 [observation units].
    sigma_prior : float
        A-priori σ0 of unit weight [-]; with ``sigma_obs`` the true noise, σ̂0² ≈ 1.
    names : sequence of str, optional
        Names of the unknowns.
    steps : array_like of shape (u,), optional
        Finite-difference steps for the design matrix A.
    max_iter, tol
        Iteration limit and convergence threshold on ``max |δx / step|``.

    Raises
    ------
    TooFewPointsError
        Fewer observations than unknowns.
    DegenerateGeometryError
        The normal matrix is singular (unknowns not determined by the observations).
    """
    l = np.asarray(observations, dtype=float).ravel()
    x = np.asarray(x0, dtype=float).ravel().copy()
    n, u = l.size, x.size
    if n < u:
        raise TooFewPointsError(f"observations: {n} observations cannot determine {u} unknowns")
    s = check_sigma("sigma_obs", np.broadcast_to(sigma_obs, (n,)))
    w = (float(sigma_prior) / s) ** 2
    names = tuple(names) if names is not None else tuple(f"x{i}" for i in range(u))
    h = np.asarray(steps, dtype=float) if steps is not None else None
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        f = np.asarray(model(x), dtype=float)
        a = numerical_jacobian(model, x, steps=h)
        L = l - f
        N = a.T @ (w[:, None] * a)
        b = a.T @ (w * L)
        try:
            dx = np.linalg.solve(N, b)
        except np.linalg.LinAlgError as exc:
            raise DegenerateGeometryError(f"normal matrix is singular: unknowns {names} are not determined") from exc
        x = x + dx
        scale = h if h is not None else np.maximum(np.abs(x), 1.0) * 1e-6
        if np.max(np.abs(dx) / scale) < tol / 1e-6:
            converged = True
            break
    f = np.asarray(model(x), dtype=float)
    a = numerical_jacobian(model, x, steps=h)
    N = a.T @ (w[:, None] * a)
    cond = np.linalg.cond(N)
    if not np.isfinite(cond) or cond > 1e15:
        raise DegenerateGeometryError(
            f"normal matrix is near-singular (condition {cond:.2g}): unknowns {names} are not all determined"
        )
    q = np.linalg.inv(N)
    v = f - l
    dof = n - u
    s0 = float(v @ (w * v) / dof) if dof > 0 else float("nan")
    cov_prior = float(sigma_prior) ** 2 * q
    cov_post = (s0 if dof > 0 else float(sigma_prior) ** 2) * q
    return LSQResult(x, names, cov_post, cov_prior, s0, dof, v, it, converged)


def triangulate_lsq(cameras, positions_enu_m, pixels, *, sigma_px: float, x0=None) -> LSQResult:
    """One point from its pixels in K >= 2 cameras by least squares on the reprojection error.

    Parameters
    ----------
    cameras : sequence of Camera or Calibration, length K
    positions_enu_m : array_like of shape (K, 3)
        Camera positions [m].
    pixels : array_like of shape (K, 2)
        Observed (u, v) of the point in each camera [px].
    sigma_px : float
        Pixel σ per coordinate (a priori), > 0 [px].
    x0 : array_like of shape (3,), optional
        Initial point; the ray intersection of :func:`triangulate_rays` by default [m].

    Returns
    -------
    LSQResult
        Unknowns ``east_m, north_m, up_m``; 2K observations, redundancy 2K - 3.
    """
    cams = [getattr(c, "camera", c) for c in cameras]
    pos = np.asarray(positions_enu_m, dtype=float)
    pix = np.asarray(pixels, dtype=float)
    k = len(cams)
    if k < 2:
        raise TooFewPointsError(f"cameras: expected at least 2 views, got {k}")
    if pos.shape != (k, 3) or pix.shape != (k, 2):
        raise InputError(f"positions_enu_m, pixels: expected shapes ({k}, 3) and ({k}, 2), got {pos.shape}, {pix.shape}")
    check_sigma("sigma_px", sigma_px)
    if x0 is None:
        dirs = np.stack([ch.directions_of_pixels(c, p[None]) for c, p in zip(cams, pix)])
        x0 = triangulate_rays(pos, dirs)[0][0]

    def model(x):
        out = []
        for c, o in zip(cams, pos):
            p, valid = c.project((x - o)[None])
            out.append(p[0] if valid[0] else np.full(2, 1e6))
        return np.concatenate(out)

    return adjust(model, pix.ravel(), x0, sigma_obs=sigma_px, sigma_prior=1.0,
                  names=("east_m", "north_m", "up_m"), steps=np.full(3, 1e-3))


@dataclasses.dataclass(frozen=True)
class BundleResult:
    """Combined adjustment of control directions and cloud points in two cameras.

    Attributes
    ----------
    lsq : LSQResult
        The adjustment (all unknowns).
    points_enu_m : ndarray of shape (P, 3)
        Adjusted cloud points [m].
    points_covariance : ndarray of shape (P, 3, 3)
        A-posteriori covariance of each point [m²].
    cameras : tuple of Camera
        Adjusted cameras.
    free_parameters : tuple of str
        Calibration parameters estimated per camera.
    """

    lsq: LSQResult
    points_enu_m: np.ndarray
    points_covariance: np.ndarray
    cameras: tuple
    free_parameters: tuple

    @property
    def points_sigma_m(self) -> np.ndarray:
        """1σ of each point's (E, N, U), shape (P, 3) [m]."""
        return np.sqrt(np.diagonal(self.points_covariance, axis1=1, axis2=2))


def bundle_adjust(
    cameras,
    positions_enu_m,
    control_directions_enu,
    control_pixels,
    point_pixels,
    *,
    sigma_px: float,
    calibrated: bool = True,
    points0_enu_m=None,
) -> BundleResult:
    """Combined adjustment of two or more cameras from control directions and common cloud points (seed 001).

    Parameters
    ----------
    cameras : sequence of Camera, length K
        Nominal (initial) cameras; their interior orientation is kept fixed when ``calibrated``.
    positions_enu_m : array_like of shape (K, 3)
        Station positions (known, like the first set-up of seed 001) [m].
    control_directions_enu : array_like of shape (C, 3)
        Known ENU directions of control targets (stars, sun, marks far away) [-].
    control_pixels : array_like of shape (K, C, 2)
        Their observed pixels in each camera [px].
    point_pixels : array_like of shape (K, P, 2)
        Observed pixels of P unknown cloud points in each camera [px].
    sigma_px : float
        Pixel σ per coordinate (a priori) [px].
    calibrated : bool
        True: estimate only the mount (heading, tilt east, tilt north) of each camera;
        False (uncalibrated): also cx, cy and f.
    points0_enu_m : array_like of shape (P, 3), optional
        Initial points; ray intersection through the nominal cameras by default.
    """
    cams = [getattr(c, "camera", c) for c in cameras]
    k = len(cams)
    pos = np.asarray(positions_enu_m, dtype=float)
    cd = np.asarray(control_directions_enu, dtype=float)
    cp = np.asarray(control_pixels, dtype=float)
    pp = np.asarray(point_pixels, dtype=float)
    if k < 2 or pos.shape != (k, 3):
        raise InputError(f"cameras, positions_enu_m: expected K >= 2 cameras with positions (K, 3), got {k}, {pos.shape}")
    if cp.shape[:2] != (k, cd.shape[0]) or pp.ndim != 3 or pp.shape[0] != k:
        raise InputError(
            f"control_pixels, point_pixels: expected shapes ({k}, {cd.shape[0]}, 2) and ({k}, P, 2), got {cp.shape}, {pp.shape}"
        )
    check_sigma("sigma_px", sigma_px)
    free = (3, 4, 5) if calibrated else (0, 1, 2, 3, 4, 5)
    n_free = len(free)
    n_pts = pp.shape[1]
    nominal = [ch.camera_params(c) for c in cams]
    if points0_enu_m is None:
        dirs = np.stack([ch.directions_of_pixels(c, p) for c, p in zip(cams, pp)])
        points0_enu_m = triangulate_rays(pos, dirs)[0]
    x0 = np.concatenate([np.concatenate([nominal[i][list(free)] for i in range(k)]), np.ravel(points0_enu_m)])
    names = tuple(
        f"cam{i}.{ch.CALIBRATION_PARAMETERS[j]}" for i in range(k) for j in free
    ) + tuple(f"p{p}.{a}" for p in range(n_pts) for a in ("east_m", "north_m", "up_m"))
    steps = np.concatenate([np.tile(np.array([1e-3, 1e-3, 1e-3, 1e-4, 1e-4, 1e-4])[list(free)], k), np.full(3 * n_pts, 1e-3)])

    def unpack(x):
        out = []
        for i in range(k):
            q = nominal[i].copy()
            q[list(free)] = x[i * n_free : (i + 1) * n_free]
            out.append(ch.camera_with_params(cams[i], q))
        return out, x[k * n_free :].reshape(n_pts, 3)

    def model(x):
        cs, pts = unpack(x)
        out = []
        for i, c in enumerate(cs):
            pc, vc = c.project(cd)
            pq, vq = c.project(pts - pos[i])
            pc[~vc] = 1e6
            pq[~vq] = 1e6
            out.append(pc.ravel())
            out.append(pq.ravel())
        return np.concatenate(out)

    obs = np.concatenate([np.concatenate([cp[i].ravel(), pp[i].ravel()]) for i in range(k)])
    res = adjust(model, obs, x0, sigma_obs=sigma_px, sigma_prior=1.0, names=names, steps=steps)
    cs, pts = unpack(res.params)
    i0 = k * n_free
    pcov = np.stack([res.covariance[i0 + 3 * p : i0 + 3 * p + 3, i0 + 3 * p : i0 + 3 * p + 3] for p in range(n_pts)])
    return BundleResult(res, pts, pcov, tuple(cs), tuple(ch.CALIBRATION_PARAMETERS[j] for j in free))
