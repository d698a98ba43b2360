"""The ``jaxftc`` command line: list/show scenarios, design, simulate, figures."""

from __future__ import annotations

from jaxftc.cli._startup import _interrupted_at_start  # first: Ctrl-C during the imports

# isort: split
import argparse
import signal
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from jaxftc import runtime
from jaxftc.cli.common import (
    COUNT,
    POSITIVE,
    SEED,
    WRITABLE,
    WRITABLE_DIR,
    Command,
    add_command,
    arg,
    load_plugin_files,
    load_scenario,
    plugin_args,
    scenario_arg_list,
)
from jaxftc.run import run_scenario

#: the scenario arguments of show, design and simulate
SCENARIO = scenario_arg_list(
    scenario_help="built-in scenario name (see `jaxftc list`) or a .toml path",
    set_help="override a scenario value, e.g. --set gains.rho2=1.0 (repeatable)",
    overlay_help="partial scenario merged on top (e.g. tuned gains; repeatable)",
    allow_unverified=True)


def cmd_list(args) -> int:
    """`jaxftc list`: one line per built-in scenario; ``--plants``: the registered plant
    kinds with their origins (built-in, entry point, plugin file) instead."""
    from jaxftc import scenarios

    if args.plants:
        from jaxftc.registry import PLANTS

        for name, ent in PLANTS.entries().items():
            print(f"{name:28s} {ent.origin}")
        return 0
    names = scenarios.builtin_names()
    w = max(28, *(len(n) for n in names))
    for name in names:
        sc = scenarios.load(name)
        print(f"{name:{w}s} {sc.get('description', '')}")
    return 0


def cmd_show(args) -> int:
    """`jaxftc show`: the merged scenario as TOML."""
    from jaxftc import scenarios

    print(scenarios.to_toml(load_scenario(args)), end="")
    return 0


def cmd_design(args) -> int:
    """`jaxftc design`: design matrices and the check table (or JSON)."""
    from jaxftc import design as dz
    from jaxftc import io
    from jaxftc.scenarios.loader import build_design, scheme2_for_scenario
    from jaxftc.scenarios.plants import plants_of

    sc = load_scenario(args)
    m = plants_of(sc)[0].m
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = build_design(sc, m)
        extra = scheme2_for_scenario(res, sc)
    wall = time.perf_counter() - t0
    msgs = [str(w.message) for w in caught]
    if args.json:
        out = res.to_json()
        out["warnings"] = list(out.get("warnings", [])) + msgs
        if extra is not None:
            out["scheme2"] = extra
        out["wall_s"] = wall
        print(io.dumps(out))
    else:
        print(dz.design_report_text(res))
        for w in msgs:
            print(f"warning: {w}")
        print(f"(design and checks: {wall:.2f} s)")
    return 0


def _summary_text(s: dict, name: str) -> str:
    lines = [f"scenario {name}: {s['runs']} run(s), t_final {s['t_final']} s, dt {s['dt']} s, "
             f"NaN/diverged runs {s['nan_runs']}",
             f"compile {s.get('compile_s', 0):.1f} s, run {s.get('run_s', 0):.1f} s"]
    lines.append("tracking RMS (last 20 %): " + ", ".join(
        f"{k} {v:.3e}" for k, v in s["tracking_rms"].items()))
    if None not in s["tracking_max"].values():
        lines.append("tracking max (after first fault): " + ", ".join(
            f"{k} {v:.3e}" for k, v in s["tracking_max"].items()))
    lines.append("control RMS (last 20 %): " + ", ".join(
        f"{k} {v:.3g}" for k, v in s["control_rms"].items()))
    if s["estimate_error"]:
        lines.append(f"{'channel':8s} {'|f_hat - f| mean':>17s} {'max':>10s} "
                     f"{'pre-fault max':>14s} {'settle (s)':>11s}")
        for ch, e in s["estimate_error"].items():
            st = s["settle_s"][ch]
            st = "never" if st is None else f"{st:.3f}"
            lines.append(f"{ch:8s} {e['mean']:17.3e} {e['max']:10.3e} "
                         f"{s['pre_fault_max'][ch]:14.3e} {st:>11s}")
    return "\n".join(lines)


