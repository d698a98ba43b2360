"""The one scan driver: :func:`init_carry`, :func:`advance`, :func:`finalize` and
:func:`simulate` (one realisation, ``lax.scan``; ``checkpoint=`` for reverse mode).

The scan runs over *blocks* of ``hold_steps`` steps (one measurement-noise sample per block,
reference §1.2): each block draws its noise vector and its current increments at once, then an inner
scan integrates the closed loop with RK4. Outputs are either decimated trajectories of chosen
signals, or running reductions over time windows kept in the scan carry (max |s|, sum s,
sum s^2, sample count, and the first/last time |s| exceeds a level), so big batches never
store trajectories.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

try:
    from jax.extend.core import jaxpr_as_fun
except ImportError:  # a JAX older than jax.extend.core's
    from jax.core import jaxpr_as_fun

from jaxftc import sv
from jaxftc._pytree import pytree_dataclass
from jaxftc.closedloop import (
    SIGNALS,
    LoopConfig,
    LoopParams,
    LoopState,
    as_arrays,
    as_tuples,
    initial_state,
    join_discrete,
    rk4_step,
    sample_observer,
    split_discrete,
)
from jaxftc.disturbances import current_increments, noise_sample

#: a realisation whose |state| passes this is flagged as diverged
DIVERGENCE_BOUND = 1e8

#: precisions of the random draws (:attr:`SimSpec.draws`)
DRAWS = ("float64", "float32")


@dataclasses.dataclass(frozen=True)
class SimSpec:
    """Static description of a run (changing it recompiles).

    Attributes:
        loop: the closed loop's structure.
        dt: step (s). n_steps: number of steps (t_final = n_steps dt).
        hold_steps: steps per noise sample (``Ts / dt``), also the block length of the scan.
        decimate: record every ``decimate``-th step of the ``record`` signals (0: none).
        record: names of signals to record (see :data:`jaxftc.closedloop.SIGNALS`).
        reduce: names of signals reduced over the windows of :class:`Reductions`.
        exceed: names of signals watched for level crossings.
        draws: precision of the normal draws (noise, current increments): ``"float64"``
            (default) or ``"float32"`` (a different, faster random stream; the state stays in
            the loop's precision; accuracy in ``docs/montecarlo.md``).
        samples: return the sampled parts' per-hold outputs (a sampled observer's and the
            monitor's, :attr:`jaxftc.observers.Observer.sample`,
            :attr:`jaxftc.closedloop.LoopConfig.monitor`) as :attr:`SimResult.samples`
            (False: the programs do not carry them; the reduction-only batch programs,
            :func:`advance_blocks`, never do).
    """

    loop: LoopConfig
    dt: float
    n_steps: int
    hold_steps: int = 100
    decimate: int = 0
    record: tuple[str, ...] = ()
    reduce: tuple[str, ...] = ()
    exceed: tuple[str, ...] = ()
    # out of the repr: the repr is part of the Monte Carlo chunk fingerprint, which must not
    # change for the default (a non-default value shows in the scenario's sim.draws)
    draws: str = dataclasses.field(default="float64", repr=False)
    samples: bool = dataclasses.field(default=False, repr=False)

    def __post_init__(self):
        if self.draws not in DRAWS:
            raise ValueError(f"draws must be one of {list(DRAWS)}, got {self.draws!r}")
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {self.dt}")
        if self.n_steps < 1:
            raise ValueError(f"n_steps must be >= 1, got {self.n_steps}")
        if self.hold_steps < 1:
            raise ValueError(f"hold_steps must be >= 1, got {self.hold_steps}")
        if self.decimate < 0:
            raise ValueError(f"decimate must be >= 0, got {self.decimate}")
        for name in (*self.record, *self.reduce, *self.exceed):
            if name not in SIGNALS:
                raise ValueError(f"unknown signal {name!r}; valid signals: {list(SIGNALS)}")

    @property
    def t_final(self) -> float:
        return self.n_steps * self.dt


@pytree_dataclass
class Reductions:
    """Data of the running reductions (may differ per realisation).

    Attributes:
        windows: (W, 2) time windows ``[t0, t1)`` in s.
        level: (E,) crossing level for each element of the concatenated ``exceed`` signals.
        start: (E,) crossings are counted from this time (s).
    """

    windows: Array
    level: Array
    start: Array


def no_reductions() -> Reductions:
    """Empty :class:`Reductions` (no windows, no levels)."""
    return Reductions(jnp.zeros((0, 2)), jnp.zeros((0,)), jnp.zeros((0,)))


class Trajectories(dict):
    """``{signal: (T, k) array}``; reading a signal that was not recorded says how to record
    it (a pytree like a dict)."""

    def __missing__(self, name):
        rec = sorted(k for k in self if k != "t")
        raise KeyError(f"signal {name!r} was not recorded (recorded: {rec}); build the scenario "
                       f"with record=(..., {name!r}) and decimate >= 1, e.g. "
                       f"scenarios.build(sc, record=({name!r},), decimate=100)"
                       + ("" if name in SIGNALS else f"; valid signals: {list(SIGNALS)}"))


jax.tree_util.register_pytree_node(
    Trajectories, lambda d: (tuple(d[k] for k in sorted(d)), tuple(sorted(d))),
    lambda keys, vals: Trajectories(zip(keys, vals, strict=True)))


def check_args(params, keys, spec, where: str, batch: bool) -> None:
    """Refuse swapped or wrong arguments of the simulation entry points with the fix."""
    if isinstance(params, SimSpec) or not isinstance(spec, SimSpec):
        raise TypeError(f"{where}(params, key{'s' if batch else ''}, spec): spec must be a "
                        f"SimSpec and params a LoopParams, got params={type(params).__name__}, "
                        f"spec={type(spec).__name__}; pass b.params and b.spec of "
                        "b = scenarios.build(sc) in this order")
    if not isinstance(params, LoopParams):
        raise TypeError(f"{where}: params must be a LoopParams (b.params of scenarios.build), "
                        f"got {type(params).__name__}")
    k = keys
    typed = hasattr(k, "dtype") and jax.dtypes.issubdtype(k.dtype, jax.dtypes.prng_key)
    ndim = getattr(k, "ndim", None)
    if ndim is None:
        raise TypeError(f"{where}: the key{'s' if batch else ''} must be a jax.random key "
                        f"array, got {type(k).__name__}")
    if batch and (ndim == 0 if typed else ndim < 2):
        raise TypeError(f"{where} takes a batch of keys (one per realisation), got a single "
                        "key; pass jaxftc.simulate.realisation_keys(key, np.arange(B)), or use "
                        "simulate_jit for one realisation")
    if not batch and (ndim != 0 if typed else ndim != 1):
        raise TypeError(f"{where} takes one key (jax.random.key(seed)), got an array of shape "
                        f"{tuple(k.shape)}; for a batch use jaxftc.simulate.monte_carlo")


@pytree_dataclass
class SimResult:
    """Outputs of one realisation (leading batch axis added by :func:`monte_carlo`).

    Attributes:
        final: closed-loop state after the last step.
        traj: {signal: (T, k)} decimated trajectories (``t`` included when any is recorded).
        max_abs, sum, sumabs, sumsq: (W, R) per window and element of the concatenated ``reduce``
            signals. count: (W,) samples per window.
        first_exceed, last_exceed: (E,) first/last time |s| > level after ``start``
            (inf / -inf if never).
        ok: () bool, False if the realisation produced NaN/inf or diverged.
        samples: {name: (nb, ...)} a sampled observer's outputs per hold (``SimSpec.samples``;
            empty otherwise).
    """

    final: LoopState
    traj: dict
    max_abs: Array
    sum: Array
    sumabs: Array
    sumsq: Array
    count: Array
    first_exceed: Array
    last_exceed: Array
    ok: Array
    samples: dict = dataclasses.field(default_factory=dict)


def _concat(sig: dict, names: tuple[str, ...], dtype) -> Array:
    """The named signals (tuples of scalars) stacked into one vector."""
    if not names:
        return jnp.zeros((0,), dtype=dtype)
    return jnp.stack([jnp.asarray(e, dtype) for n in names for e in sv.vec(sig[n])])


def _draws(params: LoopParams, spec: SimSpec, key: Array, b: Array, steps: int):
    """Noise sample and current increments of block ``b``."""
    dtype = params.x0.dtype
    if spec.loop.stochastic:
        ddt = None if spec.draws == "float64" else jnp.float32
        return (noise_sample(params.noise.sigma, key, b, ddt),
                current_increments(params.current.q_w, spec.dt, key, b, steps, ddt))
    return jnp.zeros_like(params.noise.sigma), jnp.zeros((steps, params.current.q_w.shape[0]),
                                                         dtype)


def init_carry(params: LoopParams, key: Array, spec: SimSpec, red: Reductions) -> tuple:
    """Scan carry at t = 0: ``(LoopState, dc, accumulators)``; the state and ``dc`` are
    tuples of scalars (:func:`jaxftc.closedloop.as_tuples`)."""
    dtype = params.x0.dtype
    shapes = _signal_shapes(params)
    W = red.windows.shape[0]
    R = sum(shapes[n] for n in spec.reduce)
    E = sum(shapes[n] for n in spec.exceed)
    z = jnp.zeros((W, R), dtype)
    acc0 = (z, z, z, z, jnp.zeros((W,), dtype), jnp.full((E,), jnp.inf, dtype),
            jnp.full((E,), -jnp.inf, dtype))
    nu0, _ = _draws(params, spec, key, jnp.zeros((), jnp.int32), 1)
    carry = (as_tuples(initial_state(params, spec.loop, nu0)),
             sv.vec(params.current.dc0.astype(dtype)), acc0)
    # every floating leaf in the loop's precision, as the loop's body returns it (a weakly
    # typed leaf would otherwise be promoted by the first block, so a program compiled for
    # the initial carry would not take the carry of a later chunk)
    return jax.tree_util.tree_map(
        lambda v: jnp.asarray(v).astype(dtype)
        if jnp.issubdtype(jnp.result_type(v), jnp.floating) else v, carry)


def _accumulate(spec: SimSpec, red: Reductions, acc, sig, t):
    mx, sm, sa, sq, cnt, first, last = acc
    dtype = t.dtype
    if spec.reduce:
        s = _concat(sig, spec.reduce, dtype)
        inw = ((t >= red.windows[:, 0]) & (t < red.windows[:, 1]))[:, None]
        a = jnp.abs(s)[None, :]
        mx = jnp.maximum(mx, jnp.where(inw, a, 0.0))
        sm = sm + jnp.where(inw, s[None, :], 0.0)
        sa = sa + jnp.where(inw, a, 0.0)
        sq = sq + jnp.where(inw, (s * s)[None, :], 0.0)
        cnt = cnt + inw[:, 0]
    if spec.exceed:
        s = _concat(sig, spec.exceed, dtype)
        exc = (jnp.abs(s) > red.level) & (t >= red.start)
        first = jnp.minimum(first, jnp.where(exc, t, jnp.inf))
        last = jnp.maximum(last, jnp.where(exc, t, -jnp.inf))
    return mx, sm, sa, sq, cnt, first, last


def recorded(spec: SimSpec) -> tuple[str, ...]:
    """The signals a step outputs as trajectories: ``spec.record`` and the time ``t`` when
    trajectories are recorded (``decimate`` and ``record`` set), else none."""
    return (*spec.record, "t") if spec.decimate and spec.record else ()


#: run the batch programs' step in a conditional branch with an executor of its own
#: (:func:`_own_executor`, where :func:`advance_blocks` is asked to; read at trace time).
#: The same bits either way (a test compares).
OWN_EXECUTOR = True


def _own_executor(f, t, *args):
    """``f(*args)``, run as the taken branch of a ``cond`` on the (unbatched) time ``t > -1``.

    XLA:CPU runs the kernels of a loop body with a concurrent executor (a dependency graph
    whose ready kernels go to the intra-op thread pool) unless every buffer they touch is at
    most 512 bytes; a conditional's branch gets an executor of its own. The closed-loop step
    touches only per-realisation scalars ((B,) arrays: 512 bytes at 64 realisations per
    device), so in a branch its ~400 kernels run one after another without that bookkeeping
    (``docs/performance.md``: 22.9 -> 12.2 us per step at 1 realisation per device, 38.7 ->
    27.1 at 20; unchanged above 64). The other branch is never taken and returns zeros. In
    the batch programs (:func:`advance_blocks`, with the inputs of
    :data:`jaxftc.simulate.batch.OWN_EXECUTOR_INPUTS`) the branch's kernels are the loop
    body's: the same results bit for bit (``benchmarks/identical_results.py``).

    ``f`` is traced once: its jaxpr gives the other branch's output types, and the taken
    branch evaluates that jaxpr. The program is the one ``cond(t > -1, f, zeros)`` lowers to
    (the same StableHLO but for source locations); finding the types with ``jax.eval_shape``
    traced the whole step a second time (0.4-0.5 s of a block program's 2.2 s trace)."""
    closed, shapes = jax.make_jaxpr(f, return_shape=True)(*args)
    types = jax.tree_util.tree_leaves(shapes)
    out = jax.lax.cond(t > -1.0, jaxpr_as_fun(closed),
                       lambda *_: [jnp.zeros(v.shape, v.dtype) for v in types],
                       *jax.tree_util.tree_leaves(args))
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(shapes), out)


