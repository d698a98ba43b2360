"""Gradient tuning (issue 7): gradients vs central differences, no NaN at a zero sliding
error, optimiser steps reduce the loss, re-certification, overlay round trip, CLI.

One problem (thesis-ch3-noise, 2.5 s, the SHORT_FAULTS sequence compressed to start at 0.3 s,
batch 2, every scheme-1 tunable parameter, every loss term on, the isolation term with a
compressed decision window) is shared by all tests so its two programs (loss, forward-mode
gradient) compile once. Scheme 2's ``rho_c, delta_c`` have a second, smaller problem
(thesis-ch4-noise, 1 s, the same faults and keys; one program: forward mode, whose value also
serves the central differences).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import tomllib
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SHORT_FAULTS

from jaxftc import scenarios, sv, tuning
from jaxftc.design.bounds import STIFF_MAX

T = 2.5
#: SHORT_FAULTS (onsets 2-6 s, ramp 1 s) compressed 0.07x: ramp 0.14-0.21 s, steps at 0.28,
#: 0.35, 0.42 s, so every estimate window [end + 2 s, 2.5 s] holds 80-290 samples
FAULTS = tuning.compress_faults([dict(f) for f in SHORT_FAULTS], 0.07)
WEIGHTS = tuning.LossWeights(effort=1e-3, residual=1.0, prefault=1.0, isolation=1.0)
PREFAULT_START = 0.02
#: the isolation decision window [onset + 0.1, onset + 1.0) s (5-15 s in the confusion study)
ISO_WINDOW = (0.1, 1.0)
#: the scheme-1 tunables (rho_c, delta_c belong to the FTC2 controller, omega_e to the ESO
#: residual)
SCHEME1 = tuple(n for n in tuning.TUNABLE if n not in ("rho_c", "delta_c", "omega_e"))
#: scheme 2: horizon and parameters of the second problem
T2 = 1.0
SCHEME2 = ("rho_c", "delta_c")


def _scenario():
    sc = scenarios.load("thesis-ch3-noise")
    sc["faults"] = [dict(f) for f in FAULTS]
    return sc


@pytest.fixture(scope="module")
def prob():
    return tuning.make_problem(_scenario(), params=SCHEME1, t_final=T, weights=WEIGHTS,
                               prefault_start=PREFAULT_START, isolation_window=ISO_WINDOW)


@pytest.fixture(scope="module")
def prob2():
    sc = scenarios.load("thesis-ch4-noise")
    sc["faults"] = [dict(f) for f in FAULTS]
    # the isolation term (a fault-free twin per realisation) is covered by ``prob``
    return tuning.make_problem(sc, params=SCHEME2, t_final=T2,
                               weights=dataclasses.replace(WEIGHTS, isolation=0.0),
                               prefault_start=PREFAULT_START)


@pytest.fixture(scope="module")
def keys(prob):
    return prob.keys(0, 2)


@pytest.fixture(scope="module")
def grad0(prob, keys):
    return prob.value_and_grad(prob.u0(), keys, "forward")


def test_every_term_is_active(prob, grad0):
    total, comps, nan_runs, _ = grad0
    assert nan_runs == 0 and math.isfinite(total)
    for name, v in comps.items():
        assert v != 0, f"loss term {name} is zero: the test would not exercise it"
        if not name.startswith(("capture_", "isolation_")):  # signed
            assert v > 0, name
    assert prob.notes == ()
    # the isolation term is log(fault-free rms / |fault response over the decision window|)
    for c in prob.channels:
        snr = abs(comps[f"capture_{c}"]) / math.sqrt(comps[f"level_{c}"])
        assert comps[f"isolation_{c}"] == pytest.approx(-math.log(snr), rel=1e-9)
    iso = sum(comps[f"isolation_{c}"] for c in prob.channels)
    lin = (comps["tracking"] + sum(comps[f"estimate_{c}"] for c in prob.channels)
           + 1e-3 * comps["effort"] + sum(comps[f"residual_{c}"] + comps[f"prefault_{c}"]
                                          for c in prob.channels))
    assert total == pytest.approx(lin + iso, rel=1e-12)


def test_parametrisation_keeps_the_conditions(prob):
    u0 = prob.u0()
    base = {k: np.asarray(v) for k, v in tuning.base_values(prob.params).items()}
    ph = prob.all_physical(u0)
    for k in SCHEME1:
        np.testing.assert_allclose(ph[k], base[k], rtol=1e-12)
    rng = np.random.default_rng(0)
    dt, pz = prob.spec.dt, prob.pz
    for _ in range(20):
        u = {k: v + 4.0 * jnp.asarray(rng.standard_normal(np.shape(v))) for k, v in u0.items()}
        v = prob.all_physical(u)
        assert min(v["K0"]) > 0 and min(v["K1"]) > 0 and v["tau_f"] > 0
        assert v["rho1"] > pz.rho1_lo > 0 and v["rho2"] > pz.rho2_lo > 0
        assert v["rho1"] / (2 * v["lambda1"]) / v["delta1"] * dt < STIFF_MAX
        assert v["rho2"] / v["delta2"] * dt < STIFF_MAX
        back = tuning.from_physical(v, prob.params, pz)
        for k in u:
            np.testing.assert_allclose(np.asarray(back[k]), np.asarray(u[k]), rtol=1e-6,
                                       atol=1e-6)
    # the tuned design rebuilt in JAX is the checked design at that lambda1
    from jaxftc import design as dz

    lam = 0.37
    p = tuning.inject(prob.params, {"lambda1": jnp.asarray(lam)}, ("lambda1",))
    ref = dz.thesis_printed_design(lambda1=lam).design
    np.testing.assert_allclose(np.asarray(p.design.L1), np.asarray(ref.L1), atol=1e-12)
    np.testing.assert_allclose(np.asarray(p.design.P02), np.asarray(ref.P02), atol=1e-12)


def _check_central_differences(prob, keys, grad, value):
    """d loss / d (every tuned physical parameter) from ``grad`` (in u) vs central differences
    of ``value(u)`` with a relative step of 1e-4 (float64): relative error < 1e-4."""
    u0 = prob.u0()
    g = tuning.physical_gradient(prob, u0, grad)
    ph0 = prob.physical(u0)
    for name in prob.names:
        for i in range(np.size(ph0[name])):
            def at(s, name=name, i=i):
                v = {k: np.array(x, dtype=float) for k, x in ph0.items()}
                h = 1e-4 * abs(float(np.ravel(v[name])[i]))
                np.ravel(v[name])[i] += s * h
                return value(tuning.from_physical(v, prob.params, prob.pz)), h

            (lp, h), (lm, _) = at(1.0), at(-1.0)
            fd = (lp - lm) / (2 * h)
            ad = float(np.ravel(g[name])[i])
            assert ad != 0.0, name
            rel = abs(ad - fd) / abs(fd)
            assert rel < 1e-4, f"{name}[{i}]: AD {ad:.10e} FD {fd:.10e} rel {rel:.2e}"


def test_gradient_matches_central_differences(prob, keys, grad0):
    """Scheme 1, every tunable parameter, every loss term (isolation included)."""
    _check_central_differences(prob, keys, grad0[3], lambda u: prob.loss(u, keys)[0])


def test_gradient_matches_central_differences_ftc2(prob2, keys):
    """Scheme 2's sliding-term gains ``rho_c, delta_c`` (thesis-ch4-noise, 1 s; the forward-mode
    program gives both the gradient and the values for the differences: one compile)."""
    total, comps, nan_runs, grad = prob2.value_and_grad(prob2.u0(), keys, "forward")
    assert nan_runs == 0 and math.isfinite(total) and comps["tracking"] > 0
    _check_central_differences(prob2, keys, grad,
                               lambda u: prob2.value_and_grad(u, keys, "forward")[0])


def test_gradient_matches_central_differences_eso(keys):
    """The ESO residual's bandwidth ``omega_e`` (``loop.residual = "eso"``, 1 s, every loss
    term: the residual, pre-fault and isolation terms read the ESO's filtered estimate)."""
    sc = _scenario()
    sc["loop"] = {**sc.get("loop", {}), "residual": "eso"}
    pe = tuning.make_problem(sc, params=("omega_e",), t_final=T2, weights=WEIGHTS,
                             prefault_start=PREFAULT_START, isolation_window=ISO_WINDOW)
    total, comps, nan_runs, grad = pe.value_and_grad(pe.u0(), keys, "forward")
    assert nan_runs == 0 and math.isfinite(total)
    _check_central_differences(pe, keys, grad,
                               lambda u: pe.value_and_grad(u, keys, "forward")[0])


