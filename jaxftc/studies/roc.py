"""ROC study: detection vs false-alarm probability per residual channel."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from jaxftc.studies import durable
from jaxftc.studies.common import (
    class_protocol,
    faults_meta,
    faulty_setup,
    protocol_meta,
    run_per_class,
)
from jaxftc.studies.engine import finish
from jaxftc.studies.setup import (
    Prepared,
    _channel_class,
    _check_study,
    settings,
)
from jaxftc.studies.stats import auc_mann_whitney, pd_at_pfa, roc_curve, threshold_grid


def summarize_roc(ds, prep: Prepared, n_thresholds: int = 200,
                  pfa_levels: Sequence[float] = (0.01, 0.05, 0.1)) -> dict:
    """ROC per residual channel from a confusion-style dataset (``mean_abs`` over the
    decision window, ``class``, ``ok``): detections are the runs of the channel's class,
    false alarms the runs of class ``none``; NaN runs excluded and counted.

    Per channel: ``class, n_detect, n_false, thresholds`` (the grid), ``pd, pfa`` (at each),
    ``auc`` (Mann-Whitney, exact), ``auc_grid`` (trapezoid on the grid) and ``pd_at_pfa``
    ``{level: {threshold, pfa, pd}}`` at the false-alarm threshold of the ``none`` runs'
    statistics (:func:`far_threshold`, exact, not on the grid)."""
    ok = np.asarray(ds["ok"]).astype(bool)
    stat = np.asarray(ds["mean_abs"], dtype=float)
    cls = np.asarray(ds["class"]).astype(str)
    owner = _channel_class(prep)
    none = ok & (cls == "none")
    out = {}
    for j, ch in enumerate(prep.channels):
        sd = stat[ok & (cls == owner[j]), j]
        sf = stat[none, j]
        grid = threshold_grid(sd, sf, n=n_thresholds)
        pd, pfa = roc_curve(sd, sf, grid)
        # thresholds decreasing: P_FA and P_D both non-decreasing, from (0, 0) to (1, 1)
        gx, gy = np.r_[0.0, pfa[::-1], 1.0], np.r_[0.0, pd[::-1], 1.0]
        auc_grid = (float(np.sum(np.diff(gx) * (gy[1:] + gy[:-1]) / 2))
                    if sd.size and sf.size else math.nan)
        at = pd_at_pfa(sd, sf, pfa_levels)
        out[ch] = {"class": owner[j], "n_detect": int(sd.size), "n_false": int(sf.size),
                   "thresholds": grid, "pd": pd, "pfa": pfa,
                   "auc": auc_mann_whitney(sd, sf), "auc_grid": auc_grid, "pd_at_pfa": at}
    return {"channels": list(prep.channels), "roc": out, "n_thresholds": int(n_thresholds),
            "runs": int(ok.size), "nan_runs": int((~ok).sum())}


def roc(sc: Mapping, runs_per_class: int, *, seed: int = 0, chunk: int | None = None,
        out: str | Path | None = None, t_final: float | None = None,
        fault_specs: Mapping[str, Mapping] | None = None, onset: Sequence[float] | None = None,
        window: Sequence[float] | None = None, noise_scale: float | None = None,
        n_thresholds: int = 200, dataset=None, max_chunks: int | None = None,
        progress: bool = False, shard: bool = True, prep: Prepared | None = None) -> dict:
    """ROC study: detection vs false-alarm probability per residual channel over a grid of
    ``n_thresholds`` log-spaced thresholds (:func:`summarize_roc`).

    One confusion-style batch of ``runs_per_class`` runs per class (``fa1..``, ``fs``/``fs..``,
    ``none``) with the confusion protocol (onset, window, noise scale, faults from the
    [montecarlo] table or keywords; no exceed levels: the statistic is the decision's mean
    ``|r_j|`` over ``[onset + a, onset + b)``), chunked and resumable with ``out`` (study
    "roc"). ``dataset``: summarise an existing confusion/roc dataset instead of running.
    """
    t0 = time.perf_counter()
    _check_study(sc, out, t_final, runs_per_class=None if dataset is not None else
                 runs_per_class, n_thresholds=n_thresholds)
    st = settings(sc, chunk=chunk, onset=None if onset is None else list(onset),
                  window=None if window is None else list(window), noise_scale=noise_scale)
    fspecs, lo, hi, prep = faulty_setup(sc, st, t_final, fault_specs, prep)
    proto = class_protocol(prep, st, fspecs, lo, hi, np.full(len(prep.channels), np.inf))
    with durable.locked(out):  # released however the study ends
        if dataset is not None:
            ds, timing = dataset, {"compile_s": 0.0, "run_s": 0.0, "chunks_done": 0,
                                   "chunks_loaded": 0}
            if list(ds["channel"].values) != list(prep.channels):
                raise ValueError(f"dataset channels {list(ds['channel'].values)} differ from the "
                                 f"scenario's {list(prep.channels)}")
        else:
            ds, timing = run_per_class(prep, proto, runs_per_class, st, "roc", seed=seed, out=out,
                                       max_chunks=max_chunks, progress=progress, shard=shard)
            if ds is None:
                return {"interrupted": True, **timing}
        s = summarize_roc(ds, prep, n_thresholds)
        meta = {**protocol_meta(prep, proto, seed, ("runs_per_class", runs_per_class),
                                t_final=float(ds.attrs.get("t_final", prep.spec.t_final))),
                "faults": faults_meta(prep, proto, prep.classes)}
        if dataset is not None:  # the protocol the dataset was made with, where it says
            made = json.loads(ds.attrs.get("summary_json", "{}"))
            meta.update({k: made[k] for k in meta if k in made})
            meta["source"] = ds.attrs.get("study", "")
        s.update({**meta, "statistic": "mean |r_j| over the window", **timing})
        return finish(s, ds, out, t0, store=dataset is None)
