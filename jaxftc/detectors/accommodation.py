"""Accommodation of confirmed faults in the EKF + GLR detector (Willsky-Jones direct
incorporation): the one home of the confirmation rule and of the accommodated faults' effect,
used by the watching loop's sequential accommodation (:func:`jaxftc.detectors.run.simulate_one`
with thresholds) and by the sampled observer of the active loop
(:func:`jaxftc.detectors.active.glr_observer`).

Confirmation: hypothesis ``h`` is confirmed when it has had the largest positive exceedance
``stat_h - T_h`` of its threshold for ``confirm`` consecutive samples. Incorporation: its
estimate ``(nu_hat, theta_hat)`` joins the accommodated faults (input ``+ f_h(t) b``, or output
``- f_h(t) D``), the state estimate is corrected by ``nu delta+`` and the covariance by
``delta+ delta+^T / C`` (``delta+`` the slot's posterior error-state signature, ``C`` its
signature energy), and the bank restarts.

Each hypothesis' accommodated fault is ``f_h(t) = base_h + nu_h l(t - theta_h)``. Its first
confirmation sets ``nu_h, theta_h = nu_hat, theta_hat`` (the hypothesis' profile: a ramp goes
on ramping to its estimated size). A later confirmation of the same hypothesis (the
remainder of a misestimated fault, or its disappearance: a step of the opposite sign) freezes
the earlier part at its present level and adds the remainder's present level, held:
``base_h = base_h + nu_h l(t_b - theta_h) + nu_hat l(age)``, ``nu_h = 0``. A remainder's own
ramp extrapolates ``nu_hat = level / l(age)`` from a young onset, where ``l(age)`` is small
and the size estimate noisy: accommodated so, a sensor ramp's corrections grew from one
confirmation to the next until the loop diverged (4 of 8 runs at the thesis' noise, a 3 m
ramp over 10 s); adding the remainder's size under the earlier onset applied a just-begun
ramp at its full size at once, the same runaway.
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


def level_at(cfg: glr.GLRConfig, h: Array, age_s: Array) -> Array:
    """:func:`level` of the hypothesis with the traced index ``h``."""
    lv = jnp.stack([level(hyp, age_s) for hyp in cfg.hypotheses])
    return lv[h]


def sizes(cfg: glr.GLRConfig, acc_base, acc_nu, acc_on, t) -> list:
    """The accommodated faults' sizes ``f_h(t) = base_h + nu_h l(t - theta_h)`` at ``t``, one
    scalar per hypothesis (``acc_*`` (H,) arrays or sequences of scalars)."""
    return [acc_base[i] + acc_nu[i] * level(h, t - acc_on[i])
            for i, h in enumerate(cfg.hypotheses)]


def compensation(cfg: glr.GLRConfig, acc_base: Array, acc_nu: Array, acc_on: Array,
                 t: Array, what: str, n: int) -> Array:
    """The accommodated faults' effect at time ``t`` (s): the input (m,) to add (``what =
    "act"``: ``sum f_h(t) b_h``) or the output (n,) to remove (``"sens"``: ``sum f_h(t)
    D_h``). ``acc_base``, ``acc_nu``, ``acc_on`` (H,): frozen parts, sizes, onsets (s)."""
    A = cfg.arrays()
    out = jnp.zeros(n, t.dtype)
    f = sizes(cfg, acc_base, acc_nu, acc_on, t)
    for i, h in enumerate(cfg.hypotheses):
        if (h.target == "actuator") == (what == "act"):
            out = out + f[i] * jnp.asarray(A[what][i])
    return out


def accommodate(cfg: glr.GLRConfig, Ts: float, stat: str, confirm: int, thr: Array,
                stats: dict, s: Array, P: Array, bank: glr.BankState, acc: tuple, tb: Array,
                K: Array, H: Array, refine: bool = False, dwell: int = 0) -> tuple:
    """The confirmation and incorporation step at sample time ``tb`` (all ``where``).

    Args:
        stat: the statistic compared (``"glr"`` or ``"llr"``, a key of ``stats``). confirm:
            samples. thr: (H,) thresholds (inf: never). stats: the bank's measurement step's.
        s (ns,), P (ns, ns): the posterior. acc: ``(acc_base (H,), acc_nu (H,), acc_on
            (H,), streak () int, candidate () int)``. K (ns, n), H (n, ns): the measurement's gain and output
            matrix (the signature corrected is the bank's posterior,
            :func:`jaxftc.detectors.glr.posterior`). refine: also refine the accommodated
            faults (:func:`_refinement`) when no hypothesis is confirmed. dwell: samples the
            bank must have accumulated since its last restart (the last incorporation)
            before a confirmation (0: none).
    Returns:
        ``(s, P, bank, acc, fired, fired_nu)``: ``fired`` () the confirmed hypothesis' index
        or -1, ``fired_nu`` its size estimate (0 when none).
    """
    acc_base, acc_nu, acc_on, streak, cand = acc
    ex = stats[stat] - thr
    h = jnp.argmax(ex)
    pos = ex[h] > 0
    streak = jnp.where(pos, jnp.where(h == cand, streak + 1, 1), 0)
    fire = (streak >= confirm) & (bank.k >= dwell)
    age, slot = stats["age"][h], stats["slot"][h]
    nu = stats["nu_hat"][h]
    if refine:
        r_fire, r_h, r_nu, r_age, r_slot = _refinement(cfg, bank, acc_base, acc_nu)
        r_fire = r_fire & ~fire
        h = jnp.where(r_fire, r_h, h)
        nu, age, slot = (jnp.where(r_fire, a, b) for a, b in
                         ((r_nu, nu), (r_age, age), (r_slot, slot)))
        fire = fire | r_fire
    delta = glr.posterior(cfg, bank, K, H, h, slot)
    C = bank.C[h, slot]
    s = jnp.where(fire, s + nu * delta, s)
    P = jnp.where(fire, P + jnp.outer(delta, delta) / jnp.where(C > 0, C, 1.0), P)
    age_s = age.astype(tb.dtype) * Ts
    onset = tb - age_s
    now = acc_base[h] + acc_nu[h] * level_at(cfg, h, tb - acc_on[h])  # the earlier part, frozen
    # the first part of a hypothesis takes its profile; a later one (a remainder) is the level
    # the bank sees now, held: a remainder's ramp size nu = level / l(age) extrapolates from a
    # young onset (l(age) small) and its errors grew from one confirmation to the next
    first = (acc_nu[h] == 0) & (acc_base[h] == 0)
    held = now + nu * level_at(cfg, h, age_s)
    acc_base = jnp.where(fire, acc_base.at[h].set(jnp.where(first, now, held)), acc_base)
    acc_on = jnp.where(fire, acc_on.at[h].set(onset), acc_on)
    acc_nu = jnp.where(fire, acc_nu.at[h].set(jnp.where(first, nu, 0.0)), acc_nu)
    fresh = glr.init_state(cfg, s.shape[0], s.dtype)
    bank = jax.tree_util.tree_map(lambda a, f: jnp.where(fire, f, a), bank, fresh)
    streak = jnp.where(fire, 0, streak)
    return (s, P, bank, (acc_base, acc_nu, acc_on, streak, h.astype(jnp.int32)),
            jnp.where(fire, h, -1), jnp.where(fire, nu, 0.0))


def _refinement(cfg: glr.GLRConfig, bank: glr.BankState, acc_base: Array, acc_nu: Array
                ) -> tuple:
    """The refinement of an accommodated sensor fault: once the bank (restarted at the last
    confirmation or refinement) has a full window, the remainder of every accommodated
    sensor hypothesis is estimated at the window's oldest onset, ``nu = d / C`` of the last
    slot (its size estimate from the whole window: standard deviation ``1 / sqrt(C)``), and
    the one with the largest ``|d| / sqrt(C)`` is incorporated as a remainder (its present
    level held), with no threshold. The sizes the bank made at the confirmations, from the
    few samples after an onset, are so corrected from a window of data every window; a fault
    never confirmed is never refined. Sensor faults only: a sensor fault's size error biases
    the filter's estimate and nothing absorbs it, while an actuator fault's is absorbed by
    the filter's disturbance state (refining those as well made the fa1 and fa2 classes
    2.5 % worse at the thesis' noise, docs/active.md). Returns ``(fire, h, nu, age,
    slot)``."""
    W = cfg.window
    age = (W - 1) * cfg.stride + bank.phase
    full = age <= bank.k - 1
    sensor = jnp.asarray([h.target == "sensor" for h in cfg.hypotheses])
    on = ((acc_nu != 0) | (acc_base != 0)) & sensor
    d, C = bank.d[:, W - 1], bank.C[:, W - 1]
    okC = C > 1e-300
    z = jnp.where(on & okC, jnp.abs(d) / jnp.sqrt(jnp.where(okC, C, 1.0)), -1.0)
    h = jnp.argmax(z)
    nu = jnp.where(okC[h], d[h] / jnp.where(okC[h], C[h], 1.0), 0.0)
    return full & (z[h] >= 0), h, nu, age, jnp.asarray(W - 1, jnp.int32)
