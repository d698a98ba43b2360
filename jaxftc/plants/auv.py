"""The thesis' 3-DOF autonomous underwater vehicle in the earth frame [1.7-1.17, 3.49-3.51].

``q = [x, y, psi]`` (m, m, rad), body velocities ``V = [u, v, r] = R(psi)^T q'``.
Body frame: ``MV V' + CV(V) V + NV V = tauV``; earth frame [1.13-1.17]:
``M = R MV R^T + Jm``, ``C = R (CV(V) - MV S(r)) R^T``, ``D = R NV R^T + B``, ``tau = R tauV``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxftc import trig
from jaxftc._pytree import host_leaf, pytree_dataclass
from jaxftc.plants.base import ELPlant
from jaxftc.sv import Mat, Vec, is_small

#: [3.49] body-frame inertia including added mass (kg, kg m^2)
MV_THESIS = np.array([[80.026, 0.0, 0.0], [0.0, 50.041, 0.0139], [0.0, 0.0139, 10.011]])
#: [3.50] body-frame linear damping, used as printed (not symmetric; MV^-1 NV is stable)
NV_THESIS = np.array([[0.72, 0.0, 0.0], [0.0, 0.8896, 7.25], [0.0, 0.0313, 1.9]])
#: [3.51] coefficient of v in CV as printed (80.041). The structure of (1.11) says m22 = 50.041
#: (``CORIOLIS_M22_STRUCTURAL``); reference §1.1 keeps the printed value by default: it reproduces
#: the small yaw errors of Fig. 3.13.
CORIOLIS_M22_PRINTED = 80.041
CORIOLIS_M22_STRUCTURAL = 50.041
#: [3.51] coefficient of r in CV (m23)
CORIOLIS_M23 = 0.0139
#: [3.51] coefficient of u in CV (m11)
CORIOLIS_M11 = 80.026


def rotation(psi: Array) -> Array:
    """Earth-from-body rotation ``R(psi)`` (3, 3) [1.8]."""
    s, c = trig.sincos(psi)
    z, o = jnp.zeros_like(psi), jnp.ones_like(psi)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, o]])


@pytree_dataclass
class AUV(ELPlant):
    """Planar (surge, sway, yaw) AUV of the thesis, earth-frame coordinates.

    Attributes (all arrays, so they vmap and differentiate):
        MV: (3, 3) body-frame inertia [3.49].
        NV: (3, 3) body-frame damping [3.50].
        m11, m22, m23: scalars, the coefficients of the Coriolis matrix CV [3.51].
        Jm: (3, 3) actuator (motor) inertia added to M [1.21-1.22]; default zero.
        B: (3, 3) actuator shaft damping added to D [1.21-1.22]; default zero.
    """

    MV: Array
    NV: Array
    m11: Array
    m22: Array
    m23: Array
    Jm: Array
    B: Array

    m = 3

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        return ("x", "y", "psi")

    @property
    def coordinate_units(self) -> tuple[str, ...]:
        return ("m", "m", "rad")

    @classmethod
    def thesis(
        cls,
        *,
        coriolis_m22: float = CORIOLIS_M22_PRINTED,
        Jm=None,
        B=None,
        MV=None,
        NV=None,
    ) -> AUV:
        """The AUV with the thesis' numbers (reference §1.1); every matrix can be overridden."""
        z = np.zeros((3, 3))
        return cls(
            MV=host_leaf(MV_THESIS if MV is None else MV, dtype=float),
            NV=host_leaf(NV_THESIS if NV is None else NV, dtype=float),
            m11=host_leaf(CORIOLIS_M11, dtype=float),
            m22=host_leaf(coriolis_m22, dtype=float),
            m23=host_leaf(CORIOLIS_M23, dtype=float),
            Jm=host_leaf(z if Jm is None else Jm, dtype=float),
            B=host_leaf(z if B is None else B, dtype=float),
        )

    def body_coriolis(self, V: Array) -> Array:
        """``CV(V)`` (3, 3) [3.51], skew-symmetric."""
        u, v, r = V[0], V[1], V[2]
        a = self.m22 * v + self.m23 * r
        b = self.m11 * u
        z = jnp.zeros_like(u)
        return jnp.array([[z, z, -a], [z, z, b], [a, -b, z]])

    def rotation(self, q, trig: tuple | None = None):
        """``R(psi)`` [1.8]: a (3, 3) array for an array ``q``; for scalars (a Vec) the
        rotation as an operator on them, from ``trig = (cos psi, sin psi)`` when at hand."""
        if not is_small(q):
            return rotation(q[2])
        return _Rot(*(self.trig_sv(q) if trig is None else trig))

    def mass(self, q, trig: tuple | None = None):
        """``M = R MV R^T + Jm`` [1.13]: an array for an array ``q``, a :class:`Mat` for
        scalars (the closed loop's form, :meth:`mass_sv`)."""
        R = self.rotation(q, trig)
        return R @ self.MV @ R.T + self.Jm  # [1.13]

    # C and D as matrices [1.15]-[1.16] (arrays: design, detectors, the oracle of bias_sv)
    def coriolis(self, q: Array, qd: Array) -> Array:
        R = rotation(q[2])
        V = R.T @ qd
        r = V[2]
        z = jnp.zeros_like(r)
        S = jnp.array([[z, -r, z], [r, z, z], [z, z, z]])  # S(r) = R^T R'
        return R @ (self.body_coriolis(V) - self.MV @ S) @ R.T  # [1.15]

    def damping(self, q: Array, qd: Array) -> Array:
        R = rotation(q[2])
        return R @ self.NV @ R.T + self.B  # [1.16]

    def gravity(self, q: Array) -> Array:
        return jnp.zeros(3, dtype=q.dtype)

    # on scalars (the hot path of the closed loop; equal to the matrices, tests/test_sv.py):
    # R is applied as the rotation it is, never as a 3x3 product, and the bias multiplied out
    def trig_sv(self, q) -> tuple:
        """``(cos psi, sin psi)``, the only trigonometry of ``M`` and the bias [1.8]
        (:func:`jaxftc.trig.sincos`: vectorised arithmetic, no libm call)."""
        s, c = trig.sincos(q[2])
        return c, s

    def mass_sv(self, q, trig: tuple | None = None) -> Mat:
        """:meth:`mass` on scalars."""
        return self.mass(Vec(q), trig)

    def bias_sv(self, q, qd, trig: tuple | None = None) -> Vec:
        """``C q' + D q' = R ((CV(V) - MV S(r)) V + NV V) + B q'`` with ``V = R^T q'``
        [1.13-1.17], on scalars."""
        R = self.rotation(Vec(q), trig)
        qd = Vec(qd)
        V = R.T @ qd  # [1.10]
        u, v, r = V
        a = self.m22 * v + self.m23 * r
        b = self.m11 * u
        CV_V = Vec((-a * r, b * r, a * u - b * v))  # CV(V) V [3.51]
        MS_V = self.MV @ Vec((-r * v, r * u, jnp.zeros_like(r)))  # MV S(r) V
        return R @ (CV_V - MS_V + self.NV @ V) + self.B @ qd


