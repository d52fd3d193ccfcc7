"""The estimate pipeline reads only observation.json and images, never truth/."""

import json
import shutil
import sys

import numpy as np
import pytest

from allsky_core.errors import InputError
from synth.cli import main
from allsky_core.pipeline import estimate_scene
from allsky_core.pipeline.observation import NoObservationError, load_observation


def test_loader_builds_observation(fake_dir):
    obs = load_observation(fake_dir)
    assert [s.name for s in obs.stations] == ["A", "B"]
    a = obs.station("A")
    assert a.frames[0].image.shape == (64, 64, 3) and a.frames[0].image.dtype == np.uint8
    assert a.lens_spec["projection"] == "equidistant" and "cx" not in a.lens_spec
    enu = obs.positions_enu_m()
    assert np.allclose(enu["A"], 0.0) and enu["B"][0] == pytest.approx(500.0, abs=1e-3)


def test_loader_refuses_image_inside_truth(fake_dir):
    p = fake_dir / "A" / "observation.json"
    doc = json.loads(p.read_text())
    doc["frames"][0]["image"] = "truth/frame_000.npz"
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="truth/"):
        load_observation(fake_dir)


def test_loader_refuses_path_outside_station(fake_dir):
    p = fake_dir / "A" / "observation.json"
    doc = json.loads(p.read_text())
    doc["frames"][0]["image"] = "../B/frame_000.png"
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="inside the station folder"):
        load_observation(fake_dir)


def test_no_observation_dir(tmp_path):
    (tmp_path / "empty" / "A").mkdir(parents=True)
    with pytest.raises(NoObservationError, match="observation.json"):
        load_observation(tmp_path / "empty")
    assert main(["estimate", str(tmp_path / "empty")]) == 2
    assert not (tmp_path / "empty" / "estimates.json").exists()


def _strip(doc):
    doc = dict(doc)
    doc.pop("timing_s")
    return json.dumps(doc, sort_keys=True)


_WATCH = {"on": False, "opened": []}


def _audit(event, args):
    if _WATCH["on"] and event == "open" and args:
        path = str(args[0])
        if "/truth/" in path or path.endswith("/truth") or path.endswith("scene.toml"):
            _WATCH["opened"].append(path)


sys.addaudithook(_audit)  # audit hooks cannot be removed; it only records while _WATCH["on"]


def test_estimate_never_reads_truth(tiny_render, tmp_path):
    """Estimates are identical with truth/ and scene.toml moved away, and no file under truth/ is opened."""
    _WATCH.update(on=True, opened=[])
    try:
        with_truth = _strip(estimate_scene(load_observation(tiny_render)))
    finally:
        _WATCH["on"] = False
    assert _WATCH["opened"] == [], f"the estimate pipeline opened truth files: {_WATCH['opened']}"
    blind = tmp_path / "blind"
    shutil.copytree(tiny_render, blind)
    for st in ("A", "B"):
        shutil.rmtree(blind / st / "truth")
    (blind / "scene.toml").unlink()
    without = _strip(estimate_scene(load_observation(blind)))
    assert with_truth == without
    assert main(["estimate", str(blind)]) == 0
    doc = json.loads((blind / "estimates.json").read_text())
    assert doc["format"] == "allsky-estimates/1" and doc["records"]
    assert all(r["status"] in ("ok", "failed") for r in doc["records"])
    assert all(r["reason"] for r in doc["records"] if r["status"] == "failed")


def test_estimate_rejects_non_observation():
    with pytest.raises(InputError, match="SceneObservation"):
        estimate_scene("renders/test_pair")


def test_estimate_pipeline_does_not_import_the_truth_reader():
    import subprocess

    from harness_env import PY, REPO

    code = ("import sys, allsky_core.pipeline.estimate, allsky_core.pipeline.observation; "
            "print('synth.harness.truth' in sys.modules, 'synth.harness.score' in sys.modules)")
    out = subprocess.run([PY, "-c", code], cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]
