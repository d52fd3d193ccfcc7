"""Reading the ground truth of a render directory, for scoring only.

Only :mod:`synth.harness.score` (and the regression and study code that call
it) use this module; the estimate pipeline never does.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

import numpy as np

from allsky_core.errors import InputError

from allsky_core.formats import TRUTH_FORMAT  # noqa: F401 (re-exported)


class MissingTruthError(InputError):
    """A render directory has no ``truth/`` folder to score against."""


@dataclasses.dataclass(frozen=True)
class StationTruth:
    """The truth of one station: camera, per-frame sun/clouds/cloud fraction, per-pixel arrays."""

    name: str
    directory: Path
    doc: dict

    @property
    def camera_dict(self) -> dict:
        return self.doc["camera"]

    @functools.cached_property
    def camera(self):
        from allsky_core.camera import Camera  # noqa: PLC0415

        return Camera.from_dict(self.doc["camera"])

    def frame(self, index: int) -> dict:
        frames = self.doc.get("frames") or []
        if not 0 <= index < len(frames):
            raise InputError(f"{self.directory}/truth.json: no frame {index} (has {len(frames)})")
        return frames[index]

    @functools.lru_cache(maxsize=8)
    def arrays(self, index: int) -> dict:
        """The per-pixel arrays of a frame (``cloud_id``, ``altitude_m``, ...)."""
        name = self.frame(index).get("arrays", f"frame_{index:03d}.npz")
        path = self.directory / name
        if not path.is_file():
            raise MissingTruthError(f"{path}: truth arrays missing")
        from allsky_core.io import read_npz  # noqa: PLC0415

        arrays = read_npz(path)
        lens = self.doc["camera"]["lens"]
        shape = (int(lens["height"]), int(lens["width"]))
        if "cloud_id" not in arrays:
            raise InputError(f"{path}: cloud_id: missing; expected the per-pixel truth arrays of docs/formats.md")
        for key, arr in arrays.items():
            if arr.shape[:2] != shape:
                raise InputError(f"{path}: {key}: shape {arr.shape}: expected {shape} (the truth camera's image)")
        return arrays

    def __hash__(self):
        return hash((self.name, str(self.directory)))


def load_truth(scene_dir) -> dict:
    """Truth of every station of a render directory: ``{station: StationTruth}``.

    Raises
    ------
    MissingTruthError
        When a station folder has no ``truth/truth.json``.
    """
    from allsky_core.pipeline.observation import station_dirs  # noqa: PLC0415

    scene_dir = Path(scene_dir)
    dirs = station_dirs(scene_dir)
    out = {}
    for d in dirs:
        path = d / "truth" / "truth.json"
        if not path.is_file():
            raise MissingTruthError(
                f"{path}: missing; scoring needs the render's truth/ folder next to each observation"
            )
        from allsky_core.validation import read_observation_document, read_truth_document  # noqa: PLC0415

        doc = read_truth_document(path)
        obs = read_observation_document(d / "observation.json")
        st = StationTruth(str(obs.get("station", d.name)), d / "truth", doc)
        for i in range(len(doc["frames"])):
            st.arrays(i)  # every truth array checked before anything is scored
        out[st.name] = st
    if not out:
        raise MissingTruthError(f"{scene_dir}: no station folders with truth/ found")
    return out
