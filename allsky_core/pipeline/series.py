"""Time series: ``allsky estimate DIR`` on an observation directory holding many frames per station.

A station computer records a frame every minute or so all day; the pipeline of
:func:`~allsky_core.pipeline.estimate.estimate_scene` describes one moment. :func:`estimate_series`
runs it once per **frame time**, in time order:

* frame times are the reference station's frames (the first station by name); every other
  station contributes its frame nearest in time, within ``pair_tolerance_s``;
* each run sees, per station, that frame, plus the station's next frame when the station has a
  measured wind and the next frame is at most :data:`WIND_PAIR_MAX_GAP_S` later (the one-camera
  cloud base tracks clouds between two frames; a wider gap lets them change too much);
* each frame time's estimates document is written atomically to
  ``DIR/estimates/<utc>.json`` (the reference frame's UTC with ``:`` written ``-``, e.g.
  ``2015-10-29T04-58-01.65Z.json``); a rerun skips the frame times whose file exists, so a kill
  loses at most the frame times in flight; ``DIR/estimates/series.json`` indexes them at the end;
* the frame times run in parallel on Dask: a ``distributed`` LocalCluster of ``workers``
  single-threaded processes by default, or an existing scheduler (``scheduler`` address), the
  same code on one machine and on a cluster; ``workers = 0`` runs them in this process;
* per-camera work is reused across the frame times of one worker process: the pixel maps of
  :class:`~allsky_core.camera.Camera` and the view and sun masks of :mod:`allsky_core.geometry`
  are kept per camera value. With a calibration made beforehand (``allsky calibrate DIR``,
  ``<station>/calibration.json``; the default ``calibration = "auto"`` reads it), every frame
  time uses the same cameras and skips the calibration stage; without one each frame time
  calibrates its stations as the single-frame pipeline does.

:func:`is_series` decides when ``allsky estimate`` treats a directory as a series (``docs/formats.md``).
Each frame time's document is exactly the single-frame pipeline's on an observation holding only
those frames (:func:`frame_observation`).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import os
import sys
import time
from pathlib import Path

from allsky_core import parallel
from allsky_core.errors import InputError

#: Folder of the per-frame-time documents inside the observation directory.
SERIES_DIR = "estimates"

#: Index written when the series is complete (or as far as it got).
SERIES_INDEX = "series.json"

#: Format of the index.
SERIES_FORMAT = "allsky-estimate-series/1"

#: Largest gap to the next frame that the one-camera (wind) cloud base still pairs [s].
WIND_PAIR_MAX_GAP_S = 120.0

#: Default tolerance for matching the other stations' frames to a frame time [s].
PAIR_TOLERANCE_S = 10.0


def parse_utc(utc: str) -> float:
    """POSIX seconds of an ISO 8601 UTC string (``Z`` or an offset) [s]."""
    s = str(utc).strip()
    if s.endswith("Z"):
        s = s[:-1] + "+00:00"
    try:
        t = _dt.datetime.fromisoformat(s)
    except ValueError:
        raise InputError(f"utc: {utc!r} is not an ISO 8601 time") from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=_dt.timezone.utc)
    return t.timestamp()


def frame_file_name(utc: str) -> str:
    """``<utc>.json`` with the colons of the time written ``-`` (portable file names)."""
    name = str(utc).strip().replace(":", "-")
    if not name or "/" in name or "\\" in name or name.startswith("."):
        raise InputError(f"utc: {utc!r} cannot name a file")
    return name + ".json"


@dataclasses.dataclass(frozen=True)
class FrameTime:
    """One run of the series: the reference frame's time and, per station, the frame indices to load."""

    index: int
    utc: str
    t_s: float
    frames: dict  # station folder -> tuple of frame indices in its observation.json

    @property
    def file_name(self) -> str:
        return frame_file_name(self.utc)


