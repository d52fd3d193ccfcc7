"""Cumulus clouds: watertight meshes with flat bases, and heterogeneous density grids.

A cumulus is a smooth union of spheres (a big low body and smaller turrets on
its upper surface: the "cauliflower" top), cut by the horizontal base plane.
The signed distance field (SDF) is sampled on a grid and turned into a
triangle mesh with marching cubes (Lorensen and Cline 1987, as implemented by
scikit-image, Lewiner et al. 2003). The mesh is rescaled so that its base lies
exactly at the base altitude, its highest point at the top altitude and its
horizontal bounding box is ``width_m`` wide in east and north.

The volume representation uses the same SDF: density = smooth inside-ness x
fractal noise, zero outside the mesh and below the base.

All coordinates here are in the scene's ENU frame (z = metres above the site).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from allsky_core.errors import InputError

#: Grid resolution of the mesh SDF along the horizontal axes [cells].
MESH_RESOLUTION = 56
#: Normalised thickness of the soft edge of the density [-].
EDGE_SOFTNESS = 0.08

#: Default rounding of a cumulus's lower edge (:func:`cloud_shape`) [-]. At 0.5 the flat base
#: spans 0.86-0.92 of the width (rms diameter) and the sides meet it steeply, as the WMO Cloud
#: Atlas's "nearly horizontal" cumulus base; 1 is the undercut extreme (flat base 0.39-0.76 of
#: the width, the cloud overhanging it all round), 0 the square one (the cloud widest at its base).
DEFAULT_BASE_ROUNDING = 0.5


class CloudError(InputError):
    """A cloud or cloud field cannot be built as asked."""


@dataclasses.dataclass(frozen=True)
class CloudShape:
    """The sphere set of one cumulus in normalised coordinates.

    The normalised frame maps the cloud's bounding box to x, y in [-1, 1] and
    z in [0, 1] (0 = base, 1 = top).
    """

    centres: np.ndarray  # (N, 3)
    radii: np.ndarray  # (N,)
    smooth: float = 0.06


def cloud_shape(seed: int, base_rounding: float = DEFAULT_BASE_ROUNDING) -> CloudShape:
    """Random sphere set of a cumulus (deterministic for a seed).

    Parameters
    ----------
    seed : int
        Shape seed [-].
    base_rounding : float
        Height of the body spheres' centres above the base plane, as a fraction
        of the generator's own (0.18-0.32 of the normalised height) [-]. At 1
        the base plane cuts the body spheres below their equators: the lower
        edge is rounded and undercut (seeds 1, 2, 3, 14: the widest extent lies
        20-30 % of the thickness above the base, and the flat base is 11-21 %
        of the plan view's convex hull). At 0 it cuts them at their equators:
        the sides meet the base at right angles, the cloud is widest at its
        base, and the flat base is 90-92 % of the plan view. The WMO
        International Cloud Atlas (WMO-No. 407, II.2.3.1) describes the cumulus
        base as "relatively dark and nearly horizontal": 1 is the undercut
        extreme of that. The default, :data:`DEFAULT_BASE_ROUNDING` (0.5), lies
        between: the flat base is 74-80 % of the plan view (seeds 1, 2, 3, 14)
        and its rms diameter 0.86-0.92 of the width (0.39-0.76 at 1), the widest
        extent 14-29 % of the thickness above the base (``bench/bench_frontier.py``). The turrets and the random draws do not
        depend on it, so a seed keeps its plan view.
    """
    if not 0.0 <= base_rounding <= 1.0:
        raise CloudError(f"base_rounding: expected a fraction in [0, 1], got {base_rounding!r}")
    rng = np.random.default_rng(seed)
    c, r = [], []
    # Body: a ring of large spheres around a central one, centred low so the
    # base cut is wide and flat.
    c.append([0.0, 0.0, 0.30 * base_rounding])
    r.append(0.55)
    n_body = int(rng.integers(5, 8))
    for i in range(n_body):
        a = 2 * math.pi * (i + rng.uniform(-0.3, 0.3)) / n_body
        d = rng.uniform(0.35, 0.55)
        c.append([d * math.cos(a), d * math.sin(a), rng.uniform(0.18, 0.32) * base_rounding])
        r.append(rng.uniform(0.32, 0.45))
    # Turrets: smaller spheres stacked higher, nearer the middle.
    n_tur = int(rng.integers(6, 11))
    for _ in range(n_tur):
        z = rng.uniform(0.45, 0.78)
        rho = rng.uniform(0.16, 0.28)
        reach = max(0.05, (1.0 - z) * 0.75)
        a = rng.uniform(0, 2 * math.pi)
        d = reach * math.sqrt(rng.uniform(0, 1))
        c.append([d * math.cos(a), d * math.sin(a), z])
        r.append(rho)
    # A crowning dome.
    c.append([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.8])
    r.append(0.2)
    return CloudShape(np.asarray(c, float), np.asarray(r, float))


def shape_vscale(width_m: float, thickness_m: float) -> float:
    """Vertical stretch of the SDF metric: thickness / half-width, kept within [0.5, 1.8] [-].

    Within that range the spheres come out round in metres; beyond it they are
    stretched, so that the body always reaches the base plane.
    """
    return float(np.clip(thickness_m / (width_m / 2.0), 0.5, 1.8))


def _smooth_min(a, b, k):
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def shape_sdf(shape: CloudShape, x, y, z, vscale: float = 1.0, cut: bool = True):
    """Signed distance (negative inside) of the cloud in normalised units.

    ``vscale`` stretches z before measuring distances, so spheres look round
    after the (anisotropic) rescaling to metres. ``cut`` intersects the body
    with the half-space above the base plane z = 0.
    """
    d = None
    for (cx, cy, cz), rho in zip(shape.centres, shape.radii):
        s = np.sqrt((x - cx) ** 2 + (y - cy) ** 2 + ((z - cz) * vscale) ** 2) - rho
        d = s if d is None else _smooth_min(d, s, shape.smooth)
    # Cauliflower texture: small bumps on the upper surface only.
    bumps = 0.025 * np.sin(17.0 * x + 3.0) * np.sin(19.0 * y + 1.0) * np.sin(23.0 * z * vscale + 2.0)
    d = d + bumps * np.clip(z / 0.3, 0.0, 1.0)
    return np.maximum(d, -z) if cut else d


@dataclasses.dataclass(frozen=True)
class CloudGeometry:
    """A placed cumulus in ENU: its mesh and the map from normalised coordinates."""

    id: int
    mesh: "object"  # trimesh.Trimesh
    centre_enu_m: tuple[float, float, float]  # base centre (x, y, z_base)
    base_z_m: float
    top_z_m: float
    width_m: float
    shape: CloudShape
    #: normalised -> ENU: enu = offset + scale * p_normalised_after_fit
    offset: np.ndarray
    scale: np.ndarray
    #: normalised bounds of the raw marching-cubes mesh (min, max), used to fit
    raw_min: np.ndarray
    raw_max: np.ndarray

    @functools.cached_property
    def plan_centroid_m(self) -> tuple[float, float]:
        """Area centroid (east, north) of the cloud's plan view, its mesh projected vertically [m].

        Where the cloud is on a map, and what a footprint centroid (thesis section 2.2.4)
        estimates; ``centre_enu_m`` is instead the middle of the horizontal extent, which a
        single protruding turret moves. The triangles are rasterised at 1/1000 of the width
        (8 sub-pixel bits), so the centroid is exact to well under 0.1 % of the width.
        """
        import cv2  # noqa: PLC0415

        v, f = np.asarray(self.mesh.vertices)[:, :2], np.asarray(self.mesh.faces)
        px = self.width_m / 1000.0
        lo = v.min(axis=0) - 2 * px
        n = np.ceil((v.max(axis=0) + 2 * px - lo) / px).astype(int)
        img = np.zeros((n[1], n[0]), np.uint8)
        tris = np.round((v - lo) / px * 256).astype(np.int32)[f]
        for tri in tris:  # one at a time: fillPoly on all of them would cancel overlaps by parity
            cv2.fillConvexPoly(img, tri, 1, shift=8)
        rows, cols = np.nonzero(img)  # OpenCV puts pixel centres at integer coordinates
        e, nn = lo + px * np.array([cols.mean(), rows.mean()])
        return float(e), float(nn)

    def translated(self, dxyz) -> "CloudGeometry":
        """The same cloud moved by ``dxyz`` [m]."""
        d = np.asarray(dxyz, float)
        m = self.mesh.copy()
        m.apply_translation(d)
        c = tuple(float(a + b) for a, b in zip(self.centre_enu_m, d))
        return dataclasses.replace(self, mesh=m, centre_enu_m=c, offset=self.offset + d)

    def to_normalised(self, enu):
        """ENU points [m] -> normalised cloud coordinates."""
        return (np.asarray(enu, float) - self.offset) / self.scale

    @property
    def bounds(self) -> np.ndarray:
        return np.asarray(self.mesh.bounds)


def cumulus_mesh(
    centre_xy_m,
    base_z_m: float,
    top_z_m: float,
    width_m: float,
    seed: int = 0,
    cloud_id: int = 1,
    resolution: int = MESH_RESOLUTION,
    base_rounding: float = DEFAULT_BASE_ROUNDING,
) -> CloudGeometry:
    """A watertight cumulus mesh with a flat base at ``base_z_m``.

    Parameters
    ----------
    centre_xy_m : (2,) array_like
        East and north of the base centre [m].
    base_z_m, top_z_m : float
        Base and top height in ENU (above the site) [m].
    width_m : float
        East-west and north-south extent of the cloud [m].
    seed : int
        Shape seed [-].
    cloud_id : int
        Id of the cloud (>= 1) [-].
    resolution : int
        Marching-cubes cells across the cloud [-].
    base_rounding : float
        Rounding of the lower edge, 0 (sides meet the base at right angles) to
        1 (undercut); :data:`DEFAULT_BASE_ROUNDING` by default; see :func:`cloud_shape` [-].

    Returns
    -------
    CloudGeometry
    """
    import trimesh  # noqa: PLC0415
    from skimage.measure import marching_cubes  # noqa: PLC0415

    if not top_z_m > base_z_m:
        raise CloudError(f"top_z_m ({top_z_m:g}) must be above base_z_m ({base_z_m:g})")
    if not width_m > 0:
        raise CloudError(f"width_m: expected a positive width, got {width_m!r}")
    thick = top_z_m - base_z_m
    vscale = shape_vscale(width_m, thick)
    shape = cloud_shape(seed, base_rounding)
    n = int(resolution)
    h = 2.4 / n
    xs = np.arange(-1.2, 1.2 + h / 2, h)
    # Sample in isotropic units q = z * vscale (the SDF's own metric); levels
    # are offset by half a cell so the base plane q = 0 falls between them.
    qmax = float(np.max(shape.centres[:, 2] * vscale + shape.radii)) + shape.smooth + 0.1
    qs = np.arange(-1.5 * h, qmax + h, h)
    X, Y, Q = np.meshgrid(xs, xs, qs, indexing="ij")
    sdf = shape_sdf(shape, X, Y, Q / vscale, vscale)
    # Outer layer of the grid must be outside so the surface closes.
    sdf[0, :, :] = sdf[-1, :, :] = sdf[:, 0, :] = sdf[:, -1, :] = sdf[:, :, 0] = sdf[:, :, -1] = 1.0
    verts, faces, _, _ = marching_cubes(sdf, level=0.0, spacing=(h, h, h), allow_degenerate=False)
    verts = verts + np.array([xs[0], xs[0], qs[0]])
    # Snap the base: crossings of the plane (on the vertical edges between the
    # levels -h/2 and +h/2) lie on it; the levels themselves stay where they are.
    verts[:, 2] = np.where(verts[:, 2] < 0.4 * h, 0.0, verts[:, 2]) / vscale
    mesh = trimesh.Trimesh(verts, faces, process=True)
    parts = mesh.split(only_watertight=False)
    if len(parts) > 1:
        mesh = max(parts, key=lambda m: abs(m.volume))
    mesh.fix_normals()
    raw_min = mesh.vertices.min(axis=0).copy()
    raw_max = mesh.vertices.max(axis=0).copy()
    if raw_min[2] != 0.0:
        raise CloudError(f"cumulus seed {seed}: base not flat (min z {raw_min[2]:g})")
    # Fit to the requested box: x, y extents = width, z from base to top.
    span = raw_max - raw_min
    scale = np.array([width_m / span[0], width_m / span[1], thick / span[2]])
    cx, cy = float(centre_xy_m[0]), float(centre_xy_m[1])
    mid = (raw_min + raw_max) / 2.0
    offset = np.array([cx - mid[0] * scale[0], cy - mid[1] * scale[1], base_z_m])
    v = mesh.vertices * scale + offset
    v[mesh.vertices[:, 2] == 0.0, 2] = base_z_m  # exactly flat, exactly at the base
    mesh = trimesh.Trimesh(v, mesh.faces, process=False)
    if not mesh.is_watertight:
        raise CloudError(f"cumulus seed {seed}: marching cubes gave a mesh that is not watertight")
    return CloudGeometry(
        id=int(cloud_id),
        mesh=mesh,
        centre_enu_m=(cx, cy, float(base_z_m)),
        base_z_m=float(base_z_m),
        top_z_m=float(top_z_m),
        width_m=float(width_m),
        shape=shape,
        offset=offset,
        scale=scale,
        raw_min=raw_min,
        raw_max=raw_max,
    )


# -- density ------------------------------------------------------------------------------


#: Wavelengths of the surface clouds' skin pattern (:func:`skin_pattern`), largest first [m].
SKIN_WAVELENGTHS_M = (160.0, 80.0, 40.0, 20.0)


def skin_pattern(points_m, seed: int) -> np.ndarray:
    """A smooth pattern in [-1, 1] over the horizontal position of points on a cloud's skin [-].

    Four octaves (``SKIN_WAVELENGTHS_M``, amplitude halving per octave) of products of two
    crossed sinusoids, each octave turned and shifted at random (deterministic for a seed): the
    mottled brightness of a cumulus base, with no single direction or wavelength. It depends on
    east and north only, so a flat base is patterned all over.

    Parameters
    ----------
    points_m : ndarray of shape (N, 3)
        Points in the cloud's own frame (before any wind displacement) [m].
    seed : int
        Pattern seed [-].
    """
    p = np.asarray(points_m, float)
    rng = np.random.default_rng(seed)
    out = np.zeros(p.shape[0])
    total = 0.0
    for i, lam in enumerate(SKIN_WAVELENGTHS_M):
        k = 2.0 * math.pi / lam
        ang = rng.uniform(0.0, math.pi)
        ph = rng.uniform(0.0, 2.0 * math.pi, 2)
        a, b = math.cos(ang), math.sin(ang)
        amp = 0.5 ** i
        out += amp * np.sin(k * (a * p[:, 0] + b * p[:, 1]) + ph[0]) * np.sin(k * (-b * p[:, 0] + a * p[:, 1]) + ph[1])
        total += amp
    return out / total


def fractal_noise(shape, seed: int, octaves: int = 4, base_cells: int = 4) -> np.ndarray:
    """Smooth fractal value noise in [0, 1] on a grid of ``shape`` [-]."""
    from scipy.ndimage import zoom  # noqa: PLC0415

    rng = np.random.default_rng(seed)
    out = np.zeros(shape, dtype=np.float64)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = base_cells * 2**o
        coarse = rng.uniform(size=tuple(max(2, int(math.ceil(cells * s / max(shape)))) + 1 for s in shape))
        f = [s / c for s, c in zip(shape, coarse.shape)]
        up = zoom(coarse, f, order=3, mode="reflect", grid_mode=True)
        up = up[tuple(slice(0, s) for s in shape)]
        out += amp * up
        total += amp
        amp *= 0.5
    out /= total
    lo, hi = out.min(), out.max()
    return (out - lo) / max(hi - lo, 1e-12)


def cloud_grid(geom: CloudGeometry, resolution: int = 64):
    """Cell-centre samples of a cloud's bounding box and its soft body there.

    Returns ``Z`` (Z, Y, X) the cells' ENU heights [m], ``p`` (Z, Y, X, 3) their positions in the
    shape's normalised frame, ``inside`` (Z, Y, X) in [0, 1] (the distance field softened over
    :data:`EDGE_SOFTNESS`; sides and top soft, the flat base sharp, so the lowest cells are dense
    right down to the base plane and the visible base is the true base within a fraction of a
    cell; zero below it is the caller's, via ``p[..., 2] < 0``), and the box ``bbox_min``,
    ``bbox_max`` [m]. ``resolution`` cells span the longest horizontal axis.
    """
    bmin, bmax = geom.bounds
    size = bmax - bmin
    nx = int(resolution)
    nz = max(8, int(round(nx * size[2] / max(size[0], size[1]))))
    ny = nx
    xs = bmin[0] + (np.arange(nx) + 0.5) / nx * size[0]
    ys = bmin[1] + (np.arange(ny) + 0.5) / ny * size[1]
    zs = bmin[2] + (np.arange(nz) + 0.5) / nz * size[2]
    Z, Y, X = np.meshgrid(zs, ys, xs, indexing="ij")
    p = geom.to_normalised(np.stack([X, Y, Z], axis=-1))
    # The mesh was rescaled from the raw normalised frame: go back to it.
    vscale = shape_vscale(geom.width_m, geom.top_z_m - geom.base_z_m)
    sdf = shape_sdf(geom.shape, p[..., 0], p[..., 1], p[..., 2], vscale, cut=False)
    return Z, p, np.clip(-sdf / EDGE_SOFTNESS, 0.0, 1.0), bmin, bmax


def density_grid(geom: CloudGeometry, resolution: int = 64, seed: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Relative density in [0, 1] of a cloud on a grid over its mesh's bounding box.

    Parameters
    ----------
    geom : CloudGeometry
    resolution : int
        Cells along the longest horizontal axis [-].
    seed : int, optional
        Noise seed; the cloud's shape seed by default [-].

    Returns
    -------
    density : ndarray of shape (Z, Y, X), float32
        Zero outside the mesh and below the base; samples at cell centres
        (Mitsuba's ``gridvolume`` convention), the lowest row half a cell
        above the base [-].
    bbox_min, bbox_max : ndarray of shape (3,)
        ENU box the grid spans (cell-centred samples) [m].
    """
    Z, p, inside, bmin, bmax = cloud_grid(geom, resolution)
    nz, ny, nx = Z.shape
    noise = fractal_noise((nz, ny, nx), seed if seed is not None else geom.id * 7919 + 13)
    dens = inside * (0.35 + 0.65 * noise)
    dens[p[..., 2] < 0.0] = 0.0
    return dens.astype(np.float32), bmin, bmax


# -- random fields ------------------------------------------------------------------------


def place_field(field, exclude_enu_m=(), site_altitude_m: float = 0.0):
    """Random non-overlapping cumulus clouds for a :class:`synth.scene.CloudField`.

    Clouds are placed by random sequential addition of their footprint discs
    (diameter ``width_m`` plus ``gap_m``) inside the square ``extent_m``, and
    outside the square ``inner_extent_m`` about the same centre, until ``count``
    clouds, or a footprint cover of ``cloud_fraction`` of that area, is reached.

    Returns
    -------
    list of dict
        Cumulus entries (``centre_enu_m``, ``base_altitude_m``, ``top_altitude_m``,
        ``width_m``, ``seed``, ``base_rounding``) ready for :class:`synth.scene.Cumulus`.

    Raises
    ------
    CloudError
        The target count or fraction cannot be reached without overlaps.
    """
    rng = np.random.default_rng(field.seed)
    ext = field.extent_m
    cx0, cy0 = field.centre_enu_m
    placed: list[tuple[float, float, float]] = []
    out = []
    inner = float(field.inner_extent_m)
    area_total = ext * ext - inner * inner
    covered = 0.0
    tries = 0
    max_tries = 20000

    def done():
        if field.count is not None:
            return len(out) >= field.count
        return covered / area_total >= field.cloud_fraction

    while not done():
        tries += 1
        if tries > max_tries:
            what = f"count {field.count}" if field.count is not None else f"cloud_fraction {field.cloud_fraction:g}"
            raise CloudError(
                f"clouds field (seed {field.seed}): cannot place {what} without overlaps in extent_m {ext:g} "
                f"(placed {len(out)}, footprint cover {covered / area_total:.3f}); enlarge extent_m or narrow width_m"
            )
        w = rng.uniform(*field.width_m)
        r = w / 2.0
        x = cx0 + rng.uniform(-ext / 2 + r, ext / 2 - r) if ext > w else cx0
        y = cy0 + rng.uniform(-ext / 2 + r, ext / 2 - r) if ext > w else cy0
        if inner > 0 and abs(x - cx0) < inner / 2 + r and abs(y - cy0) < inner / 2 + r:
            continue
        if any(math.hypot(x - px, y - py) < r + pr + field.gap_m for px, py, pr in placed):
            continue
        base = rng.uniform(*field.base_altitude_m)
        if field.top_altitude_m is not None:
            top = rng.uniform(*field.top_altitude_m)
        else:
            top = base + rng.uniform(*(field.thickness_m or (500.0, 1500.0)))
        bad = False
        for p in exclude_enu_m:
            z = p[2] + site_altitude_m
            if base <= z <= top and math.hypot(x - p[0], y - p[1]) <= r:
                bad = True
        if bad:
            continue
        placed.append((x, y, r))
        covered += math.pi * r * r
        out.append(
            {
                "type": "cumulus",
                "centre_enu_m": [float(x), float(y)],
                "base_altitude_m": float(base),
                "top_altitude_m": float(top),
                "width_m": float(w),
                "seed": int(rng.integers(0, 2**31 - 1)),
                "base_rounding": float(field.base_rounding),
            }
        )
    return out
