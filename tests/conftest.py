"""Test configuration: float64 on (importing flighttrain does it), shared fixtures.

(The golden test computes its case in a subprocess with XLA on one thread,
tests/determinism.py; the suite itself keeps XLA's threads: with one thread for the whole
suite it ran 21.5 min instead of ~13 on this machine, and once died in the persistent
cache's executable write.)"""

import jax
import pytest

import flighttrain  # noqa: F401  (turns on jax_enable_x64)

jax.config.update("jax_enable_x64", True)

SYSTEMS = ("quad", "single", "spb2")
MODES = ("exact", "thesis")


@pytest.fixture(scope="session")
def systems():
    from flighttrain import load_system

    return {name: load_system(name) for name in SYSTEMS}

# A persistent compilation cache for the session: identical computations compiled by
# different tests (fits of the same data, the same solves) are compiled once.
_cache = __import__("pathlib").Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax"
_cache.mkdir(parents=True, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", str(_cache))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
