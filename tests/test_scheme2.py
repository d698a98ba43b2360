"""Scheme 2 (chapter 4, FTC2): the sliding term sees only the sensor-fault-free output w2,
the closed loop against the independent NumPy loop, the printed design's refusal, and the
actuator-fault estimates from the sliding term on a shortened scenario."""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import oracle
import pytest
from conftest import oracle_design, oracle_gains, short_scenario

from jaxftc import controllers, scenarios, sv
from jaxftc.closedloop import LoopState, evaluate, initial_state
from jaxftc.design import DesignWarning
from jaxftc.design.errors import DesignError
from jaxftc.simulate import simulate_jit

N_ORACLE = 1500
ALLOW = ("design.allow_unverified_design=true",)

#: faults compressed into the 1.5 s of the oracle comparison (as in test_scheme1)
ORACLE_FAULTS = [
    {"kind": "ramp_hold", "target": "sensor", "channel": 0, "onset": 0.3, "magnitude": 3.0,
     "duration": 0.4},
    {"kind": "step", "target": "actuator", "channel": 0, "onset": 0.8, "magnitude": 1.0},
    {"kind": "step", "target": "actuator", "channel": 1, "onset": 1.0, "magnitude": 2.0},
    {"kind": "step", "target": "actuator", "channel": 2, "onset": 1.2, "magnitude": 0.01},
]


