# Source of 02_thesis_chapter4.ipynb (percent format); regenerate it with
# `python notebooks/_build.py` after editing.

# %% [markdown]
# # Chapter 4 reproduced: scheme 2, why the printed design fails, and the large disturbance
#
# Scheme 2 (chapter 4) keeps the sensor-fault SMO of scheme 1 and replaces the actuator
# observer and the reconfiguration by a sliding-mode term in the controller (FTC2):
#
#     tau  = M(x1h) a + C(x_hat) x2h + D(x1h) x2h + G(x1h)                      (4.5)
#     a    = xd'' - K0 (x1h - xd) - K1 (x2h - xd') - nu_c
#     nu_c = rho_c v / (|v| + delta_c),  v = C4 e_h2,  e_h2 = h2 - (T3 xd + xd')   (4.6)
#     fa_hat = M(x1h) (nu_c - Delta_f_nominal)                                  (4.37-4.39)
#
# (the thesis prints `M^-1` in the estimate, which contradicts its own (4.37); `jaxftc` uses
# `M`). This notebook shows:
#
# 1. that the printed design (3.52)-(3.57) cannot work for scheme 2: `-T3` has the eigenvalue
#    +0.175, so the tracking error on the sliding surface `x~' = -T3 x~` grows, and the KYP /
#    SPR condition (4.26)-(4.27) fails; `check_scheme2` refuses it;
# 2. the repaired design (`T3 = I`) and its checks;
# 3. both in simulation (Figs 4.2-4.3, and the divergence of the printed design);
# 4. the large-disturbance comparison FTC1 vs FTC2 (Figs 4.10-4.15) and what it really shows.
#
# Details and the 100 s numbers: `docs/scheme2.md`. **Size**: `JAXFTC_NB_SIZE=small`
# compresses the thesis' fault times, `t -> 1.5 + 0.15 (t - 40)` s, and simulates 16 s;
# `full` (default) simulates the thesis' 100 s.

# %%
import os
import time
import warnings

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import scipy.linalg
from IPython.display import display

from jaxftc import design, scenarios
from jaxftc.simulate import simulate_jit

SIZE = os.environ.get("JAXFTC_NB_SIZE", "full")
if SIZE not in ("small", "full"):
    raise ValueError(f"JAXFTC_NB_SIZE must be 'small' or 'full', got {SIZE!r}")
SMALL = SIZE == "small"
T_FINAL = 16.0 if SMALL else 100.0  # s
T_START = time.perf_counter()
np.set_printoptions(precision=4, suppress=True)
print(f"size {SIZE!r}: {T_FINAL:g} s per run")

# %% [markdown]
# ## 1. The printed design under scheme 2
#
# Once the sliding variable `v` is held at zero, `e_h2 = 0` reads `x~' = -T3 x~` for the
# tracking error `x~ = x1 - xd`: `-T3` must be Hurwitz. The printed `T3` is upper triangular
# with the diagonal `0, 1, -0.175`: the `x` error is not corrected at all (eigenvalue 0) and the
# yaw error obeys `psi~' = +0.175 psi~` on its own.

# %%
printed = design.thesis_printed_design()
T3 = np.asarray(printed.design.T3)
print("T3 (printed design) =\n", T3)
print("eig(-T3) =", np.round(np.linalg.eigvals(-T3).real, 4))
for tt in (10.0, 30.0, 60.0):
    print(f"growth of the yaw error on the sliding surface after {tt:g} s: "
          f"|expm(-T3 t)[2, 2]| = {abs(scipy.linalg.expm(-T3 * tt)[2, 2]):.3g}")

# %% [markdown]
# `check_scheme2(design, K0, K1)` checks the necessary condition (`-T3` Hurwitz, an error)
# and the KYP LMI (4.26)-(4.27) `Ah' P + P Ah < 0, P B = Ch'` for the chosen gains (a warning:
# it is sufficient, not necessary). The printed design is refused; with
# `allow_unstable_T3=True` the check runs through and reports the KYP failure: the transfer
# matrix behind the KYP step has zeros at `s = +0.175` and `s = 0`, it is not strictly
# positive real, and no `P` exists (the LMI's best margin is negative).

