"""The effects chain (`flighttrain.effects.Chain`, composed by `fit.Model.predict`): an
inactive effect contributes exactly nothing, an active one what the effect's own hooks
give, one compilation serves every subset, and the gradients agree with finite
differences.

One bundled run: tests/data/imu_folder_example, single rope, 20 rpm, trial 1 (the fit's
batch row of it, padding included), with the diagnosis's recipe.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flighttrain import fit, imu
from flighttrain.diagnose import diagnosis_recipe
from flighttrain.effects import LIBRARY, Chain, Effect, ManifestLowpass, Offset, chain
from flighttrain.forward import Input, linear_pitch, linear_pitch_forced

DATA = Path(__file__).parent / "data" / "imu_folder_example"
RUN = "single_20rpm_cw_t1"
NAMES = tuple(LIBRARY)


def sequential_predict(model, g, nu, run, engine="linear"):
    """The reference composition (what `fit.Model.predict` did before the chain): each
    effect's own hooks in turn, in the order of ``model.effects``, then the manifest's
    low-pass and the offset."""
    ext = model.globals_external(g)
    lay, susp = model.layout, model.suspension
    f = ext[lay.physical_name("torque_factor", susp)]
    val = {nm: nu[i] for i, nm in enumerate(lay.nuisance_names[susp])}
    system = model.system.replace(rayleigh_k=ext[lay.physical_name("rayleigh_k", susp)])
    scenario = fit.run_scenario(run, f, *model.motor_shifts(val))
    ctx = fit.EffectContext(run=run, scenario=scenario, torque_factor=f, suspension=susp)
    params = [e.params(ext, susp, val) for e in model.effects]
    inp = Input.from_scenario(scenario)
    for e, p in zip(model.effects, params):
        inp = e.modify_input(inp, p, ctx)
    forces = [(e, p) for e, p in zip(model.effects, params) if e.has_force]
    y0 = model.initial_state(val)
    if forces:
        gen = lambda q, qd: sum(e.generalised_force(system, q, qd, p) for e, p in forces)  # noqa: E731
        pitch = linear_pitch_forced(system, inp, run.t, y0, gen, coords=model.coords)
    else:
        pitch = linear_pitch(system, inp, run.t, y0, coords=model.coords)
    out = jnp.rad2deg(pitch)
    for e, p in zip(model.effects, params):
        out = e.modify_output(out, p, ctx)
    if model.recorder_filter:
        out = ManifestLowpass().modify_output(out, {}, ctx)
    return out + val.get("offset_deg", 0.0)


@eqx.filter_jit
def predict_jit(model, g, nu, run, engine):
    return model.predict(g, nu, run, engine)


sequential_jit = eqx.filter_jit(sequential_predict)


@pytest.fixture(scope="module")
def case():
    dataset = imu.load_folder(DATA)
    recipe = diagnosis_recipe()
    effects = tuple(LIBRARY[n]() for n in NAMES)
    _, lay_b, prob_b, th_b = fit.prepare(dataset, recipe, "single", ())
    _, lay_e, prob_e, th_e = fit.prepare(dataset, recipe, "single", effects)
    row = [r.run_id for r in dataset.select(suspension="single")].index(RUN)
    run = jax.tree.map(lambda x: x[row], prob_e.inputs["single"])
    model_e, model_b = prob_e.models["single"], prob_b.models["single"]
    rng = np.random.default_rng(11)
    g_e, nus = lay_e.split(jnp.asarray(th_e))
    # base nuisance away from zero (shifts, initial modes, offset), effects anywhere
    nu_e = nus["single"][row] + jnp.asarray(rng.normal(0.0, 0.3, lay_e.n_nuisance("single")))
    g_e = g_e + jnp.asarray(rng.normal(0.0, 1.0, lay_e.n_global)).at[:2].set(0.0)
    n_nu_b = lay_b.n_nuisance("single")
    return dict(
        model_e=model_e,
        model_b=model_b,
        lay_e=lay_e,
        run=run,
        g_e=g_e,
        nu_e=nu_e,
        g_b=g_e[: lay_b.n_global],
        nu_b=nu_e[:n_nu_b],
        th_e=jnp.asarray(th_e),
        nus_b=lay_b.split(jnp.asarray(th_b))[1]["single"],
        inputs=prob_e.inputs["single"],
    )


def _off_globals(case):
    """``g`` with every effect's globals at its off values (internal)."""
    lay, g = case["lay_e"], np.array(case["g_e"])
    for eff in case["model_e"].effects:
        for spec in eff.param_specs():
            i = lay.global_names.index(spec.name)
            g[i] = lay.global_specs[i].to_internal(eff.off()[spec.name])
    return jnp.asarray(g)


