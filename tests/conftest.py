"""Test configuration: float64 on (importing flighttrain does it), shared fixtures."""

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
