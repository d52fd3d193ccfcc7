"""Study resume by code fingerprint: a finished case made by other code is run again, with a log line."""

import json

import pytest

from synth.harness.factors import StudyError
from synth.harness.study import code_fingerprint, done_fingerprint, load_study, run_study

TINY = """
name = "fp"
scene = "test_pair"
[render]
size = 40
spp = 1
[factors]
cloud_base_m = [1500]
"""


def _marks(out):
    return {p.parent.name: json.loads(p.read_text()) for p in (out / "cases").glob("*/done.json")}


def test_code_fingerprint_follows_the_source(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "sub" / "b.py").write_text("y = 2\n")
    fp = code_fingerprint(("pkg",), tmp_path)
    assert fp == code_fingerprint(("pkg",), tmp_path)
    (pkg / "__pycache__").mkdir()
    (pkg / "__pycache__" / "a.cpython.py").write_text("cache\n")
    assert code_fingerprint(("pkg",), tmp_path) == fp  # caches do not count
    (pkg / "sub" / "b.py").write_text("y = 3\n")
    assert code_fingerprint(("pkg",), tmp_path) != fp
    version, digest = code_fingerprint().split("+")
    assert version and len(digest) == 16
    with pytest.raises(StudyError, match="nope"):
        code_fingerprint(("nope",), tmp_path)


def test_stale_cases_are_run_again(tmp_path, capsys, monkeypatch):
    p = tmp_path / "fp.toml"
    p.write_text(TINY)
    spec = load_study(p)
    out = tmp_path / "out"
    first = run_study(spec, out, workers=0, progress=False, report=False, fingerprint="code-A")
    assert first.n_run == 1 and first.n_stale == 0 and first.fingerprint == "code-A"
    (cid, mark), = _marks(out).items()
    assert mark["fingerprint"] == "code-A" and done_fingerprint(out / "cases" / cid) == "code-A"
    assert json.loads((out / "cases" / cid / "case.json").read_text())["fingerprint"] == "code-A"

    same = run_study(spec, out, workers=0, progress=False, report=False, fingerprint="code-A")
    assert same.n_skipped == 1 and same.n_run == 0 and _marks(out)[cid]["run"] == mark["run"]
    capsys.readouterr()

    kept = run_study(spec, out, workers=0, progress=False, report=False, fingerprint="code-B", rerun_stale=False)
    err = capsys.readouterr().err
    assert kept.n_stale == 1 and kept.n_run == 0 and _marks(out)[cid]["run"] == mark["run"]
    assert f"case {cid}: finished by code code-A, current code is code-B: kept" in err

    new = run_study(spec, out, workers=0, progress=False, report=False, fingerprint="code-B")
    err = capsys.readouterr().err
    assert f"case {cid}: finished by code code-A, current code is code-B: running it again" in err
    assert "1 to run (1 of them finished by other code)" in err
    assert new.n_stale == 1 and new.n_run == 1 and new.n_skipped == 0
    again = _marks(out)[cid]
    assert again["fingerprint"] == "code-B" and again["run"] != mark["run"]
    assert [q.name for q in (out / "cases").iterdir()] == [cid]  # the stale folder is gone, no leftovers

    # a marker from before fingerprints existed counts as stale
    d = out / "cases" / cid / "done.json"
    d.write_text(json.dumps({k: v for k, v in again.items() if k != "fingerprint"}))
    legacy = run_study(spec, out, workers=0, progress=False, report=False, fingerprint="code-B")
    assert legacy.n_stale == 1 and legacy.n_run == 1
    assert "(no fingerprint)" in capsys.readouterr().err
    assert _marks(out)[cid]["fingerprint"] == "code-B"

    monkeypatch.setenv("ALLSKY_STUDY_FINGERPRINT", "code-B")  # a pinned fingerprint reuses the cases
    pinned = run_study(spec, out, workers=0, progress=False, report=False)
    assert pinned.fingerprint == "code-B" and pinned.n_skipped == 1 and pinned.n_run == 0
