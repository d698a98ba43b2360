"""Run a loaded scenario: the library logic behind ``jaxftc simulate`` and the figures.

:func:`run_scenario` builds the scenario, runs its realisations with
:func:`jaxftc.simulate.run_batch` and summarises them (:mod:`jaxftc.metrics`);
:func:`complete` marks the per-channel numbers a short horizon has no data for.
"""

from __future__ import annotations


def run_scenario(sc: dict, *, runs: int = 1, seed: int = 0, record: bool = True,
                 progress: bool = False, t_final: float | None = None):
    """Build and run a loaded scenario; returns ``(built, result, summary)`` (``built``: the
    :class:`~jaxftc.scenarios.BuiltScenario`)."""
    import jax
    import numpy as np

    from jaxftc import budget, inputs, metrics, scenarios, signals
    from jaxftc.simulate.batch import realisation_keys, run_batch

    inputs.scenario(sc)
    runs = inputs.count(runs, "runs")
    seed = inputs.seed(seed, "seed")
    built = scenarios.build(sc, reduce=metrics.REDUCE, exceed=metrics.EXCEED,
                            decimate=None if record else 0, t_final=t_final)
    spec = built.spec
    # the trajectories' memory and the run's time, before anything is compiled
    sizes = signals.sizes(built.m, built.n, built.p)
    samples = spec.n_steps // spec.decimate + 1 if spec.decimate else 0
    budget.check(f"{runs} run(s) of {spec.n_steps} steps",
                 budget.estimate(runs, spec.n_steps, samples,
                                 1 + sum(sizes.get(k, 1) for k in spec.record), per_run=64),
                 "lower --runs, raise sim.decimate, record fewer signals (record=...), or "
                 "drop --out/--plot (no trajectories are kept then)")
    red = metrics.reductions_for(built.fault_specs, built.m, built.p, spec.t_final)
    keys = realisation_keys(jax.random.key(seed), np.arange(runs))
    res, timing = run_batch(built.params, keys, spec, red, chunks=20 if progress else 1,
                            progress=progress)
    summary = metrics.summarize(res, built.params, built.fault_specs, built.channels,
                                built.coords, spec.t_final, spec.dt)
    summary.update(timing)
    return built, res, summary


def complete(summary: dict, channels, coords) -> dict:
    """Fill the per-channel numbers of a run summary that have no data (a fault that starts
    after the horizon, no fault at all) with NaN, so tables and figures of a short horizon
    mark them instead of failing; ``summary["no_data"]`` lists the channels."""
    nan = float("nan")
    est = summary.setdefault("estimate_error", {})
    missing = [ch for ch in channels if ch not in est]
    for ch in missing:
        est[ch] = {"mean": nan, "max": nan}
    for key in ("pre_fault_max", "settle_s"):
        d = summary.setdefault(key, {})
        for ch in channels:
            d.setdefault(ch, nan if key == "pre_fault_max" else None)
    for key in ("tracking_max", "tracking_rms", "control_rms"):
        d = summary.setdefault(key, {})
        for c in coords:
            if d.get(c) is None:
                d[c] = nan
    summary["no_data"] = missing
    return summary
