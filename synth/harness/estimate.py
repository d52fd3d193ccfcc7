"""The estimate pipeline behind ``allsky estimate``: every available estimator on one scene.

Input is a :class:`~synth.harness.observation.SceneObservation` (images and
``observation.json`` only, built by :func:`~synth.harness.observation.load_observation`,
which cannot open ``truth/``). Output is an ``allsky-estimates/1`` document
(``/tmp``-free: see ``docs/formats.md`` and :mod:`synth.harness.records`).

Estimators, in order (each one that fails on this scene becomes a record with
``status = "failed"`` and the reason):

1. calibration per station (``allsky_core.calibration.auto_calibrate`` with the station's
   other frames as ``extra_frames``, or the thesis's method with ``method = "thesis"``); a sun
   heading that contradicts the compass reading of the north-up mount is recorded as
   ``<method>_sun_rejected`` (and scored) and the other estimators get the compass mount
   (:func:`compass_gate`); a station whose heading fell back on the compass (sun hidden or
   rejected) then takes it from a partner station with a sun heading, through the epipolar
   constraint on their matched clouds (``allsky_core.calibration.relative``, method
   ``<m>+partner``; the compass heading stays as ``<m>+compass_replaced``), where that heading's
   sigma is below the compass's (``auto`` only);
2. one segmentation per frame (default ``clear_sky_fit``, with the camera and the SPA sun),
   shared by every estimator below (:mod:`synth.harness.masks`);
3. cloud base from two cameras, per station pair (``allsky_core.geometry``);
4. cloud base from one camera, per station with 2+ frames and a measured wind;
5. cloud base from the network, with 3+ stations;
6. cloudiness per station and frame (``allsky_core.cloudiness.analyse_cloudiness``) with the
   main segmentation and, for comparison, ``compare_segmentations`` (HYTA, R/B, the thesis's HSV rule);
7. geo-referenced cloud position and width at the estimated base;
8. cloud top height.

The geometry estimators get the frame's UTC so that the circumsolar disc is cut from their
cloud masks (cloud bases only, see :class:`EstimateOptions`). Every cloud-base, position and
width record's sigma and ci95 combine the estimator's own spread with each station's
calibration covariance (:mod:`synth.harness.uncertainty`); ``sigma_source`` names the parts.
"""

from __future__ import annotations

import dataclasses
import importlib
import itertools
import math
import time
from pathlib import Path

import numpy as np

from allsky_core.errors import InputError, NoDetectionError, NoOverlapError
from synth.harness.observation import SceneObservation, load_observation
from synth.harness.records import ESTIMATES_FORMAT, _num, failed, record

#: Heading of the nominal mount (north at the image top, docs/conventions.md) [deg].
NOMINAL_HEADING_DEG = 0.0

#: Heading accuracy of a compass-aligned mount, used when the sun is hidden (thesis section 3.1.1) [deg].
COMPASS_SIGMA_DEG = 1.0

#: Estimator presets of the ``method`` option.
METHOD_PRESETS = ("auto", "thesis", "level")


@dataclasses.dataclass(frozen=True)
class EstimateOptions:
    """Choices of the estimate pipeline.

    Parameters
    ----------
    method : str
        ``"auto"``: our calibration (horizon circle, nominal projection family, heading
        from the sun) and our geometry estimators. ``"thesis"``: the thesis's estimators,
        which assume an equidistant lens with 180 deg over the inscribed square's diagonal
        and apply the 1.25 factor (thesis section 3.1.2, appendix A lines 21-26, ``cldbase2``).
        ``"level"``: our geometry estimators on the field team's assumed mount: the nominal
        projection on the detected image circle, a level, north-up camera (:func:`level_calibrate`;
        the thesis's mounting, section 3.1.1), so a levelling or heading error reaches every estimate.
    segmentation : str
        Cloud segmentation method for the cloud fraction and for the cloud masks every
        geometry estimator uses. ``clear_sky_fit`` (default) fits the clear sky's R/B to
        the frame by zenith and sun angle and needs the camera and the sun position (SPA),
        so the pipeline segments each frame once (:mod:`synth.harness.masks`). HYTA's
        bimodality test fails on clear skies (the zenith-to-horizon colour gradient) and
        over-states cloud fraction by +17..+27 points in the studies; it stays available.
    zenith_max_deg : float
        Horizon cut for cloud fraction and cloud selection [deg].
    compare_segmentations : tuple of str
        Further segmentation methods whose cloud fraction is recorded (and scored) next to
        the main one, so that every report shows their errors (the thesis's HSV rule included).
    sun_exclusion_deg : float
        Radius of the disc around the sun (SPA) removed from the cloud-base estimators' cloud
        masks: circumsolar glare segments as cloud but has no parallax [deg].
    sun_exclusion_location_deg : float
        The same for cloud location, width and top (0 = none). A cloud that reaches into the
        disc is cut there, so its footprint centroid and widths are wrong: on the reference pair
        ``equidistant-1000`` a cloud 7 deg from the sun seen from B was located 55 % short and
        70 % narrow with 20 deg, 5 % and 2 % (Feret) without; ``clear_sky_fit`` models the
        circumsolar sky, so glare is not taken for cloud there [deg].
    location_split : str
        How cloud location and width split a cloud region in which several clouds touch
        (``allsky_core.geometry._common.SPLIT_METHODS``): ``"watershed"`` (default) cuts it at
        necks of the distance transform; ``"none"`` keeps each connected region whole. On the
        small lens-comparison renders the watershed took the median distance error from
        11.3 % to 5.9 % and the eq. 2.4 width error from 13.8 % to 7.6 %, with no cloud cut in
        two; the cloud-base estimators keep whole regions (their outline statistics got worse
        on the split parts: plane sweep 1.8 -> 2.1 % median).
    partner_heading : bool
        Let a station whose heading fell back on the compass take it from a partner station with
        a sun heading (``auto`` only; :func:`run_partner_heading`); False keeps the compass.
    """

    method: str = "auto"
    segmentation: str = "clear_sky_fit"
    zenith_max_deg: float = 70.0
    compare_segmentations: tuple = ("hyta", "rbr", "hsv_thesis")
    sun_exclusion_deg: float = 20.0
    sun_exclusion_location_deg: float = 0.0
    location_split: str = "watershed"
    partner_heading: bool = True

    def __post_init__(self):
        if self.method not in METHOD_PRESETS:
            raise InputError(f"method: unknown estimator preset {self.method!r}; expected one of {METHOD_PRESETS}")
        from allsky_core.geometry._common import SPLIT_METHODS  # noqa: PLC0415

        if self.location_split not in SPLIT_METHODS:
            raise InputError(f"location_split: expected one of {SPLIT_METHODS}, got {self.location_split!r}")
        if not isinstance(self.partner_heading, (bool, np.bool_)):
            raise InputError(f"partner_heading: expected true or false, got {self.partner_heading!r}")
        if not 0 < self.zenith_max_deg <= 90:
            raise InputError(f"zenith_max_deg: expected 0 < value <= 90 deg, got {self.zenith_max_deg!r}")
        for name in ("sun_exclusion_deg", "sun_exclusion_location_deg"):
            v = getattr(self, name)
            if not 0 <= v < 90:
                raise InputError(f"{name}: expected 0 <= value < 90 deg, got {v!r}")
        from allsky_core.cloudiness import METHODS  # noqa: PLC0415

        segs = (self.segmentation, *self.compare_segmentations)
        bad = [m for m in segs if m not in METHODS or m == "csl"]
        if bad:
            raise InputError(f"segmentation: unknown or unusable method(s) {bad}; expected some of "
                             f"{sorted(m for m in METHODS if m != 'csl' and not m.startswith('harness'))}")
        object.__setattr__(self, "compare_segmentations", tuple(self.compare_segmentations))

    @classmethod
    def from_dict(cls, d: dict | None) -> "EstimateOptions":
        d = dict(d or {})
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise InputError(f"estimate options: unknown keys {sorted(unknown)}")
        return cls(**d)


