# Source of 03_monte_carlo.ipynb (percent format); regenerate it with
# `python notebooks/_build.py` after editing.

# %% [markdown]
# # Monte Carlo: detection thresholds, isolation, and the honest comparison with Tables 3.1-3.2
#
# Section 3.5 of the thesis sets one detection threshold per residual channel from fault-free
# Monte Carlo runs with measurement noise and ocean current (Table 3.1), then isolates single
# faults under noise and current 10 % larger (the confusion matrix of Table 3.2, 87.5 %
# correct). `jaxftc.studies` runs each study as one `jit(vmap(scan))` batch with running
# reductions in the scan (no trajectories are stored), writes per-realisation results to
# NetCDF, and reports thresholds with false-alarm bounds, the confusion matrix with
# confidence intervals, and detection delays (protocol: reference §6, `docs/montecarlo.md`).
#
# **Size.** `JAXFTC_NB_SIZE=small` runs toy batches (10 fault-free runs, 2 runs per class,
# 10 s horizons, onsets in [3, 5] s): the numbers show how to use the tools, not the
# statistics. `full` (default) runs the thesis' protocol: 40 fault-free runs of 100 s, 40 runs
# per class of 60 s with onsets in [20, 40] s, and a smaller noise sweep — about 20 minutes on
# a 2-core CPU (estimated from the small size's cost per step), much less on a GPU.

# %%
import json
import os
import tempfile
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import xarray as xr
from IPython.display import display

from jaxftc import scenarios
from jaxftc import studies as mc

SIZE = os.environ.get("JAXFTC_NB_SIZE", "full")
if SIZE not in ("small", "full"):
    raise ValueError(f"JAXFTC_NB_SIZE must be 'small' or 'full', got {SIZE!r}")
SMALL = SIZE == "small"
if SMALL:
    THR_RUNS, PER_CLASS, T_THR, T_CONF = 10, 2, 10.0, 10.0  # runs, runs per class, horizons (s)
    STUDY = dict(transient=3.0, onset=(3.0, 5.0), window=(2.0, 5.0))  # s
    SWEEP_THR_RUNS, SWEEP_PER_CLASS = 10, 2
else:
    THR_RUNS, PER_CLASS, T_THR, T_CONF = 40, 40, 100.0, 60.0  # the thesis' protocol
    STUDY = dict(transient=10.0, onset=(20.0, 40.0), window=(5.0, 15.0))
    SWEEP_THR_RUNS, SWEEP_PER_CLASS = 20, 10
OUT = Path(tempfile.mkdtemp(prefix="jaxftc-mc-"))  # NetCDF results of this notebook
T_START = time.perf_counter()
print(f"size {SIZE!r}; results in {OUT}")

# %% [markdown]
# ## 1. Thresholds (Table 3.1)
#
# `thesis-ch3-noise` is the chapter-3 loop with band-limited measurement noise (PSD 0.01 on
# every output, held over `Ts = 0.1` s: standard deviation 0.32) and the current `dc(0) = [1,
# 1, 0]` N drifting as a random walk. The residuals are the fault estimates through a
# first-order low-pass filter (`tau_f = 1` s): the raw estimates are useless under this noise
# (reference §6). Residual channels: `fa1..fa3` (N, N, N m) and the sensor-fault estimate as seen
# on position sensor 2 (`fs1`, m) and velocity sensor 5 (`fs2`, m/s) — one estimate, two
# views, so `fs1 = fs2` and the isolation classes are `fa1, fa2, fa3, fs, none`.
#
# Per fault-free run and channel the study keeps `max |r|` after the transient; the
# threshold is the largest over the runs (the thesis' rule). Beyond the thesis it also gives
# the threshold for a per-run false-alarm probability `alpha` with an exact Clopper-Pearson
# bound. The CLI equivalent is `jaxftc thresholds thesis-ch3-noise --runs 40 --out thr.nc`.

# %%
sc = scenarios.load("thesis-ch3-noise")
prep = mc.prepare(sc, t_final=T_THR)  # built once, shared by both studies when horizons agree
thr = mc.thresholds(sc, THR_RUNS, seed=0, chunk=THR_RUNS, t_final=T_THR,
                    transient=STUDY["transient"], out=OUT / "thresholds.nc", prep=prep)
print(mc.thresholds_table(thr))

