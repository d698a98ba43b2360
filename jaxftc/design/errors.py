"""Errors and warnings of the design module. (The number formatting their messages share is
:mod:`jaxftc.design.fmt`.)"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from jaxftc.design.checks import CheckReport


class DesignError(ValueError):
    """A design condition fails: infeasible decoupling, a failed LMI solve or a failed check.

    The message names the condition, its numbers and what to change. ``condition`` is the
    machine-readable name (a key of the check report where there is one); ``report`` is the
    full :class:`~jaxftc.design.checks.CheckReport` when the failure came from the design
    check, else ``None``; ``status`` is the solver status for failed LMI solves.
    """

    def __init__(
        self,
        message: str,
        *,
        condition: str = "",
        report: CheckReport | None = None,
        status: str | None = None,
    ) -> None:
        super().__init__(message)
        self.condition = condition
        self.report = report
        self.status = status


class DesignWarning(UserWarning):
    """A sufficient condition fails or is marginal (e.g. the KYP LMI of scheme 2 [4.26-4.27])."""


__all__ = ["DesignError", "DesignWarning"]
