# Source of 01_thesis_chapter3.ipynb (percent format); regenerate it with
# `python notebooks/_build.py` after editing.

# %% [markdown]
# # Chapter 3 reproduced: scheme 1 on the thesis' underwater vehicle
#
# Scheme 1 of the thesis (chapter 3) estimates simultaneous sensor and actuator faults of an
# Euler-Lagrange system with two sliding-mode observers (SMOs) and uses the estimates in a
# reconfigured inverse-dynamics controller (FTC1, eq. 3.27). This notebook rebuilds it with
# `jaxftc`, step by step:
#
# 1. the plant: the 3-DOF AUV of (3.49)-(3.51) and its mass matrix `M(q)`;
# 2. the printed decoupling design (3.52)-(3.57) and the checks it passes;
# 3. scheme 1 on the thesis scenario (zig-zag trajectory, a sensor ramp and three actuator
#    steps, no noise): fault estimates against the actual faults (Figs 3.3-3.4);
# 4. tracking with and without reconfiguration (Figs 3.13-3.14);
# 5. the proposed observer against the linearized-input-matrix baseline (Figs 3.9-3.12);
#
# with the numbers set beside the thesis' claims.
#
# **Size.** The environment variable `JAXFTC_NB_SIZE` selects the run size: `full` (the
# default) simulates the thesis' 100 s with its fault times; `small` (used by the test
# suite) compresses the fault sequence in time, `t -> 1.5 + 0.15 (t - 40)` s, and simulates
# 10 s, with two of the four fault sizes of the baseline study. The figures and tables are
# the same; the numbers of a small run are close to, not equal to, the 100 s ones (quoted
# from the README in the text).

# %%
import os
import time

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from IPython.display import display

import jaxftc
from jaxftc import design, scenarios
from jaxftc.plants import AUV
from jaxftc.simulate import simulate_jit

SIZE = os.environ.get("JAXFTC_NB_SIZE", "full")
if SIZE not in ("small", "full"):
    raise ValueError(f"JAXFTC_NB_SIZE must be 'small' or 'full', got {SIZE!r}")
SMALL = SIZE == "small"
T_FINAL = 10.0 if SMALL else 100.0  # s
SIZES = (1, 4) if SMALL else (1, 2, 3, 4)  # fault sizes of the baseline study (Figs 3.9-3.12)
T_START = time.perf_counter()
print(f"jaxftc {jaxftc.__version__}, JAX {jax.__version__} on {jax.devices()[0].platform}; "
      f"size {SIZE!r}: {T_FINAL:g} s per run")

# %% [markdown]
# ## 1. The plant: the thesis' AUV
#
# Coordinates `q = [x, y, psi]` (m, m, rad) in the earth frame. The body-frame inertia
# `MV` (3.49) (with added mass) is rotated into the earth frame, `M(q) = R(psi) MV R(psi)'`,
# so `M` depends on the heading only. `C(q, q')` (3.51) and `D(q)` (3.50) follow the same
# rotation; `G = 0`. The input matrix of the state-space form (1.25) is `g(x) = M(q)^-1`: it is
# this nonlinear `g` that the proposed actuator observer uses, where a linear-input-matrix
# method has to freeze it (section 5).

# %%
auv = AUV.thesis()  # (3.49)-(3.51); coriolis_m22 = 80.041 as printed (reference §1.1: 50.041 in (1.11))
np.set_printoptions(precision=4, suppress=True)
for psi in (0.0, np.pi / 6):
    print(f"M(q) at psi = {psi:.4f} rad (kg, kg m^2):\n{np.asarray(auv.mass(jnp.array([0.0, 0.0, psi])))}")

# the Euler-Lagrange property M' - 2C skew-symmetric, at a random state (M' by forward-mode AD)
q, qd = jnp.array([1.0, 2.0, 0.7]), jnp.array([0.3, -0.2, 0.1])
Mdot = jax.jvp(auv.mass, (q,), (qd,))[1]
N = Mdot - 2 * auv.coriolis(q, qd)
print(f"max |N + N'| with N = M' - 2C: {float(jnp.abs(N + N.T).max()):.1e}")

