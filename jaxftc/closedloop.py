"""The closed loop as one ODE right-hand side: plant + observers + controller + residual
filters + faults (reference §3, 5).

Structure (which controller, which observers) is static (:class:`LoopConfig`); every number a
user sweeps, draws or tunes is an array in :class:`LoopParams`. Traced as arrays (``jit`` of
:func:`jaxftc.simulate.simulate`, ``bake=False``), a new gain, fault size or plant parameter
does not recompile; the batch entry points instead bake the shared numbers into the program as
constants (:class:`jaxftc.simulate.Baked`, 1.6x faster), so there a new shared value compiles
a new program (once: the programs are cached, on disk too) and only the batched leaves and the
noise and current levels are data.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from jax import Array

from jaxftc import controllers, observers, registry, signals, sv
from jaxftc._pytree import pytree_dataclass
from jaxftc.design.types import Design
from jaxftc.disturbances import Current, Noise, plant_acceleration
from jaxftc.errors import UnknownKindError
from jaxftc.faults import Faults, actuator_faults, sensor_fault_value, sensor_faults
from jaxftc.observers import Context
from jaxftc.plants.base import ELPlant
from jaxftc.sv import Vec, cat
from jaxftc.trajectory import Trajectory

#: the thesis' actuator observers (built-in :class:`~jaxftc.observers.Observer` kinds)
ACTUATOR_OBSERVERS = ("smo", "linearized", "none")
#: the built-in residual generators of the actuator channels: ``"smo"`` (the reference-§6
#: residual: the actuator SMO's estimate [3.19] through the low-pass filter) or ``"eso"`` (an
#: extended-state observer on the measured positions, see :func:`jaxftc.observers.eso_rhs`)
RESIDUALS = ("smo", "eso")

#: per-step signals a simulation can record or reduce, with their meaning and length (from
#: the one signal table, :data:`jaxftc.signals.TABLE`)
SIGNALS = signals.descriptions()


def _resolve(reg, v, what: str, field: str, cls: type):
    """The protocol object of ``v`` (a registered name or the object itself)."""
    if isinstance(v, cls):
        return v
    if not isinstance(v, str):
        raise TypeError(f"LoopConfig.{field} must be a registered {what} name or a "
                        f"{cls.__module__}.{cls.__name__}, got {type(v).__name__} {v!r}")
    try:
        return reg.get(v, key=f"loop.{field}")
    except UnknownKindError as e:
        raise UnknownKindError(f"unknown {what} {v!r}: {e}") from None


def _named(reg, v):
    """A registered object as its name (so equal configurations hash equal), else ``v``."""
    if isinstance(v, str):
        return v
    ent = reg.entries().get(getattr(v, "name", None))
    return v.name if ent is not None and ent.obj is v else v


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Static structure of the closed loop (hashable: a ``jit`` static argument).

    Attributes:
        controller: a registered controller (:data:`jaxftc.registry.CONTROLLERS`) or a
            :class:`~jaxftc.controllers.Controller`: ``"pd"`` (inverse dynamics PD on the raw
            measurement, thesis 3.20-3.22), ``"noreconf"`` (the same, observers running
            alongside), ``"ftc1"`` [3.27], ``"ftc2"`` [4.5], or a user's law.
        observers: run the observer (False: none, ``x_hat`` is the measurement).
        actuator_observer: the observer, a registered name (:data:`jaxftc.registry.OBSERVERS`)
            or a :class:`~jaxftc.observers.Observer`: the built-ins are the sensor SMO [3.3]
            with the actuator observer ``"smo"`` [3.4], ``"linearized"`` (input matrix frozen
            at ``LoopParams.q_lin``: the baseline of Figs 3.9-3.12) or ``"none"``.
        stochastic: draw measurement noise and current increments (False skips the draws).
        residual: the actuator residual generator, a registered name
            (:data:`jaxftc.registry.RESIDUALS`) or a :class:`~jaxftc.observers.Residual`:
            ``"smo"`` (reference §6) or ``"eso"`` (extended-state observer on the measured
            positions; the controller still uses the observer's ``fa_hat``).
        monitor: None, or an :class:`~jaxftc.observers.Observer` with a sampled part (e.g.
            the EKF + GLR bank, :func:`jaxftc.detectors.active.glr_observer` of a
            configuration with ``monitor=True``) that runs beside the loop's observer in the
            same scan and only watches: its ``estimate`` is never called (nothing of it
            reaches the controller), its ``rhs`` gets ``est=None``, its continuous state is
            ``LoopState.mon``, its discrete state ``LoopState.mon_held``, its parameters
            ``LoopParams.user["monitor"]``, its per-hold outputs the samples
            (:attr:`jaxftc.simulate.SimSpec.samples`). Out of the repr when None (the repr
            is part of the Monte Carlo chunk fingerprint).
    """

    controller: Any = "ftc1"
    observers: bool = True
    actuator_observer: Any = "smo"
    stochastic: bool = False
    residual: Any = "smo"
    monitor: Any = dataclasses.field(default=None, repr=False)

    def __post_init__(self):
        law = _resolve(registry.CONTROLLERS, self.controller, "controller", "controller",
                       controllers.Controller)
        obs = _resolve(registry.OBSERVERS, self.actuator_observer, "actuator_observer",
                       "actuator_observer", observers.Observer)
        _resolve(registry.RESIDUALS, self.residual, "residual", "residual", observers.Residual)
        for f, reg in (("controller", registry.CONTROLLERS),
                       ("actuator_observer", registry.OBSERVERS),
                       ("residual", registry.RESIDUALS)):
            object.__setattr__(self, f, _named(reg, getattr(self, f)))
        if "observers" in law.needs and not self.observers:
            raise ValueError(f"controller {law.name!r} needs observers = true")
        if "actuator" in law.needs and not (obs if self.observers else observers.OFF).actuator:
            raise ValueError(f"controller {law.name!r} needs an actuator observer ('smo' or "
                             "'linearized', or one that estimates the actuator fault)")
        mon = self.monitor
        if mon is not None and not (isinstance(mon, observers.Observer)
                                    and mon.sample is not None):
            raise ValueError("LoopConfig.monitor must be None or an Observer with a sampled "
                             "part (sample and held_init), e.g. jaxftc.detectors.active."
                             "glr_observer(GLRObserverConfig(..., monitor=True)); got "
                             f"{type(mon).__name__} {mon!r}")
        if mon is not None and (obs if self.observers else observers.OFF).sample is not None:
            raise ValueError(f"LoopConfig.monitor beside the sampled observer {obs.name!r}: "
                             "their per-hold outputs would share SimResult.samples; run the "
                             "monitor beside a continuous observer (e.g. 'smo')")

    def __repr__(self) -> str:
        # the dataclass repr, with the monitor only where there is one
        fields = [f"{f.name}={getattr(self, f.name)!r}" for f in dataclasses.fields(self)
                  if f.repr or getattr(self, f.name) is not None]
        return f"{type(self).__qualname__}({', '.join(fields)})"

    @property
    def law(self) -> controllers.Controller:
        """The controller (:class:`~jaxftc.controllers.Controller`)."""
        return _resolve(registry.CONTROLLERS, self.controller, "controller", "controller",
                        controllers.Controller)

    @property
    def observer(self) -> observers.Observer:
        """The observer that runs (:data:`jaxftc.observers.OFF` without observers)."""
        if not self.observers:
            return observers.OFF
        return _resolve(registry.OBSERVERS, self.actuator_observer, "actuator_observer",
                        "actuator_observer", observers.Observer)

    @property
    def observer_kind(self) -> observers.Observer:
        """The observer ``actuator_observer`` names (whether or not observers run)."""
        return _resolve(registry.OBSERVERS, self.actuator_observer, "actuator_observer",
                        "actuator_observer", observers.Observer)

    @property
    def residual_gen(self) -> observers.Residual:
        """The residual generator (:class:`~jaxftc.observers.Residual`)."""
        return _resolve(registry.RESIDUALS, self.residual, "residual", "residual",
                        observers.Residual)

    @property
    def controller_name(self) -> str:
        return self.law.name


