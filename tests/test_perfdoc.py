"""docs/performance.md's generated figures section is what ``benchmarks/perfdoc.py`` makes of
the results JSONs (so the doc cannot drift from them), and a moved number is caught."""

from __future__ import annotations

import copy
import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load():
    spec = importlib.util.spec_from_file_location("_jaxftc_perfdoc",
                                                  ROOT / "benchmarks" / "perfdoc.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


PD = _load()


def test_generated_section_is_up_to_date():
    assert PD.current() == PD.generate(), "run python benchmarks/perfdoc.py"


def test_the_section_quotes_the_stored_figures():
    """The headline figures of the JSONs are in the section, each with its date."""
    sec = PD.current()
    numba = PD.load("results-numba.json")
    best = max(r["steps_per_s"] for r in numba["results"] if r["impl"] == "jaxftc:2")
    assert f"**{PD.e3(best)}**" in sec and numba["environment"]["date"][:10] in sec
    for r in PD.load("results-sweep10k.json") + PD.load("results-thesis-study.json"):
        assert f"**{r['wall_s']:.1f} s**" in sec, r["command"]
    assert f"**{PD.load('results-glr-confusion.json')['rerun']['wall_s']:.1f} s**" in sec


def test_a_moved_figure_makes_the_section_stale(monkeypatch):
    """One stored rate changed by 1 % changes the generated text."""
    real = PD.load

    def moved(name):
        d = copy.deepcopy(real(name))
        if name == "results-numba.json":
            d["results"][-1]["steps_per_s"] *= 1.01
        return d

    before = PD.generate()
    monkeypatch.setattr(PD, "load", moved)
    assert PD.generate() != before


def test_rate_format():
    assert [PD.e3(x) for x in (6458845.85, 999999.0, 1.0e9)] == ["6.46e6", "1.00e6", "1.00e9"]
    assert [PD.e1(x) for x in (16_000_000, 1e9, 99_000)] == ["1.6e7", "1.0e9", "9.9e4"]


def test_missing_markers_are_an_error():
    with pytest.raises(ValueError, match="generated:begin"):
        PD.current("no markers here")