@dataclasses.dataclass
class Context:
    """Shared state of one pipeline run (mutable, local to :func:`estimate_scene`)."""

    obs: SceneObservation
    options: EstimateOptions
    positions_enu_m: dict
    calibrations: dict = dataclasses.field(default_factory=dict)
    failures: dict = dataclasses.field(default_factory=dict)
    cloud_masks: dict = dataclasses.field(default_factory=dict)
    #: station -> location records of whole (unsplit) cloud regions, the cloud top's anchors
    top_anchors: dict = dataclasses.field(default_factory=dict)
    cloudiness: dict = dataclasses.field(default_factory=dict)
    thesis: dict = dataclasses.field(default_factory=dict)
    cloud_bases: list = dataclasses.field(default_factory=list)
    records: list = dataclasses.field(default_factory=list)
    timing_s: dict = dataclasses.field(default_factory=dict)
    seg_names: dict = dataclasses.field(default_factory=dict)
    frame_masks: object = None

    def seg(self, station: str) -> str:
        """Segmentation name to pass to the geometry estimators for ``station``'s frames."""
        return self.seg_names.get(station, self.main_segmentation)

    @property
    def main_segmentation(self) -> str:
        """The segmentation of the cloud masks and the main cloud fraction.

        The ``thesis`` preset keeps it too: its geometry then differs from ours only by the
        thesis's lens model (equidistant, 180 deg over the crop diagonal, 1.25 factor), which is
        what the thesis-reproduction study isolates; the thesis's HSV rule, which takes
        about half of a clear sky for cloud on the renders, is scored as a cloud fraction
        (``compare_segmentations``) and still drives the thesis's own ``cldbase2`` matching.
        """
        return self.options.segmentation

    def geo_kw(self, st, frame: int = 0, location: bool = False) -> dict:
        """``utc`` (and sun-disc radius) for the geometry estimators' circumsolar exclusion."""
        r = self.options.sun_exclusion_location_deg if location else self.options.sun_exclusion_deg
        return {"utc": st.frames[frame].utc, "sun_exclusion_deg": r}

    def scene_base(self, station: str | None = None):
        """The best scene-level cloud-base record involving ``station`` (network, then pairs), or None."""
        order = ("network_sparse", "plane_sweep", "stereo_sparse", "thesis_cldbase2", "one_camera_tracking",
                 "thesis_camera_one_camera_tracking")
        cands = [r for r in self.cloud_bases if r.get("cloud") == "scene"
                 and (station is None or station in str(r["station"]).split("+"))]
        cands.sort(key=lambda r: (r["estimator"] != "cloud_base_network",
                                  order.index(r["method"]) if r["method"] in order else 99))
        return cands[0] if cands else None

    def camera(self, station: str):
        cal = self.calibrations.get(station)
        if cal is None:
            raise InputError(f"station {station}: no calibration ({self.failures.get(station, 'not run')})")
        return cal


def _module(name: str):
    """Import an estimator module; None when it is not part of this installation."""
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name and (exc.name == name or name.startswith(exc.name)):
            return None
        raise


def _guard(ctx: Context, estimator: str, method: str, station: str, fn, *, quantity=None):
    """Run ``fn() -> list of records``; on failure append a failed record with the reason."""
    t0 = time.perf_counter()
    try:
        recs = fn()
    except Exception as exc:  # noqa: BLE001 (every failure is recorded, never dropped)
        ctx.records.append(failed(estimator, method, station, exc, quantity=quantity))
        recs = None
    key = f"{estimator}/{method}/{station}"
    ctx.timing_s[key] = ctx.timing_s.get(key, 0.0) + time.perf_counter() - t0
    if recs is not None:
        if not recs:
            ctx.records.append(failed(estimator, method, station, "estimator returned no values", quantity=quantity))
        ctx.records.extend(recs)
    return recs


# -- 1. calibration ------------------------------------------------------------------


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


