"""What the rig can and cannot see: the detection limits of the sim-to-real diagnosis,
measured by the pre-registered blind benchmark (``experiments/blind_registered.py``
writes ``experiments/results/detection_limits.json``), read for the report's page.

Magnitudes are in noise units: an effect's largest change of the noise-free 20 rpm
reference record over that rope's noise rms. ``mag90`` is the magnitude at which the
diagnosis names the effect correctly in 90 % of the benchmark's SYNTHETIC sets. What
would bring an effect into view follows the held-out test's scaling: its z grows as
``sqrt(trials) * size / noise``, so an effect of size ``m < mag90`` comes into view with
``(mag90 / m)^2`` times the trials, or the noise divided by ``mag90 / m``. That is a
scaling law of the test, stated as such on the page; the limits themselves are measured
on the benchmark's sets.
"""

from __future__ import annotations

import dataclasses
import html
import json
import math
from pathlib import Path

from ..errors import FlightTrainError
from .format import _table


def _magnitude(v, where: str) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
        raise FlightTrainError(f"{where}: a magnitude must be a positive number or null, got {v!r}")
    return float(v)


@dataclasses.dataclass(frozen=True)
class EffectLimit:
    """One effect's limits (noise units): ``mag50_noise``/``mag90_noise`` (``None``: not
    reached within the tested magnitudes), ``below_tested`` (already reached at the
    smallest tested magnitude: the value is an upper bound), the number of benchmark
    sets, and ``largest_physical_noise``, the largest magnitude among its sets drawn in
    the registered physical range (``None`` when the file does not give it)."""

    effect: str
    mag50_noise: float | None
    mag90_noise: float | None
    n_sets: int
    below_tested: bool = False
    largest_physical_noise: float | None = None

    def trials_factor(self) -> int | None:
        """How many times the trials bring mag90 down to the largest physical magnitude
        (1: in view already); ``None`` when either is unknown."""
        m90, top = self.mag90_noise, self.largest_physical_noise
        if m90 is None or top is None:
            return None
        return 1 if top >= m90 else math.ceil((m90 / top) ** 2)

    def verdict(self) -> str:
        """In words: in view, how to bring it into view, or not seen."""
        if self.mag90_noise is None:
            return "not seen at 90 % at any tested magnitude"
        factor = self.trials_factor()
        if factor is None:
            return "-"
        if factor == 1:
            return "in view at its largest physical magnitude"
        ratio = self.mag90_noise / self.largest_physical_noise
        return f"{factor}x the trials, or the noise / {ratio:.3g}"


def _pooled_seeds(runs, source: str) -> tuple[int, ...]:
    """The master seeds of a ``runs`` block (`experiments/blind_pooled.py`); () without."""
    if runs is None:
        return ()
    if not isinstance(runs, dict) or not all(
        isinstance(r, dict) and isinstance(r.get("master_seed"), int) for r in runs.values()
    ):
        raise FlightTrainError(f"{source}: 'runs' must map run names to a master_seed each")
    return tuple(r["master_seed"] for r in runs.values())


