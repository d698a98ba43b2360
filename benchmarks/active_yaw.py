"""The tuned active loop with a yaw disturbance random walk in its filter only (issue 30, fa3;
docs/active.md, benchmarks/results-active-yaw.json).

Each variant is ``thesis-ch3-noise-active-tuned``'s loop with ``[glr] q_w = [1e-3, 1e-3,
q_yaw]`` (the filter's current random walk; the true current keeps ``current.q_w = [1e-3,
1e-3, 0]``), ``[glr] cancel_current = true`` and the GLR thresholds made for that filter
(``glr_run`` of ``jaxftc thresholds thesis-ch3-noise --detector glr --runs 1000 --set
'glr.q_w=[1e-3,1e-3,Q]' --json``, given as a file per variant). The variants run as
:class:`jaxftc.studies.laws.Law` objects beside ``noreconf`` and ``active-tuned`` through
:func:`jaxftc.studies.laws.compare_laws` on ``thesis-ch3-noise`` (seed 1: the realisations of
``jaxftc laws thesis-ch3-noise --seed 1``), the first variant the reference::

    PYTHONPATH=. python benchmarks/active_yaw.py --runs-per-class 100 --out laws.json \
        yaw7:1e-7:thr_1e-7.json yaw8:1e-8:thr_1e-8.json
"""

from __future__ import annotations

import argparse
import json
import os
import time


def variant(name: str, q_yaw: float, thresholds: dict):
    """The law: the tuned active loop, the filter's yaw random walk ``q_yaw`` (N^2 m^2/s),
    the filter's disturbance estimate cancelled, ``thresholds`` {hypothesis: T}."""
    from jaxftc.studies.laws import Law

    return Law(name, {"glr": {"q_w": [1e-3, 1e-3, float(q_yaw)], "cancel_current": True,
                              "thresholds": dict(thresholds)}},
               tables_from="thesis-ch3-noise-active-tuned",
               tables=("loop", "glr", "controller", "observer", "gains.K0", "gains.K1"),
               observer="glr",
               description=f"active-tuned, filter yaw q_w {q_yaw:g}, cancel_current")


def main(argv=None) -> None:
    from jaxftc import io, scenarios
    from jaxftc.studies import laws as L
    from jaxftc.studies import laws_report as R

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("variants", nargs="+", metavar="NAME:Q_YAW:THRESHOLDS.json")
    ap.add_argument("--runs-per-class", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", required=True, help="summary JSON (the runs go to OUT.nc)")
    a = ap.parse_args(argv)
    vs = []
    for spec in a.variants:
        name, q, path = spec.split(":")
        with open(path) as f:
            vs.append(variant(name, float(q), json.load(f)["thresholds"]["glr_run"]))
    t0, la0 = time.time(), os.getloadavg()
    s = L.compare_laws(scenarios.load("thesis-ch3-noise"), a.runs_per_class,
                       laws=["noreconf", "active-tuned", *vs], seed=a.seed, chunk=100,
                       out=a.out.removesuffix(".json") + ".nc", reference=vs[0].name)
    s.update(wall_total_s=time.time() - t0, loadavg_before=la0, loadavg_after=os.getloadavg())
    with open(a.out, "w") as f:
        f.write(io.dumps({k: v for k, v in s.items() if k != "dataset"}))
    print(R.laws_table(s))


if __name__ == "__main__":
    main()
