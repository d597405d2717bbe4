"""The propagated SPB2 prediction as typed, frozen results (`flighttrain.uncertainty.propagate`).

- `Quantiles`: median, central 90% and mean of a set of draws (`quantiles`).
- `DrawSummary`: the quantiles of every metric of a set of draws and the exceedance
  probabilities of the 0.1 deg requirement (`flighttrain.uncertainty.summarise_draws`).
- `TorqueVariantSummary`: the P-P metrics carried to another torque factor.
- `RuleSummary`: one scenario under one transfer rule: its `DrawSummary`, SPB2's k, the
  torque factor and the torque variants.
- `Prediction`: every scenario and rule of one calibration, with the raw draws and the
  nonlinear checks; ``to_json`` is report.json's ``spb2`` of a calibration source.
- `VariantSummary`: one scenario under a structural variant (`flighttrain.uncertainty.structural`).

Each ``to_json`` gives report.json's form: quantiles cut to median/lo90/hi90 and, where
there are exceedance probabilities (keys named for the 0.1 deg threshold, ``*_0p1deg``,
kept for compatibility), the threshold itself as ``threshold_deg``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from .constants import THRESHOLD_DEG
from .errors import FlightTrainError

LEVEL = 0.90

#: the metrics that are proportional to the torque (the linear response): they carry
#: over to another torque factor by scaling
PP_KEYS = ("start_pp_deg", "stop_pp_deg", "stop_pp_envelope_deg", "max_abs_pitch_deg",
           "max_abs_pitch_envelope_deg")


def quantiles(x, level: float = LEVEL) -> dict[str, float]:
    """``{"median", "lo90", "hi90", "mean"}`` of samples ``x`` (central interval)."""
    x = np.asarray(x, dtype=float)
    a = (1 - level) / 2
    lo, med, hi = np.quantile(x, [a, 0.5, 1 - a])
    return dict(median=float(med), lo90=float(lo), hi90=float(hi), mean=float(np.mean(x)))


def _exceed(x, threshold_deg: float) -> float:
    """The fraction of the draws ``x`` (deg) above ``threshold_deg``."""
    return float(np.mean(np.asarray(x) > threshold_deg))


@dataclasses.dataclass(frozen=True)
class Quantiles:
    """Median, central interval ``[lo90, hi90]`` and mean of a set of draws (the metric's
    unit)."""

    median: float
    lo90: float
    hi90: float
    mean: float

    @classmethod
    def of(cls, x, level: float = LEVEL) -> Quantiles:
        """The quantiles of samples ``x`` (`quantiles`)."""
        return cls(**quantiles(x, level))

    def to_json(self) -> dict[str, float]:
        """report.json's form: median, lo90, hi90."""
        return dict(median=self.median, lo90=self.lo90, hi90=self.hi90)


