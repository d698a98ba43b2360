"""The checked design handed to the jitted observers and controllers (reference §2-4)."""

from __future__ import annotations

from jax import Array

from jaxftc._pytree import pytree_dataclass


@pytree_dataclass
class Design:
    """Decoupling transformations and observer gains of chapter 2-3, as arrays.

    ``n`` states, ``m`` inputs (n = 2m), ``p`` sensor-fault columns. Names follow the thesis.

    Attributes:
        C_out: (n, n) output matrix, invertible.
        Ds: (n, p) sensor-fault distribution, full column rank.
        S0: (n, n) output redefinition, ``S0 Ds = [Ds1; 0]`` [2.7].
        S1: (n, n) ``[[I, -CS02 C4^-1], [0, I]]`` [2.9].
        S: (n, n) ``S1 S0``.
        C1: (n-m, m) ``CS01 - CS02 C4^-1 CS03``.
        C4: (m, m) lower-right block of ``S0 C_out``, nonsingular.
        C4_inv: (m, m) its inverse.
        T3: (m, m) ``C4^-1 CS03`` [2.11]; ``h2 = T3 x1 + x2``.
        Ds1: (n-m, p) upper block of ``S0 Ds``.
        Ds1_pinv: (p, n-m) ``pinv(Ds1)`` (fault reconstruction [3.18]).
        L0: (m, n-m) upper-right block of ``Tu`` [2.17], ``L0 Ds1 = 0``.
        Aq1, Aq2, Aq3, Aq4: (m, m), (m, n-m), (n-m, m), (n-m, n-m) [2.27-2.28].
        L1: (n-m, n-m) sensor-observer gain, ``Aq4 - L1`` Hurwitz.
        P02: (n-m, n-m) Lyapunov matrix of ``As2 = Aq4 - L1`` [3.10], positive definite.
    """

    C_out: Array
    Ds: Array
    S0: Array
    S1: Array
    S: Array
    C1: Array
    C4: Array
    C4_inv: Array
    T3: Array
    Ds1: Array
    Ds1_pinv: Array
    L0: Array
    Aq1: Array
    Aq2: Array
    Aq3: Array
    Aq4: Array
    L1: Array
    P02: Array
