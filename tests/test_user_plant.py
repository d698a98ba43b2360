"""A plant of one's own, named in a scenario (``plant.kind``) or passed in Python: the registry
lookup and its refusals (before any compile of the loop), and every build check computed on
the built object's own plant, model and design (a test per check: each fails when the check
runs on another plant or design than the built one, e.g. the scenario's AUV).

The plant is the example's 3-DOF surface vessel (``examples/vessel/vessel.py``, a closed-form
:class:`~jaxftc.plants.ELPlant`), loaded as a plugin file.
"""

from __future__ import annotations

import dataclasses
import re
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from jaxftc import errors, registry, scenarios
from jaxftc.plants import AUV, ELPlant

ROOT = Path(__file__).resolve().parents[1]
VESSEL_PY = ROOT / "examples" / "vessel" / "vessel.py"
VESSEL_TOML = ROOT / "examples" / "vessel" / "vessel.toml"
#: the example's controller (vessel.toml selects loop.controller = "backstepping")
CONTROLLER_PY = ROOT / "examples" / "vessel" / "vessel_controller.py"


@pytest.fixture(scope="module")
def vessel_mod():
    registry.load_plugin(CONTROLLER_PY)
    return sys.modules[registry.load_plugin(VESSEL_PY)]


@pytest.fixture(scope="module")
def vessel_sc(vessel_mod):
    return scenarios.load(VESSEL_TOML)


