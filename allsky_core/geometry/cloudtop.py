"""Cloud-top height: XOR exclusion of two views (thesis sections 2.2.3, 3.1.5, fig. 2.6 and 3.10), and a direct alternative.

The thesis takes a template of the cloud around the common point in camera A,
finds it in camera B by cross-correlation near the common point, binarises
both images and XORs them: what camera A sees and camera B does not is the
cloud's side. Here this is done on the cloud-base plane, where the two views
of the base coincide (georeferenced masks, :mod:`allsky_core.geometry.georef`),
so the template search (``cv2.matchTemplate``) only corrects residual offsets.

Geometry (our reading of fig. 2.6; distances are horizontal from station A,
along the azimuth of the cloud):

* **P1**: where A's ray through the cloud's top edge meets the base plane,
  the near end of A's silhouette on the plane;
* **P2**: the near edge of the base, the near end of the footprint common
  to A and B (the XOR removes the side between P1 and P2);
* **P3**: the centre of the base footprint.

When the cloud is not between the cameras both may see the same side and
the XOR leaves only the difference of the two sides: the top is then
underestimated (``diagnostics["between_cameras"]`` is False). The camera
whose side is larger after the exclusion is used.

A's ray through the top edge rises from the base height ``h_b`` at P1 to
``h_b r / r_P1`` at distance r. The top lies on that ray above the cloud: a
vertical side at P2 puts it at ``h_b r_P2 / r_P1`` (lower bound: for a convex
cloud the tangent point lies beyond P2), a dome with its apex over P3 at most
``h_b r_P3 / r_P1`` (upper bound: a tangent ray passes above a convex body's
apex). The estimate is the middle of that interval.

That is ``geometry="thesis"``. On rendered cumulus it is 13-19 % low and
its interval misses the truth: with a 500 m baseline most clouds are not
between the cameras, B's side then overlaps A's, the common footprint's near
end (P2) falls far short of the base's near edge and its centroid (P3) short
of the centre; and the middle of [P2, P3] is itself low for a dome.

``geometry="dome"`` keeps the exclusion (the common footprint A AND B is the
base with the sides removed) but measures, for each camera c whose ray over
the top passes above the base at the centre:

* ``s = tan(eps)``, the slope of c's ray over the top: the highest cloud pixel
  at the azimuth of the centre, plus half a pixel (the edge lies on average
  half a pixel beyond the last cloud pixel's centre); the slope does not
  depend on the base height;
* the centre ``r_c = r_far - R`` from the common footprint's far edge and
  its half-width R across the line of sight (the far edge is the base's far
  edge: sides project towards the camera), optionally scaled by the
  outline's height over the base (``outline_altitude_m``);
* ``Z = s r_c - h_b``: the height above the base of the ray over the centre.

Any cloud inside its bounding box with the top over the centre has a top
between ``Z - s R`` (a box: the ray grazes its near top edge) and ``Z`` (a
cone: the ray grazes the apex). The estimate is a paraboloid dome
``z = H (1 - x^2 / R^2)``, whose tangent of slope s passes ``s^2 R^2 / (4 H)``
above the apex: ``H = (Z + sqrt(Z^2 - s^2 R^2)) / 2``. The two cameras'
estimates are weighted by their intervals' inverse squared widths and the
intervals intersected; where they do not overlap, one view is wrong (a
merged region, a camera nearly under the cloud) and the narrower is kept. A
view whose top edge is within 10 deg of the zenith is left out when the other
camera sees the top more obliquely (one pixel there changes tan(eps) by more
than 10 %, and a camera nearly under the cloud sees mostly its base). The interval adds
one pixel of elevation, 1.5 map cells of far edge and width, the base's
sigma (``r_c`` scales with the plane height) and, without an outline
height, an outline up to ``outline_rise`` of the thickness above the base.
A box-shaped cloud is overestimated by the dome (its top is the interval's
lower end).

Truth (``synth/clouds.py``): ``top_altitude_m`` is the highest point of the
cumulus mesh, its dome's apex (the volume render's density fades to zero at
the mesh surface, so its visible top is a little lower); the scorer
(``synth/harness/score.py``) divides the error by the top's height above the
station. The thesis's "cloud height" (section 3.1.5, "within 15 % of the
actual height" in the lab) was measured on styrofoam boxes over a yellow
background; it does not say whether that height is the boxes' top above the
cameras or their thickness. Here the top's altitude is estimated and scored
as a height above the station.

Direct alternative (:func:`cloud_top_direct`): the elevation ε of the top
edge in A's image and the triangulated horizontal distance D of the cloud:
``h_t = h_b_station + D tan ε``: the ray over the top at D, the top of a cone
(high for a dome). Given the base and the half-width across the line of
sight it applies the dome geometry above to that ray (one camera).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import threading

import cv2
import numpy as np
from scipy import ndimage

from allsky_core.errors import InputError, NoDetectionError, NoOverlapError
from allsky_core.geometry._common import (
    DEFAULT_SEGMENTATION,
    as_position,
    check_views,
    clean_mask,
    mask_or_segment,
    stations_enu,
    view_mask,
)
from allsky_core.geometry.georef import georeference, pixels_to_plane

#: Default zenith limit of the cloud masks of :func:`cloud_top_xor` [deg].
XOR_ZENITH_MAX_DEG = 75.0
#: Zenith limit of the cloud mask of :func:`cloud_top_direct` [deg].
DIRECT_ZENITH_MAX_DEG = 80.0

#: Labelled masks :func:`_component_at` keeps (the pipeline asks for one region per cloud of the
#: same frame's mask) [-].
COMPONENT_CACHE_SIZE = 8
_COMPONENTS: "collections.OrderedDict" = collections.OrderedDict()
_COMPONENT_LOCK = threading.Lock()

__all__ = ["CloudTopEstimate", "cloud_top_xor", "cloud_top_direct"]


@dataclasses.dataclass(frozen=True)
class CloudTopEstimate:
    """Cloud-top altitude of one cloud.

    Attributes
    ----------
    method : str
        ``"xor_exclusion"`` (dome geometry), ``"xor_exclusion_thesis"`` or ``"direct_elevation"``.
    cloud : str
        Label of the cloud.
    pixel : tuple of float
        The common point (u, v) in A's image [px].
    top_altitude_m : float
        Estimate above sea level [m].
    interval_m : tuple of float
        Interval (low, high) for the top altitude [m].
    base_altitude_m : float
        Cloud base used [m].
    diagnostics : dict
        ``r_p1_m``, ``r_p2_m``, ``r_p3_m``, ``side_px``, ``template_offset_px``, ``template_score`` ...
    """

    method: str
    cloud: str
    pixel: tuple
    top_altitude_m: float
    interval_m: tuple
    base_altitude_m: float
    diagnostics: dict = dataclasses.field(default_factory=dict)

    @property
    def sigma_m(self) -> float:
        """Half-width of the interval / 1.96 (a uniform interval read as 95 %) [m]."""
        return (self.interval_m[1] - self.interval_m[0]) / (2 * 1.96)

    def record(self, station: str) -> dict:
        """Record for ``estimates.json``."""
        return {"estimator": "cloud_top", "method": self.method, "quantity": "cloud_top_altitude_m",
                "station": station, "cloud": self.cloud, "pixel": [float(self.pixel[0]), float(self.pixel[1])],
                "estimate": float(self.top_altitude_m), "sigma": float(self.sigma_m),
                "ci95": [float(self.interval_m[0]), float(self.interval_m[1])],
                "diagnostics": {k: (float(v) if isinstance(v, (np.floating, float)) else v) for k, v in self.diagnostics.items()}}


def _label_at(lab, r, c):
    """Label at (r, c), or of the nearest labelled pixel; 0 when nothing is labelled."""
    h, w = lab.shape
    k = lab[r, c] if (0 <= r < h and 0 <= c < w) else 0
    if k == 0:
        rr, cc = np.nonzero(lab)
        if rr.size == 0:
            return 0
        i = int(np.argmin((rr - r) ** 2 + (cc - c) ** 2))
        k = lab[rr[i], cc[i]]
    return k


def _connected_labels(mask) -> np.ndarray:
    """``ndimage.label`` of a mask (8-connectivity), kept by the mask's digest (read-only)."""
    from allsky_core.geometry._common import _mask_digest  # noqa: PLC0415

    m = np.asarray(mask, bool)
    key = (m.shape, _mask_digest(m))
    with _COMPONENT_LOCK:
        lab = _COMPONENTS.get(key)
        if lab is not None:
            _COMPONENTS.move_to_end(key)
            return lab
    lab, _ = ndimage.label(m, structure=np.ones((3, 3)))
    lab.flags.writeable = False
    with _COMPONENT_LOCK:
        _COMPONENTS[key] = lab
        while len(_COMPONENTS) > COMPONENT_CACHE_SIZE:
            _COMPONENTS.popitem(last=False)
    return lab


