"""Held-out check of the active loop's tuned PD gains on the thesis' own fault sequence
(docs/active.md, benchmarks/results-tune-active.json).

The laws study (``jaxftc laws``) runs one fault per realisation; this runs the scenario's
sequential faults (the thesis' fs ramp at 40 s, fa1 45 s, fa2 55 s, fa3 65 s) and the
fault-free case under several laws, with common random numbers (realisation ``i``: key
``fold_in(key(seed), i)`` under every law), RMS over the last 20 % of the horizon, and
summarises them with the laws study's statistics (Student-t intervals, paired bootstrap
ratios against ``--reference``)::

    PYTHONPATH=. python benchmarks/tune_active.py --runs 10 --seed 20261224 \
        --laws noreconf,ftc1,active,active-tuned --json > heldout-seq.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np


def _law_run(b, keys, red, cache: Path | None):
    """``(tracking_rms (B, m), control_rms (B, m), ok (B,))`` of one built law, kept in
    ``cache`` under a hash of its scenario, realisations and keys (a later call with the same
    law reuses it: the baselines need not run again when only the tuned gains change)."""
    import hashlib

    import jax

    from jaxftc import scenarios
    from jaxftc.simulate import signal_slices
    from jaxftc.simulate.batch import run_batch

    tag = hashlib.sha256((scenarios.to_toml(b.scenario) + repr(np.asarray(
        jax.random.key_data(keys)).tolist())).encode()).hexdigest()[:16]
    f = None if cache is None else cache / f"{tag}.npz"
    if f is not None and f.is_file():
        z = np.load(f)
        return z["trk"], z["ctl"], z["ok"]
    sl = signal_slices(b.params, ("e", "tau"))
    res, _ = run_batch(b.params, keys, b.spec, red, red_axes=0)
    sq = np.asarray(res.sumsq)[:, 0, :]
    cnt = np.maximum(np.asarray(res.count)[:, 0], 1)[:, None]
    rms = np.sqrt(sq / cnt)
    ok = np.asarray(res.ok).astype(bool) & np.all(np.isfinite(rms), axis=1)
    out = rms[:, sl["e"]], rms[:, sl["tau"]], ok
    if f is not None:
        cache.mkdir(parents=True, exist_ok=True)
        np.savez(f, trk=out[0], ctl=out[1], ok=out[2])
    return out


def run(scenario: str, runs: int, seed: int, laws: str, reference: str,
        cases: tuple[str, ...] = ("sequential", "none"), cache: Path | None = None) -> dict:
    """``{"summary": laws-study summary over ``cases`` ("sequential": the scenario's faults,
    "none": fault-free), "per_run": {case: {law: combined tracking RMS (runs,)}}, ...}``."""
    import jax
    import xarray as xr

    from jaxftc import scenarios
    from jaxftc.simulate import realisation_keys
    from jaxftc.studies.laws import resolve_laws, tail_reductions
    from jaxftc.studies.laws_report import combined, summarize_laws

    t0 = time.perf_counter()
    variants, _ = resolve_laws(laws)
    base = scenarios.load(scenario)
    tf = float(base["sim"]["t_final"]) if "t_final" in base.get("sim", {}) else 100.0
    keys = realisation_keys(jax.random.key(seed), np.arange(runs))
    red = tail_reductions(tf, runs, np.float64)
    table = {"sequential": base, "none": {**base, "faults": []}}
    trk, ctl, ok, cls = [], [], [], []
    for cname in cases:
        sc = table[cname]
        t_l, c_l, o_l = [], [], []
        for law in variants:
            b = scenarios.build(law.scenario(sc), record=(), reduce=("e", "tau"), exceed=(),
                                decimate=0, t_final=tf)
            t, c, o = _law_run(b, keys, red, cache)
            t_l.append(t)
            c_l.append(c)
            o_l.append(o)
        trk.append(np.stack(t_l, 1))
        ctl.append(np.stack(c_l, 1))
        ok.append(np.stack(o_l, 1))
        cls += [cname] * runs
    names = [v.name for v in variants]
    m = trk[0].shape[2]
    ds = xr.Dataset(
        {"tracking_rms": (("realisation", "law", "coord"), np.concatenate(trk)),
         "control_rms": (("realisation", "law", "input"), np.concatenate(ctl)),
         "ok": (("realisation", "law"), np.concatenate(ok).astype(np.int8))},
        coords={"realisation": np.arange(len(cls)), "law": names,
                "coord": ["x", "y", "psi"][:m], "class": ("realisation", np.array(cls))})
    s = summarize_laws(ds, reference=reference)
    per_run = {c: {law: combined(ds["tracking_rms"].values[np.array(cls) == c, j]).tolist()
                   for j, law in enumerate(names)} for c in cases}
    s["rms_window"] = [0.8 * tf, tf]
    return {"scenario": scenario, "runs_per_case": runs, "seed": seed, "t_final": tf,
            "rms_window": [0.8 * tf, tf], "summary": s, "per_run": per_run,
            "wall_s": time.perf_counter() - t0, "load_after": os.getloadavg()}


def merge_laws(paths: list[str], reference: str, rename: dict | None = None) -> dict:
    """The laws-study summary of several ``jaxftc laws --out`` files of the same realisations
    (same seed, classes, onsets: checked) joined along ``law`` (``rename``: {file index: new
    law name} for a file of one law, e.g. an earlier tuned gain set)."""
    import xarray as xr

    from jaxftc.studies.laws_report import summarize_laws

    dss = []
    for i, p in enumerate(paths):
        ds = xr.open_dataset(p).load()
        if rename and i in rename:
            ds = ds.assign_coords(law=[rename[i]])
        dss.append(ds)
    for ds in dss[1:]:
        for c in ("class", "onset", "seed", "realisation"):
            if not np.array_equal(ds[c].values, dss[0][c].values):
                raise ValueError(f"{c} differs between the studies: not the same realisations")
    keep = ("tracking_rms", "control_rms", "ok")
    ds = xr.concat([d[list(keep)] for d in dss], dim="law")
    return summarize_laws(ds, reference=reference)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="thesis-ch3-noise")
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--seed", type=int, default=20261224)
    ap.add_argument("--laws", default="noreconf,ftc1,active,active-tuned")
    ap.add_argument("--reference", default="active-tuned")
    ap.add_argument("--cases", default="sequential,none",
                    help="sequential (the scenario's faults), none (fault-free)")
    ap.add_argument("--cache", type=Path, default=None,
                    help="folder of per-law results reused by a later call")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    out = run(a.scenario, a.runs, a.seed, a.laws, a.reference,
              tuple(c.strip() for c in a.cases.split(",")), a.cache)
    if a.json:
        from jaxftc import io

        print(io.dumps(out))
    else:
        from jaxftc.studies.laws_report import laws_table

        print(laws_table(out["summary"]))
        print(json.dumps({"wall_s": out["wall_s"], "load_after": out["load_after"]}))


if __name__ == "__main__":
    main()
