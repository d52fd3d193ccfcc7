"""Scoring: association through the truth cloud_id mask, scene-level quantities, bad input."""

import json
import shutil

import pytest

from allsky_core.errors import InputError
from fake_render import true_cloud_pixel
from synth.cli import main
from allsky_core.pipeline.records import record
from synth.harness.score import score_dir
from synth.harness.truth import MissingTruthError

KEYS = {"estimator", "method", "quantity", "station", "cloud", "estimate", "truth", "error", "rel_error",
        "uncertainty"}


def _write_estimates(d, records):
    (d / "estimates.json").write_text(json.dumps({"format": "allsky-estimates/1", "scene": "fake",
                                                  "reference_station": "A", "records": records}))


def test_cloud_records_are_associated_through_the_mask(fake_dir):
    p1, p2 = true_cloud_pixel(fake_dir, "A", 1), true_cloud_pixel(fake_dir, "A", 2)
    recs = [
        record("cloud_base", "stereo_sparse", "cloud_base_altitude_m", "A+B", 1250.0, 20.0, cloud="A:1", pixel=p1),
        record("cloud_base", "stereo_sparse", "cloud_base_altitude_m", "A+B", 1500.0, 20.0, cloud="A:2", pixel=p2),
        record("position", "georef", "cloud_east_m", "A", 330.0, 10.0, cloud="A:1", pixel=p1),
        record("position", "georef", "cloud_distance_m", "A", 700.0, 10.0, cloud="A:2", pixel=p2),
        record("cloud_base", "x", "cloud_base_altitude_m", "A+B", 1000.0, 5.0, cloud="A:9", pixel=(1.0, 1.0)),
    ]
    _write_estimates(fake_dir, recs)
    scores = score_dir(fake_dir)
    assert json.loads((fake_dir / "score.json").read_text()) == scores
    for s in scores:
        assert KEYS <= set(s)
    s1, s2, east, dist, miss = scores
    assert s1["true_cloud"] == 1 and s1["truth"] == 1220.0 and s1["error"] == pytest.approx(30.0)
    # relative to the height above the station (20 m site altitude)
    assert s1["rel_error"] == pytest.approx(30.0 / 1200.0, rel=1e-6)
    assert s1["covered"] is True or s1["covered"] is False
    assert s2["true_cloud"] == 2 and s2["error"] == pytest.approx(-120.0) and s2["covered"] is False
    assert east["truth"] == pytest.approx(300.0, abs=0.5) and east["error"] == pytest.approx(30.0, abs=0.5)
    assert dist["truth"] == pytest.approx((600**2 + 300**2) ** 0.5, abs=0.5)
    assert s1["zenith_deg"] is not None and 0 < s1["zenith_deg"] < 40
    assert miss["status"] == "unmatched" and miss["error"] is None


def test_locations_are_scored_against_the_plan_view_centroid(fake_dir):
    import pymap3d

    p1 = true_cloud_pixel(fake_dir, "A", 1)
    recs = [record("position", "georef", q, "A", v, 10.0, cloud="A:1", pixel=p1)
            for q, v in (("cloud_east_m", 330.0), ("cloud_distance_m", 700.0), ("cloud_latitude_deg", 53.0))]
    _write_estimates(fake_dir, recs)
    old = {s["quantity"]: s for s in score_dir(fake_dir)}
    assert {s["definition"] for s in old.values()} == {"extent_centre"}  # truth without a centroid
    # The same truth with the plan-view centroid 40 m east of the extent's middle.
    for st in ("A", "B"):
        path = fake_dir / st / "truth" / "truth.json"
        doc = json.loads(path.read_text())
        c = doc["frames"][0]["clouds"][0]
        lat, lon, h = c["centre_latitude_deg"], c["centre_longitude_deg"], c["centre_enu_m"][2]
        clat, clon, _ = pymap3d.enu2geodetic(40.0, 0.0, 0.0, lat, lon, h)
        c.update(centroid_enu_m=[c["centre_enu_m"][0] + 40.0, *c["centre_enu_m"][1:]],
                 centroid_latitude_deg=clat, centroid_longitude_deg=clon)
        path.write_text(json.dumps(doc))
    new = {s["quantity"]: s for s in score_dir(fake_dir)}
    assert {s["definition"] for s in new.values()} == {"plan_centroid"}
    assert new["cloud_east_m"]["truth"] == pytest.approx(old["cloud_east_m"]["truth"] + 40.0, abs=0.01)
    assert new["cloud_distance_m"]["truth"] > old["cloud_distance_m"]["truth"]
    assert new["cloud_latitude_deg"]["truth"] == pytest.approx(clat)


