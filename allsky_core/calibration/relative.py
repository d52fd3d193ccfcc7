"""A station's heading from a partner station's view of the same clouds.

The sun gives a camera its heading (:mod:`allsky_core.calibration.sun`); when a
cloud hides it, the fallback is the mount's compass reading (thesis section
3.1.1: +-1 deg), and a few degrees of heading error reach every triangulated
cloud (on the demo scene, a 3 deg compass error puts the two-camera cloud
positions 15 % of their range off). A second station that sees the sun has a
good heading, and both see the same clouds: their rays to any cloud point meet,
so each pair of corresponding rays and the baseline (from the GPS positions)
lie in one plane, the epipolar plane on the sphere. A wrong heading of B turns
B's rays about the vertical and out of those planes.

:func:`heading_from_partner` matches the two views on horizontal planes through
each cloud (:func:`allsky_core.geometry.cloudbase_two.rectified_matches`, the
sparse stereo's matcher: outline corners tracked by Lucas-Kanade on images
reprojected onto the plane), finds the turn of B about the vertical that puts
most matches back in their epipolar planes (a grid search over the turn, then
least squares on the inliers), turns B's camera by it and matches again with
the turned camera. Outline tracks measure only the part of a turn normal to
each outline, so one round recovers most of the turn but not all of it; the
rounds repeat until the turn is below ``tolerance_deg``. On real skies with few
clouds the turn left by a round jumps between branches as the matches change
with the camera, and the plain repetition alternates between two of them; the
search then keeps the root in a bracket (:func:`_solve`) and the jump across it
enters the sigma, as does the spread of solutions from several starts.

Measured (``bench/bench_partner_heading.py``: the geometry benchmark's 256 px, 16 spp noisy
renders of the default cumulus, 10 cloud sets of three, four projections; B's heading started
3 deg and -2 deg off; A's camera exact, so the figures are the step's own): |error| median
0.097 deg [0.073, 0.122] and largest 0.49 deg on surface clouds, 0.129 deg [0.112, 0.150] and
0.48 deg on volume clouds; no failure in 160 cases; the truth within 1.96 sigma in 78 of 80 and
80 of 80 cases (median sigma 0.20 and 0.25 deg). On the undercut clouds (``base_rounding`` 1):
0.089 and 0.094 deg, 160 of 160 within 1.96 sigma. About 1-2 s per heading on two cores. On
the demo scene (512 px; B mounted 3 deg turned, its sun behind a cloud) B reads 2.87 deg,
0.13 deg off, where the compass gave 0 deg. With few clouds the per-cloud turns disagree and
the sigma grows with them (``test_pair``, two clouds at 192 px: 0.46 deg off, sigma 0.53).

On the real WAHRSIS pair (``bench/bench_real_pair.py --partner``: two clouds with inliers, starts
-4, 0 and +4 deg from the sun headings) the relative heading is 16.2 +- 0.8, 14.5 +- 2.1 and
20.0 +- 3.3 deg on the low, med and high exposures of the 8x downscaled copies (a single search:
16.5 +- 0.6, 14.4 +- 0.8 and 17.0 +- 0.5 deg, the last alternating +-3.8 deg, 2.8 sigma apart);
binned by 3, each start on the low exposure converges to its own turn (24.8 +- 5.6 deg).

Where both stations see the sun, their relative heading now comes first from textured keypoints
matched on a common sky plane (:mod:`allsky_core.calibration.relative_keypoints`, 3 DOF: turn and
relative tilt), whose descriptor matches do not depend on the turn they are made with; this outline
fit is the fallback where keypoints are too few or clustered
(:func:`allsky_core.pipeline.calibrate.run_pair_heading`). On the real pair's downscaled copies
the keypoint fit reads 19.2-19.3 deg +- 0.12-0.20 on all three exposures (see the README).

The tilt stays the horizon's: the whole camera (tilt included, which the
horizon measured in the image's axes) is turned about the vertical, as a
compass heading is applied (:func:`allsky_core.calibration.auto.auto_calibrate`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from allsky_core.calibration.model import (
    angles_from_rotation,
    mount_from_angles,
    rotate_about_vertical,
    rotate_tilt_covariance,
    tilt_vector_from_mount,
)
from allsky_core.camera import Camera
from allsky_core.errors import InputError, NoDetectionError

#: Fewest epipolar inliers for a heading [-].
MIN_MATCHES = 20

#: Fewest cloud regions with inliers for a heading [-]. The inliers of one cloud's outline
#: constrain the turn only across that outline.
MIN_CLOUDS = 2

#: Accepted epipolar residual, in pixels of the partner's image at the match [px].
EPIPOLAR_THRESHOLD_PX = 2.0

#: Grid step of the first search of the turn [deg].
SEARCH_STEP_DEG = 0.05


def _turned_residual(ra, rb, bu, angles_deg):
    """Signed epipolar residuals [rad] of B's rays turned by each of ``angles_deg``: shape (K, N)."""
    angles = np.radians(np.atleast_1d(np.asarray(angles_deg, float)))[:, None]
    c, s = np.cos(angles), np.sin(angles)
    x = c * rb[:, 0] + s * rb[:, 1]
    y = -s * rb[:, 0] + c * rb[:, 1]
    z = np.broadcast_to(rb[:, 2], x.shape)
    # n = bu x r_b (normal of the epipolar plane), residual = asin(r_a . n / |n|)
    nx = bu[1] * z - bu[2] * y
    ny = bu[2] * x - bu[0] * z
    nz = bu[0] * y - bu[1] * x
    nn = np.sqrt(nx * nx + ny * ny + nz * nz)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.arcsin(np.clip((ra[:, 0] * nx + ra[:, 1] * ny + ra[:, 2] * nz) / nn, -1.0, 1.0))


