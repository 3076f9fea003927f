"""Mitsuba 3 polarization renderer: the scene dict (pure) and the Stokes renderer (mitsuba)."""
