"""Compiled programs are shared, never built twice: run_batch's programs do not depend on the
horizon when no trajectory is recorded; the compile cache is thread-safe (a key being compiled
by another thread is waited for); a study's background precompile hands its programs over."""

from __future__ import annotations

import threading
import time

import jax
import numpy as np
import pytest
from conftest import short_scenario

from jaxftc import metrics, scenarios
from jaxftc.simulate import COMPILED, monte_carlo, realisation_keys
from jaxftc.simulate.batch import program_spec, run_batch
from jaxftc.simulate.compiled import CompileCache


def test_cache_compiles_a_key_once_across_threads():
    cache, calls, out = CompileCache(4), [], {}
    gate = threading.Event()

    def compile_slowly():
        calls.append(1)
        gate.wait(5)
        return "programs"

    def ask(name):
        out[name] = cache.get("k", compile_slowly)

    first = threading.Thread(target=ask, args=("first",))
    first.start()
    while not calls:  # the first thread owns the compile
        time.sleep(0.01)
    second = threading.Thread(target=ask, args=("second",))
    second.start()
    time.sleep(0.2)
    gate.set()
    first.join(5)
    second.join(5)
    assert len(calls) == 1
    assert out["first"][0] == out["second"][0] == "programs"
    assert out["second"][1] >= 0.15  # it waited for the other thread's compile
    assert cache.get("k", compile_slowly) == ("programs", 0.0)


def test_cache_waiter_compiles_itself_when_the_owner_fails():
    cache, started = CompileCache(4), threading.Event()

    def fail():
        started.set()
        time.sleep(0.2)
        raise RuntimeError("boom")

    errors = []

    def owner():
        try:
            cache.get("k", fail)
        except RuntimeError as e:
            errors.append(e)

    t = threading.Thread(target=owner)
    t.start()
    started.wait(5)
    programs, _ = cache.get("k", lambda: "mine")
    t.join(5)
    assert programs == "mine" and len(errors) == 1


def test_cache_is_bounded_first_in_first_out():
    cache = CompileCache(2)
    for k in "abc":
        cache.get(k, lambda k=k: k.upper())
    assert len(cache) == 2 and "a" not in cache and "c" in cache


@pytest.fixture(scope="module")
def reduced():
    """thesis-ch3-noise with the PD law and no observers (a program that compiles fast),
    0.4 s, reductions only (the studies' kind of run)."""
    sc = scenarios.merge(short_scenario("thesis-ch3-noise", t_final=0.4),
                         {"loop": {"controller": "pd", "observers": False,
                                   "actuator_observer": "none"}})
    return scenarios.build(sc, reduce=metrics.REDUCE, exceed=metrics.EXCEED, decimate=0)