def station_frame_times(station_dir) -> list:
    """``(utc, seconds)`` of every frame of ``<station>/observation.json`` (reads no image)."""
    path = Path(station_dir) / "observation.json"
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a readable observation ({exc})") from None
    frames = doc.get("frames") if isinstance(doc, dict) else None
    if not isinstance(frames, list) or not frames:
        raise InputError(f"{path}: frames is missing or empty")
    out = []
    for i, fr in enumerate(frames):
        if not isinstance(fr, dict) or "utc" not in fr:
            raise InputError(f"{path}: frames[{i}] needs 'utc'")
        out.append((str(fr["utc"]), parse_utc(fr["utc"])))
    return out


def _has_wind(station_dir) -> bool:
    try:
        doc = json.loads((Path(station_dir) / "observation.json").read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return isinstance(doc, dict) and doc.get("wind") is not None


def plan_series(scene_dir, *, pair_tolerance_s: float = PAIR_TOLERANCE_S,
                wind_gap_s: float = WIND_PAIR_MAX_GAP_S) -> list:
    """The :class:`FrameTime` list of an observation directory, in time order.

    Raises
    ------
    InputError
        Two frame times of the reference station share one UTC (their files would collide).
    """
    from allsky_core.pipeline.observation import NoObservationError, station_dirs  # noqa: PLC0415

    dirs = station_dirs(scene_dir)
    if not dirs:
        raise NoObservationError(f"{scene_dir}: no station observations found; expected <station>/observation.json")
    times = {d.name: station_frame_times(d) for d in dirs}
    wind = {d.name: _has_wind(d) for d in dirs}
    ref = dirs[0].name
    order = {name: sorted(range(len(t)), key=lambda i, t=t: t[i][1]) for name, t in times.items()}
    out, seen = [], set()
    for i in order[ref]:
        utc, t0 = times[ref][i]
        name = frame_file_name(utc)
        if name in seen:
            raise InputError(f"{Path(scene_dir) / ref}: two frames at {utc}; a series needs distinct frame times")
        seen.add(name)
        frames = {}
        for st, tl in times.items():
            if st == ref:
                j = i
            else:
                j = min(range(len(tl)), key=lambda k: abs(tl[k][1] - t0))
                if abs(tl[j][1] - t0) > pair_tolerance_s:
                    continue  # this station has no frame at this time
            sel = [j]
            if wind[st]:
                pos = order[st].index(j)
                if pos + 1 < len(order[st]):
                    nxt = order[st][pos + 1]
                    if 0 < tl[nxt][1] - tl[j][1] <= wind_gap_s:
                        sel.append(nxt)
            frames[st] = tuple(sel)
        out.append(FrameTime(len(out), utc, t0, frames))
    return out


def is_series(scene_dir, *, wind_gap_s: float = WIND_PAIR_MAX_GAP_S) -> bool:
    """Whether ``allsky estimate`` treats the directory as a time series (without ``--series``).

    True when the reference station has three or more frames, or two frames more than
    ``wind_gap_s`` apart (too far for the one-camera wind method, which is what a second frame of
    one moment is for). One frame, or a close pair, is one scene.
    """
    from allsky_core.pipeline.observation import station_dirs  # noqa: PLC0415

    dirs = station_dirs(scene_dir)
    if not dirs:
        return False
    t = sorted(s for _, s in station_frame_times(dirs[0]))
    return len(t) >= 3 or (len(t) == 2 and t[1] - t[0] > wind_gap_s)


def frame_observation(scene_dir, ft: FrameTime):
    """The :class:`~allsky_core.pipeline.observation.SceneObservation` of one frame time (its frames only)."""
    from allsky_core.pipeline.observation import load_observation  # noqa: PLC0415

    return load_observation(scene_dir, frames=ft.frames)


def run_frame_time(task: dict) -> dict:
    """Estimate one frame time and write its document atomically; the unit of work of a worker.

    ``task``: ``scene_dir``, ``frame`` (a :class:`FrameTime` as a dict), ``options`` (dict of
    :class:`~allsky_core.pipeline.context.EstimateOptions`), ``calibration`` (as for
    :func:`~allsky_core.pipeline.estimate.estimate_dir`). Returns a short summary.
    """
    from allsky_core.pipeline.context import EstimateOptions  # noqa: PLC0415
    from allsky_core.pipeline.estimate import calibration_files, estimate_scene  # noqa: PLC0415
    from allsky_core.pipeline.io import atomic_write_json  # noqa: PLC0415

    t0 = time.perf_counter()
    scene_dir = Path(task["scene_dir"])
    ft = FrameTime(**{**task["frame"], "frames": {k: tuple(v) for k, v in task["frame"]["frames"].items()}})
    target = scene_dir / SERIES_DIR / ft.file_name
    if target.is_file():
        return {"utc": ft.utc, "file": str(target), "status": "skipped", "wall_s": 0.0}
    obs = frame_observation(scene_dir, ft)
    files = calibration_files(scene_dir, [s.name for s in obs.stations], task.get("calibration", "auto"))
    from allsky_core.calibration import Calibration  # noqa: PLC0415

    cals = {name: _calibration(path, Calibration) for name, path in files.items()}
    doc = estimate_scene(obs, EstimateOptions.from_dict(task.get("options")), calibrations=cals)
    doc["calibration_files"] = {name: str(path) for name, path in files.items()}
    doc["series"] = {"index": ft.index, "utc": ft.utc, "frames": {k: list(v) for k, v in ft.frames.items()}}
    atomic_write_json(target, doc)
    n_ok = sum(r.get("status") == "ok" for r in doc["records"])
    return {"utc": ft.utc, "file": str(target), "status": "done", "n_ok": n_ok,
            "n_failed": len(doc["records"]) - n_ok, "wall_s": time.perf_counter() - t0, "pid": os.getpid()}


_CAL_CACHE: dict = {}


def _calibration(path, cls):
    """A calibration file read once per worker process (keyed by path, size and mtime)."""
    p = Path(path)
    st = p.stat()
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    cal = _CAL_CACHE.get(key)
    if cal is None:
        cal = _CAL_CACHE[key] = cls.from_json(p)
    return cal


@dataclasses.dataclass(frozen=True)
class SeriesResult:
    """What :func:`estimate_series` did."""

    out_dir: Path
    n_frames: int
    n_skipped: int
    n_done: int
    n_errors: int
    errors: tuple
    wall_s: float
    index_path: Path
    #: time to start the local cluster or connect to the scheduler, part of ``wall_s`` [s]
    start_s: float = 0.0


class _Runner:
    """Where frame times run: this process (workers = 0), a LocalCluster, or an existing scheduler."""

    def __init__(self, workers: int, scheduler: str | None, timeout_s: float = 10.0):
        self.client = self.cluster = None
        if scheduler:
            from distributed import Client  # noqa: PLC0415

            try:
                self.client = Client(scheduler, timeout=f"{timeout_s}s", set_as_default=False)
            except (OSError, TimeoutError) as exc:
                raise InputError(f"--scheduler {scheduler}: no Dask scheduler answers ({exc})") from None
        elif workers > 0:
            from distributed import Client, LocalCluster  # noqa: PLC0415

            # one thread per worker, and one BLAS/OpenMP thread in each, so workers do not compete
            env = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None, env=env, silence_logs=40)
            self.client = Client(self.cluster, set_as_default=False)

    def run(self, tasks: list, on_done):
        if self.client is None:
            for t in tasks:
                try:
                    on_done(t, run_frame_time(t), None)
                except Exception as exc:  # noqa: BLE001 (reported per frame time)
                    on_done(t, None, exc)
            return
        parallel.run_on_client(self.client, run_frame_time, tasks, on_done,
                               key=lambda t: f"frame-{t['frame']['index']}-{t['frame']['utc']}",
                               priority=lambda t: -t["frame"]["index"])

    def close(self):
        parallel.close(self.client, self.cluster)


