"""The entry point of a calibration, `fit`: the robust start, Levenberg-Marquardt on
the exact-linear engine, the nonlinear solve as the final check, the summary."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future

import jax.numpy as jnp
import numpy as np

from ..data.imu import Dataset
from ..effects import chain
from ..errors import FlightTrainError
from ..runtime import CompilePool
from .nonlinear import diffrax_final_check, nonlinear_residuals
from .optimise import levenberg_marquardt, optax_start
from .problem import _jac_jit, prepare
from .recipe import Recipe, default_recipe
from .summary import FitResult, FitState, summarise


def fit(
    dataset: Dataset,
    recipe: Recipe | None = None,
    suspension: str = "all",
    effects: Sequence = (),
    engine: str | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    theta0: np.ndarray | None = None,
    fixed: dict[str, float] | None = None,
    exclude_runs: Sequence[str] = (),
    robust_start: bool | None = None,
) -> FitResult:
    """Calibrate ``k`` and the torque factor (and any effects' parameters) on ``dataset``.

    **Arguments:** `recipe` (default: per-suspension k and factor from k = 9, f = 1),
    `suspension` ``quad``/``single``/``all``, `effects` model extensions,
    `engine` of the final stage (``diffrax`` by default: `diffrax_final_check` after the
    exact-linear fit; ``linear``),
    `progress(stage, i, n)` callback, `theta0` a warm start (internal vector, e.g. a
    previous result's ``theta``), `fixed` global parameters held at given values
    (external units; profile likelihoods, held-out scoring), `exclude_runs` runs left
    out of the loss (their nuisance parameters are held too), `robust_start` run the
    optax stage (default: when no warm start is given).
    """
    t_start = time.perf_counter()
    recipe = recipe or default_recipe()
    engine = engine or recipe.engine
    if engine not in ("diffrax", "linear"):
        raise FlightTrainError(f"engine must be 'diffrax' or 'linear', got {engine!r}")
    needs = chain(*effects).engine  # what the effects' forces need (`Chain.engine`)
    has_forces = needs != "linear"
    if needs == "ode" and engine == "linear":  # forces the closed form cannot integrate
        engine = "diffrax"
    batches, layout, problem, start = prepare(dataset, recipe, suspension, effects, exclude_runs)
    theta = start if theta0 is None else np.array(theta0, dtype=float)
    if len(theta) != layout.size:
        raise FlightTrainError(f"theta0 has {len(theta)} entries, the layout needs {layout.size}")
    theta, free = _held(layout, batches, theta, fixed or {}, exclude_runs)
    info = dict(adam_steps=0)
    robust = (theta0 is None if robust_start is None else robust_start) and not has_forces
    warm = _warm_up(problem, theta, engine == "diffrax") if robust else {}
    if robust:
        theta, info = optax_start(problem, theta, recipe, progress, free=free)
    check = None
    _wait(warm.get("linear", ()))
    if engine == "diffrax" and not has_forces:
        # converge on the exact-linear engine first (fast), then the nonlinear solve as
        # the final check
        theta, *lin_ne, lin_info = levenberg_marquardt(
            problem, theta, "linear", recipe, progress, free=free
        )
        info.update({f"linear_{k}": v for k, v in lin_info.items()})
        sigma = {s: b.sigma for s, b in batches.items()}
        _wait(warm.get("diffrax", ()))
        theta, loss, jtj, jtr, blocks, lm_info, check = diffrax_final_check(
            problem, theta, sigma, free, progress, linear=tuple(lin_ne)
        )
    else:
        theta, loss, jtj, jtr, blocks, lm_info = levenberg_marquardt(
            problem, theta, engine, recipe, progress, free=free
        )
    info.update(lm_info)
    state = FitState(
        recipe=recipe, layout=layout, theta=np.asarray(theta), problem=problem,
        batches=batches, effects=tuple(effects), free=free, excluded=tuple(exclude_runs),
        engine=engine, cov_internal=None, cov_internal_hac=None,
        final_residuals=(engine, problem, np.array(theta),
                         {s: r for s, (r, _) in blocks.items()}),
    )
    result = summarise(state, loss, jtj, jtr, blocks, info)
    return dataclasses.replace(result, nonlinear_check=check,
                               wall_s=time.perf_counter() - t_start)


def _warm_up(problem, theta, nonlinear: bool) -> dict[str, list[Future]]:
    """The later stages' programs compiled (and run once, at ``theta``) on two background
    threads while the robust start runs here (XLA compiles without the GIL): the
    exact-linear Jacobian of each suspension (``linear``) and, for the diffrax final
    check, the nonlinear residuals (``diffrax``). A fit's first minute on a cold cache
    is mostly compilation."""
    pool = CompilePool(2)
    th = jnp.asarray(theta)
    futs = dict(linear=[pool.submit(_jac_jit, problem, th, "linear", s)
                        for s in problem.layout.suspensions])
    if nonlinear:
        futs["diffrax"] = [pool.submit(nonlinear_residuals, problem, th)]
    pool.close()  # the submitted programs still run
    return futs


def _wait(futures) -> None:
    """Wait for warm-up ``futures`` (a compilation's error is raised here)."""
    for fut in futures:
        fut.result()


def _held(layout, batches, theta, fixed: dict[str, float], exclude_runs):
    """``(theta, free)``: the ``fixed`` global parameters set (external units) and held,
    the nuisance parameters of the ``exclude_runs`` held."""
    free = np.ones(layout.size, bool)
    for name, value in fixed.items():
        if name not in layout.global_names:
            raise FlightTrainError(
                f"fixed: unknown parameter {name!r}; known {layout.global_names}"
            )
        i = layout.global_names.index(name)
        theta[i] = layout.global_specs[i].to_internal(value)
        free[i] = False
    _, nus = layout.split(np.arange(layout.size))
    for s_, b in batches.items():
        for r, run in enumerate(b.runs):
            if run.run_id in set(exclude_runs):
                free[nus[s_][r]] = False
    return theta, free
