"""``--detector glr`` of ``jaxftc thresholds`` and ``jaxftc confusion``: the EKF + GLR bank of
:mod:`jaxftc.detectors` instead of the SMO residuals (``--detector smo``, the default)."""

from __future__ import annotations


def _plot_path(args) -> str | None:
    from pathlib import Path

    out = getattr(args, "out", None)
    return getattr(args, "plot", None) or (str(Path(out).with_suffix(".png")) if out else None)


def _emit(s: dict, args, text: str, plot_fn=None) -> None:
    from jaxftc import io, runtime
    from jaxftc.cli.common import resumed_line

    plot = _plot_path(args)
    if plot and plot_fn is not None:
        plot_fn(s, plot)
        s["plot"] = plot
    if args.json:
        print(io.dumps({**{k: v for k, v in s.items() if k != "dataset"}, "detector": "glr",
                        "runtime": runtime.report()}))
        return
    ts = s.get("threshold_study") or {}
    for line in (resumed_line({**ts, "out": f"{s['out']}.thresholds.nc" if s.get("out")
                           else None}, " (threshold study)") if ts else None, resumed_line(s)):
        if line:
            print(line)
    print(text)
    print(f"(compile {s.get('compile_s', 0.0):.1f} s, run {s.get('run_s', 0.0):.1f} s, "
          f"wall {s.get('wall_s', 0.0):.1f} s)")
    if s.get("out"):
        print(f"results: {s['out']}")
    if s.get("plot"):
        print(f"figure: {s['plot']}")


def sweep_point(cfg, sc, label: str, kw: dict) -> tuple[dict, dict]:
    """One point of a ``detector = "glr"`` sweep (:mod:`jaxftc.detectors.study`); the row's
    accuracies are those of ``variant`` (default the known-size LLR per decision). Without
    ``thresholds_runs`` a confusion sweep's thresholds take :func:`glr.confusion
    <jaxftc.detectors.study.confusion>`'s default, as ``jaxftc confusion --detector glr``:
    :func:`~jaxftc.detectors.study.default_thresholds_runs` (1000 at alpha 1 %)."""
    from jaxftc.detectors import study as glr

    variant = cfg.get("variant", "llr_decision")
    if variant not in glr.VARIANTS:
        raise ValueError(f"sweep: variant must be one of {list(glr.VARIANTS)}, got {variant!r}")
    kw = {**kw, "chunk": kw["chunk"] or 100}
    kw.pop("progress")
    if cfg.get("study", "thresholds") == "thresholds":
        s = glr.thresholds(sc, int(cfg.get("runs", 40)), **kw)
        return s, {"point": label, "thresholds": s["thresholds"], "nan_runs": s["nan_runs"]}
    tr = cfg.get("thresholds_runs")  # None: glr.confusion's own default (10 / alpha runs)
    s = glr.confusion(sc, int(cfg.get("runs_per_class", 40)),
                      thresholds_runs=None if tr is None else int(tr),
                      noise_scale=cfg.get("noise_scale"), **kw)
    v = s["variants"][variant]
    none = v["class_accuracy"].get("none", {})
    return s, {"point": label, "variant": variant,
               "accuracy_faulty": v["accuracy_faulty"],
               "accuracy_faulty_ci": v["accuracy_faulty_ci"], "accuracy": v["accuracy"],
               "matrix": v["matrix"],
               "false_alarms_none": none.get("n", 0) - none.get("correct", 0),
               "nan_runs": s["nan_runs"],
               "accuracy_faulty_variants": {k: r["accuracy_faulty"]
                                            for k, r in s["variants"].items()}}



def sweep_text(s: dict, study: str) -> str:
    """A GLR sweep point's table (thresholds or the four variants' accuracies)."""
    from jaxftc.detectors import study as glr

    return thresholds_text(s) if study == "thresholds" else glr.table(s)


