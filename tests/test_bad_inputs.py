"""Bad inputs are refused early and clearly (issue 16): a table of CLI arguments and Python API
calls, each refused with a non-zero exit (CLI) or the documented exception (API), a message
that names the offending key or argument, no traceback, nothing simulated before the error
(the batch runners are replaced by a tripwire) and under 2 s each. A few run end to end in a
subprocess to show the console entry point prints no traceback either."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import errors_doc
import jax
import numpy as np
import pytest
from conftest import run_cached

from jaxftc import inputs, io, runtime, scenarios
from jaxftc import studies as mc
from jaxftc.cli import main
from jaxftc.errors import EnvironmentSettingError
from jaxftc.run import run_scenario
from jaxftc.scenarios import ScenarioError
from jaxftc.simulate import Trajectories, monte_carlo, realisation_keys, run_batch, simulate_jit

N3 = "thesis-ch3-noise"
FAULT_NAN = ('faults=[{kind="step", target="actuator", channel=0, onset=1.0, '
             'magnitude=nan}]')
FAULT_INF = FAULT_NAN.replace("nan", "inf")
FAULT_NEG_ONSET = FAULT_NAN.replace("magnitude=nan", "magnitude=1.0").replace("1.0,", "-1.0,",
                                                                              1)


def _glr_observer():
    """The ``glr`` observer of thesis-ch3-noise-active (built, not simulated)."""
    return scenarios.build(scenarios.load("thesis-ch3-noise-active")).spec.loop.observer


def _glr_active():
    """:mod:`jaxftc.detectors.active` (the glr observer), imported when a case needs it."""
    from jaxftc.detectors import active

    return active


def _glr_study():
    """:mod:`jaxftc.detectors.study` (the GLR studies), imported when a case needs it."""
    from jaxftc.detectors import study

    return study


def _monitor_beside_sampled():
    """A loop whose observer is sampled (the EKF + GLR bank) given a monitor too."""
    from jaxftc.closedloop import LoopConfig
    from jaxftc.observers import Observer

    def mk(name):
        return Observer(name, lambda ctx, prm, st: None, lambda *a: (), size=0,
                        sample=lambda ctx, prm, st, held, y, b: (st, held, {}),
                        held_init=lambda ctx, prm: ())

    LoopConfig(actuator_observer=mk("a"), monitor=mk("b"))


def _files(tmp: Path) -> None:
    """The input files some cases read."""
    (tmp / "run4.toml").write_text(f'study = "thresholds"\nscenario = "{N3}"\nrun = 4\n')
    (tmp / "study.toml").write_text(f'study = "bogus"\nscenario = "{N3}"\n')
    (tmp / "grid2.toml").write_text(f'scenario = "{N3}"\n[grid]\n"noise.psd" = [0.1]\n'
                                    '"gains.rho2" = [1.0]\n')
    (tmp / "noscen.toml").write_text('study = "thresholds"\nruns = 2\n')
    (tmp / "runs0.toml").write_text(f'scenario = "{N3}"\nruns = 0\n')
    (tmp / "badset.toml").write_text(f'scenario = "{N3}"\nsets = ["gains.rho2=abc"]\n')
    (tmp / "badtoml.toml").write_text('scenario = "x\n')
    (tmp / "lawsbad.toml").write_text(f'study = "laws"\nscenario = "{N3}"\nlaws = ["bogus"]\n')
    (tmp / "lawsconf.toml").write_text(f'study = "confusion"\nscenario = "{N3}"\n'
                                       'laws = ["pd"]\n')
    (tmp / "thr_list.json").write_text("[1, 2]")
    (tmp / "thr_str.json").write_text(json.dumps({"thresholds": {"fa1": "big"}}))
    (tmp / "ext.toml").write_text('extends = "thesis-ch4"\n[gains]\nrho2 = 1.0\n')
    (tmp / "bad.nc").write_text("not a netcdf file")
    (tmp / "scen.txt").write_text("[sim]\ndt = 0.001\n")


# (id, argv, text the message must contain, exit status); {tmp} is the test's folder
CLI_CASES = [
    ("sweep-missing-file", ["sweep", "{tmp}/nothere.toml"], "nothere.toml", 2),
    ("confusion-missing-thresholds-file",
     ["confusion", N3, "--runs-per-class", "2", "--thresholds-file", "{tmp}/nothere.json"],
     "--thresholds-file", 2),
    ("roc-missing-dataset", ["roc", N3, "--dataset", "{tmp}/nothere.nc"], "--dataset", 2),
    ("glr-with-threshold-kind", ["confusion", N3, "--detector", "glr", "--runs-per-class",
                                 "1", "--threshold-kind", "far"],
     "--threshold-kind is not supported with --detector glr", 2),
    ("glr-smo-thresholds-file", ["confusion", N3, "--detector", "glr", "--runs-per-class",
                                 "1", "--thresholds-file", "{tmp}/thr_str.json"],
     "not GLR thresholds", 2),
    ("unknown-detector", ["thresholds", N3, "--detector", "kalman", "--runs", "2"],
     "--detector", 2),
    ("roc-dataset-not-netcdf", ["roc", N3, "--dataset", "{tmp}/bad.nc"], "--dataset", 2),
    ("simulate-out-unwritable", ["simulate", "thesis-ch3", "--out", "/proc/x.nc"], "--out", 2),
    ("simulate-plot-unwritable", ["simulate", "thesis-ch3", "--plot", "/proc/nope.png"],
     "--plot", 2),
    ("simulate-out-is-folder", ["simulate", "thesis-ch3", "--out", "{tmp}"], "--out", 2),
    ("thresholds-out-unwritable", ["thresholds", N3, "--runs", "2", "--out", "/proc/thr.nc"],
     "--out", 2),
    ("thresholds-plot-unwritable", ["thresholds", N3, "--runs", "2", "--plot", "/proc/t.png"],
     "--plot", 2),
    ("figures-out-unwritable", ["figures", "ch3", "--out", "/proc/figs"], "--out", 2),
    ("tune-out-unwritable", ["tune", "thesis-ch3", "--out", "/proc/x.toml"], "--out", 2),
    ("set-quoted-number", ["show", "thesis-ch3", "--set", 'gains.rho2="0.5"'], "gains.rho2",
     2),
    ("set-word-for-number", ["show", "thesis-ch3", "--set", "gains.rho2=abc"], "gains.rho2", 2),
    ("set-decimate-0", ["show", "thesis-ch3", "--set", "sim.decimate=0"], "sim.decimate", 2),
    ("set-extends", ["show", "thesis-ch3", "--set", "extends=thesis-ch4"], "extends", 2),
    ("overlay-extends", ["show", "thesis-ch3", "--overlay", "{tmp}/ext.toml"], "extends", 2),
    ("overlay-missing", ["show", "thesis-ch3", "--overlay", "{tmp}/nothere.toml"], "overlay",
     2),
    ("num-processes-without-distributed",
     ["thresholds", N3, "--runs", "2", "--num-processes", "2"], "--distributed", 2),
    ("show-negative-dt", ["show", "thesis-ch3", "--set", "sim.dt=-1"], "sim.dt", 2),
    ("fault-magnitude-nan", ["show", "thesis-ch3", "--set", FAULT_NAN], "faults[0].magnitude",
     2),
    ("fault-magnitude-inf", ["simulate", "thesis-ch3", "--set", FAULT_INF],
     "faults[0].magnitude", 2),
    ("fault-onset-negative", ["show", "thesis-ch3", "--set", FAULT_NEG_ONSET],
     "faults[0].onset", 2),
    ("noise-psd-negative", ["simulate", N3, "--set", "noise.psd=-1"], "noise.psd", 2),
    ("sweep-unknown-key", ["sweep", "{tmp}/run4.toml"], "'run'", 2),
    ("sweep-bad-study", ["sweep", "{tmp}/study.toml"], "study", 2),
    ("sweep-two-grid-keys", ["sweep", "{tmp}/grid2.toml"], "grid", 2),
    ("sweep-no-scenario", ["sweep", "{tmp}/noscen.toml"], "scenario", 2),
    ("sweep-runs-0", ["sweep", "{tmp}/runs0.toml"], "runs", 2),
    ("sweep-bad-set", ["sweep", "{tmp}/badset.toml"], "gains.rho2", 2),
    ("sweep-not-toml", ["sweep", "{tmp}/badtoml.toml"], "TOML", 2),
    ("sweep-laws-unknown", ["sweep", "{tmp}/lawsbad.toml"], "laws must be a non-empty list", 2),
    ("sweep-laws-not-laws-study", ["sweep", "{tmp}/lawsconf.toml"],
     "take effect only with study", 2),
    ("laws-unknown-law", ["laws", N3, "--laws", "pd,bogus"], "unknown law 'bogus'", 2),
    ("laws-law-twice", ["laws", N3, "--laws", "pd,pd"], "names a law twice", 2),
    ("laws-reference-not-run", ["laws", N3, "--laws", "pd,noreconf", "--reference", "ftc1"],
     "--reference ftc1", 2),
    ("laws-runs-per-class-0", ["laws", N3, "--runs-per-class", "0"], "--runs-per-class", 2),
    ("laws-out-unwritable", ["laws", N3, "--out", "/proc/x.nc"], "--out /proc/x.nc", 2),
    ("laws-plot-unwritable", ["laws", N3, "--plot", "/proc/x.png"], "--plot /proc/x.png", 2),
    ("laws-t-final-short", ["laws", N3, "--t-final", "45"], "RMS window", 2),
    ("sweep-compare-missing", ["sweep", "{tmp}/noscen.toml", "--compare", "{tmp}/no.json"],
     "scenario", 2),
    ("printed-design-other-Ds", ["simulate", "thesis-ch3", "--set", "design.Ds=[0,0,0,0,1,0]"],
     "design.method", 2),
    ("dt-longer-than-horizon", ["simulate", "thesis-ch3", "--set", "sim.dt=200"], "n_steps", 2),
    ("simulate-runs-0", ["simulate", "thesis-ch3", "--runs", "0"], "--runs", 2),
    ("simulate-t-final-negative", ["simulate", "thesis-ch3", "--t-final", "-1"], "--t-final",
     2),
    ("ch4-printed-refusal-names-the-fix", ["simulate", "thesis-ch4-printed", "--t-final", "1"],
     "--allow-unverified-design", 2),
    ("confusion-runs-per-class-0", ["confusion", N3, "--runs-per-class", "0"],
     "--runs-per-class", 2),
    ("confusion-thresholds-runs-0",
     ["confusion", N3, "--runs-per-class", "2", "--thresholds-runs", "0"], "--thresholds-runs",
     2),
    ("confusion-noise-scale-negative",
     ["confusion", N3, "--runs-per-class", "2", "--noise-scale", "-1"], "--noise-scale", 2),
    ("confusion-thresholds-file-not-object",
     ["confusion", N3, "--runs-per-class", "2", "--thresholds-file", "{tmp}/thr_list.json"],
     "--thresholds-file", 2),
    ("confusion-thresholds-file-string-value",
     ["confusion", N3, "--runs-per-class", "2", "--thresholds-file", "{tmp}/thr_str.json"],
     "--thresholds-file", 2),
    ("thresholds-alpha-2", ["thresholds", N3, "--runs", "4", "--alpha", "2"], "--alpha", 2),
    ("thresholds-runs-0", ["thresholds", N3, "--runs", "0"], "--runs", 2),
    ("thresholds-chunk-0", ["thresholds", N3, "--runs", "4", "--chunk", "0"], "--chunk", 2),
    ("thresholds-t-final-0", ["thresholds", N3, "--runs", "4", "--t-final", "0"], "--t-final",
     2),
    ("thresholds-transient-negative", ["thresholds", N3, "--runs", "4", "--transient", "-1"],
     "--transient", 2),
    ("thresholds-transient-after-horizon",
     ["thresholds", N3, "--runs", "4", "--transient", "500"], "transient", 2),
    ("thresholds-montecarlo-alpha", ["thresholds", N3, "--runs", "4", "--set",
                                     "montecarlo.alpha=2"], "montecarlo.alpha", 2),
    ("thresholds-montecarlo-unknown-key", ["thresholds", N3, "--runs", "4", "--set",
                                           "montecarlo.alfa=0.1"], "alfa", 2),
    ("thresholds-runs-not-int", ["thresholds", N3, "--runs", "abc"], "--runs", 2),
    ("detect-size-runs-0", ["detect-size", N3, "--runs-per-point", "0"], "--runs-per-point", 2),
    ("detect-size-factors-word", ["detect-size", N3, "--runs-per-point", "2", "--factors",
                                  "abc"], "--factors", 2),
    ("detect-size-factors-negative", ["detect-size", N3, "--runs-per-point", "2",
                                      "--factors=-1,2"], "--factors", 2),
    ("detect-size-pd-target", ["detect-size", N3, "--runs-per-point", "2", "--pd-target",
                               "1.5"], "--pd-target", 2),
    ("detect-size-alpha-0", ["detect-size", N3, "--runs-per-point", "2", "--alpha", "0"],
     "--alpha", 2),
    ("roc-needs-runs", ["roc", N3], "--runs-per-class", 2),
    ("roc-n-thresholds-1", ["roc", N3, "--runs-per-class", "2", "--n-thresholds", "1"],
     "--n-thresholds", 2),
    ("precision-runs-0", ["precision", N3, "--runs", "0"], "--runs", 2),
    ("simulate-seed-negative", ["simulate", "thesis-ch3", "--seed", "-1"], "--seed", 2),
    ("thresholds-seed-negative", ["thresholds", N3, "--runs", "2", "--seed", "-3"], "--seed", 2),
    ("tune-seed-negative", ["tune", "thesis-ch3", "--seed", "-1"], "--seed", 2),
    ("precision-rtol-negative", ["precision", N3, "--runs", "2", "--rtol", "-1"], "--rtol", 2),
    ("detectability-alpha", ["detectability", N3, "--alpha", "1.5"], "--alpha", 2),
    ("detectability-target", ["detectability", N3, "--target", "0"], "--target", 2),
    ("tune-batch-0", ["tune", "thesis-ch3", "--batch", "0"], "--batch", 2),
    ("tune-lr-negative", ["tune", "thesis-ch3", "--lr", "-1"], "--lr", 2),
    ("tune-unknown-param", ["tune", "thesis-ch3", "--params", "rho9"], "rho9", 2),
    ("tune-compress-without-t-final", ["tune", "thesis-ch3", "--compress-faults"],
     "--t-final", 2),
    ("unknown-scenario", ["simulate", "thesis-ch9"], "thesis-ch9", 2),
    ("missing-scenario-file", ["simulate", "{tmp}/nothere.toml"], "nothere.toml", 2),
    ("scenario-file-not-toml", ["show", "{tmp}/scen.txt"], ".toml", 2),
    ("set-without-equals", ["show", "thesis-ch3", "--set", "gains.rho2"], "--set", 2),
    ("set-unknown-key", ["show", "thesis-ch3", "--set", "gains.rho9=1"], "rho9", 2),
    ("set-t-final-inf", ["show", "thesis-ch3", "--set", "sim.t_final=inf"], "sim.t_final", 2),
    ("set-bool-for-matrix", ["show", "thesis-ch3", "--set", "gains.K0=true"], "gains.K0", 2),
    ("set-number-for-bool", ["show", N3, "--set", "noise.enabled=1"], "noise.enabled", 2),
    ("set-hold-steps-0", ["show", "thesis-ch3", "--set", "sim.hold_steps=0"], "sim.hold_steps",
     2),
    ("set-unknown-design-method", ["design", "thesis-ch3", "--set", "design.method=bogus"],
     "design.method", 2),
    ("set-unknown-controller", ["simulate", "thesis-ch3", "--set", "loop.controller=bogus"],
     "loop", 2),
    ("figures-t-final-negative", ["figures", "ch3", "--t-final", "-5"], "--t-final", 2),
]

# (id, call, exception type, text the message must contain)
API_CASES = [
    ("glr-negative-threshold",
     '`glr_study.check_thresholds({**{v: {"fa1": 0.0} for v in glr_study.VARIANTS}, '
     '"llr_run": {"fa1": -1.0}}, ["fa1"])`',
     lambda sc, tmp: _glr_study().check_thresholds(
         {**{v: {"fa1": 0.0} for v in _glr_study().VARIANTS}, "llr_run": {"fa1": -1.0}},
         ["fa1"]), ValueError, "negative thresholds {'fa1': -1.0}"),
    ("confirmed-wrong-state",
     '`active.confirmed(scenarios.build(scenarios.load("thesis-ch3-noise-active")).spec.loop'
     '.observer, np.zeros(3))`',
     lambda sc, tmp: _glr_active().confirmed(_glr_observer(), np.zeros(3)), ValueError,
     "24 entries (4m + 3H), got shape (3,)"),
    ("glr-config-q-w-size",
     '`dataclasses.replace(scenarios.build(scenarios.load("thesis-ch3-noise-active")).spec.loop'
     '.observer.sample.cfg, q_w=(1e-3, 1e-3))`',
     lambda sc, tmp: dataclasses.replace(_glr_observer().sample.cfg, q_w=(1e-3, 1e-3)),
     ValueError, "q_w must be 3 finite numbers >= 0"),
    ("study-given-a-name", '`mc.thresholds("thesis-ch3-noise", 4)`',
     lambda sc, tmp: mc.thresholds(N3, 4), TypeError, "scenarios.load"),
    ("thresholds-runs-0", '`mc.thresholds(sc, 0)`',
     lambda sc, tmp: mc.thresholds(sc, 0), ValueError, "runs"),
    ("thresholds-runs-float", '`mc.thresholds(sc, 2.5)`',
     lambda sc, tmp: mc.thresholds(sc, 2.5), TypeError, "runs"),
    ("thresholds-alpha-2", '`mc.thresholds(sc, 2, alpha=2.0)`',
     lambda sc, tmp: mc.thresholds(sc, 2, alpha=2.0), ValueError,
     "alpha"),
    ("thresholds-out-unwritable", '`mc.thresholds(sc, 2, out="/proc/x.nc")`',
     lambda sc, tmp: mc.thresholds(sc, 2, out="/proc/x.nc"),
     ValueError, "out"),
    ("confusion-runs-0", '`mc.confusion(sc, 0)`',
     lambda sc, tmp: mc.confusion(sc, 0), ValueError, "runs_per_class"),
    ("confusion-thr-list", '`mc.confusion(sc, 1, thr=[1.0, 2.0])`',
     lambda sc, tmp: mc.confusion(sc, 1, thr=[1.0, 2.0]), TypeError,
     "thr"),
    ("confusion-window-reversed", '`mc.confusion(sc, 1, window=(5.0, 1.0))`',
     lambda sc, tmp: mc.confusion(sc, 1, window=(5.0, 1.0)),
     ValueError, "montecarlo.window"),
    ("roc-runs-0", '`mc.roc(sc, 0)`', lambda sc, tmp: mc.roc(sc, 0), ValueError, "runs_per_class"),
    ("detect-size-runs-0", '`mc.detection_vs_size(sc, 0)`',
     lambda sc, tmp: mc.detection_vs_size(sc, 0), ValueError,
     "runs_per_point"),
    ("precision-runs-0", '`mc.precision(sc, 0)`',
     lambda sc, tmp: mc.precision(sc, 0), ValueError, "runs"),
    ("load-sets-as-string", '`scenarios.load("thesis-ch3", sets="gains.rho2=1")`',
     lambda sc, tmp: scenarios.load("thesis-ch3", sets="gains.rho2=1"),
     TypeError, "sets"),
    ("load-overlays-as-string", '`scenarios.load("thesis-ch3", overlays="tuned.toml")`',
     lambda sc, tmp: scenarios.load("thesis-ch3", overlays="tuned.toml"), TypeError,
     "overlays"),
    ("load-word-for-number", '`scenarios.load("thesis-ch3", sets=("gains.rho2=abc",))`',
     lambda sc, tmp: scenarios.load("thesis-ch3", sets=("gains.rho2=abc",)), ScenarioError,
     "gains.rho2"),
    ("build-dt-longer-than-horizon",
     '`scenarios.build(scenarios.merge(sc, {"sim": {"dt": 200.0}}))`',
     lambda sc, tmp: scenarios.build(scenarios.merge(sc, {"sim": {"dt": 200.0}})),
     ScenarioError, "n_steps"),
    ("build-t-final-shorter-than-dt", '`scenarios.build(sc, t_final=1e-5)`',
     lambda sc, tmp: scenarios.build(sc, t_final=1e-5), ScenarioError, "n_steps"),
    ("loop-monitor-not-sampled", '`LoopConfig(monitor="glr")` (`jaxftc.closedloop`)',
     lambda sc, tmp: __import__("jaxftc.closedloop").closedloop.LoopConfig(monitor="glr"),
     ValueError, "LoopConfig.monitor must be None or an Observer with a sampled part"),
    ("loop-monitor-beside-sampled",
     '`LoopConfig(actuator_observer=A, monitor=B)` (`A`, `B` observers with a sampled part, '
     'named "a" and "b")',
     lambda sc, tmp: _monitor_beside_sampled(), ValueError, "beside the sampled observer 'a'"),
]


@pytest.fixture(scope="module")
def tmp(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    _files(d)
    return d


@pytest.fixture(scope="module", autouse=True)
def _imported():
    """The modules a refusal may import (matplotlib for --plot's formats, xarray for a
    --dataset, the studies, the GLR detector, the detectability bound) imported once, so the
    2 s per case is the checking, not a first import."""
    import matplotlib.pyplot  # noqa: F401
    import xarray  # noqa: F401

    import jaxftc.detectability  # noqa: F401
    import jaxftc.detectors.study  # noqa: F401
    import jaxftc.tuning  # noqa: F401


#: what a refusal must never reach: the batch runners of the SMO studies, of the GLR detector
#: and of ``simulate``, the detectability scans, and the compilation of any program ahead of
#: time (``jax.jit(f).lower(...).compile()``, how jaxftc compiles its programs; JAX's eager
#: per-operation kernels of a scenario's build are not programs)
TRIPWIRES = (("jaxftc.simulate", "run_batch"), ("jaxftc.simulate.batch", "run_batch"),
             ("jaxftc.simulate", "simulate_jit"), ("jaxftc.simulate", "monte_carlo"),
             ("jaxftc.studies", "run_chunk"), ("jaxftc.studies.engine", "run_chunk"),
             ("jaxftc.detectors.run", "run_batch"),
             ("jaxftc.detectability.report", "_signature_batch"),
             ("jaxftc.detectability.report", "kalman_deflection"),
             ("jax.stages", "Lowered.compile"))


@pytest.fixture
def tripwire(monkeypatch):
    """Fail the test if anything is simulated or compiled: each of :data:`TRIPWIRES` raises
    (and records its call, should the code under test swallow the error)."""
    import importlib

    calls = []

    def wire(name):
        def boom(*a, **k):
            calls.append(name)
            raise AssertionError(f"{name} called before refusing the input")
        return boom

    for mod, attr in TRIPWIRES:
        obj = importlib.import_module(mod)
        *outer, last = attr.split(".")
        for o in outer:
            obj = getattr(obj, o)
        monkeypatch.setattr(obj, last, wire(f"{mod}.{attr}"))
    yield calls
    assert calls == [], f"simulated or compiled before refusing: {calls}"


#: a refusal answers within this many seconds (wall, per case, in this process)
REFUSAL_S = 2.0
DOC_ROWS = errors_doc.rows()


def _documented(key: str, rc: int, err: str, folder: Path) -> None:
    """The case's row of docs/errors.md: the last line of stderr is its whole message, the
    exit status its exit."""
    assert key in DOC_ROWS, f"no row in docs/errors.md for {key}"
    msg, code = DOC_ROWS[key]
    last = err.strip().splitlines()[-1] if err.strip() else ""
    assert errors_doc.same_message(msg, last, str(folder)), (
        f"docs/errors.md's message of {key}:\n  {msg}\nstderr:\n  {last}")
    assert code is None or rc == code, (key, rc, code)


def _run_cli(argv, capsys, *, refusal: bool = False):
    """``main(argv)``: exit status, stdout, stderr; a ``refusal`` must answer within
    :data:`REFUSAL_S`."""
    t0 = time.perf_counter()
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse usage errors
        rc = e.code
    wall = time.perf_counter() - t0
    cap = capsys.readouterr()
    assert not refusal or wall < REFUSAL_S, \
        f"refused after {wall:.2f} s, not within {REFUSAL_S} s: {argv}"
    return rc, cap.out, cap.err


def test_table_has_enough_cases():
    assert len(CLI_CASES) + len(API_CASES) >= 50
    assert len({c[0] for c in CLI_CASES}) == len(CLI_CASES)


@pytest.mark.parametrize("name, argv, text, code", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_cli_refuses(name, argv, text, code, tmp, tripwire, capsys):
    """Exit ``code`` within 2 s, nothing simulated or compiled (the tripwire), no traceback,
    the argument named, and the whole message of the case's row of docs/errors.md."""
    rc, out, err = _run_cli([a.replace("{tmp}", str(tmp)) for a in argv], capsys,
                            refusal=True)
    assert rc == code, (rc, out, err)
    assert "Traceback" not in out + err
    assert text in err, err
    _documented(_cli_key(argv), rc, err, tmp)