def test_inactive_effects_contribute_exactly_nothing(case):
    """All eight candidates inactive, at random parameter values: the base model's
    prediction bitwise, on the force-integrating closed form the chain then needs."""
    want = predict_jit(case["model_b"], case["g_b"], case["nu_b"], case["run"], "linear")
    model = case["model_e"].with_active([])
    assert model.chain.engine == "forced"
    got = predict_jit(model, case["g_e"], case["nu_e"], case["run"], "linear")
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_inactive_in_a_batch_of_runs(case):
    """The fit's batched programs (vmap over the suspension's nine runs): all eight
    inactive leave the base model's prediction to 1e-16 deg (the drive candidates'
    zero-length segments change the batched closed form's rounding: measured 2.5e-17 deg,
    where one run at a time is bitwise)."""
    g_e, nus_e = case["lay_e"].split(case["th_e"])
    n_b = case["g_b"].shape[0]
    nus = nus_e["single"].at[:, : case["nu_b"].shape[0]].set(case["nus_b"])
    g = g_e.at[:n_b].set(case["g_b"])

    @eqx.filter_jit
    def batch(model, g, nus, inputs):
        return jax.vmap(lambda nu, run: model.predict(g, nu, run, "linear"))(nus, inputs)

    want = batch(case["model_b"], case["g_b"], case["nus_b"], case["inputs"])
    got = batch(case["model_e"].with_active([]), g, nus, case["inputs"])
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=0, atol=1e-16)


def test_off_values_leave_a_bias_that_the_mask_does_not(case):
    """Held at their off values (per-run drift 0), the candidates together move the
    prediction by a small but nonzero amount (issue 11's bias); inactive, by nothing."""
    base = predict_jit(case["model_b"], case["g_b"], case["nu_b"], case["run"], "linear")
    nu_off = case["nu_e"].at[-1].set(0.0)
    held = predict_jit(case["model_e"], _off_globals(case), nu_off, case["run"], "linear")
    bias = np.max(np.abs(np.asarray(held) - np.asarray(base)))
    assert 1e-6 < bias < 1e-2, bias


@pytest.mark.parametrize("at", ["random", "off", "recorder_filter"])
def test_active_reproduces_the_effects_own_composition(case, at):
    """All active: what each effect's own hooks give in turn (`sequential_predict`), at
    random parameter values, at the off values, and with a 3 Hz recorder filter."""
    g = case["g_e"] if at != "off" else _off_globals(case)
    model, run = case["model_e"], case["run"]
    if at == "recorder_filter":
        model = dataclasses.replace(model, recorder_filter=True)
        run = eqx.tree_at(lambda r: r.lowpass_hz, run, jnp.asarray(3.0))
    want = sequential_jit(model, g, case["nu_e"], run)
    got = predict_jit(model, g, case["nu_e"], run, "linear")
    # to roundoff: the mask's selections make another compiled program (ulps; the
    # recorder filter's recursion accumulates them to ~1e-15 deg)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=0, atol=1e-14)