# %% [markdown]
# The per-realisation results are in the NetCDF file (a `jaxftc thresholds ... --out FILE.nc`
# writes the same): dims `(realisation, channel)`, variables `max_abs`, `mean_abs`,
# `first_exceed`, `count`, `ok`, the scenario TOML and the summary as attributes. A saved study
# can be summarised again without simulating, e.g. for another `alpha`:

# %%
with xr.open_dataset(OUT / "thresholds.nc", engine="h5netcdf") as ds:
    ds_thr = ds.load()
print(ds_thr)
again = mc.summarize_thresholds(ds_thr, list(ds_thr.channel.values), alpha=0.1, confidence=0.95)
print("thresholds for alpha = 0.1:", {str(k): round(v, 4) for k, v in again["far_thresholds"].items()})

# %%
chans = list(thr["thresholds"])
units = {"fa1": "N", "fa2": "N", "fa3": "N m", "fs1": "m", "fs2": "m/s"}
ok_thr = ds_thr["ok"].values.astype(bool)
rng = np.random.default_rng(0)
fig, a = plt.subplots(figsize=(8, 3.8))
for j, ch in enumerate(chans):
    v = ds_thr["max_abs"].sel(channel=ch).values[ok_thr]
    a.plot(j + 0.15 * rng.uniform(-1, 1, v.size), v, "o", color="0.55", ms=4,
           label="per-run max |r| after the transient" if j == 0 else None)
    a.plot([j - 0.3, j + 0.3], [thr["thresholds"][ch]] * 2, "C0-", lw=2.5,
           label="threshold (max over runs)" if j == 0 else None)
    a.plot([j - 0.3, j + 0.3], [thr["thesis"][ch]] * 2, "C3:", lw=2.5,
           label="thesis Table 3.1" if j == 0 else None)
a.set_yscale("log")
a.set_xticks(range(len(chans)), [f"{ch} ({units[ch]})" for ch in chans])
a.set_xlabel("residual channel (unit)")
a.set_ylabel("max |r| after the transient")
a.set_title(f"Fault-free residual maxima, {thr['ok_runs']} runs of {thr['t_final']:g} s "
            "(thesis-ch3-noise)", fontsize=10)
a.legend(fontsize=8, loc="lower left")
a.grid(alpha=0.3, axis="y")
plt.show()

# %% [markdown]
# ## 2. Isolation (Table 3.2)
#
# One fault per run, the class cycling through `fa1, fa2, fa3, fs, none`: steps `fa1 = 1` N,
# `fa2 = 2` N, `fa3 = 0.01` N m, a 10 s ramp of `fs` to 3 (the thesis' sizes), a uniformly
# drawn onset, noise and current 10 % larger. Decision: the channel with the largest mean
# `|r_j| / T_j` over the decision window after the onset; `none` if every ratio is below 1.
# With the same horizon and batch size as the threshold study, the confusion study reuses its
# compiled program (faults, windows, levels and noise scale are data).

# %%
conf = mc.confusion(sc, PER_CLASS, seed=0, chunk=PER_CLASS * 5, thr=thr["thresholds"],
                    t_final=T_CONF, onset=STUDY["onset"], window=STUDY["window"],
                    out=OUT / "confusion.nc", prep=prep if T_CONF == T_THR else None)
print(mc.confusion_table(conf))

# %%
fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
for a, (M, rows, cols, title) in zip(ax, (
        (np.asarray(conf["matrix"]), conf["classes"], conf["classes"],
         f"jaxftc, {PER_CLASS} runs/class: {conf['accuracy_faulty']:.0%} of faulty runs correct"),
        (np.asarray(mc.THESIS_CONFUSION["matrix"]), mc.THESIS_CONFUSION["rows"],
         mc.THESIS_CONFUSION["rows"], "thesis Table 3.2, 40 runs/location: 87.5 %")), strict=True):
    frac = M / np.maximum(M.sum(axis=1, keepdims=True), 1)
    im = a.imshow(frac, cmap="Blues", vmin=0, vmax=1)
    a.set_xticks(range(len(cols)), cols)
    a.set_yticks(range(len(rows)), rows)
    a.set_xlabel("isolated as")
    a.set_ylabel("injected fault")
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            a.text(j, i, str(int(M[i, j])), ha="center", va="center",
                   color="white" if frac[i, j] > 0.5 else "black")
    a.set_title(title, fontsize=9)
