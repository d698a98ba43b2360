"""Every bound of the proofs in one place, used by the scenario loader (warnings), the tuner
(its constraint maps and re-certification) and the design checks alike.

- the RK4 accuracy bound on a boundary layer (reference §3): ``k dt < STIFF_MAX`` for each
  sliding-mode gain over its boundary layer ``k`` (:func:`stiffness`);
- the sufficient sliding gains of the observers from the declared ``[bounds]``:
  ``rho1 > |Ds1| |fs_max|`` [3.12] and ``rho2 > max_t max_{|f_i| <= fa_max_i} |M(xd(t))^-1 f|
  + (the same for dc_max)`` [3.17] (:func:`rho_bounds`);
- the reaching condition of the FTC2 controller (4.6): ``rho_c > |M^-1 fa| + |Delta_f -
  Delta_f_nom|`` (:func:`rho_c_bound`).

Plain NumPy in, floats out: the callers read their scenario sections themselves.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from jaxftc._pytree import host_leaf

#: RK4 accuracy bound of reference §3 on (boundary-layer gain) * dt
STIFF_MAX = 2.5
#: what each boundary-layer gain of :func:`stiffness` is (for messages)
STIFFNESS_LABELS = {"sensor": "sensor observer rho1 lambda_max(P02) / delta1",
                    "actuator": "actuator observer rho2 / delta2",
                    "controller": "controller rho_c / delta_c"}


def stiffness(*, rho1=None, delta1=None, P02=None, rho2=None, delta2=None, rho_c=None,
              delta_c=None) -> dict[str, float]:
    """The boundary-layer gains ``k`` (1/s) whose ``k dt`` must stay below :data:`STIFF_MAX`
    (those whose gains are given): ``sensor = rho1 lambda_max(P02) / delta1``,
    ``actuator = rho2 / delta2`` and ``controller = rho_c / delta_c``."""
    out = {}
    if rho1 is not None:
        lam_max = float(np.linalg.eigvalsh(np.asarray(P02)).max())
        out["sensor"] = float(rho1) * lam_max / float(delta1)
    if rho2 is not None:
        out["actuator"] = float(rho2) / float(delta2)
    if rho_c is not None:
        out["controller"] = float(rho_c) / float(delta_c)
    return out


@jax.jit
def _rho2(model, traj, signs, fa, dc, ts):
    """``max_t [max over the box vertices signs * fa of |M(xd(t))^-1 f| + the same for dc]``
    [3.17] over the reference samples ``ts``: one program (traced once per model structure)."""
    def need(t):
        Minv = jnp.linalg.inv(model.mass(traj(t)[0]))
        box = lambda v: jnp.max(jnp.linalg.norm((signs * v[None, :]) @ Minv.T, axis=1))  # noqa: E731
        return box(fa) + box(dc)

    return jnp.max(jax.vmap(need)(ts))


def rho_bounds(fs_max, fa_max, dc_max, model, traj, Ds1, t_final: float) -> dict[str, float]:
    """Sufficient lower bounds on the SMO gains (reference §3): ``rho1 > |Ds1| |fs_max|``
    [3.12] when ``fs_max`` is given and ``rho2 > max_t max_{|f_i| <= fa_max_i} |M(xd(t))^-1 f|
    + (the same for dc_max)`` [3.17] over 200 samples of the reference trajectory when
    ``fa_max`` or ``dc_max`` is (``fa_max``, ``dc_max``: (m,) arrays or None)."""
    m = model.m
    out: dict[str, float] = {}
    if fs_max is not None:
        fs = np.atleast_1d(np.asarray(fs_max, dtype=float))
        out["rho1"] = float(np.linalg.norm(np.asarray(Ds1), 2) * np.linalg.norm(fs))
    if fa_max is not None or dc_max is not None:
        fa = np.zeros(m) if fa_max is None else np.asarray(fa_max, dtype=float)
        dc = np.zeros(m) if dc_max is None else np.asarray(dc_max, dtype=float)
        ts = jnp.linspace(0.0, t_final, 200)

        # |M^-1 f| is convex in f: its max over the box |f_i| <= f_max_i is at a vertex
        signs = host_leaf(np.array(np.meshgrid(*[[-1.0, 1.0]] * m)).reshape(m, -1).T)
        out["rho2"] = float(_rho2(model, traj, signs, host_leaf(fa), host_leaf(dc), ts))
    return out


def rho_c_bound(fa_max, current: Mapping, model, traj, Ds1, t_final: float) -> float | None:
    """Lower bound for the FTC2 sliding gain ``rho_c`` (none is declared in the code; the
    choice of docs/tuning.md): the reaching condition of (4.6), ``rho_c > |M^-1 fa| + |Delta_f
    - Delta_f_nom|``, over the declared ``fa_max`` box and a current mismatch box
    ``|dc0 - dc_nom| + 3 sqrt(q_w t_final)`` per component (3 sigma of the random walk over the
    horizon; ``current``: the scenario's [current] section), maximised over 200 samples of the
    reference as in :func:`rho_bounds` [3.17]. ``None`` when neither a fault bound nor a
    current is declared."""
    m = model.m
    vec = lambda x: np.broadcast_to(np.asarray(x, dtype=float), (m,))  # noqa: E731
    mis = np.zeros(m)
    if current["enabled"]:
        dc0 = vec(current["dc0"])
        nom = dc0 if current["dc_nom"] is None else vec(current["dc_nom"])
        mis = np.abs(dc0 - nom) + 3.0 * np.sqrt(vec(current["q_w"]) * t_final)
    if fa_max is None and not np.any(mis > 0):
        return None
    force = current["mapping"] == "force"
    fa = vec(0.0 if fa_max is None else fa_max)
    dc = np.asarray(mis.tolist() if force else vec(0.0), dtype=float)
    out = rho_bounds(None, fa, dc, model, traj, Ds1, t_final)["rho2"]
    return float(out if force else out + np.linalg.norm(mis))
