"""Render a scene: radiance through each station's camera, the camera response, and the truth.

The Mitsuba world frame is the ENU frame of the scene's site (x east, y north,
z up, metres). Mitsuba's ``sunsky`` emitter is z-up in its local frame and is
given the sun direction in ENU with an identity ``to_world`` (checked by
``tests/scenes/test_scenes_render.py``: the sun lands at
``Camera.project(sun direction)``).

Integrators: ``path`` for surface clouds (diffuse white meshes), ``volpath``
for volume clouds (heterogeneous media inside the cloud meshes, null
boundaries): bulk optics through the similarity relation of :func:`cloud_optics`,
or microphysical optics (:mod:`synth.microphysics`: extinction from liquid water
and droplet sizes, Mie phase function) and LES fields (:mod:`synth.les`), both
through :func:`medium_optics`. ``render.denoise`` passes each frame's radiance
through OIDN (:mod:`synth.denoise`) before the sun window and the camera response.
The few pixels around the sun are rendered again with many stratified samples
(:func:`sun_window`), so the sub-pixel solar disc is integrated as a sensor
pixel would, whatever the image's samples per pixel.

Per station and frame :func:`render_scene` writes, following ``docs/formats.md``:
the 8-bit image (:func:`synth.response.apply_response`), the linear radiance
(EXR), and the truth: per-pixel ``cloud_id``, first-hit position and altitude
from rays through the pixel centres of the true camera (cast with Mitsuba's
``ray_intersect`` against the same scene), the sun pixel, and the cloud
fraction (:mod:`synth.truth`). The render directory is built under a
temporary sibling name and renamed into place at the end
(:func:`allsky_core.io.atomic_directory`): on an error nothing half written remains.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import pathlib

import numpy as np

from allsky_core.camera import Camera, zenith_azimuth_from_enu
from allsky_core.errors import AllskyError
from synth import truth as _truth
from synth.clouds import CloudGeometry, cumulus_mesh, density_grid, place_field, skin_pattern
from synth.scene import CloudField, Cumulus, LesClouds, Scene, SceneError, format_utc, load_scene

from allsky_core.formats import OBSERVATION_FORMAT, TRUTH_FORMAT  # noqa: F401 (re-exported)


class RenderError(AllskyError):
    """Mitsuba failed to build or render a scene."""


# -- clouds of a scene ----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class LesCloudSpec:
    """One cloud of an LES entry, placed: what a :class:`Cumulus` spec gives the renderer and the truth."""

    entry: object  # synth.scene.LesClouds
    index: int
    base_altitude_m: float
    top_altitude_m: float
    width_m: float
    mesh: object  # trimesh.Trimesh in ENU (frame 0)
    lwc: np.ndarray
    reff: np.ndarray | None
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    cloud_cover: float
    type: str = "les"
    representation: str = "volume"


def _les_clouds(scene: Scene, entry) -> list[LesCloudSpec]:
    from synth import les as _les  # noqa: PLC0415

    field = _les.field_of(entry)
    thr = entry.threshold_g_m3 * 1e-3
    labels, found = _les.label_clouds(field, thr, entry.min_cells)
    origin = _les.placement_origin(entry, field, found, scene.site.altitude_m)
    cover = _les.cloud_cover(labels)
    out = []
    for c in found:
        mesh, lwc, bmin, bmax, reff = _les.cloud_mesh_and_grid(field, labels, c, thr, origin)
        out.append(LesCloudSpec(entry, c.index, float(c.base_m + origin[2] + scene.site.altitude_m),
                                float(c.top_m + origin[2] + scene.site.altitude_m), c.width_m, mesh, lwc, reff,
                                bmin, bmax, cover))
    return out


@dataclasses.dataclass(frozen=True)
class ResolvedCloud:
    """One cumulus of a scene, with its id and representation."""

    id: int
    spec: Cumulus
    representation: str
    #: index of the scene's ``clouds`` entry it comes from
    entry: int = -1


def resolve_clouds(scene: Scene) -> list[ResolvedCloud]:
    """Every cumulus of the scene (random fields expanded), with ids 1, 2, ... in order."""
    out: list[ResolvedCloud] = []
    stations = [scene.station_enu_m(s) for s in scene.stations]
    for j, entry in enumerate(scene.clouds):
        rep = entry.representation or scene.render.representation
        if isinstance(entry, CloudField):
            for c in place_field(entry, stations, scene.site.altitude_m):
                out.append(ResolvedCloud(len(out) + 1, Cumulus(**c, representation=rep), rep, j))
        elif isinstance(entry, LesClouds):
            for c in _les_clouds(scene, entry):
                out.append(ResolvedCloud(len(out) + 1, c, "volume", j))
        else:
            out.append(ResolvedCloud(len(out) + 1, entry, rep, j))
    return out


def resolved_scene(scene: Scene, stations=None) -> Scene:
    """The scene as rendered: random fields expanded into cumulus entries, stations selected."""
    clouds = resolve_clouds(scene)
    d = scene.model_dump(mode="json")
    # an LES entry stays as it is (its clouds come from its file), in its place
    d["clouds"] = []
    for j, e in enumerate(scene.clouds):
        if isinstance(e, LesClouds):
            d["clouds"].append(e.model_dump(mode="json"))
        else:
            d["clouds"] += [{**c.spec.model_dump(mode="json"), "representation": c.representation}
                            for c in clouds if c.entry == j]
    if stations is not None:
        d["stations"] = [s for s in d["stations"] if s["name"] in stations]
    return load_scene(d)


def build_cloud_geometry(scene: Scene, clouds: list[ResolvedCloud]) -> list[CloudGeometry]:
    """Meshes of the clouds at frame 0, in ENU."""
    geoms = []
    for c in clouds:
        if isinstance(c.spec, LesCloudSpec):
            geoms.append(_les_geometry(scene, c))
            continue
        e, n = scene.cloud_centre_enu_m(c.spec)
        geoms.append(
            cumulus_mesh(
                (e, n),
                c.spec.base_altitude_m - scene.site.altitude_m,
                c.spec.top_altitude_m - scene.site.altitude_m,
                c.spec.width_m,
                seed=c.spec.seed,
                cloud_id=c.id,
                base_rounding=c.spec.base_rounding,
            )
        )
    return geoms


def _les_geometry(scene: Scene, c: ResolvedCloud) -> CloudGeometry:
    m = c.spec.mesh
    lo, hi = np.asarray(m.bounds)
    zb = c.spec.base_altitude_m - scene.site.altitude_m
    return CloudGeometry(id=c.id, mesh=m, centre_enu_m=(float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2), zb),
                         base_z_m=zb, top_z_m=c.spec.top_altitude_m - scene.site.altitude_m, width_m=c.spec.width_m,
                         shape=None, offset=np.zeros(3), scale=np.ones(3), raw_min=lo, raw_max=hi)


def cloud_displacement_m(scene: Scene, utc: _dt.datetime) -> np.ndarray:
    """Motion of the clouds with the wind since the first frame [m]."""
    if scene.wind is None:
        return np.zeros(3)
    dt = (utc - scene.frames_utc[0]).total_seconds()
    return scene.wind.velocity_enu_mps * dt


# -- calibration grid -------------------------------------------------------------------------


def calibration_markers(scene: Scene) -> tuple[np.ndarray, str] | None:
    """Marker centres (N, 3) in ENU [m], where they are drawn, and the station they face, or None.

    A grid's disks hang ``marker_standoff_m`` below its plate: their centres are at
    ``height_m - marker_standoff_m`` above the station (what :func:`build_mitsuba_scene` draws
    and ``truth.json`` lists); ``points_enu_m`` are taken as given.
    """
    g = scene.calibration_grid
    if g is None:
        return None
    name = g.station or scene.stations[0].name
    if g.points_enu_m is not None:
        return np.asarray(g.points_enu_m, dtype=float).reshape(-1, 3), name
    p = scene.station_enu_m(scene.station(name))
    k = (np.arange(g.count) - (g.count - 1) / 2.0) * g.spacing_m
    # Row-major: id = row * count + col + 1, rows running north to south, columns west to east.
    yy, xx = np.meshgrid(k[::-1], k, indexing="ij")
    z = p[2] + g.height_m - g.marker_standoff_m
    pts = np.stack([p[0] + xx, p[1] + yy, np.full_like(xx, z)], axis=-1).reshape(-1, 3)
    return pts, name


def _disk_fan(centres: np.ndarray, radius: float, normals=None, n_seg: int = 16):
    """Triangle fans of one-sided disks centred exactly on ``centres`` (N, 3) [m].

    ``normals`` (N, 3) or (3,): the side that emits (default straight down, towards a camera
    under a grid). Returns vertices (N*(n+1), 3), faces (N*n, 3) and n (triangles per disk).
    """
    centres = np.asarray(centres, dtype=float).reshape(-1, 3)
    nrm = np.broadcast_to(np.asarray([0.0, 0.0, -1.0] if normals is None else normals, float), centres.shape)
    nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    # an orthonormal pair (u, v) across each disk with u x v = n
    ref = np.where(np.abs(nrm[:, 2:3]) < 0.9, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    u = np.cross(ref, nrm)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(nrm, u)
    a = 2 * np.pi * np.arange(n_seg) / n_seg
    ring = radius * (np.cos(a)[None, :, None] * u[:, None, :] + np.sin(a)[None, :, None] * v[:, None, :])
    verts = np.concatenate([centres[:, None, :], centres[:, None, :] + ring], axis=1).reshape(-1, 3)
    i = np.arange(n_seg)
    # counter-clockwise seen from the n side: the face normal is n
    tri = np.stack([np.zeros(n_seg, int), i + 1, (i + 1) % n_seg + 1], axis=-1)
    base = (np.arange(len(centres)) * (n_seg + 1))[:, None, None]
    faces = (tri[None] + base).reshape(-1, 3)
    return verts, faces, n_seg


# -- obstacles around the stations ------------------------------------------------------------


def _box_mesh(centre_en, bottom, top, width, depth, heading_deg):
    """A closed box (8 vertices, 12 outward triangles) standing on ``bottom`` [m]."""
    h = math.radians(heading_deg)
    along = np.array([math.sin(h), math.cos(h)])  # the width runs along the heading
    across = np.array([math.cos(h), -math.sin(h)])
    c = np.asarray(centre_en, float)
    corners = [c + sa * width / 2 * along + sb * depth / 2 * across for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    v = np.array([[x, y, z] for z in (bottom, top) for x, y in corners], float)
    f = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5],
                  [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
    # orient every face outwards (the corner order flips with the heading's handedness)
    centre = v.mean(axis=0)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    out = np.einsum("ij,ij->i", n, v[f].mean(axis=1) - centre) < 0
    f[out] = f[out][:, ::-1]
    return v, f


def _ellipsoid_mesh(centre, radii, n_lat=8, n_lon=12):
    """A closed UV ellipsoid with outward triangles."""
    th = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    ph = 2 * np.pi * np.arange(n_lon) / n_lon
    ring = np.stack([np.sin(th)[:, None] * np.cos(ph), np.sin(th)[:, None] * np.sin(ph),
                     np.repeat(np.cos(th)[:, None], n_lon, axis=1)], axis=-1).reshape(-1, 3)
    v = np.concatenate([[[0, 0, 1]], ring, [[0, 0, -1]]]) * np.asarray(radii) + np.asarray(centre)
    faces = []
    last = len(v) - 1
    for j in range(n_lon):
        faces.append([0, 1 + j, 1 + (j + 1) % n_lon])
        b = 1 + (n_lat - 2) * n_lon
        faces.append([last, b + (j + 1) % n_lon, b + j])
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b = 1 + i * n_lon + j, 1 + i * n_lon + (j + 1) % n_lon
            faces += [[a, a + n_lon, b], [b, a + n_lon, b + n_lon]]
    return v, np.array(faces)


def obstacle_meshes(scene: Scene) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """(vertices, faces, albedo) of every ``[[obstacles]]`` entry, in the site's ENU frame [m]."""
    out = []
    for o in scene.obstacles:
        ref = scene.station_enu_m(scene.station(o.station)) if o.station is not None else np.zeros(3)
        c = np.asarray(o.centre_enu_m, float) + ref[:2]
        z0, z1 = o.bottom_up_m + ref[2], o.top_up_m + ref[2]
        if o.type == "box":
            v, f = _box_mesh(c, z0, z1, o.width_m, o.depth_m or o.width_m, o.heading_deg)
        elif o.type == "mast":
            v, f = _box_mesh(c, z0, z1, o.width_m, o.width_m, o.heading_deg)
        else:  # tree: trunk and crown
            zc = z0 + 0.5 * (z1 - z0)
            vt, ft = _box_mesh(c, z0, zc + 0.1 * (z1 - z0), o.width_m / 8, o.width_m / 8, o.heading_deg)
            vc, fc = _ellipsoid_mesh([c[0], c[1], 0.5 * (zc + z1)], [o.width_m / 2, o.width_m / 2, 0.5 * (z1 - zc)])
            v, f = np.concatenate([vt, vc]), np.concatenate([ft, fc + len(vt)])
        out.append((v, f, float(o.albedo)))
    return out