fig.colorbar(im, ax=ax, label="fraction of the row (runs)")
plt.show()

delay = pd.DataFrame(conf["detection_delay_s"]).T
delay["accuracy"] = [conf["class_accuracy"][c]["accuracy"] for c in delay.index]
delay["95 % CI"] = [np.round(conf["class_accuracy"][c]["ci"], 3).tolist() for c in delay.index]
display(delay.rename(columns={"median": "delay median (s)", "p90": "delay p90 (s)"}))
print("(row 'none': the time from the drawn onset to the first exceedance of any channel, a false alarm)")

# %% [markdown]
# ### A ROC from the same runs
#
# The decision statistic of channel `j` is the mean `|r_j|` over the decision window. Scaling
# the threshold by a factor `k` trades detections of class `j` (runs of that class whose
# statistic is above `k T_j`) against false alarms on the fault-free `none` runs of the same
# study. With a few runs per class the curve is coarse; at full size it is the curve behind
# Table 3.2's operating point (`k = 1`).

# %%
with xr.open_dataset(OUT / "confusion.nc", engine="h5netcdf") as ds:
    ds_conf = ds.load()
ok = ds_conf["ok"].values.astype(bool)
cls = ds_conf["class"].values
k = np.logspace(-2, 1, 60)
fig, a = plt.subplots(figsize=(5.5, 4.2))
for c, ch in (("fa1", "fa1"), ("fa2", "fa2"), ("fa3", "fa3"), ("fs", "fs1")):
    s_f = ds_conf["mean_abs"].sel(channel=ch).values[ok & (cls == c)]
    s_0 = ds_conf["mean_abs"].sel(channel=ch).values[ok & (cls == "none")]
    T = thr["thresholds"][ch]
    pd_ = [(s_f > kk * T).mean() for kk in k]
    pfa = [(s_0 > kk * T).mean() for kk in k]
    a.plot(pfa, pd_, "o-", ms=3, label=f"{c} (k = 1: P_D {(s_f > T).mean():.2f})")
a.plot([0, 1], [0, 1], "k:", lw=0.8, label="chance")
a.set_xlabel("false-alarm probability on 'none' runs")
a.set_ylabel("detection probability")
a.set_title("ROC: threshold scaled by k in [0.01, 10]", fontsize=9)
a.legend(fontsize=8, loc="lower right")
a.grid(alpha=0.3)
plt.show()

# %% [markdown]
# ## 3. The honest comparison (reference §6)
#
# | | jaxftc, 40 runs of 100 s (`docs/results.md`) | thesis |
# |---|---|---|
# | threshold fa1, fa2, fa3 | 21.4 N, 21.7 N, 3.40 N m | 0.4, 0.45, 0.0004 (Table 3.1) |
# | threshold fs1, fs2 | 0.449 m, 0.449 m/s | 0.25, 0.26 |
# | faulty runs isolated correctly | 25 % (only `fs`; `fa1..fa3` read as `none`) | 87.5 % (Table 3.2) |
#
# The published thresholds are not reproducible at the stated noise: with PSD-0.01 noise
# (standard deviation 0.32) on the velocity sensors, the noise keeps the actuator injection
# saturated and the *filtered* actuator residuals sit near 20 N, fifty times the thesis' 0.4;
# faults of the thesis' size (1 N, 2 N, 0.01 N m) stay below them and are isolated as `none`,
# while the sensor ramp (3) is always found. The thesis' `fa3 = 0.0004` threshold implies an
# almost noise-free yaw channel. The small runs above show the same pattern with toy
# statistics (and lower maxima: a 10 s horizon has fewer samples than 100 s).
#
# The noise level is an explicit scenario parameter (`noise.psd`, `noise.Ts`), so the question
# "at what noise is the thesis' accuracy reached?" is a sweep. Every point below reuses the
# compiled program (only data change); `sweeps/noise-accuracy.toml` is the full-size version
# (`jaxftc sweep sweeps/noise-accuracy.toml`).

# %%
def point(psd, th, cf, runs, per_class):
    return {"noise PSD": psd, "sigma": np.sqrt(psd / 0.1), "runs": runs, "runs/class": per_class,
            **{f"T_{c}": th["thresholds"][c] for c in ("fa1", "fa2", "fa3", "fs1")},
            **{f"acc {c}": cf["class_accuracy"][c]["accuracy"] for c in conf["classes"]},
            "acc faulty": cf["accuracy_faulty"]}