def test_no_nan_gradient_at_zero_sliding_error(prob, grad0):
    """At t = 0 the observers start at the measurement, so both SMO errors are exactly 0
    (noise-free thesis-ch3 here); gradients of the closed-loop RHS there (reverse mode), of
    each sliding term at an exactly zero error (sensor SMO with P02, actuator SMO, FTC2's
    nu_c; both modes) and of the tuning loss (forward mode; it passes through t = 0 where the
    errors are zero too) are finite."""
    from jaxftc import closedloop, controllers, observers

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        b = scenarios.build(scenarios.load("thesis-ch3", sets=("faults=[]",)), t_final=0.01,
                            decimate=0)
    p, cfg = b.params, b.spec.loop
    n, m = p.x0.shape[0], b.m
    d = p.design
    X = closedloop.initial_state(p, cfg, jnp.zeros(n))
    assert np.all(np.asarray(X.z - X.q2h) == 0.0)  # sensor SMO error w3 - w3h [3.6]
    w2 = (d.S @ sv.arr(closedloop.measure(p, X.x, jnp.zeros(()), jnp.zeros(n))))[d.Ds1.shape[0]:]
    assert np.all(np.asarray(d.C4_inv @ w2 - X.h2h) == 0.0)  # actuator SMO error [3.7]

    def rhs(gains):
        dX, sig = closedloop.evaluate(dataclasses.replace(p, gains=gains), cfg, X,
                                      jnp.zeros(()), jnp.zeros(n), jnp.zeros(m))
        return sum(jnp.sum(v) for v in jax.tree_util.tree_leaves((dX, sig)))

    def terms(rho, delta):
        z3, zm = jnp.zeros(3), jnp.zeros(m)
        nu_c, _ = controllers.ftc2_sliding_term(d, rho, delta, zm, zm, zm)
        return (jnp.sum(sv.arr(observers.unit_injection(rho, z3, delta, d.P02)))
                + jnp.sum(sv.arr(observers.actuator_injection(rho, delta, zm, zm)))
                + jnp.sum(sv.arr(nu_c)))

    zm = jnp.zeros(m)
    assert np.all(np.asarray(controllers.ftc2_sliding_term(d, 0.5, 0.01, zm, zm, zm)[1]) == 0)
    grads = [jax.jit(jax.grad(rhs))(p.gains)]  # forward mode through the loop: grad0
    for f in (jax.grad, jax.jacfwd):
        grads.append(dict(zip(("rho", "delta"), f(terms, argnums=(0, 1))(1.0, 0.01),
                              strict=True)))
    grads.append(grad0[3])
    for g in grads:
        leaves = dataclasses.asdict(g) if dataclasses.is_dataclass(g) else g
        for k, v in leaves.items():
            assert np.all(np.isfinite(np.asarray(v))), f"NaN gradient w.r.t. {k}"