def fit_turn(rays_a, rays_b, baseline_m, threshold_rad, *, max_turn_deg: float = 10.0,
             step_deg: float = SEARCH_STEP_DEG) -> tuple[float, float, np.ndarray, np.ndarray]:
    """The turn of B's rays about the vertical that best satisfies the spherical epipolar constraint.

    Parameters
    ----------
    rays_a, rays_b : array_like of shape (N, 3)
        Matched unit ENU directions from station A and from station B [-].
    baseline_m : array_like of shape (3,)
        A to B [m].
    threshold_rad : float or array_like of shape (N,)
        Largest epipolar residual of an inlier [rad].
    max_turn_deg : float
        The search covers turns within +-this [deg].
    step_deg : float
        Grid step of the search [deg].

    Returns
    -------
    turn_deg : float
        Add to B's azimuths (and heading) [deg].
    sigma_deg : float
        Its standard error from the least squares on the inliers (residual scale times
        ``(J^T J)^-1/2``), each match taken as independent [deg].
    inliers : ndarray of bool, shape (N,)
    residual_rad : ndarray of shape (N,)
        Signed residuals after the turn [rad].
    """
    ra = np.asarray(rays_a, float)
    rb = np.asarray(rays_b, float)
    b = np.asarray(baseline_m, float)
    bu = b / np.linalg.norm(b)
    thr = np.broadcast_to(np.asarray(threshold_rad, float), (ra.shape[0],))
    grid = np.arange(-max_turn_deg, max_turn_deg + 0.5 * step_deg, step_deg)
    res = np.abs(_turned_residual(ra, rb, bu, grid))
    # MSAC: the smallest sum of squared residuals over their thresholds, each capped at 1 (an outlier).
    cost = np.sum(np.minimum(res / thr, 1.0) ** 2, axis=1)
    turn = float(grid[int(np.argmin(cost))])
    inl = np.abs(_turned_residual(ra, rb, bu, turn)[0]) < thr
    sigma = math.inf
    for _ in range(5):
        if inl.sum() < 2:
            break
        # Gauss-Newton on the inliers, derivative by central differences (the residual is smooth).
        h = 1e-3
        e = _turned_residual(ra[inl], rb[inl], bu, [turn, turn - h, turn + h])
        jac = (e[2] - e[1]) / (2 * h)
        jj = float(jac @ jac)
        if jj <= 0:
            break
        step = -float(jac @ e[0]) / jj
        turn += step
        e0 = _turned_residual(ra[inl], rb[inl], bu, turn)[0]
        dof = max(int(inl.sum()) - 1, 1)
        sigma = math.sqrt(float(e0 @ e0) / dof / jj)
        new = np.abs(_turned_residual(ra, rb, bu, turn)[0]) < thr
        if abs(step) < 1e-4 and np.array_equal(new, inl):
            break
        inl = new
    return turn, sigma, inl, _turned_residual(ra, rb, bu, turn)[0]


