"""CLI subcommands of the Monte Carlo studies: the old import path of
:mod:`jaxftc.cli.studies`."""

from __future__ import annotations

from jaxftc.cli.studies import *  # noqa: F403
from jaxftc.cli.studies import add_parsers, parse_factors  # noqa: F401
