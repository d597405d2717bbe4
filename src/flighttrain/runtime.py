"""Process-level settings for speed on CPUs.

A single small ODE solve runs its XLA while-loop on one thread; letting the OS move it
between cores cost ~1.7x on the 2-core CI machine (measured: SPB2 `pm6` 2.9 s pinned
against 5.0 s unpinned, jax 0.10 CPU). The command line pins itself to one core for
single solves; set ``FLIGHTTRAIN_PIN=0`` to opt out.

`keep_freed_memory`: glibc's allocator keeps freed buffers for reuse (one arena,
buffers up to 1 GB) instead of handing them back to the OS (the vmapped batches
allocate the same large buffers again and again; each fresh page was a page fault).
Set ``FLIGHTTRAIN_MALLOPT=0`` to opt out.

`one_blas_thread`: one OpenBLAS thread for the process and the processes it starts.

`fast_compile`: XLA's CPU fusions emitted without its MLIR-based fusion emitters (about a
third less compile time; the solves as fast, the diagnosis faster); set
``FLIGHTTRAIN_FAST_COMPILE=0`` to opt out.

`CompilePool`: background threads that compile (and first run) programs while the
calling thread works on (the fit's and the diagnosis's warm-ups).
"""

from __future__ import annotations

import importlib.metadata
import os
import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future


