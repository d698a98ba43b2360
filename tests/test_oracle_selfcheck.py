"""Self-checks of the NumPy oracle (tests/oracle.py) on physics it must get right by itself.

These do not involve jaxftc; they make sure the reference the JAX tests compare against is
itself sound.
"""

import math

import numpy as np
import pytest

try:
    from oracle import (
        MV,
        NV,
        auv_C,
        auv_CV,
        auv_D,
        auv_M,
        fault_values,
        simulate_numpy,
        thesis_default_gains_numpy,
        thesis_faults,
        thesis_printed_design_numpy,
        zigzag,
    )
except ImportError:  # pragma: no cover - when tests/ is imported as a package
    from tests.oracle import (  # type: ignore[no-redef]
        MV,
        NV,
        auv_C,
        auv_CV,
        auv_D,
        auv_M,
        fault_values,
        simulate_numpy,
        thesis_default_gains_numpy,
        thesis_faults,
        thesis_printed_design_numpy,
        zigzag,
    )

DT = 1e-3


def _reference_states(t):
    return np.array([np.concatenate(zigzag(tk)[:2]) for tk in t])


@pytest.fixture(scope="module")
def design():
    return thesis_printed_design_numpy()


@pytest.fixture(scope="module")
def gains():
    return thesis_default_gains_numpy()


