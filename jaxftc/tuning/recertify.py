"""Re-certification of tuned gains against the proofs' conditions, and overlays."""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from jaxftc._tuning_names import is_user
from jaxftc.design.bounds import STIFF_MAX, stiffness
from jaxftc.tuning.problem import TuningRefused


def overlay_dict(values: Mapping[str, Any], names: Sequence[str]) -> dict:
    """Scenario overlay (``[gains]``, ``[design] lambda1``) with the tuned values (a tuned
    ``omega_e`` also sets ``[loop] residual = "eso"``, the residual it belongs to)."""
    gains: dict = {}
    out: dict = {}
    for k in names:
        if k == "lambda1":
            continue
        if is_user(k):  # a declared parameter: its own table ([controller], ...)
            where, key = k.split(".", 1)
            v = values[k]
            out.setdefault(where, {})[key] = ([float(x) for x in v] if isinstance(
                v, list | tuple | np.ndarray) else float(v))
            continue
        v = values[k]
        gains[k] = [float(x) for x in v] if isinstance(v, list | tuple | np.ndarray) else float(v)
    if gains:
        out["gains"] = gains
    if "lambda1" in names:
        out["design"] = {"lambda1": float(values["lambda1"])}
    if "omega_e" in names:
        out["loop"] = {"residual": "eso"}
    return out


def write_overlay(path: str | Path, values: Mapping[str, Any], names: Sequence[str],
                  header: str = "") -> Path:
    """Write :func:`overlay_dict` as TOML (``tomli_w``); ``header`` becomes ``#`` comments."""
    import tomli_w

    path = Path(path)
    text = tomli_w.dumps(overlay_dict(values, names))
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + "\n" + text
    path.write_text(text)
    return path


def _kyp_ok(dres, K0, K1) -> tuple[bool, list[str]]:
    from jaxftc import design as dz

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = dz.check_scheme2(dres, K0, K1)
    return bool(r.kyp_holds), [str(c.message) for c in caught]


