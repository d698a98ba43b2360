"""Monte Carlo studies as one jitted batch per chunk [thesis 3.5, Tables 3.1, 3.2, 4.1; SPEC 6].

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
  15)`` to its threshold, ``none`` if all ratios are below 1 (SPEC 6).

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
from jaxftc.simulate import Reductions, SimSpec, _hashable_axes, _mc_jit

#: fold_in index of the fault-onset draw (noise and current use 0 and 1)
ONSET_STREAM = 7
#: default fault per class (SPEC 6): steps fa1 = 1, fa2 = 2, fa3 = 0.01; fs a 10 s ramp to 3
DEFAULT_FAULTS = {
    "fa1": {"kind": "step", "target": "actuator", "channel": 0, "magnitude": 1.0},
    "fa2": {"kind": "step", "target": "actuator", "channel": 1, "magnitude": 2.0},
    "fa3": {"kind": "step", "target": "actuator", "channel": 2, "magnitude": 0.01},
    "fs": {"kind": "ramp_hold", "target": "sensor", "channel": 0, "magnitude": 3.0,
           "duration": 10.0},
}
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
    "chunk": 200,             # realisations per compiled call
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
    return out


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
    """

    classes: tuple[str, ...]
    templates: Faults
    onset: tuple[float, float]
    window: tuple[float, float]
    levels: np.ndarray
    noise_scale: float = 1.0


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
    a, b = (float(v) for v in proto.window)
    wins = jnp.stack([onset + a, onset + b], axis=-1)[:, None, :]
    lv = jnp.asarray(np.asarray(proto.levels, dtype=float) / prep.scale)
    B = idx.shape[0]
    red = Reductions(wins, jnp.broadcast_to(lv[None, :], (B, lv.shape[0])),
                     jnp.broadcast_to(onset[:, None], (B, lv.shape[0])))
    return keys, f, red, np.asarray(onset), code


_COMPILED: dict = {}


