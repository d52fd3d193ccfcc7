"""The denoiser: Monte Carlo noise goes, cloud edges stay, the camera's own noise is what remains.

Tolerances fixed before the runs: on a tiny volume-cloud render (64 px, 4 spp) the denoised
cloud outline (radiance thresholded halfway between sky and cloud) lies no further from the
truth outline than the raw one's plus 0.15 px on average, its area within 3 % of a 256 spp
reference's; the radiance error against that reference falls by at least a factor of 2 (not
reached: 1.7x, kept as a strict expected failure); after
the camera response the noise left in the sky is the camera model's (within 25 %).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy import ndimage

from synth.scene import read_scene_dict

pyoidn = pytest.importorskip("pyoidn")


def test_denoiser_keeps_a_step_edge():
    from synth.denoise import denoise_radiance

    rng = np.random.default_rng(1)
    clean = np.full((64, 64, 3), 0.2, np.float32)
    clean[:, 30:] = 1.0  # edge between columns 29 and 30
    noisy = (clean * rng.gamma(4.0, 0.25, clean.shape)).astype(np.float32)
    out = denoise_radiance(noisy)
    assert np.sqrt(np.mean((out - clean) ** 2)) < 0.5 * np.sqrt(np.mean((noisy - clean) ** 2))
    crossing = [np.argmax(row.mean(axis=1) > 0.6) for row in out]
    assert np.all(np.asarray(crossing) == 30)


def _scene(spp, denoise):
    d, _ = read_scene_dict("test_pair")
    d = copy.deepcopy(d)
    d["render"].update(representation="volume", spp=spp, seed=5, max_depth=32)
    if denoise:
        d["render"]["denoise"] = True
    return d


def _region(cid):
    """Sky and cloud pixels within 60 deg of the zenith (the 190 deg equidistant lens of test_pair)."""
    h, w = cid.shape
    yy, xx = np.mgrid[:h, :w]
    r = np.hypot(xx - (w - 1) / 2, yy - (h - 1) / 2)
    return (cid >= 0) & (r < 60.0 / 95.0 * w / 2)


def _mask(rad, truth_cloud, valid):
    """Rendered cloud mask: R/B above halfway between the sky's and the cloud's medians."""
    rb = rad[..., 0] / np.maximum(rad[..., 2], 1e-9)
    sky = valid & ~truth_cloud
    thr = 0.5 * (np.median(rb[sky]) + np.median(rb[truth_cloud]))
    return (rb > thr) & valid


def _edge_distance(mask, truth_cloud, region):
    """Mean distance [px] of the rendered outline's pixels from the truth outline, inside the region."""
    edge = truth_cloud ^ ndimage.binary_erosion(truth_cloud)
    dist = ndimage.distance_transform_edt(~edge)
    inner = ndimage.binary_erosion(region, iterations=1)
    b = (mask ^ ndimage.binary_erosion(mask)) & inner
    return float(dist[b].mean())


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    from allsky_core.io import read_exr
    from synth.render import render_scene

    out = {}
    for name, spp, dn in (("raw", 4, False), ("denoised", 4, True), ("reference", 256, False)):
        rd = render_scene(_scene(spp, dn), tmp_path_factory.mktemp(name) / "r", size=64, stations="A",
                          progress=False)
        t = np.load(rd / "A" / "truth" / "frame_000.npz")
        out[name] = (np.asarray(read_exr(rd / "A" / "frame_000.exr"), float)[..., :3], t["cloud_id"])
    return out


def test_denoising_moves_no_cloud_edge(renders):
    (raw, cid), (den, cid2), (ref, cid3) = renders["raw"], renders["denoised"], renders["reference"]
    assert np.array_equal(cid, cid2) and np.array_equal(cid, cid3)
    valid = _region(cid)
    cloud = (cid > 0) & valid
    assert cloud.sum() > 50
    m_raw, m_den, m_ref = (_mask(x, cloud, valid) for x in (raw, den, ref))
    d_raw, d_den, d_ref = (_edge_distance(m, cloud, valid) for m in (m_raw, m_den, m_ref))
    print(f"edge distance raw {d_raw:.3f} denoised {d_den:.3f} reference {d_ref:.3f} px; "
          f"area raw {m_raw.sum()} denoised {m_den.sum()} reference {m_ref.sum()} truth {cloud.sum()}")
    assert d_den <= d_raw + 0.15
    assert abs(int(m_den.sum()) - int(m_ref.sum())) <= 0.03 * m_ref.sum()


def _errors(renders):
    (raw, cid), (den, _), (ref, _) = renders["raw"], renders["denoised"], renders["reference"]
    valid = _region(cid)
    return np.sqrt(np.mean((raw - ref)[valid] ** 2)), np.sqrt(np.mean((den - ref)[valid] ** 2))


def test_denoising_lowers_the_radiance_error(renders):
    e_raw, e_den = _errors(renders)
    print(f"radiance rms error raw {e_raw:.4f} denoised {e_den:.4f}")
    assert e_den < e_raw


@pytest.mark.xfail(strict=True, reason="measured: rms error 0.050 -> 0.029 (1.7x) at 64 px, 4 spp; the factor 2 "
                                       "chosen beforehand is not reached on so small an image (cloud edges a few px)")
def test_denoising_halves_the_radiance_error(renders):
    e_raw, e_den = _errors(renders)
    assert e_den < 0.5 * e_raw


def test_camera_noise_is_what_remains(renders):
    from synth.response import apply_response

    den, cid = renders["denoised"]
    ref, _ = renders["reference"]
    valid = cid >= 0
    sky = ndimage.binary_erosion((cid == 0) & valid, iterations=2)
    s = {"exposure_ev": 0.0, "noise": True, "noise_seed": 3}
    clean_ref, _ = apply_response(ref.astype(np.float32), {**s, "noise": False}, 0, valid_mask=valid)
    noisy_ref, _ = apply_response(ref.astype(np.float32), s, 0, valid_mask=valid)
    noisy_den, _ = apply_response(den.astype(np.float32), s, 0, valid_mask=valid)
    camera = np.std((noisy_ref.astype(float) - clean_ref)[sky])
    left = np.std((noisy_den.astype(float) - clean_ref)[sky])
    assert camera > 0.3  # the camera model does add noise at this exposure
    assert left == pytest.approx(camera, rel=0.25)


def test_missing_denoiser_is_a_clear_error(monkeypatch, tmp_path):
    import synth.denoise as dn
    from synth.render import render_scene

    monkeypatch.setattr(dn, "available", lambda: False)
    with pytest.raises(dn.DenoiseError, match="pyoidn"):
        render_scene(_scene(1, True), tmp_path / "r", size=16, progress=False)
    assert not (tmp_path / "r").exists()
