"""A compass heading's partner fit on a sky whose few clouds give the outline matching two turns.

The committed pair is the integrity study's case 2980 (profile ``reporting256o``, 256 px, baseline
1 km, three clouds): A's heading comes from the sun; B's sun is not found and its compass reads
8 deg off (2.6 of its 3 deg sigma). The outline fit, whose matches depend on the heading they are
made with, has two self-consistent turns there: from every start within one compass sigma of the
compass it finds its start again (7.4 deg off, sigma 0.8 deg), from 1.5 sigma towards the truth and
beyond it finds the truth (0.9 deg off). Truth (``truth.json``) is read here only, to score.
"""

import json
import pathlib

import pytest

from allsky_core.pipeline import EstimateOptions, estimate_scene
from allsky_core.pipeline import calibrate as cal_stage
from allsky_core.pipeline.observation import load_observation

DATA = pathlib.Path(__file__).resolve().parents[1] / "data" / "partner" / "bimodal256"


def _headings(doc) -> dict:
    return {r["method"]: r for r in doc["records"] if r["estimator"] == "calibration"
            and r["quantity"] == "heading_deg" and r["station"] == "B" and r["status"] == "ok"}


def _calibrate():
    return estimate_scene(load_observation(DATA), EstimateOptions(method="auto"),
                          stages=("calibration", "partner_heading"))


def _error(rec) -> float:
    truth = json.loads((DATA / "truth.json").read_text())["stations"]["B"]["heading_deg"]
    return (float(rec["estimate"]) - truth + 180.0) % 360.0 - 180.0


def test_starts_over_the_compass_range_find_both_turns_and_keep_the_compass():
    heads = _headings(_calibrate())
    # the two turns disagree by more than the compass sigma: the partner fit is not used, and says why
    assert "auto+partner" not in heads
    unused = heads["auto+partner_unused"]
    starts = unused["diagnostics"]["starts"]
    assert [s["start_deg"] for s in starts] == pytest.approx([k * 3.0 for k in cal_stage.PARTNER_START_SIGMAS])
    turns = sorted(s["turn_deg"] for s in starts)
    assert turns[-1] - turns[0] > 6.0
    assert "not below the compass" in unused["diagnostics"]["reason"]
    # B keeps its compass heading and sigma; its 2.6-sigma error is the compass's own
    compass = heads["auto+compass"]
    assert compass["sigma"] == pytest.approx(3.0)
    assert abs(_error(compass)) < 3.0 * compass["sigma"]


def test_a_start_at_the_compass_alone_finds_its_start_again(monkeypatch):
    # the rule before: one start, the compass heading; its answer is 7.4 deg off at sigma 0.8
    monkeypatch.setattr(cal_stage, "PARTNER_START_SIGMAS", (0.0,))
    rec = _headings(_calibrate())["auto+partner"]
    assert abs(_error(rec)) > 5.0 * rec["sigma"]
