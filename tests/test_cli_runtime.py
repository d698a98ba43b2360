"""The command line's runtime settings and exit statuses, each in a fresh process of the
console entry point: ``--cpu-devices`` (before or after the subcommand), the persistent
compilation cache (a second process loads its programs: hits, no misses), ``--no-compile-cache``
and exit status 130 on Ctrl-C (SIGINT) with the finished chunks kept for the resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

SIM = ["simulate", "thesis-ch3", "--t-final", "0.2", "--json"]


def _cli(args: list[str], xdg: Path, timeout: float = 300) -> dict:
    env = {**os.environ, "XDG_CACHE_HOME": str(xdg)}
    for k in ("JAXFTC_CPU_DEVICES", "JAX_NUM_CPU_DEVICES", "JAXFTC_COMPILE_CACHE",
              "JAX_COMPILATION_CACHE_DIR"):
        env.pop(k, None)
    p = subprocess.run([sys.executable, "-m", "jaxftc.cli", *args], capture_output=True,
                       text=True, env=env, timeout=timeout)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


@pytest.mark.slow  # three processes compiling or loading the closed loop: ~1 min on 2 cores
def test_cpu_devices_and_the_compile_cache(tmp_path):
    """A fresh cache folder: the first process compiles (misses, no hits) and writes its
    programs under XDG_CACHE_HOME/jaxftc/xla; a second identical process loads them (hits, no
    misses) and gives the same numbers; --no-compile-cache reads and writes nothing. The host
    devices follow --cpu-devices wherever it stands."""
    a = _cli(["--cpu-devices", "3", *SIM], tmp_path)
    cache = str(tmp_path / "jaxftc" / "xla")
    ra = a["runtime"]
    assert ra["devices"] == 3 and ra["compile_cache"]["dir"] == cache
    assert ra["compile_cache"]["misses"] >= 1 and ra["compile_cache"]["hits"] == 0, ra
    written = sorted(p.name for p in Path(cache).iterdir())
    assert written
    b = _cli([*SIM[:1], "--cpu-devices", "3", *SIM[1:]], tmp_path)  # the same programs
    rb = b["runtime"]
    assert rb["devices"] == 3 and rb["compile_cache"]["hits"] >= 1, rb
    assert rb["compile_cache"]["misses"] == 0, rb
    for k in ("tracking_rms", "control_rms", "pre_fault_max"):
        assert b[k] == a[k], k
    assert a["control_rms"]["tau1"] > 1.0
    c = _cli([*SIM, "--no-compile-cache", "--cpu-devices", "1"], tmp_path)
    rc = c["runtime"]["compile_cache"]
    assert c["runtime"]["devices"] == 1 and rc["dir"] is None and rc["hits"] == rc["misses"] == 0, rc
    assert sorted(p.name for p in Path(cache).iterdir()) == written


def _default_sigint() -> None:
    """In a child, before it runs: SIGINT at its default. A pytest started in the background
    of a non-interactive shell has it ignored, a child inherits that, and Python then installs
    no KeyboardInterrupt handler (and jaxftc's start-up handler does not go in)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow  # a process compiling a study, then its resume: ~45 s on 2 loaded cores
def test_ctrl_c_exits_130_and_keeps_the_chunks(tmp_path):
    """SIGINT once the first chunk of a chunked study is on disk: exit status 130, the message
    says the chunks are kept, and the same command resumes from them."""
    from test_resume import N3, SHORT

    out = tmp_path / "thr.nc"
    # 30 chunks of 2 short runs: a chunk takes milliseconds, so the study must have many for
    # the interrupt to land before the last one (4 chunks finished first on a quiet machine)
    n_chunks = 30
    argv = ["thresholds", N3, "--runs", str(2 * n_chunks), *SHORT, "--out", str(out)]
    chunks = Path(f"{out}.chunks")
    proc = subprocess.Popen([sys.executable, "-m", "jaxftc.cli", *argv], cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)
    deadline = time.monotonic() + 300
    try:
        while not list(chunks.glob("chunk_*.nc")):
            if proc.poll() is not None:
                pytest.fail(f"the run ended before its first chunk: {proc.stderr.read()}")
            if time.monotonic() > deadline:
                pytest.fail("no chunk within 300 s")
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        err = proc.communicate(timeout=300)[1]
    finally:
        proc.kill()
        proc.wait()
    done = len(list(chunks.glob("chunk_*.nc")))
    if done == n_chunks and proc.returncode == 0:
        pytest.fail("the study finished before the interrupt reached it")
    assert proc.returncode == 130, err
    assert "jaxftc: interrupted; finished chunks" in err and "resumes" in err
    assert 1 <= done < n_chunks and not out.exists()
    from jaxftc.cli import main

    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path)
        import contextlib
        import io

        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert main(argv) == 0
    assert f"resumed: loaded {done} of {n_chunks} chunks" in buf.getvalue()
    assert out.exists()


@pytest.mark.parametrize(("argv0", "orig", "expected"), [
    ("/usr/bin/jaxftc", ["/usr/bin/python", "/usr/bin/jaxftc", "list"], True),
    ("-m", ["python", "-m", "jaxftc", "list"], True),
    ("-m", ["python", "-X", "dev", "-m", "jaxftc.cli", "list"], True),
    ("-m", ["python", "-m", "pytest", "-q"], False),
    ("script.py", ["python", "script.py", "-m", "jaxftc.cli.x"], False),
    ("script.py", ["python", "script.py", "-m", "jaxftc"], False),
    ("-c", ["python", "-c", "pass", "-m", "jaxftc"], False),
])
def test_the_command_is_recognised_however_it_is_started(argv0, orig, expected):
    """The start-up Ctrl-C handler goes in for every way of starting the command (``python -m
    jaxftc`` too) and for nothing else."""
    from jaxftc.cli._startup import is_command

    assert is_command(argv0, orig) is expected


def test_ctrl_c_while_python_m_jaxftc_starts_exits_130(tmp_path):
    """SIGINT while ``python -m jaxftc`` is still importing: status 130, one line, no
    traceback (the handler is in before JAX is imported)."""
    code = ("import os, signal, sys; sys.argv = ['-m']; sys.orig_argv = ['python', '-m', "
            "'jaxftc']; import jaxftc.cli._startup as s; assert s.COMMAND; "
            "os.kill(os.getpid(), signal.SIGINT); import time; time.sleep(5)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=60, preexec_fn=_default_sigint)
    assert p.returncode == 130, p.stderr
    assert p.stderr == "jaxftc: interrupted\n"
