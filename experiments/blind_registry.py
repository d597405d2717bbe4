"""The blind benchmark's pre-registration (`experiments/blind/registry.toml`), loaded
and checked.

    reg = load_registry(Path("experiments/blind/registry.toml"))
    reg.physical["backlash"].lo     # the headline draw's range of the magnitude parameter

Every dataclass checks itself on construction (`__post_init__`, the
`__check_init__` pattern); a bad file raises `RegistryError` whose message names the
file, the table and the field. Nothing here draws or runs anything.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import tomllib

KNOWN_EFFECTS = (
    "backlash",
    "torque_ramp",
    "gradual_stop",
    "coulomb_friction",
    "quadratic_drag",
    "sensor_lowpass",
    "gyro_drift",
    "com_shift",
)
KNOWN_FAMILIES = ("a", "b")
KNOWN_LAYOUTS = ("full", "ci")


class RegistryError(ValueError):
    """A registry file that is missing, unreadable or inconsistent (one line, naming
    the field)."""


def _need(cond: bool, where: str, msg: str) -> None:
    if not cond:
        raise RegistryError(f"{where}: {msg}")


@dataclass(frozen=True)
class Seeds:
    """``registered``: master seed of the registered sets; ``dev_range`` inclusive
    (lo, hi) of the master seeds allowed for development; ``forbidden`` tuned-on seeds."""

    registered: int
    dev_range: tuple[int, int]
    forbidden: tuple[int, ...] = ()

    def __post_init__(self):
        w = "[seeds]"
        _need(
            isinstance(self.registered, int) and self.registered > 0,
            w,
            "registered must be a positive integer",
        )
        lo, hi = self.dev_range
        _need(
            0 < lo <= hi, w, f"dev_range {list(self.dev_range)} must be [lo, hi] with 0 < lo <= hi"
        )
        _need(
            not lo <= self.registered <= hi,
            w,
            f"registered seed {self.registered} lies in the dev_range",
        )
        _need(
            self.registered not in self.forbidden,
            w,
            f"registered seed {self.registered} is forbidden (tuned on)",
        )
        bad = [s for s in self.forbidden if lo <= s <= hi]
        _need(not bad, w, f"dev_range holds forbidden seed(s) {bad}")

    def check_dev(self, seed: int) -> None:
        """Raise unless ``seed`` is a dev seed."""
        lo, hi = self.dev_range
        _need(lo <= seed <= hi, "[seeds]", f"--dev seed {seed} is outside dev_range [{lo}, {hi}]")


@dataclass(frozen=True)
class SetPlan:
    families: tuple[str, ...]
    effects: tuple[str, ...]
    per_effect: int
    n_none: int

    def __post_init__(self):
        w = "[sets]"
        for f in self.families:
            _need(
                f in KNOWN_FAMILIES, w, f"family {f!r} unknown (known: {', '.join(KNOWN_FAMILIES)})"
            )
        _need(
            len(set(self.families)) == len(self.families) > 0,
            w,
            "families must be distinct, at least one",
        )
        for e in self.effects:
            _need(
                e in KNOWN_EFFECTS, w, f"effect {e!r} unknown (known: {', '.join(KNOWN_EFFECTS)})"
            )
        _need(
            len(set(self.effects)) == len(self.effects) > 0,
            w,
            "effects must be distinct, at least one",
        )
        _need(self.per_effect >= 1 and self.n_none >= 1, w, "per_effect and n_none must be >= 1")

    @property
    def n_per_family(self) -> int:
        return len(self.effects) * self.per_effect + self.n_none


@dataclass(frozen=True)
class DetectionCurve:
    levels_noise: tuple[float, ...]
    per_level: int
    scale_tolerance: float
    sizing: str = "secant"  # "secant" (v1-v3) or "bracket" (blind_registered.bracket_to_level)
    co_scaled: dict = field(default_factory=dict)  # effect -> parameters scaled with its param

    def __post_init__(self):
        w = "[detection_curve]"
        _need(self.sizing in ("secant", "bracket"), w, f"sizing {self.sizing!r}: secant or bracket")
        for e, names in self.co_scaled.items():
            _need(e in KNOWN_EFFECTS, w, f"co_scaled: unknown effect {e!r}")
            _need(all(isinstance(n, str) and n for n in names), w, f"co_scaled.{e}: names")
        lv = self.levels_noise
        _need(len(lv) >= 5, w, f"levels_noise needs at least 5 magnitudes (has {len(lv)})")
        _need(
            all(v > 0 for v in lv) and list(lv) == sorted(set(lv)),
            w,
            "levels_noise must be positive and increasing",
        )
        _need(self.per_level >= 1, w, "per_level must be >= 1")
        _need(0 < self.scale_tolerance < 1, w, "scale_tolerance must lie in (0, 1)")


@dataclass(frozen=True)
class PhysicalRange:
    """The physically plausible range ``[lo, hi]`` of one effect's magnitude parameter
    ``param`` (its generator unit); ``inverse``: a smaller value is the larger effect."""

    effect: str
    param: str
    lo: float
    hi: float
    log: bool
    reason: str
    inverse: bool = False

    def __post_init__(self):
        w = f"[physical.{self.effect}]"
        _need(self.effect in KNOWN_EFFECTS, w, "unknown effect")
        _need(bool(self.param), w, "param is empty")
        _need(
            math.isfinite(self.lo) and math.isfinite(self.hi) and 0 < self.lo < self.hi,
            w,
            f"need 0 < lo < hi (lo {self.lo}, hi {self.hi})",
        )
        _need(len(self.reason.strip()) >= 20, w, "reason must say where the range comes from")

    def contains(self, value: float) -> bool:
        return self.lo <= abs(value) <= self.hi


@dataclass(frozen=True)
class Registry:
    path: str
    version: int
    layout: str
    noise_reference: str
    seeds: Seeds
    sets: SetPlan
    curve: DetectionCurve
    method: dict
    motor_time_error_s: tuple[float, ...]
    scoring: dict
    physical: dict = field(default_factory=dict)
    #: a supplement's plan: ``(effect, level, family, n)`` curve cells (empty: the full plan)
    cells: tuple = ()
    #: a supplement's base registration (the registry file whose run it completes)
    supplements: str | None = None

    def __post_init__(self):
        _need(
            self.layout in KNOWN_LAYOUTS,
            "layout",
            f"{self.layout!r} unknown (known: {', '.join(KNOWN_LAYOUTS)})",
        )
        _need(
            self.noise_reference in ("single", "quad"), "noise_reference", "must be single or quad"
        )
        missing = [e for e in self.sets.effects if e not in self.physical]
        _need(not missing, "[physical]", f"no range for {', '.join(missing)}")
        _need(
            len(self.motor_time_error_s) >= 2 and all(0 < v <= 2 for v in self.motor_time_error_s),
            "[generator.motor_time_error_s]",
            "values: at least two half-widths in (0, 2] s",
        )
        _need(float(self.scoring.get("z_crit", 0)) > 0, "[scoring]", "z_crit must be > 0")
        for eff, lvl, fam, n in self.cells:
            _need(eff in self.sets.effects, "[supplement] cells", f"effect {eff!r} not in [sets]")
            _need(lvl in self.curve.levels_noise, "[supplement] cells", f"level {lvl} not a level")
            _need(fam in self.sets.families, "[supplement] cells", f"family {fam!r} unknown")
            _need(isinstance(n, int) and n >= 1, "[supplement] cells", f"count {n!r} must be >= 1")
        _need(bool(self.cells) == bool(self.supplements), "[supplement]",
              "cells and supplements go together")
        for key in (
            "top1_above_limit",
            "wrong_name_above_limit_max",
            "false_effect_rate_none_max",
            "none_below_limit",
        ):
            v = self.scoring.get("targets", {}).get(key)
            _need(
                isinstance(v, (int, float)) and 0 <= v <= 1,
                "[scoring] targets",
                f"{key} must be in [0, 1]",
            )


def _get(table: dict, key: str, where: str, kind):
    _need(key in table, where, f"missing {key!r}")
    v = table[key]
    ok = isinstance(v, kind) and not (kind in (int, float) and isinstance(v, bool))
    _need(ok, where, f"{key!r} must be {getattr(kind, '__name__', kind)}, got {v!r}")
    return v


def _physical(effect: str, t: dict) -> PhysicalRange:
    w = f"[physical.{effect}]"
    return PhysicalRange(
        effect=effect,
        param=_get(t, "param", w, str),
        lo=float(_get(t, "lo", w, (int, float))),
        hi=float(_get(t, "hi", w, (int, float))),
        log=bool(_get(t, "log", w, bool)),
        reason=_get(t, "reason", w, str),
        inverse=bool(t.get("inverse", False)),
    )


def parse_registry(doc: dict, path: str = "<registry>") -> Registry:
    """A `Registry` from the parsed TOML ``doc`` (errors prefixed with ``path``)."""
    try:
        s, st, dc = doc.get("seeds", {}), doc.get("sets", {}), doc.get("detection_curve", {})
        mte = doc.get("generator", {}).get("motor_time_error_s", {})
        return Registry(
            path=path,
            version=_get(doc, "version", "top level", int),
            layout=_get(doc, "layout", "top level", str),
            noise_reference=_get(doc, "noise_reference", "top level", str),
            seeds=Seeds(
                registered=_get(s, "registered", "[seeds]", int),
                dev_range=tuple(_get(s, "dev_range", "[seeds]", list)),
                forbidden=tuple(s.get("forbidden", [])),
            ),
            sets=SetPlan(
                families=tuple(_get(st, "families", "[sets]", list)),
                effects=tuple(_get(st, "effects", "[sets]", list)),
                per_effect=_get(st, "per_effect", "[sets]", int),
                n_none=_get(st, "n_none", "[sets]", int),
            ),
            curve=DetectionCurve(
                levels_noise=tuple(
                    float(v) for v in _get(dc, "levels_noise", "[detection_curve]", list)
                ),
                per_level=_get(dc, "per_level", "[detection_curve]", int),
                scale_tolerance=float(
                    _get(dc, "scale_tolerance", "[detection_curve]", (int, float))
                ),
                sizing=str(dc.get("sizing", "secant")),
                co_scaled={e: tuple(v) for e, v in dc.get("co_scaled", {}).items()},
            ),
            method=dict(_get(doc, "method", "top level", dict)),
            motor_time_error_s=tuple(
                float(v) for v in _get(mte, "values", "[generator.motor_time_error_s]", list)
            ),
            scoring=dict(_get(doc, "scoring", "top level", dict)),
            physical={
                e: _physical(e, t) for e, t in _get(doc, "physical", "top level", dict).items()
            },
            cells=tuple(
                (str(c[0]), float(c[1]), str(c[2]), c[3])
                for c in doc.get("supplement", {}).get("cells", [])
            ),
            supplements=doc.get("supplement", {}).get("supplements"),
        )
    except RegistryError as err:
        raise RegistryError(f"{path}: {err}") from None
    except (TypeError, ValueError) as err:
        raise RegistryError(f"{path}: {err}") from None


def load_registry(path: Path) -> Registry:
    """Read and check a registry file; `RegistryError` (one line) on any problem."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RegistryError(f"{path}: no such registry file") from None
    except tomllib.TOMLDecodeError as err:
        raise RegistryError(f"{path}: not valid TOML ({err})") from None
    return parse_registry(doc, str(path))
