"""Lens projection models: radial mappings between zenith angle and image radius.

A :class:`Lens` maps unit directions in the camera frame to pixels and back.
Conventions (camera frame, pixel origin, orientation) are in
``docs/conventions.md``. The Mitsuba fisheye sensor in :mod:`synth` uses these
same formulas, and is verified against independent references.

References
----------
Kannala, J. and Brandt, S. S. (2006). A generic camera model and calibration
method for conventional, wide-angle, and fish-eye lenses. IEEE TPAMI 28(8),
1335-1340. doi:10.1109/TPAMI.2006.153
"""

from __future__ import annotations

import collections
import dataclasses
import math
import threading
from typing import Sequence

import numpy as np

from allsky_core.errors import InputError

#: Supported projection names.
PROJECTIONS = (
    "equidistant",
    "equisolid",
    "orthographic",
    "stereographic",
    "rectilinear",
    "polynomial",
)

#: The four fisheye families (the lens-comparison studies sweep these).
FISHEYE_PROJECTIONS = PROJECTIONS[:4]

#: Largest half field of view each projection can represent [rad].
_MAX_HALF_FOV_RAD = {
    "equidistant": math.pi,
    "equisolid": math.pi,
    "orthographic": math.pi / 2,
    "stereographic": math.pi * 0.999,
    "rectilinear": math.radians(80.0),
    "polynomial": math.pi,
}

#: Field of view range accepted by :meth:`Lens.from_fov` for fisheye lenses [deg].
FISHEYE_FOV_RANGE_DEG = (120.0, 200.0)


def radius_from_theta(projection: str, theta_rad, f_px: float, k: Sequence[float] = ()):
    """Image radius for a zenith angle in the camera frame.

    Parameters
    ----------
    projection : str
        One of :data:`PROJECTIONS`.
    theta_rad : array_like
        Angle from the optical axis [rad].
    f_px : float
        Focal length (scale) [px].
    k : sequence of float
        Polynomial coefficients k1..k4 (``polynomial`` only) [-].

    Returns
    -------
    ndarray
        Radius from the principal point [px].
    """
    t = np.asarray(theta_rad, dtype=float)
    if projection == "equidistant":
        return f_px * t
    if projection == "equisolid":
        return 2.0 * f_px * np.sin(t / 2.0)
    if projection == "orthographic":
        return f_px * np.sin(t)
    if projection == "stereographic":
        return 2.0 * f_px * np.tan(t / 2.0)
    if projection == "rectilinear":
        return f_px * np.tan(t)
    if projection == "polynomial":
        poly = t.copy()
        for i, ki in enumerate(k):
            poly = poly + ki * t ** (2 * i + 3)
        return f_px * poly
    raise InputError(f"unknown projection {projection!r}; expected one of {PROJECTIONS}")


def dradius_dtheta(projection: str, theta_rad, f_px: float, k: Sequence[float] = ()):
    """Derivative dr/dθ of :func:`radius_from_theta` [px/rad]."""
    t = np.asarray(theta_rad, dtype=float)
    if projection == "equidistant":
        return np.full_like(t, f_px)
    if projection == "equisolid":
        return f_px * np.cos(t / 2.0)
    if projection == "orthographic":
        return f_px * np.cos(t)
    if projection == "stereographic":
        return f_px / np.cos(t / 2.0) ** 2
    if projection == "rectilinear":
        return f_px / np.cos(t) ** 2
    if projection == "polynomial":
        d = np.ones_like(t)
        for i, ki in enumerate(k):
            d = d + (2 * i + 3) * ki * t ** (2 * i + 2)
        return f_px * d
    raise InputError(f"unknown projection {projection!r}; expected one of {PROJECTIONS}")


