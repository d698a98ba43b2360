"""The traced-program store (jaxftc.simulate.stored): a program exported once is loaded, not
traced, by a later lowering with the same key; its results are the same bit for bit; a
damaged file is replaced; anything that changes the program changes the key; with the
compilation cache off nothing is written."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import short_scenario

from jaxftc import runtime, scenarios
from jaxftc.simulate import batch, realisation_keys, stored
from jaxftc.simulate.compiled import CompileCache


@pytest.fixture
def store(tmp_path, monkeypatch):
    monkeypatch.setitem(runtime.SETTINGS, "compile_cache", str(tmp_path))
    monkeypatch.setattr(stored, "STATS", {"loaded": 0, "traced": 0, "stored": 0})
    return tmp_path / "jaxftc-trace"


def _toy(x, y):
    return {"a": x * 2.0 + y, "b": jnp.sin(x) * y}


def _lower(x, y, static="toy v1", donate=()):
    out_tree = jax.tree_util.tree_structure(jax.eval_shape(_toy, x, y))
    return stored.lower("toy", _toy, (x, y), static, out_tree, donate=donate)


def test_second_lowering_loads_the_stored_program(store):
    x, y = jnp.linspace(0.0, 1.0, 7), jnp.float64(0.5)
    want = _toy(x, y)
    got1 = _lower(x, y).compile()(x, y)
    assert stored.STATS == {"loaded": 0, "traced": 1, "stored": 1}
    assert len(list(store.glob("*.jaxexport"))) == 1
    got2 = _lower(x, y).compile()(x, y)
    assert stored.STATS["loaded"] == 1 and stored.STATS["traced"] == 1
    for k in want:
        np.testing.assert_array_equal(np.asarray(got1[k]), np.asarray(want[k]))
        np.testing.assert_array_equal(np.asarray(got2[k]), np.asarray(want[k]))


def test_damaged_file_is_traced_again_and_replaced(store):
    x, y = jnp.arange(3.0), jnp.float64(2.0)
    _lower(x, y)
    (path,) = store.glob("*.jaxexport")
    path.write_bytes(b"not an export")
    got = _lower(x, y).compile()(x, y)
    assert stored.STATS["traced"] == 2 and stored.STATS["loaded"] == 0
    np.testing.assert_array_equal(np.asarray(got["a"]), np.asarray(x * 2.0 + y))
    _lower(x, y)
    assert stored.STATS["loaded"] == 1  # the replacement reads back


def test_anything_that_changes_the_program_changes_the_key(store):
    x, y = jnp.arange(3.0), jnp.float64(2.0)
    leaves, tree = jax.tree_util.tree_flatten((x, y))
    base = stored.key_of("toy", "s", leaves, tree, None, ())
    assert stored.key_of("toy", "s", leaves, tree, None, ()) == base
    x4 = jnp.arange(4.0)
    l4, t4 = jax.tree_util.tree_flatten((x4, y))
    l32, t32 = jax.tree_util.tree_flatten((x.astype(jnp.float32), y))
    others = {stored.key_of("toy", "t", leaves, tree, None, ()),       # static arguments
              stored.key_of("other", "s", leaves, tree, None, ()),     # function
              stored.key_of("toy", "s", l4, t4, None, ()),             # shape
              stored.key_of("toy", "s", l32, t32, None, ()),           # dtype
              stored.key_of("toy", "s", leaves, tree, None, (0,))}     # donation
    assert base not in others and len(others) == 5


def test_store_off_with_the_compile_cache(monkeypatch, tmp_path):
    monkeypatch.setitem(runtime.SETTINGS, "compile_cache", None)
    assert stored.folder() is None
    x, y = jnp.arange(3.0), jnp.float64(1.0)
    got = _lower(x, y).compile()(x, y)
    np.testing.assert_array_equal(np.asarray(got["b"]), np.asarray(jnp.sin(x) * y))
    assert not list(tmp_path.rglob("*.jaxexport"))


def test_run_batch_loads_its_block_program_with_the_same_results(store, monkeypatch):
    sc = short_scenario("thesis-ch3", t_final=0.5,
                        loop={"controller": "pd", "observers": False,
                              "actuator_observer": "none"})
    sc["faults"] = []
    built = scenarios.build(sc, decimate=0)  # no trajectories: the block program
    keys = realisation_keys(jax.random.key(3), np.arange(2))
    monkeypatch.setattr(batch, "COMPILED", CompileCache(4))
    r1, _ = batch.run_batch(built.params, keys, built.spec)
    assert stored.STATS["stored"] == 1
    monkeypatch.setattr(batch, "COMPILED", CompileCache(4))  # a fresh process' cache
    r2, _ = batch.run_batch(built.params, keys, built.spec)
    assert stored.STATS["loaded"] == 1 and stored.STATS["traced"] == 1
    for a, b in zip(jax.tree_util.tree_leaves(r1), jax.tree_util.tree_leaves(r2), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_recorded_trajectories_go_through_the_store(store, monkeypatch):
    """The advance program (trajectories recorded: no block counting) is stored and loaded
    too, its output tree (carry, trajectories) described without tracing it."""
    sc = short_scenario("thesis-ch3", t_final=0.55,
                        loop={"controller": "pd", "observers": False,
                              "actuator_observer": "none"})
    sc["faults"] = []
    built = scenarios.build(sc)  # records trajectories; 0.55 s: 5 blocks and a remainder
    assert built.spec.decimate and built.spec.record
    keys = realisation_keys(jax.random.key(4), np.arange(2))
    monkeypatch.setattr(batch, "COMPILED", CompileCache(4))
    r1, _ = batch.run_batch(built.params, keys, built.spec)
    assert stored.STATS["stored"] == 2  # the blocks and the remainder
    monkeypatch.setattr(batch, "COMPILED", CompileCache(4))
    r2, _ = batch.run_batch(built.params, keys, built.spec)
    assert stored.STATS["loaded"] == 2 and stored.STATS["traced"] == 2
    assert set(r1.traj) == set(r2.traj) == {*built.spec.record, "t"}
    for a, b in zip(jax.tree_util.tree_leaves(r1), jax.tree_util.tree_leaves(r2), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_float32_draws_are_another_stored_program(store, monkeypatch):
    """``sim.draws`` is out of the spec's repr (the chunk fingerprints) but not out of the
    stored program's key: a float32-draws run after a float64 one on the same closed loop
    traces its own program and draws another stream (it loaded the float64 program before)."""
    import dataclasses

    sc = short_scenario("thesis-ch3-noise", t_final=0.3,
                        loop={"controller": "pd", "observers": False,
                              "actuator_observer": "none"})
    sc["faults"] = []
    built = scenarios.build(sc, decimate=0)
    assert built.spec.loop.stochastic
    spec32 = dataclasses.replace(built.spec, draws="float32")
    assert repr(spec32) == repr(built.spec) and batch.program_text(spec32) != \
        batch.program_text(built.spec)
    keys = realisation_keys(jax.random.key(5), np.arange(2))
    monkeypatch.setattr(batch, "COMPILED", CompileCache(4))
    r64, _ = batch.run_batch(built.params, keys, built.spec)
    r32, _ = batch.run_batch(built.params, keys, spec32)
    assert stored.STATS["traced"] == 2 and stored.STATS["loaded"] == 0
    assert not np.array_equal(np.asarray(r64.final.x), np.asarray(r32.final.x))
