"""Nothing lost, nothing mixed (issue 27): a second process on a study's ``--out`` is refused
naming the holder's pid and a killed holder does not block; a chunk copied over another or
truncated is recomputed, not used; entries of the compile caches that are swapped between two
keys or truncated are misses and replaced. Every outcome is compared with an uninterrupted
run. One small study (8 realisations of 2 s in chunks of 2) serves all the chunk tests."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxftc import runtime, scenarios
from jaxftc import studies as mc
from jaxftc.cli import main
from jaxftc.errors import ChunkRecomputedWarning, ResumeMismatchError, StudyLockedError
from jaxftc.simulate import stored
from jaxftc.studies import durable

N3 = "thesis-ch3-noise"
SETS = ("sim.t_final=2",)
KW = {"chunk": 2, "transient": 1.0}
VARS = ("max_abs", "mean_abs", "window_max_abs", "count", "ok")


@pytest.fixture(scope="module")
def sc():
    return scenarios.load(N3, sets=SETS)


@pytest.fixture(scope="module")
def reference(sc, tmp_path_factory):
    """The uninterrupted study, its --out and its chunk files (copied by each test)."""
    d = tmp_path_factory.mktemp("ref")
    s = mc.thresholds(sc, 8, out=d / "thr.nc", **KW)
    return s, d / "thr.nc"


def _copy(ref_out, tmp_path):
    out = tmp_path / "thr.nc"
    shutil.copytree(str(ref_out) + ".chunks", str(out) + ".chunks")
    return out


def _same(ds, ref_ds):
    np.testing.assert_array_equal(ds["realisation"].values, np.arange(8))
    for k in VARS:
        np.testing.assert_array_equal(np.asarray(ds[k].values), np.asarray(ref_ds[k].values))


def test_swapped_and_truncated_chunks_are_recomputed(sc, reference, tmp_path):
    s_ref, ref_out = reference
    out = _copy(ref_out, tmp_path)
    chunks = out.with_name(out.name + ".chunks")
    shutil.copy(chunks / "chunk_000001.nc", chunks / "chunk_000002.nc")  # a copy of chunk 1
    data = (chunks / "chunk_000003.nc").read_bytes()
    (chunks / "chunk_000003.nc").write_bytes(data[: len(data) // 3])      # a truncated one
    with pytest.warns(ChunkRecomputedWarning) as rec:
        s = mc.thresholds(sc, 8, out=out, **KW)
    msgs = [str(w.message) for w in rec if issubclass(w.category, ChunkRecomputedWarning)]
    assert any(m.startswith("recomputed chunk 2:") and "holds chunk 1" in m for m in msgs), msgs
    assert any(m.startswith("recomputed chunk 3:") and "cannot be read" in m for m in msgs), msgs
    assert s["chunks_loaded"] == 2 and s["chunks_done"] == 2
    _same(s["dataset"], s_ref["dataset"])
    assert s["thresholds"] == s_ref["thresholds"]
    # the recomputed chunks were replaced: a third run loads all four, silently
    with warnings.catch_warnings():
        warnings.simplefilter("error", ChunkRecomputedWarning)
        assert mc.thresholds(sc, 8, out=out, **KW)["chunks_loaded"] == 4


def test_altered_chunk_content_is_recomputed(sc, reference, tmp_path):
    import xarray as xr

    s_ref, ref_out = reference
    out = _copy(ref_out, tmp_path)
    path = out.with_name(out.name + ".chunks") / "chunk_000000.nc"
    with xr.open_dataset(path, engine="h5netcdf") as f:
        ds = f.load()
    ds["max_abs"] = ds["max_abs"] * 2.0  # attributes (fingerprint, range) kept
    ds.to_netcdf(path, engine="h5netcdf")
    with pytest.warns(ChunkRecomputedWarning, match="recomputed chunk 0: .*checksum"):
        s = mc.thresholds(sc, 8, out=out, **KW)
    _same(s["dataset"], s_ref["dataset"])


def test_resume_with_other_arguments_names_them(sc, reference, tmp_path):
    """--t-final and --set sim.t_final fingerprint the same; --seed, --transient and the
    device count are named when they differ."""
    s_ref, ref_out = reference
    out = _copy(ref_out, tmp_path)
    # the horizon given as t_final= instead of in the scenario: the same chunks
    s = mc.thresholds(scenarios.load(N3), 8, out=out, t_final=2.0, **KW)
    assert s["chunks_loaded"] == 4
    with pytest.raises(ResumeMismatchError, match=r"--seed \(0 vs 3\)"):
        mc.thresholds(sc, 8, out=out, seed=3, **KW)
    with pytest.raises(ResumeMismatchError, match="--transient"):
        mc.thresholds(sc, 8, out=out, chunk=2, transient=0.5)
    if jax.device_count() > 1:
        with pytest.raises(ResumeMismatchError, match="the device count"):
            mc.thresholds(sc, 8, out=out, shard=False, **KW)


HOLDER = textwrap.dedent("""
    import sys, time
    from jaxftc.studies import durable
    durable.lock(sys.argv[1])
    print("locked", flush=True)
    time.sleep(120)
