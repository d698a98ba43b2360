"""The first thing the command does: Ctrl-C while it starts (its imports) exits with status
130 and no traceback. Only for the command itself (the ``jaxftc`` console script or ``python
-m jaxftc.cli``), not for a program that imports :mod:`jaxftc.cli`; :func:`jaxftc.cli.main`
restores Python's ``KeyboardInterrupt`` before it runs the command."""

from __future__ import annotations

import os
import signal
import sys


def _interrupted_at_start(signum, frame) -> None:  # noqa: ARG001
    os.write(2, b"jaxftc: interrupted\n")
    os._exit(130)


COMMAND = (os.path.basename(sys.argv[0]) == "jaxftc"
           or "jaxftc.cli" in getattr(sys, "orig_argv", [])[:3])
if COMMAND and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
    signal.signal(signal.SIGINT, _interrupted_at_start)