def _component_at(mask, rc, split: str = "none"):
    """The connected cloud region at (row, col) (or nearest it); with ``split="watershed"`` only
    its part at that pixel, as :func:`allsky_core.geometry._common.label_clouds` cuts touching clouds."""
    from allsky_core.geometry._common import SPLIT_H_PX, SPLIT_NECK_RATIO, _check_split, split_regions  # noqa: PLC0415

    split = _check_split(split)
    lab = _connected_labels(mask)
    r, c = rc
    k = _label_at(lab, r, c)
    if k == 0:
        return np.zeros_like(mask, dtype=bool)
    comp = lab == k
    if split == "watershed":
        parts, n_parts = split_regions(comp, neck_ratio=SPLIT_NECK_RATIO, h_px=SPLIT_H_PX)
        if n_parts > 1:
            comp = parts == _label_at(parts, r, c)
    return comp


def cloud_top_xor(
    image_a,
    image_b,
    calibration_a,
    calibration_b,
    position_a,
    position_b,
    cloud_base_altitude_m: float,
    pixel_a,
    *,
    cloud: str = "A:1",
    mask_a=None,
    mask_b=None,
    segmentation: str = DEFAULT_SEGMENTATION,
    m_per_px: float | None = None,
    extent_m: float | None = None,
    search_px: int = 6,
    strip_px: int = 3,
    utc=None,
    sun_exclusion_deg: float = 20.0,
    geometry: str = "thesis",
    cloud_base_sigma_m: float = 0.0,
    strip_deg: float = 3.0,
    outline_altitude_m: float | None = None,
    max_zenith_deg: float = XOR_ZENITH_MAX_DEG,
    outline_rise: float = 0.2,
    split: str = "none",
) -> CloudTopEstimate:
    """Cloud-top altitude by XOR exclusion of two views on the cloud-base plane.

    Parameters
    ----------
    image_a, image_b : ndarray, shape (H, W, 3)
        Simultaneous sRGB images; A should see the cloud's side [DN].
    calibration_a, calibration_b : Calibration or Camera
    position_a, position_b : position
        GPS positions [deg, deg, m].
    cloud_base_altitude_m : float
        Cloud-base altitude above sea level (from a cloud-base estimator) [m].
    pixel_a : sequence of float
        The common point (u, v) of the cloud in A's image [px].
    cloud : str
        Label for the result.
    mask_a, mask_b : ndarray of bool, optional
        Cloud masks (binarisation); by default :func:`allsky_core.cloudiness.segment`.
    m_per_px : float, optional
        Map resolution [m/px]; by default 1/150 of the extent.
    extent_m : float, optional
        Half-width of the map around the common point [m]; by default 1.5
        times the largest distance of A's cloud pixels from it on the plane.
    search_px : int
        Template search radius around the predicted place [map px].
    strip_px : int
        Half-width of the strip along A's line of sight used for P1-P3 [map px].
    utc : str, optional
        Time of the (first) image, ISO 8601 UTC; when given, the circumsolar
        disc of ``sun_exclusion_deg`` is removed from the cloud masks (glare
        segments as cloud but has no parallax).
    sun_exclusion_deg : float
        Radius of that disc [deg].
    geometry : str
        ``"thesis"`` (default, kept for existing callers): the P1-P3 reading
        of fig. 2.6 (middle of the vertical side at P2 and the apex over P3,
        P2 and P3 from the common footprint), ``method="xor_exclusion_thesis"``;
        low by 13-19 % on rendered cumulus, its interval rarely holds the truth.
        ``"dome"`` (recommended for cumulus; used by the harness and the
        benchmark): the top over the footprint centre from each camera's
        tangent ray over the top and the footprint's far edge and width,
        combined over both cameras (see the module notes),
        ``method="xor_exclusion"``.
    cloud_base_sigma_m : float
        Uncertainty (1 sigma) of ``cloud_base_altitude_m``, propagated to the
        interval (``"dome"`` only) [m].
    strip_deg : float
        Azimuth half-width around the cloud centre's azimuth in which the top
        edge is searched in each image (``"dome"`` only) [deg].
    outline_altitude_m : float, optional
        Altitude of the cloud's far and lateral outline above sea level [m],
        e.g. the plane sweep's median far-outline height
        (``CloudBaseEstimate.diagnostics["median_height_m"]`` + station
        altitude). A cumulus is widest above its base: its outline, put on
        the base plane, falls short of the cloud by the ratio of the two
        heights, and so does the centre found from it (``"dome"`` only; by
        default the outline is taken at the base).
    outline_rise : float
        Without ``outline_altitude_m``, the upper end of the interval lets the
        outline lie up to this fraction of the cloud's thickness above the
        base (on the rendered benchmark the plane sweep's median far outline
        is 1-10 % of the base height above the base) [-].
    max_zenith_deg : float
        Cloud pixels beyond this zenith angle are ignored, as in
        :func:`~allsky_core.geometry.georef.locate_clouds` (near the horizon
        clouds merge with each other and with haze) [deg].

    Raises
    ------
    InputError
        ``geometry`` is not one of ``"dome"``, ``"thesis"``, or the base sigma is negative.
    BelowHorizonError
        The common point does not see the plane.
    NoOverlapError
        B does not see the cloud on the plane.
    NoDetectionError
        No side is left after the exclusion (A is under the cloud or sees no side).
    """
    if geometry not in ("dome", "thesis"):
        raise InputError(f"geometry: expected 'dome' or 'thesis', got {geometry!r}")
    if outline_altitude_m is not None and not (np.isfinite(outline_altitude_m) and outline_altitude_m >= cloud_base_altitude_m):
        raise InputError(f"outline_altitude_m: expected an altitude at or above the cloud base "
                         f"({cloud_base_altitude_m:g} m), got {outline_altitude_m!r}")
    if not (np.isfinite(outline_rise) and 0.0 <= outline_rise <= 1.0):
        raise InputError(f"outline_rise: expected a fraction in [0, 1], got {outline_rise!r}")
    if not (np.isfinite(cloud_base_sigma_m) and cloud_base_sigma_m >= 0):
        raise InputError(f"cloud_base_sigma_m: expected a non-negative sigma [m], got {cloud_base_sigma_m!r}")
    (cam_a, cam_b), (ia, ib) = check_views((image_a, image_b), (calibration_a, calibration_b), ("image_a", "image_b"))
    ref = as_position(position_a)
    st_a, st_b = stations_enu([position_a, position_b])
    ma = mask_or_segment(mask_a, ia, cam_a, segmentation, max_zenith_deg, utc, position_a, sun_exclusion_deg)
    mb = mask_or_segment(mask_b, ib, cam_b, segmentation, max_zenith_deg, utc, position_b, sun_exclusion_deg)
    ma = clean_mask(ma & view_mask(cam_a, max_zenith_deg))
    mb = clean_mask(mb & view_mask(cam_b, max_zenith_deg))
    p = pixels_to_plane(np.asarray(pixel_a, float), cam_a, cloud_base_altitude_m, position_a)
    # the cloud's extent on the plane, from A's region around the common point
    u, v = (int(round(x)) for x in pixel_a)
    comp = _component_at(ma, (v, u), split)
    vv, uu = np.nonzero(comp)
    from allsky_core.geometry._common import horizontal_plane_hit

    dirs, _ = cam_a.unproject(np.stack([uu, vv], -1).astype(float))
    g = horizontal_plane_hit(st_a, dirs, p[2])
    g = g[np.isfinite(g[:, 0])]
    if g.size == 0:
        raise NoDetectionError(
            f"pixel_a: no cloud region of camera A at ({pixel_a[0]:.1f}, {pixel_a[1]:.1f}) px "
            "reaches the cloud-base plane"
        )
    if extent_m is None:
        extent_m = 1.5 * max(float(np.max(np.hypot(g[:, 0] - p[0], g[:, 1] - p[1]))), 50.0)
    if m_per_px is None:
        m_per_px = extent_m / 75.0
    ext = (p[0] - extent_m, p[0] + extent_m, p[1] - extent_m, p[1] + extent_m)
    gm_a = georeference(comp, cam_a, cloud_base_altitude_m, position_a, m_per_px=m_per_px, extent_m=ext)
    gm_b = georeference(mb, cam_b, cloud_base_altitude_m, position_b, m_per_px=m_per_px, extent_m=ext, reference=ref)
    A = gm_a.image.astype(np.uint8)
    B = gm_b.image.astype(np.uint8)
    if A.sum() == 0 or B.sum() == 0:
        raise NoOverlapError(f"image_b: the cloud at {pixel_a} is not seen by camera B on the plane at {cloud_base_altitude_m:g} m")
    # template of A's cloud, searched in B around the predicted place (offset 0)
    s = int(search_px)
    pad = cv2.copyMakeBorder(B, s, s, s, s, cv2.BORDER_CONSTANT, value=0).astype(np.float32)
    res = cv2.matchTemplate(pad, A.astype(np.float32), cv2.TM_CCORR_NORMED)
    dy, dx = np.unravel_index(int(np.argmax(res)), res.shape)
    off = (int(dx) - s, int(dy) - s)
    Bs = np.roll(np.roll(B, -off[1], axis=0), -off[0], axis=1).astype(bool)
    pc, pr = gm_a.pixel(p[0], p[1])
    if Bs.any():
        Bs = _component_at(Bs, (int(round(float(pr))), int(round(float(pc)))), split)  # B's view of this cloud only
    Ab = A.astype(bool)
    common = Ab & Bs
    if common.sum() == 0:
        raise NoOverlapError("image_a/image_b: the two footprints do not overlap after the template alignment")
    rr, cc = np.nonzero(common)
    cen = gm_a.enu(cc, rr)[:, :2].mean(axis=0)
    h_b = p[2] - st_a[2]
    z0 = ref[2] + st_a[2]
    # Fig. 2.6 assumes the cloud between the cameras, each seeing its own side.
    bvec = st_b[:2] - st_a[:2]
    along = float((cen - st_a[:2]) @ bvec / (bvec @ bvec))
    between = 0.0 < along < 1.0
    if geometry == "dome":
        return _dome_top(
            cloud=cloud, pixel_a=pixel_a, cams=(cam_a, cam_b), masks=(comp, mb), stations=(st_a, st_b),
            sil=(Ab, Bs), common=common, gm=gm_a, p=p, z0=z0, base_altitude_m=float(cloud_base_altitude_m),
            base_sigma_m=float(cloud_base_sigma_m),
            outline_altitude_m=float(cloud_base_altitude_m if outline_altitude_m is None else outline_altitude_m),
            outline_rise=0.0 if outline_altitude_m is not None else float(outline_rise), m_per_px=float(m_per_px), strip_deg=float(strip_deg),
            between=between, diag={"template_offset_px": list(off), "template_score": float(res.max()),
                                   "common_px": int(common.sum()), "m_per_px": float(m_per_px)})
    tries = []
    for role, sil_mask, st in (("A", Ab, st_a), ("B", Bs, st_b)):
        side = sil_mask & ~common  # the XOR, on the side of the camera that sees it
        los = cen - st[:2]
        r_c = float(np.linalg.norm(los))
        if r_c < 1e-6:
            continue
        los = los / r_c
        across = np.array([-los[1], los[0]])

        def strip(mask, st=st, los=los, across=across):
            r_, c_ = np.nonzero(mask)
            en = gm_a.enu(c_, r_)[:, :2] - st[:2]
            keep = np.abs(en @ across) <= strip_px * m_per_px
            return en[keep] @ los

        sil, com = strip(sil_mask), strip(common)
        if sil.size == 0 or com.size == 0:
            continue
        r_p1, r_p2 = float(sil.min()), float(com.min())
        if r_p2 - r_p1 >= m_per_px and r_p1 > 0:
            tries.append((r_p2 - r_p1, role, r_p1, r_p2, r_c, int(side.sum())))
    if not tries:
        raise NoDetectionError(
            "image_a/image_b: no cloud side left after the XOR exclusion; "
            "neither camera sees a side of this cloud from beside it"
        )
    _, role, r_p1, r_p2, r_p3, side_px = max(tries)
    lo = h_b * (r_p2 - 0.5 * m_per_px) / (r_p1 + 0.5 * m_per_px)
    hi = h_b * (r_p3 + 0.5 * m_per_px) / max(r_p1 - 0.5 * m_per_px, 1e-6)
    est = 0.5 * (h_b * r_p2 / r_p1 + h_b * r_p3 / r_p1)
    res_score = float(res.max())
    return CloudTopEstimate(
        method="xor_exclusion_thesis",
        cloud=cloud,
        pixel=(float(pixel_a[0]), float(pixel_a[1])),
        top_altitude_m=z0 + est,
        interval_m=(z0 + lo, z0 + hi),
        base_altitude_m=float(cloud_base_altitude_m),
        diagnostics={"r_p1_m": r_p1, "r_p2_m": r_p2, "r_p3_m": r_p3, "side_px": side_px,
                     "side_seen_by": role, "between_cameras": between,
                     "common_px": int(common.sum()), "template_offset_px": list(off),
                     "template_score": res_score, "m_per_px": float(m_per_px),
                     "vertical_side_altitude_m": z0 + h_b * r_p2 / r_p1,
                     "dome_altitude_m": z0 + h_b * r_p3 / r_p1},
    )


