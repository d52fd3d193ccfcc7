"""Tests of the ``allsky_fisheye`` Mitsuba sensor (:mod:`synth.sensor`).

Independent references:

* rectilinear mode against Mitsuba's own ``perspective`` sensor (same scene,
  fov and orientation);
* small emissive spheres (markers) at known ENU directions, rendered through
  every fisheye projection, detected as intensity-weighted centroids of
  connected components, against the analytic projection of
  :meth:`allsky_core.Camera.project`.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from allsky_core import Camera, Lens, Mount
from allsky_core.camera import enu_from_zenith_azimuth
from allsky_core.errors import InputError
from allsky_core.lens import FISHEYE_PROJECTIONS, dradius_dtheta

#: Largest marker centroid error accepted [px].
MARKER_TOL_PX = 0.3
#: Marker distance [m] (any distance gives the same image: the camera is a pinhole).
MARKER_DISTANCE_M = 1000.0
#: Smallest half extent of a marker's image, radially and tangentially [px].
MARKER_HALF_SIZE_PX = 1.75
IMAGE_PX = 512
CIRCLE_RADIUS_PX = 250.0


@pytest.fixture(scope="module")
def mi():
    from synth.backend import init_mitsuba

    mi = init_mitsuba()
    yield mi
    import drjit as dr

    dr.flush_malloc_cache()


@pytest.fixture(scope="module")
def sensor_mod(mi):
    from synth import sensor

    return sensor


# -- helpers ----------------------------------------------------------------------
def _render(mi, scene: dict) -> np.ndarray:
    return np.array(mi.render(mi.load_dict(scene)), dtype=np.float64)


def _marker_directions(lens: Lens, zeniths_deg):
    """(zenith, azimuth, angular radius) of markers [rad].

    Four azimuths per ring (rotated from ring to ring so rings never touch);
    the angular radius makes each image at least 2 * MARKER_HALF_SIZE_PX wide
    both radially (dr/dθ) and tangentially (r / sin θ).
    """
    out = []
    for j, z in enumerate(zeniths_deg):
        azs = [0.0] if z == 0 else [17.0 * j + 90.0 * i for i in range(4)]
        t = math.radians(z)
        radial = float(dradius_dtheta(lens.projection, t, lens.f_px, lens.k))
        tangential = lens.f_px if z == 0 else float(lens.radius(t)) / math.sin(t)
        alpha = MARKER_HALF_SIZE_PX / min(radial, tangential)
        out += [(t, math.radians(a), alpha) for a in azs]
    return out


def _silhouette_centroid(camera: Camera, centre_enu, alpha_rad, n=720):
    """Image-plane area centroid of a sphere's projected outline (via Camera.project) [px].

    An emissive sphere of constant radiance is a uniform blob in the image, so
    the intensity-weighted centroid of its pixels is the area centroid of the
    projected outline (the cone of half angle ``alpha_rad`` about the centre
    direction), not the projection of its centre: the projection is nonlinear
    (up to 0.8 px apart for the orthographic lens at 85 deg).
    """
    c = centre_enu / np.linalg.norm(centre_enu)
    e1 = np.cross(c, [0.3, 0.5, 0.8])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(c, e1)
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)[:, None]
    d = math.cos(alpha_rad) * c + math.sin(alpha_rad) * (np.cos(t) * e1 + np.sin(t) * e2)
    p, valid = camera.project(d)
    assert valid.all(), "marker outline leaves the field of view"
    x, y = p[:, 0], p[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area = cross.sum() / 2.0
    return np.array([((x + x1) * cross).sum() / (6 * area), ((y + y1) * cross).sum() / (6 * area)])


def _detect_centroids(gray: np.ndarray) -> np.ndarray:
    """Intensity-weighted centroids (u, v) of the 8-connected non-black blobs [px]."""
    n, labels = cv2.connectedComponents((gray > 0).astype(np.uint8), connectivity=8)
    v, u = np.mgrid[0 : gray.shape[0], 0 : gray.shape[1]]
    out = []
    for k in range(1, n):
        m = labels == k
        w = gray[m]
        out.append([(u[m] * w).sum() / w.sum(), (v[m] * w).sum() / w.sum()])
    return np.array(out).reshape(-1, 2)


def _marker_errors(mi, sensor_mod, camera: Camera, zeniths_deg, spp=16):
    """Render markers through ``camera``; returns (errors [px], centre-vs-outline offsets [px])."""
    markers = _marker_directions(camera.lens, zeniths_deg)
    scene = {"type": "scene", "integrator": {"type": "path", "max_depth": 1}}
    expected, centre_px = [], []
    for i, (t, a, alpha) in enumerate(markers):
        c = enu_from_zenith_azimuth(t, a)
        scene[f"marker_{i}"] = {
            "type": "sphere",
            "center": (MARKER_DISTANCE_M * c).tolist(),
            "radius": MARKER_DISTANCE_M * math.sin(alpha),
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 1.0}},
        }
        expected.append(_silhouette_centroid(camera, c, alpha))
        centre_px.append(camera.project(c)[0])
    scene["sensor"] = sensor_mod.sensor_dict(camera, [0.0, 0.0, 0.0], spp=spp, sampler="stratified")
    img = _render(mi, scene)[..., 0]
    found = _detect_centroids(img)
    assert len(found) == len(markers), f"found {len(found)} blobs for {len(markers)} markers"
    expected = np.array(expected)
    dist = np.hypot(*(found[None, :, :] - expected[:, None, :]).transpose(2, 0, 1))
    nearest = dist.argmin(axis=1)
    assert len(set(nearest.tolist())) == len(markers), "two markers matched the same blob"
    errors = dist[np.arange(len(markers)), nearest]
    offsets = np.hypot(*(expected - np.array(centre_px)).T)
    return errors, offsets


# -- a. rectilinear mode vs Mitsuba's perspective sensor ---------------------------
def test_rectilinear_matches_perspective(mi, sensor_mod):
    """Same scene through our rectilinear mode and ``perspective``.

    Metric: mean absolute difference (MAD) over all pixels and channels.
    With the same sampler seed both sensors consume the same random numbers,
    so identical ray mappings give the same image up to float rounding; with
    different seeds the MAD must equal the sampling-noise MAD between two
    perspective renders with different seeds.
    """
    w, h, f = 96, 64, 70.0  # non-square on purpose
    lens = Lens("rectilinear", f, (w - 1) / 2, (h - 1) / 2, w, h, 120.0)
    cam = Camera(lens, Mount(heading_deg=30.0, tilt_deg=40.0, tilt_azimuth_deg=200.0))
    pos = np.array([1.0, 2.0, 3.0])
    objects = {
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.6, 0.8]}},
        "integrator": {"type": "path", "max_depth": 4},
    }
    blobs = [(20, 30, 10, 1.5, [0.8, 0.1, 0.1]), (80, 50, 15, 3, [0.1, 0.8, 0.2]),
             (60, 20, 20, 4, [0.2, 0.3, 0.9]), (48, 32, 30, 6, [0.7, 0.7, 0.7])]  # u, v, distance, radius, colour
    for i, (u, v, dist, rad, col) in enumerate(blobs):
        d, _ = cam.unproject([u, v])
        objects[f"ball_{i}"] = {"type": "sphere", "center": (pos + dist * d).tolist(), "radius": rad,
                                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": col}}}
    d, _ = cam.unproject([10, 10])
    objects["lamp"] = {"type": "sphere", "center": (pos + 12 * d).tolist(), "radius": 1.0,
                       "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [3, 2, 1]}}}

    # Mitsuba's camera frame has +x = image left and +y = image up: flip both.
    m = sensor_mod.to_world_matrix(cam, pos) @ np.diag([-1.0, -1.0, 1.0, 1.0])

    def perspective(seed):
        return {"type": "perspective", "fov": math.degrees(2 * math.atan(w / 2 / f)), "fov_axis": "x",
                "to_world": mi.ScalarTransform4f(m.tolist()),
                "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"}},
                "sampler": {"type": "independent", "sample_count": 16, "seed": seed}}

    ours0 = _render(mi, {"type": "scene", **objects, "sensor": sensor_mod.sensor_dict(cam, pos, spp=16, seed=0)})
    ours1 = _render(mi, {"type": "scene", **objects, "sensor": sensor_mod.sensor_dict(cam, pos, spp=16, seed=1)})
    ref0 = _render(mi, {"type": "scene", **objects, "sensor": perspective(0)})
    ref1 = _render(mi, {"type": "scene", **objects, "sensor": perspective(1)})
    mad = lambda a, b: float(np.mean(np.abs(a - b)))  # noqa: E731
    noise = mad(ref0, ref1)
    print(f"rectilinear vs perspective: MAD same seed {mad(ours0, ref0):.2e}, "
          f"cross seeds {mad(ours0, ref1):.4f} / {mad(ours1, ref0):.4f}, noise {noise:.4f}")
    assert noise > 1e-3  # the scene is not trivially flat
    assert mad(ours0, ref0) < 1e-3 * noise
    assert mad(ours0, ref1) < 1.05 * noise
    assert mad(ours1, ref0) < 1.05 * noise


# -- b. markers through each fisheye projection -----------------------------------
@pytest.mark.parametrize("projection", FISHEYE_PROJECTIONS)
def test_marker_centroids(mi, sensor_mod, projection):
    fov = 180.0 if projection == "orthographic" else 190.0
    lens = Lens.from_fov(projection, fov, CIRCLE_RADIUS_PX, IMAGE_PX, IMAGE_PX)
    zeniths = [0, 15, 30, 45, 60, 75, 85] + ([93] if fov > 186 else [])
    errors, offsets = _marker_errors(mi, sensor_mod, Camera(lens), zeniths)
    print(f"{projection} fov {fov:g}: {len(errors)} markers, max error {errors.max():.3f} px, "
          f"mean {errors.mean():.3f} px (outline centroid vs projected centre up to {offsets.max():.3f} px)")
    assert errors.max() < MARKER_TOL_PX


def test_marker_centroids_polynomial(mi, sensor_mod):
    """Kannala-Brandt lens: exercises the Newton inversion in Dr.Jit."""
    lens = Lens.from_fov("polynomial", 190.0, CIRCLE_RADIUS_PX, IMAGE_PX, IMAGE_PX, k=(-0.03, 0.004, -0.0005, 0.0))
    errors, _ = _marker_errors(mi, sensor_mod, Camera(lens), [0, 20, 40, 60, 80, 93])
    print(f"polynomial: max error {errors.max():.3f} px")
    assert errors.max() < MARKER_TOL_PX


# -- c. mounting ------------------------------------------------------------------
def test_mounted_marker_centroids(mi, sensor_mod):
    lens = Lens.from_fov("equidistant", 190.0, CIRCLE_RADIUS_PX, IMAGE_PX, IMAGE_PX, cx=260.3, cy=249.1)
    cam = Camera(lens, Mount(heading_deg=30.0, tilt_deg=3.0, tilt_azimuth_deg=120.0))
    errors, _ = _marker_errors(mi, sensor_mod, cam, [0, 15, 30, 45, 60, 75, 85])
    print(f"mounted (heading 30, tilt 3 towards 120): max error {errors.max():.3f} px")
    assert errors.max() < MARKER_TOL_PX


def test_default_orientation(mi, sensor_mod):
    """Looking up: east at the image left (v = cy), north at the image top."""
    lens = Lens.from_fov("equidistant", 180.0, 60.0, 128, 128)
    cam = Camera(lens)
    alpha = math.radians(3.0)
    scene = {"type": "scene", "integrator": {"type": "path", "max_depth": 1}}
    for name, az in (("east", 90.0), ("north", 0.0)):
        c = enu_from_zenith_azimuth(math.radians(60.0), math.radians(az))
        scene[name] = {"type": "sphere", "center": (100.0 * c).tolist(), "radius": 100.0 * math.sin(alpha),
                       "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 1.0}}}
    scene["sensor"] = sensor_mod.sensor_dict(cam, [0, 0, 0], spp=16, sampler="stratified")
    found = _detect_centroids(_render(mi, scene)[..., 0])
    assert len(found) == 2
    east = found[np.argmin(found[:, 0])]  # leftmost blob
    north = found[np.argmax(found[:, 0])]
    assert east[0] < lens.cx - 30 and abs(east[1] - lens.cy) < MARKER_TOL_PX
    assert north[1] < lens.cy - 30 and abs(north[0] - lens.cx) < MARKER_TOL_PX


def test_sunsky_sun_lands_on_projected_pixel(mi, sensor_mod):
    """Mitsuba's ``sunsky`` sun (0.5 deg disc) appears in the pixel of Camera.project(sun direction)."""
    cam = Camera(Lens.from_fov("equidistant", 180.0, 120.0, 256, 256), Mount(30.0, 3.0, 120.0))
    sun = enu_from_zenith_azimuth(math.radians(40.0), math.radians(135.0))
    scene = {"type": "scene", "integrator": {"type": "path", "max_depth": 2},
             "sky": {"type": "sunsky", "sun_direction": sun.tolist()},
             "sensor": sensor_mod.sensor_dict(cam, [0, 0, 0], spp=16, sampler="stratified")}
    lum = _render(mi, scene).sum(axis=-1)
    row, col = np.unravel_index(np.argmax(lum), lum.shape)
    expected = cam.project(sun)[0]
    assert (col, row) == tuple(np.round(expected).astype(int))


