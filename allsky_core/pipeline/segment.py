"""Stage 2 of the field pipeline: one cloud segmentation per frame, and each frame's cloudiness."""

from __future__ import annotations

import time

from allsky_core.errors import InputError
from allsky_core.pipeline.context import Context, _guard, _module
from allsky_core.pipeline.records import failed, record



#: 1-sigma of the cloud fraction of the validated segmentations [-]: ``clear_sky_fit``'s error on
#: the rendered fixtures was <= 2.3 percentage points (98.3-98.6 % pixel accuracy), but it calls a
#: hazy real sky all cloud; ``clear_sky_colour`` is within 2.8 points on the renders and misreads
#: 5-9 % of the hand-labelled pixels of the real pair (sky+cloud accuracy 91.2-94.9 %), so its
#: sigma is 5 points (bench/bench_cloudiness.py, bench/bench_real_segmentation.py).
VALIDATED_SIGMA = {"clear_sky_fit": 0.025, "clear_sky_colour": 0.05}

#: Floor of any cloud-fraction sigma (one percentage point) [-].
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
        if main:
            # The validated method: its measured error on renders; others: their disagreement with it.
            sigma = VALIDATED_SIGMA.get(method, CLOUD_FRACTION_SIGMA_FLOOR)
            source = "validation" if method in VALIDATED_SIGMA else "floor"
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


