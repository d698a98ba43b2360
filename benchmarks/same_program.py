"""Dump the traced programs of the closed loop's step, or compare two dumps: the check that a
rewrite of the hot loop (the closed loop, observers, controllers, faults, plants) left the
program unchanged.

::

    python benchmarks/same_program.py dump before.json      # on the old commit
    python benchmarks/same_program.py dump after.json       # on the new one
    python benchmarks/same_program.py compare before.json after.json

``dump`` traces (``jax.make_jaxpr``, nothing is compiled) one vmapped RK4 step of scheme 1
(thesis-ch3, -noise, -baseline-1, -noreconf), scheme 2 (thesis-ch4-noise) and the arm
(arm-ftc1), each with the shared numbers baked in (as the studies compile it) and traced as
arrays, an EKF update + prediction of the detectors, and the plant's array methods. For each
it keeps the jaxpr text and its dataflow graph: every equation named by its primitive, its
parameters (sub-programs by their own graphs) and its operands' names, recursively, so two
programs have the same graph exactly when they apply the same primitives to the same operands
in any order of independent equations and under any variable names. ``compare`` says per
program whether the graphs are equal and whether the text is identical too (exit 1 on a
different graph). Equal graphs trace to the same operations (``identical_results.py`` checks
the numbers).
"""

from __future__ import annotations

import hashlib
import json
import sys
import warnings
from collections import Counter

SCHEME1 = ("thesis-ch3", "thesis-ch3-noise", "thesis-ch3-baseline-1", "thesis-ch3-noreconf")
STEPS = tuple((n, ()) for n in (*SCHEME1, "thesis-ch4-noise")) + (
    ("arm-ftc1", ("noise.enabled=true", "noise.psd=1e-4")),)


def _h(*parts) -> str:
    return hashlib.sha1("|".join(map(str, parts)).encode()).hexdigest()[:16]


def graph(closed) -> tuple[list, Counter]:
    """``(output names, Counter of equation names)`` of a (Closed)Jaxpr (see the docstring)."""
    import numpy as np
    from jax.extend import core as jcore

    jaxpr, consts = (closed.jaxpr, closed.consts) if hasattr(closed, "jaxpr") else (closed, [])
    env = {}
    for i, v in enumerate(jaxpr.constvars):
        val = np.asarray(consts[i]).tobytes().hex() if i < len(consts) else "?"
        env[v] = _h("const", v.aval, val)
    for i, v in enumerate(jaxpr.invars):
        env[v] = _h("in", i, v.aval)

    def name(a):
        return _h("lit", a.aval, repr(a.val)) if isinstance(a, jcore.Literal) else env[a]

    def param(p):
        if isinstance(p, (jcore.ClosedJaxpr, jcore.Jaxpr)):
            o, e = graph(p)
            return _h("jaxpr", o, sorted(e.items()))
        if isinstance(p, (tuple, list)):
            return tuple(param(x) for x in p)
        return repr(p)

    eqns: Counter = Counter()
    for e in jaxpr.eqns:
        key = _h(e.primitive.name, [(k, param(e.params[k])) for k in sorted(e.params)],
                 [name(a) for a in e.invars])
        eqns[key] += 1
        for j, o in enumerate(e.outvars):
            env[o] = _h(key, j, o.aval)
    return [name(a) for a in jaxpr.outvars], eqns


def _record(fn, *args) -> dict:
    import jax

    closed = jax.make_jaxpr(fn)(*args)
    outs, eqns = graph(closed)
    return {"text": str(closed), "outs": _h(outs), "eqns": _h(sorted(eqns.items())),
            "n": sum(eqns.values())}


def dump(path: str) -> int:
    import jax
    import jax.numpy as jnp

    import jaxftc  # noqa: F401  (x64)
    from jaxftc import closedloop, scenarios, sv
    from jaxftc.detectors import ekf
    from jaxftc.detectors import run as detectors
    from jaxftc.simulate import Baked

    warnings.simplefilter("ignore")
    out = {}
    for name, sets in STEPS:
        b = scenarios.build(scenarios.load(name, sets=("sim.t_final=1.0", *sets)))
        p, spec = b.params, b.spec
        baked = Baked(p, None)
        X0 = closedloop.initial_state(p, spec.loop, jnp.zeros(p.x0.shape[0]))
        nu, dc = jnp.zeros((16, p.x0.shape[0])), jnp.zeros((16, p.model.m))
        Xb = jax.tree_util.tree_map(lambda v: jnp.broadcast_to(v, (16, *v.shape)), X0)

        def one(pp, X, t, nu, dc, spec=spec):
            Xn, sig = closedloop.rk4_step(pp, spec.loop, closedloop.as_tuples(X), t, spec.dt,
                                          nu, dc)
            return closedloop.as_arrays(Xn), {k: sv.arr(v) for k, v in sig.items()}

        def baked_step(dyn, X, t, nu, dc, baked=baked, one=one):
            pp = baked.rebuild(dyn)
            return jax.vmap(lambda X, nu, dc: one(pp, X, t, nu, dc))(X, nu, dc)

        t = jnp.asarray(0.5)
        out[f"{name}/baked"] = _record(baked_step, baked.dynamic_leaves(p), Xb, t, nu, dc)
        out[f"{name}/traced"] = _record(one, p, X0, t, nu[0], dc[0])
        if name in ("thesis-ch3-noise", "arm-ftc1"):
            m = p.model.m
            ep = detectors.make_params(p, spec)
            cfg = ekf.EKFConfig(0.01, 1, p.current.mapping == "force")

            def ekf_step(ep, s, P, u, y, cfg=cfg):
                up = ekf.update(ep, s, P, y)
                return ekf.predict(ep, cfg, up["s"], up["P"], u)

            s0 = jnp.concatenate([p.x0, jnp.ones(m)])
            out[f"{name}/ekf"] = _record(ekf_step, ep, s0, jnp.eye(3 * m), jnp.ones(m),
                                         0.1 * jnp.ones(2 * m))
            pl = p.model

            def arrays(q, qd, f, pl=pl):
                x = jnp.concatenate([q, qd])
                return (pl.mass(q), pl.bias(q, qd), pl.qddot(q, qd, f),
                        pl.inverse_dynamics(q, qd, f), pl.f(x), pl.g(x))

            out[f"{name}/plant"] = _record(arrays, p.x0[:m], p.x0[m:], jnp.ones(m))
    with open(path, "w") as fh:
        json.dump(out, fh)
    print(f"{len(out)} programs -> {path}")
    return 0


def compare(a_path: str, b_path: str) -> int:
    with open(a_path) as fa, open(b_path) as fb:
        a, b = json.load(fa), json.load(fb)
    bad = 0
    for k in sorted(set(a) | set(b)):
        if k not in a or k not in b:
            print(f"only in one file: {k}")
            bad += 1
            continue
        x, y = a[k], b[k]
        if (x["outs"], x["eqns"]) == (y["outs"], y["eqns"]):
            how = "text identical" if x["text"] == y["text"] else "text differs (names/order)"
            print(f"same graph      {k:32s} {x['n']:6d} equations, {how}")
        else:
            print(f"DIFFERENT graph {k:32s} {x['n']:6d} vs {y['n']} equations")
            bad += 1
    print("the same programs" if not bad else f"{bad} of {len(set(a) | set(b))} differ")
    return 1 if bad else 0


def main(argv: list[str]) -> int:
    from identical_results import dump_or_compare  # this folder's twin check

    return dump_or_compare(argv, dump, compare, __doc__)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
