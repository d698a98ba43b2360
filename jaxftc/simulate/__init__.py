"""Fixed-step simulation of one realisation (``lax.scan``) and of a batch (``vmap``).

The scan runs over *blocks* of ``hold_steps`` steps (one measurement-noise sample per block,
reference §1.2): each block draws its noise vector and its current increments at once, then an inner
scan integrates the closed loop with RK4. Outputs are either decimated trajectories of chosen
signals, or running reductions over time windows kept in the scan carry (max |s|, sum s,
sum s^2, sample count, and the first/last time |s| exceeds a level), so big batches never
store trajectories.

Modules: :mod:`~jaxftc.simulate.driver` (the one scan driver: :func:`init_carry`,
:func:`advance`, :func:`finalize`, :func:`simulate` with ``checkpoint=``),
:mod:`~jaxftc.simulate.batch` (:func:`realisation_keys`, :func:`monte_carlo`,
:func:`run_batch`, sharded over the devices) and :mod:`~jaxftc.simulate.compiled`
(:class:`Baked` and the bounded compile cache).
"""

from __future__ import annotations

from jaxftc.simulate.batch import (
    COMPILED,
    monte_carlo,
    realisation_keys,
    run_batch,
    to_numpy,
)
from jaxftc.simulate.compiled import (
    KEEP_DYNAMIC,
    Baked,
    CompileCache,
)
from jaxftc.simulate.driver import (
    DIVERGENCE_BOUND,
    DRAWS,
    Reductions,
    SimResult,
    SimSpec,
    Trajectories,
    advance,
    finalize,
    init_carry,
    no_reductions,
    signal_slices,
    simulate,
    simulate_jit,
)

__all__ = [
    "COMPILED",
    "DIVERGENCE_BOUND",
    "DRAWS",
    "KEEP_DYNAMIC",
    "Baked",
    "CompileCache",
    "Reductions",
    "SimResult",
    "Trajectories",
    "SimSpec",
    "advance",
    "finalize",
    "init_carry",
    "monte_carlo",
    "no_reductions",
    "realisation_keys",
    "run_batch",
    "signal_slices",
    "simulate",
    "simulate_jit",
    "to_numpy",
]
