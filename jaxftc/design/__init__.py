"""Design of the decoupling transformations and observer gains (chapter 2), checked.

Entry points (NumPy/SciPy/cvxpy with Clarabel, run outside jit):

- :func:`decouple` — ``S0`` by the LMI (2.29)-(2.31), ``L0`` by (2.32)-(2.33), the rest derived;
- :func:`from_matrices` — a given ``S0`` (and ``L0``), the rest derived;
- :func:`thesis_printed_design`, :func:`repaired_thesis_design`, :func:`thesis_lmi_design`;
- :func:`check_design` (run on every design before it is returned) and :func:`check_scheme2`
  (``-T3`` Hurwitz and the KYP LMI (4.26)-(4.27)).

Each returns a :class:`DesignResult` holding a :class:`Design` pytree (float64 JAX arrays
for the jitted observers) and its :class:`CheckReport`.
"""

from jaxftc.design.checks import (
    COND_MAX,
    TOL_COMPUTED,
    Check,
    CheckReport,
    check_design,
    derive_matrices,
)
from jaxftc.design.core import (
    DesignResult,
    check_decoupling_feasible,
    decouple,
    from_matrices,
    max_alpha_for_Ds1,
    validate_plant,
)
from jaxftc.design.errors import DesignError, DesignWarning
from jaxftc.design.lmi import solve_L0, solve_S0, unobservable_modes
from jaxftc.design.report import design_report_text
from jaxftc.design.scheme2 import Scheme2Check, check_scheme2, scheme2_info
from jaxftc.design.thesis import (
    PRINTED_TOL,
    THESIS_C_OUT,
    THESIS_DS,
    THESIS_L0,
    THESIS_S0,
    repaired_thesis_design,
    repaired_thesis_S0,
    thesis_lmi_design,
    thesis_printed_design,
)
from jaxftc.design.types import Design

__all__ = [
    "COND_MAX",
    "PRINTED_TOL",
    "THESIS_C_OUT",
    "THESIS_DS",
    "THESIS_L0",
    "THESIS_S0",
    "TOL_COMPUTED",
    "Check",
    "CheckReport",
    "Design",
    "DesignError",
    "DesignResult",
    "DesignWarning",
    "Scheme2Check",
    "check_decoupling_feasible",
    "check_design",
    "check_scheme2",
    "decouple",
    "derive_matrices",
    "design_report_text",
    "from_matrices",
    "max_alpha_for_Ds1",
    "repaired_thesis_S0",
    "repaired_thesis_design",
    "scheme2_info",
    "solve_L0",
    "solve_S0",
    "thesis_lmi_design",
    "thesis_printed_design",
    "unobservable_modes",
    "validate_plant",
]
