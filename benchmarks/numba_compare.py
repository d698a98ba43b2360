"""The same closed-loop step in plain NumPy, numba and jaxftc: realisation-steps per second.

Usage::

    python benchmarks/numba_compare.py [--batches 1000,10000] [--t-final T]
                                       [--impls numpy,numba,jaxftc] [--json FILE]

The closed loop is the built-in scenario ``thesis-ch3-noise``: the AUV plant integrated with
classical RK4 at ``dt = 1e-3`` s, the sensor sliding-mode observer, the actuator SMO, the
reconfigured inverse-dynamics controller FTC1, the residual low-pass filters, zero-order-held
measurement noise (one sample per ``Ts = 0.1`` s), the ocean-current random walk (force
mapping, ``dc_nom`` known to the observer) and the scenario's four faults. Every number
(design matrices, gains, plant, trajectory, faults, noise sigma, current ``q_w``) comes from
``jaxftc.scenarios.build``; the equations are restated here from ``tests/oracle.py`` (nothing
is imported from ``tests/``). Three implementations:

1. ``numpy``: vectorised over the batch (arrays of shape (B, ...)), Python loop over steps.
2. ``numba``: ``@njit(parallel=True, fastmath=False)`` with ``prange`` over realisations; each
   realisation runs its own time loop in scalar/small-array float64 code, drawing its own
   random numbers (``np.random`` seeded per realisation).
3. ``jaxftc``: :func:`jaxftc.simulate.run_batch` (as ``benchmarks/throughput.py`` does).

All three keep the same running reductions and no trajectories: per time window, max |s|,
sum s, sum |s|, sum s^2 and the sample count of the filtered residuals ``s = [rfa, rfs]``
(jaxftc: ``reduce = ("rfa", "rfs")``), over the windows of :func:`jaxftc.metrics.reductions_for`
plus the whole horizon. Before timing, the NumPy and numba loops are checked noise-free
against jaxftc (``thesis-ch3`` and two variants, 2 s): trajectories, final state and
reductions must agree to 1e-8. Each (implementation, batch) row runs in a fresh subprocess
(its own peak RSS); the NumPy/numba rows do not import JAX (they read the arrays from a file).
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections import namedtuple

import numpy as np

try:
    import numba
    from numba import njit, prange
except ImportError:  # main() exits with a message; the module still imports
    numba = None

    def njit(*args, **kwargs):
        if args and callable(args[0]):
            return args[0]
        return lambda f: f

    prange = range

HERE = os.path.dirname(os.path.abspath(__file__))
SCENARIO = "thesis-ch3-noise"
IMPLS = ("numpy", "numba", "jaxftc")
#: default horizon (s) per batch size, the same for the three implementations (NumPy sets the
#: pace, ~2e5 realisation-steps/s), so the default run takes ~2-3 min on 2 cores
DEFAULT_HORIZONS = {1: 10.0, 100: 2.0, 1000: 1.0, 10000: 0.2, 100000: 0.05}
#: reduced signals (jaxftc names), in this order: rfa (m), rfs (p)
REDUCED = ("rfa", "rfs")
VERIFY_T = 2.0
VERIFY_TOL = 1e-8
VERIFY_BATCH = 3
#: the scenario's faults compressed into the 2 s of the check (same kinds, so same shapes)
VERIFY_FAULTS = [
    {"kind": "ramp_hold", "target": "sensor", "channel": 0, "onset": 0.3, "magnitude": 3.0,
     "duration": 0.4},
    {"kind": "step", "target": "actuator", "channel": 0, "onset": 0.8, "magnitude": 1.0},
    {"kind": "step", "target": "actuator", "channel": 1, "onset": 1.0, "magnitude": 2.0},
    {"kind": "step", "target": "actuator", "channel": 2, "onset": 1.2, "magnitude": 0.01},
]

#: numeric data of one closed loop: the NumPy loop reads a :data:`Loop` named tuple (arrays
#: and floats), the numba loop the same fields as a record (:func:`param_record`)
LOOP_FIELDS = (
    "C_out", "C_out_inv", "S", "Ds", "Ds1_pinv", "C4_inv", "T3", "L0", "Aq1", "Aq2", "Aq3",
    "Aq4", "L1", "P02", "K0", "K1", "MV", "NV", "Jm", "Bm", "tr_offset", "tr_slope", "tr_amp",
    "tr_freq", "tr_phase", "f_kind", "f_act", "f_sens", "f_onset", "f_magnitude", "f_duration",
    "sigma", "dc0", "q_w", "dc_nom", "tau_max", "x0",
    # scalars
    "m11", "m22", "m23", "rho1", "delta1", "rho2", "delta2", "tau_f",
)
SCALARS = ("m11", "m22", "m23", "rho1", "delta1", "rho2", "delta2", "tau_f")
Loop = namedtuple("Loop", LOOP_FIELDS)


def _tp():
    """``benchmarks/throughput.py`` as a module (its helpers: RSS, environment, digest)."""
    if HERE not in sys.path:
        sys.path.insert(0, HERE)
    return importlib.import_module("throughput")


def _maxrss_mib() -> float:
    """Peak resident set size of this process (MiB): ``VmHWM`` of /proc/self/status on Linux
    (``ru_maxrss`` survives ``exec``, so a child started by a big parent would report at
    least the parent's size), else ``ru_maxrss``."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return _tp()._maxrss_mib()


# ---------------------------------------------------------------------------------------------
# Parameters: everything from jaxftc.scenarios.build, as plain arrays
# ---------------------------------------------------------------------------------------------


def loop_arrays(built) -> dict:
    """The numbers of a built scenario as NumPy arrays (checks the structure this file
    restates: AUV, FTC1 with both SMOs, force-mapped current, additive step/ramp faults)."""
    from jaxftc.plants.auv import AUV

    p, cfg = built.params, built.spec.loop
    if (cfg.controller, cfg.observers, cfg.actuator_observer) != ("ftc1", True, "smo"):
        raise ValueError(f"only FTC1 with both SMOs is restated here, got {cfg}")
    if not isinstance(p.plant, AUV) or p.current.mapping != "force":
        raise ValueError("only the AUV plant with a force-mapped current is restated here")
    for f in ("MV", "NV", "Jm", "B", "m11", "m22", "m23"):
        if not np.array_equal(np.asarray(getattr(p.plant, f)), np.asarray(getattr(p.model, f))):
            raise ValueError("model and plant differ: not restated here")
    kinds = np.asarray(p.faults.kind)
    if not np.all(np.isin(kinds, (0, 1))):
        raise ValueError("only 'step' and 'ramp_hold' faults are restated here")
    d, g, tr, a = p.design, p.gains, p.traj, np.asarray
    out = {
        "C_out": a(d.C_out), "C_out_inv": a(p.C_out_inv), "S": a(d.S), "Ds": a(d.Ds),
        "Ds1_pinv": a(d.Ds1_pinv), "C4_inv": a(d.C4_inv), "T3": a(d.T3), "L0": a(d.L0),
        "Aq1": a(d.Aq1), "Aq2": a(d.Aq2), "Aq3": a(d.Aq3), "Aq4": a(d.Aq4), "L1": a(d.L1),
        "P02": a(d.P02), "K0": a(g.K0), "K1": a(g.K1),
        "MV": a(p.plant.MV), "NV": a(p.plant.NV), "Jm": a(p.plant.Jm), "Bm": a(p.plant.B),
        "tr_offset": a(tr.offset), "tr_slope": a(tr.slope), "tr_amp": a(tr.amp),
        "tr_freq": a(tr.freq), "tr_phase": a(tr.phase),
        "f_kind": kinds.astype(np.int64), "f_act": a(p.faults.act_dir),
        "f_sens": a(p.faults.sens_dir), "f_onset": a(p.faults.onset),
        "f_magnitude": a(p.faults.magnitude), "f_duration": a(p.faults.duration),
        "sigma": a(p.noise.sigma), "dc0": a(p.current.dc0), "q_w": a(p.current.q_w),
        "dc_nom": a(p.current.dc_nom), "tau_max": a(p.tau_max), "x0": a(p.x0),
        "m11": a(p.plant.m11), "m22": a(p.plant.m22), "m23": a(p.plant.m23),
        "rho1": a(g.rho1), "delta1": a(g.delta1), "rho2": a(g.rho2), "delta2": a(g.delta2),
        "tau_f": a(g.tau_f),
    }
    for k in SCALARS:  # 0-d, whatever shape jaxftc keeps its scalars in
        if out[k].size != 1:
            raise ValueError(f"{k} must be a scalar, got shape {out[k].shape}")
        out[k] = out[k].reshape(())
    out = {k: np.array(v, dtype=np.int64 if k == "f_kind" else np.float64, order="C")
           for k, v in out.items()}  # (np.ascontiguousarray would make 0-d arrays 1-d)
    if out["MV"].shape != (3, 3) or out["C_out"].shape != (6, 6):
        raise ValueError("the AUV has m = 3, n = 6")
    return out


def make_loop(arrays: dict) -> Loop:
    """:data:`Loop` named tuple (scalars as floats) from :func:`loop_arrays`' dict."""
    return Loop(**{k: (float(arrays[k]) if k in SCALARS
                       else np.array(arrays[k], order="C")) for k in LOOP_FIELDS})


def make_windows(built, t_final: float) -> np.ndarray:
    """(W, 2) windows [t0, t1): the whole horizon, then those of ``metrics.reductions_for``."""
    from jaxftc import metrics

    m = built.m
    p = len(built.channels) - m
    red = metrics.reductions_for(built.fault_specs, m, p, t_final)
    return np.vstack([[[0.0, t_final + 1.0]], np.asarray(red.windows)]).astype(np.float64)


def _sizes(L: Loop) -> tuple[int, int, int, int]:
    n = L.C_out.shape[0]
    m = L.MV.shape[0]
    p = L.Ds.shape[1]
    return n, m, p, n + (n - m) + m + (n - m) + m + m + p


# ---------------------------------------------------------------------------------------------
# numba: one realisation per prange iteration, scalar / small-array code
# State X = [x (n), z (n-m), q1h (m), q2h (n-m), h2h (m), rfa (m), rfs (p)]  (tests/oracle.py)
# ---------------------------------------------------------------------------------------------

# Parameters and scratch buffers are NumPy *records* (structured dtypes with sub-array
# fields): numba reads their fields as arrays without reference counting, so the realisations
# running on different threads never touch a shared reference count (a named tuple of arrays
# made every field access an atomic incref/decref on memory shared by all threads: ~3x slower
# and no gain from the second thread). Parameters: one read-only record; scratch: one record
# per thread (``numba.get_thread_id()``).

_NB = {"fastmath": False, "error_model": "numpy", "cache": False}


def param_record(L: Loop) -> np.ndarray:
    """The loop's numbers as a 1-element structured array (fields = :data:`LOOP_FIELDS`)."""
    d = L._asdict()
    dt = np.dtype([(k, np.int64 if k == "f_kind" else np.float64, np.shape(d[k]))
                   for k in LOOP_FIELDS])
    P = np.zeros(1, dtype=dt)
    for k in LOOP_FIELDS:
        P[0][k] = d[k]
    return P


def work_dtype(L: Loop) -> np.dtype:
    """Scratch record of one thread: RK4 stages, noise/current and the RHS temporaries."""
    n, m, p, nX = _sizes(L)
    nm = n - m
    sizes = {"X": nX, "Xs": nX, "k1": nX, "k2": nX, "k3": nX, "k4": nX, "nu": n, "dc": m,
             "sdc": m, "fa": m, "ysf": n, "y": n, "w": n, "e1": nm, "Pe": nm, "nu1": nm,
             "fs_hat": p, "rr": n, "x_hat": n, "h1h": m, "h2m": m, "xx2": m, "e2": m,
             "nu2": m, "fa_hat": m, "t1": n, "t2": n, "t3": n, "bias": m, "acc": m, "tau": m,
             "xd": m, "xdd": m, "xddd": m, "fbar": m}
    fields = [(k, np.float64, (v,)) for k, v in sizes.items()]
    fields += [(k, np.float64, (m, m)) for k in ("Mg", "Mgi", "Mc", "Mci")]
    return np.dtype(fields)


@njit(**_NB)
def _nb_mv(A, x, out):
    """out[:k] = A x for A (k, l)."""
    for i in range(A.shape[0]):
        s = 0.0
        for j in range(A.shape[1]):
            s += A[i, j] * x[j]
        out[i] = s


@njit(**_NB)
def _nb_inv3(A, out):
    """Closed-form 3x3 inverse (cofactors / determinant), as jaxftc.linalg.inv."""
    a, b, c = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 0], A[1, 1], A[1, 2]
    g, h, i = A[2, 0], A[2, 1], A[2, 2]
    c00, c01, c02 = e * i - f * h, c * h - b * i, b * f - c * e
    c10, c11, c12 = f * g - d * i, a * i - c * g, c * d - a * f
    c20, c21, c22 = d * h - e * g, b * g - a * h, a * e - b * d
    det = a * c00 + b * c10 + c * c20
    out[0, 0], out[0, 1], out[0, 2] = c00 / det, c01 / det, c02 / det
    out[1, 0], out[1, 1], out[1, 2] = c10 / det, c11 / det, c12 / det
    out[2, 0], out[2, 1], out[2, 2] = c20 / det, c21 / det, c22 / det


