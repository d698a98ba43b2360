"""Threshold study (reference §6, Tables 3.1/4.1): fault-free runs, per run and channel the
largest ``|r|`` over ``[transient, t_final)``; the thesis' max rule and the false-alarm-rate
threshold with its Clopper-Pearson bound.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from jaxftc.scenarios.built import BuiltScenario
from jaxftc.studies import durable
from jaxftc.studies.engine import describe_study, finish, run_study
from jaxftc.studies.setup import (
    THESIS_THRESHOLDS,
    THRESHOLD_SEED_OFFSET,
    Prepared,
    Protocol,
    _check_study,
    channel_units,
    class_faults,
    horizon,
    prepare,
    settings,
    thesis_plant,
)
from jaxftc.studies.stats import far_threshold


def threshold_protocol(prep: Prepared, transient: float) -> Protocol:
    """Fault-free runs, reduce window ``[transient, t_final)``, no exceed levels."""
    if not 0 <= transient < prep.spec.t_final:
        raise ValueError(f"transient {transient} s must lie in [0, t_final = "
                         f"{prep.spec.t_final} s)")
    return Protocol(classes=("none",), templates=class_faults(prep),
                    onset=(float(transient), float(transient)),
                    window=(0.0, prep.spec.t_final - float(transient)),
                    levels=np.full(len(prep.channels), np.inf), noise_scale=1.0)


def summarize_thresholds(ds, channels: Sequence[str], alpha: float, confidence: float) -> dict:
    """Thresholds (max over ok runs) and false-alarm thresholds from a thresholds dataset."""
    ok = np.asarray(ds["ok"]).astype(bool)
    mx = np.asarray(ds["max_abs"])[ok]
    thr, far, far_thr = {}, {}, {}
    for j, ch in enumerate(channels):
        thr[ch] = float(np.max(mx[:, j])) if ok.any() else math.nan
        far[ch] = far_threshold(mx[:, j], alpha, confidence)
        far_thr[ch] = far[ch]["threshold"]
    return {"runs": int(ok.size), "ok_runs": int(ok.sum()), "nan_runs": int((~ok).sum()),
            "thresholds": thr, "far_thresholds": far_thr, "far": far, "alpha": alpha,
            "confidence": confidence}


def thresholds(sc: Mapping | BuiltScenario, runs: int, *, seed: int = 0, chunk: int | None = None,
               out: str | Path | None = None, t_final: float | None = None,
               transient: float | None = None, alpha: float | None = None,
               max_chunks: int | None = None, progress: bool = False, shard: bool = True,
               prep: Prepared | None = None) -> dict:
    """Threshold study (reference §6, Tables 3.1/4.1) of scenario ``sc`` (its faults removed).

    ``sc``: a scenario dict or a :class:`~jaxftc.scenarios.BuiltScenario` (its plant, model
    and design: :func:`~jaxftc.studies.setup.prepare`). Returns a dict with ``runs, dt, t_final, thresholds {channel: value}, far_thresholds,
    far {channel: {threshold, rank, exceed, rate, upper, ci}}, nan_runs, compile_s, run_s,
    wall_s, thesis`` and ``dataset`` (the per-realisation :class:`xarray.Dataset`), or
    ``{"interrupted": True, ...}`` when ``max_chunks`` stopped it.
    """
    t0 = time.perf_counter()
    _check_study(sc, out, t_final, runs=runs)
    st = settings(sc, chunk=chunk, transient=transient, alpha=alpha)
    if prep is None:
        tf = horizon(sc, t_final)
        if not float(st["transient"]) < tf:
            raise ValueError(f"transient {st['transient']} s must lie in [0, t_final = {tf:g} "
                             "s): lower --transient (montecarlo.transient) or raise the horizon")
    prep = prep or prepare(sc, t_final=t_final)
    proto = threshold_protocol(prep, float(st["transient"]))
    with durable.locked(out):  # released however the study ends
        ds, timing = run_study(prep, proto, runs, seed=seed, chunk=st["chunk"], out=out,
                               max_chunks=max_chunks, progress=progress, shard=shard,
                               study="thresholds")
        if ds is None:
            return {"interrupted": True, **timing}
        s = summarize_thresholds(ds, prep.channels, float(st["alpha"]), float(st["confidence"]))
        s.update({"scenario": prep.scenario.get("name", ""), "seed": seed, "dt": prep.spec.dt,
                  "t_final": prep.spec.t_final, "transient": float(st["transient"]),
                  "controller": prep.controller, "channels": list(prep.channels),
                  "units": dict(zip(prep.channels, channel_units(prep), strict=True)),
                  "thesis": THESIS_THRESHOLDS.get(prep.controller) if thesis_plant(prep) else None,
                  **timing})
        # the thresholds as variables too (not only inside summary_json)
        ds["threshold"] = ("channel", np.array([s["thresholds"][c] for c in prep.channels], float))
        ds["far_threshold"] = ("channel", np.array([s["far_thresholds"][c] for c in prep.channels],
                                                   float))
        describe_study(ds, prep)
        return finish(s, ds, out, t0)


# -- the thresholds of a faulty-run study (confusion, detection_vs_size) ---------------------


def study_thresholds(sc: Mapping, runs: int, st: Mapping, *, seed: int,
                     thresholds_seed: int | None, out: str | Path | None,
                     t_final: float | None, prep: Prepared | None, max_chunks: int | None,
                     progress: bool, shard: bool, **kw) -> dict:
    """The threshold study a faulty-run study makes its thresholds from: ``runs`` fault-free
    runs with seed ``thresholds_seed`` (default ``seed + THRESHOLD_SEED_OFFSET``, so its
    noise is not the study's), the study's chunk and transient, stored beside the study's
    ``out`` as ``<out>.thresholds.nc``; ``kw``: further :func:`thresholds` keywords."""
    return thresholds(sc, runs,
                      seed=seed + THRESHOLD_SEED_OFFSET if thresholds_seed is None
                      else thresholds_seed, chunk=st["chunk"],
                      out=None if out is None else Path(str(out) + ".thresholds.nc"),
                      t_final=t_final, transient=st["transient"], progress=progress,
                      shard=shard, prep=prep, max_chunks=max_chunks, **kw)

