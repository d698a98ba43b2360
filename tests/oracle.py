"""Independent plain-NumPy reference ("oracle") of the jaxftc closed loop.

This module deliberately imports nothing from ``jaxftc``: it restates the closed-loop
equations of the thesis (docs/reference.md §1, §3, §4, §5) in a straightforward Python loop so that
the test suite can check the JAX implementation against it (to about 1e-9 in float64).

Equation numbers in brackets refer to the thesis, as in ``docs/reference.md``.

State of the closed loop (integrated together with classical RK4, step ``dt``)::

    X = [x (n), z (n-m), q1h (m), q2h (n-m), h2h (m), rfa (m), rfs (p)]

Time stepping: ``t_k = k dt`` for ``k = 0..N-1``. Outputs are recorded at ``(X_k, t_k)``
before the step; then ``X_{k+1} = RK4(X_k, t_k, dt)`` with stages at ``t_k``,
``t_k + dt/2``, ``t_k + dt/2``, ``t_k + dt``, all with the same measurement noise
``nu_seq[k]`` and current ``dc_seq[k]``. Fault signals ``fa(t)``, ``fs(t)`` and the reference
trajectory are evaluated at each stage's own time.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

# ---------------------------------------------------------------------------------------------
# Plant: the 3-DOF AUV of the thesis [1.7-1.17, 3.49-3.51]
# ---------------------------------------------------------------------------------------------

M22_PRINTED = 80.041  # (3.51) as printed; the structurally consistent value would be 50.041
_M11 = 80.026
_M23 = 0.0139

# (3.49) body-frame inertia
MV = np.array(
    [
        [80.026, 0.0, 0.0],
        [0.0, 50.041, 0.0139],
        [0.0, 0.0139, 10.011],
    ]
)
# (3.50) body-frame damping, used as printed (not symmetric)
NV = np.array(
    [
        [0.72, 0.0, 0.0],
        [0.0, 0.8896, 7.25],
        [0.0, 0.0313, 1.9],
    ]
)


def _rot(psi: float) -> np.ndarray:
    """R(psi) [1.7]: body -> earth rotation about the vertical axis."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def auv_CV(V, *, m22: float = M22_PRINTED) -> np.ndarray:
    """Body-frame Coriolis matrix CV(V) [3.51], V = [u, v, r]."""
    u, v, r = V
    a = m22 * v + _M23 * r
    b = _M11 * u
    return np.array([[0.0, 0.0, -a], [0.0, 0.0, b], [a, -b, 0.0]])


def auv_M(q, *, m22: float = M22_PRINTED) -> np.ndarray:
    """Earth-frame inertia M(q) = R MV R' [1.13]. (m22 enters only C; accepted for symmetry.)"""
    R = _rot(q[2])
    return R @ MV @ R.T


def auv_C(q, qd, *, m22: float = M22_PRINTED) -> np.ndarray:
    """Earth-frame Coriolis matrix C(q, qd) = R (CV(V) - MV S(r)) R' [1.14-1.16], V = R' qd."""
    R = _rot(q[2])
    V = R.T @ np.asarray(qd, dtype=float)
    r = V[2]
    S = np.array([[0.0, -r, 0.0], [r, 0.0, 0.0], [0.0, 0.0, 0.0]])  # S(r) = R' Rdot
    return R @ (auv_CV(V, m22=m22) - MV @ S) @ R.T


def auv_D(q, *, m22: float = M22_PRINTED) -> np.ndarray:
    """Earth-frame damping D(q) = R NV R' [1.17]. (m22 unused; accepted for symmetry.)"""
    R = _rot(q[2])
    return R @ NV @ R.T


def auv_G(q) -> np.ndarray:
    """Gravity/buoyancy vector: zero for the AUV."""
    return np.zeros(3)


def auv_f(x1, x2, *, m22: float = M22_PRINTED) -> np.ndarray:
    """Drift acceleration f(x) = -M(x1)^-1 (C(x1,x2) x2 + D(x1) x2 + G(x1)) [1.25]."""
    rhs = auv_C(x1, x2, m22=m22) @ x2 + auv_D(x1) @ x2 + auv_G(x1)
    return -np.linalg.solve(auv_M(x1), rhs)


# ---------------------------------------------------------------------------------------------
# Faults [3.59-3.62], reference §1.3
# ---------------------------------------------------------------------------------------------


