"""The Euler-Lagrange plant interface [thesis 1.4-1.5, 1.25].

    M(q) q'' + C(q, q') q' + D(q, q') q' + G(q) = tau + fa + d

with state ``x = [x1; x2] = [q; q']`` (n = 2m). In state-space form [1.25]
``x1' = x2``, ``x2' = f(x) + g(x) (tau + fa) + Delta_f`` with
``f = -M^-1 (C x2 + D x2 + G)`` and ``g = M^-1``.

A plant is a frozen dataclass pytree: its numbers (masses, lengths, damping) are array leaves,
so a batch of plants with different parameters vmaps and a parameter can be differentiated.
Subclasses implement :meth:`mass`, :meth:`coriolis`, :meth:`damping`, :meth:`gravity`; the
rest is final.
"""

from __future__ import annotations

import abc

import jax.numpy as jnp
from jax import Array

from jaxftc import linalg, sv


class ELPlant(abc.ABC):
    """Abstract fully actuated Euler-Lagrange plant with ``m`` coordinates."""

    #: number of generalised coordinates (= number of inputs); a class attribute or property
    m: int

    @property
    def n(self) -> int:
        """State dimension ``2 m``."""
        return 2 * self.m

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        """Names of the generalised coordinates, for tables and plots."""
        return tuple(f"q{i + 1}" for i in range(self.m))

    @property
    def coordinate_units(self) -> tuple[str, ...]:
        """Units of the generalised coordinates."""
        return tuple("rad" for _ in range(self.m))

    # -- to implement ---------------------------------------------------------------------
    @abc.abstractmethod
    def mass(self, q: Array) -> Array:
        """Mass/inertia matrix ``M(q)``, (m, m), symmetric positive definite."""

    @abc.abstractmethod
    def coriolis(self, q: Array, qd: Array) -> Array:
        """Coriolis/centripetal matrix ``C(q, q')``, (m, m), with ``M' - 2C`` skew."""

    @abc.abstractmethod
    def damping(self, q: Array, qd: Array) -> Array:
        """Damping matrix ``D(q, q')``, (m, m)."""

    @abc.abstractmethod
    def gravity(self, q: Array) -> Array:
        """Gravity/restoring vector ``G(q)``, (m,)."""

    # -- final ----------------------------------------------------------------------------
    def bias(self, q: Array, qd: Array) -> Array:
        """``C(q, q') q' + D(q, q') q' + G(q)``, (m,)."""
        return (linalg.mv(self.coriolis(q, qd), qd) + linalg.mv(self.damping(q, qd), qd)
                + self.gravity(q))

    def f(self, x: Array) -> Array:
        """Drift of the velocity equation, ``f(x) = -M^-1 (C x2 + D x2 + G)`` [1.25], (m,)."""
        m = self.m
        q, qd = x[:m], x[m:]
        return -linalg.solve(self.mass(q), self.bias(q, qd))

    def g(self, x: Array) -> Array:
        """Input matrix ``g(x) = M(x1)^-1`` [1.25], (m, m)."""
        return linalg.inv(self.mass(x[: self.m]))

    def qddot(self, q: Array, qd: Array, force: Array) -> Array:
        """Acceleration ``M^-1 (force - C q' - D q' - G)`` for a total generalised force (m,)."""
        return linalg.solve(self.mass(q), force - self.bias(q, qd))

    def inverse_dynamics(self, q: Array, qd: Array, qdd: Array) -> Array:
        """Force that produces acceleration ``qdd``: ``M qdd + C q' + D q' + G``, (m,)."""
        return linalg.mv(self.mass(q), qdd) + self.bias(q, qd)

    # -- tuple-of-scalars forms used by the jitted closed loop (see :mod:`jaxftc.sv`) -------
    # Subclasses may override ``trig_sv``, ``mass_sv`` and ``bias_sv`` with closed forms (the
    # AUV does); the defaults go through the array methods above.
    #
    # ``trig`` is what :meth:`trig_sv` returns for the same ``q``: the cosines and sines the
    # closed forms need. The closed loop computes it once per configuration and RK4 stage and
    # materialises it (``closedloop._bar``): XLA:CPU lowers each batched sin/cos to a scalar
    # libm call and, without multi-output fusion, recomputes it in every kernel that uses it.
    # ``trig=None`` computes it from ``q``; the results are the same either way.
    def trig_sv(self, q: sv.Vec) -> tuple:
        """The trigonometric functions of ``q`` that :meth:`mass_sv` and :meth:`bias_sv`
        use, as a tuple of scalars (empty by default: nothing to share)."""
        return ()

    def mass_sv(self, q: sv.Vec, trig: tuple | None = None) -> sv.Mat:
        """``M(q)`` as a tuple of rows, from ``q`` as a tuple of m scalars."""
        return sv.mat(self.mass(sv.arr(q)))

    def bias_sv(self, q: sv.Vec, qd: sv.Vec, trig: tuple | None = None) -> sv.Vec:
        """``C(q, q') q' + D(q, q') q' + G(q)`` as a tuple of m scalars."""
        return sv.vec(self.bias(sv.arr(q), sv.arr(qd)))

    def qddot_sv(self, q: sv.Vec, qd: sv.Vec, force: sv.Vec,
                 trig: tuple | None = None) -> sv.Vec:
        """:meth:`qddot` on tuples."""
        trig = self.trig_sv(q) if trig is None else trig
        return sv.solve(self.mass_sv(q, trig), sv.sub(force, self.bias_sv(q, qd, trig)))

    def f_sv(self, x: sv.Vec, trig: tuple | None = None) -> sv.Vec:
        """:meth:`f` on tuples: ``-M^-1 (C x2 + D x2 + G)`` [1.25]."""
        m = self.m
        q, qd = x[:m], x[m:]
        trig = self.trig_sv(q) if trig is None else trig
        return sv.neg(sv.solve(self.mass_sv(q, trig), self.bias_sv(q, qd, trig)))

    def inverse_dynamics_sv(self, q: sv.Vec, qd: sv.Vec, qdd: sv.Vec,
                            trig: tuple | None = None) -> sv.Vec:
        """:meth:`inverse_dynamics` on tuples."""
        trig = self.trig_sv(q) if trig is None else trig
        return sv.add(sv.mv(self.mass_sv(q, trig), qdd), self.bias_sv(q, qd, trig))

    def kinetic_energy(self, q: Array, qd: Array) -> Array:
        """``1/2 q'^T M(q) q'`` (J)."""
        return 0.5 * qd @ self.mass(q) @ qd

    def potential_energy(self, q: Array) -> Array:
        """Potential energy (J); zero unless a subclass defines it."""
        return jnp.zeros((), dtype=q.dtype)