# -- Mitsuba scene ------------------------------------------------------------------------------


def _mi_mesh(mi, dr, name: str, vertices, faces, bsdf=None, interior=None, emitter=None, vertex_values=None):
    """A Mitsuba mesh; ``vertex_values`` (N, 3) become its ``vertex_color`` attribute (a BSDF's
    ``mesh_attribute`` texture)."""
    props = mi.Properties()
    if bsdf is not None:
        props["bsdf"] = bsdf
    if interior is not None:
        props["interior"] = interior
    if emitter is not None:
        props["emitter"] = emitter
    v = np.ascontiguousarray(np.asarray(vertices, np.float32))
    f = np.ascontiguousarray(np.asarray(faces, np.uint32))
    m = mi.Mesh(name, len(v), len(f), props=props, has_vertex_normals=False)
    p = mi.traverse(m)
    p["vertex_positions"] = dr.ravel(mi.Point3f(v.T))
    p["faces"] = dr.ravel(mi.Vector3u(f.T))
    p.update()
    if vertex_values is not None:
        m.add_attribute("vertex_color", 3, mi.Float(np.ascontiguousarray(vertex_values, np.float32).ravel()))
    return m


def cloud_optics(scene: Scene) -> tuple[float, float, float]:
    """Peak extinction [1/m], single-scattering albedo [-] and HG asymmetry [-] the renderer uses.

    With ``render.similarity_g`` below ``render.cloud_g`` the scattering
    coefficient is scaled so that the transport coefficient σ_s (1 − g) stays
    the same (first-order similarity relation; Wyman, Patterson and Bohren
    1989, J. Math. Phys. 30, 2371, doi:10.1063/1.528566; Zhao, Ramamoorthi and
    Bala 2014, ACM TOG 33(4), doi:10.1145/2601097.2601104); absorption is kept.
    """
    r = scene.render
    sigma_t, albedo, g = float(r.cloud_extinction_per_m), float(r.cloud_albedo), float(r.cloud_g)
    if r.similarity_g < g:
        sigma_s = sigma_t * albedo * (1.0 - g) / (1.0 - r.similarity_g)
        sigma_a = sigma_t * (1.0 - albedo)
        sigma_t, albedo, g = sigma_s + sigma_a, sigma_s / (sigma_s + sigma_a), float(r.similarity_g)
    return sigma_t, albedo, g


