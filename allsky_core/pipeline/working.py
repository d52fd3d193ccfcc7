"""The working resolution of the field pipeline: full-size sensors are processed binned.

A 24-MP all-sky camera resolves 0.04 deg per pixel at the zenith; the estimators do not gain
from that. The plane sweep and the sparse stereo already resample the images onto plane maps of
at most 400 px, the cloud fraction is a ratio of solid angles, and cloud location and width come
from labelled regions hundreds of pixels across. :func:`working_scale` therefore picks, per
station, an integer binning factor ``s`` from the lens and the cloud heights of interest, and
:func:`estimate_scene <allsky_core.pipeline.estimate.estimate_scene>` runs every stage on
``s x s``-binned frames (pixel area averages, :func:`bin_image`) with a camera scaled to them.
Its outputs are mapped back to full-size pixels (:func:`map_records_to_full`,
:func:`scale_calibration`, :func:`mask_to_full`).

The rule (``docs/formats.md``, "Working resolution"):

* the parallax that the two-camera cloud base measures is about ``b / h`` [rad] for a baseline
  ``b`` and a cloud at height ``h``; on the validated renders (256 px, 0.74 deg per pixel, 500 m
  baselines, bases up to 3000 m) it spans at least 12 pixels, and the estimators meet their
  goals there. The working pixel is chosen so that the parallax of a cloud at
  :data:`WORKING_MAX_HEIGHT_M` over the scene's shortest baseline spans
  :data:`PARALLAX_PX` working pixels, and never coarser than :data:`MAX_WORKING_PITCH_DEG`
  (the cloud-fraction and outline detail);
* the native pitch is that of the nominal lens (``lens_spec``: projection and field of view) on
  the image's inscribed circle, at the zenith (``1 / f_px`` rad);
* ``s = floor(target / native)``, at least 1, and the binned image keeps at least
  :data:`MIN_WORKING_PX` pixels on its short side.

Renders of the sizes the harness uses (up to 1024 px) get ``s = 1`` and are processed exactly as
before. The WAHRSIS pair (101 m baseline: target 0.16 deg; native 0.047 and 0.041 deg per pixel)
gets ``s = 3`` for both: 1728 x 1152 and 2000 x 1333 working pixels, 0.14 and 0.12 deg per pixel.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from allsky_core.errors import InputError

#: Highest cloud height whose parallax sets the working pitch [m].
WORKING_MAX_HEIGHT_M = 3000.0

#: Working pixels spanned by that parallax over the shortest baseline [px].
PARALLAX_PX = 12.0

#: Coarsest working pitch at the zenith [deg] (also the target of one-station scenes).
MAX_WORKING_PITCH_DEG = 0.25

#: Fewest pixels on the short side of a binned image [px].
MIN_WORKING_PX = 512

#: Record quantities in image pixels whose values are positions (u or v) [-].
POSITION_QUANTITIES = ("zenith_u_px", "zenith_v_px")

#: Diagnostics in image pixels that are lengths (scaled by ``s``) [-].
LENGTH_DIAGNOSTICS = ("f_px", "rmse_px", "circle_radius_px", "radius_px", "sigma0_px")


def native_pitch_rad(lens_spec: dict, width: int, height: int) -> float:
    """Angle per pixel at the zenith of the nominal lens on the inscribed image circle [rad]."""
    from allsky_core.lens import Lens  # noqa: PLC0415

    try:
        lens = Lens.from_fov(str(lens_spec["projection"]), float(lens_spec["fov_deg"]), min(width, height) / 2.0,
                             int(width), int(height))
    except (KeyError, TypeError, ValueError, InputError):
        return math.nan
    return 1.0 / lens.f_px  # dr/dtheta = f at the zenith for every family


def target_pitch_rad(baseline_m: float | None, max_height_m: float = WORKING_MAX_HEIGHT_M,
                     parallax_px: float = PARALLAX_PX) -> float:
    """Working pitch at the zenith: the parallax ``b / h_max`` over ``parallax_px`` pixels, at most
    :data:`MAX_WORKING_PITCH_DEG` [rad]."""
    cap = math.radians(MAX_WORKING_PITCH_DEG)
    if baseline_m is None or not math.isfinite(baseline_m) or baseline_m <= 0:
        return cap
    return min(cap, baseline_m / max_height_m / parallax_px)


def working_scale(lens_spec: dict, width: int, height: int, baseline_m: float | None = None, *,
                  max_height_m: float = WORKING_MAX_HEIGHT_M) -> int:
    """Binning factor ``s`` (>= 1) of a station's frames; see the module notes.

    Parameters
    ----------
    lens_spec : dict
        Nominal lens (``projection``, ``fov_deg``).
    width, height : int
        Full image size [px].
    baseline_m : float, optional
        Shortest distance to another station of the scene [m]; None for a one-station scene.
    max_height_m : float
        Highest cloud height whose parallax must keep :data:`PARALLAX_PX` pixels [m].
    """
    native = native_pitch_rad(lens_spec, width, height)
    if not (math.isfinite(native) and native > 0):
        return 1
    s = int(math.floor(target_pitch_rad(baseline_m, max_height_m) / native + 1e-9))
    s = min(s, int(min(width, height) // MIN_WORKING_PX))
    return max(1, s)


def bin_image(image: np.ndarray, s: int) -> np.ndarray:
    """Mean of ``s x s`` pixel blocks (the right and bottom rest of fewer than ``s`` pixels dropped).

    uint8 images stay uint8 (rounded means, OpenCV's area resampling at an integer factor).
    """
    if s == 1:
        return image
    import cv2  # noqa: PLC0415

    h, w = image.shape[:2]
    hh, ww = h // s, w // s
    crop = image[: hh * s, : ww * s]
    return cv2.resize(np.ascontiguousarray(crop), (ww, hh), interpolation=cv2.INTER_AREA)


#: JPEG decodes at 1/8, 1/4, 1/2 size (libjpeg's scaled inverse DCT) [-].
_REDUCED_FLAGS = ((8, "IMREAD_REDUCED_COLOR_8"), (4, "IMREAD_REDUCED_COLOR_4"), (2, "IMREAD_REDUCED_COLOR_2"))


def reduced_decode_factor(path, s: int) -> int:
    """The largest JPEG decode reduction (8, 4, 2 or 1) that divides the binning factor ``s``."""
    from pathlib import Path  # noqa: PLC0415

    if s <= 1 or Path(path).suffix.lower() not in (".jpg", ".jpeg"):
        return 1
    for r, _ in _REDUCED_FLAGS:
        if s % r == 0:
            return r
    return 1


def read_binned(path, s: int, full_shape=None, *, reduced_decode: bool = False) -> np.ndarray:
    """An 8-bit RGB image file binned by ``s``: :func:`bin_image` of its full-size pixels.

    The file is read at full size (:func:`~allsky_core.pipeline.observation.read_image_uint8`)
    and binned exactly. With ``reduced_decode``, JPEG files whose ``s`` is a multiple of 2, 4 or 8
    are instead decoded at that reduction by OpenCV (libjpeg's scaled inverse DCT,
    ``IMREAD_REDUCED_COLOR_*``) and the rest binned: 3-7x less CPU per member, but not the block
    means: on the WAHRSIS members 0.15-0.24 DN apart on average and up to 24-34 DN in under 0.05 %
    of the pixels (edges and the chroma planes), beyond the 12 DN set for it beforehand, so it is
    not the default (and ``s = 3``, the WAHRSIS pair's, cannot use it). The result is
    ``(H // s, W // s, 3)`` for a full size ``(H, W)``.

    Parameters
    ----------
    path : path
        The image file.
    s : int
        Binning factor (1: the file as it is).
    full_shape : (H, W), optional
        The file's full size, checked when given [px].
    reduced_decode : bool
        Decode JPEG files at a reduced size where ``s`` allows it (see above).
    """
    from allsky_core.pipeline.observation import read_image_uint8  # noqa: PLC0415

    r = reduced_decode_factor(path, s) if reduced_decode else 1
    if r == 1:
        img = read_image_uint8(path)
        if full_shape is not None and tuple(img.shape[:2]) != tuple(full_shape):
            raise InputError(f"{path}: image is {img.shape[1]}x{img.shape[0]} px, expected "
                             f"{full_shape[1]}x{full_shape[0]} px")
        return bin_image(img, s)
    import cv2  # noqa: PLC0415

    flag = dict(_REDUCED_FLAGS)[r]
    bgr = cv2.imread(str(path), getattr(cv2, flag) | cv2.IMREAD_IGNORE_ORIENTATION)
    if bgr is None or bgr.ndim != 3:
        raise InputError(f"{path}: not a readable colour JPEG")
    if full_shape is not None:
        h, w = int(full_shape[0]), int(full_shape[1])
        if bgr.shape[:2] != (-(-h // r), -(-w // r)):
            raise InputError(f"{path}: image is not {w}x{h} px (decoded at 1/{r}: {bgr.shape[1]}x{bgr.shape[0]})")
    else:
        h, w = bgr.shape[0] * r, bgr.shape[1] * r
    img = np.ascontiguousarray(bgr[..., ::-1])
    del bgr
    out = bin_image(img, s // r)
    return np.ascontiguousarray(out[: h // s, : w // s])


def to_full_px(uv, s: int):
    """Working pixel positions (u, v) to full-size pixels: the centre of the ``s x s`` block [px]."""
    return (np.asarray(uv, float) + 0.5) * s - 0.5


def to_working_px(uv, s: int):
    """Full-size pixel positions (u, v) to working pixels [px] (inverse of :func:`to_full_px`)."""
    return (np.asarray(uv, float) + 0.5) / s - 0.5


def scale_lens(lens, s: float, width: int, height: int):
    """The lens of an image binned by ``s`` (``s < 1``: the inverse, back to full size)."""
    return lens.replace(f_px=lens.f_px / s, cx=(lens.cx + 0.5) / s - 0.5, cy=(lens.cy + 0.5) / s - 0.5,
                        width=int(width), height=int(height))


def scale_calibration(cal, s: float, width: int, height: int):
    """A :class:`~allsky_core.calibration.Calibration` or Camera for an image binned by ``s``.

    Pixel parameters (``cx``, ``cy``: positions; ``*_px``: lengths), their covariance, the
    residuals, ``sigma0_px`` and ``rmse_px`` are converted; angles are unchanged. ``s < 1`` maps a
    working calibration back to full size (``s = 1 / scale``). Other objects are returned as they are.
    """
    from allsky_core.camera import Camera  # noqa: PLC0415

    if s == 1:
        return cal
    if isinstance(cal, Camera):
        return Camera(scale_lens(cal.lens, s, width, height), cal.mount)
    cam = getattr(cal, "camera", None)
    if not isinstance(cam, Camera) or not dataclasses.is_dataclass(cal):
        return cal
    new_cam = Camera(scale_lens(cam.lens, s, width, height), cam.mount)
    names = tuple(getattr(cal, "parameter_names", ()))
    p = np.array(getattr(cal, "parameters", np.zeros(0)), float)
    k = np.ones(len(names))
    for i, n in enumerate(names):
        if n in ("cx", "cy"):
            p[i] = (p[i] + 0.5) / s - 0.5
            k[i] = 1.0 / s
        elif n.endswith("_px"):
            p[i] = p[i] / s
            k[i] = 1.0 / s
    cov = np.array(getattr(cal, "covariance", np.zeros((0, 0))), float)
    if cov.size:
        cov = cov * np.outer(k, k)
    diag = dict(getattr(cal, "diagnostics", {}) or {})
    diag["working_scale"] = float(diag.get("working_scale", 1.0)) * s if s > 1 else 1.0
    if diag.get("calibration_cross_covariance"):
        # Covariance with a partner station's parameters (chain.CALIBRATION_PARAMETERS order: cx, cy,
        # f in pixels, then angles), the partner binned by the same factor (as the pipeline bins a pair).
        kc = np.array([1.0 / s] * 3 + [1.0] * 3)
        diag["calibration_cross_covariance"] = {
            other: (np.asarray(c, float) * np.outer(kc, kc)).tolist()
            for other, c in diag["calibration_cross_covariance"].items()}
    kw = {"camera": new_cam}
    fields = {f.name for f in dataclasses.fields(cal)}
    if "parameters" in fields:
        kw.update(parameters=p, covariance=cov)
    if "residuals_px" in fields:
        kw["residuals_px"] = np.asarray(cal.residuals_px, float) / s
    for f in ("sigma0_px", "rmse_px"):
        if f in fields:
            kw[f] = float(getattr(cal, f)) / s
    if "diagnostics" in fields:
        kw["diagnostics"] = diag
    return dataclasses.replace(cal, **kw)


def mask_to_full(mask: np.ndarray, s: int, shape) -> np.ndarray:
    """A working-resolution mask on the full-size pixels: each block takes its working pixel's value;
    the uncovered right and bottom rest takes its nearest block's."""
    m = np.asarray(mask)
    if s == 1 and m.shape == tuple(shape[:2]):
        return m
    h, w = int(shape[0]), int(shape[1])
    rows = np.minimum(np.arange(h) // s, m.shape[0] - 1)
    cols = np.minimum(np.arange(w) // s, m.shape[1] - 1)
    return m[rows[:, None], cols[None, :]]


def _map_record(rec: dict, s: int) -> dict:
    """One record's pixel fields from working to full-size pixels (in place)."""
    if rec.get("pixel") is not None:
        rec["pixel"] = [float(x) for x in to_full_px(rec["pixel"], s)]
    if rec.get("blob"):
        rec["blob"] = [[float(x) for x in to_full_px(p, s)] for p in rec["blob"]]
    q = str(rec.get("quantity") or "")
    if q.endswith("_px") and rec.get("estimate") is not None:
        pos = q in POSITION_QUANTITIES
        f = (lambda x: (x + 0.5) * s - 0.5) if pos else (lambda x: x * s)
        rec["estimate"] = f(rec["estimate"])
        if rec.get("sigma") is not None:
            rec["sigma"] = rec["sigma"] * s
        if rec.get("ci95"):
            rec["ci95"] = [None if v is None else f(v) for v in rec["ci95"]]
    diag = rec.get("diagnostics")
    if isinstance(diag, dict):
        for k in LENGTH_DIAGNOSTICS:
            if isinstance(diag.get(k), (int, float)) and not isinstance(diag.get(k), bool):
                diag[k] = diag[k] * s
        if isinstance(diag.get("deg_per_px"), (int, float)):
            diag["deg_per_px"] = diag["deg_per_px"] / s
        diag["working_scale"] = s
    return rec


def map_records_to_full(records: list, scales: dict) -> list:
    """Records of a working-resolution run with their pixels in full-size pixels (in place).

    A record's pixels refer to the first station its ``station`` names (``"A+B"``: A's image).
    Pixel counts in diagnostics (``n_cloud``, ``n_map_px``...) stay working-resolution counts.
    """
    for rec in records:
        st = str(rec.get("station") or "").split("+")[0]
        s = int(scales.get(st, 1))
        if s > 1:
            _map_record(rec, s)
    return records


@dataclasses.dataclass(frozen=True)
class WorkingView:
    """How a scene is processed: per station its binning factor and the full and working sizes."""

    scales: dict
    full_shapes: dict
    working_shapes: dict

    @property
    def binned(self) -> bool:
        return any(s > 1 for s in self.scales.values())

    def to_dict(self, lens_specs: dict | None = None) -> dict:
        out = {}
        for name, s in self.scales.items():
            h, w = self.full_shapes[name]
            hw, ww = self.working_shapes[name]
            d = {"scale": int(s), "full_px": [int(w), int(h)], "working_px": [int(ww), int(hw)]}
            if lens_specs and name in lens_specs:
                p = native_pitch_rad(lens_specs[name], w, h)
                if math.isfinite(p):
                    d["native_pitch_deg"] = math.degrees(p)
                    d["working_pitch_deg"] = math.degrees(p) * s
            out[name] = d
        return out


def shortest_baselines(positions_enu_m: dict) -> dict:
    """Station -> distance to its nearest other station [m] (None for a one-station scene)."""
    names = list(positions_enu_m)
    out = {}
    for a in names:
        ds = [float(np.linalg.norm(np.asarray(positions_enu_m[a]) - np.asarray(positions_enu_m[b])))
              for b in names if b != a]
        ds = [d for d in ds if d > 0]
        out[a] = min(ds) if ds else None
    return out


def choose_scales(obs, setting="auto", positions_enu_m: dict | None = None) -> dict:
    """Station -> binning factor for ``setting``: ``"auto"`` (:func:`working_scale`), ``"full"`` (1)
    or an integer factor."""
    out = _choose_scales(obs, setting, positions_enu_m)
    for st in obs.stations:  # frames already binned (an ingest that fused its brackets binned) keep theirs
        b = int(getattr(st, "binned", 1))
        if b > 1 and setting == "auto":
            out[st.name] = b
        elif b > 1 and out[st.name] != b:
            raise InputError(f"station {st.name}: its frames were fused binned x{b} at ingest (observation.json "
                             f"frames[].binned); --working-resolution {setting!r} asks for x{out[st.name]}. "
                             "Use 'auto' or re-ingest with fuse_resolution = \"full\" (allsky ingest --full-fusion)")
    return out


def _choose_scales(obs, setting, positions_enu_m):
    if setting in ("full", 1, None):
        return {s.name: 1 for s in obs.stations}
    if setting != "auto":
        f = int(setting)
        return {s.name: max(1, min(f, min(s.image_shape) // 16)) for s in obs.stations}
    base = shortest_baselines(positions_enu_m if positions_enu_m is not None else obs.positions_enu_m())
    out = {}
    for st in obs.stations:
        h, w = st.image_shape
        out[st.name] = working_scale(st.lens_spec, w, h, base.get(st.name))
    return out


def working_observation(obs, scales: dict):
    """The observation with each station's frames binned by its factor, and the :class:`WorkingView`.

    ``lens_spec`` width and height are those of the binned frames; brackets and the obstacle mask
    keep naming the full-size files (the pipeline reads neither).
    """
    from allsky_core.pipeline.observation import SceneObservation  # noqa: PLC0415

    stations, full, work = [], {}, {}
    for st in obs.stations:
        s = int(scales.get(st.name, 1))
        full[st.name] = tuple(st.image_shape)
        if s == 1:
            stations.append(st)
            work[st.name] = tuple(st.image_shape)
            continue
        if int(getattr(st, "binned", 1)) == s:
            frames = tuple(dataclasses.replace(fr, binned=1) for fr in st.frames)  # fused binned at ingest
        else:
            frames = tuple(dataclasses.replace(fr, image=bin_image(fr.image, s)) for fr in st.frames)
        hh, ww = frames[0].image.shape[:2]
        spec = dict(st.lens_spec, width=int(ww), height=int(hh))
        stations.append(dataclasses.replace(st, frames=frames, lens_spec=spec))
        work[st.name] = (hh, ww)
    view = WorkingView(dict(scales), full, work)
    return SceneObservation(scene=obs.scene, stations=tuple(stations)), view