# -- d. outside the image circle, bad properties ----------------------------------
def test_outside_circle_is_black(mi, sensor_mod):
    lens = Lens.from_fov("equisolid", 180.0, 25.0, 64, 64)
    sd = sensor_mod.sensor_dict(Camera(lens), [0, 0, 0], spp=4)
    # Pixel squares entirely outside / inside the circle.
    v, u = np.mgrid[0:64, 0:64].astype(float)
    near = np.hypot(np.maximum(np.abs(u - lens.cx) - 0.5, 0), np.maximum(np.abs(v - lens.cy) - 0.5, 0))
    far = np.hypot(np.abs(u - lens.cx) + 0.5, np.abs(v - lens.cy) + 0.5)
    outside, inside = near > lens.radius_px + 1e-3, far < lens.radius_px - 1e-3
    # Radiance: a constant sky everywhere.
    img = _render(mi, {"type": "scene", "sky": {"type": "constant"}, "integrator": {"type": "path"}, "sensor": sd})
    assert np.all(img[outside] == 0.0)
    assert np.allclose(img[inside], 1.0, atol=1e-5)
    # AOVs: the camera sits inside a sphere, so every ray inside the circle hits it.
    aov = _render(mi, {"type": "scene", "integrator": {"type": "aov", "aovs": "dd:depth,si:shape_index"},
                       "room": {"type": "sphere", "radius": 10.0, "flip_normals": True}, "sensor": sd})
    assert np.all(aov[outside] == 0.0)
    assert np.allclose(aov[inside][:, 0], 10.0, rtol=1e-4)
    # A crop window renders the same pixels of the same lens.
    crop = {"crop_offset_x": 10, "crop_offset_y": 20, "crop_width": 40, "crop_height": 30}
    sd_crop = sensor_mod.sensor_dict(Camera(lens), [0, 0, 0], spp=4, film_extra=crop)
    img = _render(mi, {"type": "scene", "sky": {"type": "constant"}, "integrator": {"type": "path"},
                       "sensor": sd_crop})
    assert img.shape[:2] == (30, 40)
    assert np.all(img[outside[20:50, 10:50]] == 0.0)
    assert np.allclose(img[inside[20:50, 10:50]], 1.0, atol=1e-5)
    assert outside[20:50, 10:50].any() and inside[20:50, 10:50].any()