rows = [point(1e-2, thr, conf, THR_RUNS, PER_CLASS)]  # the studies above
for psd in (1e-4, 1e-6):
    s = scenarios.load("thesis-ch3-noise", sets=(f"noise.psd={psd}",))
    p = mc.prepare(s, t_final=T_THR)
    th = mc.thresholds(s, SWEEP_THR_RUNS, seed=1, chunk=SWEEP_THR_RUNS, t_final=T_THR,
                       transient=STUDY["transient"], prep=p)
    cf = mc.confusion(s, SWEEP_PER_CLASS, seed=1, chunk=SWEEP_PER_CLASS * 5, thr=th["thresholds"],
                      t_final=T_CONF, onset=STUDY["onset"], window=STUDY["window"],
                      prep=p if T_CONF == T_THR else None)
    rows.append(point(psd, th, cf, SWEEP_THR_RUNS, SWEEP_PER_CLASS))
sweep = pd.DataFrame(rows).set_index("noise PSD")
display(sweep.map(lambda v: f"{v:.3g}").T)

fig, ax = plt.subplots(1, 2, figsize=(11, 3.6))
for c, unit in (("fa1", "N"), ("fa2", "N"), ("fa3", "N m"), ("fs1", "m")):
    ax[0].loglog(sweep.index, sweep[f"T_{c}"], "o-", label=f"{c} ({unit})")
for c, v in mc.THESIS_THRESHOLDS["ftc1"].items():
    if c != "fs2":
        ax[0].axhline(v, ls=":", lw=0.8, color="0.4", label="thesis Table 3.1" if c == "fa1" else None)
ax[0].set_xlabel("noise PSD (unit^2 s)")
ax[0].set_ylabel("threshold (max over runs)")
ax[0].set_title("thresholds vs noise (dotted: thesis Table 3.1)", fontsize=9)
ax[0].legend(fontsize=8)
ax[1].semilogx(sweep.index, sweep["acc faulty"], "ko-", label="jaxftc, faulty classes")
ax[1].axhline(0.875, color="C3", ls=":", label="thesis 87.5 %")
ax[1].set_xlabel("noise PSD (unit^2 s)")
ax[1].set_ylabel("fraction isolated correctly")
ax[1].set_ylim(-0.05, 1.05)
ax[1].legend(fontsize=8)
for a in ax:
    a.grid(alpha=0.3)
fig.tight_layout()
plt.show()

# %% [markdown]
# Lowering the noise lowers every threshold roughly with its standard deviation, and the
# actuator faults become detectable and isolable once their residuals rise above the floor;
# `fa3 = 0.01` N m is the last to be found, because the yaw residual's floor stays above it
# until the noise is very small. Even then the floor does not reach the thesis' thresholds in
# every channel: the current's random walk and the observers' boundary layers set a floor of
# their own. Run the full size (or `sweeps/noise-accuracy.toml`) for statistics worth quoting.

# %% [markdown]
# ## 4. Beyond the thesis: a detector that models what it reads, and two ceilings
#
# The residuals above cannot isolate the actuator faults at PSD 0.01. Is that the data or the
# residuals? Two bounds answer (`jaxftc detectability`, `jaxftc.detectability`):
#
# - the **ideal** bound knows the onset, the size, the input, the initial state and the current;
#   its deflection `d'` per class gives the best detection probability at 1 % false alarms;
# - the **realistic** bound estimates the state and the current with a Kalman filter (onset
#   and size still known): the `d'` of the known-size likelihood ratio on the filter's
#   innovations, averaged over the study's uniform onset distribution (not the best onset).
#
# The detector `jaxftc.detectors` (`docs/detectors.md`) is that filter — an EKF on the model
# plant with the current as a random-walk state — plus a Willsky-Jones GLR bank on its
# innovations: for each fault hypothesis and each candidate onset in a sliding window, the
# fault's signature through the filter and the likelihood ratio, with the unknown size
# (`glr`) and the known one (`llr`); thresholds per decision (`*_decision`) or over the whole
# run (`*_run`). CLI: `jaxftc thresholds|confusion|roc NAME --detector glr`.

# %%
from jaxftc import detectability as dt  # noqa: E402
from jaxftc.detectors import study as glr  # noqa: E402

