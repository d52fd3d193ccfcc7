"""Integrity layer: sigma completeness, model error, flags and protection levels (allsky_core.pipeline.integrity)."""

import math

import numpy as np
import pytest

from allsky_core.pipeline import integrity as it
from allsky_core.pipeline.records import Z95, failed, record

STATIONS = {"A": {"altitude_m": 20.0}, "B": {"altitude_m": 20.0}}


def _base(method, cloud, est, sigma, **diag):
    r = record("cloud_base", method, "cloud_base_altitude_m", "A+B", est, sigma, cloud=cloud, pixel=(10, 10),
               diagnostics={"sigma_estimator": sigma, **diag})
    return r


def _loc(cloud, base_rec, east, north, se, sn):
    out = []
    for q, v, s in (("cloud_east_m", east, se), ("cloud_north_m", north, sn),
                    ("cloud_distance_m", math.hypot(east, north), max(se, sn))):
        out.append(record("cloud_location", "georef_centroid", q, "A", v, s, cloud=cloud, pixel=(10, 10),
                          diagnostics={"cloud_base_from": f"cloud_base/{base_rec['method']}",
                                       "own_cloud_base": base_rec["cloud"],
                                       "cloud_base_altitude_m": base_rec["estimate"]}))
    return out


def test_multipliers_follow_the_integrity_risk():
    assert it.k_vertical(1e-3) == pytest.approx(3.2905, abs=1e-3)
    assert it.k_horizontal(1e-3) == pytest.approx(math.sqrt(-2 * math.log(1e-3)))
    assert it.student_factor(3) == pytest.approx(4.303 / Z95, rel=1e-3)
    assert it.student_factor(1000) == pytest.approx(1.0, abs=2e-3)


def test_every_record_has_a_sigma_or_says_why_not():
    recs = [record("calibration", "auto+partner", "heading_deg", "A", 12.0, None),
            failed("cloud_top", "xor_exclusion", "A+B", "no cloud"),
            record("cloudiness", "clear_sky_fit", "cloud_fraction", "A", 0.3, 0.02)]
    it.assess_records(recs, STATIONS)
    assert recs[0]["sigma_missing_reason"] and recs[0]["integrity"] == "unavailable"
    assert recs[0]["interval_claimed"] is False
    assert "no cloud" in recs[1]["sigma_missing_reason"]
    assert recs[2]["ci95"] is not None and recs[2]["interval_claimed"] is True
    for r in recs:
        assert r.get("sigma") is not None or r.get("sigma_missing_reason")


def test_methods_that_disagree_widen_to_reach_each_other_and_lose_the_pl():
    sweep = _base("plane_sweep", "A:1", 241.0, 17.0, n_points=40, n_frontier=5)
    sparse = _base("stereo_sparse", "A:1", 1992.0, 120.0, n_points=30)
    locs = _loc("A:1", sweep, 600.0, 200.0, 30.0, 30.0)
    recs = [sweep, sparse, *locs]
    pls = it.assess_records(recs, STATIONS)
    for r, other in ((sweep, sparse), (sparse, sweep)):
        assert r["integrity"] == "degraded"
        assert any(x.startswith("disagrees with") for x in r["integrity_reasons"])
        lo, hi = r["ci95"]
        assert lo <= other["estimate"] <= hi
    v = next(p for p in pls if p["quantity"] == "cloud_base_altitude_m")
    h = next(p for p in pls if p["quantity"] == "cloud_horizontal_position_m")
    assert v["integrity"] == "unavailable" and h["integrity"] == "unavailable"
    # the location on that base inherits its model error
    dist = next(r for r in locs if r["quantity"] == "cloud_distance_m")
    assert dist["diagnostics"]["model_error"]["base_model_error"] > 100


def test_both_components_of_a_position_carry_the_distance_share_of_the_base_error():
    # A cloud due east of its station: a base error moves it east only, but the north takes the same
    # share, standing in for the error across the ray that no term models (see _check_positions).
    sweep = _base("plane_sweep", "A:1", 1020.0, 30.0, n_points=80, n_frontier=9)
    sparse = _base("stereo_sparse", "A:1", 1000.0, 30.0, n_points=60)
    locs = _loc("A:1", sweep, 1200.0, 0.0, 20.0, 20.0)
    it.assess_records([sweep, sparse, *locs], STATIONS)
    s_model = math.sqrt(sum(v ** 2 for v in sweep["diagnostics"]["model_error"].values()))
    assert s_model > 50.0
    share = s_model * 1200.0 / 1000.0
    for r in locs:
        assert r["diagnostics"]["model_error"]["base_model_error"] == pytest.approx(share)
        assert r["sigma"] == pytest.approx(math.hypot(20.0, share))


def test_consistent_methods_give_a_protection_level_at_the_stated_risk():
    sweep = _base("plane_sweep", "A:1", 820.0, 40.0, n_points=80, n_frontier=9)
    sparse = _base("stereo_sparse", "A:1", 800.0, 30.0, n_points=60)
    locs = _loc("A:1", sweep, 400.0, 300.0, 40.0, 60.0)
    recs = [sweep, sparse, *locs]
    pls = it.assess_records(recs, STATIONS)
    north = next(r for r in locs if r["quantity"] == "cloud_north_m")
    v = next(p for p in pls if p["quantity"] == "cloud_base_altitude_m")
    h = next(p for p in pls if p["quantity"] == "cloud_horizontal_position_m")
    # the larger of the fault-free bound and the solution separation (the sweep faulted, the sparse not)
    sep = abs(sweep["estimate"] - sparse["estimate"]) + it.k_vertical() * sparse["sigma"]
    assert v["integrity"] == "ok"
    assert v["protection_level_m"] == pytest.approx(max(it.k_vertical() * sweep["sigma"], sep))
    assert v["protection_level_m"] > Z95 * sweep["sigma"]
    # the edge-definition floor is in the sigma: 10 % of the height
    assert sweep["sigma"] >= it.BASE_RELATIVE_FLOOR * 800.0
    # the same base 1.5 km higher: the PL exceeds the 500 m alert limit, the flag says so
    high = _base("plane_sweep", "A:1", 2520.0, 40.0, n_points=80, n_frontier=9)
    high2 = _base("stereo_sparse", "A:1", 2500.0, 30.0, n_points=60)
    pl2 = it.assess_records([high, high2, *_loc("A:1", high, 400.0, 300.0, 40.0, 60.0)], STATIONS)
    v2 = next(p for p in pl2 if p["quantity"] == "cloud_base_altitude_m")
    assert v2["integrity"] == "unavailable" and v2["integrity_without_alert_limit"] == "ok"
    assert any("alert limit" in x for x in v2["integrity_reasons"])
    assert h["integrity"] == "ok" and h["protection_level_m"] == pytest.approx(it.k_horizontal() * north["sigma"])
    assert north["sigma"] >= 60.0
    assert h["position_enu_m"] == [400.0, 300.0]


