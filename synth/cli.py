"""The ``allsky`` command line.

Each verb lives in its own module and exposes ``run(args) -> int``; this file
only declares the arguments and turns errors into a message and a non-zero exit.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# `allsky estimate` and `allsky regress` run with one OpenBLAS thread unless the caller sets
# OPENBLAS_NUM_THREADS (read when numpy loads, so before the first import below). The estimate's
# linear algebra is many small products (pixel directions through a 3x3 rotation, 8-column
# normal equations): on this 2-core machine, shared, the second thread's hand-offs cost more
# than it computes. The full-size WAHRSIS estimate took 23.5-25.8 s of CPU with two threads and
# 18.4-21.0 s with one (load 9-10), its records bit-identical; `allsky regress` prints the same
# figures with either (bench/bench_field.py perframe --blas=default,2; README, speed). Other
# verbs, not compared so, keep the library's default. The series' Dask workers already run with
# one thread each (allsky_core.pipeline.series).
_SINGLE_BLAS_VERBS = ("estimate", "regress")
if next((a for a in sys.argv[1:] if not a.startswith("-")), None) in _SINGLE_BLAS_VERBS:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from allsky_core.errors import AllskyError

#: verb -> module that implements ``run(args)``
_VERBS = {
    "render": "synth.commands.render",
    "view": "synth.commands.view",
    "demo": "synth.commands.demo",
    "calibrate": "synth.commands.calibrate",
    "estimate": "synth.commands.estimate",
    "score": "synth.commands.score",
    "study": "synth.commands.study",
    "regress": "synth.commands.regress",
    "plan": "synth.commands.plan",
    "ingest": "synth.commands.ingest",
    "report": "synth.commands.report",
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="allsky",
        description="Render synthetic skies through all-sky cameras and score estimators against the truth.",
    )
    p.add_argument("--debug", action="store_true", help="print the traceback of an error")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="print the traceback of an error")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")
    _add = sub.add_parser

    def add_parser(name, **kw):
        return _add(name, parents=[common], **kw)

    sub.add_parser = add_parser  # type: ignore[method-assign]

    r = sub.add_parser("render", help="render a scene file to renders/<scene>/")
    r.add_argument("scene", help="scene TOML file, or the name of a built-in scene")
    r.add_argument("--out", help="output directory (default renders/<scene>)")
    r.add_argument("--size", type=int, help="image width and height [px]")
    r.add_argument("--scale", type=float,
                   help="scale every station's image by this factor, keeping its aspect ratio (not with --size)")
    r.add_argument("--spp", type=int, help="samples per pixel")
    r.add_argument("--seed", type=int, help="render and noise seed")
    r.add_argument("--stations", help="comma-separated station names (default: all)")
    r.add_argument("--force", action="store_true",
                   help="replace --out even if it is not a previous render (its contents are lost)")

    v = sub.add_parser("view", help="draw stations, clouds, sun and view cones in 3-D")
    v.add_argument("scene")
    v.add_argument("--out", required=True, help="PNG file to write")

    d = sub.add_parser("demo", help="render the default scene, estimate, score and report")
    d.add_argument("--out", help="output directory (default renders/default)")
    d.add_argument("--size", type=int, help="image size [px]")
    d.add_argument("--spp", type=int, help="samples per pixel")
    d.add_argument("--force", action="store_true",
                   help="replace --out even if it is not a previous render (its contents are lost)")

    c = sub.add_parser("calibrate", help="calibrate a camera from a grid or sun-track render directory")
    c.add_argument("dir", help="rendered calibration scene directory")
    c.add_argument("--out", help="calibration JSON to write")
    c.add_argument("--method", choices=("auto", "grid", "sun_track", "thesis"), default="auto",
                   help="auto: sun track or one sky image (never a grid); grid: needs calibration_grid in "
                        "observation.json; sun_track; thesis")
    c.add_argument("--pair-heading", action=argparse.BooleanOptionalAction, default=None,
                   help="join two stations' sun headings with their relative heading from the same clouds, once, "
                        "in the calibrations (default: the campaign's [estimate] pair_heading for an ingest, "
                        "otherwise off)")

    e = sub.add_parser("estimate", help="run every estimator on an observation directory (rendered or ingested)")
    e.add_argument("dir")
    e.add_argument("--method", choices=("auto", "thesis", "level"), default="auto",
                   help="estimator preset (default auto: our calibration and geometry)")
    e.add_argument("--segmentation", help="cloud segmentation of the masks and the cloud fraction "
                                          "(default: the pipeline's, see EstimateOptions)")
    e.add_argument("--calibration", default="auto",
                   help="'auto' (default): each station folder's calibration.json where present; 'none': "
                        "calibrate here; or a calibration.json / a folder of <station>/calibration.json")
    e.add_argument("--zenith-max", type=float, help="horizon cut for cloud fraction and clouds [deg]")
    e.add_argument("--no-partner-heading", action="store_true",
                   help="keep compass headings instead of taking them from a partner station")
    e.add_argument("--pair-heading", action=argparse.BooleanOptionalAction, default=None,
                   help="join two stations' sun headings with their relative heading from the same clouds "
                        "(default: the campaign's [estimate] pair_heading for an ingest, otherwise off)")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    e.add_argument("--working-resolution", default="auto",
                   help="'auto' (default): full-size sensors binned by the factor the lens and baseline allow; "
                        "'full': every pixel; or a binning factor")
    ser = e.add_mutually_exclusive_group()
    ser.add_argument("--series", dest="series", action="store_const", const=True, default=None,
                     help="one pipeline run per frame time, to DIR/estimates/<utc>.json (default: when the "
                          "stations hold 3+ frames, or 2 frames too far apart for the wind method)")
    ser.add_argument("--single", dest="series", action="store_const", const=False,
                     help="one pipeline run on all frames, to DIR/estimates.json")
    e.add_argument("--workers", type=int, default=1, help="series: local Dask worker processes (0: this process)")
    e.add_argument("--scheduler", help="series: address of an existing Dask scheduler (instead of --workers)")

    rp = sub.add_parser("report", help="field report of an estimated directory: masks, cameras, clouds, map")
    rp.add_argument("dir")

    s = sub.add_parser("score", help="score DIR/estimates.json against DIR/*/truth")
    s.add_argument("dir")

    st = sub.add_parser("study", help="run a factorial sweep of render -> estimate -> score")
    st.add_argument("study", help="study TOML file, or the name of a built-in study")
    st.add_argument("--workers", type=int, default=1, help="local Dask workers")
    st.add_argument("--scheduler", help="address of an existing Dask scheduler")
    st.add_argument("--out", help="study output directory")
    st.add_argument("--profile", help="named profile of the study file (e.g. small)")
    st.add_argument("--no-progress", action="store_true", help="no progress bar")

    rg = sub.add_parser("regress", help="re-run estimators on committed reference pairs and check score bounds")
    rg.add_argument("--reference", help="reference directory (default renders/reference)")
    rg.add_argument("--update-bounds", action="store_true",
                    help="re-measure the scores and rewrite bounds.toml (with the stated margin)")

    pl = sub.add_parser("plan", help="predict cloud-base and position uncertainty for a planned deployment")
    pl.add_argument("--projection", default="equidistant")
    pl.add_argument("--fov", type=float, default=190.0, help="field of view [deg]")
    pl.add_argument("--size", type=int, default=1024, help="image size [px]")
    pl.add_argument("--baseline", type=float, help="baseline [m] (default: recommend one)")
    pl.add_argument("--base-min", type=float, default=500.0, help="lowest cloud base [m above ground]")
    pl.add_argument("--base-max", type=float, default=3000.0, help="highest cloud base [m above ground]")
    pl.add_argument("--tilt-sigma", type=float, default=0.5, help="mounting tilt accuracy, 1 sigma [deg]")
    pl.add_argument("--heading-sigma", type=float, default=1.0, help="heading accuracy, 1 sigma [deg]")
    pl.add_argument("--pixel-sigma", type=float, default=0.5, help="matching accuracy, 1 sigma [px]")
    pl.add_argument("--out", default="plan", help="output directory for the map, plot and JSON")
    pl.add_argument("--max-zenith", type=float, default=70.0, help="sky region: zenith angle from the midpoint [deg]")
    pl.add_argument("--grid", type=int, default=41, help="grid points per axis of each map")
    pl.add_argument("--force", action="store_true",
                    help="replace --out even if it is not a previous plan (its contents are lost)")

    ig = sub.add_parser("ingest", help="turn a real campaign's images into an observation directory")
    ig.add_argument("campaign", help="campaign TOML file, or the name of a built-in campaign")
    ig.add_argument("--images", help="folder the stations' folders are relative to (default: the campaign file's)")
    ig.add_argument("--out", required=True, help="observation directory to write")
    ig.add_argument("--copy", action="store_true", help="copy the images into the station folders")
    ig.add_argument("--force", action="store_true", help="replace a previous ingest output in --out")
    ig.add_argument("--full-fusion", action="store_true",
                    help="fuse brackets at full size (default: the campaign's fuse_resolution, 'working': the "
                         "members binned to the estimate's working resolution, then fused)")
    ig.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


#: Exit codes (README "Exit codes").
EXIT_OK = 0
EXIT_INTERNAL = 1  # an internal error (or a failed check: regress bounds, study case errors)
EXIT_BAD_INPUT = 2
EXIT_PARTIAL = 3  # partial success: some estimators (estimate) or cases (study) failed
EXIT_INTERRUPTED = 130


def _one_line(text: str) -> str:
    lines = [ln.strip() for ln in str(text).splitlines() if ln.strip()]
    if not lines:
        return ""
    return lines[0] + (" " + "; ".join(lines[1:]) if len(lines) > 1 else "")


def _os_message(exc: OSError) -> str:
    import errno  # noqa: PLC0415

    what = exc.strerror or str(exc)
    where = exc.filename if exc.filename is not None else ""
    if exc.filename2 is not None:
        where = f"{where} -> {exc.filename2}"
    hint = ""
    if exc.errno == errno.ENOSPC:
        hint = " (the disk is full: free some space and run again)"
    elif exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        hint = " (no permission: choose another --out or fix the permissions)"
    elif exc.errno == errno.EBUSY:
        hint = " (the folder is in use: choose another --out)"
    return f"{where}: {what}{hint}" if where else f"{what}{hint}"


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = bool(getattr(args, "debug", False))
    verb = args.verb
    try:
        module = importlib.import_module(_VERBS[verb])
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        print(f"allsky {verb}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except SystemExit:
        raise
    except BaseException as exc:  # noqa: BLE001 (every failure becomes a message and an exit code)
        if debug:
            import traceback  # noqa: PLC0415

            traceback.print_exc()
        code, msg = _classify(exc)
        print(f"allsky {verb}: error: {_one_line(msg)}", file=sys.stderr)
        return code


def _classify(exc: BaseException) -> tuple[int, str]:
    """(exit code, message) of an exception escaping a verb."""
    import json  # noqa: PLC0415
    import tomllib  # noqa: PLC0415

    if isinstance(exc, AllskyError):
        return EXIT_BAD_INPUT, str(exc)
    if isinstance(exc, MemoryError):
        return EXIT_BAD_INPUT, ("out of memory: the job is too large for this machine "
                                "(use a smaller --size, --spp or --grid)")
    if isinstance(exc, OSError):
        return EXIT_BAD_INPUT, _os_message(exc)
    if isinstance(exc, UnicodeDecodeError):
        return EXIT_BAD_INPUT, f"a file is not UTF-8 text ({exc})"
    if isinstance(exc, (json.JSONDecodeError, tomllib.TOMLDecodeError)):
        return EXIT_BAD_INPUT, f"malformed file ({exc})"
    return EXIT_INTERNAL, (f"internal error {type(exc).__name__}: {exc} -- this is a bug; please report it "
                           "with the command line and the traceback of --debug")


if __name__ == "__main__":
    sys.exit(main())
