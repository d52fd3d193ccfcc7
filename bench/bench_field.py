"""Field-scale speed: per-stage time and peak memory on the real pair, and a day of frames; prints figures.

Parts (``python bench/bench_field.py [render] [render-real] [stages] [fusion] [large] [perframe] [series] [--sizes=4,2,1]
[--frames=N] [--repeat=N] [--perframe-modes=working,full] [--blas=default,1,2] [--series-dir=DIR] [--real-dir=DIR]
[--series-modes=each,inproc,w1,w2,kill] [--series-calibrate=pipeline|cli]``; default ``stages series``):

* ``stages``: the WAHRSIS pair (``/work/shared/real/wahrsis`` or ``$ALLSKY_WAHRSIS``) at 1/4, 1/2 and
  full size (downscaled copies by pixel-area averaging, written as JPEG 95 to a temporary folder).
  Per stage: read and Mertens-fuse the brackets, the pipeline's own read of the med exposures,
  calibrate, mask (pixel maps, view and circumsolar masks), segment, each cloud-base method,
  cloudiness, location, top: wall time and the peak RSS during the stage above the RSS at its
  start (sampled every 2 ms), and its CPU time (all threads; steadier than wall time on a shared
  machine, whose load average is printed), each size in a fresh process. The stages run at the pipeline's
  working resolution (``allsky_core.pipeline.working``: the full-size pair is binned by 3; the
  1/4 and 1/2 copies are not binned).
* ``fusion``: each station's full-size bracket fused in one pass (OpenCV's ``MergeMertens``)
  and in strips (``allsky_core.campaign.brackets.fuse_mertens``'s default for tall images):
  wall and CPU time, peak RSS (fresh processes), and the largest and mean DN difference.
* ``render``: renders the series scene, ``test_pair`` (two stations 500 m apart, three surface
  cumulus) with ``times`` = 52 frames 30 s apart, a 2 m/s wind and the clouds started 1.5 km
  upwind so that they cross the sky, at 256 px and 8 spp (about 1.5 minutes here; real sensor
  sizes would take hours on this CPU), to ``renders/bench-work/series256``.
* ``render-real``: the series at the real sensors' sizes, to ``--real-dir`` (default
  ``renders/bench-work/wahrsis_series``): ``scenes/wahrsis_like_surface.toml`` (the campaign-like
  pair: 5184 x 3456 and 6000 x 4000 sensors, brackets, haze, obstacles, surface cumulus) with 52
  frame times 30 s apart and a 2 m/s wind, its cloud field started 1.5 km upwind; rendered at 1/3
  scale and 4 spp (21 min here; full size would take about 3 hours), every bracket JPEG resampled
  to the sensor's size (bicubic, quality 92, EXIF kept), then ``allsky ingest
  scenes/campaigns/wahrsis.toml`` of those files, as a campaign's own JPEGs would be read, into
  ``<real-dir>/obs``. The estimate works on the full-size pair binned by 3, so it sees about the
  rendered detail; what the series measures is the cost of real sensor sizes, frame after frame.
  Then ``series --series-dir=<real-dir>/obs --series-modes=w1,w2,kill --series-calibrate=cli``
  (calibrations by ``allsky calibrate`` on the first frame time, as for ``perframe``). Last run
  (quiet machine, floor 0.62 s): 1 worker 958 s (3.3 frames/min, 18.4 s a frame), 2 workers 518 s
  (6.0 frames/min), efficiency 0.92; killed after 17 frame times, the rerun skipped them and wrote
  the other 35 in 383 s (README, speed).
* ``series``: that directory (or ``--series-dir=DIR``): ``estimate_series`` in this process with
  each frame time calibrating its stations, then with calibrations made once (each station's first
  frame, written as ``<station>/calibration.json``) in this process and on 1 and 2 local Dask
  workers: frames per minute and the parallel efficiency T1 / (2 T2), with and without the
  cluster start; then a 2-worker run killed with SIGKILL once a third of the frame times are
  written, and a rerun that must skip them and finish the rest.

* ``large``: the pair's brackets resampled (bicubic, JPEG 92, EXIF kept) to :data:`LARGE_SENSOR`,
  9504 x 6336 (61 MP), then ``allsky ingest``, ``calibrate`` and ``estimate`` in their own
  processes: wall and CPU time and peak RSS of each, the working binning and the estimates. Last
  run (idle): ingest 4.8 s / 0.72 GB, calibrate 65 s / 1.89 GB, estimate 14.8 s / 0.76 GB with
  both stations binned by 6 to 1584 x 1056. Before the Mertens tiles for images wider than
  6000 px and the blob areas by ``bincount`` (load 3-4): calibrate 108 s / 3.03 GB. The per-frame
  commands' memory does not grow with the sensor (the working pixel is set by the baseline and
  the cloud heights); ``calibrate``'s grows a little (1.79 GB at 24 MP, its peak in the fusion).
* ``perframe``: the per-frame path from the camera's files, calibration given: ``allsky ingest`` of
  the full-size brackets then ``allsky estimate`` (each station's ``calibration.json`` made once by
  ``allsky calibrate`` on the first ingest and copied into the next), each command in its own
  process, wall and CPU time and peak RSS from ``os.wait4``; with the default working-resolution
  fusion (``fuse_resolution = "working"``: members binned, then fused) and with ``--full-fusion``
  (full-size fusion in strips, binned by the estimate: the path before); ``--repeat=N`` runs each
  N times, alternating. Also the two binned fused frames' DN difference and the cloud fractions,
  scene bases and located clouds of the two estimates. ``--perframe-modes=working`` times the
  default fusion only; ``--blas=1,2`` runs every command with ``OPENBLAS_NUM_THREADS`` 1 and 2
  (``default``: the CLI's own, one thread unless the environment says otherwise), alternating,
  and says whether the estimates' records are identical. Each line gives the load average and the
  per-frame wall time over the floor below, measured first. Last run (``perframe
  --perframe-modes=working --blas=default,2 --repeat=2``, load 8-9, 2 shared cores): ingest
  4.1-5.0 s wall (2.7-3.3 s CPU, 0.63 GB); estimate with one BLAS thread 33.6 / 29.4 s wall
  (22.5 / 19.9 s CPU, 1.02 GB), with two 40.0 / 44.8 s (26.1 / 29.6 s CPU); per frame 38.6 / 33.8 s
  wall, 25.7 / 22.8 s CPU, 24-28 floors (floor 1.4 s); records identical (README, speed).

Everything is also printed as a ratio to a **floor** measured in the same run: reading both
full-size med JPEGs plus one full-size ``cv2.remap`` per station (the least any full-size pass
over the pair costs).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

WAHRSIS = Path(os.environ.get("ALLSKY_WAHRSIS", "/work/shared/real/wahrsis"))
CAMPAIGN = REPO / "scenes" / "campaigns" / "wahrsis.toml"
PY = sys.executable


class PeakRSS:
    """Peak resident set size of this process while the block runs, above its RSS at the start [MB];
    also the block's wall and CPU time (all threads of the process) [s]."""

    def __enter__(self):
        self.start = self.peak = _rss_mb()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()
        self.t0 = time.perf_counter()
        self.c0 = time.process_time()
        return self

    def _run(self):
        while not self._stop.wait(0.002):
            self.peak = max(self.peak, _rss_mb())

    def __exit__(self, *exc):
        self.wall_s = time.perf_counter() - self.t0
        self.cpu_s = time.process_time() - self.c0
        self._stop.set()
        self._t.join()
        self.peak = max(self.peak, _rss_mb())
        self.delta_mb = self.peak - self.start
        return False


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