def test_printed_design_consistency(design):
    """The printed matrices are mutually consistent (reference §2) as the oracle builds them."""
    d = design
    np.testing.assert_allclose((d["S0"] @ d["Ds"]).ravel(), [0, -1, 1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(d["L0"] @ d["Ds1"], 0.0, atol=1e-12)
    np.testing.assert_allclose(d["T3"], [[0, 0, 0], [0, 1, -0.1533], [0, 0, -0.1750]], atol=5e-4)
    # w = S C_out x splits into [C1 x1; C4 (T3 x1 + x2)] (decoupling, [2.13-2.14])
    Sc = d["S"] @ d["C_out"]
    np.testing.assert_allclose(Sc[:3, :3], d["C1"], atol=1e-12)
    np.testing.assert_allclose(Sc[:3, 3:], 0.0, atol=1e-12)
    np.testing.assert_allclose(Sc[3:, :3], d["C4"] @ d["T3"], atol=1e-12)
    assert np.linalg.eigvals(d["Aq1"]).real.max() < -0.9
    assert np.linalg.eigvals(d["Aq4"] - d["L1"]).real.max() < 0


def test_earth_frame_matches_body_frame():
    """M qdd + C qd + D qd = R (MV Vdot + CV(V) V + NV V) with V = R' qd [1.13-1.17]."""
    rng = np.random.default_rng(0)
    for _ in range(5):
        q, qd, qdd = rng.normal(size=(3, 3))
        c, s = math.cos(q[2]), math.sin(q[2])
        R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        V = R.T @ qd
        Sr = np.array([[0, -V[2], 0], [V[2], 0, 0], [0, 0, 0.0]])
        Vdot = R.T @ qdd - Sr @ V  # d/dt (R' qd)
        lhs = auv_M(q) @ qdd + auv_C(q, qd) @ qd + auv_D(q) @ qd
        rhs = R @ (MV @ Vdot + auv_CV(V) @ V + NV @ V)
        np.testing.assert_allclose(lhs, rhs, rtol=1e-12, atol=1e-10)
        # m22 is a real parameter of C
        assert not np.allclose(auv_C(q, qd, m22=50.041), auv_C(q, qd))


def test_fault_values_thesis_scenario():
    f = thesis_faults()
    cases = {
        0.0: ([0, 0, 0], [0]),
        39.9: ([0, 0, 0], [0]),
        45.0: ([1, 0, 0], [0.3 * 45 - 12]),
        49.0: ([1, 0, 0], [0.3 * 49 - 12]),
        56.0: ([1, 2, 0], [3]),
        70.0: ([1, 2, 0.01], [3]),
    }
    for t, (fa_exp, fs_exp) in cases.items():
        fa, fs = fault_values(f, t, 3, 1)
        np.testing.assert_allclose(fa, fa_exp, atol=1e-12)
        np.testing.assert_allclose(fs, fs_exp, atol=1e-12)


def test_noreconf_exact_model_tracks_perfectly(design, gains):
    """No faults/noise, plant on the trajectory: inverse dynamics cancels exactly."""
    N = 2000
    r = simulate_numpy(design, gains, scheme="noreconf", faults=[], N=N, dt=DT)
    assert r["x"].shape == (N, 6) and r["tau"].shape == (N, 3)
    assert r["fs_hat"].shape == (N, 1) and r["X_final"].shape == (6 + 3 + 3 + 3 + 3 + 3 + 1,)
    err = np.abs(r["x"] - _reference_states(r["t"])).max()
    assert err < 1e-8, err


def test_ftc1_fault_free_estimates_vanish(design, gains):
    """Observers start at the true state, so without faults every estimate stays ~0."""
    r = simulate_numpy(design, gains, scheme="ftc1", faults=[], N=2000, dt=DT)
    assert np.abs(r["x"] - _reference_states(r["t"])).max() < 1e-8
    assert np.abs(r["fs_hat"]).max() < 1e-9
    assert np.abs(r["fa_hat"]).max() < 1e-8
    np.testing.assert_allclose(r["x_hat"], r["x"], atol=1e-9)


def test_ftc1_shortened_fault_scenario(design, gains):
    """Sensor ramp 0.5->1.5 s to 3, fa1 = 1 from 2 s: both estimates converge.

    Seen: max |fs_hat - fs| after 1.6 s = 6.8e-4 (the boundary-layer bias of reference §3,
    sqrt(2) lambda1^2 delta1 u/(rho1 - u) with u = sqrt(2)*3), and |fa_hat - fa| ~ 5e-9 over the
    last second; tracking error stays below 1e-4.
    """
    faults = [
        dict(kind="ramp_hold", target="sensor", channel=0, onset=0.5, magnitude=3.0, duration=1.0),
        dict(kind="step", target="actuator", channel=0, onset=2.0, magnitude=1.0, duration=0.0),
    ]
    N = 4000
    r = simulate_numpy(design, gains, scheme="ftc1", faults=faults, N=N, dt=DT)
    t = r["t"]
    fa = np.array([fault_values(faults, tk, 3, 1)[0] for tk in t])
    fs = np.array([fault_values(faults, tk, 3, 1)[1] for tk in t])

    after_ramp = t >= 1.6
    fs_err = r["fs_hat"][after_ramp] - fs[after_ramp]
    assert np.abs(fs_err).max() < 2e-3, np.abs(fs_err).max()
    u = math.sqrt(2) * 3.0
    bias = math.sqrt(2) * 0.1**2 * gains["delta1"] * u / (gains["rho1"] - u)
    np.testing.assert_allclose(fs_err[-1], -bias, rtol=0.1)

    last = t >= 3.0
    fa_err = np.abs(r["fa_hat"][last] - fa[last]).max()
    assert fa_err < 1e-4, fa_err
    assert abs(r["fa_hat"][-1, 0] - 1.0) < 2e-2
    # before the actuator fault the actuator estimate is clean despite the sensor fault
    assert np.abs(r["fa_hat"][t < 2.0]).max() < 1e-6
    # the reconfigured loop keeps tracking; the residual filter follows fs_hat
    assert np.abs(r["x"] - _reference_states(t)).max() < 1e-3
    # residual filter rfs' = (fs_hat - rfs)/tau_f, checked against a trapezoidal integration
    rf = np.zeros(1)
    a = DT / gains["tau_f"]
    for k in range(N - 1):
        rf = ((1 - a / 2) * rf + (a / 2) * (r["fs_hat"][k] + r["fs_hat"][k + 1])) / (1 + a / 2)
    np.testing.assert_allclose(r["rfs"][-1], rf, atol=1e-4)
    assert 2.5 < r["rfs"][-1, 0] < 3.0
    assert np.all(np.isfinite(r["X_final"]))
