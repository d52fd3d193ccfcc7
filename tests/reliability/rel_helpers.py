"""Helpers of the reliability suite: a CLI runner, a file-tree snapshot and the bad-input assertion."""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable


def run_cli(*argv, cwd: Path | None = None):
    """Run ``allsky ARGV`` in this process; returns (exit code, stdout, stderr)."""
    from synth.cli import main

    out, err = io.StringIO(), io.StringIO()
    old = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main([str(a) for a in argv])
    finally:
        os.chdir(old)
    return rc, out.getvalue(), err.getvalue()


def tree(root: Path) -> list:
    """Every path under ``root`` (hidden ones included), relative, sorted."""
    root = Path(root)
    if not root.exists():
        return []
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def assert_bad_input(rc, err, *needles):
    """Exit 2, one line on stderr naming every needle, no traceback."""
    assert rc == 2, f"exit {rc}, stderr: {err}"
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("allsky ")]
    assert lines, err
    msg = lines[-1]
    assert ": error: " in msg, msg
    for n in needles:
        assert n in msg, f"{n!r} not in {msg!r}"


