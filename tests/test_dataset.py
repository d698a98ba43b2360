"""Results as labelled data: ``BuiltScenario.dataset(result)`` (xarray, CF units) and
``plotting.plot_run(built, result)`` with nothing else passed."""

from __future__ import annotations

import re
import types

import numpy as np
import pytest
from conftest import run_cached

from jaxftc import io, signals

#: the unit symbols jaxftc's datasets may use (UDUNITS names)
SYMBOLS = {"1", "s", "m", "rad", "N", "kg", "deg"}
_TERM = r"(?:[A-Za-z]+|1)(?:\^-?\d+)?"
#: a UDUNITS-like product/quotient of symbols with integer powers: "N m", "m/s", "(N m)^-2"
_UNIT = re.compile(rf"^(?:{_TERM}|\((?:{_TERM})(?:[ /]{_TERM})*\)(?:\^-?\d+)?)"
                   rf"(?:[ /](?:{_TERM}|\((?:{_TERM})(?:[ /]{_TERM})*\)(?:\^-?\d+)?))*$")


def is_unit(u) -> bool:
    """One UDUNITS-like unit of known symbols (no lists like ``"N, N, N m"``, no prose)."""
    return (isinstance(u, str) and bool(_UNIT.match(u))
            and set(re.findall(r"[A-Za-z]+|1", u)) <= SYMBOLS)


def test_the_unit_grammar():
    for good in ("1", "s", "m/s", "N m", "rad/s", "(N m)^-2", "N^-2", "(m/s)^-2"):
        assert is_unit(good), good
    for bad in ("N, N, N m", "mixed", "unit of q", "N or N m", "", "unit^-2 of the size",
                "m, m/s"):
        assert not is_unit(bad), bad


def units_of(ds, name) -> list[str]:
    """The unit of each component of ``name``: its ``units`` or those of ``units_by``."""
    a = ds[name].attrs
    if "units_by" in a:
        assert "units" not in a, name
        return [str(u) for u in ds[a["units_by"]].values]
    return [a["units"]]


def check_units(ds):
    for name in [*ds.data_vars, *ds.coords]:
        if name.endswith("_units"):
            continue
        us = units_of(ds, name)
        assert all(is_unit(u) for u in us), (name, us)


@pytest.fixture(scope="module")
def ch3():
    built, res, _ = run_cached("thesis-ch3")
    return built, res


def test_dataset_shapes_and_names(ch3):
    built, res = ch3
    ds = built.dataset(res)
    t = np.asarray(res.traj["t"])[0, :, 0]
    assert ds["time"].shape == t.shape == (ds.sizes["time"],)
    np.testing.assert_array_equal(ds["time"].values, t)
    assert ds.sizes["realisation"] == 1 and list(ds["realisation"].values) == [0]
    assert tuple(ds["coord"].values) == built.coords == ("x", "y", "psi")
    assert tuple(ds["actuator"].values) == built.channels[:3]
    assert tuple(ds["sensor_fault"].values) == built.channels[3:] == ("fs",)
    assert ds["e"].dims == ("realisation", "time", "coord")
    np.testing.assert_array_equal(ds["e"].values, np.asarray(res.traj["e"]))
    assert ds.attrs["title"] == built.name == "thesis-ch3"
    # one realisation of simulate (traj (T, k)) gives the same dataset
    one = types.SimpleNamespace(traj={k: np.asarray(v)[0] for k, v in res.traj.items()},
                                ok=np.asarray(res.ok)[0])
    d1 = built.dataset(one)
    np.testing.assert_array_equal(d1["fa_hat"].values, ds["fa_hat"].values)
    assert d1["time"].shape == t.shape


def test_dataset_units_one_per_variable(ch3):
    built, res = ch3
    ds = built.dataset(res)
    check_units(ds)
    assert ds["time"].attrs["units"] == "s"
    # the AUV: x, y in m, psi in rad; its forces N, N, N m
    assert units_of(ds, "e") == ["m", "m", "rad"]
    assert units_of(ds, "tau") == ["N", "N", "N m"]
    assert units_of(ds, "fa") == ["N", "N", "N m"]
    assert io.state_units(built.units) == ["m", "m", "rad", "m/s", "m/s", "rad/s"]
    assert ds["e"].attrs["units_by"] == "coord_units"
    # the thesis' Ds = [0 -1 0 0 1 0]' enters a position and a velocity: no one unit
    assert units_of(ds, "fs") == ["1"]
    assert not any("," in str(ds[v].attrs.get("units", "")) for v in [*ds.data_vars,
                                                                        *ds.coords])


