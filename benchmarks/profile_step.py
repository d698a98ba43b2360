"""What the thesis-ch3-noise batch step costs once the trigonometry is vectorised (issue 26,
items 5 and 6): operation counts of the optimised program ``jaxftc thresholds`` runs, an A/B
time split, and the arithmetic limit of this CPU for that step.

Usage::

    python benchmarks/profile_step.py [--batch 1000] [--t-final 11] [--rounds 3]
                                      [--no-timings] [--json benchmarks/results-profile.json]

1. **Op counts** (independent of the machine's load): the block program of
   :func:`jaxftc.simulate.run_batch` for the threshold study of ``thesis-ch3-noise``
   (compiled for one device, ``--count-batch`` realisations), read from its optimised HLO
   (``compiled.as_text()``). Every instruction is weighted by how often it runs per block
   (the inner scan's known trip count of 100 steps, threefry's rolled 5-iteration loops; of a
   conditional only the branch traced as a ``lax.cond``'s true branch, the one the step's
   own-executor ``cond`` takes, else its largest) and by its elements (an op on
   a (B,) operand is B ops; a reduce counts its operand's elements), then divided by B and by
   the block's steps: *ops per realisation-step*. Ops are grouped by kind (arithmetic,
   transcendental, compare/select, integer/bit, conversion) and by origin, from the op's
   name stack and source frames (threefry, the bits-to-normal transform and its erf_inv, the
   draws' scaling, the current's random walk ``dc += inc``, the window reductions, the
   closed-loop RK4 step). Data movement (copies, slices, broadcasts, tuples) is not counted.
   XLA has no FMA op: LLVM forms them from multiply + add after HLO, so both count.
2. **Time split** (``--rounds``, load-sensitive: rerun on a quiet machine): the same study's
   batch (``--batch`` realisations per device, sharded over every device, ``--t-final`` s) as
   variants of its :class:`~jaxftc.simulate.SimSpec`, each pair interleaved A B A B in this
   process, best of ``--rounds`` by run time: ``stochastic=False`` (no draws) against the
   default, ``reduce=exceed=()`` (no reductions) and ``exceed=()`` (no level watch: the
   threshold study sets no levels) against the default, ``draws="float32"``
   against float64. ``uptime`` before and after.
3. **Arithmetic limit**: sustained float64 ops/s of this CPU on fused multiply/add chains over
   (B,) vectors (XLA fuses the chain into one vectorised loop; the vector width jaxftc set),
   on one device and on all; the fraction reached is ``realisation-steps/s x ops per
   realisation-step / sustained ops/s``, for the rate measured here and for the stored
   quiet-machine rate of ``results-numba.json``'s thresholds run when given.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import platform
import re
import subprocess
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jaxftc import runtime  # noqa: E402  (before JAX starts: devices, vector width)

runtime.configure()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

SCENARIO = "thesis-ch3-noise"

#: HLO opcodes by kind (data movement, control flow and parameters are not counted)
KINDS = {
    "arithmetic": ("add", "subtract", "multiply", "divide", "negate", "abs", "maximum",
                   "minimum", "sqrt", "rsqrt", "remainder", "sign"),
    "transcendental": ("exponential", "exponential-minus-one", "log", "log-plus-one", "tanh",
                       "power", "cbrt", "atan2", "erf", "sine", "cosine", "tan", "logistic"),
    "rounding": ("round-nearest-even", "round-nearest-afz", "floor", "ceil"),
    "compare/select": ("compare", "select", "clamp", "not", "is-finite"),
    "integer/bit": ("xor", "or", "and", "shift-left", "shift-right-logical",
                    "shift-right-arithmetic", "popcnt", "clz"),
    "conversion": ("convert", "bitcast-convert"),
    "reduction": ("reduce",),
}
OPCODE_KIND = {op: k for k, ops in KINDS.items() for op in ops}
#: integer add/multiply (threefry's) go to integer/bit, not to the float arithmetic
_FLOAT = re.compile(r"^(?:f16|bf16|f32|f64)\[")

#: origins, first match wins: (label, op_name substring or source function)
ORIGINS = (
    # threefry2x32's rounds: the fold_ins, and the rolled loop inside jax.random's _uniform
    ("random: threefry2x32", ("threefry", "jit(_uniform)/vmap()/while"), ()),
    ("random: erf_inv", ("erf_inv",), ()),
    ("random: bits -> normal", ("_normal", "_uniform", "random_bits", "random_wrap"), ()),
    ("draws: scaling (sigma, sqrt(q_w dt))", (), ("noise_sample", "current_increments",
                                                  "_draws")),
    ("reductions (windows, exceed)", (), ("_accumulate",)),
    ("closed-loop step: sincos (jaxftc.trig)", (), ("sincos", "_sincos64", "_sincos32",
                                                   "_kernel_sin", "_kernel_cos")),
    ("closed-loop step: the rest (RK4, observers, controller)", (), ("rk4_step", "_run_block.<locals>.step",
                                                           "_run_block.<locals>.branch")),
    ("current random walk + scan (dc += inc, t)", (), ("_run_block.<locals>.inner",
                                                       "_run_block.<locals>.time")),
)

_HEAD = re.compile(r"^(ENTRY )?%(\S+) \(.*\{$")
_INSTR = re.compile(r"^\s*(?:ROOT )?%(\S+) = (.*?) ([a-z][a-z0-9\-]*)\((.*)$")
_CALLS = re.compile(r"(calls|to_apply|body|condition)=%([\w.\-]+)")
_BRANCHES = re.compile(r"branch_computations=\{([^}]*)\}")
_TRIP = re.compile(r'known_trip_count":\{"n":"(\d+)"')
_OPNAME = re.compile(r'op_name="([^"]*)"')
_FRAME = re.compile(r"stack_frame_id=(\d+)")
_SHAPE = re.compile(r"([a-z]\w*)\[([\d,]*)\]")


def _elements(type_text: str) -> int:
    """Elements of an HLO type (a tuple: its parts summed)."""
    return sum(math.prod(int(d) for d in dims.split(",") if d) for _, dims in
               _SHAPE.findall(type_text.split("{")[0] if "(" not in type_text else type_text))


def _frames(txt: str) -> dict[int, tuple[str, ...]]:
    """``stack_frame_id -> (function names, innermost first)`` from the HLO's frame tables."""
    sec = {}
    for name in ("FunctionNames", "FileLocations", "StackFrames"):
        m = re.search(rf"^{name}\n((?:\d+ .*\n)*)", txt, re.M)
        sec[name] = dict(re.findall(r"^(\d+) (.*)$", m.group(1), re.M)) if m else {}
    fn = {k: v.strip('"') for k, v in sec["FunctionNames"].items()}
    loc = {k: re.search(r"function_name_id=(\d+)", v).group(1)
           for k, v in sec["FileLocations"].items()}
    out = {}
    for k in sec["StackFrames"]:
        names, cur, seen = [], k, set()
        while cur in sec["StackFrames"] and cur not in seen:
            seen.add(cur)
            d = sec["StackFrames"][cur]
            names.append(fn.get(loc.get(re.search(r"file_location_id=(\d+)", d).group(1)), "?"))
            # a frame's parent_frame_id is the printed id of its caller plus one (0: none)
            cur = str(int(re.search(r"parent_frame_id=(\d+)", d).group(1)) - 1)
        out[int(k)] = tuple(names)
    return out