bound = dt.study(sc, bayes_samples=20_000)
display(pd.DataFrame({c: {"d' ideal": v["d_prime"], "d' Kalman": v["d_prime_kalman"],
                          "P_D ideal (best onset)": v["pd_alpha"],
                          "P_D Kalman (onset-averaged)": v["pd_alpha_kalman"]}
                      for c, v in bound["classes"].items()}).T.round(3))
ce = bound["ceiling"]
print(f"faulty-class ceiling at 1 % false alarms: ideal {ce['faulty_alpha']:.1%} (best onset), "
      f"{ce['faulty_alpha_avg']:.1%} (onset-averaged); realistic {ce['kalman_faulty_alpha']:.1%}")

# %%
GLR = (dict(t_final=T_CONF, window_s=4.0, **STUDY) if SMALL
       else dict(t_final=T_CONF, **STUDY))
g = glr.confusion(sc, PER_CLASS, seed=0, thresholds_runs=THR_RUNS, chunk=PER_CLASS * 5, **GLR)
print(glr.table(g))

# %%
fig, ax = plt.subplots(1, 3, figsize=(13, 4.0))
for a, (M, labels, title) in zip(ax, (
        (np.asarray(conf["matrix"]), conf["classes"],
         f"SMO residuals: {conf['accuracy_faulty']:.0%} faulty"),
        (np.asarray(g["variants"]["llr_decision"]["matrix"]), g["classes"],
         f"EKF + GLR (known size, per decision): "
         f"{g['variants']['llr_decision']['accuracy_faulty']:.0%} faulty"),
        (np.asarray(mc.THESIS_CONFUSION["matrix"]), mc.THESIS_CONFUSION["rows"],
         "thesis Table 3.2: 87.5 %")), strict=True):
    frac = M / np.maximum(M.sum(axis=1, keepdims=True), 1)
    a.imshow(frac, cmap="Blues", vmin=0, vmax=1)
    a.set_xticks(range(len(labels)), labels)
    a.set_yticks(range(len(labels)), labels)
    a.set_xlabel("isolated as")
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            a.text(j, i, str(int(M[i, j])), ha="center", va="center",
                   color="white" if frac[i, j] > 0.5 else "black")
    a.set_title(title, fontsize=9)
ax[0].set_ylabel("injected fault")
fig.tight_layout()
plt.show()

# %% [markdown]
# The small size above shows the calls, not the statistics. Measured at full size
# (`docs/detectors.md`; 200 runs per class, noise x1.1, thresholds for 1 % false alarms per
# decision from 1000 fault-free runs, 2-core CPU):
#
# | detector | fa1 | fa2 | fa3 | fs | none | faulty classes | overall |
# |---|---|---|---|---|---|---|---|
# | SMO residuals (sections 2-3) | 0 | 0 | 0 | 100 | 100 | 25.0 % | 40.0 % |
# | EKF + GLR, unknown size, per decision | 97.0 | 100 | 3.5 | 100 | 96.0 | 75.1 % | 79.3 % |
# | EKF + GLR, known size (LLR), per decision | 98.5 | 100 | 10.5 | 100 | 97.5 | 77.2 % | 81.3 % |
# | realistic ceiling (Kalman filter, onset-averaged) | 99.8 | 100 | 11.0 | 100 | 99 | 77.7 % | 82.0 % |
# | ideal ceiling (known state and current, best onset) | 100 | 100 | 85.8 | 100 | 99 | 96.4 % | 96.9 % |
# | thesis Table 3.2 | | | | | | 87.5 % | |
#
# The GLR gets within half a point of what any filter-based detector can reach; the rest of
# the gap to the ideal bound is fa3 (0.01 N m, d' 1.18 once the current is estimated: P_D 11 %
# at 1 % false alarms). Noise at which the faulty classes reach the thesis' 87.5 % (the
# scenario's `noise.psd`; the studies add 10 %): the SMO residuals 2.7e-9 with the default
# gains and 2.9e-7 with gains tuned for isolation (`sweeps/noise-accuracy*.toml`), the
# EKF + GLR (known size, per decision) 1.4e-3 (`sweeps/noise-accuracy-glr.toml`, 40 runs per
# class), the realistic ceiling 1.2e-3, the ideal one 2.1e-2 (`docs/detectors.md`).

