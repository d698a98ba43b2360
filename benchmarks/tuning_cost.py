"""Cost of the tuning gradient: forward pass vs forward mode vs reverse mode (issue 7).

Usage::

    python benchmarks/tuning_cost.py [--scenario thesis-ch3-noise] [--t-final 5] [--batch 4] [--unbaked]
        [--params K0,K1,rho1,rho2] [--repeat 2] [--plain-reverse-t 0.5]
        [--memory-horizons 10,50,100] [--json FILE]

Measured on the loss of :mod:`jaxftc.tuning` (the default loss, the scenario's faults
compressed in time by ``t_final / 100`` so every term is active) over a batch of realisations:

- ``forward``: the loss alone (one forward pass of the batch);
- ``jvp1``: one ``jax.jvp`` direction (the cost of one column of forward mode);
- ``jacfwd``: the full gradient by forward mode (``jvp`` vmapped over the ``D`` directions of
  the unconstrained parameters), :func:`jaxftc.tuning.value_and_grad` ``mode="forward"``;
- ``reverse_ckpt``: ``jax.grad`` with ``jax.checkpoint`` around every scan block
  (``hold_steps`` RK4 steps), ``mode="reverse"``;
- ``reverse_plain``: ``jax.grad`` without checkpointing, on a shorter horizon
  (``--plain-reverse-t``) with its own forward baseline (it stores every step's residuals).

Each program is compiled ahead of time (``lower().compile()``: compile time apart), warmed up,
then run in ``--repeat`` interleaved rounds (every mode once per round, so a change of load on
a shared machine hits all modes alike); the minimum and the median wall time are reported. The process CPU
time of each call (all threads) is recorded too: its ratios show the work, independent of how
many cores the shared machine leaves free. Memory: the XLA buffer assignment of each compiled program (``memory_analysis()``: temporaries +
arguments + outputs, the peak the program needs) at every horizon of ``--memory-horizons``
(compiled only, not run), and the process' peak resident set size.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import sys
import time


def _mem(compiled) -> dict:
    try:
        ma = compiled.memory_analysis()
    except Exception as e:  # noqa: BLE001 - backend without memory analysis
        return {"error": str(e)}
    if ma is None:
        return {"error": "no memory analysis on this backend"}
    out = {k: int(getattr(ma, k, 0)) for k in ("temp_size_in_bytes", "argument_size_in_bytes",
                                               "output_size_in_bytes")}
    out["total_mib"] = sum(out.values()) / 2**20
    return out


def _time(fn, repeat: int, cpu: list | None = None) -> float:
    """Minimum wall time of ``repeat`` calls; appends each call's process CPU time (all
    threads) to ``cpu`` when given."""
    import jax

    best = float("inf")
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
        if cpu is not None:
            cpu.append(time.process_time() - c0)
    return best


def compressed(name: str, t_final: float) -> dict:
    """The scenario with its faults scaled in time by ``t_final / (its horizon)``."""
    from jaxftc import scenarios, tuning
    from jaxftc.scenarios.schema import section

    sc = scenarios.load(name)
    factor = t_final / float(section(sc, "sim")["t_final"])
    sc["faults"] = tuning.compress_faults(sc.get("faults", []), factor)
    return sc


def programs(prob, keys, plain: bool = False, baked: bool = True):
    """{mode: (jitted, lower_args, static_kwargs, call_args)} for a problem and keys.

    ``baked`` (default, what ``jaxftc tune`` runs): the scenario's numbers are a static
    :class:`~jaxftc.simulate.Baked` (``Problem.baked``), so the untuned ones are program
    constants; ``baked=False``: every number is a program input (the measurement before the
    baking). ``call_args`` are the arguments of the compiled program (static ones dropped)."""
    import jax
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree

    from jaxftc import tuning
    from jaxftc.tuning import losses

    u = tuning.canonical(prob.u0())
    params = prob.baked if baked else prob.params
    st = {"spec": prob.spec, "pz": prob.pz, "w": prob.weights}
    flat, unravel = ravel_pytree(u)
    stat = ("spec", "pz", "w") + (("params",) if baked else ())

    def entry(fn, lead, static_extra=None):
        """(jitted fn, args to lower, static kwargs, args of the compiled call)"""
        tail = (keys, prob.red, prob.data)
        kw = {**st, **(static_extra or {})}
        if baked:
            return (fn, (*lead, params, *tail), kw, (*lead, *tail))
        return (fn, (*lead, params, *tail), kw, (*lead, params, *tail))

    def jvp1(v, t, params, keys, red, data, spec, pz, w):
        def f(x):
            return losses._loss_vector(unravel(x), params, keys, red, data, spec, pz, w,
                                       False)[0]

        return jax.jvp(f, (v,), (t,))

    def rev_plain(u, params, keys, red, data, spec, pz, w):
        def f(u_):
            vec, _ = losses._loss_vector(u_, params, keys, red, data, spec, pz, w, False)
            return vec[0]

        return jax.value_and_grad(f)(u)

    out = {
        "forward": entry(jax.jit(losses._loss_vector, static_argnames=(*stat, "checkpoint")),
                         (u,), {"checkpoint": False}),
    }
    if plain:
        out["reverse_plain"] = entry(jax.jit(rev_plain, static_argnames=stat), (u,))
        return out
    t = jnp.zeros_like(flat).at[0].set(1.0)
    out["jvp1"] = entry(jax.jit(jvp1, static_argnames=stat), (flat, t))
    out["jacfwd"] = entry(jax.jit(losses._fwd, static_argnames=stat), (u,))
    out["reverse_ckpt"] = entry(jax.jit(losses._rev, static_argnames=stat), (u,))
    return out


def run(name: str, t_final: float, batch: int, params: tuple[str, ...], repeat: int,
        plain_t: float, mem_horizons: list[float], only: set[str] | None = None,
        baked: bool = True) -> dict:
    import jax
    import numpy as np

    from jaxftc import tuning

    res: dict = {"scenario": name, "t_final": t_final, "batch": batch, "params": list(params),
                 "repeat": repeat, "baked": baked}
    prob = tuning.make_problem(compressed(name, t_final), params=params, t_final=t_final)
    keys = prob.keys(0, batch)
    res["directions"] = int(sum(v.size for v in prob.u0().values()))
    res["n_steps"] = prob.spec.n_steps
    timing: dict = {}
    compiled = {}
    for mode, (fn, args, st, cargs) in programs(prob, keys, baked=baked).items():
        if only and mode not in only and mode != "forward":
            continue
        t0 = time.perf_counter()
        compiled[mode] = (fn.lower(*args, **st).compile(), cargs)
        timing[mode] = {"compile_s": time.perf_counter() - t0, "runs_s": [], "cpu_s": [],
                        "memory": _mem(compiled[mode][0])}
        jax.block_until_ready(compiled[mode][0](*cargs))  # warm up
    # interleaved rounds: a load change on a shared machine hits every mode alike
    for _ in range(repeat):
        for mode, (c, args) in compiled.items():
            timing[mode]["runs_s"].append(_time(lambda c=c, args=args: c(*args), 1,
                                                timing[mode]["cpu_s"]))
    for v in timing.values():
        v["run_s"] = min(v["runs_s"])
        v["median_s"] = float(np.median(v["runs_s"]))
        v["cpu_min_s"] = min(v["cpu_s"])
    f, fm = timing["forward"]["run_s"], timing["forward"]["median_s"]
    fc = timing["forward"]["cpu_min_s"]
    for mode, v in timing.items():
        v["ratio_to_forward"] = v["run_s"] / f
        v["median_ratio_to_forward"] = v["median_s"] / fm
        v["cpu_ratio_to_forward"] = v["cpu_min_s"] / fc
        print(f"{mode:14s} compile {v['compile_s']:7.1f} s  run min {v['run_s']:8.3f} s "
              f"median {v['median_s']:8.3f} s  ratio {v['ratio_to_forward']:6.2f} (median "
              f"{v['median_ratio_to_forward']:6.2f}; CPU time {v['cpu_ratio_to_forward']:6.2f})"
              f"  mem "
              f"{v['memory'].get('total_mib', float('nan')):8.2f} MiB", file=sys.stderr,
              flush=True)
    res["timing"] = timing
    if plain_t > 0 and (not only or "reverse_plain" in only):
        pp = tuning.make_problem(compressed(name, plain_t), params=params, t_final=plain_t)
        pk = pp.keys(0, batch)
        pt: dict = {"t_final": plain_t}
        for mode, (fn, args, st, cargs) in programs(pp, pk, plain=True, baked=baked).items():
            t0 = time.perf_counter()
            c = fn.lower(*args, **st).compile()
            comp = time.perf_counter() - t0
            pt[mode] = {"compile_s": comp, "run_s": _time(lambda c=c, a=cargs: c(*a),
                                                          repeat), "memory": _mem(c)}
            print(f"{mode:14s} (t {plain_t} s) compile {comp:7.1f} s run "
                  f"{pt[mode]['run_s']:8.3f} s", file=sys.stderr, flush=True)
        pt["ratio_to_forward"] = pt["reverse_plain"]["run_s"] / pt["forward"]["run_s"]
        res["reverse_plain"] = pt
    mem: dict = {}
    for h in mem_horizons:
        ph = tuning.make_problem(compressed(name, h), params=params, t_final=h)
        hk = ph.keys(0, batch)
        mem[str(h)] = {}
        for mode, (fn, args, st, _) in programs(ph, hk, baked=baked).items():
            if mode == "jvp1" or (only and mode not in only and mode != "forward"):
                continue
            mem[str(h)][mode] = _mem(fn.lower(*args, **st).compile())
            print(f"memory t {h:6.1f} s {mode:14s} "
                  f"{mem[str(h)][mode].get('total_mib', float('nan')):9.2f} MiB",
                  file=sys.stderr, flush=True)
    res["memory_by_horizon"] = mem
    res["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="thesis-ch3-noise")
    ap.add_argument("--t-final", type=float, default=5.0)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--params", default="K0,K1,rho1,rho2")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--plain-reverse-t", type=float, default=0.5,
                    help="horizon (s) of the un-checkpointed reverse run (0: skip)")
    ap.add_argument("--memory-horizons", default="10,50,100")
    ap.add_argument("--only", default="", help="comma list of modes to run (default all)")
    ap.add_argument("--unbaked", action="store_true",
                    help="every scenario number a program input (before the baking); default: "
                         "the untuned numbers baked in as constants, as jaxftc tune runs")
    ap.add_argument("--json", metavar="FILE", default=None)
    args = ap.parse_args(argv)

    import jax

    import jaxftc  # noqa: F401  (float64)
    from jaxftc import tuning

    params = tuning.parse_params(args.params)
    mh = [float(x) for x in args.memory_horizons.split(",") if x.strip()]
    only = {x.strip() for x in args.only.split(",") if x.strip()} or None
    res = run(args.scenario, args.t_final, args.batch, params, args.repeat,
              args.plain_reverse_t, mh, only, baked=not args.unbaked)
    res["machine"] = {"platform": platform.platform(), "cpus": os.cpu_count(),
                      "jax": jax.__version__, "device": str(jax.devices()[0]),
                      "loadavg": os.getloadavg(),
                      "date": datetime.datetime.now().isoformat(timespec="seconds")}
    text = json.dumps(res, indent=2)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
