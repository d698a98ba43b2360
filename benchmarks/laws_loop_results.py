"""``benchmarks/results-laws-yaw.json`` and ``benchmarks/results-laws-blend.json``: the law
comparison of an active loop (issue 30, ``docs/active.md``), gathered from the runs'
``--json`` outputs and NetCDFs. ``--loop yaw``: the loop with a yaw disturbance in its filter
and refined sensor faults (``thesis-ch3-noise-active-yaw``, law ``active-yaw``); ``--loop
blend``: that loop with a companion filter without the yaw walk
(``thesis-ch3-noise-active-blend``, law ``active-blend``).

Usage::

    python benchmarks/laws_loop_results.py --loop yaw|blend --runs DIR [--write]

``DIR`` holds what the runs wrote (the commands are stored in the JSON, ``DIR/load.txt`` the
``uptime`` lines before and after each); for ``--loop yaw``, with ``L =
noreconf,ftc1,active-tuned,active-yaw``::

    jaxftc laws thesis-ch3-noise --runs-per-class 200 --chunk 100 --seed 1 --laws $L \\
        --reference active-yaw --json --out laws-yaw-200.nc > laws-yaw-200.json
    jaxftc laws thesis-ch3-noise --set noise.psd=1e-4 --runs-per-class 100 --chunk 100 \\
        --seed 1 --laws $L --reference active-yaw --json \\
        --out laws-yaw-1e4.nc > laws-yaw-1e4.json
    jaxftc laws thesis-ch3-noise --classes none --runs-per-class 1000 --chunk 250 --seed 2 \\
        --laws noreconf,active-yaw --reference active-yaw --json \\
        --out laws-yaw-none1000.nc > laws-yaw-none1000.json
    jaxftc laws thesis-ch3-noise --classes fa1,fa3 --runs-per-class 1000 --chunk 250 --seed 3 \\
        --laws noreconf,active-yaw --reference active-yaw --json \\
        --out laws-yaw-fa13-1000.nc > laws-yaw-fa13-1000.json
    jaxftc sweep sweeps/laws-noise-yaw-30.toml --out laws-noise-yaw --json > laws-noise-yaw.json
    python benchmarks/tune_active.py --runs 10 --seed 20261224 --cases sequential \\
        --laws $L --reference active-yaw --json > seq.json
    python benchmarks/active_cost.py --scenario thesis-ch3-noise-active-yaw --runs 64 \\
        --json cost.json
    python benchmarks/intermittent_noise.py --runs 20 --scenario thesis-ch3-noise-active-yaw \\
        --json intermittent.json
    jaxftc tune thesis-ch3-noise-active-yaw --overlay benchmarks/tune-active-train.toml \\
        --params K0,K1 --estimate-weight 0 --batch 4 --heldout 4 --steps 15 --lr 0.1 \\
        --out tuned.toml --json > tune.json

and for ``--loop blend`` the same with ``L = noreconf,ftc1,active-yaw,active-blend``, the
reference ``active-blend``, the stems ``laws-blend-*``, ``sweeps/laws-noise-blend-30.toml``
(``--out laws-noise-blend``), the fault-free and fa1, fa3 runs on ``noreconf,active-blend``,
the scenario ``thesis-ch3-noise-active-blend``, optionally fa3 alone at 2000 runs (seed 4,
``laws-blend-fa3-2000``), and the tuning run's tracking window from 20 s
on a batch of 8 for 25 steps (``--tracking-start 20 --batch 8 --heldout 8 --steps 25``;
:data:`LOOPS` holds them).

Kept per point: the per-class tables, the paired ratios to the loop's law and the issue's
goal (the better of FTC1 and no reconfiguration / the law >= 2, aim 5), with the same
functions as ``benchmarks/laws_results.py``; the fault-free runs' false accommodations
(pooled over the fault-free runs of every file: different seeds, independent) with a
Clopper-Pearson interval (``laws_results.false_accommodations``; its ``active_*`` keys are the
law's); the estimation floor (``floor``: the steady-state Kalman filter of the linear model,
and its time-varying filter's actual error over the tracking window,
``benchmarks/estimation_floor.py``). ``docs/active.md``'s tables are made from them by
``benchmarks/docfigures.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
#: per loop: the law, the laws of the 200-run and 1e-4 points, the runs' file stems, its
#: sweep file and scenario, its results file and its description
LOOPS = {
    "yaw": {"ref": "active-yaw", "laws": "noreconf,ftc1,active-tuned,active-yaw",
            "stem": "laws-yaw", "sweep": "laws-noise-yaw", "scenario": "thesis-ch3-noise-active-yaw",
            "out": "results-laws-yaw.json", "others": "FTC1, no reconfiguration and active-tuned",
            "tune": "--batch 4 --heldout 4 --steps 15 --lr 0.1",
            "what": "the active loop with a yaw disturbance random walk in its filter, refined "
                    "sensor faults and stiffer x, y gains (thesis-ch3-noise-active-yaw)"},
    "blend": {"ref": "active-blend", "laws": "noreconf,ftc1,active-yaw,active-blend",
              "stem": "laws-blend", "sweep": "laws-noise-blend",
              "scenario": "thesis-ch3-noise-active-blend", "out": "results-laws-blend.json",
              "others": "FTC1, no reconfiguration and active-yaw",
              "tune": "--tracking-start 20 --batch 8 --heldout 8 --steps 25 --lr 0.1",
              "what": "the active loop of thesis-ch3-noise-active-yaw with a companion filter "
                      "without the yaw walk (thesis-ch3-noise-active-blend)"},
}


def commands(loop: str) -> dict:
    """``{what: (file stem, command)}`` of the loop's runs."""
    c = LOOPS[loop]
    ref, laws, st = c["ref"], c["laws"], c["stem"]
    two = f"noreconf,{ref}"
    return {
        "psd_1e-2": (f"{st}-200", "jaxftc laws thesis-ch3-noise --runs-per-class 200 --chunk 100 "
                     f"--seed 1 --laws {laws} --reference {ref} --json --out {st}-200.nc"),
        "psd_1e-4": (f"{st}-1e4", "jaxftc laws thesis-ch3-noise --set noise.psd=1e-4 "
                     f"--runs-per-class 100 --chunk 100 --seed 1 --laws {laws} --reference "
                     f"{ref} --json --out {st}-1e4.nc"),
        "none": (f"{st}-none1000", "jaxftc laws thesis-ch3-noise --classes none "
                 f"--runs-per-class 1000 --chunk 250 --seed 2 --laws {two} --reference {ref} "
                 f"--json --out {st}-none1000.nc"),
        "faulty": (f"{st}-fa13-1000", "jaxftc laws thesis-ch3-noise --classes fa1,fa3 "
                   f"--runs-per-class 1000 --chunk 250 --seed 3 --laws {two} --reference "
                   f"{ref} --json --out {st}-fa13-1000.nc"),
        "fa3": (f"{st}-fa3-2000", "jaxftc laws thesis-ch3-noise --classes fa3 "
                f"--runs-per-class 2000 --chunk 250 --seed 4 --laws {two} --reference {ref} "
                f"--json --out {st}-fa3-2000.nc"),
        "sweep": (c["sweep"], f"jaxftc sweep sweeps/{c['sweep']}-30.toml --out {c['sweep']} "
                  "--json"),
        "seq": ("seq", "python benchmarks/tune_active.py --runs 10 --seed 20261224 --cases "
                f"sequential --laws {laws} --reference {ref} --json"),
        "cost": ("cost", f"python benchmarks/active_cost.py --scenario {c['scenario']} --runs "
                 "64 --json cost.json"),
        "tune": ("tune", f"jaxftc tune {c['scenario']} --overlay benchmarks/tune-active-train.toml "
                 f"--params K0,K1 --estimate-weight 0 {c['tune']} --out tuned.toml --json"),
    }


