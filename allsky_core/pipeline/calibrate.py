"""Stage 1 of the field pipeline: each station's camera (calibration, compass gate, partner heading)."""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from allsky_core.errors import InputError, NoDetectionError
from allsky_core.pipeline.context import (COMPASS_SIGMA_DEG, NOMINAL_HEADING_DEG, Context, _guard, _module, _position,
                                         simultaneous)
from allsky_core.pipeline.records import Z95, record




def _cov_sigma(cal, *names):
    """1-sigma of the first parameter in ``names`` found in a calibration's covariance."""
    cov = getattr(cal, "covariance", None)
    if cov is None:
        return None
    sig = getattr(cal, "sigma", None)
    if isinstance(sig, dict):
        for n in names:
            if n in sig and sig[n] is not None:
                return float(sig[n])
    if isinstance(cov, dict):
        if "names" in cov and "matrix" in cov:
            pn, m = list(cov["names"]), np.asarray(cov["matrix"], float)
            for n in names:
                if n in pn:
                    i = pn.index(n)
                    return float(math.sqrt(max(m[i, i], 0.0)))
            return None
        for n in names:
            if n in cov:
                v = cov[n]
                if isinstance(v, dict):
                    v = v.get(n)
                if v is None:
                    continue
                v = float(np.asarray(v, float).ravel()[0])
                return math.sqrt(max(v, 0.0))
        return None
    pn = list(getattr(cal, "parameter_names", None) or getattr(cal, "names", None) or [])
    m = np.asarray(cov, float)
    for n in names:
        if n in pn and m.ndim == 2:
            i = pn.index(n)
            return float(math.sqrt(max(m[i, i], 0.0)))
    return None


def _calibration_function(name: str):
    for modname in ("allsky_core.calibration", f"allsky_core.calibration.{'auto' if name == 'auto_calibrate' else 'thesis'}"):
        mod = _module(modname)
        fn = getattr(mod, name, None) if mod is not None else None
        if fn is not None:
            return fn
    raise InputError(f"allsky_core.calibration has no {name}")


def thesis_calibrate(image_uint8, lens_spec: dict, heading_deg: float = 0.0, *, return_points: bool = False):
    """The thesis's calibration (appendix A lines 9-26) with the horizon points found automatically.

    The thesis clicked five horizon points; here they are the edge points of the image circle
    (FOV <= 180 deg) or of the sky/ground horizon (FOV > 180 deg, searched near the radius the
    nominal projection predicts). The heading is the compass reading of a north-up mount.

    Returns
    -------
    ThesisCalibration
        Its ``corrected_camera`` carries the 1.25 factor (thesis section 3.1.2.2). With
        ``return_points``, ``(ThesisCalibration, points_px (N, 2))``: the horizon points used.
    """
    from allsky_core.calibration.edges import detect_horizon, detect_image_circle  # noqa: PLC0415
    from allsky_core.lens import radius_from_theta  # noqa: PLC0415

    h, w = image_uint8.shape[:2]
    circle = detect_image_circle(image_uint8)
    pts = circle.points_px
    fov = float(lens_spec["fov_deg"])
    if fov > 180.0:
        proj = lens_spec.get("projection", "equidistant")
        proj = proj if proj in ("equidistant", "equisolid", "orthographic", "stereographic") else "equidistant"
        g90 = float(radius_from_theta(proj, math.pi / 2, 1.0))
        gmax = float(radius_from_theta(proj, math.radians(fov) / 2, 1.0))
        guess = circle.radius_px * g90 / gmax
        hz = detect_horizon(image_uint8, circle.centre, guess, outer_limit_px=0.5 * (guess + circle.radius_px))
        pts = np.asarray(hz.points_px)[np.asarray(hz.inliers)] if getattr(hz, "inliers", None) is not None \
            else hz.points_px
    fn = _calibration_function("thesis_calibration")
    tc = fn(pts, w, h, heading_deg=heading_deg)
    return (tc, np.asarray(pts, float)) if return_points else tc


#: 1-sigma of the data sheet's image circle (centre and radius) when none is detected [px].
NOMINAL_CIRCLE_SIGMA_PX = 1.0