@pytree_dataclass
class Gains:
    """Controller and observer gains (reference §3-5 defaults in the scenario files).

    Attributes:
        K0, K1: (m, m) PD gains [3.27]. rho1, delta1: sensor SMO gain and boundary layer.
        rho2, delta2: actuator SMO. rho_c, delta_c: FTC2 sliding term [4.6].
        tau_f: residual filter time constant (s).
        omega_e: bandwidth (rad/s) of the ESO residual (``LoopConfig.residual = "eso"``):
            its error dynamics have a triple pole at ``-omega_e`` per coordinate.
    """

    K0: Array
    K1: Array
    rho1: Array
    delta1: Array
    rho2: Array
    delta2: Array
    rho_c: Array
    delta_c: Array
    tau_f: Array
    omega_e: Array


@pytree_dataclass
class LoopParams:
    """Everything numeric about one closed loop (one realisation, or batched leaves).

    Attributes:
        plant: the true plant. model: the plant the observers and controller assume
            (differs from ``plant`` for model-mismatch studies).
        design: checked decoupling design (:class:`jaxftc.design.Design`).
        C_out_inv: (n, n) inverse output matrix.
        gains, traj, faults, noise, current: see their classes.
        tau_max: (m,) actuator saturation (inf: none).
        q_lin: (m,) operating point of the linearized baseline observer.
        x0: (n,) initial plant state.
        user: the declared parameters of a user's controller, observer or residual generator,
            ``{"controller": {name: array}, "observer": {...}, "residual": {...}}`` (only the
            parts that declare any; empty for the built-ins, which read ``gains``): leaves like
            the gains (batched, differentiated, tuned as ``controller.NAME``); ``"monitor"``:
            the monitor's numbers (:attr:`LoopConfig.monitor`; the GLR monitor's
            ``{"ekf": EKFParams}``, :func:`jaxftc.detectors.run.simulate_one`).
    """

    plant: ELPlant
    model: ELPlant
    design: Design
    C_out_inv: Array
    gains: Gains
    traj: Trajectory
    faults: Faults
    noise: Noise
    current: Current
    tau_max: Array
    q_lin: Array
    x0: Array
    user: dict = dataclasses.field(default_factory=dict)


