"""Process-level settings (`flighttrain.runtime`)."""

from __future__ import annotations

import os
import platform

import pytest

from flighttrain import runtime


def test_keep_freed_memory_opt_out(monkeypatch):
    monkeypatch.setenv("FLIGHTTRAIN_MALLOPT", "0")
    assert runtime.keep_freed_memory() is False


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                    reason="mallopt is glibc's")
def test_keep_freed_memory_on_glibc(monkeypatch):
    monkeypatch.delenv("FLIGHTTRAIN_MALLOPT", raising=False)
    assert runtime.keep_freed_memory() is True


def test_one_blas_thread_keeps_an_explicit_setting(monkeypatch):
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    runtime.one_blas_thread()
    assert os.environ["OPENBLAS_NUM_THREADS"] == "1"
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "4")
    runtime.one_blas_thread()
    assert os.environ["OPENBLAS_NUM_THREADS"] == "4"


def test_fast_compile_adds_its_flag_once(monkeypatch):
    monkeypatch.delenv("FLIGHTTRAIN_FAST_COMPILE", raising=False)
    monkeypatch.setattr(runtime, "_jaxlib_release", lambda: (0, 10))
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
    assert runtime.fast_compile() is True
    want = f"--xla_cpu_multi_thread_eigen=false {runtime.FAST_COMPILE_FLAG}"
    assert os.environ["XLA_FLAGS"] == want
    assert runtime.fast_compile() is False  # already named: not added twice
    assert os.environ["XLA_FLAGS"] == want
    # the pure form (what the benchmark records) reads XLA_FLAGS from its argument only
    assert runtime.fast_compile_flags("") == runtime.FAST_COMPILE_FLAG
    assert runtime.fast_compile_flags(want) is None and os.environ["XLA_FLAGS"] == want


@pytest.mark.parametrize("setting", ["--xla_cpu_use_fusion_emitters=true",
                                     "xla_cpu_use_fusion_emitters=false"])
def test_fast_compile_keeps_your_setting(monkeypatch, setting):
    monkeypatch.delenv("FLIGHTTRAIN_FAST_COMPILE", raising=False)
    monkeypatch.setattr(runtime, "_jaxlib_release", lambda: (0, 10))
    monkeypatch.setenv("XLA_FLAGS", setting)
    assert runtime.fast_compile() is False
    assert os.environ["XLA_FLAGS"] == setting


def test_fast_compile_opt_out_and_unmeasured_release(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setattr(runtime, "_jaxlib_release", lambda: (0, 10))
    monkeypatch.setenv("FLIGHTTRAIN_FAST_COMPILE", "0")
    assert runtime.fast_compile() is False and "XLA_FLAGS" not in os.environ
    monkeypatch.delenv("FLIGHTTRAIN_FAST_COMPILE")
    for release in ((0, 11), (1, 0), None):  # XLA would abort on a flag it lacks
        monkeypatch.setattr(runtime, "_jaxlib_release", lambda r=release: r)
        assert runtime.fast_compile() is False and "XLA_FLAGS" not in os.environ


def test_jaxlib_release_is_the_installed_one():
    import jaxlib

    assert runtime._jaxlib_release() == tuple(int(p) for p in jaxlib.__version__.split(".")[:2])


def test_write_csv_is_savetxt_byte_for_byte(tmp_path):
    """`flighttrain.outputs.write_csv` (chunked formatting) writes what `numpy.savetxt`
    writes, across a chunk boundary, with NaN, infinities, zeros and tiny values."""
    import numpy as np

    from flighttrain.outputs import CSV_CHUNK_ROWS, write_csv

    rng = np.random.default_rng(3)
    n = CSV_CHUNK_ROWS + 17
    cols = {"time_s": np.arange(n) * 0.01, "x": rng.normal(size=n) * 1e-9,
            "y": rng.normal(size=n) * 1e6}
    cols["x"][[2, 5]] = [np.nan, -np.inf]
    cols["y"][::3] = 0.0
    write_csv(tmp_path / "a.csv", cols)
    np.savetxt(tmp_path / "b.csv", np.column_stack(list(cols.values())), delimiter=",",
               header=",".join(cols), comments="", fmt="%.9g")
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
