"""Gradient-based tuning of the gains through the differentiable closed loop (reference §7, issue 7).

The whole closed loop (plant + observers + controller + residual filters, RK4 at ``dt``) is
differentiated over a batch of noise/fault realisations. Nothing is stored per time step: the
loss is computed from the running reductions of :func:`jaxftc.simulate.simulate` (sums of
squares over time windows kept in the scan carry).

**Default loss** (fixed, so results compare; all weights 1), mean over realisations of

- ``tracking``: the position tracking mean square ``sum_i mean_t e_i(t)^2`` over the whole run
  ``[0, t_final]`` (signal ``e = x1 - xd``, m^2 and rad^2 summed over the coordinates);
- ``estimate``: per fault channel ``c`` (``fa1..fam``, ``fs``/``fs1..fsp``) the mean square of
  ``(f_hat_c - f_c) / s_c`` over ``[onset_c + duration_c + 2 s, t_final]`` (signals ``fa_err``,
  ``fs_err``: the *raw* estimates of (3.18)-(3.19)), ``s_c`` the channel's fault magnitude
  (:func:`jaxftc.metrics.channel_faults`); channels without a fault, or whose window starts
  after ``t_final``, contribute 0.

Optional terms (weight 0 by default, see :class:`LossWeights`): ``effort`` (``sum_i mean_t
tau_i^2`` over the run, N^2), ``residual`` (per channel the mean square of ``(r_c - f_c) / s_c``
over the estimate window, ``r`` the low-pass filtered estimate ``rfa``/``rfs`` of reference §6, ``f_c``
the fault's hold value: needs step/ramp_hold faults) and ``prefault`` (a smooth false-alarm
surrogate: per channel the mean square of ``r_c / s_c`` over ``[1 s, first onset)``). Only the
residual terms depend on ``tau_f``.

**Isolation loss** (``LossWeights(isolation=1)``, :data:`ISOLATION_WEIGHTS`, ``jaxftc tune
--loss isolation``): every realisation also runs as a fault-free twin (same key); per fault
channel ``isolation_c = 0.5 log(level_c / capture_c^2)``, ``capture_c`` the mean over the
decision window ``[onset_c + 5, onset_c + 15)`` s of ``r_c - r_c(twin)`` in units of the fault
and ``level_c`` the twin's mean square of ``r_c / s_c`` over ``[prefault_start, t_final]``: the
log of the inverse signal-to-noise ratio that ``jaxftc confusion`` needs (docs/tuning.md).

**Parameters** (any subset of :data:`TUNABLE`): ``K0, K1`` (diagonals, (m,)), ``rho1, rho2,
lambda1, delta1, delta2, tau_f``, for the ``ftc2`` controller ``rho_c, delta_c`` and, with
the ESO residual (``[loop] residual = "eso"``), its bandwidth ``omega_e`` (scalars). They
live in an unconstrained space ``u`` (a dict of arrays) and are mapped by
:func:`to_physical` so that every condition of the proofs holds *by construction* (no
penalty):

- ``K0, K1, tau_f, omega_e, lambda1 = softplus(u)`` (positive; ``L1 = Aq4 + lambda1 I`` so
  ``As2 = -lambda1 I`` is Hurwitz and ``P02 = I / (2 lambda1)`` with ``Q02 = I`` [3.10]);
- ``rho1 > |Ds1| fs_max`` [3.12] and ``rho2 >`` the bound of [3.17]
  (:func:`jaxftc.scenarios.loader.rho_bounds`): ``rho = bound + softplus(u)``;
- ``rho_c >`` :func:`rho_c_bound` (the reaching condition of (4.6)) and, for ``ftc2``, each
  ``K1_ii > lambda_max(sym T3)`` (the KYP condition ``K1 > T3``; the LMI is re-solved by
  :func:`recertify`);
- the RK4 stiffness bound of reference §3, ``k dt < 2.5`` for the boundary-layer gains
  ``k1 = rho1 lambda_max(P02) / delta1``, ``k2 = rho2 / delta2``, ``kc = rho_c / delta_c``:
  a tuned ``delta`` is
  ``delta = rho lambda_max dt / (2.5 sigmoid(v))`` (so ``k dt = 2.5 sigmoid(v) < 2.5``); with
  ``delta`` fixed, a tuned ``rho`` is ``bound + (rho_max - bound) sigmoid(u)`` with
  ``rho_max = 2.5 delta / (lambda_max dt)``, and a tuned ``lambda1`` is kept above
  ``rho1 dt / (2 * 2.5 delta1)``.

They are injected into :class:`~jaxftc.closedloop.LoopParams` with ``dataclasses.replace``
(gains, design), so nothing recompiles between optimisation steps.

**Differentiation modes** (:func:`value_and_grad`): ``"forward"`` (``jvp`` vmapped over the
``D`` basis directions of ``u``: memory independent of the horizon) and ``"reverse"``
(``jax.grad`` with ``jax.checkpoint`` around every scan block of ``hold_steps`` steps: memory
grows with the number of blocks by one carry each). ``benchmarks/tuning_cost.py`` measures
both; ``"auto"`` picks forward mode for at most 16 scalar parameters and reverse mode above
(forward mode measured 4x cheaper at 8 parameters on the 2-core CPU; ``docs/tuning.md``).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from jaxftc._pytree import pytree_dataclass
from jaxftc._tuning_names import (  # noqa: F401  (re-exported: the CLI reads them without JAX)
    DEFAULT_PARAMS,
    DEFAULT_PARAMS_FTC2,
    LOSSES,
    MODES,
    TUNABLE,
)
from jaxftc.closedloop import LoopParams
from jaxftc.simulate import (
    Baked,
    Reductions,
    SimResult,
    SimSpec,
    realisation_keys,
    signal_slices,
    simulate,
)

#: the default set of the isolation loss (the gains that shape the residuals), per controller
ISOLATION_PARAMS = {"ftc1": ("rho2", "delta2", "tau_f"), "ftc2": ("rho_c", "delta_c", "tau_f"),
                    "eso": ("omega_e", "tau_f")}
#: the scalar gains (``Gains`` fields) the tuner can move
_SCALARS = ("rho1", "rho2", "delta1", "delta2", "tau_f", "rho_c", "delta_c", "omega_e")
#: the isolation decision window ``[onset + a, onset + b)`` s (jaxftc.montecarlo, reference §6)
ISOLATION_WINDOW = (5.0, 15.0)
#: floor of the squared capture in the isolation term (relative to the fault size squared)
ISOLATION_FLOOR = 1e-12
#: RK4 accuracy bound of reference §3 on (boundary-layer gain) * dt
STIFF_MAX = 2.5
#: signals reduced for the loss (order fixes the slices)
LOSS_REDUCE = ("e", "tau", "fa_err", "fs_err", "rfa", "rfs")
#: seed offset of the held-out realisations (train: seed, held-out: seed + this)
HELDOUT_SEED_OFFSET = 1_000_003
#: start of the pre-fault (false-alarm surrogate) window, s
PREFAULT_START = 1.0
#: ``mode="auto"`` uses forward mode up to this many scalar directions, reverse mode above.
#: Measured with the untuned numbers baked in (benchmarks/tuning_cost.py, docs/tuning.md):
#: forward mode ~1.9 + 0.15 D forward passes (3.0x at D = 8, 100 s), checkpointed reverse ~13x;
#: 16 covers every tunable set of the AUV (at most 14 directions)
FORWARD_MAX_DIRECTIONS = 16


class TuningRefused(ValueError):
    """The tuned gains break a condition of the proofs; the message names it with numbers."""

    def __init__(self, message: str, report: dict | None = None):
        super().__init__(message)
        self.report = report or {}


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


@dataclasses.dataclass(frozen=True)
class Parametrisation:
    """Static description of the map ``u -> physical`` (hashable: a jit static argument).

    Attributes:
        names: the tuned parameters (subset of :data:`TUNABLE`, in that order).
        m: coordinates. k: rows of ``Aq4`` (``n - m``). dt: step (s).
        rho1_lo, rho2_lo, rho_c_lo: lower bounds (0: none declared). stiff_max: the bound on
        ``k dt``. k1_lo: lower bound of each diagonal entry of ``K1`` (scheme 2: ``lambda_max``
        of the symmetric part of ``T3``, the KYP condition ``K1 > T3``; else 0).
    """

    names: tuple[str, ...]
    m: int
    k: int
    dt: float
    rho1_lo: float
    rho2_lo: float
    stiff_max: float = STIFF_MAX
    rho_c_lo: float = 0.0
    k1_lo: float = 0.0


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


# -- parametrisation --------------------------------------------------------------------------

_sp = jax.nn.softplus
_sg = jax.nn.sigmoid


def _sp_inv(y: float) -> float:
    y = float(y)
    if not y > 0:
        raise ValueError(f"softplus inverse needs a positive value, got {y}")
    return y + math.log(-math.expm1(-y))


def _logit(p: float, what: str) -> float:
    p = float(p)
    if not 0.0 < p < 1.0:
        raise ValueError(f"{what}: the initial value is outside its admissible interval "
                         f"(fraction {p:.6g} of it, must be in (0, 1))")
    return math.log(p) - math.log1p(-p)


def base_values(params: LoopParams) -> dict[str, jax.Array]:
    """The current values of every tunable parameter in ``params`` (K0/K1: diagonals;
    ``lambda1`` from ``L1 - Aq4 = lambda1 I``)."""
    g, d = params.gains, params.design
    k = d.Aq4.shape[-1]
    return {
        "K0": jnp.diagonal(g.K0), "K1": jnp.diagonal(g.K1), "rho1": g.rho1, "rho2": g.rho2,
        "lambda1": jnp.trace(d.L1 - d.Aq4) / k, "delta1": g.delta1, "delta2": g.delta2,
        "tau_f": g.tau_f, "rho_c": g.rho_c, "delta_c": g.delta_c, "omega_e": g.omega_e,
    }


def to_physical(u: Mapping[str, jax.Array], params: LoopParams,
                pz: Parametrisation) -> dict[str, jax.Array]:
    """Map the unconstrained ``u`` to physical values (all of :data:`TUNABLE`; untuned ones
    from ``params``). Differentiable; keeps the conditions of the module docstring."""
    v = base_values(params)
    names, S, dt = pz.names, pz.stiff_max, pz.dt
    for name in ("K0", "K1", "tau_f", "omega_e"):
        if name in names:
            v[name] = (pz.k1_lo if name == "K1" else 0.0) + _sp(u[name])
    if "lambda1" in names:
        lam_lo = 0.0
        if "delta1" not in names:
            rho1_lo = pz.rho1_lo if "rho1" in names else v["rho1"]
            lam_lo = rho1_lo * dt / (2.0 * S * v["delta1"])
        v["lambda1"] = lam_lo + _sp(u["lambda1"])
    pmax = 1.0 / (2.0 * v["lambda1"])  # lambda_max(P02), P02 = I / (2 lambda1)
    if "rho1" in names:
        if "delta1" in names:
            v["rho1"] = pz.rho1_lo + _sp(u["rho1"])
        else:
            hi = S * v["delta1"] / (pmax * dt)
            v["rho1"] = pz.rho1_lo + (hi - pz.rho1_lo) * _sg(u["rho1"])
    if "delta1" in names:
        v["delta1"] = v["rho1"] * pmax * dt / (S * _sg(u["delta1"]))
    for rho, delta, lo in (("rho2", "delta2", pz.rho2_lo), ("rho_c", "delta_c", pz.rho_c_lo)):
        # rho / delta * dt < S (reference §3) and rho > lo: the same map for both pairs
        if rho in names:
            if delta in names:
                v[rho] = lo + _sp(u[rho])
            else:
                hi = S * v[delta] / dt
                v[rho] = lo + (hi - lo) * _sg(u[rho])
        if delta in names:
            v[delta] = v[rho] * dt / (S * _sg(u[delta]))
    return v


def from_physical(values: Mapping[str, Any], params: LoopParams,
                  pz: Parametrisation) -> dict[str, jax.Array]:
    """Inverse of :func:`to_physical` for the tuned names (values outside the admissible set
    raise ``ValueError`` naming the parameter and its bounds)."""
    g, d = params.gains, params.design
    k = d.Aq4.shape[-1]
    base = {"K0": np.diagonal(np.asarray(g.K0)), "K1": np.diagonal(np.asarray(g.K1)),
            "lambda1": np.trace(np.asarray(d.L1) - np.asarray(d.Aq4)) / k,
            **{n: np.asarray(getattr(g, n), dtype=float)
               for n in _SCALARS}}
    v = {**base, **{k: np.asarray(values[k], dtype=float) for k in pz.names if k in values}}
    names, S, dt = pz.names, pz.stiff_max, pz.dt
    u: dict[str, jax.Array] = {}
    for name in ("K0", "K1", "tau_f", "omega_e"):
        if name in names:
            lo = pz.k1_lo if name == "K1" else 0.0
            a = (np.atleast_1d(v[name]) if name in ("K0", "K1") else v[name]) - lo
            if np.any(a <= 0):
                raise ValueError(f"{name} must be above {lo:g} to be tuned"
                                 + (" (scheme 2: K1 > T3 for KYP)" if lo else "")
                                 + f", got {(a + lo).tolist()}")
            u[name] = jnp.asarray(np.vectorize(_sp_inv)(a) if np.ndim(a) else _sp_inv(a))
    lam = float(v["lambda1"])
    if "lambda1" in names:
        lam_lo = 0.0
        if "delta1" not in names:
            rho1_lo = pz.rho1_lo if "rho1" in names else float(v["rho1"])
            lam_lo = rho1_lo * dt / (2.0 * S * float(v["delta1"]))
        if not lam > lam_lo:
            raise ValueError(f"lambda1 = {lam:.6g} must be above {lam_lo:.6g} (RK4 bound "
                             f"rho1 / (2 lambda1 delta1) dt < {S} with delta1 fixed)")
        u["lambda1"] = jnp.asarray(_sp_inv(lam - lam_lo))
    pmax = 1.0 / (2.0 * lam)
    rho1 = float(v["rho1"])
    if "rho1" in names:
        if "delta1" in names:
            if not rho1 > pz.rho1_lo:
                raise ValueError(f"rho1 = {rho1:.6g} must be above its bound {pz.rho1_lo:.6g} "
                                 "(|Ds1| fs_max [3.12])")
            u["rho1"] = jnp.asarray(_sp_inv(rho1 - pz.rho1_lo))
        else:
            hi = S * float(v["delta1"]) / (pmax * dt)
            if not hi > pz.rho1_lo:
                raise ValueError(f"rho1 cannot be tuned with delta1 = {float(v['delta1']):.4g} "
                                 f"fixed: its RK4 ceiling {hi:.4g} is below its bound "
                                 f"{pz.rho1_lo:.4g}; tune delta1 too or widen it")
            u["rho1"] = jnp.asarray(_logit((rho1 - pz.rho1_lo) / (hi - pz.rho1_lo),
                                           f"rho1 = {rho1:.6g} in ({pz.rho1_lo:.6g}, {hi:.6g})"))
    if "delta1" in names:
        s = rho1 * pmax * dt / (S * float(v["delta1"]))
        u["delta1"] = jnp.asarray(_logit(s, f"delta1 = {float(v['delta1']):.6g} (stiffness "
                                            f"rho1 lambda_max(P02) / delta1 * dt = {S * s:.4g}"
                                            f", must be < {S})"))
    pairs = (("rho2", "delta2", pz.rho2_lo, "[3.17]"),
             ("rho_c", "delta_c", pz.rho_c_lo, "the FTC2 reaching condition, docs/tuning.md"))
    for rho, delta, lo, why in pairs:
        r = float(v[rho])
        dv = float(v[delta])
        if rho in names:
            if delta in names:
                if not r > lo:
                    raise ValueError(f"{rho} = {r:.6g} must be above its bound {lo:.6g} ({why})")
                u[rho] = jnp.asarray(_sp_inv(r - lo))
            else:
                hi = S * dv / dt
                if not hi > lo:
                    raise ValueError(f"{rho} cannot be tuned with {delta} = {dv:.4g} fixed: its "
                                     f"RK4 ceiling {hi:.4g} is below its bound {lo:.4g}; tune "
                                     f"{delta} too")
                u[rho] = jnp.asarray(_logit((r - lo) / (hi - lo),
                                            f"{rho} = {r:.6g} in ({lo:.6g}, {hi:.6g})"))
        if delta in names:
            s = r * dt / (S * dv)
            u[delta] = jnp.asarray(_logit(s, f"{delta} = {dv:.6g} (stiffness {rho} / {delta} * "
                                             f"dt = {S * s:.4g}, must be < {S})"))
    return canonical(u)


def inject(params: LoopParams, values: Mapping[str, jax.Array],
           names: Sequence[str]) -> LoopParams:
    """``params`` with the named physical values put in (``dataclasses.replace``); a tuned
    ``lambda1`` rebuilds ``L1 = Aq4 + lambda1 I`` and ``P02 = I / (2 lambda1)`` (Q02 = I)."""
    g = params.gains
    ch: dict[str, Any] = {}
    for k in ("K0", "K1"):
        if k in names:
            ch[k] = jnp.diag(values[k])
    for k in _SCALARS:
        if k in names:
            ch[k] = jnp.asarray(values[k], dtype=g.rho1.dtype)
    out = dataclasses.replace(params, gains=dataclasses.replace(g, **ch))
    if "lambda1" in names:
        d = params.design
        eye = jnp.eye(d.Aq4.shape[-1], dtype=d.Aq4.dtype)
        lam = values["lambda1"]
        out = dataclasses.replace(out, design=dataclasses.replace(
            d, L1=d.Aq4 + lam * eye, P02=eye / (2.0 * lam)))
    return out


# -- the loss ---------------------------------------------------------------------------------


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


# -- a tuning problem -------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Problem:
    """A scenario made ready for tuning (built once; every evaluation reuses its programs).

    Attributes:
        scenario: the loaded scenario dict. built: :class:`~jaxftc.scenarios.loader.Built` at
        the tuning horizon (reductions :data:`LOSS_REDUCE`, no trajectories). pz, weights,
        data, red: see their classes. channels: fault channel names. bounds: the rho bounds
        used (``rho1``, ``rho2``). notes: what the loss leaves out (e.g. a fault whose
        estimate window starts after the horizon).
    """

    scenario: dict
    built: Any
    pz: Parametrisation
    weights: LossWeights
    data: LossData
    red: Reductions
    channels: tuple[str, ...]
    bounds: dict
    notes: tuple[str, ...] = ()

    @property
    def names(self) -> tuple[str, ...]:
        return self.pz.names

    @property
    def params(self) -> LoopParams:
        return self.built.params

    @property
    def spec(self) -> SimSpec:
        return self.built.spec

    @property
    def components(self) -> tuple[str, ...]:
        return component_names(self.channels, self.data.iso_mask is not None)

    def u0(self) -> dict[str, jax.Array]:
        """The scenario's own values in the unconstrained space."""
        return from_physical(base_values(self.params), self.params, self.pz)

    def physical(self, u: Mapping[str, jax.Array]) -> dict[str, Any]:
        """Tuned physical values as plain Python (lists for K0/K1), for reports/overlays."""
        v = to_physical(u, self.params, self.pz)
        return {k: _plain(v[k]) for k in self.names}

    def all_physical(self, u: Mapping[str, jax.Array]) -> dict[str, Any]:
        v = to_physical(u, self.params, self.pz)
        return {k: _plain(v[k]) for k in TUNABLE}

    def keys(self, seed: int, batch: int) -> jax.Array:
        """Realisation keys ``fold_in(key(seed), i)``, ``i < batch``."""
        return realisation_keys(jax.random.key(seed), np.arange(batch))

    @functools.cached_property
    def baked(self) -> Baked:
        """The scenario's numbers as program constants (see ``_STATIC``)."""
        return Baked(self.params, keep_dynamic=())

    def _args(self, u, keys):
        return (canonical(u), self.baked, keys, self.red, self.data)

    def loss(self, u, keys) -> tuple[float, dict[str, float], int]:
        """``(total, components, nan_runs)`` at ``u`` over the realisations ``keys``."""
        vec, bad = loss_jit(*self._args(u, keys), spec=self.spec, pz=self.pz, w=self.weights,
                            checkpoint=False)
        return self._unpack(vec, bad)

    def value_and_grad(self, u, keys, mode: str = "forward"):
        """``(total, components, nan_runs, grad)``; ``grad`` has the structure of ``u``."""
        mode = choose_mode(mode, int(sum(np.size(v) for v in u.values())))
        if mode == "forward":
            vec, bad, grad, _ = fwd_jit(*self._args(u, keys), spec=self.spec, pz=self.pz,
                                        w=self.weights)
        elif mode == "reverse":
            vec, bad, grad = rev_jit(*self._args(u, keys), spec=self.spec, pz=self.pz,
                                     w=self.weights)
        else:
            raise ValueError(f"unknown mode {mode!r}; valid: {list(MODES)}")
        total, comps, nan_runs = self._unpack(vec, bad)
        return total, comps, nan_runs, grad

    def _unpack(self, vec, bad):
        v = np.asarray(vec)
        comps = dict(zip(self.components, (float(x) for x in v[1:]), strict=True))
        return float(v[0]), comps, int(bad)


