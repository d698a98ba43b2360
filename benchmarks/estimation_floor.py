"""The estimation floor of the fault-free tracking error at the thesis' noise (issue 30,
``docs/active.md``): the steady-state Kalman filter of the AUV's linear model.

Any law's tracking error ``e = q - q_d`` is at least the error of the best estimate of ``q``
from the measurements: ``E|q - q_d|^2 = E|q - q_hat|^2 + E|q_hat - q_d|^2`` for the
conditional mean ``q_hat`` (``q_d`` is known), so the filtering error's mean square bounds
the tracking error's from below, whatever the law. For a linear-Gaussian model the
conditional mean is the Kalman filter's. The model here: the AUV of (3.49)-(3.50) in the
earth frame at the trajectory's constant heading ``psi = pi/6`` (``M_e = R M R^T``,
``D_e = R N R^T``; the Coriolis term, which couples through the velocity, left out), the
state ``[q, q', dc]`` with the current ``dc`` a random walk of intensity ``current.q_w``
(the filter's yaw intensity ``q_yaw`` added), every position and velocity measured at
``Ts = 0.1 s`` with variance ``psd / Ts``. The standard deviation is the one averaged over a
hold (the loop runs between the samples on the prediction). The numbers are an approximate
floor (linearised, Coriolis left out), not a proof. The steady state understates the psi
floor over the study's tracking window: the true model has no yaw process noise, so the psi
error only falls as the samples accumulate (:func:`window_std`, 0.015 rad at 80-100 s against
the steady state's 0.0005)::

    python benchmarks/estimation_floor.py
"""

from __future__ import annotations

import json

import numpy as np
import scipy.linalg as sl


def _model(q_yaw: float, psd: float, Ts: float, q_w, psi: float):
    """``(disc, C, Rm, n)``: the linear model's discretisation ``disc(t) -> (Ad, Qd)`` over
    ``t`` with the yaw walk ``q_yaw``, the measurement matrix and its noise covariance."""
    from jaxftc.plants.auv import MV_THESIS, NV_THESIS

    c, s = np.cos(psi), np.sin(psi)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    Mi = np.linalg.inv(R @ MV_THESIS @ R.T)
    De = R @ NV_THESIS @ R.T
    n = 9
    A = np.zeros((n, n))
    A[0:3, 3:6] = np.eye(3)
    A[3:6, 3:6] = -Mi @ De
    A[3:6, 6:9] = Mi
    Qc = np.zeros((n, n))
    Qc[6:9, 6:9] = np.diag([*q_w, q_yaw])

    def disc(t):  # Van Loan: the transition and the process noise over t
        Mb = np.zeros((2 * n, 2 * n))
        Mb[:n, :n], Mb[:n, n:], Mb[n:, n:] = -A, Qc, A.T
        E = sl.expm(Mb * t)
        Ad = E[n:, n:].T
        return Ad, Ad @ E[:n, n:]

    C = np.zeros((6, n))
    C[:, :6] = np.eye(6)
    return disc, C, psd / Ts * np.eye(6), n


def _hold_points(disc, Ts: float, n_avg: int) -> list:
    """``[(At, Qt)]`` at ``n_avg`` points of a hold."""
    return [disc(t) for t in np.arange(n_avg) * Ts / n_avg]


def _hold_average(points: list, P: np.ndarray) -> np.ndarray:
    """(n,) the variance of the posterior ``P`` propagated over a hold, averaged over its
    ``points`` (:func:`_hold_points`)."""
    return sum(np.diag(At @ P @ At.T + Qt) for At, Qt in points) / len(points)


def hold_averaged_std(q_yaw: float = 0.0, psd: float = 0.01, Ts: float = 0.1,
                      q_w=(1e-3, 1e-3), psi: float = np.pi / 6, n_avg: int = 20) -> np.ndarray:
    """(3,) the steady-state filter's standard deviation of ``x, y, psi`` (m, m, rad),
    averaged over a hold."""
    disc, C, Rm, n = _model(q_yaw, psd, Ts, q_w, psi)
    Ad, Qd = disc(Ts)
    P = sl.solve_discrete_are(Ad.T, C.T, Qd + 1e-30 * np.eye(n), Rm)
    Pp = P - P @ C.T @ np.linalg.solve(C @ P @ C.T + Rm, C @ P)
    return np.sqrt(_hold_average(_hold_points(disc, Ts, n_avg), Pp)[:3])


