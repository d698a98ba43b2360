"""Cost of the EKF + GLR detector: realisation-steps per second with the detector on and off.

Usage::

    python benchmarks/glr_cost.py [--runs 100] [--t-final 55] [--repeats 5] [--json FILE]

One batch of ``--runs`` fault-free ``thesis-ch3-noise`` realisations of ``--t-final`` s through
the detector's driver (:func:`jaxftc.detectors.run.run_batch`): ``on`` with the detector
(stride 1: a candidate onset every hold), ``off`` the same driver with ``enabled=False`` (the
closed loop alone), and ``on, stride 2``. Each compiled once, then run interleaved
(off, on, on-stride-2, off, on, ...) ``--repeats`` times; reported: the best wall time of
each and its ratio to the best ``off``, the median over rounds of each round's ratio to that
round's ``off``, and the best process CPU time (all threads) and its ratio, with the load
average before and after (other processes on the machine slow every run alike only when
they are steady: say so when quoting).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import _ab


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--t-final", type=float, default=55.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)

    import jax
    import numpy as np

    from jaxftc import scenarios
    from jaxftc import studies as mc
    from jaxftc.detectors import run as R
    from jaxftc.detectors import study as S

    sc = scenarios.load("thesis-ch3-noise")
    cases = {"off": dict(enabled=False), "on": {}, "on_stride2": dict(stride=2)}
    setups = {k: S.setup(sc, a.t_final, **v) for k, v in cases.items()}
    su0 = setups["on"]
    proto = mc.Protocol(classes=("none",), templates=su0.templates, onset=(20.0, 40.0),
                        window=(5.0, 15.0), levels=np.full(len(su0.prep.channels), np.inf))
    params = su0.prep.built.params
    keys, f, _, _, _ = mc.realisation_inputs(su0.prep, proto, jax.random.key(0),
                                             np.arange(a.runs))
    pb = dataclasses.replace(params, faults=f)
    pa = dataclasses.replace(jax.tree_util.tree_map(lambda _: None, params), faults=0)
    steps = a.runs * su0.ds.sim.n_steps
    load0 = os.getloadavg()
    compile_s, runs = {}, {k: [] for k in cases}
    for k, su in setups.items():
        _, cs, rs = R.run_batch(pb, su.ep, keys, su.ds, pa)
        compile_s[k] = cs
    cpu = {k: [] for k in cases}
    for _ in range(a.repeats):
        for k, su in setups.items():
            c0 = time.process_time()
            _, _, rs = R.run_batch(pb, su.ep, keys, su.ds, pa)
            cpu[k].append(time.process_time() - c0)
            runs[k].append(rs)
    load1 = os.getloadavg()
    best = {k: min(v) for k, v in runs.items()}
    # per round (off, on, stride 2 back to back): the ratio to that round's off run; and the
    # process CPU time (all threads), less sensitive than wall time to other jobs' load
    rounds = {k: float(np.median(np.asarray(runs[k]) / np.asarray(runs["off"]))) for k in cases}
    cpu_best = {k: min(v) for k, v in cpu.items()}
    out = {"runs": a.runs, "t_final": a.t_final, "steps": steps, "run_s": runs,
           "cpu_s": cpu, "best_s": best, "steps_per_s": {k: steps / v for k, v in best.items()},
           "cost_vs_off": {k: best[k] / best["off"] for k in best},
           "cost_vs_off_median_round": rounds,
           "cpu_vs_off": {k: cpu_best[k] / cpu_best["off"] for k in cases},
           "compile_s": compile_s, "loadavg_before": load0, "loadavg_after": load1,
           "cpus": os.cpu_count(), "device": str(jax.devices()[0])}
    for k in cases:
        print(f"{k:<11} best {best[k]:7.2f} s of {[round(x, 2) for x in runs[k]]}: "
              f"{steps / best[k]:.3g} realisation-steps/s, {best[k] / best['off']:.2f}x off "
              f"(median of rounds {rounds[k]:.2f}x; CPU time best {cpu_best[k]:.1f} s, "
              f"{cpu_best[k] / cpu_best['off']:.2f}x)")
    print(f"load average before {load0}, after {load1} ({os.cpu_count()} CPUs)")
    return _ab.write(out, a.json, show=False)


if __name__ == "__main__":
    sys.exit(main())
