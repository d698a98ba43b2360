"""The parameter constraint maps: unconstrained ``u`` <-> physical gains, keeping the
conditions of the proofs (the RK4 stiffness bound, the rho bounds, ``K1 > T3`` for scheme 2).

One table, from which :func:`to_physical` and :func:`from_physical` both derive:
:data:`POSITIVE` (``lo + softplus(u)``), ``lambda1`` (above the sensor observer's RK4 bound
when ``delta1`` is fixed) and :data:`PAIRS` (each sliding gain over its boundary layer). A
user's declared parameter (``controller.kp``, :class:`jaxftc.observers.Param`) is mapped by
its declared bounds: ``softplus(u)`` (positive), ``lo + (hi - lo) sigmoid(u)`` (an interval)
or ``u`` (none); an ``mm`` matrix by its diagonal.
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
    is_user,
)
from jaxftc.closedloop import LoopParams
from jaxftc.design.bounds import STIFF_MAX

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
    #: the tuned declared parameters: ``((name, Param), ...)``, ``name`` like ``controller.kp``
    user: tuple = ()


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
        **user_values(params),
    }


def user_values(params: LoopParams) -> dict[str, Any]:
    """``{"controller.kp": value, ...}`` of ``params.user`` (a matrix: its diagonal)."""
    return {f"{where}.{k}": (jnp.diagonal(v) if jnp.ndim(v) == 2 else v)
            for where, tab in params.user.items() for k, v in tab.items()}


def _user_to(u, pr):
    """A declared parameter from ``u`` by its bounds (module docstring)."""
    if pr.bounds == "positive":
        return _sp(u)
    if isinstance(pr.bounds, tuple):
        lo, hi = (float(x) for x in pr.bounds)
        return lo + (hi - lo) * _sg(u)
    return u


def _user_from(name: str, a, pr):
    """Inverse of :func:`_user_to` (a value outside the declared bounds raises naming it)."""
    a = np.asarray(a, dtype=float)
    if pr.bounds == "positive":
        if np.any(a <= 0):
            raise ValueError(f"{name} = {a.tolist()} must be > 0 to be tuned (declared "
                             "positive)")
        return np.vectorize(_sp_inv)(a) if a.ndim else _sp_inv(a)
    if isinstance(pr.bounds, tuple):
        lo, hi = (float(x) for x in pr.bounds)
        f = np.vectorize(lambda x: _logit((x - lo) / (hi - lo),
                                          f"{name} = {x:.6g} in ({lo:g}, {hi:g})"))
        return f(a)[()]  # [()]: a 0-d result as a scalar, an n-d one unchanged
    return a


#: the gains that are ``lo + softplus(u)`` (``lo``: ``Parametrisation.k1_lo`` for ``K1``, else 0)
POSITIVE = ("K0", "K1", "tau_f", "omega_e")


@dataclasses.dataclass(frozen=True)
class SlidingPair:
    """A sliding gain ``rho`` over its boundary layer ``delta``: ``rho > lo`` (the
    ``Parametrisation`` field ``lo``: the bound of ``why``) and the RK4 bound ``rho f / delta
    dt < stiff_max`` with ``f = lambda_max(P02) = 1 / (2 lambda1)`` when ``scaled`` (the sensor
    observer), else ``f = 1`` (:mod:`jaxftc.design.bounds`).

    Both maps derive from it: tuned together, ``rho = lo + softplus(u_rho)`` and ``delta = rho
    f dt / (stiff_max sigmoid(u_delta))``; ``rho`` alone lies in ``(lo, stiff_max delta / (f
    dt))`` (a sigmoid); ``delta`` alone is the same ratio with ``rho`` fixed."""

    rho: str
    delta: str
    lo: str
    why: str
    gain: str
    scaled: bool = False
    widen: str = ""


#: the sliding pairs in the order the maps apply them (the sensor observer after ``lambda1``)
PAIRS = (
    SlidingPair("rho1", "delta1", "rho1_lo", "|Ds1| fs_max [3.12]",
                "rho1 lambda_max(P02) / delta1", scaled=True, widen=" or widen it"),
    SlidingPair("rho2", "delta2", "rho2_lo", "[3.17]", "rho2 / delta2"),
    SlidingPair("rho_c", "delta_c", "rho_c_lo", "the FTC2 reaching condition, docs/tuning.md",
                "rho_c / delta_c"),
)


def _times(x, f):
    """``x f`` (``f`` None: ``x``, no operation)."""
    return x if f is None else x * f


def _lambda1_lo(v, pz: Parametrisation):
    """The lower bound of a tuned ``lambda1``: with ``delta1`` fixed, the RK4 bound of the
    sensor observer ``rho1 / (2 lambda1 delta1) dt < stiff_max`` (``rho1`` at its bound when
    tuned too); else 0."""
    if "delta1" in pz.names:
        return 0.0
    rho1_lo = pz.rho1_lo if "rho1" in pz.names else v["rho1"]
    return rho1_lo * pz.dt / (2.0 * pz.stiff_max * v["delta1"])


def to_physical(u: Mapping[str, jax.Array], params: LoopParams,
                pz: Parametrisation) -> dict[str, jax.Array]:
    """Map the unconstrained ``u`` to physical values (all of :data:`TUNABLE`; untuned ones
    from ``params``) by :data:`POSITIVE`, ``lambda1`` and :data:`PAIRS`. Differentiable; keeps
    the conditions of the module docstring."""
    v = base_values(params)
    names, S, dt = pz.names, pz.stiff_max, pz.dt
    for name in POSITIVE:
        if name in names:
            v[name] = (pz.k1_lo if name == "K1" else 0.0) + _sp(u[name])
    if "lambda1" in names:
        v["lambda1"] = _lambda1_lo(v, pz) + _sp(u["lambda1"])
    pmax = 1.0 / (2.0 * v["lambda1"])  # lambda_max(P02), P02 = I / (2 lambda1)
    for pr in PAIRS:
        f, lo, rho, delta = (pmax if pr.scaled else None), getattr(pz, pr.lo), pr.rho, pr.delta
        if rho in names:
            if delta in names:
                v[rho] = lo + _sp(u[rho])
            else:
                hi = S * v[delta] / dt if f is None else S * v[delta] / (f * dt)
                v[rho] = lo + (hi - lo) * _sg(u[rho])
        if delta in names:
            v[delta] = _times(v[rho], f) * dt / (S * _sg(u[delta]))
    for name, pr in pz.user:
        if name in names:
            v[name] = _user_to(u[name], pr)
    return v


def from_physical(values: Mapping[str, Any], params: LoopParams,
                  pz: Parametrisation) -> dict[str, jax.Array]:
    """Inverse of :func:`to_physical` for the tuned names, from the same table (values outside
    the admissible set raise ``ValueError`` naming the parameter and its bounds)."""
    g, d = params.gains, params.design
    k = d.Aq4.shape[-1]
    base = {"K0": np.diagonal(np.asarray(g.K0)), "K1": np.diagonal(np.asarray(g.K1)),
            "lambda1": np.trace(np.asarray(d.L1) - np.asarray(d.Aq4)) / k,
            **{n: np.asarray(getattr(g, n), dtype=float)
               for n in _SCALARS},
            **{k: np.asarray(x, dtype=float) for k, x in user_values(params).items()}}
    v = {**base, **{k: np.asarray(values[k], dtype=float) for k in pz.names if k in values}}
    names, S, dt = pz.names, pz.stiff_max, pz.dt
    u: dict[str, jax.Array] = {}
    for name in POSITIVE:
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
        lam_lo = _lambda1_lo({n: float(v[n]) for n in ("rho1", "delta1")}, pz)
        if not lam > lam_lo:
            raise ValueError(f"lambda1 = {lam:.6g} must be above {lam_lo:.6g} (RK4 bound "
                             f"rho1 / (2 lambda1 delta1) dt < {S} with delta1 fixed)")
        u["lambda1"] = jnp.asarray(_sp_inv(lam - lam_lo))
    pmax = 1.0 / (2.0 * lam)
    for pr in PAIRS:
        f, lo, rho, delta = (pmax if pr.scaled else None), getattr(pz, pr.lo), pr.rho, pr.delta
        r, dv = float(v[rho]), float(v[delta])
        if rho in names:
            if delta in names:
                if not r > lo:
                    raise ValueError(f"{rho} = {r:.6g} must be above its bound {lo:.6g} "
                                     f"({pr.why})")
                u[rho] = jnp.asarray(_sp_inv(r - lo))
            else:
                hi = S * dv / dt if f is None else S * dv / (f * dt)
                if not hi > lo:
                    raise ValueError(f"{rho} cannot be tuned with {delta} = {dv:.4g} fixed: its "
                                     f"RK4 ceiling {hi:.4g} is below its bound {lo:.4g}; tune "
                                     f"{delta} too{pr.widen}")
                u[rho] = jnp.asarray(_logit((r - lo) / (hi - lo),
                                            f"{rho} = {r:.6g} in ({lo:.6g}, {hi:.6g})"))
        if delta in names:
            s = _times(r, f) * dt / (S * dv)
            u[delta] = jnp.asarray(_logit(s, f"{delta} = {dv:.6g} (stiffness {pr.gain} * dt = "
                                             f"{S * s:.4g}, must be < {S})"))
    for name, pr in pz.user:
        if name in names:
            u[name] = jnp.asarray(_user_from(name, v[name], pr))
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
    if any(is_user(n) for n in names):
        user = {w: dict(tab) for w, tab in params.user.items()}
        for n in names:
            if is_user(n):
                where, k = n.split(".", 1)
                old = user[where][k]
                val = jnp.asarray(values[n], dtype=old.dtype)
                user[where][k] = jnp.diag(val) if jnp.ndim(old) == 2 else val
        out = dataclasses.replace(out, user=user)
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
    keys = [k for k in TUNABLE if k in u] + sorted(k for k in u if k not in TUNABLE)
    return {k: jnp.asarray(u[k], dtype=jnp.float64) for k in keys}


def _plain(x) -> Any:
    a = np.asarray(x, dtype=float)
    return a.tolist() if a.ndim else float(a)
