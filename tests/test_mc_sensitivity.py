"""Monte Carlo sensitivity studies: ROC against a direct NumPy count, detection against fault
size (the per-realisation magnitude factor reaches the simulation), float32 against float64.

One short protocol for all (6 s horizon, onset U(2, 3) s, window [onset + 1, onset + 3) s,
2 s transient, chunks of 10, noise at its nominal level): the float64 studies share one
compiled batch program, the float32 study a second, the noise-free rounding-floor runs two
more."""

from __future__ import annotations

import dataclasses
import json

import jax
import numpy as np
import pytest
import xarray as xr

from jaxftc import scenarios
from jaxftc import studies as mc
from jaxftc.cli import studies as cli_studies

TF = 6.0
CHUNK = 10
SEED = 5
MC = {"transient": 2.0, "chunk": CHUNK, "onset": [2.0, 3.0], "window": [1.0, 3.0],
      "horizon": 3.0, "noise_scale": 1.0}
FACTORS = (0.1, 1.0, 10.0, 100.0)
CLI_SETS = ["--set", "montecarlo.transient=2.0", "--set", "montecarlo.onset=[2.0, 3.0]",
            "--set", "montecarlo.window=[1.0, 3.0]", "--set", "montecarlo.horizon=3.0",
            "--chunk", str(CHUNK)]


@pytest.fixture(scope="module")
def sc():
    return scenarios.merge(scenarios.load("thesis-ch3-noise"), {"montecarlo": MC})


@pytest.fixture(scope="module")
def prep(sc):
    return mc.prepare(sc, t_final=TF)


@pytest.fixture(scope="module")
def roc_res(sc, prep):
    """2 runs per class (one chunk of 10), fa1 far above its noise (100 N)."""
    return mc.roc(sc, 2, seed=SEED, prep=prep, fault_specs={"fa1": {"magnitude": 100.0}})


@pytest.fixture(scope="module")
def det(sc, prep):
    """2 runs per (class, factor): 32 runs; thresholds from 10 fault-free runs, same program."""
    return mc.detection_vs_size(sc, 2, factors=FACTORS, seed=SEED, prep=prep, thr_prep=prep,
                                thresholds_runs=10, threshold_t_final=TF)


@pytest.fixture(scope="module")
def prec(sc, prep):
    return mc.precision(sc, 10, seed=SEED, prep=prep)


