"""Plant tests: structure of M and C, the Lagrangian arm against its closed form, energy, one
API for arrays and the closed loop's vectors, the current mapping."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxftc  # noqa: F401  (enables float64)
from jaxftc import sv
from jaxftc._pytree import replace
from jaxftc.plants import (
    AUV,
    LagrangianPlant,
    two_link_arm,
    two_link_closed_form,
    two_link_params,
)
from jaxftc.plants.auv import CORIOLIS_M22_PRINTED, CORIOLIS_M22_STRUCTURAL, rotation

N_RANDOM = 100


# -- plants and random states ---------------------------------------------------------------
def _arm(**kw):
    return two_link_arm(m1=1.3, m2=0.7, l1=0.9, l2=1.1, lc1=0.4, lc2=0.6, I1=0.08, I2=0.05, **kw)


PLANTS = {
    "auv": lambda: AUV.thesis(),
    "auv_structural": lambda: AUV.thesis(coriolis_m22=CORIOLIS_M22_STRUCTURAL),
    "arm": lambda: _arm(),
    "arm_damped": lambda: _arm(damping=[0.3, 0.1]),
    "arm_uniform_default": lambda: two_link_arm(),
}


@pytest.fixture(scope="module", params=sorted(PLANTS))
def plant(request):
    return PLANTS[request.param]()


def random_states(m: int, seed: int, n: int = N_RANDOM, scale_q: float = np.pi):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-scale_q, scale_q, (n, m))
    qd = rng.normal(0.0, 1.5, (n, m))
    tau = rng.normal(0.0, 5.0, (n, m))
    return jnp.asarray(q), jnp.asarray(qd), jnp.asarray(tau)


# -- compiled helpers, shared by all tests (the plant is a pytree argument) ------------------
@jax.jit
def batched_mass(p, q):
    return jax.vmap(p.mass)(q)


def _skew_parts(p, q, qd):
    """``Mdot = dM/dq . q'`` (by jvp) and ``C`` at one state."""
    _, Mdot = jax.jvp(p.mass, (q,), (qd,))
    return Mdot, p.coriolis(q, qd)


@jax.jit
def batched_skew_parts(p, q, qd):
    return jax.vmap(functools.partial(_skew_parts, p))(q, qd)


def _energy(p, x):
    m = p.m
    return p.kinetic_energy(x[:m], x[m:]) + p.potential_energy(x[:m])


def _rhs(p, x, tau):
    m = p.m
    return jnp.concatenate([x[m:], p.qddot(x[:m], x[m:], tau)])


@functools.partial(jax.jit, static_argnames="steps")
def rk4_energy_error(p, x0, dt, steps):
    """Unforced RK4 run; returns ``max_t |E(t) - E(0)|`` and ``max_t K(t)``."""
    zero = jnp.zeros(p.m)

    def step(x, _):
        k1 = _rhs(p, x, zero)
        k2 = _rhs(p, x + dt / 2 * k1, zero)
        k3 = _rhs(p, x + dt / 2 * k2, zero)
        k4 = _rhs(p, x + dt * k3, zero)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x, (_energy(p, x), p.kinetic_energy(x[: p.m], x[p.m :]))

    _, (E, K) = jax.lax.scan(step, x0, None, length=steps)
    return jnp.max(jnp.abs(E - _energy(p, x0))), jnp.max(K)


@jax.jit
def batched_power(p, q, qd, tau):
    """``dE/dt`` along the dynamics (by jvp) and ``q'^T tau - q'^T D q'`` per state."""

    def one(q, qd, tau):
        x = jnp.concatenate([q, qd])
        _, dE = jax.jvp(lambda x: _energy(p, x), (x,), (_rhs(p, x, tau),))
        return dE, qd @ tau - qd @ p.damping(q, qd) @ qd

    return jax.vmap(one)(q, qd, tau)


