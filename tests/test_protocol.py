"""One study protocol: the horizon (``--t-final``, else ``onset[1] + montecarlo.horizon``),
``--onset A:B`` / ``--window A:B``, the GLR settings (the scenario's ``[glr]`` table and
``--glr-window/--glr-stride/--glr-floor``), and the refusals (exit 2, the message naming the
fix) before anything is built, compiled or simulated."""

from __future__ import annotations

import argparse

import pytest

from jaxftc import scenarios
from jaxftc.cli import main

N3 = "thesis-ch3-noise"


@pytest.fixture
def tripwire(monkeypatch):
    """Fail the test if anything is built or simulated."""
    from jaxftc import simulate
    from jaxftc.simulate import batch
    from jaxftc.studies import engine

    def boom(*a, **k):
        raise AssertionError("built or simulated before refusing the input")

    monkeypatch.setattr(scenarios, "build", boom)
    monkeypatch.setattr(simulate, "run_batch", boom)
    monkeypatch.setattr(batch, "run_batch", boom)
    monkeypatch.setattr(engine, "run_chunk", boom)


def _cli(argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as e:
        rc = e.code
    return rc, capsys.readouterr().err


@pytest.mark.parametrize("detector", ["smo", "glr"])
@pytest.mark.parametrize("study", ["confusion", "roc"])
def test_onsets_after_the_horizon_are_refused(study, detector, tripwire, capsys):
    """The issue's case: ``confusion thesis-ch3-noise --t-final 20`` read every faulty run as
    'none' with exit 0."""
    rc, err = _cli([study, N3, "--runs-per-class", "2", "--t-final", "20", "--detector",
                    detector], capsys)
    assert rc == 2, err
    assert "jaxftc: error:" in err and "never see their fault" in err
    assert "--t-final 55 or more" in err and "--onset A:B" in err and "montecarlo.onset" in err


def test_detect_size_refuses_onsets_after_the_horizon(tripwire, capsys):
    rc, err = _cli(["detect-size", N3, "--runs-per-point", "2", "--t-final", "30"], capsys)
    assert rc == 2 and "t_final = 30 s" in err and "--t-final 55 or more" in err, err


def test_onset_flag_moves_the_onsets_and_passes_the_check(capsys):
    """With --onset 1:2 the same 20 s horizon is valid (the check passes; the study is not
    run here: the threshold count is refused next, also before anything is built)."""
    rc, err = _cli(["confusion", N3, "--runs-per-class", "2", "--t-final", "20", "--onset",
                    "1:2", "--thresholds-runs", "0"], capsys)
    assert rc == 2 and "never see their fault" not in err and "thresholds" in err, err


def test_glr_window_longer_than_the_run_names_the_key(tripwire, capsys):
    rc, err = _cli(["thresholds", N3, "--runs", "2", "--detector", "glr", "--t-final", "18",
                    "--onset", "1:2", "--window", "0.5:1"], capsys)
    assert rc == 2, err
    assert "glr.window_s = 20 s is longer than the run (t_final = 18 s)" in err
    assert "--glr-window" in err and "[glr] window_s" in err
    # the same window from the scenario's table
    rc, err = _cli(["thresholds", N3, "--runs", "2", "--detector", "glr", "--t-final", "18",
                    "--onset", "1:2", "--window", "0.5:1", "--set", "glr.window_s=19"], capsys)
    assert rc == 2 and "glr.window_s = 19 s" in err, err


@pytest.mark.parametrize("argv, needle", [
    (["--onset", "5:x"], "argument --onset: expected A:B"),
    (["--onset", "9:3"], "argument --onset: need 0 <= A <= B"),
    (["--window=-1:3"], "argument --window: need 0 <= A <= B"),
    (["--glr-window", "5"], "--glr-window set the GLR detector: add --detector glr"),
    (["--detector", "glr", "--glr-stride", "0"], "--glr-stride"),
    (["--detector", "glr", "--glr-window", "-2"], "--glr-window"),
    (["--set", "glr.windw=3"], "unknown key 'windw' in [glr]"),
    (["--set", "glr.window_s=-1"], "glr.window_s"),
    (["--set", "glr.stride=0.5"], "glr.stride"),
])
def test_protocol_flags_refused(argv, needle, tripwire, capsys):
    rc, err = _cli(["confusion", N3, "--runs-per-class", "2", *argv], capsys)
    assert rc == 2, err
    assert needle in err, err


def test_flags_fold_into_the_scenario():
    from jaxftc.cli.common import protocol_overrides

    sc = scenarios.load(N3)
    args = argparse.Namespace(onset=(1.0, 2.0), window=(0.5, 1.5), glr_window=4.0,
                              glr_stride=2, glr_floor=None)
    out = protocol_overrides(sc, args)
    assert out["montecarlo"]["onset"] == [1.0, 2.0]
    assert out["montecarlo"]["window"] == [0.5, 1.5]
    assert out["glr"] == {"window_s": 4.0, "stride": 2}
    assert "glr" not in sc  # the loaded scenario is not changed
    assert "[glr]" in scenarios.to_toml(out)  # the stored scenario reproduces the run


def test_one_horizon():
    from jaxftc.studies import study_horizon

    st = {"onset": [20.0, 40.0], "window": [5.0, 15.0], "horizon": 20.0}
    assert study_horizon(st, None) == 60.0  # onset[1] + montecarlo.horizon
    assert study_horizon(st, 45.5) == 45.5  # --t-final wins
    assert study_horizon(st, None, default_after=15.0) == 55.0
    with pytest.raises(ValueError, match="--t-final 55 or more"):
        study_horizon(st, 45.0)  # the latest onset's decision window would start at 45 s


def test_glr_study_settings_follow_the_scenario():
    from jaxftc.detectors.study import _study_settings, glr_settings

    sc = scenarios.load(N3)
    st = _study_settings(sc)
    assert st["t_final"] == 55.0 and st["detector"] == {}  # onset[1] + window[1]
    sc2 = scenarios.merge(sc, {"montecarlo": {"horizon": 30.0}, "glr": {"window_s": 10.0}})
    st2 = _study_settings(sc2, stride=2)
    assert st2["t_final"] == 70.0  # montecarlo.horizon, the one meaning
    assert st2["detector"] == {"window_s": 10.0, "stride": 2}
    assert glr_settings(sc2, window_s=12.0) == {"window_s": 12.0}
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['x'\] in \[glr\]"):
        glr_settings({"glr": {"x": 1}})


def test_glr_threshold_runs_follow_the_false_alarm_target(monkeypatch, capsys):
    """``confusion --detector glr`` without --thresholds-runs takes 10 / alpha runs (1000 at
    the detector's 1 %), the SMO study the thesis' 40."""
    from jaxftc.detectors import study

    assert study.default_thresholds_runs(0.01) == 1000
    assert study.default_thresholds_runs(0.05) == 200
    seen = {}

    class Stop(Exception):
        pass

    def capture(*a, **k):
        seen.update(k)
        raise Stop

    monkeypatch.setattr(study, "confusion", capture)
    with pytest.raises(Stop):
        main(["confusion", N3, "--runs-per-class", "2", "--detector", "glr"])
    # the CLI leaves the default to its one home, study.confusion (None -> 10 / alpha runs)
    assert seen["thresholds_runs"] is None
    stop_thresholds = {}

    def capture_thresholds(sc, runs, **k):
        stop_thresholds["runs"] = runs
        raise Stop

    monkeypatch.undo()
    monkeypatch.setattr(study, "thresholds", capture_thresholds)
    with pytest.raises(Stop):
        main(["confusion", N3, "--runs-per-class", "2", "--detector", "glr"])
    assert stop_thresholds["runs"] == 1000
    monkeypatch.setattr(study, "confusion", capture)
    seen.clear()
    with pytest.raises(Stop):
        main(["confusion", N3, "--runs-per-class", "2", "--detector", "glr",
              "--thresholds-runs", "7"])
    assert seen["thresholds_runs"] == 7
    seen.clear()
    import jaxftc.studies as mc

    monkeypatch.setattr(mc, "confusion", capture)
    with pytest.raises(Stop):
        main(["confusion", N3, "--runs-per-class", "2"])
    assert seen["thresholds_runs"] == 40
