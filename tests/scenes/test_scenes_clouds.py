"""Cumulus meshes, density grids and random cloud fields."""

from __future__ import annotations

import math

import numpy as np
import pytest

from synth.clouds import CloudError, cumulus_mesh, density_grid, place_field
from synth.scene import CloudField


def winding_number(mesh, points):
    """Generalised winding number of a closed mesh at points (1 inside, 0 outside).

    Jacobson, Kavan and Sorkine-Hornung (2013), Robust inside-outside segmentation
    using generalized winding numbers, ACM TOG 32(4). doi:10.1145/2461912.2461916
    """
    tri = mesh.vertices[mesh.faces]
    out = np.empty(len(points))
    for i, p in enumerate(points):
        a, b, c = (tri[:, k] - p for k in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        num = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", b, c) * la + np.einsum(
            "ij,ij->i", c, a
        ) * lb
        out[i] = np.sum(2 * np.arctan2(num, den)) / (4 * np.pi)
    return out


@pytest.mark.parametrize(
    "seed, base, top, width",
    [(0, 1000.0, 1800.0, 900.0), (3, 1500.0, 1700.0, 2000.0), (7, 800.0, 3800.0, 500.0)],
)
def test_mesh_watertight_flat_base_and_box(seed, base, top, width):
    g = cumulus_mesh((120.0, -40.0), base, top, width, seed=seed)
    m = g.mesh
    assert m.is_watertight
    assert m.is_winding_consistent
    assert m.volume > 0  # outward normals
    z = m.vertices[:, 2]
    assert z.min() == base  # exactly the base altitude
    assert z.max() == pytest.approx(top, abs=1e-6)
    lo, hi = m.bounds
    assert hi[0] - lo[0] == pytest.approx(width, rel=1e-9)
    assert hi[1] - lo[1] == pytest.approx(width, rel=1e-9)
    assert (lo[:2] + hi[:2]) / 2 == pytest.approx([120.0, -40.0], abs=1e-6)
    # The base is flat: a broad set of vertices lies exactly on the plane,
    # and the faces there are horizontal with the normal pointing down.
    on_base = z == base
    assert on_base.sum() > 20
    base_faces = np.all(on_base[m.faces], axis=1)
    assert base_faces.sum() > 20
    assert np.all(m.face_normals[base_faces][:, 2] < -0.999)
    # A cauliflower top: the top is well narrower than the base is wide.
    upper = m.vertices[z > base + 0.9 * (top - base)]
    assert np.ptp(upper[:, 0]) < 0.8 * width


def test_mesh_deterministic_per_seed():
    a = cumulus_mesh((0, 0), 1000.0, 1600.0, 700.0, seed=5).mesh
    b = cumulus_mesh((0, 0), 1000.0, 1600.0, 700.0, seed=5).mesh
    c = cumulus_mesh((0, 0), 1000.0, 1600.0, 700.0, seed=6).mesh
    assert np.array_equal(a.vertices, b.vertices)
    assert a.vertices.shape != c.vertices.shape or not np.array_equal(a.vertices, c.vertices)


def test_mesh_rejects_bad_box():
    with pytest.raises(CloudError, match=r"top_z_m \(900\) must be above base_z_m \(1000\)"):
        cumulus_mesh((0, 0), 1000.0, 900.0, 500.0)


def _lower_edge(g):
    """Flat-base share of the plan view's convex hull, and height of the widest extent / thickness [-]."""
    from scipy.spatial import ConvexHull

    m = g.mesh
    z = m.vertices[:, 2]
    on_base = np.all(z[m.faces] == g.base_z_m, axis=1)
    base_area = m.area_faces[on_base].sum()
    plan_area = ConvexHull(m.vertices[:, :2]).volume
    edges = np.linspace(g.base_z_m, g.top_z_m, 21)
    spans = [np.ptp(m.vertices[(z >= lo) & (z < hi), 0]) for lo, hi in zip(edges[:-1], edges[1:])]
    widest = (edges[int(np.argmax(spans))] - g.base_z_m) / (g.top_z_m - g.base_z_m)
    return base_area / plan_area, widest


@pytest.mark.parametrize("seed", [1, 2, 3, 14])
def test_base_rounding_squares_the_lower_edge(seed):
    """``base_rounding = 0`` cuts the body spheres at their equators: a wider flat base, widest near it;
    the default (0.5) lies between the undercut (1) and the square edge."""
    rounded = cumulus_mesh((0, 0), 1000.0, 1700.0, 800.0, seed=seed, base_rounding=1.0)
    default = cumulus_mesh((0, 0), 1000.0, 1700.0, 800.0, seed=seed)
    square = cumulus_mesh((0, 0), 1000.0, 1700.0, 800.0, seed=seed, base_rounding=0.0)
    f1, w1 = _lower_edge(rounded)
    fd, wd = _lower_edge(default)
    f0, w0 = _lower_edge(square)
    assert square.mesh.is_watertight and square.mesh.vertices[:, 2].min() == 1000.0
    assert np.ptp(square.mesh.vertices[:, 0]) == pytest.approx(800.0)
    assert f1 < 0.3 and f0 > 0.85  # the flat base: a small disc -> most of the plan view
    assert w1 > 0.15 and w0 < 0.1  # the undercut's widest extent lies well above the base
    assert 0.7 < fd < f0 and w0 < wd <= w1  # the default: a nearly horizontal base over most of the plan view