@jax.jit
def batched_fg(p, q, qd, tau):
    def one(q, qd, tau):
        x = jnp.concatenate([q, qd])
        qdd = p.qddot(q, qd, tau)
        return p.f(x) + p.g(x) @ tau, qdd, p.inverse_dynamics(q, qd, qdd)

    return jax.vmap(one)(q, qd, tau)


# -- M symmetric positive definite ----------------------------------------------------------
def test_mass_symmetric_positive_definite(plant):
    q, _, _ = random_states(plant.m, seed=0)
    M = np.asarray(batched_mass(plant, q))
    assert M.shape == (N_RANDOM, plant.m, plant.m)
    assert np.max(np.abs(M - np.swapaxes(M, 1, 2))) <= 1e-12
    eig = np.linalg.eigvalsh(M)
    assert eig.min() > 0.0


def test_auv_mass_eigenvalues_are_body_inertia():
    """``M = R MV R^T`` is a rotation of ``MV``: same eigenvalues at every heading."""
    auv = AUV.thesis()
    q, _, _ = random_states(3, seed=1, scale_q=10.0)
    eig = np.linalg.eigvalsh(np.asarray(batched_mass(auv, q)))
    np.testing.assert_allclose(eig, np.tile(np.linalg.eigvalsh(auv.MV), (N_RANDOM, 1)), atol=1e-10)


# -- Mdot - 2C skew-symmetric ---------------------------------------------------------------
def test_mdot_minus_2c_skew(plant):
    q, qd, _ = random_states(plant.m, seed=2)
    Mdot, C = (np.asarray(a) for a in batched_skew_parts(plant, q, qd))
    N = Mdot - 2 * C
    assert np.max(np.abs(N + np.swapaxes(N, 1, 2))) <= 1e-10
    # the check is not vacuous: Mdot alone (i.e. C = 0) is symmetric and far from skew
    assert np.max(np.abs(Mdot + np.swapaxes(Mdot, 1, 2))) > 1e-2


# -- the Lagrangian arm against the textbook closed form ------------------------------------
def _random_arm_params(n: int, seed: int):
    rng = np.random.default_rng(seed)
    m1, m2, l1, l2 = (rng.uniform(0.3, 3.0, n) for _ in range(4))
    lc1, lc2 = l1 * rng.uniform(0.1, 1.0, n), l2 * rng.uniform(0.1, 1.0, n)
    I1, I2 = m1 * l1**2 * rng.uniform(0, 0.2, n), m2 * l2**2 * rng.uniform(0, 0.2, n)
    stacked = [
        two_link_params(m1=a, m2=b, l1=c, l2=d, lc1=e, lc2=f, I1=g, I2=h)
        for a, b, c, d, e, f, g, h in zip(m1, m2, l1, l2, lc1, lc2, I1, I2, strict=True)
    ]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *stacked)


@jax.jit
def arm_both(params, q, qd):
    """Lagrangian and closed-form (M, C, G), vmapped over parameters and states together."""
    template = two_link_arm()

    def one(p, q, qd):
        arm = replace(template, params=p)
        lag = (arm.mass(q), arm.coriolis(q, qd), arm.gravity(q))
        return lag, two_link_closed_form(q, qd, p)

    return jax.vmap(one)(params, q, qd)


def test_arm_matches_closed_form():
    params = _random_arm_params(N_RANDOM, seed=3)
    q, qd, _ = random_states(2, seed=4)
    lag, ref = arm_both(params, q, qd)
    for name, a, b in zip("MCG", lag, ref, strict=True):
        err = float(jnp.max(jnp.abs(a - b)))
        assert err <= 1e-12, f"{name}: max abs error {err:.3e}"


