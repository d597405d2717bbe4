"""Typed results of the diagnosis: `Diagnosis` (the whole of ``diagnosis.json``), its
selection `Round` s and each candidate's `CandidateScore`, all frozen.

`flighttrain.diagnose.diagnose` returns a `Diagnosis` (the residual spectra for the
figure included); `Diagnosis.to_json` gives the content of ``diagnosis.json`` and
`Diagnosis.from_json` reads it back (or the dict of an older caller). The nested tables
that are read only as tables (``where``, ``how_far``, ``base``, ``test``, ``data``,
``timing``, a candidate's ``heldout`` and ``parameters``) stay dicts, as in the JSON.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any


def _fields_json(obj, skip_none: Sequence[str] = ()) -> dict[str, Any]:
    """A dataclass's fields in their order, leaving out those of ``skip_none`` that are
    None (the keys an older diagnosis.json does not have)."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if f.name in skip_none and v is None:
            continue
        out[f.name] = v
    return out


@dataclasses.dataclass(frozen=True, kw_only=True)
class CandidateScore:
    """One candidate of one round, scored against the round's reference: held-out gain
    per scheme (``heldout``: delta_chi2, null_mean, null_sd, z), the in-sample
    ``delta_bic``, the gap (noise units) and raw rms (deg) before and after, held out,
    the fitted effect parameters (``params``, external units), the refitted globals with
    white-noise standard errors (``parameters``: name -> value, stderr), whether it
    ``passes`` the test (``z_min > z_crit`` and ``delta_bic < 0``) and its ``rank``
    (1 = the largest ``score``, the mean held-out gain less its null mean)."""

    effect: str
    summary: str
    heldout_rms_before_deg: float
    heldout_rms_after_deg: float
    gap_before: float
    gap_after: float
    shrink_fraction: float
    gap_phases_before: dict[str, float]
    gap_phases_after: dict[str, float]
    pp_error_before_deg: dict[str, float]
    pp_error_after_deg: dict[str, float]
    delta_bic: float
    delta_chi2_in_sample: float
    n_added_parameters: int
    params: dict[str, Any]
    parameters: dict[str, dict[str, float | None]]
    base_parameters: dict[str, dict[str, float]]
    heldout: dict[str, dict[str, float]]
    z_min: float
    score: float
    passes: bool
    iterations: int
    fit_wall_s: float | None = None  # None: read from a file without it (run-dependent)
    folds_refitted: int
    recorder_noise: dict | None = None  # only for an effect that filters the noise
    rank: int | None = None

    def to_json(self) -> dict[str, Any]:
        return _fields_json(self, skip_none=("fit_wall_s", "recorder_noise", "rank"))

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> CandidateScore:
        return cls(**d)

    def refit(self, suspension: str, fallback=None):
        """The `flighttrain.transfer.Calibrated` of ``suspension`` refitted with this
        candidate (its k and torque factor, white-noise errors; a missing error takes
        the relative error of ``fallback``), or None when the row has no such values."""
        return refitted_calibration(self.effect, self.parameters, suspension, fallback)


@dataclasses.dataclass(frozen=True)
class Round:
    """One round of greedy forward selection: every candidate not yet selected against
    the ``reference`` model (``["base"]``, then base + the winners so far), ranked; the
    ``winner`` (None when none passes), the ``margin`` of the first over the second, and
    the winner's class verdict (`flighttrain.diagnose.verdict`)."""

    round: int
    reference: list[str]
    ranking: tuple[CandidateScore, ...]
    winner: str | None
    margin: dict | None
    verdict_class: dict | None

    def to_json(self) -> dict[str, Any]:
        out = _fields_json(self)
        out["ranking"] = [e.to_json() for e in self.ranking]
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Round:
        return cls(**{**d, "ranking": tuple(CandidateScore.from_json(e) for e in d["ranking"])})


