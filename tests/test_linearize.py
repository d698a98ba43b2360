"""Linearisation (``jaxftc.linearize``, ``linearize_loop``, ``to_control``) against Jacobians
found without ``jax.jacfwd``: the AUV's and the two-link arm's dynamics written out in NumPy
([1.13]-[1.16]; the textbook arm of :mod:`jaxftc.plants.manipulator`), differentiated by
central differences, and their closed forms at rest."""

from __future__ import annotations

import importlib.util
import warnings

import numpy as np
import pytest

import jaxftc
from jaxftc import scenarios


def _build(name: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scenarios.build(scenarios.load(name, sets=("sim.t_final=1.0",)), decimate=0)


@pytest.fixture(scope="module")
def auv():
    return _build("thesis-ch3")


@pytest.fixture(scope="module")
def arm():
    return _build("arm-ftc1")


def central(f, x, h=1e-6):
    """(len(f(x)), len(x)) Jacobian of ``f`` by central differences, step ``h`` per entry."""
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h * max(1.0, abs(x[i]))
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * e[i]))
    return np.stack(cols, axis=1)


def _rot(psi):
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def auv_np(plant):
    """``(M(q), rhs(x, tau))`` of the AUV in NumPy, from its numbers [1.13]-[1.16], [3.51]."""
    MV, NV = np.asarray(plant.MV), np.asarray(plant.NV)
    Jm, Bm = np.asarray(plant.Jm), np.asarray(plant.B)
    m11, m22, m23 = (float(np.asarray(v)) for v in (plant.m11, plant.m22, plant.m23))

    def mass(q):
        R = _rot(q[2])
        return R @ MV @ R.T + Jm

    def rhs(x, tau):
        q, qd = x[:3], x[3:]
        R = _rot(q[2])
        u, v, r = R.T @ qd
        a, b = m22 * v + m23 * r, m11 * u
        CV = np.array([[0, 0, -a], [0, 0, b], [a, -b, 0]])
        S = np.array([[0, -r, 0], [r, 0, 0], [0, 0, 0]])
        C = R @ (CV - MV @ S) @ R.T
        D = R @ NV @ R.T + Bm
        return np.concatenate([qd, np.linalg.solve(mass(q), tau - C @ qd - D @ qd)])

    return mass, rhs


def arm_np(plant):
    """``(M, G, dG/dq, D, rhs)`` of the textbook two-link arm in NumPy (Spong 7.4.2)."""
    p = {k: float(np.asarray(v)) for k, v in plant.params._asdict().items()}
    Dm = np.asarray(plant.damping_matrix)

    def mass(q):
        c2 = np.cos(q[1])
        m11 = (p["m1"] * p["lc1"] ** 2 + p["m2"] * (p["l1"] ** 2 + p["lc2"] ** 2
               + 2 * p["l1"] * p["lc2"] * c2) + p["I1"] + p["I2"])
        m12 = p["m2"] * (p["lc2"] ** 2 + p["l1"] * p["lc2"] * c2) + p["I2"]
        return np.array([[m11, m12], [m12, p["m2"] * p["lc2"] ** 2 + p["I2"]]])

    def grav(q):
        g12 = p["m2"] * p["lc2"] * p["g"] * np.cos(q[0] + q[1])
        return np.array([(p["m1"] * p["lc1"] + p["m2"] * p["l1"]) * p["g"] * np.cos(q[0])
                         + g12, g12])

    def dgrav(q):
        s12 = p["m2"] * p["lc2"] * p["g"] * np.sin(q[0] + q[1])
        s1 = (p["m1"] * p["lc1"] + p["m2"] * p["l1"]) * p["g"] * np.sin(q[0])
        return -np.array([[s1 + s12, s12], [s12, s12]])

    def rhs(x, tau):
        q, qd = x[:2], x[2:]
        h = -p["m2"] * p["l1"] * p["lc2"] * np.sin(q[1])
        C = np.array([[h * qd[1], h * (qd[0] + qd[1])], [-h * qd[0], 0.0]])
        return np.concatenate([qd, np.linalg.solve(mass(q), tau - C @ qd - Dm @ qd
                                                   - grav(q))])

    return mass, grav, dgrav, Dm, rhs


