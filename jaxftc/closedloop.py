"""The closed loop as one ODE right-hand side: plant + observers + controller + residual
filters + faults (SPEC 3, 5).

Structure (which controller, which observers) is static (:class:`LoopConfig`); every number a
user sweeps, draws or tunes is an array in :class:`LoopParams`, so a new gain, fault size or
plant parameter never recompiles.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax import Array

from jaxftc import controllers, linalg, observers
from jaxftc._pytree import pytree_dataclass
from jaxftc.design.types import Design
from jaxftc.disturbances import Current, Noise
from jaxftc.faults import (
    Faults,
    apply_actuator_faults,
    apply_sensor_faults,
    sensor_fault_value,
)
from jaxftc.plants.base import ELPlant
from jaxftc.trajectory import Trajectory

ACTUATOR_OBSERVERS = ("smo", "linearized", "none")

#: per-step signals a simulation can record or reduce, with their meaning and length
SIGNALS = {
    "t": "time (s), 1",
    "x": "plant state [q; q'] (n)",
    "e": "tracking error x1 - xd (m), units of q",
    "xd": "reference xd (m)",
    "tau": "commanded (saturated) input (m)",
    "fa": "true actuator fault: applied minus commanded input (m)",
    "fa_hat": "actuator-fault estimate, unfiltered (m)",
    "fa_err": "fa_hat - fa (m)",
    "fs": "true sensor fault along the columns of Ds (p)",
    "fs_hat": "sensor-fault estimate, unfiltered (p)",
    "fs_err": "fs_hat - fs (p)",
    "rfa": "low-pass filtered fa_hat: actuator residual (m)",
    "rfs": "low-pass filtered fs_hat: sensor residual (p)",
    "x_hat": "fault-corrected state estimate (n)",
    "dc": "ocean-current force (m)",
}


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
    """

    controller: str = "ftc1"
    observers: bool = True
    actuator_observer: str = "smo"
    stochastic: bool = False

    def __post_init__(self):
        if self.controller not in controllers.CONTROLLERS:
            raise ValueError(f"unknown controller {self.controller!r}; valid: "
                             f"{list(controllers.CONTROLLERS)}")
        if self.actuator_observer not in ACTUATOR_OBSERVERS:
            raise ValueError(f"unknown actuator_observer {self.actuator_observer!r}; valid: "
                             f"{list(ACTUATOR_OBSERVERS)}")
        if self.controller in ("ftc1", "ftc2") and not self.observers:
            raise ValueError(f"controller {self.controller!r} needs observers = true")
        if self.controller == "ftc1" and self.actuator_observer == "none":
            raise ValueError("controller 'ftc1' needs an actuator observer ('smo' or "
                             "'linearized')")


@pytree_dataclass
class Gains:
    """Controller and observer gains (SPEC 3-5 defaults in the scenario files).

    Attributes:
        K0, K1: (m, m) PD gains [3.27]. rho1, delta1: sensor SMO gain and boundary layer.
        rho2, delta2: actuator SMO. rho_c, delta_c: FTC2 sliding term [4.6].
        tau_f: residual filter time constant (s).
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
    h2h (m) actuator SMO [3.4]; rfa (m), rfs (p) residual filters.
    """

    x: Array
    z: Array
    q1h: Array
    q2h: Array
    h2h: Array
    rfa: Array
    rfs: Array


def measure(p: LoopParams, x: Array, t: Array, nu: Array) -> Array:
    """``y = C_out x + (sensor faults) + nu`` [1.26], (n,)."""
    return apply_sensor_faults(p.faults, t, linalg.mv(p.design.C_out, x)) + nu