def fault_value(fault: dict, t: float) -> float:
    """Value of one fault signal at time t.

    step:       magnitude for t >= onset, else 0
    ramp_hold:  magnitude * clip((t - onset)/duration, 0, 1) for t >= onset (duration 0 -> step)
    """
    kind = fault.get("kind", "step")
    onset = float(fault.get("onset", 0.0))
    mag = float(fault.get("magnitude", 0.0))
    dur = float(fault.get("duration", 0.0) or 0.0)
    if t < onset:
        return 0.0
    if kind == "step" or dur <= 0.0:
        return mag
    if kind == "ramp_hold":
        return mag * min(max((t - onset) / dur, 0.0), 1.0)
    raise ValueError(f"unknown fault kind {kind!r}")


def fault_values(faults: Sequence[dict] | None, t: float, m: int, p: int):
    """(fa (m,), fs (p,)) at time t for a list of fault dicts; faults on one channel add up."""
    fa = np.zeros(m)
    fs = np.zeros(p)
    for f in faults or ():
        target = f.get("target", "actuator")
        ch = int(f.get("channel", 0))
        val = fault_value(f, t)
        if target == "actuator":
            fa[ch] += val
        elif target == "sensor":
            fs[ch] += val
        else:
            raise ValueError(f"unknown fault target {target!r}")
    return fa, fs


def thesis_faults() -> list[dict]:
    """The thesis scenario (reference §1.3): fs ramp 40->50 s to 3; fa1=1 @45, fa2=2 @55, fa3=0.01 @65."""
    return [
        dict(
            kind="ramp_hold", target="sensor", channel=0, onset=40.0, magnitude=3.0, duration=10.0
        ),
        dict(kind="step", target="actuator", channel=0, onset=45.0, magnitude=1.0, duration=0.0),
        dict(kind="step", target="actuator", channel=1, onset=55.0, magnitude=2.0, duration=0.0),
        dict(kind="step", target="actuator", channel=2, onset=65.0, magnitude=0.01, duration=0.0),
    ]


# ---------------------------------------------------------------------------------------------
# Reference trajectory [3.58]
# ---------------------------------------------------------------------------------------------


def zigzag(t: float):
    """xd = [9 cos(t/9), t/3, pi/6] and its first two derivatives."""
    xd = np.array([9.0 * math.cos(t / 9.0), t / 3.0, math.pi / 6.0])
    xd1 = np.array([-math.sin(t / 9.0), 1.0 / 3.0, 0.0])
    xd2 = np.array([-math.cos(t / 9.0) / 9.0, 0.0, 0.0])
    return xd, xd1, xd2


# ---------------------------------------------------------------------------------------------
# The printed design of the thesis (3.52-3.57) and working gains (reference §3)
# ---------------------------------------------------------------------------------------------


def thesis_printed_design_numpy(lambda1: float = 0.1) -> dict:
    """Design matrices built from the printed S0 and L0 (thesis 3.52, 3.57).

    Cs = S0 C_out = [[CS01, CS02], [CS03, C4]];  S1 = [[I, -CS02 C4^-1], [0, I]]  [2.9];
    S = S1 S0;  C1 = CS01 - CS02 C4^-1 CS03;  T3 = C4^-1 CS03  [2.11];  Ds1 = (S0 Ds)[:m];
    Aq1 = -T3 + L0 C1, Aq2 = T3 L0 - L0 C1 L0, Aq3 = C1, Aq4 = -C1 L0  [2.27-2.28];
    L1 = Aq4 + lambda1 I, P02 = I / (2 lambda1)  (Q02 = I, reference §3 working defaults).
    """
    m = 3
    n = 2 * m
    C_out = np.eye(n)
    Ds = np.array([[0.0], [-1.0], [0.0], [0.0], [1.0], [0.0]])
    S0 = np.array(
        [
            [1.43, 0, 0, 0, 0, 0],
            [0, 1.07, -0.26, 0, 0.07, 0.74],
            [0, -0.26, 1.74, 0, 0.74, -0.25],
            [0, 0, 0, 1.43, 0, 0],
            [0, 1.15, -0.15, 0, 1.15, -0.15],
            [0, -0.15, -0.25, 0, -0.15, 1.56],
        ],
        dtype=float,
    )
    L0 = np.array(
        [
            [-5.0791, -0.0003, -0.0003],
            [-0.0004, -6.9364, -6.9364],
            [-0.0003, -8.7428, -8.7428],
        ]
    )
    return design_from_S0_L0(S0, L0, Ds, C_out, lambda1)


