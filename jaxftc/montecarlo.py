"""Monte Carlo studies as one jitted batch per chunk [thesis 3.5, Tables 3.1, 3.2, 4.1; reference §6].

Two studies share one compiled program (``jit(vmap(scan))`` of :func:`jaxftc.simulate.simulate`
with running reductions only, never trajectories):

- **thresholds** (:func:`thresholds`): fault-free realisations of a noisy scenario; per run and
  residual channel the largest ``|r|`` over ``[transient, t_final)``; the threshold of a channel is
  the largest value over the runs (the thesis' rule) and, beyond the thesis, the threshold for a
  target per-run false-alarm probability ``alpha``: the ``ceil((1 - alpha) n)``-th order statistic
  of the per-run maxima, with an exact Clopper-Pearson bound on the false-alarm probability there.
- **confusion** (:func:`confusion`): one fault per run, classes ``fa1..fam``, ``fs`` (or
  ``fs1..fsp`` when ``Ds`` has several columns) and ``none``; onset uniform in ``onset_range``
  (drawn from the realisation's key), noise and current scaled (10 % larger by default); the
  decision is the channel with the largest ratio of mean ``|r_j|`` over ``[onset + 5, onset +
  15)`` to its threshold, ``none`` if all ratios are below 1 (reference §6).

Residual channels: ``fa1..fam`` are the filtered actuator-fault estimates ``rfa``; with one
``Ds`` column the sensor channels are the filtered estimate ``rfs`` seen on every output row
where ``Ds`` is non-zero (``fs1`` = position sensor 2 and ``fs2`` = velocity sensor 5 for the
thesis' ``Ds = [0 -1 0 0 1 0]'``: ``|Ds[1] rfs|``, ``|Ds[4] rfs|``); with several columns the
channels are the components of ``rfs``.

Randomness: realisation ``i`` uses ``fold_in(key(seed), i)`` (noise and current streams inside
:mod:`jaxftc.disturbances`, the fault onset from ``fold_in(., ONSET_STREAM)``) and its class is
``classes[i % len(classes)]``, so a realisation does not depend on the batch, the chunk or the
number of runs.

Durability: realisations run in chunks of ``chunk``; with ``out`` given each finished chunk is
written at once (atomically: temp file + rename) to ``<out>.chunks/chunk_NNNNNN.nc`` with a
fingerprint of everything that determines it; a re-run with the same arguments loads the
finished chunks and computes only the missing ones, so it ends with exactly the same result.
The combined per-realisation :class:`xarray.Dataset` is written to ``out`` (NetCDF, h5netcdf).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxftc import __version__
from jaxftc.faults import Faults, build_faults
from jaxftc.simulate import Reductions, SimSpec

#: fold_in index of the fault-onset draw (noise and current use 0 and 1)
ONSET_STREAM = 7
#: default fault per class (reference §6): steps fa1 = 1, fa2 = 2, fa3 = 0.01; fs a 10 s ramp to 3
DEFAULT_FAULTS = {
    "fa1": {"kind": "step", "target": "actuator", "channel": 0, "magnitude": 1.0},
    "fa2": {"kind": "step", "target": "actuator", "channel": 1, "magnitude": 2.0},
    "fa3": {"kind": "step", "target": "actuator", "channel": 2, "magnitude": 0.01},
    "fs": {"kind": "ramp_hold", "target": "sensor", "channel": 0, "magnitude": 3.0,
           "duration": 10.0},
}
#: reduction windows of every study, the dataset's ``window`` coordinate: the protocol's
#: window (decision window, or ``[transient, t_final)`` for thresholds) and the BEFORE_S
#: seconds before the onset (for thresholds: the transient itself)
WINDOWS = ("decision", "before")
BEFORE_S = 10.0
#: part of the chunk fingerprint; bump when the per-chunk dataset layout changes (a re-run
#: over chunk files of another format then stops with the fingerprint message)
CHUNK_FORMAT = 2
#: thesis Table 3.1 (scheme 1, 40 runs) and Table 4.1 (scheme 2, 30 runs)
THESIS_THRESHOLDS = {
    "ftc1": {"fa1": 0.4, "fa2": 0.45, "fa3": 0.0004, "fs1": 0.25, "fs2": 0.26},
    "ftc2": {"fa1": 0.17, "fa2": 0.35, "fa3": 0.0004, "fs1": 0.12, "fs2": 0.13},
}
#: thesis Table 3.2: rows injected fa1, fa2, fa3, fs1, fs2; columns isolated (same order)
THESIS_CONFUSION = {
    "rows": ["fa1", "fa2", "fa3", "fs1", "fs2"],
    "matrix": [[34, 1, 3, 0, 2], [1, 32, 1, 3, 3], [0, 0, 38, 1, 1], [0, 1, 1, 34, 4],
               [0, 0, 1, 2, 37]],
    "accuracy": 0.875,
}
#: defaults of the [montecarlo] scenario table (all configurable there or by keyword)
DEFAULTS = {
    "transient": 10.0,        # s, thresholds: max |r| over [transient, t_final)
    "alpha": 0.01,            # target per-run false-alarm probability
    "confidence": 0.95,       # of the Clopper-Pearson bounds
    "chunk": None,            # realisations per compiled call (None: CHUNK_PER_DEVICE per device)
    "onset": [20.0, 40.0],    # s, fault onset range (uniform)
    "horizon": 20.0,          # s after the latest onset: t_final = onset[1] + horizon
    "window": [5.0, 15.0],    # s after onset, decision window
    "noise_scale": 1.1,       # confusion: sigma, dc0 and random-walk std scaled by this
    "threshold_kind": "max",  # confusion: "max" (thesis) or "far" (alpha quantile)
}


# -- statistics -----------------------------------------------------------------------------


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact two-sided Clopper-Pearson interval for a binomial proportion ``k / n``."""
    from scipy.stats import beta

    if n <= 0:
        return (math.nan, math.nan)
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k = {k}, n = {n}")
    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def clopper_pearson_upper(k: int, n: int, confidence: float = 0.95) -> float:
    """Exact one-sided upper Clopper-Pearson bound on a proportion with ``k`` of ``n``.

    At the threshold ``x_(r)`` (the ``r``-th smallest of ``n`` per-run maxima, ``k = n - r``
    runs above it) this equals the distribution-free bound on the true false-alarm
    probability ``1 - F(x_(r)) ~ Beta(n - r + 1, r)``, so it holds although the threshold is
    chosen from the same runs.
    """
    from scipy.stats import beta

    if n <= 0:
        return math.nan
    return 1.0 if k >= n else float(beta.ppf(confidence, k + 1, n - k))


def far_threshold(maxima: np.ndarray, alpha: float, confidence: float = 0.95) -> dict:
    """Threshold for a per-run false-alarm probability ``alpha`` from per-run maxima (n,).

    Returns ``{"threshold", "rank", "exceed", "rate", "upper", "ci"}``: the ``rank``-th order
    statistic with ``rank = ceil((1 - alpha) n)``, the runs above it, their fraction, the
    one-sided upper and the two-sided Clopper-Pearson bounds on the false-alarm probability.
    """
    x = np.sort(np.asarray(maxima, dtype=float))
    n = x.size
    if n == 0:
        return {"threshold": math.nan, "rank": 0, "exceed": 0, "rate": math.nan,
                "upper": math.nan, "ci": [math.nan, math.nan]}
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    r = min(max(int(math.ceil(round((1.0 - alpha) * n, 9))), 1), n)
    thr = float(x[r - 1])
    k = int(np.sum(x > thr))
    return {"threshold": thr, "rank": r, "exceed": k, "rate": k / n,
            "upper": clopper_pearson_upper(k, n, confidence),
            "ci": list(clopper_pearson(k, n, confidence))}


def _quantile(v: np.ndarray, q: float) -> float:
    v = np.asarray(v, dtype=float)
    if v.size == 0:
        return math.nan
    return float(np.quantile(v, q, method="inverted_cdf"))


# -- the prepared study ---------------------------------------------------------------------


def settings(sc: Mapping, **overrides) -> dict:
    """Monte Carlo settings: :data:`DEFAULTS` < the scenario's [montecarlo] table < keywords
    that are not None."""
    out = copy.deepcopy(DEFAULTS)
    mc = sc.get("montecarlo") or {}
    for k, v in mc.items():
        if k not in DEFAULTS and k != "faults":
            raise ValueError(f"unknown key {k!r} in [montecarlo]; valid keys: "
                             f"{sorted([*DEFAULTS, 'faults'])}")
        out[k] = copy.deepcopy(v)
    out.update({k: v for k, v in overrides.items() if v is not None})
    if out["threshold_kind"] not in ("max", "far"):
        raise ValueError(f"threshold_kind must be 'max' or 'far', got {out['threshold_kind']!r}")
    _check_settings(out)
    return out


