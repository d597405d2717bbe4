"""Physics checks against analytic and independent results, with explicit tolerances."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flighttrain import lagrangian as lg
from flighttrain import linear, torque
from flighttrain import simulate as sim
from flighttrain import trajectory as tj
from flighttrain.systems import system_from_dict

from .conftest import MODES, SYSTEMS


def _random_states(system, n, seed):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield (
            jnp.asarray(rng.normal(0, 0.3, system.n_dof)),
            jnp.asarray(rng.normal(0, 0.5, system.n_dof)),
            jnp.asarray(rng.normal(0, 1.0, 3)),
        )


@pytest.mark.parametrize("name", SYSTEMS)
@pytest.mark.parametrize("mode", MODES)
def test_fast_mass_matrix_equals_hessian(systems, name, mode):
    """M = sum J^T m J + J_w^T I J_w agrees with jax.hessian of T in qdot."""
    s = systems[name]
    for q, _, _ in _random_states(s, 5, 1):
        fast = lg.mass_matrix(s, q, mode)
        ref = lg.mass_matrix_reference(s, q, mode)
        np.testing.assert_allclose(fast, ref, rtol=1e-12, atol=1e-12 * float(jnp.max(ref)))


@pytest.mark.parametrize("name", SYSTEMS)
@pytest.mark.parametrize("mode", MODES)
def test_fast_eom_equals_textbook_autodiff(systems, name, mode):
    """The velocity-product EOM equal the Euler-Lagrange form by plain autodiff of L."""
    s = systems[name]
    fast = jax.jit(lambda q, qd, tau: lg.accelerations(s, q, qd, tau, mode))
    ref = jax.jit(lambda q, qd, tau: lg.accelerations_reference(s, q, qd, tau, mode))
    for q, qd, tau in _random_states(s, 20, 2):
        a, b = fast(q, qd, tau), ref(q, qd, tau)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(b))),
                                   err_msg=f"{name}/{mode} q={q} qd={qd}")


def _tiny_inertia(desc):
    desc = dict(desc)
    desc["payload"] = dict(desc["payload"], inertia_com=[[1e-9, 0, 0], [0, 1e-9, 0], [0, 0, 1e-9]])
    return desc


QUAD = dict(
    name="pendulum", rayleigh_k=0.0, g=9.8,
    joints=[dict(type="universal")],
    payload=dict(mass=51.0, inertia_com=[[15.467, 0, 0], [0, 19.666, 0], [0, 0, 18.987]],
                 com_offset=[0.0, 0.0, -4.11]),
)
DOUBLE = dict(
    name="double", rayleigh_k=0.0, g=9.8,
    joints=[dict(type="spherical", length=3.2, mass=0.33), dict(type="universal")],
    payload=dict(mass=51.0, inertia_com=[[1e-9, 0, 0], [0, 1e-9, 0], [0, 0, 1e-9]],
                 com_offset=[0.0, 0.0, -0.58]),
)


def _omegas(system, mode="exact"):
    omega, _ = linear.undamped_modes(linear.linearise(system, mode))
    return np.sort(np.asarray(omega))


def test_simple_pendulum_frequency():
    s = system_from_dict(_tiny_inertia(QUAD))
    omega = _omegas(s)
    np.testing.assert_allclose(omega, np.sqrt(9.8 / 4.11), rtol=1e-6)


def test_physical_pendulum_frequency():
    """Pitch sqrt(m g d / I_pivot) with I_pivot = I_yy + m d^2; roll with I_xx."""
    s = system_from_dict(QUAD)
    m, g, d = 51.0, 9.8, 4.11
    expected = np.sort([np.sqrt(m * g * d / (19.666 + m * d**2)),
                        np.sqrt(m * g * d / (15.467 + m * d**2))])
    np.testing.assert_allclose(_omegas(s), expected, rtol=1e-6)


def test_thesis_mode_counts_md2_twice():
    """Thesis mode's pitch frequency is sqrt(m g L / (I + 2 L^2 m)) (thesis eq. 3.18)."""
    s = system_from_dict(QUAD)
    m, g, d = 51.0, 9.8, 4.11
    expected = np.sort([np.sqrt(m * g * d / (19.666 + 2 * m * d**2)),
                        np.sqrt(m * g * d / (15.467 + 2 * m * d**2))])
    np.testing.assert_allclose(_omegas(s, "thesis"), expected, rtol=1e-6)


