"""Build a validated scenario: the plant, the checked design, the gains and the closed loop's
:class:`~jaxftc.closedloop.LoopParams` and :class:`~jaxftc.simulate.SimSpec`, as one
:class:`~jaxftc.scenarios.built.BuiltScenario`.

Reading, merging and validating live in :mod:`jaxftc.scenarios.schema`.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from jaxftc import fault_specs
from jaxftc.scenarios.built import BuiltScenario, Residuals, channel_names
from jaxftc.scenarios.plants import (
    _check_mass,
    _check_plants,
    check_design_Ds,
    check_sizes,
    plants_of,
)
from jaxftc.scenarios.schema import (
    SCHEMA,
    FaultOutsideHorizonWarning,
    HorizonRoundedWarning,
    ScenarioError,
    check_steps,
    section,
    validate,
)

# JAX and the closed loop are imported where a scenario is built, so that listing, showing and
# validating scenarios (``jaxftc list``/``show``) stays well under a second.
if TYPE_CHECKING:  # pragma: no cover
    from jaxftc.closedloop import Gains, LoopConfig

__all__ = ["build", "build_design", "rebuild", "rho_bounds", "rho_c_bound", "scenario_dict",
           "scheme2_for_scenario", "user_params"]


def _vec(v, k: int, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim == 0:
        return np.full(k, float(a))
    if a.shape != (k,):
        raise ScenarioError(f"{what} must be a scalar or a list of length {k}, got shape "
                            f"{a.shape}")
    return a


def _mat(v, k: int, what: str) -> np.ndarray:
    """Scalar -> s I; list of k -> diag; k x k -> matrix."""
    a = np.asarray(v, dtype=float)
    if a.ndim == 0:
        return float(a) * np.eye(k)
    if a.shape == (k,):
        return np.diag(a)
    if a.shape == (k, k):
        return a
    raise ScenarioError(f"{what} must be a scalar, a diagonal of length {k} or a {k}x{k} "
                        f"matrix, got shape {a.shape}")


def build_design(sc: Mapping, m: int):
    """The checked design of a scenario's [design] table."""
    from jaxftc import design as dz

    sec = section(sc, "design")
    n = 2 * m
    C_out = np.eye(n) if sec["C_out"] == "identity" else np.asarray(sec["C_out"], dtype=float)
    Ds = np.asarray(sec["Ds"], dtype=float)
    if Ds.ndim == 1:
        Ds = Ds[:, None]
    if Ds.shape[0] != n:
        raise ScenarioError(f"design.Ds must have n = {n} rows (the plant has m = {m} "
                            f"coordinates), got shape {Ds.shape}")
    method = sec["method"]
    lam = float(sec["lambda1"])
    if method in ("printed", "printed_T3_identity"):
        thesis_Ds = np.asarray(SCHEMA["design"]["Ds"], dtype=float)[:, None]
        if m != 3 or Ds.shape != thesis_Ds.shape or not np.array_equal(Ds, thesis_Ds) or \
                not (isinstance(sec["C_out"], str) or np.array_equal(C_out, np.eye(n))):
            raise ScenarioError(
                f"design.method = {method!r} uses the thesis' printed matrices, made for the "
                f"AUV (m = 3), C_out = identity and Ds = {SCHEMA['design']['Ds']}; this "
                f"scenario has m = {m}, Ds = {Ds[:, 0].tolist() if Ds.shape[1] == 1 else Ds.tolist()}"
                "; set design.method = \"lmi\" to design for it")
    if method == "printed":
        return dz.thesis_printed_design(lambda1=lam)
    if method == "printed_T3_identity":
        return dz.repaired_thesis_design(lambda1=lam)
    if method == "lmi":
        T3 = None if sec["T3_des"] is None else _mat(sec["T3_des"], m, "design.T3_des")
        return dz.decouple(C_out, Ds, m, T3_des=T3, lambda1=lam)
    if method == "matrices":
        if sec["S0"] is None:
            raise ScenarioError("design.method = 'matrices' needs design.S0 (and optionally "
                                "design.L0)")
        L0 = None if sec["L0"] is None else np.asarray(sec["L0"], dtype=float)
        return dz.from_matrices(C_out, Ds, np.asarray(sec["S0"], dtype=float), L0,
                                lambda1=lam)
    raise ScenarioError(f"unknown design.method {method!r}; valid: ['printed', "
                        "'printed_T3_identity', 'lmi', 'matrices']")