def compass_gate(cal, compass_heading_deg: float = NOMINAL_HEADING_DEG, compass_sigma_deg: float = COMPASS_SIGMA_DEG):
    """The compass-mount calibration when the sun's heading contradicts the compass, else None.

    A zero-click heading from a misdetected sun (a bright cloud edge taken for the sun) can be
    off by tens of degrees with a small sigma. The field team knows the mount's compass
    reading (north-up, +-1 deg, thesis section 3.1.1); a sun heading further from it than
    ``max(COMPASS_GATE_MIN_DEG, COMPASS_GATE_SIGMAS x sqrt(sigma_sun^2 + sigma_compass^2))`` is
    rejected and the mount becomes the compass heading on a level mount (tilt 0 +-
    ``LEVEL_SIGMA_DEG`` per component); lens parameters and their covariance are kept.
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
    mount = mount_from_angles(compass_heading_deg % 360.0, 0.0, 0.0)
    cov = np.array(cal.covariance, float, copy=True)
    params = np.array(cal.parameters, float, copy=True)
    for n, val, sig in (("heading_deg", compass_heading_deg % 360.0, compass_sigma_deg),
                        ("tilt_east_deg", 0.0, LEVEL_SIGMA_DEG), ("tilt_north_deg", 0.0, LEVEL_SIGMA_DEG)):
        if n in names:
            i = names.index(n)
            params[i] = val
            cov[i, :] = 0.0
            cov[:, i] = 0.0
            cov[i, i] = sig ** 2
    diag = {**(getattr(cal, "diagnostics", {}) or {}),
            "heading_source": f"compass (sun heading {cal.camera.mount.heading_deg:.1f} deg rejected: "
                              f"{diff:+.1f} deg from the compass, gate {gate:.1f} deg)",
            "tilt_source": "level mount prior (sun solution rejected)", "compass_gate_deg": gate}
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


def _calibrate_station(ctx: Context, st) -> list:
    from synth.harness.records import camera_quantities  # noqa: PLC0415

    fr = st.frames[0]
    if ctx.options.method == "thesis":
        tc, pts = thesis_calibrate(fr.image, st.lens_spec, return_points=True)
        cam = tc.corrected_camera
        ctx.calibrations[st.name] = cam
        ctx.thesis[st.name] = tc
        q = camera_quantities(tc.camera)
        # The thesis had no least-squares precision: the circle fit's scatter gives the centre and
        # radius sigma, the compass was +-1 deg (section 3.1.1), the mount is taken as level (+-1 deg).
        s_c, s_r = circle_fit_sigmas(pts, tc.circle_cx, tc.circle_cy, tc.circle_radius_px)
        g90 = float(tc.camera.lens.radius(math.pi / 2))
        s_h = None if s_r is None else s_r * g90 / tc.circle_radius_px
        sig = {"heading_deg": COMPASS_SIGMA_DEG, "zenith_u_px": s_c, "zenith_v_px": s_c, "horizon_radius_px": s_h,
               "tilt_deg": LEVEL_SIGMA_DEG}
        src = {"heading_deg": "compass", "tilt_deg": "level_prior"}
        diag = {"projection": "equidistant (assumed)", "deg_per_px": tc.deg_per_px, "n_horizon_points": len(pts),
                "correction_factor": tc.correction_factor, "circle_radius_px": tc.circle_radius_px}
        return [record("calibration", "thesis", k, st.name, v, sig.get(k),
                       sigma_source=src.get(k, "circle_fit"), diagnostics=diag)
                for k, v in q.items() if v is not None] + zenith_map_records(
                    "thesis", st.name, cam, sigma_scale_rel=None if s_r is None else s_r / tc.circle_radius_px)
    fn = level_calibrate if ctx.options.method == "level" else _calibration_function("auto_calibrate")
    args = (fr.image, dict(st.lens_spec), fr.utc, st.latitude_deg, st.longitude_deg, st.altitude_m)
    extra = [(f.image, f.utc) for f in st.frames[1:]]
    try:
        try:
            cal = fn(*args, extra_frames=extra)
        except TypeError as exc:  # an auto_calibrate without extra_frames
            if "extra_frames" not in str(exc):
                raise
            cal = fn(*args)
        method = str(getattr(cal, "method", "auto"))
    except NoDetectionError as exc:
        if "compass" not in str(exc):
            raise
        # The sun is hidden: fall back on the nominal north-up mount read with a compass
        # (+-1 deg, the thesis's digital compass, section 3.1.1).
        cal = fn(*args, compass_heading_deg=NOMINAL_HEADING_DEG, compass_sigma_deg=COMPASS_SIGMA_DEG)
        method = f"{getattr(cal, 'method', 'auto')}+compass"
    rejected = []
    gated = compass_gate(cal)
    if gated is not None:
        # The sun's heading contradicts the compass: it is recorded (and scored) as rejected, and
        # the other estimators get the compass mount.
        rejected = [record("calibration", f"{getattr(cal, 'method', 'auto')}_sun_rejected", k, st.name, v,
                           _tilt_sigma(cal, cal.camera.mount) if k == "tilt_deg" else _heading_sigma(cal),
                           diagnostics={"heading_source": (getattr(cal, "diagnostics", {}) or {}).get("heading_source"),
                                        "compass_heading_deg": NOMINAL_HEADING_DEG,
                                        "compass_gate_deg": gated.diagnostics.get("compass_gate_deg")})
                    for k, v in camera_quantities(cal.camera).items() if k in ("heading_deg", "tilt_deg")]
        cal = gated
        method = method if method.endswith("+compass") else f"{method}+compass"
    ctx.calibrations[st.name] = cal
    return _calibration_records(st, cal, method) + rejected


def _calibration_records(st, cal, method: str) -> list:
    """The records of a station's (auto or level) calibration: camera quantities and the zenith map."""
    from synth.harness.records import camera_quantities  # noqa: PLC0415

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
    sig = {"zenith_u_px": sd("cx"), "zenith_v_px": sd("cy"),
           "horizon_radius_px": None if s_f is None else s_f * g90,
           "heading_deg": sd("heading_deg"), "tilt_deg": _tilt_sigma(cal, cam.mount)}
    return [record("calibration", method, k, st.name, v, sig[k], diagnostics=diag) for k, v in q.items()
            if v is not None] + zenith_map_records(method, st.name, cam, s_f, calibration=cal)


def run_calibration(ctx: Context) -> None:
    for st in ctx.obs.stations:
        recs = _guard(ctx, "calibration", ctx.options.method, st.name, lambda st=st: _calibrate_station(ctx, st))
        if recs is None:
            ctx.failures[st.name] = ctx.records[-1]["reason"]


def _heading_source(cal) -> str:
    return str((getattr(cal, "diagnostics", {}) or {}).get("heading_source", ""))


def _partner_heading(ctx: Context, st) -> list:
    """Replace a compass heading by one from a partner station's view (``allsky_core.calibration.relative``).

    The partner is the first other station whose heading came from the sun and whose first frame
    was taken at the same time. When the partner heading's sigma is below the compass's, the
    station's calibration records (method ``<m>+compass``) are replaced by the new calibration's
    (``<m>+partner``) and its compass heading stays as a record of method
    ``<m>+compass_replaced``, so that the report scores both. Otherwise (few clouds, small images)
    the compass heading stays and the partner's is recorded as ``<m>+partner_unused``.
    """
    from allsky_core.calibration.relative import heading_from_partner  # noqa: PLC0415

    cal = ctx.calibrations[st.name]
    partner = next((o for o in ctx.obs.stations if o.name != st.name and o.name in ctx.calibrations
                    and _heading_source(ctx.calibrations[o.name]).startswith("sun")
                    and o.frames[0].utc == st.frames[0].utc), None)
    if partner is None:
        raise NoDetectionError(f"station {st.name}: no station with a sun heading imaged the sky at "
                               f"{st.frames[0].utc}; the compass heading stays")
    res = heading_from_partner(st.frames[0].image, cal, partner.frames[0].image, ctx.calibrations[partner.name],
                               _position(st), _position(partner), segmentation=ctx.main_segmentation,
                               utc=st.frames[0].utc, sun_exclusion_deg=ctx.options.sun_exclusion_deg,
                               partner_name=partner.name)
    old = [r for r in ctx.records if r["estimator"] == "calibration" and r["station"] == st.name
           and str(r["method"]).endswith("+compass")]
    base = str(old[0]["method"])[: -len("+compass")] if old else ctx.options.method
    diag = {"partner": partner.name, "turn_deg": res.turn_deg, "sigma_turn_deg": res.sigma_turn_deg,
            **res.diagnostics}
    compass_sigma = _heading_sigma(cal) or COMPASS_SIGMA_DEG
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


# -- 2. cloudiness -------------------------------------------------------------------

#: 1-sigma of the clear_sky_fit cloud fraction: its error on the rendered fixtures was
#: <= 2.3 percentage points (98.3-98.6 % pixel accuracy; allsky_core.cloudiness bench) [-].
CLEAR_SKY_FIT_SIGMA = 0.025

#: Floor of any cloud-fraction sigma (one percentage point) [-].
CLOUD_FRACTION_SIGMA_FLOOR = 0.01


#: Segmentation by name used when a camera-aware segmentation failed on a station.
FALLBACK_SEGMENTATION = "hyta"


def _segment_station(ctx: Context, st) -> None:
    """Segment every frame of a station once with the main method; register the masks."""
    from allsky_core.cloudiness import CAMERA_METHODS  # noqa: PLC0415
    from synth.harness.masks import segment_frame  # noqa: PLC0415

    method = ctx.main_segmentation
    cam = ctx.camera(st.name)
    for fr in st.frames:
        m = segment_frame(fr.image, cam, method, utc=fr.utc, latitude_deg=st.latitude_deg,
                          longitude_deg=st.longitude_deg, altitude_m=st.altitude_m)
        ctx.cloud_masks[(st.name, fr.index)] = m
        if method in CAMERA_METHODS:
            ctx.seg_names[st.name] = ctx.frame_masks.add(fr.image, m, method)


