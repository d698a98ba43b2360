"""The simulation engine (foundation issue): batching, reproducibility, tracking, errors."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import short_scenario

from jaxftc import metrics, scenarios
from jaxftc.closedloop import LoopConfig
from jaxftc.simulate import SimSpec, monte_carlo, realisation_keys, run_batch, simulate_jit


@pytest.fixture(scope="module")
def noisy():
    """thesis-ch3-noise over 0.5 s with trajectories recorded every step."""
    sc = short_scenario("thesis-ch3-noise", t_final=0.5)
    b = scenarios.build(sc, record=("x", "fa_hat", "fs_hat", "tau", "dc"), decimate=1)
    return b


def _leaves_close(a, b, rtol):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        x, y = np.asarray(x), np.asarray(y)
        scale = np.maximum(np.abs(y), 1e-300)
        assert np.all(np.abs(x - y) <= rtol * np.maximum(scale, 1.0)), (x, y)


def test_monte_carlo_equals_python_loop(noisy):
    keys = realisation_keys(jax.random.key(3), np.arange(4))
    batch = monte_carlo(noisy.params, keys, noisy.spec)
    for i in range(4):
        single = simulate_jit(noisy.params, keys[i], noisy.spec)
        _leaves_close(jax.tree_util.tree_map(lambda v, i=i: v[i], batch.final), single.final,
                      1e-12)
        _leaves_close(batch.traj["x"][i], single.traj["x"], 1e-12)
    # the noise is really there and differs between realisations
    x = np.asarray(batch.traj["fs_hat"])
    assert np.abs(x[0] - x[1]).max() > 1e-3


def test_same_call_twice_is_bitwise_identical(noisy):
    keys = realisation_keys(jax.random.key(5), np.arange(4))  # the batch shape above: no compile
    a = monte_carlo(noisy.params, keys, noisy.spec)
    b = monte_carlo(noisy.params, keys, noisy.spec)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y))


def test_realisation_independent_of_batch_size():
    sc = short_scenario("thesis-ch3-noise", t_final=0.2)
    b = scenarios.build(sc, decimate=0)
    key = jax.random.key(11)
    small = monte_carlo(b.params, realisation_keys(key, np.arange(10)), b.spec)
    big = monte_carlo(b.params, realisation_keys(key, np.arange(1000)), b.spec)
    for i in (0, 7, 9):
        _leaves_close(jax.tree_util.tree_map(lambda v, i=i: v[i], small.final),
                      jax.tree_util.tree_map(lambda v, i=i: v[i], big.final), 1e-12)


def test_chunked_run_equals_one_call(noisy):
    keys = realisation_keys(jax.random.key(2), np.arange(4))  # one_call: the program above
    one = monte_carlo(noisy.params, keys, noisy.spec)
    chunked, timing = run_batch(noisy.params, keys, noisy.spec, chunks=5)
    assert timing["compile_s"] > 0
    _leaves_close(chunked.final, one.final, 1e-12)
    np.testing.assert_allclose(np.asarray(chunked.traj["x"]), np.asarray(one.traj["x"]),
                               rtol=1e-12, atol=1e-12)


def test_pd_tracks_zigzag_and_error_decays():
    """Fault-free, noise-free AUV with the PD inverse-dynamics law from an offset start."""
    sc = scenarios.load("thesis-ch3")
    sc["faults"] = []
    sc = scenarios.merge(sc, {"loop": {"controller": "pd", "observers": False,
                                       "actuator_observer": "none"},
                              "sim": {"t_final": 12.0},
                              "initial": {"x0": [9.5, -0.5, 0.3, 0.0, 0.5, 0.0]}})
    b = scenarios.build(sc, record=("e",), decimate=100)
    r = simulate_jit(b.params, jax.random.key(0), b.spec)
    e = np.abs(np.asarray(r.traj["e"]))
    t = np.asarray(r.traj["t"])[:, 0]
    e0 = e[0]
    assert np.all(e0 > 0.2)
    # exact model, K0 = K1 = I: e'' + e' + e = 0, so e = exp(-t/2) (A cos wt + B sin wt)
    xd0_d = np.array([0.0, 1.0 / 3.0, 0.0])
    de0 = np.array([0.0, 0.5, 0.0]) - xd0_d
    w = np.sqrt(3.0) / 2.0
    e_signed = np.asarray(r.traj["e"])
    A = e_signed[0]
    B = (de0 + 0.5 * A) / w
    exact = np.exp(-t / 2)[:, None] * (A * np.cos(w * t)[:, None] + B * np.sin(w * t)[:, None])
    np.testing.assert_allclose(e_signed, exact, atol=1e-9)
    assert np.all(e[-1] < 0.01 * e0)


def test_nan_realisation_is_counted_and_excluded():
    sc = short_scenario("thesis-ch3", t_final=0.3)
    b = scenarios.build(sc, reduce=metrics.REDUCE, exceed=metrics.EXCEED, decimate=0)
    red = metrics.reductions_for(b.fault_specs, 3, 1, b.spec.t_final)
    x0 = jnp.stack([b.params.x0, b.params.x0.at[0].set(jnp.nan), b.params.x0])
    params = jax.tree_util.tree_map(lambda v: v, b.params)
    import dataclasses

    params = dataclasses.replace(params, x0=x0)
    axes = jax.tree_util.tree_map(lambda _: None, b.params)
    axes = dataclasses.replace(axes, x0=0)
    res = monte_carlo(params, realisation_keys(jax.random.key(0), np.arange(3)), b.spec, red,
                      params_axes=axes)
    ok = np.asarray(res.ok)
    assert ok.tolist() == [True, False, True]
    s = metrics.summarize(res, b.params, b.fault_specs, b.channels, b.coords, b.spec.t_final,
                          b.spec.dt)
    assert s["nan_runs"] == 1
    assert all(np.isfinite(v) for v in s["tracking_rms"].values())


# -- bad input -----------------------------------------------------------------------------


def test_bad_dt():
    with pytest.raises(ValueError, match="dt must be"):
        SimSpec(loop=LoopConfig(), dt=0.0, n_steps=10)
    sc = scenarios.merge(scenarios.load("thesis-ch3"), {"sim": {"dt": -1e-3}})
    with pytest.raises(ValueError, match="dt must be > 0"):
        scenarios.build(sc)


def test_unknown_fault_kind_lists_valid_kinds():
    sc = scenarios.load("thesis-ch3")
    sc["faults"][0]["kind"] = "explode"
    with pytest.raises(ValueError, match="valid kinds are.*ramp_hold"):
        scenarios.build(sc)


def test_unknown_scenario_key_lists_valid_keys():
    with pytest.raises(ValueError, match="unknown key 'rhoo1' in \\[gains\\]; valid keys"):
        scenarios.load("thesis-ch3", sets=("gains.rhoo1=3",))
    with pytest.raises(ValueError, match="unknown scenario 'nope'.*thesis-ch3"):
        scenarios.load("nope")


def test_wrong_shapes_are_named():
    sc = scenarios.load("thesis-ch3", sets=("gains.K0=[1.0, 2.0]",))
    aux = r"but the plant is AUV \(m = 3 coordinates, n = 6 states\)"
    with pytest.raises(ValueError, match=r"gains.K0 has shape 2 " + aux + ": give a scalar or 3"):
        scenarios.build(sc)
    sc = scenarios.load("thesis-ch3", sets=("initial.x0=[1.0, 2.0]",))
    with pytest.raises(ValueError, match=r"initial.x0 has shape 2 " + aux + ": give a scalar or 6"):
        scenarios.build(sc)
    sc = scenarios.load("thesis-ch3", sets=("design.Ds=[0, -1, 0, 1]",))
    with pytest.raises(ValueError, match=r"design.Ds has 4 rows " + aux + ": Ds needs n = 6 rows"):
        scenarios.build(sc)


def test_mass_matrix_not_positive_definite():
    sc = scenarios.load("thesis-ch3", sets=("plant.MV=[80.0, -50.0, 10.0]",))
    with pytest.raises(ValueError, match="not positive definite"):
        scenarios.build(sc)


def test_rank_deficient_Ds_raises():
    sc = scenarios.load("thesis-ch3", sets=(
        "design.method='lmi'", "design.Ds=[[0, 0], [-1, -2], [0, 0], [0, 0], [1, 2], [0, 0]]"))
    with pytest.raises(ValueError, match="(?i)rank"):
        scenarios.build(sc)


def test_rho_below_its_bound_warns_with_numbers():
    sc = scenarios.load("thesis-ch3", sets=("gains.rho1=3.0",))
    with pytest.warns(UserWarning, match=r"gains.rho1 = 3 is not above its sufficient bound 4.24"):
        scenarios.build(sc)


def test_stiff_boundary_layer_warns():
    sc = scenarios.load("thesis-ch3", sets=("gains.delta2=1e-4",))
    with pytest.warns(UserWarning, match="RK4 is inaccurate"):
        scenarios.build(sc)


def test_rho_c_below_the_reaching_condition_warns_with_numbers():
    """(4.6): FTC2's rho_c at or below |M^-1 fa| + the current mismatch over [bounds] warns at
    build time, with the bound computed on the scenario's model (recomputed here)."""
    from jaxftc.scenarios.loader import rho_c_bound

    sc = scenarios.load("thesis-ch4-noise", sets=("gains.rho_c=0.05",))
    with pytest.warns(UserWarning, match=r"gains.rho_c = 0.05 is not above the reaching "
                                         r"condition of \(4.6\), 0.0709") as rec:
        b = scenarios.build(sc)
    p = b.params
    need = rho_c_bound(sc, p.model, p.traj, p.design, float(b.spec.t_final))
    assert 0.05 < need < 0.2 and f"{need:.4g}" in str(rec[0].message)


def test_no_smo_bound_warnings_where_the_smos_do_not_run():
    """The [3.12]/[3.17] and stiffness checks are the sliding-mode observers' own: a loop
    without them (observers off) builds without those warnings whatever rho1/delta2 say."""
    import warnings

    sc = scenarios.load("thesis-ch3", sets=("gains.rho1=3.0", "gains.delta2=1e-4",
                                            "loop.observers=false", "loop.controller='pd'"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        scenarios.build(sc)
