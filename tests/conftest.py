"""Test configuration: float64 on (importing flighttrain does it), shared fixtures.

(The golden test computes its case in a subprocess with XLA on one thread,
tests/determinism.py; the suite itself keeps XLA's threads: with one thread for the whole
suite it ran 21.5 min instead of ~13 on this machine. `make test` runs the suite in
parallel processes, tests/run_suite.py; ``python -m pytest`` in one.)"""

import os
from pathlib import Path

import jax
import pytest

import flighttrain  # noqa: F401  (turns on jax_enable_x64)
from flighttrain.runtime import fast_compile

jax.config.update("jax_enable_x64", True)
# the compiler setting the commands use, before JAX's first computation (the golden
# case's subprocess inherits it, as a command's worker processes do)
fast_compile()

SYSTEMS = ("quad", "single", "spb2")
MODES = ("exact", "thesis")


class _GoldenCase:
    """tests/golden/regenerate.py in a subprocess (XLA on one thread, tests/determinism.py:
    the same bits every run), started when the session's tests that need it are
    collected, so that it runs beside the others (one core) instead of holding up its
    first test; `wait` gives ``(normalised, raw)``, the folder of the three normalised
    outputs tests/test_golden.py compares and the report's own output folder
    tests/test_report.py checks."""

    def __init__(self):
        import subprocess
        import sys
        import tempfile

        from tests.golden import case

        self.root = Path(tempfile.mkdtemp(prefix="flighttrain-golden-test-"))
        self.dest, self.raw = self.root / "outputs", self.root / "outputs" / "report"
        self.log = (self.root / "regenerate.log").open("w+")
        script = case.ROOT / "tests" / "golden" / "regenerate.py"
        self.proc = subprocess.Popen([sys.executable, str(script), str(self.dest),
                                      str(self.raw)], cwd=case.ROOT, stdout=self.log,
                                     stderr=subprocess.STDOUT, text=True)

    def wait(self) -> tuple[Path, Path]:
        code = self.proc.wait()
        self.log.seek(0)
        assert code == 0, f"regenerate.py failed:\n{self.log.read()[-4000:]}"
        return self.dest, self.raw

    def close(self) -> None:
        import shutil

        if self.proc.poll() is None:  # an interrupted session
            self.proc.kill()
            self.proc.wait()
        self.log.close()
        shutil.rmtree(self.root, ignore_errors=True)


_golden: list[_GoldenCase] = []


def pytest_collection_finish(session):
    if any("golden_run" in item.fixturenames for item in session.items):
        _golden.append(_GoldenCase())


def pytest_sessionfinish(session, exitstatus):
    while _golden:
        _golden.pop().close()


@pytest.fixture(scope="session")
def golden_run():
    """``(normalised, raw)`` of the golden case (`_GoldenCase`), computed once per
    process (tests/run_suite.py keeps test_golden and test_report in one process)."""
    if not _golden:  # not seen at collection (a plugin added the test later)
        _golden.append(_GoldenCase())
    return _golden[0].wait()


@pytest.fixture(scope="session")
def systems():
    from flighttrain import load_system

    return {name: load_system(name) for name in SYSTEMS}

# A persistent compilation cache for the session: identical computations compiled by
# different tests (fits of the same data, the same solves) are compiled once. Each
# process of tests/run_suite.py has its own (FLIGHTTRAIN_TEST_SHARD): two processes never
# write the same cache file.
_shard = os.environ.get("FLIGHTTRAIN_TEST_SHARD")
_cache = Path(__file__).resolve().parents[1] / ".pytest_cache"
_cache = _cache / (f"jax-{_shard}" if _shard else "jax")
_cache.mkdir(parents=True, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", str(_cache))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


# Every compiled XLA CPU program keeps about three memory maps (code, read-only data,
# data) while jax's caches hold it. The whole suite in one process compiles enough of
# them to pass Linux's default limit of 65530 maps per process (vm.max_map_count), and
# the next compilation then dies with a segmentation fault inside XLA (seen in CI and in
# clean-clone runs; every file passed alone). So after any test that leaves the process
# above half the limit, jax's caches are cleared: the next test compiles again (or
# loads from the persistent cache above). Where /proc is not there, nothing is done.
_MAPS = Path("/proc/self/maps")
_MAPS_LIMIT = Path("/proc/sys/vm/max_map_count")


def _count_lines(path: Path) -> int:
    try:
        with path.open("rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return 0


def _map_budget() -> int:
    try:
        return int(_MAPS_LIMIT.read_text()) // 2
    except (OSError, ValueError):
        return 32765


_BUDGET = _map_budget()


@pytest.fixture(autouse=True)
def _release_compiled_programs():
    yield
    if _count_lines(_MAPS) > _BUDGET:
        jax.clear_caches()
