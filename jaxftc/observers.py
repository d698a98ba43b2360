"""Sliding-mode observers of chapter 3 and the residual filters (reference §3, 6).

Every function works on one realisation and is pure; shapes use ``m`` coordinates,
``n = 2m`` outputs, ``p`` sensor-fault columns. Vectors may be JAX arrays (k,), tuples of
scalars or :class:`jaxftc.sv.Vec` (the closed loop's fast form, with operators); matrices
arrays or :class:`jaxftc.sv.Mat`; results are ``Vec`` (``jaxftc.sv.arr`` stacks them).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxftc import sv
from jaxftc.design.types import Design
from jaxftc.disturbances import delta_f, plant_acceleration
from jaxftc.errors import ScenarioError
from jaxftc.plants.base import ELPlant
from jaxftc.registry import OBSERVERS, RESIDUALS, _current_origin
from jaxftc.sv import Mat, Vec, cat


def safe_norm(e) -> Array:
    """Euclidean norm with a finite (zero) gradient at ``e = 0``."""
    return sv.safe_norm(e)


def unit_injection(rho: Array, e, delta: Array, weight=None) -> Vec:
    """Continuous sliding term ``rho W e / (|W e| + delta)`` (boundary layer ``delta``).

    ``W`` (``weight``) is ``P02`` in the sensor observer [3.6] and the identity elsewhere.
    NaN-free in value and gradient at ``e = 0``.
    """
    we = Vec(e) if weight is None else weight @ Vec(e)
    k = rho / (sv.safe_norm(we) + delta)
    return k * we


def sensor_smo(d: Design, rho1: Array, delta1: Array, z, q1h, q2h, w2) -> tuple:
    """Sensor-fault SMO [3.3] with the reconstruction [3.18].

    Args:
        z: (n-m,) exo-state ``z = integral of w1`` (= ``w3 = q2``).
        q1h: (m,), q2h: (n-m,) observer states.  w2: (m,) second block of ``w = S y``.
    Returns:
        ``(q1h', q2h', nu1, fs_hat)`` with ``fs_hat = pinv(Ds1) nu1`` (p,).
    """
    z, q1h, q2h, w2 = Vec(z), Vec(q1h), Vec(q2h), Vec(w2)
    e1 = z - q2h  # w3 - w3h
    nu1 = unit_injection(rho1, e1, delta1, d.P02)  # [3.6]
    dq1h = d.Aq1 @ q1h + d.Aq2 @ z + d.C4_inv @ w2  # [3.3a]
    dq2h = d.Aq3 @ q1h + d.Aq4 @ q2h + d.L1 @ e1 + nu1  # [3.3b]
    return dq1h, dq2h, nu1, d.Ds1_pinv @ nu1  # [3.18]


def rebuild_state(d: Design, q1h, q2h, w2) -> tuple:
    """``(h1h, h2m, xx)``: ``h1h = q1h - L0 q2h`` [3.5], ``h2m = C4^-1 w2`` and the plant state
    rebuilt from them, ``xx = T^-1 [h1h; h2m] = [h1h; h2m - T3 h1h]`` (n,)."""
    h1h = Vec(q1h) - d.L0 @ Vec(q2h)  # [3.5]
    h2m = d.C4_inv @ Vec(w2)
    return h1h, h2m, cat(h1h, h2m - d.T3 @ h1h)


def fbar(d: Design, model: ELPlant, h1h, h2m, xx, Minv=None, trig=None) -> Vec:
    """``fbar(h) = T3 h2 - T3^2 h1 + f(T^-1 h)`` [2.14], (m,). ``Minv``: the inverse mass
    matrix at ``xx[:m]`` when the caller has it already (saves rebuilding and inverting M);
    ``trig``: ``model.trig_sv(xx[:m])`` when the caller has it."""
    xx = Vec(xx)
    if Minv is None:
        f = model.f(xx, trig)
    else:
        m = model.m
        f = -(Minv @ model.bias(xx[:m], xx[m:], trig))  # -M^-1 (C x2 + D x2 + G) [1.25]
    return d.T3 @ Vec(h2m) - d.T3 @ (d.T3 @ Vec(h1h)) + f  # [2.14]


def actuator_injection(rho2: Array, delta2: Array, h2m, h2h) -> Vec:
    """``nu2 = rho2 e2 / (|e2| + delta2)``, ``e2 = C4^-1 w2 - h2h`` [3.7], (m,)."""
    return unit_injection(rho2, Vec(h2m) - h2h, delta2)


def actuator_fault_estimate(M_at, nu2, Delta_f_nom) -> Vec:
    """``fa_hat = g^-1 (nu2_eq - Delta_f_nominal) = M (nu2 - Delta_f_nom)`` [3.19], (m,)."""
    return M_at @ (Vec(nu2) - Delta_f_nom)


def actuator_smo_rhs(fbar_val, ginv, tau, nu2, g=None) -> Vec:
    """``h2h' = fbar(hh) + g(T^-1 hh) tau + nu2`` [3.4], with ``g = ginv^-1 = M^-1`` (pass
    ``g`` when it is at hand)."""
    gtau = Vec(sv.solve(ginv, tau)) if g is None else g @ Vec(tau)
    return Vec(fbar_val) + gtau + nu2


def corrected_state(C_out_inv, Ds, y, fs_hat) -> Vec:
    """Fault-corrected state ``x_hat = C_out^-1 (y - Ds fs_hat)`` [3.26], (n,)."""
    return C_out_inv @ (Vec(y) - Ds @ Vec(fs_hat))


def lowpass_rhs(r, u, tau_f: Array) -> Vec:
    """First-order residual filter ``r' = (u - r) / tau_f`` (reference §6)."""
    k = 1.0 / tau_f
    return (Vec(u) - r) * k


