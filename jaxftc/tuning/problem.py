"""A tuning :class:`Problem`: the scenario built once at the tuning horizon, the parameter
set, the loss data and windows; its loss and gradient."""

from __future__ import annotations

import copy
import dataclasses
import functools
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from jaxftc._tuning_names import (
    DEFAULT_PARAMS,
    DEFAULT_PARAMS_FTC2,
    LOSSES,
    MODES,
    TUNABLE,
    USER_TABLES,
    is_user,
)
from jaxftc.scenarios.built import OnBuilt
from jaxftc.sharding import batch_sharding
from jaxftc.simulate import (
    Baked,
    Reductions,
    realisation_keys,
)
from jaxftc.tuning.constraints import (
    Parametrisation,
    _plain,
    base_values,
    canonical,
    from_physical,
    to_physical,
)
from jaxftc.tuning.losses import (
    ISOLATION_WINDOW,
    LOSS_REDUCE,
    PREFAULT_START,
    LossData,
    LossWeights,
    _hold_values,
    component_names,
    fwd_jit,
    loss_jit,
    loss_reductions,
    rev_jit,
)

#: the default set of the isolation loss (the gains that shape the residuals), per controller
ISOLATION_PARAMS = {"ftc1": ("rho2", "delta2", "tau_f"), "ftc2": ("rho_c", "delta_c", "tau_f"),
                    "eso": ("omega_e", "tau_f")}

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
class Problem(OnBuilt):
    """A scenario made ready for tuning (built once; every evaluation reuses its programs).

    Attributes:
        built: the :class:`~jaxftc.scenarios.BuiltScenario` at the tuning horizon (reductions
        :data:`LOSS_REDUCE`, no trajectories); ``scenario``, ``channels`` (fault channel
        names), ``params`` and ``spec`` are read from it. pz, weights, data, red: see their
        classes. bounds: the rho bounds used (``rho1``, ``rho2``). notes: what the loss leaves
        out (e.g. a fault whose estimate window starts after the horizon).
    """

    built: Any
    pz: Parametrisation
    weights: LossWeights
    data: LossData
    red: Reductions
    bounds: dict
    notes: tuple[str, ...] = ()

    @property
    def scenario(self) -> dict:
        """The loaded scenario dict (``built.scenario``)."""
        return self.built.scenario

    @property
    def channels(self) -> tuple[str, ...]:
        """Fault channel names (``built.channels``)."""
        return self.built.channels

    @property
    def names(self) -> tuple[str, ...]:
        return self.pz.names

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
        return {k: _plain(v[k]) for k in (*TUNABLE, *(n for n, _ in self.pz.user))}

    def keys(self, seed: int, batch: int) -> jax.Array:
        """Realisation keys ``fold_in(key(seed), i)``, ``i < batch``, sharded over the devices
        when ``batch`` divides by their number (the loss's realisations then run in parallel,
        one share per device; :mod:`jaxftc.sharding`)."""
        keys = realisation_keys(jax.random.key(seed), np.arange(batch))
        sh = batch_sharding()
        if sh is not None and batch % sh.mesh.size == 0:
            keys = jax.device_put(keys, sh)
        return keys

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


def choose_mode(mode: str, n_directions: int) -> str:
    """Resolve ``"auto"``: forward mode for at most :data:`FORWARD_MAX_DIRECTIONS` scalar
    parameters, checkpointed reverse mode above (its cost does not grow with their number)."""
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; valid: {list(MODES)}")
    if mode != "auto":
        return mode
    return "forward" if n_directions <= FORWARD_MAX_DIRECTIONS else "reverse"


def _check_names(names: Sequence[str]) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(n.strip() for n in names if n.strip()))
    bad = [n for n in names if n not in TUNABLE and not is_user(n)]
    if bad:
        raise ValueError(f"unknown tunable parameter(s) {bad}; valid: {list(TUNABLE)} and the "
                         "declared parameters of the loop's controller, observer or residual "
                         f"as TABLE.NAME, TABLE one of {list(USER_TABLES)} (e.g. controller.kp)")
    if not names:
        raise ValueError(f"no parameter to tune; choose from {list(TUNABLE)}")
    return tuple(n for n in TUNABLE if n in names) + tuple(n for n in names if is_user(n))


def user_declarations(built, names: Sequence[str]) -> tuple:
    """``((name, Param), ...)`` of the tuned declared parameters (``controller.kp``, ...) of
    the built loop; ``ValueError`` for a name its part does not declare or an ``mm`` matrix
    that is not diagonal (its diagonal is the tuned parameter)."""
    cfg = built.spec.loop
    parts = {"controller": cfg.law, "observer": cfg.observer, "residual": cfg.residual_gen}
    out = []
    for n in names:
        if not is_user(n):
            continue
        where, k = n.split(".", 1)
        part = parts[where]
        decl = dict(part.params)
        if k not in decl:
            raise ValueError(f"{n}: the {where} {part.name!r} declares no parameter {k!r}; "
                             f"it declares {[f'{where}.{x}' for x in decl] or 'none'}")
        if decl[k].shape == "mm":
            K = np.asarray(built.params.user[where][k])
            if not np.allclose(K, np.diag(np.diagonal(K))):
                raise ValueError(f"{n} must be diagonal to be tuned (its diagonal is the "
                                 f"parameter), got {K.tolist()}")
        out.append((n, decl[k]))
    return tuple(out)