def _build(sc, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        b = scenarios.build(sc, **kw)
    return b, [str(w.message) for w in caught
               if not issubclass(w.category, scenarios.FaultOutsideHorizonWarning)]


def _rho2_bound(sc, model, built) -> float:
    from jaxftc.scenarios.loader import rho_bounds

    p = built.params
    return rho_bounds(sc, model, p.traj, p.design, built.spec.t_final)["rho2"]


# -- the registry and its refusals ----------------------------------------------------------


def test_the_vessel_kind_builds_from_the_scenario(vessel_mod, vessel_sc):
    assert registry.PLANTS.origin("vessel") == f"plugin file {VESSEL_PY.resolve()}"
    b, _ = _build(vessel_sc, t_final=1.0)
    assert isinstance(b.params.plant, vessel_mod.Vessel)
    assert b.coords == ("x", "y", "psi") and b.units == ("m", "m", "rad")
    # the [plant] table's values reach the factory
    assert float(b.params.plant.mass_) == 30.0 and float(b.params.plant.k_psi) == 0.3
    b2, _ = _build(scenarios.merge(vessel_sc, {"plant": {"mass": 50.0}}), t_final=1.0)
    assert float(b2.params.plant.mass_) == 50.0


def test_unknown_kind_lists_the_registered_ones_with_origins(vessel_mod, vessel_sc):
    sc = scenarios.merge(vessel_sc, {"plant": {"kind": "boat"}})
    with pytest.raises(errors.UnknownKindError) as e:
        scenarios.build(sc)
    msg = str(e.value)
    assert "plant.kind = 'boat'" in msg
    assert "'auv' (built-in (jaxftc.plants))" in msg
    assert f"'vessel' (plugin file {VESSEL_PY.resolve()})" in msg
    assert "--plugin" in msg


def test_model_kind_for_a_mismatch_study(vessel_mod, vessel_sc):
    sc = scenarios.merge(vessel_sc, {"model": {"mass": 40.0}})
    b, _ = _build(sc, t_final=1.0)
    assert float(b.params.plant.mass_) == 30.0 and float(b.params.model.mass_) == 40.0
    assert float(b.params.model.d_u) == 8.0  # the rest from [plant]
    # a [model] of another kind stands alone: its sizes must agree
    sc = scenarios.merge(vessel_sc, {"model": {"kind": "two_link_arm"}})
    with pytest.raises(errors.ScenarioError, match="model has m = 2 coordinates but the plant "
                                                   "has m = 3"):
        scenarios.build(sc)


def test_unknown_factory_parameter_names_key_and_accepted(vessel_mod, vessel_sc):
    sc = scenarios.merge(vessel_sc, {"plant": {"masss": 31.0}})
    scenarios.loader.validate(sc)  # a user kind's table is not validated without its plugin
    with pytest.raises(errors.ScenarioError) as e:
        scenarios.build(sc)
    msg = str(e.value)
    assert "plant.masss is not a parameter of plant kind 'vessel'" in msg
    assert "'mass'" in msg and "'k_psi'" in msg


def test_plugin_file_that_does_not_import(tmp_path):
    bad = tmp_path / "broken.py"
    bad.write_text("import numpy\n\nx = 1 / 0\n")
    with pytest.raises(errors.PluginError, match=r"failed to import at line 3: "
                                                 r"ZeroDivisionError"):
        registry.load_plugin(bad)


def test_factory_returning_no_plant(tmp_path, vessel_sc):
    f = tmp_path / "notaplant.py"
    f.write_text("from jaxftc.plants import register\n\n"
                 "@register('notaplant')\ndef make(mass=1.0):\n    return {'mass': mass}\n")
    registry.load_plugin(f)
    try:
        sc = scenarios.merge(vessel_sc, {"plant": {"kind": "notaplant", "mass": 2.0}})
        with pytest.raises(errors.PluginError, match="returned a dict, not a "
                                                     "jaxftc.plants.ELPlant"):
            scenarios.build(sc)
    finally:
        registry.PLANTS.unregister("notaplant")


@pytest.mark.parametrize("key, value, words", [
    ("gains.K0", [1.0, 2.0, 3.0], "gains.K0 has shape 3 but the plant is LagrangianPlant "
                                  "(m = 2 coordinates, n = 4 states)"),
    ("design.Ds", [0, 1, 0, 0, -1, 0], "design.Ds has 6 rows but the plant is "
                                       "LagrangianPlant (m = 2"),
    ("noise.psd", [0.1, 0.1, 0.1], "noise.psd has shape 3"),
    ("actuator.tau_max", [1.0, 1.0, 1.0], "actuator.tau_max has shape 3"),
    ("initial.x0", [0.0] * 6, "initial.x0 has shape 6 but the plant is LagrangianPlant"),
    ("trajectory.amp", [1.0, 1.0, 1.0], "trajectory.amp has shape 3"),
])
def test_sizes_against_the_plant_name_key_and_both_sizes(key, value, words):
    sec, k = key.split(".")
    sc = scenarios.merge(scenarios.load("arm-ftc1"), {sec: {k: value}})
    with pytest.raises(errors.ScenarioError, match=re.escape(words)):
        scenarios.build(sc)


def test_fault_channel_beyond_the_plant():
    sc = scenarios.load("arm-ftc1")
    sc["faults"] = [{"kind": "step", "target": "actuator", "channel": 2, "onset": 1.0,
                     "magnitude": 1.0}]
    with pytest.raises(errors.ScenarioError, match=r"faults\[0\]\.channel = 2: the plant is "
                                                   r"LagrangianPlant \(m = 2"):
        scenarios.build(sc)


def test_a_2dof_plant_in_a_3dof_scenario_is_refused_before_any_compile():
    from jaxftc.plants import two_link_arm

    sc = scenarios.load("thesis-ch3")
    with pytest.raises(errors.ScenarioError, match=r"trajectory.offset has shape 3 but the "
                                                   r"plant is LagrangianPlant \(m = 2"):
        scenarios.build(sc, plant=two_link_arm())


# -- every check on the built object's own plant, model and design ------------------------


def test_mass_matrix_check_runs_on_the_given_plant(vessel_mod, vessel_sc):
    bad = vessel_mod.make_vessel(mass=-40.0)  # M_b = diag(-38, -28, 5): not PD
    with pytest.raises(errors.ScenarioError, match="plant: mass matrix at the initial state is "
                                                   "not positive definite"):
        scenarios.build(vessel_sc, plant=bad)
    with pytest.raises(errors.ScenarioError, match="model: mass matrix .* not positive"):
        scenarios.build(vessel_sc, model=bad)  # the plant from the scenario, the model ours
    nan = vessel_mod.make_vessel(Iz=float("nan"))
    with pytest.raises(errors.ScenarioError, match="mass matrix at the initial state q0 = .* "
                                                   "is not finite"):
        scenarios.build(vessel_sc, plant=nan)
    sc = scenarios.merge(vessel_sc, {"plant": {"mass": -40.0}})
    with pytest.raises(errors.ScenarioError, match="not positive definite"):
        scenarios.build(sc)


def test_rho2_bound_warning_names_the_built_plants_bound(vessel_mod, vessel_sc):
    """[3.17] on the vessel: its bound (0.165 for [bounds] fa_max = [3, 3, 0.5]) is above
    rho2 = 0.13, the AUV's (0.097) is not: the warning must come, with the vessel's number."""
    sc = scenarios.merge(vessel_sc, {"gains": {"rho2": 0.13}})
    b, msgs = _build(sc, t_final=1.0)
    need = _rho2_bound(sc, b.params.model, b)
    auv = _rho2_bound(sc, AUV.thesis(), b)
    assert auv < 0.13 < need, (auv, need)
    hit = [m for m in msgs if m.startswith("gains.rho2 = 0.13 is not above")]
    assert hit and f"{need:.4g}" in hit[0], msgs
    # the same through Python: the thesis' scenario dict with the vessel passed in
    th = scenarios.merge(scenarios.load("thesis-ch3"), {
        "design": {"method": "lmi", "Ds": [0, 0, 1, 0, 0, -1], "T3_des": 1.0},
        "gains": {"rho2": 0.13}, "bounds": {"fa_max": [3.0, 3.0, 0.5]}})
    th["faults"] = []
    _, msgs_auv = _build(th, t_final=1.0)
    assert not [m for m in msgs_auv if m.startswith("gains.rho2")], msgs_auv
    bv, msgs_v = _build(th, t_final=1.0, plant=vessel_mod.make_vessel())
    need_v = _rho2_bound(th, bv.params.model, bv)
    assert [m for m in msgs_v if m.startswith("gains.rho2") and f"{need_v:.4g}" in m], msgs_v


def test_rho_bounds_of_a_model_mismatch_use_the_model(vessel_mod, vessel_sc):
    """The observers assume the model: its [3.17] bound, not the plant's."""
    sc = scenarios.merge(vessel_sc, {"gains": {"rho2": 0.13}, "model": {"mass": 300.0,
                                                                        "Iz": 40.0}})
    b, msgs = _build(sc, t_final=1.0)
    assert _rho2_bound(sc, b.params.model, b) < 0.13 < _rho2_bound(sc, b.params.plant, b)
    assert not [m for m in msgs if m.startswith("gains.rho2")], msgs


def test_stiffness_check_runs_on_the_given_design(vessel_mod, vessel_sc):
    """RK4 bound rho1 lambda_max(P02) / delta1 dt < 2.5 with the design passed in (lambda1 =
    0.005: P02 = 100 I, 1 * 100 / 0.02 * 1e-3 = 5), not the scenario's (lambda1 = 0.1: 0.25)."""
    from jaxftc import design as dz

    _, msgs = _build(vessel_sc, t_final=1.0)
    assert not [m for m in msgs if "RK4" in m], msgs
    Ds = np.array([[0.0], [0.0], [1.0], [0.0], [0.0], [-1.0]])
    dres = dz.decouple(np.eye(6), Ds, 3, T3_des=np.eye(3), lambda1=0.005)
    b, msgs = _build(vessel_sc, t_final=1.0, design=dres)
    assert b.design is dres.design
    hit = [m for m in msgs if m.startswith("sensor observer rho1 lambda_max(P02) / delta1")]
    assert hit and "is 5 > 2.5" in hit[0], msgs


def test_a_design_with_another_Ds_is_refused(vessel_mod, vessel_sc):
    """The faults and residual channels are mapped through the scenario's design.Ds: a design
    for other directions is refused at build, and when swapped into a built scenario's
    params, by every consumer that builds from it (prepare, make_problem)."""
    from jaxftc import design as dz
    from jaxftc.studies import prepare
    from jaxftc.tuning import make_problem

    other = dz.decouple(np.eye(6), np.array([[0.0], [-1.0], [0.0], [0.0], [1.0], [0.0]]), 3,
                        T3_des=np.eye(3))
    with pytest.raises(errors.ScenarioError, match=r"the design's Ds = .* is not the "
                                                   r"scenario's design.Ds"):
        scenarios.build(vessel_sc, design=other)
    b, _ = _build(vessel_sc, t_final=2.0)
    swapped = b.replace(params=dataclasses.replace(b.params, design=other.design))
    for consume in (lambda: prepare(swapped), lambda: make_problem(swapped, params=("K0",))):
        with pytest.raises(errors.ScenarioError, match="is not the scenario's design.Ds"):
            consume()


def test_consumers_take_the_built_object_and_keep_its_plant(vessel_mod, vessel_sc):
    """prepare, make_problem (its [3.17] bound), recertify (its bound), the GLR setup and the
    detectability setup run on the built scenario's plant, not the scenario dict's."""
    from jaxftc import detectability
    from jaxftc.detectors import study as glr
    from jaxftc.studies import prepare, thesis_plant
    from jaxftc.tuning import make_problem, recertify

    th = scenarios.merge(scenarios.load("thesis-ch3-noise"), {
        "design": {"method": "lmi", "Ds": [0, 0, 1, 0, 0, -1], "T3_des": 1.0},
        "bounds": {"fs_max": 0.2, "fa_max": [3.0, 3.0, 0.5], "dc_max": 0.0}})
    th["faults"] = [{"kind": "step", "target": "actuator", "channel": 0, "onset": 1.0,
                     "magnitude": 1.0}]
    b, _ = _build(th, t_final=4.0, plant=vessel_mod.make_vessel())
    need = _rho2_bound(th, b.params.model, b)
    prep = prepare(b)
    assert isinstance(prep.built.params.model, vessel_mod.Vessel)
    assert prep.spec.t_final == 4.0 and not thesis_plant(prep)
    prob = make_problem(b, params=("rho2",))
    assert isinstance(prob.built.params.model, vessel_mod.Vessel)
    assert prob.pz.rho2_lo == pytest.approx(need, rel=1e-12)
    assert prob.bounds["rho2"] > _rho2_bound(th, AUV.thesis(), b)
    rc = recertify(b, {"rho2": 0.13}, ("rho2",), raise_on_failure=False)
    assert rc["checks"]["rho2_bound"]["bound"] == pytest.approx(need, rel=1e-12)
    assert not rc["checks"]["rho2_bound"]["ok"]
    su = glr.setup(b, 30.0)  # the detector's window is 20 s
    assert isinstance(su.prep.built.params.model, vessel_mod.Vessel)
    ds = detectability.setup(b)
    assert isinstance(ds.prep.built.params.plant, vessel_mod.Vessel)


def test_reaching_condition_bound_on_the_built_model(vessel_mod, vessel_sc):
    """(4.6): make_problem's rho_c bound of an FTC2 scenario is the built model's (a heavier
    vessel passed in Python), not the scenario table's vessel's nor the AUV's."""
    from jaxftc.scenarios.loader import rho_c_bound
    from jaxftc.tuning import make_problem

    sc = scenarios.merge(vessel_sc, {"loop": {"controller": "ftc2",
                                              "actuator_observer": "none"}})
    sc.pop("controller")  # the example's backstepping parameters: FTC2 declares none
    heavy = vessel_mod.make_vessel(mass=60.0, Iz=8.0)
    b, _ = _build(sc, t_final=4.0, plant=heavy)
    prob = make_problem(b, params=("rho_c",))
    p = b.params
    bound = lambda model: max(rho_c_bound(sc, model, p.traj, p.design, tf)  # noqa: E731
                              for tf in (60.0, 4.0))
    want = bound(heavy)
    assert prob.bounds["rho_c"] == pytest.approx(want, rel=1e-12)
    for other in (vessel_mod.make_vessel(), AUV.thesis()):
        assert abs(bound(other) - want) > 1e-3 * want


def test_plant_kind_of_another_kind_replaces_the_extended_table(vessel_mod, tmp_path):
    """A scenario extending the thesis' with plant.kind = "vessel" does not inherit the AUV's
    coriolis_m22 (another factory's parameter)."""
    f = tmp_path / "v.toml"
    f.write_text('extends = "thesis-ch3"\n[plant]\nkind = "vessel"\nmass = 35.0\n'
                 '[design]\nmethod = "lmi"\nDs = [0, 0, 1, 0, 0, -1]\nT3_des = 1.0\n')
    sc = scenarios.load(f)
    assert sc["plant"] == {"kind": "vessel", "mass": 35.0}
    b, _ = _build(sc, t_final=1.0)
    assert isinstance(b.params.plant, ELPlant) and float(b.params.plant.mass_) == 35.0


# -- the command line: --plugin before and after the subcommand, JAXFTC_PLUGINS, light show ---


def test_plugin_option_before_and_after_the_subcommand(tmp_path, capsys):
    from jaxftc.cli import main

    files = []
    for name in ("kind_a", "kind_b"):
        f = tmp_path / f"{name}.py"
        f.write_text("from jaxftc.plants import register, two_link_arm\n\n"
                     f"@register({name!r})\ndef make():\n    return two_link_arm()\n")
        files.append(str(f))
    try:
        assert main(["--plugin", files[0], "list", "--plants", "--plugin", files[1]]) == 0
        out = capsys.readouterr().out
        assert f"kind_a                       plugin file {Path(files[0]).resolve()}" in out
        assert f"kind_b                       plugin file {Path(files[1]).resolve()}" in out
    finally:
        for name in ("kind_a", "kind_b"):
            registry.PLANTS.unregister(name)


def test_show_of_a_user_kind_stays_light_and_the_env_variable_loads_plugins():
    import os
    import subprocess

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    code = ("import sys\nfrom jaxftc.cli import main\n"
            f"assert main(['show', {str(VESSEL_TOML)!r}]) == 0\n"
            "assert 'jax' not in sys.modules, 'show imported JAX'\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    assert 'kind = "vessel"' in p.stdout and "mass = 30.0" in p.stdout
    p = subprocess.run([sys.executable, "-m", "jaxftc.cli", "list", "--plants"],
                       capture_output=True, text=True, timeout=120,
                       env={**env, "JAXFTC_PLUGINS": str(VESSEL_PY)})
    assert p.returncode == 0, p.stderr
    assert f"vessel                       plugin file {VESSEL_PY.resolve()}" in p.stdout


def test_missing_plugin_file_exits_2(tmp_path, capsys):
    from jaxftc.cli import main

    assert main(["--plugin", str(tmp_path / "nothere.py"), "list"]) == 2
    err = capsys.readouterr().err
    assert f"jaxftc: error: --plugin {tmp_path / 'nothere.py'}: no such file" in err
