"""Study setup: settings, the prepared (fault-free) scenario, the :class:`Protocol` and the
per-realisation inputs (keys, faults, reduce windows) drawn from the realisation index alone.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxftc import io
from jaxftc._pytree import host_leaf
from jaxftc.faults import Faults, build_faults
from jaxftc.protocol import DECISION_WINDOW, TRANSIENT
from jaxftc.scenarios.built import OnBuilt
from jaxftc.simulate import CompileCache, Reductions, realisation_keys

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
    "transient": TRANSIENT,   # s, thresholds: max |r| over [transient, t_final)
    "alpha": 0.01,            # target per-run false-alarm probability
    "confidence": 0.95,       # of the Clopper-Pearson bounds
    "chunk": None,            # realisations per compiled call (None: CHUNK_PER_DEVICE per device)
    "onset": [20.0, 40.0],    # s, fault onset range (uniform)
    "horizon": 20.0,          # s after the latest onset: t_final = onset[1] + horizon
    "window": list(DECISION_WINDOW),  # s after onset, decision window
    "noise_scale": 1.1,       # confusion: sigma, dc0 and random-walk std scaled by this
    "threshold_kind": "max",  # confusion: "max" (thesis) or "far" (alpha quantile)
}
#: offset of the seed of the threshold study a confusion or detection study makes its
#: thresholds from (so its noise is not the study's)
THRESHOLD_SEED_OFFSET = 1000003


def settings(sc: Mapping, **overrides) -> dict:
    """Monte Carlo settings: :data:`DEFAULTS` < the scenario's [montecarlo] table < keywords
    that are not None."""
    from jaxftc.scenarios.loader import scenario_dict

    out = copy.deepcopy(DEFAULTS)
    mc = scenario_dict(sc).get("montecarlo") or {}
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


def study_horizon(st: Mapping, t_final: float | None, *, default_after: float | None = None
                  ) -> float:
    """The horizon of a study with faults: the run's ``t_final`` (s), ``--t-final`` when
    given, else ``onset[1] + horizon`` (``montecarlo.horizon``; ``default_after`` when the
    scenario does not set it and the caller has its own default). Refuses (ValueError, before
    anything is built) a horizon at or before which the latest onset's decision window
    ``[onset + window[0], onset + window[1])`` has not started: those runs would never see
    their fault and read as ``none``."""
    lo, hi = (float(v) for v in st["onset"])
    a, b = (float(v) for v in st["window"])
    after = float(st["horizon"]) if default_after is None else float(default_after)
    tf = hi + after if t_final is None else float(t_final)
    if hi + a >= tf:
        need = hi + b
        raise ValueError(
            f"the fault onsets reach {hi:g} s (montecarlo.onset = [{lo:g}, {hi:g}]) and the "
            f"decision window starts {a:g} s after the onset, at or after the horizon "
            f"t_final = {tf:g} s: those runs never see their fault and would all read as "
            f"'none'. Raise the horizon (--t-final {need:g} or more, or leave --t-final out: "
            f"onset[1] + montecarlo.horizon) or move the onsets earlier (--onset A:B, "
            f"montecarlo.onset)")
    return tf


def _check_study(sc: Any, out: Any, t_final: Any, **counts: Any) -> None:
    """The arguments every study takes, checked before anything is built."""
    from jaxftc import inputs
    from jaxftc.scenarios.built import BuiltScenario

    if not isinstance(sc, BuiltScenario):
        inputs.scenario(sc)
    for k, v in counts.items():
        if v is not None:
            inputs.count(v, k)
    inputs.positive(t_final, "t_final")
    inputs.writable(out, "out")


@dataclasses.dataclass(frozen=True)
class Prepared(OnBuilt):
    """A fault-free :class:`~jaxftc.scenarios.BuiltScenario` seen through its residual
    channels (:class:`~jaxftc.scenarios.Residuals`): what every study takes. Make one with
    :func:`prepare` (a scenario dict) or :meth:`Prepared.of` (a built scenario).

    Attributes:
        scenario: the scenario dict (faults removed). built: the
        :class:`~jaxftc.scenarios.BuiltScenario`. channels, elem, scale, classes,
        class_channels: those of its :class:`~jaxftc.scenarios.Residuals` (see there).
    """

    scenario: dict
    built: Any
    channels: tuple[str, ...]
    elem: np.ndarray
    scale: np.ndarray
    classes: tuple[str, ...]
    class_channels: dict

    @classmethod
    def of(cls, built, residuals=None) -> Prepared:
        """``built`` (a :class:`~jaxftc.scenarios.BuiltScenario`) seen through ``residuals``
        (default its own, :attr:`~jaxftc.scenarios.BuiltScenario.residuals`; e.g.
        :meth:`Residuals.per_fault_channel(built.channels)
        <jaxftc.scenarios.Residuals.per_fault_channel>` for a detector of the fault channels
        themselves)."""
        r = built.residuals if residuals is None else residuals
        return cls(dict(built.scenario), built, r.channels, r.elem, r.scale, r.classes,
                   r.class_channels)


def prepare(sc: Mapping | Any, *, t_final: float | None = None) -> Prepared:
    """Build ``sc`` without its faults, reducing ``rfa``/``rfs`` and watching one exceed
    element per residual channel (no trajectories).

    ``sc``: a scenario dict, or a :class:`~jaxftc.scenarios.BuiltScenario` whose plant, model
    and design are kept (:func:`~jaxftc.scenarios.loader.rebuild`: every build check runs on
    them); ``t_final`` defaults to the scenario's horizon (a built one's own)."""
    from jaxftc.scenarios.built import BuiltScenario
    from jaxftc.scenarios.loader import rebuild

    src = sc
    if isinstance(sc, BuiltScenario):
        sc = sc.scenario
        if t_final is None:
            t_final = src.spec.t_final
    sc = copy.deepcopy(dict(sc))
    sc["faults"] = []
    built = rebuild(src, scenario=sc, decimate=0, t_final=t_final, reduce=("rfa", "rfs"))
    # the watched elements come from the design; they enter the SimSpec only (one build)
    spec = dataclasses.replace(built.spec, exceed=tuple(built.residuals.exceed))
    return Prepared.of(dataclasses.replace(built, spec=spec))


def horizon(sc: Mapping | Any, t_final: float | None) -> float:
    """``t_final`` (s), else the horizon of ``sc``: a built scenario's own, a dict's
    ``sim.t_final``."""
    from jaxftc.scenarios.built import BuiltScenario
    from jaxftc.scenarios.schema import section

    if t_final is not None:
        return float(t_final)
    if isinstance(sc, BuiltScenario):
        return float(sc.spec.t_final)
    return float(section(sc, "sim")["t_final"])


def thesis_plant(prep: Prepared) -> bool:
    """Whether ``prep`` runs the thesis' AUV with its residual channels (then its tables
    are set beside the thesis'; a plant of one's own gets no thesis column)."""
    from jaxftc.plants import AUV

    return isinstance(prep.built.params.model, AUV) and tuple(prep.channels) == (
        "fa1", "fa2", "fa3", "fs1", "fs2")


def class_faults(prep: Prepared, fault_specs: Mapping[str, Mapping] | None = None) -> Faults:
    """Templates (one fault per class, ``K = len(classes)``, onset 0) for the classes of
    ``prep``; ``fault_specs`` overrides entries of :data:`DEFAULTS` per class (e.g.
    ``{"fa1": {"magnitude": 50}}``). The ``none`` class is a zero step."""
    return class_templates(prep.classes, prep.built.m, prep.built.params.design.Ds,
                           fault_specs)


def class_templates(classes, m: int, Ds, fault_specs: Mapping[str, Mapping] | None = None
                    ) -> Faults:
    """:func:`class_faults` of the classes ``classes`` of a loop with ``m`` actuator channels
    and the sensor-fault matrix ``Ds`` (n, p), without a built scenario."""
    fault_specs = fault_specs or {}
    unknown = set(fault_specs) - set(classes)
    if unknown:
        raise ValueError(f"unknown fault class(es) {sorted(unknown)}; classes: "
                         f"{list(classes)}")
    specs = []
    for c in classes:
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
    return build_faults(specs, m=m, Ds=np.asarray(Ds))


def scaled_params(params, noise_scale: float):
    """Noise standard deviation, initial current and random-walk std scaled by ``noise_scale``
    (``q_w`` by its square); the observers' nominal current ``dc_nom`` is kept."""
    if noise_scale == 1.0:
        return params
    s = float(noise_scale)
    cur = dataclasses.replace(params.current, dc0=_times(params.current.dc0, s),
                              q_w=_times(params.current.q_w, s, s))
    return dataclasses.replace(params, noise=dataclasses.replace(params.noise,
                                                                 sigma=_times(params.noise.sigma,
                                                                              s)),
                               current=cur)


