"""Volume-cloud optics: scattering orders, render cost, the denoiser, and our sensor against ``volpath``.

Parts (``--part``, all by default):

``convergence``
    One cumulus (base 1200 m, top 1900 m, 800 m wide) 1500 m north of a station, sun at 40 deg zenith
    in the south, one frame through the 190 deg fisheye at ``--size`` px, ``--spp`` samples.
    For bulk optics (the old volumes) and microphysical optics (adiabatic LWC, Mie phase) the
    mean linear radiance (luminance, Rec. 709 weights) of the cloud's base (truth first hit on
    the flat base) and of its side (first hit more than 150 m above the base) against
    ``max_depth``, as a fraction of the deepest one's.
``cost``
    CPU seconds (process time, all of Dr.Jit's threads) of one frame of the default scene's
    station A (six cumulus), old volumes against new, at ``--cost-sizes``; each in its own process.
``denoise``
    Equal-error speed-up of the OIDN denoiser: a converged reference (``--ref-spp``) and renders at
    increasing spp, raw and denoised; the radiance error (relative RMS over the image circle) and
    the cloud-edge shift (truth mask edges against edges of the rendered radiance, thresholded).
``volpath``
    The same rays through our ``allsky_fisheye`` sensor and Mitsuba's own ``perspective`` sensor:
    a 60 deg rectilinear ``allsky`` camera (our plugin's rectilinear projection) and a
    ``perspective`` sensor of the same field of view looking at the same volume cloud; ratio of
    mean radiance and of render time.

Usage: ``python bench/bench_cloud_optics.py [--part convergence,cost,denoise,volpath] [--json OUT] [--plot DIR]``;
``--from-json A.json B.json --plot DIR`` redraws the figures of earlier runs.
Timings on a loaded shared machine are noisy: CPU time is reported, and ratios within one run.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

LUMA = np.array([0.2126, 0.7152, 0.0722])


def one_cloud_scene(optics: str, max_depth: int, size: int, spp: int, micro: dict | None = None) -> dict:
    """The convergence scene: one cumulus north of the station, the sun in the south at 40 deg."""
    render = {"size": size, "spp": spp, "seed": 3, "max_depth": int(max_depth), "representation": "volume"}
    if optics == "microphysical":
        render["cloud_optics"] = "microphysical"
        if micro:
            render["microphysics"] = micro
    return {
        "name": f"optics_{optics}_{max_depth}",
        "site": {"latitude_deg": 53.28, "longitude_deg": -9.06, "altitude_m": 20.0},
        "time": {"utc": "2026-06-21T10:30:00Z", "sun": {"zenith_deg": 40.0, "azimuth_deg": 180.0}},
        "stations": [{"name": "A", "enu_m": [0.0, 0.0, 2.0],
                      "camera": {"projection": "equidistant", "fov_deg": 190.0, "size": size}}],
        "clouds": [{"type": "cumulus", "centre_enu_m": [0.0, 1500.0], "base_altitude_m": 1200.0,
                    "top_altitude_m": 1900.0, "width_m": 800.0, "seed": 1}],
        "render": render,
    }


def _render(scene: dict, out: pathlib.Path):
    from synth.render import render_scene  # noqa: PLC0415

    t = time.process_time()
    render_scene(scene, out, progress=False)
    return time.process_time() - t


def _load(out: pathlib.Path):
    from allsky_core.io import read_exr  # noqa: PLC0415

    rad = np.asarray(read_exr(out / "A" / "frame_000.exr"), float)[..., :3]
    t = np.load(out / "A" / "truth" / "frame_000.npz")
    return rad, t


def base_side_masks(truth, base_z_enu: float, side_above_m: float = 150.0):
    cid = truth["cloud_id"]
    z = truth["position_enu_m"][..., 2]
    cloud = cid > 0
    base = cloud & (np.abs(z - base_z_enu) < 1.0)
    side = cloud & (z > base_z_enu + side_above_m)
    return base, side


def part_convergence(args) -> dict:
    depths = [int(d) for d in args.depths.split(",")]
    out = {}
    base_z = 1200.0 - 20.0
    variants = {"bulk": ("bulk", None), "microphysical": ("microphysical", None),
                "microphysical_truncated": ("microphysical", json.loads(args.micro))}
    for name in args.variants.split(","):
        optics, micro = variants[name]
        rows = []
        for md in depths:
            with tempfile.TemporaryDirectory() as td:
                rd = pathlib.Path(td) / "r"
                cpu = _render(one_cloud_scene(optics, md, args.size, args.spp, micro), rd)
                rad, t = _load(rd)
            b, s = base_side_masks(t, base_z)
            lum = rad @ LUMA
            rows.append({"max_depth": md, "cpu_s": round(cpu, 2), "base": float(lum[b].mean()),
                         "side": float(lum[s].mean()), "base_px": int(b.sum()), "side_px": int(s.sum())})
            print(f"{name:24s} max_depth {md:4d}: base {rows[-1]['base']:.4f} side {rows[-1]['side']:.4f} "
                  f"({rows[-1]['base_px']}/{rows[-1]['side_px']} px) cpu {cpu:.1f} s", flush=True)
        ref = rows[-1]
        for r in rows:
            r["base_rel"] = r["base"] / ref["base"]
            r["side_rel"] = r["side"] / ref["side"]
        out[name] = rows
    return out


COST_CHILD = r"""
import json, sys, time, tempfile, pathlib
from synth.backend import init_mitsuba
init_mitsuba()
from synth.render import render_scene
from synth.scene import load_scene
cfg = json.loads(sys.argv[1])
d = load_scene("default").model_dump(mode="json")
d["stations"] = d["stations"][:1]
d["render"].update(cfg["render"])
out = pathlib.Path(tempfile.mkdtemp()) / "r"
t = time.process_time(); w = time.perf_counter()
render_scene(load_scene(d), out, size=cfg["size"], progress=False)
print(json.dumps({"cpu_s": time.process_time() - t, "wall_s": time.perf_counter() - w}))
"""


def part_cost(args) -> dict:
    rows = []
    configs = [
        ("old volumes (bulk, similarity g 0.5, max_depth 64)", {"spp": args.cost_spp, "max_depth": 64}),
        (f"new volumes (microphysical {args.micro}, max_depth {args.micro_depth})",
         {"spp": args.cost_spp, "max_depth": args.micro_depth, "cloud_optics": "microphysical",
          "microphysics": json.loads(args.micro)}),
    ]
    for size in [int(s) for s in args.cost_sizes.split(",")]:
        for label, render in configs:
            p = subprocess.run([sys.executable, "-c", COST_CHILD, json.dumps({"size": size, "render": render})],
                               capture_output=True, text=True, cwd=ROOT)
            if p.returncode != 0:
                raise SystemExit(f"cost {label} {size}: failed\n{p.stderr[-2000:]}")
            r = json.loads(p.stdout.strip().splitlines()[-1])
            rows.append({"label": label, "size": size, "spp": args.cost_spp, **r})
            print(f"{size:5d} px {args.cost_spp} spp  {label:60s} cpu {r['cpu_s']:7.1f} s  wall {r['wall_s']:7.1f} s",
                  flush=True)
    # the denoiser's own cost per frame (OIDN, CPU), added to a new volume's frame for "denoised"
    from synth.denoise import denoise_radiance  # noqa: PLC0415

    for size in [int(s) for s in args.cost_sizes.split(",")]:
        img = np.random.default_rng(0).gamma(2.0, 0.05, (size, size, 3)).astype(np.float32)
        denoise_radiance(img)
        t = time.process_time()
        denoise_radiance(img)
        rows.append({"label": "OIDN denoiser alone", "size": size, "cpu_s": time.process_time() - t})
        print(f"{size:5d} px  OIDN denoiser alone: cpu {rows[-1]['cpu_s']:.2f} s", flush=True)
    return {"rows": rows}


def _built(scene_dict: dict, extra_sensors: dict | None = None, spp: int = 16):
    """Mitsuba scene of a scene dict's first frame with station A's sensor (and extra sensors)."""
    from synth.render import build_cloud_geometry, build_mitsuba_scene, resolve_clouds, volume_grids  # noqa: PLC0415
    from synth.scene import load_scene  # noqa: PLC0415
    from synth.sensor import sensor_dict  # noqa: PLC0415

    sc = load_scene(scene_dict)
    clouds = resolve_clouds(sc)
    geoms = build_cloud_geometry(sc, clouds)
    st = sc.stations[0]
    cam, pos = sc.camera(st), sc.station_enu_m(st)
    sensors = {"sensor_A": sensor_dict(cam, pos, spp=spp)}
    sensors.update(extra_sensors or {})
    b = build_mitsuba_scene(sc, sc.frames_utc[0], geoms, clouds, sensors, volume_grids(sc, geoms, clouds))
    return sc, cam, pos, b


def _render_direct(built, sensor_id: str, spp: int, seed: int = 0):
    from synth.backend import init_mitsuba  # noqa: PLC0415

    mi = init_mitsuba()
    sensor = {x.id(): x for x in built.scene.sensors()}[sensor_id]
    t = time.process_time()
    img = np.array(mi.render(built.scene, sensor=sensor, spp=int(spp), seed=int(seed)), float)[..., :3]
    return img, time.process_time() - t


def _region_and_truth(sc, cam, pos, built, max_zenith_deg=80.0, sun_exclude_px=4):
    from synth import truth as _truth  # noqa: PLC0415
    from synth.render import cast_truth  # noqa: PLC0415

    t = cast_truth(built, cam, pos)
    cid = t["cloud_id"]
    dirs, valid = _truth.pixel_rays(cam)
    region = valid & (dirs[..., 2] > np.cos(np.radians(max_zenith_deg))) & (cid >= 0)
    pix = _truth.sun_pixel(cam, sc.sun_direction_enu(sc.frames_utc[0]))
    if pix is not None:
        yy, xx = np.mgrid[: cid.shape[0], : cid.shape[1]]
        region &= np.hypot(xx - pix[0], yy - pix[1]) > sun_exclude_px
    return cid, region


def _cloud_mask(rad, cloud, region):
    rb = rad[..., 0] / np.maximum(rad[..., 2], 1e-9)
    thr = 0.5 * (np.median(rb[region & ~cloud]) + np.median(rb[region & cloud]))
    return (rb > thr) & region


def _edge_distance(mask, cloud, region, band_px: int = 6):
    """Mean distance [px] from the outline of ``mask`` to the outline of ``cloud``, within ``band_px`` of
    the cloud (away from it the sky's own whitish parts, near the sun and the horizon, are not edges of it)."""
    from scipy import ndimage  # noqa: PLC0415

    edge = cloud ^ ndimage.binary_erosion(cloud)
    dist = ndimage.distance_transform_edt(~edge)
    near = ndimage.binary_dilation(cloud, iterations=band_px) & ndimage.binary_erosion(region)
    b = (mask ^ ndimage.binary_erosion(mask)) & near
    return float(dist[b].mean())


def part_denoise(args) -> dict:
    from synth.denoise import denoise_radiance  # noqa: PLC0415

    d = one_cloud_scene("microphysical", args.micro_depth_denoise, args.denoise_size, 1, json.loads(args.micro))
    sc, cam, pos, b = _built(d)
    cid, region = _region_and_truth(sc, cam, pos, b, max_zenith_deg=65.0)
    cloud = (cid > 0) & region
    # two independent references: their mean is the reference, their difference its own noise,
    # which is taken out of each error (err^2 - var_ref)
    r1, t_ref = _render_direct(b, "sensor_A", args.ref_spp, seed=99)
    r2, _ = _render_direct(b, "sensor_A", args.ref_spp, seed=98)
    ref = 0.5 * (r1 + r2)
    norm = float(np.mean(ref[region] ** 2))
    var_ref = float(np.mean((r1 - r2)[region] ** 2)) / 4.0
    print(f"reference 2 x {args.ref_spp} spp: cpu {2 * t_ref:.1f} s; its own rel rms noise {np.sqrt(var_ref / norm):.4f}",
          flush=True)
    m_ref = _cloud_mask(ref, cloud, region)
    from scipy import ndimage  # noqa: PLC0415

    near_cloud = ndimage.binary_dilation(cloud, iterations=6)
    rows = []
    for spp in [int(x) for x in args.denoise_spp.split(",")]:
        raw, t = _render_direct(b, "sensor_A", spp, seed=spp)
        t0 = time.process_time()
        den = denoise_radiance(raw.astype(np.float32))
        t_dn = time.process_time() - t0
        for kind, img, cost in (("raw", raw, t), ("denoised", den, t + t_dn)):
            err = float(np.sqrt(max(np.mean((img - ref)[region] ** 2) - var_ref, 0.0) / norm))
            m = _cloud_mask(img, cloud, region)
            rows.append({"kind": kind, "spp": spp, "cpu_s": cost, "rel_rms_error": err,
                         "edge_px": _edge_distance(m, cloud, region),
                         "edge_vs_reference_px": _edge_distance(m & near_cloud, m_ref & near_cloud, region),
                         "area_vs_reference": float(m.sum() / max(m_ref.sum(), 1))})
            print(f"{kind:9s} {spp:5d} spp: rel rms {err:.4f} edge {rows[-1]['edge_px']:.3f} px "
                  f"(vs reference's {rows[-1]['edge_vs_reference_px']:.3f} px) "
                  f"area/ref {rows[-1]['area_vs_reference']:.3f} cpu {cost:.2f} s", flush=True)
    # equal-error speed-up: raw error follows e = a spp^-1/2 (fit on the raw rows); the raw spp
    # that reaches a denoised row's error, times the raw cost per sample, over the denoised cost
    raw_rows = [r for r in rows if r["kind"] == "raw"]
    a = float(np.exp(np.mean([np.log(r["rel_rms_error"]) + 0.5 * np.log(r["spp"]) for r in raw_rows])))
    per_spp = float(np.median([r["cpu_s"] / r["spp"] for r in raw_rows]))
    for r in rows:
        if r["kind"] == "denoised":
            spp_eq = (a / r["rel_rms_error"]) ** 2
            r["raw_spp_for_equal_error"] = spp_eq
            r["equal_error_speedup"] = spp_eq * per_spp / r["cpu_s"]
            print(f"denoised {r['spp']} spp = raw {spp_eq:.0f} spp: speed-up {r['equal_error_speedup']:.1f}x", flush=True)
    return {"reference_spp": 2 * args.ref_spp, "reference_rel_noise": float(np.sqrt(var_ref / norm)),
            "microphysics": json.loads(args.micro), "reference_edge_px": _edge_distance(m_ref, cloud, region),
            "size": args.denoise_size, "rows": rows, "raw_fit_a": a, "raw_cpu_s_per_spp": per_spp}


def part_volpath(args) -> dict:
    """Our ``allsky_fisheye`` (rectilinear) against Mitsuba's ``perspective`` on the same rays."""
    from synth.backend import init_mitsuba  # noqa: PLC0415
    from synth.sensor import to_world_matrix  # noqa: PLC0415

    mi = init_mitsuba()
    size = args.volpath_size
    rows = {}
    for optics in ("bulk", "microphysical"):
        d = one_cloud_scene(optics, 64, size, args.volpath_spp, json.loads(args.micro))
        d["clouds"][0]["centre_enu_m"] = [0.0, 200.0]
        d["stations"][0]["camera"] = {"projection": "rectilinear", "fov_deg": 60.0, "size": size}
        d["sky"] = {"sun_scale": 0.0}  # the sub-pixel sun is not part of the comparison
        from synth.scene import load_scene  # noqa: PLC0415

        sc = load_scene(d)
        cam, pos = sc.camera(sc.stations[0]), sc.station_enu_m(sc.stations[0])
        m = np.asarray(to_world_matrix(cam, pos), float) @ np.diag([-1.0, -1.0, 1.0, 1.0])
        persp = {"sensor_P": {"type": "perspective", "fov": 60.0, "fov_axis": "x",
                              "to_world": mi.ScalarTransform4f(m.tolist()),
                              "film": {"type": "hdrfilm", "width": size, "height": size, "pixel_format": "rgb",
                                       "rfilter": {"type": "box"}},
                              "sampler": {"type": "independent", "sample_count": args.volpath_spp}}}
        sc, cam, pos, b = _built(d, persp, spp=args.volpath_spp)
        ours, t_o = _render_direct(b, "sensor_A", args.volpath_spp, seed=1)
        theirs, t_p = _render_direct(b, "sensor_P", args.volpath_spp, seed=2)
        ours, t_o = _render_direct(b, "sensor_A", args.volpath_spp, seed=1)  # the second run: kernels compiled
        theirs, t_p = _render_direct(b, "sensor_P", args.volpath_spp, seed=2)
        yy, xx = np.mgrid[:size, :size]
        circle = np.hypot(xx - (size - 1) / 2, yy - (size - 1) / 2) < size / 2 - 1
        lo, lp = ours @ LUMA, theirs @ LUMA
        k = 8
        bo = lo[: size // k * k, : size // k * k].reshape(size // k, k, size // k, k).mean(axis=(1, 3))
        bp = lp[: size // k * k, : size // k * k].reshape(size // k, k, size // k, k).mean(axis=(1, 3))
        cb = circle[: size // k * k, : size // k * k].reshape(size // k, k, size // k, k).all(axis=(1, 3))
        rows[optics] = {"radiance_ratio": float(lo[circle].mean() / lp[circle].mean()),
                        "block_correlation": float(np.corrcoef(bo[cb], bp[cb])[0, 1]),
                        "block_ratio_median": float(np.median(bo[cb] / bp[cb])),
                        "time_ratio": float(t_o / t_p), "ours_cpu_s": t_o, "perspective_cpu_s": t_p}
        print(f"volpath {optics:13s}: radiance ours/perspective {rows[optics]['radiance_ratio']:.4f} "
              f"(8x8 blocks: median {rows[optics]['block_ratio_median']:.4f}, r {rows[optics]['block_correlation']:.4f}); "
              f"time ratio {rows[optics]['time_ratio']:.3f} ({t_o:.2f} / {t_p:.2f} s cpu)", flush=True)
    return rows


def plot(res: dict, out_dir: pathlib.Path) -> list[pathlib.Path]:
    """Figures of the results: convergence against max_depth, error against cost of the denoiser."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    if "convergence" in res:
        fig, ax = plt.subplots(figsize=(6, 4))
        styles = {"bulk": "--", "microphysical": "-", "microphysical_truncated": ":"}
        for optics, rows in res["convergence"].items():
            style = styles.get(optics, "-")
            d = [r["max_depth"] for r in rows]
            ax.semilogx(d, [r["base_rel"] for r in rows], "o" + style, label=f"{optics}: base")
            ax.semilogx(d, [r["side_rel"] for r in rows], "s" + style, label=f"{optics}: sunlit side")
        ax.set_xlabel("max_depth (scattering orders)")
        ax.set_ylabel("mean radiance / deepest")
        ax.set_title("Scattering orders: one cumulus, sun 40 deg")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        paths.append(out_dir / "cloud_optics_convergence.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    if "denoise" in res:
        fig, ax = plt.subplots(figsize=(6, 4))
        for kind, m in (("raw", "o-"), ("denoised", "s-")):
            rows = [r for r in res["denoise"]["rows"] if r["kind"] == kind]
            ax.loglog([r["cpu_s"] for r in rows], [r["rel_rms_error"] for r in rows], m, label=kind)
            for r in rows:
                ax.annotate(f"{r['spp']}", (r["cpu_s"], r["rel_rms_error"]), fontsize=7)
        ax.set_xlabel("CPU seconds per frame")
        ax.set_ylabel("relative RMS radiance error vs reference")
        ax.set_title(f"OIDN denoiser, {res['denoise']['size']} px (labels: spp)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        fig.tight_layout()
        paths.append(out_dir / "cloud_optics_denoise.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", default="convergence,cost,denoise,volpath")
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--depths", default="8,16,32,64,128,256,512")
    ap.add_argument("--variants", default="bulk,microphysical,microphysical_truncated")
    ap.add_argument("--cost-sizes", default="256,512")
    ap.add_argument("--cost-spp", type=int, default=16)
    ap.add_argument("--micro-depth", type=int, default=64)
    ap.add_argument("--micro", default='{"peak_truncation_deg": 10.0}',
                    help="render.microphysics of the new volumes (JSON)")
    ap.add_argument("--micro-depth-denoise", type=int, default=64)
    ap.add_argument("--denoise-size", type=int, default=128)
    ap.add_argument("--denoise-spp", default="4,16,64,256")
    ap.add_argument("--ref-spp", type=int, default=2048)
    ap.add_argument("--volpath-size", type=int, default=128)
    ap.add_argument("--volpath-spp", type=int, default=64)
    ap.add_argument("--json", type=pathlib.Path)
    ap.add_argument("--plot", type=pathlib.Path, help="write the figures (PNG) into this folder")
    ap.add_argument("--from-json", type=pathlib.Path, nargs="*", help="plot earlier --json results, render nothing")
    args = ap.parse_args(argv)
    if args.from_json:
        res = {}
        for f in args.from_json:
            for k, v in json.loads(f.read_text()).items():
                if k == "convergence" and k in res:
                    res[k].update(v)
                else:
                    res[k] = v
        for p in plot(res, args.plot or pathlib.Path(".")):
            print(p)
        return 0
    parts = args.part.split(",")
    res = {"args": {k: (str(v) if isinstance(v, pathlib.Path) else v) for k, v in vars(args).items()}}
    for p in parts:
        res[p] = globals()[f"part_{p}"](args)
    if args.json:
        args.json.write_text(json.dumps(res, indent=2))
    if args.plot:
        plot(res, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