@dataclasses.dataclass(frozen=True)
class DrawSummary:
    """The quantiles of each metric of a set of draws (`metrics`, by the names of
    `flighttrain.sweep.response_metrics`) and the exceedance probabilities:
    ``p_exceed_0p1deg`` = P(max |pitch| > threshold), ``p_pp_exceed_0p1deg`` =
    P(max(start, stop P-P) > threshold) (the stricter reading of the requirement) and,
    with the stop-phase envelopes, ``p_pp_envelope_exceed_0p1deg`` (start P-P or the
    stop envelope) and ``p_exceed_0p1deg_envelope`` (the max |pitch| envelope)."""

    metrics: Mapping[str, Quantiles]
    p_exceed_0p1deg: float
    p_pp_exceed_0p1deg: float
    n_draws: int
    p_pp_envelope_exceed_0p1deg: float | None = None
    p_exceed_0p1deg_envelope: float | None = None
    threshold_deg: float = THRESHOLD_DEG

    @classmethod
    def of(cls, metrics: Mapping[str, np.ndarray], threshold_deg: float = THRESHOLD_DEG,
           level: float = LEVEL) -> DrawSummary:
        """The summary of ``metrics``, one row per draw."""
        pp = np.maximum(metrics["start_pp_deg"], metrics["stop_pp_deg"])
        envelope = {}
        if "stop_pp_envelope_deg" in metrics:
            env = np.maximum(metrics["start_pp_deg"], metrics["stop_pp_envelope_deg"])
            envelope = dict(
                p_pp_envelope_exceed_0p1deg=_exceed(env, threshold_deg),
                p_exceed_0p1deg_envelope=_exceed(metrics["max_abs_pitch_envelope_deg"],
                                                 threshold_deg),
            )
        return cls(
            metrics={k: Quantiles.of(v, level) for k, v in metrics.items()},
            p_exceed_0p1deg=_exceed(metrics["max_abs_pitch_deg"], threshold_deg),
            p_pp_exceed_0p1deg=_exceed(pp, threshold_deg),
            n_draws=int(len(pp)),
            threshold_deg=float(threshold_deg),
            **envelope,
        )

    def metric(self, name: str) -> Quantiles:
        """The quantiles of metric ``name``."""
        if name not in self.metrics:
            raise FlightTrainError(f"no metric {name!r}; there are {sorted(self.metrics)}")
        return self.metrics[name]

    def _probabilities(self) -> dict:
        out = dict(p_exceed_0p1deg=self.p_exceed_0p1deg,
                   p_pp_exceed_0p1deg=self.p_pp_exceed_0p1deg)
        if self.p_pp_envelope_exceed_0p1deg is not None:
            out.update(p_pp_envelope_exceed_0p1deg=self.p_pp_envelope_exceed_0p1deg,
                       p_exceed_0p1deg_envelope=self.p_exceed_0p1deg_envelope)
        out["n_draws"] = self.n_draws
        return out

    def as_dict(self) -> dict:
        """Every field as a plain dict, the quantiles in full (with the mean), without
        ``threshold_deg``."""
        return {**{k: dataclasses.asdict(q) for k, q in self.metrics.items()},
                **self._probabilities()}

    def to_json(self) -> dict:
        """report.json's form (quantiles cut, ``threshold_deg`` added)."""
        return {**{k: q.to_json() for k, q in self.metrics.items()}, **self._probabilities(),
                "threshold_deg": self.threshold_deg}


@dataclasses.dataclass(frozen=True)
class TorqueVariantSummary:
    """The P-P metrics (`PP_KEYS`, those there are) carried to another torque factor by
    proportionality (exact for the linear response), ``worst_pp_deg`` = max(start P-P,
    stop envelope), its exceedance probability and the margin ``threshold /
    hi90(worst_pp_deg)``, and the variant's torque factor."""

    metrics: Mapping[str, Quantiles]
    worst_pp_deg: Quantiles
    p_pp_envelope_exceed_0p1deg: float
    margin_factor: float
    torque_factor: Quantiles
    threshold_deg: float = THRESHOLD_DEG

    @classmethod
    def of(cls, metrics: Mapping[str, np.ndarray], f_draws: np.ndarray, f_variant,
           threshold_deg: float = THRESHOLD_DEG) -> TorqueVariantSummary:
        """The P-P metrics of ``metrics`` (computed at torque factors ``f_draws``) carried
        to torque factors ``f_variant`` (same length, or a scalar)."""
        f_v = np.broadcast_to(np.asarray(f_variant, float), np.shape(f_draws))
        scale = f_v / f_draws
        worst = np.maximum(metrics["start_pp_deg"], metrics["stop_pp_envelope_deg"]) * scale
        worst_q = Quantiles.of(worst)
        return cls(
            metrics={k: Quantiles.of(np.asarray(metrics[k]) * scale)
                     for k in PP_KEYS if k in metrics},
            worst_pp_deg=worst_q,
            p_pp_envelope_exceed_0p1deg=_exceed(worst, threshold_deg),
            margin_factor=float(threshold_deg / worst_q.hi90),
            torque_factor=Quantiles.of(f_v),
            threshold_deg=float(threshold_deg),
        )

    def to_json(self) -> dict:
        """report.json's form (quantiles cut, ``threshold_deg`` added)."""
        return {
            **{k: q.to_json() for k, q in self.metrics.items()},
            "worst_pp_deg": self.worst_pp_deg.to_json(),
            "p_pp_envelope_exceed_0p1deg": self.p_pp_envelope_exceed_0p1deg,
            "margin_factor": self.margin_factor,
            "torque_factor": self.torque_factor.to_json(),
            "threshold_deg": self.threshold_deg,
        }


