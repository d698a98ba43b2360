"""The example of ``examples/vessel`` (a plant of one's own: a plugin file and a scenario file)
through the command line at small size: ``design``, ``simulate``, ``thresholds``, ``confusion
--detector glr``, ``tune`` and ``detectability``, each with ``--plugin
examples/vessel/vessel.py``.

The scenario runs the example's own controller (``loop.controller = "backstepping"``, from
``--plugin examples/vessel/vessel_controller.py``), not one of the built-ins.

One real process (``python -m jaxftc.cli --plugin ... design``: the option parsed from a
shell's argv, the plugin imported there); the others through :func:`jaxftc.cli.main` in this
process with the same arguments, run once per module (the compiled programs and the design
are shared between them). A refused command fails the module at once with its message.

Sizes: dt = 4 ms, horizons of 3-8 s (the GLR study's 23 s: its detector window is 20 s),
1-4 runs; a few tens of CPU seconds in all.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxftc.cli import main

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = str(ROOT / "examples" / "vessel" / "vessel.py")
CONTROLLER = str(ROOT / "examples" / "vessel" / "vessel_controller.py")
TOML = str(ROOT / "examples" / "vessel" / "vessel.toml")
#: the small size: a coarser step (RK4 bounds still hold: 0.5 / 1e-3 * 4e-3 = 2 < 2.5)
SMALL = ("--set", "sim.dt=0.004")

COMMANDS = {
    "simulate": ["simulate", TOML, *SMALL, "--t-final", "3", "--json"],
    "thresholds": ["thresholds", TOML, *SMALL, "--runs", "4", "--t-final", "8",
                   "--transient", "4", "--json"],
    "confusion_glr": ["confusion", TOML, *SMALL, "--detector", "glr", "--runs-per-class", "1",
                      "--thresholds-runs", "2", "--set", "montecarlo.onset=[21.0,21.0]",
                      "--set", "montecarlo.window=[1.0,2.0]", "--json"],
    "tune": ["tune", TOML, *SMALL, "--params", "controller.lam,controller.kd", "--steps", "1",
             "--batch", "1",
             "--heldout", "1", "--t-final", "4", "--compress-faults", "--json"],
    "detectability": ["detectability", TOML, "--onsets", "2", "--json"],
}


def _main(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["--plugin", PLUGIN, "--plugin", CONTROLLER, *argv])
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def results() -> dict:
    got = {}
    for name, argv in COMMANDS.items():
        rc, out, err = _main(argv)
        if rc not in (0, 3):  # 3: tune's gains refused (a result, not an error)
            pytest.fail(f"jaxftc {' '.join(argv)} exited {rc}: {err.strip()}")
        got[name] = (rc, json.loads(out), err)
    return got


def test_design_from_the_shell():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-m", "jaxftc.cli", "design", TOML, "--json",
                        "--plugin", PLUGIN, "--plugin", CONTROLLER], capture_output=True, text=True, env=env,
                       timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert all(c["ok"] for c in d["checks"].values())
    np.testing.assert_allclose(np.asarray(d["matrices"]["T3"]), np.eye(3), atol=1e-9)
    # without the plugin the kind is unknown, and the message says how to add it
    p = subprocess.run([sys.executable, "-m", "jaxftc.cli", "design", TOML], env=env,
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 2
    assert "plant.kind = 'vessel': no such plant kind" in p.stderr and "--plugin" in p.stderr


def test_list_plants_names_the_plugin(capsys):
    assert main(["list", "--plants", "--plugin", PLUGIN]) == 0
    out = capsys.readouterr().out
    assert f"plugin file {Path(PLUGIN).resolve()}" in out and "built-in (jaxftc.plants)" in out


def test_simulate(results):
    rc, s, _ = results["simulate"]
    assert rc == 0 and s["nan_runs"] == 0 and s["scenario"] == "vessel"
    assert s["controller"] == "backstepping"  # the plugin's law, not a built-in
    assert list(s["tracking_rms"]) == ["x", "y", "psi"]  # the plant's coordinate names
    assert max(s["tracking_rms"].values()) < 0.1


def test_thresholds(results):
    rc, s, _ = results["thresholds"]
    assert rc == 0 and s["scenario"] == "vessel" and s["thesis"] is None
    assert s["channels"] == ["fa1", "fa2", "fa3", "fs1", "fs2"]
    # units from the plant: forces on x, y (m), a moment on psi (rad); compass, gyro
    assert s["units"] == {"fa1": "N", "fa2": "N", "fa3": "N m", "fs1": "rad", "fs2": "rad/s"}
    assert all(0 < v < np.inf for v in s["thresholds"].values())


def test_confusion_glr(results):
    rc, s, _ = results["confusion_glr"]
    assert rc == 0 and s["detector"] == "glr" and s["scenario"] == "vessel"
    assert s["classes"] == ["fa1", "fa2", "fa3", "fs", "none"]


def test_tune(results):
    rc, s, _ = results["tune"]
    assert rc in (0, 3)
    rec = s["recertify"]
    # the example's own controller's declared parameters are what was tuned, and they moved
    assert set(s["params"]) == {"controller.lam", "controller.kd"}
    assert s["params_after"] != s["params_before"]
    # re-certified on the vessel: its [3.17] bound, not the AUV's (0.097 for this fa_max)
    assert rec["checks"]["rho2_bound"]["bound"] == pytest.approx(0.1646, abs=5e-4)


def test_detectability(results):
    rc, s, _ = results["detectability"]
    assert rc == 0 and s["scenario"] == "vessel"
    assert set(s["classes"]) == {"fa1", "fa2", "fa3", "fs"}
    assert all(v["d_prime"] > 0 for v in s["classes"].values())