def default_params(sc: Mapping, loss: str = "default") -> tuple[str, ...]:
    """The default parameter set of a scenario: :data:`DEFAULT_PARAMS` (scheme 1),
    :data:`DEFAULT_PARAMS_FTC2` for the ``ftc2`` controller (``rho_c`` instead of ``rho2``:
    scheme 2 has no actuator observer), less what the loop does not use (``rho2`` without an
    actuator observer; only ``K0, K1`` without observers). ``loss="isolation"``: the gains that
    shape the residuals, :data:`ISOLATION_PARAMS` (``rho2, delta2, tau_f``; scheme 2:
    ``rho_c, delta_c, tau_f``; the ESO residual: ``omega_e, tau_f``)."""
    from jaxftc.scenarios.schema import section

    loop = section(sc, "loop")
    ftc2 = loop["controller"] == "ftc2"
    if loss not in LOSSES:
        raise ValueError(f"unknown loss {loss!r}; valid: {list(LOSSES)}")
    from jaxftc.controllers import BUILTINS
    from jaxftc.registry import CONTROLLERS

    if loss == "default" and loop["controller"] not in BUILTINS:
        # a user's controller: its declared parameters (the thesis' K0, K1 are not its own)
        own = tuple(f"controller.{k}" for k, _ in
                    CONTROLLERS.get(loop["controller"], key="loop.controller").params)
        if own:
            return own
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
    :data:`jaxftc.studies.DEFAULT_FAULTS`: steps fa1 = 1, fa2 = 2, fa3 = 0.01, fs a 10 s
    ramp to 3): each actuator fault a pulse of ``pulse`` s (kind ``intermittent`` with one
    period), the next ``gap`` s after it ends, from ``start`` s; the sensor faults last, as
    ramps that stay (a sensor ramp cannot be switched off). So every channel's decision window
    ``[onset + 5, onset + 15)`` holds its own fault only; the pre-fault window ends at
    ``start``. Horizon needed: ``start + m (pulse + gap) + 15 (p - 1) + 15`` s (100 s for the
    AUV with one ``Ds`` column)."""
    from jaxftc.studies import DEFAULT_FAULTS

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


def make_problem(sc: Mapping | Any, *, params: Sequence[str] = DEFAULT_PARAMS,
                 t_final: float | None = None, weights: LossWeights | None = None,
                 prefault_start: float = PREFAULT_START,
                 isolation_window: tuple[float, float] = ISOLATION_WINDOW,
                 tracking_start: float = 0.0) -> Problem:
    """Build a tuning :class:`Problem` from a loaded scenario (faults as in the scenario, the
    same for every realisation; noise and current differ by realisation key).

    ``sc``: a scenario dict, or a :class:`~jaxftc.scenarios.BuiltScenario` whose plant, model
    and design are kept (:func:`~jaxftc.scenarios.loader.rebuild`; the bounds of the
    constraint maps are then its model's); ``t_final`` defaults to its own horizon.

    ``prefault_start``: start (s) of the window of the pre-fault (and isolation) terms;
    ``isolation_window``: ``(a, b)``, the isolation term's decision window ``[onset + a,
    onset + b)`` s (only with ``weights.isolation``); ``tracking_start``: start (s) of the
    window of the tracking and effort terms (default 0: the whole run; e.g. the last 20 % a
    laws study measures, once the estimators have converged). Raises
    ``ValueError`` when a parameter cannot be tuned in this scenario (e.g. ``lambda1``
    with an explicit ``L1``, ``K0`` not diagonal, an initial value outside its admissible set).
    """
    from jaxftc.scenarios.built import BuiltScenario
    from jaxftc.scenarios.loader import rebuild, rho_bounds, rho_c_bound
    from jaxftc.scenarios.schema import section

    names = _check_names(params)
    w = LossWeights() if weights is None else weights
    src = sc
    if isinstance(sc, BuiltScenario):
        sc = sc.scenario
        t_final = src.spec.t_final if t_final is None else t_final
    sc = copy.deepcopy(dict(sc))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the scenario's own warnings are re-certified later
        built = rebuild(src, scenario=sc, reduce=LOSS_REDUCE, exceed=(), decimate=0,
                        t_final=t_final)
    p0, spec = built.params, built.spec
    cfg = spec.loop
    m, p = built.m, built.p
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
                         rho_c_lo=float(bounds.get("rho_c", 0.0)), k1_lo=k1_lo,
                         user=user_declarations(built, names))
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
    if not (np.isfinite(tracking_start) and 0.0 <= tracking_start < tfin):
        raise ValueError(f"tracking_start must be in [0, t_final = {tfin:g}) s, got "
                         f"{tracking_start:g}: the tracking window [tracking_start, t_final] "
                         "would be empty; start it earlier or lengthen the horizon")
    red = loss_reductions(fs, m, p, tfin, prefault_start, isolation=iso,
                          isolation_window=(ia, ib), tracking_start=float(tracking_start))
    notes = [f"channel {built.channels[c]}: its fault ends at {cf.end[c]:g} s, so its estimate "
             f"window [{cf.end[c] + 2:g}, {tfin:g}] s is empty and its term is 0 (lengthen the "
             "horizon or compress the faults)" for c in np.flatnonzero(has & ~est_mask)
             if w.estimate or w.residual]
    if iso:
        notes += [f"channel {built.channels[c]}: no isolation term (no fault, or its decision "
                  "window starts after the horizon)"
                  for c in np.flatnonzero(~iso_mask)]
    prob = Problem(built, pz, w, data, red, bounds, tuple(notes))
    prob.u0()  # validates the initial values against the admissible sets
    return prob
