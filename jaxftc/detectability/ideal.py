"""The ideal detector's signatures and deflections: the noise-free output difference with and
without each fault under the same known input, from the known state and current (see
:mod:`jaxftc.detectability`)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxftc.detectability.ceiling import _check_alpha
from jaxftc.disturbances import current_force
from jaxftc.faults import Faults, apply_actuator_faults, apply_sensor_faults

_TOL = 1e-9  # s, relative slack of the sample-time comparisons (in units of Ts)


# -- setup --------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Setup:
    """Everything the signature integration needs, from a scenario.

    Attributes:
        prep: the :class:`jaxftc.montecarlo.Prepared` fault-free scenario.
        classes: the faulty classes (``fa1..fam``, ``fs`` or ``fs1..fsp``), no ``none``.
        templates: :class:`Faults`, one row per entry of ``prep.classes`` (onset 0).
        sigma: (n,) noise standard deviation per output at ``noise_scale`` (output units).
        noise_scale: factor on the scenario's nominal sigma (and on ``dc(0)``).
        dc: (m,) current (N, N m) known to the detector, ``dc(0)`` scaled.
        Ts: s, noise hold (sample) time; dt: s, RK4 step; hold: steps per hold.
        t_dec: s after the onset, end of the samples used.
        onset_range: (lo, hi) s of the study.
        alpha: the false-alarm probability of the reported ``P_D``.
    """

    prep: Any
    classes: tuple[str, ...]
    templates: Faults
    sigma: np.ndarray
    noise_scale: float
    dc: np.ndarray
    Ts: float
    dt: float
    hold: int
    t_dec: float
    onset_range: tuple[float, float]
    alpha: float

    @property
    def n(self) -> int:
        return int(self.sigma.shape[0])


def _wrap_built(built):
    """The studies' view (:class:`~jaxftc.montecarlo.Prepared`) of a built scenario, one
    residual channel per fault channel (this bound estimates each fault channel itself)."""
    from jaxftc import studies as mc
    from jaxftc.scenarios import Residuals

    return mc.Prepared.of(built, Residuals.per_fault_channel(built.channels))


def setup(src, *, noise_scale: float | None = None, t_dec: float | None = None,
          fault_specs: Mapping[str, Mapping] | None = None, plant=None,
          sigma: Sequence[float] | None = None, alpha: float | None = None) -> Setup:
    """Prepare ``src`` (a scenario dict, a :class:`~jaxftc.montecarlo.Prepared` or a
    :class:`~jaxftc.scenarios.BuiltScenario`) for the signature integration.

    ``noise_scale`` (default the scenario's ``[montecarlo] noise_scale``, 1.1) scales the
    nominal sigma and ``dc(0)`` (:func:`jaxftc.montecarlo.scaled_params`); ``sigma`` (n,)
    replaces the scaled sigma outright. ``t_dec`` (s) defaults to the decision window's end
    (15 s). ``fault_specs`` overrides the class faults (``{"fa1": {"magnitude": 50}}``, on top
    of ``[montecarlo] faults``). ``plant`` replaces the scenario's plant (scenario dict only).
    """
    from jaxftc import scenarios
    from jaxftc import studies as mc

    if isinstance(src, mc.Prepared):
        if plant is not None:
            raise ValueError("plant= needs a scenario dict, not a Prepared")
        prep = src
    elif isinstance(src, scenarios.BuiltScenario):
        if plant is not None:
            raise ValueError("plant= needs a scenario dict, not a BuiltScenario")
        prep = _wrap_built(src)
    elif isinstance(src, Mapping):
        if plant is None:
            prep = mc.prepare(src)
        else:
            sc = dict(src)
            sc["faults"] = []
            prep = _wrap_built(scenarios.build(sc, decimate=0, plant=plant))
    else:
        raise ValueError(f"expected a scenario dict, a Prepared or a BuiltScenario, got {type(src)}")
    st = mc.settings(prep.scenario, noise_scale=noise_scale, alpha=alpha)
    ns = float(st["noise_scale"])
    if not ns > 0:
        raise ValueError(f"noise_scale must be > 0, got {ns}")
    a = float(st["alpha"])
    _check_alpha(a)
    td = float(st["window"][1]) if t_dec is None else float(t_dec)
    if not td > 0:
        raise ValueError(f"t_dec must be > 0 s, got {td}")
    fspecs = dict(st.get("faults", {}) or {})
    fspecs.update(fault_specs or {})
    params = mc.scaled_params(prep.built.params, ns)
    n = prep.built.params.plant.n
    if sigma is None:
        sig = np.asarray(params.noise.sigma, dtype=float)
    else:
        sig = np.asarray(sigma, dtype=float)
        if sig.shape != (n,):
            raise ValueError(f"sigma must have one value per output (n = {n}), got shape "
                             f"{sig.shape}")
    spec = prep.spec
    lo, hi = (float(v) for v in st["onset"])
    return Setup(prep=prep, classes=tuple(c for c in prep.classes if c != "none"),
                 templates=mc.class_faults(prep, fspecs), sigma=sig, noise_scale=ns,
                 dc=np.asarray(params.current.dc0, dtype=float),
                 Ts=spec.hold_steps * spec.dt, dt=float(spec.dt), hold=int(spec.hold_steps),
                 t_dec=td, onset_range=(lo, hi), alpha=a)


def output_mask(outputs, n: int) -> np.ndarray:
    """(n,) bool mask of the output rows a detector uses.

    ``outputs``: None (all rows), a length-n sequence of bools/0-1 values, or a string of
    1-based sensor numbers ``"4,5,6"`` (the CLI's ``--outputs``)."""
    if outputs is None:
        return np.ones(n, dtype=bool)
    if isinstance(outputs, str):
        try:
            idx = [int(v) for v in outputs.split(",") if v.strip()]
        except ValueError:
            raise ValueError(f"outputs: expected 1-based sensor numbers like '4,5,6', got "
                             f"{outputs!r}") from None
        bad = [i for i in idx if not 1 <= i <= n]
        if bad or not idx:
            raise ValueError(f"outputs: sensor numbers must be in 1..{n}, got {outputs!r}")
        mask = np.zeros(n, dtype=bool)
        mask[np.asarray(idx) - 1] = True
        return mask
    arr = np.asarray(outputs)
    if arr.shape != (n,):
        raise ValueError(f"outputs mask must have length n = {n} (one entry per output row), "
                         f"got shape {arr.shape}; for sensor numbers pass a string like '4,5,6'")
    if not np.all((arr == 0) | (arr == 1)):
        raise ValueError(f"outputs mask entries must be booleans or 0/1, got {arr.tolist()}")
    mask = arr.astype(bool)
    if not mask.any():
        raise ValueError("outputs mask selects no output row")
    return mask


def onset_grid(s: Setup, onsets: int | Sequence[float] = 5) -> np.ndarray:
    """Onset times (s): ``onsets`` evenly spaced over the study's range, or the given ones."""
    if isinstance(onsets, int | np.integer):
        if onsets < 1:
            raise ValueError(f"onsets must be >= 1, got {onsets}")
        lo, hi = s.onset_range
        return np.linspace(lo, hi, int(onsets)) if onsets > 1 else np.array([0.5 * (lo + hi)])
    arr = np.atleast_1d(np.asarray(onsets, dtype=float))
    if arr.size == 0 or np.any(arr < 0):
        raise ValueError(f"onset times must be >= 0 s, got {arr.tolist()}")
    return arr


# -- the signature integration (pure JAX) -------------------------------------------------

def _rk4(fun, t, x, dt):
    k1 = fun(t, x)
    k2 = fun(t + 0.5 * dt, x + 0.5 * dt * k1)
    k3 = fun(t + 0.5 * dt, x + 0.5 * dt * k2)
    k4 = fun(t + dt, x + dt * k3)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@partial(jax.jit, static_argnames=("mapping", "hold", "n_holds"))
def _signatures(plant, traj, C_out, faults: Faults, t0, dc, dt, *, mapping: str, hold: int,
                n_holds: int):
    """Noise-free output differences with and without each fault, under the same input.

    Args:
        plant: the true :class:`~jaxftc.plants.ELPlant`. traj: the reference.
        C_out: (n, n) output matrix. faults: :class:`Faults` with a leading batch axis B
            (fields (B, 1, ...)), one fault per batch entry.
        t0: (B,) s, start (a hold instant at or before the onset). dc: (m,) current.
        dt: s, RK4 step. mapping: the current mapping. hold: steps per hold. n_holds: holds.

    Returns:
        (B, n_holds, n) ``dy`` at ``t0 + k hold dt``, ``k = 1..n_holds``.
    """
    m = plant.m

    def ext(q):  # generalised force of the current
        return current_force(mapping, dc, lambda v: plant.mass(q) @ v)  # [1.25]

    def tau(t):  # the input that tracks the reference exactly against the current
        q, qd, qdd = traj(t)
        return plant.inverse_dynamics(q, qd, qdd) - ext(q)

    def one(f, t_start):
        def rhs(t, X):
            u = tau(t)
            out = []
            for x, force in ((X[0], u), (X[1], apply_actuator_faults(f, t, u))):
                q, v = x[:m], x[m:]
                out.append(jnp.concatenate([v, plant.qddot(q, v, force + ext(q))]))
            return jnp.stack(out)

        q0, v0, _ = traj(t_start)
        x0 = jnp.concatenate([q0, v0])
        X0 = jnp.stack([x0, x0])

        def inner(X, j):
            return _rk4(rhs, t_start + j * dt, X, dt), None

        def outer(X, k):
            X, _ = jax.lax.scan(inner, X, k * hold + jnp.arange(hold))
            t = t_start + (k + 1) * hold * dt
            y0 = C_out @ X[0]
            yf = apply_sensor_faults(f, t, C_out @ X[1])
            return X, yf - y0

        _, dy = jax.lax.scan(outer, X0, jnp.arange(n_holds))
        return dy

    return jax.vmap(one)(faults, t0)


def _row(f: Faults, i: int, onset: float) -> Faults:
    sl = jax.tree_util.tree_map(lambda a: a[i:i + 1], f)
    return dataclasses.replace(sl, onset=jnp.full((1,), float(onset), dtype=sl.onset.dtype))


@dataclasses.dataclass(frozen=True)
class _Sig:
    """Signatures of every faulty class at every onset: ``dy`` (C, O, N, n) at times ``t``
    (O, N) s, ``valid`` (O, N) bool (the samples in ``(onset, onset + t_dec]``)."""

    classes: tuple[str, ...]
    onsets: np.ndarray
    t: np.ndarray
    dy: np.ndarray
    valid: np.ndarray


def _signature_batch(s: Setup, classes: Sequence[str], onsets: np.ndarray) -> _Sig:
    params = s.prep.built.params
    idx = [s.prep.classes.index(c) for c in classes]
    n_holds = int(math.ceil(s.t_dec / s.Ts - _TOL)) + 1
    t0 = np.floor(onsets / s.Ts + _TOL) * s.Ts  # hold instant at or before each onset
    t0 = np.where(np.abs(onsets - t0) <= _TOL * s.Ts, onsets, t0)  # an onset on the grid
    rows = [_row(s.templates, i, o) for i in idx for o in onsets]
    if not rows:
        O = len(onsets)
        return _Sig(tuple(classes), onsets, np.zeros((O, 0)), np.zeros((0, O, 0, s.n)),
                    np.zeros((O, 0), dtype=bool))
    fb = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *rows)
    t0b = jnp.asarray(np.tile(t0, len(idx)))
    dy = _signatures(params.plant, params.traj, params.design.C_out, fb, t0b,
                     jnp.asarray(s.dc), s.dt, mapping=params.current.mapping, hold=s.hold,
                     n_holds=n_holds)
    dy = np.asarray(dy).reshape(len(idx), len(onsets), n_holds, s.n)
    t = t0[:, None] + s.Ts * np.arange(1, n_holds + 1)[None, :]
    eps = _TOL * s.Ts
    valid = (t > onsets[:, None] + eps) & (t <= onsets[:, None] + s.t_dec + eps)
    return _Sig(tuple(classes), onsets, t, dy, valid)


def _check_class(s: Setup, cls: str) -> None:
    if cls not in s.prep.classes:
        raise ValueError(f"unknown class {cls!r}; classes of this scenario: "
                         f"{list(s.prep.classes)}")


def fault_signature(src, cls: str, onset: float, **kw) -> tuple[np.ndarray, np.ndarray]:
    """The fault signature of class ``cls`` with onset ``onset`` (s).

    ``src``: a scenario dict, a :class:`~jaxftc.montecarlo.Prepared`, a
    :class:`~jaxftc.scenarios.BuiltScenario` or a :class:`Setup`; ``kw`` as in :func:`setup`.

    Returns:
        ``t`` (N,) s, the noise-hold sample times in ``(onset, onset + t_dec]``, and ``dy``
        (N, n), the noise-free output difference with and without the fault under the same
        input, every output row (units of the outputs). ``none`` gives zeros.
    """
    if isinstance(src, Setup) and kw:
        raise ValueError(f"options {sorted(kw)} need a scenario, not a Setup")
    s = src if isinstance(src, Setup) else setup(src, **kw)
    _check_class(s, cls)
    onset = float(onset)
    if not onset >= 0:
        raise ValueError(f"onset must be >= 0 s, got {onset}")
    sig = _signature_batch(s, [cls] if cls != "none" else [s.classes[0]], np.array([onset]))
    v = sig.valid[0]
    dy = sig.dy[0, 0][v]
    return sig.t[0][v], (np.zeros_like(dy) if cls == "none" else dy)


def _check_sigma(sigma: np.ndarray, mask: np.ndarray) -> None:
    if np.any(~(sigma[mask] > 0)):
        raise ValueError(f"noise sigma must be > 0 on every selected output, got "
                         f"{sigma.tolist()} (is [noise] enabled in the scenario?)")


def _gram(sig: _Sig, sigma: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(O, C, C) Gram matrices of the whitened signatures over the valid samples."""
    _check_sigma(sigma, mask)
    w = np.where(mask, 1.0 / np.where(mask, sigma, 1.0), 0.0)
    z = sig.dy * w * sig.valid[None, :, :, None]
    return np.einsum("aoki,boki->oab", z, z)


def _deflection(s: Setup, sig: _Sig, mask: np.ndarray) -> dict:
    G = _gram(sig, s.sigma, mask)
    out = {}
    for j, c in enumerate(sig.classes):
        d = np.sqrt(np.maximum(G[:, j, j], 0.0))
        out[c] = {"d_prime": float(d.max()), "d_prime_min": float(d.min()),
                  "d_prime_max": float(d.max()), "d_prime_onsets": d.tolist()}
    return out


def deflection(src, *, outputs=None, onsets: int | Sequence[float] = 5, **kw) -> dict:
    """Neyman-Pearson deflection ``d'`` per faulty class (dimensionless).

    ``d'_c^2 = sum_k sum_i (dy_i(t_k) / sigma_i)^2`` over the samples in
    ``(onset, onset + t_dec]`` and the output rows of ``outputs`` (see :func:`output_mask`),
    at each onset of :func:`onset_grid`. ``src``/``kw`` as in :func:`fault_signature`.

    Returns:
        ``{class: {"d_prime": max over onsets (the bound), "d_prime_min", "d_prime_max",
        "d_prime_onsets": [per onset]}}``.
    """
    if isinstance(src, Setup) and kw:
        raise ValueError(f"options {sorted(kw)} need a scenario, not a Setup")
    s = src if isinstance(src, Setup) else setup(src, **kw)
    mask = output_mask(outputs, s.n)
    _check_sigma(s.sigma, mask)
    sig = _signature_batch(s, s.classes, onset_grid(s, onsets))
    return _deflection(s, sig, mask)