def test_one_program_for_every_horizon(reduced):
    """Two horizons of the same batch: the second finds the first's programs, and each agrees
    with the one-call monte_carlo (a different program: equal up to FMA contraction; bit for
    bit against the old run_batch is benchmarks/identical_results.py's check)."""
    import dataclasses

    keys = realisation_keys(jax.random.key(5), np.arange(2))
    red = metrics.reductions_for(reduced.fault_specs, reduced.m,
                                 reduced.params.design.Ds.shape[-1], reduced.spec.t_final)
    short = dataclasses.replace(reduced.spec, n_steps=reduced.spec.n_steps // 2)
    assert program_spec(short) == program_spec(reduced.spec)
    n0 = len(COMPILED)
    a, ta = run_batch(reduced.params, keys, reduced.spec, red, chunks=2)
    b, tb = run_batch(reduced.params, keys, short, red)
    assert len(COMPILED) <= n0 + 1 and tb["compile_s"] == 0.0
    for res, spec in ((a, reduced.spec), (b, short)):
        ref = monte_carlo(reduced.params, keys, spec, red)
        for x, y in zip(jax.tree_util.tree_leaves((res.final, res.max_abs, res.sumsq,
                                                   res.first_exceed, res.ok)),
                        jax.tree_util.tree_leaves((ref.final, ref.max_abs, ref.sumsq,
                                                   ref.first_exceed, ref.ok)), strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12, atol=1e-14)
    assert not np.array_equal(np.asarray(a.sumsq), np.asarray(b.sumsq))  # two real horizons


def test_recorded_runs_keep_their_horizon_in_the_program(reduced):
    import dataclasses

    rec = dataclasses.replace(reduced.spec, record=("x",), decimate=10)
    assert program_spec(rec) is rec


def test_precompile_hands_its_programs_to_the_study():
    """engine.precompile compiles a study's chunk in a thread; the study then compiles
    nothing itself (the programs, hence the numbers, are those the thread compiled)."""
    from jaxftc.studies import engine
    from jaxftc.studies.setup import Protocol, class_faults, prepare

    sc = short_scenario("thesis-ch3-noise", t_final=0.3)
    prep = prepare(sc, t_final=0.3)
    proto = Protocol(classes=prep.classes, templates=class_faults(prep, {}), onset=(0.1, 0.2),
                     window=(0.05, 0.1), levels=np.ones(len(prep.channels)), noise_scale=1.0)
    COMPILED.clear()
    thread = engine.precompile(prep, proto, 4, seed=3, chunk=4, defer=False)
    thread.join(600)
    assert thread.error is None
    assert len(COMPILED) == 1
    ds, timing = engine.run_study(prep, proto, 4, seed=3, chunk=4)
    assert timing["compile_s"] == 0.0 and len(COMPILED) == 1
    assert np.all(ds["ok"].values) and np.all(np.isfinite(ds["max_abs"].values))

    # deferred (the default): the thread waits for the next chunk of this process to lower
    # its own programs (another batch size here), then compiles the 4-run chunk's
    COMPILED.clear()
    thread = engine.precompile(prep, proto, 4, seed=3, chunk=4)
    assert thread.ident is None  # not started
    engine.run_study(prep, proto, 2, seed=3, chunk=2)
    thread.join(600)
    assert thread.ident is not None and thread.error is None and len(COMPILED) == 2
    ds2, timing = engine.run_study(prep, proto, 4, seed=3, chunk=4)
    assert timing["compile_s"] == 0.0
    np.testing.assert_array_equal(ds2["max_abs"].values, ds["max_abs"].values)


def test_float32_loop_runs_in_several_chunks():
    """A closed loop cast to float32 keeps its carry's types from chunk to chunk (the
    initial carry is in the loop's precision, not weakly typed float64) and agrees with the
    one-call batch."""
    from jaxftc.studies.setup import cast_prepared, prepare

    prep = cast_prepared(prepare(short_scenario("thesis-ch3-noise", t_final=0.5), t_final=0.5))
    import dataclasses

    spec = dataclasses.replace(prep.spec, reduce=(), exceed=())
    keys = realisation_keys(jax.random.key(1), np.arange(2))
    res, _ = run_batch(prep.params, keys, spec, chunks=5)
    ref = monte_carlo(prep.params, keys, spec)
    for x, y in zip(jax.tree_util.tree_leaves(res.final), jax.tree_util.tree_leaves(ref.final),
                    strict=True):
        assert x.dtype == y.dtype
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)


def _programs(fn):
    """``(fn(), names)``: the programs XLA compiled (or loaded from the persistent cache)
    while ``fn`` ran."""
    import logging

    names = []

    class Seen(logging.Handler):
        def emit(self, record):
            msg = record.getMessage()
            if msg.startswith("Finished XLA compilation of "):
                names.append(msg[len("Finished XLA compilation of "):].rsplit(" in ", 1)[0])

    log, seen = logging.getLogger("jax"), Seen()
    log.addHandler(seen)
    try:
        with jax.log_compiles(True):
            out = fn()
    finally:
        log.removeHandler(seen)
    return out, names


def test_study_inputs_compile_one_program():
    """A study chunk's inputs (keys, onsets, faults, windows, levels) cost one program per
    batch size, counted in the chunk's compile time, not one per operation."""
    from jaxftc.studies.setup import Protocol, class_faults, prepare, realisation_inputs

    prep = prepare(short_scenario("thesis-ch3-noise", t_final=0.3), t_final=0.3)
    proto = Protocol(classes=prep.classes, templates=class_faults(prep, {}), onset=(0.1, 0.2),
                     window=(0.05, 0.1), levels=np.ones(len(prep.channels)), noise_scale=1.0,
                     factors=(0.5, 2.0))
    base, idx = jax.random.key(11), np.arange(100, 137)  # a batch size no other test uses
    t1, t2 = {}, {}
    first, names = _programs(lambda: realisation_inputs(prep, proto, base, idx, t1))
    assert names == ["jit(_keys_and_onsets)"] and t1["compile_s"] > 0
    again, names = _programs(lambda: realisation_inputs(prep, proto, base, idx, t2))
    assert names == [] and t2["compile_s"] == 0.0
    keys, f, red, onset, code = first
    assert keys.shape == (37,) and f.magnitude.shape[0] == 37 and red.windows.shape == (37, 2, 2)
    assert np.all((onset >= 0.1) & (onset < 0.2))
    np.testing.assert_array_equal(red.windows[:, 0, 0], onset + 0.05)
    np.testing.assert_array_equal(jax.random.key_data(keys), jax.random.key_data(again[0]))
    # the keys are those of realisation_keys: fold_in of the base key by the index
    np.testing.assert_array_equal(jax.random.key_data(keys),
                                  jax.random.key_data(realisation_keys(base, idx)))