@njit(**_NB)
def _nb_mass_bias(L, q, qd, M, bias):
    """AUV [1.13-1.17]: M(q) = R MV R' + Jm and bias C(q, qd) qd + D(q) qd (G = 0), with
    V = R' qd: C qd = R (CV(V) V - MV S(r) V), D qd = R NV V + B qd."""
    c = math.cos(q[2])
    s = math.sin(q[2])
    A = L.MV
    # RA = R MV, then M = RA R'; R = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    r00, r01, r02 = c * A[0, 0] - s * A[1, 0], c * A[0, 1] - s * A[1, 1], c * A[0, 2] - s * A[
        1, 2]
    r10, r11, r12 = s * A[0, 0] + c * A[1, 0], s * A[0, 1] + c * A[1, 1], s * A[0, 2] + c * A[
        1, 2]
    r20, r21, r22 = A[2, 0], A[2, 1], A[2, 2]
    J = L.Jm
    M[0, 0] = c * r00 - s * r01 + J[0, 0]
    M[0, 1] = s * r00 + c * r01 + J[0, 1]
    M[0, 2] = r02 + J[0, 2]
    M[1, 0] = c * r10 - s * r11 + J[1, 0]
    M[1, 1] = s * r10 + c * r11 + J[1, 1]
    M[1, 2] = r12 + J[1, 2]
    M[2, 0] = c * r20 - s * r21 + J[2, 0]
    M[2, 1] = s * r20 + c * r21 + J[2, 1]
    M[2, 2] = r22 + J[2, 2]
    u = c * qd[0] + s * qd[1]
    v = -s * qd[0] + c * qd[1]
    r = qd[2]
    a = L.m22 * v + L.m23 * r
    b = L.m11 * u
    cv0, cv1, cv2 = -a * r, b * r, a * u - b * v  # CV(V) V [3.51]
    sv0, sv1 = -r * v, r * u  # S(r) V
    N = L.NV
    b0 = cv0 - (A[0, 0] * sv0 + A[0, 1] * sv1) + (N[0, 0] * u + N[0, 1] * v + N[0, 2] * r)
    b1 = cv1 - (A[1, 0] * sv0 + A[1, 1] * sv1) + (N[1, 0] * u + N[1, 1] * v + N[1, 2] * r)
    b2 = cv2 - (A[2, 0] * sv0 + A[2, 1] * sv1) + (N[2, 0] * u + N[2, 1] * v + N[2, 2] * r)
    B = L.Bm
    bias[0] = c * b0 - s * b1 + (B[0, 0] * qd[0] + B[0, 1] * qd[1] + B[0, 2] * qd[2])
    bias[1] = s * b0 + c * b1 + (B[1, 0] * qd[0] + B[1, 1] * qd[1] + B[1, 2] * qd[2])
    bias[2] = b2 + (B[2, 0] * qd[0] + B[2, 1] * qd[1] + B[2, 2] * qd[2])


@njit(**_NB)
def _nb_sensor_faults(L, t, ysf):
    """ysf (n) = sum over faults of level(t) * direction [3.59]; returns nothing."""
    for i in range(ysf.shape[0]):
        ysf[i] = 0.0
    for k in range(L.f_onset.shape[0]):
        on = L.f_onset[k]
        if t >= on:
            lev = L.f_magnitude[k]
            if L.f_kind[k] == 1 and L.f_duration[k] > 0.0:
                lev = lev * min(max((t - on) / L.f_duration[k], 0.0), 1.0)
            for i in range(ysf.shape[0]):
                ysf[i] += lev * L.f_sens[k, i]


