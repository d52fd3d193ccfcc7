"""The ``allsky`` command line.

Each verb lives in its own module and exposes ``run(args) -> int``; this file
only declares the arguments and turns errors into a message and a non-zero exit.
"""

from __future__ import annotations

import argparse
import importlib
import sys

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
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="allsky",
        description="Render synthetic skies through all-sky cameras and score estimators against the truth.",
    )
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")

    r = sub.add_parser("render", help="render a scene file to renders/<scene>/")
    r.add_argument("scene", help="scene TOML file, or the name of a built-in scene")
    r.add_argument("--out", help="output directory (default renders/<scene>)")
    r.add_argument("--size", type=int, help="image width and height [px]")
    r.add_argument("--spp", type=int, help="samples per pixel")
    r.add_argument("--seed", type=int, help="render and noise seed")
    r.add_argument("--stations", help="comma-separated station names (default: all)")

    v = sub.add_parser("view", help="draw stations, clouds, sun and view cones in 3-D")
    v.add_argument("scene")
    v.add_argument("--out", required=True, help="PNG file to write")

    d = sub.add_parser("demo", help="render the default scene, estimate, score and report")
    d.add_argument("--out", help="output directory (default renders/default)")
    d.add_argument("--size", type=int, help="image size [px]")
    d.add_argument("--spp", type=int, help="samples per pixel")

    c = sub.add_parser("calibrate", help="calibrate a camera from a grid or sun-track render directory")
    c.add_argument("dir", help="rendered calibration scene directory")
    c.add_argument("--out", help="calibration JSON to write")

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

    ig = sub.add_parser("ingest", help="turn a real campaign's images into an observation directory")
    ig.add_argument("campaign", help="campaign TOML file, or the name of a built-in campaign")
    ig.add_argument("--images", help="folder the stations' folders are relative to (default: the campaign file's)")
    ig.add_argument("--out", required=True, help="observation directory to write")
    ig.add_argument("--copy", action="store_true", help="copy the images into the station folders")
    ig.add_argument("--force", action="store_true", help="replace a previous ingest output in --out")
    ig.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    module = importlib.import_module(_VERBS[args.verb])
    try:
        return int(module.run(args) or 0)
    except AllskyError as exc:
        print(f"allsky {args.verb}: error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, PermissionError, IsADirectoryError) as exc:
        print(f"allsky {args.verb}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"allsky {args.verb}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
