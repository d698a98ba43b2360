"""The tuple-of-scalars linear algebra of the hot loop (jaxftc.sv) against NumPy, and the
closed forms of the AUV on tuples against its array methods."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxftc import sv
from jaxftc.plants.auv import AUV


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_inv_solve_mv_mm_match_numpy(k):
    rng = np.random.default_rng(k)
    A = rng.standard_normal((k, k)) + 3 * np.eye(k)
    B = rng.standard_normal((k, k))
    x = rng.standard_normal(k)
    np.testing.assert_allclose(np.asarray(sv.arr(sv.inv(jnp.asarray(A)))), np.linalg.inv(A),
                               rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(np.asarray(sv.arr(sv.solve(jnp.asarray(A), jnp.asarray(x)))),
                               np.linalg.solve(A, x), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(np.asarray(sv.arr(sv.mv(jnp.asarray(A), jnp.asarray(x)))),
                               A @ x, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(np.asarray(sv.arr(sv.mm(jnp.asarray(A), jnp.asarray(B)))),
                               A @ B, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(np.asarray(sv.arr(sv.vm(jnp.asarray(x), jnp.asarray(A)))),
                               x @ A, rtol=1e-13, atol=1e-14)


def test_known_zeros_and_ones_are_skipped_but_values_unchanged():
    """A NumPy (trace-time constant) matrix folds its zeros and ones away: the identity times a
    traced vector returns the vector's own elements, and the result equals the dense product."""
    x = jnp.asarray([1.5, -2.0, 0.25])
    xs = sv.vec(x)
    out = sv.mv(np.eye(3), xs)
    assert all(o is e for o, e in zip(out, xs, strict=True))  # no arithmetic at all
    A = np.array([[0.0, 2.0, 0.0], [1.0, 0.0, -3.0], [0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(np.asarray(sv.arr(sv.mv(A, xs))), A @ np.asarray(x))
    assert sv.dot((0.0, 0.0), (x[0], x[1])) == 0.0
    assert float(sv.fma(jnp.asarray(1.0), 0.0, x[0])) == 1.0


def test_safe_norm_gradient_finite_at_zero():
    g = jax.grad(lambda v: sv.safe_norm(sv.vec(v)))(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(g))) and np.all(np.asarray(g) == 0.0)


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match="shape"):
        sv.vec(jnp.zeros((2, 2)))
    with pytest.raises(ValueError, match="columns"):
        sv.mv(jnp.zeros((2, 3)), jnp.zeros(2))


@pytest.mark.parametrize("plant", [AUV.thesis(), AUV.thesis(Jm=np.diag([1.0, 2.0, 3.0]),
                                                            B=np.diag([0.1, 0.2, 0.3]))],
                         ids=["auv", "auv-motors"])
def test_tuple_forms_equal_array_forms(plant):
    """The AUV's closed forms on tuples (the hot path) equal its array methods (other plants
    use the array methods through the ELPlant defaults)."""
    rng = np.random.default_rng(0)
    m = plant.m
    for _ in range(3):
        q, qd, f = (jnp.asarray(rng.standard_normal(m)) for _ in range(3))
        M = np.asarray(plant.mass(q))
        np.testing.assert_allclose(np.asarray(sv.arr(plant.mass_sv(sv.vec(q)))), M,
                                   rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(np.asarray(sv.arr(plant.bias_sv(sv.vec(q), sv.vec(qd)))),
                                   np.asarray(plant.bias(q, qd)), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            np.asarray(sv.arr(plant.qddot_sv(sv.vec(q), sv.vec(qd), sv.vec(f)))),
            np.asarray(plant.qddot(q, qd, f)), rtol=1e-11, atol=1e-12)
        x = jnp.concatenate([q, qd])
        np.testing.assert_allclose(np.asarray(sv.arr(plant.f_sv(sv.vec(x)))),
                                   np.asarray(plant.f(x)), rtol=1e-11, atol=1e-12)
