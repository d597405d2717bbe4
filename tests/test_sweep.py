"""Sweeps: parameters, metrics against independent computations, sharding, section 5.1."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from flighttrain import linear, load_system, torque
from flighttrain import sweep as sw
from flighttrain import trajectory as tj
from flighttrain.cli import main
from flighttrain.errors import FlightTrainError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def spb2():
    return load_system("spb2")


def test_parse_param():
    name, v = sw.parse_param("rayleigh_k=1:10:4")
    assert name == "rayleigh_k" and np.allclose(v, [1, 4, 7, 10])
    name, v = sw.parse_param("inertia_com[1,1]=2000,3000")
    assert name == "inertia_com[1,1]" and np.allclose(v, [2000, 3000])
    for bad, msg in (
        ("rayleigh_k", "NAME=START:STOP:N"),
        ("bogus=1:2:3", "unknown parameter"),
        ("rayleigh_k=1:2", "NAME=START:STOP:N"),
        ("inertia_com=1:2:2", "a matrix"),
        ("payload_mass[0]=1:2:2", "a scalar"),
        ("rayleigh_k=1:2:0", "at least 1"),
        ("com_offset[5]=1:2:2", "out of range"),
    ):
        with pytest.raises(FlightTrainError, match=msg.replace("[", r"\[")):
            sw.parse_param(bad)
    g = sw.grid([("rayleigh_k", np.array([1.0, 2.0])), ("g", np.array([3.0, 4.0, 5.0]))])
    assert g["rayleigh_k"].tolist() == [1, 1, 1, 2, 2, 2] and g["g"].tolist() == [3, 4, 5] * 2


def test_apply_params_sets_fields(spb2):
    sc = torque.spb2_scenario("pm6")
    s, sc2 = sw.apply_params(
        spb2,
        sc,
        {"inertia_com[0,1]": 7.0, "rayleigh_k": 3.0, "constant_s": 100.0, "torque_scale": 0.5},
    )
    assert float(s.inertia_com[0, 1]) == 7.0 and float(s.inertia_com[1, 0]) == 7.0
    assert float(s.rayleigh_k) == 3.0
    np.testing.assert_allclose(np.asarray(sc2.accel_torque), 0.5 * np.asarray(sc.accel_torque))
    # motor-off follows the new duration and the free motion after the move is kept
    assert float(sc2.motor_off[0]) == pytest.approx(20.0 + 0.5 + 100.0)
    free = float(sc.t_end - sc.edges()[-2])
    assert float(sc2.t_end - sc2.edges()[-2]) == pytest.approx(free)


def test_telescope_model_reproduces_table_5_1(spb2):
    """Euler's equation with the inertia recovered from Table 5.1's acceleration torque
    gives Table 5.1's constant-velocity torque (to its 3 printed digits) and 666.67 s."""
    chk = sw.telescope_check()
    np.testing.assert_allclose(chk["accel"], chk["accel_table"], rtol=1e-12)
    np.testing.assert_allclose(chk["constant"], chk["constant_table"], rtol=6e-3, atol=1e-12)
    assert chk["constant_s"] == pytest.approx(666.67, abs=0.01)
    base = torque.spb2_scenario("pm6")
    _, sc = sw.apply_params(spb2, base, {"telescope_mass": 202.74, "telescope_speed_deg_s": 1.8})
    np.testing.assert_allclose(
        np.asarray(sc.accel_torque), np.asarray(base.accel_torque), rtol=1e-12
    )
    s2, sc3 = sw.apply_params(spb2, base, {"telescope_mass": 101.37, "telescope_speed_deg_s": 6.0})
    np.testing.assert_allclose(
        np.asarray(sc3.accel_torque), 0.5 * 6 / 1.8 * np.asarray(base.accel_torque), rtol=1e-12
    )
    assert float(s2.payload_mass) == pytest.approx(1882.01 - 101.37)
    assert float(sc3.constant_s[0]) == pytest.approx(12.0 / 0.06)


def test_metrics_match_linear_trajectory(spb2):
    """P-P from the metrics equal `trajectory.summary` of a dense linear trajectory; the
    max |pitch| matches the dense one; the settle bound holds on the dense trajectory."""
    sc = torque.spb2_scenario("pm6", free_s=2500.0)
    m = {
        k: float(v)
        for k, v in jax.jit(lambda s, c: sw.response_metrics(s, c, settle_threshold_deg=0.005))(
            spb2, sc
        ).items()
    }
    ts = np.arange(0.0, float(sc.t_end), 0.02)
    traj = jax.jit(lambda s, c, t: linear.linear_trajectory(s, c, t))(spb2, sc, jnp.asarray(ts))
    summ = tj.summary(traj, sc)
    np.testing.assert_allclose(m["start_pp_deg"], summ["start_pp_deg"], rtol=1e-12)
    np.testing.assert_allclose(m["stop_pp_deg"], summ["stop_pp_deg"], rtol=1e-12)
    np.testing.assert_allclose(m["max_abs_pitch_deg"], summ["max_abs_pitch_deg"], rtol=3e-3)
    pitch = np.abs(np.asarray(traj.pitch_deg))
    off = float(sc.motor_off[0])
    for key, thr in (("settle_time_abs_s", 0.005), ("settle_time_s", 0.1 * m["max_abs_pitch_deg"])):
        after = ts >= off + m[key]
        assert np.all(pitch[after] <= thr * (1 + 1e-9)), key
        # and the bound is not loose: the pitch reaches the threshold within 1% of the time
        late = ts >= off + 0.99 * m[key]
        assert np.max(pitch[late]) > 0.9 * thr, key


