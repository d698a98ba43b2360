"""Detection probability against fault size: one batch over (faulty class, size factor)."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from jaxftc.studies import durable
from jaxftc.studies.common import class_protocol, faults_meta, faulty_setup, protocol_meta
from jaxftc.studies.engine import finish, precompile, run_study
from jaxftc.studies.setup import (
    Prepared,
    Protocol,
    _channel_class,
    _check_study,
    channel_units,
    settings,
    study_horizon,
)
from jaxftc.studies.stats import _min_size, clopper_pearson
from jaxftc.studies.thresholds import study_thresholds

#: default magnitude factors of :func:`detection_vs_size` (9 log-spaced from 1e-2 to 1e2)
DEFAULT_FACTORS = tuple(float(v) for v in np.geomspace(1e-2, 1e2, 9))


def summarize_detection(ds, prep: Prepared, proto: Protocol, thr: Mapping[str, float], *,
                        pd_target: float = 0.9, detect: str = "exceed",
                        confidence: float = 0.95) -> dict:
    """Detection probability per channel (and class) and fault size from a
    :func:`detection_vs_size` dataset.

    A run of class ``c`` is detected on channel ``j`` of ``c`` if ``|r_j| > T_j`` at some
    time in ``[onset, onset + window[1])`` (``detect="exceed"``, the event whose per-run
    probability the false-alarm threshold bounds) or if the decision statistic, mean ``|r_j|``
    over the window, is above ``T_j`` (``detect="mean"``); a class is detected if any of its
    channels is. Both are reported (``pd``, ``pd_mean``); ``min`` (the smallest size with
    ``P_D >= pd_target`` from which it stays there) uses ``detect``."""
    if detect not in ("exceed", "mean"):
        raise ValueError(f"detect must be 'exceed' or 'mean', got {detect!r}")
    ok = np.asarray(ds["ok"]).astype(bool)
    cls = np.asarray(ds["class"]).astype(str)
    fac = np.asarray(ds["factor"], dtype=float)
    on = np.asarray(ds["onset"], dtype=float)
    mean = np.asarray(ds["mean_abs"], dtype=float)
    fe = np.asarray(ds["first_exceed"], dtype=float)
    t = np.array([float(thr[c]) for c in prep.channels])
    det_x = (fe - on[:, None]) < proto.window[1]
    det_m = mean > t[None, :]
    factors = np.unique(np.asarray(proto.factors, dtype=float))
    owner = _channel_class(prep)
    units = channel_units(prep)
    nominal = {c: float(proto.templates.magnitude[prep.classes.index(c)])
               for c in proto.classes}

    def curve(sel_cls, cols, scale):
        rows = []
        for f in factors:
            sel = ok & (cls == sel_cls) & (fac == f)
            n = int(sel.sum())
            kx = int(det_x[sel][:, cols].any(axis=1).sum())
            km = int(det_m[sel][:, cols].any(axis=1).sum())
            size = f * nominal[sel_cls] * scale
            ratio = (float(np.median(mean[sel][:, cols[0]] / abs(size)))
                     if n and size != 0 else math.nan)
            rows.append({"factor": float(f), "size": float(size), "n": n,
                         "nan_runs": int(((cls == sel_cls) & (fac == f) & ~ok).sum()),
                         "pd": kx / n if n else math.nan,
                         "pd_ci": list(clopper_pearson(kx, n, confidence)),
                         "pd_mean": km / n if n else math.nan,
                         "estimate_ratio": ratio})
        pd = np.array([r["pd" if detect == "exceed" else "pd_mean"] for r in rows])
        mn = _min_size(factors, pd, pd_target)
        mn["size"] = None if mn["factor"] is None else mn["factor"] * nominal[sel_cls] * scale
        mn["size_interp"] = (None if mn["factor_interp"] is None else
                             mn["factor_interp"] * nominal[sel_cls] * scale)
        return rows, mn

    chans, classes = {}, {}
    for j, ch in enumerate(prep.channels):
        if owner[j] not in proto.classes:
            continue
        rows, mn = curve(owner[j], [j], float(prep.scale[j]))
        chans[ch] = {"class": owner[j], "threshold": float(t[j]), "unit": units[j],
                     "nominal": nominal[owner[j]] * float(prep.scale[j]), "points": rows,
                     "min": mn}
    for c in proto.classes:
        cols = list(prep.class_channels[c])
        rows, mn = curve(c, cols, 1.0)
        classes[c] = {"channels": [prep.channels[j] for j in cols], "nominal": nominal[c],
                      "points": rows, "min": mn}
    return {"channels": chans, "classes": classes, "factors": factors.tolist(),
            "pd_target": pd_target, "detect": detect, "runs": int(ok.size),
            "nan_runs": int((~ok).sum()), "thresholds": {c: float(thr[c]) for c in thr}}


def detection_vs_size(sc: Mapping, runs_per_point: int, *,
                      factors: Sequence[float] | None = None, seed: int = 0,
                      chunk: int | None = None, out: str | Path | None = None,
                      thr: Mapping[str, float] | None = None, thresholds_runs: int = 100,
                      thresholds_seed: int | None = None, alpha: float | None = None,
                      threshold_t_final: float | None = None, t_final: float | None = None,
                      fault_specs: Mapping[str, Mapping] | None = None,
                      onset: Sequence[float] | None = None,
                      window: Sequence[float] | None = None, noise_scale: float = 1.0,
                      pd_target: float = 0.9, detect: str = "exceed",
                      transient: float | None = None, max_chunks: int | None = None,
                      progress: bool = False, shard: bool = True,
                      prep: Prepared | None = None, thr_prep: Prepared | None = None) -> dict:
    """Detection probability against fault size: one batch of ``runs_per_point`` runs per
    (faulty class, factor); realisation ``i`` has class ``classes[i % K]`` and its fault the
    class' nominal magnitude (:data:`DEFAULT_FAULTS`, or ``fault_specs`` / [montecarlo]
    faults) times ``factors[(i // K) % F]`` (:data:`DEFAULT_FACTORS`: 1e-2 .. 1e2) — data in
    the batched :class:`Faults`, one compiled program for every size.

    Thresholds: ``thr`` if given, else the false-alarm thresholds at ``alpha`` (default the
    [montecarlo] alpha, 1 %) of a threshold study of ``thresholds_runs`` fault-free runs
    (seed ``seed + 1000003``, horizon ``threshold_t_final``, default the scenario's). The
    detection runs have onset ``U(onset)``, horizon ``t_final`` (default ``onset[1] +
    horizon``), noise scaled by ``noise_scale`` (default 1: the thresholds' noise, so the
    false-alarm rate holds). Summary: :func:`summarize_detection`.
    """
    t0 = time.perf_counter()
    _check_study(sc, out, t_final, runs_per_point=runs_per_point,
                 thresholds_runs=thresholds_runs if thr is None else None)
    st = settings(sc, chunk=chunk, onset=None if onset is None else list(onset),
                  window=None if window is None else list(window), transient=transient,
                  alpha=alpha)
    factors = DEFAULT_FACTORS if factors is None else tuple(float(v) for v in factors)
    if not factors or min(factors) <= 0:
        raise ValueError(f"factors must be positive, got {list(factors)}")
    if not 0 < pd_target <= 1:
        raise ValueError(f"pd_target must be in (0, 1], got {pd_target}")
    study_horizon(st, t_final)  # refused before the thresholds run, not after
    thr_info: dict[str, Any] = {}
    if thr is None:
        if max_chunks is None:  # compile the detection runs' programs while the thresholds run
            fspecs, lo, hi, prep = faulty_setup(sc, st, t_final, fault_specs, prep)
            proto0 = class_protocol(prep, st, fspecs, lo, hi, np.ones(len(prep.channels)),
                                    faulty_only=True, noise_scale=noise_scale,
                                    factors=factors)
            precompile(prep, proto0, runs_per_point * len(proto0.classes) * len(factors),
                       seed=seed, chunk=st["chunk"], out=out, shard=shard)
        ts = study_thresholds(sc, thresholds_runs, st, seed=seed,
                              thresholds_seed=thresholds_seed, out=out,
                              t_final=threshold_t_final, prep=thr_prep,
                              max_chunks=max_chunks, progress=progress, shard=shard,
                              alpha=st["alpha"])
        if ts.get("interrupted"):
            return ts
        thr = ts["far_thresholds"]
        thr_info = {k: ts[k] for k in ("runs", "nan_runs", "t_final", "compile_s", "run_s",
                                       "alpha", "far", "thresholds")}
    fspecs, lo, hi, prep = faulty_setup(sc, st, t_final, fault_specs, prep, thr)
    proto = class_protocol(prep, st, fspecs, lo, hi,
                           np.array([float(thr[c]) for c in prep.channels]), faulty_only=True,
                           noise_scale=noise_scale, factors=factors)
    faulty = proto.classes
    n = runs_per_point * len(faulty) * len(factors)
    with durable.locked(out):  # released however the study ends
        ds, timing = run_study(prep, proto, n, seed=seed, chunk=st["chunk"], out=out,
                               max_chunks=max_chunks, progress=progress, shard=shard,
                               study="detection_vs_size")
        if ds is None:
            return {"interrupted": True, **timing}
        s = summarize_detection(ds, prep, proto, {c: float(thr[c]) for c in prep.channels},
                                pd_target=pd_target, detect=detect,
                                confidence=float(st["confidence"]))
        s.update({**protocol_meta(prep, proto, seed, ("runs_per_point", runs_per_point)),
                  "alpha": float(st["alpha"]), "threshold_study": thr_info,
                  "faults": faults_meta(prep, proto, faulty), **timing})
        s["compile_s"] = timing["compile_s"] + thr_info.get("compile_s", 0.0)
        return finish(s, ds, out, t0)
