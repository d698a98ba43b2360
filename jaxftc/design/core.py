"""Checked designs: :func:`decouple` (LMIs of chapter 2) and :func:`from_matrices` (given S0, L0).

Both return a :class:`DesignResult` whose ``design`` is a :class:`~jaxftc.design.types.Design`
of float64 JAX arrays, only after :func:`~jaxftc.design.checks.check_design` has passed.
Everything here is NumPy/SciPy/cvxpy, run outside jit.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from typing import Any

import jax.numpy as jnp
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from jaxftc.design.checks import (
    COND_MAX,
    TOL_COMPUTED,
    CheckReport,
    check_design,
    derive_matrices,
)
from jaxftc.design.errors import DesignError
from jaxftc.design.fmt import fmt_num, fmt_vec, sorted_eigvals
from jaxftc.design.lmi import solve_L0, solve_S0
from jaxftc.design.types import Design

DESIGN_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Design))


@dataclasses.dataclass(frozen=True)
class DesignResult:
    """A checked design and what was learnt on the way.

    Attributes:
        design: the :class:`~jaxftc.design.types.Design` (float64 JAX arrays) for the observers.
        report: the :class:`~jaxftc.design.checks.CheckReport` it passed.
        warnings: notes that are not failures (e.g. ``-T3`` not Hurwitz: unfit for scheme 2).
        info: how it was made: ``source`` ("lmi" or "given"), solver status, objective and
            residuals of each LMI, ``alpha``, ``decay``, ``lambda1``, ``tol``, ``cond_max``.
        name: a label for reports.
    """

    design: Design
    report: CheckReport
    warnings: tuple[str, ...] = ()
    info: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    name: str = "design"

    def matrices(self) -> dict[str, np.ndarray]:
        """The design's matrices as NumPy arrays, plus ``T`` [2.11] and ``Tu`` [2.17]."""
        out = {k: np.asarray(getattr(self.design, k)) for k in DESIGN_FIELDS}
        m, k = out["L0"].shape
        out["T"] = np.block([[np.eye(m), np.zeros((m, m))], [out["T3"], np.eye(m)]])
        out["Tu"] = np.block([[np.eye(m), out["L0"]], [np.zeros((k, m)), np.eye(k)]])
        return out

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (what ``jaxftc design SCENARIO --json`` prints): ``name``,
        ``matrices`` (every matrix as nested lists, ``T`` and ``Tu`` included), ``checks``
        (``{name: {"ok": bool, "value": float, "margin": float}}``), ``warnings`` (list of
        str) and ``info`` (solver status etc.); non-finite numbers become ``None``."""
        return {
            "name": self.name,
            "matrices": {k: v.tolist() for k, v in self.matrices().items()},
            "checks": self.report.as_dict(),
            "warnings": list(self.warnings),
            "info": jsonable(dict(self.info)),
        }

    def dumps(self, indent: int | None = 2) -> str:
        """:meth:`to_json` as a strict JSON string."""
        return json.dumps(self.to_json(), indent=indent, allow_nan=False)

    def text(self) -> str:
        """Human-readable matrices, check table and warnings (:func:`design_report_text`)."""
        from jaxftc.design.report import design_report_text

        return design_report_text(self)


def jsonable(x: Any) -> Any:
    """``x`` made JSON-serialisable for the design report: :func:`jaxftc.io.jsonable` with
    every non-finite number as null."""
    from jaxftc.io import jsonable as _jsonable

    return _jsonable(x, nonfinite="null")


# --------------------------------------------------------------------------------------------
# input validation and the structural feasibility of decoupling


def _as_matrix(x: ArrayLike, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 2:
        raise ValueError(f"{name} must be a 2-D matrix; got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} has non-finite entries")
    return a


def validate_plant(C_out: ArrayLike, Ds: ArrayLike, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Check shapes and ranks of ``C_out`` (n, n) and ``Ds`` (n, p) for ``n = 2m`` states.

    A 1-D ``Ds`` is one column. Raises ``ValueError`` for a non-square or singular ``C_out``,
    ``n != 2m``, a rank-deficient ``Ds`` or more fault columns than ``n - m``.
    Returns float64 ``(C_out, Ds)``.
    """
    C = _as_matrix(C_out, "C_out")
    if C.shape[0] != C.shape[1]:
        raise ValueError(
            f"C_out must be square (n, n) and invertible; got shape {C.shape}. The output "
            "redefinition needs as many independent outputs as states (C_out = I when every "
            "position and velocity is measured)"
        )
    n = C.shape[0]
    if int(m) != m or m < 1:
        raise ValueError(
            f"m (number of inputs / generalised coordinates) must be a positive int; got {m}"
        )
    m = int(m)
    if n != 2 * m:
        raise ValueError(
            f"C_out is {n} x {n} but m = {m}: an Euler-Lagrange state x = [q; qdot] has "
            f"n = 2m = {2 * m} states"
        )
    D = np.asarray(Ds, dtype=float)
    if D.ndim == 1:
        D = D[:, None]
    D = _as_matrix(D, "Ds")
    if D.shape[0] != n or D.shape[1] < 1:
        raise ValueError(f"Ds must be (n, p) = ({n}, p) with p >= 1; got shape {D.shape}")
    sc = np.linalg.svd(C, compute_uv=False)
    if sc.min() <= 1e-12 * sc.max():
        raise ValueError(
            f"C_out is singular: singular values {fmt_vec(sc)} (cond = "
            f"{fmt_num(sc.max() / max(sc.min(), 1e-300))}); the output redefinition and the "
            "fault-corrected state x = C_out^-1 (y - Ds fs) need an invertible C_out"
        )
    p = D.shape[1]
    sd = np.linalg.svd(D, compute_uv=False)
    rank = int(np.sum(sd > 1e-10 * max(sd.max(), 1e-300)))
    if rank < p:
        raise ValueError(
            f"Ds ({n} x {p}) is rank deficient: rank {rank} < {p} columns (singular values "
            f"{fmt_vec(sd)}); fault directions must be independent to be decoupled and "
            "reconstructed: drop or merge the dependent columns"
        )
    if p > n - m:
        raise ValueError(
            f"Ds has p = {p} columns but at most n - m = {n - m} sensor faults can be "
            "decoupled (Ds1 is (n-m) x p with full column rank [2.7])"
        )
    return C, D


