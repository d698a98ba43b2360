"""How many significant digits of the 40-run thresholds of ``thesis-ch3-noise`` survive a
last-bit change: ``jaxftc thresholds thesis-ch3-noise --runs 40 --json`` on two trees (e.g. the
commit before ``jaxftc.trig`` and this one), each with the default ISA, without FMA
(``XLA_FLAGS=--xla_cpu_max_isa=AVX``: no freedom to contract ``a * b + c``) and with the noise
PSD moved by one ulp upwards twice (``noise.psd=0.010000000000000004``: sigma 2 ulp larger).

Usage::

    python benchmarks/threshold_digits.py BASE_TREE [--json benchmarks/results-threshold-digits.json]

Prints every threshold per variant and, per channel, the relative difference and agreeing
significant digits of each variant against the base tree's default run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
NO_FMA = {"XLA_FLAGS": "--xla_cpu_max_isa=AVX"}
PSD_2ULP = ("noise.psd=0.010000000000000004",)


def run(tree: Path, env: dict, sets: tuple) -> dict:
    e = {**os.environ, "PYTHONPATH": str(tree), **env}
    if "XLA_FLAGS" not in env:
        e.pop("XLA_FLAGS", None)
    cmd = [sys.executable, "-m", "jaxftc.cli", "thresholds", "thesis-ch3-noise", "--runs", "40",
           "--json", *[x for s in sets for x in ("--set", s)]]
    r = subprocess.run(cmd, capture_output=True, text=True, env=e, cwd=tree, timeout=1800)
    if r.returncode:
        raise RuntimeError(r.stderr[-2000:])
    return json.loads(r.stdout)["thresholds"]


def digits(a: float, b: float) -> float:
    """Agreeing significant digits: ``-log10(|a - b| / |a|)`` (inf when equal)."""
    return math.inf if a == b else -math.log10(abs(a - b) / abs(a))


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("base", type=Path)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    variants = {}
    for tree_name, tree in (("base", a.base), ("this", HERE)):
        for v, env, sets in (("default", {}, ()), ("no FMA", NO_FMA, ()),
                             ("psd + 2 ulp", {}, PSD_2ULP)):
            variants[f"{tree_name}, {v}"] = run(tree, env, sets)
            print(f"{tree_name}, {v}: {variants[f'{tree_name}, {v}']}", flush=True)
    ref = variants["base, default"]
    rel = {k: {c: abs(v[c] - ref[c]) / abs(ref[c]) for c in ref} for k, v in variants.items()}
    for k, r in rel.items():
        print(f"{k:22s} " + "  ".join(f"{c} {x:.1e} ({digits(ref[c], variants[k][c]):.1f})"
                                      for c, x in r.items()))
    if a.json:
        a.json.write_text(json.dumps({"command": "jaxftc thresholds thesis-ch3-noise --runs 40",
                                      "base": str(a.base), "thresholds": variants,
                                      "rel_diff_vs_base_default": rel}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
