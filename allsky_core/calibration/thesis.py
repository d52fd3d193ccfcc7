"""The thesis's calibration, kept under its name for comparison studies.

Thesis section 3.1.1 and appendix A lines 6-26: a circle is fitted with
``CircleFitByPratt`` to horizon points; the image is cropped to the square
inscribed in that circle (side ``R sqrt 2``, MATLAB ``imcrop``), the square's
diagonal (``2R``) is taken to span 180 deg, so ``dangle = 180 / diag`` deg per
pixel, and every pixel's inclination is ``inc_ang = r0 * dangle`` with ``r0`` its
distance from the crop's centre pixel ``round(res / 2)``. That is an
equidistant lens with 90 deg at the fitted circle, whatever the true lens.
Distances on a plane were then multiplied by the empirical factor 1.25
(thesis section 3.1.2.2, appendix A lines 46-51 and appendix C lines 21-22),
``d = 1.25 h tan(inc_ang)``, i.e. an effective zenith angle
``atan(1.25 tan(inc_ang))``.

:class:`ThesisCalibration` reproduces this, including MATLAB's 1-based pixel
coordinates and ``imcrop``'s rounding, and offers a camera-like interface
(:attr:`ThesisCalibration.camera` and :attr:`ThesisCalibration.corrected_camera`)
so that the studies can measure its bias on each true lens.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from allsky_core.calibration.circle import fit_circle_pratt
from allsky_core.camera import Camera, Mount
from allsky_core.errors import InputError
from allsky_core.lens import Lens

#: Empirical distance correction of the thesis (section 3.1.2.2: mean bias 25.8 %, used as 1.25).
THESIS_CORRECTION_FACTOR = 1.25


def _mround(x):
    """MATLAB ``round``: halves away from zero."""
    return int(math.floor(abs(x) + 0.5)) * (1 if x >= 0 else -1)


@dataclasses.dataclass(frozen=True)
class ThesisCorrectedCamera(Camera):
    """The thesis camera with its 1.25 distance correction folded into the zenith angle.

    A pixel at thesis inclination ``i = r0 * dangle`` is given the direction at
    zenith angle ``atan(c tan i)`` (``c = correction_factor``), which reproduces
    ``d = c h tan(i)`` for a horizontal plane at height ``h``. ``lens`` is the
    uncorrected equidistant lens; :meth:`to_dict` keeps only that lens.
    """

    correction_factor: float = THESIS_CORRECTION_FACTOR

    def _corrected(self, cam_dirs, forward):
        with np.errstate(invalid="ignore", divide="ignore"):
            theta = np.arccos(np.clip(cam_dirs[..., 2], -1, 1))
            psi = np.arctan2(cam_dirs[..., 1], cam_dirs[..., 0])
            c = self.correction_factor
            t2 = np.arctan(c * np.tan(theta)) if forward else np.arctan(np.tan(theta) / c)
            t2 = np.where(theta >= np.pi / 2, theta, t2)
        st = np.sin(t2)
        return np.stack([st * np.cos(psi), st * np.sin(psi), np.cos(t2)], axis=-1)

    def unproject(self, pixels):
        cam, valid = self.lens.unproject(pixels)
        cam = self._corrected(cam, True)
        cam[~valid] = np.nan
        return cam @ self.mount.rotation.T, valid

    def project(self, directions_enu):
        d = np.asarray(directions_enu, float)
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        cam = self._corrected(d @ self.mount.rotation, False)
        return self.lens.project(cam)


@dataclasses.dataclass(frozen=True)
class ThesisCalibration:
    """The thesis's equidistant, 180-deg-over-the-diagonal calibration (appendix A lines 6-26).

    Attributes
    ----------
    circle_cx, circle_cy, circle_radius_px : float
        Pratt circle through the horizon points, (u, v) with the top-left pixel centre at 0 [px].
    width, height : int
        Size of the original image [px].
    correction_factor : float
        Distance correction (1.25, thesis section 3.1.2.2) [-].
    heading_deg : float
        Compass heading of image-up (thesis: +-1 deg digital compass) [deg].
    method : str
        ``"thesis"``.
    """

    circle_cx: float
    circle_cy: float
    circle_radius_px: float
    width: int
    height: int
    correction_factor: float = THESIS_CORRECTION_FACTOR
    heading_deg: float = 0.0
    method: str = "thesis"

    def __post_init__(self):
        if not (np.isfinite(self.circle_radius_px) and self.circle_radius_px > 0):
            raise InputError(f"circle_radius_px: expected a positive radius, got {self.circle_radius_px!r}")

    # -- the crop of appendix A lines 14-16 ---------------------------------------
    @property
    def crop_matlab(self) -> tuple:
        """(r1, r2, c1, c2): 1-based inclusive rows and columns kept by ``imcrop`` (clipped to the image)."""
        a, b = self.circle_cx + 1.0, self.circle_cy + 1.0  # MATLAB spatial coordinates
        lx = ly = self.circle_radius_px / math.sqrt(2.0)
        # imcrop(I, [xmin ymin w h]) keeps columns round(xmin) .. round(xmin + w).
        c1, c2 = _mround(a - ly), _mround(a - ly + 2 * ly)
        r1, r2 = _mround(b - lx), _mround(b - lx + 2 * lx)
        c1, r1 = max(c1, 1), max(r1, 1)
        c2, r2 = min(c2, self.width), min(r2, self.height)
        return r1, r2, c1, c2

    @property
    def crop_size(self) -> tuple:
        """``res = size(cr_cam1)``: (rows, columns) of the crop [px]."""
        r1, r2, c1, c2 = self.crop_matlab
        return r2 - r1 + 1, c2 - c1 + 1

    @property
    def deg_per_px(self) -> float:
        """``dangle = 180 / diag`` (appendix A line 22) [deg/px]."""
        rows, cols = self.crop_size
        return 180.0 / math.hypot(rows, cols)

    @property
    def zenith_pixel(self) -> np.ndarray:
        """Pixel (u, v) of the crop's centre ``round(res / 2)``, where ``inc_ang = 0`` [px]."""
        r1, _, c1, _ = self.crop_matlab
        rows, cols = self.crop_size
        return np.array([c1 - 2 + _mround(cols / 2), r1 - 2 + _mround(rows / 2)], float)

    def in_crop(self, pixels) -> np.ndarray:
        """True for pixels inside the thesis's square crop."""
        p = np.asarray(pixels, float)
        r1, r2, c1, c2 = self.crop_matlab
        u, v = p[..., 0] + 1.0, p[..., 1] + 1.0
        return (u >= c1 - 0.5) & (u <= c2 + 0.5) & (v >= r1 - 0.5) & (v <= r2 + 0.5)

    # -- mapping ------------------------------------------------------------------
    def inclination_deg(self, pixels) -> np.ndarray:
        """``inc_ang = r0 * dangle`` of pixels (appendix A lines 23-26), evaluated anywhere [deg]."""
        p = np.asarray(pixels, float)
        z = self.zenith_pixel
        r0 = np.hypot(p[..., 0] - z[0], p[..., 1] - z[1])
        return r0 * self.deg_per_px

    def zenith_rad(self, pixels, corrected: bool = False):
        """Thesis zenith angle of pixels, and a mask of pixels inside the crop.

        Parameters
        ----------
        pixels : array_like of shape (..., 2)
            (u, v) [px].
        corrected : bool
            Apply the 1.25 correction as ``atan(1.25 tan(inc_ang))`` [-].

        Returns
        -------
        zenith_rad : ndarray of shape (...)
            [rad]
        valid : ndarray of bool
            Inside the square crop (the thesis had no data elsewhere).
        """
        inc = np.radians(self.inclination_deg(pixels))
        if corrected:
            with np.errstate(invalid="ignore"):
                inc = np.where(inc < np.pi / 2, np.arctan(self.correction_factor * np.tan(inc)), inc)
        return inc, self.in_crop(pixels)

    def horizontal_distance_m(self, pixels, height_m: float) -> np.ndarray:
        """``dist0 * 1.25 = 1.25 h tan(inc_ang)`` (appendix A lines 46-51) [m]."""
        inc = np.radians(self.inclination_deg(pixels))
        return self.correction_factor * height_m * np.tan(inc)

    @property
    def lens(self) -> Lens:
        """The equidistant lens the thesis assumes: ``f = diag / pi`` px/rad, 90 deg at the diagonal's end."""
        rows, cols = self.crop_size
        diag = math.hypot(rows, cols)
        z = self.zenith_pixel
        return Lens("equidistant", diag / math.pi, float(z[0]), float(z[1]), int(self.width), int(self.height), 180.0)

    @property
    def camera(self) -> Camera:
        """The thesis's model as a :class:`Camera` (no 1.25 correction)."""
        return Camera(self.lens, Mount(heading_deg=float(self.heading_deg) % 360.0))

    @property
    def corrected_camera(self) -> ThesisCorrectedCamera:
        """The thesis's model with the 1.25 correction folded in (:class:`ThesisCorrectedCamera`)."""
        return ThesisCorrectedCamera(self.lens, Mount(heading_deg=float(self.heading_deg) % 360.0),
                                     float(self.correction_factor))

    def zenith_azimuth_maps(self, corrected: bool = False):
        """Zenith-angle and azimuth maps (H, W) the thesis's way [rad]; NaN outside the crop."""
        cam = self.corrected_camera if corrected else self.camera
        zen, az = (m.copy() for m in cam.zenith_azimuth_maps())  # the camera's maps are shared, read-only
        inside = self.in_crop(cam.lens.pixel_grid())
        zen[~inside] = np.nan
        az[~inside] = np.nan
        return zen, az

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def thesis_calibration(horizon_points_px, width: int, height: int, *,
                       correction_factor: float = THESIS_CORRECTION_FACTOR,
                       heading_deg: float = 0.0) -> ThesisCalibration:
    """The thesis's calibration from horizon points (appendix A lines 9-26).

    Parameters
    ----------
    horizon_points_px : array_like of shape (N, 2)
        Points on the horizon (the thesis clicked 5), (u, v) [px]; e.g. the
        inliers of :func:`allsky_core.calibration.edges.detect_horizon`, or the
        image circle for lenses of FOV <= 180 deg.
    width, height : int
        Image size [px].
    correction_factor : float
        Distance correction factor [-].
    heading_deg : float
        Compass heading of image-up [deg].

    Returns
    -------
    ThesisCalibration
    """
    c = fit_circle_pratt(horizon_points_px)
    return ThesisCalibration(c.cx, c.cy, c.radius_px, int(width), int(height), float(correction_factor),
                             float(heading_deg))
