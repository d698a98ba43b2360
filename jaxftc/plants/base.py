"""The Euler-Lagrange plant interface [thesis 1.4-1.5, 1.25].

    M(q) q'' + C(q, q') q' + D(q, q') q' + G(q) = tau + fa + d

with state ``x = [x1; x2] = [q; q']`` (n = 2m). In state-space form [1.25]
``x1' = x2``, ``x2' = f(x) + g(x) (tau + fa) + Delta_f`` with
``f = -M^-1 (C x2 + D x2 + G)`` and ``g = M^-1``.

A plant is a frozen dataclass pytree: its numbers (masses, lengths, damping) are array leaves,
so a batch of plants with different parameters vmaps and a parameter can be differentiated.
Subclasses implement :meth:`mass`, :meth:`coriolis`, :meth:`damping`, :meth:`gravity` on
arrays; that is all a plant has to write.

One API for arrays and the hot loop: :meth:`bias`, :meth:`qddot`, :meth:`inverse_dynamics`,
:meth:`f` and :meth:`g` are written once (with the operators of :mod:`jaxftc.sv`) and take
either JAX arrays (they return arrays: design, detectors, tests, notebooks) or small vectors
(tuples of scalars or :class:`jaxftc.sv.Vec`; they return ``Vec``/``Mat``: the jitted closed
loop). On vectors the plant's matrices come from :meth:`mass_sv` and :meth:`bias_sv`, which by
default evaluate the array methods; a plant may override them with closed forms on scalars
(the AUV does, from the cosine and sine of :meth:`trig_sv`). The ``*_sv`` names of the other
methods are aliases kept for existing code.
"""

from __future__ import annotations

import abc

import jax.numpy as jnp
from jax import Array

from jaxftc import linalg, sv
from jaxftc.sv import Mat, Vec, is_small


def solve(M, b):
    """``M^-1 b`` for an array ``M`` (:func:`jaxftc.linalg.solve`) or a :class:`Mat`."""
    return M.solve(b) if isinstance(M, Mat) else linalg.solve(M, b)


def inv(M):
    """``M^-1`` for an array ``M`` (:func:`jaxftc.linalg.inv`) or a :class:`Mat`."""
    return M.inv() if isinstance(M, Mat) else linalg.inv(M)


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

    # -- final: written once, on arrays or vectors ---------------------------------------------
    # ``trig`` is what :meth:`trig_sv` returns for the same ``q``: the cosines and sines the closed
    # forms need. The closed loop computes it once per configuration and RK4 stage and
    # materialises it (``closedloop._bar``): without multi-output fusion XLA:CPU recomputes it
    # in every kernel that uses it (a plant's trig should be :mod:`jaxftc.trig`'s, ~100
    # vectorised operations per angle; ``jnp.sin``/``cos`` are a scalar libm call per element).
    # ``trig=None`` computes it from ``q``; the results are the same either way. Arrays ignore it.
    def _mass(self, q, trig):
        """``(q, trig, M(q))`` in the form of ``q`` (array, or vectors and a Mat)."""
        if not is_small(q):
            return q, None, self.mass(q)
        q = Vec(q)
        trig = self.trig_sv(q) if trig is None else trig
        return q, trig, Mat(self.mass_sv(q, trig))

    def bias(self, q, qd, trig: tuple | None = None):
        """``C(q, q') q' + D(q, q') q' + G(q)``, (m,)."""
        if is_small(q):
            return Vec(self.bias_sv(Vec(q), Vec(qd), trig))
        return self.coriolis(q, qd) @ qd + self.damping(q, qd) @ qd + self.gravity(q)

    def f(self, x, trig: tuple | None = None):
        """Drift of the velocity equation, ``f(x) = -M^-1 (C x2 + D x2 + G)`` [1.25], (m,)."""
        m = self.m
        q, qd = x[:m], x[m:]
        q, trig, M = self._mass(q, trig)
        return -solve(M, self.bias(q, qd, trig))

    def g(self, x, trig: tuple | None = None):
        """Input matrix ``g(x) = M(x1)^-1`` [1.25], (m, m)."""
        return inv(self._mass(x[: self.m], trig)[2])

    def qddot(self, q, qd, force, trig: tuple | None = None, M=None):
        """Acceleration ``M^-1 (force - C q' - D q' - G)`` for a total generalised force (m,)
        [1.4]. ``M``: the mass matrix at ``q`` when the caller has it."""
        if M is None:
            q, trig, M = self._mass(q, trig)
        return solve(M, force - self.bias(q, qd, trig))

    def inverse_dynamics(self, q, qd, qdd, trig: tuple | None = None):
        """Force that produces acceleration ``qdd``: ``M qdd + C q' + D q' + G`` [1.4], (m,)."""
        q, trig, M = self._mass(q, trig)
        return M @ (Vec(qdd) if is_small(q) else qdd) + self.bias(q, qd, trig)

    # -- closed forms on scalars (optional hooks; the defaults go through the array methods) --
    def trig_sv(self, q) -> tuple:
        """The trigonometric functions of ``q`` that :meth:`mass_sv` and :meth:`bias_sv`
        use, as a tuple of scalars (empty by default: nothing to share)."""
        return ()

    def mass_sv(self, q, trig: tuple | None = None) -> Mat:
        """``M(q)`` as a :class:`Mat`, from ``q`` as m scalars."""
        return Mat(self.mass(sv.arr(q)))

    def bias_sv(self, q, qd, trig: tuple | None = None) -> Vec:
        """``C(q, q') q' + D(q, q') q' + G(q)`` as a :class:`Vec` of m scalars."""
        return Vec(self.bias(sv.arr(q), sv.arr(qd)))

    # the names of the vector forms before the two APIs were one
    def qddot_sv(self, q, qd, force, trig: tuple | None = None) -> Vec:
        """:meth:`qddot` on vectors."""
        return self.qddot(Vec(q), qd, force, trig)

    def f_sv(self, x, trig: tuple | None = None) -> Vec:
        """:meth:`f` on vectors."""
        return self.f(Vec(x), trig)

    def inverse_dynamics_sv(self, q, qd, qdd, trig: tuple | None = None) -> Vec:
        """:meth:`inverse_dynamics` on vectors."""
        return self.inverse_dynamics(Vec(q), qd, qdd, trig)

    def kinetic_energy(self, q: Array, qd: Array) -> Array:
        """``1/2 q'^T M(q) q'`` (J)."""
        return 0.5 * qd @ self.mass(q) @ qd

    def potential_energy(self, q: Array) -> Array:
        """Potential energy (J); zero unless a subclass defines it."""
        return jnp.zeros((), dtype=q.dtype)