def test_a_weak_monitor_puts_its_own_sigma_into_the_protection_level():
    # A sweep 519 +- 60 m checked by a sparse base from four stereo points, 3999 +- 3600 m: the two
    # agree within their combined interval whatever the fault, so the PL is the solution separation
    # |d| + K sigma_sparse (kilometres, beyond the alert limit), not 3.29 sigma_sweep (the seeds
    # 2531-2590 study case whose sweep read 519 m for bases at 1709 and 2132 m under an 850 m PL).
    sweep = _base("plane_sweep", "A:4", 519.0, 60.0, n_points=80, n_frontier=9)
    sparse = _base("stereo_sparse", "A:4", 3999.0, 3600.0, n_points=4)
    pls = it.assess_records([sweep, sparse, *_loc("A:4", sweep, 400.0, 300.0, 40.0, 60.0)], STATIONS)
    assert not any(x.startswith("disagrees with") for x in sweep["integrity_reasons"])
    v = next(p for p in pls if p["quantity"] == "cloud_base_altitude_m")
    sep = v["diagnostics"]["solution_separation"]
    assert sep["method"] == "stereo_sparse"
    assert v["protection_level_m"] == pytest.approx(3480.0 + it.k_vertical() * sparse["sigma"])
    assert v["protection_level_m"] >= 1709.0 - 519.0 and v["protection_level_m"] >= 2132.0 - 519.0
    assert v["integrity"] == "unavailable" and v["integrity_without_alert_limit"] != "unavailable"
    assert any("alert limit" in x for x in v["integrity_reasons"])


def test_an_unavailable_monitor_is_none():
    sparse = _base("stereo_sparse", "A:5", 900.0, 40.0, n_points=60)
    sweep = _base("plane_sweep", "A:5", 910.0, 40.0, n_points=80, n_frontier=9, at_sweep_limit=True)
    pls = it.assess_records([sweep, sparse, *_loc("A:5", sparse, 400.0, 300.0, 40.0, 60.0)], STATIONS)
    v = next(p for p in pls if p["quantity"] == "cloud_base_altitude_m")
    h = next(p for p in pls if p["quantity"] == "cloud_horizontal_position_m")
    assert sweep["integrity"] == "unavailable"
    assert v["integrity"] == "unavailable" and h["integrity"] == "unavailable"
    assert any("other base method's estimate is unavailable" in x for x in v["integrity_reasons"])


def test_single_method_base_is_flagged_and_has_no_pl():
    lone = _base("stereo_sparse", "A:3", 1500.0, 40.0, n_points=30)
    pl_lone = it.assess_records([lone, *_loc("A:3", lone, 100.0, 100.0, 10.0, 10.0)], STATIONS)
    assert lone["integrity"] == "degraded" and all(p["integrity"] == "unavailable" for p in pl_lone)
    sweep = _base("plane_sweep", "A:2", 1200.0, 25.0, n_points=11, n_frontier=0)
    recs = [sweep, *_loc("A:2", sweep, 100.0, 100.0, 10.0, 10.0)]
    pls = it.assess_records(recs, STATIONS)
    assert sweep["integrity"] == "unavailable" and sweep["interval_claimed"] is False
    assert any("no frontier" in x for x in sweep["integrity_reasons"])
    assert any("no cross-check" in x for x in sweep["integrity_reasons"])
    assert all(p["integrity"] == "unavailable" for p in pls)
    # few points: Student's t widens the estimator part
    assert sweep["sigma"] > 25.0 * 1.1


def test_physical_range_and_top_checks():
    low = _base("plane_sweep", "A:1", 60.0, 5.0, n_points=50)
    ok = _base("stereo_sparse", "A:3", 1900.0, 80.0, n_points=50)
    top_below = record("cloud_top", "xor_exclusion", "cloud_top_altitude_m", "A+B", 1400.0, 59.0, cloud="A:3",
                       diagnostics={"cloud_base_altitude_m": 1900.0})
    top_high = record("cloud_top", "direct_elevation", "cloud_top_altitude_m", "A", 19000.0, 15000.0, cloud="A:4",
                      diagnostics={"cloud_base_altitude_m": 1900.0})
    recs = [low, ok, top_below, top_high]
    it.assess_records(recs, STATIONS)
    assert low["integrity"] == "unavailable" and "physical range" in low["integrity_reasons"][0]
    assert low["interval_claimed"] is False
    assert top_below["integrity"] == "unavailable"
    assert any("below" in x for x in top_below["integrity_reasons"])
    assert top_high["integrity"] == "unavailable"
    assert any("tropopause" in x for x in top_high["integrity_reasons"])


def test_silhouette_check_spans_a_flat_profile_and_detects_an_outside_estimate():
    alt = np.linspace(200, 4000, 40)
    flat = {"altitudes_m": alt.tolist(), "overlap": [0.9] * 40}
    c = it.silhouette_check(flat, 1000.0)
    assert c["flat"] and c["outside_m"] == 0.0
    peak = {"altitudes_m": alt.tolist(), "overlap": np.exp(-((alt - 2000) / 150) ** 2).tolist()}
    c = it.silhouette_check(peak, 600.0)
    assert not c["flat"] and c["outside_m"] > 1000
    r = _base("plane_sweep", "A:1", 600.0, 20.0)
    it.span_interval(r, "silhouette", c["lo_m"], c["hi_m"])
    assert r["ci95"][1] >= c["hi_m"] and r["sigma"] >= (c["hi_m"] - 600.0) / Z95 - 1e-9


def test_silhouette_profile_peaks_at_the_true_altitude():
    from allsky_core.camera import Camera, Mount
    from allsky_core.lens import Lens

    lens = Lens.from_fov("equidistant", 180.0, 60.0, 128, 128, 63.5, 63.5)
    cam = Camera(lens, Mount(0.0, 0.0, 0.0))
    a, b = np.array([0.0, 0.0, 0.0]), np.array([400.0, 0.0, 0.0])
    # a flat square cloud 400 m wide at 1000 m, 300 m north of A
    def mask(origin):
        zen, az = cam.zenith_azimuth_maps()
        with np.errstate(invalid="ignore"):
            t = 1000.0 / np.cos(zen)
            e = origin[0] + t * np.sin(zen) * np.sin(az)
            n = origin[1] + t * np.sin(zen) * np.cos(az)
            return (np.abs(e - 200.0) < 200) & (np.abs(n - 300.0) < 200) & (zen < np.radians(80))
    ma, mb = mask(a), mask(b)
    pix, ok = cam.project(np.array([[200.0, 300.0, 1000.0]]) / np.linalg.norm([200.0, 300.0, 1000.0]))
    prof = it.silhouette_profile(cam, cam, a, b, ma, mb, pix[0], [300.0, 600.0, 1000.0, 1600.0, 2500.0])
    f = dict(zip(prof["altitudes_m"], prof["overlap"]))
    assert f[1000.0] == max(f.values()) and f[1000.0] > 0.8
    assert f[300.0] < f[1000.0]