def medium_optics(scene: Scene, optics: str | None = None) -> dict:
    """How a volume cloud's grid becomes a Mitsuba ``heterogeneous`` medium.

    Returns ``scale`` (factor on the grid's values to get the extinction [1/m]), ``albedo``
    (single-scattering albedo, a number or RGB [-]) and ``phase`` (Mitsuba phase-function dict).
    Bulk optics (the default): the grid is a relative density in [0, 1], the extinction
    ``render.cloud_extinction_per_m`` times it, through :func:`cloud_optics`. Microphysical optics
    (``render.cloud_optics = "microphysical"``): the grid is the extinction itself
    (:func:`synth.microphysics.extinction_grid`), the albedo the Mie albedo per channel and the
    phase function Mie's (:func:`synth.microphysics.phase_dict`), with the similarity relation only
    when ``render.microphysics.similarity_g`` asks for it.
    """
    r = scene.render
    if (optics or r.optics) == "microphysical":
        from synth import microphysics as _mp  # noqa: PLC0415

        m = r.microphysics_spec
        phase, f = _mp.phase_dict(m.phase, m.similarity_g, m.table_size, m.peak_truncation_deg)
        omega = np.asarray(_mp.rgb_albedo())
        if f == 1.0:
            return {"scale": 1.0, "albedo": omega.tolist(), "phase": phase}
        # sigma_s -> f sigma_s, sigma_a kept: sigma_t' = sigma_t (f omega + 1 - omega)
        k = f * omega + (1.0 - omega)
        scale = float(k[1])
        return {"scale": scale, "albedo": (f * omega / k).tolist(), "phase": phase}
    sigma_t, albedo, g = cloud_optics(scene)
    return {"scale": sigma_t, "albedo": albedo, "phase": {"type": "hg", "g": g}}


def volume_medium_dict(mi, scene: Scene, grid: np.ndarray, bmin, bmax, optics: str | None = None) -> dict:
    """Mitsuba dict of a volume cloud's ``heterogeneous`` medium over the box [bmin, bmax] (:func:`medium_optics`)."""
    o = medium_optics(scene, optics)
    alb = o["albedo"]
    return {
        "type": "heterogeneous",
        "albedo": {"type": "rgb", "value": list(alb)} if isinstance(alb, list) else alb,
        "scale": o["scale"],
        "sigma_t": {
            "type": "gridvolume",
            "grid": mi.VolumeGrid(np.ascontiguousarray(grid, np.float32)[..., None]),
            "to_world": mi.ScalarTransform4f().translate(np.asarray(bmin).tolist()).scale(
                (np.asarray(bmax) - np.asarray(bmin)).tolist()),
            "filter_type": "trilinear",
        },
        "phase": o["phase"],
    }


def volume_grids(scene: Scene, geoms, clouds) -> dict:
    """Grid, box min and box max of every volume cloud, by id: relative density (bulk optics) or
    extinction [1/m] (microphysical optics, :func:`synth.microphysics.lwc_grid`)."""
    r = scene.render
    out = {}
    for g, c in zip(geoms, clouds):
        if c.representation != "volume":
            continue
        if isinstance(c.spec, LesCloudSpec):
            from synth import microphysics as _mp  # noqa: PLC0415

            s = c.spec
            reff = s.reff
            if reff is None or not np.any(reff > 0):
                reff = None
            else:  # where the file has no radius for a cloudy cell, the droplet number's
                fill = _mp.effective_radius_m(s.lwc, r.microphysics_spec.droplet_number_per_cm3 * 1e6,
                                              r.microphysics_spec.dispersion_k)
                reff = np.where(reff > 0, reff, fill)
            out[c.id] = (_mp.extinction_grid(s.lwc, r.microphysics_spec, reff), s.bbox_min, s.bbox_max)
        elif r.optics == "microphysical":
            from synth import microphysics as _mp  # noqa: PLC0415

            m = r.microphysics_spec
            lwc, bmin, bmax = _mp.lwc_grid(g, m, c.spec.base_altitude_m, resolution=r.volume_resolution)
            out[c.id] = (_mp.extinction_grid(lwc, m), bmin, bmax)
        else:
            out[c.id] = density_grid(g, resolution=r.volume_resolution)
    return out


@dataclasses.dataclass
class _Built:
    scene: object
    shape_codes: dict  # registry id -> cloud_id code
    marker_shape_id: int | None
    marker_tris: int
    obstacle_ids: frozenset = frozenset()


def build_mitsuba_scene(
    scene: Scene,
    utc: _dt.datetime,
    geoms: list[CloudGeometry],
    clouds: list[ResolvedCloud],
    sensors: dict,
    densities: dict | None = None,
) -> _Built:
    """The Mitsuba scene of one frame: sky, ground, clouds (moved), markers and sensors."""
    from synth.backend import init_mitsuba  # noqa: PLC0415

    mi = init_mitsuba()
    import drjit as dr  # noqa: PLC0415

    r = scene.render
    any_volume = any(c.representation == "volume" for c in clouds)
    d: dict = {
        "type": "scene",
        "integrator": {"type": "volpath" if any_volume else "path", "max_depth": int(r.max_depth)},
    }
    sun = scene.sun_direction_enu(utc)
    if scene.sky.sun_scale > 0 or scene.sky.sky_scale > 0:
        d["sky"] = {
            "type": "sunsky",
            "sun_direction": [float(x) for x in sun],
            "turbidity": float(scene.sky.turbidity),
            "albedo": float(scene.sky.albedo),
            "sun_scale": float(scene.sky.sun_scale),
            "sky_scale": float(scene.sky.sky_scale),
            "sun_aperture": float(scene.sky.sun_aperture_deg),
        }
    codes_by_name: dict[str, int] = {}
    if scene.ground.enabled:
        half = scene.ground.size_m / 2.0
        d["ground"] = {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f().scale([half, half, 1.0]),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [scene.ground.albedo] * 3}},
        }
        codes_by_name["ground"] = _truth.GROUND
    disp = cloud_displacement_m(scene, utc)
    white = mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": [r.cloud_reflectance] * 3}})
    patterned = None
    null = None
    for g, c in zip(geoms, clouds):
        gm = g.translated(disp) if np.any(disp) else g
        name = f"cloud_{c.id}"
        if c.representation == "volume":
            dens, bmin, bmax = densities[c.id]
            bmin = bmin + disp
            bmax = bmax + disp
            medium = mi.load_dict(volume_medium_dict(mi, scene, dens, bmin, bmax,
                                                     "microphysical" if isinstance(c.spec, LesCloudSpec) else None))
            if null is None:
                null = mi.load_dict({"type": "null"})
            d[name] = _mi_mesh(mi, dr, name, gm.mesh.vertices, gm.mesh.faces, bsdf=null, interior=medium)
        elif r.cloud_texture > 0.0:
            # the pattern is fixed to the cloud: computed on its vertices before the wind moves it
            refl = np.clip(r.cloud_reflectance * (1.0 + r.cloud_texture * skin_pattern(g.mesh.vertices, g.id * 7919 + 17)),
                           0.0, 1.0)
            if patterned is None:
                patterned = mi.load_dict({"type": "diffuse",
                                          "reflectance": {"type": "mesh_attribute", "name": "vertex_color"}})
            d[name] = _mi_mesh(mi, dr, name, gm.mesh.vertices, gm.mesh.faces, bsdf=patterned,
                               vertex_values=np.repeat(refl[:, None], 3, axis=1))
        else:
            d[name] = _mi_mesh(mi, dr, name, gm.mesh.vertices, gm.mesh.faces, bsdf=white)
        codes_by_name[name] = c.id
    marker_tris = 0
    markers = calibration_markers(scene)
    if markers is not None:
        pts, facing = markers
        gspec = scene.calibration_grid
        if gspec.points_enu_m is None:
            ext = (gspec.count - 1) * gspec.spacing_m / 2.0 + gspec.plate_margin_m + gspec.marker_radius_m
            plate_centre = pts.mean(axis=0) + np.array([0.0, 0.0, gspec.marker_standoff_m])
            # Dark plate facing down (rectangle normal +z flipped) at height_m; the disks hang below it.
            d["plate"] = {
                "type": "rectangle",
                "to_world": mi.ScalarTransform4f()
                .translate(plate_centre.tolist())
                .rotate([1, 0, 0], 180.0)
                .scale([ext, ext, 1.0]),
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [gspec.plate_albedo] * 3}},
            }
            codes_by_name["plate"] = _truth.GROUND
            normals = None
        else:
            normals = scene.station_enu_m(scene.station(facing))[None, :] - pts
            normals[np.linalg.norm(normals, axis=1) == 0] = [0.0, 0.0, -1.0]
        v, f, marker_tris = _disk_fan(pts, gspec.marker_radius_m, normals)
        em = mi.load_dict({"type": "area", "radiance": {"type": "rgb", "value": [gspec.radiance] * 3}})
        blackb = mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0] * 3}})
        d["markers"] = _mi_mesh(mi, dr, "markers", v, f, bsdf=blackb, emitter=em)
        codes_by_name["markers"] = _truth.GROUND
    for j, (v, f, alb) in enumerate(obstacle_meshes(scene)):
        grey = mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": [alb] * 3}})
        d[f"obstacle_{j}"] = _mi_mesh(mi, dr, f"obstacle_{j}", v, f, bsdf=grey)
        codes_by_name[f"obstacle_{j}"] = _truth.GROUND
    d.update(sensors)
    try:
        ms = mi.load_dict(d)
    except Exception as exc:  # Mitsuba raises bare exceptions
        raise RenderError(f"scene {scene.name!r}: Mitsuba could not build the scene: {exc}") from exc
    shape_codes = {}
    marker_id = None
    obstacle_ids = set()
    for s in ms.shapes():
        sid = int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0])
        shape_codes[sid] = codes_by_name.get(s.id(), _truth.GROUND)
        if s.id() == "markers":
            marker_id = sid
        if s.id().startswith("obstacle_"):
            obstacle_ids.add(sid)
    return _Built(ms, shape_codes, marker_id, marker_tris, frozenset(obstacle_ids))


