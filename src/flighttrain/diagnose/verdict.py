r"""Class verdicts: the candidates the data cannot tell apart (issue 13).

`flighttrain.diagnose` names the candidate with the largest held-out gain once it beats
the reference (``z > z_crit`` in both hold-out schemes). Two candidates can predict the
data nearly alike: an input-side lag of the drive and an output-side low-pass of the
recorder act on a linear system as one transfer function on the driven response and
differ only on what the drive does not excite (the noise, the initial swing). Naming one
of them would then be a confident guess. The rule here applies the diagnosis's own test
to the pair: the winner $a$ is *separated* from a candidate $b$ when $a$'s held-out
$\chi^2$ is lower than $b$'s by more than ``z_crit`` of the difference's own null sd,

$$ z_{ab} = \frac{\chi^2_b - \chi^2_a}{\sqrt{4\sum_r d_r^\top C_r d_r + 4\sum_r
\Delta p_r^2}} > z_\text{crit} $$

in *every* scheme ($d_r$ the difference of the two held-out predictions of run $r$ in
noise units, $C_r$ its noise autocovariance before motor-on, $\Delta p_r$ the
difference of the motor-time shift-prior residuals): a claim "a, not b" needs the same
evidence as the claim "a, not the base model". A candidate with positive held-out gain
over the reference (``score > 0``) that the winner is not separated from is a member
of the class; the verdict is the members joined by ``|`` (winner first, then by
score). The threshold is the diagnosis's ``z_crit`` (3, pre-registered in
`experiments/blind/registry.toml`); nothing is tuned on benchmark sets.

Each class comes with the measurement that would separate its members
(`separating_measurement`): what one member predicts and the other does not.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

#: where each candidate acts: on the drive torque (input), on the recorded signal
#: (output), or as a dissipative force in the joints
SIDE: dict[str, str] = {
    "torque_ramp": "drive",
    "backlash": "drive",
    "gradual_stop": "drive",
    "com_shift": "gravity",
    "sensor_lowpass": "recorder",
    "gyro_drift": "recorder",
    "coulomb_friction": "dissipation",
    "quadratic_drag": "dissipation",
}

#: the measurement that tells a pair apart, by unordered pair of names
PAIR_MEASUREMENT: dict[frozenset, str] = {
    frozenset({"torque_ramp", "sensor_lowpass"}): (
        "the quiet-period noise spectrum (a recorder filter shapes the sensor noise "
        "before motor-on, a drive lag does not: record longer quiet periods before "
        "motor-on), or a second sensor on the payload (a recorder filter lags one sensor "
        "only), or a swing released by hand with the motor off (no drive: only a "
        "recorder filter still lags it)"
    ),
    frozenset({"backlash", "sensor_lowpass"}): (
        "a faster or slower drive (a dead zone's delay scales as 1/speed and acts at "
        "motor start only; a recorder filter's lag is the same at every speed, start "
        "and stop) and the quiet-period noise spectrum"
    ),
    frozenset({"backlash", "torque_ramp"}): (
        "a faster or slower drive (a dead zone's delay scales as 1/speed and acts at "
        "motor start only; a torque ramp is the same at every speed, start and stop), or "
        "the motor current (the ramp is in the current, backlash is not)"
    ),
    frozenset({"gradual_stop", "torque_ramp"}): (
        "start and stop compared at several speeds (a run-down acts at the stop only and "
        "lasts longer the faster the drive ran), or the motor current at the stop"
    ),
    frozenset({"gradual_stop", "sensor_lowpass"}): (
        "the motor-on response and the quiet-period noise spectrum (a recorder filter "
        "acts on both, a run-down only after motor-off)"
    ),
    frozenset({"gyro_drift", "com_shift"}): (
        "a long quiet record after the stop (drift keeps walking, an imbalance's offset "
        "stays), or the telescope driven back up (an imbalance's torque reverses)"
    ),
    frozenset({"coulomb_friction", "quadratic_drag"}): (
        "free decays from several amplitudes (dry friction: a linear envelope, the same "
        "loss per swing; drag: faster decay at large amplitude)"
    ),
}

GENERIC_MEASUREMENT = (
    "runs at another drive speed and a longer free decay (the candidates' predictions "
    "differ most where these data have no runs)"
)


def separating_measurement(members: Sequence[str]) -> str:
    """What would tell the ``members`` apart: the named measurement of each pair
    (`PAIR_MEASUREMENT`), else one by the sides they act on, else a generic one."""
    out = []
    for i, a in enumerate(members):
        for b in members[i + 1 :]:
            key = frozenset({a, b})
            if key in PAIR_MEASUREMENT:
                text = PAIR_MEASUREMENT[key]
            elif {SIDE.get(a), SIDE.get(b)} == {"drive", "recorder"}:
                text = PAIR_MEASUREMENT[frozenset({"torque_ramp", "sensor_lowpass"})]
            else:
                text = GENERIC_MEASUREMENT
            out.append(f"{a} vs {b}: {text}")
    return "; ".join(out)


@dataclasses.dataclass(frozen=True)
class Margin:
    """Held-out chi^2 of ``other`` minus the winner's, per scheme, with the difference's
    null sd and z (``by_scheme[s] = dict(delta_chi2, null_sd, z)``); ``separated``: z
    above ``z_crit`` in every scheme."""

    other: str
    by_scheme: Mapping[str, Mapping[str, float]]
    z_crit: float

    def __post_init__(self):
        if not self.by_scheme:
            raise ValueError(f"margin against {self.other}: no hold-out scheme")
        for s, m in self.by_scheme.items():
            if not (m["null_sd"] > 0 and math.isfinite(m["delta_chi2"])):
                raise ValueError(f"margin against {self.other}, {s}: bad {dict(m)}")

    @property
    def z_min(self) -> float:
        return min(m["z"] for m in self.by_scheme.values())

    @property
    def separated(self) -> bool:
        return self.z_min > self.z_crit


def margin(other: str, deltas: Mapping[str, float], variances: Mapping[str, float], z_crit):
    """`Margin` from per-scheme chi^2 differences (other minus winner) and their null
    variances."""
    by = {}
    for s, d in deltas.items():
        sd = math.sqrt(max(float(variances[s]), 1e-12))
        by[s] = dict(delta_chi2=float(d), null_sd=sd, z=float(d) / sd)
    return Margin(other, by, float(z_crit))


@dataclasses.dataclass(frozen=True)
class ClassVerdict:
    """The winner and the candidates it is not separated from (``members``, winner
    first), each member's evidence, and what would separate them."""

    members: tuple[str, ...]
    evidence: Mapping[str, Mapping[str, Any]]
    separating_measurement: str
    z_crit: float

    def __post_init__(self):
        if not self.members:
            raise ValueError("a class verdict needs at least one member")

    @property
    def label(self) -> str:
        """The verdict: one name, or the members joined by ``|``."""
        return "|".join(self.members)

    def to_dict(self) -> dict[str, Any]:
        return dict(
            label=self.label,
            members=list(self.members),
            is_class=len(self.members) > 1,
            evidence={k: dict(v) for k, v in self.evidence.items()},
            separating_measurement=self.separating_measurement,
            rule=(
                f"a candidate with positive held-out gain joins the winner's class unless the "
                f"winner's held-out chi2 is lower than its own by more than z_crit = "
                f"{self.z_crit:g} null sds of the pair's difference in every scheme"
            ),
        )


