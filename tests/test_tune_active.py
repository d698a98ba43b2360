"""The active loop's PD gains tuned for it (``thesis-ch3-noise-active-tuned``, docs/active.md,
``benchmarks/results-tune-active.json``): the shipped gains are the tuning run's, they
re-certify, the laws study's ``active-tuned`` variant takes exactly them, and a short held-out
check of the tracking gain."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxftc import scenarios, tuning
from jaxftc.studies.laws import LAWS

TUNED = "thesis-ch3-noise-active-tuned"
RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results-tune-active.json"


def _stored() -> dict:
    return json.loads(RESULTS.read_text())


def _gains(sc) -> dict:
    return {k: np.broadcast_to(np.asarray(sc["gains"][k], float), (3,)) for k in ("K0", "K1")}


def test_tuned_scenario_is_the_tuning_run_and_recertifies():
    """The scenario's K0, K1 are the stored run's tuned values; the re-certification of the
    tuning path passes for them (K0, K1 positive definite: the error dynamics of [3.27]
    e'' + K1 e' + K0 e = 0 Hurwitz, and every other check), and its PD poles are stable."""
    rec = _stored()
    sc = scenarios.load(TUNED)
    g = _gains(sc)
    for k in ("K0", "K1"):
        np.testing.assert_allclose(g[k], rec["gains_after"][k], rtol=1e-12)
    base = scenarios.load("thesis-ch3-noise-active")
    np.testing.assert_allclose(_gains(base)["K0"], rec["gains_before"]["K0"], rtol=1e-12)
    # only the PD gains differ from the loop it extends
    assert {k: v for k, v in sc.items() if k not in ("gains", "name", "description")} == \
        {k: v for k, v in base.items() if k not in ("gains", "name", "description")}
    assert {k for k in sc["gains"] if sc["gains"][k] != base["gains"].get(k)} == {"K0", "K1"}
    out = tuning.recertify(base, {k: v.tolist() for k, v in g.items()}, ("K0", "K1"))
    assert out["ok"], out["failures"]
    assert out["checks"]["K0_posdef"]["value"] > 0 and out["checks"]["K1_posdef"]["value"] > 0
    for k0, k1 in zip(g["K0"], g["K1"], strict=True):
        assert np.all(np.roots([1.0, k1, k0]).real < 0)
    # a sign flipped is refused (the check can fail)
    bad = {"K0": g["K0"].tolist(), "K1": (-g["K1"]).tolist()}
    assert not tuning.recertify(base, bad, ("K0", "K1"), raise_on_failure=False)["ok"]


def test_active_tuned_law_takes_only_the_pd_gains():
    """The laws study's variant copies the tuned K0, K1 and the active loop's tables; the study
    scenario's other gains (an edit with --set) stay."""
    study = scenarios.load("thesis-ch3-noise", sets=("gains.rho2=0.7",))
    s = LAWS["active-tuned"].scenario(study)
    tuned = scenarios.load(TUNED)
    assert s["gains"]["K0"] == tuned["gains"]["K0"] and s["gains"]["K1"] == tuned["gains"]["K1"]
    assert s["gains"]["rho2"] == 0.7
    assert s["loop"]["actuator_observer"] == "glr" and s["glr"] == tuned["glr"]
    a = LAWS["active"].scenario(study)
    assert a["gains"]["K0"] == study["gains"]["K0"]
    assert {k: v for k, v in a.items() if k != "gains"} == \
        {k: v for k, v in s.items() if k != "gains"}


def test_tuned_gains_track_better_held_out():
    """CI size: the tracking loss (mean square over [0, 40] s, the training fault layout
    benchmarks/tune-active-train.toml) of the tuned gains over K0 = K1 = I (reference §3) on 4
    realisations of a seed used neither in training (0) nor in the stored checks (11-16,
    1000003). Measured on seeds 11-16 (``ci_check`` of the results): ratio 0.685, standard
    deviation 0.028 between seeds; the upper bound is that mean + 3.29 standard deviations
    (0.78), well below 1 (no gain); the lower one, 0.5, 6.5 standard deviations below the
    mean (seed 7 measured 0.617). 21 s with an empty compilation cache (load 2.5)."""
    rec = _stored()["ci_check"]
    bound = rec["ratio_mean"] + 3.29 * rec["ratio_sd"]
    assert bound < 0.8
    sc = scenarios.load(TUNED, overlays=(str(RESULTS.parent / "tune-active-train.toml"),))
    prob = tuning.make_problem(sc, params=("K0", "K1"), t_final=40.0,
                               weights=tuning.LossWeights(tracking=1.0, estimate=0.0))
    u_identity = tuning.constraints.from_physical({"K0": np.ones(3), "K1": np.ones(3)},
                                                prob.params, prob.pz)
    keys = prob.keys(7, 4)
    before, comps, bad0 = prob.loss(u_identity, keys)
    after, _, bad1 = prob.loss(prob.u0(), keys)
    ratio = after / before
    print(f"tracking loss {before:.4g} -> {after:.4g}: ratio {ratio:.3f} (bound {bound:.3f})")
    assert bad0 == bad1 == 0
    assert 0.5 < ratio < bound
