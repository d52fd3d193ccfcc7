"""Planning a two-camera deployment: predicted cloud-base and position σ over the sky, and a baseline.

For a lens (projection, field of view, image size), a pixel (matching) σ and
mounting accuracies (heading, tilt per component), the two-camera chain of
:mod:`allsky_core.uncertainty.chain` gives, for every cloud point on a grid
at a given cloud-base height, the first-order σ of the base and of the
horizontal position. Station A is at the ENU origin, B at ``(baseline, 0, 0)``
(east); the grid is centred on the midpoint and covers the sky within
``max_zenith_deg`` of the midpoint's zenith (the *region*). A point is
*measured* only if it is within ``max_zenith_deg`` of both cameras' zenith
(the part of the image the estimators use); elsewhere in the region its
uncertainty counts as infinite.

The recommended baseline minimises, over the cloud-base range, the worst
(largest) median relative base σ ``σ_base / base`` over the region. Because
unmeasured points count as infinite, a baseline whose overlap covers less
than half the region cannot win: long baselines improve the intersection
angle but shrink the common sky. The model does not know that matching gets
harder as the two views differ (the pixel σ is the same everywhere).

References
----------
Thesis (seed 000), section 1.4 and 3.1 (choice of the 0.5 km separation;
"the optimal distance between cameras in an array" left open).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from allsky_core.camera import Camera
from allsky_core.errors import BelowHorizonError, InputError
from allsky_core.lens import Lens
from allsky_core.uncertainty import chain as ch
from allsky_core.uncertainty.intervals import check_sigma

__all__ = ["PlanSpec", "SkyMap", "predict_map", "predict_points", "recommend_baseline", "BaselineChoice",
           "FIRST_ORDER_LIMIT"]

#: Predicted relative base σ above which the base (∝ 1/parallax) is strongly skewed and heavy-tailed:
#: the first-order σ falls below the Monte Carlo sample σ (bench/uncertainty_montecarlo.py, lens-comparison
#: set-up at ~30 %: ratio 0.37-0.87, the sample σ itself unstable) though it stays within +4..+12 % of the
#: robust spread, and the Gaussian ±1.96 σ covers only 88-90 %. ``propagation="auto"`` of
#: ``chain.stereo_uncertainty`` and ``estimates.stereo_cloud_uncertain`` samples such points (from 10 %:
#: :data:`chain.SAMPLED_ABOVE_REL_SIGMA`): robust σ, percentile interval, coverage 94-95 %.
FIRST_ORDER_LIMIT = 0.2


@dataclasses.dataclass(frozen=True)
class PlanSpec:
    """What a campaign knows before deployment.

    Parameters
    ----------
    projection : str
        Lens projection (a fisheye family or ``rectilinear``).
    fov_deg : float
        Full field of view [deg].
    size_px : int
        Image width = height; the image circle fills it [px].
    pixel_sigma_px : float
        Matching accuracy per pixel coordinate, 1σ, > 0 [px].
    heading_sigma_deg : float
        Heading accuracy of each camera, 1σ, > 0 [deg].
    tilt_sigma_deg : float
        Levelling accuracy per tilt component (east, north), 1σ, > 0 [deg].
    base_min_m, base_max_m : float
        Range of cloud-base heights above the stations, 0 < min <= max [m].
    max_zenith_deg : float
        Sky region of interest: zenith angle from the midpoint, < fov/2 [deg].
    """

    projection: str = "equidistant"
    fov_deg: float = 190.0
    size_px: int = 1024
    pixel_sigma_px: float = 0.5
    heading_sigma_deg: float = 1.0
    tilt_sigma_deg: float = 0.5
    base_min_m: float = 500.0
    base_max_m: float = 3000.0
    max_zenith_deg: float = 70.0

    def __post_init__(self):
        check_sigma("pixel_sigma_px", self.pixel_sigma_px)
        check_sigma("heading_sigma_deg", self.heading_sigma_deg)
        check_sigma("tilt_sigma_deg", self.tilt_sigma_deg)
        for name in ("base_min_m", "base_max_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{name}: expected a cloud-base height above the stations > 0 m, got {v!r}")
        if self.base_min_m > self.base_max_m:
            raise InputError(f"base_min_m: {self.base_min_m!r} is above base_max_m {self.base_max_m!r}")
        if not (isinstance(self.size_px, (int, np.integer)) and self.size_px >= 16):
            raise InputError(f"size_px: expected an image size of at least 16 px, got {self.size_px!r}")
        if not (0 < self.max_zenith_deg < 90):
            raise BelowHorizonError(f"max_zenith_deg: expected 0 < max_zenith_deg < 90, got {self.max_zenith_deg!r}")
        cam = self.camera()  # validates projection and fov
        if self.max_zenith_deg > cam.lens.fov_deg / 2.0:
            raise BelowHorizonError(
                f"max_zenith_deg: {self.max_zenith_deg:g} deg is outside the field of view "
                f"({cam.lens.fov_deg:g} deg, i.e. at most {cam.lens.fov_deg / 2:g} deg from the zenith)"
            )

    def camera(self) -> Camera:
        """The nominal (level, north-up) camera of the spec."""
        return Camera(Lens.from_fov(self.projection, self.fov_deg, self.size_px / 2.0 - 1.0, self.size_px, self.size_px))

    def rig(self, baseline_m: float) -> ch.StereoRig:
        """Stations A at the origin and B ``baseline_m`` east."""
        if not (np.isfinite(baseline_m) and baseline_m > 0):
            raise InputError(f"baseline_m: expected a positive baseline, got {baseline_m!r}")
        cam = self.camera()
        return ch.StereoRig(cam, cam, (0.0, 0.0, 0.0), (float(baseline_m), 0.0, 0.0))

    def mount_covariance(self) -> np.ndarray:
        return ch.mount_covariance(self.heading_sigma_deg, self.tilt_sigma_deg)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def predict_points(spec: PlanSpec, baseline_m: float, points_enu_m) -> ch.ChainResult:
    """First-order uncertainty of two-camera estimates at given cloud points.

    Parameters
    ----------
    spec : PlanSpec
    baseline_m : float
        Station separation (B east of A) [m].
    points_enu_m : array_like of shape (N, 3)
        Cloud points, heights above the stations > 0 [m].

    Raises
    ------
    InputError
        A point at or below the stations' height.
    BelowHorizonError
        A point outside either camera's field of view.
    """
    rig = spec.rig(baseline_m)
    p = np.atleast_2d(np.asarray(points_enu_m, dtype=float))
    if np.any(~(p[:, 2] > 0)):
        raise InputError(f"points_enu_m: expected cloud heights above the stations > 0 m, got {p[:, 2].min()!r}")
    pa, pb, valid = rig.project(p)
    if not np.all(valid):
        i = int(np.flatnonzero(~valid)[0])
        raise BelowHorizonError(f"points_enu_m: point {p[i].tolist()} is outside a camera's field of view")
    cov = spec.mount_covariance()
    return ch.stereo_uncertainty(rig, pa, pb, pixel_sigma_px=spec.pixel_sigma_px, cov_cal_a=cov, cov_cal_b=cov,
                                 intervals=False)


@dataclasses.dataclass(frozen=True)
class SkyMap:
    """Predicted σ on a ground grid at one cloud-base height.

    Attributes
    ----------
    base_m : float
        Cloud-base height [m].
    baseline_m : float
    east_m, north_m : ndarray of shape (G,)
        Grid axes (ENU, A at the origin) [m].
    zenith_deg : ndarray of shape (G, G)
        Zenith angle from the midpoint [deg].
    sigma_base_m, sigma_horizontal_m : ndarray of shape (G, G)
        σ of the base and sqrt(σE² + σN²); NaN where not measured [m].
    region : ndarray of bool, shape (G, G)
        Within ``max_zenith_deg`` of the midpoint's zenith.
    measured : ndarray of bool, shape (G, G)
        In the region and within ``max_zenith_deg`` of both cameras.
    """

    base_m: float
    baseline_m: float
    east_m: np.ndarray
    north_m: np.ndarray
    zenith_deg: np.ndarray
    sigma_base_m: np.ndarray
    sigma_horizontal_m: np.ndarray
    region: np.ndarray
    measured: np.ndarray

    @property
    def coverage(self) -> float:
        """Fraction of the region that is measured [-]."""
        return float(self.measured.sum() / max(self.region.sum(), 1))

    def median_relative_sigma_base(self) -> float:
        """Median of σ_base / base over the region, unmeasured points counted as infinite [-]."""
        v = np.where(self.measured, self.sigma_base_m, np.inf)[self.region] / self.base_m
        return float(np.median(v)) if v.size else float("inf")

    def summary(self) -> dict:
        ok = self.measured
        if not ok.any():
            return {"base_m": self.base_m, "points": 0, "coverage": 0.0}
        rel = self.sigma_base_m[ok] / self.base_m
        hz = self.sigma_horizontal_m[ok]
        return {
            "base_m": self.base_m,
            "points": int(ok.sum()),
            "coverage": self.coverage,
            "median_relative_sigma_base_region": self.median_relative_sigma_base(),
            "median_sigma_base_m": float(np.median(self.sigma_base_m[ok])),
            "p95_sigma_base_m": float(np.percentile(self.sigma_base_m[ok], 95)),
            "median_relative_sigma_base": float(np.median(rel)),
            "median_sigma_horizontal_m": float(np.median(hz)),
            "p95_sigma_horizontal_m": float(np.percentile(hz, 95)),
            "sigma_base_at_midpoint_zenith_m": float(_centre(self.sigma_base_m)),
            "fraction_beyond_first_order_limit": float(np.mean(rel > FIRST_ORDER_LIMIT)),
        }


def _centre(a):
    g = a.shape[0] // 2
    return a[g, g]


def predict_map(spec: PlanSpec, baseline_m: float, base_m: float, grid: int = 41) -> SkyMap:
    """σ of cloud base and horizontal position on a ground grid at one base height.

    Parameters
    ----------
    spec : PlanSpec
    baseline_m : float
        [m].
    base_m : float
        Cloud-base height above the stations, > 0 [m].
    grid : int
        Grid points per axis (odd puts one on the midpoint's zenith).
    """
    if not (np.isfinite(base_m) and base_m > 0):
        raise InputError(f"base_m: expected a cloud-base height above the stations > 0 m, got {base_m!r}")
    if int(grid) < 3:
        raise InputError(f"grid: expected at least 3 points per axis, got {grid!r}")
    rig = spec.rig(baseline_m)
    half = base_m * math.tan(math.radians(spec.max_zenith_deg))
    mid = 0.5 * baseline_m
    e = np.linspace(mid - half, mid + half, int(grid))
    n = np.linspace(-half, half, int(grid))
    E, N = np.meshgrid(e, n)
    zen = np.degrees(np.arctan2(np.hypot(E - mid, N), base_m))
    pts = np.stack([E.ravel(), N.ravel(), np.full(E.size, float(base_m))], axis=-1)
    pa, pb, valid = rig.project(pts)
    region = zen.ravel() <= spec.max_zenith_deg
    za = np.degrees(np.arctan2(np.hypot(pts[:, 0], pts[:, 1]), base_m))
    zb = np.degrees(np.arctan2(np.hypot(pts[:, 0] - baseline_m, pts[:, 1]), base_m))
    inside = valid & region & (za <= spec.max_zenith_deg) & (zb <= spec.max_zenith_deg)
    sb = np.full(E.size, np.nan)
    sh = np.full(E.size, np.nan)
    if np.any(inside):
        cov = spec.mount_covariance()
        r = ch.stereo_uncertainty(rig, pa[inside], pb[inside], pixel_sigma_px=spec.pixel_sigma_px,
                                  cov_cal_a=cov, cov_cal_b=cov, intervals=False)
        sb[inside] = r.sigma[:, 2]
        sh[inside] = r.horizontal_sigma
    return SkyMap(float(base_m), float(baseline_m), e, n, zen, sb.reshape(E.shape), sh.reshape(E.shape),
                  region.reshape(E.shape), inside.reshape(E.shape))


@dataclasses.dataclass(frozen=True)
class BaselineChoice:
    """Result of :func:`recommend_baseline`.

    Attributes
    ----------
    baseline_m : float
        Recommended baseline [m].
    baselines_m : ndarray of shape (B,)
        Candidates [m].
    bases_m : ndarray of shape (H,)
        Cloud-base heights evaluated [m].
    median_relative_sigma : ndarray of shape (B, H)
        Median σ_base / base over the region (unmeasured = inf) for each candidate and height [-].
    coverage : ndarray of shape (B, H)
        Measured fraction of the region [-].
    objective : ndarray of shape (B,)
        Worst (max over heights) of the median [-]; the recommendation minimises it.
    """

    baseline_m: float
    baselines_m: np.ndarray
    bases_m: np.ndarray
    median_relative_sigma: np.ndarray
    coverage: np.ndarray
    objective: np.ndarray


def recommend_baseline(spec: PlanSpec, baselines_m=None, n_bases: int = 3, grid: int = 21, refine: bool = True) -> BaselineChoice:
    """Baseline that minimises the worst median relative base σ over the base range.

    Parameters
    ----------
    spec : PlanSpec
    baselines_m : array_like, optional
        Candidates; by default 16 values log-spaced from ``0.05 base_min`` to ``10 base_max`` [m].
    n_bases : int
        Cloud-base heights evaluated, log-spaced over the range.
    grid : int
        Grid points per axis of each map.
    refine : bool
        Add 6 candidates between the best coarse candidate's neighbours.
    """
    if baselines_m is None:
        baselines_m = np.geomspace(0.05 * spec.base_min_m, 10.0 * spec.base_max_m, 16)
    b = np.asarray(baselines_m, dtype=float).ravel()
    if b.size == 0 or np.any(~(b > 0)):
        raise InputError(f"baselines_m: expected positive candidate baselines, got {baselines_m!r}")
    bases = np.geomspace(spec.base_min_m, spec.base_max_m, max(1, int(n_bases))) if spec.base_max_m > spec.base_min_m \
        else np.array([spec.base_min_m])

    def evaluate(cands):
        med = np.full((cands.size, bases.size), np.inf)
        cov = np.zeros((cands.size, bases.size))
        for i, bl in enumerate(cands):
            for j, h in enumerate(bases):
                m = predict_map(spec, bl, h, grid)
                med[i, j] = m.median_relative_sigma_base()
                cov[i, j] = m.coverage
        return med, cov

    med, cov = evaluate(b)
    obj = med.max(axis=1)
    if not np.any(np.isfinite(obj)):
        raise InputError("baselines_m: no candidate baseline measures half of the sky region at every base height")
    if refine and b.size >= 3:
        best = int(np.argmin(obj))
        lo, hi = b[max(best - 1, 0)], b[min(best + 1, b.size - 1)]
        extra = np.geomspace(lo, hi, 8)[1:-1]
        extra = extra[~np.isin(extra, b)]
        m2, c2 = evaluate(extra)
        b = np.concatenate([b, extra])
        med, cov = np.vstack([med, m2]), np.vstack([cov, c2])
        order = np.argsort(b)
        b, med, cov = b[order], med[order], cov[order]
        obj = med.max(axis=1)
    best = int(np.argmin(obj))
    return BaselineChoice(float(b[best]), b, bases, med, cov, obj)
