"""The detectability bound (jaxftc.detectability): analytic signatures and deflections, the
1/noise scaling, the accuracy-ceiling formulas, the thesis scenario's numbers, bad input."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import norm

from jaxftc import detectability as dt
from jaxftc import scenarios
from jaxftc._pytree import pytree_dataclass
from jaxftc.plants.base import ELPlant

MASS = 50.0  # kg, of the point mass


@pytree_dataclass
class PointMass(ELPlant):
    """Three decoupled point-mass coordinates: ``M = mass I``, no C, D or G."""

    mass_kg: jax.Array
    m = 3

    def mass(self, q):
        return self.mass_kg * jnp.eye(3, dtype=q.dtype)

    def coriolis(self, q, qd):
        return jnp.zeros((3, 3), dtype=q.dtype)

    def damping(self, q, qd):
        return jnp.zeros((3, 3), dtype=q.dtype)

    def gravity(self, q):
        return jnp.zeros(3, dtype=q.dtype)


@pytest.fixture(scope="module")
def sc():
    return scenarios.load("thesis-ch3-noise")


@pytest.fixture(scope="module")
def setup(sc):
    return dt.setup(sc, noise_scale=1.1)


@pytest.fixture(scope="module")
def study(setup):
    return dt.study(setup, bayes_samples=20_000)


@pytest.fixture(scope="module")
def point_setup(sc):
    return dt.setup(sc, plant=PointMass(jnp.asarray(MASS)), noise_scale=1.1)


def _ramp_d2(sigma: float, s: np.ndarray) -> float:
    """d'^2 of the thesis' sensor ramp (3 m over 10 s on rows 2 and 5, |Ds| = 1)."""
    return float(2 * np.sum((3.0 * np.clip(s / 10.0, 0, 1)) ** 2) / sigma**2)


def test_point_mass_step_is_analytic(point_setup):
    s = point_setup
    sigma = float(s.sigma[0])
    onset = 23.0
    for cls, ch, f in (("fa1", 0, 1.0), ("fa2", 1, 2.0), ("fa3", 2, 0.01)):
        t, dy = dt.fault_signature(s, cls, onset)
        sk = t - onset
        assert t.shape == (150,) and np.isclose(sk[0], 0.1) and np.isclose(sk[-1], 15.0)
        a = f / MASS
        want = np.zeros_like(dy)
        want[:, ch] = a * sk**2 / 2
        want[:, 3 + ch] = a * sk
        np.testing.assert_allclose(dy, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    d = dt.deflection(s, onsets=[onset, 31.0])
    s_k = 0.1 * np.arange(1, 151)
    for cls, f in (("fa1", 1.0), ("fa2", 2.0), ("fa3", 0.01)):
        a = f / MASS
        d2 = np.sum((a * s_k**2 / 2) ** 2 + (a * s_k) ** 2) / sigma**2
        for v in d[cls]["d_prime_onsets"]:  # no onset dependence for a constant mass
            assert v == pytest.approx(math.sqrt(d2), rel=1e-6)
    assert d["fs"]["d_prime"] == pytest.approx(math.sqrt(_ramp_d2(sigma, s_k)), rel=1e-9)
    # velocity sensors only: the step leaves a s, the ramp only row 5
    dv = dt.deflection(s, onsets=[onset, 31.0], outputs=[0, 0, 0, 1, 1, 1])
    a = 1.0 / MASS
    assert dv["fa1"]["d_prime"] == pytest.approx(
        math.sqrt(np.sum((a * s_k) ** 2)) / sigma, rel=1e-6)
    assert dv["fs"]["d_prime"] == pytest.approx(math.sqrt(_ramp_d2(sigma, s_k) / 2), rel=1e-9)


def test_sensor_ramp_on_the_auv_is_analytic(setup, study):
    s_k = 0.1 * np.arange(1, 151)
    want = math.sqrt(_ramp_d2(float(setup.sigma[0]), s_k))
    v = study["classes"]["fs"]
    assert v["d_prime_min"] == pytest.approx(want, rel=1e-9)
    assert v["d_prime_max"] == pytest.approx(want, rel=1e-9)


def test_d_prime_scales_as_one_over_noise(setup, study):
    d2 = dt.deflection(dt.setup(setup.prep, noise_scale=2.2))
    for c, v in study["classes"].items():
        np.testing.assert_allclose(d2[c]["d_prime_onsets"],
                                   np.asarray(v["d_prime_onsets"]) / 2.0, rtol=1e-9)


def test_accuracy_ceiling_formulas():
    K1 = 4  # faulty classes
    zero = {f"f{i}": 0.0 for i in range(K1)}
    big = {f"f{i}": 1e3 for i in range(K1)}
    for alpha in (0.01, 0.2, 0.7):
        assert dt.accuracy_ceiling(zero, alpha) == pytest.approx(
            ((1 - alpha) + K1 * alpha) / (K1 + 1), rel=1e-12)
        assert dt.accuracy_ceiling(big, alpha) == pytest.approx(1 - alpha / (K1 + 1),
                                                                rel=1e-12)
        assert dt.accuracy_ceiling(zero, alpha, include_none=False) == pytest.approx(alpha)
        assert dt.accuracy_ceiling(big, alpha, include_none=False) == pytest.approx(1.0)
        assert dt.detection_probability(2.0, alpha) == pytest.approx(
            norm.sf(norm.isf(alpha) - 2.0), rel=1e-12)
    # a "none" entry is ignored; with a d' = 0 class the sup is (K - 1) / K at alpha -> 1
    assert dt.accuracy_ceiling({**big, "none": 0.0}, 0.05) == dt.accuracy_ceiling(big, 0.05)
    assert dt.best_alpha({"a": 0.0, "b": 3.0}) == (pytest.approx(2 / 3), 1.0)
    # one class: alpha* = Q(d'/2), A* = 1 - Q(d'/2)
    grid = np.linspace(1e-6, 1 - 1e-6, 200_001)
    for d in (0.5, 2.0, 5.0):
        A, a = dt.best_alpha({"f": d})
        assert a == pytest.approx(norm.sf(d / 2), rel=1e-9)
        assert A == pytest.approx(1 - norm.sf(d / 2), rel=1e-9)
        assert dt.accuracy_ceiling({"f": d}, None) == A
        # two classes: the Bayes-optimal accuracy is the same 1 - Q(d'/2)
        assert dt.bayes_accuracy(np.diag([d * d, 0.0]), samples=200_000) == pytest.approx(
            A, abs=3e-3)
    # several classes: the root beats a dense grid
    dp = {"a": 0.7, "b": 2.5, "c": 6.0}
    A, a = dt.best_alpha(dp)
    d = np.array(list(dp.values()))
    vals = ((1 - grid) + norm.sf(norm.isf(grid)[:, None] - d).sum(1)) / 4
    assert A >= vals.max() - 1e-12 and A == pytest.approx(vals.max(), abs=1e-8)
    assert a == pytest.approx(grid[np.argmax(vals)], abs=1e-4)


def test_thesis_noise_numbers(study):
    c = study["classes"]
    d = {k: v["d_prime"] for k, v in c.items()}
    # regression pins at 1 % (measured, not thesis values; all six outputs, noise scale 1.1,
    # onsets 20..40 s): fa1 25.72, fa2 64.20, fa3 3.396 (1.77 at onset 20 s), fs 111.68
    assert d["fa1"] == pytest.approx(25.72, rel=0.01)
    assert d["fa2"] == pytest.approx(64.20, rel=0.01)
    assert d["fa3"] == pytest.approx(3.396, rel=0.01)
    assert d["fs"] == pytest.approx(111.68, rel=0.01)
    assert d["fs"] > 1.5 * max(d["fa1"], d["fa2"], d["fa3"])
    assert min(d, key=d.get) == "fa3"
    ce = study["ceiling"]
    assert 0.9 < ce["all_alpha"] <= ce["max_alpha"] < 1
    # regression pins at 1 % (docs/detectors.md: ideal ceiling 96.4 % faulty, best onset;
    # 92.8 % onset-averaged)
    assert ce["faulty_alpha"] == pytest.approx(0.9644, rel=0.01)
    assert ce["faulty_alpha_avg"] == pytest.approx(0.9276, rel=0.01)
    assert ce["bayes_all"] <= ce["max_alpha"] + 5e-3
    assert ce["faulty_alpha"] == pytest.approx(np.mean([v["pd_alpha"] for v in c.values()]))
    nt = study["noise_for_target"]["max_alpha"]
    assert nt["noise_scale"] > 1.1  # 87.5 % is within the bound at the reference-§6 noise
    at = {k: v * 1.1 / nt["noise_scale"] for k, v in d.items()}
    assert dt.accuracy_ceiling(at, None) == pytest.approx(0.875, abs=1e-6)
    json.dumps(study)


def test_bad_inputs(setup):
    with pytest.raises(ValueError, match="unknown class 'fa9'"):
        dt.fault_signature(setup, "fa9", 30.0)
    for alpha in (0.0, 1.0, -0.1, 1.5):
        with pytest.raises(ValueError, match=r"alpha must be in \(0, 1\)"):
            dt.accuracy_ceiling({"fa1": 1.0}, alpha)
    with pytest.raises(ValueError, match="needs alpha"):
        dt.accuracy_ceiling({"fa1": 1.0}, None, include_none=False)
    with pytest.raises(ValueError, match="length n = 6"):
        dt.deflection(setup, outputs=[4, 5, 6])
    with pytest.raises(ValueError, match="1..6"):
        dt.output_mask("4,7", 6)
    with pytest.raises(ValueError, match="selects no output"):
        dt.output_mask([0] * 6, 6)
    with pytest.raises(ValueError, match="sigma must be > 0"):
        dt.deflection(dt.setup(setup.prep, sigma=np.zeros(6)))
    with pytest.raises(ValueError, match="onsets must be >= 1"):
        dt.onset_grid(setup, 0)


def test_cli_velocity_sensors(capsys):
    from jaxftc.cli import main

    assert main(["detectability", "thesis-ch3-noise", "--outputs", "4,5,6", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["outputs"] == [4, 5, 6] and s["noise_scale"] == 1.1
    d = {k: v["d_prime"] for k, v in s["classes"].items()}
    # regression pins at 1 % (measured): fa1 4.312, fa2 10.79, fa3 0.702, fs 78.97 (fs along
    # row 5 only); the velocity-only ceiling 75.7 % on the faulty classes, below the 87.5 %
    assert d["fa1"] == pytest.approx(4.312, rel=0.01)
    assert d["fa2"] == pytest.approx(10.79, rel=0.01)
    assert d["fa3"] == pytest.approx(0.702, rel=0.01)
    assert d["fs"] == pytest.approx(78.97, rel=0.01)
    assert s["ceiling"]["faulty_alpha"] == pytest.approx(0.7572, rel=0.01)
    assert s["ceiling"]["faulty_alpha"] < 0.875
    assert main(["detectability", "thesis-ch3-noise", "--outputs", "0"]) == 2
    assert "1..6" in capsys.readouterr().err


# -- the realistic (Kalman-filter) bound ---------------------------------------------------

def test_realistic_below_ideal(study):
    """Estimating the state and the current can only lose: the Kalman d' is below the ideal
    d' at every onset and class; averaging P_D over the onsets is below its best onset."""
    assert study["realistic"]
    for c, v in study["classes"].items():
        k, i = np.asarray(v["d_prime_kalman_onsets"]), np.asarray(v["d_prime_onsets"])
        assert np.all(k > 0) and np.all(k <= i), (c, k, i)
        assert v["d_prime_kalman_min"] <= v["d_prime_kalman"] <= v["d_prime"]
        assert v["pd_alpha_avg"] <= v["pd_alpha"] + 1e-12
        assert v["pd_alpha_kalman"] <= v["pd_alpha_kalman_best"] + 1e-12
        assert v["pd_alpha_kalman_best"] <= v["pd_alpha"] + 1e-12
    ce = study["ceiling"]
    assert ce["faulty_alpha_avg"] <= ce["faulty_alpha"]
    assert ce["kalman_faulty_alpha"] <= ce["kalman_faulty_alpha_best"] <= ce["faulty_alpha"]
    # regression pins at 1 % (measured; docs/detectors.md): d' fa1 5.44, fa2 11.9, fa3 1.18,
    # fs 85.9 (max over onsets); the realistic ceiling 77.7 % on the faulty classes (78.1 % at
    # the best onset), 82.0 % overall; fa3 undetectable: P_D 11.0 %
    d = {c: v["d_prime_kalman"] for c, v in study["classes"].items()}
    assert d["fa1"] == pytest.approx(5.438, rel=0.01) and d["fa2"] == pytest.approx(11.91, rel=0.01)
    assert d["fa3"] == pytest.approx(1.179, rel=0.01) and d["fs"] == pytest.approx(85.86, rel=0.01)
    assert study["classes"]["fa3"]["pd_alpha_kalman"] == pytest.approx(0.1097, rel=0.01)
    assert ce["kalman_faulty_alpha"] == pytest.approx(0.7770, rel=0.01)
    assert ce["kalman_faulty_alpha_best"] == pytest.approx(0.7812, rel=0.01)
    assert ce["kalman_all_alpha"] == pytest.approx(0.8196, rel=0.01)
    nk = study["noise_for_target"]["kalman_faulty_alpha"]
    assert 0 < nk["noise_scale"] < 1.1  # 87.5 % needs less noise than the study's
    assert nk["noise_scale"] < study["noise_for_target"]["faulty_alpha"]["noise_scale"]