def _is_identity(C: np.ndarray) -> bool:
    return bool(np.max(np.abs(C - np.eye(C.shape[0]))) <= 1e-12)


def check_decoupling_feasible(
    C_out: np.ndarray, Ds: np.ndarray, m: int, *, T3_des: np.ndarray | None = None
) -> None:
    """Cheap rank tests that decide whether decoupling is possible, before any solver runs.

    With ``E = C_out^-1 Ds = [E1; E2]`` (position and velocity parts), ``S0 Ds = [Ds1; 0]``
    means ``CS03 E1 + C4 E2 = 0``, i.e. ``E2 = -T3 E1`` [2.7, 2.11], and
    ``Ds1 = C1 E1`` must have full column rank. Hence:

    - ``rank(E1) = p`` is necessary and sufficient for (2.29)-(2.31) with ``Ds1`` free (take
      ``T3 E1 = -E2``, ``CS03 = C4 T3``, ``CS02 = -T3' C4``); a direction ``v`` with
      ``E1 v = 0`` is a fault on velocity states only ("Ds direction ties velocity sensor 5 to
      no position sensor: decoupling is infeasible with C_out = I").
    - if ``E2 = E1 Y`` then ``range(E1)`` is ``T3``-invariant for every feasible ``S0`` and
      the eigenvalues of ``Y`` are eigenvalues of ``Aq1`` that no ``L0`` moves; they must be
      stable (thesis: ``Y = -1``, the eigenvalue -1 of ``Aq1``).
    - a given ``T3_des`` must satisfy ``T3_des E1 = -E2``.

    Raises ``DesignError`` naming the direction and what to change.
    """
    n = C_out.shape[0]
    p = Ds.shape[1]
    E = np.linalg.solve(C_out, Ds)
    E1, E2 = E[:m], E[m:]
    ident = _is_identity(C_out)
    _, s, Vt = np.linalg.svd(E1)
    scale = max(float(np.linalg.norm(E, 2)), 1e-300)
    rank = int(np.sum(s > 1e-10 * scale))
    if rank < p:
        v = Vt[rank:][0]
        d = Ds @ v
        d = d / d[np.argmax(np.abs(d))]
        d[np.abs(d) < 1e-10] = 0.0
        if ident:
            sensors = [i + 1 for i in range(m, n) if abs(d[i]) > 1e-10]
            which = (
                f"velocity sensor {sensors[0]}"
                if len(sensors) == 1
                else "velocity sensors " + ", ".join(str(i) for i in sensors)
            )
            head = (
                f"Ds direction ties {which} to no position sensor: decoupling is infeasible "
                "with C_out = I"
            )
        else:
            head = (
                "Ds direction moves velocity states only (C_out^-1 Ds v has no position part): "
                "decoupling is infeasible with this C_out"
            )
        raise DesignError(
            f"{head} (the combination Ds v = {fmt_vec(d)}, v = {fmt_vec(v)}, has no "
            f"position part; S0 Ds = [Ds1; 0] needs (C_out^-1 Ds)_bottom = -T3 "
            f"(C_out^-1 Ds)_top with rank((C_out^-1 Ds)_top) = p = {p} [2.7, 2.11], here rank "
            f"{rank}). Every sensor-fault direction must also move a position sensor, e.g. "
            "Ds = [0, -1, 0, 0, 1, 0]' of the thesis; drop or change that column",
            condition="decoupling_feasible",
        )
    Y = np.linalg.lstsq(E1, E2, rcond=None)[0]
    if np.linalg.norm(E1 @ Y - E2, 2) <= 1e-10 * scale:
        ev = np.linalg.eigvals(Y)
        if ev.real.max() >= -1e-12:
            raise DesignError(
                f"Ds fixes the eigenvalue(s) {fmt_vec(sorted_eigvals(Y))} of Aq1 = -T3 + L0 C1 "
                "for every S0 and L0: decoupling forces -T3 E1 = E2 = E1 Y (E = C_out^-1 Ds = "
                "[E1; E2]), and those modes are invisible once L0 Ds1 = 0 [2.20], so the "
                "sensor observer cannot be stable. With C_out = I a fault must move its "
                "velocity sensor against its position sensor (Ds_bottom = c Ds_top with c < 0, "
                "as the thesis' Ds = [0, -1, 0, 0, 1, 0]')",
                condition="Aq1_detectable",
            )
    if T3_des is not None:
        res = float(np.linalg.norm(T3_des @ E1 + E2, 2))
        ref = float(np.linalg.norm(T3_des, 2) * np.linalg.norm(E1, 2) + np.linalg.norm(E2, 2))
        if res > 1e-9 * max(ref, 1e-300):
            hint = (
                "T3_des = I works when Ds_bottom = -Ds_top"
                if ident
                else "T3_des must map the position part of C_out^-1 Ds to minus its velocity part"
            )
            raise DesignError(
                f"T3_des is incompatible with Ds: decoupling needs T3_des E1 = -E2 with "
                f"E = C_out^-1 Ds = [E1; E2] [2.7, 2.11]; residual |T3_des E1 + E2| = "
                f"{fmt_num(res)}; {hint}",
                condition="T3_des_compatible",
            )