def _as_scalars(params):
    """``(scalars, rebuild)``: the traced leaves of ``params`` with more than one element
    split into scalars (slices, exact), and ``rebuild(scalars)`` the params from them (each
    split leaf a NumPy object array of the traced scalars, which :mod:`jaxftc.sv` and
    indexing read element by element, so nothing stacks them again). A batched leaf such as a
    fault's direction, (B, 1, 6), then enters :func:`_own_executor`'s branch as six (B,)
    buffers, small enough for its sequential executor."""
    leaves, tdef = jax.tree_util.tree_flatten(params)
    split = [i for i, x in enumerate(leaves) if isinstance(x, jax.core.Tracer) and x.size > 1]
    scalars = [[x.reshape(-1)[j] for j in range(x.size)] for x in (leaves[i] for i in split)]

    def rebuild(parts):
        out = list(leaves)
        for i, ps in zip(split, parts, strict=True):
            a = np.empty(len(ps), dtype=object)
            for j, v in enumerate(ps):
                a[j] = v
            out[i] = a.reshape(leaves[i].shape)
        return jax.tree_util.tree_unflatten(tdef, out)

    return scalars, rebuild


def _run_block(params, key, spec, red, carry, b, steps, own_executor=False):
    """Integrate ``steps`` steps of block ``b`` (one noise sample); returns carry, outputs.
    ``own_executor``: each step in a branch of its own (:func:`_own_executor`)."""
    nu, incs = _draws(params, spec, key, b, steps)
    dtype = params.x0.dtype

    nu = sv.vec(nu)

    def time(i):
        return (b * spec.hold_steps + i).astype(dtype) * spec.dt

    # the sampled parts (a sampled observer, the monitor) at the hold's start, then their
    # discrete state leaves the carry of the steps (the steps and own_executor's branch never
    # see it)
    X, dc, acc = carry
    X, samp = sample_observer(params, spec.loop, X, time(jnp.zeros((), jnp.int32)), nu, b)
    X, discrete = split_discrete(X)
    carry = (X, dc, acc)

    def step(p, X, dc, i):
        return rk4_step(p, spec.loop, X, time(i), spec.dt, nu, dc)

    if own_executor:
        scalars, rebuild = _as_scalars(params)
        read = tuple(dict.fromkeys((*spec.reduce, *spec.exceed, *recorded(spec))))

        def branch(X, dc, i, parts):
            # the time from the step index inside the branch, as in the loop body (an operand
            # t would be materialised and change where LLVM fuses multiply-adds); only the
            # signals read below leave the branch
            Xn, sig = step(rebuild(parts), X, dc, i)
            return Xn, {n: sig[n] for n in read}

    def inner(c, xs):
        i, inc = xs
        X, dc, acc = c
        t = time(i)
        Xn, sig = (_own_executor(branch, t, X, dc, i, scalars) if own_executor
                   else step(params, X, dc, i))
        acc = _accumulate(spec, red, acc, sig, t)
        out = {n: sv.arr(sig[n]) for n in recorded(spec)}
        return (Xn, sv.add(dc, sv.vec(inc)), acc), out

    carry, out = jax.lax.scan(inner, carry, (jnp.arange(steps), incs))
    if out and spec.hold_steps % spec.decimate == 0:
        out = {k: v[:: spec.decimate] for k, v in out.items()}
    X, dc, acc = carry
    carry = (join_discrete(X, discrete), dc, acc)
    return carry, out, (samp if spec.samples else {})