def recertify(sc: Mapping | Any, values: Mapping[str, Any], names: Sequence[str], *,
              raise_on_failure: bool = True) -> dict:
    """Re-run the design checks on the scenario with the tuned values merged in (reference §2-4).

    ``sc``: a scenario dict or a :class:`~jaxftc.scenarios.BuiltScenario` (a ``Problem``'s
    ``built``): the checks run on its plant and model (the design is re-solved from the
    scenario's [design] table with the tuned values).

    Checks: the design (``from_matrices``/``check_design`` via the scenario's design method,
    with the tuned ``lambda1``: ``Aq4 - L1`` Hurwitz, ``P02 > 0``, Lyapunov residual, ...),
    ``K0, K1`` positive definite, ``delta1, delta2, tau_f > 0``, ``rho1 > |Ds1| fs_max``,
    ``rho2 >`` its [3.17] bound (scenario horizon), the RK4 stiffness bounds ``k dt < 2.5``,
    for ``ftc2`` ``rho_c, delta_c > 0``, ``rho_c >`` :func:`rho_c_bound` (refuses a tuned
    ``rho_c`` below it, or a scenario's value that held it) and
    :func:`jaxftc.design.check_scheme2` (errors refuse; the KYP condition refuses only if it
    held with the scenario's own gains), and a warning-free build of the merged scenario. Returns ``{"ok", "checks": {name: {ok, value, bound, note}}, "failures"}``;
    raises :class:`TuningRefused` on a failure unless ``raise_on_failure`` is False.
    """
    from jaxftc import design as dz
    from jaxftc import scenarios
    from jaxftc.scenarios.built import BuiltScenario
    from jaxftc.scenarios.loader import build_design, rho_bounds, rho_c_bound
    from jaxftc.scenarios.plants import plants_of
    from jaxftc.scenarios.schema import merge, section

    built = sc if isinstance(sc, BuiltScenario) else None
    if built is not None:
        sc = built.scenario
        plants = {"plant": built.params.plant, "model": built.params.model}
    sc2 = merge(sc, overlay_dict(values, names))
    checks: dict[str, dict] = {}

    def add(name, ok, value, bound, note=""):
        checks[name] = {"ok": bool(ok), "value": value, "bound": bound, "note": note}

    if built is None:
        plants = dict(zip(("plant", "model"), plants_of(sc2), strict=True))
    m = plants["model"].m
    try:
        dres = build_design(sc2, m)
        rep = dres.report
        for cname in rep:
            c = rep[cname]
            add(f"design.{cname}", c.ok, _finite_or_str(c.value), None, c.description)
    except (dz.DesignError, ValueError) as e:
        add("design", False, None, None, str(e))
        dres = None
    gs = section(sc2, "gains")
    K0 = np.asarray(gs["K0"], dtype=float)
    K1 = np.asarray(gs["K1"], dtype=float)
    for kname, K in (("K0", K0), ("K1", K1)):
        Km = np.diag(K) if K.ndim == 1 else (K * np.eye(m) if K.ndim == 0 else K)
        ev = float(np.linalg.eigvalsh(0.5 * (Km + Km.T)).min())
        add(f"{kname}_posdef", ev > 0, ev, 0.0, f"min eig({kname})")
    for kname in ("delta1", "delta2", "tau_f", "rho1", "rho2", "omega_e"):
        add(f"{kname}_positive", float(gs[kname]) > 0, float(gs[kname]), 0.0)
    cfg_sec = section(sc2, "loop")
    dt = float(section(sc2, "sim")["dt"])
    tf = float(section(sc2, "sim")["t_final"])
    if dres is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            b0 = scenarios.build(sc, t_final=dt * 2, decimate=0, **plants)
        model, traj = b0.params.model, b0.params.traj
        d = dres.design
        bounds = rho_bounds(sc2, model, traj, d, tf)
        observers = bool(cfg_sec["observers"])
        act = cfg_sec["actuator_observer"] != "none"
        if observers and "rho1" in bounds:
            add("rho1_bound", float(gs["rho1"]) > bounds["rho1"], float(gs["rho1"]),
                bounds["rho1"], "rho1 > |Ds1| fs_max [3.12]")
        if observers and act and "rho2" in bounds:
            add("rho2_bound", float(gs["rho2"]) > bounds["rho2"], float(gs["rho2"]),
                bounds["rho2"], "rho2 > max |M^-1 fa| + |M^-1 dc| [3.17]")
        if observers:
            ks = stiffness(rho1=gs["rho1"], delta1=gs["delta1"], P02=d.P02,
                           rho2=gs["rho2"] if act else None, delta2=gs["delta2"] if act else None)
            k1 = ks["sensor"]
            add("stiffness_sensor", k1 * dt < STIFF_MAX, k1 * dt, STIFF_MAX,
                "rho1 lambda_max(P02) / delta1 * dt (reference §3)")
            if act:
                k2 = ks["actuator"]
                add("stiffness_actuator", k2 * dt < STIFF_MAX, k2 * dt, STIFF_MAX,
                    "rho2 / delta2 * dt (reference §3)")
        if cfg_sec["controller"] == "ftc2":
            for kname in ("rho_c", "delta_c"):
                add(f"{kname}_positive", float(gs[kname]) > 0, float(gs[kname]), 0.0)
            kc = stiffness(rho_c=gs["rho_c"], delta_c=gs["delta_c"])["controller"]
            add("stiffness_controller", kc * dt < STIFF_MAX, kc * dt, STIFF_MAX,
                "rho_c / delta_c * dt (reference §3)")
            bc = rho_c_bound(sc2, model, traj, d, tf)
            if bc is not None:
                rc_new = float(gs["rho_c"])
                rc_own = float(section(sc, "gains")["rho_c"])
                # like KYP: refuse a tuned rho_c below it, or a value that lost it
                ok = rc_new > bc or (rc_own <= bc and "rho_c" not in names)
                add("rho_c_bound", ok, rc_new, bc,
                    "rho_c > |M^-1 fa| + |M^-1 (dc - dc_nom)| (reaching condition of (4.6), "
                    "docs/tuning.md)" + ("" if rc_own > bc else
                                         " (already failing with the scenario's own rho_c)"))
            allow = bool(section(sc2, "design")["allow_unverified_design"])
            try:
                with warnings.catch_warnings(record=True):
                    warnings.simplefilter("always")
                    dz.check_scheme2(dres, K0, K1, allow_unstable_T3=allow)
                add("scheme2", True, None, None, "-T3 Hurwitz, At Hurwitz [4.21]")
                g0 = section(sc, "gains")
                held0, _ = _kyp_ok(dres, np.asarray(g0["K0"], float), np.asarray(g0["K1"], float))
                held1, msgs = _kyp_ok(dres, K0, K1)
                add("kyp", held1 or not held0, held1, None,
                    ("KYP holds" if held1 else "; ".join(msgs))
                    + ("" if held0 else " (already failing with the scenario's own gains)"))
            except dz.DesignError as e:
                add("scheme2", False, None, None, str(e))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            scenarios.build(sc2, t_final=dt * 2, decimate=0, **plants)
            err = None
        except ValueError as e:
            err = str(e)
    # the probe build is 2 steps long: every fault lies beyond it, which is no failure
    msgs = [str(c.message) for c in caught if issubclass(c.category, UserWarning)
            and not issubclass(c.category, scenarios.FaultOutsideHorizonWarning)
            and "KYP" not in str(c.message)]
    add("build", err is None and not msgs, None, None, err or "; ".join(msgs) or
        "the merged scenario builds without warnings")
    failures = [k for k, c in checks.items() if not c["ok"]]
    out = {"ok": not failures, "checks": checks, "failures": failures}
    if failures and raise_on_failure:
        parts = []
        for k in failures:
            c = checks[k]
            parts.append(f"{k}: value {c['value']}, bound {c['bound']}"
                         + (f" ({c['note']})" if c["note"] else ""))
        raise TuningRefused("tuned gains refused by the re-certification: " + " | ".join(parts),
                            out)
    return out


def _finite_or_str(x):
    try:
        f = float(x)
    except (TypeError, ValueError):
        return str(x)
    return f if math.isfinite(f) else str(f)
