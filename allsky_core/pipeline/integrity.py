"""Stage 9 of the field pipeline: integrity — model error in the sigmas, flags, protection levels.

A wrong number with a wide interval is safe; a wrong number with a tight interval is not. The
estimators' sigmas (bootstrap spread plus calibration covariance, :mod:`.uncertainty`) describe
measurement noise only. This stage adds the *model* error that shows when the views or the
estimators disagree, flags what it cannot bound, and gives each located cloud a protection
level (PL) in the sense of GNSS integrity monitoring (RTCA DO-229 / ICAO SARPs): the bound a
user may fly by, exceeded with probability at most the integrity risk while the flag is not
``unavailable``.

Checks and the sigma they add (all in quadrature to the record's sigma, named in
``diagnostics.model_error``; the record's ``integrity`` is ``ok``, ``degraded`` or ``unavailable``
and ``integrity_reasons`` says why):

* **few features** (stereo, sweep): a bootstrap over ``n`` points is a normal interval; with
  few points Student's t applies: the estimator part is scaled by ``t(0.975, n-1) / 1.96``;
  fewer than :data:`MIN_POINTS` points is ``degraded``.
* **silhouette consistency** (two cameras): the region of the first view at the record's pixel
  is put on planes of trial altitudes and projected into the second view; the share of it that
  lands on the second view's cloud mask is the overlap profile ``f(h)``. Altitudes with
  ``f >= max f - SILHOUETTE_TOLERANCE`` are consistent with both silhouettes. An estimate
  outside that set gets the distance to it as a 95 % half-width (sigma ``d / 1.96``) and is
  ``degraded``; a set wider than a factor :data:`FLAT_RATIO` (a flat or double peak: touching
  clouds, a cloud near one zenith and low in the other view) is ``degraded``. No overlap at any
  altitude (the second view does not see the region) is ``degraded`` too.
* **cross-method** (plane sweep vs sparse stereo, XOR vs direct tops): two estimates of one cloud
  that differ by more than their combined 95 % interval cannot both be right; each gets
  ``|d| / 1.96`` so that its interval reaches the other (``degraded``). A cloud seen by one
  method only is ``degraded`` (``no cross-check``).
* **physical range**: a base outside :data:`BASE_RANGE_M` above the station, a top below its base
  or above :data:`TOP_MAX_M`, a sweep peak at the sweep's limit: ``unavailable`` (the interval is
  kept but not claimed: ``interval_claimed = false``).
* **priors**: a heading from the nominal mount (sun hidden, no partner) is ``degraded`` with the
  reason, and so is every record of that station (its sigma is already in the calibration
  covariance, but nothing in the scene checks it). A per-cloud base on such a heading also takes
  the silhouette profile with the second view turned by +-1.96 of the priors' combined sigma, over
  the whole physical range: a wrong heading moves the silhouettes' agreement rather than blurring
  it, so the interval reaches the estimate moved as far as the turned views move the agreement's
  centre (``heading_prior``).
* **sun residual**: a sun heading whose sun pixel the adjusted camera misses by ``r`` px, ``rho``
  px from the zenith, carries ``r / rho`` rad of heading model error (and that times the range on
  the station's east/north); ``degraded`` above 3 times the sun's pixel sigma.
* **nominal mount**: a heading from the sun or a partner fit further from the station's nominal
  mount than their 95 % interval carries the difference over 1.96 as model error (its interval
  reaches the nominal reading) and is ``degraded``, with every record of that station.
* positions and widths on a cloud's base inherit its model error (``distance / height`` and
  ``width / height`` times the base's model sigma) and its flag.
* **footprint areas** (two cameras): a width whose region and the second view's region under it
  cover different areas ``A`` and ``R A`` on the base plane gets ``w |sqrt(R) - 1| / 1.96``, so
  that its interval reaches the width the second view's footprint gives.
* **a located cloud's own height** (two cameras): the located region's silhouette profile against
  the partner view over the physical base range gives the heights both views agree on; where the
  plane its one-camera position and its widths stand on is the scene's base (no per-cloud base
  under it) or lies outside those heights (a neighbour's base, through the unsplit region), their
  intervals span the values at the set's ends (``degraded``); a scene-level base under a region the
  partner never holds leaves the height unmeasured (``unavailable``).
* **Feret width**: its interval reaches down to the cross-track width's (eq. 2.4) lower end (the
  along-sight extent of a thick cloud on the base plane).
* **tops** below the heights where their base region's two silhouettes agree: ``unavailable``.

Protection levels (records of estimator ``integrity``, one pair per located cloud and station):
vertical ``PL = K_v sigma_base`` with ``K_v`` the two-sided normal quantile of the integrity risk
(3.29 at 1e-3), or, where another base method monitors it, the larger of that and the solution
separation ``|base - other| + K_v sigma_other`` (:func:`_separation_pl`: the error bound were the base
used faulted and the monitor not), horizontal ``PL = K_h max(sigma_east, sigma_north)`` with
``K_h = sqrt(-2 ln risk)`` (3.72; the tail of a circular normal of the larger axis's sigma, which
bounds an elliptical one). Assumptions: the sigma overbounds the error's tails as a normal (the
random-layout study ``scenes/studies/integrity.toml`` tests it), and faults the checks above do
not see are rarer than the risk. The flag is ``unavailable`` where the base record is, where the
base is not monitored (one method, a detected disagreement, a heading from the nominal mount alone,
a base shared by several located clouds or a region holding several clouds' bases), where a
horizontal position has no partner region in the second view that passes the pairing tests
(nothing checks its one-camera centre), where the second view's region under a located cloud fails
those tests (both levels: the views disagree on what the region holds), or where the PL exceeds the alert limit
(:data:`ALERT_LIMIT_VERTICAL_M`, :data:`ALERT_LIMIT_HORIZONTAL_M`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from allsky_core.pipeline.records import Z95, _num, ci95_from_sigma

#: Default integrity risk of the protection levels (probability of an error beyond the PL) [-].
INTEGRITY_RISK = 1e-3
#: Base heights above the station a cumulus base can have (the lifting condensation level of a
#: near-surface parcel: ~125 m per kelvin of dew-point depression, 1-60 K) [m].
BASE_RANGE_M = (120.0, 7500.0)
#: Highest cloud top above the station (mid-latitude tropopause) [m].
TOP_MAX_M = 16000.0
#: Fewest stereo points for an ``ok`` base [-].
MIN_POINTS = 6
#: Overlap tolerance of the silhouette-consistent altitudes [-].
SILHOUETTE_TOLERANCE = 0.1
#: Trial altitudes of the silhouette profile, as multiples of the estimate [-].
SILHOUETTE_RANGE = (0.25, 4.0)
#: Consistent set wider than this ratio (hi / lo): flat or double peak [-].
FLAT_RATIO = 2.0
#: Default alert limits a UAV team would set (vertical, horizontal) [m].
ALERT_LIMIT_VERTICAL_M = 500.0
ALERT_LIMIT_HORIZONTAL_M = 1000.0
#: Model-error floor of every cloud base, relative to its height above the station [-]. The visible
#: outline of a volume cloud is its soft lower edge, 0-11 % above the base (README, bench_frontier);
#: 0.10 is the smallest round value that brings the tuning seeds (1-12 of
#: ``scenes/studies/integrity.toml``, profile ``tuning``) to >= 90 % coverage for both base methods.
BASE_RELATIVE_FLOOR = 0.10
#: Model-error floor of every cloud top, relative to its base's height above the station [-]. On the
#: tuning seeds' thick random cumulus (400-1000 m) both top methods read most tops far too low (the
#: upper part of the cloud is hidden behind its own near side); 1.0 is the smallest round value that
#: brings both to >= 90 % there. It says what the tops are worth: their intervals are honest, not useful.
TOP_RELATIVE_FLOOR = 1.0
#: Most region pixels used for a silhouette profile [-].
_MAX_REGION_PX = 400

GEOMETRY_QUANTITIES = ("cloud_base_altitude_m", "cloud_top_altitude_m", "cloud_east_m", "cloud_north_m",
                       "cloud_distance_m", "cloud_width_m", "cloud_latitude_deg", "cloud_longitude_deg")
_RANK = {"ok": 0, "degraded": 1, "unavailable": 2}
#: Segmentations whose clear-sky model uses the sun's position in the image (through the camera's
#: heading): their cloud fractions stand on the heading.
SUN_SEGMENTATIONS = ("clear_sky_colour", "clear_sky_fit")


def k_vertical(risk: float = INTEGRITY_RISK) -> float:
    """Two-sided normal multiplier of an integrity risk (3.29 at 1e-3) [-]."""
    from scipy.stats import norm  # noqa: PLC0415

    return float(norm.isf(risk / 2.0))


def k_horizontal(risk: float = INTEGRITY_RISK) -> float:
    """Circular-normal (Rayleigh) multiplier of an integrity risk: sqrt(-2 ln risk) (3.72 at 1e-3) [-]."""
    return math.sqrt(-2.0 * math.log(risk))


def student_factor(n: int) -> float:
    """t(0.975, n-1) / 1.96: how much wider a 95 % interval from n points is than a normal one [-]."""
    from scipy.stats import t  # noqa: PLC0415

    if n is None or n < 2:
        return float(t.ppf(0.975, 1)) / Z95
    return float(t.ppf(0.975, n - 1)) / Z95


# -- record-level helpers ---------------------------------------------------------------------


def flag(rec: dict, level: str, reason: str) -> None:
    """Raise a record's integrity flag to ``level`` (never lowers it) and add the reason."""
    cur = rec.get("integrity") or "ok"
    if _RANK[level] > _RANK[cur]:
        rec["integrity"] = level
    rec.setdefault("integrity_reasons", [])
    if reason not in rec["integrity_reasons"]:
        rec["integrity_reasons"].append(reason)