@dataclasses.dataclass(frozen=True)
class _Round:
    """One round of :func:`heading_from_partner`: matches with B turned by ``start`` and the turn left."""

    start: float
    turn: float
    sigma_ls: float
    inl: np.ndarray
    res: np.ndarray
    ra: np.ndarray
    rb: np.ndarray
    cloud: np.ndarray
    thr: np.ndarray

    def record(self) -> dict:
        return {"start_deg": self.start, "turn_deg": self.turn, "n_matches": int(self.ra.shape[0]),
                "n_inliers": int(self.inl.sum())}


#: The search for the turn stops when its bracket is narrower than this [deg].
BRACKET_TOLERANCE_DEG = 0.1


def _solve(evaluate, start_deg: float, tolerance_deg: float, max_rounds: int) -> dict:
    """The turn T at which matching with B turned by T leaves no turn: ``g(T) = 0``, ``g = evaluate(T).turn``.

    The matches depend on the camera they are made with, so ``g`` is not smooth: on renders it is
    about ``c (T* - T)`` with ``c`` a little under 1 (outline tracks measure part of a turn) and the
    plain fixed-point step ``T + g(T)`` converges; on real skies a few clouds' outlines give ``g``
    several branches, and the plain step alternates between two of them (the WAHRSIS pair: +-3.8
    deg, round after round). Here the plain step is taken until two rounds' turns have opposite
    signs; from then on the root is kept in that bracket and found by regula falsi with the step
    held within the middle half of the bracket (so it shrinks by at least a quarter a round, a
    bisection's guarantee). Where ``g`` jumps across the root there is no fixed point: the two
    sides' implied solutions ``T + g(T)`` differ, and half their difference is the fixed point's
    own error (``sigma_fixed_point_deg``), zero where ``g`` is continuous with slope -1.

    Returns
    -------
    dict
        ``turn_deg``, ``sigma_fixed_point_deg``, ``converged`` (the turn left, or the bracket, below
        its tolerance), ``start_deg``, ``rounds`` (records), ``round`` (the round whose matches give
        the statistics: the one with the smallest turn left); with a bracket, ``bracket_deg`` and
        ``jump`` (the two sides disagree by more than :data:`BRACKET_TOLERANCE_DEG`: no fixed point).
    """
    t = float(start_deg)
    lo = hi = None  # the latest rounds with g > 0 (root above their T) and g < 0 (root below)
    hist = []
    for _ in range(int(max_rounds)):
        ev = evaluate(t)
        hist.append(ev)
        if abs(ev.turn) < tolerance_deg:
            return {"turn_deg": ev.start + ev.turn, "sigma_fixed_point_deg": abs(ev.turn), "converged": True,
                    "start_deg": float(start_deg), "rounds": [h.record() for h in hist], "round": ev}
        if ev.turn > 0:
            lo = ev
        else:
            hi = ev
        if lo is not None and hi is not None and lo.start < hi.start:
            width = hi.start - lo.start
            if width < BRACKET_TOLERANCE_DEG:
                break
            frac = lo.turn / (lo.turn - hi.turn)
            t = lo.start + min(max(frac, 0.25), 0.75) * width
        else:
            t = t + ev.turn
    recs = [h.record() for h in hist]
    if lo is not None and hi is not None and lo.start < hi.start:
        width = hi.start - lo.start
        frac = lo.turn / (lo.turn - hi.turn)
        implied = (lo.start + lo.turn, hi.start + hi.turn)
        ev = lo if abs(lo.turn) <= abs(hi.turn) else hi
        sfp = 0.5 * abs(implied[0] - implied[1])
        return {"turn_deg": lo.start + frac * width, "sigma_fixed_point_deg": sfp,
                "converged": width < BRACKET_TOLERANCE_DEG, "start_deg": float(start_deg), "rounds": recs,
                "round": ev, "bracket_deg": [lo.start, hi.start], "jump": sfp > BRACKET_TOLERANCE_DEG}
    ev = hist[-1]
    return {"turn_deg": ev.start + ev.turn, "sigma_fixed_point_deg": abs(ev.turn), "converged": False,
            "start_deg": float(start_deg), "rounds": recs, "round": ev}