# -- truth by ray casting ------------------------------------------------------------------------


def cast_truth(built: _Built, camera: Camera, position_enu_m) -> dict:
    """Per-pixel truth from rays through the pixel centres of the true camera.

    Returns ``cloud_id`` (H, W) int16, ``position_enu_m`` (H, W, 3) float32,
    ``altitude_m`` offset-free ENU ``z`` (the caller adds the site altitude), and
    ``marker_id`` (H, W) int32 (0: no marker) when the scene has a grid.
    """
    from synth.backend import init_mitsuba  # noqa: PLC0415

    mi = init_mitsuba()
    import drjit as dr  # noqa: PLC0415

    lens = camera.lens
    H, W = lens.height, lens.width
    dirs, valid = _truth.pixel_rays(camera)
    flat = np.where(valid[..., None], dirs, np.array([0.0, 0.0, 1.0])).reshape(-1, 3).astype(np.float32)
    o = np.broadcast_to(np.asarray(position_enu_m, np.float32), flat.shape)
    ray = mi.Ray3f(mi.Point3f(np.ascontiguousarray(o.T)), mi.Vector3f(np.ascontiguousarray(flat.T)))
    si = built.scene.ray_intersect(ray)
    hit = np.array(si.is_valid(), dtype=bool)
    pos = np.array(si.p, dtype=np.float64).T if np.array(si.p).shape[0] == 3 else np.array(si.p, dtype=np.float64)
    sid = np.array(dr.reinterpret_array(mi.UInt32, si.shape), dtype=np.int64)
    prim = np.array(si.prim_index, dtype=np.int64)
    codes = np.zeros(len(flat), np.int16)
    for k, code in built.shape_codes.items():
        codes[(sid == k) & hit] = code
    codes[~hit] = _truth.SKY
    codes = codes.reshape(H, W)
    codes[~valid] = _truth.OUTSIDE
    pos = pos.reshape(H, W, 3)
    pos[~(hit.reshape(H, W) & valid)] = np.nan
    out = {"cloud_id": codes, "position_enu_m": pos.astype(np.float32)}
    if built.obstacle_ids:
        obst = np.isin(sid, list(built.obstacle_ids)) & hit
        out["obstacle"] = obst.reshape(H, W) & valid
    if built.marker_shape_id is not None:
        mk = np.where((sid == built.marker_shape_id) & hit, prim // max(built.marker_tris, 1) + 1, 0)
        mk = mk.reshape(H, W)
        mk[~valid] = 0
        out["marker_id"] = mk.astype(np.int32)
    return out


#: Samples per pixel in the window around the sun, per sample of the image.
SUN_WINDOW_SPP_FACTOR = 64
#: At least this many samples per pixel around the sun.
SUN_WINDOW_MIN_SPP = 16384
#: Stratified pixel positions: the disc's share of a pixel converges as N^-3/4, not N^-1/2.
SUN_WINDOW_SAMPLER = "multijitter"


def sun_window_spp(spp: int) -> int:
    """Samples per pixel in the window around the sun [-]."""
    return int(max(SUN_WINDOW_MIN_SPP, SUN_WINDOW_SPP_FACTOR * spp))


def sun_window(scene: Scene, camera: Camera, utc) -> tuple[int, int, int, int] | None:
    """Pixel window (x0, y0, width, height) around the sun's image, or None when it is not in view.

    The sun's disc (0.53 deg) covers about a pixel: at a few samples per pixel
    a camera ray hits it only by chance, so the sun would flicker in and out of
    the image. The window is rendered again with many more samples
    (:func:`sun_window_spp`) and pasted in, so the sun's pixels converge like
    a real sensor's area integral.
    """
    zen, _ = scene.sun(utc)
    if scene.sky.sun_scale <= 0 or (scene.ground.enabled and zen >= 90.0):
        return None
    pix = _truth.sun_pixel(camera, scene.sun_direction_enu(utc))
    if pix is None:
        return None
    lens = camera.lens
    # radius of the disc in pixels (local scale of the mapping at that zenith angle), plus a margin
    theta = float(np.arccos(np.clip((camera.mount.rotation.T @ scene.sun_direction_enu(utc))[2], -1, 1)))
    from allsky_core.lens import dradius_dtheta  # noqa: PLC0415

    scale = float(max(dradius_dtheta(lens.projection, theta, lens.f_px, lens.k), lens.radius(theta) / max(np.sin(theta), 1e-6)))
    k = int(math.ceil(scale * math.radians(scene.sky.sun_aperture_deg) / 2.0)) + 1
    u, v = int(round(pix[0])), int(round(pix[1]))
    x0, y0 = max(0, u - k), max(0, v - k)
    x1, y1 = min(lens.width, u + k + 1), min(lens.height, v + k + 1)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1 - x0, y1 - y0


def cast_code(built: _Built, origin_enu_m, direction_enu) -> int:
    """cloud_id code of the first thing a ray from ``origin_enu_m`` hits (0: sky)."""
    from synth.backend import init_mitsuba  # noqa: PLC0415

    mi = init_mitsuba()
    import drjit as dr  # noqa: PLC0415

    o = np.asarray(origin_enu_m, np.float32).reshape(3, 1)
    d = np.asarray(direction_enu, np.float32).reshape(3, 1)
    si = built.scene.ray_intersect(mi.Ray3f(mi.Point3f(o), mi.Vector3f(d)))
    if not bool(np.array(si.is_valid())[0]):
        return _truth.SKY
    sid = int(np.array(dr.reinterpret_array(mi.UInt32, si.shape))[0])
    return int(built.shape_codes.get(sid, _truth.GROUND))


# -- haze ---------------------------------------------------------------------------------------

#: Wavelengths of the R, G and B channels for the haze's Angstrom law [nm].
HAZE_WAVELENGTHS_NM = (610.0, 550.0, 465.0)


def sun_irradiance_rgb(scene: Scene, utc) -> np.ndarray:
    """Irradiance of the direct sun of the scene's ``sunsky`` on a plane facing it, RGB [radiance unit x sr]."""
    from synth.backend import init_mitsuba  # noqa: PLC0415

    mi = init_mitsuba()
    import drjit as dr  # noqa: PLC0415

    sky = scene.sky
    s = [float(x) for x in scene.sun_direction_enu(utc)]
    em = mi.load_dict({"type": "sunsky", "sun_direction": s, "turbidity": float(sky.turbidity),
                       "albedo": float(sky.albedo), "sun_scale": float(sky.sun_scale), "sky_scale": 0.0,
                       "sun_aperture": float(sky.sun_aperture_deg)})
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = mi.Vector3f(-s[0], -s[1], -s[2])
    radiance = np.array(em.eval(si), dtype=float).reshape(-1)[:3]
    half = math.radians(sky.sun_aperture_deg) / 2.0
    return radiance * 2.0 * math.pi * (1.0 - math.cos(half))


#: Random Fourier modes of :func:`haze_variation_factor`'s field [-].
HAZE_VARIATION_MODES = 256


def haze_variation_factor(east_north_m, sky) -> np.ndarray:
    """Factor on the haze's optical depth at horizontal site positions, shape ``east_north_m[..., 0]``.

    ``exp(s n - s^2 / 2)`` with ``s = sky.haze_variation`` and ``n`` a stationary Gaussian random
    field of unit variance over the site's (east, north) plane with covariance
    ``exp(-r^2 / (2 L^2))``, ``L = sky.haze_variation_scale_m``: a sum of
    :data:`HAZE_VARIATION_MODES` random Fourier modes (wave vectors drawn from the covariance's
    spectrum, ``N(0, 1 / L^2)`` per axis; phases uniform) seeded by ``sky.haze_variation_seed``.
    Its mean over the site is 1 (lognormal), so ``haze_optical_depth`` stays the site's mean.
    """
    xy = np.asarray(east_north_m, dtype=float)
    s = float(sky.haze_variation)
    if s <= 0.0:
        return np.ones(xy.shape[:-1])
    rng = np.random.default_rng(int(sky.haze_variation_seed))
    k = rng.standard_normal((HAZE_VARIATION_MODES, 2)) / float(sky.haze_variation_scale_m)
    phase = rng.uniform(0.0, 2.0 * math.pi, HAZE_VARIATION_MODES)
    flat = xy.reshape(-1, 2)
    n = np.zeros(len(flat))
    step = 1 << 18  # pixels x 16 modes at a time: bounded memory
    for j in range(0, len(flat), step):
        for i in range(0, HAZE_VARIATION_MODES, 16):
            n[j:j + step] += np.cos(flat[j:j + step] @ k[i:i + 16].T + phase[i:i + 16]).sum(axis=-1)
    n = n.reshape(xy.shape[:-1]) * math.sqrt(2.0 / HAZE_VARIATION_MODES)
    return np.exp(s * n - 0.5 * s * s)


def _haze_variation_map(d, mu, H, position_enu_m, sky) -> np.ndarray:
    """:func:`haze_variation_factor` per pixel of directions ``d`` (H, W, 3), taken where each
    leaves the haze's first e-folding height; on a grid of about 256 px across, interpolated
    linearly (the field is smooth on its correlation length, far larger than a pixel's footprint
    but near the horizon)."""
    step = max(1, min(d.shape[:2]) // 256)
    ds, ms = np.nan_to_num(d[::step, ::step]), mu[::step, ::step]
    horiz = np.hypot(ds[..., 0], ds[..., 1])
    reach = H * horiz / ms
    unit = ds[..., :2] / np.maximum(horiz, 1e-12)[..., None]
    f = haze_variation_factor(np.asarray(position_enu_m, dtype=float)[:2] + unit * reach[..., None], sky)
    if step == 1:
        return f
    from scipy import ndimage  # noqa: PLC0415

    vv, uu = np.mgrid[: d.shape[0], : d.shape[1]].astype(float) / step
    return ndimage.map_coordinates(f, [vv, uu], order=1, mode="nearest")


def apply_haze(radiance: np.ndarray, scene: Scene, camera: Camera, position_enu_m, hit_enu_m: np.ndarray,
               sun_direction_enu, sun_irradiance) -> np.ndarray:
    """Radiance seen through the scene's haze layer (``sky.haze_*``), (H, W, 3).

    A layer of aerosol whose extinction falls off as ``exp(-z / H)`` above the ground, of vertical
    optical depth ``tau(lambda) = tau_550 (lambda / 550 nm)^-alpha``. Along each pixel's ray to
    what it hits (``hit_enu_m``, NaN for the sky) the slant optical depth is
    ``beta_0 d (1 - exp(-dz / H)) / (dz / H)`` (``d`` the distance, ``dz`` the rise, ``beta_0 =
    tau / H``), ``tau / cos(zenith)`` to the sky. What lies behind is dimmed by ``T = exp(-tau_s)``
    and the layer adds the sunlight it scatters, ``omega E_sun P(Theta) (1 - T)`` (``Theta`` the
    angle from the sun; ``P = ((1 - f) P_HG + f) / (4 pi)``, ``f = haze_diffuse_fraction`` standing
    in for the light scattered more than once, which is nearly isotropic). Approximations, stated:
    no true multiple scattering (``f`` is a tuned share, not a solution of the transfer), the
    sunlight inside the layer taken as the direct sun at the camera (no shadows of clouds in the
    haze, no extra dimming of the sun within the layer), a plane-parallel layer. A post-hoc term on
    the rendered radiance, not a medium in the path tracer: exact where it is cheap (geometry of
    the path, phase function), approximate in the light it adds. With ``sky.haze_variation`` the
    vertical optical depth along a pixel's direction is that of the haze where the direction
    leaves the layer's first e-folding height (``H tan(zenith)`` out), times
    :func:`haze_variation_factor` there, whatever the ray hits (a cloud, the ground).
    """
    sky = scene.sky
    if sky.haze_optical_depth <= 0.0:
        return radiance
    d, valid = camera.unproject(camera.lens.pixel_grid())
    lam = np.asarray(HAZE_WAVELENGTHS_NM)
    tau = sky.haze_optical_depth * (lam / 550.0) ** (-sky.haze_angstrom)  # (3,)
    H = sky.haze_scale_height_m
    mu = np.clip(d[..., 2], 0.02, 1.0)
    vec = np.asarray(hit_enu_m, dtype=float) - np.asarray(position_enu_m, dtype=float)
    hit = np.all(np.isfinite(vec), axis=-1)
    dist = np.linalg.norm(np.nan_to_num(vec), axis=-1)
    x = np.nan_to_num(vec[..., 2]) / H
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(np.abs(x) < 1e-6, 1.0, -np.expm1(-x) / x)
    path = np.where(hit, dist / H * g, 1.0 / mu)  # slant optical depth per unit vertical tau [-]
    if sky.haze_variation > 0.0:
        path = path * _haze_variation_map(d, mu, H, position_enu_m, sky)
    T = np.exp(-path[..., None] * tau)
    cos_t = np.clip(d @ np.asarray(sun_direction_enu, float), -1.0, 1.0)
    gg = sky.haze_g
    fd = sky.haze_diffuse_fraction
    phase = ((1 - fd) * (1 - gg * gg) / (1 + gg * gg - 2 * gg * cos_t) ** 1.5 + fd) / (4.0 * math.pi)  # [1/sr]
    add = sky.haze_albedo * np.asarray(sun_irradiance, float) * phase[..., None] * (1.0 - T)
    out = radiance * T + add
    return np.where(valid[..., None], out, radiance).astype(radiance.dtype)


# -- the camera response -----------------------------------------------------------------------


def apply_camera_response(radiance, settings, seed: int, camera: Camera, exposure_offset_ev: float = 0.0):
    """8-bit image and info through :func:`synth.response.apply_response`."""
    from synth.response import apply_response  # noqa: PLC0415

    _, valid = _truth.pixel_rays(camera)
    return apply_response(radiance, settings, seed, valid_mask=valid, lens=camera.lens,
                          exposure_offset_ev=exposure_offset_ev)


def bracket_members(settings) -> list[tuple[str, float]]:
    """(label, exposure offset [stops]) of a station's bracket, darkest first; [] without one.

    Labels are ``low``/``med``/``high`` for three members (as ``allsky ingest`` names them),
    else ``ev-2.0``, ``ev+0.0``, ...
    """
    evs = sorted(float(e) for e in settings.bracket_ev)
    if not evs:
        return []
    if len(evs) == 3:
        return list(zip(("low", "med", "high"), evs))
    return [(f"ev{e:+.1f}", e) for e in evs]


#: Shutter speeds a camera writes to EXIF, in third stops [s] (1/8000 s to 30 s).
_NOMINAL_SHUTTER_S = tuple(
    [1 / d for d in (8000, 6400, 5000, 4000, 3200, 2500, 2000, 1600, 1250, 1000, 800, 640, 500, 400, 320, 250,
                     200, 160, 125, 100, 80, 60, 50, 40, 30, 25, 20, 15, 13, 10, 8, 6, 5, 4)]
    + [0.3, 0.4, 0.5, 0.6, 0.8, 1.0, 1.3, 1.6, 2.0, 2.5, 3.2, 4.0, 5.0, 6.0, 8.0, 10.0, 13.0, 15.0, 20.0, 25.0,
       30.0])


def nominal_shutter_s(t: float) -> float:
    """The third-stop shutter speed a camera's EXIF names for an exposure of ``t`` s (1/1280 s
    reads 1/1250 s, as on the real wahrsis4 bracket); beyond the table, ``t`` itself."""
    if not (_NOMINAL_SHUTTER_S[0] / 1.2 <= t <= _NOMINAL_SHUTTER_S[-1] * 1.2):
        return float(t)
    return float(min(_NOMINAL_SHUTTER_S, key=lambda n: abs(math.log(n / t))))


def camera_local_time(settings, utc: _dt.datetime) -> _dt.datetime:
    """What the camera's clock reads at ``utc`` (naive local time, ``clock_utc_offset_h``)."""
    return (utc + _dt.timedelta(hours=float(settings.clock_utc_offset_h))).replace(tzinfo=None)


def encode_jpeg_exif(image: np.ndarray, quality: int, *, local_time: _dt.datetime | None = None,
                     exposure_time_s: float | None = None, settings=None) -> bytes:
    """JPEG bytes of an 8-bit RGB image with EXIF: ``DateTimeOriginal`` (+ ``SubSecTimeOriginal``),
    ``ExposureTime``, ``FNumber``, ``ISOSpeedRatings``, ``Make`` and ``Model`` (what is known)."""
    import io  # noqa: PLC0415
    from fractions import Fraction  # noqa: PLC0415

    from PIL import Image, TiffImagePlugin  # noqa: PLC0415

    ex = Image.Exif()
    if settings is not None and settings.camera_make:
        ex[0x010F] = settings.camera_make
    if settings is not None and settings.camera_model:
        ex[0x0110] = settings.camera_model
    sub = ex.get_ifd(0x8769)
    if local_time is not None:
        stamp = local_time.strftime("%Y:%m:%d %H:%M:%S")
        ex[0x0132] = stamp
        sub[0x9003] = stamp
        sub[0x9291] = f"{local_time.microsecond // 10000:02d}"
    if exposure_time_s is not None:
        fr = Fraction(exposure_time_s).limit_denominator(100000)
        sub[0x829A] = TiffImagePlugin.IFDRational(fr.numerator, fr.denominator)
    if settings is not None and settings.f_number is not None:
        fr = Fraction(settings.f_number).limit_denominator(100)
        sub[0x829D] = TiffImagePlugin.IFDRational(fr.numerator, fr.denominator)
    if settings is not None and settings.iso is not None:
        sub[0x8827] = int(settings.iso)
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, np.uint8), "RGB").save(
        buf, format="JPEG", quality=int(quality), exif=ex.tobytes())
    return buf.getvalue()


