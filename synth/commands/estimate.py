"""``allsky estimate DIR``: the field pipeline on an observation directory; writes ``DIR/estimates.json``."""

from __future__ import annotations

import json
import sys
from collections import Counter

from allsky_core.pipeline import EstimateOptions, estimate_dir


def options_from_args(args) -> EstimateOptions:
    """The pipeline's options from the command line (unset flags keep the defaults)."""
    kw = {"method": args.method, "partner_heading": not args.no_partner_heading}
    if args.segmentation:
        kw["segmentation"] = args.segmentation
    if args.zenith_max is not None:
        kw["zenith_max_deg"] = args.zenith_max
    if getattr(args, "working_resolution", None) is not None:
        kw["working_resolution"] = args.working_resolution
    return EstimateOptions(**kw)


def _progress_bar(enabled: bool):
    """A ``progress(stage, i, n)`` callback drawing a tqdm bar on stderr, or None."""
    if not enabled:
        return None, None
    from tqdm import tqdm  # noqa: PLC0415

    bar = tqdm(total=1, desc="estimate", unit="stage", file=sys.stderr, dynamic_ncols=True, leave=False)

    def progress(stage: str, i: int, n: int) -> None:
        bar.total = n
        bar.n = i
        bar.set_postfix_str(stage)
        bar.refresh()

    return progress, bar


def run_series(args, options) -> int:
    """``allsky estimate DIR --series``: one pipeline run per frame time (:mod:`allsky_core.pipeline.series`)."""
    from allsky_core.pipeline.series import estimate_series  # noqa: PLC0415

    res = estimate_series(args.dir, options, calibration=args.calibration, workers=args.workers,
                          scheduler=args.scheduler, progress=not args.no_progress)
    print(f"{res.out_dir}/estimates: {res.n_frames} frame times, {res.n_skipped} already done, {res.n_done} "
          f"estimated, {res.n_errors} errors in {res.wall_s:.1f} s; index {res.index_path}")
    for utc, err in res.errors:
        print(f"  error at {utc}: {err}")
    return 1 if res.n_errors else 0


def run(args) -> int:
    options = options_from_args(args)
    series = getattr(args, "series", None)
    if series is None:
        from allsky_core.pipeline.series import is_series  # noqa: PLC0415

        series = is_series(args.dir)
    if series:
        return run_series(args, options)
    progress, bar = _progress_bar(not args.no_progress)
    try:
        path = estimate_dir(args.dir, options, calibration=args.calibration, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    doc = json.loads(path.read_text())
    recs = doc["records"]
    status = Counter(r["status"] for r in recs)
    by_est = Counter((r["estimator"], r["method"], r["status"]) for r in recs)
    for (est, method, st), n in sorted(by_est.items()):
        print(f"  {est:<24} {method:<22} {st:<7} {n}")
    for r in recs:
        if r["status"] == "failed":
            print(f"  failed: {r['estimator']}/{r['method']} at {r['station']}: {r['reason']}")
    print(f"{path}: {status.get('ok', 0)} estimates, {status.get('failed', 0)} failed estimators")
    return 0
