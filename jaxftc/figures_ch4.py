"""`jaxftc figures ch4`: the chapter-4 (scheme 2, FTC2) figures reproduced from the built-in
scenarios, with a JSON and markdown summary of the numbers behind them.

Figures (PNG in ``out``):

- ``fig4_2_sensor_fault.png``, ``fig4_3_actuator_faults.png``: ``thesis-ch4`` (repaired design
  ``T3 = I``, noise-free), fault estimates against the actual faults.
- ``fig4_6_sensor_noise.png``, ``fig4_7_actuator_noise.png``: ``thesis-ch4-noise``, raw
  estimates and low-pass residuals; ``fig4_8_position_noise.png``,
  ``fig4_9_velocity_noise.png``: its position and velocity tracking errors (noise-free run
  beside them).
- ``fig4_10`` ... ``fig4_13``: sensor and actuator estimates of ``large-disturbance-ftc1`` and
  ``large-disturbance-ftc2`` (the actuator estimates drawn with ``fa + dc``: the current is not
  known to either scheme, so both lump it in); ``fig4_14``/``fig4_15``: position and velocity
  tracking errors, FTC1 vs FTC2.
- ``fig4_printed_vs_repaired.png`` (and ``_log``): ``thesis-ch4-printed`` (run with the
  override) beside ``thesis-ch4``: the yaw error grows like ``exp(0.175 t)`` after the faults.

Summary: ``summary_ch4.json`` and ``summary_ch4.md``.
"""

from __future__ import annotations

import functools
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxftc import io, metrics, plotting, scenarios
from jaxftc.design.errors import DesignError

#: signals recorded by the chapter-4 runs (velocities and the current need x, x_hat, dc)
RECORD = ("e", "x", "x_hat", "tau", "fa", "fa_hat", "fs", "fs_hat", "rfa", "rfs", "dc")
COORDS = ("x", "y", "psi")
#: reference §4 / issue 5 targets for thesis-ch4 (noise-free, 100 s)
TRACK_TARGET = 2e-3
FA_TARGET = {"fa1": 0.1, "fa2": 0.1, "fa3": 0.005}
ALLOW = ("design.allow_unverified_design=true",)


def _run_one(name: str, t_final: float, sets: tuple[str, ...] = (), seed: int = 0,
             progress: bool = False):
    """One realisation of a built-in scenario: ``(built, traj {name: (T, k)}, summary)``;
    the summary also holds the warnings raised while building (``"warnings"``)."""
    from jaxftc.simulate import realisation_keys, run_batch

    sc = scenarios.load(name, sets=sets)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        built = scenarios.build(sc, record=RECORD, reduce=metrics.REDUCE,
                                exceed=metrics.EXCEED, decimate=None, t_final=t_final)
    spec = built.spec
    p = len(built.channels) - built.m
    red = metrics.reductions_for(built.fault_specs, built.m, p, spec.t_final)
    keys = realisation_keys(jax.random.key(seed), np.arange(1))
    res, timing = run_batch(built.params, keys, spec, red, chunks=20 if progress else 1,
                            progress=progress)
    summary = metrics.summarize(res, built.params, built.fault_specs, built.channels,
                                built.coords, spec.t_final, spec.dt)
    summary.update(timing)
    summary["warnings"] = sorted({str(w.message) for w in caught})
    from jaxftc.run import complete

    complete(summary, built.channels, built.coords)
    traj = {k: np.asarray(v)[0] for k, v in res.traj.items()}
    return built, traj, summary


def _ref_velocity(built, t: np.ndarray) -> np.ndarray:
    """``xd'(t)`` (T, m) of the scenario's trajectory (NumPy, same formula as
    :class:`jaxftc.trajectory.Trajectory`)."""
    tr = built.params.traj
    f = np.asarray(tr.freq)[None, :]
    arg = f * t[:, None] + np.asarray(tr.phase)[None, :]
    return np.asarray(tr.slope)[None, :] - np.asarray(tr.amp)[None, :] * f * np.sin(arg)


def _vel_error(built, tr: dict) -> np.ndarray:
    m = built.m
    return tr["x"][:, m:] - _ref_velocity(built, tr["t"][:, 0])


