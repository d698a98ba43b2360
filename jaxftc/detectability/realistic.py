"""The realistic bound: the deflection ``d'`` of the known-size likelihood ratio when the state
and the current are estimated by a Kalman filter (onset and size known).

The ideal bound (:mod:`jaxftc.detectability.ideal`) knows the state and the current at the
onset. A real detector must estimate them: with the filter of :mod:`jaxftc.detectors.ekf`
(the model plant, the current as a random-walk state, the measurement covariance of the noise
at the study's scale) a fault of known profile and size ``nu0`` starting at sample ``theta``
shifts the innovations by ``nu0 G_k(theta)``, where the signature ``G`` is the fault
propagated through the plant and the filter (W-J eqs. 11-14, :mod:`jaxftc.detectors.glr`).
The innovations are white with covariance ``S_k``, so the Neyman-Pearson test of "fault from
``theta``" against "none" over the samples ``theta + 1 .. theta + N`` (``N = t_dec / Ts``)
is the known-size LLR with deflection

    d'^2 = nu0^2 C(theta),   C(theta) = sum_k G_k^T S_k^-1 G_k            (W-J eqs. 16-18, 23)

``S_k``, the gains and the Jacobians do not depend on the measured values once the
linearisation point is fixed: here the filter is linearised along the reference (the state
the loop tracks, the current ``dc``, the input ``tau(t)`` that tracks the reference against
it, averaged over each hold), started with its own initial covariance at ``t = 0``, so the
covariance has settled by the onset exactly as in the study. ``C`` is accumulated for every
onset on the hold grid by the GLR bank itself (zero innovations), one ``lax.scan``.

Matched filter: the filter's ``sigma`` and ``q_w`` are those of the noise at the study's
scale (the GLR study's filter is designed for the nominal noise and runs at 1.1 times it,
which can only lose). Unselected outputs (``outputs``) get a standard deviation ``1e6``
times larger (no information).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxftc.detectability.ideal import _TOL, Setup
from jaxftc.detectors import ekf, glr
from jaxftc.detectors.settings import hypotheses_from_faults
from jaxftc.disturbances import current_force

#: factor on the standard deviation of outputs a detector does not use
UNUSED_SIGMA = 1e6


def _hypotheses(s: Setup) -> tuple:
    return hypotheses_from_faults(s.prep.classes, s.templates)


def filter_params(s: Setup, mask: np.ndarray | None = None, sigma=None, **kw) -> ekf.EKFParams:
    """The filter of the realistic bound: the scenario's detector settings
    (:func:`jaxftc.detectors.run.make_params`, keywords ``kw``) with the current's random walk
    at the study's noise scale and the measurement ``sigma`` (n,) (default the setup's, the
    unselected outputs of ``mask`` made uninformative)."""
    from jaxftc import studies as mc
    from jaxftc.detectors import run as R

    sig = np.asarray(s.sigma if sigma is None else sigma, dtype=float)
    if mask is not None:
        sig = np.where(mask, sig, sig * UNUSED_SIGMA)
    params = mc.scaled_params(s.prep.built.params, s.noise_scale)
    return R.make_params(params, s.prep.spec, sigma=sig, **kw)


@partial(jax.jit, static_argnames=("ecfg", "gcfg", "mapping", "hold", "n_samples"))
def _C_of_onset(ep: ekf.EKFParams, plant, traj, dc, dt, *, ecfg: ekf.EKFConfig,
                gcfg: glr.GLRConfig, mapping: str, hold: int, n_samples: int):
    """``C`` (n_samples, H) of the onset ``gcfg.ref_age`` samples before each sample, along
    the reference (see the module doc)."""
    m = plant.m
    Ts = hold * dt
    H = ekf.output_matrix(ep)

    def tau(t):  # the input that makes the (true) plant track the reference against dc
        q, qd, qdd = traj(t)
        ext = current_force(mapping, dc, lambda v: plant.mass(q) @ v)  # [1.25]
        return plant.inverse_dynamics(q, qd, qdd) - ext

    def ref_state(t):
        q, qd, _ = traj(t)
        return jnp.concatenate([q, qd, dc])

    def step(c, k):
        P, bank = c
        t = k * Ts
        s = ref_state(t)
        up = ekf.update(ep, s, P, H @ s)
        first = k == 0
        P = jnp.where(first, P, up["P"])
        K = jnp.where(first, 0.0, up["K"])
        bank, stats = glr.measurement_step(gcfg, bank, jnp.zeros(H.shape[0], s.dtype),
                                           up["Sinv"], K, H, ~first)
        u = jnp.mean(jax.vmap(tau)(t + (jnp.arange(hold) + 0.5) * dt), axis=0)
        pr = ekf.predict(ep, ecfg, s, P, u)
        bank = glr.time_step(gcfg, bank, pr["F"], pr["Gu"], K, H)
        return (pr["P"], bank), stats["C_ref"]

    _, P0 = ekf.initial(ep, H @ ref_state(jnp.zeros((), dc.dtype)))
    bank0 = glr.init_state(gcfg, 3 * m, P0.dtype)
    _, C = jax.lax.scan(step, (P0, bank0), jnp.arange(n_samples))
    return C


@dataclasses.dataclass(frozen=True)
class KalmanDeflection:
    """``d'`` of the known-size LLR per faulty class and onset on the hold grid.

    Attributes: classes; onsets (O,) s (hold instants); d_prime (C, O); the filter's sigma
    (n,) and q_w (m,)."""

    classes: tuple[str, ...]
    onsets: np.ndarray
    d_prime: np.ndarray
    sigma: np.ndarray
    q_w: np.ndarray

    def at(self, onsets: Sequence[float]) -> np.ndarray:
        """(C, len(onsets)) ``d'`` at the hold instants nearest to ``onsets`` (s)."""
        o = np.asarray(onsets, dtype=float)
        i = np.clip(np.searchsorted(self.onsets, o - 0.5 * self._Ts), 0, len(self.onsets) - 1)
        return self.d_prime[:, i]

    @property
    def _Ts(self) -> float:
        return float(self.onsets[1] - self.onsets[0]) if len(self.onsets) > 1 else 1.0