# %% [markdown]
# ## 2. The printed design (3.52)-(3.57)
#
# The decoupling transformation `S = S1 S0` splits the outputs so that the sensor fault
# (direction `Ds = [0 -1 0 0 1 0]'`: a fault on position sensor 2 seen with the opposite sign
# on velocity sensor 5) enters only the first block, `S Ds = [Ds1; 0]`. `jaxftc` takes the
# printed `S0` and `L0`, derives the rest (`T3`, `C1`, `C4`, `Aq1..Aq4`, `L1`, `P02`), and
# checks every condition from its defining equation. The printed matrices have two decimals,
# so the structural checks hold to the printed precision (5e-3), not to machine precision.

# %%
dres = design.thesis_printed_design()
print(design.design_report_text(dres))

# %% [markdown]
# `eig(T3) = 0, 1, -0.175`: harmless for scheme 1 (the observers never use `-T3` as a
# dynamics matrix), fatal for scheme 2, whose tracking error slides along `x~' = -T3 x~`
# (notebook 02). `Aq1` and `Aq4 - L1` are Hurwitz, as (2.19) and (3.10) need.
#
# ## 3. Scheme 1 on the thesis scenario
#
# `thesis-ch3` is the scenario of section 3.5: the zig-zag (3.58) `xd = [9 cos(t/9), t/3,
# pi/6]`, the sensor ramp (3.59) on `fs` from 40 s to 50 s up to 3, actuator steps (3.60)-(3.62)
# `fa1 = 1` N at 45 s, `fa2 = 2` N at 55 s, `fa3 = 0.01` N m at 65 s, RK4 at `dt = 1e-3` s,
# `K0 = K1 = I`, observer gains of reference §3 (the thesis does not print them).

# %%
def compress(faults):
    """The small-size fault sequence: onsets t -> 1.5 + 0.15 (t - 40) s, ramps 0.15 x as long."""
    out = []
    for f in faults:
        g = dict(f, onset=1.5 + 0.15 * (f["onset"] - 40.0))
        if "duration" in g:
            g["duration"] = 0.15 * g["duration"]
        out.append(g)
    return out


def prepare(name):
    """A built-in scenario at this notebook's size."""
    s = scenarios.load(name)
    if SMALL:
        s["faults"] = compress(s["faults"])
    return s


RECORD = ("e", "x", "fa", "fa_hat", "fs", "fs_hat")


def run(scenario):
    """Build and simulate one realisation; returns (built, {signal: (T, k) array})."""
    b = scenarios.build(scenario, record=RECORD, t_final=T_FINAL)
    r = simulate_jit(b.params, jax.random.key(0), b.spec)
    return b, {k: np.asarray(v) for k, v in r.traj.items()}


sc = prepare("thesis-ch3")
display(pd.DataFrame(sc["faults"]).astype(object).fillna(""))
t0 = time.perf_counter()
built, tr = run(sc)
print(f"thesis-ch3: {built.spec.n_steps} RK4 steps, compile + run {time.perf_counter() - t0:.1f} s")
t = tr["t"][:, 0]

# %% [markdown]
# ### Fault estimates against the actual faults (Figs 3.3, 3.4)
#
# The sensor observer reconstructs `fs` along `Ds`, so the estimate on sensor 2 is `-fs_hat`
# and on sensor 5 `+fs_hat` (one estimate, two views: "fs1" and "fs2" of the thesis cannot
# differ). The actuator estimate is `fa_hat = M(x1h) (nu2_eq - Delta_f_nominal)` (3.19).

