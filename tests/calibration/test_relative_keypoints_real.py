"""The keypoint relative heading on the real WAHRSIS pair (the 8x downscaled copies in tests/data/wahrsis).

No truth for this moment: the three exposures of one bracket are three looks at the same clouds,
so their relative headings must agree within their sigmas; and the fit must beat the two sun
headings (sigma 3.8 deg each, 5.4 deg for their difference) and agree with them as the pipeline's
pair step requires (misclosure within 3 combined sigmas). Tolerances fixed before the run.
"""

import math
import pathlib
import sys
import tomllib

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "campaign"))

from wahrsis_data import CAMPAIGN, SMALL

UTC = "2015-10-29T04:58:01Z"
EXPOSURES = ("low", "med", "high")


@pytest.fixture(scope="module")
def pair():
    import pymap3d

    from allsky_core.calibration import auto_calibrate
    from allsky_core.io import read_image

    camp = tomllib.loads(CAMPAIGN.read_text())
    s3, s4 = camp["stations"]
    lat, lon, alt = s3["latitude_deg"], s3["longitude_deg"], s3["altitude_m"]
    o = s4["offset"]
    pos = {"wahrsis3": (lat, lon, alt),
           "wahrsis4": tuple(float(v) for v in pymap3d.enu2geodetic(o["east_m"], o["north_m"], o["up_m"], lat, lon,
                                                                     alt))}
    img = {(c, e): read_image(SMALL / c / f"2015-10-29-12-58-01-{c}-{e}.jpg") for c in pos for e in EXPOSURES}
    cals = {}
    for c in pos:
        im = img[c, "med"]
        spec = {"projection": "equisolid", "fov_deg": 180.0, "width": im.shape[1], "height": im.shape[0]}
        cals[c] = auto_calibrate(im, spec, UTC, *pos[c], require_heading=False)
    return pos, img, cals


@pytest.fixture(scope="module")
def relative(pair):
    from allsky_core.calibration.relative_keypoints import heading_from_keypoints

    pos, img, cals = pair
    h3, h4 = (cals[c].camera.mount.heading_deg for c in ("wahrsis3", "wahrsis4"))
    out = {}
    for e in EXPOSURES:
        r = heading_from_keypoints(img["wahrsis4", e], cals["wahrsis4"], img["wahrsis3", e], cals["wahrsis3"],
                                   pos["wahrsis4"], pos["wahrsis3"], segmentation="clear_sky_colour", utc=UTC,
                                   partner_heading_sigma_deg=0.0, partner_name="wahrsis3")
        out[e] = (h4 + r.turn_deg - h3, r.sigma_turn_deg, r)
    return out, (h3, h4, cals["wahrsis3"].sigma("heading_deg"), cals["wahrsis4"].sigma("heading_deg"))


def test_exposures_agree_within_their_sigmas(relative):
    out, _ = relative
    for i, a in enumerate(EXPOSURES):
        for b in EXPOSURES[i + 1:]:
            (ra, sa, _), (rb, sb, _) = out[a], out[b]
            assert abs(ra - rb) < 1.96 * math.hypot(sa, sb), (a, b, ra, sa, rb, sb)


def test_the_fit_beats_and_agrees_with_the_suns(relative):
    out, (h3, h4, s3, s4) = relative
    sun_rel, sun_sigma = h4 - h3, math.hypot(s3, s4)
    for e, (rel, sigma, r) in out.items():
        assert sigma < sun_sigma / 3.0, (e, sigma)
        assert abs(rel - sun_rel) < 3.0 * math.hypot(sun_sigma, sigma), (e, rel, sun_rel)
        assert r.diagnostics["n_blocks"] >= 3 and r.diagnostics["n_inliers"] >= 30