def design_from_S0_L0(S0, L0, Ds, C_out, lambda1: float = 0.1) -> dict:
    """The observer's matrices from an output redefinition S0 and a gain L0 (the printed ones
    of chapter 3, or an LMI solution): the equations of :func:`thesis_printed_design_numpy`."""
    S0, L0, Ds, C_out = (np.asarray(a, dtype=float) for a in (S0, L0, Ds, C_out))
    m = L0.shape[0]
    n = S0.shape[0]
    Cs = S0 @ C_out
    CS01, CS02 = Cs[:m, :m], Cs[:m, m:]
    CS03, C4 = Cs[m:, :m], Cs[m:, m:]
    C4inv = np.linalg.inv(C4)
    S1 = np.eye(n)
    S1[:m, m:] = -CS02 @ C4inv
    S = S1 @ S0
    C1 = CS01 - CS02 @ C4inv @ CS03
    T3 = C4inv @ CS03
    Ds1 = (S0 @ Ds)[:m]
    I = np.eye(m)
    Aq1 = -T3 + L0 @ C1
    Aq2 = T3 @ L0 - L0 @ C1 @ L0
    Aq3 = C1
    Aq4 = -C1 @ L0
    L1 = Aq4 + lambda1 * I
    P02 = I / (2.0 * lambda1)
    return dict(
        C_out=C_out,
        Ds=Ds,
        S0=S0,
        S1=S1,
        S=S,
        C1=C1,
        C4=C4,
        T3=T3,
        Ds1=Ds1,
        L0=L0,
        Aq1=Aq1,
        Aq2=Aq2,
        Aq3=Aq3,
        Aq4=Aq4,
        L1=L1,
        P02=P02,
    )


def thesis_default_gains_numpy() -> dict:
    """Working defaults of reference §3/4 (noise-free values)."""
    return dict(
        K0=np.eye(3),
        K1=np.eye(3),
        rho1=6.0,
        delta1=0.02,
        rho2=0.5,
        delta2=1e-3,
        rho_c=0.5,
        delta_c=0.01,
        tau_f=1.0,
    )


def noise_from_psd(psd: float, Ts: float, z) -> np.ndarray:
    """Measurement noise (N_blocks, n) from unit normals ``z``: band-limited white noise of
    power spectral density ``psd`` held over ``Ts``, standard deviation sqrt(psd / Ts)."""
    return math.sqrt(psd / Ts) * np.asarray(z, dtype=float)


def current_walk(dc0, q_w, dt: float, xi) -> np.ndarray:
    """Ocean current (N, m) at the steps k = 0..N-1 from unit normals ``xi`` (N, m): a random
    walk of intensity ``q_w``, ``dc_0 = dc0``, ``dc_{k+1} = dc_k + sqrt(q_w dt) xi_k`` (the
    step's increment acts after the step)."""
    inc = np.asarray(xi, dtype=float) * np.sqrt(np.asarray(q_w, dtype=float) * dt)[None, :]
    walk = np.cumsum(inc, axis=0)
    return np.asarray(dc0, dtype=float)[None, :] + np.concatenate(
        [np.zeros((1, inc.shape[1])), walk[:-1]])


# ---------------------------------------------------------------------------------------------
# Closed-loop right-hand side, one function per equation group
# ---------------------------------------------------------------------------------------------


