"""``python -m jaxftc``: the ``jaxftc`` command."""

try:
    from jaxftc.cli import console
except KeyboardInterrupt:  # Ctrl-C while the command line is imported
    import sys

    print("jaxftc: interrupted", file=sys.stderr)
    raise SystemExit(130) from None

console()
