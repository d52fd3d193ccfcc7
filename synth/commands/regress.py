"""``allsky regress [--reference DIR] [--update-bounds]``: estimators vs committed reference renders."""

from __future__ import annotations

from pathlib import Path

from synth.harness.regress import REFERENCE_DIR, format_result, regress


def run(args) -> int:
    ref = Path(args.reference) if args.reference else REFERENCE_DIR
    res = regress(ref, update=getattr(args, "update_bounds", False))
    print(format_result(res))
    return 0 if res.passed else 1
