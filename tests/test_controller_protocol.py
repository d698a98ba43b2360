"""The controller / observer / residual protocol (issue 28 item 3): user laws from a plugin
file through simulate, a threshold study, gradients and tuning; the built-ins through the same
registry; clear errors before anything is compiled."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jaxftc import closedloop, controllers, observers, registry, scenarios
from jaxftc.errors import ScenarioError, UnknownKindError
from jaxftc.simulate import simulate, simulate_jit

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "tests" / "plugin_laws.py"
VESSEL_CONTROLLER = ROOT / "examples" / "vessel" / "vessel_controller.py"


@pytest.fixture(scope="module", autouse=True)
def plugins():
    registry.load_plugin(PLUGIN)
    registry.load_plugin(VESSEL_CONTROLLER)


def _build(sets=(), t_final=2.0, **kw):
    sc = scenarios.load("thesis-ch3", sets=(f"sim.t_final={t_final}", *sets))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scenarios.build(sc, **kw)


def _x0(b, dq=(0.2, -0.1, 0.05)):
    """The reference's start with a position offset ``dq``, as a ``--set`` item."""
    xd, xd_d, _ = (np.asarray(v) for v in b.params.traj(jnp.asarray(0.0)))
    return "initial.x0=" + json.dumps([*(xd + np.asarray(dq)).tolist(), *xd_d.tolist()])


def test_builtins_go_through_the_protocol():
    for name in controllers.BUILTINS:
        c = registry.CONTROLLERS.get(name)
        assert isinstance(c, controllers.Controller) and c.name == name
        assert registry.CONTROLLERS.origin(name) == "built-in (jaxftc.controllers)"
    for name in closedloop.ACTUATOR_OBSERVERS:
        assert isinstance(registry.OBSERVERS.get(name), observers.Observer)
    for name in closedloop.RESIDUALS:
        assert isinstance(registry.RESIDUALS.get(name), observers.Residual)
    # a registered object is stored by name: the same static structure, the same programs
    cfg = closedloop.LoopConfig(controller=registry.CONTROLLERS.get("ftc2"))
    assert cfg == closedloop.LoopConfig(controller="ftc2")
    assert hash(cfg) == hash(closedloop.LoopConfig(controller="ftc2"))
    # an unregistered protocol object is kept as it is (hashable: a jit static argument)
    own = controllers.Controller("mine", registry.CONTROLLERS.get("pd").law)
    cfg = closedloop.LoopConfig(controller=own, observers=False)
    assert cfg.law is own and hash(cfg) == hash(closedloop.LoopConfig(own, False))


def test_clear_errors_before_any_compile():
    with pytest.raises(UnknownKindError, match=r"unknown controller 'nope'.*'pd' \(built-in.*"
                                               r"'pid_test' \(plugin file .*plugin_laws.py\)"
                                               r".*jaxftc.controllers.register\('nope'"):
        closedloop.LoopConfig(controller="nope")
    with pytest.raises(ScenarioError, match="loop.controller = 'nope'.*registered"):
        _build(('loop.controller="nope"',))
    with pytest.raises(ScenarioError, match="controller 'ftc1' needs observers = true"):
        _build(("loop.observers=false",))
    with pytest.raises(ScenarioError, match="controller 'ftc1' needs an actuator observer"):
        _build(('loop.actuator_observer="luenberger_test"',))
    with pytest.raises(ScenarioError, match=r"unknown key 'kq' in \[controller\].*'kp', 'kd'"):
        _build(('loop.controller="pid_test"', "controller.kq=1.0"))
    with pytest.raises(ScenarioError, match=r"controller.kp must be a scalar or a list of 3.*"
                                            r"shape \(2,\)"):
        _build(('loop.controller="pid_test"', "controller.kp=[1.0, 2.0]"))
    with pytest.raises(ScenarioError, match=r"controller.ki = 1.5 must lie in the declared "
                                            r"interval \[0, 1\]"):
        _build(('loop.controller="pid_test"', "controller.ki=1.5"))
    with pytest.raises(ScenarioError, match=r"controller.kd = .* must be > 0"):
        _build(('loop.controller="pid_test"', "controller.kd=-1.0"))
    with pytest.raises(ScenarioError, match=r"unknown key 'kp' in \[controller\].*no parameters"):
        _build(("controller.kp=1.0",))  # ftc1 declares none (it reads [gains])
    with pytest.raises(ScenarioError, match=r"observer.omega = 0.0 must be > 0 .*observer .luenberger_test."):
        _build(('loop.controller="pid_test"', 'loop.actuator_observer="luenberger_test"',
                "observer.omega=0.0"))


DQ0 = (0.2, -0.1, 0.05)