def level_calibrate(image_uint8, lens_spec: dict, utc: str | None = None, latitude_deg: float | None = None,
                    longitude_deg: float | None = None, altitude_m: float = 0.0, *, extra_frames=(),
                    heading_deg: float = NOMINAL_HEADING_DEG, heading_sigma_deg: float = COMPASS_SIGMA_DEG,
                    tilt_sigma_deg: float = None, **_ignored):
    """The assumed mount: nominal lens on the detected image circle, level and north-up (``method = "level"``).

    What a field team has without a sun or horizon fit (thesis section 3.1.1: the camera is
    levelled and turned north with a digital compass): the image circle gives the principal
    point and the scale ``f = r / g(fov / 2)`` of the data sheet's projection, the mount is
    taken as heading ``heading_deg`` and tilt 0. The covariance carries the circle fit (with
    the rendered edge systematics of :mod:`allsky_core.calibration.auto`), the compass
    ``heading_sigma_deg`` and the level prior ``tilt_sigma_deg`` per tilt component, so that
    the cloud-base and position sigmas account for the assumption. Where no image circle is
    found (small images), the data sheet's circle is used: centred and inscribed in the sensor,
    +- ``NOMINAL_CIRCLE_SIGMA_PX``. The signature follows ``auto_calibrate`` (time and
    position are not used).

    Parameters
    ----------
    image_uint8 : ndarray of shape (H, W, 3), uint8
        sRGB sky image.
    lens_spec : dict
        Nominal lens: ``projection``, ``fov_deg``, ``width``, ``height`` [-, deg, px, px].
    heading_deg : float
        Assumed heading (the compass reading of a north-up mount) [deg].
    heading_sigma_deg : float
        Its 1-sigma [deg].
    tilt_sigma_deg : float, optional
        1-sigma of each tilt component of the level mount (default ``LEVEL_SIGMA_DEG``) [deg].

    Returns
    -------
    Calibration
        ``method = "level"``, parameters ``cx, cy, f_px, heading_deg, tilt_east_deg, tilt_north_deg``.

    Raises
    ------
    InputError
        ``lens_spec`` incomplete or not a fisheye projection.
    """
    from allsky_core.calibration.auto import EDGE_SYSTEMATIC_PX, IMAGE_CIRCLE_RADIUS_SYSTEMATIC_PX  # noqa: PLC0415
    from allsky_core.calibration.edges import detect_image_circle  # noqa: PLC0415
    from allsky_core.calibration.model import mount_from_angles  # noqa: PLC0415
    from allsky_core.calibration.result import Calibration  # noqa: PLC0415
    from allsky_core.camera import Camera  # noqa: PLC0415
    from allsky_core.lens import Lens, radius_from_theta  # noqa: PLC0415

    if not isinstance(lens_spec, dict) or not {"projection", "fov_deg", "width", "height"} <= set(lens_spec):
        raise InputError(f"lens_spec: expected projection, fov_deg, width and height; got {lens_spec!r}")
    proj = str(lens_spec["projection"])
    if proj == "polynomial":
        proj = "equidistant"  # no coefficients on a data sheet: the nearest family
    if proj not in ("equidistant", "equisolid", "orthographic", "stereographic"):
        raise InputError(f"lens_spec.projection: {proj!r} is not a fisheye projection")
    fov = float(lens_spec["fov_deg"])
    w, h = int(lens_spec["width"]), int(lens_spec["height"])
    tilt_sigma_deg = LEVEL_SIGMA_DEG if tilt_sigma_deg is None else float(tilt_sigma_deg)
    try:
        circle = detect_image_circle(image_uint8)
        cx, cy, r = circle.cx, circle.cy, circle.radius_px
        c3 = np.nan_to_num(np.array(circle.covariance, float), nan=0.0) + np.diag(
            [EDGE_SYSTEMATIC_PX ** 2] * 2 + [IMAGE_CIRCLE_RADIUS_SYSTEMATIC_PX ** 2])
        circle_diag = {"cx": cx, "cy": cy, "radius_px": r}
    except NoDetectionError as exc:
        # The data sheet's image circle: centred and inscribed in the sensor, +- NOMINAL_CIRCLE_SIGMA_PX.
        cx, cy, r = (w - 1) / 2.0, (h - 1) / 2.0, min(w, h) / 2.0
        c3 = np.eye(3) * NOMINAL_CIRCLE_SIGMA_PX ** 2
        circle_diag = f"not found ({exc}); nominal circle inscribed in the sensor"
    g = float(radius_from_theta(proj, math.radians(fov) / 2, 1.0))
    f = r / g
    cov = np.zeros((6, 6))
    jac = np.diag([1.0, 1.0, 1.0 / g])
    cov[:3, :3] = jac @ c3 @ jac.T
    cov[3, 3] = float(heading_sigma_deg) ** 2
    cov[4, 4] = cov[5, 5] = tilt_sigma_deg ** 2
    heading = float(heading_deg) % 360.0
    cam = Camera(Lens(proj, float(f), float(cx), float(cy), w, h, fov), mount_from_angles(heading, 0.0, 0.0))
    diag = {"projection_source": "lens_spec", "projection": proj,
            "heading_source": f"compass (assumed north-up mount, {heading:g} +- {heading_sigma_deg:g} deg)",
            "tilt_source": f"assumed level (+- {tilt_sigma_deg:g} deg per component)",
            "image_circle": circle_diag}
    return Calibration(cam, "level", ("cx", "cy", "f_px", "heading_deg", "tilt_east_deg", "tilt_north_deg"),
                       np.array([cx, cy, f, heading, 0.0, 0.0], float), cov, diagnostics=diag)


def circle_fit_sigmas(points_px, cx: float, cy: float, radius_px: float) -> tuple:
    """1-sigma of a fitted circle's centre (per coordinate) and radius from its points' scatter [px].

    Residual RMS s of the radial distances (N - 3 degrees of freedom); for points spread round
    the circle the least-squares centre has sigma s sqrt(2/N) per coordinate and the radius s / sqrt(N).
    """
    p = np.asarray(points_px, float).reshape(-1, 2)
    n = p.shape[0]
    if n < 4:
        return None, None
    res = np.hypot(p[:, 0] - cx, p[:, 1] - cy) - radius_px
    s = float(np.sqrt(np.sum(res ** 2) / (n - 3)))
    s = max(s, 1.0 / math.sqrt(12.0))  # at least pixel quantisation
    return s * math.sqrt(2.0 / n), s / math.sqrt(n)


#: Zenith angles at which the calibrated zenith-angle map is sampled and scored [deg].
PROBE_ZENITH_DEG = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0)


def zenith_map_records(method: str, station: str, camera, sigma_f_px=None, diagnostics=None,
                       sigma_scale_rel=None, calibration=None) -> list:
    """Records of the calibrated zenith-angle map at probe pixels (thesis ``inc_ang`` replaced).

    For each probe zenith angle θ the pixel the calibrated camera puts at (θ, azimuth 0)
    is recorded with ``pixel_zenith_deg`` = θ and ``distance_per_height`` = tan θ: the
    horizontal distance per metre of height the model implies there. Scored against the
    true camera, the relative error of ``distance_per_height`` is the distance bias at a
    known cloud base (the thesis's 25 %-type bias, section 3.1.2.2).

    With a ``calibration`` that propagates its full covariance
    (``Calibration.pixel_zenith_sigma_deg``: principal point, scale, heading and
    tilt), that σ is used; otherwise the scale-only σ from ``sigma_f_px``.
    """
    from allsky_core.camera import enu_from_zenith_azimuth  # noqa: PLC0415
    from allsky_core.lens import dradius_dtheta  # noqa: PLC0415

    lens = camera.lens
    out = []
    for zd in PROBE_ZENITH_DEG:
        th = math.radians(zd)
        pix, valid = camera.project(enu_from_zenith_azimuth(th, 0.0)[None, :])
        if not valid[0]:
            continue
        d_cam, ok = camera.unproject(pix)
        if not ok[0]:
            continue
        th_model = math.acos(max(-1.0, min(1.0, float(d_cam[0, 2]))))
        sig = None
        full = _full_zenith_sigma_rad(calibration, pix[0])
        if full is not None:
            sig = full
        elif sigma_f_px is not None and type(camera).__name__ == "Camera":
            g = float(lens.radius(th)) / lens.f_px
            gp = float(dradius_dtheta(lens.projection, th, 1.0, lens.k))
            sig = abs(g / (lens.f_px * gp)) * sigma_f_px  # d theta / d f * sigma_f
        elif sigma_scale_rel is not None:
            sig = th_model * sigma_scale_rel  # a linear (equidistant) model: theta scales with 1 / radius
        diag = {"probe_zenith_deg": zd, **(diagnostics or {})}
        out.append(record("calibration", method, "pixel_zenith_deg", station, math.degrees(th_model),
                          None if sig is None else math.degrees(sig), pixel=tuple(pix[0]),
                          sigma_source="propagation" if sig is not None else "none", diagnostics=diag))
        out.append(record("calibration", method, "distance_per_height", station, math.tan(th_model),
                          None if sig is None else sig / math.cos(th_model) ** 2, pixel=tuple(pix[0]),
                          sigma_source="propagation" if sig is not None else "none", diagnostics=diag))
    return out


