"""Figures of the GLR studies (the residual studies' style, :func:`jaxftc.studies.report.save_figure`):
the fault-free statistics against the thresholds, the four variants' confusion matrices."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np


def plot_thresholds(s: Mapping, path: str | Path) -> Path:
    """Per hypothesis, histograms of the fault-free runs' largest statistic after the
    transient (``glr`` and ``llr``) with the whole-run thresholds (PNG)."""
    import matplotlib.pyplot as plt

    from jaxftc.studies.report import save_figure

    ds = s["dataset"]
    ok = np.asarray(ds["ok"]).astype(bool)
    hyps = list(s["hypotheses"])
    t = np.asarray(ds["sample"])
    after = t >= float(s["settings"]["transient"])
    fig, axes = plt.subplots(2, len(hyps), figsize=(3.0 * len(hyps), 5.0), squeeze=False)
    for r, stat in enumerate(("glr", "llr")):
        X = np.asarray(ds[stat])[ok][:, after, :].max(axis=1)  # (runs, H)
        for j, h in enumerate(hyps):
            ax = axes[r, j]
            v = X[:, j]
            ax.hist(v, bins=max(5, min(40, v.size // 3)), color="0.7")
            ax.axvline(s["thresholds"][f"{stat}_run"][h], color="C0", label="whole run")
            ax.axvline(s["thresholds"][f"{stat}_decision"][h], color="C1", ls="--",
                       label="per decision")
            ax.set_title(f"{h} ({stat})", fontsize=9)
            ax.set_xlabel(f"max {stat} after the transient")
    axes[0, 0].set_ylabel("runs")
    axes[1, 0].set_ylabel("runs")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"GLR thresholds, {s['runs']} fault-free runs, alpha {s['alpha']:g}",
                 fontsize=10)
    return save_figure(fig, path)


def plot_confusion(s: Mapping, path: str | Path) -> Path:
    """Heat maps of the four variants' confusion matrices with counts (PNG)."""
    import matplotlib.pyplot as plt

    from jaxftc.studies.report import save_figure

    cl = list(s["classes"])
    vs = list(s["variants"])
    fig, axes = plt.subplots(1, len(vs), figsize=(4.2 * len(vs), 4.0), squeeze=False)
    for ax, v in zip(axes[0], vs, strict=True):
        r = s["variants"][v]
        M = np.asarray(r["matrix"], dtype=float)
        rows = M / np.maximum(M.sum(axis=1, keepdims=True), 1)
        ax.imshow(rows, cmap="Blues", vmin=0, vmax=1)
        ax.set_xticks(range(len(cl)), cl)
        ax.set_yticks(range(len(cl)), cl)
        ax.set_xlabel("isolated")
        for i in range(M.shape[0]):
            for j in range(M.shape[1]):
                ax.text(j, i, f"{int(M[i, j])}", ha="center", va="center", fontsize=8,
                        color="white" if rows[i, j] > 0.5 else "black")
        ax.set_title(f"{v}: {r['accuracy_faulty']:.1%} faulty, {r['accuracy']:.1%} all",
                     fontsize=9)
    axes[0, 0].set_ylabel("injected")
    fig.suptitle(f"EKF + GLR isolation, {s['runs_per_class']} runs/class", fontsize=10)
    return save_figure(fig, path, dpi=120)


def plot_roc(s: Mapping, path: str | Path) -> Path:
    """One axes per hypothesis: P_D against P_FA (log x) of the per-decision statistics
    (known-size LLR and unknown-size GLR) with their AUC (PNG)."""
    import matplotlib.pyplot as plt

    from jaxftc.studies.report import save_figure

    hyps = list(s["hypotheses"])
    fig, axes = plt.subplots(1, len(hyps), figsize=(3.2 * len(hyps), 3.0), squeeze=False)
    for ax, h in zip(axes[0], hyps, strict=True):
        for v, style in (("llr_decision", "-"), ("glr_decision", "--")):
            r = s["roc"][v][h]
            floor = 0.5 / max(r["n_false"], 1)
            pfa = np.maximum(np.asarray(r["pfa"], dtype=float), floor)
            ax.plot(pfa, r["pd"], style, label=f"{v.split('_')[0]} AUC {r['auc']:.3f}")
        ax.plot([floor, 1], [floor, 1], color="0.7", lw=0.8)
        ax.set_xscale("log")
        ax.set_title(h, fontsize=9)
        ax.set_xlabel("P_FA")
        ax.legend(fontsize=7)
    axes[0, 0].set_ylabel("P_D")
    return save_figure(fig, path)