def max_alpha_for_Ds1(C_out: np.ndarray, Ds: np.ndarray, m: int, Ds1: np.ndarray) -> float:
    """Largest ``alpha`` that (2.29) can reach with ``(S0 Ds)[:n-m] = Ds1`` fixed (a necessary
    bound): for ``x = E v``, ``E = C_out^-1 Ds = [E1; E2]``, ``x' Cs x = v' E1' Ds1 v``, so
    ``Cs + Cs' >= alpha I`` needs ``E1' Ds1 + Ds1' E1 >= alpha E' E``; returns
    ``2 lambda_min(sym(E1' Ds1), E' E)`` (generalised eigenvalue; <= 0: no alpha works)."""
    E = np.linalg.solve(C_out, Ds)
    G = 0.5 * (E[:m].T @ Ds1 + Ds1.T @ E[:m])
    return float(2.0 * scipy.linalg.eigh(G, E.T @ E, eigvals_only=True).min())


def _as_square(x: ArrayLike | None, k: int, name: str) -> np.ndarray | None:
    if x is None:
        return None
    a = _as_matrix(x, name)
    if a.shape != (k, k):
        raise ValueError(f"{name} must be ({k}, {k}); got shape {a.shape}")
    return a


def _scheme2_note(T3: np.ndarray) -> list[str]:
    ev = np.linalg.eigvals(-T3)
    if ev.real.max() < 0:
        return []
    return [
        f"-T3 is not Hurwitz (eig(T3) = {fmt_vec(sorted_eigvals(T3))}): fine for scheme 1, but "
        "scheme 2 needs -T3 Hurwitz (check_scheme2 refuses it); pass T3_des=I to decouple()"
    ]


def _finish(
    mats: dict[str, np.ndarray],
    *,
    tol: float,
    cond_max: float,
    info: dict[str, Any],
    name: str,
) -> DesignResult:
    report = check_design(mats, tol=tol, cond_max=cond_max, title=f"design check: {name}")
    design = Design(**{k: jnp.asarray(mats[k], dtype=jnp.float64) for k in DESIGN_FIELDS})
    info = {**info, "tol": float(tol), "cond_max": float(cond_max)}
    return DesignResult(
        design=design,
        report=report,
        warnings=tuple(_scheme2_note(mats["T3"])),
        info=info,
        name=name,
    )


