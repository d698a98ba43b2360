"""The LMIs of chapter 2 posed with cvxpy and solved with Clarabel (chosen explicitly).

- :func:`solve_S0`: the output redefinition ``S0`` of (2.29)-(2.31), with a Frobenius-norm
  objective that makes the answer unique and well conditioned.
- :func:`solve_L0`: the gain ``L0 = Pz1^-1 Pz2`` of (2.32)-(2.33), with a decay-rate margin.
- :func:`unobservable_modes`: the eigenvalues of ``Aq1`` that no admissible ``L0`` can move.

Every solve is checked: a solver status other than ``optimal`` (``optimal_inaccurate``
included) raises :class:`~jaxftc.design.errors.DesignError` naming the status, and the
returned matrices are checked against the LMI by their eigenvalues.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from jaxftc.design.errors import DesignError
from jaxftc.design.fmt import fmt_num, fmt_vec
from jaxftc.design.stored import stored

if TYPE_CHECKING:
    import cvxpy as cp

#: the solver (cvxpy's name for Clarabel); cvxpy itself is imported only when a problem is
#: solved, not when its answer is read back (:mod:`jaxftc.design.stored`)
SOLVER = "CLARABEL"


def _sym(X: Any) -> Any:
    return 0.5 * (X + X.T)


def solve_problem(problem: cp.Problem, what: str) -> dict[str, Any]:
    """Solve ``problem`` with Clarabel; raise ``DesignError`` unless the status is optimal.

    Returns ``{"solver", "status", "objective", "solve_time_s"}``.
    """
    import cvxpy as cp

    t0 = time.perf_counter()
    try:
        problem.solve(solver=SOLVER)
    except cp.error.SolverError as exc:
        raise DesignError(
            f"{what}: the Clarabel solve failed ({exc}); check the data for NaN/inf or "
            "extreme scaling",
            condition=what,
            status="solver_error",
        ) from exc
    info = {
        "solver": "CLARABEL",
        "status": str(problem.status),
        "objective": None if problem.value is None else float(problem.value),
        "solve_time_s": time.perf_counter() - t0,
    }
    if problem.status != cp.OPTIMAL:
        raise DesignError(
            f"{what}: solver status {problem.status!r} (Clarabel), not 'optimal'; the LMI is "
            "infeasible or was solved inaccurately: see the conditions in the docstring",
            condition=what,
            status=str(problem.status),
        )
    return info


@stored
def solve_S0(
    C_out: np.ndarray,
    Ds: np.ndarray,
    m: int,
    *,
    T3_des: np.ndarray | None = None,
    Ds1: np.ndarray | None = None,
    alpha: float = 2.0,
    symmetric_C4: bool = True,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Output redefinition ``S0`` (n, n) by the LMI (2.29)-(2.31).

    With ``Cs = S0 C_out = [[CS01, CS02], [CS03, C4]]`` (C4 m x m) and
    ``E = C_out^-1 Ds = [E1; E2]`` (E1, E2 m x p), solve

        minimise   |Cs|_F
        subject to Cs + Cs' >= alpha I                          [2.29] (=> C4 + C4' > 0 [2.30])
                   (Cs E)[n-m:] = 0,  (Cs E)[:n-m] = Ds1 if given   [2.31]
                   CS03 = C4 T3_des if given                   (fixes T3 = T3_des [2.11])
                   C4 = C4' if symmetric_C4                    (scheme 2's P B = Ch' [4.27])

    and return ``S0 = Cs C_out^-1``. The objective is the documented normalisation: (2.29) is
    homogeneous in ``Cs``, so ``alpha`` sets the scale, and ``Cs + Cs' >= alpha I`` with
    ``|Cs| <= |Cs|_F`` bounds ``cond(Cs) <= 2 |Cs|_F / alpha`` and the same for ``C4``; the
    strictly convex objective makes the answer unique (``S0 = C_out^-1`` when ``Ds`` needs no
    redefinition, for the default ``alpha = 2``). ``Ds1 = (S0 Ds)[:n-m]`` has full column rank
    automatically: it equals ``C1 E1`` with ``C1`` nonsingular.

    The solver's answer is polished to satisfy the equalities to rounding: ``C4`` is
    symmetrised, ``T3 = C4^-1 CS03`` is projected onto ``{T3 : T3 E1 = -E2}`` (or set to
    ``T3_des``), ``CS03 = C4 T3``, and the top rows are projected onto ``Cs_top E = Ds1``.
    The change is of the solver's tolerance (reported as ``polish``); the polished ``Cs`` is
    checked against (2.29) again.

    Returns ``(S0, info)`` with the solver status, objective, ``alpha`` and the smallest
    eigenvalue of ``Cs + Cs'``.
    """
    import cvxpy as cp

    n = C_out.shape[0]
    k = n - m
    E = np.linalg.solve(C_out, Ds)
    E1, E2 = E[:m], E[m:]
    Cs = cp.Variable((n, n), name="Cs")
    C4 = Cs[k:, m:]
    cons = [_sym(Cs) >> 0.5 * alpha * np.eye(n), Cs[k:, :] @ E == 0]
    if Ds1 is not None:
        cons.append(Cs[:k, :] @ E == Ds1)
    if T3_des is not None:
        cons.append(Cs[k:, :m] == C4 @ T3_des)
    if symmetric_C4:
        cons.append(C4 == C4.T)
    problem = cp.Problem(cp.Minimize(cp.norm(Cs, "fro")), cons)
    info = solve_problem(problem, "S0 LMI (2.29)-(2.31)")
    raw = np.asarray(Cs.value, dtype=float)

    X = raw.copy()
    C4v = X[k:, m:]
    if symmetric_C4:
        C4v = _sym(C4v)
    if T3_des is not None:
        T3 = np.asarray(T3_des, dtype=float)
    else:
        T3 = np.linalg.solve(C4v, X[k:, :m])
        T3 = T3 - (T3 @ E1 + E2) @ np.linalg.pinv(E1)
    X[k:, m:] = C4v
    X[k:, :m] = C4v @ T3
    if Ds1 is not None:
        X[:k] = X[:k] + (Ds1 - X[:k] @ E) @ np.linalg.pinv(E)
    lam = float(np.linalg.eigvalsh(X + X.T).min())
    info.update(
        alpha=float(alpha),
        min_eig_Cs_sym=lam,
        polish=float(np.linalg.norm(X - raw, 2)),
        symmetric_C4=bool(symmetric_C4),
        T3_fixed=T3_des is not None,
        Ds1_fixed=Ds1 is not None,
    )
    if not lam >= alpha * (1.0 - 1e-6):
        raise DesignError(
            f"S0 LMI (2.29): the solution violates Cs + Cs' >= alpha I: min eig = "
            f"{fmt_num(lam, 6)} < alpha = {fmt_num(alpha)} (solver status {info['status']!r}); "
            "the solve was inaccurate: rescale C_out/Ds or change alpha",
            condition="S0_lmi",
            status=info["status"],
        )
    S0 = np.linalg.solve(C_out.T, X.T).T
    return S0, info


