"""Two-link planar manipulator with gravity, built as a :class:`LagrangianPlant`.

Joint angles ``q = [q1, q2]`` (rad): ``q1`` of link 1 from the horizontal, ``q2`` of link 2
relative to link 1; gravity ``g`` acts along ``-y``. Link ``i`` has mass ``mi`` (kg), length
``li`` (m), centre of mass at distance ``lci`` (m) from its joint, and inertia ``Ii``
(kg m^2) about its centre of mass. Uniform rods (the default) have ``lci = li / 2`` and
``Ii = mi li^2 / 12``; point masses at the link ends have ``lci = li`` and ``Ii = 0``.
Joint viscous damping ``D`` (N m s/rad) defaults to zero (a rigid, frictionless arm).

The Lagrangian plant derives ``M, C, G`` from the kinematics (the kinetic energy of the two
links, with centre-of-mass velocities by ``jax.jvp``); :func:`two_link_closed_form` is the
textbook result (Spong, Hutchinson and Vidyasagar, *Robot Modeling and Control*, 7.4.2;
Siciliano et al., *Robotics*, 7.3.2), kept as an independent oracle:

    M11 = m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos q2) + I1 + I2
    M12 = M21 = m2 (lc2^2 + l1 lc2 cos q2) + I2
    M22 = m2 lc2^2 + I2
    C   = [[h q2', h (q1' + q2')], [-h q1', 0]],     h = -m2 l1 lc2 sin q2
    G1  = (m1 lc1 + m2 l1) g cos q1 + m2 lc2 g cos(q1 + q2)
    G2  = m2 lc2 g cos(q1 + q2)
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jaxftc import trig
from jaxftc.plants.lagrangian import LagrangianPlant

#: standard gravity (m/s^2)
G_EARTH = 9.81


class TwoLinkParams(NamedTuple):
    """Physical parameters of the two-link arm; every field a scalar array.

    Attributes:
        m1, m2: link masses (kg).
        l1, l2: link lengths (m); ``l2`` enters only the kinematics (end-effector position).
        lc1, lc2: distance from joint ``i`` to the centre of mass of link ``i`` (m).
        I1, I2: link inertia about its centre of mass, about the joint axis (kg m^2).
        g: gravitational acceleration (m/s^2).
    """

    m1: Array
    m2: Array
    l1: Array
    l2: Array
    lc1: Array
    lc2: Array
    I1: Array
    I2: Array
    g: Array


def centres_of_mass(q: Array, p: TwoLinkParams) -> tuple[Array, Array]:
    """Planar positions (2,) of the centres of mass of link 1 and link 2 (m)."""
    q1, q12 = q[0], q[0] + q[1]
    s1, c1 = trig.sincos(q1)
    s12, c12 = trig.sincos(q12)
    e1 = jnp.stack([c1, s1])
    e12 = jnp.stack([c12, s12])
    return p.lc1 * e1, p.l1 * e1 + p.lc2 * e12


def end_effector(q: Array, p: TwoLinkParams) -> Array:
    """Planar position (2,) of the tip of link 2 (m)."""
    q1, q12 = q[0], q[0] + q[1]
    s1, c1 = trig.sincos(q1)
    s12, c12 = trig.sincos(q12)
    return p.l1 * jnp.stack([c1, s1]) + p.l2 * jnp.stack([c12, s12])


def two_link_kinetic(q: Array, qd: Array, p: TwoLinkParams) -> Array:
    """``K = sum_i 1/2 mi |vci|^2 + 1/2 I1 q1'^2 + 1/2 I2 (q1' + q2')^2`` (J)."""
    _, (v1, v2) = jax.jvp(lambda x: centres_of_mass(x, p), (q,), (qd,))
    w1, w2 = qd[0], qd[0] + qd[1]
    return 0.5 * (p.m1 * v1 @ v1 + p.m2 * v2 @ v2 + p.I1 * w1**2 + p.I2 * w2**2)


def two_link_potential(q: Array, p: TwoLinkParams) -> Array:
    """``P = g (m1 yc1 + m2 yc2)`` (J), zero with both links horizontal."""
    c1, c2 = centres_of_mass(q, p)
    return p.g * (p.m1 * c1[1] + p.m2 * c2[1])


