"""A 3-DOF surface vessel as a jaxftc plant kind: ``plant.kind = "vessel"`` in a scenario.

Load it with ``jaxftc --plugin examples/vessel/vessel.py ...`` (or ``JAXFTC_PLUGINS``); from
Python, ``jaxftc.registry.load_plugin("examples/vessel/vessel.py")`` or call
:func:`make_vessel` on an imported copy of this file.

Coordinates ``q = [x, y, psi]`` (earth frame: m, m, rad), body velocities ``nu = R(psi)^T q'``
(surge, sway, yaw rate). The kinetic energy ``K = 1/2 nu^T M_b nu`` with the rigid-body plus
added mass ``M_b = diag(mass + X_u, mass + Y_v, Iz + N_r)`` gives the earth-frame mass matrix
``M(psi) = R M_b R^T`` and its Christoffel-form ``C(q, q')``; linear damping in the body frame,
heading-dependent (a sea state from the north): ``D_b(psi) = diag(d_u (1 + k_psi cos psi),
d_v, d_r)``, ``D = R D_b R^T``. No restoring forces (``G = 0``).

:class:`Vessel` writes ``M``, ``C``, ``D`` in closed form (an :class:`~jaxftc.plants.ELPlant`:
small programs, fast to compile); :func:`kinetic` is the same vessel as a Lagrangian, for
:class:`~jaxftc.plants.LagrangianPlant` (``tests/test_example.py`` checks they agree).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

import jaxftc
from jaxftc.plants import ELPlant, register


def rotation(psi):
    """``R(psi)`` (3, 3): body to earth frame."""
    s, c = jaxftc.sincos(psi)  # the vectorised kernel the hot loop uses
    z, o = jnp.zeros_like(psi), jnp.ones_like(psi)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, o]])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Vessel(ELPlant):
    """The surface vessel; every field a leaf (a batch of vessels vmaps, a parameter
    differentiates). Units: kg, kg m^2, N s/m, N m s/rad; ``k_psi`` dimensionless."""

    mass_: jax.Array
    Iz: jax.Array
    X_u: jax.Array
    Y_v: jax.Array
    N_r: jax.Array
    d_u: jax.Array
    d_v: jax.Array
    d_r: jax.Array
    k_psi: jax.Array

    m = 3

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        return ("x", "y", "psi")

    @property
    def coordinate_units(self) -> tuple[str, ...]:
        return ("m", "m", "rad")

    def Mb(self):
        """Body-frame mass ``M_b`` (3, 3): rigid body plus added mass."""
        return jnp.diag(jnp.stack([self.mass_ + self.X_u, self.mass_ + self.Y_v,
                                   self.Iz + self.N_r]))

    def mass(self, q):
        R = rotation(q[2])
        return R @ self.Mb() @ R.T

    def coriolis(self, q, qd):
        # M depends on psi only: N = dM/dpsi = R (S Mb - Mb S) R^T with dR/dpsi = R S, and the
        # Christoffel form c_kj = 1/2 (N_kj psi' + delta_j3 (N q')_k - delta_k3 (N q')_j) [1.6]
        # (constants in q's dtype: the loop also runs in float32, e.g. `jaxftc precision`)
        S = jnp.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype=q.dtype)
        R = rotation(q[2])
        N = R @ (S @ self.Mb() - self.Mb() @ S) @ R.T
        Nq = N @ qd
        e3 = jnp.array([0.0, 0.0, 1.0], dtype=q.dtype)
        return 0.5 * (N * qd[2] + jnp.outer(Nq, e3) - jnp.outer(e3, Nq))

    def damping(self, q, qd):
        R = rotation(q[2])
        Db = jnp.diag(jnp.stack([self.d_u * (1.0 + self.k_psi * jaxftc.cos(q[2])), self.d_v,
                                 self.d_r]))
        return R @ Db @ R.T

    def gravity(self, q):
        return jnp.zeros(3, dtype=q.dtype)


def kinetic(q, qd, p):
    """The same vessel's ``K = 1/2 nu^T M_b nu`` (J), ``nu = R(psi)^T q'``, for a
    :class:`~jaxftc.plants.LagrangianPlant` with ``p`` the factory's parameters."""
    nu = rotation(q[2]).T @ qd
    Mb = jnp.stack([p["mass"] + p["X_u"], p["mass"] + p["Y_v"], p["Iz"] + p["N_r"]])
    return 0.5 * jnp.sum(Mb * nu * nu)


@register("vessel")
def make_vessel(mass: float = 30.0, Iz: float = 4.0, X_u: float = 2.0, Y_v: float = 12.0,
                N_r: float = 1.0, d_u: float = 8.0, d_v: float = 25.0, d_r: float = 3.0,
                k_psi: float = 0.3) -> Vessel:
    """The vessel of the scenario's [plant] table (``|k_psi| < 1`` keeps the surge damping
    positive)."""
    f = lambda v: jnp.asarray(float(v))  # noqa: E731
    return Vessel(f(mass), f(Iz), f(X_u), f(Y_v), f(N_r), f(d_u), f(d_v), f(d_r), f(k_psi))
