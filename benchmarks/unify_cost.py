"""Cost of the watching loop before and after it moved onto the one scan driver (issue 30):
the EKF + GLR bank as the loop's monitor (this tree) against the detector's block scan of its
own (a checkout of the commit before, ``--old``).

Usage::

    git worktree add --detach /tmp/old 7fc932d
    python benchmarks/unify_cost.py --old /tmp/old [--runs 32] [--t-final 20] [--repeats 3]
        [--json FILE]

Two worker processes, one per tree (``PYTHONPATH``), each sets up ``--runs`` fault-free
``thesis-ch3-noise`` realisations of ``--t-final`` s as the GLR study runs them
(:func:`jaxftc.detectors.study.setup`, window ``min(20, t_final)`` s; the faults batched,
:func:`jaxftc.detectors.run.run_batch`), compiles once and then runs when told; the parent
runs them interleaved, old, new, old, new, ... ``--repeats`` times each. Reported: compile
time, every wall time, the best of each, the ratio new / old of the best and the median of
each round's ratio, the load average before and after (quote timings only with it).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import _ab

WORKER = r"""
import dataclasses, json, sys, time
import jax, numpy as np
from jaxftc import scenarios
from jaxftc import studies as mc
from jaxftc.detectors import run as R
from jaxftc.detectors import study as S
runs, tf = int(sys.argv[1]), float(sys.argv[2])
su = S.setup(scenarios.load("thesis-ch3-noise"), tf, window_s=min(20.0, tf))
proto = mc.Protocol(classes=("none",), templates=su.templates, onset=(20.0, 40.0),
                    window=(5.0, 15.0), levels=np.full(len(su.prep.channels), np.inf))
params = su.prep.built.params
keys, f, _, _, _ = mc.realisation_inputs(su.prep, proto, jax.random.key(0), np.arange(runs))
pb = dataclasses.replace(params, faults=f)
pa = dataclasses.replace(jax.tree_util.tree_map(lambda _: None, params), faults=0)
_, cs, _ = R.run_batch(pb, su.ep, keys, su.ds, pa)
print(json.dumps({"compile_s": cs, "steps": runs * su.ds.sim.n_steps}), flush=True)
for line in sys.stdin:
    t0 = time.perf_counter()
    out, _, rs = R.run_batch(pb, su.ep, keys, su.ds, pa)
    print(json.dumps({"wall_s": time.perf_counter() - t0, "run_s": rs,
                      "ok": bool(np.all(out["ok"]))}), flush=True)
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", required=True, help="a checkout of the commit before")
    ap.add_argument("--runs", type=int, default=32)
    ap.add_argument("--t-final", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)

    trees = {"old": str(Path(a.old).resolve()), "new": str(Path(__file__).resolve().parents[1])}
    load0 = os.getloadavg()
    procs, first = {}, {}
    for k, tree in trees.items():  # one at a time: the compiles do not overlap the runs
        procs[k] = subprocess.Popen(
            [sys.executable, "-c", WORKER, str(a.runs), str(a.t_final)], cwd=tree,
            env={**os.environ, "PYTHONPATH": tree}, stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, text=True)
        first[k] = json.loads(procs[k].stdout.readline())
    def ask(k, p):
        def run() -> float:
            p.stdin.write("run\n")
            p.stdin.flush()
            r = json.loads(p.stdout.readline())
            assert r["ok"], k
            return r["run_s"]
        return run

    runs = _ab.interleave({k: ask(k, p) for k, p in procs.items()}, a.repeats)
    for p in procs.values():
        p.stdin.close()
        p.wait()
    steps = first["new"]["steps"]
    out = {"runs": a.runs, "t_final": a.t_final, "steps": steps,
           "compile_s": {k: v["compile_s"] for k, v in first.items()}, "run_s": runs,
           "loadavg_before": load0, **_ab.ratio_summary(runs, "new", "old", steps)}
    return _ab.write(out, a.json)


if __name__ == "__main__":
    sys.exit(main())
