"""Design check for scheme 2 (FTC2, chapter 4): ``-T3`` Hurwitz and the KYP LMI (4.26)-(4.27).

On the sliding surface the tracking error obeys ``x~' = -T3 x~``, so ``-T3`` Hurwitz is
necessary: a design without it is refused (``DesignError``) unless the caller overrides.
The KYP condition for the chosen gains ``K0, K1`` (m, m)::

    Ah = T At T^-1,  At = [[0, I], [-K0, -K1]],  B = [0; I],  Ch = [0, C4]
    Ah' P + P Ah = -Q < 0,   P B = Ch',   P = P' > 0                    [4.26-4.27]

is posed as the LMI ``maximise t  s.t.  Ah' P + P Ah <= -t I,  P B = Ch',  P >= 1e-8 I`` and
the largest ``t`` is reported as the margin (``t > 0``: strict KYP holds). ``P B = Ch'``
forces ``P12 = 0`` and ``P22 = C4'`` (so ``C4`` must be symmetric positive definite), and
the lower-right block of ``Ah' P + P Ah`` is then fixed at ``-((K1 - T3)' C4 + C4 (K1 - T3))``:
strict KYP needs ``K1 > T3`` in that sense, so with the thesis' ``Ds`` (``T3`` keeps ``e2``
with eigenvalue 1) and ``K1 = I`` it is at best marginal. KYP is sufficient, not necessary:
its failure is a :class:`~jaxftc.design.errors.DesignWarning`, not an error.
"""

from __future__ import annotations

import dataclasses
import warnings as _warnings
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from jaxftc.design.checks import Check, CheckReport
from jaxftc.design.core import DesignResult
from jaxftc.design.errors import DesignError, DesignWarning
from jaxftc.design.fmt import fmt_num, fmt_vec, sorted_eigvals
from jaxftc.design.lmi import SOLVER
from jaxftc.design.stored import stored
from jaxftc.design.types import Design


@dataclasses.dataclass(frozen=True)
class Scheme2Check:
    """Result of :func:`check_scheme2`.

    Attributes:
        report: conditions ``minus_T3_hurwitz``, ``At_hurwitz``, ``C4_symmetric``,
            ``C4_posdef``, ``K1_minus_T3`` and ``kyp_margin`` (see :func:`check_scheme2`).
        P: (n, n) the KYP matrix found (``None`` if the solve gave none).
        kyp_margin: the largest ``t`` with ``Ah' P + P Ah <= -t I`` (NaN if unsolved).
        status: the solver status of the KYP LMI.
        Ah: (n, n) ``T At T^-1``.
        warnings: the messages also emitted as ``DesignWarning``.
    """

    report: CheckReport
    P: np.ndarray | None
    kyp_margin: float
    status: str
    Ah: np.ndarray
    warnings: tuple[str, ...]

    @property
    def kyp_holds(self) -> bool:
        """Whether the strict KYP condition (4.26)-(4.27) holds."""
        return bool(self.report["kyp_margin"].ok)


def _as_gain(K: ArrayLike, m: int, name: str) -> np.ndarray:
    a = np.asarray(K, dtype=float)
    if a.ndim == 0:
        a = float(a) * np.eye(m)
    elif a.ndim == 1 and a.shape == (m,):
        a = np.diag(a)
    if a.shape != (m, m) or not np.all(np.isfinite(a)):
        raise ValueError(
            f"{name} must be a scalar, ({m},) or ({m}, {m}) finite; got shape {a.shape}"
        )
    return a


