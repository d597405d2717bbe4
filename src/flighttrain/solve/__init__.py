"""Responses of a flight train to a drive: one entry, `respond`, and its engines.

- `ClosedForm` (`closed_form.py`): the exact response of the linearised flight train
  to a piecewise-linear torque, one modal kernel (`closed_form.exp_phi`);
- `Forced` (`forced.py`): the linearised flight train plus a nonlinear generalised force
  (friction, drag), the pitch only;
- `ODE` (`ode.py`): the nonlinear equations of motion, diffrax.

Every engine is a small `eqx.Module` (its options static fields) called as
``engine(system, drive, ts, y0)`` and returning a `Response`.
"""

from __future__ import annotations

from .closed_form import ClosedForm
from .forced import Forced
from .ode import ODE, SolverConfig, check_result
from .response import Response

__all__ = ["ClosedForm", "Forced", "ODE", "Response", "SolverConfig", "check_result", "respond"]


def respond(system, drive, ts, engine=ClosedForm(), y0=None) -> Response:
    """The response of ``system`` to ``drive`` (a `flighttrain.drive.Scenario` or
    `flighttrain.drive.Input`) at the times ``ts`` (s) from ``y0`` (``(q, qdot)``, rad
    and rad/s; rest by default), computed by ``engine``.

    Pure and jittable (wrap it in `eqx.filter_jit`); the engine's options are static.
    """
    return engine(system, drive, ts, y0)
