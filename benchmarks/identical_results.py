"""Dump the results of the public entry points to a file, or compare two dumps bit for bit.

The check a refactor or an optimisation of the closed loop runs before and after::

    python benchmarks/identical_results.py dump before.npz     # on the old commit
    python benchmarks/identical_results.py dump after.npz      # on the new one
    python benchmarks/identical_results.py compare before.npz after.npz
    python benchmarks/identical_results.py compare before.npz after.npz --rtol 1e-9 --atol 1e-10

``dump`` runs, for several built-in scenarios (3 s horizons): ``simulate_jit`` (one
realisation, recorded trajectories), ``run_batch`` (4 realisations, 3 time chunks, sharded
over the devices), ``monte_carlo`` (the pure batch), both again on the batch path (no
trajectories, running reductions: 4 realisations in 3 time chunks, 24 in one, 2 unsharded),
a Monte Carlo study chunk
(``studies.run_chunk``, thesis-ch3-noise, 12 s) and the tuning loss and its gradient on
thesis-ch3. ``compare`` lists every array that differs (exit 1) or says they are identical. With
``--rtol R`` (for changes that may move the last bits: the vectorised sine and cosine of
``jaxftc.trig``, FMA contraction across new kernel boundaries) it prints the largest relative
difference ``max |a - b| / max |a|`` and the largest absolute one per array family (scenario
and entry point), and fails when an array has ``max |a - b| > A + R max |a|`` (``--atol A``,
default 0: for arrays at the rounding floor) or NaN in one only, or an integer/bool array (a
count, a step index, a flag) differs at all.

FMA contraction: XLA:CPU lets LLVM contract ``a * b + c`` into a fused multiply-add inside a
kernel, so a change of kernel boundaries (a new cut, a different fusion) can change the last
bit of a result that no operation of the program changed. ``XLA_FLAGS=--xla_cpu_max_isa=AVX``
(no FMA instructions) removes that freedom: run both dumps with it to check that a change
moved no arithmetic; run them without it to see the size of the FMA-level differences.
"""

from __future__ import annotations

import re
import sys
import warnings

import numpy as np

SCENARIOS = (("thesis-ch3", ()), ("thesis-ch3-noise", ()), ("thesis-ch4-noise", ()),
             ("arm-ftc1", ("noise.enabled=true", "noise.psd=1e-4")),
             ("thesis-ch3-baseline-1", ()), ("thesis-ch3-noreconf", ()))


def _put(out: dict, prefix: str, tree) -> None:
    import jax

    for path, v in jax.tree_util.tree_leaves_with_path(tree):
        out[prefix + jax.tree_util.keystr(path)] = np.asarray(v)


