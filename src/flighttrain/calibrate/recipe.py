"""What a fit fits: the `Recipe` (parameter sharing, starts and bounds, nuisance,
solver, optimiser), its TOML form (`load_recipe`) and the motor-time shift prior."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

from ..errors import FlightTrainError
from .params import ParamSpec


@dataclasses.dataclass(frozen=True)
class Recipe:
    """What a fit fits: parameter sharing, starts and bounds, nuisance, solver, optimiser."""

    name: str
    share: dict[str, str]  # rayleigh_k / torque_factor -> "shared" | "per_suspension"
    specs: dict[str, ParamSpec]  # base specs by physical name
    engine: str = "diffrax"
    offset: bool = True
    initial_state: str = "pitch_modes"  # "pitch_modes" | "dominant" | "none"
    motor_shift: tuple[str, ...] = ("on", "off")
    shift_bound_s: float = 0.5
    shift_sd_s: float | None = None  # prior sd of a shift; None: half the bound
    noise_guard_s: float = 0.5
    rtol: float = 1e-8
    atol: float = 1e-10
    adam_steps: int = 150
    lm_maxiter: int = 20
    tol: float = 1e-10
    source: str = "<default>"

    def __post_init__(self):
        """The recipe's choices are among the known ones (`load_recipe` says which file
        and key first; this catches recipes made in code)."""
        bad = [n for n, how in self.share.items() if how not in ("shared", "per_suspension")]
        if bad:
            raise ValueError(f"share: 'shared' or 'per_suspension' for {bad}")
        if self.engine not in ("diffrax", "linear"):
            raise ValueError(f"engine: 'diffrax' or 'linear', got {self.engine!r}")
        if self.initial_state not in ("pitch_modes", "dominant", "none"):
            raise ValueError(
                f"initial_state: pitch_modes, dominant or none, got {self.initial_state!r}"
            )
        if not set(self.motor_shift) <= {"on", "off"}:
            raise ValueError(f"motor_shift: a subset of ('on', 'off'), got {self.motor_shift!r}")

    def __hash__(self):  # static under jit: hash by value (dict fields by their items)
        return hash(
            (
                self.name,
                tuple(sorted(self.share.items())),
                tuple(sorted(self.specs.items())),
                self.engine,
                self.offset,
                self.initial_state,
                self.motor_shift,
                self.shift_bound_s,
                self.shift_sd_s,
                self.rtol,
                self.atol,
            )
        )


DEFAULT_SPECS = {
    "rayleigh_k": ParamSpec("rayleigh_k", 9.0, 0.01, 1000.0, "log", "N m s"),
    "torque_factor": ParamSpec("torque_factor", 1.0, 0.005, 20.0, "log", ""),
}


def default_recipe(**changes) -> Recipe:
    base = Recipe(
        name="per_suspension",
        share={"rayleigh_k": "per_suspension", "torque_factor": "per_suspension"},
        specs=dict(DEFAULT_SPECS),
    )
    return dataclasses.replace(base, **changes)


def _optional_positive(table: dict, key: str, path) -> float | None:
    if key not in table:
        return None
    v = table[key]
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not v > 0:
        raise FlightTrainError(f"{path}: nuisance.{key}: a positive number of seconds, got {v!r}")
    return float(v)


def load_recipe(path: str | Path) -> Recipe:
    """Read a fit recipe TOML (see ``fitting/*.toml``)."""
    path = Path(path)
    try:
        desc = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise FlightTrainError(f"{path}: cannot read recipe ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise FlightTrainError(f"{path}: not valid TOML ({exc})") from None
    share, specs = {}, {}
    params = desc.get("parameters", {})
    for name, base in DEFAULT_SPECS.items():
        p = params.get(name, {})
        how = p.get("share", "per_suspension")
        if how not in ("shared", "per_suspension"):
            raise FlightTrainError(
                f"{path}: parameters.{name}.share: use 'shared' or 'per_suspension'"
            )
        share[name] = how
        lo, hi = p.get("bounds", [base.lower, base.upper])
        start = float(p.get("start", base.start))
        if not (0 < lo < start < hi):
            raise FlightTrainError(
                f"{path}: parameters.{name}: need 0 < lower < start < upper, "
                f"got {lo}, {start}, {hi}"
            )
        specs[name] = dataclasses.replace(base, start=start, lower=float(lo), upper=float(hi))
    unknown = set(params) - set(DEFAULT_SPECS)
    if unknown:
        raise FlightTrainError(
            f"{path}: parameters: unknown {sorted(unknown)}; known {list(DEFAULT_SPECS)}"
        )
    nuis = desc.get("nuisance", {})
    solver = desc.get("solver", {})
    opt = desc.get("optimizer", {})
    engine = desc.get("engine", "diffrax")
    if engine not in ("diffrax", "linear"):
        raise FlightTrainError(f"{path}: engine: use 'diffrax' or 'linear', got {engine!r}")
    init = nuis.get("initial_state", "pitch_modes")
    if init not in ("pitch_modes", "dominant", "none"):
        raise FlightTrainError(f"{path}: nuisance.initial_state: use pitch_modes, dominant or none")
    shifts = tuple(nuis.get("motor_shift", ["on", "off"]))
    if not set(shifts) <= {"on", "off"}:
        raise FlightTrainError(f"{path}: nuisance.motor_shift: a subset of ['on', 'off']")
    return Recipe(
        name=str(desc.get("name", path.stem)),
        share=share,
        specs=specs,
        engine=engine,
        offset=bool(nuis.get("offset", True)),
        initial_state=init,
        motor_shift=shifts,
        shift_bound_s=float(nuis.get("shift_bound_s", 0.5)),
        shift_sd_s=_optional_positive(nuis, "shift_sd_s", path),
        noise_guard_s=float(desc.get("noise", {}).get("guard_s", 0.5)),
        rtol=float(solver.get("rtol", 1e-8)),
        atol=float(solver.get("atol", 1e-10)),
        adam_steps=int(opt.get("adam_steps", 150)),
        lm_maxiter=int(opt.get("lm_maxiter", 20)),
        tol=float(opt.get("tol", 1e-10)),
        source=str(path),
    )


def shift_sd(recipe: Recipe) -> float:
    """Prior sd (s) of a motor-time shift: ``shift_sd_s``, or half the bound."""
    return recipe.shift_sd_s if recipe.shift_sd_s is not None else recipe.shift_bound_s / 2


def shift_prior_scale(recipe: Recipe) -> float:
    """``bound / sd`` of the motor-time shift prior (2 when sd is half the bound)."""
    return float(recipe.shift_bound_s / shift_sd(recipe))
