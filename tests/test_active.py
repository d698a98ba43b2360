"""The active FTC loop: the EKF + GLR bank as a sampled observer of the one scan driver
(jaxftc.detectors.active) and FTC1 on its estimates. Short horizons; the compiled programs are
shared by module fixtures."""

from __future__ import annotations

import copy
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxftc import scenarios
from jaxftc.detectors import active
from jaxftc.detectors import run as R
from jaxftc.errors import ScenarioError
from jaxftc.simulate import simulate_jit

jax.config.update("jax_enable_x64", True)

ACTIVE = "thesis-ch3-noise-active"
INF = {"fa1": math.inf, "fa2": math.inf, "fa3": math.inf, "fs": math.inf}


def _scenario(faults, t_final, **tables):
    """thesis-ch3-noise-active with ``faults``, a short window and the tables' overrides."""
    sc = copy.deepcopy(dict(scenarios.load(ACTIVE)))
    sc["faults"] = faults
    sc["sim"] = {**sc.get("sim", {}), "t_final": t_final}
    for name, tab in tables.items():
        sc[name] = {**sc.get(name, {}), **tab}
    return sc


def _run(sc, key=0, record=("e",)):
    b = scenarios.build(sc, record=record, decimate=100)
    spec = dataclasses.replace(b.spec, samples=True)
    return b, simulate_jit(b.params, jax.random.key(key), spec)


# -- (a) the sampled observer watching reproduces the watching loop --------------------------
T_A = 6.0
FAULT_A = [{"kind": "step", "target": "actuator", "channel": 0, "onset": 2.0,
            "magnitude": 3.0}]


@pytest.fixture(scope="module")
def watching():
    """The same realisation: the sampled observer (thresholds inf, PD on the raw measurement
    so that the plant does not depend on the observer) and the watching loop,
    detectors.run.simulate_one (the same bank as the loop's monitor, beside the SMOs)."""
    sc = _scenario(FAULT_A, T_A, glr={"window_s": 3.0, "thresholds": INF},
                   loop={"controller": "noreconf"})
    b, res = _run(sc, key=3)
    cfg = b.spec.loop.observer.sample.cfg
    scw = copy.deepcopy(sc)
    scw["loop"] = {"controller": "noreconf", "observers": False, "actuator_observer": "smo"}
    bw = scenarios.build(scw, decimate=0)
    ds = R.make_spec(bw.params, bw.spec, cfg.bank.hypotheses, window_s=3.0)
    ep = R.make_params(bw.params, bw.spec)
    out = jax.jit(R.simulate_one, static_argnames="ds")(bw.params, ep, jax.random.key(3), ds)
    return res, out, ds


def test_sampled_observer_reproduces_watching_loop(watching):
    res, out, ds = watching
    assert bool(res.ok) and bool(out["ok"])
    for k in ("glr", "llr", "nis", "nu_hat", "C_ref"):
        a, w = np.asarray(res.samples[k]), np.asarray(out[k])
        assert a.shape == w.shape == ((ds.n_blocks, len(ds.glr.hypotheses)) if k != "nis"
                                      else (ds.n_blocks,))
        fin = np.isfinite(w)
        np.testing.assert_array_equal(np.isfinite(a), fin)
        scale = np.max(np.abs(w[fin]))
        diff = np.max(np.abs(a[fin] - w[fin])) / scale
        print(f"{k}: largest difference / largest value {diff:.3g}")
        assert diff <= 1e-9, k
    np.testing.assert_array_equal(np.asarray(res.samples["age"]), np.asarray(out["age"]))
    # the fault (3 N on x from 2 s) is seen: fa1's statistic the largest at the end, above
    # its whole-run threshold
    g = np.asarray(out["glr"])[-1]
    assert np.argmax(g) == 0 and g[0] > 15.0, g
    # thresholds inf: the accommodation is not in the program (never accommodated)
    assert "fired" not in res.samples and "fired" not in out


def test_loader_refuses_nonsense():
    sc = _scenario([], 4.0)
    del sc["glr"]["thresholds"]["fa2"]
    with pytest.raises(ScenarioError, match=r"glr.thresholds has no threshold for \['fa2'\]"):
        scenarios.build(sc, decimate=0)
    sc = _scenario([], 4.0, glr={"thresholds": {**INF, "fa9": 1.0}})
    with pytest.raises(ScenarioError, match=r"unknown hypothesis \['fa9'\]"):
        scenarios.build(sc, decimate=0)
    sc = _scenario([], 4.0, glr={"stat": "max"})
    with pytest.raises(ScenarioError, match="glr.stat must be one of"):
        scenarios.build(sc, decimate=0)
    sc = _scenario([], 4.0, loop={"observers": False, "controller": "pd"})
    with pytest.raises(ScenarioError, match="loop.observers"):
        scenarios.build(sc, decimate=0)
    sc = _scenario([], 4.0)
    del sc["glr"]["thresholds"]
    with pytest.raises(ScenarioError, match="needs glr.thresholds"):
        scenarios.build(sc, decimate=0)