def test_uniform_units_stay_on_the_variable():
    import xarray as xr

    ds = xr.Dataset({"e": (("realisation", "time", "coord"), np.zeros((1, 2, 2))),
                     "tau": (("realisation", "time", "input"), np.zeros((1, 2, 2)))},
                    coords={"time": [0.0, 1.0], "coord": ["q1", "q2"], "input": ["t1", "t2"]})
    io.describe(ds, io.TRAJECTORY_ATTRS, {"coord": ["rad", "rad"],
                                          "force": io.force_units(["rad", "rad"])})
    assert ds["e"].attrs["units"] == "rad" and "units_by" not in ds["e"].attrs
    assert ds["tau"].attrs["units"] == "N m"
    assert "coord_units" not in ds.coords


def test_dataset_tables_have_udunits_units():
    """Every fixed unit of the tables the datasets are labelled from parses; placeholders
    are ``{key}`` only."""
    from jaxftc.detectors.store import ATTRS
    from jaxftc.studies.engine import STUDY_ATTRS

    for table in (io.TRAJECTORY_ATTRS, STUDY_ATTRS, ATTRS):
        for name, (_, unit) in table.items():
            assert is_unit(unit) or re.fullmatch(r"\{\w+\}", unit), (name, unit)
    assert signals.SENSOR_UNIT not in {u for _, u in io.TRAJECTORY_ATTRS.values()}


def test_study_units_per_channel_and_class():
    import xarray as xr

    from jaxftc.studies.engine import class_units, describe_study

    built, _, _ = run_cached("thesis-ch3")
    prep = types.SimpleNamespace(
        built=built, channels=("fa1", "fa2", "fa3", "fs1", "fs2"),
        class_channels={"fa1": (0,), "fa2": (1,), "fa3": (2,), "fs": (3, 4)})
    assert class_units(prep) == {"fa1": "N", "fa2": "N", "fa3": "N m", "fs": "1"}
    ds = xr.Dataset({"max_abs": (("realisation", "channel"), np.zeros((3, 5)))},
                    coords={"channel": list(prep.channels),
                            "class": ("realisation", ["fa3", "fs", "none"]),
                            "magnitude": ("realisation", [1.0, 2.0, 0.0])})
    describe_study(ds, prep)
    check_units(ds)
    assert units_of(ds, "max_abs") == ["N", "N", "N m", "m", "m/s"]
    assert units_of(ds, "magnitude") == ["N m", "1", "1"]
    # a chunk whose classes share a unit keeps the same layout (chunks concatenate)
    one = xr.Dataset(coords={"class": ("realisation", ["fa1", "fa2"]),
                             "magnitude": ("realisation", [1.0, 2.0])})
    describe_study(one, prep)
    assert one["magnitude"].attrs["units_by"] == "magnitude_units"
    assert list(one["magnitude_units"].values) == ["N", "N"]


def test_dataset_netcdf_round_trip(ch3, tmp_path):
    import xarray as xr

    built, res = ch3
    ds = built.dataset(res, summary={"scenario": "thesis-ch3"})
    path = io.save_dataset(ds, tmp_path / "run.nc")
    with xr.open_dataset(path, engine="h5netcdf") as back:
        back.load()
    for v in ("e", "tau", "fa", "fs"):
        np.testing.assert_array_equal(back[v].values, ds[v].values)
        assert back[v].attrs == ds[v].attrs
    assert list(back["coord_units"].values) == ["m", "m", "rad"]
    assert list(back["coord"].values) == list(built.coords)
    check_units(back)
    assert back.attrs["Conventions"] == "CF-1.8"


def test_plot_run_needs_only_built_and_result(ch3, tmp_path):
    built, res = ch3
    from jaxftc.plotting import plot_run

    out = plot_run(built, res, tmp_path / "run.png")
    assert out.exists() and out.stat().st_size > 10_000


def test_dataset_refuses_a_result_without_trajectories(ch3):
    built, _ = ch3
    with pytest.raises(ValueError, match="decimate"):
        built.dataset(types.SimpleNamespace(traj={}, ok=np.ones(1, bool)))


def test_study_and_law_units_follow_the_io_unit_rule():
    """One unit rule (io.force_units / io.sensor_rows): the residual channels' units of the
    studies and the laws study's force units follow it for any coordinate unit, not only m
    and rad (a coordinate in deg: its conjugate force N m/(deg))."""
    import dataclasses

    from jaxftc.studies.laws import _units
    from jaxftc.studies.setup import channel_units

    built, _, _ = run_cached("thesis-ch3")
    built = dataclasses.replace(built, units=("m", "deg", "rad"))
    prep = types.SimpleNamespace(built=built, channels=("fa1", "fa2", "fa3", "fs1", "fs2"))
    assert channel_units(prep) == ["N", "N m/(deg)", "N m", "deg", "deg/s"]  # Ds: y2, y5
    assert channel_units(prep)[:3] == io.force_units(built.units)
    assert _units(prep) == {"coord": ["m", "deg", "rad"], "force": ["N", "N m/(deg)", "N m"]}
