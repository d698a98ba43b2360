"""Batches of realisations: :func:`realisation_keys`, :func:`monte_carlo` (one
``jit(vmap(scan))``) and :func:`run_batch` (the same batch in time chunks, sharded over the
devices, with compile and run time apart).

``run_batch`` is :func:`monte_carlo` split into time chunks (blocks of the scan), so a long run
can show progress and report compile and run time apart, and sharded over the devices
(:mod:`jaxftc.sharding`: one host device per core on CPU). The results are identical: the
chunks advance the same carry with the same per-block random draws, and each realisation runs
the same program on whichever device holds it.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxftc import sharding as shd
from jaxftc._pytree import host_leaf
from jaxftc.closedloop import LoopParams
from jaxftc.simulate import stored
from jaxftc.simulate.compiled import Baked, CompileCache, _hashable_axes, _leaf_axes, _unwrap
from jaxftc.simulate.driver import (
    Reductions,
    SimResult,
    SimSpec,
    Trajectories,
    advance,
    advance_blocks,
    check_args,
    finalize,
    init_carry,
    no_reductions,
    recorded,
    simulate,
)


@jax.jit
def realisation_keys(key: Array, indices: Array) -> Array:
    """Per-realisation keys ``fold_in(key, i)``: realisation ``i`` does not depend on the
    batch it runs in (one program per batch size; integer arithmetic, the same keys as
    folding them one by one)."""
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(indices)


def _mc_baked(dyn, keys, red, spec, baked, red_axes):
    def one(d, k, r):
        return simulate(baked.rebuild(d), k, spec, r)

    return jax.vmap(one, in_axes=(baked.axes, 0, _unwrap(red_axes)))(dyn, keys, red)


_mc_baked_jit = jax.jit(_mc_baked, static_argnames=("spec", "baked", "red_axes"))


def _mc(params, keys, spec, red, params_axes, red_axes):
    params_axes, red_axes = _unwrap(params_axes), _unwrap(red_axes)
    f = jax.vmap(simulate, in_axes=(params_axes, 0, None, red_axes))
    return f(params, keys, spec, red)


_mc_jit = jax.jit(_mc, static_argnames=("spec", "params_axes", "red_axes"))


def monte_carlo(params: LoopParams, keys: Array, spec: SimSpec, red: Reductions | None = None,
                *, params_axes: Any = None, red_axes: Any = None,
                bake: bool = True) -> SimResult:
    """Simulate a batch of realisations as one ``jit(vmap(scan))``.

    Args:
        params: shared parameters, or with batched leaves (leading axis B) marked in
            ``params_axes`` (a pytree prefix of ``params`` with 0 for batched leaves and None
            for shared ones; None: everything shared). keys: (B, 2) or (B,) typed keys, one per
            realisation (see :func:`realisation_keys`). red/red_axes: likewise.
        bake: fold the shared leaves of ``params`` into the program as constants
            (:class:`Baked`; needs concrete ``params``: pass False inside a traced function).
    Returns:
        :class:`SimResult` with a leading batch axis B on every leaf.
    """
    check_args(params, keys, spec, "monte_carlo", batch=True)
    red = no_reductions() if red is None else red
    ra = _hashable_axes(red_axes)
    if bake:
        baked = Baked(params, params_axes)
        return _mc_baked_jit(baked.dynamic_leaves(params), keys, red, spec, baked, ra)
    pa = _hashable_axes(params_axes)
    return _mc_jit(params, keys, spec, red, pa, ra)


def _vinit(dyn, keys, spec, red, baked, ra):
    def one(d, k, r):
        return init_carry(baked.rebuild(d), k, spec, r)

    return jax.vmap(one, in_axes=(baked.axes, 0, _unwrap(ra)))(dyn, keys, red)


def _vadv(dyn, keys, red, carry, b0, spec, n_blocks, rem, baked, ra):
    def one(d, k, r, c):
        return advance(baked.rebuild(d), k, spec, r, c, b0, n_blocks, rem)

    return jax.vmap(one, in_axes=(baked.axes, 0, _unwrap(ra), 0))(dyn, keys, red, carry)


#: LoopParams fields that may be program inputs (batched per realisation, or kept dynamic)
#: where the batch program's step gets its own executor (``driver._own_executor``): the
#: cases checked bit for bit against the plain loop (a batched gain or design is not)
OWN_EXECUTOR_INPUTS = ("faults", "noise", "current")


def _vblocks(dyn, keys, red, carry, b0, n_blocks, spec, baked, ra):
    own = all(p.startswith(tuple(f".{f}" for f in OWN_EXECUTOR_INPUTS))
              for p in baked.dynamic_paths)

    def one(d, k, r, c):
        return advance_blocks(baked.rebuild(d), k, spec, r, c, b0, n_blocks, own_executor=own)

    return jax.vmap(one, in_axes=(baked.axes, 0, _unwrap(ra), 0))(dyn, keys, red, carry)


def _vfin(carry, traj):
    return jax.vmap(finalize)(carry, traj)


def _jits(sh) -> tuple:
    """The init and finalize programs, their outputs placed explicitly on the batch sharding
    ``sh`` (None: one device); the advance programs go through :func:`stored.lower`."""
    kw = {} if sh is None else {"out_shardings": sh}
    return (jax.jit(_vinit, static_argnums=(2, 4, 5), **kw), jax.jit(_vfin, **kw))


def program_text(spec: SimSpec) -> str:
    """The text of ``spec`` in a stored program's key (:func:`jaxftc.simulate.stored.lower`):
    its repr and every field the repr leaves out (``draws``: out of the repr for the chunk
    fingerprints, but float32 draws are another program)."""
    hidden = [f for f in dataclasses.fields(spec) if not f.repr]
    return repr(spec) + "".join(f"|{f.name}={getattr(spec, f.name)!r}" for f in hidden)


def program_spec(spec: SimSpec) -> SimSpec:
    """The :class:`SimSpec` the programs of :func:`run_batch` are compiled for: without
    recorded trajectories the horizon is not part of the program (the blocks are counted at
    run time), so ``n_steps`` is set to one block and every horizon shares one program."""
    if spec.samples:  # reductions and trajectories only
        spec = dataclasses.replace(spec, samples=False)
    if spec.decimate and spec.record:
        return spec
    return dataclasses.replace(spec, n_steps=spec.hold_steps)


_JITS = {None: _jits(None)}


def _lower_adv(dyn, keys, red, carry_shape, b0, spec, n_blocks, rem, baked, ra, consts, sh):
    """The advance program (:func:`_vadv`: ``n_blocks`` blocks, then ``rem`` steps) through
    the trace store; its output ``(carry, trajectories)`` has the signals of
    :func:`~jaxftc.simulate.driver.recorded` (the store checks this against the traced
    program)."""
    names = recorded(spec) if n_blocks or rem else ()
    out_tree = jax.tree_util.tree_structure((carry_shape, dict.fromkeys(names, 0)))
    return stored.lower(
        "_vadv", lambda *a: _vadv(*a, spec, n_blocks, rem, baked, ra),
        (dyn, keys, red, carry_shape, b0), f"{program_text(spec)}|{n_blocks}|{rem}|{consts}", out_tree,
        out_shardings=sh, donate=(3,))

#: compiled (init, advance, remainder) programs of recent run_batch configurations
COMPILED = CompileCache(16)

def _pick_chunk(nb: int, target_chunks: int) -> int:
    """Largest divisor of ``nb`` not above ``nb / target_chunks`` (at least 1)."""
    if nb == 0:
        return 0
    want = max(1, nb // max(target_chunks, 1))
    for c in range(want, 0, -1):
        if nb % c == 0:
            return c
    return 1


def run_batch(params: Any, keys: jax.Array, spec: SimSpec, red: Reductions | None = None, *,
              params_axes: Any = None, red_axes: Any = None, chunks: int = 1,
              progress: bool = False, shard: bool = True, compile_only: bool = False,
              on_lowered: Callable[[], Any] | None = None) -> tuple[SimResult | None, dict]:
    """Run a batch of realisations (leading axis of ``keys``) as one compiled program per time
    chunk. Returns ``(SimResult with batch axis, {"compile_s", "run_s", "devices"})``.

    ``chunks``: split the horizon into about this many calls (a progress bar ticks per chunk).
    ``shard``: split the batch over every device (padded to a multiple of their number with
    copies of the last realisation, which are dropped from the result).
    The compiled programs are kept (:data:`COMPILED`, 16 configurations) and reused by a
    later call with the same structure, constants and shapes; ``compile_s`` is then ~0.
    ``compile_only``: compile (or find) the programs and return ``(None, timing)`` without
    running them (a study compiles its next batch's programs in the background this way).
    Without recorded trajectories the programs do not depend on the horizon
    (:func:`program_spec`): studies of 100 s and of 60 s of the same closed loop share them.
    ``on_lowered``: called once this call's programs are traced and lowered (or found
    compiled), before XLA compiles them: the moment a study starts tracing its next batch's
    programs in another thread (tracing holds the GIL, XLA's compile and run do not).
    """
    check_args(params, keys, spec, "run_batch", batch=True)
    red = no_reductions() if red is None else red
    ra = _hashable_axes(red_axes)
    baked = Baked(params, params_axes)  # shared leaves folded in as constants
    dyn = baked.dynamic_leaves(params)
    B = keys.shape[0]
    dyn, keys, sh = shd.shard_inputs(dyn, baked.axes, keys, shard)
    if sh is not None:
        rl, rdef = jax.tree_util.tree_flatten(red)
        red = jax.tree_util.tree_unflatten(rdef, shd.put_batched(
            rl, _leaf_axes(red, red_axes), keys.shape[0], sh))
    nb, rem = divmod(spec.n_steps, spec.hold_steps)
    C = _pick_chunk(nb, chunks)
    pspec = program_spec(spec)
    # blocks counted at run time (no trajectories): one program for any horizon
    counted = not (spec.decimate and spec.record)
    leaves, tdef = jax.tree_util.tree_flatten((dyn, keys, red))
    ck = (pspec, baked, ra, None if counted else C, rem, tdef,
          tuple((np.shape(x), str(x.dtype)) for x in leaves), sh)

    def compile_programs():
        if sh not in _JITS:
            _JITS[sh] = _jits(sh)
        vinit, vfin = _JITS[sh]
        init_c = vinit.lower(dyn, keys, pspec, red, baked, ra).compile()
        carry_shape = jax.eval_shape(lambda: init_c(dyn, keys, red))
        if sh is not None:
            carry_shape = jax.tree_util.tree_map(
                lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh,
                                               weak_type=s.weak_type), carry_shape)
        b0 = host_leaf(0)
        consts = f"{baked._key}|{getattr(ra, '_key', ra)}"
        if counted:  # the big programs: their traces are kept on disk (simulate.stored)
            adv = stored.lower(
                "_vblocks", lambda *a: _vblocks(*a, pspec, baked, ra),
                (dyn, keys, red, carry_shape, b0, b0), f"{program_text(pspec)}|{consts}",
                jax.tree_util.tree_structure(carry_shape), out_shardings=sh, donate=(3,))
        else:
            adv = _lower_adv(dyn, keys, red, carry_shape, b0, spec, C, 0, baked, ra,
                             consts, sh) if C else None
        rem_l = (_lower_adv(dyn, keys, red, carry_shape, b0, pspec, 0, rem, baked, ra,
                            consts, sh) if rem else None)
        fin = vfin.lower(carry_shape, {})
        lowered()
        return (init_c, *(None if lo is None else lo.compile() for lo in (adv, rem_l)),
                fin.compile())

    hooked = []

    def lowered():
        if on_lowered is not None and not hooked:
            hooked.append(True)
            on_lowered()

    (init_c, adv_c, rem_c, fin_c), compile_s = COMPILED.get(ck, compile_programs)
    lowered()  # found compiled (or compiled by another thread)
    if compile_only:
        return None, {"compile_s": compile_s, "run_s": 0.0,
                      "devices": 1 if sh is None else sh.mesh.size}

    t1 = time.perf_counter()
    carry = init_c(dyn, keys, red)
    trajs = []
    n_chunks = nb // C if C else 0
    bar = None
    if progress and n_chunks > 1:
        from tqdm import tqdm

        bar = tqdm(total=spec.n_steps, unit="step", desc=f"{keys.shape[0]} run(s)",
                   leave=False)
    for i in range(n_chunks):
        if counted:
            carry = adv_c(dyn, keys, red, carry, host_leaf(i * C), host_leaf(C))
        else:
            carry, tr = adv_c(dyn, keys, red, carry, host_leaf(i * C))
            trajs.append(tr)
        if bar is not None:
            jax.block_until_ready(carry)
            bar.update(C * spec.hold_steps)
    if rem_c is not None:
        carry, tr = rem_c(dyn, keys, red, carry, host_leaf(nb))
        trajs.append(tr)
    if bar is not None:
        bar.close()
    traj = {}
    if trajs and trajs[0]:
        traj = {k: jnp.concatenate([t[k] for t in trajs], axis=1) for k in trajs[0]}
        if spec.hold_steps % spec.decimate != 0:
            traj = {k: v[:, :: spec.decimate] for k, v in traj.items()}
    res = fin_c(carry, {})
    res = SimResult(res.final, Trajectories(traj), *[getattr(res, f) for f in
                                        ("max_abs", "sum", "sumabs", "sumsq", "count",
                                         "first_exceed", "last_exceed", "ok")])
    res = shd.gather(res, B, sh)  # every process gets the whole batch
    jax.block_until_ready(res)
    return res, {"compile_s": compile_s, "run_s": time.perf_counter() - t1,
                 "devices": 1 if sh is None else sh.mesh.size}


def to_numpy(tree: Any) -> Any:
    """Pytree of arrays -> pytree of NumPy arrays."""
    return jax.tree_util.tree_map(np.asarray, tree)