def test_equal_configurations_equal_loops():
    """Two builds give equal (hashable) loop structures: one compiled program."""
    sc = _scenario([], 4.0)
    a, b = (scenarios.build(sc, decimate=0).spec for _ in range(2))
    assert a == b and hash(a) == hash(b) and repr(a) == repr(b)
    assert "0x" not in repr(a.loop)


# -- (b) a noise-free fault is confirmed, sized and cancelled --------------------------------
T_B = 24.0
ONSET = 6.0


def _quiet(faults, thr=None):
    extra = {} if thr is None else {"thresholds": thr}
    return _scenario(faults, T_B, noise={"enabled": False}, current={"enabled": False},
                     glr={"window_s": 8.0, **extra})


def _tail_rms(res, t0):
    e = np.asarray(res.traj["e"])
    t = np.asarray(res.traj["t"])[:, 0]
    return np.sqrt(np.mean(e[t >= t0] ** 2, axis=0))


@pytest.fixture(scope="module")
def quiet_runs():
    act = [{"kind": "step", "target": "actuator", "channel": 1, "onset": ONSET,
            "magnitude": 2.0}]
    sens = [{"kind": "ramp_hold", "target": "sensor", "channel": 0, "onset": ONSET,
             "magnitude": 1.0, "duration": 10.0}]  # the hypothesis' profile (ramp of 10 s)
    # on at ONSET, off at ONSET + 6 s (one period longer than the run)
    inter = [{"kind": "intermittent", "target": "actuator", "channel": 1, "onset": ONSET,
              "magnitude": 2.0, "period": 100.0, "duty": 0.06}]
    out = {name: (_run(_quiet(f))[1], _run(_quiet(f, INF))[1])
           for name, f in (("fa2", act), ("fs", sens))}
    out["intermittent"] = _run(_quiet(inter))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name,size,h", [("fa2", 2.0, 1), ("fs", 1.0, 3)])
def test_fault_confirmed_sized_cancelled(quiet_runs, name, size, h):
    acc, off = quiet_runs[name]
    assert bool(acc.ok) and bool(off.ok)
    fired = np.asarray(acc.samples["fired"])
    k = np.flatnonzero(fired >= 0)
    assert k.size >= 1 and fired[k[0]] == h, fired[k]
    t_conf = k[0] * 0.1
    assert ONSET < t_conf < ONSET + 4.0, t_conf
    nu = np.asarray(acc.samples["acc_nu"])[-1, h]
    assert abs(nu - size) < 0.1 * size, nu
    r_acc, r_off = _tail_rms(acc, ONSET + 12.0), _tail_rms(off, ONSET + 12.0)
    print(f"{name}: confirmed at {t_conf:.1f} s, size {nu:.4f}; tracking RMS from "
          f"{ONSET + 12:g} s accommodated {r_acc}, not {r_off}")
    assert np.max(r_acc) < 0.2 * np.max(r_off), (r_acc, r_off)


@pytest.mark.slow
def test_intermittent_fault_released(quiet_runs):
    """fa2 on from ONSET to ONSET + 6 s: accommodated, then released (the opposite step)."""
    b, res = quiet_runs["intermittent"]
    assert bool(res.ok)
    fired = np.asarray(res.samples["fired"])
    k = np.flatnonzero(fired >= 0)
    t = k * 0.1
    acc = np.asarray(res.samples["acc_nu"])[:, 1]
    print(f"intermittent: confirmations at {t} s ({fired[k]}), sizes "
          f"{np.asarray(res.samples['fired_nu'])[k]}, accommodated at the end {acc[-1]:.4f}")
    assert np.all(fired[k] == 1)
    on = (t > ONSET) & (t < ONSET + 6.0)
    assert on.any() and abs(acc[int(round(ONSET * 10)) + 55] - 2.0) < 0.2
    assert np.any(t > ONSET + 6.0) and abs(acc[-1]) < 0.2
    # confirmed at least once, read from the final state (the laws study's count): fa2 only,
    # the release included; the watching loop (thresholds inf) confirms nothing
    obs = b.spec.loop.observer
    assert active.confirmed(obs, res.final.obs).tolist() == [False, True, False, False]
    assert active.confirmed(obs, np.zeros((2, obs.size))).tolist() == [[False] * 4] * 2
    assert active.confirmed(scenarios.build(scenarios.load("thesis-ch3-noise")).spec.loop
                            .observer, res.final.obs) is None
    with pytest.raises(ValueError, match="4m \\+ 3H"):
        active.confirmed(obs, np.zeros(3))