class _Ctx:
    """Constant data of one simulation (design, gains, derived inverses, options)."""

    def __init__(self, design, gains, scheme, faults, traj, m22):
        self.C_out = np.asarray(design["C_out"], dtype=float)
        n = self.C_out.shape[0]
        m = n // 2
        Ds = np.asarray(design["Ds"], dtype=float)
        self.Ds = Ds.reshape(n, -1)
        p = self.Ds.shape[1]
        self.n, self.m, self.p = n, m, p
        self.S = np.asarray(design["S"], dtype=float)
        self.C4 = np.asarray(design["C4"], dtype=float)
        self.T3 = np.asarray(design["T3"], dtype=float)
        self.Ds1 = np.asarray(design["Ds1"], dtype=float).reshape(n - m, p)
        self.L0 = np.asarray(design["L0"], dtype=float)
        self.Aq1 = np.asarray(design["Aq1"], dtype=float)
        self.Aq2 = np.asarray(design["Aq2"], dtype=float)
        self.Aq3 = np.asarray(design["Aq3"], dtype=float)
        self.Aq4 = np.asarray(design["Aq4"], dtype=float)
        self.L1 = np.asarray(design["L1"], dtype=float)
        self.P02 = np.asarray(design["P02"], dtype=float)
        # inverses computed here (not taken from the design)
        self.C_out_inv = np.linalg.inv(self.C_out)
        self.C4_inv = np.linalg.inv(self.C4)
        self.Ds1_pinv = np.linalg.pinv(self.Ds1)
        self.T3T3 = self.T3 @ self.T3

        def _mat(K):
            K = np.asarray(K, dtype=float)
            return K * np.eye(m) if K.ndim == 0 else K

        self.K0 = _mat(gains["K0"])
        self.K1 = _mat(gains["K1"])
        self.rho1 = float(gains["rho1"])
        self.delta1 = float(gains["delta1"])
        self.rho2 = float(gains["rho2"])
        self.delta2 = float(gains["delta2"])
        self.rho_c = float(gains.get("rho_c", 0.5))
        self.delta_c = float(gains.get("delta_c", 0.01))
        self.tau_f = float(gains.get("tau_f", 1.0))
        if scheme not in ("ftc1", "noreconf", "ftc2"):
            raise ValueError(f"unknown scheme {scheme!r}")
        self.scheme = scheme
        self.faults = list(faults or ())
        self.traj = traj if traj is not None else zigzag
        self.m22 = m22
        # slices of the closed-loop state X = [x, z, q1h, q2h, h2h, rfa, rfs]
        sizes = [n, n - m, m, n - m, m, m, p]
        offs = np.concatenate([[0], np.cumsum(sizes)])
        self.slices = [slice(int(a), int(b)) for a, b in zip(offs[:-1], offs[1:], strict=True)]
        self.nX = int(offs[-1])

    def split(self, X):
        return [X[s] for s in self.slices]


def _measurement(ctx: _Ctx, x, fs, nu):
    """y = C_out x + Ds fs + nu [1.26];  w = S y, w1 = w[:n-m], w2 = w[n-m:] [2.7-2.9]."""
    y = ctx.C_out @ x + ctx.Ds @ fs + nu
    w = ctx.S @ y
    return y, w[: ctx.n - ctx.m], w[ctx.n - ctx.m :]


def _sensor_smo(ctx: _Ctx, z, q1h, q2h, w2):
    """Sensor-fault SMO [3.3, 3.6] and fs reconstruction [3.18].

    e1 = z - q2h;  nu1 = rho1 P02 e1 / (|P02 e1| + delta1)
    q1h' = Aq1 q1h + Aq2 z + C4^-1 w2;  q2h' = Aq3 q1h + Aq4 q2h + L1 e1 + nu1
    fs_hat = pinv(Ds1) nu1
    """
    e1 = z - q2h
    Pe = ctx.P02 @ e1
    nu1 = ctx.rho1 * Pe / (np.linalg.norm(Pe) + ctx.delta1)
    dq1h = ctx.Aq1 @ q1h + ctx.Aq2 @ z + ctx.C4_inv @ w2
    dq2h = ctx.Aq3 @ q1h + ctx.Aq4 @ q2h + ctx.L1 @ e1 + nu1
    fs_hat = ctx.Ds1_pinv @ nu1
    return dq1h, dq2h, fs_hat


def _corrected_state(ctx: _Ctx, y, fs_hat):
    """Fault-corrected state x_hat = C_out^-1 (y - Ds fs_hat) [3.26]."""
    return ctx.C_out_inv @ (y - ctx.Ds @ fs_hat)