def _count_above(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.array([np.count_nonzero(v > x) for x in t]) / max(v.size, 1)


def test_roc_summary_synthetic():
    """summarize_roc on known statistics: counts, AUC against the pairwise definition."""
    rng = np.random.default_rng(0)
    prep = mc.Prepared(scenario={}, built=None, channels=("a", "b"), elem=np.array([0, 1]),
                       scale=np.ones(2), classes=("A", "B", "none"),
                       class_channels={"A": (0,), "B": (1,)})
    cls = np.array(["A"] * 30 + ["B"] * 30 + ["none"] * 40)
    stat = rng.lognormal(size=(100, 2))
    stat[:30, 0] *= 3.0  # channel a separates A from none
    stat[30, 1] = stat[70, 1]  # ties between B's channel and none runs
    stat[31, 1] = stat[71, 1]
    ds = xr.Dataset({"mean_abs": (("realisation", "channel"), stat),
                     "ok": ("realisation", np.ones(100, np.int8))},
                    coords={"class": ("realisation", cls), "channel": ["a", "b"]})
    s = mc.summarize_roc(ds, prep, n_thresholds=50)
    for j, (ch, c) in enumerate([("a", "A"), ("b", "B")]):
        r = s["roc"][ch]
        d, f = stat[cls == c, j], stat[cls == "none", j]
        t = np.asarray(r["thresholds"])
        assert t.size == 50 and np.all(np.diff(t) > 0)
        np.testing.assert_array_equal(r["pd"], _count_above(d, t))
        np.testing.assert_array_equal(r["pfa"], _count_above(f, t))
        assert r["pd"][0] == 1 and r["pfa"][0] == 1 and r["pd"][-1] == 0 and r["pfa"][-1] == 0
        pair = np.mean((d[:, None] > f[None, :]) + 0.5 * (d[:, None] == f[None, :]))
        assert r["auc"] == pytest.approx(pair, abs=1e-12)
        assert r["auc_grid"] == pytest.approx(r["auc"], abs=0.05)
        for a, v in r["pd_at_pfa"].items():
            assert v["pfa"] <= float(a) and v["pd"] == np.mean(d > v["threshold"])
    assert s["roc"]["a"]["auc"] > 0.8 > s["roc"]["b"]["auc"]


def test_roc_monotone_and_matches_numpy(roc_res, prep):
    s = roc_res
    ds = s["dataset"]
    assert s["nan_runs"] == 0 and s["runs"] == 2 * len(prep.classes)
    assert list(ds["class"].values) == list(prep.classes) * 2
    stat = ds["mean_abs"].values
    cls = ds["class"].values.astype(str)
    for j, ch in enumerate(prep.channels):
        r = s["roc"][ch]
        pd, pfa, t = (np.asarray(r[k]) for k in ("pd", "pfa", "thresholds"))
        assert t.size == 200
        assert np.all(np.diff(pd) <= 0) and np.all(np.diff(pfa) <= 0)  # monotone in thr
        d = stat[cls == r["class"], j]
        f = stat[cls == "none", j]
        np.testing.assert_array_equal(pd, _count_above(d, t))
        np.testing.assert_array_equal(pfa, _count_above(f, t))
        assert t[0] < min(d.min(), f.min()) and t[-1] == max(d.max(), f.max())
    # fa1 = 100 N, far above its noise: separated at every false-alarm level
    r = s["roc"]["fa1"]
    assert r["auc"] == 1.0 and all(v["pd"] == 1.0 for v in r["pd_at_pfa"].values())
    assert json.loads(ds.attrs["summary_json"])["roc"]["fa1"]["auc"] == 1.0


def test_detection_vs_size(det, sc, prep):
    s = det
    ds = s["dataset"]
    K = 4  # fa1 fa2 fa3 fs
    assert s["runs"] == 2 * K * len(FACTORS) and s["nan_runs"] == 0
    # thresholds: the FAR thresholds of the 10-run fault-free study (seed + 1000003)
    ts = mc.thresholds(sc, 10, seed=SEED + mc.THRESHOLD_SEED_OFFSET, prep=prep)
    assert s["thresholds"] == ts["far_thresholds"]
    # class and factor from the index; the magnitude is the nominal one times the factor
    i = ds["realisation"].values
    assert list(ds["class"].values) == [("fa1", "fa2", "fa3", "fs")[k % K] for k in i]
    np.testing.assert_array_equal(ds["factor"].values,
                                  np.asarray(FACTORS)[(i // K) % len(FACTORS)])
    nominal = {"fa1": 1.0, "fa2": 2.0, "fa3": 0.01, "fs": 3.0}
    np.testing.assert_allclose(ds["magnitude"].values,
                               [nominal[c] * f for c, f in zip(ds["class"].values,
                                                               ds["factor"].values,
                                                               strict=True)], rtol=1e-15)
    for c in s["channels"].values():
        pd = np.array([p["pd"] for p in c["points"]])
        assert [p["n"] for p in c["points"]] == [2] * len(FACTORS)
        assert pd[-1] >= pd[0] and np.all(np.diff(pd) >= -0.5)  # non-decreasing, 2 runs
        big = abs(c["points"][-1]["size"]) > 3 * c["threshold"]
        if big:  # far above the alpha threshold: always detected
            assert c["points"][-1]["pd"] == 1.0
    assert s["channels"]["fa1"]["points"][-1]["pd"] == 1.0  # 100 N against ~20 N
    mn = s["channels"]["fa1"]["min"]
    assert mn["factor"] in FACTORS[1:] and mn["size"] == pytest.approx(mn["factor"] * 1.0)
    assert s["channels"]["fs2"]["unit"] == "m/s" and s["channels"]["fa3"]["unit"] == "N m"
    # the estimate grows with the factor (between noise and saturation)
    med = [np.median(ds["mean_abs"].sel(channel="fa1").values[
        (ds["class"].values == "fa1") & (ds["factor"].values == f)]) for f in FACTORS]
    assert med[3] > 2 * med[2] and med[2] > med[0]


def test_factor_equals_explicit_magnitude(det, prep):
    """A realisation at factor F gives bitwise what the same realisation gives with the
    class' magnitude set to nominal x F in the templates: the factor reaches the loop."""
    proto = mc.Protocol(classes=("fa1", "fa2", "fa3", "fs"),
                        templates=mc.class_faults(prep), onset=(2.0, 3.0), window=(1.0, 3.0),
                        levels=np.array([det["thresholds"][c] for c in prep.channels]),
                        noise_scale=1.0, factors=FACTORS)
    F = 10.0
    idx = np.array([i for i in range(200) if FACTORS[(i // 4) % 4] == F][:CHUNK])
    key = jax.random.key(SEED)
    a, _ = mc.run_chunk(prep, proto, key, idx)
    nominal = {"fa1": 1.0, "fa2": 2.0, "fa3": 0.01, "fs": 3.0}
    explicit = dataclasses.replace(
        proto, factors=None,
        templates=mc.class_faults(prep, {c: {"magnitude": v * F} for c, v in nominal.items()}))
    b, _ = mc.run_chunk(prep, explicit, key, idx)
    for k in ("max_abs", "mean_abs", "first_exceed"):
        np.testing.assert_array_equal(a[k], b[k])
    ones, _ = mc.run_chunk(prep, dataclasses.replace(proto, factors=None), key, idx)
    assert not np.array_equal(ones["mean_abs"], a["mean_abs"])


def test_float32_runs_in_float32(prec, prep):
    s = prec
    assert s["float32_dtypes"] == {"final": ["float32"], "max_abs": "float32",
                                   "first_exceed": "float32"}
    p32 = mc.cast_prepared(prep)
    assert mc.float_dtype(p32) == np.float32 and mc.float_dtype(prep) == np.float64
    out, _ = mc.run_chunk(p32, mc.threshold_protocol(p32, 2.0), jax.random.key(SEED),
                          np.arange(CHUNK))
    assert out["first_exceed"].dtype == np.float32 and out["count"].dtype == np.float32
    np.testing.assert_array_equal(out["max_abs"], s["datasets"]["float32"]["max_abs"].values)


def test_float32_thresholds_close_to_float64(prec):
    """Tolerances: the same seed draws other noise in float32, so the thresholds of 10 runs
    differ by sampling noise (within 50 % here, and no distribution shift: KS p > 0.01);
    the rounding itself, seen in one noise-free run, stays below 0.5 % of the threshold."""
    s = prec
    assert s["nan_runs"] == {"float64": 0, "float32": 0}
    assert s["speed_ratio"] > 0 and s["good_enough"]
    for c in s["channels"].values():
        assert c["rel_diff"] < 0.5 and c["far_rel_diff"] < 0.5
        assert c["ks_pvalue"] > 0.01
        assert c["floor_diff"] < 5e-3 * c["float64"]
        assert c["floor_over_threshold"] < 1e-2
    assert "NOT" not in mc.precision_table(s)


def test_plots_and_tables(roc_res, det, prec, tmp_path):
    assert mc.plot_roc(roc_res, tmp_path / "roc.png").stat().st_size > 1000
    assert mc.plot_detection(det, tmp_path / "det.png").stat().st_size > 1000
    rows = [{"value": v, "accuracy_faulty": a, "accuracy_faulty_ci": [a - 0.1, a + 0.05],
             "accuracy": a} for v, a in [(1e-6, 0.95), (1e-4, 0.9), (1e-2, 0.3)]]
    assert mc.plot_sweep_accuracy(rows, "noise.psd", tmp_path / "s.png").stat().st_size > 1000
    base = [dict(r, accuracy_faulty=0.25, accuracy=0.4) for r in rows]
    two = mc.plot_sweep_accuracy(rows, "noise.psd", tmp_path / "s2.png", baseline=base,
                                 labels=("tuned", "defaults"))
    assert two.stat().st_size > (tmp_path / "s.png").stat().st_size  # a second series drawn
    cross = mc.accuracy_crossing([1e-2, 1e-6, 1e-4], [0.3, 0.95, 0.9])
    assert cross["reached_at"] == [1e-6, 1e-4]
    assert len(cross["crossings"]) == 1 and 1e-4 < cross["crossings"][0] < 1e-2
    for text in (mc.roc_table(roc_res), mc.detection_table(det), mc.precision_table(prec)):
        assert "fa1" in text and "fs2" in text


def test_parse_factors():
    assert cli_studies.parse_factors("0.1,1,10") == [0.1, 1.0, 10.0]
    f = cli_studies.parse_factors("1e-2:1e2:5")
    np.testing.assert_allclose(f, [1e-2, 1e-1, 1.0, 10.0, 100.0])
    with pytest.raises(ValueError, match="factors"):
        cli_studies.parse_factors("a:b")


def test_cli_roc_and_detect_size(roc_res, det, tmp_path, capsys):
    """The CLI builds the same programs (data-only differences): no new compile."""
    from jaxftc.cli import main

    png = tmp_path / "roc.png"
    rc = main(["roc", "thesis-ch3-noise", "--runs-per-class", "2", "--seed", str(SEED),
               "--noise-scale", "1.0", "--json", "--plot", str(png), *CLI_SETS])
    assert rc == 0 and png.is_file()
    s = json.loads(capsys.readouterr().out)
    assert set(s["roc"]) == {"fa1", "fa2", "fa3", "fs1", "fs2"} and s["runs_per_class"] == 2
    assert len(s["roc"]["fa2"]["pd"]) == 200 and s["compile_s"] == 0.0
    thr = tmp_path / "thr.json"
    thr.write_text(json.dumps({"thresholds": det["threshold_study"]["thresholds"],
                               "far_thresholds": det["thresholds"]}))
    rc = main(["detect-size", "thesis-ch3-noise", "--runs-per-point", "2", "--factors",
               "1,100", "--seed", str(SEED), "--thresholds-file", str(thr), *CLI_SETS])
    assert rc == 0
    out = capsys.readouterr().out
    assert "smallest size with P_D >= 0.9" in out and "fa1" in out


def test_sweep_overlays(tmp_path, capsys):
    """A sweep file's ``overlays`` (paths relative to the sweep file) reach every point: the
    swept thresholds equal a direct study of the scenario loaded with the overlay, and differ
    from those without it. 2 runs of 3 s (one compiled program per gain set)."""
    from jaxftc.cli import main

    (tmp_path / "gains").mkdir()
    (tmp_path / "gains" / "tuned.toml").write_text("[gains]\nrho2 = 0.3\ntau_f = 0.5\n")
    sets = ["sim.t_final=3.0", "montecarlo.transient=1.0"]
    (tmp_path / "sweep.toml").write_text(
        'study = "thresholds"\nscenario = "thesis-ch3-noise"\nruns = 2\nchunk = 2\n'
        f'overlays = ["gains/tuned.toml"]\nsets = {json.dumps(sets)}\n')
    assert main(["sweep", str(tmp_path / "sweep.toml"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["overlays"] == [str((tmp_path / "gains" / "tuned.toml").resolve())]
    swept = s["points"][0]["thresholds"]
    direct = mc.thresholds(scenarios.load("thesis-ch3-noise", sets=tuple(sets), overlays=(
        str(tmp_path / "gains" / "tuned.toml"),)), 2, chunk=2)["thresholds"]
    plain = mc.thresholds(scenarios.load("thesis-ch3-noise", sets=tuple(sets)), 2,
                          chunk=2)["thresholds"]
    for ch in ("fa1", "fa2", "fa3"):
        assert swept[ch] == pytest.approx(direct[ch], rel=1e-12)
        assert abs(swept[ch] - plain[ch]) > 0.05 * plain[ch]
    (tmp_path / "bad.toml").write_text('study = "thresholds"\nscenario = "thesis-ch3-noise"\n'
                                       'overlays = ["missing.toml"]\n')
    capsys.readouterr()
    assert main(["sweep", str(tmp_path / "bad.toml")]) == 2
    assert "overlay 'missing.toml' not found" in capsys.readouterr().err