@pytest.mark.parametrize(
    "props, message",
    [
        ({"projection": "fishy", "f_px": 10.0}, r"projection: unknown projection 'fishy'"),
        ({"projection": "orthographic", "f_px": 10.0, "fov_deg": 200.0}, r"fov_deg: 200.0 is out of range for orthographic"),
        ({"projection": "equidistant", "f_px": 10.0, "fov_deg": -5.0}, r"fov_deg: -5.0 is out of range"),
        ({"projection": "equidistant", "f_px": -1.0}, r"f_px: expected a positive focal length"),
        ({"projection": "equidistant"}, r"f_px: expected a positive focal length \[px\], got nan"),
        ({"projection": "equisolid", "f_px": 10.0, "k1": 0.1}, r"k1..k4: coefficients are only used by 'polynomial'"),
        ({"projection": "polynomial", "f_px": 10.0, "fov_deg": 190.0, "k1": -0.5}, r"k1..k4: polynomial .* is not monotonic"),
    ],
)
def test_invalid_properties_raise(mi, props, message):
    d = {"type": "allsky_fisheye", **props, "film": {"type": "hdrfilm", "width": 8, "height": 8}}
    with pytest.raises(RuntimeError, match=message):  # Mitsuba wraps the SensorPropertyError
        mi.load_dict(d)


