"""Least-squares intersection of rays (multi-view triangulation).

For each point the estimate minimises the sum of squared perpendicular
distances to its K >= 2 rays (the "midpoint" method generalised to K rays):
with unit directions ``d_k`` and origins ``o_k``,

    A = sum_k (I - d_k d_k^T),   b = sum_k (I - d_k d_k^T) o_k,   X = A^-1 b.

The reported miss distance is the root-mean-square perpendicular distance of
X from its rays; for K = 2 it is half the length of the common perpendicular
of the two rays (both rays miss X by the same amount).

References
----------
Hartley, R. and Sturm, P. (1997). Triangulation. Computer Vision and Image
Understanding 68(2), 146-157. doi:10.1006/cviu.1997.0547
Thesis (seed 000), section 2.2.2, eq. 2.3: two-camera cloud base from two rays.
"""

from __future__ import annotations

import numpy as np

from allsky_core.errors import DegenerateGeometryError, InputError

__all__ = ["triangulate_rays", "ray_miss_distances"]


def _as_rays(origins_enu_m, directions):
    d = np.asarray(directions, dtype=float)
    if d.ndim == 2:
        d = d[:, None, :]
    if d.ndim != 3 or d.shape[-1] != 3:
        raise InputError(f"directions: expected shape (K, N, 3), got {np.shape(directions)}")
    k, n, _ = d.shape
    if k < 2:
        raise InputError(f"directions: expected K >= 2 rays per point, got K={k}")
    o = np.asarray(origins_enu_m, dtype=float)
    if o.shape == (k, 3):
        o = np.broadcast_to(o[:, None, :], (k, n, 3))
    elif o.shape == (k, n, 3):
        pass
    else:
        raise InputError(
            f"origins_enu_m: expected shape (K, 3) or (K, N, 3) with K={k}, N={n}, got {o.shape}"
        )
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    if np.any(~np.isfinite(norm)) or np.any(norm <= 0):
        raise InputError("directions: expected finite, non-zero direction vectors")
    if np.any(~np.isfinite(o)):
        raise InputError("origins_enu_m: expected finite coordinates [m]")
    return o, d / norm


def triangulate_rays(origins_enu_m, directions, *, min_angle_rad: float = 1e-9):
    """Least-squares closest point of K >= 2 rays, for N points at once.

    Parameters
    ----------
    origins_enu_m : array_like of shape (K, 3) or (K, N, 3)
        Ray origins (camera positions) in ENU [m]. ``(K, 3)`` means one
        origin per view, shared by all N points.
    directions : array_like of shape (K, N, 3)
        Ray directions in ENU; need not be unit length [-].
    min_angle_rad : float
        Points whose rays are all closer to parallel than this raise
        :class:`DegenerateGeometryError` [rad].

    Returns
    -------
    points : ndarray of shape (N, 3)
        Closest points in ENU [m].
    miss_m : ndarray of shape (N,)
        RMS perpendicular distance of each point from its rays [m]. For K=2,
        half the length of the rays' common perpendicular.

    Raises
    ------
    InputError
        Wrong shapes, K < 2, non-finite or zero vectors.
    DegenerateGeometryError
        All rays of a point parallel (zero baseline or a point at infinity).
    """
    o, d = _as_rays(origins_enu_m, directions)
    k, n, _ = d.shape
    eye = np.eye(3)
    # P_k = I - d d^T for every ray: (K, N, 3, 3)
    proj = eye - d[..., :, None] * d[..., None, :]
    a = proj.sum(axis=0)  # (N, 3, 3)
    b = np.einsum("knij,knj->ni", proj, o)  # (N, 3)
    # Smallest eigenvalue of A measures how far from parallel the rays are:
    # for two rays at angle g it is 1 - cos(g) ~ g^2/2.
    w = np.linalg.eigvalsh(a)
    bad = w[:, 0] < 0.5 * min_angle_rad**2
    if np.any(bad):
        idx = np.flatnonzero(bad)
        raise DegenerateGeometryError(
            f"directions: rays of {idx.size} point(s) (first index {idx[0]}) are parallel "
            f"to within {min_angle_rad:g} rad; a zero baseline or a point at infinity"
        )
    points = np.linalg.solve(a, b[..., None])[..., 0]
    miss = ray_miss_distances(o, d, points)
    return points, np.sqrt(np.mean(miss**2, axis=0))


def ray_miss_distances(origins_enu_m, directions, points_enu_m):
    """Perpendicular distance of each point from each of its rays.

    Parameters
    ----------
    origins_enu_m : array_like of shape (K, 3) or (K, N, 3)
        Ray origins in ENU [m].
    directions : array_like of shape (K, N, 3)
        Ray directions [-].
    points_enu_m : array_like of shape (N, 3)
        Points in ENU [m].

    Returns
    -------
    ndarray of shape (K, N)
        Distances [m].
    """
    o, d = _as_rays(origins_enu_m, directions)
    p = np.asarray(points_enu_m, dtype=float)
    rel = p[None] - o
    along = np.sum(rel * d, axis=-1, keepdims=True)
    return np.linalg.norm(rel - along * d, axis=-1)