""")


def test_second_process_on_one_out_is_refused_and_a_killed_one_does_not_block(
        sc, reference, tmp_path, monkeypatch, capsys):
    s_ref, ref_out = reference
    out = _copy(ref_out, tmp_path)
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(out)], stdout=subprocess.PIPE,
                              text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})
    try:
        assert holder.stdout.readline().strip() == "locked"
        from jaxftc.studies import engine

        def boom(*a, **k):
            raise AssertionError("simulated before refusing the second process")

        with monkeypatch.context() as m:
            m.setattr(engine, "run_chunk", boom)
            rc = main(["thresholds", N3, "--runs", "8", "--chunk", "2", "--transient", "1",
                       "--set", SETS[0], "--out", str(out)])
        err = capsys.readouterr().err
        assert rc == 2 and "Traceback" not in err
        assert f"--out {out} is in use by another jaxftc study (pid {holder.pid}" in err, err
        with pytest.raises(StudyLockedError):
            mc.thresholds(sc, 8, out=out, **KW)
    finally:
        holder.send_signal(signal.SIGKILL)  # a killed holder: the kernel drops its lock
        holder.wait()
    s = mc.thresholds(sc, 8, out=out, **KW)  # not blocked by the stale lock file
    assert durable.lock_path(out).exists()
    _same(s["dataset"], s_ref["dataset"])


TAKER = textwrap.dedent("""
    import sys
    from jaxftc.studies import durable
    durable.lock(sys.argv[1])
    print("locked", flush=True)
