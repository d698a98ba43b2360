"""A plugin file of user laws for tests/test_controller_protocol.py (loaded with
``jaxftc.registry.load_plugin``): a PID controller, a Luenberger observer and a lagged
residual generator, each through the protocol of :mod:`jaxftc.controllers` /
:mod:`jaxftc.observers`."""

from __future__ import annotations

import jax.numpy as jnp

from jaxftc import observers
from jaxftc.controllers import Param, register
from jaxftc.sv import Mat, Vec


@register("pid_test", params={"kp": Param(1.0, "m", "positive"),
                              "kd": Param(1.0, "mm", "positive"),
                              "ki": Param(0.1, "scalar", (0.0, 1.0))},
          size=lambda m, n, p: m)
def pid(ctx, prm, z):
    """Inverse dynamics with ``a = xd'' - kp e - kd e' - ki z``, ``z' = e`` on x_hat."""
    m = ctx.m
    x = Vec(ctx.x_hat)
    q, qd = x[:m], x[m:]
    xd, xd_d, xd_dd = ctx.ref
    e, ed = q - xd, qd - xd_d
    kp = Vec(prm["kp"])
    a = Vec(xd_dd) - Vec(tuple(k * v for k, v in zip(kp, e, strict=True))) \
        - prm["kd"] @ ed - prm["ki"] * Vec(z)
    return ctx.model.inverse_dynamics(q, qd, a, ctx.trig(q)), e


def _lb_estimate(ctx, prm, xe):
    m = ctx.m
    xe = Vec(xe)
    return observers.Estimates(xe, Vec((ctx.zero,) * m),
                               Vec((ctx.zero,) * ctx.design.Ds.shape[1]))


def _lb_rhs(ctx, prm, xe, est, tau):
    """``q_e' = v_e + 2 w e``, ``v_e' = M^-1 (tau - bias) + w^2 e``, ``e = q_meas - q_e``."""
    m = ctx.m
    xe = Vec(xe)
    qe, ve = xe[:m], xe[m:]
    w = prm["omega"]
    e = Vec(ctx.x_meas[:m]) - qe
    trig = ctx.model.trig_sv(qe)
    M = Mat(ctx.model.mass_sv(qe, trig))
    acc = ctx.model.qddot(qe, ve, Vec(tau), trig, M=M)
    return Vec((*(ve + 2.0 * w * e), *(acc + w * w * e)))


def _lb_init(ctx, prm):
    return ctx.x_meas


observers.register_observer("luenberger_test", _lb_estimate, _lb_rhs,
                            params={"omega": Param(5.0, "scalar", "positive")},
                            size=lambda m, n, p: n, init=_lb_init, actuator=False)


def _lag_rhs(ctx, prm, s, tau):
    """A first-order lag of the observer's ``fa_hat``: ``s' = (fa_hat - s) / T``."""
    s = Vec(s)
    return (ctx.fa_hat - s) * (1.0 / prm["T"]), s


observers.register_residual("lag_test", _lag_rhs,
                            params={"T": Param(0.5, "scalar", "positive")},
                            size=lambda m, n, p: m,
                            init=lambda ctx, prm: jnp.zeros(ctx.m))
