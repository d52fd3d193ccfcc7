"""``allsky report DIR``: the field report of an estimated observation directory (no truth read)."""

from __future__ import annotations

from allsky_core.pipeline.report import write_field_report


def run(args) -> int:
    path = write_field_report(args.dir)
    print(f"report: {path}")
    return 0
