"""The 3-D scene picture."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from allsky_core.io import read_image


def test_view_writes_a_picture(tmp_path):
    out = tmp_path / "v.png"
    r = subprocess.run([sys.executable, "-m", "synth.cli", "view", "test_pair", "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    img = read_image(out)
    assert img.shape == (900, 1200, 3)
    # Not blank: the white background, grey clouds and the red station markers are all there.
    assert (img.reshape(-1, 3) == 255).all(axis=1).mean() > 0.05
    red = (img[..., 0] > 180) & (img[..., 1] < 80) & (img[..., 2] < 80)
    assert red.sum() > 10
    assert np.std(img) > 20


def test_view_bad_scene_exit_code(tmp_path):
    r = subprocess.run([sys.executable, "-m", "synth.cli", "view", "no_such_scene", "--out", str(tmp_path / "v.png")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "no built-in scene" in r.stderr
