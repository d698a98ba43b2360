"""The figures README.md, docs/*.md and the notebooks quote from a results JSON under
``benchmarks/`` (``benchmarks/docfigures.py``) are the ones the JSON makes, and a moved
number is caught."""

from __future__ import annotations

import copy
import dataclasses
import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load():
    spec = importlib.util.spec_from_file_location("_jaxftc_docfigures",
                                                  ROOT / "benchmarks" / "docfigures.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # a dataclass looks its module up
    spec.loader.exec_module(mod)
    return mod


DF = _load()


def test_every_figure_is_in_its_file():
    """Every typed figure checked against its JSON (docs/performance.md's figures are a
    generated section instead, checked by tests/test_perfdoc.py)."""
    figs = DF.figures()
    assert len(figs) >= 16 and {f.path for f in figs} >= {
        "README.md", "docs/detectors.md", "docs/results.md",
        "docs/montecarlo.md", "benchmarks/README.md"}
    assert DF.stale(figs) == [], "run python benchmarks/docfigures.py --list"


def test_the_readme_glr_headline_from_the_stored_study():
    """README's 77.2 % faulty / 81.3 % overall are the stored study's llr_decision counts
    (618/800, 813/1000), its 95 % intervals those docs/detectors.md prints."""
    d = DF.load(DF.GLR_JSON)
    a = DF.glr_accuracy(d, "llr_decision")
    assert (sum(v for k, v in d["correct"]["llr_decision"].items() if k != "none"),
            sum(d["correct"]["llr_decision"].values())) == (618, 813)
    assert round(a["faulty"], 1) == 77.2 and round(a["overall"], 1) == 81.3
    assert [round(x, 1) for x in a["faulty_ci"]] == [74.2, 80.1]
    assert "77.2 % faulty classes, 81.3 % overall" in (ROOT / "README.md").read_text()
    assert d["runs_per_class"] == 200 and d["thresholds_runs"] == 1000 and d["alpha"] == 0.01


def test_clopper_pearson_as_jaxftc():
    from jaxftc import studies as mc

    for k, n in ((0, 10), (3, 10), (618, 800), (800, 800)):
        assert DF.clopper_pearson(k, n) == pytest.approx(mc.clopper_pearson(k, n, 0.95),
                                                         abs=1e-12)


def test_a_moved_figure_is_stale(monkeypatch):
    """One run fewer in the stored study changes the row of docs/detectors.md, the notebook's
    and the README's headline: all three reported stale."""
    d = DF.load(DF.GLR_JSON)
    d["correct"]["llr_decision"]["fa3"] -= 1
    monkeypatch.setattr(DF, "load", lambda name: d)
    bad = DF.stale(DF.glr_figures())
    assert {f.path for f in bad} == {"README.md", "docs/detectors.md",
                                     "notebooks/03_monte_carlo.py"}
    f = dataclasses.replace(DF.glr_figures()[0], text="no such text")
    assert DF.stale([f]) == [f]


def test_glr_study_rerun_reproduces_the_transcribed_table():
    """The full GLR study re-run on 2026-12-24 (``rerun`` in the JSON: the study's own
    ``--json``) gave every variant's per-class correct counts of the table the docs quote."""
    d = DF.load(DF.GLR_JSON)
    rerun = d["rerun"]["class_correct"]
    for variant in ("glr_decision", "glr_run", "llr_decision", "llr_run"):
        assert rerun[variant] == d["correct"][variant], variant
    assert d["rerun"]["llr_decision_accuracy"] == pytest.approx(0.813)


@pytest.mark.parametrize("name, edit, paths", [
    ("results-sweep10k.json", lambda d: d[0].update(wall_s=d[0]["wall_s"] / 2),
     {"docs/results.md"}),
    ("results-numba.json", lambda d: d["ratios"][0].update(
        {"jaxftc:2/numba:2": d["ratios"][0]["jaxftc:2/numba:2"] / 2}),
     {"benchmarks/README.md"}),
    ("results-glr-confusion.json", lambda d: d["rerun"].update(wall_s=2 * d["rerun"]["wall_s"]),
     {"docs/detectors.md"}),
])
def test_a_moved_timing_is_stale(monkeypatch, name, edit, paths):
    """A timing halved or doubled in its results JSON makes the figures quoting it stale, in
    each file that quotes it (and no other)."""
    import copy

    real = DF.load
    d = copy.deepcopy(real(name))
    edit(d)
    monkeypatch.setattr(DF, "load", lambda n: d if n == name else real(n))
    assert {f.path for f in DF.stale()} == paths


def test_laws_goal_and_false_accommodations_from_the_stored_study():
    """results-laws.json's goal rows are its own tables: per point and class the better of
    ftc1 and noreconf (lower mean combined RMS), that law's paired ratio to active and the 2x
    / 5x flags; the false-accommodation rate and its Clopper-Pearson interval from its
    counts; pd equals noreconf bit for bit in the runs."""
    d = DF.load(DF.LAWS_JSON)
    for key, p in d["points"].items():
        assert p["pd_equals_noreconf"] is True, key
        assert p["reference"] == "active" and set(p["goal"]) == set(DF.LAW_GROUPS), key
        for g, o in p["goal"].items():
            t = p["table"][g]
            assert o["law"] == min(("ftc1", "noreconf"), key=lambda law: t[law]["combined"][0])
            r = p["ratios"][g][o["law"]]
            assert (o["ratio"], o["ci"]) == (r["ratio"], r["ci"])
            for x in (2, 5):
                assert o[f"{x}x"] == {"ratio": r["ratio"] >= x, "ci_low": r["ci"][0] >= x}
    f = d["false_accommodations"]
    assert f["runs"] == sum(x["runs"] for x in f["files"]) >= 200
    assert f["accommodated_runs"] == sum(x["accommodated_runs"] for x in f["files"])
    assert f["rate_ci95"] == pytest.approx(list(DF.clopper_pearson(f["accommodated_runs"],
                                                                    f["runs"])))


def test_a_moved_laws_figure_is_stale(monkeypatch):
    """A changed ratio in the stored law study makes docs/laws.md's and docs/active.md's goal
    tables stale."""
    d = copy.deepcopy(DF.load(DF.LAWS_JSON))
    d["points"]["psd_1e-2"]["goal"]["fa1"]["ratio"] += 0.1
    monkeypatch.setattr(DF, "load", lambda name: d)
    assert {f.path for f in DF.stale(DF.laws_figures())} == {"docs/laws.md", "docs/active.md"}