@dataclasses.dataclass(frozen=True)
class PartnerHeading:
    """Result of :func:`heading_from_partner`.

    Attributes
    ----------
    calibration : Calibration or Camera
        The input calibration with the camera turned about the vertical, its heading's
        covariance replaced (a Calibration), ``heading_source`` in its diagnostics.
    heading_deg : float
        The new heading [deg].
    turn_deg : float
        Its change from the input heading [deg].
    sigma_deg : float
        1-sigma of the new heading: the turn's (:attr:`sigma_turn_deg`) and the partner's
        heading sigma, in quadrature [deg].
    sigma_turn_deg : float
        1-sigma of the turn alone, statistical and model error: per start, the larger of the
        least-squares error (inflated for correlated matches along an outline,
        :data:`MATCHES_PER_INDEPENDENT`) and the clouds' weighted mean's error (scaled by their
        Birge ratio when the per-cloud turns scatter more than their own sigmas), in quadrature
        with the fixed point's own error (where the matching's turn jumps across its root, see
        :func:`_solve`); over several starts, the mixture's: the mean of those variances plus
        the variance of the starts' turns [deg].
    diagnostics : dict
        Matches and inliers per round, the per-cloud turns, the rounds' turns; ``converged``,
        ``sigma_statistical_deg``, ``sigma_fixed_point_deg``, ``sigma_starts_deg`` (the parts of
        :attr:`sigma_turn_deg`) and ``starts`` (each start's solution).
    """

    calibration: object
    heading_deg: float
    turn_deg: float
    sigma_deg: float
    sigma_turn_deg: float
    diagnostics: dict


#: Matches along one outline are not independent (neighbouring corners share pixels and the
#: outline's own error): the least-squares sigma is multiplied by sqrt of this many matches
#: per independent one [-].
MATCHES_PER_INDEPENDENT = 10


def _turned_camera(camera: Camera, turn_deg: float) -> Camera:
    """``camera`` turned about the vertical by ``turn_deg`` (azimuths grow by it)."""
    return Camera(camera.lens, mount_from_angles(*angles_from_rotation(rotate_about_vertical(camera.mount.rotation,
                                                                                             turn_deg))))