def two_link_params(
    *,
    m1: float = 1.0,
    m2: float = 1.0,
    l1: float = 1.0,
    l2: float = 1.0,
    lc1: float | None = None,
    lc2: float | None = None,
    I1: float | None = None,
    I2: float | None = None,
    g: float = G_EARTH,
) -> TwoLinkParams:
    """Parameters; ``lci`` default ``li / 2`` and ``Ii`` default ``mi li^2 / 12`` (uniform rods)."""
    lc1 = l1 / 2 if lc1 is None else lc1
    lc2 = l2 / 2 if lc2 is None else lc2
    I1 = m1 * l1**2 / 12 if I1 is None else I1
    I2 = m2 * l2**2 / 12 if I2 is None else I2
    values = dict(m1=m1, m2=m2, l1=l1, l2=l2, lc1=lc1, lc2=lc2, I1=I1, I2=I2, g=g)
    for name in ("m1", "m2", "l1", "l2"):
        if not values[name] > 0:
            raise ValueError(f"two_link_params: {name} must be > 0, got {values[name]}.")
    for name in ("I1", "I2"):
        if values[name] < 0:
            raise ValueError(f"two_link_params: {name} must be >= 0, got {values[name]}.")
    return TwoLinkParams(**{k: jnp.asarray(v, dtype=float) for k, v in values.items()})


def _damping_matrix(damping: float | Array) -> Array:
    D = jnp.asarray(damping, dtype=float)
    if D.ndim == 0:
        return D * jnp.eye(2)
    if D.shape == (2,):
        return jnp.diag(D)
    if D.shape == (2, 2):
        return D
    raise ValueError(
        f"two_link_arm: damping must be a scalar, (2,) or (2, 2), got shape {D.shape}."
    )


def two_link_arm(
    *,
    m1: float = 1.0,
    m2: float = 1.0,
    l1: float = 1.0,
    l2: float = 1.0,
    lc1: float | None = None,
    lc2: float | None = None,
    I1: float | None = None,
    I2: float | None = None,
    g: float = G_EARTH,
    damping: float | Array = 0.0,
) -> LagrangianPlant:
    """The two-link planar arm as a :class:`LagrangianPlant` (``m = 2``).

    Arguments are those of :func:`two_link_params` (SI units; uniform rods by default), plus
    ``damping``: joint viscous damping (N m s/rad), a scalar (``b I``), a (2,) diagonal or a
    (2, 2) matrix; default zero. ``plant.params`` is a :class:`TwoLinkParams`.
    """
    params = two_link_params(m1=m1, m2=m2, l1=l1, l2=l2, lc1=lc1, lc2=lc2, I1=I1, I2=I2, g=g)
    return LagrangianPlant(
        kinetic=two_link_kinetic,
        potential=two_link_potential,
        params=params,
        m=2,
        damping_matrix=_damping_matrix(damping),
        names=("q1", "q2"),
        units=("rad", "rad"),
    )


def two_link_closed_form(q: Array, qd: Array, p: TwoLinkParams) -> tuple[Array, Array, Array]:
    """Textbook ``M`` (2, 2), ``C`` (2, 2), ``G`` (2,) of the arm (see the module docstring)."""
    s2, c2 = trig.sincos(q[1])
    m11 = p.m1 * p.lc1**2 + p.m2 * (p.l1**2 + p.lc2**2 + 2 * p.l1 * p.lc2 * c2) + p.I1 + p.I2
    m12 = p.m2 * (p.lc2**2 + p.l1 * p.lc2 * c2) + p.I2
    m22 = p.m2 * p.lc2**2 + p.I2
    M = jnp.array([[m11, m12], [m12, m22]])
    h = -p.m2 * p.l1 * p.lc2 * s2
    C = jnp.array([[h * qd[1], h * (qd[0] + qd[1])], [-h * qd[0], jnp.zeros_like(h)]])
    g12 = p.m2 * p.lc2 * p.g * trig.cos(q[0] + q[1])
    G = jnp.array([(p.m1 * p.lc1 + p.m2 * p.l1) * p.g * trig.cos(q[0]) + g12, g12])
    return M, C, G
