"""The active loop's release of an intermittent actuator fault at the thesis' noise
(docs/active.md; the noise-free case is ``tests/test_active.py``).

Usage::

    python benchmarks/intermittent_noise.py [--runs 20] [--json FILE] \
        [--scenario thesis-ch3-noise-active]

``--runs`` realisations of ``--scenario`` (an active loop on the ``glr`` observer; default
``thesis-ch3-noise-active``; PSD 0.01, 100 s) with one fault, fa2
(a 2 N step on the second input) on from 30 to 50 s (``intermittent``, period 200 s, duty
0.1), realisation keys ``realisation_keys(key(0), i)``. Per run, from the observer's final
state (:func:`jaxftc.detectors.active.confirmed` and the accommodated parts): which
hypotheses were confirmed at least once, fa2's accommodated level at the end
(``base + nu``, its step profile run out; 0 when released) and the onset of its last part.
Released: fa2 confirmed and its final level within 0.2 N of 0. What the law cancels on
fa2's channel is that level plus, with ``glr.cancel_current``, the filter's current
estimate's deviation from the nominal (which absorbs part of a remainder): its error against
the true fault and current deviation, averaged over 80-100 s (``fa_err - (dc - dc0)``;
without ``cancel_current`` the fault's only, ``fa_err``), per run, and the same error in
fault-free runs of the same keys for reference. Cancelled: fa2 confirmed and that mean error
within 0.2 N of 0 (the remainder released or absorbed). Also the tracking RMS over 80-100 s
(after the release) and the load average before and after.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time

ON, OFF, SIZE = 30.0, 50.0, 2.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--json", default=None)
    ap.add_argument("--scenario", default="thesis-ch3-noise-active")
    a = ap.parse_args(argv)
    if a.runs < 1:
        ap.error(f"--runs must be a positive count, got {a.runs}")

    import jax
    import numpy as np

    from jaxftc import scenarios
    from jaxftc import simulate as sim
    from jaxftc.detectors import active
    from jaxftc.studies.laws import tail_reductions

    load0 = os.getloadavg()[0]
    sc = copy.deepcopy(dict(scenarios.load(a.scenario)))
    sc["faults"] = [{"kind": "intermittent", "target": "actuator", "channel": 1, "onset": ON,
                     "magnitude": SIZE, "period": 200.0, "duty": (OFF - ON) / 200.0}]
    b = scenarios.build(sc, record=(), reduce=("e", "fa_err", "dc"), exceed=(), decimate=0)
    obs = b.spec.loop.observer
    cfg = getattr(obs.sample, "cfg", None)
    if not isinstance(cfg, active.GLRObserverConfig):
        ap.error(f"--scenario {a.scenario}: its loop's observer is {obs.name!r}; this needs an "
                 "active loop on the glr observer (loop.actuator_observer = \"glr\")")
    b0 = scenarios.build({**sc, "faults": []}, record=(), reduce=("e", "fa_err", "dc"),
                         exceed=(), decimate=0)
    tf = b.spec.t_final
    keys = sim.realisation_keys(jax.random.key(0), np.arange(a.runs))
    red = tail_reductions(tf, a.runs, np.float64)
    t0 = time.perf_counter()
    res, timing = sim.run_batch(b.params, keys, b.spec, red, red_axes=0)
    wall = time.perf_counter() - t0
    res0 = sim.run_batch(b0.params, keys, b0.spec, red, red_axes=0)[0]
    names = list(cfg.bank.names)
    h = names.index("fa2")
    fin = np.asarray(res.final.obs)
    conf = active.confirmed(obs, fin)                       # (R, H)
    m, H = cfg.m, cfg.H
    base, nu, on = (fin[:, 4 * m + k * H:4 * m + (k + 1) * H] for k in range(3))
    level = base[:, h] + nu[:, h]
    ok = np.asarray(res.ok).astype(bool)
    released = ok & conf[:, h] & (np.abs(level) < 0.2)
    cnt = np.asarray(res.count)[:, 0, None]
    rms = np.sqrt(np.asarray(res.sumsq)[:, 0, :m] / cnt)           # e (m)

    def cancel_error(r):  # (R,) what the law cancels on fa2's channel minus the truth (N)
        mean = np.asarray(r.sum)[:, 0, :] / np.asarray(r.count)[:, 0, None]  # e, fa_err, dc
        err = mean[:, m + 1]
        if cfg.cancel_current:  # the current's deviation is cancelled too
            err = err - (mean[:, 2 * m + 1] - float(sc["current"]["dc0"][1]))
        return err

    cancel_err, cancel_err0 = cancel_error(res), cancel_error(res0)
    cancelled = ok & conf[:, h] & (np.abs(cancel_err) < 0.2)
    out = {"study": "the active loop releasing an intermittent fa2 at PSD 0.01",
           "command": f"python benchmarks/intermittent_noise.py --runs {a.runs} --scenario "
                      f"{a.scenario}",
           "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "machine": f"{os.cpu_count()} CPUs, shared", "load": [load0, os.getloadavg()[0]],
           "runs": a.runs, "fault": sc["faults"][0], "ok": int(ok.sum()),
           "confirmed_fa2": int(conf[:, h].sum()), "released": int(released.sum()),
           "other_hypotheses_confirmed": {n: int(conf[:, k].sum()) for k, n in enumerate(names)
                                          if k != h},
           "fa2_final_level": [float(v) for v in level],
           "fa2_last_part_onset_s": [float(v) for v in on[:, h]],
           "fa2_base": [float(v) for v in base[:, h]],
           "cancel_current": cfg.cancel_current, "cancelled": int(cancelled.sum()),
           "fa2_cancel_error_80_100s": [float(v) for v in cancel_err],
           "fa2_cancel_error_80_100s_fault_free": [float(v) for v in cancel_err0],
           "tracking_rms_80_100s_mean": [float(v) for v in rms[ok].mean(axis=0)],
           "compile_s": timing["compile_s"], "wall_s": wall}
    text = json.dumps(out, indent=1)
    if a.json:
        with open(a.json, "w") as f:
            f.write(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
