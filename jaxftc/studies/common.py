"""The head and tail pieces the faulty-run studies (confusion, roc, detection_vs_size) share:
their setup from the settings, the one-fault-per-class protocol and its run, and the summary
metadata of their protocol."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from jaxftc.studies.engine import run_study
from jaxftc.studies.setup import (
    Prepared,
    Protocol,
    _spec_of,
    class_faults,
    prepare,
    study_horizon,
)


def faulty_setup(sc: Mapping, st: Mapping, t_final: float | None,
                 fault_specs: Mapping[str, Mapping] | None, prep: Prepared | None,
                 thr: Mapping[str, float] | None = None):
    """``(fault specs, onset lo, onset hi, prepared)`` of a faulty-run study: the fault specs
    of the [montecarlo] table updated by ``fault_specs``, the onset range, the horizon
    ``t_final`` (default ``onset[1] + horizon``) and the scenario prepared for it; with
    ``thr``, every channel must have a threshold."""
    fspecs = dict(st.get("faults", {}) or {})
    fspecs.update(fault_specs or {})
    lo, hi = (float(v) for v in st["onset"])
    if not 0 <= lo <= hi:
        raise ValueError(f"onset range must satisfy 0 <= lo <= hi, got {st['onset']}")
    tf = study_horizon(st, t_final)
    prep = prep or prepare(sc, t_final=tf)
    if thr is not None:
        missing = set(prep.channels) - set(thr)
        if missing:
            raise ValueError(f"thresholds missing for channel(s) {sorted(missing)}")
    return fspecs, lo, hi, prep


def class_protocol(prep: Prepared, st: Mapping, fspecs: Mapping[str, Mapping], lo: float,
                   hi: float, levels: np.ndarray, *, faulty_only: bool = False,
                   noise_scale: float | None = None,
                   factors: Sequence[float] | None = None) -> Protocol:
    """The protocol of a study with one fault per class (every class of ``prep``, ``none``
    included, or only the faulty ones with ``faulty_only``): the class templates of
    ``fspecs``, onsets uniform in ``[lo, hi]``, the settings' decision window, the noise scale
    (default the settings'), exceed ``levels`` (c,) per channel and the fault-size
    ``factors`` (:class:`Protocol`; None: the class' magnitude)."""
    classes = tuple(c for c in prep.classes if c != "none") if faulty_only else prep.classes
    return Protocol(classes=classes, templates=class_faults(prep, fspecs),
                    onset=(lo, hi), window=tuple(float(v) for v in st["window"]),
                    levels=levels,
                    noise_scale=float(st["noise_scale"] if noise_scale is None
                                      else noise_scale),
                    factors=None if factors is None else tuple(factors))


def run_per_class(prep: Prepared, proto: Protocol, runs_per_class: int, st: Mapping,
                  study: str, **kw):
    """:func:`~jaxftc.studies.engine.run_study` of ``runs_per_class`` runs of each class of
    ``proto`` (chunk size from the settings ``st``); ``kw``: ``seed, out, max_chunks,
    progress, shard``. Returns ``(dataset or None if interrupted, timing)``."""
    return run_study(prep, proto, runs_per_class * len(proto.classes), chunk=st["chunk"],
                     study=study, **kw)


def protocol_meta(prep: Prepared, proto: Protocol, seed: int, runs: tuple[str, int], *,
                  t_final: float | None = None) -> dict:
    """The summary keys of a faulty-run study's protocol, in the order of its JSON output:
    ``scenario, seed, runs_per_...`` (``runs``: name and value), ``dt, t_final`` (default the
    prepared horizon), ``onset_range, window, noise_scale``."""
    return {"scenario": prep.scenario.get("name", ""), "seed": seed, runs[0]: runs[1],
            "dt": prep.spec.dt, "t_final": prep.spec.t_final if t_final is None else t_final,
            "onset_range": list(proto.onset), "window": list(proto.window),
            "noise_scale": proto.noise_scale}


def faults_meta(prep: Prepared, proto: Protocol, classes: Sequence[str]) -> dict:
    """``{class: {kind, magnitude, duration}}`` of the protocol's fault templates."""
    return {c: _spec_of(proto.templates, prep.classes.index(c)) for c in classes}
