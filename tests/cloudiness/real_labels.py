"""The real WAHRSIS 3/4 pair with its hand labels (``tests/data/wahrsis/labels/``): images, cameras, label maps.

Images are taken from the full-size originals (``../shared/real/wahrsis`` from the repository
root) reduced 8× while decoding (JPEG DCT scaling) when they are present, and from the committed
8× copies otherwise; either way they have the labels' size (648 × 432 and 750 × 500).

The cameras come from :func:`allsky_core.calibration.auto_calibrate` (equisolid, FOV 180°) on the
``high`` exposure: its image circle gives the principal point and scale; the sun, verified in the
``high`` frame (wahrsis3) or in the ``low``/``med`` frames of the same bracket passed as extra
frames (wahrsis4, whose ``high`` sun blooms into one 6000 px blob), gives the heading and tilt.
"""

from __future__ import annotations

import functools
import json
import pathlib

import numpy as np
from PIL import Image

ROOT = pathlib.Path(__file__).resolve().parents[2]
COPIES = ROOT / "tests" / "data" / "wahrsis"
LABELS = COPIES / "labels"
ORIGINALS = ROOT.parent / "shared" / "real" / "wahrsis"
STATIONS = ("wahrsis3", "wahrsis4")
UTC = "2015-10-29T04:58:01Z"
LATITUDE_DEG = 1.0 + 20.0 / 60.0 + 35.0 / 3600.0
LONGITUDE_DEG = 103.0 + 40.0 / 60.0 + 49.9 / 3600.0
ALTITUDE_M = {"wahrsis3": 59.0, "wahrsis4": 59.0 - 8.04}
#: Label codes of :func:`label_map`.
UNLABELLED, SKY, CLOUD, OBSTACLE = 0, 1, 2, 3
CLASS_NAMES = {SKY: "sky", CLOUD: "cloud", OBSTACLE: "obstacle"}


def _path(station, exposure):
    name = f"{station}/2015-10-29-12-58-01-{station}-{exposure}.jpg"
    return (ORIGINALS / name, True) if (ORIGINALS / name).exists() else (COPIES / name, False)


