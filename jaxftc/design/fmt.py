"""Number formatting of the design's messages and reports: short real/complex numbers,
lists of them, eigenvalues in reading order."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np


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