def physical_gradient(prob: Problem, u: Mapping[str, jax.Array],
                      grad_u: Mapping[str, jax.Array]) -> dict[str, Any]:
    """The gradient w.r.t. the physical tuned values from the gradient in ``u``:
    ``dL/dphi = J^-T dL/du`` with ``J = dphi/du`` of :func:`to_physical` (square, invertible)."""
    flat, unravel = ravel_pytree(dict(u))

    def phys(v):
        ph = to_physical(unravel(v), prob.params, prob.pz)
        return ravel_pytree({k: ph[k] for k in prob.names})[0]

    J = np.asarray(jax.jacfwd(phys)(flat))
    g = np.linalg.solve(J.T, np.asarray(ravel_pytree(dict(grad_u))[0]))
    ph0 = to_physical(dict(u), prob.params, prob.pz)
    _, unr = ravel_pytree({k: ph0[k] for k in prob.names})
    return {k: _plain(v) for k, v in unr(jnp.asarray(g)).items()}


def canonical(u: Mapping[str, Any]) -> dict[str, jax.Array]:
    """``u`` as strongly typed float64 arrays in :data:`TUNABLE` order, so every evaluation
    hits the same compiled program (a weakly typed leaf would recompile)."""
    return {k: jnp.asarray(u[k], dtype=jnp.float64) for k in TUNABLE if k in u}


