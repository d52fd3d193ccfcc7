"""Realism of the campaign-like render against the real WAHRSIS 3/4 pair: the statistics estimators live on.

    python bench/bench_realism.py [--render DIR | --scene wahrsis_like_surface] [--scale 0.125] [--spp 32] [--json OUT]

Computes, on the real pair (hand labels: ``tests/data/wahrsis/labels``; cameras from
``auto_calibrate``, see ``tests/cloudiness/real_labels.py``) and on a render of
``scenes/wahrsis_like.toml`` (labels from its truth; its true cameras), and prints side by side:

* clear-sky R/B (ratio of the mean 8-bit red and blue) against zenith angle (pixels >= 30 deg
  from the sun) and against the distance from the sun; the clear sky's colour index
  (B - R) / (B + R) (median);
* cloud R/B (median per pixel) and brightness (median cloud luminance over the clear sky's, >= 30
  deg from the sun; luminance = Rec. 709 Y of the sRGB-decoded image);
* base-to-sunlit-side ratio: 10th over 90th percentile of the cloud luminance;
* circumsolar profile: median clear-sky luminance 8-15, 15-30 and 30-60 deg from the sun over
  that beyond 60 deg, on the ``low`` exposure (least clipped);
* rim profile: median luminance in rings of the normalised radius rho = r / r(90 deg) over
  that at rho 0.75-0.85, on the ``high`` exposure (the rim is brightest there);
* texture on cloud: FAST keypoints (OpenCV, threshold 10) per 1000 cloud pixels; slope of the
  radially averaged power spectrum of 16 px cloud patches (log power against log frequency,
  2-7 cycles per patch); RMS gradient over the mean grey level;
* each segmentation method's accuracy on sky and cloud labels and its cloud fraction (solid
  angle within 70 deg);
* how far into the bounds of its pixels in doubt the recommended segmentation's error on the
  labelled pixels reaches (:func:`doubt_position`), which decides whether the cloud fraction's
  interval (uniform between those bounds) over- or under-covers.

Everything is on the ``med`` exposure unless said, at the labels' size (648 x 432 and 750 x 500;
render the scene at ``--scale 0.125``: the same sizes). The real value is the mean over the two
stations, the render value the mean over its two stations.

Tolerances come from the real images alone, by a rule fixed before the scene was tuned: for each
statistic, the larger of (a) the difference between the two stations (two cameras 101 m apart
seeing the same sky) and (b) the range over the 8 sub-images (each station's image cut into four
quadrants about the image centre; a quadrant with fewer than 50 pixels of the class is left
out). A render statistic is "within" when it lies within that tolerance of the real value.

The segmentation ranking (mean of the sky and cloud accuracies, per method, mean of the
stations) is compared between the real pair and the render.

``--json OUT`` writes ``{"statistics": [{"name", "real", "render", "tolerance", "within"}],
"segmentation_ranking": {...}, "tolerance_rule": "..."}`` atomically. Not run in CI.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import sys
import tempfile

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "cloudiness"))

EXPOSURES = ("low", "med", "high")
METHODS = ("clear_sky_colour", "hyta", "clear_sky_fit", "rbr", "hsv_thesis")
#: The method whose pixels in doubt set the cloud fraction's interval in the statistics.
DOUBT_METHOD = "clear_sky_colour"
LUMA = np.array([0.2126, 0.7152, 0.0722])
MIN_PIXELS = 50
TOLERANCE_RULE = ("max(|wahrsis3 - wahrsis4|, range over the 8 station quadrants with >= 50 pixels), "
                  "from the real images only, fixed before tuning the scene")


@dataclasses.dataclass
class Frame:
    station: str
    images: dict            # exposure -> uint8 (H, W, 3)
    camera: object          # allsky_core Camera
    sky: np.ndarray         # clear-sky labels (bool)
    circumsolar: np.ndarray
    cloud: np.ndarray
    obstacle: np.ndarray
    utc: str
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    true_cloud_fraction: float | None = None


# -- the frames -------------------------------------------------------------------------------


def real_frames() -> list[Frame]:
    import real_labels as R

    out = []
    for st in R.STATIONS:
        codes, circ = R.label_map(st)
        out.append(Frame(st, {e: R.load_image(st, e) for e in EXPOSURES}, R.camera(st),
                         codes == R.SKY, circ, codes == R.CLOUD, codes == R.OBSTACLE, R.UTC,
                         R.LATITUDE_DEG, R.LONGITUDE_DEG, R.ALTITUDE_M[st]))
    return out


def render_frames(render_dir: pathlib.Path) -> list[Frame]:
    from scipy import ndimage

    from allsky_core.camera import Camera
    from allsky_core.io import read_image, read_json

    out = []
    for obs_path in sorted(render_dir.glob("*/observation.json")):
        sdir = obs_path.parent
        obs = read_json(obs_path)
        truth = read_json(sdir / "truth" / "truth.json")
        fr, tf = obs["frames"][0], truth["frames"][0]
        images = {b["label"]: read_image(sdir / b["image"]) for b in fr.get("brackets", [])}
        if set(images) != set(EXPOSURES):
            raise SystemExit(f"{sdir}: expected a low/med/high bracket, got {sorted(images)}")
        cam = Camera.from_dict(truth["camera"])
        arr = np.load(sdir / "truth" / tf["arrays"])
        cid = arr["cloud_id"]
        obst = arr["obstacle"] if "obstacle" in arr.files else np.zeros(cid.shape, bool)
        zen, _ = cam.zenith_azimuth_maps()
        zen = np.degrees(np.nan_to_num(zen, nan=180.0))
        sd = sun_distance_deg(cam, tf["sun"]["zenith_deg"], tf["sun"]["azimuth_deg"])
        # Labels as conservative as the hand labels: 2 px inside each class, clear sky to 60 deg
        # zenith and >= 8 deg from the sun, cloud and obstacles inside the image circle.
        er = lambda m: ndimage.binary_erosion(m, iterations=2)  # noqa: E731
        sky = er(cid == 0) & (zen <= 60.0) & (sd >= 8.0)
        cloud = er(cid > 0) & (zen <= 80.0)
        obstacle = er(obst) & (zen <= 90.0)
        p = obs["position"]
        out.append(Frame(obs["station"], images, cam, sky, sky & (sd < 30.0), cloud, obstacle, fr["utc"],
                         p["latitude_deg"], p["longitude_deg"], p["altitude_m"],
                         tf["cloud_fraction"]["solid_angle"]))
    if not out:
        raise SystemExit(f"{render_dir}: no station folders with observation.json")
    return out


# -- geometry ---------------------------------------------------------------------------------


def sun_distance_deg(cam, sun_zenith_deg, sun_azimuth_deg) -> np.ndarray:
    from allsky_core.camera import enu_from_zenith_azimuth

    d, valid = cam.unproject(cam.lens.pixel_grid())
    s = enu_from_zenith_azimuth(math.radians(sun_zenith_deg), math.radians(sun_azimuth_deg))
    out = np.degrees(np.arccos(np.clip(d @ s, -1.0, 1.0)))
    return np.where(valid, out, np.nan)


def geometry(f: Frame) -> dict:
    from allsky_core.cloudiness import sun_position

    cam = f.camera
    zen, _ = cam.zenith_azimuth_maps()
    sz, sa = sun_position(f.utc, f.latitude_deg, f.longitude_deg, f.altitude_m)
    h, w = zen.shape
    v, u = np.mgrid[0:h, 0:w].astype(float)
    du, dv = u - cam.lens.cx, v - cam.lens.cy
    rho = np.hypot(du, dv) / float(cam.lens.radius(math.pi / 2))
    quadrant = ((np.degrees(np.arctan2(dv, du)) + 360.0) % 360.0 // 90.0).astype(int)
    return {"zen": np.degrees(zen), "sun": sun_distance_deg(cam, sz, sa), "rho": rho, "quadrant": quadrant}


def luminance(img: np.ndarray) -> np.ndarray:
    from synth.response import srgb_decode

    return srgb_decode(img.astype(float) / 255.0) @ LUMA


# -- statistics -------------------------------------------------------------------------------


def _rb(img, m):
    if m.sum() < MIN_PIXELS:
        return math.nan
    px = img[m].astype(float)
    return float(px[:, 0].mean() / max(px[:, 2].mean(), 1e-9))


def _median(x, m):
    return float(np.median(x[m])) if m.sum() >= MIN_PIXELS else math.nan


def _ratio(a, b):
    return a / b if (np.isfinite(a) and np.isfinite(b) and b > 0) else math.nan


def spectrum_slope(gray: np.ndarray, mask: np.ndarray, n: int = 16) -> float:
    """Median log-log slope of the radially averaged power spectrum of n-px patches inside ``mask``."""
    win = np.outer(np.hanning(n), np.hanning(n))
    ky, kx = np.meshgrid(np.fft.fftfreq(n) * n, np.fft.fftfreq(n) * n, indexing="ij")
    k = np.hypot(kx, ky)
    bins = np.arange(2, n // 2)
    slopes = []
    h, w = gray.shape
    for y in range(0, h - n + 1, n // 2):
        for x in range(0, w - n + 1, n // 2):
            if not mask[y:y + n, x:x + n].all():
                continue
            p = gray[y:y + n, x:x + n]
            p = (p - p.mean()) * win
            pw = np.abs(np.fft.fft2(p)) ** 2
            prof = np.array([pw[(k >= b - 0.5) & (k < b + 0.5)].mean() for b in bins])
            if np.all(prof > 0):
                slopes.append(np.polyfit(np.log(bins), np.log(prof), 1)[0])
    return float(np.median(slopes)) if len(slopes) >= 3 else math.nan


def sun_blob_px(img: np.ndarray, g: dict) -> float:
    """Area of the saturated blob (every channel >= 250 DN) at the sun (within 3 deg of it) [px]."""
    from scipy import ndimage

    sat = np.all(img >= 250, axis=-1)
    lab, _ = ndimage.label(sat)
    ids = np.unique(lab[(g["sun"] <= 3.0) & sat])
    ids = ids[ids > 0]
    return float(np.isin(lab, ids).sum()) if ids.size else 0.0


def sun_core_shape(img: np.ndarray, g: dict) -> tuple:
    """(roundness, brightness asymmetry about it) of the largest saturated blob within 3 deg of the
    sun, as the sun detector reads them (:func:`allsky_core.calibration.sun.sun_candidates` and
    :func:`~allsky_core.calibration.sun.ring_asymmetry` on the circle of the blob's equivalent radius
    plus half the 5 deg clear ring, whose width in pixels is that of the disc 5 deg about the sun);
    NaN where no blob is there [-]."""
    from allsky_core.calibration.auto import SUN_CLEAR_RING_DEG
    from allsky_core.calibration.sun import ring_asymmetry, sun_candidates

    sd = np.nan_to_num(g["sun"], nan=180.0)
    cands = [c for c in sun_candidates(img, valid_mask=sd <= 3.0, max_area_fraction=1.0) if c.area_px >= 4]
    if not cands:
        return math.nan, math.nan
    c = cands[0]
    ring_px = math.sqrt(float((sd <= SUN_CLEAR_RING_DEG).sum()) / math.pi)
    valid = np.isfinite(g["zen"])
    return c.roundness, ring_asymmetry(img, c.pixel, math.sqrt(c.area_px / math.pi) + 0.5 * ring_px, valid)


def statistics(f: Frame, g: dict, region: np.ndarray, seg: dict) -> dict:
    """name -> value on the part ``region`` of a frame (``seg``: :func:`segmentation`)."""
    import cv2

    from allsky_core.cloudiness import cloud_fraction

    med, low, high = f.images["med"], f.images["low"], f.images["high"]
    sky, cloud = f.sky & region, f.cloud & region
    zen, sd, rho = g["zen"], g["sun"], g["rho"]
    s = {}
    far = sky & (sd >= 30.0)
    for lo, hi in ((0, 30), (30, 45), (45, 60)):
        s[f"clear R/B, zenith {lo}-{hi} deg"] = _rb(med, far & (zen >= lo) & (zen < hi))
    for lo, hi in ((8, 15), (15, 30), (30, 60), (60, 180)):
        s[f"clear R/B, {lo}-{hi} deg from the sun"] = _rb(med, sky & (sd >= lo) & (sd < hi))
    px = med.astype(float)
    ci = (px[..., 2] - px[..., 0]) / np.maximum(px[..., 2] + px[..., 0], 1.0)
    s["clear colour index (B-R)/(B+R)"] = _median(ci, sky)
    rb = px[..., 0] / np.maximum(px[..., 2], 1.0)
    s["cloud R/B (median)"] = _median(rb, cloud)
    y = luminance(med)
    s["cloud / clear-sky luminance"] = _ratio(_median(y, cloud), _median(y, far))
    if cloud.sum() >= MIN_PIXELS:
        p10, p90 = np.percentile(y[cloud], [10, 90])
        s["cloud base / sunlit side luminance (p10/p90)"] = _ratio(float(p10), float(p90))
    else:
        s["cloud base / sunlit side luminance (p10/p90)"] = math.nan
    yl = luminance(low)
    ref = _median(yl, sky & (sd >= 60.0))
    for lo, hi in ((8, 15), (15, 30), (30, 60)):
        s[f"circumsolar luminance {lo}-{hi} deg / beyond 60 deg (low)"] = _ratio(
            _median(yl, sky & (sd >= lo) & (sd < hi)), ref)
    yh = luminance(high)
    ring = lambda a, b: region & (rho >= a) & (rho < b)  # noqa: E731
    rref = _median(yh, ring(0.75, 0.85))
    for a, b in ((0.90, 0.95), (0.95, 0.98), (0.98, 1.01), (1.01, 1.04)):
        s[f"rim luminance rho {a:.2f}-{b:.2f} / 0.75-0.85 (high)"] = _ratio(_median(yh, ring(a, b)), rref)
    gray = cv2.cvtColor(med, cv2.COLOR_RGB2GRAY)
    kps = cv2.FastFeatureDetector_create(threshold=10).detect(gray, None)
    if cloud.sum() >= MIN_PIXELS:
        inside = sum(1 for kp in kps if cloud[int(round(kp.pt[1])), int(round(kp.pt[0]))])
        s["FAST keypoints per 1000 cloud px"] = 1000.0 * inside / cloud.sum()
        gf = gray.astype(float)
        gy, gx = np.gradient(gf)
        s["cloud RMS gradient / mean grey"] = float(np.sqrt(np.mean((gx ** 2 + gy ** 2)[cloud])) / gf[cloud].mean())
    else:
        s["FAST keypoints per 1000 cloud px"] = math.nan
        s["cloud RMS gradient / mean grey"] = math.nan
    s["cloud power-spectrum slope (16 px patches)"] = spectrum_slope(gray.astype(float), cloud)
    zr = np.nan_to_num(zen, nan=180.0)
    for m in METHODS:
        cl, valid = seg[m]
        clear = valid & ~cl
        s[f"segmentation {m}: sky accuracy"] = float(clear[sky].mean()) if sky.sum() >= MIN_PIXELS else math.nan
        s[f"segmentation {m}: cloud accuracy"] = float(cl[cloud].mean()) if cloud.sum() >= MIN_PIXELS else math.nan
        v70 = valid & (zr <= 70.0) & region
        s[f"segmentation {m}: cloud fraction (70 deg)"] = (
            cloud_fraction(cl, v70, definition="solid_angle", camera=f.camera).cloud_fraction
            if v70.sum() >= MIN_PIXELS else math.nan)
    s[f"segmentation {DOUBT_METHOD}: error / its doubt bound"] = doubt_position(f, region, seg)
    return s


def doubt_position(f: Frame, region: np.ndarray, seg: dict) -> float:
    """Where the labels' cloud fraction lies against the bounds that the pixels in doubt set
    (``allsky_core.cloudiness.fraction``, with the camera's edge ring), over the labelled sky and cloud pixels of ``region``:
    ``(labels - mask) / bound`` with the bound of the side the error falls on (the clear pixels in
    doubt where the labels hold more cloud than the mask, the cloudy ones where less) [-]. 0 is
    the mask's own fraction, 1 the bound; the cloud fraction's 95 % interval takes the error as
    uniform between the bounds, so its coverage hangs on how far into them the errors reach."""
    from allsky_core.cloudiness import fringe_ring_px, pixels_in_doubt

    cl, valid = seg[DOUBT_METHOD]
    lab = valid & (f.sky | f.cloud) & region
    if lab.sum() < MIN_PIXELS:
        return math.nan
    n = float(lab.sum())
    err = float(f.cloud[lab].mean()) - float(cl[lab].mean())
    doubt = pixels_in_doubt(cl, valid, seg.get("_ambiguous"), fringe_ring_px(f.camera)) & lab
    bound = float((doubt & ~cl).sum() if err >= 0 else (doubt & cl).sum()) / n
    return abs(err) / bound if bound > 0 else (0.0 if err == 0 else math.inf)


def segmentation(f: Frame) -> dict:
    """method -> (cloud mask, valid mask) of the ``med`` image, with the station's obstacle mask
    from its bracket, as on the real pair (``bench_real_segmentation.py``)."""
    from allsky_core.cloudiness import analyse_cloudiness, obstacle_mask_from_images

    obst = obstacle_mask_from_images([f.images[e] for e in EXPOSURES], f.camera).mask
    out = {}
    for m in METHODS:
        res = analyse_cloudiness(f.images["med"], f.camera, method=m, zenith_max_deg=90.0, utc=f.utc,
                                 latitude_deg=f.latitude_deg, longitude_deg=f.longitude_deg,
                                 station_altitude_m=f.altitude_m, obstacles=obst)
        out[m] = (np.asarray(res.segmentation.cloud, bool), np.asarray(res.masks.valid, bool))
        if m == "clear_sky_fit":
            out["_fit"] = dict(res.segmentation.diagnostics)
        if m == DOUBT_METHOD:
            amb = res.segmentation.ambiguous
            out["_ambiguous"] = None if amb is None else np.asarray(amb, bool)
    return out


# -- side by side -----------------------------------------------------------------------------


def measure(frames: list[Frame]) -> tuple[dict, dict]:
    """(name -> {value, per_station, per_quadrant}, segmentation per station)."""
    per_station, per_quadrant, seg = [], [], []
    for f in frames:
        g = geometry(f)
        sg = segmentation(f)
        whole = np.isfinite(g["zen"]) | (g["rho"] < 1.1)
        per_station.append(statistics(f, g, whole, sg))
        per_quadrant += [statistics(f, g, g["quadrant"] == q, sg) for q in range(4)]
        # clear_sky_fit's own reading of the whole sky: its fitted clear-sky R/B (above 0.8 the
        # frame is taken as overcast) and the spread of the clear pixels about the fit
        per_station[-1]["clear_sky_fit: fitted clear-sky R/B (median)"] = float(sg["_fit"]["clear_rbr_median"])
        per_station[-1]["clear_sky_fit: clear-sky residual sigma"] = float(sg["_fit"]["residual_sigma"])
        # the sun as the calibration finds it: its saturated blob, as a share of the image circle
        circle = float(np.isfinite(g["zen"]).sum())
        for e in EXPOSURES:
            per_station[-1][f"saturated sun blob / image circle, per mille ({e})"] = (
                1000.0 * sun_blob_px(f.images[e], g) / circle)
            # the sun core's shape and the sky about it, as the sun detector reads them
            rnd, asym = sun_core_shape(f.images[e], g)
            per_station[-1][f"sun core roundness ({e})"] = rnd
            per_station[-1][f"brightness asymmetry about the sun core ({e})"] = asym
        seg.append({m: {"sky": per_station[-1][f"segmentation {m}: sky accuracy"],
                        "cloud": per_station[-1][f"segmentation {m}: cloud accuracy"]} for m in METHODS})
    out = {}
    for name in per_station[0]:
        vals = np.array([s[name] for s in per_station], float)
        quads = np.array([q.get(name, math.nan) for q in per_quadrant], float)
        out[name] = {"value": float(np.nanmean(vals)) if np.isfinite(vals).any() else math.nan,
                     "per_station": vals.tolist(), "per_quadrant": quads.tolist()}
    return out, seg


def tolerance(entry: dict) -> float:
    vals = np.array(entry["per_station"], float)
    quads = np.array(entry["per_quadrant"], float)
    t = []
    if np.isfinite(vals).sum() >= 2:
        t.append(float(np.nanmax(vals) - np.nanmin(vals)))
    if np.isfinite(quads).sum() >= 2:
        t.append(float(np.nanmax(quads) - np.nanmin(quads)))
    return max(t) if t else math.nan


def ranking(seg: list[dict]) -> list[tuple[str, float]]:
    score = {m: float(np.mean([0.5 * (s[m]["sky"] + s[m]["cloud"]) for s in seg])) for m in METHODS}
    return sorted(score.items(), key=lambda kv: -kv[1])


def render_scene_dir(scale: float, spp: int, scene: str = "wahrsis_like") -> pathlib.Path:
    from synth.render import render_scene

    out = pathlib.Path(tempfile.mkdtemp(prefix="bench_realism_")) / scene
    render_scene(ROOT / "scenes" / f"{scene}.toml", out, scale=scale, spp=spp)
    return out


def side_by_side(real: list[Frame], rend: list[Frame], path: pathlib.Path, exposures=("med",)) -> None:
    """A JPEG of each station's real image (left) next to the render's (right), one row per
    station and exposure, at 648 px wide per image."""
    import cv2

    from allsky_core.io import atomic_write_bytes

    rows = []
    for e in exposures:
        for fr in real:
            fo = next((x for x in rend if x.station == fr.station), None)
            if fo is None:
                continue
            tiles = []
            for f, what in ((fr, "real"), (fo, "render")):
                im = cv2.resize(f.images[e], (648, int(round(648 * f.images[e].shape[0] / f.images[e].shape[1]))),
                                interpolation=cv2.INTER_AREA)
                im = cv2.resize(im, (648, 432), interpolation=cv2.INTER_AREA) if im.shape[0] != 432 else im
                im = np.ascontiguousarray(im)
                cv2.putText(im, f"{f.station} {e} - {what}", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                            (255, 255, 255), 1, cv2.LINE_AA)
                tiles.append(im)
            rows.append(np.concatenate(tiles, axis=1))
    img = np.concatenate(rows, axis=0)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
    atomic_write_bytes(path, buf.tobytes())
    print(f"written {path}")


def _fmt(x):
    return "   nan" if not np.isfinite(x) else f"{x:8.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--render", help="a render directory of scenes/wahrsis_like.toml (default: render it now)")
    ap.add_argument("--scene", default="wahrsis_like", choices=["wahrsis_like", "wahrsis_like_surface"],
                    help="the scene to render when --render is not given (wahrsis_like_surface: surface-mesh clouds)")
    ap.add_argument("--scale", type=float, default=0.125, help="image scale when rendering [-]")
    ap.add_argument("--spp", type=int, default=32, help="samples per pixel when rendering")
    ap.add_argument("--json", help="write the statistics as JSON here")
    ap.add_argument("--pictures", help="write JPEGs of the real images next to the render's into this folder")
    args = ap.parse_args(argv)
    rdir = pathlib.Path(args.render) if args.render else render_scene_dir(args.scale, args.spp, args.scene)
    real_f, rend_f = real_frames(), render_frames(rdir)
    if args.pictures:
        out = pathlib.Path(args.pictures)
        side_by_side(real_f, rend_f, out / "wahrsis_real_vs_render_med.jpg")
        side_by_side(real_f, rend_f, out / "wahrsis_real_vs_render_bracket.jpg", EXPOSURES)
    real, real_seg = measure(real_f)
    rend, rend_seg = measure(rend_f)
    rows = []
    print(f"{'statistic':<62} {'real':>8} {'render':>8} {'tol':>8}  within")
    for name, e in real.items():
        tol = tolerance(e)
        r = rend.get(name, {"value": math.nan})["value"]
        within = bool(np.isfinite(r) and np.isfinite(e["value"]) and np.isfinite(tol) and abs(r - e["value"]) <= tol)
        rows.append({"name": name, "real": e["value"], "render": r, "tolerance": tol, "within": within,
                     "real_per_station": e["per_station"], "render_per_station": rend.get(name, {}).get("per_station")})
        print(f"{name:<62} {_fmt(e['value'])} {_fmt(r)} {_fmt(tol)}  {'yes' if within else 'NO'}")
    n_in = sum(r["within"] for r in rows)
    print(f"within tolerance: {n_in} of {len(rows)}")
    rr, rk = ranking(real_seg), ranking(rend_seg)
    print("segmentation ranking (mean of sky and cloud accuracy):")
    print("  real:   " + ", ".join(f"{m} {100 * v:.1f} %" for m, v in rr))
    print("  render: " + ", ".join(f"{m} {100 * v:.1f} %" for m, v in rk))
    from scipy.stats import spearmanr

    # on the scores themselves: methods that tie (all three calling the whole sky cloud) tie in rank
    rho = float(spearmanr([dict(rr)[m] for m in METHODS], [dict(rk)[m] for m in METHODS]).statistic)
    print(f"  same best method: {rr[0][0] == rk[0][0]}; Spearman rank correlation {rho:+.2f}")
    truth_cf = [f_cf for f_cf in (json.loads((p.parent / 'truth' / 'truth.json').read_text())['frames'][0]
                                  ['cloud_fraction']['solid_angle'] for p in sorted(rdir.glob('*/observation.json')))]
    print(f"  render's true cloud fraction (solid angle, 70 deg): {', '.join(f'{c:.3f}' for c in truth_cf)}")
    if args.json:
        from allsky_core.io import atomic_write_json

        atomic_write_json(args.json, {
            "statistics": rows, "tolerance_rule": TOLERANCE_RULE, "render": str(rdir),
            "segmentation_ranking": {"real": rr, "render": rk, "same_best": rr[0][0] == rk[0][0],
                                     "spearman": rho, "render_true_cloud_fraction": truth_cf},
        })
        print(f"written {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
