"""Cost of the EKF + GLR detector: realisation-steps per second with the detector on and off.

Usage::

    python benchmarks/glr_cost.py [--runs 100] [--t-final 55] [--repeats 3] [--json FILE]

One batch of ``--runs`` fault-free ``thesis-ch3-noise`` realisations of ``--t-final`` s through
the detector's driver (:func:`jaxftc.detectors.run.run_batch`): ``on`` with the detector
(stride 1: a candidate onset every hold), ``off`` the same driver with ``enabled=False`` (the
closed loop alone), and ``on, stride 2``. Each compiled once, then run interleaved
(off, on, on-stride-2, off, on, ...) ``--repeats`` times; the best of each is reported, with
the load average before and after (other processes on the machine slow every run alike only
when they are steady: say so when quoting).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--t-final", type=float, default=55.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)

    import jax
    import numpy as np

    from jaxftc import montecarlo as mc
    from jaxftc import scenarios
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
    for _ in range(a.repeats):
        for k, su in setups.items():
            _, _, rs = R.run_batch(pb, su.ep, keys, su.ds, pa)
            runs[k].append(rs)
    load1 = os.getloadavg()
    best = {k: min(v) for k, v in runs.items()}
    out = {"runs": a.runs, "t_final": a.t_final, "steps": steps, "run_s": runs,
           "best_s": best, "steps_per_s": {k: steps / v for k, v in best.items()},
           "cost_vs_off": {k: best[k] / best["off"] for k in best}, "compile_s": compile_s,
           "loadavg_before": load0, "loadavg_after": load1, "cpus": os.cpu_count(),
           "device": str(jax.devices()[0])}
    for k in cases:
        print(f"{k:<11} best {best[k]:7.2f} s of {[round(x, 2) for x in runs[k]]}: "
              f"{steps / best[k]:.3g} realisation-steps/s, {best[k] / best['off']:.2f}x off")
    print(f"load average before {load0}, after {load1} ({os.cpu_count()} CPUs)")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
