"""`jaxftc figures ch3|ch4` for real, on a short horizon (slow: each chapter builds and
compiles its scenarios): the PNG files and the summary it writes, with the values the
chapter's claims rest on."""

from __future__ import annotations

import json

import pytest

from jaxftc.cli import main

#: through the first faults of the thesis sequence (sensor ramp at 40 s, actuator step at 45 s)
T_SHORT = 50.0


@pytest.mark.slow
@pytest.mark.parametrize("chapter", ["ch3", "ch4"])
def test_figures_command_writes_the_chapter(chapter, tmp_path, capsys):
    out = tmp_path / chapter
    assert main(["figures", chapter, "--out", str(out), "--t-final", str(T_SHORT)]) == 0
    text = capsys.readouterr().out
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) >= 4 and all(p.stat().st_size > 10_000 for p in pngs), pngs
    assert f"figures in {out}" in text
    s = json.loads((out / f"summary_{chapter}.json").read_text())
    (out / f"summary_{chapter}.md").read_text()
    main_run = s[f"thesis-{chapter}"]
    print(json.dumps({k: main_run[k] for k in ("tracking_rms", "estimate_error",
                                                "pre_fault_max") if k in main_run}))
    # nothing is estimated before the first fault (40 s), the loop tracks
    assert max(main_run["pre_fault_max"].values()) < 1e-2, main_run["pre_fault_max"]
    assert max(v for v in main_run["tracking_rms"].values() if v is not None) < 0.5
    if chapter == "ch3":  # Fig. 3.13-3.14: without reconfiguration the loop tracks worse
        # on every coordinate, by orders of magnitude (measured at 50 s: x 557, y 1292, psi
        # 2056); an FTC1 that cancels only half of fa_hat gives x 0.91, y 21, psi 1003
        r = s["tracking_ratio_noreconf_over_ftc1"]
        print(r)
        assert set(r) == {"x", "y", "psi"} and min(r.values()) > 100, r