@pytree_dataclass
class LoopState:
    """Closed-loop state integrated by RK4.

    Attributes: x (n) plant; z (n-m) exo-state [2.15]; q1h (m), q2h (n-m) sensor SMO [3.3];
    h2h (m) actuator SMO [3.4]; rfa (m), rfs (p) residual filters; eso (3m: position,
    velocity, acceleration-disturbance estimates) the ESO residual: the residual generator's
    state (:class:`~jaxftc.observers.Residual`), empty for ``"smo"``; obs, ctrl: a user
    observer's (``slots = "obs"``) and the controller's state, ``()`` when they have none.
    The built-in observers' state is ``(z, q1h, q2h, h2h)``. Each field is an array, or inside
    the scan a tuple of scalars (:func:`as_tuples`, :mod:`jaxftc.sv`). ``held``: a sampled
    observer's discrete state (:attr:`jaxftc.observers.Observer.sample`, any pytree of
    arrays, ``()`` without one), changed only at the holds' samples and never integrated
    (:func:`rk4_step` and :func:`evaluate` leave it out). ``mon``, ``mon_held``: the
    monitor's (:attr:`LoopConfig.monitor`) continuous and discrete state, ``()`` without one.
    """

    x: Array
    z: Array
    q1h: Array
    q2h: Array
    h2h: Array
    rfa: Array
    rfs: Array
    eso: Array
    obs: Any = ()
    ctrl: Any = ()
    mon: Any = ()
    held: Any = ()
    mon_held: Any = ()

#: the state fields that stay ``()`` (no leaf) when empty
_EMPTY_AS_TUPLE = ("obs", "ctrl", "mon")
#: the discrete fields (the sampled parts' states, never integrated), after the integrated
DISCRETE = ("held", "mon_held")
#: the integrated fields (every field but the discrete ones)
_INTEGRATED = tuple(f.name for f in dataclasses.fields(LoopState) if f.name not in DISCRETE)


