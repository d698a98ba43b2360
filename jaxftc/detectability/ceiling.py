"""Accuracy ceilings from deflections ``d'``: the Neyman-Pearson detection probability, the
best false-alarm rate, the Bayes-optimal classifier of known signatures, the average over
the onset distribution (see :mod:`jaxftc.detectability`)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

#: the thesis' isolation accuracy (Table 3.2), the default target
TARGET = 0.875
#: Monte Carlo samples per class of :func:`bayes_accuracy`
BAYES_SAMPLES = 100_000


# -- Gaussian tail ------------------------------------------------------------------------

def _Q(x):
    """Gaussian tail ``Q(x) = P(N(0, 1) > x)``."""
    from scipy.stats import norm

    return norm.sf(x)


def _Qinv(p):
    """Inverse of :func:`_Q`."""
    from scipy.stats import norm

    return norm.isf(p)


def _check_alpha(alpha: float) -> None:
    try:
        ok = 0.0 < float(alpha) < 1.0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")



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


def onset_average(d_onsets: Sequence[float], onsets: Sequence[float], alpha: float) -> float:
    """``P_D`` at false-alarm ``alpha`` averaged over onsets uniform on ``[min, max]`` of
    ``onsets`` (s), from ``d'`` at those onsets (trapezoidal rule; one onset: its ``P_D``).

    The study draws the onset uniformly, so its detection probability is this average, not
    the value at the best onset (which bounds it from above)."""
    _check_alpha(alpha)
    d = np.asarray(d_onsets, dtype=float)
    o = np.asarray(onsets, dtype=float)
    if d.shape != o.shape or d.ndim != 1 or d.size == 0:
        raise ValueError(f"need one d' per onset, got shapes {d.shape} and {o.shape}")
    if np.any(~(d >= 0)):
        raise ValueError(f"d' must be >= 0, got {d.tolist()}")
    order = np.argsort(o)
    o, pd = o[order], _Q(_Qinv(float(alpha)) - d[order])
    if o[-1] - o[0] <= 0:
        return float(np.mean(pd))
    return float(np.sum(0.5 * (pd[1:] + pd[:-1]) * np.diff(o)) / (o[-1] - o[0]))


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


def _bisect_scale(fun, target: float, s0: float, rtol: float = 1e-6,
                  span: float = 1e6) -> float | None:
    """Noise scale ``s`` (a factor on the nominal sigma) where the non-increasing ``fun(s)``
    crosses ``target`` (to ``rtol``); None if it is below the target at every scale in
    ``[s0 / span, s0 span]``, inf if it is above it there."""
    lo, hi = s0 / span, s0 * span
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
        if hi / lo < 1 + rtol:
            break
    return math.sqrt(lo * hi)


