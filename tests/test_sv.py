"""The tuple-of-scalars linear algebra of the hot loop (jaxftc.sv) against NumPy: the
functions, the operator types Vec and Mat (same values, same traced program, known zeros and
ones skipped), the closed-form inverse, and the closed forms of the AUV on tuples against its
array methods."""

from __future__ import annotations

from collections import Counter

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxftc import linalg, sv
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


# -- the operator types (Vec, Mat) ----------------------------------------------------------
def _traced_text(fn, *args) -> str:
    return str(jax.make_jaxpr(fn)(*args))


def test_operators_match_numpy():
    rng = np.random.default_rng(7)
    A, B = rng.standard_normal((3, 3)), rng.standard_normal((3, 3))
    x, y = rng.standard_normal(3), rng.standard_normal(3)
    s = 0.7
    X, Y = sv.Vec(jnp.asarray(x)), sv.Vec(jnp.asarray(y))
    MA, MB = sv.Mat(jnp.asarray(A)), sv.Mat(jnp.asarray(B))
    cases = {
        "x + y": (X + Y, x + y), "x - y": (X - Y, x - y), "-x": (-X, -x),
        "s x": (s * X, s * x), "x s": (X * s, x * s), "x / s": (X / s, x / s),
        "x + array": (X + jnp.asarray(y), x + y), "tuple - x": (tuple(y) - X, y - x),
        "A x": (MA @ X, A @ x), "array A x": (jnp.asarray(A) @ X, A @ x),
        "numpy A x": (A @ X, A @ x), "x A": (X @ MA, x @ A), "A B": (MA @ MB, A @ B),
        "A + B": (MA + MB, A + B), "A - B": (MA - MB, A - B), "-A": (-MA, -A),
        "s A": (s * MA, s * A), "A^T": (MA.T, A.T), "A^-1": (MA.inv(), np.linalg.inv(A)),
        "A \\ x": (MA.solve(X), np.linalg.solve(A, x)), "x[1:]": (X[1:], x[1:]),
        "cat": (sv.cat(X, Y[:1]), np.concatenate([x, y[:1]])), "A[1]": (MA[1], A[1]),
    }
    for name, (got, want) in cases.items():
        assert isinstance(got, (sv.Vec, sv.Mat)), name
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-12, atol=1e-13,
                                   err_msg=name)
    np.testing.assert_allclose(float(X @ Y), x @ y, rtol=1e-13)
    assert len(X) == 3 and [float(e) for e in X] == list(x) and float(X[2]) == x[2]
    assert float(MA[1, 2]) == A[1, 2] and len(MA) == 3


def test_operators_trace_the_functions_program():
    """Each operator emits the primitives of its function, in the same order: the jaxpr of
    the thesis-like spelling is the jaxpr of the nested calls, character for character."""
    rng = np.random.default_rng(8)
    A, B, C = (rng.standard_normal((3, 3)) for _ in range(3))
    A[0, 1] = 0.0  # a known zero (skipped by both)
    C[2] = [0.0, 1.0, 0.0]  # a known one

    def ops(x, y, z, k):
        x, y, z = sv.Vec(x), sv.Vec(y), sv.Vec(z)
        return sv.tup(A @ x + B @ y - C @ z + k * (x - y) - (y / k) * 2.0)

    def fns(x, y, z, k):
        x, y, z = sv.vec(x), sv.vec(y), sv.vec(z)
        u = sv.sub(sv.add(sv.mv(A, x), sv.mv(B, y)), sv.mv(C, z))
        u = sv.add(u, sv.scale(k, sv.sub(x, y)))
        y_k = tuple(yi / k for yi in y)
        return sv.sub(u, tuple(e * 2.0 for e in y_k))

    args = (jnp.ones(3), 2.0 * jnp.ones(3), jnp.arange(3.0), jnp.asarray(0.5))
    assert _traced_text(ops, *args) == _traced_text(fns, *args)
    np.testing.assert_array_equal(np.asarray(sv.arr(ops(*args))), np.asarray(sv.arr(fns(*args))))


def test_operators_skip_known_zeros_and_ones():
    """A constant identity costs no arithmetic through ``@`` either, and a constant matrix's
    zeros are skipped: the jaxpr holds one multiply per non-zero, non-one entry."""
    def count(fn, *args):
        return Counter(e.primitive.name for e in jax.make_jaxpr(fn)(*args).jaxpr.eqns)

    x = jnp.asarray([1.5, -2.0, 0.25])
    xs = sv.vec(x)
    assert all(o is e for o, e in zip(np.eye(3) @ sv.Vec(xs), xs, strict=True))
    A = np.array([[0.0, 2.0, 0.0], [1.0, 0.0, -3.0], [0.0, 0.0, 0.0]])
    c = count(lambda v: sv.tup(A @ sv.Vec(v)), x)
    assert c["mul"] == 2 and c["add"] == 1, c  # 2 x1, -3 x2 and x0 + (-3 x2)
    assert c == count(lambda v: sv.mv(A, sv.vec(v)), x)
    np.testing.assert_array_equal(np.asarray(A @ sv.Vec(x)), A @ np.asarray(x))


def test_operators_refuse_what_they_do_not_mean():
    X = sv.Vec(jnp.ones(3))
    with pytest.raises(TypeError, match="scalar"):
        X * jnp.ones(3)  # noqa: B018  elementwise is sv.mul
    with pytest.raises(TypeError, match="scalar"):
        X * X  # noqa: B018
    with pytest.raises(ValueError, match="columns"):
        sv.Mat(jnp.ones((2, 2))) @ X  # noqa: B018
    with pytest.raises(ValueError):
        X + sv.Vec(jnp.ones(2))  # noqa: B018


def test_vec_and_mat_are_pytrees_of_their_elements():
    """lax.cond (the closed loop's cuts) and tree_map see through them."""
    X, M = sv.Vec(jnp.arange(3.0)), sv.Mat(jnp.eye(2))
    out = jax.lax.cond(True, lambda v: v, lambda v: v, (X, M))
    assert isinstance(out[0], sv.Vec) and isinstance(out[1], sv.Mat)
    assert jax.tree_util.tree_leaves(X) == list(X.e)
    np.testing.assert_array_equal(np.asarray(jax.tree_util.tree_map(lambda e: 2 * e, X)),
                                  [0.0, 2.0, 4.0])


@pytest.mark.parametrize("k", [1, 2, 3])
def test_one_closed_form_inverse(k):
    """The array and tuple inverses share the adjugate: both invert, the array one equals the
    adjugate over the determinant (its own rounding, kept bit for bit)."""
    rng = np.random.default_rng(k + 10)
    A = rng.standard_normal((k, k)) + 3 * np.eye(k)
    adj = np.asarray(sv.arr(sv.adjugate(jnp.asarray(A)))) if k > 1 else np.ones((1, 1))
    np.testing.assert_allclose(adj, np.linalg.inv(A) * np.linalg.det(A), rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(np.asarray(linalg.inv(jnp.asarray(A))), np.linalg.inv(A),
                               rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(np.asarray(sv.arr(sv.inv(jnp.asarray(A)))),
                               np.asarray(linalg.inv(jnp.asarray(A))), rtol=1e-14, atol=1e-15)
    with pytest.raises(ValueError, match="k <= 3"):
        sv.adjugate(np.eye(4))