def done_frame_times(scene_dir, plan: list) -> set:
    """Indices of the frame times whose document is already written."""
    d = Path(scene_dir) / SERIES_DIR
    return {ft.index for ft in plan if (d / ft.file_name).is_file()}


def clean_leftovers(scene_dir) -> int:
    """Remove temporary files a killed run left in ``DIR/estimates`` (never a finished document)."""
    d = Path(scene_dir) / SERIES_DIR
    n = 0
    if d.is_dir():
        for p in d.iterdir():
            if p.is_file() and p.name.startswith(".") and p.name.endswith(".tmp"):
                p.unlink(missing_ok=True)
                n += 1
    return n


def estimate_series(scene_dir, options=None, *, calibration="auto", workers: int = 1, scheduler: str | None = None,
                    progress: bool = True, limit: int | None = None, pair_tolerance_s: float = PAIR_TOLERANCE_S,
                    wind_gap_s: float = WIND_PAIR_MAX_GAP_S) -> SeriesResult:
    """Estimate every frame time of an observation directory (or resume); see the module notes.

    Parameters
    ----------
    scene_dir : path-like
        Observation directory.
    options : EstimateOptions, optional
        As for :func:`~allsky_core.pipeline.estimate.estimate_scene`.
    calibration : ``"auto"``, ``"none"``, path-like or dict
        As for :func:`~allsky_core.pipeline.estimate.estimate_dir`.
    workers : int
        Local Dask worker processes; 0 runs the frame times in this process.
    scheduler : str, optional
        Address of an existing Dask scheduler (``workers`` is then ignored).
    progress : bool
        A progress bar on stderr.
    limit : int, optional
        Run at most this many of the pending frame times (the earliest).
    """
    from allsky_core.pipeline.context import EstimateOptions  # noqa: PLC0415
    from allsky_core.pipeline.io import atomic_write_json  # noqa: PLC0415

    t_start = time.perf_counter()
    scene_dir = Path(scene_dir)
    options = options or EstimateOptions()
    if workers < 0:
        raise InputError(f"--workers: expected 0 or more, got {workers}")
    plan = plan_series(scene_dir, pair_tolerance_s=pair_tolerance_s, wind_gap_s=wind_gap_s)
    clean_leftovers(scene_dir)
    done = done_frame_times(scene_dir, plan)
    pending = [ft for ft in plan if ft.index not in done]
    if limit is not None:
        pending = pending[: max(0, int(limit))]
    cal_arg = calibration if isinstance(calibration, (str, dict)) or calibration is None else str(calibration)
    if isinstance(cal_arg, dict):
        cal_arg = {k: str(v) for k, v in cal_arg.items()}
    opts = dataclasses.asdict(options)
    tasks = [{"scene_dir": str(scene_dir.resolve()), "frame": {**dataclasses.asdict(ft),
                                                             "frames": {k: list(v) for k, v in ft.frames.items()}},
              "options": opts, "calibration": cal_arg} for ft in pending]
    errors, n_done = [], [0]
    bar = None
    if progress and tasks:
        from tqdm import tqdm  # noqa: PLC0415

        bar = tqdm(total=len(plan), initial=len(done), desc="series", unit="frame", file=sys.stderr,
                   dynamic_ncols=True)

    def on_done(task, res, exc):
        if exc is not None:
            msg = f"frame {task['frame']['utc']}: error {type(exc).__name__}: {exc}"
            errors.append((task["frame"]["utc"], f"{type(exc).__name__}: {exc}"))
            (bar.write(msg) if bar else print(msg, file=sys.stderr))
        elif res.get("status") == "done":
            n_done[0] += 1
        if bar:
            bar.set_postfix(errors=len(errors))
            bar.update(1)

    t_runner = time.perf_counter()
    runner = _Runner(workers, scheduler) if tasks else None
    start_s = time.perf_counter() - t_runner
    try:
        if tasks:
            runner.run(tasks, on_done)
    finally:
        if bar:
            bar.close()
        if runner is not None:
            runner.close()
    written = done_frame_times(scene_dir, plan)
    index = {"format": SERIES_FORMAT, "scene_dir": str(scene_dir), "n_frame_times": len(plan),
             "n_done": len(written),
             "frame_times": [{"index": ft.index, "utc": ft.utc, "file": f"{SERIES_DIR}/{ft.file_name}",
                              "frames": {k: list(v) for k, v in ft.frames.items()}, "done": ft.index in written}
                             for ft in plan],
             "errors": [{"utc": u, "error": e} for u, e in errors]}
    index_path = atomic_write_json(scene_dir / SERIES_DIR / SERIES_INDEX, index)
    return SeriesResult(scene_dir, len(plan), len(done), n_done[0], len(errors), tuple(errors),
                        time.perf_counter() - t_start, index_path, start_s)
