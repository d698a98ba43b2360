"""The comparison of control laws (jaxftc.studies.laws, issue 30 item 3): the paired design,
the summary's intervals against a NumPy/SciPy recomputation, the resume, the NetCDF, the
variant mechanism, the sweep kind and its crossover. Small: two classes, three realisations
each, the pd and noreconf laws, a 6 s horizon (the compiled programs shared by the module)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from jaxftc import scenarios
from jaxftc.studies import laws as L
from jaxftc.studies import laws_report as R

SETS = ("sim.t_final=6.0", "montecarlo.onset=[1.0, 2.0]")
KW = dict(laws="pd,noreconf", classes="fa1,none", chunk=2, seed=3)


@pytest.fixture(scope="module")
def sc():
    return scenarios.load("thesis-ch3-noise", sets=SETS)


@pytest.fixture(scope="module")
def study(sc):
    """3 realisations of fa1 and none under pd and noreconf, in three chunks of 2."""
    return L.compare_laws(sc, 3, **KW)


def test_paired_draws_pd_equals_noreconf_bit_for_bit(study):
    """pd (no observers) and noreconf (observers running, unused) apply the same law to the
    same measurement: with the same noise, current and fault draws the plant runs are the
    same, so their tracking and control RMS agree bit for bit in every realisation."""
    ds = study["dataset"]
    trk = np.asarray(ds["tracking_rms"].sel(law=["pd", "noreconf"]).values)
    ctl = np.asarray(ds["control_rms"].sel(law=["pd", "noreconf"]).values)
    assert trk.shape == (6, 2, 3)
    assert np.array_equal(trk[:, 0], trk[:, 1]) and np.array_equal(ctl[:, 0], ctl[:, 1])
    assert np.all(np.asarray(ds["ok"].values) == 1)
    # the realisations differ from each other (other draws), and are positive and finite
    assert np.all(np.isfinite(trk)) and np.all(trk > 0)
    assert len({round(float(v), 12) for v in trk[:, 0, 0]}) == 6
    assert list(ds["class"].values) == ["fa1", "none"] * 3
    mag = np.asarray(ds["magnitude"].values)
    assert np.array_equal(mag, [1.0, 0.0] * 3)
    on = np.asarray(ds["onset"].values)
    assert np.all((on >= 1.0) & (on <= 2.0))
    assert study["rms_window"] == pytest.approx([4.8, 6.0])


def test_summary_intervals_against_numpy(study):
    """Means and Student-t intervals per coordinate and combined, the control RMS and the
    paired bootstrap ratio recomputed with NumPy/SciPy from the dataset."""
    from scipy import stats

    s, ds = study, study["dataset"]
    cls = np.asarray(ds["class"].values)
    trk = np.asarray(ds["tracking_rms"].sel(law="pd").values)[cls == "fa1"]
    ctl = np.asarray(ds["control_rms"].sel(law="pd").values)[cls == "fa1"]
    row = s["table"]["fa1"]["pd"]
    for i, c in enumerate(["x", "y", "psi"]):
        v = trk[:, i]
        h = stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size)
        assert row["tracking"][c] == pytest.approx([v.mean(), v.mean() - h, v.mean() + h],
                                                   rel=1e-12)
    comb = np.sqrt((trk ** 2).sum(axis=1))
    h = stats.t.ppf(0.975, 2) * comb.std(ddof=1) / math.sqrt(3)
    assert row["combined"] == pytest.approx([comb.mean(), comb.mean() - h, comb.mean() + h],
                                            rel=1e-12)
    assert row["control"][0] == pytest.approx(np.sqrt((ctl ** 2).sum(axis=1)).mean(), rel=1e-12)
    assert row["n"] == 3 and row["excluded"] == 0
    # the reference is the last law (no active law): noreconf; pd / noreconf is exactly 1
    assert s["reference"] == "noreconf"
    r = s["ratios"]["fa1"]["pd"]
    assert r["ratio"] == 1.0 and r["ci"] == [1.0, 1.0] and r["n"] == 3
    assert "faulty" not in s["table"]  # one faulty class: no aggregate
    # a paired ratio of other numbers: the same resampled realisations as NumPy's
    a, b = np.array([1.0, 2.0, 4.0, 3.0]), np.array([2.0, 2.0, 1.0, 5.0])
    got = R.paired_ratio(a, b, 0.95, n_boot=500, seed=7)
    idx = np.random.default_rng(7).integers(0, 4, size=(500, 4))
    boot = a[idx].mean(axis=1) / b[idx].mean(axis=1)
    assert got["ratio"] == pytest.approx(10 / 10)
    assert got["ci"] == pytest.approx(list(np.quantile(boot, [0.025, 0.975])))


def test_excluded_runs_are_counted_not_averaged(study):
    """A run flagged not ok is left out of its law's means and counted."""
    ds = study["dataset"].copy(deep=True)
    ok = np.asarray(ds["ok"].values).copy()
    ok[0, 0] = 0  # realisation 0 (fa1) under pd
    ds["ok"] = (("realisation", "law"), ok)
    trk = np.asarray(ds["tracking_rms"].values).copy()
    trk[0, 0, :] = np.nan
    ds["tracking_rms"] = (("realisation", "law", "coord"), trk)
    s = R.summarize_laws(ds, reference="noreconf")
    row = s["table"]["fa1"]["pd"]
    assert row["excluded"] == 1 and row["n"] == 2 and s["excluded"] == {"pd": 1, "noreconf": 0}
    want = np.asarray(ds["tracking_rms"].sel(law="pd", coord="x").values)[[2, 4]].mean()
    assert row["tracking"]["x"][0] == pytest.approx(want, rel=1e-12)
    assert s["ratios"]["fa1"]["pd"]["n"] == 2 and s["nan_runs"] == 1