def advance(params: LoopParams, key: Array, spec: SimSpec, red: Reductions, carry: tuple,
            b0: Array, n_blocks: int, rem_steps: int = 0) -> tuple[tuple, dict]:
    """Advance the carry over full blocks ``b0 .. b0 + n_blocks - 1`` then ``rem_steps`` steps
    of block ``b0 + n_blocks``. Returns ``(carry, outputs)`` (outputs per recorded step; with
    ``spec.samples``, a sampled observer's per-hold outputs under :data:`SAMPLES`)."""
    outs, samps = [], []
    if n_blocks:
        def outer(c, b):
            c, out, samp = _run_block(params, key, spec, red, c, b, spec.hold_steps)
            return c, (out, samp)

        carry, (out, samp) = jax.lax.scan(outer, carry, b0 + jnp.arange(n_blocks))
        outs.append({k: v.reshape((-1,) + v.shape[2:]) for k, v in out.items()})
        samps.append(samp)
    if rem_steps:
        carry, out, samp = _run_block(params, key, spec, red, carry, b0 + n_blocks, rem_steps)
        outs.append(out)
        samps.append(jax.tree_util.tree_map(lambda v: v[None], samp))
    traj = {}
    if outs and outs[0]:
        traj = {k: jnp.concatenate([o[k] for o in outs]) for k in outs[0]}
    if spec.samples and samps and samps[0]:
        traj[SAMPLES] = {k: jnp.concatenate([o[k] for o in samps]) for k in samps[0]}
    return carry, traj