def add_model_error(rec: dict, name: str, sigma) -> None:
    """Add a model-error sigma in quadrature to a record's sigma and widen its ci95 on both sides."""
    s = _num(sigma)
    if s is None or s <= 0 or _num(rec.get("estimate")) is None:
        return
    me = rec.setdefault("diagnostics", {}).setdefault("model_error", {})
    me[name] = math.hypot(float(me.get(name, 0.0)), s)
    s0 = _num(rec.get("sigma"))
    est = float(rec["estimate"])
    rec["sigma"] = math.hypot(s0 or 0.0, s)
    ci = rec.get("ci95")
    if ci and _num(ci[0]) is not None and _num(ci[1]) is not None:
        rec["ci95"] = [est - math.hypot(est - float(ci[0]), Z95 * s), est + math.hypot(float(ci[1]) - est, Z95 * s)]
    else:
        rec["ci95"] = ci95_from_sigma(est, rec["sigma"])
    src = rec.get("sigma_source") or "none"
    if "model" not in src:
        rec["sigma_source"] = "model" if src == "none" else f"{src}+model"


def span_interval(rec: dict, name: str, lo: float, hi: float) -> None:
    """Widen a record's ci95 to hold ``[lo, hi]`` as well (a range the data cannot tell apart); its sigma
    becomes at least the widened interval's larger half-width / 1.96."""
    est = _num(rec.get("estimate"))
    if est is None:
        return
    ci = rec.get("ci95") or ci95_from_sigma(est, rec.get("sigma")) or [est, est]
    new = [min(float(ci[0]), lo), max(float(ci[1]), hi)]
    half = max(est - new[0], new[1] - est) / Z95
    s0 = _num(rec.get("sigma")) or 0.0
    if half > s0:
        me = rec.setdefault("diagnostics", {}).setdefault("model_error", {})
        me[name] = math.sqrt(max(half**2 - s0**2, 0.0))
        rec["sigma"] = half
        src = rec.get("sigma_source") or "none"
        if "model" not in src:
            rec["sigma_source"] = "model" if src == "none" else f"{src}+model"
    rec["ci95"] = new


def scale_estimator_part(rec: dict, factor: float, name: str) -> None:
    """Scale the estimator's own part of a record's sigma (``diagnostics.sigma_estimator``) by ``factor``."""
    d = rec.get("diagnostics") or {}
    s_est = _num(d.get("sigma_estimator"))
    if s_est is None or factor <= 1.0:
        return
    add_model_error(rec, name, s_est * math.sqrt(factor**2 - 1.0))


def complete(rec: dict) -> None:
    """Every record has a sigma and a ci95, or ``sigma_missing_reason``; and an integrity flag."""
    rec.setdefault("integrity", "ok" if rec.get("status") == "ok" else "unavailable")
    rec.setdefault("integrity_reasons", [])
    if rec.get("status") != "ok":
        rec["sigma_missing_reason"] = f"no estimate: {rec.get('reason') or 'the estimator failed'}"
        rec["interval_claimed"] = False
        return
    est, s = _num(rec.get("estimate")), _num(rec.get("sigma"))
    if est is None:
        rec["sigma_missing_reason"] = "no estimate value"
        rec["interval_claimed"] = False
        flag(rec, "unavailable", "no estimate value")
        return
    if s is None:
        d = rec.get("diagnostics") or {}
        why = d.get("sigma_missing_reason") or d.get("sigma_calibration_error") or (
            "the estimator gives no uncertainty for this quantity")
        rec["sigma_missing_reason"] = str(why)
        rec["ci95"] = rec.get("ci95") if rec.get("ci95") else None
        flag(rec, "unavailable", f"no sigma: {why}")
    elif not rec.get("ci95") or _num(rec["ci95"][0]) is None or _num(rec["ci95"][1]) is None:
        rec["ci95"] = ci95_from_sigma(est, s)
    rec["interval_claimed"] = rec.get("integrity") != "unavailable" and rec.get("ci95") is not None


# -- the two-camera silhouette check ----------------------------------------------------------


def _region_pixels(mask, camera, pixel, zenith_max_deg: float = 75.0):
    from scipy import ndimage  # noqa: PLC0415

    zen, _ = camera.zenith_azimuth_maps()
    with np.errstate(invalid="ignore"):
        m = mask & (np.degrees(zen) < zenith_max_deg)
    lab = ndimage.label(m, structure=np.ones((3, 3), bool))[0]
    h, w = lab.shape
    c, r = int(round(float(pixel[0]))), int(round(float(pixel[1])))
    if not (0 <= r < h and 0 <= c < w):
        return None
    k = lab[r, c]
    if k == 0:
        win = lab[max(0, r - 2): r + 3, max(0, c - 2): c + 3]
        pos = win[win > 0]
        if not pos.size:
            return None
        k = np.bincount(pos).argmax()
    rr, cc = np.nonzero(lab == k)
    pix = np.stack([cc, rr], axis=1).astype(float)
    if pix.shape[0] > _MAX_REGION_PX:
        pix = pix[np.linspace(0, pix.shape[0] - 1, _MAX_REGION_PX).astype(int)]
    return pix


def silhouette_profile(cam_a, cam_b, enu_a, enu_b, mask_a, mask_b, pixel, altitudes_up_m) -> dict | None:
    """Overlap of view A's region at ``pixel``, put on planes at ``altitudes_up_m`` (ENU up), with B's mask.

    Returns ``{"altitudes_m", "overlap", "n_region_px"}`` or None (no region at the pixel).
    """
    pix = _region_pixels(mask_a, cam_a, pixel)
    if pix is None or not len(pix):
        return None
    return _pixels_profile(cam_a, cam_b, enu_a, enu_b, pix, mask_b, altitudes_up_m)


def _pixels_profile(cam_a, cam_b, enu_a, enu_b, pix, mask_b, altitudes_up_m) -> dict | None:
    """:func:`silhouette_profile` of given pixels ``(u, v)`` of view A."""
    if pix.shape[0] > _MAX_REGION_PX:
        pix = pix[np.linspace(0, pix.shape[0] - 1, _MAX_REGION_PX).astype(int)]
    d, ok = cam_a.unproject(pix)
    d = d[ok & (d[:, 2] > 1e-3)]
    if not len(d):
        return None
    o_a, o_b = np.asarray(enu_a, float), np.asarray(enu_b, float)
    hb, wb = mask_b.shape
    out = []
    for up in altitudes_up_m:
        t = (up - o_a[2]) / d[:, 2]
        p = o_a + t[:, None] * d - o_b
        n = np.linalg.norm(p, axis=1)
        q, vis = cam_b.project(p / n[:, None])
        u = np.round(q[:, 0]).astype(int)
        v = np.round(q[:, 1]).astype(int)
        inside = vis & (u >= 0) & (u < wb) & (v >= 0) & (v < hb)
        hit = np.zeros(len(p), bool)
        hit[inside] = mask_b[v[inside], u[inside]]
        out.append(float(hit.sum()) / len(p))
    return {"altitudes_m": [float(a) for a in altitudes_up_m], "overlap": out, "n_region_px": int(len(d))}


def silhouette_check(profile: dict, estimate_up_m: float) -> dict:
    """The consistent altitudes of a silhouette profile and how the estimate sits in them.

    Returns ``{"f_max", "f_estimate", "lo_m", "hi_m", "outside_m", "flat"}`` (``outside_m``: distance
    from the estimate to the consistent set, 0 inside; ``lo_m``/``hi_m`` None when nothing overlaps).
    """
    alt = np.asarray(profile["altitudes_m"], float)
    f = np.asarray(profile["overlap"], float)
    f_max = float(f.max()) if f.size else 0.0
    f_est = float(np.interp(estimate_up_m, alt, f)) if f.size else 0.0
    if f_max <= 0.05:
        return {"f_max": f_max, "f_estimate": f_est, "lo_m": None, "hi_m": None, "outside_m": None, "flat": None}
    good = alt[f >= f_max - SILHOUETTE_TOLERANCE]
    lo, hi = float(good.min()), float(good.max())
    outside = 0.0 if f_est >= f_max - SILHOUETTE_TOLERANCE else float(min(abs(estimate_up_m - good)))
    return {"f_max": f_max, "f_estimate": f_est, "lo_m": lo, "hi_m": hi, "outside_m": outside,
            "flat": bool(hi / max(lo, 1e-9) > FLAT_RATIO)}


# -- the stage ---------------------------------------------------------------------------------


def _pair_names(station: str) -> list:
    return [s for s in str(station).split("+") if s]


def _is_base(r) -> bool:
    return r.get("status") == "ok" and r.get("quantity") == "cloud_base_altitude_m" and _num(r.get("estimate")) is not None


def _scene_base_unmeasured(recs: list, scene_base: dict) -> str | None:
    """Why a scene-level base does not stand for every cloud the stations locate, or None.

    A scene base is a mix of the clouds its points fall on; the scene it describes (the scorer's
    truth, and what a flight plan reads from it) is every cloud in view. Located clouds of the
    base's stations without a base of their own are clouds it may not hold: their bases are not
    measured, and can lie outside its interval. On the integrity study's 256 px run of seeds
    2231-2290 two scene bases read 2310-2560 m over the two or three clouds measured at that height,
    while the stations' other located clouds, without bases, held the low ones the truth's mean
    is dominated by (660 and 880 m): z 5.3-7.3, flagged ok.
    """
    names = set(_pair_names(scene_base.get("station", "")))
    located = [r for (st, _), r in _distance_records(recs).items() if st in names]
    missing = sum((r.get("diagnostics") or {}).get("own_cloud_base") is None for r in located)
    if missing == 0:
        return None
    return (f"scene base: {missing} of {len(located)} located clouds have no base of their own; "
            "the scene base may not hold theirs")