@pytest.mark.parametrize("name, doc, call, exc, text", API_CASES, ids=[c[0] for c in API_CASES])
def test_api_refuses(name, doc, call, exc, text, tmp, tripwire):
    _api_refuses(doc, call, exc, text, tmp)


def _api_refuses(doc, call, exc, text, tmp):
    """Raises ``exc`` within 2 s, nothing simulated or compiled, the argument named, and
    ``Type: message`` the whole row of docs/errors.md."""
    sc = scenarios.load(N3)
    t0 = time.perf_counter()
    with pytest.raises(exc) as info:  # the tripwire: refused before anything is simulated
        call(sc, tmp)
    wall = time.perf_counter() - t0
    assert wall < REFUSAL_S, f"refused after {wall:.2f} s: {doc}"
    assert text in str(info.value)
    assert doc in DOC_ROWS, f"no row in docs/errors.md for {doc}"
    got = f"{type(info.value).__name__}: {info.value}"
    assert errors_doc.same_message(DOC_ROWS[doc][0], got, str(tmp)), (DOC_ROWS[doc][0], got)


def test_resume_refusal_names_the_argument(tmp_path, tripwire, capsys):
    """A stored chunk made with another --chunk is refused, naming --chunk."""
    import numpy as np
    import xarray as xr

    folder = tmp_path / "thr.nc.chunks"
    folder.mkdir()
    xr.Dataset({"ok": ("realisation", np.ones(3, np.int8))},
               coords={"seed": ("realisation", np.zeros(3, np.int64))},
               attrs={"fingerprint": "other", "chunk": 3, "study": "thresholds"}).to_netcdf(
        folder / "chunk_000000.nc", engine="h5netcdf")
    rc, out, err = _run_cli(["thresholds", N3, "--runs", "4", "--chunk", "2", "--set",
                             "sim.t_final=3.0", "--set", "montecarlo.transient=1.0", "--out",
                             str(tmp_path / "thr.nc")], capsys)
    assert rc == 2, err
    assert "--chunk" in err and "fingerprint mismatch" in err
    assert "Traceback" not in out + err


