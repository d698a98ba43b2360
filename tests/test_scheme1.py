"""Scheme 1 (chapter 3): observers against an independent NumPy loop, the thesis' claims on
a shortened scenario, the linearized baseline, safe gradients of the sliding terms."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import oracle
import pytest
from conftest import SHORT_FAULTS, nb01_run, oracle_design, oracle_gains

from jaxftc import scenarios, sv
from jaxftc.disturbances import CURRENT_STREAM, NOISE_STREAM, noise_sample
from jaxftc.observers import unit_injection
from jaxftc.simulate import simulate_jit

N_ORACLE = 1500


#: faults compressed into the 1.5 s of the oracle comparison
ORACLE_FAULTS = [
    {"kind": "ramp_hold", "target": "sensor", "channel": 0, "onset": 0.3, "magnitude": 3.0,
     "duration": 0.4},
    {"kind": "step", "target": "actuator", "channel": 0, "onset": 0.8, "magnitude": 1.0},
    {"kind": "step", "target": "actuator", "channel": 1, "onset": 1.0, "magnitude": 2.0},
    {"kind": "step", "target": "actuator", "channel": 2, "onset": 1.2, "magnitude": 0.01},
]


@pytest.mark.parametrize("name,scheme", [("thesis-ch3", "ftc1"),
                                         ("thesis-ch3-noreconf", "noreconf"),
                                         ("thesis-ch3-noise", "ftc1")])
def test_against_numpy_oracle(name, scheme):
    """The closed loop against the NumPy oracle on 1.5 s with all four faults (to 1e-9). The
    oracle takes its own printed design (thesis 3.52-3.57, compared with jaxftc's first) and,
    in the noisy case, only the unit normals of jaxftc's random streams: the noise scaling
    sqrt(psd / Ts) and the current's random walk from dc0 and q_w are its own, from the
    scenario's values."""
    sc = scenarios.load(name)
    sc["faults"] = [dict(f) for f in ORACLE_FAULTS]
    sc = scenarios.merge(sc, {"sim": {"t_final": N_ORACLE * 1e-3}})
    b = scenarios.build(sc, record=("x", "tau", "fa_hat", "fs_hat", "rfa", "rfs", "x_hat",
                                    "dc"), decimate=1)
    assert sc["design"]["method"] == "printed"
    design = oracle.thesis_printed_design_numpy(sc["design"]["lambda1"])
    mine = oracle_design(b.params.design)
    for k, v in mine.items():
        np.testing.assert_allclose(v, design[k], rtol=1e-12, atol=1e-12, err_msg=k)
    key = jax.random.key(42)
    r = simulate_jit(b.params, key, b.spec)
    H = b.spec.hold_steps
    nu = None
    dc = None
    dc_nom = None
    if b.spec.loop.stochastic:
        z = np.stack([np.asarray(jax.random.normal(jax.random.fold_in(
            jax.random.fold_in(key, NOISE_STREAM), j), (6,))) for j in range(N_ORACLE // H)])
        xi = np.concatenate([np.asarray(jax.random.normal(jax.random.fold_in(
            jax.random.fold_in(key, CURRENT_STREAM), j), (H, 3))) for j in range(N_ORACLE // H)])
        noise = oracle.noise_from_psd(sc["noise"]["psd"], sc["noise"]["Ts"], z)
        nu = np.repeat(noise, H, axis=0)
        cur = sc["current"]
        dc = oracle.current_walk(cur["dc0"], cur["q_w"], 1e-3, xi)
        dc_nom = np.asarray(cur.get("dc_nom", cur["dc0"]), dtype=float)
        assert np.abs(nu).max() > 0.1 and np.ptp(dc[:, 0]) > 0
        np.testing.assert_allclose(np.asarray(r.traj["dc"]), dc, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(noise_sample(b.params.noise.sigma, key,
                                                           jnp.asarray(3))), noise[3],
                                   rtol=1e-15)
    o = oracle.simulate_numpy(design, oracle_gains(b.params.gains),
                              scheme=scheme, faults=ORACLE_FAULTS, N=N_ORACLE, dt=1e-3,
                              nu_seq=nu, dc_seq=dc, dc_nom=dc_nom)
    for k in ("x", "tau", "fa_hat", "fs_hat", "rfa", "rfs", "x_hat"):
        a, e = np.asarray(r.traj[k]), o[k]
        err = np.abs(a - e).max() / max(1.0, np.abs(e).max())
        assert err < 1e-9, (k, err)
    X = r.final
    jf = np.concatenate([np.asarray(v) for v in (X.x, X.z, X.q1h, X.q2h, X.h2h, X.rfa, X.rfs)])
    np.testing.assert_allclose(jf, o["X_final"], rtol=1e-9, atol=1e-9)


def test_sliding_term_value_and_gradient_finite_at_zero():
    e0 = jnp.zeros(3)
    P = jnp.eye(3) * 5.0
    f = lambda e: jnp.sum(sv.arr(unit_injection(6.0, e, 0.02, P)))  # noqa: E731
    assert jnp.all(jnp.isfinite(jax.grad(f)(e0)))
    J = jax.jacfwd(lambda e: sv.arr(unit_injection(6.0, e, 0.02, P)))(e0)
    np.testing.assert_allclose(np.asarray(J), 6.0 * 5.0 / 0.02 * np.eye(3), rtol=1e-12)
    g = jax.grad(lambda r: jnp.sum(sv.arr(unit_injection(r, e0, 1e-3))))(0.5)
    assert np.isfinite(float(g))


def test_short_scenario_claims(ch3_short):
    """The chapter-3 claims on 9 s with a sensor ramp (2-3 s) and three actuator steps."""
    _, _, s = ch3_short
    pre = s["pre_fault_max"]
    assert max(pre.values()) < 1e-6, pre
    est = s["estimate_error"]
    assert est["fs"]["max"] < 2e-3
    # the boundary-layer bias of reference §3: sqrt(2) lambda1^2 delta1 u / (rho1 - u), u = sqrt(2) 3
    u = np.sqrt(2) * 3
    bias = np.sqrt(2) * 0.1**2 * 0.02 * u / (6 - u)
    assert abs(est["fs"]["mean"] - bias) < 0.05 * bias
    assert est["fa1"]["mean"] < 1e-3
    assert est["fa2"]["max"] < 1e-4
    assert est["fa3"]["max"] < 1e-4
    assert s["nan_runs"] == 0


def test_reconfiguration_improves_tracking_100x():
    """Max |e| after the first fault (2 s) of FTC1 against the same loop without
    reconfiguration (notebook 01's programs, see ``conftest.nb01_run``)."""
    _, tr = nb01_run("thesis-ch3")
    _, tr0 = nb01_run("thesis-ch3-noreconf")
    win = tr["t"][:, 0] >= SHORT_FAULTS[0]["onset"]
    e, e0 = np.abs(tr["e"][win]).max(0), np.abs(tr0["e"][win]).max(0)
    assert np.all(e > 0) and np.all(np.isfinite(e0))
    for c in (0, 1):  # x, y
        assert e0[c] > 100 * e[c], (e0, e)


def test_linearized_baseline_is_worse():
    """g frozen at psi = 0 while the vehicle holds psi = pi/6: the actuator estimates are off.
    Mean |fa_hat - fa| from 2 s after each step to the end (notebook 01's programs)."""
    _, tb = nb01_run("thesis-ch3-baseline-2")
    _, tp = nb01_run("thesis-ch3-size-2")
    t = tp["t"][:, 0]
    np.testing.assert_allclose(tb["fa"], tp["fa"], rtol=1e-12, atol=1e-15)  # the same faults
    for ch, f in ((0, SHORT_FAULTS[1]), (1, SHORT_FAULTS[2])):
        w = t >= f["onset"] + 2.0
        np.testing.assert_allclose(tp["fa"][w, ch], f["magnitude"], rtol=1e-12)
        ep = np.abs(tp["fa_hat"][w, ch] - tp["fa"][w, ch]).mean()
        eb = np.abs(tb["fa_hat"][w, ch] - tb["fa"][w, ch]).mean()
        assert eb > 10 * ep, (ch, eb, ep)


def test_short_faults_fixture_is_what_the_tests_say():
    assert [f["onset"] for f in SHORT_FAULTS] == [2.0, 4.0, 5.0, 6.0]


def test_scheme1_on_the_two_link_arm():
    """The same observers and FTC1 on a Lagrangian plant with gravity (LMI design, T3 = I)."""
    from jaxftc.run import run_scenario

    sc = scenarios.load("arm-ftc1", sets=("sim.t_final=20.0",))
    _, _, s = run_scenario(sc, record=False)
    est = s["estimate_error"]
    assert max(s["pre_fault_max"].values()) < 1e-6
    assert est["fs"]["max"] < 1e-3
    assert est["fa1"]["mean"] < 5e-3 and est["fa2"]["mean"] < 5e-3
    assert max(s["tracking_max"].values()) < 2e-2
