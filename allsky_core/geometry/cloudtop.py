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

Direct alternative (:func:`cloud_top_direct`): the elevation ε of the top
edge in A's image and the triangulated horizontal distance D of the cloud:
``h_t = h_b_station + D tan ε``.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
from scipy import ndimage

from allsky_core.errors import InputError, NoDetectionError, NoOverlapError
from allsky_core.geometry._common import (
    as_position,
    check_views,
    clean_mask,
    mask_or_segment,
    stations_enu,
)
from allsky_core.geometry.georef import georeference, pixels_to_plane

__all__ = ["CloudTopEstimate", "cloud_top_xor", "cloud_top_direct"]


@dataclasses.dataclass(frozen=True)
class CloudTopEstimate:
    """Cloud-top altitude of one cloud.

    Attributes
    ----------
    method : str
        ``"xor_exclusion"`` or ``"direct_elevation"``.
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


def _component_at(mask, rc):
    lab, _ = ndimage.label(mask, structure=np.ones((3, 3)))
    r, c = rc
    k = lab[r, c]
    if k == 0:
        # nearest component pixel
        rr, cc = np.nonzero(lab)
        if rr.size == 0:
            return np.zeros_like(mask)
        i = int(np.argmin((rr - r) ** 2 + (cc - c) ** 2))
        k = lab[rr[i], cc[i]]
    return lab == k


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
    segmentation: str = "hyta",
    m_per_px: float | None = None,
    extent_m: float | None = None,
    search_px: int = 6,
    strip_px: int = 3,
    utc=None,
    sun_exclusion_deg: float = 20.0,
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

    Raises
    ------
    BelowHorizonError
        The common point does not see the plane.
    NoOverlapError
        B does not see the cloud on the plane.
    NoDetectionError
        No side is left after the exclusion (A is under the cloud or sees no side).
    """
    (cam_a, cam_b), (ia, ib) = check_views((image_a, image_b), (calibration_a, calibration_b), ("image_a", "image_b"))
    ref = as_position(position_a)
    st_a, st_b = stations_enu([position_a, position_b])
    ma = mask_or_segment(mask_a, ia, cam_a, segmentation, 80.0, utc, position_a, sun_exclusion_deg)
    mb = mask_or_segment(mask_b, ib, cam_b, segmentation, 80.0, utc, position_b, sun_exclusion_deg)
    ma, mb = clean_mask(ma), clean_mask(mb)
    p = pixels_to_plane(np.asarray(pixel_a, float), cam_a, cloud_base_altitude_m, position_a)
    # the cloud's extent on the plane, from A's region around the common point
    u, v = (int(round(x)) for x in pixel_a)
    comp = _component_at(ma, (v, u))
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
        Bs = _component_at(Bs, (int(round(float(pr))), int(round(float(pc)))))  # B's view of this cloud only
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
        method="xor_exclusion",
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
    segmentation: str = "hyta",
    distance_sigma_m: float = 0.0,
    strip_deg: float = 3.0,
    utc=None,
    sun_exclusion_deg: float = 20.0,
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

    Returns
    -------
    CloudTopEstimate
        ``method="direct_elevation"``; the interval combines one pixel of
        elevation and ``distance_sigma_m`` (x 1.96).
    """
    (cam,), (img,) = check_views((image,), (calibration,), ("image",))
    if not (np.isfinite(horizontal_distance_m) and horizontal_distance_m > 0):
        raise InputError(f"horizontal_distance_m: expected a positive distance [m], got {horizontal_distance_m!r}")
    ref = as_position(position)
    m = mask_or_segment(mask, img, cam, segmentation, 80.0, utc, position, sun_exclusion_deg)
    u, v = (int(round(x)) for x in pixel)
    comp = _component_at(clean_mask(m), (v, u))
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
    return CloudTopEstimate(
        method="direct_elevation",
        cloud=cloud,
        pixel=(float(pixel[0]), float(pixel[1])),
        top_altitude_m=ref[2] + z,
        interval_m=(ref[2] + lo, ref[2] + hi),
        base_altitude_m=math.nan,
        diagnostics={"top_elevation_deg": math.degrees(e), "horizontal_distance_m": float(horizontal_distance_m)},
    )
