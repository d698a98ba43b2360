"""CLI subcommand ``jaxftc tune``: gradient tuning of the gains (issue 7, reference §7).

``add_parsers(sub)`` registers the subcommand on the ``jaxftc`` sub-parsers (called from
:func:`jaxftc.cli.make_parser`).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
import warnings

from jaxftc.cli.common import (
    COUNT,
    NONNEG,
    POSITIVE,
    SEED,
    Arg,
    Command,
    add_command,
    arg,
    load_scenario,
    scenario_arg_list,
)
from jaxftc.protocol import TRANSIENT

#: defaults sized to finish within 30 minutes on the 2-core development CPU (docs/tuning.md)
DEFAULT_STEPS = 12
DEFAULT_BATCH = 4
#: pre-fault window start of the isolation loss: the thresholds' 10 s transient (reference §6)
ISOLATION_PREFAULT_START = TRANSIENT


def _toml_out(v, name: str) -> None:
    """``--out``: a writable scenario overlay path ending in .toml (None passes)."""
    from jaxftc import inputs

    if v is not None:
        if not str(v).endswith(".toml"):
            raise ValueError(f"{name} {v}: the overlay is a scenario file; give a name ending "
                             "in .toml")
        inputs.writable(v, name)


def _steps(v, name: str) -> None:
    from jaxftc import inputs

    inputs.count(v, name, minimum=0)


def _check(args) -> None:
    """What involves several arguments."""
    if args.compress_faults and args.t_final is None:
        raise ValueError("--compress-faults needs --t-final")
    if args.isolation_window is not None:
        a, b = args.isolation_window
        if not 0 <= a < b:
            raise ValueError(f"--isolation-window A B needs 0 <= A < B, got {a:g} {b:g}")


def _weight(term: str, default: float | None, text: str) -> Arg:
    return arg(f"--{term}-weight", type=float, default=default, check=NONNEG,
               help=f"weight of the {text}")


def command() -> Command:
    """``jaxftc tune`` as data (:class:`~jaxftc.cli.common.Command`)."""
    from jaxftc._tuning_names import DEFAULT_PARAMS, DEFAULT_PARAMS_FTC2, LOSSES, MODES, TUNABLE

    return Command(
        "tune", cmd_tune, "tune gains by gradient descent through the simulated closed loop",
        description="Minimise the default loss (tracking mean square over the run + per fault "
                    "channel the mean square of (f_hat - f) / |f| after the fault settles; "
                    "docs/tuning.md) or the isolation loss (--loss isolation: per fault channel "
                    "the log of rms(residual before the faults) / mean(residual over the "
                    "decision window [onset + 5, onset + 15) s)) over a batch of noise/current "
                    "realisations with optax Adam, report it on held-out realisations (another "
                    "seed), re-certify the tuned gains (design checks, rho bounds, RK4 "
                    "stiffness bound, scheme-2 checks) and optionally write them as a scenario "
                    "overlay. Exit status 3: the tuned gains were refused by the "
                    "re-certification.",
        parser_kw={"formatter_class": argparse.ArgumentDefaultsHelpFormatter},
        check=_check,
        args=(
            *scenario_arg_list(overlay_help="partial scenario merged on top before tuning "
                                            "(repeatable)"),
            arg("--params", default=None,
                help=f"comma list of parameters to tune, from {','.join(TUNABLE)} (default "
                     f"{','.join(DEFAULT_PARAMS)}; {','.join(DEFAULT_PARAMS_FTC2)} for the ftc2 "
                     "controller; --loss isolation: rho2,delta2,tau_f, for ftc2 "
                     "rho_c,delta_c,tau_f, with loop.residual = \"eso\" omega_e,tau_f); a user "
                     "controller's declared parameters as controller.NAME (observer.NAME, "
                     "residual.NAME), kept in their declared bounds (docs/controllers.md)"),
            arg("--loss", choices=LOSSES, default="default",
                help="default: the fixed default loss (tracking + estimate terms); isolation: "
                     "the log inverse signal-to-noise ratio of the residuals per fault "
                     "channel, aimed at `jaxftc confusion` (docs/tuning.md); the --*-weight "
                     "options add terms to either"),
            arg("--steps", type=int, default=DEFAULT_STEPS, check=_steps,
                help="optimiser steps"),
            arg("--batch", type=int, default=DEFAULT_BATCH, check=COUNT,
                help="training realisations (seed S)"),
            arg("--heldout", type=int, default=None, check=COUNT,
                help="held-out realisations (seed S + 1000003; default: --batch)"),
            arg("--seed", type=int, default=0, check=SEED,
                help="random seed of the training batch"),
            arg("--t-final", type=float, default=None, check=POSITIVE,
                help="tuning horizon (s); default: the scenario's"),
            arg("--compress-faults", action="store_true",
                help="scale the fault times by t_final / (scenario horizon) so every fault and "
                     "its estimate window fits a shorter --t-final"),
            arg("--lr", type=float, default=0.1, check=POSITIVE,
                help="Adam learning rate in the unconstrained parameter space"),
            arg("--clip", type=float, default=1.0, check=POSITIVE,
                help="global-norm clip of the gradient of loss / loss_before"),
            arg("--mode", choices=MODES, default="auto",
                help="differentiation mode (auto: forward for <= 16 scalar parameters, "
                     "checkpointed reverse above; the measured choice, docs/tuning.md)"),
            _weight("tracking", None, "tracking term (default 1; 0 with --loss isolation)"),
            _weight("estimate", None,
                    "raw-estimate terms (default 1; 0 with --loss isolation)"),
            _weight("isolation", None,
                    "isolation terms (default 0; 1 with --loss isolation)"),
            _weight("effort", 0.0, "control-effort term (N^2)"),
            _weight("residual", 0.0, "filtered-residual error term (depends on tau_f)"),
            _weight("prefault", 0.0, "pre-fault residual term (false-alarm surrogate)"),
            arg("--prefault-start", type=float, default=None, check=NONNEG,
                help="start (s) of the pre-fault window (default 1 s; 10 s with the "
                     "isolation loss: the thresholds' transient)"),
            arg("--tracking-start", type=float, default=None, check=NONNEG,
                help="start (s) of the tracking and effort window (default 0: the whole "
                     "run; e.g. the last 20 %% a laws study measures)"),
            arg("--isolation-faults", action="store_true",
                help="replace the scenario's faults by one fault at a time with the confusion "
                     "study's sizes (actuator steps as 15 s pulses 5 s apart from 25 s, the "
                     "sensor ramp last; tuning.isolation_faults), so each decision window sees "
                     "its own fault only"),
            arg("--isolation-window", type=float, nargs=2, default=None, metavar=("A", "B"),
                help="decision window [onset + A, onset + B) s of the isolation terms "
                     "(default 5 15, that of `jaxftc confusion`)"),
            arg("--out", metavar="FILE.toml", default=None, check=_toml_out,
                help="write the tuned gains as a scenario overlay ([gains], [design] lambda1) "
                     "for simulate/thresholds/confusion --overlay"),
            arg("--json", action="store_true", help="print one JSON object"),
        ))


def add_parsers(sub) -> None:
    """Register ``tune`` on an ``argparse`` sub-parsers object."""
    add_command(sub, command())


def _fmt(v) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"
    return f"{v:.4g}"


def _table(out: dict) -> str:
    lines = [f"tuned {out['scenario']}: {', '.join(out['params'])} | {out['steps']} steps, batch "
             f"{out['batch']} (seed {out['seed']}), held-out {out['heldout']} (seed "
             f"{out['heldout_seed']}), t_final {out['t_final']} s, mode {out['mode']}, "
             f"{out['wall_s']:.0f} s"]
    for k in out["params"]:
        lines.append(f"  {k:8s} {_fmt(out['params_before'][k]):>32s} -> "
                     f"{_fmt(out['params_after'][k])}")
    lines.append(f"loss (train)    {out['loss_before']:.6g} -> {out['loss_after']:.6g}  "
                 f"(best step {out['best_step']})")
    ch = out["heldout_change"]
    rel = f"({100 * ch:+.1f} %)" if math.isfinite(ch) and out["heldout_before"] > 0 else \
        f"({out['heldout_after'] - out['heldout_before']:+.4g})"
    lines.append(f"loss (held-out) {out['heldout_before']:.6g} -> {out['heldout_after']:.6g}  "
                 + rel)
    c = out["components"]
    lines.append(f"{'component':18s} {'train before':>13s} {'train after':>13s} "
                 f"{'held before':>13s} {'held after':>13s}")
    for k in c["heldout_before"]:
        vals = [c[s][k] for s in ("train_before", "train_after", "heldout_before",
                                  "heldout_after")]
        if any(vals):
            lines.append(f"{k:18s} " + " ".join(f"{v:13.5g}" for v in vals))
    rc = out.get("recertify", {})
    if rc:
        lines.append("re-certify: " + ("ok (" + str(len(rc["checks"])) + " checks)" if rc["ok"]
                                        else "REFUSED: " + ", ".join(rc["failures"])))
    for n in out.get("notes", []):
        lines.append(f"note: {n}")
    return "\n".join(lines)


def _command_line(args, names) -> str:
    """The `jaxftc tune` command that reproduces this run (every option that shapes the
    result: scenario edits, loss, weights, fault layout, optimiser), for the overlay header."""
    import shlex

    parts = ["jaxftc", "tune", args.scenario]
    parts += [a for s in args.sets for a in ("--set", s)]
    parts += [a for o in args.overlay for a in ("--overlay", o)]
    parts += ["--loss", args.loss, "--params", ",".join(names), "--steps", str(args.steps),
              "--batch", str(args.batch), "--seed", str(args.seed), "--lr", f"{args.lr:g}",
              "--clip", f"{args.clip:g}", "--mode", args.mode]
    if args.heldout is not None:
        parts += ["--heldout", str(args.heldout)]
    if args.t_final is not None:
        parts += ["--t-final", f"{args.t_final:g}"]
    if args.isolation_faults:
        parts.append("--isolation-faults")
    if args.compress_faults:
        parts.append("--compress-faults")
    if args.isolation_window is not None:
        parts += ["--isolation-window", *(f"{v:g}" for v in args.isolation_window)]
    if args.prefault_start is not None:
        parts += ["--prefault-start", f"{args.prefault_start:g}"]
    if args.tracking_start is not None:
        parts += ["--tracking-start", f"{args.tracking_start:g}"]
    for k in ("tracking", "estimate", "isolation", "effort", "residual", "prefault"):
        v = getattr(args, f"{k}_weight")
        if v is not None and not (k in ("effort", "residual", "prefault") and v == 0.0):
            parts += [f"--{k}-weight", f"{v:g}"]
    return shlex.join(parts)


def cmd_tune(args) -> int:
    """`jaxftc tune`: tune, report, re-certify (exit 3 if refused), write the overlay."""
    from jaxftc import _tuning_names as tuning_names
    from jaxftc import io, tuning
    from jaxftc.scenarios.schema import section

    t0 = time.perf_counter()
    sc = load_scenario(args)
    if args.params is not None:
        bad = [k for k in args.params.split(",") if k.strip() not in tuning_names.TUNABLE
               and not tuning_names.is_user(k.strip())]
        if bad:
            raise ValueError(f"--params: unknown parameter(s) {bad}; valid: "
                             f"{','.join(tuning_names.TUNABLE)}, or a declared parameter of "
                             "the loop's controller/observer/residual as controller.NAME, "
                             "observer.NAME, residual.NAME")
    names = tuning.default_params(sc, args.loss) if args.params is None else \
        tuning.parse_params(args.params)
    if args.isolation_faults:
        from jaxftc import scenarios

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            b = scenarios.build(sc, t_final=float(section(sc, "sim")["dt"]) * 2, decimate=0)
        sc["faults"] = tuning.isolation_faults(b.channels, b.m)
    if args.compress_faults:
        if args.t_final is None:
            raise ValueError("--compress-faults needs --t-final")
        factor = args.t_final / float(section(sc, "sim")["t_final"])
        sc["faults"] = tuning.compress_faults(sc.get("faults", []), factor)
    base = tuning.ISOLATION_WEIGHTS if args.loss == "isolation" else tuning.LossWeights()
    given = {k: getattr(args, f"{k}_weight") for k in ("tracking", "estimate", "isolation")}
    weights = dataclasses.replace(
        base, effort=args.effort_weight, residual=args.residual_weight,
        prefault=args.prefault_weight, **{k: v for k, v in given.items() if v is not None})
    pre_default = ISOLATION_PREFAULT_START if weights.isolation else tuning.PREFAULT_START
    pre = pre_default if args.prefault_start is None else args.prefault_start
    iw = tuning.ISOLATION_WINDOW if args.isolation_window is None else \
        tuple(args.isolation_window)
    prob = tuning.make_problem(sc, params=names, t_final=args.t_final, weights=weights,
                               prefault_start=pre, isolation_window=iw,
                               tracking_start=args.tracking_start or 0.0)

    bar = None
    if sys.stderr.isatty() and not args.json and args.steps:
        from tqdm import tqdm

        bar = tqdm(total=args.steps, unit="step", desc="tune", file=sys.stderr)

    def progress(rec):
        line = (f"step {rec['step']:3d} loss {rec['loss']:.6g} |g| {rec['grad_norm']:.3g} "
                f"({rec['wall_s']:.1f} s) " + " ".join(
                    f"{k}={_fmt(v)}" for k, v in rec["params"].items()))
        if bar is not None:
            bar.write(line, file=sys.stderr)
            bar.update(1)
        else:
            print(line, file=sys.stderr, flush=True)

    try:
        out = tuning.tune(prob, steps=args.steps, batch=args.batch, heldout=args.heldout,
                          seed=args.seed, lr=args.lr, clip=args.clip, mode=args.mode,
                          progress=progress)
    finally:
        if bar is not None:
            bar.close()
    out["loss"] = args.loss
    out["notes"] = list(prob.notes)
    rc = 0
    try:
        out["recertify"] = tuning.recertify(sc, out["all_params_after"], names)
        out["certified"] = True
    except tuning.TuningRefused as e:
        out["recertify"] = e.report
        out["certified"] = False
        out["refused"] = str(e)
        print(f"jaxftc tune: refused: {e}", file=sys.stderr)
        rc = 3
    if args.out and rc == 0:
        header = (f"tuned by `{_command_line(args, names)}` (t_final {prob.spec.t_final} s)\n"
                  f"held-out {args.loss} loss {out['heldout_before']:.6g} -> "
                  f"{out['heldout_after']:.6g}; re-certified: design checks, rho bounds, RK4 "
                  "stiffness bound"
                  + (", scheme-2 checks" if prob.spec.loop.controller == "ftc2" else ""))
        tuning.write_overlay(args.out, out["all_params_after"], names, header=header)
        out["out"] = str(args.out)
    out["wall_s"] = time.perf_counter() - t0
    if args.json:
        from jaxftc import runtime

        print(io.dumps({**out, "runtime": runtime.report()}))
    else:
        print(_table(out))
        if out.get("out"):
            print(f"overlay: {out['out']}")
    return rc