# %%
Ds = np.asarray(built.params.design.Ds)[:, 0]
fig, ax = plt.subplots(2, 3, figsize=(13, 5.5), sharex=True)
for j, (row, unit) in enumerate(((1, "m"), (4, "m/s"))):
    a = ax[j, 0]
    a.plot(t, Ds[row] * tr["fs"][:, 0], "k-", lw=2, label="actual fault")
    a.plot(t, Ds[row] * tr["fs_hat"][:, 0], "r--", label="estimate")
    a.set_ylabel(f"fault on sensor {row + 1} ({unit})")
    a.legend(loc="best", fontsize=8)
for i, unit in enumerate(("N", "N", "N m")):
    a = ax.flat[[1, 2, 4][i]]
    a.plot(t, tr["fa"][:, i], "k-", lw=2, label="actual fault")
    a.plot(t, tr["fa_hat"][:, i], "r--", label="estimate fa_hat")
    a.set_ylabel(f"fa{i + 1} ({unit})")
    a.legend(loc="best", fontsize=8)
a = ax[1, 2]
err = np.abs(np.concatenate([tr["fa_hat"] - tr["fa"], tr["fs_hat"] - tr["fs"]], axis=1))
for i, lab in enumerate(("fa1 (N)", "fa2 (N)", "fa3 (N m)", "fs (m; m/s)")):
    a.semilogy(t, np.maximum(err[:, i], 1e-16), label=lab)
a.set_ylabel("|estimate - actual|")
a.legend(loc="best", fontsize=8)
for a in ax[1]:
    a.set_xlabel("time (s)")
for a in ax.flat:
    a.grid(alpha=0.3)
fig.suptitle("Figs 3.3-3.4 counterparts: fault estimation by the two SMOs (thesis-ch3)")
fig.tight_layout()
plt.show()

# %% [markdown]
# ### The numbers against the thesis
#
# The thesis shows the estimates on top of the actual faults ("visually exact"). Measured:
#
# - before the first fault the estimates are zero to round-off (2.0e-10 at 100 s);
# - the sensor estimate settles with a constant bias: the boundary layer `delta1` of the
#   continuous injection `rho1 P02 e / (|P02 e| + delta1)` leaves `|fs_hat - fs| = sqrt(2)
#   lambda1^2 delta1 u / (rho1 - u)` with `u = |Ds1 fs|` (reference §3), 6.8e-4 at the defaults;
#   measured 6.82e-4 at both sizes, so the formula is the whole error;
# - the actuator estimates are accurate to 1e-5 and better (mean `|fa1_hat - 1|` 1.7e-6, max
#   `|fa2_hat - 2|` 1.8e-5, max `|fa3_hat - 0.01|` 2.0e-11 over 100 s).
#
# Windows: "after" a fault is from 2 s after its ramp ends to the end of the run.

# %%
onsets = {c["channel"] if c["target"] == "actuator" else 3: (c["onset"], c["onset"] + c.get("duration", 0.0))
          for c in sc["faults"]}
first = min(on for on, _ in onsets.values())
pre = (t >= 1.0) & (t < first)
hat = np.concatenate([tr["fa_hat"], tr["fs_hat"]], axis=1)
g = built.params.gains
fs_end = next(f["magnitude"] for f in sc["faults"] if f["target"] == "sensor")
u = np.linalg.norm(np.asarray(built.params.design.Ds1)[:, 0]) * fs_end  # |Ds1 fs| after the ramp
lam1 = sc["design"]["lambda1"]
bias = np.sqrt(2) * lam1**2 * float(g.delta1) * u / (float(g.rho1) - u)

rows = [("max |f_hat| before the first fault (after 1 s)", f"{np.abs(hat[pre]).max():.1e}",
         "zero (Figs 3.3, 3.4)")]
after = {c: t >= end + 2.0 for c, (_, end) in onsets.items()}
rows.append(("mean |fs_hat - fs| after the ramp", f"{err[after[3], 3].mean():.3e} "
             f"(formula {bias:.3e})", "visually exact (Fig. 3.3)"))