def dump(path: str) -> int:
    import jax

    import jaxftc  # noqa: F401  (x64, devices)
    from jaxftc import metrics, scenarios, studies, tuning
    from jaxftc.simulate import monte_carlo, realisation_keys, run_batch, simulate_jit

    warnings.simplefilter("ignore")
    out: dict = {}
    for name, sets in SCENARIOS:
        sc = scenarios.load(name, sets=("sim.t_final=3.0", *sets))
        b = scenarios.build(sc, record=("e", "fa_hat", "fs_hat", "x_hat", "tau"), decimate=50)
        _put(out, f"{name}/simulate", simulate_jit(b.params, jax.random.key(0), b.spec))
        keys = realisation_keys(jax.random.key(1), np.arange(4))
        _put(out, f"{name}/run_batch", run_batch(b.params, keys, b.spec, chunks=3)[0])
        _put(out, f"{name}/monte_carlo", monte_carlo(b.params, keys[:2], b.spec))
        # the batch path (no trajectories, running reductions): what the studies compile
        r = scenarios.build(sc, reduce=metrics.REDUCE, exceed=metrics.EXCEED, decimate=0)
        red = metrics.reductions_for(r.fault_specs, r.m, len(r.channels) - r.m,
                                     r.spec.t_final)
        _put(out, f"{name}/run_batch_reduced", run_batch(r.params, keys, r.spec, red,
                                                          chunks=3)[0])
        keys24 = realisation_keys(jax.random.key(2), np.arange(24))
        _put(out, f"{name}/run_batch_reduced24", run_batch(r.params, keys24, r.spec, red)[0])
        _put(out, f"{name}/monte_carlo_reduced", monte_carlo(r.params, keys[:2], r.spec, red))
    sc = scenarios.load("thesis-ch3-noise", sets=("sim.t_final=12",))
    prep = studies.prepare(sc)
    data, _ = studies.run_chunk(prep, studies.threshold_protocol(prep, 5.0),
                                jax.random.key(0), np.arange(8))
    for k, v in data.items():
        out[f"study_chunk/{k}"] = np.asarray(v)
    prob = tuning.make_problem(scenarios.load("thesis-ch3-noise"), params=("K0", "K1", "rho2"),
                               t_final=4.0)
    u0 = prob.u0()
    keys = prob.keys(0, 2)
    loss, parts, _ = prob.loss(u0, keys)
    out["tuning/loss"] = np.asarray(loss)
    for k, v in parts.items():
        out[f"tuning/part/{k}"] = np.asarray(v)
    val, grad = prob.value_and_grad(u0, keys)[:2]
    _put(out, "tuning/grad", grad)
    np.savez(path, **out)
    print(f"{len(out)} arrays -> {path}")
    return 0


def compare(a_path: str, b_path: str, rtol: float | None = None, atol: float = 0.0) -> int:
    """Every array bit for bit (``rtol`` None), or within ``atol + rtol max|a|``
    (:func:`compare_rtol`)."""
    if rtol is not None:
        return compare_rtol(a_path, b_path, rtol, atol)
    a, b = np.load(a_path), np.load(b_path)
    only = sorted(set(a.files) ^ set(b.files))
    diff = [k for k in sorted(set(a.files) & set(b.files))
            if a[k].shape != b[k].shape or not np.array_equal(a[k], b[k], equal_nan=True)]
    for k in only:
        print(f"only in one file: {k}")
    for k in diff:
        x, y = a[k].astype(float), b[k].astype(float)
        d = np.nanmax(np.abs(x - y)) if x.shape == y.shape else float("nan")
        print(f"differs: {k}  max |a - b| = {d:.3g}")
    n = len(set(a.files) & set(b.files))
    if only or diff:
        print(f"{len(diff)} of {n} arrays differ, {len(only)} unmatched")
        return 1
    print(f"identical: {n} arrays, bit for bit")
    return 0


def family(key: str) -> str:
    """An array's family: the scenario and entry point of its key (``thesis-ch3/simulate``,
    ``thesis-ch3/run_batch_reduced``, ``study_chunk``, ``tuning/grad``)."""
    head, _, rest = key.partition("/")
    if head in ("study_chunk",):
        return head
    return head + "/" + re.split(r"[.\[/]", rest, maxsplit=1)[0] if rest else head


