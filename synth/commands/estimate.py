"""``allsky estimate DIR``: the field pipeline on an observation directory; writes ``DIR/estimates.json``.

Exit status: 0 when every station has estimates and every failed estimator
failed the expected way (nothing to detect, too few points: the record says
why); 3 (partial success) when a station has no successful estimate at all or
an estimator broke with an unexpected error; 2 when no estimator succeeded
(``estimates.json`` is still written, with every reason) or the input is bad.
"""

from __future__ import annotations

import sys
from collections import Counter
from pathlib import Path

from allsky_core.errors import InputError
from allsky_core.pipeline import EstimateOptions, estimate_dir

#: Exit status of a partial success (synth.cli.EXIT_PARTIAL).
EXIT_PARTIAL = 3


def options_from_args(args, defaults: dict | None = None) -> EstimateOptions:
    """The pipeline's options from the command line; unset flags keep ``defaults`` (a campaign's
    ``[estimate]`` table, :func:`allsky_core.campaign.ingest.ingest_estimate_defaults`) or the
    pipeline's defaults."""
    kw = {"method": args.method, "partner_heading": not args.no_partner_heading, **(defaults or {})}
    if getattr(args, "pair_heading", None) is not None:
        kw["pair_heading"] = bool(args.pair_heading)
    if args.segmentation:
        kw["segmentation"] = args.segmentation
    if args.zenith_max is not None:
        kw["zenith_max_deg"] = args.zenith_max
    if getattr(args, "working_resolution", None) is not None:
        kw["working_resolution"] = args.working_resolution
    return EstimateOptions(**kw)


def _progress_bar(enabled: bool):
    """A ``progress(stage, i, n)`` callback drawing a tqdm bar on stderr, or (None, None)."""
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
    from allsky_core.io import clean_leftovers, output_lock, read_json  # noqa: PLC0415
    from allsky_core.pipeline.observation import station_dirs  # noqa: PLC0415

    root = Path(args.dir)
    station_dirs(root)  # a missing folder is named before anything is written
    target = root / "estimates.json"
    from allsky_core.campaign.ingest import ingest_estimate_defaults  # noqa: PLC0415

    options = options_from_args(args, ingest_estimate_defaults(root))
    series = getattr(args, "series", None)
    if series is None:
        from allsky_core.pipeline.series import is_series  # noqa: PLC0415

        series = is_series(args.dir)
    if series:
        return run_series(args, options)
    with output_lock(target):
        clean_leftovers(target)
        progress, bar = _progress_bar(not args.no_progress)
        try:
            path = estimate_dir(root, options, calibration=args.calibration, progress=progress)
        finally:
            if bar is not None:
                bar.close()
    doc = read_json(path)
    recs = doc["records"]
    status = Counter(r["status"] for r in recs)
    by_est = Counter((r["estimator"], r["method"], r["status"]) for r in recs)
    for (est, method, st), n in sorted(by_est.items()):
        print(f"  {est:<24} {method:<22} {st:<7} {n}")
    for r in recs:
        if r["status"] == "failed":
            print(f"  failed: {r['estimator']}/{r['method']} at {r['station']}: {r['reason']}")
    print(f"{path}: {status.get('ok', 0)} estimates, {status.get('failed', 0)} failed estimators")
    failed = [r for r in recs if r["status"] == "failed"]
    if not status.get("ok"):
        first = failed[0]["reason"] if failed else "no estimator produced a record"
        raise InputError(f"{root}: no estimator succeeded ({len(failed)} failed; first: {first}); "
                         f"the reasons are in {path}")
    stations = sorted({s for r in recs for s in str(r["station"]).split("+")})
    without = [s for s in stations if not any(r["status"] == "ok" and s in str(r["station"]).split("+")
                                              for r in recs)]
    crashed = [r for r in failed if not (r.get("diagnostics") or {}).get("expected", True)]
    if without or crashed:
        if without:
            print(f"allsky estimate: partial: no successful estimate for station(s) {', '.join(without)}",
                  file=sys.stderr)
        for r in crashed:
            print(f"allsky estimate: partial: {r['estimator']}/{r['method']} at {r['station']} broke: {r['reason']}",
                  file=sys.stderr)
        return EXIT_PARTIAL
    return 0
