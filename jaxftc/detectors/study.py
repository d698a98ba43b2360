"""Threshold and isolation studies of the EKF + GLR detector (the realisations of
:func:`jaxftc.studies.confusion`: same classes, onsets, fault sizes, noise scale, decision
window and seeds).

Variants: statistic ``glr`` (unknown size, ``d^2/C``) or ``llr`` (known size), each with
thresholds in two senses:

- ``decision``: the statistic at the decision time ``onset + window[1]`` (the last sample at or
  before it); thresholds from fault-free runs at decision times on a 1 s grid over the
  decisions' range, the false-alarm rate checked at each run's own drawn decision time.
- ``run``: the maximum of the statistic over the whole run after ``transient`` (continuous
  monitoring); in a confusion run, its maximum over the decision window ``[onset + a, onset +
  b)`` against that threshold.

Per variant the thresholds ``T_h`` share one tail probability chosen so that the fraction of
fault-free decisions (runs) where *any* hypothesis exceeds is ``alpha`` (joint calibration).
Decision: the hypothesis with the largest exceedance ``stat_h - T_h`` (log-likelihood
units), ``none`` when no ``stat_h > T_h``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import numpy as np

from jaxftc import studies as mc
from jaxftc.detectors import run as R
from jaxftc.detectors.active import ACTIVE_KEYS
from jaxftc.detectors.settings import DEFAULTS, hypotheses_from_faults
from jaxftc.studies import durable

STATS = ("glr", "llr")
MODES = ("decision", "run")
VARIANTS = tuple(f"{s}_{m}" for s in STATS for m in MODES)


@dataclasses.dataclass(frozen=True)
class Setup:
    """A prepared scenario with its detector.

    Attributes: prep (:class:`jaxftc.studies.Prepared`), templates (class faults),
    hyps (GLR hypotheses, one per faulty class), ep (EKF numbers), ds (static spec).
    """

    prep: Any
    templates: Any
    hyps: tuple
    ep: Any
    ds: R.DetectorSpec

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(h.name for h in self.hyps)

    @property
    def Ts(self) -> float:
        return self.ds.ekf.Ts


def setup(sc: Mapping | Any, t_final: float, *, fault_specs: Mapping | None = None,
          hypotheses: Sequence[str] | None = None, enabled: bool = True,
          ref_age_s: float = 15.0, **detector) -> Setup:
    """Prepare ``sc`` (a scenario dict or a :class:`~jaxftc.scenarios.BuiltScenario`, whose
    plant, model and design are kept; faults removed) over ``t_final`` with the detector (keywords of
    :data:`jaxftc.detectors.settings.DEFAULTS`, e.g. ``window_s``)."""
    prep = mc.prepare(sc, t_final=t_final)
    fspecs = dict(mc.settings(sc).get("faults") or {})
    fspecs.update(fault_specs or {})
    tmpl = mc.class_faults(prep, fspecs)
    hyps = R.select(hypotheses_from_faults(prep.classes, tmpl), hypotheses)
    p = prep.built.params
    win = detector.pop("window_s", DEFAULTS["window_s"])
    sub = detector.pop("substeps", DEFAULTS["substeps"])
    stride = detector.pop("stride", DEFAULTS["stride"])
    ep = R.make_params(p, prep.spec, **detector)
    ds = R.make_spec(p, prep.spec, hyps, window_s=win, substeps=sub, enabled=enabled,
                     t_final=t_final, ref_age_s=ref_age_s, stride=stride)
    return Setup(prep, tmpl, hyps, ep, ds)


def run(su: Setup, proto: mc.Protocol, n: int, *, seed: int = 0, chunk: int = 100,
        fields: Sequence[str] = ("glr", "llr", "C_ref", "nis")) -> dict:
    """Realisations ``0 .. n-1`` of ``proto`` (montecarlo's keys, classes and onsets) in
    chunks of equal shape. Returns ``{field: (n, nb, H) or (n, nb)}``, ``onset`` (n,) s,
    ``code`` (n,) class index, ``ok`` (n,), ``compile_s``, ``run_s``."""
    if n < 1:
        raise ValueError(f"need at least one realisation, got {n}")
    C = min(int(chunk), int(n))
    base = jax.random.key(seed)
    params = mc.scaled_params(su.prep.built.params, proto.noise_scale)
    pa = dataclasses.replace(jax.tree_util.tree_map(lambda _: None, params), faults=0)
    parts: dict[str, list] = {}
    cs = rs = 0.0
    for k in range(-(-n // C)):
        idx = np.arange(k * C, (k + 1) * C)
        keys, f, _, onset, code = mc.realisation_inputs(su.prep, proto, base, idx)
        out, c1, r1 = R.run_batch(dataclasses.replace(params, faults=f), su.ep, keys, su.ds,
                                  pa)
        cs, rs = cs + c1, rs + r1
        for name in (*fields, "ok"):
            parts.setdefault(name, []).append(out[name])
        parts.setdefault("onset", []).append(np.asarray(onset))
        parts.setdefault("code", []).append(np.asarray(code))
    res = {k: np.concatenate(v)[:n] for k, v in parts.items()}
    res.update(compile_s=cs, run_s=rs)
    return res


def _k_dec(t: np.ndarray, Ts: float, nb: int) -> np.ndarray:
    """Index of the last sample at or before the times ``t`` (s)."""
    return np.clip(np.floor(np.asarray(t) / Ts + 1e-9).astype(int), 0, nb - 1)


def joint_thresholds(S: np.ndarray, alpha: float) -> tuple[np.ndarray, float]:
    """Thresholds (H,) from fault-free statistics ``S`` (N, H): each the ``1 - beta``
    quantile of its column, with the largest common ``beta`` for which the fraction of rows
    where any column exceeds its threshold is at most ``alpha``. Returns ``(T, beta)``."""
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    S = np.asarray(S, float)

    def thr(beta):
        return np.array([np.quantile(S[:, h], 1.0 - beta, method="inverted_cdf")
                         for h in range(S.shape[1])])

    def rate(beta):
        return float(np.mean(np.any(S > thr(beta)[None, :], axis=1)))

    lo, hi = alpha / S.shape[1] / 10, alpha
    if rate(hi) <= alpha:
        return thr(hi), hi
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if rate(mid) <= alpha else (lo, mid)
    return thr(lo), lo


def _fa_summary(S: np.ndarray, T: np.ndarray, confidence: float) -> dict:
    k = int(np.sum(np.any(S > T[None, :], axis=1)))
    n = int(S.shape[0])
    return {"exceed": k, "n": n, "rate": k / n if n else math.nan,
            "ci": list(mc.clopper_pearson(k, n, confidence)),
            "upper": mc.clopper_pearson_upper(k, n, confidence)}


def threshold_stats(su: Setup, res: dict, *, onset: Sequence[float], window: Sequence[float],
                    transient: float) -> dict:
    """Fault-free samples of every variant: ``{variant: (N, H)}`` for calibration
    (``decision``: a 1 s grid over ``[onset[0] + b, onset[1] + b]``; ``run``: the per-run
    maxima after ``transient``) and ``{variant + "_own": (n, H)}`` at each run's own
    decision time (its drawn onset + b)."""
    nb = su.ds.n_blocks
    ok = res["ok"].astype(bool)
    b = float(window[1])
    grid = np.arange(float(onset[0]) + b, float(onset[1]) + b + 1e-9, 1.0)
    kg = _k_dec(grid, su.Ts, nb)
    kown = _k_dec(res["onset"] + b, su.Ts, nb)
    k0 = int(math.ceil(transient / su.Ts - 1e-9))
    out = {}
    for s in STATS:
        X = res[s][ok]  # (n, nb, H)
        out[f"{s}_decision"] = X[:, kg, :].reshape(-1, X.shape[-1])
        out[f"{s}_decision_own"] = X[np.arange(X.shape[0]), kown[ok], :]
        out[f"{s}_run"] = X[:, k0:, :].max(axis=1)
        out[f"{s}_run_own"] = out[f"{s}_run"]
    return out


def thresholds(sc: Mapping, runs: int, *, seed: int = 0, alpha: float = 0.01,
               confidence: float = 0.95, chunk: int = 100, su: Setup | None = None,
               threshold_noise_scale: float = 1.0, out: str | None = None,
               max_chunks: int | None = None, shard: bool = True, **kw) -> dict | None:
    """Thresholds of every variant from ``runs`` fault-free runs at the nominal noise (times
    ``threshold_noise_scale``: 1 as in :func:`jaxftc.studies.confusion`).

    With ``out`` (FILE.nc) the runs go to ``FILE.nc.chunks/`` as they finish (a re-run with
    the same arguments resumes, :mod:`jaxftc.detectors.store`) and the per-run statistics with
    the summary (``summary_json``) to ``FILE.nc``; ``max_chunks`` stops after that many new
    chunks (returns None: a stand-in for an interruption).

    Returns ``{"thresholds": {variant: {hyp: T}}, "beta": {variant: tail}, "far": {variant:
    {exceed, n, rate, ci, upper}} (at the runs' own decision times / over the run),
    "far_pooled", "runs", "nan_runs", "compile_s", "run_s", "wall_s", "settings", "dataset",
    "chunks_done", "chunks_loaded"}``."""
    from jaxftc.detectors import store
    from jaxftc.studies.engine import finish

    t0 = time.perf_counter()
    st = _study_settings(sc, **kw)
    su = su or setup(sc, st["t_final"], **st["detector"])
    proto = mc.Protocol(classes=("none",), templates=su.templates, onset=tuple(st["onset"]),
                        window=tuple(st["window"]), levels=np.full(len(su.prep.channels),
                                                                   np.inf),
                        noise_scale=float(threshold_noise_scale))
    with durable.locked(out):  # released however the study ends
        res, ds, timing = store.run(su, proto, runs, seed=seed, chunk=chunk, out=out,
                                    max_chunks=max_chunks, shard=shard, study="glr-thresholds")
        if res is None:
            return None
        s = {**summarize_thresholds(su, res, alpha=alpha, confidence=confidence, **st["proto"]),
             "detector": "glr", "scenario": su.prep.scenario.get("name", ""), "runs": runs, "nan_runs": int((~res["ok"].astype(bool)).sum()),
             "compile_s": res["compile_s"], "run_s": res["run_s"], "settings": st, "seed": seed,
             "noise_scale": float(threshold_noise_scale), "chunks_done": timing["chunks_done"],
             "chunks_loaded": timing["chunks_loaded"]}
        return finish(s, ds, out, t0)


def summarize_thresholds(su: Setup, res: dict, *, alpha: float, confidence: float,
                         onset, window, transient) -> dict:
    """Joint thresholds per variant and their false-alarm rates (see :func:`thresholds`)."""
    S = threshold_stats(su, res, onset=onset, window=window, transient=transient)
    thr, beta, far, pooled = {}, {}, {}, {}
    for v in VARIANTS:
        T, bt = joint_thresholds(S[v], alpha)
        thr[v] = dict(zip(su.names, T.tolist(), strict=True))
        beta[v] = bt
        far[v] = _fa_summary(S[v + "_own"], T, confidence)
        pooled[v] = _fa_summary(S[v], T, confidence)
    return {"thresholds": thr, "beta": beta, "far": far, "far_pooled": pooled,
            "alpha": alpha, "confidence": confidence, "hypotheses": list(su.names)}


def false_alarm_check(su: Setup, res: dict, thr: Mapping, *, confidence: float = 0.95,
                      onset, window, transient) -> dict:
    """False-alarm rates of given thresholds on other (fresh) fault-free runs."""
    S = threshold_stats(su, res, onset=onset, window=window, transient=transient)
    return {v: _fa_summary(S[v + "_own"], np.array([thr[v][h] for h in su.names]), confidence)
            for v in VARIANTS}


#: expected exceedances of the false-alarm target a default threshold study holds
THRESHOLD_EXCEEDANCES = 10


def default_thresholds_runs(alpha: float = 0.01) -> int:
    """The threshold study's size that follows the false-alarm target ``alpha``:
    ``ceil(THRESHOLD_EXCEEDANCES / alpha)`` runs (1000 at 1 %), so the ``alpha`` quantile of
    the per-run maxima rests on about 10 exceedances (40 runs cannot resolve 1 %: the
    docs' 97 % of fault-free runs kept with 1000 runs fell to 94 % with 40)."""
    import math

    if not 0 < alpha < 1:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
    return math.ceil(THRESHOLD_EXCEEDANCES / alpha - 1e-9)


#: keys of the scenario's [glr] table and the detector keyword each sets
GLR_KEYS = ("window_s", "stride", "sigma_floor", "substeps", "ref_age_s", "q_w")
#: keys of the [glr] table that configure the active loop's accommodation only (the studies'
#: detector watches)
_ACTIVE_KEYS = ACTIVE_KEYS


def glr_settings(sc: Mapping, **overrides) -> dict:
    """The detector's settings: the scenario's ``[glr]`` table (``window_s`` s, ``stride``
    holds, ``sigma_floor``, ``substeps``, ``ref_age_s`` s, ``q_w`` the filter's current
    random-walk intensity, the true current's unchanged; unset: the detector's defaults,
    :data:`jaxftc.detectors.settings.DEFAULTS`) < ``overrides`` that are not None (the command
    line's ``--glr-window``/``--glr-stride``/``--glr-floor``). ``sc``: a scenario dict or a
    :class:`~jaxftc.scenarios.BuiltScenario`."""
    from jaxftc.scenarios.loader import scenario_dict

    table = {k: v for k, v in dict(scenario_dict(sc).get("glr") or {}).items()
             if k not in _ACTIVE_KEYS}
    bad = sorted(set(table) - set(GLR_KEYS))
    if bad:
        raise ValueError(f"unknown key(s) {bad} in [glr]; valid keys: "
                         f"{list(GLR_KEYS + _ACTIVE_KEYS)}")
    out = {k: v for k, v in table.items() if v is not None}
    out.update({k: v for k, v in overrides.items() if v is not None})
    return out


def _study_settings(sc: Mapping, *, onset=None, window=None, transient=None,
                    noise_scale=None, t_final=None, **detector) -> dict:
    st = mc.settings(sc, onset=None if onset is None else list(onset),
                     window=None if window is None else list(window), transient=transient,
                     noise_scale=noise_scale)
    lo, hi = (float(v) for v in st["onset"])
    a, b = (float(v) for v in st["window"])
    if not 0 <= lo <= hi or not 0 <= a < b:
        raise ValueError(f"need 0 <= onset lo <= hi and 0 <= window a < b, got onset "
                         f"{st['onset']}, window {st['window']}")
    # one horizon: onset[1] + montecarlo.horizon; the scenario without one: the decision
    # window's end (the GLR study needs nothing after it)
    from jaxftc.scenarios.loader import scenario_dict

    own = "horizon" in (scenario_dict(sc).get("montecarlo") or {})
    tf = mc.study_horizon(st, t_final, default_after=None if own else b)
    detector = glr_settings(sc, **detector)
    win = float(detector.get("window_s", DEFAULTS["window_s"]))
    if win > tf + 1e-9:
        raise ValueError(f"detector window glr.window_s = {win:g} s is longer than the run "
                         f"(t_final = {tf:g} s): lower it (--glr-window, [glr] window_s) or "
                         "raise the horizon (--t-final, montecarlo.horizon)")
    return {"onset": [lo, hi], "window": [a, b], "transient": float(st["transient"]),
            "noise_scale": float(st["noise_scale"]), "t_final": tf, "detector": detector,
            "proto": {"onset": [lo, hi], "window": [a, b],
                      "transient": float(st["transient"])}}


def decide(stats: np.ndarray, T: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """Decisions (B,) from statistics (B, H) and thresholds (H,): the hypothesis with the
    largest ``stat - T``, ``"none"`` when none is positive."""
    ex = np.asarray(stats) - np.asarray(T)[None, :]
    best = np.argmax(ex, axis=1)
    dec = np.asarray(names, dtype=object)[best]
    dec[np.max(ex, axis=1) <= 0] = "none"
    return dec.astype(str)


def check_thresholds(thr: Mapping, names: Sequence[str], where: str = "thresholds") -> dict:
    """Saved GLR thresholds ``{variant: {hypothesis: T}}`` checked against this study's
    hypotheses (every variant, every hypothesis, finite numbers >= 0: every variant's
    statistic is >= 0); refuses anything else (an SMO thresholds file, another scenario's
    hypotheses, a negative threshold) with the reason."""
    if not isinstance(thr, Mapping) or not all(isinstance(thr.get(v), Mapping)
                                               for v in VARIANTS):
        raise ValueError(f"{where}: not GLR thresholds (expected {{variant: {{hypothesis: T}}}} "
                         f"for the variants {list(VARIANTS)}: the output of `jaxftc thresholds "
                         "NAME --detector glr --json` or --out)")
    out = {}
    for v in VARIANTS:
        missing = [h for h in names if h not in thr[v]]
        if missing:
            raise ValueError(f"{where}: variant {v} has no threshold for the hypotheses "
                             f"{missing} of this study (it has {sorted(thr[v])}); make the "
                             "thresholds with the same scenario and fault classes")
        vals = {h: float(thr[v][h]) for h in names}
        if not all(math.isfinite(x) for x in vals.values()):
            raise ValueError(f"{where}: variant {v} has non-finite thresholds {vals}")
        neg = {h: x for h, x in vals.items() if x < 0}
        if neg:  # both statistics are >= 0 (glr.measurement_step: d^2 / C, LLR clipped at 0)
            raise ValueError(f"{where}: variant {v} has negative thresholds {neg}; its "
                             "statistic is >= 0 (the GLR d^2/C, the LLR clipped at 0), so a "
                             "negative threshold decides a fault on every run: use "
                             "thresholds >= 0 (those of `jaxftc thresholds NAME --detector "
                             "glr`)")
        out[v] = vals
    return out


def _run_classes(su, st: Mapping, runs_per_class: int, **kw):
    """The confusion protocol's runs (``runs_per_class`` of each class, the settings' onsets,
    window and noise) through the chunked store, shared by :func:`confusion` and :func:`roc`:
    ``(results or None if interrupted, dataset, timing)``; ``kw``: ``seed, chunk, out,
    max_chunks, shard``."""
    from jaxftc.detectors import store

    proto = mc.Protocol(classes=su.prep.classes, templates=su.templates,
                        onset=tuple(st["onset"]), window=tuple(st["window"]),
                        levels=np.full(len(su.prep.channels), np.inf),
                        noise_scale=st["noise_scale"])
    return store.run(su, proto, runs_per_class * len(su.prep.classes), study="glr-confusion",
                     **kw)


def confusion(sc: Mapping, runs_per_class: int, *, seed: int = 0, thr: Mapping | None = None,
              thresholds_runs: int | None = None, thresholds_seed: int | None = None,
              alpha: float = 0.01, confidence: float = 0.95, chunk: int = 100,
              fault_specs: Mapping | None = None, threshold_noise_scale: float = 1.0,
              out: str | None = None, max_chunks: int | None = None, shard: bool = True,
              **kw) -> dict | None:
    """Isolation study of the detector: ``runs_per_class`` runs per class of
    :func:`jaxftc.studies.confusion`'s protocol (seed ``seed``; thresholds from
    ``thresholds_runs`` fault-free runs (default :func:`default_thresholds_runs` of ``alpha``:
    1000 at 1 %) with seed ``seed + 1000003`` unless ``thr``, checked
    by :func:`check_thresholds`). ``out``/``max_chunks`` as in :func:`thresholds` (the
    threshold study goes to ``FILE.nc.thresholds.nc``).

    Returns ``{"variants": {variant: {matrix, accuracy, accuracy_faulty, class_accuracy,
    delay}}, "classes", "thresholds", "threshold_study", "d_prime", "timing"...}``."""
    from jaxftc.studies.engine import finish

    t0 = time.perf_counter()
    st = _study_settings(sc, **kw)
    su = setup(sc, st["t_final"], fault_specs=fault_specs, **st["detector"])
    ts: dict = {}
    if thr is None:
        if thresholds_runs is None:
            thresholds_runs = default_thresholds_runs(alpha)
        ts = thresholds(sc, thresholds_runs, seed=seed + mc.THRESHOLD_SEED_OFFSET
                        if thresholds_seed is None else thresholds_seed, alpha=alpha,
                        confidence=confidence, chunk=chunk, su=su,
                        threshold_noise_scale=threshold_noise_scale,
                        out=None if out is None else f"{out}.thresholds.nc",
                        max_chunks=max_chunks, shard=shard, **kw)
        if ts is None:
            return None
        thr = ts["thresholds"]
        max_chunks = None if max_chunks is None else max_chunks - ts["chunks_done"]
    thr = check_thresholds(thr, su.names)
    with durable.locked(out):  # released however the study ends
        res, ds, timing = _run_classes(su, st, runs_per_class, seed=seed, chunk=chunk, out=out,
                                       max_chunks=max_chunks, shard=shard)
        if res is None:
            return None
        s = summarize_confusion(su, res, thr, confidence=confidence, **st["proto"])
        s.update(detector="glr", scenario=su.prep.scenario.get("name", ""),
                 threshold_study={k: v for k, v in ts.items() if k not in ("settings", "dataset")},
                 runs_per_class=runs_per_class, seed=seed, settings=st,
                 compile_s=res["compile_s"] + ts.get("compile_s", 0.0),
                 run_s=res["run_s"] + ts.get("run_s", 0.0), chunks_done=timing["chunks_done"],
                 chunks_loaded=timing["chunks_loaded"])
        return finish(s, ds, out, t0)


def summarize_confusion(su: Setup, res: dict, thr: Mapping, *, confidence: float = 0.95,
                        onset, window, transient) -> dict:
    """Confusion matrices of the four variants, accuracies with Clopper-Pearson intervals,
    detection delays (first sample after the onset where any hypothesis exceeds its
    whole-run threshold), false alarms before the onset, and the realistic ``d'``."""
    classes = list(su.prep.classes)
    names = list(su.names)
    ok = res["ok"].astype(bool)
    nb = su.ds.n_blocks
    true = np.array(classes, dtype=object)[res["code"]].astype(str)
    on = res["onset"]
    kdec = _k_dec(on + float(window[1]), su.Ts, nb)
    tk = np.arange(nb) * su.Ts
    out: dict[str, Any] = {"classes": classes, "hypotheses": names, "thresholds": dict(thr),
                           "variants": {}, "runs": int(ok.size), "nan_runs": int((~ok).sum())}
    for v in VARIANTS:
        s, mode = v.split("_")
        X = res[s]
        T = np.array([thr[v][h] for h in names])
        dec = decide(_variant_stats(su, res, v, window), T, names)
        M = np.zeros((len(classes), len(classes)), dtype=int)
        for t_, d_ in zip(true[ok], dec[ok], strict=True):
            M[classes.index(t_), classes.index(d_)] += 1
        out["variants"][v] = _scores(M, classes, confidence)
        if mode == "run":
            out["variants"][v]["delay_s"] = _delays(X, T, names, true, ok, on, tk, classes,
                                                    transient)
    out["roc"] = roc_summary(su, res, onset=onset, window=window)
    Cd = res["C_ref"][np.arange(ok.size), kdec, :][ok]  # at each run's decision time
    d = np.sqrt(np.maximum(np.nanmedian(Cd, axis=0), 0.0))
    out["d_prime"] = {h.name: float(abs(h.magnitude) * dv) for h, dv in
                      zip(su.hyps, d, strict=True)}
    out["d_prime_age_s"] = su.ds.glr.ref_age * su.ds.glr.stride * su.Ts
    return out


def _variant_stats(su: Setup, res: dict, v: str, window) -> np.ndarray:
    """(n, H) statistic of variant ``v`` per run: at the decision time (``*_decision``) or its
    maximum over the decision window (``*_run``)."""
    s, mode = v.split("_")
    X = res[s]
    nb = su.ds.n_blocks
    a, b = (float(x) for x in window)
    on = res["onset"]
    if mode == "decision":
        return X[np.arange(X.shape[0]), _k_dec(on + b, su.Ts, nb), :]
    tk = np.arange(nb) * su.Ts
    inwin = (tk[None, :] >= (on + a)[:, None]) & (tk[None, :] < (on + b)[:, None])
    return np.where(inwin[:, :, None], X, -np.inf).max(axis=1)


def roc_summary(su: Setup, res: dict, *, window, onset=None,
                pfa_levels: Sequence[float] = (0.01, 0.05, 0.1), n_thresholds: int = 200
                ) -> dict:
    """ROC of every variant and hypothesis from confusion-protocol runs: detections are the
    runs of the hypothesis' class, false alarms the runs of ``none``, the statistic that of
    the variant (:func:`_variant_stats`). Per variant and class: ``auc`` (Mann-Whitney),
    ``pd_at_pfa`` ``{level: {threshold, pfa, pd}}`` (the level's quantile of the ``none``
    runs), ``n_detect``, ``n_false``; ``pd``/``pfa`` on a log grid of thresholds."""
    from jaxftc.studies.stats import auc_mann_whitney, pd_at_pfa, roc_curve, threshold_grid

    del onset  # the statistic's timing is each run's own (drawn) onset
    classes = list(su.prep.classes)
    ok = res["ok"].astype(bool)
    true = np.array(classes, dtype=object)[res["code"]].astype(str)
    out = {}
    for v in VARIANTS:
        X = _variant_stats(su, res, v, window)
        rows = {}
        for j, h in enumerate(su.names):
            sd, sf = X[ok & (true == h), j], X[ok & (true == "none"), j]
            grid = threshold_grid(sd, sf, n=n_thresholds)
            pd, pfa = roc_curve(sd, sf, grid)
            at = pd_at_pfa(sd, sf, pfa_levels)
            rows[h] = {"n_detect": int(sd.size), "n_false": int(sf.size),
                       "auc": auc_mann_whitney(sd, sf), "pd_at_pfa": at,
                       "thresholds": grid.tolist(), "pd": np.asarray(pd).tolist(),
                       "pfa": np.asarray(pfa).tolist()}
        out[v] = rows
    return out


def roc(sc: Mapping, runs_per_class: int, *, seed: int = 0, chunk: int = 100,
        fault_specs: Mapping | None = None, out: str | None = None,
        max_chunks: int | None = None, shard: bool = True, **kw) -> dict | None:
    """ROC study of the detector (:func:`roc_summary`): ``runs_per_class`` runs per class of
    the confusion protocol (the same realisations as :func:`confusion` with the same seed; no
    thresholds needed). ``out``/``max_chunks`` as in :func:`thresholds`."""
    from jaxftc.studies.engine import finish

    t0 = time.perf_counter()
    st = _study_settings(sc, **kw)
    su = setup(sc, st["t_final"], fault_specs=fault_specs, **st["detector"])
    with durable.locked(out):  # released however the study ends
        res, ds, timing = _run_classes(su, st, runs_per_class, seed=seed, chunk=chunk, out=out,
                                       max_chunks=max_chunks, shard=shard)
        if res is None:
            return None
        ok = res["ok"].astype(bool)
        s = {"detector": "glr", "scenario": su.prep.scenario.get("name", ""),
             "classes": list(su.prep.classes), "hypotheses": list(su.names),
             "roc": roc_summary(su, res, window=st["window"]), "runs_per_class": runs_per_class,
             "runs": int(ok.size), "nan_runs": int((~ok).sum()), "seed": seed, "settings": st,
             "compile_s": res["compile_s"], "run_s": res["run_s"], **timing}
        return finish(s, ds, out, t0)


def roc_table(s: Mapping) -> str:
    """Markdown table: AUC and P_D at 1 % / 5 % false alarms per variant and class."""
    hyps = s["hypotheses"]
    lines = ["| variant | " + " | ".join(f"{h} AUC | {h} P_D@1%" for h in hyps) + " |",
             "|" + "---|" * (2 * len(hyps) + 1)]
    for v, rows in s["roc"].items():
        cells = []
        for h in hyps:
            r = rows[h]
            pd1 = r["pd_at_pfa"].get("0.01", {}).get("pd", math.nan)
            cells += [f"{r['auc']:.4f}", f"{100 * pd1:.1f}"]
        lines.append(f"| {v} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _scores(M: np.ndarray, classes: list, confidence: float) -> dict:
    cls = {}
    for i, c in enumerate(classes):
        n, k = int(M[i].sum()), int(M[i, i])
        cls[c] = {"accuracy": k / n if n else math.nan, "correct": k, "n": n,
                  "ci": list(mc.clopper_pearson(k, n, confidence))}
    faulty = [i for i, c in enumerate(classes) if c != "none"]
    nf, kf = int(M[faulty].sum()), int(sum(M[i, i] for i in faulty))
    nt = int(M.sum())
    return {"matrix": M.tolist(), "accuracy": float(np.trace(M)) / nt if nt else math.nan,
            "accuracy_ci": list(mc.clopper_pearson(int(np.trace(M)), nt, confidence)),
            "accuracy_faulty": kf / nf if nf else math.nan,
            "accuracy_faulty_ci": list(mc.clopper_pearson(kf, nf, confidence)),
            "class_accuracy": cls}


def _delays(X, T, names, true, ok, onset, tk, classes, transient) -> dict:
    """Per class: median / p90 delay (s) from the onset to the first sample where any
    hypothesis (``any``) or the true one (``own``) exceeds; early alarms in [transient,
    onset)."""
    exc = X > T[None, None, :]
    after = tk[None, :] >= onset[:, None]
    before = (tk[None, :] >= transient) & ~after
    first_any = np.where(exc.any(axis=2) & after, tk[None, :], np.inf).min(axis=1) - onset
    early = (exc.any(axis=2) & before).any(axis=1)
    out = {}
    for c in classes:
        sel = ok & (true == c)
        row = {"early_alarm_runs": int(early[sel].sum()), "n": int(sel.sum())}
        if c != "none":
            h = names.index(c)
            first_own = np.where(exc[:, :, h] & after, tk[None, :], np.inf).min(axis=1) - onset
            for lab, dd in (("any", first_any[sel]), ("own", first_own[sel])):
                fin = dd[np.isfinite(dd)]
                row[lab] = {"detected": int(fin.size),
                            "median": float(np.median(fin)) if fin.size else math.nan,
                            "p90": float(np.quantile(fin, 0.9)) if fin.size else math.nan}
        out[c] = row
    return out


def table(s: Mapping) -> str:
    """Markdown table of the four variants: per-class accuracy, faulty and overall (under a
    title line naming the scenario)."""
    classes = s["classes"]
    title = [f"GLR isolation of {s['scenario']}: {s.get('runs_per_class', '?')} run(s) per "
             "class, accuracy (%)"] if s.get("scenario") else []
    head = "| variant | " + " | ".join(classes) + " | faulty | overall |"
    lines = [*title, head, "|" + "---|" * (len(classes) + 3)]
    for v, r in s["variants"].items():
        ca = r["class_accuracy"]
        lines.append(f"| {v} | " + " | ".join(f"{100 * ca[c]['accuracy']:.1f}"
                                             for c in classes)
                     + f" | {100 * r['accuracy_faulty']:.1f} | {100 * r['accuracy']:.1f} |")
    return "\n".join(lines)
