"""The test suite in parallel processes (what `make test` runs).

    .venv/bin/python tests/run_suite.py [--jobs N] [PYTEST ARGS]

The test files are split into N shards (default: the machine's cores, at most
`MAX_JOBS`), balanced by `WEIGHT_S` (each file's seconds in a clean-clone run on a
2-core machine; a file not listed counts `DEFAULT_WEIGHT_S`), and each shard runs as its
own ``python -m pytest -q FILES`` process with its own persistent compile cache
(``FLIGHTTRAIN_TEST_SHARD``, tests/conftest.py). Most of the suite's time is XLA
compilation and Python, one core each, so two processes use a 2-core machine where one
leaves a core idle. Each shard's output is printed whole when it ends; the exit code is
the first failing shard's (0 when all pass). Ctrl-C stops every shard and exits 130.
``python -m pytest`` runs the same tests in one process.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_JOBS = 2
DEFAULT_WEIGHT_S = 20.0

#: files that share a session fixture (tests/conftest.py `golden_run`): one shard
TOGETHER = (("test_golden.py", "test_report.py"),)

#: seconds per test file: the sum of its tests among the 80 slowest of a clean-clone run
#: in one process (2 cores, under load; `pytest --durations=80`) plus 5 s; test_report's
#: build is counted in test_golden's (`golden_run`). These weights are stale as times (the
#: golden case now runs in a subprocess beside its shard) but their split is the fastest
#: measured: weights from a fresh cold run's per-file times balanced the shards (633 / 659
#: s) yet took 667 s against 600-648 s, since they parted files that reuse each other's
#: compiled programs in one process (test_fit, test_cli, test_diagnose), +2-3 min of CPU
#: (benchmarks/README.md, "Sixth stop of 2026-12-24"). Re-weight only with such an A/B.
WEIGHT_S = {
    "test_blind_noise.py": 5.0,
    "test_blind_registered.py": 5.0,
    "test_blind_registry.py": 5.0,
    "test_blind_scoring.py": 5.0,
    "test_blind_verdict.py": 5.0,
    "test_calibrate_optimise.py": 5.0,
    "test_calibrate_result.py": 5.0,
    "test_cli.py": 40.0,
    "test_design.py": 115.0,
    "test_diagnose.py": 95.0,
    "test_diagnose_types.py": 14.0,
    "test_effects_chain.py": 280.0,
    "test_effects_forms.py": 71.0,
    "test_experiments_paths.py": 5.0,
    "test_filters.py": 27.0,
    "test_fit.py": 170.0,
    "test_generators_b.py": 17.0,
    "test_golden.py": 193.0,
    "test_gradients.py": 142.0,
    "test_imu.py": 12.0,
    "test_metrics.py": 10.0,
    "test_physics.py": 281.0,
    "test_reference_data.py": 11.0,
    "test_runtime.py": 5.0,
    "test_report.py": 15.0,
    "test_report_design.py": 5.0,
    "test_report_detection.py": 5.0,
    "test_report_independent.py": 5.0,
    "test_run_suite.py": 5.0,
    "test_solve.py": 24.0,
    "test_sweep.py": 43.0,
    "test_sympy_eom.py": 5.0,
    "test_systems.py": 5.0,
    "test_transfer.py": 19.0,
    "test_uncertainty.py": 63.0,
}


def weight_s(f: Path) -> float:
    return WEIGHT_S.get(f.name, DEFAULT_WEIGHT_S)


def _units(files: list[Path]) -> list[list[Path]]:
    """``files`` grouped: each `TOGETHER` group present as one unit, the rest alone."""
    units, seen = [], set()
    for group in TOGETHER:
        unit = [f for f in files if f.name in group]
        if unit:
            units.append(unit)
            seen.update(unit)
    return units + [[f] for f in files if f not in seen]


def shards(files: list[Path], n: int) -> list[list[Path]]:
    """``files`` in ``n`` shards of about equal weight (heaviest unit first, each to the
    lightest shard so far; a `TOGETHER` group is one unit), each shard in file-name
    order; empty shards dropped."""
    load = [0.0] * n
    out: list[list[Path]] = [[] for _ in range(n)]
    for unit in sorted(_units(files), key=lambda u: (-sum(map(weight_s, u)), u[0].name)):
        i = load.index(min(load))
        out[i].extend(unit)
        load[i] += sum(map(weight_s, unit))
    return [sorted(s) for s in out if s]


def _start(i: int, files: list[Path], extra: list[str], log) -> subprocess.Popen:
    env = dict(os.environ, FLIGHTTRAIN_TEST_SHARD=str(i))
    cmd = [sys.executable, "-m", "pytest", "-q", *extra, *map(str, files)]
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def run(n_jobs: int, extra: list[str]) -> int:
    files = sorted((ROOT / "tests").glob("test_*.py"))
    groups = shards(files, n_jobs)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="flighttrain-tests-") as tmp:
        logs = [open(Path(tmp) / f"shard{i}.log", "w+b") for i in range(len(groups))]
        procs = [_start(i, g, extra, logs[i]) for i, g in enumerate(groups)]
        print(f"run_suite: {len(files)} files in {len(groups)} processes", flush=True)
        try:
            codes = _wait(procs, logs, groups, t0)
        except KeyboardInterrupt:
            _stop(procs)
            print("run_suite: interrupted (Ctrl-C); shards stopped", file=sys.stderr)
            return 130
        finally:
            for log in logs:
                log.close()
    failed = [c for c in codes if c != 0]
    print(f"run_suite: {'all shards passed' if not failed else 'FAILED'} "
          f"in {time.perf_counter() - t0:.0f} s", flush=True)
    return failed[0] if failed else 0


def _wait(procs, logs, groups, t0) -> list[int]:
    """Each shard's exit code, printing its output as it ends."""
    codes: list[int | None] = [None] * len(procs)
    while None in codes:
        for i, p in enumerate(procs):
            if codes[i] is None and p.poll() is not None:
                codes[i] = p.returncode
                logs[i].seek(0)
                names = " ".join(f.name for f in groups[i])
                print(f"\n=== shard {i} ({names}): exit {p.returncode} after "
                      f"{time.perf_counter() - t0:.0f} s", flush=True)
                sys.stdout.buffer.write(logs[i].read())
                sys.stdout.flush()
        time.sleep(0.5)
    return codes


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--jobs", type=int, default=min(MAX_JOBS, os.cpu_count() or 1))
    args, extra = ap.parse_known_args(argv)
    if args.jobs < 1:
        print(f"run_suite: --jobs must be at least 1, not {args.jobs}", file=sys.stderr)
        return 2
    return run(args.jobs, extra)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
