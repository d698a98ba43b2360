"""Summary numbers of a run: tracking/control RMS, fault-estimation errors, settling times.

The windows follow the scheme-1 issue: for each fault channel (``fa1..fam``, ``fs``/``fs1..``)
``estimate_error`` is ``|f_hat - f|`` over ``[onset + duration + 2 s, t_final]``,
``pre_fault_max`` is ``max |f_hat|`` over ``[1 s, first onset)``, ``settle_s`` the time after
onset until ``|f_hat - f|`` stays within 5 % of the fault magnitude (None if it never does); ``tracking_max`` is
``max |x1 - xd|`` over ``[first onset, t_final]``; ``tracking_rms`` and ``control_rms`` are over
the last 20 % of the horizon. All are computed from running reductions in the scan.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from jaxftc._pytree import host_leaf
from jaxftc.fault_specs import parse, parse_all
from jaxftc.simulate import Reductions, SimResult, signal_slices

REDUCE = ("e", "tau", "fa_hat", "fs_hat", "fa_err", "fs_err")
EXCEED = ("fa_err", "fs_err")
SETTLE_FRACTION = 0.05


@dataclasses.dataclass(frozen=True)
class ChannelFaults:
    """Per fault channel: first onset (s), end of its ramp (s), magnitude (max |.|)."""

    onset: np.ndarray
    end: np.ndarray
    magnitude: np.ndarray


def fault_channel(f: dict, m: int) -> int | None:
    """Index of a fault spec's channel in ``fa1..fam, fs1..fsp`` (None: an explicit sensor
    ``direction``, outside the columns of ``Ds``)."""
    return parse(f, m).channel


def settle_windows(cf: ChannelFaults, t_final: float) -> list[list[float]]:
    """Per channel ``[end + 2 s, t_final]`` (the estimate-error window; empty without a fault)."""
    end = t_final + 1.0
    return [[cf.end[c] + 2.0 if np.isfinite(cf.onset[c]) else end, end]
            for c in range(cf.onset.shape[0])]


def channel_faults(fault_specs: list[dict], m: int, p: int) -> ChannelFaults:
    """Onset, ramp end and size per channel (inf onset for channels without a fault)."""
    k = m + p
    onset = np.full(k, np.inf)
    end = np.full(k, -np.inf)
    mag = np.zeros(k)
    for f in parse_all(fault_specs, m):
        c = f.channel
        if c is None:
            continue
        onset[c] = min(onset[c], f.onset)
        end[c] = max(end[c], f.end)
        mag[c] = max(mag[c], abs(f.magnitude))
    return ChannelFaults(onset, end, mag)


def reductions_for(fault_specs: list[dict], m: int, p: int, t_final: float) -> Reductions:
    """Windows and levels for :func:`summarize` (order matters: see there)."""
    cf = channel_faults(fault_specs, m, p)
    first = float(np.min(cf.onset)) if np.isfinite(cf.onset).any() else t_final
    wins = [[0.8 * t_final, t_final + 1.0], [first, t_final + 1.0], [1.0, first]]
    wins += settle_windows(cf, t_final)
    has = np.isfinite(cf.onset) & (cf.magnitude > 0)
    level = np.where(has, SETTLE_FRACTION * cf.magnitude, np.inf)
    start = np.where(has, cf.onset, np.inf)
    return Reductions(host_leaf(np.array(wins)), host_leaf(level), host_leaf(start))


def _nanmean_ok(a: np.ndarray, ok: np.ndarray) -> float:
    return float(np.mean(a[ok])) if ok.any() else math.nan


def summarize(res: SimResult, params: Any, fault_specs: list[dict], channels: tuple[str, ...],
              coords: tuple[str, ...], t_final: float, dt: float) -> dict:
    """Summary dict from a (batched, leading axis B) :class:`SimResult` computed with
    ``reduce = REDUCE``, ``exceed = EXCEED`` and :func:`reductions_for`. Realisations with
    ``ok = False`` (NaN/divergence) are excluded and counted in ``nan_runs``."""
    ok = np.atleast_1d(np.asarray(res.ok))
    m = len(coords)
    p = len(channels) - m
    sl = signal_slices(params, REDUCE)
    mx = np.asarray(res.max_abs).reshape(ok.shape[0], *res.max_abs.shape[-2:])
    sa = np.asarray(res.sumabs).reshape(mx.shape)
    sq = np.asarray(res.sumsq).reshape(mx.shape)
    cnt = np.asarray(res.count).reshape(ok.shape[0], -1)
    last = np.asarray(res.last_exceed).reshape(ok.shape[0], -1)
    cf = channel_faults(fault_specs, m, p)

    def rms(name, w=0):
        s = sl[name]
        v = np.sqrt(sq[:, w, s] / np.maximum(cnt[:, w, None], 1))
        if not (ok.any() and cnt[ok, w].max() > 0):  # an empty window: NaN (JSON null)
            return [math.nan] * v.shape[1]
        return [_nanmean_ok(v[:, i], ok) for i in range(v.shape[1])]

    out: dict[str, Any] = {
        "runs": int(ok.shape[0]),
        "nan_runs": int((~ok).sum()),
        "dt": dt,
        "t_final": t_final,
        "tracking_rms": dict(zip(coords, rms("e"), strict=True)),
        "control_rms": {f"tau{i + 1}": v for i, v in enumerate(rms("tau"))},
        # None when no fault starts within the horizon (empty window)
        "tracking_max": dict(zip(coords, [float(np.max(mx[ok, 1, sl["e"]][:, i]))
                                          if ok.any() and cnt[ok, 1].max() > 0 else None
                                          for i in range(m)], strict=True)),
    }
    est, pre, settle = {}, {}, {}
    err_idx = list(range(sl["fa_err"].start, sl["fa_err"].stop)) + list(
        range(sl["fs_err"].start, sl["fs_err"].stop))
    hat_idx = list(range(sl["fa_hat"].start, sl["fa_hat"].stop)) + list(
        range(sl["fs_hat"].start, sl["fs_hat"].stop))
    for c, name in enumerate(channels):
        pre[name] = (float(np.max(mx[ok, 2, hat_idx[c]])) if ok.any() and cnt[ok, 2].max() > 0
                     else math.nan)
        if not np.isfinite(cf.onset[c]) or cf.end[c] + 2.0 >= t_final or not ok.any():
            continue  # no settled fault on this channel within the horizon
        w = 3 + c
        n_ok = cnt[ok, w]
        mean = float(np.sum(sa[ok, w, err_idx[c]]) / max(np.sum(n_ok), 1))
        rmsv = float(np.sqrt(np.sum(sq[ok, w, err_idx[c]]) / max(np.sum(n_ok), 1)))
        est[name] = {"mean": mean, "rms": rmsv, "max": float(np.max(mx[ok, w, err_idx[c]])),
                     "window_s": [float(cf.end[c] + 2.0), t_final]}
        lt = last[ok, c]
        never = lt >= t_final - 1.5 * dt  # still outside the 5 % band at the last sample
        st = np.where(np.isfinite(lt), lt + dt - cf.onset[c], 0.0)
        # None (JSON null): some run never settled within the horizon
        settle[name] = None if (never.any() or not st.size) else float(np.mean(st))
    out["estimate_error"] = est
    out["pre_fault_max"] = pre
    out["settle_s"] = settle
    return out