def test_late_fault_is_warned(capsys):
    """A fault whose onset is after t_final is named in a warning (not silently dropped)."""
    sc = scenarios.load("thesis-ch3")
    with pytest.warns(scenarios.FaultOutsideHorizonWarning, match=r"never act"):
        scenarios.build(sc, t_final=5.0, decimate=0)


def test_help_lists_exit_status(capsys):
    assert "2 invalid input" in main.__doc__


@pytest.mark.parametrize("argv, text", [
    (["sweep", "nothere.toml"], "nothere.toml"),
    (["simulate", "thesis-ch3", "--out", "/proc/x.nc"], "--out"),
    (["show", "thesis-ch3", "--set", "sim.dt=-1"], "sim.dt"),
    (["thresholds", N3, "--runs", "4", "--alpha", "2"], "--alpha"),
])
def test_console_no_traceback(argv, text):
    """End to end through the console script: exit 2, the message, no traceback."""
    r = subprocess.run([sys.executable, "-m", "jaxftc.cli", *argv], capture_output=True,
                       text=True, timeout=60, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert r.returncode == 2, r
    assert "Traceback" not in r.stdout + r.stderr
    assert text in r.stderr and r.stderr.startswith("jaxftc: error:")


def test_all_diverged_exits_1(capsys):
    """A run that finishes with every realisation NaN/diverged is not a silent success."""
    rc, out, err = _run_cli(["simulate", "thesis-ch3", "--t-final", "0.2", "--set",
                             "gains.K1=1e5", "--json"], capsys)
    assert rc == 1
    assert "every one of the 1 run(s) went NaN or diverged" in err
    assert json.loads(out)["nan_runs"] == 1


def test_stored_scenario_has_the_cli_horizon(tmp_path, capsys):
    """``simulate --t-final 9 --out`` stores t_final = 9 (not the scenario's 100 s) in the
    file's scenario. The run is conftest's shortened thesis-ch3 (SHORT_FAULTS as an overlay):
    the compiled program of ``run_cached`` and test_cli, not one of its own."""
    import tomllib

    import tomli_w
    import xarray as xr
    from conftest import SHORT_FAULTS

    faults = tmp_path / "faults.toml"
    faults.write_text(tomli_w.dumps({"faults": SHORT_FAULTS}))
    rc, out, err = _run_cli(["simulate", "thesis-ch3", "--t-final", "9", "--overlay",
                             str(faults), "--out", str(tmp_path / "s.nc"), "--json"], capsys)
    assert rc == 0, err
    with xr.open_dataset(tmp_path / "s.nc", engine="h5netcdf") as ds:
        sc = tomllib.loads(ds.attrs["scenario_toml"])
        assert scenarios.load("thesis-ch3")["sim"]["t_final"] == 100.0
        assert sc["sim"]["t_final"] == 9.0
        for name in [*ds.data_vars, *ds.coords]:
            a = ds[name].attrs
            assert (a.get("units") or a.get("units_by") in ds.coords) and a.get("long_name"), \
                name
        assert "units" not in ds["e"].attrs  # one unit per variable: per coordinate here
        assert list(ds[ds["e"].attrs["units_by"]].values) == ["m", "m", "rad"]
        assert ds["time"].attrs["units"] == "s"


def test_list_show_help_version_stay_light():
    """``list``/``show``/``--help``/``--version`` import neither the closed loop nor cvxpy,
    xarray or matplotlib (and not JAX, once ``jaxftc/__init__`` does not import it)."""
    code = textwrap.dedent("""
        import sys
        import jaxftc
        jax_by_init = "jax" in sys.modules
        from jaxftc.cli import main
        for argv in (["list"], ["show", "thesis-ch3-noise"], ["--help"], ["--version"],
                     ["thresholds", "--help"]):
            try:
                main(argv)
            except SystemExit:
                pass
        heavy = [m for m in ("cvxpy", "xarray", "matplotlib", "scipy", "jaxftc.simulate",
                             "jaxftc.closedloop", "jaxftc.studies", "jaxftc.tuning")
                 if m in sys.modules]
        if not jax_by_init:
            heavy += [m for m in ("jax",) if m in sys.modules]
        print("HEAVY", heavy)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert "HEAVY []" in r.stdout, r.stdout[-500:]


@pytest.fixture(scope="module")
def built_short():
    return scenarios.build(scenarios.load("thesis-ch3", sets=("sim.t_final=0.2",)),
                           record=("e",), decimate=10)


def _keys(n):
    return realisation_keys(jax.random.key(0), np.arange(n))


SIM_CASES = [
    ("simulate-params-spec-swapped",
     lambda b: simulate_jit(b.spec, jax.random.key(0), b.params), TypeError,
     "spec must be a SimSpec"),
    ("simulate-batch-of-keys", lambda b: simulate_jit(b.params, _keys(2), b.spec), TypeError,
     "monte_carlo"),
    ("monte-carlo-single-key", lambda b: monte_carlo(b.params, jax.random.key(0), b.spec),
     TypeError, "realisation_keys"),
    ("run-batch-single-key", lambda b: run_batch(b.params, jax.random.key(0), b.spec),
     TypeError, "realisation_keys"),
    ("monte-carlo-scenario-dict", lambda b: monte_carlo(b.scenario, _keys(2), b.spec),
     TypeError, "LoopParams"),
    ("signal-not-recorded", lambda b: Trajectories({"e": np.zeros((2, 3))})["fa_hat"],
     KeyError, "record="),
]


@pytest.mark.parametrize("name, call, exc, text", SIM_CASES, ids=[c[0] for c in SIM_CASES])
def test_simulation_api_refuses(name, call, exc, text, built_short):
    """The simulation entry points refuse swapped or wrong arguments (before compiling) and a
    read of an unrecorded signal names the fix."""
    with pytest.raises(exc, match=re.escape(text)):
        call(built_short)


# -- issue 27: outputs that never destroy, bounded work, inputs of the wrong kind, start-up ---

DEEP = "[" * 3000 + "1" + "]" * 3000
FAULT_ONSET_LIST = FAULT_NAN.replace("onset=1.0", "onset=[1.0, 2.0]").replace("nan", "1.0")


def _files27(tmp: Path) -> None:
    """What the issue-27 cases read or must not destroy."""
    import xarray as xr

    for name in ("fifo", "fifo.toml", "fifo.png"):
        if not (tmp / name).exists():
            os.mkfifo(tmp / name)
    if not (tmp / "null.nc").is_symlink():
        (tmp / "null.nc").symlink_to("/dev/null")
    (tmp / "afile").write_text("a file, not a folder")
    (tmp / "blocked.nc.chunks").write_text("a file where the chunks folder goes")
    ch = ["fa1", "fa2"]
    study = lambda kind, name, **a: xr.Dataset(  # noqa: E731
        {"mean_abs": (("realisation", "channel"), np.ones((2, 2)))},
        coords={"realisation": [0, 1], "channel": ch},
        attrs={"study": kind, "scenario_toml": f'name = "{name}"\n', **a})
    study("thresholds", N3).to_netcdf(tmp / "thr.nc", engine="h5netcdf")
    study("confusion", "thesis-ch4-noise").to_netcdf(tmp / "other.nc", engine="h5netcdf")
    study("confusion", N3, chunk_index=0).to_netcdf(tmp / "chunk.nc", engine="h5netcdf")
    xr.Dataset({"e": (("realisation", "time", "coord"), np.zeros((1, 3, 3)))},
               coords={"time": [0.0, 0.1, 0.2]},
               attrs={"scenario_toml": 'name = "thesis-ch3"\n'}).to_netcdf(
        tmp / "sim.nc", engine="h5netcdf")
    thr = {"thresholds": {"fa1": 1.0, "fa2": 1.0, "fa3": 1.0, "fs": 1.0}, "scenario": N3}
    (tmp / "thr_inf.json").write_text(json.dumps(
        {**thr, "thresholds": {**thr["thresholds"], "fa1": math.inf}}))
    (tmp / "thr_other.json").write_text(json.dumps({**thr, "scenario": "thesis-ch4-noise"}))
    (tmp / "thr_far_inf.json").write_text(json.dumps(
        {**thr, "far_thresholds": {**thr["thresholds"], "fs": math.inf}}))


# (id, argv, text the message must contain, exit status)
CLI_CASES_27 = [
    # outputs that never destroy: refused before the run
    ("out-device", ["simulate", "thesis-ch3", "--out", "/dev/null"], "is a device", 2),
    ("out-fifo", ["simulate", "thesis-ch3", "--out", "{tmp}/fifo"], "FIFO", 2),
    ("out-symlink-to-device", ["simulate", "thesis-ch3", "--out", "{tmp}/null.nc"],
     "symlink's target /dev/null", 2),
    ("out-parent-is-a-file", ["simulate", "thesis-ch3", "--out", "{tmp}/afile/x.nc"],
     "is not a folder", 2),
    ("thresholds-out-device", ["thresholds", N3, "--runs", "2", "--out", "/dev/null"],
     "is a device", 2),
    ("thresholds-out-fifo", ["thresholds", N3, "--runs", "2", "--out", "{tmp}/fifo"], "FIFO",
     2),
    ("thresholds-chunks-folder-is-a-file",
     ["thresholds", N3, "--runs", "2", "--set", "sim.t_final=2", "--transient", "1", "--out",
      "{tmp}/blocked.nc"], "its chunks folder", 2),
    ("tune-out-fifo", ["tune", "thesis-ch3", "--out", "{tmp}/fifo.toml"], "FIFO", 2),
    ("plot-unknown-format", ["thresholds", N3, "--runs", "2", "--plot", "{tmp}/h.xyz"],
     "--plot {tmp}/h.xyz: '.xyz' is not a figure format", 2),
    ("plot-no-suffix", ["simulate", "thesis-ch3", "--plot", "{tmp}/h"], "--plot", 2),
    ("confusion-plot-format", ["confusion", N3, "--runs-per-class", "2", "--plot",
                               "{tmp}/c.doc"], "'.doc' is not a figure format", 2),
    ("roc-plot-format", ["roc", N3, "--runs-per-class", "2", "--plot", "{tmp}/r.bmp"],
     "--plot", 2),
    ("detect-size-plot-format", ["detect-size", N3, "--runs-per-point", "2", "--plot",
                                 "{tmp}/d.txt"], "--plot", 2),
    ("plot-fifo", ["simulate", "thesis-ch3", "--plot", "{tmp}/fifo.png"],
     "--plot {tmp}/fifo.png is a FIFO", 2),
    # bounds on every integer that reaches JAX
    ("t-final-huge", ["simulate", "thesis-ch3", "--t-final", "1e300"], "more than 2**31 - 1", 2),
    ("thresholds-t-final-huge", ["thresholds", N3, "--runs", "2", "--t-final", "1e300"],
     "more than 2**31 - 1", 2),
    ("set-t-final-huge", ["show", "thesis-ch3", "--set", "sim.t_final=1e300"], "sim.t_final",
     2),
    ("set-dt-tiny", ["show", "thesis-ch3", "--set", "sim.dt=1e-12"], "sim.dt", 2),
    ("hold-steps-float-huge", ["show", "thesis-ch3", "--set", "sim.hold_steps=1e20"],
     "sim.hold_steps", 2),
    ("hold-steps-over-int32", ["show", "thesis-ch3", "--set", "sim.hold_steps=3000000000"],
     "sim.hold_steps must be at most", 2),
    ("decimate-over-int32", ["show", "thesis-ch3", "--set", "sim.decimate=99999999999"],
     "sim.decimate must be at most", 2),
    ("fault-channel-over-int32", ["show", "thesis-ch3", "--set", FAULT_NAN.replace(
        "channel=0", "channel=9999999999").replace("nan", "1.0")], "faults[0].channel", 2),
    ("seed-uint64-max", ["simulate", "thesis-ch3", "--seed", "18446744073709551615"],
     "--seed must be at most 2**63 - 1", 2),
    ("thresholds-seed-2-63", ["thresholds", N3, "--runs", "2", "--seed",
                              "9223372036854775808"], "--seed", 2),
    ("tune-seed-huge", ["tune", "thesis-ch3", "--seed", "99999999999999999999"], "--seed", 2),
    ("simulate-runs-over-int32", ["simulate", "thesis-ch3", "--runs", "3000000000"],
     "--runs must be at most", 2),
    ("thresholds-runs-over-int32", ["thresholds", N3, "--runs", "3000000000"], "--runs", 2),
    ("thresholds-chunk-over-int32", ["thresholds", N3, "--runs", "2", "--chunk", "3000000000"],
     "--chunk", 2),
    ("simulate-memory", ["simulate", "thesis-ch3", "--runs", "100000000", "--out",
                         "{tmp}/big.nc"], "of memory (estimated before compiling)", 2),
    ("thresholds-memory", ["thresholds", N3, "--runs", "2000000000"], "of memory", 2),
    ("set-deeply-nested", ["show", "thesis-ch3", "--set", f"gains.rho2={DEEP}"],
     "nested too deeply", 2),
    ("set-deeply-nested-matrix", ["show", "thesis-ch3", "--set", f"gains.K0={DEEP}"],
     "gains.K0", 2),
    # value types and shapes, named by key
    ("list-for-scalar-gain", ["show", "thesis-ch3", "--set", "gains.rho2=[1, 2]"],
     "gains.rho2 must be a single number", 2),
    ("list-for-dt", ["show", "thesis-ch3", "--set", "sim.dt=[0.001]"], "sim.dt", 2),
    ("list-for-lambda1", ["show", "thesis-ch3", "--set", "design.lambda1=[0.1, 0.2]"],
     "design.lambda1", 2),
    ("list-for-noise-Ts", ["show", N3, "--set", "noise.Ts=[0.1]"], "noise.Ts", 2),
    ("matrix-for-delta1", ["show", "thesis-ch3", "--set", "gains.delta1=[[1.0]]"],
     "gains.delta1", 2),
    ("list-for-fault-onset", ["show", "thesis-ch3", "--set", FAULT_ONSET_LIST],
     "faults[0].onset must be a single number", 2),
    ("ragged-K0", ["show", "thesis-ch3", "--set", "gains.K0=[[1, 2], [3]]"],
     "gains.K0 must be a rectangular matrix", 2),
    ("ragged-Ds", ["show", "thesis-ch3", "--set", "design.Ds=[[1], [1, 2]]"], "design.Ds", 2),
    ("ragged-x0", ["show", "thesis-ch3", "--set", "initial.x0=[[1, 2], [3]]"], "initial.x0",
     2),
    # inputs of the wrong kind
    ("roc-dataset-simulate-out", ["roc", N3, "--dataset", "{tmp}/sim.nc"],
     "is a `jaxftc simulate --out` file", 2),
    ("roc-dataset-thresholds-out", ["roc", N3, "--dataset", "{tmp}/thr.nc"],
     "is the --out of a thresholds study", 2),
    ("roc-dataset-a-chunk", ["roc", N3, "--dataset", "{tmp}/chunk.nc"], "is one chunk", 2),
    ("roc-dataset-other-scenario", ["roc", N3, "--dataset", "{tmp}/other.nc"],
     "made for scenario 'thesis-ch4-noise', not 'thesis-ch3-noise'", 2),
    ("thresholds-file-infinite", ["confusion", N3, "--runs-per-class", "2",
                                  "--thresholds-file", "{tmp}/thr_inf.json"], "finite", 2),
    ("thresholds-file-far-infinite", ["confusion", N3, "--runs-per-class", "2",
                                      "--threshold-kind", "far", "--thresholds-file",
                                      "{tmp}/thr_far_inf.json"], "far_thresholds", 2),
    ("thresholds-file-other-scenario", ["confusion", N3, "--runs-per-class", "2",
                                        "--thresholds-file", "{tmp}/thr_other.json"],
     "scenario 'thesis-ch4-noise', not 'thesis-ch3-noise'", 2),
    ("cpu-devices-0", ["show", "thesis-ch3", "--cpu-devices", "0"], "--cpu-devices", 2),
    ("cpu-devices-word", ["show", "thesis-ch3", "--cpu-devices", "many"], "--cpu-devices", 2),
]

# (id, environment, argv, text)
ENV_CASES = [
    ("cpu-devices-word", {"JAXFTC_CPU_DEVICES": "abc"}, ["list"], "JAXFTC_CPU_DEVICES"),
    ("cpu-devices-0", {"JAXFTC_CPU_DEVICES": "0"}, ["show", "thesis-ch3"], "1 .. 4096"),
    ("cpu-devices-negative", {"JAXFTC_CPU_DEVICES": "-3"}, ["show", "thesis-ch3"],
     "JAXFTC_CPU_DEVICES"),
    ("jax-num-cpu-devices-word", {"JAX_NUM_CPU_DEVICES": "two"}, ["list"],
     "JAX_NUM_CPU_DEVICES"),
    ("compile-cache-a-file", {"JAXFTC_COMPILE_CACHE": "{tmp}/afile"}, ["show", "thesis-ch3"],
     "JAXFTC_COMPILE_CACHE"),
]

# (id, call, exception type, text)
API_CASES_27 = [
    ("build-given-a-name", '`scenarios.build("thesis-ch3")`',
     lambda sc, tmp: scenarios.build("thesis-ch3"), TypeError,
     "scenarios.load('thesis-ch3')"),
    ("build-record-as-string", '`scenarios.build(sc, record="fa_hat")`',
     lambda sc, tmp: scenarios.build(sc, record="fa_hat"),
     TypeError, "record=('fa_hat',)"),
    ("build-reduce-as-string", '`scenarios.build(sc, reduce="rfa")`',
     lambda sc, tmp: scenarios.build(sc, reduce="rfa"), TypeError,
     "reduce"),
    ("build-decimate-float", '`scenarios.build(sc, decimate=2.5)`',
     lambda sc, tmp: scenarios.build(sc, decimate=2.5), TypeError,
     "decimate"),
    ("build-decimate-negative", '`scenarios.build(sc, decimate=-1)`',
     lambda sc, tmp: scenarios.build(sc, decimate=-1), ValueError,
     "decimate"),
    ("build-t-final-inf", '`scenarios.build(sc, t_final=math.inf)`',
     lambda sc, tmp: scenarios.build(sc, t_final=math.inf), ValueError,
     "t_final"),
    ("build-t-final-huge", '`scenarios.build(sc, t_final=1e300)`',
     lambda sc, tmp: scenarios.build(sc, t_final=1e300), ScenarioError,
     "t_final (--t-final)"),
    ("thresholds-seed-negative", '`mc.thresholds(sc, 2, seed=-1)`',
     lambda sc, tmp: mc.thresholds(sc, 2, seed=-1), ValueError,
     "seed"),
    ("thresholds-seed-2-64", '`mc.thresholds(sc, 2, seed=2**64)`',
     lambda sc, tmp: mc.thresholds(sc, 2, seed=2**64), ValueError,
     "2**63 - 1"),
    ("thresholds-seed-float", '`mc.thresholds(sc, 2, seed=1.5)`',
     lambda sc, tmp: mc.thresholds(sc, 2, seed=1.5), TypeError,
     "seed"),
    ("thresholds-runs-over-int32", '`mc.thresholds(sc, 2**31)`',
     lambda sc, tmp: mc.thresholds(sc, 2**31), ValueError,
     "runs must be at most"),
    ("thresholds-out-fifo", '`mc.thresholds(sc, 2, out=DIR / "fifo")`',
     lambda sc, tmp: mc.thresholds(sc, 2, out=tmp / "fifo"),
     ValueError, "FIFO"),
    ("run-scenario-runs-0", '`run_scenario(sc, runs=0)` (`jaxftc.run`)',
     lambda sc, tmp: run_scenario(sc, runs=0), ValueError, "runs"),
    ("run-scenario-seed-negative", '`run_scenario(sc, seed=-1)`',
     lambda sc, tmp: run_scenario(sc, seed=-1), ValueError,
     "seed"),
    ("run-scenario-given-a-name", '`run_scenario("thesis-ch3-noise")`',
     lambda sc, tmp: run_scenario(N3), TypeError,
     "scenarios.load"),
    ("save-dataset-device", '`io.save_dataset(ds, "/dev/null")`',
     lambda sc, tmp: io.save_dataset(None, "/dev/null"), ValueError,
     "is a device"),
    ("figure-path-format", '`inputs.figure_path(DIR / "f.xyz", "plot")`',
     lambda sc, tmp: inputs.figure_path(tmp / "f.xyz", "plot"),
     ValueError, "not a figure format"),
    ("check-environment", '`runtime.check_environment()` with `JAXFTC_CPU_DEVICES=x`',
     lambda sc, tmp: _env_check({"JAXFTC_CPU_DEVICES": "x"}),
     EnvironmentSettingError, "JAXFTC_CPU_DEVICES"),
    ("tune-seed-negative", '`tuning.tune(problem, seed=-1)`',
     lambda sc, tmp: _tune(seed=-1), ValueError, "seed"),
    ("tune-batch-float", '`tuning.tune(problem, batch=2.5)`',
     lambda sc, tmp: _tune(batch=2.5), TypeError, "batch"),
    ("tune-lr-zero", '`tuning.tune(problem, lr=0.0)`',
     lambda sc, tmp: _tune(lr=0.0), ValueError, "lr"),
]


def _tune(**kw):
    """``tune`` checks its arguments before it touches the problem (None here)."""
    from jaxftc.tuning.optimise import tune

    return tune(None, **kw)


def _env_check(env):
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        runtime.check_environment()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture(scope="module")
def tmp27(tmp):
    _files27(tmp)
    return tmp


def test_issue27_table_has_enough_cases():
    assert len(CLI_CASES_27) + len(ENV_CASES) + len(API_CASES_27) >= 60
    assert len({c[0] for c in CLI_CASES_27}) == len(CLI_CASES_27)


@pytest.mark.parametrize("name, argv, text, code", CLI_CASES_27,
                         ids=[c[0] for c in CLI_CASES_27])
def test_cli_refuses_27(name, argv, text, code, tmp27, tripwire, capsys):
    rc, out, err = _run_cli([a.replace("{tmp}", str(tmp27)) for a in argv], capsys,
                            refusal=True)
    assert rc == code, (rc, out, err)
    assert "Traceback" not in out + err
    assert text.replace("{tmp}", str(tmp27)) in err, err
    assert err.startswith("jaxftc: error:") or "\njaxftc: error:" in err, err
    _documented(_cli_key(argv), rc, err, tmp27)
    assert (tmp27 / "fifo").is_fifo() and os.path.islink(tmp27 / "null.nc")  # untouched


@pytest.mark.parametrize("name, env, argv, text", ENV_CASES, ids=[c[0] for c in ENV_CASES])
def test_environment_refused(name, env, argv, text, tmp27, tripwire, monkeypatch, capsys):
    for k in ("JAXFTC_CPU_DEVICES", "JAX_NUM_CPU_DEVICES", "JAXFTC_COMPILE_CACHE"):
        monkeypatch.delenv(k, raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v.replace("{tmp}", str(tmp27)))
    settings = dict(runtime.SETTINGS)
    rc, out, err = _run_cli(argv, capsys, refusal=True)
    assert rc == 2 and "Traceback" not in out + err
    assert err.startswith("jaxftc: error:") and text in err, err
    _documented(errors_doc.cli_input(argv, _doc_env(env)), rc, err, tmp27)
    assert runtime.SETTINGS == settings  # nothing configured from the bad value


@pytest.mark.parametrize("name, doc, call, exc, text", API_CASES_27,
                         ids=[c[0] for c in API_CASES_27])
def test_api_refuses_27(name, doc, call, exc, text, tmp27, tripwire):
    _api_refuses(doc, call, exc, text, tmp27)


def test_import_with_a_bad_environment_warns_and_runs():
    """``import jaxftc`` with a bad JAXFTC_CPU_DEVICES: one warning naming it, no traceback,
    the defaults in force; the command refuses it with exit 2."""
    env = {**os.environ, "JAXFTC_CPU_DEVICES": "abc", "JAX_PLATFORMS": "cpu"}
    r = subprocess.run([sys.executable, "-c", "import jaxftc; print('ok', "
                        "jaxftc.runtime.SETTINGS['cpu_devices'] >= 1)"],
                       capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 0 and "ok True" in r.stdout, r
    assert "JAXFTC_CPU_DEVICES" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "jaxftc.cli", "list"], capture_output=True,
                       text=True, timeout=60, env=env)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "jaxftc: error: JAXFTC_CPU_DEVICES" in r.stderr


def test_empty_window_is_nan_not_zero(capsys):
    """A horizon shorter than the summary windows reports no value (NaN, JSON null), not 0.0;
    a horizon not a multiple of dt is warned with the horizon it gives."""
    with pytest.warns(scenarios.HorizonRoundedWarning, match="n_steps = round"):
        scenarios.build(scenarios.load("thesis-ch3"), t_final=0.0105, decimate=0)
    from jaxftc import metrics

    b, res, s = run_cached("thesis-ch3", 9.0)
    cnt = np.zeros_like(np.asarray(res.count))
    empty = res._replace(count=cnt) if hasattr(res, "_replace") else None
    if empty is None:
        import dataclasses

        empty = dataclasses.replace(res, count=cnt)
    out = metrics.summarize(empty, b.params, b.fault_specs, b.channels, b.coords,
                            b.spec.t_final, b.spec.dt)
    assert all(math.isnan(v) for v in out["control_rms"].values())
    assert all(math.isnan(v) for v in out["pre_fault_max"].values())
    assert json.loads(io.dumps(out["control_rms"])) == {f"tau{i}": None for i in (1, 2, 3)}


# -- issue 29: the documented refusals without a case, the GLR and detectability paths ------

G = ["--detector", "glr"]
# (id, argv, text the message must contain, exit status): the GLR rows go through the same
# argument checks (and messages) as the SMO path
CLI_CASES_29 = [
    ("confusion-horizon-before-window", ["confusion", N3, "--runs-per-class", "2",
                                         "--t-final", "20"], "--t-final 55 or more", 2),
    ("glr-window-longer-than-run", ["confusion", N3, "--runs-per-class", "2", *G, "--t-final",
                                    "18", "--onset", "1:2", "--window", "0.5:1"],
     "glr.window_s", 2),
    ("glr-option-without-glr", ["confusion", N3, "--runs-per-class", "2", "--glr-window", "5"],
     "--detector glr", 2),
    ("onset-reversed", ["confusion", N3, "--runs-per-class", "2", "--onset", "9:3"],
     "--onset", 2),
    ("glr-unknown-key", ["confusion", N3, "--runs-per-class", "2", "--set", "glr.windw=3"],
     "windw", 2),
    ("glr-q-w-size", ["thresholds", N3, *G, "--runs", "2", "--set", "glr.q_w=[1e-3,1e-3]"],
     "glr.q_w has shape 2", 2),
    ("glr-q-w-negative", ["thresholds", N3, *G, "--runs", "2", "--set", "glr.q_w=-1e-6"],
     "glr.q_w must be >= 0", 2),
    ("glr-refine-not-bool", ["simulate", "thesis-ch3-noise-active-yaw", "--set",
                             "glr.refine=1"], "glr.refine must be true or false", 2),
    ("glr-dwell-negative", ["simulate", "thesis-ch3-noise-active-yaw", "--set",
                            "glr.dwell_s=-1"], "glr.dwell_s must be >= 0", 2),
    ("glr-blend-reversed", ["simulate", "thesis-ch3-noise-active-blend", "--set",
                            "glr.blend=[0.005,0.0025]"], "glr.blend must be two numbers", 2),
    ("glr-companion-alone", ["simulate", "thesis-ch3-noise-active-yaw", "--set",
                             "glr.companion_q_w=[1e-3,1e-3,0]"], "go together", 2),
    ("tune-tracking-start-past-horizon", ["tune", N3, "--t-final", "40", "--tracking-start",
                                          "40"], "tracking_start must be in [0, t_final", 2),
    ("confusion-seed-negative", ["confusion", N3, "--runs-per-class", "2", "--seed", "-1"],
     "--seed", 2),
    ("glr-thresholds-seed-negative", ["thresholds", N3, *G, "--runs", "2", "--seed", "-1"],
     "--seed", 2),
    ("glr-thresholds-seed-huge", ["thresholds", N3, *G, "--runs", "2", "--seed",
                                  "9223372036854775808"], "--seed", 2),
    ("glr-thresholds-runs-0", ["thresholds", N3, *G, "--runs", "0"], "--runs", 2),
    ("glr-thresholds-runs-over-int32", ["thresholds", N3, *G, "--runs", "3000000000"],
     "--runs", 2),
    ("glr-thresholds-alpha-2", ["thresholds", N3, *G, "--runs", "2", "--alpha", "2"],
     "--alpha", 2),
    ("glr-thresholds-transient-negative", ["thresholds", N3, *G, "--runs", "2",
                                           "--transient", "-1"], "--transient", 2),
    ("glr-thresholds-chunk-0", ["thresholds", N3, *G, "--runs", "2", "--chunk", "0"],
     "--chunk", 2),
    ("glr-thresholds-plot-format", ["thresholds", N3, *G, "--runs", "2", "--plot",
                                    "{tmp}/h.xyz"], "--plot", 2),
    ("glr-thresholds-out-device", ["thresholds", N3, *G, "--runs", "2", "--out", "/dev/null"],
     "--out", 2),
    ("glr-num-processes-without-distributed", ["thresholds", N3, *G, "--runs", "2",
                                               "--num-processes", "2"], "--distributed", 2),
    ("glr-window-negative", ["thresholds", N3, *G, "--runs", "2", "--glr-window", "-1"],
     "--glr-window", 2),
    ("glr-stride-0", ["thresholds", N3, *G, "--runs", "2", "--glr-stride", "0"],
     "--glr-stride", 2),
    ("glr-confusion-seed-negative", ["confusion", N3, *G, "--runs-per-class", "2", "--seed",
                                     "-1"], "--seed", 2),
    ("glr-confusion-noise-scale-negative", ["confusion", N3, *G, "--runs-per-class", "2",
                                            "--noise-scale", "-1"], "--noise-scale", 2),
    ("glr-confusion-runs-per-class-0", ["confusion", N3, *G, "--runs-per-class", "0"],
     "--runs-per-class", 2),
    ("glr-confusion-thresholds-runs-0", ["confusion", N3, *G, "--runs-per-class", "2",
                                         "--thresholds-runs", "0"], "--thresholds-runs", 2),
    ("glr-confusion-thresholds-missing", ["confusion", N3, *G, "--runs-per-class", "2",
                                          "--thresholds-file", "{tmp}/nothere.json"],
     "--thresholds-file", 2),
    ("glr-roc-needs-runs", ["roc", N3, *G], "--runs-per-class", 2),
    ("glr-roc-runs-per-class-0", ["roc", N3, *G, "--runs-per-class", "0"],
     "--runs-per-class", 2),
    ("glr-roc-noise-scale-negative", ["roc", N3, *G, "--runs-per-class", "2",
                                      "--noise-scale", "-1"], "--noise-scale", 2),
    ("glr-roc-seed-negative", ["roc", N3, *G, "--runs-per-class", "2", "--seed", "-1"],
     "--seed", 2),
    ("glr-roc-dataset", ["roc", N3, *G, "--dataset", "{tmp}/chunk.nc"], "--dataset", 2),
    ("detect-size-has-no-glr", ["detect-size", N3, "--runs-per-point", "2", *G],
     "--detector", 2),
    ("detectability-noise-scale-negative", ["detectability", N3, "--noise-scale", "-1"],
     "--noise-scale", 2),
    ("detectability-t-dec-0", ["detectability", N3, "--t-dec", "0"], "--t-dec", 2),
    ("detectability-onsets-word", ["detectability", N3, "--onsets", "abc"], "--onsets", 2),
    ("detectability-outputs-out-of-range", ["detectability", N3, "--outputs", "9"],
     "outputs", 2),
]


@pytest.mark.parametrize("name, argv, text, code", CLI_CASES_29,
                         ids=[c[0] for c in CLI_CASES_29])
def test_cli_refuses_29(name, argv, text, code, tmp27, tripwire, capsys):
    """As :func:`test_cli_refuses`: the GLR study commands, the detectability bound and the
    rows of docs/errors.md that had no case."""
    rc, out, err = _run_cli([a.replace("{tmp}", str(tmp27)) for a in argv], capsys,
                            refusal=True)
    assert rc == code, (rc, out, err)
    assert "Traceback" not in out + err
    assert text in err, err
    _documented(_cli_key(argv), rc, err, tmp27)


# -- docs/errors.md and the case tables, both ways (issue 29) ---------------------------------

def _cli_key(argv: list[str]) -> str:
    """The case's input cell in docs/errors.md (its folder written DIR)."""
    return errors_doc.cli_input([a.replace("{tmp}", "DIR") for a in argv], deep=DEEP)


def _doc_env(env: dict[str, str]) -> dict[str, str]:
    return {k: v.replace("{tmp}", "DIR") for k, v in env.items()}


def _case_inputs() -> list[str]:
    """Every case's input cell: the command-line, environment and Python tables."""
    return ([_cli_key(c[1]) for c in (*CLI_CASES, *CLI_CASES_27, *CLI_CASES_29)]
            + [errors_doc.cli_input(c[2], _doc_env(c[1])) for c in ENV_CASES]
            + [c[1] for c in (*API_CASES, *API_CASES_27)])


def test_docs_errors_table_is_the_case_table():
    """Every row of docs/errors.md's refusal tables (command line, issue 27, Python API) is a
    case here and every case has its row: a row deleted, a case added without its row or a
    row with no case fails; the messages are compared by each case's test."""
    cases = _case_inputs()
    assert len(cases) == len(set(cases)), [c for c in cases if cases.count(c) > 1]
    rows = set(DOC_ROWS)
    assert sorted(set(cases) - rows) == [], "cases without a row in docs/errors.md"
    assert sorted(rows - set(cases)) == [], "rows of docs/errors.md that no case runs"


def test_docs_errors_parser_sees_a_change(tmp_path):
    """The table reader finds a deleted row and a changed message (the guard can fail)."""
    text = errors_doc.DOC.read_text()
    line = next(ln for ln in text.splitlines() if "--n-thresholds 1`" in ln)
    assert _cli_key(["roc", N3, "--runs-per-class", "2", "--n-thresholds", "1"]) not in \
        errors_doc.rows(text.replace(line + "\n", ""))
    msg = errors_doc.rows(text)["`jaxftc roc thesis-ch3-noise --runs-per-class 2 "
                                "--n-thresholds 1`"][0]
    assert errors_doc.same_message(msg, "jaxftc: error: --n-thresholds must be >= 2, got 1",
                                   "/x")
    assert not errors_doc.same_message(msg, "jaxftc: error: --n-thresholds must be >= 3, got 1",
                                       "/x")
    assert not errors_doc.same_message(msg, "jaxftc: error: --n-thresholds must be >= 2",
                                       "/x")  # the whole message, not a prefix