def test_tiny_render_every_record_has_an_integrity_and_a_sigma_or_a_reason(tiny_render, tmp_path):
    import shutil

    from allsky_core.pipeline import estimate_scene
    from allsky_core.pipeline.io import atomic_write_json
    from allsky_core.pipeline.observation import load_observation
    from synth.harness.integrity import integrity_table
    from synth.harness.score import score_dir

    d = tmp_path / "pair"
    shutil.copytree(tiny_render, d)
    doc = estimate_scene(load_observation(d))
    atomic_write_json(d / "estimates.json", doc)
    for r in doc["records"]:
        assert r["integrity"] in ("ok", "degraded", "unavailable"), r
        if r["status"] == "ok" and r["estimate"] is not None:
            assert r["sigma"] is not None or r["sigma_missing_reason"], r
            if r["sigma"] is not None:
                assert r["ci95"] is not None and r["ci95"][0] <= r["estimate"] <= r["ci95"][1]
        if r["integrity"] != "ok" or r["status"] != "ok":
            assert r["integrity_reasons"] or r["sigma_missing_reason"], r
    pls = [r for r in doc["records"] if r["estimator"] == "integrity"]
    assert pls, "a located cloud gets protection levels"
    for p in pls:
        assert p["integrity_risk"] == it.INTEGRITY_RISK
        assert p["protection_level_m"] is not None or p["integrity"] == "unavailable"
    scores = score_dir(d)
    for s in scores:
        if s.get("estimator") == "integrity" and s.get("error") is not None and s.get("protection_level") is not None:
            assert s["pl_exceeded"] == (abs(s["error"]) > s["protection_level"])
            assert s["hmi"] == (s["pl_exceeded"] and s["integrity"] != "unavailable")
    table = integrity_table(scores)
    assert any(row["quantity"] == "cloud_base_altitude_m" for row in table)


def test_headings_of_one_station_that_disagree_are_flagged():
    a = record("calibration", "auto+partner", "heading_deg", "B", 40.5, 0.3)
    b = record("calibration", "auto+compass_replaced", "heading_deg", "B", 42.0, 3.0)
    c = record("calibration", "auto+partner_unused", "heading_deg", "A", 10.0, 0.2)
    d = record("calibration", "auto", "heading_deg", "A", 359.9, 0.2)
    it.assess_records([a, b, c, d], STATIONS)
    assert a["integrity"] == "ok" and b["integrity"] == "ok"
    assert c["integrity"] == "degraded" and d["integrity"] == "degraded"


def test_a_base_shared_by_two_located_clouds_has_no_pl():
    sweep = _base("plane_sweep", "A:1", 820.0, 40.0, n_points=80, n_frontier=9)
    sparse = _base("stereo_sparse", "A:1", 800.0, 30.0, n_points=60)
    recs = [sweep, sparse, *_loc("A:1", sweep, 400.0, 300.0, 40.0, 60.0), *_loc("A:2", sweep, -900.0, 100.0, 40.0, 60.0)]
    pls = it.assess_records(recs, STATIONS)
    v = [p for p in pls if p["quantity"] == "cloud_base_altitude_m"]
    assert len(v) == 2 and all(p["integrity"] == "unavailable" for p in v)
    assert all(any("shared" in x for x in p["integrity_reasons"]) for p in v)


def _square_mask(view, origin, height_m, east_m, north_m, half_m):
    """A flat square cloud (centre ``east_m``, ``north_m``, half-width ``half_m``) at ``height_m`` as a
    camera at ``origin`` sees it, out to 80 deg."""
    zen, az = view.zenith_azimuth_maps()
    with np.errstate(invalid="ignore"):
        t = height_m / np.cos(zen)
        e = origin[0] + t * np.sin(zen) * np.sin(az)
        n = origin[1] + t * np.sin(zen) * np.cos(az)
        return (np.abs(e - east_m) < half_m) & (np.abs(n - north_m) < half_m) & (zen < np.radians(80))


def _square_cloud_views(height_m=2000.0):
    """Two level cameras 400 m apart under a flat square cloud 400 m wide at ``height_m``, 300 m north of A."""
    from allsky_core.camera import Camera, Mount
    from allsky_core.lens import Lens

    lens = Lens.from_fov("equidistant", 180.0, 60.0, 128, 128, 63.5, 63.5)
    cam = Camera(lens, Mount(0.0, 0.0, 0.0))
    a, b = np.array([0.0, 0.0, 0.0]), np.array([400.0, 0.0, 0.0])
    return cam, a, b, *(_square_mask(cam, o, height_m, 200.0, 300.0, 200.0) for o in (a, b))


def _height_ctx(cam, a, b, ma, mb):
    from types import SimpleNamespace

    stations = [SimpleNamespace(name="A"), SimpleNamespace(name="B")]
    return SimpleNamespace(cloud_masks={("A", 0): ma, ("B", 0): mb}, calibrations={"A": cam, "B": cam},
                           positions_enu_m={"A": a, "B": b}, options=SimpleNamespace(location_split="watershed"),
                           obs=SimpleNamespace(stations=stations, reference=SimpleNamespace(altitude_m=0.0)))


def _located(cloud, pixel, base_alt, own, east, north, width, sigma=10.0):
    diag = {"cloud_base_from": "cloud_base/plane_sweep", "own_cloud_base": own, "cloud_base_altitude_m": base_alt,
            "centroid": "far_edge"}
    out = [record("cloud_location", "georef_centroid", q, "A", v, sigma, cloud=cloud, pixel=list(pixel),
                  diagnostics=dict(diag))
           for q, v in (("cloud_east_m", east), ("cloud_north_m", north), ("cloud_distance_m", math.hypot(east, north)))]
    out.append(record("cloud_width", "eq24_cross_track", "cloud_width_m", "A", width, sigma, cloud=cloud,
                      pixel=list(pixel), diagnostics=dict(diag)))
    return out


