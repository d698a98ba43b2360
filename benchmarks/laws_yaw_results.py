"""``benchmarks/results-laws-yaw.json``: the law comparison of the active loop with a yaw
disturbance in its filter and refined sensor faults (``thesis-ch3-noise-active-yaw``, law
``active-yaw``; issue 30, ``docs/active.md``), gathered from the runs' ``--json`` outputs and
NetCDFs.

Usage::

    python benchmarks/laws_yaw_results.py --runs DIR [--write]

``DIR`` holds what the runs wrote (the commands are stored in the JSON, ``DIR/load.txt`` the
``uptime`` lines before and after each)::

    jaxftc laws thesis-ch3-noise --runs-per-class 200 --chunk 100 --seed 1 \\
        --laws noreconf,ftc1,active-tuned,active-yaw --reference active-yaw --json \\
        --out laws-yaw-200.nc > laws-yaw-200.json
    jaxftc laws thesis-ch3-noise --set noise.psd=1e-4 --runs-per-class 100 --chunk 100 \\
        --seed 1 --laws noreconf,ftc1,active-tuned,active-yaw --reference active-yaw --json \\
        --out laws-yaw-1e4.nc > laws-yaw-1e4.json
    jaxftc laws thesis-ch3-noise --classes none --runs-per-class 1000 --chunk 250 --seed 2 \\
        --laws noreconf,active-yaw --reference active-yaw --json \\
        --out laws-yaw-none1000.nc > laws-yaw-none1000.json
    jaxftc laws thesis-ch3-noise --classes fa1,fa3 --runs-per-class 1000 --chunk 250 --seed 3 \\
        --laws noreconf,active-yaw --reference active-yaw --json \\
        --out laws-yaw-fa13-1000.nc > laws-yaw-fa13-1000.json
    jaxftc sweep sweeps/laws-noise-yaw-30.toml --out laws-noise-yaw --json > laws-noise-yaw.json
    python benchmarks/tune_active.py --runs 10 --seed 20261224 --cases sequential \\
        --laws noreconf,ftc1,active-tuned,active-yaw --reference active-yaw --json > seq.json
    python benchmarks/active_cost.py --scenario thesis-ch3-noise-active-yaw --runs 64 \\
        --json cost.json
    python benchmarks/intermittent_noise.py --runs 20 --scenario thesis-ch3-noise-active-yaw \\
        --json intermittent.json
    jaxftc tune thesis-ch3-noise-active-yaw --overlay benchmarks/tune-active-train.toml \\
        --params K0,K1 --estimate-weight 0 --batch 4 --heldout 4 --steps 15 --lr 0.1 \\
        --out tuned.toml --json > tune.json

Kept per point: the per-class tables, the paired ratios to ``active-yaw`` and the issue's
goal (the better of FTC1 and no reconfiguration / active-yaw >= 2, aim 5), with the same
functions as ``benchmarks/laws_results.py``; the fault-free runs' false accommodations
(pooled over the fault-free runs of every file: different seeds, independent) with a
Clopper-Pearson interval (``laws_results.false_accommodations``; its ``active_*`` keys are
active-yaw's); the estimation floor (``floor``: the steady-state Kalman filter of
the linear model, and its time-varying filter's actual error over the tracking window,
``benchmarks/estimation_floor.py``). ``docs/active.md``'s tables are made
from it by ``benchmarks/docfigures.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
OUT = HERE / "results-laws-yaw.json"
LAWS = "noreconf,ftc1,active-tuned,active-yaw"
POINTS = {
    "psd_1e-2": ("laws-yaw-200",
                 "jaxftc laws thesis-ch3-noise --runs-per-class 200 --chunk 100 --seed 1 "
                 f"--laws {LAWS} --reference active-yaw --json --out laws-yaw-200.nc"),
    "psd_1e-4": ("laws-yaw-1e4",
                 "jaxftc laws thesis-ch3-noise --set noise.psd=1e-4 --runs-per-class 100 "
                 f"--chunk 100 --seed 1 --laws {LAWS} --reference active-yaw --json --out "
                 "laws-yaw-1e4.nc")}
NONE = ("laws-yaw-none1000",
        "jaxftc laws thesis-ch3-noise --classes none --runs-per-class 1000 --chunk 250 "
        "--seed 2 --laws noreconf,active-yaw --reference active-yaw --json --out "
        "laws-yaw-none1000.nc")
FAULTY = ("laws-yaw-fa13-1000",
          "jaxftc laws thesis-ch3-noise --classes fa1,fa3 --runs-per-class 1000 --chunk 250 "
          "--seed 3 --laws noreconf,active-yaw --reference active-yaw --json --out "
          "laws-yaw-fa13-1000.nc")
SWEEP = ("laws-noise-yaw", "jaxftc sweep sweeps/laws-noise-yaw-30.toml --out laws-noise-yaw "
         "--json")
SEQ = ("seq", "python benchmarks/tune_active.py --runs 10 --seed 20261224 --cases sequential "
       "--laws noreconf,ftc1,active-tuned,active-yaw --reference active-yaw --json")
REF = "active-yaw"


def collect(d: Path) -> dict:
    from estimation_floor import floor
    from laws_results import _round, false_accommodations, point

    res: dict = {"study": "the active loop with a yaw disturbance random walk in its filter, "
                          "refined sensor faults and stiffer x, y gains "
                          "(thesis-ch3-noise-active-yaw) against FTC1, no reconfiguration and "
                          "active-tuned (issue 30; docs/active.md)",
                 "date": time.strftime("%Y-%m-%d", time.gmtime()),
                 "machine": "2-core CPU (load averages in `load`: timings indicative only)",
                 "goal": "best of ftc1 and noreconf / active-yaw >= 2 per class (aim 5)",
                 "load": (d / "load.txt").read_text().splitlines()
                 if (d / "load.txt").is_file() else [], "points": {}}
    for key, (stem, cmd) in POINTS.items():
        s = json.loads((d / f"{stem}.json").read_text())
        res["points"][key] = {"command": cmd, **point(s)}
    s = json.loads((d / f"{NONE[0]}.json").read_text())
    res["fault_free_1000"] = {"command": NONE[1], **point(s)}
    s = json.loads((d / f"{FAULTY[0]}.json").read_text())
    res["faulty_1000"] = {"command": FAULTY[1], **point(s)}
    res["false_accommodations"] = false_accommodations(
        [d / f"{POINTS['psd_1e-2'][0]}.nc", d / f"{NONE[0]}.nc"], REF)
    res["floor"] = floor()
    sw = d / f"{SWEEP[0]}.json"
    if sw.is_file() and sw.stat().st_size:
        s = json.loads(sw.read_text())
        res["sweep"] = {"command": SWEEP[1], "file": "sweeps/laws-noise-yaw-30.toml",
                        "wall_s": s.get("wall_s"),
                        "points": [{"value": p["value"], **point(p)} for p in s["points"]],
                        "crossover": s.get("crossover")}
    sq = d / f"{SEQ[0]}.json"
    if sq.is_file() and sq.stat().st_size:
        s = json.loads(sq.read_text())
        res["sequential"] = {"command": SEQ[1], **{k: s[k] for k in s if k != "summary"},
                             **point(s["summary"])}
    tune = d / "tune.json"
    if tune.is_file():
        t = json.loads(tune.read_text())
        res["tune"] = {"command": "jaxftc tune thesis-ch3-noise-active-yaw --overlay "
                                  "benchmarks/tune-active-train.toml --params K0,K1 "
                                  "--estimate-weight 0 --batch 4 --heldout 4 --steps 15 --lr 0.1 "
                                  "--out tuned.toml --json",
                       **{k: t[k] for k in ("params_before", "params_after", "loss_before",
                                            "loss_after", "heldout_before", "heldout_after",
                                            "heldout_change", "best_step", "wall_s",
                                            "certified") if k in t},
                       "recertify_failures": t.get("recertify", {}).get("failures")}
    it = d / "intermittent.json"
    if it.is_file():
        res["intermittent"] = json.loads(it.read_text())
    cost = d / "cost.json"
    if cost.is_file():
        res["cost"] = {"command": "python benchmarks/active_cost.py --scenario "
                                  "thesis-ch3-noise-active-yaw --runs 64 --json cost.json",
                       **json.loads(cost.read_text())}
    return _round(res)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", required=True, type=Path)
    ap.add_argument("--write", action="store_true")
    a = ap.parse_args(argv)
    if not a.runs.is_dir():
        ap.error(f"--runs {a.runs}: not a directory (the folder the runs above wrote to)")
    need = [f"{stem}.{ext}" for stem, _ in (*POINTS.values(), NONE, FAULTY) for ext in ("json", "nc")]
    missing = [f for f in need if not (a.runs / f).is_file()]
    if missing:
        ap.error(f"--runs {a.runs}: missing {missing}; run the commands of this script's "
                 "docstring there first")
    text = json.dumps(collect(a.runs), indent=1) + "\n"
    if a.write:
        OUT.write_text(text)
        print(f"wrote {OUT}")
    else:
        print(text)


if __name__ == "__main__":
    main()
