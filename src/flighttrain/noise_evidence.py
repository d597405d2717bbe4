"""Moved to `flighttrain.diagnose.noise_evidence` (the recorder-noise evidence); this name
is kept for existing imports."""

from .diagnose.noise_evidence import *  # noqa: F403
from .diagnose.noise_evidence import _gain, _scored  # noqa: F401
