"""A 3-D picture of a scene: stations, clouds, the sun direction and the cameras' view cones.

Drawn off screen with pyvista (VTK) in the scene's ENU frame (x east, y north,
z up, metres); the picture is a quick check of a scene file before rendering.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np

from allsky_core.errors import InputError
from synth.scene import Scene, load_scene


def _pv_mesh(pv, tm):
    faces = np.hstack([np.full((len(tm.faces), 1), 3), tm.faces]).astype(np.int64).ravel()
    return pv.PolyData(np.asarray(tm.vertices, float), faces)


def view_scene(scene, out_png, *, frame: int = 0, window_size=(1200, 900)) -> pathlib.Path:
    """Write a PNG picture of the scene at one frame.

    Parameters
    ----------
    scene : Scene, str, pathlib.Path or dict
        The scene (anything :func:`synth.scene.load_scene` accepts).
    out_png : path-like
        PNG file to write.
    frame : int
        Frame index (clouds moved by the wind, the sun of that time) [-].
    window_size : (int, int)
        Picture size [px].

    Returns
    -------
    pathlib.Path
    """
    import pyvista as pv  # noqa: PLC0415

    from allsky_core.io import atomic_write_png  # noqa: PLC0415
    from synth.render import build_cloud_geometry, calibration_markers, cloud_displacement_m, resolve_clouds  # noqa: PLC0415

    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    times = scene.frames_utc
    if not 0 <= frame < len(times):
        raise InputError(f"frame: expected 0 to {len(times) - 1}, got {frame}")
    utc = times[frame]
    clouds = resolve_clouds(scene)
    geoms = build_cloud_geometry(scene, clouds)
    disp = cloud_displacement_m(scene, utc)
    stations = [(s, scene.station_enu_m(s)) for s in scene.stations]

    markers = calibration_markers(scene)
    pts = [p for _, p in stations] + [g.bounds[i] + disp for g in geoms for i in (0, 1)]
    if markers is not None:
        pts += [markers[0].min(axis=0), markers[0].max(axis=0)]
    pts = np.array(pts)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = float(max(hi[0] - lo[0], hi[1] - lo[1], 1000.0 if geoms else 2.0))
    centre = (lo + hi) / 2.0
    top = float(hi[2]) if geoms else span / 2

    pl = pv.Plotter(off_screen=True, window_size=list(window_size))
    pl.set_background("white")
    ground = pv.Plane(center=(centre[0], centre[1], 0.0), direction=(0, 0, 1),
                      i_size=1.4 * span, j_size=1.4 * span)
    pl.add_mesh(ground, color="#c8b89a", opacity=0.6)
    for g, c in zip(geoms, clouds):
        m = _pv_mesh(pv, g.translated(disp).mesh if np.any(disp) else g.mesh)
        pl.add_mesh(m, color="#f4f4f4" if c.representation == "surface" else "#dde6f0", smooth_shading=True,
                    specular=0.1)
        b = g.bounds[1] + disp
        pl.add_point_labels([[*(np.asarray(g.centre_enu_m[:2]) + disp[:2]), b[2]]], [f"cloud {c.id}"],
                            font_size=12, point_size=1, shape_opacity=0.3)
    bases = [g.base_z_m for g in geoms]
    if markers is not None:
        bases.append(float(markers[0][:, 2].min()))
    cone_h = float(min(bases)) if bases else span / 4
    marker = max(span / 150.0, 0.01)
    for s, p in stations:
        pl.add_mesh(pv.Sphere(radius=marker, center=p), color="red")
        cam = scene.camera(s)
        # The cloud-fraction mask (70 deg from the zenith, synth.truth) up to the lowest base.
        half = min(cam.lens.fov_deg / 2.0, 70.0)
        axis = cam.mount.rotation[:, 2]
        h = cone_h - p[2] if cone_h > p[2] else span / 4
        radius = h * math.tan(math.radians(half))
        cone = pv.Cone(center=p + axis * h / 2.0, direction=-axis, height=h, radius=radius, resolution=48,
                       capping=False)
        pl.add_mesh(cone, color="orange", opacity=0.10)
        pl.add_mesh(cone.extract_feature_edges(boundary_edges=True, feature_edges=False, manifold_edges=False),
                    color="darkorange", line_width=2)
        pl.add_point_labels([p], [s.name], font_size=16, text_color="red", point_size=1, shape_opacity=0.3)
    if markers is not None:
        g = scene.calibration_grid
        c = markers[0].mean(axis=0)
        ext = (g.count - 1) * g.spacing_m + 2 * (g.plate_margin_m + g.marker_radius_m)
        pl.add_mesh(pv.Plane(center=c + [0, 0, 0.001], direction=(0, 0, 1), i_size=ext, j_size=ext),
                    color="#303030", opacity=0.8)
        pl.add_points(markers[0], color="yellow", point_size=4, render_points_as_spheres=True)
    sun = scene.sun_direction_enu(utc)
    zen, az = scene.sun(utc)
    L = 0.35 * max(span, top)
    origin = np.array([centre[0], centre[1], 0.0])
    pl.add_mesh(pv.Arrow(start=origin, direction=sun, scale=L, tip_length=0.08, shaft_radius=0.005, tip_radius=0.02),
                color="gold")
    pl.add_point_labels([origin + sun * L], [f"sun  zenith {zen:.1f} deg, azimuth {az:.1f} deg"], font_size=14,
                        text_color="darkgoldenrod", point_size=1, shape_opacity=0.3)
    pl.add_axes(xlabel="E", ylabel="N", zlabel="Up")
    pl.add_text(f"{scene.name}  {utc:%Y-%m-%d %H:%M:%S} UTC", font_size=12, color="black")
    pl.camera_position = [
        (centre[0] - 1.2 * span, centre[1] - 1.6 * span, max(top, span) * 1.1),
        (centre[0], centre[1], top / 3),
        (0, 0, 1),
    ]
    img = pl.screenshot(return_img=True)
    pl.close()
    return atomic_write_png(out_png, np.ascontiguousarray(img[..., :3]))
