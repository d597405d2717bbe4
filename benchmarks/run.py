"""Benchmarks: flighttrain (diffrax, jitted; closed-form linear path) against the peer
baseline (`benchmarks/peer_scipy.py`: sympy-derived EOM + scipy DOP853).

Run ``python benchmarks/run.py`` (or ``make bench``) from the repository root. It prints a
table and writes ``benchmarks/results/latest.json``; see ``benchmarks/README.md`` for what
every number means. Every measurement runs in its own subprocess (so the peak memory of
each tool is its own ``ru_maxrss``), pinned to one core as the command line does; the
targets are printed as ratios measured in this run, never asserted.

Options: ``--cases quad,single,pm6,p6m90``, ``--batch-n 1000``, ``--batch-chunk 50``,
``--peer-batch-n 20``, ``--no-fit``, ``--out PATH``, ``--quick`` (small batch, no fit:
a smoke test of the runner itself).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RTOL, ATOL = 1e-10, 1e-12
SAMPLE_DT = 1.0  # s, output sampling for both tools
CASES = {
    # name: (system, scenario description)
    "quad": ("quad", "smallscale 20 rpm"),
    "single": ("single", "smallscale 20 rpm"),
    "pm6": ("spb2", "SPB2 pm6"),
    "p6m90": ("spb2", "SPB2 p6m90"),
}
# issue 12's targets (the earlier ones: diffrax 10x, compile 30 s, linear 1000x, 1e-3)
TARGETS = dict(
    speedup_diffrax=30.0,
    compile_s=10.0,
    batch_speedup=100.0,
    speedup_linear=3000.0,
    linear_pp_rel_err=1e-6,
    agree_max_deg=1e-6,
    cli_speedup_cold=10.0,  # flighttrain simulate, whole process, vs the peer's
    cli_speedup_warm=20.0,
    help_s=1.5,  # --help and input errors
    fit_cold_s=60.0,
    fit_warm_s=20.0,
    diagnose_cold_s=180.0,
    report_cold_s=300.0,
)
# The batch: quad 20 rpm over a Rayleigh k x torque factor grid.
BATCH_K = (3.0, 15.0, 40)  # N m s: linspace(3, 15, 40)
BATCH_F = (0.5, 1.5, 25)  # torque factor: linspace(0.5, 1.5, 25)


# --------------------------------------------------------------------------- helpers


def _peak_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _cpu_busy() -> dict[int, float]:
    """Busy fraction of every core over 0.3 s, from /proc/stat."""

    def read():
        out = {}
        for ln in Path("/proc/stat").read_text().splitlines():
            if ln.startswith("cpu") and ln[3:4].isdigit():
                name, *vals = ln.split()
                v = [int(x) for x in vals]
                out[int(name[3:])] = (sum(v), v[3] + (v[4] if len(v) > 4 else 0))
        return out

    a = read()
    time.sleep(0.3)
    b = read()
    return {c: 1.0 - (b[c][1] - a[c][1]) / max(1, b[c][0] - a[c][0]) for c in b if c in a}


def _pin():
    """Pin this process to one core, as the command line does (the single solve runs its
    XLA loop on one thread and migrating between cores costs ~1.7x), but to the least
    busy core rather than the first (the machine is shared). Returns the core or None."""
    if os.environ.get("FLIGHTTRAIN_PIN", "1") == "0" or not hasattr(os, "sched_setaffinity"):
        return None
    try:
        allowed = sorted(os.sched_getaffinity(0))
        busy = _cpu_busy()
        core = min(allowed, key=lambda c: busy.get(c, 1.0))
        os.sched_setaffinity(0, {core})
        return core
    except (OSError, ValueError):
        return None


def _scenario(case: str):
    from flighttrain.torque import smallscale_scenario, spb2_scenario

    return smallscale_scenario(20) if CASES[case][0] in ("quad", "single") else spb2_scenario(case)


def _times(scenario):
    import numpy as np

    return np.arange(0.0, float(scenario.t_end), SAMPLE_DT)


def _grid():
    import numpy as np

    k = np.linspace(*BATCH_K)
    f = np.linspace(*BATCH_F)
    kk, ff = np.meshgrid(k, f, indexing="ij")
    return kk.reshape(-1), ff.reshape(-1)


def _min_time(fn, repeats: int, budget_s: float = 30.0) -> float:
    """Smallest wall time (s) of up to ``repeats`` calls, stopping after ``budget_s``."""
    best = float("inf")
    start = time.perf_counter()
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
        if time.perf_counter() - start > budget_s:
            break
    return best


# --------------------------------------------------------------------------- workers


def worker_peer(case: str, out: Path) -> dict:
    import numpy as np

    pinned = _pin()
    import flighttrain
    from benchmarks.peer_scipy import derive, simulate_peer

    system = flighttrain.load_system(CASES[case][0])
    scenario = _scenario(case)
    ts = _times(scenario)
    model = derive(system, "exact")
    res = {}

    def run():
        res.update(simulate_peer(model, scenario, ts, rtol=RTOL, atol=ATOL))

    run()  # first run (nothing to compile, but warms caches)
    wall = res["wall_s"]
    if wall < 2.0:  # short runs: best of five
        for _ in range(4):
            run()
            wall = min(wall, res["wall_s"])
    np.savez(out / f"peer_{case}.npz", q=res["q"])
    return dict(
        peer_s=wall,
        peer_derive_s=model.derive_s,
        peer_steps=res["n_steps"],
        peer_nfev=res["nfev"],
        peer_ops=model.n_ops,
        peer_peak_mem_mb=_peak_mb(),
        pinned=pinned,
    )


def worker_peer_process(case: str, out: Path) -> dict:
    """The peer as a whole process, like ``flighttrain simulate``: derive, solve at the
    command's default output grid (`flighttrain.simulate.default_times`) and write the
    same four CSV columns. The driver times this process from outside."""
    import numpy as np

    pinned = _pin()
    import flighttrain
    from benchmarks.peer_scipy import derive, simulate_peer
    from flighttrain.simulate import default_times

    system = flighttrain.load_system(CASES[case][0])
    scenario = _scenario(case)
    ts = default_times(scenario)
    model = derive(system, "exact")
    res = simulate_peer(model, scenario, ts, rtol=RTOL, atol=ATOL)
    q = np.rad2deg(res["q"])
    cols = [ts, q[:, system.pitch_index], q[:, system.roll_index], q[:, system.yaw_index]]
    np.savetxt(
        out / f"peer_process_{case}.csv", np.column_stack(cols), delimiter=",",
        header="time_s,pitch_deg,roll_deg,yaw_deg", comments="", fmt="%.9g",
    )
    return dict(samples=int(ts.size), derive_s=model.derive_s, solve_s=res["wall_s"],
                pinned=pinned)


def worker_flighttrain(case: str, out: Path) -> dict:
    import numpy as np

    pinned = _pin()
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import flighttrain
    from flighttrain.linear import linear_trajectory
    from flighttrain.simulate import SolverConfig, simulate
    from flighttrain.trajectory import start_stop_pp_deg

    system = flighttrain.load_system(CASES[case][0])
    scenario = _scenario(case)
    ts = _times(scenario)
    config = SolverConfig(rtol=RTOL, atol=ATOL)
    holder = {}

    def run():
        traj = simulate(system, scenario, ts=ts, config=config)
        jax.block_until_ready(traj.q)
        holder["traj"] = traj

    t0 = time.perf_counter()
    run()
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    run()
    second = time.perf_counter() - t0
    diffrax_s = min(second, _min_time(run, 4 if second < 2.0 else 1, budget_s=15.0))
    traj = holder["traj"]
    start, stop = (np.asarray(x) for x in start_stop_pp_deg(traj))

    # The linear fast path, jitted over the array leaves (no pytree flattening per call).
    dyn, static = eqx.partition((system, scenario), eqx.is_array)
    lin_fn = jax.jit(lambda d, t: linear_trajectory(*eqx.combine(d, static), t))
    ts_j = jnp.asarray(ts)
    t0 = time.perf_counter()
    lin = jax.block_until_ready(lin_fn(dyn, ts_j))
    lin_first = time.perf_counter() - t0
    linear_s = _min_time(lambda: jax.block_until_ready(lin_fn(dyn, ts_j)), 200, budget_s=10.0)
    lstart, lstop = (np.asarray(x) for x in start_stop_pp_deg(lin))
    pp = np.concatenate([start, stop])
    lpp = np.concatenate([lstart, lstop])
    np.savez(out / f"ft_{case}.npz", q=np.asarray(traj.q))
    floors = _floors(system, config, int(traj.num_steps) + int(traj.num_rejected))
    return dict(
        **floors,
        diffrax_s=diffrax_s,
        diffrax_first_call_s=first,
        compile_s=first - diffrax_s,
        steps=int(traj.num_steps),
        rejected_steps=int(traj.num_rejected),
        us_per_step=1e6 * diffrax_s / (int(traj.num_steps) + int(traj.num_rejected)),
        start_pp_deg=float(start[0]),
        stop_pp_deg=float(stop[-1]),
        linear_s=linear_s,
        linear_compile_s=lin_first - linear_s,
        linear_start_pp_deg=float(lstart[0]),
        linear_stop_pp_deg=float(lstop[-1]),
        linear_pp_rel_err=float(np.max(np.abs(lpp - pp) / np.abs(pp))),
        diffrax_peak_mem_mb=_peak_mb(),
        pinned=pinned,
    )


def _floors(system, config, steps: int) -> dict:
    """Fixed costs under the per-call targets, timed in this worker: a jitted call's
    dispatch (``dispatch_s``); the eigen-decomposition of the linearised state matrix,
    which every call of the linear path computes (``eig_s``, jitted, dispatch included);
    and the solve's Runge-Kutta (`Dopri8Lean`, the same tolerances and controller
    coefficients) on the linearised system ``y' = A y``, a vector field of one
    matrix-vector product (``rk_floor_us_per_step``): times ``steps`` (the nonlinear
    solve's, rejected included), what the solve would cost if its equations of motion
    were free (``solve_floor_s``). Lower bounds on a call's time, so ``peer_s`` over them
    bounds the speed-ups (`_bench_case`)."""
    import diffrax
    import jax
    import jax.numpy as jnp

    from flighttrain.linear import linearise
    from flighttrain.solve.ode import Dopri8Lean

    a, _ = linearise(system).state_matrices()
    a = jnp.asarray(a)
    noop = jax.jit(lambda x: x + 1.0)
    dispatch_s = _min_time(lambda: jax.block_until_ready(noop(a)), 300, budget_s=5.0)
    eig = jax.jit(lambda m: jnp.linalg.eig(m))
    eig_s = _min_time(lambda: jax.block_until_ready(eig(a)), 300, budget_s=5.0)
    controller = diffrax.PIDController(rtol=config.rtol, atol=config.atol,
                                       pcoeff=config.pcoeff, icoeff=config.icoeff)
    t1 = 50.0

    @jax.jit
    def linear_ode(y0):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(lambda t, y, args: a @ y), Dopri8Lean(), 0.0, t1, None, y0,
            saveat=diffrax.SaveAt(t1=True), stepsize_controller=controller,
            max_steps=config.max_steps)
        return sol.ys, sol.stats["num_steps"] + sol.stats["num_rejected_steps"]

    y0 = jnp.zeros(a.shape[0]).at[0].set(1e-4)
    rk_steps = int(jax.block_until_ready(linear_ode(y0))[1])
    rk_s = _min_time(lambda: jax.block_until_ready(linear_ode(y0)), 20, budget_s=5.0)
    per_step = rk_s / rk_steps
    return dict(dispatch_s=dispatch_s, eig_s=eig_s, rk_floor_us_per_step=1e6 * per_step,
                rk_floor_steps=rk_steps, solve_floor_s=per_step * steps)


def worker_batch(n: int, chunk: int, pin: bool, out: Path) -> dict:
    """The vmapped nonlinear batch (and the vmapped linear sweep) over the k x factor grid."""
    import numpy as np

    pinned = _pin() if pin else None
    import jax
    import jax.numpy as jnp

    import flighttrain
    from flighttrain.linear import linear_trajectory
    from flighttrain.simulate import SolverConfig, solve
    from flighttrain.trajectory import start_stop_pp_deg

    system = flighttrain.load_system("quad")
    scenario = _scenario("quad")
    ts = jnp.asarray(_times(scenario))
    config = SolverConfig(rtol=RTOL, atol=ATOL)
    kk, ff = _grid()
    kk, ff = jnp.asarray(kk[:n]), jnp.asarray(ff[:n])

    def one(k, f):
        traj = solve(system.replace(rayleigh_k=k), scenario.scale_torque(f), ts, config=config)
        start, stop = start_stop_pp_deg(traj)
        return start[0], stop[0], traj.num_steps, traj.result, traj.q[:, system.pitch_index]

    def one_linear(k, f):
        traj = linear_trajectory(system.replace(rayleigh_k=k), scenario.scale_torque(f), ts)
        start, stop = start_stop_pp_deg(traj)
        return start[0], stop[0]

    batch = jax.jit(jax.vmap(one))
    sweep = jax.jit(jax.vmap(one_linear))
    pad = (-n) % chunk
    kp = jnp.concatenate([kk, jnp.full(pad, kk[-1])])
    fp = jnp.concatenate([ff, jnp.full(pad, ff[-1])])
    t0 = time.perf_counter()
    jax.block_until_ready(batch(kp[:chunk], fp[:chunk]))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    parts = [batch(kp[i : i + chunk], fp[i : i + chunk]) for i in range(0, n + pad, chunk)]
    jax.block_until_ready(parts)
    wall = time.perf_counter() - t0
    start, stop, steps, result, pitch = (
        np.concatenate([np.asarray(p[j]) for p in parts])[:n] for j in range(5)
    )
    jax.block_until_ready(sweep(kk, ff))
    lin_s = _min_time(lambda: jax.block_until_ready(sweep(kk, ff)), 20, budget_s=10.0)
    lstart, lstop = (np.asarray(x) for x in sweep(kk, ff))
    lin_err = float(
        np.max(
            np.abs(np.concatenate([lstart - start, lstop - stop]))
            / np.abs(np.concatenate([start, stop]))
        )
    )
    np.savez(
        out / f"batch_pitch_{'pin' if pin else 'nopin'}.npz", pitch=pitch, start=start, stop=stop
    )
    return dict(
        n=n,
        chunk=chunk,
        pinned=pinned,
        vmapped_s=wall,
        vmapped_s_per_point=wall / n,
        vmapped_compile_s=compile_s,
        steps_min=int(steps.min()),
        steps_max=int(steps.max()),
        failed=int(np.sum(result != 0)),
        vmapped_peak_mem_mb=_peak_mb(),
        linear_sweep_s_per_point=lin_s / n,
        linear_sweep_pp_rel_err=lin_err,
    )


def worker_peer_batch(n_grid: int, n_peer: int, out: Path) -> dict:
    import numpy as np

    pinned = _pin()
    import flighttrain
    from benchmarks.peer_scipy import derive, simulate_peer

    system = flighttrain.load_system("quad")
    scenario = _scenario("quad")
    ts = _times(scenario)
    kk, ff = _grid()
    idx = np.unique(np.linspace(0, n_grid - 1, n_peer).round().astype(int))
    wall = 0.0
    derive_s = 0.0
    pitch = []
    for i in idx:
        # the peer substitutes every parameter before differentiating: one derivation
        # per k (timed separately, excluded from the per-run time)
        model = derive(system.replace(rayleigh_k=float(kk[i])), "exact")
        derive_s += model.derive_s
        res = simulate_peer(model, scenario.scale_torque(float(ff[i])), ts, rtol=RTOL, atol=ATOL)
        wall += res["wall_s"]
        pitch.append(res["q"][:, system.pitch_index])
    np.savez(out / "peer_batch.npz", idx=idx, pitch=np.array(pitch))
    return dict(
        peer_runs=len(idx),
        peer_s=wall,
        peer_s_per_point=wall / len(idx),
        peer_derive_s=derive_s,
        peer_peak_mem_mb=_peak_mb(),
        pinned=pinned,
    )


def worker_fit(out: Path) -> dict:
    """Time ``flighttrain fit data/imu/smallscale`` as a whole process, cold (a fresh,
    empty persistent compile cache) and then warm (the same cache)."""
    import shutil

    exe = _exe()
    probe = subprocess.run([exe, "fit", "--help"], capture_output=True, text=True)
    if probe.returncode != 0:
        return dict(fit_s=None, note="`flighttrain fit --help` failed: no fit command yet")
    data = ROOT / "data" / "imu" / "smallscale"
    env = _cache_env(out / "cache_fit")
    cold = _run_timed([exe, "fit", str(data), "--out", str(out / "fit")], env, 1800)
    if cold["rc"] != 0:
        return dict(fit_s=None, note=f"fit exited {cold['rc']}: {cold['stderr_tail']}")
    # keep what the fit found next to its timing (the per-run figures stay behind)
    keep = ROOT / "benchmarks" / "results" / "fit_smallscale"
    keep.mkdir(parents=True, exist_ok=True)
    for name in ("calibration.json", "pp_comparison.md"):
        if (out / "fit" / name).exists():
            shutil.copyfile(out / "fit" / name, keep / name)
    (keep / "fit_stdout.txt").write_text(cold["stdout"], encoding="utf-8")
    warm = _run_timed([exe, "fit", str(data), "--out", str(out / "fit_warm")], env, 1800)
    return dict(fit_s=cold["wall_s"], fit_peak_mem_mb=cold["peak_mb"], runs=_count_runs(data),
                compile_cache="cold (fresh cache folder)", warm_s=warm["wall_s"],
                warm_rc=warm["rc"], load_before=cold["load_before"],
                load_after=warm["load_after"], kept=str(keep.relative_to(ROOT)))


def _exe() -> str:
    import shutil

    return shutil.which("flighttrain", path=str(Path(sys.executable).parent)) or "flighttrain"


def _cache_env(cache: Path) -> dict:
    """The environment of a timed command: its own persistent compile cache folder
    (``XDG_CACHE_HOME``), so the first command in it is cold and the next warm."""
    cache.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, COLUMNS="120", XDG_CACHE_HOME=str(cache))
    env.pop("FLIGHTTRAIN_CACHE", None)
    return env


def _run_timed(cmd: list[str], env: dict | None, timeout: float) -> dict:
    """Run ``cmd`` as a whole process: wall time (s) from spawn to exit, exit code, its own
    peak RSS (MB, ``wait4``), the load average around it and the tails of its output."""
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as fo, tempfile.TemporaryFile() as fe:
        proc = subprocess.Popen(cmd, stdout=fo, stderr=fe, cwd=ROOT, env=env)
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        except BaseException:
            proc.kill()
            raise
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        fo.seek(0)
        fe.seek(0)
        stdout, stderr = fo.read().decode(errors="replace"), fe.read().decode(errors="replace")
    del timeout  # the commands here finish; a hung one is seen in the log
    return dict(wall_s=wall, rc=proc.returncode, peak_mb=usage.ru_maxrss / 1024.0,
                load_before=load_before, load_after=os.getloadavg(),
                stdout=stdout[-4000:], stderr_tail=stderr.strip()[-300:])


HELP_COMMANDS = (
    ("flighttrain --help", ["--help"]),
    ("flighttrain simulate --help", ["simulate", "--help"]),
    ("input error: flighttrain simulate nosuch", ["simulate", "nosuch"]),
)
CLI_CASES = ("pm6", "p6m90")


def bench_cli(cases: list[str], tmp: Path, log) -> dict:
    """Whole processes: the help and input-error paths (best of 3), and ``flighttrain
    simulate spb2 --scenario CASE`` cold (fresh compile cache) and warm (the same cache,
    best of 2) against the peer's whole process (derive + solve + write the CSV)."""
    import numpy as np

    exe = _exe()
    env = _cache_env(tmp / "cache_help")
    help_ = {}
    for label, args in HELP_COMMANDS:
        runs = [_run_timed([exe, *args], env, 120) for _ in range(3)]
        help_[label] = dict(wall_s=min(r["wall_s"] for r in runs), rc=runs[0]["rc"],
                            load=runs[0]["load_before"])
    # the floor of any process that solves with diffrax: its imports (best of 3)
    floor = min(_run_timed([sys.executable, "-c", "import jax, diffrax, equinox"], env, 120)
                ["wall_s"] for _ in range(3))
    sim = {}
    peer_env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    )
    for case in [c for c in cases if c in CLI_CASES]:
        log(f"cli: peer process {case}")
        peer = _run_timed([sys.executable, str(Path(__file__).resolve()), "--worker",
                           "peer-process", case, "--tmp", str(tmp)], peer_env, 1800)
        if peer["rc"] != 0:
            raise RuntimeError(f"peer process {case} failed: {peer['stderr_tail']}")
        cmd = [exe, "simulate", "spb2", "--scenario", case, "--out", str(tmp / f"sim_{case}")]
        cache_env = _cache_env(tmp / f"cache_sim_{case}")
        log(f"cli: flighttrain simulate {case} (cold, warm x2)")
        cold = _run_timed(cmd, cache_env, 1800)
        warm = [_run_timed(cmd, cache_env, 1800) for _ in range(2)]
        if cold["rc"] != 0:
            raise RuntimeError(f"simulate {case} failed: {cold['stderr_tail']}")
        ours = np.loadtxt(tmp / f"sim_{case}" / "trajectory.csv", delimiter=",", skiprows=1)
        theirs = np.loadtxt(tmp / f"peer_process_{case}.csv", delimiter=",", skiprows=1)
        warm_s = min(r["wall_s"] for r in warm)
        sim[case] = dict(
            command=" ".join(["flighttrain", *cmd[1:-2]]),
            peer_process_s=peer["wall_s"],
            peer_peak_mem_mb=peer["peak_mb"],
            cold_s=cold["wall_s"],
            warm_s=warm_s,
            peak_mem_mb=cold["peak_mb"],
            speedup_cold=peer["wall_s"] / cold["wall_s"],
            speedup_warm=peer["wall_s"] / warm_s,
            import_floor_s=floor,  # python -c "import jax, diffrax, equinox"
            bound_speedup=peer["wall_s"] / floor,  # no process that imports them passes it
            rows=int(ours.shape[0]),
            agree_max_deg=float(np.max(np.abs(ours[:, 1:] - theirs[:, 1:]))),
            load=dict(peer=peer["load_before"], cold=cold["load_before"],
                      warm=warm[-1]["load_after"]),
        )
    return dict(help=help_, simulate=sim)