def _full_zenith_sigma_rad(calibration, pixel):
    """Full-covariance zenith-angle σ of a calibration at one pixel [rad], or None."""
    fn = getattr(calibration, "pixel_zenith_sigma_deg", None)
    if fn is None:
        return None
    s = float(np.atleast_1d(fn(np.asarray(pixel, float)))[0])
    return math.radians(s) if np.isfinite(s) else None


#: A sun heading further than this from the compass reading is rejected; at least this [deg] ...
COMPASS_GATE_MIN_DEG = 10.0
#: ... and at least this many combined standard deviations (sun fit (+) compass) [-].
COMPASS_GATE_SIGMAS = 5.0
#: Tilt prior of a levelled mount when the sun's solution is rejected, per component, 1 sigma [deg].
LEVEL_SIGMA_DEG = 1.0


def _heading_sigma(cal):
    try:
        v = float(cal.sigma("heading_deg"))
    except Exception:  # noqa: BLE001
        v = _cov_sigma(cal, "heading_deg")
    return v if v is not None and np.isfinite(v) else None


def compass_gate(cal, compass_heading_deg: float = NOMINAL_HEADING_DEG, compass_sigma_deg: float = COMPASS_SIGMA_DEG,
                 tilt_east_deg: float = 0.0, tilt_north_deg: float = 0.0, tilt_sigma_deg: float = LEVEL_SIGMA_DEG):
    """The compass-mount calibration when the sun's heading contradicts the compass, else None.

    A zero-click heading from a misdetected sun (a bright cloud edge taken for the sun) can be
    off by tens of degrees with a small sigma. The field team knows the mount's compass
    reading (the station's nominal mount, ``observation.json``'s ``mount``; north-up, +-1 deg in
    the thesis, section 3.1.1); a sun heading further from it than
    ``max(COMPASS_GATE_MIN_DEG, COMPASS_GATE_SIGMAS x sqrt(sigma_sun^2 + sigma_compass^2))`` is
    rejected and the mount becomes the nominal one (heading, and the tilt vector
    ``tilt_east_deg``/``tilt_north_deg`` +- ``tilt_sigma_deg`` per component); lens parameters
    and their covariance are kept.
    Calibrations whose heading already came from the compass pass unchanged.
    """
    from allsky_core.calibration.model import mount_from_angles  # noqa: PLC0415
    from allsky_core.camera import Camera  # noqa: PLC0415

    names = list(getattr(cal, "parameter_names", ()) or ())
    if "heading_deg" not in names or not hasattr(cal, "camera"):
        return None
    src = str((getattr(cal, "diagnostics", {}) or {}).get("heading_source", ""))
    if src.startswith("compass"):
        return None
    s_sun = _heading_sigma(cal) or 0.0
    gate = max(COMPASS_GATE_MIN_DEG, COMPASS_GATE_SIGMAS * math.hypot(s_sun, compass_sigma_deg))
    diff = (cal.camera.mount.heading_deg - compass_heading_deg + 180.0) % 360.0 - 180.0
    if abs(diff) <= gate:
        return None
    mount = mount_from_angles(compass_heading_deg % 360.0, tilt_east_deg, tilt_north_deg)
    cov = np.array(cal.covariance, float, copy=True)
    params = np.array(cal.parameters, float, copy=True)
    for n, val, sig in (("heading_deg", compass_heading_deg % 360.0, compass_sigma_deg),
                        ("tilt_east_deg", tilt_east_deg, tilt_sigma_deg),
                        ("tilt_north_deg", tilt_north_deg, tilt_sigma_deg)):
        if n in names:
            i = names.index(n)
            params[i] = val
            cov[i, :] = 0.0
            cov[:, i] = 0.0
            cov[i, i] = sig ** 2
    diag = {**(getattr(cal, "diagnostics", {}) or {}),
            "heading_source": f"compass (sun heading {cal.camera.mount.heading_deg:.1f} deg rejected: "
                              f"{diff:+.1f} deg from the compass, gate {gate:.1f} deg)",
            "tilt_source": "nominal mount prior (sun solution rejected)", "compass_gate_deg": gate}
    return dataclasses.replace(cal, camera=Camera(cal.camera.lens, mount), parameters=params, covariance=cov,
                               diagnostics=diag)


def _tilt_sigma(cal, mount):
    try:
        se, sn = cal.sigma("tilt_east_deg"), cal.sigma("tilt_north_deg")
    except Exception:  # noqa: BLE001
        return None
    if not (np.isfinite(se) and np.isfinite(sn)):
        return None
    te, tn = cal.values["tilt_east_deg"], cal.values["tilt_north_deg"]
    t = math.hypot(te, tn)
    if t < 1e-6:
        return max(se, sn)
    return math.sqrt((te * se) ** 2 + (tn * sn) ** 2) / t


