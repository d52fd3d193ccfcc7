"""Factor studies of two-camera precision after seed 001 (calibration, error types, altitude, baseline, position).

Prints three tables and writes renders/studies/uncertainty/factors_geometry.png
and factors.json:

1. calibrated vs uncalibrated camera, control directions spread vs concentrated
   (a-priori σ of cloud points from the combined least-squares adjustment);
2. no / random / systematic / both errors: RMS of estimated - true, a-posteriori
   variance factor and σ, for the nominal cameras, the calibrated and the
   uncalibrated adjustment (seed 001, tables 3-5);
3. first-order σ of cloud base and horizontal position vs cloud altitude,
   baseline and the point's zenith angle (pixel σ and mounting σ).

    .venv/bin/python bench/uncertainty_factors.py [--size 512] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from allsky_core.uncertainty import studies as st  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--pixel-sigma", type=float, default=0.3)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--out", default="renders/studies/uncertainty")
    a = ap.parse_args(argv)
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)

    print(f"1. calibrated vs uncalibrated ({a.size} px equidistant 190°, pixel σ {a.pixel_sigma} px, "
          "24 control directions, baseline 1000 m, base 1500 m)")
    cal = st.calibration_study(size_px=a.size, sigma_px=a.pixel_sigma)
    print(f"{'control':13s} {'camera':13s} {'point':10s} {'σE m':>7s} {'σN m':>7s} {'σU m':>7s}   calibration σ of camera 0")
    for r in cal:
        cs = ", ".join(f"{k} {v:.3g}" for k, v in r["sigma_cam0"].items())
        print(f"{r['layout']:13s} {r['camera']:13s} {r['point']:10s} {r['sigma_east_m']:7.2f} {r['sigma_north_m']:7.2f} "
              f"{r['sigma_up_m']:7.2f}   {cs}")

    print(f"\n2. error types (distortion k1 = -0.01, mounting offset heading 1°, tilt 0.5°; {a.repeats} noise draws)")
    err = st.error_type_study(size_px=a.size, sigma_px=a.pixel_sigma, n_repeats=a.repeats)
    print(f"{'errors':18s} {'scheme':13s} {'rmsE m':>8s} {'rmsN m':>8s} {'rmsU m':>8s} {'σ0²':>7s} {'σU post':>8s} {'σU prior':>8s}")
    for r in err:
        print(f"{r['errors']:18s} {r['scheme']:13s} {r['rms_error_east_m']:8.2f} {r['rms_error_north_m']:8.2f} "
              f"{r['rms_error_up_m']:8.2f} {r['mean_sigma0_sq']:7.3f} {r['mean_sigma_up_m']:8.2f} {r['sigma_up_apriori_m']:8.2f}")

    print("\n3. geometry (pixel σ 0.5 px, heading σ 1°, tilt σ 0.5°): σ base [m] (relative) | σ horizontal [m]")
    geo = st.geometry_study(size_px=a.size)
    for direction in ("across", "along"):
        print(f"  points {direction} the baseline")
        print(f"  {'alt m':>6s} {'base-':>6s}" + "".join(f"{f'{z:g}°':>22s}" for z in (0, 20, 40, 60, 70)))
        for h in (500.0, 1000.0, 2000.0, 4000.0):
            for b in (100.0, 250.0, 500.0, 1000.0, 2000.0):
                rr = [r for r in geo if r["altitude_m"] == h and r["baseline_m"] == b and r["direction"] == direction]
                cells = "".join(f"{r['sigma_base_m']:7.0f} ({100 * r['relative_sigma_base']:4.1f}%) {r['sigma_horizontal_m']:5.0f}" for r in rr)
                print(f"  {h:6.0f} {b:6.0f}{cells}")

    fig, axes = plt.subplots(1, 3, figsize=(13, 4), dpi=90)
    for h, c in zip((500.0, 1000.0, 2000.0, 4000.0), ("C0", "C1", "C2", "C3")):
        rr = [r for r in geo if r["altitude_m"] == h and r["zenith_deg"] == 0.0 and r["direction"] == "across"]
        axes[0].plot([r["baseline_m"] for r in rr], [100 * r["relative_sigma_base"] for r in rr], "o-", color=c, label=f"{h:g} m")
        for direction, ls in (("across", "-"), ("along", "--")):
            rr = [r for r in geo if r["altitude_m"] == h and r["baseline_m"] == 1000.0 and r["direction"] == direction]
            axes[1].plot([r["zenith_deg"] for r in rr], [100 * r["relative_sigma_base"] for r in rr], ls, color=c,
                         label=f"{h:g} m {direction}")
            axes[2].plot([r["zenith_deg"] for r in rr], [r["sigma_horizontal_m"] for r in rr], ls, color=c,
                         label=f"{h:g} m {direction}")
    axes[0].set_xscale("log")
    axes[0].set_xlabel("baseline [m]")
    axes[0].set_ylabel("σ base / base at the midpoint's zenith [%]")
    axes[1].set_xlabel("zenith angle from the midpoint [deg] (baseline 1000 m)")
    axes[1].set_ylabel("σ base / base [%]")
    axes[2].set_xlabel("zenith angle from the midpoint [deg] (baseline 1000 m)")
    axes[2].set_ylabel("σ horizontal position [m]")
    for ax in axes:
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6)
    fig.suptitle("Two-camera precision vs altitude, baseline and position in the image "
                 "(equidistant 190°, pixel σ 0.5 px, heading σ 1°, tilt σ 0.5°)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "factors_geometry.png")
    plt.close(fig)
    (out / "factors.json").write_text(json.dumps({"calibration": cal, "error_types": err, "geometry": geo}, indent=1))
    print(f"\nwrote {out / 'factors_geometry.png'} and {out / 'factors.json'}")


if __name__ == "__main__":
    main()
