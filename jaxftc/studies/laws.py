"""The comparison of control laws as a study (issue 30 item 3): tracking and control effort
per fault class and law, with common random numbers.

A law is *data* (:class:`Law`): a name, the scenario tables it copies from another scenario
(``tables_from``, e.g. the ``[loop]`` and ``[glr]`` tables of ``thesis-ch3-noise-active``) and
scenario overrides (``overrides``, a nested dict merged on top), so the study's scenario
(its plant, noise, current, faults) is every law's and only the loop differs. The built-in
variants are :data:`LAWS`; :data:`DEFAULT_LAWS` names the ones a study runs by default, a
variant that cannot run on this installation (:meth:`Law.unavailable`: the observer it needs
is not registered) skipped with a note. A variant named explicitly must run.

Protocol: the fault classes, templates and onsets of ``jaxftc confusion``
(:func:`~jaxftc.studies.common.class_protocol`, :func:`~jaxftc.studies.setup.class_faults`),
at the scenario's stated noise (``noise_scale`` 1 by default) over the scenario's horizon.
Realisation ``i`` draws its key, fault onset and class from ``i`` alone
(:func:`~jaxftc.studies.setup.realisation_inputs`) and every law runs it with the same key,
fault and onset: the noise, current and fault draws are identical across laws, so the
differences are paired. Per realisation and law the running reductions of the scan (no
trajectories) give the tracking RMS of ``e`` per coordinate and the control RMS of ``tau``
over the last :data:`TAIL` of the horizon, ``[(1 - TAIL) t_final, t_final)``, and ``ok``
(NaN/divergence: excluded from the means and counted, :mod:`jaxftc.studies.laws_report`).

Durability: one chunk holds every law's runs of its realisations, written through the
studies' engine (:func:`~jaxftc.studies.engine.run_study`: ``<out>.chunks/``, fingerprint,
lock, resume).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from jaxftc import io
from jaxftc.studies import durable
from jaxftc.studies.common import class_protocol, faults_meta, faulty_setup, protocol_meta
from jaxftc.studies.engine import finish
from jaxftc.studies.setup import (
    Prepared,
    Protocol,
    _check_study,
    float_dtype,
    horizon,
    realisation_inputs,
    scaled_params,
    settings,
)

#: the fraction of the horizon at its end over which the RMS are taken (the last 20 %)
TAIL = 0.2


@dataclasses.dataclass(frozen=True)
class Law:
    """One law variant of the study, as data.

    Attributes:
        name: the variant's name (a column of the tables, ``law`` coordinate of the dataset).
        overrides: nested scenario tables merged on top of the study's scenario (after
            ``tables_from``), e.g. ``{"loop": {"controller": "pd", "observers": False}}``.
        tables_from: a scenario (built-in name or .toml path) whose ``tables`` are merged
            over the study's scenario, key by key (None: none).
        tables: the tables taken from ``tables_from``; an entry ``"table.key"`` takes that
            key only (``"gains.K0"``: the PD gains of a tuned loop, the study's other gains
            kept).
        observer: the observer kind the variant needs registered
            (:data:`jaxftc.registry.OBSERVERS`; None: none beyond the built-ins).
        description: one line for the docs and the tables.
    """

    name: str
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    tables_from: str | None = None
    tables: tuple[str, ...] = ("loop", "glr", "controller", "observer")
    observer: str | None = None
    description: str = ""

    def unavailable(self) -> str | None:
        """Why this variant cannot run here (None: it can): its observer is not registered
        or its ``tables_from`` scenario does not exist."""
        from jaxftc import scenarios
        from jaxftc.registry import OBSERVERS

        if self.observer is not None and self.observer not in OBSERVERS:
            return (f"law {self.name!r} needs the observer {self.observer!r}, which is not "
                    f"registered (registered: {OBSERVERS.names()})")
        if self.tables_from is not None:
            try:
                scenarios.load(self.tables_from)
            except (OSError, ValueError) as e:
                return f"law {self.name!r} copies the loop of {self.tables_from!r}: {e}"
        return None

    def scenario(self, sc: Mapping) -> dict:
        """The study's scenario ``sc`` with this variant's loop: ``tables_from``'s tables,
        then ``overrides``; validated."""
        from jaxftc import scenarios

        out = dict(sc)
        if self.tables_from is not None:  # merged key by key: the study's other keys stay
            src = scenarios.load(self.tables_from)
            picked: dict = {}
            for t in self.tables:
                tab, _, key = t.partition(".")
                if key and key in src.get(tab, {}):
                    picked = scenarios.merge(picked, {tab: {key: src[tab][key]}})
                elif not key and tab in src:
                    picked = scenarios.merge(picked, {tab: src[tab]})
            out = scenarios.merge(out, picked)
        out = scenarios.merge(out, self.overrides)
        scenarios.schema.validate(out)
        return out

    def meta(self) -> dict:
        """The variant as JSON data (the summary, the chunk fingerprint)."""
        return {"name": self.name, "overrides": dict(self.overrides),
                "tables_from": self.tables_from,
                "tables": list(self.tables) if self.tables_from else [],
                "observer": self.observer, "description": self.description}


#: the built-in variants (a study takes these by name, or :class:`Law` objects of one's own)
LAWS: dict[str, Law] = {law.name: law for law in (
    Law("pd", {"loop": {"controller": "pd", "observers": False}},
        description="inverse-dynamics PD on the raw measurement, no observers"),
    Law("noreconf", {"loop": {"controller": "noreconf", "observers": True}},
        description="the same law, the sliding-mode observers running but not used"),
    Law("ftc1", {"loop": {"controller": "ftc1", "observers": True,
                          "actuator_observer": "smo"}},
        description="the thesis' FTC1 on the sliding-mode observers' estimates"),
    Law("active", {}, tables_from="thesis-ch3-noise-active", observer="glr",
        description="FTC on the EKF + GLR bank with accommodation (the loop of "
                    "thesis-ch3-noise-active)"),
    Law("active-tuned", {}, tables_from="thesis-ch3-noise-active-tuned",
        tables=("loop", "glr", "controller", "observer", "gains.K0", "gains.K1"),
        observer="glr",
        description="the active loop with the PD gains K0, K1 tuned for it at the thesis' "
                    "noise (thesis-ch3-noise-active-tuned, docs/active.md)"),
    Law("active-yaw", {}, tables_from="thesis-ch3-noise-active-yaw",
        tables=("loop", "glr", "controller", "observer", "gains.K0", "gains.K1"),
        observer="glr",
        description="the active loop with a yaw disturbance random walk in its filter, its "
                    "disturbance estimate cancelled, stiffer x, y gains "
                    "(thesis-ch3-noise-active-yaw, docs/active.md)"),
    Law("active-blend", {}, tables_from="thesis-ch3-noise-active-blend",
        tables=("loop", "glr", "controller", "observer", "gains.K0", "gains.K1"),
        observer="glr",
        description="active-yaw with a companion filter without the yaw walk, whose "
                    "estimate the law takes until the yaw disturbance estimate is large "
                    "(thesis-ch3-noise-active-blend, docs/active.md)"),
)}
#: the variants a study runs when none are named (an unavailable one skipped with a note)
DEFAULT_LAWS = ("pd", "noreconf", "ftc1", "active")


def resolve_laws(laws: Sequence[str | Law] | str | None, *, skip_unavailable: bool = False
                 ) -> tuple[list[Law], dict[str, str]]:
    """``(variants, skipped)``: the variants of ``laws`` (names of :data:`LAWS`, or
    :class:`Law` objects; a comma-separated string; None: :data:`DEFAULT_LAWS`). A variant
    that cannot run here (:meth:`Law.unavailable`) is left out and listed in ``skipped``
    {name: why} for the default list or with ``skip_unavailable`` (a sweep file's list),
    else refused; an unknown or repeated name, or no variant left, is refused
    (ValueError)."""
    default = laws is None or skip_unavailable
    if isinstance(laws, str):
        laws = [p.strip() for p in laws.split(",") if p.strip()]
    items = list(DEFAULT_LAWS if laws is None else laws)
    out, skipped = [], {}
    for it in items:
        if isinstance(it, Law):
            law = it
        elif isinstance(it, str) and it in LAWS:
            law = LAWS[it]
        else:
            raise ValueError(f"unknown law {it!r}; the built-in laws are {sorted(LAWS)} "
                             "(or pass jaxftc.studies.laws.Law objects)")
        why = law.unavailable()
        if why is not None:
            if default:
                skipped[law.name] = why
                continue
            raise ValueError(f"{why}; leave {law.name!r} out of --laws (the default list "
                             "skips it)")
        out.append(law)
    names = [law.name for law in out]
    if len(set(names)) != len(names):
        raise ValueError(f"--laws names a law twice: {names}")
    if not out:
        raise ValueError("no law to run: give at least one of " + str(sorted(LAWS)))
    return out, skipped


@dataclasses.dataclass(frozen=True)
class LawRun:
    """One variant prepared for the study's horizon: its built scenario, its parameters with
    the study's noise scale and the slices of ``e`` and ``tau`` in the reduced vector."""

    law: Law
    built: Any
    params: Any
    e: slice
    tau: slice


def prepare_laws(prep: Prepared, variants: Sequence[Law], noise_scale: float) -> list[LawRun]:
    """Build every variant on the study's (fault-free) scenario over its horizon, reducing
    ``e`` and ``tau`` only (no trajectories, no exceed watches)."""
    from jaxftc import scenarios
    from jaxftc.simulate import signal_slices

    runs = []
    for law in variants:
        sc = law.scenario(prep.scenario)
        b = scenarios.build(sc, record=(), reduce=("e", "tau"), exceed=(), decimate=0,
                            t_final=prep.spec.t_final)
        params = scaled_params(b.params, noise_scale)
        sl = signal_slices(params, ("e", "tau"))
        runs.append(LawRun(law, b, params, sl["e"], sl["tau"]))
    return runs


def tail_reductions(t_final: float, B: int, dtype):
    """Batched :class:`~jaxftc.simulate.Reductions` of the study: one window
    ``[(1 - TAIL) t_final, t_final + 1)`` per realisation, no exceed levels."""
    from jaxftc._pytree import host_leaf
    from jaxftc.simulate import Reductions

    w = np.broadcast_to(np.array([[(1.0 - TAIL) * t_final, t_final + 1.0]], dtype=dtype),
                        (B, 1, 2))
    z = np.zeros((B, 0), dtype=dtype)
    return Reductions(host_leaf(np.array(w)), host_leaf(z), host_leaf(z.copy()))


def run_laws_chunk(prep: Prepared, proto: Protocol, lruns: Sequence[LawRun], base_key,
                   indices: np.ndarray, *, shard: bool = True,
                   progress: bool = False) -> tuple[dict, float]:
    """Realisations ``indices`` under every law (the same keys, faults and onsets: common
    random numbers). Returns ``({"tracking_rms": (B, L, m), "control_rms": (B, L, m), "ok":
    (B, L), "accommodated": (B, L), "onset": (B,), "code": (B,)}, compile_s)``;
    ``accommodated``: the hypotheses a law's ``glr`` observer confirmed (and accommodated) at
    least once in the run, NaN for a law without it. The observer (``jaxftc.detectors``, a
    layer above the studies) carries its configuration on its ``sample`` function, and the
    configuration's ``confirmed(obs)`` reads them from the final state
    (``GLRObserverConfig.confirmed``)."""
    import jax

    from jaxftc.simulate.batch import run_batch

    timing: dict = {}
    keys, f, _, onset, code = realisation_inputs(prep, proto, base_key, indices, timing)
    B = len(indices)
    red = tail_reductions(prep.spec.t_final, B, float_dtype(prep))
    trk, ctl, ok, acc = [], [], [], []
    compile_s = timing.get("compile_s", 0.0)
    for lr in lruns:
        params = dataclasses.replace(lr.params, faults=f)
        pa = jax.tree_util.tree_map(lambda _: None, lr.params)
        pa = dataclasses.replace(pa, faults=0)
        res, t = run_batch(params, keys, lr.built.spec, red, params_axes=pa, red_axes=0,
                           chunks=20 if progress else 1, progress=progress, shard=shard)
        compile_s += t["compile_s"]
        sq = np.asarray(res.sumsq)[:, 0, :]
        cnt = np.maximum(np.asarray(res.count)[:, 0], 1)[:, None]
        rms = np.sqrt(sq / cnt)
        good = np.asarray(res.ok).astype(bool) & np.all(np.isfinite(rms), axis=1)
        trk.append(rms[:, lr.e])
        ctl.append(rms[:, lr.tau])
        ok.append(good)
        cfg = getattr(lr.built.spec.loop.observer.sample, "cfg", None)
        acc.append(cfg.confirmed(res.final.obs).sum(axis=-1).astype(float)
                   if callable(getattr(cfg, "confirmed", None)) else np.full(B, np.nan))
    data = {"tracking_rms": np.stack(trk, axis=1), "control_rms": np.stack(ctl, axis=1),
            "ok": np.stack(ok, axis=1), "accommodated": np.stack(acc, axis=1),
            "onset": np.asarray(onset), "code": code}
    return data, compile_s


#: (long_name, units) of the law study's variables and coordinates
LAW_ATTRS: dict[str, tuple[str, str]] = {
    "tracking_rms": ("RMS of the tracking error e = q - q_d over the last 20 % of the "
                     "horizon", "{coord}"),
    "control_rms": ("RMS of the control input tau over the last 20 % of the horizon",
                    "{force}"),
    "ok": ("the law's run finished without NaN or divergence (1) or not (0)", "1"),
    "accommodated": ("fault hypotheses the law's glr observer confirmed and accommodated at "
                     "least once in the run (NaN: the law does not accommodate)", "1"),
    "realisation": ("realisation index i (key fold_in(key(seed), i), the same for every law)",
                    "1"),
    "law": ("control law variant", "1"),
    "coord": ("generalised coordinate", "1"),
    "input": ("control input", "1"),
    "class": ("fault class of the realisation", "1"),
    "onset": ("fault onset", "s"),
    "magnitude": ("fault magnitude (a force for fa classes, the sensor's unit for fs)", "1"),
    "seed": ("random seed of the study", "1"),
}


def _units(prep: Prepared) -> dict:
    return {"coord": [u or "1" for u in prep.built.units],
            "force": io.force_units(prep.built.units)}


def law_dataset(prep: Prepared, proto: Protocol, lruns: Sequence[LawRun], data: dict,
                indices: np.ndarray, seed: int, attrs: dict):
    """The chunk's :class:`xarray.Dataset`: dims ``realisation``, ``law``, ``coord``,
    ``input``; coordinates ``class``, ``onset``, ``magnitude``, ``seed``."""
    import xarray as xr

    coords = list(prep.built.coords)
    m = len(coords)
    cls = np.array([prep.classes[c] for c in data["code"]], dtype=object).astype(str)
    mags = np.asarray(proto.templates.magnitude)[data["code"]].reshape(len(indices), -1)[:, 0]
    ds = xr.Dataset(
        {"tracking_rms": (("realisation", "law", "coord"), data["tracking_rms"]),
         "control_rms": (("realisation", "law", "input"), data["control_rms"]),
         "ok": (("realisation", "law"), data["ok"].astype(np.int8)),
         "accommodated": (("realisation", "law"), data["accommodated"])},
        coords={"realisation": np.asarray(indices, dtype=np.int64),
                "law": [lr.law.name for lr in lruns], "coord": coords,
                "input": [f"tau{i + 1}" for i in range(m)],
                "class": ("realisation", cls), "onset": ("realisation", data["onset"]),
                "magnitude": ("realisation", mags),
                "seed": ("realisation", np.full(len(indices), seed, dtype=np.int64))},
        attrs=dict(attrs))
    ds.attrs.setdefault("Conventions", "CF-1.8")
    return io.describe(ds, LAW_ATTRS, _units(prep))


def compare_laws(sc: Mapping, runs_per_class: int, *,
                 laws: Sequence[str | Law] | str | None = None, seed: int = 0,
                 chunk: int | None = None, out: str | Path | None = None,
                 t_final: float | None = None,
                 fault_specs: Mapping[str, Mapping] | None = None,
                 onset: Sequence[float] | None = None, noise_scale: float = 1.0,
                 classes: Sequence[str] | str | None = None, skip_unavailable: bool = False,
                 reference: str | None = None, confidence: float | None = None,
                 max_chunks: int | None = None, progress: bool = False, shard: bool = True,
                 prep: Prepared | None = None) -> dict:
    """The law comparison: ``runs_per_class`` realisations of each fault class of ``sc``
    (those of ``jaxftc confusion``) under every law of ``laws`` (:func:`resolve_laws`;
    default :data:`DEFAULT_LAWS`), the same draws for every law.

    ``classes``: a subset of the scenario's classes, in that order (default all).
    ``t_final``: the horizon (default the scenario's ``sim.t_final``); the RMS window
    ``[(1 - TAIL) t_final, t_final)`` must start after the latest onset (``onset``, default
    ``montecarlo.onset``). ``skip_unavailable``: leave out (and list in ``skipped``) named
    laws that cannot run here instead of refusing them. ``noise_scale``: noise and current
    scale (default 1: the stated noise). ``reference``: the law the paired ratios divide by
    (default ``active`` when it runs, else the last law). Returns the summary
    (:func:`~jaxftc.studies.laws_report.summarize_laws`) with ``dataset``; interrupted
    (``max_chunks``): ``{"interrupted": True, ...}``.
    """
    from jaxftc import inputs, scenarios
    from jaxftc.studies.engine import run_study
    from jaxftc.studies.laws_report import summarize_laws

    t0 = time.perf_counter()
    _check_study(sc, out, t_final, runs_per_class=runs_per_class)
    inputs.real(noise_scale, "noise_scale", lo=0.0)
    variants, skipped = resolve_laws(laws, skip_unavailable=skip_unavailable)
    names = [v.name for v in variants]
    if reference in skipped:  # a sweep file's reference that cannot run here: the default
        reference = None
    if reference is not None and reference not in names:
        raise ValueError(f"reference law {reference!r} is not among the laws run {names}")
    st = settings(sc, chunk=chunk, onset=None if onset is None else list(onset))
    if confidence is not None:
        st["confidence"] = inputs.probability(confidence, "confidence", allow_none=False)
    tf = horizon(sc, t_final)
    hi = float(st["onset"][1])
    if not (1.0 - TAIL) * tf > hi:
        raise ValueError(
            f"the RMS window [{(1 - TAIL) * tf:g}, {tf:g}) s (the last 20 % of t_final = "
            f"{tf:g} s) starts before the latest fault onset {hi:g} s (montecarlo.onset): "
            f"raise the horizon (--t-final {math.ceil(hi / (1 - TAIL)) + 1:g} or more) or "
            "move the onsets earlier (--onset A:B)")
    # no decision window here (the RMS window is the tail): a fixed one, so the window check
    # of the isolation studies (its start before the horizon) holds by the check above
    st["window"] = [0.0, 1.0]
    fspecs, lo, hi, prep = faulty_setup(sc, st, tf, fault_specs, prep)
    proto = class_protocol(prep, st, fspecs, lo, hi, np.full(len(prep.channels), np.inf),
                           noise_scale=noise_scale)
    if classes is not None:
        if isinstance(classes, str):
            classes = [c.strip() for c in classes.split(",") if c.strip()]
        bad = [c for c in classes if c not in prep.classes]
        if bad or not classes or len(set(classes)) != len(classes):
            raise ValueError(f"classes must be distinct fault classes of the scenario "
                             f"{list(prep.classes)}, got {list(classes)}")
        proto = dataclasses.replace(proto, classes=tuple(classes))
    lruns = prepare_laws(prep, variants, float(noise_scale))
    extra = {"laws": [v.meta() for v in variants], "tail": TAIL,
             "law_scenarios": [scenarios.to_toml(lr.built.scenario) for lr in lruns]}

    def runner(p, pr, key, idx, shard=True, progress=False):
        return run_laws_chunk(p, pr, lruns, key, idx, shard=shard, progress=progress)

    def to_ds(p, pr, data, idx, sd, attrs):
        return law_dataset(p, pr, lruns, data, idx, sd, attrs)

    with durable.locked(out):  # released however the study ends
        ds, timing = run_study(prep, proto, runs_per_class * len(proto.classes), seed=seed,
                               chunk=st["chunk"], out=out, max_chunks=max_chunks,
                               progress=progress, shard=shard, study="laws", runner=runner,
                               to_dataset=to_ds, fingerprint_extra=extra)
        if ds is None:
            return {"interrupted": True, "skipped": skipped, **timing}
        ref = reference or ("active" if "active" in names else names[-1])
        s = summarize_laws(ds, reference=ref, confidence=float(st["confidence"]))
        meta = protocol_meta(prep, proto, seed, ("runs_per_class", runs_per_class))
        meta.pop("window")  # no decision window here
        s.update({**meta, "rms_window": [(1.0 - TAIL) * tf, tf],
                  "laws": [v.meta() for v in variants], "skipped": skipped,
                  "faults": faults_meta(prep, proto, proto.classes), **timing})
        n_pairs = len(ds["realisation"]) * len(names)
        s["run_s_per_realisation_law"] = timing["run_s"] / max(n_pairs, 1)
        return finish(s, ds, out, t0)