def eso_rhs(model: ELPlant, omega: Array, xe, q_meas, tau, dc_nom, mapping: str | bool) -> tuple:
    """Extended-state observer residual (an alternative to the SMO residual of reference §6).

    A linear-gain observer of ``[q; q'; a]`` per coordinate, ``a`` the unknown acceleration
    (actuator fault and unmodelled current), driven by the measured positions ``q_meas =
    (C_out^-1 y)[:m]`` and the commanded input ``tau``, with the model evaluated at its own
    estimate (so measurement noise does not enter the nonlinear terms). The raw positions, not
    the fault-corrected ``x_hat`` [3.26]: the correction would add the sensor estimate's slow
    noise (measured: thresholds 2-3x higher), and a sensor fault is the fs channel's to
    decide (it shows here as a transient on the coordinates along ``Ds``)::

        q_e' = v_e + l1 e,   v_e' = M(q_e)^-1 (tau + dc_nom - C v_e - D v_e - G) + a_e + l2 e,
        a_e' = l3 e,         e = q_meas - q_e,

    (``dc_nom`` enters as ``+dc_nom`` after ``M^-1`` for the "acceleration" current mapping,
    :func:`jaxftc.disturbances.plant_acceleration`), ``l1, l2, l3 = 3 w, 3 w^2, w^3``: the
    error dynamics of a double integrator with a constant disturbance have a triple pole at
    ``-w`` (``w = omega``, rad/s). It reads the positions, where a force step grows as
    ``a s^2 / 2`` (the detectability bound of :mod:`jaxftc.detectability`), while the actuator
    SMO [3.4] is driven by ``C4^-1 w2``.

    Args:
        xe: (3m,) ``[q_e; v_e; a_e]``. q_meas: (m,). tau: (m,) commanded input. dc_nom: (m,).
        mapping: the current mapping (``"force"``/``"acceleration"``; True/False accepted).
    Returns:
        ``(xe', fa_res)`` with ``fa_res = M(q_e) a_e`` (m,), the fault-force estimate.
    """
    if isinstance(mapping, bool):
        mapping = "force" if mapping else "acceleration"
    m = model.m
    xe = Vec(xe)
    qe, ve, ae = xe[:m], xe[m:2 * m], xe[2 * m:]
    e = Vec(q_meas) - qe
    w = omega
    l1, l2, l3 = 3.0 * w, 3.0 * w * w, w * w * w
    trig = model.trig_sv(qe)
    M = Mat(model.mass_sv(qe, trig))
    acc = plant_acceleration(mapping, lambda force: model.qddot(qe, ve, force, trig, M=M),
                             Vec(tau), dc_nom)
    dqe = ve + l1 * e
    dve = acc + ae + l2 * e
    dae = l3 * e
    return cat(dqe, dve, dae), M @ ae