# %%
try:
    design.check_scheme2(printed, K0=1.0, K1=1.5)
except design.DesignError as err:
    print(f"refused: {err}\n")
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    chk = design.check_scheme2(printed, K0=1.0, K1=1.5, allow_unstable_T3=True)
print(chk.report.table())
print(f"\nKYP margin t = {chk.kyp_margin:.3f} (> 0 needed); warnings:")
for w in caught:
    print(" -", w.message)

# %% [markdown]
# ## 2. The repaired design: `T3 = I`
#
# Decoupling the sensor fault needs `Ds_bottom = -T3 Ds_top`, which for the thesis' `Ds`
# fixes only how `T3` acts on `e2`; the rest is free. Two entries of the printed `S0` change
# (`S0[3,0] = 1.43`, `S0[5,2] = 1.56`), `L0` is re-solved, and `T3 = I`
# (`repaired_thesis_design()`, scenario key `design.method = "printed_T3_identity"`). The LMI
# design with `T3_des = I` (`decouple`) is another valid answer. With `T3 = I` strict KYP needs
# `K1 > T3 = I`: the built-in `thesis-ch4` uses `K1 = 1.5 I`; the thesis' `K1 = I` is only
# marginal (a warning; KYP is sufficient, not necessary, and the loop works).

# %%
repaired = design.repaired_thesis_design()
S0p, S0r = printed.matrices()["S0"], repaired.matrices()["S0"]
for i, j in zip(*np.nonzero(np.abs(S0r - S0p) > 1e-12), strict=True):
    print(f"S0[{i},{j}]: printed {S0p[i, j]:+.2f} -> repaired {S0r[i, j]:+.2f}")
print("T3 (repaired) =\n", np.asarray(repaired.design.T3))
lmi = design.decouple(np.eye(6), design.THESIS_DS, 3, T3_des=np.eye(3))
print("T3 (LMI design, T3_des = I) =\n", np.asarray(lmi.design.T3))

rows = []
for name, d in (("repaired (printed S0, T3 = I)", repaired), ("LMI, T3_des = I", lmi)):
    for K1 in (1.5, 1.0):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            c = design.check_scheme2(d, K0=1.0, K1=K1)
        rows.append({"design": name, "K1": K1, "-T3 Hurwitz": c.report["minus_T3_hurwitz"].ok,
                     "KYP margin t": f"{c.kyp_margin:.3g}", "strict KYP": c.kyp_holds,
                     "warnings": len(caught)})
display(pd.DataFrame(rows))

# %% [markdown]
# ## 3. Simulation: repaired vs printed design (Figs 4.2, 4.3)
#
# `thesis-ch4`: scheme 2 with the repaired design, `K0 = 1`, `K1 = 1.5`, `rho_c = 0.5`,
# `delta_c = 0.01`, the thesis' faults, no noise. `thesis-ch4-printed` is the same with the
# printed design; building it raises the refusal above unless
# `design.allow_unverified_design = true` (the CLI's `--allow-unverified-design`).

# %%
RECORD = ("e", "x", "x_hat", "fa", "fa_hat", "fs", "fs_hat", "dc")


def prepare(name, sets=()):
    """A built-in scenario at this notebook's size (fault times compressed when small)."""
    sc = scenarios.load(name, sets=sets)
    if SMALL:
        sc["faults"] = [dict(f, onset=1.5 + 0.15 * (f["onset"] - 40.0),
                             **({"duration": 0.15 * f["duration"]} if "duration" in f else {}))
                        for f in sc["faults"]]
    return sc


