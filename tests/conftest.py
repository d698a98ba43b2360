"""Shared fixtures: strict numerics, and scenarios/compiled runs reused across tests
(JAX compilation dominates test time)."""

from __future__ import annotations

import functools
import os

import jax
import numpy as np
import pytest

import jaxftc  # noqa: F401  (enables float64)

jax.config.update("jax_numpy_rank_promotion", "raise")

#: ``JAXFTC_FAIL_ON_SKIP=1`` (``.ci/run`` sets it): a skipped test is a failure, so a test that
#: needs 2 host devices or an optional package cannot pass CI by not running
FAIL_ON_SKIP = os.environ.get("JAXFTC_FAIL_ON_SKIP", "").strip().lower() in ("1", "true", "yes")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    if FAIL_ON_SKIP and rep.skipped and not hasattr(rep, "wasxfail"):
        reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
        rep.outcome = "failed"
        rep.longrepr = (f"skipped under JAXFTC_FAIL_ON_SKIP=1 (CI): {reason} (devices: "
                        f"{jax.device_count()}; set JAXFTC_CPU_DEVICES=2)")

#: a shortened thesis-ch3 fault sequence: a sensor ramp and three actuator steps in 9 s
SHORT_FAULTS = [
    {"kind": "ramp_hold", "target": "sensor", "channel": 0, "onset": 2.0, "magnitude": 3.0,
     "duration": 1.0},
    {"kind": "step", "target": "actuator", "channel": 0, "onset": 4.0, "magnitude": 1.0},
    {"kind": "step", "target": "actuator", "channel": 1, "onset": 5.0, "magnitude": 2.0},
    {"kind": "step", "target": "actuator", "channel": 2, "onset": 6.0, "magnitude": 0.01},
]


def short_scenario(name: str = "thesis-ch3", t_final: float = 9.0, **sections) -> dict:
    from jaxftc import scenarios

    sc = scenarios.load(name)
    sc = scenarios.merge(sc, {"sim": {"t_final": t_final}, **sections})
    sc["faults"] = [dict(f) for f in SHORT_FAULTS]
    return sc


@functools.cache
def run_cached(name: str, t_final: float = 9.0, runs: int = 1, seed: int = 0):
    """(built, result, summary) of a shortened built-in scenario; cached for the session."""
    from jaxftc.run import run_scenario

    return run_scenario(short_scenario(name, t_final), runs=runs, seed=seed, record=True)


@pytest.fixture(scope="session")
def ch3_short():
    return run_cached("thesis-ch3")


def oracle_design(d) -> dict:
    """The arrays of a :class:`jaxftc.design.Design` that ``tests/oracle.py`` takes."""
    return {k: np.asarray(getattr(d, k)) for k in ("C_out", "Ds", "S", "C4", "T3", "Ds1", "L0",
                                                   "Aq1", "Aq2", "Aq3", "Aq4", "L1", "P02")}


def oracle_gains(g) -> dict:
    """The gains of :class:`jaxftc.closedloop.Gains` as NumPy values for the oracle."""
    return {k: np.asarray(getattr(g, k)) for k in ("K0", "K1", "rho1", "delta1", "rho2",
                                                   "delta2", "rho_c", "delta_c", "tau_f")}


#: the spec of notebook 01's runs at its small size (``notebooks/01_thesis_chapter3.py``:
#: ``run()``, ``RECORD``, ``T_FINAL``): a test that simulates a scheme-1 loop at it runs the
#: notebook's compiled programs (ftc1, noreconf, linearized), which the persistent
#: compilation cache hands from the notebook's kernel to this process or back (the
#: parameters are arguments of ``simulate_jit``, not constants, so fault sizes and gains are
#: free). Keep the three in step with the notebook, or each test compiles its own program.
NB01_RECORD = ("e", "x", "fa", "fa_hat", "fs", "fs_hat")
NB01_T_FINAL = 10.0


@functools.cache
def nb01_run(name: str):
    """(built, {signal: (T, k) NumPy array}) of built-in ``name`` with SHORT_FAULTS over
    notebook 01's 10 s, one realisation (key 0); cached for the session."""
    from jaxftc import scenarios
    from jaxftc.simulate import simulate_jit

    b = scenarios.build(short_scenario(name, NB01_T_FINAL), record=NB01_RECORD,
                        t_final=NB01_T_FINAL)
    r = simulate_jit(b.params, jax.random.key(0), b.spec)
    return b, {k: np.asarray(v) for k, v in r.traj.items()}