def bench_pipeline(stages: list[str], tmp: Path, log) -> dict:
    """``flighttrain diagnose data/imu/smallscale`` and ``flighttrain report`` as whole
    processes with a fresh compile cache (the fit is timed by `worker_fit`)."""
    exe = _exe()
    data = ROOT / "data" / "imu" / "smallscale"
    out = {}
    commands = dict(
        diagnose=[exe, "diagnose", str(data), "--out", str(tmp / "diagnosis")],
        report=[exe, "report", str(data), "--out", str(tmp / "report")],
        # the README's main job exactly as a user types it (the report with the published
        # P-P table and the SPB2 p6m90 design: the Makefile's command, out/ in the repository)
        make_report=["make", "-s", "-C", str(ROOT), "report"],
    )
    for stage in [s for s in stages if s in commands]:
        log(f"pipeline: {stage} (cold)")
        r = _run_timed(commands[stage], _cache_env(tmp / f"cache_{stage}"), 3600)
        out[stage] = dict(
            command=("make report" if stage == "make_report"
                     else " ".join(["flighttrain", *commands[stage][1:3]])),
            cold_s=r["wall_s"],
            rc=r["rc"], peak_mem_mb=r["peak_mb"], load_before=r["load_before"],
            load_after=r["load_after"],
            **({"note": r["stderr_tail"]} if r["rc"] != 0 else {}),
        )
    return out