# -- floor -----------------------------------------------------------------------------------------------------
def floor_s(image_paths) -> float:
    """Read the JPEGs and remap each once at full size (a small rotation about the centre) [s]."""
    import cv2

    from allsky_core.pipeline.observation import read_image_uint8

    t0 = time.perf_counter()
    for p in image_paths:
        img = read_image_uint8(p)
        h, w = img.shape[:2]
        m = cv2.getRotationMatrix2D((w / 2, h / 2), 1.0, 1.0)
        mx, my = _maps(w, h, m)
        cv2.remap(img, mx, my, cv2.INTER_LINEAR)
    return time.perf_counter() - t0


def _maps(w, h, m):
    import numpy as np

    u = np.arange(w, dtype=np.float32)[None, :]
    v = np.arange(h, dtype=np.float32)[:, None]
    mx = (m[0, 0] * u + m[0, 1] * v + m[0, 2]).astype(np.float32)
    my = (m[1, 0] * u + m[1, 1] * v + m[1, 2]).astype(np.float32)
    return mx, my


# -- the pair at a size -----------------------------------------------------------------------------------------
def make_copy(factor: int, root: Path) -> Path:
    """The pair's images downscaled by ``factor`` (pixel-area means, JPEG 95, EXIF kept) under ``root``."""
    import cv2
    from PIL import Image

    if factor == 1:
        return WAHRSIS
    for st in ("wahrsis3", "wahrsis4"):
        (root / st).mkdir(parents=True, exist_ok=True)
        for p in sorted((WAHRSIS / st).glob("*.jpg")):
            with Image.open(p) as im:
                exif = im.info.get("exif")
                arr = im.convert("RGB")
                w, h = arr.size
            import numpy as np

            small = cv2.resize(np.asarray(arr), (w // factor, h // factor), interpolation=cv2.INTER_AREA)
            Image.fromarray(small).save(root / st / p.name, quality=95, **({"exif": exif} if exif else {}))
    return root


def ingest(images: Path, out: Path) -> Path:
    """``allsky ingest`` of the pair with ``fuse = "none"`` (the med exposure is the frame)."""
    camp = out.parent / "wahrsis_none.toml"
    camp.write_text(CAMPAIGN.read_text().replace('fuse = "mertens"', 'fuse = "none"'))
    subprocess.run([PY, "-m", "synth.cli", "ingest", str(camp), "--images", str(images), "--out", str(out)],
                   check=True, cwd=REPO, capture_output=True)
    return out


def stages_in_process(obs_dir: str) -> dict:
    """Every stage of one pipeline run on ``obs_dir`` with its wall time and peak RSS (run in a fresh process)."""
    from allsky_core.campaign.brackets import fuse_mertens
    from allsky_core.geometry._common import segmented_view, view_mask
    from allsky_core.pipeline import working
    from allsky_core.pipeline.calibrate import run_calibration, run_partner_heading
    from allsky_core.pipeline.cloudbase import (run_cloud_base_network, run_cloud_base_one_camera,
                                                run_cloud_base_two_camera)
    from allsky_core.pipeline.cloudtop import run_cloud_top
    from allsky_core.pipeline.context import Context, EstimateOptions
    from allsky_core.pipeline.location import run_location
    from allsky_core.pipeline.masks import FrameMasks
    from allsky_core.pipeline.observation import load_observation
    from allsky_core.pipeline.segment import run_cloudiness, run_segmentation

    out = {}
    obs0 = load_observation(obs_dir)  # warm the imports; the timed read follows
    with PeakRSS() as m:
        for st in obs0.stations:
            members = st.frames[0].load_brackets()
            fuse_mertens([im for im, _ in members])
            del members
    out["read+fuse brackets"] = (m.wall_s, m.delta_mb, m.cpu_s)
    del obs0
    with PeakRSS() as m:
        obs = load_observation(obs_dir)
    out["read frames"] = (m.wall_s, m.delta_mb, m.cpu_s)
    options = EstimateOptions()
    with PeakRSS() as m:
        pos = obs.positions_enu_m()
        scales = working.choose_scales(obs, options.working_resolution, pos)
        wobs, view = working.working_observation(obs, scales)
    out["bin to working resolution"] = (m.wall_s, m.delta_mb, m.cpu_s)
    ctx = Context(obs=wobs, options=options, positions_enu_m=pos)
    steps = [("calibrate", [run_calibration, run_partner_heading]), ("mask", None),
             ("segment", [run_segmentation]), ("cloud base two-camera", [run_cloud_base_two_camera]),
             ("cloud base one-camera", [run_cloud_base_one_camera]), ("cloud base network", [run_cloud_base_network]),
             ("cloudiness", [run_cloudiness]), ("location", [run_location]), ("top", [run_cloud_top])]
    with FrameMasks() as fm:
        ctx.frame_masks = fm
        for name, fns in steps:
            with PeakRSS() as m:
                if fns is None:
                    for st in wobs.stations:
                        cal = ctx.calibrations.get(st.name)
                        if cal is not None:
                            kw = ctx.geo_kw(st)
                            view_mask(cal.camera if hasattr(cal, "camera") else cal, options.zenith_max_deg)
                            segmented_view(cal.camera if hasattr(cal, "camera") else cal, options.zenith_max_deg,
                                           kw["utc"], (st.latitude_deg, st.longitude_deg, st.altitude_m),
                                           options.sun_exclusion_deg)
                else:
                    for fn in fns:
                        fn(ctx)
            out[name] = (m.wall_s, m.delta_mb, m.cpu_s)
    for k, v in ctx.timing_s.items():
        if k.startswith("cloud_base/"):
            out["  " + k] = (v, None, None)
    out["_failed"] = sorted({f"{r['estimator']}/{r['method']}" for r in ctx.records if r["status"] == "failed"})
    out["_scales"] = scales
    out["_shapes"] = {s.name: list(s.image_shape) for s in obs.stations}
    out["_peak_rss_mb"] = _peak_self_mb()
    return out


def _peak_self_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def stages(sizes=(4, 2, 1)):
    tmp = Path(tempfile.mkdtemp(prefix="bench-field-"))
    try:
        meds = [next((WAHRSIS / st).glob("*-med.jpg")) for st in ("wahrsis3", "wahrsis4")]
        fl = min(floor_s(meds) for _ in range(2))
        print(f"floor (read both full-size med JPEGs + one full-size cv2.remap per station): {fl:.2f} s; "
              f"load average {_load()} on {os.cpu_count()} cores (CPU time is the steadier figure under load)")
        results = {}
        for f in sizes:
            images = make_copy(f, tmp / f"img_{f}")
            obs_dir = ingest(images, tmp / f"obs_{f}")
            t0 = time.perf_counter()
            r = subprocess.run([PY, __file__, "_stages", str(obs_dir)], cwd=REPO, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if r.returncode != 0:
                print(r.stderr[-3000:])
                raise SystemExit(f"stages at 1/{f} failed")
            res = json.loads(r.stdout.strip().splitlines()[-1])
            results[f] = res
            size = "full" if f == 1 else f"1/{f}"
            shapes = ", ".join(f"{k} {v[1]}x{v[0]} (binned by {res['_scales'][k]})" for k, v in res["_shapes"].items())
            print(f"\n{size} size: {shapes}; process wall {wall:.1f} s ({wall / fl:.1f} floors), "
                  f"peak RSS {res['_peak_rss_mb']:.0f} MB")
            print(f"  {'stage':<44} {'wall s':>8} {'/floor':>7} {'cpu s':>7} {'peak +MB':>9}")
            total = total_cpu = 0.0
            for k, v in res.items():
                if k.startswith("_"):
                    continue
                t, mb, cpu = v
                if not k.startswith("  ") and k != "read+fuse brackets":
                    total += t
                    total_cpu += cpu
                print(f"  {k:<44} {t:8.2f} {t / fl:7.2f} {'' if cpu is None else f'{cpu:7.2f}'} "
                      f"{'' if mb is None else f'{mb:9.0f}'}")
            print(f"  {'pipeline (read frames .. top)':<44} {total:8.2f} {total / fl:7.2f} {total_cpu:7.2f}")
            print(f"  load average now: {_load()}")
            if res["_failed"]:
                print(f"  failed estimators: {', '.join(res['_failed'])}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


# -- Mertens fusion in one pass and in strips ---------------------------------------------------------------------
def fusion_in_process(station: str, mode: str, out_npy: str) -> dict:
    """Fuse one station's full-size bracket (``mode``: ``one_pass`` or ``strips``); wall, CPU, peak RSS."""
    import numpy as np

    from allsky_core.campaign.brackets import fuse_mertens
    from allsky_core.pipeline.observation import read_image_uint8

    ims = [read_image_uint8(p) for p in sorted((WAHRSIS / station).glob("*.jpg"))]
    before = _peak_self_mb()
    t0, c0 = time.perf_counter(), time.process_time()
    out = fuse_mertens(ims, **({"strip_rows": None} if mode == "one_pass" else {}))
    res = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "rss_before_mb": before,
           "peak_rss_mb": _peak_self_mb(), "shape": list(out.shape)}
    np.save(out_npy, out)
    return res


def fusion():
    """Each station's bracket fused in one pass (OpenCV) and in strips: time, peak RSS, DN difference."""
    import numpy as np

    from allsky_core.campaign.brackets import MERTENS_OVERLAP_ROWS, MERTENS_STRIP_ROWS

    tmp = Path(tempfile.mkdtemp(prefix="bench-fusion-"))
    try:
        print(f"\nMertens fusion of the full-size brackets (3 members), strips of {MERTENS_STRIP_ROWS} rows with "
              f"{MERTENS_OVERLAP_ROWS} rows of overlap; each run in a fresh process; load average {_load()}")
        for st in ("wahrsis3", "wahrsis4"):
            res = {}
            for mode in ("one_pass", "strips"):
                r = subprocess.run([PY, __file__, "_fusion", st, mode, str(tmp / f"{st}_{mode}.npy")], cwd=REPO,
                                   capture_output=True, text=True, check=True)
                res[mode] = json.loads(r.stdout.strip().splitlines()[-1])
            a = np.load(tmp / f"{st}_one_pass.npy").astype(np.int16)
            b = np.load(tmp / f"{st}_strips.npy").astype(np.int16)
            d = np.abs(a - b)
            h, w = res["one_pass"]["shape"][:2]
            for mode, v in res.items():
                print(f"  {st} {w}x{h} {mode:<9}: wall {v['wall_s']:6.1f} s, CPU {v['cpu_s']:6.1f} s, peak RSS "
                      f"{v['peak_rss_mb']:6.0f} MB ({v['rss_before_mb']:.0f} MB with the members read)")
            print(f"  {st} strips - one pass: max {int(d.max())} DN, 99.9th percentile {np.percentile(d, 99.9):.0f} DN, "
                  f"mean {d.mean():.2f} DN, {100 * (d > 2).mean():.1f} % of values differ by more than 2 DN")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# -- a rendered day -------------------------------------------------------------------------------------------
def _calibrate_once(d: Path):
    """Each station's calibration from its first frame, written as <station>/calibration.json."""
    from allsky_core.pipeline.estimate import estimate_scene
    from allsky_core.pipeline.series import frame_observation, plan_series

    ft = plan_series(d)[0]
    art = {}
    estimate_scene(frame_observation(d, ft), artifacts=art)
    for name, cal in art["calibrations"].items():
        if hasattr(cal, "to_json"):
            cal.to_json(d / name / "calibration.json")


def _cpu_s() -> float:
    """CPU time of this process and its waited-for children (the local cluster's workers) [s]."""
    import resource  # noqa: PLC0415

    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def _group_alive(pgid: int) -> int:
    """Processes alive (not zombies) in process group ``pgid``, or spawned by ``multiprocessing`` and
    orphaned (a worker that left the group would show there)."""
    n = 0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmd = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        if fields[0] != "Z" and (int(fields[2]) == pgid or (int(fields[1]) == 1 and b"spawn_main" in cmd)):
            n += 1
    return n


def _calibrate_cli(d: Path):
    """Each station's calibration by ``allsky calibrate`` on the first frame time (a copy of ``d``
    cut to one frame), written as <station>/calibration.json: the field path for ingested frames,
    which calibrates on the full-size brackets."""
    one = d.parent / (d.name + "-first-frame")
    _fresh(d, one)
    _truncate(one, 1)
    subprocess.run([PY, "-m", "synth.cli", "calibrate", str(one)], check=True, cwd=REPO, capture_output=True)
    for st in one.iterdir():
        if (st / "calibration.json").is_file():
            shutil.copy(st / "calibration.json", d / st.name / "calibration.json")
    shutil.rmtree(one, ignore_errors=True)


def _fresh(src: Path, dst: Path) -> Path:
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("truth", "estimates", "estimates.json", "*.exr"))
    return dst


def series(src: Path, frames: int | None, floor: float | None, modes=("each", "inproc", "w1", "w2"),
           calibrate: str = "pipeline"):
    from allsky_core.pipeline.series import SERIES_DIR, estimate_series, plan_series

    tmp = Path(tempfile.mkdtemp(prefix="bench-series-"))
    try:
        d = _fresh(src, tmp / "day")
        if frames is not None:
            _truncate(d, frames)
        if calibrate == "cli":
            _calibrate_cli(d)
        else:
            _calibrate_once(d)
        plan = plan_series(d)
        n = len(plan)
        shape = json.loads((next(p for p in sorted(d.iterdir()) if p.is_dir()) / "observation.json").read_text())["lens"]
        print(f"\nseries: {n} frame times x {len([p for p in d.iterdir() if p.is_dir()])} stations, "
              f"{shape['width']} x {shape['height']} px, calibrations made once")
        walls, runs = {}, {}
        variants = {"each": ("0 workers (this process), calibrating every frame time", 0, "none"),
                    "inproc": ("0 workers (this process)", 0, "auto"), "w1": ("1 worker", 1, "auto"),
                    "w2": ("2 workers", 2, "auto")}
        for label, w, cal in (variants[m] for m in modes if m != "kill"):
            shutil.rmtree(d / SERIES_DIR, ignore_errors=True)
            t0, c0 = time.perf_counter(), _cpu_s()
            res = estimate_series(d, workers=w, progress=False, calibration=cal)
            wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
            assert res.n_done == n and res.n_errors == 0, res
            run = wall - res.start_s
            if cal == "auto":
                walls[w], runs[w] = wall, run
            fl = f", {run / n / floor:.2f} floors per frame" if floor else ""
            print(f"  {label}: {wall:.1f} s wall ({res.start_s:.1f} s cluster start), {60 * n / wall:.1f} frames/min; "
                  f"after the start {60 * n / run:.1f} frames/min, {run / n:.2f} s per frame{fl}; "
                  f"CPU {cpu / n:.2f} s per frame (all processes), load {os.getloadavg()[0]:.1f}")
        if 1 in walls and 2 in walls:
            print(f"  parallel efficiency T1 / (2 T2) = {walls[1] / (2 * walls[2]):.2f} with the cluster start, "
                  f"{runs[1] / (2 * runs[2]):.2f} after it")
        if "kill" not in modes:
            return
        # resumption after SIGKILL
        shutil.rmtree(d / SERIES_DIR, ignore_errors=True)
        code = ("import sys; sys.path.insert(0, %r); from allsky_core.pipeline.series import estimate_series; "
                "estimate_series(%r, workers=2, progress=False)" % (str(REPO), str(d)))
        p = subprocess.Popen([PY, "-c", code], cwd=REPO, start_new_session=True,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        want = max(2, n // 3)
        t0 = time.perf_counter()
        while len(list((d / SERIES_DIR).glob("*Z.json"))) < want and p.poll() is None and time.perf_counter() - t0 < 600:
            time.sleep(0.2)
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        t_kill = time.perf_counter()
        while _group_alive(p.pid) and time.perf_counter() - t_kill < 30:
            time.sleep(0.1)
        left = _group_alive(p.pid)
        print(f"  killed: {left} process(es) of its group alive {time.perf_counter() - t_kill:.1f} s after the kill")
        done = {q.name: q.stat().st_mtime_ns for q in (d / SERIES_DIR).glob("*Z.json")}
        for q in done:  # every finished file is a complete document
            json.loads((d / SERIES_DIR / q).read_text())
        tmp_left = len(list((d / SERIES_DIR).glob(".*.tmp")))
        t0, c0 = time.perf_counter(), _cpu_s()
        res = estimate_series(d, workers=2, progress=False)
        t_rerun, c_rerun = time.perf_counter() - t0, _cpu_s() - c0
        unchanged = all((d / SERIES_DIR / q).stat().st_mtime_ns == m for q, m in done.items())
        print(f"  SIGKILL after {len(done)} of {n} frame times ({tmp_left} temporary file(s) left): rerun skipped "
              f"{res.n_skipped}, estimated {res.n_done}, errors {res.n_errors}, finished files untouched: "
              f"{unchanged}, all {len(list((d / SERIES_DIR).glob('*Z.json')))} written, rerun {t_rerun:.1f} s "
              f"({60 * max(res.n_done, 1) / t_rerun:.1f} frames/min, CPU {c_rerun / max(res.n_done, 1):.2f} s per "
              f"frame, load {os.getloadavg()[0]:.1f})")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def render_series(out: Path, size: int = 256, spp: int = 8, n: int = 52):
    """The series scene (see the module notes), rendered to ``out``."""
    import datetime as dt
    import re

    s = (REPO / "scenes" / "test_pair.toml").read_text()
    times = [(dt.datetime(2026, 6, 21, 11, 0) + dt.timedelta(seconds=30 * i)).strftime("%Y-%m-%dT%H:%M:%SZ")
             for i in range(n)]
    s = s.replace('utc = "2026-06-21T11:00:00Z"', "times = [" + ", ".join(f'"{t}"' for t in times) + "]")
    s = s.replace('name = "test_pair"', 'name = "series_pair"').replace("speed_mps = 8.0", "speed_mps = 2.0")
    # start the clouds 1.5 km upwind (the wind blows from 250 deg): they cross the sky in 26 minutes
    s = re.sub(r"centre_enu_m = \[([-0-9.]+), ([-0-9.]+)\]",
               lambda m: f"centre_enu_m = [{float(m.group(1)) - 1410:.1f}, {float(m.group(2)) - 510:.1f}]", s)
    out.parent.mkdir(parents=True, exist_ok=True)
    scene = out.parent / "series_pair.toml"
    scene.write_text(s)
    t0 = time.perf_counter()
    subprocess.run([PY, "-m", "synth.cli", "render", str(scene), "--size", str(size), "--spp", str(spp),
                    "--out", str(out)], check=True, cwd=REPO)
    print(f"rendered {n} frames x 2 stations at {size} px, {spp} spp in {time.perf_counter() - t0:.0f} s -> {out}")


REAL_SERIES_SCENE = REPO / "scenes" / "wahrsis_like_surface.toml"
REAL_SERIES_SCALE = 1 / 3


def render_real_series(out: Path, spp: int = 4, n: int = 52):
    """The campaign-like series at the real sensors' sizes (module notes), written to ``out``:
    ``out/render`` (the scene rendered at 1/3 scale), ``out/images`` (its bracket JPEGs resampled to
    5184 x 3456 and 6000 x 4000, EXIF kept), ``out/obs`` (``allsky ingest`` of ``out/images`` with the
    real pair's campaign file)."""
    import datetime as dt
    import re
    import tomllib

    from PIL import Image

    s = REAL_SERIES_SCENE.read_text()
    t0 = dt.datetime(2015, 10, 29, 4, 58, 1)
    times = [(t0 + dt.timedelta(seconds=30 * i)).strftime("%Y-%m-%dT%H:%M:%SZ") for i in range(n)]
    s = s.replace('utc = "2015-10-29T04:58:01Z"', "times = [" + ", ".join(f'"{t}"' for t in times) + "]")
    s = s.replace('name = "wahrsis_like_surface"', 'name = "wahrsis_series"')
    # a 2 m/s wind from 250 deg, the field started 1.5 km upwind: the clouds cross the sky in 26 minutes
    s = s.replace("[render]", "[wind]\nspeed_mps = 2.0\ndirection_deg = 250.0\n\n[render]")
    head, tail = s.split("[[clouds]]", 1)
    tail = re.sub(r"centre_enu_m = \[([-0-9.]+), ([-0-9.]+)\]",
                  lambda m: f"centre_enu_m = [{float(m.group(1)) - 1410:.1f}, {float(m.group(2)) - 513:.1f}]", tail, count=1)
    s = head + "[[clouds]]" + tail
    assert "times = [" in s and "[wind]" in s, "the series scene's edits did not apply"
    out.mkdir(parents=True, exist_ok=True)
    scene = out / "wahrsis_series.toml"
    scene.write_text(s)
    render = out / "render"
    t = time.perf_counter()
    subprocess.run([PY, "-m", "synth.cli", "render", str(scene), "--scale", repr(REAL_SERIES_SCALE),
                    "--spp", str(spp), "--out", str(render), "--force"], check=True, cwd=REPO)
    print(f"rendered {n} frames x 2 stations at 1/3 scale, {spp} spp in {time.perf_counter() - t:.0f} s")
    t = time.perf_counter()
    sizes = {st["name"]: (st["camera"]["width"], st["camera"]["height"]) for st in tomllib.loads(s)["stations"]}
    images = out / "images"
    for name, size in sizes.items():
        (images / name).mkdir(parents=True, exist_ok=True)
        for f in sorted((render / name).glob(f"*-{name}-*.jpg")):
            with Image.open(f) as im:
                exif = im.info.get("exif", b"")
                big = im.resize(size, Image.Resampling.BICUBIC)
            big.save(images / name / f.name, quality=92, exif=exif)
    n_files = sum(1 for _ in images.rglob("*.jpg"))
    print(f"resampled {n_files} bracket JPEGs to {sizes} in {time.perf_counter() - t:.0f} s")
    t = time.perf_counter()
    subprocess.run([PY, "-m", "synth.cli", "ingest", str(CAMPAIGN), "--images", str(images),
                    "--out", str(out / "obs")], check=True, cwd=REPO)
    print(f"ingested in {time.perf_counter() - t:.0f} s -> {out / 'obs'}")


def _truncate(d: Path, frames: int):
    for st in d.iterdir():
        f = st / "observation.json"
        if st.is_dir() and f.is_file():
            doc = json.loads(f.read_text())
            doc["frames"] = doc["frames"][:frames]
            f.write_text(json.dumps(doc))


def _timed(cmd, env=None) -> dict:
    """Run a command in a child process: wall and CPU time [s] and peak RSS [MB] (``os.wait4``)."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         env=None if env is None else {**os.environ, **env})
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    err = p.stderr.read().decode(errors="replace")
    p.stderr.close()
    if status != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))}: exit status {status}\n{err[-2000:]}")
    return {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime, "rss_mb": ru.ru_maxrss / 1024.0}


def _estimate_summary(d: Path) -> dict:
    recs = json.loads((d / "estimates.json").read_text())["records"]
    ok = [r for r in recs if r["status"] == "ok"]
    return {
        "cloud_fraction": {r["station"]: round(r["estimate"], 4) for r in ok if r["quantity"] == "cloud_fraction"
                           and r["method"] == "clear_sky_colour"},
        "scene_base_m": {r["method"]: f"{r['estimate']:.0f} +- {r['sigma']:.0f}" for r in ok
                         if r["estimator"] == "cloud_base" and r.get("cloud") == "scene"},
        "located_clouds": {st: sum(1 for r in ok if r["estimator"] == "cloud_location" and r["station"] == st
                                   and r["quantity"] == "cloud_east_m") for st in ("wahrsis3", "wahrsis4")},
    }


#: The largest sensor the ``large`` part resamples the pair to: 61 MP (9504 x 6336, 3:2), the largest
#: full-frame sensors sold for all-sky use [px].
LARGE_SENSOR = (9504, 6336)


def large(size=LARGE_SENSOR):
    """``ingest``, ``calibrate`` and ``estimate`` of the real pair resampled to ``size`` (module notes)."""
    import cv2  # noqa: PLC0415
    import numpy as np  # noqa: PLC0415
    from PIL import Image  # noqa: PLC0415

    cli = [PY, "-m", "synth.cli"]
    with tempfile.TemporaryDirectory(prefix="bench_large_") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        for st in ("wahrsis3", "wahrsis4"):
            (tmp / "images" / st).mkdir(parents=True)
            for f in sorted((WAHRSIS / st).glob("*.jpg")):
                with Image.open(f) as im:
                    exif = im.info.get("exif", b"")
                    arr = np.asarray(im.convert("RGB"))
                big = cv2.resize(arr, size, interpolation=cv2.INTER_CUBIC)
                del arr
                Image.fromarray(big).save(tmp / "images" / st / f.name, quality=92, exif=exif)
                del big
        mp_ = size[0] * size[1] / 1e6
        print(f"\nlarge sensor: both stations' brackets resampled to {size[0]} x {size[1]} ({mp_:.0f} MP) "
              f"in {time.perf_counter() - t0:.0f} s (load {os.getloadavg()[0]:.1f})")
        obs = tmp / "obs"
        steps = [("ingest", ["ingest", str(CAMPAIGN), "--images", str(tmp / "images"), "--out", str(obs),
                             "--no-progress"]),
                 ("calibrate", ["calibrate", str(obs)]),
                 ("estimate", ["estimate", str(obs), "--no-progress", "--single"])]
        for name, args in steps:
            t = _timed(cli + args)
            print(f"  {name:9s} {t['wall_s']:6.1f} s wall, {t['cpu_s']:6.1f} s CPU, peak RSS {t['rss_mb']:6.0f} MB "
                  f"(load {os.getloadavg()[0]:.1f})", flush=True)
        doc = json.loads((obs / "estimates.json").read_text())
        print("  working binning:", {k: v for k, v in (doc.get("working_resolution") or {}).items()})
        print("  estimates:", json.dumps(_estimate_summary(obs)))


def perframe(repeat: int = 1, modes=("working", "full"), blas=(None,)):
    """``ingest`` + ``estimate`` of the full-size pair, working-resolution vs full-size fusion (module notes).

    ``blas``: OPENBLAS_NUM_THREADS of the commands (None: the CLI's default, one thread).
    """
    import numpy as np  # noqa: PLC0415

    from allsky_core.pipeline.observation import read_image_uint8  # noqa: PLC0415
    from allsky_core.pipeline.working import bin_image  # noqa: PLC0415

    cli = [PY, "-m", "synth.cli"]
    print(f"\nper-frame path (load {os.getloadavg()[0]:.1f}): ingest + estimate, calibration given")
    with tempfile.TemporaryDirectory(prefix="bench_perframe_") as tmp:
        tmp = Path(tmp)
        cal = tmp / "cal"
        subprocess.run(cli + ["ingest", str(CAMPAIGN), "--images", str(WAHRSIS), "--out", str(cal), "--no-progress"],
                       check=True, cwd=REPO, capture_output=True)
        t = _timed(cli + ["calibrate", str(cal)])
        print(f"  calibrate (once per camera; fuses binned frames' brackets at full size): "
              f"{t['wall_s']:.1f} s wall, {t['cpu_s']:.1f} s CPU, {t['rss_mb']:.0f} MB")
        meds = [next((WAHRSIS / st).glob("*-med.jpg")) for st in ("wahrsis3", "wahrsis4")]
        floor = min(floor_s(meds) for _ in range(2))
        print(f"  floor (both med JPEGs read, one full-size remap each): {floor:.2f} s")
        rows = []
        for i in range(int(repeat)):
            for nb in blas:
                env = None if nb is None else {"OPENBLAS_NUM_THREADS": str(nb)}
                tag = "" if nb is None else f" blas {nb}"
                for mode in modes:
                    extra = ["--full-fusion"] if mode == "full" else []
                    out = tmp / f"{mode}_{i}_{nb}"
                    ti = _timed(cli + ["ingest", str(CAMPAIGN), "--images", str(WAHRSIS), "--out", str(out),
                                       "--no-progress", *extra], env)
                    for st in ("wahrsis3", "wahrsis4"):
                        shutil.copy(cal / st / "calibration.json", out / st / "calibration.json")
                    te = _timed(cli + ["estimate", str(out), "--no-progress", "--single"], env)
                    rows.append((mode, ti, te))
                    per = ti["wall_s"] + te["wall_s"]
                    print(f"  {mode:8s}{tag} (load {os.getloadavg()[0]:.1f}) ingest {ti['wall_s']:5.1f} s "
                          f"({ti['cpu_s']:5.1f} s CPU, {ti['rss_mb']:5.0f} MB)  estimate {te['wall_s']:5.1f} s "
                          f"({te['cpu_s']:5.1f} s CPU, {te['rss_mb']:5.0f} MB)  per frame {per:5.1f} s wall "
                          f"({ti['cpu_s'] + te['cpu_s']:5.1f} s CPU), {per / floor:4.0f} floors", flush=True)
        first = {m: tmp / f"{m}_0_{blas[0]}" for m in modes}
        for nb in blas[1:]:
            for m in modes:
                same = (json.loads((tmp / f"{m}_0_{nb}" / "estimates.json").read_text())["records"]
                        == json.loads((first[m] / "estimates.json").read_text())["records"])
                print(f"  {m}: records with blas {nb} identical to blas {blas[0] or 'default'}: {same}")
        if set(modes) != {"working", "full"}:
            print(f"  {modes[0]:8s} estimates: {_estimate_summary(first[modes[0]])}")
            return
        for st in ("wahrsis3", "wahrsis4"):
            w = read_image_uint8(next((first["working"] / st).glob("frame_000_*")))
            full = read_image_uint8(next((first["full"] / st).glob("frame_000_*")))
            f = bin_image(full, full.shape[0] // w.shape[0])
            d = np.abs(w.astype(int) - f)
            print(f"  {st}: fuse-binned vs bin-fused {w.shape[1]}x{w.shape[0]}: mean |d| {d.mean():.2f} DN, "
                  f"99th percentile {np.percentile(d, 99):.0f} DN, max {d.max()} DN")
        for mode in ("working", "full"):
            print(f"  {mode:8s} estimates: {_estimate_summary(first[mode])}")


def main(argv):
    if argv[:1] == ["_stages"]:
        print(json.dumps(stages_in_process(argv[1])))
        return
    if argv[:1] == ["_fusion"]:
        print(json.dumps(fusion_in_process(*argv[1:4])))
        return
    parts = [a for a in argv if not a.startswith("--") and "=" not in a]
    opts = dict(a[2:].split("=", 1) for a in argv if a.startswith("--") and "=" in a)
    parts = parts or ["stages", "series"]
    sizes = tuple(int(x) for x in opts.get("sizes", "4,2,1").split(","))
    floor = None
    if "render" in parts:
        render_series(Path(opts.get("series-dir", REPO / "renders" / "bench-work" / "series256")))
    if "render-real" in parts:
        render_real_series(Path(opts.get("real-dir", REPO / "renders" / "bench-work" / "wahrsis_series")))
    if "stages" in parts:
        stages(sizes)
    if "fusion" in parts:
        fusion()
    if "large" in parts:
        large()
    if "perframe" in parts:
        perframe(int(opts.get("repeat", 1)), tuple(opts.get("perframe-modes", "working,full").split(",")),
                 tuple(None if b == "default" else int(b) for b in opts.get("blas", "default").split(",")))
    if "series" in parts:
        meds = [next((WAHRSIS / st).glob("*-med.jpg")) for st in ("wahrsis3", "wahrsis4")]
        floor = min(floor_s(meds) for _ in range(2)) if WAHRSIS.is_dir() else None
        if floor:
            print(f"\nfloor: {floor:.2f} s")
        src = Path(opts.get("series-dir", REPO / "renders" / "bench-work" / "series256"))
        modes = tuple(opts.get("series-modes", "each,inproc,w1,w2,kill").split(","))
        series(src, int(opts["frames"]) if "frames" in opts else None, floor, modes,
               opts.get("series-calibrate", "pipeline"))


if __name__ == "__main__":
    main(sys.argv[1:])