def test_optimiser_steps_reduce_the_training_loss(prob):
    out = tuning.tune(prob, steps=2, batch=2, heldout=2, seed=0, lr=0.05, mode="forward")
    assert out["mode"] == "forward" and out["loss_after"] < out["loss_before"]
    assert len(out["history"]) == 3 and out["history"][0]["loss"] == out["loss_before"]
    assert all(math.isfinite(h["loss"]) for h in out["history"])
    assert set(out["params_after"]) == set(SCHEME1)
    assert out["params_before"]["rho1"] == pytest.approx(6.0)
    for k in ("train_before", "train_after", "heldout_before", "heldout_after"):
        assert set(out["components"][k]) == set(prob.components)
    assert math.isfinite(out["heldout_before"]) and math.isfinite(out["heldout_after"])
    rc = tuning.recertify(prob.scenario, out["all_params_after"], prob.names)
    assert rc["ok"], rc["failures"]


def test_recertify_refuses_broken_conditions(prob):
    good = prob.all_physical(prob.u0())
    assert tuning.recertify(prob.scenario, good, prob.names)["ok"]
    bad_rho = dict(good, rho1=4.0)  # below |Ds1| fs_max = 4.24
    with pytest.raises(tuning.TuningRefused, match="rho1_bound"):
        tuning.recertify(prob.scenario, bad_rho, prob.names)
    bad_stiff = dict(good, delta2=1e-4)  # rho2 / delta2 * dt = 10
    with pytest.raises(tuning.TuningRefused, match="stiffness_actuator"):
        tuning.recertify(prob.scenario, bad_stiff, prob.names)
    rep = tuning.recertify(prob.scenario, dict(good, lambda1=-0.1), prob.names,
                           raise_on_failure=False)
    assert not rep["ok"] and any(f.startswith("design") for f in rep["failures"])


