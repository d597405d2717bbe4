"""XLA on one thread in the tests, so that a computation gives the same bits every run.

With XLA's multi-threaded CPU runtime the golden case's numbers (tests/test_golden.py)
differed from run to run on the 2-core machine under load, by 1e-12 to 2e-11 relative
(covariance entries, near-zero correlations), for the same code: reductions split over
threads sum in another order. On one thread the outputs are byte-identical run to run.
`apply` must run before JAX creates its CPU backend: tests/golden/regenerate.py calls
it before importing jax, and tests/test_golden.py runs that script in a subprocess. The
rest of the suite keeps XLA's threads (applied to the whole suite, the clean-clone run
took 21.5 min instead of ~13 and once died in jax's persistent-cache executable write).
"""

from __future__ import annotations

import os

#: (This tuple also held ``intra_op_parallelism_threads=1``, which is not an XLA flag:
#: XLA's parser stops at the first word without ``--``, so it, and every flag after it,
#: was ignored; `flighttrain.runtime.fast_compile`'s flag, added after it, never took
#: effect. Dropping it changes nothing else.)
FLAGS = ("--xla_cpu_multi_thread_eigen=false",)


def apply() -> None:
    """Add `FLAGS` to ``XLA_FLAGS`` (keeping any flags already set)."""
    current = os.environ.get("XLA_FLAGS", "").split()
    os.environ["XLA_FLAGS"] = " ".join(current + [f for f in FLAGS if f not in current])