@pytest.mark.skipif(jax.device_count() < 2, reason="needs several devices")
def test_sharded_inputs_are_cut_on_the_host():
    """Placing a batch on the devices compiles nothing (no resharding program per shape) and
    moves no bit: NumPy leaves, JAX leaves, key arrays, padded to a multiple of the devices."""
    from jaxftc import sharding

    sh = sharding.batch_sharding()
    n = sharding.padded_size(7, sh)
    x = np.linspace(0.0, 1.0, 7 * 3).reshape(7, 3)
    keys = realisation_keys(jax.random.key(2), np.arange(7))
    leaves = [x, jax.numpy.asarray(x) * 1.0, keys]
    out, names = _programs(lambda: sharding.put_batched(leaves, [0, 0, 0], n, sh))
    assert names == []
    for y in out:
        assert y.sharding == sh and y.shape[0] == n
    np.testing.assert_array_equal(np.asarray(out[0])[:7], x)
    np.testing.assert_array_equal(np.asarray(out[1])[7:], np.repeat(x[-1:], n - 7, axis=0))
    np.testing.assert_array_equal(jax.random.key_data(out[2])[:7], jax.random.key_data(keys))


def test_prepare_watches_the_residual_elements():
    """prepare builds once and watches one element per residual channel, those of the
    scenario's design (Residuals.exceed)."""
    from jaxftc.studies.setup import prepare

    sc = short_scenario("thesis-ch3-noise", t_final=0.3)
    prep = prepare(sc, t_final=0.3)
    b = scenarios.build({**sc, "faults": []}, decimate=0, t_final=0.3)
    assert prep.spec.exceed == tuple(b.residuals.exceed) and prep.spec.reduce == ("rfa", "rfs")
    assert prep.spec.n_steps == b.spec.n_steps


def test_host_values_become_leaves_without_a_program():
    """host_leaf gives jnp.asarray's array (dtype, weak type, device, values) and compiles
    nothing, where jnp.asarray of a host value compiles one program per shape and dtype; the
    fault table, the reference and the noise scaling of a scenario build use it."""
    from jaxftc._pytree import host_leaf
    from jaxftc.faults import build_faults
    from jaxftc.studies.setup import scaled_params
    from jaxftc.trajectory import trajectory

    # shapes no other test uses, so that a program jnp.asarray compiled would show here
    cases = [(0.25, None), (np.float64(0.5), None), (np.arange(77.0).reshape(7, 11), None),
             ([1, 2, 3, 4, 5, 6, 7, 8, 9], None), ([[1, 2]] * 9, float), (3, None),
             (np.zeros((0, 13)), None), (np.ones(17, dtype=np.float32), None)]
    for x, dt in cases:
        got, names = _programs(lambda x=x, dt=dt: host_leaf(x, dt))
        assert names == [], (x, names)
        ref = jax.numpy.asarray(x, dt)
        assert (got.dtype, got.weak_type, got.shape, got.sharding, got.committed) == (
            ref.dtype, ref.weak_type, ref.shape, ref.sharding, ref.committed), x
        np.testing.assert_array_equal(np.asarray(got), np.asarray(ref))

    specs = [{"kind": "step", "target": "actuator", "channel": i % 2, "onset": 1.0 + i,
              "magnitude": 0.5 * i} for i in range(19)]
    f, names = _programs(lambda: build_faults(specs, m=2, Ds=np.eye(5)[:, :3]))
    assert names == [] and f.act_dir.shape == (19, 2) and f.sens_dir.shape == (19, 5)
    np.testing.assert_array_equal(np.asarray(f.magnitude), 0.5 * np.arange(19))
    tr, names = _programs(lambda: trajectory(offset=1.0, amp=[1, 2, 3, 4, 5, 6, 7], m=7))
    assert names == [] and tr.amp.shape == (7,)

    b = scenarios.build(scenarios.load("thesis-ch3-noise", sets=("sim.t_final=1.0",)))
    p = b.params
    scaled, names = _programs(lambda: scaled_params(p, 1.7))
    assert names == []
    # the same IEEE products as JAX's: sigma * s, dc0 * s, (q_w * s) * s
    for got, ref in ((scaled.noise.sigma, p.noise.sigma * 1.7),
                     (scaled.current.dc0, p.current.dc0 * 1.7),
                     (scaled.current.q_w, p.current.q_w * 1.7 * 1.7)):
        assert got.dtype == ref.dtype and got.weak_type == ref.weak_type
        np.testing.assert_array_equal(np.asarray(got), np.asarray(ref))