def cloud_top_direct(
    image,
    calibration,
    position,
    pixel,
    horizontal_distance_m: float,
    *,
    cloud: str = "A:1",
    mask=None,
    segmentation: str = DEFAULT_SEGMENTATION,
    distance_sigma_m: float = 0.0,
    strip_deg: float = 3.0,
    utc=None,
    sun_exclusion_deg: float = 20.0,
    cloud_base_altitude_m: float | None = None,
    half_width_m: float | None = None,
    outline_rise: float = 0.2,
    split: str = "none",
) -> CloudTopEstimate:
    """Cloud-top altitude from the elevation of the cloud's top edge and its triangulated distance.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3)
        sRGB image [DN].
    calibration : Calibration or Camera
    position : position
        GPS position [deg, deg, m].
    pixel : sequence of float
        A pixel (u, v) of the cloud [px].
    horizontal_distance_m : float
        Horizontal distance from the camera to the cloud, from triangulation
        (e.g. the footprint centroid of :func:`locate_clouds`) [m].
    mask : ndarray of bool, optional
        Cloud mask.
    distance_sigma_m : float
        Uncertainty of the distance, propagated to the interval [m].
    strip_deg : float
        Azimuth half-width around the cloud's azimuth in which the top edge is searched [deg].
    cloud_base_altitude_m : float, optional
        Cloud-base altitude above sea level [m]; with ``half_width_m``, the
        dome geometry of :func:`cloud_top_xor` is applied to the ray over the
        top at the distance ``D``: the estimate is the paraboloid dome and the
        interval runs from a box to a cone (plus ``outline_rise``).
    half_width_m : float, optional
        Half the cloud's width across the line of sight (e.g. half of
        :attr:`CloudLocation.width_eq24_m`) [m].
    outline_rise : float
        As in :func:`cloud_top_xor` (dome geometry only) [-].

    Returns
    -------
    CloudTopEstimate
        ``method="direct_elevation"``. Plain: ``h = D tan(eps)``, the height
        of the ray over the top at the distance D, which is the top only for a
        cone-shaped cloud whose apex lies at D (high for a dome); the interval
        combines one pixel of elevation and ``distance_sigma_m`` (x 1.96)
        only. With ``cloud_base_altitude_m`` and ``half_width_m``: the dome
        estimate and the box-to-cone interval.
    """
    (cam,), (img,) = check_views((image,), (calibration,), ("image",))
    if not (np.isfinite(horizontal_distance_m) and horizontal_distance_m > 0):
        raise InputError(f"horizontal_distance_m: expected a positive distance [m], got {horizontal_distance_m!r}")
    if (cloud_base_altitude_m is None) != (half_width_m is None):
        raise InputError("cloud_base_altitude_m, half_width_m: give both (dome geometry) or neither, "
                         f"got {cloud_base_altitude_m!r} and {half_width_m!r}")
    if half_width_m is not None and not (np.isfinite(half_width_m) and half_width_m > 0):
        raise InputError(f"half_width_m: expected a positive half-width [m], got {half_width_m!r}")
    ref = as_position(position)
    m = clean_mask(mask_or_segment(mask, img, cam, segmentation, DIRECT_ZENITH_MAX_DEG, utc, position,
                                   sun_exclusion_deg))
    u, v = (int(round(x)) for x in pixel)
    comp = _component_at(m, (v, u), split)
    vv, uu = np.nonzero(comp)
    if vv.size == 0:
        raise NoDetectionError(f"image: no cloud at pixel {pixel}")
    d, ok = cam.unproject(np.stack([uu, vv], -1).astype(float))
    d = d[ok]
    az = np.arctan2(d[:, 0], d[:, 1])
    az0 = math.atan2(*cam.unproject(np.asarray(pixel, float))[0][:2])
    dz = np.abs((az - az0 + np.pi) % (2 * np.pi) - np.pi)
    sel = dz <= math.radians(strip_deg)
    if not sel.any():
        sel = np.ones(len(d), bool)
    elev = np.arcsin(np.clip(d[sel, 2], -1, 1))
    e = float(elev.max())
    if e >= math.radians(89.9):
        raise NoDetectionError("image: the cloud's top edge is at the zenith; the cloud is overhead")
    from allsky_core.geometry.cloudbase_two import _angle_per_px

    de = float(_angle_per_px(cam, d[sel][np.argmax(elev)]))
    z = horizontal_distance_m * math.tan(e)
    lo = (horizontal_distance_m - 1.96 * distance_sigma_m) * math.tan(e - de)
    hi = (horizontal_distance_m + 1.96 * distance_sigma_m) * math.tan(e + de)
    diag = {"top_elevation_deg": math.degrees(e), "horizontal_distance_m": float(horizontal_distance_m)}
    if half_width_m is not None:
        h_b = float(cloud_base_altitude_m) - ref[2]
        if h_b <= 0:
            raise InputError(f"cloud_base_altitude_m: expected a base above the camera ({ref[2]:g} m), "
                             f"got {cloud_base_altitude_m!r}")
        # the top edge above the centre: walk up from the base at the distance D
        centre = np.array([horizontal_distance_m * math.sin(az0), horizontal_distance_m * math.cos(az0), h_b])
        edge = _top_edge_elevation(cam, m, np.zeros(3), centre, strip_deg)
        if edge is None:
            raise NoDetectionError(f"image: no top edge above the cloud at pixel {pixel} (cloud up to the zenith)")
        e, de = edge
        diag["top_elevation_deg"] = math.degrees(e)
        s = math.tan(e)
        zb = s * horizontal_distance_m - h_b
        if zb <= 0:
            raise NoDetectionError(
                f"image: the top edge ray ({math.degrees(e):.1f} deg) passes below the base at the cloud's "
                f"distance {horizontal_distance_m:.0f} m; the camera sees no side of the cloud")
        u_ = s * half_width_m
        h_par = 0.5 * (zb + math.sqrt(max(zb * zb - u_ * u_, 0.0)))
        d_tan = 0.5 * (math.tan(min(e + de, math.radians(89.5))) - math.tan(e - de))
        d_z = math.hypot(1.96 * distance_sigma_m * s, horizontal_distance_m * d_tan)
        z = h_b + h_par
        lo = h_b + max(zb - u_ - d_z, 0.0)  # the top is above the base
        hi = s * horizontal_distance_m * (1.0 + outline_rise * zb / h_b) + d_z
        diag.update({"geometry": "dome", "cone_altitude_m": ref[2] + h_b + zb,
                     "box_altitude_m": ref[2] + h_b + max(zb - u_, 0.0)})
    return CloudTopEstimate(
        method="direct_elevation",
        cloud=cloud,
        pixel=(float(pixel[0]), float(pixel[1])),
        top_altitude_m=ref[2] + z,
        interval_m=(ref[2] + lo, ref[2] + hi),
        base_altitude_m=math.nan if cloud_base_altitude_m is None else float(cloud_base_altitude_m),
        diagnostics=diag,
    )