def _check_settings(st: Mapping) -> None:
    """Value checks of the Monte Carlo settings (from [montecarlo] or keywords), before any
    build or compile; messages name the key."""
    from jaxftc import inputs

    inputs.real(st["transient"], "montecarlo.transient (--transient)", lo=0.0)
    inputs.probability(st["alpha"], "montecarlo.alpha (--alpha)", allow_none=False)
    inputs.probability(st["confidence"], "montecarlo.confidence", allow_none=False)
    if st["chunk"] is not None:
        inputs.count(st["chunk"], "montecarlo.chunk (--chunk)")
    inputs.positive(st["horizon"], "montecarlo.horizon", allow_none=False)
    inputs.real(st["noise_scale"], "montecarlo.noise_scale (--noise-scale)", lo=0.0)
    for k in ("onset", "window"):
        v = st[k]
        if not isinstance(v, list | tuple) or len(v) != 2:
            raise ValueError(f"montecarlo.{k} must be a pair [a, b] of seconds, got {v!r}")
        for x in v:
            inputs.real(x, f"montecarlo.{k}", lo=0.0)
        if v[0] > v[1]:
            raise ValueError(f"montecarlo.{k} = {list(v)} must satisfy a <= b")
    if st["window"][0] >= st["window"][1]:
        raise ValueError(f"montecarlo.window = {list(st['window'])} must satisfy a < b")


def _check_study(sc: Any, out: Any, t_final: Any, **counts: Any) -> None:
    """The arguments every study takes, checked before anything is built."""
    from jaxftc import inputs

    inputs.scenario(sc)
    for k, v in counts.items():
        if v is not None:
            inputs.count(v, k)
    inputs.positive(t_final, "t_final")
    inputs.writable(out, "out")


@dataclasses.dataclass(frozen=True)
class Prepared:
    """A fault-free scenario built for the Monte Carlo studies.

    Attributes:
        scenario: the scenario dict (faults removed). built: :class:`jaxftc.scenarios.Built`.
        channels: residual channel names (e.g. fa1 fa2 fa3 fs1 fs2).
        elem: (c,) index of each channel in the concatenated (rfa, rfs) reduce vector.
        scale: (c,) factor from that element to the channel (|Ds[row]| for sensor rows).
        classes: fault classes (``fa1..``, ``fs``/``fs1..``, ``none``).
        class_channels: {class: indices of its channels}.
    """

    scenario: dict
    built: Any
    channels: tuple[str, ...]
    elem: np.ndarray
    scale: np.ndarray
    classes: tuple[str, ...]
    class_channels: dict

    @property
    def spec(self) -> SimSpec:
        return self.built.spec

    @property
    def controller(self) -> str:
        return self.spec.loop.controller


def prepare(sc: Mapping, *, t_final: float | None = None) -> Prepared:
    """Build ``sc`` without its faults, reducing ``rfa``/``rfs`` and watching one exceed
    element per residual channel (no trajectories)."""
    from jaxftc import scenarios

    sc = copy.deepcopy(dict(sc))
    sc["faults"] = []
    probe = scenarios.build(sc, decimate=0, t_final=t_final)
    m = probe.m
    Ds = np.asarray(probe.params.design.Ds)
    n, p = Ds.shape
    chans = [f"fa{i + 1}" for i in range(m)]
    elem = list(range(m))
    scale = [1.0] * m
    cls_ch: dict[str, list[int]] = {f"fa{i + 1}": [i] for i in range(m)}
    if p == 1:
        rows = [r for r in range(n) if Ds[r, 0] != 0]
        for j, r in enumerate(rows):
            chans.append(f"fs{j + 1}")
            elem.append(m)
            scale.append(abs(float(Ds[r, 0])))
        cls_ch["fs"] = list(range(m, m + len(rows)))
        exceed = ("rfa",) + ("rfs",) * len(rows)
    else:
        for j in range(p):
            chans.append(f"fs{j + 1}")
            elem.append(m + j)
            scale.append(1.0)
            cls_ch[f"fs{j + 1}"] = [m + j]
        exceed = ("rfa", "rfs")
    built = scenarios.build(sc, decimate=0, t_final=t_final, reduce=("rfa", "rfs"),
                            exceed=exceed)
    classes = (*cls_ch, "none")
    return Prepared(sc, built, tuple(chans), np.asarray(elem), np.asarray(scale, dtype=float),
                    classes, {k: tuple(v) for k, v in cls_ch.items()})


def class_faults(prep: Prepared, fault_specs: Mapping[str, Mapping] | None = None) -> Faults:
    """Templates (one fault per class, ``K = len(classes)``, onset 0) for the classes of
    ``prep``; ``fault_specs`` overrides entries of :data:`DEFAULTS` per class (e.g.
    ``{"fa1": {"magnitude": 50}}``). The ``none`` class is a zero step."""
    fault_specs = fault_specs or {}
    unknown = set(fault_specs) - set(prep.classes)
    if unknown:
        raise ValueError(f"unknown fault class(es) {sorted(unknown)}; classes: "
                         f"{list(prep.classes)}")
    specs = []
    for c in prep.classes:
        if c == "none":
            base = {"kind": "step", "target": "actuator", "channel": 0, "magnitude": 0.0}
        elif c in DEFAULT_FAULTS:
            base = dict(DEFAULT_FAULTS[c])
        elif c.startswith("fa"):
            base = {"kind": "step", "target": "actuator", "channel": int(c[2:]) - 1,
                    "magnitude": 1.0}
        else:
            base = {"kind": "ramp_hold", "target": "sensor", "channel": int(c[2:]) - 1,
                    "magnitude": 3.0, "duration": 10.0}
        base.update(dict(fault_specs.get(c, {})))
        base["onset"] = 0.0
        specs.append(base)
    return build_faults(specs, m=prep.built.m, Ds=np.asarray(prep.built.params.design.Ds))


def scaled_params(params, noise_scale: float):
    """Noise standard deviation, initial current and random-walk std scaled by ``noise_scale``
    (``q_w`` by its square); the observers' nominal current ``dc_nom`` is kept."""
    if noise_scale == 1.0:
        return params
    s = float(noise_scale)
    cur = dataclasses.replace(params.current, dc0=params.current.dc0 * s,
                              q_w=params.current.q_w * s * s)
    return dataclasses.replace(params, noise=dataclasses.replace(params.noise,
                                                                 sigma=params.noise.sigma * s),
                               current=cur)


@dataclasses.dataclass(frozen=True)
class Protocol:
    """How realisation ``i`` is set up (all data: changing it never recompiles).

    Attributes:
        classes: class of realisation i is ``classes[i % len(classes)]``.
        templates: :class:`Faults` with one row per entry of ``Prepared.classes``.
        onset: (lo, hi) s, uniform onset range. window: (a, b) s, reduce window
            ``[onset + a, onset + b)``. levels: (c,) exceed level per channel (inf: none).
        noise_scale: see :func:`scaled_params`.
        factors: None (every fault at its template's magnitude), or a grid of magnitude
            factors: realisation i's fault magnitude is its template's times
            ``factors[(i // len(classes)) % len(factors)]`` (:func:`realisation_factors`), so
            every ``len(classes) * len(factors)`` consecutive realisations hold each (class,
            factor) pair once (:func:`detection_vs_size`).
    """

    classes: tuple[str, ...]
    templates: Faults
    onset: tuple[float, float]
    window: tuple[float, float]
    levels: np.ndarray
    noise_scale: float = 1.0
    factors: tuple[float, ...] | None = None