def _count_runs(data: Path) -> int | None:
    try:
        lines = (data / "manifest.csv").read_text().strip().splitlines()
        return len(lines) - 1
    except OSError:
        return None


# --------------------------------------------------------------------------- driver


def _spawn(args: list[str], tmp: Path, timeout: float) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", *args, "--tmp", str(tmp)]
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    )
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"worker {args} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1][len("RESULT ") :])


def _commit() -> str:
    """The measured code's commit: `experiments.blind_registered.method_commit` (the
    project's one reader of it; ``+dirty`` with uncommitted changes, ``unknown``
    outside a git checkout)."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from experiments.blind_registered import method_commit

    return method_commit()


def _bytecode() -> dict:
    """Whether this interpreter reads its packages from compiled bytecode (``.pyc``). pip
    writes it when it installs (the Makefile's venv); a venv made without it (e.g. ``uv
    pip install`` without ``--compile-bytecode``) under ``PYTHONDONTWRITEBYTECODE=1``
    compiles every imported source file in every process: ~4 s more per process on a
    slow 2-core machine (2026-12-25: a warm ``flighttrain fit`` 56-58 s against 36 s),
    so whole-process times there are not a user's."""
    import importlib.util

    def compiled(module: str) -> bool | None:
        spec = importlib.util.find_spec(module)
        if spec is None or not spec.origin or not spec.origin.endswith(".py"):
            return None
        return Path(importlib.util.cache_from_source(spec.origin)).exists()

    return dict(
        dont_write_bytecode=bool(sys.flags.dont_write_bytecode),
        packages_compiled={m: compiled(m) for m in ("jax", "diffrax", "equinox", "sympy")},
    )