rows.append(("mean |fa1_hat - fa1|", f"{err[after[0], 0].mean():.1e}", "visually exact (Fig. 3.4)"))
rows.append(("max |fa2_hat - fa2|", f"{err[after[1], 1].max():.1e}", "visually exact"))
rows.append(("max |fa3_hat - fa3|", f"{err[after[2], 2].max():.1e}", "visually exact"))
display(pd.DataFrame(rows, columns=["quantity", f"jaxftc ({SIZE})", "thesis"]))
if abs(err[after[3], 3].mean() - bias) > 0.05 * bias:
    raise RuntimeError("the sensor-fault bias is not the boundary-layer bias of reference §3")

# %% [markdown]
# ## 4. Tracking with and without reconfiguration (Figs 3.13, 3.14)
#
# Without reconfiguration the same inverse-dynamics law runs on the raw measurement and
# without the `-fa_hat` term (`thesis-ch3-noreconf`): the sensor fault enters the feedback and
# the actuator faults are not compensated. With FTC1 the controller uses the fault-corrected
# state `x_hat = C_out^-1 (y - Ds fs_hat)` (3.26) and cancels `fa_hat` (3.27).

# %%
t0 = time.perf_counter()
_, tr0 = run(prepare("thesis-ch3-noreconf"))
print(f"thesis-ch3-noreconf: compile + run {time.perf_counter() - t0:.1f} s")
fig, ax = plt.subplots(1, 3, figsize=(13, 3.4), sharex=True)
for i, (c, unit) in enumerate(zip(built.coords, built.units, strict=True)):
    ax[i].semilogy(t, np.maximum(np.abs(tr["e"][:, i]), 1e-16), "r-", label="with reconfiguration (FTC1)")
    ax[i].semilogy(t, np.maximum(np.abs(tr0["e"][:, i]), 1e-16), "b-", label="without reconfiguration")
    ax[i].set_ylabel(f"|{c} - {c}d| ({unit})")
    ax[i].set_xlabel("time (s)")
    ax[i].grid(alpha=0.3)
ax[0].legend(loc="lower right", fontsize=8)
fig.suptitle("Fig. 3.13 counterpart: position tracking error (log scale)")
fig.tight_layout()
plt.show()

win = t >= first
track = pd.DataFrame({
    "FTC1": np.abs(tr["e"][win]).max(0),
    "no reconfiguration": np.abs(tr0["e"][win]).max(0),
}, index=[f"max |{c} - {c}d| after the first fault ({u})" for c, u in zip(built.coords, built.units, strict=True)])
track["ratio"] = track["no reconfiguration"] / track["FTC1"]
display(track.map(lambda v: f"{v:.3g}"))

# %% [markdown]
# The thesis' claim (zero steady-state error with reconfiguration, a lasting error without)
# holds. With FTC1 the position error stays at the level of the boundary layers (1e-6 to 1e-4
# m or rad). Without reconfiguration the actuator steps are not compensated and the faulty
# velocity measurement enters the model terms `C(x) x2 + D x2` of the law, so the error settles
# at 1e-3 to 1e-1: two to three orders of magnitude more in every coordinate.
#
# ## 5. The proposed observer against the linearized input matrix (Figs 3.9-3.12)
#
# The baseline (the method of the thesis' reference [60]) is the same actuator observer with
# `g(x)` replaced by its value at the origin, `psi = 0` (`loop.actuator_observer =
# "linearized"`, `initial.q_lin = 0`). The trajectory holds `psi = pi/6`, so `g(q_lin) != g(x)`
# all the time, not only when a fault acts. Fault sizes (reference §3): `fa = [1, 1, 0.005]`,
# `[2, 2, 0.01]`, `[5, 5, 0.025]`, `[10, 10, 0.05]` (scenarios `thesis-ch3-size-i` and
# `thesis-ch3-baseline-i`).