def choose_mode(mode: str, n_directions: int) -> str:
    """Resolve ``"auto"``: forward mode for at most :data:`FORWARD_MAX_DIRECTIONS` scalar
    parameters, checkpointed reverse mode above (its cost does not grow with their number)."""
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; valid: {list(MODES)}")
    if mode != "auto":
        return mode
    return "forward" if n_directions <= FORWARD_MAX_DIRECTIONS else "reverse"


def _plain(x) -> Any:
    a = np.asarray(x, dtype=float)
    return a.tolist() if a.ndim else float(a)


def _check_names(names: Sequence[str]) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(n.strip() for n in names if n.strip()))
    bad = [n for n in names if n not in TUNABLE]
    if bad:
        raise ValueError(f"unknown tunable parameter(s) {bad}; valid: {list(TUNABLE)}")
    if not names:
        raise ValueError(f"no parameter to tune; choose from {list(TUNABLE)}")
    return tuple(n for n in TUNABLE if n in names)


def default_params(sc: Mapping, loss: str = "default") -> tuple[str, ...]:
    """The default parameter set of a scenario: :data:`DEFAULT_PARAMS` (scheme 1),
    :data:`DEFAULT_PARAMS_FTC2` for the ``ftc2`` controller (``rho_c`` instead of ``rho2``:
    scheme 2 has no actuator observer), less what the loop does not use (``rho2`` without an
    actuator observer; only ``K0, K1`` without observers). ``loss="isolation"``: the gains that
    shape the residuals, :data:`ISOLATION_PARAMS` (``rho2, delta2, tau_f``; scheme 2:
    ``rho_c, delta_c, tau_f``; the ESO residual: ``omega_e, tau_f``)."""
    from jaxftc.scenarios.loader import section

    loop = section(sc, "loop")
    ftc2 = loop["controller"] == "ftc2"
    if loss not in LOSSES:
        raise ValueError(f"unknown loss {loss!r}; valid: {list(LOSSES)}")
    if not loop["observers"]:
        if loss == "isolation":
            raise ValueError("the isolation loss needs the observers (residuals)")
        return ("K0", "K1")
    if loss == "isolation":
        names = ISOLATION_PARAMS["eso" if loop["residual"] == "eso" else
                                 "ftc2" if ftc2 else "ftc1"]
    else:
        names = DEFAULT_PARAMS_FTC2 if ftc2 else DEFAULT_PARAMS
    if loop["actuator_observer"] == "none":
        names = tuple(n for n in names if n not in ("rho2", "delta2"))
    if not ftc2:
        names = tuple(n for n in names if n not in ("rho_c", "delta_c"))
    return names


