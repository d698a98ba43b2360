"""The law comparison's statistics, table, noise-sweep crossover and figure.

Per class (and ``faulty``: every class but ``none``) and law, over the realisations whose run
is ``ok`` (the others excluded and counted, never averaged):

- the mean tracking RMS per coordinate and of the *combined* error, the per-realisation
  ``sqrt(sum_i rms_i^2)`` (the RMS of the error vector's Euclidean norm; the coordinates'
  units mixed, m and rad, as the thesis' figures put them side by side);
- a Student-t interval for each mean (``mean +- t_{(1+c)/2, n-1} s / sqrt(n)``, ``c`` the
  confidence, 0.95): :func:`t_interval`;
- the mean control RMS per input and combined;
- for a law that accommodates (the ``glr`` observer; datasets with ``accommodated``), the
  runs in which it accommodated at least one hypothesis, and the mean combined tracking RMS
  of the runs with and without an accommodation (in ``none``: false accommodations and
  their cost);
- the paired ratio of each other law's mean combined tracking RMS to the reference law's
  (the active law when it runs), over the realisations ``ok`` under both, with a percentile
  bootstrap interval (:data:`N_BOOT` resamplings of the realisations, fixed seed):
  :func:`paired_ratio`; and the best other law's.

NumPy/SciPy only (no JAX).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

#: bootstrap resamplings of the paired ratios, and their seed
N_BOOT = 2000
BOOT_SEED = 0


def t_interval(v: np.ndarray, confidence: float = 0.95) -> tuple[float, float, float]:
    """``(mean, lo, hi)``: the mean of ``v`` (n,) with its two-sided Student-t interval
    (NaN bounds below two values; NaN everything when empty)."""
    from scipy.special import stdtrit

    v = np.asarray(v, dtype=float)
    n = v.size
    if n == 0:
        return math.nan, math.nan, math.nan
    m = float(np.mean(v))
    if n < 2:
        return m, math.nan, math.nan
    h = float(stdtrit(n - 1, 0.5 + confidence / 2) * np.std(v, ddof=1) / math.sqrt(n))
    return m, m - h, m + h


def paired_ratio(num: np.ndarray, den: np.ndarray, confidence: float = 0.95,
                 n_boot: int = N_BOOT, seed: int = BOOT_SEED) -> dict:
    """``mean(num) / mean(den)`` of paired samples (n,) with a percentile bootstrap interval
    (the same resampled realisations in numerator and denominator)."""
    num, den = np.asarray(num, float), np.asarray(den, float)
    n = num.size
    if n == 0 or not np.mean(den) > 0:
        return {"ratio": math.nan, "ci": [math.nan, math.nan], "n": int(n)}
    r = float(np.mean(num) / np.mean(den))
    idx = np.random.default_rng(seed).integers(0, n, size=(n_boot, n))
    boot = num[idx].mean(axis=1) / den[idx].mean(axis=1)
    a = (1 - confidence) / 2
    lo, hi = np.quantile(boot, [a, 1 - a])
    return {"ratio": r, "ci": [float(lo), float(hi)], "n": int(n)}


def combined(rms: np.ndarray) -> np.ndarray:
    """Per realisation ``sqrt(sum_i rms_i^2)`` over the last axis."""
    return np.sqrt(np.sum(np.asarray(rms, float) ** 2, axis=-1))


def summarize_laws(ds, *, reference: str, confidence: float = 0.95) -> dict:
    """The summary of a law-study dataset (:func:`jaxftc.studies.laws.law_dataset`):
    ``{"classes", "law_names", "coords", "reference", "confidence", "interval", "table":
    {group: {law: {...}}}, "ratios": {group: {law: {...}}}, "best_other": {group: {...}},
    "runs", "nan_runs", "excluded": {law: n}}``; groups are the classes and ``faulty``."""
    names = [str(x) for x in ds["law"].values]
    coords = [str(x) for x in ds["coord"].values]
    cls = np.asarray(ds["class"].values).astype(str)
    ok = np.asarray(ds["ok"].values).astype(bool)            # (R, L)
    trk = np.asarray(ds["tracking_rms"].values, float)       # (R, L, m)
    ctl = np.asarray(ds["control_rms"].values, float)
    acc = (np.asarray(ds["accommodated"].values, float) if "accommodated" in ds
           else np.full(ok.shape, np.nan))                  # (R, L), NaN: no accommodation
    classes = list(dict.fromkeys(cls.tolist()))
    groups = {c: cls == c for c in classes}
    faulty = cls != "none"
    if faulty.any() and len([c for c in classes if c != "none"]) > 1:
        groups["faulty"] = faulty
    table, ratios, best = {}, {}, {}
    ri = names.index(reference)
    for g, sel in groups.items():
        table[g], ratios[g] = {}, {}
        for j, law in enumerate(names):
            k = sel & ok[:, j]
            row = {"n": int(k.sum()), "excluded": int((sel & ~ok[:, j]).sum())}
            row["tracking"] = {c: list(t_interval(trk[k, j, i], confidence))
                               for i, c in enumerate(coords)}
            row["combined"] = list(t_interval(combined(trk[k, j]), confidence))
            row["control"] = list(t_interval(combined(ctl[k, j]), confidence))
            row["control_per_input"] = [float(np.mean(ctl[k, j, i])) if k.any() else math.nan
                                        for i in range(ctl.shape[2])]
            row["accommodated"] = _accommodated(acc[k, j], combined(trk[k, j]), confidence)
            table[g][law] = row
            if j != ri:
                both = sel & ok[:, j] & ok[:, ri]
                ratios[g][law] = paired_ratio(combined(trk[both, j]), combined(trk[both, ri]),
                                              confidence)
        others = [law for law in names if law != reference]
        if others:
            b = min(others, key=lambda law: (np.nan_to_num(table[g][law]["combined"][0],
                                                           nan=np.inf)))
            best[g] = {"law": b, **ratios[g][b]}
    return {"classes": classes, "law_names": names, "coords": coords, "reference": reference,
            "confidence": confidence, "interval": "Student-t (means); percentile bootstrap "
            f"of {N_BOOT} paired resamplings (ratios)", "table": table, "ratios": ratios,
            "best_other": best, "runs": int(ok.size),
            "nan_runs": int((~ok).sum()),
            "excluded": {law: int((~ok[:, j]).sum()) for j, law in enumerate(names)}}


def _accommodated(acc: np.ndarray, comb: np.ndarray, confidence: float) -> dict | None:
    """The runs (n,) of one group and law in which the law accommodated at least one
    hypothesis (``acc`` their count; NaN: the law does not accommodate: None), with the mean
    combined tracking RMS ``comb`` (n,) of the runs with and without one."""
    if acc.size == 0 or np.all(np.isnan(acc)):
        return None
    yes = acc > 0
    return {"runs": int(yes.sum()), "of": int(acc.size),
            "combined_with": list(t_interval(comb[yes], confidence)),
            "combined_without": list(t_interval(comb[~yes], confidence))}


def _ci(v: Sequence[float], fmt: str = ".3g") -> str:
    m, lo, hi = v
    if not math.isfinite(m):
        return "-"
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{m:{fmt}}"
    return f"{m:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]"


def laws_table(s: Mapping) -> str:
    """Markdown table of a law study: per group and law the mean tracking RMS per
    coordinate, combined (with its interval), control RMS, the paired ratio to the
    reference law and the excluded runs."""
    ref = s["reference"]
    coords = s["coords"]
    head = (f"| class | law | {' | '.join(f'RMS {c}' for c in coords)} | combined "
            f"({round(100 * s['confidence'])} % CI) | control RMS | / {ref} (CI) | excluded |")
    lines = [head, "|" + "---|" * (len(coords) + 6)]
    for g, rows in s["table"].items():
        for law, row in rows.items():
            r = s["ratios"][g].get(law)
            ratio = "1" if law == ref else (_ci([r["ratio"], *r["ci"]]) if r else "-")
            lines.append(f"| {g} | {law} | "
                         + " | ".join(f"{row['tracking'][c][0]:.3g}" for c in coords)
                         + f" | {_ci(row['combined'])} | {row['control'][0]:.3g} | {ratio} | "
                           f"{row['excluded']} |")
    out = "\n".join(lines)
    best = s.get("best_other") or {}
    if best:
        out += (f"\n\nbest other law / {ref} (paired, combined tracking RMS): " + "; ".join(
            f"{g}: {b['law']} {b['ratio']:.3g} [{b['ci'][0]:.3g}, {b['ci'][1]:.3g}]"
            for g, b in best.items()))
    if s.get("skipped"):
        out += "\n" + "\n".join(f"skipped: {why}" for why in s["skipped"].values())
    t = s.get("run_s_per_realisation_law")
    if t is not None:
        out += f"\nrun time: {1e3 * t:.3g} ms per realisation and law"
    return out


def sweep_row(s: Mapping) -> dict:
    """The numbers of one law study a noise sweep keeps per point (no dataset)."""
    return {k: s[k] for k in ("reference", "law_names", "classes", "table", "ratios",
                              "best_other", "nan_runs", "runs", "excluded", "confidence",
                              "skipped", "run_s_per_realisation_law")}


def _crossing(x: np.ndarray, y: np.ndarray) -> list[float]:
    """The ``x`` where ``log y`` changes sign (log-log interpolation between grid points; a
    grid point where ``y`` is exactly 1 between values on either side of 1 counts)."""
    ly = np.log(np.where(y > 0, y, np.nan))
    lx = np.log(x)
    out = []
    for k in range(len(x) - 1):
        a, b = ly[k], ly[k + 1]
        if np.isfinite(a) and np.isfinite(b) and a * b < 0:
            w = a / (a - b)
            out.append(float(np.exp(lx[k] + w * (lx[k + 1] - lx[k]))))
    for k in range(1, len(x) - 1):
        if ly[k] == 0 and ly[k - 1] * ly[k + 1] < 0:
            out.append(float(x[k]))
    return sorted(out)


def _undecided(x: np.ndarray, lo: np.ndarray, hi: np.ndarray, xc: float) -> list:
    """``[left, right]``: the range around ``xc`` over which the interval ``[lo, hi]`` of the
    ratio contains 1 (log-log interpolated between grid points; its ends are crossings of
    ``lo`` or ``hi``; ``None`` where it reaches the end of the grid)."""
    lx = np.log(x)
    fine = np.linspace(lx[0], lx[-1], 4001)
    safe = np.finfo(float).tiny
    llo = np.interp(fine, lx, np.log(np.maximum(np.nan_to_num(lo, nan=safe), safe)))
    lhi = np.interp(fine, lx, np.log(np.maximum(np.nan_to_num(hi, nan=np.inf), safe)))
    und = (llo <= 0) & (lhi >= 0)
    k = int(np.argmin(np.abs(fine - math.log(xc))))
    if not und[k]:
        return [xc, xc]
    a, b = k, k
    while a > 0 and und[a - 1]:
        a -= 1
    while b < fine.size - 1 and und[b + 1]:
        b += 1
    ends = _crossing(x, lo) + _crossing(x, hi)

    def exact(v: float) -> float:  # the crossing the fine grid found, to rounding
        return min(ends, key=lambda e: abs(math.log(e) - v)) if ends else math.exp(v)

    return [None if a == 0 else exact(fine[a]), None if b == fine.size - 1 else exact(fine[b])]


def laws_crossover(points: Sequence[Mapping], key: str = "noise.psd") -> dict:
    """Where the reference law stops beating each other law over a numeric sweep: per group
    and other law, the swept values at which the paired ratio (other / reference) crosses 1
    (log-log interpolation between grid points) and, per crossing, its interval: the range
    around it over which the ratio's bootstrap interval contains 1 (``None`` ends: it reaches
    the end of the grid); ``interval`` is the first crossing's. ``points``: rows with
    ``value`` and the :func:`sweep_row` numbers, sorted by value here."""
    pts = sorted(points, key=lambda p: float(p["value"]))
    x = np.array([float(p["value"]) for p in pts])
    out: dict = {"key": key, "reference": pts[0]["reference"] if pts else None, "groups": {}}
    if not pts:
        return out
    for g in pts[0]["ratios"]:
        out["groups"][g] = {}
        for law in pts[0]["ratios"][g]:
            r = np.array([p["ratios"][g][law]["ratio"] for p in pts], float)
            lo = np.array([p["ratios"][g][law]["ci"][0] for p in pts], float)
            hi = np.array([p["ratios"][g][law]["ci"][1] for p in pts], float)
            cross = _crossing(x, r)
            intervals = [_undecided(x, lo, hi, xc) for xc in cross]
            out["groups"][g][law] = {
                "ratio": r.tolist(), "crossings": cross, "intervals": intervals,
                "interval": intervals[0] if intervals else [None, None],
                "reference_better_at": [float(v) for v, q in zip(x, r, strict=True) if q > 1]}
    return out


def crossover_text(c: Mapping) -> str:
    """One line per group and law of :func:`laws_crossover`."""
    lines = [f"== where {c['reference']} stops beating each law (paired ratio law / "
             f"{c['reference']} crosses 1) against {c['key']}:"]
    for g, laws in c["groups"].items():
        for law, v in laws.items():
            def end(e):
                return "grid end" if e is None else f"{e:.3g}"

            where = ", ".join(f"{x:.3g} (interval {end(iv[0])} .. {end(iv[1])})"
                              for x, iv in zip(v["crossings"], v["intervals"], strict=True))
            lines.append(f"  {g:<7} {law:<9} {where or 'no crossing on the grid'}; "
                         f"{c['reference']} better at "
                         + (", ".join(f"{x:g}" for x in v["reference_better_at"]) or "none"))
    return "\n".join(lines)


def plot_laws_sweep(points: Sequence[Mapping], key: str, path: str | Path) -> Path:
    """Combined tracking RMS against the swept value (log-log), one line per law with its
    interval as a band, one panel per group (the classes and ``faulty``) (PNG)."""
    import matplotlib.pyplot as plt

    from jaxftc.studies.report import SWEEP_KEY_UNITS, save_figure

    pts = sorted(points, key=lambda p: float(p["value"]))
    x = np.array([float(p["value"]) for p in pts])
    groups = list(pts[0]["table"])
    names = pts[0]["law_names"]
    ncol = min(3, len(groups))
    nrow = -(-len(groups) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.8 * nrow), sharey=True,
                             squeeze=False)
    for ax in axes.ravel()[len(groups):]:
        ax.set_visible(False)
    for ax, g in zip(axes.ravel(), groups, strict=False):
        for j, law in enumerate(names):
            v = np.array([p["table"][g][law]["combined"] for p in pts], float)
            ax.plot(x, v[:, 0], marker="o", ms=3, color=f"C{j}", label=law,
                    ls=("-", "--", "-.", ":")[j % 4])
            lo = np.where(v[:, 1] > 0, v[:, 1], v[:, 0])
            ax.fill_between(x, lo, v[:, 2], color=f"C{j}", alpha=0.2, lw=0)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(g, fontsize=9)
        unit = SWEEP_KEY_UNITS.get(key, SWEEP_KEY_UNITS.get(key.split(".")[0] + ".*"))
        ax.set_xlabel(f"{key} ({unit})" if unit else key, fontsize=8)
    for row in axes:
        row[0].set_ylabel("tracking RMS, combined (last 20 %)", fontsize=8)
    axes[0][0].legend(fontsize=7)
    return save_figure(fig, path, dpi=120)


def plot_laws(s: Mapping, path: str | Path) -> Path:
    """Mean combined tracking RMS per group (the classes and ``faulty``) and law, with the
    intervals as error bars, log y (PNG)."""
    import matplotlib.pyplot as plt

    from jaxftc.studies.report import save_figure

    groups = list(s["table"])
    names = s["law_names"]
    fig, ax = plt.subplots(figsize=(1.0 + 1.1 * len(groups), 3.2))
    w = 0.8 / max(len(names), 1)
    for j, law in enumerate(names):
        v = np.array([s["table"][g][law]["combined"] for g in groups], float)
        x = np.arange(len(groups)) + (j - (len(names) - 1) / 2) * w
        err = np.nan_to_num([v[:, 0] - v[:, 1], v[:, 2] - v[:, 0]], nan=0.0)
        ax.bar(x, v[:, 0], w, yerr=np.maximum(err, 0), capsize=2, color=f"C{j}", label=law)
    ax.set_xticks(np.arange(len(groups)), groups)
    ax.set_yscale("log")
    ax.set_ylabel("tracking RMS, combined (last 20 %)", fontsize=8)
    ax.legend(fontsize=7)
    return save_figure(fig, path, dpi=120)