def test_accommodations_counted_per_run(study):
    """Laws without the glr observer accommodate nothing (NaN count, no row); a law's count
    gives the runs with an accommodation and the tracking RMS with and without one."""
    ds = study["dataset"]
    assert np.all(np.isnan(ds["accommodated"].values))
    assert all(r["accommodated"] is None for rows in study["table"].values()
               for r in rows.values())
    ds = ds.copy(deep=True)
    acc = np.asarray(ds["accommodated"].values).copy()
    acc[:, 1] = [0, 2, 0, 0, 1, 0]  # noreconf: realisations 1 (none) and 4 (fa1)
    ds["accommodated"] = (("realisation", "law"), acc)
    s = R.summarize_laws(ds, reference="noreconf")
    comb = R.combined(np.asarray(ds["tracking_rms"].sel(law="noreconf").values))
    none = s["table"]["none"]["noreconf"]["accommodated"]
    assert none["runs"] == 1 and none["of"] == 3
    assert none["combined_with"][0] == pytest.approx(comb[1], rel=1e-12)
    assert none["combined_without"][0] == pytest.approx(comb[[3, 5]].mean(), rel=1e-12)
    assert s["table"]["fa1"]["noreconf"]["accommodated"]["runs"] == 1
    assert s["table"]["fa1"]["pd"]["accommodated"] is None


def test_resume_and_netcdf(sc, study, tmp_path):
    """Interrupted after one chunk, the same call resumes from it and ends with the numbers
    of the uninterrupted study; the NetCDF holds the per-realisation numbers with units."""
    import xarray as xr

    out = tmp_path / "laws.nc"
    part = L.compare_laws(sc, 3, out=out, max_chunks=1, **KW)
    assert part["interrupted"] and len(list((tmp_path / "laws.nc.chunks").glob("*.nc"))) == 1
    s = L.compare_laws(sc, 3, out=out, **KW)
    assert s["chunks_loaded"] == 1 and s["chunks_done"] == 2
    for v in ("tracking_rms", "control_rms", "ok"):
        assert np.array_equal(s["dataset"][v].values, study["dataset"][v].values)
    assert np.all(np.isnan(s["dataset"]["accommodated"].values))
    with xr.open_dataset(out, engine="h5netcdf") as f:
        ds = f.load()
    assert ds.attrs["study"] == "laws"
    assert ds["tracking_rms"].dims == ("realisation", "law", "coord")
    assert list(ds["law"].values) == ["pd", "noreconf"]
    assert list(ds["coord_units"].values) == ["m", "m", "rad"]
    assert list(ds["input_units"].values) == ["N", "N", "N m"]
    assert ds["onset"].attrs["units"] == "s"
    np.testing.assert_array_equal(ds["tracking_rms"].values, study["dataset"]["tracking_rms"])
    summ = json.loads(ds.attrs["summary_json"])
    assert summ["table"]["none"]["noreconf"]["combined"][0] == pytest.approx(
        study["table"]["none"]["noreconf"]["combined"][0])
    assert [v["name"] for v in summ["laws"]] == ["pd", "noreconf"]
    # another law list is another study: refused, naming what differs
    from jaxftc.errors import ResumeMismatchError

    with pytest.raises(ResumeMismatchError, match="fingerprint mismatch"):
        L.compare_laws(sc, 3, out=out, **{**KW, "laws": "pd"})


