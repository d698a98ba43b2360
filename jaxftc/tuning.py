"""Gradient-based tuning of the gains through the differentiable closed loop (SPEC 7, issue 7).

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
over the estimate window, ``r`` the low-pass filtered estimate ``rfa``/``rfs`` of SPEC 6, ``f_c``
the fault's hold value: needs step/ramp_hold faults) and ``prefault`` (a smooth false-alarm
surrogate: per channel the mean square of ``r_c / s_c`` over ``[1 s, first onset)``). Only the
residual terms depend on ``tau_f``.

**Parameters** (any subset of :data:`TUNABLE`): ``K0, K1`` (diagonals, (m,)), ``rho1, rho2,
lambda1, delta1, delta2, tau_f`` (scalars). They live in an unconstrained space ``u`` (a dict
of arrays) and are mapped by :func:`to_physical` so that every condition of the proofs holds
*by construction* (no penalty):

- ``K0, K1, tau_f, lambda1 = softplus(u)`` (positive; ``L1 = Aq4 + lambda1 I`` so
  ``As2 = -lambda1 I`` is Hurwitz and ``P02 = I / (2 lambda1)`` with ``Q02 = I`` [3.10]);
- ``rho1 > |Ds1| fs_max`` [3.12] and ``rho2 >`` the bound of [3.17]
  (:func:`jaxftc.scenarios.loader.rho_bounds`): ``rho = bound + softplus(u)``;
- the RK4 stiffness bound of SPEC 3, ``k dt < 2.5`` for the boundary-layer gains
  ``k1 = rho1 lambda_max(P02) / delta1`` and ``k2 = rho2 / delta2``: a tuned ``delta`` is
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
both; ``"auto"`` picks forward mode for at most 4 scalar parameters and reverse mode above
(the measured crossover on the 2-core CPU; see ``docs/tuning.md``).
"""

from __future__ import annotations

import copy
import dataclasses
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
from jaxftc.closedloop import LoopParams
from jaxftc.simulate import (
    Reductions,
    SimResult,
    SimSpec,
    advance,
    finalize,
    init_carry,
    realisation_keys,
    signal_slices,
    simulate,
)

#: every parameter the tuner can move, in this order
TUNABLE = ("K0", "K1", "rho1", "rho2", "lambda1", "delta1", "delta2", "tau_f")
#: the default set (issue 7)
DEFAULT_PARAMS = ("K0", "K1", "rho1", "rho2")
#: RK4 accuracy bound of SPEC 3 on (boundary-layer gain) * dt
STIFF_MAX = 2.5
#: signals reduced for the loss (order fixes the slices)
LOSS_REDUCE = ("e", "tau", "fa_err", "fs_err", "rfa", "rfs")
#: seed offset of the held-out realisations (train: seed, held-out: seed + this)
HELDOUT_SEED_OFFSET = 1_000_003
#: start of the pre-fault (false-alarm surrogate) window, s
PREFAULT_START = 1.0
MODES = ("auto", "forward", "reverse")
#: ``mode="auto"`` uses forward mode up to this many scalar directions, reverse mode above
#: (measured crossover on the 2-core CPU: benchmarks/tuning_cost.py, docs/tuning.md)
FORWARD_MAX_DIRECTIONS = 4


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


@dataclasses.dataclass(frozen=True)
class Parametrisation:
    """Static description of the map ``u -> physical`` (hashable: a jit static argument).

    Attributes:
        names: the tuned parameters (subset of :data:`TUNABLE`, in that order).
        m: coordinates. k: rows of ``Aq4`` (``n - m``). dt: step (s).
        rho1_lo, rho2_lo: lower bounds (0: none declared). stiff_max: the bound on ``k dt``.
    """

    names: tuple[str, ...]
    m: int
    k: int
    dt: float
    rho1_lo: float
    rho2_lo: float
    stiff_max: float = STIFF_MAX


@pytree_dataclass
class LossData:
    """Per fault channel data of the loss, (K,) each with ``K = m + p``.

    Attributes:
        scale: fault magnitude ``s_c`` (1 where none). est_mask: 1 where the estimate term
        counts. final: the fault's hold value after its ramp (residual term).
        res_mask: 1 where the residual term counts. pre_mask: 1 where the pre-fault window is
        non-empty.
    """

    scale: jax.Array
    est_mask: jax.Array
    final: jax.Array
    res_mask: jax.Array
    pre_mask: jax.Array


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
        "tau_f": g.tau_f,
    }


