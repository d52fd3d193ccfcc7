"""The field pipeline behind ``allsky estimate``: every available estimator on one scene.

Each stage lives in its own module (:mod:`.calibrate`, :mod:`.segment`, :mod:`.cloudbase`,
:mod:`.location`, :mod:`.cloudtop`), sharing :class:`~allsky_core.pipeline.context.Context`; this
module only runs them in order (:data:`PIPELINE`). A station computer runs it without the renderer.

Input is a :class:`~allsky_core.pipeline.observation.SceneObservation` (images and
``observation.json`` only, built by :func:`~allsky_core.pipeline.observation.load_observation`,
which cannot open ``truth/``). Output is an ``allsky-estimates/1`` document
(``/tmp``-free: see ``docs/formats.md`` and :mod:`allsky_core.pipeline.records`).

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
2. one segmentation per frame (default ``clear_sky_colour``, with the camera and the SPA sun),
   shared by every estimator below (:mod:`allsky_core.pipeline.masks`);
3. cloud base from two cameras, per station pair (``allsky_core.geometry``);
4. cloud base from one camera, per station with 2+ frames and a measured wind;
5. cloud base from the network, with 3+ stations;
6. cloudiness per station and frame (``allsky_core.cloudiness.analyse_cloudiness``) with the
   main segmentation and, for comparison, ``compare_segmentations`` (HYTA, R/B, the thesis's HSV rule);
7. geo-referenced cloud position and width at the estimated base;
8. cloud top height;
9. integrity (:mod:`.integrity`): model error from consistency checks in the sigmas, an
   ``integrity`` flag (``ok``/``degraded``/``unavailable``) and its reasons on every record, a
   ``sigma_missing_reason`` wherever a record has no sigma, and per located cloud the vertical and
   horizontal protection levels (records of estimator ``integrity``).

The geometry estimators get the frame's UTC so that the circumsolar disc is cut from their
cloud masks (cloud bases only, see :class:`EstimateOptions`). Every cloud-base, position and
width record's sigma and ci95 combine the estimator's own spread with each station's
calibration covariance (:mod:`allsky_core.pipeline.uncertainty`); ``sigma_source`` names the parts.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from allsky_core.errors import InputError
from allsky_core.pipeline.calibrate import _heading_source, run_calibration, run_pair_heading, run_partner_heading
from allsky_core.pipeline.cloudbase import run_cloud_base_network, run_cloud_base_one_camera, run_cloud_base_two_camera
from allsky_core.pipeline.cloudtop import run_cloud_top
from allsky_core.pipeline.context import Context, EstimateOptions
from allsky_core.pipeline.integrity import run_integrity
from allsky_core.pipeline.location import run_location
from allsky_core.pipeline.observation import SceneObservation, load_observation
from allsky_core.pipeline.records import ESTIMATES_FORMAT
from allsky_core.pipeline.segment import run_cloudiness, run_segmentation



#: The pipeline, in order. Each entry: (name, function(ctx)).
PIPELINE = [
    ("calibration", run_calibration),
    ("partner_heading", run_partner_heading),
    ("pair_heading", run_pair_heading),
    ("segmentation", run_segmentation),
    ("cloud_base_two_camera", run_cloud_base_two_camera),
    ("cloud_base_one_camera", run_cloud_base_one_camera),
    ("cloud_base_network", run_cloud_base_network),
    ("cloudiness", run_cloudiness),
    ("cloud_location", run_location),
    ("cloud_top", run_cloud_top),
    ("integrity", run_integrity),
]


def estimate_scene(obs: SceneObservation, options: EstimateOptions | None = None, *,
                   artifacts: dict | None = None, calibrations: dict | None = None, progress=None,
                   stages: tuple | None = None) -> dict:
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
    calibrations : dict, optional
        Station name -> :class:`~allsky_core.calibration.Calibration` made beforehand (``allsky
        calibrate``); those stations are not calibrated again (records of method ``<method>+file``),
        though a compass heading may still be replaced by the partner station's.
    progress : callable, optional
        ``progress(stage, index, total)`` before each stage (``stage`` from :data:`PIPELINE`) and
        ``progress("done", total, total)`` at the end.
    stages : tuple of str, optional
        Run only these stages of :data:`PIPELINE` (in its order); None: all of them.

    Returns
    -------
    dict
        ``allsky-estimates/1`` document: ``scene``, ``reference_station``, ``stations``
        (geodetic and ENU positions), ``options``, ``records``, ``timing_s``.
    """
    if not isinstance(obs, SceneObservation):
        raise InputError(f"obs: expected a SceneObservation, got {type(obs).__name__}")
    options = options or EstimateOptions()
    names = [n for n, _ in PIPELINE]
    if stages is not None and any(s not in names for s in stages):
        raise InputError(f"stages: expected names from {names}, got {list(stages)}")
    pipeline = [(n, fn) for n, fn in PIPELINE if stages is None or n in stages]
    from allsky_core.pipeline.masks import FrameMasks  # noqa: PLC0415

    given = dict(calibrations or {})
    unknown = sorted(set(given) - {s.name for s in obs.stations})
    if unknown:
        raise InputError(f"calibrations: no station named {unknown} in scene {obs.scene!r}")
    from allsky_core.pipeline import working  # noqa: PLC0415

    t0 = time.perf_counter()
    positions = obs.positions_enu_m()
    full_obs = obs
    scales = working.choose_scales(obs, options.working_resolution, positions)
    obs, view = working.working_observation(full_obs, scales)
    for name, cal in list(given.items()):
        h, w = view.working_shapes[name]
        given[name] = working.scale_calibration(cal, scales[name], w, h)
    t_bin = time.perf_counter() - t0
    ctx = Context(obs=obs, options=options, positions_enu_m=positions, given_calibrations=given)
    if view.binned:
        ctx.timing_s["working_resolution/bin"] = t_bin
    with FrameMasks() as fm:
        ctx.frame_masks = fm
        for i, (name, fn) in enumerate(pipeline):
            if progress is not None:
                progress(name, i, len(pipeline))
            fn(ctx)
    if progress is not None:
        progress("done", len(pipeline), len(pipeline))
    if view.binned:
        working.map_records_to_full(ctx.records, scales)
    if artifacts is not None:
        cals = {}
        for name, cal in ctx.calibrations.items():
            h, w = view.full_shapes[name]
            cals[name] = working.scale_calibration(cal, 1.0 / scales[name], w, h) if scales[name] > 1 else cal
        artifacts.update(calibrations=cals, cloudiness=dict(ctx.cloudiness), working=view,
                         working_calibrations=dict(ctx.calibrations), cloud_masks=dict(ctx.cloud_masks))
    obs = full_obs
    doc_extra = {"working_resolution": view.to_dict({s.name: s.lens_spec for s in obs.stations})} if view.binned else {}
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
        **doc_extra,
        "timing_s": {"total": time.perf_counter() - t0, **ctx.timing_s},
    }