def unobservable_modes(A: np.ndarray, C: np.ndarray, *, rtol: float = 1e-9) -> np.ndarray:
    """Eigenvalues of ``A`` (m, m) on the unobservable subspace of ``(A, C)``.

    That subspace is the null space of the observability matrix ``[C; C A; ...; C A^(m-1)]``
    (found by SVD with relative tolerance ``rtol``); returns ``eig(N' A N)`` for an
    orthonormal basis ``N`` of it (empty when ``(A, C)`` is observable).
    """
    m = A.shape[0]
    blocks, Ak = [], np.eye(m)
    for _ in range(m):
        blocks.append(C @ Ak)
        Ak = Ak @ A
    O = np.vstack(blocks)
    _, s, Vt = np.linalg.svd(O)
    scale = max(1.0, float(s.max(initial=0.0)), float(np.linalg.norm(A, 2)))
    r = int(np.sum(s > rtol * scale))
    N = Vt[r:].T
    if N.shape[1] == 0:
        return np.zeros(0, dtype=complex)
    return np.linalg.eigvals(N.T @ A @ N)


@stored
def solve_L0(
    T3: np.ndarray,
    C1: np.ndarray,
    Ds1: np.ndarray,
    *,
    decay: float | None = None,
    margin: float = 1e-2,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Gain ``L0`` (m, n-m) by the LMI (2.32)-(2.33), so that ``Aq1 = -T3 + L0 C1`` is
    Hurwitz and ``L0 Ds1 = 0``.

    With ``N = I - Ds1 (Ds1' Ds1)^-1 Ds1'``, ``Pz2 = Z N`` [2.33] and ``Pz1 = Pz1'``:

        minimise   trace(Pz1) + |Pz2|_F
        subject to Pz1 >= I,
                   -T3' Pz1 + C1' Pz2' - Pz1 T3 + Pz2 C1 + 2 decay Pz1 <= -margin I   [2.32]

    and ``L0 = Pz1^-1 Pz2`` [2.25]. Since ``Pz1 L0 = Pz2``, the left side of (2.32) is
    ``Aq1' Pz1 + Pz1 Aq1``, so the LMI proves ``Re eig(Aq1) <= -decay``; the objective
    keeps ``Pz1`` near ``I`` and the gain small (``|L0| <= |Pz2|_F``).

    Some eigenvalues of ``Aq1`` cannot be moved by any ``L0`` with ``L0 Ds1 = 0``: those of
    ``-T3`` on the unobservable subspace of ``(-T3, N C1)`` (:func:`unobservable_modes`; for
    the thesis' ``Ds`` the eigenvalue -1). A fixed eigenvalue with ``Re >= 0`` raises
    ``DesignError``. ``decay`` defaults to ``0.5 min(1, mu)`` with ``mu`` the decay rate of
    the fixed modes (``mu = inf`` when there are none) and must be below ``mu``.

    Entries of ``L0`` below ``1e-7 max(1, max|L0|)`` are solver noise (Clarabel's tolerances
    are ~1e-8) and set to zero, and
    ``L0`` is replaced by ``L0 N`` so that ``L0 Ds1 = 0`` holds to rounding.
    Returns ``(L0, info)``.
    """
    m = T3.shape[0]
    k = C1.shape[0]
    N = np.eye(k) - Ds1 @ np.linalg.pinv(Ds1)
    fixed = unobservable_modes(-T3, N @ C1)
    mu = float(-fixed.real.max()) if fixed.size else np.inf
    if fixed.size and mu <= 1e-9:
        raise DesignError(
            f"L0 cannot make Aq1 = -T3 + L0 C1 Hurwitz: the eigenvalue(s) "
            f"{fmt_vec(fixed)} of -T3 are "
            "unobservable through (I - Ds1 pinv(Ds1)) C1, so no L0 with L0 Ds1 = 0 moves them "
            "((-T3, C1) is not detectable off Ds1, Lemma 2.1); choose S0 with another T3 "
            "(e.g. decouple(..., T3_des=I) when Ds_bottom = -Ds_top)",
            condition="Aq1_detectable",
        )
    if decay is None:
        decay = 0.5 * min(1.0, mu)
    if decay < 0 or (fixed.size and decay >= mu):
        raise DesignError(
            f"L0 LMI (2.32): decay = {fmt_num(decay)} is not achievable: the fixed eigenvalue(s)"
            f" {fmt_vec(fixed)} of Aq1 decay at rate {fmt_num(mu)}; choose 0 <= decay < "
            f"{fmt_num(mu)}",
            condition="L0_decay",
        )
    import cvxpy as cp

    Pz1 = cp.Variable((m, m), symmetric=True, name="Pz1")
    Z = cp.Variable((m, k), name="Z")
    Pz2 = Z @ N
    lhs = -T3.T @ Pz1 + C1.T @ Pz2.T - Pz1 @ T3 + Pz2 @ C1
    cons = [Pz1 >> np.eye(m), _sym(lhs) + 2.0 * decay * Pz1 << -margin * np.eye(m)]
    problem = cp.Problem(cp.Minimize(cp.trace(Pz1) + cp.norm(Pz2, "fro")), cons)
    info = solve_problem(problem, "L0 LMI (2.32)-(2.33)")
    P1 = _sym(np.asarray(Pz1.value, dtype=float))
    P2 = np.asarray(Z.value, dtype=float) @ N
    L0 = np.linalg.solve(P1, P2)
    L0[np.abs(L0) < 1e-7 * max(1.0, float(np.abs(L0).max(initial=0.0)))] = 0.0
    L0 = L0 @ N
    Aq1 = -T3 + L0 @ C1
    lmi = Aq1.T @ P1 + P1 @ Aq1 + 2.0 * decay * P1
    lmi_max = float(np.linalg.eigvalsh(_sym(lmi)).max())
    info.update(
        decay=float(decay),
        margin=float(margin),
        fixed_modes=[complex(z) for z in fixed],
        min_eig_Pz1=float(np.linalg.eigvalsh(P1).min()),
        max_eig_lmi=lmi_max,
        max_re_eig_Aq1=float(np.linalg.eigvals(Aq1).real.max()),
    )
    if not lmi_max < 0:
        raise DesignError(
            f"L0 LMI (2.32): the solution violates Aq1' Pz1 + Pz1 Aq1 + 2 decay Pz1 < 0: max "
            f"eig = {fmt_num(lmi_max, 4)} (solver status {info['status']!r}); the solve was "
            "inaccurate: lower decay or margin",
            condition="L0_lmi",
            status=info["status"],
        )
    return L0, info
