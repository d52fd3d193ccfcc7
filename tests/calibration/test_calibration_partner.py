"""A station's heading from a partner's view of the same clouds (analytic skies, no Mitsuba).

Box clouds drawn exactly (``geometry_skysim.render_boxes``) from two stations 500 m apart;
station B's true heading is turned, its calibration starts at the compass's 0 deg.
"""

import math
import sys
from pathlib import Path

import numpy as np
import pymap3d
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))

import geometry_skysim as sky  # noqa: E402
from allsky_core import Camera, Mount  # noqa: E402
from allsky_core.calibration import Calibration  # noqa: E402
from allsky_core.calibration.relative import _tilted, fit_turn, heading_from_partner, turn_tilt_sigma  # noqa: E402
from allsky_core.errors import DegenerateGeometryError, ImageShapeError, NoDetectionError  # noqa: E402

SITE = (53.33, -9.90, 20.0)
B_ENU = np.array([500.0, 0.0, 0.0])
TRUE_HEADING_B = 2.5


def pos(e, n, u=0.0):
    return pymap3d.enu2geodetic(e, n, u, *SITE)


def _rz(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), math.sin(a), 0.0], [-math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


def test_fit_turn_recovers_a_turn_and_rejects_outliers():
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(-3000, 3000, 200), rng.uniform(-3000, 3000, 200), rng.uniform(800, 3000, 200)])
    ra = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    rb = pts - B_ENU
    rb /= np.linalg.norm(rb, axis=1, keepdims=True)
    rb_seen = rb @ _rz(-1.7).T  # B's calibration has its azimuths 1.7 deg short
    bad = rng.choice(200, 20, replace=False)
    rb_seen[bad] = rb_seen[bad] @ _rz(8.0).T @ np.array([[1, 0, 0], [0, 0.98, -0.2], [0, 0.2, 0.98]]).T
    rb_seen /= np.linalg.norm(rb_seen, axis=1, keepdims=True)
    turn, sigma, inl, res = fit_turn(ra, rb_seen, B_ENU, math.radians(0.1))
    assert turn == pytest.approx(1.7, abs=1e-6)
    assert sigma < 1e-6  # exact rays
    assert not inl[bad].any()
    assert inl.sum() >= 175
    assert np.abs(res[inl]).max() < 1e-8


def boxes():
    rng = np.random.default_rng(5)
    out = []
    for ce, cn, base, width in ((-900.0, -800.0, 1500.0, 800.0), (-1900.0, 1500.0, 3000.0, 1200.0),
                                (1200.0, 900.0, 1200.0, 700.0), (400.0, -1800.0, 2200.0, 900.0)):
        for _ in range(4):
            w = rng.uniform(0.3, 0.6, 2) * width
            o = rng.uniform(-0.5, 0.5, 2) * (width - w)
            top = base + rng.uniform(0.3, 0.8) * width
            out.append(([ce + o[0] - w[0] / 2, cn + o[1] - w[1] / 2, base],
                        [ce + o[0] + w[0] / 2, cn + o[1] + w[1] / 2, top]))
    return out


@pytest.fixture(scope="module")
def pair():
    cam_a = sky.camera("equidistant", 256)
    cam_b_true = sky.camera("equidistant", 256, heading_deg=TRUE_HEADING_B)
    bx = boxes()
    return cam_a, sky.render_boxes(cam_a, [0, 0, 0], bx, ss=2), sky.render_boxes(cam_b_true, B_ENU, bx, ss=2)


def compass_calibration(cam: Camera, sigma_deg=1.0):
    names = ("cx", "cy", "f_px", "heading_deg", "tilt_east_deg", "tilt_north_deg")
    cov = np.diag([0.1, 0.1, 0.2, sigma_deg**2, 0.01, 0.01])
    lens = cam.lens
    return Calibration(cam, "auto", names, np.array([lens.cx, lens.cy, lens.f_px, 0.0, 0.0, 0.0]), cov,
                       diagnostics={"heading_source": "compass (sun hidden)"})


