"""``jaxftc laws``: the comparison of control laws (:mod:`jaxftc.studies.laws`), and the text
and figure of a ``study = "laws"`` sweep. Parses and prints only."""

from __future__ import annotations

import argparse
import sys

from jaxftc.cli.common import (
    CHUNK_ARG,
    COUNT,
    JSON_ARG,
    NO_SHARD_ARG,
    NONNEG,
    ONSET_ARG,
    OUT_ARG,
    SEED_ARG,
    T_FINAL_ARG,
    WRITABLE,
    Command,
    add_command,
    all_failed,
    arg,
    load_scenario,
    resumed_line,
    scenario_arg_list,
)

#: the default realisations per fault class (issue 30)
RUNS_PER_CLASS = 200


def _check(args) -> None:
    """The law list, before anything is loaded or compiled (unknown or unavailable laws)."""
    from jaxftc.studies.laws import resolve_laws

    variants, args.law_skipped = resolve_laws(args.laws)  # resolved again by the study
    names = [v.name for v in variants]
    if args.reference is not None and args.reference not in names:
        raise ValueError(f"--reference {args.reference}: not among the laws run {names}")


def cmd_laws(args) -> int:
    """`jaxftc laws`: tracking and control RMS per fault class and law (or JSON)."""
    from jaxftc import io
    from jaxftc.studies import laws as L
    from jaxftc.studies import laws_report as R

    sc = load_scenario(args)
    if args.json:  # (the table says it otherwise)
        for why in args.law_skipped.values():
            print(f"note: skipped {why}", file=sys.stderr)
    s = L.compare_laws(sc, args.runs_per_class, laws=args.laws, seed=args.seed,
               chunk=args.chunk, out=args.out, t_final=args.t_final, onset=args.onset,
               classes=args.classes,
               noise_scale=1.0 if args.noise_scale is None else args.noise_scale,
               reference=args.reference, progress=not args.json and sys.stderr.isatty(),
               shard=not args.no_shard)
    if args.plot:
        R.plot_laws(s, args.plot)
        s["plot"] = args.plot
    if s["nan_runs"]:
        print(f"warning: {s['nan_runs']} of {s['runs']} runs (realisation x law) went NaN or "
              "diverged; excluded from the means and counted per law", file=sys.stderr)
    if args.json:
        from jaxftc import runtime

        print(io.dumps({**{k: v for k, v in s.items() if k != "dataset"},
                        "runtime": runtime.report()}))
    else:
        line = resumed_line(s)
        if line:
            print(line)
        print(R.laws_table(s))
        for k, label in (("out", "results"), ("plot", "figure")):
            if s.get(k):
                print(f"{label}: {s[k]}")
    return all_failed(s)


def sweep_text(s: dict) -> str:
    """The text of one point of a ``study = "laws"`` sweep."""
    from jaxftc.studies.laws_report import laws_table

    return laws_table(s)


def sweep_end(results: list[dict], key: str | None, plot: str | None, as_json: bool) -> dict:
    """The end of a laws sweep: the crossover over a numeric grid, the figure; returns the
    summary's extra keys (printed unless ``as_json``)."""
    from jaxftc.studies import laws_report as R

    extra: dict = {}
    numeric = key is not None and all(isinstance(r.get("value"), int | float) for r in results)
    if not numeric:
        return extra
    extra["crossover"] = c = R.laws_crossover(results, key)
    if plot:
        R.plot_laws_sweep(results, key, plot)
        extra["plot"] = str(plot)
    if not as_json:
        print(R.crossover_text(c))
        if plot:
            print(f"figure: {plot}")
    return extra


def commands() -> tuple[Command, ...]:
    """The ``laws`` subcommand, as data."""
    return (Command(
        "laws", cmd_laws, "compare control laws: tracking and control RMS per fault class",
        description="""
            For each fault class of SCENARIO (those of `confusion`: fa1..fa3, fs, none; onset
            uniform in montecarlo.onset) and each law variant (pd: inverse dynamics on the raw
            measurement, no observers; noreconf: the same law, observers running; ftc1: the
            thesis' FTC1 on the sliding-mode observers; active: the loop of
            thesis-ch3-noise-active, when its observer 'glr' is registered; active-tuned: the
            same loop with the PD gains tuned for it, thesis-ch3-noise-active-tuned, run only
            when named), N realisations with the same noise, current and fault draws for every
            law (paired). Per run the tracking RMS per coordinate and the control RMS over the
            last 20 % of the horizon; per class and law the means with 95 % Student-t
            intervals, the paired ratio of each law to the reference law with a bootstrap
            interval, the runs excluded (NaN/diverged). Default laws: pd, noreconf, ftc1, active, the ones that cannot run
            here skipped with a note.
        """,
        args=(*scenario_arg_list(set_help="override a scenario value (repeatable), e.g. "
                                          "--set noise.psd=1e-4"),
              arg("--runs-per-class", type=int, default=RUNS_PER_CLASS, check=COUNT,
                  help=f"realisations per fault class (default {RUNS_PER_CLASS})"),
              arg("--laws", default=None, metavar="A,B,..",
                  help="law variants, comma-separated (pd, noreconf, ftc1, active, "
                       "active-tuned; default pd,noreconf,ftc1,active, skipping those that "
                       "cannot run here)"),
              arg("--classes", default=None, metavar="A,B,..",
                  help="fault classes to run, comma-separated (default all of the scenario's: "
                       "fa1, fa2, fa3, fs, none for thesis-ch3-noise)"),
              arg("--reference", default=None, metavar="LAW",
                  help="the law the paired ratios divide by (default active, else the last "
                       "law)"),
              arg("--noise-scale", type=float, default=None, check=NONNEG,
                  help="noise and current scale (default 1: the scenario's stated noise)"),
              SEED_ARG.but(help="random seed (default 0): realisation i uses "
                                "fold_in(key(seed), i) under every law"),
              CHUNK_ARG.but(help="realisations per compiled call (default [montecarlo] chunk, "
                                 "else 1000 per device)"),
              OUT_ARG.but(help="per-realisation results (NetCDF); finished chunks go to "
                               "FILE.nc.chunks/ at once and the same command resumes"),
              T_FINAL_ARG.but(help="the horizon (s; default sim.t_final); the last 20 %% must "
                                   "start after the latest onset"),
              ONSET_ARG,
              arg("--plot", default=None, metavar="FILE.png", check=WRITABLE,
                  help="combined tracking RMS per class and law with the intervals"),
              NO_SHARD_ARG, JSON_ARG),
        check=_check),)


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Register ``jaxftc laws`` on the ``jaxftc`` parser."""
    for cmd in commands():
        add_command(sub, cmd)
