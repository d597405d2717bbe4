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

  - ``float_air``: the rig's damping (sea-level air, rope and pulley friction) does not
    carry over; at float (about 33 km, air density `FLOAT_DENSITY_KG_M3`, about 0.9 % of
    sea level) the pitch mode is damped by the quadratic drag of the gondola, the cable
    ladder and the stowed parachute only (`FloatAir`, inputs in `FLOAT_AIR`), linearised
    at the predicted pitch amplitude $\Theta$ by equal energy loss per cycle. A strip of
    width $w$, drag coefficient $C_d$, whose velocity per unit modal rate is $u(s)$, loses
    $\tfrac83 c_q |u|^3\omega^2H^3$ per cycle ($c_q = \tfrac12\rho C_d w\,ds$, $H$ the
    modal amplitude), so the mode's damping ratio is
    $\zeta_\mathrm{air} = \tfrac{4}{3\pi} H \sum \int \tfrac12\rho C_d w |u(s)|^3 ds$,
    $H = \Theta/|\phi_\mathrm{pitch}|$ (mass-normalised shape $\phi$); then
    $k_\mathrm{SPB2}$ is the Rayleigh constant that gives the dominant pitch mode that
    damping ratio. It does not depend on $k_\mathrm{rig}$.
  - ``zero_damping``: $k \to 0$ (`ZERO_DAMPING_K`): no dissipation at all, the slowest
    case; the residual swing of the start rings through the whole move.

Every rule is a function of $k_\mathrm{rig}$ (and, for ``float_air``, of the predicted
amplitude) that works on arrays (JAX), so the uncertainty propagation
(`flighttrain.uncertainty`) applies it to each parameter draw.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import jax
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
    """A named damping transfer rule: its formula, the physical assumption behind it and
    its k function ``k(k_rig, rig, target, amplitude_rad)`` -> the target's Rayleigh
    constant (N m s; ``k_rig`` a JAX array, ``rig``/``target`` `PitchMode`s,
    ``amplitude_rad`` the predicted pitch amplitude or None)."""

    name: str
    formula: str
    assumption: str
    k: Callable[..., Any]


