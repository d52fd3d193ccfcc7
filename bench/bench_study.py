"""Benchmark of the study engine; prints figures (not a test).

Parts (run one at a time; each stays around two minutes on a 2-core machine):

* ``lens``: the ``lens-comparison`` study, profile ``small`` (4 projections x 3 altitudes,
  128 px, 4 spp), on 2 local Dask workers; copies its report and figures to
  ``renders/studies/lens-comparison-small/``.
* ``thesis``: the ``thesis-reproduction`` study, profile ``small`` (4 projections x 2 methods);
  report to ``renders/studies/thesis-reproduction-small/``.
* ``scaling``: the same 6-case sweep with 1 worker and one thread (the serial baseline), 1 worker
  with every core's Dr.Jit threads (its renders are already parallel) and 2 workers of one thread,
  from scratch: wall time, cost per case, parallel efficiency T1 / (2 T2) against both 1-worker
  runs, peak RSS per worker process, and the CPU seconds of all processes with the load average
  (on a shared machine the wall-time efficiency measures the load as well; the CPU per case does not).
* ``scaling_long``: the same with 24 cases (8 cloud bases), where each worker's fixed start (process,
  imports, Mitsuba and its kernels) weighs less against the cases.
  Last run (idle 2-core machine): 6 cases 20.2 / 20.2 / 14.0 s (serial / 1 worker 2 threads /
  2 workers), efficiency 0.72; 24 cases 74.4 / 68.2 / 37.5 s, efficiency 0.99 against the serial
  run and 0.91 against the 2-thread one (README, speed).
* ``others``: the ``baseline``, ``mounting`` and ``sun-hidden`` studies at their small profiles.
* ``resolution``: the ``resolution`` study, profile ``small`` (128, 256, 512 px x surface, volume).
* ``base_shape``: the ``base_shape`` study, profile ``small`` (base_rounding 1, 0.5, 0 x surface, volume).
* ``old_clouds``: the studies whose clouds are now microphysical volumes (lens-comparison, thesis,
  baseline, mounting: surface clouds before; sun-hidden: bulk volumes) at the profile that renders
  the old clouds (``small_surface`` / ``small_bulk``), reports in ``renders/studies/<study>-<profile>/``
  beside the new ones.

Usage: ``python bench/bench_study.py [--resume] [lens|thesis|scaling|scaling_long|others|resolution|base_shape|old_clouds ...]``
(default: all).
Each study starts from scratch (its work folder ``renders/bench-work/<study>-small`` is removed
first); ``--resume`` keeps them (a finished case made by other code is run again: see the code
fingerprint in :mod:`synth.harness.study`).
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from synth.harness.study import available_cores, load_study, parse_study, run_study  # noqa: E402

KEEP = ("report.md", "summary.csv", "results.csv", "cases.csv")


def _publish(out: Path, dest: Path):
    """Copy the report, tables and figures (not the case renders) to a committed folder."""
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    for name in KEEP:
        if (out / name).exists():
            shutil.copy2(out / name, dest / name)
    if (out / "figures").is_dir():
        shutil.copytree(out / "figures", dest / "figures")


def _case_stats(out: Path) -> dict:
    cases = pd.read_csv(out / "cases.csv")
    t = cases[["render_s", "estimate_s", "score_s"]].sum(axis=1)
    return {"n": len(cases), "median_case_s": float(t.median()), "mean_case_s": float(t.mean()),
            "sum_case_s": float(t.sum()),
            "render_s": float(cases["render_s"].median()), "estimate_s": float(cases["estimate_s"].median()),
            "peak_rss_mb": cases.groupby("pid")["peak_rss_mb"].max().to_dict(),
            "failed": int((cases["status"] != "ok").sum())}


#: The studies whose clouds became microphysical volumes, with the profile that renders the clouds
#: their figures were measured on before (the ``old_clouds`` part; reports beside the new ones).
OLD_CLOUDS = (("lens-comparison", "small_surface"), ("thesis-reproduction", "small_surface"),
              ("baseline", "small_surface"), ("mounting", "small_surface"), ("sun-hidden", "small_bulk"))


def run_builtin(name: str, workers: int = 2, profile: str = "small", resume: bool = False):
    spec = load_study(name, profile=profile)
    # The case renders stay in an ignored folder; only the report is published.
    work = REPO / "renders" / "bench-work" / f"{name}-{profile}"
    if work.exists() and not resume:
        shutil.rmtree(work)
    t0 = time.perf_counter()
    res = run_study(spec, work, workers=workers, progress=False)
    wall = time.perf_counter() - t0
    st = _case_stats(work)
    dest = REPO / "renders" / "studies" / f"{name}-{profile}"
    _publish(work, dest)
    print(f"{name} ({profile}): {res.n_cases} cases on {workers} workers in {wall:.1f} s "
          f"({wall / res.n_cases:.2f} s wall per case); per case in the worker: median {st['median_case_s']:.2f} s "
          f"(render {st['render_s']:.2f} s, estimate {st['estimate_s']:.2f} s); failed cases {st['failed']}; "
          f"peak RSS per worker [MB]: {', '.join(f'{v:.0f}' for v in st['peak_rss_mb'].values())}")
    if res.n_skipped:
        print(f"  ({res.n_skipped} cases were already done in {work}; the timing covers only the rest)")
    print(f"  report: {dest / 'report.md'}")
    return wall, st


SCALING = """
name = "scaling"
scene = "scenes/studies/scenes/pair.toml"
[render]
size = 96
spp = 4
[factors]
projection = ["equidistant", "equisolid", "stereographic"]
cloud_base_m = [1000, 2500]
"""


#: The longer sweep of ``scaling``: the same 3 projections x 8 cloud bases [m].
SCALING_LONG_BASES_M = [800, 1000, 1250, 1500, 1750, 2000, 2250, 2500]


def scaling(long: bool = False):
    import tomllib

    text = SCALING.replace("scenes/studies/scenes/pair.toml", str(REPO / "scenes/studies/scenes/pair.toml"))
    if long:
        text = text.replace("cloud_base_m = [1000, 2500]", f"cloud_base_m = {SCALING_LONG_BASES_M}")
    spec = parse_study(tomllib.loads(text))
    import os
    import resource

    def cpu_s():  # this process and its finished descendants (the Dask nannies and workers) [s]
        a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

    import contextlib

    import synth.harness.study as study_mod

    @contextlib.contextmanager
    def one_core():  # the serial baseline: one worker with one Dr.Jit and one BLAS thread
        old = study_mod.available_cores
        study_mod.available_cores = lambda: 1
        try:
            yield
        finally:
            study_mod.available_cores = old

    # "1s": one worker, one thread (serial); 1: one worker with all cores' Dr.Jit threads (the
    # renders are parallel, the estimate is not); 2: two workers, one thread each
    variants = {"1s": (1, one_core), 1: (1, contextlib.nullcontext), 2: (2, contextlib.nullcontext)}
    walls, stats, cpus, loads = {}, {}, {}, {}
    for key, (w, ctx) in variants.items():
        work = Path(tempfile.mkdtemp(prefix=f"bench-scaling-{key}-"))
        load0 = os.getloadavg()[0]
        c0, t0 = cpu_s(), time.perf_counter()
        with ctx():
            run_study(spec, work / "s", workers=w, progress=False, report=False)
        walls[key] = time.perf_counter() - t0
        cpus[key] = cpu_s() - c0
        loads[key] = (load0, os.getloadavg()[0])
        stats[key] = _case_stats(work / "s")
        shutil.rmtree(work, ignore_errors=True)
    n = spec.n_cases
    print(f"scaling: {n} cases (96 px, 4 spp, 2 stations x 2 frames), {available_cores()} cores")
    labels = {"1s": "1 worker, 1 thread", 1: f"1 worker, {available_cores()} threads", 2: "2 workers, 1 thread each"}
    for key in variants:
        print(f"  {labels[key]}: wall {walls[key]:.1f} s = {walls[key] / n:.2f} s per case (incl. cluster start); "
              f"median case in the worker {stats[key]['median_case_s']:.2f} s (render {stats[key]['render_s']:.2f} s, "
              f"estimate {stats[key]['estimate_s']:.2f} s); CPU {cpus[key]:.1f} s = {cpus[key] / n:.2f} s per case "
              f"(all processes); peak RSS per worker "
              f"[MB]: {', '.join(f'{v:.0f}' for v in stats[key]['peak_rss_mb'].values())}; "
              f"load average {loads[key][0]:.2f} -> {loads[key][1]:.2f}")
    print(f"  parallel efficiency T1 / (2 T2) = {walls[1] / (2 * walls[2]):.2f} against the 1-worker run with "
          f"{available_cores()} threads (speed-up {walls[1] / walls[2]:.2f}x), "
          f"{walls['1s'] / (2 * walls[2]):.2f} against the serial run (speed-up {walls['1s'] / walls[2]:.2f}x)")
    # On a machine shared with other work the wall times measure the load too; the CPU seconds do
    # not: with 2 workers the same cases should cost the same CPU, and then the wall-time
    # efficiency is bounded by the share of the 2 cores the bench got.
    # where the rest goes: the share of the workers' wall time spent inside cases (the rest is the
    # cluster's and each worker's start, the dispatch, and the tail when one worker has finished)
    print(f"  time inside cases: serial {stats['1s']['sum_case_s'] / walls['1s']:.2f} of its wall time, "
          f"2 workers {stats[2]['sum_case_s'] / (2 * walls[2]):.2f} of theirs; median case 2 workers / serial "
          f"{stats[2]['median_case_s'] / stats['1s']['median_case_s']:.2f}")
    print(f"  CPU per case, serial / 2 workers = {cpus['1s'] / cpus[2]:.2f} (1.0: no work added by the second "
          f"worker); CPU use during the 2-worker run {cpus[2] / walls[2]:.2f} of {available_cores()} cores, "
          f"during the serial run {cpus['1s'] / walls['1s']:.2f}")


def main(parts):
    resume = "--resume" in parts
    parts = [p for p in parts if p != "--resume"] or ["lens", "thesis", "scaling", "others", "resolution",
                                                             "base_shape"]
    for p in parts:
        if p == "lens":
            run_builtin("lens-comparison", resume=resume)
        elif p == "thesis":
            run_builtin("thesis-reproduction", resume=resume)
        elif p == "scaling":
            scaling()
        elif p == "scaling_long":
            scaling(long=True)
        elif p == "others":
            run_builtin("baseline", resume=resume)
            run_builtin("mounting", resume=resume)
            run_builtin("sun-hidden", resume=resume)
        elif p == "resolution":
            run_builtin("resolution", resume=resume)
        elif p == "base_shape":
            run_builtin("base_shape", resume=resume)
        elif p == "old_clouds":
            for name, profile in OLD_CLOUDS:
                run_builtin(name, profile=profile, resume=resume)
        else:
            raise SystemExit(f"unknown part {p!r}; expected lens, thesis, scaling, scaling_long, others, resolution, "
                             "base_shape or old_clouds")


if __name__ == "__main__":
    main(sys.argv[1:])
