"""Load, validate, merge and build scenarios.

A scenario is a TOML file (see ``docs/scenarios.md`` for every key, unit and default). A
built-in scenario may ``extends = "other-name"`` another one; a file, an ``--overlay`` and
``--set a.b=value`` overrides are merged on top in that order. Files are data: they are parsed
with :mod:`tomllib`, never evaluated.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.resources
import math
import tomllib
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import tomli_w

# JAX and the closed loop are imported where a scenario is built, so that listing, showing and
# validating scenarios (``jaxftc list``/``show``) stays well under a second.
if TYPE_CHECKING:  # pragma: no cover
    from jaxftc.closedloop import Gains, LoopConfig, LoopParams
    from jaxftc.simulate import SimSpec


class ScenarioError(ValueError):
    """A scenario file or override is invalid; the message says which key and how to fix."""


class FaultOutsideHorizonWarning(UserWarning):
    """A fault starts at or after the horizon, so it never acts in the run (a short
    ``t_final`` is legitimate: a probe build, a quick look; the warning says what is lost)."""


#: valid keys per section, with their defaults (None: required or computed)
SCHEMA: dict[str, dict[str, Any]] = {
    "": {"name": "", "description": "", "extends": None, "plant": None, "model": None,
         "sim": None, "loop": None, "design": None, "gains": None, "trajectory": None,
         "noise": None, "current": None, "actuator": None, "initial": None, "faults": None,
         "bounds": None, "montecarlo": None},
    "plant": {"kind": "auv", "coriolis_m22": 80.041, "Jm": 0.0, "B": 0.0, "MV": None,
              "NV": None, "m1": 1.0, "m2": 1.0, "l1": 1.0, "l2": 1.0, "lc1": 0.5, "lc2": 0.5,
              "I1": None, "I2": None, "g": 9.81, "damping": 0.0},
    "sim": {"dt": 1e-3, "t_final": 100.0, "decimate": 100, "hold_steps": None,
            "draws": "float64"},
    "loop": {"controller": "ftc1", "observers": True, "actuator_observer": "smo",
             "residual": "smo"},
    "design": {"method": "printed", "C_out": "identity", "Ds": [0, -1, 0, 0, 1, 0],
               "T3_des": None, "lambda1": 0.1, "S0": None, "L0": None,
               "allow_unverified_design": False},
    "gains": {"K0": 1.0, "K1": 1.0, "rho1": 6.0, "delta1": 0.02, "rho2": 0.5,
              "delta2": 1e-3, "rho_c": 0.5, "delta_c": 0.01, "tau_f": 1.0, "omega_e": 0.5},
    "trajectory": {"offset": 0.0, "slope": 0.0, "amp": 0.0, "freq": 0.0, "phase": 0.0},
    "noise": {"enabled": False, "psd": 0.01, "Ts": 0.1},
    "current": {"enabled": False, "dc0": 0.0, "q_w": 0.0, "dc_nom": None,
                "mapping": "force"},
    "actuator": {"tau_max": math.inf},
    "initial": {"x0": None, "q_lin": 0.0},
    "bounds": {"fs_max": None, "fa_max": None, "dc_max": None},
    "montecarlo": None,  # free-form, read by jaxftc.montecarlo
}
_SECTIONS_MODEL = SCHEMA["plant"]


def builtin_names() -> list[str]:
    """Names of the built-in scenarios."""
    root = importlib.resources.files("jaxftc.scenarios") / "builtin"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def _read_builtin(name: str) -> dict:
    root = importlib.resources.files("jaxftc.scenarios") / "builtin"
    f = root / f"{name}.toml"
    if not f.is_file():
        raise ScenarioError(
            f"unknown scenario {name!r}: not a file and not a built-in; built-ins are "
            f"{builtin_names()}"
        )
    return tomllib.loads(f.read_text())


def merge(base: Mapping, top: Mapping) -> dict:
    """Deep merge: tables merge key by key, everything else (lists included) is replaced."""
    out = copy.deepcopy(dict(base))
    for k, v in top.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _resolve(raw: dict, seen: tuple[str, ...] = ()) -> dict:
    ext = raw.get("extends")
    if not ext:
        return raw
    if ext in seen:
        raise ScenarioError(f"scenario 'extends' loops: {' -> '.join((*seen, ext))}")
    base = _resolve(_read_builtin(ext), (*seen, ext))
    out = merge(base, {k: v for k, v in raw.items() if k != "extends"})
    out.pop("extends", None)
    return out


def parse_set(item: str) -> dict:
    """``"a.b=value"`` -> ``{"a": {"b": value}}``; the value is parsed as TOML (a bare word
    that is not TOML is taken as a string)."""
    if "=" not in item:
        raise ScenarioError(f"--set expects dotted.key=value, got {item!r}")
    key, val = item.split("=", 1)
    try:
        value = tomllib.loads(f"v = {val}")["v"]
    except tomllib.TOMLDecodeError:
        value = val
    out: dict = {}
    cur = out
    parts = key.strip().split(".")
    for part in parts[:-1]:
        cur = cur.setdefault(part, {})
    cur[parts[-1]] = value
    return out


def load(source: str | Path, *, overlays: tuple[str | Path, ...] = (),
         sets: tuple[str, ...] = ()) -> dict:
    """Load a scenario by built-in name or path, apply overlay files and ``--set`` items, and
    validate its keys. Returns the merged scenario as a plain dict."""
    for what, v in (("overlays", overlays), ("sets", sets)):
        if isinstance(v, str | Path) or not isinstance(v, list | tuple):
            raise TypeError(f"load({what}=...) takes a tuple of "
                            + ("file paths" if what == "overlays" else "'key=value' strings")
                            + f", got {type(v).__name__} {v!r}; write {what}=({str(v)!r},)")
    if not isinstance(source, str | Path):
        raise TypeError(f"scenario must be a built-in name or a .toml path, got "
                        f"{type(source).__name__}")
    p = Path(source)
    if p.suffix == ".toml" and p.is_file():
        raw = _read_toml(p, "scenario file")
    elif p.is_file():
        raise ScenarioError(f"scenario file {source} must end in .toml")
    elif p.suffix == ".toml" or len(p.parts) > 1:
        raise ScenarioError(f"scenario file {source} not found (and it is not a built-in "
                            "name; see `jaxftc list`)")
    else:
        raw = _read_builtin(str(source))
        raw.setdefault("name", str(source))
    sc = _resolve(raw)
    for ov in overlays:
        ovp = Path(ov)
        if not ovp.is_file():
            raise ScenarioError(f"overlay file {ov} not found")
        top = _read_toml(ovp, "overlay file")
        if "extends" in top:
            raise ScenarioError(f"overlay file {ov}: 'extends' is read only in a scenario "
                                "file (an overlay is merged on top of the loaded scenario); "
                                "remove it from the overlay")
        sc = merge(sc, top)
    for s in sets:
        if not isinstance(s, str):
            raise TypeError(f"each --set item must be a 'key=value' string, got {s!r}")
        top = parse_set(s)
        if "extends" in top:
            raise ScenarioError("--set extends=... is not applied ('extends' is resolved when "
                                "the scenario file is read); load the other scenario by name, "
                                "or write a .toml file with extends = \"...\"")
        sc = merge(sc, top)
    validate(sc)
    return sc


def _read_toml(p: Path, what: str) -> dict:
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{what} {p}: not valid TOML ({e})") from None


def validate(sc: Mapping) -> None:
    """Raise :class:`ScenarioError` on unknown sections/keys (with the valid ones)."""
    for k in sc:
        if k not in SCHEMA[""]:
            raise ScenarioError(f"unknown scenario key {k!r}; valid top-level keys: "
                                f"{sorted(SCHEMA[''])}")
    for sec, keys in SCHEMA.items():
        if not sec or keys is None or sec not in sc:
            continue
        if not isinstance(sc[sec], Mapping):
            raise ScenarioError(f"[{sec}] must be a table")
        for k in sc[sec]:
            if k not in keys:
                raise ScenarioError(f"unknown key {k!r} in [{sec}]; valid keys: {sorted(keys)}")
    if "model" in sc:
        for k in sc["model"]:
            if k not in _SECTIONS_MODEL:
                raise ScenarioError(f"unknown key {k!r} in [model]; valid keys: "
                                    f"{sorted(_SECTIONS_MODEL)}")
    if "faults" in sc and not isinstance(sc["faults"], list):
        raise ScenarioError("'faults' must be an array of tables ([[faults]])")
    check_values(sc)


#: value rules per key: "num" a number or a nested list of numbers (NaN never; inf where
#: "inf" is allowed), "pos" a positive number, "int1" an integer >= 1, "bool", "str"
_VALUE_RULES: dict[str, dict[str, str]] = {
    "sim": {"dt": "pos", "t_final": "pos", "decimate": "int1", "hold_steps": "int1",
            "draws": "str"},
    "gains": {"K0": "num", "K1": "num", "rho1": "pos", "delta1": "pos", "rho2": "pos",
              "delta2": "pos", "rho_c": "pos", "delta_c": "pos", "tau_f": "pos",
              "omega_e": "pos"},
    "trajectory": dict.fromkeys(("offset", "slope", "amp", "freq", "phase"), "num"),
    "noise": {"enabled": "bool", "psd": "nonneg", "Ts": "pos"},
    "current": {"enabled": "bool", "dc0": "num", "q_w": "nonneg", "dc_nom": "num",
                "mapping": "str"},
    "actuator": {"tau_max": "posinf"},
    "initial": {"x0": "num", "q_lin": "num"},
    "bounds": {"fs_max": "nonneg", "fa_max": "nonneg", "dc_max": "nonneg"},
    "design": {"method": "str", "C_out": "matrix", "Ds": "num", "T3_des": "num",
               "lambda1": "pos", "S0": "num", "L0": "num", "allow_unverified_design": "bool"},
    "loop": {"controller": "str", "observers": "bool", "actuator_observer": "str",
             "residual": "str"},
    "plant": {**dict.fromkeys(("coriolis_m22", "Jm", "B", "MV", "NV", "m1", "m2", "l1", "l2",
                               "lc1", "lc2", "I1", "I2", "g", "damping"), "num"),
              "kind": "str"},
}
_FAULT_RULES = {"onset": "nonneg", "magnitude": "num", "duration": "nonneg", "period": "pos",
                "duty": "num", "channel": "int0", "direction": "num", "kind": "str",
                "target": "str"}


def _numbers(v) -> list | None:
    """The numbers of a number or a nested list of numbers; None if anything else is in it."""
    if isinstance(v, bool):
        return None
    if isinstance(v, int | float):
        return [float(v)]
    if isinstance(v, list | tuple):
        out: list = []
        for x in v:
            xs = _numbers(x)
            if xs is None:
                return None
            out += xs
        return out
    return None


def _check_value(key: str, v, rule: str) -> None:
    if v is None:
        return
    if rule == "bool":
        if not isinstance(v, bool):
            raise ScenarioError(f"{key} must be true or false, got {v!r}")
        return
    if rule == "str":
        if not isinstance(v, str):
            raise ScenarioError(f"{key} must be a string, got {v!r}")
        return
    if rule == "matrix" and isinstance(v, str):
        if v != "identity":
            raise ScenarioError(f"{key} must be \"identity\" or a matrix, got {v!r}")
        return
    if rule in ("int1", "int0"):
        if not isinstance(v, int) or isinstance(v, bool) or v < (1 if rule == "int1" else 0):
            raise ScenarioError(f"{key} must be an integer >= {1 if rule == 'int1' else 0}, "
                                f"got {v!r}")
        return
    xs = _numbers(v)
    if xs is None:
        hint = (" (a string: write a number, without quotes)" if isinstance(v, str) else "")
        raise ScenarioError(f"{key} must be a number{'' if rule == 'pos' else ' or a list of numbers'}"
                            f", got {v!r}{hint}")
    if any(math.isnan(x) for x in xs):
        raise ScenarioError(f"{key} must not be nan, got {v!r}")
    if rule != "posinf" and any(math.isinf(x) for x in xs):
        raise ScenarioError(f"{key} must be finite, got {v!r}")
    if rule in ("pos", "posinf") and any(x <= 0 for x in xs):
        raise ScenarioError(f"{key} must be > 0, got {v!r}")
    if rule == "nonneg" and any(x < 0 for x in xs):
        raise ScenarioError(f"{key} must be >= 0, got {v!r}")


def check_values(sc: Mapping) -> None:
    """Raise :class:`ScenarioError` on a value of the wrong type or out of range (a string
    where a number belongs, NaN/inf, a negative PSD, a horizon shorter than one step, ...)."""
    for k in ("name", "description"):
        if k in sc and not isinstance(sc[k], str):
            raise ScenarioError(f"{k} must be a string, got {sc[k]!r}")
    for sec, rules in _VALUE_RULES.items():
        for name in ((sec, "model") if sec == "plant" else (sec,)):
            tab = sc.get(name)
            if not isinstance(tab, Mapping):
                continue
            for k, v in tab.items():
                if k in rules:
                    _check_value(f"{name}.{k}", v, rules[k])
    sim = section(sc, "sim")
    if sim["t_final"] < sim["dt"] / 2:
        raise ScenarioError(f"sim.t_final = {sim['t_final']:g} s is shorter than one step "
                            f"(sim.dt = {sim['dt']:g} s): n_steps = round(t_final / dt) must "
                            "be >= 1; lower sim.dt or raise sim.t_final")
    for i, f in enumerate(sc.get("faults", []) or []):
        if not isinstance(f, Mapping):
            raise ScenarioError(f"faults[{i}] must be a table ([[faults]]), got {f!r}")
        for k, v in f.items():
            if k in _FAULT_RULES:
                _check_value(f"faults[{i}].{k}", v, _FAULT_RULES[k])


def section(sc: Mapping, name: str) -> dict:
    """A section with defaults filled in."""
    out = dict(SCHEMA[name])
    out.update(sc.get(name, {}))
    return out


def to_toml(sc: Mapping) -> str:
    """The scenario as TOML text (infinities written as ``inf``)."""
    return tomli_w.dumps(_clean(sc))


def _clean(v):
    if isinstance(v, Mapping):
        return {k: _clean(x) for k, x in v.items() if x is not None}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v


# -- building ------------------------------------------------------------------------------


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


def build_plant(sec: Mapping):
    """A plant from a [plant] (or [model]) table."""
    from jaxftc import plants

    kind = sec.get("kind", "auv")
    if kind == "auv":
        return plants.AUV.thesis(
            coriolis_m22=float(sec.get("coriolis_m22", 80.041)),
            Jm=_mat(sec.get("Jm", 0.0), 3, "plant.Jm"),
            B=_mat(sec.get("B", 0.0), 3, "plant.B"),
            MV=None if sec.get("MV") is None else _mat(sec["MV"], 3, "plant.MV"),
            NV=None if sec.get("NV") is None else _mat(sec["NV"], 3, "plant.NV"),
        )
    if kind == "two_link_arm":
        from jaxftc.plants.manipulator import two_link_arm

        kw = {k: float(sec[k]) for k in ("m1", "m2", "l1", "l2", "lc1", "lc2", "I1", "I2",
                                         "g", "damping") if sec.get(k) is not None}
        return two_link_arm(**kw)
    raise ScenarioError(f"unknown plant kind {kind!r}; valid: ['auv', 'two_link_arm']")


def _check_mass(plant, q0: np.ndarray, what: str) -> None:
    import jax.numpy as jnp

    M = np.asarray(plant.mass(jnp.asarray(q0)))
    if not np.allclose(M, M.T, rtol=1e-10, atol=1e-12):
        raise ScenarioError(f"{what}: mass matrix at the initial state is not symmetric")
    ev = np.linalg.eigvalsh(0.5 * (M + M.T))
    if ev.min() <= 0:
        raise ScenarioError(f"{what}: mass matrix at the initial state is not positive "
                            f"definite (eigenvalues {np.round(ev, 6).tolist()}); check the "
                            "inertia parameters")


@dataclasses.dataclass(frozen=True)
class Built:
    """A scenario turned into arrays and static structure.

    Attributes:
        scenario: the merged scenario dict. params: :class:`LoopParams`. spec: :class:`SimSpec`.
        design_result: the checked design (with its report). channels: fault channel names
        (``fa1..fam``, then ``fs`` or ``fs1..fsp``). coords: coordinate names.
    """

    scenario: dict
    params: LoopParams
    spec: SimSpec
    design_result: Any
    channels: tuple[str, ...]
    coords: tuple[str, ...]
    units: tuple[str, ...]

    @property
    def m(self) -> int:
        return self.params.model.m

    @property
    def fault_specs(self) -> list[dict]:
        return list(self.scenario.get("faults", []))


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


def channel_names(m: int, p: int) -> tuple[str, ...]:
    """Fault channel names: ``fa1..fam``, then ``fs`` (one Ds column) or ``fs1..fsp``."""
    fs = ("fs",) if p == 1 else tuple(f"fs{j + 1}" for j in range(p))
    return tuple(f"fa{i + 1}" for i in range(m)) + fs


def build(sc: Mapping, *, record: tuple[str, ...] = ("e", "tau", "fa", "fa_hat", "fs",
                                                        "fs_hat", "rfa", "rfs"),
          reduce: tuple[str, ...] = (), exceed: tuple[str, ...] = (),
          decimate: int | None = None, t_final: float | None = None, plant=None,
          model=None) -> Built:
    """Turn a (loaded) scenario into :class:`LoopParams` and :class:`SimSpec`.

    ``record``/``reduce``/``exceed`` choose the outputs (see :class:`SimSpec`); ``decimate``
    and ``t_final`` override the scenario's [sim] values. ``plant`` (and ``model``, default
    the plant) replace the scenario's [plant]/[model] tables with your own
    :class:`~jaxftc.plants.ELPlant` (e.g. a :class:`~jaxftc.plants.LagrangianPlant`); every
    check (mass matrix, design size, rho bounds) then runs on it.
    """
    import jax.numpy as jnp

    from jaxftc.closedloop import Gains, LoopConfig, LoopParams
    from jaxftc.disturbances import MAPPINGS, Current, Noise
    from jaxftc.faults import build_faults
    from jaxftc.simulate import DRAWS, SimSpec
    from jaxftc.trajectory import trajectory

    validate(sc)
    plant_sec = section(sc, "plant")
    if plant is None:
        plant = build_plant(plant_sec)
        if model is None:
            model = (build_plant(merge(plant_sec, sc.get("model", {}))) if "model" in sc
                     else plant)
    elif model is None:
        model = plant
    m, n = plant.m, plant.n

    simsec = section(sc, "sim")
    dt = float(simsec["dt"])
    if not dt > 0:
        raise ScenarioError(f"sim.dt must be > 0 s, got {dt}")
    tf = float(simsec["t_final"] if t_final is None else t_final)
    if not tf > 0:
        raise ScenarioError(f"sim.t_final must be > 0 s, got {tf}")
    n_steps = int(round(tf / dt))
    if n_steps < 1:
        raise ScenarioError(f"t_final = {tf:g} s is shorter than one step (sim.dt = {dt:g} s): "
                            "n_steps = round(t_final / dt) must be >= 1; lower sim.dt or raise "
                            "the horizon")
    late = [i for i, f in enumerate(sc.get("faults", []) or [])
            if float(f.get("onset", 0.0)) >= tf]
    if late:
        warnings.warn(f"fault(s) {late} start at or after t_final = {tf:g} s and never act in "
                      "this run (onsets " + ", ".join(
                          f"{float(sc['faults'][i].get('onset', 0.0)):g} s" for i in late)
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
    except ValueError as e:
        raise ScenarioError(f"[loop]: {e}") from None
    dec = int(simsec["decimate"] if decimate is None else decimate)
    if simsec["draws"] not in DRAWS:
        raise ScenarioError(f"sim.draws must be one of {list(DRAWS)}, got {simsec['draws']!r}")
    spec = SimSpec(loop=cfg, dt=dt, n_steps=n_steps, hold_steps=hold, decimate=dec,
                   record=tuple(record) if dec else (), reduce=tuple(reduce),
                   exceed=tuple(exceed), draws=simsec["draws"])

    dres = build_design(sc, m)
    dsg = dres.design
    p = dsg.Ds.shape[1]
    if dsg.C_out.shape != (n, n):
        raise ScenarioError(f"design is for n = {dsg.C_out.shape[0]} outputs but the plant has "
                            f"n = {n} states")

    gs = section(sc, "gains")
    gains = Gains(
        K0=jnp.asarray(_mat(gs["K0"], m, "gains.K0")),
        K1=jnp.asarray(_mat(gs["K1"], m, "gains.K1")),
        **{k: jnp.asarray(float(gs[k])) for k in ("rho1", "delta1", "rho2", "delta2", "rho_c",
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
    xd0, xd0_d, _ = traj(jnp.asarray(0.0))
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
        C_out_inv=jnp.asarray(np.linalg.inv(np.asarray(dsg.C_out))),
        gains=gains, traj=traj, faults=faults,
        noise=Noise(jnp.asarray(sigma)),
        current=Current(jnp.asarray(dc0), jnp.asarray(q_w), jnp.asarray(dc_nom),
                        mapping=cur["mapping"]),
        tau_max=jnp.asarray(_vec(act["tau_max"], m, "actuator.tau_max")),
        q_lin=jnp.asarray(_vec(ini["q_lin"], m, "initial.q_lin")),
        x0=jnp.asarray(x0),
    )
    _check_stiffness(gains, dsg, dt, cfg)
    _check_rho(sc, model, traj, dsg, gains, cfg, tf)
    return Built(dict(sc), params, spec, dres, channel_names(m, p), plant.coordinate_names,
                 plant.coordinate_units)


def _check_stiffness(g: Gains, d, dt: float, cfg: LoopConfig) -> None:
    """Warn when a boundary-layer gain times dt exceeds the RK4 accuracy bound (reference §3,
    :func:`jaxftc.design.bounds.stiffness`)."""
    from jaxftc.design.bounds import STIFF_MAX, STIFFNESS_LABELS, stiffness

    if not cfg.observers:
        return
    act = cfg.actuator_observer != "none"
    ftc2 = cfg.controller == "ftc2"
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


def _check_rho(sc, model, traj, d, g: Gains, cfg: LoopConfig, t_final: float) -> None:
    """Warn (with the numbers) when rho1/rho2 are below the sufficient bounds of [bounds]."""
    if not cfg.observers:
        return
    bounds = rho_bounds(sc, model, traj, d, t_final)
    for k, need in bounds.items():
        if k == "rho2" and cfg.actuator_observer == "none":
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
