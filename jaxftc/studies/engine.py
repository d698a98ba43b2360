"""The chunked study engine and its durable NetCDF store.

:func:`run_chunk` runs realisations as one compiled batch (:func:`jaxftc.simulate.run_batch`);
:func:`run_study` runs ``0 .. n-1`` in chunks, each finished chunk written at once (atomically:
temp file + rename) to ``<out>.chunks/chunk_NNNNNN.nc`` with a fingerprint of everything that
determines it, so a re-run with the same arguments loads the finished chunks and computes only
the missing ones.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jaxftc import __version__
from jaxftc.studies import durable
from jaxftc.studies.durable import lock, unlock
from jaxftc.studies.setup import (
    WINDOWS,
    Prepared,
    Protocol,
    _jsonable,
    channel_units,
    float_dtype,
    realisation_factors,
    realisation_inputs,
    scaled_params,
)

#: part of the chunk fingerprint; bump when the per-chunk dataset layout changes (a re-run
#: over chunk files of another format then stops with the fingerprint message)
CHUNK_FORMAT = 3
#: default realisations per compiled call and device: each device gets an efficient batch
#: (10^3-10^4 measured; beyond ~5e4 per device memory traffic slows it down)
CHUNK_PER_DEVICE = 1000


def default_chunk(shard: bool = True) -> int:
    """Default realisations per chunk: :data:`CHUNK_PER_DEVICE` per device."""
    return CHUNK_PER_DEVICE * (jax.device_count() if shard else 1)


#: background compiles of :func:`precompile` not started yet: the next :func:`run_chunk`
#: starts them once its own programs are lowered
_DEFERRED: list[threading.Thread] = []
_DEFERRED_LOCK = threading.Lock()


def _start_deferred() -> None:
    """Start the deferred background compiles, and the import of xarray (0.6 s, needed for
    the chunk's dataset) while XLA compiles and runs without the GIL."""
    _import_in_background("xarray")
    with _DEFERRED_LOCK:
        threads = list(_DEFERRED)
        _DEFERRED.clear()
    for t in threads:
        t.start()


def run_chunk(prep: Prepared, proto: Protocol, base_key: jax.Array, indices: np.ndarray, *,
              shard: bool = True, progress: bool = False,
              compile_only: bool = False) -> tuple[dict | None, float]:
    """Run realisations ``indices`` as one compiled batch (:func:`jaxftc.simulate.run_batch`:
    sharded over ``jax.devices()`` when there are several; ``progress``: a bar over the
    horizon). Returns ``({name: array (B, ...)}, compile_s)`` with per-channel
    ``max_abs``, ``mean_abs`` (over the window), ``first_exceed`` (s), ``count``, ``ok``,
    ``onset``, ``code`` (class index). ``compile_only``: compile the chunk's programs and
    return ``(None, compile_s)``. The background compiles :func:`precompile` deferred start
    once this chunk's programs are lowered."""
    from jaxftc.simulate.batch import run_batch

    params = scaled_params(prep.built.params, proto.noise_scale)
    draws: dict = {}
    keys, f, red, onset, code = realisation_inputs(prep, proto, base_key, indices, draws)
    params_b = dataclasses.replace(params, faults=f)
    pa = jax.tree_util.tree_map(lambda _: None, params)
    pa = dataclasses.replace(pa, faults=0)
    res, timing = run_batch(params_b, keys, prep.spec, red, params_axes=pa, red_axes=0,
                            chunks=20 if progress else 1, progress=progress, shard=shard,
                            compile_only=compile_only, on_lowered=_start_deferred)
    compile_s = timing["compile_s"] + draws.get("compile_s", 0.0)
    if compile_only:
        return None, compile_s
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


def chunk_size(n: int, chunk: int | None, out: str | Path | None, shard: bool) -> int:
    """Realisations per chunk of :func:`run_study` (``chunk`` None: the finished chunks' size
    in ``<out>.chunks/``, else :func:`default_chunk`; at most ``n``, and a multiple of the
    device count)."""
    if chunk is None:
        chunk = _existing_chunk(out) or default_chunk(shard)
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    C = min(int(chunk), int(n))
    ndev = len(jax.devices()) if shard else 1
    if ndev > 1 and C % ndev:
        C += ndev - C % ndev
    return C


def precompile(prep: Prepared, proto: Protocol, n: int, *, seed: int = 0,
               chunk: int | None = None, out: str | Path | None = None,
               shard: bool = True, defer: bool = True) -> threading.Thread | None:
    """Compile the programs of ``run_study(prep, proto, n, ...)`` in a background thread and
    return it, or None when there is nothing to compile (every chunk of ``out`` is already on
    disk).

    With ``defer`` (default) the thread starts when the next :func:`run_chunk` of this
    process has lowered its own programs, else at once (tracing holds the GIL: started at
    once, the two traces would take turns and delay the first run), so a study that first
    runs its thresholds (``confusion``, ``detection_vs_size``) traces and compiles the
    programs of its faulty runs while XLA compiles and runs the thresholds' ones.
    :data:`jaxftc.simulate.COMPILED` hands them over (a run that needs them first waits for
    the compile instead of starting a second one). Only the shapes of ``proto.levels``
    matter here, not their values. A failure in the thread is kept in ``thread.error`` and
    the study compiles (and reports) it itself."""
    C = chunk_size(n, chunk, out, shard)
    if out is not None:
        folder = Path(str(out) + ".chunks")
        if len(list(folder.glob("chunk_*.nc"))) >= -(-n // C):
            return None

    def work():
        try:
            run_chunk(prep, proto, jax.random.key(seed), np.arange(C), shard=shard,
                      compile_only=True)
        except Exception as e:  # noqa: BLE001  (re-raised by the study's own compile)
            thread.error = e

    thread = threading.Thread(target=work, name="jaxftc-precompile", daemon=True)
    thread.error = None
    if defer:
        with _DEFERRED_LOCK:
            _DEFERRED.append(thread)
    else:
        thread.start()
    return thread


def _import_in_background(module: str) -> None:
    """Import ``module`` in a daemon thread unless it is imported already (its importer's
    ``import`` then waits for it under Python's per-module import lock)."""
    if module not in sys.modules:
        import importlib

        threading.Thread(target=importlib.import_module, args=(module,), daemon=True,
                         name=f"jaxftc-import-{module}").start()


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
    "magnitude": ("fault magnitude (a force for fa classes, the sensor's unit for fs)",
                  "{magnitude}"),
    "seed": ("random seed of the study", "1"),
    "factor": ("fault-size factor of the realisation (times the class' nominal size)", "1"),
}


def class_units(prep: Prepared) -> dict[str, str]:
    """``{class: unit}``: a class' fault magnitude has the unit of its residual channels (a
    force for ``fa``, the sensor's for ``fs``; ``"1"`` where they differ or are unknown)."""
    try:
        res = [u or "1" for u in channel_units(prep)]
        return {c: res[ch[0]] if len({res[i] for i in ch}) == 1 else "1"
                for c, ch in prep.class_channels.items()}
    except (AttributeError, IndexError, TypeError):
        return {}


def describe_study(ds, prep: Prepared):
    """``long_name`` and ``units`` on every variable and coordinate of a study dataset."""
    from jaxftc import io

    try:
        res = [u or "1" for u in channel_units(prep)]
    except (AttributeError, IndexError, TypeError):
        res = "1"
    subs = {"res": res}
    if "class" in ds.coords:
        by_class = class_units(prep)
        subs["magnitude"] = [by_class.get(str(c), "1") for c in ds["class"].values]
    ds.attrs.setdefault("Conventions", "CF-1.8")
    return io.describe(ds, STUDY_ATTRS, subs)


#: how a fingerprint entry is named in the resume refusal (the argument that sets it)
_FLAGS = {
    "study": "the study",
    "format": "the chunk format (chunks of another jaxftc version)",
    "C": "--chunk (realisations per chunk)",
    "seed": "--seed",
    "onset": "--transient (montecarlo.transient), the onset range or the decision window",
    "window": "--transient (montecarlo.transient), the onset range or the decision window",
    "levels": "the exceed levels (the thresholds)",
    "noise_scale": "--noise-scale",
    "classes": "the fault classes",
    "templates": "the fault sizes (--sizes / the class templates)",
    "factors": "--factors",
    "dtype": "the float dtype",
    "devices": "the device count (--cpu-devices / JAXFTC_CPU_DEVICES: results differ in the "
               "last bits between device counts)",
    "extra": "the detector's settings",
}


def fingerprint_parts(prep: Prepared, proto: Protocol, *, study: str, seed: int, C: int,
                      shard: bool, extra: Mapping | None = None) -> dict:
    """What determines a chunk, as JSON data (its SHA-256 is the chunk's fingerprint): the
    validated scenario (its horizon and step as the built ``SimSpec`` has them, so ``--set
    sim.t_final=40`` and ``--t-final 40`` agree), the study's protocol, the seed, the chunk
    size and the device count the batch is sharded over."""
    from jaxftc import scenarios

    sc = dict(prep.scenario)
    sc["sim"] = {**dict(sc.get("sim", {})), "t_final": float(prep.spec.t_final),
                 "dt": float(prep.spec.dt)}
    parts = {"study": study, "format": CHUNK_FORMAT, "scenario": scenarios.to_toml(sc),
             "seed": int(seed), "C": int(C), "classes": list(proto.classes),
             "onset": [float(v) for v in proto.onset],
             "window": [float(v) for v in proto.window],
             "levels": np.asarray(proto.levels).tolist(),
             "noise_scale": float(proto.noise_scale), "spec": repr(prep.spec),
             "templates": [np.asarray(x).tolist() for x in
                           jax.tree_util.tree_leaves(proto.templates)],
             "devices": len(jax.devices()) if shard else 1}
    # keys only where they differ from the defaults
    if proto.factors is not None:
        parts["factors"] = [float(v) for v in proto.factors]
    if float_dtype(prep) != np.float64:
        parts["dtype"] = str(float_dtype(prep))
    if extra is not None:
        parts["extra"] = extra
    return json.loads(json.dumps(parts, sort_keys=True, default=str))


def _scenario_diff(old: str, new: str) -> str:
    """The scenario keys that differ between two TOML texts (``sim.t_final: 3.0 -> 4.0``)."""
    import tomllib

    def flat(d, pre=""):
        out = {}
        for k, v in d.items():
            if isinstance(v, dict):
                out.update(flat(v, f"{pre}{k}."))
            else:
                out[f"{pre}{k}"] = v
        return out

    try:
        a, b = flat(tomllib.loads(old)), flat(tomllib.loads(new))
    except (tomllib.TOMLDecodeError, TypeError):
        return "the scenario"
    keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    shown = "; ".join(f"{k}: {a.get(k, '(unset)')!r} -> {b.get(k, '(unset)')!r}"
                      for k in keys[:6])
    return f"the scenario (--set/--overlay/file: {shown})" if keys else "the scenario"


def _mismatch(old, attrs: Mapping, seed: int) -> str:
    """Which argument differs between a stored chunk and this run (for the resume refusal)."""
    a = old.attrs
    try:
        was = json.loads(a["fingerprint_json"])
        now = json.loads(attrs["fingerprint_json"])
    except (KeyError, TypeError, ValueError):  # a chunk of an older format: what it says
        diffs = []
        if a.get("study") != attrs["study"]:
            diffs.append(f"the study ({a.get('study')} vs {attrs['study']})")
        if "chunk" in a and int(a["chunk"]) != int(attrs["chunk"]):
            diffs.append(f"{_FLAGS['C']} ({a['chunk']} vs {attrs['chunk']})")
        if "seed" in old.coords and int(np.asarray(old["seed"])[0]) != int(seed):
            diffs.append(f"--seed ({int(np.asarray(old['seed'])[0])} vs {seed})")
        return ", ".join(diffs + ["the chunk format (no fingerprint record: a chunk of "
                                  "another jaxftc version)"])
    diffs = []
    for k in sorted(set(was) | set(now)):
        if was.get(k) == now.get(k) or k == "spec":
            continue
        if k == "scenario":
            diffs.append(_scenario_diff(was.get(k, ""), now.get(k, "")))
        elif k == "C" and was.get("devices") != now.get("devices"):
            continue  # the chunk size follows the device count (a multiple of it)
        elif k in ("seed", "C", "devices", "noise_scale", "study", "format"):
            diffs.append(f"{_FLAGS[k]} ({was.get(k)} vs {now.get(k)})")
        else:
            diffs.append(_FLAGS.get(k, k))
    if not diffs and was.get("spec") != now.get("spec"):
        diffs.append("the simulation settings (the built SimSpec)")
    return ", ".join(dict.fromkeys(diffs)) or "the study's settings"


def _load_chunk(path: Path, k: int, idx: np.ndarray, fp: str, attrs: Mapping, seed: int):
    """The finished chunk ``k`` at ``path`` when it exists and can be used, else None (and a
    :class:`ChunkRecomputedWarning` saying why it is recomputed); a chunk made with other
    arguments is refused (:class:`ResumeMismatchError`, naming them)."""
    import warnings

    from jaxftc.errors import ChunkRecomputedWarning, ResumeMismatchError

    if not path.is_file():
        return None
    try:
        ds = _read(path)
    except Exception as e:  # noqa: BLE001  (a truncated or foreign file: recomputed)
        warnings.warn(f"recomputed chunk {k}: {path} cannot be read ({type(e).__name__}: "
                      f"{str(e)[:120]})", ChunkRecomputedWarning, stacklevel=3)
        return None
    if ds.attrs.get("fingerprint") != fp:
        folder = path.parent
        raise ResumeMismatchError(
            f"{path} was made with other arguments (fingerprint mismatch: "
            f"{_mismatch(ds, attrs, seed)} differs); run with the same arguments to resume, "
            f"or delete {folder} or choose another --out to start afresh")
    why = durable.check(ds, k, idx)
    if why is not None:
        warnings.warn(f"recomputed chunk {k}: {path}: {why}", ChunkRecomputedWarning,
                      stacklevel=3)
        return None
    return ds


def _write_atomic(ds, path: Path) -> None:
    """Write ``ds`` to ``path`` via a unique temporary file beside it and a rename (multi-host:
    process 0); only a regular file (or nothing) at ``path`` is replaced."""
    from jaxftc import io

    if jax.process_index() != 0:
        return
    io.save_dataset(ds, path)


def _read(path: Path):
    import xarray as xr

    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()


def _existing_chunk(out: str | Path | None) -> int | None:
    """The chunk size recorded in the first readable finished chunk of ``<out>.chunks/``
    (None: none; a damaged chunk 0 does not hide the size the others record)."""
    if out is None:
        return None
    for path in sorted((Path(str(out) + ".chunks")).glob("chunk_*.nc"))[:8]:
        try:
            return int(_read(path).attrs["chunk"])
        except Exception:  # noqa: BLE001  (damaged: recomputed by the study; try the next)
            continue
    return None


def run_study(prep: Prepared, proto: Protocol, n: int, *, seed: int = 0, chunk: int | None = None,
              out: str | Path | None = None, max_chunks: int | None = None,
              progress: bool = False, shard: bool = True, study: str = "study",
              runner=None, to_dataset=None, fingerprint_extra: Mapping | None = None,
              kept_per_run: int | None = None, chunk_per_run: int | None = None):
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

    Another study's realisations (the GLR detector's) through the same chunks and store:
    ``runner(prep, proto, base_key, indices, shard=, progress=) -> (data, compile_s)``
    (default :func:`run_chunk`), ``to_dataset(prep, proto, data, indices, seed, attrs) ->
    Dataset`` (default the residual studies' layout) and ``fingerprint_extra`` (JSON-able,
    what else determines a chunk), ``kept_per_run`` / ``chunk_per_run`` (the numbers such a
    study keeps per realisation and those its runner returns per realisation, for the memory
    estimate :func:`jaxftc.budget.study_estimate`; default the residual studies').
    """
    from jaxftc import budget, inputs, scenarios

    n = inputs.count(n, "runs")
    seed = inputs.seed(seed, "seed")
    if chunk is not None:
        inputs.count(chunk, "chunk")
    C = chunk_size(n, chunk, out, shard)
    n_chunks = -(-n // C)

    # what the study keeps per realisation (its reductions), before anything is compiled
    if kept_per_run is None:
        kept_per_run = len(prep.channels) * (3 + 2 * len(WINDOWS)) + 2 * len(WINDOWS) + 8
    budget.check(f"{study}: {n} realisations of {prep.spec.n_steps} steps",
                 budget.study_estimate(n, prep.spec.n_steps, kept_per_run, C,
                                       kept_per_run if chunk_per_run is None
                                       else chunk_per_run),
                 "lower --runs (or split the study over several --seed values)")
    base_key = jax.random.key(seed)
    toml = scenarios.to_toml(prep.scenario)
    parts = fingerprint_parts(prep, proto, study=study, seed=seed, C=C, shard=shard,
                              extra=fingerprint_extra)
    fj = json.dumps(parts, sort_keys=True, default=str)
    fp = hashlib.sha256(fj.encode()).hexdigest()  # :func:`_fingerprint` of ``parts``
    attrs = {"study": study, "scenario_toml": toml, "jaxftc_version": __version__,
             "fingerprint": fp, "fingerprint_json": fj,
             "chunk": C, "dt": prep.spec.dt, "t_final": prep.spec.t_final}
    folder = None
    if out is not None:
        folder = Path(str(out) + ".chunks")
        if folder.exists() and not folder.is_dir():
            raise ValueError(f"--out {out}: {folder} (its chunks folder) is not a folder; "
                             "move it away or choose another --out")
        lock(out)  # this call's hold; the study's own ``with durable.locked(out)`` spans
        # run_study .. finish (the result written), so nothing between them leaves it held
        folder.mkdir(parents=True, exist_ok=True)
    try:
        parts, compile_s, t0 = [], 0.0, time.perf_counter()
        done = loaded = 0
        bar = None
        if progress and n_chunks > 1:  # one chunk: run_chunk's bar over the horizon
            from tqdm import tqdm

            bar = tqdm(total=n_chunks, unit="chunk", desc=f"{study} {n} x {prep.spec.t_final:g} s",
                       file=sys.stderr)
        for k in range(n_chunks):
            path = folder / f"chunk_{k:06d}.nc" if folder is not None else None
            idx = np.arange(k * C, (k + 1) * C)
            ds = _load_chunk(path, k, idx, fp, attrs, seed) if path is not None else None
            if ds is not None:
                parts.append(ds)
                loaded += 1
            else:
                if max_chunks is not None and done >= max_chunks:
                    if bar is not None:
                        bar.close()
                    return None, {"compile_s": compile_s, "run_s": time.perf_counter() - t0,
                                  "chunks_done": done, "chunks_loaded": loaded}
                data, cs = (runner or run_chunk)(prep, proto, base_key, idx, shard=shard,
                                                 progress=progress and n_chunks == 1)
                compile_s += cs
                ds = (describe_study(_chunk_dataset(prep, proto, data, idx, seed, attrs), prep)
                      if to_dataset is None else to_dataset(prep, proto, data, idx, seed, attrs))
                if path is not None:
                    durable.seal(ds, k, idx)
                    _write_atomic(ds, path)
                parts.append(ds)
                done += 1
            if bar is not None:
                bar.update(1)
                bar.set_postfix(realisations=min((k + 1) * C, n))
        if bar is not None:
            bar.close()
    finally:  # this call's hold of the lock (the study's with block keeps its own)
        unlock(out)
    import xarray as xr

    # class names as objects while concatenating: a chunk read back from disk and a new one
    # may hold strings of other widths ("fa1" vs "none"), and a fixed width would truncate
    parts = [p.assign_coords({"class": ("realisation", np.asarray(p["class"].values,
                                                                  dtype=object))})
             for p in parts]
    ds = xr.concat(parts, dim="realisation").isel(realisation=slice(0, n))
    ds = ds.assign_coords({"class": ("realisation", np.asarray(ds["class"].values)
                                     .astype(str))})
    ds.attrs = dict(attrs)
    if to_dataset is None:
        describe_study(ds, prep)
    timing = {"compile_s": compile_s, "run_s": time.perf_counter() - t0 - compile_s,
              "chunks_done": done, "chunks_loaded": loaded}
    return ds, timing


def finish(s: dict, ds, out: str | Path | None, t0: float, *, store: bool = True) -> dict:
    """The tail every study shares: ``wall_s`` since ``t0``; with ``store``, the summary into
    ``ds.attrs["summary_json"]`` and ``ds`` written to ``out`` (atomically) when given; the
    dataset into the summary as ``s["dataset"]``. Called inside the study's
    ``with durable.locked(out)`` block (that releases the lock)."""
    s["wall_s"] = time.perf_counter() - t0
    if store:
        ds.attrs["summary_json"] = json.dumps(_jsonable(s))
        if out is not None:
            _write_atomic(ds, Path(out))
            s["out"] = str(out)
    s["dataset"] = ds
    return s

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
