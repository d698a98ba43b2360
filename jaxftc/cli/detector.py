"""``--detector glr`` of ``jaxftc thresholds`` and ``jaxftc confusion``: the EKF + GLR bank of
:mod:`jaxftc.detectors` instead of the SMO residuals (``--detector smo``, the default)."""

from __future__ import annotations

import argparse

DETECTORS = ("smo", "glr")
#: options of the SMO studies the GLR study does not take yet (refused, not ignored)
_UNSUPPORTED = ("out", "plot", "thresholds_file", "threshold_kind", "distributed")


def attach(p: argparse.ArgumentParser, smo_cmd, glr_cmd) -> None:
    """Add ``--detector`` to a study's parser; ``glr`` runs ``glr_cmd(args, scenario)``
    instead of ``smo_cmd(args)``."""
    add_option(p)

    def run(args):
        if args.detector != "glr":
            return smo_cmd(args)
        from jaxftc.cli.common import load_scenario

        _check(args)
        return glr_cmd(args, load_scenario(args))

    p.set_defaults(func=run)


def add_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--detector", choices=DETECTORS, default="smo",
                   help="smo: the thesis' residuals, low-pass-filtered SMO fault estimates "
                        "(default); glr: an EKF on the model plant with the current as a state "
                        "and a Willsky-Jones GLR bank on its innovations (docs/detectors.md); "
                        "prints the four variants (known/unknown size x per decision/whole "
                        "run); no --out/--plot yet")


def _check(args) -> None:
    from jaxftc import inputs

    for name in _UNSUPPORTED:
        v = getattr(args, name, None)
        if v not in (None, False):
            raise ValueError(f"--{name.replace('_', '-')} is not supported with --detector glr "
                             "yet; drop it (or use --detector smo)")
    if getattr(args, "chunk", None) is not None:
        inputs.count(args.chunk, "--chunk")
    inputs.positive(getattr(args, "t_final", None), "--t-final")


def _emit(s: dict, args, text: str) -> None:
    from jaxftc import io, runtime

    if args.json:
        print(io.dumps({**s, "detector": "glr", "runtime": runtime.report()}))
    else:
        print(text)
        print(f"(compile {s.get('compile_s', 0.0):.1f} s, run {s.get('run_s', 0.0):.1f} s, "
              f"wall {s.get('wall_s', 0.0):.1f} s)")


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


def cmd_thresholds(args, sc) -> int:
    """``jaxftc thresholds NAME --detector glr`` (arguments checked by :func:`attach`)."""
    from jaxftc.detectors import study

    s = study.thresholds(sc, args.runs, seed=args.seed,
                         alpha=0.01 if args.alpha is None else args.alpha,
                         chunk=args.chunk or 100, transient=args.transient,
                         t_final=args.t_final)
    _emit(s, args, thresholds_text(s))
    return _failed(s)


def cmd_confusion(args, sc) -> int:
    """``jaxftc confusion NAME --detector glr`` (arguments checked by :func:`attach`)."""
    from jaxftc.detectors import study

    s = study.confusion(sc, args.runs_per_class, seed=args.seed,
                        thresholds_runs=args.thresholds_runs, chunk=args.chunk or 100,
                        noise_scale=args.noise_scale, t_final=args.t_final)
    _emit(s, args, study.table(s))
    return _failed(s)


def _failed(s: dict) -> int:
    from jaxftc.cli.studies import _all_failed

    return _all_failed(s)