@functools.lru_cache(maxsize=8)
def load_image(station: str, exposure: str = "med") -> np.ndarray:
    """uint8 (H, W, 3) image at the labels' size; read-only."""
    path, full = _path(station, exposure)
    with Image.open(path) as im:
        if full:
            im.draft("RGB", (im.width // 8, im.height // 8))
            if im.width != _size(station)[0]:
                im = im.convert("RGB").resize(_size(station), Image.LANCZOS)
        arr = np.asarray(im.convert("RGB"))
    assert arr.shape[:2] == _size(station)[::-1], (path, arr.shape)
    arr.setflags(write=False)
    return arr


def source(station: str) -> str:
    """``"original"`` or ``"copy"``: where :func:`load_image` reads from."""
    return "original" if _path(station, "med")[1] else "copy"


@functools.lru_cache(maxsize=2)
def labels(station: str) -> dict:
    return json.loads((LABELS / f"{station}-med.json").read_text())


def _size(station):
    d = labels(station)
    return (d["width"], d["height"])


@functools.lru_cache(maxsize=2)
def label_map(station: str):
    """(codes (H, W) uint8, circumsolar (H, W) bool) from the label boxes; read-only."""
    d = labels(station)
    codes = np.zeros((d["height"], d["width"]), np.uint8)
    circ = np.zeros(codes.shape, bool)
    for key, code in (("sky", SKY), ("circumsolar_sky", SKY), ("cloud", CLOUD), ("obstacle", OBSTACLE)):
        for u0, v0, u1, v1 in d[key]:
            box = (slice(v0, v1 + 1), slice(u0, u1 + 1))
            assert not ((codes[box] != 0) & (codes[box] != code)).any(), (station, key, (u0, v0, u1, v1))
            codes[box] = code
            if key == "circumsolar_sky":
                circ[box] = True
    codes.setflags(write=False)
    circ.setflags(write=False)
    return codes, circ


@functools.lru_cache(maxsize=2)
def camera(station: str):
    """The station's camera from :func:`auto_calibrate` on its bracket (see the module docstring)."""
    from allsky_core.calibration.auto import auto_calibrate
    from allsky_core.errors import NoDetectionError

    hi = load_image(station, "high")
    h, w = hi.shape[:2]
    spec = {"projection": "equisolid", "fov_deg": 180.0, "width": w, "height": h}
    args = (spec, UTC, LATITUDE_DEG, LONGITUDE_DEG, ALTITUDE_M[station])
    try:
        return auto_calibrate(hi, *args).camera
    except NoDetectionError:
        extra = [(load_image(station, e), UTC) for e in ("med", "low")]
        for frames in (extra[:1], extra[1:]):
            try:
                return auto_calibrate(hi, *args, extra_frames=frames).camera
            except NoDetectionError:
                continue
        raise


def sun(station: str):
    """Sun zenith angle and azimuth at the station [deg]."""
    from allsky_core.cloudiness import sun_position

    return sun_position(UTC, LATITUDE_DEG, LONGITUDE_DEG, ALTITUDE_M[station])


if __name__ == "__main__":
    for s in STATIONS:
        codes, circ = label_map(s)
        print(s, source(s), {CLASS_NAMES[c]: int((codes == c).sum()) for c in (SKY, CLOUD, OBSTACLE)},
              "circumsolar", int(circ.sum()), camera(s))


#: Segmentation methods scored on the real pair (``csl`` needs a clear-sky library, which a field
#: team at a new site does not have).
REAL_METHODS = ("hsv_thesis", "rbr", "hyta", "clear_sky_fit", "clear_sky_colour")


@functools.lru_cache(maxsize=4)
def obstacles(station: str):
    """The station's :class:`ObstacleMask` from the three exposures of its bracket."""
    from allsky_core.cloudiness import obstacle_mask_from_images

    return obstacle_mask_from_images([load_image(station, e) for e in ("low", "med", "high")], camera(station))


def classify(station: str, method: str, *, use_obstacles: bool = True, **params):
    """(prediction codes (H, W): 0 unclassified, SKY, CLOUD, OBSTACLE; CloudinessResult) of the med image."""
    from allsky_core.cloudiness import analyse_cloudiness

    obs = obstacles(station).mask if use_obstacles else None
    res = analyse_cloudiness(load_image(station), camera(station), method=method, zenith_max_deg=90.0, utc=UTC,
                             latitude_deg=LATITUDE_DEG, longitude_deg=LONGITUDE_DEG,
                             station_altitude_m=ALTITUDE_M[station], obstacles=obs, **params)
    pred = np.zeros(res.masks.valid.shape, np.uint8)
    pred[res.masks.valid] = SKY
    pred[res.segmentation.cloud] = CLOUD
    if obs is not None:
        pred[obs & ~res.masks.horizon] = OBSTACLE
    return pred, res


def score(station: str, method: str, *, use_obstacles: bool = True, **params) -> dict:
    """Accuracy on the hand labels, per class and overall, and cloud fractions, of one method.

    ``sky``/``circumsolar``/``cloud``/``obstacle``: share of that class's labelled pixels predicted
    as that class (the sun's glare mask leaves a few unclassified: they count as wrong);
    ``overall``: share of all labelled pixels right; ``balanced``: mean of the sky, cloud and
    obstacle accuracies; ``sky_cloud``: mean of the sky and cloud accuracies (the segmentation's
    own job); ``cf_pixel_90``/``cf_solid_angle_70``: cloud fraction by pixel count over the whole
    usable sky, and by solid angle within 70 deg of the zenith.
    """
    from allsky_core.cloudiness import cloud_fraction

    codes, circ = label_map(station)
    pred, res = classify(station, method, use_obstacles=use_obstacles, **params)
    out = {"station": station, "method": method, "obstacles": use_obstacles}
    sky = (codes == SKY) & ~circ
    out["sky"] = float((pred[sky] == SKY).mean())
    out["circumsolar"] = float((pred[circ] == SKY).mean())
    out["cloud"] = float((pred[codes == CLOUD] == CLOUD).mean())
    out["obstacle"] = float((pred[codes == OBSTACLE] == OBSTACLE).mean())
    lab = codes > 0
    out["overall"] = float((pred[lab] == codes[lab]).mean())
    all_sky = codes == SKY
    out["sky_all"] = float((pred[all_sky] == SKY).mean())
    out["sky_cloud"] = 0.5 * (out["sky_all"] + out["cloud"])
    out["balanced"] = (out["sky_all"] + out["cloud"] + out["obstacle"]) / 3.0
    out["cf_pixel_90"] = res.fractions["pixel_count"].cloud_fraction
    zen, _ = camera(station).zenith_azimuth_maps()
    with np.errstate(invalid="ignore"):
        v70 = res.masks.valid & (zen <= np.radians(70.0))
    out["cf_solid_angle_70"] = cloud_fraction(res.segmentation.cloud, v70, definition="solid_angle",
                                              camera=camera(station)).cloud_fraction
    return out