def run_segmentation(ctx: Context) -> None:
    """Segment every calibrated station's frames once; a failure is recorded and the station's
    estimators fall back on segmenting by name."""
    for st in ctx.obs.stations:
        if st.name not in ctx.calibrations:
            continue
        t0 = time.perf_counter()
        try:
            _segment_station(ctx, st)
        except Exception as exc:  # noqa: BLE001 (recorded, never dropped)
            ctx.records.append(failed("segmentation", ctx.main_segmentation, st.name, exc))
            from allsky_core.cloudiness import CAMERA_METHODS  # noqa: PLC0415

            if ctx.main_segmentation in CAMERA_METHODS:
                ctx.seg_names[st.name] = FALLBACK_SEGMENTATION
        key = f"segmentation/{ctx.main_segmentation}/{st.name}"
        ctx.timing_s[key] = ctx.timing_s.get(key, 0.0) + time.perf_counter() - t0


def _cloudiness_frame(ctx: Context, st, fr, method: str) -> list:
    cl = _module("allsky_core.cloudiness")
    if cl is None:
        raise InputError("allsky_core.cloudiness is not installed")
    cam = ctx.camera(st.name)
    kw = dict(zenith_max_deg=ctx.options.zenith_max_deg, utc=fr.utc, latitude_deg=st.latitude_deg,
              longitude_deg=st.longitude_deg, station_altitude_m=st.altitude_m)
    base = ctx.scene_base(st.name)
    if base is not None:
        kw["cloud_base_altitude_m"] = base["estimate"]
    res = cl.analyse_cloudiness(fr.image, cam, method=method, **kw)
    main = method == ctx.main_segmentation
    if main:
        ctx.cloudiness[(st.name, fr.index)] = res
        ref = None
    else:
        ref = ctx.cloudiness.get((st.name, fr.index))
    out = []
    for definition, frac in res.fractions.items():
        if main:
            # The validated method: its measured error on renders; others: their disagreement with it.
            sigma = CLEAR_SKY_FIT_SIGMA if method == "clear_sky_fit" else CLOUD_FRACTION_SIGMA_FLOOR
            source = "validation" if method == "clear_sky_fit" else "floor"
        elif ref is not None and definition in ref.fractions:
            sigma = max(CLOUD_FRACTION_SIGMA_FLOOR, abs(frac.cloud_fraction - ref.fractions[definition].cloud_fraction))
            source = f"difference_to_{ctx.main_segmentation}"
        else:
            sigma, source = CLOUD_FRACTION_SIGMA_FLOOR, "floor"
        out.append(record("cloudiness", method, "cloud_fraction", st.name, frac.cloud_fraction, sigma,
                          frame=fr.index, sigma_source=source,
                          diagnostics={"definition": definition, "okta": frac.okta, "main": main,
                                       "cloud_base_from": None if base is None else
                                       f"{base['estimator']}/{base['method']}",
                                       "thesis_cloudiness": frac.thesis_cloudiness,
                                       "n_cloud": frac.n_cloud, "n_clear": frac.n_clear}))
    return out


def run_cloudiness(ctx: Context) -> None:
    methods = [ctx.main_segmentation] + [m for m in ctx.options.compare_segmentations if m != ctx.main_segmentation]
    for st in ctx.obs.stations:
        for fr in st.frames:
            for method in methods:
                _guard(ctx, "cloudiness", method, st.name,
                       lambda st=st, fr=fr, method=method: _cloudiness_frame(ctx, st, fr, method))


# -- 3-5. cloud base ------------------------------------------------------------------


def _geometry(name: str):
    mod = _module(f"allsky_core.geometry.{name}")
    if mod is None:
        raise InputError(f"allsky_core.geometry.{name} is not installed")
    return mod


def _position(st) -> dict:
    return {"latitude_deg": st.latitude_deg, "longitude_deg": st.longitude_deg, "altitude_m": st.altitude_m}


def normalise(rec: dict, **defaults) -> dict:
    """Fill the harness fields (status, frame, ci95, sigma_source...) of a record made by an estimator."""
    from synth.harness.records import _num, ci95_from_sigma, jsonable  # noqa: PLC0415

    out = {"cloud": None, "frame": 0, "pixel": None, "blob": None, "diagnostics": {}, **defaults, **rec}
    out["status"] = "ok" if _num(out.get("estimate")) is not None else "failed"
    if out["status"] == "failed":
        out.setdefault("reason", "estimator returned no finite value")
    out["estimate"] = _num(out.get("estimate"))
    out["sigma"] = _num(out.get("sigma"))
    ci = out.get("ci95")
    if not ci or _num(ci[0]) is None or _num(ci[1]) is None:
        ci = ci95_from_sigma(out["estimate"], out["sigma"])
    out["ci95"] = ci
    out.setdefault("sigma_source", "estimator" if out["sigma"] is not None else "none")
    if out["sigma"] is None:
        out["sigma_source"] = "none"
    out["diagnostics"] = jsonable(out.get("diagnostics") or {})
    return out


def _result_records(ctx: Context, res, station: str, estimator: str = "cloud_base", stations=None) -> list:
    recs = [normalise(r) for r in res.records(station, estimator=estimator)]
    if stations:
        _add_calibration_sigma(ctx, recs, stations, res)
    for r in recs:
        if r["status"] == "ok" and r["quantity"] == "cloud_base_altitude_m":
            ctx.cloud_bases.append(r)
    return recs


def _thesis_crop(tc, image):
    """The thesis's square crop (appendix A lines 14-16) of an image, and its (u, v) offset [px]."""
    r1, r2, c1, c2 = tc.crop_matlab
    return image[r1 - 1:r2, c1 - 1:c2], np.array([c1 - 1, r1 - 1], float)


def _robust_median(values, name: str):
    from allsky_core.geometry._common import bootstrap_sigma  # noqa: PLC0415

    v = np.asarray(values, float)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size < 3:
        raise NoDetectionError(f"{name}: only {v.size} usable matched points; expected at least 3")
    med = np.median(v)
    mad = 1.4826 * np.median(np.abs(v - med))
    keep = v[np.abs(v - med) <= 3 * mad] if mad > 0 else v
    return float(np.median(keep)), float(bootstrap_sigma(keep, np.median)), float(mad), int(keep.size), int(v.size)