def build(sc: Mapping, *, record: tuple[str, ...] = ("e", "tau", "fa", "fa_hat", "fs",
                                                        "fs_hat", "rfa", "rfs"),
          reduce: tuple[str, ...] = (), exceed: tuple[str, ...] = (),
          decimate: int | None = None, t_final: float | None = None, plant=None,
          model=None, design=None) -> BuiltScenario:
    """Turn a (loaded) scenario into a :class:`BuiltScenario`: :class:`LoopParams`,
    :class:`SimSpec`, the checked design, the fault and residual channels.

    ``record``/``reduce``/``exceed`` choose the outputs (see :class:`SimSpec`); ``decimate``
    and ``t_final`` override the scenario's [sim] values. ``plant`` (and ``model``, default
    the plant) replace the scenario's [plant]/[model] tables with your own
    :class:`~jaxftc.plants.ELPlant` (e.g. a :class:`~jaxftc.plants.LagrangianPlant`); every
    check (mass matrix, sizes, design size, rho bounds, RK4 stiffness) then runs on it.
    ``design``: a :class:`~jaxftc.design.DesignResult` to use instead of the scenario's
    [design] table; its ``Ds`` must be the scenario's ``design.Ds`` (the faults and the
    residual channels are mapped through it), else :class:`ScenarioError`.

    To build again with other outputs or another horizon while keeping a built scenario's
    plant, model and design, use :func:`rebuild`.
    """
    from jaxftc import inputs
    from jaxftc._pytree import host_leaf
    from jaxftc.closedloop import Gains, LoopConfig, LoopParams
    from jaxftc.disturbances import MAPPINGS, Current, Noise
    from jaxftc.faults import build_faults
    from jaxftc.simulate import DRAWS, SimSpec
    from jaxftc.trajectory import trajectory

    inputs.build_args(sc, record=record, reduce=reduce, exceed=exceed, decimate=decimate,
                      t_final=t_final)
    validate(sc)
    if plant is None:
        plant, model0 = plants_of(sc)
        model = model0 if model is None else model
    elif model is None:
        model = plant
    _check_plants(plant, model)
    check_sizes(sc, plant)
    m, n = plant.m, plant.n

    simsec = section(sc, "sim")
    dt = float(simsec["dt"])
    if not dt > 0:
        raise ScenarioError(f"sim.dt must be > 0 s, got {dt}")
    tf = float(simsec["t_final"] if t_final is None else t_final)
    if not tf > 0:
        raise ScenarioError(f"sim.t_final must be > 0 s, got {tf}")
    check_steps(tf, dt, "sim.t_final" if t_final is None else "t_final (--t-final)")
    n_steps = int(round(tf / dt))
    if n_steps >= 1 and abs(n_steps * dt - tf) > 1e-9 * tf:
        warnings.warn(f"t_final = {tf:g} s is not a multiple of sim.dt = {dt:g} s: the run "
                      f"has n_steps = round(t_final / dt) = {n_steps} steps, a horizon of "
                      f"{n_steps * dt:g} s; give a multiple of sim.dt to silence this",
                      HorizonRoundedWarning, stacklevel=2)
    if n_steps < 1:
        raise ScenarioError(f"t_final = {tf:g} s is shorter than one step (sim.dt = {dt:g} s): "
                            "n_steps = round(t_final / dt) must be >= 1; lower sim.dt or raise "
                            "the horizon")
    late = fault_specs.late(sc.get("faults", []) or [], tf)
    if late:
        warnings.warn(f"fault(s) {[i for i, _ in late]} start at or after t_final = {tf:g} s "
                      "and never act in this run (onsets " + ", ".join(
                          f"{on:g} s" for _, on in late)
                      + "); raise the horizon to see them", FaultOutsideHorizonWarning,
                      stacklevel=2)

    noise = section(sc, "noise")
    Ts = float(noise["Ts"])
    hold = simsec["hold_steps"]
    if hold is None:
        hold = int(round(Ts / dt))
        if noise["enabled"] and abs(hold * dt - Ts) > 1e-9 * Ts:
            raise ScenarioError(f"noise.Ts = {Ts} s must be a multiple of sim.dt = {dt} s")
    hold = max(int(hold), 1)

    loopsec = section(sc, "loop")
    cur = section(sc, "current")
    stochastic = bool(noise["enabled"]) or bool(cur["enabled"])
    try:
        cfg = LoopConfig(controller=loopsec["controller"], observers=bool(loopsec["observers"]),
                         actuator_observer=loopsec["actuator_observer"], stochastic=stochastic,
                         residual=loopsec["residual"])
    except ValueError as e:  # an unknown kind stays an UnknownKindError (a ScenarioError)
        raise (type(e) if isinstance(e, ScenarioError) else ScenarioError)(
            f"[loop]: {e}") from None
    user = user_params(sc, cfg, m, n)
    dec = int(simsec["decimate"] if decimate is None else decimate)
    if simsec["draws"] not in DRAWS:
        raise ScenarioError(f"sim.draws must be one of {list(DRAWS)}, got {simsec['draws']!r}")
    spec = SimSpec(loop=cfg, dt=dt, n_steps=n_steps, hold_steps=hold, decimate=dec,
                   record=tuple(record) if dec else (), reduce=tuple(reduce),
                   exceed=tuple(exceed), draws=simsec["draws"])

    if design is None:
        dres = build_design(sc, m)
    elif hasattr(design, "design") and hasattr(design, "report"):
        dres = design
    else:
        raise TypeError(f"build(design=...) takes a jaxftc.design.DesignResult (from "
                        f"design.decouple or design.from_matrices), got {type(design).__name__}")
    dsg = dres.design
    check_design_Ds(sc, dsg)
    named = cfg.actuator_observer if isinstance(cfg.actuator_observer, str) else None
    if named is not None and cfg.observer_kind.configure is not None:
        # an observer whose structure comes from the scenario (the EKF + GLR bank: [glr])
        cfg, spec = _configured_loop(sc, cfg, spec, m, dsg, hold * dt, cur["mapping"])
    p = dsg.Ds.shape[1]
    if dsg.C_out.shape != (n, n):
        raise ScenarioError(f"design is for n = {dsg.C_out.shape[0]} outputs but the plant has "
                            f"n = {n} states")

    gs = section(sc, "gains")
    gains = Gains(
        K0=host_leaf(_mat(gs["K0"], m, "gains.K0")),
        K1=host_leaf(_mat(gs["K1"], m, "gains.K1")),
        **{k: host_leaf(float(gs[k])) for k in ("rho1", "delta1", "rho2", "delta2", "rho_c",
                                                "delta_c", "tau_f", "omega_e")},
    )
    for k in ("rho1", "delta1", "rho2", "delta2", "rho_c", "delta_c", "tau_f", "omega_e"):
        if not float(gs[k]) > 0:
            raise ScenarioError(f"gains.{k} must be > 0, got {gs[k]}")
    for k in ("K0", "K1"):
        Kk = _mat(gs[k], m, f"gains.{k}")
        if np.linalg.eigvalsh(0.5 * (Kk + Kk.T)).min() <= 0:
            raise ScenarioError(f"gains.{k} must be positive definite, got {Kk.tolist()}")
    # the scheme-2 conditions first: a refused design fails before the slower checks
    if cfg.controller == "ftc2":
        from jaxftc import design as dz

        allow = bool(section(sc, "design")["allow_unverified_design"])
        try:
            dz.check_scheme2(dres, np.asarray(gains.K0), np.asarray(gains.K1),
                             allow_unstable_T3=allow)
        except dz.DesignError as e:
            raise dz.DesignError(
                f"{e}. To fix it in the scenario: design.method = \"printed_T3_identity\" or "
                "\"lmi\" with design.T3_des = 1.0; to run it anyway (showing the failure): "
                "--allow-unverified-design on the command line or design."
                "allow_unverified_design = true", condition=e.condition, report=e.report,
                status=e.status) from None

    tr = section(sc, "trajectory")
    traj = trajectory(tr["offset"], tr["slope"], tr["amp"], tr["freq"], tr["phase"], m=m)

    sigma = np.sqrt(_vec(noise["psd"], n, "noise.psd") / Ts) if noise["enabled"] else np.zeros(n)
    dc0 = _vec(cur["dc0"], m, "current.dc0") if cur["enabled"] else np.zeros(m)
    q_w = _vec(cur["q_w"], m, "current.q_w") if cur["enabled"] else np.zeros(m)
    dc_nom = dc0 if cur["dc_nom"] is None else _vec(cur["dc_nom"], m, "current.dc_nom")
    if cur["mapping"] not in MAPPINGS:
        raise ScenarioError(f"current.mapping must be one of {list(MAPPINGS)}, got "
                            f"{cur['mapping']!r}")

    ini = section(sc, "initial")
    xd0, xd0_d, _ = traj(host_leaf(0.0))
    if ini["x0"] is None:
        x0 = np.concatenate([np.asarray(xd0), np.asarray(xd0_d)])
    else:
        x0 = _vec(ini["x0"], n, "initial.x0")
    _check_mass(plant, x0[:m], "plant")
    if model is not plant:
        _check_mass(model, x0[:m], "model")

    try:
        faults = build_faults(sc.get("faults", []), m=m, Ds=np.asarray(dsg.Ds))
    except ValueError as e:
        raise ScenarioError(f"[[faults]]: {e}") from None

    act = section(sc, "actuator")
    params = LoopParams(
        plant=plant, model=model, design=dsg,
        C_out_inv=host_leaf(np.linalg.inv(np.asarray(dsg.C_out))),
        gains=gains, traj=traj, faults=faults,
        noise=Noise(host_leaf(sigma)),
        current=Current(host_leaf(dc0), host_leaf(q_w), host_leaf(dc_nom),
                        mapping=cur["mapping"]),
        tau_max=host_leaf(_vec(act["tau_max"], m, "actuator.tau_max")),
        q_lin=host_leaf(_vec(ini["q_lin"], m, "initial.q_lin")),
        x0=host_leaf(x0),
        user=user,
    )
    _check_stiffness(gains, dsg, dt, cfg)
    _check_rho(sc, model, traj, dsg, gains, cfg, tf)
    return BuiltScenario(dict(sc), params, spec, dres, channel_names(m, p),
                         plant.coordinate_names, plant.coordinate_units,
                         Residuals.of_design(m, np.asarray(dsg.Ds)))


