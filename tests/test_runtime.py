"""Process-level settings (`flighttrain.runtime`)."""

from __future__ import annotations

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
