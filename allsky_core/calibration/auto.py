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
3. The sun is verified before it is used: a saturated, compact, round core of
   a bloomed size, lying on the ring of the SPA zenith angle (the sun's zenith
   angle is known whatever the heading, so with the principal point, scale and
   tilt prior its radius in the image is known). A speck of bright cloud, a
   blob off that ring, or frames that disagree are not taken for the sun; a
   hidden sun raises :class:`NoDetectionError` so the caller can fall back on a
   compass (thesis: +-1 deg).
4. Heading and tilt are then adjusted by least squares from the sun pixels of
   every frame given (``extra_frames``), with the circle fit (principal point,
   scale) and the tilt as priors: the horizon ring's tilt for FOV > 180 deg
   with both rings, else level +- ``tilt_prior_sigma_deg`` (the mounting
   accuracy), which the sun's zenith angle refines towards the sun. Each sun
   gives two constraints (zenith and azimuth), cf. Urquhart et al. (2016),
   doi:10.5194/amt-9-4279-2016.

Uncertainties are propagated from the circle fits' covariances (plus the
systematic edge error measured on renders, :data:`EDGE_SYSTEMATIC_PX`) and the
sun centroid's standard error. What a single image cannot give (the projection
family; the tilt of a FOV <= 180 deg lens across the sun's azimuth) is taken
from the data sheet or the tilt prior, and reported so in ``diagnostics`` and in
the covariance (the unknown tilt widens the heading's standard error).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import least_squares

from allsky_core.calibration.circle import CircleFit, fit_circle_geometric
from allsky_core.calibration.edges import (
    EDGE_SYSTEMATIC_PX,
    horizon_radius_systematic_px,
    detect_horizon,
    detect_image_circle,
    ray_circle_exit_px,
    edge_centre_sigma_px,
    image_scale_px,
)
from allsky_core.calibration.grid import _check_spec
from allsky_core.calibration.model import angles_from_rotation, mount_from_angles, tilt_vector_from_mount
from allsky_core.calibration.result import Calibration
from allsky_core.calibration.sun import (
    check_image,
    detect_sun,
    sun_direction_enu,
    sun_quantisation_sigma_px,
    sun_zenith_azimuth,
)
from allsky_core.camera import Camera, zenith_azimuth_from_enu
from allsky_core.errors import InputError, NoDetectionError, TooFewPointsError
from allsky_core.lens import Lens, dradius_dtheta, radius_from_theta


@dataclasses.dataclass(frozen=True)
class MountPrior:
    """What the field team knows of a camera's mounting before calibration: heading and tilt with their sigma.

    Attributes
    ----------
    heading_deg : float
        Nominal heading of image-up, clockwise from north [deg].
    heading_sigma_deg : float
        Its standard error (a compass reading: about 1 deg; a rough survey: 10-30 deg) [deg].
    tilt_deg, tilt_azimuth_deg : float
        Nominal tilt of the optical axis and the azimuth it leans towards [deg].
    tilt_sigma_deg : float
        Standard error of each tilt component (levelling accuracy) [deg].
    """

    heading_deg: float
    heading_sigma_deg: float
    tilt_deg: float = 0.0
    tilt_azimuth_deg: float = 0.0
    tilt_sigma_deg: float = 1.0

    def __post_init__(self):
        for name in ("heading_deg", "tilt_deg", "tilt_azimuth_deg"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(float(v)):
                raise InputError(f"mount_prior.{name}: expected a finite number of degrees, got {v!r}")
        for name in ("heading_sigma_deg", "tilt_sigma_deg"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not float(v) > 0 or math.isnan(float(v)):
                raise InputError(f"mount_prior.{name}: expected a standard error > 0 deg, got {v!r}")
        if not 0.0 <= float(self.tilt_deg) <= 45.0:
            raise InputError(f"mount_prior.tilt_deg: expected 0-45 deg, got {self.tilt_deg!r}")

    @classmethod
    def from_dict(cls, d) -> "MountPrior":
        """From ``observation.json``'s ``mount``: ``heading_deg``, ``heading_sigma_deg`` (required),
        ``tilt_deg``, ``tilt_azimuth_deg``, ``tilt_sigma_deg`` (optional)."""
        if not isinstance(d, dict):
            raise InputError(f"mount: expected an object with heading_deg and heading_sigma_deg, got {d!r}")
        known = {"heading_deg", "heading_sigma_deg", "tilt_deg", "tilt_azimuth_deg", "tilt_sigma_deg"}
        extra = sorted(set(d) - known)
        if extra:
            raise InputError(f"mount: unknown field(s) {extra}; expected {sorted(known)}")
        missing = [k for k in ("heading_deg", "heading_sigma_deg") if k not in d]
        if missing:
            raise InputError(f"mount: missing {missing}")
        return cls(**{k: d[k] for k in known if k in d})

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def tilt_vector_deg(self) -> np.ndarray:
        """(tilt_east_deg, tilt_north_deg) of the nominal tilt, in ENU [deg]."""
        a = math.radians(self.tilt_azimuth_deg)
        return np.array([self.tilt_deg * math.sin(a), self.tilt_deg * math.cos(a)])


#: A sun heading further than this from the mount prior's heading is rejected; at least this [deg] ...
PRIOR_GATE_MIN_DEG = 10.0
#: ... and at least this many combined standard deviations (sun fit (+) prior) [-].
PRIOR_GATE_SIGMAS = 5.0


def _circle_dict(c: CircleFit) -> dict:
    return {"cx": c.cx, "cy": c.cy, "radius_px": c.radius_px, "sigma_cx": c.sigma_cx, "sigma_cy": c.sigma_cy,
            "sigma_radius_px": c.sigma_radius_px, "sigma0_px": c.sigma0_px, "n_points": int(len(c.inliers)),
            "n_inliers": int(c.inliers.sum()), "method": c.method}


def _radial_residuals(c: CircleFit, points):
    p = np.asarray(points, float)
    d = p - c.centre
    n = d / np.linalg.norm(d, axis=1, keepdims=True)
    return n * c.residuals_px[:, None]


def _centre_sigma_px(c: CircleFit) -> np.ndarray:
    """Standard errors of an edge circle's centre (cx, cy) [px]: the sector jackknife of its edge points
    (:func:`~allsky_core.calibration.edges.edge_centre_sigma_px`) with :data:`EDGE_SYSTEMATIC_PX` in
    quadrature (a shift common to every sector, which the jackknife cannot see; the single frame's
    systematic, where a sun track's median over frames has the smaller
    :data:`~allsky_core.calibration.edges.EDGE_SYSTEMATIC_FLOOR_PX`); where too few sectors hold
    points, the fit's own error and :data:`EDGE_SYSTEMATIC_PX`."""
    try:
        return np.asarray(edge_centre_sigma_px(c, floor_px=EDGE_SYSTEMATIC_PX), float)
    except TooFewPointsError:
        return np.hypot([c.sigma_cx, c.sigma_cy], EDGE_SYSTEMATIC_PX)


def _centre_on_radius(points, radius: float, initial):
    """Least-squares centre of points on a circle of known radius: (centre (2,), covariance (2, 2))."""
    from scipy.optimize import least_squares as _lsq

    p = np.asarray(points, float)

    def res(c):
        return np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) - radius

    sol = _lsq(res, np.asarray(initial, float), method="lm")
    v = res(sol.x)
    s02 = float(v @ v) / max(len(v) - 2, 1)
    return sol.x, s02 * np.linalg.inv(sol.jac.T @ sol.jac)


def _circle_clear_of_horizon(circle: CircleFit, horizon: CircleFit, clearance_px: float, radius_px: float,
                             radius_sigma_px: float, sectors: int = 8):
    """The image circle's centre from its edge points clear of the horizon, on the radius the horizon sets.

    Where the horizon comes within ``clearance_px`` of the rim (a tilted FOV > 180 deg lens, on one
    side), the rim's edge window holds the horizon's much stronger edge as well and reads the rim
    inside it, so the circle's centre moves away from that side and the tilt, the horizon's offset
    from it, grows. The rim points whose distance to the horizon ring (along their ray from the
    circle's centre) is below ``clearance_px`` are left out. What remains can be half a ring, on
    which a circle's centre and radius trade off, so the centre is fitted on the radius the lens
    model gives the rim from the horizon's (``radius_px`` +- ``radius_sigma_px``), where the clear
    points fill at least half of ``sectors`` equal sectors and number at least 12. Its covariance:
    the delete-a-sector jackknife on that radius (floor :data:`EDGE_SYSTEMATIC_PX`), plus the
    centre's shift per pixel of radius times ``radius_sigma_px``.

    Returns
    -------
    (CircleFit or None, float)
        The circle (``None`` where no point is that close, or too few are clear of it) and the share
        of the inlier points within ``clearance_px`` of the horizon [-].
    """
    p = np.asarray(circle.points_px, float)[np.asarray(circle.inliers, bool)]
    d = p - circle.centre
    r = np.linalg.norm(d, axis=1)
    t = ray_circle_exit_px(circle.centre, d / r[:, None], horizon)
    near = (r - t) < float(clearance_px)
    share = float(near.mean()) if len(near) else 0.0
    if not near.any():
        return None, share
    keep = ~near
    lab = np.floor((np.arctan2(d[:, 1], d[:, 0]) + math.pi) / (2 * math.pi) * sectors).astype(int) % sectors
    filled = np.unique(lab[keep])
    if keep.sum() < 12 or len(filled) < sectors // 2:
        return None, share
    pk, lk = p[keep], lab[keep]
    c, cov = _centre_on_radius(pk, radius_px, circle.centre)
    est = np.array([_centre_on_radius(pk[lk != g], radius_px, c)[0] for g in filled if np.sum(lk != g) >= 4])
    n = len(est)
    jk = np.sqrt((n - 1) / n * np.sum((est - est.mean(axis=0)) ** 2, axis=0))
    s = np.hypot(np.maximum(jk, np.sqrt(np.diag(cov))), EDGE_SYSTEMATIC_PX)
    h = 0.1
    dc_dr = (_centre_on_radius(pk, radius_px + h, c)[0] - _centre_on_radius(pk, radius_px - h, c)[0]) / (2 * h)
    cov_c = np.diag(s ** 2) + np.outer(dc_dr, dc_dr) * float(radius_sigma_px) ** 2
    c3 = np.zeros((3, 3))
    c3[:2, :2] = cov_c
    c3[2, 2] = float(radius_sigma_px) ** 2
    res = np.hypot(pk[:, 0] - c[0], pk[:, 1] - c[1]) - radius_px
    fit = CircleFit(float(c[0]), float(c[1]), float(radius_px), c3, float(np.sqrt(np.mean(res ** 2))), res,
                    np.ones(len(pk), bool), circle.method + "+clear-of-horizon", pk)
    return fit, share


def _tilt_centre_jacobian(lens: Lens, points_px, tilt, h_px: float = 0.05) -> np.ndarray:
    """d(tilt_a, tilt_b) / d(cx, cy) of :func:`_tilt_from_horizon` at fixed horizon points (2, 2) [deg/px]."""
    J = np.zeros((2, 2))
    for i, name in enumerate(("cx", "cy")):
        c0 = float(getattr(lens, name))
        tp, _ = _tilt_from_horizon(lens.replace(**{name: c0 + h_px}), points_px)
        tm, _ = _tilt_from_horizon(lens.replace(**{name: c0 - h_px}), points_px)
        J[:, i] = (np.asarray(tp) - np.asarray(tm)) / (2 * h_px)
    return J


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


#: Smallest saturated sun core over the squared image-circle radius [-] (10 px at R = 128 px, above the
#: 8 px cloud specks of 256 px renders; 20 px on the 8x downscaled WAHRSIS copies, whose short
#: exposures hold 26 and 43 px cores).
SUN_MIN_AREA_PER_R2 = 6e-4
#: Smallest saturated sun core in pixels on images of 128 px and more, whatever their circle: a cloud
#: edge's saturated speck is a few pixels (2 x 2) at any image size [px^2].
SUN_MIN_SPECK_PX = 5
#: Largest saturated sun region, as a fraction of the image circle's area [-]: a sun blooming with its
#: circumsolar sky (the WAHRSIS long exposures: 362925 px, 5 % of a circle of radius 1470 px).
SUN_MAX_AREA_FRACTION_OF_CIRCLE = 0.08


#: A saturated sun region wider than this radius about the sun is the sun bloomed into its
#: circumsolar sky, not a core (:func:`~allsky_core.calibration.sun.detect_sun`): the WAHRSIS cores
#: of the short and medium exposures are 1.5-3.6 deg in radius, their long exposures' saturated
#: regions 10-16 deg [deg].
CIRCUMSOLAR_RADIUS_DEG = 5.0
#: Ring about a sun core that must be nearly free of other saturated pixels [deg]
#: (``clear_ring_px`` of :func:`~allsky_core.calibration.sun.sun_candidates`): the sun in clear
#: sky has its circumsolar sky about it, a sunlit cloud edge over a hidden sun saturates in many
#: specks. The circumsolar radius above; on the integrity study's 128 px seeds the true suns'
#: nearest other saturated pixel lay 6.6 deg or more from the core's edge, the specks' 3.4 deg or less.
SUN_CLEAR_RING_DEG = CIRCUMSOLAR_RADIUS_DEG
#: Smallest roundness of a sun core where the lens images a disc as a disc, scaled by the lens's
#: axis ratio at the core (``core_min_roundness`` of :func:`~allsky_core.calibration.sun.sun_candidates`).
#: A sun core is the saturated image of a disc: on the integrity study's 128 px development seeds
#: (1131-1790, 871 suns found within 1.5 px of the true sun) its roundness was 0.61 or more (a
#: three-pixel L is 0.62), while specks of a sunlit cloud edge that passed the clear ring were
#: ragged lines down to 0.37 (26 of them below 0.55, one of them a sun heading 8.3 deg off with a
#: sigma of 0.4 deg, flagged ok, in the tenth run). Bloomed circumsolar regions (larger than the
#: circumsolar area) keep the general ``min_roundness``: clouds and glare shape them.
SUN_CORE_MIN_ROUNDNESS = 0.55
#: Most lopsided brightness about a sun core (``max_ring_asymmetry`` of
#: :func:`~allsky_core.calibration.sun.sun_candidates`: the spread of the mean level over 16 azimuth
#: sectors, over their mean, on the circle of the core's equivalent radius plus half the clear ring)
#: [-]. A sun in clear sky sits at the peak of its circumsolar aureole, which falls off alike all
#: round; where a cloud hides the sun, its glowing or sunlit edge saturates in a patch with cloud on
#: one side and sky on the other. On the integrity study's 256 px development runs (seeds 2071-2290,
#: 244 suns accepted by the other checks) the 210 found within 1 px of the true sun read 0.05-0.17
#: (median 0.08); the other 27 read 0.32-0.69 and lay 1.4-9.9 px from the sun (among them a glowing
#: cloud 5.7 px off that the fit took with a 0.29 px sigma, and two cores 8.8 and 9.7 px off with
#: sigmas of 0.3 px). The WAHRSIS cores read 0.06 and 0.09. The bound lies between the true cores and
#: the patches; checked afterwards at 128 px (runs 12-14, 187 suns): 2 of the 150 within 1 px of the
#: sun read above it (0.34, 0.38), 24 of the 26 more than 2 px off.
SUN_RING_MAX_ASYMMETRY = 0.25


#: Elongation of a sun core that its pixels alone explain [px]: a disc touches whole pixels, so the
#: pixels it saturates (and the rings that bloom fills about them) may reach one pixel further along
#: one axis than the other (:func:`sun_core_elongation_sigma_px`).
SUN_CORE_PIXEL_ELONGATION_PX = 1.0


def sun_core_elongation_sigma_px(axes_px, axis_ratio: float) -> float:
    """Centroid error of a sun core longer than the image of a disc [px].

    A sun core is the saturated image of a disc, bloomed about it in rings alike on every side: at
    most as elongated as the lens images a disc there (``axis_ratio``, :func:`disc_axis_ratio`),
    plus :data:`SUN_CORE_PIXEL_ELONGATION_PX` for the whole pixels it touches. What is longer than
    that is something else saturated that touches the core (a bright cloud edge, a glint), on one
    side of the sun or the other, and the core's centroid lies between the sun and it: the sun lies
    within half the excess length ``e`` of the centroid along the major axis. Taken as uniform
    there, the error's standard deviation is ``e / (2 sqrt 3)``. On the integrity study's
    256 px run with seeds 2771-2830, a sun core 5 px wide and 8 tall (a saturated cloud edge two
    pixels above the sun touching it) put its centroid 1.1 px from the sun, which the quantisation
    sigma of 0.19 px alone called a 5.6 sigma heading error.

    Parameters
    ----------
    axes_px : tuple of float
        Major and minor axis of the core (:attr:`~allsky_core.calibration.sun.SunDetection.axes_px`) [px].
    axis_ratio : float
        Minor over major axis of the lens's image of a small disc at the core, in (0, 1] [-].

    Returns
    -------
    float
        Standard deviation of each centroid coordinate from the elongation, 0 for a core no longer
        than a disc's image [px].
    """
    major, minor = (float(x) for x in axes_px)
    q = min(max(float(axis_ratio), 1e-3), 1.0)
    excess = major - minor / q - SUN_CORE_PIXEL_ELONGATION_PX
    return max(excess, 0.0) / (2.0 * math.sqrt(3.0))


def disc_axis_ratio(lens: Lens, pixel_uv) -> float:
    """Minor over major axis of the lens's image of a small disc at a pixel [-]: the radial scale
    ``dr/dtheta`` against the tangential one ``r / sin(theta)`` (1 on the optical axis and for the
    stereographic projection; 0.54 for equisolid and 0.67 for equidistant at 85 deg)."""
    th = float(lens.theta(math.hypot(float(pixel_uv[0]) - float(lens.cx), float(pixel_uv[1]) - float(lens.cy))))
    if not math.isfinite(th) or th < 1e-6:
        return 1.0
    radial, tangential = (abs(float(s)) for s in lens.local_scales(th))
    if radial <= 0 or tangential <= 0:
        return 1.0
    return min(radial, tangential) / max(radial, tangential)


#: Systematic error of the image circle's radius (FOV <= 180 deg), measured on rendered study scenes
#: (pair.toml, 4 spp, noise; 8 station images per size): +0.054 to +0.095 px at 128 px (mean +0.074),
#: -0.009 to -0.023 px at 256 px, while the circle fit claims 0.008-0.012 px. Without it the scale's
#: z-scores at 128 px had a mean of +0.84 (the edge window's rim quantisation) [px].
IMAGE_CIRCLE_RADIUS_SYSTEMATIC_PX = 0.08
#: Clearance between the horizon and the image circle below which the horizon's edge window (half-width
#: 1 px plus a 1 px level window, :func:`detect_horizon`) reaches the rim's edge [px].
HORIZON_RIM_CLEARANCE_PX = 2.0
#: Standard error of each component of the image circle's centre where the horizon comes within
#: ``HORIZON_RIM_CLEARANCE_PX`` of the image circle (FOV > 180 deg): there the rim's edge window holds the
#: horizon's much stronger edge (bright sky against dark ground, where the rim is dark ground against
#: the black outside), and the rim is read from their blend: half a pixel, the largest shift of an edge
#: read from a blend of two edges one pixel apart. It moves the principal point and, through it, the
#: tilt, not the zenith pixel (the horizon's centre; the value was first put on the tilt alone, which
#: gave the zenith pixel a sigma of 0.3-0.7 px). On the integrity study's development seeds (1201-1410,
#: 128 px, no sun) the image circle's centres of FOV 185 lenses (always this close) were off by 0.40-0.45
#: px rms a component, the horizon's (the zenith pixel) by 0.06-0.12 px; a uniform blend over one
#: pixel (1/sqrt(12) = 0.29 px) left their tilts' rms z at 1.3-1.45. It applies as well where the
#: horizon lies beyond those 2 px but every rim point is within :data:`CIRCLE_HORIZON_CLEARANCE_PX` of
#: it, so that none can be left out (:func:`_circle_clear_of_horizon` finds too few clear): on the ninth
#: 256 px blind run, the five cameras 2.2-2.9 px from the rim (FOV 185 and 190) read their tilts up
#: to 0.38 deg off at 0.06-0.07 deg sigmas (rms z 3.3; one `ok` at z -5.6) [px].
HORIZON_NEAR_RIM_SYSTEMATIC_PX = 0.5
#: Clearance between the image circle's edge points and the horizon below which the rim's edge window
#: (1 px, plus a 1 px level window, and the smoothing of the rim's fall) holds the horizon's edge, at
#: 512 px and below; times :func:`~allsky_core.calibration.edges.image_scale_px` above. On the integrity
#: study's development runs 11 and 12 (128 px) the image circles of FOV 190 lenses were off by 0.47-0.51
#: px rms a component (heavy-tailed: up to 1.1 px) where the horizon came within 2.0-2.5 px of the rim,
#: 0.02-0.03 px beyond 3.25 px [px].
CIRCLE_HORIZON_CLEARANCE_PX = 3.0
#: Standard error added to the horizon's radius where the horizon comes within
#: ``HORIZON_RIM_CLEARANCE_PX`` of the image circle: the ground between them is a pixel or so wide, the
#: horizon's lower level window reaches the dark rim, and the half level it crosses moves outwards or
#: inwards all round the ring, by up to a quarter of a pixel either way: a uniform half a pixel wide,
#: 0.5 / sqrt(12) px. The ring-wide shift is one the fit's residuals and the sector jackknife cannot show.
#: On the integrity study's development runs 6-12 (128 px, seeds 1411-1930) the FOV 185 lenses (always
#: this close) had horizon radii off by 0.117 px rms on bulk clouds and 0.155 px on microphysical ones,
#: where the radius claimed 0.094 px (coverage 84 and 73 %); FOV 190, with 3.5 px of ground, 0.06 and
#: 0.10 px. The same term goes on each component of the horizon's centre (the zenith pixel) out to
#: :data:`HORIZON_RIM_RADIUS_CLEARANCE_PX`: round a tilted ring the margin varies, and so does the
#: shift, whose first harmonic (the centre's shift) is bounded as the shift itself is. On the ninth
#: 256 px blind run (seeds 2471-2530, development seeds since) the zenith pixels of horizons within
#: 2 px of the rim (22 cameras) were off by 0.14 / 0.18 px rms (u / v) where they claimed 0.10 px
#: (coverage 82 / 73 %) [px].
HORIZON_NEAR_RIM_RADIUS_SYSTEMATIC_PX = 0.5 / math.sqrt(12.0)
#: Clearance between the horizon and the image circle below which the horizon's radius carries
#: ``HORIZON_NEAR_RIM_RADIUS_SYSTEMATIC_PX``, at 512 px and below; times
#: :func:`~allsky_core.calibration.edges.image_scale_px` above [px]. The horizon's lower level window
#: reaches the rim's fall, which is smoothed over a pixel more than the edge window itself (the
#: ``CIRCLE_HORIZON_CLEARANCE_PX`` of the rim's side). On the integrity study's 256 px development runs
#: the FOV 185 equisolid lenses' horizons, 2.2-2.7 px from the rim, were off by up to 0.55 px (five
#: of them 0.35-0.55 px, all inwards) where the 2 px clearance gave them no blend term [px].
HORIZON_RIM_RADIUS_CLEARANCE_PX = 3.0


def auto_calibrate(image_uint8, lens_spec: dict, utc: str, latitude_deg: float, longitude_deg: float,
                   altitude_m: float = 0.0, *, compass_heading_deg: float | None = None,
                   compass_sigma_deg: float = 1.0, extra_frames=(), tilt_prior_sigma_deg: float = 1.0,
                   sun_min_area_px: int | None = None, sun_ring_sigmas: float = 3.0,
                   sun_sigma: str = "quantisation", mount_prior: MountPrior | None = None,
                   require_heading: bool = True) -> Calibration:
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
        Standard error of that heading (thesis: 1 deg) [deg]. ``compass_heading_deg`` is the
        same as ``mount_prior=MountPrior(compass_heading_deg, compass_sigma_deg, 0, 0,
        tilt_prior_sigma_deg)`` except that the sun heading is not gated against it.
    mount_prior : MountPrior, optional
        Nominal mount (heading, tilt, their sigma; ``observation.json``'s ``mount``). Its tilt and
        tilt sigma replace the level +- ``tilt_prior_sigma_deg`` prior; a sun heading further than
        ``max(PRIOR_GATE_MIN_DEG, PRIOR_GATE_SIGMAS sqrt(sigma_sun^2 + sigma_prior^2))`` from its
        heading is rejected (``diagnostics["sun_rejected_by_prior"]``) and, like a hidden sun,
        leaves the heading at the prior's +- its sigma. Renders are calibrated as before with
        ``MountPrior(0, 1, 0, 0, 1)`` (north-up, +-1 deg).
    require_heading : bool
        With no verified sun and neither ``mount_prior`` nor ``compass_heading_deg``: raise
        :class:`NoDetectionError` (True), or return the calibration with the heading unknown
        (False): heading 0 with an infinite variance and ``diagnostics["heading_known"]`` False.
    extra_frames : iterable of (ndarray, str)
        More ``(image_uint8, utc)`` frames of the same camera (same mount), taken one at a time
        (a generator may read them as they are asked for): each
        verified sun adds two observations to the heading and tilt adjustment.
    tilt_prior_sigma_deg : float
        Standard error of each tilt component where the image cannot show the tilt
        (FOV <= 180 deg, or no image circle): the level mounting's accuracy [deg].
        The sun's zenith angle then refines the tilt towards the sun.
    sun_min_area_px : int, optional
        Smallest saturated sun core [px^2]: a saturated sun blooms, while small
        saturated specks are bright cloud edges or render noise. Default
        ``max(5, 6e-4 R^2)`` with R the image circle's radius (its horizon radius for
        FOV > 180 deg; the 5 px speck floor :data:`SUN_MIN_SPECK_PX` falls to 3 px on images
        under 128 px): 10 px at R = 128 px, from rendered study scenes (bloomed sun
        cores 9-30 px at 128 px and 29-132 px at 256 px; cloud specks 1-3 px at
        128 px and up to 8 px at 256 px); the saturated cores of the real WAHRSIS
        exposures (R about 1470 and 1705 px) hold 2459 px and more, against a limit
        of 1300 px.
    sun_ring_sigmas : float
        Half-width of the ring of the SPA zenith angle on which a sun candidate
        must lie, in standard deviations of the tilt prior and a 1 px centroid error [-].
    sun_sigma : {"quantisation", "blob"}
        Error model of a sun centroid, which the covariance carries (the adjustment
        always weights the sun by the blob model, so that one sun pulls the principal
        point and tilt from the rings no more than before; the covariance is the
        sandwich of those weights and this error model): the expected quantisation error of a
        saturated core on this lens
        (:func:`~allsky_core.calibration.sun.sun_quantisation_sigma_px`, from the
        disc's extent in pixels: 0.16-0.21 px, against 0.15-0.23 px rms measured on
        sun-track renders), the default; or the +-0.5 px blob model of
        :func:`detect_sun` (about 0.3 px). The blob model was the default for a
        slightly better zenith pixel (with quantisation weights the sun pulls the
        principal point and tilt more from the rings: reference renders, FOV 180,
        256 px, off by up to 0.27 px instead of 0.23 px), at the price of intervals
        that over-cover: heading z rms over sun-track frames at FOV 190 0.45
        instead of 0.8; on the integrity study's development seeds (1201-1410,
        128 px) sun centroids were off by 0.13-0.17 px rms a component, and the sun
        headings' rms z was 0.45 with the blob model, 0.71-0.83 per lens with this
        one (and the horizon's correlation with the image circle) [-].

    Returns
    -------
    Calibration
        ``method="auto"``, parameters ``cx, cy, f_px, heading_deg, tilt_east_deg,
        tilt_north_deg`` with their covariance. With the sun, it is that of the
        least-squares adjustment of the sun pixels with the circle fit and tilt
        prior; with a compass, the compass sigma and the tilt prior.

    Raises
    ------
    ImageShapeError
        Image not (height, width, 3) uint8.
    NoDetectionError
        No image circle / horizon, or no verified sun in any frame (and no
        compass heading): a candidate off the ring of the SPA zenith angle, too
        small, not round, or frames that disagree is not taken for the sun.
    """
    spec = _check_spec(lens_spec)
    if sun_sigma not in ("quantisation", "blob"):
        raise InputError(f"sun_sigma: expected 'quantisation' or 'blob', got {sun_sigma!r}")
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
        c3 = np.array(circle.covariance) + np.diag([EDGE_SYSTEMATIC_PX ** 2] * 2 + [IMAGE_CIRCLE_RADIUS_SYSTEMATIC_PX ** 2])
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
        s_hsys = horizon_radius_systematic_px(img.shape)
        c3 = np.array(hz.covariance) + np.diag([EDGE_SYSTEMATIC_PX ** 2, EDGE_SYSTEMATIC_PX ** 2, s_hsys ** 2])
        clear = None
        if circle is not None:
            clearance = CIRCLE_HORIZON_CLEARANCE_PX * image_scale_px(img.shape)
            # The rim's radius the lens model gives from the horizon's, with the horizon's radius sigma
            # and the rim's own edge systematic.
            s_rh = math.hypot(math.sqrt(max(float(hz.covariance[2][2]), 0.0)), s_hsys)
            r_rim = hz.radius_px * gmax / g90
            s_rim = math.hypot(s_rh * gmax / g90, IMAGE_CIRCLE_RADIUS_SYSTEMATIC_PX)
            clear, near_share = _circle_clear_of_horizon(circle, hz, clearance, r_rim, s_rim)
            if near_share > 0:
                diag["image_circle_near_horizon_share"] = near_share
            if clear is not None:
                circle = clear
                diag["image_circle"] = _circle_dict(circle)
        if circle is not None:
            # Principal point from the image circle; f from the horizon; tilt from their offset.
            cx, cy = circle.cx, circle.cy
            f_circle = circle.radius_px / gmax
            diag["f_px_from_image_circle"] = f_circle
            lens0 = Lens(proj_fit, f, cx, cy, w, h, fov)
            pts = _points_of(hz)[hz.inliers]
            tilt, _ = _tilt_from_horizon(lens0, pts)
            # The tilt is the horizon's offset from the image circle's centre. The image circle's centre:
            # its fit's covariance and the edge systematic (and, near the rim, the blend below). The
            # horizon's: its errors are correlated along the ring (glare, a blend over an arc), which its
            # fit's covariance (independent points) does not see: the sector jackknife of its edge
            # points with the edge systematic as floor (edge_centre_sigma_px).
            if clear is None:
                cov_c = np.array(circle.covariance)[:2, :2] + np.eye(2) * EDGE_SYSTEMATIC_PX ** 2
            else:
                # a centre from part of the ring, on the horizon's radius (_circle_clear_of_horizon)
                cov_c = np.array(circle.covariance)[:2, :2]
            cov_h = np.diag(_centre_sigma_px(hz) ** 2)
            cov[2, 2] = c3[2, 2] / g90 ** 2
            diag["tilt_source"] = "horizon ring versus image circle"
            # Where the tilt brings the horizon within the edge windows of the rim, the horizon's edge
            # reads a blend of both edges.
            margin_px = float(lens0.radius(half) - lens0.radius(math.pi / 2 + math.radians(math.hypot(*tilt))))
            diag["horizon_margin_px"] = margin_px
            if clear is not None:
                diag["tilt_source"] += (f"; the image circle refitted clear of the horizon"
                                        f" ({100 * near_share:.0f} % of its points within"
                                        f" {CIRCLE_HORIZON_CLEARANCE_PX:.0f} px of it left out)")
            # The image circle's edge points the horizon's edge reaches and that could not be left out
            # (the horizon within 2 px of the rim, or within the 3 px clearance all round).
            centre_term = clear is None and (margin_px < HORIZON_RIM_CLEARANCE_PX or near_share > 0)
            # The horizon's lower level window reaches the rim's fall out to 3 px: its radius and, the
            # margin varying round a tilted ring, its centre read the blend.
            near_rim = margin_px < HORIZON_RIM_RADIUS_CLEARANCE_PX * image_scale_px(img.shape)
            if centre_term:
                cov_c = cov_c + np.eye(2) * HORIZON_NEAR_RIM_SYSTEMATIC_PX ** 2
            if near_rim:
                cov[2, 2] += (HORIZON_NEAR_RIM_RADIUS_SYSTEMATIC_PX / g90) ** 2
                cov_h = cov_h + np.eye(2) * HORIZON_NEAR_RIM_RADIUS_SYSTEMATIC_PX ** 2
            if centre_term or near_rim:
                terms = ([f"the image circle's centre +- {HORIZON_NEAR_RIM_SYSTEMATIC_PX:.2f} px a component"]
                         if centre_term else [])
                if near_rim:
                    terms.append(f"the horizon's centre +- {HORIZON_NEAR_RIM_RADIUS_SYSTEMATIC_PX:.2f} px a component,"
                                 f" the horizon's radius +- {HORIZON_NEAR_RIM_RADIUS_SYSTEMATIC_PX:.2f} px")
                diag["tilt_source"] += (f"; the horizon comes within {margin_px:.1f} px of the image circle ("
                                        + ", ".join(terms) + ")")
            cov[:2, :2] = cov_c
            # An error of the circle's centre moves the principal point and, the horizon staying where
            # it is, the tilt the other way; an error of the horizon's centre moves the tilt alone: the
            # zenith pixel (near the horizon's centre) keeps the horizon's precision. First order:
            # t = t0 + J_c (dc - dh), J_c by re-solving the tilt about a shifted centre, so
            # cov(t) = J_c (C_c + C_h) J_c^T and cov(c, t) = C_c J_c^T.
            J_c = _tilt_centre_jacobian(lens0, pts, tilt)
            diag["centre_sigma_px"] = {"image_circle": np.sqrt(np.diag(cov_c)).tolist(),
                                       "horizon": np.sqrt(np.diag(cov_h)).tolist()}
            cov[4:, 4:] = J_c @ (cov_c + cov_h) @ J_c.T
            cov[:2, 4:] = cov_c @ J_c.T
            cov[4:, :2] = cov[:2, 4:].T
            cov[2, 4:] = cov[4:, 2] = 0.0
        else:
            cx, cy = hz.cx, hz.cy
            jac = np.diag([1.0, 1.0, 1.0 / g90])
            cov[:3, :3] = jac @ c3 @ jac.T
            diag["tilt_source"] = "assumed level (image circle not visible)"
        residuals = _radial_residuals(hz, _points_of(hz))

    lens = Lens(proj_fit, float(f), float(cx), float(cy), w, h, fov)
    # Tilt prior in the image-axis frame (heading 0): the horizon's, or level +- the mounting accuracy.
    if mount_prior is not None and not isinstance(mount_prior, MountPrior):
        raise InputError(f"mount_prior: expected a MountPrior, got {type(mount_prior).__name__}")
    if mount_prior is not None and compass_heading_deg is not None:
        raise InputError("compass_heading_deg: give either compass_heading_deg or mount_prior, not both")
    if mount_prior is not None:
        diag["mount_prior"] = mount_prior.to_dict()
    tilt_from_horizon = bool(np.all(np.isfinite(cov[4:, 4:])))
    s_tilt_prior = float(tilt_prior_sigma_deg) if mount_prior is None else float(mount_prior.tilt_sigma_deg)
    tilt_cov = cov[4:, 4:].copy() if tilt_from_horizon else np.eye(2) * s_tilt_prior ** 2
    if not tilt_from_horizon:
        if mount_prior is not None and mount_prior.tilt_deg > 0:
            # The prior's tilt vector is in ENU; the adjustment's tilt is in the image-axis frame
            # (heading 0): turned back by the prior heading.
            from allsky_core.calibration.model import rotate_about_vertical

            r = rotate_about_vertical(np.eye(3), float(mount_prior.heading_deg))[:2, :2]
            tilt = r.T @ mount_prior.tilt_vector_deg()
            diag["tilt_source"] += (f"; prior {mount_prior.tilt_deg:g} deg towards {mount_prior.tilt_azimuth_deg:g} deg"
                                    f" +- {s_tilt_prior:g} deg (mount prior)")
        else:
            diag["tilt_source"] += f"; prior 0 +- {s_tilt_prior:g} deg (mounting accuracy)"
    tilt = np.asarray(tilt, float)
    def frames():  # one at a time: the extra frames may be read from disk as they are asked for
        yield img, utc
        for k, fr in enumerate(extra_frames):
            if not isinstance(fr, (tuple, list)) or len(fr) != 2:
                raise InputError(f"extra_frames[{k}]: expected an (image_uint8, utc) pair, got {type(fr).__name__}")
            yield check_image(fr[0], f"extra_frames[{k}] image", (h, w)), str(fr[1])
    r_scale = float(lens.radius_px) if math.isfinite(float(lens.radius_px)) else min(w, h) / 2.0
    if sun_min_area_px is None:
        # A cloud edge's saturated speck is pixel-sized whatever the circle: 5 px from 128 px images
        # up (fewer below), and more where the sun's own core scales with the circle.
        speck_px = max(3, int(round(SUN_MIN_SPECK_PX * min(1.0, (min(w, h) / 128.0) ** 2))))
        sun_min_area_px = max(speck_px, int(round(SUN_MIN_AREA_PER_R2 * r_scale ** 2)))
    sun_max_area_px = SUN_MAX_AREA_FRACTION_OF_CIRCLE * math.pi * r_scale ** 2
    diag["sun_max_area_px"] = float(sun_max_area_px)
    diag["sun_min_area_px"] = int(sun_min_area_px)
    obs, why = _sun_observations(lens, tilt, tilt_cov, frames(), latitude_deg, longitude_deg, altitude_m,
                                 min_area_px=sun_min_area_px, ring_sigmas=sun_ring_sigmas, sun_sigma=sun_sigma,
                                 max_area_px=sun_max_area_px)
    zen0, az0 = sun_zenith_azimuth(utc, latitude_deg, longitude_deg, altitude_m)
    diag["sun_spa"] = {"zenith_deg": zen0, "azimuth_deg": az0}
    diag["sun_frames"] = [o[3] for o in obs] if obs else []
    diag["sun_rejected"] = why
    prior_x = np.array([cx, cy, f, 0.0, tilt[0], tilt[1]], float)
    prior_c = np.zeros((6, 6))
    prior_c[:3, :3] = np.nan_to_num(cov[:3, :3], nan=0.0)
    prior_c[4:, 4:] = tilt_cov
    # The horizon's tilt is correlated with the image circle's centre (see above).
    tilt_cross = np.nan_to_num(cov[:2, 4:], nan=0.0) if tilt_from_horizon else np.zeros((2, 2))
    prior_c[:2, 4:] = tilt_cross
    prior_c[4:, :2] = tilt_cross.T
    mount = None
    if obs:
        try:
            x, cx6, sun_res, fit_diag = _fit_orientation(lens, prior_x, prior_c, obs)
            diag.update(fit_diag)
            lens = lens.replace(cx=float(x[0]), cy=float(x[1]), f_px=float(x[2]))
            mount = mount_from_angles(*angles_from_rotation(_rotation(x)))
            cx, cy, f = float(x[0]), float(x[1]), float(x[2])
            heading = mount.heading_deg
            cov = cx6
            diag["heading_source"] = "sun" if len(obs) == 1 else f"sun ({len(obs)} frames)"
            diag["sun_pixel_px"] = obs[0][0].tolist()
            diag["sun_sigma_px"] = float(obs[0][1])
            diag["sun_residuals_px"] = sun_res.tolist()
            if not tilt_from_horizon:
                diag["tilt_source"] += "; sun zenith angle in the adjustment (the tilt towards the sun)"
        except NoDetectionError as exc:
            why = why + [str(exc)]
    if mount is not None and mount_prior is not None:
        # Gate the sun heading against the nominal mount (a bright cloud edge taken for the sun
        # gives a heading tens of degrees off with a small sigma).
        s_sun = math.sqrt(max(float(cov[3, 3]), 0.0)) if np.isfinite(cov[3, 3]) else 0.0
        gate = max(PRIOR_GATE_MIN_DEG, PRIOR_GATE_SIGMAS * math.hypot(s_sun, float(mount_prior.heading_sigma_deg)))
        diff = (mount.heading_deg - float(mount_prior.heading_deg) + 180.0) % 360.0 - 180.0
        diag["prior_gate_deg"] = gate
        diag["sun_heading_minus_prior_deg"] = diff
        if abs(diff) > gate:
            msg = (f"sun heading {mount.heading_deg:.1f} deg is {diff:+.1f} deg from the mount prior "
                   f"{float(mount_prior.heading_deg):.1f} +- {float(mount_prior.heading_sigma_deg):g} deg (gate {gate:.1f} deg)")
            diag["sun_rejected_by_prior"] = msg
            why = why + [msg]
            mount = None
            lens = Lens(proj_fit, float(prior_x[2]), float(prior_x[0]), float(prior_x[1]), w, h, fov)
            cx, cy, f = float(prior_x[0]), float(prior_x[1]), float(prior_x[2])
            cov = np.full((6, 6), np.nan)
            cov[:3, :3] = prior_c[:3, :3]
            if tilt_from_horizon:
                cov[4:, 4:] = tilt_cov
                cov[:2, 4:] = tilt_cross
                cov[4:, :2] = tilt_cross.T
            for k in ("heading_source", "sun_pixel_px", "sun_sigma_px", "sun_residuals_px"):
                diag.pop(k, None)
    diag["heading_known"] = True
    if mount is None:
        exc = "; ".join(why) or "no frame"
        if compass_heading_deg is None and mount_prior is None:
            if require_heading:
                raise NoDetectionError(f"sun not found ({exc}); give compass_heading_deg or mount_prior to "
                                       "calibrate without the sun")
            heading, s_h = 0.0, math.inf
            diag["heading_known"] = False
        elif mount_prior is not None:
            heading, s_h = float(mount_prior.heading_deg) % 360.0, float(mount_prior.heading_sigma_deg)
        else:
            heading, s_h = float(compass_heading_deg) % 360.0, float(compass_sigma_deg)
        from allsky_core.calibration.model import rotate_about_vertical, rotate_tilt_covariance

        mount0 = mount_from_angles(0.0, tilt[0], tilt[1])
        mount = mount_from_angles(*angles_from_rotation(rotate_about_vertical(mount0.rotation, heading)))
        if not diag["heading_known"]:
            diag["heading_source"] = f"unknown (no sun and no mount prior: {exc})"
        elif mount_prior is not None:
            diag["heading_source"] = (f"mount prior {heading:g} +- {s_h:g} deg (sun not used: {exc})")
        else:
            diag["heading_source"] = f"compass (sun not used: {exc})"
        cov[3, 3] = s_h ** 2
        cov[4:, 4:] = tilt_cov
        for i in range(6):
            for j in range(6):
                if i != j and not (np.isfinite(cov[i, i]) and np.isfinite(cov[j, j])):
                    cov[i, j] = np.nan
        cov = np.where(np.isnan(cov) & (np.eye(6) == 0) & np.isfinite(np.diag(cov))[:, None]
                       & np.isfinite(np.diag(cov))[None, :], 0.0, cov)
        # The tilt prior is relative to the image axes (heading 0); the turn keeps it, in ENU.
        cov[4:, 4:] = rotate_tilt_covariance(cov[4:, 4:], heading)
        r_h = rotate_about_vertical(np.eye(3), heading)[:2, :2]
        cov[:2, 4:] = cov[:2, 4:] @ r_h.T
        cov[4:, :2] = cov[:2, 4:].T
    camera = Camera(lens, mount)
    te, tn = tilt_vector_from_mount(mount)
    diag["zenith_pixel"] = camera.project(np.array([0.0, 0.0, 1.0]))[0].tolist()
    params = [cx, cy, f, mount.heading_deg, te, tn]
    return Calibration(camera, "auto", tuple(names), np.array(params, float), cov, residuals,
                       float("nan"), float(np.sqrt(np.mean(np.sum(residuals ** 2, axis=1)))) if len(residuals)
                       else float("nan"), diag)


def _rotation(x):
    """Camera-to-ENU rotation of ``x = (cx, cy, f, heading, tilt_a, tilt_b)``, tilt in the image-axis frame."""
    from allsky_core.calibration.model import rotate_about_vertical, rotation_from_angles

    return rotate_about_vertical(rotation_from_angles(0.0, x[4], x[5]), x[3])


def _sun_observations(lens: Lens, tilt, tilt_cov, frames, lat, lon, alt, *, min_area_px: int, ring_sigmas: float,
                      sun_sigma: str = "quantisation", max_area_px: float | None = None):
    """Verified sun pixels of each frame: ``[(pixel, sigma_px, sun_enu, frame_index)]`` and the reasons for the rest.

    A candidate must be a compact, round saturated core of at least ``min_area_px``
    pixels lying on the ring of the SPA zenith angle: the sun's zenith angle is
    known whatever the heading, so with the principal point, scale and the tilt
    prior, the candidate's zenith angle must match it within ``ring_sigmas``
    standard deviations (tilt prior plus a 1 px centroid error).
    """
    cam0 = Camera(lens, mount_from_angles(0.0, float(tilt[0]), float(tilt[1])))
    # Pixels inside the image circle (where the lens sees; no (H, W, 3) ray grid at full size).
    r_in = float(lens.radius_px) if math.isfinite(float(lens.radius_px)) else math.inf
    du2 = ((np.arange(lens.width, dtype=np.float32) - np.float32(lens.cx)) ** 2)[None, :]
    dv2 = ((np.arange(lens.height, dtype=np.float32) - np.float32(lens.cy)) ** 2)[:, None]
    valid = du2 + dv2 <= np.float32(r_in ** 2)
    # A blob wider than CIRCUMSOLAR_RADIUS_DEG about the sun is the sun bloomed into a saturated
    # circumsolar region (the lens's scale near the zenith).
    circ_r = float(dradius_dtheta(lens.projection, 0.0, lens.f_px, lens.k)) * math.radians(CIRCUMSOLAR_RADIUS_DEG)
    circumsolar_area = math.pi * circ_r ** 2
    s_tilt = math.sqrt(max(float(np.max(np.linalg.eigvalsh(tilt_cov))), 0.0))
    out, why = [], []
    for k, (im, t) in enumerate(frames):
        zen_sun, az_sun = sun_zenith_azimuth(t, lat, lon, alt)
        if zen_sun > 90.5:
            why.append(f"frame {k}: the sun is below the horizon at {t} (zenith {zen_sun:.1f} deg)")
            continue
        th = math.radians(min(zen_sun, 89.0))
        gp = float(dradius_dtheta(lens.projection, th, lens.f_px, lens.k))
        s_pix = math.degrees(1.0 / gp)
        tol = ring_sigmas * math.hypot(s_tilt, s_pix)

        def accept(pix, zen_sun=zen_sun, tol=tol):
            d, ok = cam0.lens.unproject(np.asarray(pix, float))
            if not ok:
                return "outside the image circle"
            zc, _ = zenith_azimuth_from_enu(cam0.mount.rotation @ d)
            dz = math.degrees(float(zc)) - zen_sun
            if abs(dz) > tol:
                return f"zenith {math.degrees(float(zc)):.1f} deg, SPA sun {zen_sun:.1f} +- {tol:.1f} deg"
            return ""

        try:
            frac = 0.01 if max_area_px is None else float(max_area_px) / float(im.shape[0] * im.shape[1])
            sun = detect_sun(im, valid_mask=valid, min_area_px=min_area_px, accept=accept, max_area_fraction=frac,
                             circumsolar_area_px=circumsolar_area, clear_ring_px=gp * math.radians(SUN_CLEAR_RING_DEG),
                             core_min_roundness=SUN_CORE_MIN_ROUNDNESS,
                             disc_axis_ratio=lambda pix: disc_axis_ratio(lens, pix),
                             max_ring_asymmetry=SUN_RING_MAX_ASYMMETRY)
        except NoDetectionError as exc:
            why.append(f"frame {k}: {exc}")
            continue
        sg = sun_quantisation_sigma_px(lens, sun.pixel) if sun_sigma == "quantisation" else sun.sigma_px
        if sun.area_px > circumsolar_area:
            # The sun bloomed into a saturated region wider than its circumsolar disc: its pixel is
            # the centre of the region's deepest part, whose error the region's asymmetry bounds (the
            # blob's sigma, detect_sun), not the quantisation of a symmetric core.
            sg = max(sg, sun.sigma_px)
            if sun.roundness < SUN_CORE_MIN_ROUNDNESS * disc_axis_ratio(lens, sun.pixel):
                # Not as round as the saturated image of a disc: the sun merged with its glow or with
                # a sunlit cloud, and nothing in such a region says where in it the sun is: its error
                # is the region's rms extent per axis. On the integrity study's development runs
                # 10-12 (128 px, seeds 1691-1930), 32 of 210 accepted suns were regions wider than
                # the circumsolar disc, all of roundness 0.35-0.59 (the sun merged with the glow of
                # microphysical cloud edges): their pixels were 0.9-20 px from the sun (median 2.9
                # px; the 178 cores' 0.2 px), and 44 % of them held the sun in their 2-D 95 % circle
                # with the half-asymmetry sigma, 75 % with their extent (most of the rest are sunlit
                # cloud on the sun's ring, not the sun). The cores held 94.9 %.
                sg = max(sg, sun.extent_px)
        else:
            sg = math.hypot(sg, sun_core_elongation_sigma_px(sun.axes_px, disc_axis_ratio(lens, sun.pixel)))
        # (pixel, error sigma, direction, frame, weight sigma): the adjustment weights the sun by the
        # blob model, its covariance carries the error model (see _fit_orientation).
        out.append((sun.pixel, sg, sun_direction_enu(t, lat, lon, alt), k, sun.sigma_px))
    return out, why


#: Share of a sun centroid's error common to frames whose sun lies on the same pixels [-]
#: (quantisation of the saturated core and bloom asymmetry repeat from frame to frame).
SUN_COMMON_FRACTION = 0.95
#: Distance of two frames' sun pixels over which their common centroid error decorrelates [px].
SUN_CORRELATION_PX = 1.0


def sun_observation_correlation(pixels_px) -> np.ndarray:
    """Correlation matrix of the sun-centroid errors of N frames (N, N) [-].

    ``rho_ij = SUN_COMMON_FRACTION * exp(-d_ij^2 / (2 SUN_CORRELATION_PX^2))`` off
    the diagonal, ``d_ij`` the distance of the two sun pixels [px]: two frames a
    minute apart (sun moved a fraction of a pixel) carry nearly the same
    centroid error, frames far apart independent ones. Gaussian kernel, so the
    matrix is positive definite.
    """
    p = np.asarray(pixels_px, float).reshape(-1, 2)
    d2 = np.sum((p[:, None, :] - p[None, :, :]) ** 2, axis=-1)
    rho = SUN_COMMON_FRACTION * np.exp(-d2 / (2.0 * SUN_CORRELATION_PX ** 2))
    np.fill_diagonal(rho, 1.0)
    return rho


def _fit_orientation(lens: Lens, prior_x, prior_c, obs):
    """Least-squares heading and tilt (and principal point, scale) from sun pixels with priors.

    Unknowns ``(cx, cy, f, heading, tilt_a, tilt_b)``; observations: each sun
    pixel (2 per frame, standard error ``sigma_px``) and the priors (circle fit
    for cx, cy, f; horizon or mounting accuracy for the tilt; none on the heading).
    The covariance is the inverse normal matrix of the whitened system (seed 001's
    adjustment). A frame whose residual exceeds 4 sigma disagrees with the others
    (a wrong candidate), and the sun is then rejected as a whole.
    """
    pix = np.array([o[0] for o in obs], float)
    sig_err = np.array([o[1] for o in obs], float)
    sig = np.array([o[4] if len(o) > 4 else o[1] for o in obs], float)  # the weights' sigma
    dirs = np.array([o[2] for o in obs], float)
    has_prior = np.diag(prior_c) > 0
    idx = np.nonzero(has_prior)[0]
    L = np.linalg.cholesky(np.linalg.inv(prior_c[np.ix_(idx, idx)]))

    def project(x):
        lz = lens.replace(cx=float(x[0]), cy=float(x[1]), f_px=float(x[2]))
        p, _ = lz.project(dirs @ _rotation(x))  # rows: R.T @ d
        return p

    # Frames a minute apart put the sun on nearly the same pixels: their centroid errors
    # (quantisation of the saturated core, bloom asymmetry) are common, not independent,
    # and must not be averaged down. Correlation between frames i, j: SUN_COMMON_FRACTION
    # * exp(-d_ij^2 / (2 SUN_CORRELATION_PX^2)), d_ij the distance of their sun pixels [px].
    Ls = np.linalg.cholesky(sun_observation_correlation(pix) * np.outer(sig, sig))

    def resid(x):
        d = project(x) - pix
        r_obs = np.linalg.solve(Ls, d).T.ravel()  # whitened u (all frames), then v
        r_pri = L.T @ (x[idx] - prior_x[idx])
        return np.concatenate([r_obs, r_pri])

    # Start: the heading that puts the first sun pixel at the SPA azimuth.
    x0 = prior_x.copy()
    cam0 = Camera(lens, mount_from_angles(0.0, x0[4], x0[5]))
    d_cam, _ = lens.unproject(pix[0])
    _, a_pix = zenith_azimuth_from_enu(cam0.mount.rotation @ d_cam)
    _, a_sun = zenith_azimuth_from_enu(dirs[0])
    x0[3] = math.degrees(float(a_sun - a_pix))
    sol = least_squares(resid, x0, method="lm", x_scale=np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0]))
    x = sol.x
    J = sol.jac
    N_inv = np.linalg.inv(J.T @ J)
    # Sandwich covariance N^-1 J^T S J N^-1 of the weighted adjustment: S is the covariance of the
    # whitened rows, the identity for the priors and, for the sun pixels (weighted by the blob
    # model's sigma), Ls^-1 Q Ls^-T with Q the error model's covariance (the quantisation of the
    # saturated core, same frame correlation); with equal sigmas it is the usual N^-1.
    n_f = len(obs)
    rho_f = sun_observation_correlation(pix)
    Ls_inv = np.linalg.inv(Ls)
    S_f = Ls_inv @ (rho_f * np.outer(sig_err, sig_err)) @ Ls_inv.T
    S = np.eye(J.shape[0])
    S[:n_f, :n_f] = S_f  # u rows of every frame, then v rows
    S[n_f:2 * n_f, n_f:2 * n_f] = S_f
    cov_x = N_inv @ (J.T @ S @ J) @ N_inv
    res_px = project(x) - pix
    z = np.hypot(*res_px.T) / sig  # per frame, unwhitened: a wrong candidate stands out alone
    if len(obs) > 1 and np.max(z) > 4.0:
        raise NoDetectionError(f"sun frames disagree (residuals {np.round(z, 1).tolist()} sigma): a candidate "
                               "is not the sun")

    def out(xx):
        hd, te, tn = angles_from_rotation(_rotation(xx))
        return np.array([xx[0], xx[1], xx[2], hd, te, tn])

    y = out(x)
    G = np.zeros((6, 6))
    for i in range(6):
        e = np.zeros(6)
        e[i] = 1e-4
        d = (out(x + e) - out(x - e)) / 2e-4
        d[3] = (((out(x + e)[3] - out(x - e)[3]) + 180.0) % 360.0 - 180.0) / 2e-4
        G[:, i] = d
    cov_y = G @ cov_x @ G.T
    x_out = x.copy()
    x_out[3] = y[3]
    # The sigma's budget: cov = N^-1 (sum_k J_k^T J_k) N^-1 over the observation groups k (sun pixels,
    # circle prior on cx, cy, f, tilt prior), each group's share of the heading and tilt variances.
    n_obs = 2 * len(obs)
    pri_names = np.array(["cx", "cy", "f_px", "heading_deg", "tilt_a", "tilt_b"])[idx]
    ring = np.isin(pri_names, ["cx", "cy", "f_px"])
    if np.any(prior_c[np.ix_([0, 1, 2], [4, 5])] != 0):  # correlated priors (horizon tilt): one group
        groups = {"sun": np.arange(n_obs), "circle_and_tilt_prior": n_obs + np.arange(len(idx))}
    else:
        groups = {"sun": np.arange(n_obs), "circle": n_obs + np.nonzero(ring)[0],
                  "tilt_prior": n_obs + np.nonzero(~ring)[0]}
    budget = {}
    for k, rows in groups.items():
        Jk = J[rows]
        ck = G @ N_inv @ (Jk.T @ S[np.ix_(rows, rows)] @ Jk) @ N_inv @ G.T
        budget[k] = {"heading_deg": float(math.sqrt(max(ck[3, 3], 0.0))),
                     "tilt_east_deg": float(math.sqrt(max(ck[4, 4], 0.0))),
                     "tilt_north_deg": float(math.sqrt(max(ck[5, 5], 0.0)))}
    return x_out, cov_y, res_px, {"sun_fit_max_sigma": float(np.max(z)), "sun_frames_used": len(obs),
                                  "sigma_budget": budget}


def _points_of(c: CircleFit) -> np.ndarray:
    """The edge points of a circle fit (u, v) [px]."""
    return c.points_px