def _sensor_pair(built, v: np.ndarray) -> np.ndarray:
    """A (T, 1) sensor-fault signal as seen on position sensor 2 and velocity sensor 5."""
    Ds = np.asarray(built.params.design.Ds)[:, 0]
    return np.stack([Ds[1] * v[:, 0], Ds[4] * v[:, 0]], 1)


def _window_mean_abs(t: np.ndarray, v: np.ndarray, t0: float) -> list[float]:
    w = t >= t0
    return [_mean(np.abs(v[w, i])) for i in range(v.shape[1])]


def _mean(v: np.ndarray) -> float:
    """Mean, NaN for no samples (a horizon that ends before the window)."""
    return float(np.mean(v)) if np.size(v) else float("nan")


def _absmax0(v: np.ndarray) -> np.ndarray:
    """``max |v|`` over axis 0, NaN for no samples."""
    return np.abs(v).max(0) if len(v) else np.full(np.shape(v)[1:], np.nan)


def _pd_share(built, tr: dict) -> np.ndarray:
    """``M(x1h) (K0 (x1h - xd) + K1 (x2h - xd'))`` (T, m): the part of the fault that the PD
    terms of (4.5) carry in the boundary layer, so ``fa_hat - fa ~ -pd_share`` there."""
    m = built.m
    t = tr["t"][:, 0]
    xh = tr["x_hat"]
    e1h = xh[:, :m] - (tr["x"][:, :m] - tr["e"])  # x1h - xd
    e2h = xh[:, m:] - _ref_velocity(built, t)  # x2h - xd'
    g = built.params.gains
    Mq = np.asarray(jax.vmap(built.params.model.mass)(jnp.asarray(xh[:, :m])))
    a = e1h @ np.asarray(g.K0).T + e2h @ np.asarray(g.K1).T
    return np.einsum("tij,tj->ti", Mq, a)


