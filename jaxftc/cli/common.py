"""What every scenario command shares: the scenario arguments (the scenario, ``--set``,
``--overlay``) and the scenario they load.

No JAX here: ``jaxftc list/show/--help/--version`` import this module and must stay light.
"""

from __future__ import annotations

import argparse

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
