"""Scoring of the registered blind benchmark (issue 13): verdict classes, the detection
limit of each effect, and the per-family summary of `blind_registered.json`.

A row is one diagnosed set: ``dict(set_id, family, part, truth, verdict,
magnitude_noise)`` with ``part`` ``headline`` (magnitude drawn in the physical range)
or ``curve`` (scaled to a detection-curve level), ``verdict`` the diagnosis's name, or
several names joined by ``|`` (a class verdict), ``magnitude_noise`` the effect's
largest change of the noise-free reference record in noise rms (NaN for ``none``).
Pure numpy: no diagnosis runs here (the rules: `experiments/blind/registry.toml`
[scoring]).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

OUTCOMES = ("top1", "class_with_truth", "class_without_truth", "none", "wrong_name", "refused")

#: the verdict of a set whose folder the method refused to load or diagnose (a
#: `FlightTrainError`, e.g. its outlier screen; `experiments.blind_registered.run_one`):
#: the registry's rules did not foresee it, so it is scored on the safe side: never
#: top-1 (nor correct on the detection curve, nor ``none`` below the limit), not a wrong
#: name (nothing was named; on a ``none`` set not a false effect), its own column
REFUSED = "refused"


def outcome(truth: str, verdict: str) -> str:
    """The verdict's class against the truth: one of `OUTCOMES` (on a ``none`` set a
    named verdict is ``wrong_name``, a ``none`` verdict ``top1``; `REFUSED` its own)."""
    if verdict == REFUSED:
        return REFUSED
    names = [v for v in str(verdict).split("|") if v]
    if len(names) > 1:
        return "class_with_truth" if truth in names else "class_without_truth"
    name = names[0] if names else "none"
    if name == truth:
        return "top1"
    return "none" if name == "none" else "wrong_name"


def isotonic(y: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Non-decreasing least-squares fit of ``y`` (pool adjacent violators), weights ``w``."""
    y = np.asarray(y, dtype=float)
    w = np.ones_like(y) if w is None else np.asarray(w, dtype=float)
    vals, wts, sizes = [], [], []
    for yi, wi in zip(y, w):
        vals.append(yi)
        wts.append(wi)
        sizes.append(1)
        while len(vals) > 1 and vals[-2] > vals[-1]:
            v2, w2, s2 = vals.pop(), wts.pop(), sizes.pop()
            vals[-1] = (vals[-1] * wts[-1] + v2 * w2) / (wts[-1] + w2)
            wts[-1] += w2
            sizes[-1] += s2
    return np.repeat(vals, sizes)


@dataclass(frozen=True)
class DetectionLimit:
    """Magnitudes (noise units) of 50 % and 90 % correct verdicts; ``None`` when the
    fit does not reach that level within the tested magnitudes (``above_tested``), or
    a lower bound is all the data give (``below_tested``: already above at the
    smallest magnitude; the value is then the smallest tested)."""

    effect: str
    mag50_noise: float | None
    mag90_noise: float | None
    n_sets: int
    below_tested: bool
    above_tested: bool
    fit_x: tuple = ()
    fit_p: tuple = ()

    def __post_init__(self):
        for v in (self.mag50_noise, self.mag90_noise):
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{self.effect}: a detection magnitude must be positive, got {v}")


def _crossing(x_log: np.ndarray, p: np.ndarray, level: float):
    """First magnitude where the piecewise-linear fit through ``(x_log, p)`` (one point
    per distinct magnitude) reaches ``level``; ``(value, below_tested)``."""
    if p[0] >= level:
        return float(np.exp(x_log[0])), True
    for i in range(1, len(p)):
        if p[i] >= level:
            f = (level - p[i - 1]) / (p[i] - p[i - 1])
            return float(np.exp(x_log[i - 1] + f * (x_log[i] - x_log[i - 1]))), False
    return None, False