@pytest.mark.parametrize(
    "to_world, message",
    [
        ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]], r"to_world: expected a rotation"),
        ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]], r"right-handed"),
    ],
)
def test_bad_to_world_raises(mi, to_world, message):
    d = {"type": "allsky_fisheye", "f_px": 10.0, "to_world": mi.ScalarTransform4f(to_world),
         "film": {"type": "hdrfilm", "width": 8, "height": 8}}
    with pytest.raises(RuntimeError, match=message):
        mi.load_dict(d)


def test_newton_iterations(sensor_mod):
    """Iteration count grows with distortion and focal length; all converge quickly."""
    mild = sensor_mod.newton_iterations(100.0, 190.0, (-0.03, 0.004, -0.0005, 0.0))
    strong = sensor_mod.newton_iterations(1000.0, 190.0, (-0.1, 0.02, -0.001, 0.0))
    assert 1 <= mild <= strong <= 10
    assert sensor_mod.newton_iterations(100.0, 180.0, (0.0, 0.0, 0.0, 0.0)) == 2


def test_sensor_dict_bad_input(sensor_mod):
    cam = Camera(Lens.from_fov("equidistant", 180.0, 30.0, 64, 64))
    with pytest.raises(InputError, match=r"position_enu_m: expected 3 finite ENU coordinates"):
        sensor_mod.sensor_dict(cam, [0.0, 1.0])
    with pytest.raises(InputError, match=r"spp: expected a positive integer"):
        sensor_mod.sensor_dict(cam, [0, 0, 0], spp=0)
    with pytest.raises(InputError, match=r"width, height: 64x32 does not scale the lens image 64x64"):
        sensor_mod.sensor_dict(cam, [0, 0, 0], width=64, height=32)


