"""The active loop with a companion filter without the yaw walk
(``thesis-ch3-noise-active-blend``, law ``active-blend``, :mod:`jaxftc.detectors.companion`,
docs/active.md, ``benchmarks/results-laws-blend.json``): the scenario is active-yaw plus the
companion; with the blend always on the filter's side the loop is active-yaw's; the blend
stays on the companion in fault-free runs, and under the yaw fault the companion restarts from
the filter and holds the fault; bad companion settings are refused."""

from __future__ import annotations

import copy
import dataclasses

import jax
import numpy as np
import pytest

from jaxftc import scenarios
from jaxftc.errors import ScenarioError
from jaxftc.simulate import monte_carlo, realisation_keys
from jaxftc.studies.laws import LAWS

jax.config.update("jax_enable_x64", True)

BLEND = "thesis-ch3-noise-active-blend"
YAW = "thesis-ch3-noise-active-yaw"
T_FINAL = 60.0
FA3 = {"kind": "step", "target": "actuator", "channel": 2, "onset": 5.0, "magnitude": 0.01}


def test_blend_scenario_is_active_yaw_plus_the_companion():
    """Only the companion's walk (the true current's: no yaw walk) and the blend differ from
    active-yaw; the law ``active-blend`` takes exactly these tables."""
    sc, base = scenarios.load(BLEND), scenarios.load(YAW)
    assert sc["glr"]["companion_q_w"] == sc["current"]["q_w"] == [1e-3, 1e-3, 0.0]
    assert sc["glr"]["blend"] == [0.003, 0.006]
    assert {k for k in sc["glr"] if sc["glr"][k] != base["glr"].get(k)} == \
        {"companion_q_w", "blend"}
    assert {k: v for k, v in sc.items() if k not in ("glr", "name", "description")} == \
        {k: v for k, v in base.items() if k not in ("glr", "name", "description")}
    law = LAWS["active-blend"].scenario(scenarios.load("thesis-ch3-noise"))
    assert law["glr"] == sc["glr"] and law["gains"]["K0"] == sc["gains"]["K0"]


def _run(name: str, faults: list, glr: dict | None = None, runs: int = 2):
    sc = copy.deepcopy(dict(scenarios.load(name)))
    sc["faults"] = faults
    sc["sim"] = {**sc["sim"], "t_final": T_FINAL}
    if glr:
        sc["glr"] = {**sc["glr"], **glr}
    b = scenarios.build(sc, record=("e",), decimate=100)
    spec = dataclasses.replace(b.spec, samples=True)
    return monte_carlo(b.params, realisation_keys(jax.random.key(40), np.arange(runs)), spec)


@pytest.fixture(scope="module")
def runs():
    """2 noisy runs of 60 s each: active-yaw fault-free, active-blend fault-free and with the
    yaw fault from 5 s, and active-blend with the blend always on the filter's side."""
    return {"yaw": _run(YAW, []), "blend": _run(BLEND, []), "blend_fa3": _run(BLEND, [FA3]),
            "blend_filter": _run(BLEND, [], {"blend": [0.0, 1e-12]})}


@pytest.mark.slow
def test_blend_on_the_filter_is_active_yaw(runs):
    """``blend = [0, 1e-12]`` (the companion restarts from the filter at every sample where
    their yaw disturbance estimates differ at all, and is the filter's between the samples):
    the tracking error is active-yaw's to 1e-9 m / rad over the run (the blend's arithmetic
    differs in rounding only)."""
    a, b = np.asarray(runs["yaw"].traj["e"]), np.asarray(runs["blend_filter"].traj["e"])
    assert np.max(np.abs(a - b)) < 1e-9
    assert np.asarray(runs["blend_filter"].samples["restart"])[:, 1:].mean() > 0.99


def _companion_yaw_d(res) -> np.ndarray:
    """The companion's yaw disturbance estimate at the end of each run (N m)."""
    from jaxftc.detectors import companion

    cfg = scenarios.build(scenarios.load(BLEND)).spec.loop.observer.sample.cfg
    c = companion.state(cfg, np.asarray(res.final.obs).T)
    return np.asarray(c[2 * cfg.m + 2])


