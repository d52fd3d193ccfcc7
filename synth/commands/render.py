"""``allsky render SCENE``: render a scene file into a render directory."""

from __future__ import annotations

import pathlib


def run(args) -> int:
    """Render ``args.scene`` to ``args.out`` (default ``renders/<scene name>``)."""
    from allsky_core.io import normalize_output_path  # noqa: PLC0415
    from synth.render import render_scene  # noqa: PLC0415
    from synth.scene import load_scene  # noqa: PLC0415

    scene = load_scene(args.scene, size=args.size, spp=args.spp, seed=args.seed)
    out = normalize_output_path(pathlib.Path(args.out) if args.out else pathlib.Path("renders") / scene.name)
    stations = args.stations.split(",") if args.stations is not None else None
    path = render_scene(scene, out, stations=stations, force=bool(getattr(args, "force", False)),
                        scale=getattr(args, "scale", None))
    print(f"allsky render: wrote {path}")
    return 0