@njit(**_NB)
def _nb_rhs(L, W, X, t, dX):
    """Closed-loop right-hand side dX at (X, t) with the noise W.nu and current W.dc held;
    the other fields of the scratch record ``W`` are temporaries."""
    n = L.C_out.shape[0]
    m = 3
    nm = n - m
    p = L.Ds.shape[1]
    oz = n
    oq1 = oz + nm
    oq2 = oq1 + m
    oh = oq2 + nm
    ora = oh + m
    ors = ora + m
    z = X[oz:oq1]
    q1h = X[oq1:oq2]
    q2h = X[oq2:oh]
    h2h = X[oh:ora]
    t1, t2, t3, y, w = W.t1, W.t2, W.t3, W.y, W.w

    # faults [3.59-3.62]: fa (m) added to tau; sensor faults along their directions (n)
    fa = W.fa
    for i in range(m):
        fa[i] = 0.0
    for k in range(L.f_onset.shape[0]):
        on = L.f_onset[k]
        if t >= on:
            lev = L.f_magnitude[k]
            if L.f_kind[k] == 1 and L.f_duration[k] > 0.0:
                lev = lev * min(max((t - on) / L.f_duration[k], 0.0), 1.0)
            for i in range(m):
                fa[i] += lev * L.f_act[k, i]
    _nb_sensor_faults(L, t, W.ysf)
    # measurement y = C_out x + Ds fs + nu [1.26], w = S y [2.7-2.9], w2 = w[n-m:]
    _nb_mv(L.C_out, X, t1)
    for i in range(n):
        y[i] = t1[i] + W.ysf[i] + W.nu[i]
    _nb_mv(L.S, y, w)
    w2 = w[nm:n]
    # sensor SMO [3.3, 3.6] and fs_hat = pinv(Ds1) nu1 [3.18]
    e1, Pe, nu1 = W.e1, W.Pe, W.nu1
    for i in range(nm):
        e1[i] = z[i] - q2h[i]
    _nb_mv(L.P02, e1, Pe)
    ss = 0.0
    for i in range(nm):
        ss += Pe[i] * Pe[i]
    nrm = math.sqrt(ss) if ss > 0.0 else 0.0
    for i in range(nm):
        nu1[i] = L.rho1 * Pe[i] / (nrm + L.delta1)
    _nb_mv(L.Aq1, q1h, t1)
    _nb_mv(L.Aq2, z, t2)
    _nb_mv(L.C4_inv, w2, t3)
    for i in range(m):
        dX[oq1 + i] = t1[i] + t2[i] + t3[i]
    _nb_mv(L.Aq3, q1h, t1)
    _nb_mv(L.Aq4, q2h, t2)
    _nb_mv(L.L1, e1, t3)
    for i in range(nm):
        dX[oq2 + i] = t1[i] + t2[i] + t3[i] + nu1[i]
    fs_hat = W.fs_hat
    _nb_mv(L.Ds1_pinv, nu1, fs_hat)
    # corrected state x_hat = C_out^-1 (y - Ds fs_hat) [3.26]
    _nb_mv(L.Ds, fs_hat, t1)
    for i in range(n):
        W.rr[i] = y[i] - t1[i]
    x_hat = W.x_hat
    _nb_mv(L.C_out_inv, W.rr, x_hat)
    # actuator SMO [3.4-3.5, 3.7]: h1h = q1h - L0 q2h, h2m = C4^-1 w2, xx = [h1h; h2m - T3 h1h]
    h1h, h2m, xx2, e2, nu2 = W.h1h, W.h2m, W.xx2, W.e2, W.nu2
    _nb_mv(L.L0, q2h, t1)
    for i in range(m):
        h1h[i] = q1h[i] - t1[i]
    _nb_mv(L.C4_inv, w2, h2m)
    _nb_mv(L.T3, h1h, t1)
    for i in range(m):
        xx2[i] = h2m[i] - t1[i]
    Mg, Mgi = W.Mg, W.Mgi
    _nb_mass_bias(L, h1h, xx2, Mg, W.bias)
    _nb_inv3(Mg, Mgi)
    ss = 0.0
    for i in range(m):
        e2[i] = h2m[i] - h2h[i]
        ss += e2[i] * e2[i]
    nrm = math.sqrt(ss) if ss > 0.0 else 0.0
    for i in range(m):
        nu2[i] = L.rho2 * e2[i] / (nrm + L.delta2)
    # fa_hat = M (nu2 - M^-1 dc_nom) [3.19]
    fa_hat = W.fa_hat
    _nb_mv(Mgi, L.dc_nom, t1)
    for i in range(m):
        t2[i] = nu2[i] - t1[i]
    _nb_mv(Mg, t2, fa_hat)
    # fbar = T3 h2m - T3 (T3 h1h) + f(xx), f = -M^-1 bias [2.14]
    fbar = W.fbar
    _nb_mv(L.T3, h2m, t1)
    _nb_mv(L.T3, h1h, t2)
    _nb_mv(L.T3, t2, t3)
    _nb_mv(Mgi, W.bias, t2)
    for i in range(m):
        fbar[i] = t1[i] - t3[i] + (-t2[i])
    # FTC1 [3.27]: tau = M(x1h) a + bias(x1h, x2h) - fa_hat, a = xd'' - K0 e - K1 e'
    xd, xdd, xddd, acc, tau = W.xd, W.xdd, W.xddd, W.acc, W.tau
    for i in range(m):
        arg = L.tr_freq[i] * t + L.tr_phase[i]
        co = math.cos(arg)
        si = math.sin(arg)
        xd[i] = L.tr_offset[i] + L.tr_slope[i] * t + L.tr_amp[i] * co
        xdd[i] = L.tr_slope[i] - L.tr_amp[i] * L.tr_freq[i] * si
        xddd[i] = -L.tr_amp[i] * L.tr_freq[i] ** 2 * co
    for i in range(m):
        t1[i] = x_hat[i] - xd[i]
        t2[i] = x_hat[m + i] - xdd[i]
    _nb_mv(L.K0, t1, t3)
    _nb_mv(L.K1, t2, W.rr)
    for i in range(m):
        acc[i] = xddd[i] - t3[i] - W.rr[i]
    Mc, Mci = W.Mc, W.Mci
    _nb_mass_bias(L, x_hat[:m], x_hat[m:n], Mc, t1)
    _nb_mv(Mc, acc, t2)
    for i in range(m):
        v = t2[i] + t1[i] - fa_hat[i]
        tau[i] = min(max(v, -L.tau_max[i]), L.tau_max[i])
    # plant [1.22, 1.25]: q'' = M(q)^-1 (tau + fa + dc - C q' - D q')
    _nb_mass_bias(L, X[:m], X[m:n], Mc, W.bias)
    _nb_inv3(Mc, Mci)
    for i in range(m):
        t1[i] = (tau[i] + fa[i]) + W.dc[i] - W.bias[i]
    _nb_mv(Mci, t1, t2)
    for i in range(m):
        dX[i] = X[m + i]
        dX[m + i] = t2[i]
    for i in range(nm):
        dX[oz + i] = w[i]  # z' = w1 [2.15]
    # h2h' = fbar + M^-1 tau + nu2 [3.4]
    _nb_mv(Mgi, tau, t1)
    for i in range(m):
        dX[oh + i] = fbar[i] + t1[i] + nu2[i]
    # residual filters r' = (u - r) / tau_f (reference §6)
    for i in range(m):
        dX[ora + i] = (fa_hat[i] - X[ora + i]) / L.tau_f
    for i in range(p):
        dX[ors + i] = (fs_hat[i] - X[ors + i]) / L.tau_f


@njit(**_NB)
def _nb_initial(L, W, X):
    """reference §5: z = 0, q1h = (C_out^-1 y0)[:m], q2h = 0, h2h = C4^-1 (S y0)[n-m:], filters 0;
    y0 = C_out x0 + sensor faults at t = 0 + W.nu."""
    n = L.C_out.shape[0]
    m = 3
    nm = n - m
    y, t1 = W.y, W.t1
    _nb_sensor_faults(L, 0.0, W.ysf)
    _nb_mv(L.C_out, L.x0, t1)
    for i in range(n):
        y[i] = t1[i] + W.ysf[i] + W.nu[i]
    for i in range(X.shape[0]):
        X[i] = 0.0
    for i in range(n):
        X[i] = L.x0[i]
    _nb_mv(L.C_out_inv, y, t1)
    for i in range(m):
        X[n + nm + i] = t1[i]
    _nb_mv(L.S, y, W.w)
    _nb_mv(L.C4_inv, W.w[nm:n], t1)
    for i in range(m):
        X[n + nm + m + nm + i] = t1[i]