def _times(x, *factors: float):
    """``x * f1 * f2 ...`` in that order: NumPy's IEEE products for a concrete array (the same
    numbers as JAX's, without compiling a one-operation program), JAX's for a tracer."""
    if isinstance(x, jax.core.Tracer):
        for f in factors:
            x = x * f
        return x
    out = np.asarray(x)
    for f in factors:
        out = out * f
    return host_leaf(out)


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
            return x.astype(dtype) if isinstance(x, np.ndarray) else jnp.asarray(x, dtype)
        return x

    return jax.tree_util.tree_map(f, tree)


@jax.jit
def _keys_and_onsets(base_key: jax.Array, idx: jax.Array, lo: jax.Array, hi: jax.Array):
    """Realisation keys (B,) and fault onsets (B,) s, uniform on [lo, hi): one program for
    the draws (eagerly, each of their operations compiled a program of its own)."""
    keys = realisation_keys(base_key, idx)
    onset = jax.vmap(lambda k: jax.random.uniform(jax.random.fold_in(k, ONSET_STREAM), (),
                                                  minval=lo, maxval=hi))(keys)
    return keys, onset


#: compiled :func:`_keys_and_onsets` per (batch shape, index and key dtypes)
_DRAWS = CompileCache(16)


def _draw(base_key: jax.Array, idx: np.ndarray, lo: float, hi: float) -> tuple:
    """``(keys, onsets, compile_s)``: :func:`_keys_and_onsets` of the indices ``idx`` (NumPy:
    no conversion program), compiled ahead of time the first time a batch shape comes
    (``compile_s`` the seconds that took, else 0)."""
    args = (base_key, idx, np.float64(lo), np.float64(hi))
    prog, compile_s = _DRAWS.get((idx.shape, str(idx.dtype), str(base_key.dtype)),
                                 lambda: _keys_and_onsets.lower(*args).compile())
    return (*prog(*args), compile_s)


