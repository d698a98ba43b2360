"""A SIGKILL in the middle of each chunked study (thresholds, confusion, sweep) loses only the
chunk in flight: the same command resumes, says so ("resumed: loaded k of n chunks") and ends
with exactly the uninterrupted result (issue 16).

Each study is tiny (3 s horizon, chunks of 2 realisations, 3-5 chunks): the killed run is a
subprocess of the console entry point; the resumed and the uninterrupted runs are in-process
and share one compiled program."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from jaxftc.cli import main

N3 = "thesis-ch3-noise"
SHORT = ["--set", "sim.t_final=3.0", "--set", "montecarlo.transient=1.0", "--set",
         "montecarlo.onset=[1.0, 1.5]", "--set", "montecarlo.horizon=1.5", "--set",
         "montecarlo.window=[0.2, 1.0]", "--chunk", "2"]
VARS = ("max_abs", "mean_abs", "first_exceed", "window_max_abs", "window_mean_abs", "ok")


def _kill_mid(argv: list[str], chunks: Path, total: int, cwd: Path) -> int:
    """Start ``jaxftc ARGV``, SIGKILL it once the first chunk is on disk; returns how many
    chunks were finished then."""
    proc = subprocess.Popen([sys.executable, "-m", "jaxftc.cli", *argv], cwd=cwd,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "JAX_PLATFORMS": "cpu"})
    deadline = time.monotonic() + 300
    try:
        while not list(chunks.glob("chunk_*.nc")):
            if proc.poll() is not None:
                pytest.fail(f"the run ended before its first chunk: {proc.stderr.read()}")
            if time.monotonic() > deadline:
                pytest.fail("no chunk within 300 s")
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    done = len(list(chunks.glob("chunk_*.nc")))
    assert 1 <= done < total, f"killed after {done} of {total} chunks: not mid-study"
    return done


def _same(a: Path, b: Path) -> None:
    with xr.open_dataset(a, engine="h5netcdf") as x, xr.open_dataset(b, engine="h5netcdf") as y:
        for v in VARS:
            np.testing.assert_array_equal(np.asarray(x[v]), np.asarray(y[v]), err_msg=v)
        for c in ("realisation", "class", "onset", "seed"):
            np.testing.assert_array_equal(np.asarray(x[c]), np.asarray(y[c]), err_msg=c)
        assert x.attrs["fingerprint"] == y.attrs["fingerprint"]


def _json(capsys) -> dict:
    return json.loads(capsys.readouterr().out)


def test_thresholds_sigkill_resumes(tmp_path, capsys):
    argv = ["thresholds", N3, "--runs", "6", *SHORT]
    out = tmp_path / "thr.nc"
    done = _kill_mid([*argv, "--out", str(out)], Path(f"{out}.chunks"), 3, tmp_path)
    assert main([*argv, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"resumed: loaded {done} of 3 chunks" in text
    assert main([*argv, "--out", str(tmp_path / "ref.nc"), "--json"]) == 0
    ref = _json(capsys)
    assert ref["chunks_loaded"] == 0
    _same(out, tmp_path / "ref.nc")
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        thr = dict(zip(ds["channel"].values.tolist(), ds["threshold"].values.tolist(),
                       strict=True))
    assert thr == pytest.approx(ref["thresholds"], rel=0, abs=0)


def test_confusion_sigkill_resumes(tmp_path, capsys):
    argv = ["confusion", N3, "--runs-per-class", "2", "--thresholds-runs", "2", *SHORT]
    out = tmp_path / "conf.nc"
    done = _kill_mid([*argv, "--out", str(out)], Path(f"{out}.chunks"), 5, tmp_path)
    assert main([*argv, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"resumed: loaded {done} of 5 chunks" in text
    assert "resumed (threshold study): loaded 1 of 1 chunks" in text
    assert main([*argv, "--out", str(tmp_path / "ref.nc"), "--json"]) == 0
    ref = _json(capsys)
    _same(out, tmp_path / "ref.nc")
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        assert json.loads(ds.attrs["summary_json"])["matrix"] == ref["matrix"]
        np.testing.assert_array_equal(ds["decided"].values, xr.open_dataset(
            tmp_path / "ref.nc", engine="h5netcdf")["decided"].values)


def test_sweep_sigkill_resumes(tmp_path, capsys):
    sets = ["sim.t_final=3.0", "montecarlo.transient=1.0"]
    (tmp_path / "sweep.toml").write_text(
        f'study = "thresholds"\nscenario = "{N3}"\nruns = 6\nchunk = 2\n'
        f"sets = {json.dumps(sets)}\n")
    out = tmp_path / "sw.nc"
    argv = ["sweep", str(tmp_path / "sweep.toml")]
    done = _kill_mid([*argv, "--out", str(out)], Path(f"{out}.chunks"), 3, tmp_path)
    assert main([*argv, "--out", str(out)]) == 0
    assert f"resumed: loaded {done} of 3 chunks" in capsys.readouterr().out
    assert main([*argv, "--out", str(tmp_path / "ref.nc"), "--json"]) == 0
    ref = _json(capsys)
    _same(out, tmp_path / "ref.nc")
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        assert json.loads(ds.attrs["summary_json"])["thresholds"] == \
            ref["points"][0]["thresholds"]


@pytest.mark.slow  # a killed process compiling the study, then two in-process runs: ~40 s
def test_roc_sigkill_resumes(tmp_path, capsys):
    """`jaxftc roc` (10 runs in 5 chunks): killed, resumed, the same per-run data and AUCs."""
    argv = ["roc", N3, "--runs-per-class", "2", *SHORT]
    out = tmp_path / "roc.nc"
    done = _kill_mid([*argv, "--out", str(out)], Path(f"{out}.chunks"), 5, tmp_path)
    assert main([*argv, "--out", str(out), "--json"]) == 0
    got = _json(capsys)
    assert got["chunks_loaded"] == done
    assert main([*argv, "--out", str(tmp_path / "ref.nc"), "--json"]) == 0
    ref = _json(capsys)
    assert ref["chunks_loaded"] == 0
    _same(out, tmp_path / "ref.nc")
    auc = {c: v["auc"] for c, v in got["roc"].items()}
    assert auc == {c: v["auc"] for c, v in ref["roc"].items()} and len(auc) >= 4
    assert all(0.0 <= a <= 1.0 for a in auc.values())


@pytest.mark.slow  # as the roc resume: ~25 s
def test_detect_size_sigkill_resumes(tmp_path, capsys):
    """`jaxftc detect-size` (4 classes x 2 sizes x 1 run in 4 chunks, thresholds from 2 runs):
    killed, resumed, the same P_D table."""
    argv = ["detect-size", N3, "--runs-per-point", "1", "--factors", "0.1,10",
            "--thresholds-runs", "2", *SHORT]
    out = tmp_path / "ds.nc"
    done = _kill_mid([*argv, "--out", str(out)], Path(f"{out}.chunks"), 4, tmp_path)
    assert main([*argv, "--out", str(out), "--json"]) == 0
    got = _json(capsys)
    assert got["chunks_loaded"] == done
    assert main([*argv, "--out", str(tmp_path / "ref.nc"), "--json"]) == 0
    ref = _json(capsys)
    assert ref["chunks_loaded"] == 0
    _same(out, tmp_path / "ref.nc")
    pd = lambda s: {c: [p["pd"] for p in v["points"]] for c, v in s["classes"].items()}  # noqa: E731
    assert pd(got) == pd(ref) and got["factors"] == [0.1, 10.0] and got["runs"] == 8
    assert got["thresholds"] == ref["thresholds"]