@functools.cache
def _built(name: str, sets: tuple[str, ...] = ()):
    """A built scenario (design, checks and params; nothing compiled)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        return scenarios.build(scenarios.load(name, sets=sets), t_final=1.0)


def _perturbed_state(b, rng) -> LoopState:
    """A closed-loop state off the trajectory (so v is neither 0 nor in the boundary layer)."""
    p, cfg = b.params, b.spec.loop
    X0 = initial_state(p, cfg, jnp.zeros(p.x0.shape[0]))
    return jax.tree_util.tree_map(lambda a: a + 0.3 * jnp.asarray(rng.standard_normal(a.shape)),
                                  X0)


def test_sliding_term_uses_only_w2():
    """y -> y + Ds d leaves w2 = (S y)[n-m:] unchanged (S Ds = [Ds1; 0]), hence v and nu_c;
    through the whole closed-loop RHS the FTC2 estimate M(x1h) (nu_c - Delta_f_nom) (psi,
    the only argument of M, has no Ds entry) and q1h' are unchanged, while z' = w1 and tau see
    the perturbation."""
    b = _built("thesis-ch4")
    p, cfg, d = b.params, b.spec.loop, b.params.design
    assert cfg.controller == "ftc2" and cfg.actuator_observer == "none"
    nm = d.Ds1.shape[0]
    Ds = np.asarray(d.Ds)
    np.testing.assert_array_equal(np.asarray(d.S @ d.Ds)[nm:], 0.0)
    rng = np.random.default_rng(5)
    ev = jax.jit(evaluate, static_argnums=1)
    t = jnp.asarray(47.3)  # sensor and actuator faults active
    xd, xd_d, _ = p.traj(t)
    for _ in range(4):
        X = _perturbed_state(b, rng)
        y = np.asarray(p.design.C_out @ X.x) + rng.standard_normal(6)
        dd = 5.0 * rng.standard_normal(Ds.shape[1])
        out = []
        for yy in (y, y + Ds @ dd):
            h2m = d.C4_inv @ (d.S @ jnp.asarray(yy))[nm:]
            out.append(controllers.ftc2_sliding_term(d, p.gains.rho_c, p.gains.delta_c, h2m,
                                                     xd, xd_d))
        (nu_a, v_a), (nu_b, v_b) = out
        assert float(jnp.linalg.norm(sv.arr(v_a))) > 10 * float(p.gains.delta_c)
        np.testing.assert_allclose(np.asarray(v_b), np.asarray(v_a), rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(nu_b), np.asarray(nu_a), rtol=0, atol=1e-12)

        nu0 = jnp.asarray(rng.standard_normal(6))
        dX_a, s_a = ev(p, cfg, X, t, nu0, jnp.zeros(3))
        dX_b, s_b = ev(p, cfg, X, t, nu0 + jnp.asarray(Ds @ dd), jnp.zeros(3))
        np.testing.assert_allclose(np.asarray(s_b["fa_hat"]), np.asarray(s_a["fa_hat"]),
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(dX_b.q1h), np.asarray(dX_a.q1h), rtol=0,
                                   atol=1e-12)
        assert np.abs(np.asarray(dX_b.z) - np.asarray(dX_a.z)).max() > 1e-3  # w1 does see Ds d
        assert np.abs(np.asarray(s_b["tau"]) - np.asarray(s_a["tau"])).max() > 1e-3  # x_hat does too


def test_against_numpy_oracle():
    """FTC2 closed loop vs the NumPy loop on 1.5 s with all four faults (to 1e-9), the
    oracle's design matrices derived from jaxftc's S0 and L0 alone. The oracle integrates h2h
    even in ftc2 (unused); jaxftc holds it (actuator_observer = "none")."""
    sc = scenarios.load("thesis-ch4")
    sc["faults"] = [dict(f) for f in ORACLE_FAULTS]
    sc = scenarios.merge(sc, {"sim": {"t_final": N_ORACLE * 1e-3}})
    b = scenarios.build(sc, record=("x", "tau", "fa_hat", "fs_hat", "rfa", "rfs", "x_hat"),
                        decimate=1)
    r = simulate_jit(b.params, jax.random.key(0), b.spec)
    # the oracle takes only S0 and L0 of jaxftc's design (method printed_T3_identity) and
    # derives every other matrix itself [2.9-2.11, 2.27-2.28]
    d = b.params.design
    design = oracle.design_from_S0_L0(np.asarray(d.S0), np.asarray(d.L0), np.asarray(d.Ds),
                                      np.asarray(d.C_out), sc["design"]["lambda1"])
    np.testing.assert_allclose(np.asarray(d.T3), np.eye(3), atol=1e-12)
    for k, v in oracle_design(d).items():
        np.testing.assert_allclose(v, design[k], rtol=1e-12, atol=1e-12, err_msg=k)
    o = oracle.simulate_numpy(design, oracle_gains(b.params.gains),
                              scheme="ftc2", faults=ORACLE_FAULTS, N=N_ORACLE, dt=1e-3)
    fa = np.asarray(r.traj["fa_hat"])
    assert np.abs(fa[-1]).max() > 0.5  # the faults are estimated within the window
    for k in ("x", "tau", "fa_hat", "fs_hat", "rfa", "rfs", "x_hat"):
        a, e = np.asarray(r.traj[k]), o[k]
        err = np.abs(a - e).max() / max(1.0, np.abs(e).max())
        assert err < 1e-9, (k, err)
    X = r.final
    jf = np.concatenate([np.asarray(v) for v in (X.x, X.z, X.q1h, X.q2h, X.rfa, X.rfs)])
    n, m, p = 6, 3, 1
    sizes = [n, n - m, m, n - m, m, m, p]
    off = np.concatenate([[0], np.cumsum(sizes)])
    keep = np.concatenate([np.arange(off[i], off[i + 1]) for i in (0, 1, 2, 3, 5, 6)])
    np.testing.assert_allclose(jf, o["X_final"][keep], rtol=1e-9, atol=1e-9)


def test_printed_design_refused_with_eigenvalue():
    sc = scenarios.load("thesis-ch4-printed")
    with pytest.raises(ValueError, match=r"0\.175") as ei:
        scenarios.build(sc, t_final=1.0)
    assert isinstance(ei.value, DesignError)
    assert ei.value.condition == "minus_T3_hurwitz"
    sc = scenarios.load("thesis-ch4-printed", sets=ALLOW)
    with pytest.warns(DesignWarning) as rec:
        b = scenarios.build(sc, t_final=1.0)
    msgs = [str(w.message) for w in rec]
    assert any("0.175" in w and "allow" in w for w in msgs), msgs
    assert any("KYP" in w and "fails" in w for w in msgs), msgs
    assert b.spec.loop.controller == "ftc2"
    ev = np.sort(np.linalg.eigvals(np.asarray(b.params.design.T3)).real)
    np.testing.assert_allclose(ev, [-0.175, 0.0, 1.0], atol=1e-3)


def test_cli_refuses_printed_design(capsys):
    from jaxftc.cli import main

    assert main(["simulate", "thesis-ch4-printed", "--t-final", "0.01", "--json"]) == 2
    assert "0.175" in capsys.readouterr().err


def test_design_checks_of_the_builtins():
    """thesis-ch4 (T3 = I, K1 = 1.5): strict KYP, no warning; the large-disturbance pair keeps
    K1 = 1 = T3: the KYP condition is only marginal (a DesignWarning)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", DesignWarning)
        b = scenarios.build(scenarios.load("thesis-ch4"), t_final=1.0)
    np.testing.assert_allclose(np.asarray(b.params.design.T3), np.eye(3), atol=1e-9)
    with pytest.warns(DesignWarning, match="marginal"):
        scenarios.build(scenarios.load("large-disturbance-ftc2"), t_final=1.0)
    b1 = _built("large-disturbance-ftc1")
    assert b1.spec.loop.controller == "ftc1" and b1.spec.loop.stochastic
    np.testing.assert_allclose(np.asarray(b1.params.current.dc0), [4.0, 10.0, 0.0])
    np.testing.assert_allclose(np.asarray(b1.params.current.dc_nom), 0.0)
    # rule [3.17]: rho2 above |M^-1 dc| + |M^-1 fa| on the trajectory (psi = 1), with margin
    Minv = np.linalg.inv(np.asarray(b1.params.model.mass(b1.params.x0[:3])))
    need = np.linalg.norm(Minv @ [4.0, 10.0, 0.0]) + np.linalg.norm(Minv @ [1.0, 2.0, 0.01])
    assert 0.15 < need < 0.2 and float(b1.params.gains.rho2) > 4 * need