# -- the protocol of user observers, residual generators and controllers ---------------------
#: parameter shapes of :class:`Param`: a scalar, a vector of ``m`` (coordinates) or ``n``
#: (states), an ``m x m`` matrix (a scalar gives ``s I``, a list of ``m`` the diagonal)
SHAPES = ("scalar", "m", "n", "mm")


@dataclasses.dataclass(frozen=True)
class Param:
    """Declaration of one parameter of a controller, observer or residual generator.

    Attributes:
        default: its value when the scenario's table does not give one (a number, or a
            nested tuple/list of numbers of the declared shape).
        shape: one of :data:`SHAPES`.
        bounds: ``None`` (any finite value), ``"positive"`` (every entry > 0; the tuner maps
            it by ``softplus``) or ``(lo, hi)`` (every entry in the interval ``[lo, hi]``; the
            tuner maps it by ``lo + (hi - lo) sigmoid``, which reaches an end only where the
            sigmoid rounds to 0 or 1).
        doc: one line for ``docs`` and messages (units).
    """

    default: Any
    shape: str = "scalar"
    bounds: Any = None
    doc: str = ""

    def __post_init__(self):
        if self.shape not in SHAPES:
            raise ValueError(f"Param shape {self.shape!r}; valid: {list(SHAPES)}")
        b = self.bounds
        if isinstance(b, list):
            b = tuple(b)
            object.__setattr__(self, "bounds", b)
        if not (b is None or b == "positive" or (
                isinstance(b, tuple) and len(b) == 2 and float(b[0]) < float(b[1]))):
            raise ValueError(f"Param bounds {b!r}: None, 'positive' or (lo, hi) with lo < hi")
        object.__setattr__(self, "default", _frozen(self.default))


def _frozen(v):
    """Lists as tuples (a declaration is hashable: part of the static loop structure)."""
    if isinstance(v, list | tuple):
        return tuple(_frozen(x) for x in v)
    if isinstance(v, np.ndarray):
        return _frozen(v.tolist())
    return float(v)


def declare(params: Mapping[str, Param] | tuple = ()) -> tuple[tuple[str, Param], ...]:
    """A parameter declaration ``{name: Param}`` as a hashable tuple of pairs."""
    items = params.items() if isinstance(params, Mapping) else params
    out = []
    for k, v in items:
        if not isinstance(k, str) or not k.isidentifier():
            raise ValueError(f"parameter name {k!r} must be an identifier")
        out.append((k, v if isinstance(v, Param) else Param(v)))
    return tuple(out)


