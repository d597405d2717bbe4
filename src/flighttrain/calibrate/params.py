"""The fitted parameters: `ParamKey` (a global parameter's name: its base and the
suspension it belongs to, if any), `ParamSpec` (start, bounds, transform of one global
parameter) and `Layout`, the map of the flat internal parameter vector onto names
(global parameters, then each run's nuisance block)."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from ..constants import SUSPENSIONS

if TYPE_CHECKING:  # annotations only: recipe and batch import this module
    from .batch import Batch
    from .recipe import Recipe


@dataclasses.dataclass(frozen=True)
class ParamKey:
    """A global parameter's name: ``base`` (``rayleigh_k``, ``torque_factor``, an effect's
    parameter) and the ``suspension`` it belongs to, ``None`` when shared (or when the fit
    has one suspension). ``str()`` is its name in the layout and in calibration.json:
    ``rayleigh_k_quad``, ``rayleigh_k``."""

    base: str
    suspension: str | None = None

    def __post_init__(self):
        if self.suspension is not None and self.suspension not in SUSPENSIONS:
            raise ValueError(f"suspension: one of {SUSPENSIONS} or None, got {self.suspension!r}")

    def __str__(self) -> str:
        return self.base if self.suspension is None else f"{self.base}_{self.suspension}"

    @classmethod
    def parse(cls, name: str, suspensions: tuple[str, ...] = SUSPENSIONS) -> ParamKey:
        """The key whose `str` is ``name``: a ``_quad``/``_single`` suffix (of those in
        ``suspensions``) is the suspension."""
        for s in suspensions:
            if name.endswith(f"_{s}"):
                return cls(name[: -len(s) - 1], s)
        return cls(name)

    def applies_to(self, suspension: str) -> bool:
        """Whether the parameter acts on runs of ``suspension`` (its own, or shared)."""
        return self.suspension in (None, suspension)


def _sigmoid(u: np.ndarray) -> np.ndarray:
    """The logistic function in NumPy, without overflow for large ``|u|``."""
    e = np.exp(-np.abs(u))
    return np.where(u >= 0, 1.0 / (1.0 + e), e / (1.0 + e))


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """A fitted global parameter: start value, bounds, transform (``log`` or ``linear``)."""

    name: str
    start: float
    lower: float
    upper: float
    transform: str = "log"
    unit: str = ""

    def to_internal(self, x):
        if self.transform == "log":
            lo, hi, v = np.log(self.lower), np.log(self.upper), np.log(x)
        else:
            lo, hi, v = self.lower, self.upper, x
        frac = np.clip((v - lo) / (hi - lo), 1e-9, 1 - 1e-9)
        return float(np.log(frac) - np.log1p(-frac))

    def to_external(self, u):
        """The external value of internal ``u``: a JAX array (traced) for a JAX input,
        a NumPy float for a NumPy or Python number (no dispatch, no wait on JAX's queue:
        the diagnosis converts parameters thousands of times)."""
        xp = jnp if isinstance(u, jax.Array) else np
        frac = jax.nn.sigmoid(u) if xp is jnp else _sigmoid(np.asarray(u, float))
        if self.transform == "log":
            lo, hi = np.log(self.lower), np.log(self.upper)
            return xp.exp(lo + (hi - lo) * frac)
        return self.lower + (self.upper - self.lower) * frac

    def d_external(self, u):
        """d(external)/d(internal) at internal ``u``, for the delta method: the chain rule
        of `to_external` in NumPy (the logistic's slope ``s (1 - s)``; no JAX dispatch:
        the diagnosis asks for it for every scored fit's globals)."""
        frac = _sigmoid(np.asarray(u, float))
        slope = frac * (1.0 - frac)
        if self.transform == "log":
            lo, hi = np.log(self.lower), np.log(self.upper)
            return np.exp(lo + (hi - lo) * frac) * (hi - lo) * slope
        return (self.upper - self.lower) * slope

    def external_stderr(self, u, var_internal: float) -> float:
        """Standard error in external units at internal ``u`` from an internal variance
        (delta method): ``|d external / d internal| sqrt(max(var, 0))`` (NumPy's maximum:
        a NaN variance stays NaN, -0.0 becomes 0.0)."""
        return abs(float(self.d_external(u))) * float(np.sqrt(np.maximum(var_internal, 0.0)))

    def at_bound(self, u, tol: float = 1e-3) -> bool:
        """Whether internal ``u`` is within ``tol`` of a bound in the logistic coordinate
        (the fraction of the way from lower to upper): not identified there."""
        frac = float(jax.nn.sigmoid(u))
        return bool(frac < tol or frac > 1 - tol)


@dataclasses.dataclass(frozen=True)
class Layout:
    """How the flat internal parameter vector maps onto names.

    Global parameters first (physical, then effect parameters), then per-run nuisance
    blocks, one per run of each batch in order.
    """

    global_specs: tuple[ParamSpec, ...]
    global_names: tuple[str, ...]  # str(key) of each global_keys entry
    global_keys: tuple[ParamKey, ...]
    nuisance_names: dict[str, tuple[str, ...]]  # per suspension
    n_runs: dict[str, int]
    suspensions: tuple[str, ...]

    def __hash__(self):  # static under jit: hash by value
        return hash(
            (
                self.global_specs,
                tuple(sorted(self.nuisance_names.items())),
                tuple(sorted(self.n_runs.items())),
                self.suspensions,
            )
        )

    @property
    def n_global(self) -> int:
        return len(self.global_specs)

    def n_nuisance(self, susp: str) -> int:
        return len(self.nuisance_names[susp])

    def slices(self) -> dict[str, slice]:
        out, i = {}, self.n_global
        for s in self.suspensions:
            size = self.n_runs[s] * self.n_nuisance(s)
            out[s] = slice(i, i + size)
            i += size
        return out

    @property
    def size(self) -> int:
        return self.n_global + sum(self.n_runs[s] * self.n_nuisance(s) for s in self.suspensions)

    @property
    def shift_indices(self) -> tuple[int, ...]:
        """Positions of every run's motor-time shift parameters in theta."""
        out, i = [], self.n_global
        for s in self.suspensions:
            names = self.nuisance_names[s]
            for _ in range(self.n_runs[s]):
                out += [i + j for j, n in enumerate(names) if n.startswith("shift_")]
                i += len(names)
        return tuple(out)

    def split(self, theta):
        g = theta[: self.n_global]
        sl = self.slices()
        return g, {
            s: theta[sl[s]].reshape(self.n_runs[s], self.n_nuisance(s)) for s in self.suspensions
        }

    def physical_key(self, base: str, susp: str) -> ParamKey:
        """The global parameter that plays ``base`` for suspension ``susp``."""
        per = ParamKey(base, susp)
        return per if per in self.global_keys else ParamKey(base)

    def physical_name(self, name: str, susp: str) -> str:
        """The name of the global parameter that plays ``name`` for suspension ``susp``."""
        return str(self.physical_key(name, susp))


def make_layout(
    recipe: Recipe, batches: dict[str, Batch], effects=(), n_init: dict[str, int] | None = None
):
    """The layout of a fit of ``batches`` (suspension -> `Batch`) under ``recipe`` with
    ``effects``; ``n_init``: initial-oscillation modes per suspension."""
    susps = tuple(s for s in SUSPENSIONS if s in batches)
    keyed: list[tuple[ParamKey, ParamSpec]] = []

    def add(spec: ParamSpec, shared: bool):
        if shared or len(susps) == 1:
            keyed.append((ParamKey(spec.name), spec))
        else:
            for s in susps:
                key = ParamKey(spec.name, s)
                keyed.append((key, dataclasses.replace(spec, name=str(key))))

    for name in ("rayleigh_k", "torque_factor"):
        add(recipe.specs[name], recipe.share[name] == "shared")
    for eff in effects:
        for spec in eff.param_specs():
            add(spec, eff.shared)
    nuis = {}
    for s in susps:
        names = []
        if recipe.offset:
            names.append("offset_deg")
        if "on" in recipe.motor_shift:
            names.append("shift_on_s")
        if "off" in recipe.motor_shift:
            names.append("shift_off_s")
        for j in range((n_init or {}).get(s, 0)):
            names += [f"init_cos{j}_deg", f"init_sin{j}_deg"]
        for eff in effects:
            names += [n for n in eff.run_param_names() if n not in names]
        nuis[s] = tuple(names)
    return Layout(
        global_specs=tuple(spec for _, spec in keyed),
        global_names=tuple(spec.name for _, spec in keyed),
        global_keys=tuple(key for key, _ in keyed),
        nuisance_names=nuis,
        n_runs={s: batches[s].n_runs for s in susps},
        suspensions=susps,
    )
