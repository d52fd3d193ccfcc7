"""Image circle on the real WAHRSIS 3/4 images against their rim profiles.

Prints, per image, the fitted circle (centre, radius, standard errors), the residuals of the
visible rim read from 72 sector profiles (:func:`allsky_core.calibration.rim_profiles`) against
it (signed median, median absolute, share within 3 px) and each camera's spread over its three
exposures; saves a plot of the rim residuals by azimuth and of a few sector profiles to ``--out``
(written atomically).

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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="PNG to write (rim-profile plot)")
    ap.add_argument("--small", action="store_true", help="use the 8x downscaled copies in tests/data/wahrsis")
    ap.add_argument("--tol-px", type=float, default=3.0, help="rim tolerance reported [px]")
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from allsky_core.calibration import detect_image_circle, rim_profiles
    from allsky_core.io import read_image

    full = ROOT / ".." / "shared" / "real" / "wahrsis"
    base = ROOT / "tests" / "data" / "wahrsis" if args.small or not full.is_dir() else full
    fig, axs = plt.subplots(2, 1, figsize=(11, 8))
    for cam in ("wahrsis3", "wahrsis4"):
        circles = []
        for exp in EXPOSURES:
            p = base / cam / f"2015-10-29-12-58-01-{cam}-{exp}.jpg"
            img = read_image(p)
            c = detect_image_circle(img)
            rp = rim_profiles(img, c)
            r = rp.residuals_px
            ok = np.isfinite(r)
            circles.append([c.cx, c.cy, c.radius_px])
            print(f"{cam} {exp:4s} {img.shape[1]}x{img.shape[0]}: centre ({c.cx:.2f} +- {c.sigma_cx:.2f}, "
                  f"{c.cy:.2f} +- {c.sigma_cy:.2f}) px, radius {c.radius_px:.2f} +- {c.sigma_radius_px:.2f} px, "
                  f"inliers {int(c.inliers.sum())}/{len(c.inliers)}; rim residuals over {int(ok.sum())} sectors: "
                  f"median {np.median(r[ok]):+.2f} px, median |r| {np.median(np.abs(r[ok])):.2f} px, "
                  f"{np.mean(np.abs(r[ok]) <= args.tol_px):.0%} within {args.tol_px:g} px")
            axs[0].plot(rp.angles_deg, r, ".-", label=f"{cam} {exp}")
        cs = np.array(circles)
        sp = cs.max(axis=0) - cs.min(axis=0)
        print(f"{cam}: spread over the exposures cx {sp[0]:.2f} px, cy {sp[1]:.2f} px, radius {sp[2]:.2f} px")
        rp = rim_profiles(img, c)
        for j in (0, 18, 36, 54):
            axs[1].semilogy(rp.radii_px - c.radius_px, np.maximum(rp.profiles[j], 1e-5),
                            label=f"{cam} high, sector {rp.angles_deg[j]:.0f} deg")
    axs[0].axhline(args.tol_px, color="k", lw=0.5)
    axs[0].axhline(-args.tol_px, color="k", lw=0.5)
    axs[0].set_xlabel("sector azimuth in the image, atan2(dv, du) [deg]")
    axs[0].set_ylabel("rim - fitted radius [px]")
    axs[0].legend(fontsize=7, ncol=3)
    axs[1].axvline(0, color="k", lw=0.5)
    axs[1].set_xlabel("distance from the fitted circle [px]")
    axs[1].set_ylabel("sector median luminance (linear)")
    axs[1].legend(fontsize=7)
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
