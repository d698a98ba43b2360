"""The command line: list, show, design, simulate (short), error messages."""

from __future__ import annotations

import json
import time

from jaxftc.cli import main


def test_list_and_show(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "thesis-ch3 " in out and "thesis-ch3-baseline-4" in out
    assert main(["show", "thesis-ch3-noise", "--set", "gains.rho2=1.5"]) == 0
    out = capsys.readouterr().out
    assert "rho2 = 1.5" in out and "psd = 0.01" in out


def test_design_json_is_fast_and_complete(capsys):
    t0 = time.perf_counter()
    assert main(["design", "thesis-ch3", "--json"]) == 0
    wall = time.perf_counter() - t0
    d = json.loads(capsys.readouterr().out)
    assert wall < 10.0
    assert all(c["ok"] for c in d["checks"].values())
    assert {"S0", "S1", "T3", "L0", "Aq1", "L1", "P02"} <= set(d["matrices"])


def test_simulate_json_short(capsys, tmp_path):
    png = tmp_path / "run.png"
    nc = tmp_path / "run.nc"
    rc = main(["simulate", "thesis-ch3", "--t-final", "9", "--set", "faults=[]", "--json",
               "--plot", str(png), "--out", str(nc)])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    for k in ("runs", "dt", "t_final", "wall_s", "compile_s", "nan_runs", "tracking_rms",
              "control_rms"):
        assert k in s
    assert s["nan_runs"] == 0 and s["t_final"] == 9.0
    assert max(s["tracking_rms"].values()) < 1e-9  # fault-free, exact model
    assert png.stat().st_size > 10_000
    import xarray as xr

    ds = xr.open_dataset(nc, engine="h5netcdf")
    assert ds["e"].dims == ("realisation", "time", "coord")
    assert "thesis-ch3" in ds.attrs["scenario_toml"]


def test_bad_scenario_key_is_a_clear_error(capsys):
    assert main(["simulate", "thesis-ch3", "--set", "sim.dtt=1"]) == 2
    err = capsys.readouterr().err
    assert "unknown key 'dtt' in [sim]" in err
