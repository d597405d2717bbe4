"""`flighttrain.solve`: one entry (`respond`), engines as small modules, one modal kernel.

The engines must give the numbers of the public entry points they serve (the old paths
re-export the same objects), and the one modal kernel must equal its Taylor sums."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from flighttrain import drive, forward, linear, load_system, simulate, solve, torque
from flighttrain.solve import closed_form, forced, ode


@pytest.fixture(scope="module")
def case():
    system = load_system("quad")
    scenario = drive.smallscale_scenario(20, after_off_s=10.0)
    ts = jnp.linspace(0.0, float(scenario.t_end), 801)
    return system, scenario, ts


def test_old_paths_are_the_same_objects():
    assert linear.linear_response is closed_form.linear_response
    assert linear.linear_trajectory is closed_form.linear_trajectory
    assert forward.Input is drive.Input and torque.Scenario is drive.Scenario
    assert forward.linear_pitch is closed_form.linear_pitch
    assert forward.linear_pitch_forced is forced.linear_pitch_forced
    assert forward.diffrax_pitch is ode.diffrax_pitch
    assert simulate.solve is ode.solve and simulate.SolverConfig is ode.SolverConfig
    assert simulate.check_result is ode.check_result


def test_closed_form_engine_is_linear_response(case):
    system, scenario, ts = case
    q, qd = linear.linear_response(system, scenario, ts)
    r = solve.respond(system, scenario, ts)
    np.testing.assert_array_equal(r.q, q)
    np.testing.assert_array_equal(r.qdot, qd)
    np.testing.assert_array_equal(r.pitch, q[:, system.pitch_index])


def test_pitch_only_engine_is_linear_pitch(case):
    system, scenario, ts = case
    inp = drive.Input.from_scenario(scenario)
    coords = forward.pitch_subspace(system)
    engine = solve.ClosedForm(pitch_only=True, coords=coords)
    got = solve.respond(system, inp, ts, engine).pitch
    np.testing.assert_array_equal(got, forward.linear_pitch(system, inp, ts, coords=coords))
    # the real-arithmetic pitch agrees with the complex kernel's
    q, _ = linear.linear_response(system, scenario, ts)
    np.testing.assert_allclose(got, q[:, system.pitch_index], rtol=0, atol=1e-12)


def _modal_case(name: str, k: float, n_times: int):
    """``(system, input, coords, times, restricted linear model, rest state)`` of a
    system at Rayleigh ``k``: the SPB2 pm6 move on every coordinate, or a rig's 20 rpm
    run on its pitch subspace."""
    system = load_system(name).replace(rayleigh_k=k)
    scenario = (drive.spb2_scenario("pm6") if name == "spb2"
                else drive.smallscale_scenario(20, after_off_s=10.0))
    coords = None if name == "spb2" else forward.pitch_subspace(system)
    ts = jnp.linspace(0.0, float(scenario.t_end), n_times)
    lin = linear.linearise(system)
    view, x0, _ = closed_form.restrict(system, lin, jnp.zeros(2 * lin.n_dof), coords)
    return system, drive.Input.from_scenario(scenario), coords, ts, view, x0


@pytest.mark.parametrize(
    "name, k, folded",
    [("quad", 1.0, True), ("single", 0.05, True), ("quad", 1e4, False),
     ("single", 1e3, False), ("spb2", 30.0, False)],
)
def test_folded_conjugate_pairs_give_the_same_pitch_and_derivative(name, k, folded):
    """Each conjugate pair summed once (`fold_conjugates`) against every term: equal to
    roundoff, derivative along k included, both when every eigenvalue is complex (the
    folded branch) and when one is real (every term: past critical damping, quad at
    k = 1e4 and single at 1e3 N m s, or SPB2's yaw without stiffness), where folding
    would drop or double a real mode's term. Which case holds is checked from the
    eigenvalues themselves."""
    import jax

    system, inp, coords, ts, view, _ = _modal_case(name, k, 1201)
    lam = linear.modal_decomposition(view)[0]
    assert bool(2 * jnp.sum(jnp.imag(lam) > 0) == lam.shape[0]) is folded

    def pitch(kk, fold):
        return forward.linear_pitch(system.replace(rayleigh_k=kk), inp, ts, coords=coords,
                                    fold_conjugates=fold)

    every, d_every = jax.jvp(lambda kk: pitch(kk, False), (k,), (1.0,))
    fold, d_fold = jax.jvp(lambda kk: pitch(kk, True), (k,), (1.0,))
    scale, d_scale = float(jnp.max(jnp.abs(every))), float(jnp.max(jnp.abs(d_every)))
    np.testing.assert_allclose(fold, every, rtol=0, atol=1e-14 * scale)
    np.testing.assert_allclose(d_fold, d_every, rtol=0, atol=1e-14 * d_scale)


@pytest.mark.parametrize("name, k, fold", [("quad", 1.0, True), ("single", 0.05, False),
                                          ("quad", 1e4, True), ("spb2", 30.0, True)])
def test_real_outputs_of_every_row_are_the_complex_states(name, k, fold):
    """`closed_form.real_outputs` with the eigenvectors as rows (the forced engine's
    linear states on its grid) against the complex kernel's states `modal_states` times
    the eigenvectors, with and without summing conjugate pairs once (folded: also where
    an eigenvalue is real, quad at k = 1e4 and SPB2's free yaw, where the sum falls back
    to every term)."""
    _, inp, _, ts, view, x0 = _modal_case(name, k, 601)
    lam, vecs, vecs_inv, g_modal = linear.modal_decomposition(view)
    starts = closed_form.segment_starts(lam, g_modal, inp, vecs_inv @ x0.astype(vecs.dtype))
    ref = np.real(np.asarray(closed_form.modal_states(lam, starts, inp.edges, ts) @ vecs.T))
    got = np.asarray(closed_form.real_outputs(lam, vecs, starts, inp.edges, ts, fold))
    assert got.shape == ref.shape == (ts.shape[0], vecs.shape[0])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))


def test_kernel_takes_a_slope(case):
    """A ramped torque through the modal kernel (all coordinates) against the pitch-only
    closed form, which sums the same terms in another order."""
    system, scenario, ts = case
    inp = drive.Input.from_scenario(scenario).split(1, 20.2, slope_after=jnp.array([0.0, 0.4, 0.0]))
    q, _ = closed_form.linear_response(system, inp, ts)
    pitch = forward.linear_pitch(system, inp, ts)
    scale = float(jnp.max(jnp.abs(pitch)))
    np.testing.assert_allclose(q[:, system.pitch_index], pitch, rtol=0, atol=1e-11 * scale)


def test_forced_engine_is_linear_pitch_forced(case):
    system, scenario, ts = case
    inp = drive.Input.from_scenario(scenario)
    coords = forward.pitch_subspace(system)

    def friction(q, qd):
        return -1e-3 * jnp.tanh(qd / 1e-3)

    want = forward.linear_pitch_forced(system, inp, ts, None, friction, coords=coords)
    got = solve.respond(system, inp, ts, solve.Forced(friction, coords=coords)).pitch
    np.testing.assert_array_equal(got, want)


def test_ode_engine_is_solve(case):
    system, scenario, ts = case
    traj = simulate.solve(system, scenario, ts)
    r = solve.respond(system, scenario, ts, solve.ODE())
    np.testing.assert_array_equal(r.q, traj.q)
    assert int(r.result) == 0
    # and the closed form is the linearisation of the same motion (~1e-5 deg here)
    lin = solve.respond(system, scenario, ts).pitch
    assert float(jnp.max(jnp.abs(jnp.rad2deg(lin - r.pitch)))) < 1e-4


def _phi_series(x: complex, k: int) -> complex:
    """``sum_j x^j / (j + k)!`` to convergence: phi_k(lam, dt) = dt^k times this."""
    term, total, j = 1.0 / math.factorial(k), 0.0, 0
    while abs(term) > 1e-30:
        total += term
        j += 1
        term *= x / (j + k)
    return total


@pytest.mark.parametrize("lam", [0.0, -0.3, 2.0 + 5.0j, -1e-3 + 0.7j])
def test_exp_phi_is_its_taylor_sum(lam):
    """The phi functions equal their Taylor sums down to |lam dt| = 1e-3: phi1 to 1e-12
    relative, phi2 to 1e-9 (its closed form loses ~1e-16/|x|^2 to cancellation there);
    an eigenvalue of zero gives the limits dt and dt^2/2."""
    scale = abs(lam) if lam != 0 else 1.0
    for dt in (1e-3 / scale, 0.1 / scale, 0.5):
        _, p1, p2 = closed_form.exp_phi(jnp.asarray(lam, dtype=complex), jnp.asarray(dt))
        x = complex(lam) * dt
        assert abs(complex(p1) - dt * _phi_series(x, 1)) <= 1e-12 * dt
        assert abs(complex(p2) - dt**2 * _phi_series(x, 2)) <= 1e-9 * dt**2
