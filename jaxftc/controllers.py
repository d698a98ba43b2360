"""Controllers of chapters 3 and 4 (reference §3, 4) and the controller protocol; pure
functions of one realisation.

Vectors may be arrays, tuples of scalars or :class:`jaxftc.sv.Vec` (the closed loop's fast
form, with operators); results are ``Vec`` (``jaxftc.sv.arr`` stacks them).

A controller (:class:`Controller`) is a pure law ``law(ctx, params, state) -> (tau, dstate)``
(``ctx``: :class:`jaxftc.observers.Context`), a parameter declaration and optionally a state;
the built-ins ``pd``, ``noreconf``, ``ftc1``, ``ftc2`` are registered through it like a
user's (``@register(name, params=...)``; docs/controllers.md).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from jax import Array

from jaxftc.design.types import Design
from jaxftc.disturbances import delta_f
from jaxftc.observers import (
    Context,
    Param,
    _size,
    actuator_fault_estimate,
    declare,
    unit_injection,
)
from jaxftc.plants.base import ELPlant
from jaxftc.registry import CONTROLLERS, _current_origin
from jaxftc.sv import Mat, Vec

__all__ = ["BUILTINS", "Context", "Controller", "NEEDS", "Param", "declare", "ftc1", "ftc2",
           "ftc2_sliding_term", "inverse_dynamics", "pd_acceleration", "register"]

#: the thesis' controllers (registered below through the protocol)
BUILTINS = ("pd", "noreconf", "ftc1", "ftc2")
#: what a law may need of the loop: ``"observers"`` (the sensor SMO's ``x_hat``, ``h2m``),
#: ``"actuator"`` (an actuator-fault estimate ``fa_hat``)
NEEDS = ("observers", "actuator")


@dataclasses.dataclass(frozen=True)
class Controller:
    """A controller: ``law(ctx, params, state) -> (tau, dstate)`` or ``(tau, dstate,
    {"fa_hat": ...})`` (a law that estimates the actuator fault itself, FTC2 [4.37-4.39]).

    Attributes:
        name: its kind (``loop.controller``).
        law: the pure function. ``ctx``: :class:`~jaxftc.observers.Context`; ``params``: a
            dict ``{name: array}`` of the declared parameters (the scenario's ``[controller]``
            table, ``LoopParams.user["controller"]``); ``state``: its state (m-dependent
            length ``size``; ``()`` without one). ``tau`` (m,) before the saturation.
        params: the declaration, ``{name: Param}`` (:class:`~jaxftc.observers.Param`).
        size: the state's length, an int or ``(m, n, p) -> int``.
        init: ``(ctx, params) -> (size,)`` array, the state at ``t = 0`` (ctx with arrays:
            ``x_meas``, ``ref``; default zeros).
        needs: a subset of :data:`NEEDS`, checked before anything is compiled.
    """

    name: str
    law: Callable
    params: tuple = ()
    size: object = 0
    init: Callable | None = None
    needs: tuple[str, ...] = ()

    __jaxftc_protocol__ = "controller"

    def __post_init__(self):
        object.__setattr__(self, "params", declare(self.params))
        bad = [n for n in self.needs if n not in NEEDS]
        if bad:
            raise ValueError(f"controller {self.name!r}: unknown needs {bad}; valid: "
                             f"{list(NEEDS)}")
        object.__setattr__(self, "needs", tuple(self.needs))

    def state_size(self, m: int, n: int, p: int) -> int:
        return _size(self.size, m, n, p)


def register(name: str, *, params=(), size=0, init: Callable | None = None,
             needs: tuple[str, ...] = ()):
    """Decorator: register the law ``law(ctx, params, state)`` as controller ``name``
    (:data:`jaxftc.registry.CONTROLLERS`); returns the :class:`Controller`."""

    def deco(law: Callable) -> Controller:
        c = Controller(name, law, params, size, init, needs)
        CONTROLLERS.register(name, c, origin=_current_origin(law))
        return c

    return deco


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


# -- the thesis' laws through the protocol ---------------------------------------------------
def _pd_law(ctx: Context, prm, state):
    """Inverse dynamics PD on the raw measurement [3.20-3.22]."""
    g, model, m, x_meas = ctx.gains, ctx.model, ctx.m, ctx.x_meas
    a = pd_acceleration(g.K0, g.K1, x_meas[:m], x_meas[m:], *ctx.ref)  # [3.21]
    return inverse_dynamics(model, x_meas[:m], x_meas[m:], a, ctx.trig(x_meas[:m])), ()  # [3.20]


def _ftc1_law(ctx: Context, prm, state):
    g, m = ctx.gains, ctx.m
    return ftc1(ctx.model, g.K0, g.K1, ctx.x_hat, ctx.fa_hat, ctx.ref,
                ctx.trig(ctx.x_hat[:m])), ()  # [3.27]


def _ftc2_law(ctx: Context, prm, state):
    g, d, model, m, x_hat = ctx.gains, ctx.design, ctx.model, ctx.m, ctx.x_hat
    xd, xd_d, _ = ctx.ref
    trig_c = ctx.trig(x_hat[:m])
    nu_c, _ = ftc2_sliding_term(d, g.rho_c, g.delta_c, ctx.h2m, xd, xd_d)  # [4.6]
    tau = ftc2(model, g.K0, g.K1, x_hat, nu_c, ctx.ref, trig_c)  # [4.5]
    M_c = Mat(model.mass_sv(x_hat[:m], trig_c))
    df_nom = delta_f(ctx.mapping, ctx.dc_nom, M_c.solve)
    return tau, (), {"fa_hat": actuator_fault_estimate(M_c, nu_c, df_nom)}  # [4.37-4.39]


register("pd")(_pd_law)
register("noreconf")(_pd_law)  # the same law, the observers running alongside
register("ftc1", needs=("observers", "actuator"))(_ftc1_law)
register("ftc2", needs=("observers",))(_ftc2_law)