def split_discrete(X: LoopState) -> tuple[LoopState, tuple]:
    """``(X without its discrete state, (held, mon_held))``: what the steps integrate (they
    never see the discrete part) and what :func:`join_discrete` puts back."""
    return (dataclasses.replace(X, **dict.fromkeys(DISCRETE, ())),
            tuple(getattr(X, f) for f in DISCRETE))


def join_discrete(X: LoopState, discrete: tuple) -> LoopState:
    """Inverse of :func:`split_discrete`."""
    return dataclasses.replace(X, **dict(zip(DISCRETE, discrete, strict=True)))


#: materialise the per-configuration trigonometry and the RK4 stage derivatives between
#: kernels (:func:`_cut`). The values are the same either way (a test compares both bit for
#: bit); without the cuts XLA:CPU recomputes them in every kernel that uses them (measured
#: 206 vs 48 sin/cos and 2.1-2.4x the time per step, ``benchmarks/README.md``).
CUTS = True


def _bar(tree, t):
    """Materialise ``tree`` between XLA kernels.

    XLA's CPU fusion has no multi-output loop fusion: a value used by several kernels is
    recomputed inside each of them, so without a cut the 4 RK4 stages of the closed loop cost
    about 2x the arithmetic (measured: 17k vs 9k operations per step for scheme 1).
    ``lax.optimization_barrier`` does not stop that on CPU; a ``cond`` on the (unbatched)
    time, whose two branches return the values, does. Both branches are the identity, so
    results, gradients and batching are unchanged.
    """
    return jax.lax.cond(t > -1.0, lambda v: v, lambda v: jax.tree_util.tree_map(
        lambda e: e + 0.0, v), tree)


def _cut(tree, t):
    """:func:`_bar` where :data:`CUTS` is on (read at trace time), else the identity."""
    return _bar(tree, t) if CUTS else tree


def _trig(plant: ELPlant, q, t) -> tuple:
    """``plant.trig_sv(q)``, computed once and materialised (see :meth:`ELPlant.trig_sv`)."""
    trig = plant.trig_sv(q)
    return _cut(trig, t) if trig else trig


def as_tuples(X: LoopState) -> LoopState:
    """The state with every integrated field as a tuple of scalars (the closed loop's fast
    form; the discrete fields as they are)."""
    return LoopState(*(sv.vec(getattr(X, f)) for f in _INTEGRATED),
                     **{f: getattr(X, f) for f in DISCRETE})


def as_arrays(X: LoopState) -> LoopState:
    """The state with every field as a JAX array (inverse of :func:`as_tuples`)."""
    dtype = jnp.result_type(*jax.tree_util.tree_leaves(X)) if jax.tree_util.tree_leaves(X) \
        else float
    return LoopState(*(sv.arr(getattr(X, f)) if len(sv.vec(getattr(X, f)))
                       else () if f in _EMPTY_AS_TUPLE
                       else jnp.zeros((0,), dtype) for f in _INTEGRATED),
                     **{f: getattr(X, f) for f in DISCRETE})


def measure(p: LoopParams, x, t: Array, nu) -> Vec:
    """``y = C_out x + (sensor faults) + nu`` [1.26], (n,)."""
    return sensor_faults(p.faults, t, p.design.C_out @ Vec(x)) + nu