def _configured_loop(sc: Mapping, cfg, spec, m: int, dsg, Ts: float, mapping: str) -> tuple:
    """The loop with its observer configured for the scenario (the observer's ``configure``,
    e.g. the EKF + GLR bank's hypotheses from the fault classes and its ``[glr]``
    thresholds, :func:`jaxftc.detectors.active.scenario_config`)."""
    name = cfg.actuator_observer
    if not cfg.observers:
        raise ScenarioError(f"loop.actuator_observer = \"{name}\" runs only with "
                            "loop.observers = true (false: no observer at all); set "
                            "loop.observers = true")
    try:
        obs = cfg.observer_kind.configure(sc, m, dsg.Ds, Ts, mapping)
    except ValueError as e:
        raise (type(e) if isinstance(e, ScenarioError) else ScenarioError)(
            f"observer {name!r}: {e}") from None
    cfg = dataclasses.replace(cfg, actuator_observer=obs)
    return cfg, dataclasses.replace(spec, loop=cfg)


def user_params(sc: Mapping, cfg: LoopConfig, m: int, n: int) -> dict:
    """``LoopParams.user``: the declared parameters of the loop's controller, observer and
    residual generator from the scenario's ``[controller]``, ``[observer]`` and
    ``[residual]`` tables (defaults filled, shapes and bounds checked; only the parts that
    declare parameters). Raises :class:`ScenarioError` naming the key."""
    from jaxftc._pytree import host_leaf
    from jaxftc._tuning_names import USER_TABLES
    from jaxftc.observers import param_values

    parts = {"controller": cfg.law, "observer": cfg.observer, "residual": cfg.residual_gen}
    out = {}
    for where in USER_TABLES:
        tab = sc.get(where)
        if tab is not None and not isinstance(tab, Mapping):
            raise ScenarioError(f"[{where}] must be a table")
        part = parts[where]
        try:
            vals = param_values(part.params, tab, m, n, where)
        except ScenarioError as e:
            raise ScenarioError(f"{e} ({where} {part.name!r}, loop.{_LOOP_KEY[where]})") \
                from None
        if vals:
            out[where] = {k: host_leaf(v) for k, v in vals.items()}
    return out