@stored
def _kyp_lmi(Ah: np.ndarray, C4: np.ndarray, m: int) -> tuple[float, np.ndarray | None, str]:
    import cvxpy as cp

    n = 2 * m
    B = np.vstack([np.zeros((m, m)), np.eye(m)])
    Ch = np.hstack([np.zeros((m, m)), C4])
    P = cp.Variable((n, n), symmetric=True, name="P")
    t = cp.Variable(name="t")
    lhs = Ah.T @ P + P @ Ah
    cons = [0.5 * (lhs + lhs.T) << -t * np.eye(n), P @ B == Ch.T, P >> 1e-8 * np.eye(n)]
    problem = cp.Problem(cp.Maximize(t), cons)
    try:
        problem.solve(solver=SOLVER)
    except cp.error.SolverError as exc:
        return float("nan"), None, f"solver_error: {exc}"
    status = str(problem.status)
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or P.value is None:
        return float("nan"), None, status
    Pv = 0.5 * (P.value + P.value.T)
    # the margin of the returned P, by its eigenvalues (not the solver's t)
    margin = float(-np.linalg.eigvalsh(Ah.T @ Pv + Pv @ Ah).max())
    return margin, Pv, status


def check_scheme2(
    design: Design | DesignResult,
    K0: ArrayLike,
    K1: ArrayLike,
    *,
    allow_unstable_T3: bool = False,
    kyp_tol: float = 1e-6,
) -> Scheme2Check:
    """Check a design for scheme 2 with the controller gains ``K0, K1`` (scalar, (m,) or (m, m)).

    Conditions (``report``):

    - ``minus_T3_hurwitz``: ``max Re eig(-T3) < 0`` (necessary; the sliding-surface error
      obeys ``x~' = -T3 x~``). Fails -> ``DesignError`` ("scheme 2 needs -T3 Hurwitz; eig(T3)
      = [...]; pass T3_des=I"), or a ``DesignWarning`` with ``allow_unstable_T3=True``.
    - ``At_hurwitz``: ``max Re eig(At) < 0`` for ``At = [[0, I], [-K0, -K1]]`` (the nominal
      tracking error [4.21]; the KYP lemma needs ``Ah`` Hurwitz). Fails -> ``DesignError``.
    - ``C4_symmetric``, ``C4_posdef``: ``P22 = C4'`` must be a symmetric positive definite
      block of ``P`` (relative asymmetry <= 1e-9; min eig of ``C4 + C4'``).
    - ``K1_minus_T3``: min eig of ``(K1 - T3)' C4 + C4 (K1 - T3)``: the fixed lower-right block
      of ``-(Ah' P + P Ah)``; must be > 0 for strict KYP.
    - ``kyp_margin``: the largest ``t`` of the LMI (module docstring), checked on the returned
      ``P`` by eigenvalues; holds if ``t > kyp_tol * max(1, |C4|)``.

    Failures of the last four are warnings (``DesignWarning``, also in ``warnings``):
    "only marginal" when ``|t|`` is within the tolerance, "fails" below it.
    """
    d = design.design if isinstance(design, DesignResult) else design
    T3 = np.asarray(d.T3, dtype=float)
    C4 = np.asarray(d.C4, dtype=float)
    m = T3.shape[0]
    K0a = _as_gain(K0, m, "K0")
    K1a = _as_gain(K1, m, "K1")
    msgs: list[str] = []
    out: dict[str, Check] = {}

    ev_T3 = sorted_eigvals(T3)
    rmax = float(np.linalg.eigvals(-T3).real.max())
    out["minus_T3_hurwitz"] = Check(rmax < 0, rmax, -rmax, "max Re eig(-T3) [4.5, reference §4]")
    if rmax >= 0:
        bad = [fmt_num(-z) for z in ev_T3 if -z.real >= 0]
        msg = (
            f"scheme 2 needs -T3 Hurwitz; eig(T3) = {fmt_vec(ev_T3)}; pass T3_des=I "
            f"(to decouple(), or use repaired_thesis_design()): -T3 has the eigenvalue(s) "
            f"{', '.join(bad)} with Re >= 0, so the tracking error on the sliding surface, "
            "x~' = -T3 x~, does not converge"
        )
        if not allow_unstable_T3:
            raise DesignError(msg, condition="minus_T3_hurwitz")
        msgs.append(msg + " (allowed by allow_unstable_T3=True)")

    I, Z = np.eye(m), np.zeros((m, m))
    At = np.block([[Z, I], [-K0a, -K1a]])
    T = np.block([[I, Z], [T3, I]])
    T_inv = np.block([[I, Z], [-T3, I]])
    Ah = T @ At @ T_inv
    amax = float(np.linalg.eigvals(At).real.max())
    out["At_hurwitz"] = Check(amax < 0, amax, -amax, "max Re eig(At), At = [[0,I],[-K0,-K1]]")
    if amax >= 0:
        raise DesignError(
            f"K0, K1 do not stabilise the tracking error: eig(At) = {fmt_vec(sorted_eigvals(At))}"
            " (At = [[0, I], [-K0, -K1]] [4.21]); choose K0, K1 positive definite",
            condition="At_hurwitz",
        )

    c4n = max(float(np.linalg.norm(C4, 2)), 1e-300)
    asym = float(np.linalg.norm(C4 - C4.T, 2)) / c4n
    out["C4_symmetric"] = Check(asym <= 1e-9, asym, 1e-9 - asym, "|C4 - C4'| / |C4| (P22 = C4')")
    C4s = 0.5 * (C4 + C4.T)
    c4min = float(np.linalg.eigvalsh(C4s).min())
    out["C4_posdef"] = Check(c4min > 0, c4min, c4min, "min eig(C4 + C4')/2 (P22 > 0)")
    W = (K1a - T3).T @ C4s + C4s @ (K1a - T3)
    wmin = float(np.linalg.eigvalsh(0.5 * (W + W.T)).min())
    tol = kyp_tol * max(1.0, c4n)
    out["K1_minus_T3"] = Check(
        wmin > tol, wmin, wmin - tol, "min eig((K1-T3)' C4 + C4 (K1-T3)) (strict KYP)"
    )
    if not out["C4_symmetric"].ok:
        msgs.append(
            f"KYP (4.26)-(4.27) cannot hold: P B = Ch' forces P22 = C4', but C4 is not "
            f"symmetric (|C4 - C4'| / |C4| = {fmt_num(asym)}); use decouple(symmetric_C4=True)"
        )
    if not out["C4_posdef"].ok:
        msgs.append(
            f"KYP (4.26)-(4.27) cannot hold: P22 = C4' must be positive definite, min eig = "
            f"{fmt_num(c4min)}"
        )

    margin, P, status = _kyp_lmi(Ah, C4s, m)
    kyp_ok = bool(np.isfinite(margin) and margin > tol)
    out["kyp_margin"] = Check(
        kyp_ok,
        margin,
        margin - tol if np.isfinite(margin) else -np.inf,
        "max t: Ah'P + P Ah <= -t I, P B = Ch' [4.26-4.27]",
    )
    if not kyp_ok:
        if not np.isfinite(margin):
            msgs.append(
                f"KYP (4.26)-(4.27) LMI gave no P (solver status {status!r}); the SPR "
                "condition is not established (it is sufficient, not necessary)"
            )
        else:
            kind = "is only marginal" if abs(margin) <= tol else "fails"
            msgs.append(
                f"KYP (4.26)-(4.27) {kind}: the largest t with Ah' P + P Ah <= -t I and "
                f"P B = Ch' is t = {fmt_num(margin)} (needs > {fmt_num(tol)}; solver status "
                f"{status!r}); the fixed block (K1 - T3)' C4 + C4 (K1 - T3) has min eig "
                f"{fmt_num(wmin)}: raise K1 above T3 (e.g. K1 = 1.5 I when T3 = I). KYP is "
                "sufficient, not necessary"
            )
    for msg in msgs:
        _warnings.warn(msg, DesignWarning, stacklevel=2)
    report = CheckReport(out, title="scheme 2 check")
    return Scheme2Check(
        report=report, P=P, kyp_margin=margin, status=status, Ah=Ah, warnings=tuple(msgs)
    )


def scheme2_info(result: Scheme2Check) -> dict[str, Any]:
    """JSON-ready summary: ``checks``, ``warnings``, ``kyp_margin``, ``status``, ``P``."""
    return {
        "checks": result.report.as_dict(),
        "warnings": list(result.warnings),
        "kyp_margin": float(result.kyp_margin) if np.isfinite(result.kyp_margin) else None,
        "status": result.status,
        "P": None if result.P is None else result.P.tolist(),
    }
