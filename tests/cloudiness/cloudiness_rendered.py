"""Scoring the cloudiness estimators on render directories (``docs/formats.md``) against their truth.

Only the scoring reads ``truth/``: the estimator gets the 8-bit image, the
camera (here the true one, standing in for a calibration, so that segmentation
is scored on its own), and the sun from NREL's SPA for the frame time and the
station position in ``observation.json``.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np
from PIL import Image

from allsky_core import Camera
from allsky_core.cloudiness import analyse_cloudiness


@dataclasses.dataclass
class Case:
    name: str
    image: np.ndarray
    camera: Camera
    utc: str
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    cloud_id: np.ndarray
    truth_fraction: dict
    cloud_base_altitude_m: float | None
    clear_image: np.ndarray | None = None


def load_cases(render_dir, name=None, clear_dir=None):
    """One :class:`Case` per station and frame of a render directory."""
    render_dir = pathlib.Path(render_dir)
    cases = []
    for obs_path in sorted(render_dir.glob("*/observation.json")):
        st = obs_path.parent
        obs = json.loads(obs_path.read_text())
        truth = json.loads((st / "truth" / "truth.json").read_text())
        cam = Camera.from_dict(truth["camera"])
        pos = obs["position"]
        for i, (fr, tf) in enumerate(zip(obs["frames"], truth["frames"])):
            img = np.asarray(Image.open(st / fr["image"]).convert("RGB"))
            arrays = np.load(st / "truth" / tf["arrays"])
            bases = [c["base_altitude_m"] for c in tf.get("clouds", [])]
            clear = None
            if clear_dir is not None:
                cpath = pathlib.Path(clear_dir) / st.name / fr["image"]
                clear = np.asarray(Image.open(cpath).convert("RGB"))
            cases.append(Case(
                name=f"{name or render_dir.name}/{st.name}/{i}", image=img, camera=cam, utc=fr["utc"],
                latitude_deg=pos["latitude_deg"], longitude_deg=pos["longitude_deg"], altitude_m=pos["altitude_m"],
                cloud_id=arrays["cloud_id"], truth_fraction=tf["cloud_fraction"],
                cloud_base_altitude_m=float(np.median(bases)) if bases else None, clear_image=clear,
            ))
    return cases


def score_case(case: Case, method: str, **params) -> dict:
    """Pixel accuracy and cloud-fraction errors of one method on one case."""
    if method == "csl":
        if case.clear_image is None:
            raise ValueError(f"{case.name}: csl needs a clear render")
        params = {"clear_reference": case.clear_image, **params}
    base = case.cloud_base_altitude_m or 1500.0
    res = analyse_cloudiness(
        case.image, case.camera, method=method, utc=case.utc, latitude_deg=case.latitude_deg,
        longitude_deg=case.longitude_deg, station_altitude_m=case.altitude_m,
        cloud_base_altitude_m=base, **params,
    )
    cid = case.cloud_id
    truth_cloud = cid > 0
    scored = res.masks.valid & (cid >= 0)
    pred = res.segmentation.cloud
    acc = float((pred == truth_cloud)[scored].mean())
    out = {
        "case": case.name, "method": method, "accuracy": acc, "threshold": res.segmentation.threshold,
        "n_scored": int(scored.sum()), "n_sun_masked": int(res.masks.sun.sum()),
        "false_cloud": float((pred & ~truth_cloud)[scored].mean()),
        "missed_cloud": float((~pred & truth_cloud)[scored].mean()),
    }
    for d in ("pixel_count", "area", "solid_angle"):
        est = res.fractions[d].cloud_fraction
        tru = case.truth_fraction.get(d)
        out[f"cf_{d}"] = est
        out[f"truth_{d}"] = tru
        out[f"err_{d}"] = None if tru is None else est - tru
        out[f"sigma_{d}"] = res.fractions[d].sigma_in_doubt
        out[f"doubt_bounds_{d}"] = res.fractions[d].doubt_bounds
    out["okta"] = res.okta
    return out