def test_one_compilation_serves_every_subset(case):
    """All 2^8 subsets through one jitted function (one trace), each subset's prediction
    that of a model holding only its effects (to 1e-15 deg, checked for a few)."""
    traces = []

    @eqx.filter_jit
    def predict(model, g, nu, run):
        traces.append(1)  # Python side effect: runs once per trace
        return model.predict(g, nu, run, "linear")

    model, args = case["model_e"], (case["g_e"], case["nu_e"], case["run"])
    out = {}
    for mask in range(2 ** len(NAMES)):
        names = [n for i, n in enumerate(NAMES) if mask >> i & 1]
        out[mask] = predict(model.with_active(names), *args)
    assert len(traces) == 1
    assert len({np.asarray(v).tobytes() for v in out.values()}) == 2 ** len(NAMES)
    for mask in (0b00000101, 0b00110000, 0b11000001):
        sub = dataclasses.replace(
            model, effects=tuple(e for i, e in enumerate(model.effects) if mask >> i & 1)
        )
        want = predict_jit(sub, *args, "linear")
        # the active effects' selections sit in another program: ulps (all off: bitwise)
        np.testing.assert_allclose(np.asarray(out[mask]), np.asarray(want), rtol=0, atol=1e-15)


@pytest.mark.slow
def test_gradient_matches_central_differences(case):
    """d(sum of squared pitch)/d(internal parameter) of four active candidates (drive,
    recorder, force) with the other four inactive, forward mode against central
    differences (step 1e-5, relative 1e-5); an inactive candidate's parameters have a
    zero derivative."""
    lay = case["lay_e"]
    model = case["model_e"].with_active(
        ["torque_ramp", "backlash", "sensor_lowpass", "coulomb_friction"]
    )
    names = ("rise_s", "edge_shape", "contact_s", "dead_deg", "tau_s", "zeta", "friction_nm")
    idx = jnp.asarray([lay.global_names.index(n) for n in (*names, "brake_nm", "drag_nm_s2")])

    def loss(x):
        g = case["g_e"].at[idx].set(x)
        return jnp.sum(model.predict(g, case["nu_e"], case["run"], "linear") ** 2)

    x0 = case["g_e"][idx]
    grad = np.asarray(jax.jit(jax.jacfwd(loss))(x0))
    f = jax.jit(loss)
    h = 1e-5
    fd = [(f(x0.at[j].add(h)) - f(x0.at[j].add(-h))) / (2 * h) for j in range(len(names))]
    np.testing.assert_allclose(grad[: len(names)], np.asarray(fd), rtol=1e-5, atol=1e-8)
    np.testing.assert_array_equal(grad[len(names) :], 0.0)


def test_engine_in_one_place():
    assert chain().engine == "linear"
    assert chain(LIBRARY["torque_ramp"](), LIBRARY["sensor_lowpass"]()).engine == "linear"
    assert chain(LIBRARY["coulomb_friction"](), LIBRARY["gyro_drift"]()).engine == "forced"

    class Nonlinear(Effect):
        name = "nonlinear_force"
        stage = "force"
        has_force = True

    ch = chain(LIBRARY["quadratic_drag"](), Nonlinear())
    assert ch.engine == "ode"
    assert ch.engine_for("diffrax") == "ode" and chain().engine_for("diffrax") == "ode"
    with pytest.raises(ValueError, match="engine"):
        ch.engine_for("fast")


def test_rate_is_defined_for_every_effect():
    """The per-run parameter's physical value: bounded for the drift, else the identity."""
    for cls in (*LIBRARY.values(), ManifestLowpass, Offset):
        if cls is not LIBRARY["gyro_drift"]:
            assert float(cls().rate(jnp.asarray(0.3))) == 0.3
    drift = LIBRARY["gyro_drift"]()
    assert float(drift.rate(jnp.asarray(1e-7))) == pytest.approx(1e-7, rel=1e-6)
    assert float(drift.rate(jnp.asarray(1.0))) == pytest.approx(drift.max_rate_deg_s)


def test_construction_checks():
    with pytest.raises(ValueError, match="one entry per effect"):
        Chain(effects=(Offset(),), active=jnp.ones(2))
    with pytest.raises(ValueError, match="unknown effects"):
        chain(Offset()).with_active(["torque_ramp"])
    with pytest.raises(ValueError, match="has_force"):
        chain(type("Bad", (Effect,), {"stage": "force"})())
    ch = chain(LIBRARY["torque_ramp"](), LIBRARY["gyro_drift"](), base=[Offset()])
    np.testing.assert_array_equal(np.asarray(ch.with_active(["gyro_drift"]).active), [0, 1])
