"""SIGKILL in the middle of a run: the output is either the old one or absent (never half written), and the
next run succeeds and removes what the killed one left (temporaries, backups, locks)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rel_helpers import REPO

pytestmark = pytest.mark.slow


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env["ALLSKY_STUDY_FINGERPRINT"] = "kill-test"
    return env


def _cmd(*argv):
    return [sys.executable, "-m", "synth.cli", *[str(a) for a in argv]]


def kill_when(argv, cwd, ready, timeout_s=60.0) -> bool:
    """Start ``allsky ARGV``; SIGKILL its process group as soon as ``ready()`` holds. True if it was killed."""
    p = subprocess.Popen(_cmd(*argv), cwd=cwd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)
    t0 = time.monotonic()
    try:
        while p.poll() is None and time.monotonic() - t0 < timeout_s:
            if ready():
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
                return True
            time.sleep(0.005)
        return False
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def rerun(argv, cwd):
    return subprocess.run(_cmd(*argv), cwd=cwd, env=_env(), capture_output=True, text=True, timeout=300)


def _hidden(d: Path):
    return sorted(p.name for p in d.iterdir() if p.name.startswith(".") and p.name != ".allsky-output.json")


def test_kill_render(tmp_path):
    out = tmp_path / "o"
    args = ("render", "test_pair", "--size", 32, "--spp", 1, "--out", out)
    killed = kill_when(args, tmp_path, lambda: any(p.name.startswith(".o.tmp-") for p in tmp_path.iterdir()))
    assert killed
    assert not out.exists()  # never a half-written render under the final name
    assert any(p.name.startswith(".o.tmp-") for p in tmp_path.iterdir())  # what the kill left
    r = rerun(args, tmp_path)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]
    assert (out / ".allsky-output.json").is_file() and (out / "B" / "truth" / "truth.json").is_file()


def test_kill_estimate(render_dir, tmp_path):
    import shutil

    d = tmp_path / "pair"
    shutil.copytree(render_dir, d)
    old = (d / "estimates.json").read_bytes()
    killed = kill_when(("estimate", d), tmp_path, lambda: (d / ".estimates.json.lock").exists())
    assert killed
    assert (d / "estimates.json").read_bytes() == old  # the old file, whole
    (d / ".estimates.json.abcd1234.tmp").write_text('{"half')  # a temporary a kill can leave
    r = rerun(("estimate", d), tmp_path)
    assert r.returncode in (0, 3), r.stderr
    json.loads((d / "estimates.json").read_text())
    assert _hidden(d) == []


def test_kill_plan(tmp_path):
    out = tmp_path / "p"
    args = ("plan", "--size", 128, "--grid", 9, "--baseline", 700, "--out", out)
    killed = kill_when(args, tmp_path, lambda: any(p.name.startswith(".p.tmp-") for p in tmp_path.iterdir()))
    assert killed
    assert not out.exists()  # no 0-byte PNGs under their final names
    r = rerun(args, tmp_path)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p"]
    assert all((out / n).stat().st_size > 0 for n in ("plan.json", "plan_map.png", "plan_baseline.png"))


@pytest.fixture(scope="module")
def station_a(tmp_path_factory):
    """test_pair's station A at 96 px, which `allsky calibrate` calibrates (B has the sun hidden)."""
    from synth.render import render_scene

    out = tmp_path_factory.mktemp("cal") / "pair"
    render_scene("test_pair", out, size=96, spp=2, stations=["A"], progress=False)
    return out / "A"


def test_kill_calibrate(station_a, tmp_path):
    import shutil

    a = tmp_path / "A"
    shutil.copytree(station_a, a)
    t0 = time.monotonic()
    killed = kill_when(("calibrate", a), tmp_path, lambda: time.monotonic() - t0 > 1.5)
    cal = a / "calibration.json"
    if cal.exists():  # killed after the rename: the file is whole
        json.loads(cal.read_text())
    (a / ".calibration.json.abcd1234.tmp").write_text("{")  # what a kill during the write leaves
    (a / ".calibration.json.lock").write_text("12345")
    r = rerun(("calibrate", a), tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads(cal.read_text())["method"]
    assert _hidden(a) == [], killed


def test_kill_calibrate_two_stations_all_or_nothing(station_a, tmp_path):
    """Station B fails: neither station's calibration.json is written."""
    import shutil

    d = tmp_path / "pair"
    shutil.copytree(station_a, d / "A")
    shutil.copytree(station_a, d / "B")
    img = d / "B" / "frame_000.png"
    from allsky_core.io import atomic_write_png

    atomic_write_png(img, (0 * __import__("numpy").zeros((96, 96, 3))).astype("uint8"))  # a black frame
    r = rerun(("calibrate", d), tmp_path)
    assert r.returncode == 2 and "no calibration was written" in r.stderr, r.stderr
    assert not (d / "A" / "calibration.json").exists() and not (d / "B" / "calibration.json").exists()


STUDY = """
name = "killed"
scene = "test_pair"
[render]
size = 32
spp = 1
[factors]
cloud_base_m = [1000]
"""


def test_kill_study(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(STUDY)
    out = tmp_path / "out"
    args = ("study", p, "--out", out, "--workers", 0, "--no-progress")
    cases = out / "cases"
    killed = kill_when(args, tmp_path, lambda: cases.is_dir() and any(".tmp-" in q.name for q in cases.iterdir()))
    assert killed
    assert not any((q / "done.json").exists() for q in cases.iterdir())
    r = rerun(args, tmp_path)
    assert r.returncode == 0, r.stderr
    names = [q.name for q in cases.iterdir()]
    assert len(names) == 1 and not names[0].startswith("."), names
    assert (cases / names[0] / "done.json").is_file()
    assert not (out / ".study.lock").exists()