def _machine() -> dict:
    import importlib.metadata as md

    def ver(name):
        try:
            return md.version(name)
        except md.PackageNotFoundError:
            return None

    try:
        cpu_model = next(
            ln.split(":", 1)[1].strip()
            for ln in Path("/proc/cpuinfo").read_text().splitlines()
            if ln.startswith("model name")
        )
    except (OSError, StopIteration):
        cpu_model = platform.processor()
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    from flighttrain.runtime import fast_compile_flags

    xla_flags = os.environ.get("XLA_FLAGS", "")
    return dict(
        commit=_commit(),
        cpu_count=os.cpu_count(),
        cpu_model=cpu_model,
        platform=platform.platform(),
        python=platform.python_version(),
        load_avg_at_start=load,
        bytecode=_bytecode(),
        # XLA_FLAGS of the runner's environment, and what flighttrain's workers and
        # commands run with (flighttrain.runtime.fast_compile)
        xla_flags=xla_flags,
        xla_flags_flighttrain=fast_compile_flags(xla_flags) or xla_flags,
        versions={
            p: ver(p)
            for p in (
                "flighttrain",
                "jax",
                "jaxlib",
                "diffrax",
                "equinox",
                "numpy",
                "scipy",
                "sympy",
            )
        },
    )


def _ratio_note(value, target, higher_is_better=True) -> str:
    if value is None:
        return "n/a"
    ok = value >= target if higher_is_better else value <= target
    if ok:
        return "met"
    factor = target / value if higher_is_better else value / target
    return f"MISSED by {factor:.2f}x"


