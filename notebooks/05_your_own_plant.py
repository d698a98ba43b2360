# Source of 05_your_own_plant.ipynb (percent format); regenerate it with
# `python notebooks/_build.py` after editing.

# %% [markdown]
# # Your own plant: from a Lagrangian to fault-tolerant control
#
# The thesis' schemes apply to any fully actuated Euler-Lagrange system
# `M(q) q'' + C(q, q') q' + D q' + G(q) = tau + fa`. This notebook brings a new one:
#
# 1. **the plant**: a planar two-link arm with point masses at the link ends and a torsional
#    spring at the elbow, written as a kinetic energy `K` and a potential `P` in a few lines;
#    `LagrangianPlant` derives `M`, `C` (Christoffel form) and `G` by automatic differentiation;
# 2. **the design**: the LMI decoupling of chapter 2 (`jaxftc.design.decouple`) for a sensor
#    fault that ties the joint-1 velocity sensor to the joint-1 position sensor, with `T3 = I`;
# 3. **the FTC run**: scheme 1 (two SMOs + FTC1) with a sensor ramp and two actuator steps,
#    against the same law without reconfiguration.
#
# The user code (the cells marked `# --- user code ---`) is under 40 lines; the rest checks and
# plots. **Size**: `JAXFTC_NB_SIZE=small` simulates 10 s with the fault times divided by 3,
# `full` (default) 30 s.

# %%
import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

from jaxftc import design, scenarios
from jaxftc.plants import LagrangianPlant, two_link_closed_form, two_link_params
from jaxftc.scenarios.loader import rho_bounds
from jaxftc.simulate import simulate_jit

SIZE = os.environ.get("JAXFTC_NB_SIZE", "full")
if SIZE not in ("small", "full"):
    raise ValueError(f"JAXFTC_NB_SIZE must be 'small' or 'full', got {SIZE!r}")
T_FINAL, TS = (10.0, 1.0 / 3.0) if SIZE == "small" else (30.0, 1.0)  # horizon (s), time scale
T_START = time.perf_counter()
np.set_printoptions(precision=4, suppress=True)

# %% [markdown]
# ## 1. The plant from its Lagrangian
#
# `q = [q1, q2]` (rad): link 1 from the horizontal, link 2 relative to link 1; masses `m1`,
# `m2` (kg) at the ends of links of lengths `l1`, `l2` (m); gravity along `-y`; a torsional
# spring `k` (N m/rad) at the elbow and viscous joint damping `b` (N m s/rad). The parameters
# are a pytree of arrays, so they can be batched (`vmap`) or differentiated.

# %%
# --- user code ---
def tips(q, p):
    """Planar positions (m) of the two point masses."""
    e1 = jnp.stack([jnp.cos(q[0]), jnp.sin(q[0])])
    e12 = jnp.stack([jnp.cos(q[0] + q[1]), jnp.sin(q[0] + q[1])])
    return p["l1"] * e1, p["l1"] * e1 + p["l2"] * e12


def kinetic(q, qd, p):  # K = 1/2 sum_i m_i |v_i|^2 (J), velocities by forward-mode AD
    _, (v1, v2) = jax.jvp(lambda x: tips(x, p), (q,), (qd,))
    return 0.5 * (p["m1"] * v1 @ v1 + p["m2"] * v2 @ v2)


def potential(q, p):  # P = g sum_i m_i y_i + 1/2 k q2^2 (J)
    y1, y2 = tips(q, p)[0][1], tips(q, p)[1][1]
    return p["g"] * (p["m1"] * y1 + p["m2"] * y2) + 0.5 * p["k"] * q[1] ** 2


params = {k: jnp.asarray(v) for k, v in dict(m1=1.0, m2=0.5, l1=1.0, l2=0.8, g=9.81, k=2.0).items()}
arm = LagrangianPlant(kinetic=kinetic, potential=potential, params=params, m=2,
                      damping_matrix=0.05 * jnp.eye(2), names=("q1", "q2"), units=("rad", "rad"))

# %% [markdown]
# A check against the textbook formulas of a two-link arm (Spong et al., 7.4.2) with the same
# point masses (`lc = l`, `I = 0`): `M` and `C` agree, and `G` differs by the spring torque
# `[0, k q2]`. The Euler-Lagrange property `M' - 2C` skew-symmetric holds.

