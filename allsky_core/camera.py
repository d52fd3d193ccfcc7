"""A mounted camera: a :class:`~allsky_core.lens.Lens` plus its orientation in ENU.

Frames and angles follow ``docs/conventions.md``: the default camera looks up
with north at the image top and east at the image left; ``heading_deg`` is the
azimuth that image-up points to; the optical axis leans ``tilt_deg`` towards
``tilt_azimuth_deg``.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import math
import threading

import numpy as np

from allsky_core.errors import InputError
from allsky_core.lens import Lens

#: Cameras whose pixel zenith/azimuth maps :meth:`Camera.zenith_azimuth_maps` keeps (16 bytes per
#: pixel each: 0.38 GB for a 6000 x 4000 sensor) [-].
PIXEL_MAP_CACHE_SIZE = 4
_MAP_CACHE: collections.OrderedDict = collections.OrderedDict()
_MAP_LOCK = threading.Lock()

#: Largest total size of the pixel-direction maps :meth:`Camera.unproject` keeps for the shared
#: pixel grid (24 bytes per pixel and camera: 48 MB for a 1728 x 1152 working image) [bytes].
DIRECTION_CACHE_BYTES = 640 * 2**20
_DIR_CACHE: collections.OrderedDict = collections.OrderedDict()


def clear_pixel_caches() -> None:
    """Forget every camera's cached pixel maps (zenith/azimuth and directions)."""
    with _MAP_LOCK:
        _MAP_CACHE.clear()
        _DIR_CACHE.clear()


def enu_from_zenith_azimuth(zenith_rad, azimuth_rad):
    """Unit ENU vectors for zenith angles and azimuths (clockwise from north) [-]."""
    z = np.asarray(zenith_rad, dtype=float)
    a = np.asarray(azimuth_rad, dtype=float)
    s = np.sin(z)
    return np.stack([s * np.sin(a), s * np.cos(a), np.cos(z)], axis=-1)


