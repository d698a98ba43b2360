"""The extended-state-observer residual (``[loop] residual = "eso"``): its step response
against the analytic triple-pole curve, no effect on the loop it watches, bad input, and its
bandwidth as a tuning parameter."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

from jaxftc import closedloop, scenarios, tuning
from jaxftc.simulate import simulate_jit

OMEGA = 1.0
T = 10.0
ONSET = 2.0
FAULTS = [{"kind": "step", "target": "actuator", "channel": 0, "onset": ONSET,
           "magnitude": 1.0}]


def _run(residual: str):
    sc = scenarios.load("thesis-ch3", sets=(f'loop.residual="{residual}"',
                                            f"gains.omega_e={OMEGA}", f"sim.t_final={T}"))
    sc["faults"] = [dict(f) for f in FAULTS]
    b = scenarios.build(sc, record=("t", "x", "tau", "fa", "fa_hat", "fa_res"), decimate=100)
    r = simulate_jit(b.params, jax.random.key(0), b.spec)
    return {k: np.asarray(v) for k, v in r.traj.items()}


@pytest.fixture(scope="module")
def runs():
    return _run("eso"), _run("smo")


def test_step_response_is_the_triple_pole_curve(runs):
    """Noise-free, model = plant: after a fault step the ESO's estimate follows
    ``f (1 - exp(-w s) (1 + w s + (w s)^2 / 2))`` (error dynamics of a double integrator with a
    constant disturbance and all three poles at ``-w``), up to the model's evaluation at the
    estimate instead of the true state."""
    eso, _ = runs
    t, fa, fr = eso["t"][:, 0], eso["fa"], eso["fa_res"]
    s = t - ONSET
    w = OMEGA * s
    curve = np.where(s > 0, 1.0 - np.exp(-w) * (1.0 + w + 0.5 * w * w), 0.0)
    np.testing.assert_allclose(fa[s > 0.5, 0], 1.0, rtol=1e-9)  # the applied fault
    err = np.abs(fr[:, 0] - curve).max()
    assert err < 0.02, err
    assert np.abs(fr[s > 0.5, 0] - curve[s > 0.5]).max() / curve[s > 0.5].max() < 0.02
    # the unfaulted channels stay near zero (cross-talk through M(q_e) while q_e lags)
    assert np.abs(fr[:, 1:]).max() < 0.02
    # 7.9 / w after the onset the curve is within 1.5 % of the fault, and so is the estimate
    np.testing.assert_allclose(fr[s >= 7.9 / OMEGA, 0], 1.0, atol=0.02)


def test_residual_does_not_change_the_loop(runs):
    """The ESO only feeds the residual filter: plant, input and the SMO's fa_hat are the
    same as with the SMO residual."""
    eso, smo = runs
    for k in ("x", "tau", "fa_hat"):
        np.testing.assert_allclose(eso[k], smo[k], rtol=0, atol=1e-12)
    np.testing.assert_allclose(smo["fa_res"], smo["fa_hat"], rtol=0, atol=0)


def test_bad_input():
    with pytest.raises(ValueError, match="unknown residual 'kalman'"):
        closedloop.LoopConfig(residual="kalman")
    # refused when the scenario is loaded (issue 16: values are checked before any build)
    with pytest.raises(scenarios.ScenarioError, match="gains.omega_e must be > 0"):
        scenarios.load("thesis-ch3", sets=('loop.residual="eso"', "gains.omega_e=0.0"))


def test_omega_e_is_tunable_only_with_the_eso():
    sc = scenarios.load("thesis-ch3-noise", sets=('loop.residual="eso"',))
    assert tuning.default_params(sc, "isolation") == ("omega_e", "tau_f")
    prob = tuning.make_problem(sc, params=("omega_e", "tau_f"), t_final=0.2)
    u = tuning.from_physical({"omega_e": 0.7, "tau_f": 3.0}, prob.params, prob.pz)
    v = tuning.to_physical(u, prob.params, prob.pz)
    assert float(v["omega_e"]) == pytest.approx(0.7, rel=1e-12)
    assert tuning.overlay_dict(v, ("omega_e",))["loop"] == {"residual": "eso"}
    with pytest.raises(ValueError, match="omega_e has no effect"):
        tuning.make_problem(scenarios.load("thesis-ch3-noise"), params=("omega_e",),
                            t_final=0.2)
    assert math.isfinite(float(v["tau_f"]))
