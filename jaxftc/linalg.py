"""Small dense linear algebra used inside the jitted closed loop.

For the 2x2 and 3x3 systems of the plants in this package, closed-form inverses are several
times faster on CPU than ``jnp.linalg.solve`` (LU with pivoting, written for large matrices)
and are exact to rounding for well-conditioned matrices such as a mass matrix.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from jaxftc import sv


def inv(A: Array) -> Array:
    """Inverse of a square matrix ``A`` (k, k); closed form ``adj(A) / det A`` for k <= 3, with
    the adjugate of :func:`jaxftc.sv.adjugate` (the one home of the formula; the tuple form
    :func:`jaxftc.sv.inv` multiplies by ``1 / det`` instead, so the two may differ in the last
    bit)."""
    k = A.shape[-1]
    if k == 1:
        return 1.0 / A
    if k == 2:
        a, b, c, d = A[0, 0], A[0, 1], A[1, 0], A[1, 1]
        det = a * d - b * c
        return jnp.array(sv.adjugate(((a, b), (c, d)))) / det
    if k == 3:
        rows = tuple(tuple(A[i, j] for j in range(3)) for i in range(3))
        co = jnp.array(sv.adjugate(rows))
        (a, b, c), _, _ = rows
        det = a * co[0, 0] + b * co[1, 0] + c * co[2, 0]
        return co / det
    return jnp.linalg.inv(A)


def mv(A: Array, x: Array) -> Array:
    """``A @ x`` for a small matrix (k, l) and a vector (l,).

    All small products of the closed loop go through :func:`mv`, :func:`vm` and :func:`mm`,
    so their lowering can be chosen in one place. Measured on the 2-core CPU (CPU seconds,
    scheme-1 loop with reductions): a broadcast multiply-and-sum is 2x faster than ``dot``
    at batch 1-100 but 3x slower at batch 1000, an unrolled sum slower at every size; ``dot``
    is kept because Monte Carlo batches are large.
    """
    return A @ x


def vm(x: Array, A: Array) -> Array:
    """``x @ A`` for a vector (k,) and a small matrix (k, l)."""
    return x @ A


def mm(A: Array, B: Array) -> Array:
    """``A @ B`` for small matrices (k, l) and (l, r)."""
    return A @ B


def solve(A: Array, b: Array) -> Array:
    """Solve ``A x = b`` for square ``A`` (k, k) and ``b`` (k,); closed form for k <= 3."""
    if A.shape[-1] <= 3:
        return mv(inv(A), b)
    return jnp.linalg.solve(A, b)