#: notebook 02's record list and small-size horizon (``notebooks/02_thesis_chapter4.py``,
#: ``run()``): simulated at them, the test below runs the notebook's compiled scheme-2 program
#: (the persistent compilation cache shares it between the kernel and this process)
NB02_RECORD = ("e", "x", "x_hat", "fa", "fa_hat", "fs", "fs_hat", "dc")
NB02_T_FINAL = 16.0


def test_short_scenario_estimates_actuator_faults():
    """thesis-ch4 on 16 s (sensor ramp 2-3 s, actuator steps at 4, 5, 6 s): estimates zero
    before the faults, accurate from 2 s after each fault to the end, tracking within 2e-3."""
    b = scenarios.build(short_scenario("thesis-ch4", NB02_T_FINAL), record=NB02_RECORD,
                        t_final=NB02_T_FINAL)
    r = simulate_jit(b.params, jax.random.key(0), b.spec)
    tr = {k: np.asarray(v) for k, v in r.traj.items()}
    t = tr["t"][:, 0]
    assert bool(r.ok) and all(np.all(np.isfinite(v)) for v in tr.values())
    faults = b.fault_specs
    first = min(f["onset"] for f in faults)
    pre = (t >= 1.0) & (t < first)
    assert np.abs(tr["fa_hat"][pre]).max() < 1e-6 and np.abs(tr["fs_hat"][pre]).max() < 1e-6
    limits = {0: 0.1, 1: 0.1, 2: 0.005}
    for f in faults:
        w = t >= f["onset"] + f.get("duration", 0.0) + 2.0
        if f["target"] == "actuator":
            ch = f["channel"]
            np.testing.assert_allclose(tr["fa"][w, ch], f["magnitude"], rtol=1e-12)
            err = np.abs(tr["fa_hat"][w, ch] - tr["fa"][w, ch]).mean()
            assert err < limits[ch], (ch, err)
        else:
            np.testing.assert_allclose(tr["fs"][w, 0], f["magnitude"], rtol=1e-12)
            assert np.abs(tr["fs_hat"][w, 0] - tr["fs"][w, 0]).max() < 2e-3
    assert np.abs(tr["e"][t >= first]).max() < 2e-3, np.abs(tr["e"]).max(0)


@pytest.mark.slow
def test_full_length_thesis_ch4_and_printed():
    """The issue-5 claims at 100 s (about 30 s on a 2-core CPU)."""
    from jaxftc.run import run_scenario

    _, _, s = run_scenario(scenarios.load("thesis-ch4"), record=False)
    assert all(v < 2e-3 for v in s["tracking_max"].values()), s["tracking_max"]
    est = s["estimate_error"]
    assert est["fa1"]["mean"] < 0.1 and est["fa2"]["mean"] < 0.1 and est["fa3"]["mean"] < 5e-3
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        _, r, _ = run_scenario(scenarios.load("thesis-ch4-printed", sets=ALLOW), record=True)
    yaw = np.abs(np.asarray(r.traj["e"])[0, :, 2])
    assert yaw[-1] > 0.1 and yaw[-1] > 100 * s["tracking_max"]["psi"]