def realisation_inputs(prep: Prepared, proto: Protocol, base_key: jax.Array,
                       indices: np.ndarray, timing: dict | None = None):
    """Keys (B,), batched faults (K = 1), batched reductions and the drawn onsets/class codes
    of the realisations ``indices``. Only the keys and onsets are drawn by a JAX program
    (compiled once per batch size; ``timing``, a dict, gets the seconds as ``compile_s``);
    the rest is indexing and single IEEE operations, done in NumPy (the same numbers, and
    no program to compile per operation)."""
    idx = np.asarray(indices)
    lo, hi = (float(v) for v in proto.onset)
    keys, onset, draw_s = _draw(base_key, idx, lo, hi)
    if timing is not None:
        timing["compile_s"] = timing.get("compile_s", 0.0) + draw_s
    onset = np.asarray(onset)
    names = [proto.classes[i % len(proto.classes)] for i in idx]
    code = np.array([prep.classes.index(c) for c in names], dtype=np.int32)
    f = jax.tree_util.tree_map(lambda a: np.asarray(a)[code][:, None], proto.templates)
    f = dataclasses.replace(f, onset=onset[:, None])
    if proto.factors is not None:
        fac = realisation_factors(proto, idx)
        f = dataclasses.replace(f, magnitude=f.magnitude * fac[:, None])
    a, b = (float(v) for v in proto.window)
    # window 0: the protocol's (decision) window; 1: the BEFORE_S seconds before the onset
    wins = np.stack([np.stack([onset + a, onset + b], axis=-1),
                     np.stack([np.maximum(onset - BEFORE_S, 0.0), onset], axis=-1)], axis=1)
    lv = np.asarray(proto.levels, dtype=float) / prep.scale
    B = idx.shape[0]
    red = Reductions(wins, np.broadcast_to(lv[None, :], (B, lv.shape[0])),
                     np.broadcast_to(onset[:, None], (B, lv.shape[0])))
    # a closed loop cast to another precision (cast_prepared) gets its inputs in it too
    # (a no-op in float64: the drawn values are those of the float64 draw, rounded)
    dtype = float_dtype(prep)
    f, red, onset = _cast_floating((f, red, onset), dtype)
    return keys, f, red, np.asarray(onset), code


