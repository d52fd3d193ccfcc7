"""What every stage of the field pipeline shares: the options, the run's state, the failure guard."""

from __future__ import annotations

import dataclasses
import importlib
import itertools
import time

import numpy as np

from allsky_core.errors import InputError
from allsky_core.pipeline.observation import SceneObservation
from allsky_core.pipeline.records import failed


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
        geometry estimator uses. ``clear_sky_colour`` (default) fits the clear sky per image in
        blueness and brightness by zenith and sun angle (circumsolar sky included, dark bases
        counted as cloud, saturated glare left unclassified) and needs the camera and the sun
        position (SPA), so the pipeline segments each frame once
        (:mod:`allsky_core.pipeline.masks`). It was chosen on the real images: on the hand
        labels of the WAHRSIS 3/4 pair it reads 94.9 / 91.2 % of the clear-sky and cloud pixels
        right, where ``clear_sky_fit``, ``rbr`` and ``hsv_thesis`` take the whole hazy sky for
        cloud and ``hyta`` 85 / 50 % (``bench/bench_real_segmentation.py``). On the renders its
        masks are nearer the truth than ``clear_sky_fit``'s (false cloud 1888 against 2712 pixels
        over the 32 reference frames, ``bench/bench_render_segmentation.py``); the reference
        bounds were re-measured with it (``renders/reference/bounds.toml``). ``clear_sky_fit``
        (R/B fitted by zenith and sun angle) stays in ``compare_segmentations``. HYTA's
        bimodality test fails on clear skies (the zenith-to-horizon colour gradient) and
        over-states cloud fraction by +17..+27 points in the render studies.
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
    pair_heading : bool
        Where two stations both have a sun heading, join them with the pair's relative heading
        (:func:`~allsky_core.pipeline.calibrate.run_pair_heading`: textured keypoints on a common
        sky plane, 3 DOF, the outline fit where keypoints are too few or clustered), and carry
        the two headings' covariance to the bases. Off by default: on the reference renders
        (mounts exactly level, so the sun headings are ten times better than their sigma) the
        outline fit moved the headings from 0.09 to 0.18 deg (not re-measured with the keypoint
        fit). On the real WAHRSIS pair (downscaled copies) the relative heading reads 19.1-19.8
        deg +- 0.13-0.25 on the four frame choices, where the two suns give 26.5 +- 5.4, and the
        scene bases' calibration sigma falls from up to 42 km to 60-333 m. Before: the outline
        fit's 16.2 +- 0.8, 14.5 +- 2.1 and 20.0 +- 3.3 deg.
    working_resolution : str or int
        ``"auto"`` (default): full-size sensors are processed binned by the factor that
        :func:`allsky_core.pipeline.working.working_scale` picks from the lens and the baseline
        (renders up to 1024 px keep every pixel); ``"full"``: every pixel; an integer: that
        binning factor. Outputs are in full-size pixels (:mod:`allsky_core.pipeline.working`).
    """

    method: str = "auto"
    segmentation: str = "clear_sky_colour"
    zenith_max_deg: float = 70.0
    compare_segmentations: tuple = ("clear_sky_fit", "hyta", "rbr", "hsv_thesis")
    sun_exclusion_deg: float = 20.0
    sun_exclusion_location_deg: float = 0.0
    location_split: str = "watershed"
    partner_heading: bool = True
    pair_heading: bool = False
    working_resolution: object = "auto"

    def __post_init__(self):
        wr = self.working_resolution
        if isinstance(wr, str) and wr.strip().isdigit():
            wr = int(wr)
        if not (wr in ("auto", "full") or (isinstance(wr, (int, np.integer)) and not isinstance(wr, bool) and wr >= 1)):
            raise InputError(f"working_resolution: expected 'auto', 'full' or a binning factor >= 1, got {wr!r}")
        object.__setattr__(self, "working_resolution", int(wr) if not isinstance(wr, str) else wr)
        if self.method not in METHOD_PRESETS:
            raise InputError(f"method: unknown estimator preset {self.method!r}; expected one of {METHOD_PRESETS}")
        from allsky_core.geometry._common import SPLIT_METHODS  # noqa: PLC0415

        if self.location_split not in SPLIT_METHODS:
            raise InputError(f"location_split: expected one of {SPLIT_METHODS}, got {self.location_split!r}")
        for name in ("partner_heading", "pair_heading"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InputError(f"{name}: expected true or false, got {getattr(self, name)!r}")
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
    #: station -> Calibration made beforehand (``allsky calibrate``), used instead of calibrating
    given_calibrations: dict = dataclasses.field(default_factory=dict)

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




def pairs(names) -> list:
    """Unordered station pairs in name order."""
    return list(itertools.combinations(names, 2))


def _geometry(name: str):
    mod = _module(f"allsky_core.geometry.{name}")
    if mod is None:
        raise InputError(f"allsky_core.geometry.{name} is not installed")
    return mod


def _position(st) -> dict:
    return {"latitude_deg": st.latitude_deg, "longitude_deg": st.longitude_deg, "altitude_m": st.altitude_m}


def normalise(rec: dict, **defaults) -> dict:
    """Fill the harness fields (status, frame, ci95, sigma_source...) of a record made by an estimator."""
    from allsky_core.pipeline.records import _num, ci95_from_sigma, jsonable  # noqa: PLC0415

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


#: Frames of two stations at most this far apart are one moment for the partner fits: cumulus
#: move a few metres in it, and real cameras' clocks and brackets spread over a second or two [s].
SIMULTANEOUS_S = 2.0


def utc_seconds(utc: str) -> float:
    """POSIX seconds of an ISO 8601 UTC frame time [s]."""
    import datetime as dt  # noqa: PLC0415

    return dt.datetime.fromisoformat(str(utc).replace("Z", "+00:00")).timestamp()


def simultaneous(utc_a: str, utc_b: str) -> bool:
    """Whether two frame times (ISO 8601 UTC) are within :data:`SIMULTANEOUS_S` of each other."""
    return abs(utc_seconds(utc_a) - utc_seconds(utc_b)) <= SIMULTANEOUS_S
