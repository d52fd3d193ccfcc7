"""Time series of the field pipeline: order, resumption, and the single-frame pipeline's estimates."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from allsky_core.errors import InputError
from allsky_core.pipeline import EstimateOptions
from allsky_core.pipeline.estimate import estimate_scene
from allsky_core.pipeline.observation import load_observation
from allsky_core.pipeline.series import (SERIES_DIR, estimate_series, frame_file_name, frame_observation, is_series,
                                         plan_series)

REF = Path(__file__).resolve().parents[2] / "renders" / "reference" / "equisolid-1000"
#: frame times of the fake series: a close pair (the wind method's), then two frames 10 minutes later
TIMES = ["2026-06-21T11:00:00Z", "2026-06-21T11:01:00Z", "2026-06-21T11:10:00Z", "2026-06-21T11:11:00Z"]
#: cheap options: no comparison segmentations
OPTIONS = EstimateOptions(compare_segmentations=())


def _series_dir(tmp_path: Path, times=TIMES, order=None) -> Path:
    """The reference pair's two frames repeated at ``times`` (listed in ``order``), without truth."""
    out = tmp_path / "series"
    for st in ("A", "B"):
        d = out / st
        d.mkdir(parents=True)
        doc = json.loads((REF / st / "observation.json").read_text())
        for f in ("frame_000.png", "frame_001.png"):
            shutil.copy2(REF / st / f, d / f)
        frames = [{"image": f"frame_00{i % 2}.png", "utc": t} for i, t in enumerate(times)]
        doc["frames"] = [frames[i] for i in (order or range(len(frames)))]
        (d / "observation.json").write_text(json.dumps(doc))
    return out


def test_plan_is_in_time_order_and_pairs_the_wind_frame(tmp_path):
    d = _series_dir(tmp_path, order=[2, 0, 3, 1])  # listed out of order in observation.json
    plan = plan_series(d)
    assert [ft.utc for ft in plan] == TIMES
    # file order [2, 0, 3, 1]: time 0 is entry 1, its next frame (60 s later) entry 3; 10 min is too far
    assert plan[0].frames == {"A": (1, 3), "B": (1, 3)}
    assert plan[1].frames == {"A": (3,), "B": (3,)}
    assert plan[2].frames == {"A": (0, 2), "B": (0, 2)}
    assert is_series(d)


def test_is_series_only_for_many_or_distant_frames(tmp_path):
    assert not is_series(_series_dir(tmp_path / "pair", times=TIMES[:2]))  # the wind method's pair
    assert is_series(_series_dir(tmp_path / "far", times=[TIMES[0], TIMES[2]]))
    assert not is_series(REF)


def test_frame_file_name_is_portable():
    assert frame_file_name("2015-10-29T04:58:01.65Z") == "2015-10-29T04-58-01.65Z.json"
    with pytest.raises(InputError):
        frame_file_name("../x")


def test_series_matches_single_frame_pipeline_and_resumes(tmp_path):
    d = _series_dir(tmp_path, times=TIMES[:3])
    # first run stops after one frame time (as a kill would leave it), plus a stale temporary file
    res = estimate_series(d, OPTIONS, workers=0, progress=False, limit=1)
    assert (res.n_frames, res.n_done) == (3, 1)
    first = d / SERIES_DIR / frame_file_name(TIMES[0])
    assert first.is_file()
    mtime = first.stat().st_mtime_ns
    (d / SERIES_DIR / f".{frame_file_name(TIMES[1])}.abc.tmp").write_text("{half")
    res = estimate_series(d, OPTIONS, workers=0, progress=False)
    assert (res.n_skipped, res.n_done, res.n_errors) == (1, 2, 0)
    assert first.stat().st_mtime_ns == mtime  # not redone
    assert not list((d / SERIES_DIR).glob(".*.tmp"))
    index = json.loads((d / SERIES_DIR / "series.json").read_text())
    assert [f["utc"] for f in index["frame_times"]] == TIMES[:3] and all(f["done"] for f in index["frame_times"])
    # each frame time's document is the single-frame pipeline's on those frames
    for ft in plan_series(d):
        doc = json.loads((d / SERIES_DIR / ft.file_name).read_text())
        assert doc["series"]["utc"] == ft.utc
        obs = frame_observation(d, ft)
        assert [f.utc for f in obs.station("A").frames] == [TIMES[i] for i in ft.frames["A"]]
        single = json.loads(json.dumps(estimate_scene(obs, OPTIONS)["records"]))
        assert _strip(doc["records"]) == _strip(single)


def _strip(records):
    return [{k: v for k, v in r.items() if k != "timing_s"} for r in records]


def test_load_observation_subset_reindexes(tmp_path):
    d = _series_dir(tmp_path)
    obs = load_observation(d, frames={"A": (2, 3)})
    assert [s.name for s in obs.stations] == ["A"]
    assert [(f.index, f.utc) for f in obs.stations[0].frames] == [(0, TIMES[2]), (1, TIMES[3])]
    with pytest.raises(InputError):
        load_observation(d, frames={"A": (9,)})