#: the Rayleigh constant that stands for k -> 0 (N m s): the damped eigenvalues stay
#: distinct (the modal solution needs it); the p6m90 stop envelope moves by 4e-7
#: (relative) from k = 1e-8 to 1e-6, linearly in k, so at 1e-8 it is within ~4e-9 of k = 0
ZERO_DAMPING_K = 1e-8
#: rules that use the rig's calibrated k (``float_air`` and ``zero_damping`` do not)
RIG_RULES = ("same_k", "same_zeta", "inertia_scaled")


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
    exact ``same_zeta`` rule; below the grid, zeta is linear in k (first order).
    ``air_zeta_per_rad``: the ``float_air`` damping ratio per radian of pitch amplitude
    (`FloatAir.zeta_per_rad`; NaN where `FLOAT_AIR` has no entry for the system).
    """

    system: str
    omega: float
    inertia: float
    k_grid: np.ndarray
    zeta_grid: np.ndarray
    air_zeta_per_rad: float = float("nan")

    @property
    def period_s(self) -> float:
        return 2 * np.pi / self.omega

    def zeta(self, k):
        """Damping ratio of the mode at Rayleigh constant ``k`` (array OK, JAX)."""
        k = jnp.asarray(k, dtype=float)
        k0, z0 = self.k_grid[0], self.zeta_grid[0]
        safe = jnp.maximum(k, k0)
        table = jnp.exp(jnp.interp(jnp.log(safe), jnp.log(self.k_grid), jnp.log(self.zeta_grid)))
        return jnp.where(k < k0, z0 * k / k0, table)

    def k_for_zeta(self, zeta):
        """The Rayleigh constant that gives the mode damping ratio ``zeta`` (JAX)."""
        zeta = jnp.asarray(zeta, dtype=float)
        k0, z0 = self.k_grid[0], self.zeta_grid[0]
        safe = jnp.maximum(zeta, z0)
        table = jnp.exp(jnp.interp(jnp.log(safe), jnp.log(self.zeta_grid), jnp.log(self.k_grid)))
        return jnp.where(zeta < z0, k0 * zeta / z0, table)


# ----------------------------------------------------------------------------- float air

#: air density at 33 km (kg/m^3): US Standard Atmosphere 1976 (T = 231.45 K,
#: p = 748 Pa), 0.92 % of the sea-level 1.225 kg/m^3
FLOAT_DENSITY_KG_M3 = 1.13e-2
#: dynamic viscosity of air at 231 K (Pa s, Sutherland's law), for the Reynolds number
FLOAT_VISCOSITY_PA_S = 1.51e-5


@dataclasses.dataclass(frozen=True)
class Strip:
    """A vertical strip of the flight train that drags in the pitch plane.

    ``link``: 0 for the upper link (positions ``s`` measured down from the balloon's
    joint), 1 for the lower (down from the truck plate); ``top_m``/``bottom_m`` its extent
    (m); ``width_m`` its width facing the motion (m, already times the solidity for open
    structures); ``cd`` its drag coefficient; ``source`` where the numbers come from.
    """

    name: str
    link: int
    top_m: float
    bottom_m: float
    width_m: float
    cd: float
    source: str

    def __post_init__(self):
        if not (self.bottom_m > self.top_m >= 0 and self.width_m > 0 and self.cd > 0):
            raise FlightTrainError(
                f"float-air strip {self.name!r}: needs 0 <= top < bottom, width and cd > 0"
            )


@dataclasses.dataclass(frozen=True)
class FloatAir:
    """Quadratic drag of a flight train's strips at float density (``float_air`` rule)."""

    density_kg_m3: float
    strips: tuple[Strip, ...]

    def strip_velocity(self, strip: Strip, s, shape, system: FlightTrain):
        """Horizontal velocity (m/s) per unit modal rate of points ``s`` of ``strip``:
        small angles, absolute link angles: ``x = L1 tht1 + s tht2`` on the lower link."""
        names = system.coordinate_names
        tht = [shape[names.index(f"tht{i + 1}")] for i in range(len(system.joint_types))]
        if strip.link == 0:
            return s * tht[0]
        lengths = np.asarray(system.arm_lengths, dtype=float)
        return float(np.dot(lengths[: strip.link], tht[: strip.link])) + s * tht[strip.link]

    def drag_sum(self, shape, system: FlightTrain, n: int = 2001) -> dict[str, float]:
        """``int 1/2 rho Cd w |u(s)|^3 ds`` per strip (kg^-1/2: ``u`` is per unit modal
        rate of the mass-normalised shape)."""
        out = {}
        for st in self.strips:
            s = np.linspace(st.top_m, st.bottom_m, n)
            u3 = np.abs(self.strip_velocity(st, s, shape, system)) ** 3
            c_q = 0.5 * self.density_kg_m3 * st.cd * st.width_m  # kg/m^2
            out[st.name] = float(c_q * np.trapezoid(u3, s))
        return out

    def zeta_per_rad(self, shape, pitch_index: int, system: FlightTrain) -> float:
        """zeta_air / Theta (1/rad): ``4/(3 pi) sum(drag) / |phi_pitch|``."""
        total = sum(self.drag_sum(shape, system).values())
        return float(4.0 / (3.0 * np.pi) * total / abs(shape[pitch_index]))


#: EUSO-SPB2's drag strips. ESTIMATES where marked: the thesis gives masses and lengths,
#: not the gondola's or the ladder's outline.
FLOAT_AIR: dict[str, FloatAir] = {
    "spb2": FloatAir(
        density_kg_m3=FLOAT_DENSITY_KG_M3,
        strips=(
            Strip(
                "gondola",
                1,
                4.37 - 1.75,
                4.37 + 1.75,
                3.0,
                1.05,
                "ESTIMATE: a 3 m wide, 3.5 m tall face centred on the payload COM (4.37 m "
                "below the truck plate, Table 5.3); Cd 1.05 of a flat-faced box broadside "
                "(Hoerner, Fluid-Dynamic Drag, 1965)",
            ),
            Strip(
                "ladder",
                0,
                10.0,
                75.0,
                0.15,
                2.0,
                "ESTIMATE: the cable ladder below the parachute to the truck plate (the 75 m "
                "link, thesis section 3.1), 0.5 m wide at solidity 0.3; Cd 2.0 of flat strips",
            ),
            Strip(
                "parachute",
                0,
                0.0,
                10.0,
                1.0,
                1.2,
                "ESTIMATE: the stowed parachute, a 1 m diameter, 10 m column below the "
                "balloon's fitting; Cd 1.2 of a cylinder in cross-flow (subcritical)",
            ),
        ),
    ),
}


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
    air = FLOAT_AIR.get(system.name)
    air_zeta = (
        air.zeta_per_rad(phi, system.pitch_index, system) if air is not None else float("nan")
    )
    return PitchMode(
        system=system.name,
        omega=omega,
        inertia=inertia,
        k_grid=k_grid,
        zeta_grid=zeta,
        air_zeta_per_rad=air_zeta,
    )