def theta_from_radius(projection: str, r_px, f_px: float, k: Sequence[float] = ()):
    """Inverse of :func:`radius_from_theta`: angle from the optical axis [rad].

    Radii outside the projection's domain give NaN.
    """
    r = np.asarray(r_px, dtype=float)
    x = r / f_px
    with np.errstate(invalid="ignore"):
        if projection == "equidistant":
            return x
        if projection == "equisolid":
            return 2.0 * np.arcsin(np.where(x / 2.0 <= 1.0, x / 2.0, np.nan))
        if projection == "orthographic":
            return np.arcsin(np.where(x <= 1.0, x, np.nan))
        if projection == "stereographic":
            return 2.0 * np.arctan(x / 2.0)
        if projection == "rectilinear":
            return np.arctan(x)
        if projection == "polynomial":
            # Newton's method on θ + k1 θ³ + ... = x, started at θ = x.
            t = x.copy()
            for _ in range(30):
                g = radius_from_theta("polynomial", t, 1.0, k) - x
                dg = dradius_dtheta("polynomial", t, 1.0, k)
                step = g / dg
                t = t - step
                if np.all(np.abs(step[np.isfinite(step)]) < 1e-14):
                    break
            return t
    raise InputError(f"unknown projection {projection!r}; expected one of {PROJECTIONS}")


#: Image sizes whose pixel grids :func:`pixel_grid` keeps [-].
PIXEL_GRID_CACHE_SIZE = 4
_GRIDS: "collections.OrderedDict" = collections.OrderedDict()
_GRID_LOCK = threading.Lock()


def pixel_grid(width: int, height: int) -> np.ndarray:
    """(u, v) of every pixel centre of a ``width`` x ``height`` image, shape (H, W, 2), read-only [px].

    The last :data:`PIXEL_GRID_CACHE_SIZE` sizes are kept, so that every caller of one size gets
    the same array (which :meth:`allsky_core.camera.Camera.unproject` recognises by identity).
    """
    key = (int(width), int(height))
    with _GRID_LOCK:
        g = _GRIDS.get(key)
        if g is not None:
            _GRIDS.move_to_end(key)
            return g
    g = np.empty((key[1], key[0], 2), float)
    g[..., 0] = np.arange(key[0], dtype=float)[None, :]
    g[..., 1] = np.arange(key[1], dtype=float)[:, None]
    g.flags.writeable = False
    with _GRID_LOCK:
        g = _GRIDS.setdefault(key, g)
        _GRIDS.move_to_end(key)
        while len(_GRIDS) > PIXEL_GRID_CACHE_SIZE:
            _GRIDS.popitem(last=False)
    return g


def is_pixel_grid(pixels, width: int, height: int) -> bool:
    """True when ``pixels`` is the shared grid of :func:`pixel_grid` for this size (by identity)."""
    with _GRID_LOCK:
        return _GRIDS.get((int(width), int(height))) is pixels


def _check_polynomial(k, theta_max_rad):
    if len(k) > 4:
        raise InputError(f"k: expected at most 4 coefficients, got {len(k)}")
    # The mapping must increase monotonically up to the field of view.
    t = np.linspace(0.0, theta_max_rad, 512)
    if np.any(dradius_dtheta("polynomial", t, 1.0, k) <= 0):
        raise InputError(
            f"k: polynomial {tuple(k)} is not monotonic up to {np.degrees(theta_max_rad):g} deg"
        )