def _linear_error(t, kp, kd, ki, m=3):
    """``e(t)`` of ``e'' = -kp e - kd e' - ki z``, ``z' = e``, ``e(0) = DQ0``, ``e'(0) = 0``."""
    A = np.block([[np.zeros((m, m)), np.eye(m), np.zeros((m, m))],
                  [-np.diag(kp), -kd, -ki * np.eye(m)],
                  [np.eye(m), np.zeros((m, m)), np.zeros((m, m))]])
    s0 = np.concatenate([DQ0, np.zeros(m), np.zeros(m)])
    return np.stack([(scipy.linalg.expm(A * tk) @ s0)[:m] for tk in t])


def test_pid_error_dynamics_are_the_linear_ode():
    """Inverse dynamics on the exact model, no observer, no fault: ``e'' = -kp e - kd e' -
    ki z``, ``z' = e`` exactly; the simulated error against ``expm`` of that system."""
    b0 = _build()
    kp, kd, ki = np.array([2.0, 3.0, 1.5]), np.array([[3.0, 0, 0], [0, 2.5, 0], [0, 0, 4.0]]), 0.4
    b = _build(('loop.controller="pid_test"', "loop.observers=false", _x0(b0, DQ0),
                f"controller.kp={kp.tolist()}", f"controller.kd={np.diag(kd).tolist()}",
                f"controller.ki={ki}"), record=("e",), decimate=100)
    assert b.params.user["controller"]["kd"].shape == (3, 3)
    r = simulate_jit(b.params, jax.random.key(0), b.spec)
    t, e = np.asarray(r.traj["t"])[:, 0], np.asarray(r.traj["e"])
    np.testing.assert_allclose(e, _linear_error(t, kp, kd, ki), rtol=0, atol=1e-9)
    assert np.abs(e[-1]).max() < 0.5 * np.abs(e[0]).max()


def test_batched_parameter():
    """A declared parameter batched per realisation (``params_axes``) in ``monte_carlo``:
    each realisation follows its own ``kp``."""
    from jaxftc.simulate import monte_carlo, realisation_keys

    b0 = _build()
    b = _build(('loop.controller="pid_test"', "loop.observers=false", _x0(b0, DQ0)),
               record=("e",), decimate=100)
    kps = np.array([[1.0, 2.0, 3.0], [4.0, 0.5, 2.0]])
    user = {"controller": {**b.params.user["controller"], "kp": jnp.asarray(kps)}}
    p = b.params.__class__(**{**{f: getattr(b.params, f) for f in
                                 b.params.__dataclass_fields__}, "user": user})
    axes = jax.tree_util.tree_map(lambda _: None, b.params)
    axes = axes.__class__(**{**{f: getattr(axes, f) for f in axes.__dataclass_fields__},
                             "user": {"controller": {"kp": 0, "kd": None, "ki": None}}})
    r = monte_carlo(p, realisation_keys(jax.random.key(0), np.arange(2)), b.spec,
                    params_axes=axes)
    t = np.asarray(r.traj["t"])[0, :, 0]
    for i in range(2):
        np.testing.assert_allclose(np.asarray(r.traj["e"])[i],
                                   _linear_error(t, kps[i], np.eye(3), 0.1), rtol=0, atol=1e-9)


def test_example_backstepping_on_the_auv():
    """The example's controller on the thesis' AUV: its first input equals the law of
    ``examples/vessel/vessel_controller.py`` computed by hand, and it tracks."""
    b0 = _build()
    b = _build(('loop.controller="backstepping"', _x0(b0), "controller.lam=[1.0, 1.5, 2.0]",
                "controller.kd=500.0"), t_final=6.0, record=("e", "tau"), decimate=100)
    p = b.params
    assert b.spec.loop.law.name == "backstepping"
    assert "plugin file" in registry.CONTROLLERS.origin("backstepping")
    r = simulate_jit(p, jax.random.key(0), b.spec)
    q, qd = np.asarray(p.x0[:3]), np.asarray(p.x0[3:])
    xd, xd_d, xd_dd = (np.asarray(v) for v in p.traj(jnp.asarray(0.0)))
    lam, kd, ki = np.array([1.0, 1.5, 2.0]), 500.0, 0.05  # ki: its declared default
    e = q - xd
    v_r, a_r = xd_d - lam * e, xd_dd - lam * (qd - xd_d) - ki * e  # z(0) = 0
    s = qd - v_r
    M = np.asarray(p.model.mass(jnp.asarray(q)))
    bias = np.asarray(p.model.inverse_dynamics(jnp.asarray(q), jnp.asarray(qd),
                                               jnp.zeros(3)))
    # x_hat(0) is the measurement; fa_hat(0) = M (nu2 - 0) with h2h(0) = h2(0): 0
    np.testing.assert_allclose(np.asarray(r.traj["tau"])[0], M @ a_r + bias - kd * s - e,
                               rtol=1e-10, atol=1e-10)
    err = np.abs(np.asarray(r.traj["e"]))
    assert err[-1].max() < 0.1 * err[0].max(), err[[0, -1]]


