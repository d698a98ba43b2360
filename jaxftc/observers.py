"""Sliding-mode observers of chapter 3 and the residual filters (SPEC 3, 6).

Every function works on one realisation and is pure; shapes use ``m`` coordinates,
``n = 2m`` outputs, ``p`` sensor-fault columns.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from jaxftc import linalg
from jaxftc.design.types import Design
from jaxftc.linalg import mv
from jaxftc.plants.base import ELPlant


def safe_norm(e: Array) -> Array:
    """Euclidean norm with a finite (zero) gradient at ``e = 0``."""
    ss = jnp.sum(e * e)
    pos = ss > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, ss, 1.0)), 0.0)


def unit_injection(rho: Array, e: Array, delta: Array, weight: Array | None = None) -> Array:
    """Continuous sliding term ``rho W e / (|W e| + delta)`` (boundary layer ``delta``).

    ``W`` (``weight``) is ``P02`` in the sensor observer [3.6] and the identity elsewhere.
    NaN-free in value and gradient at ``e = 0``.
    """
    we = e if weight is None else mv(weight, e)
    return rho * we / (safe_norm(we) + delta)


def sensor_smo(d: Design, rho1: Array, delta1: Array, z: Array, q1h: Array, q2h: Array,
               w2: Array) -> tuple[Array, Array, Array, Array]:
    """Sensor-fault SMO [3.3] with the reconstruction [3.18].

    Args:
        z: (n-m,) exo-state ``z = integral of w1`` (= ``w3 = q2``).
        q1h: (m,), q2h: (n-m,) observer states.  w2: (m,) second block of ``w = S y``.
    Returns:
        ``(q1h', q2h', nu1, fs_hat)`` with ``fs_hat = pinv(Ds1) nu1`` (p,).
    """
    e1 = z - q2h  # w3 - w3h
    nu1 = unit_injection(rho1, e1, delta1, d.P02)  # [3.6]
    dq1h = mv(d.Aq1, q1h) + mv(d.Aq2, z) + mv(d.C4_inv, w2)  # [3.3a]
    dq2h = mv(d.Aq3, q1h) + mv(d.Aq4, q2h) + mv(d.L1, e1) + nu1  # [3.3b]
    return dq1h, dq2h, nu1, mv(d.Ds1_pinv, nu1)


def rebuild_state(d: Design, q1h: Array, q2h: Array, w2: Array) -> tuple[Array, Array, Array]:
    """``(h1h, h2m, xx)``: ``h1h = q1h - L0 q2h`` [3.5], ``h2m = C4^-1 w2`` and the plant state
    rebuilt from them, ``xx = T^-1 [h1h; h2m] = [h1h; h2m - T3 h1h]`` (n,)."""
    h1h = q1h - mv(d.L0, q2h)
    h2m = mv(d.C4_inv, w2)
    return h1h, h2m, jnp.concatenate([h1h, h2m - mv(d.T3, h1h)])


def fbar(d: Design, model: ELPlant, h1h: Array, h2m: Array, xx: Array) -> Array:
    """``fbar(h) = T3 h2 - T3^2 h1 + f(T^-1 h)`` [2.14], (m,)."""
    return mv(d.T3, h2m) - mv(d.T3, mv(d.T3, h1h)) + model.f(xx)


def actuator_injection(rho2: Array, delta2: Array, h2m: Array, h2h: Array) -> Array:
    """``nu2 = rho2 e2 / (|e2| + delta2)``, ``e2 = C4^-1 w2 - h2h`` [3.7], (m,)."""
    return unit_injection(rho2, h2m - h2h, delta2)


def actuator_fault_estimate(M_at: Array, nu2: Array, Delta_f_nom: Array) -> Array:
    """``fa_hat = g^-1 (nu2_eq - Delta_f_nominal) = M (nu2 - Delta_f_nom)`` [3.19], (m,)."""
    return mv(M_at, nu2 - Delta_f_nom)


def actuator_smo_rhs(fbar_val: Array, ginv: Array, tau: Array, nu2: Array) -> Array:
    """``h2h' = fbar(hh) + g(T^-1 hh) tau + nu2`` [3.4], with ``g = ginv^-1 = M^-1``."""
    return fbar_val + linalg.solve(ginv, tau) + nu2


def corrected_state(C_out_inv: Array, Ds: Array, y: Array, fs_hat: Array) -> Array:
    """Fault-corrected state ``x_hat = C_out^-1 (y - Ds fs_hat)`` [3.26], (n,)."""
    return mv(C_out_inv, y - mv(Ds, fs_hat))


def lowpass_rhs(r: Array, u: Array, tau_f: Array) -> Array:
    """First-order residual filter ``r' = (u - r) / tau_f`` (SPEC 6)."""
    return (u - r) / tau_f
