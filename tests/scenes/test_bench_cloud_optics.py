"""bench_cloud_optics at toy size: our fisheye sensor (rectilinear) and Mitsuba's perspective agree
through volpath on a volume cloud, for both optics (tolerances fixed beforehand: mean radiance
within 3 % for bulk optics, 10 % for the noisier microphysical ones at 32 px, 64 spp)."""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "bench"))


def test_volpath_part_at_toy_size():
    import bench_cloud_optics as b

    args = argparse.Namespace(volpath_size=32, volpath_spp=64,
                              micro=json.dumps({"peak_truncation_deg": 10.0, "table_size": 4097}))
    rows = b.part_volpath(args)
    assert rows["bulk"]["radiance_ratio"] == pytest.approx(1.0, abs=0.03)
    assert rows["microphysical"]["radiance_ratio"] == pytest.approx(1.0, abs=0.10)
    assert rows["bulk"]["block_correlation"] > 0.9  # the same rays: the same picture, not a mirrored one