# ----------------------------------------------------------------------------- rules


def _same_k(k_rig, rig: PitchMode, target: PitchMode, amplitude_rad=None):
    return k_rig


def _same_zeta(k_rig, rig: PitchMode, target: PitchMode, amplitude_rad=None):
    return target.k_for_zeta(rig.zeta(k_rig))


def _inertia_scaled(k_rig, rig: PitchMode, target: PitchMode, amplitude_rad=None):
    return k_rig * (target.inertia / rig.inertia)


def _float_air(k_rig, rig: PitchMode, target: PitchMode, amplitude_rad=None):
    if amplitude_rad is None or not np.isfinite(target.air_zeta_per_rad):
        raise FlightTrainError(
            f"float_air: needs the predicted amplitude and drag data for {target.system!r} "
            f"(transfer.FLOAT_AIR has {sorted(FLOAT_AIR)})"
        )
    zeta = target.air_zeta_per_rad * jnp.abs(jnp.asarray(amplitude_rad, dtype=float))
    shape = jnp.broadcast_shapes(k_rig.shape, zeta.shape)
    return jnp.broadcast_to(target.k_for_zeta(zeta), shape)


def _zero_damping(k_rig, rig: PitchMode, target: PitchMode, amplitude_rad=None):
    return jnp.full_like(k_rig, ZERO_DAMPING_K)


RULES: dict[str, Rule] = {
    "same_k": Rule(
        "same_k",
        "k_SPB2 = k_rig",
        "the Rayleigh constant (dissipation torque per unit joint rate) is a property of the "
        "hardware that does not change with scale; what the thesis did (k = 9 on rig and SPB2)",
        _same_k,
    ),
    "same_zeta": Rule(
        "same_zeta",
        "zeta_SPB2(k_SPB2) = zeta_rig(k_rig) for the dominant pitch mode "
        "(first order: k_SPB2 = k_rig J_SPB2 w_SPB2 / (J_rig w_rig))",
        "the same fraction of the pitch mode's energy is lost per cycle (a loss factor of the "
        "suspension's material, as for hysteretic damping in ropes and cables)",
        _same_zeta,
    ),
    "inertia_scaled": Rule(
        "inertia_scaled",
        "k_SPB2 = k_rig J_SPB2 / J_rig (J: pitch-mode inertia)",
        "the dissipation grows in proportion to the inertia it damps (pivot and cable friction "
        "proportional to the load carried): the pitch mode decays with the same time constant",
        _inertia_scaled,
    ),
    "float_air": Rule(
        "float_air",
        "zeta_SPB2(k_SPB2) = zeta_air = 4/(3 pi) H sum_strips int 1/2 rho Cd w |u(s)|^3 ds, "
        "H = Theta / |phi_pitch| (quadratic drag of gondola, ladder and stowed parachute at "
        "float density, linearised at the predicted pitch amplitude Theta; inputs in "
        "transfer.FLOAT_AIR)",
        "nothing of the rig's damping (sea-level air, rope and pulley friction) carries over; "
        "at float (~33 km, ~0.9 % of sea-level density) only aerodynamic drag damps the pitch "
        "mode (drag coefficients from high Reynolds number: at the mm/s pitch velocities "
        "Re ~ 1-100 and the true drag is larger, so this rule can understate the damping)",
        _float_air,
    ),
    "zero_damping": Rule(
        "zero_damping",
        "k_SPB2 = 1e-8 N m s (k -> 0; decay time of the pitch mode > 1e12 s)",
        "no dissipation at all: the slowest case, the start's residual swing rings through "
        "the move and adds to the stop at the worst phase",
        _zero_damping,
    ),
}
RULE_NAMES = tuple(RULES)