def _origin(op_name: str, frames: tuple[str, ...]) -> str:
    for label, names, funcs in ORIGINS:
        if any(n in op_name for n in names) or any(f in frames for f in funcs):
            return label
    return "other"


def parse_hlo(txt: str) -> tuple[dict, str]:
    """``({computation: [instruction dicts]}, entry name)`` of an optimised HLO module."""
    comps: dict[str, list] = {}
    entry, cur = None, None
    for line in txt.splitlines():
        h = _HEAD.match(line)
        if h:
            cur = comps.setdefault(h.group(2), [])
            entry = h.group(2) if h.group(1) else entry
            continue
        if line.startswith("}"):
            cur = None
            continue
        m = _INSTR.match(line) if cur is not None else None
        if not m:
            continue
        name, typ, op, rest = m.groups()
        operands = re.findall(r"%([\w.\-]+)", rest.split("), ")[0])
        branches = _BRANCHES.search(rest)
        trip = _TRIP.search(rest)
        opn = _OPNAME.search(rest)
        fr = _FRAME.search(rest)
        cur.append({"name": name, "type": typ, "op": op, "operands": operands,
                    "calls": [c for _, c in _CALLS.findall(rest)],
                    "branches": ([b.strip().lstrip("%") for b in branches.group(1).split(",")]
                                 if branches else []),
                    "trip": int(trip.group(1)) if trip else None,
                    "op_name": opn.group(1) if opn else "", "frame": int(fr.group(1)) if fr else 0})
    return comps, entry


