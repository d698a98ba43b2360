"""A controller of one's own for the surface vessel example: backstepping with integral action.

A plugin file (``jaxftc --plugin examples/vessel/vessel_controller.py ...``, or
``JAXFTC_PLUGINS``): importing it registers the controller kind ``"backstepping"``, which a
scenario selects with ``loop.controller = "backstepping"`` and parametrises in its
``[controller]`` table. It is written for any Euler-Lagrange plant (m coordinates; the vessel
has m = 3: x, y, psi) and uses only the protocol of :mod:`jaxftc.controllers`.

The law, on the observer's estimate ``x_hat = [q; q']`` (the measurement when the loop runs
no observer) and with ``z = integral of e`` its state::

    e = q - q_d,    v_r = q_d' - lam e - ki z,    a_r = q_d'' - lam (q' - q_d') - ki e,
    s = q' - v_r,   tau = M(q) a_r + C(q, q') q' + D(q) q' + G(q) - kd s - e - fa_hat.

With ``V = e'e / 2 + s' M s / 2`` and a constant ``M`` (the vessel, the AUV), ``M s' = -kd s
- e`` gives ``V' = -lam |e|^2 - kd |s|^2 - ki e'z``: the backstepping's cross term ``-e``
cancels ``e's``; the integral action removes a constant disturbance (a current) and
``fa_hat`` (zeros without an actuator observer) accommodates an estimated actuator fault.
"""

from __future__ import annotations

from jaxftc import sv
from jaxftc.controllers import Param, register
from jaxftc.sv import Vec

PARAMS = {
    "lam": Param(1.0, "m", "positive", "position error gain (1/s)"),
    "kd": Param(50.0, "m", "positive", "composite error damping (force per m/s)"),
    "ki": Param(0.05, "m", (0.0, 2.0), "integral gain (1/s^2)"),
}


@register("backstepping", params=PARAMS, size=lambda m, n, p: m)
def backstepping(ctx, prm, z):
    """``(tau, z')`` of the law in the module docstring; ``prm``: ``lam``, ``kd``, ``ki``
    (m,) each; ``z`` (m,) the integral of the position error."""
    m = ctx.m
    x = Vec(ctx.x_hat)
    q, qd = x[:m], x[m:]
    xd, xd_d, xd_dd = ctx.ref
    lam, kd, ki = (Vec(prm[k]) for k in ("lam", "kd", "ki"))
    z = Vec(z)
    e = q - xd
    ed = qd - xd_d
    v_r = Vec(xd_d) - _mul(lam, e) - _mul(ki, z)
    a_r = Vec(xd_dd) - _mul(lam, ed) - _mul(ki, e)
    s = qd - v_r
    tau = ctx.model.inverse_dynamics(q, qd, a_r, ctx.trig(q)) - _mul(kd, s) - e - ctx.fa_hat
    return tau, e


def _mul(a: Vec, b: Vec) -> Vec:
    """Entry-wise product of two vectors of scalars."""
    return Vec(sv.mul(a, b))