def _L1_args(lambda1: float, L1: ArrayLike | None, Q02: ArrayLike | None, k: int) -> tuple:
    L1a = _as_square(L1, k, "L1")
    Q02a = _as_square(Q02, k, "Q02")
    if L1a is None and not lambda1 > 0:
        raise ValueError(f"lambda1 must be > 0 (L1 = Aq4 + lambda1 I); got {lambda1}")
    if Q02a is not None and np.linalg.eigvalsh(0.5 * (Q02a + Q02a.T)).min() <= 0:
        raise ValueError("Q02 must be symmetric positive definite [3.10]")
    return L1a, Q02a


# --------------------------------------------------------------------------------------------
# public entry points


def decouple(
    C_out: ArrayLike,
    Ds: ArrayLike,
    m: int,
    *,
    T3_des: ArrayLike | None = None,
    Ds1: ArrayLike | None = None,
    alpha: float | None = None,
    symmetric_C4: bool = True,
    decay: float | None = None,
    lambda1: float = 0.1,
    L1: ArrayLike | None = None,
    Q02: ArrayLike | None = None,
    tol: float = TOL_COMPUTED,
    cond_max: float = COND_MAX,
    name: str = "lmi design",
) -> DesignResult:
    """Design the decoupling transformations and observer gains by the LMIs of chapter 2.

    Args:
        C_out: (n, n) invertible output matrix, ``n = 2m``.
        Ds: (n, p) or (n,) sensor-fault distribution, full column rank, ``p <= m``.
        m: number of generalised coordinates / inputs.
        T3_des: (m, m) optional: impose ``T3 = T3_des`` by ``CS03 = C4 T3_des`` (scheme 2
            needs ``-T3`` Hurwitz; ``T3_des = I`` works whenever ``Ds_bottom = -Ds_top``).
        Ds1: (n-m, p) optional: impose ``(S0 Ds)[:n-m] = Ds1`` [2.31]; else it is free.
        alpha: the constant of (2.29), ``Cs + Cs' >= alpha I``; sets the scale of ``S0``.
            Default 2 (so ``S0 = C_out^-1`` when ``Ds`` needs no redefinition); with ``Ds1``
            given, ``min(2, alpha_max / 2)`` with the bound of :func:`max_alpha_for_Ds1`.
        symmetric_C4: impose ``C4 = C4'`` (needed by the KYP step of scheme 2, ``P22 = C4'``).
        decay: guaranteed decay rate of ``Aq1`` in the L0 LMI (default: see
            :func:`~jaxftc.design.lmi.solve_L0`).
        lambda1: ``L1 = Aq4 + lambda1 I`` when ``L1`` is not given, so ``As2 = -lambda1 I``.
        L1: (n-m, n-m) optional explicit sensor-observer gain.
        Q02: (n-m, n-m) right side of (3.10), default ``I`` (``P02 = I / (2 lambda1)``).
        tol: relative tolerance of the structural equalities of the check (1e-9).
        cond_max: bound on ``cond(S0)`` and ``cond(C4)``.
        name: label for reports.

    Steps: (1) ``S0`` by (2.29)-(2.31) with the objective ``min |S0 C_out|_F``
    (:func:`~jaxftc.design.lmi.solve_S0`: a unique, well-conditioned answer,
    ``cond(Cs) <= 2 |Cs|_F / alpha``); (2) ``S1, S, C1, C4, T3, Ds1`` by (2.9)-(2.12);
    (3) ``L0 = Pz1^-1 Pz2`` by (2.32)-(2.33) (:func:`~jaxftc.design.lmi.solve_L0`);
    (4) ``Aq1..Aq4`` [2.27], ``L1``, ``P02`` [3.10]; (5) :func:`check_design`.

    Structural infeasibility is found by rank tests before any solve
    (:func:`check_decoupling_feasible`); a solver status other than optimal raises
    ``DesignError`` with the status. Returns a :class:`DesignResult`.
    """
    C, D = validate_plant(C_out, Ds, m)
    m = int(m)
    n = C.shape[0]
    k = n - m
    T3d = _as_square(T3_des, m, "T3_des")
    Ds1a = None
    if Ds1 is not None:
        Ds1a = (
            np.asarray(Ds1, dtype=float).reshape(k, -1)
            if np.ndim(Ds1) == 1
            else _as_matrix(Ds1, "Ds1")
        )
        if Ds1a.shape != (k, D.shape[1]):
            raise ValueError(f"Ds1 must be (n-m, p) = ({k}, {D.shape[1]}); got {Ds1a.shape}")
        if np.linalg.matrix_rank(Ds1a) < D.shape[1]:
            raise ValueError("Ds1 must have full column rank [2.7]")
    if Ds1a is not None:
        a_max = max_alpha_for_Ds1(C, D, m, Ds1a)
        if a_max <= 0 or (alpha is not None and alpha >= a_max):
            raise DesignError(
                f"S0 LMI (2.29)-(2.31) is infeasible with this Ds1: x = C_out^-1 Ds v gives "
                f"x' Cs x = v' E1' Ds1 v, so Cs + Cs' >= alpha I needs alpha < {fmt_num(a_max)}"
                + (
                    ", so no alpha > 0 works (Ds1 points against the position part E1 of "
                    "C_out^-1 Ds: flip its sign)"
                    if a_max <= 0
                    else f"; got alpha = {fmt_num(alpha)}: lower alpha"
                )
                + ", or leave Ds1 free",
                condition="S0_lmi",
            )
        if alpha is None:
            alpha = min(2.0, 0.5 * a_max)
    if alpha is None:
        alpha = 2.0
    if not alpha > 0:
        raise ValueError(f"alpha must be > 0 [2.29]; got {alpha}")
    L1a, Q02a = _L1_args(lambda1, L1, Q02, k)
    check_decoupling_feasible(C, D, m, T3_des=T3d)

    S0, info_S0 = solve_S0(C, D, m, T3_des=T3d, Ds1=Ds1a, alpha=alpha, symmetric_C4=symmetric_C4)
    pre = derive_matrices(C, D, S0, np.zeros((m, k)))
    L0, info_L0 = solve_L0(pre["T3"], pre["C1"], pre["Ds1"], decay=decay)
    mats = derive_matrices(C, D, S0, L0, lambda1=lambda1, L1=L1a, Q02=Q02a)
    info = {
        "source": "lmi",
        "S0_lmi": info_S0,
        "L0_lmi": info_L0,
        "lambda1": None if L1a is not None else float(lambda1),
    }
    return _finish(mats, tol=tol, cond_max=cond_max, info=info, name=name)