def count_ops(txt: str, batch: int, steps_per_block: int) -> dict:
    """Per realisation-step op counts of the block program's optimised HLO ``txt`` (see the
    module docstring); ``batch``: realisations per device the program was compiled for."""
    comps, entry = parse_hlo(txt)
    frames = _frames(txt)
    shapes = {i["name"]: i["type"] for c in comps.values() for i in c}

    def own_ops(comp):  # elements of counted ops in one execution of comp (nested included)
        total = 0
        for i in comps[comp]:
            if i["op"] in OPCODE_KIND:
                total += _weight(i)
            for c in i["calls"]:
                if i["op"] in ("fusion", "call"):
                    total += own_ops(c)
        return total

    def true_ops(comp):  # instructions traced in a lax.cond's true branch (branch_1_fun)
        total = 0
        for i in comps[comp]:
            br = re.findall(r"branch_(\d+)_fun", i["op_name"])
            total += bool(br) and br[-1] == "1"
            for c in i["calls"]:
                if i["op"] in ("fusion", "call"):
                    total += true_ops(c)
        return total

    def _weight(i):
        if i["op"] == "reduce":
            return _elements(shapes.get(i["operands"][0], i["type"]))
        return _elements(i["type"])

    by_kind: Counter = Counter()
    by_opcode: Counter = Counter()
    by_origin: Counter = Counter()
    by_origin_kind: dict = defaultdict(Counter)
    once: Counter = Counter()  # cost_analysis convention: every computation once, both branches
    kernels = Counter()
    visited_once: set = set()

    def walk(comp, mult, level):
        for i in comps[comp]:
            if comp not in visited_once and i["op"] in OPCODE_KIND:
                once["ops"] += _weight(i)
            if i["op"] == "fusion":
                kernels[level] += mult
            if i["op"] in OPCODE_KIND:
                w = _weight(i) * mult
                kind = OPCODE_KIND[i["op"]]
                if kind == "arithmetic" and not _FLOAT.match(i["type"]):
                    kind = "integer/bit"
                by_kind[kind] += w
                by_opcode[f"{i['op']} ({i['type'][:3].rstrip('[')})"] += w
                org = _origin(i["op_name"], frames.get(i["frame"], ()))
                by_origin[org] += w
                by_origin_kind[org][kind] += w
            if i["op"] == "while":
                body, cond = i["calls"][-1], i["calls"][0]
                trip = i["trip"] or 1  # the outer loop over blocks: once per block
                walk(body, mult * trip, "block" if i["trip"] is None else
                     "step" if trip == steps_per_block else level)
                walk(cond, mult * trip, level)
            elif i["op"] == "conditional":
                taken = max(i["branches"], key=lambda b: (true_ops(b), own_ops(b)))
                walk(taken, mult, level)
            elif i["op"] in ("fusion", "call"):
                for c in i["calls"]:
                    walk(c, mult, level)
        visited_once.add(comp)

    # the loop over blocks is the entry's while: its body runs once per block
    walk(entry, 1, "program")
    per = batch * steps_per_block
    total = sum(by_kind.values())
    return {
        "batch_per_device": batch, "steps_per_block": steps_per_block,
        "ops_per_realisation_step": total / per,
        "by_kind": {k: {"ops": v / per, "fraction": v / total} for k, v in by_kind.most_common()},
        "by_origin": {k: {"ops": v / per, "fraction": v / total,
                          "by_kind": {kk: vv / per for kk, vv in by_origin_kind[k].most_common()}}
                      for k, v in by_origin.most_common()},
        "by_opcode": {k: v / per for k, v in by_opcode.most_common()},
        "kernels_per_step": kernels["step"] / steps_per_block,
        "kernels_per_block_outside_steps": kernels["block"],
        "kernels_per_call_outside_blocks": kernels["program"],
        "hlo_ops_each_computation_once": once["ops"],
    }


