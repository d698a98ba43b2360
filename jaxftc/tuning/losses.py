"""The tuning loss: its components from the running reductions of one realisation, the
isolation terms (a fault-free twin per realisation) and the jitted loss, forward- and
reverse-mode gradients."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from jaxftc._pytree import pytree_dataclass
from jaxftc.closedloop import LoopParams
from jaxftc.protocol import DECISION_WINDOW
from jaxftc.simulate import (
    Baked,
    Reductions,
    SimResult,
    signal_slices,
    simulate,
)
from jaxftc.tuning.constraints import inject, to_physical

#: the isolation decision window ``[onset + a, onset + b)`` s: the studies' (reference §6)
ISOLATION_WINDOW = DECISION_WINDOW

#: floor of the squared capture in the isolation term (relative to the fault size squared)
ISOLATION_FLOOR = 1e-12

#: signals reduced for the loss (order fixes the slices)
LOSS_REDUCE = ("e", "tau", "fa_err", "fs_err", "rfa", "rfs")

#: start of the pre-fault (false-alarm surrogate) window, s
PREFAULT_START = 1.0


@dataclasses.dataclass(frozen=True)
class LossWeights:
    """Weights of the loss terms (static: a change recompiles). Defaults: the fixed default
    loss (tracking and estimate 1, the optional terms 0)."""

    tracking: float = 1.0
    estimate: float = 1.0
    effort: float = 0.0
    residual: float = 0.0
    prefault: float = 0.0
    isolation: float = 0.0


#: the isolation-aimed loss (``--loss isolation``): only the log inverse SNR terms
ISOLATION_WEIGHTS = LossWeights(tracking=0.0, estimate=0.0, isolation=1.0)


@pytree_dataclass
class LossData:
    """Per fault channel data of the loss, (K,) each with ``K = m + p``.

    Attributes:
        scale: fault magnitude ``s_c`` (1 where none). est_mask: 1 where the estimate term
        counts. final: the fault's hold value after its ramp (residual term).
        res_mask: 1 where the residual term counts. pre_mask: 1 where the pre-fault window is
        non-empty. iso_mask: 1 where the isolation term counts (a fault whose decision window
        starts before ``t_final``); ``None`` without the isolation loss.
        iso_final: the unit of the capture (the fault's hold value, signed); ``None`` likewise.
    """

    scale: jax.Array
    est_mask: jax.Array
    final: jax.Array
    res_mask: jax.Array
    pre_mask: jax.Array
    iso_mask: jax.Array | None = None
    iso_final: jax.Array | None = None


def component_names(channels: Sequence[str], isolation: bool = False) -> tuple[str, ...]:
    """Names of the entries of the loss vector after ``total`` (``isolation``: with the
    ``capture_c``, ``level_c`` and ``isolation_c`` entries of the isolation loss)."""
    out = ("tracking", *(f"estimate_{c}" for c in channels), "effort",
           *(f"residual_{c}" for c in channels), *(f"prefault_{c}" for c in channels))
    if isolation:
        out += (*(f"capture_{c}" for c in channels), *(f"level_{c}" for c in channels),
                *(f"isolation_{c}" for c in channels))
    return out


def _index(params: LoopParams, names: tuple[str, ...]) -> np.ndarray:
    sl = signal_slices(params, LOSS_REDUCE)
    return np.concatenate([np.arange(sl[n].start, sl[n].stop) for n in names])


def _realisation_loss(res: SimResult, params: LoopParams, data: LossData,
                      w: LossWeights) -> jax.Array:
    """Loss vector ``[total, tracking, estimate_c..., effort, residual_c..., prefault_c...]``
    of one realisation from its running reductions."""
    sl = signal_slices(params, LOSS_REDUCE)
    K = data.scale.shape[0]
    err = _index(params, ("fa_err", "fs_err"))
    rf = _index(params, ("rfa", "rfs"))
    sq, sm, cnt = res.sumsq, res.sum, res.count
    n0 = jnp.maximum(cnt[0], 1.0)
    tracking = jnp.sum(sq[0, sl["e"]]) / n0
    effort = jnp.sum(sq[0, sl["tau"]]) / n0
    wins = 1 + np.arange(K)
    nc = jnp.maximum(cnt[wins], 1.0)
    s2 = data.scale * data.scale
    est = data.est_mask * sq[wins, err] / nc / s2
    f = data.final
    resid = data.res_mask * (sq[wins, rf] - 2.0 * f * sm[wins, rf] + f * f * cnt[wins]) / nc / s2
    pre = data.pre_mask * sq[1 + K, rf] / jnp.maximum(cnt[1 + K], 1.0) / s2
    total = (w.tracking * tracking + w.estimate * jnp.sum(est) + w.effort * effort
             + w.residual * jnp.sum(resid) + w.prefault * jnp.sum(pre))
    return jnp.concatenate([jnp.stack([total, tracking]), est, effort[None], resid, pre])


def _isolation_parts(res: SimResult, free: SimResult, params: LoopParams,
                     data: LossData) -> jax.Array:
    """``[capture_c..., level_c...]`` of one realisation: ``capture_c`` the mean over the
    decision window of ``r_c(faulty) - r_c(fault-free twin)`` (same noise and current) in units
    of the fault's hold value; ``level_c`` the fault-free twin's mean square of ``r_c / s_c``
    over ``[prefault_start, t_final]`` (the thresholds' fault-free runs)."""
    K = data.scale.shape[0]
    rf = _index(params, ("rfa", "rfs"))
    iw = 2 + K + np.arange(K)
    lw = 2 + 2 * K
    msk = data.iso_mask
    f_safe = jnp.where(msk > 0, data.iso_final, 1.0)
    cap = msk * (res.sum[iw, rf] - free.sum[iw, rf]) / jnp.maximum(res.count[iw], 1.0) / f_safe
    lev = msk * free.sumsq[lw, rf] / jnp.maximum(free.count[lw], 1.0) / data.scale ** 2
    return jnp.concatenate([cap, lev])


def _isolation_terms(parts: jax.Array, data: LossData) -> jax.Array:
    """``isolation_c = 0.5 log(level_c / capture_c^2)`` from the realisation means (of
    :func:`_isolation_parts`): the log of the inverse signal-to-noise ratio ``rms(fault-free
    r_c) / abs(fault response of r_c over the decision window)``, 0 where masked."""
    K = data.scale.shape[0]
    cap, lev = parts[:K], parts[K:]
    msk = data.iso_mask
    ratio = jnp.where(msk > 0, lev, 1.0) / (jnp.where(msk > 0, cap * cap, 1.0)
                                            + ISOLATION_FLOOR)
    return msk * 0.5 * jnp.log(ratio)


def _fault_free_axes(params: LoopParams) -> tuple[LoopParams, Any]:
    """``params`` with a leading pair axis on the fault onsets (the scenario's, then +1e30:
    no fault of any kind is active) and the matching ``vmap`` ``in_axes`` tree."""
    f = params.faults
    pair = dataclasses.replace(params, faults=dataclasses.replace(
        f, onset=jnp.stack([f.onset, jnp.full_like(f.onset, 1e30)])))
    axes = jax.tree_util.tree_map(lambda _: None, params)
    axes = dataclasses.replace(axes, faults=dataclasses.replace(axes.faults, onset=0))
    return pair, axes


def _loss_vector(u, params, keys, red, data, spec, pz, w, checkpoint):
    """Mean over the realisations ``keys`` of :func:`_realisation_loss` at ``u``."""
    if isinstance(params, Baked):
        params = params.rebuild([])
    p = inject(params, to_physical(u, params, pz), pz.names)
    sim = functools.partial(simulate, checkpoint=checkpoint)
    batch = jax.vmap(sim, in_axes=(None, 0, None, None))
    if data.iso_mask is None:
        res = batch(p, keys, spec, red)
        vec = jnp.mean(jax.vmap(_realisation_loss, in_axes=(0, None, None, None))(res, p, data,
                                                                                  w), axis=0)
        return vec, jnp.sum(~res.ok)
    # the isolation terms need a fault-free twin of every realisation (same key): one vmap
    # over the pair (faulty, fault-free) of fault onsets
    pair, axes = _fault_free_axes(p)
    both = jax.vmap(lambda q: batch(q, keys, spec, red), in_axes=(axes,))(pair)
    res = jax.tree_util.tree_map(lambda x: x[0], both)
    free = jax.tree_util.tree_map(lambda x: x[1], both)
    vec = jnp.mean(jax.vmap(_realisation_loss, in_axes=(0, None, None, None))(res, p, data, w),
                   axis=0)
    parts = jnp.mean(jax.vmap(_isolation_parts, in_axes=(0, 0, None, None))(res, free, p, data),
                     axis=0)
    # a function of the realisation means (not a mean of per-realisation logs)
    iso = _isolation_terms(parts, data)
    vec = jnp.concatenate([(vec[0] + w.isolation * jnp.sum(iso))[None], vec[1:], parts, iso])
    return vec, jnp.sum(~res.ok) + jnp.sum(~free.ok)


def _fwd(u, params, keys, red, data, spec, pz, w):
    flat, unravel = ravel_pytree(u)

    def f(v):
        return _loss_vector(unravel(v), params, keys, red, data, spec, pz, w, False)

    def push(t):
        (vec, bad), (dvec, _) = jax.jvp(f, (flat,), (t,))
        return (vec, bad), dvec

    (vec, bad), jac = jax.vmap(push, out_axes=(None, 0))(jnp.eye(flat.shape[0],
                                                                 dtype=flat.dtype))
    return vec, bad, unravel(jac[:, 0]), jac


def _rev(u, params, keys, red, data, spec, pz, w):
    def f(u_):
        vec, bad = _loss_vector(u_, params, keys, red, data, spec, pz, w, True)
        return vec[0], (vec, bad)

    (_, (vec, bad)), grad = jax.value_and_grad(f, has_aux=True)(u)
    return vec, bad, grad


# ``params`` is static: a :class:`~jaxftc.simulate.Baked` of the scenario's numbers, so the
# untuned ones are constants of the program (known zeros skipped; about half the operations
# and a several times shorter compilation than with every number an input)
_STATIC = ("params", "spec", "pz", "w")


loss_jit = jax.jit(_loss_vector, static_argnames=(*_STATIC, "checkpoint"))


fwd_jit = jax.jit(_fwd, static_argnames=_STATIC)


rev_jit = jax.jit(_rev, static_argnames=_STATIC)


def loss_reductions(fault_specs: list[dict], m: int, p: int, t_final: float,
                    prefault_start: float = PREFAULT_START,
                    isolation: bool = False,
                    isolation_window: tuple[float, float] = ISOLATION_WINDOW,
                    tracking_start: float = 0.0) -> Reductions:
    """Windows of the loss: 0 = ``[tracking_start, t_final]`` (tracking, effort; default the
    whole run), ``1 + c`` = channel
    ``c``'s estimate window ``[end_c + 2 s, t_final]``, ``1 + K`` = ``[prefault_start, first
    onset)``; with ``isolation``, ``2 + K + c`` = channel ``c``'s decision window
    ``[onset_c + a, onset_c + b)``, ``(a, b) = isolation_window`` (default
    :data:`ISOLATION_WINDOW` = (5, 15) s, that of ``jaxftc confusion``; empty without a
    fault), and ``2 + 2 K`` = ``[prefault_start, t_final]`` (the fault-free level)."""
    from jaxftc.metrics import channel_faults, settle_windows

    cf = channel_faults(fault_specs, m, p)
    end = t_final + 1.0
    wins = [[tracking_start, end], *settle_windows(cf, t_final)]
    first = float(np.min(cf.onset)) if np.isfinite(cf.onset).any() else end
    wins.append([prefault_start, first])
    if isolation:
        a, b = isolation_window
        for on in cf.onset:
            wins.append([on + a, on + b] if np.isfinite(on) else [end, end])
        wins.append([prefault_start, end])
    return Reductions(jnp.asarray(np.array(wins, dtype=float)), jnp.zeros((0,)), jnp.zeros((0,)))


def _hold_values(fault_specs: list[dict], m: int, p: int) -> tuple[np.ndarray, np.ndarray]:
    """Per channel the fault's value after its ramp (sum of step/ramp_hold magnitudes) and
    whether that value is constant (only additive step/ramp_hold faults on the channel)."""
    K = m + p
    final, const = np.zeros(K), np.ones(K, dtype=bool)
    from jaxftc.fault_specs import parse_all

    for f in parse_all(fault_specs, m):
        if f.channel is None:
            continue
        if f.holds:
            final[f.channel] += f.magnitude
        else:
            const[f.channel] = False
    return final, const