def test_base_rounding_out_of_range_raises():
    with pytest.raises(CloudError, match=r"base_rounding: expected a fraction in \[0, 1\], got 1.2"):
        cumulus_mesh((0, 0), 1000.0, 1600.0, 700.0, base_rounding=1.2)


def test_field_passes_base_rounding():
    f = CloudField(count=3, extent_m=6000.0, width_m=(400.0, 600.0), seed=2, base_rounding=0.25)
    assert [c["base_rounding"] for c in place_field(f)] == [0.25] * 3


def test_translated_moves_everything():
    g = cumulus_mesh((0, 0), 1000.0, 1600.0, 700.0, seed=1)
    t = g.translated([50.0, -20.0, 0.0])
    assert t.mesh.bounds[0] == pytest.approx(g.mesh.bounds[0] + [50.0, -20.0, 0.0])
    assert t.centre_enu_m == (50.0, -20.0, 1000.0)
    p = np.array([[10.0, 10.0, 1300.0]])
    assert t.to_normalised(p + [50.0, -20.0, 0.0]) == pytest.approx(g.to_normalised(p))


def test_plan_centroid_of_an_l_shape_and_of_a_cumulus():
    import dataclasses

    import trimesh

    # Two boxes meeting in an L: 200 x 100 m and 100 x 100 m, centroid (250/3, 250/3) m.
    a = trimesh.creation.box(bounds=[[0, 0, 1000], [200, 100, 1300]])
    b = trimesh.creation.box(bounds=[[0, 100, 1000], [100, 200, 1300]])
    g = cumulus_mesh((0, 0), 1000.0, 1300.0, 200.0, seed=1)
    ell = dataclasses.replace(g, mesh=trimesh.util.concatenate([a, b]))
    assert ell.plan_centroid_m == pytest.approx((250 / 3, 250 / 3), abs=0.05)
    assert ell.translated([30.0, -10.0, 0.0]).plan_centroid_m == pytest.approx((250 / 3 + 30, 250 / 3 - 10), abs=0.05)
    # A cumulus: the centroid of the grid points (2 % of the width apart) inside any vertically
    # projected triangle (barycentric test), independent of the rasteriser; it is not the middle
    # of the extent, which the mesh is fitted to.
    g = cumulus_mesh((120.0, -40.0), 1000.0, 1700.0, 800.0, seed=2)
    lo, hi = g.mesh.bounds
    xx, yy = np.meshgrid(np.arange(lo[0] + 8, hi[0], 16.0), np.arange(lo[1] + 8, hi[1], 16.0))
    pts = np.column_stack([xx.ravel(), yy.ravel()])
    tri = g.mesh.vertices[g.mesh.faces][:, :, :2]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    tri, e1, e2, det = tri[det != 0], e1[det != 0], e2[det != 0], det[det != 0]
    inside = np.zeros(len(pts), bool)
    for i in range(0, len(pts), 200):
        d = pts[i:i + 200, None, :] - tri[None, :, 0]
        u = (d[..., 0] * e2[:, 1] - d[..., 1] * e2[:, 0]) / det
        v = (e1[:, 0] * d[..., 1] - e1[:, 1] * d[..., 0]) / det
        inside[i:i + 200] = ((u >= 0) & (v >= 0) & (u + v <= 1)).any(axis=1)
    assert g.plan_centroid_m == pytest.approx(pts[inside].mean(axis=0), abs=2.0)
    assert np.hypot(*(np.array(g.plan_centroid_m) - g.centre_enu_m[:2])) > 1.0


def test_density_zero_below_base_and_outside_mesh():
    g = cumulus_mesh((0, 0), 1000.0, 1700.0, 800.0, seed=2)
    dens, bmin, bmax = density_grid(g, resolution=32)
    assert dens.dtype == np.float32 and dens.min() >= 0.0 and 0.5 < dens.max() <= 1.0
    nz, ny, nx = dens.shape
    zs = bmin[2] + (np.arange(nz) + 0.5) / nz * (bmax[2] - bmin[2])
    ys = bmin[1] + (np.arange(ny) + 0.5) / ny * (bmax[1] - bmin[1])
    xs = bmin[0] + (np.arange(nx) + 0.5) / nx * (bmax[0] - bmin[0])
    Z, Y, X = np.meshgrid(zs, ys, xs, indexing="ij")
    pts = np.stack([X, Y, Z], -1).reshape(-1, 3)
    rng = np.random.default_rng(0)
    idx = rng.choice(len(pts), 1500, replace=False)
    inside = winding_number(g.mesh, pts[idx]) > 0.5
    d = dens.reshape(-1)[idx]
    # Density only inside the mesh (soft edge: nothing dense outside).
    assert inside.sum() > 100 and (~inside).sum() > 100
    assert d[~inside].max() < 0.1
    assert np.mean(d[inside] > 0) > 0.95
    assert np.all(dens[Z < 1000.0] == 0.0)
    assert d[inside].mean() > 0.3


