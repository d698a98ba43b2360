"""Measurement noise and ocean current as data [thesis 1.18-1.20, reference §1.2].

- Band-limited white noise as Simulink makes it: a zero-order-held Gaussian sequence of
  variance ``PSD / Ts`` (sample time ``Ts``), per output channel.
- Ocean current: an earth-frame force ``dc`` driven as a random walk ``dc' = w_d``, simulated
  with increments ``N(0, q_w dt)`` per step; it enters the plant as ``Delta_f = M(q)^-1 dc``
  (``mapping = "force"``, the default) or as an acceleration ``Delta_f = dc``.

Random draws: one ``jax.random`` key per realisation; the noise sample ``j`` (held over
``[j Ts, (j+1) Ts)``) uses ``fold_in(fold_in(key, 0), j)`` and the current increments of block
``b`` use ``fold_in(fold_in(key, 1), b)``, so a realisation does not depend on batching.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from jaxftc._pytree import pytree_dataclass, static_field

NOISE_STREAM = 0
CURRENT_STREAM = 1
MAPPINGS = ("force", "acceleration")


@pytree_dataclass
class Noise:
    """Zero-order-held Gaussian measurement noise.

    Attributes:
        sigma: (n,) standard deviation per output, ``sqrt(PSD / Ts)`` (units of the output).
    """

    sigma: Array


@pytree_dataclass
class Current:
    """Ocean-current random walk.

    Attributes:
        dc0: (m,) initial current force (N, N m in the earth frame).
        q_w: (m,) random-walk intensity: increments ``N(0, q_w dt)``.
        dc_nom: (m,) nominal current known to the observers/controllers (``Delta_f_nominal``).
        mapping: ``"force"`` (``Delta_f = M^-1 dc``) or ``"acceleration"`` (static).
    """

    dc0: Array
    q_w: Array
    dc_nom: Array
    mapping: str = static_field(default="force")


def noise_sample(sigma: Array, key: Array, j: Array, draw_dtype=None) -> Array:
    """Noise vector (n,) of hold interval ``j`` for the realisation key ``key``; the normals
    are drawn in ``draw_dtype`` (None: ``sigma``'s precision) and scaled in ``sigma``'s."""
    k = jax.random.fold_in(jax.random.fold_in(key, NOISE_STREAM), j)
    if draw_dtype is None:
        return sigma * jax.random.normal(k, sigma.shape, dtype=sigma.dtype)
    return sigma * jax.random.normal(k, sigma.shape, dtype=draw_dtype).astype(sigma.dtype)


def current_increments(q_w: Array, dt: float, key: Array, b: Array, steps: int,
                       draw_dtype=None) -> Array:
    """Random-walk increments (steps, m) of block ``b``: ``N(0, q_w dt)`` each (normals drawn
    in ``draw_dtype``, None: ``q_w``'s precision)."""
    k = jax.random.fold_in(jax.random.fold_in(key, CURRENT_STREAM), b)
    xi = jax.random.normal(k, (steps, q_w.shape[0]), dtype=draw_dtype or q_w.dtype)
    xi = xi.astype(q_w.dtype)
    return xi * jnp.sqrt(q_w * dt)[None, :]


def check_mapping(mapping: str) -> str:
    """``mapping`` if it is one of :data:`MAPPINGS`, else a ValueError naming the valid ones."""
    if mapping not in MAPPINGS:
        raise ValueError(f"unknown current mapping {mapping!r}; valid: {list(MAPPINGS)}")
    return mapping


# The current mapping, in one place [1.25]: the current ``dc`` enters the velocity equation as
# ``Delta_f = M(q)^-1 dc`` ("force", an earth-frame force) or ``Delta_f = dc`` ("acceleration").
# Each function takes arrays or small vectors (:class:`jaxftc.sv.Vec`) alike.
def delta_f(mapping: str, dc, Minv_apply):
    """``Delta_f`` (m,) [1.25] from the current ``dc`` (m,): ``Minv_apply(dc)`` (``= M^-1 dc``)
    under "force", ``dc`` under "acceleration" (the observers' ``Delta_f_nominal`` from
    ``dc_nom``, [3.19] and [4.37-4.39])."""
    return Minv_apply(dc) if check_mapping(mapping) == "force" else dc


def plant_acceleration(mapping: str, qddot, tau, dc):
    """``q''`` (m,) under the input ``tau`` and the current ``dc`` (m,) [1.25]:
    ``qddot(tau + dc)`` under "force" (``M^-1 (tau + dc - C q' - D q' - G)``),
    ``qddot(tau) + dc`` under "acceleration"; ``qddot(force) = M^-1 (force - C q' - D q' - G)``
    is the plant's :meth:`~jaxftc.plants.ELPlant.qddot` at the state."""
    if check_mapping(mapping) == "force":
        return qddot(tau + dc)
    return qddot(tau) + dc


def current_force(mapping: str, dc, M_apply):
    """The generalised force (m,) equivalent to the current: ``dc`` under "force",
    ``M_apply(dc)`` (``= M dc``) under "acceleration" (what an input must add to cancel it)."""
    return dc if check_mapping(mapping) == "force" else M_apply(dc)


def disturbance_acceleration(mapping: str, Minv_apply, dc: Array) -> Array:
    """``Delta_f`` (m,) from the current ``dc`` under ``mapping`` (``Minv_apply(v) = M^-1 v``);
    :func:`delta_f` with the arguments in this order."""
    return delta_f(mapping, dc, Minv_apply)
