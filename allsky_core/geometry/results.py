"""Frozen result objects of the geometry estimators.

Every estimate carries its value, a spread or uncertainty, and diagnostics
(number of matches, residuals). Altitudes are above sea level; heights are
``up`` in the ENU frame of the first station [m].
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass(frozen=True)
class CloudBaseEstimate:
    """Cloud-base altitude of one cloud (or of the whole scene when ``cloud == "scene"``).

    Attributes
    ----------
    cloud : str
        The estimator's own label, ``"<station>:<k>"`` (k-th largest cloud region
        of the first station's image) or ``"scene"``.
    pixel : tuple of float or None
        A representative pixel (u, v) of the cloud in the first station's image [px].
    altitude_m : float
        Cloud-base altitude above sea level [m].
    height_m : float
        Cloud-base height above the first station (ENU up) [m].
    sigma_m : float
        Standard uncertainty of ``altitude_m`` (bootstrap of the aggregate, or
        curvature of the matching score for plane sweep) [m].
    spread_m : float
        Spread of the individual measurements (MAD x 1.4826) [m].
    ci95 : tuple of float
        95 % interval of ``altitude_m`` [m].
    n_points : int
        Measurements (features, tracks) behind the estimate [-].
    diagnostics : dict
        Method-specific figures (residuals, miss distances, scores).
    """

    cloud: str
    pixel: tuple | None
    altitude_m: float
    height_m: float
    sigma_m: float
    spread_m: float
    ci95: tuple
    n_points: int
    diagnostics: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class CloudBaseResult:
    """Cloud-base estimates of one method for a scene.

    Attributes
    ----------
    method : str
        ``"one_camera_tracking"``, ``"stereo_sparse"``, ``"plane_sweep"``, ``"network_sparse"``, ...
    scene : CloudBaseEstimate
        All measurements pooled.
    clouds : tuple of CloudBaseEstimate
        One per cloud region with enough measurements.
    points_enu_m : ndarray of shape (M, 3)
        Individual measured points (triangulated features) in ENU [m]; empty for plane sweep.
    residuals : ndarray of shape (M,)
        Per-point residual (miss distance or wind mismatch) [m].
    n_matches : int
        Correspondences before the geometric check [-].
    n_inliers : int
        Correspondences used [-].
    diagnostics : dict
        Method-specific figures.
    """

    method: str
    scene: CloudBaseEstimate
    clouds: tuple
    points_enu_m: np.ndarray
    residuals: np.ndarray
    n_matches: int
    n_inliers: int
    diagnostics: dict = dataclasses.field(default_factory=dict)

    @property
    def altitude_m(self) -> float:
        """Scene cloud-base altitude above sea level [m]."""
        return self.scene.altitude_m

    @property
    def sigma_m(self) -> float:
        """Standard uncertainty of the scene altitude [m]."""
        return self.scene.sigma_m

    def records(self, station: str, estimator: str = "cloud_base") -> list[dict]:
        """Records for ``estimates.json`` (``docs`` of the harness): one per cloud, then the scene."""
        out = []
        for est in (*self.clouds, self.scene):
            out.append(
                {
                    "estimator": estimator,
                    "method": self.method,
                    "quantity": "cloud_base_altitude_m",
                    "station": station,
                    "cloud": est.cloud,
                    "pixel": None if est.pixel is None else [float(est.pixel[0]), float(est.pixel[1])],
                    "estimate": _f(est.altitude_m),
                    "sigma": _f(est.sigma_m),
                    "ci95": [_f(est.ci95[0]), _f(est.ci95[1])],
                    "diagnostics": {"n_points": int(est.n_points), "spread_m": _f(est.spread_m),
                                    **{k: _jsonable(v) for k, v in est.diagnostics.items()}},
                }
            )
        return out


def _f(x):
    x = float(x)
    return None if not math.isfinite(x) else x


def _jsonable(v):
    if isinstance(v, (np.floating, float)):
        return _f(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, np.ndarray):
        return [_jsonable(x) for x in v.tolist()]
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    return v


def lower_mode(values, min_relative_density: float = 0.3) -> float:
    """Lowest prominent mode of a sample (Gaussian kernel density, Silverman bandwidth) [unit of values].

    Heights of features on a cloud are its base plus positive offsets (sides,
    tops) plus noise: the lowest mode holding at least
    ``min_relative_density`` of the highest density is the base, unbiased for
    a flat base with symmetric noise (a low quantile is biased low there).
    """
    v = np.sort(np.asarray(values, float))
    v = v[np.isfinite(v)]
    if v.size < 3:
        return float(np.median(v)) if v.size else math.nan
    q25, q75 = np.quantile(v, [0.25, 0.75])
    sd = min(np.std(v), (q75 - q25) / 1.349) or np.std(v) or 1e-9
    bw = 1.06 * sd * v.size ** -0.2
    grid = np.linspace(v[0] - 2 * bw, v[-1] + 2 * bw, 512)
    dens = np.exp(-0.5 * ((grid[:, None] - v[None]) / bw) ** 2).sum(axis=1)
    peaks = np.flatnonzero((dens[1:-1] >= dens[:-2]) & (dens[1:-1] >= dens[2:])) + 1
    peaks = peaks[dens[peaks] >= min_relative_density * dens.max()]
    if peaks.size == 0:
        return float(grid[int(np.argmax(dens))])
    i = int(peaks[0])
    # refine by a parabola through the peak
    if 0 < i < grid.size - 1:
        y0, y1, y2 = dens[i - 1 : i + 2]
        den = y0 - 2 * y1 + y2
        if den < 0:
            return float(grid[i] + 0.5 * (y0 - y2) / den * (grid[1] - grid[0]))
    return float(grid[i])


def aggregate(values_m, *, station_altitude_m: float, cloud: str, pixel, statistic="median",
              quantile: float = 0.5, diagnostics=None, seed: int = 0) -> CloudBaseEstimate:
    """A :class:`CloudBaseEstimate` from individual heights above the station.

    Parameters
    ----------
    values_m : array_like
        Individual heights (ENU up) [m].
    station_altitude_m : float
        Altitude of the ENU origin above sea level [m].
    statistic : str
        ``"median"``, ``"lower_mode"`` (:func:`lower_mode`, the default of the
        estimators: targets the base below features on sides and tops) or
        ``"quantile"`` (the ``quantile`` of the values) [-].
    quantile : float
        Quantile for ``statistic="quantile"`` [-].
    """
    from allsky_core.geometry._common import bootstrap_sigma, robust_location

    v = np.asarray(values_m, float)
    v = v[np.isfinite(v)]
    if statistic == "median":
        def fn(x):
            return float(np.median(x))
    elif statistic == "lower_mode":
        def fn(x):
            return lower_mode(x)
    else:
        def fn(x):
            return float(np.quantile(x, quantile))
    value = fn(v)
    _, spread = robust_location(v)
    sigma = bootstrap_sigma(v, fn, seed=seed) if v.size >= 3 else (spread if v.size == 2 else math.nan)
    return CloudBaseEstimate(
        cloud=cloud,
        pixel=None if pixel is None else (float(pixel[0]), float(pixel[1])),
        altitude_m=value + station_altitude_m,
        height_m=value,
        sigma_m=sigma,
        spread_m=spread,
        ci95=(value + station_altitude_m - 1.96 * sigma, value + station_altitude_m + 1.96 * sigma),
        n_points=int(v.size),
        diagnostics=dict(diagnostics or {}),
    )