def _sharding(n: int, shard: bool):
    devs = jax.devices()
    if not shard or len(devs) < 2:
        return None
    if n % len(devs):
        raise ValueError(f"chunk {n} must be a multiple of the {len(devs)} devices to shard")
    mesh = jax.sharding.Mesh(np.asarray(devs), ("r",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("r"))


def run_chunk(prep: Prepared, proto: Protocol, base_key: jax.Array, indices: np.ndarray, *,
              shard: bool = True) -> tuple[dict, float]:
    """Run realisations ``indices`` as one compiled batch (sharded over ``jax.devices()``
    when there are several). Returns ``({name: array (B, ...)}, compile_s)`` with per-channel
    ``max_abs``, ``mean_abs`` (over the window), ``first_exceed`` (s), ``count``, ``ok``,
    ``onset``, ``code`` (class index)."""
    params = scaled_params(prep.built.params, proto.noise_scale)
    keys, f, red, onset, code = realisation_inputs(prep, proto, base_key, indices)
    params_b = dataclasses.replace(params, faults=f)
    pa = jax.tree_util.tree_map(lambda _: None, params)
    pa = dataclasses.replace(pa, faults=0)
    pa_h, ra_h = _hashable_axes(pa), _hashable_axes(0)
    spec = prep.spec
    sh = _sharding(len(indices), shard)
    if sh is not None:
        keys = jax.device_put(keys, sh)
        params_b = dataclasses.replace(params_b, faults=jax.device_put(f, sh))
        red = jax.device_put(red, sh)
    leaves, tdef = jax.tree_util.tree_flatten((params_b, keys, red))
    ck = (spec, tdef, tuple((np.shape(x), str(x.dtype)) for x in leaves), sh is not None,
          len(jax.devices()))
    compile_s = 0.0
    if ck not in _COMPILED:
        t0 = time.perf_counter()
        _COMPILED[ck] = _mc_jit.lower(params_b, keys, spec, red, pa_h, ra_h).compile()
        compile_s = time.perf_counter() - t0
    res = _COMPILED[ck](params_b, keys, red)
    mx = np.asarray(res.max_abs)[:, 0, :]
    sa = np.asarray(res.sumabs)[:, 0, :]
    cnt = np.asarray(res.count)[:, 0]
    out = {
        "max_abs": mx[:, prep.elem] * prep.scale[None, :],
        "mean_abs": sa[:, prep.elem] * prep.scale[None, :] / np.maximum(cnt, 1)[:, None],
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
    cls = np.array([prep.classes[c] for c in data["code"]], dtype=object).astype(str)
    ds = xr.Dataset(
        {
            "max_abs": (("realisation", "channel"), data["max_abs"]),
            "mean_abs": (("realisation", "channel"), data["mean_abs"]),
            "first_exceed": (("realisation", "channel"), data["first_exceed"]),
            "count": ("realisation", data["count"]),
            "ok": ("realisation", data["ok"].astype(np.int8)),
        },
        coords={
            "realisation": np.asarray(indices, dtype=np.int64),
            "channel": list(prep.channels),
            "class": ("realisation", cls),
            "onset": ("realisation", data["onset"]),
            "magnitude": ("realisation", mags),
            "seed": ("realisation", np.full(len(indices), seed, dtype=np.int64)),
        },
        attrs=attrs,
    )
    return ds


def _write_atomic(ds, path: Path) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    ds.to_netcdf(tmp, engine="h5netcdf")
    os.replace(tmp, path)


def _read(path: Path):
    import xarray as xr

    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()


def run_study(prep: Prepared, proto: Protocol, n: int, *, seed: int = 0, chunk: int = 200,
              out: str | Path | None = None, max_chunks: int | None = None,
              progress: bool = False, shard: bool = True, study: str = "study"):
    """Run realisations ``0 .. n-1`` in chunks and return ``(xarray.Dataset, timing)``.

    Chunk ``k`` holds realisations ``[k C, (k + 1) C)`` with ``C = min(chunk, n)`` (the last
    one padded with the following indices and trimmed, so every chunk has the same shape and
    one compile serves all). With ``out``, finished chunks go to ``<out>.chunks/`` and are
    reused by a re-run whose fingerprint (scenario, protocol, seed, C) matches. ``max_chunks``
    stops after that many newly computed chunks (returns ``None`` for the dataset then): a
    stand-in for an interruption. ``timing = {"compile_s", "run_s", "chunks_done",
    "chunks_loaded"}``.
    """
    import xarray as xr

    from jaxftc import scenarios

    if n < 1:
        raise ValueError(f"need at least one realisation, got {n}")
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    C = min(int(chunk), int(n))
    ndev = len(jax.devices()) if shard else 1
    if ndev > 1 and C % ndev:
        C += ndev - C % ndev
    n_chunks = -(-n // C)
    base_key = jax.random.key(seed)
    toml = scenarios.to_toml(prep.scenario)
    fp = _fingerprint({"study": study, "scenario": toml, "seed": seed, "C": C,
                       "classes": proto.classes, "onset": proto.onset, "window": proto.window,
                       "levels": np.asarray(proto.levels).tolist(),
                       "noise_scale": proto.noise_scale, "spec": repr(prep.spec),
                       "templates": [np.asarray(x).tolist() for x in
                                     jax.tree_util.tree_leaves(proto.templates)]})
    attrs = {"study": study, "scenario_toml": toml, "jaxftc_version": __version__,
             "fingerprint": fp, "chunk": C, "dt": prep.spec.dt, "t_final": prep.spec.t_final}
    folder = None
    if out is not None:
        folder = Path(str(out) + ".chunks")
        folder.mkdir(parents=True, exist_ok=True)
    parts, compile_s, t0 = [], 0.0, time.perf_counter()
    done = loaded = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_chunks, unit="chunk", desc=f"{study} {n} x {prep.spec.t_final:g} s",
                   file=sys.stderr)
    for k in range(n_chunks):
        path = folder / f"chunk_{k:06d}.nc" if folder is not None else None
        if path is not None and path.is_file():
            ds = _read(path)
            if ds.attrs.get("fingerprint") != fp:
                raise ValueError(f"{path} was made with other arguments (fingerprint "
                                 f"mismatch); delete {folder} or choose another --out")
            parts.append(ds)
            loaded += 1
        else:
            if max_chunks is not None and done >= max_chunks:
                if bar is not None:
                    bar.close()
                return None, {"compile_s": compile_s, "run_s": time.perf_counter() - t0,
                              "chunks_done": done, "chunks_loaded": loaded}
            idx = np.arange(k * C, (k + 1) * C)
            data, cs = run_chunk(prep, proto, base_key, idx, shard=shard)
            compile_s += cs
            ds = _chunk_dataset(prep, proto, data, idx, seed, attrs)
            if path is not None:
                _write_atomic(ds, path)
            parts.append(ds)
            done += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix(realisations=min((k + 1) * C, n))
    if bar is not None:
        bar.close()
    ds = xr.concat(parts, dim="realisation").isel(realisation=slice(0, n))
    ds.attrs = dict(attrs)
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
    """Threshold study (SPEC 6, Tables 3.1/4.1) of scenario ``sc`` (its faults removed).

    Returns a dict with ``runs, dt, t_final, thresholds {channel: value}, far_thresholds,
    far {channel: {threshold, rank, exceed, rate, upper, ci}}, nan_runs, compile_s, run_s,
    wall_s, thesis`` and ``dataset`` (the per-realisation :class:`xarray.Dataset`), or
    ``{"interrupted": True, ...}`` when ``max_chunks`` stopped it.
    """
    t0 = time.perf_counter()
    st = settings(sc, chunk=chunk, transient=transient, alpha=alpha)
    prep = prep or prepare(sc, t_final=t_final)
    proto = threshold_protocol(prep, float(st["transient"]))
    ds, timing = run_study(prep, proto, runs, seed=seed, chunk=int(st["chunk"]), out=out,
                           max_chunks=max_chunks, progress=progress, shard=shard,
                           study="thresholds")
    if ds is None:
        return {"interrupted": True, **timing}
    s = summarize_thresholds(ds, prep.channels, float(st["alpha"]), float(st["confidence"]))
    s.update({"scenario": prep.scenario.get("name", ""), "seed": seed, "dt": prep.spec.dt,
              "t_final": prep.spec.t_final, "transient": float(st["transient"]),
              "controller": prep.controller, "channels": list(prep.channels),
              "thesis": THESIS_THRESHOLDS.get(prep.controller), **timing})
    s["wall_s"] = time.perf_counter() - t0
    ds.attrs["summary_json"] = json.dumps(_jsonable(s))
    if out is not None:
        _write_atomic(ds, Path(out))
        s["out"] = str(out)
    s["dataset"] = ds
    return s


def decide(mean_abs: np.ndarray, thr: np.ndarray, prep: Prepared) -> np.ndarray:
    """Decision per run (SPEC 6): class of the channel with the largest ``mean |r_j| / T_j``;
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
    """Isolation study (SPEC 6, Table 3.2): ``runs_per_class`` runs of each class.

    Thresholds: ``thr`` if given, else a threshold study of ``thresholds_runs`` fault-free
    runs at the scenario's nominal noise over ``threshold_t_final`` (default the scenario's
    t_final) with seed ``thresholds_seed`` (default ``seed + 1000003``, so its noise is not
    the confusion runs' noise), ``threshold_kind`` "max" (thesis) or "far". The confusion runs
    last ``t_final`` (default ``onset[1] + horizon``) with noise scaled by ``noise_scale``.
    """
    t0 = time.perf_counter()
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
                                       "far_thresholds", "far")}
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
    ds, timing = run_study(prep, proto, n, seed=seed, chunk=int(st["chunk"]), out=out,
                           max_chunks=max_chunks, progress=progress, shard=shard,
                           study="confusion")
    if ds is None:
        return {"interrupted": True, **timing}
    s = summarize_confusion(ds, prep, {c: float(thr[c]) for c in prep.channels},
                            float(st["confidence"]))
    ds["decided"] = ("realisation", s.pop("decided"))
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
    lines.append(f"compile {s['compile_s']:.1f} s, run {s['run_s']:.1f} s, wall "
                 f"{s['wall_s']:.1f} s")
    return "\n".join(lines)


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
    lines.append(f"compile {s['compile_s']:.1f} s, run {s['run_s']:.1f} s, wall "
                 f"{s['wall_s']:.1f} s")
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
        ax.set_xlabel("max |r| after transient")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
