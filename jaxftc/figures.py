"""`jaxftc figures ch3|ch4`: the thesis' figures reproduced from the built-in scenarios,
with a JSON and markdown summary of the numbers behind them."""

from __future__ import annotations

import functools
import json
import time
from pathlib import Path

import numpy as np

from jaxftc import io, plotting, scenarios
from jaxftc.run import complete, run_scenario

SIZES = {1: (1, 1, 0.005), 2: (2, 2, 0.01), 3: (5, 5, 0.025), 4: (10, 10, 0.05)}


def _run_one(name: str, t_final: float, runs: int = 1, progress: bool = False, **over):
    sc = scenarios.load(name)
    if over:
        sc = scenarios.merge(sc, over)
    built, res, summary = run_scenario(sc, runs=runs, t_final=t_final, progress=progress)
    complete(summary, built.channels, built.coords)
    traj = {k: np.asarray(v)[0] for k, v in res.traj.items()}
    return built, traj, summary


def chapter3(out: str | Path, t_final: float = 100.0, progress: bool = False) -> dict:
    """Figs 3.3, 3.4, 3.7, 3.8, 3.9-3.12, 3.13, 3.14 as PNGs in ``out``, plus
    ``summary_ch3.json`` and ``summary_ch3.md``. Returns ``{"files", "summary", ...}``.
    ``progress``: a progress bar per run (11 runs)."""
    _run = functools.partial(_run_one, progress=progress)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    files, summary = [], {}
    b, tr, s = _run("thesis-ch3", t_final)
    summary["thesis-ch3"] = s
    t = tr["t"][:, 0]
    Ds = np.asarray(b.params.design.Ds)[:, 0]
    # Fig 3.3: sensor fault as seen on position sensor 2 and velocity sensor 5
    files.append(plotting.plot_compare(
        t, {"estimate": np.stack([Ds[1] * tr["fs_hat"][:, 0], Ds[4] * tr["fs_hat"][:, 0]], 1)},
        ["fault on sensor 2 (m)", "fault on sensor 5 (m/s)"], out / "fig3_3_sensor_fault.png",
        title="Fig. 3.3: sensor fault estimation (thesis-ch3)",
        actual=np.stack([Ds[1] * tr["fs"][:, 0], Ds[4] * tr["fs"][:, 0]], 1)))
    files.append(plotting.plot_compare(
        t, {"estimate": tr["fa_hat"]}, ["fa1 (N)", "fa2 (N)", "fa3 (N m)"],
        out / "fig3_4_actuator_faults.png", title="Fig. 3.4: actuator fault estimation "
        "(thesis-ch3)", actual=tr["fa"]))

    bn, trn, sn = _run("thesis-ch3-noise", t_final)
    summary["thesis-ch3-noise"] = sn
    tn = trn["t"][:, 0]
    files.append(plotting.plot_compare(
        tn, {"estimate (raw)": np.stack([Ds[1] * trn["fs_hat"][:, 0],
                                         Ds[4] * trn["fs_hat"][:, 0]], 1),
             "residual (low-pass, tau_f)": np.stack([Ds[1] * trn["rfs"][:, 0],
                                                     Ds[4] * trn["rfs"][:, 0]], 1)},
        ["fault on sensor 2 (m)", "fault on sensor 5 (m/s)"], out / "fig3_7_sensor_noise.png",
        title="Fig. 3.7: sensor fault under noise and current (thesis-ch3-noise)",
        actual=np.stack([Ds[1] * trn["fs"][:, 0], Ds[4] * trn["fs"][:, 0]], 1)))
    files.append(plotting.plot_compare(
        tn, {"estimate (raw)": trn["fa_hat"], "residual (low-pass)": trn["rfa"]},
        ["fa1 (N)", "fa2 (N)", "fa3 (N m)"], out / "fig3_8_actuator_noise.png",
        title="Fig. 3.8: actuator faults under noise and current (thesis-ch3-noise)",
        actual=trn["fa"]))

    table = []
    for i, fa in SIZES.items():
        _, trp, sp = _run(f"thesis-ch3-size-{i}", t_final)
        _, trb, sb = _run(f"thesis-ch3-baseline-{i}", t_final)
        summary[f"thesis-ch3-size-{i}"] = sp
        summary[f"thesis-ch3-baseline-{i}"] = sb
        tp = trp["t"][:, 0]
        files.append(plotting.plot_compare(
            tp, {"proposed observer": trp["fa_hat"], "linearized input matrix [60]":
                 trb["fa_hat"]}, ["fa1 (N)", "fa2 (N)", "fa3 (N m)"],
            out / f"fig3_{8 + i}_baseline_size{i}.png",
            title=f"Fig. 3.{8 + i}: fa = {list(fa)}: proposed vs linearized", actual=trp["fa"]))
        row = {"size": i, "fa": list(fa)}
        for ch in ("fa1", "fa2", "fa3"):
            row[f"{ch}_proposed_mean"] = sp["estimate_error"][ch]["mean"]
            row[f"{ch}_baseline_mean"] = sb["estimate_error"][ch]["mean"]
        table.append(row)
    summary["baseline_table"] = table

    _, tr0, s0 = _run("thesis-ch3-noreconf", t_final)
    summary["thesis-ch3-noreconf"] = s0
    files.append(plotting.plot_compare(
        t, {"with reconfiguration (FTC1)": tr["e"][:, :2], "without reconfiguration":
            tr0["e"][:, :2]}, ["abs(x - xd) (m)", "abs(y - yd) (m)"], out / "fig3_13_tracking_xy.png",
        title="Fig. 3.13: position tracking error (absolute, log scale)", logy=True))
    files.append(plotting.plot_compare(
        t, {"with reconfiguration (FTC1)": tr["e"][:, 2:], "without reconfiguration":
            tr0["e"][:, 2:]}, ["abs(psi - psid) (rad)"], out / "fig3_14_tracking_psi.png",
        title="Fig. 3.14: heading tracking error (absolute, log scale)", logy=True))
    ratio = {c: s0["tracking_max"][c] / max(s["tracking_max"][c], 1e-300) for c in ("x", "y",
                                                                                  "psi")}
    summary["tracking_ratio_noreconf_over_ftc1"] = ratio
    summary["wall_s"] = time.perf_counter() - t0
    text = _ch3_markdown(summary)
    (out / "summary_ch3.json").write_text(io.dumps(summary))
    (out / "summary_ch3.md").write_text(text)
    files += [out / "summary_ch3.json", out / "summary_ch3.md"]
    return {"files": [str(f) for f in files], "summary": summary, "summary_text": text}


