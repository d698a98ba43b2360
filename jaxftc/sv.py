"""Small vectors and matrices as tuples of scalars, for the jitted closed loop.

The closed loop works with 2- to 6-element vectors and 3x3 matrices. Written with JAX arrays
of shape (3,), a batched (``vmap``-ped) step lowers on CPU to hundreds of small kernels per
step (every ``dot``, ``sum`` over a short axis, slice and concatenate ends an XLA fusion).
Written as tuples of scalars every operation is elementwise over the batch and fuses; with the
shared numbers folded in as constants (:class:`jaxftc.simulate.Baked`, whose known zeros and
ones :func:`times` skips) the scheme-1 step costs 7.8k instead of 16.9k operations and runs
at 7.4e5-7.9e5 instead of 3.2e5 realisation-steps/s on one core (``benchmarks/README.md``).

Conventions: a vector ``Vec`` is a tuple of scalars (0-d arrays, or Python/NumPy floats), a
matrix ``Mat`` is a tuple of rows. Every function accepts JAX/NumPy arrays too (converted with
:func:`vec` / :func:`mat`) and returns tuples; :func:`arr` stacks back into an array.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

Vec = tuple
Mat = tuple


def _const(c: Any) -> float | None:
    """The value of ``c`` if it is a number known at trace time (a Python/NumPy number or a
    concrete 0-d JAX array), else None."""
    if isinstance(c, (int, float, np.number)) and not isinstance(c, bool):
        return float(c)
    if isinstance(c, jax.Array) and not isinstance(c, jax.core.Tracer) and c.ndim == 0 \
            and jnp.issubdtype(c.dtype, jnp.floating):
        return float(c)
    return None


def vec(a: Any) -> Vec:
    """A vector as a tuple of scalars (a tuple is returned unchanged; an array (k,) split)."""
    if isinstance(a, tuple):
        return a
    if isinstance(a, list):
        return tuple(a)
    if np.ndim(a) != 1:
        raise ValueError(f"expected a vector of shape (k,), got shape {np.shape(a)}")
    if isinstance(a, np.ndarray):
        return tuple(float(e) for e in a)
    return tuple(a[i] for i in range(np.shape(a)[0]))


def mat(A: Any) -> Mat:
    """A matrix as a tuple of row tuples (an array (k, l) is split element by element)."""
    if isinstance(A, tuple):
        return A
    if np.ndim(A) != 2:
        raise ValueError(f"expected a matrix of shape (k, l), got shape {np.shape(A)}")
    k, l_ = np.shape(A)
    if isinstance(A, np.ndarray):
        return tuple(tuple(float(e) for e in row) for row in A)
    return tuple(tuple(A[i, j] for j in range(l_)) for i in range(k))


def arr(v: Any) -> jnp.ndarray:
    """Stack a vector (tuple) or matrix (tuple of tuples) back into a JAX array."""
    if isinstance(v, tuple):
        if v and isinstance(v[0], tuple):
            return jnp.stack([jnp.stack([jnp.asarray(e) for e in row]) for row in v])
        if not v:
            return jnp.zeros((0,))
        return jnp.stack([jnp.asarray(e) for e in v])
    return jnp.asarray(v)


def zeros(k: int, like: Any = 0.0) -> Vec:
    """A zero vector of length ``k`` (elements shaped and typed like ``like``)."""
    z = jnp.zeros_like(jnp.asarray(like))
    return tuple(z for _ in range(k))


def add(a: Any, b: Any) -> Vec:
    """``a + b``."""
    return tuple(x + y for x, y in zip(vec(a), vec(b), strict=True))


def sub(a: Any, b: Any) -> Vec:
    """``a - b``."""
    return tuple(x - y for x, y in zip(vec(a), vec(b), strict=True))


def scale(s: Any, a: Any) -> Vec:
    """``s * a`` for a scalar ``s``."""
    return tuple(s * x for x in vec(a))


def mul(a: Any, b: Any) -> Vec:
    """Elementwise ``a * b``."""
    return tuple(x * y for x, y in zip(vec(a), vec(b), strict=True))


def neg(a: Any) -> Vec:
    """``-a``."""
    return tuple(-x for x in vec(a))


def dot(a: Any, b: Any) -> Any:
    """``a . b`` (a scalar)."""
    a, b = vec(a), vec(b)
    if len(a) != len(b):
        raise ValueError(f"dot of vectors of lengths {len(a)} and {len(b)}")
    out = None
    for x, y in zip(a, b, strict=True):
        term = times(x, y)
        if term is None:
            continue
        out = term if out is None else out + term
    return 0.0 if out is None else out


def fma(acc: Any, x: Any, y: Any) -> Any:
    """``acc + x * y``, skipping the product when a factor is a known zero."""
    term = times(x, y)
    return acc if term is None else acc + term


def times(x: Any, y: Any) -> Any:
    """``x * y``, skipping known zeros (None) and known ones (constants folded at trace time:
    a design with C_out = I then costs no arithmetic for C_out x)."""
    cx, cy = _const(x), _const(y)
    if cx == 0.0 or cy == 0.0:
        return None
    if cx == 1.0:
        return y
    if cy == 1.0:
        return x
    return x * y


def mv(A: Any, x: Any) -> Vec:
    """``A @ x`` for a matrix (k, l) and a vector (l,)."""
    A, x = mat(A), vec(x)
    if A and len(A[0]) != len(x):
        raise ValueError(f"matrix with {len(A[0])} columns times a vector of length {len(x)}")
    return tuple(dot(row, x) for row in A)


def vm(x: Any, A: Any) -> Vec:
    """``x @ A`` for a vector (k,) and a matrix (k, l)."""
    return mv(transpose(A), x)


def transpose(A: Any) -> Mat:
    """``A^T``."""
    A = mat(A)
    return tuple(zip(*A, strict=True)) if A else A


def mm(A: Any, B: Any) -> Mat:
    """``A @ B``."""
    A, Bt = mat(A), transpose(B)
    return tuple(tuple(dot(row, col) for col in Bt) for row in A)


def madd(A: Any, B: Any) -> Mat:
    """``A + B`` for matrices."""
    return tuple(add(r, s) for r, s in zip(mat(A), mat(B), strict=True))


def concat(*vs: Any) -> Vec:
    """Concatenate vectors."""
    out: tuple = ()
    for v in vs:
        out = out + vec(v)
    return out


def where(c: Any, a: Any, b: Any) -> Vec:
    """Elementwise ``jnp.where(c, a, b)`` for a scalar condition ``c``."""
    return tuple(jnp.where(c, x, y) for x, y in zip(vec(a), vec(b), strict=True))


def clip(a: Any, lo: Any, hi: Any) -> Vec:
    """Elementwise ``clip(a, lo, hi)``."""
    return tuple(jnp.clip(x, lo_, hi_) for x, lo_, hi_ in zip(vec(a), vec(lo), vec(hi),
                                                               strict=True))


def safe_norm(a: Any) -> Any:
    """Euclidean norm with a finite (zero) gradient at ``a = 0``."""
    ss = dot(a, a)
    pos = ss > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, ss, 1.0)), 0.0)


def inv(A: Any) -> Mat:
    """Inverse of a square matrix; closed form (adjugate over determinant) for k <= 3."""
    A = mat(A)
    k = len(A)
    if k == 1:
        return ((1.0 / A[0][0],),)
    if k == 2:
        (a, b), (c, d) = A
        r = 1.0 / (a * d - b * c)
        return ((d * r, -b * r), (-c * r, a * r))
    if k == 3:
        (a, b, c), (d, e, f), (g, h, i) = A
        c00, c01, c02 = e * i - f * h, c * h - b * i, b * f - c * e
        c10, c11, c12 = f * g - d * i, a * i - c * g, c * d - a * f
        c20, c21, c22 = d * h - e * g, b * g - a * h, a * e - b * d
        r = 1.0 / (a * c00 + b * c10 + c * c20)
        return ((c00 * r, c01 * r, c02 * r), (c10 * r, c11 * r, c12 * r),
                (c20 * r, c21 * r, c22 * r))
    return mat(jnp.linalg.inv(arr(A)))


def solve(A: Any, b: Any) -> Vec:
    """Solve ``A x = b``; closed form for k <= 3."""
    A = mat(A)
    if len(A) <= 3:
        return mv(inv(A), b)
    return vec(jnp.linalg.solve(arr(A), arr(vec(b))))