_LOOP_KEY = {"controller": "controller", "observer": "actuator_observer",
             "residual": "residual"}


def rebuild(src, scenario: Mapping | None = None, **opts) -> BuiltScenario:
    """:func:`build` again: of a scenario dict ``src``, or of a :class:`BuiltScenario` with its
    plant, model and design carried over (the design in its ``params``; every check runs again
    on them). ``scenario`` replaces the scenario dict (e.g. without its faults); ``opts`` are
    :func:`build`'s keywords (``record``, ``reduce``, ``exceed``, ``decimate``, ``t_final``).
    Gains, trajectory, noise and faults come from the scenario dict: change them there."""
    if not isinstance(src, BuiltScenario):
        return build(src if scenario is None else scenario, **opts)
    p = src.params
    dres = src.design_result
    if getattr(dres, "design", None) is not p.design:  # a design swapped into the params
        dres = dataclasses.replace(dres, design=p.design)
    return build(src.scenario if scenario is None else scenario, plant=p.plant, model=p.model,
                 design=dres, **opts)


def scenario_dict(sc) -> dict:
    """The scenario dict of a scenario dict or of a :class:`BuiltScenario`."""
    return sc.scenario if isinstance(sc, BuiltScenario) else sc


def _smos_running(cfg: LoopConfig) -> tuple[bool, bool]:
    """``(sensor SMO, actuator SMO)``: whether the thesis' sliding-mode observers run in the
    loop (the built-in observers of the SMO slots; a user's observer has bounds of its own)."""
    obs = cfg.observer
    smo = cfg.observers and obs.slots == "smo"
    return smo, smo and obs.actuator