def test_a_located_cloud_on_a_base_its_silhouettes_reject_spans_its_own_heights():
    # one camera on the scene's 800 m base puts the 2000 m cloud at 0.4 x its range and width
    cam, a, b, ma, mb = _square_cloud_views(2000.0)
    pix, _ = cam.project(np.array([[200.0, 300.0, 2000.0]]) / np.linalg.norm([200.0, 300.0, 2000.0]))
    recs = _located("A:1", pix[0], 800.0, None, 80.0, 120.0, 160.0)
    it._check_location_heights(recs, _height_ctx(cam, a, b, ma, mb))
    truth = {"cloud_east_m": 200.0, "cloud_north_m": 300.0, "cloud_distance_m": math.hypot(200, 300),
             "cloud_width_m": 400.0}
    for r in recs:
        assert r["integrity"] == "degraded" and any(x.startswith("height from silhouettes") for x in r["integrity_reasons"])
        lo, hi = r["ci95"]
        assert lo <= truth[r["quantity"]] <= hi, (r["quantity"], r["ci95"])
        chk = r["diagnostics"]["height_check"]
        assert chk["lo_m"] <= 2000.0 <= chk["hi_m"]


def test_a_top_on_a_base_its_locations_silhouettes_reject_spans_the_same_heights():
    # the top stands on the location's scene base (800 m) as the location does: 0.4 x the 2000 m cloud's heights
    cam, a, b, ma, mb = _square_cloud_views(2000.0)
    pix, _ = cam.project(np.array([[200.0, 300.0, 2000.0]]) / np.linalg.norm([200.0, 300.0, 2000.0]))
    recs = _located("A:1", pix[0], 800.0, None, 80.0, 120.0, 160.0)
    top = record("cloud_top", "direct_elevation", "cloud_top_altitude_m", "A", 900.0, 60.0, cloud="A:1",
                 pixel=list(pix[0]), diagnostics={"cloud_base_altitude_m": 800.0})
    it._check_location_heights(recs, _height_ctx(cam, a, b, ma, mb))
    it._check_top_heights(recs + [top], {"A": {"altitude_m": 0.0}})
    chk = recs[2]["diagnostics"]["height_check"]
    lo, hi = top["ci95"]
    assert lo <= 900.0 * chk["lo_m"] / 800.0 and hi >= 900.0 * chk["hi_m"] / 800.0 - 1e-6
    assert lo <= 2250.0 <= hi  # the truth, 2000 / 800 x the estimate
    assert top["integrity"] == "degraded" and top["sigma"] >= (hi - 900.0) / Z95 - 1e-9
    assert any("its location's check" in x for x in top["integrity_reasons"])
    # on a confirmed base of its own the top is left alone; with the height unmeasured it is unavailable
    own = _located("A:1", pix[0], 2000.0, "A:1", 200.0, 300.0, 400.0)
    top2 = record("cloud_top", "direct_elevation", "cloud_top_altitude_m", "A", 2250.0, 60.0, cloud="A:1",
                  pixel=list(pix[0]), diagnostics={"cloud_base_altitude_m": 2000.0})
    it._check_location_heights(own, _height_ctx(cam, a, b, ma, mb))
    it._check_top_heights(own + [top2], {"A": {"altitude_m": 0.0}})
    assert top2["sigma"] == 60.0 and not top2.get("integrity_reasons")
    blind = _located("A:1", pix[0], 800.0, None, 80.0, 120.0, 160.0)
    top3 = record("cloud_top", "direct_elevation", "cloud_top_altitude_m", "A", 900.0, 60.0, cloud="A:1",
                  pixel=list(pix[0]), diagnostics={"cloud_base_altitude_m": 800.0})
    it._check_location_heights(blind, _height_ctx(cam, a, b, ma, np.zeros_like(ma)))
    it._check_top_heights(blind + [top3], {"A": {"altitude_m": 0.0}})
    assert top3["integrity"] == "unavailable"


def test_a_located_cloud_on_its_own_consistent_base_is_left_as_it_is():
    cam, a, b, ma, mb = _square_cloud_views(2000.0)
    pix, _ = cam.project(np.array([[200.0, 300.0, 2000.0]]) / np.linalg.norm([200.0, 300.0, 2000.0]))
    recs = _located("A:1", pix[0], 2000.0, "A:1", 200.0, 300.0, 400.0)
    before = [(r["sigma"], r.get("ci95")) for r in recs]
    it._check_location_heights(recs, _height_ctx(cam, a, b, ma, mb))
    assert [(r["sigma"], r.get("ci95")) for r in recs] == before
    assert all(r.get("integrity", "ok") == "ok" and not r.get("integrity_reasons") for r in recs)


def test_a_located_cloud_the_partner_never_sees_on_the_scene_base_is_unavailable():
    cam, a, b, ma, _ = _square_cloud_views(2000.0)
    pix, _ = cam.project(np.array([[200.0, 300.0, 2000.0]]) / np.linalg.norm([200.0, 300.0, 2000.0]))
    recs = _located("A:1", pix[0], 800.0, None, 80.0, 120.0, 160.0)
    it._check_location_heights(recs, _height_ctx(cam, a, b, ma, np.zeros_like(ma)))
    assert all(r["integrity"] == "unavailable" and any("unmeasured" in x for x in r["integrity_reasons"])
               for r in recs)


def test_a_top_below_the_heights_where_its_regions_silhouettes_agree_is_unavailable():
    # the demo scene at 128 px: a 476 m top on a 337 m sweep base whose silhouettes agree at 1119-1282 m
    sweep = _base("plane_sweep", "A:6", 337.0, 40.0, n_points=40, n_frontier=3,
                  silhouette={"lo_altitude_m": 1119.0, "hi_altitude_m": 1282.0})
    top = record("cloud_top", "xor_exclusion", "cloud_top_altitude_m", "A+B", 476.0, 59.0, cloud="A:4",
                 pixel=(10, 10), diagnostics={"cloud_base_altitude_m": 337.0})
    it.assess_records([sweep, top], STATIONS)
    assert top["integrity"] == "unavailable" and top["interval_claimed"] is False
    assert any("silhouettes of its region agree" in x for x in top["integrity_reasons"])


def test_the_feret_interval_reaches_down_to_the_cross_track_width():
    # a thick cloud low in the sky: its footprint runs along the line of sight (Feret 1400 m), not across it (600 m)
    eq = record("cloud_width", "eq24_cross_track", "cloud_width_m", "A", 600.0, 60.0, cloud="A:1", pixel=(10, 10))
    fe = record("cloud_width", "max_feret", "cloud_width_m", "A", 1400.0, 140.0, cloud="A:1", pixel=(10, 10))
    it.assess_records([eq, fe], STATIONS)
    assert fe["ci95"][0] <= eq["ci95"][0] + 1e-9 and fe["ci95"][1] >= 1400.0 + Z95 * 140.0 - 1e-6
    assert "along_sight_extent" in fe["diagnostics"]["model_error"]
    assert eq["ci95"] == pytest.approx([600.0 - Z95 * 60.0, 600.0 + Z95 * 60.0])


