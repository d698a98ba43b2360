"""``python -m jaxftc``: the ``jaxftc`` command."""

from jaxftc.cli import console

console()
