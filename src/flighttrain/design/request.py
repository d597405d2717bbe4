"""A nominal design named in one word, ``SYSTEM[:MOVE]``: what ``flighttrain report
--run-design`` runs in its worker process beside the report's other stages.

``spb2:p6m90`` is the SPB2 system with its p6m90 scenario, ``quad:20`` the rig's quad-rope
suspension at 20 rpm; without ``:MOVE`` the system's thesis default (SPB2 pm6, the rig 20
rpm). SYSTEM is a built-in name or a system ``.toml`` file. `run_request` designs it with
`run_design` (torque factor 1, the system file's k: what ``flighttrain design SYSTEM
--scenario MOVE`` does) and writes the folder that command writes.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ..errors import FlightTrainError
from .move import Move, move_for
from .pipeline import DesignOptions, DesignRun, run_design


@dataclasses.dataclass(frozen=True)
class DesignRequest:
    """``system`` a built-in name or a system file; ``move`` an SPB2 scenario (pm6, p6m90)
    or a rig rpm (4, 10, 20) as text, None for the system's default; ``options`` the
    design's settings (nominal by default)."""

    system: str
    move: str | None = None
    options: DesignOptions = DesignOptions()

    @classmethod
    def parse(cls, text: str) -> DesignRequest:
        """``SYSTEM[:MOVE]`` (the last ``:`` separates them)."""
        system, sep, move = text.rpartition(":") if ":" in text else (text, "", "")
        if not system or (sep and not move):
            raise FlightTrainError(f"--run-design {text!r}: give SYSTEM or SYSTEM:MOVE "
                                   "(spb2:p6m90, quad:20)")
        return cls(system, move or None)

    @property
    def text(self) -> str:
        """The request as it is written on the command line."""
        return self.system if self.move is None else f"{self.system}:{self.move}"

    def build(self):
        """``(system, move)``: the `FlightTrain` and its `Move`; raises `FlightTrainError`
        (naming the request) for an unknown system, scenario or rpm."""
        from ..systems import load_system

        try:
            system = load_system(self.system)
            return system, self._move(system)
        except FlightTrainError as err:
            raise FlightTrainError(f"--run-design {self.text}: {err}") from None

    def _move(self, system) -> Move:
        if self.move is None or system.name.startswith("spb2"):
            return move_for(system, scenario=self.move)
        try:
            rpm = int(self.move)
        except ValueError:
            raise FlightTrainError(f"the rig's move is an rpm (4, 10, 20), got "
                                   f"{self.move!r}") from None
        return move_for(system, rpm=rpm)

    def folder_name(self) -> str:
        """The folder ``flighttrain design`` names for it (`default_folder`)."""
        system, move = self.build()
        return default_folder(system, move, self.options.robust_draws > 0)


def default_folder(system, move: Move, robust: bool) -> str:
    """``design_<system>_<move>[_robust]``: the default output folder of a design."""
    return f"design_{system.name}_{move.label}{'_robust' if robust else ''}"


def run_request(request: DesignRequest, out: Path) -> DesignRun:
    """Design `request` and write its files (`write_outputs`) into the new folder `out`."""
    from .render import write_outputs

    system, move = request.build()
    run = run_design(system, move, request.options)
    Path(out).mkdir(parents=True)
    write_outputs(run, Path(out))
    return run
