"""``jaxftc tune``: the old import path of :mod:`jaxftc.cli.tune`."""

from __future__ import annotations

from jaxftc.cli.tune import *  # noqa: F403
from jaxftc.cli.tune import add_parsers, cmd_tune  # noqa: F401