class _Rot:
    """``R(psi)`` [1.8] (or ``R^T``) from ``c = cos psi``, ``s = sin psi``, applied to scalars as
    the rotation about z it is: ``R @ v``, ``R.T @ v``, ``R @ X`` (3x3, a :class:`Mat`),
    ``X @ R.T`` and ``R @ X @ R.T`` (evaluated as ``R (X R^T)``, see :class:`_Sandwich`)."""

    __array_ufunc__ = None  # an array X @ R.T comes here

    def __init__(self, c, s, transposed: bool = False):
        self.c, self.s, self.transposed = c, s, transposed

    @property
    def T(self) -> _Rot:
        return _Rot(self.c, self.s, not self.transposed)

    def __matmul__(self, o):
        c, s = self.c, self.s
        if isinstance(o, Vec):
            x, y, w = o
            if self.transposed:
                return Vec((c * x + s * y, -s * x + c * y, w))
            return Vec((c * x - s * y, s * x + c * y, w))
        if self.transposed:
            raise TypeError("R^T @ X is not needed by the AUV's closed forms")
        if not isinstance(o, Mat):
            return _Sandwich(self, o)
        r0, r1, r2 = o.rows
        return Mat((tuple(c * a - s * b for a, b in zip(r0, r1, strict=True)),
                    tuple(s * a + c * b for a, b in zip(r0, r1, strict=True)), r2))

    def __rmatmul__(self, X):  # X @ R^T = (R X^T)^T
        if not self.transposed:
            raise TypeError("X @ R is not needed by the AUV's closed forms")
        return (self.T @ Mat(X).T).T


class _Sandwich:
    """``R @ X`` for a matrix ``X`` given as an array, waiting for its ``@ R.T``: ``R X R^T`` is
    evaluated as ``R (X R^T)``, rows then columns (``X R^T = (R X^T)^T``), the order of the
    closed form; anything else materialises ``R X`` first."""

    __array_ufunc__ = None

    def __init__(self, R: _Rot, X):
        self.R, self.X = R, X

    def __matmul__(self, o):
        if isinstance(o, _Rot) and o.transposed and o.c is self.R.c and o.s is self.R.s:
            return self.R @ o.__rmatmul__(self.X)
        return (self.R @ Mat(self.X)) @ o