def parse_params(text: str) -> tuple[str, ...]:
    """``"K0,K1,rho2"`` -> the checked tuple of names."""
    return _check_names(text.split(","))


def loss_reductions(fault_specs: list[dict], m: int, p: int, t_final: float,
                    prefault_start: float = PREFAULT_START,
                    isolation: bool = False,
                    isolation_window: tuple[float, float] = ISOLATION_WINDOW) -> Reductions:
    """Windows of the loss: 0 = ``[0, t_final]`` (tracking, effort), ``1 + c`` = channel
    ``c``'s estimate window ``[end_c + 2 s, t_final]``, ``1 + K`` = ``[prefault_start, first
    onset)``; with ``isolation``, ``2 + K + c`` = channel ``c``'s decision window
    ``[onset_c + a, onset_c + b)``, ``(a, b) = isolation_window`` (default
    :data:`ISOLATION_WINDOW` = (5, 15) s, that of ``jaxftc confusion``; empty without a
    fault), and ``2 + 2 K`` = ``[prefault_start, t_final]`` (the fault-free level)."""
    from jaxftc.metrics import channel_faults, settle_windows

    cf = channel_faults(fault_specs, m, p)
    end = t_final + 1.0
    wins = [[0.0, end], *settle_windows(cf, t_final)]
    first = float(np.min(cf.onset)) if np.isfinite(cf.onset).any() else end
    wins.append([prefault_start, first])
    if isolation:
        a, b = isolation_window
        for on in cf.onset:
            wins.append([on + a, on + b] if np.isfinite(on) else [end, end])
        wins.append([prefault_start, end])
    return Reductions(jnp.asarray(np.array(wins, dtype=float)), jnp.zeros((0,)), jnp.zeros((0,)))


