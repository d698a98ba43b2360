"""Text report of a checked design: matrices, the check table, warnings and solver info."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from jaxftc.design.core import DesignResult

#: order of the matrices in the text report (``T`` and ``Tu`` are derived for display).
REPORT_ORDER: tuple[str, ...] = (
    "S0",
    "S1",
    "S",
    "T",
    "T3",
    "C1",
    "C4",
    "Ds1",
    "L0",
    "Tu",
    "Aq1",
    "Aq2",
    "Aq3",
    "Aq4",
    "L1",
    "P02",
)


def format_matrix(name: str, A: np.ndarray, precision: int = 4) -> str:
    """``name (r x c) =`` followed by the rows of ``A`` with ``precision`` decimals."""
    A = np.atleast_2d(np.asarray(A, dtype=float))
    body = np.array2string(
        A + 0.0, precision=precision, suppress_small=True, max_line_width=120, floatmode="fixed"
    )
    return f"{name} ({A.shape[0]} x {A.shape[1]}) =\n{body}"


def design_report_text(result: DesignResult, *, precision: int = 4) -> str:
    """The report printed by ``jaxftc design``: matrices, eigenvalues of ``T3``, ``Aq1`` and
    ``Aq4 - L1``, the check table, warnings, and the solver status of each LMI."""
    from jaxftc.design.fmt import fmt_vec, sorted_eigvals

    mats = result.matrices()
    lines = [f"== {result.name} ==", f"source: {result.info.get('source', '?')}"]
    for key in ("S0_lmi", "L0_lmi"):
        sub = result.info.get(key)
        if sub:
            extra = ", ".join(
                f"{k} = {sub[k]:.3g}" if isinstance(sub[k], float) else f"{k} = {sub[k]}"
                for k in ("alpha", "decay", "min_eig_Cs_sym", "max_eig_lmi", "solve_time_s")
                if k in sub
            )
            lines.append(f"{key}: status {sub['status']} ({sub['solver']}), {extra}")
    lines.append("")
    for name in REPORT_ORDER:
        lines.append(format_matrix(name, mats[name], precision))
    lines.append("")
    lines.append(f"eig(T3)      = {fmt_vec(sorted_eigvals(mats['T3']))}")
    lines.append(f"eig(Aq1)     = {fmt_vec(sorted_eigvals(mats['Aq1']))}")
    lines.append(f"eig(Aq4)     = {fmt_vec(sorted_eigvals(mats['Aq4']))}")
    lines.append(f"eig(Aq4-L1)  = {fmt_vec(sorted_eigvals(mats['Aq4'] - mats['L1']))}")
    lines.append("")
    lines.append(result.report.table())
    if result.warnings:
        lines.append("")
        lines.append("warnings:")
        lines.extend(f"  - {w}" for w in result.warnings)
    return "\n".join(lines)
