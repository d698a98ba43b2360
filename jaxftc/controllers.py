"""Controllers of chapters 3 and 4 (reference §3, 4); pure functions of one realisation.

Vectors may be arrays, tuples of scalars or :class:`jaxftc.sv.Vec` (the closed loop's fast
form, with operators); results are ``Vec`` (``jaxftc.sv.arr`` stacks them)."""

from __future__ import annotations

from jax import Array

from jaxftc.design.types import Design
from jaxftc.observers import unit_injection
from jaxftc.plants.base import ELPlant
from jaxftc.sv import Vec

#: controller kinds understood by the closed loop
CONTROLLERS = ("pd", "noreconf", "ftc1", "ftc2")


def pd_acceleration(K0: Array, K1: Array, x1, x2, xd, xd_d, xd_dd) -> Vec:
    """``a = xd'' - K0 (x1 - xd) - K1 (x2 - xd')`` [3.21-3.22, 3.27], (m,)."""
    return Vec(xd_dd) - K0 @ (Vec(x1) - xd) - K1 @ (Vec(x2) - xd_d)


def inverse_dynamics(model: ELPlant, x1, x2, a, trig=None) -> Vec:
    """``tau = M(x1) a + C(x1, x2) x2 + D(x1) x2 + G(x1)`` [3.20], (m,). ``trig``:
    ``model.trig_sv(x1)`` when the caller has it (see :meth:`ELPlant.trig_sv`)."""
    return model.inverse_dynamics(Vec(x1), Vec(x2), Vec(a), trig)


def ftc1(model: ELPlant, K0: Array, K1: Array, x_hat, fa_hat, ref, trig=None) -> Vec:
    """Reconfigured inverse dynamics FTC1 [3.27]: inverse dynamics on the fault-corrected
    state ``x_hat`` (n,) minus the actuator-fault estimate ``fa_hat`` (m,)."""
    m = model.m
    x_hat = Vec(x_hat)
    x1, x2 = x_hat[:m], x_hat[m:]
    a = pd_acceleration(K0, K1, x1, x2, *ref)
    return inverse_dynamics(model, x1, x2, a, trig) - fa_hat  # [3.27]


def ftc2_sliding_term(d: Design, rho_c: Array, delta_c: Array, h2m, xd, xd_d) -> tuple:
    """Sliding term of FTC2 [4.5-4.6] from the sensor-fault-free ``h2 = C4^-1 w2`` only.

    ``e_h2 = h2 - (T3 xd + xd') = T3 (x1 - xd) + (x2 - xd')``, ``v = C4 e_h2``,
    ``nu_c = rho_c v / (|v| + delta_c)``. Returns ``(nu_c, v)``, each (m,).
    """
    v = d.C4 @ (Vec(h2m) - d.T3 @ Vec(xd) - xd_d)  # [4.6]
    return unit_injection(rho_c, v, delta_c), v


def ftc2(model: ELPlant, K0: Array, K1: Array, x_hat, nu_c, ref, trig=None) -> Vec:
    """FTC2 [4.5]: inverse dynamics with ``a = xd'' - K0 e - K1 e' - nu_c``."""
    m = model.m
    x_hat = Vec(x_hat)
    x1, x2 = x_hat[:m], x_hat[m:]
    a = pd_acceleration(K0, K1, x1, x2, *ref) - nu_c  # [4.5]
    return inverse_dynamics(model, x1, x2, a, trig)