def pair_calibrations(obs, calibrations: dict, options=None) -> tuple:
    """Two or more stations' calibrations with their sun headings joined by the pair's relative heading.

    The mounts do not move from frame to frame, so the relative heading
    (:func:`~allsky_core.pipeline.calibrate.run_pair_heading`, a few seconds of keypoint matching
    at full size) belongs with the calibration, made once and reused: ``allsky calibrate`` runs
    this on the stations it has just calibrated, and the pair step of an estimate does not fit
    again a pair whose calibrations are joined.

    Parameters
    ----------
    obs : SceneObservation
        The observation the calibrations were made from (its first frames are matched).
    calibrations : dict
        Station name -> full-size :class:`~allsky_core.calibration.Calibration`.
    options : EstimateOptions, optional
        The segmentation and working resolution of the fit (``pair_heading`` is taken as on).

    Returns
    -------
    (dict, list)
        Station name -> calibration (joined where the fit was used, otherwise as given), and the
        pair step's calibration records (a failed or unused fit says why).
    """
    opts = dataclasses.replace(options or EstimateOptions(), pair_heading=True)
    art: dict = {}
    doc = estimate_scene(obs, opts, artifacts=art, calibrations=calibrations,
                         stages=("calibration", "pair_heading"))
    out = dict(calibrations)
    for name, cal in art["calibrations"].items():
        if name in out and _heading_source(cal).startswith("sun+pair"):
            out[name] = cal
    recs = [r for r in doc["records"] if r["estimator"] == "calibration" and "pair" in str(r["method"])]
    return out, recs


