"""Sliding-mode observers of chapter 3 and the residual filters (reference §3, 6).

Every function works on one realisation and is pure; shapes use ``m`` coordinates,
``n = 2m`` outputs, ``p`` sensor-fault columns. Vectors may be JAX arrays (k,), tuples of
scalars or :class:`jaxftc.sv.Vec` (the closed loop's fast form, with operators); matrices
arrays or :class:`jaxftc.sv.Mat`; results are ``Vec`` (``jaxftc.sv.arr`` stacks them).
"""

from __future__ import annotations

from jax import Array

from jaxftc import sv
from jaxftc.design.types import Design
from jaxftc.disturbances import plant_acceleration
from jaxftc.plants.base import ELPlant
from jaxftc.sv import Mat, Vec, cat


def safe_norm(e) -> Array:
    """Euclidean norm with a finite (zero) gradient at ``e = 0``."""
    return sv.safe_norm(e)


def unit_injection(rho: Array, e, delta: Array, weight=None) -> Vec:
    """Continuous sliding term ``rho W e / (|W e| + delta)`` (boundary layer ``delta``).

    ``W`` (``weight``) is ``P02`` in the sensor observer [3.6] and the identity elsewhere.
    NaN-free in value and gradient at ``e = 0``.
    """
    we = Vec(e) if weight is None else weight @ Vec(e)
    k = rho / (sv.safe_norm(we) + delta)
    return k * we


def sensor_smo(d: Design, rho1: Array, delta1: Array, z, q1h, q2h, w2) -> tuple:
    """Sensor-fault SMO [3.3] with the reconstruction [3.18].

    Args:
        z: (n-m,) exo-state ``z = integral of w1`` (= ``w3 = q2``).
        q1h: (m,), q2h: (n-m,) observer states.  w2: (m,) second block of ``w = S y``.
    Returns:
        ``(q1h', q2h', nu1, fs_hat)`` with ``fs_hat = pinv(Ds1) nu1`` (p,).
    """
    z, q1h, q2h, w2 = Vec(z), Vec(q1h), Vec(q2h), Vec(w2)
    e1 = z - q2h  # w3 - w3h
    nu1 = unit_injection(rho1, e1, delta1, d.P02)  # [3.6]
    dq1h = d.Aq1 @ q1h + d.Aq2 @ z + d.C4_inv @ w2  # [3.3a]
    dq2h = d.Aq3 @ q1h + d.Aq4 @ q2h + d.L1 @ e1 + nu1  # [3.3b]
    return dq1h, dq2h, nu1, d.Ds1_pinv @ nu1  # [3.18]


def rebuild_state(d: Design, q1h, q2h, w2) -> tuple:
    """``(h1h, h2m, xx)``: ``h1h = q1h - L0 q2h`` [3.5], ``h2m = C4^-1 w2`` and the plant state
    rebuilt from them, ``xx = T^-1 [h1h; h2m] = [h1h; h2m - T3 h1h]`` (n,)."""
    h1h = Vec(q1h) - d.L0 @ Vec(q2h)  # [3.5]
    h2m = d.C4_inv @ Vec(w2)
    return h1h, h2m, cat(h1h, h2m - d.T3 @ h1h)


def fbar(d: Design, model: ELPlant, h1h, h2m, xx, Minv=None, trig=None) -> Vec:
    """``fbar(h) = T3 h2 - T3^2 h1 + f(T^-1 h)`` [2.14], (m,). ``Minv``: the inverse mass
    matrix at ``xx[:m]`` when the caller has it already (saves rebuilding and inverting M);
    ``trig``: ``model.trig_sv(xx[:m])`` when the caller has it."""
    xx = Vec(xx)
    if Minv is None:
        f = model.f(xx, trig)
    else:
        m = model.m
        f = -(Minv @ model.bias(xx[:m], xx[m:], trig))  # -M^-1 (C x2 + D x2 + G) [1.25]
    return d.T3 @ Vec(h2m) - d.T3 @ (d.T3 @ Vec(h1h)) + f  # [2.14]


def actuator_injection(rho2: Array, delta2: Array, h2m, h2h) -> Vec:
    """``nu2 = rho2 e2 / (|e2| + delta2)``, ``e2 = C4^-1 w2 - h2h`` [3.7], (m,)."""
    return unit_injection(rho2, Vec(h2m) - h2h, delta2)