def test_scheme2_parameters(prob2):
    """rho_c, delta_c: default sets, the parametrisation keeps rho_c above its bound and the
    RK4 bound, the re-certification checks them (and refuses them for scheme 1)."""
    sc4 = scenarios.load("thesis-ch4-noise")
    assert tuning.default_params(sc4) == ("K0", "K1", "rho1", "rho_c")
    assert tuning.default_params(sc4, "isolation") == ("rho_c", "delta_c", "tau_f")
    sc3 = scenarios.load("thesis-ch3-noise")
    assert tuning.default_params(sc3) == ("K0", "K1", "rho1", "rho2")
    assert tuning.default_params(sc3, "isolation") == ("rho2", "delta2", "tau_f")
    with pytest.raises(ValueError, match="no effect"):
        tuning.make_problem(sc3, params=("rho_c",), t_final=0.01)
    lo = prob2.pz.rho_c_lo
    assert lo == pytest.approx(prob2.bounds["rho_c"]) and 0.05 < lo < 0.2  # 0.0709 here
    dt = prob2.spec.dt
    u0 = prob2.u0()
    rng = np.random.default_rng(1)
    for _ in range(20):
        u = {k: v + 4.0 * jnp.asarray(rng.standard_normal(np.shape(v))) for k, v in u0.items()}
        v = prob2.all_physical(u)
        assert v["rho_c"] > lo and v["rho_c"] / v["delta_c"] * dt < STIFF_MAX
        back = tuning.from_physical(v, prob2.params, prob2.pz)
        for k in u:
            np.testing.assert_allclose(np.asarray(back[k]), np.asarray(u[k]), rtol=1e-6,
                                       atol=1e-6)
    pz1 = dataclasses.replace(prob2.pz, names=("rho_c",))  # delta_c fixed: sigmoid map
    v = tuning.to_physical({"rho_c": jnp.asarray(30.0)}, prob2.params, pz1)
    assert lo < float(v["rho_c"]) < STIFF_MAX * 0.01 / dt
    good = prob2.all_physical(u0)
    assert tuning.recertify(prob2.scenario, good, prob2.names)["ok"]
    with pytest.raises(tuning.TuningRefused, match="rho_c_bound"):
        tuning.recertify(prob2.scenario, dict(good, rho_c=0.05), prob2.names)
    with pytest.raises(tuning.TuningRefused, match="stiffness_controller"):
        tuning.recertify(prob2.scenario, dict(good, delta_c=5e-5), prob2.names)