@dataclasses.dataclass(frozen=True)
class RuleSummary:
    """One scenario's prediction under one transfer rule: the summary of its draws,
    SPB2's Rayleigh k under the rule (N m s), the torque factor and, with the stop-phase
    envelopes, the torque variants by name (empty without)."""

    draws: DrawSummary
    rayleigh_k: Quantiles
    torque_factor: Quantiles
    torque_variants: Mapping[str, TorqueVariantSummary] = dataclasses.field(
        default_factory=dict)

    @property
    def k_spb2(self) -> Quantiles:
        """SPB2's Rayleigh k (report.json's second name for `rayleigh_k`)."""
        return self.rayleigh_k

    def metric(self, name: str) -> Quantiles:
        """The quantiles of metric ``name`` (`DrawSummary.metric`)."""
        return self.draws.metric(name)

    def to_json(self) -> dict:
        """report.json's form of one rule of ``spb2``."""
        more = {}
        if self.torque_variants:
            more["torque_variants"] = {n: v.to_json() for n, v in self.torque_variants.items()}
        return _draws_json(self.draws, rayleigh_k=self.rayleigh_k.to_json(),
                           k_spb2=self.k_spb2.to_json(),
                           torque_factor=self.torque_factor.to_json(), **more)


@dataclasses.dataclass(frozen=True)
class VariantSummary:
    """One scenario's prediction under a structural variant (`flighttrain.uncertainty.Variant`):
    the summary of its draws, SPB2's Rayleigh k (N m s), the torque factor, and the
    variant's transfer rule, equations of motion (``mode``), suspension and calibration
    source."""

    draws: DrawSummary
    rayleigh_k: Quantiles
    torque_factor: Quantiles
    rule: str
    mode: str
    suspension: str
    source: str

    def metric(self, name: str) -> Quantiles:
        """The quantiles of metric ``name`` (`DrawSummary.metric`)."""
        return self.draws.metric(name)

    def to_json(self) -> dict:
        """report.json's form of one variant of ``structural``."""
        return _draws_json(self.draws, rayleigh_k=self.rayleigh_k.to_json(),
                           torque_factor=self.torque_factor.to_json(), rule=self.rule,
                           mode=self.mode, suspension=self.suspension, source=self.source)


def _draws_json(draws: DrawSummary, **fields) -> dict:
    """``draws.to_json()`` with ``fields`` after it and ``threshold_deg`` last."""
    out = draws.to_json()
    threshold = out.pop("threshold_deg")
    out.update(fields)
    out["threshold_deg"] = threshold
    return out


@dataclasses.dataclass(frozen=True)
class Prediction:
    """The propagation of one calibration: per scenario and rule the summary
    (`summary_for`) and the raw metrics of the draws (`draws_for`), the rig's draws of k
    (``k_rig``, N m s) and of the torque factor, the nonlinear checks per scenario
    (`flighttrain.uncertainty.nonlinear_check`'s records, with the rules sampled; empty
    without the check) and the wall time."""

    summary: Mapping[str, Mapping[str, RuleSummary]]
    draws: Mapping[str, Mapping[str, Mapping[str, np.ndarray]]]
    k_rig: np.ndarray
    torque_factor: np.ndarray
    checks: Mapping[str, dict]
    wall_s: float

    @property
    def scenarios(self) -> list[str]:
        """The scenarios' names, in the order propagated."""
        return list(self.summary)

    def summary_for(self, scenario: str, rule: str) -> RuleSummary:
        """The summary of ``scenario`` under ``rule``."""
        self._check(scenario, rule)
        return self.summary[scenario][rule]

    def draws_for(self, scenario: str, rule: str) -> Mapping[str, np.ndarray]:
        """The metrics of every draw of ``scenario`` under ``rule``."""
        self._check(scenario, rule)
        return self.draws[scenario][rule]

    def _check(self, scenario: str, rule: str) -> None:
        if scenario not in self.summary or rule not in self.summary[scenario]:
            raise FlightTrainError(f"no prediction for scenario {scenario!r} under rule {rule!r}")

    def to_json(self, rules=None) -> dict:
        """report.json's ``spb2`` of this calibration: ``{scenario: {rule: summary}}``,
        the rules ``rules`` (default: all, in the order propagated)."""
        return {sc: {r: self.summary_for(sc, r).to_json() for r in (rules or by_rule)}
                for sc, by_rule in self.summary.items()}