def _parser() -> argparse.ArgumentParser:
    """The command line (see the module docstring); ``--worker``/``--tmp`` are internal."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worker", nargs="+")
    ap.add_argument("--tmp")
    ap.add_argument("--cases", default="quad,single,pm6,p6m90")
    ap.add_argument("--batch-n", type=int, default=1000)
    ap.add_argument("--batch-chunk", type=int, default=50)
    ap.add_argument("--peer-batch-n", type=int, default=20)
    ap.add_argument("--no-fit", action="store_true")
    ap.add_argument("--sections", default="cases,batch,cli,pipeline",
                    help="which parts to run: cases, batch, cli, pipeline")
    ap.add_argument("--pipeline", default="fit",
                    help="pipeline commands to time: fit, diagnose, report, make_report "
                         "(the Makefile's main job; diagnose and the reports take minutes "
                         "each)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "latest.json"))
    return ap


def _run_worker(worker: list[str], tmp: Path) -> None:
    """Run one measurement in this (spawned) process and print its ``RESULT`` line."""
    kind, *rest = worker
    if kind in ("flighttrain", "batch", "fit"):
        from flighttrain.runtime import fast_compile

        fast_compile()  # XLA's compiler as the commands set it, before JAX's first computation
    if kind == "peer":
        res = worker_peer(rest[0], tmp)
    elif kind == "peer-process":
        res = worker_peer_process(rest[0], tmp)
    elif kind == "flighttrain":
        res = worker_flighttrain(rest[0], tmp)
    elif kind == "batch":
        res = worker_batch(int(rest[0]), int(rest[1]), rest[2] == "pin", tmp)
    elif kind == "peer-batch":
        res = worker_peer_batch(int(rest[0]), int(rest[1]), tmp)
    elif kind == "fit":
        res = worker_fit(tmp)
    else:
        raise SystemExit(f"unknown worker {kind}")
    print("RESULT " + json.dumps(res))


def _empty_report(quick: bool) -> dict:
    """The report's skeleton: settings, targets and machine, every section still empty."""
    return dict(
        settings=dict(
            rtol=RTOL,
            atol=ATOL,
            sample_dt_s=SAMPLE_DT,
            mode="exact",
            timing="wall clock, best of repeats after compilation, one core "
            "(flighttrain.runtime.pin_to_one_core) unless noted",
            quick=quick,
        ),
        targets=TARGETS,
        machine=_machine(),
        cases={},
        batch={},
        fit_s=None,
        fit={},
        cli={},
        pipeline={},
    )