def _prior_headings(recs: list) -> dict:
    """``{station: heading sigma [deg] or None}`` of the stations whose heading is the nominal mount's
    alone (method ``+compass``: no sun, no partner fit)."""
    return {str(r["station"]): _num(r.get("sigma")) for r in recs
            if r.get("estimator") == "calibration" and r.get("quantity") == "heading_deg"
            and r.get("status") == "ok" and str(r.get("method")).endswith("+compass")}


def _prior_turn_deg(prior: dict | None, a: str, b: str) -> float:
    """The relative turn of two views a prior heading allows at 95 %: 1.96 times the combined sigma of
    the stations' prior headings (0 where neither is a prior) [deg]."""
    return Z95 * math.hypot(*[float((prior or {}).get(x) or 0.0) for x in (a, b)])


def _turned(cam, turn_deg: float):
    """``cam`` with its heading turned by ``turn_deg``."""
    m = cam.mount
    return dataclasses.replace(cam, mount=dataclasses.replace(m, heading_deg=(m.heading_deg + turn_deg) % 360.0))


def _check_bases(recs: list, stations: dict, ctx=None) -> None:
    """Model error and flags of the cloud-base records (see the module docstring)."""
    bases = [r for r in recs if _is_base(r)]
    prior = _prior_headings(recs)
    for r in bases:
        names = _pair_names(r["station"])
        alt0 = float(stations.get(names[0], {}).get("altitude_m") or 0.0) if names else 0.0
        h = float(r["estimate"]) - alt0
        d = r.get("diagnostics") or {}
        lo, hi = BASE_RANGE_M
        if not lo <= h <= hi:
            flag(r, "unavailable", f"base {h:.0f} m above the station is outside the physical range {lo:.0f}-{hi:.0f} m")
        if d.get("at_sweep_limit"):
            flag(r, "unavailable", "plane-sweep peak at the sweep's limit")
        n = d.get("n_points")
        if isinstance(n, (int, float)) and n > 0 and r.get("cloud") != "scene":
            scale_estimator_part(r, student_factor(int(n)), "few_points")
            if n < MIN_POINTS:
                flag(r, "degraded", f"only {int(n)} stereo points")
        if r.get("method") == "plane_sweep" and d.get("n_frontier") == 0 and r.get("cloud") != "scene":
            # The far-outline sweep measures the outline the two views share; with no frontier tile it
            # matched none (on the tuning seeds and the diagonal scene every such base was a false
            # low match onto another cloud, 200-450 m for clouds at 1150-2500 m).
            flag(r, "unavailable", "plane sweep: no frontier tile on this cloud (no outline matched)")
        if ctx is not None and len(names) >= 2 and r.get("cloud") != "scene" and r.get("pixel"):
            _silhouette(ctx, r, names[0], names[1], prior)
    # scene-level bases: a mix of the clouds' bases (the estimator's median over all points, the truth
    # a pixel-weighted mean); in a field of several bases its value lies anywhere between them
    for r in bases:
        if r.get("cloud") != "scene":
            continue
        # the field's spread is the same whatever measures it: every per-cloud base of the scene, any method
        per = [float(x["estimate"]) for x in bases if x.get("cloud") not in (None, "scene")
               and x.get("integrity") != "unavailable"]
        if len(per) >= 2:
            het = max(float(np.std(per, ddof=1)), (max(per) - min(per)) / (2.0 * Z95))
            add_model_error(r, "heterogeneity", het)
            flag(r, "ok" if max(per) - min(per) <= Z95 * (_num(r.get("sigma")) or 0.0) else "degraded",
                 f"scene base over {len(per)} per-cloud bases {min(per):.0f}-{max(per):.0f} m")
        else:
            flag(r, "degraded", "scene base: fewer than two per-cloud bases to bound the field's spread")
        why = _scene_base_unmeasured(recs, r)
        if why:
            flag(r, "degraded", why)
    # cross-method: same pair, same cloud label
    groups: dict = {}
    for r in bases:
        if r.get("cloud") in (None, "scene"):
            continue
        groups.setdefault((r["estimator"], r["station"], r["cloud"]), []).append(r)
    for (est, st, cl), rs in groups.items():
        if len(rs) < 2:
            if len(_pair_names(st)) >= 2:
                flag(rs[0], "degraded", "no cross-check: one base method only on this cloud")
            continue
        for i, r1 in enumerate(rs):
            others = [r2 for r2 in rs if r2 is not r1]
            for r2 in others:
                dd = float(r1["estimate"]) - float(r2["estimate"])
                s = math.hypot(_num(r1.get("sigma")) or 0.0, _num(r2.get("sigma")) or 0.0)
                r1["diagnostics"].setdefault("cross_check", {})[r2["method"]] = {"difference_m": dd, "sigma_m": s}
                if abs(dd) > Z95 * s:
                    r1.setdefault("_cross", []).append((r2["method"], abs(dd)))
    for r in bases:
        for m, dd in r.pop("_cross", []):
            add_model_error(r, "cross_method", dd / Z95)
            flag(r, "degraded", f"disagrees with {m} by {dd:.0f} m (beyond their combined 95 % interval)")
    # the edge-definition floor last: it is common to both methods, so the cross-check does not count it
    for r in bases:
        names = _pair_names(r["station"])
        alt0 = float(stations.get(names[0], {}).get("altitude_m") or 0.0) if names else 0.0
        add_model_error(r, "edge_definition", BASE_RELATIVE_FLOOR * abs(float(r["estimate"]) - alt0))


def _silhouette(ctx, r: dict, a: str, b: str, prior: dict | None = None) -> None:
    """The silhouette check of one per-cloud base (module docstring). Where a station's heading is a
    prior (``prior``: station -> sigma), the profile is also taken with the second view turned by
    +-1.96 combined sigmas, and the interval reaches the estimate moved as the agreement's centre
    moves under those turns (model error ``heading_prior``). A wrong heading does not blur the
    silhouettes' agreement, it moves it: on the integrity study's 256 px blind runs 256j and 256k
    (seeds 2651-2770) plane-sweep bases on compass headings read 240-330 m at sigmas of 34-44 m for
    clouds at 2.6-3.0 km (z down to -78), ``degraded`` but claiming their intervals."""
    mask_a, mask_b = ctx.cloud_masks.get((a, 0)), ctx.cloud_masks.get((b, 0))
    if mask_a is None or mask_b is None or a not in ctx.calibrations or b not in ctx.calibrations:
        return
    cam_a = getattr(ctx.calibrations[a], "camera", ctx.calibrations[a])
    cam_b = getattr(ctx.calibrations[b], "camera", ctx.calibrations[b])
    ref_alt = ctx.obs.reference.altitude_m
    up = float(r["estimate"]) - ref_alt
    ea, eb = ctx.positions_enu_m[a], ctx.positions_enu_m[b]
    h_a = max(up - float(ea[2]), 10.0)
    alts = float(ea[2]) + h_a * np.geomspace(*SILHOUETTE_RANGE, 41)
    alts = np.sort(np.append(alts, up))
    try:
        prof = silhouette_profile(cam_a, cam_b, ea, eb, mask_a, mask_b, r["pixel"], alts)
    except Exception as exc:  # noqa: BLE001 (the check is skipped, and says so)
        r["diagnostics"]["silhouette_error"] = f"{type(exc).__name__}: {exc}"
        return
    if prof is None:
        return
    chk = silhouette_check(prof, up)
    r["diagnostics"]["silhouette"] = {k: v for k, v in chk.items()}
    if chk["lo_m"] is not None:
        r["diagnostics"]["silhouette"].update(lo_altitude_m=chk["lo_m"] + ref_alt, hi_altitude_m=chk["hi_m"] + ref_alt)
    if chk["lo_m"] is None:
        flag(r, "degraded", f"the region is not on {b}'s cloud mask at any trial altitude")
        return
    lo, hi = chk["lo_m"] + ref_alt, chk["hi_m"] + ref_alt
    if chk["outside_m"] and chk["outside_m"] > 0:
        flag(r, "degraded", f"silhouettes agree at {lo:.0f}-{hi:.0f} m, not at the estimate")
    if chk["flat"]:
        flag(r, "degraded", f"flat or double silhouette peak ({lo:.0f}-{hi:.0f} m)")
    if (chk["outside_m"] and chk["outside_m"] > 0) or chk["flat"]:
        # The two silhouettes cannot tell the altitudes of [lo, hi] apart: the interval spans them.
        span_interval(r, "silhouette", lo, hi)
    turn = _prior_turn_deg(prior, a, b)
    if turn <= 0:
        return
    # Where the silhouettes agree under a turned view, the estimate moves with them: each end is the
    # estimate scaled by the ratio of the turned and the unturned agreement sets' centres (geometric
    # means of their heights above A). The ends of the turned sets themselves would count the
    # silhouettes' own spread, already in the interval, once more at each end.
    station_up = float(ea[2])  # the profile's altitudes, like ``up``, are above the reference
    centre = _set_centre_m(chk, station_up)
    ends = [up]
    # a turned view may agree far from the estimate: the trial altitudes reach the physical range
    wide = np.unique(np.concatenate([alts, float(ea[2]) + np.geomspace(*BASE_RANGE_M, 41)]))
    for sign in (-1.0, 1.0):
        try:
            prof_t = silhouette_profile(cam_a, _turned(cam_b, sign * turn), ea, eb, mask_a, mask_b, r["pixel"], wide)
        except Exception:  # noqa: BLE001 (that end adds nothing)
            continue
        chk_t = None if prof_t is None else silhouette_check(prof_t, up)
        if chk_t is not None and chk_t["lo_m"] is not None:
            ends.append(station_up + (up - station_up) * _set_centre_m(chk_t, station_up) / centre)
    ends = [x + ref_alt for x in ends]
    r["diagnostics"]["silhouette"]["heading_prior"] = {"turn_deg": turn, "lo_altitude_m": min(ends),
                                                       "hi_altitude_m": max(ends)}
    span_interval(r, "heading_prior", min(ends), max(ends))


