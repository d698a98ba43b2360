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
- ``rho_c >`` :func:`jaxftc.scenarios.loader.rho_c_bound` (the reaching condition of (4.6)) and, for ``ftc2``, each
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

Modules: :mod:`~jaxftc.tuning.constraints` (the maps ``u <-> physical``),
:mod:`~jaxftc.tuning.losses` (the loss and its gradients), :mod:`~jaxftc.tuning.problem`
(:class:`Problem`, :func:`make_problem`), :mod:`~jaxftc.tuning.optimise` (:func:`tune`) and
:mod:`~jaxftc.tuning.recertify` (:func:`recertify`, overlays); this package re-exports them.
"""

from __future__ import annotations

from jaxftc._tuning_names import (  # noqa: F401  (re-exported: the CLI reads them without JAX)
    DEFAULT_PARAMS,
    DEFAULT_PARAMS_FTC2,
    LOSSES,
    MODES,
    TUNABLE,
)
from jaxftc.tuning.constraints import (
    Parametrisation,
    base_values,
    canonical,
    from_physical,
    inject,
    to_physical,
)
from jaxftc.tuning.losses import (
    ISOLATION_FLOOR,
    ISOLATION_WEIGHTS,
    ISOLATION_WINDOW,
    LOSS_REDUCE,
    PREFAULT_START,
    LossData,
    LossWeights,
    component_names,
    fwd_jit,
    loss_jit,
    loss_reductions,
    rev_jit,
)
from jaxftc.tuning.optimise import (
    HELDOUT_SEED_OFFSET,
    tune,
)
from jaxftc.tuning.problem import (
    FORWARD_MAX_DIRECTIONS,
    ISOLATION_PARAMS,
    Problem,
    TuningRefused,
    choose_mode,
    compress_faults,
    default_params,
    isolation_faults,
    make_problem,
    parse_params,
    physical_gradient,
)
from jaxftc.tuning.recertify import (
    overlay_dict,
    recertify,
    write_overlay,
)

__all__ = [
    "DEFAULT_PARAMS",
    "DEFAULT_PARAMS_FTC2",
    "FORWARD_MAX_DIRECTIONS",
    "HELDOUT_SEED_OFFSET",
    "ISOLATION_FLOOR",
    "ISOLATION_PARAMS",
    "ISOLATION_WEIGHTS",
    "ISOLATION_WINDOW",
    "LOSSES",
    "LOSS_REDUCE",
    "LossData",
    "LossWeights",
    "MODES",
    "PREFAULT_START",
    "Parametrisation",
    "Problem",
    "TUNABLE",
    "TuningRefused",
    "base_values",
    "canonical",
    "choose_mode",
    "component_names",
    "compress_faults",
    "default_params",
    "from_physical",
    "fwd_jit",
    "inject",
    "isolation_faults",
    "loss_jit",
    "loss_reductions",
    "make_problem",
    "overlay_dict",
    "parse_params",
    "physical_gradient",
    "recertify",
    "rev_jit",
    "to_physical",
    "tune",
    "write_overlay",
]