def chapter4(out: str | Path, t_final: float = 100.0, progress: bool = False) -> dict:
    """Figs 4.2, 4.3, 4.6-4.15 counterparts and the printed-vs-repaired figure as PNGs in
    ``out``, plus ``summary_ch4.json`` and ``summary_ch4.md``.

    Args:
        out: output folder (created). t_final: horizon (s) of every run (100 in the thesis;
            the fault windows of the summary assume the thesis' fault times).
    Returns:
        ``{"files": [paths], "summary": dict, "summary_text": markdown str}``.
        ``progress``: a progress bar per run.
    """
    _run = functools.partial(_run_one, progress=progress)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    files: list[Path] = []
    summary: dict = {"t_final": t_final}
    fa_lab = ["fa1 (N)", "fa2 (N)", "fa3 (N m)"]
    fs_lab = ["fault on sensor 2 (m)", "fault on sensor 5 (m/s)"]
    e_lab = ["x - xd (m)", "y - yd (m)", "psi - psid (rad)"]
    v_lab = ["x' - xd' (m/s)", "y' - yd' (m/s)", "psi' - psid' (rad/s)"]

    # -- thesis-ch4: Figs 4.2, 4.3 -------------------------------------------------------
    b, tr, s = _run("thesis-ch4", t_final)
    t = tr["t"][:, 0]
    files.append(plotting.plot_compare(
        t, {"estimate": _sensor_pair(b, tr["fs_hat"])}, fs_lab, out / "fig4_2_sensor_fault.png",
        title="Fig. 4.2: sensor fault estimation (thesis-ch4, FTC2, T3 = I)",
        actual=_sensor_pair(b, tr["fs"])))
    files.append(plotting.plot_compare(
        t, {"estimate (4.37)-(4.39)": tr["fa_hat"]}, fa_lab, out / "fig4_3_actuator_faults.png",
        title="Fig. 4.3: actuator fault estimation from the sliding term (thesis-ch4)",
        actual=tr["fa"]))
    share = _pd_share(b, tr)
    onsets = {"fa1": 47.0, "fa2": 57.0, "fa3": 67.0}
    s["targets"] = {
        "tracking_max_40_100_below_2e-3": {c: s["tracking_max"][c] < TRACK_TARGET
                                           for c in COORDS},
        "estimate_error_mean_within": {ch: s["estimate_error"][ch]["mean"] < tol
                                       for ch, tol in FA_TARGET.items()
                                       if ch in s["estimate_error"]},
    }
    s["fa_err_mean_signed"] = {ch: _mean((tr["fa_hat"] - tr["fa"])[t >= t1, i])
                               for i, (ch, t1) in enumerate(onsets.items())}
    s["pd_share_mean"] = {ch: _mean(-share[t >= t1, i])
                          for i, (ch, t1) in enumerate(onsets.items())}
    summary["thesis-ch4"] = s

    # -- printed design: refusal, then the run with the override --------------------------
    refusal = None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scenarios.build(scenarios.load("thesis-ch4-printed"), record=(), decimate=0,
                            t_final=min(t_final, 1.0))
    except DesignError as e:
        refusal = str(e)
    bp, trp, sp = _run("thesis-ch4-printed", t_final, sets=ALLOW)
    tp = trp["t"][:, 0]
    yaw = trp["e"][:, 2]
    sp["refusal"] = refusal
    sp["refusal_names_0.175"] = bool(refusal and "0.175" in refusal)
    sp["yaw_error_final"] = float(yaw[-1])
    sp["yaw_error_final_t"] = float(tp[-1])
    sp["e_final"] = dict(zip(COORDS, map(float, trp["e"][-1]), strict=True))
    i1, i2 = np.searchsorted(tp, 0.8 * tp[-1]), len(tp) - 1
    if abs(yaw[i1]) > 0 and abs(yaw[i2]) > 0:
        sp["yaw_growth_rate_last_20pct"] = float(np.log(abs(yaw[i2]) / abs(yaw[i1]))
                                                 / (tp[i2] - tp[i1]))
    summary["thesis-ch4-printed"] = sp
    for logy, suffix in ((False, ""), (True, "_log")):
        files.append(plotting.plot_compare(
            t, {"printed design, eig(T3) = 0, 1, -0.175 (override)": trp["e"],
                "repaired design, T3 = I (thesis-ch4)": tr["e"]},
            [f"|{lab}|" if logy else lab for lab in e_lab],
            out / f"fig4_printed_vs_repaired{suffix}.png",
            title="Scheme 2: printed design diverges (x~' = -T3 x~), repaired design tracks",
            logy=logy))

    # -- noise: Figs 4.6-4.9 ------------------------------------------------------------
    bn, trn, sn = _run("thesis-ch4-noise", t_final)
    tn = trn["t"][:, 0]
    files.append(plotting.plot_compare(
        tn, {"estimate (raw)": _sensor_pair(bn, trn["fs_hat"]),
             "residual (low-pass, tau_f)": _sensor_pair(bn, trn["rfs"])}, fs_lab,
        out / "fig4_6_sensor_noise.png",
        title="Fig. 4.6: sensor fault under noise and current (thesis-ch4-noise)",
        actual=_sensor_pair(bn, trn["fs"])))
    files.append(plotting.plot_compare(
        tn, {"estimate (raw)": trn["fa_hat"], "residual (low-pass)": trn["rfa"]}, fa_lab,
        out / "fig4_7_actuator_noise.png",
        title="Fig. 4.7: actuator faults under noise and current (thesis-ch4-noise)",
        actual=trn["fa"]))
    files.append(plotting.plot_compare(
        tn, {"with noise and current": trn["e"], "noise-free (thesis-ch4)": tr["e"]}, e_lab,
        out / "fig4_8_position_noise.png", title="Fig. 4.8: position tracking error (FTC2)"))
    files.append(plotting.plot_compare(
        tn, {"with noise and current": _vel_error(bn, trn),
             "noise-free (thesis-ch4)": _vel_error(b, tr)}, v_lab,
        out / "fig4_9_velocity_noise.png", title="Fig. 4.9: velocity tracking error (FTC2)"))
    pre = (tn >= 10.0) & (tn < 40.0)
    sn["rho_c"] = float(bn.params.gains.rho_c)
    sn["residual_error_mean"] = dict(zip(
        ("fa1", "fa2", "fa3"),
        [_window_mean_abs(tn, trn["rfa"] - trn["fa"], t1)[i]
         for i, t1 in enumerate(onsets.values())], strict=True))
    sn["residual_error_mean"]["fs"] = _window_mean_abs(tn, trn["rfs"] - trn["fs"], 52.0)[0]
    sn["residual_prefault_max_10_40"] = dict(zip(
        ("fa1", "fa2", "fa3", "fs"),
        map(float, np.concatenate([_absmax0(trn["rfa"][pre]),
                                   _absmax0(trn["rfs"][pre])])), strict=True))
    summary["thesis-ch4-noise"] = sn

    # -- large disturbance: Figs 4.10-4.15 ---------------------------------------------------
    runs = {k: _run(f"large-disturbance-{k}", t_final) for k in ("ftc1", "ftc2")}
    for j, (k, (bk, trk, sk)) in enumerate(runs.items()):
        tk = trk["t"][:, 0]
        files.append(plotting.plot_compare(
            tk, {"estimate": _sensor_pair(bk, trk["fs_hat"])}, fs_lab,
            out / f"fig4_{10 + 2 * j}_sensor_large_{k}.png",
            title=f"Fig. 4.{10 + 2 * j}: sensor fault, large disturbance, {k.upper()}",
            actual=_sensor_pair(bk, trk["fs"])))
        files.append(plotting.plot_compare(
            tk, {"estimate": trk["fa_hat"], "fa + dc (what is estimated)": trk["fa"] + trk["dc"]},
            fa_lab, out / f"fig4_{11 + 2 * j}_actuator_large_{k}.png",
            title=f"Fig. 4.{11 + 2 * j}: actuator faults, large disturbance, {k.upper()} "
                  "(dc unknown: lumped into fa_hat)", actual=trk["fa"]))
        lump = trk["fa_hat"] - trk["fa"] - trk["dc"]
        sk["lumped_error_mean"] = dict(zip(
            ("fa1", "fa2", "fa3"), [_window_mean_abs(tk, lump, t1)[i]
                                    for i, t1 in enumerate(onsets.values())], strict=True))
        ve = _vel_error(bk, trk)
        sk["velocity_tracking_max"] = dict(zip(
            COORDS, map(float, _absmax0(ve[tk >= 40.0])), strict=True))
        summary[f"large-disturbance-{k}"] = sk
    (b1, tr1, s1), (b2, tr2, s2) = runs["ftc1"], runs["ftc2"]
    tl = tr1["t"][:, 0]
    files.append(plotting.plot_compare(
        tl, {"FTC1": tr1["e"], "FTC2": tr2["e"]}, e_lab, out / "fig4_14_position_large.png",
        title="Fig. 4.14: position tracking error, FTC1 vs FTC2 (large disturbance)"))
    files.append(plotting.plot_compare(
        tl, {"FTC1": _vel_error(b1, tr1), "FTC2": _vel_error(b2, tr2)}, v_lab,
        out / "fig4_15_velocity_large.png",
        title="Fig. 4.15: velocity tracking error, FTC1 vs FTC2 (large disturbance)"))
    summary["large_disturbance_ratio_ftc2_over_ftc1"] = {
        c: s2["tracking_max"][c] / max(s1["tracking_max"][c], 1e-300) for c in COORDS}

    summary["wall_s"] = time.perf_counter() - t0
    text = _ch4_markdown(summary)
    (out / "summary_ch4.json").write_text(io.dumps(summary))
    (out / "summary_ch4.md").write_text(text)
    files += [out / "summary_ch4.json", out / "summary_ch4.md"]
    return {"files": [str(f) for f in files], "summary": summary, "summary_text": text}