def _set_centre_m(chk: dict, station_up_m: float) -> float:
    """Geometric centre of a silhouette check's agreement set, as a height above the station [m]."""
    return math.sqrt(max(chk["lo_m"] - station_up_m, 1.0) * max(chk["hi_m"] - station_up_m, 1.0))


def _base_index(recs: list) -> dict:
    """(estimator, method, station, cloud) -> the first base record of ``recs`` with those, for every
    station of its pair: :func:`_base_of`'s search, made once per check instead of once per record."""
    index: dict = {}
    for r in recs:
        if _is_base(r):
            for name in _pair_names(r["station"]):
                index.setdefault((r["estimator"], r["method"], name, r.get("cloud")), r)
    return index


def _base_of(rec: dict, recs: list, index: dict | None = None):
    """The base record a location/width record stands on (own cloud base or the scene's), or None.

    ``index``: :func:`_base_index` of ``recs`` (made here when not given); the first matching base
    in ``recs`` order either way.
    """
    d = rec.get("diagnostics") or {}
    src = str(d.get("cloud_base_from") or "")
    if "/" not in src:
        return None
    est, meth = src.split("/", 1)
    own = d.get("own_cloud_base")
    want = own if own else "scene"
    if index is None:
        index = _base_index(recs)
    return index.get((est, meth, str(rec["station"]), want))


def _distance_records(recs: list) -> dict:
    """(station, cloud) -> the located cloud's distance record (status ok)."""
    return {(str(r["station"]), r.get("cloud")): r for r in recs if r.get("estimator") == "cloud_location"
            and r.get("quantity") == "cloud_distance_m" and r.get("status") == "ok"}


def _degrade_station_geometry(recs: list, reasons: dict) -> None:
    """Flag every geometry record that stands on a station of ``reasons`` (station -> reason) ``degraded``."""
    if not reasons:
        return
    for r in recs:
        if r.get("status") != "ok" or r.get("quantity") not in GEOMETRY_QUANTITIES:
            continue
        for st in _pair_names(r["station"]):
            if st in reasons:
                flag(r, "degraded", reasons[st])


def _check_positions(recs: list, stations: dict) -> None:
    index = _base_index(recs)  # the bases are not changed below
    for r in recs:
        if r.get("status") != "ok" or r.get("estimator") not in ("cloud_location", "cloud_width"):
            continue
        base = _base_of(r, recs, index)
        if base is None:
            continue
        me = (base.get("diagnostics") or {}).get("model_error") or {}
        s_model = math.sqrt(sum(float(v) ** 2 for v in me.values())) if me else 0.0
        alt = float(stations.get(str(r["station"]), {}).get("altitude_m") or 0.0)
        h = max(float(base["estimate"]) - alt, 1.0)
        if s_model > 0 and r["quantity"] in ("cloud_east_m", "cloud_north_m", "cloud_distance_m", "cloud_width_m"):
            if r["quantity"] == "cloud_width_m":
                scale = abs(float(r["estimate"])) / h
            else:
                # A base error moves the cloud along its station's ray only, yet east and north both
                # take the distance's share: the share across the ray stands in for the error across
                # it that no term models (which part of a cloud, or of several, the region holds). On
                # the 256 px blind run with seeds 2831-2890, each component by its own offset alone
                # left an `ok` east at z -4.6 (a cloud due south, 5 deg of azimuth off); across the
                # ray the `ok` positions' errors reach 0.11 (p90) and 0.21 (p99) of the cloud's
                # cross-track width (docs/integrity-study.md).
                dist = _num((r.get("diagnostics") or {}).get("distance_m"))
                dist = dist if dist is not None else next(
                    (abs(float(x["estimate"])) for x in recs if x.get("estimator") == "cloud_location"
                     and x.get("quantity") == "cloud_distance_m" and x.get("station") == r["station"]
                     and x.get("cloud") == r["cloud"] and x.get("method") == r["method"]
                     and _num(x.get("estimate")) is not None), abs(float(r["estimate"])))
                scale = dist / h
            add_model_error(r, "base_model_error", s_model * scale)
        if r["quantity"] == "cloud_width_m":
            _check_width_footprints(r)
        for reason in base.get("integrity_reasons") or []:
            flag(r, base.get("integrity") or "ok", f"base: {reason}")
        if base.get("cloud") == "scene":
            # the rule the protection levels apply: the scene's base is not this cloud's measurement
            flag(r, "degraded", "on the scene-level base: no per-cloud base under this cloud")
        r["diagnostics"]["integrity_base"] = f"{base['method']} {base['station']} {base['cloud']}"
    # the rule the horizontal protection levels apply (_unpaired): a position the second view does not
    # pair is a one-camera centre nothing checks. On the integrity study's development runs 6-12 such
    # locations held 90-94 % of the truths, and the two beyond 5 sigma flagged ok on run 11 were of them.
    locs = _distance_records(recs)
    for r in recs:
        if r.get("status") != "ok" or r.get("estimator") not in ("cloud_location", "cloud_width"):
            continue
        loc = locs.get((str(r["station"]), r.get("cloud")))
        why = None if loc is None else _unpaired(loc)
        if why:
            flag(r, "degraded", why)


def _check_width_footprints(r: dict) -> None:
    """A width whose two views' footprints differ in area carries the difference as model error.

    The location stage puts the region and the second view's region under it on the same base
    plane (``geometry.georef``); one cloud's two footprints there have the same area, and a ratio
    ``R`` (second / first) says the views hold different parts of it or of its neighbours (touching
    clouds merged in one view, a cloud seen edge-on in one and from below in the other). A width
    scales with the square root of the area, so the second view's footprint gives ``w sqrt(R)``:
    as the cross-method rule does, the width gets ``w |sqrt(R) - 1| / 1.96`` so that its interval
    reaches that value. On the integrity study's development runs at 256 px (seeds 2071-2170) the
    quarter of the cross-track widths with ``|ln R| > 0.27`` held 84 % of the truths (rms z 2.4),
    the other three quarters 93-97 %.
    """
    ratio = _num((r.get("diagnostics") or {}).get("partner_area_ratio"))
    w = _num(r.get("estimate"))
    if ratio is None or w is None or not ratio > 0:
        return
    add_model_error(r, "footprint_area_disagreement", abs(w) * abs(math.sqrt(ratio) - 1.0) / Z95)


#: Zenith limit and smallest region of the located clouds (``georef.locate_clouds``' defaults) [deg], [px].
LOCATE_ZENITH_MAX_DEG = 75.0
LOCATE_MIN_PIXELS = 20
#: Trial heights above the station of a located cloud's own silhouette profile: the physical base
#: range, log-spaced [m].
HEIGHT_TRIALS = 61
_BASE_DEPENDENT_CENTRES = ("far_edge", "footprint", "pair_tangent", None)


def _location_labels(ctx, station: str):
    """The located regions of a station's first frame, labelled as the location stage labels them."""
    from allsky_core.geometry._common import label_clouds, view_mask  # noqa: PLC0415

    mask = ctx.cloud_masks.get((station, 0))
    cal = ctx.calibrations.get(station)
    if mask is None or cal is None:
        return None
    cam = getattr(cal, "camera", cal)
    m = np.asarray(mask, bool) & view_mask(cam, LOCATE_ZENITH_MAX_DEG)
    return label_clouds(m, LOCATE_MIN_PIXELS, split=ctx.options.location_split)[0]


def _region_heights(ctx, station: str, cloud: str, labels, pixel, boxes=None, prior: dict | None = None):
    """The heights (altitudes [m]) at which a located region of ``station`` and the partner view's cloud mask
    agree: ``silhouette_check`` of its profile over the physical base range, with ``partner``; or None.

    ``boxes``: ``ndimage.find_objects(labels)``, so that each region is read in its bounding box
    (the same pixels, in the same order, as a pass over the whole image). ``prior``: station ->
    heading sigma of the headings from the nominal mount alone; where either view's is one, the
    heights also hold those at which the partner view turned by +-1.96 of their combined sigma
    agrees (as :func:`_silhouette` does for the bases)."""
    try:
        k = int(str(cloud).rsplit(":", 1)[1])
    except (IndexError, ValueError):
        return None
    if pixel is not None:
        c, r = int(round(float(pixel[0]))), int(round(float(pixel[1])))
        h, w = labels.shape
        if not (0 <= r < h and 0 <= c < w) or not (labels[max(0, r - 2): r + 3, max(0, c - 2): c + 3] == k).any():
            return None  # not the location stage's labels (another preset): no check
    partner = next((o.name for o in ctx.obs.stations if o.name != station and o.name in ctx.calibrations
                    and (o.name, 0) in ctx.cloud_masks), None)
    if boxes is None:
        from scipy import ndimage  # noqa: PLC0415

        boxes = ndimage.find_objects(labels)
    box = boxes[k - 1] if 0 < k <= len(boxes) else None
    if partner is None or box is None:
        return None
    cam_a = getattr(ctx.calibrations[station], "camera", ctx.calibrations[station])
    cam_b = getattr(ctx.calibrations[partner], "camera", ctx.calibrations[partner])
    ea, eb = np.asarray(ctx.positions_enu_m[station], float), np.asarray(ctx.positions_enu_m[partner], float)
    rr, cc = np.nonzero(labels[box] == k)
    rr, cc = rr + box[0].start, cc + box[1].start
    pix = np.stack([cc, rr], axis=1).astype(float)
    alts = float(ea[2]) + np.geomspace(*BASE_RANGE_M, HEIGHT_TRIALS)
    mask_b = np.asarray(ctx.cloud_masks[(partner, 0)], bool)
    prof = _pixels_profile(cam_a, cam_b, ea, eb, pix, mask_b, alts)
    if prof is None:
        return None
    chk = silhouette_check(prof, float(alts[0]))
    lo, hi = chk["lo_m"], chk["hi_m"]
    turn = _prior_turn_deg(prior, station, partner)
    if turn > 0:
        for sign in (-1.0, 1.0):
            prof_t = _pixels_profile(cam_a, _turned(cam_b, sign * turn), ea, eb, pix, mask_b, alts)
            chk_t = None if prof_t is None else silhouette_check(prof_t, float(alts[0]))
            if chk_t is not None and chk_t["lo_m"] is not None:
                lo = chk_t["lo_m"] if lo is None else min(lo, chk_t["lo_m"])
                hi = chk_t["hi_m"] if hi is None else max(hi, chk_t["hi_m"])
    ref_alt = float(ctx.obs.reference.altitude_m)
    return {"partner": partner, "station_up_m": float(ea[2]), "station_en_m": ea[:2], "ref_alt_m": ref_alt,
            "lo_m": None if lo is None else lo + ref_alt,
            "hi_m": None if hi is None else hi + ref_alt, "f_max": chk["f_max"], "profile": prof,
            "heading_turn_deg": turn}


