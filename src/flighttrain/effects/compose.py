r"""Effects composed: the base model's extensions as one `Chain` with a traced mask.

A chain holds its candidate effects (static: they fix the program's shapes) and an
``active`` flag per candidate (a traced array leaf): switching candidates on and off
changes no shape, so one compilation serves every subset, and an inactive candidate
contributes exactly nothing (bitwise: the prediction equals the one without it; see
`Chain`). Beside them the chain holds the base model's own steps that are effects too
(``base``: the manifest's recorder filter, the offset), always on. The chain also says
which engine its forces need (`Chain.engine`), in one place.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp

from ..drive import Input
from ..solve import ODE, ClosedForm, Forced, SolverConfig, respond
from .base import STAGES, Effect
from .delta import add_torque

#: the engines a chain may need (`flighttrain.solve`): the closed form (no forces,
#: `ClosedForm`), the closed form with the forces integrated (`Forced`), the nonlinear
#: solve (`ODE`)
ENGINES = ("linear", "forced", "ode")


class Chain(eqx.Module):
    r"""The base model's effects, composed: candidates on or off by ``active``, and the
    base effects.

    **Fields:** ``effects`` (static), the candidates; ``active`` ((E,), 0/1 float or
    bool; traced), a candidate is on where its entry is nonzero; ``base`` (static), the
    base model's effects (`Effect.base`), always on; ``fold_conjugates`` (static) for the
    closed-form engines (`flighttrain.solve.closed_form.linear_pitch`: each conjugate
    pair of modes summed once, half the per-sample work and a second branch to compile;
    the diagnosis, which evaluates its programs hundreds of times, turns it on). `params`
    and the stage methods take one parameter dict per effect of ``effects + base``, in
    that order.

    The mask *selects* (``jnp.where``) a candidate's torque pieces, force and output
    rather than multiplying them by 0 or 1: the same arithmetic, but a product with a
    traced 1 changes the compiled program's rounding (1.1e-16 deg on 10 % of a run's
    samples, measured), where the selection leaves an active candidate's contribution
    as its own hooks give it.

    **Order** (the only place it is stated):

    1. *drive*: the drive effects' torque changes (`Effect.torque_delta`), in the order
       of ``effects + base``, each piece added to the nominal input; an inactive
       candidate's pieces are moved onto the input's first edge (zero-length segments,
       through which the closed-form engines pass the state unchanged), with zero torque;
    2. *force*: the sum of the active force effects' forces, in the same order;
    3. *output*: the output effects by `Effect.output_rank` (lowest first; ties in the
       same order), each output selected (``jnp.where``) by the candidate's ``active``.

    Exactness: with the ``"linear"`` and ``"forced"`` engines an inactive candidate
    leaves every sample's prediction bitwise as it is without it (tested; to roundoff
    with ``fold_conjugates``, compiled apart in each program); the ``"ode"``
    engine sees the same torque and forces, but the zero-length segments change its
    step sequence (agreement to the solver's tolerance).
    """

    effects: tuple[Effect, ...] = eqx.field(static=True)
    active: jax.Array = eqx.field(converter=jnp.asarray)
    base: tuple[Effect, ...] = eqx.field(static=True, default=())
    fold_conjugates: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        if self.active.shape != (len(self.effects),):
            raise ValueError(
                f"active: one entry per effect, shape ({len(self.effects)},); "
                f"got {self.active.shape}"
            )
        for e in (*self.effects, *self.base):
            if e.stage not in STAGES:
                raise ValueError(f"effect {e.name!r}: stage {e.stage!r}, not one of {STAGES}")
            if (e.stage == "force") != e.has_force:
                raise ValueError(f"effect {e.name!r}: stage 'force' if and only if has_force")

    @property
    def names(self) -> tuple[str, ...]:
        """The candidates' names (the order of ``active``)."""
        return tuple(e.name for e in self.effects)

    def with_active(self, names: Iterable[str]) -> Chain:
        """The chain with the candidates ``names`` on, the others off. Same shapes and
        static fields: a jitted function taking the chain compiles once for all."""
        names = set(names)
        unknown = names - set(self.names)
        if unknown:
            raise ValueError(f"with_active: unknown effects {sorted(unknown)}; known {self.names}")
        on = jnp.asarray([e.name in names for e in self.effects], dtype=self.active.dtype)
        return eqx.tree_at(lambda c: c.active, self, on)

    @property
    def engine(self) -> str:
        """The engine the chain's forces need, one of `ENGINES`: ``"linear"`` without
        forces, ``"forced"`` when every force is one the closed form integrates
        (`Effect.linear_force`), ``"ode"`` otherwise."""
        forces = [e for e in (*self.effects, *self.base) if e.stage == "force"]
        if not forces:
            return "linear"
        return "forced" if all(e.linear_force for e in forces) else "ode"

    def engine_for(self, requested: str) -> str:
        """The engine that runs a request for the ``"linear"`` (closed-form) family or the
        ``"diffrax"`` nonlinear solve: `engine`, or ``"ode"``."""
        if requested not in ("linear", "diffrax"):
            raise ValueError(f"engine must be 'linear' or 'diffrax', got {requested!r}")
        return "ode" if requested == "diffrax" else self.engine

    def params(self, ext: dict, susp: str, run_values: dict | None = None) -> tuple[dict, ...]:
        """Each effect's parameters (`Effect.params`): a pytree, one dict per effect of
        ``effects + base``."""
        return tuple(e.params(ext, susp, run_values) for e in (*self.effects, *self.base))

    def _stage(self, stage: str, params: Sequence[dict]):
        """``(effect, params, on)`` of the stage's effects; ``on`` None for base effects."""
        flags = [self.active[i] != 0 for i in range(len(self.effects))]
        flags += [None] * len(self.base)
        every = zip((*self.effects, *self.base), params, flags, strict=True)
        return [t for t in every if t[0].stage == stage]

    @staticmethod
    def _select(on, new, old):
        return new if on is None else jnp.where(on, new, old)

    def drive(self, inp: Input, params: Sequence[dict], ctx) -> Input:
        """The nominal input ``inp`` plus the active drive effects' torque changes."""
        for eff, p, on in self._stage("drive", params):
            for d in eff.torque_delta(p, ctx):
                edges = self._select(on, d.edges, inp.edges[0])
                value = self._select(on, d.value, 0.0)
                slope = self._select(on, d.slope, 0.0)
                inp = add_torque(inp, edges, value, slope)
        return inp

    def generalised_force(self, system, params: Sequence[dict]) -> Callable | None:
        """``Q(q, qdot)`` (N m per coordinate) of the active forces the closed form
        integrates; ``None`` without such forces (active or not)."""
        terms = [t for t in self._stage("force", params) if t[0].linear_force]
        if not terms:
            return None

        def gen_force(q, qdot):
            return sum(
                self._select(on, e.generalised_force(system, q, qdot, p), 0.0) for e, p, on in terms
            )

        return gen_force

    def force(self, params: Sequence[dict]) -> Callable | None:
        """``force_fn(system, q, qdot, extra, mode)`` (rad/s^2) of the active forces, for
        the nonlinear solve; ``None`` without forces (active or not)."""
        terms = self._stage("force", params)
        if not terms:
            return None

        def force_fn(system, q, qdot, extra, mode):
            total = jnp.zeros_like(q)
            for e, p, on in terms:
                total = total + self._select(on, e.force(system, q, qdot, p), 0.0)
            return total

        return force_fn

    def output(self, out, params: Sequence[dict], ctx):
        """The recorded signal (deg) from the model pitch ``out``: the output effects in
        rank order, each candidate's output where it is active."""
        terms = sorted(self._stage("output", params), key=lambda t: t[0].output_rank)
        for eff, p, on in terms:
            if on is None:
                out = eff.modify_output(out, p, ctx)
            else:  # an inactive candidate's output is not computed (a filter's scan)
                out = jax.lax.cond(on, lambda o, e=eff, p=p: e.modify_output(o, p, ctx),
                                   lambda o: o, out)
        return out

    def solver(
        self,
        system,
        params: Sequence[dict],
        engine: str,
        *,
        coords: tuple[int, ...] | None = None,
        config: SolverConfig = SolverConfig(),
    ):
        """The `flighttrain.solve` engine that `engine_for` picks for ``engine``
        (``"linear"`` or ``"diffrax"``), holding the chain's active forces: `ClosedForm`
        (pitch only, on ``coords``), `Forced` (on ``coords``) or `ODE` (``config``)."""
        which = self.engine_for(engine)
        fold = self.fold_conjugates
        if which == "linear":
            return ClosedForm(pitch_only=True, coords=coords, fold_conjugates=fold)
        if which == "forced":
            return Forced(self.generalised_force(system, params), coords=coords,
                          fold_conjugates=fold)
        return ODE(config=config, force_fn=self.force(params))

    def respond(self, system, inp: Input, y0, params: Sequence[dict], ctx, engine: str, **kw):
        """The recorded pitch (deg) at ``ctx.run.t`` of ``system`` driven by the nominal
        input ``inp`` from ``y0 = (q0, qdot0)``, through the chain's three stages on the
        engine of `solver` (``engine``, and ``coords`` / ``config`` as there)."""
        inp = self.drive(inp, params, ctx)
        solver = self.solver(system, params, engine, **kw)
        pitch = respond(system, inp, ctx.run.t, solver, y0).pitch
        return self.output(jnp.rad2deg(pitch), params, ctx)


def chain(*effects: Effect, active=None, base: Sequence[Effect] = ()) -> Chain:
    """The candidate ``effects`` composed (`Chain`), all active unless ``active`` (one
    entry each), with the ``base`` effects always on."""
    if active is None:
        active = jnp.ones(len(effects))
    return Chain(effects=tuple(effects), active=active, base=tuple(base))
