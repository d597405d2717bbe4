"""The parameter books of a workspace: which internal parameter is which global or run
nuisance, which effect owns it, what is free in a fit of a subset of the effects, and
the moves between external values, a subset's start and another workspace's vector."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .. import calibrate as calib
from ..data.imu import Dataset
from ..effects import Effect

BASE_PARAMS = ("rayleigh_k", "torque_factor")


class ParameterBooks:
    """The books of one model holding several ``effects`` (``layout``: the fit's
    `flighttrain.fit` layout of globals and per-run nuisance; ``batches``: the runs per
    suspension, unpadded): global indices by name (``gidx``), each run's nuisance indices
    (``nus[s]``, (R, P)), run ids and locations, each effect's globals and per-run
    parameters, the base globals, and per suspension the globals its model reads."""

    def __init__(self, dataset: Dataset, effects: Sequence[Effect], recipe: calib.Recipe,
                 batches: dict, layout, theta0: np.ndarray):
        self.dataset = dataset
        self.effects = tuple(effects)
        self.recipe = recipe
        self.batches, self.layout, self.theta0 = batches, layout, theta0
        lay = layout
        self.gidx = {n: i for i, n in enumerate(lay.global_names)}
        _, self.nus = lay.split(np.arange(lay.size))
        self.run_ids = [r.run_id for s in lay.suspensions for r in batches[s].runs]
        self.run_loc = {
            r.run_id: (s, i) for s in lay.suspensions for i, r in enumerate(batches[s].runs)
        }
        self.effect_globals = {e.name: self._globals_of(e) for e in self.effects}
        self.effect_runparams = {e.name: list(e.run_param_names()) for e in self.effects}
        self.base_globals = [str(k) for k in lay.global_keys if k.base in BASE_PARAMS]
        self.n_samples = int(sum(np.sum(b.mask) for b in batches.values()))
        # the globals each suspension's model reads
        self.reads = {
            s: {
                self.gidx[lay.physical_name(n, s)]
                for n in BASE_PARAMS
                + tuple(sp.name for e in self.effects for sp in e.param_specs())
            }
            for s in lay.suspensions
        }

    def _globals_of(self, e: Effect) -> list[str]:
        """The global names of effect ``e``: its parameters, shared or per suspension
        (`flighttrain.calibrate.params.ParamKey`)."""
        bases = {sp.name for sp in e.param_specs()}
        return [str(k) for k in self.layout.global_keys if k.base in bases]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.effects)

    def effect(self, name: str) -> Effect:
        return next(e for e in self.effects if e.name == name)

    def with_active(self, theta, active: Sequence[str], start: Sequence[str] = ()) -> np.ndarray:
        """``theta`` with the effects in ``start`` (of ``active``) moved to their start
        values (per-run parameters to 0). The effects not in ``active`` keep their values:
        they are inactive in the model's mask (`Workspace.problem_for`), contributing
        nothing whatever their parameters, which a fit holds fixed (`free_mask`)."""
        moved = [e.name for e in self.effects if e.name in active and e.name in start]
        return self._moved(theta, moved, lambda e, spec: spec.start)

    def at_off(self, theta, names: Sequence[str]) -> np.ndarray:
        """``theta`` with the effects ``names`` moved to their off values (`Effect.off`:
        an active effect there predicts nearly what the model without it predicts) and
        their per-run parameters to 0: a start from which a fit can only gain."""
        return self._moved(theta, names, lambda e, spec: e.off()[spec.name])

    def _moved(self, theta, names: Sequence[str], value) -> np.ndarray:
        """``theta`` with the globals of the effects ``names`` at ``value(effect, spec)``
        (external units) and their per-run parameters at 0."""
        th = np.array(theta, dtype=float)
        for e in self.effects:
            if e.name not in names:
                continue
            for spec in e.param_specs():
                for n in self.effect_globals[e.name]:
                    if n == spec.name or n.startswith(spec.name + "_"):
                        i = self.gidx[n]
                        th[i] = self.layout.global_specs[i].to_internal(value(e, spec))
            for s in self.layout.suspensions:
                for j, nm in enumerate(self.layout.nuisance_names[s]):
                    if nm in self.effect_runparams[e.name]:
                        th[self.nus[s][:, j]] = 0.0
        return th

    def free_mask(
        self, active: Sequence[str], runs: Sequence[str] | None = None, globals_free: bool = True
    ) -> np.ndarray:
        """Free parameters: base and active-effect globals, and the nuisance (base and
        active per-run effect parameters) of ``runs`` (all runs by default)."""
        lay = self.layout
        free = np.zeros(lay.size, bool)
        if globals_free:
            for n in self.base_globals:
                free[self.gidx[n]] = True
            for name in active:
                for n in self.effect_globals[name]:
                    free[self.gidx[n]] = True
        run_set = set(self.run_ids if runs is None else runs)
        off_params = {
            p for e in self.effects if e.name not in active for p in self.effect_runparams[e.name]
        }
        for s in lay.suspensions:
            for i, run in enumerate(self.batches[s].runs):
                if run.run_id not in run_set:
                    continue
                for j, nm in enumerate(lay.nuisance_names[s]):
                    if nm not in off_params:
                        free[self.nus[s][i, j]] = True
        return free

    def globals_external(self, theta) -> dict[str, float]:
        return {
            spec.name: float(spec.to_external(theta[i]))
            for i, spec in enumerate(self.layout.global_specs)
        }

    def transfer(self, other: ParameterBooks, theta) -> np.ndarray:
        """``theta`` of workspace ``other`` mapped onto this one (by parameter name;
        parameters this one has and ``other`` lacks stay at this one's start, ``theta0``:
        those of effects ``other`` lacks, inactive there)."""
        th = np.array(self.theta0, dtype=float)
        for n, i in other.gidx.items():
            if n in self.gidx:
                th[self.gidx[n]] = theta[i]
        for s in self.layout.suspensions:
            names = self.layout.nuisance_names[s]
            for j, nm in enumerate(other.layout.nuisance_names[s]):
                if nm in names:
                    th[self.nus[s][:, names.index(nm)]] = theta[other.nus[s][:, j]]
        return th