def collect(d: Path, loop: str = "yaw") -> dict:
    """The results of ``loop`` (:data:`LOOPS`) from the runs' outputs in ``d``."""
    from estimation_floor import floor
    from laws_results import _round, false_accommodations, point

    c, cmd = LOOPS[loop], commands(loop)
    ref = c["ref"]
    res: dict = {"study": f"{c['what']} against {c['others']} (issue 30; docs/active.md)",
                 "date": time.strftime("%Y-%m-%d", time.gmtime()),
                 "machine": "2-core CPU (load averages in `load`: timings indicative only)",
                 "goal": f"best of ftc1 and noreconf / {ref} >= 2 per class (aim 5)",
                 "load": (d / "load.txt").read_text().splitlines()
                 if (d / "load.txt").is_file() else [], "points": {}}
    for key in ("psd_1e-2", "psd_1e-4"):
        stem, command = cmd[key]
        s = json.loads((d / f"{stem}.json").read_text())
        res["points"][key] = {"command": command, **point(s)}
    for key, name in (("none", "fault_free_1000"), ("faulty", "faulty_1000")):
        stem, command = cmd[key]
        res[name] = {"command": command, **point(json.loads((d / f"{stem}.json").read_text()))}
    fa3 = d / f"{cmd['fa3'][0]}.json"
    if fa3.is_file():  # optional: the class nearest the goal's line, at size
        res["fa3_2000"] = {"command": cmd["fa3"][1], **point(json.loads(fa3.read_text()))}
    res["false_accommodations"] = false_accommodations(
        [d / f"{cmd['psd_1e-2'][0]}.nc", d / f"{cmd['none'][0]}.nc"], ref)
    res["floor"] = floor()
    sw = d / f"{cmd['sweep'][0]}.json"
    if sw.is_file() and sw.stat().st_size:
        s = json.loads(sw.read_text())
        res["sweep"] = {"command": cmd["sweep"][1], "file": f"sweeps/{c['sweep']}-30.toml",
                        "wall_s": s.get("wall_s"),
                        "points": [{"value": p["value"], **point(p)} for p in s["points"]],
                        "crossover": s.get("crossover")}
    sq = d / "seq.json"
    if sq.is_file() and sq.stat().st_size:
        s = json.loads(sq.read_text())
        res["sequential"] = {"command": cmd["seq"][1],
                             **{k: s[k] for k in s if k != "summary"}, **point(s["summary"])}
    tune = d / "tune.json"
    if tune.is_file():
        t = json.loads(tune.read_text())
        res["tune"] = {"command": cmd["tune"][1],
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
        res["cost"] = {"command": cmd["cost"][1], **json.loads(cost.read_text())}
    return _round(res)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--loop", choices=sorted(LOOPS), default="yaw")
    ap.add_argument("--runs", required=True, type=Path)
    ap.add_argument("--write", action="store_true")
    a = ap.parse_args(argv)
    if not a.runs.is_dir():
        ap.error(f"--runs {a.runs}: not a directory (the folder the runs above wrote to)")
    cmd = commands(a.loop)
    need = [f"{cmd[k][0]}.{ext}" for k in ("psd_1e-2", "psd_1e-4", "none", "faulty")
            for ext in ("json", "nc")]
    missing = [f for f in need if not (a.runs / f).is_file()]
    if missing:
        ap.error(f"--runs {a.runs}: missing {missing}; run the commands of this script's "
                 "docstring there first")
    text = json.dumps(collect(a.runs, a.loop), indent=1) + "\n"
    if a.write:
        out = HERE / LOOPS[a.loop]["out"]
        out.write_text(text)
        print(f"wrote {out}")
    else:
        print(text)


if __name__ == "__main__":
    main()
