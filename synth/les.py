"""Cloud fields from large-eddy simulations (LES): netCDF liquid water placed over a site.

A scene entry ``[[clouds]] type = "les"`` (:class:`synth.scene.LesClouds`) names a netCDF
file (read with xarray: netCDF4/HDF5 files through ``h5netcdf``, netCDF3 through scipy) and
the variables to use; ``docs/les.md`` lists the variables, units and dimension names of common
LES codes. The field's liquid water (LWC [kg/m^3], or a mixing ratio q_l [kg/kg] times the air
density) on a regular horizontal grid, with heights that may be stretched, is resampled to a
uniform grid in z, cut into clouds by connected components of LWC above ``threshold_g_m3``
(3-D, faces, edges and corners touching: :func:`scipy.ndimage.label`), and each cloud becomes
a volume cloud of its own: a marching-cubes boundary at the threshold (its truth surface) and
the extinction β = 3 LWC / (2 ρ_w r_eff) inside, r_eff from the file or from the droplet number
of ``render.microphysics`` (:mod:`synth.microphysics`), with the Mie phase function.

The domain's horizontal centre goes to ``centre_enu_m`` and its z = 0 to ``surface_altitude_m``
(above sea level); or, with ``base_altitude_m``, the lowest cloud base is put there. Wind moves
the clouds as it moves every other cloud of the scene (``[wind]``). The truth comes from the
field itself: each cloud's base (lower face of its lowest cloudy cell) and top (upper face of
its highest), and the projected cloud cover of the domain.
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib

import numpy as np

from allsky_core.errors import InputError

#: Names tried, in order, for each role when the entry does not name the variable.
LWC_NAMES = ("lwc", "LWC", "clw", "qlw_content")
QL_NAMES = ("ql", "qc", "qcloud", "qlc", "QC", "QCLOUD", "q_l")
REFF_NAMES = ("reff", "re", "r_eff", "REFF", "rel")
RHO_NAMES = ("rho", "rhoref", "rhobf", "rhof", "rho_ref", "RHO", "rhoa")
X_NAMES = ("x", "xt", "xh", "xc", "x_center", "xu")
Y_NAMES = ("y", "yt", "yh", "yc", "y_center", "yv")
Z_NAMES = ("z", "zt", "zf", "zh", "zc", "zu_3d", "zu", "height", "z_center")
TIME_NAMES = ("time", "t", "Time")

_UNITS_TO_KG_M3 = {"kg/m3": 1.0, "kg m-3": 1.0, "kg/m^3": 1.0, "kg m**-3": 1.0,
                   "g/m3": 1e-3, "g m-3": 1e-3, "g/m^3": 1e-3, "g m**-3": 1e-3}
_UNITS_TO_KG_KG = {"kg/kg": 1.0, "kg kg-1": 1.0, "kg kg**-1": 1.0, "1": 1.0, "": 1.0,
                   "g/kg": 1e-3, "g kg-1": 1e-3, "g kg**-1": 1e-3}
_UNITS_TO_M = {"m": 1.0, "meter": 1.0, "meters": 1.0, "um": 1e-6, "µm": 1e-6, "micron": 1e-6,
               "microns": 1e-6, "micrometer": 1e-6, "mum": 1e-6, "km": 1e3}


class LesError(InputError):
    """An LES file cannot be read or used as asked."""


@dataclasses.dataclass(frozen=True)
class LesField:
    """Liquid water of an LES snapshot on a uniform grid, in the field's own metres.

    ``lwc`` (Z, Y, X) [kg/m^3], ``reff`` (Z, Y, X) [m] or None, cell centres ``x``, ``y``, ``z``
    [m] (uniform spacing), ``source`` (path).
    """

    lwc: np.ndarray
    reff: np.ndarray | None
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    source: str

    @property
    def spacing(self) -> np.ndarray:
        """(dx, dy, dz) [m]."""
        return np.array([self.x[1] - self.x[0], self.y[1] - self.y[0], self.z[1] - self.z[0]])


@dataclasses.dataclass(frozen=True)
class LesCloud:
    """One connected cloud of an LES field, in the field's metres (z above the field's z = 0).

    ``index`` is the component's label (1, 2, ...), ``mask`` (Z, Y, X) bool on the grid crop
    ``slices``; ``base_m``, ``top_m`` the lower face of its lowest and the upper face of its
    highest cloudy cell; ``centre_xy_m`` the middle of its horizontal extent; ``width_m`` the
    larger horizontal extent; ``cells`` its volume in cells.
    """

    index: int
    slices: tuple
    base_m: float
    top_m: float
    centre_xy_m: tuple[float, float]
    width_m: float
    cells: int


def _pick(ds, given, names, role, path, required=True):
    if given is not None:
        if given not in ds.variables:
            raise LesError(f"{path}: no variable {given!r} ({role}); the file has {sorted(map(str, ds.variables))}")
        return given
    for n in names:
        if n in ds.variables:
            return n
    if required:
        raise LesError(f"{path}: no {role} variable found (tried {list(names)}); name it in the scene entry; "
                       f"the file has {sorted(map(str, ds.variables))}")
    return None


def _units(da) -> str:
    return str(da.attrs.get("units", "")).strip()


def _to_factor(units: str, table: dict, what: str, path, var) -> float:
    u = units.replace(" ", " ").strip()
    if u in table:
        return table[u]
    raise LesError(f"{path}: variable {var!r}: units {units!r} not understood for {what}; "
                   f"expected one of {sorted(k for k in table if k)}")


def _coord(da, names, role, path):
    for d in da.dims:
        if d in names:
            return d
    raise LesError(f"{path}: cannot tell the {role} dimension of {da.name!r} (dims {list(da.dims)}; "
                   f"expected one of {list(names)})")


def load_les(path, *, lwc_variable=None, ql_variable=None, reff_variable=None, density_variable=None,
             density_kg_m3: float | None = None, time_index: int = 0) -> LesField:
    """Read an LES snapshot's liquid water (and r_eff) from netCDF into a :class:`LesField`.

    Variables: ``lwc_variable`` (LWC, kg/m^3 or g/m^3), else ``ql_variable`` (liquid water
    mixing ratio, kg/kg or g/kg) times the air density (``density_variable``: a profile over z
    or a full field [kg/m^3]; else ``density_kg_m3``; else the ISA density at each height).
    ``reff_variable`` (m or µm) is optional. Without names the usual ones are tried
    (:data:`LWC_NAMES`, :data:`QL_NAMES`, ...). Dimensions: (time,) z, y, x in any order, named
    as in :data:`X_NAMES` etc., coordinates in metres (km accepted by their ``units``).
    """
    import xarray as xr  # noqa: PLC0415

    p = pathlib.Path(path)
    if not p.exists():
        raise LesError(f"{p}: LES file not found")
    ds = None
    errors = []
    for engine in ("h5netcdf", "scipy", None):
        try:
            ds = xr.open_dataset(p, engine=engine, decode_times=False)
            break
        except Exception as exc:  # noqa: BLE001 - try the next backend
            errors.append(f"{engine}: {exc}")
    if ds is None:
        raise LesError(f"{p}: not a readable netCDF file ({'; '.join(errors)[:400]})")
    with ds:
        lwc_name = _pick(ds, lwc_variable, LWC_NAMES, "liquid water content", p,
                         required=False) if ql_variable is None else None
        ql_name = None
        if lwc_name is None:
            ql_name = _pick(ds, ql_variable, QL_NAMES, "liquid water (LWC or mixing ratio)", p)
        var = lwc_name or ql_name
        da = ds[var]
        tdim = next((d for d in da.dims if d in TIME_NAMES), None)
        if tdim is not None:
            n = da.sizes[tdim]
            if not -n <= time_index < n:
                raise LesError(f"{p}: time_index {time_index} out of range (the file has {n} times)")
            da = da.isel({tdim: time_index})
        elif time_index not in (0, -1):
            raise LesError(f"{p}: time_index {time_index}: variable {var!r} has no time dimension")
        if da.ndim != 3:
            raise LesError(f"{p}: variable {var!r}: expected 3 spatial dimensions (z, y, x), got {list(da.dims)}")
        zd, yd, xd = (_coord(da, Z_NAMES, "height", p), _coord(da, Y_NAMES, "y", p), _coord(da, X_NAMES, "x", p))
        da = da.transpose(zd, yd, xd)
        coords = []
        for d in (zd, yd, xd):
            c = ds[d] if d in ds.variables else None
            v = np.asarray(c.values if c is not None else np.arange(da.sizes[d]), float)
            f = _to_factor(_units(c), _UNITS_TO_M, "a coordinate", p, d) if c is not None and _units(c) else 1.0
            coords.append(v * f)
        z, y, x = coords
        for name, c in (("z", z), ("y", y), ("x", x)):
            if c.size < 2 or not np.all(np.diff(c) > 0):
                raise LesError(f"{p}: coordinate {name}: expected at least 2 strictly increasing values")
        for name, c in (("y", y), ("x", x)):
            d = np.diff(c)
            if np.ptp(d) > 1e-3 * d.mean():
                raise LesError(f"{p}: coordinate {name}: the horizontal grid must be uniform")
        vals = np.asarray(da.values, float)
        if not np.all(np.isfinite(vals)):
            vals = np.where(np.isfinite(vals), vals, 0.0)
        if lwc_name is not None:
            lwc = vals * _to_factor(_units(ds[lwc_name]), _UNITS_TO_KG_M3, "an LWC", p, lwc_name)
        else:
            ql = vals * _to_factor(_units(ds[ql_name]), _UNITS_TO_KG_KG, "a mixing ratio", p, ql_name)
            rho_name = _pick(ds, density_variable, RHO_NAMES, "air density", p, required=False) \
                if density_kg_m3 is None else None
            if rho_name is not None:
                r = ds[rho_name]
                rt = next((d for d in r.dims if d in TIME_NAMES), None)
                if rt is not None:
                    r = r.isel({rt: time_index})
                rv = np.asarray(r.values, float)
                if rv.ndim == 1 and rv.size == z.size:
                    rho = rv[:, None, None]
                elif rv.shape == ql.shape:
                    rho = rv
                elif rv.ndim == 3:
                    rho = np.asarray(r.transpose(*[d for d in (zd, yd, xd) if d in r.dims]).values, float)
                else:
                    raise LesError(f"{p}: density {rho_name!r}: expected a profile over {zd} or a field like {var!r}")
            elif density_kg_m3 is not None:
                rho = float(density_kg_m3)
            else:
                from synth.microphysics import RD, isa_temperature_pressure  # noqa: PLC0415

                tp = np.array([isa_temperature_pressure(float(h)) for h in z])
                rho = (tp[:, 1] / (RD * tp[:, 0]))[:, None, None]
            lwc = ql * rho
        reff = None
        rname = _pick(ds, reff_variable, REFF_NAMES, "effective radius", p, required=reff_variable is not None)
        if rname is not None:
            r = ds[rname]
            rt = next((d for d in r.dims if d in TIME_NAMES), None)
            if rt is not None:
                r = r.isel({rt: time_index})
            unit = _units(r) or "m"
            reff = np.asarray(r.transpose(zd, yd, xd).values, float) * _to_factor(unit, _UNITS_TO_M,
                                                                                  "an effective radius", p, rname)
            reff = np.where(np.isfinite(reff), reff, 0.0)
    lwc = np.maximum(lwc, 0.0)
    # a uniform grid in z (Mitsuba's grid volumes are regular): resample stretched heights linearly
    dz = np.diff(z)
    if np.ptp(dz) > 1e-3 * dz.mean():
        step = float(dz.min())
        zu = np.arange(z[0], z[-1] + step / 2, step)
        lwc = _resample_z(lwc, z, zu)
        if reff is not None:
            reff = _resample_z(reff, z, zu)
        z = zu
    return LesField(lwc, reff, x, y, z, str(p))


def _resample_z(a, z, zu):
    idx = np.clip(np.searchsorted(z, zu) - 1, 0, len(z) - 2)
    w = ((zu - z[idx]) / (z[idx + 1] - z[idx]))[:, None, None]
    return a[idx] * (1 - w) + a[idx + 1] * w


def label_clouds(field: LesField, threshold_kg_m3: float, min_cells: int = 1) -> tuple[np.ndarray, list[LesCloud]]:
    """Connected clouds (26-connected cells of LWC > threshold) and their truth (:class:`LesCloud`)."""
    from scipy import ndimage  # noqa: PLC0415

    mask = field.lwc > threshold_kg_m3
    labels, n = ndimage.label(mask, structure=np.ones((3, 3, 3), bool))
    dx, dy, dz = field.spacing
    out = []
    relabel = np.zeros(n + 1, np.int32)
    for i, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is None:
            continue
        cells = int(np.count_nonzero(labels[sl] == i))
        if cells < min_cells:
            continue
        relabel[i] = len(out) + 1
        zs, ys, xs = sl
        base = float(field.z[zs.start] - dz / 2)
        top = float(field.z[zs.stop - 1] + dz / 2)
        x0, x1 = field.x[xs.start] - dx / 2, field.x[xs.stop - 1] + dx / 2
        y0, y1 = field.y[ys.start] - dy / 2, field.y[ys.stop - 1] + dy / 2
        out.append(LesCloud(len(out) + 1, sl, base, top, (float(x0 + x1) / 2, float(y0 + y1) / 2),
                            float(max(x1 - x0, y1 - y0)), cells))
    return relabel[labels], out


def cloud_cover(labels: np.ndarray) -> float:
    """Projected cloud cover of the domain: fraction of columns with any cloudy cell [-]."""
    return float(np.mean((labels > 0).any(axis=0)))


def cloud_mesh_and_grid(field: LesField, labels: np.ndarray, cloud: LesCloud, threshold_kg_m3: float,
                        origin_enu_m) -> tuple[object, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """The cloud's boundary mesh (marching cubes at the threshold, ENU) and its LWC (and r_eff) grid.

    ``origin_enu_m`` is where the field's (x, y, z) = (0, 0, 0) goes in ENU. Returns
    (trimesh, lwc (Z, Y, X), bbox_min, bbox_max, reff or None) with the grid's cells
    cell-centred in the box (Mitsuba's ``gridvolume``), one empty cell of margin all round.
    """
    import trimesh  # noqa: PLC0415
    from skimage.measure import marching_cubes  # noqa: PLC0415

    zs, ys, xs = cloud.slices
    pad = 1
    sl = tuple(slice(s.start, s.stop) for s in (zs, ys, xs))
    own = labels[sl] == cloud.index
    lwc = np.where(own, field.lwc[sl], 0.0)
    lwc = np.pad(lwc, pad)
    reff = None if field.reff is None else np.pad(np.where(own, field.reff[sl], 0.0), pad)
    dx, dy, dz = field.spacing
    o = np.asarray(origin_enu_m, float)
    # ENU of the first (padded) cell centre
    c0 = o + np.array([field.x[xs.start] - pad * dx, field.y[ys.start] - pad * dy, field.z[zs.start] - pad * dz])
    # marching cubes on the (x, y, z) ordering; level just above the threshold's value
    vol = np.transpose(lwc, (2, 1, 0))
    verts, faces, _, _ = marching_cubes(vol, level=threshold_kg_m3, spacing=(dx, dy, dz), allow_degenerate=False)
    mesh = trimesh.Trimesh(verts + c0, faces, process=True)
    mesh.fix_normals()
    shape = np.array(lwc.shape[::-1], float)  # (X, Y, Z)
    spacing = np.array([dx, dy, dz])
    bmin = c0 - spacing / 2
    bmax = bmin + shape * spacing
    return mesh, lwc, bmin, bmax, reff


@functools.lru_cache(maxsize=4)
def _cached_field(path: str, mtime: float, lwc_variable, ql_variable, reff_variable, density_variable,
                  density_kg_m3, time_index) -> LesField:
    return load_les(path, lwc_variable=lwc_variable, ql_variable=ql_variable, reff_variable=reff_variable,
                    density_variable=density_variable, density_kg_m3=density_kg_m3, time_index=time_index)


def field_of(entry) -> LesField:
    """The :class:`LesField` of a scene's ``type = "les"`` entry (cached by path and modification time)."""
    p = pathlib.Path(entry.path)
    if not p.exists():
        raise LesError(f"clouds: LES file {str(p)!r} not found")
    return _cached_field(str(p), p.stat().st_mtime, entry.lwc_variable, entry.ql_variable, entry.reff_variable,
                         entry.density_variable, entry.density_kg_m3, entry.time_index)


def placement_origin(entry, field: LesField, clouds: list[LesCloud], site_altitude_m: float) -> np.ndarray:
    """ENU of the field's (0, 0, 0): the domain's horizontal centre at ``centre_enu_m``; z = 0 at
    ``surface_altitude_m`` above sea level, or the lowest base at ``base_altitude_m``."""
    dx, dy, _ = field.spacing
    xc = (field.x[0] - dx / 2 + field.x[-1] + dx / 2) / 2
    yc = (field.y[0] - dy / 2 + field.y[-1] + dy / 2) / 2
    e, n = entry.centre_enu_m
    if entry.base_altitude_m is not None:
        if not clouds:
            raise LesError(f"{field.source}: no cloud above threshold_g_m3 {entry.threshold_g_m3:g}: "
                           "base_altitude_m cannot place it")
        z0 = entry.base_altitude_m - min(c.base_m for c in clouds) - site_altitude_m
    else:
        z0 = (entry.surface_altitude_m if entry.surface_altitude_m is not None else site_altitude_m) - site_altitude_m
    return np.array([e - xc, n - yc, z0])