def rho_c_bound(sc: Mapping, model, traj, d, t_final: float) -> float | None:
    """Lower bound for the FTC2 sliding gain ``rho_c`` (none is declared in the code; the
    choice of docs/tuning.md): the reaching condition of (4.6), ``rho_c > |M^-1 fa| + |Delta_f
    - Delta_f_nom|``, over the declared ``[bounds] fa_max`` box and a current mismatch box
    ``|dc0 - dc_nom| + 3 sqrt(q_w t_final)`` per component (3 sigma of the random walk over the
    horizon), maximised over 200 samples of the reference as in :func:`rho_bounds` [3.17].
    ``None`` when neither a fault bound nor a current is declared."""
    from jaxftc.scenarios.loader import rho_bounds, section

    b, cur = section(sc, "bounds"), section(sc, "current")
    m = model.m
    vec = lambda x: np.broadcast_to(np.asarray(x, dtype=float), (m,))  # noqa: E731
    mis = np.zeros(m)
    if cur["enabled"]:
        dc0 = vec(cur["dc0"])
        nom = dc0 if cur["dc_nom"] is None else vec(cur["dc_nom"])
        mis = np.abs(dc0 - nom) + 3.0 * np.sqrt(vec(cur["q_w"]) * t_final)
    if b["fa_max"] is None and not np.any(mis > 0):
        return None
    force = cur["mapping"] == "force"
    sc2 = copy.deepcopy(dict(sc))
    sc2["bounds"] = {"fs_max": None, "fa_max": b["fa_max"] if b["fa_max"] is not None else 0.0,
                     "dc_max": mis.tolist() if force else 0.0}
    out = rho_bounds(sc2, model, traj, d, t_final)["rho2"]
    return float(out if force else out + np.linalg.norm(mis))


def compress_faults(fault_specs: Sequence[Mapping], factor: float) -> list[dict]:
    """Fault specs with their times (``onset``, ``duration``, ``period``) scaled by
    ``factor``; sizes unchanged (for tuning on a shorter horizon with every fault in it)."""
    if not factor > 0:
        raise ValueError(f"compression factor must be > 0, got {factor}")
    out = []
    for f in fault_specs:
        g = dict(f)
        for k in ("onset", "duration", "period"):
            if k in g:
                g[k] = float(g[k]) * factor
        out.append(g)
    return out


def isolation_faults(channels: Sequence[str], m: int, *, start: float = 25.0,
                     pulse: float = 15.0, gap: float = 5.0) -> list[dict]:
    """One fault at a time, as in the confusion study (reference §6; sizes of
    :data:`jaxftc.montecarlo.DEFAULT_FAULTS`: steps fa1 = 1, fa2 = 2, fa3 = 0.01, fs a 10 s
    ramp to 3): each actuator fault a pulse of ``pulse`` s (kind ``intermittent`` with one
    period), the next ``gap`` s after it ends, from ``start`` s; the sensor faults last, as
    ramps that stay (a sensor ramp cannot be switched off). So every channel's decision window
    ``[onset + 5, onset + 15)`` holds its own fault only; the pre-fault window ends at
    ``start``. Horizon needed: ``start + m (pulse + gap) + 15 (p - 1) + 15`` s (100 s for the
    AUV with one ``Ds`` column)."""
    from jaxftc.montecarlo import DEFAULT_FAULTS

    out, t = [], float(start)
    period = 1e6
    for i, c in enumerate(channels):
        if i < m:
            f = dict(DEFAULT_FAULTS.get(c, {"kind": "step", "target": "actuator", "channel": i,
                                            "magnitude": 1.0}))
            f.update(kind="intermittent", onset=t, period=period, duty=pulse / period)
            t += pulse + gap
        else:
            f = dict(DEFAULT_FAULTS.get(c, {"kind": "ramp_hold", "target": "sensor",
                                            "channel": i - m, "magnitude": 3.0,
                                            "duration": 10.0}))
            f["onset"] = t
            t += 15.0
        out.append(f)
    return out


def _hold_values(fault_specs: list[dict], m: int, p: int) -> tuple[np.ndarray, np.ndarray]:
    """Per channel the fault's value after its ramp (sum of step/ramp_hold magnitudes) and
    whether that value is constant (only additive step/ramp_hold faults on the channel)."""
    K = m + p
    final, const = np.zeros(K), np.ones(K, dtype=bool)
    from jaxftc.metrics import fault_channel

    for f in fault_specs:
        c = fault_channel(f, m)
        if c is None:
            continue
        if f.get("kind", "step") in ("step", "ramp_hold"):
            final[c] += float(f.get("magnitude", 0.0))
        else:
            const[c] = False
    return final, const