def _tilt_interval(cal):
    """95 % interval of a calibration's tilt (the length of its tilt vector), or None.

    A length is never negative and, near zero, skewed upwards: the interval is that of the length
    of the fitted tilt vector's normal (:func:`~allsky_core.uncertainty.interval_vector_magnitude`),
    not ``tilt +- 1.96 sigma``.
    """
    from allsky_core.uncertainty import interval_vector_magnitude  # noqa: PLC0415

    try:
        names = ["tilt_east_deg", "tilt_north_deg"]
        c = np.asarray(cal.covariance_of(names), float)
        m = [cal.values[n] for n in names]
        iv = interval_vector_magnitude(m, c)
    except (AttributeError, KeyError, InputError):
        return None
    return iv.lo, iv.hi


def nominal_mount(st) -> dict | None:
    """A station's nominal mount from ``observation.json`` as the calibration's prior, or None (unknown).

    Returns ``heading_deg``, ``heading_sigma_deg``, ``tilt_east_deg``, ``tilt_north_deg`` and
    ``tilt_sigma_deg`` (per tilt component) [deg].
    """
    m = getattr(st, "mount", None)
    if m is None:
        return None
    t, a = math.radians(m["tilt_deg"]), math.radians(m["tilt_azimuth_deg"])
    return {"heading_deg": float(m["heading_deg"]) % 360.0, "heading_sigma_deg": float(m["heading_sigma_deg"]),
            "tilt_east_deg": math.degrees(t) * math.sin(a), "tilt_north_deg": math.degrees(t) * math.cos(a),
            "tilt_sigma_deg": float(m["tilt_sigma_deg"])}


def _require_nominal(st, method: str) -> dict:
    nom = nominal_mount(st)
    if nom is None:
        raise InputError(f"station {st.name}: the {method!r} preset takes the heading from the nominal mount, and "
                         "observation.json gives none (mount unknown); use method 'auto'")
    return nom


def _calibrate_station(ctx: Context, st) -> list:
    from allsky_core.pipeline.records import camera_quantities  # noqa: PLC0415

    fr = st.frames[0]
    given = ctx.given_calibrations.get(st.name)
    if given is not None:
        return _given_calibration(ctx, st, given)
    if ctx.options.method == "thesis":
        nom = _require_nominal(st, "thesis")
        tc, pts = thesis_calibrate(fr.image, st.lens_spec, heading_deg=nom["heading_deg"], return_points=True)
        cam = tc.corrected_camera
        ctx.calibrations[st.name] = cam
        ctx.thesis[st.name] = tc
        q = camera_quantities(tc.camera)
        # The thesis had no least-squares precision: the circle fit's scatter gives the centre and
        # radius sigma, the compass was +-1 deg (section 3.1.1), the mount is taken as level (+-1 deg).
        s_c, s_r = circle_fit_sigmas(pts, tc.circle_cx, tc.circle_cy, tc.circle_radius_px)
        g90 = float(tc.camera.lens.radius(math.pi / 2))
        s_h = None if s_r is None else s_r * g90 / tc.circle_radius_px
        sig = {"heading_deg": nom["heading_sigma_deg"], "zenith_u_px": s_c, "zenith_v_px": s_c,
               "horizon_radius_px": s_h, "tilt_deg": nom["tilt_sigma_deg"]}
        src = {"heading_deg": "compass", "tilt_deg": "level_prior"}
        diag = {"projection": "equidistant (assumed)", "deg_per_px": tc.deg_per_px, "n_horizon_points": len(pts),
                "correction_factor": tc.correction_factor, "circle_radius_px": tc.circle_radius_px}
        return [record("calibration", "thesis", k, st.name, v, sig.get(k),
                       sigma_source=src.get(k, "circle_fit"), diagnostics=diag)
                for k, v in q.items() if v is not None] + zenith_map_records(
                    "thesis", st.name, cam, sigma_scale_rel=None if s_r is None else s_r / tc.circle_radius_px)
    nom = nominal_mount(st)
    if ctx.options.method == "level":
        n = _require_nominal(st, "level")
        fn = functools.partial(level_calibrate, heading_deg=n["heading_deg"], heading_sigma_deg=n["heading_sigma_deg"],
                               tilt_sigma_deg=n["tilt_sigma_deg"])
    else:
        fn = _calibration_function("auto_calibrate")
    args = (fr.image, dict(st.lens_spec), fr.utc, st.latitude_deg, st.longitude_deg, st.altitude_m)
    extra = [(f.image, f.utc) for f in st.frames[1:]]
    # The levelling the field team states is the tilt prior where the horizon does not give the tilt
    # (the default, 1 deg a component, only without a nominal mount).
    level = {} if nom is None or ctx.options.method == "level" else {"tilt_prior_sigma_deg": nom["tilt_sigma_deg"]}
    try:
        try:
            cal = fn(*args, extra_frames=extra, **level)
        except TypeError as exc:  # an auto_calibrate without extra_frames
            if "extra_frames" not in str(exc):
                raise
            cal = fn(*args, **level)
        method = str(getattr(cal, "method", "auto"))
    except NoDetectionError as exc:
        if "compass" not in str(exc):
            raise
        # The sun is hidden: fall back on the nominal mount read with a compass (north-up +-1 deg
        # for the thesis's digital compass, section 3.1.1); with no nominal mount the heading is unknown.
        if nom is None:
            raise NoDetectionError(f"station {st.name}: {exc}; observation.json gives no nominal mount, so the "
                                   "heading is unknown") from exc
        cal = fn(*args, compass_heading_deg=nom["heading_deg"], compass_sigma_deg=nom["heading_sigma_deg"], **level)
        method = f"{getattr(cal, 'method', 'auto')}+compass"
    rejected = []
    gated = None if nom is None else compass_gate(cal, nom["heading_deg"], nom["heading_sigma_deg"],
                                                  nom["tilt_east_deg"], nom["tilt_north_deg"], nom["tilt_sigma_deg"])
    if gated is not None:
        # The sun's heading contradicts the compass: it is recorded (and scored) as rejected, and
        # the other estimators get the compass mount.
        rejected = [record("calibration", f"{getattr(cal, 'method', 'auto')}_sun_rejected", k, st.name, v,
                           _tilt_sigma(cal, cal.camera.mount) if k == "tilt_deg" else _heading_sigma(cal),
                           ci95=_tilt_interval(cal) if k == "tilt_deg" else None,
                           diagnostics={"heading_source": (getattr(cal, "diagnostics", {}) or {}).get("heading_source"),
                                        "compass_heading_deg": nom["heading_deg"],
                                        "compass_gate_deg": gated.diagnostics.get("compass_gate_deg")})
                    for k, v in camera_quantities(cal.camera).items() if k in ("heading_deg", "tilt_deg")]
        cal = gated
        method = method if method.endswith("+compass") else f"{method}+compass"
    ctx.calibrations[st.name] = cal
    return _calibration_records(st, cal, method) + rejected


