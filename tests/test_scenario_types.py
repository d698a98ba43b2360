"""The one-home pieces of the scenario side (issue 14): the typed built scenario and its
residual layout, the one fault-spec reader, the one signal table, the one ``jsonable`` (its
inf/NaN handling) and the decision window shared by the studies and the tuning losses.

Nothing here compiles a closed loop: builds are of short horizons and only their arrays and
static structure are read.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from jaxftc import fault_specs, io, scenarios, signals
from jaxftc.scenarios import Residuals


@pytest.fixture(scope="module")
def ch3():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scenarios.build(scenarios.load("thesis-ch3", sets=("sim.t_final=1.0",)),
                               decimate=0)


def test_built_is_the_typed_scenario(ch3):
    assert isinstance(ch3, scenarios.BuiltScenario)
    assert not hasattr(scenarios, "Built")  # one name, one home
    assert (ch3.m, ch3.p, ch3.n) == (3, 1, 6)
    assert ch3.channels == ("fa1", "fa2", "fa3", "fs")
    assert ch3.section("gains")["rho2"] == ch3.scenario["gains"]["rho2"]
    # a section the scenario does not set comes with its defaults
    assert ch3.section("actuator")["tau_max"] == math.inf
    with pytest.raises(dataclasses_error()):
        ch3.channels = ()


def dataclasses_error():
    import dataclasses

    return dataclasses.FrozenInstanceError


def test_residual_layout_of_one_ds_column(ch3):
    """One Ds column reaching two outputs: two sensor residual channels of class fs, each
    the residual rfs times |Ds[row]| (the AUV's Ds = [0, -1, 0, 0, 1, 0])."""
    r = ch3.residuals
    Ds = np.asarray(ch3.design.Ds)[:, 0]
    rows = np.flatnonzero(Ds)
    assert r.channels == ("fa1", "fa2", "fa3", "fs1", "fs2")
    assert r.classes == ("fa1", "fa2", "fa3", "fs", "none")
    assert r.class_channels["fs"] == (3, 4)
    np.testing.assert_array_equal(r.elem, [0, 1, 2, 3, 3])
    np.testing.assert_array_equal(r.scale, np.r_[np.ones(3), np.abs(Ds[rows])])
    assert r.exceed == ("rfa",) + ("rfs",) * rows.size


def test_residual_layout_of_several_columns():
    Ds = np.zeros((4, 2))
    Ds[1, 0], Ds[3, 1] = 2.0, -3.0
    r = Residuals.of_design(2, Ds)
    assert r.channels == ("fa1", "fa2", "fs1", "fs2")
    assert r.class_channels == {"fa1": (0,), "fa2": (1,), "fs1": (2,), "fs2": (3,)}
    np.testing.assert_array_equal(r.elem, [0, 1, 2, 3])
    np.testing.assert_array_equal(r.scale, np.ones(4))
    assert r.exceed == ("rfa", "rfs")


def test_prepared_of_a_built_scenario(ch3):
    """``Prepared.of`` is the one constructor: the built scenario's own layout, or one
    channel per fault channel (the layout a detector of the fault channels takes)."""
    from jaxftc import studies as mc

    p = mc.Prepared.of(ch3)
    assert p.built is ch3 and p.params is ch3.params and p.spec is ch3.spec
    assert p.channels == ch3.residuals.channels and p.classes == ch3.residuals.classes
    q = mc.Prepared.of(ch3, Residuals.per_fault_channel(ch3.channels))
    assert q.channels == ch3.channels and q.classes == (*ch3.channels, "none")
    np.testing.assert_array_equal(q.scale, np.ones(4))
    # the class faults of that layout: one template per class, on its own channel
    f = mc.class_faults(q)
    assert f.onset.shape == (5,)
    np.testing.assert_array_equal(np.asarray(f.act_dir)[:3], np.eye(3))


def test_fault_spec_reader_defaults_and_channels():
    f = fault_specs.parse({"kind": "ramp_hold", "target": "sensor", "channel": 1,
                           "onset": 40, "magnitude": -3, "duration": 10}, m=3)
    assert f.channel == 4 and f.end == 50.0 and f.holds and f.magnitude == -3.0
    g = fault_specs.parse({"kind": "intermittent", "target": "sensor",
                           "direction": [0, 1, 0, 0, 0, 0]}, m=3)
    assert g.channel is None and not g.holds and g.onset == 0.0 and g.duty == 0.5
    assert fault_specs.late([{"onset": 5.0}, {"onset": 1.0}, {}], 5.0) == [(0, 5.0)]


def test_channel_faults_read_through_the_one_reader():
    from jaxftc.metrics import channel_faults, fault_channel

    specs = [{"kind": "step", "channel": 2, "onset": 30, "magnitude": -2},
             {"kind": "step", "channel": 2, "onset": 10, "magnitude": 1},
             {"kind": "ramp_hold", "target": "sensor", "onset": 20, "magnitude": 3,
              "duration": 10}]
    cf = channel_faults(specs, 3, 1)
    np.testing.assert_array_equal(cf.onset, [np.inf, np.inf, 10.0, 20.0])
    np.testing.assert_array_equal(cf.end, [-np.inf, -np.inf, 30.0, 30.0])
    np.testing.assert_array_equal(cf.magnitude, [0, 0, 2.0, 3.0])
    assert [fault_channel(f, 3) for f in specs] == [2, 2, 3]


def test_one_signal_table():
    """The closed loop's signal list, the simulation's signal lengths and the datasets'
    labels are read from the one table."""
    from onehome import definitions

    from jaxftc.closedloop import SIGNALS

    # the closed loop's list is computed from the table (not a literal of its own) ...
    assert definitions("SIGNALS") == ["closedloop.py"] and definitions("TABLE") == [
        "signals.py"]
    src = (Path(signals.__file__).parent / "closedloop.py").read_text()
    assert "SIGNALS = signals.descriptions()" in src
    # ... and holds the signals the simulation records, each described
    assert {"x", "x_hat", "tau", "fa_hat", "fs_hat", "rfa", "e"} <= set(SIGNALS)
    assert all(isinstance(v, str) and v for v in SIGNALS.values())
    sz = signals.sizes(3, 6, 1)
    assert sz["x"] == sz["x_hat"] == 6 and sz["fs_hat"] == 1 and sz["tau"] == 3
    assert set(signals.dims()) <= set(io.TRAJECTORY_ATTRS)
    assert io.TRAJECTORY_ATTRS["rfa"] == ("filtered actuator residual", "{force}")


def test_signal_sizes_match_the_simulation(ch3):
    from jaxftc.simulate.driver import _signal_shapes

    assert _signal_shapes(ch3.params) == signals.sizes(ch3.m, ch3.n, ch3.p)


@pytest.mark.parametrize("nonfinite,inf,ninf", [("text", "inf", "-inf"), ("null", None, None)])
def test_jsonable_inf_and_nan(nonfinite, inf, ninf):
    x = {"a": np.array([1.0, np.inf, -np.inf, np.nan]), 2: (np.float32(0.5), np.int64(3)),
         "z": np.complex128(1 + 2j), "r": complex(4, 0), "b": np.bool_(True)}
    out = io.jsonable(x, nonfinite=nonfinite)
    assert out == {"a": [1.0, inf, ninf, None], "2": [0.5, 3], "z": [1.0, 2.0], "r": 4.0,
                   "b": True}
    json.dumps(out, allow_nan=False)  # strict JSON
    with pytest.raises(ValueError, match="nonfinite"):
        io.jsonable(1.0, nonfinite="drop")


def test_design_report_json_writes_null_for_inf():
    from jaxftc.design.core import jsonable

    assert jsonable([math.inf, math.nan, 1.5]) == [None, None, 1.5]


def test_one_decision_window():
    """The thesis' protocol: decide over [onset + 5, onset + 15) s and set thresholds after a
    10 s transient (the thesis' Monte Carlo protocol, Table 3.1); each number has one
    definition in the package (jaxftc/protocol.py), the studies' defaults and the tuning
    window refer to it (a second literal copy anywhere fails, as does a moved value)."""
    from onehome import definitions

    from jaxftc import studies as mc
    from jaxftc import tuning

    assert tuple(mc.DEFAULTS["window"]) == (5.0, 15.0) == tuning.ISOLATION_WINDOW
    assert mc.DEFAULTS["transient"] == 10.0
    assert definitions("DECISION_WINDOW") == ["protocol.py"]
    assert definitions("TRANSIENT", literal=True) == ["protocol.py"]  # cli's is the Arg
    assert definitions("ISOLATION_WINDOW") == []  # an alias of DECISION_WINDOW


@pytest.mark.parametrize("v,ok", [(0, True), (7, True), (-1, False), (1.5, False),
                                  (True, False)])
def test_seed_check(v, ok):
    from jaxftc import inputs

    if ok:
        assert inputs.seed(v, "--seed") == v
    else:
        with pytest.raises((TypeError, ValueError), match="--seed"):
            inputs.seed(v, "--seed")


def test_figures_prints_the_late_fault_warning_once(monkeypatch, tmp_path, capsys):
    """`jaxftc figures` builds several scenarios with the same faults: a short horizon's
    warning is printed once, not once per build (the chapter is replaced by two builds)."""
    from jaxftc import figures
    from jaxftc.cli import main

    def chapter(out, t_final, progress=False):
        for _ in range(2):
            scenarios.build(scenarios.load("thesis-ch3"), decimate=0, t_final=t_final)
        return {"summary_text": "", "files": []}

    monkeypatch.setattr(figures, "chapter3", chapter)
    assert main(["figures", "ch3", "--t-final", "1", "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert err.count("start at or after t_final = 1 s") == 1, err