def test_scene_level_quantities(fake_dir):
    recs = [
        record("calibration", "auto", "zenith_u_px", "A", 31.7, 0.1),
        record("calibration", "auto", "heading_deg", "B", 359.0, 0.5),
        record("calibration", "auto", "horizon_radius_px", "A", 30.0, 0.1),
        record("cloudiness", "hyta", "cloud_fraction", "A", 0.2, 0.02, diagnostics={"definition": "solid_angle"}),
        record("cloud_base", "plane_sweep", "cloud_base_altitude_m", "A+B", 1400.0, 30.0, cloud="scene"),
    ]
    _write_estimates(fake_dir, recs)
    zu, hd, hr, cf, base = score_dir(fake_dir)
    assert zu["truth"] == pytest.approx(31.5) and zu["error"] == pytest.approx(0.2)
    assert hd["truth"] == 0.0 and hd["error"] == pytest.approx(-1.0)  # wrapped, not 359
    assert hr["rel_error"] == pytest.approx((30.0 - hr["truth"]) / hr["truth"])
    truth = json.loads((fake_dir / "A" / "truth" / "truth.json").read_text())
    assert cf["truth"] == truth["frames"][0]["cloud_fraction"]["solid_angle"] and cf["definition"] == "solid_angle"
    assert base["association"] == "scene" and 1220.0 <= base["truth"] <= 1620.0


def test_failed_estimators_are_kept(fake_dir):
    from allsky_core.pipeline.records import failed

    _write_estimates(fake_dir, [failed("cloud_top", "xor", "A+B", "NoDetectionError: no template match")])
    (s,) = score_dir(fake_dir)
    assert s["status"] == "failed" and "template" in s["reason"] and s["error"] is None


def test_missing_truth_is_an_error_and_writes_nothing(fake_dir, capsys):
    _write_estimates(fake_dir, [record("calibration", "auto", "tilt_deg", "A", 0.1, 0.1)])
    shutil.rmtree(fake_dir / "B" / "truth")
    with pytest.raises(MissingTruthError, match="truth"):
        score_dir(fake_dir)
    assert main(["score", str(fake_dir)]) == 2
    assert "truth" in capsys.readouterr().err
    assert not (fake_dir / "score.json").exists()


def test_missing_estimates(fake_dir):
    with pytest.raises(InputError, match="allsky estimate"):
        score_dir(fake_dir)


def test_score_on_a_rendered_scene(tiny_render, tmp_path, capsys):
    d = tmp_path / "r"
    shutil.copytree(tiny_render, d)
    assert main(["estimate", str(d)]) == 0
    assert main(["score", str(d)]) == 0
    out = capsys.readouterr().out
    assert "estimator" in out and "records scored" in out
    scores = json.loads((d / "score.json").read_text())
    est = json.loads((d / "estimates.json").read_text())["records"]
    assert len(scores) == len(est) and scores
    for s in scores:
        assert KEYS <= set(s)
        if s["status"] == "ok":
            assert s["error"] == pytest.approx(
                ((s["estimate"] - s["truth"] + 180) % 360 - 180) if s["quantity"] == "heading_deg"
                else s["estimate"] - s["truth"])
    ok_q = {s["quantity"] for s in scores if s["status"] == "ok"}
    assert {"zenith_u_px", "horizon_radius_px", "cloud_fraction"} <= ok_q


def test_touching_true_clouds_are_flagged_as_merged():
    import numpy as np

    from synth.harness.score import true_clouds_in_region

    ids = np.zeros((10, 10), np.int32)
    ids[1:4, 1:4] = 1
    ids[1:4, 4:7] = 2  # touches cloud 1
    ids[7:9, 7:9] = 3

    class FakeTruth:
        def arrays(self, frame):
            return {"cloud_id": ids}

    t = FakeTruth()
    assert true_clouds_in_region(t, 0, (2.0, 2.0)) == [1, 2]
    assert true_clouds_in_region(t, 0, (8.0, 8.0)) == [3]
    assert true_clouds_in_region(t, 0, (6.0, 8.0)) == [3]  # sky pixel next to a cloud
    assert true_clouds_in_region(t, 0, (0.0, 9.0)) == []
