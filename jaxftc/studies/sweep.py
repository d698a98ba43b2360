"""Sweeps: one study (thresholds, confusion or laws) per value of a scenario key, from a sweep file
(``jaxftc sweep FILE.toml``; format in ``docs/montecarlo.md``).

:func:`read_sweep` reads and checks the file, :func:`sweep_points` lists the points (one per
grid value) and loads every point's scenario before the first study runs (so a bad value fails
at once), :func:`run_point` runs one point's study and makes its row, and
:func:`sweep_summary` the summary with the accuracy crossing of a numeric confusion sweep.
One compiled program serves all values that change only data.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

#: keys of a sweep file and their types (docs/montecarlo.md)
SWEEP_KEYS: dict[str, tuple[type, ...]] = {
    "study": (str,), "scenario": (str,), "description": (str,), "runs": (int,),
    "runs_per_class": (int,), "thresholds_runs": (int,), "chunk": (int,), "seed": (int,),
    "overlays": (list,), "sets": (list,), "grid": (dict,), "out": (str,),
    "noise_scale": (int, float), "target_accuracy": (float, int),
    "detector": (str,), "variant": (str,), "laws": (list,), "reference": (str,),
}
#: the studies a sweep runs (``study``)
SWEEP_STUDIES = ("thresholds", "confusion", "laws")


def read_sweep(path: str) -> dict:
    """Read and check a sweep file: known keys only (as scenario files), of the right types,
    ``study`` thresholds|confusion, at most one grid key with a non-empty list of values."""
    from jaxftc import inputs

    p = inputs.existing_file(path, "sweep file")
    try:
        cfg = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"sweep file {path}: not valid TOML ({e})") from None
    for k, v in cfg.items():
        if k not in SWEEP_KEYS:
            raise ValueError(f"sweep file {path}: unknown key {k!r}; valid keys: "
                             f"{sorted(SWEEP_KEYS)}")
        if not isinstance(v, SWEEP_KEYS[k]) or isinstance(v, bool):
            raise ValueError(f"sweep file {path}: {k} must be "
                             f"{' or '.join(t.__name__ for t in SWEEP_KEYS[k])}, got {v!r}")
    if "scenario" not in cfg:
        raise ValueError(f"sweep file {path}: needs scenario = \"name or file.toml\"")
    if cfg["scenario"].endswith(".toml") and not Path(cfg["scenario"]).is_absolute():
        # a scenario file beside the sweep file (as its overlays), else the working directory's
        beside = p.resolve().parent / cfg["scenario"]
        if beside.is_file():
            cfg["scenario"] = str(beside)
    for k in ("runs", "runs_per_class", "thresholds_runs", "chunk"):
        if k in cfg:
            inputs.count(cfg[k], f"sweep file {path}: {k}")
    if "target_accuracy" in cfg:
        inputs.probability(cfg["target_accuracy"], f"sweep file {path}: target_accuracy")
    if "noise_scale" in cfg:
        inputs.real(cfg["noise_scale"], f"sweep file {path}: noise_scale", lo=0.0)
    for k in ("overlays", "sets"):
        if not all(isinstance(x, str) for x in cfg.get(k, [])):
            raise ValueError(f"sweep file {path}: {k} must be a list of strings")
    study = cfg.get("study", "thresholds")
    if study not in SWEEP_STUDIES:
        raise ValueError(f"sweep file {path}: study must be one of {list(SWEEP_STUDIES)}, got "
                         f"{study!r}")
    if ("laws" in cfg or "reference" in cfg) and study != "laws":
        raise ValueError(f"sweep file {path}: laws/reference take effect only with study = "
                         "\"laws\"; set it (or drop them)")
    if "laws" in cfg:
        from jaxftc.studies.laws import LAWS

        bad = [x for x in cfg["laws"] if not isinstance(x, str) or x not in LAWS]
        if bad or not cfg["laws"]:
            raise ValueError(f"sweep file {path}: laws must be a non-empty list of the "
                             f"built-in laws {sorted(LAWS)}, got {cfg['laws']!r}")
        if "reference" in cfg and cfg["reference"] not in cfg["laws"]:
            raise ValueError(f"sweep file {path}: reference {cfg['reference']!r} is not in "
                             f"laws {cfg['laws']}")
    if cfg.get("detector", "smo") not in ("smo", "glr"):
        raise ValueError(f"sweep file {path}: detector must be 'smo' or 'glr', got "
                         f"{cfg['detector']!r}")
    if "variant" in cfg and cfg.get("detector") != "glr":
        raise ValueError(f"sweep file {path}: variant takes effect only with detector = "
                         "\"glr\"; add it (or drop variant)")
    grid = cfg.get("grid", {}) or {}
    if len(grid) > 1:
        raise ValueError(f"sweep file {path}: a sweep grid takes one key (several: not yet "
                         f"supported), got {sorted(grid)}")
    for k, vs in grid.items():
        if not isinstance(vs, list) or not vs:
            raise ValueError(f"sweep file {path}: grid.{k} must be a non-empty list of "
                             f"values, got {vs!r}")
    return cfg


def sweep_path(sweep_file: str, name: str) -> Path:
    """An overlay named in a sweep file: relative to the sweep file's folder, else to the
    working directory; a clear error when neither exists."""
    p = Path(name)
    if p.is_absolute():
        cands = [p]
    else:
        cands = [Path(sweep_file).resolve().parent / p, Path.cwd() / p]
    for c in cands:
        if c.is_file():
            return c
    raise FileNotFoundError(f"sweep {sweep_file}: overlay {name!r} not found (looked in "
                            + ", ".join(str(c) for c in cands) + ")")


def sweep_points(cfg: Mapping, overlays: tuple[str, ...]) -> list[tuple[Any, Any]]:
    """``[(key, value), ...]`` of the sweep's grid (``[(None, None)]`` without one), every
    point's scenario loaded (and so validated) first."""
    from jaxftc import scenarios

    grid = cfg.get("grid", {}) or {}
    points = [(None, None)] if not grid else [(k, v) for k, vs in grid.items() for v in vs]
    for key, val in points:
        scenarios.load(cfg["scenario"], overlays=overlays, sets=tuple(
            [*cfg.get("sets", []), *([f"{key}={json.dumps(val)}"] if key else [])]))
    return points