def one_blas_thread() -> None:
    """One OpenBLAS thread for this process (when numpy has not loaded OpenBLAS yet) and
    for every process it starts (``OPENBLAS_NUM_THREADS=1`` unless the environment sets
    it). The commands' LAPACK calls are small (<= ~200 x 200); OpenBLAS threads spinning
    on a shared 2-core machine made a 112 x 112 lstsq take 1.1 s instead of 2 ms (load
    ~17), and beside the blind benchmark's two workers a 200 x 200 SVD took 64 ms
    against 13 ms on one thread (load ~5)."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


#: the XLA flag `fast_compile` adds to ``XLA_FLAGS``
FAST_COMPILE_FLAG = "--xla_cpu_use_fusion_emitters=false"
#: the jaxlib releases (major, minor) on which the flag was measured; XLA aborts the
#: process on a flag it does not know, so on any other release nothing is set
MEASURED_JAXLIB = ((0, 10),)


def _jaxlib_release() -> tuple[int, int] | None:
    try:
        major, minor = importlib.metadata.version("jaxlib").split(".")[:2]
        return int(major), int(minor)
    except (importlib.metadata.PackageNotFoundError, ValueError):
        return None


def fast_compile() -> bool:
    """Emit XLA's CPU fusions without its MLIR-based fusion emitters, which jaxlib 0.10
    uses by default (``--xla_cpu_use_fusion_emitters=false`` added to ``XLA_FLAGS``).
    Call it before JAX creates its CPU backend (the first computation); later it changes
    nothing. Returns whether it set the flag: not when ``FLIGHTTRAIN_FAST_COMPILE=0``,
    when ``XLA_FLAGS`` already names the flag (yours wins), or on a jaxlib release outside
    `MEASURED_JAXLIB`. The persistent compile cache keys on ``XLA_FLAGS``, so programs
    compiled either way are kept apart.

    Measured (2-core AMD EPYC, jaxlib 0.10.2, fresh compile caches, benchmarks/README.md):
    a cold ``flighttrain simulate spb2 --scenario pm6`` 17.6-19.5 s -> 13.3-14.6 s, a cold
    ``flighttrain fit data/imu/smallscale`` 77.6 -> 49.5 s, a cold ``flighttrain diagnose``
    of it 232.9 -> 152.0 s. The single solves run as fast as before (a warm simulate 9.9 s
    either way); the diagnosis's and the report's programs run faster (a warm diagnose
    175.1 -> 112.4 s). Other machine code rounds differently; the results agree to the
    solvers' tolerances (the fit's estimates within 2.3e-12 relative, the SPB2 pm6 stop
    P-P within 1.4e-9)."""
    flags = fast_compile_flags(os.environ.get("XLA_FLAGS", ""))
    if flags is None:
        return False
    os.environ["XLA_FLAGS"] = flags
    return True


def fast_compile_flags(xla_flags: str) -> str | None:
    """``xla_flags`` with `FAST_COMPILE_FLAG` added, or None where `fast_compile` leaves
    ``XLA_FLAGS`` as it is (the opt-out, a setting of the flag already there, a jaxlib
    release outside `MEASURED_JAXLIB`)."""
    if os.environ.get("FLIGHTTRAIN_FAST_COMPILE", "1") == "0":
        return None
    flags = xla_flags.split()
    if any(f.lstrip("-").startswith("xla_cpu_use_fusion_emitters") for f in flags):
        return None
    if _jaxlib_release() not in MEASURED_JAXLIB:
        return None
    return " ".join(flags + [FAST_COMPILE_FLAG])


def pin_to_one_core() -> bool:
    """Pin this process to one CPU core (Linux only). Returns whether it did."""
    if os.environ.get("FLIGHTTRAIN_PIN", "1") == "0" or not hasattr(os, "sched_setaffinity"):
        return False
    try:
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[0]})
    except OSError:
        return False
    return True


#: glibc ``mallopt`` parameters (malloc.h): one arena for all threads, buffers up to
#: `MMAP_THRESHOLD_BYTES` from it, and up to `TRIM_THRESHOLD_BYTES` of freed memory kept
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD, M_ARENA_MAX = -1, -3, -8
MMAP_THRESHOLD_BYTES = 2**30
TRIM_THRESHOLD_BYTES = 2**29


def keep_freed_memory() -> bool:
    """Let glibc's allocator reuse freed buffers (up to 1 GB each) instead of returning
    them to the OS (Linux with glibc only; the results do not change, only where their
    memory comes from). Call it before the first computation (XLA's threads then share
    the one arena). Returns whether it did.

    By default glibc serves every allocation above a (dynamic) threshold with a fresh
    ``mmap`` and unmaps it on free, and each thread's arena gives its free pages back:
    the vmapped batches allocate the same large buffers again and again, and every fresh
    page is a page fault. Measured (2 cores): 4000 SPB2 draws with the stop-phase
    envelopes 2.4 million faults and ~5 s of system time -> 38 thousand and 0.2 s
    (14.5-15.3 s -> 9.8 s wall); a warm fit 2.1 million -> 0.36 million faults, peak
    memory 1.02 -> 1.17 GB (at most 512 MB of freed memory kept). Freed buffers up to
    32 MB kept in the per-thread arenas were not enough: faults came back whenever XLA's
    threads allocated in their own arenas.
    """
    if os.environ.get("FLIGHTTRAIN_MALLOPT", "1") == "0":
        return False
    try:
        import ctypes

        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    settings = ((M_ARENA_MAX, 1), (M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES),
                (M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
    return all([bool(mallopt(k, v)) for k, v in settings])


class CompilePool:
    """Background threads for compilations (XLA compiles without the GIL): ``submit``
    returns a `concurrent.futures.Future`; ``close`` lets the threads end once the queue
    is done. Daemon threads, so that compilations still running never hold up the
    process's exit (an error, Ctrl-C)."""

    def __init__(self, n_threads: int = 2):
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._n = n_threads
        for i in range(n_threads):
            name = f"flighttrain-compile-{i}"
            threading.Thread(target=self._work, name=name, daemon=True).start()

    def submit(self, fn: Callable, *args) -> Future:
        fut: Future = Future()
        self._queue.put((fut, fn, args))
        return fut

    def close(self) -> None:
        for _ in range(self._n):
            self._queue.put(None)

    def _work(self) -> None:
        while (item := self._queue.get()) is not None:
            fut, fn, args = item
            if fut.set_running_or_notify_cancel():
                try:
                    fut.set_result(fn(*args))
                except BaseException as exc:  # handed to the waiting fit
                    fut.set_exception(exc)