def test_parameter_gradient_matches_finite_differences():
    """``jax.grad`` through ``simulate`` w.r.t. a declared parameter (``LoopParams.user``)
    against central differences."""
    b0 = _build()
    b = _build(('loop.controller="pid_test"', "loop.observers=false", _x0(b0)), t_final=1.0,
               record=("e",), decimate=50)

    @jax.jit
    def loss(kp):
        user = {"controller": {**b.params.user["controller"], "kp": kp}}
        p = b.params.__class__(**{**{f: getattr(b.params, f) for f in
                                     b.params.__dataclass_fields__}, "user": user})
        return jnp.sum(simulate(p, jax.random.key(0), b.spec).traj["e"] ** 2)

    kp0 = jnp.array([1.0, 2.0, 1.5])
    g = np.asarray(jax.grad(loss)(kp0))
    h = 1e-5
    fd = np.array([(loss(kp0.at[i].add(h)) - loss(kp0.at[i].add(-h))) / (2 * h)
                   for i in range(3)])
    assert np.all(np.abs(g) > 1e-3)
    np.testing.assert_allclose(g, fd, rtol=1e-6)


def test_user_observer_and_residual_simulate_and_set_thresholds():
    """The Luenberger observer (its own state in ``LoopState.obs``) and the lagged residual
    (state in ``LoopState.eso``) from the plugin file, with the PID: the observer converges to
    the state; a small threshold study runs on them."""
    from jaxftc import studies

    b0 = _build()
    sets = ('loop.controller="pid_test"', 'loop.actuator_observer="luenberger_test"',
            'loop.residual="lag_test"', "observer.omega=8.0")
    b = _build((*sets, _x0(b0)), t_final=3.0, record=("x", "x_hat", "rfa"), decimate=100)
    assert b.spec.loop.observer.name == "luenberger_test"
    r = simulate_jit(b.params, jax.random.key(0), b.spec)
    assert r.final.obs.shape == (6,) and r.final.ctrl.shape == (3,) and r.final.eso.shape == (3,)
    x, xh = np.asarray(r.traj["x"]), np.asarray(r.traj["x_hat"])
    np.testing.assert_allclose(xh[0], x[0], atol=1e-12)  # init: the measurement
    np.testing.assert_allclose(xh[-1], x[-1], atol=1e-6)
    # a small threshold study on the noisy scenario with the user's controller and residual
    sc = scenarios.load("thesis-ch3-noise", sets=('loop.controller="pid_test"',
                                                  'loop.residual="lag_test"', "residual.T=0.2",
                                                  "sim.t_final=12"))
    out = studies.thresholds(sc, 4, seed=0)
    thr = np.asarray([out["thresholds"][c] for c in out["channels"]], dtype=float)
    assert out["controller"] == "pid_test" and out["ok_runs"] == 4
    assert np.all(np.isfinite(thr) & (thr > 0)), out["thresholds"]


def test_tune_moves_a_declared_parameter_within_its_bounds(tmp_path, monkeypatch, capsys):
    """``jaxftc tune --params controller.ki,controller.lam``: the parameters move, the
    interval [0, 2] of ``ki`` holds under a large step (it saturates there), and the overlay
    writes [controller]."""
    from jaxftc.cli import main

    monkeypatch.setenv(registry.PLUGINS_ENV, str(VESSEL_CONTROLLER))
    b0 = _build()
    out = tmp_path / "tuned.toml"
    rc = main(["tune", "thesis-ch3", "--set", 'loop.controller="backstepping"', "--set",
               _x0(b0, (0.5, -0.3, 0.2)), "--set", "sim.t_final=4", "--params",
               "controller.ki,controller.lam", "--steps", "3", "--batch", "1", "--lr", "50",
               "--t-final", "4", "--json", "--out", str(out)])
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0, rep.get("refused")
    before, after = rep["params_before"], rep["params_after"]
    assert before["controller.ki"] == pytest.approx([0.05] * 3)
    assert not np.allclose(after["controller.lam"], before["controller.lam"])
    ki = np.asarray(after["controller.ki"])
    assert np.all((ki >= 0.0) & (ki <= 2.0)) and not np.allclose(ki, 0.05)
    assert "[controller]" in out.read_text()