def test_double_pendulum_two_modes():
    """Two point masses in a plane: the textbook pair of double-pendulum frequencies."""
    s = system_from_dict(DOUBLE)
    m1, m2, l1, l2, g = 0.33, 51.0, 3.2, 0.58, 9.8
    mt = m1 + m2
    root = np.sqrt(mt * (mt * (l1 + l2) ** 2 - 4 * m1 * l1 * l2))
    w2 = g / (2 * m1 * l1 * l2) * (mt * (l1 + l2) + np.array([-root, root]))
    omega = _omegas(s)
    osc = omega[omega > 1e-3]  # drop the free yaw
    # pitch and roll planes give the same pair
    np.testing.assert_allclose(osc, np.repeat(np.sqrt(w2), 2), rtol=1e-6)


def _energy_case(system, mode):
    n = system.n_dof
    q0 = jnp.zeros(n).at[system.pitch_index].set(np.deg2rad(5.0))
    q0 = q0.at[0].set(np.deg2rad(5.0)).at[1].add(np.deg2rad(3.0))
    qd0 = jnp.zeros(n)
    if system.yaw_index is not None:
        qd0 = qd0.at[system.yaw_index].set(0.02)
    return q0, qd0


@pytest.mark.slow
@pytest.mark.parametrize("name", SYSTEMS)
@pytest.mark.parametrize("mode", MODES)
def test_energy_conserved_without_damping(systems, name, mode):
    """Undamped, unforced, from a 5 deg tilt, over 100 periods of the slowest mode."""
    s = systems[name].replace(rayleigh_k=0.0)
    omega = _omegas(s, mode)
    period = 2 * np.pi / omega[omega > 1e-6 * omega.max()].min()
    t_end = 100 * period
    sc = torque.make_scenario(
        "free", [dict(t_on=1.0, accel_s=0.0, accel_torque=(0, 0, 0), constant_s=0.0, decel_s=0.0)],
        t_end=t_end,
    )
    q0, qd0 = _energy_case(s, mode)
    ts = np.linspace(0, t_end, 201)
    tight = sim.SolverConfig(rtol=1e-12, atol=1e-14)
    traj = sim.simulate(s, sc, mode=mode, ts=ts, y0=(q0, qd0), config=tight)
    energy = jax.vmap(lambda q, qd: lg.energy(s, q, qd, mode))(traj.q, traj.qdot)
    v_rest = lg.potential_energy(s, jnp.zeros(s.n_dof))
    scale = float(energy[0] - v_rest)  # the oscillation's energy
    drift = np.max(np.abs(np.asarray(energy - energy[0]))) / scale
    assert drift < 1e-8, f"{name}/{mode}: relative energy drift {drift:.2e}"


def _small_scale(system, rpm, target_deg=0.01):
    sc = torque.smallscale_scenario(rpm, after_off_s=40.0)
    return sc


@pytest.mark.parametrize("name", SYSTEMS)
@pytest.mark.parametrize("mode", MODES)
def test_nonlinear_matches_linear_at_small_amplitude(systems, name, mode):
    """At 0.01 deg amplitude the diffrax solve and the exact linear response agree."""
    s = systems[name]
    sc = torque.spb2_scenario("pm6", free_s=60.0) if name == "spb2" else _small_scale(s, 20)
    sc = sc.scale_torque(1.0)
    probe = linear.linear_trajectory(s, sc, jnp.linspace(0, float(sc.t_end), 50), mode=mode)
    start, _ = tj.start_stop_pp_deg(probe)
    sc = sc.scale_torque(0.01 / float(start[0]))
    ts = jnp.linspace(0, float(sc.t_end), 400)
    nl = sim.simulate(s, sc, mode=mode, ts=ts)
    li = linear.linear_trajectory(s, sc, ts, mode=mode)
    for a, b, what in zip(tj.start_stop_pp_deg(nl), tj.start_stop_pp_deg(li), ("start", "stop")):
        np.testing.assert_allclose(a, b, rtol=1e-4, err_msg=f"{name}/{mode} {what} P-P")
    assert abs(float(tj.start_stop_pp_deg(nl)[0][0]) - 0.01) < 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("name,scenario", [("quad", 20), ("single", 20), ("spb2", "pm6")])
