"""Stage 2 of the field pipeline: one cloud segmentation per frame, and each frame's cloudiness."""

from __future__ import annotations

import math
import time

from allsky_core.errors import InputError
from allsky_core.pipeline.context import Context, _guard, _module
from allsky_core.pipeline.records import failed, record



#: Floor of any cloud-fraction sigma (one percentage point) [-]: what the pixels in doubt leave
#: out, the cone's rim (a calibration error moves the 70 deg cut by a few pixels) and the sun's
#: saturated disc, which the estimate leaves out and the truth counts.
CLOUD_FRACTION_SIGMA_FLOOR = 0.01


#: Segmentation by name used when a camera-aware segmentation failed on a station.
FALLBACK_SEGMENTATION = "hyta"


def _segment_station(ctx: Context, st) -> None:
    """Segment every frame of a station once with the main method; register the masks."""
    from allsky_core.cloudiness import CAMERA_METHODS  # noqa: PLC0415
    from allsky_core.pipeline.masks import segment_frame  # noqa: PLC0415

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
        # Every method: its pixels in doubt (mask edge and undecided pixels, uniform between the
        # inner and the outer ring, allsky_core.cloudiness.fraction.cloud_fraction) with the floor
        # in quadrature; a compared method also its disagreement with the main one.
        sigma = math.hypot(frac.sigma_in_doubt, CLOUD_FRACTION_SIGMA_FLOOR)
        source = "pixels_in_doubt+floor"
        if not main and ref is not None and definition in ref.fractions:
            sigma = math.hypot(sigma, frac.cloud_fraction - ref.fractions[definition].cloud_fraction)
            source += f"+difference_to_{ctx.main_segmentation}"
        out.append(record("cloudiness", method, "cloud_fraction", st.name, frac.cloud_fraction, sigma,
                          frame=fr.index, sigma_source=source,
                          diagnostics={"definition": definition, "okta": frac.okta, "main": main,
                                       "cloud_base_from": None if base is None else
                                       f"{base['estimator']}/{base['method']}",
                                       "thesis_cloudiness": frac.thesis_cloudiness,
                                       "n_cloud": frac.n_cloud, "n_clear": frac.n_clear,
                                       "in_doubt": frac.in_doubt, "sigma_in_doubt": frac.sigma_in_doubt}))
    return out


def run_cloudiness(ctx: Context) -> None:
    methods = [ctx.main_segmentation] + [m for m in ctx.options.compare_segmentations if m != ctx.main_segmentation]
    for st in ctx.obs.stations:
        for fr in st.frames:
            for method in methods:
                _guard(ctx, "cloudiness", method, st.name,
                       lambda st=st, fr=fr, method=method: _cloudiness_frame(ctx, st, fr, method))


