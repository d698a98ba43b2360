"""Study and timing figures of README.md, docs/*.md and the notebooks that come from a results
JSON under ``benchmarks/``: each figure is the text a function of its JSON makes, and must
appear verbatim (bold marks ignored, runs of white space compared as one space) in the file
that quotes it.

    python benchmarks/docfigures.py          # check every figure; exit 1 naming the stale ones
    python benchmarks/docfigures.py --list   # print each figure with its file and source JSON

``tests/test_docfigures.py`` runs the check. To update a figure: re-run the command stored in
its JSON, write the JSON, then paste the printed text into the file (``--list``).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from scipy.special import betaincinv

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"


@dataclass(frozen=True)
class Figure:
    """``text`` (made from ``source``) expected in ``path`` (relative to the repository)."""

    path: str
    text: str
    source: str


def load(name: str) -> dict:
    """A results JSON of ``benchmarks/``."""
    return json.loads((BENCH / name).read_text())


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact binomial interval of k successes in n (scipy's betaincinv, as jaxftc.studies)."""
    a = (1 - confidence) / 2
    lo = 0.0 if k == 0 else float(betaincinv(k, n - k + 1, a))
    hi = 1.0 if k == n else float(betaincinv(k + 1, n - k, 1 - a))
    return lo, hi


def _range(lo: float, hi: float) -> str:
    """A load-average range as the docs print it: "2" or "11-13"."""
    return f"{lo:.0f}" if round(lo) == round(hi) else f"{lo:.0f}-{hi:.0f}"


def _pct(x: float) -> str:
    """A class accuracy as the tables print it: 0 and 100 bare, else one decimal."""
    return f"{x:.0f}" if x in (0.0, 100.0) else f"{x:.1f}"


def glr_accuracy(d: dict, variant: str) -> dict:
    """Per-class, faulty-class and overall accuracy (%) of one variant of the stored GLR
    confusion study, with 95 % Clopper-Pearson intervals (%)."""
    n, c = d["runs_per_class"], d["correct"][variant]
    faulty = [k for k in d["classes"] if k != "none"]
    kf, ka = sum(c[k] for k in faulty), sum(c.values())
    nf, na = n * len(faulty), n * len(d["classes"])
    return {"classes": {k: 100 * c[k] / n for k in d["classes"]},
            "faulty": 100 * kf / nf, "faulty_ci": [100 * x for x in clopper_pearson(kf, nf)],
            "overall": 100 * ka / na, "overall_ci": [100 * x for x in clopper_pearson(ka, na)]}


#: the GLR study's rows: variant -> its label in docs/detectors.md and in notebook 03
GLR_ROWS = {"smo": ("SMO residuals (today's `confusion`)", "SMO residuals (sections 2-3)"),
            "glr_decision": ("GLR, unknown size, per decision",
                             "EKF + GLR, unknown size, per decision"),
            "glr_run": ("GLR, unknown size, whole run", None),
            "llr_decision": ("LLR, known size, per decision",
                             "EKF + GLR, known size (LLR), per decision"),
            "llr_run": ("LLR, known size, whole run", None)}
GLR_JSON = "results-glr-confusion.json"


def glr_figures() -> list[Figure]:
    d = load(GLR_JSON)
    out = []
    for v, (doc_label, nb_label) in GLR_ROWS.items():
        a = glr_accuracy(d, v)
        cells = " | ".join(_pct(a["classes"][k]) for k in d["classes"])
        f, o = a["faulty"], a["overall"]
        out.append(Figure("docs/detectors.md", (
            f"| {doc_label} | {cells} | {f:.1f} [{a['faulty_ci'][0]:.1f}, {a['faulty_ci'][1]:.1f}]"
            f" | {o:.1f} [{a['overall_ci'][0]:.1f}, {a['overall_ci'][1]:.1f}] |"), GLR_JSON))
        if nb_label:
            out.append(Figure("notebooks/03_monte_carlo.py",
                              f"# | {nb_label} | {cells} | {f:.1f} % | {o:.1f} % |", GLR_JSON))
    a = glr_accuracy(d, "llr_decision")
    out.append(Figure("README.md", f"{d['runs_per_class']} runs per class, PSD 0.01, 1 % false "
                      f"alarms per decision | {a['faulty']:.1f} % faulty classes, "
                      f"{a['overall']:.1f} % overall", GLR_JSON))
    return out


TIMINGS_JSON = "results-readme-timings.json"


