"""Where one ``flighttrain`` command's time goes: the command under cProfile, summarised.

Run from the repository root::

    .venv/bin/python benchmarks/profile_command.py simulate spb2 --scenario p6m90 --out /tmp/s
    .venv/bin/python benchmarks/profile_command.py --stats /tmp/fit.prof fit data/imu/smallscale

It prints a markdown table (the rows of ``benchmarks/README.md``): the import of the
command line, XLA compilation (``backend_compile_and_load``), reads of the persistent
compile cache, XLA execution (the dispatched calls: time spent inside compiled programs),
tracing and lowering to XLA, the figures (``savefig``) and CSV writing (``savetxt``);
"other" is the rest (Python, numpy). cProfile slows Python-heavy parts (tracing) more than
compiled ones, so shares are indicative; the whole-process wall times are in
``results/latest*.json``. Set ``XDG_CACHE_HOME`` to an empty folder for a cold run.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time

# (label, how): "tt" sums the functions' own time, "ct" their cumulative time
GROUPS = (
    ("XLA compilation", "tt", (("jax/_src/compiler.py", "backend_compile_and_load"),)),
    ("compile-cache reads", "ct", (("jax/_src/compilation_cache.py", "get_executable_and_time"),)),
    (
        "XLA execution (dispatched calls)",
        "tt",
        (("jax/_src/interpreters/pxla.py", "__call__"), ("equinox/_jit.py", "_call"),
         ("jax/_src/pjit.py", "cache_miss")),
    ),
    (
        "tracing and lowering",
        "ct",
        (("jax/_src/interpreters/partial_eval.py", "trace_to_jaxpr"),
         ("jax/_src/interpreters/mlir.py", "lower_jaxpr_to_module")),
    ),
    ("figures (savefig)", "ct", (("matplotlib/figure.py", "savefig"),)),
    ("CSV (savetxt)", "ct", (("numpy/lib/_npyio_impl.py", "savetxt"),)),
)


def summarise(stats: pstats.Stats, total_s: float, import_s: float) -> list[tuple[str, float]]:
    """``(label, seconds)`` rows, ``other`` last."""
    rows = [("import flighttrain.cli", import_s)]
    for label, how, keys in GROUPS:
        value = 0.0
        for (path, _, name), (_, _, tt, ct, _) in stats.stats.items():
            if any(path.endswith(p) and name == n for p, n in keys):
                value += tt if how == "tt" else ct
        rows.append((label, value))
    rows.append(("other (Python, numpy, I/O)", max(total_s - sum(v for _, v in rows), 0.0)))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stats", help="also keep the raw profile here (pstats file)")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="flighttrain arguments")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    from flighttrain.cli import main as cli_main

    import_s = time.perf_counter() - t0
    prof = cProfile.Profile()
    prof.enable()
    rc = cli_main(a.command)
    prof.disable()
    total = time.perf_counter() - t0
    if a.stats:
        prof.dump_stats(a.stats)
    stats = pstats.Stats(prof)
    print(f"\n`flighttrain {' '.join(a.command)}`: {total:.1f} s under cProfile (exit {rc}), "
          f"load average {', '.join(f'{x:.2f}' for x in os.getloadavg())}\n")
    print("| where | s | share |")
    print("|---|---:|---:|")
    for label, value in summarise(stats, total, import_s):
        print(f"| {label} | {value:.1f} | {100 * value / total:.0f}% |")
    return rc


if __name__ == "__main__":
    sys.exit(main())
