"""The cloud-fraction records' 95 % interval is their error model's own, and is withdrawn with its
reason where most of the sky is in doubt."""

import pytest

import allsky_core.pipeline.segment as segment
from allsky_core.pipeline import EstimateOptions, estimate_scene
from allsky_core.pipeline.observation import load_observation
from allsky_core.uncertainty.intervals import interval_rectangular_normal

STAGES = ("calibration", "segmentation", "cloudiness", "integrity")


def _records(render_dir):
    doc = estimate_scene(load_observation(render_dir), EstimateOptions(compare_segmentations=("hyta",)),
                         stages=STAGES)
    return [r for r in doc["records"] if r["estimator"] == "cloudiness" and r["status"] == "ok"]


def test_interval_is_the_doubt_bounds_own(tiny_render):
    recs = _records(tiny_render)
    assert recs and any(not r["diagnostics"]["main"] for r in recs)
    for r in recs:
        d = r["diagnostics"]
        lo = r["estimate"] - d["in_doubt_cloudy"]
        hi = r["estimate"] + d["in_doubt"] - d["in_doubt_cloudy"]
        normal = (r["sigma"] ** 2 - d["sigma_in_doubt"] ** 2) ** 0.5
        ci = interval_rectangular_normal(lo, hi, normal)
        assert r["ci95"] == pytest.approx([ci.lo, ci.hi], abs=1e-9)
        assert normal >= segment.CLOUD_FRACTION_SIGMA_FLOOR - 1e-12
        if d["in_doubt"] > 0:
            assert r["ci95"][1] - r["ci95"][0] < 2 * 1.959964 * r["sigma"]
        if d["in_doubt"] <= segment.CLOUD_FRACTION_MAX_DOUBT:
            # claimed; `degraded` only where the clear-sky model's sun stands on a compass heading
            assert r["interval_claimed"] and r["integrity"] in ("ok", "degraded")
            assert r["integrity"] == "ok" or all("heading from the nominal mount" in x
                                                 for x in r["integrity_reasons"])


def test_mostly_undecided_sky_withdraws_the_claim(tiny_render, monkeypatch):
    monkeypatch.setattr(segment, "CLOUD_FRACTION_MAX_DOUBT", -1.0)
    recs = _records(tiny_render)
    assert recs
    for r in recs:
        assert r["integrity"] == "unavailable" and r["interval_claimed"] is False
        assert any("in doubt" in why for why in r["integrity_reasons"])
        assert r["sigma"] is not None and r["ci95"] is not None