def test_a_sun_heading_the_fit_does_not_reproduce_carries_its_residual():
    from types import SimpleNamespace

    from allsky_core.camera import Camera, Mount
    from allsky_core.lens import Lens

    cam = Camera(Lens.from_fov("equidistant", 180.0, 60.0, 128, 128, 63.5, 63.5), Mount(0.0, 0.0, 0.0))
    # the sun 25.5 px from the zenith pixel, 2.4 px off the adjusted camera's prediction (sigma 0.3 px)
    cal = SimpleNamespace(camera=cam, diagnostics={"heading_source": "sun", "sun_pixel_px": [63.5, 38.0],
                                                   "sun_sigma_px": 0.3, "sun_residuals_px": [[-1.8, -1.6]]})
    head = record("calibration", "auto", "heading_deg", "A", 81.4, 0.7)
    loc = record("cloud_location", "georef_centroid", "cloud_east_m", "A", 1500.0, 50.0, cloud="A:1", pixel=(10, 10),
                 diagnostics={"distance_m": 2000.0})
    it._check_sun_headings([head, loc], SimpleNamespace(calibrations={"A": cal}))
    s_deg = math.degrees(math.hypot(1.8, 1.6) / 25.5)
    assert head["sigma"] == pytest.approx(math.hypot(0.7, s_deg))
    assert head["integrity"] == "degraded" and "sun residual" in head["integrity_reasons"][0]
    assert loc["sigma"] == pytest.approx(math.hypot(50.0, 2000.0 * math.radians(s_deg)))


def test_an_unavailable_vertical_pl_does_not_claim_its_bases_interval():
    sweep = _base("plane_sweep", "A:1", 820.0, 40.0, n_points=80, n_frontier=9)
    recs = [sweep, *_loc("A:1", sweep, 400.0, 300.0, 40.0, 60.0)]  # one base method: no fault detection
    v = next(p for p in it.assess_records(recs, STATIONS) if p["quantity"] == "cloud_base_altitude_m")
    assert v["integrity"] == "unavailable" and v["interval_claimed"] is False
    assert sweep["interval_claimed"] is True  # the base record itself still claims its interval


def test_a_measured_heading_that_contradicts_the_nominal_mount_reaches_it_and_is_degraded():
    from types import SimpleNamespace

    mount = {"heading_deg": 300.0, "heading_sigma_deg": 3.0, "tilt_deg": 0.0, "tilt_azimuth_deg": 0.0,
             "tilt_sigma_deg": 2.0}
    ctx = SimpleNamespace(obs=SimpleNamespace(stations=[SimpleNamespace(name="A", mount=mount),
                                                        SimpleNamespace(name="B", mount=None)]))
    far = record("calibration", "auto", "heading_deg", "A", 312.6, 0.7)
    near = record("calibration", "auto", "heading_deg", "A", 302.0, 0.7)
    other = record("calibration", "auto", "heading_deg", "B", 100.0, 0.7)
    base = _base("plane_sweep", 1, 1500.0, 50.0)
    for r in (far, near, other, base):
        r.setdefault("integrity", "ok")
        r.setdefault("integrity_reasons", [])
    it._check_nominal_mounts([far, other, base], ctx)
    it.complete(far)
    assert far["integrity"] == "degraded" and "nominal mount" in far["integrity_reasons"][0]
    assert far["ci95"][0] <= 300.0 <= far["ci95"][1]
    assert base["integrity"] == "degraded"  # a record of station A (A+B)
    assert other["integrity"] == "ok"  # B has no nominal mount: nothing to contradict
    it._check_nominal_mounts([near], ctx)
    assert near["integrity"] == "ok" and near["sigma"] == 0.7  # within 1.96 x hypot(0.7, 3)


def test_no_protection_level_on_a_heading_from_the_nominal_mount_alone():
    from allsky_core.pipeline.integrity import _unmonitored

    base = {"cloud": "A:1", "integrity_reasons": ["B's heading from the nominal mount (+- 3 deg)"]}
    assert "unchecked prior" in _unmonitored(base)
    assert _unmonitored({"cloud": "A:1", "integrity_reasons": ["floor: 10 % of the height"]}) is None


def test_latitude_and_longitude_carry_the_model_error_and_flags_of_north_and_east():
    from allsky_core.pipeline.location import degrees_per_metre

    lone = _base("stereo_sparse", "A:3", 1500.0, 40.0, n_points=30)
    lone["diagnostics"]["model_error"] = {"partner_disagreement": 300.0}
    lone["sigma"] = math.hypot(40.0, 300.0)
    loc = _loc("A:3", lone, 800.0, 600.0, 10.0, 10.0)
    lat0, lon0 = 53.29, -9.05
    per_n, per_e = degrees_per_metre(lat0)
    geo = [record("cloud_location", "georef_centroid", q, "A", v, s, cloud="A:3", pixel=(10, 10))
           for q, v, s in (("cloud_latitude_deg", lat0, 10.0 * per_n), ("cloud_longitude_deg", lon0, 10.0 * per_e))]
    recs = [lone, *loc, *geo]
    it.assess_records(recs, STATIONS)
    north = next(r for r in recs if r["quantity"] == "cloud_north_m")
    east = next(r for r in recs if r["quantity"] == "cloud_east_m")
    lat = next(r for r in recs if r["quantity"] == "cloud_latitude_deg")
    lon = next(r for r in recs if r["quantity"] == "cloud_longitude_deg")
    assert north["sigma"] > 100.0  # the base's model error moved the position
    assert lat["sigma"] == pytest.approx(north["sigma"] * per_n, rel=1e-9)
    assert lon["sigma"] == pytest.approx(east["sigma"] * per_e, rel=1e-9)
    assert lat["ci95"][1] - lat0 == pytest.approx((north["ci95"][1] - 600.0) * per_n, rel=1e-9)
    assert lat["integrity"] == north["integrity"] == "degraded"
    assert set(north["integrity_reasons"]) <= set(lat["integrity_reasons"])


