"""The parameter constraint maps: unconstrained ``u`` <-> physical gains, keeping the
conditions of the proofs (the RK4 stiffness bound, the rho bounds, ``K1 > T3`` for scheme 2).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxftc._tuning_names import (
    TUNABLE,
)
from jaxftc.closedloop import LoopParams
from jaxftc.design.bounds import STIFF_MAX  # noqa: F401  (tuning.STIFF_MAX: its old home)

#: the scalar gains (``Gains`` fields) the tuner can move
_SCALARS = ("rho1", "rho2", "delta1", "delta2", "tau_f", "rho_c", "delta_c", "omega_e")


@dataclasses.dataclass(frozen=True)
class Parametrisation:
    """Static description of the map ``u -> physical`` (hashable: a jit static argument).

    Attributes:
        names: the tuned parameters (subset of :data:`TUNABLE`, in that order).
        m: coordinates. k: rows of ``Aq4`` (``n - m``). dt: step (s).
        rho1_lo, rho2_lo, rho_c_lo: lower bounds (0: none declared). stiff_max: the bound on
        ``k dt``. k1_lo: lower bound of each diagonal entry of ``K1`` (scheme 2: ``lambda_max``
        of the symmetric part of ``T3``, the KYP condition ``K1 > T3``; else 0).
    """

    names: tuple[str, ...]
    m: int
    k: int
    dt: float
    rho1_lo: float
    rho2_lo: float
    stiff_max: float = STIFF_MAX
    rho_c_lo: float = 0.0
    k1_lo: float = 0.0


_sp = jax.nn.softplus


_sg = jax.nn.sigmoid


def _sp_inv(y: float) -> float:
    y = float(y)
    if not y > 0:
        raise ValueError(f"softplus inverse needs a positive value, got {y}")
    return y + math.log(-math.expm1(-y))


def _logit(p: float, what: str) -> float:
    p = float(p)
    if not 0.0 < p < 1.0:
        raise ValueError(f"{what}: the initial value is outside its admissible interval "
                         f"(fraction {p:.6g} of it, must be in (0, 1))")
    return math.log(p) - math.log1p(-p)


def base_values(params: LoopParams) -> dict[str, jax.Array]:
    """The current values of every tunable parameter in ``params`` (K0/K1: diagonals;
    ``lambda1`` from ``L1 - Aq4 = lambda1 I``)."""
    g, d = params.gains, params.design
    k = d.Aq4.shape[-1]
    return {
        "K0": jnp.diagonal(g.K0), "K1": jnp.diagonal(g.K1), "rho1": g.rho1, "rho2": g.rho2,
        "lambda1": jnp.trace(d.L1 - d.Aq4) / k, "delta1": g.delta1, "delta2": g.delta2,
        "tau_f": g.tau_f, "rho_c": g.rho_c, "delta_c": g.delta_c, "omega_e": g.omega_e,
    }


def to_physical(u: Mapping[str, jax.Array], params: LoopParams,
                pz: Parametrisation) -> dict[str, jax.Array]:
    """Map the unconstrained ``u`` to physical values (all of :data:`TUNABLE`; untuned ones
    from ``params``). Differentiable; keeps the conditions of the module docstring."""
    v = base_values(params)
    names, S, dt = pz.names, pz.stiff_max, pz.dt
    for name in ("K0", "K1", "tau_f", "omega_e"):
        if name in names:
            v[name] = (pz.k1_lo if name == "K1" else 0.0) + _sp(u[name])
    if "lambda1" in names:
        lam_lo = 0.0
        if "delta1" not in names:
            rho1_lo = pz.rho1_lo if "rho1" in names else v["rho1"]
            lam_lo = rho1_lo * dt / (2.0 * S * v["delta1"])
        v["lambda1"] = lam_lo + _sp(u["lambda1"])
    pmax = 1.0 / (2.0 * v["lambda1"])  # lambda_max(P02), P02 = I / (2 lambda1)
    if "rho1" in names:
        if "delta1" in names:
            v["rho1"] = pz.rho1_lo + _sp(u["rho1"])
        else:
            hi = S * v["delta1"] / (pmax * dt)
            v["rho1"] = pz.rho1_lo + (hi - pz.rho1_lo) * _sg(u["rho1"])
    if "delta1" in names:
        v["delta1"] = v["rho1"] * pmax * dt / (S * _sg(u["delta1"]))
    for rho, delta, lo in (("rho2", "delta2", pz.rho2_lo), ("rho_c", "delta_c", pz.rho_c_lo)):
        # rho / delta * dt < S (reference §3) and rho > lo: the same map for both pairs
        if rho in names:
            if delta in names:
                v[rho] = lo + _sp(u[rho])
            else:
                hi = S * v[delta] / dt
                v[rho] = lo + (hi - lo) * _sg(u[rho])
        if delta in names:
            v[delta] = v[rho] * dt / (S * _sg(u[delta]))
    return v


def from_physical(values: Mapping[str, Any], params: LoopParams,
                  pz: Parametrisation) -> dict[str, jax.Array]:
    """Inverse of :func:`to_physical` for the tuned names (values outside the admissible set
    raise ``ValueError`` naming the parameter and its bounds)."""
    g, d = params.gains, params.design
    k = d.Aq4.shape[-1]
    base = {"K0": np.diagonal(np.asarray(g.K0)), "K1": np.diagonal(np.asarray(g.K1)),
            "lambda1": np.trace(np.asarray(d.L1) - np.asarray(d.Aq4)) / k,
            **{n: np.asarray(getattr(g, n), dtype=float)
               for n in _SCALARS}}
    v = {**base, **{k: np.asarray(values[k], dtype=float) for k in pz.names if k in values}}
    names, S, dt = pz.names, pz.stiff_max, pz.dt
    u: dict[str, jax.Array] = {}
    for name in ("K0", "K1", "tau_f", "omega_e"):
        if name in names:
            lo = pz.k1_lo if name == "K1" else 0.0
            a = (np.atleast_1d(v[name]) if name in ("K0", "K1") else v[name]) - lo
            if np.any(a <= 0):
                raise ValueError(f"{name} must be above {lo:g} to be tuned"
                                 + (" (scheme 2: K1 > T3 for KYP)" if lo else "")
                                 + f", got {(a + lo).tolist()}")
            u[name] = jnp.asarray(np.vectorize(_sp_inv)(a) if np.ndim(a) else _sp_inv(a))
    lam = float(v["lambda1"])
    if "lambda1" in names:
        lam_lo = 0.0
        if "delta1" not in names:
            rho1_lo = pz.rho1_lo if "rho1" in names else float(v["rho1"])
            lam_lo = rho1_lo * dt / (2.0 * S * float(v["delta1"]))
        if not lam > lam_lo:
            raise ValueError(f"lambda1 = {lam:.6g} must be above {lam_lo:.6g} (RK4 bound "
                             f"rho1 / (2 lambda1 delta1) dt < {S} with delta1 fixed)")
        u["lambda1"] = jnp.asarray(_sp_inv(lam - lam_lo))
    pmax = 1.0 / (2.0 * lam)
    rho1 = float(v["rho1"])
    if "rho1" in names:
        if "delta1" in names:
            if not rho1 > pz.rho1_lo:
                raise ValueError(f"rho1 = {rho1:.6g} must be above its bound {pz.rho1_lo:.6g} "
                                 "(|Ds1| fs_max [3.12])")
            u["rho1"] = jnp.asarray(_sp_inv(rho1 - pz.rho1_lo))
        else:
            hi = S * float(v["delta1"]) / (pmax * dt)
            if not hi > pz.rho1_lo:
                raise ValueError(f"rho1 cannot be tuned with delta1 = {float(v['delta1']):.4g} "
                                 f"fixed: its RK4 ceiling {hi:.4g} is below its bound "
                                 f"{pz.rho1_lo:.4g}; tune delta1 too or widen it")
            u["rho1"] = jnp.asarray(_logit((rho1 - pz.rho1_lo) / (hi - pz.rho1_lo),
                                           f"rho1 = {rho1:.6g} in ({pz.rho1_lo:.6g}, {hi:.6g})"))
    if "delta1" in names:
        s = rho1 * pmax * dt / (S * float(v["delta1"]))
        u["delta1"] = jnp.asarray(_logit(s, f"delta1 = {float(v['delta1']):.6g} (stiffness "
                                            f"rho1 lambda_max(P02) / delta1 * dt = {S * s:.4g}"
                                            f", must be < {S})"))
    pairs = (("rho2", "delta2", pz.rho2_lo, "[3.17]"),
             ("rho_c", "delta_c", pz.rho_c_lo, "the FTC2 reaching condition, docs/tuning.md"))
    for rho, delta, lo, why in pairs:
        r = float(v[rho])
        dv = float(v[delta])
        if rho in names:
            if delta in names:
                if not r > lo:
                    raise ValueError(f"{rho} = {r:.6g} must be above its bound {lo:.6g} ({why})")
                u[rho] = jnp.asarray(_sp_inv(r - lo))
            else:
                hi = S * dv / dt
                if not hi > lo:
                    raise ValueError(f"{rho} cannot be tuned with {delta} = {dv:.4g} fixed: its "
                                     f"RK4 ceiling {hi:.4g} is below its bound {lo:.4g}; tune "
                                     f"{delta} too")
                u[rho] = jnp.asarray(_logit((r - lo) / (hi - lo),
                                            f"{rho} = {r:.6g} in ({lo:.6g}, {hi:.6g})"))
        if delta in names:
            s = r * dt / (S * dv)
            u[delta] = jnp.asarray(_logit(s, f"{delta} = {dv:.6g} (stiffness {rho} / {delta} * "
                                             f"dt = {S * s:.4g}, must be < {S})"))
    return canonical(u)


def inject(params: LoopParams, values: Mapping[str, jax.Array],
           names: Sequence[str]) -> LoopParams:
    """``params`` with the named physical values put in (``dataclasses.replace``); a tuned
    ``lambda1`` rebuilds ``L1 = Aq4 + lambda1 I`` and ``P02 = I / (2 lambda1)`` (Q02 = I)."""
    g = params.gains
    ch: dict[str, Any] = {}
    for k in ("K0", "K1"):
        if k in names:
            ch[k] = jnp.diag(values[k])
    for k in _SCALARS:
        if k in names:
            ch[k] = jnp.asarray(values[k], dtype=g.rho1.dtype)
    out = dataclasses.replace(params, gains=dataclasses.replace(g, **ch))
    if "lambda1" in names:
        d = params.design
        eye = jnp.eye(d.Aq4.shape[-1], dtype=d.Aq4.dtype)
        lam = values["lambda1"]
        out = dataclasses.replace(out, design=dataclasses.replace(
            d, L1=d.Aq4 + lam * eye, P02=eye / (2.0 * lam)))
    return out


def canonical(u: Mapping[str, Any]) -> dict[str, jax.Array]:
    """``u`` as strongly typed float64 arrays in :data:`TUNABLE` order, so every evaluation
    hits the same compiled program (a weakly typed leaf would recompile)."""
    return {k: jnp.asarray(u[k], dtype=jnp.float64) for k in TUNABLE if k in u}


def _plain(x) -> Any:
    a = np.asarray(x, dtype=float)
    return a.tolist() if a.ndim else float(a)