def readme_timing_figures() -> list[Figure]:
    """The README's "Python in ten lines" timings (``benchmarks/readme_timings.py``)."""
    d = load(TIMINGS_JSON)
    b, (l0, l1) = d["best"], d["loadavg_1min"]
    return [Figure("README.md", (
        f"importing takes {b['import_s']:.1f} s (JAX {b['jax_import_s']:.1f} s) and building "
        f"{b['build_s']:.1f} s; the first `simulate_jit` call takes {b['first_call_s']:.1f} s, "
        f"of which {b['xla_compile_s']:.1f} s is XLA"), TIMINGS_JSON),
        Figure("README.md", "reuses the compiled program ({:.1f}-{:.1f} s over the {} processes, "
               "all run)".format(*(f(r["second_call_s"] for r in d["runs"]) for f in (min, max)),
                                 len(d["runs"])), TIMINGS_JSON),
        Figure("README.md", f"load average {_range(l0, l1)}, {d['date'][:10]}",
               TIMINGS_JSON)]


DETECT_JSON = "results-detectability-timing.json"


def detectability_timing_figures() -> list[Figure]:
    """docs/montecarlo.md's time of `jaxftc detectability` (both bounds)."""
    r, e = load(DETECT_JSON)["runs"], load(DETECT_JSON)["earlier"]
    lo = min(min(v["loadavg_1min"]) for v in r.values())
    hi = max(max(v["loadavg_1min"]) for v in r.values())
    return [Figure("docs/montecarlo.md", (
        f"the command took {r['warm']['wall_s']:.1f} s with the compilation cache warm and "
        f"{r['cold']['wall_s']:.1f} s cold, at load average {_range(lo, hi)} on the 2 shared "
        "cores"),
        DETECT_JSON), Figure("docs/montecarlo.md", (
            "{:.1f} s and {:.1f} s at load {}".format(
                e["warm_wall_s"], e["cold_wall_s"], _range(*e["loadavg_1min"]))), DETECT_JSON)]


def _e(x: float) -> str:
    """A rate as the tables print it: 2.33e6."""
    m, e = f"{x:.2e}".split("e")
    return f"{m}e{int(e)}"


STUDY_JSONS = ("results-thesis-study.json", "results-sweep10k.json")
#: the machine and date of the study JSONs (they record the load, not these): the 2-core
#: shared machine of every figure here, the run stored by commit 958b477 on 2026-12-24
STUDY_MEASURED = "2 CPU cores (2 host devices), 2026-12-24"


def study_figures() -> list[Figure]:
    """docs/results.md's 10 000-run time (``benchmarks/thesis_study.py --studies
    thesis,sweep10k``; docs/performance.md's tables are generated, ``benchmarks/perfdoc.py``)."""
    cold = next(r for r in load("results-sweep10k.json") if r["cache"] == "cold")
    return [Figure("docs/results.md", (
        f"the 10 000-run threshold study took {cold['wall_s']:.1f} s end to end on the 2-core\n"
        f"machine at load {cold['loadavg_1min_start']:.1f}-{cold['loadavg_1min_end']:.1f} on "
        f"{STUDY_MEASURED[-10:]}, `benchmarks/results-sweep10k.json`"), "results-sweep10k.json")]


NUMBA_JSON = "results-numba.json"


def numba_figures() -> list[Figure]:
    """The jaxftc / numba ratios (``benchmarks/numba_compare.py``) in benchmarks/README.md's
    summary (ratios and jaxftc's rate on 2 devices; docs/performance.md's table is generated,
    ``benchmarks/perfdoc.py``)."""
    d = load(NUMBA_JSON)
    by = {r["batch"]: r for r in d["ratios"]}
    r2 = sorted(r["jaxftc:2/numba:2"] for r in by.values())
    rates = sorted(r["realisation_steps"] / r["run_s"] for r in d["results"]
                   if r["impl"] == "jaxftc:2")
    return [Figure("benchmarks/README.md", (
        f"({d['environment']['date'][:10]}: jaxftc on 2\nhost devices {rates[0] / 1e6:.1f}-"
        f"{rates[-1] / 1e6:.1f}e6 realisation-steps/s, {r2[0]:.2f}-{r2[-1]:.2f}x numba on 2 "
        "threads"), NUMBA_JSON)]


def glr_rerun_figures() -> list[Figure]:
    """docs/detectors.md's time of the full GLR study re-run (``rerun`` in its JSON)."""
    r = load(GLR_JSON)["rerun"]
    return [Figure("docs/detectors.md", (
        f"{r['wall_s']:.1f} s end to end ({r['threshold_study_wall_s']:.1f} s for the threshold "
        f"study, compile\n{r['compile_s']:.1f} s, {r['run_s']:.1f} s running)"), GLR_JSON)]