def test_the_integrity_table_holds_every_quantity_that_claims_an_interval():
    from synth.harness.integrity import integrity_table, outside_band

    def row(q, z):
        return {"status": "ok", "estimator": "calibration", "method": "auto", "quantity": q, "error": z,
                "z_score": z, "interval_claimed": True, "covered": abs(z) <= Z95, "integrity": "ok"}

    rows = [row("zenith_u_px", z) for z in (0.1, 3.0, 4.0, 0.5)] + [row("heading_deg", z) for z in (0.1, -0.2, 0.3)]
    table = {r["quantity"]: r for r in integrity_table(rows)}
    assert set(table) == {"zenith_u_px", "heading_deg"}
    assert table["zenith_u_px"]["coverage_pct"] == 50.0
    assert table["zenith_u_px"]["rms_z"] == pytest.approx(math.sqrt((0.01 + 9 + 16 + 0.25) / 4))
    lines = outside_band(list(table.values()))
    assert len(lines) == 2 and any("zenith_u_px" in x and "below" in x for x in lines)
    assert any("heading_deg" in x and "above" in x for x in lines)


def test_the_binomial_p_value_says_how_surprising_a_coverage_is():
    from synth.harness.integrity import _p_95

    assert 0.95 ** 64 < _p_95(64, 64) < 0.1  # the one-sided tail 0.037, and the other side's as likely outcomes
    assert _p_95(95, 100) == pytest.approx(1.0)
    assert _p_95(80, 100) < 1e-4
    assert _p_95(0, 0) is None


def test_no_protection_level_where_the_located_region_holds_several_clouds_bases():
    near = _base("plane_sweep", "A:3", 1180.0, 60.0, n_points=40, n_frontier=5)
    near2 = _base("stereo_sparse", "A:3", 1190.0, 60.0, n_points=40)
    loc = _loc("A:3", near, 300.0, 400.0, 30.0, 30.0)
    for r in loc:
        r["diagnostics"]["region_bases_m"] = [[1180.0, 60.0], [2330.0, 120.0]]
    pls = it.assess_records([near, near2, *loc], STATIONS)
    assert pls and all(p["integrity"] == "unavailable" for p in pls)
    assert all(any("region holds 2 clouds' bases" in x for x in p["integrity_reasons"]) for p in pls)
    # bases within their joint interval are one cloud's: no fault from them
    for r in loc:
        r["diagnostics"]["region_bases_m"] = [[1180.0, 60.0], [1230.0, 60.0]]
    assert it._region_of_several_bases(loc[0]) is None


def test_no_horizontal_protection_level_where_the_second_view_does_not_pair_the_region():
    def pls_with(diag):
        near = _base("plane_sweep", "A:3", 1180.0, 60.0, n_points=40, n_frontier=5)
        near2 = _base("stereo_sparse", "A:3", 1190.0, 60.0, n_points=40)
        loc = _loc("A:3", near, 300.0, 400.0, 30.0, 30.0)
        for r in loc:
            r["diagnostics"].update(diag)
        pls = it.assess_records([near, near2, *loc], STATIONS)
        out = {p["quantity"]: p for p in pls}
        out["locations"] = loc
        return out

    paired = pls_with({"partner_cloud": "B:2", "partner_area_ratio": 1.1, "partner_share": 0.8})
    assert paired["cloud_horizontal_position_m"]["integrity"] == "ok"
    assert all(r["integrity"] == "ok" for r in paired["locations"])
    rejected = pls_with({"partner_cloud": None, "partner_area_ratio": 0.65, "partner_share": 0.3})
    h = rejected["cloud_horizontal_position_m"]
    assert h["integrity"] == "unavailable" and not h["interval_claimed"]
    assert any("fails the pairing (area ratio 0.65, share 0.30)" in x for x in h["integrity_reasons"])
    # the position records themselves say that nothing checks them
    for r in rejected["locations"]:
        assert r["integrity"] == "degraded" and any("fails the pairing" in x for x in r["integrity_reasons"])
    # the views disagree on what the region holds: the base it took may be another cloud's, so the
    # vertical level is unavailable as well
    v = rejected["cloud_base_altitude_m"]
    assert v["integrity"] == "unavailable" and any("fails the pairing" in x for x in v["integrity_reasons"])
    assert paired["cloud_base_altitude_m"]["integrity"] == "ok"
    unseen = pls_with({"partner_cloud": None, "partner_area_ratio": math.nan, "partner_share": math.nan})
    assert any("holds no region under this cloud" in x
               for x in unseen["cloud_horizontal_position_m"]["integrity_reasons"])
    # no region of the second view under it: nothing detected, and the base is measured in both views
    assert unseen["cloud_base_altitude_m"]["integrity"] == "ok"
    # a one-station location (no pairing attempted) is not judged by this rule
    assert it._unpaired({"diagnostics": {}}) is None


def test_records_of_one_unit_count_once_in_the_p_value():
    # seven probe zenith angles of one calibration share its scale and tilt error: one sample
    from synth.harness.integrity import _p_95, integrity_table

    def probe(case, k, covered):
        return {"status": "ok", "estimator": "calibration", "method": "auto+partner", "quantity": "pixel_zenith_deg",
                "case_id": case, "station": "B", "cloud": None, "frame": 0, "pixel": [k, k], "error": 0.1,
                "z_score": 3.0 if not covered else 0.5, "interval_claimed": True, "covered": covered}

    rows = [probe(f"c{i}", k, i >= 2) for i in range(17) for k in range(7)]
    (row,) = integrity_table(rows)
    assert row["claimed"] == 119 and row["units"] == 17
    assert row["coverage_pct"] == pytest.approx(100 * 15 / 17)
    assert row["p_95"] == pytest.approx(_p_95(15, 17)) and row["p_95"] > 0.2
    assert _p_95(105, 119) < 0.01  # what 119 independent records would have said


def test_a_sun_solution_the_compass_gate_rejected_claims_no_interval():
    # kept in the records to show what was rejected, not used downstream, so not an estimate to fly by
    rej = record("calibration", "auto_sun_rejected", "heading_deg", "A", 120.0, 0.4)
    used = record("calibration", "auto+compass", "heading_deg", "A", 101.0, 3.0)
    it.assess_records([rej, used], STATIONS)
    assert rej["integrity"] == "unavailable" and rej["interval_claimed"] is False
    assert any("rejected by the compass gate" in x for x in rej["integrity_reasons"])
    assert used["interval_claimed"] is True


