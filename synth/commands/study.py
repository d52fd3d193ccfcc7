"""``allsky study STUDY.toml [--workers N] [--scheduler ADDRESS] [--out DIR] [--profile NAME]``."""

from __future__ import annotations

import sys
from pathlib import Path

from synth.harness.study import load_study, run_study


def run(args) -> int:
    from allsky_core.io import normalize_output_path  # noqa: PLC0415
    from allsky_core.validation import check_name  # noqa: PLC0415

    spec = load_study(args.study, profile=getattr(args, "profile", None))
    if spec.profile is not None:
        check_name(spec.profile, "--profile")
    out = normalize_output_path(Path(args.out) if args.out else Path("renders") / "study" / (
        spec.name + (f"-{spec.profile}" if spec.profile else "")))
    res = run_study(spec, out, workers=args.workers, scheduler=args.scheduler,
                    progress=not getattr(args, "no_progress", False))
    print(f"study {spec.name}: {res.n_cases} cases ({res.n_skipped} already done, {res.n_run} run, "
          f"{res.n_failed} failed, {res.n_errors} errors) in {res.wall_s:.1f} s")
    print(f"results: {res.results_csv}")
    if res.report:
        print(f"report: {res.report}")
    for cid, msg in res.errors:
        print(f"  error in case {cid}: {msg}", file=sys.stderr)
    if res.n_errors:
        return 1
    if res.n_failed:
        print(f"allsky study: {res.n_failed} of {res.n_run} case(s) run failed; their reasons are in "
              f"{res.results_csv}", file=sys.stderr)
        return 3  # partial success (synth.cli.EXIT_PARTIAL)
    return 0
