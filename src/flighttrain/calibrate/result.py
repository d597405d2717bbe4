"""What a calibration says, as typed, frozen records: `Estimate` (one global parameter),
`RunFit` (one run's residual summary and nuisance values), `Convergence`, `DataRef`
(the data set it was fitted to), `Covariance`, and `Calibration`, the content of
``calibration.json`` (`Calibration.to_json`, `Calibration.from_json`). The solver's
state (internal vector, problem, batches) is `flighttrain.calibrate.summary.FitState`,
never serialised."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from .covariance import Identifiability
from .nonlinear import NonlinearCheck
from .params import ParamKey

#: calibration.json's ``stderr_method``
STDERR_METHOD = (
    "Newey-West (HAC) sandwich on the Gauss-Newton Hessian, Bartlett weights, "
    "bandwidth by Andrews' (1991) AR(1) plug-in rule on the residuals' lag-1 "
    "autocorrelation; "
    "stderr_white assumes white noise"
)


@dataclasses.dataclass(frozen=True)
class Estimate:
    """One global parameter's estimate (external units ``unit``): ``stderr`` the HAC
    standard error, ``stderr_white`` the white-noise (Gauss-Newton) one, ``bounds`` the
    recipe's ``(lower, upper)``, ``at_bound`` within 1e-3 of a bound in the logistic
    internal coordinate (not identified), ``fixed`` held by the caller (zero errors;
    not serialised: `from_json` reads False)."""

    value: float
    stderr: float
    stderr_white: float
    unit: str
    bounds: tuple[float, float]
    at_bound: bool
    fixed: bool = False

    @property
    def identified(self) -> bool:
        return not self.at_bound

    def record(self) -> dict[str, Any]:
        """The `FitResult.parameters` entry (``lower``/``upper`` apart, ``fixed``)."""
        return dict(
            value=self.value,
            stderr=self.stderr,
            stderr_white=self.stderr_white,
            lower=self.bounds[0],
            upper=self.bounds[1],
            unit=self.unit,
            at_bound=self.at_bound,
            fixed=self.fixed,
        )

    def to_json(self) -> dict[str, Any]:
        return dict(
            value=self.value,
            stderr=self.stderr,
            stderr_white=self.stderr_white,
            unit=self.unit,
            bounds=list(self.bounds),
            at_bound=self.at_bound,
            identified=self.identified,
        )

    @classmethod
    def from_json(cls, d: dict) -> Estimate:
        lo, hi = d["bounds"]
        return cls(d["value"], d["stderr"], d["stderr_white"], d["unit"], (lo, hi),
                   d["at_bound"])


@dataclasses.dataclass(frozen=True)
class RunFit:
    """One fitted run: its noise rms and residual rms (deg), chi^2 per sample, samples
    fitted, nuisance values (offset deg, motor shifts s, initial amplitudes deg) and the
    residuals' lag-1 autocorrelation."""

    run_id: str
    suspension: str
    rpm: float
    trial: Any
    noise_deg: float
    residual_rms_deg: float
    chi2_per_sample: float
    n_samples: int
    nuisance: dict[str, float]
    lag1_autocorrelation: float

    def to_json(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)} | dict(
            nuisance=dict(self.nuisance)
        )

    @classmethod
    def from_json(cls, d: dict) -> RunFit:
        return cls(**{f.name: d[f.name] for f in dataclasses.fields(cls)})


@dataclasses.dataclass(frozen=True)
class Convergence:
    """How the optimiser ended: ``converged`` (the Gauss-Newton stop rule met),
    ``identified`` (no parameter at a bound), the loss (half the chi^2), the internal
    gradient norm, the final engine and the optimiser's ``iterations`` record (Adam
    steps, Levenberg-Marquardt iterations and loss history, ...)."""

    converged: bool
    identified: bool
    loss: float
    gradient_norm_internal: float
    engine: str
    iterations: dict

    def to_json(self) -> dict[str, Any]:
        fixed = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        del fixed["iterations"]
        return {**fixed, **self.iterations}

    @classmethod
    def from_json(cls, d: dict) -> Convergence:
        names = [f.name for f in dataclasses.fields(cls) if f.name != "iterations"]
        rest = {k: v for k, v in d.items() if k not in names}
        return cls(**{n: d[n] for n in names}, iterations=rest)


@dataclasses.dataclass(frozen=True)
class DataRef:
    """The data set a calibration was fitted to: its folder (absolute), the sha256 of
    the bytes loaded (`flighttrain.imu.Dataset.fingerprint`) and the runs fitted."""

    folder: str
    sha256: str
    n_runs: int

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> DataRef:
        return cls(**d)


@dataclasses.dataclass(frozen=True)
class Covariance:
    """HAC covariance of the global parameters in external units (delta method):
    ``names`` and the matrix as nested tuples (`array` for a NumPy array)."""

    names: tuple[str, ...]
    matrix: tuple[tuple[float, ...], ...]

    @classmethod
    def of(cls, names, matrix: np.ndarray) -> Covariance:
        return cls(tuple(names), tuple(tuple(row) for row in matrix.tolist()))

    @property
    def array(self) -> np.ndarray:
        return np.array(self.matrix, dtype=float).reshape(len(self.names), len(self.names))

    def to_json(self) -> dict[str, Any]:
        return dict(names=list(self.names), matrix=[list(row) for row in self.matrix])

    @classmethod
    def from_json(cls, d: dict) -> Covariance:
        return cls(tuple(d["names"]), tuple(tuple(row) for row in d["matrix"]))