def _shaped(v, shape: str, m: int, n: int, key: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if shape == "scalar":
        if a.ndim:
            raise ScenarioError(f"{key} must be a scalar, got shape {a.shape}")
        return a
    k = n if shape == "n" else m
    if shape in ("m", "n"):
        if a.ndim == 0:
            return np.full(k, float(a))
        if a.shape != (k,):
            raise ScenarioError(f"{key} must be a scalar or a list of {k} ({shape} = {k}), "
                                f"got shape {a.shape}")
        return a
    if a.ndim == 0:
        return float(a) * np.eye(m)
    if a.shape == (m,):
        return np.diag(a)
    if a.shape != (m, m):
        raise ScenarioError(f"{key} must be a scalar, a diagonal of {m} or an {m}x{m} "
                            f"matrix, got shape {a.shape}")
    return a


def param_values(decl: tuple, table: Mapping | None, m: int, n: int,
                 where: str) -> dict[str, np.ndarray]:
    """The values of a declaration from a scenario table ``[where]`` (defaults filled),
    shaped and checked against the bounds. Raises :class:`ScenarioError` naming
    ``where.key`` for an unknown key, a wrong shape, a non-finite value or one outside its
    bounds."""
    table = dict(table or {})
    names = [k for k, _ in decl]
    for k in table:
        if k not in names:
            raise ScenarioError(f"unknown key {k!r} in [{where}]; this {where} declares "
                                f"{names or 'no parameters'}")
    out = {}
    for k, pr in decl:
        key = f"{where}.{k}"
        v = table.get(k, pr.default)
        try:
            a = _shaped(v, pr.shape, m, n, key)
        except (TypeError, ValueError) as e:
            if isinstance(e, ScenarioError):
                raise
            raise ScenarioError(f"{key} must be numbers, got {v!r}") from None
        if not np.all(np.isfinite(a)):
            raise ScenarioError(f"{key} must be finite, got {v!r}")
        bad = bound_violation(a, pr)
        if bad:
            raise ScenarioError(f"{key} = {np.asarray(a).tolist()} {bad}")
        out[k] = a
    return out


def bound_violation(a, pr: Param) -> str | None:
    """What is wrong with ``a`` under ``pr.bounds`` (None: nothing). A matrix parameter's
    bounds apply to its diagonal when it is diagonal, else to every entry."""
    a = np.asarray(a, dtype=float)
    if pr.shape == "mm" and np.allclose(a, np.diag(np.diagonal(a))):
        a = np.diagonal(a)
    if pr.bounds == "positive" and not np.all(a > 0):
        return "must be > 0 (declared positive)"
    if isinstance(pr.bounds, tuple):
        lo, hi = (float(x) for x in pr.bounds)
        if not np.all((a >= lo) & (a <= hi)):
            return f"must lie in the declared interval [{lo:g}, {hi:g}]"
    return None


@dataclasses.dataclass(frozen=True)
class Context:
    """What a law sees at one evaluation of the closed loop (one realisation, time ``t``).

    Vectors are :class:`jaxftc.sv.Vec` in the loop (tuples of scalars with operators; index
    and slice them, ``jaxftc.sv.arr`` stacks one into an array); at the initial state
    (``init``) they are arrays.

    Attributes:
        t: time (s). model: the plant the laws assume (:class:`~jaxftc.plants.ELPlant`).
        design: the decoupling design. gains: the thesis' :class:`~jaxftc.closedloop.Gains`.
        loop: the :class:`~jaxftc.closedloop.LoopParams` (``C_out_inv``, ``q_lin``,
            ``current``, ``tau_max``). ref: ``(xd, xd', xd'')`` (m,) each.
        y: (n,) measurement [1.26]. w1, w2: the blocks of ``w = S y`` [2.8].
        x_meas: (n,) ``C_out^-1 y``. x_hat: (n,), fa_hat: (m,), fs_hat: (p,) the observer's
            estimates (no observer: ``x_meas`` and zeros). h2m: (m,) ``C4^-1 w2`` (None
            without the sensor SMO). zero: a scalar 0 of the loop's precision. trig: ``q ->
            model.trig_sv(q)`` computed once and materialised (pass it to ``model.mass_sv``,
            ``model.inverse_dynamics``, ...). bar: materialise a tree between kernels (an
            identity; see :func:`jaxftc.closedloop._bar`). mapping, dc_nom: the current's
            mapping and nominal value (m,).
    """

    t: Any
    model: ELPlant
    design: Design
    gains: Any
    loop: Any
    ref: tuple
    y: Any
    w1: Any
    w2: Any
    x_meas: Any
    x_hat: Any
    fa_hat: Any
    fs_hat: Any
    h2m: Any
    zero: Any
    trig: Callable
    bar: Callable
    mapping: Any
    dc_nom: Any

    @property
    def m(self) -> int:
        return self.model.m


@dataclasses.dataclass(frozen=True)
class Estimates:
    """An observer's output: ``x_hat`` (n,), ``fa_hat`` (m,), ``fs_hat`` (p,), ``h2m`` (m, or
    None), and ``aux``: anything its ``rhs`` reuses (computed once per evaluation)."""

    x_hat: Any
    fa_hat: Any
    fs_hat: Any
    h2m: Any = None
    aux: Any = None


def _size(size, m: int, n: int, p: int) -> int:
    return int(size(m, n, p) if callable(size) else size)


@dataclasses.dataclass(frozen=True)
class Observer:
    """An observer: ``estimate(ctx, params, state) -> Estimates`` before the controller and
    ``rhs(ctx, params, state, est, tau) -> dstate`` after it (``tau`` (m,): the commanded,
    saturated input). ``params``: a :func:`declare` d declaration (values from the scenario's
    ``[observer]`` table in ``LoopParams.user["observer"]``); ``size``: the state's length
    (an int or ``(m, n, p) -> int``); ``init(ctx, params) -> (size,)`` array (ctx at
    ``t = 0`` with arrays; default zeros). ``actuator``: it estimates the actuator fault
    (``fa_hat``). ``slots="smo"``: the state lives in the sensor/actuator SMO slots of
    :class:`~jaxftc.closedloop.LoopState` (``(z, q1h, q2h, h2h)``, the built-in SMOs);
    ``"obs"`` (a user observer): in ``LoopState.obs``.

    **Sampled part** (optional, a discrete-time observer such as the EKF + GLR bank,
    :func:`jaxftc.detectors.active.glr_observer`): ``sample(ctx, params, state, held, y, b)
    -> (state, held, outputs)`` is called by the driver once per noise hold, at its start
    ``t_b = b Ts`` (``ctx`` with arrays at ``t_b``; ``y`` (n,) the sample
    ``measure(x(t_b), t_b, nu_b)`` the loop reads there; ``b`` () int the hold's index;
    ``state`` (size,) the continuous state as an array). It returns the continuous state to
    go on from (size,), the new discrete state ``held`` (any pytree of arrays, kept in
    ``LoopState.held``, never integrated) and a dict of per-hold outputs (arrays, the same
    shapes every hold; :attr:`jaxftc.simulate.SimSpec.samples` records them).
    ``held_init(ctx, params) -> held`` gives the discrete state at ``t = 0`` (required with
    ``sample``).

    ``configure(sc, m, Ds, Ts, mapping) -> Observer`` (optional): an observer whose static
    structure comes from the scenario (the GLR bank's hypotheses and thresholds): the
    scenario's build calls it with the scenario dict, ``m``, the design's ``Ds`` (n, p), the
    sample time ``Ts`` (s) and the current's mapping, and runs the observer it returns
    (raising :class:`~jaxftc.errors.ScenarioError` naming the key for a bad table)."""

    name: str
    estimate: Callable
    rhs: Callable
    params: tuple = ()
    size: Any = 0
    init: Callable | None = None
    actuator: bool = True
    slots: str = "obs"
    sample: Callable | None = None
    held_init: Callable | None = None
    configure: Callable | None = None

    __jaxftc_protocol__ = "observer"

    def __post_init__(self):
        object.__setattr__(self, "params", declare(self.params))
        if (self.sample is None) != (self.held_init is None):
            raise ValueError(f"observer {self.name!r}: give both sample and held_init (the "
                             "discrete part's step and its state at t = 0) or neither")
        if self.sample is not None and self.slots != "obs":
            raise ValueError(f"observer {self.name!r}: a sampled observer keeps its state in "
                             "LoopState.obs (slots = 'obs')")

    def state_size(self, m: int, n: int, p: int) -> int:
        return _size(self.size, m, n, p)


@dataclasses.dataclass(frozen=True)
class Residual:
    """A residual generator of the actuator channels: ``rhs(ctx, params, state, tau) ->
    (dstate, fa_res)`` with ``fa_res`` (m,) the signal the residual filter low-passes
    (reference §6); state in ``LoopState.eso`` (its length ``size``, an int or ``(m, n, p)
    -> int``; ``init(ctx, params)`` its start, default zeros); parameters from the
    scenario's ``[residual]`` table."""

    name: str
    rhs: Callable
    params: tuple = ()
    size: Any = 0
    init: Callable | None = None

    __jaxftc_protocol__ = "residual"

    def __post_init__(self):
        object.__setattr__(self, "params", declare(self.params))

    def state_size(self, m: int, n: int, p: int) -> int:
        return _size(self.size, m, n, p)


def register_observer(name: str, estimate: Callable, rhs: Callable, **kw) -> Observer:
    """Build an :class:`Observer` and register it as ``name`` (:data:`jaxftc.registry.OBSERVERS`)."""
    obs = Observer(name, estimate, rhs, **kw)
    OBSERVERS.register(name, obs, origin=_current_origin(estimate))
    return obs


def register_residual(name: str, rhs: Callable, **kw) -> Residual:
    """Build a :class:`Residual` and register it as ``name`` (:data:`jaxftc.registry.RESIDUALS`)."""
    res = Residual(name, rhs, **kw)
    RESIDUALS.register(name, res, origin=_current_origin(rhs))
    return res


# -- the built-ins, through the same protocol ------------------------------------------------
def _smo_estimate(actuator: str):
    """The sensor SMO [3.3] with the corrected state [3.26], and the actuator observer
    (``"smo"`` [3.4], ``"linearized"`` at ``q_lin``, ``"none"``)."""

    def estimate(ctx: Context, prm, state) -> Estimates:
        d, g, model, m = ctx.design, ctx.gains, ctx.model, ctx.m
        z, q1h, q2h, h2h = state
        dq1h, dq2h, _, fs_hat = sensor_smo(d, g.rho1, g.delta1, z, q1h, q2h, ctx.w2)  # [3.3]
        x_hat = corrected_state(ctx.loop.C_out_inv, d.Ds, ctx.y, fs_hat)  # [3.26]
        h1h, h2m, xx = rebuild_state(d, q1h, q2h, ctx.w2)
        dz = ctx.w1
        dq1h, dq2h, fs_hat, x_hat, h1h, h2m, xx = ctx.bar((dq1h, dq2h, fs_hat, x_hat, h1h,
                                                            h2m, xx))
        fa_hat = Vec((ctx.zero,) * m)
        aux = (dz, dq1h, dq2h, None)
        if actuator != "none":
            smo = actuator == "smo"
            trig_x = ctx.trig(xx[:m])  # the model at the rebuilt state
            q_g = xx[:m] if smo else Vec(ctx.loop.q_lin)
            M_g = Mat(model.mass_sv(q_g, trig_x if smo else None))  # g^-1 at the rebuilt state
            M_g, g_g = ctx.bar((M_g, M_g.inv()))  # and g itself
            nu2 = actuator_injection(g.rho2, g.delta2, h2m, h2h)  # [3.7]
            df_nom = delta_f(ctx.mapping, ctx.dc_nom, lambda v: g_g @ v)  # [1.25]
            fa_hat = actuator_fault_estimate(M_g, nu2, df_nom)  # [3.19]
            fbar_val = fbar(d, model, h1h, h2m, xx, g_g if smo else None, trig_x)
            fa_hat, fbar_val, nu2 = ctx.bar((fa_hat, fbar_val, nu2))
            aux = (dz, dq1h, dq2h, (fbar_val, M_g, nu2, g_g))
        return Estimates(x_hat, fa_hat, fs_hat, h2m, aux)

    return estimate


def _smo_rhs(ctx: Context, prm, state, est: Estimates, tau) -> tuple:
    dz, dq1h, dq2h, act = est.aux
    if act is None:
        dh2h = (ctx.zero,) * len(state[3])
    else:
        fbar_val, M_g, nu2, g_g = act
        dh2h = actuator_smo_rhs(fbar_val, M_g, tau, nu2, g_g)  # [3.4]
    return dz, dq1h, dq2h, dh2h


def _off_estimate(ctx: Context, prm, state) -> Estimates:
    return Estimates(ctx.x_meas, Vec((ctx.zero,) * ctx.m),
                     Vec((ctx.zero,) * ctx.design.Ds.shape[1]))


def _off_rhs(ctx: Context, prm, state, est: Estimates, tau) -> tuple:
    return tuple((ctx.zero,) * len(s) for s in state)


for _a in ("smo", "linearized", "none"):
    register_observer(_a, _smo_estimate(_a), _smo_rhs, actuator=_a != "none", slots="smo")
#: no observer (``loop.observers = false``): ``x_hat = x_meas``, no fault estimates
OFF = Observer("off", _off_estimate, _off_rhs, actuator=False, slots="smo")


def _smo_residual(ctx: Context, prm, state, tau) -> tuple:
    return (), ctx.fa_hat  # the actuator observer's estimate [3.19] (reference §6)


def _eso_residual(ctx: Context, prm, state, tau) -> tuple:
    # raw positions: the sensor-fault correction x_hat [3.26] carries fs_hat's slow noise
    return eso_rhs(ctx.model, ctx.gains.omega_e, state, ctx.x_meas[:ctx.m], tau, ctx.dc_nom,
                   ctx.mapping)


def _eso_init(ctx: Context, prm):
    """At the measured position and velocity with ``a_e = 0``."""
    return jnp.concatenate([ctx.x_meas, jnp.zeros(ctx.m, dtype=ctx.loop.x0.dtype)])


register_residual("smo", _smo_residual)
register_residual("eso", _eso_residual, size=lambda m, n, p: 3 * m, init=_eso_init)