def realisation_factors(proto: Protocol, indices: np.ndarray) -> np.ndarray:
    """(B,) magnitude factor of the realisations ``indices`` (ones when ``proto.factors`` is
    None): ``factors[(i // len(classes)) % len(factors)]``, from the index alone like the
    class."""
    idx = np.asarray(indices)
    if proto.factors is None:
        return np.ones(idx.shape[0])
    fac = np.asarray(proto.factors, dtype=float)
    return fac[(idx // len(proto.classes)) % fac.size]


def float_dtype(prep: Prepared):
    """The floating dtype the prepared closed loop runs in (that of ``params.x0``)."""
    return prep.built.params.x0.dtype


def _cast_floating(tree, dtype):
    """``tree`` with its floating leaves cast to ``dtype`` (other leaves unchanged)."""
    def f(x):
        if hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating) and x.dtype != dtype:
            return jnp.asarray(x, dtype)
        return x

    return jax.tree_util.tree_map(f, tree)


def realisation_inputs(prep: Prepared, proto: Protocol, base_key: jax.Array,
                       indices: np.ndarray):
    """Keys (B,), batched faults (K = 1), batched reductions and the drawn onsets/class codes
    of the realisations ``indices``."""
    idx = np.asarray(indices)
    keys = jax.vmap(lambda i: jax.random.fold_in(base_key, i))(jnp.asarray(idx))
    lo, hi = (float(v) for v in proto.onset)
    onset = jax.vmap(lambda k: jax.random.uniform(jax.random.fold_in(k, ONSET_STREAM), (),
                                                  minval=lo, maxval=hi))(keys)
    names = [proto.classes[i % len(proto.classes)] for i in idx]
    code = np.array([prep.classes.index(c) for c in names], dtype=np.int32)
    f = jax.tree_util.tree_map(lambda a: a[code][:, None], proto.templates)
    f = dataclasses.replace(f, onset=onset[:, None])
    if proto.factors is not None:
        fac = jnp.asarray(realisation_factors(proto, idx))
        f = dataclasses.replace(f, magnitude=f.magnitude * fac[:, None])
    a, b = (float(v) for v in proto.window)
    # window 0: the protocol's (decision) window; 1: the BEFORE_S seconds before the onset
    wins = jnp.stack([jnp.stack([onset + a, onset + b], axis=-1),
                      jnp.stack([jnp.maximum(onset - BEFORE_S, 0.0), onset], axis=-1)],
                     axis=1)
    lv = jnp.asarray(np.asarray(proto.levels, dtype=float) / prep.scale)
    B = idx.shape[0]
    red = Reductions(wins, jnp.broadcast_to(lv[None, :], (B, lv.shape[0])),
                     jnp.broadcast_to(onset[:, None], (B, lv.shape[0])))
    # a closed loop cast to another precision (cast_prepared) gets its inputs in it too
    # (a no-op in float64: the drawn values are those of the float64 draw, rounded)
    dtype = float_dtype(prep)
    f, red, onset = _cast_floating((f, red, onset), dtype)
    return keys, f, red, np.asarray(onset), code


#: default realisations per compiled call and device: each device gets an efficient batch
#: (10^3-10^4 measured; beyond ~5e4 per device memory traffic slows it down)
CHUNK_PER_DEVICE = 1000


def default_chunk(shard: bool = True) -> int:
    """Default realisations per chunk: :data:`CHUNK_PER_DEVICE` per device."""
    return CHUNK_PER_DEVICE * (jax.device_count() if shard else 1)


def run_chunk(prep: Prepared, proto: Protocol, base_key: jax.Array, indices: np.ndarray, *,
              shard: bool = True, progress: bool = False) -> tuple[dict, float]:
    """Run realisations ``indices`` as one compiled batch (:func:`jaxftc.runner.run_batch`:
    sharded over ``jax.devices()`` when there are several; ``progress``: a bar over the
    horizon). Returns ``({name: array (B, ...)}, compile_s)`` with per-channel
    ``max_abs``, ``mean_abs`` (over the window), ``first_exceed`` (s), ``count``, ``ok``,
    ``onset``, ``code`` (class index)."""
    from jaxftc.runner import run_batch

    params = scaled_params(prep.built.params, proto.noise_scale)
    keys, f, red, onset, code = realisation_inputs(prep, proto, base_key, indices)
    params_b = dataclasses.replace(params, faults=f)
    pa = jax.tree_util.tree_map(lambda _: None, params)
    pa = dataclasses.replace(pa, faults=0)
    res, timing = run_batch(params_b, keys, prep.spec, red, params_axes=pa, red_axes=0,
                            chunks=20 if progress else 1, progress=progress, shard=shard)
    compile_s = timing["compile_s"]
    wmx = np.asarray(res.max_abs)[:, :, prep.elem] * prep.scale[None, None, :]
    wsa = np.asarray(res.sumabs)[:, :, prep.elem] * prep.scale[None, None, :]
    wcnt = np.asarray(res.count)
    wmean = wsa / np.maximum(wcnt, 1)[:, :, None]
    cnt = wcnt[:, 0]
    wins = np.asarray(red.windows)
    out = {
        "max_abs": wmx[:, 0, :],
        "mean_abs": wmean[:, 0, :],
        "window_max_abs": wmx,
        "window_mean_abs": wmean,
        "window_start": wins[:, :, 0],
        "window_end": wins[:, :, 1],
        "first_exceed": np.asarray(res.first_exceed),
        "count": cnt,
        "ok": np.asarray(res.ok),
        "onset": onset,
        "code": code,
    }
    return out, compile_s


# -- chunked, resumable driver --------------------------------------------------------------


def _fingerprint(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def _chunk_dataset(prep: Prepared, proto: Protocol, data: dict, indices: np.ndarray, seed: int,
                   attrs: dict):
    import xarray as xr

    mags = np.asarray(proto.templates.magnitude)[data["code"]]
    extra = {}
    if proto.factors is not None:
        fac = realisation_factors(proto, indices)
        mags = mags * fac
        extra["factor"] = ("realisation", fac)
    cls = np.array([prep.classes[c] for c in data["code"]], dtype=object).astype(str)
    ds = xr.Dataset(
        {
            "max_abs": (("realisation", "channel"), data["max_abs"]),
            "mean_abs": (("realisation", "channel"), data["mean_abs"]),
            "first_exceed": (("realisation", "channel"), data["first_exceed"]),
            "window_max_abs": (("realisation", "window", "channel"), data["window_max_abs"]),
            "window_mean_abs": (("realisation", "window", "channel"),
                                data["window_mean_abs"]),
            "count": ("realisation", data["count"]),
            "ok": ("realisation", data["ok"].astype(np.int8)),
        },
        coords={
            "realisation": np.asarray(indices, dtype=np.int64),
            "channel": list(prep.channels),
            "window": list(WINDOWS),
            "window_start": (("realisation", "window"), data["window_start"]),
            "window_end": (("realisation", "window"), data["window_end"]),
            "class": ("realisation", cls),
            "onset": ("realisation", data["onset"]),
            "magnitude": ("realisation", mags),
            "seed": ("realisation", np.full(len(indices), seed, dtype=np.int64)),
            **extra,
        },
        attrs=attrs,
    )
    return ds


#: (long_name, units) of the study datasets' variables and coordinates (``{res}``: the
#: residual channels' units, :func:`channel_units`)
STUDY_ATTRS: dict[str, tuple[str, str]] = {
    "max_abs": ("largest |r| of the residual channel over the reduce window", "{res}"),
    "mean_abs": ("mean |r| of the residual channel over the reduce window", "{res}"),
    "first_exceed": ("first time |r| passes the exceed level (inf: never)", "s"),
    "window_max_abs": ("largest |r| over each window (decision, before)", "{res}"),
    "window_mean_abs": ("mean |r| over each window (decision, before)", "{res}"),
    "count": ("samples in the reduce window", "1"),
    "ok": ("realisation finished without NaN or divergence (1) or not (0)", "1"),
    "decided": ("isolation decision (class of the largest mean |r_j| / T_j)", "1"),
    "threshold": ("threshold per residual channel used or set by the study", "{res}"),
    "far_threshold": ("false-alarm-rate threshold (alpha quantile of the per-run maxima)",
                      "{res}"),
    "realisation": ("realisation index i (key fold_in(key(seed), i))", "1"),
    "channel": ("residual channel", "1"),
    "window": ("reduce window: decision [onset + a, onset + b) or before the onset", "1"),
    "window_start": ("start of the window", "s"),
    "window_end": ("end of the window", "s"),
    "class": ("fault class of the realisation", "1"),
    "onset": ("fault onset", "s"),
    "magnitude": ("fault magnitude (N or N m for fa classes, sensor unit for fs)", "mixed"),
    "seed": ("random seed of the study", "1"),
    "factor": ("fault-size factor of the realisation (times the class' nominal size)", "1"),
}


def describe_study(ds, prep: Prepared):
    """``long_name`` and ``units`` on every variable and coordinate of a study dataset."""
    from jaxftc import io

    try:
        units = channel_units(prep)
        res = ", ".join(u or "1" for u in units) if len(set(units)) > 1 else (units[0] or "1")
    except (AttributeError, IndexError, TypeError):
        res = "N, N m or sensor unit (per channel)"
    ds.attrs.setdefault("Conventions", "CF-1.8")
    return io.describe(ds, STUDY_ATTRS, {"res": res})


def _mismatch(old, attrs: Mapping, seed: int) -> str:
    """Which argument differs between a stored chunk and this run (for the resume refusal)."""
    diffs = []
    a = old.attrs
    if a.get("study") != attrs["study"]:
        diffs.append(f"the study ({a.get('study')} vs {attrs['study']})")
    if "chunk" in a and int(a["chunk"]) != int(attrs["chunk"]):
        diffs.append(f"--chunk (realisations per chunk: {a['chunk']} vs {attrs['chunk']})")
    if "seed" in old.coords and int(np.asarray(old["seed"])[0]) != int(seed):
        diffs.append(f"--seed ({int(np.asarray(old['seed'])[0])} vs {seed})")
    for k, flag in (("t_final", "--t-final / sim.t_final"), ("dt", "sim.dt")):
        if k in a and float(a[k]) != float(attrs[k]):
            diffs.append(f"{flag} ({float(a[k]):g} vs {float(attrs[k]):g} s)")
    if "scenario_toml" in a and a["scenario_toml"] != attrs["scenario_toml"]:
        import difflib

        lines = [ln for ln in difflib.unified_diff(a["scenario_toml"].splitlines(),
                                                   attrs["scenario_toml"].splitlines(),
                                                   lineterm="", n=0)
                 if ln[:1] in "+-" and not ln.startswith(("+++", "---"))]
        diffs.append("the scenario (--set/--overlay/file: " + "; ".join(lines[:6]) + ")")
    return ", ".join(diffs) or ("the study's settings (onset, window, noise scale, fault sizes "
                                "or thresholds)")


def _write_atomic(ds, path: Path) -> None:
    """Write ``ds`` to ``path`` via a temporary file and a rename (multi-host: process 0)."""
    if jax.process_index() != 0:
        return
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    ds.to_netcdf(tmp, engine="h5netcdf")
    os.replace(tmp, path)


def _read(path: Path):
    import xarray as xr

    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()


def _existing_chunk(out: str | Path | None) -> int | None:
    """The chunk size recorded in the first finished chunk of ``<out>.chunks/`` (None: none)."""
    if out is None:
        return None
    first = Path(str(out) + ".chunks") / "chunk_000000.nc"
    if not first.is_file():
        return None
    try:
        return int(_read(first).attrs["chunk"])
    except (KeyError, ValueError, OSError):
        return None


def run_study(prep: Prepared, proto: Protocol, n: int, *, seed: int = 0, chunk: int | None = None,
              out: str | Path | None = None, max_chunks: int | None = None,
              progress: bool = False, shard: bool = True, study: str = "study"):
    """Run realisations ``0 .. n-1`` in chunks and return ``(xarray.Dataset, timing)``.

    Chunk ``k`` holds realisations ``[k C, (k + 1) C)`` with ``C = min(chunk, n)`` (the last
    one padded with the following indices and trimmed, so every chunk has the same shape and
    one compile serves all). With ``out``, finished chunks go to ``<out>.chunks/`` and are
    reused by a re-run whose fingerprint (scenario, protocol, seed, C) matches. ``chunk``
    None: the chunk size of the finished chunks already in ``<out>.chunks/`` (so a study
    started with another default resumes), else :func:`default_chunk`. ``max_chunks``
    stops after that many newly computed chunks (returns ``None`` for the dataset then): a
    stand-in for an interruption. ``timing = {"compile_s", "run_s", "chunks_done",
    "chunks_loaded"}``.
    """
    import xarray as xr

    from jaxftc import scenarios

    if n < 1:
        raise ValueError(f"need at least one realisation, got {n}")
    if chunk is None:
        chunk = _existing_chunk(out) or default_chunk(shard)
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    C = min(int(chunk), int(n))
    ndev = len(jax.devices()) if shard else 1
    if ndev > 1 and C % ndev:
        C += ndev - C % ndev
    n_chunks = -(-n // C)
    base_key = jax.random.key(seed)
    toml = scenarios.to_toml(prep.scenario)
    fp = _fingerprint({"study": study, "format": CHUNK_FORMAT, "scenario": toml, "seed": seed,
                       "C": C,
                       "classes": proto.classes, "onset": proto.onset, "window": proto.window,
                       "levels": np.asarray(proto.levels).tolist(),
                       "noise_scale": proto.noise_scale, "spec": repr(prep.spec),
                       "templates": [np.asarray(x).tolist() for x in
                                     jax.tree_util.tree_leaves(proto.templates)],
                       # keys only where they differ from the defaults
                       **({} if proto.factors is None else
                          {"factors": [float(v) for v in proto.factors]}),
                       **({} if float_dtype(prep) == np.float64 else
                          {"dtype": str(float_dtype(prep))})})
    attrs = {"study": study, "scenario_toml": toml, "jaxftc_version": __version__,
             "fingerprint": fp, "chunk": C, "dt": prep.spec.dt, "t_final": prep.spec.t_final}
    folder = None
    if out is not None:
        folder = Path(str(out) + ".chunks")
        folder.mkdir(parents=True, exist_ok=True)
    parts, compile_s, t0 = [], 0.0, time.perf_counter()
    done = loaded = 0
    bar = None
    if progress and n_chunks > 1:  # one chunk: run_chunk's bar over the horizon
        from tqdm import tqdm

        bar = tqdm(total=n_chunks, unit="chunk", desc=f"{study} {n} x {prep.spec.t_final:g} s",
                   file=sys.stderr)
    for k in range(n_chunks):
        path = folder / f"chunk_{k:06d}.nc" if folder is not None else None
        if path is not None and path.is_file():
            ds = _read(path)
            if ds.attrs.get("fingerprint") != fp:
                raise ValueError(f"{path} was made with other arguments (fingerprint "
                                 f"mismatch: {_mismatch(ds, attrs, seed)} differs); run with "
                                 f"the same arguments to resume, or delete {folder} or choose "
                                 "another --out to start afresh")
            parts.append(ds)
            loaded += 1
        else:
            if max_chunks is not None and done >= max_chunks:
                if bar is not None:
                    bar.close()
                return None, {"compile_s": compile_s, "run_s": time.perf_counter() - t0,
                              "chunks_done": done, "chunks_loaded": loaded}
            idx = np.arange(k * C, (k + 1) * C)
            data, cs = run_chunk(prep, proto, base_key, idx, shard=shard,
                                 progress=progress and n_chunks == 1)
            compile_s += cs
            ds = describe_study(_chunk_dataset(prep, proto, data, idx, seed, attrs), prep)
            if path is not None:
                _write_atomic(ds, path)
            parts.append(ds)
            done += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix(realisations=min((k + 1) * C, n))
    if bar is not None:
        bar.close()
    # class names as objects while concatenating: a chunk read back from disk and a new one
    # may hold strings of other widths ("fa1" vs "none"), and a fixed width would truncate
    parts = [p.assign_coords({"class": ("realisation", np.asarray(p["class"].values,
                                                                  dtype=object))})
             for p in parts]
    ds = xr.concat(parts, dim="realisation").isel(realisation=slice(0, n))
    ds = ds.assign_coords({"class": ("realisation", np.asarray(ds["class"].values)
                                     .astype(str))})
    ds.attrs = dict(attrs)
    describe_study(ds, prep)
    timing = {"compile_s": compile_s, "run_s": time.perf_counter() - t0 - compile_s,
              "chunks_done": done, "chunks_loaded": loaded}
    return ds, timing


# -- the studies ----------------------------------------------------------------------------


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


def thresholds(sc: Mapping, runs: int, *, seed: int = 0, chunk: int | None = None,
               out: str | Path | None = None, t_final: float | None = None,
               transient: float | None = None, alpha: float | None = None,
               max_chunks: int | None = None, progress: bool = False, shard: bool = True,
               prep: Prepared | None = None) -> dict:
    """Threshold study (reference §6, Tables 3.1/4.1) of scenario ``sc`` (its faults removed).

    Returns a dict with ``runs, dt, t_final, thresholds {channel: value}, far_thresholds,
    far {channel: {threshold, rank, exceed, rate, upper, ci}}, nan_runs, compile_s, run_s,
    wall_s, thesis`` and ``dataset`` (the per-realisation :class:`xarray.Dataset`), or
    ``{"interrupted": True, ...}`` when ``max_chunks`` stopped it.
    """
    t0 = time.perf_counter()
    _check_study(sc, out, t_final, runs=runs)
    st = settings(sc, chunk=chunk, transient=transient, alpha=alpha)
    if prep is None:
        from jaxftc.scenarios.loader import section

        tf = float(section(sc, "sim")["t_final"] if t_final is None else t_final)
        if not float(st["transient"]) < tf:
            raise ValueError(f"transient {st['transient']} s must lie in [0, t_final = {tf:g} "
                             "s): lower --transient (montecarlo.transient) or raise the horizon")
    prep = prep or prepare(sc, t_final=t_final)
    proto = threshold_protocol(prep, float(st["transient"]))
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
              "thesis": THESIS_THRESHOLDS.get(prep.controller), **timing})
    s["wall_s"] = time.perf_counter() - t0
    # the thresholds as variables too (not only inside summary_json)
    ds["threshold"] = ("channel", np.array([s["thresholds"][c] for c in prep.channels], float))
    ds["far_threshold"] = ("channel", np.array([s["far_thresholds"][c] for c in prep.channels],
                                               float))
    describe_study(ds, prep)
    ds.attrs["summary_json"] = json.dumps(_jsonable(s))
    if out is not None:
        _write_atomic(ds, Path(out))
        s["out"] = str(out)
    s["dataset"] = ds
    return s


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
    fspecs = dict(st.get("faults", {}) or {})
    fspecs.update(fault_specs or {})
    thr_info: dict[str, Any] = {}
    if thr is None:
        ts = thresholds(sc, thresholds_runs,
                        seed=seed + 1000003 if thresholds_seed is None else thresholds_seed,
                        chunk=st["chunk"], out=None if out is None else
                        Path(str(out) + ".thresholds.nc"), t_final=threshold_t_final,
                        transient=st["transient"], progress=progress, shard=shard,
                        prep=thr_prep, max_chunks=max_chunks)
        if ts.get("interrupted"):
            return {"interrupted": True, **{k: v for k, v in ts.items() if k != "interrupted"}}
        thr = ts["thresholds"] if st["threshold_kind"] == "max" else ts["far_thresholds"]
        thr_info = {k: ts[k] for k in ("runs", "nan_runs", "t_final", "compile_s", "run_s",
                                       "far_thresholds", "far", "chunks_done",
                                       "chunks_loaded")}
    lo, hi = (float(v) for v in st["onset"])
    if not 0 <= lo <= hi:
        raise ValueError(f"onset range must satisfy 0 <= lo <= hi, got {st['onset']}")
    tf = hi + float(st["horizon"]) if t_final is None else float(t_final)
    prep = prep or prepare(sc, t_final=tf)
    missing = set(prep.channels) - set(thr)
    if missing:
        raise ValueError(f"thresholds missing for channel(s) {sorted(missing)}")
    levels = np.array([float(thr[c]) for c in prep.channels])
    proto = Protocol(classes=prep.classes, templates=class_faults(prep, fspecs),
                     onset=(lo, hi), window=tuple(float(v) for v in st["window"]),
                     levels=levels, noise_scale=float(st["noise_scale"]))
    n = runs_per_class * len(prep.classes)
    ds, timing = run_study(prep, proto, n, seed=seed, chunk=st["chunk"], out=out,
                           max_chunks=max_chunks, progress=progress, shard=shard,
                           study="confusion")
    if ds is None:
        return {"interrupted": True, **timing}
    s = summarize_confusion(ds, prep, {c: float(thr[c]) for c in prep.channels},
                            float(st["confidence"]))
    ds["decided"] = ("realisation", s.pop("decided"))
    ds["threshold"] = ("channel", levels)
    describe_study(ds, prep)
    s.update({"scenario": prep.scenario.get("name", ""), "seed": seed,
              "runs_per_class": runs_per_class, "dt": prep.spec.dt,
              "t_final": prep.spec.t_final, "onset_range": [lo, hi],
              "window": list(proto.window), "noise_scale": proto.noise_scale,
              "threshold_kind": st["threshold_kind"], "threshold_study": thr_info,
              "faults": {c: {k: v for k, v in _spec_of(proto.templates, i).items()}
                         for i, c in enumerate(prep.classes)},
              "thesis": THESIS_CONFUSION, **timing})
    s["compile_s"] = timing["compile_s"] + thr_info.get("compile_s", 0.0)
    s["wall_s"] = time.perf_counter() - t0
    ds.attrs["summary_json"] = json.dumps(_jsonable(s))
    if out is not None:
        _write_atomic(ds, Path(out))
        s["out"] = str(out)
    s["dataset"] = ds
    return s


def _spec_of(f: Faults, i: int) -> dict:
    from jaxftc.faults import KINDS

    return {"kind": KINDS[int(f.kind[i])], "magnitude": float(f.magnitude[i]),
            "duration": float(f.duration[i])}


def _jsonable(s: Mapping) -> Any:
    from jaxftc.io import jsonable

    return jsonable({k: v for k, v in s.items() if k != "dataset"})


# -- tables and figures ---------------------------------------------------------------------


def thresholds_table(s: Mapping) -> str:
    """Human table of a :func:`thresholds` result beside the thesis' Table 3.1/4.1."""
    th = s.get("thesis") or {}
    tab = "4.1" if s.get("controller") == "ftc2" else "3.1"
    a = s["alpha"]
    lines = [f"thresholds of {s.get('scenario', '')}: {s['ok_runs']} fault-free run(s) "
             f"({s['nan_runs']} NaN/diverged excluded), max |r| over [{s['transient']:g}, "
             f"{s['t_final']:g}) s, dt {s['dt']:g} s",
             f"{'channel':8s} {'max (thesis rule)':>18s} {'thesis T' + tab:>11s} "
             f"{f'FAR {a:g} thr':>13s} {'exceed':>7s} {'FAR upper':>10s}"]
    for ch, v in s["thresholds"].items():
        f = s["far"][ch]
        tv = th.get(ch)
        lines.append(f"{ch:8s} {v:18.4g} {'' if tv is None else f'{tv:g}':>11s} "
                     f"{f['threshold']:13.4g} {f['exceed']:7d} {f['upper']:10.3g}")
    lines.append(f"(FAR upper: one-sided {s['confidence']:.0%} Clopper-Pearson bound on the "
                 "per-run false-alarm probability at the FAR threshold)")
    lines.append(_timing_line(s))
    return "\n".join(lines)


def _timing_line(s: Mapping) -> str:
    """The compile/run/wall line every study table ends with."""
    return f"compile {s['compile_s']:.1f} s, run {s['run_s']:.1f} s, wall {s['wall_s']:.1f} s"


def confusion_table(s: Mapping) -> str:
    """Human confusion matrix beside the thesis' Table 3.2."""
    cl = s["classes"]
    lines = [f"isolation of {s.get('scenario', '')}: {s['runs_per_class']} run(s) per class, "
             f"onset U{tuple(s['onset_range'])} s, t_final {s['t_final']:g} s, noise and "
             f"current x{s['noise_scale']:g}, thresholds ({s['threshold_kind']}): " +
             ", ".join(f"{k} {v:.4g}" for k, v in s["thresholds"].items()),
             "rows injected, columns isolated",
             f"{'':6s}" + "".join(f"{c:>6s}" for c in cl) + f"{'acc':>8s}  95 % CI"
             f"{'':6s}delay median/p90 (s)"]
    for i, c in enumerate(cl):
        a = s["class_accuracy"][c]
        d = s["detection_delay_s"][c]
        lines.append(f"{c:6s}" + "".join(f"{v:6d}" for v in s["matrix"][i]) +
                     f"{a['accuracy']:8.3f}  [{a['ci'][0]:.3f}, {a['ci'][1]:.3f}]"
                     f"  {d['median']:.2f} / {d['p90']:.2f}")
    lines.append(f"accuracy (faulty classes) {s['accuracy_faulty']:.3f} "
                 f"[{s['accuracy_faulty_ci'][0]:.3f}, {s['accuracy_faulty_ci'][1]:.3f}], "
                 f"all classes {s['accuracy']:.3f}; false alarms on 'none' "
                 f"{s['false_alarms_none']}; NaN runs {s['nan_runs']}")
    th = s["thesis"]
    lines.append("thesis Table 3.2 (40 runs per location, noise +10 %): rows/cols "
                 + " ".join(th["rows"]))
    for r, row in zip(th["rows"], th["matrix"], strict=True):
        lines.append(f"{r:6s}" + "".join(f"{v:6d}" for v in row))
    lines.append(f"thesis accuracy {th['accuracy']:.3f} (175 of 200)")
    lines.append(_timing_line(s))
    return "\n".join(lines)


def plot_confusion(s: Mapping, path: str | Path) -> Path:
    """Heat map of the confusion matrix with counts (PNG)."""
    import matplotlib.pyplot as plt

    M = np.asarray(s["matrix"], dtype=float)
    rows = M / np.maximum(M.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(5.2, 4.4))
    im = ax.imshow(rows, cmap="Blues", vmin=0, vmax=1)
    cl = s["classes"]
    ax.set_xticks(range(len(cl)), cl)
    ax.set_yticks(range(len(cl)), cl)
    ax.set_xlabel("isolated")
    ax.set_ylabel("injected")
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            ax.text(j, i, f"{int(M[i, j])}", ha="center", va="center",
                    color="white" if rows[i, j] > 0.5 else "black")
    ax.set_title(f"isolation, {s['runs_per_class']} runs/class, accuracy "
                 f"{s['accuracy_faulty']:.1%} (faulty)", fontsize=9)
    fig.colorbar(im, ax=ax, label="fraction of row")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_thresholds(s: Mapping, path: str | Path) -> Path:
    """Histograms of the per-run maxima per channel with the max and FAR thresholds and the
    thesis' values (PNG)."""
    import matplotlib.pyplot as plt

    ds = s["dataset"]
    ok = np.asarray(ds["ok"]).astype(bool)
    chans = list(s["thresholds"])
    fig, axes = plt.subplots(1, len(chans), figsize=(3.0 * len(chans), 2.8))
    for ax, ch in zip(np.atleast_1d(axes), chans, strict=True):
        v = np.asarray(ds["max_abs"].sel(channel=ch))[ok]
        ax.hist(v, bins=max(5, min(40, v.size // 3)), color="0.7")
        ax.axvline(s["thresholds"][ch], color="C0", label="max")
        ax.axvline(s["far_thresholds"][ch], color="C1", ls="--", label=f"FAR {s['alpha']:g}")
        tv = (s.get("thesis") or {}).get(ch)
        if tv is not None:
            ax.axvline(tv, color="C3", ls=":", label="thesis")
        ax.set_title(ch)
        unit = (s.get("units") or {}).get(ch)
        ax.set_xlabel("max |r| after transient" + (f" ({unit})" if unit else ""))
    np.atleast_1d(axes)[0].set_ylabel("runs")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# -- sensitivity studies: ROC, detection vs fault size, float32 vs float64 -------------------

#: default magnitude factors of :func:`detection_vs_size` (9 log-spaced from 1e-2 to 1e2)
DEFAULT_FACTORS = tuple(float(v) for v in np.geomspace(1e-2, 1e2, 9))
#: fold_in offset of the threshold study's seed (as :func:`confusion`)
THRESHOLD_SEED_OFFSET = 1000003


def _channel_class(prep: Prepared) -> list[str]:
    """The class that owns each residual channel (``fs1``, ``fs2`` -> ``fs``)."""
    return [next(c for c, chs in prep.class_channels.items() if j in chs)
            for j in range(len(prep.channels))]


def channel_units(prep: Prepared) -> list[str]:
    """Units of each residual channel: generalised force of the coordinate (N or N m) for
    ``fa``, the output's unit for ``fs`` (a position or a velocity sensor)."""
    b = prep.built
    cu = list(b.units)
    force = ["N m" if u == "rad" else "N" for u in cu]
    out_u = cu + [f"{u}/s" for u in cu]
    Ds = np.asarray(b.params.design.Ds)
    rows = [r for r in range(Ds.shape[0]) if Ds[r, 0] != 0] if Ds.shape[1] == 1 else []
    units = []
    for j in range(len(prep.channels)):
        if j < b.m:
            units.append(force[j] if j < len(force) else "")
        elif rows and j - b.m < len(rows) and rows[j - b.m] < len(out_u):
            units.append(out_u[rows[j - b.m]])
        else:
            units.append("")
    return units


def roc_curve(stat_d: np.ndarray, stat_fa: np.ndarray,
              thresholds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(P_D, P_FA)`` at each threshold: the fractions of ``stat_d`` (runs with the fault) and
    of ``stat_fa`` (fault-free runs) strictly above it."""
    d = np.sort(np.asarray(stat_d, dtype=float))
    f = np.sort(np.asarray(stat_fa, dtype=float))
    t = np.asarray(thresholds, dtype=float)
    pd = (d.size - np.searchsorted(d, t, side="right")) / max(d.size, 1)
    pfa = (f.size - np.searchsorted(f, t, side="right")) / max(f.size, 1)
    return pd, pfa


def auc_mann_whitney(stat_d: np.ndarray, stat_fa: np.ndarray) -> float:
    """Area under the empirical ROC curve: ``P(stat_d > stat_fa) + P(tie) / 2`` (the
    Mann-Whitney U statistic over ``n_d n_fa``)."""
    from scipy.stats import rankdata

    d = np.asarray(stat_d, dtype=float)
    f = np.asarray(stat_fa, dtype=float)
    if d.size == 0 or f.size == 0:
        return math.nan
    r = rankdata(np.concatenate([d, f]))
    return float((r[: d.size].sum() - d.size * (d.size + 1) / 2) / (d.size * f.size))


def threshold_grid(*stats: np.ndarray, n: int = 200) -> np.ndarray:
    """``n`` log-spaced thresholds spanning the positive values of ``stats``: from just below
    the smallest (P = 1 there) to the largest (P = 0)."""
    v = np.concatenate([np.asarray(s, dtype=float).ravel() for s in stats])
    v = v[np.isfinite(v) & (v > 0)]
    if v.size == 0:
        return np.geomspace(1e-12, 1.0, n)
    lo, hi = float(v.min()) * (1 - 1e-6), float(v.max())
    if not hi > lo:
        hi = lo * 1.001
    return np.geomspace(lo, hi, n)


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
        at = {}
        for a in pfa_levels:
            if sf.size:
                t = far_threshold(sf, float(a))["threshold"]
                at[f"{a:g}"] = {"threshold": t, "pfa": float(np.mean(sf > t)),
                                "pd": float(np.mean(sd > t)) if sd.size else math.nan}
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
    fspecs = dict(st.get("faults", {}) or {})
    fspecs.update(fault_specs or {})
    lo, hi = (float(v) for v in st["onset"])
    if not 0 <= lo <= hi:
        raise ValueError(f"onset range must satisfy 0 <= lo <= hi, got {st['onset']}")
    tf = hi + float(st["horizon"]) if t_final is None else float(t_final)
    prep = prep or prepare(sc, t_final=tf)
    proto = Protocol(classes=prep.classes, templates=class_faults(prep, fspecs),
                     onset=(lo, hi), window=tuple(float(v) for v in st["window"]),
                     levels=np.full(len(prep.channels), np.inf),
                     noise_scale=float(st["noise_scale"]))
    if dataset is not None:
        ds, timing = dataset, {"compile_s": 0.0, "run_s": 0.0, "chunks_done": 0,
                               "chunks_loaded": 0}
        if list(ds["channel"].values) != list(prep.channels):
            raise ValueError(f"dataset channels {list(ds['channel'].values)} differ from the "
                             f"scenario's {list(prep.channels)}")
    else:
        n = runs_per_class * len(prep.classes)
        ds, timing = run_study(prep, proto, n, seed=seed, chunk=st["chunk"], out=out,
                               max_chunks=max_chunks, progress=progress, shard=shard,
                               study="roc")
        if ds is None:
            return {"interrupted": True, **timing}
    s = summarize_roc(ds, prep, n_thresholds)
    meta = {"scenario": prep.scenario.get("name", ""), "seed": seed,
            "runs_per_class": runs_per_class, "dt": prep.spec.dt,
            "t_final": float(ds.attrs.get("t_final", prep.spec.t_final)),
            "onset_range": [lo, hi], "window": list(proto.window),
            "noise_scale": proto.noise_scale,
            "faults": {c: _spec_of(proto.templates, i) for i, c in enumerate(prep.classes)}}
    if dataset is not None:  # the protocol the dataset was made with, where it says
        made = json.loads(ds.attrs.get("summary_json", "{}"))
        meta.update({k: made[k] for k in meta if k in made})
        meta["source"] = ds.attrs.get("study", "")
    s.update({**meta, "statistic": "mean |r_j| over the window", **timing})
    s["wall_s"] = time.perf_counter() - t0
    if dataset is None:
        ds.attrs["summary_json"] = json.dumps(_jsonable(s))
        if out is not None:
            _write_atomic(ds, Path(out))
            s["out"] = str(out)
    s["dataset"] = ds
    return s


def _min_size(factors: np.ndarray, pd: np.ndarray, target: float) -> dict:
    """Smallest factor from which ``pd`` stays >= ``target`` (grid point) and its
    log-linear interpolation with the grid point below (``None``: never reached)."""
    good = np.asarray(pd) >= target
    ok_from = [k for k in range(len(pd)) if good[k:].all() and np.isfinite(pd[k:]).all()]
    if not ok_from:
        return {"factor": None, "factor_interp": None, "below_grid": False}
    k = ok_from[0]
    if k == 0:
        return {"factor": float(factors[0]), "factor_interp": float(factors[0]),
                "below_grid": True}
    p0, p1 = float(pd[k - 1]), float(pd[k])
    l0, l1 = math.log(factors[k - 1]), math.log(factors[k])
    w = (target - p0) / (p1 - p0) if p1 > p0 else 1.0
    return {"factor": float(factors[k]), "factor_interp": float(math.exp(l0 + w * (l1 - l0))),
            "below_grid": False}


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
    fspecs = dict(st.get("faults", {}) or {})
    fspecs.update(fault_specs or {})
    factors = DEFAULT_FACTORS if factors is None else tuple(float(v) for v in factors)
    if not factors or min(factors) <= 0:
        raise ValueError(f"factors must be positive, got {list(factors)}")
    if not 0 < pd_target <= 1:
        raise ValueError(f"pd_target must be in (0, 1], got {pd_target}")
    thr_info: dict[str, Any] = {}
    if thr is None:
        ts = thresholds(sc, thresholds_runs,
                        seed=seed + THRESHOLD_SEED_OFFSET if thresholds_seed is None
                        else thresholds_seed, chunk=st["chunk"],
                        out=None if out is None else Path(str(out) + ".thresholds.nc"),
                        t_final=threshold_t_final, transient=st["transient"],
                        alpha=st["alpha"], progress=progress, shard=shard, prep=thr_prep,
                        max_chunks=max_chunks)
        if ts.get("interrupted"):
            return {"interrupted": True, **{k: v for k, v in ts.items() if k != "interrupted"}}
        thr = ts["far_thresholds"]
        thr_info = {k: ts[k] for k in ("runs", "nan_runs", "t_final", "compile_s", "run_s",
                                       "alpha", "far", "thresholds")}
    lo, hi = (float(v) for v in st["onset"])
    if not 0 <= lo <= hi:
        raise ValueError(f"onset range must satisfy 0 <= lo <= hi, got {st['onset']}")
    tf = hi + float(st["horizon"]) if t_final is None else float(t_final)
    prep = prep or prepare(sc, t_final=tf)
    missing = set(prep.channels) - set(thr)
    if missing:
        raise ValueError(f"thresholds missing for channel(s) {sorted(missing)}")
    faulty = tuple(c for c in prep.classes if c != "none")
    proto = Protocol(classes=faulty, templates=class_faults(prep, fspecs), onset=(lo, hi),
                     window=tuple(float(v) for v in st["window"]),
                     levels=np.array([float(thr[c]) for c in prep.channels]),
                     noise_scale=float(noise_scale), factors=factors)
    n = runs_per_point * len(faulty) * len(factors)
    ds, timing = run_study(prep, proto, n, seed=seed, chunk=st["chunk"], out=out,
                           max_chunks=max_chunks, progress=progress, shard=shard,
                           study="detection_vs_size")
    if ds is None:
        return {"interrupted": True, **timing}
    s = summarize_detection(ds, prep, proto, {c: float(thr[c]) for c in prep.channels},
                            pd_target=pd_target, detect=detect,
                            confidence=float(st["confidence"]))
    s.update({"scenario": prep.scenario.get("name", ""), "seed": seed,
              "runs_per_point": runs_per_point, "dt": prep.spec.dt,
              "t_final": prep.spec.t_final, "onset_range": [lo, hi],
              "window": list(proto.window), "noise_scale": proto.noise_scale,
              "alpha": float(st["alpha"]), "threshold_study": thr_info,
              "faults": {c: _spec_of(proto.templates, prep.classes.index(c)) for c in faulty},
              **timing})
    s["compile_s"] = timing["compile_s"] + thr_info.get("compile_s", 0.0)
    s["wall_s"] = time.perf_counter() - t0
    ds.attrs["summary_json"] = json.dumps(_jsonable(s))
    if out is not None:
        _write_atomic(ds, Path(out))
        s["out"] = str(out)
    s["dataset"] = ds
    return s


def cast_prepared(prep: Prepared, dtype=jnp.float32) -> Prepared:
    """``prep`` with every floating leaf of its :class:`LoopParams` cast to ``dtype``; the
    studies then cast their per-realisation inputs (faults, windows, levels) to it too
    (:func:`realisation_inputs`), so the closed loop runs in ``dtype`` although x64 is on."""
    dtype = jnp.dtype(dtype)
    params = _cast_floating(prep.built.params, dtype)
    return dataclasses.replace(prep, built=dataclasses.replace(prep.built, params=params))


def result_dtypes(prep: Prepared, proto: Protocol) -> dict:
    """Dtypes of one realisation's :class:`SimResult` as the studies run it (traced with
    ``jax.eval_shape``, nothing compiled): ``{"final": [...], "max_abs", "first_exceed"}``."""
    from jaxftc.simulate import simulate

    keys, f, red, _, _ = realisation_inputs(prep, proto, jax.random.key(0), np.arange(1))
    first = lambda t: jax.tree_util.tree_map(lambda a: a[0], t)  # noqa: E731
    params = dataclasses.replace(scaled_params(prep.built.params, proto.noise_scale),
                                 faults=first(f))
    r = jax.eval_shape(lambda p, k, rd: simulate(p, k, prep.spec, rd), params, keys[0],
                       first(red))
    return {"final": sorted({str(x.dtype) for x in jax.tree_util.tree_leaves(r.final)}),
            "max_abs": str(r.max_abs.dtype), "first_exceed": str(r.first_exceed.dtype)}


def _rel(a: float, b: float) -> float:
    if not (math.isfinite(a) and math.isfinite(b)):
        return math.nan
    return abs(a - b) / abs(b) if b != 0 else (0.0 if a == 0 else math.inf)


def noise_free(prep: Prepared) -> Prepared:
    """``prep`` without randomness: measurement-noise std and current random-walk intensity
    zero (the initial current ``dc0`` and the observers' ``dc_nom`` kept), so a run does not
    depend on its key or on the dtype of the random draws."""
    p = prep.built.params
    params = dataclasses.replace(
        p, noise=dataclasses.replace(p.noise, sigma=p.noise.sigma * 0),
        current=dataclasses.replace(p.current, q_w=p.current.q_w * 0))
    return dataclasses.replace(prep, built=dataclasses.replace(prep.built, params=params))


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
    from scipy.stats import ks_2samp

    t0 = time.perf_counter()
    _check_study(sc, out, t_final, runs=runs)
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


# -- sensitivity tables and figures ---------------------------------------------------------


def roc_table(s: Mapping) -> str:
    """Human summary of a :func:`roc` result: AUC and P_D at a few false-alarm levels."""
    lines = [f"ROC of {s.get('scenario', '')}: {s['runs_per_class']} run(s) per class, "
             f"statistic mean |r_j| over [onset + {s['window'][0]:g}, onset + "
             f"{s['window'][1]:g}) s, onset U{tuple(s['onset_range'])} s, noise "
             f"x{s['noise_scale']:g}; NaN runs {s['nan_runs']}"]
    levels = list(next(iter(s["roc"].values()))["pd_at_pfa"]) if s["roc"] else []
    lines.append(f"{'channel':8s} {'class':6s} {'n_D':>5s} {'n_FA':>5s} {'AUC':>7s}" +
                 "".join(f" {'P_D@FA' + a:>12s}" for a in levels))
    for ch, r in s["roc"].items():
        lines.append(f"{ch:8s} {r['class']:6s} {r['n_detect']:5d} {r['n_false']:5d} "
                     f"{r['auc']:7.3f}" +
                     "".join(f" {r['pd_at_pfa'][a]['pd']:12.3f}" for a in levels))
    lines.append("(P_D@FAa: detection probability at the threshold with false-alarm fraction "
                 "<= a on the fault-free runs)")
    lines.append(_timing_line(s))
    return "\n".join(lines)


def detection_table(s: Mapping) -> str:
    """Human summary of a :func:`detection_vs_size` result: P_D per channel and factor and
    the smallest detectable size."""
    facs = s["factors"]
    lines = [f"detection vs fault size of {s.get('scenario', '')}: {s['runs_per_point']} "
             f"run(s) per (class, size), thresholds at false-alarm rate {s['alpha']:g}, "
             f"detection '{s['detect']}', noise x{s['noise_scale']:g}, t_final "
             f"{s['t_final']:g} s; NaN runs {s['nan_runs']}",
             "P_D per channel (columns: factor of the nominal fault size)",
             f"{'channel':8s} {'threshold':>9s} {'nominal':>8s}" +
             "".join(f"{f:>8.3g}" for f in facs)]
    for ch, c in s["channels"].items():
        lines.append(f"{ch:8s} {c['threshold']:9.3g} {c['nominal']:8.3g}" +
                     "".join(f"{p['pd']:8.2f}" for p in c["points"]))
    lines.append(f"smallest size with P_D >= {s['pd_target']:g} (and beyond):")
    for ch, c in s["channels"].items():
        mn = c["min"]
        if mn["factor"] is None:
            txt = f"not reached up to {facs[-1]:g} x nominal"
        else:
            txt = (f"{mn['size']:.4g} {c['unit']} ({mn['factor']:.3g} x nominal "
                   f"{c['nominal']:g}; interpolated {mn['size_interp']:.4g} {c['unit']}"
                   f"{', at or below the grid' if mn['below_grid'] else ''})")
        lines.append(f"  {ch:8s} {txt}")
    lines.append(_timing_line(s))
    return "\n".join(lines)


def precision_table(s: Mapping) -> str:
    """Human summary of a :func:`precision` result."""
    det = s["deterministic"]
    lines = [f"float32 vs float64 thresholds of {s.get('scenario', '')}: {s['runs']} "
             f"fault-free run(s), t_final {s['t_final']:g} s, transient {s['transient']:g} s, "
             f"seed {s['seed']}; float32 result dtypes {s['float32_dtypes']}",
             f"({s['note']})",
             f"{'channel':8s} {'max f64':>10s} {'max f32':>10s} {'rel':>8s} {'FAR f64':>10s} "
             f"{'FAR f32':>10s} {'rel':>8s} {'median rel':>10s} {'KS p':>6s}" +
             (f" {'floor f64':>10s} {'floor f32':>10s} {'f32/thr':>8s}" if det else "")]
    for ch, c in s["channels"].items():
        lines.append(f"{ch:8s} {c['float64']:10.5g} {c['float32']:10.5g} {c['rel_diff']:8.1e} "
                     f"{c['far_float64']:10.5g} {c['far_float32']:10.5g} "
                     f"{c['far_rel_diff']:8.1e} {c['median_rel_diff']:10.1e} "
                     f"{c['ks_pvalue']:6.2f}" +
                     (f" {c['floor_float64']:10.2e} {c['floor_float32']:10.2e} "
                      f"{c['floor_over_threshold']:8.1e}" if det else ""))
    if det:
        lines.append("(floor: max |r| after the transient of one noise-free run: the rounding "
                     "error of the residual; f32/thr: float32 floor over the float64 threshold)")
    lines.append(f"NaN/diverged runs: float64 {s['nan_runs']['float64']}, float32 "
                 f"{s['nan_runs']['float32']}")
    lines.append(f"run time float64 {s['run_s']['float64']:.2f} s, float32 "
                 f"{s['run_s']['float32']:.2f} s (speed ratio {s['speed_ratio']:.2f}); "
                 f"compile {s['compile_s']['float64']:.1f} / {s['compile_s']['float32']:.1f} s")
    verdict = "good enough" if s["good_enough"] else "NOT good enough"
    crit = f"KS p >= {s['ks_level']:g}, no extra NaN runs"
    if det:
        crit += f", float32 floor <= {s['rtol']:g} x threshold"
    lines.append(f"float32 is {verdict} for threshold sweeps ({crit}); largest threshold "
                 f"difference {s['max_rel_diff']:.2e} (sampling noise included)")
    return "\n".join(lines)


def _save(fig, path: str | Path, dpi: int = 110) -> Path:
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_roc(s: Mapping, path: str | Path) -> Path:
    """One axes per channel: P_D against P_FA (log x axis; P_FA = 0 drawn at half of one
    fault-free run's share), with the chance line and the AUC (PNG)."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    chans = list(s["roc"])
    fig, axes = plt.subplots(1, len(chans), figsize=(2.9 * len(chans), 2.9), squeeze=False)
    for ax, ch in zip(axes[0], chans, strict=True):
        r = s["roc"][ch]
        floor = 0.5 / max(r["n_false"], 1)
        # thresholds decreasing: from (0, 0) to (1, 1); the dense grid draws the staircase
        pfa = np.maximum(np.r_[0.0, np.asarray(r["pfa"], dtype=float)[::-1], 1.0], floor)
        ax.plot(pfa, np.r_[0.0, np.asarray(r["pd"], dtype=float)[::-1], 1.0], color="C0")
        xs = np.geomspace(floor, 1, 50)
        ax.plot(xs, xs, color="0.6", ls=":", lw=1)
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlim(floor * 0.8, 1.05)
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(f"{ch} (AUC {r['auc']:.3f})", fontsize=9)
        ax.set_xlabel("P_FA")
    axes[0][0].set_ylabel("P_D")
    fig.suptitle(f"ROC, {s.get('scenario', '')}, {s['runs_per_class']} runs/class", fontsize=9)
    return _save(fig, path)


def plot_detection(s: Mapping, path: str | Path) -> Path:
    """One axes per channel: P_D (Clopper-Pearson bars) against the fault size in channel
    units (log x), the P_D target and the smallest detectable size (PNG)."""
    import matplotlib.pyplot as plt

    chans = list(s["channels"])
    fig, axes = plt.subplots(1, len(chans), figsize=(2.9 * len(chans), 2.9), squeeze=False)
    for ax, ch in zip(axes[0], chans, strict=True):
        c = s["channels"][ch]
        x = np.array([abs(p["size"]) for p in c["points"]])
        y = np.array([p["pd"] for p in c["points"]])
        ci = np.array([p["pd_ci"] for p in c["points"]], dtype=float)
        ax.errorbar(x, y, yerr=[np.maximum(y - ci[:, 0], 0), np.maximum(ci[:, 1] - y, 0)],
                    marker="o", ms=3, capsize=2, color="C0")
        ax.axhline(s["pd_target"], color="C3", ls=":", lw=1)
        ax.axvline(abs(c["nominal"]), color="0.6", ls="--", lw=1)
        if c["min"]["size_interp"] is not None:
            ax.axvline(abs(c["min"]["size_interp"]), color="C1", lw=1)
        ax.set_xscale("log")
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(f"{ch} (thr {c['threshold']:.3g})", fontsize=9)
        ax.set_xlabel(f"fault size ({c['unit']})" if c["unit"] else "fault size")
    axes[0][0].set_ylabel("P_D")
    fig.suptitle(f"detection vs size, {s.get('scenario', '')}, FAR {s['alpha']:g} thresholds "
                 f"(dashed: nominal, orange: smallest with P_D >= {s['pd_target']:g})",
                 fontsize=8)
    return _save(fig, path)


def accuracy_crossing(values: Sequence[float], acc: Sequence[float],
                      target: float = THESIS_CONFUSION["accuracy"]) -> dict:
    """Where an accuracy curve over a numeric grid meets ``target``: the grid values with
    accuracy >= target and, between neighbours (sorted by value) on either side of it, the
    log-linearly interpolated crossings (linear in the value if any is <= 0)."""
    v = np.asarray(values, dtype=float)
    a = np.asarray(acc, dtype=float)
    o = np.argsort(v)
    v, a = v[o], a[o]
    reached = [float(x) for x, y in zip(v, a, strict=True) if y >= target]
    cross = []
    logx = bool(np.all(v > 0))
    for k in range(len(v) - 1):
        a0, a1 = a[k], a[k + 1]
        if np.isfinite(a0) and np.isfinite(a1) and (a0 - target) * (a1 - target) < 0:
            w = (target - a0) / (a1 - a0)
            if logx:
                cross.append(float(math.exp(math.log(v[k]) + w * (math.log(v[k + 1]) -
                                                                   math.log(v[k])))))
            else:
                cross.append(float(v[k] + w * (v[k + 1] - v[k])))
    return {"target": target, "reached_at": reached, "crossings": cross}


#: units of swept scenario keys (axis labels); the noise PSD is the height of the two-sided
#: spectrum of each output: its unit squared times s (m^2 s on a position sensor)
SWEEP_KEY_UNITS = {"noise.psd": "output unit^2 s", "noise.Ts": "s", "sim.dt": "s",
                   "sim.t_final": "s", "gains.tau_f": "s", "gains.delta1": "1",
                   "montecarlo.noise_scale": "1", "current.q_w": "N^2 / s",
                   "current.dc0": "N"}


def plot_sweep_accuracy(points: Sequence[Mapping], key: str, path: str | Path,
                        target: float = THESIS_CONFUSION["accuracy"],
                        baseline: Sequence[Mapping] | None = None,
                        labels: tuple[str, str] = ("", "baseline")) -> Path:
    """Isolation accuracy (faulty classes, with Clopper-Pearson bars, and all classes)
    against the swept value (log x when all are positive), with the thesis' 87.5 % (PNG).
    ``points``: the rows of a confusion sweep (``value``, ``accuracy_faulty``,
    ``accuracy_faulty_ci``, ``accuracy``). ``baseline``: the rows of a second sweep (e.g. the
    default gains beside tuned ones), drawn in grey; ``labels`` name the two series."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.0, 3.4))
    series = [(points, labels[0], "C0", "C2")]
    if baseline:
        series.append((baseline, labels[1], "0.45", "0.65"))
    xs = []
    for rows, name, col, col_all in series:
        x = np.array([float(p["value"]) for p in rows])
        y = np.array([p["accuracy_faulty"] for p in rows], dtype=float)
        ci = np.array([p.get("accuracy_faulty_ci", [np.nan, np.nan]) for p in rows],
                      dtype=float)
        ya = np.array([p["accuracy"] for p in rows], dtype=float)
        o = np.argsort(x)
        pre = f"{name}: " if name else ""
        ax.errorbar(x[o], y[o], yerr=[np.maximum(y - ci[:, 0], 0)[o],
                                      np.maximum(ci[:, 1] - y, 0)[o]],
                    marker="o", capsize=3, color=col, label=f"{pre}faulty classes")
        ax.plot(x[o], ya[o], marker="s", ms=3, ls="--", color=col_all,
                label=f"{pre}all classes")
        xs.append(x)
    ax.axhline(target, color="C3", ls=":", label=f"thesis {target:.1%}")
    if np.all(np.concatenate(xs) > 0):
        ax.set_xscale("log")
    ax.set_ylim(-0.02, 1.02)
    unit = SWEEP_KEY_UNITS.get(key, SWEEP_KEY_UNITS.get(key.split(".")[0] + ".*"))
    ax.set_xlabel(f"{key} ({unit})" if unit else key)
    ax.set_ylabel("isolation accuracy (fraction of runs)")
    ax.legend(fontsize=7)
    return _save(fig, path, dpi=120)