def _bench_case(case: str, tmp: Path, log) -> dict:
    """One single-solve case: the peer and flighttrain workers, their ratios and the
    agreement (deg) of their trajectories."""
    import numpy as np

    log(f"case {case}: peer ...")
    peer = _spawn(["peer", case], tmp, timeout=600)
    log(f"case {case}: flighttrain ...")
    ft = _spawn(["flighttrain", case], tmp, timeout=600)
    q_peer = np.load(tmp / f"peer_{case}.npz")["q"]
    q_ft = np.load(tmp / f"ft_{case}.npz")["q"]
    agree = float(np.rad2deg(np.max(np.abs(q_peer - q_ft))))
    pinned = dict(peer=peer.pop("pinned"), diffrax=ft.pop("pinned"))
    row = dict(system=CASES[case][0], scenario=CASES[case][1], **peer, **ft, pinned=pinned)
    row.update(
        peak_mem_mb=dict(peer=peer["peer_peak_mem_mb"], diffrax=ft["diffrax_peak_mem_mb"]),
        speedup_diffrax=peer["peer_s"] / ft["diffrax_s"],
        speedup_linear=peer["peer_s"] / ft["linear_s"],
        # upper bounds from the fixed costs of `_floors` (not targets: what no
        # rearrangement above them can pass)
        bound_speedup_linear=peer["peer_s"] / ft["eig_s"],
        bound_speedup_diffrax=peer["peer_s"] / ft["solve_floor_s"],
        agree_max_deg=agree,
        peer_us_per_step=1e6 * peer["peer_s"] / peer["peer_steps"],
    )
    return row


def _bench_batch(batch_n: int, batch_chunk: int, peer_batch_n: int, tmp: Path, log) -> dict:
    """The quad k x torque-factor batch: the peer's loop against the vmapped solve
    (pinned and unpinned) and the linear sweep, with their agreement (deg)."""
    import numpy as np

    log("batch: peer loop ...")
    pb = _spawn(["peer-batch", str(batch_n), str(peer_batch_n)], tmp, timeout=900)
    log("batch: vmapped (pinned) ...")
    bp = _spawn(["batch", str(batch_n), str(batch_chunk), "pin"], tmp, timeout=900)
    log("batch: vmapped (unpinned) ...")
    bu = _spawn(["batch", str(batch_n), str(batch_chunk), "nopin"], tmp, timeout=900)
    peer_pitch = np.load(tmp / "peer_batch.npz")
    ours = np.load(tmp / "batch_pitch_pin.npz")["pitch"][peer_pitch["idx"]]
    batch_agree = float(np.rad2deg(np.max(np.abs(ours - peer_pitch["pitch"]))))
    best = min(bp["vmapped_s_per_point"], bu["vmapped_s_per_point"])
    return dict(
        system="quad",
        scenario="smallscale 20 rpm",
        grid=dict(rayleigh_k=list(BATCH_K), torque_factor=list(BATCH_F), points=batch_n),
        peer_s_per_point=pb["peer_s_per_point"],
        peer_runs=pb["peer_runs"],
        peer_derive_s_total=pb["peer_derive_s"],
        vmapped_s_per_point=bp["vmapped_s_per_point"],
        vmapped_unpinned_s_per_point=bu["vmapped_s_per_point"],
        speedup=pb["peer_s_per_point"] / bp["vmapped_s_per_point"],
        speedup_best=pb["peer_s_per_point"] / best,
        chunk=batch_chunk,
        vmapped_compile_s=bp["vmapped_compile_s"],
        steps_min=bp["steps_min"],
        steps_max=bp["steps_max"],
        failed=bp["failed"],
        agree_max_deg=batch_agree,
        linear_sweep_s_per_point=bp["linear_sweep_s_per_point"],
        linear_sweep_speedup=pb["peer_s_per_point"] / bp["linear_sweep_s_per_point"],
        linear_sweep_pp_rel_err=bp["linear_sweep_pp_rel_err"],
        peak_mem_mb=dict(
            peer=pb["peer_peak_mem_mb"],
            vmapped=bp["vmapped_peak_mem_mb"],
            vmapped_unpinned=bu["vmapped_peak_mem_mb"],
        ),
    )