def test_a_heading_turned_from_a_partners_carries_the_partners_model_error():
    # A's sun heading widened by the checks (a sun residual, its nominal mount); B's heading turned
    # from A's by the partner fit inherits that, and B's records are degraded with it
    a = record("calibration", "auto", "heading_deg", "A", 280.2, 0.22, diagnostics={"heading_source": "sun"})
    it.add_model_error(a, "nominal_mount", 6.8)
    it.flag(a, "degraded", "heading 13.3 deg from the nominal mount (293.6 +- 3 deg)")
    b = record("calibration", "auto+partner", "heading_deg", "B", 103.4, 0.89, diagnostics={"partner": "A"})
    b_compass = record("calibration", "auto+compass_replaced", "heading_deg", "B", 105.9, 3.0)
    base = _base("plane_sweep", "B:1", 1200.0, 60.0, n_points=40)
    base["station"] = "B"
    it._check_partner_headings([a, b, b_compass, base])
    assert b["sigma"] == pytest.approx(math.hypot(0.89, 6.8))
    assert b["diagnostics"]["model_error"]["partner_nominal_mount"] == pytest.approx(6.8)
    assert b["integrity"] == "degraded" and any(x.startswith("partner A's heading") for x in b["integrity_reasons"])
    lo, hi = b["ci95"]
    assert lo <= 109.5 <= hi  # the truth of that case
    assert base["integrity"] == "degraded" and b_compass.get("integrity", "ok") == "ok"
    # a partner heading from a clean partner heading is left as it is
    c = record("calibration", "auto", "heading_deg", "A", 289.3, 0.22)
    d = record("calibration", "auto+partner", "heading_deg", "B", 109.4, 0.89, diagnostics={"partner": "A"})
    it._check_partner_headings([c, d])
    assert d["sigma"] == 0.89 and not d.get("integrity_reasons")


def test_a_width_whose_two_footprints_differ_in_area_reaches_the_second_views_width():
    def width_with(ratio):
        near = _base("plane_sweep", "A:3", 1180.0, 60.0, n_points=40, n_frontier=5)
        near2 = _base("stereo_sparse", "A:3", 1190.0, 60.0, n_points=40)
        loc = _loc("A:3", near, 300.0, 400.0, 30.0, 30.0)
        w = record("cloud_width", "eq24_cross_track", "cloud_width_m", "A", 800.0, 40.0, cloud="A:3", pixel=(10, 10),
                   diagnostics={"cloud_base_from": "cloud_base/plane_sweep", "own_cloud_base": "A:3",
                                "cloud_base_altitude_m": 1180.0, "partner_cloud": "B:2",
                                "partner_area_ratio": ratio, "partner_share": 0.8})
        it.assess_records([near, near2, *loc, w], STATIONS)
        return w

    same = width_with(1.0)  # its base's model error only
    assert "footprint_area_disagreement" not in same["diagnostics"].get("model_error", {})
    wide = width_with(1.69)  # the second view's footprint gives 800 * 1.3 = 1040 m
    assert wide["diagnostics"]["model_error"]["footprint_area_disagreement"] == pytest.approx(240.0 / Z95)
    assert wide["ci95"][1] >= 1040.0 and wide["ci95"][0] <= 800.0 - 240.0
    assert wide["sigma"] == pytest.approx(math.hypot(same["sigma"], 240.0 / Z95))
    narrow = width_with(0.64)  # 800 * 0.8 = 640 m
    assert narrow["ci95"][0] <= 640.0
    assert width_with(math.nan)["sigma"] == pytest.approx(same["sigma"])  # no second view under it: nothing to compare


def test_a_scene_base_is_degraded_where_located_clouds_have_no_base_of_their_own():
    def scene_with(own_bases):
        a3 = _base("plane_sweep", "A:3", 2300.0, 60.0, n_points=40, n_frontier=5)
        b3 = _base("stereo_sparse", "A:3", 2310.0, 60.0, n_points=40)
        a4 = _base("plane_sweep", "A:4", 2400.0, 60.0, n_points=40, n_frontier=5)
        scene = _base("plane_sweep", "scene", 2350.0, 80.0)
        recs = [a3, b3, a4, scene]
        for k, (cloud, base) in enumerate(own_bases):
            loc = _loc(cloud, a3 if base is None else base, 300.0 + 100 * k, 400.0, 30.0, 30.0)
            for r in loc:
                r["diagnostics"]["own_cloud_base"] = None if base is None else base["cloud"]
            recs += loc
        it.assess_records(recs, STATIONS)
        return scene

    a3 = _base("plane_sweep", "A:3", 2300.0, 60.0)
    a4 = _base("plane_sweep", "A:4", 2400.0, 60.0)
    measured = scene_with([("A:3", a3), ("A:4", a4)])
    assert not any("no base of their own" in x for x in measured["integrity_reasons"])
    partly = scene_with([("A:3", a3), ("A:4", a4), ("A:1", None)])
    assert partly["integrity"] == "degraded"
    assert any("1 of 3 located clouds have no base of their own" in x for x in partly["integrity_reasons"])


def test_a_cloud_fraction_whose_sun_stands_on_an_unchecked_heading_is_degraded():
    # clear_sky_colour models the clear sky about the sun, placed in the image through the heading;
    # where that heading is the nominal mount's alone, the cloud fraction stands on it as the geometry
    # does (a shaded base read as clear sky with the sun put 6 deg off: z -5.1 at sigma 0.034)
    head = record("calibration", "auto+compass", "heading_deg", "A", 146.5, 3.0)
    cf_a = record("cloudiness", "clear_sky_colour", "cloud_fraction", "A", 0.23, 0.034)
    cf_hyta = record("cloudiness", "hyta", "cloud_fraction", "A", 0.25, 0.05)
    cf_b = record("cloudiness", "clear_sky_colour", "cloud_fraction", "B", 0.30, 0.03)
    head_b = record("calibration", "auto", "heading_deg", "B", 30.0, 0.2)
    it._check_calibration([head, head_b, cf_a, cf_hyta, cf_b], STATIONS)
    assert cf_a["integrity"] == "degraded"
    assert any("heading from the nominal mount" in x for x in cf_a["integrity_reasons"])
    assert cf_hyta.get("integrity", "ok") == "ok" and cf_b.get("integrity", "ok") == "ok"


def _views_through_a_turned_heading():
    """B's compass heading 4 deg off (its mask drawn by the truly turned camera, the pipeline's camera
    unturned). Over a 100 m baseline, for a 300 m cloud at 2000 m 1.5 km north, the turn mimics
    parallax: the silhouettes agree best near 950 m. Returns (camera, A, B, A's mask, B's mask,
    the cloud's pixel in A)."""
    from allsky_core.camera import Camera, Mount
    from allsky_core.lens import Lens

    lens = Lens.from_fov("equidistant", 180.0, 60.0, 128, 128, 63.5, 63.5)
    cam = Camera(lens, Mount(0.0, 0.0, 0.0))
    a, b = np.array([0.0, 0.0, 0.0]), np.array([100.0, 0.0, 0.0])
    ma = _square_mask(cam, a, 2000.0, 100.0, 1500.0, 150.0)
    mb = _square_mask(Camera(lens, Mount(4.0, 0.0, 0.0)), b, 2000.0, 100.0, 1500.0, 150.0)
    pix, _ = cam.project(np.array([[100.0, 1500.0, 2000.0]]) / np.linalg.norm([100.0, 1500.0, 2000.0]))
    return cam, a, b, ma, mb, pix[0]


