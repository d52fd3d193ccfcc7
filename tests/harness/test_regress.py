"""`allsky regress` on the committed reference renders."""

import shutil
import tomllib

import pytest

from synth.cli import main
from synth.harness.regress import FLOOR, REFERENCE_DIR, derive_bounds, goal_for, regress


def test_bounds_never_wider_than_goals():
    doc = tomllib.loads((REFERENCE_DIR / "bounds.toml").read_text())
    assert doc["bound"], "no bounds committed"
    for b in doc["bound"]:
        goal = goal_for(b["estimator"], b["method"], b["quantity"])
        if goal is not None and "max" in b and not b.get("over_goal"):
            assert b["max"] <= goal + 1e-12, b
        if b.get("over_goal"):
            assert b["measured"] > goal and b["max"] == pytest.approx(1.5 * b["measured"] + FLOOR[b["statistic"]],
                                                                      abs=2e-6), b
        if "max" in b:
            assert b["max"] >= b["measured"], b
    for o in doc["over_goal"]:
        assert o["measured"] > o["goal"]


def test_derive_bounds_caps_at_goal_and_lists_misses():
    stats = {"c": {("cloud_base", "plane_sweep", "cloud_base_altitude_m"):
                   {"statistic": "median_abs_rel_error", "value": 0.015, "n_ok": 4, "n": 4},
                   ("cloud_base", "stereo_sparse", "cloud_base_altitude_m"):
                   {"statistic": "median_abs_rel_error", "value": 0.004, "n_ok": 3, "n": 3},
                   ("cloud_base", "one_camera_tracking", "cloud_base_altitude_m"):
                   {"statistic": "median_abs_rel_error", "value": 0.2, "n_ok": 2, "n": 2},
                   ("cloud_top", "xor_exclusion", "cloud_top_altitude_m"):
                   {"statistic": "median_abs_rel_error", "value": None, "n_ok": 0, "n": 1}}}
    doc = derive_bounds(stats)
    by = {(b["method"]): b for b in doc["bound"]}
    assert by["plane_sweep"]["max"] == pytest.approx(0.02)  # 1.5 x 0.015 + 0.002 capped at the 2 % goal
    assert by["stereo_sparse"]["max"] == pytest.approx(1.5 * 0.004 + 0.002)
    # Over its 5 % goal: still a regression bound (1.5 x measured + floor), flagged.
    assert by["one_camera_tracking"]["max"] == pytest.approx(1.5 * 0.2 + 0.002)
    assert by["one_camera_tracking"]["over_goal"] is True and by["one_camera_tracking"]["min_ok"] == 1
    assert "over_goal" not in by["plane_sweep"] and "over_goal" not in by["stereo_sparse"]
    assert [o["method"] for o in doc["over_goal"]] == ["one_camera_tracking"]
    assert [f["method"] for f in doc["failing"]] == ["xor_exclusion"]


@pytest.mark.slow
def test_regress_passes_on_committed_references(capsys):
    assert main(["regress"]) == 0
    out = capsys.readouterr().out
    assert "-> PASS" in out


def test_regress_fails_when_a_bound_is_broken(tmp_path):
    """A reference whose estimator no longer produces values, or whose error exceeds its bound, fails."""
    import tomli_w

    from fake_render import make_render_dir

    ref = tmp_path / "ref"
    make_render_dir(ref / "fake", size=48)
    bounds = {"bound": [
        {"case": "fake", "estimator": "calibration", "method": "auto+compass", "quantity": "zenith_u_px",
         "statistic": "max_abs_error_px", "min_ok": 1, "max": -1.0},
        {"case": "fake", "estimator": "cloud_top", "method": "xor_exclusion", "quantity": "cloud_top_altitude_m",
         "statistic": "median_abs_rel_error", "min_ok": 1},
        # a statistic over its goal still has a regression bound; getting worse than it fails
        {"case": "fake", "estimator": "calibration", "method": "auto+compass", "quantity": "zenith_v_px",
         "statistic": "max_abs_error_px", "min_ok": 1, "max": -1.0, "goal": 0.2, "over_goal": True},
    ], "over_goal": [], "failing": []}
    (ref / "bounds.toml").write_text(tomli_w.dumps(bounds))
    res = regress(ref, workers=1)
    assert not res.passed
    assert all(not r["ok"] for r in res.rows)
    from synth.harness.regress import format_result

    assert "[over goal 0.2]" in format_result(res)
    assert main(["regress", "--reference", str(ref)]) == 1
    assert not (ref / "fake" / "estimates.json").exists()  # regress writes nothing into the references


def test_update_bounds_then_regress_passes(tmp_path):
    """`allsky regress --update-bounds` re-measures the bounds (over-goal ones flagged) and then passes."""
    from fake_render import make_render_dir

    ref = tmp_path / "ref"
    make_render_dir(ref / "fake", size=48)
    assert main(["regress", "--reference", str(ref), "--update-bounds"]) == 0
    doc = tomllib.loads((ref / "bounds.toml").read_text())
    assert doc["bound"]
    over = {(o["estimator"], o["method"], o["quantity"]) for o in doc["over_goal"]}
    for b in doc["bound"]:
        if (b["estimator"], b["method"], b["quantity"]) in over:
            assert b["over_goal"] is True and "max" in b
    assert regress(ref, workers=1).passed
