"""Factor studies of the precision of two-camera cloud points, after the design of seed 001.

Seed 001 asks how the precision of photogrammetric point estimation depends
on the calibration of the camera, the distribution of the control points,
random vs systematic image errors, flying height and the position of the
point. Here the same questions are asked of an all-sky stereo pair:

* :func:`calibration_study` - calibrated camera (interior orientation cx, cy,
  f known; only the mount adjusted) vs uncalibrated (self-calibrating: cx,
  cy, f adjusted too), for control directions spread over the sky or
  concentrated near the zenith: a-priori σ of the cloud points and of the
  calibration parameters from :func:`lsq.bundle_adjust`;
* :func:`error_type_study` - no errors, random pixel noise, systematic errors
  (unmodelled radial lens distortion and a mounting offset), and both:
  differences estimated - true, the a-posteriori variance factor and
  a-posteriori σ, for the nominal cameras (no adjustment), the calibrated and
  the uncalibrated adjustment;
* :func:`geometry_study` - first-order σ of cloud base and horizontal
  position vs cloud altitude, baseline and the point's position in the image.

References
----------
De Lama Blasco, V. (2017), seed 001, sections 2.2.3-2.2.6 (scenarios) and 3.1
(precision at point estimation), tables 3-5 and 9-24.
"""

from __future__ import annotations

import math

import numpy as np

from allsky_core.camera import Camera, enu_from_zenith_azimuth
from allsky_core.errors import InputError
from allsky_core.geometry.triangulate import triangulate_rays
from allsky_core.lens import Lens
from allsky_core.uncertainty import chain as ch
from allsky_core.uncertainty import lsq
from allsky_core.uncertainty import planning as pl

__all__ = [
    "control_directions",
    "default_points",
    "calibration_study",
    "error_type_study",
    "geometry_study",
]


def control_directions(layout: str, n: int = 24, seed: int = 0) -> np.ndarray:
    """Control directions (stars, sun positions, marks) on the sky [-], shape (n, 3).

    ``"spread"``: zenith angles 5-80 deg; ``"concentrated"``: 0-30 deg (the
    seed's concentrated vs spread control-point distributions).
    """
    rng = np.random.default_rng(seed)
    if layout == "spread":
        zen = np.degrees(np.arccos(rng.uniform(math.cos(math.radians(80)), math.cos(math.radians(5)), n)))
    elif layout == "concentrated":
        zen = np.degrees(np.arccos(rng.uniform(math.cos(math.radians(30)), 1.0, n)))
    else:
        raise InputError(f"layout: expected 'spread' or 'concentrated', got {layout!r}")
    az = rng.uniform(0.0, 360.0, n)
    return enu_from_zenith_azimuth(np.radians(zen), np.radians(az))


def default_points(baseline_m: float, base_m: float) -> dict:
    """Named cloud points: over the midpoint, across the baseline at 30/60 deg, along it at 60 deg [m]."""
    mid = 0.5 * baseline_m
    t30, t60 = base_m * math.tan(math.radians(30)), base_m * math.tan(math.radians(60))
    return {
        "zenith": np.array([mid, 0.0, base_m]),
        "across_30": np.array([mid, t30, base_m]),
        "across_60": np.array([mid, t60, base_m]),
        "along_60": np.array([mid + t60, 0.0, base_m]),
    }


def _camera(projection, fov_deg, size_px):
    return Camera(Lens.from_fov(projection, fov_deg, size_px / 2.0 - 1.0, size_px, size_px))


