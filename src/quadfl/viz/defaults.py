"""The video defaults: cameras, frame size and rate (one home for :mod:`quadfl.viz.render` and the
command line's options, which show them without importing the renderer)."""

from __future__ import annotations

__all__ = ["CAMERAS", "DEFAULT_SIZE", "DEFAULT_FPS", "REQUIREMENT_MARKS_KEY"]

CAMERAS = ("chase", "wide")
"""chase: follows the vehicle; wide: fixed, the whole path in view."""
DEFAULT_SIZE = (960, 540)
"""Default frame size (width, height) [px]: about 25 frames/s with llvmpipe on 2 CPU cores, shadows off."""
DEFAULT_FPS = 30.0
"""Default frame rate [frames/s]."""
REQUIREMENT_MARKS_KEY = "requirement_marks"
"""Log metadata key of the requirements evaluated on a run, as its video shows them (``quadfl run`` of
a scenario with ``[[requirement]]`` tables and ``--video`` writes it; :func:`quadfl.viz.render.requirement_marks`
reads it)."""
