"""The thesis' AUV designs: the printed one (3.52)-(3.57), the repaired ``T3 = I`` one, and
the LMI design for the same plant.

Printed values (3.52)-(3.57), ``C_out = I6``, ``Ds = [0 -1 0 0 1 0]'``::

    S0 = [[1.43, 0,     0,    0,    0,     0   ],
          [0,    1.07, -0.26, 0,    0.07,  0.74],
          [0,   -0.26,  1.74, 0,    0.74, -0.25],
          [0,    0,     0,    1.43, 0,     0   ],
          [0,    1.15, -0.15, 0,    1.15, -0.15],
          [0,   -0.15, -0.25, 0,   -0.15,  1.56]]
    S0 Ds = [0 -1 1 0 0 0]'
    S1 block -CS02 C4^-1 = [[0, 0, 0], [0, -0.1243, -0.4863], [0, -0.6305, 0.0996]]
    T3 = [[0, 0, 0], [0, 1, -0.1533], [0, 0, -0.1750]]
    L0 = [[-5.0791, -0.0003, -0.0003], [-0.0004, -6.9364, -6.9364], [-0.0003, -8.7428, -8.7428]]

The printed ``S0`` is consistent with the rest to the 4 printed decimals of (3.55)-(3.57),
and its lower-left block ``CS03 = [[0, 0, 0], [0, 1.15, -0.15], [0, -0.15, -0.25]]`` differs
from ``C4 = [[1.43, 0, 0], [0, 1.15, -0.15], [0, -0.15, 1.56]]`` in two entries only: setting
``S0[3, 0] = 1.43`` and ``S0[5, 2] = 1.56`` makes ``CS03 = C4`` and so ``T3 = I`` exactly,
without touching ``S0 Ds`` (those entries multiply zeros of ``Ds``) — the repair of reference §4.
"""

from __future__ import annotations

import numpy as np

from jaxftc.design.core import DesignResult, decouple, from_matrices

THESIS_C_OUT = np.eye(6)
#: (6, 1) sensor-fault distribution of the thesis' simulations (position sensor 2 and
#: velocity sensor 5, opposite signs).
THESIS_DS = np.array([[0.0], [-1.0], [0.0], [0.0], [1.0], [0.0]])
#: printed S0 (3.52).
THESIS_S0 = np.array(
    [
        [1.43, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 1.07, -0.26, 0.0, 0.07, 0.74],
        [0.0, -0.26, 1.74, 0.0, 0.74, -0.25],
        [0.0, 0.0, 0.0, 1.43, 0.0, 0.0],
        [0.0, 1.15, -0.15, 0.0, 1.15, -0.15],
        [0.0, -0.15, -0.25, 0.0, -0.15, 1.56],
    ]
)
#: printed upper-right block of Tu (3.57).
THESIS_L0 = np.array(
    [
        [-5.0791, -0.0003, -0.0003],
        [-0.0004, -6.9364, -6.9364],
        [-0.0003, -8.7428, -8.7428],
    ]
)
#: printed S0 Ds (3.54).
THESIS_S0_DS = np.array([[0.0], [-1.0], [1.0], [0.0], [0.0], [0.0]])
#: printed S1 (3.55).
THESIS_S1 = np.array(
    [
        [1, 0, 0, 0, 0, 0],
        [0, 1, 0, 0, -0.1243, -0.4863],
        [0, 0, 1, 0, -0.6305, 0.0996],
        [0, 0, 0, 1, 0, 0],
        [0, 0, 0, 0, 1, 0],
        [0, 0, 0, 0, 0, 1],
    ],
    dtype=float,
)
#: printed T (3.56).
THESIS_T = np.array(
    [
        [1, 0, 0, 0, 0, 0],
        [0, 1, 0, 0, 0, 0],
        [0, 0, 1, 0, 0, 0],
        [0, 0, 0, 1, 0, 0],
        [0, 1, -0.1533, 0, 1, 0],
        [0, 0, -0.1750, 0, 0, 1],
    ],
    dtype=float,
)
#: printed Tu (3.57).
THESIS_TU = np.block([[np.eye(3), THESIS_L0], [np.zeros((3, 3)), np.eye(3)]])

#: Relative tolerance of the structural equalities for the printed design. ``S0`` is printed
#: with 2 decimals: entries of order 1 carry a rounding of up to 5e-3 (half a unit of the
#: last digit), so a rounded copy of an exact design could leave residuals of that relative
#: size in ``S0 Ds`` and ``S C_out T^-1``; ``L0`` (4 decimals, entries up to 8.7) adds far
#: less. The printed numbers in fact satisfy the equalities to rounding (the checks show
#: residuals near 1e-16), so this tolerance is a ceiling, not a crutch.
PRINTED_TOL = 5e-3


def repaired_thesis_S0() -> np.ndarray:
    """The printed ``S0`` (3.52) with ``S0[3, 0] = 1.43`` and ``S0[5, 2] = 1.56`` (0-indexed):
    then ``CS03 = C4`` and ``T3 = I`` exactly, ``S0 Ds`` unchanged (reference §4)."""
    S0 = THESIS_S0.copy()
    S0[3, 0] = 1.43
    S0[5, 2] = 1.56
    return S0


def thesis_printed_design(
    *, lambda1: float = 0.1, L1: np.ndarray | None = None, tol: float = PRINTED_TOL
) -> DesignResult:
    """The printed design of chapter 3 (3.52)-(3.57): ``C_out = I6``, ``Ds = [0 -1 0 0 1 0]'``,
    printed ``S0`` and ``L0``; the rest derived and checked at the printed precision
    (:data:`PRINTED_TOL`). ``T3`` has eigenvalues 0, 1, -0.175: usable for scheme 1 only."""
    return from_matrices(
        THESIS_C_OUT,
        THESIS_DS,
        THESIS_S0,
        THESIS_L0,
        lambda1=lambda1,
        L1=L1,
        tol=tol,
        name="thesis printed (3.52)-(3.57)",
    )


def repaired_thesis_design(
    *, lambda1: float = 0.1, L1: np.ndarray | None = None, decay: float | None = None
) -> DesignResult:
    """The repaired design for scheme 2 (reference §4): :func:`repaired_thesis_S0` (``T3 = I``)
    with ``L0`` re-solved by the LMI (2.32)-(2.33); checked at 1e-9."""
    return from_matrices(
        THESIS_C_OUT,
        THESIS_DS,
        repaired_thesis_S0(),
        None,
        lambda1=lambda1,
        L1=L1,
        decay=decay,
        name="thesis repaired (T3 = I)",
    )


def thesis_lmi_design(
    *, T3_des: np.ndarray | None = None, lambda1: float = 0.1, L1: np.ndarray | None = None
) -> DesignResult:
    """The AUV design computed by :func:`~jaxftc.design.core.decouple` (``m = 3``), optionally
    with ``T3_des`` (e.g. ``np.eye(3)`` for scheme 2)."""
    name = "thesis AUV, LMI" + ("" if T3_des is None else ", T3 fixed")
    return decouple(THESIS_C_OUT, THESIS_DS, 3, T3_des=T3_des, lambda1=lambda1, L1=L1, name=name)