def make_problem(sc: Mapping, *, params: Sequence[str] = DEFAULT_PARAMS,
                 t_final: float | None = None, weights: LossWeights | None = None,
                 prefault_start: float = PREFAULT_START,
                 isolation_window: tuple[float, float] = ISOLATION_WINDOW) -> Problem:
    """Build a tuning :class:`Problem` from a loaded scenario (faults as in the scenario, the
    same for every realisation; noise and current differ by realisation key).

    ``prefault_start``: start (s) of the window of the pre-fault (and isolation) terms;
    ``isolation_window``: ``(a, b)``, the isolation term's decision window ``[onset + a,
    onset + b)`` s (only with ``weights.isolation``). Raises
    ``ValueError`` when a parameter cannot be tuned in this scenario (e.g. ``lambda1``
    with an explicit ``L1``, ``K0`` not diagonal, an initial value outside its admissible set).
    """
    from jaxftc import scenarios
    from jaxftc.scenarios.loader import rho_bounds, section

    names = _check_names(params)
    w = LossWeights() if weights is None else weights
    sc = copy.deepcopy(dict(sc))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the scenario's own warnings are re-certified later
        built = scenarios.build(sc, reduce=LOSS_REDUCE, exceed=(), decimate=0, t_final=t_final)
    p0, spec = built.params, built.spec
    cfg = spec.loop
    m = built.m
    p = len(built.channels) - m
    k = p0.design.Aq4.shape[-1]
    if not cfg.observers and any(n in names for n in ("rho1", "rho2", "lambda1", "delta1",
                                                       "delta2", "tau_f")):
        raise ValueError("this scenario runs no observers: only K0, K1 can be tuned")
    if cfg.controller != "ftc2":
        drop = [n for n in ("rho_c", "delta_c") if n in names]
        if drop:
            raise ValueError(f"{drop} have no effect: they are the FTC2 sliding term's gains "
                             f"and this scenario's controller is {cfg.controller!r}")
    if w.isolation and not cfg.observers:
        raise ValueError("the isolation loss needs the observers (residuals)")
    if "omega_e" in names and cfg.residual != "eso":
        raise ValueError("omega_e has no effect: it is the ESO residual's bandwidth and this "
                         f"scenario's residual is {cfg.residual!r} (set loop.residual = "
                         '"eso")')
    if cfg.actuator_observer == "none":
        drop = [n for n in ("rho2", "delta2") if n in names]
        if drop:
            raise ValueError(f"{drop} have no effect: the scenario has no actuator observer "
                             f"(loop.controller = {cfg.controller!r}); tune e.g. "
                             f"--params {','.join(n for n in names if n not in drop) or 'K0,K1'}")
    for kk in ("K0", "K1"):
        if kk in names:
            K = np.asarray(getattr(p0.gains, kk))
            if not np.allclose(K, np.diag(np.diagonal(K))):
                raise ValueError(f"{kk} must be diagonal to be tuned (its diagonal is the "
                                 f"parameter), got {K.tolist()}")
    if "lambda1" in names:
        d = p0.design
        lam = float(np.trace(np.asarray(d.L1 - d.Aq4)) / k)
        ok = np.allclose(np.asarray(d.L1), np.asarray(d.Aq4) + lam * np.eye(k), atol=1e-9) and \
            np.allclose(np.asarray(d.P02), np.eye(k) / (2 * lam), atol=1e-9 / lam)
        if not ok:
            raise ValueError("lambda1 can be tuned only for L1 = Aq4 + lambda1 I with Q02 = I "
                             "(P02 = I / (2 lambda1)); this design has another L1/P02")
    tf_sc = float(section(sc, "sim")["t_final"])
    bounds = {}
    for tf in {tf_sc, spec.t_final}:
        for kk, v in rho_bounds(sc, p0.model, p0.traj, p0.design, tf).items():
            bounds[kk] = max(bounds.get(kk, 0.0), v)
    if cfg.controller == "ftc2":
        # no actuator observer: rho2's bound [3.17] is not a condition; rho_c's is
        bounds.pop("rho2", None)
        for tf in {tf_sc, spec.t_final}:
            bc = rho_c_bound(sc, p0.model, p0.traj, p0.design, tf)
            if bc is not None:
                bounds["rho_c"] = max(bounds.get("rho_c", 0.0), bc)
    k1_lo = 0.0
    if cfg.controller == "ftc2" and "K1" in names:
        # KYP (4.26)-(4.27) needs K1 > T3 (design.scheme2): keep each diagonal entry above
        # lambda_max(sym T3) by construction when the scenario's own K1 is (recertify
        # re-solves the LMI at the end)
        T3 = np.asarray(p0.design.T3)
        lo = float(np.linalg.eigvalsh(0.5 * (T3 + T3.T)).max())
        if lo > 0 and np.all(np.diagonal(np.asarray(p0.gains.K1)) > lo):
            k1_lo = lo
            bounds["K1"] = lo
    pz = Parametrisation(names=names, m=m, k=k, dt=float(spec.dt),
                         rho1_lo=float(bounds.get("rho1", 0.0)),
                         rho2_lo=float(bounds.get("rho2", 0.0)),
                         rho_c_lo=float(bounds.get("rho_c", 0.0)), k1_lo=k1_lo)
    fs = built.fault_specs
    from jaxftc.metrics import channel_faults

    cf = channel_faults(fs, m, p)
    tfin = spec.t_final
    has = np.isfinite(cf.onset) & (cf.magnitude > 0)
    est_mask = has & (cf.end + 2.0 < tfin)
    final, const = _hold_values(fs, m, p)
    res_mask = est_mask & const
    if w.residual and np.any(est_mask & ~const):
        bad = [built.channels[c] for c in np.flatnonzero(est_mask & ~const)]
        raise ValueError(f"the residual loss term needs step/ramp_hold faults; channel(s) {bad}"
                         " have other kinds: set its weight to 0")
    first = float(np.min(cf.onset)) if np.isfinite(cf.onset).any() else tfin + 1.0
    pre_mask = np.full(m + p, first > prefault_start + spec.dt) & has
    iso = bool(w.isolation)
    ia, ib = (float(x) for x in isolation_window)
    if not 0.0 <= ia < ib:
        raise ValueError(f"isolation_window must be (a, b) with 0 <= a < b, got {(ia, ib)}")
    iso_mask = has & (cf.onset + ia < tfin) & (prefault_start < tfin)
    if iso and not np.any(iso_mask):
        raise ValueError("the isolation loss has no channel: it needs a fault whose decision "
                         f"window [onset + {ia:g} s, onset + {ib:g} s) starts before t_final = "
                         f"{tfin:g} s")
    # capture is measured in units of the fault's hold value (its magnitude if not constant)
    final_iso = np.where(const & (final != 0), final, np.where(has, cf.magnitude, 1.0))
    data = LossData(
        scale=jnp.asarray(np.where(has, cf.magnitude, 1.0)),
        est_mask=jnp.asarray(est_mask.astype(float)),
        final=jnp.asarray(final),
        res_mask=jnp.asarray(res_mask.astype(float)),
        pre_mask=jnp.asarray(pre_mask.astype(float)),
        iso_mask=jnp.asarray(iso_mask.astype(float)) if iso else None,
        iso_final=jnp.asarray(final_iso) if iso else None,
    )
    red = loss_reductions(fs, m, p, tfin, prefault_start, isolation=iso,
                          isolation_window=(ia, ib))
    notes = [f"channel {built.channels[c]}: its fault ends at {cf.end[c]:g} s, so its estimate "
             f"window [{cf.end[c] + 2:g}, {tfin:g}] s is empty and its term is 0 (lengthen the "
             "horizon or compress the faults)" for c in np.flatnonzero(has & ~est_mask)
             if w.estimate or w.residual]
    if iso:
        notes += [f"channel {built.channels[c]}: no isolation term (no fault, or its decision "
                  "window starts after the horizon)"
                  for c in np.flatnonzero(~iso_mask)]
    prob = Problem(sc, built, pz, w, data, red, built.channels, bounds, tuple(notes))
    prob.u0()  # validates the initial values against the admissible sets
    return prob


# -- optimisation -----------------------------------------------------------------------------