def _thesis_pair(ctx: Context, a, b) -> list:
    """The thesis's ``cldbase2`` (appendix C; 1.25 factor, equidistant 180 deg over the crop's diagonal).

    The thesis clicked one common point; here every SIFT match between the two square
    crops (no geometric check: the thesis model has none) gives one ``cldbase2`` value and
    the median over the matches, after a 3-MAD outlier cut, is the scene's cloud base.
    """
    two = _geometry("cloudbase_two")
    one = _geometry("cloudbase_one")
    feats = _geometry("features")
    from allsky_core.cloudiness import segment  # noqa: PLC0415

    ta, tb = ctx.thesis[a.name], ctx.thesis[b.name]
    ca, off_a = _thesis_crop(ta, a.frames[0].image)
    cb, _ = _thesis_crop(tb, b.frames[0].image)
    if ca.shape != cb.shape:
        raise InputError(f"thesis crops differ in size: {ca.shape[:2]} at {a.name}, {cb.shape[:2]} at {b.name}")
    seg = "hsv_thesis"
    m = feats.sift_matches(ca, cb, segment(ca, seg), segment(cb, seg))
    inc = one.thesis_inclination_map(*ca.shape[:2])
    baseline = float(np.linalg.norm(ctx.positions_enu_m[b.name] - ctx.positions_enu_m[a.name]))
    vals = []
    for p1, p2 in zip(m.pixels_a, m.pixels_b):
        try:
            vals.append(two.thesis_cldbase2(p1, p2, baseline, inc)[0])
        except InputError:
            continue
    med, sig, mad, n_keep, n = _robust_median(vals, "thesis cldbase2")
    rec = record("cloud_base", "thesis_cldbase2", "cloud_base_altitude_m", f"{a.name}+{b.name}",
                 med + a.altitude_m, sig, cloud="scene", sigma_source="bootstrap",
                 diagnostics={"n_matches": len(m), "n_points": n, "n_kept": n_keep, "mad_m": mad,
                              "factor": ta.correction_factor, "crop_offset_px": off_a.tolist()})
    ctx.cloud_bases.append(rec)
    return [rec]


def run_cloud_base_two_camera(ctx: Context) -> None:
    for a_name, b_name in pairs([s.name for s in ctx.obs.stations]):
        a, b = ctx.obs.station(a_name), ctx.obs.station(b_name)
        label = f"{a_name}+{b_name}"
        if ctx.options.method == "thesis":
            _guard(ctx, "cloud_base", "thesis_cldbase2", label, lambda a=a, b=b: _thesis_pair(ctx, a, b),
                   quantity="cloud_base_altitude_m")
            continue

        def sparse(a=a, b=b, label=label):
            two = _geometry("cloudbase_two")
            res = two.cloud_base_stereo_sparse(a.frames[0].image, b.frames[0].image, ctx.camera(a.name),
                                               ctx.camera(b.name), _position(a), _position(b),
                                               stations=(a.name, b.name), segmentation=ctx.seg(a.name),
                                               **ctx.geo_kw(a))
            recs = _result_records(ctx, res, label, stations=(a, b))
            _add_propagated_sigma(ctx, a, b, res, recs)
            return recs

        def sweep(a=a, b=b, label=label):
            ps = _geometry("planesweep")
            res = ps.cloud_base_plane_sweep([a.frames[0].image, b.frames[0].image],
                                            [ctx.camera(a.name), ctx.camera(b.name)], [_position(a), _position(b)],
                                            stations=(a.name, b.name), segmentation=ctx.seg(a.name),
                                            **ctx.geo_kw(a))
            return _result_records(ctx, res, label, stations=(a, b))

        _guard(ctx, "cloud_base", "stereo_sparse", label, sparse, quantity="cloud_base_altitude_m")
        _guard(ctx, "cloud_base", "plane_sweep", label, sweep, quantity="cloud_base_altitude_m")


#: Matching accuracy assumed for the first-order propagation of stereo points, 1 sigma [px].
MATCH_SIGMA_PX = 0.5

#: Most pixels of a cloud used for the calibration part of its sigma [-].
_MAX_SIGMA_PIXELS = 200


def _record_pixels(rec: dict, recs: list, res) -> np.ndarray:
    """Pixels (first station's image) a base record stands for: its blob or pixel; all clouds for the scene."""
    if rec.get("cloud") == "scene":
        pix = [r["pixel"] for r in recs if r.get("cloud") != "scene" and r.get("pixel")]
        pa = (getattr(res, "diagnostics", {}) or {}).get("pixels_a")
        if pa is not None and len(pa):
            pix = list(np.asarray(pa, float)[:, :2])
        if not pix and rec.get("pixel"):
            pix = [rec["pixel"]]
    else:
        pix = rec.get("blob") or ([rec["pixel"]] if rec.get("pixel") else [])
    p = np.asarray(pix, float).reshape(-1, 2)
    if p.shape[0] > _MAX_SIGMA_PIXELS:
        p = p[np.linspace(0, p.shape[0] - 1, _MAX_SIGMA_PIXELS).astype(int)]
    return p


def _add_calibration_sigma(ctx: Context, recs: list, stations, res) -> None:
    """Every cloud-base record's sigma and ci95 = estimator spread (+) calibration covariance.

    See :mod:`synth.harness.uncertainty`. Two or more stations: the common part of the
    stereo propagation at points on the estimated base along the record's pixels (for a
    network, the smallest over the pairs with the first station, to first order a network
    is at least as good as its best pair). One station: the one-camera scale/zenith model.
    """
    from synth.harness import uncertainty as hu  # noqa: PLC0415

    sts = [ctx.obs.station(n) if isinstance(n, str) else n for n in stations]
    ref_alt = ctx.obs.reference.altitude_m
    for r in recs:
        if r["status"] != "ok" or r["quantity"] != "cloud_base_altitude_m":
            continue
        pix = _record_pixels(r, recs, res)
        spread = _num(r["diagnostics"].get("spread_m"))
        if r.get("sigma") is None and spread is not None and spread > 0:
            # The estimator gave no sigma for this cloud: its points' spread (not divided by sqrt(n)).
            r["sigma"], r["sigma_source"], r["ci95"] = spread, "spread", None
        try:
            if len(sts) >= 2:
                a = sts[0]
                best = None
                for b in sts[1:]:
                    u = hu.stereo_common_uncertainty(ctx.calibrations[a.name], ctx.calibrations[b.name],
                                                     ctx.positions_enu_m[a.name], ctx.positions_enu_m[b.name],
                                                     pix, r["estimate"] - ref_alt, MATCH_SIGMA_PX)
                    if u is not None and (best is None or u["sigma_m"] < best["sigma_m"]):
                        best = u
                if best is None:
                    raise NoDetectionError("no pixel of the record lies on the base plane in both views")
                hu.combine(r, best["sigma_m"], "calibration", common_half95=best["half95_m"],
                           calibration_in_propagation=best["calibration_included"],
                           calibration_propagation=best["propagation"], match_sigma_px=MATCH_SIGMA_PX)
            else:
                st = sts[0]
                cam = getattr(ctx.calibrations[st.name], "camera", ctx.calibrations[st.name])
                d, ok = cam.unproject(pix) if len(pix) else (np.zeros((0, 3)), np.zeros(0, bool))
                zen = float(np.median(np.arccos(np.clip(d[ok][:, 2], -1, 1)))) if ok.any() else math.radians(30.0)
                sc = hu.one_camera_common_sigma_m(ctx.calibrations[st.name], r["estimate"] - st.altitude_m, zen)
                hu.combine(r, sc, "calibration", calibration_model="one_camera_scale_zenith",
                           calibration_zenith_deg=math.degrees(zen))
        except Exception as exc:  # noqa: BLE001 (the estimator's own sigma stays; the reason is kept)
            r["diagnostics"]["sigma_calibration_error"] = f"{type(exc).__name__}: {exc}"