@njit(**_NB)
def _nb_one(L, W, windows, n_steps, dt, hold, stochastic, seed, b, Xf, mx, sm, sa, sq, cnt,
            rec):
    """Realisation ``b``: its own time loop (RK4), noise and current draws, reductions."""
    n = L.C_out.shape[0]
    m = 3
    p = L.Ds.shape[1]
    X, Xs, k1, k2, k3, k4 = W.X, W.Xs, W.k1, W.k2, W.k3, W.k4
    nX = X.shape[0]
    ora = nX - m - p
    nw = windows.shape[0]
    R = m + p
    nu, dc, sdc = W.nu, W.dc, W.sdc
    for i in range(m):
        dc[i] = L.dc0[i]
        sdc[i] = math.sqrt(L.q_w[i] * dt)
    for i in range(n):
        nu[i] = 0.0
    if stochastic:
        np.random.seed(seed)  # numba: this thread's generator
        for i in range(n):
            nu[i] = L.sigma[i] * np.random.standard_normal()
    _nb_initial(L, W, X)
    n_rec = rec.shape[1]
    h = 0.5 * dt
    h6 = dt / 6.0
    for k in range(n_steps):
        t = k * dt
        if stochastic and k > 0 and k % hold == 0:  # zero-order-held noise, one sample per Ts
            for i in range(n):
                nu[i] = L.sigma[i] * np.random.standard_normal()
        # running reductions of [rfa, rfs] at (X_k, t_k)
        for j in range(nw):
            if t >= windows[j, 0] and t < windows[j, 1]:
                cnt[b, j] += 1.0
                for r in range(R):
                    s = X[ora + r]
                    a = abs(s)
                    if a > mx[b, j, r]:
                        mx[b, j, r] = a
                    sm[b, j, r] += s
                    sa[b, j, r] += a
                    sq[b, j, r] += s * s
        if k < n_rec:
            for i in range(nX):
                rec[b, k, i] = X[i]
        _nb_rhs(L, W, X, t, k1)
        for i in range(nX):
            Xs[i] = X[i] + h * k1[i]
        _nb_rhs(L, W, Xs, t + h, k2)
        for i in range(nX):
            Xs[i] = X[i] + h * k2[i]
        _nb_rhs(L, W, Xs, t + h, k3)
        for i in range(nX):
            Xs[i] = X[i] + dt * k3[i]
        _nb_rhs(L, W, Xs, t + dt, k4)
        for i in range(nX):
            X[i] = X[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if stochastic:  # current random walk, increments N(0, q_w dt) after the step
            for i in range(m):
                dc[i] = dc[i] + sdc[i] * np.random.standard_normal()
    for i in range(nX):
        Xf[b, i] = X[i]


@njit(parallel=True, **_NB)
def nb_batch(P, work, windows, n_steps, dt, hold, stochastic, seeds, Xf, mx, sm, sa, sq, cnt,
             rec):
    """``prange`` over realisations; ``P``: 1-element parameter record array; ``work``: one
    scratch record per thread; outputs written in place (see :func:`run_numba`)."""
    for b in prange(seeds.shape[0]):
        _nb_one(P[0], work[numba.get_thread_id()], windows, n_steps, dt, hold, stochastic,
                seeds[b], b, Xf, mx, sm, sa, sq, cnt, rec)


def _outputs(L: Loop, windows: np.ndarray, batch: int, n_rec: int):
    n, m, p, nX = _sizes(L)
    W, R = windows.shape[0], m + p
    return (np.zeros((batch, nX)), np.zeros((batch, W, R)), np.zeros((batch, W, R)),
            np.zeros((batch, W, R)), np.zeros((batch, W, R)), np.zeros((batch, W)),
            np.zeros((batch, n_rec, nX)))


def run_numba(L: Loop, windows, batch: int, n_steps: int, dt: float, hold: int,
              stochastic: bool, seed: int = 0, n_rec: int = 0) -> dict:
    """numba batch; returns {"X": (B, nX) final state, "max_abs", "sum", "sumabs", "sumsq"
    (B, W, R), "count" (B, W), "rec" (B, n_rec, nX) states X_k (k < n_rec)}. Realisation
    ``b`` seeds numba's generator with ``seed * 1000003 + b``."""
    Xf, mx, sm, sa, sq, cnt, rec = _outputs(L, windows, batch, n_rec)
    seeds = seed * 1_000_003 + np.arange(batch, dtype=np.int64)
    work = np.zeros(numba.config.NUMBA_NUM_THREADS, dtype=work_dtype(L))
    nb_batch(param_record(L), work, np.ascontiguousarray(windows), int(n_steps), float(dt),
             int(hold), bool(stochastic), seeds, Xf, mx, sm, sa, sq, cnt, rec)
    return {"X": Xf, "max_abs": mx, "sum": sm, "sumabs": sa, "sumsq": sq, "count": cnt,
            "rec": rec}


# ---------------------------------------------------------------------------------------------
# NumPy: vectorised over the batch (B, ...), Python loop over steps
# ---------------------------------------------------------------------------------------------


def _np_mass_bias(L: Loop, q, qd):
    """Batched :func:`_nb_mass_bias`: M (B, 3, 3), bias (B, 3)."""
    c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
    A = L.MV
    RA = np.empty((q.shape[0], 3, 3))
    RA[:, 0, :] = c[:, None] * A[0] - s[:, None] * A[1]
    RA[:, 1, :] = s[:, None] * A[0] + c[:, None] * A[1]
    RA[:, 2, :] = A[2]
    M = np.empty_like(RA)
    M[:, :, 0] = c[:, None] * RA[:, :, 0] - s[:, None] * RA[:, :, 1]
    M[:, :, 1] = s[:, None] * RA[:, :, 0] + c[:, None] * RA[:, :, 1]
    M[:, :, 2] = RA[:, :, 2]
    M += L.Jm
    u = c * qd[:, 0] + s * qd[:, 1]
    v = -s * qd[:, 0] + c * qd[:, 1]
    r = qd[:, 2]
    a = L.m22 * v + L.m23 * r
    b = L.m11 * u
    cv = np.stack([-a * r, b * r, a * u - b * v], axis=1)
    sv0, sv1 = -r * v, r * u
    V = np.stack([u, v, r], axis=1)
    body = cv - (A[:, 0] * sv0[:, None] + A[:, 1] * sv1[:, None]) + V @ L.NV.T
    bias = np.empty_like(body)
    bias[:, 0] = c * body[:, 0] - s * body[:, 1]
    bias[:, 1] = s * body[:, 0] + c * body[:, 1]
    bias[:, 2] = body[:, 2]
    return M, bias + qd @ L.Bm.T


def _np_inv3(A):
    """Batched closed-form 3x3 inverse (B, 3, 3)."""
    a, b, c = A[:, 0, 0], A[:, 0, 1], A[:, 0, 2]
    d, e, f = A[:, 1, 0], A[:, 1, 1], A[:, 1, 2]
    g, h, i = A[:, 2, 0], A[:, 2, 1], A[:, 2, 2]
    co = np.stack([e * i - f * h, c * h - b * i, b * f - c * e,
                   f * g - d * i, a * i - c * g, c * d - a * f,
                   d * h - e * g, b * g - a * h, a * e - b * d], axis=1).reshape(-1, 3, 3)
    det = a * co[:, 0, 0] + b * co[:, 1, 0] + c * co[:, 2, 0]
    return co / det[:, None, None]


def _np_bmv(M, v):
    """Batched (B, k, l) @ (B, l) -> (B, k)."""
    out = M[:, :, 0] * v[:, 0, None]
    for j in range(1, M.shape[2]):
        out = out + M[:, :, j] * v[:, j, None]
    return out


def _np_faults(L: Loop, t: float):
    """(fa (m,), sensor-fault offset (n,)) at time t (shared by the whole batch)."""
    on = t >= L.f_onset
    lev = np.where(on, L.f_magnitude, 0.0)
    ramp = (L.f_kind == 1) & (L.f_duration > 0)
    safe = np.where(L.f_duration > 0, L.f_duration, 1.0)
    lev = np.where(ramp & on, lev * np.clip((t - L.f_onset) / safe, 0.0, 1.0), lev)
    return lev @ L.f_act, lev @ L.f_sens


def _np_rhs(L: Loop, X, t: float, nu, dc):
    """Batched closed-loop right-hand side (B, nX); see :func:`_nb_rhs`."""
    n, m, p, _ = _sizes(L)
    nm = n - m
    x, z = X[:, :n], X[:, n:n + nm]
    q1h, q2h = X[:, n + nm:n + nm + m], X[:, n + nm + m:n + 2 * nm + m]
    o = n + 2 * nm + m
    h2h, rfa, rfs = X[:, o:o + m], X[:, o + m:o + 2 * m], X[:, o + 2 * m:o + 2 * m + p]
    fa, ysf = _np_faults(L, t)
    y = x @ L.C_out.T + ysf + nu
    w = y @ L.S.T
    w1, w2 = w[:, :nm], w[:, nm:]
    e1 = z - q2h
    Pe = e1 @ L.P02.T
    nrm = np.sqrt(np.sum(Pe * Pe, axis=1, keepdims=True))
    nu1 = L.rho1 * Pe / (nrm + L.delta1)
    dq1h = q1h @ L.Aq1.T + z @ L.Aq2.T + w2 @ L.C4_inv.T
    dq2h = q1h @ L.Aq3.T + q2h @ L.Aq4.T + e1 @ L.L1.T + nu1
    fs_hat = nu1 @ L.Ds1_pinv.T
    x_hat = (y - fs_hat @ L.Ds.T) @ L.C_out_inv.T
    h1h = q1h - q2h @ L.L0.T
    h2m = w2 @ L.C4_inv.T
    xx2 = h2m - h1h @ L.T3.T
    Mg, bg = _np_mass_bias(L, h1h, xx2)
    Mgi = _np_inv3(Mg)
    e2 = h2m - h2h
    nu2 = L.rho2 * e2 / (np.sqrt(np.sum(e2 * e2, axis=1, keepdims=True)) + L.delta2)
    fa_hat = _np_bmv(Mg, nu2 - _np_bmv(Mgi, np.broadcast_to(L.dc_nom, nu2.shape)))
    fbar = h2m @ L.T3.T - (h1h @ L.T3.T) @ L.T3.T + (-_np_bmv(Mgi, bg))
    arg = L.tr_freq * t + L.tr_phase
    co, si = np.cos(arg), np.sin(arg)
    xd = L.tr_offset + L.tr_slope * t + L.tr_amp * co
    xdd = L.tr_slope - L.tr_amp * L.tr_freq * si
    xddd = -L.tr_amp * L.tr_freq ** 2 * co
    x1h, x2h = x_hat[:, :m], x_hat[:, m:]
    acc = xddd - (x1h - xd) @ L.K0.T - (x2h - xdd) @ L.K1.T
    Mc, bc = _np_mass_bias(L, x1h, x2h)
    tau = np.clip(_np_bmv(Mc, acc) + bc - fa_hat, -L.tau_max, L.tau_max)
    Mq, bq = _np_mass_bias(L, x[:, :m], x[:, m:])
    qdd = _np_bmv(_np_inv3(Mq), (tau + fa) + dc - bq)
    dh2h = fbar + _np_bmv(Mgi, tau) + nu2
    return np.concatenate([x[:, m:], qdd, w1, dq1h, dq2h, dh2h, (fa_hat - rfa) / L.tau_f,
                           (fs_hat - rfs) / L.tau_f], axis=1)


def run_numpy(L: Loop, windows, batch: int, n_steps: int, dt: float, hold: int,
              stochastic: bool, seed: int = 0, n_rec: int = 0) -> dict:
    """NumPy batch; same outputs as :func:`run_numba` (its own random numbers)."""
    n, m, p, nX = _sizes(L)
    nm = n - m
    rng = np.random.default_rng(seed)
    _, mx, sm, sa, sq, cnt, rec = _outputs(L, windows, batch, n_rec)
    nu = (L.sigma * rng.standard_normal((batch, n)) if stochastic else np.zeros((batch, n)))
    # initial state (reference §5)
    _, ysf0 = _np_faults(L, 0.0)
    y0 = L.x0 @ L.C_out.T + ysf0 + nu
    X = np.zeros((batch, nX))
    X[:, :n] = L.x0
    X[:, n + nm:n + nm + m] = (y0 @ L.C_out_inv.T)[:, :m]
    X[:, n + 2 * nm + m:n + 2 * nm + 2 * m] = (y0 @ L.S.T)[:, nm:] @ L.C4_inv.T
    dc = np.broadcast_to(L.dc0, (batch, m)).copy()
    sdc = np.sqrt(L.q_w * dt)
    ora = nX - m - p
    h = 0.5 * dt
    for k in range(n_steps):
        t = k * dt
        if stochastic and k > 0 and k % hold == 0:
            nu = L.sigma * rng.standard_normal((batch, n))
        s = X[:, ora:]
        a = np.abs(s)
        for j in range(windows.shape[0]):
            if windows[j, 0] <= t < windows[j, 1]:
                np.maximum(mx[:, j], a, out=mx[:, j])
                sm[:, j] += s
                sa[:, j] += a
                sq[:, j] += s * s
                cnt[:, j] += 1.0
        if k < n_rec:
            rec[:, k] = X
        k1 = _np_rhs(L, X, t, nu, dc)
        k2 = _np_rhs(L, X + h * k1, t + h, nu, dc)
        k3 = _np_rhs(L, X + h * k2, t + h, nu, dc)
        k4 = _np_rhs(L, X + dt * k3, t + dt, nu, dc)
        X = X + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if stochastic:
            dc = dc + sdc * rng.standard_normal((batch, m))
    return {"X": X, "max_abs": mx, "sum": sm, "sumabs": sa, "sumsq": sq, "count": cnt,
            "rec": rec}


# ---------------------------------------------------------------------------------------------
# Noise-free check against jaxftc
# ---------------------------------------------------------------------------------------------


def _rel(a, e) -> float:
    """max |a - e| / max(1, max |e|) (``e`` broadcast against ``a``)."""
    a, e = np.asarray(a, dtype=float), np.asarray(e, dtype=float)
    return float(np.abs(a - e).max() / max(1.0, float(np.abs(e).max())))


def verify(t_final: float = VERIFY_T, tol: float = VERIFY_TOL, batch: int = VERIFY_BATCH,
           impls=("numpy", "numba")) -> list[dict]:
    """Run the NumPy and numba loops noise-free against ``jaxftc.simulate`` for ``t_final``
    seconds (three deterministic cases, ``batch`` identical realisations) and return the
    differences: the states x, rfa, rfs at every step, the final state (every block) and the
    reductions, each as max |difference| / max(1, max |jaxftc|); ``ok`` is False when one
    reaches ``tol``."""
    import jax
    import jax.numpy as jnp

    from jaxftc import scenarios
    from jaxftc.simulate import Reductions, simulate_jit

    base = scenarios.load("thesis-ch3")
    moved = scenarios.merge(base, {})
    moved["faults"] = [dict(f) for f in VERIFY_FAULTS]
    quiet = scenarios.load(SCENARIO, sets=("noise.psd=0.0", "current.q_w=[0.0, 0.0, 0.0]"))
    quiet["faults"] = [dict(f) for f in VERIFY_FAULTS]
    cases = [
        ("thesis-ch3 (its faults start at 40 s)", base),
        ("thesis-ch3, faults moved to 0.3-1.2 s", moved),
        (f"{SCENARIO}, psd = 0, q_w = 0 (dc0 = dc_nom = [1, 1, 0]), faults moved", quiet),
    ]
    out = []
    for label, sc in cases:
        b = scenarios.build(sc, record=("x", "rfa", "rfs"), reduce=REDUCED, decimate=1,
                            t_final=t_final)
        L = make_loop(loop_arrays(b))
        windows = make_windows(b, t_final)
        red = Reductions(jnp.asarray(windows), jnp.zeros((0,)), jnp.zeros((0,)))
        r = simulate_jit(b.params, jax.random.key(0), b.spec, red)
        F = r.final
        blocks = {"x": F.x, "z": F.z, "q1h": F.q1h, "q2h": F.q2h, "h2h": F.h2h, "rfa": F.rfa,
                  "rfs": F.rfs}
        N = b.spec.n_steps
        n, m, p, nX = _sizes(L)
        sizes = {"x": n, "z": n - m, "q1h": m, "q2h": n - m, "h2h": m, "rfa": m, "rfs": p}
        offs = np.cumsum([0] + list(sizes.values()))
        sl = {k: slice(int(offs[i]), int(offs[i + 1])) for i, k in enumerate(sizes)}
        for impl in impls:
            run = run_numba if impl == "numba" else run_numpy
            res = run(L, windows, batch, N, b.spec.dt, b.spec.hold_steps,
                      b.spec.loop.stochastic, n_rec=N)
            # each signal / block / reduction against its own scale max(1, max |jaxftc|)
            traj = {k: _rel(res["rec"][:, :, sl[k]], np.asarray(r.traj[k])[None])
                    for k in ("x", "rfa", "rfs")}
            fin = {k: _rel(res["X"][:, sl[k]], np.asarray(v)[None]) for k, v in blocks.items()}
            reds = {k: _rel(res[k], np.asarray(getattr(r, k))[None])
                    for k in ("max_abs", "sum", "sumabs", "sumsq", "count")}
            row = {"case": label, "impl": impl, "batch": batch, "t_final_s": t_final,
                   "traj_max_rel_diff": max(traj.values()),
                   "final_state_max_rel_diff": max(fin.values()),
                   "reductions_max_rel_diff": max(reds.values()),
                   "traj_rel_diff": traj, "final_state_rel_diff": fin, "reductions_rel_diff": reds}
            row["ok"] = bool(max(row["traj_max_rel_diff"], row["final_state_max_rel_diff"],
                                 row["reductions_max_rel_diff"]) < tol)
            out.append(row)
            worst = max(reds, key=reds.get)
            print(f"  {impl:6s} {label}: trajectory {row['traj_max_rel_diff']:.2e}, final "
                  f"state {row['final_state_max_rel_diff']:.2e}, reductions "
                  f"{row['reductions_max_rel_diff']:.2e} ({worst})"
                  f"{'' if row['ok'] else '  FAIL'}", file=sys.stderr, flush=True)
    return out


# ---------------------------------------------------------------------------------------------
# One benchmark row (run in a fresh subprocess)
# ---------------------------------------------------------------------------------------------


def _stats(max_abs: np.ndarray, ok: np.ndarray) -> dict:
    """Mean (and its standard error) over realisations of max |[rfa, rfs]| on the whole
    horizon (window 0): a sanity check that the three integrate the same stochastic loop."""
    v = np.asarray(max_abs)[:, 0, :][np.asarray(ok)]
    return {"mean_max_abs_full": v.mean(axis=0).tolist(),
            "sem_max_abs_full": (v.std(axis=0) / math.sqrt(max(v.shape[0], 1))).tolist()}


def _load_case(npz: str):
    """The benchmark case written by the parent: ``(loop arrays, loop, windows (W, 2), dt,
    n_steps, hold, stochastic, scenario name)``."""
    with np.load(npz) as f:
        data = {k: f[k] for k in f.files}
    windows = data.pop("windows")
    dt, n_steps, hold = float(data.pop("dt")), int(data.pop("n_steps")), int(data.pop("hold"))
    stochastic = bool(data.pop("stochastic"))
    scenario_name = str(data.pop("scenario"))
    return data, make_loop(data), windows, dt, n_steps, hold, stochastic, scenario_name


def measure(impl: str, npz: str, batch: int, repeat: int, seed: int) -> dict:
    """Time one implementation at one batch size (in this process)."""
    rss0 = _maxrss_mib()
    load0 = os.getloadavg()[0]
    data, L, windows, dt, n_steps, hold, stochastic, scenario_name = _load_case(npz)
    row = {"impl": impl, "batch": batch, "t_final_s": n_steps * dt, "n_steps": n_steps,
           "realisation_steps": batch * n_steps, "loadavg_1min_start": load0}
    runs, cpus = [], []
    if impl in ("numpy", "numba"):
        compile_s = 0.0
        if impl == "numba":
            nthreads = min(os.cpu_count() or 1, numba.config.NUMBA_NUM_THREADS)
            numba.set_num_threads(nthreads)
            t0 = time.perf_counter()
            run_numba(L, windows, 1, 2, dt, hold, stochastic, seed)  # JIT on a tiny input
            compile_s = time.perf_counter() - t0
            row.update({"numba_threads": numba.get_num_threads(),
                        "numba_threading_layer": numba.threading_layer()})
        run = run_numba if impl == "numba" else run_numpy
        rss1 = _maxrss_mib()
        for _ in range(max(repeat, 1)):
            c0, t0 = time.process_time(), time.perf_counter()
            res = run(L, windows, batch, n_steps, dt, hold, stochastic, seed)
            runs.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
        ok = np.all(np.isfinite(res["X"]), axis=1) & np.all(np.abs(res["X"]) < 1e8, axis=1)
        max_abs = res["max_abs"]
        row["compile_s"] = compile_s
        row["first_run_s"] = runs[0]
    else:
        import jax

        from jaxftc import scenarios
        from jaxftc.simulate import Reductions, realisation_keys, run_batch

        rss0 = _maxrss_mib()
        b = scenarios.build(scenarios.load(scenario_name), reduce=REDUCED, exceed=(),
                            decimate=0, t_final=n_steps * dt)
        mine = loop_arrays(b)
        for k, v in mine.items():  # the subprocess integrates the very same numbers
            if not np.array_equal(v, data[k]):
                raise RuntimeError(f"jaxftc's {k} differs from the NumPy/numba loops' {k}")
        if (b.spec.n_steps, b.spec.hold_steps, b.spec.dt) != (n_steps, hold, dt):
            raise RuntimeError("jaxftc's time grid differs")
        red = Reductions(jax.numpy.asarray(windows), jax.numpy.zeros((0,)),
                         jax.numpy.zeros((0,)))
        keys = realisation_keys(jax.random.key(seed), np.arange(batch))
        jax.block_until_ready((b.params, keys, red))
        rss1 = _maxrss_mib()
        res, tm = run_batch(b.params, keys, b.spec, red, chunks=1)
        row["compile_s"] = tm["compile_s"]
        row["first_run_s"] = tm["run_s"]
        for _ in range(max(repeat, 1)):  # warm calls: the compilation is a cache hit (~ms)
            c0 = time.process_time()
            res, tm = run_batch(b.params, keys, b.spec, red, chunks=1)
            cpus.append(time.process_time() - c0)
            runs.append(tm["compile_s"] + tm["run_s"])
        ok = np.asarray(res.ok)
        max_abs = np.asarray(res.max_abs)
        row["jax_devices"] = [str(d) for d in jax.devices()]
    i = int(np.argmin(runs))
    row.update({
        "run_s": runs[i],
        "cpu_over_wall": cpus[i] / runs[i],
        "steps_per_s": batch * n_steps / runs[i],
        "us_per_realisation_step": 1e6 * runs[i] / (batch * n_steps),
        "ok_runs": int(np.sum(ok)),
        "maxrss_after_setup_mib": rss0,
        "maxrss_before_run_mib": rss1,
        "maxrss_peak_mib": _maxrss_mib(),
        "loadavg_1min_end": os.getloadavg()[0],
        **_stats(max_abs, ok),
    })
    return row


def _child(impl: str, npz: str, batch: int, repeat: int, seed: int, timeout: float) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--_child", impl, npz, str(batch),
           str(repeat), str(seed)]
    t0 = time.perf_counter()
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return {"impl": impl, "batch": batch, "error": f"timed out after {timeout:.0f} s"}
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode != 0 or not lines:
        tail = (out.stderr or out.stdout).strip().splitlines()[-5:]
        return {"impl": impl, "batch": batch, "error": f"exit {out.returncode}: "
                + " | ".join(tail)}
    row = json.loads(lines[-1])
    row["process_wall_s"] = time.perf_counter() - t0
    return row


