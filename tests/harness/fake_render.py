"""A render directory made analytically (test double for the renderer, used only in tests).

Flat disc clouds at known base altitudes over a blue sky, seen through an
equidistant camera: the image, observation.json and truth files follow
docs/formats.md, so the loader, the scorer and the study bookkeeping can be
tested without Mitsuba.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from allsky_core.camera import Camera, Mount
from allsky_core.lens import Lens

SITE = (53.33, -9.90, 20.0)
CLOUDS = [  # id, centre east, north [m], base altitude [m], top [m], radius [m]
    (1, 300.0, 200.0, 1220.0, 1800.0, 350.0),
    (2, -600.0, -300.0, 1620.0, 2300.0, 300.0),
]


def _geodetic(e, n, u):
    import pymap3d

    return pymap3d.enu2geodetic(e, n, u, *SITE)


def make_render_dir(root, size=64, stations=(("A", 0.0), ("B", 500.0)), projection="equidistant",
                    heading_deg=0.0, frames=1):
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    (root / "scene.toml").write_text('name = "fake"\n# true clouds would be here\n')
    for name, east in stations:
        d = root / name
        (d / "truth").mkdir(parents=True, exist_ok=True)
        lens = Lens.from_fov(projection, 190.0, size / 2.0, size, size)
        cam = Camera(lens, Mount(heading_deg=heading_deg))
        dirs, valid = cam.unproject(lens.pixel_grid())
        ids = np.where(valid, 0, -2).astype(np.int16)
        alt = np.full((size, size), np.nan, np.float32)
        pos = np.full((size, size, 3), np.nan, np.float32)
        ids[valid & (dirs[..., 2] <= 0)] = -1
        for cid, ce, cn, base, _top, rad in CLOUDS:
            h = base - SITE[2]
            with np.errstate(invalid="ignore", divide="ignore"):
                t = h / dirs[..., 2]
                pe, pn = east + t * dirs[..., 0], t * dirs[..., 1]
                hit = valid & (dirs[..., 2] > 0.05) & ((pe - ce) ** 2 + (pn - cn) ** 2 < rad**2)
            ids[hit] = cid
            alt[hit] = base
            pos[hit] = np.stack([pe[hit], pn[hit], np.full(hit.sum(), h)], -1)
        img = np.zeros((size, size, 3), np.uint8)
        img[ids == 0] = (70, 120, 210)
        img[ids > 0] = (225, 225, 230)
        img[ids == -1] = (60, 70, 50)
        lat, lon, alt0 = _geodetic(east, 0.0, 0.0)
        frame_list = []
        truth_frames = []
        for f in range(frames):
            Image.fromarray(img).save(d / f"frame_{f:03d}.png")
            np.savez_compressed(d / "truth" / f"frame_{f:03d}.npz", cloud_id=ids, altitude_m=alt, position_enu_m=pos)
            utc = f"2026-06-21T11:{f:02d}:00Z"
            frame_list.append({"utc": utc, "image": f"frame_{f:03d}.png", "radiance": f"frame_{f:03d}.exr"})
            inside = valid & (np.degrees(np.arccos(np.clip(dirs[..., 2], -1, 1))) <= 70)
            cf = float((ids[inside] > 0).mean())
            truth_frames.append({
                "utc": utc, "arrays": f"frame_{f:03d}.npz",
                "sun": {"zenith_deg": 35.0, "azimuth_deg": 160.0, "pixel": None},
                "cloud_fraction": {"zenith_mask_deg": 70.0, "pixel_count": cf, "area": cf * 0.9,
                                   "solid_angle": cf * 0.95},
                "clouds": [{"id": cid, "base_altitude_m": base, "top_altitude_m": top,
                            "centre_enu_m": [ce, cn, base - SITE[2]],
                            "centre_latitude_deg": _geodetic(ce, cn, base - SITE[2])[0],
                            "centre_longitude_deg": _geodetic(ce, cn, base - SITE[2])[1],
                            "width_m": 2 * rad, "displacement_m": [0.0, 0.0, 0.0]}
                           for cid, ce, cn, base, top, rad in CLOUDS],
            })
        obs = {"format": "allsky-observation/1", "scene": "fake", "station": name,
               "position": {"latitude_deg": lat, "longitude_deg": lon, "altitude_m": alt0},
               "lens": {"projection": projection, "fov_deg": 190.0, "width": size, "height": size},
               "wind": None, "frames": frame_list,
               "mount": {"heading_deg": 0.0, "heading_sigma_deg": 1.0, "tilt_deg": 0.0, "tilt_azimuth_deg": 0.0,
                         "tilt_sigma_deg": 1.0}}
        (d / "observation.json").write_text(json.dumps(obs))
        (d / "truth" / "truth.json").write_text(json.dumps({
            "format": "allsky-truth/1", "camera": cam.to_dict(), "position_enu_m": [east, 0.0, 0.0],
            "frames": truth_frames}))
    return root


def true_cloud_pixel(root, station, cloud_id):
    ids = np.load(Path(root) / station / "truth" / "frame_000.npz")["cloud_id"]
    v, u = np.argwhere(ids == cloud_id).mean(axis=0)
    return float(u), float(v)