LAWS_JSON = "results-laws.json"
#: the laws of the laws tables (pd equals noreconf bit for bit: left out) and their labels
LAW_LABELS = {"active": "active", "ftc1": "FTC1", "noreconf": "no reconf."}
LAW_GROUPS = ("fa1", "fa2", "fa3", "fs", "none", "faulty")


def _g(x: float) -> str:
    return f"{x:.3g}"


def _rci(r: dict) -> str:
    """A paired ratio with its interval, two decimals."""
    return f"{r['ratio']:.2f} [{r['ci'][0]:.2f}, {r['ci'][1]:.2f}]"


def laws_point_table(p: dict) -> str:
    """One point of the law comparison: per class and law the mean tracking RMS per
    coordinate, combined with its 95 % interval, control RMS and the paired ratio law /
    active (``docs/laws.md``)."""
    lines = ["| class | law | RMS x | RMS y | RMS psi | combined (95 % CI) | control RMS | "
             "/ active (CI) |", "|---|---|---|---|---|---|---|---|"]
    for g in LAW_GROUPS:
        for law in LAW_LABELS:
            r = p["table"][g][law]
            c = r["combined"]
            ratio = "1" if law == "active" else _rci(p["ratios"][g][law])
            lines.append(f"| {g} | {law} | " + " | ".join(_g(r["tracking"][k][0]) for k in
                                                         ("x", "y", "psi"))
                         + f" | {_g(c[0])} [{_g(c[1])}, {_g(c[2])}] | {_g(r['control'][0])} | "
                           f"{ratio} |")
    return "\n".join(lines)


def laws_goal_table(p: dict, ref: str = "active") -> str:
    """Per class: the law ``ref``'s combined tracking RMS, the better of FTC1 and no
    reconfiguration's, their paired ratio (the issue's goal: >= 2, aim 5) and whether the
    goal is met (the ratio; "(CI)" when the interval's lower end is below it)."""
    lines = [f"| class | {ref} | better of FTC1 / no reconf. | ratio (95 % CI) | >= 2x | "
             ">= 5x |", "|---|---|---|---|---|---|"]
    for g in LAW_GROUPS:
        o = p["goal"][g]
        a = p["table"][g][ref]["combined"][0]
        b = p["table"][g][o["law"]]["combined"][0]

        met = ["yes" if v["ci_low"] else ("yes (CI no)" if v["ratio"] else "no")
               for v in (o["2x"], o["5x"])]
        lines.append(f"| {g} | {_g(a)} | {LAW_LABELS[o['law']]} {_g(b)} | {_rci(o)} | "
                     f"{met[0]} | {met[1]} |")
    return "\n".join(lines)


