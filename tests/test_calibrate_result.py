"""Typed results: `ParamKey` names, and `Calibration.from_json` / `to_json` give back
calibration.json exactly (values, key order) — the golden's and a live fit's."""

import json
import math

import numpy as np
import pytest

from flighttrain.calibrate import Calibration, Estimate, ParamKey
from tests.golden import case


def _golden() -> dict:
    """The golden calibration.json with the run-dependent fields it leaves out (versions,
    wall time) put back in their places."""
    d = json.loads((case.GOLDEN / "calibration.json").read_text(encoding="utf-8"))
    out = {}
    for k, v in d.items():
        if k == "internal_theta":
            out.update(versions={"flighttrain": "0.1.0"}, wall_time_s=1.5)
        out[k] = v
    return out


GOLDEN = _golden()


def test_param_key_names():
    assert str(ParamKey("rayleigh_k", "quad")) == "rayleigh_k_quad"
    assert str(ParamKey("torque_factor")) == "torque_factor"
    assert ParamKey.parse("rayleigh_k_single") == ParamKey("rayleigh_k", "single")
    assert ParamKey.parse("backlash_deg") == ParamKey("backlash_deg")
    assert ParamKey("k").applies_to("quad") and not ParamKey("k", "single").applies_to("quad")
    with pytest.raises(ValueError, match="suspension"):
        ParamKey("rayleigh_k", "triple")


def test_golden_calibration_round_trips_exactly():
    cal = Calibration.from_json(GOLDEN)
    assert cal.to_json() == GOLDEN
    again = Calibration.from_json(json.loads(json.dumps(cal.to_json())))
    assert again.to_json() == cal.to_json()


def test_typed_access():
    cal = Calibration.from_json(GOLDEN)
    keys = list(cal.estimates)
    assert all(isinstance(k, ParamKey) for k in keys)
    assert [str(k) for k in keys] == list(GOLDEN["parameters"])
    quad = cal.for_suspension("quad")
    assert set(quad) == {"rayleigh_k", "torque_factor"}
    e = quad["rayleigh_k"]
    assert isinstance(e, Estimate) and e is cal["rayleigh_k_quad"]
    assert e.value == GOLDEN["parameters"]["rayleigh_k_quad"]["value"]
    assert e.identified == GOLDEN["parameters"]["rayleigh_k_quad"]["identified"]
    np.testing.assert_array_equal(cal.covariance.array, np.array(GOLDEN["covariance"]["matrix"]))
    assert cal.data.sha256 == GOLDEN["data"]["sha256"]
    assert cal.convergence.converged == GOLDEN["convergence"]["converged"]
    assert math.isfinite(cal.identifiability.min_scaled_hessian_eigenvalue)
    with pytest.raises(KeyError, match="no parameter"):
        cal["rayleigh_k_triple"]


def test_recipe_checks_its_choices():
    from flighttrain.calibrate import default_recipe

    for change, match in ((dict(engine="rk4"), "engine"), (dict(initial_state="all"), "initial"),
                          (dict(motor_shift=("on", "mid")), "motor_shift"),
                          (dict(share={"rayleigh_k": "both"}), "share")):
        with pytest.raises(ValueError, match=match):
            default_recipe(**change)
    assert default_recipe(engine="linear").engine == "linear"


@pytest.mark.parametrize("transform", ["log", "linear"])
def test_d_external_is_the_derivative_of_to_external(transform):
    """The delta method's slope (NumPy closed form) against JAX's derivative of
    `ParamSpec.to_external` and a central difference, across the internal range."""
    import jax
    import jax.numpy as jnp

    from flighttrain.calibrate.params import ParamSpec

    spec = ParamSpec("k", 9.0, 0.01, 1000.0, transform)
    for u in (-30.0, -8.0, -1.3, 0.0, 0.4, 2.5, 12.0, 35.0):
        ours = float(spec.d_external(u))
        auto = float(jax.grad(lambda v: spec.to_external(v))(jnp.asarray(u)))
        assert ours == pytest.approx(auto, rel=1e-14, abs=1e-300)
        if abs(u) < 6:  # beyond, the difference of two values near a bound is roundoff
            h = 1e-5
            fd = (float(spec.to_external(u + h)) - float(spec.to_external(u - h))) / (2 * h)
            assert ours == pytest.approx(fd, rel=1e-6)
    assert spec.external_stderr(0.4, 4.0) == pytest.approx(2 * abs(float(spec.d_external(0.4))))
