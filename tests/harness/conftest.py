import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from harness_env import PY, REPO  # noqa: E402,F401 (re-exported)


@pytest.fixture
def fake_dir(tmp_path):
    from fake_render import make_render_dir

    return make_render_dir(tmp_path / "fake")


@pytest.fixture(scope="session")
def tiny_render(tmp_path_factory):
    """The test_pair scene rendered at 64 px (surface clouds, no noise): a real render directory."""
    from synth.render import render_scene

    out = tmp_path_factory.mktemp("tiny") / "test_pair"
    render_scene("test_pair", out, size=64, progress=False)
    return out