def _write_frame_image(path, image, settings, utc, exposure_offset_ev, info):
    """The frame's 8-bit image, as PNG, or as JPEG with the camera's EXIF."""
    from allsky_core.io import atomic_write_bytes, atomic_write_image  # noqa: PLC0415

    if settings.format != "jpeg":
        return atomic_write_image(path, image, format="png")
    return atomic_write_bytes(path, encode_jpeg_exif(
        image, settings.jpeg_quality, local_time=camera_local_time(settings, utc),
        exposure_time_s=None if info.get("exposure_time_s") is None else nominal_shutter_s(info["exposure_time_s"]),
        settings=settings))


# -- the render directory -----------------------------------------------------------------------


def _frame_seed(seed: int, frame: int, station: int) -> int:
    return int((seed * 1_000_003 + frame * 1009 + station * 101) % (2**31 - 1))


def render_scene(
    scene,
    out_dir,
    *,
    size: int | None = None,
    spp: int | None = None,
    seed: int | None = None,
    stations=None,
    progress: bool = True,
    force: bool = False,
    scale: float | None = None,
) -> pathlib.Path:
    """Render a scene into a render directory (``docs/formats.md``), atomically.

    Parameters
    ----------
    scene : Scene, str, pathlib.Path or dict
        The scene, or anything :func:`synth.scene.load_scene` accepts.
    out_dir : path-like
        Directory to create (replaced if it exists, only once the render succeeded).
    size : int, optional
        Square image size for every station [px] (scales each lens).
    spp : int, optional
        Samples per pixel [-].
    seed : int, optional
        Render and noise seed [-].
    stations : sequence of str or str, optional
        Names of the stations to render (comma-separated string allowed); all by default.
    progress : bool
        Show a progress bar over stations x frames.
    scale : float, optional
        Scale every station's image by this factor, keeping its aspect ratio
        (:func:`synth.scene.scale_cameras`); not together with ``size``.
    force : bool
        Replace ``out_dir`` even when it is not a complete previous render (by default only an absent
        or empty folder, or a finished render, with its ``.allsky-output.json`` marker, is replaced).

    Returns
    -------
    pathlib.Path
        The render directory.

    Raises
    ------
    SceneError
        Invalid scene or an unknown station name.
    RenderError
        Mitsuba failed.
    """
    from synth.backend import init_mitsuba  # noqa: PLC0415
    from allsky_core.io import (  # noqa: PLC0415
        atomic_directory,
        atomic_write_exr,
        atomic_write_image,
        atomic_write_json,
        atomic_write_npz,
        atomic_write_text,
    )
    from synth.sensor import sensor_dict  # noqa: PLC0415

    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    scene = load_scene(scene, size=size, spp=spp, seed=seed)
    if scale is not None:
        if scene.render.size is not None:
            raise SceneError("give either a square size or a scale (aspect ratio kept), not both")
        from synth.scene import scale_cameras  # noqa: PLC0415

        scene = scale_cameras(scene, scale)
    if isinstance(stations, str):
        stations = [s.strip() for s in stations.split(",") if s.strip()]
    if stations is not None:
        for name in stations:
            scene.station(name)  # raises SceneError naming the station
        if not stations:
            raise SceneError("stations: expected at least one station name")
    scene = resolved_scene(scene, stations)
    out = pathlib.Path(out_dir)
    from allsky_core.io import check_replaceable  # noqa: PLC0415
    from allsky_core.validation import check_memory  # noqa: PLC0415

    check_replaceable(out, "render", force)  # before any work; checked again under the lock
    check_memory(render_memory_bytes(scene), f"scene {scene.name!r}: rendering {_size_words(scene)}",
                 "use a smaller --size or --spp")
    if scene.render.denoise:
        from synth.denoise import DenoiseError, available  # noqa: PLC0415

        if not available():
            raise DenoiseError(f"scene {scene.name!r}: render.denoise: the OIDN denoiser (package 'pyoidn') is not "
                               "available; install it or set render.denoise = false")
    mi = init_mitsuba()
    r = scene.render
    clouds = resolve_clouds(scene)
    geoms = build_cloud_geometry(scene, clouds)
    densities = volume_grids(scene, geoms, clouds)
    rep_by_id = {c.id: c.representation for c in clouds}
    cams = {s.name: scene.camera(s) for s in scene.stations}
    pos = {s.name: scene.station_enu_m(s) for s in scene.stations}
    times = scene.frames_utc
    markers = calibration_markers(scene)

    bar = None
    if progress:
        from tqdm import tqdm  # noqa: PLC0415

        bar = tqdm(total=len(times) * len(scene.stations), desc=f"render {scene.name}", unit="img")
    try:
        with atomic_directory(out, verb="render", force=force) as tmp:
            atomic_write_text(tmp / "scene.toml", scene.to_toml())
            frames_obs = {s.name: [] for s in scene.stations}
            frames_truth = {s.name: [] for s in scene.stations}
            for s in scene.stations:
                (tmp / s.name / "truth").mkdir(parents=True)
            for fi, utc in enumerate(times):
                sensors = {
                    f"sensor_{s.name}": sensor_dict(
                        cams[s.name], pos[s.name], spp=r.spp, seed=_frame_seed(r.seed, fi, si)
                    )
                    for si, s in enumerate(scene.stations)
                }
                sun_windows = {}
                for si, s in enumerate(scene.stations):
                    win = sun_window(scene, cams[s.name], utc)
                    if win is not None:
                        sun_windows[s.name] = win
                        sensors[f"sunwin_{s.name}"] = sensor_dict(
                            cams[s.name], pos[s.name], spp=sun_window_spp(r.spp),
                            sampler=SUN_WINDOW_SAMPLER, seed=_frame_seed(r.seed + 7, fi, si),
                            film_extra={"crop_offset_x": win[0], "crop_offset_y": win[1],
                                        "crop_width": win[2], "crop_height": win[3]},
                        )
                built = build_mitsuba_scene(scene, utc, geoms, clouds, sensors, densities)
                by_id = {x.id(): x for x in built.scene.sensors()}
                zen_deg, az_deg = scene.sun(utc)
                sun_dir = scene.sun_direction_enu(utc)
                disp = cloud_displacement_m(scene, utc)
                for si, s in enumerate(scene.stations):
                    cam = cams[s.name]
                    fseed = _frame_seed(r.seed, fi, si)
                    try:
                        img = mi.render(built.scene, sensor=by_id[f"sensor_{s.name}"], seed=fseed, spp=r.spp)
                    except Exception as exc:  # Mitsuba raises bare exceptions
                        raise RenderError(f"scene {scene.name!r}, station {s.name!r}, frame {fi}: {exc}") from exc
                    radiance = np.array(img, dtype=np.float32)[..., :3]
                    if r.denoise:
                        from synth.denoise import denoise_radiance  # noqa: PLC0415

                        radiance = denoise_radiance(radiance, _truth.pixel_rays(cam)[1])
                    sun_code = cast_code(built, pos[s.name], sun_dir)
                    # Behind an opaque (surface) cloud or the ground nothing of the disc shows.
                    opaque = sun_code == _truth.GROUND or (sun_code > 0 and rep_by_id[sun_code] == "surface")
                    if s.name in sun_windows and not opaque:
                        x0, y0, w, h = sun_windows[s.name]
                        try:
                            patch = mi.render(built.scene, sensor=by_id[f"sunwin_{s.name}"],
                                              seed=_frame_seed(r.seed + 7, fi, si), spp=sun_window_spp(r.spp))
                        except Exception as exc:  # Mitsuba raises bare exceptions
                            raise RenderError(f"scene {scene.name!r}, station {s.name!r}, frame {fi}: {exc}") from exc
                        radiance[y0 : y0 + h, x0 : x0 + w] = np.array(patch, dtype=np.float32)[..., :3]
                    t = cast_truth(built, cam, pos[s.name])
                    if scene.sky.haze_optical_depth > 0.0:
                        radiance = apply_haze(radiance, scene, cam, pos[s.name], t["position_enu_m"], sun_dir,
                                              sun_irradiance_rgb(scene, utc))
                    members = bracket_members(s.sensor)
                    base_ev = min((e for _, e in members), key=abs) if members else 0.0
                    image, info = apply_camera_response(radiance, s.sensor, fseed, cam, base_ev)
                    _check_exposure(image, cam, f"scene {scene.name!r}, station {s.name!r}, frame {fi}")
                    ext = "jpg" if s.sensor.format == "jpeg" else "png"
                    sdir = tmp / s.name
                    _write_frame_image(sdir / f"frame_{fi:03d}.{ext}", image, s.sensor, utc, base_ev, info)
                    bracket = []
                    for k, (label, ev) in enumerate(members):
                        # each member its own exposure of the same radiance, with its own noise
                        bimg, binfo = (image, info) if ev == base_ev else apply_camera_response(
                            radiance, s.sensor, fseed + 7919 * (k + 1), cam, ev)
                        stamp = camera_local_time(s.sensor, utc).strftime("%Y-%m-%d-%H-%M-%S")
                        name = f"{stamp}-{s.name}-{label}.{ext}"
                        _write_frame_image(sdir / name, bimg, s.sensor, utc, ev, binfo)
                        bracket.append({"image": name, "label": label,
                                        "exposure_s": nominal_shutter_s(binfo["exposure_time_s"]),
                                        "utc": format_utc(utc)})
                    atomic_write_exr(sdir / f"frame_{fi:03d}.exr", radiance)
                    t["altitude_m"] = (t["position_enu_m"][..., 2] + scene.site.altitude_m).astype(np.float32)
                    atomic_write_npz(sdir / "truth" / f"frame_{fi:03d}.npz", **t)
                    t["sun_occluded_by"] = None if sun_code == _truth.SKY else int(sun_code)
                    frames_obs[s.name].append(
                        {"utc": format_utc(utc), "image": f"frame_{fi:03d}.{ext}", "radiance": f"frame_{fi:03d}.exr",
                         **({"exposure_s": nominal_shutter_s(info["exposure_time_s"])}
                            if "exposure_time_s" in info else {}),
                         **({"brackets": bracket} if bracket else {})}
                    )
                    frames_truth[s.name].append(
                        _frame_truth(scene, fi, utc, cam, pos[s.name], t, clouds, geoms, disp,
                                     (zen_deg, az_deg), sun_dir, info, markers)
                    )
                    if bar is not None:
                        bar.update(1)
                del built
            for s in scene.stations:
                atomic_write_json(tmp / s.name / "observation.json", observation_record(scene, s, frames_obs[s.name]))
                atomic_write_json(
                    tmp / s.name / "truth" / "truth.json",
                    {
                        "format": TRUTH_FORMAT,
                        "scene": scene.name,
                        "station": s.name,
                        "camera": cams[s.name].to_dict(),
                        "position_enu_m": pos[s.name],
                        "site": scene.site.model_dump(),
                        "frames": frames_truth[s.name],
                    },
                )
    finally:
        if bar is not None:
            bar.close()
    return out