def _check_against_differences(lin, rhs, rtol=1e-6):
    x, u = lin.x, lin.u
    A = central(lambda z: rhs(z, u), x)
    B = central(lambda v: rhs(x, v), u)
    scale_a, scale_b = max(1.0, np.abs(A).max()), max(1.0, np.abs(B).max())
    np.testing.assert_allclose(lin.A, A, rtol=0, atol=rtol * scale_a)
    np.testing.assert_allclose(lin.B, B, rtol=0, atol=rtol * scale_b)


def test_auv_default_point_holds_the_reference(auv):
    _, rhs = auv_np(auv.params.plant)
    lin = jaxftc.linearize(auv)
    xd, xd_d, xd_dd = (np.asarray(v) for v in auv.params.traj(0.0))
    np.testing.assert_allclose(lin.x, np.concatenate([xd, xd_d]))
    # tau is the inverse dynamics: the plant's acceleration is the reference's
    np.testing.assert_allclose(rhs(lin.x, lin.u)[3:], xd_dd, atol=1e-9)
    A, B, C, D = lin
    assert A.shape == (6, 6) and B.shape == (6, 3) and C.shape == (6, 6) and D.shape == (6, 3)
    np.testing.assert_array_equal(C, np.asarray(auv.params.design.C_out))
    assert not D.any()
    assert lin.states == ("x", "y", "psi", "x_dot", "y_dot", "psi_dot")


def test_auv_jacobian_matches_central_differences(auv):
    _, rhs = auv_np(auv.params.plant)
    _check_against_differences(jaxftc.linearize(auv), rhs)
    x = np.array([1.0, -2.0, 0.7, 0.4, -0.3, 0.2])
    _check_against_differences(jaxftc.linearize(auv, x, np.array([10.0, -5.0, 2.0])), rhs)


def test_auv_closed_form_at_rest(auv):
    """At rest (q' = 0) C(q, q') q' and D q' vanish to first order in q: A = [[0, I],
    [0, -M^-1 D]], B = [0; M^-1] with M = R MV R^T, D = R NV R^T."""
    plant = auv.params.plant
    x = np.array([3.0, 1.0, 0.4, 0.0, 0.0, 0.0])
    A, B, _, _ = jaxftc.linearize(auv, x, np.zeros(3))
    R = _rot(0.4)
    M = R @ np.asarray(plant.MV) @ R.T + np.asarray(plant.Jm)
    Dmat = R @ np.asarray(plant.NV) @ R.T + np.asarray(plant.B)
    A_ref = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 3)), -np.linalg.solve(
        M, Dmat)]])
    B_ref = np.vstack([np.zeros((3, 3)), np.linalg.inv(M)])
    np.testing.assert_allclose(A, A_ref, atol=1e-12)
    np.testing.assert_allclose(B, B_ref, atol=1e-12)


def test_arm_jacobian_matches_central_differences(arm):
    *_, rhs = arm_np(arm.params.plant)
    _check_against_differences(jaxftc.linearize(arm), rhs)
    _check_against_differences(jaxftc.linearize(arm, np.array([0.3, -0.8, 0.5, -1.0]),
                                                np.array([4.0, 1.0])), rhs)


