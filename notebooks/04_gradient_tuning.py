# Source of 04_gradient_tuning.ipynb (percent format); regenerate it with
# `python notebooks/_build.py` after editing.

# %% [markdown]
# # Gradient tuning of K0, K1, rho through the closed loop
#
# `jaxftc.tuning` differentiates the whole simulated closed loop — plant, both sliding-mode
# observers, FTC1, residual filters, RK4 — over a batch of noise/current realisations, and
# moves the gains with optax (Adam with gradient clipping). The loss is fixed so results
# compare: the position tracking mean square over the run plus, per fault channel, the mean
# square of `(f_hat - f) / s` after the fault settles (`docs/tuning.md`). Parameters live in an
# unconstrained space that keeps the proofs' conditions by construction (positive gains,
# `rho1 > |Ds1| fs_max`, `rho2` above its [3.17] bound, the RK4 stiffness bound).
#
# **Size**: `JAXFTC_NB_SIZE=small` tunes on a 3.5 s horizon with the faults compressed into
# it, batch 1, 2 steps; `full` (default) on 20 s, batch 4, 15 steps.

# %%
import os
import time

import matplotlib.pyplot as plt
import numpy as np

from jaxftc import scenarios, tuning

SIZE = os.environ.get("JAXFTC_NB_SIZE", "full")
if SIZE not in ("small", "full"):
    raise ValueError(f"JAXFTC_NB_SIZE must be 'small' or 'full', got {SIZE!r}")
T_FINAL, BATCH, STEPS = (3.5, 1, 2) if SIZE == "small" else (20.0, 4, 15)
T_START = time.perf_counter()

# %% [markdown]
# ## 1. The problem
#
# The chapter-3 scenario with noise and current (`thesis-ch3-noise`), its faults compressed
# into the tuning horizon so that every channel has a settled window. The default parameter set
# is `K0, K1` (diagonals), `rho1`, `rho2`.

# %%
sc = scenarios.load("thesis-ch3-noise")
# the last fault (fa3, 65 s) must settle 2 s before the end of the horizon
sc["faults"] = tuning.compress_faults(sc["faults"], (T_FINAL - 2.4) / 65.0)
prob = tuning.make_problem(sc, t_final=T_FINAL)
print("tuned parameters:", prob.names)
print("loss components:", prob.components)
print("start values:", {k: np.round(np.asarray(v), 4).tolist()
                        for k, v in prob.physical(prob.u0()).items()})

# %% [markdown]
# ## 2. Gradients: forward mode against finite differences
#
# Forward mode (`jax.jacfwd`) costs about one forward pass per parameter at constant memory;
# reverse mode through a long `lax.scan` needs per-chunk checkpointing (see `docs/tuning.md`
# for the measured costs). `tune` picks the mode (`mode="auto"`: forward for the 8 scalars here), so this check uses
# it too (one compiled program for both). A central difference on one coordinate checks it.

# %%
keys = prob.keys(0, BATCH)
u0 = prob.u0()
loss0, _, _, grad0 = prob.value_and_grad(u0, keys, mode="auto")
name = prob.names[-1]
h = 1e-5
up = {k: (v + h if k == name else v) for k, v in u0.items()}
um = {k: (v - h if k == name else v) for k, v in u0.items()}
fd = (prob.loss(up, keys)[0] - prob.loss(um, keys)[0]) / (2 * h)
g = float(np.ravel(np.asarray(grad0[name]))[0]) if np.ndim(grad0[name]) else float(grad0[name])
print(f"loss {float(loss0):.6g}; d loss / d u[{name}]: {tuning.choose_mode('auto', 8)} mode {g:.6g}, "
      f"central difference {float(np.ravel(fd)[0]):.6g}")

# %% [markdown]
# ## 3. Tuning, with a held-out set
#
# Training realisations use `fold_in(key(seed), i)`, the held-out ones another seed. `tune`
# returns the best training iterate and the path of every gain.

# %%
res = tuning.tune(prob, steps=STEPS, batch=BATCH, seed=0)
print(f"training loss {res['loss_before']:.4g} -> {res['loss_after']:.4g}")
print(f"held-out loss {res['heldout_before']:.4g} -> {res['heldout_after']:.4g}")
for c in res["components"]["heldout_before"]:
    print(f"  {c:14s} {res['components']['heldout_before'][c]:.4g} -> "
          f"{res['components']['heldout_after'][c]:.4g}")

# %%
hist = res["history"]
fig, ax = plt.subplots(1, 2, figsize=(11, 3.5))
ax[0].semilogy([h["step"] for h in hist], [h["loss"] for h in hist], "o-")
ax[0].set_xlabel("optimiser step")
ax[0].set_ylabel("training loss (dimensionless)")
ax[0].grid(alpha=0.3)
for k in ("rho1", "rho2"):
    if k in prob.names:
        ax[1].plot([h["step"] for h in hist], [float(np.ravel(h["params"][k])[0]) for h in hist],
                   "o-", label=k)
ax[1].set_xlabel("optimiser step")
ax[1].set_ylabel("gain (rho1: -, rho2: m/s^2)")
ax[1].legend()
ax[1].grid(alpha=0.3)
plt.show()

# %% [markdown]
# ## 4. Re-certification
#
# The tuned gains go back through the design checks of chapters 2-4 (design matrices, rho
# bounds, RK4 stiffness bound); a result that breaks a condition is refused.

# %%
cert = tuning.recertify(sc, res["params_after"], prob.names, raise_on_failure=False)
print("certified:", cert["ok"])
for k, v in list(cert["checks"].items())[:8]:
    print(f"  {k:28s} ok={v['ok']}")
print(f"notebook wall time {time.perf_counter() - T_START:.1f} s")

# %% [markdown]
# ### Checks: this notebook's headline figures
#
# Tuning lowers the training loss, and the automatic derivative matches the central finite
# difference (to 1e-3 relative).

# %%
fd0 = float(np.ravel(fd)[0])
print(f"checks: training loss {res['loss_before']:.4g} -> {res['loss_after']:.4g}; gradient "
      f"{g:.6g} vs finite difference {fd0:.6g}")
assert res["loss_after"] < res["loss_before"]
assert abs(g - fd0) <= 1e-3 * max(1e-6, abs(fd0)), (g, fd0)