def _bench_fit_and_pipeline(report: dict, a, sections: set, tmp: Path, log) -> None:
    """Fill ``report``'s ``fit_s``, ``fit`` and ``pipeline``: the fit worker (cold, then
    warm) unless skipped, then the pipeline commands as whole processes."""
    stages = [x.strip() for x in a.pipeline.split(",") if x.strip()]
    if a.no_fit or "pipeline" not in sections or "fit" not in stages:
        report["fit"] = dict(note="skipped (--no-fit)")
    else:
        log("pipeline: fit (cold, then warm)")
        fit = _spawn(["fit"], tmp, timeout=3600)
        report["fit_s"] = fit.get("fit_s")
        report["fit"] = fit
    if "pipeline" in sections:
        report["pipeline"] = bench_pipeline(stages, tmp, log)
        if report["fit_s"] is not None:
            report["pipeline"]["fit"] = dict(
                command="flighttrain fit data/imu/smallscale", cold_s=report["fit_s"],
                warm_s=report["fit"].get("warm_s"), runs=report["fit"].get("runs"),
                load_before=report["fit"].get("load_before"),
                load_after=report["fit"].get("load_after"),
            )


def main(argv=None) -> int:
    """Run a worker (``--worker``) or the whole benchmark: every selected section, then
    write the JSON report to ``--out`` and print the table."""
    a = _parser().parse_args(argv)
    if a.worker:
        _run_worker(a.worker, Path(a.tmp))
        return 0

    if a.quick:
        a.batch_n, a.peer_batch_n, a.no_fit = 100, 4, True
    cases = [c.strip() for c in a.cases.split(",") if c.strip()]
    sections = {x.strip() for x in a.sections.split(",") if x.strip()}
    t_start = time.perf_counter()

    def log(text):
        print(f"[{time.perf_counter() - t_start:6.0f} s] {text}", flush=True)

    report = _empty_report(a.quick)
    with tempfile.TemporaryDirectory(prefix="ftbench_") as tmpd:
        tmp = Path(tmpd)
        for case in cases if "cases" in sections else []:
            report["cases"][case] = _bench_case(case, tmp, log)
        if "batch" in sections:
            report["batch"] = _bench_batch(a.batch_n, a.batch_chunk, a.peer_batch_n, tmp, log)
        if "cli" in sections:
            report["cli"] = bench_cli(cases, tmp, log)
        _bench_fit_and_pipeline(report, a, sections, tmp, log)
    report["total_s"] = time.perf_counter() - t_start
    try:
        report["machine"]["load_avg_at_end"] = os.getloadavg()
    except OSError:
        pass
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    print()
    print(format_report(report))
    print(f"\nwrote {out}")
    return 0


