"""The report's view of the sim-to-real diagnosis: a typed summary of its result
(`DiagnosisView`, from the content of ``diagnosis.json``) and the calibration refitted
with the effect it selects. The diagnosis itself runs in `flighttrain.pipeline`."""

from __future__ import annotations

import dataclasses
import importlib.util


def diagnose_available() -> bool:
    """Whether the sim-to-real diagnosis module (`flighttrain.diagnose`) is installed."""
    try:
        return importlib.util.find_spec("flighttrain.diagnose") is not None
    except (ImportError, ValueError):
        return False


@dataclasses.dataclass(frozen=True)
class DiagnosisView:
    """What the report shows of a diagnosis: whether there is one (`available`), its
    `verdict`, the `selected` effects, the round-1 `ranking` (one dict per candidate, as
    in diagnosis.json), its wall time `wall_s` (s, in its worker process), where its
    diagnosis.json is (`path`) and a `note` (why there is none, or what its outcome
    means for the calibration)."""

    available: bool
    note: str | None = None
    wall_s: float | None = None
    verdict: str | None = None
    selected: tuple = ()
    ranking: tuple = ()
    path: str | None = None
    verdict_class: dict | None = None  # diagnosis.json's `verdict_class` (members, evidence)

    def __post_init__(self):
        object.__setattr__(self, "selected", tuple(self.selected or ()))
        object.__setattr__(self, "ranking", tuple(self.ranking or ()))

    @classmethod
    def from_payload(cls, payload: dict, *, wall_s: float | None = None,
                     path: str | None = None) -> DiagnosisView:
        """The view of a diagnosis.json content."""
        ranking = payload.get("ranking", [])
        return cls(available=True, wall_s=wall_s, verdict=payload.get("verdict"),
                   selected=payload.get("selected", []),
                   ranking=ranking if isinstance(ranking, list) else [], path=path,
                   verdict_class=payload.get("verdict_class"))

    @property
    def is_class(self) -> bool:
        """Whether the verdict names a class (members the data do not separate)."""
        vc = self.verdict_class
        return bool(isinstance(vc, dict) and vc.get("is_class"))

    @classmethod
    def missing(cls, why: str, wall_s: float | None = None) -> DiagnosisView:
        """No diagnosis: it failed or timed out (``why``); the report goes on."""
        return cls(available=False, wall_s=wall_s,
                   note=f"{why}; the report goes on without the sim-to-real diagnosis")

    @classmethod
    def left_out(cls) -> DiagnosisView:
        return cls(available=False, note="diagnosis left out (--no-diagnose)")

    def refit(self, suspension: str, fallback=None):
        """``(Calibrated, effect)`` of the selected effect (`diagnosed_calibration`)."""
        return diagnosed_calibration(self.to_json(), suspension, fallback)

    def with_outcome_note(self, effect: str | None) -> DiagnosisView:
        """The view with a note on what a verdict without a propagated refit means."""
        if not self.available:
            return self
        if self.is_class:
            vc = self.verdict_class
            note = (f"the diagnosis names a class, {vc.get('label')}: the data do not separate "
                    "its members, so no single effect's refit is propagated to SPB2 (the "
                    f"calibration stands as fitted); what would separate them: "
                    f"{vc.get('separating_measurement')}")
        elif effect not in (None, "none"):
            note = (f"the diagnosis selects {effect!r} but reports no refitted k and "
                    "torque factor; its effect on SPB2 is not propagated")
        else:
            note = ("the diagnosis selects no effect (none passes its held-out test): the "
                    "calibration stands as fitted")
        return dataclasses.replace(self, note=note)

    def to_json(self) -> dict:
        """report.json's ``diagnosis`` (the keys of earlier versions, in their order)."""
        if not self.available:
            out = {} if self.wall_s is None else dict(wall_s=self.wall_s)
            return dict(available=False, **out, note=self.note)
        out = dict(available=True, wall_s=self.wall_s, verdict=self.verdict,
                   selected=list(self.selected), ranking=list(self.ranking), path=self.path)
        if self.verdict_class is not None:
            out["verdict_class"] = self.verdict_class
        if self.note is not None:
            out["note"] = self.note
        return out


#: the columns of the diagnosis's ranking shown on the page (those present)
RANKING_KEYS = (
    "rank",
    "effect",
    "passes",
    "z_min",
    "delta_bic",
    "score",
    "shrink_fraction",
    "heldout_rms_before_deg",
    "heldout_rms_after_deg",
)


def diagnosed_calibration(diag: dict, suspension: str, fallback=None):
    """``(Calibrated, effect)``: the k and torque factor of ``suspension`` refitted with
    the effect the diagnosis selects (its ``verdict``), or ``(None, verdict)`` when it
    selects none or reports no refitted values. A missing standard error takes the
    relative error of ``fallback`` (the base calibration)."""
    from ..diagnose.types import refitted_calibration

    if not diag.get("available"):
        return None, None
    verdict = diag.get("verdict")
    ranking = diag.get("ranking") or []
    if not verdict or verdict == "none" or not isinstance(ranking, list):
        return None, verdict
    entry = next((e for e in ranking if isinstance(e, dict) and e.get("effect") == verdict), None)
    params = (entry or {}).get("parameters") or {}
    if not isinstance(params, dict):
        return None, verdict
    return refitted_calibration(verdict, params, suspension, fallback), verdict
