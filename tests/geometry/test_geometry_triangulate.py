"""Tests of allsky_core.geometry.triangulate (analytic rays)."""

import numpy as np
import pytest

from allsky_core.errors import DegenerateGeometryError, InputError
from allsky_core.geometry.triangulate import ray_miss_distances, triangulate_rays


def test_exact_rays_meet_at_point():
    rng = np.random.default_rng(0)
    o = np.array([[0.0, 0.0, 0.0], [500.0, 0.0, 0.0], [0.0, 400.0, 10.0]])
    x = rng.uniform([-2000, -2000, 500], [2000, 2000, 3000], size=(50, 3))
    d = x[None] - o[:, None]
    for k in (2, 3):
        p, miss = triangulate_rays(o[:k], d[:k])
        np.testing.assert_allclose(p, x, atol=1e-6)
        assert miss.shape == (50,) and np.all(miss < 1e-6)


def test_skew_rays_midpoint_and_miss():
    # Two rays along x at z=0 and along y at z=2: common perpendicular from
    # (0,0,0) to (0,0,2); midpoint (0,0,1), each ray misses it by 1 m.
    o = np.array([[[-5.0, 0.0, 0.0]], [[0.0, -5.0, 2.0]]])
    d = np.array([[[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]])
    p, miss = triangulate_rays(o, d)
    np.testing.assert_allclose(p[0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(miss, [1.0], atol=1e-12)
    np.testing.assert_allclose(ray_miss_distances(o, d, p), [[1.0], [1.0]], atol=1e-12)


def test_per_point_origins_and_noise():
    rng = np.random.default_rng(1)
    x = np.array([[100.0, 200.0, 1500.0]] * 200)
    o = rng.normal(0, 1, size=(4, 200, 3)) * [1000, 1000, 0]
    d = x[None] - o + rng.normal(0, 1.0, size=o.shape)
    p, miss = triangulate_rays(o, d)
    assert np.median(np.abs(p - x)) < 2.0
    assert np.all(miss > 0)


def test_bad_input():
    o = np.zeros((2, 3))
    d = np.array([[[0, 0, 1.0]], [[0, 0, 1.0]]])
    with pytest.raises(DegenerateGeometryError, match="parallel"):
        triangulate_rays(o, d)
    with pytest.raises(InputError, match="K >= 2"):
        triangulate_rays(o[:1], d[:1])
    with pytest.raises(InputError, match="origins_enu_m"):
        triangulate_rays(np.zeros((3, 3)), d)
    with pytest.raises(InputError, match="non-zero"):
        triangulate_rays(o, np.zeros((2, 1, 3)))
