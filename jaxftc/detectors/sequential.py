"""A scenario's own sequential faults through the EKF + GLR detector, with accommodation.

The studies of :mod:`jaxftc.detectors.study` inject one fault per run; a scenario such as
``thesis-ch3`` has four in sequence (fs at 40 s, fa1 at 45 s, fa2 at 55 s, fa3 at 65 s). Here
the detector runs that scenario as it is, confirms a fault when one hypothesis has had the
largest positive exceedance of its threshold for ``confirm`` samples, folds the estimate into
the filter (Willsky-Jones direct incorporation, :func:`jaxftc.detectors.run.simulate_one`)
and goes on, and the result says, per scenario fault, whether and when it was isolated and
with which size estimate, and how close the statistic came to its threshold before the first
fault.

**Noise-free scenarios.** A filter's measurement covariance must be positive definite; for a
scenario without measurement noise the filter is designed for a stated model-error floor,
``sigma_floor`` per output (:data:`jaxftc.detectors.settings.DEFAULTS`; 1 % of the thesis' noise,
PSD 0.01 at Ts 0.1 s, sigma 0.316). The statistics are then log-likelihood ratios for a
sensor of that accuracy, so the thresholds of a noisy threshold study (log-likelihood units)
keep their meaning; the fault-free run's largest statistic before the first fault against its
threshold is the check that the floor is above the model error (``docs/detectors.md``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import jax
import numpy as np

from jaxftc.detectors import run as R
from jaxftc.detectors import study as S


def _hypothesis_of(fault: Mapping, hyps: Sequence) -> int | None:
    """Index of the hypothesis on the fault's target and channel (None if none)."""
    tgt = fault.get("target", "actuator")
    ch = int(fault.get("channel", 0))
    for i, h in enumerate(hyps):
        if h.target == tgt and h.channel == ch:
            return i
    return None


def run(sc: Mapping, thr: Mapping, *, stat: str = "llr", confirm: int = 10, seed: int = 0,
        detector_from: Mapping | None = None, **detector) -> dict:
    """Run ``sc`` (its faults, its noise) once with the detector and the accommodation.

    Args:
        sc: the scenario (e.g. ``scenarios.load("thesis-ch3")``).
        thr: GLR thresholds ``{variant: {hypothesis: T}}`` (a ``thresholds --detector glr``
            summary's ``"thresholds"``); the accommodation uses the ``{stat}_run`` ones.
        stat: ``"llr"`` (known size) or ``"glr"`` (unknown size). confirm: samples.
        detector_from: a scenario whose fault classes and sizes give the hypotheses and
            whose current model (``q_w``, unless given) the filter takes: the detector of
            the study the thresholds come from (e.g. ``thesis-ch3-noise``); default ``sc``.
        detector: keywords of :data:`jaxftc.detectors.settings.DEFAULTS` (``sigma_floor``, ...).
    Returns:
        ``events`` (t s, hypothesis, size estimate), per scenario fault ``faults`` (its
        spec, ``hypothesis``, ``isolated``, ``delay_s``, ``size_estimate``), ``thresholds``,
        ``max_before_first_fault`` {stat: {hypothesis: max}} and its ratio to the
        statistic's whole-run threshold ``margin_before_first_fault`` (the same nesting),
        ``alarm_before_first_fault``, ``sigma`` (the filter's), the statistics per sample
        (``t``, ``glr``, ``llr``, ``C_ref``).
    """
    from jaxftc import scenarios

    if stat not in S.STATS:
        raise ValueError(f"stat must be one of {list(S.STATS)}, got {stat!r}")
    if confirm < 1:
        raise ValueError(f"confirm must be >= 1 sample, got {confirm}")
    faults = list(sc.get("faults") or [])
    if not faults:
        raise ValueError(f"scenario {sc.get('name')!r} has no faults to isolate; add "
                         "[[faults]] or use `jaxftc confusion NAME --detector glr`")
    b = scenarios.build(sc, decimate=0)
    p, spec = b.params, b.spec
    win = {k: detector.pop(k) for k in ("window_s", "stride", "substeps") if k in detector}
    src = detector_from if detector_from is not None else sc
    su = S.setup(src, float(spec.t_final), **win)
    hyps = su.hyps
    names = [h.name for h in hyps]
    thr_all = thr
    thr = S.check_thresholds(thr, names)[f"{stat}_run"]
    T = np.array([thr[n] for n in names])
    ds = R.make_spec(p, spec, hyps, t_final=float(spec.t_final), **win)
    ds = dataclasses.replace(ds, accommodate_stat=stat, confirm=int(confirm))
    if detector_from is not None:  # the study's current model (its q_w), sc's own current
        detector.setdefault("q_w", np.asarray(su.prep.built.params.current.q_w))
    ep = R.make_params(p, spec, **detector)
    keys = jax.random.split(jax.random.key(seed), 1)
    out, _, _ = R.run_batch(p, ep, keys, ds, None, thr=T)
    t = np.arange(ds.n_blocks) * ds.ekf.Ts
    first = min(float(f["onset"]) for f in faults)
    pre = t < first
    events = [{"t": float(t[k]), "hypothesis": names[int(out["fired"][0][k])],
               "size": float(out["fired_nu"][0][k])}
              for k in np.flatnonzero(out["fired"][0] >= 0)]
    per = []
    for f in faults:
        i = _hypothesis_of(f, hyps)
        name = names[i] if i is not None else None
        hit = [e for e in events if e["hypothesis"] == name and e["t"] >= float(f["onset"])]
        per.append({**dict(f), "hypothesis": name, "isolated": bool(hit),
                    "delay_s": hit[0]["t"] - float(f["onset"]) if hit else None,
                    "size_estimate": sum(e["size"] for e in events if e["hypothesis"] == name)
                    if hit else None})
    mx = {s: dict(zip(names, out[s][0][pre].max(axis=0).tolist(), strict=True))
          for s in S.STATS}
    allthr = S.check_thresholds(thr_all, names)
    return {"events": events, "faults": per, "stat": stat, "confirm": int(confirm),
            "thresholds": dict(thr), "max_before_first_fault": mx,
            "margin_before_first_fault": {s: {n: mx[s][n] / allthr[f"{s}_run"][n]
                                              for n in names} for s in S.STATS},
            "alarm_before_first_fault": bool((out[stat][0][pre] > T[None, :]).any()),
            "sigma": np.asarray(ep.sigma).tolist(), "t": t,
            **{k: out[k][0] for k in ("glr", "llr", "C_ref")}}


def table(r: Mapping) -> str:
    """Markdown table of :func:`run`'s per-fault result."""
    rows = ["| fault | onset s | size | isolated as | delay s | size estimate |",
            "|---|---|---|---|---|---|"]
    for f in r["faults"]:
        what = f"{f.get('target', 'actuator')} {f.get('channel', 0)} {f.get('kind', 'step')}"
        d = "-" if f["delay_s"] is None else f"{f['delay_s']:.1f}"
        e = "-" if f["size_estimate"] is None else f"{f['size_estimate']:.6g}"
        iso = f["hypothesis"] if f["isolated"] else "not isolated"
        rows.append(f"| {what} | {f['onset']:g} | {f['magnitude']:g} | {iso} | {d} | {e} |")
    rows.append("")
    for st, m in r["margin_before_first_fault"].items():
        rows.append(f"largest {st} before the first fault / its whole-run threshold: "
                    + ", ".join(f"{k} {v:.2g}" for k, v in m.items()))
    rows.append(f"alarm ({r['stat']}) before the first fault: "
                f"{'yes' if r['alarm_before_first_fault'] else 'no'}")
    return "\n".join(rows)