""")


def test_an_exception_between_the_chunks_and_the_result_releases_the_lock(
        sc, reference, tmp_path, monkeypatch):
    """The lock spans run_study .. finish as one ``with`` block: a study that fails after its
    chunks (here in its summary) leaves no hold, so another process starts on that --out."""
    s_ref, ref_out = reference
    out = _copy(ref_out, tmp_path)
    import importlib

    thr_mod = importlib.import_module("jaxftc.studies.thresholds")  # the module, not the fn

    def boom(*a, **k):
        raise RuntimeError("simulated failure between run_study and finish")

    with monkeypatch.context() as m:
        m.setattr(thr_mod, "summarize_thresholds", boom)
        with pytest.raises(RuntimeError, match="simulated failure"):
            mc.thresholds(sc, 8, out=out, **KW)
    assert str(durable.lock_path(out).resolve()) not in durable._HELD
    taker = subprocess.run([sys.executable, "-c", TAKER, str(out)], capture_output=True,
                           text=True, env={**os.environ, "PYTHONPATH": os.getcwd()},
                           timeout=120)
    assert taker.returncode == 0 and taker.stdout.strip() == "locked", taker.stderr
    s = mc.thresholds(sc, 8, out=out, **KW)  # and this process runs it again
    assert s["chunks_loaded"] == 4 and s["chunks_done"] == 0
    _same(s["dataset"], s_ref["dataset"])


# -- the compile caches -----------------------------------------------------------------------


@pytest.fixture
def store(tmp_path, monkeypatch):
    monkeypatch.setitem(runtime.SETTINGS, "compile_cache", str(tmp_path))
    monkeypatch.setattr(stored, "STATS", {"loaded": 0, "traced": 0, "stored": 0})
    return tmp_path / "jaxftc-trace"


def _two(x, y):
    return {"a": x * 2.0 + y}


def _three(x, y):
    return {"a": x * 3.0 - y}


def _lower(fn, x, y, static):
    out_tree = jax.tree_util.tree_structure(jax.eval_shape(fn, x, y))
    return stored.lower("prog", fn, (x, y), static, out_tree)


def test_swapped_and_truncated_trace_entries_are_misses_and_replaced(store):
    """Two stored programs of the same input shapes swapped on disk: each is traced afresh
    (not run as the other: before the seal, the swap gave the other program's numbers)."""
    x, y = jnp.linspace(0.0, 1.0, 5), jnp.float64(0.25)
    _lower(_two, x, y, "two")
    p2 = set(store.glob("*.jaxexport"))
    _lower(_three, x, y, "three")
    (p3,) = set(store.glob("*.jaxexport")) - p2
    (p2,) = p2
    a, b = p2.read_bytes(), p3.read_bytes()
    p2.write_bytes(b)
    p3.write_bytes(a)
    with pytest.warns(UserWarning, match="damaged or foreign entry"):
        runtime._WARNED.discard("trace")
        got2 = _lower(_two, x, y, "two").compile()(x, y)
    got3 = _lower(_three, x, y, "three").compile()(x, y)
    np.testing.assert_array_equal(np.asarray(got2["a"]), np.asarray(x * 2.0 + y))
    np.testing.assert_array_equal(np.asarray(got3["a"]), np.asarray(x * 3.0 - y))
    assert stored.STATS["traced"] == 4 and stored.STATS["loaded"] == 0
    p2.write_bytes(p2.read_bytes()[:50])  # truncated
    got2 = _lower(_two, x, y, "two").compile()(x, y)
    np.testing.assert_array_equal(np.asarray(got2["a"]), np.asarray(x * 2.0 + y))
    _lower(_two, x, y, "two")
    _lower(_three, x, y, "three")
    assert stored.STATS["loaded"] == 2  # both replaced, and read back


def test_swapped_and_truncated_xla_cache_entries_are_misses_and_replaced(tmp_path):
    """JAX's compilation cache as jaxftc writes it (:func:`runtime.verify_compile_cache`):
    entries swapped between two keys or truncated read as misses, are removed, and the next
    put replaces them; JAX's own unsealed entries in the folder are left alone."""
    from jax._src import lru_cache

    runtime.verify_compile_cache()
    cache = lru_cache.LRUCache(str(tmp_path), max_size=-1)
    cache.put("k1", b"executable one")
    cache.put("k2", b"executable two")
    f1, f2 = (tmp_path / f"{k}{runtime.SEALED_SUFFIX}" for k in ("k1", "k2"))
    a, b = f1.read_bytes(), f2.read_bytes()
    f1.write_bytes(b)
    f2.write_bytes(a[:-5])
    (tmp_path / "k3-cache").write_bytes(b"JAX's own entry")
    runtime._WARNED.discard("xla")
    with pytest.warns(UserWarning, match="compile cache: a damaged or foreign entry"):
        assert cache.get("k1") is None
    assert cache.get("k2") is None and not f1.exists() and not f2.exists()
    cache.put("k1", b"executable one")
    cache.put("k2", b"executable two")
    assert cache.get("k1") == b"executable one" and cache.get("k2") == b"executable two"
    assert (tmp_path / "k3-cache").read_bytes() == b"JAX's own entry"


def test_swapped_design_entries_are_misses(tmp_path, monkeypatch):
    from jaxftc.design import stored as dstored

    monkeypatch.setitem(runtime.SETTINGS, "compile_cache", str(tmp_path))
    calls = []

    @dstored.stored
    def solve(x: float):
        calls.append(x)
        return np.array([x, 2 * x])

    np.testing.assert_array_equal(solve(1.0), [1.0, 2.0])
    np.testing.assert_array_equal(solve(5.0), [5.0, 10.0])
    f1, f5 = sorted((tmp_path / "jaxftc-design").glob("solve-*.json"),
                    key=lambda p: p.stat().st_mtime_ns)
    a, b = f1.read_text(), f5.read_text()
    f1.write_text(b)
    f5.write_text(a)
    runtime._WARNED.discard("design")
    with pytest.warns(UserWarning, match="damaged or foreign entry"):
        np.testing.assert_array_equal(solve(1.0), [1.0, 2.0])
    np.testing.assert_array_equal(solve(5.0), [5.0, 10.0])
    assert calls == [1.0, 5.0, 1.0, 5.0]
    np.testing.assert_array_equal(solve(1.0), [1.0, 2.0])
    assert len(calls) == 4  # replaced, and read back