def _add_propagated_sigma(ctx: Context, a, b, res, recs) -> None:
    """First-order sigma of the scene's stereo base (pixel noise + calibration covariance), in diagnostics.

    ``allsky_core.uncertainty.estimates.stereo_cloud_uncertain`` (GUM: random part averaging down,
    calibration part common to all features); the record's own sigma stays the estimator's.
    """
    unc = _module("allsky_core.uncertainty.estimates")
    fn = getattr(unc, "stereo_cloud_uncertain", None) if unc is not None else None
    pa, pb = res.diagnostics.get("pixels_a"), res.diagnostics.get("pixels_b")
    if fn is None or pa is None or pb is None:
        return
    try:
        u = fn(ctx.calibrations[a.name], ctx.calibrations[b.name], ctx.positions_enu_m[a.name],
               ctx.positions_enu_m[b.name], np.asarray(pa), np.asarray(pb), pixel_sigma_px=MATCH_SIGMA_PX,
               station_altitude_m=a.altitude_m)
    except Exception as exc:  # noqa: BLE001 (diagnostic only)
        for r in recs:
            if r.get("cloud") == "scene":
                r["diagnostics"]["sigma_propagated_error"] = f"{type(exc).__name__}: {exc}"
        return
    base = u["cloud_base_altitude_m"]
    for r in recs:
        if r.get("cloud") == "scene":
            r["diagnostics"].update(sigma_propagated_m=float(base.sigma),
                                    sigma_random_m=float(u["sigma_random_m"][2]),
                                    sigma_common_m=float(u["sigma_common_m"][2]),
                                    calibration_in_propagation=bool(u["calibration_included"]),
                                    match_sigma_px=MATCH_SIGMA_PX)


def _utc_seconds(utc: str) -> float:
    import datetime as dt  # noqa: PLC0415

    return dt.datetime.fromisoformat(utc.replace("Z", "+00:00")).timestamp()


def run_cloud_base_one_camera(ctx: Context) -> None:
    for st in ctx.obs.stations:
        if len(st.frames) < 2 or st.wind is None:
            continue

        def one(st=st):
            mod = _geometry("cloudbase_one")
            f1, f2 = st.frames[0], st.frames[1]
            res = mod.cloud_base_one_camera(f1.image, f2.image, ctx.camera(st.name),
                                            _utc_seconds(f2.utc) - _utc_seconds(f1.utc), st.wind["speed_mps"],
                                            st.wind["direction_deg"], station_altitude_m=st.altitude_m,
                                            station=st.name, segmentation=ctx.seg(st.name),
                                            position=_position(st), **ctx.geo_kw(st))
            recs = _result_records(ctx, res, st.name, stations=(st,))
            if ctx.options.method == "thesis":
                for r in recs:
                    r["method"] = f"thesis_camera_{r['method']}"
            return recs

        method = "one_camera_tracking" if ctx.options.method != "thesis" else "thesis_camera_one_camera_tracking"
        _guard(ctx, "cloud_base", method, st.name, one, quantity="cloud_base_altitude_m")


def run_cloud_base_network(ctx: Context) -> None:
    if len(ctx.obs.stations) < 3 or ctx.options.method == "thesis":
        return
    sts = ctx.obs.stations
    label = "+".join(s.name for s in sts)

    def network_sweep():
        ps = _geometry("planesweep")
        res = ps.cloud_base_plane_sweep([s.frames[0].image for s in sts], [ctx.camera(s.name) for s in sts],
                                        [_position(s) for s in sts], stations=tuple(s.name for s in sts),
                                        segmentation=ctx.seg(sts[0].name), **ctx.geo_kw(sts[0]))
        return _result_records(ctx, res, label, estimator="cloud_base_network", stations=sts)

    _guard(ctx, "cloud_base_network", "plane_sweep", label, network_sweep, quantity="cloud_base_altitude_m")
    net = _module("allsky_core.geometry.network")
    fn = getattr(net, "cloud_base_network", None) if net is not None else None
    if fn is not None:
        def network_rays():
            res = fn([s.frames[0].image for s in sts], [ctx.camera(s.name) for s in sts],
                     [_position(s) for s in sts], stations=tuple(s.name for s in sts),
                     segmentation=ctx.seg(sts[0].name), **ctx.geo_kw(sts[0]))
            return _result_records(ctx, res, label, estimator="cloud_base_network", stations=sts)

        _guard(ctx, "cloud_base_network", "network_sparse", label, network_rays, quantity="cloud_base_altitude_m")


# -- 6. position and width ------------------------------------------------------------


def _best_base_records(ctx: Context, station: str):
    """Scene record and per-cloud records (label -> record) of the best cloud-base method for a station."""
    scene = ctx.scene_base(station)
    if scene is None:
        return None, {}
    per_cloud = {r["cloud"]: r for r in ctx.cloud_bases
                 if r["estimator"] == scene["estimator"] and r["method"] == scene["method"]
                 and r["station"] == scene["station"] and r.get("cloud") not in (None, "scene")
                 and r.get("pixel")}
    return scene, per_cloud


#: Zenith limit of the located clouds (``locate_clouds``' default) [deg].
LOCATE_ZENITH_MAX_DEG = 75.0


def _match_own_bases(ctx: Context, st, locs, per_cloud: dict) -> dict:
    """Located cloud label -> the per-cloud base record of the same cloud, where one exists.

    A per-cloud base's representative pixel (in its first station's image) is put on its own
    base plane and projected into this station's image; the record belongs to the located
    cloud whose connected region of this station's mask holds that pixel (labels of different
    estimators need not agree). Several bases on one region (touching clouds): the one with
    the smallest sigma.
    """
    from scipy import ndimage  # noqa: PLC0415

    from synth.harness import uncertainty as hu  # noqa: PLC0415

    mask = ctx.cloud_masks.get((st.name, 0))
    if mask is None or not per_cloud:
        return {}
    cam = getattr(ctx.calibrations[st.name], "camera", ctx.calibrations[st.name])
    zen, _ = cam.zenith_azimuth_maps()
    with np.errstate(invalid="ignore"):
        lab = ndimage.label(mask & (np.degrees(zen) < LOCATE_ZENITH_MAX_DEG), structure=np.ones((3, 3), bool))[0]
    h, w = lab.shape

    def component(pix):
        c, r = int(round(float(pix[0]))), int(round(float(pix[1])))
        win = lab[max(0, r - 2): r + 3, max(0, c - 2): c + 3] if (0 <= r < h and 0 <= c < w) else lab[:0, :0]
        if 0 <= r < h and 0 <= c < w and lab[r, c]:
            return int(lab[r, c])
        pos = win[win > 0]
        return int(np.bincount(pos).argmax()) if pos.size else 0

    loc_comp = {loc.cloud: component(loc.pixel) for loc in locs}
    ref_alt = ctx.obs.reference.altitude_m
    cands: dict = {}
    for r in per_cloud.values():
        first = str(r["station"]).split("+")[0]
        if first == st.name:
            pix = r["pixel"]
        elif first in ctx.calibrations:
            pts = hu.plane_points(ctx.calibrations[first], ctx.positions_enu_m[first], [r["pixel"]],
                                  r["estimate"] - ref_alt)
            if not len(pts):
                continue
            d = pts[0] - np.asarray(ctx.positions_enu_m[st.name], float)
            p, ok = cam.project((d / np.linalg.norm(d))[None, :])
            if not ok[0]:
                continue
            pix = p[0]
        else:
            continue
        k = component(pix)
        if k == 0:
            continue
        for label, kc in loc_comp.items():
            if kc == k:
                cands.setdefault(label, []).append(r)
    return {label: min(rs, key=lambda x: x.get("sigma") or math.inf) for label, rs in cands.items()}