# -- the study's batch ------------------------------------------------------------------------


def study_batch(batch: int, t_final: float):
    """``(params, params_axes, keys, spec, red)`` of the threshold study's first chunk of
    ``batch`` realisations (as :func:`jaxftc.studies.engine.run_chunk` runs it)."""
    from jaxftc import scenarios
    from jaxftc.studies.setup import prepare, realisation_inputs, scaled_params, settings
    from jaxftc.studies.thresholds import threshold_protocol

    sc = scenarios.load(SCENARIO, sets=(f"sim.t_final={t_final}",))
    prep = prepare(sc)
    proto = threshold_protocol(prep, float(settings(sc)["transient"]))
    params = scaled_params(prep.built.params, proto.noise_scale)
    keys, f, red, _, _ = realisation_inputs(prep, proto, jax.random.key(0), np.arange(batch))
    pb = dataclasses.replace(params, faults=f)
    pa = dataclasses.replace(jax.tree_util.tree_map(lambda _: None, params), faults=0)
    return pb, pa, keys, prep.spec, red


def variant(spec, name: str):
    """The spec of a timing variant."""
    if name == "default":
        return spec
    if name == "no-draws":
        return dataclasses.replace(spec, loop=dataclasses.replace(spec.loop, stochastic=False))
    if name == "no-reductions":
        return dataclasses.replace(spec, reduce=(), exceed=())
    if name == "no-exceed":
        return dataclasses.replace(spec, exceed=())
    if name == "draws-float32":
        return dataclasses.replace(spec, draws="float32")
    raise ValueError(name)


def block_program(batch: int, spec_name: str = "default") -> tuple[str, dict]:
    """Optimised HLO text and ``cost_analysis()`` of the block program, one device."""
    from jaxftc.simulate.batch import COMPILED, run_batch

    pb, pa, keys, spec, red = study_batch(batch, 11.0)
    before = set(COMPILED._programs)
    run_batch(pb, keys, variant(spec, spec_name), red, params_axes=pa, red_axes=0,
              shard=False, compile_only=True)
    new = [k for k in COMPILED._programs if k not in before]
    adv = COMPILED._programs[new[-1]][1].compiled
    cost = adv.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return adv.as_text(), {k: float(v) for k, v in cost.items()
                           if k in ("flops", "transcendentals", "bytes accessed")}


#: the A/B variants of :func:`time_variants`, besides the default
VARIANTS = ("no-draws", "no-reductions", "no-exceed", "draws-float32")


def variant_counts(batch: int, steps_per_block: int) -> dict:
    """Ops per realisation-step and kernels of each variant's block program (what an A/B
    against the default removes)."""
    out = {}
    for name in VARIANTS:
        c = count_ops(block_program(batch, name)[0], batch, steps_per_block)
        out[name] = {k: c[k] for k in ("ops_per_realisation_step", "kernels_per_step",
                                       "kernels_per_block_outside_steps")}
        print(f"  {name:14s} {c['ops_per_realisation_step']:8.0f} ops per realisation-step, "
              f"{c['kernels_per_step']:.0f} kernels per step", flush=True)
    return out


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "?"


