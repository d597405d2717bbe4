r"""Carry a small-scale calibration over to EUSO-SPB2 under stated transfer rules.

The calibration of the rig (`flighttrain.fit`) measures two numbers per suspension: the
Rayleigh constant $k$ (N m s; $R = \tfrac k2\sum_i \dot q_i^2$) and the torque factor
$f$ (torque reaching the payload over the nominal torque). Neither is a law of nature;
carrying them to a 37x heavier gondola on a 75 m flight train needs an assumption, and
each assumption is a named rule here:

- **torque factor**: carried over unchanged, $f_\mathrm{SPB2} = f_\mathrm{rig}$: the same
  fraction of the nominal (Euler-equation, thesis eq. 3.10) torque reaches the payload.
  SPB2's Tables 5.1/5.2 torques are multiplied by $f$.
- **damping**, one of `RULES`, stated for the *dominant pitch mode* of each system
  (`flighttrain.linear.dominant_pitch_mode`, exact mode) with undamped angular frequency
  $\omega$ and pitch-mode inertia $J = \phi^\top M_0\phi / \phi^\top\phi$ ($\phi$ its
  shape, $M_0$ the mass matrix at rest: with $C = k\,\mathbb 1$ the mode's decay rate is
  $\sigma = k/(2J)$ and its damping ratio $\zeta = k/(2J\omega)$ to first order in $k$):

  - ``same_k``: $k_\mathrm{SPB2} = k_\mathrm{rig}$. What the thesis did (k = 9 on both,
    Tables 4.5 and 5.3). Assumes the dissipation torque per unit joint rate is a
    property of the hardware that does not change with scale.
  - ``same_zeta``: $\zeta_\mathrm{SPB2}(k_\mathrm{SPB2}) = \zeta_\mathrm{rig}(k_\mathrm{rig})$,
    solved exactly with the damped eigenvalues (first order:
    $k_\mathrm{SPB2} = k_\mathrm{rig}\,J_\mathrm{SPB2}\omega_\mathrm{SPB2}
    /(J_\mathrm{rig}\omega_\mathrm{rig})$).
    Assumes the same fraction of the pitch mode's energy is lost per cycle (a loss
    factor $2\zeta$ that belongs to the suspension's material, as for hysteretic damping
    in ropes and cables).
  - ``inertia_scaled``: $k_\mathrm{SPB2} = k_\mathrm{rig}\,J_\mathrm{SPB2}/J_\mathrm{rig}$,
    i.e. the same decay rate $\sigma = k/(2J)$ (same e-folding time) of the pitch mode.
    Assumes the dissipation grows in proportion to the inertia it damps (friction at
    the pivots and cables proportional to the load they carry).

Every rule is a pure function of $k_\mathrm{rig}$ that works on arrays (JAX), so the
uncertainty propagation (`flighttrain.uncertainty`) applies it to each parameter draw.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import jax.numpy as jnp
import numpy as np

from .errors import FlightTrainError
from .linear import dominant_pitch_mode, linearise, undamped_modes
from .systems import FlightTrain, load_system

#: the calibration of the quad-rope rig transfers by default: its four ropes to one
#: pulley are the analogue of SPB2's four cables to the truck plate
DEFAULT_SUSPENSION = "quad"
DEFAULT_RULE = "same_k"


@dataclasses.dataclass(frozen=True)
class Rule:
    """A named damping transfer rule: its formula and the physical assumption behind it."""

    name: str
    formula: str
    assumption: str


RULES: dict[str, Rule] = {
    "same_k": Rule(
        "same_k",
        "k_SPB2 = k_rig",
        "the Rayleigh constant (dissipation torque per unit joint rate) is a property of the "
        "hardware that does not change with scale; what the thesis did (k = 9 on rig and SPB2)",
    ),
    "same_zeta": Rule(
        "same_zeta",
        "zeta_SPB2(k_SPB2) = zeta_rig(k_rig) for the dominant pitch mode "
        "(first order: k_SPB2 = k_rig J_SPB2 w_SPB2 / (J_rig w_rig))",
        "the same fraction of the pitch mode's energy is lost per cycle (a loss factor of the "
        "suspension's material, as for hysteretic damping in ropes and cables)",
    ),
    "inertia_scaled": Rule(
        "inertia_scaled",
        "k_SPB2 = k_rig J_SPB2 / J_rig (J: pitch-mode inertia)",
        "the dissipation grows in proportion to the inertia it damps (pivot and cable friction "
        "proportional to the load carried): the pitch mode decays with the same time constant",
    ),
}
RULE_NAMES = tuple(RULES)


def check_rule(rule: str) -> str:
    if rule not in RULES:
        raise FlightTrainError(f"--rule: unknown transfer rule {rule!r}; use one of {list(RULES)}")
    return rule


# ----------------------------------------------------------------------------- pitch modes


@dataclasses.dataclass(frozen=True)
class PitchMode:
    """The dominant pitch mode of a system (exact mode, undamped quantities).

    ``omega`` rad/s, ``period_s`` s, ``inertia`` (J) kg m^2; ``k_grid``/``zeta_grid``
    the damping ratio of the damped eigenvalue at each Rayleigh k (N m s), for the
    exact ``same_zeta`` rule.
    """

    system: str
    omega: float
    inertia: float
    k_grid: np.ndarray
    zeta_grid: np.ndarray

    @property
    def period_s(self) -> float:
        return 2 * np.pi / self.omega

    def zeta(self, k):
        """Damping ratio of the mode at Rayleigh constant ``k`` (array OK, JAX)."""
        return jnp.exp(jnp.interp(jnp.log(k), jnp.log(self.k_grid), jnp.log(self.zeta_grid)))

    def k_for_zeta(self, zeta):
        """The Rayleigh constant that gives the mode damping ratio ``zeta`` (JAX)."""
        return jnp.exp(jnp.interp(jnp.log(zeta), jnp.log(self.zeta_grid), jnp.log(self.k_grid)))


#: k grid for the damping-ratio tables (N m s): log-spaced, fine enough that log-log
#: interpolation of the smooth, nearly linear zeta(k) is exact to < 1e-6 relative
K_GRID = np.logspace(-3, 6, 901)
#: the tables stop where the pitch mode is this heavily damped (beyond any plausible k)
ZETA_MAX = 0.5


def damped_pitch_zeta(system: FlightTrain, k: float, omega: float) -> float:
    """``-Re(lam)/|lam|`` of the damped eigenvalue nearest ``i omega`` at Rayleigh ``k``."""
    a, _ = linearise(system.replace(rayleigh_k=float(k))).state_matrices()
    lam = np.linalg.eigvals(np.asarray(a))
    lam = lam[lam.imag > 0]
    near = lam[np.argmin(np.abs(lam - 1j * omega))]
    return float(-near.real / abs(near))


def pitch_mode(system: FlightTrain) -> PitchMode:
    """Dominant pitch mode of ``system``: frequency, pitch-mode inertia, zeta(k) table."""
    lin = linearise(system)
    idx, omega = dominant_pitch_mode(system, "exact", lin)
    _, shapes = undamped_modes(lin)
    phi = np.asarray(shapes)[:, int(idx)]  # mass-normalised: phi^T M0 phi = 1
    inertia = float(1.0 / np.dot(phi, phi))
    omega = float(omega)
    # the damped eigenvalues follow from A(k) = A0 - k [[0, 0], [0, M0^-1]]
    a0, _ = lin.state_matrices()
    a0 = np.asarray(a0)
    n = lin.n_dof
    m_inv = np.linalg.inv(np.asarray(lin.mass))
    k_sys = float(system.rayleigh_k)
    base = a0.copy()
    base[n:, n:] += k_sys * m_inv  # remove the system's own damping
    zeta, prev = [], 1j * omega
    for k in K_GRID:  # follow the eigenvalue continuously from the undamped i omega
        a = base.copy()
        a[n:, n:] -= k * m_inv
        lam = np.linalg.eigvals(a)
        near = lam[np.argmin(np.abs(lam - prev))]
        if near.imag <= 0:
            break
        z = -near.real / abs(near)
        if zeta and z <= zeta[-1] or z > ZETA_MAX:
            break
        zeta.append(z)
        prev = near
    k_grid, zeta = K_GRID[: len(zeta)], np.asarray(zeta)
    return PitchMode(
        system=system.name, omega=omega, inertia=inertia, k_grid=k_grid, zeta_grid=zeta
    )


def transfer_k(k_rig, rule: str, rig: PitchMode, target: PitchMode):
    """The target's Rayleigh constant (N m s) for the rig's ``k_rig`` (array OK, JAX)."""
    check_rule(rule)
    k_rig = jnp.asarray(k_rig, dtype=float)
    if rule == "same_k":
        return k_rig
    if rule == "inertia_scaled":
        return k_rig * (target.inertia / rig.inertia)
    return target.k_for_zeta(rig.zeta(k_rig))


# ----------------------------------------------------------------------------- calibrations


@dataclasses.dataclass(frozen=True)
class Calibrated:
    """One suspension's calibrated k (N m s) and torque factor, with their covariance.

    ``cov`` is 2x2 over ``(k, f)`` in external units (the fit's HAC covariance when
    available); ``source`` says where the numbers came from.
    """

    suspension: str
    k: float
    f: float
    cov: np.ndarray
    source: str = ""
    names: tuple[str, str] = ("rayleigh_k", "torque_factor")

    @property
    def stderr(self) -> tuple[float, float]:
        return float(np.sqrt(self.cov[0, 0])), float(np.sqrt(self.cov[1, 1]))


def _param_name(names, base: str, suspension: str) -> str:
    per = f"{base}_{suspension}"
    if per in names:
        return per
    if base in names:
        return base
    raise FlightTrainError(
        f"calibration: no parameter {per!r} or {base!r} (has {sorted(names)}); fit the "
        f"{suspension} suspension first"
    )


def calibrated(
    calibration: Mapping[str, Any] | Any, suspension: str = DEFAULT_SUSPENSION, source: str = ""
) -> Calibrated:
    """The ``(k, f)`` of ``suspension`` from a `flighttrain.fit.FitResult` or the content
    of a ``calibration.json`` (`flighttrain.fit.calibration_dict`)."""
    if hasattr(calibration, "global_covariance"):  # a FitResult
        names, cov = calibration.global_covariance(hac=True)
        params = calibration.parameters
    else:
        if "parameters" not in calibration:
            raise FlightTrainError(
                f"{source or 'calibration'}: no 'parameters' (not a "
                "calibration.json written by `flighttrain fit`?)"
            )
        params = calibration["parameters"]
        cov_d = calibration.get("covariance")
        if cov_d and "names" in cov_d:
            names, cov = list(cov_d["names"]), np.asarray(cov_d["matrix"], dtype=float)
        else:  # no covariance: independent errors
            names = list(params)
            cov = np.diag([float(params[n].get("stderr", 0.0)) ** 2 for n in names])
    kn = _param_name(params, "rayleigh_k", suspension)
    fn = _param_name(params, "torque_factor", suspension)
    idx = [names.index(kn), names.index(fn)]
    sub = np.asarray(cov, dtype=float)[np.ix_(idx, idx)]
    return Calibrated(
        suspension=suspension,
        k=float(params[kn]["value"]),
        f=float(params[fn]["value"]),
        cov=sub,
        source=source,
        names=(kn, fn),
    )


# ----------------------------------------------------------------------------- transfer


@dataclasses.dataclass(frozen=True)
class Transfer:
    """The target system with the transferred k, the torque factor, and how they came."""

    rule: str
    system: FlightTrain
    torque_factor: float
    k_rig: float
    k_target: float
    rig_mode: PitchMode
    target_mode: PitchMode
    calibration: Calibrated

    def as_dict(self) -> dict:
        r = RULES[self.rule]
        return dict(
            rule=self.rule,
            formula=r.formula,
            assumption=r.assumption,
            suspension=self.calibration.suspension,
            rig_rayleigh_k=self.k_rig,
            rayleigh_k=self.k_target,
            torque_factor=self.torque_factor,
            rig_pitch_mode=dict(
                system=self.rig_mode.system,
                period_s=self.rig_mode.period_s,
                inertia_kgm2=self.rig_mode.inertia,
                damping_ratio=float(self.rig_mode.zeta(self.k_rig)),
            ),
            target_pitch_mode=dict(
                system=self.target_mode.system,
                period_s=self.target_mode.period_s,
                inertia_kgm2=self.target_mode.inertia,
                damping_ratio=float(self.target_mode.zeta(self.k_target)),
            ),
        )


def transfer(
    calibration,
    system: str | FlightTrain = "spb2",
    rule: str = DEFAULT_RULE,
    suspension: str = DEFAULT_SUSPENSION,
    rig_system: FlightTrain | None = None,
    modes: tuple[PitchMode, PitchMode] | None = None,
) -> Transfer:
    """Carry ``suspension``'s calibrated k and torque factor to ``system`` under ``rule``.

    **Arguments:** `calibration` a `FitResult`, a ``calibration.json`` dict or a
    `Calibrated`; `system` the target (name, TOML path or `FlightTrain`); `rule` one of
    `RULES`; `rig_system` the rig's model (default the built-in of ``suspension``);
    `modes` precomputed ``(rig, target)`` `PitchMode`s.

    **Returns:** a `Transfer`; its ``system`` carries the transferred ``rayleigh_k``,
    and scenarios are to be scaled by its ``torque_factor`` (`Scenario.scale_torque`).
    """
    check_rule(rule)
    cal = (
        calibration if isinstance(calibration, Calibrated) else calibrated(calibration, suspension)
    )
    target = load_system(system) if not isinstance(system, FlightTrain) else system
    rig = rig_system if rig_system is not None else load_system(cal.suspension)
    rig_mode, target_mode = modes if modes is not None else (pitch_mode(rig), pitch_mode(target))
    k_t = float(transfer_k(cal.k, rule, rig_mode, target_mode))
    return Transfer(
        rule=rule,
        system=target.replace(rayleigh_k=k_t),
        torque_factor=cal.f,
        k_rig=cal.k,
        k_target=k_t,
        rig_mode=rig_mode,
        target_mode=target_mode,
        calibration=cal,
    )


def transfer_all(
    calibration, system: str | FlightTrain = "spb2", suspension: str = DEFAULT_SUSPENSION
) -> dict[str, Transfer]:
    """`transfer` under every rule (one pitch-mode analysis shared by all)."""
    cal = (
        calibration if isinstance(calibration, Calibrated) else calibrated(calibration, suspension)
    )
    target = load_system(system) if not isinstance(system, FlightTrain) else system
    modes = (pitch_mode(load_system(cal.suspension)), pitch_mode(target))
    return {r: transfer(cal, target, r, modes=modes) for r in RULES}