@dataclasses.dataclass(frozen=True)
class DetectionLimits:
    """The benchmark's limits per effect and where they come from (the method commit,
    the command, the registered master seed, the reference noise rms in deg)."""

    source: str
    commit: str
    command: str
    master_seed: int
    effects: tuple[EffectLimit, ...]
    noise_rms_deg: float | None = None
    noise_reference: str | None = None
    #: the master seeds of every run the limits pool (its ``runs`` block), when several
    pooled_seeds: tuple[int, ...] = ()

    @classmethod
    def from_json(cls, doc, source: str) -> DetectionLimits:
        """Check and read a ``detection_limits.json`` content; `FlightTrainError` naming
        ``source`` and the key on anything malformed."""
        if not isinstance(doc, dict):
            raise FlightTrainError(f"{source}: not a JSON object")
        for key in ("commit", "command", "master_seed", "detection_limits"):
            if key not in doc:
                raise FlightTrainError(f"{source}: missing key {key!r}")
        lims = doc["detection_limits"]
        if not isinstance(lims, dict) or not lims:
            raise FlightTrainError(f"{source}: 'detection_limits' must map effects to limits")
        effects = []
        for name, d in lims.items():
            where = f"{source}: detection_limits.{name}"
            if not isinstance(d, dict) or "n_sets" not in d:
                raise FlightTrainError(f"{where}: needs mag50_noise, mag90_noise and n_sets")
            effects.append(EffectLimit(
                effect=str(name),
                mag50_noise=_magnitude(d.get("mag50_noise"), where + ".mag50_noise"),
                mag90_noise=_magnitude(d.get("mag90_noise"), where + ".mag90_noise"),
                n_sets=int(d["n_sets"]),
                below_tested=bool(d.get("below_tested", False)),
                largest_physical_noise=_magnitude(d.get("largest_physical_noise"),
                                                  where + ".largest_physical_noise"),
            ))
        return cls(source=source, commit=str(doc["commit"]), command=str(doc["command"]),
                   master_seed=int(doc["master_seed"]), effects=tuple(effects),
                   noise_rms_deg=_magnitude(doc.get("noise_rms_deg"), f"{source}: noise_rms_deg"),
                   noise_reference=doc.get("noise_reference"),
                   pooled_seeds=_pooled_seeds(doc.get("runs"), source))

    def to_json(self) -> dict:
        """report.json's ``detection_limits``."""
        return dict(
            available=True, source=self.source, commit=self.commit, command=self.command,
            master_seed=self.master_seed, noise_rms_deg=self.noise_rms_deg,
            noise_reference=self.noise_reference, pooled_seeds=list(self.pooled_seeds),
            effects=[dict(dataclasses.asdict(e), trials_factor=e.trials_factor(),
                          verdict=e.verdict()) for e in self.effects],
        )


def load_detection_limits(path: str | Path) -> DetectionLimits:
    """Read a ``detection_limits.json``; `FlightTrainError` naming the file when it cannot
    be read or is malformed (the report checks it before any other stage)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise FlightTrainError(f"--detection-limits {path}: cannot read it ({err})") from None
    return DetectionLimits.from_json(doc, str(path))


#: report.json's ``detection_limits`` when no file was given
NOT_GIVEN = dict(
    available=False,
    note=("no detection limits given (--detection-limits): the registered blind benchmark "
          "(experiments/blind_registered.py) writes them to "
          "experiments/results/detection_limits.json once all its sets have run"),
)


def detection_html(dl: dict) -> list[str]:
    """The page's section "What this rig can and cannot see" from report.json's
    ``detection_limits``."""
    parts = ["<h2>What this rig can and cannot see</h2>"]
    if not dl.get("available"):
        return parts + [f"<p class='warn'>{html.escape(dl.get('note', 'not available'))}</p>"]
    noise = dl.get("noise_rms_deg")

    def num(v, censored=False):
        if v is None:
            return "not reached"
        deg = f" ({v * noise:.3g} deg)" if noise else ""
        return ("&le; " if censored else "") + f"{v:.3g}{deg}"

    rows = [
        [html.escape(e["effect"]), num(e["mag50_noise"], e["below_tested"]),
         num(e["mag90_noise"], e["below_tested"]),
         "-" if e["largest_physical_noise"] is None else f"{e['largest_physical_noise']:.3g}",
         html.escape(e["verdict"]), str(e["n_sets"])]
        for e in dl["effects"]
    ]
    ref = f"the {dl['noise_reference']}-rope record's" if dl.get("noise_reference") else "the"
    return parts + [
        "<p>Detection limits of the diagnosis, measured by the pre-registered blind "
        "benchmark on SYNTHETIC sets (two generator families, "
        + (f"master seed {dl['master_seed']}" if not dl.get("pooled_seeds") else
           "registered runs pooled, master seeds "
           + " and ".join(str(x) for x in dl["pooled_seeds"]))
        + f", method commit <code>{html.escape(dl['commit'][:12])}</code>; "
        f"<code>{html.escape(dl['source'])}</code>). Magnitude: the effect's largest change "
        f"of the noise-free 20 rpm record in units of {ref} noise rms"
        + (f" ({noise:.3g} deg)" if noise else "") + ". mag90: the magnitude named "
        "correctly in 90 % of the sets.</p>",
        _table(["effect", "mag50 (noise units)", "mag90 (noise units)",
                "largest physical (noise units)", "to bring it into view", "sets"],
               rows, left=(0, 4)),
        "<p class='note'>\"To bring it into view\" is the held-out test's scaling (z grows "
        "as sqrt(trials) x size / noise), not a measurement: an effect below mag90 at its "
        "largest physical magnitude needs (mag90 / size)^2 times the trials, or the noise "
        "divided by mag90 / size.</p>",
    ]
