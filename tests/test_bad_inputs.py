"""Bad inputs are refused early and clearly (issue 16): a table of CLI arguments and Python API
calls, each refused with a non-zero exit (CLI) or the documented exception (API), a message
that names the offending key or argument, no traceback, nothing simulated before the error
(the batch runners are replaced by a tripwire) and under 2 s each. A few run end to end in a
subprocess to show the console entry point prints no traceback either."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxftc import scenarios
from jaxftc import studies as mc
from jaxftc.cli import main
from jaxftc.scenarios import ScenarioError
from jaxftc.simulate import Trajectories, monte_carlo, realisation_keys, run_batch, simulate_jit

N3 = "thesis-ch3-noise"
FAULT_NAN = ('faults=[{kind="step", target="actuator", channel=0, onset=1.0, '
             'magnitude=nan}]')
FAULT_INF = FAULT_NAN.replace("nan", "inf")
FAULT_NEG_ONSET = FAULT_NAN.replace("magnitude=nan", "magnitude=1.0").replace("1.0,", "-1.0,",
                                                                              1)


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
    ("study-given-a-name", lambda sc, tmp: mc.thresholds(N3, 4), TypeError, "scenarios.load"),
    ("thresholds-runs-0", lambda sc, tmp: mc.thresholds(sc, 0), ValueError, "runs"),
    ("thresholds-runs-float", lambda sc, tmp: mc.thresholds(sc, 2.5), TypeError, "runs"),
    ("thresholds-alpha-2", lambda sc, tmp: mc.thresholds(sc, 2, alpha=2.0), ValueError,
     "alpha"),
    ("thresholds-out-unwritable", lambda sc, tmp: mc.thresholds(sc, 2, out="/proc/x.nc"),
     ValueError, "out"),
    ("confusion-runs-0", lambda sc, tmp: mc.confusion(sc, 0), ValueError, "runs_per_class"),
    ("confusion-thr-list", lambda sc, tmp: mc.confusion(sc, 1, thr=[1.0, 2.0]), TypeError,
     "thr"),
    ("confusion-window-reversed", lambda sc, tmp: mc.confusion(sc, 1, window=(5.0, 1.0)),
     ValueError, "montecarlo.window"),
    ("roc-runs-0", lambda sc, tmp: mc.roc(sc, 0), ValueError, "runs_per_class"),
    ("detect-size-runs-0", lambda sc, tmp: mc.detection_vs_size(sc, 0), ValueError,
     "runs_per_point"),
    ("precision-runs-0", lambda sc, tmp: mc.precision(sc, 0), ValueError, "runs"),
    ("load-sets-as-string", lambda sc, tmp: scenarios.load("thesis-ch3", sets="gains.rho2=1"),
     TypeError, "sets"),
    ("load-overlays-as-string",
     lambda sc, tmp: scenarios.load("thesis-ch3", overlays="tuned.toml"), TypeError,
     "overlays"),
    ("load-word-for-number",
     lambda sc, tmp: scenarios.load("thesis-ch3", sets=("gains.rho2=abc",)), ScenarioError,
     "gains.rho2"),
    ("build-dt-longer-than-horizon",
     lambda sc, tmp: scenarios.build(scenarios.merge(sc, {"sim": {"dt": 200.0}})),
     ScenarioError, "n_steps"),
    ("build-t-final-shorter-than-dt",
     lambda sc, tmp: scenarios.build(sc, t_final=1e-5), ScenarioError, "n_steps"),
]


@pytest.fixture(scope="module")
def tmp(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    _files(d)
    return d


@pytest.fixture
def tripwire(monkeypatch):
    """Fail the test if anything is simulated: the batch runners raise."""
    from jaxftc import simulate

    def boom(*a, **k):
        raise AssertionError("simulated before refusing the input")

    from jaxftc.simulate import batch
    from jaxftc.studies import engine

    monkeypatch.setattr(simulate, "run_batch", boom)
    monkeypatch.setattr(batch, "run_batch", boom)
    monkeypatch.setattr(mc, "run_chunk", boom)
    monkeypatch.setattr(engine, "run_chunk", boom)


def _run_cli(argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse usage errors
        rc = e.code
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_table_has_enough_cases():
    assert len(CLI_CASES) + len(API_CASES) >= 50
    assert len({c[0] for c in CLI_CASES}) == len(CLI_CASES)


@pytest.mark.parametrize("name, argv, text, code", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_cli_refuses(name, argv, text, code, tmp, tripwire, capsys):
    argv = [a.replace("{tmp}", str(tmp)) for a in argv]
    rc, out, err = _run_cli(argv, capsys)  # the tripwire: refused before anything is simulated
    assert rc == code, (rc, out, err)
    assert "Traceback" not in out + err
    assert text in err, err
    assert "error" in err


@pytest.mark.parametrize("name, call, exc, text", API_CASES, ids=[c[0] for c in API_CASES])
def test_api_refuses(name, call, exc, text, tmp, tripwire):
    sc = scenarios.load(N3)
    with pytest.raises(exc) as info:  # the tripwire: refused before anything is simulated
        call(sc, tmp)
    assert text in str(info.value)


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