def window_std(q_yaw_filter: float = 0.0, window=(80.0, 100.0), psd: float = 0.01,
               Ts: float = 0.1, q_w=(1e-3, 1e-3), psi: float = np.pi / 6,
               dc_std0=(0.2 + 1e-3, 0.2 + 1e-3, 1e-3), n_avg: int = 4) -> np.ndarray:
    """(3,) the RMS over the hold-averaged ``window`` (s) of the time-varying filter's actual
    error in ``x, y, psi`` (m, m, rad), started as the loop's EKF is (the first sample's
    state, ``dc_std0`` on the current; :func:`jaxftc.detectors.ekf.initial`), its gain from
    its own model (yaw walk ``q_yaw_filter``) and its error driven by the true one (no yaw
    walk; the true initial current is the nominal one). With no yaw walk the psi channel
    has no process noise: its error falls as the information accumulates (about
    ``sigma / sqrt(samples)``), so at 80-100 s it is far above the steady state's."""
    disc_f, C, Rm, n = _model(q_yaw_filter, psd, Ts, q_w, psi)
    disc_t = _model(0.0, psd, Ts, q_w, psi)[0]
    Adf, Qdf = disc_f(Ts)
    Ad, Qd = disc_t(Ts)
    Pf = np.zeros((n, n))
    Pf[:6, :6] = Rm
    Pf[6:, 6:] = np.diag(np.square(dc_std0))
    Pe = Pf.copy()
    Pe[6:, 6:] = 0.0
    var, k0, k1 = np.zeros(n), int(round(window[0] / Ts)), int(round(window[1] / Ts))
    eye, points = np.eye(n), _hold_points(disc_t, Ts, n_avg)
    for k in range(1, k1 + 1):
        if k > k0:  # the hold [(k - 1) Ts, k Ts) on the posterior of sample k - 1
            var += _hold_average(points, Pe) / (k1 - k0)
        Pf = Adf @ Pf @ Adf.T + Qdf
        K = Pf @ C.T @ np.linalg.inv(C @ Pf @ C.T + Rm)
        Pf = (eye - K @ C) @ Pf
        Pe = Ad @ Pe @ Ad.T + Qd
        Pe = (eye - K @ C) @ Pe @ (eye - K @ C).T + K @ Rm @ K.T
    return np.sqrt(var[:3])


def floor() -> dict:
    """The floor at the thesis' noise for the filter's yaw intensities 0 (the true model) and
    1e-6 (the filter of ``thesis-ch3-noise-active-yaw``; its psi figure is that filter's own
    stated uncertainty, larger than its actual error, as the true plant has no yaw walk)."""
    out = {"what": "steady-state Kalman filter of the linear AUV model at psi = pi/6 "
                   "(Coriolis left out), hold-averaged standard deviation of x, y, psi; "
                   "combined = sqrt of the sum of squares (benchmarks/estimation_floor.py)",
           "psd": 0.01}
    for q in (0.0, 1e-6):
        sd = hold_averaged_std(q)
        out[f"q_yaw_{q:g}"] = {"std": [float(v) for v in sd],
                               "combined": float(np.sqrt(np.sum(sd ** 2)))}
    out["window_80_100"] = {"what": "RMS over the tracking window 80-100 s of the "
                                    "time-varying filter's actual error (started as the "
                                    "loop's EKF; the true model has no yaw walk), per yaw "
                                    "walk of the filter (window_std)"}
    for q in (0.0, 1e-6):
        sd = window_std(q)
        out["window_80_100"][f"q_yaw_filter_{q:g}"] = {
            "std": [float(v) for v in sd], "combined": float(np.sqrt(np.sum(sd ** 2)))}
    return out


if __name__ == "__main__":
    print(json.dumps(floor(), indent=1))