def test_arm_closed_form_held_at_rest(arm):
    """Held still by tau = G(q): A21 = -M^-1 dG/dq, A22 = -M^-1 D, B2 = M^-1."""
    mass, grav, dgrav, Dm, _ = arm_np(arm.params.plant)
    q = np.array([0.5, 0.9])
    A, B, _, _ = jaxftc.linearize(arm, np.r_[q, 0.0, 0.0], grav(q))
    Minv = np.linalg.inv(mass(q))
    np.testing.assert_allclose(A[:2], np.hstack([np.zeros((2, 2)), np.eye(2)]), atol=1e-12)
    np.testing.assert_allclose(A[2:, :2], -Minv @ dgrav(q), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(A[2:, 2:], -Minv @ Dm, atol=1e-12)
    np.testing.assert_allclose(B[2:], Minv, rtol=1e-10)
    # tau omitted at a given state: the inverse dynamics holding it (here: gravity)
    A2, _, _, _ = jaxftc.linearize(arm, np.r_[q, 0.0, 0.0])
    np.testing.assert_allclose(A2, A, atol=1e-12)


def test_loop_jacobian_matches_central_differences(auv):
    """The closed loop's right-hand side at the initial state, differenced in the state and
    in the inputs (noise, current) through a jitted ``evaluate``."""
    import dataclasses

    import jax
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree

    from jaxftc import closedloop

    lin = jaxftc.linearize_loop(auv)
    p = auv.params
    p = dataclasses.replace(p, noise=dataclasses.replace(p.noise, sigma=jnp.zeros_like(
        p.noise.sigma)), current=dataclasses.replace(p.current, q_w=jnp.zeros_like(
            p.current.q_w)))
    X0 = closedloop.initial_state(p, auv.spec.loop, jnp.zeros(auv.n))
    flat, unravel = ravel_pytree(X0)
    np.testing.assert_array_equal(lin.x, np.asarray(flat))
    n = auv.n

    @jax.jit
    def f(z, w):
        dX, _ = closedloop.evaluate(p, auv.spec.loop, unravel(z), jnp.asarray(0.0), w[:n],
                                    w[n:])
        return ravel_pytree(closedloop.as_arrays(dX))[0]

    N = flat.size
    assert lin.A.shape == (N, N) and lin.B.shape == (N, n + auv.m)
    A = central(lambda z: f(jnp.asarray(z), jnp.asarray(lin.u)), lin.x, h=1e-9)
    B = central(lambda w: f(jnp.asarray(lin.x), jnp.asarray(w)), lin.u, h=1e-9)
    np.testing.assert_allclose(lin.A, A, rtol=1e-5, atol=1e-5 * np.abs(A).max())
    np.testing.assert_allclose(lin.B, B, rtol=1e-5, atol=1e-5 * np.abs(B).max())
    # outputs: the plant state, the first n loop states
    np.testing.assert_array_equal(lin.C, np.eye(n, N))
    assert not lin.D.any() and lin.outputs == tuple(f"x{i + 1}" for i in range(n))


def test_linearize_refuses_bad_points(auv):
    with pytest.raises(ValueError, match=r"x must have shape \(6,\)"):
        jaxftc.linearize(auv, np.zeros(4))
    with pytest.raises(ValueError, match=r"tau must have shape \(3,\)"):
        jaxftc.linearize(auv, np.zeros(6), np.zeros(2))
    with pytest.raises(ValueError, match="unknown output signal"):
        jaxftc.linearize_loop(auv, outputs=("x", "nope"))
    with pytest.raises(ValueError, match="multiple of sim.dt"):
        jaxftc.linearize_loop(auv, t=0.00012345)


@pytest.mark.skipif(importlib.util.find_spec("control") is None,
                    reason="python-control is not installed (pip install 'jaxftc[control]')")
def test_to_control_state_space(arm):
    import control

    lin = jaxftc.linearize(arm)
    sys = jaxftc.to_control(lin)
    assert isinstance(sys, control.StateSpace)
    np.testing.assert_array_equal(sys.A, lin.A)
    np.testing.assert_array_equal(sys.B, lin.B)
    assert list(sys.state_labels) == ["q1", "q2", "q1_dot", "q2_dot"]
    assert list(sys.input_labels) == ["tau1", "tau2"]
    np.testing.assert_allclose(np.sort_complex(control.poles(sys)),
                               np.sort_complex(np.linalg.eigvals(lin.A)), atol=1e-9)
    assert jaxftc.to_control(lin, dt=0.01).dt == 0.01