def _locate_station(ctx: Context, st) -> list:
    """Location and width records of a station's clouds, split at necks by ``location_split``.

    The cloud top measures whole regions (its XOR and top-edge walk need the region's full
    outline; on split parts the reference pairs' tops got worse, 3-7 % -> 17-20 % at 2500 m),
    so the unsplit locations are kept in ``ctx.top_anchors`` for it.
    """
    split = ctx.options.location_split
    recs = _location_records(ctx, st, split)
    # The cloud top keeps one-camera anchors (whole regions, one view).
    ctx.top_anchors[st.name] = _location_records(ctx, st, "none", pair=False)
    return recs


def _location_partner(ctx: Context, st):
    """The first other calibrated station, whose view the location of ``st``'s clouds also uses; or None."""
    return next((o for o in ctx.obs.stations if o.name != st.name and o.name in ctx.calibrations), None)


def _pair_locations(ctx: Context, st, one_camera, alts, extra: dict, kw: dict):
    """``st``'s clouds located with a second station (``locate_clouds_pair``); ``one_camera()`` where none sees them."""
    geo = _geometry("georef")
    partner = _location_partner(ctx, st)
    if partner is None:
        return one_camera()
    pkw = {k: v for k, v in kw.items() if k != "station"}
    try:
        return geo.locate_clouds_pair([st.frames[0].image, partner.frames[0].image],
                                      [ctx.camera(st.name), ctx.camera(partner.name)], alts,
                                      [_position(st), _position(partner)], stations=(st.name, partner.name),
                                      **pkw, **extra)
    except (NoOverlapError, NoDetectionError):  # the partner sees none of these clouds (or no cloud at all)
        return one_camera()


def _location_records(ctx: Context, st, split: str, pair: bool = True) -> list:
    geo = _geometry("georef")
    scene, per_cloud = _best_base_records(ctx, st.name)
    if scene is None:
        raise InputError(f"station {st.name}: no cloud-base estimate to put the clouds on")
    cam = ctx.camera(st.name)
    ref = _position(ctx.obs.reference)
    kw = dict(station=st.name, segmentation=ctx.seg(st.name), reference=ref, **ctx.geo_kw(st, location=True),
              cloud_base_sigma_m=scene["sigma"] or 0.0, split=split)
    img = st.frames[0].image
    locs = geo.locate_clouds(img, cam, scene["estimate"], _position(st), **kw)
    # Use a cloud's own base where the base estimator measured the same cloud.
    own = _match_own_bases(ctx, st, locs, per_cloud)
    alts = {"scene": scene["estimate"], **{k: r["estimate"] for k, r in own.items()}}
    # far-edge centres and widths on the plane of the far outline (plane sweep's median outline altitude)
    outline = {k: r["diagnostics"]["median_altitude_m"] for k, r in own.items()
               if _num((r.get("diagnostics") or {}).get("median_altitude_m")) is not None}
    extra = {"outline_altitude_m": outline} if outline else {}
    scene_locs = locs

    def one_camera():
        return geo.locate_clouds(img, cam, alts, _position(st), **kw, **extra) if own else scene_locs

    # The same clouds, their centres from both stations' views (georef.locate_clouds_pair); the
    # one-camera locations only where that is not used or the partner sees none of them.
    if pair and ctx.options.method != "thesis":
        locs = _pair_locations(ctx, st, one_camera, alts, extra, kw)
    else:
        locs = one_camera()
    src = f"{scene['estimator']}/{scene['method']}"
    out = []
    for loc in locs:
        sig = _location_sigmas(ctx, st, loc, own[loc.cloud].get("sigma") if loc.cloud in own else scene["sigma"])
        for r in loc.records(st.name):
            r["diagnostics"] = {**r.get("diagnostics", {}), "cloud_base_from": src,
                                "own_cloud_base": own[loc.cloud]["cloud"] if loc.cloud in own else None,
                                **sig["diagnostics"]}
            if r["quantity"] == "cloud_width_m":
                r["sigma"] = sig["_width"]["eq24" if r["method"] == "eq24_cross_track" else "feret"]
                r["sigma_source"] = "propagation(base+calibration)"
                r.pop("ci95", None)
            elif sig.get(r["quantity"]) is not None:
                r["sigma"] = sig[r["quantity"]]
                r["sigma_source"] = "propagation(base+calibration)"
                r.pop("ci95", None)
            if ctx.options.method == "thesis":
                r["method"] = f"thesis_{r['method']}"
            out.append(normalise(r))
    return out


def _location_sigmas(ctx: Context, st, loc, sigma_base_m) -> dict:
    """1-sigma of a located cloud's position and widths from its base sigma and the station's calibration.

    Radial (range) and cross-range parts from :func:`synth.harness.uncertainty.position_sigmas_m`,
    rotated to east/north at the cloud's bearing; widths scale with height and focal length,
    plus one map cell. Quantity -> sigma, in the record's unit; ``diagnostics`` notes the parts.
    """
    from synth.harness import uncertainty as hu  # noqa: PLC0415

    cal = ctx.calibrations[st.name]
    base = float(loc.diagnostics.get("cloud_base_altitude_m"))
    h = base - st.altitude_m
    sh = float(sigma_base_m or 0.0)
    radial, cross = hu.position_sigmas_m(cal, loc.distance_m, h, sh)
    if loc.diagnostics.get("ray_angle_deg") is not None:
        # A centre triangulated from both views' rays (locate_clouds_pair, centre="rays") does not
        # use the base (the widths still do); each camera's direction error moves it along the
        # rays, over the sine of the angle between them.
        partner = ctx.calibrations.get(str(loc.diagnostics["partner_cloud"]).split(":")[0], cal)
        th = math.atan2(loc.distance_m, max(h, 1e-9))
        s_dir = [math.hypot(hu.zenith_sigma_rad(c, th), math.radians(hu.cal_sigmas(c)["heading"]) * math.sin(th))
                 for c in (cal, partner)]
        gamma = math.radians(float(loc.diagnostics["ray_angle_deg"]))
        radial = loc.slant_range_m * math.hypot(*s_dir) / max(math.sin(gamma), 1e-9)
    # the locator's shape term (far-edge model: footprint length and lateral centre, widths' bulges)
    radial = math.hypot(radial, getattr(loc, "sigma_shape_along_m", 0.0))
    cross = math.hypot(cross, getattr(loc, "sigma_shape_across_m", 0.0))
    b = math.radians(loc.bearing_deg)
    se = math.hypot(radial * math.sin(b), cross * math.cos(b))
    sn = math.hypot(radial * math.cos(b), cross * math.sin(b))
    m_per_deg = 6_371_008.8 * math.pi / 180.0  # WGS-84 mean radius, local scale
    rel_w = math.hypot(sh / max(h, 1e-9), hu.scale_rel_sigma(cal), getattr(loc, "sigma_shape_width_rel", 0.0))
    cell = float(loc.diagnostics.get("m_per_px", 0.0))
    width = {"eq24": math.hypot(loc.width_eq24_m * rel_w, cell), "feret": math.hypot(loc.width_feret_m * rel_w, cell)}
    return {"cloud_east_m": se, "cloud_north_m": sn, "cloud_distance_m": radial,
            "cloud_latitude_deg": sn / m_per_deg,
            "cloud_longitude_deg": se / (m_per_deg * max(math.cos(math.radians(loc.latitude_deg)), 1e-6)),
            "_width": width,
            "diagnostics": {"sigma_radial_m": radial, "sigma_cross_range_m": cross, "sigma_base_used_m": sh}}


