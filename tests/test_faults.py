"""Fault signals, noise and current as data (reference §1.2-1.3): analytic values of every kind."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxftc.disturbances import current_increments, noise_sample
from jaxftc.faults import (
    apply_actuator_faults,
    apply_sensor_faults,
    build_faults,
    sensor_fault_value,
)

DS = np.array([0.0, -1.0, 0.0, 0.0, 1.0, 0.0])


def _act(spec, t, tau):
    f = build_faults([spec], m=3, Ds=DS)
    return np.asarray(apply_actuator_faults(f, jnp.asarray(t), jnp.asarray(tau)))


@pytest.mark.parametrize("t,expect", [(0.9, 0.0), (1.0, 0.0), (1.5, 1.0), (2.0, 2.0),
                                      (5.0, 2.0)])
def test_ramp_hold(t, expect):
    out = _act({"kind": "ramp_hold", "channel": 1, "onset": 1.0, "magnitude": 2.0,
                "duration": 1.0}, t, [1.0, 1.0, 1.0])
    np.testing.assert_allclose(out, [1.0, 1.0 + expect, 1.0], atol=1e-15)


def test_step_drift_intermittent_loe_stuck():
    tau = np.array([2.0, -4.0, 0.5])
    assert _act({"kind": "step", "channel": 0, "onset": 1.0, "magnitude": 3.0}, 0.5, tau)[0] == 2
    assert _act({"kind": "step", "channel": 0, "onset": 1.0, "magnitude": 3.0}, 1.0, tau)[0] == 5
    np.testing.assert_allclose(
        _act({"kind": "drift", "channel": 2, "onset": 2.0, "magnitude": 0.1}, 7.0, tau)[2],
        0.5 + 0.5)
    inter = {"kind": "intermittent", "channel": 1, "onset": 1.0, "magnitude": 1.0,
             "period": 2.0, "duty": 0.25}
    assert _act(inter, 1.2, tau)[1] == -3.0  # on during the first 0.5 s of each 2 s period
    assert _act(inter, 2.0, tau)[1] == -4.0
    assert _act(inter, 3.3, tau)[1] == -3.0
    loe = {"kind": "loss_of_effectiveness", "channel": 1, "onset": 1.0, "magnitude": 0.75}
    np.testing.assert_allclose(_act(loe, 2.0, tau), [2.0, -1.0, 0.5])
    stuck = {"kind": "stuck", "channel": 0, "onset": 1.0, "magnitude": 7.0}
    np.testing.assert_allclose(_act(stuck, 2.0, tau), [7.0, -4.0, 0.5])
    np.testing.assert_allclose(_act(stuck, 0.5, tau), tau)


def test_sensor_faults_along_Ds_and_direction():
    f = build_faults([{"kind": "step", "target": "sensor", "channel": 0, "onset": 1.0,
                       "magnitude": 3.0}], m=3, Ds=DS)
    y = np.asarray(apply_sensor_faults(f, jnp.asarray(2.0), jnp.arange(6.0)))
    np.testing.assert_allclose(y, np.arange(6.0) + 3.0 * DS)
    assert float(sensor_fault_value(f, jnp.asarray(2.0))[0]) == 3.0
    d = np.zeros(6)
    d[0] = 1.0
    g = build_faults([{"kind": "stuck", "target": "sensor", "direction": d.tolist(),
                       "onset": 0.0, "magnitude": -2.0},
                      {"kind": "loss_of_effectiveness", "target": "sensor",
                       "direction": [0, 0, 0, 1, 0, 0], "onset": 0.0, "magnitude": 0.5}],
                     m=3, Ds=DS)
    y = np.asarray(apply_sensor_faults(g, jnp.asarray(1.0), jnp.arange(6.0)))
    np.testing.assert_allclose(y, [-2.0, 1.0, 2.0, 1.5, 4.0, 5.0])
    # faults along an explicit direction are not part of fs (they are not along Ds)
    assert float(sensor_fault_value(g, jnp.asarray(1.0))[0]) == 0.0


def test_fault_validation_messages():
    with pytest.raises(ValueError, match="actuator channel 3 out of range 0..2"):
        build_faults([{"kind": "step", "channel": 3}], m=3, Ds=DS)
    with pytest.raises(ValueError, match="not a column of Ds"):
        build_faults([{"kind": "step", "target": "sensor", "channel": 1}], m=3, Ds=DS)
    with pytest.raises(ValueError, match="length n = 6"):
        build_faults([{"kind": "step", "target": "sensor", "direction": [1, 0]}], m=3, Ds=DS)
    with pytest.raises(ValueError, match="unknown key"):
        build_faults([{"kind": "step", "onsett": 1.0}], m=3, Ds=DS)


def test_faults_vmap_over_parameters():
    """A batch of fault sizes is a batched pytree: no code branches per realisation."""
    f = build_faults([{"kind": "step", "channel": 0, "onset": 1.0, "magnitude": 1.0}], m=3,
                     Ds=DS)
    mags = jnp.array([[0.5], [1.0], [2.0]])
    import dataclasses

    fb = dataclasses.replace(f, magnitude=mags)
    axes = jax.tree_util.tree_map(lambda _: None, f)
    axes = dataclasses.replace(axes, magnitude=0)
    out = jax.vmap(apply_actuator_faults, in_axes=(axes, None, None))(fb, jnp.asarray(2.0),
                                                                      jnp.zeros(3))
    np.testing.assert_allclose(np.asarray(out)[:, 0], [0.5, 1.0, 2.0])


def test_noise_and_current_statistics():
    key = jax.random.key(0)
    sigma = jnp.full(6, np.sqrt(0.01 / 0.1))
    s = np.stack([np.asarray(noise_sample(sigma, key, jnp.asarray(j))) for j in range(2000)])
    np.testing.assert_allclose(s.std(axis=0), np.sqrt(0.1), rtol=0.06)
    # the same sample index gives the same draw; a different one does not
    a = noise_sample(sigma, key, jnp.asarray(7))
    assert np.array_equal(np.asarray(a), s[7]) and not np.allclose(s[7], s[8])
    inc = np.asarray(current_increments(jnp.array([1e-3, 1e-3, 0.0]), 1e-3, key,
                                        jnp.asarray(0), 20000))
    np.testing.assert_allclose(inc[:, :2].std(axis=0), np.sqrt(1e-6), rtol=0.03)
    assert np.all(inc[:, 2] == 0)


def test_saturation_and_model_mismatch():
    """tau_max clips the command; a [model] different from the plant degrades tracking."""
    from conftest import short_scenario

    from jaxftc import scenarios
    from jaxftc.simulate import simulate_jit

    sc = short_scenario("thesis-ch3", t_final=3.0)
    sc["faults"] = []
    base = scenarios.build(sc, record=("tau", "e"), decimate=10)
    sat = scenarios.build(scenarios.merge(sc, {"actuator": {"tau_max": 1.0}}),
                          record=("tau", "e"), decimate=10)
    mis = scenarios.build(scenarios.merge(sc, {"model": {"MV": [72.0, 45.0, 9.0]}}),
                          record=("tau", "e"), decimate=10)
    pd = {"loop": {"controller": "pd", "observers": False, "actuator_observer": "none"}}
    mis_pd = scenarios.build(scenarios.merge(sc, {"model": {"MV": [72.0, 45.0, 9.0]}, **pd}),
                             record=("tau", "e"), decimate=10)
    r0 = simulate_jit(base.params, jax.random.key(0), base.spec)
    r1 = simulate_jit(sat.params, jax.random.key(0), sat.spec)
    r2 = simulate_jit(mis.params, jax.random.key(0), mis.spec)
    assert np.abs(np.asarray(r0.traj["tau"])).max() > 1.5
    assert np.abs(np.asarray(r1.traj["tau"])).max() <= 1.0 + 1e-12
    assert np.abs(np.asarray(r0.traj["e"])).max() < 1e-9
    r3 = simulate_jit(mis_pd.params, jax.random.key(0), mis_pd.spec)
    # a 10 % inertia error: the PD law tracks visibly worse; FTC1's actuator observer lumps
    # the mismatch into fa_hat and the reconfiguration cancels most of it
    e_pd = np.abs(np.asarray(r3.traj["e"])).max()
    e_ftc = np.abs(np.asarray(r2.traj["e"])).max()
    assert e_pd > 1e-3
    assert 1e-9 < e_ftc < e_pd / 10
