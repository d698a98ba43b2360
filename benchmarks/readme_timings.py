"""The README's "Python in ten lines" timings: importing, building, the first `simulate_jit`
call (compile + run) and a second call with another key, in a fresh process with the
compilation cache off; best of ``--repeat`` processes, written as JSON with the machine, the
date and the load (``benchmarks/results-readme-timings.json``; benchmarks/docfigures.py
checks the README's figures against it).

    python benchmarks/readme_timings.py --repeat 3 --json benchmarks/results-readme-timings.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys

CHILD = r"""
import time, json
t0 = time.perf_counter()
import jax
t_jax = time.perf_counter()
import jaxftc
from jaxftc import scenarios, runtime
from jaxftc.simulate import simulate_jit
runtime.watch_cache()
t1 = time.perf_counter()
sc = scenarios.load("thesis-ch3", sets=("gains.rho2=0.8",))
b = scenarios.build(sc, record=("e", "fa", "fa_hat"), decimate=100)
t2 = time.perf_counter()
r = simulate_jit(b.params, jax.random.key(0), b.spec)
jax.block_until_ready(r.traj)
t3 = time.perf_counter()
r2 = simulate_jit(b.params, jax.random.key(1), b.spec)
jax.block_until_ready(r2.traj)
t4 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "jax_import_s": t_jax - t0, "build_s": t2 - t1,
                  "first_call_s": t3 - t2, "second_call_s": t4 - t3,
                  "xla_compile_s": runtime.cache_stats()["xla_compile_s"],
                  "fa_hat_end": [float(x) for x in r.traj["fa_hat"][-1]]}))
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", default=None, help="write the result here")
    args = ap.parse_args(argv)
    env = {**os.environ, "JAXFTC_COMPILE_CACHE": "off"}
    runs = []
    for _ in range(args.repeat):
        la0 = os.getloadavg()[0]
        out = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True,
                             text=True, check=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        r["loadavg_1min"] = [la0, os.getloadavg()[0]]
        runs.append(r)
        print(json.dumps(r))
    keys = ("import_s", "jax_import_s", "build_s", "first_call_s", "second_call_s",
            "xla_compile_s")
    best = {k: min(r[k] for r in runs) for k in keys}
    res = {"what": "README 'Python in ten lines': thesis-ch3, 100 s at dt = 1e-3, one key",
           "command": "python benchmarks/readme_timings.py --repeat 3 --json "
                      "benchmarks/results-readme-timings.json",
           "machine": f"{platform.machine()}, {os.cpu_count()} cores (shared)",
           "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%MZ"),
           "loadavg_1min": [min(r["loadavg_1min"][0] for r in runs),
                            max(r["loadavg_1min"][1] for r in runs)],
           "best": best, "runs": runs}
    print(json.dumps(best))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