def run_location(ctx: Context) -> None:
    for st in ctx.obs.stations:
        if st.name not in ctx.calibrations:
            continue
        method = "thesis_georef" if ctx.options.method == "thesis" else "georef"
        _guard(ctx, "cloud_location", method, st.name, lambda st=st: _locate_station(ctx, st),
               quantity="cloud_distance_m")


# -- 7. cloud top ------------------------------------------------------------------


def _cloud_top_pair(ctx: Context, a, b, method: str) -> list:
    mod = _geometry("cloudtop")
    anchors = ctx.top_anchors.get(a.name, ctx.records)
    locs = [r for r in anchors if r["estimator"] == "cloud_location" and r["status"] == "ok"
            and r["quantity"] == "cloud_distance_m" and r["station"] == a.name]
    if not locs:
        raise InputError(f"station {a.name}: no located cloud to measure the top of")
    out, errors = [], []
    for loc in locs:
        base = loc["diagnostics"].get("cloud_base_altitude_m")
        try:
            if method == "xor_exclusion":
                est = mod.cloud_top_xor(a.frames[0].image, b.frames[0].image, ctx.camera(a.name), ctx.camera(b.name),
                                        _position(a), _position(b), base, loc["pixel"], cloud=loc["cloud"],
                                        segmentation=ctx.seg(a.name), **ctx.geo_kw(a, location=True),
                                        # cloud top: dome geometry and the base's sigma (cloudtop.py)
                                        geometry="dome",
                                        cloud_base_sigma_m=float(loc["diagnostics"].get("sigma_base_used_m") or 0.0))
            else:
                # cloud top: dome geometry with the cross-track width where the location has one (cloudtop.py)
                wid = next((r["estimate"] for r in anchors if r["estimator"] == "cloud_width"
                            and r["status"] == "ok" and r["method"] == "eq24_cross_track"
                            and r["station"] == a.name and r["cloud"] == loc["cloud"]), None)
                dome = {"cloud_base_altitude_m": base, "half_width_m": 0.5 * wid} if wid and base else {}
                est = mod.cloud_top_direct(a.frames[0].image, ctx.camera(a.name), _position(a), loc["pixel"],
                                           loc["estimate"], cloud=loc["cloud"], distance_sigma_m=loc["sigma"] or 0.0,
                                           segmentation=ctx.seg(a.name), **ctx.geo_kw(a, location=True), **dome)
        except Exception as exc:  # noqa: BLE001 (per-cloud failures are summarised below)
            errors.append(f"{loc['cloud']}: {type(exc).__name__}: {exc}")
            continue
        r = normalise(est.record(f"{a.name}+{b.name}" if method == "xor_exclusion" else a.name))
        r["diagnostics"]["cloud_base_altitude_m"] = base
        out.append(r)
    if not out:
        raise NoDetectionError(f"no cloud top measured ({'; '.join(errors)[:400]})")
    if errors:
        for r in out:
            r["diagnostics"]["failed_clouds"] = errors
    return out


def run_cloud_top(ctx: Context) -> None:
    if ctx.options.method == "thesis" or len(ctx.obs.stations) < 2:
        return
    a, b = ctx.obs.stations[0], ctx.obs.stations[1]
    _guard(ctx, "cloud_top", "xor_exclusion", f"{a.name}+{b.name}",
           lambda: _cloud_top_pair(ctx, a, b, "xor_exclusion"), quantity="cloud_top_altitude_m")
    _guard(ctx, "cloud_top", "direct_elevation", a.name,
           lambda: _cloud_top_pair(ctx, a, b, "direct_elevation"), quantity="cloud_top_altitude_m")


# -- registry --------------------------------------------------------------------------

#: The pipeline, in order. Each entry: (name, function(ctx)).
PIPELINE = [
    ("calibration", run_calibration),
    ("partner_heading", run_partner_heading),
    ("segmentation", run_segmentation),
    ("cloud_base_two_camera", run_cloud_base_two_camera),
    ("cloud_base_one_camera", run_cloud_base_one_camera),
    ("cloud_base_network", run_cloud_base_network),
    ("cloudiness", run_cloudiness),
    ("cloud_location", run_location),
    ("cloud_top", run_cloud_top),
]


def estimate_scene(obs: SceneObservation, options: EstimateOptions | None = None, *,
                   artifacts: dict | None = None) -> dict:
    """Run every estimator on an observed scene.

    Parameters
    ----------
    obs : SceneObservation
        Images and field metadata only (no path, no truth).
    options : EstimateOptions, optional
        Estimator presets.
    artifacts : dict, optional
        Filled with the in-memory products for reports: ``calibrations`` (station -> Calibration
        or Camera) and ``cloudiness`` ((station, frame) -> CloudinessResult).

    Returns
    -------
    dict
        ``allsky-estimates/1`` document: ``scene``, ``reference_station``, ``stations``
        (geodetic and ENU positions), ``options``, ``records``, ``timing_s``.
    """
    if not isinstance(obs, SceneObservation):
        raise InputError(f"obs: expected a SceneObservation, got {type(obs).__name__}")
    options = options or EstimateOptions()
    from synth.harness.masks import FrameMasks  # noqa: PLC0415

    ctx = Context(obs=obs, options=options, positions_enu_m=obs.positions_enu_m())
    t0 = time.perf_counter()
    with FrameMasks() as fm:
        ctx.frame_masks = fm
        for _name, fn in PIPELINE:
            fn(ctx)
    if artifacts is not None:
        artifacts.update(calibrations=dict(ctx.calibrations), cloudiness=dict(ctx.cloudiness))
    return {
        "format": ESTIMATES_FORMAT,
        "scene": obs.scene,
        "reference_station": obs.reference.name,
        "stations": {
            s.name: {"latitude_deg": s.latitude_deg, "longitude_deg": s.longitude_deg, "altitude_m": s.altitude_m,
                     "enu_m": ctx.positions_enu_m[s.name].tolist(), "frames": len(s.frames)}
            for s in obs.stations
        },
        "options": dataclasses.asdict(options),
        "records": ctx.records,
        "timing_s": {"total": time.perf_counter() - t0, **ctx.timing_s},
    }


def estimate_dir(scene_dir, options: EstimateOptions | None = None, *, artifacts: dict | None = None) -> Path:
    """``allsky estimate DIR``: load the observation, run :func:`estimate_scene`, write ``DIR/estimates.json``."""
    from synth.harness.io import atomic_write_json  # noqa: PLC0415

    scene_dir = Path(scene_dir)
    obs = load_observation(scene_dir)
    doc = estimate_scene(obs, options, artifacts=artifacts)
    if artifacts is not None:
        artifacts["observation"] = obs
    return atomic_write_json(scene_dir / "estimates.json", doc)


def pairs(names) -> list:
    """Unordered station pairs in name order."""
    return list(itertools.combinations(names, 2))