def cmd_simulate(args) -> int:
    """`jaxftc simulate`: run, summarise, optionally plot (PNG) and save (NetCDF)."""
    from jaxftc import io, plotting, scenarios

    sc = load_scenario(args)
    if args.t_final is not None:
        # the stored scenario reproduces the run: the CLI's horizon folded in
        sc = scenarios.merge(sc, {"sim": {"t_final": float(args.t_final)}})
        scenarios.schema.validate(sc)
    t0 = time.perf_counter()
    want_traj = bool(args.plot or args.out)
    built, res, summary = run_scenario(sc, runs=args.runs, seed=args.seed, record=want_traj,
                                       progress=not args.json and sys.stderr.isatty(),
                                       t_final=args.t_final)
    summary["wall_s"] = time.perf_counter() - t0
    summary["scenario"] = sc.get("name", args.scenario)
    summary["controller"] = built.controller
    if args.runs > 1 and summary["nan_runs"]:
        print(f"warning: {summary['nan_runs']} of {args.runs} runs went NaN or diverged; they "
              "are excluded from the statistics", file=sys.stderr)
    if args.out:  # the data first: a failing figure never costs the result
        summary["out"] = str(args.out)
        ds = built.dataset(res, summary=summary)
        io.save_dataset(ds, args.out)
    if args.plot:
        plotting.plot_run(built, res, args.plot, title=summary["scenario"])
        summary["plot"] = str(args.plot)
    if args.json:
        print(io.dumps({**summary, "runtime": runtime.report()}))
    else:
        print(_summary_text(summary, summary["scenario"]))
        if args.plot:
            print(f"figure: {args.plot}")
        if args.out:
            print(f"trajectories: {args.out}")
    if not np.asarray(res.ok).any():
        print(f"jaxftc: error: every one of the {args.runs} run(s) went NaN or diverged (no "
              "usable result); check the gains, sim.dt and the fault sizes", file=sys.stderr)
        return 1
    return 0


def _once(show, category):
    """``show`` (a ``warnings.showwarning``) that prints each message of ``category`` once."""
    seen: set[str] = set()

    def once(message, cat, *args, **kw):
        if issubclass(cat, category):
            if str(message) in seen:
                return
            seen.add(str(message))
        show(message, cat, *args, **kw)

    return once


def cmd_figures(args) -> int:
    """`jaxftc figures ch3|ch4`: the chapter's figures and summary."""
    from jaxftc import figures
    from jaxftc.scenarios import FaultOutsideHorizonWarning

    progress = sys.stderr.isatty()
    chapter = figures.chapter3 if args.chapter == "ch3" else figures.chapter4
    with warnings.catch_warnings():
        # the chapter's scenarios share their faults: a short horizon's warning once, not
        # once per build (a "once" filter does not hold: imports during the builds reset the
        # warning registries)
        warnings.showwarning = _once(warnings.showwarning, FaultOutsideHorizonWarning)
        out = chapter(args.out, t_final=args.t_final, progress=progress)
    print(out["summary_text"])
    print(f"figures in {args.out}: " + ", ".join(Path(f).name for f in out["files"]))
    return 0


#: the scenario subcommands, as data (:class:`~jaxftc.cli.common.Command`)
COMMANDS = (
    Command("list", cmd_list, "list the built-in scenarios (or, --plants, the plant kinds)",
            args=(arg("--plants", action="store_true",
                      help="list the registered plant kinds and where each comes from "
                           "(imports the plants, and the --plugin files)"),)),
    Command("show", cmd_show, "print a scenario (after overlays/overrides) as TOML",
            args=SCENARIO),
    Command("design", cmd_design, "compute and check the decoupling design of a scenario",
            description="Print the design matrices (S0, S1, T3, L0, Aq1..Aq4, L1, P02) and the "
                        "table of checks with their margins.",
            args=(*SCENARIO, arg("--json", action="store_true",
                                 help="matrices as nested lists, checks {name: {ok, value, "
                                      "margin}}, warnings"))),
    Command("simulate", cmd_simulate, "simulate a scenario (one run or a batch) and summarise it",
            description="Simulate SCENARIO with RK4 at its dt. Summary: tracking RMS over the "
                        "last 20 % of the horizon (units of q), control RMS (N, N m), per "
                        "fault channel the estimation error |f_hat - f| (mean, max) after the "
                        "fault settles, the largest |f_hat| before the first fault, and the "
                        "settling time (s).",
            args=(*SCENARIO,
                  arg("--runs", type=int, default=1, check=COUNT,
                      help="number of realisations (default 1)"),
                  arg("--seed", type=int, default=0, check=SEED, help="random seed (default 0)"),
                  arg("--t-final", type=float, default=None, check=POSITIVE,
                      help="override the horizon (s)"),
                  arg("--out", metavar="FILE.nc", check=WRITABLE,
                      help="save trajectories as NetCDF (xarray)"),
                  arg("--plot", metavar="FILE.png", check=WRITABLE,
                      help="figure of faults vs estimates and tracking errors of the first run"),
                  arg("--json", action="store_true", help="print one JSON object"))),
    Command("figures", cmd_figures, "reproduce a chapter's figures (PNG) and a summary",
            description="ch3: Figs 3.3, 3.4, 3.7, 3.8, 3.9-3.12, 3.13, 3.14; ch4: Figs 4.2, "
                        "4.3, 4.6-4.15 counterparts.",
            args=(arg("chapter", choices=["ch3", "ch4"]),
                  arg("--out", default="figures", check=WRITABLE_DIR,
                      help="output folder (default ./figures)"),
                  arg("--t-final", type=float, default=100.0, check=POSITIVE,
                      help="horizon (s), default 100"))),
)


