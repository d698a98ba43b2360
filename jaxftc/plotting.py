"""Figures (matplotlib, Agg backend): fault estimates vs actual faults, tracking errors."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from jaxftc import io

# No global backend switch: without a display matplotlib picks Agg itself, and a notebook keeps
# its inline backend. Figures are saved and closed, never shown, by these functions.

def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def sensor_fault_units(Ds, units: Sequence[str]) -> list[str]:
    """Axis unit of each sensor-fault channel (a column of ``Ds``): the unit of every output
    it enters, e.g. ``"m on y2, m/s on y5"`` for the thesis' ``Ds = [0 -1 0 0 1 0]'``."""
    return [", ".join(f"{u} on y{r + 1}" for r, u in rows) or "output units"
            for rows in io.sensor_rows(Ds, units)]


#: the recorded signals :func:`plot_run` draws
PLOT_RUN_SIGNALS = ("e", "fa", "fa_hat", "fs", "fs_hat")


def plot_run(built, result, path: str | Path, *, realisation: int | None = None,
             title: str | None = None) -> Path:
    """One run of ``built`` (a :class:`~jaxftc.scenarios.BuiltScenario`) from ``result``
    (its :class:`~jaxftc.simulate.SimResult`, recorded trajectories; a batch shows
    ``realisation``, default the first that finished): actual vs estimated fault per channel
    (left) and tracking error per coordinate (right), labelled with the scenario's channel
    and coordinate names and units (the actuator channels get the conjugate force, the
    sensor channels the units of the outputs their ``Ds`` column enters); ``title``
    defaults to the scenario's name."""
    traj = {k: np.asarray(v) for k, v in result.traj.items()}
    missing = [k for k in ("t", *PLOT_RUN_SIGNALS) if k not in traj]
    if missing:
        raise ValueError(f"plot_run needs the recorded signals {list(PLOT_RUN_SIGNALS)}; the "
                         f"result lacks {missing}: build with record= including them and "
                         "decimate >= 1")
    if traj["t"].ndim == 3:
        if realisation is None:
            ok = np.flatnonzero(np.atleast_1d(np.asarray(result.ok)))
            realisation = int(ok[0]) if ok.size else 0
        traj = {k: v[realisation] for k, v in traj.items()}
    channels, coords, units = built.channels, built.coords, list(built.units)
    fs_units = sensor_fault_units(np.asarray(built.params.design.Ds), units)
    force = io.force_units(units)
    t = traj["t"][:, 0]
    m = len(coords)
    k = len(channels)
    rows = max(k, m)
    fig, ax = plt.subplots(rows, 2, figsize=(11, 2.1 * rows), sharex=True, squeeze=False)
    for c, name in enumerate(channels):
        a = ax[c, 0]
        if c < m:
            f, fh = traj["fa"][:, c], traj["fa_hat"][:, c]
            unit = force[c]
        else:
            f, fh = traj["fs"][:, c - m], traj["fs_hat"][:, c - m]
            unit = fs_units[c - m]
        a.plot(t, f, "k-", lw=1.6, label="actual fault")
        a.plot(t, fh, "r--", lw=1.2, label="estimate")
        a.set_ylabel(f"{name} ({unit})")
        a.grid(alpha=0.3)
        if c == 0:
            a.legend(loc="upper left", fontsize=8)
    for i in range(m):
        a = ax[i, 1]
        a.plot(t, traj["e"][:, i], "b-", lw=1.0)
        a.set_ylabel(f"{coords[i]} - {coords[i]}d ({units[i]})")
        a.grid(alpha=0.3)
    for r in range(rows):
        for col in (0, 1):
            if (col == 0 and r >= k) or (col == 1 and r >= m):
                ax[r, col].set_visible(False)
    ax[k - 1, 0].set_xlabel("time (s)")
    ax[m - 1, 1].set_xlabel("time (s)")
    ax[k - 1, 0].xaxis.set_tick_params(labelbottom=True)
    ax[m - 1, 1].xaxis.set_tick_params(labelbottom=True)
    ax[0, 0].set_title("fault estimation")
    ax[0, 1].set_title("tracking error")
    title = built.name if title is None else title
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_compare(t: np.ndarray, series: Mapping[str, np.ndarray], ylabels: Sequence[str],
                 path: str | Path, title: str = "", actual: np.ndarray | None = None,
                 logy: bool = False) -> Path:
    """Several labelled (T, k) series on k stacked panels (e.g. with vs without
    reconfiguration, proposed vs baseline); ``actual`` (T, k) drawn in black."""
    k = len(ylabels)
    fig, ax = plt.subplots(k, 1, figsize=(8, 2.2 * k), sharex=True, squeeze=False)
    styles = ["r--", "b-", "g-.", "m:"]
    for i in range(k):
        a = ax[i, 0]
        if actual is not None:
            a.plot(t, actual[:, i], "k-", lw=1.6, label="actual fault")
        for j, (lab, v) in enumerate(series.items()):
            y = np.abs(v[:, i]) if logy else v[:, i]
            a.plot(t, y, styles[j % len(styles)], lw=1.1, label=lab)
        if logy:
            a.set_yscale("log")
        a.set_ylabel(ylabels[i])
        a.grid(alpha=0.3)
    ax[0, 0].legend(fontsize=8, loc="best")
    ax[-1, 0].set_xlabel("time (s)")
    if title:
        fig.suptitle(title)
    return _save(fig, path)