def time_variants(batch: int, t_final: float, rounds: int) -> dict:
    """Interleaved A/B pairs (A B A B ..., best of ``rounds``) of the study's batch."""
    from jaxftc.simulate.batch import run_batch

    n_dev = jax.device_count()
    pb, pa, keys, spec, red = study_batch(batch * n_dev, t_final)
    steps = keys.shape[0] * spec.n_steps

    def run(name):
        _, t = run_batch(pb, keys, variant(spec, name), red, params_axes=pa, red_axes=0)
        return t

    out = {}
    for a, b in (("default", v) for v in VARIANTS):
        for v in (a, b):
            if v not in out:
                out[v] = {"compile_s": run(v)["compile_s"], "run_s": []}
        for _ in range(rounds):
            for v in (a, b):
                out[v]["run_s"].append(run(v)["run_s"])
    for v in out.values():
        v["best_run_s"] = min(v["run_s"])
        v["realisation_steps_per_s"] = steps / v["best_run_s"]
    d = out["default"]["best_run_s"]
    split = {f"{v} / default run time": out[v]["best_run_s"] / d for v in out if v != "default"}
    split["draws share (1 - no-draws/default)"] = 1 - out["no-draws"]["best_run_s"] / d
    split["reductions share (1 - no-reductions/default)"] = \
        1 - out["no-reductions"]["best_run_s"] / d
    return {"realisations": int(keys.shape[0]), "devices": n_dev, "t_final": t_final,
            "steps": spec.n_steps, "rounds": rounds, "variants": out, "split": split}


# -- the arithmetic limit ---------------------------------------------------------------------


