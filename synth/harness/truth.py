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
        with np.load(path) as z:
            return {k: z[k] for k in z.files}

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
        doc = json.loads(path.read_text())
        if doc.get("format") != TRUTH_FORMAT:
            raise InputError(f"{path}: format must be {TRUTH_FORMAT!r}, got {doc.get('format')!r}")
        obs = json.loads((d / "observation.json").read_text())
        out[str(obs.get("station", d.name))] = StationTruth(str(obs.get("station", d.name)), d / "truth", doc)
    if not out:
        raise MissingTruthError(f"{scene_dir}: no station folders with truth/ found")
    return out
