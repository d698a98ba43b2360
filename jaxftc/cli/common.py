"""What every scenario command shares: the scenario arguments (the scenario, ``--set``,
``--overlay``) and the scenario they load.

No JAX here: ``jaxftc list/show/--help/--version`` import this module and must stay light.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable, Mapping
from typing import Any

SCENARIO_HELP = "built-in scenario name or a .toml path"
SET_HELP = "override a scenario value (repeatable)"
OVERLAY_HELP = "partial scenario merged on top (repeatable)"


def scenario_args(p: argparse.ArgumentParser, *, scenario_help: str = SCENARIO_HELP,
                  set_help: str = SET_HELP, overlay_help: str = OVERLAY_HELP,
                  allow_unverified: bool = False) -> None:
    """The positional scenario, ``--set KEY=VALUE`` and ``--overlay FILE.toml`` (repeatable;
    the help texts are the command's own), and with ``allow_unverified`` the
    ``--allow-unverified-design`` switch."""
    p.add_argument("scenario", help=scenario_help)
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help=set_help)
    p.add_argument("--overlay", action="append", default=[], metavar="FILE.toml",
                   help=overlay_help)
    if allow_unverified:
        p.add_argument("--allow-unverified-design", action="store_true",
                       help="run a design that fails a necessary scheme-2 condition (for "
                            "showing the failure)")


def load_scenario(args):
    """The scenario of ``args`` (:func:`scenario_args`): loaded, overlays merged, ``--set``
    values applied (``--allow-unverified-design`` as ``design.allow_unverified_design``)."""
    from jaxftc import scenarios

    sets = list(args.sets)
    if getattr(args, "allow_unverified_design", False):
        sets.append("design.allow_unverified_design=true")
    sc = scenarios.load(args.scenario, overlays=tuple(args.overlay), sets=tuple(sets))
    return protocol_overrides(sc, args)


#: the study flags that set a scenario value: flag dest -> (table, key)
PROTOCOL_FLAGS = {"onset": ("montecarlo", "onset"), "window": ("montecarlo", "window"),
                  "glr_window": ("glr", "window_s"), "glr_stride": ("glr", "stride"),
                  "glr_floor": ("glr", "sigma_floor")}


def protocol_overrides(sc: dict, args) -> dict:
    """``sc`` with the study flags given (``--onset A:B``, ``--window A:B``, ``--glr-window``,
    ``--glr-stride``, ``--glr-floor``) folded into its ``[montecarlo]`` and ``[glr]`` tables
    (so the stored scenario reproduces the run), validated."""
    from jaxftc import scenarios

    over: dict = {}
    for dest, (table, key) in PROTOCOL_FLAGS.items():
        v = getattr(args, dest, None)
        if v is not None:
            over.setdefault(table, {})[key] = list(v) if isinstance(v, tuple) else v
    if not over:
        return sc
    sc = scenarios.merge(sc, over)
    scenarios.schema.validate(sc)
    return sc


def parse_range(text: str) -> tuple[float, float]:
    """``"A:B"`` -> ``(A, B)`` seconds, ``0 <= A <= B`` (argparse type of ``--onset`` and
    ``--window``)."""
    import math

    parts = text.split(":")
    try:
        a, b = (float(x) for x in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected A:B (two numbers of seconds), got "
                                         f"{text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)) or not 0 <= a <= b:
        raise argparse.ArgumentTypeError(f"need 0 <= A <= B (finite seconds), got {text!r}")
    return a, b



PLUGIN_HELP = ("a Python file that registers your own kinds (plants: "
               "@jaxftc.plants.register('name')); repeatable, before or after the subcommand; "
               "also JAXFTC_PLUGINS=FILE.py[:FILE2.py]")


def plugin_args(p: argparse.ArgumentParser, top: bool = False) -> None:
    """``--plugin FILE.py`` (repeatable), on the top-level parser (``top``) and on every
    subcommand's; the two lists are kept apart (:func:`plugin_files` joins them)."""
    p.add_argument("--plugin", dest="plugins_top" if top else "plugins", action="append",
                   default=[] if top else argparse.SUPPRESS, metavar="FILE.py",
                   help=PLUGIN_HELP)


def plugin_files(args) -> list[str]:
    """The ``--plugin`` files of ``args``, before the subcommand first, in order."""
    return [*getattr(args, "plugins_top", []), *getattr(args, "plugins", [])]


def load_plugin_files(args) -> None:
    """Import the ``--plugin`` files of ``args`` (their registrations run); a file that is
    missing or fails to import raises :class:`~jaxftc.errors.PluginError` (exit 2). Nothing
    is imported when none is given (``list``/``show`` stay light)."""
    files = plugin_files(args)
    if files:
        from jaxftc.registry import load_plugins

        load_plugins(files)


def read_summary(path: str, option: str, what: str) -> Any:
    """The JSON summary of a study: a ``--json`` output file, or a study's ``--out`` .nc (its
    ``summary_json`` attribute); a file that is neither is refused as not ``what``."""
    import json

    from jaxftc import inputs

    p = inputs.existing_file(path, option)
    try:
        if p.suffix == ".nc":
            import xarray as xr

            with xr.open_dataset(p, engine="h5netcdf") as ds:
                return json.loads(ds.attrs["summary_json"])
        return json.loads(p.read_text())
    except (KeyError, OSError, ValueError) as e:
        raise ValueError(f"{option} {path}: not {what} ({type(e).__name__}: {e})") from None

# -- table-driven subcommands ---------------------------------------------------------------
# A subcommand is data: its name, help, description and a tuple of :class:`Arg`s, each one
# argparse declaration with the check of its value; :func:`add_command` registers it and runs
# the checks (before anything is loaded or compiled) ahead of the command.


def _unchecked(v: Any, name: str) -> None:
    return None


@dataclasses.dataclass(frozen=True)
class Arg:
    """One argument: ``flags`` and ``kw`` as :meth:`argparse.ArgumentParser.add_argument`
    takes them, and ``check(value, flag)`` (from :mod:`jaxftc.inputs`; it raises on a bad
    value) run before the command."""

    flags: tuple[str, ...]
    kw: Mapping[str, Any]
    check: Callable[[Any, str], Any] = _unchecked

    @property
    def dest(self) -> str:
        if "dest" in self.kw:
            return self.kw["dest"]
        long = next((f for f in self.flags if f.startswith("--")), self.flags[0])
        return long.lstrip("-").replace("-", "_")

    def but(self, **kw) -> Arg:
        """The same argument with some keywords replaced (e.g. another ``help``)."""
        return dataclasses.replace(self, kw={**self.kw, **kw})


def arg(*flags: str, check: Callable[[Any, str], Any] = _unchecked, **kw) -> Arg:
    """An :class:`Arg`: ``arg("--runs", type=int, required=True, help=..., check=COUNT)``."""
    return Arg(tuple(flags), kw, check)


def _count(v: Any, name: str) -> Any:
    from jaxftc import inputs

    return None if v is None else inputs.count(v, name)


def _count2(v: Any, name: str) -> Any:
    from jaxftc import inputs

    return inputs.count(v, name, minimum=2)


def _seed(v: Any, name: str) -> Any:
    from jaxftc import inputs

    return inputs.seed(v, name)


def _positive(v: Any, name: str) -> Any:
    from jaxftc import inputs

    return inputs.positive(v, name)


def _nonneg(v: Any, name: str) -> Any:
    from jaxftc import inputs

    return inputs.real(v, name, lo=0.0, allow_none=True)


def _writable_dir(v: Any, name: str) -> Any:
    from jaxftc import inputs

    return inputs.writable_dir(v, name)


def _probability(v: Any, name: str) -> Any:
    from jaxftc import inputs

    return inputs.probability(v, name)


def _writable(v: Any, name: str) -> Any:
    from jaxftc import inputs

    # a figure's format is checked with its path (before the run, naming the option)
    return inputs.figure_path(v, name) if name == "--plot" else inputs.writable(v, name)


#: the value checks of :class:`Arg`: a count >= 1 (None passes), a count >= 2, a seed (an
#: integer >= 0), a positive number, a number >= 0, a probability in (0, 1) (None passes
#: the three), a writable file path (None passes), a writable folder
COUNT, COUNT2, SEED, POSITIVE, NONNEG, PROBABILITY, WRITABLE, WRITABLE_DIR = (
    _count, _count2, _seed, _positive, _nonneg, _probability, _writable, _writable_dir)


#: the options of the Monte Carlo studies (``cli.studies.STUDY``; ``jaxftc laws`` takes most
#: of them, some reworded with :meth:`Arg.but`): one home for their flags, types and checks
SEED_ARG = arg("--seed", type=int, default=0, check=SEED,
               help="random seed (default 0): realisation i uses fold_in(key(seed), i)")
CHUNK_ARG = arg("--chunk", type=int, default=None, check=COUNT,
                help="realisations per compiled call (default [montecarlo] chunk, else 1000 "
                     "per device: 2000 on 2 cores)")
OUT_ARG = arg("--out", metavar="FILE.nc", default=None, check=WRITABLE,
              help="per-realisation results (xarray NetCDF); finished chunks go to "
                   "FILE.nc.chunks/ at once and a re-run with the same arguments resumes")
T_FINAL_ARG = arg("--t-final", type=float, default=None, check=POSITIVE,
                  help="the horizon: every run's length (s); default sim.t_final for "
                       "fault-free runs, onset[1] + montecarlo.horizon for runs with a fault")
ONSET_ARG = arg("--onset", type=parse_range, default=None, metavar="A:B",
                help="fault onsets uniform in [A, B] s (montecarlo.onset, default 20:40)")
NO_SHARD_ARG = arg("--no-shard", action="store_true",
                   help="do not shard the batch over jax.devices()")
JSON_ARG = arg("--json", action="store_true", help="print one JSON object")


def scenario_arg_list(*, scenario_help: str = SCENARIO_HELP, set_help: str = SET_HELP,
                      overlay_help: str = OVERLAY_HELP,
                      allow_unverified: bool = False) -> tuple[Arg, ...]:
    """:func:`scenario_args` as :class:`Arg`s."""
    out = (arg("scenario", help=scenario_help),
           arg("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
               help=set_help),
           arg("--overlay", action="append", default=[], metavar="FILE.toml",
               help=overlay_help))
    if allow_unverified:
        out += (arg("--allow-unverified-design", action="store_true",
                    help="run a design that fails a necessary scheme-2 condition (for "
                         "showing the failure)"),)
    return out


@dataclasses.dataclass(frozen=True)
class Command:
    """A subcommand: ``run(args)`` returns the exit status; ``args`` are declared (and
    checked) in order; ``check(args)`` checks what involves several arguments; ``glr``, when
    given, is the ``--detector glr`` variant (:func:`attach_detector`)."""

    name: str
    run: Callable[[Any], int]
    help: str
    args: tuple[Arg, ...] = ()
    description: str | None = None
    check: Callable[[Any], None] | None = None
    glr: Callable | None = None
    parser_kw: Mapping[str, Any] = dataclasses.field(default_factory=dict)


def check_args(ns, args: tuple[Arg, ...]) -> None:
    """Run the value check of each argument on its parsed value."""
    for a in args:
        a.check(getattr(ns, a.dest, None), a.flags[0])


def add_command(sub, cmd: Command) -> argparse.ArgumentParser:
    """Register ``cmd`` on an ``argparse`` sub-parsers object."""
    kw = dict(cmd.parser_kw)
    if cmd.description is not None:
        kw["description"] = cmd.description
    p = sub.add_parser(cmd.name, help=cmd.help, **kw)
    for a in cmd.args:
        p.add_argument(*a.flags, **a.kw)

    def run(ns):
        check_args(ns, cmd.args)
        if cmd.check is not None:
            cmd.check(ns)
        return cmd.run(ns)

    run.__doc__ = cmd.run.__doc__
    if cmd.glr is not None:
        def checks(ns):
            # the same argument checks (and messages) as the SMO path, before any work
            check_args(ns, cmd.args)
            if cmd.check is not None:
                cmd.check(ns)

        attach_detector(p, run, cmd.glr, checks)
    else:
        p.set_defaults(func=run)
    return p


#: ``--detector``: the SMO residuals (default) or the EKF + GLR bank (:mod:`jaxftc.detectors`)
DETECTORS = ("smo", "glr")
#: options of the SMO studies that mean nothing for the GLR study (refused, not ignored)
_UNSUPPORTED = ("threshold_kind", "dataset")


def attach_detector(p: argparse.ArgumentParser, smo_cmd, glr_cmd,
                    checks: Callable[[Any], None] | None = None) -> None:
    """Add ``--detector`` to a study's parser; ``glr`` runs ``checks(args)`` (the command's
    own argument checks, those ``smo_cmd`` runs), the GLR checks, then
    ``glr_cmd(args, scenario)`` instead of ``smo_cmd(args)``."""
    add_detector_option(p)

    def run(args):
        if args.detector != "glr":
            given = [f"--{d.replace('_', '-')}" for d in ("glr_window", "glr_stride",
                                                          "glr_floor")
                     if getattr(args, d, None) is not None]
            if given:
                raise ValueError(f"{'/'.join(given)} set the GLR detector: add --detector glr "
                                 "(or drop them)")
            return smo_cmd(args)
        if checks is not None:
            checks(args)
        _check_glr(args)
        distributed_init(args)
        return glr_cmd(args, load_scenario(args))

    p.set_defaults(func=run)


def add_detector_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--detector", choices=DETECTORS, default="smo",
                   help="smo: the thesis' residuals, low-pass-filtered SMO fault estimates "
                        "(default); glr: an EKF on the model plant with the current as a state "
                        "and a Willsky-Jones GLR bank on its innovations (docs/detectors.md); "
                        "prints the four variants (known/unknown size x per decision/whole "
                        "run); --out, --plot, --thresholds-file (a GLR thresholds --json or "
                        ".nc) as for smo")
    p.add_argument("--glr-window", type=float, default=None, metavar="S",
                   help="GLR candidate-onset window (s; [glr] window_s, default 20)")
    p.add_argument("--glr-stride", type=int, default=None, metavar="N",
                   help="holds between GLR candidate onsets ([glr] stride, default 1)")
    p.add_argument("--glr-floor", type=float, default=None, metavar="SIGMA",
                   help="the EKF's measurement-noise floor of a noise-free scenario "
                        "([glr] sigma_floor, default 0.00316)")