def to_physical(u: Mapping[str, jax.Array], params: LoopParams,
                pz: Parametrisation) -> dict[str, jax.Array]:
    """Map the unconstrained ``u`` to physical values (all of :data:`TUNABLE`; untuned ones
    from ``params``). Differentiable; keeps the conditions of the module docstring."""
    v = base_values(params)
    names, S, dt = pz.names, pz.stiff_max, pz.dt
    for name in ("K0", "K1", "tau_f"):
        if name in names:
            v[name] = _sp(u[name])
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
    if "rho2" in names:
        if "delta2" in names:
            v["rho2"] = pz.rho2_lo + _sp(u["rho2"])
        else:
            hi = S * v["delta2"] / dt
            v["rho2"] = pz.rho2_lo + (hi - pz.rho2_lo) * _sg(u["rho2"])
    if "delta2" in names:
        v["delta2"] = v["rho2"] * dt / (S * _sg(u["delta2"]))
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
               for n in ("rho1", "rho2", "delta1", "delta2", "tau_f")}}
    v = {**base, **{k: np.asarray(values[k], dtype=float) for k in pz.names if k in values}}
    names, S, dt = pz.names, pz.stiff_max, pz.dt
    u: dict[str, jax.Array] = {}
    for name in ("K0", "K1", "tau_f"):
        if name in names:
            a = np.atleast_1d(v[name]) if name != "tau_f" else v[name]
            if np.any(a <= 0):
                raise ValueError(f"{name} must be positive to be tuned, got {a.tolist()}")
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
    rho2 = float(v["rho2"])
    if "rho2" in names:
        if "delta2" in names:
            if not rho2 > pz.rho2_lo:
                raise ValueError(f"rho2 = {rho2:.6g} must be above its bound {pz.rho2_lo:.6g} "
                                 "([3.17])")
            u["rho2"] = jnp.asarray(_sp_inv(rho2 - pz.rho2_lo))
        else:
            hi = S * float(v["delta2"]) / dt
            if not hi > pz.rho2_lo:
                raise ValueError(f"rho2 cannot be tuned with delta2 = {float(v['delta2']):.4g} "
                                 f"fixed: its RK4 ceiling {hi:.4g} is below its bound "
                                 f"{pz.rho2_lo:.4g}; tune delta2 too")
            u["rho2"] = jnp.asarray(_logit((rho2 - pz.rho2_lo) / (hi - pz.rho2_lo),
                                           f"rho2 = {rho2:.6g} in ({pz.rho2_lo:.6g}, {hi:.6g})"))
    if "delta2" in names:
        s = rho2 * dt / (S * float(v["delta2"]))
        u["delta2"] = jnp.asarray(_logit(s, f"delta2 = {float(v['delta2']):.6g} (stiffness "
                                            f"rho2 / delta2 * dt = {S * s:.4g}, must be < {S})"))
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
    for k in ("rho1", "rho2", "delta1", "delta2", "tau_f"):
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


def component_names(channels: Sequence[str]) -> tuple[str, ...]:
    """Names of the entries of the loss vector after ``total``."""
    return ("tracking", *(f"estimate_{c}" for c in channels), "effort",
            *(f"residual_{c}" for c in channels), *(f"prefault_{c}" for c in channels))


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


def _simulate_checkpointed(params: LoopParams, key: jax.Array, spec: SimSpec,
                           red: Reductions) -> SimResult:
    """:func:`jaxftc.simulate.simulate` with ``jax.checkpoint`` around every scan block (same
    result; reverse mode then stores one carry per block, not every step's residuals)."""
    nb, rem = divmod(spec.n_steps, spec.hold_steps)
    carry = init_carry(params, key, spec, red)

    @jax.checkpoint
    def block(p, k, r, c, b):
        return advance(p, k, spec, r, c, b, 1, 0)[0]

    if nb:
        carry, _ = jax.lax.scan(lambda c, b: (block(params, key, red, c, b), None), carry,
                                jnp.arange(nb))
    if rem:
        carry, _ = advance(params, key, spec, red, carry, jnp.asarray(nb), 0, rem)
    return finalize(carry, {})


def _loss_vector(u, params, keys, red, data, spec, pz, w, checkpoint):
    """Mean over the realisations ``keys`` of :func:`_realisation_loss` at ``u``."""
    p = inject(params, to_physical(u, params, pz), pz.names)
    sim = _simulate_checkpointed if checkpoint else simulate
    res = jax.vmap(sim, in_axes=(None, 0, None, None))(p, keys, spec, red)
    vec = jax.vmap(_realisation_loss, in_axes=(0, None, None, None))(res, p, data, w)
    return jnp.mean(vec, axis=0), jnp.sum(~res.ok)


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


_STATIC = ("spec", "pz", "w")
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
        return component_names(self.channels)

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

    def _args(self, u, keys):
        return (canonical(u), self.params, keys, self.red, self.data)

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


def default_params(sc: Mapping) -> tuple[str, ...]:
    """:data:`DEFAULT_PARAMS` less what the scenario's loop does not use (``rho2`` without an
    actuator observer, e.g. scheme 2; only ``K0, K1`` without observers)."""
    from jaxftc.scenarios.loader import section

    loop = section(sc, "loop")
    if not loop["observers"]:
        return ("K0", "K1")
    if loop["actuator_observer"] == "none":
        return tuple(n for n in DEFAULT_PARAMS if n != "rho2")
    return DEFAULT_PARAMS


