"""The active loop with a yaw disturbance in its filter and refined sensor faults
(``thesis-ch3-noise-active-yaw``, law ``active-yaw``, docs/active.md,
``benchmarks/results-laws-yaw.json``): the scenario is what it says and re-certifies, the
refinement corrects an accommodated sensor fault's size and never touches an actuator fault,
the dwell spaces the confirmations, and a bad ``refine`` or ``dwell_s`` is refused."""

from __future__ import annotations

import copy
import dataclasses
import math

import jax
import numpy as np
import pytest

from jaxftc import scenarios, tuning
from jaxftc.errors import ScenarioError
from jaxftc.simulate import simulate_jit
from jaxftc.studies.laws import LAWS

jax.config.update("jax_enable_x64", True)

YAW = "thesis-ch3-noise-active-yaw"
T_FINAL = 60.0
ONSET = 5.0
#: samples per hold window of the scenario's bank (window_s 20 s, Ts 0.1 s)
WINDOW = 200


def test_yaw_scenario_is_what_it_says_and_recertifies():
    """Against the tuned loop it extends: the filter's yaw walk (the true current has none),
    the cancelled disturbance estimate, the refinement, the dwell, the thresholds made for
    this filter and stiffer x, y gains, nothing else; K0, K1 re-certify (positive definite, the error
    dynamics of [3.27] Hurwitz) and the law ``active-yaw`` takes exactly these tables."""
    sc, base = scenarios.load(YAW), scenarios.load("thesis-ch3-noise-active-tuned")
    assert sc["glr"]["q_w"] == [1e-3, 1e-3, 1e-6] and sc["current"]["q_w"] == [1e-3, 1e-3, 0.0]
    assert sc["glr"]["cancel_current"] is True and sc["glr"]["refine"] is True
    assert {k for k in sc["glr"] if sc["glr"][k] != base["glr"].get(k)} == \
        {"q_w", "cancel_current", "refine", "dwell_s", "thresholds"}
    assert sc["gains"]["K0"][2] == base["gains"]["K0"][2]  # the yaw gains are the tuned ones
    assert {k: v for k, v in sc.items() if k not in ("gains", "glr", "name", "description")} == \
        {k: v for k, v in base.items() if k not in ("gains", "glr", "name", "description")}
    g = {k: sc["gains"][k] for k in ("K0", "K1")}
    out = tuning.recertify(base, g, ("K0", "K1"))
    assert out["ok"], out["failures"]
    for k0, k1 in zip(g["K0"], g["K1"], strict=True):
        assert np.all(np.roots([1.0, k1, k0]).real < 0)
    law = LAWS["active-yaw"].scenario(scenarios.load("thesis-ch3-noise"))
    assert law["glr"] == sc["glr"] and law["gains"]["K0"] == sc["gains"]["K0"]
    assert law["gains"]["rho2"] == scenarios.load("thesis-ch3-noise")["gains"]["rho2"]


def _scenario(fault: dict, refine: bool, dwell_s: float | None = None) -> dict:
    sc = copy.deepcopy(dict(scenarios.load(YAW)))
    sc["faults"] = [fault]
    sc["sim"] = {**sc["sim"], "t_final": T_FINAL}
    sc["glr"] = {**sc["glr"], "refine": refine}
    if dwell_s is not None:
        sc["glr"]["dwell_s"] = dwell_s
    return sc


@pytest.fixture(scope="module")
def runs():
    """Per fault and refine setting: noisy runs, keys 100.. (8 with the sensor fault, 2 with
    the actuator fault)."""
    faults = {"fs": {"kind": "ramp_hold", "target": "sensor", "channel": 0, "onset": ONSET,
                     "magnitude": 3.0, "duration": 10.0},
              "fa2": {"kind": "step", "target": "actuator", "channel": 1, "onset": ONSET,
                      "magnitude": 2.0}}
    out = {}
    for name, refine, dwell in (("fs", False, None), ("fs", True, None), ("fs", True, 0.0),
                                ("fa2", False, None), ("fa2", True, None)):
        b = scenarios.build(_scenario(faults[name], refine, dwell), record=("e",),
                            decimate=100)
        spec = dataclasses.replace(b.spec, samples=True)
        n = 8 if (name, dwell) == ("fs", None) else 2
        out[name, refine, dwell] = [simulate_jit(b.params, jax.random.key(100 + k), spec)
                                    for k in range(n)]
    return out


