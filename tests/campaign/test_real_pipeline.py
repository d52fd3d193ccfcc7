"""The field pipeline on the real WAHRSIS pair (the 8x downscaled copies, so a fresh clone runs it):
ingest -> estimate, with the headings from the sun and the pair's relative heading from the clouds.

Expected values are not truth (there is none for this moment): the headings are the sun's
azimuth through each camera (about 169 and 196 deg, found independently by hand from the sun's
pixel and pvlib's SPA azimuth), and the checks are what a field team can verify without truth:
the estimators run, every value carries a sigma, the relative heading from the partner fit is
consistent with the two sun headings, and the cloud base is a cumulus base, not the 220 m of a
wrong heading.
"""

import json
import sys

import pytest

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from wahrsis_data import CAMPAIGN, SMALL  # noqa: E402


@pytest.fixture(scope="module")
def estimated(tmp_path_factory):
    from synth.cli import main

    out = tmp_path_factory.mktemp("real") / "wahrsis"
    assert main(["ingest", str(CAMPAIGN), "--images", str(SMALL), "--out", str(out), "--no-progress"]) == 0
    rc = main(["estimate", str(out), "--no-progress"])  # the campaign's [estimate] pair_heading = true
    assert rc in (0, 3)
    return out, json.loads((out / "estimates.json").read_text())


def _ok(doc, **kw):
    return [r for r in doc["records"] if r["status"] == "ok" and all(r.get(k) == v for k, v in kw.items())]


def test_headings_from_the_sun_on_a_mount_that_is_not_north_up(estimated):
    """Sun headings near the hand-measured ones; a heading joined with the partner fit stays within
    the 95 % interval of the station's own sun heading."""
    _, doc = estimated
    heads = _ok(doc, estimator="calibration", quantity="heading_deg")
    for station, expected in (("wahrsis3", 169.0), ("wahrsis4", 196.0)):
        h = [r for r in heads if r["station"] == station]
        assert h, f"no heading for {station}"
        sun = [r for r in h if r["method"].endswith("+sun_only")] or [r for r in h if r["method"] == "auto"]
        assert sun
        for r in h:
            assert r["sigma"] is not None and r["sigma"] > 0
        # the sun heading: within 5 deg of the hand-measured sun azimuth through the camera
        assert abs((sun[0]["estimate"] - expected + 180) % 360 - 180) < 5.0, (station, sun[0]["estimate"])
        for r in h:
            d = abs((r["estimate"] - sun[0]["estimate"] + 180) % 360 - 180)
            assert d <= 1.96 * sun[0]["sigma"], (station, r["method"], r["estimate"], sun[0]["estimate"])


def test_relative_heading_from_the_clouds_is_recorded_with_its_reason(estimated):
    _, doc = estimated
    pair = [r for r in doc["records"] if r["estimator"] == "calibration" and r["quantity"] == "heading_deg"
            and ("sun+pair" in str((r.get("diagnostics") or {}).get("heading_source", ""))
                 or r["method"].endswith(("+pair", "+pair_unused")))]
    assert pair, "the pair's relative heading was neither used nor recorded as failed or unused"
    for r in pair:
        if r["status"] == "ok":
            d = r["diagnostics"]
            assert d["sigma_relative_deg"] > 0 and abs(d["misclosure_z"]) <= 3.0 or "reason" in d
        else:
            assert r["reason"]


def test_every_geometry_value_has_a_sigma_and_bases_are_cumulus_bases(estimated):
    _, doc = estimated
    geo = [r for r in doc["records"] if r["status"] == "ok" and r["estimator"].startswith(("cloud_base", "cloud_location"))]
    assert geo, "no cloud base or position on the real pair"
    for r in geo:
        assert r["sigma"] is not None and r["sigma"] > 0 and r["ci95"], (r["estimator"], r["method"], r["quantity"])
    bases = [r for r in geo if r["quantity"] == "cloud_base_altitude_m" and r.get("cloud") == "scene"]
    assert bases
    # Tropical cumulus bases lie above the lifting condensation level of a humid boundary layer
    # (about 400-1500 m); the earlier wrong-heading pipeline read 220 m +- 15 m. Either the value is
    # in that range or its 95 % interval reaches it.
    for r in bases:
        lo, hi = r["ci95"]
        assert hi >= 400.0 and lo <= 3000.0, (r["method"], r["estimate"], r["ci95"])


def test_report_of_the_real_pair(estimated):
    from synth.cli import main

    out, _ = estimated
    assert main(["report", str(out)]) == 0
    text = (out / "report.md").read_text()
    assert "wahrsis3" in text and "wahrsis4" in text and "## Geo-referenced cloud map" in text


def test_calibrate_joins_the_pair_once_and_estimate_reuses_it(estimated, tmp_path):
    """``allsky calibrate`` on the ingest makes the pair's relative heading part of the calibrations
    (the campaign's ``[estimate] pair_heading``); ``allsky estimate`` then uses them as they are and
    fits no pair again, and its headings and scene bases are those of the fit made at estimate time."""
    import shutil

    from synth.cli import main

    out, doc0 = estimated
    cal_dir = tmp_path / "wahrsis"
    shutil.copytree(out, cal_dir)
    (cal_dir / "estimates.json").unlink()
    assert main(["calibrate", str(cal_dir)]) == 0
    for st, other in (("wahrsis3", "wahrsis4"), ("wahrsis4", "wahrsis3")):
        cal = json.loads((cal_dir / st / "calibration.json").read_text())
        assert cal["diagnostics"]["heading_source"].startswith("sun+pair")
        cross = cal["diagnostics"]["calibration_cross_covariance"][other]
        assert len(cross) == 6 and cross[3][3] > 0  # the two headings' covariance
    assert main(["estimate", str(cal_dir), "--no-progress"]) in (0, 3)
    doc = json.loads((cal_dir / "estimates.json").read_text())
    assert not any("+pair" in k for k in doc["timing_s"])  # no second fit
    heads = {r["station"]: r for r in _ok(doc, estimator="calibration", quantity="heading_deg")}
    heads0 = {r["station"]: r for r in _ok(doc0, estimator="calibration", quantity="heading_deg")
              if not r["method"].endswith(("+sun_only", "_unused"))}
    for st in ("wahrsis3", "wahrsis4"):
        assert heads[st]["method"] == "auto+file"
        assert abs(heads[st]["estimate"] - heads0[st]["estimate"]) < 0.5 * heads0[st]["sigma"]

    def scene_bases(d):
        return {r["method"]: r for r in _ok(d, estimator="cloud_base") if r.get("cloud") in (None, "scene")}

    b, b0 = scene_bases(doc), scene_bases(doc0)
    assert b.keys() == b0.keys() and b
    for m in b:  # the heading covariance reached the bases from the files as from the fit
        assert b[m]["sigma"] == pytest.approx(b0[m]["sigma"], rel=0.25)