def _given_calibration(ctx: Context, st, cal) -> list:
    """Use a calibration made beforehand (``allsky calibrate``): records of method ``<method>+file``."""
    lens = cal.camera.lens
    h, w = st.frames[0].image.shape[:2]
    if (int(lens.width), int(lens.height)) != (w, h):
        raise InputError(f"station {st.name}: the calibration is for {lens.width}x{lens.height} px images, "
                         f"the frames are {w}x{h} px")
    method = f"{getattr(cal, 'method', 'calibration')}+file"
    if _heading_source(cal).startswith("compass"):
        method += "+compass"
    ctx.calibrations[st.name] = cal
    return _calibration_records(st, cal, method)


def _zenith_pixel_sigmas(cal) -> tuple:
    """1-sigma (u, v) of the pixel a calibration puts the zenith at [px], or (None, None).

    The zenith pixel is the principal point moved by the tilt (``f_px * tilt``), so its sigma is
    the calibration's full covariance propagated through the projection of the zenith
    (:meth:`~allsky_core.calibration.result.Calibration.zenith_pixel_covariance`): the principal
    point's sigma alone leaves out the tilt (a FOV <= 180 deg lens knows it only to the levelling
    prior, about 1 px at 128 px for 1.2 deg).
    """
    fn = getattr(cal, "zenith_pixel_covariance", None)
    if fn is None:
        return None, None
    try:
        c = np.asarray(fn(), float)
    except InputError:
        return None, None
    if not np.all(np.isfinite(np.diag(c))):
        return None, None
    return float(math.sqrt(max(c[0, 0], 0.0))), float(math.sqrt(max(c[1, 1], 0.0)))


def _calibration_records(st, cal, method: str) -> list:
    """The records of a station's (auto or level) calibration: camera quantities and the zenith map."""
    from allsky_core.pipeline.records import camera_quantities  # noqa: PLC0415

    cam = getattr(cal, "camera", cal)
    q = camera_quantities(cam)
    diag = {"projection": cam.lens.projection, "fov_deg": cam.lens.fov_deg, "f_px": cam.lens.f_px,
            "rmse_px": getattr(cal, "rmse_px", None),
            **{k: v for k, v in (getattr(cal, "diagnostics", {}) or {}).items()
               if k in ("heading_source", "tilt_source", "projection_source")}}

    def sd(name):
        try:
            v = cal.sigma(name)
        except Exception:  # noqa: BLE001
            v = _cov_sigma(cal, name)
        return float(v) if v is not None and np.isfinite(v) else None

    s_f = sd("f_px")
    g90 = float(cam.lens.radius(math.pi / 2)) / cam.lens.f_px
    s_u, s_v = _zenith_pixel_sigmas(cal)
    sig = {"zenith_u_px": s_u if s_u is not None else sd("cx"), "zenith_v_px": s_v if s_v is not None else sd("cy"),
           "horizon_radius_px": None if s_f is None else s_f * g90,
           "heading_deg": sd("heading_deg"), "tilt_deg": _tilt_sigma(cal, cam.mount)}
    ci = {"tilt_deg": _tilt_interval(cal)}
    return [record("calibration", method, k, st.name, v, sig[k], ci95=ci.get(k), diagnostics=diag)
            for k, v in q.items() if v is not None] + zenith_map_records(method, st.name, cam, s_f, calibration=cal)


def run_calibration(ctx: Context) -> None:
    for st in ctx.obs.stations:
        recs = _guard(ctx, "calibration", ctx.options.method, st.name, lambda st=st: _calibrate_station(ctx, st))
        if recs is None:
            ctx.failures[st.name] = ctx.records[-1]["reason"]


def _heading_source(cal) -> str:
    return str((getattr(cal, "diagnostics", {}) or {}).get("heading_source", ""))


def _joined(cal, other: str) -> bool:
    """Whether ``cal``'s heading was joined with station ``other``'s by :func:`run_pair_heading`."""
    diag = getattr(cal, "diagnostics", {}) or {}
    return _heading_source(cal).startswith("sun+pair") and other in (diag.get("calibration_cross_covariance") or {})


def _relative_fit(args: tuple, kw: dict, *, max_turn_deg: float, starts_deg: tuple, dof: int = 3):
    """A station's turn against a partner's view: keypoints on a common sky plane first, whose matches do
    not depend on the heading they are made with (one solution); where they are too few (untextured or
    few clouds, small images), the outline fit from ``starts_deg``, whose matches do, the starts'
    spread in its sigma.

    ``args``/``kw``: the positional and keyword arguments both fits share. Returns the
    :class:`~allsky_core.calibration.relative.PartnerHeading` and the diagnostics naming the fit
    (``relative_fit``, ``keypoint_fit_failure``).
    """
    from allsky_core.calibration.relative import heading_from_partner  # noqa: PLC0415
    from allsky_core.calibration.relative_keypoints import heading_from_keypoints  # noqa: PLC0415

    try:
        res = heading_from_keypoints(*args, **kw, dof=dof, max_turn_deg=max_turn_deg)
        failure = None
    except NoDetectionError as exc:
        failure = str(exc)
        res = heading_from_partner(*args, **kw, starts_deg=starts_deg)
    return res, {"relative_fit": res.diagnostics.get("fit", "outlines"), "keypoint_fit_failure": failure}


