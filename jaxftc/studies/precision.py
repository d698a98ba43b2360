"""The fault-free threshold study in float64 and float32 side by side."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxftc.studies.engine import result_dtypes
from jaxftc.studies.setup import (
    Prepared,
    _check_study,
    cast_prepared,
    float_dtype,
    noise_free,
    prepare,
    settings,
)
from jaxftc.studies.stats import _rel
from jaxftc.studies.thresholds import threshold_protocol, thresholds


def precision(sc: Mapping, runs: int, *, seed: int = 0, chunk: int | None = None,
              out: str | Path | None = None, t_final: float | None = None,
              transient: float | None = None, alpha: float | None = None, rtol: float = 1e-2,
              ks_level: float = 0.01, deterministic: bool = True, progress: bool = False,
              shard: bool = True, prep: Prepared | None = None) -> dict:
    """The same fault-free threshold study (same seeds) in float64 and in float32
    (:func:`cast_prepared`; the result dtypes of the float32 loop are checked, not assumed).

    The random draws take the dtype of ``sigma`` / ``q_w``, so the same seed gives *other*
    noise samples in float32 (32 random bits per normal instead of 64): per-run values differ
    by sampling noise, and the thresholds' difference mixes sampling and rounding. Hence per
    channel: both thresholds (max and FAR) and their relative difference, the median of the
    per-run maxima in both, a two-sample Kolmogorov-Smirnov p-value of the per-run maxima
    (a distribution shift), and with ``deterministic`` the rounding floor: max ``|r|`` after
    the transient of one noise-free run (:func:`noise_free`) in both dtypes, relative to the
    float64 threshold (``floor_diff = |floor32 - floor64|`` is a lower bound of the rounding
    error of ``max |r|``; ``floor32`` also holds the deterministic residual). NaN/diverged
    counts; compile and run times and the speed ratio
    ``run_s(float64) / run_s(float32)``.

    ``good_enough``: no more NaN runs in float32, every KS p-value >= ``ks_level`` and (with
    ``deterministic``) every float32 rounding floor <= ``rtol`` times the threshold.
    ``out``: the studies go to ``<out stem>.float64.nc`` and ``.float32.nc``.
    """
    t0 = time.perf_counter()
    _check_study(sc, out, t_final, runs=runs)  # before the scipy import: a refusal is quick
    from scipy.stats import ks_2samp
    settings(sc, chunk=chunk, transient=transient, alpha=alpha)
    prep64 = prep or prepare(sc, t_final=t_final)
    if float_dtype(prep64) != np.float64:
        raise ValueError(f"precision needs a float64 Prepared, got {float_dtype(prep64)}")
    prep32 = cast_prepared(prep64, jnp.float32)
    st = settings(sc, transient=transient)
    dtypes = result_dtypes(prep32, threshold_protocol(prep32, float(st["transient"])))
    if dtypes["final"] != ["float32"] or dtypes["max_abs"] != "float32":
        raise RuntimeError(f"the float32 closed loop does not run in float32: {dtypes}")
    res, floor = {}, {}
    for name, p in (("float64", prep64), ("float32", prep32)):
        o = None if out is None else Path(out).with_suffix(f".{name}.nc")
        s = thresholds(sc, runs, seed=seed, chunk=chunk, out=o, transient=transient,
                       alpha=alpha, progress=progress, shard=shard, prep=p)
        if s.get("interrupted"):
            return {"interrupted": True, "dtype": name}
        res[name] = s
        if deterministic:
            floor[name] = thresholds(sc, 1, seed=seed, chunk=1, transient=transient,
                                     alpha=alpha, shard=False, prep=noise_free(p))
    a, b = res["float32"], res["float64"]
    chans = {}
    for j, ch in enumerate(a["channels"]):
        x32 = np.asarray(a["dataset"]["max_abs"], dtype=float)[
            np.asarray(a["dataset"]["ok"]).astype(bool), j]
        x64 = np.asarray(b["dataset"]["max_abs"], dtype=float)[
            np.asarray(b["dataset"]["ok"]).astype(bool), j]
        med32 = float(np.median(x32)) if x32.size else math.nan
        med64 = float(np.median(x64)) if x64.size else math.nan
        c = {"float64": b["thresholds"][ch], "float32": a["thresholds"][ch],
             "rel_diff": _rel(a["thresholds"][ch], b["thresholds"][ch]),
             "far_float64": b["far_thresholds"][ch], "far_float32": a["far_thresholds"][ch],
             "far_rel_diff": _rel(a["far_thresholds"][ch], b["far_thresholds"][ch]),
             "median_float64": med64, "median_float32": med32,
             "median_rel_diff": _rel(med32, med64),
             "ks_pvalue": (float(ks_2samp(x32, x64).pvalue) if x32.size and x64.size
                           else math.nan)}
        if deterministic:
            f64 = floor["float64"]["thresholds"][ch]
            f32 = floor["float32"]["thresholds"][ch]
            thr = b["thresholds"][ch]
            c.update({"floor_float64": f64, "floor_float32": f32,
                      "floor_diff": abs(f32 - f64),
                      "floor_over_threshold": f32 / thr if thr > 0 else math.nan})
        chans[ch] = c
    worst = max((max(c["rel_diff"], c["far_rel_diff"]) for c in chans.values()),
                default=math.nan)
    ks_ok = all(c["ks_pvalue"] >= ks_level for c in chans.values())
    floor_ok = (not deterministic) or all(c["floor_over_threshold"] <= rtol
                                          for c in chans.values())
    s = {"scenario": b["scenario"], "runs": runs, "seed": seed, "dt": b["dt"],
         "t_final": b["t_final"], "transient": b["transient"], "alpha": b["alpha"],
         "channels": chans, "max_rel_diff": worst, "rtol": rtol, "ks_level": ks_level,
         "deterministic": deterministic,
         "nan_runs": {"float64": b["nan_runs"], "float32": a["nan_runs"]},
         "float32_dtypes": dtypes,
         "compile_s": {"float64": b["compile_s"], "float32": a["compile_s"]},
         "run_s": {"float64": b["run_s"], "float32": a["run_s"]},
         "speed_ratio": b["run_s"] / a["run_s"] if a["run_s"] > 0 else math.nan,
         "good_enough": bool(a["nan_runs"] <= b["nan_runs"] and ks_ok and floor_ok),
         "note": "same seeds, other noise samples: the float32 draws use 32 random bits"}
    if deterministic:
        s["floor_nan_runs"] = {k: v["nan_runs"] for k, v in floor.items()}
    if out is not None:
        s["out"] = [b.get("out"), a.get("out")]
    s["datasets"] = {"float64": b["dataset"], "float32": a["dataset"]}
    s["wall_s"] = time.perf_counter() - t0
    return s