def _frozen_json(x):
    """JSON lists as tuples, recursively (dict fields stay dicts)."""
    if isinstance(x, list):
        return tuple(_frozen_json(v) for v in x)
    if isinstance(x, dict):
        return {k: _frozen_json(v) for k, v in x.items()}
    return x


def _json_lists(x):
    """The inverse of `_frozen_json`: tuples back to lists."""
    if isinstance(x, tuple):
        return [_json_lists(v) for v in x]
    if isinstance(x, dict):
        return {k: _json_lists(v) for k, v in x.items()}
    return x


@dataclasses.dataclass(frozen=True)
class Calibration:
    """A calibration: estimates by `ParamKey` (in the layout's order), their correlation
    and covariance, the run fits, identifiability, convergence, the nonlinear check (or
    None), the recipe, effects and layout it used, the data it was fitted to, messages,
    package versions, wall time and the internal parameter vector. `to_json` is
    ``calibration.json``; `from_json` reads it back."""

    estimates: dict[ParamKey, Estimate]
    correlation: dict[str, dict[str, float]]
    covariance: Covariance
    runs: tuple[RunFit, ...]
    residual_autocorrelation: dict
    identifiability: Identifiability
    convergence: Convergence
    nonlinear_check: NonlinearCheck | None
    recipe: dict
    effects: tuple[str, ...]
    data: DataRef
    messages: tuple[str, ...]
    versions: dict[str, str]
    wall_time_s: float
    internal_theta: tuple[float, ...]
    layout: dict
    stderr_method: str = STDERR_METHOD
    #: keys a later stage adds to calibration.json (the pipeline's ``pp_comparison``),
    #: carried through `from_json` / `to_json` unchanged
    extra: dict = dataclasses.field(default_factory=dict)

    def __getitem__(self, key: ParamKey | str) -> Estimate:
        """The estimate of ``key`` (a `ParamKey` or its name)."""
        if isinstance(key, str):
            key = next((k for k in self.estimates if str(k) == key), None)
        if key not in self.estimates:
            raise KeyError(f"no parameter {key}; have {[str(k) for k in self.estimates]}")
        return self.estimates[key]

    def for_suspension(self, suspension: str) -> dict[str, Estimate]:
        """The estimates acting on ``suspension``'s runs (its own and the shared ones),
        by base name: ``{"rayleigh_k": ..., "torque_factor": ...}``."""
        return {k.base: e for k, e in self.estimates.items() if k.applies_to(suspension)}

    def to_json(self) -> dict[str, Any]:
        """The content of ``calibration.json``."""
        return dict(
            parameters={str(k): e.to_json() for k, e in self.estimates.items()},
            correlation={a: dict(row) for a, row in self.correlation.items()},
            covariance=self.covariance.to_json(),
            stderr_method=self.stderr_method,
            runs=[r.to_json() for r in self.runs],
            residual_autocorrelation=_json_lists(self.residual_autocorrelation),
            identifiability=self.identifiability.to_json(),
            convergence=self.convergence.to_json(),
            nonlinear_check=(
                None if self.nonlinear_check is None
                else dataclasses.asdict(self.nonlinear_check)
            ),
            recipe=_json_lists(self.recipe),
            effects=list(self.effects),
            data=self.data.to_json(),
            messages=list(self.messages),
            versions=dict(self.versions),
            wall_time_s=self.wall_time_s,
            internal_theta=list(self.internal_theta),
            layout=_json_lists(self.layout),
            **self.extra,
        )

    @classmethod
    def from_json(cls, d: dict) -> Calibration:
        """A `Calibration` from the content of ``calibration.json``."""
        layout = d["layout"]
        susps = tuple(layout["nuisance_names"])
        nl = d.get("nonlinear_check")
        return cls(
            estimates={ParamKey.parse(n, susps): Estimate.from_json(p)
                       for n, p in d["parameters"].items()},
            correlation={a: dict(row) for a, row in d["correlation"].items()},
            covariance=Covariance.from_json(d["covariance"]),
            runs=tuple(RunFit.from_json(r) for r in d["runs"]),
            residual_autocorrelation=_frozen_json(d["residual_autocorrelation"]),
            identifiability=Identifiability.from_json(d["identifiability"]),
            convergence=Convergence.from_json(d["convergence"]),
            nonlinear_check=None if nl is None else NonlinearCheck(**nl),
            recipe=_frozen_json(d["recipe"]),
            effects=tuple(d["effects"]),
            data=DataRef.from_json(d["data"]),
            messages=tuple(d["messages"]),
            versions=dict(d["versions"]),
            wall_time_s=d["wall_time_s"],
            internal_theta=tuple(d["internal_theta"]),
            layout=_frozen_json(layout),
            stderr_method=d["stderr_method"],
            extra={k: v for k, v in d.items() if k not in _JSON_KEYS},
        )


_JSON_KEYS = frozenset(
    ("parameters", "correlation", "covariance", "stderr_method", "runs",
     "residual_autocorrelation", "identifiability", "convergence", "nonlinear_check",
     "recipe", "effects", "data", "messages", "versions", "wall_time_s", "internal_theta",
     "layout")
)


def versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {}
    for pkg in ("flighttrain", "jax", "jaxlib", "diffrax", "equinox", "optax", "numpy"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:  # pragma: no cover
            out[pkg] = "unknown"
    return out
