"""Time and memory of synth.response.apply_response on sky-like images.

Prints one line per (size, bloom mode): median wall time of 3 runs [ms], peak
Python-allocated memory [MiB] and the saturated pixel fraction. The input is a
blue sky gradient with a sun of radiance 1e5 x the sky over 0.2 px (a 0.53 deg
disc at ~0.7 deg/px), plus a pathological case: a log-normal field of which
1 % saturates in ~2700 separate spots per channel.

Run: .venv/bin/python bench/bench_response.py
"""

import time
import tracemalloc

import numpy as np

from allsky_core import Lens
from synth.response import ResponseSettings, apply_response


def sky(n):
    lens = Lens.from_fov("equidistant", 190.0, n / 2 - 2, n, n)
    v, u = np.mgrid[0:n, 0:n]
    r = np.hypot(u - lens.cx, v - lens.cy) / lens.radius_px
    rad = (0.05 * (1 + r[..., None])) * np.array([0.5, 0.7, 1.0])
    rad[int(0.3 * n), int(0.55 * n)] = 0.2 * 5e3
    return rad.astype(np.float32), lens


def measure(rad, settings, lens):
    times = []
    for _ in range(3):
        t = time.perf_counter()
        apply_response(rad, settings, seed=1, lens=lens)
        times.append(time.perf_counter() - t)
    tracemalloc.start()
    _, info = apply_response(rad, settings, seed=1, lens=lens)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return 1e3 * float(np.median(times)), peak / 2**20, info["saturated_pixel_fraction"]


def main():
    apply_response(np.zeros((8, 8, 3)), ResponseSettings())  # imports
    print(f"{'case':>24} {'bloom':>7} {'ms':>8} {'MiB':>8} {'saturated':>10}")
    for n in (256, 512, 1024):
        rad, lens = sky(n)
        for mode in ("none", "column", "radial"):
            ms, mib, sat = measure(rad, ResponseSettings(bloom=mode), lens)
            print(f"{'sky+sun ' + str(n) + ' px':>24} {mode:>7} {ms:8.0f} {mib:8.0f} {sat:10.4f}")
    rad = np.random.default_rng(0).lognormal(-3, 1.2, (512, 512, 3)).astype(np.float32)
    for mode in ("column", "radial"):
        ms, mib, sat = measure(rad, ResponseSettings(bloom=mode, auto_exposure_percentile=95.0), None)
        print(f"{'1% spots 512 px':>24} {mode:>7} {ms:8.0f} {mib:8.0f} {sat:10.4f}")


if __name__ == "__main__":
    main()