def test_isolation_faults_one_at_a_time():
    """--isolation-faults: the confusion study's sizes, one fault per decision window."""
    fs = tuning.isolation_faults(("fa1", "fa2", "fa3", "fs"), 3)
    assert [f["magnitude"] for f in fs] == [1.0, 2.0, 0.01, 3.0]
    assert [f["onset"] for f in fs] == [25.0, 45.0, 65.0, 85.0]
    sc = scenarios.load("thesis-ch3-noise")
    sc["faults"] = fs
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        b = scenarios.build(sc, t_final=0.01, decimate=0)
    from jaxftc import faults as fl

    for t, want in ((30.0, [1, 0, 0, 0]), (41.0, [0, 0, 0, 0]), (55.0, [0, 1, 0, 0]),
                    (75.0, [0, 0, 1, 0]), (95.0, [0, 0, 0, 1])):
        lv = [float(fl._profile_k(b.params.faults, k, jnp.asarray(t))[0]) != 0 for k in range(4)]
        assert lv == [bool(x) for x in want], t
    red = tuning.loss_reductions(fs, 3, 1, 100.0, 10.0, isolation=True)
    np.testing.assert_allclose(np.asarray(red.windows[6:10]),
                               [[30, 40], [50, 60], [70, 80], [90, 100]])
    np.testing.assert_allclose(np.asarray(red.windows[10]), [10, 101])


def test_overlay_round_trips(prob, tmp_path):
    vals = dict(prob.all_physical(prob.u0()), K0=[1.5, 0.7, 2.0], rho2=0.9, lambda1=0.2,
                tau_f=0.5)
    path = tuning.write_overlay(tmp_path / "tuned.toml", vals, prob.names, header="test")
    assert tomllib.loads(path.read_text())["gains"]["K0"] == [1.5, 0.7, 2.0]
    sc = scenarios.load("thesis-ch3-noise", overlays=(str(path),))
    assert sc["design"]["lambda1"] == 0.2 and sc["gains"]["rho2"] == 0.9
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        b = scenarios.build(sc, t_final=0.01, decimate=0)
    np.testing.assert_allclose(np.diag(np.asarray(b.params.gains.K0)), [1.5, 0.7, 2.0])
    np.testing.assert_allclose(np.asarray(b.params.design.P02), np.eye(3) / 0.4, atol=1e-12)
    assert float(b.params.gains.tau_f) == 0.5


def test_cli_tune_json_and_overlay(prob, tmp_path, capsys):
    """``tune`` end to end with 0 steps (reuses the compiled loss: same spec and problem)."""
    from jaxftc.cli import tune as cli_tune

    faults = tmp_path / "faults.toml"
    import tomli_w

    faults.write_text(tomli_w.dumps({"faults": FAULTS}))
    ap = argparse.ArgumentParser()
    cli_tune.add_parsers(ap.add_subparsers())
    out = tmp_path / "tuned.toml"
    args = ap.parse_args(["tune", "thesis-ch3-noise", "--overlay", str(faults), "--params",
                          ",".join(SCHEME1), "--steps", "0", "--batch", "2",
                          "--t-final", str(T), "--effort-weight", "1e-3",
                          "--residual-weight", "1", "--prefault-weight", "1",
                          "--isolation-weight", "1", "--isolation-window",
                          *(str(x) for x in ISO_WINDOW),
                          "--prefault-start", str(PREFAULT_START), "--json", "--out",
                          str(out)])
    assert args.func(args) == 0
    d = json.loads(capsys.readouterr().out)
    for k in ("params_before", "params_after", "loss_before", "loss_after", "heldout_before",
              "heldout_after", "components", "wall_s"):
        assert k in d
    assert d["certified"] and d["loss_after"] == pytest.approx(d["loss_before"])
    assert d["loss"] == "default" and "isolation_fa1" in d["components"]["heldout_before"]
    sc = scenarios.load("thesis-ch3-noise", overlays=(str(out),))
    assert sc["gains"]["rho1"] == pytest.approx(6.0) and sc["design"]["lambda1"] == \
        pytest.approx(0.1)
    # the overlay's header is the command that reproduces it, scenario edits included
    header = out.read_text().splitlines()[0]
    for piece in (f"--overlay {faults}", "--t-final 2.5", "--effort-weight 0.001",
                  "--isolation-window", "--prefault-start", "--steps 0 --batch 2"):
        assert piece in header, (piece, header)


