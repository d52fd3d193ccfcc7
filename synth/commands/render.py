"""``allsky render SCENE``: render a scene file into a render directory."""

from __future__ import annotations

import pathlib


def run(args) -> int:
    """Render ``args.scene`` to ``args.out`` (default ``renders/<scene name>``)."""
    from synth.render import render_scene  # noqa: PLC0415
    from synth.scene import load_scene  # noqa: PLC0415

    scene = load_scene(args.scene, size=args.size, spp=args.spp, seed=args.seed)
    out = pathlib.Path(args.out) if args.out else pathlib.Path("renders") / scene.name
    stations = args.stations.split(",") if args.stations else None
    path = render_scene(scene, out, stations=stations)
    print(f"allsky render: wrote {path}")
    return 0