def test_law_variants_are_data(sc):
    """A variant is a name plus scenario tables; an unavailable one is skipped by default and
    refused when named; its scenario has only its loop changed."""
    laws, skipped = L.resolve_laws(None)
    names = [v.name for v in laws]
    assert names[:3] == ["pd", "noreconf", "ftc1"]
    from jaxftc.registry import OBSERVERS

    assert ("active" in names) == ("glr" in OBSERVERS)
    assert ("active" in skipped) == ("glr" not in OBSERVERS)
    ghost = L.Law("ghost", {"loop": {"controller": "ftc1"}}, observer="nothere")
    with pytest.raises(ValueError, match="needs the observer 'nothere'"):
        L.resolve_laws([ghost])
    assert L.resolve_laws([ghost, "pd"], skip_unavailable=True)[1] == {
        "ghost": ghost.unavailable()}
    with pytest.raises(ValueError, match="unknown law 'bogus'"):
        L.resolve_laws("pd,bogus")
    with pytest.raises(ValueError, match="twice"):
        L.resolve_laws("pd,pd")
    pd = L.LAWS["pd"].scenario(sc)
    assert pd["loop"]["controller"] == "pd" and pd["loop"]["observers"] is False
    assert pd["noise"] == sc["noise"] and pd["faults"] == sc["faults"]
    # the loop of another scenario (as the active law takes thesis-ch3-noise-active's)
    other = L.Law("other", tables_from="thesis-ch3-noreconf", tables=("loop",)).scenario(sc)
    assert other["loop"]["controller"] == "noreconf" and other["noise"] == sc["noise"]
    assert other["sim"] == sc["sim"]
    with pytest.raises(ValueError, match="RMS window"):
        L.compare_laws(scenarios.load("thesis-ch3-noise"), 2, t_final=45.0)
    with pytest.raises(ValueError, match="classes must be"):
        L.compare_laws(sc, 2, classes="fa9")


def test_crossover_of_synthetic_rows():
    """The paired ratio crossing 1 between grid points, interpolated in log-log, and its
    interval from where the bootstrap bounds cross."""
    def row(v, r, lo, hi):
        return {"value": v, "reference": "active",
                "ratios": {"fa1": {"ftc1": {"ratio": r, "ci": [lo, hi], "n": 10}}}}

    pts = [row(1e-2, 4.0, 3.0, 5.0), row(1e-6, 0.25, 0.2, 0.3), row(1e-4, 2.0, 0.5, 4.0)]
    c = R.laws_crossover(pts)
    v = c["groups"]["fa1"]["ftc1"]
    # log r: -log4 at 1e-6, +log2 at 1e-4: crosses 2/3 of the way in log x
    assert v["crossings"] == pytest.approx([10 ** (-6 + 2 * 2 / 3)])
    lo_x = 10 ** (-4 + 2 * (math.log(2) / math.log(6)))   # lower bound 0.5 -> 3.0
    hi_x = 10 ** (-6 + 2 * (math.log(1 / 0.3) / math.log(4 / 0.3)))
    assert v["interval"] == pytest.approx(sorted([lo_x, hi_x]))
    assert v["reference_better_at"] == [1e-4, 1e-2]
    assert "ftc1" in R.crossover_text(c)


def test_laws_sweep_runs(tmp_path, capsys, study):
    """A study = "laws" sweep over two noise levels: one row per point, the crossover and the
    figure (the programs of the module's study: a noise level changes only data)."""
    from jaxftc.cli import main

    f = tmp_path / "s.toml"
    f.write_text('study = "laws"\nscenario = "thesis-ch3-noise"\nlaws = ["pd", "noreconf"]\n'
                 'runs_per_class = 1\nchunk = 2\nseed = 3\n'
                 f'sets = {json.dumps(list(SETS))}\n[grid]\n"noise.psd" = [1e-4, 1e-2]\n')
    png = tmp_path / "s.png"
    assert main(["sweep", str(f), "--json", "--plot", str(png)]) == 0
    s = json.loads(capsys.readouterr().out)
    assert [p["value"] for p in s["points"]] == [1e-4, 1e-2]
    low, high = (p["table"]["none"]["pd"]["combined"][0] for p in s["points"])
    assert 0 < low < high  # more noise, worse tracking
    assert s["crossover"]["groups"]["none"]["pd"]["crossings"] == []  # ratio 1 everywhere
    assert png.stat().st_size > 1000


def test_cli_laws(tmp_path, capsys, study):
    """``jaxftc laws ... --json --out --plot``: the JSON summary, the NetCDF and the figure;
    the table without --json (the compiled programs of the module's study)."""
    from jaxftc.cli import main

    out, png = tmp_path / "l.nc", tmp_path / "l.png"
    argv = ["laws", "thesis-ch3-noise", *[a for s in SETS for a in ("--set", s)],
            "--runs-per-class", "3", "--laws", "pd,noreconf", "--classes", "fa1,none",
            "--chunk", "2", "--seed", "3"]
    assert main([*argv, "--json", "--out", str(out), "--plot", str(png)]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["law_names"] == ["pd", "noreconf"] and s["runs_per_class"] == 3
    assert s["table"]["fa1"]["pd"]["combined"][0] == pytest.approx(
        study["table"]["fa1"]["pd"]["combined"][0], rel=1e-12)
    assert out.is_file() and png.stat().st_size > 1000
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "| fa1 | pd |" in text and "/ noreconf" in text
