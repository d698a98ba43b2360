"""Monte Carlo studies (issue 6): batched thresholds and confusion against a Python loop of
single ``simulate_jit`` runs, Clopper-Pearson against scipy, resume == uninterrupted, a fault
far above threshold isolated 100 %, sharded == unsharded (2 forced host devices).

Short horizons (12 s, a 2 s transient) and chunks of 4 share one compiled batch program."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jaxftc import scenarios
from jaxftc import studies as mc
from jaxftc.faults import build_faults
from jaxftc.simulate import Reductions, simulate_jit

TF = 12.0
CHUNK = 4
SEED = 3
ONSET = (3.0, 4.0)
THR = {"fa1": 15.0, "fa2": 15.0, "fa3": 2.0, "fs1": 0.3, "fs2": 0.3}


def _scenario():
    sc = scenarios.load("thesis-ch3-noise")
    return scenarios.merge(sc, {"montecarlo": {"transient": 2.0, "chunk": CHUNK}})


@pytest.fixture(scope="module")
def sc():
    return _scenario()


@pytest.fixture(scope="module")
def prep(sc):
    return mc.prepare(sc, t_final=TF)


@pytest.fixture(scope="module")
def thr6(sc, prep):
    """The uninterrupted 6-run threshold study (2 chunks of 4, the second padded)."""
    return mc.thresholds(sc, 6, seed=SEED, prep=prep)


def _single(prep, fault: dict, key, window, levels, noise_scale=1.0):
    """One realisation through simulate_jit, set up independently of montecarlo's batching."""
    p = prep.built.params
    Ds = np.asarray(p.design.Ds)
    f = build_faults([fault], m=prep.built.m, Ds=Ds)
    params = dataclasses.replace(p, faults=f)
    s = noise_scale
    if s != 1.0:
        params = dataclasses.replace(
            params, noise=dataclasses.replace(p.noise, sigma=p.noise.sigma * s),
            current=dataclasses.replace(p.current, dc0=p.current.dc0 * s,
                                        q_w=p.current.q_w * s * s))
    scale = np.array([1.0, 1.0, 1.0, abs(Ds[1, 0]), abs(Ds[4, 0])])
    red = Reductions(jnp.asarray([window]), jnp.asarray(np.asarray(levels) / scale),
                     jnp.full((5,), fault["onset"]))
    r = simulate_jit(params, key, prep.spec, red)
    elem = [0, 1, 2, 3, 3]
    mx = np.asarray(r.max_abs)[0, elem] * scale
    mean = np.asarray(r.sumabs)[0, elem] * scale / float(r.count[0])
    return mx, mean, np.asarray(r.first_exceed), bool(r.ok)


def test_clopper_pearson_against_scipy():
    for k, n in [(0, 10), (3, 10), (10, 10), (7, 40), (1, 1000)]:
        ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
        lo, hi = mc.clopper_pearson(k, n, 0.95)
        np.testing.assert_allclose([lo, hi], [ci.low, ci.high], rtol=1e-10, atol=1e-14)
        up = stats.binomtest(k, n, alternative="less").proportion_ci(0.95, method="exact")
        np.testing.assert_allclose(mc.clopper_pearson_upper(k, n, 0.95), up.high, rtol=1e-10)
    # zero exceedances in 40 runs: 1 - 0.05^(1/40)
    np.testing.assert_allclose(mc.clopper_pearson_upper(0, 40), 1 - 0.05 ** (1 / 40))
    x = np.arange(1.0, 101.0)
    f = mc.far_threshold(x, 0.05)
    assert f["rank"] == 95 and f["threshold"] == 95.0 and f["exceed"] == 5
    assert mc.far_threshold(x, 0.01)["threshold"] == 99.0  # no float-rounding off-by-one