def format_report(r: dict) -> str:
    t = r["targets"]
    lines = []
    hdr = (
        f"{'case':7s} {'peer s':>8s} {'diffrax s':>9s} {'x':>6s} {'compile s':>9s} "
        f"{'steps':>6s} {'us/step':>7s} {'peer us/st':>10s} {'linear ms':>9s} {'x':>7s} "
        f"{'lin P-P err':>11s} {'agree deg':>9s} {'mem MB p/d':>11s}"
    )
    lines.append(hdr)
    lines.append("-" * len(hdr))
    for name, c in r["cases"].items():
        lines.append(
            f"{name:7s} {c['peer_s']:8.3f} {c['diffrax_s']:9.4f} {c['speedup_diffrax']:6.1f} "
            f"{c['compile_s']:9.1f} {c['steps']:6d} {c['us_per_step']:7.1f} "
            f"{c['peer_us_per_step']:10.1f} {1e3 * c['linear_s']:9.3f} {c['speedup_linear']:7.0f} "
            f"{c['linear_pp_rel_err']:11.1e} {c['agree_max_deg']:9.1e} "
            f"{c['peak_mem_mb']['peer']:5.0f}/{c['peak_mem_mb']['diffrax']:<5.0f}"
        )
    lines.append("")
    lines.append(
        "peer derivation (one-off, s): "
        + ", ".join(f"{n} {c['peer_derive_s']:.2f}" for n, c in r["cases"].items())
    )
    b = r.get("batch") or {}
    if b:
        lines.append(
            f"batch ({b['grid']['points']} points, {b['system']} {b['scenario']}, k x torque factor): "
            f"peer {1e3 * b['peer_s_per_point']:.1f} ms/point ({b['peer_runs']} runs), vmapped "
            f"{1e3 * b['vmapped_s_per_point']:.2f} ms/point pinned, "
            f"{1e3 * b['vmapped_unpinned_s_per_point']:.2f} unpinned (chunks of {b['chunk']}; "
            f"compile {b['vmapped_compile_s']:.1f} s) -> {b['speedup']:.1f}x; agree "
            f"{b['agree_max_deg']:.1e} deg"
        )
        lines.append(
            f"linear sweep (vmapped, same grid): {1e6 * b['linear_sweep_s_per_point']:.1f} us/point "
            f"-> {b['linear_sweep_speedup']:.0f}x the peer, P-P rel err {b['linear_sweep_pp_rel_err']:.1e}"
        )
    fit = r.get("fit") or {}
    if r.get("fit_s") is not None:
        lines.append(
            f"fit (flighttrain fit data/imu/smallscale, {fit.get('runs')} runs): "
            f"{r['fit_s']:.1f} s, peak {fit.get('fit_peak_mem_mb', float('nan')):.0f} MB"
        )
    else:
        lines.append(f"fit: not timed ({fit.get('note', '')})")
    lines.append("")
    lines.append("targets (ratios measured in this run):")
    for name, c in r["cases"].items():
        lines.append(
            f"  {name:7s} diffrax >= {t['speedup_diffrax']:.0f}x: {c['speedup_diffrax']:.1f}x "
            f"{_ratio_note(c['speedup_diffrax'], t['speedup_diffrax'])}; compile < {t['compile_s']:.0f} s: "
            f"{c['compile_s']:.1f} s {_ratio_note(c['compile_s'], t['compile_s'], False)}; linear >= "
            f"{t['speedup_linear']:.0f}x: {c['speedup_linear']:.0f}x "
            f"{_ratio_note(c['speedup_linear'], t['speedup_linear'])}; linear P-P err <= "
            f"{t['linear_pp_rel_err']:.0e}: "
            f"{_ratio_note(c['linear_pp_rel_err'], t['linear_pp_rel_err'], False)}; agreement <= 1e-6 deg: "
            f"{_ratio_note(c['agree_max_deg'], t['agree_max_deg'], False)}"
        )
        if "bound_speedup_linear" in c:
            lines.append(
                f"  {'':7s} bounds from fixed costs (_floors): linear <= "
                f"{c['bound_speedup_linear']:.0f}x (one eig {1e6 * c['eig_s']:.0f} us, a "
                f"dispatch {1e6 * c['dispatch_s']:.0f} us); diffrax <= "
                f"{c['bound_speedup_diffrax']:.0f}x (Dopri8Lean on y' = A y: "
                f"{c['rk_floor_us_per_step']:.1f} us/step against the solve's "
                f"{c['us_per_step']:.1f})"
            )
    if b:
        lines.append(
            f"  batch   vmapped >= {t['batch_speedup']:.0f}x the peer's throughput: {b['speedup']:.1f}x "
            f"{_ratio_note(b['speedup'], t['batch_speedup'])} (best of pinned/unpinned "
            f"{b['speedup_best']:.1f}x)"
        )
    lines.extend(_format_cli_pipeline(r))
    m = r["machine"]
    lines.append(
        f"machine: {m['cpu_count']} cores, {m['cpu_model']}; load avg at start "
        f"{m.get('load_avg_at_start')}, end {m.get('load_avg_at_end')}; total {r['total_s']:.0f} s"
    )
    missing = [k for k, v in (m.get("bytecode") or {}).get("packages_compiled", {}).items()
               if v is False]
    if missing:
        lines.append(
            f"WARNING: no compiled bytecode (.pyc) for {', '.join(missing)}: every process "
            "compiles their sources, so whole-process times are not a user's (pip installs "
            "write it; see _bytecode)"
        )
    return "\n".join(lines)


def _format_cli_pipeline(r: dict) -> list[str]:
    t = r["targets"]
    lines = []
    cli = r.get("cli") or {}
    for label, h in (cli.get("help") or {}).items():
        lines.append(f"  cli     {label} < {t['help_s']} s: {h['wall_s']:.2f} s (rc {h['rc']}) "
                     f"{_ratio_note(h['wall_s'], t['help_s'], False)}")
    for case, c in (cli.get("simulate") or {}).items():
        lines.append(
            f"  cli     simulate {case}: peer process {c['peer_process_s']:.1f} s, ours cold "
            f"{c['cold_s']:.1f} s ({c['speedup_cold']:.1f}x, target {t['cli_speedup_cold']:.0f}x "
            f"{_ratio_note(c['speedup_cold'], t['cli_speedup_cold'])}), warm {c['warm_s']:.1f} s "
            f"({c['speedup_warm']:.1f}x, target {t['cli_speedup_warm']:.0f}x "
            f"{_ratio_note(c['speedup_warm'], t['cli_speedup_warm'])}); {c['rows']} rows, agree "
            f"{c['agree_max_deg']:.1e} deg"
        )
        if "bound_speedup" in c:
            lines.append(
                f"  {'':7s} bound from fixed costs: <= {c['bound_speedup']:.1f}x (a process that "
                f"only imports jax, diffrax and equinox: {c['import_floor_s']:.2f} s)"
            )
    pipe = r.get("pipeline") or {}
    limits = dict(fit=("fit_cold_s", "fit_warm_s"), diagnose=("diagnose_cold_s", None),
                  report=("report_cold_s", None), make_report=("report_cold_s", None))
    for stage, p in pipe.items():
        cold_t, warm_t = limits.get(stage, (None, None))
        text = f"  pipeline {p.get('command', stage)}: cold {p['cold_s']:.1f} s"
        if cold_t:
            text += f" (<= {t[cold_t]:.0f} s {_ratio_note(p['cold_s'], t[cold_t], False)})"
        if warm_t and p.get("warm_s") is not None:
            text += (f", warm {p['warm_s']:.1f} s (<= {t[warm_t]:.0f} s "
                     f"{_ratio_note(p['warm_s'], t[warm_t], False)})")
        if p.get("rc"):
            text += f" FAILED rc {p['rc']}: {p.get('note', '')}"
        lines.append(text)
    return lines


if __name__ == "__main__":
    sys.exit(main())
