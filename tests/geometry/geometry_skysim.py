"""Analytic sky images for geometry tests (no Mitsuba).

* :func:`plane_field` / :func:`render_plane`: a textured cloud layer on a
  horizontal plane, seen through a :class:`Camera` by intersecting every
  pixel's ray with the plane (the inverse of geo-referencing), with cv2.remap.
* :func:`render_boxes`: axis-aligned box clouds ray-cast exactly (slab
  method), 3x3 supersampled, base darker than the sides.
* :func:`supersample`: the sub-pixel ray loop of such renderers (the mean
  colour over ``ss`` x ``ss`` offsets).
"""

from __future__ import annotations

import warnings

import cv2
import numpy as np

from allsky_core import Camera, Lens, Mount

SKY = np.array([60.0, 120.0, 225.0])


def camera(projection="equidistant", size=256, fov_deg=180.0, heading_deg=0.0):
    lens = Lens.from_fov(projection, fov_deg, size / 2 - 1, size, size)
    return Camera(lens, Mount(heading_deg=heading_deg))


def plane_field(extent_m=12000.0, res_m=10.0, cover=0.45, seed=0, blob_m=500.0):
    """Cloud field on a grid: (mask-like opacity in [0,1], brightness [0-255], grid origin, res)."""
    rng = np.random.default_rng(seed)
    n = int(extent_m / res_m)
    base = cv2.GaussianBlur(rng.normal(size=(n, n)).astype(np.float32), (0, 0), blob_m / res_m)
    base /= base.std()
    thr = np.quantile(base, 1 - cover)
    alpha = np.clip((base - thr) / 0.3, 0, 1)
    detail = sum(
        cv2.GaussianBlur(rng.normal(size=(n, n)).astype(np.float32), (0, 0), s) * w
        for s, w in ((1.5, 1.0), (4.0, 1.5), (12.0, 2.0))
    )
    detail /= detail.std()
    bright = np.clip(200 + 30 * detail, 60, 255).astype(np.float32)
    return {"alpha": alpha.astype(np.float32), "bright": bright, "origin": -extent_m / 2, "res": res_m}


def render_plane(cam: Camera, station_enu, height_m, field, shift_m=(0.0, 0.0)):
    """uint8 RGB image of the cloud layer at ENU height ``height_m``, shifted by ``shift_m``."""
    d, valid = cam.unproject(cam.lens.pixel_grid())
    o = np.asarray(station_enu, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (height_m - o[2]) / d[..., 2]
    ok = valid & (t > 0) & np.isfinite(t)
    e = o[0] + t * d[..., 0] - shift_m[0]
    nn = o[1] + t * d[..., 1] - shift_m[1]
    # grid row 0 = south edge (origin), column 0 = west edge
    mx = ((e - field["origin"]) / field["res"]).astype(np.float32)
    my = ((nn - field["origin"]) / field["res"]).astype(np.float32)
    mx[~ok] = -1e6
    my[~ok] = -1e6
    a = cv2.remap(field["alpha"], mx, my, cv2.INTER_LINEAR, borderValue=0.0)
    b = cv2.remap(field["bright"], mx, my, cv2.INTER_LINEAR, borderValue=0.0)
    img = (1 - a)[..., None] * SKY + a[..., None] * b[..., None] * np.array([1.0, 1.0, 0.98])
    img[~valid] = 0
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def supersample(cam: Camera, ss, shade):
    """uint8 RGB image: the mean of ``shade(d, valid)`` over ``ss`` x ``ss`` sub-pixel ray offsets.

    ``shade`` gets the unit ENU ray directions (H, W, 3) and their validity (H, W) of one offset
    and returns the (H, W, 3) colour [DN].
    """
    off = (np.arange(ss) + 0.5) / ss - 0.5
    acc = np.zeros((cam.lens.height, cam.lens.width, 3))
    grid = cam.lens.pixel_grid()
    for du in off:
        for dv in off:
            acc += shade(*cam.unproject(grid + [du, dv]))
    return np.clip(np.round(acc / ss**2), 0, 255).astype(np.uint8)


def render_boxes(cam: Camera, station_enu, boxes, ss=3):
    """uint8 RGB image of box clouds; ``boxes`` = list of (lo_enu (3,), hi_enu (3,)).

    Faces: base (grey 150), sides (white 235), top (250), plus a brightness
    texture so features exist.
    """
    o = np.asarray(station_enu, float)

    def shade(d, valid):
        col = np.where(valid[..., None], SKY, 0.0)
        best = np.full(valid.shape, np.inf)
        for lo, hi in boxes:
            lo = np.asarray(lo, float) - o
            hi = np.asarray(hi, float) - o
            with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                t1 = lo / d
                t2 = hi / d
                tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
                tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
            hit = valid & (tmax >= tmin) & (tmin > 0) & (tmin < best)
            if not np.any(hit):
                continue
            p = tmin[..., None] * d
            # which face: the axis whose slab entry equals tmin
            ent = np.minimum(t1, t2)
            axis = np.argmax(np.where(np.isfinite(ent), ent, -np.inf), axis=-1)
            shade_ = np.where(axis == 2, np.where(d[..., 2] > 0, 150.0, 250.0), 235.0)
            tex = 12 * np.sin(p[..., 0] / 37.0) * np.sin(p[..., 1] / 29.0 + p[..., 2] / 41.0)
            c = (shade_ + tex)[..., None] * np.ones(3)
            col = np.where(hit[..., None], c, col)
            best = np.where(hit, tmin, best)
        return col

    return supersample(cam, ss, shade)
