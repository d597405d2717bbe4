"""System descriptions: the built-ins load; every invalid description names its field."""

import copy

import numpy as np
import pytest

from flighttrain import FlightTrainError, load_system
from flighttrain.systems import load_system_toml, system_from_dict

GOOD = dict(
    name="t", rayleigh_k=9.0, g=9.8,
    joints=[dict(type="spherical", length=3.2, mass=0.33), dict(type="universal")],
    payload=dict(mass=51.0, inertia_com=[[15.0, 0, 0], [0, 19.0, 0], [0, 0, 18.0]],
                 com_offset=[0.0, 0.0, -0.58]),
)


def test_builtins():
    quad, single, spb2 = (load_system(n) for n in ("quad", "single", "spb2"))
    assert quad.coordinate_names == ("phi1", "tht1")
    assert single.coordinate_names == ("phi1", "tht1", "psi1", "phi2", "tht2")
    assert spb2.n_dof == 5 and spb2.pitch_index == 4
    assert float(spb2.payload_mass) == 1882.01 and float(spb2.arm_lengths[0]) == 75.0
    np.testing.assert_allclose(spb2.com_offset, [0, 0, -4.37])
    np.testing.assert_allclose(spb2.thesis_pat_vector, [-0.01, 0.22, 4.37])
    assert float(spb2.inertia_com[1, 1]) == 2852.67
    assert spb2.thesis_torque_order == "listing" and quad.thesis_torque_order == "axis"


def test_second_ring_switch():
    ring = load_system("spb2", second_ring=True)
    assert ring.n_dof == 7
    np.testing.assert_allclose(ring.arm_lengths, [37.5, 37.5])
    assert ring.coordinate_names == ("phi1", "tht1", "psi1", "phi2", "tht2", "phi3", "tht3")


def _bad(path, value):
    desc = copy.deepcopy(GOOD)
    node = desc
    *parents, last = path
    for key in parents:
        node = node[key]
    if value is KeyError:
        del node[last]
    else:
        node[last] = value
    return desc


@pytest.mark.parametrize(
    "path,value,expected",
    [
        (("payload", "mass"), -1.0, "payload.mass: must be positive"),
        (("payload", "mass"), 0.0, "payload.mass: must be positive"),
        (("joints", 0, "length"), -3.2, "joints[0].length: must be positive"),
        (("joints", 0, "mass"), 0.0, "joints[0].mass: must be positive"),
        (("joints", 0, "type"), "ball", "joints[0].type: unknown joint type 'ball'"),
        (("joints", 1, "type"), "spherical", "joints[1].type: only the top joint can be spherical"),
        (("payload", "inertia_com"), [[15, 1, 0], [0, 19, 0], [0, 0, 18]], "not symmetric"),
        (("payload", "inertia_com"), [[15, 0, 0], [0, -19, 0], [0, 0, 18]],
         "not positive definite"),
        (("payload", "inertia_com"), [[1, 0, 0], [0, 1, 0], [0, 0, 5]], "triangle inequality"),
        (("payload", "inertia_com"), [[1, 0], [0, 1]], "payload.inertia_com: expected shape"),
        (("payload", "mass"), KeyError, "payload.mass: missing field"),
        (("payload", "com_offset"), KeyError, "payload.com_offset: missing field"),
        (("joints", 0, "length"), KeyError, "joints[0].length: missing field"),
        (("rayleigh_k",), KeyError, "rayleigh_k: missing field"),
        (("rayleigh_k",), -1.0, "rayleigh_k: must not be negative"),
        (("payload", "mass"), "heavy", "payload.mass: expected a number"),
        (("joints", 1, "mass"), 2.0, "joints[1].mass: the last joint carries the payload"),
        (("payload", "com_offset"), [0, 0, 0], "payload.com_offset: must not be zero"),
    ],
)
def test_invalid_descriptions_name_the_field(path, value, expected):
    with pytest.raises(FlightTrainError, match=None) as err:
        system_from_dict(_bad(path, value), source="bad.toml")
    assert expected in str(err.value), str(err.value)
    assert str(err.value).startswith("bad.toml: ")


def test_missing_joints_and_bad_toml(tmp_path):
    desc = copy.deepcopy(GOOD)
    del desc["joints"]
    with pytest.raises(FlightTrainError, match="joints: missing field"):
        system_from_dict(desc)
    bad = tmp_path / "broken.toml"
    bad.write_text("name = [unclosed\n")
    with pytest.raises(FlightTrainError, match="broken.toml: not valid TOML"):
        load_system_toml(bad)
    with pytest.raises(FlightTrainError, match="cannot read"):
        load_system_toml(tmp_path / "absent.toml")
    with pytest.raises(FlightTrainError, match="unknown system 'nonesuch'"):
        load_system("nonesuch")