# -- (d) differentiable through the scan ----------------------------------------------------
@pytest.mark.slow
def test_gradient_matches_finite_difference():
    fault = [{**FAULT_A[0], "onset": 1.0}]
    sc = _scenario(fault, 2.0, glr={"window_s": 1.0})
    b = scenarios.build(sc, decimate=0, reduce=("e",))
    from jaxftc.simulate import Reductions

    red = Reductions(jnp.array([[0.0, 2.0]]), jnp.zeros((0,)), jnp.zeros((0,)))
    key = jax.random.key(1)
    from jaxftc.simulate.driver import simulate

    def loss(k0):
        p = dataclasses.replace(b.params, gains=dataclasses.replace(b.params.gains,
                                                                      K0=k0 * b.params.gains.K0))
        return jnp.sum(simulate(p, key, b.spec, red).sumsq)

    f = jax.jit(loss)
    g = jax.jit(jax.grad(loss))(1.0)
    h = 1e-5
    fd = (f(1.0 + h) - f(1.0 - h)) / (2 * h)
    assert np.isfinite(g) and abs(g - fd) <= 1e-4 * abs(fd) + 1e-10, (g, fd)


def test_observer_config_refuses_bad_settings():
    sc = _scenario([], 4.0)
    cfg = scenarios.build(sc, decimate=0).spec.loop.observer.sample.cfg
    with pytest.raises(ValueError, match="one threshold per hypothesis"):
        dataclasses.replace(cfg, thresholds=(1.0,))
    with pytest.raises(ValueError, match="confirm must be >= 1"):
        dataclasses.replace(cfg, confirm=0)
    assert active.glr_observer(cfg) == scenarios.build(sc, decimate=0).spec.loop.observer


def test_filter_only_current_random_walk():
    """``[glr] q_w`` is the filter's own current random walk: the active loop's filter and the
    GLR studies' watching filter take it, the true current keeps ``current.q_w``; unset, the
    filter takes the scenario's; a wrong size is refused by the observer's configuration."""
    from jaxftc.detectors import study as S

    yaw = [1e-3, 1e-3, 1e-6]
    base = scenarios.build(_scenario([], 4.0), decimate=0)
    b = scenarios.build(_scenario([], 4.0, glr={"q_w": yaw}), decimate=0)
    cfg0, cfg = (x.spec.loop.observer.sample.cfg for x in (base, b))
    assert cfg0.q_w is None and cfg.q_w == tuple(yaw)
    true_qw = [1e-3, 1e-3, 0.0]
    for x in (base, b):  # the plant's current is the scenario's either way
        np.testing.assert_array_equal(np.asarray(x.params.current.q_w), true_qw)
    np.testing.assert_array_equal(np.asarray(active.ekf_params(cfg0, base.params).q_w), true_qw)
    np.testing.assert_array_equal(np.asarray(active.ekf_params(cfg, b.params).q_w), yaw)
    assert b.spec != base.spec  # another filter, another program
    # the watching filter of the GLR studies (`jaxftc thresholds ... --set glr.q_w=[...]`)
    sc = copy.deepcopy(dict(scenarios.load("thesis-ch3-noise")))
    sc["glr"] = {"q_w": yaw}
    np.testing.assert_array_equal(np.asarray(S.setup(sc, 30.0, **S.glr_settings(sc)).ep.q_w),
                                  yaw)
    del sc["glr"]
    np.testing.assert_array_equal(np.asarray(S.setup(sc, 30.0, **S.glr_settings(sc)).ep.q_w),
                                  true_qw)
    with pytest.raises(ValueError, match=r"q_w must be 3 finite numbers >= 0"):
        dataclasses.replace(cfg, q_w=(1e-3, 1e-3))
    with pytest.raises(ValueError, match=r"q_w must be 3 finite numbers >= 0"):
        dataclasses.replace(cfg, q_w=(1e-3, 1e-3, -1.0))


def test_monitor_only_watches():
    """The bank as the loop's monitor changes nothing of the loop: the final plant, observer
    and filter states equal the loop's without the monitor bit for bit, and its samples are
    the watching loop's statistics."""
    from jaxftc import closedloop

    sc = _scenario(FAULT_A, 2.0, glr={"window_s": 1.0, "thresholds": INF})
    scw = copy.deepcopy(sc)
    scw["loop"] = {"controller": "ftc1", "actuator_observer": "smo"}
    bw = scenarios.build(scw, decimate=0)
    cfg = scenarios.build(sc, decimate=0).spec.loop.observer.sample.cfg
    ds = R.make_spec(bw.params, bw.spec, cfg.bank.hypotheses, window_s=1.0)
    ep = R.make_params(bw.params, bw.spec)
    p = dataclasses.replace(bw.params, user={**bw.params.user, "monitor": {"ekf": ep}})
    key = jax.random.key(5)
    with_mon = simulate_jit(p, key, ds.spec())
    alone = simulate_jit(bw.params, key, ds.sim)
    assert ds.spec().loop.monitor is not None and ds.sim.loop.monitor is None
    a, b = closedloop.split_discrete(with_mon.final)[0], alone.final
    for f in ("x", "z", "q1h", "q2h", "h2h", "rfa", "rfs"):
        np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)), f)
    assert np.asarray(with_mon.final.mon).shape == (3,)  # the monitor's U only
    assert alone.samples == {} and with_mon.samples["glr"].shape == (ds.n_blocks, 4)
    assert bool(with_mon.ok) and np.all(np.isfinite(with_mon.samples["glr"]))
