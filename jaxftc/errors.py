"""The exceptions jaxftc raises for bad input, in one home.

Each is a :class:`ValueError` (the command line prints its message and exits with status 2);
the message names the key, argument or file that is wrong and how to fix it.
"""

from __future__ import annotations


class ScenarioError(ValueError):
    """A scenario file or override is invalid; the message says which key and how to fix."""


class PluginError(ScenarioError):
    """A plugin (a file named with ``--plugin``/``JAXFTC_PLUGINS``, or an installed package's
    entry point) cannot be loaded, or registers something that is not what its group holds;
    the message names the file or entry point and what went wrong."""


class UnknownKindError(ScenarioError):
    """A scenario names a plant, controller, observer or residual kind that nothing
    registered; the message lists the registered kinds and where each came from."""