# %% [markdown]
# ### Checks: this notebook's headline figures (loose bounds at the small size)
#
# The EKF + GLR bank (known size, per decision) isolates the sensor fault in every run even
# at the small size (realistic d' 85.9; the small size's 10 s are too short for the filter's
# current estimate to settle, so fa2 is not yet isolated there); at the full size (40 runs per
# class, thresholds from 40 runs) fa2 too, and its faulty-class accuracy is near the 77.2 % of
# 200 runs per class (`benchmarks/results-glr-confusion.json`), far above the SMO residuals'
# 25 %.

# %%
ca = {c: r["accuracy"] for c, r in g["variants"]["llr_decision"]["class_accuracy"].items()}
acc = g["variants"]["llr_decision"]["accuracy_faulty"]
print(f"checks: GLR (LLR, per decision) per class {ca}; faulty {acc:.3f}; SMO faulty "
      f"{conf['accuracy_faulty']:.3f}")
assert ca["fs"] == 1.0, ca
if not SMALL:
    assert ca["fa2"] >= 0.95, ca
    assert 0.65 <= acc <= 0.90 and conf["accuracy_faulty"] < 0.5, (acc, conf["accuracy_faulty"])

# %% [markdown]
# ## 5. Which loop tracks best: the control laws compared (`docs/laws.md`)
#
# `mc.compare_laws` runs the same realisations (the same noise, current and fault draws, so
# the differences are paired) under several control laws: `noreconf` (inverse-dynamics PD,
# the sliding-mode observers running but unused), `ftc1` (the thesis' FTC1 on the
# sliding-mode observers) and `active` (FTC on the EKF + GLR bank, which accommodates the
# faults it confirms: `docs/active.md`). Per class it reports the tracking RMS over the last
# 20 % of the horizon and the paired ratio of each law to `active` (above 1: `active` tracks
# better). `pd` is left out: it equals `noreconf` bit for bit. The small size runs 2
# realisations of `fa2` and of `none` over 60 s (onsets in [10, 20] s, RMS over 48-60 s);
# `full` 20 per class of every class over the scenario's 100 s. The command line is
# `jaxftc laws thesis-ch3-noise`.

# %%
if SMALL:
    LAWS_KW = dict(runs_per_class=2, classes="fa2,none", t_final=60.0, onset=(10.0, 20.0))
else:
    LAWS_KW = dict(runs_per_class=20, classes=None, t_final=None, onset=None)
laws = mc.compare_laws(scenarios.load("thesis-ch3-noise"), laws="noreconf,ftc1,active",
                       seed=0, **LAWS_KW)
print(mc.laws_table(laws))

# %% [markdown]
# Measured at full size (`benchmarks/results-laws.json`: 200 runs per class at the thesis'
# noise; the table is made from the stored JSON): the active law against the better of FTC1
# and no reconfiguration in each class, the goal being a ratio of at least 2.

# %%
def goal_frame(point: dict, law: str) -> pd.DataFrame:
    """A stored study point's goal table: ``law`` against the better of FTC1 and no
    reconfiguration, per class."""
    return pd.DataFrame({g: {law: point["table"][g][law]["combined"][0],
                             "better other": f"{o['law']} "
                                             f"{point['table'][g][o['law']]['combined'][0]:.3g}",
                             "ratio": o["ratio"],
                             "95 % CI": f"[{o['ci'][0]:.2f}, {o['ci'][1]:.2f}]"}
                         for g, o in point["goal"].items()}).T


stored = json.loads((Path.cwd().parent / "benchmarks" / "results-laws.json").read_text())
hi = stored["points"]["psd_1e-2"]
display(goal_frame(hi, "active"))
fig, ax = plt.subplots(figsize=(10, 5.5))
ax.imshow(plt.imread(Path.cwd().parent / "docs" / "img" / "laws-noise.png"))
ax.set_axis_off()
ax.set_title("combined tracking RMS against noise.psd (stored sweep, 95 % bands)", fontsize=9)
plt.show()

# %% [markdown]
# ### Checks: the law comparison's headline (loose bounds)
#
# At the thesis' noise the active law tracks better than both other laws on `fa2` and in
# fault-free runs, even at the small size: it accommodates the fault (2 of 2 `fa2` runs), and
# its filter's estimate is less noisy than the raw measurement and the sliding-mode
# observers' estimates. The stored full-size study has it best in every class, by 1.8-1.9x
# over no reconfiguration except in `fa3` (1.06), short of the 2x.

