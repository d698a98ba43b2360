"""End-to-end wall time of the thesis' Monte Carlo study and of a 10,000-run threshold sweep.

What a user waits for, measured from outside: each study runs as the CLI command a user types,
in a fresh process (import, scenario build, compilation, the chunks, the summary):

- ``thesis``: ``jaxftc confusion thesis-ch3-noise --runs-per-class 40`` — the thesis' full
  study: thresholds from 40 fault-free runs of 100 s (Table 3.1) plus the isolation batch of
  5 classes x 40 runs of 60 s (Table 3.2 shape): 4e6 + 1.2e7 = 1.6e7 closed-loop steps.
- ``sweep10k``: ``jaxftc thresholds thesis-ch3-noise --runs 10000`` (default chunk: 1000 per
  device) — 1e9 steps.

Usage::

    python benchmarks/thesis_study.py                  # the thesis study, cold then warm cache
    python benchmarks/thesis_study.py --studies thesis,sweep10k --json out.json
    python benchmarks/thesis_study.py --cache cold     # only the cold-cache run

Each study runs with its own persistent compilation cache (a fresh temporary folder): the
``cold`` run compiles everything (as a user's first command does), the ``warm`` run repeats
the same command and loads the programs from that cache (as every later command does).

Reported per study: wall (s) of the whole command, the command's own ``compile_s`` and
``wall_s`` (from its ``--json``), realisation-steps, realisation-steps per second of the
whole command and of its run part, the child's peak RSS (``VmHWM``) and the load average.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time

STUDIES = {
    "thesis": (["confusion", "thesis-ch3-noise", "--runs-per-class", "40"],
               40 * 100_000 + 5 * 40 * 60_000),
    "sweep10k": (["thresholds", "thesis-ch3-noise", "--runs", "10000"], 10_000 * 100_000),
}

#: the `jaxftc` command (cli.main, then cli.exit_now as the console script does), reporting
#: the process' peak RSS before it exits
_PEAK = ("import sys\nfrom jaxftc.cli import exit_now, main\nrc = main(sys.argv[1:])\n"
         "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')]\n"
         "sys.stderr.write('VMHWM_KB ' + (hwm[0].split()[1] if hwm else '0') + '\\n')\n"
         "exit_now(rc)\n")


def run_study(name: str, out_dir: str, cache_dir: str, cache: str = "cold") -> dict:
    """Run one study in a fresh process (compilation cache in ``cache_dir``) and return its
    numbers."""
    args, steps = STUDIES[name]
    out = os.path.join(out_dir, f"{name}-{cache}.nc")
    cmd = [sys.executable, "-c", _PEAK, *args, "--out", out, "--json"]
    env = {**os.environ, "JAXFTC_COMPILE_CACHE": cache_dir}
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{name} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    summary = json.loads(p.stdout[p.stdout.index("{"):p.stdout.rindex("}") + 1])
    hwm = [ln for ln in p.stderr.splitlines() if ln.startswith("VMHWM_KB")]
    compile_s = float(summary.get("compile_s", 0.0))
    inner = float(summary.get("wall_s", wall))
    rt = summary.get("runtime", {})
    return {
        "study": name,
        "cache": cache,
        "cache_hits": rt.get("compile_cache", {}).get("hits"),
        "devices": rt.get("devices"),
        "command": "jaxftc " + " ".join(args),
        "realisation_steps": steps,
        "wall_s": wall,
        "command_wall_s": inner,
        "compile_s": compile_s,
        "steps_per_s_end_to_end": steps / wall,
        "steps_per_s_run": steps / max(inner - compile_s, 1e-9),
        "peak_rss_mib": int(hwm[-1].split()[1]) / 1024 if hwm else None,
        "nan_runs": summary.get("nan_runs"),
        "loadavg_1min_start": load0,
        "loadavg_1min_end": os.getloadavg()[0],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="minutes"),
        "machine": machine(),
    }


def machine() -> str:
    """``"N-core CPU model"`` (from /proc/cpuinfo where there is one)."""
    model = "CPU"
    try:
        with open("/proc/cpuinfo") as f:
            model = next((ln.split(":", 1)[1].strip() for ln in f
                          if ln.startswith("model name")), model)
    except OSError:
        pass
    return f"{os.cpu_count()}-core {model}"


def table(rows: list[dict]) -> str:
    """Markdown table of :func:`run_study` rows."""
    head = ("| study | cache (hits) | devices | realisation-steps | wall, end to end (s) | "
            "compile (s) | steps/s end to end | steps/s run | peak RSS (MiB) | load avg |")
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        lines.append(f"| {r['study']} | {r['cache']} ({r['cache_hits']}) | {r['devices']} | "
                     f"{r['realisation_steps']:.2e} | {r['wall_s']:.1f} | "
                     f"{r['compile_s']:.1f} | {r['steps_per_s_end_to_end']:.2e} | "
                     f"{r['steps_per_s_run']:.2e} | {r['peak_rss_mib']:.0f} | "
                     f"{r['loadavg_1min_start']:.1f}-{r['loadavg_1min_end']:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--studies", default="thesis", help=f"comma list of {list(STUDIES)}")
    ap.add_argument("--json", default=None, metavar="FILE", help="write the rows as JSON")
    ap.add_argument("--cache", default="both", choices=("cold", "warm", "both"),
                    help="cold: a fresh compilation cache; warm: the same command again with "
                         "the cache the cold run filled; both (default)")
    a = ap.parse_args(argv)
    names = [s for s in a.studies.split(",") if s]
    bad = [s for s in names if s not in STUDIES]
    if bad:
        ap.error(f"unknown studies {bad}; valid: {list(STUDIES)}")
    rows = []
    modes = ["cold", "warm"] if a.cache == "both" else [a.cache]
    with tempfile.TemporaryDirectory() as d:
        for s in names:
            cache_dir = os.path.join(d, f"cache-{s}")
            if modes == ["warm"]:  # fill the cache first, untimed
                run_study(s, d, cache_dir, "fill")
            for mode in modes:
                rows.append(run_study(s, d, cache_dir, mode))
                print(table(rows[-1:]).splitlines()[-1], flush=True)
    print(table(rows))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