def kalman_deflection(s: Setup, *, mask: np.ndarray | None = None, sigma=None,
                      onsets: Sequence[float] | None = None, **kw) -> KalmanDeflection:
    """The realistic ``d'`` (module doc) of every faulty class of ``s`` for each onset on the
    hold grid of ``s.onset_range`` (and of ``onsets``, s, if given), over ``t_dec`` s.

    ``mask`` (n,) bool: the outputs used; ``sigma`` (n,): the measurement standard deviation
    (default the setup's); ``kw``: detector settings of
    :func:`jaxftc.detectors.run.make_params` (``dc_rel0``, ``q_w`` ...)."""
    hyps = _hypotheses(s)
    ep = filter_params(s, mask, sigma, **kw)
    n_dec = int(round(s.t_dec / s.Ts))
    if n_dec < 1 or abs(n_dec * s.Ts - s.t_dec) > 1e-6 * s.Ts:
        raise ValueError(f"t_dec = {s.t_dec} s must be a whole number (>= 1) of noise holds "
                         f"Ts = {s.Ts} s for the realistic bound")
    lo, hi = s.onset_range
    extra = [] if onsets is None else [float(v) for v in onsets]
    th_lo = int(math.ceil(min([lo, *extra]) / s.Ts - _TOL))
    th_hi = int(math.floor(max([hi, *extra]) / s.Ts + _TOL))
    th_hi = max(th_hi, th_lo)
    params = s.prep.built.params
    D = np.asarray(params.design.Ds, dtype=float)
    gcfg = glr.GLRConfig(tuple(hyps), n_dec + 1, s.Ts, int(params.model.m),
                         tuple(tuple(float(v) for v in r) for r in D), n_dec, 1)
    ecfg = ekf.EKFConfig(s.Ts, 1, params.current.mapping == "force")
    C = _C_of_onset(ep, params.plant, params.traj, jnp.asarray(s.dc), s.dt, ecfg=ecfg,
                    gcfg=gcfg, mapping=params.current.mapping, hold=s.hold,
                    n_samples=th_hi + n_dec + 1)
    C = np.asarray(C)[th_lo + n_dec:th_hi + n_dec + 1]  # (O, H): onset theta = k - n_dec
    nu0 = np.abs([h.magnitude for h in hyps])
    d = (nu0[None, :] * np.sqrt(np.maximum(C, 0.0))).T
    return KalmanDeflection(tuple(h.name for h in hyps),
                            np.arange(th_lo, th_hi + 1) * s.Ts, d,
                            np.asarray(ep.sigma), np.asarray(ep.q_w))
