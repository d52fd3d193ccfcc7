"""Image circle on the real WAHRSIS 3/4 images against their rim profiles.

Prints, per image, the fitted circle (centre, radius, standard errors), the residuals of the
visible rim read from 72 sector profiles (:func:`allsky_core.calibration.rim_profiles`) against
it (signed median, median absolute, share within 3 px), the best circle through that rim
(:func:`allsky_core.calibration.rim_circle`) minus the fit and the share of sectors it brings within
3 px (the most any circle can), and each camera's spread over its three
exposures; saves to ``--out`` (written atomically) the radial profiles across the rim of four
sectors on the three exposures of each camera (each scaled to its level just inside the rim, the
visible rim of each dotted) and the rim residuals by azimuth.

    python bench/bench_real_circle.py --out renders/bench/real_circle.png [--small]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import tempfile

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXPOSURES = ("low", "med", "high")
#: The image circles published with the images (Savoy et al.'s sample code, FSavoy/cloud-base-reconstruction
#: ``main.py``: centre as [row, column], radius), full-size pixels: (u, v, R) [px].
PUBLISHED = {"wahrsis3": (2592.0, 1724.0, 1470.0), "wahrsis4": (2975.0, 2000.0, 1665.0)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="PNG to write (rim-profile plot)")
    ap.add_argument("--small", action="store_true", help="use the 8x downscaled copies in tests/data/wahrsis")
    ap.add_argument("--tol-px", type=float, default=3.0, help="rim tolerance reported [px]")
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from allsky_core.calibration import detect_image_circle, rim_circle, rim_profiles
    from allsky_core.io import read_image

    full = ROOT / ".." / "shared" / "real" / "wahrsis"
    base = ROOT / "tests" / "data" / "wahrsis" if args.small or not full.is_dir() else full
    fig, axs = plt.subplots(3, 4, figsize=(15, 10))
    sectors = (0, 18, 36, 54)  # of 72: image azimuths 0, 90, 180, 270 deg
    colours = {"low": "tab:blue", "med": "tab:green", "high": "tab:red"}
    for row, cam in enumerate(("wahrsis3", "wahrsis4")):
        circles = []
        for exp in EXPOSURES:
            p = base / cam / f"2015-10-29-12-58-01-{cam}-{exp}.jpg"
            img = read_image(p)
            c = detect_image_circle(img)
            rp = rim_profiles(img, c)
            wide = rim_profiles(img, c, band=0.08)
            r = rp.residuals_px
            ok = np.isfinite(r)
            circles.append([c.cx, c.cy, c.radius_px])
            print(f"{cam} {exp:4s} {img.shape[1]}x{img.shape[0]}: centre ({c.cx:.2f} +- {c.sigma_cx:.2f}, "
                  f"{c.cy:.2f} +- {c.sigma_cy:.2f}) px, radius {c.radius_px:.2f} +- {c.sigma_radius_px:.2f} px "
                  f"({c.method}), inliers {int(c.inliers.sum())}/{len(c.inliers)}; rim residuals over "
                  f"{int(ok.sum())} sectors: median {np.median(r[ok]):+.2f} px, median |r| "
                  f"{np.median(np.abs(r[ok])):.2f} px, {np.mean(np.abs(r[ok]) <= args.tol_px):.0%} within "
                  f"{args.tol_px:g} px")
            best = rim_circle(rp, c, band_px=args.tol_px)
            d = best.residuals_px  # of every sector rim about the best circle
            print(f"    best circle through the rim minus the fit: centre ({best.cx - c.cx:+.2f}, {best.cy - c.cy:+.2f}) px, "
                  f"radius {best.radius_px - c.radius_px:+.2f} px; it brings {np.mean(np.abs(d) <= args.tol_px):.0%} "
                  f"of the sectors within {args.tol_px:g} px")
            if base == full:
                import types

                pu = types.SimpleNamespace(cx=PUBLISHED[cam][0], cy=PUBLISHED[cam][1], radius_px=PUBLISHED[cam][2])
                rq = rim_profiles(img, pu, band=0.08).residuals_px
                okq = np.isfinite(rq)
                print(f"    published circle ({pu.cx:.0f}, {pu.cy:.0f}) R {pu.radius_px:.0f}: rim residuals over "
                      f"{int(okq.sum())} sectors: median {np.median(rq[okq]):+.2f} px, median |r| "
                      f"{np.median(np.abs(rq[okq])):.2f} px, {np.mean(np.abs(rq[okq]) <= args.tol_px):.0%} within "
                      f"{args.tol_px:g} px")
            axs[2, 2 * row].plot(rp.angles_deg, r, ".-", color=colours[exp], label=f"{exp}")
            for k, j in enumerate(sectors):
                ax = axs[row, k]
                prof = wide.profiles[j]
                # each exposure scaled to its level 2-4 % inside the rim, so the three overlay
                inner = np.nanmedian(prof[(wide.radii_px > c.radius_px * 0.96) & (wide.radii_px < c.radius_px * 0.98)])
                ax.semilogy(wide.radii_px - c.radius_px, np.maximum(prof / inner, 1e-4), color=colours[exp],
                            label=f"{exp}: R {c.radius_px:.1f} px")
                if np.isfinite(wide.residuals_px[j]):
                    ax.axvline(wide.residuals_px[j], color=colours[exp], ls=":", lw=1)
        cs = np.array(circles)
        sp = cs.max(axis=0) - cs.min(axis=0)
        print(f"{cam}: spread over the exposures cx {sp[0]:.2f} px, cy {sp[1]:.2f} px, radius {sp[2]:.2f} px")
        for k, j in enumerate(sectors):
            ax = axs[row, k]
            ax.axvline(0, color="k", lw=0.8)
            ax.set_title(f"{cam}, image azimuth {5 * j} deg (sector median)", fontsize=9)
            ax.set_xlabel("distance from the fitted circle [px]", fontsize=8)
            ax.set_ylabel("luminance / level 2-4 % inside", fontsize=8)
            ax.legend(fontsize=7)
        ax = axs[2, 2 * row]
        ax.axhline(args.tol_px, color="k", lw=0.5)
        ax.axhline(-args.tol_px, color="k", lw=0.5)
        ax.set_title(f"{cam}: visible rim (half level of the last fall) - fitted radius", fontsize=9)
        ax.set_xlabel("sector azimuth in the image, atan2(dv, du) [deg]", fontsize=8)
        ax.set_ylabel("[px]", fontsize=8)
        ax.legend(fontsize=7)
        axs[2, 2 * row + 1].axis("off")
        axs[2, 2 * row + 1].text(0, 0.5, "\n".join(f"{e}: ({x:.1f}, {y:.1f}) R {rr:.1f}" for e, (x, y, rr)
                                                  in zip(EXPOSURES, cs)) + f"\nspread {np.round(sp, 1).tolist()} px",
                                 fontsize=9, transform=axs[2, 2 * row + 1].transAxes)
    fig.tight_layout()
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=out.name, suffix=".tmp.png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=90)
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    print(f"written {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
