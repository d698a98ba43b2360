"""Multi-process studies (``--distributed``, ``jax.distributed`` over the loopback address with
CPU collectives): two processes of one device each give the study of one process with two
devices, number for number."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

ARGS = ["thresholds", "thesis-ch3-noise", "--runs", "4", "--set", "sim.t_final=2",
        "--set", "montecarlo.transient=0.5", "--json"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _json(text: str) -> dict:
    # gloo prints its connection line on stdout before the JSON object
    return json.loads(text[text.index("{"):])


def _env(**kw) -> dict:
    return {**os.environ, "JAXFTC_COMPILE_CACHE": "off", **kw}


@pytest.mark.slow  # three processes, each compiling the scheme-1 study: about a minute of CPU; run with -m slow
def test_two_processes_equal_one(tmp_path):
    cmd = [sys.executable, "-m", "jaxftc.cli"]
    port = _free_port()
    env = _env(JAXFTC_CPU_DEVICES="1", JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}")
    procs = [subprocess.Popen([*cmd, *ARGS, "--out", str(tmp_path / f"d{i}.nc"),
                               "--distributed", "--num-processes", "2", "--process-id", str(i)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for i in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-3000:]
    single = subprocess.run([*cmd, *ARGS, "--out", str(tmp_path / "s.nc")], capture_output=True,
                            text=True, env=_env(JAXFTC_CPU_DEVICES="2"), timeout=600)
    assert single.returncode == 0, single.stderr[-3000:]
    ref = _json(single.stdout)
    assert ref["runtime"]["processes"] == 1 and ref["runtime"]["devices"] == 2
    for stdout, _ in outs:
        d = _json(stdout)
        assert d["runtime"]["processes"] == 2 and d["runtime"]["devices"] == 2
        assert d["thresholds"] == ref["thresholds"]
        assert d["runs"] == ref["runs"] == 4
    import xarray as xr

    with xr.open_dataset(tmp_path / "s.nc") as a, xr.open_dataset(tmp_path / "d0.nc") as b:
        np.testing.assert_array_equal(a["max_abs"].values, b["max_abs"].values)
        assert a["max_abs"].shape[0] == 4