#: Rough memory of a render per pixel [bytes]: truth rays and hit records, radiance, response, PNG/EXR buffers.
RENDER_BYTES_PER_PIXEL = 400
#: Rough memory of Mitsuba's wavefront per sample [bytes].
RENDER_BYTES_PER_SAMPLE = 48
#: What the renderer needs besides [bytes] (Mitsuba, Dr.Jit's LLVM kernels, Python).
RENDER_BASE_BYTES = 600 * 2**20


def render_memory_bytes(scene: Scene) -> int:
    """A rough upper estimate of the memory a render of ``scene`` needs [bytes] (the largest station)."""
    spp = int(scene.render.spp)
    worst = 0
    for s in scene.stations:
        lens = scene.camera(s).lens
        px = int(lens.width) * int(lens.height)
        worst = max(worst, px * (RENDER_BYTES_PER_PIXEL + RENDER_BYTES_PER_SAMPLE * spp))
    return RENDER_BASE_BYTES + worst


def _size_words(scene: Scene) -> str:
    lens = max((scene.camera(s).lens for s in scene.stations), key=lambda L: L.width * L.height)
    return f"{lens.width} x {lens.height} px at {scene.render.spp} samples per pixel"


def _warn(msg: str) -> None:
    import sys  # noqa: PLC0415

    print(f"allsky render: warning: {msg}", file=sys.stderr, flush=True)


