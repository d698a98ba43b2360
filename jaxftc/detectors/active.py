"""The EKF + GLR bank as an observer of the one scan driver (the sampled part of the
observer protocol, :class:`jaxftc.observers.Observer`), for the active FTC loop: the
inverse-dynamics law FTC1 [3.27] on the filter's state estimate and on the faults the bank
has confirmed, isolated and sized (``loop.actuator_observer = "glr"``, scenario
``thesis-ch3-noise-active``; ``docs/active.md``).

The observer's continuous state (``LoopState.obs``, integrated by RK4 with the loop) is::

    [s (3m), U (m), base (H), nu (H), theta (H)]

``s = [q; q'; dc]`` the filter's estimate predicted between the samples by the model under the
commanded input and the accommodated actuator faults, ``s' = f_ekf(s, tau + fa_acc(t))``;
``U`` the integral of the commanded input ``tau`` over the hold (``U' = tau``: RK4 integrates
it with the weights of the RK4 stages, the input as the plant integrates it); ``base``, ``nu``,
``theta`` the accommodated faults ``f_h(t) = base_h + nu_h l(t - theta_h)``
(:mod:`jaxftc.detectors.accommodation`), zero derivative. Its discrete
state (``LoopState.held``) is ``(s+, P, bank, K, streak, candidate)``: the posterior and its
covariance, the GLR bank, the last gain, the confirmation streak.

At each sample ``t_b = b Ts`` (:attr:`~jaxftc.observers.Observer.sample`), exactly the steps
of the watching loop :func:`jaxftc.detectors.run.simulate_one` (the same observer as the
loop's monitor, :attr:`jaxftc.closedloop.LoopConfig.monitor`, configuration ``monitor=True``:
its continuous state ``U`` only, the accommodated faults in its discrete state):

1. (``b >= 1``) predict from the previous posterior over the hold with its mean input
   ``u = U / Ts + fa_acc(t_b - Ts/2)`` (:func:`jaxftc.detectors.ekf.predict`) and the bank's
   time step (:func:`jaxftc.detectors.glr.time_step`);
2. (``b >= 1``) update with ``y_b - Ds fs_acc(t_b)`` (:func:`jaxftc.detectors.ekf.update`);
   the bank's measurement step; the confirmation and incorporation
   (:func:`jaxftc.detectors.accommodation.accommodate`);
3. the continuous prediction restarts from the posterior, ``U = 0``.

Estimates: ``x_hat = s[:2m]``, ``fa_hat = fa_acc(t) = sum f_h(t) b_h`` over the confirmed
actuator hypotheses, ``fs_hat`` the confirmed sensor faults per ``Ds`` column.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxftc import sv
from jaxftc.detectors import accommodation, companion, ekf, glr
from jaxftc.detectors.settings import DEFAULTS, NO_CURRENT, bank_config, hypotheses_from_faults
from jaxftc.disturbances import plant_acceleration
from jaxftc.errors import ScenarioError
from jaxftc.observers import Estimates, Observer, register_observer
from jaxftc.sv import Vec, cat

#: the statistics a confirmation may compare (unknown size ``glr``, known size ``llr``)
STATS = ("glr", "llr")
#: per-hold outputs of the observer's sample (``SimResult.samples``): the statistics, the
#: accommodation's (some threshold finite) and the posterior ``s`` (``record_state``)
OUTPUTS = ("glr", "llr", "age", "nu_hat", "C_llr", "C_ref", "nis", "fired", "fired_nu",
           "acc_nu", "s", "blend", "restart")


@dataclasses.dataclass(frozen=True)
class GLRObserverConfig:
    """Static configuration of the observer (hashable: part of the loop's structure).

    Attributes:
        bank: the GLR bank (hypotheses, window, ``Ts``, ``Ds``). filt: the EKF's structure.
        thresholds: (H,) per hypothesis (inf: never confirmed; all inf: the detector only
            watches). stat: the statistic compared, ``"glr"`` (unknown size: also sees a
            fault's disappearance, a step of the opposite sign) or ``"llr"``. confirm:
            consecutive samples of the largest positive exceedance before a confirmation.
        sigma_floor, q_v, dc_rel0, dc_abs0: the filter's settings
            (:data:`jaxftc.detectors.settings.DEFAULTS`).
        cancel_current: also cancel the filter's current estimate's deviation from the
            nominal, ``fa_hat += dc_hat - dc_nom`` (the law then rejects the current's random
            walk and whatever part of a fault the current state has absorbed; off: the
            thesis' FTC1, which cancels estimated faults only).
        q_w: (m,) the filter's own current random-walk intensity (N^2/s, N^2/s, N^2 m^2/s
            for the AUV), static and not scaled by the noise studies; None: the loop's
            ``current.q_w`` (traced). The true current is the loop's either way.
        monitor: the observer is the loop's monitor (:attr:`jaxftc.closedloop.LoopConfig.
            monitor`, the watching loop): its continuous state is only ``U`` (m,), the
            accommodated faults join the discrete state, ``(s+, P, bank, K, streak,
            candidate, base, nu, theta)``; no estimate, no prediction between the samples.
        record_state: also output the posterior ``s`` (3m,) per hold.
        refine: refine the accommodated sensor faults' sizes once per window from the
            bank's whole-window estimate (:func:`jaxftc.detectors.accommodation.accommodate`).
        dwell_s: seconds the bank must have run since its last restart (the last
            incorporation) before a confirmation (0: none).
        companion_q_w: (m,) the current walk of a companion filter (None: none) that runs
            beside the filter on the same inputs and samples with a lower walk on some
            channels (those where it is below ``q_w``, which must be given): the law takes
            the companion's state estimate, blended towards the filter's as the two
            disturbance estimates part on those channels, and the companion restarts from
            the filter when the weight reaches 1 (:mod:`jaxftc.detectors.companion`). The
            bank stays on the filter.
        blend: ``(a, b)``: the blend's weight rises from 0 where the filter's and the
            companion's disturbance estimates differ by ``a`` to 1 (the restart) where they
            differ by ``b`` (N or N m, the channel's), the largest over the channels.

    With every threshold inf the accommodation (compensation, confirmation) is left out of
    the program and its outputs (``fired``, ``fired_nu``, ``acc_nu``) are not given.
    """

    bank: glr.GLRConfig
    filt: ekf.EKFConfig
    thresholds: tuple[float, ...]
    stat: str = "glr"
    confirm: int = 10
    sigma_floor: float = DEFAULTS["sigma_floor"]
    q_v: float = DEFAULTS["q_v"]
    dc_rel0: float = DEFAULTS["dc_rel0"]
    dc_abs0: float = DEFAULTS["dc_abs0"]
    cancel_current: bool = False
    q_w: tuple[float, ...] | None = None
    monitor: bool = False
    record_state: bool = False
    refine: bool = False
    dwell_s: float = 0.0
    companion_q_w: tuple[float, ...] | None = None
    blend: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        H = len(self.bank.hypotheses)
        if len(self.thresholds) != H:
            raise ValueError(f"need one threshold per hypothesis {list(self.bank.names)}, got "
                             f"{len(self.thresholds)}")
        if any(np.isnan(t) for t in self.thresholds):
            raise ValueError(f"thresholds must not be NaN, got {self.thresholds}")
        if self.stat not in STATS:
            raise ValueError(f"stat must be one of {list(STATS)}, got {self.stat!r}")
        if int(self.confirm) < 1:
            raise ValueError(f"confirm must be >= 1 sample, got {self.confirm}")
        if abs(self.bank.Ts - self.filt.Ts) > 1e-12 * self.filt.Ts:
            raise ValueError("the bank's and the filter's sample times differ")
        if not (isinstance(self.dwell_s, int | float) and 0 <= self.dwell_s < np.inf):
            raise ValueError(f"dwell_s must be a number of seconds >= 0, got {self.dwell_s!r}")
        if self.q_w is not None and (len(self.q_w) != self.bank.m or
                                     not all(v >= 0 and np.isfinite(v) for v in self.q_w)):
            raise ValueError(f"q_w must be {self.bank.m} finite numbers >= 0 (or None: the "
                             f"loop's current.q_w), got {self.q_w}")
        if self.companion_q_w is not None:
            companion.check(self)

    @property
    def m(self) -> int:
        return self.bank.m

    @property
    def H(self) -> int:
        return len(self.bank.hypotheses)

    @property
    def size(self) -> int:
        """Length of the continuous state, ``4m + 3H`` (a monitor's: ``m``)."""
        if self.monitor:
            return self.m
        return 4 * self.m + 3 * self.H + (3 * self.m if self.companion_q_w else 0)

    @property
    def accommodates(self) -> bool:
        """Some threshold is finite (else the accommodation is not in the program)."""
        return any(np.isfinite(t) for t in self.thresholds)

    def confirmed(self, obs: Any) -> np.ndarray:
        """Which hypotheses a run has confirmed (and accommodated) at least once, from the
        observer's continuous state at the end of the run ``obs`` (..., 4m + 3H): (..., H)
        bool, ``base_h``, ``nu_h`` or ``theta_h`` nonzero (all start at 0; a first
        confirmation sets ``nu_h`` to the size estimate and ``theta_h`` to the onset
        estimate, a later one ``base_h`` to the level held and ``theta_h`` to its onset). A
        release (a later confirmation of the opposite sign) counts as confirmed too."""
        obs = np.asarray(obs)
        if obs.shape[-1:] != (self.size,):
            raise ValueError(f"the glr observer's state has {self.size} entries (4m + 3H), "
                             f"got shape {obs.shape}")
        a, H = 4 * self.m, self.H
        return np.any(obs[..., a:a + 3 * H].reshape(*obs.shape[:-1], 3, H) != 0, axis=-2)


@dataclasses.dataclass(frozen=True)
class _Bound:
    """``fn(cfg, *args)``: a protocol function bound to the static configuration, equal and
    hashed by value (so equal configurations give equal loops, one compiled program) and
    with a repr free of addresses (it enters the Monte Carlo chunk fingerprint)."""

    fn: Callable
    cfg: GLRObserverConfig

    def __call__(self, *args):
        return self.fn(self.cfg, *args)

    def __repr__(self) -> str:
        return f"{self.fn.__name__}[{self.cfg!r}]"


def ekf_params(cfg: GLRObserverConfig, loop) -> ekf.EKFParams:
    """The filter's numbers from the loop's (traced, batched) :class:`LoopParams`, as
    :func:`jaxftc.detectors.run.make_params` makes them with its defaults: the model plant,
    ``C_out``, the noise ``sigma`` (``sigma_floor`` on every output of a noise-free loop),
    the current's ``q_w`` (``cfg.q_w`` where given) and ``dc_nom`` (a plant without a
    current: :data:`NO_CURRENT`, its ``q_w`` unless ``cfg.q_w`` is given)."""
    m = loop.model.m
    dt = loop.x0.dtype
    sigma = jnp.broadcast_to(jnp.asarray(loop.noise.sigma, dt), (2 * m,))
    sigma = jnp.where(jnp.any(sigma != 0), sigma, jnp.asarray(cfg.sigma_floor, dt))
    q_w = jnp.broadcast_to(jnp.asarray(loop.current.q_w, dt), (m,))
    dc_nom = jnp.asarray(loop.current.dc_nom, dt)
    none = ~jnp.any(q_w != 0) & ~jnp.any(dc_nom != 0)
    q_w = jnp.where(none, jnp.asarray(NO_CURRENT["q_w"], dt), q_w) if cfg.q_w is None \
        else jnp.asarray(cfg.q_w, dt)
    dc_abs0 = jnp.where(none, NO_CURRENT["dc_abs0"], cfg.dc_abs0).astype(dt)
    return ekf.EKFParams(loop.model, jnp.asarray(loop.design.C_out, dt), sigma, q_w,
                         jnp.full((m,), cfg.q_v, dt), dc_nom,
                         cfg.dc_rel0 * jnp.abs(dc_nom) + dc_abs0)


def _filter_params(cfg: GLRObserverConfig, ctx, prm) -> ekf.EKFParams:
    """The filter's numbers: ``prm["ekf"]`` where the caller gives them (the GLR studies:
    :func:`jaxftc.detectors.run.make_params` of the nominal loop, in
    ``LoopParams.user["monitor"]``), else :func:`ekf_params` of the loop."""
    return prm["ekf"] if "ekf" in prm else ekf_params(cfg, ctx.loop)


def _split(cfg: GLRObserverConfig, state):
    m, H = cfg.m, cfg.H
    ns = 3 * m
    a = ns + m
    return state[:ns], state[ns:a], state[a:a + H], state[a + H:a + 2 * H], \
        state[a + 2 * H:a + 3 * H]


def _init(cfg: GLRObserverConfig, ctx, prm):
    """The continuous state at ``t = 0``: the filter's initial estimate from ``y_0`` (a
    monitor's: ``U = 0``)."""
    if cfg.monitor:
        return jnp.zeros(cfg.m, ctx.y.dtype)
    s0, _ = ekf.initial(_filter_params(cfg, ctx, prm), ctx.y)
    out = jnp.concatenate([s0, jnp.zeros(cfg.m + 3 * cfg.H, s0.dtype)])
    return jnp.concatenate([out, s0]) if cfg.companion_q_w else out


def _held_init(cfg: GLRObserverConfig, ctx, prm):
    """``(s+, P, bank, K, streak, candidate)`` at ``t = 0`` (a monitor's: and the
    accommodated faults ``(base, nu, theta)``, zero)."""
    ep = _filter_params(cfg, ctx, prm)
    s0, P0 = ekf.initial(ep, ctx.y)
    n = ctx.y.shape[0]
    z = jnp.zeros((), jnp.int32)
    held = (s0, P0, glr.init_state(cfg.bank, s0.shape[0], s0.dtype),
            jnp.zeros((s0.shape[0], n), s0.dtype), z, z)
    if cfg.companion_q_w:  # the companion starts where the filter does
        held = (*held, s0, P0)
    if cfg.monitor:
        zh = jnp.zeros(cfg.H, s0.dtype)
        held = (*held, zh, zh, zh)
    return held


def _sample(cfg: GLRObserverConfig, ctx, prm, state, held, y, b):
    """Predict over the previous hold, update with ``y_b``, the bank, the accommodation."""
    ep = _filter_params(cfg, ctx, prm)
    m, Ts, tb = cfg.m, cfg.filt.Ts, ctx.t
    if cfg.monitor:
        U = state
        s, P, bank, K, streak, cand, acc_base, acc_nu, acc_on = held
    else:
        _, U, acc_base, acc_nu, acc_on = _split(cfg, state)
        s, P, bank, K, streak, cand = held[:6]
    H = ekf.output_matrix(ep)
    first = b == 0
    acc = cfg.accommodates

    def comp(t, what, n):
        return accommodation.compensation(cfg.bank, acc_base, acc_nu, acc_on, t, what, n)

    # 1. the previous hold: its mean commanded input plus the accommodated actuator faults
    u = U / Ts + comp(tb - 0.5 * Ts, "act", m) if acc else U / Ts
    pr = ekf.predict(ep, cfg.filt, s, P, u)
    bank_p = glr.time_step(cfg.bank, bank, pr["F"], pr["Gu"], K, H, b - 1)
    s = jnp.where(first, s, pr["s"])
    P = jnp.where(first, P, pr["P"])
    bank = jax.tree_util.tree_map(lambda a, c: jnp.where(first, a, c), bank, bank_p)
    # 2. the sample, less the accommodated sensor faults
    yc = y - comp(tb, "sens", y.shape[0]) if acc else y
    if cfg.companion_q_w:
        c, Pc = companion.sample(cfg, ep, *held[6:], u, yc, first)
    upd = ekf.update(ep, s, P, yc)
    s = jnp.where(first, s, upd["s"])
    P = jnp.where(first, P, upd["P"])
    K = jnp.where(first, 0.0, upd["K"])
    bank, stats = glr.measurement_step(cfg.bank, bank, upd["innov"], upd["Sinv"], K, H,
                                       ~first, b)
    out = {k: stats[k] for k in ("glr", "llr", "age", "nu_hat", "C_llr", "C_ref")}
    out["nis"] = jnp.where(first, jnp.nan, upd["nis"])
    if acc:
        thr = jnp.asarray(cfg.thresholds, s.dtype)
        s_pre = s
        s, P, bank, (acc_base, acc_nu, acc_on, streak, cand), fired, fnu = \
            accommodation.accommodate(cfg.bank, Ts, cfg.stat, cfg.confirm, thr, stats, s, P,
                                      bank, (acc_base, acc_nu, acc_on, streak, cand), tb, K, H,
                                      cfg.refine, int(round(cfg.dwell_s / Ts)))
        K = jnp.where(fired >= 0, 0.0, K)  # a restarted bank has nothing to correct
        if cfg.companion_q_w:
            c = companion.corrected(cfg, c, s - s_pre)
        # the accommodated sizes once every profile has run out (the faults' final sizes)
        out.update(fired=fired, fired_nu=fnu, acc_nu=acc_base + acc_nu)
    if cfg.record_state:
        out["s"] = s
    if cfg.companion_q_w:
        c, Pc, out["restart"], out["blend"] = companion.restarted(cfg, s, P, c, Pc)
    if cfg.monitor:
        return (jnp.zeros(m, s.dtype),
                (s, P, bank, K, streak, cand, acc_base, acc_nu, acc_on), out)
    # 3. the prediction within the next hold starts from the posterior
    state = jnp.concatenate([s, jnp.zeros(m, s.dtype), acc_base, acc_nu, acc_on])
    if cfg.companion_q_w:
        return jnp.concatenate([state, c]), (s, P, bank, K, streak, cand, c, Pc), out
    return state, (s, P, bank, K, streak, cand), out


def _levels(cfg: GLRObserverConfig, t, acc_base, acc_nu, acc_on, zero) -> tuple[list, list]:
    """The accommodated faults at ``t``: actuator (m,) and sensor (p,) lists of scalars."""
    p = len(cfg.bank.D[0]) if cfg.bank.D else 0
    fa, fs = [zero] * cfg.m, [zero] * p
    f = accommodation.sizes(cfg.bank, acc_base, acc_nu, acc_on, t)
    for i, h in enumerate(cfg.bank.hypotheses):
        v = f[i]
        if h.target == "actuator":
            fa[h.channel] = fa[h.channel] + v
        else:
            fs[h.channel] = fs[h.channel] + v
    return fa, fs


def _cancelled(cfg: GLRObserverConfig, ctx, s, state, w) -> Vec:
    """(m,) what ``cancel_current`` adds to the accommodated faults: the filter's current
    estimate's deviation from the nominal (with a companion, on its channels blended from
    the companion's by the weight ``w``, :func:`jaxftc.detectors.companion.disturbance`)."""
    m = cfg.m
    if cfg.companion_q_w:
        return Vec(tuple(companion.disturbance(cfg, s, companion.state(cfg, Vec(state)), w,
                                               ctx.dc_nom)))
    return s[2 * m:3 * m] - Vec(ctx.dc_nom)


def _estimate(cfg: GLRObserverConfig, ctx, prm, state) -> Estimates:
    s, _, acc_base, acc_nu, acc_on = _split(cfg, Vec(state))
    fa, fs = _levels(cfg, ctx.t, acc_base, acc_nu, acc_on, ctx.zero)
    fa = Vec(tuple(fa))
    x, w = Vec(s[:2 * cfg.m]), None
    if cfg.companion_q_w:
        c = companion.state(cfg, Vec(state))
        w = companion.weight(cfg, s, c)
        x = companion.blended(cfg, x, c, w)
    if cfg.cancel_current:
        fa = fa + _cancelled(cfg, ctx, s, state, w)
    return Estimates(x, fa, Vec(tuple(fs)))


def _rhs(cfg: GLRObserverConfig, ctx, prm, state, est: Estimates | None, tau) -> tuple:
    """``s' = f_ekf(s, tau + fa_acc)``, ``U' = tau``, zero for the accommodated faults (a
    monitor's: ``U' = tau`` only; ``est`` None)."""
    if cfg.monitor:
        return sv.tup(Vec(tau))
    m = cfg.m
    s = _split(cfg, Vec(state))[0]
    q, qd, dc = s[:m], s[m:2 * m], s[2 * m:3 * m]
    model = ctx.model
    trig = ctx.trig(q)
    if cfg.cancel_current:
        w = companion.weight(cfg, s, companion.state(cfg, Vec(state))) \
            if cfg.companion_q_w else None
        fa_acc = est.fa_hat - _cancelled(cfg, ctx, s, state, w)
    else:
        fa_acc = est.fa_hat
    u = Vec(tau) + fa_acc  # the accommodated faults only (the current is in s)
    qdd = plant_acceleration(ctx.mapping, lambda f: model.qddot(q, qd, f, trig), u, dc)
    zm = Vec((ctx.zero,) * m)
    out = cat(qd, qdd, zm, Vec(tau), Vec((ctx.zero,) * (3 * cfg.H)))
    if cfg.companion_q_w:  # the companion's mean on the same model and input
        out = cat(out, companion.rhs(cfg, ctx, companion.state(cfg, Vec(state)), u))
    return sv.tup(out)


def glr_observer(cfg: GLRObserverConfig) -> Observer:
    """The EKF + GLR observer of ``cfg`` (equal configurations give equal observers)."""
    return Observer("glr", _Bound(_estimate, cfg), _Bound(_rhs, cfg), size=cfg.size,
                    init=_Bound(_init, cfg), actuator=True, slots="obs",
                    sample=_Bound(_sample, cfg), held_init=_Bound(_held_init, cfg))


def confirmed(observer: Observer, obs: Any) -> np.ndarray | None:
    """Which hypotheses a run of the ``glr`` observer ``observer`` has confirmed (and
    accommodated) at least once, from its continuous state at the end of the run ``obs``
    (..., 4m + 3H) (``SimResult.final.obs``): :meth:`GLRObserverConfig.confirmed`. ``None``
    for any other observer (nothing accommodated)."""
    cfg = getattr(observer.sample, "cfg", None)
    if not isinstance(observer.sample, _Bound) or not isinstance(cfg, GLRObserverConfig):
        return None
    return cfg.confirmed(obs)


def _unconfigured(*_):
    raise ValueError("the 'glr' observer needs its configuration (the hypotheses and "
                     "thresholds): build the loop from a scenario with loop.actuator_observer "
                     "= \"glr\" and a [glr] thresholds table (scenarios.build), or pass "
                     "LoopConfig(actuator_observer=jaxftc.detectors.active.glr_observer(cfg))")


def _configure(sc: Mapping, m: int, Ds: Any, Ts: float, mapping: str) -> Observer:
    return glr_observer(scenario_config(sc, m, Ds, Ts, mapping))


#: the registered name (``jaxftc list``); a scenario's build configures it
register_observer("glr", _unconfigured, _unconfigured, actuator=True, configure=_configure)


#: keys of the scenario's [glr] table that configure the active loop's accommodation
ACTIVE_KEYS = ("thresholds", "stat", "confirm", "cancel_current", "refine", "dwell_s",
               "companion_q_w", "blend")


def scenario_config(sc: Mapping, m: int, Ds: Any, Ts: float, mapping: str) -> GLRObserverConfig:
    """The observer's configuration for the scenario ``sc`` (``loop.actuator_observer =
    "glr"``): the hypotheses from its fault classes exactly as
    :func:`jaxftc.detectors.study.setup` makes them (the design's classes, the
    ``montecarlo.faults`` sizes), the [glr] table's window, stride, substeps, ref_age_s,
    sigma_floor, q_w (the filter's current random walk; its size checked when the scenario
    is built, :func:`jaxftc.scenarios.plants.check_sizes`), and its ``thresholds =
    {hypothesis: T}`` (every hypothesis, inf allowed), ``stat``, ``confirm``. Raises
    :class:`ScenarioError` naming the key and the fix."""
    from jaxftc.scenarios.built import Residuals
    from jaxftc.studies.setup import class_templates, settings

    tab = dict(sc.get("glr") or {})
    Ds = np.asarray(Ds, dtype=float)
    classes = Residuals.of_design(m, Ds).classes
    fspecs = dict(settings(sc).get("faults") or {})
    hyps = hypotheses_from_faults(classes, class_templates(classes, m, Ds, fspecs))
    names = [h.name for h in hyps]
    thr = tab.get("thresholds")
    fix = ("give [glr] thresholds = {" + ", ".join(f"{n} = T" for n in names) + "} (the "
           "glr_run thresholds of `jaxftc thresholds NAME --detector glr --json`; inf: never "
           "accommodate that hypothesis)")
    if thr is None:
        raise ScenarioError(f"loop.actuator_observer = \"glr\" needs glr.thresholds: {fix}")
    if not isinstance(thr, Mapping):
        raise ScenarioError(f"glr.thresholds must be a table {{hypothesis: T}}: {fix}")
    bad = sorted(set(thr) - set(names))
    if bad:
        raise ScenarioError(f"glr.thresholds: unknown hypothesis {bad}; this scenario's "
                            f"hypotheses are {names}")
    missing = [n for n in names if n not in thr]
    if missing:
        raise ScenarioError(f"glr.thresholds has no threshold for {missing}: {fix}")
    T = []
    for n in names:
        v = thr[n]
        if isinstance(v, bool) or not isinstance(v, int | float) or np.isnan(v) or v <= 0:
            raise ScenarioError(f"glr.thresholds.{n} must be a number > 0 (inf allowed), "
                                f"got {v!r}")
        T.append(float(v))
    stat = tab.get("stat") or "glr"
    if stat not in STATS:
        raise ScenarioError(f"glr.stat must be one of {list(STATS)}, got {stat!r}")
    confirm = int(tab.get("confirm") or 10)
    get = lambda k: DEFAULTS[k] if tab.get(k) is None else tab[k]  # noqa: E731
    bank = bank_config(Ts, m, Ds, hyps, float(get("window_s")), int(get("stride")),
                         15.0 if tab.get("ref_age_s") is None else float(tab["ref_age_s"]))
    filt = ekf.EKFConfig(Ts, int(get("substeps")), mapping == "force")
    cancel = tab.get("cancel_current")
    if cancel is not None and not isinstance(cancel, bool):
        raise ScenarioError(f"glr.cancel_current must be true or false, got {cancel!r}")
    if cancel and mapping != "force":
        raise ScenarioError("glr.cancel_current = true cancels the current as a force: it "
                            f"needs current.mapping = \"force\", got {mapping!r}")
    q_w = None if tab.get("q_w") is None else tuple(
        float(v) for v in np.broadcast_to(np.asarray(tab["q_w"], dtype=float), (m,)))
    dwell = tab.get("dwell_s")  # the schema checked it is >= 0 and finite, and refine a bool
    if isinstance(dwell, list):
        raise ScenarioError(f"glr.dwell_s must be one number of seconds, got {dwell!r}")
    cq, blend = tab.get("companion_q_w"), tab.get("blend")
    if (cq is None) != (blend is None):
        raise ScenarioError("glr.companion_q_w and glr.blend go together: give both (the "
                            "companion filter's walk and the blend's [a, b]) or neither")
    if cq is not None:
        cq = tuple(float(v) for v in np.broadcast_to(np.asarray(cq, dtype=float), (m,)))
        if not (isinstance(blend, list) and len(blend) == 2):
            raise ScenarioError(f"glr.blend must be [a, b], two numbers 0 <= a < b, got "
                                f"{blend!r}")
        blend = (float(blend[0]), float(blend[1]))
    try:
        return GLRObserverConfig(bank, filt, tuple(T), stat, confirm,
                                 sigma_floor=float(get("sigma_floor")),
                                 cancel_current=bool(cancel), q_w=q_w,
                                 refine=bool(tab.get("refine")),
                                 dwell_s=float(dwell or 0.0), companion_q_w=cq,
                                 blend=blend or (0.0, 0.0))
    except ValueError as e:
        if cq is None:
            raise
        raise ScenarioError(f"glr.{e}") from None