def calibration_study(
    projection: str = "equidistant", fov_deg: float = 190.0, size_px: int = 1024, *,
    sigma_px: float = 0.5, baseline_m: float = 1000.0, base_m: float = 1500.0, n_control: int = 24,
) -> list:
    """A-priori precision of cloud points for calibrated vs uncalibrated cameras and two control layouts.

    Returns
    -------
    list of dict
        One row per (layout, calibrated, point): ``sigma_east_m``, ``sigma_north_m``,
        ``sigma_up_m`` and the calibration σ of camera 0 (``sigma_cam0``: name -> σ).
    """
    cam = _camera(projection, fov_deg, size_px)
    pos = np.array([[0.0, 0.0, 0.0], [baseline_m, 0.0, 0.0]])
    pts = default_points(baseline_m, base_m)
    names = list(pts)
    P = np.stack([pts[k] for k in names])
    rows = []
    for layout in ("spread", "concentrated"):
        cd = control_directions(layout, n_control)
        cp = np.stack([cam.project(cd)[0] for _ in range(2)])
        pp = np.stack([cam.project(P - p)[0] for p in pos])
        for calibrated in (True, False):
            b = lsq.bundle_adjust([cam, cam], pos, cd, cp, pp, sigma_px=sigma_px, calibrated=calibrated)
            s = np.sqrt(np.diagonal(b.lsq.covariance_apriori))
            cal_sigma = {n.split(".", 1)[1]: float(v) for n, v in zip(b.lsq.names, s) if n.startswith("cam0.")}
            for i, name in enumerate(names):
                c = b.lsq.covariance_apriori[len(b.free_parameters) * 2 + 3 * i:][:3, len(b.free_parameters) * 2 + 3 * i:][:, :3]
                rows.append({
                    "layout": layout, "camera": "calibrated" if calibrated else "uncalibrated", "point": name,
                    "sigma_east_m": float(math.sqrt(c[0, 0])), "sigma_north_m": float(math.sqrt(c[1, 1])),
                    "sigma_up_m": float(math.sqrt(c[2, 2])), "sigma_cam0": cal_sigma,
                })
    return rows


def error_type_study(
    projection: str = "equidistant", fov_deg: float = 190.0, size_px: int = 1024, *,
    sigma_px: float = 0.5, distortion_k1: float = -0.01, heading_offset_deg: float = 1.0,
    tilt_offset_deg: float = 0.5, baseline_m: float = 1000.0, base_m: float = 1500.0,
    n_control: int = 24, n_repeats: int = 10, seed: int = 0,
) -> list:
    """Differences estimated - true under no / random / systematic / both errors (seed 001, tables 3-5).

    With systematic errors on, the true cameras differ from the nominal
    (data-sheet) model by a radial distortion ``f k1 θ³`` (a Kannala-Brandt
    term; only for ``equidistant``, which a polynomial lens with ``k1 = 0``
    reduces to) and a mounting offset (heading, tilt). Random errors are
    Gaussian pixel noise of ``sigma_px`` on every observation. Three schemes:

    * ``nominal``: no adjustment; the data-sheet lens and the assumed mount
      (level, north-up), rays intersected with :func:`triangulate_rays`;
    * ``calibrated``: the interior orientation including the distortion is
      known from a calibration (the true lens); the mount is adjusted from
      the control directions;
    * ``uncalibrated``: the data-sheet projection with cx, cy, f and the mount
      adjusted (self-calibration); the distortion stays unmodelled.

    Returns
    -------
    list of dict
        One row per (errors, scheme): ``rms_error_east_m``, ``rms_error_north_m``,
        ``rms_error_up_m`` over points and repeats, ``mean_sigma0_sq`` (NaN for
        the nominal scheme), ``mean_sigma_up_m`` (a-posteriori) and
        ``sigma_up_apriori_m`` (a-priori, from the geometry alone).
    """
    rng = np.random.default_rng(seed)
    nominal = _camera(projection, fov_deg, size_px)
    pos = np.array([[0.0, 0.0, 0.0], [baseline_m, 0.0, 0.0]])
    P = np.stack(list(default_points(baseline_m, base_m).values()))
    cd = control_directions("spread", n_control, seed)
    rows = []
    for errors in ("none", "random", "systematic", "random+systematic"):
        sysm = "systematic" in errors
        rand = "random" in errors
        true_cams = []
        for i in range(2):
            lens = nominal.lens
            if sysm and projection == "equidistant" and distortion_k1:
                lens = Lens("polynomial", lens.f_px, lens.cx, lens.cy, lens.width, lens.height, lens.fov_deg, (distortion_k1,))
            q = ch.camera_params(nominal)
            if sysm:
                q[3] += heading_offset_deg * (1 if i == 0 else -1)
                q[4] += tilt_offset_deg * (1 if i == 0 else 0.5)
                q[5] -= tilt_offset_deg * (0.5 if i == 0 else 1)
            true_cams.append(ch.camera_with_params(Camera(lens, nominal.mount), q))
        reps = n_repeats if rand else 1
        acc = {s: {"err": [], "s0": [], "sig": [], "sig0": []} for s in ("nominal", "calibrated", "uncalibrated")}
        calibrated_cam = Camera(true_cams[0].lens, nominal.mount)  # the lab-calibrated lens, mount unknown
        for _ in range(reps):
            cp = np.stack([c.project(cd)[0] for c in true_cams])
            pp = np.stack([c.project(P - p)[0] for c, p in zip(true_cams, pos)])
            if rand:
                cp = cp + rng.normal(0, sigma_px, cp.shape)
                pp = pp + rng.normal(0, sigma_px, pp.shape)
            dirs = np.stack([ch.directions_of_pixels(nominal, p) for p in pp])
            est = triangulate_rays(pos, dirs)[0]
            acc["nominal"]["err"].append(est - P)
            for scheme in ("calibrated", "uncalibrated"):
                start = calibrated_cam if scheme == "calibrated" else nominal
                b = lsq.bundle_adjust([start, start], pos, cd, cp, pp, sigma_px=sigma_px,
                                      calibrated=scheme == "calibrated")
                acc[scheme]["err"].append(b.points_enu_m - P)
                acc[scheme]["s0"].append(b.lsq.sigma0_sq)
                acc[scheme]["sig"].append(b.points_sigma_m[:, 2])
                i0 = 2 * len(b.free_parameters)
                acc[scheme]["sig0"].append(np.sqrt(np.diagonal(b.lsq.covariance_apriori)[i0 + 2 :: 3]))
        for scheme, a in acc.items():
            e = np.concatenate(a["err"])
            rows.append({
                "errors": errors, "scheme": scheme,
                "rms_error_east_m": float(np.sqrt(np.mean(e[:, 0] ** 2))),
                "rms_error_north_m": float(np.sqrt(np.mean(e[:, 1] ** 2))),
                "rms_error_up_m": float(np.sqrt(np.mean(e[:, 2] ** 2))),
                "mean_sigma0_sq": float(np.mean(a["s0"])) if a["s0"] else float("nan"),
                "mean_sigma_up_m": float(np.mean(a["sig"])) if a["sig"] else float("nan"),
                "sigma_up_apriori_m": float(np.mean(a["sig0"])) if a["sig0"] else float("nan"),
            })
    return rows