def advance_blocks(params: LoopParams, key: Array, spec: SimSpec, red: Reductions,
                   carry: tuple, b0: Array, n_blocks: Array, *,
                   own_executor: bool = False) -> tuple:
    """:func:`advance` over the full blocks ``b0 .. b0 + n_blocks - 1`` with ``n_blocks`` a
    traced count (no outputs: reductions only). The same arithmetic as :func:`advance`, but
    the program does not depend on the horizon or the chunk length: one compiled program
    serves every horizon of a closed loop (:func:`jaxftc.simulate.run_batch`).
    ``own_executor``: on CPU, each step in a conditional branch with an executor of its own
    (:func:`_own_executor`, :data:`OWN_EXECUTOR`); run_batch asks for it when the program's
    parameter inputs are only those of :data:`jaxftc.simulate.batch.OWN_EXECUTOR_INPUTS`
    (the rest folded in as constants), the cases checked bit for bit against the plain
    loop."""
    n_blocks = jnp.asarray(n_blocks)
    # on CPU only (the only backend it helps), and only here: in the programs of :func:`advance`
    # (fixed trip counts, trajectories), and where a gain or design is a program input, XLA's
    # loop optimisations (invariant code motion) differ inside a branch and move last bits
    own = own_executor and OWN_EXECUTOR and jax.default_backend() == "cpu"

    def body(i, c):
        return _run_block(params, key, spec, red, c, b0 + i, spec.hold_steps, own)[0]

    return jax.lax.fori_loop(jnp.zeros((), n_blocks.dtype), n_blocks, body, carry)


