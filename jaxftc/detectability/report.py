"""The detectability study of a scenario (``jaxftc detectability``): deflections, ceilings and
the noise for a target accuracy, as a dict and as text (see :mod:`jaxftc.detectability`)."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence

import numpy as np

from jaxftc.detectability.ceiling import (
    BAYES_SAMPLES,
    TARGET,
    _bisect_scale,
    accuracy_ceiling,
    bayes_accuracy,
    best_alpha,
    detection_probability,
    onset_average,
)
from jaxftc.detectability.ideal import (
    Setup,
    _check_sigma,
    _deflection,
    _gram,
    _signature_batch,
    onset_grid,
    output_mask,
    setup,
)
from jaxftc.detectability.realistic import kalman_deflection

# -- the study ----------------------------------------------------------------------------

def study(sc, *, noise_scale: float | None = 1.1, outputs=None,
          onsets: int | Sequence[float] = 5, t_dec: float | None = None,
          alpha: float | None = None, target: float = TARGET,
          fault_specs: Mapping[str, Mapping] | None = None, plant=None,
          bayes_samples: int = BAYES_SAMPLES, realistic: bool = True) -> dict:
    """The detectability bound of a scenario's isolation study (JSON-able dict).

    ``noise_scale`` (default 1.1, the study's "10 % larger"; None: the scenario's
    ``[montecarlo] noise_scale``), ``outputs`` (:func:`output_mask`), ``onsets``
    (:func:`onset_grid`), ``t_dec`` (s, default the decision window's end), ``alpha`` (the
    false-alarm probability of the reported ``P_D``, default ``[montecarlo] alpha`` = 1 %).

    Returns a dict with ``classes`` (per faulty class: ``d_prime`` (max over onsets),
    ``d_prime_min/max/onsets``, ``pd_alpha`` = P_D at ``alpha``, the fault), ``ceiling``
    (``all_alpha``: A(alpha) with "none"; ``faulty_alpha``: mean P_D over the faulty classes;
    ``max_alpha`` and ``alpha_star``: the maximum over alpha with "none"; ``bayes_all`` /
    ``bayes_faulty``: the Bayes-optimal accuracy over all classes / forced choice among the
    faulty ones, max over onsets, with ``*_min``), ``noise_for_target`` (per ceiling: the
    noise scale on the nominal sigma where it reaches ``target``, the sigma and the PSD ``=
    sigma^2 Ts`` there; None: never reached, inf: reached at any noise) and the settings.

    Onset-averaged (the study draws the onset uniformly): per class ``pd_alpha_avg``
    (:func:`onset_average` over ``onsets``) and ``ceiling["faulty_alpha_avg"]``,
    ``["all_alpha_avg"]``. With ``realistic`` (default) the Kalman-filter bound of
    :mod:`jaxftc.detectability.realistic` (state and current estimated, onset and size
    known): per class ``d_prime_kalman`` (max over the hold grid of the onset range),
    ``d_prime_kalman_onsets`` (at ``onsets``), ``pd_alpha_kalman`` (averaged over the hold
    grid) and ``pd_alpha_kalman_best``; ``ceiling["kalman_faulty_alpha"]`` (the onset-averaged
    realistic ceiling on the faulty classes, the one a detector's measured faulty-class
    accuracy is compared with), ``["kalman_all_alpha"]``, ``["kalman_faulty_alpha_best"]``;
    ``noise_for_target["kalman_faulty_alpha"]`` (the sensor noise only is scaled, the
    current's statistics stay at ``noise_scale``).
    """
    t_start = time.perf_counter()
    s = sc if isinstance(sc, Setup) else setup(sc, noise_scale=noise_scale, t_dec=t_dec,
                                               fault_specs=fault_specs, plant=plant,
                                               alpha=alpha)
    mask = output_mask(outputs, s.n)
    _check_sigma(s.sigma, mask)
    og = onset_grid(s, onsets)
    sig = _signature_batch(s, s.classes, og)
    G = _gram(sig, s.sigma, mask)  # (O, C, C)
    defl = _deflection(s, sig, mask)
    dmax = {c: v["d_prime"] for c, v in defl.items()}
    tmpl = s.templates
    from jaxftc.faults import KINDS

    classes = {}
    for c in s.classes:
        i = s.prep.classes.index(c)
        classes[c] = {**defl[c], "pd_alpha": detection_probability(dmax[c], s.alpha),
                      "fault": {"kind": KINDS[int(tmpl.kind[i])],
                                "magnitude": float(tmpl.magnitude[i]),
                                "duration": float(tmpl.duration[i])}}
    C = len(s.classes)
    G_all = np.zeros((len(og), C + 1, C + 1))  # "none" = the zero signature
    G_all[:, :C, :C] = G

    def bayes(Gs, scale=1.0):
        return [bayes_accuracy(g, samples=bayes_samples, scale=scale) for g in Gs]

    b_all, b_f = bayes(G_all), bayes(G)
    A_star, a_star = best_alpha(dmax)
    for c in s.classes:
        classes[c]["pd_alpha_avg"] = onset_average(defl[c]["d_prime_onsets"], og, s.alpha)
    K = len(s.classes) + 1
    pd_avg = [v["pd_alpha_avg"] for v in classes.values()]
    ceiling = {
        "faulty_alpha_avg": float(np.mean(pd_avg)) if pd_avg else math.nan,
        "all_alpha_avg": ((1.0 - s.alpha) + float(np.sum(pd_avg))) / K,
        "all_alpha": accuracy_ceiling(dmax, s.alpha),
        "faulty_alpha": accuracy_ceiling(dmax, s.alpha, include_none=False),
        "max_alpha": A_star, "alpha_star": a_star,
        "bayes_all": max(b_all), "bayes_all_min": min(b_all),
        "bayes_faulty": max(b_f), "bayes_faulty_min": min(b_f),
    }

    def at(scale: float) -> dict:  # d' at the absolute noise scale `scale`
        return {c: v * s.noise_scale / scale for c, v in dmax.items()}

    o_best = int(np.argmax(b_all))
    o_best_f = int(np.argmax(b_f))
    funs = {
        "max_alpha": lambda x: best_alpha(at(x))[0],
        "faulty_alpha": lambda x: accuracy_ceiling(at(x), s.alpha, include_none=False),
        "bayes_all": lambda x: bayes_accuracy(G_all[o_best], samples=bayes_samples,
                                              scale=x / s.noise_scale),
        "bayes_faulty": lambda x: bayes_accuracy(G[o_best_f], samples=bayes_samples,
                                                 scale=x / s.noise_scale),
    }
    sigma_nom = s.sigma / s.noise_scale
    if realistic:
        kd = kalman_deflection(s, mask=mask, onsets=og)
        in_range = (kd.onsets >= s.onset_range[0] - 1e-9) & \
                   (kd.onsets <= s.onset_range[1] + 1e-9)
        at_og = kd.at(og)

        def kalman_ceiling(d_rows: np.ndarray) -> list[float]:
            return [onset_average(d, kd.onsets[in_range], s.alpha) for d in d_rows]

        pk = kalman_ceiling(kd.d_prime[:, in_range])
        for j, c in enumerate(kd.classes):
            dk = kd.d_prime[j, in_range]
            classes[c].update(d_prime_kalman=float(dk.max()), d_prime_kalman_min=float(dk.min()),
                              d_prime_kalman_onsets=at_og[j].tolist(), pd_alpha_kalman=pk[j],
                              pd_alpha_kalman_best=detection_probability(dk.max(), s.alpha))
        ceiling.update(kalman_faulty_alpha=float(np.mean(pk)),
                       kalman_all_alpha=((1.0 - s.alpha) + float(np.sum(pk))) / K,
                       kalman_faulty_alpha_best=float(np.mean(
                           [classes[c]["pd_alpha_kalman_best"] for c in kd.classes])))

        def kalman_at(x: float) -> float:
            k = kalman_deflection(s, mask=mask, sigma=sigma_nom * x)
            return float(np.mean(kalman_ceiling(k.d_prime)))

        funs["kalman_faulty_alpha"] = kalman_at
    noise_for = {}
    for k, f in funs.items():
        x = (_bisect_scale(f, target, s.noise_scale, rtol=1e-3, span=1e3)
             if k == "kalman_faulty_alpha" else _bisect_scale(f, target, s.noise_scale))
        if x is None or not math.isfinite(x):
            noise_for[k] = {"noise_scale": x, "sigma": None, "psd": None}
        else:
            sg = sigma_nom * x
            noise_for[k] = {"noise_scale": x, "sigma": sg.tolist(),
                            "psd": (sg * sg * s.Ts).tolist()}
    return {
        "scenario": s.prep.scenario.get("name", ""),
        "noise_scale": s.noise_scale, "sigma": s.sigma.tolist(),
        "psd": (s.sigma * s.sigma * s.Ts).tolist(), "Ts": s.Ts, "dt": s.dt,
        "t_dec": s.t_dec, "onsets": og.tolist(), "onset_range": list(s.onset_range),
        "outputs": [int(i) + 1 for i in np.flatnonzero(mask)], "alpha": s.alpha,
        "samples_per_onset": int(sig.valid.sum(axis=1).max()) if sig.valid.size else 0,
        "classes": classes, "ceiling": ceiling, "target": target,
        "noise_for_target": noise_for, "bayes_samples": bayes_samples,
        "realistic": bool(realistic),
        "wall_s": time.perf_counter() - t_start,
    }


def _fmt_scale(v: Mapping) -> str:
    x = v["noise_scale"]
    if x is None:
        return "never (not even noise-free)"
    if not math.isfinite(x):
        return "at any noise"
    psd = v["psd"]
    p = f"{psd[0]:.3g}" if len(set(np.round(psd, 15))) == 1 else \
        "[" + ", ".join(f"{q:.3g}" for q in psd) + "]"
    return f"noise scale {x:.3g} (sigma {v['sigma'][0]:.3g}, PSD {p})"


def table(s: Mapping) -> str:
    """The study of :func:`study` as text."""
    pct = f"{100 * s['alpha']:g} %"
    sig = s["sigma"]
    lines = [
        f"Detectability bound: {s['scenario']}, noise scale {s['noise_scale']:g} "
        f"(sigma {sig[0]:.3g}{'' if len(set(sig)) == 1 else ' ..'}), Ts {s['Ts']:g} s, "
        f"outputs {','.join(map(str, s['outputs']))}, samples in (onset, onset + "
        f"{s['t_dec']:g}] s ({s['samples_per_onset']} per output), onsets "
        f"{', '.join(f'{o:g}' for o in s['onsets'])} s",
        "ideal: known onset, size, input, initial state and current (an upper bound on any "
        "detector);",
        "realistic: state and current estimated by a Kalman filter, onset and size known "
        "(the bound of a detector that must estimate them)",
        "",
        f"{'class':<6} {'fault':<22} {'d_prime':>9} {'(min .. max over onsets)':>26} "
        f"{'P_D @ ' + pct:>12} {'onset-avg':>9}"
        + (f" {'d_prime KF':>10} {'P_D KF avg':>10}" if s.get("realistic") else ""),
    ]
    for c, v in s["classes"].items():
        f = v["fault"]
        desc = f"{f['kind']} {f['magnitude']:g}" + (f" over {f['duration']:g} s"
                                                   if f["duration"] else "")
        lines.append(f"{c:<6} {desc:<22} {v['d_prime']:>9.4g} "
                     f"{v['d_prime_min']:>12.4g} .. {v['d_prime_max']:<11.4g} "
                     f"{v['pd_alpha']:>12.4f} {v['pd_alpha_avg']:>9.4f}"
                     + (f" {v['d_prime_kalman']:>10.4g} {v['pd_alpha_kalman']:>10.4f}"
                        if s.get("realistic") else ""))
    ce = s["ceiling"]
    K = len(s["classes"]) + 1
    rows = [
        (f"all {K} classes, false-alarm rate {pct}", f"{ce['all_alpha']:.4f}"),
        (f"all {K} classes, best false-alarm rate ({ce['alpha_star']:.3g})",
         f"{ce['max_alpha']:.4f}"),
        (f"faulty classes only, false-alarm rate {pct}", f"{ce['faulty_alpha']:.4f}"),
        ("  the same, averaged over the onsets", f"{ce['faulty_alpha_avg']:.4f}"),
        (f"Bayes-optimal, all {K} classes",
         f"{ce['bayes_all']:.4f} (min over onsets {ce['bayes_all_min']:.4f})"),
        ("Bayes-optimal, forced choice among the faults",
         f"{ce['bayes_faulty']:.4f} (min over onsets {ce['bayes_faulty_min']:.4f})"),
    ]
    if s.get("realistic"):
        rows += [
            (f"realistic (Kalman), faulty classes, {pct}",
             f"{ce['kalman_faulty_alpha']:.4f} onset-averaged (best onset "
             f"{ce['kalman_faulty_alpha_best']:.4f})"),
            (f"realistic (Kalman), all {K} classes, {pct}",
             f"{ce['kalman_all_alpha']:.4f} onset-averaged"),
        ]
    lines += ["", "accuracy ceilings (equally frequent classes; ideal at the best onset unless "
              "said):"]
    lines += [f"  {a + ':':<48} {b}" for a, b in rows]
    lines += [
        "",
        f"noise at which the ceiling reaches {100 * s['target']:g} % (the thesis' accuracy; "
        "sigma and PSD of every selected output):",
    ]
    names = {"max_alpha": "all classes, best false-alarm rate",
             "faulty_alpha": f"faulty classes, false-alarm rate {pct}",
             "bayes_all": "Bayes-optimal, all classes",
             "bayes_faulty": "Bayes-optimal, faults only",
             "kalman_faulty_alpha": f"realistic (Kalman), faulty, {pct}, onset-avg"}
    for k, v in s["noise_for_target"].items():
        lines.append(f"  {names.get(k, k) + ':':<48} {_fmt_scale(v)}")
    lines.append(f"({s['wall_s']:.1f} s)")
    return "\n".join(lines)