# -- the ray mapping itself, and plumbing ------------------------------------------
@pytest.mark.parametrize("projection", ["equidistant", "equisolid", "orthographic", "stereographic",
                                        "rectilinear", "polynomial"])
def test_ray_directions_match_lens(mi, sensor_mod, projection):
    """sample_ray(_differential) directions equal Camera.unproject of the sample's pixel."""
    import drjit as dr

    fov = {"orthographic": 180.0, "rectilinear": 150.0}.get(projection, 190.0)
    k = (-0.1, 0.02, -0.001, 0.0) if projection == "polynomial" else ()
    if projection == "rectilinear":
        lens = Lens("rectilinear", 20.0, 31.2, 32.7, 64, 64, fov)
    else:
        lens = Lens.from_fov(projection, fov, 30.0, 64, 64, cx=31.2, cy=32.7, k=k)
    cam = Camera(lens, Mount(heading_deg=-75.0, tilt_deg=10.0, tilt_azimuth_deg=45.0))
    pos = [10.0, -4.0, 2.0]
    sensor = mi.load_dict(sensor_mod.sensor_dict(cam, pos, spp=1))
    rng = np.random.default_rng(1)
    p = rng.random((4000, 2))
    uv = p * 64 - 0.5
    ray, weight = sensor.sample_ray_differential(0.0, 0.5, mi.Point2f(p[:, 0], p[:, 1]), mi.Point2f(0.5, 0.5))
    d_ref, valid = cam.unproject(uv)
    d = np.array(ray.d).T
    w = np.array(weight)[0]
    np.testing.assert_allclose(*np.broadcast_arrays(np.array(ray.o).T, [pos]), atol=1e-5)
    np.testing.assert_array_equal(w, valid.astype(float))
    assert np.all(np.isfinite(d))
    assert np.all(np.array(ray.maxt)[~valid] == 0.0)
    # Directions near 90 deg of an orthographic lens are ill-conditioned (dθ/dr -> inf),
    # so compare by reprojection to pixels, and the directions loosely.
    np.testing.assert_allclose(cam.project(d[valid])[0], uv[valid], atol=2e-4)
    np.testing.assert_allclose(d[valid], d_ref[valid], atol=5e-5)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=2e-6)
    dx_ref, vx = cam.unproject(uv + [1.0, 0.0])
    ok = valid & vx
    np.testing.assert_allclose(np.array(ray.d_x).T[ok], dx_ref[ok], atol=5e-5)
    ray1, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(p[:, 0], p[:, 1]), mi.Point2f(0.5, 0.5))
    np.testing.assert_allclose(np.array(ray1.d).T, d, atol=1e-7)
    dr.eval()


def test_register_is_idempotent_and_traversable(mi, sensor_mod):
    assert sensor_mod.register() is sensor_mod.register()
    cam = Camera(Lens.from_fov("stereographic", 180.0, 30.0, 64, 48))
    sensor = mi.load_dict(sensor_mod.sensor_dict(cam, [1.0, 2.0, 3.0], spp=2))
    assert "projection=stereographic" in str(sensor)
    params = mi.traverse(sensor)
    assert "to_world" in params
    params["to_world"] = mi.ScalarTransform4f().translate([5.0, 6.0, 7.0])
    params.update()
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(0.5, 0.5), mi.Point2f(0.5, 0.5))
    np.testing.assert_allclose(np.array(ray.o).ravel(), [5.0, 6.0, 7.0], atol=1e-6)


def test_sensor_dict_rescales_lens(mi, sensor_mod):
    lens = Lens.from_fov("equidistant", 180.0, 120.0, 256, 256, cx=130.0, cy=125.0)
    d = sensor_mod.sensor_dict(Camera(lens), [0, 0, 0], width=128, height=128)
    assert d["film"]["width"] == 128 and d["f_px"] == pytest.approx(lens.f_px / 2)
    assert d["cx"] == pytest.approx((130.0 + 0.5) / 2 - 0.5)
    assert d["film"]["rfilter"] == {"type": "box"}
