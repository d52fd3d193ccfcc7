"""Atomic writes for the harness's own files (estimates, scores, case records, reports).

Thin layer over :mod:`allsky_core.io` (temporary sibling, fsync, ``os.replace``): a
reader, or a study restarted after a kill, sees either the old file or the
complete new one, never half of one. Unlike :mod:`allsky_core.io` these writers
create the target's folder, and JSON is written in the harness's layout.
"""

from __future__ import annotations

import json
from pathlib import Path

from allsky_core import io as _io


def atomic_write_bytes(path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return _io.atomic_write_bytes(path, data)


def atomic_write_png(path, image) -> Path:
    """A PNG written atomically, creating its folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return _io.atomic_write_png(path, image)


def atomic_write_text(path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path, obj) -> Path:
    from allsky_core.pipeline.records import jsonable  # noqa: PLC0415

    return atomic_write_text(path, json.dumps(jsonable(obj), indent=1, allow_nan=False) + "\n")


def fsync_dir(path) -> None:
    """Flush a directory entry (after a rename) where the platform allows it."""
    _io.fsync_directory(Path(path))