def evaluate(p: LoopParams, cfg: LoopConfig, X: LoopState, t: Array, nu,
             dc) -> tuple[LoopState, dict]:
    """Right-hand side of the whole closed loop at ``(X, t)`` with noise ``nu`` (n,) and
    current ``dc`` (m,) held; returns ``(dX/dt, signals)``.

    Works on small vectors (:class:`jaxftc.sv.Vec`; arrays are accepted and split): the state
    derivative and the signals are tuples of scalars (``sv.arr`` / :func:`as_arrays` stack
    them).
    """
    d, g, model = p.design, p.gains, p.model
    X = as_tuples(X)  # the discrete state is not read here (the sampled parts', sample_observer)
    nu, dc = Vec(nu), Vec(dc)
    m = model.m
    nm = d.Ds1.shape[0]
    n_fs = d.Ds.shape[1]
    xd, xd_d, xd_dd = ref = tuple(Vec(r) for r in p.traj.sv(t))
    y = _bar(measure(p, X.x, t, nu), t)  # [1.26]
    w = d.S @ y  # [2.8]
    w1, w2, x_meas = _bar((w[:nm], w[nm:], p.C_out_inv @ y), t)
    zero = jnp.zeros((), dtype=jnp.result_type(t, float))
    mapping = p.current.mapping
    dc_nom = Vec(p.current.dc_nom)
    obs, law, res = cfg.observer, cfg.law, cfg.residual_gen
    user = p.user
    ctx = Context(t, model, d, g, p, ref, y, w1, w2, x_meas, x_meas, None, None, None, zero,
                  lambda q: _trig(model, q, t), lambda tree: _bar(tree, t), mapping, dc_nom)

    smo_slots = obs.slots == "smo"
    obs_state = (X.z, X.q1h, X.q2h, X.h2h) if smo_slots else Vec(X.obs)
    est = obs.estimate(ctx, user.get("observer", {}), obs_state)  # [3.3], [3.4], [3.26]
    ctx = dataclasses.replace(ctx, x_hat=Vec(est.x_hat), fa_hat=Vec(est.fa_hat),
                              fs_hat=Vec(est.fs_hat), h2m=est.h2m)
    out = law.law(ctx, user.get("controller", {}), Vec(X.ctrl))  # e.g. [3.27], [4.5]
    tau, dctrl = Vec(out[0]), sv.vec(out[1])
    if len(out) > 2 and "fa_hat" in out[2]:  # a law's own fault estimate (FTC2 [4.37-4.39])
        ctx = dataclasses.replace(ctx, fa_hat=Vec(out[2]["fa_hat"]))
    fa_hat, fs_hat, x_hat = ctx.fa_hat, ctx.fs_hat, ctx.x_hat

    tau_max = Vec(p.tau_max)
    tau = Vec(sv.clip(tau, -tau_max, tau_max))  # saturation
    tau_app = actuator_faults(p.faults, t, tau)  # tau + fa
    tau, tau_app = _bar((tau, tau_app), t)
    x = Vec(X.x)
    q, qd = x[:m], x[m:]
    trig_p = _trig(p.plant, q, t)
    qdd = plant_acceleration(mapping, lambda force: p.plant.qddot(q, qd, force, trig_p),
                             tau_app, dc)  # [1.25]
    dx = cat(qd, qdd)

    dobs = obs.rhs(ctx, user.get("observer", {}), obs_state, est, tau)  # e.g. [3.4]
    if smo_slots:
        (dz, dq1h, dq2h, dh2h), dobs = dobs, ()
    else:
        dz, dq1h, dq2h, dh2h = ((zero,) * len(v) for v in (X.z, X.q1h, X.q2h, X.h2h))
        dobs = sv.vec(dobs)
    mon = cfg.monitor  # watches only: its estimate is never asked for
    dmon = () if mon is None else sv.vec(mon.rhs(ctx, user.get("monitor", {}), Vec(X.mon),
                                                 None, tau))
    deso, fa_res = res.rhs(ctx, user.get("residual", {}), Vec(X.eso), tau)
    deso, fa_res = sv.vec(deso), Vec(fa_res)
    drfa = observers.lowpass_rhs(X.rfa, fa_res, g.tau_f)
    drfs = observers.lowpass_rhs(X.rfs, fs_hat, g.tau_f)

    fa_true = tau_app - tau
    fs_true = sensor_fault_value(p.faults, t, n_fs)
    sig = {
        "t": (t,),
        "x": X.x,
        "e": q - xd,
        "xd": xd,
        "tau": tau,
        "fa": fa_true,
        "fa_hat": fa_hat,
        "fa_res": fa_res,
        "fa_err": fa_hat - fa_true,
        "fs": fs_true,
        "fs_hat": fs_hat,
        "fs_err": fs_hat - fs_true,
        "rfa": X.rfa,
        "rfs": X.rfs,
        "x_hat": x_hat,
        "dc": dc,
    }
    dX = LoopState(*(sv.tup(v) for v in (dx, dz, dq1h, dq2h, dh2h, drfa, drfs, deso, dobs,
                                           dctrl, dmon)))
    return dX, {k: sv.tup(v) for k, v in sig.items()}