def run(sc):
    """Build and simulate one realisation (seed 0); returns (built, {signal: (T, k)}, warnings)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        b = scenarios.build(sc, record=RECORD, t_final=T_FINAL)
    r = simulate_jit(b.params, jax.random.key(0), b.spec)
    return b, {k: np.asarray(v) for k, v in r.traj.items()}, sorted({str(w.message) for w in caught})


try:
    scenarios.build(prepare("thesis-ch4-printed"), record=(), t_final=1.0)
except design.DesignError as err:
    print(f"scenarios.build refuses thesis-ch4-printed: {str(err)[:90]}...")
t0 = time.perf_counter()
b4, tr4, _ = run(prepare("thesis-ch4"))
bp, trp, wp = run(prepare("thesis-ch4-printed", sets=("design.allow_unverified_design=true",)))
print(f"two runs, compile + run {time.perf_counter() - t0:.1f} s; warnings of the printed run:")
for w in wp:
    print(" -", w[:110], "...")
t = tr4["t"][:, 0]
first = min(f["onset"] for f in b4.fault_specs)

# %%
fig, ax = plt.subplots(1, 3, figsize=(13, 3.5), sharex=True)
k = np.searchsorted(t, first)
for i, (c, unit) in enumerate(zip(b4.coords, b4.units, strict=True)):
    ax[i].semilogy(t, np.maximum(np.abs(trp["e"][:, i]), 1e-16), "b-", label="printed design (override)")
    ax[i].semilogy(t, np.maximum(np.abs(tr4["e"][:, i]), 1e-16), "r-", label="repaired design, T3 = I")
    ax[i].set_ylabel(f"|{c} - {c}d| ({unit})")
    ax[i].set_xlabel("time (s)")
    ax[i].grid(alpha=0.3)
ref = np.abs(trp["e"][-1, 2]) * np.exp(0.175 * (t - t[-1]))
ax[2].semilogy(t[k:], ref[k:], "k:", label="slope exp(0.175 t)")
ax[2].legend(loc="lower right", fontsize=8)
ax[0].legend(loc="lower right", fontsize=8)
fig.suptitle("Scheme 2: the printed design diverges along x~' = -T3 x~, the repaired design tracks")
fig.tight_layout()
plt.show()

i1 = np.searchsorted(t, 0.8 * t[-1])
rate = np.log(abs(trp["e"][-1, 2]) / abs(trp["e"][i1, 2])) / (t[-1] - t[i1])
print(f"yaw error at {t[-1]:.0f} s: printed {trp['e'][-1, 2]:.3g} rad, repaired {tr4['e'][-1, 2]:.2g} rad; "
      f"growth rate of the printed run's yaw error over the last 20 %: {rate:.3f} /s (eig(-T3): +0.175)")

# %% [markdown]
# The yaw error of the printed design is zero to round-off until the faults disturb the
# loop, then grows exponentially; over 100 s it reaches 0.24 rad (reference §4 says "about 0.3")
# with a growth rate over 80-100 s of 0.156 /s, close to +0.175 (in a short run the faults'
# transients still add to it); the `x` error drifts (eigenvalue 0). The repaired design tracks
# to 1e-4.
#
# ### Fault estimates of the repaired design, and their bias

# %%
m = b4.m
xd, xd_d, _ = jax.vmap(b4.params.traj)(jnp.asarray(t))
xh = tr4["x_hat"]
g = b4.params.gains
Mq = np.asarray(jax.vmap(b4.params.model.mass)(jnp.asarray(xh[:, :m])))
pd_force = np.einsum("tij,tj->ti", Mq, (xh[:, :m] - np.asarray(xd)) @ np.asarray(g.K0).T
                     + (xh[:, m:] - np.asarray(xd_d)) @ np.asarray(g.K1).T)

fig, ax = plt.subplots(1, 4, figsize=(14, 3.3), sharex=True)
Ds = np.asarray(b4.params.design.Ds)[:, 0]
ax[0].plot(t, Ds[4] * tr4["fs"][:, 0], "k-", lw=2, label="actual fault")
ax[0].plot(t, Ds[4] * tr4["fs_hat"][:, 0], "r--", label="estimate")
ax[0].set_ylabel("fault on sensor 5 (m/s)")
for i, unit in enumerate(("N", "N", "N m")):
    a = ax[i + 1]
    a.plot(t, tr4["fa"][:, i], "k-", lw=2, label="actual fault")
    a.plot(t, tr4["fa_hat"][:, i], "r--", label="fa_hat = M (nu_c - Delta_f_nom)")
    a.plot(t, tr4["fa"][:, i] - pd_force[:, i], "g:", label="fa - M (K0 e + K1 e')")
    a.set_ylabel(f"fa{i + 1} ({unit})")
for a in ax:
    a.set_xlabel("time (s)")
    a.grid(alpha=0.3)
ax[0].legend(fontsize=8)
ax[1].legend(fontsize=7, loc="lower right")
fig.suptitle("Figs 4.2-4.3 counterparts (thesis-ch4): estimates from the sliding term")
fig.tight_layout()
plt.show()

onset = {f["channel"]: f["onset"] for f in b4.fault_specs if f["target"] == "actuator"}
rows = []
for i in range(m):
    w = t >= onset[i] + 2.0
    rows.append({"channel": f"fa{i + 1}", "mean |fa_hat - fa|": np.abs(tr4["fa_hat"] - tr4["fa"])[w, i].mean(),
                 "mean signed fa_hat - fa": (tr4["fa_hat"] - tr4["fa"])[w, i].mean(),
                 "PD share -M(K0 e + K1 e')": -pd_force[w, i].mean()})
display(pd.DataFrame(rows).set_index("channel").map(lambda v: f"{v:+.4f}"))

# %% [markdown]
# The sensor fault is estimated exactly as in scheme 1 (same SMO, same boundary-layer bias
# 6.8e-4). The actuator estimates are biased low by a few percent, and the table explains the
# bias exactly: inside the boundary layer `v != 0`, the tracking error settles at a small value
# and the PD terms carry part of the fault, `fa_hat - fa = -M(x1h) (K0 e + K1 e')` (with `e` on
# `x_hat`). A smaller `delta_c` or a larger `rho_c` shrinks it (it scales with
# `delta_c / (rho_c - |nu_eq|)`). 100 s values (targets of reference §4 in brackets): mean
# `|fa_hat - fa|` 0.021 (< 0.1), 0.055 (< 0.1), 7.0e-4 (< 0.005).
#
# ## 4. The large disturbance: FTC1 vs FTC2 (Figs 4.10-4.15)
#
# Both schemes track `xd = [9 cos t, t/3, 1]` with `K0 = K1 = I` under an ocean current
# `dc(0) = [4, 10, 0]` N drifting as a seeded random walk, unknown to both (`dc_nom = 0`), with
# the thesis' faults. Scheme 1 with the printed design (it does not need `-T3` Hurwitz),
# `rho2 = 1` (the rule [3.17] with the large current); scheme 2 with `T3 = I`.

# %%
t0 = time.perf_counter()
b1, tr1, w1 = run(prepare("large-disturbance-ftc1"))
b2, tr2, w2 = run(prepare("large-disturbance-ftc2"))
print(f"two runs, compile + run {time.perf_counter() - t0:.1f} s")
for w in w2:
    print("large-disturbance-ftc2 warning:", w[:100], "...")

fig, ax = plt.subplots(2, 3, figsize=(13, 6), sharex=True)
for i, (c, unit) in enumerate(zip(b1.coords, b1.units, strict=True)):
    a = ax[0, i]
    a.semilogy(t, np.maximum(np.abs(tr1["e"][:, i]), 1e-16), "r-", label="FTC1 (scheme 1)")
    a.semilogy(t, np.maximum(np.abs(tr2["e"][:, i]), 1e-16), "b-", label="FTC2 (scheme 2)")
    a.set_ylabel(f"|{c} - {c}d| ({unit})")
    a = ax[1, i]
    a.plot(t, tr1["fa"][:, i] + tr1["dc"][:, i], "k-", lw=2, label="fa + dc (what is estimated)")
    a.plot(t, tr1["fa"][:, i], "k:", label="fa")
    a.plot(t, tr1["fa_hat"][:, i], "r--", label="FTC1 fa_hat")
    a.plot(t, tr2["fa_hat"][:, i], "b-.", lw=1, label="FTC2 fa_hat")
    a.set_ylabel(f"fa{i + 1} ({'N m' if i == 2 else 'N'})")
    a.set_xlabel("time (s)")
for a in ax.flat:
    a.grid(alpha=0.3)
ax[0, 0].legend(fontsize=8, loc="lower right")
ax[1, 1].legend(fontsize=8, loc="lower right")
fig.suptitle("Figs 4.11, 4.13, 4.14 counterparts: large disturbance, FTC1 vs FTC2")
fig.tight_layout()
plt.show()

w = t >= first
tab = pd.DataFrame({"FTC1": np.abs(tr1["e"][w]).max(0), "FTC2": np.abs(tr2["e"][w]).max(0)},
                   index=[f"max |{c} - {c}d| after the first fault ({u})" for c, u in zip(b1.coords, b1.units, strict=True)])
for lab, trk in (("FTC1", tr1), ("FTC2", tr2)):
    lump = np.abs(trk["fa_hat"] - trk["fa"] - trk["dc"])
    for i in range(m):
        tab.loc[f"mean |fa{i + 1}_hat - fa{i + 1} - dc{i + 1}| after its step", lab] = lump[t >= onset[i] + 2.0, i].mean()
tab["FTC2 / FTC1"] = tab["FTC2"] / tab["FTC1"]
display(tab.map(lambda v: f"{v:.3g}"))

# %% [markdown]
# **FTC1 tracks one to two orders of magnitude better than FTC2 here; the thesis reports the
# opposite** (Figs 4.14-4.15: "the results obtained by using FTC2 are superior"). Why:
#
# 1. The current is an unknown matched force, exactly like an actuator fault, so both schemes
#    estimate `fa + dc`, not `fa` (the thesis' Figs 4.11, 4.13 show estimates between 0 and 20
#    for `dc = [4, 10]`). FTC1's `-fa_hat` in (3.27) then cancels the fault *and* the current:
#    its "error" with respect to `fa` is the disturbance that has to be cancelled, and its error
#    with respect to `fa + dc` is 1e-3.
# 2. FTC2 rejects the same `fa + dc` through `nu_c`, but only inside a boundary layer of width
#    `delta_c = 0.01`: producing the equivalent control `|nu_eq| = |M^-1 (fa + dc)| = 0.17` takes
#    `|v| ~ delta_c |nu_eq| / (rho_c - |nu_eq|) = 5e-3`, so its tracking error settles at a few
#    1e-3, while FTC1's is driven only by its estimate error, about `1e-3 N / M / K0 = 2e-5`.
# 3. Both are "exact" only in the discontinuous limit `delta -> 0`; with continuous
#    approximations the comparison is one of boundary layers (with `delta_c = 1e-3` FTC2's `y`
#    error drops tenfold, and FTC1 still wins). The thesis states neither its `delta`s nor
#    `rho2`: an FTC1 whose `rho2` is below the [3.17] bound for the large current would lose
#    the sliding mode and track worse, which may be what the thesis saw.

# %% [markdown]
# ### Checks: this notebook's headline figures (loose bounds at the small size)
#
# The printed design's yaw error grows (at the full size at eig(-T3) = +0.175 /s); the
# repaired design's stays below it.

# %%
print(f"checks: growth rate {rate:.3f} /s; yaw error printed {trp['e'][-1, 2]:.3g}, repaired "
      f"{tr4['e'][-1, 2]:.3g} rad")
assert abs(tr4["e"][-1, 2]) < abs(trp["e"][-1, 2])
if not SMALL:
    assert abs(rate - 0.175) < 0.02, rate

# %%
print(f"notebook wall time {time.perf_counter() - T_START:.1f} s (size {SIZE!r})")