def detection_limit(effect: str, magnitudes, correct) -> DetectionLimit:
    """Fit P(correct) against log magnitude monotonically (`isotonic` on the sets
    sorted by magnitude) and read mag50/mag90 off the fit, linear in log magnitude
    between the distinct magnitudes."""
    m = np.asarray(magnitudes, dtype=float)
    c = np.asarray(correct, dtype=float)
    ok = np.isfinite(m) & (m > 0)
    if not ok.any():
        raise ValueError(f"{effect}: no set with a positive finite magnitude")
    x, inv = np.unique(np.log(m[ok]), return_inverse=True)
    n = np.bincount(inv, minlength=x.size).astype(float)
    mean = np.bincount(inv, weights=c[ok], minlength=x.size) / n
    fit = isotonic(mean, n)  # sets at one magnitude pooled first (weights: their count)
    m50, low50 = _crossing(x, fit, 0.5)
    m90, low90 = _crossing(x, fit, 0.9)
    return DetectionLimit(
        effect=effect,
        mag50_noise=m50,
        mag90_noise=m90,
        n_sets=int(ok.sum()),
        below_tested=low50 or low90,
        above_tested=m90 is None,
        fit_x=tuple(float(v) for v in np.exp(x)),
        fit_p=tuple(float(v) for v in fit),
    )


def _rate(flags) -> float | None:
    flags = list(flags)
    return float(np.mean(flags)) if flags else None


def family_summary(rows: list[dict], limits: dict[str, DetectionLimit], effects) -> dict:
    """The issue's per-family block: headline sets only; above/below the limit by the
    effect's mag90 (an effect whose mag90 was not reached has no set above it)."""
    head = [r for r in rows if r["part"] == "headline"]
    eff = [r for r in head if r["truth"] != "none"]
    none = [r for r in head if r["truth"] == "none"]

    def above(r):
        m90 = limits[r["truth"]].mag90_noise if r["truth"] in limits else None
        return m90 is not None and r["magnitude_noise"] >= m90

    hi = [r for r in eff if above(r)]
    lo = [r for r in eff if not above(r)]
    cols = list(effects) + ["none", "class_with_truth", "class_without_truth", REFUSED]
    confusion = {t: dict.fromkeys(cols, 0) for t in list(effects) + ["none"]}
    for r in head:
        o = outcome(r["truth"], r["verdict"])
        col = o if o.startswith("class") else str(r["verdict"])
        confusion[r["truth"]][col] = confusion[r["truth"]].get(col, 0) + 1
    return dict(
        n_sets=len(head),
        n_above_limit=len(hi),
        top1_above_limit=_rate(outcome(r["truth"], r["verdict"]) == "top1" for r in hi),
        wrong_name_above_limit=_rate(outcome(r["truth"], r["verdict"]) == "wrong_name" for r in hi),
        false_effect_rate_none=_rate(r["verdict"] not in ("none", REFUSED) for r in none),
        none_below_limit=_rate(
            outcome(r["truth"], r["verdict"]) not in ("wrong_name", "class_without_truth", REFUSED)
            for r in lo
        ),
        n_refused=sum(r["verdict"] == REFUSED for r in head),
        n_below_limit=len(lo),
        confusion=confusion,
    )


def score(rows: list[dict], effects, families) -> dict:
    """``families`` and ``detection_limits`` blocks of `blind_registered.json`: limits
    from every effect set of both parts and all families pooled."""
    limits = {}
    for e in effects:
        rs = [r for r in rows if r["truth"] == e]
        if rs:
            limits[e] = detection_limit(
                e,
                [r["magnitude_noise"] for r in rs],
                [outcome(e, r["verdict"]) == "top1" for r in rs],
            )
    fams = {
        f: family_summary([r for r in rows if r["family"] == f], limits, effects)
        for f in families
        if any(r["family"] == f for r in rows)
    }
    return dict(
        families=fams,
        detection_limits={
            e: dict(
                mag50_noise=d.mag50_noise,
                mag90_noise=d.mag90_noise,
                n_sets=d.n_sets,
                below_tested=d.below_tested,
                above_tested=d.above_tested,
                fit=dict(magnitude_noise=list(d.fit_x), p_correct=list(d.fit_p)),
            )
            for e, d in limits.items()
        },
    )
