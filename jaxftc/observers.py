"""Sliding-mode observers of chapter 3 and the residual filters (SPEC 3, 6).

Every function works on one realisation and is pure; shapes use ``m`` coordinates,
``n = 2m`` outputs, ``p`` sensor-fault columns. Vectors and matrices may be JAX arrays or
tuples of scalars (:mod:`jaxftc.sv`, the closed loop's fast form); results are tuples
(``jaxftc.sv.arr`` stacks them).
"""

from __future__ import annotations

from jax import Array

from jaxftc import sv
from jaxftc.design.types import Design
from jaxftc.plants.base import ELPlant


def safe_norm(e) -> Array:
    """Euclidean norm with a finite (zero) gradient at ``e = 0``."""
    return sv.safe_norm(e)


def unit_injection(rho: Array, e, delta: Array, weight=None) -> sv.Vec:
    """Continuous sliding term ``rho W e / (|W e| + delta)`` (boundary layer ``delta``).

    ``W`` (``weight``) is ``P02`` in the sensor observer [3.6] and the identity elsewhere.
    NaN-free in value and gradient at ``e = 0``.
    """
    we = sv.vec(e) if weight is None else sv.mv(weight, e)
    k = rho / (sv.safe_norm(we) + delta)
    return sv.scale(k, we)


def sensor_smo(d: Design, rho1: Array, delta1: Array, z, q1h, q2h, w2) -> tuple:
    """Sensor-fault SMO [3.3] with the reconstruction [3.18].

    Args:
        z: (n-m,) exo-state ``z = integral of w1`` (= ``w3 = q2``).
        q1h: (m,), q2h: (n-m,) observer states.  w2: (m,) second block of ``w = S y``.
    Returns:
        ``(q1h', q2h', nu1, fs_hat)`` with ``fs_hat = pinv(Ds1) nu1`` (p,).
    """
    e1 = sv.sub(z, q2h)  # w3 - w3h
    nu1 = unit_injection(rho1, e1, delta1, d.P02)  # [3.6]
    dq1h = sv.add(sv.add(sv.mv(d.Aq1, q1h), sv.mv(d.Aq2, z)), sv.mv(d.C4_inv, w2))  # [3.3a]
    dq2h = sv.add(sv.add(sv.add(sv.mv(d.Aq3, q1h), sv.mv(d.Aq4, q2h)), sv.mv(d.L1, e1)),
                  nu1)  # [3.3b]
    return dq1h, dq2h, nu1, sv.mv(d.Ds1_pinv, nu1)


def rebuild_state(d: Design, q1h, q2h, w2) -> tuple:
    """``(h1h, h2m, xx)``: ``h1h = q1h - L0 q2h`` [3.5], ``h2m = C4^-1 w2`` and the plant state
    rebuilt from them, ``xx = T^-1 [h1h; h2m] = [h1h; h2m - T3 h1h]`` (n,)."""
    h1h = sv.sub(q1h, sv.mv(d.L0, q2h))
    h2m = sv.mv(d.C4_inv, w2)
    return h1h, h2m, sv.concat(h1h, sv.sub(h2m, sv.mv(d.T3, h1h)))


def fbar(d: Design, model: ELPlant, h1h, h2m, xx, Minv=None) -> sv.Vec:
    """``fbar(h) = T3 h2 - T3^2 h1 + f(T^-1 h)`` [2.14], (m,). ``Minv``: the inverse mass
    matrix at ``xx[:m]`` when the caller has it already (saves rebuilding and inverting M)."""
    xx = sv.vec(xx)
    if Minv is None:
        f = model.f_sv(xx)
    else:
        m = model.m
        f = sv.neg(sv.mv(Minv, model.bias_sv(xx[:m], xx[m:])))  # -M^-1 (C x2 + D x2 + G)
    return sv.add(sv.sub(sv.mv(d.T3, h2m), sv.mv(d.T3, sv.mv(d.T3, h1h))), f)


def actuator_injection(rho2: Array, delta2: Array, h2m, h2h) -> sv.Vec:
    """``nu2 = rho2 e2 / (|e2| + delta2)``, ``e2 = C4^-1 w2 - h2h`` [3.7], (m,)."""
    return unit_injection(rho2, sv.sub(h2m, h2h), delta2)


def actuator_fault_estimate(M_at, nu2, Delta_f_nom) -> sv.Vec:
    """``fa_hat = g^-1 (nu2_eq - Delta_f_nominal) = M (nu2 - Delta_f_nom)`` [3.19], (m,)."""
    return sv.mv(M_at, sv.sub(nu2, Delta_f_nom))


def actuator_smo_rhs(fbar_val, ginv, tau, nu2, g=None) -> sv.Vec:
    """``h2h' = fbar(hh) + g(T^-1 hh) tau + nu2`` [3.4], with ``g = ginv^-1 = M^-1`` (pass
    ``g`` when it is at hand)."""
    gtau = sv.solve(ginv, tau) if g is None else sv.mv(g, tau)
    return sv.add(sv.add(fbar_val, gtau), nu2)


def corrected_state(C_out_inv, Ds, y, fs_hat) -> sv.Vec:
    """Fault-corrected state ``x_hat = C_out^-1 (y - Ds fs_hat)`` [3.26], (n,)."""
    return sv.mv(C_out_inv, sv.sub(y, sv.mv(Ds, fs_hat)))


def lowpass_rhs(r, u, tau_f: Array) -> sv.Vec:
    """First-order residual filter ``r' = (u - r) / tau_f`` (SPEC 6)."""
    k = 1.0 / tau_f
    return tuple((ui - ri) * k for ui, ri in zip(sv.vec(u), sv.vec(r), strict=True))