def geometry_study(
    projection: str = "equidistant", fov_deg: float = 190.0, size_px: int = 1024, *,
    pixel_sigma_px: float = 0.5, heading_sigma_deg: float = 1.0, tilt_sigma_deg: float = 0.5,
    altitudes_m=(500.0, 1000.0, 2000.0, 4000.0), baselines_m=(100.0, 250.0, 500.0, 1000.0, 2000.0),
    zeniths_deg=(0.0, 20.0, 40.0, 60.0, 70.0),
) -> list:
    """First-order σ of cloud base and horizontal position over altitude, baseline and point position.

    Points are placed at a zenith angle from the baseline's midpoint, across
    (north) or along (east) the baseline, at each altitude; σ comes from the
    two-camera chain with pixel and mounting covariance (:func:`planning.predict_points`).

    Returns
    -------
    list of dict
        ``altitude_m, baseline_m, zenith_deg, direction, sigma_base_m, relative_sigma_base, sigma_horizontal_m``.
    """
    spec = pl.PlanSpec(projection, fov_deg, size_px, pixel_sigma_px, heading_sigma_deg, tilt_sigma_deg,
                       min(altitudes_m), max(altitudes_m), max(max(zeniths_deg), 1.0))
    rows = []
    for h in altitudes_m:
        for b in baselines_m:
            for direction, (de, dn) in (("across", (0.0, 1.0)), ("along", (1.0, 0.0))):
                r = np.array([h * math.tan(math.radians(z)) for z in zeniths_deg])
                pts = np.stack([0.5 * b + de * r, dn * r, np.full_like(r, h)], axis=-1)
                res = pl.predict_points(spec, b, pts)
                for z, sb, shz in zip(zeniths_deg, res.sigma[:, 2], res.horizontal_sigma):
                    rows.append({"altitude_m": h, "baseline_m": b, "zenith_deg": z, "direction": direction,
                                 "sigma_base_m": float(sb), "relative_sigma_base": float(sb / h),
                                 "sigma_horizontal_m": float(shz)})
    return rows