def _actuator_smo(ctx: _Ctx, q1h, q2h, h2h, w2, dc_nom):
    """Actuator-fault SMO [3.4-3.5, 3.7] and fa reconstruction [3.19] (without tau).

    h1h = q1h - L0 q2h;  h2m = C4^-1 w2;  xx = T^-1 [h1h; h2m] = [h1h; h2m - T3 h1h]
    fbar = T3 h2m - T3^2 h1h + f(xx);  e2 = h2m - h2h;  nu2 = rho2 e2 / (|e2| + delta2)
    fa_hat = M(xx1) nu2 - dc_nom
    Returns (h2m, xx1, M(xx1), fbar, nu2, fa_hat).
    """
    h1h = q1h - ctx.L0 @ q2h
    h2m = ctx.C4_inv @ w2
    xx1 = h1h
    xx2 = h2m - ctx.T3 @ h1h
    fbar = ctx.T3 @ h2m - ctx.T3T3 @ h1h + auv_f(xx1, xx2, m22=ctx.m22)
    e2 = h2m - h2h
    nu2 = ctx.rho2 * e2 / (np.linalg.norm(e2) + ctx.delta2)
    Mxx = auv_M(xx1)
    fa_hat = Mxx @ nu2 - dc_nom
    return h2m, Mxx, fbar, nu2, fa_hat


def _inverse_dynamics(ctx: _Ctx, x1, x2, a):
    """tau = M(x1) a + C(x1, x2) x2 + D(x1) x2 + G(x1) [3.27]."""
    return auv_M(x1) @ a + auv_C(x1, x2, m22=ctx.m22) @ x2 + auv_D(x1) @ x2 + auv_G(x1)


def _controller(ctx: _Ctx, t, x_hat, y, h2m, fa_hat_smo, dc_nom):
    """Controllers: FTC1 [3.27], no reconfiguration, FTC2 [4.5-4.6, 4.37-4.39].

    Returns (tau, fa_hat) where fa_hat is the estimate the residual filter sees.
    """
    m = ctx.m
    xd, xd1, xd2 = ctx.traj(t)
    xd, xd1, xd2 = (np.asarray(v, dtype=float) for v in (xd, xd1, xd2))
    if ctx.scheme == "noreconf":
        xm = ctx.C_out_inv @ y  # raw measurement
        x1, x2 = xm[:m], xm[m:]
        a = xd2 - ctx.K0 @ (x1 - xd) - ctx.K1 @ (x2 - xd1)
        return _inverse_dynamics(ctx, x1, x2, a), fa_hat_smo
    x1h, x2h = x_hat[:m], x_hat[m:]
    a = xd2 - ctx.K0 @ (x1h - xd) - ctx.K1 @ (x2h - xd1)
    if ctx.scheme == "ftc1":
        tau = _inverse_dynamics(ctx, x1h, x2h, a) - fa_hat_smo
        return tau, fa_hat_smo
    # ftc2: sliding-mode controller on v = C4 (h2m - h2d), h2d = T3 xd + xd'
    h2d = ctx.T3 @ xd + xd1
    v = ctx.C4 @ (h2m - h2d)
    nuc = ctx.rho_c * v / (np.linalg.norm(v) + ctx.delta_c)
    a = a - nuc
    tau = _inverse_dynamics(ctx, x1h, x2h, a)
    fa_hat = auv_M(x1h) @ nuc - dc_nom
    return tau, fa_hat


def _plant(ctx: _Ctx, x, tau_applied, dc):
    """x = [q; qd]:  q' = qd,  qd' = M(q)^-1 (tau + fa + dc - C qd - D qd - G) [1.22, 1.25]."""
    m = ctx.m
    q, qd = x[:m], x[m:]
    rhs = tau_applied + dc - auv_C(q, qd, m22=ctx.m22) @ qd - auv_D(q) @ qd - auv_G(q)
    return np.concatenate([qd, np.linalg.solve(auv_M(q), rhs)])


def _closed_loop(ctx: _Ctx, X, t, nu, dc, dc_nom):
    """Right-hand side of the whole closed loop at (X, t); also returns the recorded signals."""
    x, z, q1h, q2h, h2h, rfa, rfs = ctx.split(X)
    fa, fs = fault_values(ctx.faults, t, ctx.m, ctx.p)
    y, w1, w2 = _measurement(ctx, x, fs, nu)
    dz = w1  # exo-state z' = w1 [2.15]
    dq1h, dq2h, fs_hat = _sensor_smo(ctx, z, q1h, q2h, w2)
    x_hat = _corrected_state(ctx, y, fs_hat)
    h2m, Mxx, fbar, nu2, fa_hat_smo = _actuator_smo(ctx, q1h, q2h, h2h, w2, dc_nom)
    tau, fa_hat = _controller(ctx, t, x_hat, y, h2m, fa_hat_smo, dc_nom)
    dh2h = fbar + np.linalg.solve(Mxx, tau) + nu2  # [3.4]
    drfa = (fa_hat - rfa) / ctx.tau_f  # residual filters (reference §6)
    drfs = (fs_hat - rfs) / ctx.tau_f
    dx = _plant(ctx, x, tau + fa, dc)
    dX = np.concatenate([dx, dz, dq1h, dq2h, dh2h, drfa, drfs])
    rec = dict(x=x, tau=tau, fa_hat=fa_hat, fs_hat=fs_hat, rfa=rfa, rfs=rfs, x_hat=x_hat)
    return dX, rec


