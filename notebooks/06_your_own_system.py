# Source of 06_your_own_system.ipynb (percent format); regenerate it with
# `python notebooks/_build.py` after editing.

# %% [markdown]
# # Your own system, first class: a plugin plant through build, simulation, studies, tuning
#
# `05_your_own_plant` swaps a plant into a built scenario by hand. Here the plant is a
# **plant kind** of one's own, named in a scenario file like the built-in AUV:
#
# 1. **the plugin**: `examples/vessel/vessel.py` registers `"vessel"`, a 3-DOF surface vessel
#    (`q = [x, y, psi]`, its own mass and damping, surge damping that depends on the heading);
# 2. **the scenario**: `examples/vessel/vessel.toml` says `plant.kind = "vessel"` with the
#    factory's parameters, an LMI design for a compass+gyro sensor fault, a surge thruster fault;
# 3. **one built object**: `scenarios.build` gives the `BuiltScenario` that the simulation,
#    the threshold study and the tuner take, each check computed on the vessel.
#
# The same runs on the command line: `jaxftc --plugin examples/vessel/vessel.py simulate
# examples/vessel/vessel.toml` (see `examples/README.md`). **Size**: `JAXFTC_NB_SIZE=small`
# runs a 4 ms step and 8 threshold runs, `full` (default) 1 ms and 40.

# %%
import os
import time
import warnings
from pathlib import Path

import jax
import matplotlib.pyplot as plt
import numpy as np

from jaxftc import registry, scenarios, studies, tuning
from jaxftc.plants import AUV
from jaxftc.scenarios.loader import rho_bounds
from jaxftc.simulate import simulate_jit

SIZE = os.environ.get("JAXFTC_NB_SIZE", "full")
if SIZE not in ("small", "full"):
    raise ValueError(f"JAXFTC_NB_SIZE must be 'small' or 'full', got {SIZE!r}")
DT, RUNS = (4e-3, 8) if SIZE == "small" else (1e-3, 40)
EXAMPLE = Path.cwd().parent / "examples" / "vessel"  # the notebooks run in notebooks/
T_START = time.perf_counter()
np.set_printoptions(precision=4, suppress=True)

# %% [markdown]
# ## 1. The plugins: a plant kind and a controller kind
#
# Importing `vessel.py` runs its `@jaxftc.plants.register("vessel")`, importing
# `vessel_controller.py` its `@jaxftc.controllers.register("backstepping", ...)` (a law of one's
# own, with declared, bounded parameters: docs/controllers.md); on the command line that is
# `--plugin FILE.py` (or `JAXFTC_PLUGINS`). The registry keeps where each kind came from.

# %%
# --- user code ---
registry.load_plugin(EXAMPLE / "vessel.py")  # the plant kind "vessel"
registry.load_plugin(EXAMPLE / "vessel_controller.py")  # the controller kind "backstepping"

# %%
for group in (registry.PLANTS, registry.CONTROLLERS):
    for name, entry in group.entries().items():
        print(f"{group.what:10s} {name:14s} "
              f"{entry.origin.replace(str(EXAMPLE.parent.parent) + '/', '')}")

# %% [markdown]
# ## 2. The scenario names the kind; the build checks it against the vessel
#
# The `[plant]` table is the factory's keyword arguments (a key it does not take is refused,
# naming the accepted ones). Every check of the build runs on the built vessel: its sizes, its
# mass matrix at `x0`, and the sufficient observer gains of `[bounds]`. With `rho2 = 0.13` the
# [3.17] bound of the vessel (0.165) is not met, while the AUV's for the same `fa_max` (0.097)
# would be: the warning names the vessel's number.

# %%
# --- user code ---
sc = scenarios.load(EXAMPLE / "vessel.toml", sets=(f"sim.dt={DT}",))
built = scenarios.build(sc, record=("e", "fa", "fa_hat", "fs", "fs_hat"))

# %%
print("coordinates", built.coords, built.units, "| fault channels", built.channels)
print("residual channels", built.residuals.channels)
p = built.params
for who, model in (("vessel", p.model), ("AUV", AUV.thesis())):
    need = rho_bounds(sc, model, p.traj, p.design, built.spec.t_final)
    print(f"[3.12]/[3.17] sufficient gains for the {who}: rho1 > {need['rho1']:.4g}, "
          f"rho2 > {need['rho2']:.4g}")
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    scenarios.build(scenarios.merge(sc, {"gains": {"rho2": 0.13}}), t_final=1.0)
print("\n".join(str(w.message) for w in caught if "rho2" in str(w.message)))

# %% [markdown]
# ## 3. One run: the faults and their estimates
#
# A 0.2 rad ramp on the compass (and, opposite, on the gyro) at 20 s, a -3 N step on the surge
# thruster at 35 s. The filtered residuals (`rfa`, `rfs`) are what the studies threshold.

# %%
res = simulate_jit(built.params, jax.random.key(0), built.spec)
tr = {k: np.asarray(v) for k, v in res.traj.items()}
t = tr["t"][:, 0]
fig, ax = plt.subplots(1, 3, figsize=(13, 3.5))
ax[0].plot(t, tr["fs"][:, 0], "k-", lw=2, label="compass fault")
ax[0].plot(t, tr["fs_hat"][:, 0], "r--", label="estimate")
ax[0].set_ylabel("fs (rad)")
ax[1].plot(t, tr["fa"][:, 0], "k-", lw=2, label="surge fault")
ax[1].plot(t, tr["fa_hat"][:, 0], "r-", alpha=0.4, label="estimate fa_hat")
ax[1].set_ylabel("fa1 (N)")
for i, (c, u) in enumerate(zip(built.coords, built.units, strict=True)):
    ax[2].semilogy(t, np.maximum(np.abs(tr["e"][:, i]), 1e-12), label=f"{c} ({u})")
ax[2].set_ylabel("|q - qd|")
for a in ax:
    a.set_xlabel("time (s)")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
fig.suptitle("Surface vessel (plugin plant), backstepping (plugin controller) on the SMOs")
fig.tight_layout()
plt.show()
late = t > 40.0
print(f"after 40 s: mean |fs_hat - fs| {np.abs(tr['fs_hat'] - tr['fs'])[late].mean():.3g} rad, "
      f"max |q - qd| {np.abs(tr['e'][late]).max(0)}")

# %% [markdown]
# ## 4. The threshold study takes the built scenario
#
# `studies.thresholds(built, runs)` keeps the vessel (and the design) of `built`; the table
# is labelled with the scenario's name and the vessel's units, and sets no thesis column
# beside it (the thesis' Table 3.1 belongs to the AUV).

# %%
thr = studies.thresholds(built, RUNS, t_final=30.0, transient=10.0, seed=1)
print(studies.thresholds_table(thr))

# %% [markdown]
# ## 5. Tuning on the vessel, re-certified on the vessel
#
# `tuning.make_problem(built)` keeps the vessel: the constraint maps hold `rho2` above the
# vessel's [3.17] bound by construction; `tuning.recertify(built, ...)` refuses a value below
# it.

# %%
prob = tuning.make_problem(built, params=("rho2", "K0"), t_final=10.0)
print(f"rho2 kept above {prob.pz.rho2_lo:.4g} (the vessel's bound)")
rc = tuning.recertify(built, {"rho2": 0.13}, ("rho2",), raise_on_failure=False)
print("re-certification of rho2 = 0.13:", "ok" if rc["ok"] else f"refused {rc['failures']}",
      rc["checks"]["rho2_bound"])

# %%
print(f"notebook wall time {time.perf_counter() - T_START:.1f} s (size {SIZE!r})")
