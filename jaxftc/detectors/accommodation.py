"""Accommodation of confirmed faults in the EKF + GLR detector (Willsky-Jones direct
incorporation): the one home of the confirmation rule and of the accommodated faults' effect,
used by the watching loop's sequential accommodation (:func:`jaxftc.detectors.run.simulate_one`
with thresholds) and by the sampled observer of the active loop
(:func:`jaxftc.detectors.active.glr_observer`).

Confirmation: hypothesis ``h`` is confirmed when it has had the largest positive exceedance
``stat_h - T_h`` of its threshold for ``confirm`` consecutive samples. Incorporation: its
estimate ``(nu_hat, theta_hat)`` joins the accommodated faults (input ``+ nu b l_a(t -
theta)``, or output ``- nu D l_s(t - theta)``), the state estimate is corrected by ``nu
delta+`` and the covariance by ``delta+ delta+^T / C`` (``delta+`` the slot's posterior
error-state signature, ``C`` its signature energy), and the bank restarts.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from jaxftc.detectors import glr


def level(h: glr.Hypothesis, age_s: Array) -> Array:
    """Profile of hypothesis ``h`` at ``age_s`` s after its onset (JAX, 0 before)."""
    if h.profile == "step" or h.duration == 0:
        return (age_s >= 0).astype(age_s.dtype)
    return jnp.clip(age_s / h.duration, 0.0, 1.0)


def compensation(cfg: glr.GLRConfig, acc_nu: Array, acc_on: Array, t: Array, what: str,
                 n: int) -> Array:
    """The accommodated faults' effect at time ``t`` (s): the input (m,) to add (``what =
    "act"``: ``sum nu_h b_h l_a(t - theta_h)``) or the output (n,) to remove (``"sens"``:
    ``sum nu_h D_h l_s(t - theta_h)``). ``acc_nu``, ``acc_on`` (H,): sizes and onsets (s)."""
    A = cfg.arrays()
    out = jnp.zeros(n, t.dtype)
    for i, h in enumerate(cfg.hypotheses):
        if (h.target == "actuator") == (what == "act"):
            out = out + acc_nu[i] * jnp.asarray(A[what][i]) * level(h, t - acc_on[i])
    return out


def accommodate(cfg: glr.GLRConfig, Ts: float, stat: str, confirm: int, thr: Array,
                stats: dict, s: Array, P: Array, bank: glr.BankState, acc: tuple, tb: Array,
                K: Array, H: Array) -> tuple:
    """The confirmation and incorporation step at sample time ``tb`` (all ``where``).

    Args:
        stat: the statistic compared (``"glr"`` or ``"llr"``, a key of ``stats``). confirm:
            samples. thr: (H,) thresholds (inf: never). stats: the bank's measurement step's.
        s (ns,), P (ns, ns): the posterior. acc: ``(acc_nu (H,), acc_on (H,), streak ()
            int, candidate () int)``. K (ns, n), H (n, ns): the measurement's gain and output
            matrix (the signature corrected is the bank's posterior,
            :func:`jaxftc.detectors.glr.posterior`).
    Returns:
        ``(s, P, bank, acc, fired, fired_nu)``: ``fired`` () the confirmed hypothesis' index
        or -1, ``fired_nu`` its size estimate (0 when none).
    """
    acc_nu, acc_on, streak, cand = acc
    ex = stats[stat] - thr
    h = jnp.argmax(ex)
    pos = ex[h] > 0
    streak = jnp.where(pos, jnp.where(h == cand, streak + 1, 1), 0)
    fire = streak >= confirm
    age, slot = stats["age"][h], stats["slot"][h]
    nu = stats["nu_hat"][h]
    delta = glr.posterior(cfg, bank, K, H, h, slot)
    C = bank.C[h, slot]
    s = jnp.where(fire, s + nu * delta, s)
    P = jnp.where(fire, P + jnp.outer(delta, delta) / jnp.where(C > 0, C, 1.0), P)
    onset = tb - age.astype(tb.dtype) * Ts
    new_on = jnp.where(acc_nu[h] == 0, onset, acc_on[h])
    acc_on = jnp.where(fire, acc_on.at[h].set(new_on), acc_on)
    acc_nu = jnp.where(fire, acc_nu.at[h].add(nu), acc_nu)
    fresh = glr.init_state(cfg, s.shape[0], s.dtype)
    bank = jax.tree_util.tree_map(lambda a, f: jnp.where(fire, f, a), bank, fresh)
    streak = jnp.where(fire, 0, streak)
    return (s, P, bank, (acc_nu, acc_on, streak, h.astype(jnp.int32)),
            jnp.where(fire, h, -1), jnp.where(fire, nu, 0.0))