def transfer_k(k_rig, rule: str, rig: PitchMode, target: PitchMode, amplitude_rad=None):
    """The target's Rayleigh constant (N m s) for the rig's ``k_rig`` (array OK, JAX):
    the rule's own k function (`Rule.k`).

    ``amplitude_rad``: the predicted pitch amplitude (rad, broadcast with ``k_rig``) at
    which ``float_air`` linearises the drag; required by that rule only.
    """
    return RULES[check_rule(rule)].k(jnp.asarray(k_rig, dtype=float), rig, target, amplitude_rad)


def float_air_inputs(target_system: FlightTrain, target: PitchMode, amplitude_rad: float) -> dict:
    """The ``float_air`` rule's inputs and intermediate numbers at one amplitude (rad):
    strips, drag integrals, damping ratio, k, the largest strip speed and its Reynolds
    number (for the page and ``report.json``)."""
    air = FLOAT_AIR[target_system.name]
    lin = linearise(target_system)
    idx, _ = dominant_pitch_mode(target_system, "exact", lin)
    _, shapes = undamped_modes(lin)
    phi = np.asarray(shapes)[:, int(idx)]
    h = amplitude_rad / abs(phi[target_system.pitch_index])
    drags = air.drag_sum(phi, target_system)
    strips = []
    for st in air.strips:
        s = np.linspace(st.top_m, st.bottom_m, 201)
        u_max = float(np.max(np.abs(air.strip_velocity(st, s, phi, target_system))))
        v_max = u_max * target.omega * h
        re = air.density_kg_m3 * v_max * st.width_m / FLOAT_VISCOSITY_PA_S
        strips.append(dict(dataclasses.asdict(st), drag_integral=drags[st.name],
                           max_speed_m_s=v_max, reynolds=re))
    zeta = float(target.air_zeta_per_rad * amplitude_rad)
    return dict(
        density_kg_m3=air.density_kg_m3,
        amplitude_deg=float(np.rad2deg(amplitude_rad)),
        modal_amplitude=float(h),
        strips=strips,
        damping_ratio=zeta,
        rayleigh_k=float(target.k_for_zeta(zeta)),
    )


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
    amplitude_rad: float | None = None,
) -> Transfer:
    """Carry ``suspension``'s calibrated k and torque factor to ``system`` under ``rule``.

    **Arguments:** `calibration` a `FitResult`, a ``calibration.json`` dict or a
    `Calibrated`; `system` the target (name, TOML path or `FlightTrain`); `rule` one of
    `RULES`; `rig_system` the rig's model (default the built-in of ``suspension``);
    `modes` precomputed ``(rig, target)`` `PitchMode`s; `amplitude_rad` the predicted
    pitch amplitude for ``float_air`` (default `predicted_amplitude_rad` of ``pm6`` at
    the calibrated torque factor).

    **Returns:** a `Transfer`; its ``system`` carries the transferred ``rayleigh_k``,
    and scenarios are to be scaled by its ``torque_factor`` (`Scenario.scale_torque`).
    """
    check_rule(rule)
    cal = (
        calibration if isinstance(calibration, Calibrated) else calibrated(calibration, suspension)
    )
    target = load_system(system) if not isinstance(system, FlightTrain) else system
    if rule == "float_air" and amplitude_rad is None:
        amplitude_rad = cal.f * predicted_amplitude_rad(target)
    rig = rig_system if rig_system is not None else load_system(cal.suspension)
    rig_mode, target_mode = modes if modes is not None else (pitch_mode(rig), pitch_mode(target))
    k_t = float(transfer_k(cal.k, rule, rig_mode, target_mode, amplitude_rad))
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


def predicted_amplitude_rad(target: FlightTrain, scenario: str = "pm6") -> float:
    """Half the start P-P pitch (rad) of ``target`` at torque factor 1 and k -> 0: the
    amplitude of the ringing that ``float_air`` linearises the drag at (times the
    torque factor; the start P-P hardly depends on k)."""
    from .drive import spb2_scenario

    pp = _start_pp_deg(target.replace(rayleigh_k=ZERO_DAMPING_K), spb2_scenario(scenario))
    return float(np.deg2rad(float(pp) / 2))


@jax.jit
def _start_pp_deg(system: FlightTrain, scenario):
    from .sweep import response_metrics

    return response_metrics(system, scenario, angles=False)["start_pp_deg"]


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
