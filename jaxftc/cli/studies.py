"""CLI subcommands of the Monte Carlo studies (thresholds, confusion, sweep), the
sensitivity studies (roc, detect-size, precision) and the detectability bound."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from jaxftc.cli.common import (
    CHUNK_ARG,
    COUNT,
    COUNT2,
    JSON_ARG,
    NO_SHARD_ARG,
    NONNEG,
    ONSET_ARG,
    OUT_ARG,
    POSITIVE,
    PROBABILITY,
    SEED_ARG,
    T_FINAL_ARG,
    WRITABLE,
    Command,
    add_command,
    all_failed,
    arg,
    distributed_init,
    load_scenario,
    parse_range,
    read_summary,
    resumed_line,
    scenario_arg_list,
)

#: the scenario arguments of the study commands
SCENARIO = scenario_arg_list(set_help="override a scenario value (repeatable), e.g. "
                                      "--set montecarlo.alpha=0.05")
#: the arguments every Monte Carlo study shares (after the scenario)
STUDY = (*SCENARIO, SEED_ARG, CHUNK_ARG, OUT_ARG, T_FINAL_ARG, ONSET_ARG,
         arg("--window", type=parse_range, default=None, metavar="A:B",
             help="decision window [onset + A, onset + B) s (montecarlo.window, default "
                  "5:15)"),
         NO_SHARD_ARG,
         arg("--distributed", action="store_true",
             help="multi-host: call jax.distributed.initialize() first (cluster from the "
                  "environment: SLURM, Open MPI, or JAX_COORDINATOR_ADDRESS with "
                  "--num-processes/--process-id); every host runs the same command, the "
                  "batch shards over all hosts' devices, process 0 writes --out"),
         arg("--num-processes", type=int, default=None, help=argparse.SUPPRESS),
         arg("--process-id", type=int, default=None, help=argparse.SUPPRESS),
         JSON_ARG)
#: options several studies take (each study may reword the help)
RUNS = arg("--runs", type=int, required=True, help="number of realisations", check=COUNT)
RUNS_PER_CLASS = arg("--runs-per-class", type=int, required=True, check=COUNT)
TRANSIENT = arg("--transient", type=float, default=None, check=NONNEG,
                help="s ignored at the start (default 10)")
ALPHA = arg("--alpha", type=float, default=None, check=PROBABILITY,
            help="target per-run false-alarm probability (default 0.01)")
NOISE_SCALE = arg("--noise-scale", type=float, default=None, check=NONNEG,
                  help="noise and current scale (default [montecarlo] noise_scale, 1.1)")
#: the SMO confusion study's default threshold runs (the thesis' 40, Table 3.1)
SMO_THRESHOLDS_RUNS = 40
THRESHOLDS_RUNS = arg("--thresholds-runs", type=int, default=SMO_THRESHOLDS_RUNS, check=COUNT,
                      help=f"fault-free runs for the thresholds (default {SMO_THRESHOLDS_RUNS})")
THRESHOLDS_FILE = arg("--thresholds-file", default=None, metavar="FILE",
                      help="take the thresholds from `thresholds --json` output or its .nc")
PLOT = arg("--plot", default=None, metavar="FILE.png", check=WRITABLE)


def _check_distributed(args) -> None:
    """``--num-processes``/``--process-id`` only with ``--distributed``."""
    if not getattr(args, "distributed", False) and (
            getattr(args, "num_processes", None) is not None
            or getattr(args, "process_id", None) is not None):
        raise ValueError("--num-processes/--process-id take effect only with --distributed; "
                         "add --distributed (or drop them)")


def _load(args):

    distributed_init(args)
    return load_scenario(args)


def _progress(args) -> bool:
    return not args.json and sys.stderr.isatty()


def _finish(s: dict, args, plot_fn, table) -> int:
    """Plot (``--plot`` or beside ``--out``), warn about NaN/diverged runs, print the table."""
    plot = _default_plot(args)
    if plot:
        plot_fn(s, plot)
        s["plot"] = plot
    if s["nan_runs"]:
        print(f"warning: {s['nan_runs']} of {s['runs']} runs went NaN or diverged; excluded",
              file=sys.stderr)
    _print(s, args, table)
    return all_failed(s)


def _print(s: dict, args, table) -> None:
    from jaxftc import io

    if args.json:
        from jaxftc import runtime

        print(io.dumps({**{k: v for k, v in s.items() if k != "dataset"},
                        "runtime": runtime.report()}))
    else:
        ts = s.get("threshold_study") or {}
        for line in (resumed_line({**ts, "out": f"{s['out']}.thresholds.nc" if s.get("out")
                               else None}, " (threshold study)") if ts else None,
                     resumed_line(s)):
            if line:
                print(line)
        print(table(s))
        if s.get("out"):
            print(f"results: {s['out']}")
        if s.get("plot"):
            print(f"figure: {s['plot']}")


def cmd_thresholds(args) -> int:
    """`jaxftc thresholds`: the threshold study and its table (or JSON)."""
    from jaxftc import studies as mc

    sc = _load(args)
    s = mc.thresholds(sc, args.runs, seed=args.seed, chunk=args.chunk, out=args.out,
                      t_final=args.t_final, transient=args.transient, alpha=args.alpha,
                      progress=_progress(args), shard=not args.no_shard)
    return _finish(s, args, mc.plot_thresholds, mc.thresholds_table)


def _read_thresholds(path: str) -> dict:
    """Thresholds from a ``thresholds --json`` output or a thresholds .nc (its summary)."""
    s = read_summary(path, "--thresholds-file",
                     "a `jaxftc thresholds --json` output or a thresholds .nc")
    if not isinstance(s, dict):
        raise ValueError(f"--thresholds-file {path}: expected a JSON object with "
                         "'thresholds' {channel: value}")
    if "thresholds" not in s:
        s = {"thresholds": s}
    for key in ("thresholds", "far_thresholds"):
        vals = s.get(key)
        if vals is None:
            continue
        if not isinstance(vals, dict) or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and v > 0
                for v in vals.values()):
            raise ValueError(f"--thresholds-file {path}: '{key}' must map each channel to a "
                             f"positive number, got {vals!r}")
    return s


def cmd_confusion(args) -> int:
    """`jaxftc confusion`: the isolation study, confusion matrix (or JSON)."""
    from jaxftc import studies as mc

    thr = None
    if args.thresholds_file:
        ts = _read_thresholds(args.thresholds_file)
        kind = "far_thresholds" if args.threshold_kind == "far" else "thresholds"
        if ts.get(kind) is None:
            raise ValueError(f"--thresholds-file {args.thresholds_file}: has no '{kind}'")
        thr = ts[kind]
    sc = _load(args)
    if args.thresholds_file:  # finite, and recorded for this scenario
        from jaxftc import io

        io.check_thresholds(ts, "--thresholds-file", args.thresholds_file, scenario=sc)
    s = mc.confusion(sc, args.runs_per_class, seed=args.seed, chunk=args.chunk, out=args.out,
                     thresholds_runs=SMO_THRESHOLDS_RUNS if args.thresholds_runs is None
                     else args.thresholds_runs, thr=thr, t_final=args.t_final,
                     noise_scale=args.noise_scale, threshold_kind=args.threshold_kind,
                     progress=_progress(args), shard=not args.no_shard)
    return _finish(s, args, mc.plot_confusion, mc.confusion_table)


def cmd_sweep(args) -> int:
    """Run a sweep file: ``study`` thresholds|confusion, ``scenario``, run counts, ``chunk``,
    ``seed``, ``overlays`` (scenario overlay files, e.g. tuned gains; paths relative to the
    sweep file), ``sets`` (list of KEY=VALUE) and optionally a ``grid`` {dotted.key: [values]}
    run one study per value (one compiled program serves all values that change only data;
    the library side: :mod:`jaxftc.studies.sweep`)."""
    from jaxftc import inputs, io
    from jaxftc import studies as mc
    from jaxftc.cli import detector, laws
    from jaxftc.studies import sweep

    cfg = sweep.read_sweep(args.file)
    overlays = tuple(str(sweep.sweep_path(args.file, o)) for o in cfg.get("overlays", []) or [])
    # read --compare before the (long) sweep, so a bad file fails at once
    compare = None
    if getattr(args, "compare", None):
        try:
            compare = json.loads(inputs.existing_file(args.compare, "--compare")
                                 .read_text())["points"]
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"--compare {args.compare}: not the --json output of a sweep "
                             f"({type(e).__name__}: {e})") from None
    study = cfg.get("study", "thresholds")
    grid = cfg.get("grid", {}) or {}
    out_base = args.out or cfg.get("out")
    inputs.writable(f"{out_base}.000.nc" if out_base and grid else out_base, "--out")
    inputs.figure_path(args.plot, "--plot")
    # every point's scenario is loaded (and so validated) before the first study runs
    points = sweep.sweep_points(cfg, overlays)
    results = []
    for key, val in points:
        out = None
        if out_base:
            out = f"{out_base}.{len(results):03d}.nc" if key is not None else out_base
        label, s, row = sweep.run_point(cfg, overlays, key, val, out,
                                        not args.json and sys.stderr.isatty(),
                                        glr_point=detector.sweep_point)
        results.append(row)
        if not args.json:
            text = (detector.sweep_text(s, study) if cfg.get("detector") == "glr" else
                    laws.sweep_text(s) if study == "laws" else
                    mc.thresholds_table(s) if study == "thresholds" else mc.confusion_table(s))
            resumed = [r for r in (resumed_line({**(s.get("threshold_study") or {}),
                                             "out": f"{out}.thresholds.nc" if out else None},
                                            " (threshold study)")
                                   if study == "confusion" else None, resumed_line(s)) if r]
            print(f"== {label}\n" + "".join(f"{r}\n" for r in resumed) + text)
    summary = {"study": study, "scenario": cfg["scenario"], "overlays": list(overlays),
               "points": results}
    key = sweep.numeric_confusion_key(cfg, results)
    if study == "laws":  # the crossover of the reference law and the figure (cli.laws)
        summary.update(laws.sweep_end(results, next(iter(grid), None), args.plot or (
            f"{out_base}.png" if out_base else None), args.json))
    elif key is not None:
        target = sweep.accuracy_target(cfg)
        cross = mc.accuracy_crossing([r["value"] for r in results],
                                     [r["accuracy_faulty"] for r in results], target)
        summary["target_accuracy"] = cross
        plot = args.plot or (f"{out_base}.png" if out_base else None)
        if compare is not None and not plot:
            print("warning: --compare is drawn in the plot: give --plot or --out",
                  file=sys.stderr)
        if plot:
            base = None
            if compare is not None:
                base = [r for r in compare if r.get("key") == key]
                if not base:
                    raise ValueError(f"--compare {args.compare}: no points of a sweep over "
                                     f"{key!r} in it (give the --json output of one)")
            mc.plot_sweep_accuracy(results, key, plot, target, baseline=base,
                                   labels=(Path(args.file).stem,
                                           Path(args.compare).stem if base else ""))
            summary["plot"] = str(plot)
        if not args.json:
            print(f"== isolation accuracy (faulty classes) against {key}:")
            for r in results:
                lo, hi = r["accuracy_faulty_ci"]
                print(f"  {key} = {r['value']:<10g} {r['accuracy_faulty']:.3f} "
                      f"[{lo:.3f}, {hi:.3f}]  (all classes {r['accuracy']:.3f})")
            if cross["reached_at"]:
                print(f"  {target:.1%} reached at {key} = " +
                      ", ".join(f"{v:g}" for v in cross["reached_at"]) +
                      ("; interpolated crossing(s) at " +
                       ", ".join(f"{v:.3g}" for v in cross["crossings"])
                       if cross["crossings"] else ""))
            else:
                print(f"  {target:.1%} not reached on this grid")
            if plot:
                print(f"figure: {plot}")
    elif args.plot or compare is not None:
        print("warning: --plot/--compare draw confusion and laws sweeps over a numeric grid "
              "only (--compare: confusion sweeps)",
              file=sys.stderr)
    if args.json:
        from jaxftc import runtime

        print(io.dumps({**summary, "runtime": runtime.report()}))
    return 0


def parse_factors(text: str) -> list[float]:
    """``"0.01,0.1,1"`` (a list) or ``"1e-2:1e2:9"`` (``lo:hi:n``, log-spaced)."""
    import numpy as np

    try:
        if ":" in text:
            lo, hi, n = text.split(":")
            if int(n) < 1 or not float(lo) > 0 or not float(hi) > 0:
                raise ValueError("lo, hi > 0 and n >= 1")
            out = [float(v) for v in np.geomspace(float(lo), float(hi), int(n))]
        else:
            out = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"--factors takes a list a,b,c or lo:hi:n (lo, hi > 0), got "
                         f"{text!r}") from None
    if not out or not all(np.isfinite(v) and v > 0 for v in out):
        raise ValueError(f"--factors must be positive finite numbers, got {text!r}")
    return out


def _default_plot(args) -> str | None:
    return args.plot or (str(Path(args.out).with_suffix(".png")) if args.out else None)


def cmd_roc(args) -> int:
    """`jaxftc roc`: P_D against P_FA per channel over a threshold grid, AUC (or JSON)."""
    from jaxftc import inputs
    from jaxftc import studies as mc

    ds = None
    if args.dataset:
        import xarray as xr

        inputs.existing_file(args.dataset, "--dataset")
        try:
            with xr.open_dataset(args.dataset, engine="h5netcdf") as f:
                ds = f.load()
        except (OSError, ValueError) as e:
            raise ValueError(f"--dataset {args.dataset}: not a NetCDF file of a confusion/roc "
                             f"--out ({type(e).__name__}: {e})") from None
    elif args.runs_per_class is None:
        raise ValueError("roc needs --runs-per-class N (or --dataset FILE.nc)")
    sc = _load(args)
    if ds is not None:  # the --out of a confusion/roc study of this scenario
        from jaxftc import io

        io.check_study_dataset(ds, "--dataset", args.dataset, kinds=("confusion", "roc"),
                               scenario=sc)
    s = mc.roc(sc, args.runs_per_class or 0, seed=args.seed, chunk=args.chunk, out=args.out,
               t_final=args.t_final, noise_scale=args.noise_scale,
               n_thresholds=args.n_thresholds, dataset=ds, progress=_progress(args),
               shard=not args.no_shard)
    return _finish(s, args, mc.plot_roc, mc.roc_table)


def cmd_detect_size(args) -> int:
    """`jaxftc detect-size`: P_D against fault size per channel, smallest detectable size."""
    from jaxftc import studies as mc

    thr = None
    if args.thresholds_file:
        ts = _read_thresholds(args.thresholds_file)
        thr = ts.get("far_thresholds") or ts["thresholds"]
    factors = parse_factors(args.factors) if args.factors else None
    sc = _load(args)
    s = mc.detection_vs_size(sc, args.runs_per_point, factors=factors, seed=args.seed,
                             chunk=args.chunk, out=args.out, thr=thr,
                             thresholds_runs=args.thresholds_runs, alpha=args.alpha,
                             t_final=args.t_final, noise_scale=args.noise_scale,
                             pd_target=args.pd_target, detect=args.detect,
                             progress=_progress(args), shard=not args.no_shard)
    return _finish(s, args, mc.plot_detection, mc.detection_table)


def cmd_precision(args) -> int:
    """`jaxftc precision`: the threshold study in float32 and float64, compared."""
    from jaxftc import studies as mc

    sc = _load(args)
    s = mc.precision(sc, args.runs, seed=args.seed, chunk=args.chunk, out=args.out,
                     t_final=args.t_final, transient=args.transient, alpha=args.alpha,
                     rtol=args.rtol, deterministic=not args.no_deterministic,
                     progress=_progress(args), shard=not args.no_shard)
    s.pop("datasets", None)
    _print(s, args, mc.precision_table)
    return 0


def cmd_detectability(args) -> int:
    """`jaxftc detectability`: the information-theoretic ceiling on the isolation study."""
    from jaxftc import detectability as dt

    sc = _load(args)
    try:
        onsets = ([float(v) for v in args.onsets.split(",") if v.strip()]
                  if "," in args.onsets else int(args.onsets))
    except ValueError:
        raise ValueError(f"--onsets takes a count N or times T1,T2,.. (s), got "
                         f"{args.onsets!r}") from None
    s = dt.study(sc, noise_scale=args.noise_scale, outputs=args.outputs, onsets=onsets,
                 t_dec=args.t_dec, alpha=args.alpha, target=args.target)
    _print(s, args, dt.table)
    return 0


def _study(name: str, run, help: str, *, args: tuple, **kw) -> Command:
    """A Monte Carlo study command: :data:`STUDY`'s arguments, then ``args``."""
    return Command(name, run, help, args=(*STUDY, *args), check=_check_distributed, **kw)


