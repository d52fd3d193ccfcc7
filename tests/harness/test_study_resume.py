"""Kill-and-resume: a study killed with SIGKILL mid-sweep restarts and finishes every case exactly once."""

import json
import os
import signal
import subprocess
import time

import pandas as pd
import pytest

from harness_env import PY, REPO
from synth.harness.study import expand_cases, load_study

STUDY = """
name = "resume"
scene = "test_pair"
[render]
size = 32
spp = 1
[factors]
projection = ["equidistant", "equisolid", "stereographic"]
cloud_base_m = [1000, 2000]
"""


def _done(out):
    return {p.parent.name: json.loads(p.read_text())["run"] for p in (out / "cases").glob("*/done.json")}


def _kill_group(proc):
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


@pytest.mark.slow
def test_kill_and_resume(tmp_path):
    study = tmp_path / "resume.toml"
    study.write_text(STUDY)
    out = tmp_path / "out"
    cmd = [PY, "-m", "synth.cli", "study", str(study), "--workers", "1", "--out", str(out), "--no-progress"]
    expected = {c.case_id for c in expand_cases(load_study(study))}
    # the fingerprint is pinned: the resume under test is by marker, and the working tree may change meanwhile
    env = {**os.environ, "ALLSKY_STUDY_FINGERPRINT": "resume-test"}
    proc = subprocess.Popen(cmd, cwd=REPO, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            env=env)
    try:
        t0 = time.monotonic()
        while len(_done(out)) < 2:
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.monotonic() - t0 < 180, "no case finished in time"
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGKILL)  # the study process itself, mid-sweep
        proc.wait(timeout=30)
    finally:
        time.sleep(1.0)
        _kill_group(proc)  # and whatever it had started, should any worker outlive it
    before = _done(out)
    assert 2 <= len(before) < len(expected), "the kill must come mid-sweep"

    rerun = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300, start_new_session=True,
                           env=env)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    assert f"{len(before)} already done" in rerun.stderr
    after = _done(out)
    assert set(after) == expected
    assert all(after[k] == v for k, v in before.items()), "finished cases were run again"
    assert {json.loads(p.read_text())["fingerprint"] for p in (out / "cases").glob("*/done.json")} == {"resume-test"}
    leftovers = [p.name for p in (out / "cases").iterdir() if p.name not in expected]
    assert leftovers == []
    cases = pd.read_csv(out / "cases.csv")
    assert sorted(cases["case_id"]) == sorted(expected)  # every case exactly once
    results = pd.read_csv(out / "results.csv")
    assert set(results["case_id"]) == expected
    per_case = results.groupby("case_id").size()
    assert per_case.nunique() >= 1 and (per_case > 0).all()