def _check_stiffness(g: Gains, d, dt: float, cfg: LoopConfig) -> None:
    """Warn when a boundary-layer gain times dt exceeds the RK4 accuracy bound (reference §3,
    :func:`jaxftc.design.bounds.stiffness`)."""
    from jaxftc.design.bounds import STIFF_MAX, STIFFNESS_LABELS, stiffness

    smo, act = _smos_running(cfg)
    ftc2 = cfg.controller == "ftc2"
    if not smo:
        return
    gains = stiffness(rho1=g.rho1, delta1=g.delta1, P02=d.P02, rho2=g.rho2 if act else None,
                      delta2=g.delta2 if act else None, rho_c=g.rho_c if ftc2 else None,
                      delta_c=g.delta_c if ftc2 else None)
    for which, k in gains.items():
        name = STIFFNESS_LABELS[which]
        if k * dt > STIFF_MAX:
            warnings.warn(f"{name} = {k:.4g}/s times dt = {dt} s is {k * dt:.3g} > "
                          f"{STIFF_MAX:g}: RK4 is inaccurate for this boundary layer; reduce "
                          "dt or widen delta", stacklevel=3)


def rho_bounds(sc: Mapping, model, traj, d, t_final: float) -> dict[str, float]:
    """Sufficient lower bounds on the SMO gains from the scenario's [bounds] (reference §3):
    ``rho1 > |Ds1| |fs_max|`` [3.12] and ``rho2 > max_t max_{|f_i| <= fa_max_i} |M(xd(t))^-1 f|
    + (the same for dc_max)`` [3.17], over 200 samples of the reference trajectory
    (:func:`jaxftc.design.bounds.rho_bounds`)."""
    from jaxftc.design import bounds

    b = section(sc, "bounds")
    m = model.m
    fa = dc = None
    if b["fa_max"] is not None or b["dc_max"] is not None:
        fa = _vec(0.0 if b["fa_max"] is None else b["fa_max"], m, "bounds.fa_max")
        dc = _vec(0.0 if b["dc_max"] is None else b["dc_max"], m, "bounds.dc_max")
    return bounds.rho_bounds(b["fs_max"], fa, dc, model, traj, d.Ds1, t_final)