def _check_glr(args) -> None:
    from jaxftc import inputs

    for name in _UNSUPPORTED:
        v = getattr(args, name, None)
        if v not in (None, False):
            raise ValueError(f"--{name.replace('_', '-')} is not supported with --detector glr "
                             "(its thresholds are per variant); drop it (or use --detector "
                             "smo)")
    # --seed, --runs, --chunk, --noise-scale, --out, --plot ...: the command's Arg checks
    inputs.positive(getattr(args, "glr_window", None), "--glr-window")
    if getattr(args, "glr_stride", None) is not None:
        inputs.count(args.glr_stride, "--glr-stride")
    inputs.positive(getattr(args, "glr_floor", None), "--glr-floor")
    if getattr(args, "thresholds_file", None):
        inputs.existing_file(args.thresholds_file, "--thresholds-file")


def resumed_line(s: dict, label: str = "") -> str | None:
    """``resumed: loaded 3 of 5 chunks from X.chunks`` when a run reused finished chunks."""
    loaded = int(s.get("chunks_loaded", 0) or 0)
    if not loaded:
        return None
    total = loaded + int(s.get("chunks_done", 0) or 0)
    where = f" from {s['out']}.chunks/" if s.get("out") else ""
    return (f"resumed{label}: loaded {loaded} of {total} chunks{where}, computed "
            f"{total - loaded}")


def all_failed(s: dict) -> int:
    """Exit status 1 (with a message) when every realisation went NaN or diverged."""
    runs = int(s.get("runs", 0) or 0)
    if runs and int(s.get("nan_runs", 0) or 0) >= runs:
        print(f"jaxftc: error: every one of the {runs} runs went NaN or diverged: no usable "
              "result (check the gains, sim.dt and the noise/fault sizes)", file=sys.stderr)
        return 1
    return 0


def distributed_init(args) -> None:
    """``jax.distributed.initialize`` when ``--distributed`` was given (before any JAX work)."""
    if getattr(args, "distributed", False):
        import jax

        jax.distributed.initialize(num_processes=args.num_processes, process_id=args.process_id)