# %%
q, qd = jnp.array([0.4, -0.9]), jnp.array([0.7, -0.3])
ref = two_link_params(m1=1.0, m2=0.5, l1=1.0, l2=0.8, lc1=1.0, lc2=0.8, I1=0.0, I2=0.0)
M_ref, C_ref, G_ref = two_link_closed_form(q, qd, ref)
print("M(q) =\n", np.asarray(arm.mass(q)))
print("max |M - M_ref| =", float(jnp.abs(arm.mass(q) - M_ref).max()),
      " max |C - C_ref| =", float(jnp.abs(arm.coriolis(q, qd) - C_ref).max()))
print("G - G_ref =", np.asarray(arm.gravity(q) - G_ref), " (k q2 =", 2.0 * float(q[1]), ")")
N = jax.jvp(arm.mass, (q,), (qd,))[1] - 2 * arm.coriolis(q, qd)
print("max |N + N'|, N = M' - 2C:", float(jnp.abs(N + N.T).max()))

# %% [markdown]
# ## 2. The decoupling design
#
# The outputs are `y = [q1, q2, q1', q2'] + Ds fs` (`C_out = I`). With `C_out = I` the sensor
# fault can be decoupled only along directions that tie a velocity sensor to a position sensor
# (`Ds_bottom = -T3 Ds_top`); we take `Ds = [1, 0, -1, 0]'` (a fault `+fs` on the joint-1 angle
# and `-fs` on its rate) and ask for `T3 = I`. `decouple` solves the LMIs (2.29)-(2.33) and
# returns the design only after every check passed. A velocity-only fault direction is refused
# with the reason.

# %%
# --- user code ---
Ds = np.array([[1.0], [0.0], [-1.0], [0.0]])
dres = design.decouple(np.eye(4), Ds, 2, T3_des=np.eye(2))

# %%
print(design.design_report_text(dres))
try:
    design.decouple(np.eye(4), np.array([[0.0], [0.0], [1.0], [0.0]]), 2)
except design.DesignError as err:
    print("\nDs = e3 is refused:", err)

# %% [markdown]
# ## 3. The scenario, with our plant in it
#
# A scenario is a dict (a TOML file once saved). `scenarios.build` knows the built-in plant
# kinds (`auv`, `two_link_arm`), so we start from the built-in `arm-ftc1` (gains, trajectory
# `qd = [0.5 + 0.3 cos(0.5 t), -0.4 + 0.2 cos(0.7 t)]` rad), give it our faults and horizon,
# build it, and swap our plant and design into the `LoopParams` with `dataclasses.replace`
# (`model` is the plant the observers and the controller assume: here the exact one).
# Gains: `K0 = K1 = 4`, `rho1 = 2` (above `|Ds1| max|fs|`), `rho2 = 30` (above
# `max |M^-1 fa|`, checked below for *our* plant), boundary layers `delta1 = delta2 = 0.02`.

# %%
# --- user code ---
faults = [
    {"kind": "ramp_hold", "target": "sensor", "channel": 0, "onset": 8.0 * TS, "magnitude": 0.2,
     "duration": 2.0 * TS},                                                        # rad
    {"kind": "step", "target": "actuator", "channel": 0, "onset": 12.0 * TS, "magnitude": 2.0},   # N m
    {"kind": "step", "target": "actuator", "channel": 1, "onset": 16.0 * TS, "magnitude": -1.0},  # N m
]
sc = scenarios.merge(scenarios.load("arm-ftc1"), {"sim": {"t_final": T_FINAL}})
sc["faults"] = faults
built = scenarios.build(sc, record=("e", "fa", "fa_hat", "fs", "fs_hat"))
lp = dataclasses.replace(built.params, plant=arm, model=arm, design=dres.design)
res = simulate_jit(lp, jax.random.key(0), built.spec)

# %%
# the faults of `built` were mapped with the scenario's Ds: it must be ours
assert np.allclose(np.asarray(built.params.design.Ds), Ds), "scenario Ds differs from the design's"
need = rho_bounds(sc, arm, lp.traj, dres.design, T_FINAL)
g = lp.gains
print(f"rho1 = {float(g.rho1):g} > {need['rho1']:.3g} and rho2 = {float(g.rho2):g} > "
      f"{need['rho2']:.3g} (sufficient bounds [3.12], [3.17] for this plant)")
