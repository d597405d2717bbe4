"""The package's autodiff EOM against an independent sympy derivation (benchmarks/peer_scipy).

The peer derives the Lagrangian symbolically from the model description (coordinates,
Ry Rx Rz rotations, point masses, payload inertia, Rayleigh damping, body torque) without
using `flighttrain.lagrangian`; both must give the same accelerations to 1e-9 relative,
and the peer's phase-by-phase scipy DOP853 trajectory must match the diffrax solve.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from benchmarks.peer_scipy import derive, simulate_peer

import flighttrain
from flighttrain.lagrangian import accelerations
from flighttrain.simulate import simulate
from flighttrain.torque import smallscale_scenario

SYSTEMS = ("quad", "single", "spb2")
MODES = ("exact", "thesis")
N_STATES = 20


@pytest.fixture(scope="module")
def peers():
    """Derive each (system, mode) once per module."""
    cache = {}

    def get(name, mode):
        if (name, mode) not in cache:
            system = flighttrain.load_system(name)
            cache[name, mode] = (system, derive(system, mode))
        return cache[name, mode]

    return get


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("name", SYSTEMS)
def test_accelerations_match_sympy(peers, name, mode):
    system, peer = peers(name, mode)
    assert peer.coordinate_names == system.coordinate_names
    n = system.n_dof
    rng = np.random.default_rng([SYSTEMS.index(name), MODES.index(mode), 2024])
    qs = rng.normal(0.0, 0.3, (N_STATES, n))
    qds = rng.normal(0.0, 0.5, (N_STATES, n))
    taus = rng.normal(0.0, 1.0, (N_STATES, 3))
    batched = jax.jit(jax.vmap(lambda q, qd, tau: accelerations(system, q, qd, tau, mode)))
    got = np.asarray(batched(jnp.asarray(qs), jnp.asarray(qds), jnp.asarray(taus)))
    for i in range(N_STATES):
        want = peer.accelerations(qs[i], qds[i], taus[i])
        scale = np.max(np.abs(want))
        np.testing.assert_allclose(
            got[i],
            want,
            rtol=1e-9,
            atol=1e-9 * scale,
            err_msg=(
                f"{name}/{mode} state {i}: q={qs[i].tolist()} qdot={qds[i].tolist()} "
                f"tau={taus[i].tolist()} (package vs sympy qddot)"
            ),
        )


def test_peer_trajectory_matches_simulate_quad(peers):
    system, peer = peers("quad", "exact")
    scenario = smallscale_scenario(20)
    ts = np.arange(0.0, 100.0, 0.5)
    ours = simulate(system, scenario, mode="exact", ts=ts)
    theirs = simulate_peer(peer, scenario, ts)
    assert theirs["n_steps"] > 0
    pitch_ours = np.rad2deg(np.asarray(ours.q)[:, system.pitch_index])
    pitch_peer = np.rad2deg(theirs["q"][:, system.pitch_index])
    assert np.all(np.isfinite(pitch_peer))
    assert np.max(np.abs(pitch_ours)) > 1e-3  # the move does excite the pitch
    diff = np.max(np.abs(pitch_ours - pitch_peer))
    assert diff < 1e-6, f"max |pitch difference| {diff:.3e} deg (diffrax vs scipy DOP853)"
