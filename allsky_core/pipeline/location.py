"""Stage 6 of the field pipeline: geo-referenced cloud position and width at the estimated base."""

from __future__ import annotations

import math

import numpy as np

from allsky_core.errors import InputError, NoDetectionError, NoOverlapError
from allsky_core.pipeline.context import Context, normalise, _geometry, _guard, _position
from allsky_core.pipeline.records import _num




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
    """Located cloud label -> the per-cloud base record of the same cloud, where one exists; and
    label -> ``[[altitude_m, sigma_m], ...]`` of every base on its region where there are several.

    A per-cloud base's representative pixel (in its first station's image) is put on its own
    base plane and projected into this station's image; the record belongs to the located
    cloud whose connected region of this station's mask holds that pixel (labels of different
    estimators need not agree). Several bases on one region (touching clouds): the one with
    the smallest relative sigma (sigma over the base's height above the reference). A base's
    sigma grows with its height (parallax, and the integrity spans in metres), so the smallest
    sigma picked the lowest base: on the real WAHRSIS pair one 221 m plane-sweep base (two
    frontier pixels) on the merged region carried 18 of the med frame's tops to 230-385 m.
    """
    from scipy import ndimage  # noqa: PLC0415

    from allsky_core.pipeline import uncertainty as hu  # noqa: PLC0415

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
    def rel_sigma(r):
        sg, up = _num(r.get("sigma")), _num(r.get("estimate"))
        if sg is None or up is None or up - ref_alt <= 0:
            return math.inf
        return sg / (up - ref_alt)

    own = {label: min(rs, key=rel_sigma) for label, rs in cands.items()}
    region = {label: [[float(r["estimate"]), _num(r.get("sigma"))] for r in rs] for label, rs in cands.items() if len(rs) > 1}
    return own, region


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
    own, region_bases = _match_own_bases(ctx, st, locs, per_cloud)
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
                                **({"region_bases_m": region_bases[loc.cloud]} if loc.cloud in region_bases else {}),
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


#: Metres per degree of latitude on the sphere of the WGS-84 mean radius (a local scale: sigmas
#: of hundreds of metres, where the ellipsoid's 0.5 % difference in radius does not matter) [m].
M_PER_DEG = 6_371_008.8 * math.pi / 180.0


def degrees_per_metre(latitude_deg: float) -> tuple:
    """Degrees of latitude per metre north and of longitude per metre east at a latitude [deg/m]."""
    return 1.0 / M_PER_DEG, 1.0 / (M_PER_DEG * max(math.cos(math.radians(latitude_deg)), 1e-6))


def _location_sigmas(ctx: Context, st, loc, sigma_base_m) -> dict:
    """1-sigma of a located cloud's position and widths from its base sigma and the station's calibration.

    Radial (range) and cross-range parts from :func:`allsky_core.pipeline.uncertainty.position_sigmas_m`,
    rotated to east/north at the cloud's bearing; widths scale with height and focal length,
    plus one map cell. Quantity -> sigma, in the record's unit; ``diagnostics`` notes the parts.
    """
    from allsky_core.pipeline import uncertainty as hu  # noqa: PLC0415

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
    per_north, per_east = degrees_per_metre(loc.latitude_deg)
    rel_w = math.hypot(sh / max(h, 1e-9), hu.scale_rel_sigma(cal), getattr(loc, "sigma_shape_width_rel", 0.0))
    cell = float(loc.diagnostics.get("m_per_px", 0.0))
    width = {"eq24": math.hypot(loc.width_eq24_m * rel_w, cell), "feret": math.hypot(loc.width_feret_m * rel_w, cell)}
    return {"cloud_east_m": se, "cloud_north_m": sn, "cloud_distance_m": radial,
            "cloud_latitude_deg": sn * per_north, "cloud_longitude_deg": se * per_east,
            "_width": width,
            "diagnostics": {"sigma_radial_m": radial, "sigma_cross_range_m": cross, "sigma_base_used_m": sh}}


def run_location(ctx: Context) -> None:
    for st in ctx.obs.stations:
        if st.name not in ctx.calibrations:
            continue
        method = "thesis_georef" if ctx.options.method == "thesis" else "georef"
        _guard(ctx, "cloud_location", method, st.name, lambda st=st: _locate_station(ctx, st),
               quantity="cloud_distance_m")