def rho_c_bound(sc: Mapping, model, traj, d, t_final: float) -> float | None:
    """Lower bound for the FTC2 sliding gain ``rho_c``: the reaching condition of (4.6) over
    the scenario's ``[bounds] fa_max`` and ``[current]`` (:func:`jaxftc.design.bounds.rho_c_bound`;
    ``None`` when neither a fault bound nor a current is declared)."""
    from jaxftc.design import bounds

    return bounds.rho_c_bound(section(sc, "bounds")["fa_max"], section(sc, "current"), model,
                              traj, d.Ds1, t_final)


def _check_rho(sc, model, traj, d, g: Gains, cfg: LoopConfig, t_final: float) -> None:
    """Warn (with the numbers) when rho1/rho2 are below the sufficient bounds of [bounds], or
    FTC2's ``rho_c`` below the reaching condition of (4.6)
    (:func:`jaxftc.design.bounds.rho_c_bound`)."""
    smo, act = _smos_running(cfg)
    if cfg.controller == "ftc2":
        need = rho_c_bound(sc, model, traj, d, t_final)
        have = float(g.rho_c)
        if need is not None and have <= need:
            warnings.warn(f"gains.rho_c = {have:.4g} is not above the reaching condition of "
                          f"(4.6), {need:.4g} (|M^-1 fa| over [bounds] fa_max plus the current "
                          "mismatch); the FTC2 sliding term may not reach its surface: raise "
                          "rho_c", stacklevel=3)
    if not smo:
        return
    bounds = rho_bounds(sc, model, traj, d, t_final)
    for k, need in bounds.items():
        if k == "rho2" and not act:
            continue
        have = float(getattr(g, k))
        if have <= need:
            warnings.warn(f"gains.{k} = {have:.4g} is not above its sufficient bound {need:.4g} "
                          f"from [bounds] ({'[3.12]' if k == 'rho1' else '[3.17]'}); the "
                          "observer may lose the sliding mode and misestimate faults",
                          stacklevel=3)


def scheme2_for_scenario(result, sc: Mapping) -> dict[str, Any] | None:
    """Scheme-2 check of a loaded scenario's design (for ``jaxftc design``): ``None`` unless
    ``loop.controller == "ftc2"``; else :func:`scheme2_info` of :func:`check_scheme2` with
    the scenario's ``gains.K0``, ``gains.K1`` and ``design.allow_unverified_design``.
    Raises ``DesignError`` when ``-T3`` is not Hurwitz and the override is off."""
    from jaxftc.design import check_scheme2, scheme2_info

    if section(sc, "loop")["controller"] != "ftc2":
        return None
    gains = section(sc, "gains")
    allow = bool(section(sc, "design").get("allow_unverified_design", False))
    out = check_scheme2(result, gains["K0"], gains["K1"], allow_unstable_T3=allow)
    return scheme2_info(out)
