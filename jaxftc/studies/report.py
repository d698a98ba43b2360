"""Human tables and figures of the study results (one figure-saving function, :func:`save_figure`)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from jaxftc.studies.setup import THESIS_CONFUSION


def _timing_line(s: Mapping) -> str:
    """The compile/run/wall line every study table ends with."""
    return f"compile {s['compile_s']:.1f} s, run {s['run_s']:.1f} s, wall {s['wall_s']:.1f} s"


def _table(s: Mapping, *blocks: Iterable[str]) -> str:
    """A study's table: the lines of each block in turn, then the timing line."""
    return "\n".join([*(line for b in blocks for line in b), _timing_line(s)])


def thresholds_table(s: Mapping) -> str:
    """Human table of a :func:`thresholds` result beside the thesis' Table 3.1/4.1."""
    th = s.get("thesis")  # None: not the thesis' plant, no thesis column
    tab = "4.1" if s.get("controller") == "ftc2" else "3.1"
    a = s["alpha"]
    lines = [f"thresholds of {s.get('scenario', '')}: {s['ok_runs']} fault-free run(s) "
             f"({s['nan_runs']} NaN/diverged excluded), max |r| over [{s['transient']:g}, "
             f"{s['t_final']:g}) s, dt {s['dt']:g} s",
             f"{'channel':8s} {'max (thesis rule)' if th else 'max over runs':>18s}"
             + (f" {'thesis T' + tab:>11s}" if th else "")
             + f" {f'FAR {a:g} thr':>13s} {'exceed':>7s} {'FAR upper':>10s}"]

    def row(ch: str, v: float) -> str:
        f = s["far"][ch]
        tv = th.get(ch) if th else None
        return (f"{ch:8s} {v:18.4g}" + (f" {'' if tv is None else f'{tv:g}':>11s}" if th else "")
                + f" {f['threshold']:13.4g} {f['exceed']:7d} {f['upper']:10.3g}")

    return _table(s, lines, (row(ch, v) for ch, v in s["thresholds"].items()),
                  [f"(FAR upper: one-sided {s['confidence']:.0%} Clopper-Pearson bound on the "
                   "per-run false-alarm probability at the FAR threshold)"])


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
    th = s.get("thesis")
    if th:  # the thesis' plant only
        lines.append("thesis Table 3.2 (40 runs per location, noise +10 %): rows/cols "
                     + " ".join(th["rows"]))
        for r, row in zip(th["rows"], th["matrix"], strict=True):
            lines.append(f"{r:6s}" + "".join(f"{v:6d}" for v in row))
        lines.append(f"thesis accuracy {th['accuracy']:.3f} (175 of 200)")
    lines.append(_timing_line(s))
    return "\n".join(lines)


def roc_table(s: Mapping) -> str:
    """Human summary of a :func:`roc` result: AUC and P_D at a few false-alarm levels."""
    lines = [f"ROC of {s.get('scenario', '')}: {s['runs_per_class']} run(s) per class, "
             f"statistic mean |r_j| over [onset + {s['window'][0]:g}, onset + "
             f"{s['window'][1]:g}) s, onset U{tuple(s['onset_range'])} s, noise "
             f"x{s['noise_scale']:g}; NaN runs {s['nan_runs']}"]
    levels = list(next(iter(s["roc"].values()))["pd_at_pfa"]) if s["roc"] else []
    lines.append(f"{'channel':8s} {'class':6s} {'n_D':>5s} {'n_FA':>5s} {'AUC':>7s}" +
                 "".join(f" {'P_D@FA' + a:>12s}" for a in levels))
    rows = (f"{ch:8s} {r['class']:6s} {r['n_detect']:5d} {r['n_false']:5d} {r['auc']:7.3f}"
            + "".join(f" {r['pd_at_pfa'][a]['pd']:12.3f}" for a in levels)
            for ch, r in s["roc"].items())
    return _table(s, lines, rows, ["(P_D@FAa: detection probability at the threshold with "
                                   "false-alarm fraction <= a on the fault-free runs)"])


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

    def smallest(c: Mapping) -> str:
        mn = c["min"]
        if mn["factor"] is None:
            return f"not reached up to {facs[-1]:g} x nominal"
        return (f"{mn['size']:.4g} {c['unit']} ({mn['factor']:.3g} x nominal {c['nominal']:g}; "
                f"interpolated {mn['size_interp']:.4g} {c['unit']}"
                f"{', at or below the grid' if mn['below_grid'] else ''})")

    chans = s["channels"].items()
    return _table(s, lines, (f"{ch:8s} {c['threshold']:9.3g} {c['nominal']:8.3g}"
                             + "".join(f"{p['pd']:8.2f}" for p in c["points"])
                             for ch, c in chans),
                  [f"smallest size with P_D >= {s['pd_target']:g} (and beyond):"],
                  (f"  {ch:8s} {smallest(c)}" for ch, c in chans))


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


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Lay ``fig`` out, save it to ``path`` (PNG; parent folders made) and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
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
    return save_figure(fig, path)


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
    return save_figure(fig, path, dpi=120)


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
    return save_figure(fig, path)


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
    return save_figure(fig, path)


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
    return save_figure(fig, path, dpi=120)
