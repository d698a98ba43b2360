"""Throughput guards (issue 13): the compiled step's trigonometry and operation counts, and the
speed-ups that must not change a number (cuts, sharding over devices, float32 draws only on
request). Timings themselves live in ``benchmarks/``."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
from collections import Counter

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxftc import closedloop, metrics, scenarios, sharding
from jaxftc.simulate import Baked, driver, realisation_keys, run_batch
from jaxftc.simulate.batch import COMPILED

#: arithmetic HLO opcodes counted per step
ARITH = ("add", "subtract", "multiply", "divide", "negate", "sqrt", "rsqrt", "sine", "cosine",
         "maximum", "minimum", "select", "compare", "abs", "clamp", "power", "exponential",
         "log", "tanh")
#: measured on the scheme-1 step (thesis-ch3-noise, batch 16) after the cuts, with every angle
#: through jaxftc.trig: no sine/cosine op (each was a scalar libm call per element on CPU) and
#: no custom call, 36 sincos argument reductions (one rounding each; 16 in the traced step, some
#: recomputed in a second kernel), 7447 arithmetic ops, 366 fusions. With jnp.sin/jnp.cos: 48
#: sin/cos and 4951 ops; before the cuts 206 sin/cos, 6695 ops, 309 fusions (uncut now: 103
#: reductions, 14008 ops). The guards allow ~5 % of drift.
MAX_SINCOS = 38
MAX_ARITH = 7800
MAX_KERNELS = 390


def _step(name: str, sets: tuple = (), batch: int = 16):
    """One vmapped RK4 step of ``name`` with the shared parameters baked in (as the studies
    compile it): ``(step, args)``."""
    b = scenarios.build(scenarios.load(name, sets=("sim.t_final=1.0", *sets)))
    p, spec = b.params, b.spec
    baked = Baked(p, None)
    X0 = closedloop.initial_state(p, spec.loop, jnp.zeros(p.x0.shape[0]))
    Xb = jax.tree_util.tree_map(lambda v: jnp.broadcast_to(v, (batch, *v.shape)), X0)

    def step(dyn, X, t, nu, dc):
        pp = baked.rebuild(dyn)

        def one(X, nu, dc):
            Xn, _ = closedloop.rk4_step(pp, spec.loop, closedloop.as_tuples(X), t, spec.dt, nu,
                                        dc)
            return closedloop.as_arrays(Xn)

        return jax.vmap(one)(X, nu, dc)

    nu = jnp.zeros((batch, p.x0.shape[0]))
    dc = jnp.zeros((batch, p.model.m))
    return step, (baked.dynamic_leaves(p), Xb, jnp.asarray(0.5), nu, dc)


def step_hlo_counts(name: str, batch: int = 16) -> dict:
    """Counts in the optimised HLO of one vmapped RK4 step of ``name`` with the shared
    parameters baked in (as the studies compile it)."""
    step, args = _step(name, batch=batch)
    txt = jax.jit(step).lower(*args).compile().as_text()
    ops = Counter(re.findall(r"=\s*f64\[[^\]]*\](?:\{[^}]*\})?\s+([a-z\-]+)\(", txt))
    return {"trig": ops["sine"] + ops["cosine"], "arith": sum(ops[k] for k in ARITH),
            "kernels": len(re.findall(r"^\s*\S+\s*=.*\bfusion\(", txt, re.M)),
            # libm: any sine/cosine/tan op (any type) or call out of the program
            "libm": len(re.findall(r"\b(?:sine|cosine|tan|custom-call)\(", txt)),
            # one round-to-nearest per jaxftc.trig.sincos (its argument reduction)
            "sincos": ops["round-nearest-even"]}


#: jaxpr primitives counted as arithmetic
JAXPR_ARITH = ("add", "sub", "mul", "div", "neg", "sqrt", "rsqrt", "sin", "cos", "max", "min",
               "select_n", "eq", "ne", "lt", "le", "gt", "ge", "abs", "clamp", "pow",
               "integer_pow", "exp", "log", "tanh")
#: the traced program of one step (``jax.make_jaxpr``, sub-programs included), measured with
#: JAX 0.10.2 after jaxftc.trig replaced every sin/cos (before it: (7047, 5350, 32, 39),
#: (6271, 4602, 24, 27), (13053, 6322, 400, 27)): (equations, arithmetic, libm sin + cos,
#: cuts, jaxftc.trig.sincos calls). A change that adds one operation to the step fails here;
#: lower a bound when a change removes operations.
JAXPR_PINNED_WITH = "0.10.2"
JAXPR_COUNTS = {
    "thesis-ch3-noise": (8471, 6598, 0, 39, 16),
    "thesis-ch4-noise": (7339, 5538, 0, 27, 12),
    "arm-ftc1": (19549, 12034, 0, 27, 80),  # the Lagrangian arm: autodiff, no shared trig
}
_ARM = ("noise.enabled=true", "noise.psd=1e-4")


def step_jaxpr_counts(name: str, sets: tuple = ()) -> tuple[int, int, int, int, int]:
    """``(equations, arithmetic, sin + cos, cuts, sincos)`` of the traced step of ``name``."""
    step, args = _step(name, sets)
    c: Counter = Counter()

    def walk(jaxpr):
        for e in jaxpr.eqns:
            c[e.primitive.name] += 1
            for v in e.params.values():
                for sub in (v if isinstance(v, (tuple, list)) else (v,)):
                    if hasattr(sub, "eqns") or hasattr(sub, "jaxpr"):
                        walk(getattr(sub, "jaxpr", sub))

    walk(jax.make_jaxpr(step)(*args).jaxpr)
    return (sum(c.values()), sum(c[k] for k in JAXPR_ARITH), c["sin"] + c["cos"], c["cond"],
            c["custom_jvp_call"])


@pytest.mark.parametrize("name", list(JAXPR_COUNTS))
def test_step_program_pinned(name):
    """The traced step of scheme 1, scheme 2 and the arm has no more operations than measured
    (exactly as many sin/cos, cuts and sincos calls); with another JAX version 3 % of slack
    (and still no libm sin/cos)."""
    got = step_jaxpr_counts(name, _ARM if name == "arm-ftc1" else ())
    pinned = JAXPR_COUNTS[name]
    slack = 1.0 if jax.__version__ == JAXPR_PINNED_WITH else 1.03
    assert got[0] <= pinned[0] * slack and got[1] <= pinned[1] * slack, (name, got, pinned)
    assert got[2] == 0, (name, got)
    if slack == 1.0:
        assert got[2:] == pinned[2:], (name, got, pinned)


def test_step_counts_pinned():
    """A change that reintroduces duplicated trigonometry or arithmetic, or a libm call
    (``jnp.sin``/``jnp.cos``: a scalar call per element on CPU), fails here."""
    c = step_hlo_counts("thesis-ch3-noise")
    assert c["trig"] == 0 and c["libm"] == 0, c
    assert 16 <= c["sincos"] <= MAX_SINCOS, c  # at least the traced step's 16
    assert c["arith"] <= MAX_ARITH, c
    assert c["kernels"] <= MAX_KERNELS, c


def test_rk4_stage_signal():
    """``rk4_step(..., stage=name)`` also returns the RK4-weighted mean of a signal over the
    four stages: for the reference ``xd`` that is Simpson's rule of it over the step, within
    Simpson's error ``dt^4 / 2880 max|xd''''|`` of the exact mean of the zig-zag's
    ``9 cos(t/9)`` (the state is rk4_step's bit for bit: tests/test_glr.py)."""
    b = scenarios.build(scenarios.load("thesis-ch3", sets=("sim.t_final=1.0",)))
    p, cfg = b.params, b.spec.loop
    X = closedloop.as_tuples(closedloop.initial_state(p, cfg, jnp.zeros(6)))
    nu, dc = jnp.zeros(6), jnp.asarray([0.1, -0.2, 0.0])
    t0, dt = 2.5, 0.05
    _, sig, xd_mean = jax.jit(lambda X: closedloop.rk4_step(
        p, cfg, X, jnp.asarray(t0), dt, nu, dc, stage="xd"))(X)
    t1 = t0 + dt
    exact = 81.0 * (np.sin(t1 / 9.0) - np.sin(t0 / 9.0)) / dt  # mean of 9 cos(t/9)
    simpson = dt**4 / 2880 * 9.0 / 9.0**4  # max |d^4/dt^4 9 cos(t/9)| = 9 / 9^4
    assert xd_mean.shape == (3,)
    assert abs(float(xd_mean[0]) - exact) <= simpson + 1e-14, (float(xd_mean[0]), exact)
    np.testing.assert_allclose(float(xd_mean[1]), (t0 + t1) / 2 / 3, rtol=1e-14)  # t/3
    assert float(sig["xd"][1]) == float(np.float64(1 / 3) * t0)  # the start-of-step signals
    with pytest.raises(ValueError, match="unknown stage signal 'tau_hat'"):
        closedloop.rk4_step(p, cfg, X, jnp.asarray(t0), dt, nu, dc, stage="tau_hat")


def test_uncut_step_has_the_duplication():
    """The guard measures what it claims: without the cuts the same step has ~3x the sincos
    reductions (and twice the arithmetic)."""
    closedloop.CUTS = False
    try:
        c = step_hlo_counts("thesis-ch3-noise")
    finally:
        closedloop.CUTS = True
    assert c["sincos"] > 2.5 * MAX_SINCOS and c["arith"] > 1.6 * MAX_ARITH, c


_CUTS_SCRIPT = textwrap.dedent("""
    import json, sys, warnings
    import numpy as np, jax
    import jaxftc
    from jaxftc import closedloop, scenarios
    from jaxftc.simulate import monte_carlo, realisation_keys
    warnings.simplefilter("ignore")
    out = {}
    for name in ("thesis-ch3", "thesis-ch3-noise", "thesis-ch4-noise"):
        b = scenarios.build(scenarios.load(name, sets=("sim.t_final=1.5",)),
                            record=("fa_hat", "tau", "x_hat"), decimate=25)
        keys = realisation_keys(jax.random.key(3), np.arange(2))
        res = []
        for cuts in (True, False):
            closedloop.CUTS = cuts
            r = monte_carlo(b.params, keys, b.spec)
            res.append([np.asarray(v) for v in jax.tree_util.tree_leaves(r)])
        out[name] = [bool(np.array_equal(a, c, equal_nan=True)) for a, c in zip(*res)]
        out[name + "/maxdiff"] = max(float(np.nanmax(np.abs(a.astype(float) - c)))
                                     if a.size else 0.0 for a, c in zip(*res))
    from jaxftc.simulate import run_batch
    keys = realisation_keys(jax.random.key(5), np.arange(5))
    one = run_batch(b.params, keys, b.spec, shard=False)[0]
    many, t = run_batch(b.params, keys, b.spec)
    out["devices"] = t["devices"]
    out["sharded"] = [bool(np.array_equal(np.asarray(a), np.asarray(c), equal_nan=True))
                      for a, c in zip(jax.tree_util.tree_leaves(one),
                                      jax.tree_util.tree_leaves(many))]
    print(json.dumps(out))
""")


@pytest.mark.slow  # two subprocesses compiling the cut and uncut loops; run with -m slow
def test_cuts_and_sharding_change_no_arithmetic():
    """The cuts move kernel boundaries and sharding moves realisations between devices,
    nothing else: with FMA contraction off (``--xla_cpu_max_isa=AVX``: no fused multiply-add
    instructions) the results with and without the cuts, and on one or two devices (an odd
    batch, padded), are equal bit for bit. With it on (the default) LLVM contracts
    ``a * b + c`` per kernel and per vector lane, so they may differ in the last bits."""
    env = {**os.environ, "XLA_FLAGS": "--xla_cpu_max_isa=AVX", "JAXFTC_CPU_DEVICES": "2",
           "JAXFTC_COMPILE_CACHE": "off"}
    r = subprocess.run([sys.executable, "-c", _CUTS_SCRIPT], capture_output=True, text=True,
                       env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    for name in ("thesis-ch3", "thesis-ch3-noise", "thesis-ch4-noise"):
        assert all(out[name]), (name, out[name])
        assert out[name + "/maxdiff"] == 0.0
    assert out["devices"] == 2 and all(out["sharded"]), out


@pytest.fixture(scope="module")
def reduced():
    """thesis-ch3-noise on the batch path (no trajectories, the metrics' reductions), 0.5 s:
    ``(built, reductions)``."""
    b = scenarios.build(scenarios.load("thesis-ch3-noise", sets=("sim.t_final=0.5",)),
                        reduce=metrics.REDUCE, exceed=metrics.EXCEED, decimate=0)
    return b, metrics.reductions_for(b.fault_specs, b.m, len(b.channels) - b.m,
                                     b.spec.t_final)


def _computations(txt: str) -> dict[str, str]:
    """The computations of an optimised HLO module's text, by name."""
    comps = re.split(r"\n(?=\S)", txt)
    return {m.group(1): c for c in comps if (m := re.match(r"(?:ENTRY )?%(\S+) ", c))}


def _check_own_executor(advance_program, per_device: int) -> None:
    """The RK4 step of a compiled batch program is one conditional's branch holding the
    step's kernels and touching only per-realisation scalars (at most ``per_device`` elements
    per array); the loop body around it keeps few kernels."""
    comps = _computations(advance_program.compiled.as_text())
    nfus = {n: c.count(" fusion(") for n, c in comps.items()}
    step = max(nfus, key=nfus.get)
    assert nfus[step] >= 300, nfus[step]  # the whole step (~380-410 kernels at JAX 0.10.2)
    shapes = re.findall(r"= [a-z0-9]+\[([0-9,]*)\]", comps[step])
    sizes = [int(np.prod([int(d) for d in s.split(",") if d])) for s in shapes]
    assert max(sizes) <= per_device, sorted(set(shapes))
    body = [n for n, c in comps.items() if n != step and re.search(
        r"branch_computations=\{[^}]*%" + re.escape(step) + r"\b", c)]
    assert len(body) == 1 and nfus[body[0]] <= 45, (body, [nfus[n] for n in body])


def test_batch_step_has_its_own_executor(reduced):
    """In run_batch's block program, and in a study chunk's (the faults batched per
    realisation), the RK4 step runs as a conditional's branch with only per-realisation
    scalars (so XLA:CPU runs it with a sequential executor up to 64 realisations per device,
    ``driver._own_executor``)."""
    from jaxftc import studies as montecarlo

    b, red = reduced
    B = 8 * jax.device_count()
    keys = realisation_keys(jax.random.key(0), np.arange(B))
    COMPILED._programs.clear()
    run_batch(b.params, keys, b.spec, red, compile_only=True)
    (programs,) = COMPILED._programs.values()
    _check_own_executor(programs[1], 8)
    COMPILED._programs.clear()
    prep = montecarlo.prepare(scenarios.load("thesis-ch3-noise", sets=("sim.t_final=12",)))
    montecarlo.run_chunk(prep, montecarlo.threshold_protocol(prep, 5.0), jax.random.key(0),
                         np.arange(B), compile_only=True)
    (programs,) = COMPILED._programs.values()
    _check_own_executor(programs[1], 8)


def test_own_executor_changes_no_bit(reduced):
    """The batch path with and without the step's own executor (``driver.OWN_EXECUTOR``), the
    shared parameters folded in as run_batch does: the same final states and reductions bit
    for bit (FMA contraction on, as shipped)."""
    b, red = reduced
    keys = realisation_keys(jax.random.key(4), np.arange(8))
    nb = b.spec.n_steps // b.spec.hold_steps
    baked = Baked(b.params, None)

    def run():
        def one(dyn, k, n):
            p = baked.rebuild(dyn)
            c = driver.init_carry(p, k, b.spec, red)
            return driver.advance_blocks(p, k, b.spec, red, c, jnp.asarray(0), n,
                                         own_executor=True)

        return jax.jit(jax.vmap(one, in_axes=(None, 0, None)))(
            baked.dynamic_leaves(b.params), keys, jnp.asarray(nb))

    res = []
    for own in (True, False):
        driver.OWN_EXECUTOR = own
        try:
            res.append(jax.tree_util.tree_leaves(run()))
        finally:
            driver.OWN_EXECUTOR = True
    assert len(res[0]) == len(res[1]) > 10
    for x, y in zip(*res, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_own_executor_traces_the_step_once(reduced, monkeypatch):
    """Tracing a block program runs the closed loop's Python once per step program: the
    untaken branch's output types come from the taken branch's jaxpr, not from a second
    trace (``jax.eval_shape`` of the step cost 0.4-0.5 s of a 2.2 s block-program trace)."""
    b, red = reduced
    keys = realisation_keys(jax.random.key(4), np.arange(4))
    baked = Baked(b.params, None)
    calls = []
    step = driver.rk4_step

    def counted(*a, **k):
        calls.append(1)
        return step(*a, **k)

    monkeypatch.setattr(driver, "rk4_step", counted)

    def one(dyn, k, n):
        p = baked.rebuild(dyn)
        c = driver.init_carry(p, k, b.spec, red)
        return driver.advance_blocks(p, k, b.spec, red, c, jnp.asarray(0), n,
                                     own_executor=True)

    jaxpr = jax.make_jaxpr(jax.vmap(one, in_axes=(None, 0, None)))(
        baked.dynamic_leaves(b.params), keys, jnp.asarray(2))
    assert len(calls) == 1, len(calls)
    assert "cond" in str(jaxpr)


@pytest.fixture(scope="module")
def noisy():
    sc = scenarios.load("thesis-ch3-noise", sets=("sim.t_final=1.0",))
    return scenarios.build(sc, record=("fa_hat", "rfa"), decimate=50)


@pytest.mark.skipif(jax.device_count() < 2, reason="needs 2+ devices (JAXFTC_CPU_DEVICES)")
@pytest.mark.parametrize("B", [8, 5])
def test_sharded_batch_equals_one_device(noisy, B):
    """run_batch over every device gives each realisation the numbers of the one-device run:
    bit for bit when every device holds a multiple of 4 realisations (full AVX2 vectors, as
    on one device); for an odd batch (padded, then trimmed) a realisation in a vector's tail
    may differ by FMA contraction only (see test_cuts_and_sharding_change_no_arithmetic)."""
    keys = realisation_keys(jax.random.key(5), np.arange(B))
    a, ta = run_batch(noisy.params, keys, noisy.spec, chunks=2)
    b, tb = run_batch(noisy.params, keys, noisy.spec, chunks=2, shard=False)
    assert ta["devices"] == jax.device_count() and tb["devices"] == 1
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        assert x.shape == y.shape and x.shape[0] == B
        if B % (4 * jax.device_count()) == 0:
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        else:
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12, atol=1e-12)


def test_padding_helpers():
    sh = sharding.batch_sharding()
    if sh is None:
        assert sharding.padded_size(5, None) == 5
    else:
        d = sh.mesh.size
        assert sharding.padded_size(5, sh) == -(-5 // d) * d
    x = np.arange(6.0).reshape(3, 2)
    np.testing.assert_array_equal(sharding.pad_leading(x, 5)[3:], [[4.0, 5.0], [4.0, 5.0]])
    with pytest.raises(ValueError, match="larger than the padded size"):
        sharding.pad_leading(x, 2)


def test_float32_draws_only_on_request(noisy):
    """Default draws are today's float64 stream; sim.draws = "float32" is another stream of
    the same distribution (same sigma: the 10 held noise samples' spread matches)."""
    assert noisy.spec.draws == "float64"
    assert "draws" not in repr(noisy.spec)  # the chunk fingerprints see the default spec only
    sc32 = scenarios.load("thesis-ch3-noise", sets=("sim.t_final=1.0", 'sim.draws="float32"'))
    b32 = scenarios.build(sc32)
    assert b32.spec.draws == "float32"
    from jaxftc.simulate.driver import _draws

    keys = realisation_keys(jax.random.key(0), np.arange(400))
    blocks = jnp.arange(10)

    def draw(spec, k):
        return jax.vmap(lambda b: _draws(noisy.params, spec, k, b, 1)[0])(blocks)

    n64 = np.asarray(jax.vmap(lambda k: draw(noisy.spec, k))(keys))
    n32 = np.asarray(jax.vmap(lambda k: draw(b32.spec, k))(keys))
    assert n64.dtype == n32.dtype == np.float64
    assert not np.array_equal(n64, n32)
    sigma = np.asarray(noisy.params.noise.sigma)
    for n in (n64, n32):  # 4000 samples per output: the spread within 5 %
        np.testing.assert_allclose(n.reshape(-1, sigma.size).std(axis=0), sigma, rtol=0.05)


def test_bad_draws_refused():
    from jaxftc.scenarios import ScenarioError

    with pytest.raises(ScenarioError, match="sim.draws"):
        scenarios.build(scenarios.load("thesis-ch3", sets=('sim.draws="float16"',)))


def test_runtime_settings_from_the_environment():
    """JAXFTC_CPU_DEVICES and JAXFTC_COMPILE_CACHE set JAX up before it starts; bad values are
    refused with the variable's name."""
    code = ("import jaxftc, jax; print(jax.device_count('cpu'), "
            "jax.config.jax_compilation_cache_dir, jax.config.jax_enable_x64)")
    env = {**os.environ, "JAXFTC_CPU_DEVICES": "3", "JAXFTC_COMPILE_CACHE": "off"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["3", "None", "True"]
    env = {**os.environ, "JAXFTC_CPU_DEVICES": "zero"}
    # a bad value: the import warns, naming it, and uses the defaults; the command refuses it
    r = subprocess.run([sys.executable, "-c", "import jaxftc"], capture_output=True, text=True,
                       env=env, timeout=120)
    assert r.returncode == 0 and "JAXFTC_CPU_DEVICES" in r.stderr and "defaults" in r.stderr
    r = subprocess.run([sys.executable, "-m", "jaxftc", "list"], capture_output=True,
                       text=True, env=env, timeout=120)
    assert r.returncode == 2 and "jaxftc: error: JAXFTC_CPU_DEVICES" in r.stderr


def test_vector_width_from_the_machine(tmp_path):
    """512-bit vectors where the CPU has AVX-512 (its flags), XLA's default elsewhere;
    JAXFTC_VECTOR_WIDTH overrides, a user's --xla_cpu_prefer_vector_width is kept, a bad value
    is refused naming the variable, before JAX is imported."""
    from jaxftc import runtime

    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 fma avx512f avx512dq\n")
    assert runtime.cpu_has_avx512(str(info))
    info.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 fma avx512_vnni_x\n")
    assert not runtime.cpu_has_avx512(str(info))
    assert not runtime.cpu_has_avx512(str(tmp_path / "missing"))
    assert runtime.vector_width("", "", avx512=True) == (512, "avx512")
    assert runtime.vector_width("auto", "", avx512=False) == (None, "default")
    assert runtime.vector_width("256", "", avx512=True) == (256, "JAXFTC_VECTOR_WIDTH")
    assert runtime.vector_width(" 512 ", "--foo", avx512=False) == (512, "JAXFTC_VECTOR_WIDTH")
    flags = "--xla_cpu_prefer_vector_width=128 --foo"
    assert runtime.vector_width("512", flags, avx512=True) == (128, "XLA_FLAGS")
    for bad in ("128", "wide", "5.12e2"):
        with pytest.raises(ValueError, match="JAXFTC_VECTOR_WIDTH must be 256, 512 or auto"):
            runtime.vector_width(bad, "", avx512=True)
    code = ("import os, sys, jaxftc; from jaxftc import runtime; runtime.configure(); "
            "print(os.environ.get('XLA_FLAGS'), runtime.SETTINGS['vector_width'], "
            "'jax' in sys.modules)")
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXFTC_VECTOR_WIDTH")}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env={**env, "JAXFTC_VECTOR_WIDTH": "256", "XLA_FLAGS": "--foo"},
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["--foo", "--xla_cpu_prefer_vector_width=256", "256", "False"]
    bad = {**env, "JAXFTC_VECTOR_WIDTH": "1024"}
    r = subprocess.run([sys.executable, "-c", "import jaxftc; from jaxftc import runtime; "
                        "print(runtime.SETTINGS['vector_width_source'])"], capture_output=True,
                       text=True, env=bad, timeout=120)
    # the import warns, naming it, and uses auto; the command refuses it with exit 2
    assert r.returncode == 0 and "JAXFTC_VECTOR_WIDTH" in r.stderr
    assert r.stdout.split() in (["avx512"], ["default"])
    r = subprocess.run([sys.executable, "-m", "jaxftc", "list"], capture_output=True,
                       text=True, env=bad, timeout=120)
    assert r.returncode == 2 and "jaxftc: error: JAXFTC_VECTOR_WIDTH" in r.stderr
    rep = runtime.report()
    assert rep["vector_width"] in (None, 128, 256, 512) and "vector_width_source" in rep


@pytest.mark.parametrize("name", ["thesis-ch3-noise", "arm-ftc1"])
def test_ekf_step_has_no_libm_call(name):
    """The EKF/GLR's filter step (its autodiff Jacobians of the plant included), batched, has
    no sine/cosine op in its optimised HLO: the plants' trigonometry is jaxftc.trig's."""
    from jaxftc.detectors import ekf
    from jaxftc.detectors import run as detectors

    b = scenarios.build(scenarios.load(name, sets=("sim.t_final=1.0",)))
    p, m = b.params, b.params.model.m
    ep = detectors.make_params(p, b.spec)
    cfg = ekf.EKFConfig(0.01, 1, p.current.mapping == "force")

    def step(s, P, u, y):
        up = ekf.update(ep, s, P, y)
        return ekf.predict(ep, cfg, up["s"], up["P"], u)

    B = 8
    s0 = jnp.broadcast_to(jnp.concatenate([p.x0, jnp.ones(m)]), (B, 3 * m))
    args = (s0, jnp.broadcast_to(jnp.eye(3 * m), (B, 3 * m, 3 * m)), jnp.ones((B, m)),
            0.1 * jnp.ones((B, 2 * m)))
    txt = jax.jit(jax.vmap(step)).lower(*args).compile().as_text()
    assert not re.search(r"\b(?:sine|cosine|tan)\(", txt)
    assert "round-nearest-even(" in txt  # the sincos reductions are there
