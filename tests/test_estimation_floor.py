"""The estimation floor of ``benchmarks/estimation_floor.py`` (docs/active.md, issue 30): the
time-varying filter settles on the steady state where there is process noise, and in the
noise-free yaw channel its error falls as one over the square root of the samples."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def EF():
    spec = importlib.util.spec_from_file_location("_jaxftc_estimation_floor",
                                                  ROOT / "benchmarks" / "estimation_floor.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_window_settles_on_the_steady_state_in_x_y(EF):
    """x, y have the current's random walk: late in the run the time-varying filter's error is
    the steady-state filter's (the same hold average), to 0.5 %."""
    late = EF.window_std(0.0, window=(320.0, 400.0), n_avg=20)
    steady = EF.hold_averaged_std(0.0, n_avg=20)
    np.testing.assert_allclose(late[:2], steady[:2], rtol=5e-3)


def test_yaw_error_falls_as_one_over_root_samples(EF):
    """No yaw process noise in the true model: the psi error keeps falling, halving when the
    window lies four times later (1/sqrt(t), to 5 %), and at 80-100 s it is 20x the steady
    state's (which is the limit of an infinitely long run)."""
    a = EF.window_std(0.0, window=(320.0, 400.0))[2]
    b = EF.window_std(0.0, window=(1280.0, 1600.0))[2]
    assert a / b == pytest.approx(2.0, rel=0.05)
    w = EF.window_std(0.0)[2]
    assert w > 20 * EF.hold_averaged_std(0.0)[2]


def test_a_yaw_walk_in_the_filter_costs_psi(EF):
    """The active-yaw filter's walk (1e-6) against the true model's none: its actual psi error
    over 80-100 s is larger than the matched filter's, and below its own stated steady-state
    uncertainty (the true plant has no walk); x, y unchanged to 0.1 %."""
    matched, walk = EF.window_std(0.0), EF.window_std(1e-6)
    assert walk[2] > 1.5 * matched[2]
    assert walk[2] < EF.hold_averaged_std(1e-6)[2]
    np.testing.assert_allclose(walk[:2], matched[:2], rtol=1e-3)
