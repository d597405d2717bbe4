"""Moved to `flighttrain.diagnose.verdict` (class verdicts); this name is kept for
existing imports."""

from .diagnose.verdict import *  # noqa: F403
from .diagnose.verdict import _evidence  # noqa: F401