#: A frame whose image circle is this dark (fraction of pixels at <= 2 DN) or this bright (>= 254 DN) is flagged.
EXPOSURE_WARN_FRACTION = 0.99


def _check_exposure(image: np.ndarray, camera: Camera, where: str) -> None:
    """Warn about a frame that is black or saturated all over its image circle."""
    _, valid = _truth.pixel_rays(camera)
    px = image.reshape(-1, image.shape[-1])[valid.reshape(-1)] if valid.any() else image.reshape(-1, image.shape[-1])
    if px.size == 0:
        return
    dark = float(np.mean(px.max(axis=1) <= 2))
    bright = float(np.mean(px.min(axis=1) >= 254))
    if dark >= EXPOSURE_WARN_FRACTION:
        _warn(f"{where}: the image is black ({100 * dark:.1f} % of the image circle at 0-2 DN): check "
              "sensor.exposure_ev, the sun's position and the ground (is the camera covered?)")
    elif bright >= EXPOSURE_WARN_FRACTION:
        _warn(f"{where}: the image is saturated ({100 * bright:.1f} % of the image circle at 254-255 DN): "
              "check sensor.exposure_ev")


def observation_record(scene: Scene, station, frames: list[dict]) -> dict:
    """observation.json: only what a field team knows (GPS position, UTC, nominal lens and mount, wind)."""
    lat, lon, alt = scene.enu_to_geodetic(scene.station_enu_m(station))
    spec = station.camera
    w, h = scene.camera(station).lens.width, scene.camera(station).lens.height
    return {
        "format": OBSERVATION_FORMAT,
        "scene": scene.name,
        "station": station.name,
        "position": {"latitude_deg": lat, "longitude_deg": lon, "altitude_m": alt},
        "lens": {"projection": spec.projection, "fov_deg": float(spec.fov_deg), "width": int(w), "height": int(h)},
        "wind": None
        if scene.wind is None
        else {"speed_mps": float(scene.wind.speed_mps), "direction_deg": float(scene.wind.direction_deg)},
        "mount": station.nominal_mount.to_observation(),
        "frames": frames,
    }