def from_matrices(
    C_out: ArrayLike,
    Ds: ArrayLike,
    S0: ArrayLike,
    L0: ArrayLike | None = None,
    *,
    lambda1: float = 0.1,
    L1: ArrayLike | None = None,
    Q02: ArrayLike | None = None,
    decay: float | None = None,
    tol: float = TOL_COMPUTED,
    cond_max: float = COND_MAX,
    name: str = "given design",
) -> DesignResult:
    """A checked design from a given ``S0`` (n, n) and optionally ``L0`` (m, n-m).

    ``m = n / 2``. The rest follows from (2.9)-(2.12), (2.27) and (3.10) as in
    :func:`~jaxftc.design.checks.derive_matrices`; with ``L0=None`` it is solved by the LMI
    (2.32)-(2.33) (:func:`~jaxftc.design.lmi.solve_L0`, ``decay`` as there). Use it for the
    thesis' printed ``S0`` (3.52) and ``L0`` (3.57), with ``tol`` at their printed precision
    (see :func:`~jaxftc.design.thesis.thesis_printed_design`). Raises ``ValueError`` for bad
    shapes, ``DesignError`` for infeasible decoupling or a failed check.
    """
    C = _as_matrix(C_out, "C_out")
    n = C.shape[0]
    if n % 2:
        raise ValueError(f"C_out must be (2m, 2m) for an Euler-Lagrange plant; got {C.shape}")
    m = n // 2
    k = n - m
    C, D = validate_plant(C, Ds, m)
    S0a = _as_matrix(S0, "S0")
    if S0a.shape != (n, n):
        raise ValueError(f"S0 must be ({n}, {n}); got shape {S0a.shape}")
    L1a, Q02a = _L1_args(lambda1, L1, Q02, k)
    check_decoupling_feasible(C, D, m)
    info: dict[str, Any] = {
        "source": "given",
        "lambda1": None if L1a is not None else float(lambda1),
    }
    if L0 is None:
        pre = derive_matrices(C, D, S0a, np.zeros((m, k)))
        L0a, info["L0_lmi"] = solve_L0(pre["T3"], pre["C1"], pre["Ds1"], decay=decay)
        info["source"] = "given S0, L0 by LMI"
    else:
        L0a = _as_matrix(L0, "L0")
        if L0a.shape != (m, k):
            raise ValueError(f"L0 must be (m, n-m) = ({m}, {k}); got shape {L0a.shape}")
    mats = derive_matrices(C, D, S0a, L0a, lambda1=lambda1, L1=L1a, Q02=Q02a)
    return _finish(mats, tol=tol, cond_max=cond_max, info=info, name=name)