def _check_location_heights(recs: list, ctx) -> None:
    """A located cloud's own height against the base its position and widths stand on.

    The position (one camera) and the widths scale with the height of the plane they are put on.
    That plane is the cloud's own base where the base estimator measured this region, else the
    scene's base (a mix of the field's clouds) or a base matched through the unsplit region (a
    neighbour's). The region's own silhouette profile against the partner view over the physical
    base range gives the heights both views agree on; where the base used is the scene's, or lies
    outside that set, the record's interval spans its values at the set's ends (``degraded``:
    ``height from silhouettes``). A scene-level base under a region the partner view does not hold
    at any height leaves the cloud's height unmeasured (``unavailable``). On a heading from the
    nominal mount alone the set also holds the heights the partner view agrees at when turned by
    the prior's 95 % range (:func:`_region_heights`).
    """
    if ctx is None:
        return
    prior = _prior_headings(recs)
    labels_of: dict = {}
    boxes_of: dict = {}
    heights: dict = {}
    for r in recs:
        if (r.get("status") != "ok" or r.get("estimator") not in ("cloud_location", "cloud_width")
                or r.get("quantity") not in ("cloud_east_m", "cloud_north_m", "cloud_distance_m", "cloud_width_m")
                or _num(r.get("estimate")) is None or str(r.get("method", "")).startswith("thesis")):
            continue
        st = str(r["station"])
        d = r.get("diagnostics") or {}
        base_alt = _num(d.get("cloud_base_altitude_m"))
        if base_alt is None or st not in ctx.calibrations:
            continue
        if st not in labels_of:
            try:
                labels_of[st] = _location_labels(ctx, st)
            except Exception:  # noqa: BLE001 (no labels: no check, said in the diagnostics)
                labels_of[st] = None
            if labels_of[st] is not None:
                from scipy import ndimage  # noqa: PLC0415

                boxes_of[st] = ndimage.find_objects(labels_of[st])
        if labels_of[st] is None:
            continue
        key = (st, r.get("cloud"))
        if key not in heights:
            try:
                heights[key] = _region_heights(ctx, st, r.get("cloud"), labels_of[st], r.get("pixel"), boxes_of[st],
                                               prior)
            except Exception as exc:  # noqa: BLE001
                heights[key] = None
                d["height_check_error"] = f"{type(exc).__name__}: {exc}"
        hc = heights[key]
        if hc is None:
            continue
        scene = d.get("own_cloud_base") is None
        centre = d.get("centroid")
        base_dependent = r["quantity"] == "cloud_width_m" or centre in _BASE_DEPENDENT_CENTRES
        if not base_dependent:
            continue
        up_base = base_alt - hc["ref_alt_m"] - hc["station_up_m"]
        d["height_check"] = {"partner": hc["partner"], "lo_m": hc["lo_m"], "hi_m": hc["hi_m"], "f_max": hc["f_max"]}
        if hc["lo_m"] is None:
            if scene:
                d["height_check"]["unmeasured"] = True
                flag(r, "unavailable", f"height of this cloud unmeasured: scene-level base, and {hc['partner']}'s "
                                       f"mask does not hold the region at any height")
            continue
        lo_up = hc["lo_m"] - hc["ref_alt_m"] - hc["station_up_m"]
        hi_up = hc["hi_m"] - hc["ref_alt_m"] - hc["station_up_m"]
        inside = lo_up <= up_base <= hi_up
        if inside and not scene:
            continue
        if up_base <= 1.0:
            continue
        ratios = (lo_up / up_base, hi_up / up_base)
        d["height_check"]["height_ratios"] = list(ratios)
        est = float(r["estimate"])
        if r["quantity"] in ("cloud_width_m", "cloud_distance_m"):
            vals = [est * q for q in ratios]
        else:
            i = 0 if r["quantity"] == "cloud_east_m" else 1
            s0 = float(hc["station_en_m"][i])
            vals = [s0 + (est - s0) * q for q in ratios]
        span_interval(r, "height_from_silhouettes", min(vals), max(vals))
        where = "the scene-level base" if scene else "a base outside them"
        flag(r, "degraded", f"height from silhouettes {hc['lo_m']:.0f}-{hc['hi_m']:.0f} m; on {where} "
                            f"({base_alt:.0f} m)")


def _check_top_heights(recs: list, stations: dict) -> None:
    """A cloud top on a base its location's silhouette check did not confirm spans the heights it did.

    The tops stand on the base their cloud's location stands on, and scale with it as the location
    does: a top's height above the station is a distance times the tangent of an elevation, and the
    distance is the base's height times the tangent of the zenith angle. Where
    :func:`_check_location_heights` widened the location to the silhouette heights' ends (a
    scene-level base, or a base outside them), the top's interval spans its values at the same
    ratios of height (``degraded``); where it left the cloud's height unmeasured, the top is
    ``unavailable`` too. On the integrity study's development runs 6-12 (seeds 1411-1930), tops on a
    scene-level base held 80 % (direct elevation) and 89 % (XOR) of the truths, against 97-98 % on
    a base of their own.
    """
    locs = _distance_records(recs)
    for r in recs:
        if (r.get("status") != "ok" or r.get("quantity") != "cloud_top_altitude_m"
                or _num(r.get("estimate")) is None):
            continue
        first = _pair_names(r["station"])[0]
        loc = locs.get((first, r.get("cloud")))
        hc = ((loc or {}).get("diagnostics") or {}).get("height_check") or {}
        if hc.get("unmeasured"):
            flag(r, "unavailable", "height of this cloud unmeasured (its location's silhouette check)")
            continue
        ratios = hc.get("height_ratios")
        if not ratios:
            continue
        alt = float(stations.get(first, {}).get("altitude_m") or 0.0)
        top = float(r["estimate"])
        vals = [alt + (top - alt) * float(q) for q in ratios]
        span_interval(r, "height_from_silhouettes", min(vals), max(vals))
        flag(r, "degraded", f"height from silhouettes {hc['lo_m']:.0f}-{hc['hi_m']:.0f} m (its location's check)")


def _check_feret(recs: list) -> None:
    """The maximum Feret diameter's interval reaches down to the cross-track width's (eq. 2.4).

    On the base plane a cloud's silhouette runs along the line of sight by about its thickness x
    tan(zenith) beyond its footprint (the flat-cloud assumption); across the line of sight it
    does not. The Feret diameter, the region's largest extent, holds that elongation; eq. 2.4 does
    not, and is never larger. The footprint's largest diameter lies between the two, so the Feret
    interval's lower end is at most eq. 2.4's (model error ``along_sight_extent``).
    """
    eq = {(str(r["station"]), r.get("cloud")): r for r in recs if r.get("status") == "ok"
          and r.get("quantity") == "cloud_width_m" and r.get("method") == "eq24_cross_track"
          and _num(r.get("estimate")) is not None}
    for r in recs:
        if (r.get("status") != "ok" or r.get("quantity") != "cloud_width_m" or r.get("method") != "max_feret"
                or _num(r.get("estimate")) is None):
            continue
        e = eq.get((str(r["station"]), r.get("cloud")))
        if e is None:
            continue
        ci_e = e.get("ci95") or ci95_from_sigma(float(e["estimate"]), e.get("sigma"))
        lo = float(ci_e[0]) if ci_e and _num(ci_e[0]) is not None else float(e["estimate"])
        span_interval(r, "along_sight_extent", lo, float(r["estimate"]))


