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

import jax
import jax.numpy as jnp
from jax import Array

from jaxftc import controllers, observers, signals, sv
from jaxftc._pytree import pytree_dataclass
from jaxftc.design.types import Design
from jaxftc.disturbances import Current, Noise, delta_f, plant_acceleration
from jaxftc.faults import Faults, actuator_faults, sensor_fault_value, sensor_faults
from jaxftc.plants.base import ELPlant
from jaxftc.sv import Mat, Vec, cat
from jaxftc.trajectory import Trajectory

ACTUATOR_OBSERVERS = ("smo", "linearized", "none")
#: residual generators of the actuator channels: ``"smo"`` (the reference-§6 residual: the actuator
#: SMO's estimate [3.19] through the low-pass filter) or ``"eso"`` (an extended-state observer on
#: the measured positions, see :func:`jaxftc.observers.eso_rhs`)
RESIDUALS = ("smo", "eso")

#: per-step signals a simulation can record or reduce, with their meaning and length (from
#: the one signal table, :data:`jaxftc.signals.TABLE`)
SIGNALS = signals.descriptions()


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Static structure of the closed loop.

    Attributes:
        controller: ``"pd"`` (inverse dynamics PD on the raw measurement, thesis 3.20-3.22),
            ``"noreconf"`` (the same, observers running alongside), ``"ftc1"`` [3.27] or
            ``"ftc2"`` [4.5].
        observers: run the sensor-fault SMO [3.3] (and the actuator observer below).
        actuator_observer: ``"smo"`` [3.4], ``"linearized"`` (input matrix frozen at
            ``LoopParams.q_lin``: the baseline of Figs 3.9-3.12) or ``"none"``.
        stochastic: draw measurement noise and current increments (False skips the draws).
        residual: actuator residual generator (:data:`RESIDUALS`): ``"smo"`` (reference §6) or
            ``"eso"`` (extended-state observer on the measured positions; the controller
            still uses the SMO's ``fa_hat``).
    """

    controller: str = "ftc1"
    observers: bool = True
    actuator_observer: str = "smo"
    stochastic: bool = False
    residual: str = "smo"

    def __post_init__(self):
        if self.controller not in controllers.CONTROLLERS:
            raise ValueError(f"unknown controller {self.controller!r}; valid: "
                             f"{list(controllers.CONTROLLERS)}")
        if self.actuator_observer not in ACTUATOR_OBSERVERS:
            raise ValueError(f"unknown actuator_observer {self.actuator_observer!r}; valid: "
                             f"{list(ACTUATOR_OBSERVERS)}")
        if self.controller in ("ftc1", "ftc2") and not self.observers:
            raise ValueError(f"controller {self.controller!r} needs observers = true")
        if self.residual not in RESIDUALS:
            raise ValueError(f"unknown residual {self.residual!r}; valid: {list(RESIDUALS)}")
        if self.controller == "ftc1" and self.actuator_observer == "none":
            raise ValueError("controller 'ftc1' needs an actuator observer ('smo' or "
                             "'linearized')")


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


@pytree_dataclass
class LoopState:
    """Closed-loop state integrated by RK4.

    Attributes: x (n) plant; z (n-m) exo-state [2.15]; q1h (m), q2h (n-m) sensor SMO [3.3];
    h2h (m) actuator SMO [3.4]; rfa (m), rfs (p) residual filters; eso (3m: position,
    velocity, acceleration-disturbance estimates) the ESO residual, empty unless
    ``LoopConfig.residual = "eso"``. Each field is an array, or inside the scan a tuple of
    scalars (:func:`as_tuples`, :mod:`jaxftc.sv`).
    """

    x: Array
    z: Array
    q1h: Array
    q2h: Array
    h2h: Array
    rfa: Array
    rfs: Array
    eso: Array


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
    """The state with every field as a tuple of scalars (the closed loop's fast form)."""
    return LoopState(*(sv.vec(getattr(X, f.name)) for f in dataclasses.fields(LoopState)))


def as_arrays(X: LoopState) -> LoopState:
    """The state with every field as a JAX array (inverse of :func:`as_tuples`)."""
    dtype = jnp.result_type(*jax.tree_util.tree_leaves(X)) if jax.tree_util.tree_leaves(X) \
        else float
    return LoopState(*(sv.arr(getattr(X, f.name)) if len(sv.vec(getattr(X, f.name)))
                       else jnp.zeros((0,), dtype) for f in dataclasses.fields(LoopState)))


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
    X = as_tuples(X)
    nu, dc = Vec(nu), Vec(dc)
    m = model.m
    nm = d.Ds1.shape[0]
    n_fs = d.Ds.shape[1]
    xd, xd_d, xd_dd = ref = tuple(Vec(r) for r in p.traj.sv(t))
    y = _bar(measure(p, X.x, t, nu), t)  # [1.26]
    w = d.S @ y  # [2.8]
    w1, w2, x_meas = _bar((w[:nm], w[nm:], p.C_out_inv @ y), t)
    zero = jnp.zeros((), dtype=jnp.result_type(t, float))
    zero_m = (zero,) * m
    mapping = p.current.mapping
    dc_nom = Vec(p.current.dc_nom)

    if cfg.observers:
        dq1h, dq2h, _, fs_hat = observers.sensor_smo(d, g.rho1, g.delta1, X.z, X.q1h, X.q2h,
                                                     w2)  # [3.3]
        x_hat = observers.corrected_state(p.C_out_inv, d.Ds, y, fs_hat)  # [3.26]
        h1h, h2m, xx = observers.rebuild_state(d, X.q1h, X.q2h, w2)
        dz = w1
        dq1h, dq2h, fs_hat, x_hat, h1h, h2m, xx = _bar((dq1h, dq2h, fs_hat, x_hat, h1h, h2m,
                                                         xx), t)
    else:
        dq1h, dq2h = (zero,) * len(X.q1h), (zero,) * len(X.q2h)
        dz = (zero,) * len(X.z)
        fs_hat = Vec((zero,) * n_fs)
        x_hat = x_meas

    fa_hat = Vec(zero_m)
    if cfg.observers and cfg.actuator_observer != "none":
        smo = cfg.actuator_observer == "smo"
        trig_x = _trig(model, xx[:m], t)  # the model at the rebuilt state
        q_g = xx[:m] if smo else Vec(p.q_lin)
        M_g = Mat(model.mass_sv(q_g, trig_x if smo else None))  # g^-1 at the rebuilt state
        M_g, g_g = _bar((M_g, M_g.inv()), t)  # and g itself
        nu2 = observers.actuator_injection(g.rho2, g.delta2, h2m, X.h2h)  # [3.7]
        df_nom = delta_f(mapping, dc_nom, lambda v: g_g @ v)  # Delta_f_nominal [1.25]
        fa_hat = observers.actuator_fault_estimate(M_g, nu2, df_nom)  # [3.19]
        fbar_val = observers.fbar(d, model, h1h, h2m, xx, g_g if smo else None, trig_x)
        fa_hat, fbar_val, nu2 = _bar((fa_hat, fbar_val, nu2), t)

    if cfg.controller in ("pd", "noreconf"):
        a = controllers.pd_acceleration(g.K0, g.K1, x_meas[:m], x_meas[m:], *ref)  # [3.21]
        tau = controllers.inverse_dynamics(model, x_meas[:m], x_meas[m:], a,
                                           _trig(model, x_meas[:m], t))  # [3.20]
    elif cfg.controller == "ftc1":
        tau = controllers.ftc1(model, g.K0, g.K1, x_hat, fa_hat, ref,
                               _trig(model, x_hat[:m], t))  # [3.27]
    else:  # ftc2
        trig_c = _trig(model, x_hat[:m], t)
        nu_c, _ = controllers.ftc2_sliding_term(d, g.rho_c, g.delta_c, h2m, xd, xd_d)  # [4.6]
        tau = controllers.ftc2(model, g.K0, g.K1, x_hat, nu_c, ref, trig_c)  # [4.5]
        M_c = Mat(model.mass_sv(x_hat[:m], trig_c))
        df_nom = delta_f(mapping, dc_nom, M_c.solve)
        fa_hat = observers.actuator_fault_estimate(M_c, nu_c, df_nom)  # [4.37-4.39]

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

    if cfg.observers and cfg.actuator_observer != "none":
        dh2h = observers.actuator_smo_rhs(fbar_val, M_g, tau, nu2, g_g)  # [3.4]
    else:
        dh2h = (zero,) * len(X.h2h)
    fa_res = fa_hat
    if cfg.residual == "eso":
        # raw positions: the sensor-fault correction x_hat [3.26] carries fs_hat's slow noise
        deso, fa_res = observers.eso_rhs(model, g.omega_e, X.eso, x_meas[:m], tau, dc_nom,
                                         mapping)
    else:
        deso = ()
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
    dX = LoopState(*(sv.tup(v) for v in (dx, dz, dq1h, dq2h, dh2h, drfa, drfs, deso)))
    return dX, {k: sv.tup(v) for k, v in sig.items()}


def initial_state(p: LoopParams, cfg: LoopConfig, nu0: Array) -> LoopState:
    """Initial closed-loop state (reference §5), as arrays: observers start at the measured state,
    ``z(0) = 0``, ``q1h(0) = x1_meas``, ``q2h(0) = 0``, ``h2h(0) = C4^-1 w2(0)``, filters 0;
    the ESO (residual ``"eso"``) at the measured position and velocity with ``a_e = 0``."""
    d = p.design
    m = p.model.m
    nm = d.Ds1.shape[0]
    y0 = sv.arr(measure(p, p.x0, jnp.zeros((), dtype=p.x0.dtype), nu0))
    w0 = d.S @ y0
    zn = jnp.zeros(nm, dtype=p.x0.dtype)
    x_meas = p.C_out_inv @ y0
    eso = (jnp.concatenate([x_meas, jnp.zeros(m, dtype=p.x0.dtype)]) if cfg.residual == "eso"
           else jnp.zeros((0,), dtype=p.x0.dtype))
    return LoopState(
        x=p.x0,
        z=zn,
        q1h=x_meas[:m],
        q2h=zn,
        h2h=d.C4_inv @ w0[nm:],
        rfa=jnp.zeros(m, dtype=p.x0.dtype),
        rfs=jnp.zeros(d.Ds.shape[1], dtype=p.x0.dtype),
        eso=eso,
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
    X = as_tuples(X)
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
    if stage is None:
        return Xn, s1
    if stage not in SIGNALS:
        raise ValueError(f"unknown stage signal {stage!r}; valid: {list(SIGNALS)}")
    v1, v2, v3, v4 = (sv.arr(s[stage]) for s in (s1, s2, s3, s4))
    return Xn, s1, (v1 + 2.0 * v2 + 2.0 * v3 + v4) / 6.0