def _partner_heading(ctx: Context, st) -> list:
    """Replace a compass heading by one from a partner station's view (``allsky_core.calibration.relative``).

    The partner is the first other station whose heading came from the sun and whose first frame
    was taken at the same time. When the partner heading's sigma is below the compass's, the
    station's calibration records (method ``<m>+compass``) are replaced by the new calibration's
    (``<m>+partner``) and its compass heading stays as a record of method
    ``<m>+compass_replaced``, so that the report scores both. Otherwise (few clouds, small images)
    the compass heading stays and the partner's is recorded as ``<m>+partner_unused``.
    """
    cal = ctx.calibrations[st.name]
    partner = next((o for o in ctx.obs.stations if o.name != st.name and o.name in ctx.calibrations
                    and _heading_source(ctx.calibrations[o.name]).startswith("sun")
                    and simultaneous(o.frames[0].utc, st.frames[0].utc)), None)
    if partner is None:
        raise NoDetectionError(f"station {st.name}: no station with a sun heading imaged the sky at "
                               f"{st.frames[0].utc}; the compass heading stays")
    compass_sigma = _heading_sigma(cal) or COMPASS_SIGMA_DEG
    args = (st.frames[0].image, cal, partner.frames[0].image, ctx.calibrations[partner.name],
            _position(st), _position(partner))
    kw = dict(segmentation=ctx.main_segmentation, utc=st.frames[0].utc,
              sun_exclusion_deg=ctx.options.sun_exclusion_deg, partner_name=partner.name)
    # the outline fit from starts over the compass's 95 % range (PARTNER_START_SIGMAS)
    starts = tuple(min(max(k * compass_sigma, -PARTNER_START_REACH_DEG), PARTNER_START_REACH_DEG)
                   for k in PARTNER_START_SIGMAS)
    res, fit = _relative_fit(args, kw, max_turn_deg=max(10.0, 3.0 * compass_sigma), starts_deg=starts, dof=1)
    old = [r for r in ctx.records if r["estimator"] == "calibration" and r["station"] == st.name
           and str(r["method"]).endswith("+compass")]
    base = str(old[0]["method"])[: -len("+compass")] if old else ctx.options.method
    diag = {"partner": partner.name, "turn_deg": res.turn_deg, "sigma_turn_deg": res.sigma_turn_deg,
            **fit, **res.diagnostics}
    if not res.sigma_deg < compass_sigma:
        diag["reason"] = (f"sigma {res.sigma_deg:.2f} deg is not below the compass's {compass_sigma:.2f} deg: "
                          "the compass heading stays")
        return [record("calibration", f"{base}+partner_unused", "heading_deg", st.name, res.heading_deg,
                       res.sigma_deg, diagnostics=diag)]
    dropped = {id(r) for r in old}
    ctx.records[:] = [r for r in ctx.records if id(r) not in dropped]
    replaced = [dict(r, method=f"{base}+compass_replaced") for r in old if r["quantity"] == "heading_deg"]
    ctx.calibrations[st.name] = res.calibration
    recs = _calibration_records(st, res.calibration, f"{base}+partner")
    for r in recs:
        if r["quantity"] == "heading_deg":
            r["diagnostics"] = dict(r.get("diagnostics") or {}, **diag)
            if r.get("sigma") is None and math.isfinite(float(res.sigma_deg)):
                # the partner fit's own sigma where the new calibration carries no covariance
                r.update(sigma=float(res.sigma_deg), sigma_source="partner_fit",
                         ci95=[r["estimate"] - Z95 * float(res.sigma_deg), r["estimate"] + Z95 * float(res.sigma_deg)])
    return recs + replaced


def run_partner_heading(ctx: Context) -> None:
    """Stations whose heading fell back on the compass take it from a partner's view instead (``auto`` only,
    with ``partner_heading`` on)."""
    if ctx.options.method != "auto" or not ctx.options.partner_heading:
        return
    for st in ctx.obs.stations:
        cal = ctx.calibrations.get(st.name)
        if cal is None or not _heading_source(cal).startswith("compass"):
            continue
        _guard(ctx, "calibration", f"{ctx.options.method}+partner", st.name,
               lambda st=st: _partner_heading(ctx, st), quantity="heading_deg")




#: The sun headings and the partner fit are combined only when their misclosure is within this
#: many of its combined sigmas; beyond, one of the three is wrong and the suns' headings stay [-].
PAIR_MISCLOSURE_Z_MAX = 3.0

#: Starts of a compass heading's partner fit (outline matches), in compass sigmas: its 95 % range, a
#: sigma apart. Two of a few clouds' outlines can make two self-consistent turns: on the integrity
#: study's 256 px run of seeds 2951-3010 (rl2980 B, baseline 1 km, three clouds) a fit from the compass
#: heading, 8 deg off (2.6 of its sigmas), found its own start again (7.4 deg off at sigma 0.80: z 9.2,
#: flagged ok) from every start within one sigma of it; from -1.5 sigma and beyond it found the truth
#: (0.9 deg off) [-].
PARTNER_START_SIGMAS = (-Z95, -1.0, 0.0, 1.0, Z95)
#: Furthest start of a compass heading's partner fit: the fit's search range [deg].
PARTNER_START_REACH_DEG = 10.0

#: The pair's partner fit starts from the sun headings and from this many of their relative
#: heading's sigmas either side (at most half the fit's search range), so that a sky whose few
#: clouds give the matching several self-consistent turns shows them in the sigma [-].
PAIR_START_SIGMAS = 1.0


def joint_pair_headings(a_deg: float, sigma_a_deg: float, b_deg: float, sigma_b_deg: float, relative_deg: float,
                        sigma_relative_deg: float):
    """Two stations' headings from their own (sun) headings and a measured relative heading.

    Weighted least squares on ``x, y`` with the observations ``x = a``, ``y = b`` and
    ``y - x = relative`` (each with its sigma): the suns fix the pair's common rotation, the
    partner fit (the epipolar geometry of the same clouds) fixes the difference, which is what
    a short baseline's cloud heights depend on.

    Returns
    -------
    x_deg, y_deg : float
        The two headings [deg] (``y`` near ``b``, not wrapped).
    cov : ndarray of shape (2, 2)
        Their covariance [deg²].
    """
    d = (b_deg - a_deg - relative_deg + 180.0) % 360.0 - 180.0  # misclosure, wrapped
    b_deg = a_deg + relative_deg + d
    A = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 1.0]])
    w = np.array([sigma_a_deg, sigma_b_deg, sigma_relative_deg], float) ** -2.0
    obs = np.array([a_deg, b_deg, relative_deg])
    N = A.T @ (w[:, None] * A)
    cov = np.linalg.inv(N)
    x = cov @ (A.T @ (w * obs))
    return float(x[0]), float(x[1]), cov