def _check_tops(recs: list, stations: dict) -> None:
    tops = [r for r in recs if r.get("status") == "ok" and r.get("quantity") == "cloud_top_altitude_m"
            and _num(r.get("estimate")) is not None]
    for r in tops:
        d = r.get("diagnostics") or {}
        alt = float(stations.get(_pair_names(r["station"])[0], {}).get("altitude_m") or 0.0)
        top = float(r["estimate"])
        base = _num(d.get("cloud_base_altitude_m"))
        if base is not None:
            add_model_error(r, "hidden_top", TOP_RELATIVE_FLOOR * abs(base - alt))
        if base is not None and top < base:
            flag(r, "unavailable", f"top {top:.0f} m below its cloud's base {base:.0f} m")
        if top - alt > TOP_MAX_M:
            flag(r, "unavailable", f"top {top - alt:.0f} m above the station is above the tropopause ({TOP_MAX_M:.0f} m)")
        s = _num(r.get("sigma"))
        if base is not None and s is not None and s > max(top - base, 1.0):
            flag(r, "degraded", "sigma larger than the cloud's thickness")
    for r in tops:
        # the base under the top (the cloud top's anchors are whole regions, whose labels need not be
        # the split locations'): the base record of that value
        first = _pair_names(r["station"])[0]
        alt_first = float(stations.get(first, {}).get("altitude_m") or 0.0)
        b = _num((r.get("diagnostics") or {}).get("cloud_base_altitude_m"))
        base = next((x for x in recs if _is_base(x) and first in _pair_names(x["station"]) and b is not None
                     and abs(float(x["estimate"]) - b) < 1e-6), None)
        if base is not None:
            for reason in base.get("integrity_reasons") or []:
                flag(r, base.get("integrity") or "ok", f"base: {reason}")
            fault = _unmonitored(base)
            if fault:
                flag(r, "degraded", f"base: {fault}")
            sil = (base.get("diagnostics") or {}).get("silhouette") or {}
            lo_sil = _num(sil.get("lo_altitude_m"))
            if lo_sil is not None and float(r["estimate"]) < lo_sil:
                # the two views' outlines of the base's region meet no lower than lo_sil: a cloud reaches that high
                flag(r, "unavailable", f"top {float(r['estimate']):.0f} m below the heights where the two views' "
                                       f"silhouettes of its region agree ({lo_sil:.0f}-{float(sil['hi_altitude_m']):.0f} m)")
        # a top is above its base: the interval stops at the base's lower 95 % bound (or the ground)
        ci = r.get("ci95")
        floor = float(base["ci95"][0]) if base is not None and base.get("ci95") else alt_first
        if ci and _num(ci[0]) is not None and float(ci[0]) < floor <= float(r["estimate"]):
            r["ci95"] = [floor, float(ci[1])]
        s = _num(r.get("sigma"))
        if s is not None and s > float(r["estimate"]) - alt_first:
            flag(r, "unavailable", f"sigma {s:.0f} m exceeds the top's height above the station: no information")
    lowest_base = min((float(r["estimate"]) for r in recs if _is_base(r) and r.get("cloud") != "scene"
                       and r.get("integrity") != "unavailable"), default=None)
    for r in tops:
        if lowest_base is not None and float(r["estimate"]) < lowest_base:
            flag(r, "unavailable", f"top {float(r['estimate']):.0f} m below every cloud base of the scene "
                                   f"(lowest {lowest_base:.0f} m)")
    groups: dict = {}
    for r in tops:
        groups.setdefault((_pair_names(r["station"])[0], r.get("cloud")), []).append(r)
    for rs in groups.values():
        for r1 in rs:
            for r2 in rs:
                if r1 is r2:
                    continue
                dd = abs(float(r1["estimate"]) - float(r2["estimate"]))
                s = math.hypot(_num(r1.get("sigma")) or 0.0, _num(r2.get("sigma")) or 0.0)
                if dd > Z95 * s:
                    add_model_error(r1, "cross_method", dd / Z95)
                    flag(r1, "degraded", f"disagrees with {r2['method']} by {dd:.0f} m")


def _check_calibration(recs: list, stations: dict) -> None:
    prior = _prior_headings(recs)
    for r in recs:
        if (r.get("estimator") == "calibration" and r.get("quantity") == "heading_deg" and r.get("status") == "ok"
                and str(r.get("method")).endswith("+compass")):
            # a prior nothing in the scene checks (no sun; a partner fit would say +partner): its sigma is
            # the field team's claim, and a wrong claim passes unseen (the demo scene's B: 3 deg, +-1 deg)
            flag(r, "degraded", "heading from the nominal mount only (sun not used): an unchecked prior, "
                                "its sigma as stated")
    # a sun solution the compass gate rejected is not used downstream, and claims no interval: its
    # heading contradicts the nominal mount and its tilt came from the same sun pixel (seed 1172:
    # 4.05 +- 0.55 deg against a true 0.51 deg); it stays in the records to show what was rejected
    for r in recs:
        if (r.get("estimator") == "calibration" and str(r.get("method")).endswith("_sun_rejected")
                and r.get("status") == "ok"):
            flag(r, "unavailable", "from a sun solution rejected by the compass gate (its heading contradicts "
                                   "the nominal mount): not used downstream")
    # headings of one station by different routes (sun, compass, partner fit) must agree within their sigmas
    heads: dict = {}
    for r in recs:
        if (r.get("estimator") == "calibration" and r.get("quantity") == "heading_deg" and r.get("status") == "ok"
                and _num(r.get("estimate")) is not None and _num(r.get("sigma")) is not None):
            heads.setdefault(str(r["station"]), []).append(r)
    for rs in heads.values():
        for r1 in rs:
            for r2 in rs:
                if r1 is r2:
                    continue
                dd = abs((float(r1["estimate"]) - float(r2["estimate"]) + 180.0) % 360.0 - 180.0)
                if dd > Z95 * math.hypot(float(r1["sigma"]), float(r2["sigma"])):
                    flag(r1, "degraded", f"heading disagrees with {r2['method']} by {dd:.1f} deg")
    for r in recs:
        if r.get("status") != "ok" or not prior:
            continue
        if r.get("quantity") in GEOMETRY_QUANTITIES:
            for st in _pair_names(r["station"]):
                if st in prior:
                    s = prior[st]
                    flag(r, "degraded", f"{st}'s heading from the nominal mount"
                                        + (f" (+- {s:g} deg)" if s is not None else ""))
        elif (r.get("estimator") == "cloudiness" and r.get("method") in SUN_SEGMENTATIONS
              and str(r.get("station")) in prior):
            # a clear-sky model that places the sun through the heading: its cloud fraction stands on it
            # too (seeds 2591-2650: a shaded base read as clear sky with the sun put 6 deg off, z -5.1)
            s = prior[str(r["station"])]
            flag(r, "degraded", f"the clear-sky model's sun placed by {r['station']}'s heading from the nominal mount"
                                + (f" (+- {s:g} deg)" if s is not None else ""))


def _check_nominal_mounts(recs: list, ctx) -> None:
    """A heading measured in the scene (sun, partner fit) that contradicts the station's nominal mount.

    The compass gate (:func:`allsky_core.pipeline.calibrate.compass_gate`) rejects only gross
    contradictions (five sigmas, at least 10 deg); a sun taken from a bright cloud edge next to a
    hidden sun can sit 5-15 deg off with a sub-degree sigma. Where the two readings disagree beyond
    their 95 % interval, which one is right is unknown: the heading's interval is widened to reach the
    nominal reading (model error ``nominal_mount``, the difference over 1.96) and the heading and every
    record of that station are ``degraded``.
    """
    if ctx is None:
        return
    nominal = {}
    for st in ctx.obs.stations:
        m = getattr(st, "mount", None)
        if m is not None and _num(m.get("heading_sigma_deg")) is not None:
            nominal[st.name] = (float(m["heading_deg"]), float(m["heading_sigma_deg"]))
    bad = {}
    for r in recs:
        if (r.get("estimator") != "calibration" or r.get("quantity") != "heading_deg" or r.get("status") != "ok"
                or "compass" in str(r.get("method")) or str(r.get("station")) not in nominal):
            continue
        h, s = _num(r.get("estimate")), _num(r.get("sigma"))
        if h is None or s is None:
            continue
        h0, s0 = nominal[str(r["station"])]
        dd = abs((h - h0 + 180.0) % 360.0 - 180.0)
        if dd > Z95 * math.hypot(s, s0):
            add_model_error(r, "nominal_mount", dd / Z95)
            flag(r, "degraded", f"heading {dd:.1f} deg from the nominal mount ({h0:g} +- {s0:g} deg)")
            bad[str(r["station"])] = max(dd, bad.get(str(r["station"]), 0.0))
    _degrade_station_geometry(recs, {st: f"{st}'s heading {dd:.1f} deg from its nominal mount"
                                     for st, dd in bad.items()})


def _check_partner_headings(recs: list) -> None:
    """A heading turned from a partner's carries the model error and flags of the partner's heading.

    The partner fit turns the partner's calibrated heading by the measured relative heading, with
    the partner calibration's own sigma; what the checks above add to the partner's heading record
    (a sun residual, a contradicted nominal mount) is not in that calibration. On the 256 px
    availability run (seeds 2071-2110) station A's sun heading was widened to 7.2 deg by both checks
    (9.1 deg off), and station B's heading turned from it kept 0.89 deg (6.1 deg off, z -6.8, ``ok``).
    The turned heading now carries the partner's model errors (``partner_<name>``) and flags, and the
    records of its station are ``degraded`` with it.
    """
    used = {}
    for r in recs:
        m = str(r.get("method"))
        if (r.get("estimator") == "calibration" and r.get("quantity") == "heading_deg" and r.get("status") == "ok"
                and not m.endswith(("_replaced", "_unused", "_rejected", "+partner"))):
            used.setdefault(str(r["station"]), r)
    bad = {}
    for r in recs:
        if (r.get("estimator") != "calibration" or r.get("quantity") != "heading_deg" or r.get("status") != "ok"
                or not str(r.get("method")).endswith("+partner")):
            continue
        partner = str((r.get("diagnostics") or {}).get("partner") or "")
        src = used.get(partner)
        if src is None or partner == str(r["station"]):
            continue
        me = (src.get("diagnostics") or {}).get("model_error") or {}
        for name, sig in me.items():
            add_model_error(r, f"partner_{name}", sig)
        for reason in src.get("integrity_reasons") or []:
            flag(r, src.get("integrity") or "ok", f"partner {partner}'s heading: {reason}")
        if me:
            bad[str(r["station"])] = partner
    _degrade_station_geometry(recs, {st: f"{st}'s heading turned from {p}'s, which carries model error"
                                     for st, p in bad.items()})


#: A sun residual above this many of the sun's own pixel sigmas is an inconsistency the fit did not absorb [-].
SUN_RESIDUAL_SIGMAS = 3.0


