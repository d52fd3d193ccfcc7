"""Stages 3-5 of the field pipeline: cloud base from two cameras, from one camera with the wind, from the network."""

from __future__ import annotations

import math

import numpy as np

from allsky_core.errors import InputError, NoDetectionError
from allsky_core.pipeline.context import Context, normalise, pairs, _geometry, _guard, _module, _position, utc_seconds
from allsky_core.pipeline.records import _num, record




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

    See :mod:`allsky_core.pipeline.uncertainty`. Two or more stations: the common part of the
    stereo propagation at points on the estimated base along the record's pixels (for a
    network, the smallest over the pairs with the first station, to first order a network
    is at least as good as its best pair). One station: the one-camera scale/zenith model.
    """
    from allsky_core.pipeline import uncertainty as hu  # noqa: PLC0415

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
                    u = hu.stereo_common_uncertainty(
                        ctx.calibrations[a.name], ctx.calibrations[b.name], ctx.positions_enu_m[a.name],
                        ctx.positions_enu_m[b.name], pix, r["estimate"] - ref_alt, MATCH_SIGMA_PX,
                        cov_cal_ab=hu.calibration_cross_covariance(ctx.calibrations[a.name], b.name))
                    if u is not None and (best is None or u["sigma_m"] < best["sigma_m"]):
                        best = u
                if best is None:
                    raise NoDetectionError("no pixel of the record lies on the base plane in both views")
                hu.combine(r, best["sigma_m"], "calibration", common_half95=best["half95_m"],
                           calibration_in_propagation=best["calibration_included"],
                           calibration_propagation=best["propagation"], match_sigma_px=MATCH_SIGMA_PX,
                           heading_cov_ab_deg2=best["heading_cov_ab_deg2"])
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


def _heading_cross(ctx: Context, a, b):
    """The two stations' calibration cross-covariance (6x6, where fitted together), or None."""
    from allsky_core.pipeline import uncertainty as hu  # noqa: PLC0415

    return hu.calibration_cross_covariance(ctx.calibrations[a.name], b.name)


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
               station_altitude_m=a.altitude_m, cov_cal_ab=_heading_cross(ctx, a, b))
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


def run_cloud_base_one_camera(ctx: Context) -> None:
    for st in ctx.obs.stations:
        if len(st.frames) < 2 or st.wind is None:
            continue

        def one(st=st):
            mod = _geometry("cloudbase_one")
            f1, f2 = st.frames[0], st.frames[1]
            res = mod.cloud_base_one_camera(f1.image, f2.image, ctx.camera(st.name),
                                            utc_seconds(f2.utc) - utc_seconds(f1.utc), st.wind["speed_mps"],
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