#: the key of :func:`advance`'s outputs that holds the per-hold samples (``SimSpec.samples``)
SAMPLES = "__samples__"


def finalize(carry: tuple, traj: dict) -> SimResult:
    """:class:`SimResult` from the final carry (``ok`` flags NaN/inf/divergence; the sampled
    parts' discrete state (``held``, ``mon_held``) must be finite, its size is not bounded:
    the GLR sums grow with the run)."""
    X, _, (mx, sm, sa, sq, cnt, first, last) = carry
    X = as_arrays(X)
    traj = dict(traj)
    samples = traj.pop(SAMPLES, {})
    cont, discrete = split_discrete(X)
    leaves = jax.tree_util.tree_leaves(cont)
    finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(v)) for v in leaves]))
    bounded = jnp.all(jnp.array([jnp.all(jnp.abs(v) < DIVERGENCE_BOUND) for v in leaves]))
    for v in jax.tree_util.tree_leaves(discrete):
        finite = finite & jnp.all(jnp.isfinite(v))
    ok = finite & bounded & jnp.all(jnp.isfinite(mx)) & jnp.all(jnp.isfinite(sq))
    return SimResult(X, Trajectories(traj), mx, sm, sa, sq, cnt, first, last, ok, samples)


def _advance_checkpointed(params, key, spec, red, carry, nb, rem):
    """:func:`advance` over every block with ``jax.checkpoint`` around each (same result;
    reverse mode then stores one carry per block, not every step's residuals); no outputs."""

    @jax.checkpoint
    def block(p, k, r, c, b):
        return advance(p, k, spec, r, c, b, 1, 0)[0]

    if nb:
        carry, _ = jax.lax.scan(lambda c, b: (block(params, key, red, c, b), None), carry,
                                jnp.arange(nb))
    if rem:
        carry, _ = advance(params, key, spec, red, carry, jnp.asarray(nb), 0, rem)
    return carry


