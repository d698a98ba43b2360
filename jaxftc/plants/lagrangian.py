"""Euler-Lagrange plant derived from a Lagrangian by automatic differentiation [1.4-1.6].

The user gives the kinetic energy ``K(q, q', params)`` and the potential ``P(q, params)``;
with ``K = 1/2 q'^T M(q) q'`` (quadratic in the velocities) the Euler-Lagrange equations
``d/dt dL/dq' - dL/dq = tau`` of ``L = K - P`` read

    M(q) q'' + C(q, q') q' + D(q, q') q' + G(q) = tau

with

    M_kj(q)     = d^2 K / dq'_k dq'_j                                   (m, m)
    c_kj(q, q') = sum_i 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) q'_i   (m, m)   [1.6]
    G_k(q)      = dP / dq_k                                              (m,)

``C`` is the Christoffel-symbol (first kind) form, the one for which ``M' - 2C`` is
skew-symmetric. Write the angles' trigonometry of ``K`` and ``P`` with ``jaxftc.sin``,
``jaxftc.cos`` or ``jaxftc.sincos`` (:mod:`jaxftc.trig`): ``jnp.sin``/``jnp.cos`` become one
scalar libm call per realisation and per derivative in the compiled batch, these vectorise
and differentiate to themselves. ``D`` is not part of the Lagrangian: it is a constant matrix (a leaf, so it
vmaps), or a function ``D(q, q', params)``, or zero.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jax import Array

from jaxftc._pytree import pytree_dataclass, static_field
from jaxftc.plants.base import ELPlant

#: ``K(q, q', params) -> scalar`` (J); must be ``1/2 q'^T M(q) q'`` (quadratic in ``q'``)
KineticFn = Callable[[Array, Array, Any], Array]
#: ``P(q, params) -> scalar`` (J)
PotentialFn = Callable[[Array, Any], Array]
#: ``D(q, q', params) -> (m, m)``
DampingFn = Callable[[Array, Array, Any], Array]


@pytree_dataclass
class LagrangianPlant(ELPlant):
    """Mechanical plant whose ``M``, ``C``, ``G`` come from ``K`` and ``P`` by autodiff.

    Attributes:
        kinetic: static, ``K(q, q', params)`` (J), a JAX function quadratic in ``q'``
            (``K = 1/2 q'^T M(q) q'``; terms linear in ``q'`` are not represented by
            ``M, C, G`` and would be silently lost).
        potential: static, ``P(q, params)`` (J), a JAX function.
        params: pytree of arrays (leaves): the physical parameters passed to ``kinetic``,
            ``potential`` and ``damping_fn``; a batch of them vmaps, and they differentiate.
        m: static, number of generalised coordinates.
        damping_matrix: (m, m) constant damping ``D`` (leaf), or None.
        damping_fn: static, ``D(q, q', params) -> (m, m)``, or None. At most one of
            ``damping_matrix`` and ``damping_fn`` may be given; with neither, ``D = 0``.
        names: static, coordinate names (default ``q1..qm``).
        units: static, coordinate units (default ``rad``).

    Cost: ``M`` is one forward-over-reverse Hessian of ``K``; ``C`` is one ``jacfwd`` of ``M``
    (m forward passes). Fine for the small ``m`` of this package.
    """

    kinetic: KineticFn = static_field()
    potential: PotentialFn = static_field()
    params: Any
    m: int = static_field()
    damping_matrix: Array | None = None
    damping_fn: DampingFn | None = static_field(default=None)
    names: tuple[str, ...] | None = static_field(default=None)
    units: tuple[str, ...] | None = static_field(default=None)

    def __post_init__(self) -> None:
        # Only static checks here: the constructor also runs when JAX unflattens the tree.
        if not isinstance(self.m, int) or self.m < 1:
            raise ValueError(f"LagrangianPlant: m must be a positive int, got {self.m!r}.")
        if self.damping_fn is not None and self.damping_matrix is not None:
            raise ValueError("LagrangianPlant: give either damping_matrix or damping_fn, not both.")
        for label, value in (("names", self.names), ("units", self.units)):
            if value is not None and len(value) != self.m:
                raise ValueError(
                    f"LagrangianPlant: {label} has {len(value)} entries, expected m = {self.m}."
                )

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        return super().coordinate_names if self.names is None else tuple(self.names)

    @property
    def coordinate_units(self) -> tuple[str, ...]:
        return super().coordinate_units if self.units is None else tuple(self.units)

    def mass(self, q: Array) -> Array:
        """``M(q) = d^2 K / dq'^2`` (m, m), evaluated at ``q' = 0`` (K is quadratic in q')."""
        hess = jax.jacfwd(jax.grad(self.kinetic, argnums=1), argnums=1)
        return hess(q, jnp.zeros_like(q), self.params)

    def coriolis(self, q: Array, qd: Array) -> Array:
        """Christoffel form [1.6]: ``c_kj = sum_i 1/2 (M_kj,i + M_ki,j - M_ij,k) q'_i`` (m, m).

        ``M_kj,i = dM_kj/dq_i`` is ``jax.jacfwd(mass)(q)[k, j, i]``.
        """
        dM = jax.jacfwd(self.mass)(q)  # dM[k, j, i] = dM_kj / dq_i
        return 0.5 * (
            jnp.einsum("kji,i->kj", dM, qd)
            + jnp.einsum("kij,i->kj", dM, qd)
            - jnp.einsum("ijk,i->kj", dM, qd)
        )

    def damping(self, q: Array, qd: Array) -> Array:
        """``D`` (m, m): ``damping_fn(q, q', params)``, else ``damping_matrix``, else zero."""
        if self.damping_fn is not None:
            return self.damping_fn(q, qd, self.params)
        if self.damping_matrix is not None:
            return jnp.asarray(self.damping_matrix)
        return jnp.zeros((self.m, self.m), dtype=q.dtype)

    def gravity(self, q: Array) -> Array:
        """``G(q) = dP/dq`` (m,)."""
        return jax.grad(self.potential, argnums=0)(q, self.params)

    def potential_energy(self, q: Array) -> Array:
        """``P(q, params)`` (J)."""
        return self.potential(q, self.params)
