"""Cost per step of the active loop (FTC1 on the EKF + GLR observer, one driver) against the
GLR-watching loop (FTC1 on the SMOs with the detector beside it, :mod:`jaxftc.detectors.run`).

Usage::

    python benchmarks/active_cost.py [--runs 16] [--t-final 20] [--repeats 3] [--json FILE] \
        [--scenario thesis-ch3-noise-active]

One batch of ``--runs`` fault-free ``thesis-ch3-noise`` realisations of ``--t-final`` s each:
``watching`` through :func:`jaxftc.detectors.run.run_batch` (the detector on), ``active``
``--scenario`` (default ``thesis-ch3-noise-active``; ``thesis-ch3-noise-active-yaw``: its
refinement and dwell in the program) through :func:`jaxftc.simulate.run_batch`. Each compiled once,
then run interleaved ``--repeats`` times; reported: the best wall time of each, the ratio
active / watching of the best, the median of each round's ratio, and the load average before
and after (quote timings only with it).
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
import time

import _ab


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=16)
    ap.add_argument("--t-final", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    ap.add_argument("--scenario", default="thesis-ch3-noise-active")
    a = ap.parse_args(argv)

    import jax
    import numpy as np

    from jaxftc import scenarios
    from jaxftc import simulate as sim
    from jaxftc.detectors import run as R
    from jaxftc.detectors import study as S

    sc = scenarios.load("thesis-ch3-noise")
    su = S.setup(sc, a.t_final, window_s=min(20.0, a.t_final))
    p = su.prep.built.params
    keys = sim.realisation_keys(jax.random.key(0), np.arange(a.runs))
    sca = copy.deepcopy(dict(scenarios.load(a.scenario)))
    sca["faults"] = []
    sca["glr"] = {**sca["glr"], "window_s": min(20.0, a.t_final)}
    ba = scenarios.build(sca, decimate=0, t_final=a.t_final)

    def watching():
        return R.run_batch(p, su.ep, keys, su.ds)

    def active():
        res, timing = sim.run_batch(ba.params, keys, ba.spec)
        return res, timing["compile_s"], timing["run_s"]

    def timed(f):
        def run() -> float:
            t0 = time.perf_counter()
            f()
            return time.perf_counter() - t0
        return run

    load0 = os.getloadavg()
    cases = {"watching": watching, "active": active}
    compile_s = {k: f()[1] for k, f in cases.items()}
    runs = _ab.interleave({k: timed(f) for k, f in cases.items()}, a.repeats)
    steps = a.runs * ba.spec.n_steps
    out = {"scenario": a.scenario, "runs": a.runs, "t_final": a.t_final, "steps": steps,
           "compile_s": compile_s, "wall_s": runs, "loadavg_before": load0,
           **_ab.ratio_summary(runs, "active", "watching", steps)}
    return _ab.write(out, a.json)


if __name__ == "__main__":
    sys.exit(main())