print(f"{built.spec.n_steps} RK4 steps; wall time so far {time.perf_counter() - T_START:.1f} s")

# %% [markdown]
# ## 4. The FTC run: estimates and tracking, with and without reconfiguration
#
# The comparison runs the same loop with `controller = "noreconf"` (inverse dynamics on the
# raw measurement, no `-fa_hat` term): the static structure lives in `built.spec.loop`.

# %%
spec0 = dataclasses.replace(built.spec, loop=dataclasses.replace(built.spec.loop, controller="noreconf"))
res0 = simulate_jit(lp, jax.random.key(0), spec0)
tr = {k: np.asarray(v) for k, v in res.traj.items()}
tr0 = {k: np.asarray(v) for k, v in res0.traj.items()}
t = tr["t"][:, 0]

fig, ax = plt.subplots(2, 3, figsize=(13, 5.5), sharex=True)
for j, (row, lab) in enumerate(((0, "fault on sensor 1, q1 (rad)"), (2, "fault on sensor 3, q1' (rad/s)"))):
    ax[j, 0].plot(t, Ds[row, 0] * tr["fs"][:, 0], "k-", lw=2, label="actual fault")
    ax[j, 0].plot(t, Ds[row, 0] * tr["fs_hat"][:, 0], "r--", label="estimate")
    ax[j, 0].set_ylabel(lab)
for i in range(2):
    a = ax[0, i + 1]
    a.plot(t, tr["fa"][:, i], "k-", lw=2, label="actual fault")
    a.plot(t, tr["fa_hat"][:, i], "r--", label="estimate fa_hat")
    a.set_ylabel(f"fa{i + 1}, joint {i + 1} (N m)")
    a = ax[1, i + 1]
    a.semilogy(t, np.maximum(np.abs(tr["e"][:, i]), 1e-16), "r-", label="FTC1")
    a.semilogy(t, np.maximum(np.abs(tr0["e"][:, i]), 1e-16), "b-", label="no reconfiguration")
    a.set_ylabel(f"|q{i + 1} - q{i + 1}d| (rad)")
for a in ax.flat:
    a.grid(alpha=0.3)
    a.legend(fontsize=8, loc="best")
for a in ax[1]:
    a.set_xlabel("time (s)")
fig.suptitle("Two-link arm with an elastic elbow (LagrangianPlant): scheme 1 / FTC1")
fig.tight_layout()
plt.show()

# %%
first = min(f["onset"] for f in faults)
w = t >= first
last = t >= max(f["onset"] for f in faults) + 1.0
def fmt(v):
    return ", ".join(f"{x:.2e}" for x in np.atleast_1d(v))


print(f"max |q - qd| after the first fault (rad): FTC1 {fmt(np.abs(tr['e'][w]).max(0))}; "
      f"no reconfiguration {fmt(np.abs(tr0['e'][w]).max(0))}")
print(f"over the last {t[-1] - t[last][0]:.1f} s: mean |fa_hat - fa| {fmt(np.abs(tr['fa_hat'] - tr['fa'])[last].mean(0))} "
      f"N m, mean |fs_hat - fs| {fmt(np.abs(tr['fs_hat'] - tr['fs'])[last].mean())} rad")
if not np.abs(tr["e"][w]).max() < 0.1 * np.abs(tr0["e"][w]).max():
    raise RuntimeError("FTC1 should track at least 10x better than no reconfiguration here")

# %% [markdown]
# The sensor ramp (0.2 rad on the joint-1 angle, -0.2 rad/s on its rate) and the two torque
# steps are reconstructed, and FTC1 keeps both joints on the reference, while without
# reconfiguration the faults show up in the tracking. From here:
#
# - `LoopParams.model` different from `plant` (e.g. `dataclasses.replace(arm, params=...)`
#   with other masses) studies model mismatch;
# - `jaxftc.simulate.monte_carlo(lp, keys, spec, params_axes=...)` batches realisations
#   (noise, current, faults or plant parameters along a leading axis);
# - `scenarios.to_toml(sc)` saves the scenario part; the plant, being code, stays in Python.

# %%
print(f"notebook wall time {time.perf_counter() - T_START:.1f} s (size {SIZE!r})")
