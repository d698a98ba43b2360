"""The GLR isolation study (the README's headline: ``benchmarks/results-glr-confusion.json``)
at CI size, inside bands derived from the full study's rates and sampling errors."""

from __future__ import annotations

import json
import math

import pytest

from jaxftc import scenarios
from jaxftc.detectors import study as S

#: the GLR isolation study at CI size: runs per class and threshold runs
CI_PER_CLASS, CI_THR_RUNS = 40, 200


def _stored_glr_study() -> dict:
    from pathlib import Path

    return json.loads((Path(__file__).resolve().parents[1] / "benchmarks"
                       / "results-glr-confusion.json").read_text())


def ci_size_bounds(full: dict, variant: str, n: int, n_thr: int, z: float = 3.29) -> dict:
    """Acceptance bands of the CI-size study's accuracies from the full study's per-class
    rates p_c (``benchmarks/results-glr-confusion.json``, N runs per class). Two independent
    errors, each taken to its two-sided 99.9 % extent (z = 3.29) and added in quadrature:

    - sampling: n runs per class here, N there (p_c is itself an estimate);
    - thresholds from only n_thr runs: their true false-alarm rate per decision is Beta(m + 1,
      n_thr - m) (m = floor(alpha n_thr)), 99.9 % range [a_lo, a_hi] around alpha. It moves
      the one faulty class not saturated, fa3 (realistic d' = 1.18, docs/detectors.md: P_D =
      Q(Q^-1(a) - d')), by P_D(a_hi) - P_D(alpha) up and P_D(alpha) - P_D(a_lo) down, and the
      `none` class by a_hi - alpha down.

    Returns {"faulty": (lo, hi), "overall": (lo, hi)} as fractions."""
    from scipy import stats

    classes = full["classes"]
    N = full["runs_per_class"]
    p = {k: full["correct"][variant][k] / N for k in classes}
    alpha = full["alpha"]
    m = math.floor(alpha * n_thr)
    a_lo, a_hi = stats.beta(m + 1, n_thr - m).ppf([0.0005, 0.9995])
    pd = lambda a: stats.norm.sf(stats.norm.isf(a) - 1.18)  # noqa: E731
    out = {}
    for name, ks in (("faulty", [k for k in classes if k != "none"]), ("overall", classes)):
        K = len(ks)
        mean = sum(p[k] for k in ks) / K
        samp = z * math.sqrt(sum(p[k] * (1 - p[k]) * (1 / n + 1 / N) for k in ks)) / K
        up = (pd(a_hi) - pd(alpha)) / K
        down = math.hypot(pd(alpha) - pd(a_lo), (a_hi - alpha) if "none" in ks else 0.0) / K
        out[name] = (mean - math.hypot(samp, down), mean + math.hypot(samp, up))
    return out


def test_ci_size_bounds_are_tight_enough():
    """The bands of the CI-size study (measured 75.6 % faulty, 79.5 % overall on 24 Dec 2026)
    are narrower than 13 points: they exclude the SMO residuals' 25 %, a class lost (fa1,
    fa2 or fs: -25 points) and fa3 always found (+22 points); fa3 lost (-2.6 points) is
    within the sampling error at this size."""
    full = _stored_glr_study()
    b = ci_size_bounds(full, "llr_decision", CI_PER_CLASS, CI_THR_RUNS)
    lo, hi = b["faulty"]
    assert lo < 0.772 < hi and hi - lo < 0.13, b
    assert not lo <= 0.772 - 0.24 and not 0.772 + 0.22 <= hi
    assert b["overall"][0] < 0.813 < b["overall"][1] and b["overall"][1] - b["overall"][0] < 0.2


@pytest.mark.slow
def test_glr_isolation_study_at_ci_size():
    """The README's headline (`benchmarks/results-glr-confusion.json`: 77.2 % faulty, 81.3 %
    overall, 200 runs per class, thresholds from 1000 runs) at CI size: 40 runs per class,
    thresholds from 200 fault-free runs, the same protocol and seeds' scheme; the known-size
    LLR per decision inside the bands :func:`ci_size_bounds` derives from the full study's
    rates and sampling errors, and its two saturated classes (fa2, fs) at >= 95 %."""
    full = _stored_glr_study()
    sc = scenarios.load("thesis-ch3-noise")
    g = S.confusion(sc, CI_PER_CLASS, seed=0, thresholds_runs=CI_THR_RUNS, alpha=full["alpha"])
    v = g["variants"]["llr_decision"]
    b = ci_size_bounds(full, "llr_decision", CI_PER_CLASS, CI_THR_RUNS)
    print(S.table(g), b)
    assert b["faulty"][0] <= v["accuracy_faulty"] <= b["faulty"][1], (v, b)
    assert b["overall"][0] <= v["accuracy"] <= b["overall"][1], (v, b)
    ca = {c: r["accuracy"] for c, r in v["class_accuracy"].items()}
    assert ca["fa2"] >= 0.95 and ca["fs"] >= 0.95, ca