def test_arm_gravity_gradient_wrt_params():
    """Parameters are leaves: d G / d params through the Lagrangian equals the closed form's."""
    arm = _arm()
    q = jnp.array([0.4, -1.1])
    lag = jax.jit(jax.jacrev(lambda p: jax.grad(arm.potential)(q, p)))(arm.params)
    ref = jax.jit(jax.jacfwd(lambda p: two_link_closed_form(q, jnp.zeros(2), p)[2]))(arm.params)
    for a, b in zip(lag, ref, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)
    assert float(jnp.abs(ref.m2).sum()) > 0  # not vacuous


def test_new_params_do_not_retrace():
    traces = []

    @jax.jit
    def fn(p, q, qd):
        traces.append(1)
        return p.coriolis(q, qd) @ qd + p.gravity(q)

    q, qd = jnp.array([0.1, 0.2]), jnp.array([0.3, -0.4])
    a = fn(_arm(), q, qd)
    b = fn(two_link_arm(m1=2.0, l2=0.5), q, qd)
    assert len(traces) == 1
    assert not np.allclose(a, b)


# -- energy ---------------------------------------------------------------------------------
def test_arm_energy_conserved_rk4():
    """No input, no damping: K + P constant to RK4 accuracy, error ~ dt^4."""
    arm = _arm()
    x0 = jnp.array([0.3, -0.5, 1.0, -2.0])
    T = 3.0
    errs = []
    for dt in (2e-3, 1e-3):
        err, kmax = rk4_energy_error(arm, x0, dt, int(round(T / dt)))
        errs.append(float(err) / float(kmax))  # relative to the energy exchanged
    assert errs[1] < 1e-8, errs
    ratio = errs[0] / errs[1]
    assert 10.0 < ratio < 26.0, f"halving dt divided the drift by {ratio:.1f}, expected ~16"


@pytest.mark.parametrize("m22", [CORIOLIS_M22_PRINTED, CORIOLIS_M22_STRUCTURAL])
def test_auv_kinetic_energy_conserved_without_damping(m22):
    """NV = 0, no input: C is such that Mdot - 2C is skew, so 1/2 q'^T M q' is constant."""
    auv = AUV.thesis(coriolis_m22=m22, NV=np.zeros((3, 3)))
    x0 = jnp.array([1.0, 2.0, 0.3, 0.5, -0.3, 0.8])
    E0 = float(_energy(auv, x0))
    errs = []
    for dt in (2e-2, 1e-2):
        err, _ = rk4_energy_error(auv, x0, dt, int(round(5.0 / dt)))
        errs.append(float(err) / E0)
    assert errs[1] < 1e-8, errs
    ratio = errs[0] / errs[1]
    assert 10.0 < ratio < 26.0, f"halving dt divided the drift by {ratio:.1f}, expected ~16"


def test_power_balance(plant):
    """dE/dt = q'^T tau - q'^T D q' along x' = f + g tau (D of the plant, NV for the AUV)."""
    q, qd, tau = random_states(plant.m, seed=5)
    dE, expected = batched_power(plant, q, qd, tau)
    np.testing.assert_allclose(dE, expected, rtol=1e-10, atol=1e-10)


