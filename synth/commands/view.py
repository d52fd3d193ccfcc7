"""``allsky view SCENE --out PNG``: a 3-D picture of a scene."""

from __future__ import annotations


def run(args) -> int:
    from synth.view import view_scene  # noqa: PLC0415

    path = view_scene(args.scene, args.out)
    print(f"allsky view: wrote {path}")
    return 0
