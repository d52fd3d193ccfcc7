"""The estimate pipeline runs every applicable estimator and records failures with their reason."""

import json
import math

import numpy as np
import pytest

from allsky_core.errors import InputError
from fake_render import make_render_dir
from allsky_core.pipeline import EstimateOptions, estimate_dir, estimate_scene
from allsky_core.pipeline.observation import load_observation
from allsky_core.pipeline.records import Z95


def _add_wind(root):
    for st in ("A", "B", "C"):
        p = root / st / "observation.json"
        if p.exists():
            doc = json.loads(p.read_text())
            doc["wind"] = {"speed_mps": 8.0, "direction_deg": 270.0}
            p.write_text(json.dumps(doc))


def test_every_estimator_is_run_or_recorded_as_failed(tmp_path):
    root = make_render_dir(tmp_path / "net", stations=(("A", 0.0), ("B", 500.0), ("C", 1000.0)), frames=2)
    _add_wind(root)
    doc = estimate_scene(load_observation(root))
    seen = {(r["estimator"], r["method"]) for r in doc["records"]}
    for est, method in [("calibration", "auto"), ("cloud_base", "stereo_sparse"), ("cloud_base", "plane_sweep"),
                        ("cloud_base", "one_camera_tracking"), ("cloud_base_network", "plane_sweep"),
                        ("cloudiness", "hyta"), ("cloud_location", "georef")]:
        assert any(e == est and (m == method or m.startswith(method)) for e, m in seen) or any(
            r["estimator"] == est and r["status"] == "failed" for r in doc["records"]), (est, method, seen)
    pairs = {r["station"] for r in doc["records"] if r["estimator"] == "cloud_base" and "sparse" in r["method"]}
    assert {"A+B", "A+C", "B+C"} <= pairs
    for r in doc["records"]:
        assert r["status"] in ("ok", "failed")
        if r["status"] == "failed":
            assert r["reason"] and r["estimate"] is None
        else:
            assert r["estimate"] is not None
            if r["sigma"] is not None and r["sigma_source"] in ("estimator", "method_spread", "compass"):
                lo, hi = r["ci95"]
                assert lo <= r["estimate"] <= hi


def test_thesis_preset_uses_the_thesis_methods(tiny_render):
    doc = estimate_scene(load_observation(tiny_render), EstimateOptions(method="thesis"))
    methods = {(r["estimator"], r["method"]) for r in doc["records"]}
    assert ("calibration", "thesis") in methods
    assert ("cloud_base", "thesis_cldbase2") in methods
    assert ("cloudiness", "hsv_thesis") in methods
    assert doc["options"]["method"] == "thesis"


def test_estimates_file_format(tiny_render, tmp_path):
    import shutil

    d = tmp_path / "r"
    shutil.copytree(tiny_render, d)
    path = estimate_dir(d)
    doc = json.loads(path.read_text())
    assert doc["format"] == "allsky-estimates/1" and doc["scene"] == "test_pair"
    assert doc["reference_station"] == "A" and set(doc["stations"]) == {"A", "B"}
    ok = [r for r in doc["records"] if r["status"] == "ok"]
    assert ok
    for r in ok:
        for key in ("estimator", "method", "quantity", "station", "cloud", "pixel", "estimate", "sigma", "ci95",
                    "diagnostics"):
            assert key in r
        if r["sigma"] is not None and r["ci95"] is not None and r["sigma_source"] == "estimator" \
                and r["estimator"] == "calibration" and r["quantity"] != "tilt_deg":
            assert r["ci95"][1] - r["ci95"][0] == pytest.approx(2 * Z95 * r["sigma"])
        if r["quantity"] == "tilt_deg":  # a length: from zero, or the Rice distribution's central interval
            assert 0.0 <= r["ci95"][0] <= r["estimate"] <= r["ci95"][1]


def test_bad_options():
    with pytest.raises(InputError, match="method"):
        EstimateOptions(method="magic")
    with pytest.raises(InputError, match="unknown keys"):
        EstimateOptions.from_dict({"methd": "auto"})


def test_level_preset_assumes_a_level_north_up_mount(tiny_render):
    """``method = "level"``: nominal lens on the image circle, heading 0 +- 1 deg, tilt 0 +- 1 deg, our estimators."""
    doc = estimate_scene(load_observation(tiny_render), EstimateOptions(method="level"))
    cal = {(r["station"], r["quantity"]): r for r in doc["records"]
           if r["estimator"] == "calibration" and r["status"] == "ok"}
    assert {r["method"] for r in cal.values()} == {"level"}
    for st in ("A", "B"):
        assert cal[(st, "heading_deg")]["estimate"] == 0.0 and cal[(st, "heading_deg")]["sigma"] == 1.0
        assert cal[(st, "tilt_deg")]["estimate"] == 0.0 and cal[(st, "tilt_deg")]["sigma"] == 1.0
        # the tilt of a level prior of 1 deg a component lies below the Rayleigh quantile 2.448 deg, 95 % of the time
        assert cal[(st, "tilt_deg")]["ci95"] == pytest.approx([0.0, math.sqrt(-2 * math.log(0.05))])
        assert cal[(st, "zenith_u_px")]["estimate"] == pytest.approx(31.5, abs=0.5)  # 64 px image circle centre
    methods = {(r["estimator"], r["method"]) for r in doc["records"]}
    assert ("cloud_base", "plane_sweep") in methods and ("calibration", "thesis") not in methods
    assert doc["options"]["method"] == "level"