def actuator_fault_estimate(M_at, nu2, Delta_f_nom) -> Vec:
    """``fa_hat = g^-1 (nu2_eq - Delta_f_nominal) = M (nu2 - Delta_f_nom)`` [3.19], (m,)."""
    return M_at @ (Vec(nu2) - Delta_f_nom)


def actuator_smo_rhs(fbar_val, ginv, tau, nu2, g=None) -> Vec:
    """``h2h' = fbar(hh) + g(T^-1 hh) tau + nu2`` [3.4], with ``g = ginv^-1 = M^-1`` (pass
    ``g`` when it is at hand)."""
    gtau = Vec(sv.solve(ginv, tau)) if g is None else g @ Vec(tau)
    return Vec(fbar_val) + gtau + nu2


def corrected_state(C_out_inv, Ds, y, fs_hat) -> Vec:
    """Fault-corrected state ``x_hat = C_out^-1 (y - Ds fs_hat)`` [3.26], (n,)."""
    return C_out_inv @ (Vec(y) - Ds @ Vec(fs_hat))


def lowpass_rhs(r, u, tau_f: Array) -> Vec:
    """First-order residual filter ``r' = (u - r) / tau_f`` (reference §6)."""
    k = 1.0 / tau_f
    return (Vec(u) - r) * k


def eso_rhs(model: ELPlant, omega: Array, xe, q_meas, tau, dc_nom, mapping: str | bool) -> tuple:
    """Extended-state observer residual (an alternative to the SMO residual of reference §6).

    A linear-gain observer of ``[q; q'; a]`` per coordinate, ``a`` the unknown acceleration
    (actuator fault and unmodelled current), driven by the measured positions ``q_meas =
    (C_out^-1 y)[:m]`` and the commanded input ``tau``, with the model evaluated at its own
    estimate (so measurement noise does not enter the nonlinear terms). The raw positions, not
    the fault-corrected ``x_hat`` [3.26]: the correction would add the sensor estimate's slow
    noise (measured: thresholds 2-3x higher), and a sensor fault is the fs channel's to
    decide (it shows here as a transient on the coordinates along ``Ds``)::

        q_e' = v_e + l1 e,   v_e' = M(q_e)^-1 (tau + dc_nom - C v_e - D v_e - G) + a_e + l2 e,
        a_e' = l3 e,         e = q_meas - q_e,

    (``dc_nom`` enters as ``+dc_nom`` after ``M^-1`` for the "acceleration" current mapping,
    :func:`jaxftc.disturbances.plant_acceleration`), ``l1, l2, l3 = 3 w, 3 w^2, w^3``: the
    error dynamics of a double integrator with a constant disturbance have a triple pole at
    ``-w`` (``w = omega``, rad/s). It reads the positions, where a force step grows as
    ``a s^2 / 2`` (the detectability bound of :mod:`jaxftc.detectability`), while the actuator
    SMO [3.4] is driven by ``C4^-1 w2``.

    Args:
        xe: (3m,) ``[q_e; v_e; a_e]``. q_meas: (m,). tau: (m,) commanded input. dc_nom: (m,).
        mapping: the current mapping (``"force"``/``"acceleration"``; True/False accepted).
    Returns:
        ``(xe', fa_res)`` with ``fa_res = M(q_e) a_e`` (m,), the fault-force estimate.
    """
    if isinstance(mapping, bool):
        mapping = "force" if mapping else "acceleration"
    m = model.m
    xe = Vec(xe)
    qe, ve, ae = xe[:m], xe[m:2 * m], xe[2 * m:]
    e = Vec(q_meas) - qe
    w = omega
    l1, l2, l3 = 3.0 * w, 3.0 * w * w, w * w * w
    trig = model.trig_sv(qe)
    M = Mat(model.mass_sv(qe, trig))
    acc = plant_acceleration(mapping, lambda force: model.qddot(qe, ve, force, trig, M=M),
                             Vec(tau), dc_nom)
    dqe = ve + l1 * e
    dve = acc + ae + l2 * e
    dae = l3 * e
    return cat(dqe, dve, dae), M @ ae