def _with_cross_covariance(cal, other: str, cross):
    """``cal`` with its calibration's cross-covariance with station ``other`` (6x6, rows its own parameters)
    in its diagnostics (``calibration_cross_covariance``).

    The downstream propagation (:func:`allsky_core.pipeline.uncertainty.calibration_cross_covariance`)
    reads it, so that two headings (and tilts) fitted together reach the base by their difference's sigma.
    """
    diag = dict(getattr(cal, "diagnostics", None) or {})
    cc = dict(diag.get("calibration_cross_covariance") or {})
    cc[other] = np.asarray(cross, float).tolist()
    diag["calibration_cross_covariance"] = cc
    return dataclasses.replace(cal, diagnostics=diag) if dataclasses.is_dataclass(cal) else cal


def _with_heading_covariance(cal, other: str, cov_deg2: float):
    """:func:`_with_cross_covariance` with the headings' covariance alone [deg²]."""
    c = np.zeros((6, 6))
    c[3, 3] = float(cov_deg2)
    return _with_cross_covariance(cal, other, c)


def _set_tilt_covariance(cal, cov2):
    """``cal`` with its (tilt_east_deg, tilt_north_deg) covariance set to ``cov2``, uncorrelated with the rest."""
    names = list(getattr(cal, "parameter_names", ()) or ())
    if "tilt_east_deg" not in names or "tilt_north_deg" not in names:
        return cal
    j, k = names.index("tilt_east_deg"), names.index("tilt_north_deg")
    c = np.array(cal.covariance, float)
    for i in (j, k):
        c[i, :] = 0.0
        c[:, i] = 0.0
    c[np.ix_([j, k], [j, k])] = np.asarray(cov2, float)
    return dataclasses.replace(cal, covariance=c)


def _tilt_cov(cal) -> np.ndarray:
    """2x2 covariance of (tilt_east_deg, tilt_north_deg) of a calibration, zeros where it has none [deg²]."""
    try:
        from allsky_core.uncertainty.chain import calibration_covariance  # noqa: PLC0415

        c = np.asarray(calibration_covariance(cal), float)[4:6, 4:6]
        return np.where(np.isfinite(c), c, 0.0)
    except Exception:  # noqa: BLE001 (a plain camera)
        return np.zeros((2, 2))


def _pair_heading(ctx: Context, ref, st) -> list:
    """Replace two sun headings by their joint estimate with the partner fit's relative heading."""
    from allsky_core.calibration.relative import _turned_calibration  # noqa: PLC0415

    cal_a, cal_b = ctx.calibrations[ref.name], ctx.calibrations[st.name]
    s_a, s_b = _heading_sigma(cal_a), _heading_sigma(cal_b)
    if s_a is None or s_b is None:
        raise InputError(f"stations {ref.name}/{st.name}: a sun heading without a sigma")
    args = (st.frames[0].image, cal_b, ref.frames[0].image, cal_a, _position(st), _position(ref))
    kw = dict(segmentation=ctx.seg(st.name), utc=st.frames[0].utc, sun_exclusion_deg=ctx.options.sun_exclusion_deg,
              partner_heading_sigma_deg=0.0, partner_name=ref.name)
    off = min(PAIR_START_SIGMAS * math.hypot(s_a, s_b), 5.0)
    res, fit = _relative_fit(args, kw, max_turn_deg=max(10.0, 3.0 * math.hypot(s_a, s_b)),
                             starts_deg=(-off, 0.0, off))
    h_a, h_b = cal_a.camera.mount.heading_deg, cal_b.camera.mount.heading_deg
    rel = h_b + res.turn_deg - h_a
    # With the 3-DOF keypoint fit, B's tilt becomes A's plus the fitted relative tilt (about east and
    # north: tilt_east += w_north, tilt_north -= w_east), with A's tilt covariance shared by both.
    rd = res.diagnostics
    tilt_cross = None
    if rd.get("fit") == "keypoints" and rd.get("dof") == 3 and rd.get("sigma_relative_tilt_deg"):
        s_we, s_wn = rd["sigma_relative_tilt_deg"]
        tilt_cross = _tilt_cov(cal_a)
    x, y, cov = joint_pair_headings(h_a, s_a, h_b, s_b, rel, res.sigma_turn_deg)
    sx, sy = math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1])
    misclosure = ((h_b - h_a - rel + 180.0) % 360.0) - 180.0
    diag = {"partner": ref.name, "sun_heading_deg": h_b, "sun_heading_sigma_deg": s_b,
            "partner_sun_heading_deg": h_a, "partner_sun_heading_sigma_deg": s_a,
            "relative_heading_deg": rel, "sigma_relative_deg": res.sigma_turn_deg,
            "correlation": float(cov[0, 1] / (sx * sy)), "misclosure_deg": misclosure,
            "misclosure_z": misclosure / math.sqrt(s_a ** 2 + s_b ** 2 + res.sigma_turn_deg ** 2),
            **fit, "heading_covariance_deg2": float(cov[0, 1]), "relative_tilt_applied": False,
            **{k: v for k, v in res.diagnostics.items()
               if k in ("n_clouds", "n_inliers", "rounds", "converged", "jump", "starts", "sigma_statistical_deg",
                        "sigma_fixed_point_deg", "sigma_starts_deg", "n_blocks", "sigma_least_squares_deg",
                        "sigma_jackknife_deg", "sigma_model_deg", "turn_3dof_deg", "relative_tilt_deg", "dof",
                        "sigma_relative_tilt_deg")}}
    sun_rel_sigma = math.hypot(s_a, s_b)
    reason = None
    if not res.sigma_turn_deg < sun_rel_sigma:
        reason = (f"the partner fit's relative heading (sigma {res.sigma_turn_deg:.2f} deg) is no better than the "
                  f"two sun headings' ({sun_rel_sigma:.2f} deg)")
    elif abs(diag["misclosure_z"]) > PAIR_MISCLOSURE_Z_MAX:
        reason = (f"the partner fit and the two sun headings disagree by {misclosure:+.2f} deg "
                  f"(z = {diag['misclosure_z']:+.1f}, more than {PAIR_MISCLOSURE_Z_MAX:g}): one of them is wrong")
    if reason is not None:
        return [record("calibration", f"{ctx.options.method}+pair_unused", "heading_deg", st.name, y, sy,
                       diagnostics={**diag, "reason": reason})]
    # A search that ended with its bracket still open (the matching's turn jumps across its root) is
    # used with the jump in its sigma, and says so.
    d = res.diagnostics
    flag = ("" if d.get("converged", True) else ", search not converged: its bracket in the sigma") + (
        ", no fixed point: the jump of the matching's turn in the sigma" if d.get("jump") else "")
    src = f"sun+pair (with {ref.name}: relative heading {rel:.2f} +- {res.sigma_turn_deg:.2f} deg{flag})"
    cal_a_new = _turned_calibration(cal_a, x - h_a, sx, src.replace(ref.name, st.name))
    cross = np.zeros((6, 6))  # rows A's parameters, columns B's (chain.CALIBRATION_PARAMETERS order)
    if tilt_cross is not None:
        from allsky_core.calibration.relative_keypoints import tilted_calibration  # noqa: PLC0415
        from allsky_core.uncertainty.chain import calibration_covariance  # noqa: PLC0415

        cal_b = tilted_calibration(cal_b, rd["relative_rotation_rad"], np.zeros((2, 2)),
                                   f"sun+pair (relative tilt from the keypoints with {ref.name})")
        diag["relative_tilt_applied"] = True
    turn_b = (y - cal_b.camera.mount.heading_deg + 180.0) % 360.0 - 180.0
    cal_b_new = _turned_calibration(cal_b, turn_b, sy, src)
    if tilt_cross is not None:
        # B's tilt = A's tilt + the relative tilt: its covariance A's plus the fit's, and its
        # covariance with every parameter of A that of A's tilt (a linear model, so the joint
        # covariance stays positive semi-definite).
        ca6 = np.asarray(calibration_covariance(cal_a_new), float)
        ca6 = np.where(np.isfinite(ca6), ca6, 0.0)
        cross[:, 4:6] = ca6[:, 4:6]
        cal_b_new = _set_tilt_covariance(cal_b_new, ca6[4:6, 4:6] + np.diag([s_wn**2, s_we**2]))
    cross[3, 3] = float(cov[0, 1])
    ctx.calibrations[ref.name] = _with_cross_covariance(cal_a_new, st.name, cross)
    ctx.calibrations[st.name] = _with_cross_covariance(cal_b_new, ref.name, cross.T)
    out = []
    for s, cal in ((ref, ctx.calibrations[ref.name]), (st, ctx.calibrations[st.name])):
        old = [r for r in ctx.records if r["estimator"] == "calibration" and r["station"] == s.name
               and r["status"] == "ok" and not str(r["method"]).endswith(("_sun_rejected", "+sun_only"))]
        base = str(old[0]["method"]) if old else ctx.options.method
        dropped = {id(r) for r in old}
        ctx.records[:] = [r for r in ctx.records if id(r) not in dropped]
        out += [dict(r, method=f"{base}+sun_only") for r in old if r["quantity"] == "heading_deg"]
        recs = _calibration_records(s, cal, base)
        for r in recs:
            if r["quantity"] == "heading_deg":
                r["diagnostics"] = dict(r.get("diagnostics") or {}, **diag)
        out += recs
    return out