def laws_sweep_table(sw: dict, ref: str = "active") -> str:
    """Per noise level and class: the law ``ref``'s combined tracking RMS, then the paired
    ratios FTC1 / ``ref`` and no reconfiguration / ``ref`` with their intervals."""
    lines = ["| noise.psd | " + " | ".join(LAW_GROUPS) + " |", "|---" * (len(LAW_GROUPS) + 1)
             + "|"]
    for p in sw["points"]:
        cells = [f"{_g(p['table'][g][ref]['combined'][0])}: {_rci(p['ratios'][g]['ftc1'])}"
                 f"; {_rci(p['ratios'][g]['noreconf'])}" for g in LAW_GROUPS]
        lines.append(f"| {p['value']:.0e} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def laws_crossover_table(sw: dict, ref: str = "active") -> str:
    """Where ``ref`` stops beating FTC1 and no reconfiguration over the sweep (the crossover
    noise level, its interval, the grid points where ``ref`` is better)."""
    lines = [f"| class | law | crossover `noise.psd` | interval | {ref} better at |",
             "|---|---|---|---|---|"]

    def end(e, lo):
        return ("the grid's low end" if lo else "the grid's top") if e is None else f"{e:.1e}"

    for g in LAW_GROUPS:
        for law in ("ftc1", "noreconf"):
            v = sw["crossover"]["groups"][g][law]
            xs = ", ".join(f"{x:.1e}" for x in v["crossings"]) or "none on the grid"
            iv = "; ".join(f"{end(a, True)} .. {end(b, False)}" for a, b in v["intervals"]) \
                or "-"
            better = ", ".join(f"{x:.0e}" for x in v["reference_better_at"]) or "none"
            lines.append(f"| {g} | {LAW_LABELS[law]} | {xs} | {iv} | {better} |")
    return "\n".join(lines)


def laws_false_text(f: dict) -> str:
    """The false accommodations of the fault-free runs at PSD 0.01."""
    lo, hi = f["rate_ci95"]
    return (f"{f['accommodated_runs']} of {f['runs']} fault-free runs at PSD 0.01 (rate "
            f"{f['rate']:.3f}, 95 % Clopper-Pearson [{lo:.3f}, {hi:.3f}])")


def laws_intermittent_text(it: dict) -> str:
    """The release of an intermittent fa2 at PSD 0.01 (``benchmarks/intermittent_noise.py``)."""
    lv = [abs(v) for v in it["fa2_final_level"]]
    out = (f"confirmed in {it['confirmed_fa2']} of {it['runs']} runs and released (its "
           f"accommodated level at the end within 0.2 N of 0) in {it['released']}; the final "
           f"level's median magnitude {sorted(lv)[len(lv) // 2]:.2f} N, largest {max(lv):.2f} N")
    if "cancelled" not in it:
        return out

    def rms_max(v):
        return (sum(x * x for x in v) / len(v)) ** 0.5, max(abs(x) for x in v)

    e, e0 = rms_max(it["fa2_cancel_error_80_100s"]), \
        rms_max(it["fa2_cancel_error_80_100s_fault_free"])
    ref = (f"; in fault-free runs of the same keys {e0[0]:.3f} N, {e0[1]:.3f} N"
           if it["cancel_current"] else "; the law cancels the accommodated level only")
    return out + (f". What the law cancels on fa2's channel is within 0.2 N of the truth over "
                  f"80-100 s in {it['cancelled']} of {it['runs']} runs (error RMS over the runs "
                  f"{e[0]:.3f} N, largest {e[1]:.3f} N{ref})")


def laws_size_text(d: dict, key: str) -> str:
    p = d["points"][key]
    lg = p["log"]
    return (f"{p['runs_per_class']} runs per class, seed {p['seed']}, {lg['start'][:10]}, load "
            f"{_range(*sorted(lg['load'])[::len(lg['load']) - 1])}")


def laws_figures() -> list[Figure]:
    """docs/laws.md's and docs/active.md's tables of the law comparison
    (``benchmarks/laws_results.py``)."""
    d = load(LAWS_JSON)
    hi, lo = d["points"]["psd_1e-2"], d["points"]["psd_1e-4"]
    out = [Figure("docs/laws.md", laws_point_table(hi), LAWS_JSON),
           Figure("docs/laws.md", laws_point_table(lo), LAWS_JSON),
           Figure("docs/laws.md", laws_goal_table(hi), LAWS_JSON),
           Figure("docs/laws.md", laws_goal_table(lo), LAWS_JSON),
           Figure("docs/laws.md", laws_size_text(d, "psd_1e-2"), LAWS_JSON),
           Figure("docs/laws.md", laws_size_text(d, "psd_1e-4"), LAWS_JSON),
           Figure("docs/active.md", laws_goal_table(hi), LAWS_JSON),
           Figure("docs/active.md", laws_size_text(d, "psd_1e-2"), LAWS_JSON)]
    if "sweep" in d:
        out += [Figure("docs/laws.md", laws_sweep_table(d["sweep"]), LAWS_JSON),
                Figure("docs/laws.md", laws_crossover_table(d["sweep"]), LAWS_JSON)]
    if "intermittent" in d:
        out.append(Figure("docs/active.md", laws_intermittent_text(d["intermittent"]),
                          LAWS_JSON))
    if "false_accommodations" in d:
        t = laws_false_text(d["false_accommodations"])
        out += [Figure("docs/laws.md", t, LAWS_JSON), Figure("docs/active.md", t, LAWS_JSON)]
    return out


YAW_JSON = "results-active-yaw.json"


def _ratio_cell(r: dict) -> str:
    """A paired ratio with its interval: three decimals below 1, two from 1."""
    f = ".3f" if r["ratio"] < 1 else ".2f"
    return f"{r['ratio']:{f}} [{r['ci'][0]:{f}}, {r['ci'][1]:{f}}]"


def active_yaw_table(d: dict) -> str:
    """docs/active.md's table of the filter-only yaw random walk: active-tuned / variant per
    filter intensity and class (``benchmarks/active_yaw.py``)."""
    rows = d["active_tuned_over_variant"]
    lines = ["| `q` (N² m²/s) | " + " | ".join(LAW_GROUPS) + " |",
             "|---" * (len(LAW_GROUPS) + 1) + "|"]
    for name, q in (("yaw8", "1e-8"), ("yaw7", "1e-7"), ("yaw6", "1e-6"), ("yaw5", "1e-5")):
        lines.append(f"| {q} | " + " | ".join(_ratio_cell(rows[name][g]) for g in LAW_GROUPS)
                     + " |")
    return "\n".join(lines)


def active_yaw_figures() -> list[Figure]:
    return [Figure("docs/active.md", active_yaw_table(load(YAW_JSON)), YAW_JSON)]


LAWS_YAW_JSON = "results-laws-yaw.json"


def laws_yaw_detail_table(p: dict, ref: str = "active-yaw", cmp: str = "active-tuned") -> str:
    """Per class: the law ``ref``'s RMS per coordinate, control RMS, and its paired ratios to
    ``cmp`` and FTC1 (``benchmarks/laws_loop_results.py``)."""
    lines = [f"| class | RMS x | RMS y | RMS psi | control RMS | {cmp} / {ref} | "
             f"FTC1 / {ref} |", "|---|---|---|---|---|---|---|"]
    for g in LAW_GROUPS:
        r = p["table"][g][ref]
        lines.append(f"| {g} | " + " | ".join(_g(r["tracking"][k][0]) for k in ("x", "y", "psi"))
                     + f" | {_g(r['control'][0])} | {_rci(p['ratios'][g][cmp])} | "
                       f"{_rci(p['ratios'][g]['ftc1'])} |")
    return "\n".join(lines)


def laws_yaw_floor_text(d: dict) -> str:
    f = d["floor"]["q_yaw_0"]
    x, y, _ = f["std"]
    return (f"x {x:.4f} m, y {y:.4f} m, psi {f['std'][2]:.4f} rad: combined "
            f"{f['combined']:.4f}")


def laws_yaw_window_text(d: dict) -> str:
    """The floor over the tracking window: the time-varying filter's actual error."""
    w = d["floor"]["window_80_100"]
    a, b = w["q_yaw_filter_0"], w["q_yaw_filter_1e-06"]
    return (f"x {a['std'][0]:.4f} m, y {a['std'][1]:.4f} m, psi {a['std'][2]:.4f} rad: "
            f"combined {a['combined']:.4f}; the filter with the yaw walk (1e-6) has psi "
            f"{b['std'][2]:.4f} rad, combined {b['combined']:.4f}")


def laws_yaw_large_table(d: dict, ref: str = "active-yaw") -> str:
    """The classes on the line at size: 1000 runs each, no reconfiguration / ``ref``."""
    lines = [f"| class | runs | seed | {ref} | no reconf. | no reconf. / {ref} "
             "(95 % CI) |", "|---|---|---|---|---|---|"]
    for key in ("fault_free_1000", "faulty_1000"):
        p = d[key]
        for g in p["ratios"]:
            if key == "faulty_1000" and g == "faulty":
                continue
            r = p["table"][g]
            lines.append(f"| {g} | {p['ratios'][g]['noreconf']['n']} | {p['seed']} | "
                         f"{_g(r[ref]['combined'][0])} | "
                         f"{_g(r['noreconf']['combined'][0])} | "
                         f"{_rci(p['ratios'][g]['noreconf'])} |")
    return "\n".join(lines)


def laws_yaw_seq_table(sq: dict, ref: str = "active-yaw") -> str:
    """The thesis' sequential faults: per law the RMS per coordinate, combined with its
    interval, control RMS and the paired ratio to ``ref``."""
    lines = ["| law | RMS x | RMS y | RMS psi | combined (95 % CI) | control RMS | "
             f"/ {ref} (CI) |", "|---|---|---|---|---|---|---|"]
    for law in sq["law_names"]:
        r = sq["table"]["sequential"][law]
        c = r["combined"]
        ratio = "1" if law == ref else _rci(sq["ratios"]["sequential"][law])
        lines.append(f"| {law} | " + " | ".join(_g(r["tracking"][k][0]) for k in ("x", "y", "psi"))
                     + f" | {_g(c[0])} [{_g(c[1])}, {_g(c[2])}] | {_g(r['control'][0])} | "
                       f"{ratio} |")
    return "\n".join(lines)


def laws_yaw_figures() -> list[Figure]:
    """docs/active.md's tables of ``thesis-ch3-noise-active-yaw``."""
    d = load(LAWS_YAW_JSON)
    hi, lo = d["points"]["psd_1e-2"], d["points"]["psd_1e-4"]
    out = [Figure("docs/active.md", laws_goal_table(hi, "active-yaw"), LAWS_YAW_JSON),
           Figure("docs/active.md", laws_goal_table(lo, "active-yaw"), LAWS_YAW_JSON),
           Figure("docs/active.md", laws_yaw_detail_table(hi), LAWS_YAW_JSON),
           Figure("docs/active.md", laws_false_text(d["false_accommodations"]), LAWS_YAW_JSON),
           Figure("docs/active.md", laws_yaw_floor_text(d), LAWS_YAW_JSON),
           Figure("docs/active.md", laws_yaw_window_text(d), LAWS_YAW_JSON),
           Figure("docs/active.md", laws_yaw_large_table(d), LAWS_YAW_JSON)]
    if "sequential" in d:
        out.append(Figure("docs/active.md", laws_yaw_seq_table(d["sequential"]), LAWS_YAW_JSON))
    if "intermittent" in d:
        out.append(Figure("docs/active.md", laws_intermittent_text(d["intermittent"]),
                          LAWS_YAW_JSON))
    if "sweep" in d:
        out += [Figure("docs/active.md", laws_sweep_table(d["sweep"], "active-yaw"),
                       LAWS_YAW_JSON),
                Figure("docs/active.md", laws_crossover_table(d["sweep"], "active-yaw"),
                       LAWS_YAW_JSON)]
    return out


LAWS_BLEND_JSON = "results-laws-blend.json"


def laws_blend_figures() -> list[Figure]:
    """docs/active.md's tables of ``thesis-ch3-noise-active-blend``."""
    d = load(LAWS_BLEND_JSON)
    hi, lo, ref = d["points"]["psd_1e-2"], d["points"]["psd_1e-4"], "active-blend"
    out = [Figure("docs/active.md", laws_goal_table(hi, ref), LAWS_BLEND_JSON),
           Figure("docs/active.md", laws_goal_table(lo, ref), LAWS_BLEND_JSON),
           Figure("docs/active.md", laws_yaw_detail_table(hi, ref, "active-yaw"),
                  LAWS_BLEND_JSON),
           Figure("docs/active.md", laws_false_text(d["false_accommodations"]),
                  LAWS_BLEND_JSON),
           Figure("docs/active.md", laws_yaw_large_table(d, ref), LAWS_BLEND_JSON)]
    if "sequential" in d:
        out.append(Figure("docs/active.md", laws_yaw_seq_table(d["sequential"], ref),
                          LAWS_BLEND_JSON))
    if "intermittent" in d:
        out.append(Figure("docs/active.md", laws_intermittent_text(d["intermittent"]),
                          LAWS_BLEND_JSON))
    if "sweep" in d:
        out += [Figure("docs/active.md", laws_sweep_table(d["sweep"], ref), LAWS_BLEND_JSON),
                Figure("docs/active.md", laws_crossover_table(d["sweep"], ref),
                       LAWS_BLEND_JSON)]
    return out


#: every figure source; a new results JSON adds its function here
SOURCES = (glr_figures, readme_timing_figures, detectability_timing_figures, study_figures,
           numba_figures, glr_rerun_figures, laws_figures, active_yaw_figures,
           laws_yaw_figures, laws_blend_figures)


def figures() -> list[Figure]:
    return [f for src in SOURCES for f in src()]


def stale(figs: list[Figure] | None = None) -> list[Figure]:
    """The figures whose text is not in their file (bold marks ``**`` ignored, and runs of
    white space, line breaks included, compared as one space: prose may wrap anywhere)."""
    texts: dict[str, str] = {}
    out = []
    for f in figures() if figs is None else figs:
        if f.path not in texts:
            texts[f.path] = " ".join((ROOT / f.path).read_text().replace("**", "").split())
        if " ".join(f.text.split()) not in texts[f.path]:
            out.append(f)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--list", action="store_true", help="print every figure")
    args = ap.parse_args(argv)
    figs = figures()
    if args.list:
        for f in figs:
            print(f"{f.path} (from benchmarks/{f.source}):\n  {f.text}")
    bad = stale(figs)
    for f in bad:
        print(f"STALE {f.path} (from benchmarks/{f.source}): expected\n  {f.text}")
    print(f"{len(figs) - len(bad)}/{len(figs)} figures up to date")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
