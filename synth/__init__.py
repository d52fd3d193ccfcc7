"""synth: render synthetic skies through physically based all-sky cameras.

Mitsuba 3 path-traces cumulus clouds at known altitudes above ground stations,
under a physical sun and sky, through fisheye lenses; every render writes its
ground truth. Start Mitsuba only through :func:`synth.backend.init_mitsuba`.
"""

__version__ = "0.1.0"
