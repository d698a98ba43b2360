"""Throughput of the batched AUV closed loop: realisation-steps per second.

Usage::

    python benchmarks/throughput.py [--batches 1,100,1000,10000] [--t-final T]
                                    [--configs pd,ftc1] [--json FILE]

Two configurations of the thesis-ch3 scenario (AUV, zig-zag, dt = 1e-3 s, RK4):

- ``pd``: fault free, PD inverse-dynamics controller on the raw measurement, no observers
  (``loop.controller = "pd"``, ``observers = false``, ``actuator_observer = "none"``,
  ``faults = []``): the cheapest closed loop.
- ``ftc1``: the full scheme-1 loop ``thesis-ch3`` as users run it (sensor SMO, actuator SMO,
  FTC1, its four faults).

Each (configuration, batch size) runs in a fresh Python subprocess, so the peak resident set
size (``ru_maxrss``) of one does not mix with another, and goes through
:func:`jaxftc.simulate.run_batch` as the CLI does: reductions only (``decimate = 0``,
``reduce = metrics.REDUCE``, ``exceed = metrics.EXCEED``, windows of
:func:`jaxftc.metrics.reductions_for`), no trajectories. ``run_batch`` compiles ahead of time
(``lower().compile()``), so compile time and run time are reported apart. The figure of merit
is ``batch * n_steps / run_s`` (realisation-steps per second), which does not depend on the
horizon; the horizons are chosen per batch size so each run lasts a few seconds.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import time

#: default horizon (s) per batch size (batch 1: the thesis' 100 s): each run lasts >~ 2 s on
#: the 2-core CPU and the whole default benchmark takes ~5 min
DEFAULT_HORIZONS = {1: 100.0, 10: 30.0, 100: 10.0, 1000: 2.0, 10000: 0.3}

CONFIGS = {
    "pd": "thesis-ch3, faults removed, PD inverse dynamics, no observers",
    "ftc1": "thesis-ch3 as shipped: sensor + actuator SMOs, FTC1, 4 faults",
}


def default_horizon(batch: int) -> float:
    """Horizon (s) for a batch size: the table entry, else the nearest one in log scale."""
    if batch in DEFAULT_HORIZONS:
        return DEFAULT_HORIZONS[batch]
    import math

    near = min(DEFAULT_HORIZONS, key=lambda b: abs(math.log(b) - math.log(max(batch, 1))))
    return DEFAULT_HORIZONS[near]


def _maxrss_mib() -> float:
    """Peak resident set size of this process so far (MiB; Linux reports KiB)."""
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / (1024.0 * 1024.0) if sys.platform == "darwin" else r / 1024.0


def scenario(config: str) -> dict:
    """The scenario dict of a benchmark configuration."""
    from jaxftc import scenarios

    sc = scenarios.load("thesis-ch3")
    if config == "pd":
        sc = scenarios.merge(sc, {"loop": {"controller": "pd", "observers": False,
                                           "actuator_observer": "none"}})
        sc["faults"] = []
    elif config != "ftc1":
        raise ValueError(f"unknown configuration {config!r}; valid: {list(CONFIGS)}")
    return sc


def measure(config: str, batch: int, t_final: float, repeat: int = 2, seed: int = 0) -> dict:
    """Build, compile and run one configuration in this process; returns the numbers.

    ``run_batch`` is called ``repeat`` times: the first call gives ``compile_s`` and the
    first-call run time ``run_s`` (what a CLI user sees; it includes a one-off start-up cost
    of a fresh executable of ~0.1 s); later calls hit the in-memory compilation cache and give
    the steady-state ``warm_run_s`` (best of them) and its process CPU time.
    """
    t_import = time.perf_counter()
    import jax
    import numpy as np

    from jaxftc import metrics, scenarios
    from jaxftc.simulate import realisation_keys, run_batch

    import_s = time.perf_counter() - t_import
    load0 = os.getloadavg()[0]
    rss_import = _maxrss_mib()
    built = scenarios.build(scenario(config), reduce=metrics.REDUCE, exceed=metrics.EXCEED,
                            decimate=0, t_final=t_final)
    spec = built.spec
    m = built.m
    p = len(built.channels) - m
    red = metrics.reductions_for(built.fault_specs, m, p, spec.t_final)
    keys = realisation_keys(jax.random.key(seed), np.arange(batch))
    jax.block_until_ready((built.params, keys, red))
    rss_built = _maxrss_mib()
    res, timing = run_batch(built.params, keys, spec, red, chunks=1)
    ok = np.asarray(res.ok)
    rss_first = _maxrss_mib()
    warm, warm_cpu = [], []
    for _ in range(max(repeat, 1) - 1):
        c0 = time.process_time()
        res, tm = run_batch(built.params, keys, spec, red, chunks=1)
        warm_cpu.append(time.process_time() - c0)
        warm.append(tm["compile_s"] + tm["run_s"])  # compile_s: a cache hit, ~ms
    rss_peak = _maxrss_mib()
    steps = batch * spec.n_steps
    out = {
        "config": config,
        "batch": batch,
        "t_final_s": spec.t_final,
        "dt_s": spec.dt,
        "n_steps": spec.n_steps,
        "realisation_steps": steps,
        "import_s": import_s,
        "compile_s": timing["compile_s"],
        "run_s": timing["run_s"],
        "steps_per_s": steps / timing["run_s"],
        "realtime_factor": batch * spec.t_final / timing["run_s"],
        "ok_runs": int(ok.sum()),
        "maxrss_after_import_mib": rss_import,
        "maxrss_after_build_mib": rss_built,
        "maxrss_after_first_run_mib": rss_first,
        "maxrss_peak_mib": rss_peak,
        "loadavg_1min_start": load0,
        "loadavg_1min_end": os.getloadavg()[0],
        "devices": [str(d) for d in jax.devices()],
        "jaxftc_source_sha256": source_digest(),
    }
    if warm:
        i = int(np.argmin(warm))
        out.update({
            "warm_run_s": warm[i],
            "warm_cpu_s": warm_cpu[i],
            "warm_steps_per_s": steps / warm[i],
            "warm_us_per_realisation_step": 1e6 * warm[i] / steps,
        })
    return out


def source_digest() -> str:
    """SHA-256 (first 16 hex digits) of the jaxftc package sources (.py, .toml), so a row of
    figures can be tied to the code it measured without version control."""
    import hashlib
    from pathlib import Path

    import jaxftc

    root = Path(jaxftc.__file__).parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*")):
        if f.suffix in (".py", ".toml") and f.is_file():
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def environment() -> dict:
    """Machine and JAX settings the numbers depend on."""
    import jax
    import jaxlib

    import jaxftc

    return {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "affinity_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
        else None,
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "backend": jax.default_backend(),
        "device_count": jax.device_count(),
        "devices": [str(d) for d in jax.devices()],
        "x64": bool(jax.config.jax_enable_x64),
        "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
        "JAX_PLATFORMS": os.environ.get("JAX_PLATFORMS", ""),
        "jaxftc": jaxftc.__version__,
        "jaxftc_source_sha256": source_digest(),
        "loadavg_at_start": list(os.getloadavg()),
    }


def _child(config: str, batch: int, t_final: float, repeat: int, timeout: float) -> dict:
    """Run :func:`measure` in a fresh interpreter (so ``ru_maxrss`` is this row's own)."""
    cmd = [sys.executable, os.path.abspath(__file__), "--_child", config, str(batch),
           repr(t_final), str(repeat)]
    t0 = time.perf_counter()
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return {"config": config, "batch": batch, "t_final_s": t_final,
                "error": f"timed out after {timeout:.0f} s"}
    wall = time.perf_counter() - t0
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode != 0 or not lines:
        tail = (out.stderr or out.stdout).strip().splitlines()[-5:]
        return {"config": config, "batch": batch, "t_final_s": t_final,
                "error": f"exit {out.returncode}: " + " | ".join(tail)}
    row = json.loads(lines[-1])
    row["process_wall_s"] = wall
    return row


def table(rows: list[dict]) -> str:
    """Markdown table of the results."""
    head = ("| config | batch | horizon (s) | realisation-steps | compile (s) | run, 1st (s) "
            "| run, warm (s) | steps/s, 1st | steps/s, warm | us/real.-step, warm "
            "| CPU/wall, warm | peak RSS (MiB) | load avg | sources |")
    lines = [head, "|" + "---|" * 14]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['config']} | {r['batch']} | {r['t_final_s']:g} | "
                         f"error: {r['error']} |" + " |" * 10)
            continue
        if "warm_run_s" in r:
            warm = (f"{r['warm_run_s']:.2f} | {r['steps_per_s']:.3g} | "
                    f"{r['warm_steps_per_s']:.3g} | {r['warm_us_per_realisation_step']:.3g} | "
                    f"{r['warm_cpu_s'] / r['warm_run_s']:.2f}")
        else:
            warm = f"- | {r['steps_per_s']:.3g} | - | - | -"
        lines.append(
            f"| {r['config']} | {r['batch']} | {r['t_final_s']:g} | {r['realisation_steps']:.3g} "
            f"| {r['compile_s']:.2f} | {r['run_s']:.2f} | {warm} | {r['maxrss_peak_mib']:.0f} "
            f"| {r['loadavg_1min_start']:.1f}-{r['loadavg_1min_end']:.1f} "
            f"| {r['jaxftc_source_sha256'][:8]} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batches", default="1,100,1000,10000",
                    help="comma-separated batch sizes (default 1,100,1000,10000)")
    ap.add_argument("--t-final", type=float, default=None,
                    help="horizon (s) for every batch size (default: per batch size, "
                         f"{DEFAULT_HORIZONS})")
    ap.add_argument("--configs", default=",".join(CONFIGS),
                    help=f"comma-separated configurations among {list(CONFIGS)}")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    ap.add_argument("--timeout", type=float, default=600.0,
                    help="seconds allowed to one configuration's subprocess (default 600)")
    ap.add_argument("--repeat", type=int, default=2,
                    help="run_batch calls per row: the 1st gives compile and first-call run "
                         "time, the best of the others the warm run time (default 2)")
    ap.add_argument("--_child", nargs=4, metavar=("CONFIG", "BATCH", "T", "REPEAT"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args._child:
        config, batch, t_final, repeat = args._child
        print(json.dumps(measure(config, int(batch), float(t_final), int(repeat))))
        return 0

    batches = [int(b) for b in args.batches.split(",") if b.strip()]
    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    for c in configs:
        if c not in CONFIGS:
            ap.error(f"unknown configuration {c!r}; valid: {list(CONFIGS)}")
    if args.repeat < 1:
        ap.error("--repeat must be >= 1")
    if any(b < 1 for b in batches):
        ap.error("batch sizes must be >= 1")
    if args.t_final is not None and not args.t_final > 0:
        ap.error("--t-final must be > 0")

    env = environment()
    print(f"# jaxftc throughput, {env['date']}", flush=True)
    print(f"jax {env['jax']} / jaxlib {env['jaxlib']}, backend {env['backend']}, "
          f"{env['device_count']} device(s) {env['devices']}, {env['cpu_count']} CPUs "
          f"({env['affinity_cpus']} usable), x64 {env['x64']}, "
          f"XLA_FLAGS={env['XLA_FLAGS']!r}, jaxftc {env['jaxftc']} (sources "
          f"{env['jaxftc_source_sha256']}), load average {env['loadavg_at_start'][0]:.1f}",
          flush=True)
    rows = []
    t0 = time.perf_counter()
    for c in configs:
        for b in batches:
            t_final = args.t_final if args.t_final is not None else default_horizon(b)
            r = _child(c, b, t_final, args.repeat, args.timeout)
            rows.append(r)
            if "error" in r:
                print(f"  {c:5s} batch {b:6d}: {r['error']}", file=sys.stderr, flush=True)
            else:
                warm = (f", warm {r['warm_run_s']:.2f} s = {r['warm_steps_per_s']:.3g} steps/s"
                        if "warm_run_s" in r else "")
                print(f"  {c:5s} batch {b:6d} horizon {t_final:g} s: compile "
                      f"{r['compile_s']:.2f} s, run {r['run_s']:.2f} s = "
                      f"{r['steps_per_s']:.3g} steps/s{warm}, peak RSS "
                      f"{r['maxrss_peak_mib']:.0f} MiB", file=sys.stderr, flush=True)
    total = time.perf_counter() - t0
    print()
    print(table(rows))
    print(f"\n(total {total:.0f} s; steps/s = batch * n_steps / run time; compile = AOT "
          "lower + compile in run_batch; 1st = first run_batch call, warm = best later call; "
          "peak RSS = ru_maxrss of a fresh process per row; load avg = 1-min load at the row's "
          "start-end; sources = digest of the jaxftc sources the row ran)")
    digests = {r["jaxftc_source_sha256"] for r in rows if "jaxftc_source_sha256" in r}
    if len(digests) > 1:
        print(f"warning: the jaxftc sources changed during the benchmark ({len(digests)} "
              "versions, see the sources column); rows are not comparable", file=sys.stderr)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"environment": env, "configs": {c: CONFIGS[c] for c in configs},
                       "total_s": total, "results": rows}, f, indent=2)
            f.write("\n")
    return 1 if any("error" in r for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