def test_cli_tune_refused_exits_3(prob, tmp_path, capsys, monkeypatch):
    """Exit status 3 when the re-certification refuses the tuned gains: ``tune`` (0 steps,
    the compiled loss of the test above) hands back rho1 = 1e4, whose boundary layer breaks the
    RK4 stiffness bound (rho1 / delta1 dt = 500 > 2.5); the real recertify refuses it, the
    message says so, and no overlay is written."""
    from jaxftc.cli import tune as cli_tune

    real = tuning.tune

    def tune_then_break(*a, **kw):
        out = real(*a, **kw)
        out["all_params_after"] = {**out["all_params_after"], "rho1": 1e4}
        return out

    monkeypatch.setattr(tuning, "tune", tune_then_break)
    faults = tmp_path / "faults.toml"
    import tomli_w

    faults.write_text(tomli_w.dumps({"faults": FAULTS}))
    ap = argparse.ArgumentParser()
    cli_tune.add_parsers(ap.add_subparsers())
    out = tmp_path / "tuned.toml"
    args = ap.parse_args(["tune", "thesis-ch3-noise", "--overlay", str(faults), "--params",
                          ",".join(SCHEME1), "--steps", "0", "--batch", "2",
                          "--t-final", str(T), "--effort-weight", "1e-3",
                          "--residual-weight", "1", "--prefault-weight", "1",
                          "--isolation-weight", "1", "--isolation-window",
                          *(str(x) for x in ISO_WINDOW),
                          "--prefault-start", str(PREFAULT_START), "--json", "--out",
                          str(out)])
    assert args.func(args) == 3
    cap = capsys.readouterr()
    d = json.loads(cap.out)
    assert d["certified"] is False and "rho1" in d["refused"], d.get("refused")
    assert "jaxftc tune: refused:" in cap.err and not out.exists()


def test_auto_mode_choice():
    assert tuning.choose_mode("auto", 4) == "forward"
    assert tuning.choose_mode("auto", 8) == "forward"  # the default K0, K1, rho1, rho2
    assert tuning.choose_mode("auto", 14) == "forward"  # every scheme-1 tunable of the AUV
    assert tuning.choose_mode("auto", 17) == "reverse"
    assert tuning.choose_mode("forward", 12) == "forward"
    with pytest.raises(ValueError, match="unknown mode"):
        tuning.choose_mode("sideways", 2)


@pytest.mark.slow
def test_reverse_mode_matches_forward_mode(prob, keys, grad0):
    """Checkpointed reverse mode (the ``auto`` choice above 16 parameters) gives the forward-
    mode gradient (slow: compiling the reverse program takes 20-60 s on 2 cores)."""
    total, _, _, g = prob.value_and_grad(prob.u0(), keys, "reverse")
    assert total == pytest.approx(grad0[0], rel=1e-12)
    for k, v in grad0[3].items():
        np.testing.assert_allclose(np.asarray(g[k]), np.asarray(v), rtol=1e-8, atol=0)


def test_tracking_start_moves_the_tracking_window():
    """``tracking_start`` starts window 0 (tracking and effort) there and leaves the other
    windows as they were; a start outside ``[0, t_final)`` is refused before anything
    compiles."""
    base = np.asarray(tuning.loss_reductions(FAULTS, 3, 3, T, PREFAULT_START).windows)
    late = np.asarray(tuning.loss_reductions(FAULTS, 3, 3, T, PREFAULT_START,
                                             tracking_start=1.5).windows)
    assert base[0, 0] == 0.0 and late[0, 0] == 1.5 and late[0, 1] == base[0, 1]
    np.testing.assert_array_equal(late[1:], base[1:])
    for bad in (T, -1.0, float("nan")):
        with pytest.raises(ValueError, match=r"tracking_start must be in \[0, t_final"):
            tuning.make_problem(_scenario(), params=("K0",), t_final=T, tracking_start=bad)