def test_refinement_corrects_a_sensor_fault_every_window(runs):
    """The sensor ramp (3 m over 10 s at 5 s) at the thesis' noise, 8 runs: after the
    confirmations, fs is refined once per window (200 samples after the previous
    incorporation, the bank full again; a threshold confirmation may come between), and the
    RMS error of the size accommodated at the end is well below the unrefined one's.
    Measured (keys 100-107): RMS error 0.060 m without refinement (largest 0.091), 0.022
    m with (largest 0.037)."""
    h = 3  # fs, the fourth hypothesis (fa1, fa2, fa3, fs)
    err0, err1 = [], []
    for plain, refined in zip(runs["fs", False, None], runs["fs", True, None], strict=True):
        assert bool(plain.ok) and bool(refined.ok)
        f0, f1 = np.asarray(plain.samples["fired"]), np.asarray(refined.samples["fired"])
        k0, k1 = np.flatnonzero(f0 >= 0), np.flatnonzero(f1 >= 0)
        assert np.all(f0[k0] == h) and np.all(f1[k1] == h), (f0[k0], f1[k1])
        # the runs are the same until the first refinement r, the first firing the plain
        # run does not have; it comes one full window after the firing before it
        r = next(k for k in k1 if k not in set(k0.tolist()))
        assert np.array_equal(k1[k1 < r], k0[k0 < r])
        before = k1[k1 < r][-1]
        assert r - before == WINDOW, (before, r)
        extra = k1[k1 >= r]
        gaps = np.diff(np.concatenate([[before], extra]))
        assert np.mean(gaps == WINDOW) >= 0.5, gaps
        assert np.all(np.abs(np.asarray(refined.samples["fired_nu"])[extra]) < 0.3)
        err0.append(float(np.asarray(plain.samples["acc_nu"])[-1, h]) - 3.0)
        err1.append(float(np.asarray(refined.samples["acc_nu"])[-1, h]) - 3.0)
    rms0, rms1 = np.sqrt(np.mean(np.square(err0))), np.sqrt(np.mean(np.square(err1)))
    print(f"fs size errors without refinement {np.round(err0, 4)} (RMS {rms0:.4f}), with "
          f"{np.round(err1, 4)} (RMS {rms1:.4f})")
    assert rms1 < 0.6 * rms0, (rms0, rms1)


def test_refinement_leaves_actuator_faults_alone(runs):
    """fa2 (2 N step): an actuator fault's size error is the disturbance state's to absorb,
    so with ``refine`` the run is the same bit for bit (refining actuator faults too made the
    fa1 and fa2 classes 2.5 % worse, docs/active.md)."""
    for plain, refined in zip(runs["fa2", False, None], runs["fa2", True, None], strict=True):
        assert np.any(np.asarray(plain.samples["fired"]) == 1)
        np.testing.assert_array_equal(np.asarray(plain.traj["e"]), np.asarray(refined.traj["e"]))
        np.testing.assert_array_equal(np.asarray(plain.final.obs), np.asarray(refined.final.obs))


def test_dwell_spaces_the_confirmations(runs):
    """``dwell_s = 10``: no two incorporations closer than 10 s (100 samples); without it
    the sensor ramp is confirmed again 2-4 s after the first confirmation (the bank sees the
    ramp's remainder at once), the spacing the thesis' overlapping faults turned into a
    cascade of growing, alternating actuator corrections (docs/active.md)."""
    assert scenarios.load(YAW)["glr"]["dwell_s"] == 10.0
    for res in runs["fs", True, None]:
        k = np.flatnonzero(np.asarray(res.samples["fired"]) >= 0)
        assert k.size >= 2 and np.all(np.diff(k) >= 100), k
    close = [np.diff(np.flatnonzero(np.asarray(r.samples["fired"]) >= 0)).min()
             for r in runs["fs", True, 0.0]]
    assert min(close) < 100, close


def test_refine_must_be_a_boolean():
    sc = _scenario({"kind": "step", "target": "actuator", "channel": 1, "onset": 1.0,
                    "magnitude": 1.0}, True)
    sc["glr"]["refine"] = 1
    with pytest.raises(ScenarioError, match=r"glr\.refine must be true or false, got 1"):
        scenarios.build(sc)
    sc["glr"]["refine"] = True
    sc["glr"]["dwell_s"] = -1.0
    with pytest.raises(ScenarioError, match=r"glr\.dwell_s must be >= 0"):
        scenarios.build(sc)
    assert math.isfinite(sc["glr"]["thresholds"]["fs"])
