"""What every scenario command shares: the scenario arguments (the scenario, ``--set``,
``--overlay``) and the scenario they load.

No JAX here: ``jaxftc list/show/--help/--version`` import this module and must stay light.
"""

from __future__ import annotations

import argparse
import dataclasses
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
    return scenarios.load(args.scenario, overlays=tuple(args.overlay), sets=tuple(sets))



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
    given, is the ``--detector glr`` variant (:func:`jaxftc.cli.detector.attach`)."""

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
        from jaxftc.cli import detector

        detector.attach(p, run, cmd.glr)
    else:
        p.set_defaults(func=run)
    return p