def _worker(impl: str, npz: str, batch: int, seed: int) -> int:
    """A warm benchmark process: set up and compile ``impl`` (``numba:THREADS`` or
    ``jaxftc:DEVICES``; the device count is set by the parent's ``JAXFTC_CPU_DEVICES``), print
    ``{"ready": ...}``, then time one run per ``run`` line read from stdin (``stats`` prints
    the sanity statistics and peak RSS, ``quit`` ends)."""
    kind, _, n = impl.partition(":")
    data, L, windows, dt, n_steps, hold, stochastic, scenario_name = _load_case(npz)
    info = {"impl": impl, "batch": batch, "t_final_s": n_steps * dt, "n_steps": n_steps,
            "realisation_steps": batch * n_steps}
    t0 = time.perf_counter()
    if kind == "numba":
        numba.set_num_threads(min(int(n), numba.config.NUMBA_NUM_THREADS))
        run_numba(L, windows, 1, 2, dt, hold, stochastic, seed)  # JIT on a tiny input
        info.update(numba_threads=numba.get_num_threads(),
                    numba_threading_layer=numba.threading_layer())

        def run():
            res = run_numba(L, windows, batch, n_steps, dt, hold, stochastic, seed)
            ok = np.all(np.isfinite(res["X"]), axis=1) & np.all(np.abs(res["X"]) < 1e8, axis=1)
            return res["max_abs"], ok
    else:
        import jax

        from jaxftc import scenarios
        from jaxftc.simulate import Reductions, realisation_keys, run_batch

        b = scenarios.build(scenarios.load(scenario_name), reduce=REDUCED, exceed=(),
                            decimate=0, t_final=n_steps * dt)
        for k, v in loop_arrays(b).items():  # the very same numbers as the numba loop
            if not np.array_equal(v, data[k]):
                raise RuntimeError(f"jaxftc's {k} differs from the NumPy/numba loops' {k}")
        red = Reductions(jax.numpy.asarray(windows), jax.numpy.zeros((0,)),
                         jax.numpy.zeros((0,)))
        keys = realisation_keys(jax.random.key(seed), np.arange(batch))

        def run():
            res, tm = run_batch(b.params, keys, b.spec, red, chunks=1)
            info["devices"] = tm["devices"]
            return np.asarray(res.max_abs), np.asarray(res.ok)

        info["jax_devices"] = len(jax.devices())
    out = run()  # the compiling (jaxftc) or first (numba) call
    info["compile_and_first_run_s"] = time.perf_counter() - t0
    print(json.dumps({"ready": info}), flush=True)
    for line in sys.stdin:
        cmd = line.strip()
        if cmd == "run":
            c0, w0 = time.process_time(), time.perf_counter()
            out = run()
            w = time.perf_counter() - w0
            print(json.dumps({"run_s": w, "cpu_over_wall": (time.process_time() - c0) / w,
                              "loadavg_1min": os.getloadavg()[0]}), flush=True)
        elif cmd == "stats":
            print(json.dumps({"stats": {**_stats(*out), "ok_runs": int(np.sum(out[1])),
                                        "maxrss_peak_mib": _maxrss_mib()}}), flush=True)
        else:
            break
    return 0