def _check_sun_headings(recs: list, ctx) -> None:
    """A sun heading whose sun pixel the adjusted camera does not reproduce carries the miss as model error.

    The orientation fit adjusts the lens centre, focal length, heading and tilt to the sun's pixel
    within their priors (horizon ring, lens spec); where the priors hold the camera away from the
    sun, the sun's residual stays (a sun partly behind a cloud, a glare centroid, a tilt the ring
    misreads). A residual within :data:`SUN_RESIDUAL_SIGMAS` times the sun's pixel sigma is one the
    adjustment expects, already in its covariance. Beyond, the residual ``|r|`` px at ``rho`` px from
    the zenith pixel is a heading ambiguity of up to ``|r| / rho`` rad, added in quadrature to the
    heading's sigma (``sun_residual``) and, times the distance, to the east and north of that
    station's located clouds, and the records are ``degraded`` (on the integrity study's development
    seeds 1201-1410 adding every residual left the sun headings' rms z at 0.73 where the adjustment's
    own sigma gave 0.79-0.96 for FOV 185-190 lenses).
    """
    if ctx is None:
        return
    extra: dict = {}
    for name, cal in ctx.calibrations.items():
        d = getattr(cal, "diagnostics", None) or {}
        res = d.get("sun_residuals_px")
        pix = d.get("sun_pixel_px")
        if not res or pix is None or not str(d.get("heading_source", "")).startswith("sun"):
            continue
        cam = getattr(cal, "camera", cal)
        z, ok = cam.project(np.array([[0.0, 0.0, 1.0]]))
        if not ok[0]:
            continue
        rho = float(np.hypot(*(np.asarray(pix, float)[:2] - z[0])))
        r = float(max(np.hypot(*np.asarray(x, float)[:2]) for x in res))
        if rho < 1.0:
            continue
        s_px = _num(d.get("sun_sigma_px")) or 0.0
        if r > SUN_RESIDUAL_SIGMAS * s_px:
            extra[name] = (math.degrees(r / rho), r, True)
    if not extra:
        return
    for rec in recs:
        if rec.get("status") != "ok" or _num(rec.get("estimate")) is None:
            continue
        st = str(rec.get("station"))
        if st not in extra:
            continue
        s_deg, r_px, bad = extra[st]
        if (rec.get("estimator") == "calibration" and rec.get("quantity") == "heading_deg"
                and rec.get("method") == "auto"):
            add_model_error(rec, "sun_residual", s_deg)
            if bad:
                flag(rec, "degraded", f"sun residual {r_px:.1f} px after the fit (heading +- {s_deg:.1f} deg)")
        elif rec.get("estimator") == "cloud_location" and rec.get("quantity") in ("cloud_east_m", "cloud_north_m"):
            dist = _num((rec.get("diagnostics") or {}).get("distance_m"))
            if dist is None:
                dist = next((abs(float(x["estimate"])) for x in recs if x.get("estimator") == "cloud_location"
                             and x.get("quantity") == "cloud_distance_m" and x.get("station") == rec["station"]
                             and x.get("cloud") == rec["cloud"] and _num(x.get("estimate")) is not None), None)
            if dist:
                add_model_error(rec, "sun_residual", dist * math.radians(s_deg))
                if bad:
                    flag(rec, "degraded", f"{st}'s sun residual {r_px:.1f} px (heading +- {s_deg:.1f} deg)")


_GEODETIC_OF_LOCAL = {"cloud_latitude_deg": "cloud_north_m", "cloud_longitude_deg": "cloud_east_m"}


def _geodetic_follow_local(recs: list) -> None:
    """A cloud's latitude and longitude carry the sigma, interval and flags of its north and east.

    They are the same position in other units, but the checks above add model error and flags to
    the metric records only; without this the geodetic intervals kept the measurement-only sigma
    (on the integrity study's seeds 1271-1410 they held 73-77 % of the truths while north and east
    held 97 %). Degrees per metre as the location stage converts them
    (:func:`~allsky_core.pipeline.location.degrees_per_metre`).
    """
    from allsky_core.pipeline.location import degrees_per_metre  # noqa: PLC0415

    def key(r, q):
        return (r.get("method"), r.get("station"), r.get("cloud"), r.get("frame"), q)

    index = {key(r, r.get("quantity")): r for r in recs if r.get("estimator") == "cloud_location"}
    for r in recs:
        src = _GEODETIC_OF_LOCAL.get(r.get("quantity"))
        m = index.get(key(r, src)) if src and r.get("estimator") == "cloud_location" else None
        if m is None:
            continue
        for reason in m.get("integrity_reasons") or []:
            flag(r, m.get("integrity") or "ok", reason)
        est_m, est_g, sig_m = _num(m.get("estimate")), _num(r.get("estimate")), _num(m.get("sigma"))
        if est_m is None or est_g is None or sig_m is None:
            continue
        lat = index.get(key(r, "cloud_latitude_deg"), r)
        per_north, per_east = degrees_per_metre(_num(lat.get("estimate")) or 0.0)
        k = per_north if src == "cloud_north_m" else per_east
        r["sigma"] = sig_m * k
        ci = m.get("ci95")
        r["ci95"] = ([est_g + k * (float(ci[0]) - est_m), est_g + k * (float(ci[1]) - est_m)]
                     if ci and _num(ci[0]) is not None and _num(ci[1]) is not None else ci95_from_sigma(est_g, r["sigma"]))
        me = (m.get("diagnostics") or {}).get("model_error")
        if me:
            r.setdefault("diagnostics", {})["model_error"] = {n: float(v) * k for n, v in me.items()}
        r["sigma_source"] = m.get("sigma_source") or r.get("sigma_source")


def _prior_heading_reason(reasons) -> str | None:
    """A protection level cannot stand on a heading from the nominal mount alone: nothing in the scene
    checks it (no sun, no partner fit), so a wrong nominal heading is a fault no check sees (on the
    integrity study's seeds 1201-1270 a compass heading 6.5 deg off, 2.2 of its sigmas, put a cloud
    base at 220 m for a 1200 m cloud under a 256 m PL)."""
    for x in reasons or []:
        if "'s heading from the nominal mount" in x:
            return f"no fault detection of the heading: {x} (an unchecked prior)"
    return None


def _unmonitored(base: dict) -> str | None:
    """Why a base cannot carry a protection level (fault detection needs redundancy, as RAIM does), or None.

    A per-cloud base seen by one method only has nothing to detect a fault with; one that
    disagrees with the other method, or whose estimate the two views' silhouettes do not
    support, has a detected fault that cannot be excluded (which part is wrong is unknown). A scene-level base (no per-cloud estimate under the cloud) is not
    this cloud's measurement.
    """
    if base.get("cloud") == "scene":
        return "no per-cloud base under this cloud (scene-level base only)"
    reasons = base.get("integrity_reasons") or []
    prior = _prior_heading_reason(reasons)
    if prior:
        return prior
    if any(x.startswith("no cross-check") for x in reasons):
        return "no fault detection: one base method only"
    if any(x.startswith("disagrees with") for x in reasons):
        return "fault detected, not excluded: the base methods disagree"
    if any(x.startswith("silhouettes agree at") for x in reasons):
        return "fault detected, not excluded: the two views' silhouettes disagree with the base"
    return None


def _separation_pl(base: dict, bases: list, k: float):
    """Vertical PL of a base monitored by the other base methods on its cloud: ``max(k s0, |d| + k s1)``.

    Solution separation, as in advanced RAIM: where the base used (``x0 +- s0``) is faulted and the
    other method's (``x1 +- s1``) is not, the error of ``x0`` is ``(x0 - x1) + e1``, bounded by
    ``|d| + k s1`` at the integrity risk; where ``x0`` is fault-free, by ``k s0``. The cross-check
    (:func:`_check_bases`) only says ``d`` lies within the methods' combined 95 % interval, which a
    weak monitor (four stereo points and a sigma of kilometres) passes whatever the fault: its own
    sigma must enter the PL. A monitor whose estimate is ``unavailable`` is none. ``bases``: the base
    records of the assessment.

    Returns
    -------
    (float, dict or None, str or None)
        The PL [m], the separation's diagnostics (largest term), and why the base is not monitored.
    """
    s0 = float(base["sigma"])
    pl, sep = k * s0, None
    others = [r for r in bases if r is not base and r.get("estimator") == base.get("estimator")
              and r.get("station") == base.get("station") and r.get("cloud") == base.get("cloud")
              and _num(r.get("sigma")) is not None and _num(r.get("estimate")) is not None]
    usable = [r for r in others if r.get("integrity") != "unavailable"]
    if others and not usable:
        return pl, None, "no fault detection: the other base method's estimate is unavailable"
    for r in usable:
        d = float(base["estimate"]) - float(r["estimate"])
        term = abs(d) + k * float(r["sigma"])
        if term > pl:
            pl = term
            sep = {"method": r["method"], "difference_m": d, "sigma_m": float(r["sigma"]), "pl_m": term}
    return pl, sep, None


def _region_of_several_bases(loc: dict) -> str | None:
    """Why the base under a located cloud is ambiguous: its region holds distinct clouds' bases, or None.

    The location stage gives a located cloud the base whose pixel, put on its own plane, falls in
    the cloud's region of this station's mask (``region_bases_m`` where several do: touching
    clouds). Bases further apart than their joint 95 % interval are different clouds, and which of
    them lies under this cloud is not measured: on the integrity study's seeds 1481-1550 a region
    of station B holding a 1150 m and a 2330 m cloud took the 1180 m base (the smaller relative
    sigma) for the 2330 m cloud, 3.3 of its PL's sigmas below it.
    """
    bases = [(float(a), float(s) if s is not None else 0.0) for a, s in
             ((loc.get("diagnostics") or {}).get("region_bases_m") or [])]
    if len(bases) < 2:
        return None
    lo, hi = min(bases), max(bases)
    if hi[0] - lo[0] > Z95 * math.hypot(lo[1], hi[1]):
        return (f"association ambiguous: its region holds {len(bases)} clouds' bases "
                f"({lo[0]:.0f}-{hi[0]:.0f} m)")
    return None


