"""Errors and warnings of the design module, and the number formatting their messages share."""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numpy as np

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


def fmt_num(x: Any, digits: int = 3) -> str:
    """Short form of a real or complex number: ``0.175``, ``-7.26``, ``1+2j`` (no ``-0``)."""
    z = complex(x)
    if not np.isfinite(z.real) or not np.isfinite(z.imag):
        return str(z.real) if z.imag == 0 else str(z)

    def real(v: float) -> str:
        s = f"{v + 0.0:.{digits}g}"
        return "0" if s in ("-0", "0") else s

    if abs(z.imag) <= 1e-12 * max(1.0, abs(z.real)):
        return real(z.real)
    sign = "+" if z.imag >= 0 else "-"
    return f"{real(z.real)}{sign}{real(abs(z.imag))}j"


def fmt_vec(values: Iterable[Any], digits: int = 3) -> str:
    """``[0, 1, -0.175]``: a list of numbers in short form."""
    return "[" + ", ".join(fmt_num(v, digits) for v in values) + "]"


def sorted_eigvals(A: np.ndarray) -> np.ndarray:
    """Eigenvalues of ``A`` for display: the diagonal, in order, when ``A`` is triangular
    (exact there, and in the order a reader sees them); else sorted by decreasing real part."""
    A = np.asarray(A, dtype=float)
    scale = max(float(np.abs(A).max(initial=0.0)), 1e-300)
    if min(np.abs(np.tril(A, -1)).max(initial=0.0), np.abs(np.triu(A, 1)).max(initial=0.0)) <= (
        1e-12 * scale
    ):
        return np.diag(A).astype(complex)
    ev = np.linalg.eigvals(A)
    ev[np.abs(ev) <= 1e-12 * max(1.0, float(np.abs(ev).max(initial=0.0)))] = 0.0
    order = np.lexsort((-ev.imag, -ev.real))
    return ev[order]