def test_heading_from_partner_recovers_the_turn(pair):
    cam_a, img_a, img_b = pair
    cal_b = compass_calibration(sky.camera("equidistant", 256))
    r = heading_from_partner(img_b, cal_b, img_a, cam_a, pos(*B_ENU), SITE, partner_name="A",
                             partner_heading_sigma_deg=0.1)
    err = (r.heading_deg - TRUE_HEADING_B + 180) % 360 - 180
    assert abs(err) < 0.1, r.diagnostics
    assert r.turn_deg == pytest.approx(r.heading_deg, abs=1e-9)
    assert abs(err) < 3 * r.sigma_deg
    assert r.sigma_deg >= 0.1  # the partner's heading error passes on
    assert len(r.diagnostics["rounds"]) >= 2  # outline tracks need more than one round
    assert abs(r.diagnostics["rounds"][-1]["turn_deg"]) < abs(r.diagnostics["rounds"][0]["turn_deg"])
    cal = r.calibration
    assert isinstance(cal, Calibration)
    assert cal.camera.mount.heading_deg == pytest.approx(r.heading_deg)
    assert cal.sigma("heading_deg") == pytest.approx(r.sigma_deg)
    assert cal.diagnostics["heading_source"].startswith("partner A")
    assert cal.camera.lens == cal_b.camera.lens
    # the turned camera sees the boxes where the true one does
    d = np.array([[0.3, 0.2, 0.93]])
    d /= np.linalg.norm(d)
    true_px, _ = sky.camera("equidistant", 256, heading_deg=TRUE_HEADING_B).project(d)
    got_px, _ = cal.camera.project(d)
    assert np.linalg.norm(true_px - got_px) < 0.3


def test_heading_from_partner_keeps_a_plain_camera_plain(pair):
    cam_a, img_a, img_b = pair
    r = heading_from_partner(img_b, sky.camera("equidistant", 256, heading_deg=1.0), img_a, cam_a, pos(*B_ENU), SITE)
    assert isinstance(r.calibration, Camera)
    assert abs(r.heading_deg - TRUE_HEADING_B) < 0.1
    assert r.diagnostics["partner_heading_sigma_deg"] == 0.0


def test_heading_from_partner_bad_input(pair):
    cam_a, img_a, img_b = pair
    cam_b = sky.camera("equidistant", 256)
    with pytest.raises(DegenerateGeometryError):
        heading_from_partner(img_b, cam_b, img_a, cam_a, SITE, SITE)
    with pytest.raises(ImageShapeError, match="partner_image"):
        heading_from_partner(img_b, cam_b, img_a[:128], cam_a, pos(*B_ENU), SITE)
    clear = np.zeros_like(img_a)
    clear[...] = sky.SKY.astype(np.uint8)
    with pytest.raises(NoDetectionError, match="partner_image"):
        heading_from_partner(img_b, cam_b, clear, cam_a, pos(*B_ENU), SITE)
    # one cloud's outline cannot fix a heading
    with pytest.raises(NoDetectionError, match="cloud"):
        heading_from_partner(img_b, cam_b, img_a, cam_a, pos(*B_ENU), SITE, min_clouds=5)


def _fake_evaluate(g):
    """An ``evaluate`` for ``relative._solve`` whose round leaves the turn ``g(T)``."""
    from allsky_core.calibration.relative import _Round

    z = np.zeros((0, 3))

    def evaluate(t):
        return _Round(float(t), float(g(t)), 0.1, np.zeros(0, bool), np.zeros(0), z, z, np.zeros(0, int), np.zeros(0))
    return evaluate


