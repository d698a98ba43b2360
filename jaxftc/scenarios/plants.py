"""The plant side of a scenario build: the plant and model from their [plant]/[model] tables
(kinds from :data:`jaxftc.registry.PLANTS`: built-ins, entry points, plugin files), and the
checks that tie them to the scenario before anything is designed or compiled: sizes against
the plant's ``m``, the mass matrix at ``x0``, the design's ``Ds`` against the scenario's.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from jaxftc.errors import ScenarioError
from jaxftc.scenarios.schema import BUILTIN_PLANT_KINDS, SCHEMA, merge, plant_kind, section


def build_plant(sec: Mapping, *, table: str = "plant"):
    """A plant from a [plant] (or [model]) table: the factory of its ``kind`` (default
    ``"auv"``) in :data:`jaxftc.registry.PLANTS`, called with the table's other keys.

    For a built-in kind the keys of the other built-in kinds (the schema's defaults) are
    ignored; a user kind's table must hold only its factory's parameters. Raises
    :class:`~jaxftc.errors.UnknownKindError` (the registered kinds and their origins),
    :class:`ScenarioError` for a parameter the factory does not take (with the accepted ones),
    :class:`~jaxftc.errors.PluginError` when the factory fails or returns no
    :class:`~jaxftc.plants.ELPlant`."""
    import inspect

    from jaxftc.errors import PluginError
    from jaxftc.registry import PLANTS

    kind = sec.get("kind", SCHEMA["plant"]["kind"])
    if not isinstance(kind, str):
        raise ScenarioError(f"{table}.kind must be a string, got {kind!r}")
    factory = PLANTS.get(kind, key=f"{table}.kind")
    origin = PLANTS.origin(kind)
    kw = {k: v for k, v in sec.items() if k != "kind"}
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):  # pragma: no cover (a builtin without a signature)
        sig = None
    if sig is not None:
        ps = sig.parameters
        named = [n for n, q in ps.items()
                 if q.kind in (q.POSITIONAL_OR_KEYWORD, q.KEYWORD_ONLY)]
        if kind in BUILTIN_PLANT_KINDS:
            kw = {k: v for k, v in kw.items() if k in named}
        elif not any(q.kind == q.VAR_KEYWORD for q in ps.values()):
            bad = sorted(set(kw) - set(named))
            if bad:
                raise ScenarioError(
                    f"{table}.{bad[0]} is not a parameter of plant kind {kind!r} ({origin}); "
                    f"its factory {getattr(factory, '__name__', factory)!r} accepts "
                    f"{named or 'no parameters'}" + (f" (also unknown: {bad[1:]})"
                                                     if bad[1:] else ""))
        missing = [n for n, q in ps.items() if q.default is q.empty and n not in kw
                   and q.kind in (q.POSITIONAL_OR_KEYWORD, q.KEYWORD_ONLY)]
        if missing:
            raise ScenarioError(f"plant kind {kind!r} ({origin}) needs {table}."
                                f"{missing[0]} (required parameters: {missing})")
    try:
        plant = factory(**kw)
    except ScenarioError:
        raise
    except Exception as e:  # noqa: BLE001  (a user factory's own error)
        raise PluginError(f"{table}.kind = {kind!r} ({origin}): the factory failed: "
                          f"{type(e).__name__}: {e}") from None
    from jaxftc.plants import ELPlant

    if not isinstance(plant, ELPlant):
        raise PluginError(f"{table}.kind = {kind!r} ({origin}): the factory returned a "
                          f"{type(plant).__name__}, not a jaxftc.plants.ELPlant (subclass "
                          "ELPlant or use jaxftc.plants.LagrangianPlant)")
    m = getattr(plant, "m", None)
    if isinstance(m, bool) or not isinstance(m, int | np.integer) or m < 1:
        raise PluginError(f"{table}.kind = {kind!r} ({origin}): the plant's m (number of "
                          f"coordinates) must be an integer >= 1, got {m!r}")
    return plant


def plant_tables(sc: Mapping) -> tuple[dict, dict | None]:
    """The [plant] table and the [model] table as their factories take them (None: no
    [model], the model is the plant). A [model] of the plant's kind is merged over the
    [plant] table (a mismatch of some parameters); one of another ``kind`` stands alone."""
    pt = dict(sc.get("plant") or {})
    if "model" not in sc:
        return pt, None
    mt = dict(sc.get("model") or {})
    if plant_kind(sc, "model") == plant_kind(sc):
        return pt, merge(pt, mt)
    return pt, mt


def plants_of(sc: Mapping):
    """``(plant, model)`` of a scenario (:func:`build_plant` of :func:`plant_tables`; the
    model is the plant itself without a [model] table)."""
    pt, mt = plant_tables(sc)
    plant = build_plant(pt)
    return plant, (plant if mt is None else build_plant(mt, table="model"))


def _plant_label(plant) -> str:
    return f"{type(plant).__name__} (m = {plant.m} coordinates, n = {plant.n} states)"


def _check_plants(plant, model) -> None:
    """Plant and model are :class:`~jaxftc.plants.ELPlant` of the same size."""
    from jaxftc.errors import PluginError
    from jaxftc.plants import ELPlant

    for what, p in (("plant", plant), ("model", model)):
        if not isinstance(p, ELPlant):
            raise PluginError(f"{what} must be a jaxftc.plants.ELPlant, got "
                              f"{type(p).__name__}")
    if model.m != plant.m:
        raise ScenarioError(f"the model has m = {model.m} coordinates but the plant has m = "
                            f"{plant.m}: [model] must describe the same system")


#: the scenario's sized keys: (section, key, "m" or "n", may be a matrix)
_SIZED = (("gains", "K0", "m", True), ("gains", "K1", "m", True),
          ("trajectory", "offset", "m", False), ("trajectory", "slope", "m", False),
          ("trajectory", "amp", "m", False), ("trajectory", "freq", "m", False),
          ("trajectory", "phase", "m", False), ("noise", "psd", "n", False),
          ("current", "dc0", "m", False), ("current", "q_w", "m", False),
          ("current", "dc_nom", "m", False), ("actuator", "tau_max", "m", False),
          ("initial", "x0", "n", False), ("initial", "q_lin", "m", False),
          ("bounds", "fa_max", "m", False), ("bounds", "dc_max", "m", False),
          ("design", "T3_des", "m", True), ("glr", "q_w", "m", False),
          ("glr", "companion_q_w", "m", False))


def check_sizes(sc: Mapping, plant) -> None:
    """Every sized value of the scenario fits the plant's ``m`` coordinates (``n = 2m``
    outputs): a :class:`ScenarioError` names the key, its size and the plant's, before
    anything is designed or compiled."""
    m, n = plant.m, plant.n
    who = _plant_label(plant)
    for sec, key, dim, matrix in _SIZED:
        v = (sc.get(sec) or {}).get(key)
        if v is None or isinstance(v, str):
            continue
        k = m if dim == "m" else n
        a = np.asarray(v, dtype=float)
        ok = a.ndim == 0 or a.shape == (k,) or (matrix and a.shape == (k, k))
        if not ok:
            size = "x".join(map(str, a.shape))
            raise ScenarioError(f"{sec}.{key} has shape {size} but the plant is {who}: give a "
                                f"scalar or {k} values" + (f" (or a {k}x{k} matrix)" if matrix
                                                            else ""))
    d = sc.get("design") or {}
    if d.get("Ds") is not None:
        Ds = np.asarray(d["Ds"], dtype=float)
        if Ds.ndim not in (1, 2) or Ds.shape[0] != n:
            raise ScenarioError(f"design.Ds has {Ds.shape[0] if Ds.ndim else 1} rows but the "
                                f"plant is {who}: Ds needs n = {n} rows (one per output "
                                f"[q; q'])")
    if d.get("C_out") is not None and not isinstance(d["C_out"], str):
        C = np.asarray(d["C_out"], dtype=float)
        if C.shape != (n, n):
            raise ScenarioError(f"design.C_out has shape {'x'.join(map(str, C.shape))} but the "
                                f"plant is {who}: C_out must be {n}x{n}")
    for i, f in enumerate(sc.get("faults") or []):
        if not isinstance(f, Mapping):
            continue
        if f.get("target", "actuator") == "actuator" and isinstance(f.get("channel"), int) \
                and not 0 <= f["channel"] < m:
            raise ScenarioError(f"faults[{i}].channel = {f['channel']}: the plant is {who}, so "
                                f"an actuator channel is 0..{m - 1}")
        if f.get("direction") is not None and np.asarray(f["direction"]).shape != (n,):
            raise ScenarioError(f"faults[{i}].direction has {np.asarray(f['direction']).size} "
                                f"entries but the plant is {who}: a sensor direction has n = "
                                f"{n}")


def _check_mass(plant, q0: np.ndarray, what: str) -> None:
    """``M(q0)`` is finite, symmetric and positive definite (before any compile of the
    loop)."""
    import jax

    M = np.asarray(jax.jit(lambda q: plant.mass(q))(np.asarray(q0)))  # one program, not one per op
    if M.shape != (plant.m, plant.m):
        raise ScenarioError(f"{what}: mass matrix at the initial state has shape {M.shape}, not "
                            f"({plant.m}, {plant.m}) (the plant's m)")
    if not np.all(np.isfinite(M)):
        raise ScenarioError(f"{what}: mass matrix at the initial state q0 = "
                            f"{np.round(np.asarray(q0), 6).tolist()} is not finite "
                            f"({M.tolist()}); check the plant's parameters")
    if not np.allclose(M, M.T, rtol=1e-10, atol=1e-12):
        raise ScenarioError(f"{what}: mass matrix at the initial state is not symmetric")
    ev = np.linalg.eigvalsh(0.5 * (M + M.T))
    if ev.min() <= 0:
        raise ScenarioError(f"{what}: mass matrix at the initial state is not positive "
                            f"definite (eigenvalues {np.round(ev, 6).tolist()}); check the "
                            "inertia parameters")


def check_design_Ds(sc: Mapping, dsg) -> None:
    """The design in the loop decouples the scenario's sensor-fault directions: its ``Ds``
    equals ``design.Ds`` of the scenario (the faults and the residual channels are mapped
    through it). Raises :class:`ScenarioError` naming both."""
    Ds = np.asarray(section(sc, "design")["Ds"], dtype=float)
    if Ds.ndim == 1:
        Ds = Ds[:, None]
    have = np.asarray(dsg.Ds)
    if have.shape != Ds.shape or not np.allclose(have, Ds, rtol=1e-12, atol=1e-12):
        raise ScenarioError(
            f"the design's Ds = {have.tolist()} is not the scenario's design.Ds = "
            f"{Ds.tolist()}: the sensor faults and residual channels would be mapped through "
            "the wrong directions; set design.Ds in the scenario to the design's Ds")