def run_point(cfg: Mapping, overlays: tuple[str, ...], key: Any, val: Any,
              out: str | None, progress: bool, glr_point=None) -> tuple[str, dict, dict]:
    """Run the sweep's study at one point: ``(label, study result, row)``; the row holds
    the point's numbers for the sweep summary. A ``detector = "glr"`` sweep runs
    ``glr_point(cfg, scenario, label, kw) -> (study result, row)`` (the detector sits above
    the studies: :func:`jaxftc.cli.detector.sweep_point`, which ``jaxftc sweep`` passes)."""
    from jaxftc import scenarios
    from jaxftc import studies as mc

    sets = list(cfg.get("sets", []))
    label = "base"
    if key is not None:
        sets.append(f"{key}={json.dumps(val)}")
        label = f"{key}={val}"
    sc = scenarios.load(cfg["scenario"], overlays=overlays, sets=tuple(sets))
    kw = dict(seed=int(cfg.get("seed", 0)), chunk=cfg.get("chunk"), out=out, progress=progress)
    if cfg.get("detector", "smo") == "glr":
        if glr_point is None:
            raise ValueError("a detector = \"glr\" sweep needs its point runner: run it with "
                             "`jaxftc sweep` or pass glr_point=jaxftc.cli.detector.sweep_point")
        s, row = glr_point(cfg, sc, label, kw)
    elif cfg.get("study") == "laws":
        from jaxftc.studies.laws import compare_laws
        from jaxftc.studies.laws_report import sweep_row

        s = compare_laws(sc, int(cfg.get("runs_per_class", 200)), laws=cfg.get("laws"),
                 skip_unavailable=True, reference=cfg.get("reference"),
                 noise_scale=float(cfg.get("noise_scale", 1.0)), **kw)
        row = {"point": label, **sweep_row(s)}
    elif cfg.get("study", "thresholds") == "thresholds":
        s = mc.thresholds(sc, int(cfg.get("runs", 40)), **kw)
        row = {"point": label, "thresholds": s["thresholds"],
               "far_thresholds": s["far_thresholds"], "nan_runs": s["nan_runs"]}
    else:
        s = mc.confusion(sc, int(cfg.get("runs_per_class", 40)),
                         thresholds_runs=int(cfg.get("thresholds_runs", 40)),
                         noise_scale=cfg.get("noise_scale"), **kw)
        row = {"point": label, "accuracy_faulty": s["accuracy_faulty"],
               "accuracy_faulty_ci": s["accuracy_faulty_ci"],
               "accuracy": s["accuracy"], "matrix": s["matrix"],
               "false_alarms_none": s["false_alarms_none"], "nan_runs": s["nan_runs"]}
    if key is not None:
        row["key"], row["value"] = key, val
    row["wall_s"] = s["wall_s"]
    row["chunks_loaded"] = s.get("chunks_loaded", 0)
    return label, s, row


def numeric_confusion_key(cfg: Mapping, rows: list[dict]) -> str | None:
    """The grid key of a confusion sweep over numbers (its accuracy curve has a crossing),
    else None."""
    grid = cfg.get("grid", {}) or {}
    numeric = grid and all(isinstance(r["value"], int | float) and not isinstance(
        r["value"], bool) for r in rows)
    if cfg.get("study", "thresholds") == "confusion" and numeric:
        return next(iter(grid))
    return None


def accuracy_target(cfg: Mapping) -> float:
    """The accuracy a confusion sweep is read against (default the thesis' 87.5 %)."""
    from jaxftc.studies.setup import THESIS_CONFUSION

    return float(cfg.get("target_accuracy", THESIS_CONFUSION["accuracy"]))