def _frame_truth(scene, fi, utc, cam, pos, t, clouds, geoms, disp, sun, sun_dir, info, markers) -> dict:
    cid = t["cloud_id"]
    bases = [c.spec.base_altitude_m - scene.site.altitude_m - pos[2] for c in clouds]
    bases = [b for b in bases if b > 0]
    plane = float(min(bases)) if bases else 1000.0
    rec = {
        "utc": format_utc(utc),
        "arrays": f"frame_{fi:03d}.npz",
        "sun": {
            "zenith_deg": sun[0],
            "azimuth_deg": sun[1],
            # below the horizon the ground hides it, even inside a > 180 deg field of view
            "pixel": _truth.sun_pixel(cam, sun_dir) if not (scene.ground.enabled and sun[0] >= 90.0) else None,
            "occluded_by": t.get("sun_occluded_by"),
        },
        "cloud_fraction": {**_truth.cloud_fraction(cid, cam, plane_height_m=plane), "plane_height_m": plane},
        "response": info,
        "clouds": [],
    }
    if "obstacle" in t:
        rec["obstacle_pixels"] = int(np.count_nonzero(t["obstacle"]))
    for c, g in zip(clouds, geoms):
        x, y, z = (np.asarray(g.centre_enu_m) + disp).tolist()
        lat, lon, _ = scene.enu_to_geodetic([x, y, z])
        cx, cy = (np.asarray(g.plan_centroid_m) + disp[:2]).tolist()
        clat, clon, _ = scene.enu_to_geodetic([cx, cy, z])
        rec["clouds"].append(
            {
                "id": c.id,
                "base_altitude_m": float(c.spec.base_altitude_m),
                "top_altitude_m": float(c.spec.top_altitude_m),
                "centre_enu_m": [x, y, z],
                "centre_latitude_deg": lat,
                "centre_longitude_deg": lon,
                "centroid_enu_m": [cx, cy, z],
                "centroid_latitude_deg": clat,
                "centroid_longitude_deg": clon,
                "width_m": float(c.spec.width_m),
                "displacement_m": [float(v) for v in disp],
                "representation": c.representation,
                "visible_pixels": int(np.count_nonzero(cid == c.id)),
            }
        )
    les = {}
    for c in clouds:
        if isinstance(c.spec, LesCloudSpec):
            e = c.spec.entry
            les.setdefault(e.path, {"path": e.path, "time_index": e.time_index, "threshold_g_m3": e.threshold_g_m3,
                                    "cloud_cover": c.spec.cloud_cover, "cloud_ids": []})["cloud_ids"].append(c.id)
    if les:
        rec["les"] = list(les.values())
    if markers is not None and fi == 0:
        pts, station_name = markers
        pix, ok = cam.project(pts - np.asarray(pos))
        zen, az = zenith_azimuth_from_enu(pts - np.asarray(pos))
        seen = np.bincount(t["marker_id"].ravel(), minlength=len(pts) + 1)[1:] if "marker_id" in t else None
        rec["markers"] = [
            {
                "id": i + 1,
                "position_enu_m": pts[i].tolist(),
                "pixel": pix[i].tolist() if ok[i] else None,
                "zenith_deg": math.degrees(zen[i]),
                "azimuth_deg": math.degrees(az[i]),
                "visible_pixels": int(seen[i]) if seen is not None else None,
            }
            for i in range(len(pts))
        ]
        rec["calibration_grid"] = {**scene.calibration_grid.model_dump(), "station": station_name}
    return rec