def cast_prepared(prep: Prepared, dtype=jnp.float32) -> Prepared:
    """``prep`` with every floating leaf of its :class:`LoopParams` cast to ``dtype``; the
    studies then cast their per-realisation inputs (faults, windows, levels) to it too
    (:func:`realisation_inputs`), so the closed loop runs in ``dtype`` although x64 is on."""
    dtype = jnp.dtype(dtype)
    params = _cast_floating(prep.built.params, dtype)
    return dataclasses.replace(prep, built=dataclasses.replace(prep.built, params=params))


def noise_free(prep: Prepared) -> Prepared:
    """``prep`` without randomness: measurement-noise std and current random-walk intensity
    zero (the initial current ``dc0`` and the observers' ``dc_nom`` kept), so a run does not
    depend on its key or on the dtype of the random draws."""
    p = prep.built.params
    params = dataclasses.replace(
        p, noise=dataclasses.replace(p.noise, sigma=p.noise.sigma * 0),
        current=dataclasses.replace(p.current, q_w=p.current.q_w * 0))
    return dataclasses.replace(prep, built=dataclasses.replace(prep.built, params=params))


def _channel_class(prep: Prepared) -> list[str]:
    """The class that owns each residual channel (``fs1``, ``fs2`` -> ``fs``)."""
    return [next(c for c, chs in prep.class_channels.items() if j in chs)
            for j in range(len(prep.channels))]


def channel_units(prep: Prepared) -> list[str]:
    """Units of each residual channel: generalised force of the coordinate (N or N m) for
    ``fa``, the output's unit for ``fs`` (a position or a velocity sensor)."""
    b = prep.built
    force = io.force_units(b.units)
    Ds = np.asarray(b.params.design.Ds)
    # one fs channel per output a single sensor-fault column enters (its row's unit)
    rows = io.sensor_rows(Ds, b.units)[0] if Ds.ndim == 1 or Ds.shape[1] == 1 else []
    units = []
    for j in range(len(prep.channels)):
        if j < b.m:
            units.append(force[j] if j < len(force) else "")
        elif j - b.m < len(rows):
            units.append(rows[j - b.m][1])
        else:
            units.append("")
    return units


def _spec_of(f: Faults, i: int) -> dict:
    from jaxftc.faults import KINDS

    return {"kind": KINDS[int(np.asarray(f.kind)[i])],
            "magnitude": float(np.asarray(f.magnitude)[i]),
            "duration": float(np.asarray(f.duration)[i])}


def _jsonable(s: Mapping) -> Any:
    from jaxftc.io import jsonable

    return jsonable({k: v for k, v in s.items() if k != "dataset"})