def read_thresholds(path: str) -> dict:
    """GLR thresholds ``{variant: {hypothesis: T}}`` from a ``thresholds --detector glr``
    ``--json`` output or its ``--out`` file (the summary in ``summary_json``)."""
    import json

    from jaxftc import inputs

    p = inputs.existing_file(path, "--thresholds-file")
    try:
        if p.suffix == ".nc":
            import xarray as xr

            with xr.open_dataset(p, engine="h5netcdf") as ds:
                s = json.loads(ds.attrs["summary_json"])
        else:
            s = json.loads(p.read_text())
    except (KeyError, OSError, ValueError) as e:
        raise ValueError(f"--thresholds-file {path}: not a `jaxftc thresholds --detector glr` "
                         f"--json output or --out file ({type(e).__name__}: {e})") from None
    if not isinstance(s, dict) or s.get("detector") != "glr" or "thresholds" not in s:
        raise ValueError(f"--thresholds-file {path}: not GLR thresholds (make them with "
                         "`jaxftc thresholds NAME --detector glr --json` or --out; SMO "
                         "thresholds serve --detector smo only)")
    return s["thresholds"]


def thresholds_text(s: dict) -> str:
    """Thresholds per variant and hypothesis, with the false-alarm rate at the runs' own
    decision times (Clopper-Pearson interval)."""
    hyps = s["hypotheses"]
    lines = [f"GLR thresholds, {s['runs']} fault-free runs, alpha {s['alpha']:g} (joint over "
             "hypotheses)", "", "| variant | " + " | ".join(hyps) + " | false alarms |",
             "|" + "---|" * (len(hyps) + 2)]
    for v, thr in s["thresholds"].items():
        f = s["far"][v]
        lo, hi = f["ci"]
        lines.append(f"| {v} | " + " | ".join(f"{thr[h]:.4g}" for h in hyps)
                     + f" | {f['exceed']}/{f['n']} [{100 * lo:.2f}, {100 * hi:.2f}] % |")
    return "\n".join(lines)


def _shard(args) -> bool:
    return not getattr(args, "no_shard", False)


def cmd_thresholds(args, sc) -> int:
    """``jaxftc thresholds NAME --detector glr`` (arguments checked by :func:`jaxftc.cli.common.attach_detector`)."""
    from jaxftc.detectors import report, study

    s = study.thresholds(sc, args.runs, seed=args.seed,
                         alpha=0.01 if args.alpha is None else args.alpha,
                         chunk=args.chunk or 100, transient=args.transient,
                         t_final=args.t_final, out=args.out, shard=_shard(args))
    _emit(s, args, thresholds_text(s), report.plot_thresholds)
    return _failed(s)


def cmd_confusion(args, sc) -> int:
    """``jaxftc confusion NAME --detector glr`` (arguments checked by :func:`jaxftc.cli.common.attach_detector`)."""
    from jaxftc.detectors import report, study

    thr = read_thresholds(args.thresholds_file) if args.thresholds_file else None
    s = study.confusion(sc, args.runs_per_class, seed=args.seed, thr=thr,
                        thresholds_runs=args.thresholds_runs, chunk=args.chunk or 100,
                        noise_scale=args.noise_scale, t_final=args.t_final, out=args.out,
                        shard=_shard(args))
    _emit(s, args, study.table(s), report.plot_confusion)
    return _failed(s)


def cmd_roc(args, sc) -> int:
    """``jaxftc roc NAME --detector glr``: AUC and P_D at 1/5/10 % false alarms of every
    variant's statistic per class (arguments checked by :func:`jaxftc.cli.common.attach_detector`)."""
    from jaxftc import inputs
    from jaxftc.detectors import report, study

    if args.runs_per_class is None:
        raise ValueError("roc --detector glr needs --runs-per-class N")
    inputs.count(args.runs_per_class, "--runs-per-class")
    s = study.roc(sc, args.runs_per_class, seed=args.seed, chunk=args.chunk or 100,
                  noise_scale=args.noise_scale, t_final=args.t_final, out=args.out,
                  shard=_shard(args))
    _emit(s, args, study.roc_table(s), report.plot_roc)
    return _failed(s)


def _failed(s: dict) -> int:
    from jaxftc.cli.common import all_failed

    return all_failed(s)