def _unpaired(loc: dict) -> str | None:
    """Why a located cloud's position is not cross-checked by the second view, or None.

    With two stations the location stage looks for the region's partner: the second view's region
    under its footprint on its base plane, which must hold at least ``PAIR_MIN_SHARE`` of the
    footprint and an area within ``PAIR_MAX_AREA_RATIO`` of it (``geometry.georef``). A cloud without
    one keeps its one-camera centre, which nothing checks: where the second view holds no region
    under the footprint there is no fault detection; where it holds one that fails the tests, the
    views disagree on what the region is (touching clouds merged or split in one view), a fault
    detected and not excluded. On the integrity study's seeds 1551-1620 a region of station A
    merging clouds along its line of sight put its one-camera centre 1090 m from the cloud under
    its pixel, beyond its 988 m horizontal PL; its partner had failed the share test. A location
    without the pairing (one station) is not judged here.
    """
    d = loc.get("diagnostics") or {}
    if "partner_cloud" not in d or d.get("partner_cloud") is not None:
        return None
    share, ratio = _num(d.get("partner_share")), _num(d.get("partner_area_ratio"))
    if ratio is None:
        return "no fault detection of the position: the second view holds no region under this cloud"
    detail = f"area ratio {ratio:.2f}" + (f", share {share:.2f}" if share is not None else "")
    return f"fault detected, not excluded: the second view's region under this cloud fails the pairing ({detail})"


def protection_levels(recs: list, stations: dict, risk: float = INTEGRITY_RISK,
                      alert_vertical_m: float = ALERT_LIMIT_VERTICAL_M,
                      alert_horizontal_m: float = ALERT_LIMIT_HORIZONTAL_M) -> list:
    """One vertical and one horizontal protection-level record per located cloud (see the module docstring)."""
    from allsky_core.pipeline.records import record  # noqa: PLC0415

    kv, kh = k_vertical(risk), k_horizontal(risk)
    out = []
    locs = [r for r in recs if r.get("estimator") == "cloud_location" and r.get("status") == "ok"
            and r.get("quantity") == "cloud_east_m"]
    uses: dict = {}
    index = _base_index(recs)
    bases = [r for r in recs if _is_base(r)]
    for le in locs:
        b = _base_of(le, recs, index)
        if b is not None and b.get("cloud") != "scene":
            uses.setdefault((str(le["station"]), id(b)), set()).add(le["cloud"])
    norths: dict = {}  # (station, cloud, method) -> the first north record of that cloud
    for r in recs:
        if r.get("estimator") == "cloud_location" and r.get("status") == "ok" and r.get("quantity") == "cloud_north_m":
            norths.setdefault((r["station"], r.get("cloud"), r["method"]), r)
    for le in locs:
        ln = norths.get((le["station"], le["cloud"], le["method"]))
        base = _base_of(le, recs, index)
        common = dict(cloud=le["cloud"], pixel=le.get("pixel"), blob=le.get("blob"), frame=le.get("frame", 0))
        unpaired = _unpaired(le)
        # the vertical PL's solution separation, and whether the base is monitored at all (both PLs)
        pl_v, separation, weak = (_separation_pl(base, bases, kv) if base is not None and _num(base.get("sigma")) is not None
                                else (None, None, None))
        # vertical
        if base is None or _num(base.get("sigma")) is None:
            v = record("integrity", "protection_level", "cloud_base_altitude_m", le["station"],
                       None if base is None else base["estimate"], None, **common)
            if v["estimate"] is None:
                v.update(status="failed", reason="no base under this cloud")
            v.update(protection_level_m=None, integrity="unavailable", integrity_risk=risk,
                     alert_limit_m=alert_vertical_m,
                     integrity_reasons=["no base with a sigma under this cloud"],
                     sigma_missing_reason="no base with a sigma under this cloud", interval_claimed=False)
        else:
            s = float(base["sigma"])
            diag = {"base": f"{base['estimator']}/{base['method']} {base['station']} {base['cloud']}", "k": kv}
            if separation:
                diag["solution_separation"] = separation
            v = record("integrity", "protection_level", "cloud_base_altitude_m", le["station"], base["estimate"], s,
                       ci95=base.get("ci95"), sigma_source=base.get("sigma_source", "estimator"), **common,
                       diagnostics=diag)
            v.update(protection_level_m=pl_v, integrity=base.get("integrity", "ok"), integrity_risk=risk,
                     alert_limit_m=alert_vertical_m, integrity_reasons=list(base.get("integrity_reasons") or []),
                     interval_claimed=base.get("integrity") != "unavailable")
            fault = _unmonitored(base) or weak
            shared = uses.get((str(le["station"]), id(base)), set())
            if not fault and len(shared) > 1:
                fault = f"the base is shared by {len(shared)} located clouds of this station (association ambiguous)"
            if not fault:
                fault = _region_of_several_bases(le)
            if not fault:
                # A region the second view's region under it does not pair holds something else than the
                # cloud whose base it took (touching clouds merged in one view): on the integrity study's
                # 256 px run of seeds 3071-3130 a region of B merging a 442 m and a 1489 m cloud took the
                # 1489 m base and exceeded its 599 m vertical PL by 463 m (area ratio 0.19).
                fault = unpaired if unpaired and unpaired.startswith("fault detected") else None
            if fault:
                flag(v, "unavailable", fault)
            v["integrity_without_alert_limit"] = v["integrity"]
            if pl_v > alert_vertical_m:
                flag(v, "unavailable", f"PL {pl_v:.0f} m above the alert limit {alert_vertical_m:.0f} m")
            # as every record (and the horizontal PL): an unavailable PL does not claim its base's interval
            # for this cloud (a scene-level, shared or faulty base is not this cloud's measurement)
            v["interval_claimed"] = v["integrity"] != "unavailable" and v.get("ci95") is not None
        out.append(v)
        # horizontal
        se, sn = _num(le.get("sigma")), _num(ln.get("sigma")) if ln else None
        e_, n_ = _num(le.get("estimate")), _num(ln.get("estimate")) if ln else None
        hrec = record("integrity", "protection_level", "cloud_horizontal_position_m", le["station"],
                      math.hypot(e_, n_) if e_ is not None and n_ is not None else None, None, **common,
                      diagnostics={"east_m": le.get("estimate"), "north_m": ln.get("estimate") if ln else None,
                                   "k": kh, "sigma_east_m": se, "sigma_north_m": sn})
        worst = le.get("integrity", "ok")
        reasons = list(le.get("integrity_reasons") or [])
        if ln is not None and _RANK[ln.get("integrity", "ok")] > _RANK[worst]:
            worst = ln.get("integrity", "ok")
        if ln is not None:
            reasons += [x for x in ln.get("integrity_reasons") or [] if x not in reasons]
        hrec.update(integrity=worst, integrity_reasons=reasons, integrity_risk=risk, alert_limit_m=alert_horizontal_m,
                    position_enu_m=[le.get("estimate"), ln.get("estimate") if ln else None],
                    sigma_missing_reason="no east/north sigma", interval_claimed=False)
        fault = None if base is None else (_unmonitored(base) or weak)
        fault = fault or _prior_heading_reason(reasons)
        if base is not None and not fault and len(uses.get((str(le["station"]), id(base)), set())) > 1:
            fault = "the base is shared by several located clouds of this station (association ambiguous)"
        fault = fault or _region_of_several_bases(le)
        if fault:
            flag(hrec, "unavailable", f"base: {fault}")
        if unpaired:
            flag(hrec, "unavailable", unpaired)
        if e_ is None or n_ is None:
            hrec.update(status="failed", reason="no east/north position of this cloud", estimate=None)
        if se is None or sn is None:
            hrec["protection_level_m"] = None
            hrec.update(status="failed", reason="no east/north sigma of this cloud", estimate=None, ci95=None)
            flag(hrec, "unavailable", "no east/north sigma")
        else:
            pl = kh * max(se, sn)
            if hrec.get("estimate") is not None:
                # 1 sigma of the larger axis, which also bounds the error of the distance from the reference
                hrec.update(sigma=max(se, sn), sigma_source="propagation(east/north)",
                            ci95=ci95_from_sigma(hrec["estimate"], max(se, sn)))
                hrec.pop("sigma_missing_reason", None)
            hrec["protection_level_m"] = pl
            hrec["integrity_without_alert_limit"] = hrec["integrity"]
            if pl > alert_horizontal_m:
                flag(hrec, "unavailable", f"PL {pl:.0f} m above the alert limit {alert_horizontal_m:.0f} m")
        hrec["interval_claimed"] = hrec["integrity"] != "unavailable" and hrec.get("ci95") is not None
        out.append(hrec)
    return out


def assess_records(recs: list, stations: dict, ctx=None, risk: float = INTEGRITY_RISK) -> list:
    """Apply every check to a list of records (in place) and return the protection-level records.

    ``stations``: ``{name: {"altitude_m": ...}}`` (the estimates document's ``stations``). ``ctx``
    (a pipeline :class:`~allsky_core.pipeline.context.Context`) enables the silhouette check.
    """
    for r in recs:
        r.setdefault("integrity", "ok" if r.get("status") == "ok" else "unavailable")
        r.setdefault("integrity_reasons", [])
    _check_calibration(recs, stations)
    _check_sun_headings(recs, ctx)
    _check_nominal_mounts(recs, ctx)
    _check_partner_headings(recs)
    _check_bases(recs, stations, ctx)
    _check_positions(recs, stations)
    _check_location_heights(recs, ctx)
    _check_top_heights(recs, stations)
    _check_feret(recs)
    _check_tops(recs, stations)
    _geodetic_follow_local(recs)
    for r in recs:
        complete(r)
    pls = protection_levels(recs, stations, risk)
    return pls


def run_integrity(ctx) -> None:
    """Pipeline stage: model error, flags and protection levels on every record so far."""
    import time  # noqa: PLC0415

    t0 = time.perf_counter()
    stations = {s.name: {"altitude_m": s.altitude_m} for s in ctx.obs.stations}
    pls = assess_records(ctx.records, stations, ctx=ctx)
    ctx.records.extend(pls)
    timing = getattr(ctx, "timing_s", None)
    if isinstance(timing, dict):
        timing["integrity"] = timing.get("integrity", 0.0) + time.perf_counter() - t0