@pytest.mark.slow
def test_blend_restarts_the_companion_on_the_yaw_fault(runs):
    """Fault-free, the weight stays mostly on the companion's side (mean below 0.2 over the
    run) with few restarts (at most 3 per 60 s run), and the law's estimate is then not the
    filter's (the tracking differs from active-yaw's). Under the 0.01 N m yaw fault from 5 s
    the companion restarts from the filter within 40 s of the onset in every run (keys 40,
    41: at 38.7 and 34.7 s, the filter's walk being slow at this noise), then holds the fault
    as its own yaw disturbance (0.005-0.015 N m at 60 s: 0.0132 and 0.0106, where the
    companion alone, which never restarts, would have about none) and the yaw error over the
    last 20 s stays below 0.05 rad (0.042). The tracking gain itself is a study's figure
    (``benchmarks/results-laws-blend.json``)."""
    w0 = np.asarray(runs["blend"].samples["blend"])
    r0 = np.asarray(runs["blend"].samples["restart"])
    r3 = np.asarray(runs["blend_fa3"].samples["restart"])
    assert w0.mean() < 0.2
    assert np.all(r0.sum(axis=1) <= 3)
    assert np.all(r3[:, 50:450].any(axis=1))  # samples of 0.1 s: 5-45 s
    np.testing.assert_allclose(_companion_yaw_d(runs["blend_fa3"]), 0.01, atol=0.005)
    e_yaw, e_blend = (np.asarray(runs[k].traj["e"]) for k in ("yaw", "blend"))
    assert np.max(np.abs(e_yaw - e_blend)[..., 2]) > 1e-3
    e3 = np.asarray(runs["blend_fa3"].traj["e"])[:, -200:, 2]
    assert np.sqrt((e3 ** 2).mean()) < 0.05


@pytest.mark.parametrize("glr, text", [
    ({"blend": None}, "go together"),
    ({"blend": [0.005, 0.0025]}, "glr.blend must be two numbers 0 <= a < b"),
    ({"blend": [0.001]}, "glr.blend must be [a, b]"),
    ({"companion_q_w": [1e-3, 1e-3, 1e-5]}, "must not exceed the filter's q_w"),
    ({"companion_q_w": [1e-3, 1e-3, 1e-6]}, "equals the filter's q_w"),
    ({"companion_q_w": [1e-3, 0.0]}, "glr.companion_q_w has shape 2"),
    ({"q_w": None}, "needs the filter's own q_w"),
])
def test_bad_companion_is_refused(glr, text):
    sc = copy.deepcopy(dict(scenarios.load(BLEND)))
    sc["glr"] = {k: v for k, v in {**sc["glr"], **glr}.items() if v is not None}
    with pytest.raises(ScenarioError, match=text.replace("[", r"\[").replace("(", r"\(")):
        scenarios.build(sc)


def test_companion_weight_restart_and_correction():
    """The weight: 0 up to ``a``, linear to 1 at ``b``, on the yaw disturbance estimates'
    difference (filter less companion) only; at 1 the companion restarts from the filter,
    mean and covariance; the cancelled disturbance is the same blend; the incorporation's
    correction reaches the companion on x, y (position, velocity, disturbance) and never on
    yaw."""
    import jax.numpy as jnp

    from jaxftc.detectors import companion

    cfg = scenarios.build(scenarios.load(BLEND)).spec.loop.observer.sample.cfg
    assert companion.channels(cfg) == (2,)
    a, b = cfg.blend
    c = jnp.zeros(9).at[8].set(0.004)  # the companion's yaw disturbance
    s = jnp.zeros(9).at[6:8].set(5.0)  # a large x, y current deviation: no weight
    for d, w in ((0.0, 0.0), (a, 0.0), (-(a + b) / 2, 0.5), (b, 1.0), (0.02, 1.0)):
        assert float(companion.weight(cfg, s.at[8].set(0.004 + d), c)) == pytest.approx(w)
        P, Pc = jnp.eye(9), 2.0 * jnp.eye(9)
        c2, Pc2, r, w2 = companion.restarted(cfg, s.at[8].set(0.004 + d), P, c, Pc)
        assert bool(r) == (w == 1.0)
        assert float(w2) == (0.0 if w == 1.0 else pytest.approx(w))
        np.testing.assert_array_equal(c2, s.at[8].set(0.004 + d) if w == 1.0 else c)
        np.testing.assert_array_equal(Pc2, P if w == 1.0 else Pc)
    dc_nom = [1.0, 1.0, 0.001]
    dist = companion.disturbance(cfg, s.at[8].set(0.01), c, 0.25, dc_nom)
    np.testing.assert_allclose([float(v) for v in dist],
                               [4.0, 4.0, 0.004 - 0.001 + 0.25 * (0.01 - 0.004)], rtol=1e-15)
    out = np.asarray(companion.corrected(cfg, jnp.zeros(9), jnp.arange(1.0, 10.0)))
    np.testing.assert_array_equal(out, [1, 2, 0, 4, 5, 0, 7, 8, 0])