@dataclasses.dataclass(frozen=True, kw_only=True)
class Diagnosis:
    """The sim-to-real diagnosis (`flighttrain.diagnose.diagnose`): the ``verdict`` (an
    effect, a class ``a|b``, or ``none``) and its ``verdict_class``, the ``selected``
    effects, the selection ``rounds``, ``where`` the base model's gap lies, ``how_far``
    it shrinks, the ``base`` and ``final`` fits, the ``test``, the ``data`` and the
    ``timing`` (s; None when read from a file without it). ``where.spectrum`` holds the
    residual spectra while the result is in memory; `to_json` keeps only their mode
    frequencies. ``load_messages``: the folder loader's messages, as diagnosis.json
    carries them (None when not given)."""

    verdict: str
    verdict_class: dict | None
    selected: list[str]
    rounds: tuple[Round, ...]
    where: dict[str, Any]
    how_far: dict[str, Any]
    base: dict[str, Any]
    final: dict[str, Any]
    test: dict[str, Any]
    data: dict[str, Any]
    timing: dict[str, float] | None = None  # None: read from a file without it
    load_messages: list[str] | None = None

    @property
    def ranking(self) -> tuple[CandidateScore, ...]:
        """Round 1's ranking (every candidate against the base model)."""
        return self.rounds[0].ranking if self.rounds else ()

    def to_json(self) -> dict[str, Any]:
        """The content of ``diagnosis.json`` (before `flighttrain.outputs.jsonable`): the
        keys of `flighttrain.diagnose.diagnose`'s result, in its order, the spectrum
        arrays left out."""
        rounds = [r.to_json() for r in self.rounds]
        out = {}
        for key, value in _fields_json(self, skip_none=("timing", "load_messages")).items():
            if key == "rounds":
                out["ranking"] = rounds[0]["ranking"] if rounds else []
                value = rounds
            elif key == "where":
                value = dict(value)
                value["spectrum"] = {
                    s: dict(mode_freqs_hz=v["mode_freqs_hz"]) for s, v in value["spectrum"].items()
                }
            out[key] = value
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Diagnosis:
        """From `diagnose`'s result or the content of a diagnosis.json (its ``ranking``
        is round 1's, so it is read from ``rounds``)."""
        names = {f.name for f in dataclasses.fields(cls)} - {"rounds"}
        return cls(
            rounds=tuple(Round.from_json(r) for r in d["rounds"]),
            **{k: v for k, v in d.items() if k in names},
        )

    def candidate(self, effect: str, round: int = 1) -> CandidateScore | None:
        """The row of ``effect`` in round ``round`` (1-based), or None."""
        if not 1 <= round <= len(self.rounds):
            return None
        return next((e for e in self.rounds[round - 1].ranking if e.effect == effect), None)

    def refit(self, suspension: str, fallback=None):
        """``(Calibrated, effect)``: the k and torque factor of ``suspension`` refitted
        with the effect of the verdict (`CandidateScore.refit`), or ``(None, verdict)``
        when the verdict is ``none`` or a class (no single refit), or the row reports no
        refitted values."""
        row = self.candidate(self.verdict) if self.verdict not in (None, "none") else None
        if row is None:
            return None, self.verdict
        return row.refit(suspension, fallback), self.verdict


def refitted_calibration(effect: str, parameters: Mapping, suspension: str, fallback=None):
    """A `flighttrain.transfer.Calibrated` of ``suspension`` from a ranking row's
    ``parameters`` (``rayleigh_k[_s]`` and ``torque_factor[_s]``: value, stderr), or None
    when either is missing. A missing or non-finite standard error takes the relative
    error of ``fallback`` (a `Calibrated`; zero without one)."""
    import numpy as np

    from ..calibrate.params import ParamKey
    from ..transfer import Calibrated

    if not isinstance(parameters, Mapping):
        return None
    rel = (0.0, 0.0)
    if fallback is not None:
        rel = (fallback.stderr[0] / fallback.k, fallback.stderr[1] / fallback.f)

    def get(base, rel_fallback):
        for key in (str(ParamKey(base, suspension)), base):
            p = parameters.get(key)
            if isinstance(p, Mapping) and p.get("value") is not None:
                v = float(p["value"])
                se = p.get("stderr")
                se = float(se) if se is not None and math.isfinite(se) else rel_fallback * v
                return v, se
        return None

    k, f = get("rayleigh_k", rel[0]), get("torque_factor", rel[1])
    if k is None or f is None:
        return None
    return Calibrated(
        suspension=suspension,
        k=k[0],
        f=f[0],
        cov=np.diag([k[1] ** 2, f[1] ** 2]),
        source=f"diagnosis: refit with {effect}",
    )


def as_diagnosis(result: Diagnosis | Mapping[str, Any]) -> Diagnosis:
    """``result`` as a `Diagnosis` (a `Diagnosis` as it is; a dict of diagnosis.json's
    keys read with `Diagnosis.from_json`)."""
    return result if isinstance(result, Diagnosis) else Diagnosis.from_json(result)


def to_json(result: Diagnosis | Mapping[str, Any]) -> dict[str, Any]:
    """``result`` (`flighttrain.diagnose.diagnose`'s) as the content of diagnosis.json,
    the spectrum arrays left out (they go to the figure)."""
    return as_diagnosis(result).to_json()
