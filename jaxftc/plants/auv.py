"""The thesis' 3-DOF autonomous underwater vehicle in the earth frame [1.7-1.17, 3.49-3.51].

``q = [x, y, psi]`` (m, m, rad), body velocities ``V = [u, v, r] = R(psi)^T q'``.
Body frame: ``MV V' + CV(V) V + NV V = tauV``; earth frame [1.13-1.17]:
``M = R MV R^T + Jm``, ``C = R (CV(V) - MV S(r)) R^T``, ``D = R NV R^T + B``, ``tau = R tauV``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxftc import sv
from jaxftc._pytree import pytree_dataclass
from jaxftc.linalg import mm, mv
from jaxftc.plants.base import ELPlant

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
    c, s = jnp.cos(psi), jnp.sin(psi)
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
            MV=jnp.asarray(MV_THESIS if MV is None else MV, dtype=float),
            NV=jnp.asarray(NV_THESIS if NV is None else NV, dtype=float),
            m11=jnp.asarray(CORIOLIS_M11, dtype=float),
            m22=jnp.asarray(coriolis_m22, dtype=float),
            m23=jnp.asarray(CORIOLIS_M23, dtype=float),
            Jm=jnp.asarray(z if Jm is None else Jm, dtype=float),
            B=jnp.asarray(z if B is None else B, dtype=float),
        )

    def body_coriolis(self, V: Array) -> Array:
        """``CV(V)`` (3, 3) [3.51], skew-symmetric."""
        u, v, r = V[0], V[1], V[2]
        a = self.m22 * v + self.m23 * r
        b = self.m11 * u
        z = jnp.zeros_like(u)
        return jnp.array([[z, z, -a], [z, z, b], [a, -b, z]])

    def mass(self, q: Array) -> Array:
        R = rotation(q[2])
        return mm(mm(R, self.MV), R.T) + self.Jm

    def coriolis(self, q: Array, qd: Array) -> Array:
        R = rotation(q[2])
        V = mv(R.T, qd)
        r = V[2]
        z = jnp.zeros_like(r)
        S = jnp.array([[z, -r, z], [r, z, z], [z, z, z]])  # S(r) = R^T R'
        return mm(mm(R, self.body_coriolis(V) - mm(self.MV, S)), R.T)

    def damping(self, q: Array, qd: Array) -> Array:
        R = rotation(q[2])
        return mm(mm(R, self.NV), R.T) + self.B

    def gravity(self, q: Array) -> Array:
        return jnp.zeros(3, dtype=q.dtype)

    # closed forms on tuples (the hot path of the closed loop; equal to the array forms)
    def trig_sv(self, q: sv.Vec) -> tuple:
        """``(cos psi, sin psi)``, the only trigonometry of ``M`` and the bias [1.8]."""
        return jnp.cos(q[2]), jnp.sin(q[2])

    def mass_sv(self, q: sv.Vec, trig: tuple | None = None) -> sv.Mat:
        """``R MV R^T + Jm`` [1.13] on tuples."""
        c, s = self.trig_sv(q) if trig is None else trig
        MVRt = sv.transpose(_rot_rows(c, s, sv.transpose(sv.mat(self.MV))))  # MV R^T
        return sv.madd(_rot_rows(c, s, MVRt), sv.mat(self.Jm))

    def bias_sv(self, q: sv.Vec, qd: sv.Vec, trig: tuple | None = None) -> sv.Vec:
        """``C q' + D q'`` = ``R ((CV(V) - MV S(r)) V + NV V) + B q'`` with ``V = R^T q'``."""
        c, s = self.trig_sv(q) if trig is None else trig
        u, v, r = c * qd[0] + s * qd[1], -s * qd[0] + c * qd[1], qd[2]
        a = self.m22 * v + self.m23 * r
        b = self.m11 * u
        cvV = (-a * r, b * r, a * u - b * v)  # CV(V) V [3.51]
        msV = sv.mv(self.MV, (-r * v, r * u, jnp.zeros_like(r)))  # MV S(r) V
        nV = sv.mv(self.NV, (u, v, r))
        body = tuple(cvV[i] - msV[i] + nV[i] for i in range(3))
        out = (c * body[0] - s * body[1], s * body[0] + c * body[1], body[2])
        return sv.add(out, sv.mv(self.B, qd))


def _rot_rows(c, s, X: sv.Mat) -> sv.Mat:
    """``R(psi) X`` for a 3x3 tuple matrix ``X`` (``c = cos psi``, ``s = sin psi``)."""
    r0, r1, r2 = X
    return (tuple(c * a - s * b for a, b in zip(r0, r1, strict=True)),
            tuple(s * a + c * b for a, b in zip(r0, r1, strict=True)), r2)