def _initial_state(ctx: _Ctx, x0, nu0):
    """reference §5: z(0)=0, q1h(0)=(C_out^-1 y0)[:m], q2h(0)=0, h2h(0)=C4^-1 (S y0)[n-m:], filters 0."""
    n, m, p = ctx.n, ctx.m, ctx.p
    _, fs0 = fault_values(ctx.faults, 0.0, m, p)
    y0 = ctx.C_out @ x0 + ctx.Ds @ fs0 + nu0
    q1h0 = (ctx.C_out_inv @ y0)[:m]
    h2h0 = ctx.C4_inv @ (ctx.S @ y0)[n - m :]
    return np.concatenate(
        [x0, np.zeros(n - m), q1h0, np.zeros(n - m), h2h0, np.zeros(m), np.zeros(p)]
    )


def simulate_numpy(
    design: dict,
    gains: dict,
    *,
    scheme: str,
    faults: Sequence[dict] | None,
    N: int,
    dt: float,
    nu_seq=None,
    dc_seq=None,
    dc_nom=None,
    x0=None,
    traj: Callable | None = None,
    m22: float = M22_PRINTED,
) -> dict:
    """Simulate the closed loop for N steps with classical RK4 (step dt).

    Returns arrays over k = 0..N-1 recorded at (X_k, t_k) before each step:
    "t" (N,), "x" (N, n), "tau" (N, m), "fa_hat" (N, m), "fs_hat" (N, p), "rfa" (N, m),
    "rfs" (N, p), "x_hat" (N, n), and "X_final" = X_N, ordered [x, z, q1h, q2h, h2h, rfa, rfs].

    nu_seq (N, n) and dc_seq (N, m) are held constant within step k (zeros by default);
    dc_nom is the nominal current force, (m,) or (N, m) (zeros by default).
    """
    ctx = _Ctx(design, gains, scheme, faults, traj, m22)
    n, m, p = ctx.n, ctx.m, ctx.p
    nu_seq = np.zeros((N, n)) if nu_seq is None else np.asarray(nu_seq, dtype=float)
    dc_seq = np.zeros((N, m)) if dc_seq is None else np.asarray(dc_seq, dtype=float)
    dc_nom = np.zeros(m) if dc_nom is None else np.asarray(dc_nom, dtype=float)
    if x0 is None:
        xd0, xd10, _ = ctx.traj(0.0)
        x0 = np.concatenate([np.asarray(xd0, float), np.asarray(xd10, float)])
    x0 = np.asarray(x0, dtype=float)

    X = _initial_state(ctx, x0, nu_seq[0])
    out = {
        "t": np.zeros(N),
        "x": np.zeros((N, n)),
        "tau": np.zeros((N, m)),
        "fa_hat": np.zeros((N, m)),
        "fs_hat": np.zeros((N, p)),
        "rfa": np.zeros((N, m)),
        "rfs": np.zeros((N, p)),
        "x_hat": np.zeros((N, n)),
    }
    h = float(dt)
    for k in range(N):
        t = k * h
        nu, dc = nu_seq[k], dc_seq[k]
        dcn = dc_nom[k] if dc_nom.ndim == 2 else dc_nom
        # classical RK4; the first stage also gives the recorded signals at (X_k, t_k)
        k1, rec = _closed_loop(ctx, X, t, nu, dc, dcn)
        k2, _ = _closed_loop(ctx, X + 0.5 * h * k1, t + 0.5 * h, nu, dc, dcn)
        k3, _ = _closed_loop(ctx, X + 0.5 * h * k2, t + 0.5 * h, nu, dc, dcn)
        k4, _ = _closed_loop(ctx, X + h * k3, t + h, nu, dc, dcn)
        out["t"][k] = t
        for key, val in rec.items():
            out[key][k] = val
        X = X + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    out["X_final"] = X
    return out