def estimate_dir(scene_dir, options: EstimateOptions | None = None, *, artifacts: dict | None = None,
                 calibration="auto", progress=None, products: bool = True) -> Path:
    """``allsky estimate DIR``: load the observation, run :func:`estimate_scene`, write ``DIR/estimates.json``.

    Parameters
    ----------
    scene_dir : path-like
        Observation directory (one folder per station with ``observation.json``).
    options : EstimateOptions, optional
        None: the defaults, with those of the campaign's ``[estimate]`` table where the directory
        is an ingest (:func:`allsky_core.campaign.ingest.ingest_estimate_defaults`).
    calibration : ``"auto"``, ``"none"``, path-like or dict
        Calibrations made beforehand: ``"auto"`` reads ``<station>/calibration.json`` where a
        station folder has one; ``"none"`` calibrates every station here; a path is a
        ``calibration.json`` (one-station scenes) or a folder of ``<station>/calibration.json``;
        a dict maps station names to such files.
    progress : callable, optional
        Passed to :func:`estimate_scene`.
    products : bool
        Also write each station's camera and each frame's cloud mask under ``DIR/products/``
        (:func:`allsky_core.pipeline.report.write_products`), which ``allsky report`` shows.
    """
    from allsky_core.pipeline.io import atomic_write_json  # noqa: PLC0415

    scene_dir = Path(scene_dir)
    obs = load_observation(scene_dir)
    if options is None:
        # an ingest of a campaign: its [estimate] defaults (allsky_core.campaign.schema.EstimateSpec)
        from allsky_core.campaign.ingest import ingest_estimate_defaults  # noqa: PLC0415

        options = EstimateOptions(**ingest_estimate_defaults(scene_dir))
    files = calibration_files(scene_dir, [s.name for s in obs.stations], calibration)
    from allsky_core.calibration import Calibration  # noqa: PLC0415

    cals = {name: Calibration.from_json(path) for name, path in files.items()}
    art = {} if artifacts is None else artifacts
    doc = estimate_scene(obs, options, artifacts=art, calibrations=cals, progress=progress)
    doc["calibration_files"] = {name: str(path) for name, path in files.items()}
    art["observation"] = obs
    if products:
        from allsky_core.pipeline.report import write_products  # noqa: PLC0415

        write_products(scene_dir, art)
    return atomic_write_json(scene_dir / "estimates.json", doc)


def calibration_files(scene_dir, stations, calibration="auto") -> dict:
    """Station name -> calibration.json to use, from an :func:`estimate_dir` ``calibration`` choice."""
    scene_dir = Path(scene_dir)
    if isinstance(calibration, dict):
        files = {k: Path(v) for k, v in calibration.items()}
    elif calibration in (None, "none"):
        return {}
    elif calibration == "auto":
        return {s: scene_dir / s / "calibration.json" for s in stations if (scene_dir / s / "calibration.json").is_file()}
    else:
        path = Path(calibration)
        if path.is_dir():
            files = {s: path / s / "calibration.json" for s in stations if (path / s / "calibration.json").is_file()}
            if not files:
                raise InputError(f"--calibration {path}: no <station>/calibration.json for stations {list(stations)}")
        elif len(stations) == 1:
            files = {stations[0]: path}
        else:
            raise InputError(f"--calibration {path}: the scene has {len(stations)} stations; give a folder holding "
                             "<station>/calibration.json")
    for name, f in files.items():
        if name not in stations:
            raise InputError(f"--calibration: no station named {name!r} (stations: {list(stations)})")
        if not f.is_file():
            raise InputError(f"--calibration: {f}: no such calibration file for station {name}")
    return files