def test_pp_converged_in_rtol(systems, name, scenario):
    """Halving rtol (and atol) changes start and stop P-P by < 1e-6 relative."""
    s = systems[name]
    sc = torque.spb2_scenario(scenario) if name == "spb2" else torque.smallscale_scenario(scenario)
    ts = np.linspace(0, float(sc.t_end), 101)
    base = sim.simulate(s, sc, ts=ts)
    half = sim.simulate(s, sc, ts=ts, config=sim.SolverConfig(rtol=5e-11, atol=5e-13))
    for a, b in zip(tj.start_stop_pp_deg(base), tj.start_stop_pp_deg(half)):
        np.testing.assert_allclose(a, b, rtol=1e-6)


def test_linear_response_matches_matrix_exponential(systems):
    """The modal closed form equals expm of the augmented state matrix over a segment."""
    s = systems["single"]
    lin = linear.linearise(s)
    a, g = lin.state_matrices()
    sc = torque.smallscale_scenario(20)
    t = jnp.array([20.3, 20.5, 33.0])
    q, qd = linear.linear_response(s, sc, t, lin=lin)
    n = a.shape[0]
    aug = jnp.zeros((n + 3, n + 3)).at[:n, :n].set(a).at[:n, n:].set(g)
    tau = sc.torques()[1]
    x_020 = jnp.zeros(n)
    x = jax.scipy.linalg.expm(aug * 0.3) @ jnp.concatenate([x_020, tau])
    np.testing.assert_allclose(jnp.concatenate([q[0], qd[0]]), x[:n], rtol=1e-9, atol=1e-14)
    x05 = jax.scipy.linalg.expm(aug * 0.5) @ jnp.concatenate([x_020, tau])
    x33 = jax.scipy.linalg.expm(a * 12.5) @ x05[:n]
    np.testing.assert_allclose(jnp.concatenate([q[2], qd[2]]), x33, rtol=1e-8, atol=1e-14)


def test_thesis_spb2_torque_in_listing_order(systems):
    """Thesis mode puts Table 5.1's pitch value on phi2 (Listing A.3's phi2F)."""
    s = systems["spb2"]
    q = jnp.zeros(s.n_dof)
    tau = jnp.asarray(torque.triple_to_body(torque.SPB2_ACCEL_TRIPLE))
    qg = lg.generalized_torque(s, q, tau, "thesis")
    assert float(qg[s.roll_index]) == pytest.approx(16.3)
    assert float(qg[s.pitch_index]) == pytest.approx(-4.22)
    qe = lg.generalized_torque(s, q, tau, "exact")
    assert float(qe[s.pitch_index]) == pytest.approx(16.3)


def test_vmap_over_parameters(systems):
    """A batch of damping constants solves in one vmapped call, equal to single solves."""
    s = systems["quad"]
    sc = torque.smallscale_scenario(20, after_off_s=10.0)
    ts = jnp.linspace(0, float(sc.t_end), 50)
    ks = jnp.array([5.0, 9.0, 15.0])

    def one(k):
        return sim.solve(s.replace(rayleigh_k=k), sc, ts).q[:, s.pitch_index]

    batch = eqx.filter_jit(jax.vmap(one))(ks)
    for i, k in enumerate(ks):
        np.testing.assert_allclose(batch[i], eqx.filter_jit(one)(k), rtol=1e-9, atol=1e-14)
