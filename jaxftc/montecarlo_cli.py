"""CLI subcommands of the Monte Carlo studies (thresholds, confusion, sweep)."""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path


def _common(p: argparse.ArgumentParser, scenario: bool = True) -> None:
    if scenario:
        p.add_argument("scenario", help="built-in scenario name or a .toml path")
        p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                       help="override a scenario value (repeatable), e.g. "
                            "--set montecarlo.alpha=0.05")
        p.add_argument("--overlay", action="append", default=[], metavar="FILE.toml",
                       help="partial scenario merged on top (repeatable)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0): realisation i "
                                                       "uses fold_in(key(seed), i)")
    p.add_argument("--chunk", type=int, default=None,
                   help="realisations per compiled call (default [montecarlo] chunk or 200)")
    p.add_argument("--out", metavar="FILE.nc", default=None,
                   help="per-realisation results (xarray NetCDF); finished chunks go to "
                        "FILE.nc.chunks/ at once and a re-run with the same arguments resumes")
    p.add_argument("--t-final", type=float, default=None, help="override the horizon (s)")
    p.add_argument("--no-shard", action="store_true",
                   help="do not shard the batch over jax.devices()")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _load(args):
    from jaxftc import scenarios

    return scenarios.load(args.scenario, overlays=tuple(args.overlay), sets=tuple(args.sets))


def _progress(args) -> bool:
    return not args.json and sys.stderr.isatty()


def _print(s: dict, args, table) -> None:
    from jaxftc import io

    if args.json:
        print(io.dumps({k: v for k, v in s.items() if k != "dataset"}))
    else:
        print(table(s))
        if s.get("out"):
            print(f"results: {s['out']}")
        if s.get("plot"):
            print(f"figure: {s['plot']}")


def cmd_thresholds(args) -> int:
    """`jaxftc thresholds`: the threshold study and its table (or JSON)."""
    from jaxftc import montecarlo as mc

    sc = _load(args)
    s = mc.thresholds(sc, args.runs, seed=args.seed, chunk=args.chunk, out=args.out,
                      t_final=args.t_final, transient=args.transient, alpha=args.alpha,
                      progress=_progress(args), shard=not args.no_shard)
    plot = args.plot or (str(Path(args.out).with_suffix(".png")) if args.out else None)
    if plot:
        mc.plot_thresholds(s, plot)
        s["plot"] = plot
    if s["nan_runs"]:
        print(f"warning: {s['nan_runs']} of {s['runs']} runs went NaN or diverged; excluded",
              file=sys.stderr)
    _print(s, args, mc.thresholds_table)
    return 0


def _read_thresholds(path: str) -> dict:
    """Thresholds from a ``thresholds --json`` output or a thresholds .nc (its summary)."""
    p = Path(path)
    if p.suffix == ".nc":
        import xarray as xr

        with xr.open_dataset(p, engine="h5netcdf") as ds:
            s = json.loads(ds.attrs["summary_json"])
    else:
        s = json.loads(p.read_text())
    if "thresholds" in s:
        return s
    return {"thresholds": s}


def cmd_confusion(args) -> int:
    """`jaxftc confusion`: the isolation study, confusion matrix (or JSON)."""
    from jaxftc import montecarlo as mc

    sc = _load(args)
    thr = None
    if args.thresholds_file:
        ts = _read_thresholds(args.thresholds_file)
        thr = ts["far_thresholds"] if args.threshold_kind == "far" else ts["thresholds"]
    s = mc.confusion(sc, args.runs_per_class, seed=args.seed, chunk=args.chunk, out=args.out,
                     thresholds_runs=args.thresholds_runs, thr=thr, t_final=args.t_final,
                     noise_scale=args.noise_scale, threshold_kind=args.threshold_kind,
                     progress=_progress(args), shard=not args.no_shard)
    plot = args.plot or (str(Path(args.out).with_suffix(".png")) if args.out else None)
    if plot:
        mc.plot_confusion(s, plot)
        s["plot"] = plot
    if s["nan_runs"]:
        print(f"warning: {s['nan_runs']} of {s['runs']} runs went NaN or diverged; excluded",
              file=sys.stderr)
    _print(s, args, mc.confusion_table)
    return 0