def test_field_count_non_overlapping():
    f = CloudField(count=12, extent_m=8000.0, width_m=(400.0, 900.0), seed=3)
    clouds = place_field(f)
    assert len(clouds) == 12
    for i, a in enumerate(clouds):
        assert a["base_altitude_m"] < a["top_altitude_m"]
        for b in clouds[i + 1:]:
            d = math.dist(a["centre_enu_m"], b["centre_enu_m"])
            assert d >= (a["width_m"] + b["width_m"]) / 2 + f.gap_m
    assert place_field(f) == clouds  # deterministic


def test_field_cloud_fraction_reached():
    f = CloudField(cloud_fraction=0.25, extent_m=6000.0, width_m=(500.0, 1000.0), seed=1)
    clouds = place_field(f)
    cover = sum(math.pi * (c["width_m"] / 2) ** 2 for c in clouds) / 6000.0**2
    assert 0.25 <= cover < 0.25 + math.pi * 500.0**2 / 6000.0**2 + 1e-9


def test_field_with_an_inner_square_leaves_it_clear_and_covers_the_ring():
    f = CloudField(cloud_fraction=0.3, extent_m=20000.0, inner_extent_m=6000.0, centre_enu_m=(100.0, -200.0),
                   width_m=(600.0, 1500.0), seed=4)
    clouds = place_field(f)
    for c in clouds:
        x, y = c["centre_enu_m"][0] - 100.0, c["centre_enu_m"][1] + 200.0
        r = c["width_m"] / 2
        assert abs(x) >= 3000.0 + r or abs(y) >= 3000.0 + r  # its footprint stays out of the inner square
        assert abs(x) <= 10000.0 - r and abs(y) <= 10000.0 - r
    cover = sum(math.pi * (c["width_m"] / 2) ** 2 for c in clouds) / (20000.0**2 - 6000.0**2)
    assert 0.3 <= cover < 0.3 + math.pi * 750.0**2 / (20000.0**2 - 6000.0**2) + 1e-9
    # without the inner square the same seed puts clouds in the middle
    plain = place_field(CloudField(cloud_fraction=0.3, extent_m=20000.0, width_m=(600.0, 1500.0), seed=4))
    assert any(abs(c["centre_enu_m"][0]) < 3000.0 and abs(c["centre_enu_m"][1]) < 3000.0 for c in plain)


def test_field_inner_square_too_large_raises():
    with pytest.raises(ValueError, match="inner_extent_m: 7000 m leaves no room"):
        CloudField(count=3, extent_m=8000.0, inner_extent_m=7000.0, width_m=(600.0, 900.0))


def test_field_impossible_raises():
    f = CloudField(count=200, extent_m=2000.0, width_m=(500.0, 600.0), seed=1)
    with pytest.raises(CloudError, match=r"cannot place count 200 without overlaps in extent_m 2000"):
        place_field(f)


def test_field_top_altitude_range():
    f = CloudField(count=6, extent_m=8000.0, base_altitude_m=(1000.0, 1200.0), top_altitude_m=(1800.0, 2200.0),
                   width_m=(400.0, 600.0), seed=2)
    for c in place_field(f):
        assert 1000.0 <= c["base_altitude_m"] <= 1200.0 and 1800.0 <= c["top_altitude_m"] <= 2200.0


def test_skin_pattern_is_a_smooth_horizontal_pattern():
    from synth.clouds import SKIN_WAVELENGTHS_M, skin_pattern

    rng = np.random.default_rng(0)
    p = rng.uniform(-500.0, 500.0, (4000, 3))
    a = skin_pattern(p, 3)
    assert a.shape == (4000,) and np.all(np.abs(a) <= 1.0) and a.std() > 0.1
    assert np.array_equal(a, skin_pattern(p, 3)) and not np.allclose(a, skin_pattern(p, 4))
    # east and north only: the same at any height
    q = p.copy()
    q[:, 2] += 300.0
    assert np.array_equal(a, skin_pattern(q, 3))
    # smooth at the scale of the shortest wavelength
    step = np.array([[min(SKIN_WAVELENGTHS_M) / 50.0, 0.0, 0.0]])
    assert np.max(np.abs(skin_pattern(p + step, 3) - a)) < 0.2