@dataclasses.dataclass(frozen=True)
class Lens:
    """A radially symmetric lens with its image circle.

    Parameters
    ----------
    projection : str
        One of :data:`PROJECTIONS`.
    f_px : float
        Focal length (scale of the mapping) [px].
    cx, cy : float
        Principal point, pixel (u, v) with the top-left pixel centre at (0, 0) [px].
    width, height : int
        Image size [px].
    fov_deg : float
        Full field of view; directions beyond ``fov_deg / 2`` from the axis are invalid [deg].
    k : tuple of float
        Kannala-Brandt coefficients k1..k4 for ``polynomial`` [-].
    """

    projection: str
    f_px: float
    cx: float
    cy: float
    width: int
    height: int
    fov_deg: float
    k: tuple = ()

    def __post_init__(self):
        if self.projection not in PROJECTIONS:
            raise InputError(
                f"projection: unknown projection {self.projection!r}; expected one of {PROJECTIONS}"
            )
        if not (isinstance(self.width, (int, np.integer)) and self.width > 0):
            raise InputError(f"width: expected a positive integer, got {self.width!r}")
        if not (isinstance(self.height, (int, np.integer)) and self.height > 0):
            raise InputError(f"height: expected a positive integer, got {self.height!r}")
        if not (np.isfinite(self.f_px) and self.f_px > 0):
            raise InputError(f"f_px: expected a positive focal length in pixels, got {self.f_px!r}")
        half = math.radians(self.fov_deg) / 2.0
        limit = _MAX_HALF_FOV_RAD[self.projection]
        if not (0 < half <= limit + 1e-12):
            raise InputError(
                f"fov_deg: {self.fov_deg!r} is out of range for {self.projection} "
                f"(expected 0 < fov_deg <= {math.degrees(2 * limit):.1f})"
            )
        object.__setattr__(self, "k", tuple(float(x) for x in self.k))
        if self.projection == "polynomial":
            if len(self.k) > 4:
                raise InputError(f"k: expected at most 4 coefficients, got {len(self.k)}")
            # The mapping must increase monotonically up to the field of view.
            t = np.linspace(0.0, half, 512)
            if np.any(dradius_dtheta("polynomial", t, 1.0, self.k) <= 0):
                raise InputError(
                    f"k: polynomial {self.k} is not monotonic up to {self.fov_deg / 2:g} deg"
                )
        elif self.k:
            raise InputError(f"k: coefficients are only used by 'polynomial', not {self.projection!r}")

    # -- construction -------------------------------------------------------------
    @classmethod
    def from_fov(
        cls,
        projection: str,
        fov_deg: float,
        radius_px: float,
        width: int,
        height: int,
        cx: float | None = None,
        cy: float | None = None,
        k: Sequence[float] = (),
    ) -> "Lens":
        """A lens whose field of view ``fov_deg`` fills an image circle of ``radius_px``.

        Parameters
        ----------
        projection : str
            One of :data:`PROJECTIONS`.
        fov_deg : float
            Full field of view [deg].
        radius_px : float
            Radius of the image circle [px].
        width, height : int
            Image size [px].
        cx, cy : float, optional
            Principal point [px]; the image centre by default.
        k : sequence of float
            Polynomial coefficients (``polynomial`` only) [-].
        """
        if projection not in PROJECTIONS:
            raise InputError(f"projection: unknown projection {projection!r}; expected one of {PROJECTIONS}")
        if projection != "rectilinear":
            lo, hi = FISHEYE_FOV_RANGE_DEG
            if not (lo <= fov_deg <= hi):
                raise InputError(f"fov_deg: {fov_deg!r} out of range, expected {lo:g} to {hi:g} deg")
        if not radius_px > 0:
            raise InputError(f"radius_px: expected a positive image-circle radius, got {radius_px!r}")
        half = math.radians(fov_deg) / 2.0
        if projection != "rectilinear" and half > _MAX_HALF_FOV_RAD[projection] + 1e-12:
            raise InputError(
                f"fov_deg: {fov_deg:g} is out of range for {projection} "
                f"(at most {math.degrees(2 * _MAX_HALF_FOV_RAD[projection]):.0f} deg)"
            )
        if projection == "polynomial":
            _check_polynomial(k, half)
        unit = float(radius_from_theta(projection, half, 1.0, k))
        cx = (width - 1) / 2.0 if cx is None else float(cx)
        cy = (height - 1) / 2.0 if cy is None else float(cy)
        return cls(projection, radius_px / unit, cx, cy, int(width), int(height), float(fov_deg), tuple(k))

    # -- properties ---------------------------------------------------------------
    @property
    def theta_max_rad(self) -> float:
        """Half field of view [rad]."""
        return math.radians(self.fov_deg) / 2.0

    @property
    def radius_px(self) -> float:
        """Radius of the image circle [px]."""
        return float(radius_from_theta(self.projection, self.theta_max_rad, self.f_px, self.k))

    def radius(self, theta_rad):
        """Image radius for angles from the optical axis [px]."""
        return radius_from_theta(self.projection, theta_rad, self.f_px, self.k)

    def theta(self, r_px):
        """Angle from the optical axis for image radii [rad]; NaN outside the mapping."""
        return theta_from_radius(self.projection, r_px, self.f_px, self.k)

    def local_scales(self, theta_rad):
        """Radial ``dr/dtheta`` and tangential ``r / sin(theta)`` image scales at angles from the
        optical axis [px/rad], as arrays of ``theta_rad``'s shape; on the axis (``theta <= 1e-6``)
        the tangential scale is the radial one."""
        t = np.asarray(theta_rad, dtype=float)
        radial = dradius_dtheta(self.projection, t, self.f_px, self.k)
        with np.errstate(invalid="ignore", divide="ignore"):
            tangential = np.where(t > 1e-6, self.radius(t) / np.sin(t), radial)
        return radial, tangential

    def replace(self, **changes) -> "Lens":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    # -- mapping ------------------------------------------------------------------
    def project(self, directions_cam):
        """Pixels of unit directions in the camera frame.

        Parameters
        ----------
        directions_cam : array_like of shape (..., 3)
            Directions in the camera frame (need not be normalised) [-].

        Returns
        -------
        pixels : ndarray of shape (..., 2)
            (u, v) [px]; NaN where invalid.
        valid : ndarray of bool, shape (...)
            False for directions beyond the field of view.
        """
        d = np.asarray(directions_cam, dtype=float)
        if d.shape[-1] != 3:
            raise InputError(f"directions_cam: expected shape (..., 3), got {d.shape}")
        x, y, zc = d[..., 0], d[..., 1], d[..., 2]
        # |d| as np.linalg.norm sums it ((x^2 + y^2) + z^2), without its reduction over a length-3 axis
        n = np.sqrt(x * x + y * y + zc * zc)
        with np.errstate(invalid="ignore", divide="ignore"):
            z = np.clip(zc / n, -1.0, 1.0)
            theta = np.arccos(z)
            psi = np.arctan2(y, x)
            valid = np.isfinite(theta) & (n > 0) & (theta <= self.theta_max_rad + 1e-12)
            r = self.radius(np.where(valid, theta, 0.0))
        del z, theta, n
        pix = np.empty(d.shape[:-1] + (2,), float)  # filled in place: no stacked temporaries
        np.multiply(r, np.cos(psi), out=pix[..., 0])
        pix[..., 0] += self.cx
        np.multiply(r, np.sin(psi), out=pix[..., 1])
        pix[..., 1] += self.cy
        pix[~valid] = np.nan
        return pix, valid

    def unproject(self, pixels):
        """Unit directions in the camera frame for pixels.

        Parameters
        ----------
        pixels : array_like of shape (..., 2)
            (u, v) [px].

        Returns
        -------
        directions_cam : ndarray of shape (..., 3)
            Unit vectors; NaN outside the image circle [-].
        valid : ndarray of bool, shape (...)
            False for pixels outside the image circle.
        """
        p = np.asarray(pixels, dtype=float)
        if p.shape[-1] != 2:
            raise InputError(f"pixels: expected shape (..., 2), got {p.shape}")
        du = p[..., 0] - self.cx
        dv = p[..., 1] - self.cy
        r = np.hypot(du, dv)
        theta = self.theta(r)
        with np.errstate(invalid="ignore", divide="ignore"):
            # r <= radius_px too: beyond the image circle the polynomial's Newton
            # iteration may not converge and land anywhere, even below theta_max.
            valid = (
                np.isfinite(theta)
                & (theta >= 0.0)
                & (theta <= self.theta_max_rad + 1e-9)
                & (r <= self.radius_px * (1.0 + 1e-9))
            )
        psi = np.arctan2(dv, du)
        st = np.sin(theta)
        d = np.empty(p.shape[:-1] + (3,), float)  # filled in place: no stacked temporaries
        np.multiply(st, np.cos(psi), out=d[..., 0])
        np.multiply(st, np.sin(psi), out=d[..., 1])
        np.cos(theta, out=d[..., 2])
        d[~valid] = np.nan
        return d, valid

    def pixel_grid(self):
        """(u, v) of every pixel centre, shape (H, W, 2) [px].

        The grid of each image size is made once and shared (read-only: copy it to modify);
        :meth:`allsky_core.camera.Camera.unproject` recognises it and returns the camera's
        cached pixel directions.
        """
        return pixel_grid(self.width, self.height)

    # -- serialisation ------------------------------------------------------------
    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["k"] = list(self.k)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Lens":
        return cls(**{**d, "k": tuple(d.get("k", ()))})