def commands() -> tuple[Command, ...]:
    """The Monte Carlo subcommands, as data (:class:`~jaxftc.cli.common.Command`)."""
    from jaxftc.cli import detector

    plot_beside = "(default FILE.png beside --out)"
    return (
        _study("thresholds", cmd_thresholds, "Monte Carlo threshold setting (Tables 3.1/4.1)",
                description="""
                    Fault-free realisations of SCENARIO (its faults removed), one jitted batch
                    per chunk; per channel the largest filtered residual |r| after the transient
                    over all runs (the thesis' rule), and the threshold for a target per-run
                    false-alarm probability with an exact Clopper-Pearson bound.
                """,
                args=(RUNS, TRANSIENT, ALPHA, PLOT.but(
                    help=f"histograms of the per-run maxima vs the thresholds {plot_beside}")),
                glr=detector.cmd_thresholds),
        _study("confusion", cmd_confusion,
                "Monte Carlo fault isolation: confusion matrix (Table 3.2)",
                description="""
                    One fault per run (classes fa1..fa3, fs, none), onset uniform in [20, 40] s,
                    noise and current 10 % larger; decision: the largest ratio of mean |r_j|
                    over [onset+5, onset+15] s to its threshold, 'none' if all are below 1.
                    Thresholds from a fault-free study at nominal noise.
                """,
                args=(RUNS_PER_CLASS,
                      THRESHOLDS_RUNS.but(default=None, help=(
                          "fault-free runs for the thresholds (default: 40 for --detector smo, "
                          "the thesis' rule; for --detector glr 10 / alpha, 1000 at its 1 %% "
                          "false-alarm target, the runs docs/detectors.md's table used)")),
                      THRESHOLDS_FILE,
                      arg("--threshold-kind", choices=["max", "far"], default=None,
                          help="max (thesis rule, default) or far (alpha quantile)"),
                      NOISE_SCALE.but(help="noise and current scale (default 1.1)"),
                      PLOT.but(help=f"heat map of the matrix {plot_beside}")),
                glr=detector.cmd_confusion),
        Command("sweep", cmd_sweep, "run a sweep definition (sweeps/*.toml)",
                description="""
                    Run one study per value of the sweep's [grid] key. A confusion sweep over a
                    numeric grid also reports the isolation accuracy (faulty classes) per point,
                    where it reaches target_accuracy (default the thesis' 87.5 %) and plots
                    accuracy against the swept value.
                """,
                args=(arg("file", help="sweep TOML"),
                      arg("--out", default=None, help="results base name (.nc)"),
                      arg("--plot", default=None, metavar="FILE.png",
                          help="accuracy against the swept value (confusion sweeps; default "
                               "OUT.png when an out base name is set)"),
                      arg("--compare", default=None, metavar="SWEEP.json",
                          help="draw a second sweep over the same key (the --json output of "
                               "an earlier run, e.g. with the default gains) beside this one "
                               "in the plot"),
                      arg("--json", action="store_true"))),
        _study("roc", cmd_roc,
                "ROC per residual channel: detection vs false-alarm probability",
                description="""
                    One confusion-style batch (classes fa1..fa3, fs, none; onset, window, noise
                    scale and faults as in `confusion`). Per residual channel j the decision
                    statistic mean |r_j| over [onset+5, onset+15) s of the runs of j's class
                    (detections) and of class none (false alarms); over a grid of log-spaced
                    thresholds spanning them P_D and P_FA, the area under the curve
                    (Mann-Whitney) and P_D at P_FA <= 1, 5, 10 %.
                """,
                args=(
                      arg("--runs-per-class", type=int, default=None, check=COUNT,
                          help="runs of each class (required unless --dataset)"),
                      NOISE_SCALE,
                      arg("--n-thresholds", type=int, default=200, check=COUNT2,
                          help="points of the threshold grid (default 200)"),
                      arg("--dataset", default=None, metavar="FILE.nc",
                          help="summarise an existing confusion/roc --out file instead of "
                               "running"),
                      PLOT.but(help=f"P_D vs P_FA per channel, log x {plot_beside}")),
                glr=detector.cmd_roc),
        _study("detect-size", cmd_detect_size,
                "detection probability vs fault size; smallest detectable fault",
                description="""
                    One batch: each faulty class (fa1..fa3, fs) at its nominal size times each
                    factor of a log-spaced grid (per-realisation data, one compile). Thresholds:
                    the false-alarm-rate thresholds at --alpha of a fault-free study. A run is
                    detected on channel j if |r_j| passes T_j within [onset, onset+15) s
                    (--detect exceed) or if mean |r_j| over the decision window does (--detect
                    mean). Reports P_D per channel and size and the smallest size with P_D >=
                    --pd-target.
                """,
                args=(
                      arg("--runs-per-point", type=int, required=True, check=COUNT,
                          help="runs per (class, factor)"),
                      arg("--factors", default=None, metavar="LIST|LO:HI:N",
                          help="magnitude factors: a,b,c or lo:hi:n log-spaced (default "
                               "1e-2:1e2:9)"),
                      ALPHA.but(help="false-alarm rate of the thresholds (default 0.01)"),
                      arg("--pd-target", type=float, default=0.9, check=PROBABILITY,
                          help="detection probability of the smallest detectable size "
                               "(default 0.9)"),
                      arg("--detect", choices=["exceed", "mean"], default="exceed",
                          help="detection rule (default exceed)"),
                      THRESHOLDS_RUNS.but(default=100, help="fault-free runs for the "
                                                            "thresholds (default 100)"),
                      THRESHOLDS_FILE.but(help="take the thresholds (far_thresholds) from "
                                               "`thresholds --json` output or its .nc"),
                      NOISE_SCALE.but(default=1.0, help="noise and current scale of the "
                                                        "detection runs (default 1: the "
                                                        "thresholds' noise)"),
                      PLOT.but(help=f"P_D vs size per channel {plot_beside}"))),
        _study("precision", cmd_precision,
                "float32 vs float64: the threshold study in both, compared",
                description="""
                    The same fault-free threshold study (same seeds) with the closed loop in
                    float64 and cast to float32. Per channel both thresholds and their relative
                    difference, a Kolmogorov-Smirnov test of the per-run maxima (the same seed
                    draws other noise in float32), the rounding floor of a noise-free run in
                    both, NaN/diverged counts, run times and whether float32 is good enough for
                    sweeps.
                """,
                args=(RUNS.but(help="realisations per precision"), TRANSIENT, ALPHA,
                      arg("--rtol", type=float, default=1e-2, check=POSITIVE,
                          help="largest float32 rounding floor, relative to the threshold "
                               "(default 0.01)"),
                      arg("--no-deterministic", action="store_true",
                          help="skip the noise-free rounding-floor runs (two compiles "
                               "fewer)"))),
        Command("detectability", cmd_detectability,
                "what any detector could do: d' per class and accuracy ceilings",
                description="""
                    Upper bound on the isolation study for a detector that knows the onset, the
                    fault size, the input, the initial state and the current and sees the
                    outputs once per noise hold: per faulty class the noise-free output
                    difference with and without the fault under the same input, its
                    Neyman-Pearson deflection d' over (onset, onset + 15] s, P_D at the
                    false-alarm rate, the accuracy ceilings (at that rate, at the best rate,
                    Bayes-optimal) and the noise at which they reach 87.5 % (the thesis).
                    Beside it the realistic bound: the known-size LLR's d' when the state and
                    the current are estimated by the Kalman filter (onset and size known),
                    with P_D averaged over the study's onset distribution.
                """,
                args=(*SCENARIO,
                      NOISE_SCALE.but(help="noise sigma and dc(0) scale (default [montecarlo] "
                                           "noise_scale, 1.1)"),
                      arg("--outputs", default=None, metavar="I,J,..",
                          help="1-based output rows the detector uses, e.g. 4,5,6 for the "
                               "velocity sensors (default all)"),
                      arg("--onsets", default="5", metavar="N|T1,T2,..",
                          help="onsets: N evenly spaced over [montecarlo] onset (default 5) "
                               "or a list of times (s)"),
                      arg("--t-dec", type=float, default=None, check=POSITIVE,
                          help="s after the onset the detector sees (default the decision "
                               "window's end, 15)"),
                      ALPHA.but(help="false-alarm probability of P_D and of the ceilings "
                                     "(default [montecarlo] alpha, 0.01)"),
                      arg("--target", type=float, default=0.875, check=PROBABILITY,
                          help="accuracy whose noise level is reported (default 0.875)"),
                      arg("--json", action="store_true", help="print one JSON object"))),
    )


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Register the Monte Carlo subcommands on the ``jaxftc`` parser."""
    for cmd in commands():
        add_command(sub, cmd)