def array_context(p: LoopParams, t: Array, y: Array) -> Context:
    """The :class:`~jaxftc.observers.Context` with arrays at time ``t`` for the measurement
    ``y`` (n,): what ``init``, ``held_init`` and ``sample`` see (no estimates yet:
    ``x_hat = x_meas``, zero faults)."""
    d = p.design
    nm = d.Ds1.shape[0]
    dt = p.x0.dtype
    w = d.S @ y
    x_meas = p.C_out_inv @ y
    return Context(t, p.model, d, p.gains, p, tuple(p.traj(t)), y, w[:nm], w[nm:], x_meas,
                   x_meas, jnp.zeros(p.model.m, dt), jnp.zeros(d.Ds.shape[1], dt),
                   d.C4_inv @ w[nm:], jnp.zeros((), dt), p.model.trig_sv, lambda tree: tree,
                   p.current.mapping, p.current.dc_nom)


def sample_observer(p: LoopParams, cfg: LoopConfig, X: LoopState, t: Array, nu,
                    b: Array) -> tuple[LoopState, dict]:
    """The sampled parts at the start of hold ``b`` (time ``t = b Ts``, noise ``nu`` of the
    hold): ``y_b = measure(x(t), t, nu)`` [1.26], the same sample the loop reads there, then
    :attr:`~jaxftc.observers.Observer.sample` of the loop's observer (state ``obs``,
    ``held``) and of the monitor (:attr:`LoopConfig.monitor`: ``mon``, ``mon_held``).
    Returns the state (tuples, those fields replaced) and the hold's outputs (the one
    sampled part's: :class:`LoopConfig` refuses a monitor beside a sampled observer); the
    state unchanged and ``{}`` without a sampled part."""
    parts = [(o, f, h, w) for o, f, h, w in ((cfg.observer, "obs", "held", "observer"),
                                            (cfg.monitor, "mon", "mon_held", "monitor"))
             if o is not None and o.sample is not None]
    if not parts:
        return X, {}
    y = sv.arr(measure(p, X.x, t, nu))
    ctx = array_context(p, t, y)
    outs: dict = {}
    for obs, field, held_field, where in parts:
        state, held, out = obs.sample(ctx, p.user.get(where, {}), sv.arr(getattr(X, field)),
                                      getattr(X, held_field), y, b)
        outs.update(out)
        X = dataclasses.replace(X, **{field: sv.vec(state), held_field: held})
    return X, outs


