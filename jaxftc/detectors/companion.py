"""A companion filter beside the active loop's EKF (:mod:`jaxftc.detectors.active`,
``[glr] companion_q_w``, ``[glr] blend``; docs/active.md).

The filter that feeds the GLR bank may carry a disturbance random walk on a channel where the
true plant has none (the AUV's yaw, ``q_w = [1e-3, 1e-3, 1e-6]``), so that it follows an
unannounced torque such as the 0.01 N m yaw fault. That walk costs its state estimate in every
run without such a torque: the estimate's psi error over 80-100 s is about twice the walk-free
filter's. The companion is the same EKF with a lower walk on those channels
(``companion_q_w``, e.g. ``[1e-3, 1e-3, 0]``), run on the same inputs and samples (less the
accommodated sensor faults) and shifted by the same state corrections when the bank
incorporates a fault (less their part on its own walk-free channels: position, velocity and
disturbance). The law takes

    x_hat = x_c + w (x_f - x_c),   w = max_i clip((|d_i - d_c,i| - a) / (b - a), 0, 1)

(``x_c``, ``x_f``: the companion's and the filter's position and velocity estimates; ``d_i``,
``d_c,i``: the filter's and the companion's disturbance estimates on a channel ``i`` of the
companion's), and ``cancel_current`` cancels the same blend of the two disturbance estimates
there, ``d_c + w (d - d_c)``. When the weight reaches 1 at a sample the companion restarts
from the filter, mean and covariance: the disturbance the filter has followed becomes the
companion's, which its walk-free channels then hold as a constant and refine (a step such as
a yaw actuator fault, or what the bank's size of it left), and the weight falls back to 0.
So a run without a disturbance there is steered by the walk-free estimate, one whose
disturbance has just changed by more than ``a`` by the blend, towards the filter's, until
the companion restarts. The bank and its thresholds stay the filter's.

Everything is a pure function of the static configuration and arrays or tuples of scalars
(inside the loop's scan).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp
import numpy as np

from jaxftc.detectors import ekf
from jaxftc.disturbances import plant_acceleration
from jaxftc.sv import Vec, cat


def check(cfg: Any) -> None:
    """Refuse a companion the observer ``cfg`` (a
    :class:`~jaxftc.detectors.active.GLRObserverConfig`) cannot run, saying why (ValueError)."""
    m, cq = cfg.bank.m, cfg.companion_q_w
    if cfg.monitor:
        raise ValueError("companion_q_w: the watching loop's monitor has no state estimate to "
                         "blend; give it to the acting observer only")
    if cfg.q_w is None:
        raise ValueError("companion_q_w needs the filter's own q_w ([glr] q_w): the channels "
                         "the companion leaves out are those where its walk is lower")
    if len(cq) != m or not all(isinstance(v, int | float) and 0 <= v < np.inf for v in cq):
        raise ValueError(f"companion_q_w must be {m} finite numbers >= 0, got {cq}")
    if any(c > q for c, q in zip(cq, cfg.q_w, strict=True)):
        raise ValueError(f"companion_q_w {list(cq)} must not exceed the filter's q_w "
                         f"{list(cfg.q_w)} on any channel (it is the quieter filter)")
    if not channels(cfg):
        raise ValueError(f"companion_q_w {list(cq)} equals the filter's q_w: lower it on the "
                         "channels the companion should leave out (e.g. 0 on yaw)")
    bl = cfg.blend
    if not (isinstance(bl, tuple) and len(bl) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v)
                    for v in bl) and 0 <= bl[0] < bl[1]):
        raise ValueError(f"blend must be two numbers 0 <= a < b (the difference of the "
                         f"filter's and the companion's disturbance estimates where the filter's "
                         f"starts taking over, and where the companion restarts from it), got "
                         f"{bl}")


def channels(cfg: Any) -> tuple[int, ...]:
    """The channels the companion leaves out: where its walk is below the filter's."""
    return tuple(i for i, (c, q) in enumerate(zip(cfg.companion_q_w, cfg.q_w, strict=True))
                 if c < q)