def test_a_base_on_a_prior_heading_spans_the_altitudes_a_turned_view_agrees_at():
    # the sweep put the base where the turned silhouettes agree; with B's heading a +-3 deg prior,
    # views turned +-1.96 x 3 deg agree near the truth as well, and the interval spans it
    cam, a, b, ma, mb, pix = _views_through_a_turned_heading()

    def assess(method_b):
        base = record("cloud_base", "plane_sweep", "cloud_base_altitude_m", "A+B", 950.0, 40.0, cloud="A:1",
                      pixel=list(pix), diagnostics={"sigma_estimator": 40.0, "n_points": 40, "n_frontier": 5})
        heads = [record("calibration", "auto", "heading_deg", "A", 0.0, 0.2),
                 record("calibration", method_b, "heading_deg", "B", 0.0, 3.0)]
        it.assess_records([*heads, base], {"A": {"altitude_m": 0.0}, "B": {"altitude_m": 0.0}},
                          ctx=_height_ctx(cam, a, b, ma, mb))
        return base

    measured = assess("auto")  # on a measured heading the silhouettes back the false base
    assert not measured["ci95"][0] <= 2000.0 <= measured["ci95"][1]
    assert "heading_prior" not in measured["diagnostics"].get("model_error", {})
    prior = assess("auto+compass")
    assert prior["integrity"] == "degraded"
    assert prior["diagnostics"]["silhouette"]["heading_prior"]["turn_deg"] == pytest.approx(Z95 * math.hypot(0.0, 3.0))
    assert "heading_prior" in prior["diagnostics"]["model_error"]
    assert prior["ci95"][0] <= 2000.0 <= prior["ci95"][1]


def test_a_prior_headings_interval_moves_the_estimate_with_the_turned_silhouettes_centre():
    # each end is the estimate scaled by the turned agreement set's centre over the unturned one's;
    # the far ends of the turned sets would count the silhouettes' own spread a second time
    cam, a, b, ma, mb, pix = _views_through_a_turned_heading()
    base = record("cloud_base", "plane_sweep", "cloud_base_altitude_m", "A+B", 950.0, 40.0, cloud="A:1",
                  pixel=list(pix), diagnostics={"sigma_estimator": 40.0, "n_points": 40, "n_frontier": 5})
    heads = [record("calibration", "auto", "heading_deg", "A", 0.0, 0.2),
             record("calibration", "auto+compass", "heading_deg", "B", 0.0, 3.0)]
    it.assess_records([*heads, base], {"A": {"altitude_m": 0.0}, "B": {"altitude_m": 0.0}},
                      ctx=_height_ctx(cam, a, b, ma, mb))
    sil = base["diagnostics"]["silhouette"]
    turn = sil["heading_prior"]["turn_deg"]
    wide = np.unique(np.concatenate([950.0 * np.geomspace(*it.SILHOUETTE_RANGE, 41), np.geomspace(*it.BASE_RANGE_M, 41)]))
    expect, far = [], []
    for sign in (-1.0, 1.0):
        prof = it.silhouette_profile(cam, it._turned(cam, sign * turn), a, b, ma, mb, list(pix), wide)
        chk = it.silhouette_check(prof, 950.0)
        expect.append(950.0 * math.sqrt(chk["lo_m"] * chk["hi_m"] / (sil["lo_m"] * sil["hi_m"])))
        far += [chk["lo_m"], chk["hi_m"]]
    assert sil["heading_prior"]["lo_altitude_m"] == pytest.approx(min(expect), rel=1e-9)
    assert sil["heading_prior"]["hi_altitude_m"] == pytest.approx(max(expect), rel=1e-9)
    # the edge-definition floor comes on top, in quadrature
    assert max(expect) <= base["ci95"][1] < max(far)
    assert base["ci95"][0] <= 2000.0 <= base["ci95"][1]


def test_a_prior_headings_interval_is_the_same_above_a_reference_at_altitude():
    # the same views with the reference 500 m up: every altitude moves by 500 m, nothing else
    cam, a, b, ma, mb, pix = _views_through_a_turned_heading()

    def assess(ref_alt):
        base = record("cloud_base", "plane_sweep", "cloud_base_altitude_m", "A+B", 950.0 + ref_alt, 40.0,
                      cloud="A:1", pixel=list(pix), diagnostics={"sigma_estimator": 40.0, "n_points": 40,
                                                                 "n_frontier": 5})
        heads = [record("calibration", "auto", "heading_deg", "A", 0.0, 0.2),
                 record("calibration", "auto+compass", "heading_deg", "B", 0.0, 3.0)]
        ctx = _height_ctx(cam, a, b, ma, mb)
        ctx.obs.reference.altitude_m = ref_alt
        it.assess_records([*heads, base], {"A": {"altitude_m": ref_alt}, "B": {"altitude_m": ref_alt}}, ctx=ctx)
        return base["diagnostics"]["silhouette"]["heading_prior"]

    low, high = assess(0.0), assess(500.0)
    assert high["lo_altitude_m"] == pytest.approx(low["lo_altitude_m"] + 500.0, abs=1e-6)
    assert high["hi_altitude_m"] == pytest.approx(low["hi_altitude_m"] + 500.0, abs=1e-6)


def test_a_located_regions_heights_on_a_prior_heading_hold_those_a_turned_partner_agrees_at():
    cam, a, b, ma, mb, pix = _views_through_a_turned_heading()
    labels = ma.astype(np.int32)
    ctx = _height_ctx(cam, a, b, ma, mb)
    plain = it._region_heights(ctx, "A", "A:1", labels, pix)
    turned = it._region_heights(ctx, "A", "A:1", labels, pix, prior={"B": 3.0})
    assert not plain["lo_m"] <= 2000.0 <= plain["hi_m"]
    assert turned["lo_m"] <= 2000.0 <= turned["hi_m"]
    assert turned["lo_m"] <= plain["lo_m"] and turned["hi_m"] >= plain["hi_m"]
    assert turned["heading_turn_deg"] == pytest.approx(Z95 * 3.0) and plain["heading_turn_deg"] == 0.0
