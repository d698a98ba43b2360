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


class StudyLockedError(ValueError):
    """Another process is running a study on the same ``--out`` (its advisory lock
    ``<out>.lock`` is held); the message names the path and the holder's pid."""


class ResumeMismatchError(ValueError):
    """A finished chunk in ``<out>.chunks/`` was made with other arguments than this run; the
    message names each argument that differs (``--seed``, ``--transient``, ``--chunk``, the
    device count, a scenario key, ...)."""


class InputKindError(ValueError):
    """An input file (``--dataset``, ``--thresholds-file``) is of another kind than the
    command needs, or was made for another scenario or other channels; the message names
    what the file holds and what was expected."""


class EnvironmentSettingError(ValueError):
    """An environment variable jaxftc reads (``JAXFTC_CPU_DEVICES``,
    ``JAXFTC_COMPILE_CACHE``, ...) has a value it cannot use; the message names the variable
    and the values it takes."""


class WorkTooLargeError(ValueError):
    """The requested work cannot fit: its estimated memory exceeds what the machine has
    available (or a count exceeds what JAX's integers hold); the message gives the estimate
    and the fix (``--chunk``, fewer recorded signals, a larger ``decimate``)."""


class ChunkRecomputedWarning(UserWarning):
    """A chunk file of ``<out>.chunks/`` could not be used (unreadable, truncated, copied from
    another chunk, altered) and was recomputed; the message names the chunk and why."""
