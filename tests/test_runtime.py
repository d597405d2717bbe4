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
