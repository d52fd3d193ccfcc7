"""Fisheye sensor plugin for Mitsuba 3 (being written)."""


def register():
    """Register the fisheye sensor with Mitsuba (after ``mi.set_variant``)."""
