"""Cloud geometry from all-sky cameras: triangulation, cloud base, geo-referencing, cloud top."""

from allsky_core.geometry.triangulate import ray_miss_distances, triangulate_rays  # noqa: F401