def sustained_ops(batch: int, iters: int = 2000, chains: int = 8, depth: int = 16,
                  shard: bool = True, repeats: int = 30, fma: bool = True) -> dict:
    """Sustained float64 ops/s of fused multiply/add chains on (B,) vectors: ``chains``
    independent vectors, each ``depth`` times ``x = x * a + b`` (2 ops: LLVM makes it one FMA;
    ``fma=False``: ``x = (x + b) * a``, 2 ops, 2 instructions) and once ``x * c - x * a``
    per iteration of a ``fori_loop`` of ``iters`` (so XLA keeps one fused, vectorised kernel
    per chain and iteration). ``batch`` per device; best of ``repeats`` (short runs: the best
    one catches the CPU free on a loaded machine)."""
    from jaxftc.sharding import batch_sharding

    sh = batch_sharding(shard)
    n = batch * (sh.mesh.size if sh is not None else 1)
    a, b, c = 0.999999, 1e-7, 1.0000001

    def body(_, xs):
        out = []
        for x in xs:
            for _ in range(depth):
                x = x * a + b if fma else (x + b) * a
            out.append(x * c - x * a)
        return tuple(out)

    f = jax.jit(lambda xs: jax.lax.fori_loop(0, iters, body, xs))
    xs = tuple(jnp.full((n,), 1.0 + 0.01 * k) for k in range(chains))
    if sh is not None:
        xs = tuple(jax.device_put(x, sh) for x in xs)
    jax.block_until_ready(f(xs))
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(xs))
        best = min(best, time.perf_counter() - t0)
    ops = iters * chains * n * (2 * depth + 3)
    form = "x*a+b" if fma else "(x+b)*a"
    return {"ops_per_s": ops / best, "devices": 1 if sh is None else sh.mesh.size,
            "batch_per_device": batch, "ops": ops, "best_s": best, "fma": fma,
            "chain": f"{chains} chains x ({depth} x ({form}) + x*c - x*a) per iteration"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=1000, help="realisations per device (timing)")
    ap.add_argument("--count-batch", type=int, default=64,
                    help="realisations the op-count program is compiled for")
    ap.add_argument("--t-final", type=float, default=11.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--no-timings", action="store_true", help="op counts only")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)

    load0 = uptime()
    print("uptime:", load0, flush=True)
    txt, cost = block_program(args.count_batch)
    steps_per_block = 100
    counts = count_ops(txt, args.count_batch, steps_per_block)
    counts["cost_analysis"] = cost
    counts["cost_analysis_flops_per_realisation"] = cost.get("flops", math.nan) / args.count_batch
    opr = counts["ops_per_realisation_step"]
    print(f"ops per realisation-step: {opr:.0f}; kernels per step "
          f"{counts['kernels_per_step']:.0f}")
    for k, v in counts["by_kind"].items():
        print(f"  {k:16s} {v['ops']:8.1f}  {100 * v['fraction']:5.1f} %")
    for k, v in counts["by_origin"].items():
        print(f"  {k:46s} {v['ops']:8.1f}  {100 * v['fraction']:5.1f} %")
    counts["variants"] = variant_counts(args.count_batch, steps_per_block)
    out = {"scenario": SCENARIO, "date": datetime.datetime.now(datetime.UTC).isoformat(
        timespec="seconds"), "machine": {"cpu": _cpu_name(), "cores": os.cpu_count(),
                                        "python": platform.python_version(),
                                        "jax": jax.__version__, **runtime.report()},
           "command": "python benchmarks/profile_step.py " + " ".join(argv or sys.argv[1:]),
           "counts": counts}
    if not args.no_timings:
        tv = time_variants(args.batch, args.t_final, args.rounds)
        out["timings"] = tv
        for k, v in tv["variants"].items():
            print(f"  {k:14s} best run {v['best_run_s']:.3f} s  "
                  f"{v['realisation_steps_per_s']:.3g} realisation-steps/s", flush=True)
        for k, v in tv["split"].items():
            print(f"  {k}: {v:.3f}")
        lim = {"one_device": sustained_ops(args.batch, shard=False),
               "all_devices": sustained_ops(args.batch, shard=True),
               "one_device_no_fma": sustained_ops(args.batch, shard=False, fma=False),
               "all_devices_no_fma": sustained_ops(args.batch, shard=True, fma=False)}
        rate = tv["variants"]["default"]["realisation_steps_per_s"]
        lim["fraction_reached_here"] = rate * opr / lim["all_devices"]["ops_per_s"]
        lim["fraction_reached_here_no_fma"] = (rate * opr
                                               / lim["all_devices_no_fma"]["ops_per_s"])
        stored = _stored_threshold_rate()
        if stored:
            lim["stored_quiet_rate"] = stored
            lim["fraction_reached_stored_rate"] = (stored["realisation_steps_per_s"] * opr
                                                   / lim["all_devices"]["ops_per_s"])
            lim["fraction_reached_stored_rate_no_fma"] = (
                stored["realisation_steps_per_s"] * opr / lim["all_devices_no_fma"]["ops_per_s"])
        out["arithmetic_limit"] = lim
        print(f"sustained {lim['all_devices']['ops_per_s']:.3g} ops/s all devices "
              f"({lim['one_device']['ops_per_s']:.3g} one); fraction reached "
              f"{lim['fraction_reached_here']:.3f}")
    load1 = uptime()
    print("uptime:", load1)
    out["load"] = {"before": load0, "after": load1,
                   "loadavg_1min": [_load1(load0), _load1(load1)]}
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


def _load1(up: str) -> float:
    m = re.search(r"load average: ([\d.]+)", up)
    return float(m.group(1)) if m else math.nan


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _stored_threshold_rate() -> dict | None:
    """The best all-device jaxftc rate of ``results-numba.json`` (``numba_compare --json``,
    the same step on a quiet machine), if stored."""
    p = ROOT / "benchmarks" / "results-numba.json"
    try:
        d = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    rows = [r for r in d.get("results", []) if r["impl"].startswith("jaxftc:")
            and r.get("devices", r.get("jax_devices")) == max(
                x.get("devices", x.get("jax_devices", 0)) for x in d["results"]
                if x["impl"].startswith("jaxftc:"))]
    if not rows:
        return None
    r = max(rows, key=lambda r: r["steps_per_s"])
    return {"realisation_steps_per_s": float(r["steps_per_s"]), "impl": r["impl"],
            "batch": r["batch"], "source": "benchmarks/results-numba.json",
            "date": d["environment"]["date"]}


if __name__ == "__main__":
    sys.exit(main())