def tune(prob: Problem, *, steps: int = 12, batch: int = 4, heldout: int | None = None,
         seed: int = 0, lr: float = 0.1, clip: float = 1.0, mode: str = "auto",
         u0: Mapping[str, jax.Array] | None = None,
         progress: Callable[[dict], None] | None = None) -> dict:
    """Minimise the loss with optax Adam (learning rate ``lr`` in the unconstrained space)
    after clipping the gradient of ``loss / loss_before`` to global norm ``clip``; steps with
    a non-finite gradient are skipped (``optax.apply_if_finite``).

    Training realisations: ``fold_in(key(seed), i)``, ``i < batch`` (fixed over the steps);
    held-out: ``fold_in(key(seed + HELDOUT_SEED_OFFSET), i)``, ``i < heldout`` (default
    ``batch``). Returns the best training iterate (lowest training loss, the final point
    included) with the path: ``{"params_before", "params_after", "loss_before", "loss_after",
    "heldout_before", "heldout_after", "components": {"train_before", "train_after",
    "heldout_before", "heldout_after"}, "history": [...], "mode", ...}``.
    """
    import optax

    if steps < 0 or batch < 1:
        raise ValueError(f"steps must be >= 0 and batch >= 1, got {steps}, {batch}")
    heldout = batch if heldout is None else heldout
    t0 = time.perf_counter()
    train_keys = prob.keys(seed, batch)
    held_keys = prob.keys(seed + HELDOUT_SEED_OFFSET, heldout)
    u = prob.u0() if u0 is None else canonical(u0)
    mode = choose_mode(mode, int(sum(np.size(v) for v in u.values())))
    u_start = u
    opt = optax.apply_if_finite(optax.chain(optax.clip_by_global_norm(clip), optax.adam(lr)),
                                max_consecutive_errors=5)
    state = opt.init(u)
    history: list[dict] = []
    scale = None
    best = None
    for k in range(steps):
        ts = time.perf_counter()
        total, comps, nan_runs, grad = prob.value_and_grad(u, train_keys, mode)
        if scale is None:
            scale = 1.0 / total if math.isfinite(total) and total > 0 else 1.0
        gflat = np.asarray(ravel_pytree(grad)[0])
        rec = {"step": k, "loss": total, "components": comps, "nan_runs": nan_runs,
               "params": prob.physical(u), "grad_norm": float(np.linalg.norm(gflat) * scale),
               "wall_s": time.perf_counter() - ts}
        history.append(rec)
        if progress is not None:
            progress(rec)
        if math.isfinite(total) and (best is None or total < best[0]):
            best = (total, u, comps)
        g = jax.tree_util.tree_map(lambda x, c=scale: x * c, grad)
        upd, state = opt.update(g, state, u)
        u = canonical(optax.apply_updates(u, upd))
    t_final_eval = time.perf_counter()
    total, comps, nan_runs = prob.loss(u, train_keys)
    history.append({"step": steps, "loss": total, "components": comps, "nan_runs": nan_runs,
                    "params": prob.physical(u), "grad_norm": None,
                    "wall_s": time.perf_counter() - t_final_eval})
    if math.isfinite(total) and (best is None or total < best[0]):
        best = (total, u, comps)
    if best is None:
        best = (total, u, comps)
    before = history[0] if steps else history[-1]
    hb, hbc, hbn = prob.loss(u_start, held_keys)
    ha, hac, han = prob.loss(best[1], held_keys)
    return {
        "scenario": prob.scenario.get("name", ""),
        "params": list(prob.names),
        "mode": mode,
        "steps": steps, "batch": batch, "heldout": heldout, "seed": seed,
        "heldout_seed": seed + HELDOUT_SEED_OFFSET, "lr": lr, "clip": clip,
        "t_final": prob.spec.t_final, "dt": prob.spec.dt,
        "weights": dataclasses.asdict(prob.weights),
        "bounds": dict(prob.bounds),
        "params_before": prob.physical(u_start),
        "params_after": prob.physical(best[1]),
        "all_params_after": prob.all_physical(best[1]),
        "u_after": {k: _plain(v) for k, v in best[1].items()},
        "loss_before": before["loss"],
        "loss_after": best[0],
        "heldout_before": hb,
        "heldout_after": ha,
        "heldout_change": (ha - hb) / hb if hb > 0 else math.nan,
        "heldout_delta": ha - hb,
        "nan_runs": {"heldout_before": hbn, "heldout_after": han},
        "components": {"train_before": before["components"], "train_after": best[2],
                       "heldout_before": hbc, "heldout_after": hac},
        "history": history,
        "best_step": next(i for i, h in enumerate(history) if h["loss"] == best[0]),
        "wall_s": time.perf_counter() - t0,
    }


# -- re-certification and overlays ------------------------------------------------------------


def overlay_dict(values: Mapping[str, Any], names: Sequence[str]) -> dict:
    """Scenario overlay (``[gains]``, ``[design] lambda1``) with the tuned values (a tuned
    ``omega_e`` also sets ``[loop] residual = "eso"``, the residual it belongs to)."""
    gains = {}
    for k in names:
        if k == "lambda1":
            continue
        v = values[k]
        gains[k] = [float(x) for x in v] if isinstance(v, list | tuple | np.ndarray) else float(v)
    out: dict = {}
    if gains:
        out["gains"] = gains
    if "lambda1" in names:
        out["design"] = {"lambda1": float(values["lambda1"])}
    if "omega_e" in names:
        out["loop"] = {"residual": "eso"}
    return out


def write_overlay(path: str | Path, values: Mapping[str, Any], names: Sequence[str],
                  header: str = "") -> Path:
    """Write :func:`overlay_dict` as TOML (``tomli_w``); ``header`` becomes ``#`` comments."""
    import tomli_w

    path = Path(path)
    text = tomli_w.dumps(overlay_dict(values, names))
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + "\n" + text
    path.write_text(text)
    return path


def _kyp_ok(dres, K0, K1) -> tuple[bool, list[str]]:
    from jaxftc import design as dz

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = dz.check_scheme2(dres, K0, K1)
    return bool(r.kyp_holds), [str(c.message) for c in caught]