def initial_state(p: LoopParams, cfg: LoopConfig, nu0: Array) -> LoopState:
    """Initial closed-loop state (reference §5), as arrays: observers start at the measured state,
    ``z(0) = 0``, ``q1h(0) = x1_meas``, ``q2h(0) = 0``, ``h2h(0) = C4^-1 w2(0)``, filters 0;
    the ESO (residual ``"eso"``) at the measured position and velocity with ``a_e = 0``; a
    user observer's, residual generator's or controller's state at its ``init`` (zeros
    without one)."""
    d = p.design
    m = p.model.m
    nm = d.Ds1.shape[0]
    n, n_fs = p.x0.shape[0], d.Ds.shape[1]
    t0 = jnp.zeros((), dtype=p.x0.dtype)
    y0 = sv.arr(measure(p, p.x0, t0, nu0))
    w0 = d.S @ y0
    zn = jnp.zeros(nm, dtype=p.x0.dtype)
    x_meas = p.C_out_inv @ y0
    h2m0 = d.C4_inv @ w0[nm:]

    def start(part, where: str):
        size = part.state_size(m, n, n_fs)
        if size == 0 and where in _EMPTY_AS_TUPLE:
            return ()
        if part.init is None or size == 0:
            return jnp.zeros((size,), dtype=p.x0.dtype)
        ctx = array_context(p, t0, y0)
        v = jnp.asarray(part.init(ctx, p.user.get(where_user[where], {})), dtype=p.x0.dtype)
        if v.shape != (size,):
            raise ValueError(f"{type(part).__name__.lower()} {part.name!r}: init returned "
                             f"shape {v.shape}, its declared state size is ({size},)")
        return v

    where_user = {"eso": "residual", "obs": "observer", "ctrl": "controller", "mon": "monitor"}
    obs, mon = cfg.observer, cfg.monitor
    held = mon_held = ()
    if obs.sample is not None:
        held = obs.held_init(array_context(p, t0, y0), p.user.get("observer", {}))
    if mon is not None:
        mon_held = mon.held_init(array_context(p, t0, y0), p.user.get("monitor", {}))
    return LoopState(
        x=p.x0,
        z=zn,
        q1h=x_meas[:m],
        q2h=zn,
        h2h=h2m0,
        rfa=jnp.zeros(m, dtype=p.x0.dtype),
        rfs=jnp.zeros(n_fs, dtype=p.x0.dtype),
        eso=start(cfg.residual_gen, "eso"),
        obs=start(obs, "obs") if obs.slots == "obs" else (),
        ctrl=start(cfg.law, "ctrl"),
        mon=() if mon is None else start(mon, "mon"),
        held=held,
        mon_held=mon_held,
    )


def _axpy(a, X: LoopState, Y: LoopState) -> LoopState:
    """``a X + Y`` leaf by leaf."""
    return jax.tree_util.tree_map(lambda xi, yi: a * xi + yi, X, Y)


def rk4_step(p: LoopParams, cfg: LoopConfig, X: LoopState, t: Array, dt: float, nu,
             dc, stage: str | None = None) -> tuple:
    """One classical RK4 step of the closed loop (noise and current held); also returns the
    signals at the start of the step. State and signals are tuples of scalars
    (:func:`as_tuples`).

    ``stage``: the name of a signal (:data:`SIGNALS`, e.g. ``"tau"``) to return also as the
    step sees it, the RK4-weighted mean ``(s_1 + 2 s_2 + 2 s_3 + s_4) / 6`` of its values at
    the four stages (an array): the input as the plant integrates it over the step (the input
    chatters within a step; its value at the start is biased). Returns ``(X_next, signals)``,
    or ``(X_next, signals, mean)`` with ``stage``."""
    X, discrete = split_discrete(as_tuples(X))  # the discrete state: not integrated
    # the stage derivatives are cut (materialised): each is used by the next stage and the
    # final combination, which XLA:CPU would otherwise each recompute
    k1, s1 = evaluate(p, cfg, X, t, nu, dc)
    k1 = _cut(k1, t)
    k2, s2 = evaluate(p, cfg, _axpy(0.5 * dt, k1, X), t + 0.5 * dt, nu, dc)
    k2 = _cut(k2, t)
    k3, s3 = evaluate(p, cfg, _axpy(0.5 * dt, k2, X), t + 0.5 * dt, nu, dc)
    k3 = _cut(k3, t)
    k4, s4 = evaluate(p, cfg, _axpy(dt, k3, X), t + dt, nu, dc)
    Xn = jax.tree_util.tree_map(
        lambda x, a, b, c, e: x + dt / 6.0 * (a + 2.0 * b + 2.0 * c + e), X, k1, k2, k3, k4
    )
    Xn = join_discrete(Xn, discrete)
    if stage is None:
        return Xn, s1
    if stage not in SIGNALS:
        raise ValueError(f"unknown stage signal {stage!r}; valid: {list(SIGNALS)}")
    v1, v2, v3, v4 = (sv.arr(s[stage]) for s in (s1, s2, s3, s4))
    return Xn, s1, (v1 + 2.0 * v2 + 2.0 * v3 + v4) / 6.0
