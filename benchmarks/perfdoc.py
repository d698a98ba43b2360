"""The figures section of ``docs/performance.md``, made from the results JSONs of
``benchmarks/``: the text between ``<!-- generated:begin -->`` and ``<!-- generated:end -->``
is what :func:`generate` makes of them, with the machine, date and load of every figure.

    python benchmarks/perfdoc.py           # rewrite the section from the JSONs
    python benchmarks/perfdoc.py --check   # exit 1 when the doc's section differs

Sources: ``results-numba.json`` (``numba_compare.py --json``), ``results-thesis-study.json``
and ``results-sweep10k.json`` (``thesis_study.py --json``), ``results-glr-confusion.json``
(the GLR confusion study, its re-run) and ``results-profile.json`` (``profile_step.py
--json``). ``tests/test_perfdoc.py`` runs the check, so the doc cannot drift from the JSONs;
the narrative around the section stays hand-written.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
DOC = ROOT / "docs" / "performance.md"
BEGIN, END = "<!-- generated:begin -->", "<!-- generated:end -->"
SOURCES = ("results-numba.json", "results-thesis-study.json", "results-sweep10k.json",
           "results-glr-confusion.json", "results-profile.json")


def load(name: str):
    """A results JSON of ``benchmarks/``."""
    return json.loads((BENCH / name).read_text())


def e3(x: float) -> str:
    """A rate as the tables print it: three digits, ``6.46e6``."""
    if not math.isfinite(x) or x == 0:
        return f"{x}"
    e = math.floor(math.log10(abs(x)))
    m = x / 10**e
    if round(m, 2) >= 10:
        m, e = m / 10, e + 1
    return f"{m:.2f}e{e}"


def e1(x: float) -> str:
    """A count as the tables print it: two digits, ``1.6e7``."""
    e = math.floor(math.log10(abs(x)))
    m = round(x / 10**e, 1)
    return f"{m / 10:.1f}e{e + 1}" if m >= 10 else f"{m:.1f}e{e}"


def _load_range(lo: float, hi: float) -> str:
    lo, hi = min(lo, hi), max(lo, hi)
    return f"{lo:.1f}" if f"{lo:.1f}" == f"{hi:.1f}" else f"{lo:.1f}-{hi:.1f}"


def numba_section(d: dict) -> str:
    env, rows = d["environment"], d["results"]
    batches = sorted({r["batch"] for r in rows})
    impls = list(dict.fromkeys(r["impl"] for r in rows))
    label = {"numba": "numba, {} thread{}", "jaxftc": "jaxftc, {} device{}"}
    by = {(r["impl"], r["batch"]): r for r in rows}
    hz = {b: next(r["t_final_s"] for r in rows if r["batch"] == b) for b in batches}
    loads = [x for r in rows for x in (r["loadavg_1min_start"], r["loadavg_1min_end"])]
    out = [f"### Against numba (`{d.get('mode', 'interleaved')}`, best of {d['rounds']})", "",
           f"`python benchmarks/numba_compare.py --batches {','.join(map(str, batches))} "
           "--json benchmarks/results-numba.json`: "
           f"{env['date'][:16].replace('T', ' ')} UTC, {env['cpu_count']} cores, JAX "
           f"{env['jax']}, `XLA_FLAGS={env.get('XLA_FLAGS', '')}`, 1-minute load average "
           f"{_load_range(min(loads), max(loads))} (realisation-steps per second):", "",
           "| variant | " + " | ".join(f"batch {b} ({hz[b]:g} s)" for b in batches) + " |",
           "|---|" + "---|" * len(batches)]
    for impl in impls:
        kind, n = impl.split(":")
        name = label[kind].format(n, "" if n == "1" else "s")
        bold = "**" if kind == "jaxftc" and n != "1" else ""
        out.append(f"| {name} | " + " | ".join(
            f"{bold}{e3(by[impl, b]['steps_per_s'])}{bold}" for b in batches) + " |")
    out += ["", "| ratio in the same run | " + " | ".join(f"batch {b}" for b in batches) + " |",
            "|---|" + "---|" * len(batches)]
    keys = [k for k in d["ratios"][0] if k != "batch"]
    rat = {r["batch"]: r for r in d["ratios"]}
    for k in keys:
        a, b = k.split("/")
        out.append(f"| {a.replace(':', ' ')} / {b.replace(':', ' ')} | "
                   + " | ".join(f"{rat[bb][k]:.2f}" for bb in batches) + " |")
    return "\n".join(out)


def studies_section(thesis: list, sweep: list) -> str:
    out = ["### Studies end to end", "",
           "`python benchmarks/thesis_study.py --studies thesis,sweep10k` (each command in a "
           "fresh process, a fresh compile cache for the cold run):", "",
           "| study | cache | date | machine | load | wall, end to end | compile | "
           "realisation-steps/s of run |", "|---|---|---|---|---|---|---|---|"]
    for r in [*thesis, *sweep]:
        steps = r["realisation_steps"]
        out.append(f"| `{r['command']}` ({e1(steps)} steps) | {r['cache']} | "
                   f"{r.get('date', '?')[:10]} | {r.get('machine', '?')} | "
                   f"{_load_range(r['loadavg_1min_start'], r['loadavg_1min_end'])} | "
                   f"**{r['wall_s']:.1f} s** | {r['compile_s']:.1f} s | "
                   f"{e3(r['steps_per_s_run'])} |")
    return "\n".join(out)


def glr_section(d: dict) -> str:
    r = d["rerun"]
    return "\n".join([
        "### The GLR confusion study", "",
        f"`{r['command']}`: **{r['wall_s']:.1f} s** end to end ({r['date'][:10]}, "
        f"{r['machine']}; compile {r['compile_s']:.2f} s, the threshold study "
        f"{r['threshold_study_wall_s']:.1f} s of it), against {d['wall_s']:.0f} s before "
        f"({d['date'][:10]}, {d['machine']}, load {_load_range(*d['loadavg_1min'])}); "
        f"overall accuracy of the known-size LLR {100 * r['llr_decision_accuracy']:.1f} %."])


def profile_section(d: dict) -> str:
    c, m = d["counts"], d["machine"]
    lo, hi = d["load"]["loadavg_1min"]
    out = ["### The step after the trigonometry (`benchmarks/profile_step.py`)", "",
           f"`{d['command']}`: {d['date'][:16].replace('T', ' ')} UTC, {m['cpu']} "
           f"({m['cores']} cores), JAX {m['jax']}, vector width {m['vector_width']}, "
           f"load {_load_range(lo, hi)}. Operations per realisation-step in the optimised HLO "
           f"of the threshold study's block program ({c['batch_per_device']} realisations, "
           f"{c['steps_per_block']} steps a block): **{c['ops_per_realisation_step']:.0f}**, "
           f"in **{c['kernels_per_step']:.0f}** kernels per step "
           f"(+{c['kernels_per_block_outside_steps']} per block for the draws). "
           f"`cost_analysis()` gives {c['cost_analysis_flops_per_realisation']:.0f} flops per "
           f"realisation, every loop body once (this count, the same way: "
           f"{c['hlo_ops_each_computation_once'] / c['batch_per_device']:.0f}).", "",
           "| origin | ops per realisation-step | share |", "|---|---|---|"]
    for k, v in c["by_origin"].items():
        if v["ops"] >= 0.05:
            out.append(f"| {k} | {v['ops']:.1f} | {100 * v['fraction']:.1f} % |")
    out += ["", "| kind | ops per realisation-step | share |", "|---|---|---|"]
    for k, v in c["by_kind"].items():
        out.append(f"| {k} | {v['ops']:.1f} | {100 * v['fraction']:.1f} % |")
    t = d.get("timings")
    if t:
        out += ["", f"Time split, {t['realisations']} realisations over {t['devices']} "
                f"devices, {t['t_final']:g} s, interleaved pairs, best of {t['rounds']} "
                f"(load {_load_range(lo, hi)}):", "",
                "| variant | ops per realisation-step | best run (s) | realisation-steps/s | "
                "run time / default |", "|---|---|---|---|---|"]
        base = t["variants"]["default"]["best_run_s"]
        vc = {"default": c, **c.get("variants", {})}
        for k, v in t["variants"].items():
            ops = f"{vc[k]['ops_per_realisation_step']:.0f}" if k in vc else "?"
            name = f"{k} ({v['note']})" if v.get("note") else k
            out.append(f"| {name} | {ops} | {v['best_run_s']:.3f} | "
                       f"{e3(v['realisation_steps_per_s'])} | {v['best_run_s'] / base:.3f} |")
    lim = d.get("arithmetic_limit")
    if lim:
        a, o = lim["all_devices"], lim["one_device"]
        line = (f"Arithmetic limit: sustained float64 multiply/add chains "
                f"{e3(o['ops_per_s'])} ops/s on one device, {e3(a['ops_per_s'])} on "
                f"{a['devices']}; the step's {c['ops_per_realisation_step']:.0f} ops at this "
                f"run's {e3(t['variants']['default']['realisation_steps_per_s'])} "
                f"realisation-steps/s reach **{100 * lim['fraction_reached_here']:.0f} %** of it")
        nf = lim.get("all_devices_no_fma")
        if nf:
            line += (f" ({e3(nf['ops_per_s'])} ops/s and "
                     f"{100 * lim['fraction_reached_here_no_fma']:.0f} % for `(x + b) * a` "
                     "chains, no FMA)")
        s = lim.get("stored_quiet_rate")
        if s:
            line += (f"; at the {e3(s['realisation_steps_per_s'])} realisation-steps/s of "
                     f"`{s['source']}` ({s['date'][:10]}, quiet) "
                     f"{100 * lim['fraction_reached_stored_rate']:.0f} %")
            if nf:
                line += f" ({100 * lim['fraction_reached_stored_rate_no_fma']:.0f} % no FMA)"
            if max(lo, hi) > 2 * m["cores"]:
                line += (" — the sustained rate measured under this load, the quiet rate not: "
                         "only the same-load fraction means something")
        out += ["", line + "."]
    return "\n".join(out)


def generate() -> str:
    """The generated section (markers included)."""
    parts = [numba_section(load("results-numba.json")),
             studies_section(load("results-thesis-study.json"), load("results-sweep10k.json")),
             glr_section(load("results-glr-confusion.json"))]
    if (BENCH / "results-profile.json").exists():
        parts.append(profile_section(load("results-profile.json")))
    head = ("<!-- made by `python benchmarks/perfdoc.py` from benchmarks/"
            + ", ".join(SOURCES) + "; do not edit by hand -->")
    return "\n".join([BEGIN, head, "", "\n\n".join(parts), "", END])


def current(text: str | None = None) -> str:
    """The doc's section, markers included (ValueError when they are missing)."""
    text = DOC.read_text() if text is None else text
    i, j = text.find(BEGIN), text.find(END)
    if i < 0 or j < i:
        raise ValueError(f"{DOC.name} has no {BEGIN} ... {END} section")
    return text[i:j + len(END)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 when the doc differs")
    a = ap.parse_args(argv)
    text, new = DOC.read_text(), generate()
    old = current(text)
    if a.check:
        print("docs/performance.md is up to date" if old == new else
              "docs/performance.md's generated section is stale: python benchmarks/perfdoc.py")
        return 0 if old == new else 1
    DOC.write_text(text.replace(old, new))
    print("docs/performance.md: generated section " + ("unchanged" if old == new else
                                                       "rewritten"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