def cmd_sweep(args) -> int:
    """Run a sweep file: ``study`` thresholds|confusion, ``scenario``, run counts, ``chunk``,
    ``seed``, ``sets`` (list of KEY=VALUE) and optionally a ``grid`` {dotted.key: [values]}
    run one study per value (one compiled program serves all values that change only data)."""
    from jaxftc import io, scenarios
    from jaxftc import montecarlo as mc

    cfg = tomllib.loads(Path(args.file).read_text())
    study = cfg.get("study", "thresholds")
    if study not in ("thresholds", "confusion"):
        raise ValueError(f"sweep study must be 'thresholds' or 'confusion', got {study!r}")
    grid = cfg.get("grid", {}) or {}
    if len(grid) > 1:
        raise ValueError("a sweep grid takes one key (several: not yet supported)")
    points = [(None, None)] if not grid else [(k, v) for k, vs in grid.items() for v in vs]
    out_base = args.out or cfg.get("out")
    results = []
    for key, val in points:
        sets = list(cfg.get("sets", []))
        label = "base"
        if key is not None:
            sets.append(f"{key}={json.dumps(val)}")
            label = f"{key}={val}"
        sc = scenarios.load(cfg["scenario"], sets=tuple(sets))
        out = None
        if out_base:
            out = f"{out_base}.{len(results):03d}.nc" if key is not None else out_base
        kw = dict(seed=int(cfg.get("seed", 0)), chunk=cfg.get("chunk"), out=out,
                  progress=not args.json and sys.stderr.isatty())
        if study == "thresholds":
            s = mc.thresholds(sc, int(cfg.get("runs", 40)), **kw)
            row = {"point": label, "thresholds": s["thresholds"],
                   "far_thresholds": s["far_thresholds"], "nan_runs": s["nan_runs"]}
            text = mc.thresholds_table(s)
        else:
            s = mc.confusion(sc, int(cfg.get("runs_per_class", 40)),
                             thresholds_runs=int(cfg.get("thresholds_runs", 40)),
                             noise_scale=cfg.get("noise_scale"), **kw)
            row = {"point": label, "accuracy_faulty": s["accuracy_faulty"],
                   "accuracy": s["accuracy"], "matrix": s["matrix"],
                   "false_alarms_none": s["false_alarms_none"], "nan_runs": s["nan_runs"]}
            text = mc.confusion_table(s)
        row["wall_s"] = s["wall_s"]
        results.append(row)
        if not args.json:
            print(f"== {label}\n{text}")
    if args.json:
        print(io.dumps({"study": study, "scenario": cfg["scenario"], "points": results}))
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Register the Monte Carlo subcommands on the ``jaxftc`` parser."""
    p = sub.add_parser(
        "thresholds", help="Monte Carlo threshold setting (Tables 3.1/4.1)",
        description="Fault-free realisations of SCENARIO (its faults removed), one jitted "
                    "batch per chunk; per channel the largest filtered residual |r| after the "
                    "transient over all runs (the thesis' rule), and the threshold for a "
                    "target per-run false-alarm probability with an exact Clopper-Pearson "
                    "bound.")
    _common(p)
    p.add_argument("--runs", type=int, required=True, help="number of realisations")
    p.add_argument("--transient", type=float, default=None,
                   help="s ignored at the start (default 10)")
    p.add_argument("--alpha", type=float, default=None,
                   help="target per-run false-alarm probability (default 0.01)")
    p.add_argument("--plot", default=None, metavar="FILE.png",
                   help="histograms of the per-run maxima vs the thresholds (default FILE.png "
                        "beside --out)")
    p.set_defaults(func=cmd_thresholds)

    p = sub.add_parser(
        "confusion", help="Monte Carlo fault isolation: confusion matrix (Table 3.2)",
        description="One fault per run (classes fa1..fa3, fs, none), onset uniform in "
                    "[20, 40] s, noise and current 10 %% larger; decision: the largest ratio "
                    "of mean |r_j| over [onset+5, onset+15] s to its threshold, 'none' if all "
                    "are below 1. Thresholds from a fault-free study at nominal noise.")
    _common(p)
    p.add_argument("--runs-per-class", type=int, required=True)
    p.add_argument("--thresholds-runs", type=int, default=40,
                   help="fault-free runs for the thresholds (default 40)")
    p.add_argument("--thresholds-file", default=None, metavar="FILE",
                   help="take the thresholds from `thresholds --json` output or its .nc")
    p.add_argument("--threshold-kind", choices=["max", "far"], default=None,
                   help="max (thesis rule, default) or far (alpha quantile)")
    p.add_argument("--noise-scale", type=float, default=None,
                   help="noise and current scale (default 1.1)")
    p.add_argument("--plot", default=None, metavar="FILE.png",
                   help="heat map of the matrix (default FILE.png beside --out)")
    p.set_defaults(func=cmd_confusion)

    p = sub.add_parser("sweep", help="run a sweep definition (sweeps/*.toml)")
    p.add_argument("file", help="sweep TOML")
    p.add_argument("--out", default=None, help="results base name (.nc)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_sweep)