def interleaved(variants: list[str], npz: str, batch: int, rounds: int, seed: int,
                timeout: float) -> list[dict]:
    """Time every variant in its own warm process, one run each in turn (A B C A B C ...),
    ``rounds`` rounds; report the best run of each. Interleaving puts every variant under the
    same background load, so their ratios are fair even on a noisy machine."""
    procs = {}
    for v in variants:
        kind, _, n = v.partition(":")
        env = dict(os.environ)
        if kind == "jaxftc":
            env["JAXFTC_CPU_DEVICES"] = n
        env["NUMBA_NUM_THREADS"] = str(max(int(n), 1)) if kind == "numba" else env.get(
            "NUMBA_NUM_THREADS", "1")
        procs[v] = subprocess.Popen(
            [sys.executable, os.path.abspath(__file__), "--_worker", v, npz, str(batch),
             str(seed)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)

    def read(v):
        line = procs[v].stdout.readline()
        if not line:
            raise RuntimeError(f"benchmark worker {v} ended early (exit {procs[v].poll()})")
        return json.loads(line)

    rows = {}
    try:
        for v in variants:  # the setups and compiles run side by side, before any timing
            rows[v] = {**read(v)["ready"], "runs_s": [], "cpu_over_wall_runs": [],
                       "loadavg_runs": []}
        for _ in range(rounds):
            for v in variants:
                procs[v].stdin.write("run\n")
                procs[v].stdin.flush()
                r = read(v)
                rows[v]["runs_s"].append(r["run_s"])
                rows[v]["cpu_over_wall_runs"].append(r["cpu_over_wall"])
                rows[v]["loadavg_runs"].append(r["loadavg_1min"])
        for v in variants:
            procs[v].stdin.write("stats\n")
            procs[v].stdin.flush()
            rows[v].update(read(v)["stats"])
    finally:
        for p in procs.values():
            try:
                p.stdin.write("quit\n")
                p.stdin.flush()
            except (BrokenPipeError, ValueError):
                pass
            try:
                p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                p.kill()
    out = []
    for v in variants:
        r = rows[v]
        best = min(r["runs_s"])
        r.update(run_s=best, steps_per_s=r["realisation_steps"] / best,
                 us_per_realisation_step=1e6 * best / r["realisation_steps"])
        out.append(r)
    return out


def ratios(rows: list[dict]) -> dict:
    """jaxftc / numba throughput ratios of one interleaved run: every jaxftc variant against
    every numba variant (``"jaxftc:2/numba:2"``: 2 devices against 2 threads)."""
    tp = {r["impl"]: r["steps_per_s"] for r in rows}
    return {f"{a}/{b}": tp[a] / tp[b] for a in tp if a.startswith("jaxftc")
            for b in tp if b.startswith("numba")}


def default_horizon(batch: int) -> float:
    """Horizon (s) for a batch size: the table entry, else the nearest one in log scale."""
    near = min(DEFAULT_HORIZONS, key=lambda b: abs(math.log(b) - math.log(max(batch, 1))))
    return DEFAULT_HORIZONS[batch] if batch in DEFAULT_HORIZONS else DEFAULT_HORIZONS[near]


def table(rows: list[dict]) -> str:
    """Markdown table of the benchmark rows."""
    head = ("| implementation | batch | horizon (s) | realisation-steps | compile/JIT (s) "
            "| run (s) | realisation-steps/s | us/real.-step | CPU/wall | peak RSS (MiB) "
            "| load avg |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['impl']} | {r['batch']} | error: {r['error']} |" + " |" * 8)
            continue
        comp = "-" if r["impl"] == "numpy" else f"{r['compile_s']:.2f}"
        lines.append(
            f"| {r['impl']} | {r['batch']} | {r['t_final_s']:g} | {r['realisation_steps']:.3g} "
            f"| {comp} | {r['run_s']:.2f} | {r['steps_per_s']:.3g} "
            f"| {r['us_per_realisation_step']:.3g} | {r['cpu_over_wall']:.2f} "
            f"| {r['maxrss_peak_mib']:.0f} "
            f"| {r['loadavg_1min_start']:.1f}-{r['loadavg_1min_end']:.1f} |")
    return "\n".join(lines)


def stats_table(rows: list[dict]) -> str:
    """Mean over realisations of max |residual| over the horizon (+- standard error)."""
    lines = ["| implementation | batch | max abs(rfa1) | max abs(rfa2) | max abs(rfa3) "
             "| max abs(rfs) |", "|" + "---|" * 6]
    for r in rows:
        if "error" in r:
            continue
        cells = " | ".join(f"{m:.4g} +- {s:.1g}" for m, s in
                           zip(r["mean_max_abs_full"], r["sem_max_abs_full"], strict=True))
        lines.append(f"| {r['impl']} | {r['batch']} | {cells} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batches", default="1000,10000",
                    help="comma-separated batch sizes (default 1000,10000)")
    ap.add_argument("--t-final", type=float, default=None,
                    help=f"horizon (s) for every row (default per batch: {DEFAULT_HORIZONS})")
    ap.add_argument("--impls", default=",".join(IMPLS),
                    help=f"comma-separated implementations among {list(IMPLS)}")
    ap.add_argument("--repeat", type=int, default=2,
                    help="timed runs per row, the best is reported (jaxftc: after the "
                         "compiling first call; default 2)")
    ap.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    ap.add_argument("--no-verify", action="store_true",
                    help="skip the noise-free check against jaxftc")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    ap.add_argument("--timeout", type=float, default=600.0,
                    help="seconds allowed to one row's subprocess (default 600)")
    ap.add_argument("--_child", nargs=5, metavar=("IMPL", "NPZ", "B", "REPEAT", "SEED"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--_worker", nargs=4, metavar=("IMPL", "NPZ", "B", "SEED"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--variants", default=None,
                    help="interleaved mode (the default): comma-separated variants, "
                         "numba:THREADS or jaxftc:DEVICES (default: numba:1, numba:N, "
                         "jaxftc:1, jaxftc:N with N the usable cores); each runs warm in its "
                         "own process and they take turns, --rounds rounds, best run each")
    ap.add_argument("--rounds", type=int, default=3,
                    help="interleaved rounds (default 3: A B C D A B C D A B C D)")
    ap.add_argument("--rows", action="store_true",
                    help="the older mode: one fresh process per (implementation, batch) row, "
                         "rows run one after the other (--impls, --repeat)")
    args = ap.parse_args(argv)
    if args._worker:
        impl, npz, batch, seed = args._worker
        return _worker(impl, npz, int(batch), int(seed))

    if numba is None and (args._child is None or args._child[0] == "numba"):
        print("numba_compare.py needs numba, which is not importable here: pip install numba "
              "(or pip install -e '.[bench]')", file=sys.stderr)
        return 2
    if args._child:
        impl, npz, batch, repeat, seed = args._child
        print(json.dumps(measure(impl, npz, int(batch), int(repeat), int(seed))))
        return 0

    batches = [int(b) for b in args.batches.split(",") if b.strip()]
    impls = [c.strip() for c in args.impls.split(",") if c.strip()]
    for c in impls:
        if c not in IMPLS:
            ap.error(f"unknown implementation {c!r}; valid: {list(IMPLS)}")
    if any(b < 1 for b in batches):
        ap.error("batch sizes must be >= 1")
    if args.t_final is not None and not args.t_final > 0:
        ap.error("--t-final must be > 0")
    if args.repeat < 1:
        ap.error("--repeat must be >= 1")
    if args.rounds < 1:
        ap.error("--rounds must be >= 1")
    from jaxftc.runtime import usable_cores

    ncores = usable_cores()
    variants = ([v.strip() for v in args.variants.split(",") if v.strip()] if args.variants
                else list(dict.fromkeys(["numba:1", f"numba:{ncores}", "jaxftc:1",
                                         f"jaxftc:{ncores}"])))
    for v in variants:
        kind, _, n = v.partition(":")
        if kind not in ("numba", "jaxftc") or not n.isdigit() or int(n) < 1:
            ap.error(f"bad variant {v!r}: write numba:THREADS or jaxftc:DEVICES")

    t_start = time.perf_counter()
    env = _tp().environment()
    env["numba"] = numba.__version__
    env["numba_max_threads"] = numba.config.NUMBA_NUM_THREADS
    import jaxftc

    env["jaxftc_path"] = os.path.dirname(os.path.abspath(jaxftc.__file__))
    print(f"# numba vs NumPy vs jaxftc, {SCENARIO}, {env['date']}", flush=True)
    print(f"jax {env['jax']} / jaxlib {env['jaxlib']} ({env['backend']}, {env['device_count']} "
          f"device(s)), numba {env['numba']} ({env['numba_max_threads']} threads max), numpy "
          f"{np.__version__}, Python {env['python']}, {env['cpu_count']} CPUs "
          f"({env['affinity_cpus']} usable), jaxftc {env['jaxftc_path']} (sources "
          f"{env['jaxftc_source_sha256']}), "
          f"load average {' '.join(f'{x:.2f}' for x in env['loadavg_at_start'])}", flush=True)

    checks = []
    if not args.no_verify:
        vi = [i for i in ("numpy", "numba") if i in impls] or ["numpy", "numba"]
        print(f"noise-free check against jaxftc ({VERIFY_T:g} s, batch {VERIFY_BATCH}, "
              f"tolerance {VERIFY_TOL:g}):", file=sys.stderr, flush=True)
        checks = verify(impls=vi)
        if not all(c["ok"] for c in checks):
            print("the NumPy/numba loops do not match jaxftc: not benchmarking",
                  file=sys.stderr)
            return 1

    from jaxftc import scenarios

    rows, ratio_rows = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for b in batches:
            t_final = args.t_final if args.t_final is not None else default_horizon(b)
            built = scenarios.build(scenarios.load(SCENARIO), reduce=REDUCED, decimate=0,
                                    t_final=t_final)
            npz = os.path.join(tmp, f"loop-{b}.npz")
            np.savez(npz, **loop_arrays(built), windows=make_windows(built, t_final),
                     dt=built.spec.dt, n_steps=built.spec.n_steps, hold=built.spec.hold_steps,
                     stochastic=built.spec.loop.stochastic, scenario=SCENARIO)
            if not args.rows:
                load0 = os.getloadavg()[0]
                got = interleaved(variants, npz, b, args.rounds, args.seed, args.timeout)
                for r in got:
                    r["loadavg_1min_start"], r["loadavg_1min_end"] = load0, os.getloadavg()[0]
                    r.setdefault("compile_s", r["compile_and_first_run_s"])
                    r["cpu_over_wall"] = r["cpu_over_wall_runs"][int(np.argmin(r["runs_s"]))]
                    print(f"  {r['impl']:9s} batch {b:6d} horizon {r['t_final_s']:g} s: runs "
                          + ", ".join(f"{x:.2f}" for x in r["runs_s"])
                          + f" s, best {r['steps_per_s']:.3g} steps/s", file=sys.stderr,
                          flush=True)
                rows.extend(got)
                rat = ratios(got)
                ratio_rows.append({"batch": b, **rat})
                print("  ratios: " + ", ".join(f"{k} {v:.2f}" for k, v in rat.items()),
                      file=sys.stderr, flush=True)
                continue
            for impl in impls:
                r = _child(impl, npz, b, args.repeat, args.seed, args.timeout)
                rows.append(r)
                if "error" in r:
                    print(f"  {impl:6s} batch {b:6d}: {r['error']}", file=sys.stderr,
                          flush=True)
                else:
                    print(f"  {impl:6s} batch {b:6d} horizon {r['t_final_s']:g} s: compile "
                          f"{r['compile_s']:.2f} s, run {r['run_s']:.2f} s = "
                          f"{r['steps_per_s']:.3g} steps/s, peak RSS "
                          f"{r['maxrss_peak_mib']:.0f} MiB, load "
                          f"{r['loadavg_1min_start']:.1f}-{r['loadavg_1min_end']:.1f}",
                          file=sys.stderr, flush=True)
    total = time.perf_counter() - t_start
    print()
    if checks:
        print("Noise-free check (2 s; max difference relative to max(1, max |jaxftc|)):\n")
        print("| case | implementation | trajectory (x, rfa, rfs) | final state | reductions |")
        print("|---|---|---|---|---|")
        for c in checks:
            print(f"| {c['case']} | {c['impl']} | {c['traj_max_rel_diff']:.1e} "
                  f"| {c['final_state_max_rel_diff']:.1e} | {c['reductions_max_rel_diff']:.1e} |")
        print()
    print(table(rows))
    print()
    if ratio_rows:
        print(f"jaxftc / numba throughput in the same interleaved run (best of {args.rounds} "
              "each):\n")
        keys = [k for k in ratio_rows[0] if k != "batch"]
        print("| batch | " + " | ".join(keys) + " |")
        print("|---|" + "---|" * len(keys))
        for r in ratio_rows:
            print(f"| {r['batch']} | " + " | ".join(f"{r[k]:.2f}" for k in keys) + " |")
        print()
    print("Mean over realisations of max |residual| over the horizon (+- standard error; each "
          "implementation draws its own noise):\n")
    print(stats_table(rows))
    print(f"\n(total {total:.0f} s; realisation-steps/s = batch * n_steps / run time; "
          "compile/JIT: numba's first call on a 1-realisation, 2-step input, jaxftc's AOT "
          f"compile in run_batch; run: best of {args.repeat} timed call(s) (jaxftc: warm "
          "calls after the compiling one); CPU/wall: process CPU time over wall time of the "
          "run; peak RSS: VmHWM of the row's own process; load avg: 1-min load at the row's "
          "start-end; "
          f"load average now {os.getloadavg()[0]:.2f})")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"environment": env, "scenario": SCENARIO, "verification": checks,
                       "mode": "rows" if args.rows else "interleaved", "rounds": args.rounds,
                       "total_s": total, "results": rows, "ratios": ratio_rows}, f, indent=2)
            f.write("\n")
    return 1 if any("error" in r for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
