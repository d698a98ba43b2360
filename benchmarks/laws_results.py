"""``benchmarks/results-laws.json``: the law comparison of issue 30 (``docs/laws.md``,
``docs/active.md``) gathered from the runs' ``--json`` outputs and NetCDFs.

Usage::

    python benchmarks/laws_results.py --runs DIR [--write]

``DIR`` holds what the runs wrote (the commands are stored in the JSON)::

    jaxftc laws thesis-ch3-noise --runs-per-class 200 --chunk 100 \\
        --out DIR/laws-psd1e-2.nc --plot DIR/laws-psd1e-2.png --json > DIR/laws-psd1e-2.json
    jaxftc laws thesis-ch3-noise --set noise.psd=1e-4 --runs-per-class 100 --chunk 100 \\
        --out DIR/laws-psd1e-4.nc --plot DIR/laws-psd1e-4.png --json > DIR/laws-psd1e-4.json
    jaxftc sweep sweeps/laws-noise-30.toml --out DIR/laws-noise --plot DIR/laws-noise.png \\
        --json > DIR/laws-noise.json
    jaxftc laws thesis-ch3-noise --classes none --laws noreconf,active --runs-per-class 800 \\
        --seed 1 --chunk 100 --out DIR/laws-none-seed1.nc --json > DIR/laws-none-seed1.json
    python benchmarks/intermittent_noise.py --runs 20 --json DIR/intermittent.json

and ``DIR/runs.log`` the start and end of each with the load average (lines ``TIME load L1
L5 L15 start|end NAME``). Kept per point: the per-class tables (the combined tracking RMS and
per coordinate, control RMS, runs, excluded, accommodations), the paired ratios to the active
law, the best other law and the issue's goal (the best other law / active >= 2, aim 5); the
sweep's crossover; the false accommodations of the fault-free class at PSD 0.01 (rate with a
Clopper-Pearson interval, and their tracking cost paired against the same realisations under
the other laws). ``--write`` writes the JSON; without it, prints it. The tables that
``docs/laws.md`` and ``docs/active.md`` quote are made from it by ``benchmarks/docfigures.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "results-laws.json"
POINTS = {
    "psd_1e-2": ("laws-psd1e-2", "psd0.01",
                 "jaxftc laws thesis-ch3-noise --runs-per-class 200 --chunk 100 --out "
                 "laws-psd1e-2.nc --plot laws-psd1e-2.png --json"),
    "psd_1e-4": ("laws-psd1e-4", "psd1e-4",
                 "jaxftc laws thesis-ch3-noise --set noise.psd=1e-4 --runs-per-class 100 "
                 "--chunk 100 --out laws-psd1e-4.nc --plot laws-psd1e-4.png --json")}
SWEEP = ("laws-noise", "jaxftc sweep sweeps/laws-noise-30.toml --out laws-noise --plot "
         "laws-noise.png --json")
NONE_COMMAND = ("jaxftc laws thesis-ch3-noise --classes none --laws noreconf,active "
                "--runs-per-class 800 --seed 1 --chunk 100 --out laws-none-seed1.nc --json")
GOAL = (2.0, 5.0)  # issue 30: the better of FTC1 and no reconfiguration / active


def _log(d: Path) -> dict:
    """``{name: {"start": time, "end": time, "load": [start 1-min, end 1-min]}}``."""
    out: dict = {}
    f = d / "runs.log"
    for line in f.read_text().splitlines() if f.is_file() else []:
        w = line.split()
        if len(w) >= 6 and w[1] == "load":
            e = out.setdefault(w[6] if len(w) > 6 else "", {"load": []})
            e[w[5]] = w[0]
            e["load"].append(float(w[2]))
    return out


#: left out of the tables kept: pd equals noreconf bit for bit (``pd_equals_noreconf``)
DROPPED = ("pd",)


def _rows(table: dict) -> dict:
    """The per-group, per-law numbers kept (no per-input control, no :data:`DROPPED`)."""
    return {g: {law: {k: r[k] for k in ("n", "excluded", "tracking", "combined", "control",
                                        "accommodated") if k in r}
                for law, r in rows.items() if law not in DROPPED} for g, rows in table.items()}


def _round(x, digits: int = 6):
    """Floats rounded to ``digits`` significant digits, recursively (the JSON's size)."""
    if isinstance(x, float):
        return float(f"{x:.{digits}g}")
    if isinstance(x, dict):
        return {k: _round(v, digits) for k, v in x.items()}
    if isinstance(x, list):
        return [_round(v, digits) for v in x]
    return x


def goal(s: dict) -> dict:
    """Per group: the better of ftc1 and noreconf (lower mean combined tracking RMS), its
    paired ratio to active with the interval, and whether the ratio (and its interval's lower
    end) reaches each of :data:`GOAL`."""
    out = {}
    for g, rat in s["ratios"].items():
        cand = [law for law in ("ftc1", "noreconf") if law in rat]
        if not cand:
            continue
        b = min(cand, key=lambda law: s["table"][g][law]["combined"][0])
        r = rat[b]
        out[g] = {"law": b, "ratio": r["ratio"], "ci": r["ci"], "n": r["n"],
                  **{f"{x:g}x": {"ratio": r["ratio"] >= x, "ci_low": r["ci"][0] >= x}
                     for x in GOAL}}
    return out


def point(s: dict) -> dict:
    """The kept numbers of one law study (a ``--json`` output or a sweep point)."""
    keep = {k: s[k] for k in ("reference", "law_names", "classes", "runs", "nan_runs",
                              "excluded", "confidence", "interval", "run_s_per_realisation_law")
            if k in s}
    for k in ("runs_per_class", "seed", "rms_window", "compile_s", "run_s", "wall_s",
              "chunks_loaded", "chunks_done"):
        if k in s:
            keep[k] = s[k]
    ratios = {g: {law: r for law, r in rat.items() if law not in DROPPED}
              for g, rat in s["ratios"].items()}
    best = {}
    for g, rat in ratios.items():  # the study's best other law, among the laws kept
        b = min(rat, key=lambda law: s["table"][g][law]["combined"][0])
        best[g] = {"law": b, **rat[b]}
    return {**keep, "dropped_laws": list(DROPPED), "table": _rows(s["table"]),
            "ratios": ratios, "best_other": best, "goal": goal(s)}


def _pd_noreconf(nc: Path) -> bool | None:
    """Whether ``pd`` and ``noreconf`` have the same tracking and control RMS bit for bit in
    every realisation of a laws NetCDF (None: no such file)."""
    import xarray as xr

    if not nc.is_file():
        return None
    with xr.open_dataset(nc, engine="h5netcdf") as f:
        return all(bool(np.array_equal(f[v].sel(law="pd").values, f[v].sel(law="noreconf")
                                       .values)) for v in ("tracking_rms", "control_rms"))


def _fault_free(nc: Path, ref: str = "active") -> dict:
    """The fault-free runs of a laws NetCDF ``ok`` under the law ``ref``: its accommodation
    count and every law's combined tracking RMS (NaN where a law's run is not ``ok``)."""
    import xarray as xr

    with xr.open_dataset(nc, engine="h5netcdf") as f:
        ds = f.load()
    none = np.asarray(ds["class"].values).astype(str) == "none"
    names = [str(x) for x in ds["law"].values]
    j = names.index(ref)
    ok = np.asarray(ds["ok"].values).astype(bool)
    sel = none & ok[:, j]
    trk = np.asarray(ds["tracking_rms"].values, float)
    comb = np.where(ok, np.sqrt((trk ** 2).sum(axis=2)), np.nan)[sel]
    return {"acc": np.asarray(ds["accommodated"].values, float)[sel, j],
            "comb": {law: comb[:, i] for i, law in enumerate(names)},
            "seed": int(np.asarray(ds["seed"].values)[0])}


def false_accommodations(ncs: list[Path], ref: str = "active") -> dict:
    """The fault-free class's accommodations under the law ``ref`` (the keys ``active_*``
    are its numbers), pooled over the laws
    NetCDFs ``ncs`` (different seeds: independent realisations): runs, runs with an
    accommodation, the rate with its 95 % Clopper-Pearson interval, the hypotheses
    confirmed, and the tracking cost: the active law's mean combined tracking RMS of the runs
    with and without one, and paired against the same realisations under each other law
    present in every file (mean of other / mean of active over those runs)."""
    from docfigures import clopper_pearson

    parts = [_fault_free(nc, ref) for nc in ncs]
    acc = np.concatenate([p["acc"] for p in parts])
    laws = [law for law in parts[0]["comb"] if all(law in p["comb"] for p in parts)]
    comb = {law: np.concatenate([p["comb"][law] for p in parts]) for law in laws}
    yes = acc > 0
    n, k = int(acc.size), int(yes.sum())
    act = comb[ref]

    def mean(v):
        return float(np.mean(v)) if v.size else None

    out = {"files": [{"file": nc.name, "seed": p["seed"], "runs": int(p["acc"].size),
                      "accommodated_runs": int((p["acc"] > 0).sum())}
                     for nc, p in zip(ncs, parts, strict=True)],
           "runs": n, "accommodated_runs": k, "rate": k / n if n else float("nan"),
           "rate_ci95": list(clopper_pearson(k, n)), "interval": "Clopper-Pearson, 95 %",
           "hypotheses_confirmed": {str(int(c)): int((acc == c).sum()) for c in np.unique(acc)},
           "active_combined_with": mean(act[yes]),
           "active_combined_without": mean(act[~yes]),
           "active_combined_with_runs": [float(v) for v in act[yes]],
           "paired_other_over_active": {}}
    for law in laws:
        if law == ref:
            continue
        o = comb[law]
        both = np.isfinite(o)
        w, wo = yes & both, ~yes & both
        out["paired_other_over_active"][law] = {
            "with": float(o[w].mean() / act[w].mean()) if w.any() else None,
            "without": float(o[wo].mean() / act[wo].mean()) if wo.any() else None,
            "with_runs": [float(v) for v in o[w] / act[w]]}
    return out


def collect(d: Path) -> dict:
    """Everything under ``d`` as the results JSON (what is missing is left out and said)."""
    log = _log(d)
    res: dict = {"study": "comparison of control laws, thesis-ch3-noise (issue 30 items 2, "
                          "3; docs/laws.md, docs/active.md)",
                 "date": time.strftime("%Y-%m-%d", time.gmtime()),
                 "machine": f"{os.cpu_count()} CPUs shared with other jobs (load averages "
                            "per run below: timings indicative only)",
                 "goal": "best of ftc1 and noreconf / active >= 2 per class (aim 5)",
                 "points": {}, "missing": []}
    for key, (stem, name, cmd) in POINTS.items():
        f = d / f"{stem}.json"
        if not (f.is_file() and f.stat().st_size):
            res["missing"].append(stem)
            continue
        s = json.loads(f.read_text())
        res["points"][key] = {"command": cmd, "log": log.get(name, {}),
                              "pd_equals_noreconf": _pd_noreconf(d / f"{stem}.nc"),
                              **point(s)}
    sw = d / f"{SWEEP[0]}.json"
    if sw.is_file() and sw.stat().st_size:
        s = json.loads(sw.read_text())
        res["sweep"] = {"command": SWEEP[1], "file": "sweeps/laws-noise-30.toml",
                        "log": log.get("sweep", {}),
                        "points": [{"value": p["value"], **point(p)} for p in s["points"]],
                        "crossover": s.get("crossover")}
    else:
        res["missing"].append(SWEEP[0])
    ncs = [nc for nc in (d / "laws-psd1e-2.nc", d / "laws-none-seed1.nc") if nc.is_file()]
    if ncs:
        res["false_accommodations"] = {"psd": 0.01, "commands": [POINTS["psd_1e-2"][2],
                                                                NONE_COMMAND],
                                       "log": log.get("none800", {}),
                                       **false_accommodations(ncs)}
    it = d / "intermittent.json"
    if it.is_file():
        res["intermittent"] = json.loads(it.read_text())
    return res


def _compact(text: str) -> str:
    """Indented JSON with each list of numbers (no strings) on one line."""
    import re

    return re.sub(r"\[\s+([^\[\]{}\"]*?)\s+\]",
                  lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]",
                  text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", required=True, type=Path, help="the runs' directory")
    ap.add_argument("--write", action="store_true", help=f"write {OUT.name}")
    a = ap.parse_args(argv)
    if not a.runs.is_dir():
        ap.error(f"--runs {a.runs}: not a directory")
    text = _compact(json.dumps(_round(collect(a.runs)), indent=1))
    if a.write:
        OUT.write_text(text + "\n")
        print(f"wrote {OUT}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
