"""The sweep files shipped in ``sweeps/`` read, check and load every point's scenario (what
``jaxftc sweep`` does before its first study), with the study, grid and sizes their docs
quote; the quick smoke sweep runs as shipped (slow)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from jaxftc.studies import sweep as SW

SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"
#: file -> (study, detector, grid key, number of points, runs (per class) , threshold runs)
SHIPPED = {
    "laws-noise.toml": ("laws", "smo", "noise.psd", 7, 200, None),
    "laws-noise-30.toml": ("laws", "smo", "noise.psd", 7, 30, None),
    "laws-noise-yaw-30.toml": ("laws", "smo", "noise.psd", 7, 30, None),
    "laws-noise-blend-30.toml": ("laws", "smo", "noise.psd", 7, 30, None),
    "noise-accuracy-glr.toml": ("confusion", "glr", "noise.psd", 5, 40, 100),
    "noise-accuracy-quick.toml": ("confusion", "smo", "noise.psd", 4, 4, 10),
    "noise-accuracy-tuned.toml": ("confusion", "smo", "noise.psd", 8, 40, 40),
    "noise-accuracy.toml": ("confusion", "smo", "noise.psd", 8, 40, 40),
    "thesis-ch3-confusion.toml": ("confusion", "smo", None, 1, 40, 40),
    "thesis-ch3-thresholds-10k.toml": ("thresholds", "smo", None, 1, 10000, None),
    "thesis-ch3-thresholds.toml": ("thresholds", "smo", None, 1, 40, None),
}


def test_every_shipped_sweep_is_listed():
    assert sorted(p.name for p in SWEEPS.glob("*.toml")) == sorted(SHIPPED)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_sweep_reads_and_validates(name):
    path = str(SWEEPS / name)
    cfg = SW.read_sweep(path)
    study, detector, key, n_points, runs, thr_runs = SHIPPED[name]
    assert cfg.get("study", "thresholds") == study and cfg.get("detector", "smo") == detector
    overlays = tuple(str(SW.sweep_path(path, o)) for o in cfg.get("overlays", []))
    assert all(Path(o).is_file() for o in overlays)
    points = SW.sweep_points(cfg, overlays)  # loads (and so validates) every point's scenario
    assert len(points) == n_points and {k for k, _ in points} == {key}
    assert cfg["runs" if study == "thresholds" else "runs_per_class"] == runs
    assert cfg.get("thresholds_runs") == thr_runs


@pytest.mark.slow
def test_quick_sweep_runs_as_shipped(capsys):
    """``jaxftc sweep sweeps/noise-accuracy-quick.toml --json``: four points of 4 runs per
    class (5 classes) and 10 threshold runs each, every run finite, accuracies fractions of
    the 20 runs, the noisiest point no more accurate than the quietest."""
    from jaxftc.cli import main

    assert main(["sweep", str(SWEEPS / "noise-accuracy-quick.toml"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    pts = s["points"]
    assert [p["value"] for p in pts] == [1e-8, 1e-6, 1e-4, 1e-2], pts[0].keys()
    for p in pts:
        assert round(p["accuracy"] * 20) == pytest.approx(p["accuracy"] * 20, abs=1e-9), p
    assert pts[-1]["accuracy"] <= pts[0]["accuracy"]


class _Stop(Exception):
    pass


@pytest.mark.parametrize("given, want", [(None, "default"), (100, 100)])
def test_glr_sweep_threshold_runs_default_is_the_confusion_default(monkeypatch, given, want):
    """A ``detector = "glr"`` confusion sweep without ``thresholds_runs`` runs as many
    fault-free threshold runs as ``jaxftc confusion --detector glr``:
    ``default_thresholds_runs(alpha)`` (1000 at 1 %), not the SMO sweep's 40."""
    from jaxftc import scenarios
    from jaxftc.cli import detector as D
    from jaxftc.detectors import study as S

    seen = {}

    def thresholds(sc, runs, **kw):
        seen["runs"], seen["alpha"] = runs, kw["alpha"]
        raise _Stop

    monkeypatch.setattr(S, "setup", lambda *a, **k: None)  # nothing designed or compiled
    monkeypatch.setattr(S, "thresholds", thresholds)
    cfg = {"study": "confusion", "detector": "glr", "runs_per_class": 2}
    if given is not None:
        cfg["thresholds_runs"] = given
    with pytest.raises(_Stop):
        D.sweep_point(cfg, scenarios.load("thesis-ch3-noise"), "base",
                      {"seed": 0, "chunk": None, "out": None, "progress": False})
    assert seen["alpha"] == 0.01
    assert seen["runs"] == (S.default_thresholds_runs(0.01) if want == "default" else want)
    assert S.default_thresholds_runs(0.01) == 1000
