"""Before/after check of the watching loop's outputs (issue 30: the EKF + GLR bank as a
monitor of the one scan driver): ``dump OUT.npz`` writes the per-hold outputs of the GLR
study's runner (:func:`jaxftc.detectors.study.run`, every class, a few seeds, noise-free
``thesis-ch3`` and ``thesis-ch3-noise``, with the posterior state ``s``) and the sequential
accommodation path (:func:`jaxftc.detectors.sequential.run` on ``thesis-ch3``);
``compare A.npz B.npz`` prints the largest relative difference per array,
``max |a - b| / max |b|`` over the finite entries (NaN/inf patterns must agree; integer
arrays exactly), as JSON. Run it with each tree on ``PYTHONPATH``."""

from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np

T_FINAL = 16.0
FIELDS = ("glr", "llr", "age", "nu_hat", "C_llr", "C_ref", "nis", "s")


def dump(path: str) -> None:
    import jax

    from jaxftc import scenarios
    from jaxftc import studies as mc
    from jaxftc.detectors import sequential as Q
    from jaxftc.detectors import study as S

    jax.config.update("jax_enable_x64", True)
    out = {}
    for name in ("thesis-ch3", "thesis-ch3-noise"):
        su = S.setup(scenarios.load(name), T_FINAL, window_s=4.0)
        su = dataclasses.replace(su, ds=dataclasses.replace(su.ds, record_state=True))
        proto = mc.Protocol(classes=su.prep.classes, templates=su.templates,
                            onset=(6.0, 9.0), window=(1.0, 2.0),
                            levels=np.full(len(su.prep.channels), np.inf))
        for seed in (0, 1):
            r = S.run(su, proto, len(su.prep.classes), seed=seed, fields=FIELDS)
            for k in (*FIELDS, "ok", "onset", "code"):
                out[f"{name}/seed{seed}/{k}"] = np.asarray(r[k])
    thr = {v: dict.fromkeys(("fa1", "fa2", "fa3", "fs"), 5.0) for v in S.VARIANTS}
    sc = scenarios.load("thesis-ch3")
    r = Q.run(sc, thr, detector_from=scenarios.load("thesis-ch3-noise"))
    for k in ("glr", "llr", "C_ref"):
        out[f"sequential/{k}"] = np.asarray(r[k])
    ev = r["events"]
    out["sequential/event_t"] = np.array([e["t"] for e in ev])
    out["sequential/event_size"] = np.array([e["size"] for e in ev])
    out["sequential/event_h"] = np.array([["fa1", "fa2", "fa3", "fs"].index(e["hypothesis"])
                                          for e in ev])
    np.savez(path, **out)


def compare(a_path: str, b_path: str) -> dict:
    a, b = np.load(a_path), np.load(b_path)
    if set(a.files) != set(b.files):
        raise SystemExit(f"different arrays: {sorted(set(a.files) ^ set(b.files))}")
    res = {}
    for k in sorted(a.files):
        x, y = a[k], b[k]
        if x.shape != y.shape:
            raise SystemExit(f"{k}: shapes {x.shape} vs {y.shape}")
        if x.dtype.kind in "biu":
            res[k] = 0.0 if np.array_equal(x, y) else float("inf")
            continue
        fx, fy = np.isfinite(x), np.isfinite(y)
        if not np.array_equal(fx, fy) or not np.array_equal(x[~fx], y[~fy], equal_nan=True):
            res[k] = float("inf")
            continue
        scale = np.max(np.abs(y[fy])) if fy.any() else 0.0
        d = np.max(np.abs(x[fx] - y[fy])) if fx.any() else 0.0
        res[k] = float(d / scale) if scale > 0 else float(d)
    return res


if __name__ == "__main__":
    if sys.argv[1] == "dump":
        dump(sys.argv[2])
    else:
        print(json.dumps(compare(sys.argv[2], sys.argv[3]), indent=1))
