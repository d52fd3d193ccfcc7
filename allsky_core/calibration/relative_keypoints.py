"""The relative heading of a pair of stations from textured keypoints matched on a common sky plane.

A short baseline's cloud heights follow the two cameras' relative heading (at 100 m, 1-2 deg
move a base at 800 m by 20-40 %), and two sun headings give it only to their combined sigma.
The outline fit of :mod:`allsky_core.calibration.relative` measures a turn only across each
cloud's outline, and on a real sky with few clouds its matching (made with the turned camera)
has several self-consistent turns. Real cloud bases are textured: their keypoints fix the turn
in every direction, and a descriptor match does not depend on the turn it is made with.

:func:`heading_from_keypoints`:

1. Both images are reprojected through their calibrated cameras onto one north-up horizontal
   plane (gnomonic: map coordinates ``(east, north) / up`` of each ray, :func:`sky_plane_map`),
   cloud pixels only (less the circumsolar disc), inside ``max_zenith_deg``. There a horizontal
   cloud base looks the same from both stations up to a shift along the baseline (``B / h``), so
   SIFT descriptors match; a heading error turns B's map by the same angle, which SIFT tolerates.
2. SIFT keypoints (OpenCV) are matched with Lowe's ratio test, mutual best matches, and B's
   positions refined by Lucas-Kanade on the maps
   (:func:`~allsky_core.geometry.features.sift_matches`, ``refine_matches_lk``).
3. Each match gives two unit ENU rays; the turn of B about the vertical (``dof=1``) or its
   small rotation (``dof=3``: turn and relative tilt) that puts them into their epipolar planes
   with the known baseline is fitted robustly: an MSAC grid search over the turn
   (:func:`~allsky_core.calibration.relative.fit_turn`), then Gauss-Newton on the inliers. No
   cloud height enters: the constraint holds for every height.
4. B is turned by the fit and the maps and matches are made again (``rounds``), so the final
   matches are made between maps that agree up to the parallax.

Sigma (:attr:`PartnerHeading.sigma_turn_deg`). The least-squares error from the inliers'
scatter treats the matches as independent; keypoints of one cloud share its texture and the
error of its part of the camera model, so the inliers are also split into spatial blocks
and the delete-one-block jackknife of the turn gives a
second sigma that sees their correlation and the disagreement between parts of the sky (blocks:
the zenith cap inside 25 deg, and eight azimuth sectors in each of the rings 25-45 and 45-90 deg,
those with at least :data:`BLOCK_MIN_INLIERS` inliers; the others' inliers stay in every fit). The
larger of the two is scaled by the Student-t factor of the blocks' count (few blocks: a wider
sigma) and, with ``dof=1``, the turn's change when the relative tilt is freed (the 3-DOF fit)
is added in quadrature as the model's error. Fewer than :data:`MIN_INLIERS` inliers or
:data:`MIN_BLOCKS` blocks raise :class:`~allsky_core.errors.NoDetectionError`: clustered
matches do not make a heading.

The default, 3 DOF. Before the real pair was fitted the rule was: 3 DOF unless its median error
on the renders is over 1.5 times the 1-DOF fit's (real mounts are levelled to about a degree, and
a fit that cannot absorb a relative tilt puts it into the turn); on the renders below, 0.063 vs
0.067 deg. The default was first left at 1 DOF for its smaller largest error and full coverage
on the renders, and moved to 3 DOF, the rule's choice, once the real pair showed a relative tilt
of about 2.5 deg, which leaves the 1-DOF fit 60-104 inliers of 262-383 matches and a turn 2 deg
off the 3-DOF one (see the README).

Measured (``bench/bench_partner_heading.py --field N --fit keypoints``: 256 px, 16 spp, noisy
renders of a cumulus field, cloud fraction 0.35, bases 700-2000 m, over two stations 101 m apart
north-south; B started 3 deg and -2 deg off; A's camera exact). Textured surface clouds
(``--texture 0.3``, 6 fields x equisolid/equidistant, 24 cases): |error| median 0.063 deg
[0.038, 0.116], largest 0.26, truth within 1.96 sigma in 22 of 24, median sigma 0.115 (1 DOF:
0.067 [0.051, 0.099], 0.15, 24 of 24); volume clouds (3 fields, equisolid, 6 cases): 0.077 deg,
largest 0.19, 6 of 6 (1 DOF: 0.087, 0.14). The outline fit on the same renders: 0.042 and 0.054
deg (24 of 24, 6 of 6): as good or better where the tilts are exact. About 2-5 s CPU per heading.
On the geometry benchmark's three isolated cumulus (500 m baseline) it finds 6-13 matches and
refuses (16 of 16); the pipeline then uses the outline fit.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from allsky_core.calibration.relative import (
    PartnerHeading,
    _turned_calibration,
    _turned_camera,
    fit_turn,
    partner_heading_sigma,
)
from allsky_core.errors import InputError, NoDetectionError

#: Fewest epipolar inliers for a relative heading [-].
MIN_INLIERS = 30
#: Fewest spatial blocks of inliers (of at least :data:`BLOCK_MIN_INLIERS` each) [-].
MIN_BLOCKS = 3
#: Sky blocks of the jackknife: zenith rings [deg] (the inner one a single block, where a turn
#: moves a ray least) and azimuth sectors of the outer rings [-].
BLOCK_ZENITH_EDGES_DEG = (0.0, 25.0, 45.0, 90.0)
BLOCK_SECTORS = 8
#: Fewest inliers of a block [-].
BLOCK_MIN_INLIERS = 5
#: Accepted epipolar residual, in pixels of the partner's image at the match [px].
EPIPOLAR_THRESHOLD_PX = 2.0
#: Largest side of a plane map [px].
MAX_MAP_PX = 1400


def _plane_cell(camera, max_zenith_deg: float) -> tuple[float, int]:
    """Map cell (tan units per map pixel) and half-size [px]: one camera pixel at the zenith, capped."""
    half_extent = math.tan(math.radians(max_zenith_deg))
    cell = 1.0 / float(camera.lens.f_px)
    half = int(math.ceil(half_extent / cell))
    if 2 * half + 1 > MAX_MAP_PX:
        half = MAX_MAP_PX // 2
        cell = half_extent / half
    return cell, half


def _plane_rays(coords, cell: float, half: int) -> np.ndarray:
    """Unit ENU rays of map coordinates (column, row) [px] of a north-up plane map."""
    c = np.asarray(coords, float)
    x = (c[:, 0] - half) * cell
    y = (half - c[:, 1]) * cell
    d = np.stack([x, y, np.ones_like(x)], axis=1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def sky_plane_map(image, camera, cell: float, half: int, max_zenith_deg: float, mask=None):
    """An image reprojected onto the north-up horizontal plane ``up = 1`` through its camera.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
    camera : Camera
    cell : float
        Plane units (``tan`` of the zenith angle) per map pixel [-].
    half : int
        Half-size of the square map: its centre (the zenith) is pixel ``(half, half)`` [px].
    max_zenith_deg : float
        Rays further from the zenith are left out [deg].
    mask : ndarray of bool, optional
        Image pixels to keep (cloud pixels); nearest-neighbour reprojected.

    Returns
    -------
    map_image : ndarray of shape (2 half + 1, 2 half + 1[, 3])
    valid : ndarray of bool
        Map pixels that see the image inside ``max_zenith_deg`` (and inside ``mask``).
    """
    n = 2 * half + 1
    jj, ii = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    rays = _plane_rays(np.stack([jj.ravel(), ii.ravel()], axis=1), cell, half)
    pix, ok = camera.project(rays)
    ok = ok & (rays[:, 2] >= math.cos(math.radians(max_zenith_deg)))
    mu = np.where(ok, pix[:, 0], -1.0).reshape(n, n).astype(np.float32)
    mv = np.where(ok, pix[:, 1], -1.0).reshape(n, n).astype(np.float32)
    img = np.asarray(image)
    out = cv2.remap(img, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    valid = ok.reshape(n, n)
    if mask is not None:
        m = cv2.remap(np.asarray(mask, np.uint8), mu, mv, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                      borderValue=0)
        valid &= m > 0
    return out, valid


def fit_rotation(ra, rb, baseline_m, *, iterations: int = 8) -> tuple[np.ndarray, np.ndarray, float]:
    """Small rotation ``w`` of B's rays (``R(w) r_b``) that best satisfies the epipolar constraint.

    Gauss-Newton on the signed residuals of all given (inlier) matches.

    Returns
    -------
    omega_rad : ndarray of shape (3,)
        Rotation vector in ENU [rad]; B's heading changes by ``-degrees(omega[2])``.
    cov_rad2 : ndarray of shape (3, 3)
        Its covariance from the residual scale, matches independent [rad²].
    residual_rms_rad : float
    """
    from allsky_core.geometry.cloudbase_two import _rodrigues, _signed_residual

    ra = np.asarray(ra, float)
    rb = np.asarray(rb, float)
    bu = np.asarray(baseline_m, float) / np.linalg.norm(baseline_m)
    w = np.zeros(3)
    jac = e = None
    for _ in range(iterations):
        rbr = rb @ _rodrigues(w).T
        e = _signed_residual(ra, rbr, bu)
        nn = np.linalg.norm(np.cross(bu, rbr), axis=-1)
        jac = ((rbr @ bu)[:, None] * ra - np.sum(ra * rbr, axis=-1)[:, None] * bu) / nn[:, None]
        step, *_ = np.linalg.lstsq(jac, -e, rcond=None)
        w = w + step
        if np.linalg.norm(step) < 1e-10:
            break
    rbr = rb @ _rodrigues(w).T
    e = _signed_residual(ra, rbr, bu)
    dof = max(ra.shape[0] - 3, 1)
    s2 = float(e @ e) / dof
    try:
        cov = s2 * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.inf)
    return w, cov, float(np.sqrt(np.mean(e**2)))


def _turn_of(ra, rb, bu, dof: int) -> tuple[float, float, np.ndarray]:
    """Turn of B [deg], its least-squares sigma [deg] and the rotation vector [rad] from inlier rays."""
    if dof == 3:
        w, cov, _ = fit_rotation(ra, rb, bu)
        return -math.degrees(w[2]), math.degrees(math.sqrt(max(cov[2, 2], 0.0))), w
    t, s, _, _ = fit_turn(ra, rb, bu, np.inf, max_turn_deg=0.0, step_deg=1.0)
    return t, s, np.array([0.0, 0.0, -math.radians(t)])


def _blocks(rays) -> np.ndarray:
    """Sky block of each ray: :data:`BLOCK_ZENITH_EDGES_DEG` rings, the inner one whole, the others in
    :data:`BLOCK_SECTORS` azimuth sectors; -1 where a block holds fewer than :data:`BLOCK_MIN_INLIERS`."""
    r = np.asarray(rays, float)
    zen = np.degrees(np.arccos(np.clip(r[:, 2], -1.0, 1.0)))
    az = np.degrees(np.arctan2(r[:, 0], r[:, 1])) % 360.0
    ring = np.searchsorted(np.asarray(BLOCK_ZENITH_EDGES_DEG[1:-1]), zen, side="right")
    sector = np.where(ring == 0, 0, (az // (360.0 / BLOCK_SECTORS)).astype(int))
    key = ring * BLOCK_SECTORS + sector
    _, lab, counts = np.unique(key, return_inverse=True, return_counts=True)
    big = counts >= BLOCK_MIN_INLIERS
    remap = np.full(counts.size, -1)
    remap[big] = np.arange(int(big.sum()))
    return remap[lab]


def tilted_calibration(calibration, omega_rad, tilt_cov_deg2, source: str):
    """``calibration`` with its camera rotated by the horizontal part of ``omega_rad`` (``R(w) R``).

    Parameters
    ----------
    calibration : Calibration or Camera
    omega_rad : sequence of 3 floats
        A rotation vector in ENU (:func:`fit_rotation`); its vertical part is left out (the turn
        is applied with its own sigma) [rad].
    tilt_cov_deg2 : array_like of shape (2, 2)
        The new covariance of (tilt_east_deg, tilt_north_deg) [deg²].
    source : str
        Stored as ``tilt_source`` in the diagnostics.
    """
    from allsky_core.calibration.model import angles_from_rotation, mount_from_angles
    from allsky_core.calibration.result import Calibration
    from allsky_core.camera import Camera
    from allsky_core.geometry.cloudbase_two import _rodrigues

    cam = getattr(calibration, "camera", calibration)
    w = np.array([omega_rad[0], omega_rad[1], 0.0], float)
    h, te, tn = angles_from_rotation(_rodrigues(w) @ cam.mount.rotation)
    new_cam = Camera(cam.lens, mount_from_angles(h, te, tn))
    if not isinstance(calibration, Calibration):
        return new_cam
    names = list(calibration.parameter_names)
    params = np.array(calibration.parameters, float)
    cov = np.array(calibration.covariance, float)
    if "tilt_east_deg" in names and "tilt_north_deg" in names:
        j, k = names.index("tilt_east_deg"), names.index("tilt_north_deg")
        params[j], params[k] = te, tn
        if "heading_deg" in names:
            params[names.index("heading_deg")] = new_cam.mount.heading_deg
        for i in (j, k):
            cov[i, :] = 0.0
            cov[:, i] = 0.0
        cov[np.ix_([j, k], [j, k])] = np.asarray(tilt_cov_deg2, float)
    diag = dict(calibration.diagnostics or {})
    diag["tilt_source"] = source
    return dataclasses.replace(calibration, camera=new_cam, parameters=params, covariance=cov, diagnostics=diag)


@dataclasses.dataclass(frozen=True)
class _KeypointRound:
    start: float
    ra: np.ndarray
    rb: np.ndarray
    coords_a: np.ndarray
    thr: np.ndarray
    n_keypoints: tuple

    def record(self) -> dict:
        return {"start_deg": self.start, "n_matches": int(self.ra.shape[0]), "n_keypoints": list(self.n_keypoints)}


def heading_from_keypoints(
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
    max_zenith_deg: float = 70.0,
    max_turn_deg: float = 15.0,
    epipolar_threshold_px: float = EPIPOLAR_THRESHOLD_PX,
    dof: int = 3,
    rounds: int = 2,
    ratio: float = 0.8,
    cloud_only: bool = True,
    min_inliers: int = MIN_INLIERS,
    min_blocks: int = MIN_BLOCKS,
) -> PartnerHeading:
    """This station's heading relative to a partner's, from SIFT matches on a common sky plane.

    Parameters
    ----------
    image, partner_image : ndarray, shape (H, W, 3)
        Simultaneous sRGB images of this station (B) and of the partner (A) [DN].
    calibration, partner_calibration : Calibration or Camera
        B's calibration (its heading is the start; lens and tilt are kept) and A's.
    position, partner_position : mapping or sequence
        GPS positions (latitude_deg, longitude_deg, altitude_m) [deg, deg, m].
    mask, partner_mask : ndarray of bool, optional
        Where keypoints may lie; by default the cloud pixels (``segmentation``) inside
        ``max_zenith_deg``, less the circumsolar disc when ``utc`` is given.
    partner_heading_sigma_deg : float, optional
        1-sigma of A's heading, passed one to one to B's absolute heading (not to the turn)
        [deg]; by default from A's covariance (0 without one).
    max_turn_deg : float
        The turn is searched within +-this of B's starting heading [deg].
    epipolar_threshold_px : float
        Largest epipolar residual of an inlier [px of A's image].
    dof : {1, 3}
        3 (default): the turn and B's relative tilt (``relative_rotation_rad`` and
        ``sigma_relative_tilt_deg`` in the diagnostics; :func:`tilted_calibration` applies the
        tilt, the returned calibration is only turned); 1: the turn of B about the vertical
        alone, with the 3-DOF turn's change as a model error in its sigma.
    rounds : int
        Matching rounds; each after the first remaps B with the turn found so far [-].
    ratio : float
        Lowe's ratio [-].
    cloud_only : bool
        Keypoints on cloud pixels only (False: anywhere in the sky inside ``max_zenith_deg``).
    min_inliers, min_blocks : int
        Fewest epipolar inliers, and fewest spatial blocks of them [-].

    Returns
    -------
    PartnerHeading
        ``calibration`` B's, turned; ``turn_deg`` its change; ``sigma_turn_deg`` the turn's
        sigma (statistical and model, no partner part); diagnostics with the per-round
        matches, inliers, blocks, the parts of the sigma and, for ``dof=3``, the relative
        tilt [deg].

    Raises
    ------
    ImageShapeError
        An image does not match its calibration.
    DegenerateGeometryError
        The two positions coincide.
    NoDetectionError
        Too few keypoints, matches or epipolar inliers, or inliers in too few blocks.
    """
    from allsky_core.geometry import _common as gc
    from allsky_core.geometry.cloudbase_two import _angle_per_px, _rodrigues, _signed_residual
    from allsky_core.geometry.features import refine_matches_lk, sift_matches

    if dof not in (1, 3):
        raise InputError(f"dof: expected 1 (turn) or 3 (turn and tilt), got {dof!r}")
    if rounds < 1:
        raise InputError(f"rounds: expected at least 1, got {rounds!r}")
    (cam_b, cam_a), (ib, ia) = gc.check_views((image, partner_image), (calibration, partner_calibration),
                                              ("image", "partner_image"))
    b = gc.baseline_enu(partner_position, position)
    bu = b / np.linalg.norm(b)
    seg = gc.DEFAULT_SEGMENTATION if segmentation is None else segmentation
    if cloud_only:
        ma = gc.mask_or_segment(partner_mask, ia, cam_a, seg, max_zenith_deg, utc, partner_position,
                                sun_exclusion_deg)
        mb = gc.mask_or_segment(mask, ib, cam_b, seg, max_zenith_deg, utc, position, sun_exclusion_deg)
    else:
        ma = partner_mask if partner_mask is not None else gc.segmented_view(cam_a, max_zenith_deg, utc,
                                                                            partner_position, sun_exclusion_deg)
        mb = mask if mask is not None else gc.segmented_view(cam_b, max_zenith_deg, utc, position, sun_exclusion_deg)
    if partner_heading_sigma_deg is None:
        partner_heading_sigma_deg = partner_heading_sigma(partner_calibration)
    cell, half = _plane_cell(cam_a, max_zenith_deg)
    map_a, va = sky_plane_map(ia, cam_a, cell, half, max_zenith_deg, ma)
    upscale = 2.0 if 2 * half + 1 <= 800 else 1.0

    def match(turn_deg: float) -> _KeypointRound:
        cam_t = _turned_camera(cam_b, turn_deg)
        map_b, vb = sky_plane_map(ib, cam_t, cell, half, max_zenith_deg, mb)
        m = sift_matches(map_a, map_b, va, vb, ratio=ratio, upscale=upscale)
        m = refine_matches_lk(map_a, map_b, m)
        inside = (np.all(np.isfinite(m.pixels_b), axis=1))
        ra = _plane_rays(m.pixels_a[inside], cell, half)
        rb = _plane_rays(m.pixels_b[inside], cell, half)
        thr = epipolar_threshold_px * _angle_per_px(cam_a, ra)
        return _KeypointRound(float(turn_deg), ra, rb, m.pixels_a[inside], thr, tuple(m.n_keypoints))

    turn = 0.0
    hist = []
    fit = None
    for k in range(int(rounds)):
        rnd = match(turn)
        if rnd.ra.shape[0] < min_inliers:
            raise NoDetectionError(
                f"image/partner_image: {rnd.ra.shape[0]} SIFT matches on the sky plane "
                f"({rnd.n_keypoints[0]} and {rnd.n_keypoints[1]} keypoints); expected at least {min_inliers}")
        lim = max_turn_deg if k == 0 else min(max_turn_deg, 3.0)
        g, _, inl, _ = fit_turn(rnd.ra, rnd.rb, bu, rnd.thr, max_turn_deg=lim)
        # Gauss-Newton of the chosen model on the inliers, re-selecting the inliers with it.
        for _ in range(8):
            if inl.sum() < 4:
                break
            t_in, _, w = _turn_of(rnd.ra[inl], rnd.rb[inl], bu, dof)
            res_all = _signed_residual(rnd.ra, rnd.rb @ _rodrigues(w).T, bu)
            new = np.abs(np.arcsin(np.clip(res_all, -1, 1))) < rnd.thr
            g = t_in
            if np.array_equal(new, inl):
                break
            inl = new
        hist.append({**rnd.record(), "turn_deg": float(g), "n_inliers": int(inl.sum())})
        fit = (rnd, inl)
        turn = rnd.start + float(g)
        if abs(g) < 0.01:
            break
    rnd, inl = fit
    n_in = int(inl.sum())
    if n_in < min_inliers:
        raise NoDetectionError(
            f"image/partner_image: {n_in} epipolar inliers of {rnd.ra.shape[0]} SIFT matches; expected at least "
            f"{min_inliers} for a relative heading from {partner_name}")
    ra, rb = rnd.ra[inl], rnd.rb[inl]
    g, s_ls, w = _turn_of(ra, rb, bu, dof)
    lab = _blocks(ra)
    n_blocks = int(lab.max()) + 1
    if n_blocks < min_blocks:
        raise NoDetectionError(
            f"image/partner_image: the {n_in} epipolar inliers lie in {n_blocks} block(s) of the sky; expected at "
            f"least {min_blocks} for a relative heading from {partner_name} (clustered matches)")
    jk_fits = [_turn_of(ra[lab != j], rb[lab != j], bu, dof) for j in range(n_blocks)]
    jk = np.array([f[0] for f in jk_fits])
    sigma_jk = math.sqrt((n_blocks - 1) / n_blocks * float(np.sum((jk - jk.mean()) ** 2)))
    from scipy.stats import t as student_t

    t_factor = float(student_t.ppf(0.8413447, n_blocks - 1))
    sigma_stat = t_factor * max(s_ls, sigma_jk)
    w3, cov3, _ = fit_rotation(ra, rb, bu)
    g3 = -math.degrees(w3[2])
    sigma_model = abs(g3 - g) if dof == 1 else 0.0
    sigma_turn = math.hypot(sigma_stat, sigma_model)
    # B's relative tilt (the rotation's horizontal part, about east and north) and its sigma: least
    # squares or the blocks' jackknife, whichever is larger, times the same Student-t factor [deg].
    if dof == 3:
        jw = np.array([f[2][:2] for f in jk_fits])
        s_jk_w = np.sqrt((n_blocks - 1) / n_blocks * np.sum((jw - jw.mean(axis=0)) ** 2, axis=0))
        s_tilt = t_factor * np.maximum(np.sqrt(np.clip(np.diag(cov3)[:2], 0, None)), s_jk_w)
    else:
        s_tilt = np.full(2, np.nan)
    total = rnd.start + g
    sigma = math.hypot(sigma_turn, partner_heading_sigma_deg)
    source = (f"partner {partner_name} (keypoints on the sky plane, {n_in} epipolar inliers in {n_blocks} blocks, "
              f"turned {total:+.2f} +- {sigma_turn:.2f} deg, {dof} DOF)")
    new = _turned_calibration(calibration, total, sigma, source)
    heading = float(getattr(new, "camera", new).mount.heading_deg)
    diag = {"fit": "keypoints", "dof": dof, "rounds": hist, "n_inliers": n_in, "n_matches": int(rnd.ra.shape[0]),
            "n_blocks": n_blocks, "block_turns_deg": [float(x) for x in jk],
            "sigma_least_squares_deg": s_ls, "sigma_jackknife_deg": sigma_jk, "t_factor": t_factor,
            "sigma_statistical_deg": sigma_stat, "sigma_model_deg": sigma_model,
            "turn_3dof_deg": float(rnd.start + g3),
            "relative_rotation_rad": [float(w3[0]), float(w3[1]), float(w3[2])],
            "relative_tilt_deg": [float(math.degrees(w3[0])), float(math.degrees(w3[1]))],
            "sigma_relative_tilt_deg": [float(math.degrees(v)) for v in s_tilt] if dof == 3 else None,
            "converged": abs(hist[-1]["turn_deg"]) < 0.05 or (len(hist) == 1 and rounds == 1),
            "partner_heading_sigma_deg": partner_heading_sigma_deg, "map_px": 2 * half + 1,
            "map_cell": cell}
    return PartnerHeading(new, heading, total, sigma, sigma_turn, diag)