# %%
t0 = time.perf_counter()
base = {i: (run(prepare(f"thesis-ch3-size-{i}"))[1], run(prepare(f"thesis-ch3-baseline-{i}"))[1])
        for i in SIZES}
print(f"{2 * len(SIZES)} runs, compile + run {time.perf_counter() - t0:.1f} s")

fig, ax = plt.subplots(len(SIZES), 3, figsize=(13, 2.6 * len(SIZES)), sharex=True, squeeze=False)
for r, (i, (tp, tb)) in enumerate(base.items()):
    for c, unit in enumerate(("N", "N", "N m")):
        a = ax[r, c]
        a.plot(t, tp["fa"][:, c], "k-", lw=2, label="actual fault")
        a.plot(t, tb["fa_hat"][:, c], "b-", lw=1, label="linearized input matrix [60]")
        a.plot(t, tp["fa_hat"][:, c], "r--", label="proposed (nonlinear g(x))")
        a.set_ylabel(f"size {i}: fa{c + 1} ({unit})")
        a.grid(alpha=0.3)
ax[0, 0].legend(loc="upper left", fontsize=8)
for a in ax[-1]:
    a.set_xlabel("time (s)")
fig.suptitle("Figs 3.9-3.12 counterparts: actuator fault estimation, proposed vs linearized")
fig.tight_layout()
plt.show()

rows = []
for i, (tp, tb) in base.items():
    for c in range(3):
        w = t >= onsets[c][0] + 2.0
        size = np.abs(tp["fa"][w, c]).max()
        ep = np.abs(tp["fa_hat"][w, c] - tp["fa"][w, c]).mean()
        eb = np.abs(tb["fa_hat"][w, c] - tb["fa"][w, c]).mean()
        rows.append({"size": i, "channel": f"fa{c + 1}", "fault": size, "proposed": ep,
                     "linearized": eb, "linearized / fault": eb / size})
tab = pd.DataFrame(rows).set_index(["size", "channel"])
display(tab.map(lambda v: f"{v:.3g}"))

# %% [markdown]
# What the table shows, against the thesis' text ("linearization significantly degrades
# estimation accuracy and detection sensitivity ... if the fault amplitude decreases, the
# [advantage] becomes more clear"):
#
# - the proposed observer's error is 1e-6 N or below at every size;
# - the baseline's error does **not** scale with the fault: it is about the same at every size,
#   and it is there before any fault occurs, because the frozen `g` mis-predicts the effect of
#   the *control input* `tau`, which is large on the zig-zag: the injection `nu2` absorbs
#   `(g(x) - g(q_lin)) tau` and reports it as a fault;
# - relative to the fault, the baseline is therefore worst for the smallest faults (of the
#   order of the fault itself for `fa1`, `fa2` at size 1, ten times less at size 4): the
#   thesis' qualitative claim holds, and its cause is a bias that a detection threshold would
#   have to absorb.

# %% [markdown]
# ### Checks: this notebook's headline figures (loose bounds at the small size)
#
# The two SMOs estimate every fault (Figs 3.3-3.4): at the end of the run each actuator
# estimate is within 5 % (+ 1e-3) of its fault and the sensor estimate within 5 % (+ 1e-3);
# the proposed observer's error in the baseline study is 1e-6 N or below.

# %%
fa_end = np.abs(tr["fa_hat"][-1] - tr["fa"][-1])
fs_end = abs(tr["fs_hat"][-1, 0] - tr["fs"][-1, 0])
print(f"|fa_hat - fa| at {t[-1]:.0f} s: {fa_end}; |fs_hat - fs|: {fs_end:.2e}")
assert np.all(fa_end <= 0.05 * np.abs(tr["fa"][-1]) + 1e-3), fa_end
assert fs_end <= 0.05 * abs(tr["fs"][-1, 0]) + 1e-3, fs_end

# %%
print(f"notebook wall time {time.perf_counter() - T_START:.1f} s (size {SIZE!r})")
