"""Scoring: compare ``estimates.json`` with the truth of a render directory.

Each estimate record is associated with a true cloud through the truth
``cloud_id`` mask at the record's ``pixel`` (or a majority vote over its
``blob``) in the first named station's frame; scene-level quantities (cloud
fraction, calibration parameters) are compared with the truth of the station.
The result is a list of score records (``score.json``) with at least
``estimator, method, quantity, station, cloud, estimate, truth, error,
rel_error, uncertainty``.

Error conventions: ``error = estimate - truth``; angles (heading) are wrapped
to [-180, 180) deg; ``rel_error = error / reference`` where the reference is
the height above the station for altitudes, the truth itself for distances,
widths, radii and cloud fractions, and undefined (None) for angles and pixel
coordinates.

Truth definitions of the per-cloud quantities (``synth/render.py``, ``synth/clouds.py``):
``width_m`` is the side of the cumulus's horizontal bounding box (its footprint
diameter). The location quantities (east, north, distance, latitude, longitude) are
scored against ``centroid_*``, the area centroid of the cloud's plan view (its mesh
projected vertically) at ``base_altitude_m``, the point a footprint centroid estimates;
truth written before that field existed has only ``centre_*``, the middle of the
horizontal extent, and is scored against it. The score record's ``definition`` says
which (``plan_centroid`` or ``extent_centre``).
The location estimators put the cloud's whole silhouette on the base plane (thesis
section 2.2.4, flat-cloud assumption): the centroid of that footprint shifts towards
the camera and its along-sight extent grows with the cloud's thickness; eq. 2.4 measures
across the line of sight (between the bounding-box side and its diagonal for the true
footprint), the maximum Feret diameter the largest extent. These are the estimators'
errors and are scored as such, against the physical truth. Where true clouds touch in
the image (one connected region of ``cloud_id``) the record is still compared with the
cloud at its pixel and carries ``merged_true_clouds`` (association ``...+merged``), so
reports can separate segmentation merges from geometry errors.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import numpy as np

from allsky_core.errors import InputError
from allsky_core.pipeline.records import _num, camera_quantities  # noqa: F401 (re-exported)
from allsky_core.formats import ESTIMATES_FORMAT
from synth.harness.truth import MissingTruthError, load_truth

#: Calibration quantities and how to read their truth from a Camera.
CALIBRATION_QUANTITIES = ("zenith_u_px", "zenith_v_px", "horizon_radius_px", "heading_deg", "tilt_deg")

#: Per-cloud quantities and their truth field (``cloud_east_m``/``north_m``/``distance_m`` are derived).
CLOUD_QUANTITIES = {
    "cloud_base_altitude_m": "base_altitude_m",
    "cloud_top_altitude_m": "top_altitude_m",
    "cloud_width_m": "width_m",
    "cloud_east_m": None,
    "cloud_north_m": None,
    "cloud_distance_m": None,
    "cloud_latitude_deg": "centre_latitude_deg",
    "cloud_longitude_deg": "centre_longitude_deg",
}

#: Per-cloud quantities scored against the cloud's location (see :func:`_location_truth`).
LOCATION_QUANTITIES = ("cloud_east_m", "cloud_north_m", "cloud_distance_m", "cloud_latitude_deg",
                       "cloud_longitude_deg")

CLOUD_FRACTION_DEFINITIONS = ("pixel_count", "area", "solid_angle")

#: Columns printed by :func:`format_table`.
TABLE_COLUMNS = ("estimator", "method", "quantity", "station", "cloud", "estimate", "truth", "error",
                 "rel_error", "uncertainty")


def read_station_positions(scene_dir) -> dict:
    """Geodetic position of each station from its ``observation.json``: ``{name: (lat, lon, alt)}``."""
    from allsky_core.pipeline.observation import station_dirs  # noqa: PLC0415

    out = {}
    for d in station_dirs(scene_dir):
        doc = json.loads((d / "observation.json").read_text())
        p = doc["position"]
        out[str(doc.get("station", d.name))] = (float(p["latitude_deg"]), float(p["longitude_deg"]),
                                               float(p["altitude_m"]))
    return out


def _wrap180(x):
    return (x + 180.0) % 360.0 - 180.0


def associate(truth_station, frame: int, pixel=None, blob=None, search_px: int = 2):
    """True cloud id at a pixel (or the majority over a blob), or None.

    Looks at the ``cloud_id`` truth mask; when the pixel itself is sky or ground,
    the most common cloud id within ``search_px`` pixels is taken.

    Returns
    -------
    (cloud_id, how) : (int or None, str)
    """
    ids = truth_station.arrays(frame)["cloud_id"]
    h, w = ids.shape
    pts = []
    if blob:
        pts = [(float(u), float(v)) for u, v in blob]
    elif pixel is not None:
        pts = [(float(pixel[0]), float(pixel[1]))]
    if not pts:
        return None, "none"
    votes = Counter()
    for u, v in pts:
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        c, r = int(round(u)), int(round(v))
        if 0 <= r < h and 0 <= c < w and ids[r, c] > 0:
            votes[int(ids[r, c])] += 1
    if votes:
        return votes.most_common(1)[0][0], "blob" if blob else "pixel"
    if len(pts) == 1:
        u, v = pts[0]
        if not (np.isfinite(u) and np.isfinite(v)):
            return None, "unmatched"
        c, r = int(round(u)), int(round(v))
        win = ids[max(0, r - search_px): r + search_px + 1, max(0, c - search_px): c + search_px + 1]
        pos = win[win > 0]
        if pos.size:
            vals, counts = np.unique(pos, return_counts=True)
            return int(vals[np.argmax(counts)]), "near_pixel"
    return None, "unmatched"


def true_clouds_in_region(truth_station, frame: int, pixel) -> list:
    """Ids of the true clouds in the connected cloudy region (8-connectivity of ``cloud_id > 0``) at ``pixel``.

    More than one id means the true clouds touch in this image: no segmentation can
    separate them, and an estimator's region there is the union of several clouds.
    """
    from scipy import ndimage  # noqa: PLC0415

    if pixel is None:
        return []
    ids = truth_station.arrays(frame)["cloud_id"]
    c, r = int(round(float(pixel[0]))), int(round(float(pixel[1])))
    h, w = ids.shape
    if not (0 <= r < h and 0 <= c < w):
        return []
    key = ("_regions", frame)
    cache = truth_station.__dict__.setdefault("_region_cache", {})
    if key not in cache:
        cache[key] = ndimage.label(ids > 0, structure=np.ones((3, 3), bool))[0]
    lab = cache[key]
    k = lab[r, c]
    if k == 0:
        win = lab[max(0, r - 2): r + 3, max(0, c - 2): c + 3]
        pos = win[win > 0]
        if not pos.size:
            return []
        k = np.bincount(pos).argmax()
    return sorted(int(v) for v in np.unique(ids[lab == k]) if v > 0)


def _pixel_zenith_deg(truth_station, pixel):
    if pixel is None:
        return None
    d, valid = truth_station.camera.unproject(np.asarray(pixel, float)[None, :])
    if not valid[0]:
        return None
    return float(np.degrees(np.arccos(np.clip(d[0, 2], -1, 1))))


def _visible_base_truth(truth_station, frame: int, zenith_max_deg: float = 70.0):
    """Pixel-weighted mean base altitude of the clouds a station sees within ``zenith_max_deg``
    (the truth of a scene-level cloud base)."""
    ids = truth_station.arrays(frame)["cloud_id"].copy()
    zen, _ = truth_station.camera.zenith_azimuth_maps()
    with np.errstate(invalid="ignore"):
        ids[~(np.degrees(zen) <= zenith_max_deg)] = 0
    clouds = {c["id"]: c for c in truth_station.frame(frame).get("clouds", [])}
    vals, counts = np.unique(ids[ids > 0], return_counts=True)
    num = sum(clouds[int(v)]["base_altitude_m"] * n for v, n in zip(vals, counts) if int(v) in clouds)
    den = sum(n for v, n in zip(vals, counts) if int(v) in clouds)
    return num / den if den else None


def _location_truth(cloud: dict) -> tuple[str, str] | None:
    """The truth field prefix and definition of a cloud's location: the plan-view centroid, or for
    truth written before it was recorded, the middle of the horizontal extent; None without either."""
    for prefix, definition in (("centroid", "plan_centroid"), ("centre", "extent_centre")):
        if cloud.get(f"{prefix}_latitude_deg") is not None:
            return prefix, definition
    return None


def _cloud_enu(cloud: dict, ref_geodetic):
    import pymap3d  # noqa: PLC0415

    lat0, lon0, alt0 = ref_geodetic
    loc = _location_truth(cloud)
    if loc is None:
        return None
    e, n, _ = pymap3d.geodetic2enu(cloud[f"{loc[0]}_latitude_deg"], cloud[f"{loc[0]}_longitude_deg"],
                                   cloud["base_altitude_m"], lat0, lon0, alt0)
    return float(e), float(n)


def _base_score(rec: dict) -> dict:
    out = {k: rec.get(k) for k in ("estimator", "method", "quantity", "station", "cloud", "frame", "pixel")}
    out.update(status=rec.get("status", "ok"), estimate=_num(rec.get("estimate")), truth=None, error=None,
               abs_error=None, rel_error=None, uncertainty=_num(rec.get("sigma")), ci95=rec.get("ci95"),
               covered=None, z_score=None, true_cloud=None, association=None, zenith_deg=None,
               reason=rec.get("reason"), definition=None, merged_true_clouds=None, merged=None,
               integrity=rec.get("integrity"), integrity_reasons=rec.get("integrity_reasons"),
               interval_claimed=rec.get("interval_claimed"), sigma_missing_reason=rec.get("sigma_missing_reason"),
               protection_level=_num(rec.get("protection_level_m")), integrity_risk=_num(rec.get("integrity_risk")),
               integrity_without_alert_limit=rec.get("integrity_without_alert_limit"),
               pl_exceeded=None, hmi=None)
    return out


def _protection(out: dict) -> dict:
    """``pl_exceeded`` (|error| beyond the protection level) and ``hmi`` (that, while the flag is not
    ``unavailable``: hazardously misleading information) of a scored integrity record."""
    pl = out.get("protection_level")
    err = out.get("horizontal_error_m", out.get("error"))
    if pl is not None and err is not None:
        out["pl_exceeded"] = bool(abs(err) > pl)
        out["hmi"] = bool(out["pl_exceeded"] and out.get("integrity") != "unavailable")
    return out


def score_record(rec: dict, truth: dict, positions: dict, reference: str) -> dict:
    """Score one estimate record; see the module docstring for the error conventions.

    Integrity records (``protection_level_m``) also get ``pl_exceeded`` and ``hmi``; a horizontal
    one (``cloud_horizontal_position_m``, ``position_enu_m`` east/north from the reference station)
    has the distance from the reference station as its estimate (error: the range error) and the
    horizontal miss distance as ``horizontal_error_m``, which its protection level bounds.
    """
    if rec.get("quantity") == "cloud_horizontal_position_m":
        return _protection(_score_horizontal(rec, truth, positions, reference))
    return _protection(_score_record(rec, truth, positions, reference))


def _score_horizontal(rec: dict, truth: dict, positions: dict, reference: str) -> dict:
    out = _base_score(rec)
    en = rec.get("position_enu_m") or [None, None]
    if rec.get("status") != "ok" or _num(en[0]) is None or _num(en[1]) is None:
        out["status"] = "failed" if rec.get("status") != "ok" else "no_value"
        return out
    station = str(rec["station"]).split("+")[0]
    if station not in truth:
        out.update(status="unscored", reason=f"no truth for station {station!r}")
        return out
    ts = truth[station]
    frame = int(rec.get("frame", 0) or 0)
    cid, how = associate(ts, frame, rec.get("pixel"), rec.get("blob"))
    out["association"] = how
    clouds = {c["id"]: c for c in ts.frame(frame).get("clouds", [])}
    if cid is None or cid not in clouds:
        out.update(status="unmatched", reason="the record's pixel is not on a true cloud")
        return out
    region = true_clouds_in_region(ts, frame, rec.get("pixel"))
    out.update(true_cloud=cid, merged=len(region) > 1, merged_true_clouds=region if len(region) > 1 else None)
    t = _cloud_enu(clouds[cid], positions[reference])
    if t is None:
        out.update(status="unscored", reason="truth cloud has no geodetic centre")
        return out
    miss = math.hypot(float(en[0]) - t[0], float(en[1]) - t[1])
    est, tru = math.hypot(float(en[0]), float(en[1])), math.hypot(*t)
    out.update(estimate=est, truth=tru, error=est - tru, abs_error=abs(est - tru), horizontal_error_m=miss,
               definition=_location_truth(clouds[cid])[1])
    return out


def _score_record(rec: dict, truth: dict, positions: dict, reference: str) -> dict:
    out = _base_score(rec)
    if out["status"] != "ok" or out["estimate"] is None:
        out["status"] = "failed" if out["status"] != "ok" else "no_value"
        return out
    q = rec["quantity"]
    station = str(rec["station"]).split("+")[0]
    if station not in truth:
        out.update(status="unscored", reason=f"no truth for station {station!r}")
        return out
    ts = truth[station]
    frame = int(rec.get("frame", 0) or 0)
    est = out["estimate"]
    ref_value = None
    wrap = False
    if q in CALIBRATION_QUANTITIES:
        t = camera_quantities(ts.camera)[q]
        wrap = q == "heading_deg"
        if q == "horizon_radius_px":
            ref_value = t
    elif q in ("pixel_zenith_deg", "distance_per_height"):
        pix = rec.get("pixel")
        zt = _pixel_zenith_deg(ts, pix)
        if zt is None:
            out.update(status="unscored", reason="the probe pixel is outside the true image circle")
            return out
        out["zenith_deg"] = zt
        t = zt if q == "pixel_zenith_deg" else math.tan(math.radians(zt))
        ref_value = t if q == "distance_per_height" else None
    elif q == "cloud_fraction" or q.startswith("cloud_fraction"):
        definition = (rec.get("diagnostics") or {}).get("definition", "pixel_count")
        if q != "cloud_fraction":
            definition = q[len("cloud_fraction_"):]
        if definition not in CLOUD_FRACTION_DEFINITIONS:
            out.update(status="unscored", reason=f"cloud fraction definition {definition!r} has no truth")
            return out
        t = ts.frame(frame)["cloud_fraction"][definition]
        out["definition"] = definition
        ref_value = t if t else None
    elif q in CLOUD_QUANTITIES:
        scene_level = q == "cloud_base_altitude_m" and (
            rec.get("cloud") == "scene" or (rec.get("pixel") is None and not rec.get("blob")))
        cid, how = (None, "scene") if scene_level else associate(ts, frame, rec.get("pixel"), rec.get("blob"))
        out["association"] = how
        out["zenith_deg"] = None if scene_level else _pixel_zenith_deg(ts, rec.get("pixel"))
        station_alt = positions[station][2]
        if cid is None:
            if scene_level:
                t = _visible_base_truth(ts, frame)
                out["association"] = "scene"
                if t is None:
                    out.update(status="unmatched", reason="no cloud visible in the truth mask")
                    return out
                ref_value = t - station_alt
            else:
                out.update(status="unmatched", reason="the record's pixel is not on a true cloud")
                return out
        else:
            clouds = {c["id"]: c for c in ts.frame(frame).get("clouds", [])}
            if cid not in clouds:
                out.update(status="unmatched", reason=f"true cloud {cid} missing from truth.json")
                return out
            cl = clouds[cid]
            out["true_cloud"] = cid
            region = true_clouds_in_region(ts, frame, rec.get("pixel"))
            if len(region) > 1:
                # Compared with the cloud at the record's pixel all the same: the merge is the
                # estimator's (segmentation's) error, flagged so reports can show it.
                out["merged_true_clouds"] = region
                out["association"] = f"{how}+merged"
            out["merged"] = len(region) > 1
            field = CLOUD_QUANTITIES[q]
            if q in LOCATION_QUANTITIES:
                loc = _location_truth(cl)
                out["definition"] = None if loc is None else loc[1]
                if field and loc is not None:  # latitude, longitude
                    field = f"{loc[0]}_{q.removeprefix('cloud_')}"
            if field:
                t = cl.get(field)
                if t is None:
                    out.update(status="unscored", reason=f"truth has no {field}")
                    return out
                if q.endswith("altitude_m"):
                    ref_value = t - station_alt
                elif q.endswith("_deg"):
                    ref_value = None
                else:
                    ref_value = t
            else:
                ref_geo = positions[reference] if q in ("cloud_east_m", "cloud_north_m") else positions[station]
                en = _cloud_enu(cl, ref_geo)
                if en is None:
                    out.update(status="unscored", reason="truth cloud has no geodetic centre")
                    return out
                if q == "cloud_east_m":
                    t = en[0]
                elif q == "cloud_north_m":
                    t = en[1]
                else:
                    t = math.hypot(*en)
                    ref_value = t
                if q != "cloud_distance_m":
                    ref_value = math.hypot(*_cloud_enu(cl, positions[station]))
    else:
        out.update(status="unscored", reason=f"quantity {q!r} has no truth to compare with")
        return out
    if t is None:
        out.update(status="unscored", reason=f"truth of {q} is undefined")
        return out
    err = est - float(t)
    if wrap:
        err = _wrap180(err)
    out.update(truth=float(t), error=err, abs_error=abs(err))
    if ref_value:
        out["rel_error"] = err / abs(ref_value)
    sig = out["uncertainty"]
    if sig:
        out["z_score"] = err / sig
    ci = rec.get("ci95")
    if ci and ci[0] is not None and ci[1] is not None:
        lo, hi = ci
        out["covered"] = bool(lo <= float(t) <= hi) if not wrap else bool(abs(err) <= (hi - lo) / 2)
    return out


def read_estimates(scene_dir) -> dict:
    path = Path(scene_dir) / "estimates.json"
    if not path.is_file():
        raise InputError(f"{path}: missing; run `allsky estimate {scene_dir}` first")
    from allsky_core.validation import read_estimates_document  # noqa: PLC0415

    return read_estimates_document(path)


def score_estimates(estimates: dict, truth: dict, positions: dict) -> list:
    """Score every record of an estimates document against loaded truth.

    Parameters
    ----------
    estimates : dict
        ``allsky-estimates/1`` document.
    truth : dict
        ``{station: StationTruth}`` from :func:`synth.harness.truth.load_truth`.
    positions : dict
        ``{station: (latitude_deg, longitude_deg, altitude_m)}`` [deg, deg, m].
    """
    reference = estimates.get("reference_station") or sorted(positions)[0]
    return [score_record(r, truth, positions, reference) for r in estimates.get("records", [])]


def score_dir(scene_dir, write: bool = True) -> list:
    """Score ``DIR/estimates.json`` against ``DIR/<station>/truth``; writes ``DIR/score.json``.

    Raises
    ------
    MissingTruthError
        When a station has no ``truth/`` (nothing is written).
    InputError
        When ``estimates.json`` is missing or malformed.
    """
    scene_dir = Path(scene_dir)
    truth = load_truth(scene_dir)
    estimates = read_estimates(scene_dir)
    scores = score_estimates(estimates, truth, read_station_positions(scene_dir))
    if write:
        from allsky_core.pipeline.io import atomic_write_json  # noqa: PLC0415

        atomic_write_json(scene_dir / "score.json", scores)
    return scores


def _fmt(v):
    if v is None:
        return "-"
    if isinstance(v, float):
        if v == 0:
            return "0"
        a = abs(v)
        if a >= 1e4 or a < 1e-3:
            return f"{v:.3g}"
        if a >= 100:
            return f"{v:.1f}"
        return f"{v:.4g}"
    return str(v)


def format_table(scores: list, columns=TABLE_COLUMNS) -> str:
    """A readable fixed-width table of score records (failed estimators show their reason)."""
    rows, notes = [], []
    for s in scores:
        row = [_fmt(s.get(c)) for c in columns]
        if s.get("definition") and "quantity" in columns:
            row[columns.index("quantity")] += f"[{s['definition']}]"
        rows.append(row)
        notes.append("" if s.get("status") in ("ok", None) else f"  [{s['status']}: {s.get('reason') or ''}]"[:100])
    widths = [max(len(c), *(len(r[i]) for r in rows)) if rows else len(c) for i, c in enumerate(columns)]
    line = "  ".join(c.ljust(w) for c, w in zip(columns, widths))
    out = [line, "-" * len(line)]
    out += ["  ".join(x.ljust(w) for x, w in zip(r, widths)) + n for r, n in zip(rows, notes)]
    ok = sum(1 for s in scores if s.get("status") == "ok")
    out.append(f"{ok} of {len(scores)} records scored")
    return "\n".join(out)


def scorecard(scores: list) -> str:
    """A compact summary of score records: one line per estimator/method/quantity.

    Columns: records scored of all, median and largest |error| (quantity unit), median
    |relative error| [%], share of 95 % intervals that hold the truth [%], records that
    failed or could not be scored.
    """
    groups: dict = {}
    for s in scores:
        key = (s.get("estimator") or "-", s.get("method") or "-", s.get("quantity") or "-")
        groups.setdefault(key, []).append(s)
    cols = ("estimator", "method", "quantity", "scored", "median_abs_error", "max_abs_error",
            "median_abs_rel_%", "ci95_cover_%", "not_scored")
    rows = []
    for key, rs in groups.items():
        ok = [r for r in rs if r.get("status") == "ok" and r.get("error") is not None]
        err = [abs(r["error"]) for r in ok]
        rel = [abs(r["rel_error"]) for r in ok if r.get("rel_error") is not None]
        cov = [bool(r["covered"]) for r in ok if r.get("covered") is not None]
        rows.append([*key, f"{len(ok)}/{len(rs)}", _fmt(float(np.median(err))) if err else "-",
                     _fmt(float(max(err))) if err else "-", _fmt(100 * float(np.median(rel))) if rel else "-",
                     _fmt(100 * float(np.mean(cov))) if cov else "-",
                     ", ".join(f"{k} {v}" for k, v in Counter(r.get("status") for r in rs
                                                               if r.get("status") != "ok").items()) or "-"])
    widths = [max(len(c), *(len(r[i]) for r in rows)) if rows else len(c) for i, c in enumerate(cols)]
    out = ["  ".join(c.ljust(w) for c, w in zip(cols, widths))]
    out.append("-" * len(out[0]))
    out += ["  ".join(x.ljust(w) for x, w in zip(r, widths)) for r in rows]
    return "\n".join(out)
