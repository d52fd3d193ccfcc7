"""Analytic test images for calibration: a supersampled sky through an allsky_core Camera.

Not a renderer: a smooth sky (brighter towards the horizon), a darker ground
below zenith 90 deg, optional occluders (trees, masts) standing on the horizon,
an optional saturated sun disk with symmetric bloom, or a grid of bright
markers on a dark plate; then Poisson-Gaussian sensor noise, sRGB encoding
and 8-bit rounding. Each pixel averages ``ss x ss`` sub-pixel rays, so edges
are anti-aliased like the pixel-area integral of a real sensor.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from allsky_core import Camera, Lens, Mount
from allsky_core.camera import zenith_azimuth_from_enu


def srgb_encode(x):
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def sky_radiance(d_enu, *, sun_dir=None, sun_radius_deg=0.27, obstacles=(), grid=None):
    """Linear RGB radiance (N, 3) of ENU directions (N, 3)."""
    zen, az = zenith_azimuth_from_enu(d_enu)
    zd = np.degrees(zen)
    azd = np.degrees(az)
    out = np.zeros((len(zd), 3))
    sky = zd < 90.0
    t = np.clip(zd / 90.0, 0, 1)
    base = np.array([0.18, 0.30, 0.60])
    out[sky] = base * (0.55 + 0.45 * t[sky, None] ** 2)
    out[~sky] = np.array([0.06, 0.07, 0.04]) * (1 + 0.2 * np.cos(np.radians(azd[~sky] * 3)))[:, None]
    for az0, half_width, elev_top in obstacles:
        dz = (azd - az0 + 180.0) % 360.0 - 180.0
        hit = (np.abs(dz) < half_width) & (zd > 90.0 - elev_top)
        out[hit] = np.array([0.03, 0.05, 0.02])
    if grid is not None:
        heights, spacing, count, radius, plate_half = grid
        up = d_enu[:, 2] > 1e-9
        s = np.where(up, heights / np.where(up, d_enu[:, 2], 1.0), np.nan)
        x = d_enu[:, 0] * s
        y = d_enu[:, 1] * s
        on_plate = up & (np.abs(x) <= plate_half) & (np.abs(y) <= plate_half)
        out[on_plate] = 0.004
        k = (count - 1) / 2.0
        ix = np.clip(np.round(x / spacing), -k, k)
        iy = np.clip(np.round(y / spacing), -k, k)
        dm = np.hypot(x - ix * spacing, y - iy * spacing)
        mk = on_plate & (dm <= radius)
        out[mk] = 0.9
    if sun_dir is not None:
        cosang = d_enu @ np.asarray(sun_dir, float)
        sun = cosang >= math.cos(math.radians(sun_radius_deg))
        out[sun] = 4000.0
    return out


def render(camera: Camera, *, ss=4, seed=0, full_well_e=6000.0, read_noise_e=8.0, exposure=1.2,
           bloom_sigma_px=1.5, **sky):
    """8-bit sRGB image (H, W, 3) of :func:`sky_radiance` through ``camera``."""
    lens = camera.lens
    h, w = lens.height, lens.width
    off = (np.arange(ss) + 0.5) / ss - 0.5
    acc = np.zeros((h, w, 3))
    vv, uu = np.mgrid[0:h, 0:w].astype(float)
    for oy in off:
        for ox in off:
            pix = np.stack([uu + ox, vv + oy], axis=-1).reshape(-1, 2)
            d, valid = camera.unproject(pix)
            rad = np.zeros((len(pix), 3))
            if valid.any():
                rad[valid] = sky_radiance(d[valid], **sky)
            acc += rad.reshape(h, w, 3)
    lin = acc / (ss * ss) * exposure
    # Bloom: charge above full well spreads symmetrically.
    excess = np.clip(lin - 1.0, 0.0, None)
    if excess.any():
        lin = np.minimum(lin, 1.0) + ndimage.gaussian_filter(excess, (bloom_sigma_px, bloom_sigma_px, 0)) * 0.05
    rng = np.random.default_rng(seed)
    e = rng.poisson(np.clip(lin, 0, 4) * full_well_e) + rng.normal(0.0, read_noise_e, lin.shape)
    lin = np.clip(e / full_well_e, 0.0, 1.0)
    out = np.floor(255.0 * srgb_encode(lin) + 0.5).astype(np.uint8)
    return out


def camera(projection="equidistant", fov_deg=180.0, size=256, fill=0.94, cx_off=0.37, cy_off=-0.61,
           heading_deg=0.0, tilt_deg=0.0, tilt_azimuth_deg=0.0, k=()):
    lens = Lens.from_fov(projection, fov_deg, fill * size / 2.0, size, size,
                         (size - 1) / 2.0 + cx_off, (size - 1) / 2.0 + cy_off, k)
    return Camera(lens, Mount(heading_deg, tilt_deg, tilt_azimuth_deg))