def _ch3_markdown(s: dict) -> str:
    a = s["thesis-ch3"]
    lines = ["# Chapter 3 reproduction (noise-free thesis-ch3 unless stated)", "",
             "| channel | mean abs(f_hat - f) | max | pre-fault max abs(f_hat) | settle (s) |",
             "|---|---|---|---|---|"]
    for ch, e in a["estimate_error"].items():
        lines.append(f"| {ch} | {e['mean']:.3e} | {e['max']:.3e} | "
                     f"{a['pre_fault_max'][ch]:.2e} | {_settle(a['settle_s'][ch])} |")
    r = s["tracking_ratio_noreconf_over_ftc1"]
    lines += ["", "Tracking error max after the first fault, FTC1 vs no reconfiguration:", "",
              "| coordinate | FTC1 | no reconfiguration | ratio |", "|---|---|---|---|"]
    for c in ("x", "y", "psi"):
        lines.append(f"| {c} | {a['tracking_max'][c]:.3e} | "
                     f"{s['thesis-ch3-noreconf']['tracking_max'][c]:.3e} | {r[c]:.3g} |")
    lines += ["", "Linearized-input-matrix baseline vs proposed observer (mean abs(fa_hat - fa) "
              "after the fault settles):", "",
              "| size | fa | fa1 proposed | fa1 baseline | fa2 proposed | fa2 baseline | "
              "fa3 proposed | fa3 baseline |", "|---|---|---|---|---|---|---|---|"]
    for row in s["baseline_table"]:
        lines.append(f"| {row['size']} | {row['fa']} | " + " | ".join(
            f"{row[f'{ch}_{w}_mean']:.2e}" for ch in ("fa1", "fa2", "fa3")
            for w in ("proposed", "baseline")) + " |")
    n = s["thesis-ch3-noise"]
    lines += ["", "With noise (PSD 0.01, Ts 0.1 s) and current (thesis-ch3-noise): mean "
              "abs(f_hat - f) " + ", ".join(f"{ch} {e['mean']:.3g}" for ch, e in
                                             n["estimate_error"].items()),
              f"; tracking RMS {json.dumps({k: round(v, 4) for k, v in n['tracking_rms'].items()})}"
              ".", "", f"Wall time {s['wall_s']:.1f} s."]
    return "\n".join(lines) + "\n"


def chapter4(out: str | Path, t_final: float = 100.0, progress: bool = False) -> dict:
    """Chapter 4 figures (scheme 2); see :mod:`jaxftc.figures_ch4`."""
    from jaxftc.figures_ch4 import chapter4 as ch4

    return ch4(out, t_final=t_final, progress=progress)


def _settle(v) -> str:
    return "never" if v is None else f"{v:.3f}"