def simulate(params: LoopParams, key: Array, spec: SimSpec,
             red: Reductions | None = None, *, checkpoint: bool = False) -> SimResult:
    """Simulate one realisation over ``spec.n_steps`` steps (pure; jit it, or use
    :func:`simulate_jit`).

    Args:
        params: the closed loop's numbers. key: this realisation's ``jax.random`` key.
        spec: static run description. red: reduction windows/levels (``None``: none).
        checkpoint: ``jax.checkpoint`` around every block of the scan (the same numbers;
            reverse-mode gradients, as the tuning loss takes, then store one carry per block
            instead of every step's residuals); records no trajectories.
    Returns:
        :class:`SimResult`; ``traj`` holds every ``spec.decimate``-th sample of the
        ``spec.record`` signals (and ``t``), shape (T, k) each.
    """
    red = no_reductions() if red is None else red
    nb, rem = divmod(spec.n_steps, spec.hold_steps)
    carry = init_carry(params, key, spec, red)
    if checkpoint:
        return finalize(_advance_checkpointed(params, key, spec, red, carry, nb, rem), {})
    carry, traj = advance(params, key, spec, red, carry, jnp.asarray(0), nb, rem)
    if traj and spec.decimate and spec.hold_steps % spec.decimate != 0:
        traj = {k: v if k == SAMPLES else v[:: spec.decimate] for k, v in traj.items()}
    return finalize(carry, traj)

_simulate_jit = jax.jit(simulate, static_argnames=("spec", "checkpoint"))


def simulate_jit(params: LoopParams, key: Array, spec: SimSpec,
                 red: Reductions | None = None, *, checkpoint: bool = False) -> SimResult:
    """:func:`simulate`, jitted (compiled once per ``spec`` and array shapes); the arguments
    are checked first (a swapped ``params``/``spec`` or a batch of keys is refused)."""
    check_args(params, key, spec, "simulate_jit", batch=False)
    return _simulate_jit(params, key, spec, red, checkpoint=checkpoint)

def _signal_shapes(params: LoopParams) -> dict[str, int]:
    from jaxftc.signals import sizes  # the one signal table

    return sizes(params.model.m, params.x0.shape[-1], params.design.Ds.shape[-1])


def signal_slices(params: LoopParams, names: tuple[str, ...]) -> dict[str, slice]:
    """Where each named signal sits in a concatenated ``reduce``/``exceed`` vector."""
    shapes = _signal_shapes(params)
    out, i = {}, 0
    for n in names:
        out[n] = slice(i, i + shapes[n])
        i += shapes[n]
    return out
