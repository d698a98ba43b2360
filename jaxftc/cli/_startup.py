"""The first thing the command does: Ctrl-C while it starts (its imports) exits with status
130 and no traceback. Only for the command itself (the ``jaxftc`` console script, ``python -m
jaxftc`` or ``python -m jaxftc.cli``), not for a program that imports :mod:`jaxftc.cli`; :func:`jaxftc.cli.main`
restores Python's ``KeyboardInterrupt`` before it runs the command."""

from __future__ import annotations

import os
import signal
import sys


def _interrupted_at_start(signum, frame) -> None:  # noqa: ARG001
    os.write(2, b"jaxftc: interrupted\n")
    os._exit(130)


def is_command(argv0: str, orig_argv: list[str]) -> bool:
    """Whether this process is the ``jaxftc`` command: the console script, or the interpreter
    run as ``python [options] -m jaxftc`` / ``-m jaxftc.cli``."""
    if os.path.basename(argv0) == "jaxftc":
        return True
    args = iter(orig_argv[1:])
    for a in args:  # the interpreter's own options, up to its -m, -c or script
        if a == "-m":
            return next(args, None) in ("jaxftc", "jaxftc.cli")
        if a in ("-X", "-W", "--check-hash-based-pycs"):
            next(args, None)  # an option's value
        elif a == "-c" or not a.startswith("-"):
            return False
    return False


COMMAND = is_command(sys.argv[0], list(getattr(sys, "orig_argv", [])))
if COMMAND and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
    signal.signal(signal.SIGINT, _interrupted_at_start)
