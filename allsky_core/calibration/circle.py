"""Circle fits to edge points: Pratt, Taubin, geometric refinement, RANSAC.

The thesis located the zenith by fitting a circle with ``CircleFitByPratt`` to
five clicked horizon points (thesis section 3.1.1, section 3.1.2 and appendix F).
Here the algebraic fits seed a geometric (orthogonal-distance) least-squares
refinement, whose covariance gives the standard errors of the centre and
radius, and a RANSAC loop rejects points where trees, masts or buildings
break the horizon.

References
----------
Pratt, V. (1987). Direct least-squares fitting of algebraic surfaces.
Computer Graphics 21(4), 145-152. doi:10.1145/37402.37420
Taubin, G. (1991). Estimation of planar curves, surfaces, and nonplanar space
curves defined by implicit equations. IEEE TPAMI 13(11), 1115-1138.
doi:10.1109/34.103273
Chernov, N. (2010). Circular and Linear Regression: Fitting Circles and Lines by
Least Squares. CRC Press. (Newton-based Pratt and Taubin fits.)
Fischler, M. A. and Bolles, R. C. (1981). Random sample consensus. Comm. ACM
24(6), 381-395. doi:10.1145/358669.358692
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import least_squares

from allsky_core.errors import DegenerateGeometryError, InputError, TooFewPointsError


@dataclasses.dataclass(frozen=True)
class CircleFit:
    """A fitted circle with its precision.

    Attributes
    ----------
    cx, cy : float
        Centre (u, v) [px].
    radius_px : float
        Radius [px].
    covariance : ndarray of shape (3, 3)
        Covariance of (cx, cy, radius_px) [px^2]; NaN for the algebraic fits.
    sigma0_px : float
        A-posteriori standard deviation of one point's radial residual [px].
    residuals_px : ndarray of shape (N,)
        Signed radial residuals ``|p - c| - R`` of every input point [px].
    inliers : ndarray of bool, shape (N,)
        Points used by the final fit.
    method : str
        ``"pratt"``, ``"taubin"``, ``"geometric"`` or ``"ransac+geometric"``.
    points_px : ndarray of shape (N, 2)
        The input points [px].
    """

    cx: float
    cy: float
    radius_px: float
    covariance: np.ndarray
    sigma0_px: float
    residuals_px: np.ndarray
    inliers: np.ndarray
    method: str
    points_px: np.ndarray = None

    @property
    def centre(self) -> np.ndarray:
        """(cx, cy) [px]."""
        return np.array([self.cx, self.cy])

    @property
    def sigma_cx(self) -> float:
        """Standard error of cx [px]."""
        return float(np.sqrt(self.covariance[0, 0]))

    @property
    def sigma_cy(self) -> float:
        """Standard error of cy [px]."""
        return float(np.sqrt(self.covariance[1, 1]))

    @property
    def sigma_radius_px(self) -> float:
        """Standard error of the radius [px]."""
        return float(np.sqrt(self.covariance[2, 2]))


def _check_points(points_px, minimum=3):
    p = np.asarray(points_px, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"points_px: expected shape (N, 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError("points_px: contains NaN or infinite coordinates")
    if len(p) < minimum:
        raise TooFewPointsError(f"points_px: a circle fit needs at least {minimum} points, got {len(p)}")
    centred = p - p.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s[0] == 0 or s[1] / s[0] < 1e-6:
        raise DegenerateGeometryError(
            f"points_px: the {len(p)} points are collinear (singular values {s[0]:.3g}, {s[1]:.3g}); "
            "a circle is not determined"
        )
    return p


def _moments(p):
    centroid = p.mean(axis=0)
    x = p[:, 0] - centroid[0]
    y = p[:, 1] - centroid[1]
    z = x * x + y * y
    return centroid, dict(
        xx=np.mean(x * x), yy=np.mean(y * y), xy=np.mean(x * y),
        xz=np.mean(x * z), yz=np.mean(y * z), zz=np.mean(z * z),
    )


def _algebraic(p, kind):
    centroid, m = _moments(p)
    mz = m["xx"] + m["yy"]
    cov_xy = m["xx"] * m["yy"] - m["xy"] ** 2
    if kind == "pratt":
        # CircleFitByPratt, thesis appendix F lines 48-56.
        a2 = 4 * cov_xy - 3 * mz * mz - m["zz"]
        a1 = m["zz"] * mz + 4 * cov_xy * mz - m["xz"] ** 2 - m["yz"] ** 2 - mz ** 3
        a0 = (m["xz"] ** 2 * m["yy"] + m["yz"] ** 2 * m["xx"] - m["zz"] * cov_xy
              - 2 * m["xz"] * m["yz"] * m["xy"] + mz * mz * cov_xy)
        poly = lambda x: a0 + x * (a1 + x * (a2 + 4.0 * x * x))  # noqa: E731
        dpoly = lambda x: a1 + x * (2 * a2 + 16.0 * x * x)  # noqa: E731
        det_of = lambda x: x * x - x * mz + cov_xy  # noqa: E731
        radius_of = lambda c, x: np.sqrt(c @ c + mz + 2 * x)  # noqa: E731
    else:
        # Taubin's fit (Chernov 2010, CircleFitByTaubin).
        mzz_n = m["zz"]
        var_z = mzz_n - mz * mz
        a3 = 4 * mz
        a2 = -3 * mz * mz - mzz_n
        a1 = var_z * mz + 4 * cov_xy * mz - m["xz"] ** 2 - m["yz"] ** 2
        a0 = (m["xz"] * (m["xz"] * m["yy"] - m["yz"] * m["xy"])
              + m["yz"] * (m["yz"] * m["xx"] - m["xz"] * m["xy"]) - var_z * cov_xy)
        poly = lambda x: a0 + x * (a1 + x * (a2 + x * a3))  # noqa: E731
        dpoly = lambda x: a1 + x * (2 * a2 + 3 * a3 * x)  # noqa: E731
        det_of = lambda x: x * x - x * mz + cov_xy  # noqa: E731
        radius_of = lambda c, x: np.sqrt(c @ c + mz)  # noqa: E731
    # Newton's method from x = 0, as in appendix F lines 57-85.
    x_new, y_new = 0.0, 1e20
    for it in range(1, 100 if kind == "taubin" else 21):
        y_old = y_new
        y_new = poly(x_new)
        if abs(y_new) > abs(y_old):
            x_new = 0.0
            break
        dy = dpoly(x_new)
        x_old = x_new
        if dy == 0:
            break
        x_new = x_old - y_new / dy
        if x_new == 0 or abs((x_new - x_old) / x_new) < 1e-12:
            break
        if x_new < 0.0:
            x_new = 0.0
    x = x_new
    det = det_of(x)
    if det == 0 or not np.isfinite(det):
        raise DegenerateGeometryError("points_px: the algebraic circle fit is singular (collinear points?)")
    c = np.array([m["xz"] * (m["yy"] - x) - m["yz"] * m["xy"],
                  m["yz"] * (m["xx"] - x) - m["xz"] * m["xy"]]) / det / 2.0
    r = float(radius_of(c, x))
    return centroid + c, r


def _result(p, cx, cy, r, method, cov=None, inliers=None):
    d = np.hypot(p[:, 0] - cx, p[:, 1] - cy) - r
    inl = np.ones(len(p), bool) if inliers is None else inliers
    dof = max(int(inl.sum()) - 3, 1)
    s0 = float(np.sqrt(np.sum(d[inl] ** 2) / dof))
    return CircleFit(float(cx), float(cy), float(r),
                     np.full((3, 3), np.nan) if cov is None else cov, s0, d, inl, method, p)


def fit_circle_pratt(points_px) -> CircleFit:
    """Algebraic circle fit of Pratt (1987), the thesis's ``CircleFitByPratt`` (appendix F).

    Parameters
    ----------
    points_px : array_like of shape (N, 2)
        Edge points (u, v), N >= 3 [px].

    Returns
    -------
    CircleFit
        Centre and radius; the covariance is NaN (use :func:`fit_circle_geometric`).
    """
    p = _check_points(points_px)
    (cx, cy), r = _algebraic(p, "pratt")
    return _result(p, cx, cy, r, "pratt")


def fit_circle_taubin(points_px) -> CircleFit:
    """Algebraic circle fit of Taubin (1991), Newton form of Chernov (2010).

    Parameters
    ----------
    points_px : array_like of shape (N, 2)
        Edge points (u, v), N >= 3 [px].
    """
    p = _check_points(points_px)
    (cx, cy), r = _algebraic(p, "taubin")
    return _result(p, cx, cy, r, "taubin")


def fit_circle_geometric(points_px, initial: CircleFit | None = None, inliers=None) -> CircleFit:
    """Orthogonal-distance least-squares circle with its covariance.

    Minimises ``sum (|p_i - c| - R)^2`` (Gauss-Newton via
    :func:`scipy.optimize.least_squares`) from a Pratt start. The covariance is
    ``sigma0^2 (J^T J)^-1`` with ``sigma0^2 = v^T v / (n - 3)`` (the a-posteriori
    variance factor of a least-squares adjustment, seed 001 section 2.1.5).

    Parameters
    ----------
    points_px : array_like of shape (N, 2)
        Edge points (u, v), N >= 4 for a covariance [px].
    initial : CircleFit, optional
        Starting circle (default: Pratt's fit).
    inliers : array_like of bool, optional
        Points to use (default all).
    """
    p_all = _check_points(points_px)
    inl = np.ones(len(p_all), bool) if inliers is None else np.asarray(inliers, bool)
    p = _check_points(p_all[inl], minimum=4)
    if initial is None:
        (cx0, cy0), r0 = _algebraic(p, "pratt")
    else:
        cx0, cy0, r0 = initial.cx, initial.cy, initial.radius_px

    def fun(x):
        return np.hypot(p[:, 0] - x[0], p[:, 1] - x[1]) - x[2]

    def jac(x):
        dx, dy = p[:, 0] - x[0], p[:, 1] - x[1]
        rr = np.hypot(dx, dy)
        return np.stack([-dx / rr, -dy / rr, -np.ones_like(rr)], axis=1)

    sol = least_squares(fun, [cx0, cy0, r0], jac=jac, method="lm", xtol=1e-12, ftol=1e-12)
    J = jac(sol.x)
    v = fun(sol.x)
    s02 = float(v @ v) / (len(p) - 3)
    try:
        cov = s02 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError as exc:
        raise DegenerateGeometryError("points_px: the circle's normal matrix is singular") from exc
    return _result(p_all, sol.x[0], sol.x[1], sol.x[2], "geometric", cov, inl)


def _circle_through(p3):
    (x1, y1), (x2, y2), (x3, y3) = p3
    d = 2 * (x1 * (y2 - y3) + x2 * (y3 - y1) + x3 * (y1 - y2))
    if abs(d) < 1e-9:
        return None
    s1, s2, s3 = x1 * x1 + y1 * y1, x2 * x2 + y2 * y2, x3 * x3 + y3 * y3
    ux = (s1 * (y2 - y3) + s2 * (y3 - y1) + s3 * (y1 - y2)) / d
    uy = (s1 * (x3 - x2) + s2 * (x1 - x3) + s3 * (x2 - x1)) / d
    return ux, uy, float(np.hypot(x1 - ux, y1 - uy))


def fit_circle_robust(points_px, threshold_px: float = 1.5, iterations: int = 400,
                      seed: int = 0, min_inlier_fraction: float = 0.3) -> CircleFit:
    """RANSAC circle followed by Pratt and geometric refinement on the inliers.

    Occluders (trees, masts, buildings) move horizon points inwards; RANSAC
    (Fischler and Bolles 1981) finds the largest consensus set, the inliers are
    then refitted (Pratt, then orthogonal distance) and re-selected with a
    ``max(threshold_px, 3.5 sigma0)`` band until the set is stable.

    Parameters
    ----------
    points_px : array_like of shape (N, 2)
        Edge points (u, v), N >= 4 [px].
    threshold_px : float
        Inlier band for the consensus [px].
    iterations : int
        RANSAC samples [-].
    seed : int
        Random seed of the sampler [-].
    min_inlier_fraction : float
        Fewer inliers than this fraction raise :class:`DegenerateGeometryError` [-].
    """
    p = _check_points(points_px, minimum=4)
    rng = np.random.default_rng(seed)
    n = len(p)
    best, best_count = None, -1
    for _ in range(int(iterations)):
        idx = rng.choice(n, 3, replace=False)
        c = _circle_through(p[idx])
        if c is None:
            continue
        d = np.abs(np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) - c[2])
        count = int(np.sum(d < threshold_px))
        if count > best_count:
            best, best_count = c, count
    if best is None:
        raise DegenerateGeometryError("points_px: every RANSAC sample was collinear")
    inl = np.abs(np.hypot(p[:, 0] - best[0], p[:, 1] - best[1]) - best[2]) < threshold_px
    fit = None
    for _ in range(10):
        if inl.sum() < max(4, min_inlier_fraction * n):
            raise DegenerateGeometryError(
                f"points_px: only {int(inl.sum())} of {n} points agree on one circle "
                f"(need {max(4, int(np.ceil(min_inlier_fraction * n)))})"
            )
        start = fit_circle_pratt(p[inl])
        fit = fit_circle_geometric(p, initial=start, inliers=inl)
        band = max(threshold_px, 3.5 * fit.sigma0_px) if fit.sigma0_px < threshold_px else threshold_px
        new = np.abs(fit.residuals_px) < band
        if np.array_equal(new, inl):
            break
        inl = new
    return dataclasses.replace(fit, method="ransac+geometric")