def test_evaluate_matches_pointwise_and_batch_size(spb2):
    sc = torque.spb2_scenario("pm6")

    def fn(p):
        s, c = sw.apply_params(spb2, sc, p)
        return sw.response_metrics(s, c, angles=False)

    pts = {
        "rayleigh_k": np.array([3.0, 9.0, 30.0, 300.0, 3000.0]),
        "torque_scale": np.array([0.4, 1.0, 0.5, 0.7, 1.2]),
    }
    a = sw.evaluate(fn, pts, batch_size=2)
    b = sw.evaluate(fn, pts, batch_size=8)
    one = jax.jit(fn)
    for i in range(5):
        d = one({k: jnp.asarray(v[i]) for k, v in pts.items()})
        for k in a:
            np.testing.assert_allclose(a[k][i], float(d[k]), rtol=1e-12, atol=1e-15, err_msg=k)
            np.testing.assert_allclose(b[k][i], a[k][i], rtol=1e-12, atol=1e-15, err_msg=k)
    # P-P is proportional to the torque in the linear response: at k = 9 (point 1, torque
    # scale 1.0) a third and two and a half times the torque scale the P-P by the same
    scaled = sw.evaluate(fn, {"rayleigh_k": np.array([9.0, 9.0]),
                              "torque_scale": np.array([1 / 3, 2.5])}, batch_size=2)
    for key in ("start_pp_deg", "stop_pp_deg", "max_abs_pitch_deg"):
        np.testing.assert_allclose(scaled[key], a[key][1] * np.array([1 / 3, 2.5]), rtol=1e-9,
                                   err_msg=key)
    # regression value (this code, an earlier run; the same point as test_section51_trend)
    np.testing.assert_allclose(a["start_pp_deg"][1], 0.04179555, rtol=1e-5)


SHARD_SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    import jax
    import flighttrain
    from flighttrain import load_system, torque, sweep as sw
    res = sw.run_sweep(load_system("spb2"), torque.spb2_scenario("pm6"),
                       [("rayleigh_k", np.array([2.0, 9.0, 40.0, 200.0, 900.0])),
                        ("torque_scale", np.array([0.4, 1.1]))], batch_size=4)
    metrics = {k: v.tolist() for k, v in res.metrics.items()}
    print(json.dumps(dict(n=len(jax.devices()), metrics=metrics)))
""")


def _run_sharded(n_devices: int) -> dict:
    env = dict(
        os.environ,
        XLA_FLAGS=f"--xla_force_host_platform_device_count={n_devices}",
        JAX_PLATFORMS="cpu",
    )
    out = subprocess.run(
        [sys.executable, "-c", SHARD_SCRIPT],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_sharded_sweep_equals_single_device():
    """Two forced host devices give the single device's sweep to 1e-12."""
    one, two = _run_sharded(1), _run_sharded(2)
    assert one["n"] == 1 and two["n"] == 2
    for k, v in one["metrics"].items():
        np.testing.assert_allclose(two["metrics"][k], v, rtol=1e-12, atol=1e-15, err_msg=k)


def test_section51_trend(spb2):
    """Start P-P is linear in speed (exactly: torque proportional to speed) and in mass
    (R^2 >= 0.999, thesis section 5.1); stop P-P is not (phase at the stop)."""
    res, trends = sw.section51(spb2)
    assert len(res.metrics["start_pp_deg"]) == 12
    for r in trends["vs_speed"]["start_pp_deg"].values():
        assert r["r2"] > 1 - 1e-9
    for r in trends["vs_mass"]["start_pp_deg"].values():
        assert r["r2"] >= 0.999
    assert min(r["r2"] for r in trends["vs_mass"]["stop_pp_deg"].values()) < 0.99
    i = np.where(
        (res.params["telescope_mass"] == 202.74) & (res.params["telescope_speed_deg_s"] == 1.8)
    )[0][0]
    np.testing.assert_allclose(res.metrics["start_pp_deg"][i], 0.04179555, rtol=1e-5)


def test_sweep_cli(tmp_path, capsys):
    out = tmp_path / "s"
    code = main(
        [
            "sweep",
            "spb2",
            "--scenario",
            "pm6",
            "--param",
            "rayleigh_k=3:30:3",
            "--param",
            "torque_scale=0.5,1",
            "--out",
            str(out),
        ]
    )
    cap = capsys.readouterr()
    assert code == 0, cap.err
    df = pd.read_csv(out / "sweep.csv")
    assert len(df) == 6 and {"rayleigh_k", "torque_scale", "start_pp_deg"} <= set(df.columns)
    np.testing.assert_allclose(
        df["start_pp_deg"][df.torque_scale == 1].to_numpy(),
        2 * df["start_pp_deg"][df.torque_scale == 0.5].to_numpy(),
        rtol=1e-8,
    )
    assert (out / "sweep.png").stat().st_size > 5000 and str(out) in cap.out
    code = main(["sweep", "spb2", "--param", "nope=1:2:2", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert code == 2 and "unknown parameter" in err and len(err.strip().splitlines()) == 1