# %%
combined = {g: {law: laws["table"][g][law]["combined"][0] for law in laws["law_names"]}
            for g in ("fa2", "none")}
print("checks: combined tracking RMS", combined)
for g, row in combined.items():
    assert row["active"] < min(row["noreconf"], row["ftc1"]), (g, row)
    assert laws["ratios"][g]["noreconf"]["ratio"] > 1.2, laws["ratios"][g]
acc = laws["table"]["fa2"]["active"]["accommodated"]
assert acc["runs"] == acc["of"], acc  # every fa2 run accommodated
assert all(1.5 < o["ratio"] < 2.0 for g, o in hi["goal"].items() if g not in ("fa3", "faulty"))
assert 1.0 < hi["goal"]["fa3"]["ratio"] < 1.2, hi["goal"]["fa3"]

# %% [markdown]
# ### The active loop with a yaw disturbance in its filter (`active-yaw`)
#
# `thesis-ch3-noise-active-yaw` (`docs/active.md`) gives the filter a yaw disturbance random
# walk (which absorbs the 0.01 N m `fa3` the bank cannot confirm in time), cancels the
# filter's disturbance estimate, refines accommodated sensor faults every window and stiffens
# the x, y gains. Stored held-out study (`benchmarks/results-laws-yaw.json`: 200 runs per
# class at the thesis' noise, seed 1): its ratio to the better of FTC1 and no
# reconfiguration is about 2 in every class, `fa3` included; the x, y errors are at the
# estimation floor of the measurements (`benchmarks/estimation_floor.py`), which bounds any
# law at about 2.1-2.2x in the fault-free class.

# %%
yaw = json.loads((Path.cwd().parent / "benchmarks" / "results-laws-yaw.json").read_text())
yhi = yaw["points"]["psd_1e-2"]
display(goal_frame(yhi, "active-yaw"))
assert all(1.9 < o["ratio"] < 2.4 for o in yhi["goal"].values()), yhi["goal"]
assert yhi["goal"]["fa3"]["ratio"] > 1.5 * hi["goal"]["fa3"]["ratio"]
floor = yaw["floor"]["q_yaw_0"]["std"]
for g in ("none", "fa1"):  # the x, y errors within 5 % of the floor
    t = yhi["table"][g]["active-yaw"]["tracking"]
    assert abs(t["x"][0] / floor[0] - 1) < 0.05 and abs(t["y"][0] / floor[1] - 1) < 0.05, (g, t)

# %% [markdown]
# ### A companion filter without the yaw walk (`active-blend`)
#
# The yaw walk costs every run without a yaw torque: its psi estimate is about twice as noisy
# as a walk-free filter's. `thesis-ch3-noise-active-blend` (`docs/active.md`) runs such a
# walk-free companion beside the filter and steers by it while the two yaw disturbance
# estimates agree; where they part by 0.006 N m the companion restarts from the filter and
# holds the torque it found as a constant. Stored held-out studies
# (`benchmarks/results-laws-blend.json`: 200 runs per class at the thesis' noise, 100 at
# PSD 1e-4, seed 1; and the noise sweep, 30 per class): about 2x over the better of FTC1 and
# no reconfiguration at the thesis' noise (the estimation floor's limit), above 2x at 1e-4 in
# every class by the interval, and not worse than `active-yaw` beyond 1 % from PSD 1e-7 up.

# %%
blend = json.loads((Path.cwd().parent / "benchmarks" / "results-laws-blend.json").read_text())
bhi, blo = blend["points"]["psd_1e-2"], blend["points"]["psd_1e-4"]
display(goal_frame(bhi, "active-blend"))
display(goal_frame(blo, "active-blend"))
assert all(1.9 < o["ratio"] < 2.4 for o in bhi["goal"].values()), bhi["goal"]
assert all(o["ci"][0] > 2.0 for o in blo["goal"].values()), blo["goal"]
# paired against active-yaw (active-yaw / active-blend): not worse beyond 1 % in any class
# from PSD 1e-7 up (at 1e-8 active-yaw tracks the sensor fault better: docs/active.md)
for pt in (bhi, blo, *(p for p in blend["sweep"]["points"] if p["value"] >= 1e-7)):
    assert all(r["active-yaw"]["ratio"] > 0.99 for r in pt["ratios"].values()), pt["ratios"]

# %%
print(f"notebook wall time {time.perf_counter() - T_START:.1f} s (size {SIZE!r})")