def zenith_azimuth_from_enu(directions_enu):
    """Zenith angle and azimuth (clockwise from north, in [0, 2π)) of ENU vectors [rad]."""
    d = np.asarray(directions_enu, dtype=float)
    n = np.linalg.norm(d, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        zen = np.arccos(np.clip(d[..., 2] / n, -1.0, 1.0))
    az = np.mod(np.arctan2(d[..., 0], d[..., 1]), 2 * np.pi)
    return zen, az


def _rotation_about(axis, angle_rad):
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    x, y, z = axis
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    C = 1 - c
    return np.array(
        [
            [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
        ]
    )


@functools.lru_cache(maxsize=256)
def _mount_rotation(heading_deg: float, tilt_deg: float, tilt_azimuth_deg: float) -> np.ndarray:
    """:attr:`Mount.rotation` of a mount's three angles [deg] (read-only)."""
    h = math.radians(heading_deg)
    # Columns are x_cam, y_cam, z_cam in ENU for the untilted camera.
    y_cam = np.array([-math.sin(h), -math.cos(h), 0.0])  # image-down
    z_cam = np.array([0.0, 0.0, 1.0])
    x_cam = np.cross(y_cam, z_cam)
    r = np.stack([x_cam, y_cam, z_cam], axis=1)
    if tilt_deg != 0.0:
        a = math.radians(tilt_azimuth_deg)
        toward = np.array([math.sin(a), math.cos(a), 0.0])
        axis = np.cross(z_cam, toward)  # rotating +z towards `toward`
        r = _rotation_about(axis, math.radians(tilt_deg)) @ r
    r.flags.writeable = False
    return r


@dataclasses.dataclass(frozen=True)
class Mount:
    """Orientation of a camera on its station.

    Parameters
    ----------
    heading_deg : float
        Azimuth (clockwise from north) that image-up points to [deg].
    tilt_deg : float
        Angle of the optical axis from the zenith [deg], 0 to 90.
    tilt_azimuth_deg : float
        Azimuth the optical axis leans towards [deg].
    """

    heading_deg: float = 0.0
    tilt_deg: float = 0.0
    tilt_azimuth_deg: float = 0.0

    def __post_init__(self):
        for name in ("heading_deg", "tilt_deg", "tilt_azimuth_deg"):
            v = getattr(self, name)
            if not np.isfinite(v):
                raise InputError(f"{name}: expected a finite angle in degrees, got {v!r}")
        if not 0.0 <= self.tilt_deg <= 90.0:
            raise InputError(f"tilt_deg: expected 0 to 90 deg, got {self.tilt_deg!r}")

    @property
    def rotation(self) -> np.ndarray:
        """Camera-to-ENU rotation matrix R: ``d_enu = R @ d_cam``, shape (3, 3).

        Kept per mount (by value) and read-only: every projection of a pipeline run uses it.
        """
        return _mount_rotation(float(self.heading_deg), float(self.tilt_deg), float(self.tilt_azimuth_deg))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Mount":
        return cls(**d)


@dataclasses.dataclass(frozen=True)
class Camera:
    """A lens and its mount: maps ENU directions to pixels and back."""

    lens: Lens
    mount: Mount = Mount()

    def project(self, directions_enu):
        """Pixels (u, v) of ENU directions, and a validity mask; see :meth:`Lens.project`."""
        d = np.asarray(directions_enu, dtype=float)
        cam = d @ self.mount.rotation  # R^T d for row vectors
        return self.lens.project(cam)

    def unproject(self, pixels):
        """Unit ENU directions of pixels, and a validity mask; see :meth:`Lens.unproject`.

        For the lens's shared pixel grid (:meth:`Lens.pixel_grid`, recognised by identity) the
        directions of every pixel are kept per camera (by value, like :meth:`zenith_azimuth_maps`,
        within :data:`DIRECTION_CACHE_BYTES`) and returned read-only, so the many stages that
        need them compute them once.
        """
        from allsky_core.lens import is_pixel_grid  # noqa: PLC0415

        grid = is_pixel_grid(pixels, self.lens.width, self.lens.height)
        if grid:
            with _MAP_LOCK:
                hit = _DIR_CACHE.get(self)
                if hit is not None:
                    _DIR_CACHE.move_to_end(self)
                    return hit
        cam, valid = self.lens.unproject(pixels)
        d = cam @ self.mount.rotation.T
        del cam
        if grid and d.nbytes <= DIRECTION_CACHE_BYTES:
            d.flags.writeable = False
            valid.flags.writeable = False
            with _MAP_LOCK:
                _DIR_CACHE[self] = (d, valid)
                _DIR_CACHE.move_to_end(self)
                while len(_DIR_CACHE) > 1 and sum(v[0].nbytes for v in _DIR_CACHE.values()) > DIRECTION_CACHE_BYTES:
                    _DIR_CACHE.popitem(last=False)
        return d, valid

    def project_zenith_azimuth(self, zenith_rad, azimuth_rad):
        """Pixels of directions given by zenith angle and azimuth [rad]."""
        return self.project(enu_from_zenith_azimuth(zenith_rad, azimuth_rad))

    def zenith_azimuth_maps(self):
        """Zenith-angle and azimuth maps of every pixel, each of shape (H, W) [rad].

        Pixels outside the image circle are NaN. The maps of the last
        :data:`PIXEL_MAP_CACHE_SIZE` cameras are kept (a camera is its lens and mount, by
        value), so the stages of a pipeline run, and the frames of a time series, compute
        them once per camera; they are read-only (copy them to modify).
        """
        with _MAP_LOCK:
            maps = _MAP_CACHE.get(self)
            if maps is not None:
                _MAP_CACHE.move_to_end(self)
                return maps
        d, valid = self.unproject(self.lens.pixel_grid())
        zen, az = zenith_azimuth_from_enu(d)
        del d
        valid = valid.copy()
        zen[~valid] = np.nan
        az[~valid] = np.nan
        zen.flags.writeable = False
        az.flags.writeable = False
        with _MAP_LOCK:
            _MAP_CACHE[self] = (zen, az)
            while len(_MAP_CACHE) > PIXEL_MAP_CACHE_SIZE:
                _MAP_CACHE.popitem(last=False)
        return zen, az

    def to_dict(self) -> dict:
        return {"lens": self.lens.to_dict(), "mount": self.mount.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> "Camera":
        return cls(Lens.from_dict(d["lens"]), Mount.from_dict(d.get("mount", {})))
