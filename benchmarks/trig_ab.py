"""A/B of the vectorised trigonometry and the vector width: ``jaxftc thresholds
thesis-ch3-noise --runs R --set sim.t_final=11 --json`` in interleaved rounds, each variant in
a fresh process, best of N by run_s (realisation-steps per second of the batch's run time).

Usage::

    python benchmarks/trig_ab.py BASE_TREE [--runs 1000] [--rounds 3] [--json FILE]

Variants: ``base`` (BASE_TREE, e.g. a worktree at the commit before jaxftc.trig, with XLA's
default vector width), ``trig-256`` and ``trig-512`` (this tree, ``JAXFTC_VECTOR_WIDTH``).
Prints ``uptime`` before and after (the machine's load).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def run_one(tree: Path, runs: int, env_extra: dict) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree), **env_extra}
    env.pop("XLA_FLAGS", None)
    cmd = [sys.executable, "-m", "jaxftc.cli", "thresholds", "thesis-ch3-noise", "--runs",
           str(runs), "--set", "sim.t_final=11", "--json"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tree, timeout=1200)
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    return json.loads(r.stdout)


def _find(d, key):
    if isinstance(d, dict):
        if key in d:
            return d[key]
        for v in d.values():
            got = _find(v, key)
            if got is not None:
                return got
    return None


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("base", type=Path)
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    variants = {"base": (a.base, {}), "trig-256": (HERE, {"JAXFTC_VECTOR_WIDTH": "256"}),
                "trig-512": (HERE, {"JAXFTC_VECTOR_WIDTH": "512"})}
    print(subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    steps = a.runs * 11_000
    out: dict = {k: [] for k in variants}
    for rnd in range(a.rounds):
        for name, (tree, env) in variants.items():
            res = run_one(tree, a.runs, env)
            run_s = _find(res, "run_s")
            thr = _find(res, "thresholds")
            out[name].append({"run_s": run_s, "rate": steps / run_s, "thresholds": thr,
                              "vector_width": _find(res, "vector_width")})
            print(f"round {rnd} {name:9s} run_s {run_s:7.3f}  {steps / run_s:.3g} "
                  f"realisation-steps/s  width {_find(res, 'vector_width')}", flush=True)
    print(subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    best = {k: max(r["rate"] for r in v) for k, v in out.items()}
    for k, v in best.items():
        print(f"best {k:9s} {v:.3g} /s  x{v / best['base']:.2f} of base")
    print(f"trig-512 / trig-256: x{best['trig-512'] / best['trig-256']:.2f}")
    if a.json:
        a.json.write_text(json.dumps({"runs": a.runs, "rounds": out, "best": best}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
