"""Stage 2 of the field pipeline: one cloud segmentation per frame, and each frame's cloudiness."""

from __future__ import annotations

import math
import time

from allsky_core.errors import InputError
from allsky_core.pipeline.context import Context, _guard, _module
from allsky_core.pipeline.integrity import flag
from allsky_core.pipeline.records import failed, record
from allsky_core.uncertainty.intervals import interval_rectangular_normal



#: Floor of any cloud-fraction sigma (one percentage point) [-]: what the pixels in doubt leave
#: out, the cone's rim (a calibration error moves the 70 deg cut by a few pixels) and the sun's
#: saturated disc, which the estimate leaves out and the truth counts.
CLOUD_FRACTION_SIGMA_FLOOR = 0.01


#: Largest share of the sky's weight in doubt for which a cloud fraction claims its interval [-].
#: The interval bounds the errors on the mask's edges and undecided pixels, not a wrong class of a
#: whole region (:func:`allsky_core.cloudiness.cloud_fraction`); where more of the sky is in doubt
#: than decided, the few decided pixels are what such an error would be made of (an overcast sky
#: that the segmentation leaves undecided and calls partly clear), so the record keeps its sigma
#: and interval and is ``unavailable`` with the reason.
CLOUD_FRACTION_MAX_DOUBT = 0.5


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
        # in quadrature; a compared method also its disagreement with the main one. The 95 %
        # interval is that sum's own (the rectangular part between the doubt bounds, the normal
        # part about zero), not 1.96 sigma about the mask's fraction.
        normal = CLOUD_FRACTION_SIGMA_FLOOR
        source = "pixels_in_doubt+floor"
        if not main and ref is not None and definition in ref.fractions:
            normal = math.hypot(normal, frac.cloud_fraction - ref.fractions[definition].cloud_fraction)
            source += f"+difference_to_{ctx.main_segmentation}"
        sigma = math.hypot(frac.sigma_in_doubt, normal)
        # A fraction lies in [0, 1]: the interval is cut there (a compared method far from the main
        # one has a normal part wider than the whole range).
        lo, hi = interval_rectangular_normal(*frac.doubt_bounds, normal).as_list()
        out.append(record("cloudiness", method, "cloud_fraction", st.name, frac.cloud_fraction, sigma,
                          frame=fr.index, sigma_source=source, ci95=[max(0.0, lo), min(1.0, hi)],
                          diagnostics={"definition": definition, "okta": frac.okta, "main": main,
                                       "cloud_base_from": None if base is None else
                                       f"{base['estimator']}/{base['method']}",
                                       "thesis_cloudiness": frac.thesis_cloudiness,
                                       "n_cloud": frac.n_cloud, "n_clear": frac.n_clear,
                                       "in_doubt": frac.in_doubt, "in_doubt_cloudy": frac.in_doubt_cloudy,
                                       "sigma_in_doubt": frac.sigma_in_doubt}))
        if frac.in_doubt > CLOUD_FRACTION_MAX_DOUBT:
            flag(out[-1], "unavailable", f"the segmentation leaves {100 * frac.in_doubt:.0f} % of the sky in doubt, "
                 f"more than {100 * CLOUD_FRACTION_MAX_DOUBT:.0f} %: its interval does not bound a whole region's class")
    return out


def run_cloudiness(ctx: Context) -> None:
    methods = [ctx.main_segmentation] + [m for m in ctx.options.compare_segmentations if m != ctx.main_segmentation]
    for st in ctx.obs.stations:
        for fr in st.frames:
            for method in methods:
                _guard(ctx, "cloudiness", method, st.name,
                       lambda st=st, fr=fr, method=method: _cloudiness_frame(ctx, st, fr, method))