def diffs(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """``(max |x - y| / max |x|, max |x - y|, max |x|)`` over the finite elements (0 when
    equal; NaN where they are non-finite in one only or differently; inf when ``x`` is all
    zero and ``y`` is not)."""
    x, y = x.astype(float), y.astype(float)
    nan = (float("nan"),) * 3
    if not np.array_equal(np.isnan(x), np.isnan(y)):
        return nan
    ok = np.isfinite(x) & np.isfinite(y)
    if not np.array_equal(x[~ok], y[~ok], equal_nan=True):
        return nan
    if not ok.any():
        return 0.0, 0.0, 0.0
    d = float(np.max(np.abs(x[ok] - y[ok])))
    scale = float(np.max(np.abs(x[ok])))
    return (0.0 if d == 0.0 else (d / scale if scale > 0 else float("inf"))), d, scale


def compare_rtol(a_path: str, b_path: str, rtol: float, atol: float = 0.0) -> int:
    """The tolerance mode: the largest relative and absolute differences (:func:`diffs`) per
    array family, largest relative first; exit 1 when an array has ``max|a - b| > atol + rtol
    max|a|`` or NaN, an integer/bool array differs (a count, a step index, a flag) or a shape
    or a name differs. (An array at the rounding floor, e.g. a fault estimate before any
    fault of a noise-free run, |a| ~ 1e-12, has a large relative difference: ``atol``.)"""
    a, b = np.load(a_path), np.load(b_path)
    only = sorted(set(a.files) ^ set(b.files))
    fams: dict[str, list] = {}
    bad = []
    for k in sorted(set(a.files) & set(b.files)):
        x, y = a[k], b[k]
        if x.shape != y.shape:
            bad.append(f"shape differs: {k} {x.shape} vs {y.shape}")
            continue
        if not np.issubdtype(x.dtype, np.floating):
            if not np.array_equal(x, y):
                bad.append(f"integer/bool array differs: {k} ({int(np.sum(x != y))} elements)")
            continue
        r, d, scale = diffs(x, y)
        f = fams.setdefault(family(k), [0.0, k, 0, 0, 0.0, 0])
        f[2] += 1
        f[3] += int(r != 0.0)
        if np.isnan(r) or (not np.isnan(f[0]) and r > f[0]):  # a NaN stays the largest
            f[0], f[1] = r, k
        if np.isnan(d) or (not np.isnan(f[4]) and d > f[4]):
            f[4] = d
        f[5] += int(not d <= atol + rtol * scale)
    for k in only:
        bad.append(f"only in one file: {k}")
    width = max((len(f) for f in fams), default=10)
    print(f"{'family':<{width}}  max rel diff  max abs diff  arrays (differing, over)  "
          "largest relative in")
    for name, (r, k, n, nd, d, no) in sorted(fams.items(), key=lambda kv: -np.nan_to_num(
            kv[1][0], nan=np.inf)):
        print(f"{name:<{width}}  {r:12.3g}  {d:12.3g}  {n:6d} ({nd:4d}, {no:4d})     "
              f"{k if r else '-'}")
    over = [n for n, f in fams.items() if f[5]]
    for line in bad:
        print(line)
    worst = max((f[0] for f in fams.values()), default=0.0)
    n = len(set(a.files) & set(b.files))
    if over or bad:
        print(f"{len(over)} of {len(fams)} families over atol {atol:g} + rtol {rtol:g} (or NaN), "
              f"{len(bad)} other differences, of {n} arrays")
        return 1
    print(f"within atol {atol:g} + rtol {rtol:g}: {n} arrays in {len(fams)} families, largest "
          f"relative difference {worst:.3g}")
    return 0


def dump_or_compare(argv: list[str], dump, compare, usage: str) -> int:
    """``dump FILE`` or ``compare A B`` (a check script's two verbs), else ``usage``."""
    if len(argv) == 2 and argv[0] == "dump":
        return dump(argv[1])
    if len(argv) == 3 and argv[0] == "compare":
        return compare(argv[1], argv[2])
    print(usage)
    return 2


def main(argv: list[str]) -> int:
    tol = {"--rtol": None, "--atol": 0.0}  # compare A B --rtol R [--atol A]: tolerance mode
    for flag in tol:
        if flag in argv:
            i = argv.index(flag)
            try:
                tol[flag] = float(argv[i + 1])
            except (IndexError, ValueError):
                print(f"identical_results.py: error: {flag} needs a number, e.g. {flag} 1e-9")
                return 2
            if not tol[flag] >= 0:
                print(f"identical_results.py: error: {flag} must be >= 0, got {tol[flag]}")
                return 2
            argv = argv[:i] + argv[i + 2:]
    if tol["--rtol"] is not None or tol["--atol"]:
        rtol, atol = tol["--rtol"] or 0.0, tol["--atol"]
        return dump_or_compare(argv, dump, lambda x, y: compare(x, y, rtol, atol), __doc__)
    return dump_or_compare(argv, dump, compare, __doc__)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