def _evidence(entry: Mapping[str, Any], m: Margin | None) -> dict[str, Any]:
    ev = dict(
        z_by_scheme={s: c["z"] for s, c in entry["heldout"].items()},
        score=entry["score"],
        passes=entry["passes"],
        delta_bic=entry["delta_bic"],
    )
    if m is not None:
        ev["margin_vs_winner"] = {s: dict(v) for s, v in m.by_scheme.items()}
    return ev


def class_verdict(
    entries: Sequence[Mapping[str, Any]], margins: Mapping[str, Margin], winner: str, z_crit: float
) -> ClassVerdict:
    """The class of ``winner`` among a round's ``entries`` (the diagnosis's ranking
    rows: ``effect``, ``score``, ``passes``, ``delta_bic``, ``heldout``), given the
    winner's `Margin` against every other candidate (by name; a candidate without one
    is taken as separated)."""
    by_name = {e["effect"]: e for e in entries}
    if winner not in by_name:
        raise ValueError(f"winner {winner!r} is not among the entries")
    members = [winner]
    for e in sorted(entries, key=lambda e: -e["score"]):
        name = e["effect"]
        if name == winner or e["score"] <= 0:
            continue
        m = margins.get(name)
        if m is not None and not m.separated:
            members.append(name)
    evidence = {n: _evidence(by_name[n], margins.get(n)) for n in members}
    text = separating_measurement(members) if len(members) > 1 else ""
    return ClassVerdict(tuple(members), evidence, text, float(z_crit))