def test_beta_quantile_is_scipy_stats_bit_for_bit():
    """The Clopper-Pearson bounds use scipy.special.betaincinv (scipy.stats costs 0.4-1 s to
    import on a study's critical path): the same numbers as scipy.stats.beta.ppf."""
    from jaxftc.studies.stats import _beta_ppf

    for n in (1, 2, 7, 40, 240, 1000, 10_000):
        for k in sorted({0, 1, n // 3, n // 2, n - 1} - {n}):
            for q in (0.005, 0.025, 0.05, 0.95, 0.975, 0.995):
                for a, b in ((k + 1, n - k), (max(k, 1), n - k + 1)):
                    assert _beta_ppf(q, a, b) == float(stats.beta.ppf(q, a, b)), (q, a, b)


def test_thresholds_match_single_runs(thr6, prep):
    n = 6
    s = thr6
    ds = s["dataset"]
    assert s["runs"] == n and s["nan_runs"] == 0 and s["t_final"] == TF
    assert list(ds["channel"].values) == ["fa1", "fa2", "fa3", "fs1", "fs2"]
    base = jax.random.key(SEED)
    loop = []
    for i in range(n):
        fault = {"kind": "step", "target": "actuator", "channel": 0, "magnitude": 0.0,
                 "onset": 2.0}
        mx, _, _, ok = _single(prep, fault, jax.random.fold_in(base, i), [2.0, TF],
                               [np.inf] * 5)
        assert ok
        loop.append(mx)
    loop = np.array(loop)
    np.testing.assert_allclose(ds["max_abs"].values, loop, rtol=1e-9)
    np.testing.assert_allclose([s["thresholds"][c] for c in prep.channels], loop.max(axis=0),
                               rtol=1e-9)
    assert s["far"]["fa1"]["exceed"] == 0  # 6 runs, alpha 1 %: the max
    assert s["thresholds"]["fs1"] == pytest.approx(s["thresholds"]["fs2"])  # |Ds[1]| = |Ds[4]|
    # the window dimension: "decision" is the window above, "before" the transient [0, 2) s
    assert ds["window_max_abs"].dims == ("realisation", "window", "channel")
    assert list(ds["window"].values) == ["decision", "before"]
    np.testing.assert_array_equal(ds["window_max_abs"].sel(window="decision").values,
                                  ds["max_abs"].values)
    np.testing.assert_allclose(ds["window_start"].values, [[2.0, 0.0]] * n)
    np.testing.assert_allclose(ds["window_end"].values, [[TF, 2.0]] * n)
    before = []
    for i in range(2):
        fault = {"kind": "step", "target": "actuator", "channel": 0, "magnitude": 0.0,
                 "onset": 2.0}
        before.append(_single(prep, fault, jax.random.fold_in(base, i), [0.0, 2.0],
                              [np.inf] * 5)[0])
    np.testing.assert_allclose(ds["window_max_abs"].sel(window="before").values[:2],
                               np.array(before), rtol=1e-9)


def test_confusion_matches_single_runs(sc, prep):
    big = {"fa1": {"magnitude": 50.0}}
    c = mc.confusion(sc, 1, seed=SEED, thr=THR, t_final=TF, onset=ONSET, prep=prep,
                     fault_specs=big)
    ds = c["dataset"]
    assert c["classes"] == ["fa1", "fa2", "fa3", "fs", "none"]
    assert list(ds["class"].values) == c["classes"]
    base = jax.random.key(SEED)
    levels = [THR[k] for k in prep.channels]
    for i, cls in enumerate(c["classes"]):
        key = jax.random.fold_in(base, i)
        on = float(jax.random.uniform(jax.random.fold_in(key, mc.ONSET_STREAM), (),
                                      minval=ONSET[0], maxval=ONSET[1]))
        assert ds["onset"].values[i] == pytest.approx(on, abs=0)
        fault = dict(mc.DEFAULT_FAULTS.get(cls, {"kind": "step", "target": "actuator",
                                                 "channel": 0, "magnitude": 0.0}))
        if cls == "fa1":
            fault["magnitude"] = 50.0
        fault["onset"] = on
        _, mean, first, ok = _single(prep, fault, key, [on + 5.0, on + 15.0], levels,
                                     noise_scale=1.1)
        assert ok
        np.testing.assert_allclose(ds["mean_abs"].values[i], mean, rtol=1e-9)
        np.testing.assert_allclose(ds["first_exceed"].values[i], first, rtol=1e-12)
        ratio = mean / np.array(levels)
        want = "none" if ratio.max() < 1 else ["fa1", "fa2", "fa3", "fs", "fs"][ratio.argmax()]
        assert ds["decided"].values[i] == want
    assert c["class_accuracy"]["fa1"]["accuracy"] == 1.0


def test_far_above_threshold_isolated(sc, prep):
    c = mc.confusion(sc, 2, seed=1, thr=THR, t_final=TF, onset=ONSET, prep=prep,
                     fault_specs={"fa1": {"magnitude": 50.0}})
    acc = c["class_accuracy"]["fa1"]
    assert acc["n"] == 2 and acc["correct"] == 2
    assert np.isfinite(c["detection_delay_s"]["fa1"]["median"])
    assert sum(c["matrix"][0]) == 2 and c["nan_runs"] == 0


def test_resume_equals_uninterrupted(sc, prep, thr6, tmp_path):
    out = tmp_path / "thr.nc"
    part = mc.thresholds(sc, 6, seed=SEED, prep=prep, out=out, max_chunks=1)
    assert part["interrupted"] and part["chunks_done"] == 1
    assert len(list((tmp_path / "thr.nc.chunks").glob("chunk_*.nc"))) == 1
    res = mc.thresholds(sc, 6, seed=SEED, prep=prep, out=out)
    assert res["chunks_loaded"] == 1 and res["chunks_done"] == 1
    full = thr6["dataset"]
    np.testing.assert_array_equal(res["dataset"]["max_abs"].values, full["max_abs"].values)
    assert res["thresholds"] == thr6["thresholds"] and res["far"] == thr6["far"]
    import xarray as xr

    with xr.open_dataset(out, engine="h5netcdf") as ds:  # the combined file on disk
        np.testing.assert_array_equal(ds["max_abs"].values, full["max_abs"].values)
        assert list(ds["class"].values) == ["none"] * 6
        assert "scenario_toml" in ds.attrs and ds.attrs["jaxftc_version"]
    again = mc.thresholds(sc, 6, seed=SEED, prep=prep, out=out)
    assert again["chunks_done"] == 0 and again["thresholds"] == thr6["thresholds"]
    with pytest.raises(ValueError, match="fingerprint"):
        mc.thresholds(sc, 6, seed=SEED + 1, prep=prep, out=out)


def test_cli_thresholds_json(capsys):
    from jaxftc.cli import main

    rc = main(["thresholds", "thesis-ch3-noise", "--runs", "4", "--chunk", str(CHUNK),
               "--t-final", str(TF), "--set", "montecarlo.transient=2.0", "--seed",
               str(SEED), "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    for k in ("runs", "dt", "t_final", "thresholds", "far_thresholds", "nan_runs", "wall_s",
              "compile_s"):
        assert k in s
    assert s["runs"] == 4 and set(s["thresholds"]) == {"fa1", "fa2", "fa3", "fs1", "fs2"}


def test_sharded_equals_unsharded(thr6):
    """The 6-run study sharded over 2 forced host devices (a subprocess) equals the unsharded
    one of this process to 1e-12 relative; whether it is bitwise equal is printed."""
    code = textwrap.dedent(f"""
        import json, jax
        from jaxftc import scenarios, studies as mc
        assert len(jax.devices()) == 2, jax.devices()
        sc = scenarios.merge(scenarios.load("thesis-ch3-noise"),
                             {{"montecarlo": {{"transient": 2.0, "chunk": {CHUNK}}}}})
        s = mc.thresholds(sc, 6, seed={SEED}, t_final={TF}, shard=True)
        print("RESULT", json.dumps([[float(v).hex() for v in row]
                                    for row in s["dataset"]["max_abs"].values]))
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    line = next(x for x in r.stdout.splitlines() if x.startswith("RESULT "))
    sharded = np.array([[float.fromhex(v) for v in row] for row in json.loads(line[7:])])
    plain = thr6["dataset"]["max_abs"].values
    np.testing.assert_allclose(sharded, plain, rtol=1e-12)
    print("sharded == unsharded bitwise:", bool(np.array_equal(sharded, plain)),
          "max rel diff", float(np.max(np.abs(sharded - plain) / np.abs(plain))))