def _top_edge_elevation(camera, mask, station_enu, centre_enu, strip_deg):
    """Elevation of a cloud's top edge above its centre, and one pixel's angle [rad].

    Walks up in elevation from the centre of the base (seen from the
    station) along a few azimuths within ``strip_deg`` of the centre's, in
    steps of a third of a pixel, and stops at the first sky pixel: the top
    edge is the highest edge reached (between the last cloud and the first
    sky sample). A cloud region merged with another above it, or a camera
    nearly under the cloud whose region spans the zenith, cannot put the
    edge on the other cloud as the highest pixel of the region would.
    """
    from allsky_core.geometry.cloudbase_two import _angle_per_px

    d = np.asarray(centre_enu, float) - station_enu
    d = d / np.linalg.norm(d)
    e0 = math.asin(float(np.clip(d[2], -1.0, 1.0)))
    az0 = math.atan2(d[0], d[1])
    dpx = float(_angle_per_px(camera, d))
    step = dpx / 3.0
    es = np.arange(e0, math.radians(89.9), step)
    if es.size < 2:
        return None
    h, w = mask.shape
    best = None
    for daz in np.linspace(-strip_deg, strip_deg, 7):
        az = az0 + math.radians(daz)
        dirs = np.stack([np.cos(es) * math.sin(az), np.cos(es) * math.cos(az), np.sin(es)], -1)
        pix, ok = camera.project(dirs)
        u = np.rint(pix[:, 0]).astype(int)
        v = np.rint(pix[:, 1]).astype(int)
        ok = ok & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        cloud = np.zeros(es.size, bool)
        cloud[ok] = mask[v[ok], u[ok]]
        first = np.argmax(cloud)
        if not cloud[first]:
            continue
        gap = np.nonzero(~cloud[first:])[0]
        if gap.size == 0:
            continue  # cloud up to the zenith: no top edge on this azimuth
        k = first + int(gap[0])
        e = 0.5 * (es[k - 1] + es[k])
        best = e if best is None else max(best, e)
    if best is None:
        return None
    return float(best), float(_angle_per_px(camera, np.array([math.cos(best) * math.sin(az0),
                                                             math.cos(best) * math.cos(az0), math.sin(best)])))