def params(cfg: Any, ep: ekf.EKFParams) -> ekf.EKFParams:
    """The companion's numbers: the filter's with ``companion_q_w``."""
    return dataclasses.replace(ep, q_w=jnp.asarray(cfg.companion_q_w, ep.q_w.dtype))


def weight(cfg: Any, s, c):
    """The blend's weight in [0, 1] from the filter's estimate ``s`` and the companion's
    ``c`` (3m each: arrays or scalars): the largest over the companion's channels."""
    m, (a, b) = cfg.m, cfg.blend
    w = [jnp.clip((jnp.abs(s[2 * m + i] - c[2 * m + i]) - a) / (b - a), 0.0, 1.0)
         for i in channels(cfg)]
    return w[0] if len(w) == 1 else jnp.max(jnp.stack(w))


def restarted(cfg: Any, s, P, c, Pc) -> tuple:
    """``(c, Pc, restart, w)`` after a sample: the filter's ``(s, P)`` where the weight has
    reached 1 (``restart``), the companion's ``(c, Pc)`` elsewhere, and the weight ``w`` of
    the result (0 after a restart: the two estimates are then equal)."""
    w = weight(cfg, s, c)
    r = w >= 1.0
    return jnp.where(r, s, c), jnp.where(r, P, Pc), r, jnp.where(r, 0.0, w)


def disturbance(cfg: Any, s, c, w, dc_nom) -> list:
    """(m,) the law's disturbance deviation from the nominal ``dc_nom``: the filter's, on the
    companion's channels blended from the companion's by ``w`` (as the state,
    :func:`blended`)."""
    m, ch = cfg.m, channels(cfg)
    return [c[2 * m + i] - dc_nom[i] + w * (s[2 * m + i] - c[2 * m + i]) if i in ch
            else s[2 * m + i] - dc_nom[i] for i in range(m)]


def blended(cfg: Any, x: Vec, c: Vec, w) -> Vec:
    """(2m,) the law's state estimate: the companion's ``c[:2m]`` moved towards the filter's
    ``x`` by ``w``."""
    xc = c[:2 * cfg.m]
    return xc + (x - xc) * w


def state(cfg: Any, obs: Vec) -> Vec:
    """(3m,) the companion's mean in the observer's continuous state (its last 3m)."""
    a = 4 * cfg.m + 3 * cfg.H
    return obs[a:a + 3 * cfg.m]


def rhs(cfg: Any, ctx: Any, c: Vec, u: Vec) -> Vec:
    """(3m,) the companion's mean between the samples: the model on the input ``u`` (the
    commanded input and the accommodated actuator faults), its current held."""
    m = cfg.m
    q, qd, dc = c[:m], c[m:2 * m], c[2 * m:3 * m]
    qdd = plant_acceleration(ctx.mapping, lambda f: ctx.model.qddot(q, qd, f, ctx.trig(q)),
                             u, dc)
    return cat(qd, qdd, Vec((ctx.zero,) * m))


def sample(cfg: Any, ep: ekf.EKFParams, c, Pc, u, y, first) -> tuple:
    """``(c, Pc)`` after the previous hold's prediction with the hold's input ``u`` and the
    update with the sample ``y`` (the first sample: unchanged, as the filter's)."""
    ec = params(cfg, ep)
    pr = ekf.predict(ec, cfg.filt, c, Pc, u)
    c = jnp.where(first, c, pr["s"])
    Pc = jnp.where(first, Pc, pr["P"])
    upd = ekf.update(ec, c, Pc, y)
    return jnp.where(first, c, upd["s"]), jnp.where(first, Pc, upd["P"])


def corrected(cfg: Any, c, delta):
    """The companion shifted by the filter's correction ``delta`` (3m) of an incorporation,
    less its part on the companion's channels (their position, velocity and disturbance):
    that part is the fault's effect through the filter's gains, which differ most from the
    companion's there, and the companion's walk-free channels would keep a wrong shift for
    the rest of the run."""
    m = cfg.m
    keep = np.ones(3 * m)
    keep[[k * m + i for i in channels(cfg) for k in range(3)]] = 0.0
    return c + delta * jnp.asarray(keep, delta.dtype)