def evaluate(p: LoopParams, cfg: LoopConfig, X: LoopState, t: Array, nu: Array,
             dc: Array) -> tuple[LoopState, dict[str, Array]]:
    """Right-hand side of the whole closed loop at ``(X, t)`` with noise ``nu`` (n,) and
    current ``dc`` (m,) held; returns ``(dX/dt, signals)``."""
    d, g, model = p.design, p.gains, p.model
    m = model.m
    nm = d.Ds1.shape[0]
    xd, xd_d, xd_dd = p.traj(t)
    ref = (xd, xd_d, xd_dd)
    y = measure(p, X.x, t, nu)
    w = linalg.mv(d.S, y)
    w1, w2 = w[:nm], w[nm:]
    x_meas = linalg.mv(p.C_out_inv, y)
    zero_m = jnp.zeros(m, dtype=y.dtype)
    force = p.current.mapping == "force"

    if cfg.observers:
        dq1h, dq2h, _, fs_hat = observers.sensor_smo(d, g.rho1, g.delta1, X.z, X.q1h, X.q2h,
                                                     w2)
        x_hat = observers.corrected_state(p.C_out_inv, d.Ds, y, fs_hat)
        h1h, h2m, xx = observers.rebuild_state(d, X.q1h, X.q2h, w2)
        dz = w1
    else:
        dq1h, dq2h, dz = jnp.zeros_like(X.q1h), jnp.zeros_like(X.q2h), jnp.zeros_like(X.z)
        fs_hat = jnp.zeros(d.Ds.shape[1], dtype=y.dtype)
        x_hat = x_meas

    fa_hat = zero_m
    if cfg.observers and cfg.actuator_observer != "none":
        q_g = xx[:m] if cfg.actuator_observer == "smo" else p.q_lin
        M_g = model.mass(q_g)  # g^-1 at the rebuilt (or frozen) state
        nu2 = observers.actuator_injection(g.rho2, g.delta2, h2m, X.h2h)
        df_nom = linalg.solve(M_g, p.current.dc_nom) if force else p.current.dc_nom
        fa_hat = observers.actuator_fault_estimate(M_g, nu2, df_nom)
        fbar_val = observers.fbar(d, model, h1h, h2m, xx)

    if cfg.controller in ("pd", "noreconf"):
        a = controllers.pd_acceleration(g.K0, g.K1, x_meas[:m], x_meas[m:], *ref)
        tau = controllers.inverse_dynamics(model, x_meas[:m], x_meas[m:], a)
    elif cfg.controller == "ftc1":
        tau = controllers.ftc1(model, g.K0, g.K1, x_hat, fa_hat, ref)
    else:  # ftc2
        nu_c, _ = controllers.ftc2_sliding_term(d, g.rho_c, g.delta_c, h2m, xd, xd_d)
        tau = controllers.ftc2(model, g.K0, g.K1, x_hat, nu_c, ref)
        M_c = model.mass(x_hat[:m])
        df_nom = linalg.solve(M_c, p.current.dc_nom) if force else p.current.dc_nom
        fa_hat = observers.actuator_fault_estimate(M_c, nu_c, df_nom)  # [4.37-4.39]

    tau = jnp.clip(tau, -p.tau_max, p.tau_max)
    tau_app = apply_actuator_faults(p.faults, t, tau)
    q, qd = X.x[:m], X.x[m:]
    if force:
        qdd = p.plant.qddot(q, qd, tau_app + dc)  # Delta_f = M^-1 dc
    else:
        qdd = p.plant.qddot(q, qd, tau_app) + dc
    dx = jnp.concatenate([qd, qdd])

    if cfg.observers and cfg.actuator_observer != "none":
        dh2h = observers.actuator_smo_rhs(fbar_val, M_g, tau, nu2)
    else:
        dh2h = jnp.zeros_like(X.h2h)
    drfa = observers.lowpass_rhs(X.rfa, fa_hat, g.tau_f)
    drfs = observers.lowpass_rhs(X.rfs, fs_hat, g.tau_f)

    fa_true = tau_app - tau
    fs_true = sensor_fault_value(p.faults, t)
    sig = {
        "t": jnp.reshape(t, (1,)),
        "x": X.x,
        "e": q - xd,
        "xd": xd,
        "tau": tau,
        "fa": fa_true,
        "fa_hat": fa_hat,
        "fa_err": fa_hat - fa_true,
        "fs": fs_true,
        "fs_hat": fs_hat,
        "fs_err": fs_hat - fs_true,
        "rfa": X.rfa,
        "rfs": X.rfs,
        "x_hat": x_hat,
        "dc": dc,
    }
    return LoopState(dx, dz, dq1h, dq2h, dh2h, drfa, drfs), sig


def initial_state(p: LoopParams, cfg: LoopConfig, nu0: Array) -> LoopState:
    """Initial closed-loop state (SPEC 5): observers start at the measured state,
    ``z(0) = 0``, ``q1h(0) = x1_meas``, ``q2h(0) = 0``, ``h2h(0) = C4^-1 w2(0)``, filters 0."""
    d = p.design
    m = p.model.m
    nm = d.Ds1.shape[0]
    y0 = measure(p, p.x0, jnp.zeros((), dtype=p.x0.dtype), nu0)
    w0 = linalg.mv(d.S, y0)
    zn = jnp.zeros(nm, dtype=p.x0.dtype)
    return LoopState(
        x=p.x0,
        z=zn,
        q1h=linalg.mv(p.C_out_inv, y0)[:m],
        q2h=zn,
        h2h=linalg.mv(d.C4_inv, w0[nm:]),
        rfa=jnp.zeros(m, dtype=p.x0.dtype),
        rfs=jnp.zeros(d.Ds.shape[1], dtype=p.x0.dtype),
    )


def _axpy(a, X: LoopState, Y: LoopState) -> LoopState:
    """``a X + Y`` leaf by leaf."""
    return jax.tree_util.tree_map(lambda xi, yi: a * xi + yi, X, Y)


def rk4_step(p: LoopParams, cfg: LoopConfig, X: LoopState, t: Array, dt: float, nu: Array,
             dc: Array) -> tuple[LoopState, dict[str, Array]]:
    """One classical RK4 step of the closed loop (noise and current held); also returns the
    signals at the start of the step."""
    k1, sig = evaluate(p, cfg, X, t, nu, dc)
    k2, _ = evaluate(p, cfg, _axpy(0.5 * dt, k1, X), t + 0.5 * dt, nu, dc)
    k3, _ = evaluate(p, cfg, _axpy(0.5 * dt, k2, X), t + 0.5 * dt, nu, dc)
    k4, _ = evaluate(p, cfg, _axpy(dt, k3, X), t + dt, nu, dc)
    Xn = jax.tree_util.tree_map(
        lambda x, a, b, c, e: x + dt / 6.0 * (a + 2.0 * b + 2.0 * c + e), X, k1, k2, k3, k4
    )
    return Xn, sig
