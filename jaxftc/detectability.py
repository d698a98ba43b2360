"""What any detector could do: an information-theoretic ceiling on the isolation study (reference §6).

The isolation study (``jaxftc confusion``) asks our observers to tell the classes ``fa1..fam``,
``fs`` and ``none`` apart from noisy outputs. This module bounds what *any* detector could
achieve on the same problem, so that a published accuracy (the thesis' 87.5 %) can be called
reachable or not.

Model (every assumption makes the detector stronger, so the results are upper bounds):

- The detector sees the outputs sampled once per noise hold, ``y_k = y(t_k) + n_k`` with
  ``t_k = k Ts`` and ``n_k ~ N(0, diag(sigma^2))`` independent: the zero-order-held noise of
  reference §1.2 is constant within a hold, so one sample per hold *is* the sampled-data sensor. (A
  continuous-time detector could also exploit the differences of the noise-free signal within
  a hold, where the noise does not change; that is why the bound is stated per sample.)
- It knows the onset, the fault's kind and size, the input applied, the plant, the initial
  state exactly, and the current (``dc(0)``; no random walk). The current random walk (std
  ``sqrt(q_w t)``, about 0.13 N over 15 s at noise scale 1.1) and the 10 % mismatch between
  ``dc(0)`` and the observers' ``dc_nom`` (0.1 N) are unknown to a real detector and would
  lower the detectability of the actuator faults further.
- Fault signature: the noise-free output difference with and without the fault under the
  SAME known input, ``dy(t) = C_out (x_f(t) - x_0(t)) + Ds fs(t)`` (sensor faults add to
  ``y``, :func:`jaxftc.faults.apply_sensor_faults`). ``x_0`` is the plant driven by the input
  that makes it track the reference exactly against the known current, ``tau(t) = M(qd) qd'' +
  C qd' + D qd' + G - f_c(qd)`` along the reference ``qd(t)`` (``f_c = dc`` for the "force"
  current mapping, ``M(q) dc`` for "acceleration"), so ``x_0`` is the reference; ``x_f`` is the
  same plant with the same ``tau(t)`` through the actuator fault
  (:func:`jaxftc.faults.apply_actuator_faults`). Both are integrated from the reference state
  at the last hold instant before the onset (the fault is zero before it) with RK4 at the
  scenario's ``dt``, in one jitted ``lax.scan``. Conditioning on the applied input is what a
  feedback loop allows: the likelihood of the outputs given the input sequence factorises,
  and the input terms cancel in the likelihood ratio.
- Neyman-Pearson deflection of class ``c`` over the samples in ``(onset, onset + T_dec]``
  (``T_dec`` = the decision window's end, 15 s after the onset):
  ``d'_c^2 = sum_k sum_i (dy_i(t_k) / sigma_i)^2`` over the selected output rows.

From ``d'``: the best test between "none" and ``c`` at false-alarm probability ``alpha`` has
``P_D = Q(Q^-1(alpha) - d')``; a classifier's accuracy on class ``c`` is at most ``P_D`` at
``alpha`` = its rate of wrong decisions on "none", so over ``K`` equally frequent classes
(``K - 1`` faulty ones and "none") the accuracy is at most
``A(alpha) = [(1 - alpha) + sum_c Q(Q^-1(alpha) - d'_c)] / K`` (:func:`accuracy_ceiling`). It
ignores confusions between faults, so it is loose when two signatures look alike; the
Bayes-optimal (minimum-distance) classifier's accuracy for the known signatures
(:func:`bayes_accuracy`, from the Gram matrix of the whitened signatures, Monte Carlo in their
span) is the exact optimum of the same model and accounts for them.

Onsets: the signature depends weakly on the onset (through ``M(psi)`` and the trajectory), so
it is computed at a few onsets evenly spread over the study's range; ``d_prime`` is the max
over them (the bound), ``d_prime_min``/``d_prime_max`` show the spread.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxftc.faults import Faults, apply_actuator_faults, apply_sensor_faults

#: the thesis' isolation accuracy (Table 3.2), the default target
TARGET = 0.875
#: Monte Carlo samples per class of :func:`bayes_accuracy`
BAYES_SAMPLES = 100_000
_TOL = 1e-9  # s, relative slack of the sample-time comparisons (in units of Ts)


# -- Gaussian tail ------------------------------------------------------------------------

def _Q(x):
    """Gaussian tail ``Q(x) = P(N(0, 1) > x)``."""
    from scipy.stats import norm

    return norm.sf(x)


def _Qinv(p):
    """Inverse of :func:`_Q`."""
    from scipy.stats import norm

    return norm.isf(p)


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
    """A :class:`~jaxftc.montecarlo.Prepared` around a :class:`~jaxftc.scenarios.Built`
    (enough for :func:`~jaxftc.montecarlo.class_faults`)."""
    from jaxftc import montecarlo as mc

    ch = tuple(built.channels)
    return mc.Prepared(scenario=dict(built.scenario), built=built, channels=ch,
                       elem=np.arange(len(ch)), scale=np.ones(len(ch)),
                       classes=(*ch, "none"), class_channels={c: (i,) for i, c in enumerate(ch)})


def setup(src, *, noise_scale: float | None = None, t_dec: float | None = None,
          fault_specs: Mapping[str, Mapping] | None = None, plant=None,
          sigma: Sequence[float] | None = None, alpha: float | None = None) -> Setup:
    """Prepare ``src`` (a scenario dict, a :class:`~jaxftc.montecarlo.Prepared` or a
    :class:`~jaxftc.scenarios.Built`) for the signature integration.

    ``noise_scale`` (default the scenario's ``[montecarlo] noise_scale``, 1.1) scales the
    nominal sigma and ``dc(0)`` (:func:`jaxftc.montecarlo.scaled_params`); ``sigma`` (n,)
    replaces the scaled sigma outright. ``t_dec`` (s) defaults to the decision window's end
    (15 s). ``fault_specs`` overrides the class faults (``{"fa1": {"magnitude": 50}}``, on top
    of ``[montecarlo] faults``). ``plant`` replaces the scenario's plant (scenario dict only).
    """
    from jaxftc import montecarlo as mc
    from jaxftc import scenarios

    if isinstance(src, mc.Prepared):
        if plant is not None:
            raise ValueError("plant= needs a scenario dict, not a Prepared")
        prep = src
    elif isinstance(src, scenarios.Built):
        if plant is not None:
            raise ValueError("plant= needs a scenario dict, not a Built")
        prep = _wrap_built(src)
    elif isinstance(src, Mapping):
        if plant is None:
            prep = mc.prepare(src)
        else:
            sc = dict(src)
            sc["faults"] = []
            prep = _wrap_built(scenarios.build(sc, decimate=0, plant=plant))
    else:
        raise ValueError(f"expected a scenario dict, a Prepared or a Built, got {type(src)}")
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


def _check_alpha(alpha: float) -> None:
    try:
        ok = 0.0 < float(alpha) < 1.0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")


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
        return dc if mapping == "force" else plant.mass(q) @ dc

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
    :class:`~jaxftc.scenarios.Built` or a :class:`Setup`; ``kw`` as in :func:`setup`.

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


# -- accuracy ceilings --------------------------------------------------------------------

def _dvec(d_primes: Mapping[str, float]) -> np.ndarray:
    d = np.array([float(v) for k, v in d_primes.items() if k != "none"], dtype=float)
    if np.any(~(d >= 0)):
        raise ValueError(f"d' must be >= 0, got {dict(d_primes)}")
    return d


def detection_probability(d_prime: float, alpha: float) -> float:
    """``P_D = Q(Q^-1(alpha) - d')`` of the Neyman-Pearson test at false-alarm ``alpha``."""
    _check_alpha(alpha)
    return float(_Q(_Qinv(alpha) - float(d_prime)))


def best_alpha(d_primes: Mapping[str, float]) -> tuple[float, float]:
    """``(A*, alpha*)``: the maximum over alpha of :func:`accuracy_ceiling` with "none".

    ``dA/dalpha = 0`` where ``sum_c exp(z d_c - d_c^2 / 2) = 1``, ``z = Q^-1(alpha)``
    (for one class ``alpha* = Q(d'/2)``); the left side increases with ``z``, so the root is
    unique when every ``d_c > 0``. If some ``d_c = 0``, ``A`` increases up to ``alpha -> 1``,
    where it is ``(K - 1) / K`` (always declare a fault).
    """
    from scipy.optimize import brentq
    from scipy.special import logsumexp

    d = _dvec(d_primes)
    K = d.size + 1
    n_inf = int(np.sum(np.isinf(d)))  # P_D = 1 at every alpha: they do not move alpha*
    d = d[np.isfinite(d)]
    if d.size == 0:
        return 1.0, 0.0  # no finite class: never a false alarm, every fault found
    if np.any(d == 0):
        return (K - 1) / K, 1.0

    def h(z):
        return logsumexp(z * d - 0.5 * d * d)

    lo, hi = -1.0, 1.0
    while h(lo) > 0:
        lo *= 2.0
    while h(hi) < 0:
        hi *= 2.0
    z = brentq(h, lo, hi, xtol=1e-14, rtol=1e-14)
    alpha = float(_Q(z))
    A = ((1.0 - alpha) + n_inf + float(np.sum(_Q(z - d)))) / K
    return float(A), alpha


def accuracy_ceiling(d_primes: Mapping[str, float], alpha: float | None,
                     include_none: bool = True) -> float:
    """Upper bound on the isolation accuracy over equally frequent classes.

    Args:
        d_primes: ``{class: d'}`` of the faulty classes (a "none" entry is ignored).
        alpha: the classifier's rate of wrong decisions on "none" (its false-alarm
            probability), in (0, 1); None: the maximum over alpha (needs ``include_none``).
        include_none: True: ``K = len(faulty) + 1`` classes, ``A = [(1 - alpha) + sum_c
            Q(Q^-1(alpha) - d'_c)] / K``; False: the faulty classes only (the thesis' Table
            3.2 measure), the mean over them of ``Q(Q^-1(alpha) - d'_c)``.
    """
    d = _dvec(d_primes)
    if alpha is None:
        if not include_none:
            raise ValueError("without the 'none' class the ceiling needs alpha: its supremum "
                             "over alpha is 1 (never declare 'none')")
        return best_alpha(d_primes)[0]
    _check_alpha(alpha)
    pd = _Q(_Qinv(float(alpha)) - d)
    if include_none:
        return float(((1.0 - alpha) + np.sum(pd)) / (d.size + 1))
    if d.size == 0:
        raise ValueError("no faulty class given")
    return float(np.mean(pd))


def bayes_accuracy(gram: np.ndarray, *, samples: int = BAYES_SAMPLES, seed: int = 0,
                   scale: float = 1.0) -> float:
    """Accuracy of the Bayes-optimal classifier of equally likely known signatures.

    ``gram`` (K, K): inner products ``<s_a, s_b>`` of the whitened signatures (include a zero
    row/column for "none"). The optimal rule picks the nearest signature; in the span of the
    signatures (coordinates ``P`` with ``P P' = gram``) the noise is standard normal, so the
    accuracy is estimated with ``samples`` draws per class (seeded: the same draws for every
    ``scale``, where ``scale`` divides every signature, i.e. multiplies the noise).
    """
    G = np.asarray(gram, dtype=float)
    K = G.shape[0]
    ev, U = np.linalg.eigh(0.5 * (G + G.T))
    keep = ev > 1e-12 * max(float(ev.max()), 1e-300)
    if not keep.any():
        return 1.0 / K
    P = U[:, keep] * np.sqrt(ev[keep])[None, :] / float(scale)  # (K, r)
    w = np.random.default_rng(seed).standard_normal((samples, P.shape[1]))
    # nearest signature to y = P_c + w: argmax_b <y, P_b> - |P_b|^2 / 2
    #   = argmax_b <w, P_b> + (P P')_cb - |P_b|^2 / 2 (the same draws for every class)
    wP = np.einsum("ki,bi->kb", w, P)
    PP = P @ P.T
    half = 0.5 * np.diag(PP)
    correct = 0
    for c in range(K):
        correct += int(np.sum(np.argmax(wP + (PP[c] - half)[None, :], axis=1) == c))
    return correct / (K * samples)


def _bisect_scale(fun, target: float, s0: float) -> float | None:
    """Noise scale ``s`` (a factor on the nominal sigma) where the non-increasing ``fun(s)``
    crosses ``target``; None if it is below the target at every scale in
    ``[1e-6, 1e6] s0``, inf if it is above it there."""
    lo, hi = s0 * 1e-6, s0 * 1e6
    if fun(lo) < target:
        return None
    if fun(hi) >= target:
        return math.inf
    for _ in range(100):
        mid = math.sqrt(lo * hi)
        if fun(mid) >= target:
            lo = mid
        else:
            hi = mid
        if hi / lo < 1 + 1e-6:
            break
    return math.sqrt(lo * hi)


# -- the study ----------------------------------------------------------------------------

def study(sc, *, noise_scale: float | None = 1.1, outputs=None,
          onsets: int | Sequence[float] = 5, t_dec: float | None = None,
          alpha: float | None = None, target: float = TARGET,
          fault_specs: Mapping[str, Mapping] | None = None, plant=None,
          bayes_samples: int = BAYES_SAMPLES) -> dict:
    """The detectability bound of a scenario's isolation study (JSON-able dict).

    ``noise_scale`` (default 1.1, the study's "10 % larger"; None: the scenario's
    ``[montecarlo] noise_scale``), ``outputs`` (:func:`output_mask`), ``onsets``
    (:func:`onset_grid`), ``t_dec`` (s, default the decision window's end), ``alpha`` (the
    false-alarm probability of the reported ``P_D``, default ``[montecarlo] alpha`` = 1 %).

    Returns a dict with ``classes`` (per faulty class: ``d_prime`` (max over onsets),
    ``d_prime_min/max/onsets``, ``pd_alpha`` = P_D at ``alpha``, the fault), ``ceiling``
    (``all_alpha``: A(alpha) with "none"; ``faulty_alpha``: mean P_D over the faulty classes;
    ``max_alpha`` and ``alpha_star``: the maximum over alpha with "none"; ``bayes_all`` /
    ``bayes_faulty``: the Bayes-optimal accuracy over all classes / forced choice among the
    faulty ones, max over onsets, with ``*_min``), ``noise_for_target`` (per ceiling: the
    noise scale on the nominal sigma where it reaches ``target``, the sigma and the PSD ``=
    sigma^2 Ts`` there; None: never reached, inf: reached at any noise) and the settings.
    """
    t_start = time.perf_counter()
    s = sc if isinstance(sc, Setup) else setup(sc, noise_scale=noise_scale, t_dec=t_dec,
                                               fault_specs=fault_specs, plant=plant,
                                               alpha=alpha)
    mask = output_mask(outputs, s.n)
    _check_sigma(s.sigma, mask)
    og = onset_grid(s, onsets)
    sig = _signature_batch(s, s.classes, og)
    G = _gram(sig, s.sigma, mask)  # (O, C, C)
    defl = _deflection(s, sig, mask)
    dmax = {c: v["d_prime"] for c, v in defl.items()}
    tmpl = s.templates
    from jaxftc.faults import KINDS

    classes = {}
    for c in s.classes:
        i = s.prep.classes.index(c)
        classes[c] = {**defl[c], "pd_alpha": detection_probability(dmax[c], s.alpha),
                      "fault": {"kind": KINDS[int(tmpl.kind[i])],
                                "magnitude": float(tmpl.magnitude[i]),
                                "duration": float(tmpl.duration[i])}}
    C = len(s.classes)
    G_all = np.zeros((len(og), C + 1, C + 1))  # "none" = the zero signature
    G_all[:, :C, :C] = G

    def bayes(Gs, scale=1.0):
        return [bayes_accuracy(g, samples=bayes_samples, scale=scale) for g in Gs]

    b_all, b_f = bayes(G_all), bayes(G)
    A_star, a_star = best_alpha(dmax)
    ceiling = {
        "all_alpha": accuracy_ceiling(dmax, s.alpha),
        "faulty_alpha": accuracy_ceiling(dmax, s.alpha, include_none=False),
        "max_alpha": A_star, "alpha_star": a_star,
        "bayes_all": max(b_all), "bayes_all_min": min(b_all),
        "bayes_faulty": max(b_f), "bayes_faulty_min": min(b_f),
    }

    def at(scale: float) -> dict:  # d' at the absolute noise scale `scale`
        return {c: v * s.noise_scale / scale for c, v in dmax.items()}

    o_best = int(np.argmax(b_all))
    o_best_f = int(np.argmax(b_f))
    funs = {
        "max_alpha": lambda x: best_alpha(at(x))[0],
        "faulty_alpha": lambda x: accuracy_ceiling(at(x), s.alpha, include_none=False),
        "bayes_all": lambda x: bayes_accuracy(G_all[o_best], samples=bayes_samples,
                                              scale=x / s.noise_scale),
        "bayes_faulty": lambda x: bayes_accuracy(G[o_best_f], samples=bayes_samples,
                                                 scale=x / s.noise_scale),
    }
    sigma_nom = s.sigma / s.noise_scale
    noise_for = {}
    for k, f in funs.items():
        x = _bisect_scale(f, target, s.noise_scale)
        if x is None or not math.isfinite(x):
            noise_for[k] = {"noise_scale": x, "sigma": None, "psd": None}
        else:
            sg = sigma_nom * x
            noise_for[k] = {"noise_scale": x, "sigma": sg.tolist(),
                            "psd": (sg * sg * s.Ts).tolist()}
    return {
        "scenario": s.prep.scenario.get("name", ""),
        "noise_scale": s.noise_scale, "sigma": s.sigma.tolist(),
        "psd": (s.sigma * s.sigma * s.Ts).tolist(), "Ts": s.Ts, "dt": s.dt,
        "t_dec": s.t_dec, "onsets": og.tolist(), "onset_range": list(s.onset_range),
        "outputs": [int(i) + 1 for i in np.flatnonzero(mask)], "alpha": s.alpha,
        "samples_per_onset": int(sig.valid.sum(axis=1).max()) if sig.valid.size else 0,
        "classes": classes, "ceiling": ceiling, "target": target,
        "noise_for_target": noise_for, "bayes_samples": bayes_samples,
        "wall_s": time.perf_counter() - t_start,
    }


def _fmt_scale(v: Mapping) -> str:
    x = v["noise_scale"]
    if x is None:
        return "never (not even noise-free)"
    if not math.isfinite(x):
        return "at any noise"
    psd = v["psd"]
    p = f"{psd[0]:.3g}" if len(set(np.round(psd, 15))) == 1 else \
        "[" + ", ".join(f"{q:.3g}" for q in psd) + "]"
    return f"noise scale {x:.3g} (sigma {v['sigma'][0]:.3g}, PSD {p})"


def table(s: Mapping) -> str:
    """The study of :func:`study` as text."""
    pct = f"{100 * s['alpha']:g} %"
    sig = s["sigma"]
    lines = [
        f"Detectability bound: {s['scenario']}, noise scale {s['noise_scale']:g} "
        f"(sigma {sig[0]:.3g}{'' if len(set(sig)) == 1 else ' ..'}), Ts {s['Ts']:g} s, "
        f"outputs {','.join(map(str, s['outputs']))}, samples in (onset, onset + "
        f"{s['t_dec']:g}] s ({s['samples_per_onset']} per output), onsets "
        f"{', '.join(f'{o:g}' for o in s['onsets'])} s",
        "known onset, size, input, initial state and current: an upper bound on any detector",
        "",
        f"{'class':<6} {'fault':<22} {'d_prime':>9} {'(min .. max over onsets)':>26} "
        f"{'P_D @ ' + pct:>12}",
    ]
    for c, v in s["classes"].items():
        f = v["fault"]
        desc = f"{f['kind']} {f['magnitude']:g}" + (f" over {f['duration']:g} s"
                                                   if f["duration"] else "")
        lines.append(f"{c:<6} {desc:<22} {v['d_prime']:>9.4g} "
                     f"{v['d_prime_min']:>12.4g} .. {v['d_prime_max']:<11.4g} "
                     f"{v['pd_alpha']:>12.4f}")
    ce = s["ceiling"]
    K = len(s["classes"]) + 1
    rows = [
        (f"all {K} classes, false-alarm rate {pct}", f"{ce['all_alpha']:.4f}"),
        (f"all {K} classes, best false-alarm rate ({ce['alpha_star']:.3g})",
         f"{ce['max_alpha']:.4f}"),
        (f"faulty classes only, false-alarm rate {pct}", f"{ce['faulty_alpha']:.4f}"),
        (f"Bayes-optimal, all {K} classes",
         f"{ce['bayes_all']:.4f} (min over onsets {ce['bayes_all_min']:.4f})"),
        ("Bayes-optimal, forced choice among the faults",
         f"{ce['bayes_faulty']:.4f} (min over onsets {ce['bayes_faulty_min']:.4f})"),
    ]
    lines += ["", "accuracy ceilings (equally frequent classes):"]
    lines += [f"  {a + ':':<48} {b}" for a, b in rows]
    lines += [
        "",
        f"noise at which the ceiling reaches {100 * s['target']:g} % (the thesis' accuracy; "
        "sigma and PSD of every selected output):",
    ]
    names = {"max_alpha": "all classes, best false-alarm rate",
             "faulty_alpha": f"faulty classes, false-alarm rate {pct}",
             "bayes_all": "Bayes-optimal, all classes",
             "bayes_faulty": "Bayes-optimal, faults only"}
    for k, v in s["noise_for_target"].items():
        lines.append(f"  {names.get(k, k) + ':':<48} {_fmt_scale(v)}")
    lines.append(f"({s['wall_s']:.1f} s)")
    return "\n".join(lines)