def recertify(sc: Mapping, values: Mapping[str, Any], names: Sequence[str], *,
              raise_on_failure: bool = True) -> dict:
    """Re-run the design checks on the scenario with the tuned values merged in (reference §2-4).

    Checks: the design (``from_matrices``/``check_design`` via the scenario's design method,
    with the tuned ``lambda1``: ``Aq4 - L1`` Hurwitz, ``P02 > 0``, Lyapunov residual, ...),
    ``K0, K1`` positive definite, ``delta1, delta2, tau_f > 0``, ``rho1 > |Ds1| fs_max``,
    ``rho2 >`` its [3.17] bound (scenario horizon), the RK4 stiffness bounds ``k dt < 2.5``,
    for ``ftc2`` ``rho_c, delta_c > 0``, ``rho_c >`` :func:`rho_c_bound` (refuses a tuned
    ``rho_c`` below it, or a scenario's value that held it) and
    :func:`jaxftc.design.check_scheme2` (errors refuse; the KYP condition refuses only if it
    held with the scenario's own gains), and a warning-free build of the merged scenario. Returns ``{"ok", "checks": {name: {ok, value, bound, note}}, "failures"}``;
    raises :class:`TuningRefused` on a failure unless ``raise_on_failure`` is False.
    """
    from jaxftc import design as dz
    from jaxftc import scenarios
    from jaxftc.scenarios.loader import build_design, merge, rho_bounds, section

    sc2 = merge(sc, overlay_dict(values, names))
    checks: dict[str, dict] = {}

    def add(name, ok, value, bound, note=""):
        checks[name] = {"ok": bool(ok), "value": value, "bound": bound, "note": note}

    m = 3 if section(sc2, "plant")["kind"] == "auv" else 2
    try:
        dres = build_design(sc2, m)
        rep = dres.report
        for cname in rep:
            c = rep[cname]
            add(f"design.{cname}", c.ok, _finite_or_str(c.value), None, c.description)
    except (dz.DesignError, ValueError) as e:
        add("design", False, None, None, str(e))
        dres = None
    gs = section(sc2, "gains")
    K0 = np.asarray(gs["K0"], dtype=float)
    K1 = np.asarray(gs["K1"], dtype=float)
    for kname, K in (("K0", K0), ("K1", K1)):
        Km = np.diag(K) if K.ndim == 1 else (K * np.eye(m) if K.ndim == 0 else K)
        ev = float(np.linalg.eigvalsh(0.5 * (Km + Km.T)).min())
        add(f"{kname}_posdef", ev > 0, ev, 0.0, f"min eig({kname})")
    for kname in ("delta1", "delta2", "tau_f", "rho1", "rho2", "omega_e"):
        add(f"{kname}_positive", float(gs[kname]) > 0, float(gs[kname]), 0.0)
    cfg_sec = section(sc2, "loop")
    dt = float(section(sc2, "sim")["dt"])
    tf = float(section(sc2, "sim")["t_final"])
    if dres is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            b0 = scenarios.build(sc, t_final=dt * 2, decimate=0)
        model, traj = b0.params.model, b0.params.traj
        d = dres.design
        bounds = rho_bounds(sc2, model, traj, d, tf)
        observers = bool(cfg_sec["observers"])
        act = cfg_sec["actuator_observer"] != "none"
        if observers and "rho1" in bounds:
            add("rho1_bound", float(gs["rho1"]) > bounds["rho1"], float(gs["rho1"]),
                bounds["rho1"], "rho1 > |Ds1| fs_max [3.12]")
        if observers and act and "rho2" in bounds:
            add("rho2_bound", float(gs["rho2"]) > bounds["rho2"], float(gs["rho2"]),
                bounds["rho2"], "rho2 > max |M^-1 fa| + |M^-1 dc| [3.17]")
        if observers:
            pmax = float(np.linalg.eigvalsh(np.asarray(d.P02)).max())
            k1 = float(gs["rho1"]) * pmax / float(gs["delta1"])
            add("stiffness_sensor", k1 * dt < STIFF_MAX, k1 * dt, STIFF_MAX,
                "rho1 lambda_max(P02) / delta1 * dt (reference §3)")
            if act:
                k2 = float(gs["rho2"]) / float(gs["delta2"])
                add("stiffness_actuator", k2 * dt < STIFF_MAX, k2 * dt, STIFF_MAX,
                    "rho2 / delta2 * dt (reference §3)")
        if cfg_sec["controller"] == "ftc2":
            for kname in ("rho_c", "delta_c"):
                add(f"{kname}_positive", float(gs[kname]) > 0, float(gs[kname]), 0.0)
            kc = float(gs["rho_c"]) / float(gs["delta_c"])
            add("stiffness_controller", kc * dt < STIFF_MAX, kc * dt, STIFF_MAX,
                "rho_c / delta_c * dt (reference §3)")
            bc = rho_c_bound(sc2, model, traj, d, tf)
            if bc is not None:
                rc_new = float(gs["rho_c"])
                rc_own = float(section(sc, "gains")["rho_c"])
                # like KYP: refuse a tuned rho_c below it, or a value that lost it
                ok = rc_new > bc or (rc_own <= bc and "rho_c" not in names)
                add("rho_c_bound", ok, rc_new, bc,
                    "rho_c > |M^-1 fa| + |M^-1 (dc - dc_nom)| (reaching condition of (4.6), "
                    "docs/tuning.md)" + ("" if rc_own > bc else
                                         " (already failing with the scenario's own rho_c)"))
            allow = bool(section(sc2, "design")["allow_unverified_design"])
            try:
                with warnings.catch_warnings(record=True):
                    warnings.simplefilter("always")
                    dz.check_scheme2(dres, K0, K1, allow_unstable_T3=allow)
                add("scheme2", True, None, None, "-T3 Hurwitz, At Hurwitz [4.21]")
                g0 = section(sc, "gains")
                held0, _ = _kyp_ok(dres, np.asarray(g0["K0"], float), np.asarray(g0["K1"], float))
                held1, msgs = _kyp_ok(dres, K0, K1)
                add("kyp", held1 or not held0, held1, None,
                    ("KYP holds" if held1 else "; ".join(msgs))
                    + ("" if held0 else " (already failing with the scenario's own gains)"))
            except dz.DesignError as e:
                add("scheme2", False, None, None, str(e))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            scenarios.build(sc2, t_final=dt * 2, decimate=0)
            err = None
        except ValueError as e:
            err = str(e)
    # the probe build is 2 steps long: every fault lies beyond it, which is no failure
    msgs = [str(c.message) for c in caught if issubclass(c.category, UserWarning)
            and not issubclass(c.category, scenarios.FaultOutsideHorizonWarning)
            and "KYP" not in str(c.message)]
    add("build", err is None and not msgs, None, None, err or "; ".join(msgs) or
        "the merged scenario builds without warnings")
    failures = [k for k, c in checks.items() if not c["ok"]]
    out = {"ok": not failures, "checks": checks, "failures": failures}
    if failures and raise_on_failure:
        parts = []
        for k in failures:
            c = checks[k]
            parts.append(f"{k}: value {c['value']}, bound {c['bound']}"
                         + (f" ({c['note']})" if c["note"] else ""))
        raise TuningRefused("tuned gains refused by the re-certification: " + " | ".join(parts),
                            out)
    return out


def _finite_or_str(x):
    try:
        f = float(x)
    except (TypeError, ValueError):
        return str(x)
    return f if math.isfinite(f) else str(f)
