"""Sine and cosine in elementwise arithmetic, so a batched step vectorises them.

XLA:CPU lowers a batched ``jnp.sin``/``jnp.cos`` to one scalar libm call per element (about
8 ns per element for the pair in a (12, 1000) float64 block), while the arithmetic around it
runs in vector registers. :func:`sincos` computes the pair with additions, multiplications,
a rounding and selects only, which XLA fuses into the surrounding kernel and vectorises
(about 2.5 ns per element for the pair, ``docs/performance.md``):

1. **Reduction** (Cody and Waite): ``n = rint(x 2/pi)`` and ``r = x - n pi/2`` with pi/2 in
   three parts of 33 bits and a tail (fdlibm's ``__ieee754_rem_pio2``, all three steps always
   taken), carried as a head and tail ``r = y0 + y1``; for ``|n| < 2^20`` every product
   ``n P_k`` is exact, so ``r`` keeps about 50 bits more than a double.
2. **Kernels** on ``[-pi/4, pi/4]``: fdlibm's minimax polynomials ``__kernel_sin`` (degree 13)
   and ``__kernel_cos`` (degree 14), with the tail ``y1``.
3. **Quadrant** ``n mod 4`` swaps and negates them, with ``where``.

Range: ``|x| <= RANGE`` (1e6 rad; a yaw angle, a joint angle, or ``freq t + phase`` of a
reference over any horizon a study runs) at most 1 ulp from NumPy (glibc), measured over
1e7 points in ``tests/test_trig.py``. Beyond it ``n P1`` is no longer exact and the error
grows like ``|x| 2^-53`` (absolute, tested); there is no libm fallback, which would put a
libm call back into every element. ``sin(+-0) = +-0``, ``cos(0) = 1`` exactly; NaN for
inf and NaN.

float32 is computed in float64 and rounded (correctly rounded but for double rounding); where
float64 is off (``jax_enable_x64`` false) float32 uses ``jnp.sin``/``jnp.cos``.

The derivative is its own (``jax.custom_jvp``): ``d sin = cos dx``, ``d cos = -sin dx``, so
gradients and the autodiff Jacobians of the EKF and of :class:`LagrangianPlant` use the same
sine and cosine as the values. A :class:`jaxftc.plants.LagrangianPlant`'s kinetic and
potential energies should call ``jaxftc.sin``/``jaxftc.cos``/``jaxftc.sincos`` (these).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

#: largest |x| (rad) of the stated accuracy (<= 1 ulp from NumPy): |n| < 2^20, products exact
RANGE = 1.0e6

_INV_PIO2 = 6.36619772367581382433e-01  # 2/pi
# pi/2 = P1 + P2 + P3 + P3T: three 33-bit parts and a tail (fdlibm's pio2_1, _2, _3, _3t)
_P1 = 1.57079632673412561417e+00
_P2 = 6.07710050630396597660e-11
_P3 = 2.02226624871116645580e-21
_P3T = 8.47842766036889956997e-32
# fdlibm __kernel_sin: sin(x) ~ x + S1 x^3 + ... + S6 x^13 on [-pi/4, pi/4]
_S1 = -1.66666666666666324348e-01
_S2 = 8.33333333332248946124e-03
_S3 = -1.98412698298579493134e-04
_S4 = 2.75573137070700676789e-06
_S5 = -2.50507602534068634195e-08
_S6 = 1.58969099521155010221e-10
# fdlibm __kernel_cos: cos(x) ~ 1 - x^2/2 + C1 x^4 + ... + C6 x^14 on [-pi/4, pi/4]
_C1 = 4.16666666666666019037e-02
_C2 = -1.38888888888741095749e-03
_C3 = 2.48015872894767294178e-05
_C4 = -2.75573143513906633035e-07
_C5 = 2.08757232129817482790e-09
_C6 = -1.13596475577881948265e-11


def _two_sum(a: Array, b: Array) -> tuple[Array, Array]:
    """``a + b = s + e`` exactly (Knuth's TwoSum, any magnitudes)."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _reduce(x: Array) -> tuple[Array, Array, Array]:
    """``x = n pi/2 + y0 + y1`` with ``|y0 + y1| <= pi/4`` (about): ``(n, y0, y1)``, float64.

    fdlibm's three steps, always taken and each exact: ``n P_k`` is exact for ``|n| < 2^20``
    (33-bit parts), ``x - n P1`` by Sterbenz, and each later subtraction's rounding error is
    kept (TwoSum) and added to the tail."""
    fn = jnp.round(x * _INV_PIO2)  # rint, ties to even
    r = x - fn * _P1
    r, e = _two_sum(r, -(fn * _P2))
    r, e3 = _two_sum(r, -(fn * _P3))
    e = (e + e3) - fn * _P3T
    y0 = r + e
    return fn, y0, (r - y0) + e


def _kernel_sin(x: Array, y: Array) -> Array:
    """fdlibm ``__kernel_sin(x, y, 1)``: ``sin(x + y)`` for ``|x| <= pi/4``, ``|y| << |x|``."""
    z = x * x
    v = z * x
    r = _S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))
    return x - ((z * (0.5 * y - v * r) - y) - v * _S1)


def _kernel_cos(x: Array, y: Array) -> Array:
    """fdlibm ``__kernel_cos(x, y)``: ``cos(x + y)`` for ``|x| <= pi/4``."""
    z = x * x
    r = z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + (z * r - x * y))


def _sincos64(x: Array) -> tuple[Array, Array]:
    fn, y0, y1 = _reduce(x)
    ks, kc = _kernel_sin(y0, y1), _kernel_cos(y0, y1)
    q = fn - 4.0 * jnp.floor(fn * 0.25)  # n mod 4 in {0, 1, 2, 3}, as a float
    odd = (q == 1.0) | (q == 3.0)
    s = jnp.where(odd, kc, ks)
    c = jnp.where(odd, ks, kc)
    s = jnp.where(q >= 2.0, -s, s)  # quadrants 2, 3: sin < 0 side
    c = jnp.where((q == 1.0) | (q == 2.0), -c, c)
    s = jnp.where(x == 0.0, x, s)  # sin(-0) = -0
    return s, c


@jax.custom_jvp
def sincos(x: Array) -> tuple[Array, Array]:
    """``(sin x, cos x)`` elementwise, any shape, float32 or float64 (x in rad).

    At most 1 ulp from NumPy for ``|x| <= RANGE`` (1e6 rad); see the module docstring for the
    algorithm, the behaviour beyond the range and the derivative ``(cos x dx, -sin x dx)``.
    Integers are taken as float64 (float32 where float64 is off).
    """
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    if x.dtype == jnp.float64:
        return _sincos64(x)
    if jax.config.jax_enable_x64:  # float32, float16, bfloat16: through float64
        s, c = _sincos64(x.astype(jnp.float64))
        return s.astype(x.dtype), c.astype(x.dtype)
    return jnp.sin(x), jnp.cos(x)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)


def sin(x: Array) -> Array:
    """``sin x`` elementwise (:func:`sincos`; when the cosine is needed too, call that)."""
    return sincos(x)[0]


def cos(x: Array) -> Array:
    """``cos x`` elementwise (:func:`sincos`)."""
    return sincos(x)[1]


def ulp_error(got: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``|got - ref|`` in units of the last place of ``ref`` (``np.spacing``), NumPy."""
    ref = np.asarray(ref)
    return np.abs(np.asarray(got, dtype=ref.dtype) - ref) / np.spacing(np.abs(ref))