def parse_params(text: str) -> tuple[str, ...]:
    """``"K0,K1,rho2"`` -> the checked tuple of names."""
    return _check_names(text.split(","))


def loss_reductions(fault_specs: list[dict], m: int, p: int, t_final: float,
                    prefault_start: float = PREFAULT_START) -> Reductions:
    """Windows of the loss: 0 = ``[0, t_final]`` (tracking, effort), ``1 + c`` = channel
    ``c``'s estimate window ``[end_c + 2 s, t_final]``, ``1 + K`` = ``[prefault_start, first
    onset)``."""
    from jaxftc.metrics import channel_faults, settle_windows

    cf = channel_faults(fault_specs, m, p)
    end = t_final + 1.0
    wins = [[0.0, end], *settle_windows(cf, t_final)]
    first = float(np.min(cf.onset)) if np.isfinite(cf.onset).any() else end
    wins.append([prefault_start, first])
    return Reductions(jnp.asarray(np.array(wins, dtype=float)), jnp.zeros((0,)), jnp.zeros((0,)))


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
                 prefault_start: float = PREFAULT_START) -> Problem:
    """Build a tuning :class:`Problem` from a loaded scenario (faults as in the scenario, the
    same for every realisation; noise and current differ by realisation key).

    ``prefault_start``: start (s) of the window of the optional pre-fault term. Raises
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
    pz = Parametrisation(names=names, m=m, k=k, dt=float(spec.dt),
                         rho1_lo=float(bounds.get("rho1", 0.0)),
                         rho2_lo=float(bounds.get("rho2", 0.0)))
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
    data = LossData(
        scale=jnp.asarray(np.where(has, cf.magnitude, 1.0)),
        est_mask=jnp.asarray(est_mask.astype(float)),
        final=jnp.asarray(final),
        res_mask=jnp.asarray(res_mask.astype(float)),
        pre_mask=jnp.asarray(pre_mask.astype(float)),
    )
    red = loss_reductions(fs, m, p, tfin, prefault_start)
    notes = [f"channel {built.channels[c]}: its fault ends at {cf.end[c]:g} s, so its estimate "
             f"window [{cf.end[c] + 2:g}, {tfin:g}] s is empty and its term is 0 (lengthen the "
             "horizon or compress the faults)" for c in np.flatnonzero(has & ~est_mask)]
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
        "heldout_change": (ha - hb) / hb if hb else math.nan,
        "nan_runs": {"heldout_before": hbn, "heldout_after": han},
        "components": {"train_before": before["components"], "train_after": best[2],
                       "heldout_before": hbc, "heldout_after": hac},
        "history": history,
        "best_step": next(i for i, h in enumerate(history) if h["loss"] == best[0]),
        "wall_s": time.perf_counter() - t0,
    }


# -- re-certification and overlays ------------------------------------------------------------


def overlay_dict(values: Mapping[str, Any], names: Sequence[str]) -> dict:
    """Scenario overlay (``[gains]``, ``[design] lambda1``) with the tuned values."""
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
    """Re-run the design checks on the scenario with the tuned values merged in (SPEC 2-4).

    Checks: the design (``from_matrices``/``check_design`` via the scenario's design method,
    with the tuned ``lambda1``: ``Aq4 - L1`` Hurwitz, ``P02 > 0``, Lyapunov residual, ...),
    ``K0, K1`` positive definite, ``delta1, delta2, tau_f > 0``, ``rho1 > |Ds1| fs_max``,
    ``rho2 >`` its [3.17] bound (scenario horizon), the RK4 stiffness bounds ``k dt < 2.5``,
    for ``ftc2`` :func:`jaxftc.design.check_scheme2` (errors refuse; the KYP condition refuses
    only if it held with the scenario's own gains), and a warning-free build of the merged
    scenario. Returns ``{"ok", "checks": {name: {ok, value, bound, note}}, "failures"}``;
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
    for kname in ("delta1", "delta2", "tau_f", "rho1", "rho2"):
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
                "rho1 lambda_max(P02) / delta1 * dt (SPEC 3)")
            if act:
                k2 = float(gs["rho2"]) / float(gs["delta2"])
                add("stiffness_actuator", k2 * dt < STIFF_MAX, k2 * dt, STIFF_MAX,
                    "rho2 / delta2 * dt (SPEC 3)")
        if cfg_sec["controller"] == "ftc2":
            kc = float(gs["rho_c"]) / float(gs["delta_c"])
            add("stiffness_controller", kc * dt < STIFF_MAX, kc * dt, STIFF_MAX,
                "rho_c / delta_c * dt (SPEC 3)")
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
    msgs = [str(c.message) for c in caught if issubclass(c.category, UserWarning)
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
