"""Read, merge and validate scenarios (no building: no JAX, no plant).

A scenario is a TOML file (see ``docs/scenarios.md`` for every key, unit and default). A
built-in scenario may ``extends = "other-name"`` another one; a file, an ``--overlay`` and
``--set a.b=value`` overrides are merged on top in that order. Files are data: they are parsed
with :mod:`tomllib`, never evaluated. :mod:`jaxftc.scenarios.loader` builds what this module
validated (:func:`~jaxftc.scenarios.loader.build`).
"""

from __future__ import annotations

import copy
import importlib.resources
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import tomli_w

from jaxftc.errors import ScenarioError


class FaultOutsideHorizonWarning(UserWarning):
    """A fault starts at or after the horizon, so it never acts in the run (a short
    ``t_final`` is legitimate: a probe build, a quick look; the warning says what is lost)."""


class HorizonRoundedWarning(UserWarning):
    """``t_final`` is not a multiple of ``sim.dt``: the run has ``round(t_final / dt)`` steps,
    and the warning says the horizon that gives."""


#: valid keys per section, with their defaults (None: required or computed)
SCHEMA: dict[str, dict[str, Any]] = {
    "": {"name": "", "description": "", "extends": None, "plant": None, "model": None,
         "sim": None, "loop": None, "design": None, "gains": None, "trajectory": None,
         "noise": None, "current": None, "actuator": None, "initial": None, "faults": None,
         "bounds": None, "montecarlo": None, "glr": None, "controller": None,
         "observer": None, "residual": None},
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
    "montecarlo": None,  # free-form, read by jaxftc.studies
    # the GLR detector's settings (None: jaxftc.detectors.settings.DEFAULTS; docs/scenarios.md)
    "glr": {"window_s": None, "stride": None, "sigma_floor": None, "substeps": None,
            "ref_age_s": None, "thresholds": None, "stat": None, "confirm": None,
            "cancel_current": None, "q_w": None, "refine": None, "dwell_s": None,
            "companion_q_w": None, "blend": None},
    # the declared parameters of the loop's controller / observer / residual generator
    # (validated against their declaration when the scenario is built)
    "controller": None,
    "observer": None,
    "residual": None,
}
_SECTIONS_MODEL = SCHEMA["plant"]
#: the built-in plant kinds (registered in :mod:`jaxftc.plants`), whose [plant]/[model] keys
#: the schema knows; another kind's table holds that factory's parameters, checked against
#: its signature when the scenario is built (validating imports no plugin, so no JAX)
BUILTIN_PLANT_KINDS = ("auv", "two_link_arm")


def plant_kind(sc: Mapping, table: str = "plant") -> str:
    """The kind of the scenario's [plant] (default ``"auv"``) or [model] (default: the
    plant's kind)."""
    def tab(name):
        t = sc.get(name)
        return t if isinstance(t, Mapping) else {}

    base = tab("plant").get("kind", SCHEMA["plant"]["kind"])
    return base if table == "plant" else tab("model").get("kind", base)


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
    """Deep merge: tables merge key by key, everything else (lists included) is replaced. A
    [plant] or [model] table of another plant ``kind`` than the base's replaces the base's
    table (its keys are another factory's parameters)."""
    out = copy.deepcopy(dict(base))
    for k, v in top.items():
        if k in ("plant", "model") and isinstance(v, Mapping) and \
                v.get("kind", plant_kind(base, k)) != plant_kind(base, k):
            out[k] = copy.deepcopy(dict(v))
        elif isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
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
    except RecursionError:
        raise ScenarioError(f"--set {key.strip()}=...: the value is nested too deeply (arrays "
                            "or tables inside each other); give a number, a string, a list or a "
                            "matrix") from None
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
        if sec == "plant" and plant_kind(sc) not in BUILTIN_PLANT_KINDS:
            if not isinstance(sc[sec], Mapping):
                raise ScenarioError(f"[{sec}] must be a table")
            continue  # a user kind: its factory's parameters, checked at build
        if not isinstance(sc[sec], Mapping):
            raise ScenarioError(f"[{sec}] must be a table")
        for k in sc[sec]:
            if k not in keys:
                raise ScenarioError(f"unknown key {k!r} in [{sec}]; valid keys: {sorted(keys)}")
    if "model" in sc and plant_kind(sc, "model") in BUILTIN_PLANT_KINDS:
        if not isinstance(sc["model"], Mapping):
            raise ScenarioError("[model] must be a table")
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
    "glr": {"window_s": "pos", "stride": "int1", "sigma_floor": "pos", "substeps": "int1",
            "ref_age_s": "pos", "stat": "str", "confirm": "int1", "cancel_current": "bool",
            "q_w": "nonneg", "refine": "bool", "dwell_s": "nonneg", "companion_q_w": "nonneg",
            "blend": "nonneg"},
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


#: the largest step count, hold length or index a scenario may give (a JAX int32)
INT_MAX = 2**31 - 1
#: fault keys that take one number (the other "nonneg"/"num" keys may take a list)
_SCALAR_FAULT_KEYS = ("onset", "duration", "period", "channel")


def _row_lengths(v) -> list | None:
    """The row lengths of a list of lists when they differ (a ragged matrix), else None."""
    if not isinstance(v, list | tuple) or not any(isinstance(x, list | tuple) for x in v):
        return None
    lens = [len(x) if isinstance(x, list | tuple) else None for x in v]
    return lens if len(set(lens)) > 1 else None


def _check_shape(key: str, v, rule: str) -> None:
    """A list where one number goes, or a ragged matrix, is refused naming ``key``."""
    scalar = rule == "pos" or key.rsplit(".", 1)[-1] in _SCALAR_FAULT_KEYS and "[" in key
    if scalar and isinstance(v, list | tuple):
        raise ScenarioError(f"{key} must be a single number, got a list {v!r}; give one "
                            "value")
    lens = _row_lengths(v)
    if lens is not None:
        raise ScenarioError(f"{key} must be a rectangular matrix (every row of the same "
                            f"length), got rows of lengths {lens}: {v!r}")


def _check_value(key: str, v, rule: str) -> None:
    if v is None:
        return
    _check_shape(key, v, rule)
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
        if v > INT_MAX:
            raise ScenarioError(f"{key} must be at most 2**31 - 1 = {INT_MAX}, got {v}")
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
            if sec == "plant" and plant_kind(sc, name) not in BUILTIN_PLANT_KINDS:
                tab = {k: v for k, v in (tab or {}).items() if k == "kind"}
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
    check_steps(sim["t_final"], sim["dt"], "sim.t_final (or --t-final)")
    for i, f in enumerate(sc.get("faults", []) or []):
        if not isinstance(f, Mapping):
            raise ScenarioError(f"faults[{i}] must be a table ([[faults]]), got {f!r}")
        for k, v in f.items():
            if k in _FAULT_RULES:
                _check_value(f"faults[{i}].{k}", v, _FAULT_RULES[k])


def check_steps(t_final: float, dt: float, what: str = "sim.t_final") -> None:
    """Refuse a horizon of more steps than a JAX int32 counts (``round(t_final / dt) >
    2**31 - 1``), naming ``what`` (the key or option that set the horizon) and ``sim.dt``."""
    if t_final / dt > INT_MAX:
        raise ScenarioError(f"{what} = {t_final:g} s with sim.dt = {dt:g} s is "
                            f"{t_final / dt:.3g} steps, more than 2**31 - 1 = {INT_MAX}; "
                            f"lower {what} or raise sim.dt")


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