def run_pair_heading(ctx: Context) -> None:
    """Where two stations both have a sun heading, their relative heading comes from the partner fit too.

    At a short baseline the cloud heights follow the two cameras' relative heading (1-2 deg at
    100 m move a base at 800 m by 20-40 %), which two independent sun headings give only to
    their combined sigma (3.8 deg each on the real WAHRSIS pair, the sun 15 deg from the zenith).
    The first station with a sun heading is the partner of every other one imaged at the same
    time; where the partner fit's relative heading is better than the two suns' and agrees with
    them (misclosure within :data:`PAIR_MISCLOSURE_Z_MAX` sigmas; otherwise an
    ``<m>+pair_unused`` record says why), their headings become the joint estimate of
    :func:`joint_pair_headings` (the
    station's calibration records keep their method, the heading's diagnostics say
    ``sun+pair`` and hold the fit; the sun-only headings stay as ``<m>+sun_only``; a failed
    fit is a failed ``<m>+pair`` record and the sun headings stay). ``auto`` only, with the
    ``pair_heading`` option on (off by default, see :class:`~allsky_core.pipeline.context.EstimateOptions`;
    on for the WAHRSIS campaign) and where the pair's calibrations are not joined already.

    The relative heading comes from textured keypoints on a common sky plane
    (:func:`~allsky_core.calibration.relative_keypoints.heading_from_keypoints`); where they are too
    few or clustered, from the outline fit (:func:`~allsky_core.calibration.relative.heading_from_partner`,
    three starts); ``relative_fit`` in the diagnostics says which. The two joint headings are
    strongly correlated (a common turn of both is as uncertain as the suns, their difference
    as the relative heading): their covariance goes into each calibration's diagnostics
    (``heading_covariance_deg2``) and the base propagation
    (:func:`allsky_core.pipeline.uncertainty.stereo_common_uncertainty`) carries it, so a base's
    sigma follows the relative heading's sigma, not the absolute ones.
    """
    if ctx.options.method != "auto" or not ctx.options.pair_heading:
        return
    sun = [s for s in ctx.obs.stations if s.name in ctx.calibrations
           and _heading_source(ctx.calibrations[s.name]).startswith("sun")]
    if len(sun) < 2:
        return
    ref = sun[0]
    for st in sun[1:]:
        if not simultaneous(st.frames[0].utc, ref.frames[0].utc):
            continue
        if _joined(ctx.calibrations[ref.name], st.name) and _joined(ctx.calibrations[st.name], ref.name):
            continue  # joined already (a calibration.json of ``allsky calibrate``, see
            # allsky_core.pipeline.estimate.pair_calibrations)
        _guard(ctx, "calibration", f"{ctx.options.method}+pair", st.name,
               lambda st=st: _pair_heading(ctx, ref, st), quantity="heading_deg")