def test_onset_average():
    alpha, d = 0.01, np.array([0.0, 2.0, 4.0])
    pd = norm.sf(norm.isf(alpha) - d)
    # trapezoid over [0, 2] s: half-weight ends
    assert dt.onset_average(d, [0.0, 1.0, 2.0], alpha) == pytest.approx(
        0.25 * pd[0] + 0.5 * pd[1] + 0.25 * pd[2], rel=1e-12)
    assert dt.onset_average([2.0], [5.0], alpha) == pytest.approx(pd[1], rel=1e-12)
    with pytest.raises(ValueError, match="one d' per onset"):
        dt.onset_average([1.0, 2.0], [0.0], alpha)


def _kalman_oracle(mass, Ts, sigma, q_w, dc_std0, theta, N, act, sens, level):
    """C(theta) of the W-J signature through the Kalman filter of three decoupled point
    masses (the exact discretisation, force-mapped current), by explicit NumPy loops."""
    m, I, Z = 3, np.eye(3), np.zeros((3, 3))
    F = np.block([[I, Ts * I, Ts**2 / (2 * mass) * I], [Z, I, Ts / mass * I], [Z, Z, I]])
    Gu = np.vstack([Ts**2 / (2 * mass) * I, Ts / mass * I, Z])
    H = np.hstack([np.eye(6), np.zeros((6, 3))])
    R = np.diag(sigma**2)
    Qc = np.diag(np.concatenate([np.zeros(2 * m), q_w]))
    Q = 0.5 * Ts * (F @ Qc @ F.T + Qc)
    P = np.zeros((9, 9))
    P[:6, :6], P[6:, 6:] = R, np.diag(dc_std0**2)
    delta, C = np.zeros(9), 0.0
    for k in range(theta + N + 1):
        if k > 0:  # update (the first sample initialises the filter)
            S = H @ P @ H.T + R
            K = P @ H.T @ np.linalg.inv(S)
            P = (np.eye(9) - K @ H) @ P @ (np.eye(9) - K @ H).T + K @ R @ K.T
            if k >= theta:
                age = k - theta
                G = H @ delta + sens * level(age * Ts)
                C += G @ np.linalg.solve(S, G)
                delta = delta - K @ G
        P = F @ P @ F.T + Q
        if k >= theta:
            delta = F @ delta + Gu @ act * level((k - theta + 0.5) * Ts)
    return C


