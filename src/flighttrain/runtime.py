"""Process-level settings for speed on CPUs.

A single small ODE solve runs its XLA while-loop on one thread; letting the OS move it
between cores cost ~1.7x on the 2-core CI machine (measured: SPB2 `pm6` 2.9 s pinned
against 5.0 s unpinned, jax 0.10 CPU). The command line pins itself to one core for
single solves; set ``FLIGHTTRAIN_PIN=0`` to opt out.
"""

from __future__ import annotations

import os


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
