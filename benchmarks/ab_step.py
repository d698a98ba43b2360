"""Interleaved A/B of the closed loop's step speed between two source trees (e.g. before and
after a refactor of ``jaxftc.closedloop``).

Usage::

    python benchmarks/ab_step.py TREE_A TREE_B [--rounds 3] [--batch 64] [--t-final 2]
                                 [--scenario thesis-ch3-noise]

Each round runs one fresh subprocess per tree, A then B (interleaved, so a change of the
machine's load hits both alike), with ``PYTHONPATH=TREE`` run in ``TREE`` (the module file
it imported is printed): it builds the scenario (reductions
only, as the studies run it), compiles ``jaxftc.simulate.run_batch``'s program once, then
times 3 warm runs and keeps the best. Prints realisation-steps per second per tree (best over
the rounds), the ratio B / A and ``uptime``'s load before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = r"""
import json, sys, time, warnings
warnings.simplefilter("ignore")
import jax, numpy as np
import jaxftc
from jaxftc import metrics, scenarios
from jaxftc.simulate import realisation_keys, run_batch
name, tf, batch = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
sc = scenarios.load(name, sets=(f"sim.t_final={tf}",))
b = scenarios.build(sc, reduce=metrics.REDUCE, exceed=metrics.EXCEED, decimate=0)
red = metrics.reductions_for(b.fault_specs, b.m, len(b.channels) - b.m, b.spec.t_final)
keys = realisation_keys(jax.random.key(0), np.arange(batch))
res, tm = run_batch(b.params, keys, b.spec, red)
best = min(run_batch(b.params, keys, b.spec, red)[1]["run_s"] for _ in range(3))
print(json.dumps({"file": jaxftc.__file__, "compile_s": tm["compile_s"], "run_s": best,
                  "steps_per_s": batch * b.spec.n_steps / best}))
"""


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "?"


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--t-final", type=float, default=2.0)
    ap.add_argument("--scenario", default="thesis-ch3-noise")
    args = ap.parse_args(argv)
    print("uptime before:", _uptime())
    best: dict[str, float] = {}
    for r in range(args.rounds):
        for label, tree in (("A", args.a), ("B", args.b)):
            env = {**os.environ, "PYTHONPATH": os.path.abspath(tree)}
            # cwd = the tree: ``python -c`` puts the working directory before PYTHONPATH
            out = subprocess.run([sys.executable, "-c", CHILD, args.scenario,
                                  str(args.t_final), str(args.batch)], env=env,
                                 cwd=os.path.abspath(tree), capture_output=True, text=True,
                                 check=True)
            rec = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"round {r} {label}: {rec['steps_per_s']:.4g} steps/s (run {rec['run_s']:.3f} s,"
                  f" compile {rec['compile_s']:.1f} s) {rec['file']}", flush=True)
            best[label] = max(best.get(label, 0.0), rec["steps_per_s"])
    print(f"best A {best['A']:.4g}, B {best['B']:.4g} realisation-steps/s; B / A = "
          f"{best['B'] / best['A']:.3f}")
    print("uptime after:", _uptime())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
