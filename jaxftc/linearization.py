"""Linearisation of a built scenario: ``(A, B, C, D)`` of the plant at a state and input, or
of the whole closed loop's right-hand side around a trajectory point, and python-control's
``StateSpace`` of either.

The plant [1.25]: ``x = [q; q']``, ``x' = [q'; M(q)^-1 (tau + dc - C(q, q') q' - D(q, q') q'
- G(q))]`` (current mapping "force"; "acceleration" adds ``dc`` to ``q''``), ``y = C_out x``
[1.26]. ``A = df/dx``, ``B = df/dtau`` (n, m), ``C = C_out``, ``D = 0``. The default point is
the reference's start, ``q = xd(0)``, ``q' = xd'(0)``, with ``tau`` the inverse dynamics that
gives it the reference's acceleration ``xd''(0)`` (the input holding the reference).

The closed loop (:func:`jaxftc.closedloop.evaluate`): its state is every
:class:`~jaxftc.closedloop.LoopState` field stacked (plant, exo-state, observers, residual
filters), its inputs the sensor noise ``nu`` (n) and the current force ``dc`` (m), its
outputs the signals named in ``outputs`` (default the plant state ``x``).

Exposed as ``jaxftc.linearize``, ``jaxftc.linearize_loop`` and ``jaxftc.to_control``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class Linearization:
    """``(A, B, C, D)`` with the names of the states, inputs and outputs and the point;
    unpacks as ``A, B, C, D = lin``.

    Attributes:
        A: (N, N). B: (N, k). C: (r, N). D: (r, k) (NumPy, float64). states, inputs, outputs:
        their names. x: (N,) the state of the point. u: (k,) its input. t: its time (s).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    x: np.ndarray
    u: np.ndarray
    t: float = 0.0

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter((self.A, self.B, self.C, self.D))


def plant_rhs(plant, x, tau, dc=None, mapping: str = "force"):
    """``x' = [q'; q'']`` (n,) of ``plant`` at the state ``x`` (n,) under the input ``tau``
    (m,) and the current ``dc`` (m,, default 0) [1.25]."""
    import jax.numpy as jnp

    from jaxftc.disturbances import plant_acceleration

    m = plant.m
    x = jnp.asarray(x)
    q, qd = x[:m], x[m:]
    dc = jnp.zeros_like(q) if dc is None else jnp.asarray(dc)
    qdd = plant_acceleration(mapping, lambda force: plant.qddot(q, qd, force), jnp.asarray(tau),
                             dc)
    return jnp.concatenate([qd, qdd])


def reference_point(built, t: float = 0.0, *, model: bool = False) -> tuple[np.ndarray,
                                                                             np.ndarray]:
    """``(x, tau)``: the reference's state at ``t`` (``[xd; xd']``) and the input that gives
    the plant (the model plant with ``model``) the reference's acceleration ``xd''`` there."""
    import jax.numpy as jnp

    p = built.params
    plant = p.model if model else p.plant
    xd, xd_d, xd_dd = p.traj(jnp.asarray(float(t)))
    tau = plant.inverse_dynamics(xd, xd_d, xd_dd)
    return np.concatenate([np.asarray(xd), np.asarray(xd_d)]), np.asarray(tau)


def _names(built) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    c = tuple(built.coords)
    states = (*c, *(f"{k}_dot" for k in c))
    inputs = tuple(f"tau{i + 1}" for i in range(len(c)))
    outputs = tuple(f"y{i + 1}" for i in range(len(states)))
    return states, inputs, outputs


def linearize(built, x: Any = None, tau: Any = None, *, model: bool = False,
              dc: Any = None) -> Linearization:
    """``(A, B, C, D)`` of the plant of ``built`` (a :class:`~jaxftc.scenarios.BuiltScenario`;
    its model plant with ``model=True``) at the state ``x`` (n,) and input ``tau`` (m,):
    ``A = df/dx`` (n, n), ``B = df/dtau`` (n, m) of :func:`plant_rhs`, ``C = C_out`` (n, n),
    ``D = 0`` (n, m). Defaults: ``x`` the reference's start and ``tau`` the inverse dynamics
    giving it the reference's acceleration (:func:`reference_point`); at a given ``x``,
    ``tau`` the inverse dynamics of zero acceleration (``C q' + D q' + G``: the input holding
    it); ``dc`` (m,) the current (default 0)."""
    import jax
    import jax.numpy as jnp

    p = built.params
    plant = p.model if model else p.plant
    m, n = plant.m, 2 * plant.m
    x_ref, tau_ref = reference_point(built, model=model)
    x = x_ref if x is None else np.asarray(x, dtype=float)
    if x.shape != (n,):
        raise ValueError(f"x must have shape ({n},) (q and q' of the {m} coordinates "
                         f"{list(built.coords)}), got {x.shape}")
    if tau is None:  # the input holding the state: no acceleration (the reference's at x_ref)
        tau = tau_ref if np.array_equal(x, x_ref) else np.asarray(
            plant.inverse_dynamics(jnp.asarray(x[:m]), jnp.asarray(x[m:]), jnp.zeros(m)))
    tau = np.asarray(tau, dtype=float)
    if tau.shape != (m,):
        raise ValueError(f"tau must have shape ({m},), got {tau.shape}")
    mapping = p.current.mapping

    def f(xx, uu):
        return plant_rhs(plant, xx, uu, dc, mapping)

    A, B = jax.jacfwd(f, argnums=(0, 1))(jnp.asarray(x), jnp.asarray(tau))
    C = np.asarray(p.design.C_out, dtype=float)
    states, inputs, outputs = _names(built)
    return Linearization(np.asarray(A), np.asarray(B), C, np.zeros((C.shape[0], m)), states,
                         inputs, outputs, x, tau)