# -- f, g and the acceleration --------------------------------------------------------------
def test_f_g_match_qddot(plant):
    """x2' = f(x) + g(x) tau equals qddot(q, q', tau), and inverse dynamics inverts it."""
    q, qd, tau = random_states(plant.m, seed=6)
    fg, qdd, tau_back = batched_fg(plant, q, qd, tau)
    np.testing.assert_allclose(fg, qdd, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(tau_back, tau, rtol=1e-10, atol=1e-10)


# -- the AUV's Coriolis matrix against the Christoffel form of its M -------------------------
def _auv_kinetic(q, qd, MV):
    R = rotation(q[2])
    return 0.5 * qd @ R @ MV @ R.T @ qd


def _zero_potential(q, MV):
    return jnp.zeros((), dtype=q.dtype)


@jax.jit
def auv_coriolis_forces(auv, q, qd):
    lag = LagrangianPlant(kinetic=_auv_kinetic, potential=_zero_potential, params=auv.MV, m=3)

    def one(q, qd):
        return auv.coriolis(q, qd) @ qd, lag.coriolis(q, qd) @ qd, lag.mass(q) - auv.mass(q)

    return jax.vmap(one)(q, qd)


def test_auv_coriolis_is_christoffel_only_with_structural_m22():
    """C(q, q') q' of the AUV is the Lagrangian one for m22 = 50.041 (reference §1.1), not 80.041.

    The matrices themselves differ (C is not unique); their product with q' must not.
    """
    q, qd, _ = random_states(3, seed=7)
    for m22, should_match in ((CORIOLIS_M22_STRUCTURAL, True), (CORIOLIS_M22_PRINTED, False)):
        c_auv, c_lag, dM = auv_coriolis_forces(AUV.thesis(coriolis_m22=m22), q, qd)
        assert float(jnp.max(jnp.abs(dM))) <= 1e-12
        err = float(jnp.max(jnp.abs(c_auv - c_lag)))
        assert (err <= 1e-10) == should_match, f"m22={m22}: max |C q' - C_L q'| = {err:.3e}"


# -- construction ---------------------------------------------------------------------------
def test_lagrangian_plant_validation():
    arm = _arm()
    with pytest.raises(ValueError, match="not both"):
        LagrangianPlant(
            kinetic=arm.kinetic,
            potential=arm.potential,
            params=arm.params,
            m=2,
            damping_matrix=jnp.eye(2),
            damping_fn=lambda q, qd, p: jnp.eye(2),
        )
    with pytest.raises(ValueError, match="names"):
        LagrangianPlant(
            kinetic=arm.kinetic, potential=arm.potential, params=arm.params, m=2, names=("a",)
        )
    with pytest.raises(ValueError, match="damping"):
        two_link_arm(damping=jnp.ones(3))
    with pytest.raises(ValueError, match="m1"):
        two_link_arm(m1=0.0)


def test_damping_options():
    arm = _arm()
    q, qd = jnp.array([0.1, 0.2]), jnp.array([0.3, -0.4])
    np.testing.assert_array_equal(arm.damping(q, qd), jnp.zeros((2, 2)))
    np.testing.assert_array_equal(_arm(damping=0.5).damping(q, qd), 0.5 * jnp.eye(2))
    np.testing.assert_array_equal(
        _arm(damping=[0.5, 0.2]).damping(q, qd), jnp.diag(jnp.array([0.5, 0.2]))
    )
    plain = LagrangianPlant(kinetic=arm.kinetic, potential=arm.potential, params=arm.params, m=2)
    np.testing.assert_array_equal(plain.damping(q, qd), jnp.zeros((2, 2)))
    fn = LagrangianPlant(
        kinetic=arm.kinetic,
        potential=arm.potential,
        params=arm.params,
        m=2,
        damping_fn=lambda q, qd, p: p.m1 * jnp.diag(qd**2),
    )
    np.testing.assert_allclose(fn.damping(q, qd), 1.3 * jnp.diag(qd**2))
    assert arm.coordinate_names == ("q1", "q2") and arm.coordinate_units == ("rad", "rad")


# -- one API for arrays and the closed loop's vectors --------------------------------------
@jax.jit
def _both_forms(p, q, qd, tau):
    """Each final method on arrays and on vectors (sv.Vec), and the old *_sv names, batched
    over states (the Vec/Mat results are pytrees: they come out of jit as Vec/Mat)."""
    def one(q, qd, tau):
        x = jnp.concatenate([q, qd])
        Q, QD, T, X = sv.Vec(q), sv.Vec(qd), sv.Vec(tau), sv.Vec(x)
        arrays = (p.mass(q), p.bias(q, qd), p.qddot(q, qd, tau), p.inverse_dynamics(q, qd, tau),
                  p.f(x), p.g(x))
        trig = p.trig_sv(Q)
        vectors = (p.mass_sv(Q), p.bias(Q, QD), p.qddot(Q, QD, T), p.inverse_dynamics(Q, QD, T),
                   p.f(X), p.g(X), p.qddot(Q, QD, T, trig, M=sv.Mat(p.mass_sv(Q, trig))))
        old = (p.qddot_sv(tuple(Q), tuple(QD), tuple(T)), p.f_sv(tuple(X)),
               p.inverse_dynamics_sv(tuple(Q), tuple(QD), tuple(T)), p.bias_sv(Q, QD, trig))
        return arrays, vectors, old

    return jax.vmap(one)(q, qd, tau)


def test_one_api_for_arrays_and_vectors(plant):
    """bias, qddot, inverse_dynamics, f and g take arrays (and return arrays) or small
    vectors (and return Vec/Mat) with the same values; the *_sv names agree with them."""
    q, qd, tau = random_states(plant.m, seed=9, n=4)
    arrays, vectors, old = _both_forms(plant, q, qd, tau)
    assert all(isinstance(v, (sv.Vec, sv.Mat)) for v in vectors + old)
    assert isinstance(vectors[0], sv.Mat) and isinstance(vectors[5], sv.Mat)
    assert all(isinstance(a, jax.Array) for a in arrays)

    def stacked(v):  # a batched Vec (k,) or Mat (k, l) of (B,) leaves -> (B, k[, l])
        return np.moveaxis(np.asarray(sv.arr(v)), -1, 0)

    want = [*arrays, arrays[2]]
    for name, a, v in zip(("M", "b", "qdd", "tau", "f", "g", "qdd(M)"), want, vectors,
                          strict=True):
        np.testing.assert_allclose(stacked(v), np.asarray(a), rtol=1e-11, atol=1e-11,
                                   err_msg=name)
    for a, v in zip((arrays[2], arrays[4], arrays[3], arrays[1]), old, strict=True):
        np.testing.assert_allclose(stacked(v), np.asarray(a), rtol=1e-11, atol=1e-11)
    # x2' = f + g tau [1.25] on vectors too
    f, g, qdd = stacked(vectors[4]), stacked(vectors[5]), stacked(vectors[2])
    np.testing.assert_allclose(f + np.einsum("bij,bj->bi", g, np.asarray(tau)), qdd,
                               rtol=1e-10, atol=1e-10)


def test_current_mapping_in_one_place():
    """Delta_f [1.25]: M^-1 dc ("force") or dc ("acceleration"); the acceleration of the plant
    under it; the equivalent generalised force; an unknown mapping is refused by name."""
    from jaxftc import disturbances as dist

    auv = AUV.thesis()
    q, qd, tau = (v[0] for v in random_states(3, seed=12, n=1))
    dc = jnp.asarray([1.0, -2.0, 0.5])
    M = auv.mass(q)
    np.testing.assert_allclose(dist.delta_f("force", dc, lambda v: jnp.linalg.solve(M, v)),
                               np.linalg.solve(M, dc), rtol=1e-12)
    assert dist.delta_f("acceleration", dc, None) is dc
    qddot = functools.partial(auv.qddot, q, qd)
    for mapping in dist.MAPPINGS:
        acc = dist.plant_acceleration(mapping, qddot, tau, dc)
        force = dist.current_force(mapping, dc, lambda v: M @ v)
        np.testing.assert_allclose(acc, qddot(tau + force), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(acc, qddot(tau) + dist.delta_f(
            mapping, dc, lambda v: jnp.linalg.solve(M, v)), rtol=1e-10, atol=1e-12)
    V = sv.Vec(dc)
    assert isinstance(dist.plant_acceleration(
        "acceleration", lambda f: auv.qddot(sv.Vec(q), sv.Vec(qd), f), sv.Vec(tau), V), sv.Vec)
    with pytest.raises(ValueError, match="unknown current mapping 'drag'"):
        dist.delta_f("drag", dc, None)
    assert dist.disturbance_acceleration("acceleration", None, dc) is dc