def _turned_calibration(calibration, turn_deg: float, sigma_deg: float, source: str):
    """``calibration`` turned about the vertical, with the heading's sigma and its source."""
    from allsky_core.calibration.result import Calibration

    new_cam = _turned_camera(getattr(calibration, "camera", calibration), turn_deg)
    mount = new_cam.mount
    if not isinstance(calibration, Calibration):
        return new_cam
    names = list(calibration.parameter_names)
    params = np.array(calibration.parameters, float)
    cov = np.array(calibration.covariance, float)
    if "heading_deg" in names:
        i = names.index("heading_deg")
        params[i] = mount.heading_deg
        cov[i, :] = 0.0
        cov[:, i] = 0.0
        cov[i, i] = sigma_deg ** 2
        # The tilt vector in ENU turns with the camera.
        if "tilt_east_deg" in names and "tilt_north_deg" in names:
            j, k = names.index("tilt_east_deg"), names.index("tilt_north_deg")
            params[j], params[k] = tilt_vector_from_mount(mount)
            sub = cov[np.ix_([j, k], [j, k])]
            if np.all(np.isfinite(sub)):
                cov[np.ix_([j, k], [j, k])] = rotate_tilt_covariance(sub, turn_deg)
    diag = dict(calibration.diagnostics or {})
    diag["heading_source"] = source
    return dataclasses.replace(calibration, camera=new_cam, parameters=params, covariance=cov, diagnostics=diag)


#: Tilt step of the turn's numerical derivative with respect to a station's tilt [deg].
TILT_STEP_DEG = 0.5


def _tilted(rays, east_deg: float, north_deg: float) -> np.ndarray:
    """ENU rays of a camera whose axis is tilted further by (east, north) [deg] (small angles)."""
    e, n = math.radians(east_deg), math.radians(north_deg)
    ry = np.array([[math.cos(e), 0.0, math.sin(e)], [0.0, 1.0, 0.0], [-math.sin(e), 0.0, math.cos(e)]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(n), math.sin(n)], [0.0, -math.sin(n), math.cos(n)]])
    return np.asarray(rays, float) @ (rx @ ry).T


def tilt_covariance(calibration) -> np.ndarray | None:
    """(tilt_east_deg, tilt_north_deg) covariance of a calibration (2, 2) [deg^2]; None without one."""
    try:
        names = list(calibration.parameter_names)
        j, k = names.index("tilt_east_deg"), names.index("tilt_north_deg")
        sub = np.asarray(calibration.covariance, float)[np.ix_([j, k], [j, k])]
    except Exception:  # noqa: BLE001 - a plain Camera, or no tilt in the covariance
        return None
    return sub if np.all(np.isfinite(sub)) else None


def turn_tilt_sigma(rays_a, rays_b, baseline_m, threshold_rad, tilt_cov_a=None, tilt_cov_b=None) -> float:
    """1-sigma of a fitted turn from the two stations' tilt uncertainties [deg].

    The epipolar fit holds both cameras' tilts fixed; a tilt error turns the rays out of their
    epipolar planes as a turn does, and the fit takes part of it for one. The turn's derivative
    with respect to each station's tilt (east, north) is taken numerically, refitting the turn on
    the same matched rays tilted by +-:data:`TILT_STEP_DEG`, and propagated through the tilt
    covariance (a FOV <= 180 deg lens: the level prior's 1.22 deg; a horizon's tenths otherwise).
    """
    ra, rb = np.asarray(rays_a, float), np.asarray(rays_b, float)
    var = 0.0
    for which, cov in (("a", tilt_cov_a), ("b", tilt_cov_b)):
        if cov is None:
            continue
        jac = np.zeros(2)
        for i in range(2):
            turns = []
            for sign in (1.0, -1.0):
                d = np.zeros(2)
                d[i] = sign * TILT_STEP_DEG
                ta, tb = (_tilted(ra, *d), rb) if which == "a" else (ra, _tilted(rb, *d))
                turns.append(fit_turn(ta, tb, baseline_m, threshold_rad, max_turn_deg=2.0, step_deg=0.01)[0])
            jac[i] = (turns[0] - turns[1]) / (2.0 * TILT_STEP_DEG)
        var += float(jac @ np.asarray(cov, float) @ jac)
    return math.sqrt(max(var, 0.0))


