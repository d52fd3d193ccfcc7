"""Fixtures of the reliability suite: one tiny render and private copies of it."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def render_dir(tmp_path_factory) -> Path:
    """test_pair rendered at 32 px, 1 spp, with its estimates (the estimators' input and the scorer's)."""
    from allsky_core.pipeline import estimate_dir
    from synth.render import render_scene

    out = tmp_path_factory.mktemp("rel") / "pair"
    render_scene("test_pair", out, size=32, spp=1, progress=False)
    estimate_dir(out)
    return out


@pytest.fixture
def pair(render_dir, tmp_path) -> Path:
    """A private copy of :func:`render_dir`."""
    d = tmp_path / "pair"
    shutil.copytree(render_dir, d)
    return d