def test_turn_search_converges_where_the_plain_step_alternates():
    from allsky_core.calibration.relative import BRACKET_TOLERANCE_DEG, _solve

    # A continuous turn left, measured at 90 %: the plain step converges, no bracket is needed.
    r = _solve(_fake_evaluate(lambda t: 0.9 * (-7.0 - t)), 0.0, 0.02, 10)
    assert r["converged"] and r["turn_deg"] == pytest.approx(-7.0, abs=0.03)
    assert r["sigma_fixed_point_deg"] < 0.02 and "bracket_deg" not in r
    # Two branches, each pointing into the other (the real pair's long exposure: matched with B
    # turned above -7.5 deg the clouds say -9.5, below it -5.8): the plain step T + g(T) alternates
    # between -9.5 and -5.8 for ever; the bracket closes on the jump at -7.5 and its sigma is half
    # the two sides' disagreement.
    jump = _fake_evaluate(lambda t: (-9.5 - t) if t > -7.5 else (-5.8 - t))
    r = _solve(jump, 0.0, 0.02, 20)
    assert r["converged"] and abs(r["bracket_deg"][1] - r["bracket_deg"][0]) < BRACKET_TOLERANCE_DEG
    assert r["turn_deg"] == pytest.approx(-7.5, abs=0.1)
    assert r["sigma_fixed_point_deg"] == pytest.approx(0.5 * 3.7, abs=0.01) and r["jump"]
    # Out of rounds before the bracket closes: an estimate inside the bracket, flagged.
    r = _solve(jump, 0.0, 0.02, 4)
    assert not r["converged"] and r["bracket_deg"][0] <= r["turn_deg"] <= r["bracket_deg"][1]


def test_heading_from_partner_starts_enter_the_sigma(pair):
    cam_a, img_a, img_b = pair
    cal_b = compass_calibration(sky.camera("equidistant", 256))
    one = heading_from_partner(img_b, cal_b, img_a, cam_a, pos(*B_ENU), SITE, partner_name="A")
    three = heading_from_partner(img_b, cal_b, img_a, cam_a, pos(*B_ENU), SITE, partner_name="A",
                                 starts_deg=(-2.0, 0.0, 2.0))
    d = three.diagnostics
    assert len(d["starts"]) == 3 and d["converged"]
    turns = np.array([s["turn_deg"] for s in d["starts"]])
    assert three.turn_deg == pytest.approx(float(turns.mean()))
    assert d["sigma_starts_deg"] == pytest.approx(float(turns.std()))
    assert three.sigma_turn_deg >= d["sigma_starts_deg"]
    # rendered boxes: every start finds the same turn, near the truth
    assert np.ptp(turns) < 0.3
    assert abs(three.heading_deg - TRUE_HEADING_B) < 3 * three.sigma_deg + 0.2
    assert abs(three.turn_deg - one.turn_deg) < 0.3


def _tilt_pair(n=300, seed=3):
    rng = np.random.default_rng(seed)
    b = np.array([400.0, 150.0, 0.0])
    pts = np.column_stack([rng.uniform(-2500, 2500, n), rng.uniform(-2500, 2500, n), rng.uniform(900, 1400, n)])
    ra = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    qb = pts - b
    rb = qb / np.linalg.norm(qb, axis=1, keepdims=True)
    return ra, rb, b


def test_the_turns_tilt_sigma_is_its_tilt_derivative_times_the_tilt_sigma():
    ra, rb, b = _tilt_pair()
    thr = np.full(len(ra), math.radians(0.5))
    assert abs(fit_turn(ra, rb, b, thr, max_turn_deg=2.0, step_deg=0.01)[0]) < 0.01
    # a tilt of B's camera the fit does not know turns its answer by the derivative the sigma uses
    turn_e = fit_turn(ra, _tilted(rb, 1.0, 0.0), b, thr, max_turn_deg=2.0, step_deg=0.01)[0]
    turn_n = fit_turn(ra, _tilted(rb, 0.0, 1.0), b, thr, max_turn_deg=2.0, step_deg=0.01)[0]
    s = turn_tilt_sigma(ra, rb, b, thr, tilt_cov_b=np.diag([1.5, 1.5]))
    assert s == pytest.approx(math.hypot(turn_e, turn_n) * math.sqrt(1.5), rel=0.2)
    assert s > 0.05
    assert turn_tilt_sigma(ra, rb, b, thr) == 0.0
    both = turn_tilt_sigma(ra, rb, b, thr, tilt_cov_a=np.diag([1.5, 1.5]), tilt_cov_b=np.diag([1.5, 1.5]))
    assert both > s
    # a tilt measured to a tenth of a degree (a horizon) adds a tenth as much
    assert turn_tilt_sigma(ra, rb, b, thr, tilt_cov_b=np.diag([0.015, 0.015])) == pytest.approx(s / 10.0, rel=0.2)