def test_realistic_point_mass_against_numpy_kalman(point_setup):
    """Linear plant: the realistic d' is |nu0| sqrt(C) of the Kalman filter's W-J sums,
    computed here by an independent NumPy Kalman recursion, at several onsets."""
    s = point_setup
    kd = dt.kalman_deflection(s)
    ep = dt.realistic.filter_params(s)
    sig, q_w, d0 = (np.asarray(getattr(ep, k)) for k in ("sigma", "q_w", "dc_std0"))
    N = int(round(s.t_dec / s.Ts))
    Ds = np.asarray(s.prep.built.params.design.Ds)[:, 0]
    step = lambda a: float(a >= 0)  # noqa: E731
    ramp = lambda a: float(np.clip(a / 10.0, 0.0, 1.0))  # noqa: E731
    cases = {"fa1": (np.eye(3)[0], np.zeros(6), step, 1.0),
             "fa3": (np.eye(3)[2], np.zeros(6), step, 0.01),
             "fs": (np.zeros(3), Ds, ramp, 3.0)}
    for onset in (20.0, 33.0):
        theta = int(round(onset / s.Ts))
        got = kd.at([onset])
        for c, (act, sens, lev, nu0) in cases.items():
            C = _kalman_oracle(MASS, s.Ts, sig, q_w, d0, theta, N, act, sens, lev)
            want = nu0 * math.sqrt(C)
            assert got[kd.classes.index(c), 0] == pytest.approx(want, rel=1e-8), (c, onset)
    # the estimated state costs most of a small step's signature: far below the ideal
    ideal = dt.deflection(s, onsets=[23.0, 31.0])  # the shapes of the test above: no compile
    assert kd.at([23.0])[0, 0] < 0.5 * ideal["fa1"]["d_prime_onsets"][0]