def _dome_top(*, cloud, pixel_a, cams, masks, stations, sil, common, gm, p, z0, base_altitude_m, base_sigma_m,
              outline_altitude_m, outline_rise, m_per_px, strip_deg, between, diag):
    """The ``"dome"`` geometry of :func:`cloud_top_xor` (see the module notes)."""
    rr, cc = np.nonzero(common)
    en_common = gm.enu(cc, rr)[:, :2]
    cell = m_per_px
    per, skipped = {}, {}
    for role, cam, mask, st, sil_mask in zip("AB", cams, masks, stations, sil):
        h_b = p[2] - st[2]
        if h_b <= 0:
            skipped[role] = "the plane is not above the camera"
            continue
        # centre of the footprint from its far edge and its width across the line of sight
        centre = en_common.mean(axis=0)
        r0, r_c, half_w = 0.0, 0.0, 1.0
        for _ in range(2):
            los = centre - st[:2]
            r0 = float(np.linalg.norm(los))
            if r0 < 1e-6:
                break
            los = los / r0
            across = np.array([-los[1], los[0]])
            e = en_common - st[:2]
            a_, c_ = e @ los, e @ across
            half_w = 0.5 * (float(c_.max() - c_.min()) + cell)
            mid = 0.5 * float(c_.max() + c_.min())
            in_strip = np.abs(c_ - mid) <= max(0.25 * half_w, 2 * cell)
            r_far = float(a_[in_strip].max()) + 0.5 * cell
            r_c = r_far - half_w
            centre = st[:2] + los * r_c + across * mid
        # the outline lies at the outline's height, not on the base plane: scale from the station
        k_out = (outline_altitude_m - base_altitude_m + h_b) / h_b
        r_far, half_w, r_c = k_out * r_far, k_out * half_w, k_out * r_c
        sc_, sr_ = (int(round(float(x))) for x in gm.pixel(st[0], st[1]))
        under = 0 <= sr_ < common.shape[0] and 0 <= sc_ < common.shape[1] and bool(
            common[max(sr_ - 1, 0):sr_ + 2, max(sc_ - 1, 0):sc_ + 2].any())
        if under or r0 < 1e-6 or r_c <= half_w:
            skipped[role] = f"under the cloud (centre {r_c:.0f} m away, half-width {half_w:.0f} m)"
            continue  # the camera is under the cloud: it sees no side over the centre
        # the side left by the XOR exclusion, along this camera's line of sight
        r_s, c_s = np.nonzero(sil_mask)
        es = gm.enu(c_s, r_s)[:, :2] - st[:2]
        near_sil = float((es @ los)[np.abs(es @ across - mid) <= max(0.25 * half_w, 2 * cell)].min())
        near_com = float(a_[in_strip].min())
        edge = _top_edge_elevation(cam, mask, st, np.array([*centre, p[2]]), strip_deg)
        if edge is None:
            skipped[role] = "no cloud region at the centre's azimuth in its image"
            continue
        eps, dpx = edge
        if eps >= math.radians(89.0):
            skipped[role] = "top edge at the zenith"
            continue
        s = math.tan(eps)
        zb = s * r_c - h_b  # height above the base of the tangent ray over the centre
        # A ray over the top that meets the base plane at or beyond the base's near edge may
        # be the base's near edge itself: then it bounds the top from above only.
        sees_side = h_b / s <= r_c - half_w - cell
        if zb < cell:
            skipped[role] = f"top edge ray {zb:.0f} m above the base over the centre ({r_c:.0f} m away)"
            continue  # the top edge is not above the base over the centre: no side seen
        u = s * half_w
        h_par = 0.5 * (zb + math.sqrt(max(zb * zb - u * u, 0.0)))
        # 95 % half-widths of the measurement: one pixel of elevation; one map cell of
        # far edge and width; the base (r_c scales with the plane height)
        d_tan = 0.5 * (math.tan(min(eps + dpx, math.radians(89.5))) - math.tan(eps - dpx))
        d_rc = math.hypot(1.5 * cell, 1.96 * base_sigma_m * r_c / h_b)
        d_z = math.hypot(s * d_rc, r_c * d_tan)
        per[role] = {"est": base_altitude_m + h_par,
                     "lo": base_altitude_m + (max(zb - u, 0.0) - d_z - s * cell if sees_side else 0.0),
                     "hi": base_altitude_m + s * r_c * (1.0 + outline_rise * zb / h_b) - h_b + d_z,
                     "cone": base_altitude_m + zb, "box": base_altitude_m + max(zb - u, 0.0),
                     "r_c_m": r_c, "half_width_m": half_w, "r_far_m": r_far, "r_p1_m": h_b / s,
                     "top_elevation_deg": math.degrees(eps), "side_m": near_com - near_sil, "outline_scale": k_out,
                     "sees_side": sees_side}
    if not per:
        raise NoDetectionError(
            "image_a/image_b: no cloud side left after the XOR exclusion; "
            "neither camera sees a side of this cloud from beside it ("
            + "; ".join(f"{k}: {v}" for k, v in skipped.items()) + ")"
        )
    # A view whose ray over the top is within 10 deg of the zenith (the camera nearly under
    # the cloud: one pixel changes tan(eps) by more than 10 %, and its region there is mostly
    # base) is used only when no camera sees the top more obliquely.
    oblique = {k: v for k, v in per.items() if v["top_elevation_deg"] <= 80.0}
    steep_dropped = sorted(set(per) - set(oblique)) if oblique else []
    if oblique:
        per = oblique
    # Both cameras bound the same top: intersect their intervals and weight their estimates
    # by 1 / half-width^2. Intervals that do not overlap mean one view is wrong (a merged
    # region, a view from nearly under the cloud): keep the better-conditioned one.
    lo = max(v["lo"] for v in per.values())
    hi = min(v["hi"] for v in per.values())
    dropped = None
    if lo > hi:
        keep = min(per, key=lambda k: per[k]["hi"] - per[k]["lo"])
        dropped = next(k for k in per if k != keep)
        lo, hi = per[keep]["lo"], per[keep]["hi"]
        used = {keep: per[keep]}
    else:
        used = per
    wts = np.array([1.0 / max(v["hi"] - v["lo"], 1e-6) ** 2 for v in used.values()])
    est = float(np.clip(np.sum(wts * [v["est"] for v in used.values()]) / wts.sum(), lo, hi))
    d = dict(diag)
    d["inconsistent_camera_dropped"] = dropped
    d["steep_camera_dropped"] = "+".join(steep_dropped) or None
    d.update({"geometry": "dome", "side_seen_by": "+".join(per), "between_cameras": between, "skipped": skipped,
              "vertical_side_altitude_m": max(v["box"] for v in per.values()),
              "dome_altitude_m": min(v["cone"] for v in per.values())})
    for role, v in per.items():
        d[f"{role.lower()}_sees_side"] = bool(v["sees_side"])
        for k in ("est", "r_c_m", "r_far_m", "half_width_m", "outline_scale", "r_p1_m", "top_elevation_deg", "side_m", "box", "cone"):
            d[f"{role.lower()}_{k}"] = float(v[k])
    first = per.get("A", next(iter(per.values())))
    d.update({"r_p1_m": first["r_p1_m"], "r_p3_m": first["r_c_m"], "side_px": int(round(first["side_m"] / m_per_px))})
    return CloudTopEstimate(
        method="xor_exclusion",
        cloud=cloud,
        pixel=(float(pixel_a[0]), float(pixel_a[1])),
        top_altitude_m=est,
        interval_m=(float(lo), float(hi)),
        base_altitude_m=base_altitude_m,
        diagnostics=d,
    )
