"""Derived matrices of a design and the check every design passes before it is returned.

Given ``C_out`` (n, n), ``Ds`` (n, p), ``S0`` (n, n) and ``L0`` (m, n-m), with ``n = 2m``
and the blocks ``Cs = S0 C_out = [[CS01, CS02], [CS03, C4]]`` (rows split after ``n - m``,
columns after ``m``; ``C4`` is m x m), the rest of the design follows [2.9-2.12, 2.17, 2.27]:

    C4_inv = C4^-1,   T3 = C4^-1 CS03,   S1 = [[I, -CS02 C4^-1], [0, I]],   S = S1 S0
    C1 = CS01 - CS02 C4^-1 CS03,   Ds1 = (S0 Ds)[:n-m],   T = [[I, 0], [T3, I]]
    Aq1 = -T3 + L0 C1,   Aq2 = T3 L0 - L0 C1 L0,   Aq3 = C1,   Aq4 = -C1 L0
    L1 = Aq4 + lambda1 I (default),   As2 = Aq4 - L1,   As2' P02 + P02 As2 = -Q02   [3.10]

:func:`check_design` verifies the conditions by their defining equations (residuals and
eigenvalues, never stored numbers) and returns a :class:`CheckReport`.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Iterator, Mapping
from typing import Any, NamedTuple

import numpy as np
import scipy.linalg

from jaxftc.design.errors import DesignError
from jaxftc.design.fmt import fmt_num, fmt_vec, sorted_eigvals

#: default relative tolerance of the structural equalities for computed designs.
TOL_COMPUTED = 1e-9
#: default bound on cond(S0) and cond(C4): with it, rounding in products with S0 stays
#: below ``1e6 * 2.2e-16 ~ 2e-10``, inside :data:`TOL_COMPUTED`.
COND_MAX = 1e6
#: smallest accepted ``sigma_min / sigma_max`` of ``Ds1`` (full column rank).
RANK_TOL = 1e-8


class Check(NamedTuple):
    """One condition of a design check.

    ``margin`` is signed so that the condition holds iff ``margin > 0``: ``tol - value`` for a
    residual that must stay below ``tol``, ``-value`` for a largest real part that must be
    negative, ``value`` for a smallest eigenvalue that must be positive, and
    ``log10(limit / value)`` for a condition number bounded by ``limit``.
    """

    ok: bool
    value: float
    margin: float
    description: str


@dataclasses.dataclass(frozen=True)
class CheckReport:
    """The conditions of one check, by name (ordered), each a :class:`Check`."""

    checks: Mapping[str, Check]
    title: str = "design check"

    @property
    def ok(self) -> bool:
        """Whether every condition holds."""
        return all(c.ok for c in self.checks.values())

    @property
    def failures(self) -> list[str]:
        """Names of the conditions that fail."""
        return [k for k, c in self.checks.items() if not c.ok]

    def __getitem__(self, name: str) -> Check:
        return self.checks[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.checks)

    def __len__(self) -> int:
        return len(self.checks)

    def as_dict(self) -> dict[str, dict[str, Any]]:
        """``{name: {"ok": bool, "value": float, "margin": float}}`` (non-finite -> None)."""
        return {
            k: {"ok": bool(c.ok), "value": _finite(c.value), "margin": _finite(c.margin)}
            for k, c in self.checks.items()
        }

    def table(self) -> str:
        """A small fixed-width table: condition, ok, value, margin, meaning."""
        w = max([len("condition")] + [len(k) for k in self.checks])
        lines = [
            f"{self.title}",
            f"{'condition':<{w}}  {'ok':<4}  {'value':>10}  {'margin':>10}  meaning",
        ]
        for k, c in self.checks.items():
            lines.append(
                f"{k:<{w}}  {'yes' if c.ok else 'NO':<4}  {c.value:>10.3g}  {c.margin:>10.3g}"
                f"  {c.description}"
            )
        return "\n".join(lines)

    def print(self) -> None:
        """Print :meth:`table`."""
        print(self.table())

    def __str__(self) -> str:
        return self.table()


def _finite(x: float) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def _norm(A: np.ndarray) -> float:
    return float(np.linalg.norm(A, 2)) if A.size else 0.0


def _rel(residual: np.ndarray, *scales: float) -> float:
    """``|residual|_2 / prod(scales)`` (0 when the residual is exactly zero)."""
    r = _norm(residual)
    if r == 0.0:
        return 0.0
    s = float(np.prod(scales)) if scales else 1.0
    return r / max(s, 1e-300)


def _cond(A: np.ndarray) -> float:
    with np.errstate(all="ignore"):
        c = float(np.linalg.cond(A))
    return c if np.isfinite(c) else float("inf")


def derive_matrices(
    C_out: np.ndarray,
    Ds: np.ndarray,
    S0: np.ndarray,
    L0: np.ndarray,
    *,
    lambda1: float = 0.1,
    L1: np.ndarray | None = None,
    Q02: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """All matrices of a design from ``C_out`` (n, n), ``Ds`` (n, p), ``S0`` (n, n), ``L0``
    (m, n-m), as NumPy float64 arrays [2.9-2.12, 2.17, 2.27, 3.10].

    ``L1`` defaults to ``Aq4 + lambda1 I`` (so ``As2 = -lambda1 I``) and ``Q02`` to ``I``, which
    gives ``P02 = I / (2 lambda1)``. Besides the fields of
    :class:`~jaxftc.design.types.Design` it returns ``T`` (n, n) [2.11], ``Tu = [[I_m, L0],
    [0, I_{n-m}]]`` (n, n) [2.17], ``Cs = S0 C_out``, ``As2`` and ``Q02``. Raises
    ``DesignError`` when ``C4`` is singular.
    """
    n = S0.shape[0]
    m = L0.shape[0]
    k = n - m
    Cs = S0 @ C_out
    CS01, CS02, CS03, C4 = Cs[:k, :m], Cs[:k, m:], Cs[k:, :m], Cs[k:, m:]
    if not np.isfinite(_cond(C4)) or _cond(C4) > 1e14:
        raise DesignError(
            f"C4 (lower-right m x m block of S0 C_out) is singular: cond(C4) = "
            f"{fmt_num(_cond(C4))}; the output redefinition needs C4 nonsingular [2.8]: "
            "choose another S0 (decouple() guarantees C4 + C4' > 0 [2.30])",
            condition="C4_nonsingular",
        )
    C4_inv = np.linalg.inv(C4)
    T3 = C4_inv @ CS03
    S1 = np.block([[np.eye(k), -CS02 @ C4_inv], [np.zeros((m, k)), np.eye(m)]])
    S = S1 @ S0
    C1 = CS01 - CS02 @ C4_inv @ CS03
    Ds1 = (S0 @ Ds)[:k]
    Ds1_pinv = np.linalg.pinv(Ds1)
    Aq1 = -T3 + L0 @ C1
    Aq2 = T3 @ L0 - L0 @ C1 @ L0
    Aq3 = C1.copy()
    Aq4 = -C1 @ L0
    if L1 is None:
        L1 = Aq4 + lambda1 * np.eye(k)
    As2 = Aq4 - L1
    Q02 = np.eye(k) if Q02 is None else np.asarray(Q02, dtype=float)
    try:
        # solve_continuous_lyapunov(a, q) solves a X + X a^H = q: a = As2', q = -Q02. A
        # non-Hurwitz As2 may make it (nearly) singular: the check then reports As2_hurwitz.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            P02 = scipy.linalg.solve_continuous_lyapunov(As2.T, -Q02)
        P02 = 0.5 * (P02 + P02.T)
    except (np.linalg.LinAlgError, ValueError, scipy.linalg.LinAlgError):
        P02 = np.full((k, k), np.nan)
    T = np.block([[np.eye(m), np.zeros((m, m))], [T3, np.eye(m)]])
    Tu = np.block([[np.eye(m), L0], [np.zeros((k, m)), np.eye(k)]])
    return {
        "C_out": C_out,
        "Ds": Ds,
        "S0": S0,
        "S1": S1,
        "S": S,
        "C1": C1,
        "C4": C4,
        "C4_inv": C4_inv,
        "T3": T3,
        "Ds1": Ds1,
        "Ds1_pinv": Ds1_pinv,
        "L0": L0,
        "Aq1": Aq1,
        "Aq2": Aq2,
        "Aq3": Aq3,
        "Aq4": Aq4,
        "L1": np.asarray(L1, dtype=float),
        "P02": P02,
        "T": T,
        "Tu": Tu,
        "Cs": Cs,
        "As2": As2,
        "Q02": Q02,
    }


def check_design(
    mats: Mapping[str, Any],
    *,
    tol: float = TOL_COMPUTED,
    cond_max: float = COND_MAX,
    raise_on_failure: bool = True,
    title: str = "design check",
) -> CheckReport:
    """Check a design by its defining equations; raise ``DesignError`` if any condition fails.

    ``mats`` holds at least ``C_out, Ds, S0, S, C1, C4, T3, Ds1, L0, Aq1, Aq4, L1, P02`` as
    arrays (a :class:`~jaxftc.design.types.Design` converted with ``vars``, or the output of
    :func:`derive_matrices`); ``Q02`` defaults to ``I``. Conditions, with residuals relative
    to the norms of their factors (spectral norms):

    - ``S_C_Tinv``: ``|S C_out T^-1 - diag(C1, C4)| / (|S| |C_out| |T^-1|) <= tol`` [2.4]
    - ``S_Ds``: ``|S Ds - [Ds1; 0]| / (|S| |Ds|) <= tol`` [2.4, 2.7, 2.10]
    - ``Ds1_rank``: ``sigma_min(Ds1) / sigma_max(Ds1) > 1e-8`` (full column rank) [2.7]
    - ``L0_Ds1``: ``|L0 Ds1| / (|L0| |Ds1|) <= tol`` [2.20]
    - ``Aq1_hurwitz``: ``max Re eig(Aq1) < 0``, ``Aq1 = -T3 + L0 C1`` [2.19]
    - ``As2_hurwitz``: ``max Re eig(Aq4 - L1) < 0`` [3.10]
    - ``P02_posdef``: ``min eig(P02) > 0`` [3.10]
    - ``P02_lyapunov``: ``|As2' P02 + P02 As2 + Q02| / |Q02| <= tol`` [3.10]
    - ``cond_S0``, ``cond_C4``: condition numbers at most ``cond_max``.

    Returns the :class:`CheckReport`; with ``raise_on_failure`` (default) a failure raises
    ``DesignError`` naming every failed condition, its numbers and what to change.
    """
    a = {k: np.asarray(v, dtype=float) for k, v in mats.items()}
    C_out, Ds, S0, S = a["C_out"], a["Ds"], a["S0"], a["S"]
    C1, C4, T3, Ds1, L0 = a["C1"], a["C4"], a["T3"], a["Ds1"], a["L0"]
    Aq1, Aq4, L1, P02 = a["Aq1"], a["Aq4"], a["L1"], a["P02"]
    m = C4.shape[0]
    k = Ds1.shape[0]
    Q02 = a.get("Q02", np.eye(k))
    As2 = Aq4 - L1
    T_inv = np.block([[np.eye(m), np.zeros((m, m))], [-T3, np.eye(m)]])
    blockdiag = np.block([[C1, np.zeros((k, m))], [np.zeros((m, C1.shape[1])), C4]])
    target_Ds = np.vstack([Ds1, np.zeros((m, Ds1.shape[1]))])

    out: dict[str, Check] = {}
    hints: dict[str, str] = {}

    def residual(name: str, value: float, desc: str, hint: str) -> None:
        ok = bool(np.isfinite(value) and value <= tol)
        out[name] = Check(ok, value, tol - value if np.isfinite(value) else -np.inf, desc)
        hints[name] = hint

    def negative(name: str, value: float, desc: str, hint: str) -> None:
        ok = bool(np.isfinite(value) and value < 0)
        out[name] = Check(ok, value, -value if np.isfinite(value) else -np.inf, desc)
        hints[name] = hint

    def positive(name: str, value: float, desc: str, hint: str) -> None:
        ok = bool(np.isfinite(value) and value > 0)
        out[name] = Check(ok, value, value if np.isfinite(value) else -np.inf, desc)
        hints[name] = hint

    residual(
        "S_C_Tinv",
        _rel(S @ C_out @ T_inv - blockdiag, _norm(S), _norm(C_out), _norm(T_inv)),
        "|S C_out T^-1 - diag(C1, C4)| rel. [2.4]",
        "S C_out T^-1 must be block diagonal: S = S1 S0 with S1 of (2.9) and T3 = C4^-1 CS03 "
        "(2.11); rebuild the design from S0 with from_matrices()",
    )
    residual(
        "S_Ds",
        _rel(S @ Ds - target_Ds, _norm(S), _norm(Ds)),
        "|S Ds - [Ds1; 0]| rel. [2.7, 2.10]",
        "the last m rows of S0 Ds must vanish (decoupling, 2.7): solve S0 with decouple() "
        "(2.29)-(2.31), or give an S0 with S0 Ds = [Ds1; 0]",
    )
    sv = np.linalg.svd(Ds1, compute_uv=False) if Ds1.size else np.zeros(1)
    rank_value = float(sv.min() / sv.max()) if sv.max() > 0 else 0.0
    out["Ds1_rank"] = Check(
        rank_value > RANK_TOL,
        rank_value,
        rank_value - RANK_TOL,
        "sigma_min/sigma_max of Ds1 (full column rank) [2.7]",
    )
    hints["Ds1_rank"] = (
        "Ds1 = (S0 Ds)[:n-m] must have full column rank (fault reconstruction needs pinv(Ds1), "
        "3.18): give S0 nonsingular and Ds full column rank"
    )
    residual(
        "L0_Ds1",
        _rel(L0 @ Ds1, _norm(L0), _norm(Ds1)),
        "|L0 Ds1| rel. [2.20]",
        "L0 must annihilate Ds1 (2.20): pass L0=None to re-solve it by (2.32)-(2.33), or "
        "replace L0 by L0 (I - Ds1 pinv(Ds1))",
    )
    ev1 = np.linalg.eigvals(Aq1)
    negative(
        "Aq1_hurwitz",
        float(ev1.real.max()),
        "max Re eig(Aq1), Aq1 = -T3 + L0 C1 [2.19]",
        f"eig(Aq1) = {fmt_vec(sorted_eigvals(Aq1))}; re-solve L0 by the LMI (2.32)-(2.33) "
        "(L0=None) or choose S0 (T3) so that (-T3, C1) is detectable (Lemma 2.1)",
    )
    with np.errstate(all="ignore"):
        ev2 = np.linalg.eigvals(As2) if np.all(np.isfinite(As2)) else np.array([np.nan])
    negative(
        "As2_hurwitz",
        float(ev2.real.max()),
        "max Re eig(Aq4 - L1) [3.10]",
        f"eig(Aq4 - L1) = {fmt_vec(sorted_eigvals(As2)) if np.all(np.isfinite(As2)) else 'nan'}"
        "; choose L1 = Aq4 + lambda1 I with lambda1 > 0 (the default) or any L1 that makes "
        "Aq4 - L1 Hurwitz",
    )
    P02s = 0.5 * (P02 + P02.T)
    pmin = float(np.linalg.eigvalsh(P02s).min()) if np.all(np.isfinite(P02s)) else np.nan
    positive(
        "P02_posdef",
        pmin,
        "min eig(P02) [3.10]",
        "P02 solves As2' P02 + P02 As2 = -Q02 with Q02 > 0; it is positive definite iff "
        "As2 = Aq4 - L1 is Hurwitz: fix L1",
    )
    lyap = As2.T @ P02 + P02 @ As2 + Q02
    residual(
        "P02_lyapunov",
        _rel(lyap, _norm(Q02)) if np.all(np.isfinite(lyap)) else np.nan,
        "|As2' P02 + P02 As2 + Q02| / |Q02| [3.10]",
        "recompute P02 = solve_continuous_lyapunov(As2', -Q02) (pass P02 via from_matrices "
        "derivation, not by hand)",
    )
    for name, M, what in (("cond_S0", S0, "S0"), ("cond_C4", C4, "C4")):
        c = _cond(M)
        margin = float(np.log10(cond_max / c)) if np.isfinite(c) and c > 0 else -np.inf
        out[name] = Check(
            bool(np.isfinite(c) and c <= cond_max),
            c,
            margin,
            f"cond({what}) <= {cond_max:.0e} (margin in decades)",
        )
        hints[name] = (
            f"cond({what}) is above cond_max = {cond_max:.3g}: choose a better-conditioned S0 "
            "(decouple() minimises |S0 C_out|_F subject to Cs + Cs' >= alpha I, which bounds "
            "cond(Cs) and cond(C4) by 2 |Cs| / alpha) or raise cond_max"
        )

    report = CheckReport(out, title=title)
    if raise_on_failure and not report.ok:
        parts = []
        for name in report.failures:
            c = report[name]
            parts.append(
                f"{name} failed ({c.description}): value {fmt_num(c.value, 4)}, margin "
                f"{fmt_num(c.margin, 3)} (tol {tol:.1g}); {hints[name]}"
            )
        raise DesignError(
            "design check failed: " + " | ".join(parts),
            condition=report.failures[0],
            report=report,
        )
    return report