def _noise_free(p):
    """``p`` (:class:`~jaxftc.closedloop.LoopParams`) with the noise and the current walk off."""
    import jax.numpy as jnp

    return dataclasses.replace(p, noise=dataclasses.replace(p.noise, sigma=jnp.zeros_like(
        p.noise.sigma)), current=dataclasses.replace(p.current, q_w=jnp.zeros_like(
            p.current.q_w)))


def _loop_state_at(built, t: float):
    """The closed loop's state at ``t`` on the noise-free run (noise and current walk off)."""
    import jax
    import jax.numpy as jnp

    from jaxftc.closedloop import initial_state

    p = _noise_free(built.params)
    cfg = built.spec.loop
    if t == 0.0:
        return p, initial_state(p, cfg, jnp.zeros(built.n))
    from jaxftc.simulate import simulate_jit

    steps = int(round(t / built.spec.dt))
    if steps < 1 or abs(steps * built.spec.dt - t) > 1e-9 * max(1.0, t):
        raise ValueError(f"t = {t:g} s must be a non-negative multiple of sim.dt = "
                         f"{built.spec.dt:g} s")
    spec = dataclasses.replace(built.spec, n_steps=steps, decimate=0, record=(), reduce=(),
                               exceed=())
    return p, simulate_jit(p, jax.random.key(0), spec).final


def linearize_loop(built, t: float = 0.0, *, X=None,
                   outputs: Sequence[str] = ("x",)) -> Linearization:
    """``(A, B, C, D)`` of the closed loop's right-hand side
    (:func:`jaxftc.closedloop.evaluate`) of ``built`` around its noise-free run at time ``t``
    (s; a multiple of ``sim.dt``; 0: the initial state, else the loop simulated there), or at
    the state ``X`` (a :class:`~jaxftc.closedloop.LoopState`): states every ``LoopState``
    field stacked (N,), inputs the sensor noise ``nu`` (n) and the current ``dc`` (m), outputs
    the signals ``outputs`` stacked (:data:`jaxftc.closedloop.SIGNALS`). The faults act as
    they do at ``t``."""
    import jax
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree

    from jaxftc import closedloop, signals, sv

    if t < 0:
        raise ValueError(f"t must be >= 0 s, got {t}")
    bad = [s for s in outputs if s not in closedloop.SIGNALS or s == "t"]
    if bad:
        raise ValueError(f"unknown output signal(s) {bad}; valid: "
                         f"{[s for s in closedloop.SIGNALS if s != 't']}")
    # the given state, else the noise-free run's at t (simulated only then)
    p, X0 = (_noise_free(built.params), X) if X is not None else _loop_state_at(built, float(t))
    cfg = built.spec.loop
    flat, unravel = ravel_pytree(X0)
    n, m = built.n, built.m
    dc0 = jnp.asarray(p.current.dc0)
    tt = jnp.asarray(float(t), dtype=flat.dtype)

    def rhs(z, w):
        dX, sig = closedloop.evaluate(p, cfg, unravel(z), tt, w[:n], w[n:])
        dflat, _ = ravel_pytree(closedloop.as_arrays(dX))
        y = jnp.concatenate([sv.arr(sig[s]) for s in outputs])
        return dflat, y

    w0 = jnp.concatenate([jnp.zeros(n, flat.dtype), dc0.astype(flat.dtype)])
    (A, B), (C, D) = jax.jacfwd(rhs, argnums=(0, 1))(flat, w0)
    fields = [(f.name, np.asarray(getattr(X0, f.name)).size)
              for f in dataclasses.fields(closedloop.LoopState)]
    states = tuple(f"{name}{i + 1}" for name, k in fields for i in range(k))
    sizes = signals.sizes(m, n, built.p)
    outs = tuple(f"{s}{i + 1}" for s in outputs for i in range(sizes[s]))
    inputs = (*(f"nu{i + 1}" for i in range(n)), *(f"dc{i + 1}" for i in range(m)))
    return Linearization(np.asarray(A), np.asarray(B), np.asarray(C), np.asarray(D), states,
                         inputs, outs, np.asarray(flat), np.asarray(w0), float(t))


def to_control(lin: Linearization, dt: float | None = None):
    """python-control's ``StateSpace`` of ``lin`` (continuous; ``dt`` given: that sampling
    time, the matrices as they are), with its state, input and output names. Needs
    python-control (``pip install jaxftc[control]``)."""
    try:
        import control
    except ImportError as e:  # pragma: no cover - the optional extra
        raise ImportError("to_control needs python-control: pip install 'jaxftc[control]' "
                          "(or pip install control)") from e
    kw = {} if dt is None else {"dt": dt}
    return control.ss(lin.A, lin.B, lin.C, lin.D, states=list(lin.states),
                      inputs=list(lin.inputs), outputs=list(lin.outputs), **kw)
