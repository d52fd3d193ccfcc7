"""Bad estimates.json, truth.json, truth arrays and bounds.toml: `allsky score` and `allsky regress` exit 2
naming the file and the field, and write nothing."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from rel_helpers import assert_bad_input, run_cli, tree


def _records(edit):
    def f(doc):
        edit(doc["records"][0])
    return f


ESTIMATES = [
    ("truncated", b'{"format": "allsky-estimates/1", "records": [', ["malformed JSON"]),
    ("not-utf8", b'{"format": "allsky-estimates/1", "records": ["\xff"]}', ["UTF-8"]),
    ("empty", b"", ["malformed JSON"]),
    ("format", lambda d: d.update(format="x/1"), ["format", "x/1"]),
    ("records-dict", lambda d: d.update(records={}), ["records"]),
    ("records-missing", lambda d: d.pop("records"), ["records"]),
    ("estimate-string", _records(lambda r: r.update(estimate="high", status="ok")), ["records[0].estimate", "'high'"]),
    ("estimate-list", _records(lambda r: r.update(estimate=[1, 2], status="ok")), ["records[0].estimate"]),
    ("no-estimator", _records(lambda r: r.pop("estimator")), ["records[0].estimator"]),
    ("status-maybe", _records(lambda r: r.update(status="maybe")), ["records[0].status", "maybe"]),
    ("sigma-negative", _records(lambda r: r.update(sigma=-1.0)), ["records[0].sigma"]),
    ("pixel-short", _records(lambda r: r.update(pixel=[1.0])), ["records[0].pixel"]),
    ("frame-negative", _records(lambda r: r.update(frame=-1)), ["records[0].frame"]),
    ("station-number", _records(lambda r: r.update(station=1)), ["records[0].station"]),
]


def _edit_json(path, edit):
    if isinstance(edit, bytes):
        path.write_bytes(edit)
        return
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize("edit, needles", [c[1:] for c in ESTIMATES], ids=[c[0] for c in ESTIMATES])
def test_score_bad_estimates(pair, edit, needles):
    _edit_json(pair / "estimates.json", edit)
    before = tree(pair)
    rc, _, err = run_cli("score", pair)
    assert_bad_input(rc, err, "estimates.json", *needles)
    assert tree(pair) == before  # no score.json


TRUTH = [
    ("truncated", b'{"format": "allsky-truth/1", "camera"', ["truth.json", "malformed JSON"]),
    ("format", lambda d: d.update(format="allsky-truth/0"), ["truth.json", "format"]),
    ("no-camera", lambda d: d.pop("camera"), ["truth.json", "camera"]),
    ("frames-empty", lambda d: d.update(frames=[]), ["truth.json", "frames"]),
    ("cloud-id-string", lambda d: d["frames"][0]["clouds"][0].update(id="a"), ["frames[0].clouds[0].id"]),
    ("sun-missing", lambda d: d["frames"][0].pop("sun"), ["frames[0].sun"]),
    ("position-short", lambda d: d.update(position_enu_m=[0, 0]), ["position_enu_m"]),
    ("lens-width-string", lambda d: d["camera"]["lens"].update(width="32"), ["camera.lens.width"]),
]


@pytest.mark.parametrize("edit, needles", [c[1:] for c in TRUTH], ids=[c[0] for c in TRUTH])
def test_score_bad_truth(pair, edit, needles):
    _edit_json(pair / "A" / "truth" / "truth.json", edit)
    before = tree(pair)
    rc, _, err = run_cli("score", pair)
    assert_bad_input(rc, err, *needles)
    assert tree(pair) == before


@pytest.mark.parametrize("kind", ["truncated", "garbage", "no-cloud-id", "wrong-shape", "directory"])
def test_score_bad_truth_arrays(pair, kind):
    from allsky_core.io import atomic_write_npz

    path = pair / "A" / "truth" / "frame_000.npz"
    if kind == "truncated":
        path.write_bytes(path.read_bytes()[:100])
    elif kind == "garbage":
        path.write_bytes(b"not a zip archive")
    elif kind == "no-cloud-id":
        atomic_write_npz(path, other=np.zeros((32, 32)))
    elif kind == "wrong-shape":
        atomic_write_npz(path, cloud_id=np.zeros((8, 8), np.int16))
    else:
        path.unlink()
        path.mkdir()
    before = tree(pair)
    rc, _, err = run_cli("score", pair)
    assert_bad_input(rc, err, "frame_000.npz")
    assert tree(pair) == before


@pytest.fixture
def reference(render_dir, tmp_path):
    ref = tmp_path / "ref"
    shutil.copytree(render_dir, ref / "pair", ignore=shutil.ignore_patterns("estimates.json"))
    return ref


BOUNDS = [
    ("malformed", "[[bound]\ncase = ", ["bounds.toml", "malformed TOML"]),
    ("not-utf8", b"margin = 1.5 # \xff\n", ["bounds.toml", "UTF-8"]),
    ("max-string", '[[bound]]\ncase = "pair"\nestimator = "e"\nmethod = "m"\nquantity = "q"\n'
                   'statistic = "s"\nmax = "low"\n', ["bound[0].max", "'low'"]),
    ("no-case", '[[bound]]\nestimator = "e"\nmethod = "m"\nquantity = "q"\nstatistic = "s"\n', ["bound[0].case"]),
    ("bound-table", '[bound]\ncase = "pair"\n', ["bound"]),
    ("unknown-key", 'margins = 1.5\n', ["margins", "unknown key"]),
    ("nan", 'margin = nan\n', ["margin"]),
]


@pytest.mark.parametrize("text, needles", [c[1:] for c in BOUNDS], ids=[c[0] for c in BOUNDS])
def test_regress_bad_bounds_fails_before_the_estimators(reference, monkeypatch, text, needles):
    import synth.harness.regress as rg

    def no_work(*a, **k):
        raise AssertionError("the estimators ran before the bounds file was checked")

    monkeypatch.setattr(rg, "_measure_all", no_work)
    p = reference / "bounds.toml"
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    before = tree(reference)
    rc, _, err = run_cli("regress", "--reference", reference)
    assert_bad_input(rc, err, *needles)
    assert tree(reference) == before


def test_regress_missing_bounds(reference):
    rc, _, err = run_cli("regress", "--reference", reference)
    assert_bad_input(rc, err, "bounds.toml", "missing")
