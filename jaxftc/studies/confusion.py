"""Isolation study (reference §6, Table 3.2): one fault per run, the decision is the channel
with the largest ratio of mean ``|r_j|`` over the decision window to its threshold.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from jaxftc.studies import durable
from jaxftc.studies.common import (
    class_protocol,
    faults_meta,
    faulty_setup,
    protocol_meta,
    run_per_class,
)
from jaxftc.studies.engine import describe_study, finish, precompile
from jaxftc.studies.setup import (
    THESIS_CONFUSION,
    Prepared,
    _check_study,
    settings,
    study_horizon,
    thesis_plant,
)
from jaxftc.studies.stats import _quantile, clopper_pearson
from jaxftc.studies.thresholds import study_thresholds


def decide(mean_abs: np.ndarray, thr: np.ndarray, prep: Prepared) -> np.ndarray:
    """Decision per run (reference §6): class of the channel with the largest ``mean |r_j| / T_j``;
    ``"none"`` when all ratios are below 1. ``mean_abs`` (B, c), ``thr`` (c,)."""
    ratio = mean_abs / thr[None, :]
    ch_cls = [next(c for c, chs in prep.class_channels.items() if j in chs)
              for j in range(len(prep.channels))]
    best = np.argmax(ratio, axis=1)
    dec = np.array([ch_cls[b] for b in best], dtype=object)
    dec[np.max(ratio, axis=1) < 1.0] = "none"
    return dec.astype(str)


def summarize_confusion(ds, prep: Prepared, thr: Mapping[str, float],
                        confidence: float = 0.95) -> dict:
    """Confusion matrix, accuracies with Clopper-Pearson intervals, detection delays and false
    alarms from a confusion dataset (NaN runs excluded and counted)."""
    ok = np.asarray(ds["ok"]).astype(bool)
    t = np.array([thr[c] for c in prep.channels], dtype=float)
    dec = decide(np.asarray(ds["mean_abs"]), t, prep)
    true = np.asarray(ds["class"]).astype(str)
    classes = list(prep.classes)
    M = np.zeros((len(classes), len(classes)), dtype=int)
    for a, b in zip(true[ok], dec[ok], strict=True):
        M[classes.index(a), classes.index(b)] += 1
    fe = np.asarray(ds["first_exceed"])
    onset = np.asarray(ds["onset"])
    cls_acc, delay = {}, {}
    for i, c in enumerate(classes):
        n = int(M[i].sum())
        k = int(M[i, i])
        lo, hi = clopper_pearson(k, n, confidence)
        cls_acc[c] = {"accuracy": k / n if n else math.nan, "correct": k, "n": n,
                      "ci": [lo, hi]}
        sel = ok & (true == c)
        chs = list(prep.class_channels.get(c, range(len(prep.channels))))
        d = np.min(fe[sel][:, chs], axis=1) - onset[sel] if sel.any() else np.zeros(0)
        det = np.isfinite(d)
        delay[c] = {"median": _quantile(d, 0.5), "p90": _quantile(d, 0.9),
                    "detected": int(det.sum()), "n": int(sel.sum())}
    faulty = [i for i, c in enumerate(classes) if c != "none"]
    nf = int(M[faulty].sum())
    kf = int(sum(M[i, i] for i in faulty))
    ntot = int(M.sum())
    none_i = classes.index("none")
    return {
        "classes": classes, "matrix": M.tolist(),
        "accuracy": float(np.trace(M) / ntot) if ntot else math.nan,
        "accuracy_ci": list(clopper_pearson(int(np.trace(M)), ntot, confidence)),
        "accuracy_faulty": kf / nf if nf else math.nan,
        "accuracy_faulty_ci": list(clopper_pearson(kf, nf, confidence)),
        "class_accuracy": cls_acc, "detection_delay_s": delay,
        "false_alarms_none": int(M[none_i].sum() - M[none_i, none_i]),
        "missed": {c: int(M[i, none_i]) for i, c in enumerate(classes) if c != "none"},
        "nan_runs": int((~ok).sum()), "runs": int(ok.size), "thresholds": dict(thr),
        "decided": dec,
    }


def confusion(sc: Mapping, runs_per_class: int, *, seed: int = 0, chunk: int | None = None,
              out: str | Path | None = None, thresholds_runs: int = 40,
              thresholds_seed: int | None = None, thr: Mapping[str, float] | None = None,
              t_final: float | None = None, threshold_t_final: float | None = None,
              fault_specs: Mapping[str, Mapping] | None = None,
              onset: Sequence[float] | None = None, window: Sequence[float] | None = None,
              noise_scale: float | None = None, threshold_kind: str | None = None,
              transient: float | None = None, max_chunks: int | None = None,
              progress: bool = False, shard: bool = True, prep: Prepared | None = None,
              thr_prep: Prepared | None = None) -> dict:
    """Isolation study (reference §6, Table 3.2): ``runs_per_class`` runs of each class.

    Thresholds: ``thr`` if given, else a threshold study of ``thresholds_runs`` fault-free
    runs at the scenario's nominal noise over ``threshold_t_final`` (default the scenario's
    t_final) with seed ``thresholds_seed`` (default ``seed + 1000003``, so its noise is not
    the confusion runs' noise), ``threshold_kind`` "max" (thesis) or "far". The confusion runs
    last ``t_final`` (default ``onset[1] + horizon``) with noise scaled by ``noise_scale``.
    """
    t0 = time.perf_counter()
    _check_study(sc, out, t_final, runs_per_class=runs_per_class,
                 thresholds_runs=thresholds_runs if thr is None else None)
    if threshold_t_final is not None:
        from jaxftc import inputs

        inputs.positive(threshold_t_final, "threshold_t_final")
    if thr is not None and not isinstance(thr, Mapping):
        raise TypeError(f"thr must be a mapping {{channel: threshold}}, got "
                        f"{type(thr).__name__}")
    st = settings(sc, chunk=chunk, onset=None if onset is None else list(onset),
                  window=None if window is None else list(window), noise_scale=noise_scale,
                  threshold_kind=threshold_kind, transient=transient)
    study_horizon(st, t_final)  # refused before the thresholds run, not after
    thr_info: dict[str, Any] = {}
    if thr is None:
        if max_chunks is None:  # compile the confusion runs' programs while the thresholds run
            fspecs, lo, hi, prep = faulty_setup(sc, st, t_final, fault_specs, prep)
            proto0 = class_protocol(prep, st, fspecs, lo, hi, np.ones(len(prep.channels)))
            precompile(prep, proto0, runs_per_class * len(proto0.classes), seed=seed,
                       chunk=st["chunk"], out=out, shard=shard)
        ts = study_thresholds(sc, thresholds_runs, st, seed=seed,
                              thresholds_seed=thresholds_seed, out=out,
                              t_final=threshold_t_final, prep=thr_prep,
                              max_chunks=max_chunks, progress=progress, shard=shard)
        if ts.get("interrupted"):
            return ts
        thr = ts["thresholds"] if st["threshold_kind"] == "max" else ts["far_thresholds"]
        thr_info = {k: ts[k] for k in ("runs", "nan_runs", "t_final", "compile_s", "run_s",
                                       "far_thresholds", "far", "chunks_done",
                                       "chunks_loaded")}
    fspecs, lo, hi, prep = faulty_setup(sc, st, t_final, fault_specs, prep, thr)
    levels = np.array([float(thr[c]) for c in prep.channels])
    proto = class_protocol(prep, st, fspecs, lo, hi, levels)
    with durable.locked(out):  # released however the study ends
        ds, timing = run_per_class(prep, proto, runs_per_class, st, "confusion", seed=seed,
                                   out=out, max_chunks=max_chunks, progress=progress, shard=shard)
        if ds is None:
            return {"interrupted": True, **timing}
        s = summarize_confusion(ds, prep, {c: float(thr[c]) for c in prep.channels},
                                float(st["confidence"]))
        ds["decided"] = ("realisation", s.pop("decided"))
        ds["threshold"] = ("channel", levels)
        describe_study(ds, prep)
        s.update({**protocol_meta(prep, proto, seed, ("runs_per_class", runs_per_class)),
                  "threshold_kind": st["threshold_kind"], "threshold_study": thr_info,
                  "faults": faults_meta(prep, proto, prep.classes), "thesis": THESIS_CONFUSION if thesis_plant(prep) else None,
                  **timing})
        s["compile_s"] = timing["compile_s"] + thr_info.get("compile_s", 0.0)
        return finish(s, ds, out, t0)