def _runtime_args(p: argparse.ArgumentParser, top: bool = False) -> None:
    """``--cpu-devices``, ``--no-compile-cache`` and ``--plugin`` (before or after the
    subcommand)."""
    plugin_args(p, top)
    kw = {} if top else {"default": argparse.SUPPRESS}
    p.add_argument("--cpu-devices", metavar="N", **({"default": None} if top else kw),
                   help="host devices on CPU: an integer or 'auto' (default: JAXFTC_CPU_DEVICES, "
                        "else one per usable core); batches are sharded over them")
    p.add_argument("--no-compile-cache", action="store_true",
                   **({"default": False} if top else kw),
                   help="do not read or write the persistent compilation cache (default: "
                        "JAXFTC_COMPILE_CACHE, else ~/.cache/jaxftc/xla)")


def make_parser() -> argparse.ArgumentParser:
    """The `jaxftc` argument parser with every subcommand."""
    from jaxftc import __version__

    ap = argparse.ArgumentParser(
        prog="jaxftc",
        description="Fault detection, isolation, estimation and fault-tolerant control of "
                    "Euler-Lagrange systems (the thesis' AUV and your own plants), in JAX.",
    )
    ap.add_argument("--version", action="version", version=f"jaxftc {__version__}")
    _runtime_args(ap, top=True)
    sub = ap.add_subparsers(dest="command", required=True)

    for cmd in COMMANDS:
        add_command(sub, cmd)

    from jaxftc.cli import laws, studies, tune

    studies.add_parsers(sub)
    laws.add_parsers(sub)
    tune.add_parsers(sub)
    for p in sub.choices.values():
        _runtime_args(p)
    return ap


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings on the command line: one plain line, no source location."""
    print(f"jaxftc: warning: {message}", file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    """Console entry point; returns the exit status.

    Exit status: 0 done; 1 the run finished but gave no usable result (every realisation
    went NaN or diverged); 2 invalid input (a bad argument, scenario value or path: the
    message says which and how to fix it; argparse usage errors too); 3 ``tune``: the tuned
    gains were refused by the re-certification; 130 interrupted (Ctrl-C; finished chunks are
    kept and a re-run resumes).
    """
    if signal.getsignal(signal.SIGINT) is _interrupted_at_start:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    ap = make_parser()
    args = ap.parse_args(argv)
    try:  # before JAX starts: host devices and the compilation cache (jaxftc.runtime)
        runtime.configure(cpu_devices=getattr(args, "cpu_devices", None),
                          compile_cache=False if getattr(args, "no_compile_cache", False)
                          else None)
    except ValueError as e:
        print(f"jaxftc: error: {e}", file=sys.stderr)
        return 2
    if args.command not in ("list", "show"):
        runtime.watch_cache()
    show = warnings.showwarning
    warnings.showwarning = _show_warning
    try:
        load_plugin_files(args)  # after the runtime is configured: a plugin may import JAX
        return args.func(args)
    except BrokenPipeError:  # the reader stopped early (`jaxftc list | head`): not an error
        return 0
    except (ValueError, TypeError, OSError) as e:
        # ScenarioError and DesignError are ValueErrors; OSError covers missing files
        print(f"jaxftc: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxftc: interrupted; finished chunks (--out FILE.nc.chunks/) are kept: the "
              "same command resumes", file=sys.stderr)
        return 130
    finally:
        warnings.showwarning = show



def exit_now(status: int) -> None:
    """End the process with ``status``, skipping the interpreter's teardown: once JAX has run,
    Python frees its caches, the compiled programs and the XLA client one by one before the
    process ends, 0.4-0.7 s after the command's last output (measured on a 40-run threshold
    study: 0.57-0.71 s, against 0.03 s). Logging and the standard streams are flushed first;
    every file jaxftc writes is closed before its command returns. A ``--distributed`` run
    exits normally, so ``jax.distributed``'s shutdown runs."""
    import logging
    import os

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (`jaxftc ... | head`)
            pass
    try:
        from jax._src import distributed

        several = distributed.global_state.client is not None
    except Exception:  # noqa: BLE001  (another JAX: exit the ordinary way)
        several = True
    if several and status != 130:  # interrupted: JAX may be half imported, skip its teardown
        sys.exit(status)
    os._exit(status)


def console() -> None:
    """The ``jaxftc`` command: :func:`main`, then :func:`exit_now` with its status (130,
    without a traceback, when Ctrl-C comes at any moment: during start-up too)."""
    try:
        status = main()
    except KeyboardInterrupt:
        print("jaxftc: interrupted", file=sys.stderr)
        status = 130
    exit_now(status)