def _fmt(d: dict, f: str = ".3e") -> str:
    return ", ".join(f"{k} {v:{f}}" for k, v in d.items())


def _ch4_markdown(s: dict) -> str:
    a = s["thesis-ch4"]
    lines = [f"# Chapter 4 reproduction (scheme 2, FTC2; {s['t_final']:g} s runs)", "",
             "## thesis-ch4 (repaired design T3 = I, K0 = 1, K1 = 1.5, noise-free)", "",
             f"Tracking error max over [first fault, end] (target < {TRACK_TARGET:g}): "
             + _fmt(a["tracking_max"]) + ".", "",
             "| channel | mean abs(f_hat - f) | max | target | pre-fault max abs(f_hat) | "
             "settle (s) |", "|---|---|---|---|---|---|"]
    for ch, e in a["estimate_error"].items():
        tgt = f"< {FA_TARGET[ch]:g}" if ch in FA_TARGET else "as scheme 1"
        lines.append(f"| {ch} | {e['mean']:.3e} | {e['max']:.3e} | {tgt} | "
                     f"{a['pre_fault_max'][ch]:.2e} | {_settle(a['settle_s'][ch])} |")
    lines += ["", "Mean signed fa_hat - fa after each step vs the PD share "
              "-M(x1h)(K0 e + K1 e') (the boundary layer leaves v != 0, so the PD terms carry "
              "part of the fault): " + ", ".join(
                  f"{ch} {a['fa_err_mean_signed'][ch]:+.4f} vs {a['pd_share_mean'][ch]:+.4f}"
                  for ch in a["fa_err_mean_signed"]) + "."]
    p = s["thesis-ch4-printed"]
    lines += ["", "## thesis-ch4-printed (printed design, run with the override)", "",
              f"Design check without the override refuses: \"{p['refusal']}\" (names 0.175: "
              f"{p['refusal_names_0.175']}).", "",
              f"Yaw tracking error at t = {p['yaw_error_final_t']:.2f} s: "
              f"{p['yaw_error_final']:.4f} rad (reference §4: about 0.3); final errors "
              + _fmt(p["e_final"], ".4f") + "; growth rate of |yaw error| over the last 20 %: "
              f"{p.get('yaw_growth_rate_last_20pct', float('nan')):.3f} /s (eig(-T3) = "
              "+0.175)."]
    n = s["thesis-ch4-noise"]
    lines += ["", f"## thesis-ch4-noise (PSD 0.01, Ts 0.1 s, dc(0) = [1, 1, 0], "
              f"rho_c = {n['rho_c']:g})", "",
              "Tracking RMS (last 20 %): " + _fmt(n["tracking_rms"]) + ".",
              "Mean abs(f_hat - f), raw: " + _fmt({k: v["mean"] for k, v in
                                                  n["estimate_error"].items()}, ".3g") + ".",
              "Mean abs(r - f), low-pass residuals: " + _fmt(n["residual_error_mean"], ".3g")
              + ".",
              "Largest fault-free residual over [10, 40] s: "
              + _fmt(n["residual_prefault_max_10_40"], ".3g") + "."]
    f1, f2 = s["large-disturbance-ftc1"], s["large-disturbance-ftc2"]
    r = s["large_disturbance_ratio_ftc2_over_ftc1"]
    lines += ["", "## Large disturbance (xd = [9 cos t, t/3, 1], dc(0) = [4, 10, 0] unknown, "
              "K0 = K1 = 1)", "",
              "| quantity | FTC1 | FTC2 | FTC2 / FTC1 |", "|---|---|---|---|"]
    for c in COORDS:
        lines.append(f"| position error max, {c} | {f1['tracking_max'][c]:.3e} | "
                     f"{f2['tracking_max'][c]:.3e} | {r[c]:.3g} |")
    for c in COORDS:
        v1, v2 = f1["velocity_tracking_max"][c], f2["velocity_tracking_max"][c]
        lines.append(f"| velocity error max, {c} | {v1:.3e} | {v2:.3e} | "
                     f"{v2 / max(v1, 1e-300):.3g} |")
    for ch in ("fa1", "fa2", "fa3"):
        lines.append(f"| mean abs(fa_hat - fa), {ch} | {f1['estimate_error'][ch]['mean']:.3g} "
                     f"| {f2['estimate_error'][ch]['mean']:.3g} | |")
    for ch in ("fa1", "fa2", "fa3"):
        lines.append(f"| mean abs(fa_hat - fa - dc), {ch} | {f1['lumped_error_mean'][ch]:.3g} "
                     f"| {f2['lumped_error_mean'][ch]:.3g} | |")
    kyp = [w for w in f2["warnings"] if "KYP" in w]
    lines += ["", "FTC2 design-check warning: " + (kyp[0] if kyp else "(none)"), "",
              "See docs/scheme2.md for why FTC1 tracks better here, unlike the thesis' claim.",
              "", f"Wall time {s['wall_s']:.1f} s."]
    return "\n".join(lines) + "\n"


def _settle(v) -> str:
    return "never" if v is None else f"{v:.3f}"