def partner_heading_sigma(partner_calibration) -> float:
    """The partner's own heading sigma, passed on to the turned heading; 0 for a plain Camera or
    a calibration without a finite heading sigma [deg]."""
    try:
        s = float(partner_calibration.sigma("heading_deg"))
    except Exception:  # noqa: BLE001 - a plain Camera, or no heading in the covariance
        return 0.0
    return s if math.isfinite(s) else 0.0


def heading_from_partner(
    image,
    calibration,
    partner_image,
    partner_calibration,
    position,
    partner_position,
    *,
    mask=None,
    partner_mask=None,
    segmentation: str | None = None,
    utc=None,
    sun_exclusion_deg: float = 20.0,
    partner_heading_sigma_deg: float | None = None,
    partner_name: str = "partner",
    max_zenith_deg: float = 80.0,
    max_turn_deg: float = 10.0,
    epipolar_threshold_px: float = EPIPOLAR_THRESHOLD_PX,
    tolerance_deg: float = 0.02,
    max_rounds: int = 10,
    starts_deg=(0.0,),
    min_matches: int = MIN_MATCHES,
    min_clouds: int = MIN_CLOUDS,
    min_pixels: int = 20,
) -> PartnerHeading:
    """A station's heading from simultaneous images of the same clouds by a partner station.

    Parameters
    ----------
    image, partner_image : ndarray, shape (H, W, 3)
        Simultaneous sRGB images of this station and of the partner [DN].
    calibration : Calibration or Camera
        This station's calibration; its heading is the starting point (a compass reading)
        and its lens and tilt are kept.
    partner_calibration : Calibration or Camera
        The partner's, with a trusted heading (from the sun).
    position, partner_position : mapping or sequence
        GPS positions (latitude_deg, longitude_deg, altitude_m) [deg, deg, m].
    mask, partner_mask : ndarray of bool, optional
        Cloud pixels; by default segmented (``segmentation``, the geometry estimators'
        default when None) inside ``max_zenith_deg``, less the circumsolar disc when
        ``utc`` is given. This station's is segmented once, with the starting camera: its
        disc (and a camera-aware segmentation's sun angles) are off by the heading error.
    partner_heading_sigma_deg : float, optional
        1-sigma of the partner's heading [deg]; by default from its covariance (0 when it
        has none). Its error passes to this station's heading one to one.
    partner_name : str
        Named in ``heading_source``.
    max_turn_deg : float
        Largest turn searched [deg]; a heading further off than this is not recovered.
    epipolar_threshold_px : float
        Largest epipolar residual of an inlier [px of the partner's image].
    tolerance_deg : float
        Stop when a round's turn is below this [deg].
    max_rounds : int
        Most rounds of matching and fitting, per start [-].
    starts_deg : sequence of float
        Turns of the input heading to start the search from [deg]. Where a few clouds give the
        matching several self-consistent turns, starts a few degrees apart find different ones;
        the result is then their mean and its sigma includes their spread (see Returns).
    min_matches, min_clouds : int
        Fewest epipolar inliers and fewest clouds with inliers, in the last round [-].

    Returns
    -------
    PartnerHeading

    Raises
    ------
    ImageShapeError
        An image does not match its calibration.
    DegenerateGeometryError
        The two positions coincide (zero baseline).
    NoDetectionError
        No cloud both stations see, or too few matches in their epipolar planes.
    """
    from allsky_core.geometry import _common as gc
    from allsky_core.geometry.cloudbase_two import _angle_per_px, rectified_matches

    if max_rounds < 1:
        raise InputError(f"max_rounds: expected at least 1, got {max_rounds!r}")
    (cam_b, cam_a), (ib, ia) = gc.check_views((image, partner_image), (calibration, partner_calibration),
                                              ("image", "partner_image"))
    b = gc.baseline_enu(partner_position, position)
    seg = gc.DEFAULT_SEGMENTATION if segmentation is None else segmentation
    ma = gc.mask_or_segment(partner_mask, ia, cam_a, seg, max_zenith_deg, utc, partner_position, sun_exclusion_deg)
    mb = gc.mask_or_segment(mask, ib, cam_b, seg, max_zenith_deg, utc, position, sun_exclusion_deg)
    labels, n_clouds = gc.label_clouds_or_raise(ma, min_pixels, "partner_image")
    if partner_heading_sigma_deg is None:
        partner_heading_sigma_deg = partner_heading_sigma(partner_calibration)
    cz = math.cos(math.radians(max_zenith_deg))

    def evaluate(turn_deg):
        """Match with B's camera turned by ``turn_deg`` and fit the remaining turn of its rays."""
        rm = rectified_matches(ia, ib, cam_a, _turned_camera(cam_b, turn_deg), b, labels, mb)
        ok = (rm.rays_a[:, 2] > cz) & (rm.rays_b[:, 2] > cz)
        ra, rb, cloud = rm.rays_a[ok], rm.rays_b[ok], rm.cloud[ok]
        if ra.shape[0] < min_matches:
            raise NoDetectionError(
                f"image/partner_image: {ra.shape[0]} matches inside {max_zenith_deg:g} deg zenith on "
                f"{n_clouds} cloud(s); expected at least {min_matches} for a heading")
        thr = epipolar_threshold_px * _angle_per_px(cam_a, ra)
        g, s_ls, inl, res = fit_turn(ra, rb, b, thr, max_turn_deg=max_turn_deg)
        return _Round(float(turn_deg), g, s_ls, inl, res, ra, rb, cloud, thr)

    solutions = []
    for s0 in starts_deg:
        try:
            solutions.append(_solve(evaluate, float(s0), tolerance_deg, max_rounds))
        except NoDetectionError:
            if len(starts_deg) == 1:
                raise
    if not solutions:
        raise NoDetectionError(f"image/partner_image: too few matches from every start {list(starts_deg)} deg")
    fits = []
    for sol in solutions:
        ev = sol["round"]
        # The chosen round's inliers, turned by its own fitted turn, give the spread between clouds.
        rb_final = rotate_about_vertical(ev.rb.T, ev.turn).T
        per_cloud, sig_cloud = {}, {}
        for k in np.unique(ev.cloud[ev.inl]):
            sel = ev.inl & (ev.cloud == k)
            if sel.sum() >= 3:
                t_k, s_k, _, _ = fit_turn(ev.ra[sel], rb_final[sel], b, ev.thr[sel], max_turn_deg=2.0, step_deg=0.01)
                if math.isfinite(s_k) and s_k > 0:
                    per_cloud[int(k)], sig_cloud[int(k)] = t_k, s_k * math.sqrt(MATCHES_PER_INDEPENDENT)
        n_in = int(ev.inl.sum())
        if n_in < min_matches or len(per_cloud) < min_clouds:
            continue
        # Each cloud's turn with its own (inflated) sigma: their weighted scatter (the Birge ratio)
        # scales the combined sigma up when the clouds disagree by more than their sigmas say.
        t = np.asarray(list(per_cloud.values()), float)
        w = 1.0 / np.asarray(list(sig_cloud.values()), float) ** 2
        mean = float(np.sum(w * t) / np.sum(w))
        birge = math.sqrt(max(1.0, float(np.sum(w * (t - mean) ** 2)) / (t.size - 1)))
        sigma_between = birge / math.sqrt(float(np.sum(w)))
        sigma_stat = max(ev.sigma_ls * math.sqrt(MATCHES_PER_INDEPENDENT), sigma_between)
        sigma_tilt = turn_tilt_sigma(ev.ra[ev.inl], rb_final[ev.inl], b, ev.thr[ev.inl],
                                     tilt_covariance(partner_calibration), tilt_covariance(calibration))
        fits.append({**sol, "n_inliers": n_in, "per_cloud_turn_deg": per_cloud, "per_cloud_sigma_deg": sig_cloud,
                     "sigma_least_squares_deg": ev.sigma_ls, "sigma_between_clouds_deg": sigma_between,
                     "birge_ratio": birge, "sigma_stat_deg": sigma_stat, "sigma_tilt_deg": sigma_tilt,
                     "residual_rms_rad": float(np.sqrt(np.mean(ev.res[ev.inl] ** 2)))})
    if not fits:
        best = max(solutions, key=lambda x: int(x["round"].inl.sum()))
        raise NoDetectionError(
            f"image/partner_image: {int(best['round'].inl.sum())} epipolar inliers; expected at least {min_matches} "
            f"on {min_clouds} clouds for a heading from {partner_name}")
    # The starts' solutions as a mixture of equally likely answers: its mean, and its variance (each
    # solution's own, statistical and fixed-point, plus their spread: the law of total variance).
    tt = np.array([f["turn_deg"] for f in fits])
    var_own = np.array([f["sigma_stat_deg"] ** 2 + f["sigma_fixed_point_deg"] ** 2 + f["sigma_tilt_deg"] ** 2
                        for f in fits])
    total = float(np.mean(tt))
    spread = float(np.sqrt(np.mean((tt - total) ** 2)))
    sigma_turn = float(math.sqrt(float(np.mean(var_own)) + spread ** 2))
    sigma = math.hypot(sigma_turn, partner_heading_sigma_deg)
    main = min(fits, key=lambda f: abs(f["turn_deg"] - total))
    n_in = main["n_inliers"]
    n_rounds = sum(len(f["rounds"]) for f in fits)
    converged = all(f["converged"] for f in fits)
    source = (f"partner {partner_name} (epipolar fit, {n_in} matches on {len(main['per_cloud_turn_deg'])} clouds, "
              f"turned {total:+.2f} deg in {n_rounds} rounds from {len(fits)} start(s)"
              + ("" if converged else "; not converged")
              + ("; the matching's turn jumps across its root" if any(f.get("jump", False) for f in fits) else "")
              + ")")
    new = _turned_calibration(calibration, total, sigma, source)
    heading = float(getattr(new, "camera", new).mount.heading_deg)
    diag = {"rounds": main["rounds"], "per_cloud_turn_deg": main["per_cloud_turn_deg"], "n_inliers": n_in,
            "per_cloud_sigma_deg": main["per_cloud_sigma_deg"],
            "sigma_least_squares_deg": main["sigma_least_squares_deg"],
            "sigma_between_clouds_deg": main["sigma_between_clouds_deg"], "birge_ratio": main["birge_ratio"],
            "sigma_statistical_deg": float(math.sqrt(float(np.mean([f["sigma_stat_deg"] ** 2 for f in fits])))),
            "sigma_fixed_point_deg": float(math.sqrt(float(np.mean([f["sigma_fixed_point_deg"] ** 2 for f in fits])))),
            "sigma_tilt_deg": float(math.sqrt(float(np.mean([f["sigma_tilt_deg"] ** 2 for f in fits])))),
            "sigma_starts_deg": spread, "converged": converged, "jump": any(f.get("jump", False) for f in fits),
            "starts": [{"start_deg": f["start_deg"], "turn_deg": f["turn_deg"], "sigma_stat_deg": f["sigma_stat_deg"],
                        "sigma_fixed_point_deg": f["sigma_fixed_point_deg"], "converged": f["converged"],
                        "jump": f.get("jump", False),
                        "n_inliers": f["n_inliers"], "rounds": f["rounds"]} for f in fits],
            "partner_heading_sigma_deg": partner_heading_sigma_deg,
            "residual_rms_rad": main["residual_rms_rad"]}
    return PartnerHeading(new, heading, total, sigma, sigma_turn, diag)
