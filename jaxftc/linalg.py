"""Small dense linear algebra used inside the jitted closed loop.

For the 2x2 and 3x3 systems of the plants in this package, closed-form inverses are several
times faster on CPU than ``jnp.linalg.solve`` (LU with pivoting, written for large matrices)
and are exact to rounding for well-conditioned matrices such as a mass matrix.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array


def inv(A: Array) -> Array:
    """Inverse of a square matrix ``A`` (k, k); closed form for k <= 3."""
    k = A.shape[-1]
    if k == 1:
        return 1.0 / A
    if k == 2:
        a, b, c, d = A[0, 0], A[0, 1], A[1, 0], A[1, 1]
        det = a * d - b * c
        return jnp.array([[d, -b], [-c, a]]) / det
    if k == 3:
        a, b, c = A[0, 0], A[0, 1], A[0, 2]
        d, e, f = A[1, 0], A[1, 1], A[1, 2]
        g, h, i = A[2, 0], A[2, 1], A[2, 2]
        co = jnp.array(
            [
                [e * i - f * h, c * h - b * i, b * f - c * e],
                [f * g - d * i, a * i - c * g, c * d - a * f],
                [d * h - e * g, b * g - a * h, a * e - b * d],
            ]
        )
        det = a * co[0, 0] + b * co[1, 0] + c * co[2, 0]
        return co / det
    return jnp.linalg.inv(A)


def solve(A: Array, b: Array) -> Array:
    """Solve ``A x = b`` for square ``A`` (k, k) and ``b`` (k,); closed form for k <= 3."""
    if A.shape[-1] <= 3:
        return inv(A) @ b
    return jnp.linalg.solve(A, b)
