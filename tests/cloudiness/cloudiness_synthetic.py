"""Drawn sky images with a known cloud mask, through a :class:`allsky_core.Lens`.

The sky colour is a smooth function of the pixel's direction (deep blue at the
zenith, paler towards the horizon, whiter near the sun); clouds are discs in
direction space (angular radius around a centre direction) in white or grey,
with a little shading. Used by the tests and ``bench/bench_cloudiness.py``.
"""

from __future__ import annotations

import math

import numpy as np

from allsky_core import Camera, Lens, Mount
from allsky_core.camera import enu_from_zenith_azimuth

FOV_DEG = {"equidistant": 190.0, "equisolid": 190.0, "orthographic": 180.0, "stereographic": 190.0}


def make_camera(projection="equidistant", size=128, heading_deg=0.0):
    lens = Lens.from_fov(projection, FOV_DEG[projection], 0.48 * size, size, size)
    return Camera(lens, Mount(heading_deg))


def draw_sky(camera, clouds=(), sun=(40.0, 150.0), seed=0, noise_dn=2.0, saturate_sun=True,
             zenith_rgb=(50.0, 125.0, 215.0), horizon_rgb=(150.0, 180.0, 230.0)):
    """Image uint8 (H, W, 3), true cloud mask (H, W) and in-circle mask.

    clouds: iterable of (zenith_deg, azimuth_deg, radius_deg, grey_level_dn).
    sun: (zenith_deg, azimuth_deg) or None.
    """
    rng = np.random.default_rng(seed)
    d, ok = camera.unproject(camera.lens.pixel_grid())
    d = np.where(ok[..., None], d, 0.0)
    cz = np.clip(d[..., 2], 0.0, 1.0)
    horizon_w = (1.0 - cz) ** 2  # 0 at zenith, 1 at horizon
    zen_rgb = np.asarray(zenith_rgb, float)
    hor_rgb = np.asarray(horizon_rgb, float)
    rgb = zen_rgb * (1 - horizon_w[..., None]) + hor_rgb * horizon_w[..., None]
    if sun is not None:
        s = enu_from_zenith_azimuth(math.radians(sun[0]), math.radians(sun[1]))
        ang = np.arccos(np.clip(d @ s, -1, 1))
        glow = np.exp(-ang / math.radians(8.0))[..., None]
        rgb = rgb * (1 - 0.6 * glow) + np.array([255.0, 255.0, 255.0]) * 0.6 * glow
    truth = np.zeros(ok.shape, bool)
    for z, a, r, grey in clouds:
        c = enu_from_zenith_azimuth(math.radians(z), math.radians(a))
        ang = np.arccos(np.clip(d @ c, -1, 1))
        inside = ok & (ang <= math.radians(r))
        shade = 1.0 - 0.15 * (ang / math.radians(r)) ** 2
        col = np.array([grey, grey, grey * 1.04 + 4.0])[None, None, :] * shade[..., None]
        rgb = np.where(inside[..., None], col, rgb)
        truth |= inside
    if sun is not None and saturate_sun:
        core = np.arccos(np.clip(d @ s, -1, 1)) <= math.radians(4.0)
        rgb = np.where(core[..., None], 255.0, rgb)
    rgb = rgb + rng.normal(0.0, noise_dn, rgb.shape)
    rgb = np.where(ok[..., None], rgb, 0.0)
    img = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    return img, truth, ok


PARTLY = ((20.0, 40.0, 12.0, 235.0), (45.0, 250.0, 15.0, 170.0), (55.0, 330.0, 8.0, 200.0))