def test_level_calibrate_bad_lens_spec():
    import numpy as np

    from allsky_core.pipeline.calibrate import level_calibrate

    img = np.zeros((32, 32, 3), np.uint8)
    with pytest.raises(InputError, match="lens_spec"):
        level_calibrate(img, {"projection": "equidistant"})
    with pytest.raises(InputError, match="rectilinear"):
        level_calibrate(img, {"projection": "rectilinear", "fov_deg": 90.0, "width": 32, "height": 32})
    with pytest.raises(InputError, match="level"):
        EstimateOptions(method="tilted")


def test_location_split_option_is_validated():
    from allsky_core.pipeline import EstimateOptions

    assert EstimateOptions().location_split == "watershed"
    assert EstimateOptions.from_dict({"location_split": "none"}).location_split == "none"
    with pytest.raises(InputError, match="location_split: expected one of"):
        EstimateOptions(location_split="kmeans")


def test_calibration_files_are_used_instead_of_calibrating(tiny_render, tmp_path):
    """A station folder's calibration.json (``allsky calibrate``) is used instead of calibrating again."""
    import dataclasses
    import json
    import shutil

    from allsky_core.calibration import Calibration
    from allsky_core.camera import Camera
    from allsky_core.errors import InputError
    from synth.cli import main

    d = tmp_path / "scene"
    shutil.copytree(tiny_render, d)
    art = {}
    estimate_dir(d, calibration="none", artifacts=art)
    cal = art["calibrations"]["A"]
    assert isinstance(cal, Calibration)
    # A calibration that differs from what the pipeline would find: its heading must come through.
    mount = dataclasses.replace(cal.camera.mount, heading_deg=(cal.camera.mount.heading_deg + 0.7) % 360.0)
    dataclasses.replace(cal, camera=Camera(cal.camera.lens, mount)).to_json(d / "A" / "calibration.json")
    assert main(["estimate", str(d), "--no-progress"]) == 0
    doc = json.loads((d / "estimates.json").read_text())
    assert set(doc["calibration_files"]) == {"A"}
    heading = next(r for r in doc["records"] if r["estimator"] == "calibration" and r["station"] == "A"
                   and r["quantity"] == "heading_deg")
    assert "+file" in heading["method"]
    assert heading["estimate"] == pytest.approx(mount.heading_deg, abs=1e-6)
    # "none" calibrates again; a folder without calibrations is refused, naming the file it wants.
    assert main(["estimate", str(d), "--no-progress", "--calibration", "none"]) == 0
    assert json.loads((d / "estimates.json").read_text())["calibration_files"] == {}
    with pytest.raises(InputError, match="calibration.json"):
        estimate_dir(d, calibration=tmp_path)


def test_field_report_from_estimates_and_products(tiny_render, tmp_path):
    """``allsky estimate`` writes each station's camera and cloud masks; ``allsky report`` reads no truth."""
    import shutil

    from allsky_core.pipeline.report import MASK_CLEAR, MASK_CLOUD, read_camera
    from allsky_core.io import read_image
    from synth.cli import main

    d = tmp_path / "scene"
    shutil.copytree(tiny_render, d)
    for st in ("A", "B"):
        shutil.rmtree(d / st / "truth")  # a field directory: the report must not need truth
    assert main(["estimate", str(d), "--no-progress"]) in (0, 3)
    for st in ("A", "B"):
        cam = read_camera(d, st)
        assert cam is not None
        mask = read_image(d / "products" / st / "cloud_mask_000.png")[..., 0]
        assert mask.shape == (64, 64)
        assert set(np.unique(mask)) <= {0, MASK_CLEAR, MASK_CLOUD} and (mask == MASK_CLOUD).any()
    assert main(["report", str(d)]) == 0
    text = (d / "report.md").read_text()
    for section in ("## Cameras", "## Cloud fraction", "## Clouds", "## Geo-referenced cloud map"):
        assert section in text
    assert (d / "report" / "overlay_A.png").is_file()
    assert "report/cloud_map.png" in text or "no geo-referenced map" in text


def test_report_without_estimates_is_a_clear_error(tmp_path, capsys):
    from synth.cli import main

    assert main(["report", str(tmp_path)]) == 2
    assert "estimates" in capsys.readouterr().err
